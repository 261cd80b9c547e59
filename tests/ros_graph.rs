//! The node set over DDS, as separate processes: the lockstep graph reproduces the offline
//! evaluation exactly, a killed node is restarted without losing the run, and bad input on
//! the wire is logged and rejected while every node keeps running.
//!
//! Every test runs inside a private loopback-only network namespace (`tests/netns`, re-executing
//! itself there when needed) and on its own ROS_DOMAIN_ID, so tests never see each other or
//! the host network.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

mod common;

use common::{
    in_netns, interrupt, node, offline, offline_plant_flags, offline_with, returns_by_seed,
    run_node_set, wait_exit,
};
use futures::channel::mpsc::unbounded;
use ipiv::ros::framework::context::DdsOptions;
use ipiv::ros::framework::runtime;
use ipiv::wire::msgs::{CartPoleState, Command as Cmd, Diagnostics, Header};
use ipiv::wire::topics;

#[test]
fn the_lockstep_graph_reproduces_the_offline_evaluation() {
    if !in_netns("the_lockstep_graph_reproduces_the_offline_evaluation") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let noisy = concat!(env!("CARGO_MANIFEST_DIR"), "/models/ipiv-noisy");
    let thesis = concat!(env!("CARGO_MANIFEST_DIR"), "/models/ipiv");
    let mut plant_scored = 0;
    for (sigma, mode, model) in [
        // The thesis-protocol agent (its calibration's default: the mean rule), per-step flags.
        (0.1, "none", &["--ipiv", thesis, "--hold", "0"][..]),
        (
            0.3,
            "rolling+backup",
            &["--ipiv", thesis, "--hold", "0"][..],
        ),
        // PI-triggered estimation on the noise-trained agent with its motion detector and held
        // flags, the policy's filter told nothing (the default; offline `ipiv-estimate-auto`)
        // or told the injector's noise by `ipiv run` (offline by the protocol) ...
        (0.5, "estimate", &["--ipiv", noisy, "--hold", "10"][..]),
        (
            0.3,
            "estimate",
            &["--ipiv", noisy, "--hold", "10", "--kf-sigma", "told"][..],
        ),
        // ... and the model-based controller taking over flagged steps.
        (0.4, "model-backup", &["--ipiv", noisy, "--hold", "10"][..]),
        // The default (the learned filter) on physics drawn per episode and on a plant that
        // changes at step 250: the simulator draws and changes them as offline does.
        (
            0.3,
            "estimate",
            &[
                "--ipiv",
                noisy,
                "--hold",
                "10",
                "--physics-draw",
                "standard",
            ][..],
        ),
        (
            0.2,
            "estimate",
            &[
                "--ipiv",
                noisy,
                "--hold",
                "10",
                "--plant-change",
                "step=250,length=0.75",
            ][..],
        ),
    ] {
        let sigma_arg = sigma.to_string();
        let args = [
            &["--episodes", "6", "--mode", mode, "--timeout-s", "120"][..],
            &["--sigma", &sigma_arg][..],
            model,
        ]
        .concat();
        let (stdout, doc) = run_node_set(11, &args, dir.path());
        assert!(stdout.contains("episode 5 (seed 5): return"), "{stdout}");
        let graph: BTreeMap<u64, (f64, u32)> = doc["episodes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| {
                (
                    e["seed"].as_u64().unwrap(),
                    (
                        e["return"].as_f64().unwrap(),
                        e["flagged_steps"].as_u64().unwrap() as u32,
                    ),
                )
            })
            .collect();
        // The offline method: told nothing unless `--kf-sigma told` (eval takes no --kf-sigma).
        let told = model.contains(&"told");
        let method = match (mode, told) {
            ("estimate" | "model-backup", false) => format!("ipiv-{mode}-auto"),
            _ => format!("ipiv-{mode}"),
        };
        let eval_args: Vec<&str> = model
            .iter()
            .copied()
            .filter(|a| !["--kf-sigma", "told"].contains(a))
            .collect();
        let want = offline_with(&method, sigma, 6, dir.path(), &eval_args);
        assert_eq!(graph, want, "σ={sigma} mode {mode}");
        // ... and the plant flag, episode by episode as offline (its count of flagged steps):
        // the learned filter followed the same plant
        let plant: BTreeMap<u64, u64> = doc["episodes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| {
                (
                    e["seed"].as_u64().unwrap(),
                    e["plant_flagged_steps"].as_u64().unwrap(),
                )
            })
            .collect();
        assert_eq!(
            plant,
            offline_plant_flags(&method, sigma, dir.path()),
            "σ={sigma} mode {mode}: plant-flagged steps"
        );
        // ... and scored against the plant the monitor knows `ipiv run` simulates, as offline
        // (where the offline method learns the plant: the node's filter of a mode that does
        // not act on the estimate runs for the diagnostics alone, which offline has not)
        let learns = !common::offline_column(&method, sigma, dir.path(), "plant_training_steps")
            .values()
            .all(String::is_empty);
        plant_scored += usize::from(learns);
        for (ours, theirs) in [
            ("training_plant_steps", "plant_training_steps"),
            ("false_alarms", "plant_false_alarms"),
            ("other_plant_steps", "plant_other_steps"),
            ("other_plant_flagged", "plant_other_flagged"),
            ("detection_delay", "plant_delay"),
        ] {
            let scored: BTreeMap<u64, String> = doc["episodes"]
                .as_array()
                .unwrap()
                .iter()
                .map(|e| {
                    let v = &e["plant_flag"][ours];
                    (
                        e["seed"].as_u64().unwrap(),
                        v.as_u64().map_or(String::new(), |n| n.to_string()),
                    )
                })
                .collect();
            if learns {
                assert_eq!(
                    scored,
                    common::offline_column(&method, sigma, dir.path(), theirs),
                    "σ={sigma} mode {mode}: the plant flag's {ours}"
                );
            }
        }
        if model.contains(&"--physics-draw") || model.contains(&"--plant-change") {
            assert!(
                plant.values().any(|&n| n > 0),
                "no changed or drawn plant raised the plant flag: {plant:?}"
            );
        }
        if model.contains(&"--plant-change") {
            assert!(
                graph.values().all(|(ret, _)| *ret > 250.0),
                "an episode ended before the change: {graph:?}"
            );
        }
        // Nothing lost: one diagnostics message per decided step, every state seen once.
        let steps: u64 = want.values().map(|v| v.0 as u64).sum();
        assert_eq!(doc["diagnostics_received"].as_u64().unwrap(), steps);
        assert_eq!(doc["sim"]["steps"].as_u64().unwrap(), steps);
        assert_eq!(
            doc["states_received"].as_u64().unwrap(),
            doc["sim"]["states_published"].as_u64().unwrap()
        );
    }
    assert!(
        plant_scored >= 2,
        "the plant flag was compared in {plant_scored} cases"
    );
    // The reference controller as the policy node's controller: the same returns as offline.
    let (_, doc) = run_node_set(
        11,
        &[
            "--episodes",
            "4",
            "--sigma",
            "0.75",
            "--controller",
            "lqr+kf",
            "--kf-sigma",
            "told",
        ],
        dir.path(),
    );
    let graph = returns_by_seed(&doc);
    let want: BTreeMap<u64, f64> = offline("lqr+kf", 0.75, 4, dir.path())
        .into_iter()
        .map(|(k, v)| (k, v.0))
        .collect();
    assert_eq!(graph, want, "lqr+kf σ=0.75");
    // ... and the LQR on an EKF told the physics and nothing about the noise, with a fault
    // and a longer pole than its model.
    let (_, doc) = run_node_set(
        11,
        &[
            "--episodes",
            "4",
            "--sigma",
            "0.2",
            "--controller",
            "lqr+ekf",
            "--fault",
            "spikes:p=0.05,size=1",
            "--physics",
            "length=0.6",
        ],
        dir.path(),
    );
    let want: BTreeMap<u64, f64> = offline_with(
        "lqr+ekf-auto-told-physics",
        0.2,
        4,
        dir.path(),
        &["--fault", "spikes:p=0.05,size=1", "--physics", "length=0.6"],
    )
    .into_iter()
    .map(|(k, v)| (k, v.0))
    .collect();
    assert_eq!(
        returns_by_seed(&doc),
        want,
        "lqr+ekf-auto-told-physics with a fault and a longer pole"
    );
}

