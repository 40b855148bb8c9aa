//! `vnt report`: the paper's Sec. IV experiments on our benchmark, as `report/REPORT.md`.
//!
//! Every row is one `vnt eval` run, written under `report/runs/KEY/`. With `--run` the
//! missing ones are run in process (in table order, so an interrupted report resumes where
//! it stopped); without it the report is assembled from what exists and names what does
//! not. Training is not part of it: models come in as `--model LABEL=WEIGHTS`.

use anyhow::Context;
use pipeline::eval::{EpisodeSource, EvalPlan, PlannerSpec, Report};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct ReportArgs {
    /// The VNT-PA weights every table is about.
    #[arg(long, default_value = "models/weights/vnt-pa-cpu.bpk")]
    pub weights: PathBuf,
    /// More Table I rows: `LABEL=WEIGHTS` (baselines, other seeds).
    #[arg(long)]
    pub model: Vec<String>,
    /// Fig. 3 points: `STEP=WEIGHTS` of intermediate checkpoints.
    #[arg(long)]
    pub checkpoint: Vec<String>,
    /// From-scratch Fig. 3 curves, one per model: `LABEL:STEP=WEIGHTS` for each kept
    /// checkpoint of each seed (the same LABEL and STEP from several seeds give mean ± std).
    #[arg(long)]
    pub curve: Vec<String>,
    /// Evaluate the `--curve` checkpoints on the first N validation episodes only.
    #[arg(long)]
    pub curve_limit: Option<usize>,
    /// Also compare the `--curve` models at this training step (Table I's groups, mean ± std
    /// over the seeds evaluated there), beside the two budgets chosen from the curves.
    #[arg(long)]
    pub budget: Vec<usize>,
    /// Run the evaluations that have no results yet.
    #[arg(long)]
    pub run: bool,
    /// Evaluate the first N episodes of every Table I row again and fail unless each
    /// episode comes out as its committed result says (a check that the numbers regenerate
    /// from the weights); 0: no check.
    #[arg(long, default_value_t = 0)]
    pub verify: usize,
    /// The validation feature cache of every exploration frame (`vnt data features
    /// --all-frames`), for the context-extension rows.
    #[arg(long, default_value = "data/cache/features-val-all")]
    pub all_frames_features: PathBuf,
    /// Real building maps for the last table (skipped when absent).
    #[arg(long, default_value = "../shared/maps")]
    pub maps: PathBuf,
    /// OctoMap + A*: every Nth pixel casts a ray (1 = every pixel, as the paper).
    #[arg(long, default_value_t = 1)]
    pub pixel_stride: usize,
    /// Tables II and III on the first N validation episodes only (OctoMap + A* fuses every
    /// frame of every bag, current views re-encode at every query); all their rows use the
    /// same episodes.
    #[arg(long)]
    pub subset: Option<usize>,
    /// Fig. 4: how many validation keyframes get a summarizer-attention picture.
    #[arg(long, default_value_t = 6)]
    pub attention: usize,
    #[arg(long, default_value = "data/val_bags_v1.json")]
    pub bags: PathBuf,
    #[arg(long, default_value = "data/cache/features-val")]
    pub features: PathBuf,
    /// The test split that Table I reports on (selection happens on `--bags`).
    #[arg(long, default_value = pipeline::eval::TEST_BAGS)]
    pub test_bags: PathBuf,
    #[arg(long, default_value = pipeline::eval::TEST_EPISODES)]
    pub test_episodes: PathBuf,
    #[arg(long, default_value = pipeline::eval::TEST_FEATURES)]
    pub test_features: PathBuf,
    #[arg(long, default_value = "report")]
    pub out: PathBuf,
}

/// One evaluation: where its results live, the table row it fills, and what it runs.
#[derive(Clone)]
pub(crate) struct Row {
    pub key: String,
    pub label: String,
    pub plan: EvalPlan,
    /// The inputs it needs, which must exist to run it.
    pub needs: Vec<PathBuf>,
}

fn row(key: &str, label: &str, plan: EvalPlan, needs: &[&Path]) -> Row {
    Row { key: key.into(), label: label.into(), plan, needs: needs.iter().map(|p| p.to_path_buf()).collect() }
}

fn vnt_pa(weights: &str) -> EvalPlan {
    EvalPlan::new(PlannerSpec::vnt_pa(weights))
}

fn split_pair(s: &str, flag: &str) -> anyhow::Result<(String, String)> {
    s.split_once('=').map(|(a, b)| (a.to_string(), b.to_string())).with_context(|| format!("--{flag} {s}: expected NAME=PATH"))
}

