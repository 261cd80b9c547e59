//! The crate's module graph has no import cycle, and points one way: every `crate::…` path in
//! `src/` (comments and `#[cfg(test)] mod tests` left out) is an edge from the file's module to
//! the module it names; the graph of top-level modules, and of files, must be acyclic (a cycle
//! is reported with the modules on it), and no module of the offline core may import an
//! adapter (ROS, bags, the wire types, the monitor, the command layer) or a ROS, DDS, MCAP or
//! command-line crate — in its code or its tests. Grouped imports (`crate::a::{b, c::{d}}`)
//! count path by path, and code after a test module is read.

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

/// The code of a file without comments, and without its `#[cfg(test)]` modules unless
/// `with_tests` (each cut out by its braces: code after a test module is still read).
fn code(text: &str, with_tests: bool) -> String {
    let lines: Vec<&str> = text
        .lines()
        .filter(|l| !l.trim_start().starts_with("//"))
        .collect();
    let text = lines.join("\n");
    if with_tests {
        return text;
    }
    let mut out = String::new();
    let mut rest = text.as_str();
    while let Some(i) = rest.find("#[cfg(test)]") {
        out.push_str(&rest[..i]);
        let after = &rest[i + "#[cfg(test)]".len()..];
        let item = after.trim_start();
        let is_mod = item.split_whitespace().take(2).any(|w| w == "mod");
        // a module with a body (`mod tests;` has none: its file is scanned as a module of
        // its own)
        let open = (item.find('{')).filter(|&o| item.find(';').is_none_or(|semi| o < semi));
        match (is_mod, open) {
            (true, Some(open)) => {
                // skip to the matching brace
                let body = &item[open..];
                let mut depth = 0usize;
                let mut end = body.len();
                for (k, c) in body.char_indices() {
                    match c {
                        '{' => depth += 1,
                        '}' => {
                            depth -= 1;
                            if depth == 0 {
                                end = k + 1;
                                break;
                            }
                        }
                        _ => {}
                    }
                }
                rest = &body[end..];
            }
            // a test-only item that is not a module: kept (it is code of the file)
            _ => rest = after,
        }
    }
    out.push_str(rest);
    out
}

/// The `crate::` paths written in `code`: `crate::a::b`, and every path of a group
/// (`crate::a::{b, c::{d, e}}`, `crate::{a, b::c}`), in full.
fn crate_paths(code: &str) -> Vec<String> {
    fn ident(c: char) -> bool {
        c.is_alphanumeric() || c == '_'
    }
    /// The paths of `s` (after a `::`), each prefixed with `prefix`; returns them and how much
    /// of `s` they took.
    fn expand(prefix: &str, s: &str, out: &mut Vec<String>) -> usize {
        let mut path = prefix.to_string();
        let mut k = 0;
        let b = s.as_bytes();
        loop {
            let start = k;
            while k < s.len() && ident(b[k] as char) {
                k += 1;
            }
            if k > start {
                if !path.is_empty() {
                    path.push_str("::");
                }
                path.push_str(&s[start..k]);
            }
            if s[k..].starts_with("::") {
                k += 2;
                if s[k..].starts_with('{') {
                    k += 1;
                    loop {
                        while k < s.len() && (b[k] as char).is_whitespace() {
                            k += 1;
                        }
                        if k >= s.len() || b[k] == b'}' {
                            return k + 1;
                        }
                        // (a glob or another token: stepped over)
                        k += expand(&path, &s[k..], out).max(1);
                        while k < s.len() && (b[k] as char).is_whitespace() {
                            k += 1;
                        }
                        if k < s.len() && b[k] == b',' {
                            k += 1;
                        }
                    }
                }
                continue;
            }
            out.push(path);
            return k;
        }
    }
    let mut out = Vec::new();
    for (i, _) in code.match_indices("crate::") {
        // not the tail of another path (`my_crate::`)
        if code[..i].chars().next_back().is_some_and(ident) {
            continue;
        }
        expand("", &code[i + "crate".len()..], &mut out);
    }
    out
}

/// The longest known module that `path` (segments after `crate::`) starts with.
fn resolve(path: &str, known: &BTreeSet<String>) -> Option<String> {
    let segs: Vec<&str> = path.split("::").filter(|s| !s.is_empty()).collect();
    (1..=segs.len())
        .rev()
        .map(|i| segs[..i].join("::"))
        .find(|m| known.contains(m))
}

/// Module path → source text of every file under `src/`.
fn sources() -> BTreeMap<String, String> {
    let mut files = BTreeMap::new();
    modules(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("src"),
        &[],
        &mut files,
    );
    files
}