/// Under attack the graph is the offline evaluation too: the injector crafts PGD on the
/// policy's own network (white-box) from its run plan, and every episode's return, flags and
/// estimate steps are `ipiv eval --attack`'s.
#[test]
fn the_attacked_lockstep_graph_reproduces_the_offline_attack() {
    if !in_netns("the_attacked_lockstep_graph_reproduces_the_offline_attack") {
        return;
    }
    lockstep_attack_equals_offline("pgd:eps=0.5,net=ipiv", 29);
}

/// So is the pipeline attack: the injector copies the policy node's pipeline from its part of
/// the run plan and keeps the copy in step with what it sends.
#[test]
fn the_pipeline_attacked_lockstep_graph_reproduces_the_offline_attack() {
    if !in_netns("the_pipeline_attacked_lockstep_graph_reproduces_the_offline_attack") {
        return;
    }
    lockstep_attack_equals_offline("pgd-pipeline:eps=0.5", 77);
}

/// `ipiv run --attack ATTACK` in lockstep on `domain`, 3 episodes, against `ipiv eval
/// --attack ATTACK` on ipiv-estimate-auto: the same return, flags and estimate steps per seed.
fn lockstep_attack_equals_offline(attack: &str, domain: u16) {
    let dir = tempfile::tempdir().unwrap();
    let noisy = concat!(env!("CARGO_MANIFEST_DIR"), "/models/ipiv-noisy");
    let model = ["--ipiv", noisy, "--hold", "10"];
    let args = [
        &["--episodes", "3", "--timeout-s", "120", "--attack", attack][..],
        &model,
    ]
    .concat();
    let (stdout, doc) = run_node_set(domain, &args, dir.path());
    let spec: ipiv::agent::attack::AttackSpec = attack.parse().unwrap();
    assert!(
        stdout.contains(&format!("attack {}", spec.spec())),
        "{stdout}"
    );
    let graph: BTreeMap<u64, (f64, u64, u64)> = doc["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            let n = |k: &str| e[k].as_u64().unwrap();
            (
                n("seed"),
                (
                    e["return"].as_f64().unwrap(),
                    n("flagged_steps"),
                    n("alternative_steps"),
                ),
            )
        })
        .collect();
    let csv = dir.path().join("attack.csv");
    let eval = [
        &["--attack", attack, "--methods", "ipiv-estimate-auto"][..],
        &model,
        &["--seeds", "3"],
    ];
    common::eval_to_csv(&eval.concat(), &csv);
    let offline: BTreeMap<u64, (f64, u64, u64)> =
        common::csv_columns(&csv, &["return", "flagged_steps", "alternative_steps"])
            .into_iter()
            .map(|(seed, f)| {
                (
                    seed,
                    (
                        f[0].parse().unwrap(),
                        f[1].parse().unwrap(),
                        f[2].parse().unwrap(),
                    ),
                )
            })
            .collect();
    assert_eq!(graph.len(), 3);
    assert_eq!(graph, offline, "{attack}");
    // the attack did something: the flags fire on attacked steps
    assert!(
        graph.values().all(|&(_, flagged, _)| flagged > 0),
        "{attack}: {graph:?}"
    );
}

