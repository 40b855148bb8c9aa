//! The table of malformed manifests and the error each produces (file, line, field).

use launch::parse;
use std::path::{Path, PathBuf};

/// Binaries "exist" unless they are called `missing`.
fn resolve(cmd: &str, _: &Path) -> Option<PathBuf> {
    (cmd != "missing").then(|| PathBuf::from(format!("/bin/{cmd}")))
}

const GOOD: &str = r#"
[stack]
name = "demo"

[[node]]
name = "cam"
cmd = "sim_camera"
publishes = ["camera/depth", "robot/pose"]
subscribes = ["robot/action"]

[[node]]
name = "ctl"
cmd = "controller"
publishes = ["robot/action"]
subscribes = ["robot/pose"]
after = ["cam"]
on_exit = "shutdown"
"#;

#[test]
fn the_good_manifest_plans_in_dependency_order_with_the_stack_environment() {
    let plan = parse(GOOD, "good.toml", Path::new("."), &resolve).expect("valid");
    assert_eq!(plan.stack, "demo");
    let names: Vec<&str> = plan.nodes.iter().map(|n| n.name.as_str()).collect();
    assert_eq!(names, ["cam", "ctl"]);
    let env = &plan.nodes[1].env;
    assert!(env.contains(&("VNT_STACK".into(), "demo".into())));
    assert!(env.contains(&("VNT_NODE".into(), "ctl".into())));
    // A logger records the manifest its stack was started from.
    assert!(env.contains(&("VNT_MANIFEST".into(), GOOD.into())));
    assert_eq!(plan.nodes[1].on_exit, launch::OnExit::Shutdown);
    assert_eq!(plan.nodes[0].restart, launch::Restart::OnFailure);
}

#[test]
fn malformed_manifests_name_file_line_and_field() {
    let node = |extra: &str| format!("[stack]\nname = \"s\"\n\n[[node]]\nname = \"a\"\ncmd = \"x\"\n{extra}\n");
    let cases: Vec<(String, usize, &str)> = vec![
        // (manifest, line, expected fragment)
        (node("colour = \"red\""), 7, "unknown field `colour`"),
        (node("restart = \"sometimes\""), 7, "unknown variant `sometimes`"),
        (node("max_restarts = -1"), 7, "invalid value"),
        ("[stack]\nname = \"s\"\n[[node]]\nname = \"a\"\ncmd = \"x\"\n[[node]]\nname = \"a\"\ncmd = \"y\"\n".into(), 7, "node \"a\" is defined twice (first on line 4)"),
        (node("").replace("cmd = \"x\"", "cmd = \"missing\""), 6, "field `cmd`: binary \"missing\" not found"),
        (node("publishes = [\"camera/depth:RobotPose\"]"), 7, "topic camera/depth carries DepthFrame, not RobotPose"),
        (node("publishes = [\"my/topic\"]"), 7, "declare its type as \"my/topic:TYPE\""),
        (node("publishes = [\"my/topic:Banana\"]"), 7, "unknown message type Banana"),
        (node("subscribes = [\"robot/pose\"]"), 7, "subscribes to robot/pose, which no node publishes"),
        (node("after = [\"ghost\"]"), 7, "field `after`: no node named \"ghost\""),
        ("[stack]\nname = \"bad name\"\n[[node]]\nname = \"a\"\ncmd = \"x\"\n".into(), 2, "field `stack.name`"),
        ("[stack]\nname = \"s\"\ntransport = \"carrier-pigeon\"\n[[node]]\nname = \"a\"\ncmd = \"x\"\n".into(), 3, "transport \"carrier-pigeon\""),
        ("[stack]\nname = \"s\"\n".into(), 0, "no [[node]]"),
        ("[stack]\nname = \"s\"\n[[node]]\nname = \"a\"\ncmd = \"x\"\nafter = [\"b\"]\n[[node]]\nname = \"b\"\ncmd = \"x\"\nafter = [\"a\"]\n".into(), 4, "form a cycle"),
        (
            "[stack]\nname = \"s\"\n[[node]]\nname = \"a\"\ncmd = \"x\"\npublishes = [\"t:Goal\"]\n[[node]]\nname = \"b\"\ncmd = \"x\"\nsubscribes = [\"t:RobotPose\"]\n".into(),
            10,
            "topic t is RobotPose here but Goal on line 6",
        ),
        ("[stack\nname = \"s\"\n".into(), 1, "unclosed table"),
        ("[stack]\nname = \"s\"\nclock = \"gps\"\n[[node]]\nname = \"a\"\ncmd = \"x\"\n".into(), 3, "field `stack.clock`: \"gps\": expected wall or sim"),
        // A grace period that is not a duration (it made the launcher panic at shutdown).
        ("[stack]\nname = \"s\"\ngrace_period_s = inf\n[[node]]\nname = \"a\"\ncmd = \"x\"\n".into(), 3, "field `stack.grace_period_s`"),
        ("[stack]\nname = \"s\"\ngrace_period_s = -1.0\n[[node]]\nname = \"a\"\ncmd = \"x\"\n".into(), 3, "not a number of seconds in [0, 3600]"),
        (node("restart_window_s = 0.0"), 5, "field `restart_window_s`"),
        (node("permanent_exit_codes = [0]"), 5, "field `permanent_exit_codes`"),
        (node("args = [\"--out\", \"${run_dir}/x\"]"), 5, "uses ${run_dir} but `stack.run_dir` is not set"),
    ];
    let mut table = String::new();
    for (text, line, fragment) in &cases {
        let e = parse(text, "bad.toml", Path::new("."), &resolve).err().unwrap_or_else(|| panic!("accepted:\n{text}"));
        table.push_str(&format!("{e}\n"));
        assert_eq!(e.file, "bad.toml");
        assert!(e.msg.contains(fragment), "expected {fragment:?} in {e}");
        assert_eq!(e.line, *line, "line of {e}");
    }
    eprintln!("{table}");
}

