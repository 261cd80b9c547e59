//! The `ipiv` binary end to end at tiny budgets: training writes a loadable checkpoint, Ctrl-C
//! style interruption is not needed for that, and every kind of bad input gives a clear error
//! naming the file, field or value — never a panic.

use std::path::Path;

mod common;

use assert_cmd::Command;
use predicates::prelude::*;

fn ipiv() -> Command {
    Command::cargo_bin("ipiv").expect("binary built")
}

/// Sends `child` the signal `sig` (as `kill` names it: -INT, -TERM).
fn signal(child: &std::process::Child, sig: &str) {
    let status = std::process::Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success(), "kill {sig} {}", child.id());
}

/// Trains `algo` for a few hundred steps into `dir`.
fn tiny_train(algo: &str, dir: &Path) {
    let cfg = dir.with_extension("toml");
    std::fs::write(
        &cfg,
        format!(
            "algo = \"{algo}\"\nseed = 3\n[train]\ntotal_steps = 600\nlearning_starts = 200\n\
             eval_interval = 300\neval_episodes = 2\n[sa_dqn]\neps_ramp_start = 0\neps_ramp_steps = 100\n"
        ),
    )
    .unwrap();
    ipiv()
        .args(["train", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(dir)
        .assert()
        .success()
        .stdout(predicate::str::contains("checkpoint:"));
}

/// Runs `ipiv ARGS` and expects a failure whose stderr names every needle, without a panic.
/// `ipiv eval --methods ipiv-none --seeds 1 --ipiv DIR` fails, naming every needle.
fn eval_ipiv_fails_naming(dir: &str, needles: &[&str]) {
    fails_naming(
        &[
            "eval",
            "--methods",
            "ipiv-none",
            "--seeds",
            "1",
            "--ipiv",
            dir,
        ],
        needles,
    );
}

fn fails_naming(args: &[&str], needles: &[&str]) {
    let stderr = String::from_utf8(
        ipiv()
            .args(args)
            .assert()
            .failure()
            .get_output()
            .stderr
            .clone(),
    )
    .unwrap();
    assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    for n in needles {
        assert!(stderr.contains(n), "{args:?}: {n:?} not in {stderr}");
    }
}

#[test]
fn every_algo_trains_to_a_checkpoint_that_eval_loads() {
    let tmp = tempfile::tempdir().unwrap();
    for algo in ["vanilla", "ipiv", "sa-dqn"] {
        let dir = tmp.path().join(algo);
        tiny_train(algo, &dir);
        for f in [
            "model.safetensors",
            "config.toml",
            "summary.json",
            "metrics.jsonl",
        ] {
            assert!(dir.join(f).is_file(), "{algo}: {f} missing");
        }
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap())
                .unwrap();
        assert_eq!(summary["algo"], algo);
        assert_eq!(summary["crate_version"], env!("CARGO_PKG_VERSION"));
        let method = if algo == "ipiv" {
            "ipiv-none,ipiv-rolling"
        } else {
            algo
        };
        ipiv()
            .args([
                "eval",
                "--seeds",
                "2",
                "--sigma",
                "0,0.2",
                "--methods",
                method,
            ])
            .arg(format!("--{algo}"))
            .arg(&dir)
            .assert()
            .success()
            .stdout(
                predicate::str::contains("σ=0.2")
                    .and(predicate::str::contains(dir.to_str().unwrap())),
            );
    }
}

#[test]
fn same_seed_and_config_give_the_same_weights() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    tiny_train("ipiv", &a);
    // retrain from the saved, resolved config
    ipiv()
        .args(["train", "--config"])
        .arg(a.join("config.toml"))
        .arg("--out")
        .arg(&b)
        .assert()
        .success();
    let wa = std::fs::read(a.join("model.safetensors")).unwrap();
    let wb = std::fs::read(b.join("model.safetensors")).unwrap();
    assert_eq!(wa, wb);
}

#[test]
fn a_missing_truncated_or_mismatched_checkpoint_is_named() {
    let eval_vanilla = |dir: &str, needles: &[&str]| {
        fails_naming(&["eval", "--methods", "vanilla", "--vanilla", dir], needles)
    };
    eval_vanilla("/nonexistent/ckpt", &["/nonexistent/ckpt"]);

    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("v");
    tiny_train("vanilla", &dir);
    let d = dir.to_str().unwrap();
    let model = dir.join("model.safetensors");
    let bytes = std::fs::read(&model).unwrap();

    // a broken companion for the estimate (`estimate/`) is named by its path in an IPIV
    // checkpoint; other checkpoints have no companion and ignore the directory
    let ipiv_dir = tmp.path().join("i");
    tiny_train("ipiv", &ipiv_dir);
    for parent in [&ipiv_dir, &dir] {
        let companion = parent.join("estimate");
        std::fs::create_dir(&companion).unwrap();
        std::fs::write(companion.join("config.toml"), "algo = \"vanilla\"\n").unwrap();
        std::fs::write(
            companion.join("model.safetensors"),
            &bytes[..bytes.len() / 2],
        )
        .unwrap();
    }
    eval_ipiv_fails_naming(
        ipiv_dir.to_str().unwrap(),
        &["estimate/model.safetensors", "truncated"],
    );
    ipiv()
        .args([
            "eval",
            "--methods",
            "vanilla",
            "--seeds",
            "1",
            "--vanilla",
            d,
        ])
        .assert()
        .success();
    std::fs::remove_dir_all(dir.join("estimate")).unwrap();
    std::fs::write(&model, &bytes[..bytes.len() / 2]).unwrap();
    eval_vanilla(d, &["model.safetensors", "truncated"]);

    // restore the weights but claim another architecture
    std::fs::write(&model, &bytes).unwrap();
    let cfg = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    std::fs::write(
        dir.join("config.toml"),
        cfg.replace("algo = \"vanilla\"", "algo = \"ipiv\""),
    )
    .unwrap();
    eval_vanilla(
        d,
        &["\"head.bias\" has shape [2], expected [6]", "config.toml"],
    );

    std::fs::remove_file(dir.join("config.toml")).unwrap();
    eval_vanilla(d, &["config.toml", "missing"]);
}

