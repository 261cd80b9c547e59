//! MCAP bags end to end: a recorded lockstep run replays to the returns `ipiv run` printed with
//! zero re-decided differences, every message decodes the same in two independent Python
//! readers (rosbags, mcap-ros2-support), a recorder killed with SIGKILL leaves a readable
//! prefix, and malformed bags are clear errors — never panics — also under random damage.

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use common::{in_netns, interrupt, ipiv, node, offline_with, run_node_set, wait_exit};
use ipiv::bag::reader::{self, Value};
use proptest::prelude::*;

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/bags/fixtures/lockstep-sigma0.3"
);

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn value_json(v: &Value) -> serde_json::Value {
    serde_json::to_value(v).unwrap()
}

fn fails_naming(args: &[&str], needles: &[&str]) {
    let out = Command::new(ipiv()).args(args).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{args:?} should fail");
    assert!(!err.contains("panicked"), "{err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: {n:?} not in {err}");
    }
}

#[test]
fn a_recorded_run_replays_exactly_and_reads_the_same_in_python() {
    if !in_netns("a_recorded_run_replays_exactly_and_reads_the_same_in_python") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("run");
    let bag_arg = bag.display().to_string();
    let (_, run) = run_node_set(
        21,
        &[
            "--episodes",
            "4",
            "--sigma",
            "0.2",
            "--mode",
            "rolling+backup",
            // a drawn pole: the bag says the plant, and replay scores the plant flag
            "--physics-draw",
            "length=0.3..0.35",
            "--record",
            &bag_arg,
        ],
        dir.path(),
    );

    // Replay from the bag alone: the same returns and flags, the plant flag scored as `ipiv
    // run` scored it (against the plant the simulator's recorded parameters say), and
    // nothing differs on re-decide
    // (the bag records the detector, K, W, w and the hold `ipiv run` used: 10 steps).
    let replay_json = dir.path().join("replay.json");
    let out = Command::new(ipiv())
        .arg("replay")
        .arg(&bag)
        .args(["--redecide", "--json"])
        .arg(&replay_json)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let replay = json(&replay_json);
    let pick = |v: &serde_json::Value| -> Vec<(u64, f64, u64)> {
        v["episodes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| {
                (
                    e["episode"].as_u64().unwrap(),
                    e["return"].as_f64().unwrap(),
                    e["flagged_steps"].as_u64().unwrap(),
                )
            })
            .collect()
    };
    assert_eq!(pick(&replay), pick(&run));
    let plant = |v: &serde_json::Value| -> Vec<serde_json::Value> {
        v["episodes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["plant_flag"].clone())
            .collect()
    };
    assert_eq!(plant(&replay), plant(&run));
    assert!(
        plant(&run)
            .iter()
            .all(|p| p["other_plant_steps"].as_u64() > Some(0)),
        "{:?}",
        plant(&run)
    );
    assert_eq!(
        replay["redecide"]["differences"].as_array().unwrap().len(),
        0
    );
    let steps = run["sim"]["steps"].as_u64().unwrap();
    assert_eq!(replay["redecide"]["decided"].as_u64().unwrap(), steps);

    // No message lost: counts in the bag equal counts published.
    let b = reader::open(&bag).unwrap();
    assert!(b.truncated.is_none());
    assert_eq!(b.profile, "ros2");
    let count = |t: &str| b.topics[t].count;
    let states = run["sim"]["states_published"].as_u64().unwrap();
    assert_eq!(count("/cartpole/state"), states);
    assert_eq!(count("/cartpole/observation"), states);
    assert_eq!(count("/cartpole/command"), steps);
    assert_eq!(count("/ipiv/diagnostics"), steps);
    // And what `ros2 bag record -a` keeps besides: the nodes' health, their logs (each episode's
    // end, logged by the simulator at INFO) and the parameter events (the noise injector's
    // declarations as it started, before the recorder had matched its writer).
    assert!(count("/diagnostics") > 0);
    let decoded: Vec<Value> = b.records.iter().map(|r| r.decode().unwrap()).collect();
    // The sensor monitor rides on every decision: the default agent's shipped thresholds, its
    // normal learnt by reading 40 of each episode (a clean sensor until step 50), and the noise
    // from step 50 on far worse than that normal.
    let shipped = ipiv::experiments::shipped::noise_aware()
        .unwrap()
        .calibration()
        .unwrap()
        .sensor
        .unwrap();
    let diags: Vec<_> = decoded
        .iter()
        .filter_map(|v| match v {
            Value::Diagnostics(d) => Some(d),
            _ => None,
        })
        .collect();
    assert!(diags.iter().all(
        |d| d.sensor_innovation_threshold == shipped.thresholds.innovation
            && d.sensor_cusum_threshold == shipped.thresholds.cusum
    ));
    let learning = diags.iter().filter(|d| d.step < 40);
    assert!(learning.clone().count() > 0 && learning.clone().all(|d| d.sensor_innovation.is_nan()));
    let noisy: Vec<_> = diags.iter().filter(|d| d.step >= 60).collect();
    assert!(!noisy.is_empty() && noisy.iter().all(|d| d.sensor_innovation.is_finite()));
    let flagged = noisy.iter().filter(|d| d.sensor_flagged).count();
    assert!(
        flagged * 10 > noisy.len() * 9,
        "the monitor flagged {flagged} of {} noisy decisions",
        noisy.len()
    );
    assert!(noisy
        .iter()
        .any(|d| d.sensor_fired.iter().any(|p| p == "innovation")));
    let events: Vec<_> = decoded
        .iter()
        .filter_map(|v| match v {
            Value::ParameterEvent(e) => Some(e),
            _ => None,
        })
        .collect();
    assert!(
        events.iter().any(|e| e.node == "/ipiv/noise"
            && e.new_parameters
                .iter()
                .any(|p| p.name == "sigma" && p.value.double_value == 0.2)),
        "{events:?}"
    );
    let logs: Vec<_> = decoded
        .iter()
        .filter_map(|v| match v {
            Value::Log(l) => Some(l),
            _ => None,
        })
        .collect();
    assert!(
        logs.iter()
            .any(|l| l.name == "ipiv.sim" && l.level == 20 && l.msg.starts_with("episode ")),
        "{logs:?}"
    );

    // Two independent readers decode every message to what ours gives.
    let ours: Vec<(String, u64, serde_json::Value)> = b
        .records
        .iter()
        .map(|r| {
            (
                r.topic.clone(),
                r.log_time,
                value_json(&r.decode().unwrap()),
            )
        })
        .collect();
    let python = python();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/read_bag.py");
    // The strictest consumer: rosbag2's own decode rules for its metadata version.
    let (ok, why) = rosbag2_check(&bag);
    assert!(ok, "{why}");
    for (reader_kind, target) in [("rosbags", bag.clone()), ("mcap", b.file.clone())] {
        let out = Command::new(&python)
            .args([script, reader_kind])
            .arg(&target)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{reader_kind}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let mut theirs: Vec<(String, u64, serde_json::Value)> = String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .map(|l| {
                let v: serde_json::Value = serde_json::from_str(l).unwrap();
                (
                    v["topic"].as_str().unwrap().to_string(),
                    v["log_time"].as_u64().unwrap(),
                    v["msg"].clone(),
                )
            })
            .collect();
        let mut mine = ours.clone();
        let key = |x: &(String, u64, serde_json::Value)| (x.1, x.0.clone(), x.2.to_string());
        theirs.sort_by_key(key);
        mine.sort_by_key(key);
        assert_eq!(theirs.len(), mine.len(), "{reader_kind}: message count");
        for (t, m) in theirs.iter().zip(&mine) {
            assert_eq!(t, m, "{reader_kind}");
        }
    }
}

