//! The layout's size limits, which keep the code readable: each node's file (`*_node.rs`: its
//! config and its wiring on the skeleton) stays within 120 lines, and no function anywhere in
//! `src/` grows past 120 lines outside its unit tests — what does not fit goes to a function or
//! a file of its own.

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

/// `text` without its `#[cfg(test)]` modules (each cut out by its braces; what follows one
/// is kept).
fn without_tests(text: &str) -> String {
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    let mut k = 0;
    while k < lines.len() {
        let is_test_mod = lines[k].trim() == "#[cfg(test)]"
            && lines
                .get(k + 1)
                .is_some_and(|l| l.trim_start().starts_with("mod ") && l.contains('{'));
        if !is_test_mod {
            out.push(lines[k]);
            k += 1;
            continue;
        }
        let mut depth = 0usize;
        k += 1;
        while k < lines.len() {
            let (open, close) = braces_of(lines[k]);
            depth = (depth + open).saturating_sub(close);
            k += 1;
            if depth == 0 {
                break;
            }
        }
    }
    out.join("\n")
}

/// Every directory under `src/`.
fn source_dirs() -> Vec<String> {
    fn walk(d: &Path, out: &mut Vec<String>) {
        out.push(
            d.strip_prefix(root())
                .unwrap()
                .to_string_lossy()
                .to_string(),
        );
        let mut subs: Vec<PathBuf> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.is_dir())
            .collect();
        subs.sort();
        for p in subs {
            walk(&p, out);
        }
    }
    let mut dirs = Vec::new();
    walk(&root().join("src"), &mut dirs);
    dirs
}

/// The functions of the files in `dirs` longer than [`LIMIT`] outside their unit tests, as
/// "file: fn (lines)".
fn long_functions(dirs: &[&str]) -> Vec<String> {
    let mut long = Vec::new();
    for dir in dirs {
        for path in rust_files(&root().join(dir)) {
            let text = without_tests(&std::fs::read_to_string(&path).unwrap());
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
fn no_function_in_src_is_over_120_lines() {
    let dirs = source_dirs();
    assert!(dirs.len() > 10, "the walk found few directories: {dirs:?}");
    let dirs: Vec<&str> = dirs.iter().map(String::as_str).collect();
    let long = long_functions(&dirs);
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

/// A unit-test module is left out, and the code after it is still measured.
#[test]
fn the_scan_skips_test_modules_but_not_what_follows_them() {
    let body: String = (0..LIMIT)
        .map(|k| format!("    let x{k} = {k};\n"))
        .collect();
    let text = format!(
        "fn a() {{}}\n#[cfg(test)]\nmod tests {{\n    fn long_test() {{\n{body}    }}\n}}\nfn after() {{\n{body}}}\n"
    );
    let names: Vec<(String, usize)> = functions(&without_tests(&text));
    assert_eq!(
        names,
        vec![("a".to_string(), 1), ("after".to_string(), LIMIT + 2)]
    );
}
