//! The crate's top-level modules import each other without cycles, so each layer (shape, cpu,
//! gpu, ops, model, hand, data, infer, eval, synth, train, bench, cli) can be read, tested and
//! replaced on its own. Comment lines are not imports.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

fn rust_files(path: &Path, out: &mut Vec<std::path::PathBuf>) {
    if path.is_dir() {
        for entry in std::fs::read_dir(path).unwrap() {
            rust_files(&entry.unwrap().path(), out);
        }
    } else if path.extension().is_some_and(|e| e == "rs") {
        out.push(path.to_path_buf());
    }
}

fn imports() -> BTreeMap<String, BTreeSet<String>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let modules: BTreeSet<String> = std::fs::read_dir(&src)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter_map(|p| {
            let name = p.file_stem()?.to_str()?.to_string();
            (p.is_dir() || name != "lib" && name != "main").then_some(name)
        })
        .collect();
    let mut graph = BTreeMap::new();
    for m in &modules {
        let (dir, file) = (src.join(m), src.join(format!("{m}.rs")));
        let mut files = Vec::new();
        rust_files(if dir.is_dir() { &dir } else { &file }, &mut files);
        let mut deps = BTreeSet::new();
        for f in files {
            for line in std::fs::read_to_string(&f).unwrap().lines() {
                if line.trim_start().starts_with("//") {
                    continue;
                }
                for (i, _) in line.match_indices("crate::") {
                    let name: String = line[i + 7..]
                        .chars()
                        .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                        .collect();
                    if modules.contains(&name) && name != *m {
                        deps.insert(name);
                    }
                }
            }
        }
        graph.insert(m.clone(), deps);
    }
    graph
}

#[test]
fn top_level_modules_import_each_other_without_cycles() {
    let graph = imports();
    assert!(graph.len() > 10, "found only {:?}", graph.keys());
    assert!(graph["cli"].contains("train"), "the scan misses imports");
    // Depth-first search; a module met again while on the path closes a cycle.
    fn visit(
        m: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(at) = path.iter().position(|p| p == m) {
            let mut cycle = path[at..].to_vec();
            cycle.push(m.to_string());
            return Some(cycle);
        }
        if done.contains(m) {
            return None;
        }
        path.push(m.to_string());
        for d in &graph[m] {
            if let Some(c) = visit(d, graph, path, done) {
                return Some(c);
            }
        }
        path.pop();
        done.insert(m.to_string());
        None
    }
    let mut done = BTreeSet::new();
    for m in graph.keys() {
        if let Some(cycle) = visit(m, &graph, &mut Vec::new(), &mut done) {
            panic!("import cycle: {}", cycle.join(" -> "));
        }
    }
}

/// The engine builds without the `cli` feature: outside `cli` and `bench`, nothing imports
/// them or the crates only that feature brings.
#[test]
fn the_engine_does_not_import_the_command_line() {
    let graph = imports();
    for (m, deps) in &graph {
        if m != "cli" && m != "bench" {
            assert!(
                !deps.contains("cli") && !deps.contains("bench"),
                "{m} imports {deps:?}"
            );
        }
    }
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let engine: Vec<_> = files
        .iter()
        .filter(|f| {
            let rel = f.strip_prefix(&src).unwrap();
            !rel.starts_with("cli") && !rel.starts_with("bench") && !rel.ends_with("main.rs")
        })
        .collect();
    assert!(
        engine.len() > 50,
        "found only {} engine files",
        engine.len()
    );
    for f in engine {
        let text = std::fs::read_to_string(f).unwrap();
        for krate in ["clap::", "indicatif::"] {
            assert!(!text.contains(krate), "{} uses {krate}", f.display());
        }
    }
}