fn python() -> String {
    std::env::var("IPIV_PYTHON").expect(
        "IPIV_PYTHON is unset: run the tests with tests/run, which sets up the Python readers",
    )
}

/// tests/check_rosbag2_metadata.py on a bag directory: (accepted, what it said).
fn rosbag2_check(bag: &Path) -> (bool, String) {
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/check_rosbag2_metadata.py"
    );
    let out = Command::new(python())
        .arg(script)
        .arg(bag)
        .output()
        .unwrap();
    let said =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    (out.status.success(), said)
}

#[test]
fn the_fixture_meets_rosbag2s_metadata_rules_and_the_check_can_refuse() {
    let (ok, why) = rosbag2_check(Path::new(FIXTURE));
    assert!(ok, "{why}");
    assert!(why.contains("metadata v9"), "{why}");

    // The same bag with what we used to write — v9 but the QoS as a YAML string — and with a
    // topic count that does not add up must both be refused, naming the field.
    let dir = tempfile::tempdir().unwrap();
    let copy = |name: &str, edit: &dyn Fn(String) -> String| {
        let bag = dir.path().join(name);
        std::fs::create_dir(&bag).unwrap();
        for e in std::fs::read_dir(FIXTURE).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), bag.join(e.file_name())).unwrap();
        }
        let meta = bag.join("metadata.yaml");
        let text = std::fs::read_to_string(&meta).unwrap();
        std::fs::write(&meta, edit(text)).unwrap();
        bag
    };
    let as_string = copy("as-string", &|text| {
        let qos = ipiv::bag::metadata::offered_qos_profiles("/cartpole/state");
        let lines: Vec<&str> = text.lines().collect();
        let mut out = String::new();
        let mut i = 0;
        while i < lines.len() {
            if lines[i].trim() == "offered_qos_profiles:" {
                let indent = lines[i].len() - lines[i].trim_start().len();
                out += &format!(
                    "{}offered_qos_profiles: {}\n",
                    " ".repeat(indent),
                    serde_json::Value::String(qos.clone())
                );
                i += 1;
                while i < lines.len() && lines[i].len() - lines[i].trim_start().len() > indent {
                    i += 1;
                }
            } else {
                out += lines[i];
                out += "\n";
                i += 1;
            }
        }
        out
    });
    let (ok, why) = rosbag2_check(&as_string);
    assert!(!ok && why.contains("must be a YAML sequence"), "{why}");
    let miscounted = copy("miscounted", &|text| {
        text.replacen("\n  message_count: ", "\n  message_count: 1", 1)
    });
    let (ok, why) = rosbag2_check(&miscounted);
    assert!(!ok && why.contains("message_count"), "{why}");
}

