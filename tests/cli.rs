//! The `ipiv` binary end to end at tiny budgets: training writes a loadable checkpoint, Ctrl-C
//! style interruption is not needed for that, and every kind of bad input gives a clear error
//! naming the file, field or value — never a panic.

use std::path::Path;

use assert_cmd::Command;
use predicates::prelude::*;

fn ipiv() -> Command {
    Command::cargo_bin("ipiv").expect("binary built")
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

fn not_a_panic() -> impl Predicate<str> {
    predicate::str::contains("panicked").not()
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
fn a_missing_checkpoint_is_named() {
    ipiv()
        .args([
            "eval",
            "--methods",
            "vanilla",
            "--vanilla",
            "/nonexistent/ckpt",
        ])
        .assert()
        .failure()
        .stderr(predicate::str::contains("/nonexistent/ckpt").and(not_a_panic()));
}

#[test]
fn a_truncated_or_mismatched_checkpoint_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("v");
    tiny_train("vanilla", &dir);

    let model = dir.join("model.safetensors");
    let bytes = std::fs::read(&model).unwrap();
    std::fs::write(&model, &bytes[..bytes.len() / 2]).unwrap();
    ipiv()
        .args(["eval", "--methods", "vanilla", "--vanilla"])
        .arg(&dir)
        .assert()
        .failure()
        .stderr(
            predicate::str::contains("model.safetensors")
                .and(predicate::str::contains("truncated"))
                .and(not_a_panic()),
        );

    // restore the weights but claim another architecture
    std::fs::write(&model, &bytes).unwrap();
    let cfg = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    std::fs::write(
        dir.join("config.toml"),
        cfg.replace("algo = \"vanilla\"", "algo = \"ipiv\""),
    )
    .unwrap();
    ipiv()
        .args(["eval", "--methods", "vanilla", "--vanilla"])
        .arg(&dir)
        .assert()
        .failure()
        .stderr(
            predicate::str::contains("\"head.bias\" has shape [2], expected [6]")
                .and(predicate::str::contains("config.toml"))
                .and(not_a_panic()),
        );

    std::fs::remove_file(dir.join("config.toml")).unwrap();
    ipiv()
        .args(["eval", "--methods", "vanilla", "--vanilla"])
        .arg(&dir)
        .assert()
        .failure()
        .stderr(predicate::str::contains("config.toml").and(predicate::str::contains("missing")));
}

#[test]
fn an_unknown_config_key_is_named_with_its_file() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("bad.toml");
    std::fs::write(&cfg, "algo = \"ipiv\"\n[train]\nlearning_rate = 0.01\n").unwrap();
    ipiv()
        .args(["train", "--config"])
        .arg(&cfg)
        .assert()
        .failure()
        .stderr(
            predicate::str::contains("bad.toml")
                .and(predicate::str::contains("learning_rate"))
                .and(not_a_panic()),
        );
}

#[test]
fn alpha_outside_the_unit_interval_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("alpha.toml");
    std::fs::write(&cfg, "algo = \"ipiv\"\n[ipiv]\nalpha = 1.5\n").unwrap();
    ipiv()
        .args(["train", "--config"])
        .arg(&cfg)
        .assert()
        .failure()
        .stderr(predicate::str::contains("ipiv.alpha").and(predicate::str::contains("1.5")));
}

#[test]
fn negative_sigma_is_named() {
    ipiv()
        .args(["eval", "--sigma=0.1,-0.1", "--seeds", "1"])
        .assert()
        .failure()
        .stderr(
            predicate::str::contains("sigma")
                .and(predicate::str::contains("-0.1"))
                .and(not_a_panic()),
        );
}

#[test]
fn unknown_algorithm_is_named() {
    ipiv()
        .args(["train", "--algo", "ppo"])
        .assert()
        .failure()
        .stderr(predicate::str::contains("ppo"));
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
    let status = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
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
        ipiv()
            .arg("eval")
            .args(&args)
            .assert()
            .failure()
            .stderr(predicate::str::contains(needle).and(not_a_panic()));
    }
}

#[test]
fn an_ipiv_checkpoint_without_an_ais_says_how_to_get_one() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("i");
    tiny_train("ipiv", &dir);
    std::fs::remove_file(dir.join("calibration.json")).unwrap();
    ipiv()
        .args(["eval", "--methods", "ipiv-none", "--seeds", "1", "--ipiv"])
        .arg(&dir)
        .assert()
        .failure()
        .stderr(
            predicate::str::contains("calibration.json")
                .and(predicate::str::contains("ipiv calibrate")),
        );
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
    ipiv()
        .args(["eval", "--methods", "ipiv-none", "--ipiv"])
        .arg(&v)
        .assert()
        .failure()
        .stderr(predicate::str::contains("is a vanilla agent"));
}
