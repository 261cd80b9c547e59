//! The live view (`ipiv run --foxglove`) through a WebSocket client that shares no code with
//! its server (tungstenite, speaking the Foxglove protocol by hand as the Foxglove app does):
//! the advertised channels and their schemas, live CDR messages that decode to what the node
//! set published, and malformed requests refused with a reason while the view keeps serving.
//! Runs inside a private loopback-only network namespace.

mod common;

use std::collections::BTreeMap;
use std::net::TcpStream;
use std::time::{Duration, Instant};

use common::{in_netns, node, wait_exit};
use ipiv::bag::cdr;
use ipiv::wire::diagnostic_msgs::DiagnosticArray;
use ipiv::wire::msgs::{CartPoleState, Command, Diagnostics};
use serde_json::{json, Value};
use tungstenite::client::IntoClientRequest;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

type Ws = WebSocket<MaybeTlsStream<TcpStream>>;

/// The next text message, parsed (binary frames before it are skipped), within `within`.
fn next_json(ws: &mut Ws, within: Duration) -> Value {
    let deadline = Instant::now() + within;
    while Instant::now() < deadline {
        match ws.read() {
            Ok(Message::Text(t)) => return serde_json::from_str(&t).unwrap(),
            Ok(_) => {}
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(e) => panic!("reading from the live view: {e}"),
        }
    }
    panic!("no text message from the live view within {within:?}");
}

/// The next status message's (level, message), skipping other messages.
fn next_status(ws: &mut Ws) -> (u64, String) {
    loop {
        let m = next_json(ws, Duration::from_secs(10));
        if m["op"] == "status" {
            return (
                m["level"].as_u64().unwrap(),
                m["message"].as_str().unwrap().to_string(),
            );
        }
    }
}

#[test]
fn a_websocket_client_gets_the_channels_live_messages_and_reasons_for_bad_requests() {
    if !in_netns("a_websocket_client_gets_the_channels_live_messages_and_reasons_for_bad_requests")
    {
        return;
    }
    watch_live(41, false);
}

/// As a user runs it: `ipiv run` in a private namespace of its own, the port on the network it
/// was started from, relayed inside to the view.
#[test]
fn the_live_view_of_an_isolated_run_is_reachable_from_outside_its_namespace() {
    if !in_netns("the_live_view_of_an_isolated_run_is_reachable_from_outside_its_namespace") {
        return;
    }
    watch_live(43, true);
}

