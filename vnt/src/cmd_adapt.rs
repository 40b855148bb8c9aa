//! `vnt demo --learn --world MAP.yaml`: the planner adapting to one building. The robot
//! explores the building (a frontier exploration of the map, replayed by the sim camera),
//! the controller scores a block of episodes with the shipped weights, drives training
//! episodes while the planner learns from the OctoMap + A* teacher's labels, and scores the
//! first block again. Prints (and writes `adapt.json`) the before/after figures.

use anyhow::Context as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The adaptation manifest, embedded like the demo's.
pub const ADAPT_MANIFEST: &str = include_str!("../../launch/adapt.toml");

#[derive(serde::Serialize)]
struct Block {
    episodes: usize,
    sr: f64,
    spl: f64,
}

fn block(results: &[serde_json::Value]) -> Block {
    let n = results.len().max(1) as f64;
    let sr = results.iter().filter(|r| r["success"].as_bool() == Some(true)).count() as f64 / n * 100.0;
    let spl = results.iter().map(|r| r["spl"].as_f64().unwrap_or(0.0)).sum::<f64>() / n * 100.0;
    Block { episodes: results.len(), sr, spl }
}

/// The exploration and the episode list `[scored block, training episodes, scored block
/// again]` for `world`, written into `run`.
struct Prepared {
    frames: usize,
    keyframes: usize,
    training: usize,
    /// The scored episodes' ids (their second run's are `ID-after`).
    scored: Vec<String>,
}

fn prepare(world: &Path, eval: usize, train: usize, run: &Path) -> anyhow::Result<Prepared> {
    let spec = world.display().to_string();
    let t0 = Instant::now();
    let mut bags = sim::bags::generate_map_bags(std::slice::from_ref(&spec), 1, 7, sim::bags::Budget::ByArea)?;
    pipeline::cache::select_keyframes(&mut bags, &perception::KeyframeConfig::default());
    let bag = &bags.bags[0];
    eprintln!("adapt: explored {} in {} frames, {} keyframes ({:.0} s)", spec, bag.poses.len(), bag.keyframes.len(), t0.elapsed().as_secs_f64());
    bags.save(&run.join("bags.json"))?;
    let t1 = Instant::now();
    let all = pipeline::bags::generate_episodes(&bags, eval, 8);
    anyhow::ensure!(all.episodes.len() == eval, "{spec}: {} episodes drawn, {eval} asked for", all.episodes.len());
    // Training episodes from seed streams of their own, drawn on every core.
    use rayon::prelude::*;
    let parts = rayon::current_num_threads().max(1);
    let training: Vec<sim::Episode> = (0..parts)
        .into_par_iter()
        .flat_map_iter(|p| {
            let n = train / parts + usize::from(p < train % parts);
            pipeline::bags::generate_episodes(&bags, n, 1_000 + p as u64).episodes.into_iter().map(move |e| sim::Episode { id: format!("{}-t{p}", e.id), ..e })
        })
        .collect();
    anyhow::ensure!(!training.is_empty(), "{spec}: no training episode could be drawn");
    eprintln!("adapt: {} scored and {} training episodes drawn ({:.0} s)", all.episodes.len(), training.len(), t1.elapsed().as_secs_f64());
    let again = all.episodes.iter().map(|e| sim::Episode { id: format!("{}-after", e.id), ..e.clone() });
    let episodes: Vec<sim::Episode> = all.episodes.iter().cloned().chain(training.iter().cloned()).chain(again).collect();
    pipeline::bags::EpisodeSet { episodes, ..all.clone() }.save(&run.join("episodes.json"))?;
    let scored = all.episodes.iter().map(|e| e.id.clone()).collect();
    Ok(Prepared { frames: bag.poses.len(), keyframes: bag.keyframes.len(), training: training.len(), scored })
}