/// The main job as a new user starts it (`cargo run -- run`: σ = 0.1 after 50 clean steps, the
/// default agent and mode): no flag before the noise starts, every episode's noise detected,
/// the same episodes as offline.
#[test]
fn the_main_jobs_default_run_flags_only_after_the_noise_starts() {
    if !in_netns("the_main_jobs_default_run_flags_only_after_the_noise_starts") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (stdout, doc) = run_node_set(16, &[], dir.path());
    let episodes = doc["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), 5, "{stdout}");
    assert_eq!(doc["mode"], "estimate");
    for e in episodes {
        assert_eq!(e["false_alarms"], 0, "a flag before the noise: {e}");
        assert_eq!(e["clean_steps"], 50, "{e}");
        assert!(
            e["detection_delay"].as_u64().is_some(),
            "noise not detected: {e}"
        );
    }
    assert!(
        stdout.contains("false alarms 0 of 50 clean steps, noise detected"),
        "{stdout}"
    );
    let noisy = concat!(env!("CARGO_MANIFEST_DIR"), "/models/ipiv-noisy");
    let want = offline_with(
        "ipiv-estimate-auto",
        0.1,
        5,
        dir.path(),
        &["--ipiv", noisy, "--hold", "10"],
    );
    let graph: BTreeMap<u64, f64> = returns_by_seed(&doc);
    assert_eq!(
        graph,
        want.iter()
            .map(|(&k, v)| (k, v.0))
            .collect::<BTreeMap<_, _>>()
    );
}

/// The `lost` fault on the real-time clock: the injector publishes nothing for a lost step, the
/// policy decides nothing for it, and the simulator holds the last command — and the run goes
/// on to its last episode.
#[test]
fn lost_observations_are_held_through_on_the_real_time_clock() {
    if !in_netns("lost_observations_are_held_through_on_the_real_time_clock") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("run.json");
    let out = std::process::Command::new(common::ipiv())
        .env("ROS_DOMAIN_ID", "18")
        .args(["run", "--episodes", "2", "--clock", "real-time"])
        .args([
            "--period-ms",
            "10",
            "--fault",
            "lost:p=0.25",
            "--mode",
            "estimate",
        ])
        .args(["--no-record", "--json"])
        .arg(&json)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(doc["episodes"].as_array().unwrap().len(), 2, "{stdout}");
    // The monitor knew the lost steps for lost: it finished each episode as it ended, not
    // at the end with steps "without diagnostics".
    assert!(!stderr.contains("without diagnostics"), "{stderr}");
    let steps = doc["sim"]["steps"].as_u64().unwrap();
    let decided = doc["diagnostics_received"].as_u64().unwrap();
    // One diagnostics message per decided step; the lost ones got none, and each was a step
    // the simulator held (a deadline miss; a late command would be one more).
    let lost = steps
        .checked_sub(decided)
        .unwrap_or_else(|| panic!("{decided} diagnostics for {steps} steps: {stdout}"));
    let noisy = steps.saturating_sub(2 * 50);
    assert!(
        (noisy / 8..=noisy / 2).contains(&lost),
        "{lost} of {noisy} steps after the warm-up lost, p = 0.25: {stdout}"
    );
    assert!(
        doc["sim"]["deadline_misses"].as_u64().unwrap() >= lost,
        "{doc}"
    );
}

/// `ipiv run --respawn`: the launcher restarts a policy node killed mid-run, and the run ends
/// with exactly the offline returns.
#[test]
fn ipiv_run_respawns_a_killed_node_and_the_run_resumes_exactly() {
    if !in_netns("ipiv_run_respawns_a_killed_node_and_the_run_resumes_exactly") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("run.json");
    let err_path = dir.path().join("run.err");
    let run = std::process::Command::new(common::ipiv())
        .env("ROS_DOMAIN_ID", "17")
        .args([
            "run",
            "--episodes",
            "30",
            "--sigma",
            "0.1",
            "--mode",
            "none",
        ])
        .args(["--respawn", "2", "--no-record", "--json"])
        .arg(&json)
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(&err_path).unwrap())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    let policy = loop {
        if let Some(p) = common::child_named(run.id(), "policy") {
            break p;
        }
        assert!(Instant::now() < deadline, "no policy node started");
        std::thread::sleep(Duration::from_millis(50));
    };
    std::thread::sleep(Duration::from_millis(1500)); // mid-run
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(policy),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    let status = wait_exit(&mut common::Node::from(run), Duration::from_secs(240));
    let err = std::fs::read_to_string(&err_path).unwrap();
    assert!(status.success(), "{err}");
    assert!(
        err.contains("the policy node exited") && err.contains("restarting it (1 of 2)"),
        "{err}"
    );
    returns_are_the_offline_ones(&json, 30, dir.path());
}

