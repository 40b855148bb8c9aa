//! `vnt bench stack`: the demo stack's sensor-to-action path, hop by hop, from the hop
//! traces its nodes write (`transport::trace`): every transport hop at the subscriber that
//! really takes the message, the time each node holds a message before it publishes what
//! the message caused, the planner's own compute apart, and the loop from a robot pose to the
//! action it causes. A futex hand-over between two processes before and after the stack is
//! the floor each hop is measured against.

use crate::bench_ipc::percentile;
use messages::topics;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use transport::trace::{Event, HopRecord};

#[derive(clap::Args)]
pub struct BenchStackArgs {
    /// Episodes to run through the stack while measuring.
    #[arg(long, default_value_t = 1)]
    pub episodes: usize,
    /// Busy-poll the subscribers of these nodes (`--spin`), e.g. `controller,planner`.
    #[arg(long, value_delimiter = ',')]
    pub spin: Vec<String>,
    /// Run these nodes at `scheduling = "idle"` (e.g. `logger,bridge`): they then get a core
    /// only when the control loop leaves one free, and under load from outside the stack
    /// they can starve, which is why the demo manifest does not do it.
    #[arg(long, value_delimiter = ',')]
    pub idle: Vec<String>,
    /// Lower these nodes' CPU priority, as `NODE=NICE` (0-19), e.g. `keyframe_filter=10`.
    #[arg(long, value_delimiter = ',', value_parser = parse_nice)]
    pub nice: Vec<(String, i32)>,
    /// Leave these nodes out of the demo stack (`logger,bridge`: the two off the control path).
    #[arg(long, value_delimiter = ',')]
    pub without: Vec<String>,
    /// Messages of each floor run (before and after the stack, at 100 Hz).
    #[arg(long, default_value_t = 300)]
    pub floor_messages: usize,
}

fn parse_nice(s: &str) -> Result<(String, i32), String> {
    let (node, v) = s.split_once('=').ok_or_else(|| format!("{s:?}: expected NODE=NICE"))?;
    let v: i32 = v.parse().map_err(|_| format!("{s:?}: {v:?} is not a number"))?;
    if !(0..=19).contains(&v) {
        return Err(format!("{s:?}: a nice value is 0-19"));
    }
    Ok((node.to_string(), v))
}

/// One node's trace.
pub struct NodeTrace {
    pub node: String,
    pub records: Vec<HopRecord>,
}

pub fn read_dir(dir: &Path) -> anyhow::Result<Vec<NodeTrace>> {
    let mut out = vec![];
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.to_string_lossy().ends_with(".hops.csv"))
        .collect();
    paths.sort();
    for p in paths {
        let (node, records) = transport::trace::read_trace(&p).map_err(anyhow::Error::msg)?;
        out.push(NodeTrace { node, records });
    }
    Ok(out)
}

fn stats_us(v: &mut [f64]) -> serde_json::Value {
    if v.is_empty() {
        return serde_json::Value::Null;
    }
    serde_json::json!({"n": v.len(), "p50_us": percentile(v, 0.5), "p99_us": percentile(v, 0.99), "max_us": percentile(v, 1.0)})
}

type Key<'a> = (&'a str, u64, u64);

fn key(r: &HopRecord) -> Key<'_> {
    (r.topic.as_str(), r.seq, r.stamp_ns)
}

/// A received message matched to its publication: who sent it (trace and record), when it
/// went to the transport, and when the receiver had it.
#[derive(Clone, Copy, Debug)]
struct Hop<'a> {
    from: &'a str,
    from_trace: usize,
    from_record: usize,
    sent_ns: u64,
    received_ns: u64,
}

/// Every receive record of every node, matched to the latest publication of the same
/// message (topic, sequence number, stamp) at or before it; `None` where no traced node
/// published it. A node that publishes what it received (the bridge, from one transport to
/// the other) forwards it and is not its origin.
struct Joined<'a> {
    /// Per (node, index into its records) of a receive.
    hops: HashMap<(usize, usize), Hop<'a>>,
    unmatched: usize,
}