pub fn adapt(a: crate::cmd_demo::DemoArgs) -> anyhow::Result<()> {
    let world = a.world.clone().context("--learn needs --world MAP.yaml (the building to adapt to)")?;
    let (eval, train) = (a.eval_episodes, a.train_episodes);
    anyhow::ensure!(eval > 0 && train > 0, "--eval-episodes and --train-episodes must be > 0");
    anyhow::ensure!(a.train_minutes > 0.0, "--train-minutes must be > 0");
    let run = launch::rundir::fresh_under(Path::new("runs/adapt"))?;
    let t0 = Instant::now();
    let Prepared { frames, keyframes, training: train, scored } = prepare(&world, eval, train, &run)?;
    let prepared_s = t0.elapsed().as_secs_f64();
    let mut plan = launch::parse(ADAPT_MANIFEST, "launch/adapt.toml (embedded)", Path::new("."), &launch::manifest::resolve_program)?;
    let labelled = format!("{}..={}", eval + 1, eval + train);
    let time_box = format!("{labelled}:{}", a.train_minutes * 60.0);
    let (spec, weights, encoder) = (world.display().to_string(), a.weights.display().to_string(), a.encoder.display().to_string());
    let (bags, episodes) = (run.join("bags.json").display().to_string(), run.join("episodes.json").display().to_string());
    for (node, flag, value) in [
        ("sim_camera", "--world", spec.as_str()),
        ("sim_camera", "--bags", bags.as_str()),
        ("controller", "--bags", bags.as_str()),
        ("controller", "--episodes", episodes.as_str()),
        ("encoder", "--weights", encoder.as_str()),
        ("planner", "--weights", weights.as_str()),
        ("planner", "--learn-goals", labelled.as_str()),
        ("teacher", "--label-goals", labelled.as_str()),
    ] {
        plan.set_arg(node, flag, value)?;
    }
    plan.push_args("controller", &["--time-box", time_box.as_str()])?;
    plan.push_args("planner", &a.learn_args.iter().map(String::as_str).collect::<Vec<_>>())?;
    // The launcher writes only into a directory of its own.
    let stack_dir = run.join("stack");
    plan.run_dir = Some(launch::RunDir::Exactly(stack_dir.clone()));
    let t1 = Instant::now();
    let code = crate::cmd_stack::run_plan(&plan)?;
    let stack_s = t1.elapsed().as_secs_f64();
    anyhow::ensure!(code == 0, "the adaptation stack exited with {code} (its files: {})", stack_dir.display());
    let read = |p: PathBuf| -> anyhow::Result<serde_json::Value> {
        Ok(serde_json::from_str(&std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?)?)
    };
    let results = read(stack_dir.join("results.json"))?;
    let eps = results["episodes"].as_array().cloned().unwrap_or_default();
    // Each result by its id: a scored episode, its second run, or the training block (as
    // much of it as its time box let run).
    let (mut b, mut f, mut t) = (vec![], vec![], vec![]);
    for r in eps {
        let id = r["id"].as_str().unwrap_or("");
        match id.strip_suffix("-after") {
            Some(first) if scored.iter().any(|s| s == first) => f.push(r),
            _ if scored.iter().any(|s| s == id) => b.push(r),
            _ => t.push(r),
        }
    }
    anyhow::ensure!(
        b.len() == eval && f.len() == eval,
        "{}: {} and {} of the {eval} scored episodes finished",
        stack_dir.join("results.json").display(),
        b.len(),
        f.len()
    );
    let stats = read(stack_dir.join("planner-stats.json"))?;
    let (before, during, after) = (block(&b), block(&t), block(&f));
    let learner = &stats["learner"];
    let summary = serde_json::json!({
        "world": spec,
        "exploration": {"frames": frames, "keyframes": keyframes},
        "episodes": {"scored": eval, "training": during.episodes, "training_drawn": train},
        "sr_before": before.sr, "spl_before": before.spl,
        "sr_after": after.sr, "spl_after": after.spl,
        "sr_training_episodes": during.sr,
        "minutes": {"all": (prepared_s + stack_s) / 60.0, "exploration_made": prepared_s / 60.0, "stack": stack_s / 60.0,
                    "training": learner["train_s"].as_f64().unwrap_or(0.0) / 60.0},
        "learner": learner,
        "weight_updates": stats["weight_updates"],
        "query_latency_us": {"without_learning": stats["query_latency"], "learning": stats["query_latency_learning"]},
        "run_dir": run.display().to_string(),
    });
    std::fs::write(run.join("adapt.json"), serde_json::to_string_pretty(&summary)?)?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(())
}
