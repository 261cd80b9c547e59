//! The policy's `/diagnostics`: its counters and their report (decisions, both flags, the
//! filter's noise estimate and learned model; ERROR on non-finite input, WARN while flagged or
//! without input).

use std::time::Duration;

use crate::ros::framework::health::{rate, Report};
use crate::wire::diagnostic_msgs::{ERROR, OK, WARN};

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
    /// Readings refused on the robot contract (no such joint, unequal arrays, non-finite).
    pub refused_readings: u64,
    /// Restarts of the controllers on the robot contract (power-on, resets of the plant).
    pub plant_resets: u64,
    /// Decisions on the robot contract whose efforts no reader was matched to (the
    /// controller not loaded, or its topic named otherwise).
    pub unheard_efforts: u64,
    /// Times `/clock` went back (under `use_sim_time`).
    pub clock_back: u64,
    /// Observations received while active, whatever became of them (decided, repeated,
    /// dropped).
    pub inputs: u64,
}

impl PolicyHealth {
    /// The counters of a policy acting with `controller` and `selection`, before its first step.
    pub fn new(controller: &str, selection: &crate::agent::selection::SelectionConfig) -> Self {
        Self {
            controller: controller.to_string(),
            mode: Some(selection.mode()),
            ais: selection.ais(),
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
        self.mode = Some(selection.mode());
        self.ais = selection.ais();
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
        let refused = h.refused_readings.saturating_sub(prev.refused_readings);
        let unheard = h.unheard_efforts.saturating_sub(prev.unheard_efforts);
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
        } else if refused > 0 {
            (
                WARN,
                format!(
                    "{refused} readings refused in the last {:.0} s (see the log)",
                    dt.as_secs_f64()
                ),
            )
        } else if unheard > 0 {
            (
                WARN,
                format!(
                    "{unheard} decisions' efforts had no reader in the last {:.0} s (is the \
                     effort controller running?)",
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
            .kv("steps without an observation", h.missed)
            .kv("refused readings", h.refused_readings)
            .kv("plant resets", h.plant_resets)
            .kv("efforts unheard", h.unheard_efforts)
            .kv("clock went back", h.clock_back);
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
        assert_eq!(r.value("plant flagged").unwrap(), "true");
        assert_eq!(r.value("plant flagged fraction").unwrap(), "0.250");
        assert_eq!(
            r.value("learned model (a_x, b_x, a_theta, b_theta)")
                .unwrap(),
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
        assert_eq!(
            (r.level, r.value("decisions per second").unwrap()),
            (OK, "50.0")
        );
        (h.decisions, h.inputs) = (100, 100);
        h.flagged = 20;
        h.flagged_now = true;
        let r = report(&h, dt);
        assert_eq!(r.level, WARN, "{r:?}");
        assert_eq!(r.value("flagged fraction (last period)").unwrap(), "0.400");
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
}
