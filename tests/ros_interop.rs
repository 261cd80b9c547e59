//! Interop with real ROS 2 tooling: rclpy (ROS 2 Jazzy on Fast DDS) and Cyclone DDS, from PyPI
//! wheels (tests/ros-env, which tests/run calls), against our nodes — every message they
//! receive equals what our bag recorded, rclpy closes the loop with our simulator, sets the noise
//! injector's σ through its parameter services and sees our nodes in the ROS graph, and
//! malformed commands from it are rejected while the simulator keeps running, and it reads each
//! node's /diagnostics.
//!
//! Each test runs inside a private loopback-only network namespace on its own ROS_DOMAIN_ID.
//! The peer itself is tests/ros_peer.py.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

mod common;

use common::{finish, in_netns, interrupt, node, peer, run_node_set, wait_exit};
use ipiv::bag::reader;
use ipiv::env::sim::SimCore;
use serde_json::Value as Json;

fn lines(path: &Path) -> Vec<Json> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// The messages of each topic, in the order received.
fn by_topic(ls: &[Json]) -> BTreeMap<String, Vec<Json>> {
    let mut m: BTreeMap<String, Vec<Json>> = BTreeMap::new();
    for l in ls {
        if let Some(t) = l["topic"].as_str() {
            m.entry(t.to_string()).or_default().push(l["msg"].clone());
        }
    }
    m
}

fn last(ls: &[Json]) -> &Json {
    ls.last().expect("the peer wrote nothing")
}

#[test]
fn rclpy_and_cyclone_receive_every_message_our_bag_recorded() {
    if !in_netns("rclpy_and_cyclone_receive_every_message_our_bag_recorded") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = 51;
    let (echo_out, echo_log) = (dir.path().join("echo.jsonl"), dir.path().join("echo.log"));
    let (cyc_out, cyc_log) = (dir.path().join("cyc.jsonl"), dir.path().join("cyc.log"));
    let mut echo = peer(d, "echo", &echo_out, &[], &echo_log);
    let mut cyclone = peer(d, "cyclone", &cyc_out, &[], &cyc_log);
    let bag = dir.path().join("bag");
    let bag_arg = bag.display().to_string();
    // The peers are started first but match late (Fast DDS discovery takes a second or so):
    // every node waits for them, two readers per topic beyond the node set.
    let (_, run) = run_node_set(
        d,
        &[
            "--episodes",
            "2",
            "--sigma",
            "0.2",
            "--mode",
            "rolling+backup",
            // a pole shorter than the training one: the plant flag too has something to say
            "--physics-draw",
            "length=0.3..0.35",
            "--extra-readers",
            "2",
            "--timeout-s",
            "90",
            "--record",
            &bag_arg,
        ],
        dir.path(),
    );
    finish(&mut echo, &echo_log);
    finish(&mut cyclone, &cyc_log);

    let b = reader::open(&bag).unwrap();
    let mut ours: BTreeMap<String, Vec<Json>> = BTreeMap::new();
    // The node set's data topics, which the peers read (the bag also has /diagnostics, /rosout
    // and /parameter_events).
    for r in b
        .records
        .iter()
        .filter(|r| ipiv::wire::topics::ALL.iter().any(|t| t.name == r.topic))
    {
        let v = serde_json::to_value(r.decode().unwrap()).unwrap();
        ours.entry(r.topic.clone()).or_default().push(v);
    }
    let steps = run["sim"]["steps"].as_u64().unwrap() as usize;
    assert_eq!(ours["/ipiv/diagnostics"].len(), steps);
    for (who, out) in [("rclpy", &echo_out), ("cyclone", &cyc_out)] {
        let ls = lines(out);
        assert_eq!(last(&ls)["stopped"], "idle", "{who}");
        let theirs = by_topic(&ls);
        assert_eq!(
            theirs.keys().collect::<Vec<_>>(),
            ours.keys().collect::<Vec<_>>(),
            "{who}"
        );
        for (topic, msgs) in &ours {
            let keys = |v: &[Json]| -> Vec<(u64, u64)> {
                v.iter()
                    .map(|m| (m["episode"].as_u64().unwrap(), m["step"].as_u64().unwrap()))
                    .collect()
            };
            assert_eq!(
                keys(&theirs[topic]),
                keys(msgs),
                "{who} {topic}: (episode, step)s"
            );
            for (i, (a, b)) in theirs[topic].iter().zip(msgs).enumerate() {
                assert_eq!(a, b, "{who} {topic} message {i}: every field as recorded");
            }
        }
        // Both flags reached the peer: the noise flag and the plant flag each raised.
        let diags = &theirs["/ipiv/diagnostics"];
        for flag in ["flagged", "plant_flagged"] {
            assert!(
                diags.iter().any(|m| m[flag] == true),
                "{who}: no {flag} in {} messages",
                diags.len()
            );
        }
        // Nothing published before the peer matched was lost: it saw the very first step.
        let first = &theirs["/ipiv/diagnostics"][0];
        assert_eq!((&first["episode"], &first["step"]), (&0.into(), &0.into()));
    }
}

