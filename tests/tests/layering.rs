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

/// A crate's source files as module path -> (file, the non-test code). `src/a/mod.rs` and
/// `src/a.rs` are `a`; `lib.rs` and `main.rs` are the crate root, "".
fn modules(krate: &std::path::Path) -> BTreeMap<String, (std::path::PathBuf, String)> {
    fn walk(dir: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
        for e in std::fs::read_dir(dir).expect("source dir").flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }
    let src = krate.join("src");
    let mut files = vec![];
    if src.is_dir() {
        walk(&src, &mut files);
    }
    files
        .into_iter()
        .map(|p| {
            let rel = p.strip_prefix(&src).expect("under src").with_extension("");
            let mut parts: Vec<String> = rel.iter().map(|c| c.to_string_lossy().into_owned()).collect();
            if matches!(parts.last().map(String::as_str), Some("mod" | "lib" | "main")) {
                parts.pop();
            }
            let text = std::fs::read_to_string(&p).expect("source file");
            // What follows the first `#[cfg(test)]` is a file's tests (the project's layout).
            let code = text.split("#[cfg(test)]").next().unwrap_or_default().to_string();
            (parts.join("::"), (p, code))
        })
        .collect()
}

/// The modules of `mods` that `code` (a file of module `from`) names by `crate::` or
/// `super::` paths, comments left out.
fn imports(mods: &BTreeMap<String, (std::path::PathBuf, String)>, from: &str, code: &str) -> Vec<String> {
    let mut found = vec![];
    let parent = from.rsplit_once("::").map_or("", |(p, _)| p);
    for line in code.lines().map(str::trim_start).filter(|l| !l.starts_with("//")) {
        for (prefix, base) in [("crate::", ""), ("super::", parent)] {
            for (i, _) in line.match_indices(prefix) {
                let path: String = line[i + prefix.len()..].chars().take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':').collect();
                let mut parts: Vec<&str> = path.split("::").filter(|s| !s.is_empty()).collect();
                // The longest prefix of the path that is a module of the crate; an item of
                // the base module itself when none is.
                let module = loop {
                    let m = match (base.is_empty(), parts.is_empty()) {
                        (_, true) => base.to_string(),
                        (true, false) => parts.join("::"),
                        (false, false) => format!("{base}::{}", parts.join("::")),
                    };
                    if mods.contains_key(&m) || parts.is_empty() {
                        break m;
                    }
                    parts.pop();
                };
                if module != from && mods.contains_key(&module) && !found.contains(&module) {
                    found.push(module);
                }
            }
        }
    }
    found
}

const CRATES: &[&str] = &["messages", "transport", "nodes", "launch", "sim", "perception", "models", "pipeline", "vnt", "tests", "fuzz"];

#[test]
fn no_two_source_files_import_each_other_and_none_is_over_800_lines() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut broken = vec![];
    let mut seen = 0;
    for krate in CRATES {
        let mods = modules(&root.join(krate));
        let deps: BTreeMap<&String, Vec<String>> = mods.iter().map(|(m, (_, code))| (m, imports(&mods, m, code))).collect();
        for (m, (path, code)) in &mods {
            seen += 1;
            for d in &deps[m] {
                if m < d && deps.get(d).is_some_and(|back| back.contains(m)) {
                    broken.push(format!("{} and {} import each other", path.display(), mods[d].0.display()));
                }
            }
            if code.lines().count() > 800 {
                broken.push(format!("{} has {} lines outside its tests (at most 800)", path.display(), code.lines().count()));
            }
        }
    }
    assert!(seen > 100, "read only {seen} source files");
    assert!(broken.is_empty(), "{}", broken.join("\n"));
}

#[test]
fn a_mutual_import_is_found() {
    let mut mods = BTreeMap::new();
    mods.insert("a".to_string(), (std::path::PathBuf::from("a.rs"), "use crate::b::Thing;\n// crate::c is only named\n".to_string()));
    mods.insert("b".to_string(), (std::path::PathBuf::from("b.rs"), "fn f() { crate::a::g() }".to_string()));
    mods.insert("c".to_string(), (std::path::PathBuf::from("c.rs"), "use crate::helper;".to_string()));
    mods.insert(String::new(), (std::path::PathBuf::from("lib.rs"), String::new()));
    mods.insert("b::d".to_string(), (std::path::PathBuf::from("b/d.rs"), "use super::Thing;".to_string()));
    assert_eq!(imports(&mods, "a", &mods["a"].1), vec!["b".to_string()]);
    assert_eq!(imports(&mods, "b", &mods["b"].1), vec!["a".to_string()]);
    assert_eq!(imports(&mods, "b::d", &mods["b::d"].1), vec!["b".to_string()]);
    assert_eq!(imports(&mods, "c", &mods["c"].1), vec![String::new()], "an item of the crate root");
}
