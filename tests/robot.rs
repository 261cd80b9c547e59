//! The robot contract end to end: the policy on `sensor_msgs/JointState` and an effort
//! controller's `std_msgs/Float64MultiArray`, driven by a real ROS 2 peer (rclpy) as a ROS user
//! drives it, bad readings included, and the MuJoCo plant closing the loop through the noise
//! injector and the policy (`ipiv run --plant mujoco`). Each test runs inside a private
//! loopback-only network namespace on its own ROS_DOMAIN_ID; both need the ROS env
//! (`IPIV_ROS_ENV`, set by tests/run).

mod common;

use common::{finish, in_netns, interrupt, ipiv, node, peer};

/// `ipiv run --plant mujoco --host-network ARGS` on ROS domain `domain`: its output, and its
/// stdout and stderr as one text.
fn robot_run<S: AsRef<std::ffi::OsStr>>(
    domain: &str,
    args: impl IntoIterator<Item = S>,
) -> (std::process::Output, String) {
    let out = std::process::Command::new(ipiv())
        .args(["run", "--plant", "mujoco", "--host-network"])
        .args(args)
        .env("ROS_DOMAIN_ID", domain)
        .env("RUST_LOG", "warn,rustdds=error")
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    (out, text)
}

/// [`robot_run`] with `--timeout-s 240 --json` a file in `dir`, which must succeed: the
/// plant's summary, and the run's text.
fn robot_summary(
    domain: &str,
    args: &[&str],
    dir: &std::path::Path,
) -> (serde_json::Value, String) {
    let json = dir.join("run.json");
    let mut all: Vec<&str> = args.to_vec();
    all.extend(["--timeout-s", "240", "--json", json.to_str().unwrap()]);
    let (out, text) = robot_run(domain, all);
    assert!(out.status.success(), "{text}");
    let s = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    (s, text)
}

/// What `ipiv replay BAG --json` scores, segment by segment (its JSON file in `dir`).
fn replayed_segments(bag: &std::path::Path, dir: &std::path::Path) -> Vec<serde_json::Value> {
    let replayed = dir.join("replay.json");
    let r = std::process::Command::new(ipiv())
        .arg("replay")
        .arg(bag)
        .arg("--json")
        .arg(&replayed)
        .output()
        .unwrap();
    assert!(r.status.success(), "{r:?}");
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&replayed).unwrap()).unwrap();
    doc["segments"].as_array().unwrap().clone()
}