fn join(traces: &[NodeTrace]) -> Joined<'_> {
    let received: std::collections::HashSet<(&str, Key)> =
        traces.iter().flat_map(|t| t.records.iter().filter(|r| r.event == Event::Receive).map(move |r| (t.node.as_str(), key(r)))).collect();
    // (sent, trace, record) of each message's publications by its origins.
    let mut pubs: HashMap<Key, Vec<(u64, usize, usize)>> = HashMap::new();
    for (n, t) in traces.iter().enumerate() {
        for (i, r) in t.records.iter().enumerate().filter(|(_, r)| r.event == Event::Publish && !received.contains(&(t.node.as_str(), key(r)))) {
            pubs.entry(key(r)).or_default().push((r.at_ns, n, i));
        }
    }
    for v in pubs.values_mut() {
        v.sort();
    }
    let mut hops = HashMap::new();
    let mut unmatched = 0;
    for (n, t) in traces.iter().enumerate() {
        for (i, r) in t.records.iter().enumerate().filter(|(_, r)| r.event == Event::Receive) {
            let found = pubs.get(&key(r)).and_then(|v| v.iter().rev().find(|(at, ..)| *at <= r.at_ns));
            match found {
                Some(&(sent_ns, from_trace, from_record)) => {
                    hops.insert((n, i), Hop { from: traces[from_trace].node.as_str(), from_trace, from_record, sent_ns, received_ns: r.at_ns });
                }
                None => unmatched += 1,
            }
        }
    }
    Joined { hops, unmatched }
}

/// How a node's output is tied to the input that caused it.
#[derive(Clone, Copy)]
enum Cause {
    /// The output carries the input's stamp (the keyframe filter, the encoder).
    SameStamp,
    /// The output carries the input's sequence number (the planner answers goal `seq`).
    SameSeq,
    /// The latest of the inputs received before the output was published (the controller,
    /// the camera).
    LatestBefore,
}

/// A node's stage: each input in its hand with the start of the publish call of what it
/// caused (first publication only, so a re-sent command does not count again).
fn stage<'a>(t: &'a NodeTrace, inputs: &[&str], output: &str, cause: Cause) -> Vec<(&'a HopRecord, u64)> {
    let inputs: Vec<&HopRecord> = t.records.iter().filter(|r| r.event == Event::Receive && inputs.contains(&r.topic.as_str())).collect();
    let mut seen = std::collections::HashSet::new();
    let mut out = vec![];
    for o in t.records.iter().filter(|r| r.event == Event::Publish && r.topic == output) {
        if !seen.insert((o.seq, o.stamp_ns)) {
            continue;
        }
        let before = inputs.iter().filter(|i| i.at_ns <= o.start_ns);
        let found = match cause {
            Cause::SameStamp => before.filter(|i| i.stamp_ns == o.stamp_ns).min_by_key(|i| i.at_ns),
            Cause::SameSeq => before.filter(|i| i.seq == o.seq).min_by_key(|i| i.at_ns),
            Cause::LatestBefore => before.max_by_key(|i| i.at_ns),
        };
        if let Some(i) = found {
            out.push((*i, o.start_ns));
        }
    }
    out
}

fn us(pairs: &[(&HopRecord, u64)]) -> Vec<f64> {
    pairs.iter().map(|(i, b)| b.saturating_sub(i.at_ns) as f64 / 1e3).collect()
}

