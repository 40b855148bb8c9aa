//! The `vnt` command line on input it cannot use: the error names the file and what to do.

use std::path::PathBuf;
use std::process::Command;

const VNT: &str = env!("CARGO_BIN_EXE_vnt");

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn eval_without_its_feature_cache_names_the_command_that_makes_it() {
    let missing = std::env::temp_dir().join(format!("vnt-no-features-{}", std::process::id()));
    let out = Command::new(VNT).current_dir(repo()).args(["eval", "--limit", "1", "--features"]).arg(&missing).output().expect("run vnt");
    assert!(!out.status.success(), "eval ran without features");
    let err = String::from_utf8_lossy(&out.stderr);
    let json = format!("{}.json", missing.display());
    assert!(err.contains(&json) && err.contains("no feature cache here"), "{err}");
    assert!(err.contains(&format!("vnt data features --bags data/val_bags_v1.json --out {}", missing.display())), "{err}");
    assert!(!missing.with_extension("json").exists(), "the failed eval wrote a cache");
}

#[test]
fn eval_rejects_a_beam_over_the_rotation_ensemble_and_a_zero_width_naming_the_flags() {
    for (args, want) in [
        (["--beam", "2", "--rotations", "3"], "--beam 2 with --rotations 3"),
        (["--beam", "0", "--rotations", "1"], "--beam must be at least 1, got 0"),
        (["--beam", "1", "--rotations", "0"], "--rotations must be at least 1, got 0"),
    ] {
        let out = Command::new(VNT).current_dir(repo()).args(["eval", "--limit", "1"]).args(args).output().expect("run vnt");
        assert!(!out.status.success(), "eval ran with {args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(want), "{args:?}: {err}");
    }
}

#[test]
fn compare_runs_the_missing_cells_once_and_tables_what_it_has() {
    let tmp = std::env::temp_dir().join(format!("vnt-compare-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let none = tmp.join("absent");
    // No feature caches and no maps: only OctoMap + A* can run, on 2 validation episodes
    // (also standing in for the test set, whose buildings take longer to fuse).
    let args = |run: bool| {
        let mut v: Vec<String> = ["compare", "--limit", "2", "--test-bags", "data/val_bags_v1.json", "--test-episodes", "data/val_episodes_v1.json"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        for flag in ["--val-features", "--test-features", "--maps"] {
            v.extend([flag.to_string(), none.display().to_string()]);
        }
        v.extend(["--noise-maps", "2", "--pixel-stride", "4", "--out"].iter().map(|s| s.to_string()));
        v.push(tmp.display().to_string());
        if run {
            v.push("--run".into());
        }
        v
    };
    let out = Command::new(VNT).current_dir(repo()).args(args(true)).output().expect("run vnt");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("skipping cmp-vnt-pa-cpu-guard-exact-val-first2") && err.contains("absent.json is missing"), "{err}");
    let md = std::fs::read_to_string(tmp.join("COMPARE-vnt-pa-cpu.md")).expect("table");
    let row = |label: &str| md.lines().find(|l| l.starts_with(&format!("| {label} |"))).unwrap_or_else(|| panic!("no row {label}: {md}")).to_string();
    for label in ["OctoMap + A*", "OctoMap + A*, noisy poses"] {
        let line = row(label);
        let cells: Vec<&str> = line.split('|').map(str::trim).filter(|c| !c.is_empty()).skip(1).collect();
        assert_eq!(cells.len(), 2, "{label}: validation and test only: {md}");
        for c in &cells {
            let (sr, spl) = c.split_once(" / ").unwrap_or_else(|| panic!("{label}: {c}"));
            let (sr, spl): (f64, f64) = (sr.parse().expect("SR"), spl.parse().expect("SPL"));
            assert!([0.0, 50.0, 100.0].contains(&sr) && spl <= sr, "{label}: {c}");
        }
    }
    assert!(row("VNT-PA, network alone").contains("not run"), "{md}");
    let results = tmp.join("runs/cmp-octomap-s4-pool2-octomap-noisy-val-first2/results.json");
    let first = std::fs::metadata(&results).and_then(|m| m.modified()).expect("the noisy cell's results");
    // Again: nothing is run twice, and the same table comes out.
    let again = Command::new(VNT).current_dir(repo()).args(args(true)).output().expect("run vnt");
    assert!(again.status.success());
    assert!(!String::from_utf8_lossy(&again.stderr).contains("running cmp-octomap"), "a cell ran twice");
    assert_eq!(std::fs::metadata(&results).and_then(|m| m.modified()).expect("results"), first);
    assert_eq!(std::fs::read_to_string(tmp.join("COMPARE-vnt-pa-cpu.md")).expect("table"), md);
    let _ = std::fs::remove_dir_all(&tmp);
}

#[test]
fn monitor_to_a_closed_port_fails_at_once_naming_the_endpoint() {
    let port = std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).expect("a free port").port();
    let t = std::time::Instant::now();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let out = Command::new(VNT).args(["monitor", "--connect", &endpoint, "--seconds", "30"]).output().expect("run vnt");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains(&endpoint) && err.contains("cannot reach"), "{err}");
    assert!(t.elapsed() < std::time::Duration::from_secs(10), "took {:?}", t.elapsed());
    let out = Command::new(VNT).args(["monitor", "--connect", "tcp/no-such-host.invalid:7447", "--seconds", "30"]).output().expect("run vnt");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("cannot resolve no-such-host.invalid:7447"), "{err}");
}
