use crate::bar;
use anyhow::Context;
use clap::Subcommand;
use pipeline::bags::{stats, BagSet};
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum DataCmd {
    /// Runs the keyframe filter over a bag file (in place) and prints the statistics.
    /// Pretrains the default depth encoder (masked patches) on random views of train worlds.
    PretrainEncoder(PretrainArgs),
    /// Encodes every keyframe of a bag file into a feature cache.
    Features {
        #[arg(long)]
        bags: PathBuf,
        /// Encoder weights: a `.bpk` for `patch-cnn-v1`, a PyTorch `.pth` for the ViTs.
        #[arg(long, default_value = "models/weights/encoder-patch-cnn-v1.bpk")]
        encoder: PathBuf,
        /// Which encoder: `patch-cnn-v1` (default), `defm-vit-s14` or `dinov2-vit-s14`.
        #[arg(long, default_value = "patch-cnn-v1")]
        encoder_kind: String,
        /// Output stem: writes STEM.json and STEM.f32.
        #[arg(long)]
        out: PathBuf,
        /// Encode every frame, not only keyframes (context extension).
        #[arg(long)]
        all_frames: bool,
    },
    /// Training samples: goals, query poses and expert action chunks.
    Samples {
        #[arg(long)]
        bags: PathBuf,
        #[arg(long, default_value_t = 12)]
        goals_per_bag: usize,
        /// Expert episodes per goal, and query poses taken along each.
        #[arg(long, default_value_t = 16)]
        starts_per_goal: usize,
        #[arg(long, default_value_t = 4)]
        poses_per_start: usize,
        #[arg(long, default_value_t = 3)]
        seed: u64,
        /// Fraction of the along-path query poses moved off the expert's path (random
        /// heading, up to --perturb-m per axis) and relabelled by the expert from there.
        #[arg(long, default_value_t = 0.0)]
        perturb: f64,
        #[arg(long, default_value_t = 0.5)]
        perturb_m: f64,
        #[arg(long)]
        out: PathBuf,
    },
    /// DAgger: runs a trained planner closed loop on training goals and appends the poses it
    /// reached, labelled by the expert, to those goals' queries (writes a new sample file).
    Dagger(DaggerArgs),
    /// Joins sample files made over the same bag file; a goal present in several is kept
    /// once, from the first file that has it.
    Merge {
        #[arg(required = true, num_args = 1..)]
        inputs: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Averages planner checkpoints of one run (same config) into one weights file; its
    /// sidecar `OUT.json` is the last input's training record plus `averaged_from`.
    Average {
        #[arg(required = true, num_args = 2..)]
        inputs: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
    Keyframes {
        #[arg(long)]
        bags: PathBuf,
        #[arg(long, default_value_t = 16)]
        grid: usize,
        #[arg(long, default_value_t = 10)]
        eta: usize,
        #[arg(long)]
        voxel: Option<f64>,
        #[arg(long)]
        dir_bins: Option<usize>,
        /// Only the first N bags, and do not write the file (for calibration).
        #[arg(long)]
        dry_run: Option<usize>,
    },
}

#[derive(clap::Args)]
pub struct DaggerArgs {
    /// The planner to roll out; its config is read beside it.
    #[arg(long, default_value = "models/weights/vnt-pa-cpu.bpk")]
    pub weights: PathBuf,
    /// The sample file to extend (its goals give the contexts and goals).
    #[arg(long)]
    pub samples: PathBuf,
    #[arg(long, default_value = "data/cache/train_bags.json")]
    pub bags: PathBuf,
    #[arg(long, default_value = "data/cache/features-train")]
    pub features: PathBuf,
    #[arg(long, default_value_t = 2000)]
    pub goals: usize,
    #[arg(long, default_value_t = 1)]
    pub starts_per_goal: usize,
    #[arg(long, default_value_t = 16)]
    pub keep_per_rollout: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Roll out under the decoding guard, as the planner is deployed (rounds 1-3 were
    /// rolled out without it, so it is off by default and their commands rebuild them).
    #[arg(long)]
    pub guard: bool,
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(clap::Args)]
pub struct PretrainArgs {
    #[arg(long, default_value_t = 1500)]
    pub steps: usize,
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    #[arg(long, default_value_t = 2e-3)]
    pub lr: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Train worlds to draw random views from.
    #[arg(long, default_value_t = 100)]
    pub worlds: u32,
    #[arg(long, default_value = "models/weights/encoder-patch-cnn-v1.bpk")]
    pub out: PathBuf,
    /// Pretraining loss per step.
    #[arg(long, default_value = "models/weights/encoder-pretrain.csv")]
    pub metrics: PathBuf,
}

pub fn run(cmd: DataCmd) -> anyhow::Result<()> {
    match cmd {
        DataCmd::PretrainEncoder(a) => pretrain(a)?,
        DataCmd::Features { bags, encoder, encoder_kind, out, all_frames } => {
            let set = BagSet::load(&bags)?;
            let enc = models::encoder::load_by_name(&encoder_kind, &encoder, models::cpu_device())?;
            let pb = bar(set.bags.len() as u64, "features");
            let cache = pipeline::cache::build_cache(&set, enc.as_ref(), all_frames, &|n| pb.set_position(n as u64))?;
            pb.finish();
            cache.save(&out)?;
            println!("{}", serde_json::json!({"entries": cache.index.poses.len(), "encoder": cache.index.encoder, "bytes": cache.data.len() * 4}));
        }
        DataCmd::Dagger(a) => dagger(a)?,
        DataCmd::Merge { inputs, out } => {
            let sets = inputs.iter().map(|p| Ok((p.display().to_string(), pipeline::samples::SampleSet::load(p)?))).collect::<anyhow::Result<Vec<_>>>()?;
            let (m, dropped) = pipeline::samples::SampleSet::merge(sets)?;
            m.save(&out)?;
            println!("{}", serde_json::json!({"goals": m.goals.len(), "queries": m.queries(), "repeated_goals_dropped": dropped}));
        }
        DataCmd::Average { inputs, out } => average(&inputs, &out)?,
        DataCmd::Samples { bags, goals_per_bag, starts_per_goal, poses_per_start, seed, perturb, perturb_m, out } => {
            if !(0.0..=1.0).contains(&perturb) {
                anyhow::bail!("--perturb must be a fraction in [0, 1], got {perturb}");
            }
            let set = BagSet::load(&bags)?;
            let cfg =
                pipeline::samples::SampleConfig { goals_per_bag, starts_per_goal, poses_per_start, perturb_fraction: perturb, perturb_m, ..Default::default() };
            let pb = bar(set.worlds as u64, "samples");
            let s = pipeline::samples::generate_samples(&set, &cfg, seed, &|n| pb.set_position(n as u64));
            pb.finish();
            s.save(&out)?;
            println!("{}", serde_json::json!({"goals": s.goals.len(), "queries": s.queries()}));
        }
        DataCmd::Keyframes { bags, grid, eta, voxel, dir_bins, dry_run } => {
            let mut set = BagSet::load(&bags)?;
            let mut cfg = perception::KeyframeConfig { grid, eta, ..Default::default() };
            if let Some(v) = voxel {
                cfg.voxel_m = v;
            }
            if let Some(d) = dir_bins {
                cfg.direction_bins = d;
            }
            if let Some(n) = dry_run {
                set.bags.truncate(n);
                pipeline::cache::select_keyframes(&mut set, &cfg);
                println!("{}", serde_json::to_string(&stats(&set, None))?);
                return Ok(());
            }
            let pb = bar(1, "keyframes");
            pipeline::cache::select_keyframes(&mut set, &cfg);
            pb.finish();
            set.save(&bags).with_context(|| format!("writing {}", bags.display()))?;
            println!("{}", serde_json::to_string_pretty(&stats(&set, None))?);
        }
    }
    Ok(())
}

fn pretrain(a: PretrainArgs) -> anyhow::Result<()> {
    use sim::procgen::{generate, ProcgenConfig, Split};
    use sim::rng::Rng;
    use std::io::Write;
    let worlds: Vec<(sim::World, sim::NavGrid)> = (0..a.worlds.min(40))
        .map(|i| {
            let w = generate(Split::Train, i * (a.worlds / a.worlds.min(40)).max(1), &ProcgenConfig::default());
            let n = w.nav_grid(sim::ROBOT_RADIUS_M);
            (w, n)
        })
        .collect();
    let renderer = sim::DepthRenderer::new(sim::CameraConfig::default());
    let dev = models::cpu_device().autodiff();
    let cfg = models::encoder::PatchEncoderConfig::default();
    if let Some(p) = a.out.parent() {
        std::fs::create_dir_all(p)?;
    }
    let mut csv = std::fs::File::create(&a.metrics).with_context(|| format!("creating {}", a.metrics.display()))?;
    writeln!(csv, "step,loss")?;
    let pb = bar(a.steps as u64, "pretrain");
    let model = models::encoder::pretrain(
        &cfg,
        &dev,
        a.steps,
        a.lr,
        a.seed,
        |step| {
            let mut rng = Rng::derive(a.seed, step as u64);
            (0..a.batch)
                .map(|_| {
                    let (w, nav) = &worlds[rng.below(worlds.len())];
                    let comp = nav.largest_component().unwrap_or(0);
                    let p = sim::episodes::random_free_point(nav, comp, &mut rng).unwrap_or((0.0, 0.0));
                    renderer.render(w, p.0, p.1, rng.range(-3.2, 3.2), None).depth_m
                })
                .collect()
        },
        |step, loss| {
            let _ = writeln!(csv, "{},{loss:.6}", step + 1);
            pb.set_position(step as u64 + 1);
            if step % 50 == 0 {
                pb.set_message(format!("loss {loss:.4}"));
            }
        },
    );
    pb.finish();
    let enc = models::encoder::PatchEncoder::from_model(model, cfg, models::cpu_device());
    enc.save(&a.out)?;
    println!("{}", serde_json::json!({"out": a.out, "steps": a.steps}));
    Ok(())
}

fn dagger(a: DaggerArgs) -> anyhow::Result<()> {
    let dev = models::cpu_device();
    let model = models::planner::VntPa::load(&a.weights, &dev)?;
    let samples = pipeline::samples::SampleSet::load(&a.samples)?;
    if samples.horizon != model.config.horizon {
        anyhow::bail!("{}: horizon {} but the planner {} decodes {}", a.samples.display(), samples.horizon, a.weights.display(), model.config.horizon);
    }
    let bags = BagSet::load(&a.bags)?;
    let cache = pipeline::cache::FeatureCache::load(&a.features)?;
    if let Some(g) = samples.goals.iter().find(|g| g.bag >= cache.index.bags.len() || g.bag >= bags.bags.len()) {
        anyhow::bail!(
            "{}: goal of bag {} but {} has {} bags and {} has {}",
            a.samples.display(),
            g.bag,
            a.bags.display(),
            bags.bags.len(),
            a.features.display(),
            cache.index.bags.len()
        );
    }
    let cfg = pipeline::dagger::DaggerConfig {
        goals: a.goals,
        starts_per_goal: a.starts_per_goal,
        keep_per_rollout: a.keep_per_rollout,
        seed: a.seed,
        guard: a.guard,
        ..Default::default()
    };
    let pb = bar(a.goals.min(samples.goals.len()) as u64, "dagger");
    let t = std::time::Instant::now();
    let (merged, stats) = pipeline::dagger::collect(&model, &samples, &bags, &cache, &cfg, &dev, &|n| pb.set_position(n as u64));
    pb.finish();
    merged.save(&a.out)?;
    println!(
        "{}",
        serde_json::json!({"rollouts": stats.rollouts, "train_success_rate": stats.successes as f64 / stats.rollouts.max(1) as f64, "timeouts": stats.timeouts, "added_queries": stats.added_queries, "goals_extended": stats.goals_extended, "queries": merged.queries(), "wall_s": t.elapsed().as_secs_f64()})
    );
    Ok(())
}

fn average(inputs: &[PathBuf], out: &std::path::Path) -> anyhow::Result<()> {
    use models::burn::module::Module;
    let dev = models::cpu_device();
    let mut nets: Vec<models::planner::VntPa> = vec![];
    for p in inputs {
        let net = models::planner::VntPa::load(p, &dev)?;
        if let Some(first) = nets.first() {
            anyhow::ensure!(
                net.config == first.config,
                "{}: planner config {} differs from that of {} ({})",
                p.display(),
                net.config.name,
                inputs[0].display(),
                first.config.name
            );
        }
        nets.push(net);
    }
    let cfg = nets.first().map(|n| n.config.name.clone()).unwrap_or_default();
    let mean = models::average::average(nets).with_context(|| format!("averaging {} checkpoints", inputs.len()))?;
    let last = inputs.last().context("no inputs")?;
    let sidecar = models::planner::sidecar_of(last);
    let mut record: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&sidecar).with_context(|| format!("{}", sidecar.display()))?)
        .with_context(|| format!("{}", sidecar.display()))?;
    record["averaged_from"] = serde_json::json!(inputs.iter().map(|p| p.display().to_string()).collect::<Vec<_>>());
    mean.save_file(out).map_err(|e| anyhow::anyhow!("{}: {e:?}", out.display()))?;
    let side = out.with_extension("json");
    std::fs::write(&side, serde_json::to_string(&record)?).with_context(|| format!("{}", side.display()))?;
    println!("{}", serde_json::json!({"averaged": inputs.len(), "out": out.display().to_string(), "config": cfg}));
    Ok(())
}
