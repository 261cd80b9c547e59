//! The layout's size limits, which keep the node set readable: each node's file (`*_node.rs`:
//! its config and its wiring on the skeleton) stays within 120 lines, and no function of the
//! command layer (`src/commands/`) or the launcher (`src/ros/launch/`) grows past 120 lines —
//! what does not fit goes to a function or a file of its own.

use std::path::{Path, PathBuf};

/// The most lines a node's file or one of those functions may have.
const LIMIT: usize = 120;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "rs"))
        .collect();
    out.sort();
    out
}

/// A line's code as brace counting sees it: string and char literals emptied, a trailing
/// `//` comment cut.
fn braces_of(line: &str) -> (usize, usize) {
    let mut code = String::new();
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '"' => {
                // skip to the closing quote, past escapes
                while let Some(d) = chars.next() {
                    match d {
                        '\\' => {
                            chars.next();
                        }
                        '"' => break,
                        _ => {}
                    }
                }
            }
            '\'' => {
                // a char literal ('{', '\n') or a lifetime ('a): skip a literal only
                let rest: String = chars.clone().take(3).collect();
                if rest.starts_with('\\') {
                    chars.nth(2);
                } else if rest.chars().nth(1) == Some('\'') {
                    chars.nth(1);
                }
            }
            '/' if chars.peek() == Some(&'/') => break,
            c => code.push(c),
        }
    }
    (code.matches('{').count(), code.matches('}').count())
}

/// Every function of `text` (unit tests included) with its length in lines, from its `fn`
/// line to the line that closes its body.
fn functions(text: &str) -> Vec<(String, usize)> {
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        let t = line.trim_start();
        let t = t.strip_prefix("pub ").unwrap_or(t);
        let t = t.strip_prefix("pub(crate) ").unwrap_or(t);
        let t = t.strip_prefix("async ").unwrap_or(t);
        let Some(rest) = t.strip_prefix("fn ") else {
            continue;
        };
        let name: String = rest
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect();
        let (mut depth, mut opened) = (0usize, false);
        for (j, l) in lines.iter().enumerate().skip(i) {
            let (open, close) = braces_of(l);
            if !opened && open == 0 && l.contains(';') {
                break; // a declaration without a body
            }
            opened |= open > 0;
            depth = (depth + open).saturating_sub(close);
            if opened && depth == 0 {
                out.push((name.clone(), j - i + 1));
                break;
            }
        }
    }
    out
}

/// The functions of the files in `dirs` longer than [`LIMIT`], as "file: fn (lines)".
fn long_functions(dirs: &[&str]) -> Vec<String> {
    let mut long = Vec::new();
    for dir in dirs {
        for path in rust_files(&root().join(dir)) {
            let text = std::fs::read_to_string(&path).unwrap();
            for (name, n) in functions(&text) {
                if n > LIMIT {
                    long.push(format!("{}: {name} ({n} lines)", path.display()));
                }
            }
        }
    }
    long
}

#[test]
fn no_command_or_launcher_function_is_over_120_lines() {
    let long = long_functions(&["src/commands", "src/ros/launch"]);
    assert!(long.is_empty(), "over {LIMIT} lines: {long:?}");
}

#[test]
fn every_node_file_is_at_most_120_lines() {
    let nodes: Vec<PathBuf> = rust_files(&root().join("src/ros/nodes"))
        .into_iter()
        .filter(|p| p.to_string_lossy().ends_with("_node.rs"))
        .collect();
    assert_eq!(
        nodes.len(),
        3,
        "the simulator, the noise injector, the policy: {nodes:?}"
    );
    for p in nodes {
        let n = std::fs::read_to_string(&p).unwrap().lines().count();
        assert!(
            n <= LIMIT,
            "{} has {n} lines (at most {LIMIT})",
            p.display()
        );
    }
}

/// The scan measures what it should: braces in strings, chars and comments do not count, a
/// declaration has no body, and a function one line too long is found.
#[test]
fn the_length_scan_finds_a_long_function() {
    let body: String = (0..LIMIT - 1)
        .map(|k| format!("    let x{k} = '{{';\n"))
        .collect();
    let text = format!(
        "fn short() {{ let s = \"{{{{\"; }} // {{\nfn decl();\npub fn long() {{\n{body}}}\n"
    );
    let got = functions(&text);
    assert_eq!(
        got,
        vec![("short".to_string(), 1), ("long".to_string(), LIMIT + 1)]
    );
}