fn lines(path: &std::path::Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// What `ros2 topic pub` sends (a zero stamp) gets one effort back, joints in any order too;
/// a reading without the named joints, with arrays of unequal length, with a NaN or an absurd
/// value or a stamp from the far future gets none and is counted, one from before the newest
/// decided is dropped as stale, `~/reset` answers and restarts the controllers, and an effort
/// no controller reads is counted and warned of; the policy keeps running and warns in its
/// log, never panics.
#[test]
fn joint_states_as_a_ros_user_sends_them_get_one_effort_each_and_bad_ones_none() {
    if !in_netns("joint_states_as_a_ros_user_sends_them_get_one_effort_each_and_bad_ones_none") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = 62;
    let policy_log = dir.path().join("policy.log");
    let mut policy = node(
        d,
        &[
            "policy",
            "--robot",
            "--mode",
            "estimate",
            "--command-readers",
            "0",
        ],
        Some(&policy_log),
    );
    let (out, log) = (dir.path().join("pub.jsonl"), dir.path().join("pub.log"));
    let mut p = peer(d, "robot-pub", &out, &[], &log);
    finish(&mut p, &log);
    assert!(
        policy.try_wait().unwrap().is_none(),
        "the policy stopped: {}",
        std::fs::read_to_string(&policy_log).unwrap_or_default()
    );
    assert!(interrupt(&mut policy).success());
    let doc = lines(&out);
    let efforts = |case: &str| -> Vec<Vec<f64>> {
        let l = doc
            .iter()
            .find(|l| l["case"] == case)
            .unwrap_or_else(|| panic!("no {case}"));
        serde_json::from_value(l["efforts"].clone()).unwrap()
    };
    for case in [
        "zero stamp",
        "joints in another order, with a wheel",
        "good again",
    ] {
        let e = efforts(case);
        assert_eq!(e.len(), 1, "{case}: {e:?}");
        assert!(e[0].len() == 1 && e[0][0].abs() == 10.0, "{case}: {e:?}");
    }
    for case in [
        "a joint missing",
        "arrays of unequal length",
        "NaN position",
        "a stamp from the past",
        "absurd values",
        "a stamp from the far future",
    ] {
        assert_eq!(efforts(case), Vec::<Vec<f64>>::new(), "{case}");
    }
    let reset = doc.iter().find(|l| l.get("reset").is_some()).unwrap();
    assert_eq!(reset["reset"]["success"], true, "{reset}");
    assert_eq!(reset["after_reset"].as_array().unwrap().len(), 1, "{reset}");
    let status = &doc
        .iter()
        .find(|l| l.get("policy_status").is_some())
        .unwrap()["policy_status"];
    assert_eq!(status["refused readings"], "5", "{status}");
    assert_eq!(status["dropped stale"], "1", "{status}");
    // power-on, the plant's time going back to 100 s, the reset
    assert_eq!(status["plant resets"], "3", "{status}");
    assert_eq!(status["efforts unheard"], "1", "{status}");
    let text = std::fs::read_to_string(&policy_log).unwrap();
    for said in [
        "no joint \"hinge_1\"",
        "JointState.position",
        "must be finite",
        "ahead of this node's clock",
        "nobody reads /effort_controller/commands",
    ] {
        assert!(text.contains(said), "{said:?} not in the log:\n{text}");
    }
    assert!(!text.contains("panicked"), "{text}");
}

/// dm_control's cart-pole in MuJoCo, through `/joint_states` and the effort controller's
/// commands in sim time, noise from power-on, the filter told nothing: a few episodes at
/// σ = 0.2 stay up, every reading is answered, and the noise flag is up on most decisions; the
/// run's bag meets rosbag2's rules and `ipiv replay` gets the plant's returns back from it.
#[test]
fn the_mujoco_plant_closes_the_loop_through_joint_states_and_effort_commands() {
    if !in_netns("the_mujoco_plant_closes_the_loop_through_joint_states_and_effort_commands") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("bag");
    let (s, text) = robot_summary(
        "63",
        &[
            "--sigma",
            "0.2",
            "--record",
            bag.to_str().unwrap(),
            "--episodes",
            "3",
            "--seed-base",
            "40",
        ],
        dir.path(),
    );
    let returns: Vec<u64> = serde_json::from_value(s["returns"].clone()).unwrap();
    assert_eq!(returns.len(), 3, "{s}");
    let mean = returns.iter().sum::<u64>() as f64 / 3.0;
    assert!(mean >= 490.0, "returns {returns:?}:\n{text}");
    assert_eq!(s["no_answer"], 0, "{s}");
    assert!(
        s["efforts"].as_u64() >= s["steps"].as_u64(),
        "an effort for every reading: {s}"
    );
    let flags = &s["flags"];
    assert!(flags["decisions"].as_u64().unwrap() >= 1490, "{flags}");
    assert!(flags["flagged_fraction"].as_f64().unwrap() > 0.5, "{flags}");
    assert!(text.contains("episode 2 (seed 42): return"), "{text}");
    // the run's bag: rosbag2's rules accept it, and `ipiv replay` scores it from the joint
    // states and the diagnostics: the plant's own returns, and the noise flag on what the
    // noise changed
    let check = std::process::Command::new(std::env::var("IPIV_PYTHON").unwrap())
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/check_rosbag2_metadata.py"
        ))
        .arg(&bag)
        .output()
        .unwrap();
    assert!(check.status.success(), "{check:?}");
    let segments = replayed_segments(&bag, dir.path());
    let scored: Vec<u64> = segments
        .iter()
        .map(|g| g["ret"].as_u64().unwrap())
        .collect();
    assert_eq!(scored, returns, "{segments:?}");
    for g in &segments {
        assert_eq!(
            g["with_truth"], g["decisions"],
            "every decision's truth: {g}"
        );
        assert_eq!(g["clean"], 0, "σ = 0.2 from power-on: {g}");
        assert!(g["theta_error_rms"].as_f64().unwrap() < 0.05, "{g}");
    }
}