pub fn report(a: ReportArgs) -> anyhow::Result<()> {
    let w = a.weights.display().to_string();
    let mut t1 = vec![row("vnt-pa", "VNT-PA", vnt_pa(&w), &[&a.weights])];
    for m in &a.model {
        let (label, path) = split_pair(m, "model")?;
        t1.push(Row { key: format!("t1-{}", slug(&label)), label, plan: vnt_pa(&path), needs: vec![path.into()] });
    }
    // The shipped model with its features zeroed at test time; the paper trains poses only
    // (`vnt train --poses-only`), whose from-scratch runs join the step-budget tables as curves.
    let zeroed = PlannerSpec::VntPa { weights: a.weights.clone(), zero_features: true, current_views: false };
    t1.push(row("t1-poses-only", "VNT-PA (features zeroed at test)", EvalPlan::new(zeroed), &[&a.weights]));
    // The paper's protocol, the network decoded greedily with nothing on top: the primary
    // table. The rows above decode under the guard, as the planner node does.
    let t1_alone: Vec<Row> = t1.iter().map(|r| Row { key: format!("alone-{}", r.key), plan: r.plan.clone().without_guard(), ..r.clone() }).collect();
    // Table I reports on the test split; the validation rows above are what checkpoints,
    // averages and decoding were chosen on.
    let on_test = |r: &Row| -> Row {
        let mut plan = r.plan.clone();
        plan.source = EpisodeSource::Files { bags: a.test_bags.clone(), episodes: a.test_episodes.clone(), features: a.test_features.clone() };
        let mut needs = r.needs.clone();
        needs.extend([a.test_bags.clone(), a.test_features.with_extension("json")]);
        Row { key: format!("test-{}", r.key), plan, needs, ..r.clone() }
    };
    let test_alone: Vec<Row> = t1_alone.iter().map(on_test).collect();
    let test_guard: Vec<Row> = t1.iter().map(on_test).collect();
    // Tables II and III share their episodes: with --subset, runs of their own (keys say so).
    let suffix = a.subset.map(|n| format!("-first{n}")).unwrap_or_default();
    let all_json = a.all_frames_features.with_extension("json");
    let all = |p: EvalPlan| p.with_features(&a.all_frames_features);
    let sub = |key: &str, label: &str, edit: &dyn Fn(EvalPlan) -> EvalPlan, all_frames: bool| -> Row {
        let octomap = key.starts_with("octomap");
        let base = if octomap { EvalPlan::new(PlannerSpec::octomap_astar(a.pixel_stride)) } else { vnt_pa(&w) };
        let mut plan = edit(base);
        plan.limit = a.subset;
        let mut needs = if octomap { vec![] } else { vec![a.weights.clone()] };
        if all_frames && !octomap {
            needs.push(all_json.clone());
        }
        Row { key: format!("{key}{suffix}"), label: label.into(), plan, needs }
    };
    let same = |p: EvalPlan| p;
    let t2 = vec![
        sub("vnt-pa", "Keyframes (the trained context)", &same, false),
        sub("vnt-pa-all", "+ all exploration frames", &all, true),
        sub("vnt-pa-views", "+ current views", &|p| p.with_current_views(), false),
        sub("vnt-pa-all-views", "+ all exploration frames + current views", &|p| all(p).with_current_views(), true),
    ];
    let t3 = vec![
        sub("vnt-pa", "Keyframes / VNT-PA / exact", &same, false),
        sub("vnt-pa-noisy", "Keyframes / VNT-PA / noisy", &|p| p.noisy(), false),
        sub("octomap-kf", "Keyframes / OctoMap + A* / exact", &same, false),
        sub("octomap-kf-noisy", "Keyframes / OctoMap + A* / noisy", &|p| p.noisy(), false),
        sub("vnt-pa-all", "All frames / VNT-PA / exact", &all, true),
        sub("vnt-pa-all-noisy", "All frames / VNT-PA / noisy", &|p| all(p).noisy(), true),
        sub("octomap-all", "All frames / OctoMap + A* / exact", &|p| p.with_all_frames(), true),
        sub("octomap-all-noisy", "All frames / OctoMap + A* / noisy", &|p| p.with_all_frames().noisy(), true),
    ];
    let mut fig3 = vec![];
    for c in &a.checkpoint {
        let (step, path) = split_pair(c, "checkpoint")?;
        let step: usize = step.parse().with_context(|| format!("--checkpoint {c}: STEP must be a number"))?;
        fig3.push((step, Row { key: format!("fig3-step-{step}"), label: format!("step {step}"), plan: vnt_pa(&path), needs: vec![path.into()] }));
    }
    fig3.sort_by_key(|(s, _)| *s);
    let curve_suffix = a.curve_limit.map(|n| format!("-first{n}")).unwrap_or_default();
    // (label, step, row): one row per weights file, so seeds of a label and step stay apart.
    let mut curves: Vec<(String, usize, Row)> = vec![];
    for c in &a.curve {
        let (at, path) = split_pair(c, "curve")?;
        let (label, step) = at.rsplit_once(':').with_context(|| format!("--curve {c}: expected LABEL:STEP=WEIGHTS"))?;
        let step: usize = step.parse().with_context(|| format!("--curve {c}: STEP must be a number"))?;
        let key = format!("curve-{}{curve_suffix}", slug(path.trim_end_matches(".bpk")));
        let mut plan = vnt_pa(&path);
        plan.limit = a.curve_limit;
        curves.push((label.to_string(), step, Row { key, label: format!("{label} step {step}"), plan, needs: vec![path.into()] }));
    }
    // The same checkpoints as the network alone (the paper's Fig. 3), where their weights are
    // still here to run or their results kept.
    let runs = a.out.join("runs");
    let curves_alone: Vec<(String, usize, Row)> = curves
        .iter()
        .map(|(l, s, r)| (l.clone(), *s, Row { key: r.key.replacen("curve-", "curve-alone-", 1), plan: r.plan.clone().without_guard(), ..r.clone() }))
        .filter(|(_, _, r)| r.needs.iter().all(|p| p.exists()) || runs.join(&r.key).join("results.json").exists())
        .collect();
    // Table I's rows again, each on the real maps.
    let on_maps = |mut plan: EvalPlan| {
        plan.source = pipeline::eval::EpisodeSource::maps(&a.maps);
        plan
    };
    let real = if a.maps.is_dir() {
        let mut v: Vec<Row> = t1
            .iter()
            .map(|r| Row {
                key: format!("maps-{}", r.key.trim_start_matches("t1-")),
                label: r.label.clone(),
                plan: on_maps(r.plan.clone()),
                needs: r.needs.clone(),
            })
            .collect();
        v.push(row("maps-octomap", "OctoMap + A*", on_maps(EvalPlan::new(PlannerSpec::octomap_astar(a.pixel_stride))), &[]));
        v
    } else {
        vec![]
    };

    let every: Vec<&Row> = test_alone
        .iter()
        .chain(&test_guard)
        .chain(&t1_alone)
        .chain(&t1)
        .chain(&t2)
        .chain(&t3)
        .chain(fig3.iter().map(|(_, r)| r))
        .chain(curves.iter().map(|(_, _, r)| r))
        .chain(curves_alone.iter().map(|(_, _, r)| r))
        .chain(&real)
        .collect();
    if a.run {
        run_missing(&every, &runs)?;
    }
    if a.verify > 0 {
        let rows: Vec<&Row> = test_alone.iter().chain(&test_guard).chain(&t1_alone).chain(&t1).collect();
        verify(&rows, &runs, a.verify)?;
    }
    let load = |r: &Row| load_results(&runs, r);

    let mut md = String::from("# VNT-PA on the project's benchmark: the paper's Sec. IV experiments\n\n");
    md.push_str("Written by `vnt report`. Every row is one closed-loop `vnt eval`, T = 500, success radius 0.2 m. ");
    let _ = write!(
        md,
        "Table I reports on the test split (`{}`: room plans of the validation set's generator from a seed stream of their own, never selected on); checkpoints, averages and decoding were chosen on the validation set (`{}`, 1,000 episodes, 50 worlds), whose Table I follows for reference and which every other table uses. ",
        a.test_episodes.display(),
        pipeline::eval::VAL_EPISODES
    );
    md.push_str("Rows that have not been run say so; `vnt report --run` runs them.\n\n");
    // The guard's STOP radius sits inside the distance field's bias; only rows whose weights
    // are still here could be run again with it.
    let _ = write!(md, "The decoding guard allows STOP within {:.3} m (`sim::episodes::STOP_RADIUS_M`); which rows were run with an earlier radius is said in the comparison section below.\n\n", sim::episodes::STOP_RADIUS_M);
    // Which weights the unlabelled VNT-PA rows are: the report stays on the planner its
    // tables were run with, not necessarily the shipped one.
    let _ = write!(md, "The rows labelled VNT-PA without a step count (Table I's first row and its features-zeroed row, Tables II and III, Fig. 4, the real maps) are the planner in `{w}`.\n\n");
    md.push_str("Table I's rows are models: a model trained with several seeds (`LABEL, seed N`) is one row, mean ± std over the seeds evaluated, their number in the last column.\n\n");
    md.push_str("## Table I: success rate and SPL (%), the network alone, test split\n\n");
    md.push_str("As the paper runs it: each chunk decoded greedily from the network, nothing on top.\n\n");
    model_table(&mut md, &test_alone, &load);
    md.push_str("\n## Table I with the decoding guard, test split: the deployed planner\n\n");
    md.push_str("The same weights decoded as `vnt eval` and the planner node do by default (`models::decode::DecodeGuard`: a query from a pose already queried from takes another first action, STOP is masked where the goal is out of reach). Not the paper's protocol.\n\n");
    model_table(&mut md, &test_guard, &load);
    md.push_str("\n## Table I on the validation split (selection), the network alone\n\n");
    model_table(&mut md, &t1_alone, &load);
    md.push_str("\n## Table I on the validation split (selection), with the decoding guard\n\n");
    model_table(&mut md, &t1, &load);
    md.push_str("\nWhere a model has more seeds of its first leg, the from-scratch curves under Fig. 3 give mean ± std, and so do their tables by kappa and geodesic distance at one training budget (the first leg's 3,000 steps among them).\n\n## Table II: context extension at test time (no retraining)\n\n");
    if let Some(n) = a.subset {
        let _ = write!(md, "Every row of this table runs on the first {n} validation episodes.\n\n");
    }
    table(&mut md, &t2, &load);
    md.push_str("\nCurrent views: at every query the robot's own depth frame is encoded and appended to the context at its pose.\n\n## Table III: VNT-PA vs OctoMap + A*, exact and noisy poses\n\n");
    md.push_str("Noise: uniform ±0.1 m per axis and ±0.2 rad on every frame pose and on the robot pose at every query. ");
    let _ = write!(
        md,
        "OctoMap + A* casts a ray from {}.",
        if a.pixel_stride == 1 {
            "every pixel".to_string()
        } else {
            format!("one pixel in {} along each image direction (1 in {} of all pixels)", a.pixel_stride, a.pixel_stride * a.pixel_stride)
        }
    );
    if let Some(n) = a.subset {
        let _ = write!(md, " Every row of this table runs on the first {n} validation episodes.");
    }
    md.push_str("\n\n");
    table(&mut md, &t3, &load);
    if !fig3.is_empty() {
        md.push_str("\n## Intermediate checkpoints of one lineage (`--checkpoint`)\n\n");
        md.push_str("Late checkpoints of a lineage trained with DAgger, decoded under the guard: how its last legs moved, not how fast a model learns from scratch (that is Fig. 3 from scratch, below).\n\n| step | SR | SPL |\n|---|---|---|\n");
        let mut spl = vec![];
        for (s, r) in &fig3 {
            match load(r) {
                Some(res) => {
                    let o = &res.table[0];
                    let _ = writeln!(md, "| {s} | {:.1} | {:.1} |", o.sr, o.spl);
                    spl.push((*s as f64, o.spl / 100.0));
                }
                None => {
                    let _ = writeln!(md, "| {s} | not run | |");
                }
            }
        }
        let _ = writeln!(md, "\n{}", crossing_80(&spl));
        if spl.len() >= 2 {
            std::fs::create_dir_all(&a.out)?;
            let png = a.out.join("fig3-spl.png");
            let (lo, hi) = (spl[0].0, spl[spl.len() - 1].0);
            pipeline::plot::line_chart(800, 400, lo, hi, &[pipeline::plot::Series { points: &spl, rgb: [200, 30, 160] }], &[(0.8, [120, 120, 120])], &png)?;
            let _ =
                writeln!(md, "\n![fig3-spl.png](fig3-spl.png)\n\nSPL (0 to 100%, magenta) against the training step, from step {lo} to {hi}; dashed: 80% SPL.");
        }
    }
    if !curves.is_empty() {
        curve_section(&mut md, &curves, &load, a.curve_limit, &a.budget, &a.out, false)?;
    }
    if !curves_alone.is_empty() {
        curve_section(&mut md, &curves_alone, &load, a.curve_limit, &a.budget, &a.out, true)?;
    }
    if a.attention > 0 {
        md.push_str("\n## Fig. 4: the summarizer's attention over patch tokens\n\n");
        md.push_str("Each picture: the keyframe's depth (left) and the pooling weights, mean over heads, over its patches (right, red = most attended).\n\n");
        match attention_figures(&a.weights, &a.bags, &a.features, a.attention, &a.out) {
            Ok(pngs) => {
                for p in pngs {
                    let name = p.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
                    let _ = writeln!(md, "![{name}]({name})");
                }
            }
            Err(e) => {
                let _ = writeln!(md, "Not drawn: {e:#}");
            }
        }
    }
    if !real.is_empty() {
        md.push_str("\n## Table I on the real building maps\n\n");
        table(&mut md, &real, &load);
    }
    // The comparison with the paper is written by people, beside the generated tables.
    if let Ok(f) = std::fs::read_to_string(a.out.join("FINDINGS.md")) {
        md.push_str("\n## Comparison with the paper (from report/FINDINGS.md)\n\n");
        md.push_str(&f);
    }
    md.push_str("\n## Commands\n\n```\n");
    let mut seen = std::collections::HashSet::new();
    for r in &every {
        if seen.insert(r.key.clone()) {
            let wall = load(r).map(|x| format!("  # {:.0} s", x.wall_s)).unwrap_or_default();
            let _ = writeln!(md, "vnt eval --out {} {}{wall}", runs.join(&r.key).display(), r.plan.flags().join(" "));
        }
    }
    md.push_str("```\n");
    std::fs::create_dir_all(&a.out)?;
    let json = table1_json(
        &[
            ("test split, network alone", &test_alone),
            ("test split, deployed planner (decoding guard)", &test_guard),
            ("validation split (selection), network alone", &t1_alone),
            ("validation split (selection), deployed planner (decoding guard)", &t1),
        ],
        &load,
    );
    let p = a.out.join("table1.json");
    std::fs::write(&p, serde_json::to_string_pretty(&json)? + "\n").with_context(|| format!("{}", p.display()))?;
    let p = a.out.join("REPORT.md");
    std::fs::write(&p, &md).with_context(|| format!("{}", p.display()))?;
    println!("{md}");
    Ok(())
}