#[test]
fn config_errors_name_the_file_the_field_and_the_value() {
    let tmp = tempfile::tempdir().unwrap();
    for (name, text, needles) in [
        (
            "bad.toml",
            "algo = \"ipiv\"\n[train]\nlearning_rate = 0.01\n",
            vec!["bad.toml", "learning_rate"],
        ),
        (
            "alpha.toml",
            "algo = \"ipiv\"\n[ipiv]\nalpha = 1.5\n",
            vec!["alpha.toml", "ipiv.alpha", "1.5"],
        ),
    ] {
        let cfg = tmp.path().join(name);
        std::fs::write(&cfg, text).unwrap();
        fails_naming(&["train", "--config", cfg.to_str().unwrap()], &needles);
    }
}

#[test]
fn bad_command_line_values_are_named() {
    fails_naming(
        &["eval", "--sigma=0.1,-0.1", "--seeds", "1"],
        &["sigma", "-0.1"],
    );
    fails_naming(&["train", "--algo", "ppo"], &["ppo"]);
    // the sensor's own noise σ₀
    for bad in ["-0.01", "NaN", "inf"] {
        fails_naming(
            &["eval", "--seeds", "1", &format!("--baseline-sigma={bad}")],
            &["baseline_sigma"],
        );
    }
    // the sensor monitor's false-alarm budget, its σ₀ and its checkpoint's calibration
    for bad in ["0", "0.5", "-0.1", "NaN"] {
        fails_naming(
            &[
                "eval",
                "--sensor-evidence",
                "--recalibrate",
                "2",
                &format!("--false-alarm-budget={bad}"),
            ],
            &["--false-alarm-budget", "(0, 0.5)"],
        );
    }
    fails_naming(
        &["eval", "--sensor-evidence", "--baseline-sigma=-1"],
        &["baseline_sigma"],
    );
    let tmp = tempfile::tempdir().unwrap();
    let model = tmp.path().display().to_string();
    fails_naming(
        &[
            "calibrate",
            "--sensor",
            "--model",
            &model,
            "--budget",
            "0.6",
        ],
        &["--budget", "(0, 0.5)"],
    );
}

#[test]
fn an_interrupted_run_saves_what_it_trained() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("int");
    let child = std::process::Command::new(assert_cmd::cargo::cargo_bin("ipiv"))
        .args([
            "train",
            "--algo",
            "vanilla",
            "--total-steps",
            "10000000",
            "--out",
        ])
        .arg(&dir)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // wait until training is under way (the metrics file appears), then send SIGINT
    let start = std::time::Instant::now();
    while !dir.join("metrics.jsonl").exists() && start.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    std::thread::sleep(std::time::Duration::from_millis(1500));
    signal(&child, "-INT");
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("(interrupted)"));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["interrupted"], true);
    assert!(summary["env_steps"].as_u64().unwrap() > 0);
    ipiv()
        .args(["eval", "--seeds", "1", "--methods", "vanilla", "--vanilla"])
        .arg(&dir)
        .assert()
        .success();
}