/// A continuous run as on a robot: one run of 20 s of sim time, never reset, the cart pushed
/// every 5 s and σ raised by the noise injector's set_parameters (what `ros2 param set` calls)
/// mid-run; it holds, the plant took the pushes and the injector the change, and the account
/// says so, with the θ estimate's recovery after each push.
#[test]
fn a_continuous_run_holds_through_pushes_and_a_sigma_change_at_run_time() {
    if !in_netns("a_continuous_run_holds_through_pushes_and_a_sigma_change_at_run_time") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (s, text) = robot_summary(
        "66",
        &[
            "--no-record",
            "--sigma",
            "0.1",
            "--continuous-s",
            "20",
            "--push-every-s",
            "5",
            "--push-dv",
            "0.6",
            "--set-sigma",
            "10:0.2",
            "--seed-base",
            "130010",
        ],
        dir.path(),
    );
    assert_eq!(
        s["returns"],
        serde_json::json!([1000]),
        "one run of 1000 periods: {s}"
    );
    assert_eq!(
        (s["falls"].as_u64(), s["pushes"].as_u64()),
        (Some(0), Some(3)),
        "{s}"
    );
    assert_eq!(
        s["sigma_changes"],
        serde_json::json!([{"step": 500, "sigma": 0.2, "accepted": true}]),
        "{s}"
    );
    let recovery = s["flags"]["push_recovery"].as_array().unwrap();
    assert_eq!(recovery.len(), 3, "{s}");
    assert!(recovery.iter().all(|p| p["back_after"].is_u64()), "{s}");
    assert!(s["max_abs_x_m"].as_f64().unwrap() < 1.8, "{s}");
    for want in [
        "one continuous run of 20 s",
        "continuous: 20.0 of 20 s, 3 push(es) of 0.6 m/s every 5 s: no fall",
        "σ set to 0.2 at 10.0 s: accepted",
        "after a push the θ estimate's error was back under its level before it within",
    ] {
        assert!(text.contains(want), "{want:?} not in:\n{text}");
    }
    assert!(
        !text.contains("episode 0 (seed"),
        "a continuous run has no episodes:\n{text}"
    );
}

/// The lab's sensor faults on the robot contract: a bias on the pole's angle reaches every
/// reading the policy reads (σ = 0, so the noise changes none), as the bag of the run shows
/// through `ipiv replay` (no decision on a clean reading); a lost reading on the plant's sim
/// clock (which would wait for its answer) is refused by name.
#[test]
fn the_injectors_faults_reach_the_joint_states_the_policy_reads() {
    if !in_netns("the_injectors_faults_reach_the_joint_states_the_policy_reads") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("bag");
    let bag_dir = bag.to_str().unwrap();
    let (out, text) = robot_run(
        "67",
        [
            "--sigma",
            "0",
            "--fault",
            "bias:offset=0.02,dims=theta",
            "--episodes",
            "2",
            "--seed-base",
            "130030",
            "--timeout-s",
            "240",
            "--record",
            bag_dir,
        ],
    );
    assert!(out.status.success(), "{text}");
    let segments = replayed_segments(&bag, dir.path());
    assert!(!segments.is_empty(), "no segment replayed");
    for g in &segments {
        assert!(g["decisions"].as_u64().unwrap() > 0, "{g}");
        assert_eq!(g["with_truth"], g["decisions"], "{g}");
        assert_eq!(g["clean"], 0, "every reading carries the bias: {g}");
    }
    let (lost, said) = robot_run("67", ["--no-record", "--fault", "lost:p=0.1"]);
    assert!(!lost.status.success(), "{said}");
    assert!(
        said.contains("--fault lost") && said.contains("--clock real-time"),
        "{said}"
    );
}

