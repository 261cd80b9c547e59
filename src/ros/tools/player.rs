//! The bag player (`ipiv bag play`): republishes a bag's messages on their topics, in log-time
//! order, at the recorded timing scaled by `rate` (or as fast as possible), as `ros2 bag play`
//! does — every recorded topic with its own type and the node set's QoS.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use futures::channel::mpsc::UnboundedReceiver;
use ros2_client::{Node, Publisher};

use crate::bag::reader::{Bag, Value};
use crate::error::{Error, Result};
use crate::ros::framework::context::{node, DdsOptions};
use crate::ros::framework::runtime;
use crate::wire::diagnostic_msgs::DiagnosticArray;
use crate::wire::msgs::{CartPoleState, Command, Diagnostics, RosMessage};
use crate::wire::rcl_interfaces::{Log, ParameterEvent};
use crate::wire::robot_msgs::{Float64MultiArray, JointState};
use crate::wire::topics::{self, Topic};

/// The player's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct PlayConfig {
    pub dds: DdsOptions,
    /// Speed factor on the recorded timing; None: as fast as possible.
    pub rate: Option<f64>,
    /// Matched readers to wait for on each data topic ([`topics::ALL`]) before the first message.
    pub readers: usize,
}

/// The slowest and fastest playback rates: a thousandth of the recorded speed (a minute of
/// recording in 17 hours) to a thousand times it.
pub const MIN_RATE: f64 = 1e-3;
pub const MAX_RATE: f64 = 1e3;

/// Plays `bag`; returns the number of messages published.
pub fn play(bag: &Bag, cfg: &PlayConfig) -> Result<u64> {
    if let Some(r) = cfg.rate {
        if !(MIN_RATE..=MAX_RATE).contains(&r) {
            return Err(Error::invalid(
                "rate",
                format!("{r:?} (must be in [{MIN_RATE}, {MAX_RATE}]; --fast plays without timing)"),
            ));
        }
    }
    let mut order: Vec<usize> = (0..bag.records.len()).collect();
    order.sort_by_key(|&i| bag.records[i].log_time);
    let values: Vec<(&str, Value)> = order
        .iter()
        .map(|&i| Ok((bag.records[i].topic.as_str(), bag.records[i].decode()?)))
        .collect::<Result<_>>()?;
    let mut stop = runtime::stop_signal()?;
    let ctx = cfg.dds.context()?;
    // Declared before the node, so the node drops first (which tells its spinner to stop) and
    // the spinner then ends while the participant still runs ([`runtime::spawn_spinner`]).
    let _spinner;
    let mut n = node(&ctx, "player", ros2_client::NodeOptions::new())?;
    let publishers = Publishers {
        state: runtime::publisher(&ctx, &mut n, topics::STATE)?,
        observation: runtime::publisher(&ctx, &mut n, topics::OBSERVATION)?,
        command: runtime::publisher(&ctx, &mut n, topics::COMMAND)?,
        diagnostics: runtime::publisher(&ctx, &mut n, topics::DIAGNOSTICS)?,
        health: runtime::publisher(&ctx, &mut n, topics::ROS_DIAGNOSTICS)?,
        log: runtime::publisher(&ctx, &mut n, topics::ROSOUT)?,
        parameter_events: runtime::publisher(&ctx, &mut n, topics::PARAMETER_EVENTS)?,
        joint_states: robot_publishers::<JointState>(&ctx, &mut n, bag)?,
        efforts: robot_publishers::<Float64MultiArray>(&ctx, &mut n, bag)?,
    };
    _spinner = runtime::spawn_spinner(&mut n)?;
    // Readers are waited for on the node set's data topics only (a ROS 2 tool that reads the
    // stream has no reader of /rosout or /parameter_events: it writes both), and only on those
    // with a message to play (a bag lists every topic its recorder subscribed to).
    for t in topics::ALL {
        let has_messages = bag.topics.get(t.name).is_some_and(|i| i.count > 0);
        if has_messages && !publishers.wait(&n, t.name, cfg.readers, &mut stop)? {
            return Ok(0);
        }
    }
    let first = bag
        .records
        .get(*order.first().unwrap_or(&0))
        .map_or(0, |r| r.log_time);
    let started = Instant::now();
    let mut published = 0u64;
    for (k, (topic, v)) in values.into_iter().enumerate() {
        if let Ok(()) = stop.try_recv() {
            break;
        }
        if let Some(rate) = cfg.rate {
            let offset = bag.records[order[k]].log_time.saturating_sub(first);
            let due = started + Duration::from_secs_f64(offset as f64 / 1e9 / rate);
            if let Some(d) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
        }
        let r = publishers.publish(topic, v);
        match r {
            Ok(()) => published += 1,
            Err(e) => tracing::error!("publishing on {topic}: {e}"),
        }
    }
    // Let reliable delivery finish before the participant goes away.
    std::thread::sleep(Duration::from_millis(300));
    Ok(published)
}

