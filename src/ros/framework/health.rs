//! Each node's `/diagnostics`: one `DiagnosticStatus` a second in diagnostic_updater's
//! conventions (name `<node>: <task>`, a level with a message, key-values), built from counters
//! the node's loop keeps in a [`Shared`] and published by a thread of its own, so a node
//! waiting for input still reports (a silent node is what monitors call stale).

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ros2_client::{Context, Node};

use crate::error::Result;
use crate::ros::framework::runtime;
use crate::wire::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue, ERROR, OK, WARN};
use crate::wire::msgs::Header;
use crate::wire::topics;

/// How often each node reports.
pub const PERIOD: Duration = Duration::from_secs(1);

/// The hardware every status names.
pub const HARDWARE_ID: &str = "cartpole";

/// Counters a node's loop updates and its reporter reads.
pub type Shared<T> = Arc<Mutex<T>>;

/// A status's level, message and key-values, before it is named.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Report {
    pub level: u8,
    pub message: String,
    pub values: Vec<KeyValue>,
}

impl Report {
    /// A report at `level` saying `message`.
    pub fn new(level: u8, message: impl Into<String>) -> Self {
        Self {
            level,
            message: message.into(),
            values: Vec::new(),
        }
    }

    /// Adds the key-value `key: value`.
    pub fn kv(mut self, key: &str, value: impl std::fmt::Display) -> Self {
        self.values.push(KeyValue {
            key: key.to_string(),
            value: value.to_string(),
        });
        self
    }
}

/// The reporter thread; it stops (and is joined) when this is dropped.
pub struct Reporter {
    _thread: runtime::ServiceThread,
}

/// Starts publishing `name`'s status on `/diagnostics` every [`PERIOD`]: `report` gets the
/// counters and the time since the last report (for per-second rates); while the node is not
/// active (its `lifecycle`), the level is OK and the message says so.
pub fn start<T: Send + 'static>(
    ctx: &Context,
    node: &mut Node,
    name: &str,
    lifecycle: crate::ros::framework::lifecycle::Lifecycle,
    counters: Shared<T>,
    mut report: impl FnMut(&T, Duration) -> Report + Send + 'static,
) -> Result<Reporter> {
    let publisher = runtime::publisher::<DiagnosticArray>(ctx, node, topics::ROS_DIAGNOSTICS)?;
    let name = name.to_string();
    let thread = runtime::ServiceThread::spawn("diagnostics", move |mut stop| {
        let mut last = Instant::now();
        let mut next = last + PERIOD;
        while let Ok(None) = stop.try_recv() {
            let now = Instant::now();
            if now < next {
                std::thread::sleep((next - now).min(Duration::from_millis(50)));
                continue;
            }
            next += PERIOD;
            let mut r = match counters.lock() {
                Ok(c) => report(&c, now - last),
                Err(_) => Report::new(ERROR, "node state lost"),
            };
            if !lifecycle.is_active() {
                r.level = OK;
                r.message = format!(
                    "{} (lifecycle): publishing nothing",
                    crate::ros::framework::lifecycle::label(lifecycle.current())
                );
            }
            last = now;
            let msg = DiagnosticArray {
                header: Header {
                    stamp: runtime::stamp(ros2_client::ROSTime::from_nanos(runtime::now_ns())),
                    frame_id: String::new(),
                },
                status: vec![DiagnosticStatus {
                    level: r.level,
                    name: name.clone(),
                    message: r.message,
                    hardware_id: HARDWARE_ID.to_string(),
                    values: r.values,
                }],
            };
            if let Err(e) = publisher.publish(msg) {
                tracing::debug!("publishing {}: {e:?}", topics::ROS_DIAGNOSTICS.name);
            }
        }
    })?;
    Ok(Reporter { _thread: thread })
}

/// A per-second rate of a counter that went from `before` to `now` over `dt`.
pub fn rate(before: u64, now: u64, dt: Duration) -> f64 {
    now.saturating_sub(before) as f64 / dt.as_secs_f64().max(1e-9)
}

/// The simulator's counters.
#[derive(Debug, Clone, Default)]
pub struct SimHealth {
    pub clock: &'static str,
    pub steps: u64,
    pub episodes: u64,
    pub deadline_misses: u64,
    pub overruns: u64,
    pub commands_rejected: u64,
    pub commands_stale: u64,
    pub resends: u64,
    pub latency_us_p99: f64,
}