/// Runs, in order, each row that has no `runs/KEY/results.json` yet and whose inputs exist.
pub(crate) fn run_missing(rows: &[&Row], runs: &Path) -> anyhow::Result<()> {
    let mut done = std::collections::HashSet::new();
    for r in rows {
        let dir = runs.join(&r.key);
        if dir.join("results.json").exists() || !done.insert(r.key.clone()) {
            continue;
        }
        if let Some(missing) = r.needs.iter().find(|p| !p.exists()) {
            eprintln!("report: skipping {} ({} is missing)", r.key, missing.display());
            continue;
        }
        eprintln!("report: running {} = vnt eval {}", r.key, r.plan.flags().join(" "));
        let plan = EvalPlan { method: Some(r.label.clone()), ..r.plan.clone() };
        let ev = crate::cmd_eval::run(&plan).with_context(|| format!("report row {}", r.key))?;
        ev.save(&dir, 4).with_context(|| format!("report row {}", r.key))?;
    }
    Ok(())
}

/// Runs the first `n` episodes of each row whose weights are here again and compares them
/// with the row's committed `results.json`, episode by episode: the same outcome, steps and
/// path (to 1e-9 m). Rows without weights are named and left out; a row with weights but
/// no results is an error, as is any difference.
pub(crate) fn verify(rows: &[&Row], runs: &Path, n: usize) -> anyhow::Result<()> {
    let mut bad = vec![];
    let mut checked = 0;
    for r in rows {
        if let Some(missing) = r.needs.iter().find(|p| !p.exists()) {
            eprintln!("report: not verifying {} ({} is missing)", r.key, missing.display());
            continue;
        }
        let Some(kept) = load_results(runs, r) else {
            bad.push(format!("{}: no results under {} to verify", r.key, runs.join(&r.key).display()));
            continue;
        };
        let limit = n.min(kept.episodes.len());
        let plan = EvalPlan { limit: Some(limit), ..r.plan.clone() };
        let ev = crate::cmd_eval::run(&plan).with_context(|| format!("verifying report row {}", r.key))?;
        if ev.report.episodes.len() != limit {
            bad.push(format!("{}: {} episodes ran of the {limit} asked for", r.key, ev.report.episodes.len()));
        }
        for (now, then) in ev.report.episodes.iter().zip(&kept.episodes) {
            let same = now.id == then.id
                && now.success == then.success
                && now.steps == then.steps
                && now.called_stop == then.called_stop
                && (now.path_length_m - then.path_length_m).abs() < 1e-9;
            if !same {
                bad.push(format!(
                    "{} episode {}: now success {} in {} steps over {:.6} m, committed {} {} in {} steps over {:.6} m",
                    r.key, now.id, now.success, now.steps, now.path_length_m, then.id, then.success, then.steps, then.path_length_m
                ));
            }
        }
        checked += 1;
        eprintln!("report: {} verified on its first {limit} episodes", r.key);
    }
    if !bad.is_empty() {
        anyhow::bail!("{} of the report's results do not regenerate:\n{}", bad.len(), bad.join("\n"));
    }
    eprintln!("report: {checked} rows verified");
    Ok(())
}