/// Edges between the modules of `files` cut to `depth` segments (1: top-level modules; 99:
/// files), test modules left out unless `with_tests`.
fn edges_of(
    files: &BTreeMap<String, String>,
    depth: usize,
    with_tests: bool,
) -> BTreeMap<String, BTreeSet<String>> {
    let known: BTreeSet<String> = files.keys().cloned().collect();
    let cut = |m: &str| m.split("::").take(depth).collect::<Vec<_>>().join("::");
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (m, text) in files {
        let targets: BTreeSet<String> = crate_paths(&code(text, with_tests))
            .iter()
            .filter_map(|p| resolve(p, &known))
            .collect();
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

/// The crate's edges (test modules left out).
fn edges(depth: usize) -> BTreeMap<String, BTreeSet<String>> {
    edges_of(&sources(), depth, false)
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
            graph
                .get("cli")
                .is_some_and(|t| t.iter().any(|m| m.starts_with("commands"))),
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

/// The crates of the adapters' world, which the offline core must not name.
const ADAPTER_CRATES: [&str; 6] = [
    "ros2_client",
    "rustdds",
    "mcap",
    "clap",
    "foxglove",
    "tungstenite",
];

/// Where a core module of `files` names an adapter crate (tests included), as "module → crate".
fn core_uses_of_adapter_crates(files: &BTreeMap<String, String>) -> Vec<String> {
    let mut out = Vec::new();
    for (m, text) in files {
        if !CORE.contains(&m.split("::").next().unwrap_or("")) {
            continue;
        }
        let code = code(text, true);
        for c in ADAPTER_CRATES {
            let named = code.match_indices(c).any(|(i, _)| {
                let before = code[..i].chars().next_back();
                let after = &code[i + c.len()..];
                !before.is_some_and(|b| b.is_alphanumeric() || b == '_' || b == ':')
                    && (after.starts_with("::")
                        || after.starts_with(';')
                        || after.starts_with(" as "))
            });
            if named {
                out.push(format!("{m} → {c}"));
            }
        }
    }
    out
}

#[test]
fn the_core_names_no_ros_dds_mcap_or_cli_crate_and_its_tests_no_adapter() {
    let files = sources();
    let wrong = core_uses_of_adapter_crates(&files);
    assert!(
        wrong.is_empty(),
        "the core names an adapter crate: {wrong:?}"
    );
    let wrong = core_imports_of_adapters(&edges_of(&files, 1, true));
    assert!(
        wrong.is_empty(),
        "a core test imports an adapter: {wrong:?}"
    );
}

/// The scan seen failing: a grouped import into an adapter, one after a test module, a
/// nested group, and a `ros2_client` import in the core.
#[test]
fn the_scan_finds_grouped_imports_late_imports_and_adapter_crates_in_the_core() {
    let files: BTreeMap<String, String> = [
        ("agent::a", "use crate::bag::{reader, writer};\nfn f() {}\n"),
        (
            "agent::b",
            "#[cfg(test)]\nmod tests {\n    use crate::ros::x;\n}\n\nuse crate::{env, wire::{msgs, topics}};\n",
        ),
        ("agent::c", "use ros2_client::Node;\n"),
        ("agent::d", "use crate::env::{self, *};\n// use crate::ros::y;\n"),
        // a test module without a body: the code after it is still read
        ("agent::e", "#[cfg(test)]\nmod tests;\n\nfn f() {\n    crate::bag::reader::x();\n}\n"),
        ("bag::reader", ""),
        ("bag::writer", ""),
        ("env", ""),
        ("ros::x", ""),
        ("wire::msgs", ""),
        ("wire::topics", ""),
    ]
    .into_iter()
    .map(|(m, t)| (m.to_string(), t.to_string()))
    .collect();
    assert_eq!(
        crate_paths("use crate::a::{b, c::{d, e}};"),
        ["a::b", "a::c::d", "a::c::e"]
    );
    let by_file = edges_of(&files, 99, false);
    let targets = |m: &str| by_file.get(m).cloned().unwrap_or_default();
    assert_eq!(
        targets("agent::a"),
        ["bag::reader", "bag::writer"].map(String::from).into()
    );
    // the test module's import is not code; what follows it is
    assert_eq!(
        targets("agent::b"),
        ["env", "wire::msgs", "wire::topics"]
            .map(String::from)
            .into()
    );
    assert_eq!(targets("agent::d"), ["env"].map(String::from).into());
    assert_eq!(
        targets("agent::e"),
        ["bag::reader"].map(String::from).into()
    );
    assert_eq!(
        core_imports_of_adapters(&edges_of(&files, 1, false)),
        ["agent → bag", "agent → wire"]
    );
    assert_eq!(
        core_imports_of_adapters(&edges_of(&files, 1, true)),
        ["agent → bag", "agent → ros", "agent → wire"]
    );
    assert_eq!(
        core_uses_of_adapter_crates(&files),
        ["agent::c → ros2_client"]
    );
}

/// The modules `src/lib.rs`'s crate map links to (`[`a::b`]`).
fn crate_map_links(lib: &str) -> Vec<String> {
    let doc: String = lib
        .lines()
        .filter_map(|l| l.strip_prefix("//!"))
        .collect::<Vec<_>>()
        .join(" ");
    doc.match_indices("[`")
        .filter_map(|(i, _)| {
            let rest = &doc[i + 2..];
            let end = rest.find("`]")?;
            Some(rest[..end].trim_start_matches("crate::").to_string())
        })
        .collect()
}

/// The crate map in `src/lib.rs` stays true: every module it links to exists (a module that
/// moved fails here, as rustdoc's broken-link lint would), and every top-level module is on it.
#[test]
fn the_crate_map_names_modules_that_exist_and_every_top_level_one() {
    let files = sources();
    let lib = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/src/lib.rs")).unwrap();
    let links = crate_map_links(&lib);
    assert!(links.len() > 20, "the scan found few links: {links:?}");
    let missing: Vec<&String> = links.iter().filter(|l| !files.contains_key(*l)).collect();
    assert!(
        missing.is_empty(),
        "the crate map links to no such module: {missing:?}"
    );
    let top: BTreeSet<&str> = files
        .keys()
        .map(|m| m.split("::").next().unwrap())
        .collect();
    let unnamed: Vec<&&str> = top
        .iter()
        .filter(|m| !links.iter().any(|l| l == *m))
        .collect();
    assert!(
        unnamed.is_empty(),
        "top-level modules not on the crate map: {unnamed:?}"
    );
    // and the check can fail
    assert_eq!(
        crate_map_links("//! [`env::gone`] and [`crate::ros`]"),
        ["env::gone", "ros"]
    );
}
