//! The monitor node inside `ipiv run`: listens to the true state and the diagnostics and turns
//! them into per-episode outcomes (return, flags, first flag, alternative actions) — the same
//! [`EpisodeOutcome`] the offline evaluation produces, so the two can be compared exactly.

use std::collections::BTreeMap;

use crate::agent::selection::Used;
use crate::eval::EpisodeOutcome;
use crate::ros::msgs::{CartPoleState, Diagnostics};

/// Per-episode outcomes assembled from messages; re-sent duplicates are ignored.
#[derive(Debug, Clone, Default)]
pub struct Monitor {
    /// Finished episodes, by index.
    pub finished: BTreeMap<u32, EpisodeOutcome>,
    /// Diagnostics seen per episode: step → (flagged, used an alternative, invalid input).
    steps: BTreeMap<u32, BTreeMap<u32, (bool, bool, bool)>>,
    pub states_received: u64,
    pub diagnostics_received: u64,
    /// Diagnostics whose per-action arrays do not have one entry per action.
    pub malformed_diagnostics: u64,
}

impl Monitor {
    /// Takes one true state; returns the episode's outcome when it just ended.
    pub fn on_state(&mut self, s: &CartPoleState) -> Option<EpisodeOutcome> {
        self.states_received += 1;
        if !(s.terminated || s.truncated) || self.finished.contains_key(&s.episode) {
            return None;
        }
        let steps = self.steps.remove(&s.episode).unwrap_or_default();
        let out = EpisodeOutcome {
            ret: f64::from(s.step),
            steps: s.step,
            flagged_steps: steps.values().filter(|v| v.0).count() as u32,
            first_flag: steps.iter().find(|(_, v)| v.0).map(|(&t, _)| t),
            alternative_steps: steps.values().filter(|v| v.1).count() as u32,
            invalid_inputs: steps.values().filter(|v| v.2).count() as u32,
        };
        self.finished.insert(s.episode, out);
        Some(out)
    }

    /// Takes one diagnostics message.
    pub fn on_diagnostics(&mut self, d: &Diagnostics) {
        self.diagnostics_received += 1;
        let n = crate::env::N_ACTIONS;
        if [&d.q, &d.lower, &d.upper, &d.width]
            .iter()
            .any(|v| v.len() != n)
        {
            self.malformed_diagnostics += 1;
            tracing::warn!(
                "diagnostics for episode {} step {}: per-action arrays must have {n} entries",
                d.episode,
                d.step
            );
            return;
        }
        let alternative = d.used == Used::Rolling.name() || d.used == Used::Backup.name();
        self.steps
            .entry(d.episode)
            .or_default()
            .insert(d.step, (d.flagged, alternative, d.invalid_input));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn diag(step: u32, flagged: bool, used: &str) -> Diagnostics {
        Diagnostics {
            episode: 0,
            step,
            q: vec![0.0; 2],
            lower: vec![0.0; 2],
            upper: vec![0.0; 2],
            width: vec![0.0; 2],
            flagged,
            used: used.into(),
            ..Diagnostics::default()
        }
    }

    #[test]
    fn outcomes_count_each_step_once() {
        let mut m = Monitor::default();
        for (t, f, u) in [(0, false, "ipiv"), (1, true, "ipiv"), (1, true, "ipiv"), (2, true, "backup")] {
            m.on_diagnostics(&diag(t, f, u));
        }
        m.on_diagnostics(&Diagnostics {
            q: vec![1.0],
            ..diag(3, true, "ipiv")
        });
        assert_eq!(m.malformed_diagnostics, 1);
        let end = CartPoleState {
            step: 3,
            terminated: true,
            ..CartPoleState::default()
        };
        let o = m.on_state(&end).unwrap();
        assert_eq!(
            (o.ret, o.flagged_steps, o.first_flag, o.alternative_steps),
            (3.0, 2, Some(1), 1)
        );
        assert!(m.on_state(&end).is_none());
    }
}
