//! `vnt demo --in-process`: the demo's episodes in this process, drawn.

use crate::bar;
use pipeline::bags::{BagSet, EpisodeSet};
use std::path::PathBuf;
#[derive(clap::Args)]
pub struct DemoArgs {
    /// Run the episodes in this process instead of as the multi-process stack (and draw them).
    #[arg(long)]
    pub in_process: bool,
    /// Number of validation episodes (in process: 20; the stack: the manifest's 3).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// The stack: which validation bag (and so which world) to replay and navigate.
    #[arg(long, default_value_t = 0)]
    pub bag: usize,
    /// Skip this many episodes of the fixed set first.
    #[arg(long, default_value_t = 0)]
    pub offset: usize,
    #[arg(long, default_value = "models/weights/vnt-pa-cpu.bpk")]
    pub weights: PathBuf,
    #[arg(long, default_value = "models/weights/encoder-patch-cnn-v1.bpk")]
    pub encoder: PathBuf,
    #[arg(long, default_value = "data/val_bags_v1.json")]
    pub bags: PathBuf,
    #[arg(long, default_value = "data/val_episodes_v1.json")]
    pub episode_set: PathBuf,
    /// Adapt to one building: explore `--world`, score a block of episodes, drive training
    /// episodes while the planner learns from the OctoMap + A* teacher, score the block again
    /// (`launch/adapt.toml`).
    #[arg(long)]
    pub learn: bool,
    /// With --learn: the building (a map_server YAML file or any world spec).
    #[arg(long)]
    pub world: Option<PathBuf>,
    /// With --learn: episodes scored before and after.
    #[arg(long, default_value_t = 20)]
    pub eval_episodes: usize,
    /// With --learn: training episodes drawn (driven while learning, until --train-minutes).
    #[arg(long, default_value_t = 400)]
    pub train_episodes: usize,
    /// With --learn: the training block's time budget.
    #[arg(long, default_value_t = 15.0)]
    pub train_minutes: f64,
    /// With --learn: more planner flags (`--learn-lr 3e-4`, ...), after `--`.
    #[arg(last = true)]
    pub learn_args: Vec<String>,
    /// Where the pictures (and, in-process, the table) go. Default: the stack run's own
    /// directory, or runs/demo with --in-process.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Encodes only the bags the chosen episodes use, runs them closed loop, prints each result
/// and the summary, and draws every path.
pub fn demo(a: DemoArgs) -> anyhow::Result<()> {
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from("runs/demo"));
    let dev = models::cpu_device();
    let model = models::planner::VntPa::load(&a.weights, &dev)?;
    let bags = BagSet::load(&a.bags)?;
    let all = EpisodeSet::load(&a.episode_set)?;
    let chosen: Vec<_> = all.episodes.iter().skip(a.offset).take(a.episodes.unwrap_or(20)).cloned().collect();
    anyhow::ensure!(!chosen.is_empty(), "no episodes selected from {}", a.episode_set.display());
    // Only the bags these episodes use.
    let mut used: Vec<usize> = chosen.iter().map(|e| e.bag).collect();
    used.sort_unstable();
    used.dedup();
    let sub = BagSet { bags: used.iter().map(|&k| bags.bags[k].clone()).collect(), ..bags.clone() };
    let eps = EpisodeSet {
        episodes: chosen
            .iter()
            .map(|e| {
                let mut e = e.clone();
                e.bag = used.iter().position(|&k| k == e.bag).unwrap_or(0);
                e
            })
            .collect(),
        ..all.clone()
    };
    let enc = models::encoder::PatchEncoder::load(&a.encoder, dev.clone())?;
    eprintln!("encoding {} keyframes of {} bags with {}", sub.bags.iter().map(|b| b.keyframes.len()).sum::<usize>(), sub.bags.len(), a.encoder.display());
    let cache = pipeline::cache::build_cache(&sub, &enc, false, &|_| {})?;
    let pb = bar(eps.episodes.len() as u64, "episodes");
    let traces = pipeline::eval::evaluate(&model, &eps, &sub, &cache, &Default::default(), &dev, &|n| pb.set_position(n as u64));
    pb.finish_and_clear();
    std::fs::create_dir_all(&out)?;
    for (ep, t) in eps.episodes.iter().zip(&traces) {
        let r = &t.result;
        println!(
            "{:<28} geodesic {:5.1} m  kappa {:4.2}  {}  SPL {:.2}  steps {:3}  final {:.2} m",
            ep.id,
            r.geodesic_m,
            r.kappa,
            if r.success { "SUCCESS" } else { "failure" },
            r.spl,
            r.steps,
            r.final_geodesic_m
        );
    }
    let drawn: Vec<_> = eps.episodes.iter().collect();
    let paths: Vec<&[sim::Pose2]> = traces.iter().map(|t| t.path.as_slice()).collect();
    pipeline::eval::draw_episodes(&sub, &drawn, &paths, &out)?;
    let results: Vec<_> = traces.iter().map(|t| t.result.clone()).collect();
    let table = sim::episodes::table(&results);
    let md = sim::episodes::table_markdown("VNT-PA (cpu, shipped)", &table);
    std::fs::write(out.join("table.md"), &md)?;
    println!("\n{md}\npaths: {}/<episode>.png (orange: expert, magenta: VNT-PA, blue: keyframes)", out.display());
    Ok(())
}
