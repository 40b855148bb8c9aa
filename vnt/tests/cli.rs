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
