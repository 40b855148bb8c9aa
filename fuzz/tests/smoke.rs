//! A short, reproducible fuzz run of every target (the long runs are `vnt fuzz`; their
//! figures are in RELIABILITY.md), and the replay of every input that ever crashed one.

use std::time::Duration;

#[test]
fn every_target_survives_a_short_fuzz_run() {
    let targets = fuzz::targets();
    assert_eq!(
        targets.iter().map(|t| t.name).collect::<Vec<_>>(),
        ["manifest", "wire", "map_server", "tum", "tum_png", "recovery", "context", "state", "weights", "mcap"]
    );
    for t in &targets {
        let seeds = (t.seeds)();
        assert!(!seeds.is_empty(), "{}: no seeds", t.name);
        // The seeds are valid inputs: the fuzzer starts from accepted ground.
        let accepted = seeds.iter().filter(|s| matches!(fuzz::run_one(t, s), Ok(Ok(())))).count();
        assert!(accepted >= 1, "{}: no seed is accepted", t.name);
        let r = fuzz::fuzz(t, Duration::from_secs(30), 50_000, 1, None);
        assert!(
            r.crashes.is_empty(),
            "{}: {:?}",
            t.name,
            r.crashes.iter().map(|(i, p)| (String::from_utf8_lossy(&i[..i.len().min(200)]).into_owned(), p)).collect::<Vec<_>>()
        );
        assert!(r.execs >= 50_000 || r.seconds >= 30.0, "{}: {r:?}", t.name);
        // Mutations reach more than one way of being wrong.
        assert!(r.kinds >= 3, "{}: only {} error kinds: {r:?}", t.name, r.kinds);
    }
}

/// libFuzzer's corpus (`corpus/`, what the coverage-guided runs kept) and every input that
/// once crashed a target (`regressions/`), replayed on the stable build.
#[test]
fn the_corpus_and_the_inputs_that_once_crashed_a_target_are_handled() {
    let root = std::path::Path::new(&std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").to_string())).to_path_buf();
    let mut counts = std::collections::BTreeMap::new();
    for t in fuzz::targets() {
        for kind in ["corpus", "regressions"] {
            let Ok(rd) = std::fs::read_dir(root.join(kind).join(t.name)) else { continue };
            for f in rd.flatten() {
                let input = std::fs::read(f.path()).expect("read input");
                assert!(fuzz::run_one(&t, &input).is_ok(), "{} panics on {}", t.name, f.path().display());
                *counts.entry((kind, t.name)).or_insert(0) += 1;
            }
        }
    }
    eprintln!("replayed: {counts:?}");
    // Every target has a committed corpus: the coverage-guided runs are not optional.
    for t in fuzz::targets() {
        assert!(counts.get(&("corpus", t.name)).is_some_and(|&n| n > 0), "no corpus for {} in fuzz/corpus/{}", t.name, t.name);
    }
}
