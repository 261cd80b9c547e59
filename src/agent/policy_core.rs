//! The policy's per-step logic, shared by the policy node and `ipiv replay --redecide`: the
//! order of its inputs (a re-sent observation gets the decision it got before, a stale one
//! none), the episode boundaries (the controllers start afresh at an episode's first step),
//! the reference controller acting instead of the IPIV selection, controllers replaced at
//! run time (new settings apply from the next step), and steps whose observation never came
//! (a gap in an episode's steps: the filters predict through them).

use crate::agent::selection::{Decision, Used};
use crate::agent::PiController;
use crate::control::ReferenceController;
use crate::env::order::{InputOrder, Order};
use crate::env::{MAX_EPISODE_STEPS, OBS_DIM};
use crate::error::Result;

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
    /// The last decision, for the (episode, step) it answered.
    last: Option<((u32, u32), Decision, bool)>,
    /// The (episode, step) the controllers have been brought to, decided or predicted; None:
    /// they start afresh at the next observation.
    cursor: Option<(u32, u32)>,
    /// Steps skipped within an episode (no observation came for them), so far.
    missed: u64,
    /// The last step an episode may have: CartPole-v1's, or none on a robot.
    max_step: u32,
    /// The rail guard every controller gets (a robot's continuous run), if any.
    rail: Option<crate::agent::rail_guard::RailGuard>,
    /// The controllers' next restart is not the plant's: the sensor monitor goes on.
    keep_sensor: bool,
}

impl PolicyCore {
    /// A core deciding with `controller`, or with `reference` where given (the IPIV network
    /// still evaluates every step, for the diagnostics).
    pub fn new(controller: PiController, reference: Option<ReferenceController>) -> Self {
        Self {
            controller,
            reference,
            order: InputOrder::default(),
            last: None,
            cursor: None,
            missed: 0,
            max_step: MAX_EPISODE_STEPS,
            rail: None,
            keep_sensor: false,
        }
    }

    /// The same core without an episode length (a robot's continuous run, counted in
    /// controller periods since its last reset).
    pub fn continuous(mut self) -> Self {
        self.max_step = u32::MAX;
        self
    }

    /// Guards the rail's end with `rail` from now on, in this controller and every one that
    /// replaces it ([`crate::agent::rail_guard`]); a reference controller acting instead keeps
    /// the cart centred itself.
    pub fn on_rail(mut self, rail: Option<crate::agent::rail_guard::RailGuard>) -> Self {
        self.rail = rail;
        self.controller.set_rail(rail);
        self
    }

    /// Replaces the controllers (new settings); they start afresh at the next step, but for
    /// the sensor monitor, which goes on (the sensor did not change with the settings).
    pub fn replace(
        &mut self,
        mut controller: PiController,
        reference: Option<ReferenceController>,
    ) {
        controller.set_rail(self.rail);
        controller.continue_sensor_monitor(self.controller.take_sensor_monitor());
        self.controller = controller;
        self.reference = reference;
        self.cursor = None;
        self.keep_sensor = true;
    }

    /// The controllers' next restart is not the plant's (a gap in a robot's readings, a jump
    /// its filter cannot explain, the clock going back): the sensor monitor goes on.
    pub fn keep_sensor_at_restart(&mut self) {
        self.keep_sensor = true;
    }

    /// The controller deciding now.
    pub fn controller(&self) -> &PiController {
        &self.controller
    }

    /// The filters' next start is near rest ([`crate::control::KalmanFilter::expect_start`]).
    pub fn expect_start(&mut self, std: [f64; 4]) {
        self.controller.expect_start(std);
        if let Some(r) = self.reference.as_mut() {
            r.expect_start(std);
        }
    }

    /// Observations dropped as stale so far, and the newest (episode, step) decided.
    pub fn stale(&self) -> u64 {
        self.order.stale
    }