/// `ipiv bag bench` stopped by SIGTERM (as `timeout` stops it) says so and leaves no
/// temporary directory behind (before, its bags of up to 2 million messages stayed in /tmp).
#[test]
fn a_terminated_bag_bench_removes_its_temporary_directory() {
    let tmp = tempfile::tempdir().unwrap();
    let child = std::process::Command::new(assert_cmd::cargo::cargo_bin("ipiv"))
        .args(["bag", "bench", "--messages", "2000000"])
        .env("TMPDIR", tmp.path())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Under way once its first bag has been created.
    let start = std::time::Instant::now();
    let writing = || {
        std::fs::read_dir(tmp.path())
            .unwrap()
            .flatten()
            .any(|e| e.path().join("run0").exists())
    };
    while !writing() && start.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    if !writing() {
        let mut child = child;
        let _ = child.kill();
        panic!("no bag bench directory in {}", tmp.path().display());
    }
    signal(&child, "-TERM");
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{err}");
    assert!(
        err.contains("stopped after") && err.contains("interrupted"),
        "{err}"
    );
    let left: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().flatten().collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn the_protocol_is_deterministic_and_fills_every_cell() {
    let run = || {
        let out = ipiv()
            .args(["eval", "--seeds", "3"])
            .assert()
            .success()
            .get_output()
            .stdout
            .clone();
        let text = String::from_utf8(out).unwrap();
        // drop the timing in the header line
        text.lines().skip(1).collect::<Vec<_>>().join("\n")
    };
    let a = run();
    assert_eq!(a, run());
    for method in [
        "vanilla",
        "sa-dqn",
        "ipiv-none",
        "ipiv-rolling",
        "ipiv-backup",
        "ipiv-rolling+backup",
    ] {
        let row = a
            .lines()
            .find(|l| l.starts_with(&format!("| {method} |")))
            .unwrap_or_else(|| panic!("no row {method}"));
        assert_eq!(row.matches(" ± ").count(), 6, "{row}");
    }
    assert!(a.contains("Noise detection (Table 5.3)"));
}

#[test]
fn protocol_bad_input_is_named() {
    for (args, needle) in [
        (vec!["--methods", "vanilla,ppo"], "ppo"),
        (vec!["--sigma", ""], "sigma"),
        (vec!["--seeds", "0"], "seeds"),
        (vec!["--methods", "ipiv-none", "--ais=-3"], "ais"),
    ] {
        fails_naming(&[vec!["eval"], args].concat(), &[needle]);
    }
}

/// Weights a diverged training wrote, and a calibration whose budget is no share, are refused
/// naming the file and what is wrong — not run (NaN Q values never flag) or read back as null.
#[test]
fn nan_weights_and_an_absurd_calibration_are_refused_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("i");
    tiny_train("ipiv", &dir);
    let cal_path = dir.join("calibration.json");
    let good = std::fs::read_to_string(&cal_path).unwrap();
    let mut cal: serde_json::Value = serde_json::from_str(&good).unwrap();
    cal["budgeted"]["budget"] = serde_json::json!(5.0);
    std::fs::write(&cal_path, cal.to_string()).unwrap();
    let d = dir.to_str().unwrap();
    eval_ipiv_fails_naming(d, &["calibration.json", "budgeted.budget: 5", "(0, 1)"]);
    std::fs::write(&cal_path, good).unwrap();

    let model = dir.join("model.safetensors");
    let mut tensors = candle_core::safetensors::load(&model, &candle_core::Device::Cpu).unwrap();
    let (name, t) = tensors
        .iter()
        .next()
        .map(|(n, t)| (n.clone(), t.clone()))
        .unwrap();
    let nan = candle_core::Tensor::full(f32::NAN, t.dims(), &candle_core::Device::Cpu).unwrap();
    tensors.insert(name.clone(), nan);
    candle_core::safetensors::save(&tensors, &model).unwrap();
    eval_ipiv_fails_naming(
        d,
        &[
            "model.safetensors",
            &format!("tensor {name:?} holds NaN or infinite weights"),
        ],
    );
}

#[test]
fn an_ipiv_checkpoint_without_an_ais_says_how_to_get_one() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("i");
    tiny_train("ipiv", &dir);
    std::fs::remove_file(dir.join("calibration.json")).unwrap();
    let d = dir.to_str().unwrap();
    eval_ipiv_fails_naming(d, &["calibration.json", "ipiv calibrate"]);
    // --ais overrides, and calibrate restores it
    ipiv()
        .args([
            "eval",
            "--methods",
            "ipiv-none",
            "--seeds",
            "1",
            "--ais",
            "7",
            "--ipiv",
        ])
        .arg(&dir)
        .assert()
        .success();
    ipiv()
        .args(["calibrate", "--model"])
        .arg(&dir)
        .assert()
        .success()
        .stdout(predicate::str::contains("AIS"));
    assert!(dir.join("calibration.json").is_file());
    // a vanilla checkpoint where an IPIV one is expected is named
    let v = tmp.path().join("v");
    tiny_train("vanilla", &v);
    fails_naming(
        &[
            "eval",
            "--methods",
            "ipiv-none",
            "--ipiv",
            v.to_str().unwrap(),
        ],
        &["is a vanilla agent"],
    );
}

#[test]
fn seeds_prints_the_register_and_eval_and_tune_filter_name_their_range() {
    let stdout = |args: &[&str]| {
        let out = ipiv()
            .args(args)
            .assert()
            .success()
            .get_output()
            .stdout
            .clone();
        String::from_utf8(out).unwrap()
    };
    let text = stdout(&["seeds"]);
    for row in [
        "| 0–99 | `reporting` |",
        "| 9000–9499 | `filter-tuning` | tuning |",
        "held out, not yet run",
    ] {
        assert!(text.contains(row), "{row} missing:\n{text}");
    }
    let text = stdout(&[
        "eval",
        "--methods",
        "lqr",
        "--sigma",
        "0",
        "--seeds",
        "2",
        "--seed-base",
        "5000",
    ]);
    assert!(
        text.contains("Seeds 5000–5001 lie in 5000–5199 `selection` (selection)"),
        "{text}"
    );
    let text = stdout(&["tune-filter", "--seeds", "1"]);
    assert!(
        text.contains("| shipped |") && text.contains("| no gate |"),
        "{text}"
    );
    assert!(
        text.contains("Seeds 9000–9000 lie in 9000–9499 `filter-tuning`"),
        "{text}"
    );
}

