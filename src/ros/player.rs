//! The bag player (`ipiv bag play`): republishes a bag's messages on their topics, in log-time
//! order, at the recorded timing scaled by `rate` (or as fast as possible), as `ros2 bag play`
//! does — the node set's own topics with their own types and QoS.

use std::time::{Duration, Instant};

use crate::bag::reader::{Bag, Value};
use crate::error::{Error, Result};
use crate::ros::context::{node, DdsOptions};
use crate::ros::runtime;
use crate::wire::msgs::{CartPoleState, Command, Diagnostics};
use crate::wire::topics;

/// The player's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct PlayConfig {
    pub dds: DdsOptions,
    /// Speed factor on the recorded timing; None: as fast as possible.
    pub rate: Option<f64>,
    /// Matched readers to wait for on each topic before the first message.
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
    let mut n = node(&ctx, "player", ros2_client::NodeOptions::new())?;
    let state = runtime::publisher::<CartPoleState>(&ctx, &mut n, topics::STATE)?;
    let obs = runtime::publisher::<CartPoleState>(&ctx, &mut n, topics::OBSERVATION)?;
    let command = runtime::publisher::<Command>(&ctx, &mut n, topics::COMMAND)?;
    let diag = runtime::publisher::<Diagnostics>(&ctx, &mut n, topics::DIAGNOSTICS)?;
    runtime::spawn_spinner(&mut n)?;
    let present = |t: &str| bag.topics.contains_key(t);
    for (ok, t) in [
        (present(topics::STATE.name), topics::STATE.name),
        (present(topics::OBSERVATION.name), topics::OBSERVATION.name),
        (present(topics::COMMAND.name), topics::COMMAND.name),
        (present(topics::DIAGNOSTICS.name), topics::DIAGNOSTICS.name),
    ] {
        if !ok {
            continue;
        }
        let waited = match t {
            _ if t == topics::STATE.name => {
                runtime::wait_for_readers(&n, &state, t, cfg.readers, &mut stop)
            }
            _ if t == topics::OBSERVATION.name => {
                runtime::wait_for_readers(&n, &obs, t, cfg.readers, &mut stop)
            }
            _ if t == topics::COMMAND.name => {
                runtime::wait_for_readers(&n, &command, t, cfg.readers, &mut stop)
            }
            _ => runtime::wait_for_readers(&n, &diag, t, cfg.readers, &mut stop),
        };
        if !waited {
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
        let r = match (topic, v) {
            (t, Value::State(m)) if t == topics::OBSERVATION.name => {
                obs.publish(m).map_err(|e| format!("{e:?}"))
            }
            (_, Value::State(m)) => state.publish(m).map_err(|e| format!("{e:?}")),
            (_, Value::Command(m)) => command.publish(m).map_err(|e| format!("{e:?}")),
            (_, Value::Diagnostics(m)) => diag.publish(m).map_err(|e| format!("{e:?}")),
        };
        match r {
            Ok(()) => published += 1,
            Err(e) => tracing::error!("publishing on {topic}: {e}"),
        }
    }
    // Let reliable delivery finish before the participant goes away.
    std::thread::sleep(Duration::from_millis(300));
    Ok(published)
}