/// A publisher on each recorded topic.
struct Publishers {
    state: Publisher<CartPoleState>,
    observation: Publisher<CartPoleState>,
    command: Publisher<Command>,
    diagnostics: Publisher<Diagnostics>,
    health: Publisher<DiagnosticArray>,
    log: Publisher<Log>,
    parameter_events: Publisher<ParameterEvent>,
    /// A robot run's joint states and effort commands, by the names the bag has.
    joint_states: HashMap<String, Publisher<JointState>>,
    efforts: HashMap<String, Publisher<Float64MultiArray>>,
}

/// A publisher of `M` on each of `bag`'s topics of that type (the robot contract's, whose
/// names are the user's).
fn robot_publishers<M: RosMessage + serde::Serialize>(
    ctx: &ros2_client::Context,
    n: &mut Node,
    bag: &Bag,
) -> Result<HashMap<String, Publisher<M>>> {
    let mut out = HashMap::new();
    for (name, info) in &bag.topics {
        if info.type_name == M::TYPE_NAME {
            let t = Topic::<M>::named(name)?;
            out.insert(name.clone(), runtime::publisher(ctx, n, t)?);
        }
    }
    Ok(out)
}

impl Publishers {
    /// Waits for `readers` matched readers on `topic`, one of [`topics::ALL`] (Ok(false): a
    /// stop came first).
    fn wait(
        &self,
        n: &Node,
        topic: &str,
        readers: usize,
        stop: &mut UnboundedReceiver<()>,
    ) -> Result<bool> {
        let t = topic;
        match topic {
            _ if t == topics::STATE.name => {
                runtime::wait_for_readers(n, &self.state, t, readers, None, stop)
            }
            _ if t == topics::OBSERVATION.name => {
                runtime::wait_for_readers(n, &self.observation, t, readers, None, stop)
            }
            _ if t == topics::COMMAND.name => {
                runtime::wait_for_readers(n, &self.command, t, readers, None, stop)
            }
            _ => runtime::wait_for_readers(n, &self.diagnostics, t, readers, None, stop),
        }
    }

    /// Publishes `v` on `topic` (a state on the state or the observation topic, by name).
    fn publish(&self, topic: &str, v: Value) -> std::result::Result<(), String> {
        match v {
            Value::State(m) if topic == topics::OBSERVATION.name => {
                self.observation.publish(m).map_err(shown)
            }
            Value::State(m) => self.state.publish(m).map_err(shown),
            Value::Command(m) => self.command.publish(m).map_err(shown),
            Value::Diagnostics(m) => self.diagnostics.publish(m).map_err(shown),
            Value::Health(m) => self.health.publish(m).map_err(shown),
            Value::Log(m) => self.log.publish(m).map_err(shown),
            Value::ParameterEvent(m) => self.parameter_events.publish(m).map_err(shown),
            Value::JointState(m) => (self.joint_states.get(topic))
                .ok_or_else(|| format!("no publisher for {topic}"))?
                .publish(m)
                .map_err(shown),
            Value::Efforts(m) => (self.efforts.get(topic))
                .ok_or_else(|| format!("no publisher for {topic}"))?
                .publish(m)
                .map_err(shown),
        }
    }
}

fn shown<E: std::fmt::Debug>(e: E) -> String {
    format!("{e:?}")
}