#[test]
fn the_report_renders_every_section() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("RESULTS.md");
    ipiv()
        .args([
            "report",
            "--seeds",
            "2",
            "--train-seeds",
            "0",
            "--beyond-seeds",
            "2",
        ])
        .arg("--out")
        .arg(&out)
        .assert()
        .success();
    let text = std::fs::read_to_string(&out).unwrap();
    for section in [
        "## Table 5.2",
        "The thesis's:",
        "95 % confidence",
        "## Against vanilla",
        "## Table 5.3",
        "AIS calibration",
        "## Beyond the thesis",
        "| lqr+kf |",
        "breaks at σ",
        "## In brief",
        "- **Against chance**",
        "### Detection against chance",
        "| pole +30 %, σ=0.3 |",
    ] {
        assert!(text.contains(section), "{section} missing");
    }
    assert!(text.contains("| ipiv-rolling+backup | 288.98 ± 76.59 | 270.18 ± 90.41"));

    // The report's own numbers, recomputed here from `ipiv eval`'s per-episode CSV of the same
    // protocol (seeds 0 and 1): Table 5.2's mean ± sample std, and "Against vanilla" as the mean
    // per-seed difference ± t(1)·s/√2 (t(1) = 12.706204736, the exact 97.5 % quantile,
    // tan(0.475π)). Each row is looked up in its own section.
    let csv = tmp.path().join("eval.csv");
    ipiv()
        .args(["eval", "--seeds", "2", "--csv"])
        .arg(&csv)
        .assert()
        .success();
    let mut cells: std::collections::BTreeMap<(String, String), Vec<f64>> = Default::default();
    for line in std::fs::read_to_string(&csv).unwrap().lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        cells
            .entry((f[0].to_string(), f[1].to_string()))
            .or_default()
            .push(f[3].parse().unwrap());
    }
    let sigmas = ["0", "0.1", "0.2", "0.3", "0.4", "0.5"];
    // The report's text from the heading `from` to the next `to` after it.
    let section = |from: &str, to: &str| -> &str {
        let start = text.find(from).unwrap_or_else(|| panic!("{from} missing"));
        let body = &text[start + from.len()..];
        &body[..body.find(to).unwrap_or(body.len())]
    };
    for method in [
        "vanilla",
        "sa-dqn",
        "ipiv-none",
        "ipiv-rolling",
        "ipiv-backup",
    ] {
        let mut row = format!("| {method} |");
        let mut diff_row = format!("| {method} |");
        for sigma in sigmas {
            let r = &cells[&(method.to_string(), sigma.to_string())];
            let mean = (r[0] + r[1]) / 2.0;
            let std = ((r[0] - mean).powi(2) + (r[1] - mean).powi(2)).sqrt();
            row += &format!(" {mean:.2} ± {std:.2} |");
            let v = &cells[&("vanilla".to_string(), sigma.to_string())];
            let d = [r[0] - v[0], r[1] - v[1]];
            let dm = (d[0] + d[1]) / 2.0;
            let half =
                12.706204736 * ((d[0] - dm).powi(2) + (d[1] - dm).powi(2)).sqrt() / 2f64.sqrt();
            let noise = if dm - half <= 0.0 && dm + half >= 0.0 {
                " *noise*"
            } else {
                ""
            };
            diff_row += &format!(" {dm:+.1} ± {half:.1}{noise} |");
        }
        assert!(
            section("## Table 5.2", "The thesis's:").contains(&row),
            "Table 5.2 lacks {row}"
        );
        if method != "vanilla" {
            assert!(
                section("## Against vanilla", "\n## ").contains(&diff_row),
                "Against vanilla lacks {diff_row}"
            );
        }
    }
    // No confidence interval of a mean return reaches above 500.
    for cell in text.split('[').skip(1).filter_map(|c| c.split_once(']')) {
        if let Some((_, hi)) = cell.0.split_once(", ") {
            if let Ok(hi) = hi.parse::<f64>() {
                assert!(hi <= 500.0, "an interval above 500: [{}]", cell.0);
            }
        }
    }
}

#[test]
fn run_isolates_itself_in_a_private_network_namespace() {
    // Started as a user would (not inside tests/netns), `ipiv run` enters a namespace of its own.
    let out = ipiv()
        .env_remove("IPIV_IN_NETNS")
        .env("ROS_DOMAIN_ID", "31")
        .args(["run", "--episodes", "1", "--sigma", "0.3", "--no-record"])
        .timeout(std::time::Duration::from_secs(120))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The same return as the offline evaluation of the main job's defaults (the noise-aware
    // agent, mode estimate, flags held 10 steps).
    let dir = tempfile::tempdir().unwrap();
    let noisy = concat!(env!("CARGO_MANIFEST_DIR"), "/models/ipiv-noisy");
    let want = common::offline_with(
        "ipiv-estimate",
        0.3,
        1,
        dir.path(),
        &["--ipiv", noisy, "--hold", "10"],
    )[&0]
        .0;
    assert!(
        stdout.contains(&format!("episode 0 (seed 0): return {want:.0},")),
        "offline {want}: {stdout}"
    );
}