/// The simulator's status: WARN on deadline misses or rejected commands in the last period, or
/// when it stands still (waiting for a command); OK while it steps.
pub fn sim_report() -> impl FnMut(&SimHealth, Duration) -> Report {
    let mut prev = SimHealth::default();
    move |h, dt| {
        let (misses, rejected) = (
            h.deadline_misses - prev.deadline_misses.min(h.deadline_misses),
            h.commands_rejected - prev.commands_rejected.min(h.commands_rejected),
        );
        let (level, message) = if h.steps == 0 {
            (OK, "waiting for the first command".to_string())
        } else if misses > 0 {
            (
                WARN,
                format!(
                    "{misses} deadline misses in the last {:.0} s",
                    dt.as_secs_f64()
                ),
            )
        } else if rejected > 0 {
            (
                WARN,
                format!(
                    "{rejected} commands rejected in the last {:.0} s",
                    dt.as_secs_f64()
                ),
            )
        } else if h.steps == prev.steps {
            (
                WARN,
                "no step in the last period: waiting for a command".to_string(),
            )
        } else {
            (OK, "stepping".to_string())
        };
        let r = Report::new(level, message)
            .kv("clock", h.clock)
            .kv(
                "steps per second",
                format!("{:.1}", rate(prev.steps, h.steps, dt)),
            )
            .kv("steps", h.steps)
            .kv("episodes finished", h.episodes)
            .kv(
                "state to command latency p99 (us)",
                format!("{:.0}", h.latency_us_p99),
            )
            .kv("deadline misses", h.deadline_misses)
            .kv("simulator overruns", h.overruns)
            .kv("commands rejected", h.commands_rejected)
            .kv("commands stale", h.commands_stale)
            .kv("states re-sent", h.resends);
        prev = h.clone();
        r
    }
}

/// The noise injector's counters.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoiseHealth {
    pub states: u64,
    pub observations: u64,
    pub dropped_stale: u64,
    pub dropped_non_finite: u64,
    /// Observations the `lost` fault kept back (not published).
    pub lost: u64,
    pub model: Option<crate::env::noise::NoiseModel>,
    pub fault: crate::env::fault::Fault,
}

/// The noise injector's status: WARN when it dropped input in the last period.
pub fn noise_report() -> impl FnMut(&NoiseHealth, Duration) -> Report {
    let mut prev = NoiseHealth::default();
    move |h, dt| {
        let dropped = (h.dropped_stale + h.dropped_non_finite)
            .saturating_sub(prev.dropped_stale + prev.dropped_non_finite);
        let (level, message) = if dropped > 0 {
            (
                WARN,
                format!(
                    "{dropped} states dropped in the last {:.0} s",
                    dt.as_secs_f64()
                ),
            )
        } else if h.states == 0 {
            (OK, "waiting for states".to_string())
        } else {
            (OK, "perturbing".to_string())
        };
        let mut r = Report::new(level, message);
        if let Some(m) = h.model {
            r = r
                .kv("noise", m.kind())
                .kv("sigma", m.sigma())
                .kv("warmup", m.warmup());
        }
        let r = r
            .kv("fault", h.fault)
            .kv(
                "observations per second",
                format!("{:.1}", rate(prev.observations, h.observations, dt)),
            )
            .kv("states in", h.states)
            .kv("observations out", h.observations)
            .kv("dropped stale", h.dropped_stale)
            .kv("dropped non-finite", h.dropped_non_finite)
            .kv("lost by the fault", h.lost);
        prev = *h;
        r
    }
}

/// The policy's counters.
#[derive(Debug, Clone, Default)]
pub struct PolicyHealth {
    pub controller: String,
    pub mode: Option<crate::agent::selection::Mode>,
    pub ais: f64,
    pub decisions: u64,
    pub flagged: u64,
    /// The latest decision was flagged.
    pub flagged_now: bool,
    pub invalid_inputs: u64,
    pub dropped_stale: u64,
    pub dropped_out_of_range: u64,
    pub estimator_resets: u64,
    /// Steps within an episode no observation came for (predicted through).
    pub missed: u64,
    /// The noise the filter assumes per dimension (told or estimated).
    pub noise_std: Option<[f64; 4]>,
    /// Decisions under the plant flag, and whether the latest was (the learned filter).
    pub plant_flagged: u64,
    pub plant_flagged_now: bool,
    /// The learned model's coefficients `[a_x, b_x, a_θ, b_θ]`, when the filter learns one.
    pub plant_model: Option<[f64; 4]>,
    /// Observations received while active, whatever became of them (decided, repeated,
    /// dropped).
    pub inputs: u64,
}

impl PolicyHealth {
    /// The counters of a policy acting with `controller` and `selection`, before its first step.
    pub fn new(controller: &str, selection: &crate::agent::selection::SelectionConfig) -> Self {
        Self {
            controller: controller.to_string(),
            mode: Some(selection.mode),
            ais: selection.ais,
            ..Default::default()
        }
    }

