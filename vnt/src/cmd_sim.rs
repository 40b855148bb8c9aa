use crate::{bar, parse_world};
use anyhow::Context;
use clap::Subcommand;
use pipeline::bags::{generate_bags, generate_episodes, stats, BagSet, EpisodeSet};
use sim::procgen::Split;
use sim::render::{depth_png, top_down, Overlay};
use sim::{CameraConfig, DepthRenderer, DistanceField, Pose2, ROBOT_RADIUS_M};
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum SimCmd {
    /// Writes an exploration bag's frames as a TUM RGB-D layout sequence (16-bit depth PNGs
    /// x 5000, depth.txt, groundtruth.txt): input for the `depth_replay` node.
    Tum {
        #[arg(long, default_value = "data/val_bags_v1.json")]
        bags: std::path::PathBuf,
        #[arg(long, default_value_t = 0)]
        bag: usize,
        /// Only the first N frames.
        #[arg(long)]
        frames: Option<usize>,
        #[arg(long)]
        out: std::path::PathBuf,
        /// Also write where the robot's centre may go (obstacles inflated by its radius) as a
        /// map_server map, for a base simulated outside the stack (tests/python/ros2_robot.py).
        #[arg(long)]
        nav_map: Option<std::path::PathBuf>,
    },
    /// Renders one depth frame to a PNG.
    Render {
        #[arg(long, default_value = "val:0")]
        world: String,
        #[arg(long)]
        x: Option<f64>,
        #[arg(long)]
        y: Option<f64>,
        #[arg(long, default_value_t = 0.0)]
        heading: f64,
        #[arg(long, default_value = "depth.png")]
        out: PathBuf,
    },
    /// Runs frontier explorations and writes the bags.
    Explore {
        /// Split of the procedural worlds: train, val or test.
        #[arg(long, default_value = "val")]
        split: String,
        /// Procedural worlds (0 with --maps: the maps alone).
        #[arg(long, default_value_t = 50)]
        worlds: u32,
        #[arg(long, default_value_t = 5)]
        bags: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// rooms (generator 1, the 10-20 m room plans) or buildings (generator 2, 10-90 m).
        /// Buildings and maps explore with a budget scaled to their area.
        #[arg(long, default_value = "rooms")]
        generator: String,
        /// Also this many buildings (generator 2) of the split, after the --worlds ones.
        #[arg(long, default_value_t = 0)]
        buildings: u32,
        /// Explorations per extra building (default: --bags).
        #[arg(long)]
        building_bags: Option<usize>,
        /// Also explore every map_server .yaml in this directory (after the procedural worlds).
        #[arg(long)]
        maps: Option<PathBuf>,
        /// Explorations per map (default: --bags).
        #[arg(long)]
        map_bags: Option<usize>,
        /// Each map also at this many rotations (evenly spaced, offset by the map's name).
        #[arg(long, default_value_t = 0)]
        map_rotations: usize,
        #[arg(long)]
        out: PathBuf,
    },
    /// Floor-plan statistics of the generators against real maps (`sim::mapstats`): extent,
    /// free fraction, widths along the medial ridge, path detours, wall angles; a Markdown
    /// table and JSON.
    Stats {
        /// Worlds per generator (rooms and buildings, from the split's stream).
        #[arg(long, default_value_t = 30)]
        worlds: u32,
        #[arg(long, default_value = "train")]
        split: String,
        /// Directories of map_server maps, one row per map.
        #[arg(long, default_values = ["../shared/maps/train", "../shared/maps"])]
        maps: Vec<PathBuf>,
        /// Path pairs per world for the detour statistic.
        #[arg(long, default_value_t = 200)]
        pairs: usize,
        #[arg(long, default_value = "report/generator-stats.md")]
        out: PathBuf,
    },
    /// Samples the fixed episode set from a bag file.
    Episodes {
        #[arg(long)]
        bags: PathBuf,
        #[arg(long, default_value_t = 4)]
        per_bag: usize,
        #[arg(long, default_value_t = 2)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
        /// Also write the set's statistics here.
        #[arg(long)]
        stats: Option<PathBuf>,
    },
    /// Top-down PNG of a world, optionally with a bag and an episode's expert paths (orange: the
    /// greedy follower that labels training data; purple: the shortest action sequence).
    Show {
        #[arg(long, default_value = "val:0")]
        world: String,
        #[arg(long)]
        bags: Option<PathBuf>,
        #[arg(long)]
        bag: Option<usize>,
        #[arg(long)]
        episodes: Option<PathBuf>,
        #[arg(long)]
        episode: Option<String>,
        #[arg(long, default_value = "topdown.png")]
        out: PathBuf,
    },
}