#[test]
fn the_ros_commands_refuse_bad_arguments_by_name() {
    fails_naming(&["run", "--episodes", "0", "--no-record"], &["episodes"]);
    fails_naming(&["run", "--sigma=-1", "--no-record"], &["sigma"]);
    // A lost observation is never answered: the lockstep simulator would wait forever.
    fails_naming(
        &["run", "--fault", "lost:p=0.2", "--no-record"],
        &[
            "--fault lost:p=0.2 with --clock lockstep",
            "--clock real-time",
        ],
    );
    fails_naming(
        &["run", "--fault", "lost:dims=theta", "--no-record"],
        &["lost takes no dims"],
    );
    fails_naming(&["noise", "--sigma", "11"], &["--sigma", "11", "[0, 10]"]);
    fails_naming(&["noise", "--baseline-sigma=-1"], &["baseline_sigma", "-1"]);
    fails_naming(
        &["run", "--baseline-sigma=NaN", "--no-record"],
        &["baseline_sigma", "NaN"],
    );
    fails_naming(
        &["noise", "--sigma", "1e308"],
        &["--sigma", "1e308", "[0, 10]"],
    );
    // checked before entering the namespace, so said once and by itself
    let out = ipiv()
        .args(["run", "--sigma", "11", "--no-record"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && err.contains("--sigma: invalid sigma: 11")
            && !err.contains("namespace"),
        "{err}"
    );
    fails_naming(&["sim", "--period-ms", "0"], &["--period-ms"]);
    fails_naming(&["record", "--duration-s=-2"], &["--duration-s"]);
    let out = ipiv()
        .env("ROS_DOMAIN_ID", "999")
        .args(["sim", "--episodes", "1"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("ROS_DOMAIN_ID"),
        "{err}"
    );
    let out = ipiv()
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "lan")
        .args(["noise"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("ROS_AUTOMATIC_DISCOVERY_RANGE"),
        "{err}"
    );
}

#[test]
fn the_reference_controllers_reach_the_ceiling_and_the_estimate_modes_run() {
    let out = ipiv()
        .args(["eval", "--seeds", "5", "--sigma", "0,0.5"])
        .args([
            "--methods",
            "lqr,lqr+kf,lqr+ekf,ipiv-estimate,ipiv-filtered,ipiv-hybrid",
        ])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let text = String::from_utf8(out).unwrap();
    let row = |m: &str| {
        text.lines()
            .find(|l| l.starts_with(&format!("| {m} |")))
            .unwrap_or_else(|| panic!("no row {m} in {text}"))
            .to_string()
    };
    // The filtered LQR balances every episode at σ = 0.5; on the raw observation it does not.
    assert_eq!(row("lqr+kf").matches("500.00 ± 0.00").count(), 2, "{text}");
    assert_eq!(row("lqr+ekf").matches("500.00 ± 0.00").count(), 2, "{text}");
    assert_eq!(row("lqr").matches("500.00 ± 0.00").count(), 1, "{text}");
    for m in ["ipiv-estimate", "ipiv-filtered", "ipiv-hybrid"] {
        assert_eq!(row(m).matches(" ± ").count(), 2, "{m}");
    }
}

/// A filter setting that is not auto or a σ ≥ 0 is refused by name; told nothing (the default)
/// the estimate modes run, offline and in `replay --redecide`.
#[test]
fn a_bad_estimator_setting_is_refused_by_name() {
    fails_naming(
        &["policy", "--mode", "estimate", "--kf-sigma", "banana"],
        &["kf-sigma", "banana", "auto"],
    );
    fails_naming(
        &["policy", "--mode", "filtered", "--kf-sigma=-1"],
        &["kf-sigma", "-1"],
    );
    fails_naming(
        &["run", "--kf-sigma", "often"],
        &["--kf-sigma", "often", "told"],
    );
    fails_naming(&["eval", "--kf-model", "quadratic"], &["quadratic"]);
    fails_naming(&["eval", "--fault", "pink"], &["fault", "pink", "bursts"]);
    fails_naming(
        &["eval", "--fault", "bursts:on=-5"],
        &["fault", "on = -5", "at least 1 step"],
    );
    fails_naming(
        &["eval", "--fault", "dropout:p=1.5"],
        &["fault", "p = 1.5", "[0, 1]"],
    );
    fails_naming(
        &["eval", "--physics", "length=-1"],
        &["physics", "length = -1"],
    );
    fails_naming(
        &["eval", "--physics", "mass=2"],
        &["physics", "unknown parameter \"mass\""],
    );
    fails_naming(
        &["noise", "--fault", "stuck:p=0.1"],
        &["fault", "unknown parameter \"p\" for stuck"],
    );
    fails_naming(&["sim", "--physics", "length"], &["physics", "NAME=VALUE"]);
    // absurd numbers and a key given twice: refused, shown as typed
    fails_naming(
        &["eval", "--methods", "ipiv-none", "--sigma", "1e308"],
        &["invalid sigma: 1e308", "[0, 10]"],
    );
    fails_naming(
        &["policy", "--kf-sigma", "1e308"],
        &["kf-sigma", "\"1e308\"", "[0, 10]"],
    );
    fails_naming(
        &["eval", "--fault", "dropout:p=0.1,p=0.2"],
        &["fault", "p is given twice"],
    );
    fails_naming(
        &["eval", "--physics", "length=1e308"],
        &["physics", "length = 1e308 is outside [0.05, 5]"],
    );
    let fixture = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/bags/fixtures/lockstep-sigma0.3"
    );
    let out = ipiv()
        .args(["replay", fixture, "--redecide", "--mode", "filtered"])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    assert!(String::from_utf8_lossy(&out).contains("mode filtered"));
}

/// Absurd numbers a user can type, for the numeric arguments that reach a computation (not the
/// counts of work — `--seeds`, `--episodes` — whose huge values just run long): each gives a
/// clear error or a normal run — never a panic (exit 101) or a hang. The offline
/// commands are property-tested over arbitrary values; the commands that open DDS sockets run
/// a fixed list of extremes inside the test's private network namespace.
mod numeric_arguments {
    use super::*;
    use proptest::prelude::*;

    const BIG: &str = "18446744073709551615"; // u64::MAX
    const BIG32: &str = "4294967295"; // u32::MAX
    const FIXTURE: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/bags/fixtures/lockstep-sigma0.3"
    );

    /// Runs `ipiv args…` in a scratch directory; Err(what went wrong) on a panic or a hang.
    fn check(args: &[String], domain: &str) -> Result<(), String> {
        let dir = tempfile::tempdir().unwrap();
        let mut cmd = ipiv();
        cmd.current_dir(dir.path())
            .env("ROS_DOMAIN_ID", domain)
            .args(args)
            .timeout(std::time::Duration::from_secs(60));
        if args[0] == "run" {
            cmd.arg("--no-record");
        }
        let out = cmd.output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        match out.status.code() {
            None => Err(format!("{args:?} did not finish ({:?}): {err}", out.status)),
            Some(101) => Err(format!("{args:?} exited 101: {err}")),
            Some(_) if err.contains("panicked") => Err(format!("{args:?} panicked: {err}")),
            Some(_) => Ok(()),
        }
    }

    /// An f64 as a user might type it: anything, including the extremes.
    fn float() -> impl Strategy<Value = String> {
        prop_oneof![
            any::<f64>().prop_map(|v| v.to_string()),
            prop::sample::select(vec!["NaN", "inf", "-inf", "1e300", "1e-300", "-0", "0"])
                .prop_map(str::to_string),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]
        #[test]
        fn offline_numeric_arguments_never_panic(
            seed_base in any::<u64>(),
            warmup in any::<u32>(),
            window in any::<u64>(),
            backup_after in any::<u32>(),
            hold in any::<u32>(),
            ais in float(),
            blend in float(),
            sigma in float(),
            budget in float(),
        ) {
            let eval = |flag: &str, v: String| -> Vec<String> {
                ["eval", "--methods", "lqr,ipiv-none", "--seeds", "1", "--sigma", "0", flag]
                    .iter()
                    .map(|s| s.to_string())
                    .chain([v])
                    .collect()
            };
            for args in [
                eval("--seed-base", seed_base.to_string()),
                eval("--warmup", warmup.to_string()),
                eval("--window", window.to_string()),
                eval("--backup-after", backup_after.to_string()),
                eval("--hold", hold.to_string()),
                eval("--ais", ais),
                eval("--blend", blend),
                ["eval", "--methods", "lqr", "--seeds", "1", "--sigma"]
                    .iter()
                    .map(|s| s.to_string())
                    .chain([sigma])
                    .collect(),
            ] {
                prop_assert!(check(&args, "0").is_ok(), "{}", check(&args, "0").unwrap_err());
            }
            // calibrate refuses before it writes (the fixture is no checkpoint either way)
            let cal: Vec<String> = ["calibrate", "--model", FIXTURE, "--budget"]
                .iter()
                .map(|s| s.to_string())
                .chain([budget])
                .collect();
            prop_assert!(check(&cal, "0").is_ok(), "{}", check(&cal, "0").unwrap_err());
        }
    }

    /// The commands that open DDS sockets, each with the extremes that used to panic or might.
    #[test]
    fn dds_commands_take_absurd_numbers_without_panicking() {
        if !common::in_netns(
            "numeric_arguments::dds_commands_take_absurd_numbers_without_panicking",
        ) {
            return;
        }
        let absurd = ["1e300", "-1e300", "1e-300", "-0", "NaN", "inf", "-inf", "0"];
        let cases: Vec<(Vec<&str>, Vec<&str>)> = vec![
            (vec!["record", "--duration-s"], absurd.to_vec()),
            (
                vec!["bag", "play", FIXTURE, "--readers", "0", "--rate"],
                vec!["1e-300", "0", "-1", "NaN", "inf", "1e300", "1e-4"],
            ),
            (
                vec!["sim", "--episodes", "2", "--start-episode"],
                vec![BIG32, "4294967294"],
            ),
            (vec!["sim", "--period-ms"], vec!["0"]),
            (vec!["run", "--episodes", "1", "--seed-base"], vec![BIG]),
            (vec!["run", "--episodes", "1", "--sigma"], absurd.to_vec()),
            // values the policy refuses (a valid σ starts a node that waits for its peers)
            (
                vec!["policy", "--mode", "estimate", "--kf-sigma"],
                vec!["-1", "NaN", "inf", "-inf", "-1e300"],
            ),
        ];
        for (pre, values) in cases {
            for v in values {
                let args: Vec<String> = pre.iter().chain([&v]).map(|s| s.to_string()).collect();
                check(&args, "58").unwrap();
            }
        }
    }
}

