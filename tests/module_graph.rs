//! The crate's module graph has no import cycle, and points one way: every `crate::…` path in
//! `src/` (comments and `#[cfg(test)] mod tests` left out) is an edge from the file's module to
//! the module it names; the graph of top-level modules, and of files, must be acyclic (a cycle
//! is reported with the modules on it), and no module of the offline core may import an
//! adapter (ROS, bags, the wire types, the monitor, the command layer).

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Module path (`ros::sim_node`) → source text, for every file under `src/`.
fn modules(dir: &Path, prefix: &[String], out: &mut BTreeMap<String, String>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_stem().unwrap().to_string_lossy().to_string();
        if path.is_dir() {
            let mut p = prefix.to_vec();
            p.push(name);
            modules(&path, &p, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            let mut p = prefix.to_vec();
            if name != "mod" {
                p.push(name);
            }
            if p == ["lib"] || p == ["main"] {
                continue;
            }
            out.insert(p.join("::"), std::fs::read_to_string(&path).unwrap());
        }
    }
}

/// The code of a file without comments and without its unit-test module.
fn code(text: &str) -> String {
    let text = text.split("#[cfg(test)]\nmod tests").next().unwrap_or("");
    text.lines()
        .filter(|l| !l.trim_start().starts_with("//"))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The longest known module that `path` (segments after `crate::`) starts with.
fn resolve(path: &str, known: &BTreeSet<String>) -> Option<String> {
    let segs: Vec<&str> = path.split("::").filter(|s| !s.is_empty()).collect();
    (1..=segs.len())
        .rev()
        .map(|i| segs[..i].join("::"))
        .find(|m| known.contains(m))
}

/// Edges between modules cut to `depth` segments (1: top-level modules; 99: files).
fn edges(depth: usize) -> BTreeMap<String, BTreeSet<String>> {
    let mut files = BTreeMap::new();
    modules(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("src"),
        &[],
        &mut files,
    );
    let known: BTreeSet<String> = files.keys().cloned().collect();
    let cut = |m: &str| m.split("::").take(depth).collect::<Vec<_>>().join("::");
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (m, text) in &files {
        let code = code(text);
        let mut targets = BTreeSet::new();
        // crate::a::b paths, and `use crate::{a::b, c}` groups
        for (i, _) in code.match_indices("crate::") {
            let rest = &code[i + "crate::".len()..];
            if let Some(group) = rest.strip_prefix('{') {
                let inner = &group[..group.find('}').unwrap_or(group.len())];
                for item in inner.split(',') {
                    let item: String = item
                        .trim()
                        .chars()
                        .take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':')
                        .collect();
                    targets.extend(resolve(&item, &known));
                }
            } else {
                let path: String = rest
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':')
                    .collect();
                targets.extend(resolve(&path, &known));
            }
        }
        for t in targets {
            let (a, b) = (cut(m), cut(&t));
            // a module's own parent (its mod.rs) is not an edge at file depth
            if a != b && !m.starts_with(&format!("{t}::")) {
                graph.entry(a).or_default().insert(b);
            }
        }
    }
    graph
}

/// A cycle of `graph`, if it has one.
fn cycle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        n: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(i) = path.iter().position(|p| p == n) {
            let mut c = path[i..].to_vec();
            c.push(n.to_string());
            return Some(c);
        }
        if done.contains(n) {
            return None;
        }
        path.push(n.to_string());
        for next in graph.get(n).into_iter().flatten() {
            if let Some(c) = visit(next, graph, path, done) {
                return Some(c);
            }
        }
        path.pop();
        done.insert(n.to_string());
        None
    }
    let mut done = BTreeSet::new();
    graph
        .keys()
        .find_map(|n| visit(n, graph, &mut Vec::new(), &mut done))
}

#[test]
fn the_module_graph_has_no_import_cycle() {
    for depth in [1, 99] {
        let graph = edges(depth);
        assert!(
            graph.get("cli").is_some_and(|t| t.contains("commands")),
            "the scan found no edges (cli → commands): it would pass on anything"
        );
        if let Some(c) = cycle(&graph) {
            panic!("import cycle at depth {depth}: {}", c.join(" → "));
        }
    }
}

#[test]
fn the_cycle_check_finds_a_cycle() {
    let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (a, b) in [
        ("cli", "ros"),
        ("ros", "bag"),
        ("bag", "ros"),
        ("ros", "env"),
    ] {
        g.entry(a.into()).or_default().insert(b.into());
    }
    let c = cycle(&g).expect("ros ↔ bag");
    assert_eq!(c.first(), c.last());
    assert_eq!(
        c.iter().collect::<BTreeSet<_>>(),
        ["bag", "ros"]
            .iter()
            .map(|s| s.to_string())
            .collect::<Vec<_>>()
            .iter()
            .collect()
    );
}

/// The offline core: free of ROS, MCAP and the command line.
const CORE: [&str; 13] = [
    "agent",
    "config",
    "control",
    "env",
    "error",
    "experiments",
    "names",
    "plot",
    "report",
    "seed_register",
    "seeding",
    "spec",
    "stats",
];
/// The adapters over it.
const ADAPTERS: [&str; 6] = ["bag", "cli", "commands", "monitor", "ros", "wire"];

/// The imports from the core into an adapter in a top-level `graph`, as "core → adapter".
fn core_imports_of_adapters(graph: &BTreeMap<String, BTreeSet<String>>) -> Vec<String> {
    CORE.iter()
        .flat_map(|c| {
            graph
                .get(*c)
                .into_iter()
                .flatten()
                .filter(|t| ADAPTERS.contains(&t.as_str()))
                .map(move |t| format!("{c} → {t}"))
        })
        .collect()
}

#[test]
fn the_core_never_imports_an_adapter() {
    let graph = edges(1);
    let top: BTreeSet<&str> = graph
        .iter()
        .flat_map(|(a, ts)| std::iter::once(a.as_str()).chain(ts.iter().map(String::as_str)))
        .collect();
    // every top-level module is either core or adapter, so a new one is placed on purpose
    for m in &top {
        assert!(
            CORE.contains(m) || ADAPTERS.contains(m),
            "module {m} is neither core nor adapter: add it to one list"
        );
    }
    assert!(
        graph.get("experiments").is_some_and(|t| t.contains("env")),
        "the scan found no core edges (experiments → env): it would pass on anything"
    );
    let wrong = core_imports_of_adapters(&graph);
    assert!(wrong.is_empty(), "the core imports an adapter: {wrong:?}");
}

#[test]
fn the_direction_check_finds_a_core_import_of_an_adapter() {
    let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (a, b) in [
        ("ros", "env"),
        ("experiments", "env"),
        ("experiments", "bag"),
    ] {
        g.entry(a.into()).or_default().insert(b.into());
    }
    assert_eq!(core_imports_of_adapters(&g), ["experiments → bag"]);
}
