use anyhow::Context as _;
use clap::Subcommand;
use models::burn;
use sim::procgen::{generate, ProcgenConfig, Split};
use sim::{CameraConfig, DepthRenderer, Pose2, ROBOT_RADIUS_M};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Subcommand)]
pub enum BenchCmd {
    /// Keyframe filter (us / frame) and encoder (ms / frame) on one core.
    Perception {
        #[arg(long, default_value_t = 200)]
        frames: usize,
        #[arg(long, default_value = "models/weights/encoder-patch-cnn-v1.bpk")]
        encoder: std::path::PathBuf,
        /// DeFM's `defm_vit_s14.pth`; without it the ViT is timed with random weights.
        #[arg(long)]
        defm: Option<std::path::PathBuf>,
        /// Frames for the ViT (about half a second each on a CPU core).
        #[arg(long, default_value_t = 8)]
        vit_frames: usize,
    },
    /// Planner decision latency at 50 / 100 / 300 / 838 / 1000 context frames: a new goal
    /// (goal-aware context and read-out cache built), and a decision from the cached context
    /// (with and without the read-out keys and values cached).
    Planner {
        #[arg(long, default_value_t = 5)]
        repeats: usize,
    },
    /// One training step of the planner (forward, backward, AdamW) on a synthetic batch of
    /// the training run's shapes, and the forward passes of its stages apart.
    Train {
        #[arg(long, default_value = "cpu-rv")]
        config: String,
        /// Contexts (goals) per batch.
        #[arg(long, default_value_t = 8)]
        contexts: usize,
        /// Keyframes of the longest context: every context is padded to it.
        #[arg(long, default_value_t = 160)]
        keyframes: usize,
        /// Keyframes of the other contexts (the rest is padding), as in a batch of bags
        /// of different lengths.
        #[arg(long, default_value_t = 110)]
        mean_keyframes: usize,
        #[arg(long, default_value_t = 96)]
        queries: usize,
        #[arg(long, default_value_t = 5)]
        steps: usize,
        /// The architecture (`vnt train --arch`): vnt, causal, lstm or sru.
        #[arg(long, default_value = "vnt")]
        arch: String,
    },
    /// A frame's trip between two processes in parts (payload write, publish call, hop to
    /// the subscriber's hand, read), p50 / p99 / max, over iceoryx2 (event-driven and
    /// polling), zenoh on loopback and a Unix-socket copy, 24 B to 16 MB at 30 Hz, 100 Hz and
    /// flat out, beside the floor of a futex and a spinning hand-over between two processes.
    Ipc(crate::bench_ipc::IpcArgs),
    /// The subscribing process of `bench ipc` (started by it).
    #[command(hide = true)]
    IpcPeer(crate::bench_ipc::PeerArgs),
    /// This machine's fp32 matmul throughput: a 1024-square product (the peak) and the
    /// planner's own products, through `gemm` and through Burn flex, on 1 and all threads.
    Matmul {
        #[arg(long, default_value_t = 5)]
        repeats: usize,
    },
    /// Latency of every hop and end to end inside the running demo stack.
    Stack(crate::bench_stack::BenchStackArgs),
    /// What a training batch pads to on a real sample set, with and without length buckets
    /// (`vnt train --length-buckets`): keyframes padded and real, and the map encoder's
    /// attention size (sum of n^2), per batch.
    Batches {
        #[arg(long, default_value = "data/cache/samples-mix-ps.json")]
        samples: PathBuf,
        /// The feature cache's stem (only its index, `STEM.json`, is read).
        #[arg(long, default_value = "data/cache/features-mix")]
        features: PathBuf,
        #[arg(long, default_value_t = 8)]
        contexts: usize,
        /// 0: every keyframe.
        #[arg(long, default_value_t = 1000)]
        max_keyframes: usize,
        #[arg(long, default_value_t = 4000)]
        batches: usize,
    },
    /// Depth frames per second on one core and exploration runs per minute.
    Sim {
        #[arg(long, default_value_t = 3000)]
        frames: usize,
        #[arg(long, default_value_t = 3)]
        runs: usize,
    },
}

