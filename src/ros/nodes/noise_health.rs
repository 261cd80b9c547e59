//! The noise injector's `/diagnostics`: its counters and their report (states in,
//! observations out, what it dropped or the fault kept back; WARN when it dropped input).

use std::time::Duration;

use crate::ros::framework::health::{rate, Report};
use crate::wire::diagnostic_msgs::{OK, WARN};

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

#[cfg(test)]
mod tests {
    use super::*;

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