/// The run document at `json` holds the offline evaluation's returns of mode none at σ 0.1
/// on the noise-aware agent (what `ipiv run` loads), seed by seed, for `episodes` episodes.
fn returns_are_the_offline_ones(json: &std::path::Path, episodes: u32, dir: &std::path::Path) {
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
    let noisy = concat!(env!("CARGO_MANIFEST_DIR"), "/models/ipiv-noisy");
    let want: BTreeMap<u64, f64> =
        offline_with("ipiv-none", 0.1, episodes, dir, &["--ipiv", noisy])
            .into_iter()
            .map(|(k, v)| (k, v.0))
            .collect();
    assert_eq!(returns_by_seed(&doc), want);
}

/// A node whose outputs do not meet every reader they wait for within --discovery-timeout-s
/// gives up (exit 75, naming the topic and the count) and `ipiv run` starts it afresh on a new
/// participant, as often as it takes (the mend for a discovery or key exchange that never
/// completes; here a reader that comes late): once the reader is there, the run completes with
/// the offline evaluation's returns, nothing lost.
#[test]
fn a_node_whose_readers_never_match_is_started_afresh_and_the_run_completes() {
    if !in_netns("a_node_whose_readers_never_match_is_started_afresh_and_the_run_completes") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("run.json");
    let err_path = dir.path().join("run.err");
    let run = std::process::Command::new(common::ipiv())
        .env("ROS_DOMAIN_ID", "27")
        .args(["run", "--episodes", "3", "--sigma", "0.1", "--mode", "none"])
        .args(["--extra-readers", "1", "--discovery-timeout-s", "5"])
        .args(["--timeout-s", "150", "--no-record", "--json"])
        .arg(&json)
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(&err_path).unwrap())
        .spawn()
        .unwrap();
    let mut run = common::Node::from(run);
    // No extra reader yet: every node gives up and is started afresh, the simulator twice.
    let deadline = Instant::now() + Duration::from_secs(90);
    let err = |p: &std::path::Path| std::fs::read_to_string(p).unwrap_or_default();
    let twice = "the sim node gave up waiting for its readers (its message above says which); \
                 starting it afresh on a new participant (fresh start 2)";
    while !err(&err_path).contains(twice) {
        assert!(run.try_wait().unwrap().is_none(), "{}", err(&err_path));
        assert!(
            Instant::now() < deadline,
            "no second fresh start: {}",
            err(&err_path)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    // The late reader: a recorder of every topic.
    let bag = dir.path().join("bag");
    let mut late = node(27, &["record", "--out", bag.to_str().unwrap()], None);
    let status = wait_exit(&mut run, Duration::from_secs(150));
    let text = err(&err_path);
    assert!(status.success(), "{text}");
    interrupt(&mut late);
    for (name, topic) in [
        ("sim", "/cartpole/state"),
        ("noise", "/cartpole/observation"),
        ("policy", "/cartpole/command"),
    ] {
        let want = 3; // the monitor, the node downstream (the policy: the simulator) and the extra reader
        assert!(
            text.contains(&format!("the {name} node gave up waiting for its readers")),
            "{name}: {text}"
        );
        let said = format!(" of {want} reader(s) matched after 5 s (discovery stalled");
        assert!(
            text.lines().any(|l| l.contains(topic) && l.contains(&said)),
            "{topic}: {text}"
        );
    }
    returns_are_the_offline_ones(&json, 3, dir.path());
}

#[test]
fn a_killed_node_restarts_and_the_run_resumes_exactly() {
    if !in_netns("a_killed_node_restarts_and_the_run_resumes_exactly") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = 12;
    let summary = dir.path().join("sim.json");
    let thesis = concat!(env!("CARGO_MANIFEST_DIR"), "/models/ipiv");
    let policy_args = ["policy", "--mode", "none", "--ipiv", thesis];
    let noise_args = ["noise", "--sigma", "0.1"];
    let mut policy = node(d, &policy_args, None);
    let mut noise = node(d, &noise_args, None);
    let summary_arg = summary.display().to_string();
    let mut sim = node(
        d,
        &[
            "sim",
            "--episodes",
            "60",
            "--resend-ms",
            "100",
            "--summary",
            &summary_arg,
        ],
        None,
    );
    std::thread::sleep(Duration::from_millis(700));
    policy.kill().unwrap(); // SIGKILL mid-run: no goodbye to the graph
    policy.wait().unwrap();
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        sim.try_wait().unwrap().is_none(),
        "the simulator must hold, not exit"
    );
    let mut policy = node(d, &policy_args, None);
    std::thread::sleep(Duration::from_millis(500));
    noise.kill().unwrap();
    noise.wait().unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let mut noise = node(d, &noise_args, None);
    assert!(wait_exit(&mut sim, Duration::from_secs(300)).success());
    assert!(interrupt(&mut policy).success());
    assert!(interrupt(&mut noise).success());

    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let graph: Vec<f64> = s["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e[1].as_f64().unwrap())
        .collect();
    let want: Vec<f64> = offline("ipiv-none", 0.1, 60, dir.path())
        .values()
        .map(|v| v.0)
        .collect();
    assert_eq!(graph, want);
    // Both outages happened mid-run: the simulator re-sent its state while it held.
    assert!(s["resends"].as_u64().unwrap() >= 2, "{s}");
    // It held only for the outages, never for the 50 s lease a killed reader keeps: the dead
    // peers' unacknowledged samples (more than RustDDS's default send window of 8192 over 60
    // episodes) must not block the writers.
    assert!(s["max_hold_s"].as_f64().unwrap() < 15.0, "{s}");
}

/// Waits for the next message on `sub` that `keep` accepts.
fn next<M: 'static + serde::de::DeserializeOwned>(
    sub: &ros2_client::Subscription<M>,
    keep: impl Fn(&M) -> bool,
) -> M {
    let deadline = Instant::now() + Duration::from_secs(20);
    while Instant::now() < deadline {
        if let Ok(Some((m, _))) = sub.take() {
            if keep(&m) {
                return m;
            }
        } else {
            std::thread::sleep(Duration::from_micros(200));
        }
    }
    panic!("no message within 20 s");
}

