//! The policy's per-step logic, shared by the policy node and `ipiv replay --redecide`: the
//! order of its inputs (a re-sent observation gets the decision it got before, a stale one
//! none), the episode boundaries (the controllers start afresh at an episode's first step),
//! the reference controller acting instead of the IPIV selection, and controllers replaced at
//! run time (new settings apply from the next step).

use crate::agent::selection::{Decision, Used};
use crate::agent::PiController;
use crate::control::ReferenceController;
use crate::env::{MAX_EPISODE_STEPS, OBS_DIM};
use crate::error::Result;
use crate::order::{InputOrder, Order};

/// What one observation led to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outcome {
    /// A new decision; `invalid_input`: the observation had non-finite components.
    Decided {
        decision: Decision,
        invalid_input: bool,
    },
    /// The observation decided last, again: the same decision.
    Repeat {
        decision: Decision,
        invalid_input: bool,
    },
    /// Older than what was decided already: nothing to do.
    Stale,
    /// The episode had ended (a terminated or truncated state): nothing to decide.
    Ended,
    /// A step no CartPole-v1 episode reaches: refused.
    OutOfRange,
}

/// The IPIV controller (or a reference controller acting in its place) over a stream of
/// observations.
#[derive(Debug, Clone)]
pub struct PolicyCore {
    controller: PiController,
    reference: Option<ReferenceController>,
    order: InputOrder,
    episode: Option<u32>,
    /// The last decision, for the (episode, step) it answered.
    last: Option<((u32, u32), Decision, bool)>,
}

impl PolicyCore {
    /// A core deciding with `controller`, or with `reference` where given (the IPIV network
    /// still evaluates every step, for the diagnostics).
    pub fn new(controller: PiController, reference: Option<ReferenceController>) -> Self {
        Self {
            controller,
            reference,
            order: InputOrder::default(),
            episode: None,
            last: None,
        }
    }

    /// Replaces the controllers (new settings); they start afresh at the next step.
    pub fn replace(&mut self, controller: PiController, reference: Option<ReferenceController>) {
        self.controller = controller;
        self.reference = reference;
        self.episode = None;
    }

    /// Observations dropped as stale so far, and the newest (episode, step) decided.
    pub fn stale(&self) -> u64 {
        self.order.stale
    }

    /// The newest (episode, step) taken.
    pub fn newest(&self) -> Option<(u32, u32)> {
        self.order.newest()
    }

    /// Takes the observation `obs` of (`episode`, `step`); `ended`: the state was terminal.
    pub fn observe(
        &mut self,
        episode: u32,
        step: u32,
        ended: bool,
        obs: &[f32; OBS_DIM],
    ) -> Result<Outcome> {
        if ended {
            return Ok(Outcome::Ended);
        }
        if step > MAX_EPISODE_STEPS {
            return Ok(Outcome::OutOfRange);
        }
        match self.order.classify(episode, step) {
            Order::Stale => return Ok(Outcome::Stale),
            Order::Repeat => {
                if let Some((key, decision, invalid_input)) = self.last {
                    if key == (episode, step) {
                        return Ok(Outcome::Repeat {
                            decision,
                            invalid_input,
                        });
                    }
                }
                // deciding it failed the first time: decide it anew
            }
            Order::New => {}
        }
        if self.episode != Some(episode) || step == 0 {
            self.controller.reset();
            if let Some(r) = self.reference.as_mut() {
                r.reset();
            }
            self.episode = Some(episode);
        }
        let (mut decision, invalid_input) = self.controller.decide(step, obs)?;
        if let Some(r) = self.reference.as_mut() {
            let (action, state) = r.act(step, obs);
            decision.action = action;
            decision.used = Used::Lqr;
            if r.has_filter() {
                decision.estimate = Some(state);
            }
        }
        self.last = Some(((episode, step), decision, invalid_input));
        Ok(Outcome::Decided {
            decision,
            invalid_input,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::selection::{Mode, SelectionConfig};
    use crate::agent::{Policy, QNetwork};
    use crate::config::{Algo, Config};
    use crate::seeding::{stream, Stream};

    fn core(reference: Option<ReferenceController>) -> PolicyCore {
        let cfg = Config::for_algo(Algo::Ipiv);
        let net = QNetwork::new(
            &cfg,
            &candle_nn::VarMap::new(),
            &mut stream(1, Stream::Init),
        )
        .unwrap();
        let pi = PiController::new(
            Policy::new(net),
            None,
            SelectionConfig::thesis(Mode::Rolling, 1e9),
            None,
        )
        .unwrap();
        PolicyCore::new(pi, reference)
    }

    fn decided(o: Outcome) -> Decision {
        match o {
            Outcome::Decided { decision, .. } => decision,
            other => panic!("not decided: {other:?}"),
        }
    }

    #[test]
    fn repeats_get_the_same_decision_stale_and_ended_ones_none_and_episodes_start_afresh() {
        let mut c = core(None);
        // a missing component flags every step (the intervals never do at this AIS)
        let obs = [f32::NAN, 0.0, 0.02, 0.0];
        let first = decided(c.observe(0, 0, false, &obs).unwrap());
        let second = decided(c.observe(0, 1, false, &obs).unwrap());
        // the consecutive count runs on within the episode
        assert_eq!((first.consecutive, second.consecutive), (1, 2));
        assert_eq!(
            c.observe(0, 1, false, &[9.0; 4]).unwrap(),
            Outcome::Repeat {
                decision: second,
                invalid_input: true
            },
            "a re-send gets the same decision, whatever it carries"
        );
        assert_eq!(c.observe(0, 0, true, &obs).unwrap(), Outcome::Ended);
        decided(c.observe(0, 2, false, &obs).unwrap());
        let next = decided(c.observe(1, 0, false, &obs).unwrap());
        assert_eq!(
            next.consecutive, 1,
            "a new episode starts the selector afresh"
        );
        assert_eq!(c.observe(0, 3, false, &obs).unwrap(), Outcome::Stale);
        assert_eq!(c.stale(), 1);
        assert_eq!(c.observe(1, 501, false, &obs).unwrap(), Outcome::OutOfRange);
        // replaced controllers start afresh at the next step, even mid-episode
        let fresh = core(None);
        c.replace(fresh.controller, None);
        assert_eq!(
            decided(c.observe(1, 1, false, &obs).unwrap()).consecutive,
            1
        );
    }

    #[test]
    fn a_reference_controller_acts_instead_of_the_selection() {
        let mut c = core(Some(ReferenceController::new(None)));
        let tilt_right = [0.0f32, 0.0, 0.1, 0.5];
        let d = decided(c.observe(0, 0, false, &tilt_right).unwrap());
        assert_eq!(
            (d.action, d.used),
            (1, Used::Lqr),
            "the LQR pushes under the pole"
        );
        let d = decided(c.observe(0, 1, false, &tilt_right.map(|v| -v)).unwrap());
        assert_eq!((d.action, d.used), (0, Used::Lqr));
    }
}
