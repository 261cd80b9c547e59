//! The live-view node (`ipiv view`, `ipiv run --foxglove`): serves the node set's topics and
//! `/diagnostics` over the Foxglove WebSocket protocol (the `foxglove` crate's server), each as
//! a channel of CDR messages with its ros2msg schema — the bag's channels, live. Foxglove
//! decodes them itself; `launch_scripts/ipiv.foxglove-layout.json` lays them out.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::pin::pin;
use std::sync::Arc;
use std::time::{Duration, Instant};

use foxglove::{ChannelBuilder, PartialMetadata, RawChannel, Schema, WebSocketServer};
use futures::StreamExt;

use crate::bag::schema;
use crate::error::{Error, Result};
use crate::ros::framework::context::{node, DdsOptions};
use crate::ros::tools::tap::{RobotTopics, Tap, Tapped};
use crate::ros::{framework::runtime, tools::host_port};
use crate::wire::topics;

/// Where the live view listens by default (Foxglove's own default port, on loopback only).
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// The message encoding of every channel (what rosbag2 and ROS 2 write).
pub const MESSAGE_ENCODING: &str = "cdr";

/// The live view's parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewConfig {
    pub dds: DdsOptions,
    /// The address the WebSocket server listens on.
    pub addr: SocketAddr,
    /// Stop after this long (None: until stopped).
    pub duration: Option<Duration>,
    /// A robot's topics too (a robot run's: `--robot`).
    #[serde(default)]
    pub robot: RobotTopics,
}

/// What a live view served.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ViewSummary {
    /// The address it listened on.
    pub addr: SocketAddr,
    /// Samples logged per topic (each reached the clients subscribed to it at that moment;
    /// none, when no client was).
    pub forwarded: BTreeMap<&'static str, u64>,
    /// Samples that could not be read or encoded.
    pub bad: u64,
}

/// Every channel the live view serves: (topic, type name, ros2msg schema text) — the node
/// set's, and `robot`'s.
pub fn served(robot: &RobotTopics) -> Vec<(&'static str, &'static str, String)> {
    use crate::wire::msgs::RosMessage;
    use crate::wire::robot_msgs::{Float64MultiArray, JointState};
    let named = |name: &String, type_name: &'static str| -> (&'static str, &'static str) {
        // named once, as a node names its topics (kept for the process's life)
        (Box::leak(name.clone().into_boxed_str()), type_name)
    };
    let robot_topics = (robot.joint_states.iter())
        .map(|n| named(n, JointState::TYPE_NAME))
        .chain((robot.commands.iter()).map(|n| named(n, Float64MultiArray::TYPE_NAME)));
    topics::RECORDED
        .iter()
        .map(|t| (t.name, t.type_name))
        .chain(robot_topics)
        .map(|(name, type_name)| (name, type_name, schema::of(type_name).unwrap_or_default()))
        .collect()
}