pub fn run(cmd: BenchCmd) -> anyhow::Result<()> {
    match cmd {
        BenchCmd::Perception { frames, encoder, defm, vit_frames } => {
            // One core, as the figures are quoted: Burn's CPU kernels run on the installed pool.
            let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
            pool.install(|| bench_perception(frames, &encoder, defm.as_deref(), vit_frames))?
        }
        BenchCmd::Planner { repeats } => bench_planner(repeats)?,
        BenchCmd::Train { config, contexts, keyframes, mean_keyframes, queries, steps, arch } => {
            bench_train(&config, &arch, contexts, keyframes, mean_keyframes, queries, steps)?
        }
        BenchCmd::Matmul { repeats } => crate::bench_matmul::bench_matmul(repeats)?,
        BenchCmd::Batches { samples, features, contexts, max_keyframes, batches } => bench_batches(&samples, &features, contexts, max_keyframes, batches)?,
        BenchCmd::Stack(a) => crate::bench_stack::bench_stack(a)?,
        BenchCmd::Ipc(a) => crate::bench_ipc::bench_ipc(a)?,
        BenchCmd::IpcPeer(a) => crate::bench_ipc::peer_main(a)?,
        BenchCmd::Sim { frames, runs } => {
            let world = generate(Split::Val, 0, &ProcgenConfig::default());
            let nav = world.nav_grid(ROBOT_RADIUS_M);
            let comp = nav.largest_component().ok_or_else(|| anyhow::anyhow!("no free space"))?;
            let mut rng = sim::rng::Rng::new(1);
            let poses: Vec<Pose2> = (0..256)
                .filter_map(|_| {
                    sim::episodes::random_free_point(&nav, comp, &mut rng).map(|p| Pose2::new(p.0, p.1, rng.range(-std::f64::consts::PI, std::f64::consts::PI)))
                })
                .collect();
            let r = DepthRenderer::new(CameraConfig::default());
            let t = Instant::now();
            let mut checksum = 0.0f64;
            for k in 0..frames {
                let p = poses[k % poses.len()];
                checksum += r.render(&world, p.x, p.y, p.heading, None).depth_m[1000] as f64;
            }
            let fps = frames as f64 / t.elapsed().as_secs_f64();
            let t = Instant::now();
            let mut frames_total = 0;
            for k in 0..runs {
                let p = poses[k % poses.len()];
                frames_total += sim::explore::explore(&world, &nav, &r, p, &Default::default()).poses.len();
            }
            let rpm = runs as f64 / t.elapsed().as_secs_f64() * 60.0;
            println!(
                "{}",
                serde_json::json!({"bench": "sim", "width": 272, "height": 160, "frames_per_second_one_core": fps,
                    "exploration_runs_per_minute_one_core": rpm, "frames_per_run": frames_total as f64 / runs as f64, "checksum": checksum})
            );
        }
    }
    Ok(())
}

fn bench_perception(frames: usize, encoder: &std::path::Path, defm: Option<&std::path::Path>, vit_frames: usize) -> anyhow::Result<()> {
    use models::encoder::FrameEncoder;
    let world = generate(Split::Val, 0, &ProcgenConfig::default());
    let nav = world.nav_grid(ROBOT_RADIUS_M);
    let comp = nav.largest_component().ok_or_else(|| anyhow::anyhow!("no free space"))?;
    let mut rng = sim::rng::Rng::new(2);
    let r = DepthRenderer::new(CameraConfig::default());
    let mut imgs: Vec<(Pose2, Vec<f32>)> = vec![];
    for _ in 0..frames {
        if let Some(p) = sim::episodes::random_free_point(&nav, comp, &mut rng) {
            let pose = Pose2::new(p.0, p.1, rng.range(-3.1, 3.1));
            imgs.push((pose, r.render(&world, pose.x, pose.y, pose.heading, None).depth_m));
        }
    }
    let k = r.config.intrinsics;
    let mut filt = perception::KeyframeFilter::new(Default::default());
    let t = Instant::now();
    let mut kept = 0;
    for (i, (p, d)) in imgs.iter().enumerate() {
        kept += filt.offer(i as u64, &k, d, [p.x, p.y, 0.6, p.heading])?.keep as usize;
    }
    let filter_us = t.elapsed().as_secs_f64() / imgs.len() as f64 * 1e6;
    let enc = models::encoder::PatchEncoder::load(encoder, models::cpu_device())?;
    let t = Instant::now();
    for (_, d) in &imgs {
        enc.encode(&[d.as_slice()])?;
    }
    let enc_ms = t.elapsed().as_secs_f64() / imgs.len() as f64 * 1e3;
    let t = Instant::now();
    for c in imgs.chunks(32) {
        let refs: Vec<&[f32]> = c.iter().map(|(_, d)| d.as_slice()).collect();
        enc.encode(&refs)?;
    }
    let enc_batched_ms = t.elapsed().as_secs_f64() / imgs.len() as f64 * 1e3;
    let cfg = models::encoder::vit::VitConfig::defm_vit_s14();
    let vit = match defm {
        Some(p) => models::encoder::vit::VitEncoder::load_pth(&cfg, p, models::cpu_device())?,
        None => models::encoder::vit::VitEncoder::random(&cfg, models::cpu_device()),
    };
    let n_vit = vit_frames.clamp(1, imgs.len());
    vit.encode(&[imgs[0].1.as_slice()])?; // warm-up: first-call allocations
    let t = Instant::now();
    for (_, d) in &imgs[..n_vit] {
        vit.encode(&[d.as_slice()])?;
    }
    let vit_ms = t.elapsed().as_secs_f64() / n_vit as f64 * 1e3;
    println!(
        "{}",
        serde_json::json!({"bench": "perception", "frames": imgs.len(), "keyframe_filter_us_per_frame": filter_us, "kept": kept,
            "encoder": enc.name(), "encoder_ms_per_frame": enc_ms, "encoder_ms_per_frame_batch32": enc_batched_ms,
            "vit": vit.name(), "vit_frames": n_vit, "vit_ms_per_frame": vit_ms,
            "rayon_threads": rayon::current_num_threads()})
    );
    Ok(())
}