/// The live view's and the recorder's arguments: an address that is not one, and a duration no
/// clock can count, are refused by name before anything listens or subscribes.
#[test]
fn live_view_and_recorder_bad_arguments_are_named() {
    fails_naming(
        &["view", "--addr", "localhost"],
        &["--addr", "\"localhost\"", "IP:PORT"],
    );
    fails_naming(
        &["run", "--episodes", "1", "--foxglove", "127.0.0.1:70000"],
        &["--foxglove", "127.0.0.1:70000", "IP:PORT"],
    );
    for cmd in ["view", "record"] {
        fails_naming(
            &[cmd, "--duration-s", "1e19"],
            &["--duration-s 1e19", "longer"],
        );
        fails_naming(&[cmd, "--duration-s=-2"], &["--duration-s -2.0", "> 0"]);
    }
}

/// Duplicates, conflicting flags, absurd counts and unwritable outputs are refused before any
/// work starts (a long run used to fail at its end, or run for ever), naming the flag.
#[test]
fn absurd_or_conflicting_arguments_are_refused_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_str().unwrap();
    let fixture = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/bags/fixtures/lockstep-sigma0.3"
    );
    for (args, says) in [
        (
            vec!["eval", "--methods", "vanilla,vanilla"],
            vec!["--methods: vanilla is given twice"],
        ),
        (
            vec!["eval", "--sigma", "0.1,0.1"],
            vec!["--sigma: 0.1 is given twice"],
        ),
        (
            vec!["eval", "--scenarios", "--sigma", "0.7"],
            vec!["--scenarios", "--sigma"],
        ),
        (
            vec!["eval", "--scenarios", "--fault", "bias"],
            vec!["--scenarios", "--fault"],
        ),
        (
            vec!["eval", "--seeds", "4294967296"],
            vec!["--seeds", "1..=1000000"],
        ),
        (
            vec!["eval", "--blend", "1e308"],
            vec!["invalid blend: 1e308"],
        ),
        (vec!["eval", "--csv", dir], vec!["--csv", "is a directory"]),
        (
            vec!["eval", "--csv", "/nonexistent-dir/x.csv"],
            vec!["--csv", "does not exist"],
        ),
        (
            vec!["report", "--out", dir],
            vec!["--out", "is a directory"],
        ),
        (vec!["report", "--seeds", "4294967296"], vec!["--seeds"]),
        (
            vec!["report", "--beyond-seeds", "101"],
            vec!["--beyond-seeds 101", "reporting range, 0–99"],
        ),
        (
            vec!["report", "--beyond-seeds", "0", "--readme", "README.md"],
            vec!["--readme", "--beyond-seeds 0"],
        ),
        (vec!["tune-filter", "--seeds", "0"], vec!["--seeds"]),
        (
            vec!["eval", "--fault", "late:steps=11"],
            vec!["--fault", "1 to 10"],
        ),
        (
            vec!["run", "--fault", "quantized:res=0"],
            vec!["--fault", "not a resolution"],
        ),
        (vec!["tune-filter", "--seeds", "501"], vec!["--seeds"]),
        (
            vec!["report", "--readme", "Cargo.toml"],
            vec!["Cargo.toml", "results:begin", "marker"],
        ),
        (
            vec!["run", "--json", dir, "--no-record"],
            vec!["--json", "is a directory"],
        ),
        (
            vec!["run", "--extra-readers", "65"],
            vec!["--extra-readers"],
        ),
        (
            vec!["run", "--period-ms", "18446744073709551615"],
            vec!["--period-ms"],
        ),
        (
            vec!["sim", "--period-ms", "100000"],
            vec!["--period-ms", "1..=60000"],
        ),
        (vec!["noise", "--readers", "1000"], vec!["--readers"]),
        (
            vec!["replay", fixture, "--mode", "backup"],
            vec!["--redecide"],
        ),
        (
            vec!["replay", fixture, "--hold", "3"],
            vec!["apply with --redecide only"],
        ),
        (
            vec!["replay", fixture, "--json", dir],
            vec!["--json", "is a directory"],
        ),
        (vec!["bag", "bench", "--messages", "0"], vec!["--messages"]),
        (
            vec!["calibrate", "--model", dir, "--episodes", "0"],
            vec!["--episodes"],
        ),
    ] {
        fails_naming(&args, &says);
    }
}