/// `--respawn` on the robot run: the policy killed outright mid-run is started afresh and the
/// plant's episodes all end (in sim time the plant waits for the new policy's answer); without
/// a fresh start left, the run fails naming the node that exited.
#[test]
fn a_policy_killed_mid_run_is_started_afresh_with_respawn_and_named_without() {
    if !in_netns("a_policy_killed_mid_run_is_started_afresh_with_respawn_and_named_without") {
        return;
    }
    for respawn in ["1", "0"] {
        let run = std::process::Command::new(ipiv())
            .args(["run", "--plant", "mujoco", "--host-network", "--no-record"])
            .args([
                "--sigma",
                "0.1",
                "--episodes",
                "20",
                "--seed-base",
                "130040",
            ])
            .args(["--timeout-s", "240", "--respawn", respawn])
            .env("ROS_DOMAIN_ID", "68")
            .env("RUST_LOG", "warn,rustdds=error")
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let started = std::time::Instant::now();
        let policy = loop {
            if let Some(p) = common::child_named(run.id(), "policy") {
                break p;
            }
            assert!(started.elapsed().as_secs() < 60, "no policy started");
            std::thread::sleep(std::time::Duration::from_millis(50));
        };
        // well into the first episodes (the plant waits for the loop to answer first)
        std::thread::sleep(std::time::Duration::from_secs(4));
        nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(policy),
            nix::sys::signal::Signal::SIGKILL,
        )
        .unwrap();
        let out = run.wait_with_output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned()
            + &String::from_utf8_lossy(&out.stderr);
        if respawn == "1" {
            assert!(out.status.success(), "{text}");
            assert!(
                text.contains("the policy exited (signal: 9 (SIGKILL)"),
                "{text}"
            );
            assert!(text.contains("started afresh (1 of --respawn 1)"), "{text}");
            assert!(text.contains("over 20 episode(s)"), "{text}");
        } else {
            assert!(!out.status.success(), "{text}");
            assert!(
                text.contains("the policy exited during the run")
                    && text.contains("--respawn N starts it afresh"),
                "{text}"
            );
        }
    }
}