    /// One decision, taken with `selection` (`invalid`: on a non-finite observation).
    pub fn decided(
        &mut self,
        d: &crate::agent::selection::Decision,
        invalid: bool,
        selection: &crate::agent::selection::SelectionConfig,
    ) {
        self.decisions += 1;
        self.flagged += u64::from(d.flagged);
        self.flagged_now = d.flagged;
        self.invalid_inputs += u64::from(invalid);
        self.estimator_resets += u64::from(d.estimator_reset);
        self.noise_std = d.noise_std;
        let plant = d.plant.is_some_and(|b| b.departs());
        self.plant_flagged += u64::from(plant);
        self.plant_flagged_now = plant;
        self.plant_model = d.plant.map(|b| b.coef);
        self.mode = Some(selection.mode);
        self.ais = selection.ais;
    }
}

/// Applies `f` to the counters (a poisoned lock loses the update, never the node).
pub fn update<T>(counters: &Shared<T>, f: impl FnOnce(&mut T)) {
    if let Ok(mut c) = counters.lock() {
        f(&mut c);
    }
}

/// Reports in a row without an observation after which the policy warns that its input
/// stopped (two: a real-time simulator stepping slower than once a second does not trip it).
pub const QUIET_REPORTS: u32 = 2;

/// The policy's status: ERROR when a non-finite observation came in during the last period,
/// WARN when no observation came in for [`QUIET_REPORTS`] reports (after the first) or while
/// the sensor is flagged (the interval past the AIS: noise suspected) or the plant is (the
/// learned model moved away from the training plant's), else OK. Both flags are named apart.
pub fn policy_report() -> impl FnMut(&PolicyHealth, Duration) -> Report {
    let mut prev = PolicyHealth::default();
    // Reports in a row without an observation.
    let mut quiet = 0u32;
    move |h, dt| {
        quiet = if h.inputs > prev.inputs { 0 } else { quiet + 1 };
        let period = (
            h.decisions.saturating_sub(prev.decisions),
            h.flagged.saturating_sub(prev.flagged),
            h.invalid_inputs.saturating_sub(prev.invalid_inputs),
        );
        let mode = h.mode.map_or("–".to_string(), |m| m.to_string());
        let (level, message) = if period.2 > 0 {
            (
                ERROR,
                format!(
                    "{} non-finite observations in the last {:.0} s",
                    period.2,
                    dt.as_secs_f64()
                ),
            )
        } else if h.decisions == 0 {
            (OK, "waiting for observations".to_string())
        } else if quiet >= QUIET_REPORTS {
            // The input stopped: the last flag says nothing about the sensor now.
            (
                WARN,
                format!(
                    "no observation in the last {:.0} s (the last flag is stale)",
                    dt.as_secs_f64() * f64::from(quiet)
                ),
            )
        } else if h.flagged_now || h.plant_flagged_now {
            let mut what = Vec::new();
            if h.flagged_now {
                what.push("sensor flagged: an interval past the AIS".to_string());
            }
            if h.plant_flagged_now {
                what.push("plant flagged: the learned model is not the training plant's".into());
            }
            (WARN, format!("{} (mode {mode})", what.join("; ")))
        } else {
            (OK, format!("acting (mode {mode})"))
        };
        let share = |n: u64, of: u64| {
            if of == 0 {
                "–".to_string()
            } else {
                format!("{:.3}", n as f64 / of as f64)
            }
        };
        let mut r = Report::new(level, message)
            .kv("controller", &h.controller)
            .kv("mode", &mode)
            .kv("ais", h.ais)
            .kv(
                "decisions per second",
                format!("{:.1}", rate(prev.decisions, h.decisions, dt)),
            )
            .kv("decisions", h.decisions)
            .kv("flagged fraction (last period)", share(period.1, period.0))
            .kv("flagged fraction", share(h.flagged, h.decisions))
            .kv("plant flagged", h.plant_flagged_now)
            .kv(
                "plant flagged fraction",
                share(h.plant_flagged, h.decisions),
            )
            .kv("invalid inputs", h.invalid_inputs)
            .kv("dropped stale", h.dropped_stale)
            .kv("dropped out of range", h.dropped_out_of_range)
            .kv("estimator resets", h.estimator_resets)
            .kv("steps without an observation", h.missed);
        if let Some(c) = h.plant_model {
            r = r.kv(
                "learned model (a_x, b_x, a_theta, b_theta)",
                c.map(|v| format!("{v:.4}")).join(", "),
            );
        }
        if let Some(s) = h.noise_std {
            r = r.kv(
                "filter noise std (x, x_dot, theta, theta_dot)",
                s.map(|v| format!("{v:.4}")).join(", "),
            );
        }
        prev = h.clone();
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn value<'a>(r: &'a Report, key: &str) -> &'a str {
        &r.values.iter().find(|kv| kv.key == key).unwrap().value
    }

    #[test]
    fn the_plant_flag_warns_apart_from_the_sensor_flag() {
        let mut report = policy_report();
        let dt = Duration::from_secs(1);
        let mut h = PolicyHealth {
            decisions: 100,
            inputs: 100,
            plant_flagged: 25,
            plant_flagged_now: true,
            plant_model: Some([-0.7, 0.98, 22.5, -2.09]),
            ..PolicyHealth::default()
        };
        let r = report(&h, dt);
        assert_eq!(r.level, WARN, "{r:?}");
        assert!(
            r.message.contains("plant flagged") && !r.message.contains("sensor flagged"),
            "{}",
            r.message
        );
        assert_eq!(value(&r, "plant flagged"), "true");
        assert_eq!(value(&r, "plant flagged fraction"), "0.250");
        assert_eq!(
            value(&r, "learned model (a_x, b_x, a_theta, b_theta)"),
            "-0.7000, 0.9800, 22.5000, -2.0900"
        );
        (h.decisions, h.inputs, h.flagged_now) = (200, 200, true);
        let both = report(&h, dt).message;
        assert!(
            both.contains("sensor flagged") && both.contains("plant flagged"),
            "{both}"
        );
        (h.decisions, h.inputs, h.flagged_now, h.plant_flagged_now) = (300, 300, false, false);
        assert_eq!(report(&h, dt).level, OK);
    }

    #[test]
    fn the_policy_is_error_on_non_finite_input_and_warn_while_flagged() {
        let mut report = policy_report();
        let dt = Duration::from_secs(1);
        let mut h = PolicyHealth::default();
        assert_eq!(report(&h, dt).level, OK);
        (h.decisions, h.inputs) = (50, 50);
        let r = report(&h, dt);
        assert_eq!((r.level, value(&r, "decisions per second")), (OK, "50.0"));
        (h.decisions, h.inputs) = (100, 100);
        h.flagged = 20;
        h.flagged_now = true;
        let r = report(&h, dt);
        assert_eq!(r.level, WARN, "{r:?}");
        assert_eq!(value(&r, "flagged fraction (last period)"), "0.400");
        (h.decisions, h.inputs) = (150, 150);
        h.invalid_inputs = 1;
        let r = report(&h, dt);
        assert_eq!(r.level, ERROR, "{r:?}");
        assert!(r.message.contains("1 non-finite"), "{}", r.message);
        // The next period without a non-finite input is not an error any more.
        (h.decisions, h.inputs) = (200, 200);
        h.flagged_now = false;
        assert_eq!(report(&h, dt).level, OK);
        // Input that stops is a warning, whatever the last flag was — from the second quiet
        // report on; an observation that decides nothing new (a re-sent state) is input too.
        h.inputs = 210;
        h.flagged_now = true;
        assert!(report(&h, dt).message.contains("sensor flagged"));
        assert!(
            report(&h, dt).message.contains("sensor flagged"),
            "one quiet report"
        );
        let r = report(&h, dt);
        assert_eq!(r.level, WARN, "{r:?}");
        assert!(
            r.message.contains("no observation in the last 2 s"),
            "{}",
            r.message
        );
        h.flagged_now = false;
        assert!(report(&h, dt).message.contains("no observation"));
        h.inputs = 211; // a repeat, no new decision
        assert_eq!(report(&h, dt).level, OK);
    }

    #[test]
    fn the_simulator_warns_on_misses_and_when_it_stands_still() {
        let mut report = sim_report();
        let dt = Duration::from_secs(1);
        let mut h = SimHealth::default();
        assert_eq!(report(&h, dt).level, OK);
        h.steps = 50;
        assert_eq!(report(&h, dt).level, OK);
        h.steps = 99;
        h.deadline_misses = 1;
        let r = report(&h, dt);
        assert_eq!(r.level, WARN);
        assert!(r.message.contains("1 deadline misses"), "{}", r.message);
        let r = report(&h, dt); // nothing moved
        assert_eq!(r.level, WARN);
        assert!(r.message.contains("no step"), "{}", r.message);
    }

    #[test]
    fn the_noise_injector_warns_when_it_dropped_input() {
        let mut report = noise_report();
        let dt = Duration::from_secs(1);
        let mut h = NoiseHealth {
            states: 10,
            observations: 10,
            ..Default::default()
        };
        assert_eq!(report(&h, dt).level, OK);
        h.dropped_non_finite = 2;
        assert_eq!(report(&h, dt).level, WARN);
        assert_eq!(report(&h, dt).level, OK);
    }
}