/// The report of one traced stack run; `floor_p50_us` is the futex floor hops are compared to.
pub fn analyse(traces: &[NodeTrace], floor_p50_us: Option<f64>) -> serde_json::Value {
    let joined = join(traces);
    let node = |name: &str| traces.iter().position(|t| t.node == name);
    // Every hop, grouped by topic and the pair of nodes.
    let mut groups: std::collections::BTreeMap<(String, String, String), Vec<f64>> = Default::default();
    for (&(n, i), h) in &joined.hops {
        let r = &traces[n].records[i];
        groups.entry((r.topic.clone(), h.from.to_string(), traces[n].node.clone())).or_default().push(h.received_ns.saturating_sub(h.sent_ns) as f64 / 1e3);
    }
    let hop_stats = |topic: &str, from: &str, to: &str| -> serde_json::Value {
        let mut v = groups.get(&(topic.to_string(), from.to_string(), to.to_string())).cloned().unwrap_or_default();
        let mut s = stats_us(&mut v);
        if let (Some(f), Some(p)) = (floor_p50_us, s["p50_us"].as_f64()) {
            s["p50_over_floor"] = serde_json::json!(p / f);
        }
        s
    };
    let stage_stats = |who: &str, inputs: &[&str], output: &str, cause: Cause| -> serde_json::Value {
        match node(who) {
            Some(n) => stats_us(&mut us(&stage(&traces[n], inputs, output, cause))),
            None => serde_json::Value::Null,
        }
    };
    let (cam, filt, enc, plan, ctl) = ("sim_camera", "keyframe_filter", "encoder", "planner", "controller");
    let planner = node(plan).map(|p| stage(&traces[p], &[topics::GOAL.name], topics::ACTIONS.name, Cause::SameSeq)).unwrap_or_default();
    let path = serde_json::json!([
        {"hop": format!("{} {cam} -> {filt}", topics::DEPTH.name), "us": hop_stats(topics::DEPTH.name, cam, filt)},
        {"stage": format!("{filt}: frame in hand -> keyframe published"), "us": stage_stats(filt, &[topics::DEPTH.name], topics::KEYFRAMES.name, Cause::SameStamp)},
        {"hop": format!("{} {filt} -> {enc}", topics::KEYFRAMES.name), "us": hop_stats(topics::KEYFRAMES.name, filt, enc)},
        {"stage": format!("{enc}: keyframe in hand -> embedding published (inference)"), "us": stage_stats(enc, &[topics::KEYFRAMES.name], topics::EMBEDDINGS.name, Cause::SameStamp)},
        {"hop": format!("{} {enc} -> {plan}", topics::EMBEDDINGS.name), "us": hop_stats(topics::EMBEDDINGS.name, enc, plan)},
        {"hop": format!("{} {cam} -> {ctl}", topics::ROBOT_POSE.name), "us": hop_stats(topics::ROBOT_POSE.name, cam, ctl)},
        {"stage": format!("{ctl}: pose in hand -> goal request published"), "us": stage_stats(ctl, &[topics::ROBOT_POSE.name], topics::GOAL.name, Cause::LatestBefore)},
        {"hop": format!("{} {ctl} -> {plan}", topics::GOAL.name), "us": hop_stats(topics::GOAL.name, ctl, plan)},
        {"stage": format!("{plan}: goal in hand -> chunk published (planner compute)"), "us": stats_us(&mut us(&planner))},
        {"hop": format!("{} {plan} -> {ctl}", topics::ACTIONS.name), "us": hop_stats(topics::ACTIONS.name, plan, ctl)},
        {"stage": format!("{ctl}: chunk or pose in hand -> action published"), "us": stage_stats(ctl, &[topics::ACTIONS.name, topics::ROBOT_POSE.name], topics::ROBOT_ACTION.name, Cause::LatestBefore)},
        {"hop": format!("{} {ctl} -> {cam}", topics::ROBOT_ACTION.name), "us": hop_stats(topics::ROBOT_ACTION.name, ctl, cam)},
        {"stage": format!("{cam}: action in hand -> pose published (simulated step and render)"), "us": stage_stats(cam, &[topics::ROBOT_ACTION.name], topics::ROBOT_POSE.name, Cause::LatestBefore)},
    ]);
    let (mut e2e, mut e2e_excl, mut with_query) = (vec![], vec![], 0usize);
    // (excluded total, its parts) of every loop, for the slowest few.
    let mut loops: Vec<(u64, serde_json::Value)> = vec![];
    if let (Some(c), Some(k)) = (node(cam), node(ctl)) {
        let planner_compute: HashMap<u64, u64> = planner.iter().map(|(goal, sent)| (goal.seq, sent.saturating_sub(goal.at_ns))).collect();
        for (j, _) in traces[c].records.iter().enumerate().filter(|(_, r)| r.event == Event::Receive && r.topic == topics::ROBOT_ACTION.name) {
            // The controller's action publication, and the pose it last received before it.
            let Some(h) = joined.hops.get(&(c, j)).filter(|h| h.from_trace == k) else { continue };
            let (ctl_recs, a) = (&traces[k].records, h.from_record);
            let Some(p) = ctl_recs[..a].iter().rposition(|x| x.event == Event::Receive && x.topic == topics::ROBOT_POSE.name) else { continue };
            let Some(ph) = joined.hops.get(&(k, p)).filter(|ph| ph.from == cam) else { continue };
            let total = h.received_ns.saturating_sub(ph.sent_ns);
            // Goal requests made in between: the planner's compute for the one it answered.
            let compute: u64 = ctl_recs[p..a]
                .iter()
                .filter(|x| x.event == Event::Publish && x.topic == topics::GOAL.name)
                .filter_map(|g| planner_compute.get(&g.seq))
                .max()
                .copied()
                .unwrap_or(0);
            with_query += (compute > 0) as usize;
            e2e.push(total as f64 / 1e3);
            e2e_excl.push(total.saturating_sub(compute) as f64 / 1e3);
            let part = |a: u64, b: u64| b.saturating_sub(a) as f64 / 1e3;
            loops.push((
                total.saturating_sub(compute),
                serde_json::json!({
                    "total_us": total as f64 / 1e3,
                    "pose_hop_us": part(ph.sent_ns, ph.received_ns),
                    "controller_and_planner_us": part(ph.received_ns, h.sent_ns),
                    "planner_compute_us": compute as f64 / 1e3,
                    "action_hop_us": part(h.sent_ns, h.received_ns),
                }),
            ));
        }
    }
    let all: Vec<serde_json::Value> = groups.keys().map(|(t, f, to)| serde_json::json!({"topic": t, "from": f, "to": to, "us": hop_stats(t, f, to)})).collect();
    let path_hops: Vec<f64> =
        path.as_array().into_iter().flatten().filter(|s| s.get("hop").is_some()).filter_map(|s| s["us"]["p50_over_floor"].as_f64()).collect();
    loops.sort_by_key(|x| std::cmp::Reverse(x.0));
    let slowest: Vec<serde_json::Value> = loops.into_iter().take(5).map(|x| x.1).collect();
    serde_json::json!({
        "path": path,
        "sensor_to_action": {
            "pose published -> the action it causes, in the camera's hand": stats_us(&mut e2e),
            "the same, planner compute excluded": stats_us(&mut e2e_excl),
            "actions after a planner query": with_query,
            "slowest, planner compute excluded": slowest,
        },
        "worst_path_hop_p50_over_floor": path_hops.iter().copied().reduce(f64::max),
        "all_hops": all,
        "receives_without_a_traced_publisher": joined.unmatched,
    })
}