#[test]
fn a_recorder_killed_with_sigkill_leaves_a_readable_prefix() {
    if !in_netns("a_recorder_killed_with_sigkill_leaves_a_readable_prefix") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = 22;
    let bag = dir.path().join("killed");
    let bag_arg = bag.display().to_string();
    let mut rec = node(d, &["record", "--out", &bag_arg], None);
    let mut policy = node(d, &["policy", "--command-readers", "2"], None);
    let mut noise = node(d, &["noise", "--sigma", "0", "--readers", "2"], None);
    let mut sim = node(d, &["sim", "--readers", "2"], None);
    // Killed once more than 1000 states are flushed (the recorder flushes every second), not
    // after a fixed time: a busy machine steps lockstep at a few hundred steps a second.
    let file = bag.join("killed_0.mcap");
    let flushed_states = || {
        std::fs::read(&file)
            .ok()
            .and_then(|bytes| reader::parse(&file, &bytes).ok())
            .map_or(0, |b| {
                b.records
                    .iter()
                    .filter(|r| r.topic == "/cartpole/state")
                    .count()
            })
    };
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    while flushed_states() <= 1000 && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(250));
    }
    let killed_at = ipiv::ros::framework::runtime::now_ns();
    rec.kill().unwrap(); // SIGKILL: no chance to finish the file
    rec.wait().unwrap();
    for c in [&mut sim, &mut noise, &mut policy] {
        assert!(interrupt(c).success());
    }

    let e = reader::open(&bag).unwrap_err().to_string();
    assert!(e.contains("without metadata.yaml"), "{e}");
    let b = reader::open(&file).unwrap();
    assert!(b.truncated.is_some(), "an unfinished file must say so");
    // At least the flushed seconds are there, every message decodes, and the states form an
    // unbroken prefix of the run.
    let states: Vec<(u32, u32)> = b
        .records
        .iter()
        .filter(|r| r.topic == "/cartpole/state")
        .map(|r| match r.decode().unwrap() {
            Value::State(s) => (s.episode, s.step),
            other => panic!("{other:?}"),
        })
        .collect();
    assert!(
        states.len() > 1000,
        "only {} states recovered",
        states.len()
    );
    // What is lost is the last unflushed second (the recorder flushes every second; 2 s of
    // slack for a busy machine's late flush), not more.
    let newest = b.records.iter().map(|r| r.log_time).max().unwrap_or(0);
    let lost_s = (killed_at - newest as i64) as f64 / 1e9;
    assert!(
        lost_s < 3.0,
        "the newest message recovered is {lost_s} s older than the kill"
    );
    for w in states.windows(2) {
        let ok = w[1] == (w[0].0, w[0].1 + 1) || w[1] == (w[0].0 + 1, 0) || w[1] == w[0];
        assert!(ok, "gap between {:?} and {:?}", w[0], w[1]);
    }
    // Our own replay reads it when told to accept a truncated file.
    let out = Command::new(ipiv())
        .arg("replay")
        .arg(&file)
        .arg("--allow-truncated")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let _ = wait_exit(&mut sim, Duration::from_secs(1));
}