#[test]
fn bad_input_on_the_wire_is_rejected_and_every_node_keeps_running() {
    if !in_netns("bad_input_on_the_wire_is_rejected_and_every_node_keeps_running") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = 13;
    let dds = DdsOptions {
        domain_id: d,
        localhost_only: true,
        discovery_timeout_s: None,
    };
    let ctx = dds.context().unwrap();
    let _spinner; // before the node: it drops after it (runtime::spawn_spinner)
    let mut me =
        ipiv::ros::framework::context::node(&ctx, "tester", ros2_client::NodeOptions::new())
            .unwrap();
    let command_pub = runtime::publisher::<Cmd>(&ctx, &mut me, topics::COMMAND).unwrap();
    let state_pub = runtime::publisher::<CartPoleState>(&ctx, &mut me, topics::STATE).unwrap();
    let obs_pub = runtime::publisher::<CartPoleState>(&ctx, &mut me, topics::OBSERVATION).unwrap();
    let state_sub = runtime::subscription::<CartPoleState>(&ctx, &mut me, topics::STATE).unwrap();
    let obs_sub =
        runtime::subscription::<CartPoleState>(&ctx, &mut me, topics::OBSERVATION).unwrap();
    let command_sub = runtime::subscription::<Cmd>(&ctx, &mut me, topics::COMMAND).unwrap();
    let diag_sub =
        runtime::subscription::<Diagnostics>(&ctx, &mut me, topics::DIAGNOSTICS).unwrap();
    _spinner = runtime::spawn_spinner(&mut me).unwrap();
    let (_tx, mut never) = unbounded::<()>();

    // The simulator: bad commands are rejected, stale ones ignored, good ones step it.
    let (sim_log, summary) = (dir.path().join("sim.log"), dir.path().join("sim.json"));
    let summary_arg = summary.display().to_string();
    let mut sim = node(
        d,
        &["sim", "--episodes", "1", "--summary", &summary_arg],
        Some(&sim_log),
    );
    let s0 = next(&state_sub, |s: &CartPoleState| s.step == 0);
    // Two readers: this test's own subscription to the topic and the node's.
    assert!(runtime::wait_for_readers(
        &me,
        &command_pub,
        topics::COMMAND.name,
        2,
        None,
        &mut never
    )
    .unwrap());
    let good = Cmd::new(Header::default(), 0, 0, 1);
    for bad in [
        Cmd {
            action: 2,
            ..good.clone()
        },
        Cmd {
            force: f64::NAN,
            ..good.clone()
        },
        Cmd {
            step: 5,
            ..good.clone()
        },
    ] {
        command_pub.publish(bad).unwrap();
    }
    let mut s = s0;
    let mut driven = 0;
    while !(s.terminated || s.truncated) {
        let a = usize::from(s.theta + 0.5 * s.theta_dot > 0.0);
        if s.step == 1 {
            // A late duplicate answer to step 0: stale, ignored.
            command_pub.publish(good.clone()).unwrap();
        }
        command_pub
            .publish(Cmd::new(Header::default(), s.episode, s.step, a))
            .unwrap();
        driven += 1;
        let want = s.step + 1;
        s = next(&state_sub, move |m: &CartPoleState| m.step == want);
    }
    assert!(wait_exit(&mut sim, Duration::from_secs(20)).success());
    let sum: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    assert_eq!(sum["commands_rejected"], 3, "{sum}");
    assert!(sum["commands_stale"].as_u64().unwrap() >= 1, "{sum}");
    assert_eq!(sum["episodes"][0][1].as_f64().unwrap(), f64::from(driven));
    let log = std::fs::read_to_string(&sim_log).unwrap();
    for needle in ["Command.action", "Command.force", "Command.step 5"] {
        assert!(log.contains(needle), "{needle} not in {log}");
    }
    assert!(!log.contains("panicked"), "{log}");

    // The noise injector drops a non-finite state and goes on.
    let noise_log = dir.path().join("noise.log");
    let mut noise = node(
        d,
        &["noise", "--sigma", "0.1", "--readers", "2"],
        Some(&noise_log),
    );
    // Readers: this test's own observation subscription and the policy below.
    let policy_log = dir.path().join("policy.log");
    let mut policy = node(
        d,
        &[
            "policy",
            "--command-readers",
            "1",
            "--diagnostics-readers",
            "1",
        ],
        Some(&policy_log),
    );
    // Two readers: this test's own subscription to the topic and the node's.
    assert!(
        runtime::wait_for_readers(&me, &state_pub, topics::STATE.name, 2, None, &mut never)
            .unwrap()
    );
    let now = || Header {
        stamp: runtime::stamp(ros2_client::ROSTime::from_nanos(runtime::now_ns())),
        frame_id: String::new(),
    };
    let state = |step: u32, theta: f64| CartPoleState {
        header: now(),
        episode: 7,
        step,
        theta,
        ..CartPoleState::default()
    };
    state_pub.publish(state(0, f64::NAN)).unwrap();
    state_pub.publish(state(0, 0.01)).unwrap();
    let o = next(&obs_sub, |_: &CartPoleState| true);
    assert_eq!((o.episode, o.step, o.theta), (7, 0, 0.01));
    state_pub
        .publish(CartPoleState {
            x: f64::INFINITY,
            ..state(1, 0.0)
        })
        .unwrap();
    state_pub.publish(state(1, 0.02)).unwrap();
    let o = next(&obs_sub, |_: &CartPoleState| true);
    assert_eq!((o.step, o.theta), (1, 0.02));
    // A step no episode reaches, on a new episode: refused at once, and the next valid state
    // is answered within a second (it used to make the node draw noise up to that step: 2³²
    // draws, minutes). Not a latency bound: one round trip on a loaded two-core machine can
    // take a scheduling quantum or several.
    state_pub
        .publish(CartPoleState {
            episode: 8,
            ..state(u32::MAX, 0.0)
        })
        .unwrap();
    let sent = Instant::now();
    state_pub
        .publish(CartPoleState {
            episode: 8,
            ..state(0, 0.03)
        })
        .unwrap();
    let o = next(&obs_sub, |_: &CartPoleState| true);
    assert_eq!((o.episode, o.step, o.theta), (8, 0, 0.03));
    assert!(
        sent.elapsed() < Duration::from_secs(1),
        "answered after {:?}",
        sent.elapsed()
    );

    // The policy acts on a bad observation with the bad parts read as 0 and says so.
    // Two readers: this test's own subscription to the topic and the node's.
    assert!(runtime::wait_for_readers(
        &me,
        &obs_pub,
        topics::OBSERVATION.name,
        2,
        None,
        &mut never
    )
    .unwrap());
    // Sent again every 0.5 s until answered: our writer can count the policy's reader matched
    // a moment before that reader knows our writer, and a volatile reader drops what came
    // before (src/wire/topics.rs). A re-sent observation gets the same command again.
    let bad = CartPoleState {
        header: now(),
        episode: 9,
        step: 3,
        x_dot: f64::NAN,
        ..CartPoleState::default()
    };
    let deadline = Instant::now() + Duration::from_secs(20);
    let c = loop {
        obs_pub.publish(bad.clone()).unwrap();
        let until = Instant::now() + Duration::from_millis(500);
        let mut got = None;
        while got.is_none() && Instant::now() < until {
            match command_sub.take() {
                Ok(Some((c, _))) if c.episode == 9 => got = Some(c),
                Ok(Some(_)) => {}
                _ => std::thread::sleep(Duration::from_micros(200)),
            }
        }
        if let Some(c) = got {
            break c;
        }
        assert!(
            Instant::now() < deadline,
            "no command for episode 9 within 20 s"
        );
    };
    assert_eq!((c.step, c.checked_action().is_ok()), (3, true));
    let diag = next(&diag_sub, |m: &Diagnostics| m.episode == 9);
    assert!(diag.invalid_input && diag.width.len() == 2, "{diag:?}");

    assert!(interrupt(&mut noise).success());
    assert!(interrupt(&mut policy).success());
    let noise_text = std::fs::read_to_string(&noise_log).unwrap();
    for needle in [
        "CartPoleState.theta",
        "CartPoleState.x:",
        "CartPoleState.step: 4294967295",
    ] {
        assert!(noise_text.contains(needle), "{needle} not in {noise_text}");
    }
    let policy_text = std::fs::read_to_string(&policy_log).unwrap();
    assert!(policy_text.contains("CartPoleState.x_dot"), "{policy_text}");
    for t in [&noise_text, &policy_text] {
        assert!(!t.contains("panicked"), "{t}");
    }
}