fn bench_planner(repeats: usize) -> anyhow::Result<()> {
    // Both CPU backends side by side when the binary is built with `--features ndarray` (with
    // `--release` for ndarray's timings: the dev profile builds it at opt-level 1).
    #[allow(unused_mut)]
    let mut backends = vec![("flex", models::BackendChoice::Flex)];
    #[cfg(feature = "ndarray")]
    backends.push(("ndarray", models::BackendChoice::NdArray));
    let mut rows = vec![];
    for (backend, choice) in backends {
        let dev = choice.device();
        bench_planner_on(&dev, backend, repeats, &mut rows);
    }
    let peak = crate::bench_matmul::measured_peak_gflops();
    println!(
        "{}",
        serde_json::json!({"bench": "planner", "device": "cpu", "rayon_threads": rayon::current_num_threads(), "peak_gflops_measured": peak, "rows": rows})
    );
    Ok(())
}

fn bench_planner_on(dev: &models::burn::tensor::Device, backend: &str, repeats: usize, rows: &mut Vec<serde_json::Value>) {
    use models::burn::prelude::*;
    use models::config::PlannerConfig;
    use models::planner::{ContextInput, QueryInput, VntPa};
    let dev = dev.clone();
    for cfg in [PlannerConfig::cpu(), PlannerConfig::cpu_rv(), PlannerConfig::paper()] {
        dev.seed(0);
        let m = VntPa::new(&cfg, &dev);
        let params = burn::module::Module::num_params(&m);
        for n in [50usize, 100, 300, 838, 1000] {
            let ctx = ContextInput {
                tokens: Tensor::random([n, 256, cfg.d_token], burn::tensor::Distribution::Normal(0.0, 1.0), &dev),
                poses: Tensor::random([1, n, 3], burn::tensor::Distribution::Uniform(-10.0, 10.0), &dev),
                order: Tensor::zeros([1, n], &dev),
                pad: Tensor::from_data(TensorData::new(vec![false; n], [1, n]), &dev),
                goal: Tensor::zeros([1, 2], &dev),
            };
            let q = QueryInput { robot: Tensor::ones([1, 1, 3], &dev), features: Tensor::ones([1, 1, 3], &dev) };
            let time = |f: &dyn Fn()| {
                f();
                let t = Instant::now();
                for _ in 0..repeats {
                    f();
                }
                t.elapsed().as_secs_f64() / repeats as f64 * 1e3
            };
            // A new goal: the goal-aware context and its read-out keys and values, as the
            // planner node and `vnt eval` build them, then one decision.
            let full = time(&|| {
                let gc = m.with_read_cache(m.goal_context(&ctx));
                let z = m.read(&gc, &q);
                let d = z.dims()[2];
                m.decode_greedy(z.reshape([1, d]));
            });
            let gc = m.goal_context(&ctx);
            // The path before the read-out cache: every decision projects the memory again.
            let cached_no_kv = time(&|| {
                let z = m.read(&gc, &q);
                let d = z.dims()[2];
                m.decode_greedy(z.reshape([1, d]));
            });
            let gc = m.with_read_cache(gc);
            let cached = time(&|| {
                let z = m.read(&gc, &q);
                let d = z.dims()[2];
                m.decode_greedy(z.reshape([1, d]));
            });
            let fl = models::flops::forward(
                &cfg,
                &models::flops::Shapes { real_keyframes: vec![n], padded_keyframes: vec![n], queries: 1, tokens_per_keyframe: 256 },
            );
            rows.push(serde_json::json!({"backend": backend, "config": cfg.name, "params": params, "context_frames": n,
                "decision_ms_full": full, "decision_ms_cached_context": cached, "decision_ms_cached_context_no_kv_cache": cached_no_kv,
                "full_gflop": fl.total() / 1e9, "full_gflops_achieved": fl.total() / full / 1e6}));
        }
    }
}

