//! `vnt compare`: the learned planner beside the classical one, side by side in one table.
//!
//! Rows: VNT-PA as deployed (with its decoding guard), the network alone (`--no-guard`) and
//! OctoMap + A*, each with exact poses and with the paper's pose noise (both planners
//! perturbed afresh at every query, see `pipeline::mapplan`). Columns: the procedural
//! validation set, the procedural test set (only ever evaluated) and each real map. Every
//! cell is one `vnt eval` run under `OUT/runs/KEY/`, run by `--run` when missing, as
//! `vnt report` does, so an interrupted table resumes.

use crate::report::{load_results, run_missing, slug, Row};
use anyhow::Context;
use pipeline::eval::{EpisodeSource, EvalPlan, PlannerSpec};
use sim::episodes::GroupScore;
use std::fmt::Write as _;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct CompareArgs {
    /// The VNT-PA weights.
    #[arg(long, default_value = "models/weights/vnt-pa-cpu.bpk")]
    pub weights: PathBuf,
    /// Run the evaluations that have no results yet.
    #[arg(long)]
    pub run: bool,
    #[arg(long, default_value = "data/val_bags_v1.json")]
    pub val_bags: PathBuf,
    #[arg(long, default_value = "data/val_episodes_v1.json")]
    pub val_episodes: PathBuf,
    #[arg(long, default_value = "data/cache/features-val")]
    pub val_features: PathBuf,
    #[arg(long, default_value = "data/test_bags_v2.json")]
    pub test_bags: PathBuf,
    #[arg(long, default_value = "data/test_episodes_v2.json")]
    pub test_episodes: PathBuf,
    /// The test split's features (`vnt data features --bags data/test_bags_v2.json`).
    #[arg(long, default_value = "data/cache/features-test-v2")]
    pub test_features: PathBuf,
    /// The first N episodes of the validation and test sets only (keys say so).
    #[arg(long)]
    pub limit: Option<usize>,
    /// Real building maps (map_server YAML); one column per map.
    #[arg(long, default_value = "../shared/maps")]
    pub maps: PathBuf,
    /// Explorations per map and episodes per exploration.
    #[arg(long, default_value_t = 2)]
    pub map_bags: usize,
    #[arg(long, default_value_t = 25)]
    pub map_episodes: usize,
    /// Exploration budget on the real maps (0: scaled with the map's area, as the training
    /// maps are explored).
    #[arg(long, default_value_t = 0)]
    pub map_explore_steps: usize,
    /// OctoMap + A* with pose noise: perturbed maps per bag, one drawn at every query.
    #[arg(long, default_value_t = pipeline::mapplan::DEFAULT_NOISE_MAPS)]
    pub noise_maps: usize,
    /// OctoMap + A*: every Nth pixel casts a ray (1 = every pixel, as the paper).
    #[arg(long, default_value_t = 1)]
    pub pixel_stride: usize,
    #[arg(long, default_value = "report")]
    pub out: PathBuf,
}

/// One evaluation set (a column group).
struct Set {
    key: String,
    source: EpisodeSource,
    needs: Vec<PathBuf>,
    /// What VNT-PA needs as well: its feature cache.
    vnt_needs: Vec<PathBuf>,
}

/// One planner and pose condition (a table row).
struct Method {
    key: &'static str,
    label: &'static str,
    octomap: bool,
    guard: bool,
    noisy: bool,
}

const METHODS: [Method; 6] = [
    Method { key: "guard-exact", label: "VNT-PA (deployed, with its guard)", octomap: false, guard: true, noisy: false },
    Method { key: "alone-exact", label: "VNT-PA, network alone", octomap: false, guard: false, noisy: false },
    Method { key: "octomap-exact", label: "OctoMap + A*", octomap: true, guard: true, noisy: false },
    Method { key: "guard-noisy", label: "VNT-PA (deployed, with its guard), noisy poses", octomap: false, guard: true, noisy: true },
    Method { key: "alone-noisy", label: "VNT-PA, network alone, noisy poses", octomap: false, guard: false, noisy: true },
    Method { key: "octomap-noisy", label: "OctoMap + A*, noisy poses", octomap: true, guard: true, noisy: true },
];