/// An `ipiv run` that goes on until stopped: real time, no bag.
const ENDLESS_REAL_TIME_RUN: [&str; 6] = [
    "run",
    "--episodes",
    "100000",
    "--no-record",
    "--clock",
    "real-time",
];

/// Ctrl-C on `ipiv run` stops the node set and says so: exit status 130 (as an interrupted shell
/// command), the typed "interrupted" error, no panic.
#[test]
fn an_interrupted_run_exits_130_and_says_interrupted() {
    if !in_netns("an_interrupted_run_exits_130_and_says_interrupted") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("run.log");
    let mut run = node(19, &ENDLESS_REAL_TIME_RUN, Some(&log));
    std::thread::sleep(Duration::from_secs(4));
    let status = interrupt(&mut run);
    let err = std::fs::read_to_string(&log).unwrap();
    assert_eq!(status.code(), Some(130), "{err}");
    assert!(
        err.contains("interrupted (Ctrl-C or SIGTERM)") && !err.contains("panicked"),
        "{err}"
    );
}

/// A launcher killed outright (SIGKILL, no chance to stop anything: an OOM killer, a CI
/// timeout, `kill -9`) leaves nothing running: every process it started gets SIGTERM when it
/// dies (`src/ros/launch/orphans.rs`) and stops. `ipiv run` in its own private namespace and on
/// the network it is in (`--host-network`, here the test's namespace), lockstep and real time,
/// with its recorder and live view, secured (in both), the robot run with its MuJoCo plant (in
/// both), and the shell launcher. Each case is tried
/// `IPIV_ORPHAN_TRIES` times (default 1; the counts were made with 20).
#[test]
fn a_launcher_killed_outright_leaves_no_process_running() {
    if !in_netns("a_launcher_killed_outright_leaves_no_process_running") {
        return;
    }
    let tries: u32 = std::env::var("IPIV_ORPHAN_TRIES")
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or(1);
    let dir = tempfile::tempdir().unwrap();
    let keystore = dir.path().join("keystore");
    let port = common::free_port();
    let view = format!("127.0.0.1:{port}");
    // (a bag directory of its own for each try: BAGS is replaced)
    let record = ["--record", "BAGS"];
    let lockstep = ["run", "--episodes", "100000", "--no-record"];
    let secure = ["--secure", keystore.to_str().unwrap()];
    // (a keystore names its domain: one for the runs on the test's network)
    let keystore_here = dir.path().join("keystore-here");
    let secure_here = ["--secure", keystore_here.to_str().unwrap()];
    let shell = concat!(env!("CARGO_MANIFEST_DIR"), "/launch_scripts/ipiv_nodes.sh");
    let nodes = ["sim", "noise", "policy"];
    // the robot run: the MuJoCo plant (Python, its script its first argument) and two nodes
    let plant = [
        "run",
        "--plant",
        "mujoco",
        "--episodes",
        "100000",
        "--no-record",
    ];
    let plant_script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/launch_scripts/mujoco_plant.py"
    );
    let plant_children = ["noise", "policy", plant_script];
    // (case, launcher command, whether it re-runs itself in a namespace, the children to see)
    let cases: Vec<(&str, Vec<&str>, bool, Vec<&str>)> = vec![
        (
            "private namespace, lockstep",
            lockstep.to_vec(),
            true,
            nodes.to_vec(),
        ),
        (
            "private namespace, real time",
            ENDLESS_REAL_TIME_RUN.to_vec(),
            true,
            nodes.to_vec(),
        ),
        (
            "--host-network, lockstep",
            [&lockstep[..], &["--host-network"]].concat(),
            false,
            nodes.to_vec(),
        ),
        (
            "--host-network, real time, recorder and live view",
            [
                &ENDLESS_REAL_TIME_RUN[..2],
                &[
                    "100000",
                    "--clock",
                    "real-time",
                    "--host-network",
                    "--foxglove",
                    &view,
                ],
                &record[..],
            ]
            .concat(),
            false,
            [&nodes[..], &["record", "view"]].concat(),
        ),
        (
            "private namespace, secured, real time",
            [&ENDLESS_REAL_TIME_RUN[..], &secure[..]].concat(),
            true,
            nodes.to_vec(),
        ),
        (
            "--host-network, secured, lockstep",
            [&lockstep[..], &["--host-network"], &secure_here[..]].concat(),
            false,
            nodes.to_vec(),
        ),
        (
            "--plant mujoco, --host-network",
            [&plant[..], &["--host-network"]].concat(),
            false,
            plant_children.to_vec(),
        ),
        (
            "--plant mujoco, private namespace",
            plant.to_vec(),
            true,
            plant_children.to_vec(),
        ),
        (
            "launch_scripts/ipiv_nodes.sh",
            vec![shell],
            false,
            nodes.to_vec(),
        ),
    ];
    // the launchers' temporary directory, to find what a killed one leaves
    let tmp = dir.path().join("tmp");
    std::fs::create_dir(&tmp).unwrap();
    let mut report = Vec::new();
    for (case, args, nested, children) in &cases {
        let mut slowest = Duration::ZERO;
        for t in 0..tries {
            let bags = dir.path().join(format!("bags-{}-{t}", report.len()));
            let args: Vec<&str> = (args.iter())
                .map(|a| {
                    if *a == "BAGS" {
                        bags.to_str().unwrap()
                    } else {
                        a
                    }
                })
                .collect();
            // (a run in a namespace of its own cannot meet the others)
            let domain = if *nested { 27 } else { 26 };
            let took = kill_launcher_and_watch(case, &args, *nested, children, domain, &tmp);
            slowest = slowest.max(took);
            // Each launcher sweeps the scratch directories of those killed before it
            // (src/commands/scratch.rs): only the last killed one's is left (the shell
            // launcher makes none).
            let left = scratch_dirs(&tmp);
            assert_eq!(left.len(), 1, "{case}: scratch directories left: {left:?}");
        }
        report.push(format!(
            "{case}: {tries} of {tries} left nothing, the slowest gone after {:.2} s",
            slowest.as_secs_f64()
        ));
    }
    // The next run removes the last killed launcher's files and, ending, its own.
    let next = std::process::Command::new(common::ipiv())
        .args(["run", "--episodes", "1", "--no-record", "--host-network"])
        .args(["--timeout-s", "60"])
        .env("ROS_DOMAIN_ID", "26")
        .env("TMPDIR", &tmp)
        .output()
        .unwrap();
    assert!(next.status.success(), "{next:?}");
    let left = scratch_dirs(&tmp);
    assert!(left.is_empty(), "scratch directories left: {left:?}");
    eprintln!("{}", report.join("\n"));
}