/// A host batch of `b` contexts (the first `n` keyframes long, the others `mean_n`), `q`
/// queries each, filled with fixed pseudo-random values.
fn synthetic_host_batch(b: usize, n: usize, mean_n: usize, q: usize, h: usize, dim: usize) -> pipeline::train::HostBatch {
    use models::config::SCAN_RAYS;
    let mut rng = sim::rng::Rng::new(3);
    let mut fill = |len: usize, lo: f64, hi: f64| -> Vec<f32> { (0..len).map(|_| rng.range(lo, hi) as f32).collect() };
    let real = |bi: usize| if bi == 0 { n } else { mean_n };
    pipeline::train::HostBatch {
        b,
        n,
        q,
        tokens: fill(b * n * 256 * dim, -2.0, 2.0),
        poses: fill(b * n * 3, -10.0, 10.0),
        order: (0..b * n).map(|k| (k % n) as f32).collect(),
        pad: (0..b * n).map(|k| k % n >= real(k / n)).collect(),
        goal: fill(b * 2, -10.0, 10.0),
        robot: fill(b * q * 3, -10.0, 10.0),
        features: fill(b * q * 3, -1.0, 1.0),
        actions: (0..b * q * h).map(|k| (k * 7 % 4) as i64).collect(),
        horizon: h,
        kf_geo: fill(b * n, 0.0, 2.0),
        kf_w: (0..b * n).map(|k| if k % n < real(k / n) { 1.0 } else { 0.0 }).collect(),
        q_geo: fill(b * q, 0.0, 2.0),
        q_w: vec![1.0; b * q],
        q_scan: fill(b * q * SCAN_RAYS, 0.0, 1.0),
        q_scan_w: vec![1.0; b * q],
    }
}

