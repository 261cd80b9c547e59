//! Replay evaluation from a bag alone: per-episode returns and the Table 5.3 detection
//! statistics from the recorded states and diagnostics (the same [`Monitor`] `ipiv run` uses),
//! interval-width statistics, and *re-decide*: a policy run again on the recorded noisy
//! observations, reporting every step where its action differs from the recorded command.

use std::collections::{BTreeMap, HashSet};

use crate::agent::{Outcome, PiController, PolicyCore};
use crate::bag::reader::{Bag, Value};
use crate::error::{Error, Result};
use crate::eval::EpisodeOutcome;
use crate::monitor::Monitor;
use crate::wire::topics;

/// Interval widths over every recorded decision and action.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct WidthStats {
    pub decisions: u64,
    pub mean: f64,
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
    /// The AIS the decisions were flagged against (the last recorded).
    pub ais: f64,
}

/// What the recorded messages say.
#[derive(Debug, Clone)]
pub struct Metrics {
    /// Finished episodes (index, outcome), in order.
    pub episodes: Vec<(u32, EpisodeOutcome)>,
    pub widths: WidthStats,
    /// The selection mode the diagnostics name (the last recorded).
    pub mode: Option<String>,
    /// The detector statistic the diagnostics name (the last recorded).
    pub detector: Option<String>,
    /// The last recorded diagnostics message (the selection's parameters and controller).
    pub last: Option<crate::wire::msgs::Diagnostics>,
}

/// Every message of `bag`, decoded; the first that does not decode is the error.
pub fn decoded(bag: &Bag) -> Result<Vec<(&str, Value)>> {
    bag.records
        .iter()
        .map(|r| Ok((r.topic.as_str(), r.decode()?)))
        .collect()
}

/// Returns, detection and width statistics from the bag's states and diagnostics.
pub fn metrics(bag: &Bag) -> Result<Metrics> {
    let mut monitor = Monitor::default();
    let mut widths = Vec::new();
    let mut seen = HashSet::new();
    let (mut ais, mut mode, mut detector, mut last) = (f64::NAN, None, None, None);
    for (topic, v) in decoded(bag)? {
        match v {
            Value::State(s) if topic == topics::STATE.name => {
                monitor.on_state(&s);
            }
            Value::State(o) if topic == topics::OBSERVATION.name => {
                monitor.track_observations = true;
                monitor.on_observation(&o);
            }
            Value::Diagnostics(d) if topic == topics::DIAGNOSTICS.name => {
                if seen.insert((d.episode, d.step)) {
                    widths.extend(d.width.iter().copied());
                }
                ais = d.ais;
                if !d.detector.is_empty() {
                    detector = Some(d.detector.clone());
                }
                last = Some(d.clone());
                mode = Some(d.mode.clone());
                monitor.on_diagnostics_completing(&d);
            }
            _ => {}
        }
    }
    monitor.finish_incomplete();
    widths.sort_by(f64::total_cmp);
    let pct = |p: f64| {
        widths
            .get(((widths.len().max(1) - 1) as f64 * p).round() as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    let stats = WidthStats {
        decisions: seen.len() as u64,
        mean: widths.iter().sum::<f64>() / widths.len().max(1) as f64,
        p50: pct(0.5),
        p99: pct(0.99),
        max: pct(1.0),
        ais,
    };
    Ok(Metrics {
        episodes: monitor.finished.into_iter().collect(),
        widths: stats,
        mode,
        detector,
        last,
    })
}

/// One step where the re-run policy chose differently from the recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Difference {
    pub episode: u32,
    pub step: u32,
    pub recorded: u8,
    pub redecided: u8,
}

/// Runs `controller` on every recorded observation as the policy node would (through the same
/// [`PolicyCore`]: a re-sent observation is not decided twice, a stale one not at all) and
/// compares its actions with the recorded commands; returns the number of steps decided and
/// the differences.
pub fn redecide(bag: &Bag, controller: PiController) -> Result<(u64, Vec<Difference>)> {
    let values = decoded(bag)?;
    let mut recorded: BTreeMap<(u32, u32), u8> = BTreeMap::new();
    for (topic, v) in &values {
        if let (true, Value::Command(c)) = (*topic == topics::COMMAND.name, v) {
            recorded.entry((c.episode, c.step)).or_insert(c.action);
        }
    }
    if recorded.is_empty() {
        return Err(Error::bag(
            &bag.file,
            format!("has no {} messages to compare with", topics::COMMAND.name),
        ));
    }
    let (mut decided, mut diffs) = (0u64, Vec::new());
    let mut core = PolicyCore::new(controller, None);
    for (topic, v) in &values {
        let Value::State(o) = v else { continue };
        if *topic != topics::OBSERVATION.name {
            continue;
        }
        let input = [o.x, o.x_dot, o.theta, o.theta_dot].map(|v| v as f32);
        let Outcome::Decided { decision: d, .. } =
            core.observe(o.episode, o.step, o.terminated || o.truncated, &input)?
        else {
            continue; // a re-send, a stale or ended observation: nothing new decided
        };
        decided += 1;
        if let Some(&r) = recorded.get(&(o.episode, o.step)) {
            if usize::from(r) != d.action {
                diffs.push(Difference {
                    episode: o.episode,
                    step: o.step,
                    recorded: r,
                    redecided: d.action as u8,
                });
            }
        }
    }
    Ok((decided, diffs))
}
