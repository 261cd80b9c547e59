//! The repository's prose checked against its results and its seed register: the README quotes
//! docs/RESULTS.md's "In brief" verbatim and types no result figure of its own; its top says
//! what the product is and gives the two commands; nothing calls a looked-at seed range fresh.

use std::path::{Path, PathBuf};

use ipiv::report::brief;
use ipiv::seed_register;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn read(rel: &str) -> String {
    std::fs::read_to_string(root().join(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

/// `text` without fenced code blocks, inline code and HTML comments.
fn prose(text: &str) -> String {
    let mut out = String::new();
    let mut fenced = false;
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if fenced {
            continue;
        }
        // inline code: the odd parts between backticks
        for (i, part) in line.split('`').enumerate() {
            if i % 2 == 0 {
                out.push_str(part);
            }
        }
        out.push('\n');
    }
    // HTML comments (the markers)
    let mut s = out;
    while let Some(i) = s.find("<!--") {
        match s[i..].find("-->") {
            Some(j) => s.replace_range(i..i + j + 3, ""),
            None => break,
        }
    }
    s
}

/// Result figures in prose: a ±, a percentage, or a decimal that is not a σ.
fn figures(prose: &str) -> Vec<String> {
    let mut found = Vec::new();
    for line in prose.lines() {
        if line.contains('±') {
            found.push(line.to_string());
            continue;
        }
        let chars: Vec<char> = line.chars().collect();
        for i in 0..chars.len() {
            let c = chars[i];
            if !c.is_ascii_digit()
                || (i > 0 && (chars[i - 1].is_ascii_digit() || chars[i - 1] == '.'))
            {
                continue;
            }
            let mut j = i;
            while j < chars.len() && (chars[j].is_ascii_digit() || chars[j] == '.') {
                j += 1;
            }
            let number: String = chars[i..j].iter().collect();
            let number = number.trim_end_matches('.');
            let rest: String = chars[j..].iter().take(2).collect();
            let before: String = chars[i.saturating_sub(4)..i].iter().collect();
            let is_sigma = before.contains('σ');
            let percent = rest.starts_with('%') || rest.starts_with(" %");
            if percent || (number.contains('.') && !is_sigma) {
                found.push(format!(
                    "{number}{}: {line}",
                    if percent { " %" } else { "" }
                ));
            }
        }
    }
    found
}

#[test]
fn readme_quotes_the_results() {
    let readme = read("README.md");
    let results = read("docs/RESULTS.md");
    let quoted = brief::from_readme(&readme).expect("README.md: no results markers");
    let generated =
        brief::from_results(&results).expect("docs/RESULTS.md: no \"In brief\" section");
    assert!(
        generated.len() > 200,
        "docs/RESULTS.md's \"In brief\" is nearly empty: {generated:?}"
    );
    if quoted != generated {
        let first = quoted
            .lines()
            .zip(generated.lines())
            .find(|(a, b)| a != b)
            .map_or_else(
                || "one has more lines".to_string(),
                |(a, b)| format!("README: {a}\nRESULTS: {b}"),
            );
        panic!(
            "README.md's results disagree with docs/RESULTS.md's \"In brief\" (regenerate with \
             `cargo run -- report --readme README.md`); first difference:\n{first}"
        );
    }
    // Outside its copy, the README types no result figure of its own.
    let start = readme.find(brief::BEGIN).unwrap();
    let end = readme.find(brief::END).unwrap() + brief::END.len();
    let outside = format!("{}{}", &readme[..start], &readme[end..]);
    let typed = figures(&prose(&outside));
    assert!(
        typed.is_empty(),
        "README.md quotes figures outside its generated results (put them in docs/RESULTS.md, \
         or in docs/ with their command): {typed:#?}"
    );
}

#[test]
fn the_readme_s_top_says_what_it_is_and_gives_the_two_commands_within_25_lines() {
    let readme = read("README.md");
    let top: Vec<&str> = readme
        .lines()
        .take_while(|l| !l.starts_with("## "))
        .collect();
    assert!(top.len() <= 25, "the README's top is {} lines", top.len());
    let code: Vec<&str> = top
        .iter()
        .skip_while(|l| !l.starts_with("```"))
        .skip(1)
        .take_while(|l| !l.starts_with("```"))
        .copied()
        .collect();
    let commands: Vec<&str> = code
        .iter()
        .map(|l| l.split('#').next().unwrap().trim())
        .collect();
    assert_eq!(commands, ["cargo run -- run", "tests/run"], "{code:?}");
    // .ci/run calls exactly the README's test command
    let ci = read(".ci/run");
    assert_eq!(ci.lines().last().map(str::trim), Some("tests/run"), "{ci}");
}

/// Every text file under `dir` (`ext`: only those ending so; None: every file), skipping build
/// output, training runs, recorded bags and binary fixtures.
fn files(dir: &Path, ext: Option<&str>, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        let name = e.file_name();
        if matches!(name.to_str(), Some("target" | "runs" | ".git")) {
            continue;
        }
        if p.is_dir() {
            files(&p, ext, out);
        } else if ext.is_none_or(|x| p.extension().is_some_and(|e| e == x)) {
            out.push(p);
        }
    }
}

/// The comments of Rust source, a paragraph per block of comment lines.
fn comments(source: &str) -> String {
    let mut out = String::new();
    let mut in_block = false;
    for line in source.lines() {
        match line.trim_start().strip_prefix("//") {
            Some(c) => {
                out.push_str(c.trim_start_matches(['/', '!']).trim());
                out.push('\n');
                in_block = true;
            }
            None if in_block => {
                out.push('\n');
                in_block = false;
            }
            None => {}
        }
    }
    out
}

#[test]
fn no_fresh_claim_names_a_seed_range_the_register_lists_as_looked_at() {
    // the prose: every Markdown file, the sources and tests, the scripts
    let mut paths = vec![root().join(".ci/run")];
    files(&root(), Some("md"), &mut paths);
    files(&root().join("src"), Some("rs"), &mut paths);
    files(&root().join("tests"), Some("rs"), &mut paths);
    files(&root().join("tests"), Some("py"), &mut paths);
    paths.push(root().join("tests/run"));
    paths.push(root().join("tests/ros-env"));
    paths.push(root().join("tests/test-times"));
    files(&root().join("launch_scripts"), None, &mut paths);
    paths.sort();
    paths.dedup();
    let register = root().join("src/seed_register.rs");
    let me = root().join("tests/docs.rs");
    let mut stale = Vec::new();
    for p in paths.iter().filter(|p| **p != register && **p != me) {
        let Ok(text) = std::fs::read_to_string(p) else {
            continue; // not text (a font, a figure)
        };
        // Rust: the comments are the prose (what the code prints lands in docs/, scanned too)
        let text = if p.extension().is_some_and(|e| e == "rs") {
            comments(&text)
        } else {
            text
        };
        for (sentence, why) in seed_register::stale_fresh_claims(&text) {
            stale.push(format!(
                "{}: \"{sentence}\" {why}",
                p.strip_prefix(root()).unwrap().display()
            ));
        }
    }
    assert!(paths.len() > 50, "only {} files scanned", paths.len());
    assert!(stale.is_empty(), "{stale:#?}");
}

#[test]
fn the_checks_find_what_they_are_for() {
    // a figure typed outside the results is found; σ values and code are not figures
    let p = prose("Scores 491.3 at σ = 0.5, with 3.6 % flagged.\n`0.25` and\n```\n12.5 %\n```\n");
    let f = figures(&p);
    assert_eq!(f.len(), 2, "{f:?}");
    assert!(
        f[0].starts_with("491.3") && f[1].starts_with("3.6 %"),
        "{f:?}"
    );
    assert!(figures(&prose("σ = 0.1 and σ ≤ 0.5, 50 clean steps")).is_empty());
    assert_eq!(figures("−8.9 ± 12.1").len(), 1);
    assert_eq!(figures("scores 8.9 of it")[0], "8.9: scores 8.9 of it");
}

/// The README's transcript of `ipiv run --episodes 2`: the lockstep graph reproduces the
/// offline evaluation, so its episode lines are what the main job's method scores offline.
#[test]
fn the_readme_s_transcript_is_what_the_main_job_scores() {
    use ipiv::agent::selection::Mode;
    use ipiv::experiments::protocol::{self, Method, Models};
    let readme = read("README.md");
    let agent = ipiv::experiments::shipped::noise_aware().unwrap();
    let selection = ipiv::experiments::scenarios::main_job_selection(&agent).unwrap();
    let cfg = protocol::ProtocolConfig {
        methods: vec![Method::IpivAuto(Mode::Estimate)],
        sigmas: vec![0.1],
        ..ipiv::experiments::scenarios::sweep_config(selection, 2, 0)
    };
    let models = Models {
        vanilla: Some(
            ipiv::experiments::shipped::load(ipiv::config::Algo::Vanilla)
                .unwrap()
                .policy(),
        ),
        sa_dqn: None,
        ipiv: Some(agent.policy()),
        ipiv_estimate: agent.estimate_policy(),
    };
    let records = protocol::run(&cfg, &models, &mut || {}).unwrap();
    assert_eq!(records.len(), 2);
    let ais = format!("AIS {:.2}", agent.setting(None).unwrap().ais);
    assert!(
        readme.contains(&ais),
        "README's transcript does not show {ais}"
    );
    for r in &records {
        let o = &r.outcome;
        let line = format!(
            "episode {} (seed {}): return {}, flagged {} of {} decided steps ({:.1} %), false \
             alarms {} of {} clean steps",
            r.seed,
            r.seed,
            o.ret,
            o.flagged_steps,
            o.decided,
            100.0 * f64::from(o.flagged_steps) / f64::from(o.decided),
            o.flags.clean_flagged,
            o.flags.clean_steps
        );
        assert!(readme.contains(&line), "README's transcript lacks: {line}");
    }
}

/// USAGE.md's "What is where" and the layout agree: every `src/…` path it names exists, and
/// every module folder and top-level file under `src/` (and every folder of `src/ros/`) is
/// named there.
#[test]
fn what_is_where_names_the_layout() {
    let usage = std::fs::read_to_string(root().join("docs/USAGE.md")).unwrap();
    let start = usage.find("## What is where").expect("no What is where");
    let block = &usage[start..];
    let block = &block[..block[4..].find("\n## ").map_or(block.len(), |i| i + 4)];
    let named: std::collections::BTreeSet<String> = block
        .split(|c: char| c.is_whitespace() || "(),;:`".contains(c))
        .filter(|w| w.starts_with("src/"))
        .map(|w| w.trim_end_matches('.').to_string())
        .collect();
    for w in &named {
        assert!(
            root().join(w).exists(),
            "What is where names {w}, which does not exist"
        );
    }
    let mut wanted = Vec::new();
    for dir in ["src", "src/ros"] {
        for e in std::fs::read_dir(root().join(dir)).unwrap() {
            let e = e.unwrap();
            let name = e.file_name().to_string_lossy().to_string();
            let path = format!("{dir}/{name}");
            if e.path().is_dir() {
                wanted.push(format!("{path}/"));
            } else if dir == "src"
                && name.ends_with(".rs")
                && !["lib.rs", "main.rs"].contains(&name.as_str())
            {
                wanted.push(path);
            }
        }
    }
    for w in wanted {
        assert!(named.contains(&w), "What is where does not name {w}");
    }
}

/// The kinds a prose list names, from just after `opening` to the first `closing`: words
/// separated by commas, whitespace and "or".
fn listed<'a>(text: &'a str, opening: &str, closing: char) -> Vec<&'a str> {
    let start = text
        .find(opening)
        .unwrap_or_else(|| panic!("{opening:?} not found"))
        + opening.len();
    let end = start + text[start..].find(closing).unwrap();
    let mut names: Vec<&str> = text[start..end]
        .split([',', ' ', '\n'])
        .map(str::trim)
        .filter(|w| !w.is_empty() && *w != "or")
        .collect();
    names.sort_unstable();
    names
}