#[test]
fn the_fixture_replays_to_the_offline_evaluation() {
    let dir = tempfile::tempdir().unwrap();
    // Recorded by the main job's defaults with --mode none: the noise-aware agent, its
    // calibrated motion detector, flags held 10 steps.
    let extra = ["--ipiv", "models/ipiv-noisy", "--hold", "10"];
    let offline: Vec<(f64, u64)> = offline_with("ipiv-none", 0.3, 3, dir.path(), &extra)
        .into_values()
        .map(|(r, f)| (r, u64::from(f)))
        .collect();
    let rj = dir.path().join("replay.json");
    let out = Command::new(ipiv())
        .args(["replay", FIXTURE, "--redecide", "--json"])
        .arg(&rj)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r = json(&rj);
    let replayed: Vec<(f64, u64)> = r["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            (
                e["return"].as_f64().unwrap(),
                e["flagged_steps"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(replayed, offline);
    assert_eq!(r["redecide"]["differences"].as_array().unwrap().len(), 0);
    // Another mode on the same observations does act differently somewhere.
    let out = Command::new(ipiv())
        .args([
            "replay",
            FIXTURE,
            "--redecide",
            "--mode",
            "rolling",
            "--json",
        ])
        .arg(&rj)
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(!json(&rj)["redecide"]["differences"]
        .as_array()
        .unwrap()
        .is_empty());

    let info = Command::new(ipiv())
        .args(["bag", "info", FIXTURE])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&info.stdout);
    assert!(text.contains("Episodes:          3 (0–2)"), "{text}");
    assert!(
        text.contains("Topic: /ipiv/diagnostics | Type: ipiv_msgs/msg/Diagnostics"),
        "{text}"
    );
}

fn fixture_file() -> std::path::PathBuf {
    let b = reader::open(Path::new(FIXTURE)).unwrap();
    b.file
}

/// An MCAP file with one channel of schema `schema` carrying `payload`.
fn one_message_mcap(path: &Path, schema: &str, payload: &[u8]) {
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .create(std::io::BufWriter::new(
            std::fs::File::create(path).unwrap(),
        ))
        .unwrap();
    let s = w.add_schema(schema, "ros2msg", b"uint8 x\n").unwrap();
    let c = w
        .add_channel(s, "/cartpole/command", "cdr", &BTreeMap::new())
        .unwrap();
    let h = mcap::records::MessageHeader {
        channel_id: c,
        sequence: 1,
        log_time: 5,
        publish_time: 5,
    };
    w.write_to_known_channel(&h, payload).unwrap();
    w.finish().unwrap();
}

#[test]
fn malformed_bags_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).display().to_string();
    let bytes = std::fs::read(fixture_file()).unwrap();

    std::fs::write(p("cut.mcap"), &bytes[..bytes.len() / 2]).unwrap();
    fails_naming(&["replay", &p("cut.mcap")], &["cut.mcap", "truncated"]);
    let out = Command::new(ipiv())
        .args(["replay", &p("cut.mcap"), "--allow-truncated"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    std::fs::write(p("text.mcap"), "this is not a bag\n").unwrap();
    fails_naming(
        &["replay", &p("text.mcap")],
        &["text.mcap", "not an MCAP file"],
    );
    fails_naming(&["bag", "info", &p("text.mcap")], &["not an MCAP file"]);

    std::fs::create_dir(p("nometa")).unwrap();
    std::fs::write(dir.path().join("nometa/nometa_0.mcap"), &bytes).unwrap();
    fails_naming(
        &["replay", &p("nometa")],
        &["nometa", "without metadata.yaml"],
    );

    one_message_mcap(
        &dir.path().join("schema.mcap"),
        "foo_msgs/msg/Bar",
        &[0, 1, 0, 0, 1],
    );
    fails_naming(
        &["replay", &p("schema.mcap")],
        &[
            "schema.mcap",
            "/cartpole/command",
            "unknown schema \"foo_msgs/msg/Bar\"",
        ],
    );

    one_message_mcap(
        &dir.path().join("garbage.mcap"),
        "ipiv_msgs/msg/Command",
        &[0, 1, 0, 0, 7],
    );
    fails_naming(
        &["replay", &p("garbage.mcap")],
        &[
            "message 1 on /cartpole/command",
            "does not decode as ipiv_msgs/msg/Command",
        ],
    );
    fails_naming(&["replay", &p("missing")], &["missing"]);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    /// A damaged file — cut anywhere, or with any byte changed — is read or refused, never a
    /// panic; whatever it yields decodes or fails by name.
    #[test]
    fn the_reader_survives_any_damage(cut in 0.0f64..1.0, flip in 0.0f64..1.0, byte: u8) {
        let mut bytes = std::fs::read(fixture_file()).unwrap();
        let i = ((bytes.len() - 1) as f64 * flip) as usize;
        bytes[i] = byte;
        bytes.truncate(((bytes.len() as f64) * cut) as usize);
        if let Ok(bag) = reader::parse(Path::new("damaged.mcap"), &bytes) {
            for r in &bag.records {
                let _ = r.decode();
            }
        }
    }
}

#[test]
fn play_republishes_every_message_in_order() {
    use ipiv::ros::framework::context::DdsOptions;
    use ipiv::ros::framework::runtime;
    use ipiv::wire::msgs::{CartPoleState, Command as Cmd, Diagnostics};
    use ipiv::wire::topics;
    if !in_netns("play_republishes_every_message_in_order") {
        return;
    }
    let dds = DdsOptions {
        domain_id: 23,
        localhost_only: true,
        discovery_timeout_s: None,
    };
    let ctx = dds.context().unwrap();
    let _spinner; // before the node: it drops after it (runtime::spawn_spinner)
    let mut me =
        ipiv::ros::framework::context::node(&ctx, "listener", ros2_client::NodeOptions::new())
            .unwrap();
    // Volatile readers, as `ros2 topic echo`'s: the player waits for them (--readers 1) before
    // its first message.
    let states = runtime::subscription::<CartPoleState>(&ctx, &mut me, topics::STATE).unwrap();
    let _o = runtime::subscription::<CartPoleState>(&ctx, &mut me, topics::OBSERVATION).unwrap();
    let commands = runtime::subscription::<Cmd>(&ctx, &mut me, topics::COMMAND).unwrap();
    let diags = runtime::subscription::<Diagnostics>(&ctx, &mut me, topics::DIAGNOSTICS).unwrap();
    _spinner = runtime::spawn_spinner(&mut me).unwrap();
    let mut player = node(
        23,
        &["bag", "play", FIXTURE, "--rate", "20", "--readers", "1"],
        None,
    );
    let bag = reader::open(Path::new(FIXTURE)).unwrap();
    let want: Vec<CartPoleState> = bag
        .records
        .iter()
        .filter(|r| r.topic == "/cartpole/state")
        .map(|r| match r.decode().unwrap() {
            Value::State(s) => s,
            other => panic!("{other:?}"),
        })
        .collect();
    let (mut got, mut n_cmd, mut n_diag) = (Vec::new(), 0u64, 0u64);
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    let (want_cmd, want_diag) = (
        bag.topics["/cartpole/command"].count,
        bag.topics["/ipiv/diagnostics"].count,
    );
    // Every topic is drained until all of it came: a reader keeps only its last DEPTH untaken
    // samples, so one left alone while another finishes loses its oldest (seen: 1024 of 1310
    // commands once all states were in and the loop had stopped taking).
    while (got.len(), n_cmd, n_diag) != (want.len(), want_cmd, want_diag)
        && std::time::Instant::now() < deadline
    {
        let mut idle = true;
        while let Ok(Some((s, _))) = states.take() {
            got.push(s);
            idle = false;
        }
        while let Ok(Some(_)) = commands.take() {
            n_cmd += 1;
            idle = false;
        }
        while let Ok(Some(_)) = diags.take() {
            n_diag += 1;
            idle = false;
        }
        if idle {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    assert!(wait_exit(&mut player, Duration::from_secs(30)).success());
    assert_eq!(got, want);
    assert_eq!(n_cmd, bag.topics["/cartpole/command"].count);
    assert_eq!(n_diag, bag.topics["/ipiv/diagnostics"].count);
}