pub fn run(cmd: SimCmd) -> anyhow::Result<()> {
    match cmd {
        SimCmd::Tum { bags, bag, frames, out, nav_map } => {
            let set = pipeline::bags::BagSet::load(&bags)?;
            let b = set.bags.get(bag).with_context(|| format!("{}: no bag {bag}", bags.display()))?;
            let world = set.world(b.world_index);
            let cam = sim::CameraConfig::default();
            let r = sim::DepthRenderer::new(cam.clone());
            let n = frames.unwrap_or(b.poses.len()).min(b.poses.len());
            let seq: Vec<_> = (0..n)
                .map(|i| {
                    let p = b.pose(i);
                    let img = r.render(&world, p.x, p.y, p.heading, None);
                    (i as f64 / 30.0, messages::Pose3::planar(p.x, p.y, cam.mount_height_m, p.heading), img.width, img.height, img.depth_m)
                })
                .collect();
            nodes::tum::write_sequence(&out, &seq)?;
            // The camera's intrinsics, which the TUM layout leaves to the dataset's documentation.
            let k = cam.intrinsics;
            let intr = serde_json::json!({"width": k.width, "height": k.height, "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
                "pixel_centres": "u + 0.5", "mount_height_m": cam.mount_height_m});
            std::fs::write(out.join("intrinsics.json"), serde_json::to_vec_pretty(&intr)?).with_context(|| format!("writing {}", out.display()))?;
            if let Some(yaml) = &nav_map {
                sim::mapserver::write_map(&world.nav_grid(sim::ROBOT_RADIUS_M).free, yaml)?;
            }
            println!("{}", serde_json::json!({"out": out, "frames": n, "world": b.world}));
        }
        SimCmd::Render { world, x, y, heading, out } => {
            let w = parse_world(&world)?;
            let nav = w.nav_grid(ROBOT_RADIUS_M);
            let (px, py) = match (x, y) {
                (Some(x), Some(y)) => (x, y),
                _ => {
                    let comp = nav.largest_component().context("no navigable space")?;
                    sim::episodes::random_free_point(&nav, comp, &mut sim::rng::Rng::new(0)).context("no free point")?
                }
            };
            let r = DepthRenderer::new(CameraConfig::default());
            let d = r.render(&w, px, py, heading, None);
            depth_png(&d, 8.0).save(&out).with_context(|| format!("writing {}", out.display()))?;
            println!("{}", serde_json::json!({"world": w.name, "x": px, "y": py, "heading": heading, "out": out}));
        }
        SimCmd::Explore { split, worlds, bags, seed, generator, buildings, building_bags, maps, map_bags, map_rotations, out } => {
            let split = Split::parse(&split).context("--split must be train, val or test")?;
            let set = if generator == "rooms" && maps.is_none() && buildings == 0 {
                let pb = bar(worlds as u64, "explore");
                let set = generate_bags(split, worlds, bags, seed, &|n| pb.set_position(n as u64));
                pb.finish();
                set
            } else {
                let prefix = match generator.as_str() {
                    "rooms" => "",
                    "buildings" => "buildings:",
                    other => anyhow::bail!("--generator {other}: expected rooms or buildings"),
                };
                let mut specs: Vec<(String, usize)> = (0..worlds).map(|i| (format!("{prefix}{}:{i}", split.name()), bags)).collect();
                specs.extend((0..buildings).map(|i| (format!("buildings:{}:{i}", split.name()), building_bags.unwrap_or(bags))));
                if let Some(dir) = &maps {
                    for m in pipeline::bags::map_specs(dir, map_rotations)? {
                        specs.push((m, map_bags.unwrap_or(bags)));
                    }
                }
                let total: usize = specs.iter().map(|s| s.1).sum();
                let pb = bar(total as u64, "explore");
                let set = pipeline::bags::generate_spec_bags(split, &specs, seed, pipeline::bags::Budget::ByArea, pipeline::bags::MIN_BAG_PATH_M, &|n| {
                    pb.set_position(n as u64)
                })?;
                pb.finish();
                set
            };
            set.save(&out)?;
            println!("{}", serde_json::to_string_pretty(&stats(&set, None))?);
        }
        SimCmd::Stats { worlds, split, maps, pairs, out } => {
            use rayon::prelude::*;
            use sim::mapstats::{map_stats, mean, table_markdown};
            let split = Split::parse(&split).context("--split must be train, val or test")?;
            let mut rows = Vec::new();
            let mut all = Vec::new();
            for (label, prefix) in [("rooms (generator 1)", ""), ("buildings (generator 2)", "buildings:")] {
                let specs: Vec<String> = (0..worlds).map(|i| format!("{prefix}{}:{i}", split.name())).collect();
                let stats: Vec<sim::mapstats::MapStats> =
                    specs.par_iter().filter_map(|s| sim::spec::world(s).ok().and_then(|w| map_stats(&w, pairs, 1))).collect();
                let extent = stats.iter().map(|s| s.extent_m).fold((f64::INFINITY, 0.0f64), |(a, b), e| (a.min(e), b.max(e)));
                if let Some(m) = mean(label, &stats) {
                    rows.push((format!("{label}, mean of {} {} worlds (extent {:.0}-{:.0} m)", stats.len(), split.name(), extent.0, extent.1), m));
                }
                all.extend(stats);
            }
            for dir in &maps {
                let specs = pipeline::bags::map_specs(dir, 0)?;
                let stats: Vec<(String, sim::mapstats::MapStats)> = specs
                    .par_iter()
                    .map(|s| -> anyhow::Result<_> {
                        let w = sim::spec::world(s)?;
                        let st = map_stats(&w, pairs, 1).with_context(|| format!("{s}: no navigable space"))?;
                        Ok((format!("`{}` ({})", w.name, dir.display()), st))
                    })
                    .collect::<anyhow::Result<_>>()?;
                all.extend(stats.iter().map(|s| s.1.clone()));
                rows.extend(stats);
            }
            let md = format!(
                "# Floor-plan statistics: generators against real maps\n\nMade by `vnt sim stats --worlds {worlds} --split {} --pairs {pairs}`; `sim::mapstats` says how each column is measured (largest navigable component, robot radius {} m). `../shared/maps` (office, Willow Garage) is the real-map validation set: its rows are reported, never tuned on.\n\n{}",
                split.name(),
                ROBOT_RADIUS_M,
                table_markdown(&rows)
            );
            if let Some(p) = out.parent() {
                std::fs::create_dir_all(p).with_context(|| format!("creating {}", p.display()))?;
            }
            std::fs::write(&out, &md).with_context(|| format!("writing {}", out.display()))?;
            let json = out.with_extension("json");
            std::fs::write(&json, serde_json::to_string_pretty(&all)?).with_context(|| format!("writing {}", json.display()))?;
            print!("{md}");
        }
        SimCmd::Episodes { bags, per_bag, seed, out, stats: stats_out } => {
            let set = BagSet::load(&bags)?;
            let eps = generate_episodes(&set, per_bag, seed);
            eps.save(&out)?;
            let st = stats(&set, Some(&eps));
            let s = serde_json::to_string_pretty(&st)?;
            if let Some(p) = stats_out {
                std::fs::write(&p, &s).with_context(|| format!("writing {}", p.display()))?;
            }
            println!("{s}");
        }
        SimCmd::Show { world, bags, bag, episodes, episode, out } => {
            let w = parse_world(&world)?;
            let nav = w.nav_grid(ROBOT_RADIUS_M);
            let set = bags.as_ref().map(|p| BagSet::load(p)).transpose()?;
            let bag_ref = match (&set, bag) {
                (Some(s), Some(k)) => Some(s.bags.get(k).with_context(|| format!("bag {k} not in the file"))?),
                _ => None,
            };
            let explo: Vec<Pose2> = bag_ref.map(|b| (0..b.poses.len()).map(|i| b.pose(i)).collect()).unwrap_or_default();
            let kfs: Vec<Pose2> = bag_ref.map(|b| b.keyframes.iter().map(|&i| b.pose(i)).collect()).unwrap_or_default();
            let mut expert_path = vec![];
            let mut optimal_path = vec![];
            let mut start = None;
            let mut goal = None;
            if let (Some(ep_file), Some(id)) = (episodes, episode) {
                let eps = EpisodeSet::load(&ep_file)?;
                let ep = eps.episodes.iter().find(|e| e.id == id).with_context(|| format!("episode {id} not in {}", ep_file.display()))?;
                let field = DistanceField::compute(&nav, (ep.goal[0], ep.goal[1]));
                expert_path = sim::expert::rollout(&nav, &field, ep.start, 500).poses;
                optimal_path = sim::expert::lattice_shortest(&nav, &field, ep.start, 500, 3_000_000).map(|r| r.poses).unwrap_or_default();
                start = Some(ep.start);
                goal = Some(ep.goal);
            }
            let ov = Overlay {
                exploration: (!explo.is_empty()).then_some(explo.as_slice()),
                keyframes: (!kfs.is_empty()).then_some(kfs.as_slice()),
                // Orange: the greedy expert (the training labels); purple: the lattice optimum.
                paths: [(expert_path.as_slice(), [230, 120, 20]), (optimal_path.as_slice(), [130, 50, 200])]
                    .into_iter()
                    .filter(|(p, _)| !p.is_empty())
                    .collect(),
                start,
                goal,
            };
            top_down(&w, &nav, &ov, 2).save(&out).with_context(|| format!("writing {}", out.display()))?;
            println!("{}", serde_json::json!({"world": w.name, "out": out}));
        }
    }
    Ok(())
}