#[test]
fn remapped_topics_join_the_graph_under_their_new_name() {
    let text = r#"
[stack]
name = "s"
[[node]]
name = "driver"
cmd = "x"
publishes = ["camera/depth"]
remap = { "camera/depth" = "front/depth" }
[[node]]
name = "filter"
cmd = "x"
subscribes = ["camera/depth"]
"#;
    let e = parse(text, "m.toml", Path::new("."), &resolve).expect_err("camera/depth has no publisher after the remap");
    assert!(e.msg.contains("subscribes to camera/depth"), "{e}");
    let ok = text.replace("subscribes = [\"camera/depth\"]", "subscribes = [\"camera/depth\"]\nremap = { \"camera/depth\" = \"front/depth\" }");
    let plan = parse(&ok, "m.toml", Path::new("."), &resolve).expect("valid");
    assert!(plan.nodes[0].env.contains(&("VNT_REMAP".into(), "camera/depth=front/depth".into())));
}

#[test]
fn a_plan_is_adjusted_as_a_value_and_every_node_learns_what_changed() {
    let text =
        GOOD.replace("cmd = \"controller\"\n", "cmd = \"controller\"\nargs = [\"--bag\", \"0\", \"--digest\", \"a=x.bin\", \"--digest\", \"b=y.bin\"]\n");
    let mut plan = parse(&text, "good.toml", Path::new("."), &resolve).expect("valid");
    plan.set_arg("ctl", "--bag", "7").expect("--bag is there");
    plan.set_keyed_arg("ctl", "--digest", "b", "z.bin").expect("--digest b= is there");
    plan.rename_stack("other").expect("a valid name");
    assert_eq!(plan.nodes[1].args, ["--bag", "7", "--digest", "a=x.bin", "--digest", "b=z.bin"]);
    assert_eq!(plan.stack, "other");
    for n in &plan.nodes {
        assert!(n.env.contains(&("VNT_STACK".into(), "other".into())), "{}: {:?}", n.name, n.env);
        assert!(n.env.contains(&("VNT_PLAN_EDITS".into(), "ctl: --bag 7\nctl: --digest b=z.bin\nstack.name = other".into())), "{}", n.name);
    }
    let e = plan.set_arg("ctl", "--limit", "3").expect_err("no --limit");
    assert_eq!(e.to_string(), "good.toml: node ctl has no argument --limit");
    let e = plan.set_keyed_arg("ctl", "--digest", "c", "w.bin").expect_err("no c=");
    assert_eq!(e.to_string(), "good.toml: node ctl has no argument --digest c=...");
    assert!(plan.set_arg("nobody", "--bag", "1").expect_err("no node").to_string().contains("no node \"nobody\""));
    assert!(plan.rename_stack("a b").is_err());
    // A failed edit changes nothing.
    assert_eq!(plan.nodes[1].args, ["--bag", "7", "--digest", "a=x.bin", "--digest", "b=z.bin"]);
    assert_eq!(plan.edits.len(), 3);
    plan.remove_arg("ctl", "--digest").expect("two --digest");
    plan.push_args("ctl", &["--repeat", "5"]).expect("ctl is there");
    assert_eq!(plan.nodes[1].args, ["--bag", "7", "--repeat", "5"]);
    assert_eq!(plan.remove_arg("ctl", "--digest").expect_err("none left").to_string(), "good.toml: node ctl has no argument --digest");
    assert!(plan.push_args("nobody", &["-x"]).is_err());
    assert_eq!(plan.edits[3..], ["ctl: without --digest", "ctl: + --repeat 5"]);
}
