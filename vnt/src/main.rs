//! `vnt`: the project's command line.

mod alloc;
mod bench;
mod bench_ipc;
mod bench_matmul;
mod bench_stack;
mod cmd_adapt;
mod cmd_data;
mod cmd_demo;
mod cmd_eval;
mod cmd_sim;
mod cmd_stack;
mod cmd_topic;
mod cmd_train;
mod compare;
mod report;
mod soak;
mod stack_args;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "vnt", version, about = "VNT-PA: Visual Navigation Transformer with Pose Attention")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// The simulator: render, explore, episodes, pictures.
    Sim {
        #[command(subcommand)]
        cmd: cmd_sim::SimCmd,
    },
    /// Data generation: keyframes, encoder pretraining, feature cache, training samples.
    Data {
        #[command(subcommand)]
        cmd: cmd_data::DataCmd,
    },
    /// The main job: the demo stack (sim camera, keyframe filter, encoder, VNT-PA planner,
    /// controller, logger, bridge) as separate processes, with the shipped weights.
    Demo(cmd_demo::DemoArgs),
    /// Starts a stack from a manifest and supervises it.
    Launch(cmd_stack::LaunchArgs),
    /// Runs one node of the stack (what manifests start); `vnt node list` lists the live ones.
    Node {
        /// sim_camera, keyframe_filter, encoder, planner, controller, logger, bridge,
        /// depth_replay; or `list`.
        name: String,
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
    /// A running stack's topics: list, echo, hz.
    Topic {
        #[command(subcommand)]
        cmd: cmd_topic::TopicCmd,
    },
    /// Records a stack's topics into MCAP (the logger node: `vnt record --out F.mcap`).
    Record {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
    /// Publishes a recorded MCAP log back onto a stack's topics (`vnt play LOG.mcap
    /// --stack NAME [--topic T] [--rate R]`).
    Play {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
    /// MCAP logs.
    Log {
        #[command(subcommand)]
        cmd: cmd_stack::LogCmd,
    },
    /// Watches a running stack remotely through its zenoh bridge.
    Monitor(cmd_stack::MonitorArgs),
    /// Trains a planner on the cached features (resumable).
    Train(cmd_train::TrainArgs),
    /// Closed-loop evaluation on the fixed validation episodes.
    Eval(cmd_eval::EvalArgs),
    /// The paper's Sec. IV experiments as report/REPORT.md (`--run` runs missing rows).
    Report(report::ReportArgs),
    /// VNT-PA (with and without its guard) beside OctoMap + A*, exact and noisy poses, on
    /// the validation and test sets and each real map: one table (`--run` runs missing cells).
    Compare(compare::CompareArgs),
    /// Benchmarks printing JSON.
    Bench {
        #[command(subcommand)]
        cmd: bench::BenchCmd,
    },
    /// Runs the demo stack's episodes for a long time and samples RSS, file descriptors and
    /// shared memory of every node (JSON summary on stdout, samples in --out).
    Soak(soak::SoakArgs),
    /// Fuzzes the parsers of outside input (manifest, wire, map_server, tum, tum_png, or all);
    /// prints a JSON report per target and writes crashing inputs to --crashes.
    Fuzz {
        target: String,
        /// Time per target.
        #[arg(long, default_value_t = 600.0)]
        seconds: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value = "fuzz/crashes")]
        crashes: std::path::PathBuf,
        /// Write each target's seed inputs into DIR/<target>/ (libFuzzer's starting corpus)
        /// instead of fuzzing.
        #[arg(long)]
        seeds_out: Option<std::path::PathBuf>,
    },
}

fn write_seeds(target: &str, dir: &std::path::Path) -> anyhow::Result<()> {
    use anyhow::Context as _;
    for t in fuzz::targets().iter().filter(|t| target == "all" || t.name == target) {
        let d = dir.join(t.name);
        std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
        for (i, s) in (t.seeds)().iter().enumerate() {
            let p = d.join(format!("seed-{i}"));
            std::fs::write(&p, s).with_context(|| format!("writing {}", p.display()))?;
        }
    }
    Ok(())
}