    /// Steps no observation came for, within episodes (a lost observation, or a lost sample),
    /// so far.
    pub fn missed(&self) -> u64 {
        self.missed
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
        if step > self.max_step {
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
        match self.cursor {
            // The same episode, at a later step: the steps between the last one taken and
            // this got nothing, and the plant held the last command meanwhile (what a filter
            // predicts with).
            Some((e, s)) if e == episode && step > 0 && step >= s => {
                for k in s.saturating_add(1)..step {
                    self.controller.missed(k);
                    if let Some(r) = self.reference.as_mut() {
                        r.missed(k);
                    }
                    self.missed += 1;
                }
            }
            // A new episode, its start again, new controllers, or back to an earlier step
            // (the input order resynced after a sample from the future: the controllers'
            // state is from later): they start afresh.
            _ => {
                self.controller
                    .restart(std::mem::take(&mut self.keep_sensor));
                if let Some(r) = self.reference.as_mut() {
                    r.reset();
                }
            }
        }
        self.cursor = Some((episode, step));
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

/// An IPIV controller on an untrained network (the same weights every call), for the tests of
/// the cores over it.
#[cfg(test)]
pub(crate) fn untrained_controller(
    mode: crate::agent::selection::Mode,
    filter: Option<crate::control::KalmanFilter>,
) -> PiController {
    let cfg = crate::config::Config::for_algo(crate::config::Algo::Ipiv);
    let net = crate::agent::QNetwork::new(
        &cfg,
        &candle_nn::VarMap::new(),
        &mut crate::seeding::stream(1, crate::seeding::Stream::Init),
    )
    .unwrap();
    PiController::new(
        crate::agent::Policy::new(net),
        None,
        crate::agent::selection::SelectionConfig::thesis(mode, 1e9).unwrap(),
        filter,
    )
    .unwrap()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::selection::Mode;

    fn controller(mode: Mode, filter: Option<crate::control::KalmanFilter>) -> PiController {
        super::untrained_controller(mode, filter)
    }

    fn core(reference: Option<ReferenceController>) -> PolicyCore {
        PolicyCore::new(controller(Mode::Rolling, None), reference)
    }

    /// What one step led to in the lost-step tests: the action and the estimate it acted on;
    /// None for a step whose observation was lost.
    type Acted = Option<(usize, Option<[f64; 4]>)>;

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

    /// An offline actor that logs what it was asked: (step, the state it acted on), None for
    /// a step it was told passed unseen.
    struct Logged(ReferenceController, Vec<(u32, Option<[f64; 4]>)>);

    impl crate::experiments::eval::Actor for Logged {
        fn reset(&mut self) {
            self.0.reset();
        }
        fn act(
            &mut self,
            step: u32,
            obs: &[f32; OBS_DIM],
        ) -> crate::error::Result<crate::experiments::eval::Act> {
            let (action, state) = self.0.act(step, obs);
            self.1.push((step, Some(state)));
            Ok(crate::experiments::eval::Act::plain(action, false))
        }
        fn missed(&mut self, step: u32) {
            self.0.missed(step);
            self.1.push((step, None));
        }
    }

    /// One episode of seed `seed` under `noise` and `fault` (Gymnasium's physics), the plant
    /// holding the last action through a lost step: `act` gets each step's observation (None:
    /// lost) and returns the action and the estimate it acted on (None when lost). Returns
    /// (step, estimate) per step, None for a lost one.
    fn lost_episode(
        seed: u64,
        noise: crate::env::noise::NoiseModel,
        fault: crate::env::fault::Fault,
        mut act: impl FnMut(u32, Option<&[f32; OBS_DIM]>) -> Acted,
    ) -> Vec<(u32, Option<[f64; 4]>)> {
        let mut sim = crate::env::sim::SimCore::new(seed);
        let mut n = crate::env::sim::NoiseCore::with_fault(noise, fault, seed);
        let (mut held, mut log) = (0, vec![]);
        loop {
            let (seen, _) = n.perturb_marked(&sim.current());
            let obs = seen.state.map(|v| v as f32);
            let estimate = match act(seen.step, (!n.lost()).then_some(&obs)) {
                Some((action, estimate)) => {
                    held = action;
                    estimate
                }
                None => None,
            };
            log.push((seen.step, estimate));
            let st = sim.apply(seen.episode, seen.step, held).unwrap();
            if st.terminated || st.truncated {
                return log;
            }
        }
    }

    /// The policy node's core on episode `seed` (one core across episodes): it sees only the
    /// observations that were published.
    fn node_decides(
        c: &mut PolicyCore,
        seed: u64,
    ) -> impl FnMut(u32, Option<&[f32; OBS_DIM]>) -> Acted + '_ {
        move |step, obs| {
            let d = decided(c.observe(seed as u32, step, false, obs?).unwrap());
            Some((d.action, d.estimate))
        }
    }

    /// The policy node's core, fed only the observations the `lost` fault publishes, decides on
    /// the same estimates, step for step, as the offline evaluation that tells its actor which
    /// steps were lost: a gap in an episode's steps is predicted through, with the command the
    /// plant held.
    #[test]
    fn a_gap_in_the_steps_is_predicted_through_as_offline() {
        use crate::control::{KalmanFilter, Model};
        use crate::experiments::eval::{run_episode_in, Conditions};
        let filter = || Some(KalmanFilter::adaptive(Model::Nonlinear));
        let conditions = Conditions {
            noise: crate::env::noise::NoiseModel::new(
                crate::env::noise::NoiseKind::Uniform,
                0.1,
                50,
            )
            .unwrap(),
            fault: crate::env::fault::Fault::parse("lost:p=0.3").unwrap(),
            physics: crate::env::Plant::default(),
        };
        let mut c = core(Some(ReferenceController::new(filter())));
        for seed in 0..4u64 {
            let mut offline = Logged(ReferenceController::new(filter()), vec![]);
            let out = run_episode_in(&mut offline, &conditions, seed, None).unwrap();
            let node = lost_episode(
                seed,
                conditions.noise,
                conditions.fault,
                node_decides(&mut c, seed),
            );
            assert_eq!(node.len() as u32, out.steps, "seed {seed}");
            let lost = node.iter().filter(|(_, e)| e.is_none()).count();
            assert!(lost > 0, "seed {seed}: no lost step in {} steps", out.steps);
            assert_eq!(
                out.decided,
                out.steps - lost as u32,
                "seed {seed}: decided steps"
            );
            assert_eq!(node, offline.1, "seed {seed}");
        }
        // Every lost step of the four episodes was predicted through, as a gap.
        let lost = c.missed();
        assert!(lost > 200, "{lost}");
    }

    /// The same through the IPIV controller's own filter (the main job's path: no reference
    /// controller), from the first step on (no warm-up).
    #[test]
    fn a_gap_is_predicted_through_by_the_ipiv_controllers_filter() {
        use crate::control::{KalmanFilter, Model};
        let pi = || {
            controller(
                Mode::Filtered,
                Some(KalmanFilter::adaptive(Model::Nonlinear)),
            )
        };
        let noise =
            crate::env::noise::NoiseModel::new(crate::env::noise::NoiseKind::Uniform, 0.1, 0)
                .unwrap();
        let fault = crate::env::fault::Fault::parse("lost:p=0.3").unwrap();
        let mut c = PolicyCore::new(pi(), None);
        let mut lost = 0;
        for seed in 0..10u64 {
            // Offline: told which steps were lost.
            let mut offline = pi();
            let want = lost_episode(seed, noise, fault, |step, obs| match obs {
                None => {
                    offline.missed(step);
                    None
                }
                Some(o) => {
                    let (d, _) = offline.decide(step, o).unwrap();
                    Some((d.action, d.estimate))
                }
            });
            let got = lost_episode(seed, noise, fault, node_decides(&mut c, seed));
            lost += got.iter().filter(|(_, e)| e.is_none()).count();
            assert_eq!(got, want, "seed {seed}");
        }
        assert!(
            lost > 10 && c.missed() > 0,
            "{lost} lost, {} missed",
            c.missed()
        );
    }

    /// The sensor monitor's normal goes on when new settings replace the controllers and
    /// through a restart that is not the plant's; a new episode (the plant's) starts it afresh.
    #[test]
    fn the_sensor_monitor_outlives_new_settings_and_starts_afresh_with_the_plant() {
        let monitored = || {
            controller(
                Mode::Estimate,
                Some(crate::control::KalmanFilter::adaptive(
                    crate::control::Model::Learned,
                )),
            )
            .with_sensor_monitor(crate::agent::sensor_monitor::SensorThresholds::never())
        };
        let mut c = PolicyCore::new(monitored(), None).continuous();
        let obs = |k: u32| {
            let v = |m: u32, a: f32| a * (k % m) as f32;
            [v(7, 0.001), v(3, 0.003), v(5, 0.002), v(11, 0.004)]
        };
        for k in 0..45 {
            c.observe(0, k, false, &obs(k)).unwrap();
        }
        let learnt = c
            .controller()
            .sensor_normal()
            .expect("learnt by reading 40");
        c.replace(monitored(), None);
        c.observe(0, 45, false, &obs(45)).unwrap();
        assert_eq!(c.controller().sensor_normal(), Some(learnt), "new settings");
        c.keep_sensor_at_restart();
        c.observe(1, 0, false, &obs(0)).unwrap();
        assert_eq!(
            c.controller().sensor_normal(),
            Some(learnt),
            "a restart not the plant's"
        );
        c.observe(2, 0, false, &obs(0)).unwrap();
        assert_eq!(c.controller().sensor_normal(), None, "the plant's restart");
    }

    #[test]
    fn the_rail_guard_acts_near_the_rails_end_in_every_controller_and_starts_afresh_with_the_plant()
    {
        let noise =
            crate::env::noise::NoiseModel::new(crate::env::noise::NoiseKind::Uniform, 0.1, 0)
                .unwrap();
        let filtered = || {
            controller(
                Mode::Estimate,
                Some(crate::control::KalmanFilter::new(
                    crate::control::Model::Nonlinear,
                    noise,
                )),
            )
        };
        let guard = crate::agent::rail_guard::RailGuard::new(1.0).unwrap();
        let mut c = PolicyCore::new(filtered(), None)
            .continuous()
            .on_rail(Some(guard));
        let near_the_end = [0.9f32, 0.0, 0.0, 0.0];
        let used = |c: &mut PolicyCore, episode, steps: std::ops::Range<u32>, obs: &[f32; 4]| {
            steps
                .map(|k| decided(c.observe(episode, k, false, obs).unwrap()).used)
                .collect::<Vec<_>>()
        };
        let first = used(&mut c, 0, 0..20, &near_the_end);
        assert!(first[15..].iter().all(|u| *u == Used::Rail), "{first:?}");
        // new settings: a new controller, still guarded
        c.replace(filtered(), None);
        let replaced = used(&mut c, 0, 20..40, &near_the_end);
        assert!(
            replaced[10..].iter().all(|u| *u == Used::Rail),
            "{replaced:?}"
        );
        // a reset of the plant (a new episode), the cart 0.3 m out: within the guard's
        // hysteresis (it hands back within 0.15 m), so only a guard started afresh lets the
        // networks act
        let restarted = used(&mut c, 1, 0..5, &[0.3, 0.0, 0.0, 0.0]);
        assert!(restarted.iter().all(|u| *u != Used::Rail), "{restarted:?}");
        // and without a guard, never
        let mut unguarded = PolicyCore::new(filtered(), None).continuous();
        let free = used(&mut unguarded, 0, 0..20, &near_the_end);
        assert!(free.iter().all(|u| *u != Used::Rail), "{free:?}");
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