/// Runs the demo stack with every node tracing its hops, between two floor runs, and prints
/// the report as JSON.
pub fn bench_stack(a: BenchStackArgs) -> anyhow::Result<()> {
    let stack = format!("bench{}", std::process::id());
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let mut plan = crate::cmd_stack::demo_plan()?;
    plan.rename_stack(&stack)?;
    plan.set_arg("controller", "--limit", a.episodes.to_string())?;
    plan.set_arg("bridge", "--listen", format!("tcp/127.0.0.1:{port}"))?;
    plan.run_dir = Some(launch::RunDir::Under(PathBuf::from("runs/bench-stack")));
    let dir = std::path::absolute(format!("runs/bench-stack/hops-{}", std::process::id()))?;
    let _ = std::fs::remove_dir_all(&dir);
    let niced: Vec<String> = a.nice.iter().map(|(n, _)| n.clone()).collect();
    for (flag, names) in [("--spin", &a.spin), ("--idle", &a.idle), ("--nice", &niced), ("--without", &a.without)] {
        for name in names {
            anyhow::ensure!(plan.nodes.iter().any(|n| &n.name == name), "{flag}: the demo stack has no node {name:?}");
        }
    }
    plan.nodes.retain(|n| !a.without.contains(&n.name));
    for n in plan.nodes.iter_mut() {
        n.env.push((transport::trace::ENV.to_string(), dir.display().to_string()));
        if a.spin.contains(&n.name) {
            n.env.push(("VNT_SPIN".to_string(), "true".to_string()));
        }
        if a.idle.contains(&n.name) {
            n.scheduling = launch::Scheduling::Idle;
        }
        if let Some((_, v)) = a.nice.iter().find(|(name, _)| *name == n.name) {
            n.nice = *v;
        }
    }
    let floor_before = crate::bench_ipc::futex_floor(a.floor_messages, 100.0, 0)?;
    let stop = std::sync::atomic::AtomicBool::new(false);
    let outcome = launch::supervise(&plan, &stop, &mut |m| eprintln!("launch: {m}"))?;
    let floor_after = crate::bench_ipc::futex_floor(a.floor_messages, 100.0, 1)?;
    let traces = read_dir(&dir)?;
    let p50 = |f: &serde_json::Value| f["hop_us"]["p50"].as_f64();
    let floor = p50(&floor_before).zip(p50(&floor_after)).map(|(x, y)| (x + y) / 2.0);
    let mut report = analyse(&traces, floor);
    report["bench"] = "stack".into();
    report["outcome"] = format!("{outcome:?}").into();
    report["clock"] = "CLOCK_MONOTONIC".into();
    report["spinning_nodes"] = serde_json::json!(a.spin);
    report["nodes_left_out"] = serde_json::json!(a.without);
    report["idle_nodes"] = serde_json::json!(a.idle);
    report["niced_nodes"] = a.nice.iter().map(|(n, v)| (n.clone(), serde_json::json!(v))).collect::<serde_json::Map<_, _>>().into();
    report["traced_nodes"] = traces.iter().map(|t| t.node.clone()).collect::<Vec<_>>().into();
    report["floor"] = serde_json::json!({"futex_hop_p50_us_mean": floor, "before": floor_before, "after": floor_after});
    eprint!("{}", table(&report));
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

/// The path and the loops as a table for people (stderr); the JSON has the rest.
fn table(report: &serde_json::Value) -> String {
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into());
    let mut out = format!("{:<80} {:>6} {:>9} {:>9} {:>9} {:>7}\n", "sensor-to-action path (us)", "n", "p50", "p99", "max", "/floor");
    let mut rows: Vec<(String, &serde_json::Value)> = report["path"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|s| (s.get("hop").or(s.get("stage")).and_then(|n| n.as_str()).unwrap_or("?").to_string(), &s["us"]))
        .collect();
    for k in ["pose published -> the action it causes, in the camera's hand", "the same, planner compute excluded"] {
        rows.push((k.to_string(), &report["sensor_to_action"][k]));
    }
    for (name, us) in rows {
        out += &format!(
            "{:<80} {:>6} {:>9} {:>9} {:>9} {:>7}\n",
            name,
            us["n"].as_u64().map(|n| n.to_string()).unwrap_or_else(|| "-".into()),
            f(us, "p50_us"),
            f(us, "p99_us"),
            f(us, "max_us"),
            us["p50_over_floor"].as_f64().map(|x| format!("{x:.2}x")).unwrap_or_default()
        );
    }
    out + &format!("floor (futex hand-over between two processes, p50): {} us\n", f(&report["floor"], "futex_hop_p50_us_mean"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(event: Event, topic: &str, seq: u64, stamp_ns: u64, at_ns: u64, start_ns: u64) -> HopRecord {
        HopRecord { event, topic: topic.to_string(), seq, stamp_ns, at_ns, start_ns }
    }

    /// One turn of the loop: the camera publishes pose 1 at 1,000 ns; the controller has it
    /// at 11,000, asks goal 7 at 20,000; the planner has it at 30,000 and answers at 530,000;
    /// the controller has the chunk at 540,000 and sends action 0 at 550,000, which the
    /// camera has at 560,000. A second action (no query) follows pose 2.
    fn traces() -> Vec<NodeTrace> {
        use Event::*;
        let (pose, goal, acts, act) = (topics::ROBOT_POSE.name, topics::GOAL.name, topics::ACTIONS.name, topics::ROBOT_ACTION.name);
        vec![
            NodeTrace {
                node: "sim_camera".into(),
                records: vec![
                    rec(Publish, pose, 1, 100, 1_000, 900),
                    rec(Receive, act, 0, 900, 560_000, 0),
                    rec(Publish, pose, 2, 200, 600_000, 590_000),
                    rec(Receive, act, 1, 950, 640_000, 0),
                ],
            },
            NodeTrace {
                node: "controller".into(),
                records: vec![
                    rec(Receive, pose, 1, 100, 11_000, 0),
                    rec(Publish, goal, 7, 300, 20_000, 19_000),
                    rec(Receive, acts, 7, 400, 540_000, 0),
                    rec(Publish, act, 0, 900, 550_000, 549_000),
                    rec(Receive, pose, 2, 200, 610_000, 0),
                    rec(Publish, act, 1, 950, 630_000, 629_000),
                    // Received but published by nobody traced.
                    rec(Receive, pose, 99, 1, 700_000, 0),
                ],
            },
            NodeTrace {
                node: "planner".into(),
                records: vec![
                    rec(Receive, goal, 7, 300, 30_000, 0),
                    rec(Publish, acts, 7, 400, 531_000, 530_000),
                    rec(Publish, acts, 7, 400, 900_000, 899_000),
                ],
            },
            // Forwards pose 1 before the controller has it: not its origin.
            NodeTrace { node: "bridge".into(), records: vec![rec(Receive, pose, 1, 100, 2_000, 0)] },
            NodeTrace { node: "bridge".into(), records: vec![rec(Publish, pose, 1, 100, 3_000, 2_500)] },
        ]
    }

    #[test]
    fn hops_stages_and_the_loop_come_from_the_traces() {
        let j = analyse(&traces(), Some(5.0));
        let path = j["path"].as_array().expect("path");
        let find = |k: &str, name: &str| path.iter().find(|s| s[k].as_str().is_some_and(|x| x.starts_with(name))).expect(name)["us"].clone();
        let pose_hop = find("hop", "robot/pose sim_camera -> controller");
        assert_eq!(pose_hop["n"], 2);
        assert_eq!(pose_hop["p50_us"], 10.0);
        assert_eq!(pose_hop["p50_over_floor"], 2.0);
        assert_eq!(find("hop", "planner/goal")["p50_us"], 10.0);
        // The chunk sent again at 899,000 is the same message: first publication only.
        let compute = find("stage", "planner:");
        assert_eq!(compute["n"], 1);
        assert_eq!(compute["p50_us"], 500.0);
        // The chunk's hop is matched to the latest publication before it (531,000).
        assert_eq!(find("hop", "planner/actions")["p50_us"], 9.0);
        // Action 0 follows the chunk (9 us), action 1 the pose that echoed action 0 (19 us).
        let ctl = find("stage", "controller: chunk");
        assert_eq!((ctl["n"].clone(), ctl["max_us"].clone()), (2.into(), 19.0.into()));
        assert_eq!(find("stage", "sim_camera:")["p50_us"], 30.0);
        let s = &j["sensor_to_action"];
        let all = &s["pose published -> the action it causes, in the camera's hand"];
        assert_eq!(all["n"], 2);
        // 1,000 -> 560,000 with a query, 600,000 -> 640,000 without.
        assert_eq!(all["max_us"], 559.0);
        let excl = &s["the same, planner compute excluded"];
        assert_eq!(excl["max_us"], 59.0);
        // Nearest rank: the upper of two.
        assert_eq!(excl["p50_us"], 59.0);
        assert_eq!(s["actions after a planner query"], 1);
        assert_eq!(j["receives_without_a_traced_publisher"], 1);
        assert_eq!(j["worst_path_hop_p50_over_floor"], 2.0);
    }

    #[test]
    fn written_traces_read_back() {
        let dir = std::env::temp_dir().join(format!("vnt-hops-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        std::fs::write(dir.join("a-1-0.hops.csv"), "# vnt hop trace v1 node=a dropped=0\nP,robot/pose,1,2,3,4\nR,planner/goal,5,6,7,0\n").expect("write");
        let t = read_dir(&dir).expect("read");
        assert_eq!(t.len(), 1);
        assert_eq!(t[0].node, "a");
        assert_eq!(t[0].records[1], rec(Event::Receive, "planner/goal", 5, 6, 7, 0));
        std::fs::write(dir.join("b-1-0.hops.csv"), "# vnt hop trace v1 node=b dropped=0\nP,robot/pose,x,2,3,4\n").expect("write");
        let e = read_dir(&dir).err().expect("a bad seq is an error").to_string();
        assert!(e.contains("b-1-0.hops.csv: line 2: seq"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