pub fn compare(a: CompareArgs) -> anyhow::Result<()> {
    anyhow::ensure!(a.noise_maps >= 1, "--noise-maps must be at least 1");
    let first = a.limit.map(|n| format!("-first{n}")).unwrap_or_default();
    let procedural = |key: &str, bags: &PathBuf, episodes: &PathBuf, features: &PathBuf| Set {
        key: format!("{key}{first}"),
        source: EpisodeSource::Files { bags: bags.clone(), episodes: episodes.clone(), features: features.clone() },
        needs: vec![bags.clone(), episodes.clone()],
        vnt_needs: vec![features.with_extension("json")],
    };
    let mut sets = vec![procedural("val", &a.val_bags, &a.val_episodes, &a.val_features), procedural("test", &a.test_bags, &a.test_episodes, &a.test_features)];
    let has_maps = a.maps.is_dir();
    if has_maps {
        sets.push(Set {
            key: format!("maps-{}x{}-steps{}", a.map_bags, a.map_episodes, a.map_explore_steps),
            source: EpisodeSource::Maps { dir: a.maps.clone(), bags_per_map: a.map_bags, explore_steps: a.map_explore_steps, episodes_per_bag: a.map_episodes },
            needs: vec![a.maps.clone()],
            vnt_needs: vec![],
        });
    }
    let wslug = slug(a.weights.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default().as_str());
    // cells[method][set]
    let cells: Vec<Vec<Row>> = METHODS
        .iter()
        .map(|m| {
            sets.iter()
                .map(|s| {
                    let (key, planner, mut needs) = if m.octomap {
                        let pool = if m.noisy { format!("-pool{}", a.noise_maps) } else { String::new() };
                        let noise_maps = if m.noisy { a.noise_maps } else { pipeline::mapplan::DEFAULT_NOISE_MAPS };
                        let planner = PlannerSpec::OctomapAstar { all_frames: false, pixel_stride: a.pixel_stride, noise_maps };
                        (format!("cmp-octomap-s{}{pool}-{}-{}", a.pixel_stride, m.key, s.key), planner, vec![])
                    } else {
                        let planner = PlannerSpec::vnt_pa(a.weights.clone());
                        (format!("cmp-{wslug}-{}-{}", m.key, s.key), planner, [vec![a.weights.clone()], s.vnt_needs.clone()].concat())
                    };
                    let mut plan = EvalPlan::new(planner);
                    plan.source = s.source.clone();
                    if !matches!(s.source, EpisodeSource::Maps { .. }) {
                        plan.limit = a.limit;
                    }
                    plan.options.guard = m.guard;
                    if m.noisy {
                        plan = plan.noisy();
                    }
                    needs.extend(s.needs.iter().cloned());
                    Row { key, label: m.label.to_string(), plan, needs }
                })
                .collect()
        })
        .collect();
    let runs = a.out.join("runs");
    // Exact poses first, the cheap sets before the long ones, so that a short run fills
    // whole columns.
    let mut order: Vec<&Row> = vec![];
    for s in 0..sets.len() {
        for m in &cells {
            order.push(&m[s]);
        }
    }
    if a.run {
        run_missing(&order, &runs)?;
    }

    // Columns: validation, test, then each map (in the order the maps run lists them) and
    // the maps overall.
    let map_names: Vec<String> = cells
        .iter()
        .filter(|_| has_maps)
        .filter_map(|m| load_results(&runs, &m[2]))
        .find(|r| !r.worlds.is_empty())
        .map(|r| r.worlds.iter().map(|w| w.world.clone()).collect())
        .unwrap_or_default();
    let val_label = format!("validation{}", a.limit.map(|n| format!(", first {n}")).unwrap_or_default());
    let test_label = format!("test{}", a.limit.map(|n| format!(", first {n}")).unwrap_or_default());
    let mut header = vec![val_label, test_label];
    header.extend(map_names.iter().cloned());
    if has_maps {
        header.push("real maps overall".into());
    }
    let overall = |g: &[GroupScore]| g.iter().find(|x| x.group == "overall").map(|x| (x.sr, x.spl, x.episodes));
    let cell = |o: Option<(f64, f64, usize)>| o.map_or("not run".to_string(), |(sr, spl, _)| format!("{sr:.1} / {spl:.1}"));
    let mut md = String::from("# VNT-PA beside OctoMap + A*, exact and noisy poses\n\n");
    md.push_str("Written by `vnt compare`. SR / SPL (%), T = 500 steps, success radius 0.2 m. ");
    let _ = writeln!(md, "VNT-PA is `{}`. ", a.weights.display());
    md.push_str(
        "Noisy poses: uniform ±0.1 m per axis and ±0.2 rad on every context pose and on the robot's pose, drawn afresh at every query, for both planners ",
    );
    let _ = writeln!(md, "(OctoMap + A* plans each query on one of {} maps fused at independent perturbations of every frame pose).\n", a.noise_maps);
    if a.pixel_stride > 1 {
        let _ = write!(md, "OctoMap + A* casts a ray from one pixel in {} along each image direction (the paper: every pixel). ", a.pixel_stride);
    }
    md.push_str("The validation set is where checkpoints and decoding settings are selected; the test set (50 generator-2 buildings) is only ever evaluated. ");
    if has_maps {
        let budget = if a.map_explore_steps == 0 { "a budget scaled with the map's area".to_string() } else { format!("{} steps", a.map_explore_steps) };
        let _ = writeln!(md, "Real maps: {} explorations of {budget} per map, {} episodes each.\n", a.map_bags, a.map_episodes);
    } else {
        let _ = writeln!(md, "Real maps: {} is not a directory, so they are left out.\n", a.maps.display());
    }
    let _ = writeln!(md, "| | {} |", header.join(" | "));
    let _ = writeln!(md, "|---|{}", "---|".repeat(header.len()));
    for (m, row) in METHODS.iter().zip(&cells) {
        let mut out = vec![];
        for (s, r) in row.iter().enumerate() {
            let res = load_results(&runs, r);
            if s < 2 {
                out.push(cell(res.as_ref().and_then(|x| overall(&x.table))));
                continue;
            }
            for name in &map_names {
                out.push(cell(res.as_ref().and_then(|x| x.worlds.iter().find(|w| &w.world == name)).and_then(|w| overall(&w.table))));
            }
            out.push(cell(res.as_ref().and_then(|x| overall(&x.table))));
        }
        let _ = writeln!(md, "| {} | {} |", m.label, out.join(" | "));
    }
    md.push_str("\n## Commands\n\n```\n");
    for r in &order {
        let wall = load_results(&runs, r).map(|x| format!("  # {:.0} s", x.wall_s)).unwrap_or_default();
        let _ = writeln!(md, "vnt eval --out {} {}{wall}", runs.join(&r.key).display(), r.plan.flags().join(" "));
    }
    md.push_str("```\n");
    std::fs::create_dir_all(&a.out).with_context(|| a.out.display().to_string())?;
    let p = a.out.join(format!("COMPARE-{wslug}.md"));
    std::fs::write(&p, &md).with_context(|| p.display().to_string())?;
    println!("{md}");
    Ok(())
}
