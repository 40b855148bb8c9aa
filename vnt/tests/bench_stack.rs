//! `vnt bench stack` on the running demo stack: every node writes its hop trace when it
//! stops, and the report has every hop of the sensor-to-action path, the planner's compute
//! and the pose-to-action loops. Times are not asserted (they belong to the benchmark).

use std::path::PathBuf;
use std::process::Command;

const VNT: &str = env!("CARGO_BIN_EXE_vnt");

fn bench_stack(extra: &[&str]) -> serde_json::Value {
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = Command::new(VNT).args(["bench", "stack", "--episodes", "1", "--floor-messages", "30"]).args(extra).current_dir(&repo).output().expect("run vnt");
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{stderr}");
    // Node output may come first; the report is the JSON object after it.
    let at = stdout.find("\n{").map(|i| i + 1).or_else(|| stdout.starts_with('{').then_some(0)).unwrap_or_else(|| panic!("no JSON:\n{stdout}"));
    let v: serde_json::Value = serde_json::from_str(&stdout[at..]).expect("JSON report");
    assert_eq!(v["outcome"], "Completed(\"controller\")", "{stderr}");
    v
}

fn loops(v: &serde_json::Value) -> u64 {
    v["sensor_to_action"]["pose published -> the action it causes, in the camera's hand"]["n"].as_u64().expect("loops")
}

#[test]
fn bench_stack_reports_every_hop_of_the_demos_path_from_the_nodes_traces() {
    let v = bench_stack(&[]);
    let traced: Vec<&str> = v["traced_nodes"].as_array().expect("traced nodes").iter().filter_map(|n| n.as_str()).collect();
    for node in ["sim_camera", "keyframe_filter", "encoder", "planner", "controller", "logger", "bridge"] {
        assert!(traced.contains(&node), "{node} wrote no trace: {traced:?}");
    }
    let path = v["path"].as_array().expect("path");
    assert_eq!(path.len(), 13, "{path:?}");
    for step in path {
        let us = &step["us"];
        let n = us["n"].as_u64().unwrap_or(0);
        assert!(n > 0 && us["p50_us"].as_f64().is_some_and(|p| p > 0.0) && us["p50_us"].as_f64() <= us["max_us"].as_f64(), "{step}");
        if step.get("hop").is_some() {
            assert!(us["p50_over_floor"].as_f64().is_some_and(|x| x > 0.0), "{step}");
        }
    }
    let planner = path.iter().find(|s| s["stage"].as_str().is_some_and(|x| x.contains("planner compute"))).expect("planner stage");
    let s = &v["sensor_to_action"];
    let loops = loops(&v);
    let queries = s["actions after a planner query"].as_u64().expect("queries");
    // Each goal request the planner answered started one loop with a query; the others follow
    // a chunk's earlier actions.
    assert!(loops > queries && queries > 0, "{loops} loops, {queries} after a query");
    assert!(queries <= planner["us"]["n"].as_u64().expect("answers"));
    let excl = s["the same, planner compute excluded"]["p50_us"].as_f64().expect("excluded");
    let all = s["pose published -> the action it causes, in the camera's hand"]["p50_us"].as_f64().expect("all");
    assert!(excl > 0.0 && excl <= all, "{s}");
    assert!(v["floor"]["futex_hop_p50_us_mean"].as_f64().is_some_and(|f| f > 0.0), "{}", v["floor"]);
}

/// A controller that busy-polls its inputs (`--spin`) drives the same episode: the demo
/// reproduces the evaluation step for step, so it takes as many actions as without.
#[test]
fn a_spinning_controller_drives_the_same_episode() {
    let plain = bench_stack(&[]);
    let spinning = bench_stack(&["--spin", "controller"]);
    assert_eq!(spinning["spinning_nodes"], serde_json::json!(["controller"]));
    assert_eq!(loops(&spinning), loops(&plain));
}