fn bench_train(config: &str, arch: &str, b: usize, n: usize, mean_n: usize, q: usize, steps: usize) -> anyhow::Result<()> {
    use models::burn::optim::{AdamWConfig, GradientsParams};
    use models::burn::prelude::*;
    use models::config::SCAN_RAYS;
    use models::planner::{AuxTargets, ContextInput, QueryInput, VntPa};
    // `vnt train`'s defaults for the other choices.
    let cfg = crate::cmd_train::planner_config(config, "pose", arch, "fourier")?;
    anyhow::ensure!(b >= 1 && q >= 1 && steps >= 1, "--contexts, --queries and --steps must be >= 1");
    anyhow::ensure!((1..=n).contains(&mean_n), "--mean-keyframes {mean_n} must be in 1..=--keyframes {n}");
    let dev = models::cpu_device().autodiff();
    dev.seed(0);
    let mut model = VntPa::new(&cfg, &dev);
    let mut optim = AdamWConfig::new().with_beta_1(0.9).with_beta_2(0.95).with_weight_decay(0.05).init();
    // The first context is the longest; the others hold `mean_n` keyframes and padding.
    let real = |bi: usize| if bi == 0 { n } else { mean_n };
    let pad: Vec<bool> = (0..b).flat_map(|bi| (0..n).map(move |j| j >= real(bi))).collect();
    let uniform = |shape: Vec<usize>, lo: f64, hi: f64| Tensor::<3>::random(shape, burn::tensor::Distribution::Uniform(lo, hi), &dev);
    let ctx = ContextInput {
        tokens: Tensor::random([b * n, 256, cfg.d_token], burn::tensor::Distribution::Normal(0.0, 1.0), &dev),
        poses: uniform(vec![b, n, 3], -10.0, 10.0),
        order: Tensor::<1, Int>::arange(0..n as i64, &dev).float().reshape([1, n]).expand([b, n]),
        pad: Tensor::from_data(TensorData::new(pad, [b, n]), &dev),
        goal: Tensor::random([b, 2], burn::tensor::Distribution::Uniform(-10.0, 10.0), &dev),
    };
    let qi = QueryInput { robot: uniform(vec![b, q, 3], -10.0, 10.0), features: uniform(vec![b, q, 3], -1.0, 1.0) };
    let actions = Tensor::<2, Int>::random([b * q, cfg.horizon], burn::tensor::Distribution::Uniform(0.0, 4.0), &dev);
    let aux = AuxTargets {
        map: Tensor::random([b, n], burn::tensor::Distribution::Uniform(0.0, 2.0), &dev),
        map_weight: Tensor::ones([b, n], &dev),
        query: Tensor::random([b, q], burn::tensor::Distribution::Uniform(0.0, 2.0), &dev),
        query_weight: Tensor::ones([b, q], &dev),
        scan: uniform(vec![b, q, SCAN_RAYS], 0.0, 1.0),
        scan_weight: Tensor::ones([b, q], &dev),
    };
    let time = |f: &mut dyn FnMut()| {
        f();
        let t = Instant::now();
        for _ in 0..steps {
            f();
        }
        t.elapsed().as_secs_f64() / steps as f64 * 1e3
    };
    // The stages' forward passes alone, on the autodiff device: each also builds and drops an
    // unused autodiff graph, which costs more than the compute here (about three times the
    // same pass inside a training step), so compare them with each other, and read the step's costs from `step_phases_ms`.
    let summarize_all_ms = time(&mut || {
        model.summarize(ctx.tokens.clone()).into_data();
    });
    let summarize_ms = time(&mut || {
        model.summarize_context(&ctx).into_data();
    });
    let goal_context_ms = time(&mut || {
        model.goal_context(&ctx).memory.into_data();
    });
    let gc = model.goal_context(&ctx);
    let read_ms = time(&mut || {
        model.read(&gc, &qi).into_data();
    });
    let forward_ms = time(&mut || {
        pipeline::train::step_loss(&model, &ctx, &qi, actions.clone(), &aux, 2.0, None).loss.into_data();
    });
    // The step's phases timed inside each step (see above: "step minus forward" came out
    // negative).
    let mut phases = [0.0f64; 3];
    for i in 0..=steps {
        let t0 = Instant::now();
        let out = pipeline::train::step_loss(&model, &ctx, &qi, actions.clone(), &aux, 2.0, None);
        let t1 = Instant::now();
        let grads = GradientsParams::from_grads(out.loss.backward(), &model);
        let t2 = Instant::now();
        model = optim.step(1e-4, model.clone(), grads);
        let t3 = Instant::now();
        // The first step warms up, as in `time`.
        if i > 0 {
            for (p, d) in phases.iter_mut().zip([t1 - t0, t2 - t1, t3 - t2]) {
                *p += d.as_secs_f64() * 1e3 / steps as f64;
            }
        }
    }
    let step_ms: f64 = phases.iter().sum();
    // The training loop's own step (`pipeline::train::step_grads`), from a host batch of the
    // same shapes, as one graph and with one data-parallel worker per rayon thread.
    let hb = synthetic_host_batch(b, n, mean_n, q, cfg.horizon, cfg.d_token);
    let mut by_workers = serde_json::Map::new();
    let threads = rayon::current_num_threads();
    for workers in if threads > 1 { vec![1, threads] } else { vec![1] } {
        let ms = time(&mut || {
            let g = pipeline::train::step_grads(&model, hb.clone(), workers, 2.0, &dev, 256, cfg.d_token);
            model = optim.step(1e-4, model.clone(), g.grads);
        });
        by_workers.insert(workers.to_string(), serde_json::json!(ms));
    }
    // What `vnt train` adds to every step to catch a non-finite update before it is saved.
    let weight_check_ms = time(&mut || {
        std::hint::black_box(models::params::non_finite_elements(&model));
    });
    // The FLOP floor: the step's matmuls on the real keyframes only (no padding), at the
    // machine's measured peak.
    let reals: Vec<usize> = (0..b).map(real).collect();
    let shapes = |padded: Vec<usize>| models::flops::Shapes { real_keyframes: reals.clone(), padded_keyframes: padded, queries: q, tokens_per_keyframe: 256 };
    let unpadded = models::flops::forward(&cfg, &shapes(reals.clone()));
    let padded = models::flops::forward(&cfg, &shapes(vec![n; b]));
    let peak = crate::bench_matmul::measured_peak_gflops();
    let floor_ms = unpadded.training_step() / peak / 1e6;
    let best_ms = by_workers.values().filter_map(|v| v.as_f64()).fold(step_ms, f64::min);
    let gflops = |fl: f64, ms: f64| fl / ms / 1e6;
    println!(
        "{}",
        serde_json::json!({"bench": "train", "config": cfg.name, "arch": arch, "backend": "flex", "rayon_threads": threads,
            "forward_flop_unpadded": unpadded, "forward_flop_padded_one_graph": padded,
            "step_gflop_unpadded": unpadded.training_step() / 1e9, "peak_gflops_measured": peak, "floor_ms": floor_ms,
            "best_step_ms": best_ms, "best_step_over_floor": best_ms / floor_ms, "contexts_per_second": b as f64 / best_ms * 1e3,
            "gflops_achieved": {"step_one_graph": gflops(padded.training_step(), step_ms), "forward_one_graph": gflops(padded.total(), phases[0]),
                "backward_one_graph": gflops(2.0 * padded.total(), phases[1]), "best_step_unpadded_work": gflops(unpadded.training_step(), best_ms)},
            "contexts": b, "keyframes_padded": n, "keyframes_mean_other": mean_n, "queries_per_context": q, "steps": steps,
            "forward_ms": {"summarize_padded_rows_too": summarize_all_ms, "summarize": summarize_ms, "goal_context_incl_summarize": goal_context_ms, "read": read_ms, "loss_incl_all": forward_ms},
            "step_ms": step_ms, "step_phases_ms": {"forward": phases[0], "backward": phases[1], "optimizer": phases[2]},
            "training_loop_step_ms_by_workers": by_workers, "weight_check_ms": weight_check_ms,
            "queries_per_second": (b * q) as f64 / step_ms * 1e3})
    );
    Ok(())
}

