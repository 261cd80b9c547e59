//! The simulator's `/diagnostics`: its counters and their report (steps, rates, latency,
//! deadline misses; WARN on a miss or when it stands still).

use std::time::Duration;

use crate::ros::framework::health::{rate, Report};
use crate::wire::diagnostic_msgs::{OK, WARN};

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

#[cfg(test)]
mod tests {
    use super::*;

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
}
