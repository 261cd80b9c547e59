//! The monitor node inside `ipiv run`: listens to the true state, the observation and the
//! diagnostics and turns them into per-episode outcomes (return, flags, first flag, alternative
//! actions) — the same [`EpisodeOutcome`] the offline evaluation produces, so the two can be
//! compared exactly. A step's flag is scored against its own ground truth when both its state
//! and its observation came in (corrupted: the observation differs from the state, by noise
//! or a fault), else against the known noise onset.
//!
//! The two topics come from different writers, so DDS does not order them against each other:
//! the terminal state can arrive before the diagnostics of the episode's last step. An episode
//! is therefore complete once its terminal state and one diagnostics message per step are in —
//! except for a step whose observation was never published (the `lost` fault): the noise
//! injector is one reliable writer, so once an observation of a later step has come, one that
//! did not come never will, and nothing was decided on it.

use std::collections::BTreeMap;

use crate::experiments::eval::EpisodeOutcome;
use crate::wire::msgs::{CartPoleState, Diagnostics};

/// What one step's diagnostics said.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Seen {
    flagged: bool,
    alternative: bool,
    invalid_input: bool,
    plant_flagged: bool,
    /// The policy's filter learns the plant (it published its model): its plant flag means
    /// something.
    plant_known: bool,
    /// The detector fired (its statistic above the AIS, or a reading the policy found faulty:
    /// [`crate::agent::selection::forces_flag`]), not only a held flag.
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
    /// Per episode and step: the true state and the observation, while the episode runs.
    truth: BTreeMap<u32, BTreeMap<u32, [f64; 4]>>,
    observed: BTreeMap<u32, BTreeMap<u32, [f64; 4]>>,
    /// Wait for every step's observation too before an episode is complete (set when the
    /// monitor is fed observations).
    pub track_observations: bool,
    /// The newest (episode, step) of an observation that came in, terminal ones included.
    observed_up_to: Option<(u32, u32)>,
    pub states_received: u64,
    pub diagnostics_received: u64,
    /// Diagnostics whose per-action arrays do not have one entry per action.
    pub malformed_diagnostics: u64,
    /// The step of the first noisy observation of every episode, when the noise is known
    /// (`ipiv run` knows what it injects): flags are then split into false alarms and
    /// detections.
    pub onset: Option<u32>,
    /// The plant the simulator ran and its seed base, when known (`ipiv run` knows what it
    /// simulates; a bag says it in the simulator's parameters): the plant flag is then scored
    /// against its ground truth, as offline.
    pub plant: Option<(crate::env::Plant, u64)>,
}

impl Monitor {
    /// Takes one true state; returns the episode's outcome when it just became complete.
    pub fn on_state(&mut self, s: &CartPoleState) -> Option<(u32, EpisodeOutcome)> {
        self.states_received += 1;
        if self.finished.contains_key(&s.episode) {
            return None;
        }
        self.truth
            .entry(s.episode)
            .or_default()
            .insert(s.step, [s.x, s.x_dot, s.theta, s.theta_dot]);
        if !(s.terminated || s.truncated) {
            return None;
        }
        self.ended.insert(s.episode, s.step);
        self.complete(s.episode, false)
    }

    /// Takes one observation (what the policy saw); returns its episode's outcome when that
    /// completed it.
    pub fn on_observation(&mut self, o: &CartPoleState) -> Option<(u32, EpisodeOutcome)> {
        self.observed_up_to = self.observed_up_to.max(Some((o.episode, o.step)));
        if !(self.finished.contains_key(&o.episode) || o.terminated || o.truncated) {
            self.observed
                .entry(o.episode)
                .or_default()
                .insert(o.step, [o.x, o.x_dot, o.theta, o.theta_dot]);
        }
        // An observation past an ended episode's missing ones says they were never published.
        let ended: Vec<u32> = self
            .ended
            .keys()
            .copied()
            .filter(|&e| e <= o.episode)
            .collect();
        ended.into_iter().find_map(|e| self.complete(e, false))
    }

