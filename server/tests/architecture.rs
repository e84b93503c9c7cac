//! The crate layout of ARCHITECTURE.md, checked: which ispace crate may use which, what the
//! pipeline and the numeric crates must not depend on, and that they never touch the file
//! system. Read from the manifests and the sources, so a new edge fails here first.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Folder, package name, and the ispace crates it may depend on (normal dependencies).
const LAYOUT: &[(&str, &str, &[&str])] = &[
    ("core", "ispace-core", &[]),
    ("formats", "formats", &["ispace-core"]),
    ("visualhull", "visualhull", &["ispace-core"]),
    ("segmentation", "segmentation", &["ispace-core", "visualhull"]),
    ("pipeline", "pipeline", &["ispace-core", "visualhull", "segmentation"]),
    ("fixtures", "fixtures", &["ispace-core"]),
    ("pose", "pose", &["ispace-core"]),
    ("server", "ispace", &["ispace-core", "formats", "visualhull", "segmentation", "pipeline", "fixtures", "pose"]),
];

/// External crates that would break a crate's invariant.
const FORBIDDEN: &[(&str, &[&str])] = &[
    ("ispace-core", &["yaml_serde", "serde_json", "tokio", "axum", "rusqlite", "tar", "flate2", "ureq"]),
    ("formats", &["tokio", "axum", "rusqlite", "ureq"]),
    ("pipeline", &["tokio", "axum", "rusqlite", "ureq", "tar", "flate2", "yaml_serde"]),
    ("visualhull", &["tokio", "axum", "rusqlite", "yaml_serde", "serde_json"]),
    ("segmentation", &["tokio", "axum", "rusqlite", "yaml_serde", "serde_json"]),
];

/// Crates whose library code never touches the file system.
const NO_FILE_SYSTEM: &[&str] = &["core", "visualhull", "segmentation", "pipeline", "pose", "fixtures"];

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("the workspace holds server/").to_owned()
}

/// The `[dependencies]` of a manifest, by name (`name.workspace = true`, `name = ...`,
/// `name = { ... }`), without `[dev-dependencies]` or other tables.
fn dependencies(manifest: &str) -> Vec<String> {
    let mut in_table = false;
    let mut names = Vec::new();
    for line in manifest.lines().map(str::trim) {
        if line.starts_with('[') {
            in_table = line == "[dependencies]";
            continue;
        }
        if !in_table || line.is_empty() || line.starts_with('#') {
            continue;
        }
        let name = line.split(['=', '.', ' ']).next().unwrap_or_default().trim();
        if !name.is_empty() {
            names.push(name.to_owned());
        }
    }
    names
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap().map(Result::unwrap) {
        let path = entry.path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

#[test]
fn the_members_are_the_layout() {
    let root = std::fs::read_to_string(workspace().join("Cargo.toml")).unwrap();
    let members = root.lines().find(|l| l.starts_with("members")).unwrap();
    let listed: Vec<&str> = members.split('"').skip(1).step_by(2).collect();
    let expected: Vec<&str> = LAYOUT.iter().map(|(dir, _, _)| *dir).collect();
    assert_eq!(listed, expected, "a new crate belongs in LAYOUT here and in ARCHITECTURE.md");
}

#[test]
fn dependency_edges_follow_the_data_flow() {
    let ours: Vec<&str> = LAYOUT.iter().map(|(_, name, _)| *name).collect();
    let mut edges = BTreeMap::new();
    for (dir, name, allowed) in LAYOUT {
        let manifest = std::fs::read_to_string(workspace().join(dir).join("Cargo.toml")).unwrap();
        assert!(manifest.contains(&format!("name = \"{name}\"")), "{dir}/Cargo.toml names another package");
        let deps = dependencies(&manifest);
        for dep in deps.iter().filter(|d| ours.contains(&d.as_str())) {
            assert!(allowed.contains(&dep.as_str()), "{name} must not depend on {dep}");
        }
        if let Some((_, forbidden)) = FORBIDDEN.iter().find(|(n, _)| n == name) {
            let bad: Vec<&String> = deps.iter().filter(|d| forbidden.contains(&d.as_str())).collect();
            assert!(bad.is_empty(), "{name} must not depend on {bad:?}");
        }
        edges.insert(*name, deps);
    }
    // The parser must see the edges that are there, or the test could not fail.
    assert!(edges["pipeline"].iter().any(|d| d == "segmentation"), "{edges:?}");
    assert!(edges["ispace"].iter().any(|d| d == "tokio"), "{edges:?}");
    assert!(edges["ispace-core"].iter().any(|d| d == "nalgebra"), "{edges:?}");
}

#[test]
fn the_pipeline_and_the_numeric_crates_never_touch_the_file_system() {
    for dir in NO_FILE_SYSTEM {
        let mut files = Vec::new();
        rust_files(&workspace().join(dir).join("src"), &mut files);
        assert!(!files.is_empty(), "{dir}/src has no sources");
        for file in files {
            let text = std::fs::read_to_string(&file).unwrap();
            for (n, line) in text.lines().enumerate() {
                let code = line.split("//").next().unwrap_or_default();
                for needle in ["std::fs", "fs::", "File::", "read_dir(", "tempfile"] {
                    assert!(
                        !code.contains(needle),
                        "{}:{}: {needle} in a crate that must not touch files",
                        file.display(),
                        n + 1
                    );
                }
            }
        }
    }
}

#[test]
fn each_library_states_its_invariant() {
    for (dir, name, _) in LAYOUT {
        let lib = std::fs::read_to_string(workspace().join(dir).join("src/lib.rs")).unwrap();
        assert!(lib.starts_with("//!"), "{name}: lib.rs opens with its crate documentation");
        assert!(lib.contains("Architecture invariant:"), "{name}: lib.rs states its architecture invariant");
    }
}