/// `launch_scripts/ipiv_robot.launch.py`'s processes, as `ros2 launch` would start them (ROS 2's
/// `launch` package is not on PyPI, so `tests/launch_standin.py` stands in for it, running the
/// command lines the file describes): the plant's two episodes are balanced and every reading
/// answered, and the launch ends with the plant.
#[test]
fn the_robot_launch_files_processes_close_the_loop() {
    if !in_netns("the_robot_launch_files_processes_close_the_loop") {
        return;
    }
    let env = std::env::var("IPIV_ROS_ENV").unwrap();
    let root = env!("CARGO_MANIFEST_DIR");
    let out = std::process::Command::new("bash")
        .arg("-c")
        .arg(r#"source "$0" && exec python "$@""#)
        .arg(&env)
        .arg(format!("{root}/tests/launch_standin.py"))
        .arg(format!("{root}/launch_scripts/ipiv_robot.launch.py"))
        .arg(format!("ipiv:={}", ipiv().display()))
        .args(["python:=python", "episodes:=2", "seed_base:=130050"])
        .env("ROS_DOMAIN_ID", "69")
        .env("RUST_LOG", "warn,rustdds=error")
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{text}");
    assert!(
        text.contains("launch_standin: mujoco_plant exited with 0"),
        "{text}"
    );
    let summary: serde_json::Value = text
        .lines()
        .find(|l| l.starts_with("{\"model\""))
        .map(|l| serde_json::from_str(l).unwrap())
        .unwrap_or_else(|| panic!("no plant summary in:\n{text}"));
    assert_eq!(
        (summary["steps"].as_u64(), summary["falls"].as_u64()),
        (Some(1000), Some(0)),
        "{summary}"
    );
    assert_eq!(summary["no_answer"], 0, "{summary}");
}

/// Two robots, two policies side by side, configured as ROS users configure nodes: one by
/// `--ros-args -r __ns:=/robot_1 --params-file`, the other by `-r __ns:=/robot_2 -p force:=7.0
/// -p use_sim_time:=true`;
/// each answers its own robot's joint states on its own commands topic, with its own force,
/// and offers its own `~/reset`; the one run with `use_sim_time` stamps by `/clock`.
#[test]
fn two_policies_in_two_namespaces_drive_their_own_robots() {
    if !in_netns("two_policies_in_two_namespaces_drive_their_own_robots") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = 64;
    let params = dir.path().join("robot_1.yaml");
    std::fs::write(
        &params,
        "/**:\n  ros__parameters:\n    robot: true\n    mode: estimate\n    command_readers: 0\n",
    )
    .unwrap();
    let p1 = params.to_str().unwrap();
    let mut one = node(
        d,
        &[
            "policy",
            "--ros-args",
            "-r",
            "__ns:=/robot_1",
            "--params-file",
            p1,
        ],
        None,
    );
    let mut two = node(
        d,
        &[
            "policy",
            "--robot",
            "--command-readers",
            "0",
            "--ros-args",
            "-r",
            "__ns:=/robot_2",
            "-p",
            "force:=7.0",
            "-p",
            "use_sim_time:=true",
        ],
        None,
    );
    for (ns, force) in [("/robot_1", 10.0), ("/robot_2", 7.0)] {
        let (out, log) = (dir.path().join("ping.jsonl"), dir.path().join("ping.log"));
        let mut p = peer(d, "robot-ping", &out, &[ns], &log);
        finish(&mut p, &log);
        let doc = &lines(&out)[0];
        let efforts: Vec<Vec<f64>> = serde_json::from_value(doc["efforts"].clone()).unwrap();
        assert_eq!(efforts.len(), 4, "{ns}: {doc}");
        assert!(
            efforts.iter().all(|e| e.len() == 1 && e[0].abs() == force),
            "{ns}: {doc}"
        );
        assert_eq!(doc["reset_service"], true, "{ns}: no {ns}/policy/reset");
        // zero-stamp readings are stamped on arrival: from /clock under use_sim_time, from
        // the wall otherwise
        let stamps: Vec<f64> = serde_json::from_value(doc["diagnostics_stamps"].clone()).unwrap();
        assert_eq!(stamps.len(), 4, "{ns}: {doc}");
        let sim = (stamps[..3].iter().enumerate())
            .all(|(k, &s)| (s - 777.0 - 0.02 * k as f64).abs() < 1e-6);
        assert_eq!(sim, ns == "/robot_2", "{ns}: {stamps:?}");
        // /clock went back to 700 s: under use_sim_time the controllers restarted there
        let episodes: Vec<u32> = serde_json::from_value(doc["episodes"].clone()).unwrap();
        if sim {
            assert!((stamps[3] - 700.0).abs() < 1e-6, "{ns}: {stamps:?}");
            assert_eq!(episodes, [0, 0, 0, 1], "{ns}: {doc}");
        } else {
            assert_eq!(episodes, [0; 4], "{ns}: {doc}");
        }
    }
    for n in [&mut one, &mut two] {
        assert!(interrupt(n).success());
    }
}

/// The robot run's live view, as a user opens it (`ipiv run --plant mujoco --foxglove`, the run
/// in its own namespace, the port relayed to this one): Foxglove's protocol advertises the
/// joint states, true and perturbed, and the commands with their ros2msg schemas, and a
/// subscription to `/joint_states` gets live JointState messages in CDR.
#[test]
fn the_robot_runs_live_view_serves_its_joint_states_and_commands() {
    if !in_netns("the_robot_runs_live_view_serves_its_joint_states_and_commands") {
        return;
    }
    use tungstenite::client::IntoClientRequest;
    use tungstenite::stream::MaybeTlsStream;
    use tungstenite::Message;
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("run.log");
    let addr = format!("127.0.0.1:{}", common::free_port());
    let mut run = std::process::Command::new(ipiv())
        .args([
            "run",
            "--plant",
            "mujoco",
            "--clock",
            "real-time",
            "--sigma",
            "0.2",
        ])
        .args([
            "--episodes",
            "2",
            "--seed-base",
            "40",
            "--no-record",
            "--foxglove",
            &addr,
        ])
        .env_remove("IPIV_IN_NETNS")
        .env("ROS_DOMAIN_ID", "65")
        .env("RUST_LOG", "warn,rustdds=error")
        .stdout(std::fs::File::create(dir.path().join("run.out")).unwrap())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let log_text = || std::fs::read_to_string(&log).unwrap_or_default();
    let mut request = format!("ws://{addr}").into_client_request().unwrap();
    request
        .headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(90);
    let mut ws = loop {
        match tungstenite::connect(request.clone()) {
            Ok((ws, _)) => break ws,
            Err(e) if std::time::Instant::now() > deadline => {
                let _ = run.kill();
                panic!("no live view on {addr}: {e}\n{}", log_text())
            }
            Err(_) => std::thread::sleep(std::time::Duration::from_millis(100)),
        }
    };
    if let MaybeTlsStream::Plain(s) = ws.get_mut() {
        s.set_read_timeout(Some(std::time::Duration::from_millis(200)))
            .unwrap();
    }
    let wanted = [
        ("/joint_states", "sensor_msgs/msg/JointState"),
        ("/joint_states/noisy", "sensor_msgs/msg/JointState"),
        (
            "/effort_controller/commands",
            "std_msgs/msg/Float64MultiArray",
        ),
    ];
    let mut channels: std::collections::BTreeMap<String, serde_json::Value> = Default::default();
    let mut joint_states = Vec::new();
    let mut subscribed = false;
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while joint_states.len() < 20 && std::time::Instant::now() < deadline {
        let frame = match ws.read() {
            Ok(Message::Text(t)) => {
                let m: serde_json::Value = serde_json::from_str(&t).unwrap();
                if m["op"] == "advertise" {
                    for c in m["channels"].as_array().unwrap() {
                        channels.insert(c["topic"].as_str().unwrap().into(), c.clone());
                    }
                }
                if !subscribed && channels.contains_key("/joint_states") {
                    let id = channels["/joint_states"]["id"].clone();
                    let sub = serde_json::json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": id}]});
                    ws.send(Message::text(sub.to_string())).unwrap();
                    subscribed = true;
                }
                continue;
            }
            Ok(Message::Binary(b)) => b,
            Ok(_) | Err(tungstenite::Error::Io(_)) => continue,
            Err(e) => panic!("reading from the live view: {e}\n{}", log_text()),
        };
        // messageData: opcode 1, subscription id (u32 LE), log time (u64 LE), payload
        assert_eq!((frame[0], &frame[1..5]), (1, &1u32.to_le_bytes()[..]));
        let m: ipiv::wire::robot_msgs::JointState = ipiv::bag::cdr::decode(&frame[13..]).unwrap();
        joint_states.push(m);
    }
    for (topic, type_name) in wanted {
        let c = channels
            .get(topic)
            .unwrap_or_else(|| panic!("{topic} not advertised: {:?}", channels.keys()));
        assert_eq!(
            (c["schemaName"].as_str(), c["encoding"].as_str()),
            (Some(type_name), Some("cdr"))
        );
        assert!(
            c["schema"].as_str().unwrap().contains("\nMSG: std_msgs/"),
            "{topic}: {c}"
        );
    }
    assert!(
        joint_states.len() >= 20,
        "{} joint states\n{}",
        joint_states.len(),
        log_text()
    );
    let joints = ipiv::wire::robot_msgs::CartPoleJoints {
        cart: "slider".into(),
        pole: "hinge_1".into(),
    };
    assert!(joint_states.iter().all(|m| m.cart_pole(&joints).is_ok()));
    let status = common::wait_exit(&mut run, std::time::Duration::from_secs(120));
    assert!(status.success(), "{}", log_text());
}
