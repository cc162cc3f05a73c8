//! Architecture invariants, enforced rather than promised (in the spirit
//! of rust-analyzer's tidy tests): read the workspace's dependency graph
//! from `cargo metadata` and its sources from disk, and fail on a crate
//! boundary crossed.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ sits in the workspace").to_path_buf()
}

/// Each workspace crate and the project crates it depends on (normal
/// dependencies only: tests may read ground truth to judge).
fn project_dependencies() -> BTreeMap<String, BTreeSet<String>> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = std::process::Command::new(cargo)
        .args(["metadata", "--format-version", "1", "--no-deps", "--offline"])
        .current_dir(workspace_root())
        .output()
        .expect("cargo metadata runs");
    assert!(out.status.success(), "cargo metadata failed: {}", String::from_utf8_lossy(&out.stderr));
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).expect("cargo metadata prints JSON");
    let mut graph = BTreeMap::new();
    for p in meta["packages"].as_array().expect("packages") {
        let name = p["name"].as_str().expect("name").to_string();
        let deps = p["dependencies"]
            .as_array()
            .expect("dependencies")
            .iter()
            .filter(|d| d["kind"].is_null())
            .filter_map(|d| d["name"].as_str())
            .filter(|d| d.starts_with("bestshot"))
            .map(str::to_string)
            .collect();
        graph.insert(name, deps);
    }
    graph
}

/// Every project crate `name` reaches through normal dependencies.
fn reaches(graph: &BTreeMap<String, BTreeSet<String>>, name: &str) -> BTreeSet<String> {
    let mut seen = BTreeSet::new();
    let mut stack = vec![name.to_string()];
    while let Some(n) = stack.pop() {
        for d in graph.get(&n).into_iter().flatten() {
            if seen.insert(d.clone()) {
                stack.push(d.clone());
            }
        }
    }
    seen
}

#[test]
fn agents_and_the_coordinator_never_reach_the_simulated_world() {
    let graph = project_dependencies();
    for process in ["bestshot-agent", "bestshot-coordinator", "bestshot-link", "bestshot-mission"] {
        assert!(graph.contains_key(process), "{process} is not a workspace crate");
        let reached = reaches(&graph, process);
        assert!(
            !reached.contains("bestshot-sim"),
            "{process} depends on bestshot-sim (through {reached:?}): ground truth must reach an agent only as \
             sensor frames (invariant 2)"
        );
    }
}

#[test]
fn proto_and_core_depend_on_no_other_project_crate() {
    let graph = project_dependencies();
    for base in ["bestshot-proto", "bestshot-core"] {
        assert_eq!(graph[base], BTreeSet::new(), "{base} must stand alone");
    }
    // Nothing depends on the binary's crate.
    for (name, deps) in &graph {
        assert!(!deps.contains("bestshot"), "{name} depends on the bestshot command's crate");
    }
}

/// `.rs` files under `dir`.
fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).expect("readable source directory").flatten() {
        let p = e.path();
        // Tests may pin the documented names and bytes as literals: they
        // check the vocabulary, they do not define it.
        if p.is_dir() && p.file_name().is_some_and(|n| n != "target" && n != "tests") {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn only_proto_defines_what_goes_on_the_wire_or_in_shared_memory() {
    let root = workspace_root();
    // What marks a wire or shared-memory type, or a key or service name
    // built by hand.
    let markers = ["#[repr(C)]", "ZeroCopySend", "#[type_name(", "postcard::", "format!(\"bestshot/"];
    let mut offences = Vec::new();
    for dir in ["agents", "coordinator", "deploy"] {
        let mut files = Vec::new();
        sources(&root.join(dir), &mut files);
        for f in files {
            let text = std::fs::read_to_string(&f).expect("readable source");
            for (n, line) in text.lines().enumerate() {
                let code = line.split("//").next().unwrap_or("");
                if let Some(m) = markers.iter().find(|m| code.contains(**m)) {
                    offences.push(format!("{}:{}: {m}", f.strip_prefix(&root).unwrap_or(&f).display(), n + 1));
                }
            }
        }
    }
    assert!(offences.is_empty(), "wire vocabulary outside bestshot-proto (invariant 3):\n{}", offences.join("\n"));
}

#[test]
fn every_shipped_scenario_names_a_mission_without_ground_truth() {
    let root = workspace_root();
    let mut scenarios: Vec<PathBuf> = std::fs::read_dir(root.join("deploy/scenarios"))
        .expect("deploy/scenarios")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    scenarios.sort();
    assert!(scenarios.len() >= 7, "the shipped scenarios: {scenarios:?}");
    for s in scenarios {
        let table: toml::Table = toml::from_str(&std::fs::read_to_string(&s).unwrap()).unwrap();
        let file = table.get("mission_file").and_then(|v| v.as_str()).unwrap_or_else(|| {
            panic!("{}: names no mission_file (deploy/missions/ is the one copy of each mission)", s.display())
        });
        let mission_path = s.parent().unwrap().join(file);
        let mission: toml::Table = toml::from_str(&std::fs::read_to_string(&mission_path).unwrap()).unwrap();
        for truth in bestshot_sim::scenario::TRUTH_KEYS {
            assert!(!mission.contains_key(truth), "{}: holds {truth}, the world's truth", mission_path.display());
        }
        // And the agent's own loader accepts it.
        bestshot_mission::AnyMission::load(&mission_path).unwrap_or_else(|e| panic!("{e}"));
    }
}
