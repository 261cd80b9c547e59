//! The recorder node (`ipiv record`): subscribes to every topic of the node set — its data and
//! `/diagnostics`, `/rosout`, `/parameter_events` ([`topics::RECORDED`]), and on a robot run
//! its joint states and effort commands ([`RobotTopics`]) — and writes a
//! rosbag2 bag (see [`BagWriter`]): log time = when the sample arrived, publish time = the
//! writer's source timestamp (the header stamp when DDS gives none). Ctrl-C or SIGTERM
//! finishes the bag; a SIGKILL leaves everything up to the last flush (≤ 1 s old) readable.

use std::path::PathBuf;
use std::pin::pin;
use std::time::Duration;

use futures::StreamExt;
use ros2_client::ROSTime;

use crate::bag::writer::{BagSummary, BagWriter, FLUSH_EVERY};
use crate::error::Result;
use crate::ros::framework::context::{node, DdsOptions};
use crate::ros::framework::runtime;
use crate::ros::tools::tap::{RobotTopics, Tap, Tapped};
use crate::wire::msgs::RosMessage;
use crate::wire::robot_msgs::{Float64MultiArray, JointState};
use crate::wire::topics;

/// The recorder's parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordConfig {
    pub dds: DdsOptions,
    /// The bag directory to create.
    pub out: PathBuf,
    pub zstd: bool,
    /// Stop after this long (None: until stopped).
    pub duration: Option<Duration>,
    /// A robot's topics too (a robot run's: `--robot`).
    #[serde(default)]
    pub robot: RobotTopics,
}

fn ns(t: ROSTime) -> u64 {
    u64::try_from(t.to_nanos()).unwrap_or(0)
}

/// Records until stopped; returns what the bag holds.
pub fn run(cfg: &RecordConfig) -> Result<BagSummary> {
    let stop_rx = runtime::stop_signal()?;
    let mut bag = BagWriter::create(&cfg.out, cfg.zstd)?;
    for t in topics::RECORDED {
        bag.add_topic(t.name, t.type_name)?;
    }
    for name in &cfg.robot.joint_states {
        bag.add_topic(name, <JointState as RosMessage>::TYPE_NAME)?;
    }
    for name in &cfg.robot.commands {
        bag.add_topic(name, <Float64MultiArray as RosMessage>::TYPE_NAME)?;
    }
    let ctx = cfg.dds.context()?;
    // Declared before the node, so the node drops first (which tells its spinner to stop) and
    // the spinner then ends while the participant still runs ([`runtime::spawn_spinner`]).
    let _spinner;
    let mut node = node(&ctx, "recorder", ros2_client::NodeOptions::new())?;
    let tap = Tap::with_robot(&ctx, &mut node, &cfg.robot)?;
    _spinner = runtime::spawn_spinner(&mut node)?;

    enum Event {
        Tapped(Tapped),
        Flush,
        Stop,
    }
    let mut events = pin!(futures::stream::select(
        tap.stream().map(Event::Tapped),
        futures::stream::select(
            runtime::ticker(FLUSH_EVERY).map(|_| Event::Flush),
            stop_rx.map(|_| Event::Stop)
        )
    ));
    let deadline = cfg
        .duration
        .and_then(|d| std::time::Instant::now().checked_add(d));
    let result: Result<()> = futures::executor::block_on(async {
        while let Some(ev) = events.next().await {
            match ev {
                Event::Stop => break,
                Event::Flush => {
                    bag.flush()?;
                    if deadline.is_some_and(|d| std::time::Instant::now() >= d) {
                        break;
                    }
                }
                Event::Tapped(Tapped::Bad { topic, why }) => tracing::warn!("{topic}: {why}"),
                Event::Tapped(Tapped::Sample {
                    topic,
                    cdr,
                    publish_ns,
                }) => {
                    bag.write(topic, ns(node.time_now_not_simulated()), publish_ns, &cdr)?;
                }
            }
        }
        Ok(())
    });
    result?;
    bag.finish()
}