/// Runs one real-time episode with `--foxglove` and watches it as Foxglove would; `nested`:
/// the run makes its own namespace inside this test's.
fn watch_live(domain: u16, nested: bool) {
    let port = common::free_port();
    let addr = format!("127.0.0.1:{port}");
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("run.log");
    let json_out = dir.path().join("run.json");
    // Real time at 20 ms per step: an episode lasts ~10 s, time to connect and watch.
    let args = [
        "run",
        "--episodes",
        "1",
        "--sigma",
        "0.1",
        "--clock",
        "real-time",
        "--period-ms",
        "20",
        "--no-record",
        "--foxglove",
        &addr,
        "--json",
        json_out.to_str().unwrap(),
    ];
    let mut run: common::Node = if nested {
        std::process::Command::new(common::ipiv())
            .args(args)
            .env_remove("IPIV_IN_NETNS")
            .env("ROS_DOMAIN_ID", domain.to_string())
            .stdin(std::process::Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap()
            .into()
    } else {
        node(domain, &args, Some(&log))
    };
    let log_text = || std::fs::read_to_string(&log).unwrap_or_default();

    let mut request = format!("ws://{addr}").into_client_request().unwrap();
    request
        .headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let deadline = Instant::now() + Duration::from_secs(60);
    let (mut ws, response) = loop {
        match tungstenite::connect(request.clone()) {
            Ok(c) => break c,
            Err(e) if Instant::now() > deadline => {
                panic!("no live view on {addr}: {e}\n{}", log_text())
            }
            Err(_) => std::thread::sleep(Duration::from_millis(100)),
        }
    };
    assert_eq!(
        response.headers()["Sec-WebSocket-Protocol"],
        "foxglove.sdk.v1"
    );
    if let MaybeTlsStream::Plain(s) = ws.get_mut() {
        s.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
    }

    // The server introduces itself, then advertises every channel with its ros2msg schema.
    let mut channels: BTreeMap<String, (u64, Value)> = BTreeMap::new();
    let mut server_name = None;
    while channels.len() < 5 {
        let m = next_json(&mut ws, Duration::from_secs(10));
        match m["op"].as_str() {
            Some("serverInfo") => server_name = m["name"].as_str().map(str::to_string),
            Some("advertise") => {
                for c in m["channels"].as_array().unwrap() {
                    let topic = c["topic"].as_str().unwrap().to_string();
                    channels.insert(topic, (c["id"].as_u64().unwrap(), c.clone()));
                }
            }
            _ => {}
        }
    }
    assert_eq!(server_name.as_deref(), Some("ipiv"));
    for (topic, type_name) in [
        ("/cartpole/state", "ipiv_msgs/msg/CartPoleState"),
        ("/cartpole/observation", "ipiv_msgs/msg/CartPoleState"),
        ("/cartpole/command", "ipiv_msgs/msg/Command"),
        ("/ipiv/diagnostics", "ipiv_msgs/msg/Diagnostics"),
        ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
    ] {
        let (_, c) = channels
            .get(topic)
            .unwrap_or_else(|| panic!("{topic} not advertised: {channels:?}"));
        assert_eq!(c["encoding"], "cdr", "{topic}");
        assert_eq!(c["schemaName"], type_name, "{topic}");
        assert_eq!(c["schemaEncoding"], "ros2msg", "{topic}");
        let schema = c["schema"].as_str().unwrap();
        assert!(
            schema.contains("std_msgs/Header header")
                && schema.contains("\nMSG: builtin_interfaces/Time\n"),
            "{topic}: {schema}"
        );
    }
    assert!(channels["/ipiv/diagnostics"].1["schema"]
        .as_str()
        .unwrap()
        .contains("float64[] width"));

    // Malformed requests: each refused with an error status naming what was wrong.
    ws.send(Message::text("{\"op\": subscribe")).unwrap();
    let (level, why) = next_status(&mut ws);
    assert!(level == 2 && why.contains("Invalid message"), "{why}");
    ws.send(Message::text(
        json!({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": 999_999}]}).to_string(),
    ))
    .unwrap();
    let (level, why) = next_status(&mut ws);
    assert!(level == 2 && why.contains("999999"), "{why}");
    ws.send(Message::binary(vec![0xff, 1, 2])).unwrap();
    let (level, why) = next_status(&mut ws);
    assert!(level == 2 && why.contains("opcode"), "{why}");

    // Then it still serves: subscribe to every channel (subscription id k → topic).
    let topics: Vec<String> = channels.keys().cloned().collect();
    let subscriptions: Vec<Value> = topics
        .iter()
        .enumerate()
        .map(|(k, t)| json!({"id": k, "channelId": channels[t].0}))
        .collect();
    ws.send(Message::text(
        json!({"op": "subscribe", "subscriptions": subscriptions}).to_string(),
    ))
    .unwrap();

    let mut diagnostics: Vec<Diagnostics> = Vec::new();
    let mut states: Vec<CartPoleState> = Vec::new();
    let mut observations = 0;
    let mut commands: BTreeMap<u32, Command> = BTreeMap::new();
    let mut health: Vec<DiagnosticArray> = Vec::new();
    // (log time, the message's own stamp) of every diagnostics frame, in ns.
    let mut stamps: Vec<(u64, i64)> = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(40);
    while (diagnostics.len() < 100 || states.len() < 100 || observations < 100 || health.is_empty())
        && Instant::now() < deadline
    {
        let frame = match ws.read() {
            Ok(Message::Binary(b)) => b,
            Ok(_) => continue,
            Err(tungstenite::Error::Io(_)) => continue,
            Err(e) => panic!("reading from the live view: {e}\n{}", log_text()),
        };
        // messageData: opcode 1, subscription id (u32 LE), log time (u64 LE), payload.
        assert_eq!(frame[0], 1, "binary opcode");
        let sub = u32::from_le_bytes(frame[1..5].try_into().unwrap()) as usize;
        let log_time = u64::from_le_bytes(frame[5..13].try_into().unwrap());
        let payload = &frame[13..];
        match topics[sub].as_str() {
            "/ipiv/diagnostics" => {
                let d: Diagnostics = cdr::decode(payload).unwrap();
                let stamp = i64::from(d.header.stamp.sec) * 1_000_000_000
                    + i64::from(d.header.stamp.nanosec);
                stamps.push((log_time, stamp));
                diagnostics.push(d);
            }
            "/cartpole/command" => {
                let c: Command = cdr::decode(payload).unwrap();
                commands.insert(c.step, c);
            }
            "/cartpole/state" => states.push(cdr::decode(payload).unwrap()),
            "/cartpole/observation" => {
                let _: CartPoleState = cdr::decode(payload).unwrap();
                observations += 1;
            }
            "/diagnostics" => health.push(cdr::decode(payload).unwrap()),
            _ => {}
        }
    }
    assert!(
        diagnostics.len() >= 100 && states.len() >= 100 && observations >= 100,
        "{} diagnostics, {} states, {observations} observations\n{}",
        diagnostics.len(),
        states.len(),
        log_text()
    );
    // What a Foxglove panel plots: per-action widths against a finite AIS, the flag, the
    // filter's estimate and noise estimate, step after step.
    for d in &diagnostics {
        assert_eq!(d.width.len(), 2);
        assert!(d.ais.is_finite() && d.ais > 0.0, "AIS {}", d.ais);
        assert_eq!(d.estimate.len(), 4);
        assert_eq!(d.noise_std.len(), 4);
    }
    assert!(diagnostics.windows(2).all(|w| w[1].step > w[0].step));
    // Each frame is stamped with its sample's publish time: the policy's own stamp, to within
    // the DDS hop (not the time the view received or sent it). The median frame within 50 ms,
    // none earlier than its stamp nor a second after it: a busy machine can preempt the policy
    // between stamping a message and writing it, for a frame or a few.
    let mut lags: Vec<i64> = stamps
        .iter()
        .map(|&(log_time, stamp)| log_time as i64 - stamp)
        .collect();
    lags.sort_unstable();
    assert!(
        lags.iter().all(|l| (-1_000_000..1_000_000_000).contains(l)),
        "lags (ns) {:?} … {:?}",
        lags.first(),
        lags.last()
    );
    let median = lags[lags.len() / 2];
    assert!(median < 50_000_000, "median lag {median} ns");
    // The channels agree with each other as the topics do: the command of every step is the
    // action its diagnostics message says was taken.
    let matched = diagnostics
        .iter()
        .filter_map(|d| commands.get(&d.step).map(|c| (d, c)))
        .inspect(|(d, c)| assert_eq!(d.action, c.action, "step {}", d.step))
        .count();
    assert!(
        matched >= 90,
        "{matched} steps with both a command and diagnostics"
    );
    assert!(states.windows(2).all(|w| w[1].step > w[0].step));
    assert!(
        health
            .iter()
            .flat_map(|a| &a.status)
            .any(|s| s.name.contains("policy")),
        "{health:?}"
    );

    // A view that dies mid-run is reported; the run goes on without it, and nothing holds
    // its port any more: a client is refused, not left waiting.
    let launcher = if nested {
        common::child_named(run.id(), "run")
            .unwrap_or_else(|| panic!("no inner run below {}", run.id())) as u32
    } else {
        run.id()
    };
    let view = common::child_named(launcher, "view")
        .unwrap_or_else(|| panic!("no view child of {launcher}"));
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(view),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let refused = TcpStream::connect(&addr).map(|_| ()).map_err(|e| e.kind());
    assert_eq!(refused, Err(std::io::ErrorKind::ConnectionRefused));
    let status = wait_exit(&mut run, Duration::from_secs(60));
    assert!(status.success(), "{}", log_text());
    assert!(
        log_text().contains("the live view exited (signal: 9"),
        "{}",
        log_text()
    );
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&json_out).unwrap()).unwrap();
    assert_eq!(doc["episodes"].as_array().unwrap().len(), 1);
    assert!(log_text().contains(&format!("live view: Foxglove WebSocket on ws://{addr}")));
}

/// As a user runs it (the run makes its own namespace): a port in use is refused before any
/// node starts, naming the address.
#[test]
fn an_isolated_run_whose_live_view_port_is_taken_is_refused_naming_the_address() {
    if !in_netns("an_isolated_run_whose_live_view_port_is_taken_is_refused_naming_the_address") {
        return;
    }
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let out = std::process::Command::new(common::ipiv())
        .args(["run", "--episodes", "1", "--no-record", "--foxglove", &addr])
        .env_remove("IPIV_IN_NETNS")
        .env("ROS_DOMAIN_ID", "44")
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains(&format!("--foxglove: listening on {addr}")) && !err.contains("panicked"),
        "{err}"
    );
    assert!(!err.contains("node set:"), "nodes started: {err}");
}

/// A live view that cannot listen ends the run at once, naming the address, instead of holding
/// every node waiting for its reader.
#[test]
fn a_live_view_whose_port_is_taken_ends_the_run_naming_the_address() {
    if !in_netns("a_live_view_whose_port_is_taken_ends_the_run_naming_the_address") {
        return;
    }
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("run.log");
    let mut run = node(
        42,
        &["run", "--episodes", "1", "--no-record", "--foxglove", &addr],
        Some(&log),
    );
    let status = wait_exit(&mut run, Duration::from_secs(60));
    let err = std::fs::read_to_string(&log).unwrap();
    assert!(!status.success(), "{err}");
    assert!(
        err.contains(&addr)
            && err.contains("the view node exited early")
            && !err.contains("panicked"),
        "{err}"
    );
}