/// An attack's bad input is refused by name before anything runs: ε below 0 or not finite,
/// an unknown network or attack, a checkpoint that is not there, noise and an attack at once.
#[test]
fn attack_arguments_are_refused_by_name() {
    fails_naming(
        &["eval", "--attack", "pgd", "--epsilon=-0.1"],
        &["--epsilon", "eps = -0.1"],
    );
    fails_naming(
        &["eval", "--attack", "pgd", "--epsilon", "NaN"],
        &["eps = NaN"],
    );
    fails_naming(
        &["eval", "--attack", "pgd:eps=inf"],
        &["--attack", "eps = inf"],
    );
    fails_naming(
        &["eval", "--attack", "pgd:net=resnet"],
        &["--attack", "unknown attack network \"resnet\""],
    );
    fails_naming(&["eval", "--attack", "fgsm"], &["unknown attack \"fgsm\""]);
    fails_naming(
        &["eval", "--attack", "pgd-aware:net=vanilla"],
        &["pgd-aware", "net = ipiv"],
    );
    fails_naming(
        &["eval", "--attack", "pgd", "--vanilla", "/nonexistent/ckpt"],
        &["/nonexistent/ckpt"],
    );
    fails_naming(
        &["eval", "--attack", "pgd", "--sigma", "0.1"],
        &["--attack", "--sigma", "cannot be used with"],
    );
    fails_naming(
        &["run", "--attack", "pgd:eps=-1", "--no-record"],
        &["--attack", "eps = -1"],
    );
    fails_naming(
        &[
            "run",
            "--attack",
            "pgd-pipeline",
            "--mode",
            "none",
            "--no-record",
        ],
        &["--attack pgd-pipeline", "mode none does not"],
    );
    fails_naming(
        &[
            "run",
            "--attack",
            "pgd-pipeline",
            "--controller",
            "lqr",
            "--no-record",
        ],
        &["--attack pgd-pipeline", "--controller lqr acts instead"],
    );
    fails_naming(
        &["eval", "--attack", "pgd-pipeline:net=vanilla"],
        &["pgd-pipeline copies the IPIV controller", "net = ipiv"],
    );
    fails_naming(
        &["eval", "--attack", "pgd:eps=0.1", "--epsilon", "0.2"],
        &["give them once"],
    );
    fails_naming(
        &["eval", "--attack", "pgd", "--epsilon", "0.1,0.1"],
        &["--epsilon: 0.1 is given twice"],
    );
}