fn fuzz_cmd(target: &str, seconds: f64, seed: u64, crashes: &std::path::Path) -> anyhow::Result<()> {
    let targets: Vec<fuzz::Target> = if target == "all" {
        fuzz::targets()
    } else {
        vec![fuzz::target(target).ok_or_else(|| {
            anyhow::anyhow!("unknown fuzz target {target:?}: expected all or one of {:?}", fuzz::targets().iter().map(|t| t.name).collect::<Vec<_>>())
        })?]
    };
    let mut failed = 0;
    for t in &targets {
        let r = fuzz::fuzz(t, std::time::Duration::from_secs_f64(seconds.max(0.0)), u64::MAX, seed, Some(crashes));
        failed += r.crashes.len();
        println!(
            "{}",
            serde_json::json!({"fuzz": r.target, "seconds": r.seconds, "execs": r.execs, "execs_per_s": r.execs as f64 / r.seconds.max(1e-9), "accepted": r.accepted,
                "error_kinds": r.kinds, "corpus": r.corpus, "slowest_ms": r.slowest_ms, "sample_kinds": r.sample_kinds, "crashes": r.crashes.iter().map(|(_, p)| p.clone()).collect::<Vec<_>>()})
        );
    }
    anyhow::ensure!(failed == 0, "{failed} crashing inputs, written to {}", crashes.display());
    Ok(())
}

fn main() -> std::process::ExitCode {
    alloc::keep_freed_memory();
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info,zenoh=warn,rustdds=warn,ros2_client=error".into()))
        .with_writer(std::io::stderr)
        .init();
    // Errors a restart cannot fix exit with their own code, which the launcher does not retry.
    nodes::exit_code(run(Cli::parse()))
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Sim { cmd } => cmd_sim::run(cmd),
        Cmd::Data { cmd } => cmd_data::run(cmd),
        Cmd::Bench { cmd } => bench::run(cmd),
        Cmd::Train(a) => cmd_train::train(a),
        Cmd::Demo(a) if a.in_process => cmd_demo::demo(a),
        Cmd::Demo(a) if a.learn => cmd_adapt::adapt(a),
        Cmd::Demo(a) => cmd_stack::demo_stack(a),
        Cmd::Launch(a) => cmd_stack::launch(a),
        Cmd::Node { name, args } if name == "list" => {
            let mut argv = vec![std::ffi::OsString::from("vnt node list")];
            argv.extend(args);
            cmd_topic::node_list(argv)
        }
        Cmd::Topic { cmd } => cmd_topic::topic(cmd),
        Cmd::Play { args } => {
            let mut argv = vec![std::ffi::OsString::from("vnt play")];
            argv.extend(args);
            nodes::cli::run("play", argv)
        }
        Cmd::Record { args } => {
            let mut argv = vec![std::ffi::OsString::from("vnt record")];
            argv.extend(args);
            nodes::cli::run("logger", argv)
        }
        Cmd::Node { name, args } => {
            let mut argv = vec![std::ffi::OsString::from(format!("vnt node {name}"))];
            argv.extend(args);
            nodes::cli::run(&name, argv)
        }
        Cmd::Log { cmd } => cmd_stack::log(cmd),
        Cmd::Monitor(a) => cmd_stack::monitor(a),
        Cmd::Eval(a) => cmd_eval::eval(a),
        Cmd::Report(a) => report::report(a),
        Cmd::Compare(a) => compare::compare(a),
        Cmd::Soak(a) => soak::soak(a),
        Cmd::Fuzz { target, seeds_out: Some(dir), .. } => write_seeds(&target, &dir),
        Cmd::Fuzz { target, seconds, seed, crashes, seeds_out: None } => fuzz_cmd(&target, seconds, seed, &crashes),
    }
}

/// A progress bar on stderr.
pub fn bar(len: u64, what: &str) -> indicatif::ProgressBar {
    let b = indicatif::ProgressBar::new(len);
    b.set_style(
        indicatif::ProgressStyle::with_template("{msg:>12} [{elapsed_precise}] {bar:30} {pos}/{len} ({per_sec}, eta {eta})")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    b.set_message(what.to_string());
    b
}

/// A world from its spec (`sim::spec`: `val:3`, `buildings:train:12`, `map.yaml@30`).
pub fn parse_world(spec: &str) -> anyhow::Result<sim::World> {
    Ok(sim::spec::world(spec)?)
}
