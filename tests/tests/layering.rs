//! The workspace's layering rules (ARCHITECTURE.md, "Invariants"), read from `cargo metadata`:
//! every dependency kind counts, so a test-only edge breaks a rule too.

use std::collections::BTreeMap;

/// Workspace crate -> the workspace crates it declares as dependencies (any kind).
fn workspace_edges() -> BTreeMap<String, Vec<String>> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = std::process::Command::new(cargo)
        .args(["metadata", "--format-version", "1", "--no-deps", "--offline"])
        .current_dir(&root)
        .output()
        .expect("cargo metadata runs");
    assert!(out.status.success(), "cargo metadata: {}", String::from_utf8_lossy(&out.stderr));
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).expect("metadata is JSON");
    let packages = meta["packages"].as_array().expect("packages");
    let names: Vec<String> = packages.iter().filter_map(|p| p["name"].as_str().map(String::from)).collect();
    packages
        .iter()
        .map(|p| {
            let deps = p["dependencies"]
                .as_array()
                .map_or(vec![], |d| d.iter().filter_map(|d| d["name"].as_str()).filter(|n| names.iter().any(|x| x == n)).map(String::from).collect());
            (p["name"].as_str().unwrap_or_default().to_string(), deps)
        })
        .collect()
}

/// Every workspace crate `from` reaches through declared dependencies.
fn reaches(edges: &BTreeMap<String, Vec<String>>, from: &str) -> Vec<String> {
    let mut seen: Vec<String> = vec![];
    let mut stack = vec![from.to_string()];
    while let Some(c) = stack.pop() {
        for d in edges.get(&c).into_iter().flatten() {
            if !seen.contains(d) {
                seen.push(d.clone());
                stack.push(d.clone());
            }
        }
    }
    seen
}

/// `(crate, crates it must never reach, why)`.
const RULES: &[(&str, &[&str], &str)] = &[
    ("messages", &["transport", "nodes", "launch", "sim", "perception", "models", "pipeline", "vnt"], "messages is plain data"),
    ("transport", &["nodes", "launch", "sim", "perception", "models", "pipeline", "vnt"], "the transport knows messages only"),
    ("nodes", &["pipeline", "vnt", "tests"], "the runtime never depends on the benchmark or training code"),
    ("launch", &["nodes", "sim", "perception", "models", "pipeline", "vnt"], "the launcher starts processes; it links none of them"),
    ("models", &["messages", "transport", "nodes", "launch", "pipeline", "vnt"], "models never see messages"),
    ("sim", &["messages", "transport", "nodes", "perception", "models", "pipeline", "vnt"], "the simulator is sans-IO and self-contained"),
    ("perception", &["transport", "nodes", "pipeline", "vnt"], "perception is a library under the nodes"),
];

#[test]
fn layers_only_point_down() {
    let edges = workspace_edges();
    assert!(edges.contains_key("nodes") && edges.contains_key("pipeline"), "workspace read: {:?}", edges.keys());
    let mut broken = vec![];
    for (krate, never, why) in RULES {
        let reached = reaches(&edges, krate);
        for n in *never {
            if reached.iter().any(|r| r == n) {
                broken.push(format!("`{krate}` reaches `{n}` ({why})"));
            }
        }
    }
    assert!(broken.is_empty(), "layering broken:\n{}", broken.join("\n"));
}