/// A row's results, if it has been run.
pub(crate) fn load_results(runs: &Path, r: &Row) -> Option<Report> {
    Report::load(&runs.join(&r.key).join("results.json")).ok()
}

/// Where a curve of `(step, SPL in [0, 1])` points first reaches 80% SPL, in words.
fn crossing_80(spl: &[(f64, f64)]) -> String {
    match spl.iter().position(|p| p.1 >= 0.8) {
        // Where the earliest checkpoint is already there, the curve starts too late to
        // place the crossing: say so rather than report a step that is only a bound.
        Some(0) => format!("Already at 80% SPL or more at the earliest checkpoint evaluated (step {}): 80% was first reached at or before it.", spl[0].0),
        Some(k) => format!("First checkpoint at 80% SPL or more: step {} (the one before, step {}, is below).", spl[k].0, spl[k - 1].0),
        None => format!("No checkpoint up to step {} reaches 80% SPL.", spl.last().map_or(0.0, |p| p.0)),
    }
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 { v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (m, var.sqrt())
}

/// `v`'s mean to one decimal, with "± std" where it has several values (seeds).
fn mean_pm(v: &[f64]) -> String {
    match mean_std(v) {
        (m, sd) if v.len() > 1 => format!("{m:.1} ± {sd:.1}"),
        (m, _) => format!("{m:.1}"),
    }
}

/// Fig. 3 from scratch: per model and step, SR and SPL as mean ± std over the seeds that
/// have results, the first step at 80% SPL, and one line per model in a PNG.
/// One colour per model of Fig. 3, named for the legend (the PNG has no text); as many as Table I
/// has models and more, so no two drawn models share one.
const CURVE_COLOURS: [(&str, [u8; 3]); 11] = [
    ("magenta", [200, 30, 160]),
    ("blue", [30, 110, 200]),
    ("orange", [230, 120, 20]),
    ("green", [40, 160, 60]),
    ("purple", [120, 60, 180]),
    ("grey", [120, 120, 120]),
    ("brown", [140, 80, 20]),
    ("teal", [0, 170, 170]),
    ("red", [210, 30, 30]),
    ("black", [20, 20, 20]),
    ("olive", [130, 130, 0]),
];

fn curve_section(
    md: &mut String,
    curves: &[(String, usize, Row)],
    load: &dyn Fn(&Row) -> Option<Report>,
    limit: Option<usize>,
    budgets: &[usize],
    out: &Path,
    alone: bool,
) -> anyhow::Result<()> {
    let (title, decoding, png) = match alone {
        false => ("", "with the decoding guard", "fig3-from-scratch.png"),
        true => (", the network alone", "as the network alone (greedy, nothing on top: the paper's protocol)", "fig3-from-scratch-alone.png"),
    };
    let _ = writeln!(md, "\n## Fig. 3 from scratch{title}: closed-loop SR and SPL of kept checkpoints, per model\n");
    let episodes = limit.map_or("all validation episodes".to_string(), |n| format!("the first {n} validation episodes"));
    let _ = writeln!(md, "Every model trained from a random init with the same command, data and seed schedule (`vnt train --keep-every`); every checkpoint evaluated on {episodes} {decoding}. With several seeds: mean ± std.\n");
    md.push_str("| model | step | SR | SPL | seeds |\n|---|---|---|---|---|\n");
    let mut labels: Vec<&str> = vec![];
    for (l, _, _) in curves {
        if !labels.contains(&l.as_str()) {
            labels.push(l);
        }
    }
    let mut series: Vec<(String, Vec<(f64, f64)>)> = vec![];
    for label in &labels {
        let mut steps: Vec<usize> = curves.iter().filter(|c| c.0 == *label).map(|c| c.1).collect();
        steps.sort_unstable();
        steps.dedup();
        let mut spl = vec![];
        for step in steps {
            let res: Vec<Report> = curves.iter().filter(|c| c.0 == *label && c.1 == step).filter_map(|c| load(&c.2)).collect();
            if res.is_empty() {
                let _ = writeln!(md, "| {label} | {step} | not run | | 0 |");
                continue;
            }
            let srs: Vec<f64> = res.iter().map(|r| r.table[0].sr).collect();
            let spls: Vec<f64> = res.iter().map(|r| r.table[0].spl).collect();
            let _ = writeln!(md, "| {label} | {step} | {} | {} | {} |", mean_pm(&srs), mean_pm(&spls), res.len());
            spl.push((step as f64, mean_std(&spls).0 / 100.0));
        }
        series.push((label.to_string(), spl));
    }
    md.push('\n');
    for (label, spl) in &series {
        if !spl.is_empty() {
            let _ = writeln!(md, "- {label}: {}", crossing_80(spl));
        }
    }
    let drawn: Vec<&(String, Vec<(f64, f64)>)> = series.iter().filter(|(_, p)| p.len() >= 2).collect();
    if !drawn.is_empty() {
        let lo = drawn.iter().flat_map(|(_, p)| p.iter().map(|q| q.0)).fold(f64::INFINITY, f64::min);
        let hi = drawn.iter().flat_map(|(_, p)| p.iter().map(|q| q.0)).fold(0.0, f64::max);
        let lines: Vec<pipeline::plot::Series> =
            drawn.iter().enumerate().map(|(k, (_, p))| pipeline::plot::Series { points: p, rgb: CURVE_COLOURS[k % CURVE_COLOURS.len()].1 }).collect();
        std::fs::create_dir_all(out)?;
        pipeline::plot::line_chart(800, 400, lo, hi, &lines, &[(0.8, [160, 160, 160])], &out.join(png))?;
        let legend: Vec<String> = drawn.iter().enumerate().map(|(k, (l, _))| format!("{l} ({})", CURVE_COLOURS[k % CURVE_COLOURS.len()].0)).collect();
        let _ = writeln!(md, "\n![{png}]({png})\n\nSPL (0 to 100%) against the training step, from step {lo} to {hi}: {}; dashed: 80% SPL.", legend.join(", "));
    }
    // Table I's groups at the largest step every model was evaluated at: the paper's claims
    // about distance and kappa compared at one training budget.
    // Each checkpoint's results read once here, not once per (model, step) asked.
    let done: Vec<&(String, usize, Row)> = curves.iter().filter(|c| load(&c.2).is_some()).collect();
    let evaluated = |label: &str, step: usize| done.iter().any(|c| c.0 == label && c.1 == step);
    let reached = |s: usize| labels.iter().filter(|l| evaluated(l, s)).count();
    let common = done.iter().map(|c| c.1).filter(|&s| reached(s) == labels.len()).max();
    if let Some(step) = common.filter(|_| labels.len() > 1) {
        let _ = writeln!(md, "\n### The same budget for every model: step {step}, by kappa and geodesic distance (mean ± std over seeds)\n");
        seed_table(md, &labels, &done, step, load);
    }
    // Models trained further than the slowest one are compared at the largest step that two
    // or more of them reached as well.
    let shared = done.iter().map(|c| c.1).filter(|&s| reached(s) >= 2).max();
    if let Some(step) = shared.filter(|&s| Some(s) != common) {
        let names: Vec<&str> = labels.iter().copied().filter(|l| evaluated(l, step)).collect();
        let _ = writeln!(
            md,
            "\n### The largest budget two or more models reached: step {step} ({}), by kappa and geodesic distance (mean ± std over seeds)\n",
            names.join(", ")
        );
        seed_table(md, &labels, &done, step, load);
    }
    for &step in budgets.iter().filter(|&&s| Some(s) != common && Some(s) != shared) {
        let names: Vec<&str> = labels.iter().copied().filter(|l| evaluated(l, step)).collect();
        match names.is_empty() {
            true => {
                let _ = writeln!(md, "\n### Step {step}: no model has an evaluated checkpoint there\n");
            }
            false => {
                let _ = writeln!(md, "\n### Step {step} ({}), by kappa and geodesic distance (mean ± std over seeds)\n", names.join(", "));
                seed_table(md, &labels, &done, step, load);
            }
        }
    }
    Ok(())
}

/// Table I's groups, SR and SPL in percent.
const GROUPS: [&str; 7] = ["overall", "kappa<1.2", "kappa[1.2,1.5)", "kappa>=1.5", "d<10", "d[10,15)", "d>=15"];

/// Table I's groups for each model at one training step: mean ± std over the seeds (one
/// checkpoint each) evaluated there, the seed count in the last column.
fn seed_table(md: &mut String, labels: &[&str], done: &[&(String, usize, Row)], step: usize, load: &dyn Fn(&Row) -> Option<Report>) {
    let models: Vec<(String, Vec<Report>)> = labels
        .iter()
        .map(|label| (label.to_string(), done.iter().filter(|c| c.0 == *label && c.1 == step).filter_map(|c| load(&c.2)).collect()))
        .filter(|(_, res): &(String, Vec<Report>)| !res.is_empty())
        .collect();
    seeds_rows(md, &models);
}

/// One row per model: each group's SR and SPL as mean ± std over its seeds' results, then
/// the episodes and the seed count; a model with no results says so.
fn seeds_rows(md: &mut String, models: &[(String, Vec<Report>)]) {
    group_header(md, &["episodes", "seeds"]);
    for (label, res) in models {
        let _ = write!(md, "| {label} |");
        if res.is_empty() {
            md.push_str(" not run |");
            md.push_str(&" |".repeat(2 * GROUPS.len() + 1));
            md.push('\n');
            continue;
        }
        for g in GROUPS {
            let (sr, spl) = group_scores(res, g);
            if sr.is_empty() {
                md.push_str(" - | - |");
                continue;
            }
            let _ = write!(md, " {} | {} |", mean_pm(&sr), mean_pm(&spl));
        }
        let _ = writeln!(md, " {} | {} |", res[0].table.first().map_or(0, |x| x.episodes), res.len());
    }
}

/// SR and SPL of group `g` in each result that has episodes there.
fn group_scores(res: &[Report], g: &str) -> (Vec<f64>, Vec<f64>) {
    res.iter().filter_map(|r| r.table.iter().find(|x| x.group == g && x.episodes > 0)).map(|x| (x.sr, x.spl)).unzip()
}

/// The model a Table I row belongs to: its label without a trailing ", seed N".
fn model_of(label: &str) -> &str {
    match label.rsplit_once(", seed ") {
        Some((m, n)) if !n.is_empty() && n.chars().all(|c| c.is_ascii_digit()) => m,
        _ => label,
    }
}

/// Table I's rows grouped by model, in the order each model first appears.
fn by_model(rows: &[Row]) -> Vec<(String, Vec<&Row>)> {
    let mut out: Vec<(String, Vec<&Row>)> = vec![];
    for r in rows {
        let m = model_of(&r.label);
        match out.iter_mut().find(|(l, _)| l == m) {
            Some((_, v)) => v.push(r),
            None => out.push((m.to_string(), vec![r])),
        }
    }
    out
}

/// Table I: one row per model, its seeds' results as mean ± std.
fn model_table(md: &mut String, rows: &[Row], load: &dyn Fn(&Row) -> Option<Report>) {
    let models: Vec<(String, Vec<Report>)> = by_model(rows).into_iter().map(|(m, rs)| (m, rs.iter().filter_map(|r| load(r)).collect())).collect();
    seeds_rows(md, &models);
}

pub(crate) fn slug(s: &str) -> String {
    s.chars().map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '-' }).collect()
}

