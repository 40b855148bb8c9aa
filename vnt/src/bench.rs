use clap::Subcommand;
use sim::procgen::{generate, ProcgenConfig, Split};
use sim::{CameraConfig, DepthRenderer, Pose2, ROBOT_RADIUS_M};
use std::time::Instant;

#[derive(Subcommand)]
pub enum BenchCmd {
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
        BenchCmd::Sim { frames, runs } => {
            let world = generate(Split::Val, 0, &ProcgenConfig::default());
            let nav = world.nav_grid(ROBOT_RADIUS_M);
            let comp = nav.largest_component().ok_or_else(|| anyhow::anyhow!("no free space"))?;
            let mut rng = sim::rng::Rng::new(1);
            let poses: Vec<Pose2> = (0..256)
                .filter_map(|_| sim::episodes::random_free_point(&nav, comp, &mut rng).map(|p| Pose2::new(p.0, p.1, rng.range(-3.14, 3.14))))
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