/// USAGE's lists of the sensor faults name exactly the kinds of the fault table (the CLI's
/// help and the ROS parameter's description are generated from it).
#[test]
fn usage_lists_every_fault_kind_of_the_table_and_no_other() {
    use ipiv::env::fault::FaultKind;
    let mut kinds: Vec<&str> = (FaultKind::TABLE.iter())
        .map(|r| r.kind.name())
        .filter(|k| *k != "none")
        .collect();
    kinds.sort_unstable();
    let usage = read("docs/USAGE.md");
    for (opening, closing) in [
        ("`--fault` adds a sensor fault (", ':'),
        ("fault.rs (sensor faults beyond it: ", ')'),
    ] {
        assert_eq!(
            listed(&usage, opening, closing),
            kinds,
            "docs/USAGE.md after {opening:?}"
        );
    }
}

/// docs/SENSOR.md is what `ipiv eval --sensor-evidence` prints at this code, with the command
/// line its first paragraph names (every figure in it generated).
#[test]
fn the_sensor_evidence_is_what_the_code_prints() {
    let doc = read("docs/SENSOR.md");
    let line = doc
        .lines()
        .find(|l| l.starts_with("Generated by `ipiv eval --sensor-evidence"))
        .expect("docs/SENSOR.md names its command");
    let command = &line["Generated by `ipiv ".len()..];
    let args: Vec<&str> = command[..command.find('`').unwrap()].split(' ').collect();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_ipiv"))
        .args(&args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let printed = String::from_utf8(out.stdout).unwrap();
    if printed != doc {
        let at = printed
            .lines()
            .zip(doc.lines())
            .position(|(a, b)| a != b)
            .unwrap_or(0);
        panic!(
            "docs/SENSOR.md differs from `ipiv {}` from line {}: regenerate it with that command\n  printed: {:?}\n  file:    {:?}",
            args.join(" "),
            at + 1,
            printed.lines().nth(at),
            doc.lines().nth(at)
        );
    }
}