    /// Steps of `episode` (of `len`) still waiting for their diagnostics or observation; a
    /// step known to have been lost (no observation, and a later one came) waits for nothing.
    fn waiting(&self, episode: u32, len: u32) -> u32 {
        let steps = self.steps.get(&episode);
        let observed = self.observed.get(&episode);
        let up_to = self.observed_up_to;
        (0..len)
            .filter(|t| {
                let answered = steps.is_some_and(|m| m.contains_key(t));
                let seen = !self.track_observations || observed.is_some_and(|m| m.contains_key(t));
                let passed = self.track_observations && up_to.is_some_and(|u| u > (episode, *t));
                // Its observation may still come, or it came and its decision may still come.
                (!seen && !passed) || (seen && !answered)
            })
            .count() as u32
    }

    /// Finishes `episode` if it ended and (unless `anyway`) all its diagnostics (and, when
    /// tracked, observations) are in.
    fn complete(&mut self, episode: u32, anyway: bool) -> Option<(u32, EpisodeOutcome)> {
        let &len = self.ended.get(&episode)?;
        if !anyway && self.waiting(episode, len) > 0 {
            return None;
        }
        self.ended.remove(&episode);
        let steps = self.steps.remove(&episode).unwrap_or_default();
        let truth = self.truth.remove(&episode).unwrap_or_default();
        let observed = self.observed.remove(&episode).unwrap_or_default();
        // Each step against its ground truth where both sides came in, else the known onset.
        let corrupted = |t: u32| match (truth.get(&t), observed.get(&t)) {
            (Some(s), Some(o)) => s.iter().zip(o).any(|(a, b)| a.to_bits() != b.to_bits()),
            _ => self.onset.is_some_and(|on| t >= on),
        };
        let mut flags = crate::experiments::eval::FlagCounts::default();
        let mut first: Option<u32> = None;
        for (&t, v) in &steps {
            let c = corrupted(t);
            if c && first.is_none() {
                first = Some(t);
            }
            flags.count_step(v.flagged, v.fired, c, first.map(|f| t - f));
        }
        // The plant flag against the plant's own ground truth: its coefficients beyond the
        // tolerance from the training plant's (as `ipiv eval` scores it).
        let plant = self.plant.as_ref().and_then(|(p, seed_base)| {
            let start = p.episode(seed_base.wrapping_add(u64::from(episode)));
            let mut counts = crate::experiments::eval::FlagCounts::default();
            let mut onset = None;
            for (&t, v) in steps.iter().filter(|(_, v)| v.plant_known) {
                counts.count_plant_step(&mut onset, t, v.plant_flagged, &p.at(start, t));
            }
            (counts.clean_steps + counts.noisy_steps > 0).then_some(counts)
        });
        let out = EpisodeOutcome {
            ret: f64::from(len),
            steps: len,
            decided: steps.len() as u32,
            flagged_steps: steps.values().filter(|v| v.flagged).count() as u32,
            first_flag: steps.iter().find(|(_, v)| v.flagged).map(|(&t, _)| t),
            alternative_steps: steps.values().filter(|v| v.alternative).count() as u32,
            invalid_inputs: steps.values().filter(|v| v.invalid_input).count() as u32,
            plant_flagged_steps: steps.values().filter(|v| v.plant_flagged).count() as u32,
            flags,
            nis: None,
            plant,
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
                let waiting = self.waiting(e, n);
                self.complete(e, true).map(|(e, o)| (e, o, waiting))
            })
            .collect()
    }

    /// Takes one parameter event: once the simulator's plant is set during the run (it runs
    /// from the next episode, which one the event does not say), the plant flag is no longer
    /// scored.
    pub fn on_parameter_event(&mut self, e: &crate::wire::rcl_interfaces::ParameterEvent) {
        if self.plant.is_some() && sets_plant(e) {
            tracing::warn!(
                "the simulator's plant was set during the run: the plant flag is no longer scored"
            );
            self.plant = None;
        }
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
                plant_flagged: d.plant_flagged,
                plant_known: !d.plant_model.is_empty(),
                // a firing that flags (one the filter vetoed as a clean sensor's does not,
                // unless within the hold of an earlier one: as offline)
                fired: d.flagged
                    && (crate::agent::detector::fires(d.statistic, d.ais)
                        || crate::agent::selection::forces_flag(
                            d.mode.parse().ok(),
                            d.invalid_input,
                            d.skipped,
                        )),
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

/// Whether `event` is the simulator's setting its plant at run time (from its next episode
/// on).
pub fn sets_plant(event: &crate::wire::rcl_interfaces::ParameterEvent) -> bool {
    is_simulator(&event.node)
        && event
            .changed_parameters
            .iter()
            .any(|p| crate::env::plant::PARAMETERS.contains(&p.name.as_str()))
}

/// Whether the fully qualified node name `node` is the simulator's (`/ipiv/sim`).
pub fn is_simulator(node: &str) -> bool {
    node.ends_with("/sim")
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

    /// With the plant known, the plant flag is scored against it: steps before the plant's
    /// change on the training plant (a flag there a false alarm), from the change on another
    /// plant (the delay from the change to the first flag); without a published model (the
    /// filter does not learn one) nothing is scored, and without the plant known neither.
    #[test]
    fn the_plant_flag_is_scored_against_the_plant_the_simulator_ran() {
        let change = crate::env::plant::Change::parse("step=3,length=0.75").unwrap();
        let plant = crate::env::Plant {
            change: Some(change),
            ..crate::env::Plant::default()
        };
        let run = |known: Option<(crate::env::Plant, u64)>, model: bool| {
            let mut m = Monitor {
                plant: known,
                ..Monitor::default()
            };
            for t in 0..8u32 {
                m.on_diagnostics(&Diagnostics {
                    plant_flagged: [1, 5, 6, 7].contains(&t),
                    plant_model: if model { vec![1.0; 4] } else { vec![] },
                    ..diag(t, false, "ipiv")
                });
            }
            let end = CartPoleState {
                step: 8,
                terminated: true,
                ..CartPoleState::default()
            };
            m.on_state(&end).unwrap().1
        };
        let o = run(Some((plant, 0)), true);
        let p = o.plant.expect("scored");
        assert_eq!((p.clean_steps, p.clean_flagged), (3, 1), "{p:?}");
        assert_eq!(
            (p.noisy_steps, p.noisy_flagged, p.delay),
            (5, 3, Some(2)),
            "{p:?}"
        );
        assert_eq!(o.plant_flagged_steps, 4);
        assert_eq!(run(Some((plant, 0)), false).plant, None);
        assert_eq!(run(None, true).plant, None);
    }

    /// The simulator's plant set during the run stops the scoring; another node's change, or
    /// the simulator's declaring its parameters, does not.
    #[test]
    fn a_plant_set_during_the_run_stops_the_plant_flags_scoring() {
        use crate::wire::rcl_interfaces::{Parameter, ParameterEvent};
        let event = |node: &str, name: &str, changed: bool| {
            let p = vec![Parameter {
                name: name.into(),
                ..Parameter::default()
            }];
            ParameterEvent {
                node: node.into(),
                changed_parameters: if changed { p.clone() } else { vec![] },
                new_parameters: if changed { vec![] } else { p },
                ..ParameterEvent::default()
            }
        };
        let mut m = Monitor {
            plant: Some((crate::env::Plant::default(), 0)),
            ..Monitor::default()
        };
        for e in [
            event("/ipiv/noise", "physics_draw", true),
            event("/ipiv/sim", "physics_draw", false),
            event("/ipiv/sim", "clock", true),
        ] {
            m.on_parameter_event(&e);
            assert!(m.plant.is_some(), "{e:?}");
        }
        m.on_parameter_event(&event("/ipiv/sim", "physics_draw", true));
        assert!(m.plant.is_none());
    }

    /// Observations that differ from the state are the ground truth: a flag on a step whose
    /// observation was exact is a false alarm (also after the onset, as between bursts), the
    /// delay runs from the first corrupted step, and the episode waits for its observations.
    #[test]
    fn flags_are_scored_against_each_steps_observation() {
        let mut m = Monitor {
            track_observations: true,
            onset: Some(0), // overridden wherever state and observation both came in
            ..Monitor::default()
        };
        let state = |step, v: f64, end| CartPoleState {
            step,
            x: v,
            terminated: end,
            ..CartPoleState::default()
        };
        // steps 0–5; the observation differs at steps 2, 3 and 5 only
        for t in 0..6u32 {
            let v = f64::from(t);
            m.on_state(&state(t, v, false));
            let seen = if [2, 3, 5].contains(&t) { v + 0.5 } else { v };
            m.on_observation(&state(t, seen, false));
            let fired = [1, 3].contains(&t);
            m.on_diagnostics(&Diagnostics {
                statistic: if fired { 2.0 } else { 0.0 },
                ais: 1.0,
                ..diag(t, fired, "ipiv")
            });
        }
        let mut m2 = m.clone();
        let (_, o) = m.on_state(&state(6, 6.0, true)).unwrap();
        let f = o.flags;
        assert_eq!((f.clean_steps, f.clean_flagged), (3, 1), "{f:?}");
        assert_eq!((f.noisy_steps, f.noisy_flagged), (3, 1), "{f:?}");
        assert_eq!(
            f.delay,
            Some(1),
            "first corrupted step 2, first firing on one at 3"
        );
        // without step 5's observation the episode is not complete until it comes
        m2.observed.get_mut(&0).unwrap().remove(&5);
        assert!(m2.on_state(&state(6, 6.0, true)).is_none());
        assert!(m2.on_observation(&state(5, 5.5, false)).is_some());
    }

    /// Steps whose observation was never published (the `lost` fault) get no decision: once
    /// a later observation came the episode waits for them no longer, and they count as
    /// neither flagged nor missing; one not yet passed is still waited for.
    #[test]
    fn lost_observations_are_not_waited_for_once_a_later_one_came() {
        let mut m = Monitor {
            track_observations: true,
            ..Monitor::default()
        };
        let state = |episode, step, end| CartPoleState {
            episode,
            step,
            terminated: end,
            ..CartPoleState::default()
        };
        for t in 0..6u32 {
            m.on_state(&state(0, t, false));
            if [2, 4, 5].contains(&t) {
                continue; // lost: no observation, no diagnostics
            }
            m.on_observation(&state(0, t, false));
            m.on_diagnostics(&diag(t, t == 3, "ipiv"));
        }
        // Step 5's observation has not been passed yet: it may still come.
        assert!(m.on_state(&state(0, 6, true)).is_none());
        let mut m2 = m.clone();
        // The terminal observation (published, not decided on) passes it.
        let (e, o) = m.on_observation(&state(0, 6, true)).unwrap();
        assert_eq!(e, 0);
        assert_eq!(
            (o.steps, o.decided, o.flagged_steps, o.first_flag),
            (6, 3, 1, Some(3))
        );
        assert_eq!(
            o.flags.clean_steps + o.flags.noisy_steps,
            3,
            "{:?}",
            o.flags
        );
        // So does the next episode's first observation; and cut short, nothing is missing but
        // the one step not yet passed.
        assert!(m2.on_observation(&state(1, 0, false)).is_some());
        let mut m3 = Monitor {
            track_observations: true,
            ..Monitor::default()
        };
        for t in [0u32, 1] {
            m3.on_state(&state(0, t, false));
        }
        m3.on_observation(&state(0, 0, false));
        m3.on_diagnostics(&diag(0, false, "ipiv"));
        m3.on_state(&state(0, 2, true));
        let done = m3.finish_incomplete();
        assert_eq!(done[0].2, 1, "step 1: neither passed nor answered");
    }
}
