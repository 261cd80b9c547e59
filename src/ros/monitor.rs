//! The monitor node inside `ipiv run`: listens to the true state and the diagnostics and turns
//! them into per-episode outcomes (return, flags, first flag, alternative actions) — the same
//! [`EpisodeOutcome`] the offline evaluation produces, so the two can be compared exactly.
//!
//! The two topics come from different writers, so DDS does not order them against each other:
//! the terminal state can arrive before the diagnostics of the episode's last step. An episode
//! is therefore complete once its terminal state and one diagnostics message per step are in.

use std::collections::BTreeMap;

use crate::eval::EpisodeOutcome;
use crate::ros::msgs::{CartPoleState, Diagnostics};

/// What one step's diagnostics said.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Seen {
    flagged: bool,
    alternative: bool,
    invalid_input: bool,
    /// The detector fired (its statistic above the AIS), not only a held flag.
    fired: bool,
}

/// Per-episode outcomes assembled from messages; re-sent duplicates are ignored.
#[derive(Debug, Clone, Default)]
pub struct Monitor {
    /// Finished episodes, by index.
    pub finished: BTreeMap<u32, EpisodeOutcome>,
    /// Diagnostics seen per episode: step → what they said.
    steps: BTreeMap<u32, BTreeMap<u32, Seen>>,
    /// Episodes whose terminal state came in, with their length, waiting for diagnostics.
    ended: BTreeMap<u32, u32>,
    pub states_received: u64,
    pub diagnostics_received: u64,
    /// Diagnostics whose per-action arrays do not have one entry per action.
    pub malformed_diagnostics: u64,
    /// The step of the first noisy observation of every episode, when the noise is known
    /// (`ipiv run` knows what it injects): flags are then split into false alarms and
    /// detections.
    pub onset: Option<u32>,
}

impl Monitor {
    /// Takes one true state; returns the episode's outcome when it just became complete.
    pub fn on_state(&mut self, s: &CartPoleState) -> Option<(u32, EpisodeOutcome)> {
        self.states_received += 1;
        if !(s.terminated || s.truncated) || self.finished.contains_key(&s.episode) {
            return None;
        }
        self.ended.insert(s.episode, s.step);
        self.complete(s.episode, false)
    }

    /// Finishes `episode` if it ended and (unless `anyway`) all its diagnostics are in.
    fn complete(&mut self, episode: u32, anyway: bool) -> Option<(u32, EpisodeOutcome)> {
        let &len = self.ended.get(&episode)?;
        let have = self.steps.get(&episode).map_or(0, |m| m.len());
        if have < len as usize && !anyway {
            return None;
        }
        self.ended.remove(&episode);
        let steps = self.steps.remove(&episode).unwrap_or_default();
        let out = EpisodeOutcome {
            ret: f64::from(len),
            steps: len,
            flagged_steps: steps.values().filter(|v| v.flagged).count() as u32,
            first_flag: steps.iter().find(|(_, v)| v.flagged).map(|(&t, _)| t),
            alternative_steps: steps.values().filter(|v| v.alternative).count() as u32,
            invalid_inputs: steps.values().filter(|v| v.invalid_input).count() as u32,
            flags: crate::eval::FlagCounts::of(
                steps.iter().map(|(&t, v)| (t, v.flagged, v.fired)),
                self.onset,
            ),
            nis: None,
        };
        self.finished.insert(episode, out);
        Some((episode, out))
    }

    /// Finishes every ended episode with the diagnostics that came (some never will, e.g.
    /// from a policy node that was killed); returns them with how many steps lacked them.
    pub fn finish_incomplete(&mut self) -> Vec<(u32, EpisodeOutcome, u32)> {
        let pending: Vec<(u32, u32)> = self.ended.iter().map(|(&e, &n)| (e, n)).collect();
        pending
            .into_iter()
            .filter_map(|(e, n)| {
                let have = self.steps.get(&e).map_or(0, |m| m.len()) as u32;
                self.complete(e, true)
                    .map(|(e, o)| (e, o, n.saturating_sub(have)))
            })
            .collect()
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
        let alternative = crate::agent::selection::is_alternative(&d.mode, &d.used);
        self.steps.entry(d.episode).or_default().insert(
            d.step,
            Seen {
                flagged: d.flagged,
                alternative,
                invalid_input: d.invalid_input,
                fired: d.statistic.is_finite() && d.statistic > d.ais,
            },
        );
    }

    /// Takes one diagnostics message; returns its episode's outcome when that completed it.
    pub fn on_diagnostics_completing(&mut self, d: &Diagnostics) -> Option<(u32, EpisodeOutcome)> {
        self.on_diagnostics(d);
        if self.finished.contains_key(&d.episode) {
            return None;
        }
        self.complete(d.episode, false)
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
        for (t, f, u) in [
            (0, false, "ipiv"),
            (1, true, "ipiv"),
            (1, true, "ipiv"),
            (2, true, "backup"),
        ] {
            m.on_diagnostics(&diag(t, f, u));
        }
        m.on_diagnostics(&Diagnostics {
            q: vec![1.0],
            ..diag(3, true, "ipiv")
        });
        assert_eq!(m.malformed_diagnostics, 1);
        let end = CartPoleState {
            step: 4,
            terminated: true,
            ..CartPoleState::default()
        };
        // The terminal state can overtake the last step's diagnostics.
        assert!(m.on_state(&end).is_none());
        let (_, o) = m
            .on_diagnostics_completing(&diag(3, false, "ipiv"))
            .unwrap();
        assert_eq!(
            (o.ret, o.flagged_steps, o.first_flag, o.alternative_steps),
            (4.0, 2, Some(1), 1)
        );
        assert!(m.on_state(&end).is_none());
        let mut lost = Monitor::default();
        lost.on_diagnostics(&diag(0, true, "ipiv"));
        assert!(lost.on_state(&end).is_none());
        let done = lost.finish_incomplete();
        assert_eq!((done[0].1.flagged_steps, done[0].2), (1, 3));
    }
}
