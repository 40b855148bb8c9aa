//! Shared helpers for the end-to-end tests in `tests/tests/`.

use pipeline::bags::{generate_bags, BagSet};
use sim::procgen::Split;

/// A small validation bag set (first `worlds` worlds, one bag each) with keyframes.
pub fn small_bags(worlds: u32) -> BagSet {
    let mut set = generate_bags(Split::Val, worlds, 1, 42, &|_| {});
    pipeline::cache::select_keyframes(&mut set, &perception::KeyframeConfig::default());
    set
}

/// The shipped weights directory.
pub fn weights_dir() -> std::path::PathBuf {
    std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").to_string())).join("../models/weights")
}