#[test]
fn rclpy_closes_the_loop_with_our_simulator_and_its_malformed_commands_are_rejected() {
    if !in_netns("rclpy_closes_the_loop_with_our_simulator_and_its_malformed_commands_are_rejected")
    {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = 52;
    let (out, log) = (dir.path().join("drive.jsonl"), dir.path().join("drive.log"));
    let mut driver = peer(d, "drive", &out, &["2", "3"], &log);
    let (sim_log, summary) = (dir.path().join("sim.log"), dir.path().join("sim.json"));
    let summary_arg = summary.display().to_string();
    let mut sim = node(
        d,
        &["sim", "--episodes", "2", "--summary", &summary_arg],
        Some(&sim_log),
    );
    assert!(wait_exit(&mut sim, Duration::from_secs(90)).success());
    finish(&mut driver, &log);

    let ls = lines(&out);
    assert_eq!(last(&ls)["stopped"], "done");
    assert_eq!(last(&ls)["bad_sent_at"], serde_json::json!([3]));
    // The states rclpy received are CartPole-v1 driven by rclpy's actions, exactly.
    let mut core = SimCore::new(0);
    let mut seen = BTreeMap::new();
    for l in &ls {
        if l["topic"] == "/cartpole/state" {
            let m = &l["msg"];
            let key = (m["episode"].as_u64().unwrap(), m["step"].as_u64().unwrap());
            // A re-sent state must be the same state.
            assert_eq!(seen.entry(key).or_insert_with(|| m.clone()), m);
        }
    }
    let mut actions = 0u64;
    let mut returns = Vec::new();
    for l in &ls {
        let Some(a) = l.get("action") else { continue };
        let (ep, st) = (a["episode"].as_u64().unwrap(), a["step"].as_u64().unwrap());
        let now = core.current();
        assert_eq!((u64::from(now.episode), u64::from(now.step)), (ep, st));
        let m = &seen[&(ep, st)];
        let got = ["x", "x_dot", "theta", "theta_dot"].map(|f| m[f].as_f64().unwrap());
        assert_eq!(got, now.state, "state at episode {ep} step {st}");
        core.apply(ep as u32, st as u32, a["action"].as_u64().unwrap() as usize)
            .unwrap();
        actions += 1;
        let after = core.current();
        if after.terminated || after.truncated {
            let m = &seen[&(ep, st + 1)];
            assert_eq!(m["terminated"], after.terminated);
            assert_eq!(m["truncated"], after.truncated);
            returns.push(serde_json::json!([ep, actions as f64]));
            actions = 0;
            core.next_episode();
        }
    }
    let sum: Json = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    assert_eq!(sum["episodes"], Json::from(returns));
    // Action 2, a NaN force and a step no state has reached: each rejected with a log line.
    assert_eq!(sum["commands_rejected"], 3, "{sum}");
    let log = std::fs::read_to_string(&sim_log).unwrap();
    for needle in ["Command.action", "Command.force", "Command.step 10"] {
        assert!(log.contains(needle), "{needle} not in {log}");
    }
    assert!(!log.contains("panicked"), "{log}");
}

/// The policy told nothing about the noise (`--kf-sigma auto`, its default) while an rclpy
/// parameter client steps the injector's σ 0 → 0.4 → 0 in the middle of an episode: its
/// estimate of the noise (`Diagnostics.noise_std`) follows each change within the adaptive
/// window (30 steps; offline, the median is 10 steps up and 28 down), and the episode still
/// scores ≥ 450 — after mistyped `fault` parameters were refused with their reasons.
#[test]
fn told_nothing_the_policy_follows_sigma_stepped_by_rclpy_mid_episode() {
    if !in_netns("told_nothing_the_policy_follows_sigma_stepped_by_rclpy_mid_episode") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = 58;
    let (out, log) = (dir.path().join("step.jsonl"), dir.path().join("step.log"));
    let mut client = peer(d, "sigma-step", &out, &["150", "330"], &log);
    let mut noise = node(d, &["noise", "--sigma", "0", "--readers", "2"], None);
    let mut policy = node(
        d,
        &[
            "policy",
            "--mode",
            "estimate",
            "--hold",
            "10",
            "--diagnostics-readers",
            "1",
        ],
        None,
    );
    // Real time, so that a parameter set by a Python client lands mid-episode. 20 ms a step:
    // at 10 ms a loaded CI machine's p99 command latency (10.3 ms) missed 4 deadlines in 225
    // steps, each a step on which the plant held the previous action while the policy's filter
    // predicted with the one it sent, and the episode ended 75 steps into σ = 0.4.
    let mut sim = node(
        d,
        &[
            "sim",
            "--clock",
            "real-time",
            "--period-ms",
            "20",
            "--episodes",
            "1",
            "--readers",
            "2",
        ],
        None,
    );
    finish(&mut client, &log);
    assert!(wait_exit(&mut sim, Duration::from_secs(40)).success());
    assert!(interrupt(&mut noise).success());
    assert!(interrupt(&mut policy).success());

    let ls = lines(&out);
    let end = last(&ls);
    assert_eq!(end["stopped"], "done", "{end}");
    let sets = end["sets"].as_array().unwrap();
    assert!(sets.iter().all(|s| s["ok"] == true), "{sets:?}");
    // Mistyped faults, set while the episode ran: each refused with its reason.
    let refused = end["refused"].as_array().unwrap();
    let reasons: Vec<&str> = refused
        .iter()
        .map(|r| r["reason"].as_str().unwrap())
        .collect();
    assert!(refused.iter().all(|r| r["ok"] == false), "{refused:?}");
    for (reason, says) in reasons.iter().zip([
        "unknown fault model \"pink\"",
        "p = 2 is a probability, outside [0, 1]",
        "on = -5: a mean duration is at least 1 step",
        "unknown parameter \"gain\" for stuck",
    ]) {
        assert!(reason.contains(says), "{reason:?} should say {says:?}");
    }
    let topics = by_topic(&ls);
    let step = |m: &Json| m["step"].as_u64().unwrap();
    let truth: BTreeMap<u64, f64> = topics["/cartpole/state"]
        .iter()
        .map(|m| (step(m), m["theta"].as_f64().unwrap()))
        .collect();
    // Where the noise really was on: the observations that differ from the state.
    let noisy: Vec<u64> = topics["/cartpole/observation"]
        .iter()
        .filter(|m| {
            truth
                .get(&step(m))
                .is_some_and(|t| *t != m["theta"].as_f64().unwrap())
        })
        .map(step)
        .collect();
    assert!(
        !noisy.is_empty(),
        "no observation was perturbed: σ = 0.4 never took effect"
    );
    let (on, off) = (noisy[0], noisy[noisy.len() - 1] + 1);
    assert!(on >= 150 && off > on + 50, "noise on at {on}, off at {off}");
    let diag: BTreeMap<u64, f64> = topics["/ipiv/diagnostics"]
        .iter()
        .map(|m| (step(m), m["noise_std"][2].as_f64().unwrap()))
        .collect();
    let uniform_std = 0.4 / 3f64.sqrt();
    let rise = diag
        .range(on..off)
        .find(|(_, s)| ipiv::control::kalman::noise_followed(**s, uniform_std))
        .map(|(t, _)| t - on);
    let fall = diag
        .range(off..)
        .find(|(_, s)| ipiv::control::kalman::noise_gone(**s, uniform_std))
        .map(|(t, _)| t - off);
    // The filter doubts its first readings: it starts from a wide noise (the first-reading
    // variance) and forgets it as its window of innovations fills (a reading skipped or missed
    // in the first window delays that, and a filter restart brings the doubt back). After two
    // windows, before the noise, the estimate stays "gone" by the criterion its fall is
    // measured with (below a tenth of the noise to come), not at 0: a real-time deadline miss
    // applies another command than the one the policy's filter assumed, and two in a row lift
    // its θ estimate to ~2e-3 for a window (seen under load).
    let window = ipiv::control::kalman::ADAPTIVE_WINDOW as u64;
    let first = ipiv::control::kalman::FIRST_READING_VARIANCE.sqrt();
    let doubt: Vec<f64> = diag.range(..window).map(|(_, s)| *s).collect();
    assert!(
        doubt.first().is_some_and(|s| (s - first).abs() < 1e-9)
            && doubt.iter().all(|s| *s <= first + 1e-9),
        "the first window's assumed noise (θ std) should start at {first}: {doubt:?}"
    );
    let before: Vec<(&u64, &f64)> = diag
        .range(2 * window..on)
        .filter(|(_, s)| !ipiv::control::kalman::noise_gone(**s, uniform_std))
        .collect();
    assert!(
        before.is_empty(),
        "a noise estimate before any noise, after two windows (step, θ std): {before:?}"
    );
    assert!(
        rise.is_some_and(|r| r <= 30),
        "σ 0 → 0.4 followed after {rise:?} steps"
    );
    assert!(
        fall.is_some_and(|f| f <= 31),
        "σ 0.4 → 0 followed after {fall:?} steps"
    );
    // States 0..=T for an episode of T steps, every one received (reliable, KeepLast(1000)).
    let ret = truth.len() as f64 - 1.0;
    assert_eq!(
        truth.keys().next_back().copied(),
        Some(ret as u64),
        "states were lost"
    );
    let final_state = topics["/cartpole/state"].last().unwrap();
    assert!(final_state["terminated"] == true || final_state["truncated"] == true);
    assert!(ret >= 450.0, "the episode scored {ret}");
    println!("noise on at step {on}, off at {off}; followed within {rise:?} / {fall:?} steps; return {ret}");
}

#[test]
fn rclpy_sets_the_noise_sigma_at_run_time_and_the_observations_follow() {
    if !in_netns("rclpy_sets_the_noise_sigma_at_run_time_and_the_observations_follow") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = 53;
    let (out, log) = (
        dir.path().join("params.jsonl"),
        dir.path().join("params.log"),
    );
    let mut client = peer(d, "params", &out, &[], &log);
    let noise_log = dir.path().join("noise.log");
    let mut noise = node(
        d,
        &["noise", "--sigma", "0", "--warmup", "0", "--readers", "2"],
        Some(&noise_log),
    );
    let mut policy = node(d, &["policy", "--kf-sigma", "0", "--kf-warmup", "0"], None);
    // Paced (a step every 2 ms) so that the Python peer keeps up; runs until stopped.
    let mut sim = node(
        d,
        &[
            "sim",
            "--clock",
            "real-time",
            "--period-ms",
            "2",
            "--readers",
            "2",
        ],
        None,
    );
    finish(&mut client, &log);
    assert!(interrupt(&mut sim).success());
    assert!(interrupt(&mut noise).success());
    assert!(interrupt(&mut policy).success());

    let ls = lines(&out);
    let end = last(&ls);
    let set = end["set"].as_array().unwrap();
    let reasons: Vec<(bool, &str)> = set
        .iter()
        .map(|r| (r["ok"].as_bool().unwrap(), r["reason"].as_str().unwrap()))
        .collect();
    assert!(!reasons[0].0 && reasons[0].1.contains("sigma = -1 is out of range"));
    assert!(!reasons[1].0 && reasons[1].1.contains("sigma = NaN is out of range"));
    assert!(!reasons[2].0 && reasons[2].1.contains("sigma cannot take String"));
    assert!(reasons[3].0, "{reasons:?}");
    // get_parameters reads back what was set (type 3 = double, 4 = string, 2 = integer).
    assert_eq!(
        end["get"],
        serde_json::json!([
            {"type": 3, "double": 0.3, "string": "", "integer": 0},
            {"type": 4, "double": 0.0, "string": "uniform", "integer": 0},
            {"type": 2, "double": 0.0, "string": "", "integer": 0},
        ])
    );
    // The policy's filter σ, set the same way: −1 refused, 0.3 taken and read back.
    let policy_set = end["policy_set"].as_array().unwrap();
    assert_eq!(policy_set[0]["ok"], false);
    assert!(policy_set[0]["reason"]
        .as_str()
        .unwrap()
        .contains("kf_sigma = -1 is out of range"));
    assert_eq!(policy_set[1]["ok"], true, "{policy_set:?}");
    assert_eq!(end["policy_get"], serde_json::json!([0.3]));
    let noise_text = std::fs::read_to_string(&noise_log).unwrap();
    assert!(noise_text.contains("rejected parameter change: sigma = -1"));

    // `ros2 param describe`: every parameter has its description, type, read-only flag and
    // range; a name the node does not have is "unknown parameter".
    let described = &end["described"];
    let noise_d = described["noise"].as_array().unwrap();
    assert_eq!(noise_d[0]["name"], "sigma");
    assert_eq!(noise_d[0]["type"], 3);
    assert_eq!(noise_d[0]["float_range"], serde_json::json!([[0.0, 10.0]]));
    assert!(noise_d[0]["description"]
        .as_str()
        .unwrap()
        .contains("Noise scale"));
    assert_eq!(
        noise_d[2]["integer_range"],
        serde_json::json!([[0, 4294967295u64]])
    );
    assert!(noise_d[3]["constraints"]
        .as_str()
        .unwrap()
        .contains("bursts"));
    assert_eq!(noise_d[4]["description"], "unknown parameter");
    for d in noise_d
        .iter()
        .take(4)
        .chain(described["policy"].as_array().unwrap())
    {
        let text = d["description"].as_str().unwrap();
        assert!(!text.is_empty() && !text.contains("not implemented"), "{d}");
    }
    let policy_d = described["policy"].as_array().unwrap();
    assert_eq!(
        policy_d[2]["read_only"], true,
        "controller: {}",
        policy_d[2]
    );
    assert_eq!(
        policy_d[3]["dynamic_typing"], true,
        "kf_sigma: {}",
        policy_d[3]
    );
    assert!(policy_d[0]["constraints"]
        .as_str()
        .unwrap()
        .contains("rolling+backup"));
    // The simulator's clock, period and seeds are read-only; its plant is settable.
    let sim_d = described["sim"].as_array().unwrap();
    let read_only: Vec<bool> = sim_d.iter().map(|d| d["read_only"] == true).collect();
    assert_eq!(
        read_only,
        [true, true, true, false, false, false],
        "{sim_d:?}"
    );
    // Refused by the descriptor, with the reason; the nodes kept running (the observations
    // below went on).
    let refused: Vec<(&str, bool)> = end["refused"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| (r["reason"].as_str().unwrap(), r["ok"].as_bool().unwrap()))
        .collect();
    assert!(refused.iter().all(|(_, ok)| !ok), "{refused:?}");
    assert!(
        refused[0].0.contains("controller is read-only"),
        "{refused:?}"
    );
    assert!(refused[1].0.contains("clock is read-only"), "{refused:?}");
    assert!(
        refused[2]
            .0
            .contains("warmup = -1 is out of range [0, 4294967295]"),
        "{refused:?}"
    );
    assert!(
        refused[3].0.contains("sigma = 11 is out of range [0, 10]"),
        "{refused:?}"
    );
    // A bad plant or sensor is refused naming the parameter and what is wrong.
    for (i, says) in [
        (4, &["physics_draw", "length", "0.8"][..]),
        (5, &["physics", "masscart"][..]),
        (6, &["plant_change", "step"][..]),
        (7, &["fault", "not a resolution"][..]),
        (8, &["fault", "1 to 10"][..]),
    ] {
        assert!(
            says.iter().all(|s| refused[i].0.contains(s)),
            "{i}: {says:?} in {refused:?}"
        );
    }
    assert_eq!(
        end["listed"],
        serde_json::json!(["baseline_sigma", "fault", "model", "sigma", "warmup"])
    );
    // /parameter_events: each accepted change, once, from the node that took it.
    let events = end["events"].as_array().unwrap();
    let changed = |node: &str, name: &str| -> Vec<f64> {
        events
            .iter()
            .filter(|e| e["node"] == node)
            .flat_map(|e| e["changed"].as_array().unwrap().iter())
            .filter(|c| c["name"] == name)
            .map(|c| c["double"].as_f64().unwrap())
            .collect()
    };
    assert_eq!(changed("/ipiv/noise", "sigma"), [0.3], "{events:?}");
    assert_eq!(changed("/ipiv/policy", "kf_sigma"), [0.3], "{events:?}");

    // Observation − state, step by step: exactly zero until the change took effect, then
    // perturbed at every step and never by more than σ = 0.3.
    let topics = by_topic(&ls);
    let key = |m: &Json| (m["episode"].as_u64().unwrap(), m["step"].as_u64().unwrap());
    let states: BTreeMap<_, _> = topics["/cartpole/state"]
        .iter()
        .map(|m| (key(m), m))
        .collect();
    let fields = ["x", "x_dot", "theta", "theta_dot"];
    // A volatile reader can miss the first samples of a writer that already counts it matched
    // (src/wire/topics.rs): the peer's state reader may start a few states later than its
    // observation reader. From its first state on, every observation must have its state.
    let first_state = *states.keys().next().expect("no state received");
    let deltas: Vec<f64> = topics["/cartpole/observation"]
        .iter()
        .filter(|o| key(o) >= first_state)
        .map(|o| {
            let s = states.get(&key(o)).unwrap_or_else(|| {
                panic!(
                    "observation {:?} without its state (from {first_state:?} on)",
                    key(o)
                )
            });
            fields
                .iter()
                .map(|f| (o[f].as_f64().unwrap() - s[f].as_f64().unwrap()).abs())
                .fold(0.0, f64::max)
        })
        .collect();
    let switch = deltas
        .iter()
        .position(|&d| d > 0.0)
        .expect("σ never took effect");
    assert!(
        switch >= 200,
        "perturbed before σ was set: observation {switch}"
    );
    assert!(
        deltas.len() - switch >= 200,
        "too few observations after the change"
    );
    assert!(deltas[switch..].iter().all(|&d| d > 0.0 && d <= 0.3));
}

#[test]
fn rclpy_sees_our_nodes_and_their_topics_in_the_ros_graph() {
    if !in_netns("rclpy_sees_our_nodes_and_their_topics_in_the_ros_graph") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = 54;
    let mut noise = node(d, &["noise"], None);
    let mut policy = node(d, &["policy"], None);
    // The simulator waits for a second state reader that never comes: the graph stays up.
    let mut sim = node(d, &["sim", "--readers", "2"], None);
    let (out, log) = (dir.path().join("graph.jsonl"), dir.path().join("graph.log"));
    let mut g = peer(d, "graph", &out, &[], &log);
    finish(&mut g, &log);
    for n in [&mut sim, &mut noise, &mut policy] {
        assert!(interrupt(n).success());
    }
    let graph = &lines(&out)[0];
    let nodes: Vec<&str> = graph["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    for n in ["/ipiv/sim", "/ipiv/noise", "/ipiv/policy"] {
        assert!(nodes.contains(&n), "{n} not in {nodes:?}");
    }
    for (topic, ty, publisher, subscriber) in [
        (
            "/cartpole/state",
            "CartPoleState",
            "/ipiv/sim",
            "/ipiv/noise",
        ),
        (
            "/cartpole/observation",
            "CartPoleState",
            "/ipiv/noise",
            "/ipiv/policy",
        ),
        ("/cartpole/command", "Command", "/ipiv/policy", "/ipiv/sim"),
        ("/ipiv/diagnostics", "Diagnostics", "/ipiv/policy", ""),
    ] {
        let ty = format!("ipiv_msgs/msg/{ty}");
        assert_eq!(graph["topics"][topic], serde_json::json!([ty]), "{topic}");
        let e = &graph["endpoints"][topic];
        assert_eq!(
            e["publishers"],
            serde_json::json!([[publisher, ty, "RELIABLE"]]),
            "{topic}"
        );
        let subs: Vec<&Json> = e["subscribers"].as_array().unwrap().iter().collect();
        if subscriber.is_empty() {
            assert!(subs.is_empty(), "{topic}: {subs:?}");
        } else {
            assert_eq!(subs, [&serde_json::json!([subscriber, ty])], "{topic}");
        }
    }
}

/// What a ROS user sends from the command line reaches a command: `ros2 topic pub` leaves the
/// header stamp at 0 (our nodes used to drop it silently as "older than their start"), and a
/// state with a step no episode reaches is refused with a log line while the next valid state
/// is answered within a second (it used to hang the noise injector).
#[test]
fn states_as_the_ros2_cli_sends_them_are_answered_and_a_huge_step_is_refused() {
    if !in_netns("states_as_the_ros2_cli_sends_them_are_answered_and_a_huge_step_is_refused") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = 55;
    let noise_log = dir.path().join("noise.log");
    let mut noise = node(d, &["noise", "--sigma", "0"], Some(&noise_log));
    let mut policy = node(d, &["policy"], None);
    let (out, log) = (dir.path().join("pub.jsonl"), dir.path().join("pub.log"));
    let mut p = peer(d, "cli-pub", &out, &[], &log);
    finish(&mut p, &log);
    for n in [&mut noise, &mut policy] {
        assert!(interrupt(n).success());
    }
    let doc = &lines(&out)[0];
    let results = doc["results"].as_array().unwrap();
    let after = |case: &str| {
        results
            .iter()
            .find(|r| r["case"] == case)
            .and_then(|r| r["answered_after_s"].as_f64())
    };
    assert!(
        after("zero stamp").is_some(),
        "no command for a zero-stamp state: {doc}"
    );
    let huge = after("after a huge step").expect("no command after the huge step");
    // Within a second, not minutes (the 2³² noise draws it once made); a loaded machine's
    // scheduler, not the node, sets the rest of the round trip through rclpy.
    assert!(huge < 1.0, "answered after {huge} s");
    let text = std::fs::read_to_string(&noise_log).unwrap();
    assert!(text.contains("CartPoleState.step: 4294967295"), "{text}");
    assert!(!text.contains("panicked"), "{text}");
}

/// The example messages of `ros_peer.py serialize`, the same values field by field.
#[test]
fn rclpy_reads_each_nodes_diagnostics_at_1_hz_warn_while_flagged_error_on_nan() {
    if !in_netns("rclpy_reads_each_nodes_diagnostics_at_1_hz_warn_while_flagged_error_on_nan") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = 59;
    let (out, log) = (dir.path().join("diag.jsonl"), dir.path().join("diag.log"));
    let mut client = peer(d, "diagnostics", &out, &["10"], &log);
    // Noise σ = 0.3 after the warm-up (flagged: WARN), with dropout bursts (NaN: ERROR).
    let mut noise = node(
        d,
        &[
            "noise",
            "--sigma",
            "0.3",
            "--fault",
            "dropout:p=1,on=5,off=150",
        ],
        None,
    );
    let mut policy = node(d, &["policy", "--mode", "estimate", "--hold", "10"], None);
    // Real time at 10 ms a step, until the peer has 10 statuses of each node (about 10 s once
    // rclpy is up; no node waits for it, and on a loaded machine it comes up late).
    let mut sim = node(
        d,
        &["sim", "--clock", "real-time", "--period-ms", "10"],
        None,
    );
    finish(&mut client, &log);
    assert!(interrupt(&mut sim).success());
    assert!(interrupt(&mut noise).success());
    assert!(interrupt(&mut policy).success());

    let ls = lines(&out);
    assert_eq!(last(&ls)["stopped"], "done", "{}", last(&ls));
    // /rosout, as rqt_console reads it: the policy's warning for the dropout's NaN
    // observations, with rclcpp's logger name for the node, its level and where it was logged.
    let logs: Vec<&Json> = ls.iter().filter_map(|l| l.get("log")).collect();
    assert!(
        logs.iter().any(|l| l["name"] == "ipiv.policy"
            && l["level"] == 30
            && l["msg"]
                .as_str()
                .unwrap()
                .contains("acting on a bad observation, non-finite parts read as 0")
            && l["file"].as_str().unwrap().ends_with("policy_loop.rs")
            && l["line"].as_u64().unwrap() > 0
            && l["stamp"].as_f64().unwrap() > 1e9),
        "no WARN for the NaN observation from ipiv.policy on /rosout: {logs:?}"
    );
    let mut by_name: BTreeMap<&str, Vec<&Json>> = BTreeMap::new();
    for l in ls[..ls.len() - 1].iter().filter(|l| l.get("log").is_none()) {
        by_name
            .entry(l["name"].as_str().unwrap())
            .or_default()
            .push(l);
    }
    let names: Vec<&str> = by_name.keys().copied().collect();
    assert_eq!(
        names,
        [
            "noise: observation noise injector",
            "policy: IPIV-DQN",
            "sim: CartPole simulator"
        ]
    );
    for (name, statuses) in &by_name {
        // About one a second, each naming the hardware, with a level OK, WARN or ERROR.
        assert!(statuses.len() >= 5, "{name}: {} statuses", statuses.len());
        let mut gaps: Vec<f64> = statuses
            .windows(2)
            .map(|w| w[1]["t"].as_f64().unwrap() - w[0]["t"].as_f64().unwrap())
            .collect();
        gaps.sort_by(f64::total_cmp);
        let median = gaps[gaps.len() / 2];
        assert!(
            (0.8..=1.25).contains(&median),
            "{name}: median interval {median} s"
        );
        for s in statuses {
            assert_eq!(s["hardware_id"], "cartpole");
            assert!(s["level"].as_u64().unwrap() <= 2, "{s}");
            assert!(!s["message"].as_str().unwrap().is_empty(), "{s}");
        }
    }
    let levels = |name: &str| -> Vec<(u64, String)> {
        by_name[name]
            .iter()
            .map(|s| {
                (
                    s["level"].as_u64().unwrap(),
                    s["message"].as_str().unwrap().to_string(),
                )
            })
            .collect()
    };
    let policy = levels("policy: IPIV-DQN");
    assert!(
        policy
            .iter()
            .any(|(l, m)| *l == 2 && m.contains("non-finite observations")),
        "no ERROR for the dropout's NaN: {policy:?}"
    );
    assert!(
        policy
            .iter()
            .any(|(l, m)| *l == 1 && m.contains("sensor flagged")),
        "no WARN while the noise was flagged: {policy:?}"
    );
    let p = by_name["policy: IPIV-DQN"].last().unwrap();
    for key in [
        "mode",
        "ais",
        "decisions",
        "flagged fraction",
        "invalid inputs",
        "estimator resets",
    ] {
        assert!(
            p["values"].get(key).is_some(),
            "policy status without {key}: {p}"
        );
    }
    assert_eq!(p["values"]["mode"], "estimate");
    let noise_status = by_name["noise: observation noise injector"].last().unwrap();
    assert_eq!(noise_status["values"]["sigma"], "0.3");
    assert_eq!(noise_status["values"]["fault"], "dropout:on=5,off=150,p=1");
    // While it stepped, the simulator said so — "stepping", or a WARN naming the deadline misses
    // of the period, which a loaded machine (CI's) causes — at its 100 steps a second.
    let stepping: Vec<f64> = by_name["sim: CartPole simulator"]
        .iter()
        .filter(|s| {
            let m = s["message"].as_str().unwrap_or("");
            m == "stepping" || m.contains("deadline misses in the last")
        })
        .map(|s| {
            s["values"]["steps per second"]
                .as_str()
                .unwrap()
                .parse()
                .unwrap()
        })
        .collect();
    assert!(stepping.len() >= 5, "{stepping:?}");
    let mut sorted = stepping.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    assert!(
        (80.0..=120.0).contains(&median),
        "steps per second {stepping:?}"
    );
}

/// `ros2 topic echo --once /ipiv/diagnostics` during a run prints the present: a subscriber
/// made 3 s into a real-time run, with the QoS the CLI picks for it, first receives a sample
/// at least as new as the newest a subscriber that followed the run from its start had seen.
/// With transient-local writers keeping 1000 samples, its first was step 0.
#[test]
fn a_new_subscriber_with_the_ros2_cli_s_qos_gets_the_current_step_not_the_past() {
    if !in_netns("a_new_subscriber_with_the_ros2_cli_s_qos_gets_the_current_step_not_the_past") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = 61;
    let (out, log) = (dir.path().join("once.jsonl"), dir.path().join("once.log"));
    let mut client = peer(d, "echo-once", &out, &["3"], &log);
    let mut noise = node(d, &["noise", "--sigma", "0"], None);
    // The policy waits for the peer's follower, so the run starts when the peer is up.
    let mut policy = node(d, &["policy", "--diagnostics-readers", "1"], None);
    let mut sim = node(
        d,
        &["sim", "--clock", "real-time", "--period-ms", "20"],
        None,
    );
    finish(&mut client, &log);
    for n in [&mut sim, &mut noise, &mut policy] {
        assert!(interrupt(n).success());
    }
    let ls = lines(&out);
    let got = last(&ls);
    assert_eq!(
        (&got["reliability"], &got["durability"]),
        (&"RELIABLE".into(), &"VOLATILE".into()),
        "{got}"
    );
    let key = |v: &Json| -> (u64, u64) {
        let a = v.as_array().unwrap_or_else(|| panic!("{got}"));
        (a[0].as_u64().unwrap(), a[1].as_u64().unwrap())
    };
    let (before, first) = (key(&got["at_subscribe"]), key(&got["first"]));
    let seen = got["seen"].as_u64().unwrap();
    assert!(seen >= 100, "the follower had seen only {seen} samples");
    assert!(
        first >= before,
        "the new subscriber's first sample {first:?} is older than the newest seen before it \
         subscribed, {before:?}"
    );
}

#[test]
fn rclpy_walks_a_managed_node_through_every_lifecycle_transition() {
    if !in_netns("rclpy_walks_a_managed_node_through_every_lifecycle_transition") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = 60;
    let (out, log) = (dir.path().join("lc.jsonl"), dir.path().join("lc.log"));
    let mut client = peer(d, "lifecycle", &out, &[], &log);
    // Only the noise injector is managed; readers: the policy and the peer.
    let mut noise = node(
        d,
        &["noise", "--sigma", "0.1", "--managed", "--readers", "2"],
        None,
    );
    let mut policy = node(d, &["policy"], None);
    let mut sim = node(
        d,
        &["sim", "--clock", "real-time", "--period-ms", "10"],
        None,
    );
    finish(&mut client, &log);
    // Shut down through its lifecycle, the noise injector exited by itself, cleanly.
    assert!(
        wait_exit(&mut noise, Duration::from_secs(10)).success(),
        "the noise node did not stop on shutdown"
    );
    assert!(interrupt(&mut sim).success());
    assert!(interrupt(&mut policy).success());

    let doc = &lines(&out)[0];
    assert_eq!(doc["graph"], 25);
    assert_eq!(
        doc["states"],
        serde_json::json!([
            "activating",
            "active",
            "cleaningup",
            "configuring",
            "deactivating",
            "errorprocessing",
            "finalized",
            "inactive",
            "shuttingdown",
            "unconfigured"
        ])
    );
    let steps = doc["steps"].as_array().unwrap();
    let row = |i: usize| {
        let s = &steps[i];
        (
            s["what"].as_str().unwrap(),
            s["ok"].as_bool(),
            s["state"].as_str().unwrap_or(""),
            s["published"].as_u64().unwrap_or(0),
        )
    };
    // Unconfigured: nothing published; configure or shut down are the choices.
    assert_eq!(row(0), ("start", None, "unconfigured", 0));
    assert_eq!(
        steps[0]["available"],
        serde_json::json!(["configure", "shutdown"])
    );
    // Activating from unconfigured is refused; the node stays where it was.
    assert_eq!(row(1), ("activate", Some(false), "unconfigured", 0));
    assert_eq!(row(2), ("configure", Some(true), "inactive", 0));
    let (what, ok, state, published) = row(3);
    assert_eq!((what, ok, state), ("activate", Some(true), "active"));
    assert!(
        published > 50,
        "active for 1.5 s at 100 Hz: {published} observations"
    );
    assert_eq!(row(4), ("deactivate", Some(true), "inactive", 0));
    assert_eq!(row(5), ("cleanup", Some(true), "unconfigured", 0));
    assert_eq!(steps[6]["ok"], true);
    // Every transition taken is announced: into its transition state, then out of it.
    let events: Vec<(String, String, String)> = doc["events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            (
                e["label"].as_str().unwrap().to_string(),
                e["start"].as_str().unwrap().to_string(),
                e["goal"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    let want: Vec<(String, String, String)> = [
        ("configure", "unconfigured", "configuring"),
        ("transition_success", "configuring", "inactive"),
        ("activate", "inactive", "activating"),
        ("transition_success", "activating", "active"),
        ("deactivate", "active", "deactivating"),
        ("transition_success", "deactivating", "inactive"),
        ("cleanup", "inactive", "cleaningup"),
        ("transition_success", "cleaningup", "unconfigured"),
        ("shutdown", "unconfigured", "shuttingdown"),
        ("transition_success", "shuttingdown", "finalized"),
    ]
    .iter()
    .map(|(a, b, c)| (a.to_string(), b.to_string(), c.to_string()))
    .collect();
    assert_eq!(events, want);
}

fn golden_messages() -> Vec<(&'static str, Vec<u8>)> {
    use ipiv::bag::cdr::encode;
    use ipiv::wire::msgs::{CartPoleState, Command, Diagnostics, Header, Time};
    let header = |sec, nanosec, frame: &str| Header {
        stamp: Time { sec, nanosec },
        frame_id: frame.into(),
    };
    let state = CartPoleState {
        header: header(7, 8, "world"),
        episode: 2,
        step: 499,
        x: 0.5,
        x_dot: -1.25,
        theta: 0.03125,
        theta_dot: -2.0,
        terminated: false,
        truncated: true,
    };
    let command = Command {
        header: header(1, 999_999_999, ""),
        episode: u32::MAX,
        step: 0,
        action: 1,
        force: 10.0,
    };
    let diagnostics = Diagnostics {
        header: header(3, 4, "policy"),
        episode: 1,
        step: 2,
        q: vec![1.5, -2.5],
        lower: vec![0.25, 0.5],
        upper: vec![3.0, 4.0],
        width: vec![2.75, 3.5],
        ais: 1.66,
        detector: "motion".into(),
        statistic: 0.75,
        flagged: true,
        consecutive: 3,
        mode: "estimate".into(),
        backup_after: 3,
        window: 30,
        blend: 0.5,
        hold: 10,
        controller: "ipiv".into(),
        used: "estimate".into(),
        estimate: vec![0.1, -0.2, 0.003, 4.0],
        estimator_reset: false,
        invalid_input: true,
        action: 1,
        noise_std: vec![0.5, 0.25, 0.125, 1e-6],
        skipped: 2,
        plant_flagged: true,
        plant_model: vec![-0.7, 0.98, 22.5, -2.09],
        sensor_innovation: 7.25,
        sensor_innovation_threshold: 6.47,
        sensor_cusum: 1.75,
        sensor_cusum_threshold: 2.16,
        sensor_intervals: 0.5,
        sensor_intervals_threshold: 2.29,
        sensor_fired: vec!["innovation".into(), "intervals".into()],
        sensor_flagged: true,
        sensor_degraded: true,
        plant_left_to_sensor: true,
    };
    let empty = Diagnostics {
        header: header(0, 0, ""),
        ..Diagnostics::default()
    };
    vec![
        ("CartPoleState", encode(&state).unwrap()),
        ("Command", encode(&command).unwrap()),
        ("Diagnostics", encode(&diagnostics).unwrap()),
        ("Diagnostics", encode(&empty).unwrap()),
    ]
}

/// Every one of our message types, including a Diagnostics with strings, sequences and the
/// empty case, against rclpy's own (C) typesupport, an independent serialiser: its bytes
/// decode with our decoder to our message, and ours decode with rclpy to its message. (Bytes
/// are not compared one for one: CDR leaves padding unspecified, and rclpy's holds whatever
/// was in memory, as do the 16 bytes it writes past an all-empty Diagnostics.) No DDS, so no
/// namespace.
#[test]
fn every_message_type_reads_both_ways_with_rclpy_s_serialiser() {
    use ipiv::bag::cdr::{decode, encode};
    use ipiv::wire::msgs::{CartPoleState, Command, Diagnostics};
    let dir = tempfile::tempdir().unwrap();
    let (out, log) = (dir.path().join("cdr.jsonl"), dir.path().join("peer.log"));
    let ours = golden_messages();
    let ours_file = dir.path().join("ours.hex");
    let hex = |b: &[u8]| b.iter().map(|x| format!("{x:02x}")).collect::<String>();
    std::fs::write(
        &ours_file,
        ours.iter().map(|(_, b)| hex(b) + "\n").collect::<String>(),
    )
    .unwrap();
    let mut p = peer(0, "serialize", &out, &[ours_file.to_str().unwrap()], &log);
    finish(&mut p, &log);
    let theirs: Vec<Json> = std::fs::read_to_string(&out)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(theirs.len(), ours.len());
    for (k, ((name, bytes), t)) in ours.iter().zip(&theirs).enumerate() {
        assert_eq!(t["type"], *name, "message {k}");
        assert_eq!(
            t["reads_ours"],
            true,
            "rclpy does not read our {name} ({k}) as its own: {}",
            std::fs::read_to_string(&log).unwrap_or_default()
        );
        let h = t["cdr"].as_str().unwrap();
        let their: Vec<u8> = (0..h.len() / 2)
            .map(|i| u8::from_str_radix(&h[2 * i..2 * i + 2], 16).unwrap())
            .collect();
        // rclpy may write bytes past the message (16 after the all-empty Diagnostics), never
        // fewer than the message needs.
        assert!(
            their.len() >= bytes.len(),
            "{name} ({k}): rclpy's {h} is shorter than ours {}",
            hex(bytes)
        );
        assert_eq!(
            &their[..4],
            &bytes[..4],
            "{name} ({k}): encapsulation header"
        );
        // Decoded and encoded again, rclpy's bytes give ours exactly (ours came straight from
        // the full struct, so a field our decoder dropped or misread would show).
        let again = match *name {
            "CartPoleState" => encode(&decode::<CartPoleState>(&their).unwrap()),
            "Command" => encode(&decode::<Command>(&their).unwrap()),
            _ => encode(&decode::<Diagnostics>(&their).unwrap()),
        }
        .unwrap();
        assert_eq!(
            hex(&again),
            hex(bytes),
            "{name} ({k}): rclpy's bytes decode to another message"
        );
    }
}