/// The pipeline attack runs end to end on the shipped agents: one seed, its tables printed.
#[test]
fn the_pipeline_attack_runs_end_to_end() {
    let out = ipiv()
        .args([
            "eval",
            "--attack",
            "pgd-pipeline:eps=0.5",
            "--methods",
            "ipiv-estimate-auto",
            "--seeds",
            "1",
            "--seed-base",
            "111000",
        ])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let s = String::from_utf8(out).unwrap();
    for needle in [
        "Attack pgd-pipeline (steps=10, net=ipiv, start=clean)",
        "| ipiv-estimate-auto | ",
        "| the intervals' statistic | the filter's innovation | NIS (physics known) |",
    ] {
        assert!(s.contains(needle), "{needle:?} not in {s}");
    }
}

#[test]
fn the_robot_runs_rail_continuous_run_and_sigma_changes_are_refused_by_name() {
    // the lab's run has no rail and no continuous run: refused, not ignored
    fails_naming(
        &["run", "--continuous-s", "60", "--no-record"],
        &["--continuous-s", "--plant"],
    );
    fails_naming(
        &[
            "run",
            "--plant",
            "mujoco",
            "--set-sigma",
            "10:0.3",
            "--no-record",
        ],
        &["--set-sigma", "--continuous-s"],
    );
    fails_naming(
        &["run", "--plant", "mujoco", "--push-every-s", "5"],
        &["--push-every-s", "--continuous-s"],
    );
    for (args, needles) in [
        (
            &["--continuous-s", "60", "--set-sigma", "10:-0.3"][..],
            &["--set-sigma", "\"10:-0.3\"", "out of range"][..],
        ),
        (
            &["--continuous-s", "60", "--set-sigma", "soon:0.3"],
            &["--set-sigma", "the time \"soon\""],
        ),
        (
            &["--continuous-s", "60", "--set-sigma", "60:0.3"],
            &["--set-sigma", "at 60 s is not within the run's (60 s"],
        ),
        (
            &["--continuous-s", "600", "--clock", "real-time"],
            &["--timeout-s 600", "give --timeout-s 780"],
        ),
        (
            &["--fault", "dropout:p=0.1"],
            &["--fault dropout", "--clock real-time"],
        ),
        (&["--rail=-1"], &["--rail", "rail", "-1 m"]),
        (&["--rail=NaN"], &["--rail", "NaN m"]),
        (
            &["--continuous-s", "0"],
            &["--continuous-s", "0 s is not in"],
        ),
        (
            &["--continuous-s", "60", "--push-every-s", "1e9"],
            &["--push-every-s", "[0.02, 86400]"],
        ),
        (
            &[
                "--continuous-s",
                "60",
                "--push-every-s",
                "5",
                "--push-dv",
                "50",
            ],
            &["--push-dv", "50 m/s"],
        ),
    ] {
        let mut all = vec!["run", "--plant", "mujoco", "--no-record"];
        all.extend_from_slice(args);
        fails_naming(&all, needles);
    }
    // the policy's own rail, as a flag (and so as `-p rail:=…`)
    fails_naming(&["policy", "--robot", "--rail=-2"], &["rail", "-2 m"]);
}