/// The launchers' scratch directories in `tmp`.
fn scratch_dirs(tmp: &std::path::Path) -> Vec<std::path::PathBuf> {
    (std::fs::read_dir(tmp).unwrap().flatten())
        .map(|e| e.path())
        .filter(|p| {
            (p.file_name().and_then(|n| n.to_str()))
                .is_some_and(|n| n.starts_with(ipiv::commands::scratch::PREFIX))
        })
        .collect()
}

/// Starts `args` (an `ipiv` command, or a script), waits until `children` run under the
/// launcher (the process itself, or the run it starts inside a namespace when `nested`), kills
/// the process started with SIGKILL and asserts that the launcher and every child are gone
/// within 3 s; how long they took. `tmp`: the launcher's temporary directory.
fn kill_launcher_and_watch(
    case: &str,
    args: &[&str],
    nested: bool,
    children: &[&str],
    domain: u16,
    tmp: &std::path::Path,
) -> Duration {
    let alive = |p: &i32| {
        std::fs::read_to_string(format!("/proc/{p}/stat")).is_ok_and(|s| {
            s.rsplit(')')
                .next()
                .and_then(|r| r.split_whitespace().next())
                != Some("Z")
        })
    };
    let mut cmd = if args[0].ends_with(".sh") {
        let mut c = std::process::Command::new(args[0]);
        c.env("IPIV", common::ipiv());
        c
    } else {
        let mut c = std::process::Command::new(common::ipiv());
        c.args(args);
        c
    };
    cmd.env("ROS_DOMAIN_ID", domain.to_string())
        .env("TMPDIR", tmp)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    if nested {
        cmd.env_remove("IPIV_IN_NETNS");
    }
    let mut run: common::Node = cmd.spawn().unwrap().into();
    // Wait until every child runs (a secured run makes its keystore first).
    let deadline = Instant::now() + Duration::from_secs(60);
    let (launcher, pids) = loop {
        let launcher = if nested {
            common::child_named(run.id(), "run")
        } else {
            Some(run.id() as i32)
        };
        let pids: Vec<i32> = launcher
            .into_iter()
            .flat_map(|l| {
                children
                    .iter()
                    .filter_map(move |n| common::child_named(l as u32, n))
            })
            .collect();
        if let (Some(l), true) = (launcher, pids.len() == children.len()) {
            break (l, pids);
        }
        assert!(
            run.try_wait().unwrap().is_none(),
            "{case}: the launcher exited before its children started"
        );
        assert!(
            Instant::now() < deadline,
            "{case}: the children never started"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    std::thread::sleep(Duration::from_secs(1));
    run.kill().unwrap();
    let _ = run.wait();
    let killed = Instant::now();
    let mut watched = pids.clone();
    watched.push(launcher);
    while watched.iter().any(alive) && killed.elapsed() < Duration::from_secs(3) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let took = killed.elapsed();
    let left: Vec<i32> = watched.iter().filter(|p| alive(p)).copied().collect();
    for p in &left {
        // (not to leave them to the next case)
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(*p),
            nix::sys::signal::Signal::SIGKILL,
        );
    }
    assert!(
        left.is_empty(),
        "{case}: still running 3 s after their launcher was killed: {left:?} of {watched:?} ({children:?} and the launcher)"
    );
    took
}