fn bench_batches(samples: &std::path::Path, features: &std::path::Path, b: usize, max_keyframes: usize, batches: usize) -> anyhow::Result<()> {
    anyhow::ensure!(b > 0 && batches > 0, "--contexts and --batches must be at least 1");
    let index_path = features.with_extension("json");
    let text = std::fs::read_to_string(&index_path).with_context(|| format!("{}", index_path.display()))?;
    let index: pipeline::cache::CacheIndex = serde_json::from_str(&text).with_context(|| format!("{}", index_path.display()))?;
    let set = pipeline::samples::SampleSet::load(samples)?;
    anyhow::ensure!(!set.goals.is_empty(), "{}: no goals", samples.display());
    let cap = |n: usize| if max_keyframes > 0 { n.min(max_keyframes) } else { n };
    let mut lens = Vec::with_capacity(set.goals.len());
    for (i, g) in set.goals.iter().enumerate() {
        let bag = index.bags.get(g.bag).with_context(|| format!("{}: goal {i} names bag {}, the index has {}", samples.display(), g.bag, index.bags.len()))?;
        lens.push(cap(bag.1));
    }
    let mut out = serde_json::Map::new();
    for buckets in [false, true] {
        let mut rng = sim::rng::Rng::new(0);
        let (mut padded, mut real, mut attention) = (0f64, 0f64, 0f64);
        for _ in 0..batches {
            let picks = pipeline::train::pick_goals(&mut rng, &lens, b, buckets);
            let n = picks.iter().map(|&g| lens[g]).max().unwrap_or(0) as f64;
            padded += b as f64 * n;
            real += picks.iter().map(|&g| lens[g] as f64).sum::<f64>();
            attention += b as f64 * n * n;
        }
        let k = batches as f64;
        out.insert(
            if buckets { "length_buckets" } else { "uniform" }.into(),
            serde_json::json!({"padded_keyframes": padded / k, "real_keyframes": real / k, "attention_n2": attention / k}),
        );
    }
    let report = serde_json::json!({"goals": lens.len(), "contexts": b, "max_keyframes": max_keyframes, "batches": batches, "per_batch": out});
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