/// The header of a table of Table I's groups, with `extra` columns after them.
fn group_header(md: &mut String, extra: &[&str]) {
    md.push_str("| | ");
    for g in GROUPS {
        let _ = write!(md, "{g} SR | SPL | ");
    }
    let _ = writeln!(md, "{} |", extra.join(" | "));
    md.push_str("|---|");
    md.push_str(&"---|---|".repeat(GROUPS.len()));
    md.push_str(&"---|".repeat(extra.len()));
    md.push('\n');
}

/// Table I for machines (`report/table1.json`): per table and model, the method, its
/// weights, decoding and the seeds evaluated, and each group's SR and SPL (mean, and std
/// over seeds: null with one seed). A model not run yet has no groups.
fn table1_json(tables: &[(&str, &[Row])], load: &dyn Fn(&Row) -> Option<Report>) -> serde_json::Value {
    let num = |v: f64| if v.is_finite() { serde_json::json!((v * 10.0).round() / 10.0) } else { serde_json::Value::Null };
    let mut out = vec![];
    for (name, rows) in tables {
        for (method, rs) in by_model(rows) {
            let ran: Vec<(&Row, Report)> = rs.iter().filter_map(|r| load(r).map(|x| (*r, x))).collect();
            let keys: Vec<String> = ran.iter().map(|(r, _)| r.key.clone()).collect();
            let weights: Vec<String> = ran
                .iter()
                .filter_map(|(r, _)| match &r.plan.planner {
                    PlannerSpec::VntPa { weights, .. } => Some(weights.display().to_string()),
                    PlannerSpec::OctomapAstar { .. } => None,
                })
                .collect();
            let res: Vec<Report> = ran.into_iter().map(|(_, x)| x).collect();
            let mut groups = vec![];
            for g in GROUPS {
                let (sr, spl) = group_scores(&res, g);
                if sr.is_empty() {
                    continue;
                }
                let std = |v: &[f64]| if v.len() > 1 { num(mean_std(v).1) } else { serde_json::Value::Null };
                let episodes = res.iter().find_map(|r| r.table.iter().find(|x| x.group == g).map(|x| x.episodes)).unwrap_or(0);
                groups.push(serde_json::json!({
                    "group": g, "episodes": episodes,
                    "sr_mean": num(mean_std(&sr).0), "sr_std": std(&sr),
                    "spl_mean": num(mean_std(&spl).0), "spl_std": std(&spl),
                }));
            }
            let decoding = rs.first().is_none_or(|r| r.plan.options.guard);
            let episodes = rs.first().map(|r| match &r.plan.source {
                EpisodeSource::Files { episodes, .. } => episodes.display().to_string(),
                EpisodeSource::Maps { dir, .. } => dir.display().to_string(),
            });
            out.push(serde_json::json!({
                "table": name,
                "method": method,
                "episodes": episodes,
                "keys": keys,
                "weights": weights,
                "decoding": if decoding { "greedy under the decoding guard" } else { "greedy" },
                "seeds": res.len(),
                "groups": groups,
            }));
        }
    }
    serde_json::json!({ "rows": out })
}

