//! A short, reproducible fuzz run of every target (the long runs are `vnt fuzz`; their
//! figures are in RELIABILITY.md), and the replay of every input that ever crashed one.

use std::time::Duration;

#[test]
fn every_target_survives_a_short_fuzz_run() {
    let targets = fuzz::targets();
    assert_eq!(targets.iter().map(|t| t.name).collect::<Vec<_>>(), ["manifest", "wire", "map_server", "tum", "tum_png"]);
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

#[test]
fn inputs_that_once_crashed_a_target_are_handled() {
    let dir = std::path::Path::new(&std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").to_string())).join("regressions");
    let mut n = 0;
    for t in fuzz::targets() {
        let Ok(rd) = std::fs::read_dir(dir.join(t.name)) else { continue };
        for f in rd.flatten() {
            let input = std::fs::read(f.path()).expect("read regression");
            assert!(fuzz::run_one(&t, &input).is_ok(), "{} panics on {}", t.name, f.path().display());
            n += 1;
        }
    }
    eprintln!("{n} regression inputs replayed");
}
