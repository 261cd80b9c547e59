//! Replay evaluation from a bag alone: per-episode returns and the Table 5.3 detection
//! statistics from the recorded states and diagnostics (the same [`Monitor`] `ipiv run` uses),
//! interval-width statistics, and *re-decide*: a policy run again on the recorded noisy
//! observations, reporting every step where its action differs from the recorded command.

use std::collections::{BTreeMap, HashSet};

use crate::agent::{Outcome, PiController, PolicyCore};
use crate::bag::reader::{Bag, Value};
use crate::error::{Error, Result};
use crate::experiments::eval::EpisodeOutcome;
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

/// The plant the simulator ran, from its parameters' declaration on `/parameter_events`
/// (`physics`, `physics_draw`, `plant_change`, `seed_base`): None when the bag has none (a
/// bag of another recorder, or of a version that did not declare `seed_base`).
pub fn recorded_plant(
    event: &crate::wire::rcl_interfaces::ParameterEvent,
) -> Option<Result<(crate::env::Plant, u64)>> {
    if !crate::monitor::is_simulator(&event.node) {
        return None;
    }
    let get = |name: &str| event.new_parameters.iter().find(|p| p.name == name);
    // as declared (an i64; 2: rcl_interfaces' PARAMETER_INTEGER)
    let seed_base = get("seed_base")
        .filter(|p| p.value.kind == 2)?
        .value
        .integer_value as u64;
    // each spec's text (empty when not declared)
    let [physics, draw, change] = crate::env::plant::PARAMETERS
        .map(|name| get(name).map_or("", |p| p.value.string_value.as_str()));
    Some(
        crate::env::Plant::from_specs(physics, draw, change)
            .map(|p| (p, seed_base))
            .map_err(|e| Error::invalid("the simulator's recorded parameters", e.to_string())),
    )
}

/// Returns, detection and width statistics from the bag's states and diagnostics; the plant
/// flag scored against the plant the simulator declared (not when it was set during the run).
pub fn metrics(bag: &Bag) -> Result<Metrics> {
    let mut monitor = Monitor::default();
    let mut widths = Vec::new();
    let mut seen = HashSet::new();
    let (mut ais, mut mode, mut detector, mut last) = (f64::NAN, None, None, None);
    let messages = decoded(bag)?;
    let events = messages.iter().filter_map(|(_, v)| match v {
        Value::ParameterEvent(e) => Some(e),
        _ => None,
    });
    // a plant set during the run: which episode took it, a bag does not say
    if events.clone().any(crate::monitor::sets_plant) {
        tracing::warn!(
            "the simulator's plant was set during the run: the plant flag is not scored"
        );
    } else {
        match events.filter_map(recorded_plant).next() {
            Some(Ok(p)) => monitor.plant = Some(p),
            Some(Err(e)) => tracing::warn!("{e}: the plant flag is not scored"),
            None => {}
        }
    }
    for (topic, v) in messages {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::rcl_interfaces::{Parameter, ParameterEvent, ParameterValue};

    fn event(node: &str, params: &[(&str, ParameterValue)]) -> ParameterEvent {
        ParameterEvent {
            node: node.into(),
            new_parameters: params
                .iter()
                .map(|(n, v)| Parameter {
                    name: n.to_string(),
                    value: v.clone(),
                })
                .collect(),
            ..ParameterEvent::default()
        }
    }

    fn text(s: &str) -> ParameterValue {
        ParameterValue {
            kind: 4,
            string_value: s.into(),
            ..ParameterValue::default()
        }
    }

    /// The simulator's declared parameters say the plant and the seeds; another node's, or a
    /// declaration without `seed_base` (an older bag), say nothing; a spec that does not parse
    /// is an error naming what is wrong.
    #[test]
    fn the_recorded_plant_comes_from_the_simulators_declared_parameters() {
        let seed = ParameterValue {
            kind: 2,
            integer_value: 7,
            ..ParameterValue::default()
        };
        let sim = event(
            "/ipiv/sim",
            &[
                ("physics", text("")),
                ("physics_draw", text("length=0.3..0.8")),
                ("plant_change", text("step=250,length=0.75")),
                ("seed_base", seed.clone()),
            ],
        );
        let (plant, base) = recorded_plant(&sim).unwrap().unwrap();
        assert_eq!(base, 7);
        assert_eq!(plant.draw.unwrap().spec(), "length=0.3..0.8");
        assert_eq!(plant.change.unwrap().step, 250);
        assert!(recorded_plant(&event("/ipiv/noise", &[("seed_base", seed.clone())])).is_none());
        assert!(recorded_plant(&event("/ipiv/sim", &[("physics", text(""))])).is_none());
        let bad = event(
            "/ipiv/sim",
            &[
                ("physics_draw", text("length=0.8..0.3")),
                ("seed_base", seed),
            ],
        );
        let e = recorded_plant(&bad).unwrap().unwrap_err().to_string();
        assert!(
            e.contains("recorded parameters") && e.contains("length"),
            "{e}"
        );
    }
}