fn table(md: &mut String, rows: &[Row], load: &dyn Fn(&Row) -> Option<Report>) {
    group_header(md, &["episodes"]);
    for r in rows {
        let _ = write!(md, "| {} |", r.label);
        match load(r) {
            Some(res) => {
                for g in GROUPS {
                    match res.table.iter().find(|x| x.group == g && x.episodes > 0) {
                        Some(x) => {
                            let _ = write!(md, " {:.1} | {:.1} |", x.sr, x.spl);
                        }
                        None => md.push_str(" - | - |"),
                    }
                }
                let _ = writeln!(md, " {} |", res.table.first().map_or(0, |x| x.episodes));
            }
            None => {
                md.push_str(" not run |");
                md.push_str(&" |".repeat(2 * GROUPS.len()));
                md.push('\n');
            }
        }
    }
}

/// Draws the summarizer's pooling weights of `n` validation keyframes (spread over the bags)
/// beside their depth frames, as `out/fig4-attention-K.png`.
fn attention_figures(weights: &Path, bags: &Path, features: &Path, n: usize, out: &Path) -> anyhow::Result<Vec<PathBuf>> {
    use models::burn::prelude::*;
    let dev = models::cpu_device();
    let model = models::planner::VntPa::load(weights, &dev)?;
    let bags = pipeline::bags::BagSet::load(bags)?;
    let cache = pipeline::cache::FeatureCache::load(features)?;
    let renderer = sim::DepthRenderer::new(sim::CameraConfig::default());
    let k = renderer.config.intrinsics;
    let t = cache.index.tokens;
    // Both encoders tile the whole frame with a g x g grid (patch-cnn with 10 x 17 pixel
    // patches, the ViTs after resizing to 224 x 224).
    let g = (t as f64).sqrt().round() as u32;
    anyhow::ensure!((g * g) as usize == t, "{}: {t} tokens per frame are not a square patch grid", features.display());
    std::fs::create_dir_all(out)?;
    let mut pngs = vec![];
    let step = (cache.index.bags.len() / n.max(1)).max(1);
    for (fig, b) in (0..cache.index.bags.len()).step_by(step).take(n).enumerate() {
        let (first, count) = cache.index.bags[b];
        if count == 0 {
            continue;
        }
        let e = first + count / 2;
        let tokens = Tensor::<3>::from_data(TensorData::new(cache.entry(e).to_vec(), [1, t, cache.index.dim]), &dev);
        let (_, attn) = model.summarize_with_attention(tokens);
        let w: Vec<f32> = attn.mean_dim(2).reshape([t]).into_data().convert::<f32>().try_to_vec::<f32>().map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let wmax = w.iter().cloned().fold(f32::MIN, f32::max).max(1e-12);
        let p = cache.index.poses[e];
        let world = bags.world(bags.bags[b].world_index);
        let depth = renderer.render(&world, p[0] as f64, p[1] as f64, p[2] as f64, None);
        let left = sim::render::depth_png(&depth, renderer.config.max_range_m as f32);
        let mut img = sim::png::RgbImage::new(2 * k.width + 4, k.height);
        for v in 0..k.height {
            for u in 0..k.width {
                let c = left.get_pixel(u, v);
                img.put_pixel(u, v, c);
                let gray = (c[0] as f32 * 0.3 + c[1] as f32 * 0.59 + c[2] as f32 * 0.11) * 0.6;
                let a = w[((v * g / k.height) * g + u * g / k.width) as usize] / wmax;
                let mix = |base: f32, hot: f32| (base * (1.0 - a) + hot * a).clamp(0.0, 255.0) as u8;
                img.put_pixel(k.width + 4 + u, v, [mix(gray, 255.0), mix(gray, 30.0), mix(gray, 20.0)]);
            }
        }
        let path = out.join(format!("fig4-attention-{fig}.png"));
        img.save(&path).with_context(|| format!("{}", path.display()))?;
        pngs.push(path);
    }
    Ok(pngs)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn results(sr: f64, spl: f64) -> Report {
        let table = vec![sim::episodes::GroupScore { group: "overall".into(), episodes: 300, sr, spl }];
        Report { method: "m".into(), table, wall_s: 1.0, worlds: vec![], episodes: vec![], plan: None }
    }

    #[test]
    fn the_80_percent_crossing_is_placed_between_checkpoints_or_bounded() {
        assert!(crossing_80(&[(250.0, 0.5), (500.0, 0.79), (750.0, 0.81)]).contains("step 750 (the one before, step 500"));
        assert!(crossing_80(&[(250.0, 0.85), (500.0, 0.9)]).contains("at or before it"));
        assert!(crossing_80(&[(250.0, 0.5), (500.0, 0.6)]).contains("No checkpoint up to step 500"));
        let (m, sd) = mean_std(&[80.0, 82.0, 84.0]);
        assert!((m - 82.0).abs() < 1e-12 && (sd - 2.0).abs() < 1e-12, "{m} {sd}");
        assert_eq!(mean_std(&[70.0]), (70.0, 0.0));
    }

    #[test]
    fn table1_json_keeps_the_network_alone_apart_from_the_guarded_planner() {
        let guarded = vec![Row { key: "t1-a".into(), label: "A".into(), plan: vnt_pa("a.bpk"), needs: vec![] }];
        let alone: Vec<Row> = guarded.iter().map(|r| Row { key: format!("alone-{}", r.key), plan: r.plan.clone().without_guard(), ..r.clone() }).collect();
        let load = |r: &Row| (r.key == "alone-t1-a").then(|| results(53.34, 50.66));
        let j = table1_json(&[("network alone", &alone), ("deployed planner (decoding guard)", &guarded)], &load);
        let rows = j["rows"].as_array().expect("rows");
        assert_eq!(rows.len(), 2);
        assert_eq!((rows[0]["decoding"].as_str(), rows[0]["weights"][0].as_str()), (Some("greedy"), Some("a.bpk")));
        assert_eq!(rows[0]["episodes"].as_str(), Some(pipeline::eval::VAL_EPISODES));
        assert_eq!(rows[0]["groups"][0]["sr_mean"], serde_json::json!(53.3));
        assert_eq!(rows[0]["groups"][0]["spl_mean"], serde_json::json!(50.7));
        assert!(rows[0]["groups"][0]["sr_std"].is_null(), "one seed has no std");
        assert_eq!(rows[1]["decoding"].as_str(), Some("greedy under the decoding guard"));
        assert_eq!(rows[1]["groups"].as_array().map(Vec::len), Some(0), "a row not run has no groups");
        assert_eq!(rows[1]["seeds"], serde_json::json!(0));
    }

    #[test]
    fn seeds_of_a_model_make_one_row_with_their_spread() {
        let mk = |key: &str, label: &str| Row { key: key.into(), label: label.into(), plan: vnt_pa(&format!("{key}.bpk")), needs: vec![] };
        let rows = vec![
            mk("ta0", "VNT-TA, 9,000 steps"),
            mk("pa", "VNT-PA, 9,000 steps"),
            mk("ta1", "VNT-TA, 9,000 steps, seed 1"),
            mk("ta2", "VNT-TA, 9,000 steps, seed 2"),
            mk("po", "VNT-PA (poses only), seed count"),
        ];
        assert_eq!(model_of("VNT-TA, 9,000 steps, seed 12"), "VNT-TA, 9,000 steps");
        assert_eq!(model_of("VNT-PA (poses only), seed count"), "VNT-PA (poses only), seed count", "not a seed number");
        let load = |r: &Row| match r.key.as_str() {
            "ta1" => Some(results(20.0, 12.0)),
            "ta2" => Some(results(24.0, 14.0)),
            "pa" => Some(results(80.0, 70.0)),
            _ => None, // seed 0 of VNT-TA has no results here
        };
        let mut md = String::new();
        model_table(&mut md, &rows, &load);
        let lines: Vec<&str> = md.lines().skip(2).collect();
        assert_eq!(lines.len(), 3, "{md}");
        assert!(lines[0].starts_with("| VNT-TA, 9,000 steps | 22.0 ± 2.8 | 13.0 ± 1.4 |") && lines[0].ends_with(" 300 | 2 |"), "{md}");
        assert!(lines[1].starts_with("| VNT-PA, 9,000 steps | 80.0 | 70.0 |") && lines[1].ends_with(" 300 | 1 |"), "{md}");
        assert!(lines[2].starts_with("| VNT-PA (poses only), seed count | not run |"), "{md}");
        assert_eq!(lines[2].matches('|').count(), lines[0].matches('|').count(), "a row not run has every column: {md}");
        let j = table1_json(&[("t", &rows)], &load);
        let ta = &j["rows"][0];
        assert_eq!((ta["seeds"].clone(), ta["keys"].clone()), (serde_json::json!(2), serde_json::json!(["ta1", "ta2"])));
        assert_eq!(ta["weights"], serde_json::json!(["ta1.bpk", "ta2.bpk"]));
        assert_eq!((ta["groups"][0]["sr_mean"].clone(), ta["groups"][0]["sr_std"].clone()), (serde_json::json!(22.0), serde_json::json!(2.8)));
    }

    #[test]
    fn curves_average_seeds_per_step_and_name_what_was_not_run() {
        let mk = |label: &str, step: usize, key: &str| {
            (label.to_string(), step, Row { key: key.into(), label: String::new(), plan: vnt_pa("w.bpk"), needs: vec![] })
        };
        let curves = vec![
            mk("VNT-PA", 500, "pa-s0-500"),
            mk("VNT-PA", 500, "pa-s1-500"),
            mk("VNT-PA", 250, "pa-s0-250"),
            mk("VNT-TA", 500, "ta-s0-500"),
            mk("VNT-TA", 250, "ta-s0-250"),
        ];
        let load = |r: &Row| match r.key.as_str() {
            "pa-s0-500" => Some(results(90.0, 80.0)),
            "pa-s1-500" => Some(results(92.0, 82.0)),
            "pa-s0-250" => Some(results(60.0, 50.0)),
            "ta-s0-500" => Some(results(40.0, 30.0)),
            _ => None,
        };
        let out = std::env::temp_dir().join(format!("vnt-report-test-{}", std::process::id()));
        let mut md = String::new();
        curve_section(&mut md, &curves, &load, Some(300), &[250, 750], &out, false).expect("section");
        assert!(md.contains("| VNT-PA | 250 | 60.0 | 50.0 | 1 |"), "{md}");
        assert!(md.contains("| VNT-PA | 500 | 91.0 ± 1.4 | 81.0 ± 1.4 | 2 |"), "{md}");
        assert!(md.contains("| VNT-TA | 250 | not run | | 0 |"), "{md}");
        assert!(md.contains("- VNT-PA: First checkpoint at 80% SPL or more: step 500"), "{md}");
        assert!(md.contains("- VNT-TA: No checkpoint up to step 500"), "{md}");
        assert!(md.contains("first 300 validation episodes"), "{md}");
        // Only VNT-PA has two evaluated points: it alone is drawn.
        assert!(md.contains("VNT-PA (magenta)") && !md.contains("VNT-TA (blue)"), "{md}");
        assert!(out.join("fig3-from-scratch.png").is_file());
        // Step 500 is the last one both models were evaluated at: one row per model, its seeds
        // averaged, groups without results shown as such.
        let same = md.split("### The same budget for every model: step 500").nth(1).and_then(|t| t.split("###").next()).unwrap_or_else(|| panic!("{md}"));
        assert!(same.contains("| VNT-PA | 91.0 ± 1.4 | 81.0 ± 1.4 | - | - |") && same.contains(" 300 | 2 |"), "{md}");
        assert!(same.contains("| VNT-TA | 40.0 | 30.0 | - | - |") && same.contains(" 300 | 1 |"), "{md}");
        assert!(!same.contains("60.0"), "step 250 is not in the same-budget table: {md}");
        // Every model reached step 500 as well, so no second budget table.
        assert!(!md.contains("### The largest budget two or more models reached"), "{md}");
        // Asked-for budgets: step 250 has VNT-PA alone (VNT-TA's is not run); step 750 nothing.
        let asked = md.split("### Step 250 (VNT-PA)").nth(1).and_then(|t| t.split("###").next()).unwrap_or_else(|| panic!("{md}"));
        assert!(asked.contains("| VNT-PA | 60.0 | 50.0 |") && !asked.contains("| VNT-TA |"), "{md}");
        assert!(md.contains("### Step 750: no model has an evaluated checkpoint there"), "{md}");
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn every_drawn_model_of_table_one_gets_its_own_colour() {
        let models = ["VNT-PA", "keys-only", "poses only", "VNT-TA", "VNT-PF", "VNT-PF (Fourier)", "Causal", "SRU", "LSTM"];
        let curves: Vec<(String, usize, Row)> = models
            .iter()
            .flat_map(|m| [500, 1000].map(|s| (m.to_string(), s, Row { key: format!("{m}-{s}"), label: String::new(), plan: vnt_pa("w.bpk"), needs: vec![] })))
            .collect();
        let load = |_: &Row| Some(results(50.0, 40.0));
        let out = std::env::temp_dir().join(format!("vnt-report-colours-{}", std::process::id()));
        let mut md = String::new();
        curve_section(&mut md, &curves, &load, Some(300), &[], &out, false).expect("section");
        let legend = md.lines().find(|l| l.starts_with("SPL (0 to 100%) against the training step")).unwrap_or_else(|| panic!("{md}"));
        let mut named: Vec<&str> = models
            .iter()
            .map(|m| {
                let at = legend.find(&format!("{m} (")).unwrap_or_else(|| panic!("{m} not in {legend}")) + m.len() + 2;
                legend[at..].split(')').next().unwrap_or_default()
            })
            .collect();
        named.sort_unstable();
        named.dedup();
        assert_eq!(named.len(), models.len(), "{legend}");
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn models_trained_further_are_also_compared_at_their_largest_shared_step() {
        let mk = |label: &str, step: usize, key: &str| {
            (label.to_string(), step, Row { key: key.into(), label: String::new(), plan: vnt_pa("w.bpk"), needs: vec![] })
        };
        let curves = vec![
            mk("VNT-PA", 500, "pa-500"),
            mk("VNT-PA", 9000, "pa-9000"),
            mk("VNT-TA", 500, "ta-500"),
            mk("VNT-TA", 9000, "ta-9000"),
            mk("SRU", 500, "sru-500"),
            mk("SRU", 9000, "sru-9000"),
        ];
        let load = |r: &Row| match r.key.as_str() {
            "pa-500" => Some(results(20.0, 15.0)),
            "pa-9000" => Some(results(81.0, 73.0)),
            "ta-500" => Some(results(6.0, 3.0)),
            "ta-9000" => Some(results(25.0, 15.0)),
            "sru-500" => Some(results(17.0, 10.0)),
            _ => None, // SRU's 9,000-step checkpoint is not evaluated
        };
        let out = std::env::temp_dir().join(format!("vnt-report-test-shared-{}", std::process::id()));
        let mut md = String::new();
        curve_section(&mut md, &curves, &load, Some(300), &[500], &out, false).expect("section");
        assert!(md.contains("### The same budget for every model: step 500"), "{md}");
        assert_eq!(md.matches("### ").count(), 2, "a budget asked for that is already shown is not repeated: {md}");
        let second = md.split("### The largest budget two or more models reached: step 9000 (VNT-PA, VNT-TA)").nth(1).unwrap_or_else(|| panic!("{md}"));
        assert!(second.contains("| VNT-PA | 81.0 | 73.0 |") && second.contains("| VNT-TA | 25.0 | 15.0 |"), "{md}");
        assert!(!second.contains("| SRU |") && !second.contains("| 20.0 | 15.0 |"), "{md}");
        let _ = std::fs::remove_dir_all(&out);
    }
}