/// Serves until stopped (Ctrl-C, SIGTERM, or `duration`); returns what it forwarded.
pub fn run(cfg: &ViewConfig) -> Result<ViewSummary> {
    let stop_rx = runtime::stop_signal()?;
    let fox = foxglove::Context::new();
    let mut channels: BTreeMap<&'static str, Arc<RawChannel>> = BTreeMap::new();
    for robot_topic in cfg.robot.joint_states.iter().chain(&cfg.robot.commands) {
        topics::check_name(robot_topic)?;
    }
    for (topic, type_name, text) in served(&cfg.robot) {
        let channel = ChannelBuilder::new(topic)
            .message_encoding(MESSAGE_ENCODING)
            .schema(Schema::new(type_name, schema::ENCODING, text.into_bytes()))
            .context(&fox)
            .build_raw()
            .map_err(|e| {
                Error::process(format!("the live view's channel {topic}"), e.to_string())
            })?;
        channels.insert(topic, channel);
    }
    // Inside `ipiv run`'s private namespace the port the user connects to is the host's, bound
    // by the launcher and handed down: serve on loopback here and relay it.
    let host = host_port::inherited()?;
    let (ip, port) = match &host {
        Some(_) => (std::net::Ipv4Addr::LOCALHOST.into(), 0),
        None => (cfg.addr.ip(), cfg.addr.port()),
    };
    let server = WebSocketServer::new()
        .name("ipiv")
        .bind(ip.to_string(), port)
        .context(&fox)
        .start_blocking()
        .map_err(|e| {
            Error::process(
                format!("the live view's WebSocket server on {ip}:{port}"),
                e.to_string(),
            )
        })?;
    let inside = SocketAddr::new(ip, server.port());
    let addr = match host {
        Some(listener) => {
            let outside = listener.local_addr().unwrap_or(cfg.addr);
            host_port::relay(listener, inside)?;
            outside
        }
        None => inside,
    };
    eprintln!(
        "live view: Foxglove WebSocket on ws://{addr} (Foxglove: Open connection → Foxglove \
         WebSocket; layout: launch_scripts/ipiv.foxglove-layout.json)"
    );

    let ctx = cfg.dds.context()?;

    // Declared before the node, so the node drops first (which tells its spinner to stop) and
    // the spinner then ends while the participant still runs ([`runtime::spawn_spinner`]).
    let _spinner;
    let mut node = node(&ctx, "live_view", ros2_client::NodeOptions::new())?;
    let tap = Tap::with_robot(&ctx, &mut node, &cfg.robot)?;
    _spinner = runtime::spawn_spinner(&mut node)?;

    enum Event {
        Tapped(Tapped),
        Tick,
        Stop,
    }
    let mut events = pin!(futures::stream::select(
        tap.stream().map(Event::Tapped),
        futures::stream::select(
            runtime::ticker(Duration::from_millis(200)).map(|_| Event::Tick),
            stop_rx.map(|_| Event::Stop)
        )
    ));
    let deadline = cfg.duration.and_then(|d| Instant::now().checked_add(d));
    let mut summary = ViewSummary {
        addr,
        forwarded: channels.keys().map(|&t| (t, 0)).collect(),
        bad: 0,
    };
    futures::executor::block_on(async {
        while let Some(ev) = events.next().await {
            match ev {
                Event::Stop => break,
                Event::Tick => {
                    if deadline.is_some_and(|d| Instant::now() >= d) {
                        break;
                    }
                }
                Event::Tapped(Tapped::Bad { topic, why }) => {
                    summary.bad += 1;
                    tracing::warn!("{topic}: {why}");
                }
                Event::Tapped(Tapped::Sample {
                    topic,
                    cdr,
                    publish_ns,
                }) => {
                    if let Some(channel) = channels.get(topic) {
                        channel.log_with_meta(
                            &cdr,
                            PartialMetadata {
                                log_time: Some(publish_ns),
                            },
                        );
                        *summary.forwarded.entry(topic).or_default() += 1;
                    }
                }
            }
        }
    });
    // Stop at once: dropping the shutdown handle aborts the clients' tasks (waiting for them
    // could outlast the launcher's grace period).
    drop(server.stop());
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The layout shipped for Foxglove, as a user imports it.
    const LAYOUT: &str = include_str!("../../../launch_scripts/ipiv.foxglove-layout.json");

    /// Every message path in a layout: the strings under `value`, `topicPath` and
    /// `topicToRender`.
    fn paths(v: &serde_json::Value, out: &mut Vec<String>) {
        match v {
            serde_json::Value::Object(m) => {
                for (k, v) in m {
                    match (k.as_str(), v) {
                        ("value" | "topicPath" | "topicToRender", serde_json::Value::String(s)) => {
                            out.push(s.clone())
                        }
                        _ => paths(v, out),
                    }
                }
            }
            serde_json::Value::Array(a) => a.iter().for_each(|v| paths(v, out)),
            _ => {}
        }
    }

    /// The top-level fields of a .msg text: (name, is an array).
    fn fields(msg: &str) -> Vec<(String, bool)> {
        msg.lines()
            .map(|l| l.split('#').next().unwrap_or("").trim())
            .filter(|l| !l.is_empty() && !l.contains('='))
            .filter_map(|l| {
                let mut it = l.split_whitespace();
                let (ty, name) = (it.next()?, it.next()?);
                Some((name.to_string(), ty.ends_with(']')))
            })
            .collect()
    }

    #[test]
    fn every_path_in_the_shipped_layout_is_a_served_field() {
        let layout: serde_json::Value = serde_json::from_str(LAYOUT).unwrap();
        let mut all = Vec::new();
        paths(&layout, &mut all);
        assert!(all.len() >= 10, "{all:?}");
        let served = served(&RobotTopics::default());
        for path in &all {
            let (topic, field) = path.split_once('.').unwrap_or((path, ""));
            let Some((_, _, schema)) = served.iter().find(|(t, _, _)| *t == topic) else {
                panic!("{path}: {topic} is not a channel the live view serves");
            };
            if field.is_empty() {
                continue;
            }
            let top = schema.split("\n=====").next().unwrap_or_default();
            let (name, index) = match field.split_once('[') {
                Some((n, rest)) => (n, Some(rest.trim_end_matches(']'))),
                None => (field, None),
            };
            let fields = fields(top);
            let Some((_, is_array)) = fields.iter().find(|(n, _)| n == name) else {
                panic!("{path}: {topic} has no field {name} ({fields:?})");
            };
            assert_eq!(index.is_some(), *is_array, "{path}: indexing");
            if let Some(i) = index {
                // Per-action arrays hold 2 values, the state-shaped ones 4.
                let len = match name {
                    "q" | "lower" | "upper" | "width" => 2,
                    "estimate" | "noise_std" => 4,
                    other => panic!("{path}: no known length for {other}"),
                };
                assert!(
                    i.parse::<usize>().is_ok_and(|i| i < len),
                    "{path}: index {i}"
                );
            }
        }
        // The panels a user needs are all there: the intervals against the AIS, the flags, the
        // estimate and the nodes' health.
        for needed in [
            "/ipiv/diagnostics.ais",
            "/ipiv/diagnostics.flagged",
            "/ipiv/diagnostics.estimate[2]",
            "/diagnostics",
        ] {
            assert!(all.iter().any(|p| p == needed), "{needed} missing");
        }
    }

    #[test]
    fn every_channel_has_its_full_schema() {
        let served = served(&RobotTopics::default());
        assert_eq!(served.len(), topics::RECORDED.len());
        let robot = RobotTopics {
            joint_states: vec!["/joint_states".into(), "/joint_states/noisy".into()],
            commands: vec!["/effort_controller/commands".into()],
        };
        let with_robot = super::served(&robot);
        assert_eq!(with_robot.len(), topics::RECORDED.len() + 3);
        assert!(with_robot.iter().any(|(t, ty, text)| *t == "/joint_states"
            && *ty == "sensor_msgs/msg/JointState"
            && text.contains("\nMSG: std_msgs/Header\n")));
        for (topic, type_name, text) in &served {
            assert!(
                text.contains("\nMSG: builtin_interfaces/Time\n"),
                "{topic} ({type_name})"
            );
        }
    }
}
