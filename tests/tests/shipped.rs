//! The files the repository ships: the fixed validation set and the trained weights.

use models::encoder::FrameEncoder;
use pipeline::bags::{BagSet, EpisodeSet};
use std::path::PathBuf;

fn repo() -> PathBuf {
    PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").to_string())).join("..")
}

#[test]
fn validation_set_has_every_group_of_table_one() {
    let bags = BagSet::load(&repo().join("data/val_bags_v1.json")).expect("val bags");
    let eps = EpisodeSet::load(&repo().join("data/val_episodes_v1.json")).expect("val episodes");
    let st = pipeline::bags::stats(&bags, Some(&eps));
    assert!(st.worlds >= 50 && st.bags >= 250 && st.episodes >= 1000, "{st:?}");
    assert!(st.episodes_by_group.iter().all(|(_, n)| *n >= 100), "{:?}", st.episodes_by_group);
    assert!(bags.bags.iter().all(|b| !b.keyframes.is_empty() && b.keyframes.windows(2).all(|w| w[0] < w[1])));
    // Episodes point at bags of their own world.
    for e in &eps.episodes {
        assert_eq!(bags.bags[e.bag].world, e.world);
    }
}

#[test]
fn shipped_encoder_and_planner_load_and_act() {
    let dev = models::cpu_device();
    let enc = models::encoder::PatchEncoder::load(&tests::weights_dir().join("encoder-patch-cnn-v1.bpk"), dev.clone()).expect("encoder");
    let planner_path = tests::weights_dir().join("vnt-pa-cpu.bpk");
    let planner = models::planner::VntPa::load(&planner_path, &dev).expect("planner weights");
    // One validation episode, closed loop, with features computed here.
    let bags = BagSet::load(&repo().join("data/val_bags_v1.json")).expect("val bags");
    let eps = EpisodeSet::load(&repo().join("data/val_episodes_v1.json")).expect("val episodes");
    let ep = eps.episodes[0].clone();
    let sub = BagSet { bags: vec![bags.bags[ep.bag].clone()], ..bags.clone() };
    let one = EpisodeSet { episodes: vec![sim::Episode { bag: 0, ..ep }], ..eps.clone() };
    let cache = pipeline::cache::build_cache(&sub, &enc, false, &|_| {}).expect("cache");
    assert_eq!(cache.index.encoder, enc.name());
    let t = pipeline::eval::evaluate(&planner, &one, &sub, &cache, &Default::default(), &dev, &|_| {});
    assert_eq!(t.len(), 1);
    assert!(t[0].result.steps >= 1 && t[0].result.steps <= 500);
    assert!(t[0].path.iter().all(|p| p.x.is_finite() && p.y.is_finite()));
}

#[test]
fn corrupt_weights_are_a_clear_error() {
    let dir = std::env::temp_dir().join(format!("vnt-badweights-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    let p = dir.join("bad.bpk");
    std::fs::write(&p, b"not a burnpack").expect("write");
    let e = models::encoder::PatchEncoder::load(&p, models::cpu_device()).err().expect("must fail").to_string();
    assert!(e.contains("bad.bpk"), "{e}");
}
