//! The pure cores behind the simulator and noise-injector nodes: a seeded sequence of CartPole
//! episodes stepped by commands that must answer the current step (lockstep), and per-episode
//! seeded observation noise. The offline evaluation runs on exactly these cores, so the ROS graph
//! built on them reproduces its returns.

use rand_chacha::ChaCha8Rng;

use crate::env::fault::{Fault, FaultState};
use crate::env::noise::NoiseModel;
use crate::env::{CartPole, Params, Plant, Step};
use crate::error::{Error, Result};
use crate::seeding::{stream, Stream};

/// What a command's (episode, step) means to the simulator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// It answers the current step: apply it.
    Apply,
    /// It answers a step no state has reached: a bad command.
    Future,
    /// It answers an earlier step (a duplicate answer to a re-sent state): ignore it.
    Stale,
    /// It answers the current step, but the episode has ended: ignore it.
    Ended,
}

/// The state the simulator publishes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimState {
    pub episode: u32,
    /// Environment steps taken in the episode before this state.
    pub step: u32,
    pub state: [f64; 4],
    pub terminated: bool,
    pub truncated: bool,
}

/// Episodes `0, 1, …` of CartPole; episode k starts from the reset stream of seed `seed_base + k`
/// (wrapping past `u64::MAX`). The plant's physics are Gymnasium's unless set otherwise
/// ([`SimCore::with_physics`]: model mismatch; drawn per episode from that seed's plant
/// stream, changed at a step).
#[derive(Debug, Clone)]
pub struct SimCore {
    seed_base: u64,
    episode: u32,
    env: CartPole,
    last: Option<Step>,
    plant: Plant,
    /// The plant the next episode runs ([`Self::set_plant`]), if it changes.
    plant_next: Option<Plant>,
    /// The episode's physics at its start.
    start_params: Params,
}

impl SimCore {
    /// Starts episode 0.
    pub fn new(seed_base: u64) -> Self {
        Self::starting_at(seed_base, 0)
    }

    /// Starts at `episode` (as if episodes `0..episode` had been run).
    pub fn starting_at(seed_base: u64, episode: u32) -> Self {
        Self::with_physics(seed_base, episode, Params::GYMNASIUM)
    }

    /// Starts at `episode` with the plant `plant` (the same start states whatever it is).
    pub fn with_physics(seed_base: u64, episode: u32, plant: impl Into<Plant>) -> Self {
        let plant = plant.into();
        let mut sim = Self {
            seed_base,
            episode,
            env: CartPole::with_params(plant.base),
            last: None,
            plant,
            plant_next: None,
            start_params: plant.base,
        };
        sim.start(episode);
        sim
    }

    fn start(&mut self, episode: u32) {
        self.episode = episode;
        if let Some(p) = self.plant_next.take() {
            self.plant = p;
        }
        let seed = self.seed_base.wrapping_add(u64::from(episode));
        self.start_params = self.plant.episode(seed);
        self.env.set_params(self.plant.at(self.start_params, 0));
        self.env.reset(&mut stream(seed, Stream::Reset));
        self.last = None;
    }

    /// The plant the next episode runs.
    pub fn plant(&self) -> Plant {
        self.plant_next.unwrap_or(self.plant)
    }

    /// Runs `plant` from the next episode on (the current one keeps its own).
    pub fn set_plant(&mut self, plant: Plant) {
        self.plant_next = Some(plant);
    }

    /// The plant's physics at the current step (what the next command moves).
    pub fn params(&self) -> Params {
        self.plant.at(self.start_params, self.env.steps())
    }

    /// The current state.
    pub fn current(&self) -> SimState {
        SimState {
            episode: self.episode,
            step: self.env.steps(),
            state: self.env.state(),
            terminated: self.last.is_some_and(|s| s.terminated),
            truncated: self.last.is_some_and(|s| s.truncated),
        }
    }

    /// How a command for (`episode`, `step`) relates to the current step — the one check of
    /// a command's timing, for [`SimCore::apply`] and the simulator node.
    pub fn classify(&self, episode: u32, step: u32) -> Verdict {
        let now = self.current();
        let key = (episode, step);
        if key > (now.episode, now.step) {
            Verdict::Future
        } else if key < (now.episode, now.step) {
            Verdict::Stale
        } else if now.terminated || now.truncated {
            Verdict::Ended
        } else {
            Verdict::Apply
        }
    }

    /// Applies `action` if the command answers the current `(episode, step)`; a stale or
    /// future command is an error that changes nothing.
    pub fn apply(&mut self, episode: u32, step: u32, action: usize) -> Result<Step> {
        let verdict = self.classify(episode, step);
        if verdict != Verdict::Apply {
            let now = self.current();
            return Err(Error::invalid(
                "command",
                format!(
                    "answers episode {episode} step {step}, but the simulator is at episode {} step {}{}",
                    now.episode,
                    now.step,
                    if verdict == Verdict::Ended { " (ended)" } else { "" }
                ),
            ));
        }
        self.env.set_params(self.params());
        let s = self.env.step(action);
        self.last = Some(s);
        Ok(s)
    }

    /// Starts the next episode (after the current one ended, or to abandon it); the index
    /// stays at `u32::MAX` once there (the commands refuse to start that close to it).
    pub fn next_episode(&mut self) {
        self.start(self.episode.saturating_add(1));
    }
}

/// Per-episode seeded noise and faults: episode k draws its white noise from the noise stream
/// of seed `seed_base + k` and its fault from that seed's fault stream.
#[derive(Debug, Clone)]
pub struct NoiseCore {
    model: NoiseModel,
    fault: Fault,
    seed_base: u64,
    episode: Option<u32>,
    rng: ChaCha8Rng,
    fault_rng: ChaCha8Rng,
    fault_state: FaultState,
}

impl NoiseCore {
    /// A noise injector for `model` (white noise only).
    pub fn new(model: NoiseModel, seed_base: u64) -> Self {
        Self::with_fault(model, Fault::none(), seed_base)
    }

    /// A noise injector for `model` and `fault`.
    pub fn with_fault(model: NoiseModel, fault: Fault, seed_base: u64) -> Self {
        Self {
            model,
            fault,
            seed_base,
            episode: None,
            rng: stream(seed_base, Stream::Noise),
            fault_rng: stream(seed_base, Stream::Fault),
            fault_state: FaultState::new(),
        }
    }

    /// Replaces the model (σ or kind changed at run time); the episode's stream continues.
    pub fn set_model(&mut self, model: NoiseModel) {
        self.model = model;
    }

    /// Replaces the fault (changed at run time); the episode's fault stream continues.
    pub fn set_fault(&mut self, fault: Fault) {
        self.fault = fault;
    }

    /// The model in use.
    pub fn model(&self) -> NoiseModel {
        self.model
    }

    /// The fault in use.
    pub fn fault(&self) -> Fault {
        self.fault
    }

    /// The perturbed copy of `s` (a new episode restarts the streams). Meant to see every step
    /// of an episode in order; joining an episode at step t > 0 (a restarted noise injector)
    /// first draws what steps `0..t` would have drawn, so the noise equals an uninterrupted
    /// run's as long as the model did not change during the episode (a stuck sensor's frozen
    /// value and a late sensor's past readings are the exceptions: the catch-up does not know
    /// the states it missed). The
    /// catch-up is bounded by the episode length (the wire boundary refuses larger steps).
    pub fn perturb(&mut self, s: &SimState) -> SimState {
        self.perturb_marked(s).0
    }

    /// Whether the observation last perturbed is lost (the `lost` fault): published to nobody,
    /// seen by nobody.
    pub fn lost(&self) -> bool {
        self.fault_state.lost()
    }

    /// [`NoiseCore::perturb`], and whether the observation differs from the truth by noise or
    /// a fault (the ground truth a detector is scored against).
    pub fn perturb_marked(&mut self, s: &SimState) -> (SimState, bool) {
        // A new episode, or its first step again (a simulator restarted at the same episode):
        // the episode's own streams from its start.
        if self.episode != Some(s.episode) || s.step == 0 {
            self.episode = Some(s.episode);
            let seed = self.seed_base.wrapping_add(u64::from(s.episode));
            self.rng = stream(seed, Stream::Noise);
            self.fault_rng = stream(seed, Stream::Fault);
            self.fault_state = FaultState::new();
            for t in 0..s.step.min(crate::env::MAX_EPISODE_STEPS) {
                self.draw(t, [0.0; 4]);
            }
            self.fault_state.forget_past();
        }
        let (state, corrupted) = self.draw(s.step, s.state);
        (SimState { state, ..*s }, corrupted)
    }

    /// Reading `t` of one continuous run from power-on (a robot's: no episodes, `t` counted in
    /// readings, the warm-up and the fault's onset from the first), and whether it is
    /// corrupted; [`Self::lost`] says whether the fault lost it. The streams are the seed
    /// base's, and nothing restarts them.
    pub fn continuous_reading(&mut self, t: u32, truth: [f64; 4]) -> ([f64; 4], bool) {
        self.draw(t, truth)
    }

    /// Step `t`'s observation of `truth` and whether it is corrupted (beyond the sensor's own
    /// noise σ₀, which every other reading carries). The white noise is drawn whatever the
    /// fault does, so its stream does not depend on the fault.
    fn draw(&mut self, t: u32, truth: [f64; 4]) -> ([f64; 4], bool) {
        let noisy = self.model.apply(t, truth, &mut self.rng);
        let normal = self.model.baseline_reading(truth, &mut self.rng);
        let onset = self.model.warmup();
        self.fault_state
            .begin_step(&self.fault, t, onset, &mut self.fault_rng);
        let noise_on = self.model.is_noisy_step(t) && self.fault_state.noise_on(&self.fault);
        let seen: [f64; 4] = std::array::from_fn(|i| {
            if noise_on && self.fault.noise_reaches(i) {
                noisy[i]
            } else {
                normal[i]
            }
        });
        let (out, changed) = self
            .fault_state
            .apply(&self.fault, seen, &mut self.fault_rng);
        (out, changed || noise_on)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seeding::{stream, Stream};

    /// A robot's reading stream: the warm-up clean, then the fault on top of the noise from its
    /// onset, the white noise the same stream whatever the fault, and a lost reading said so.
    #[test]
    fn a_continuous_stream_carries_the_fault_from_its_onset_and_says_what_it_lost() {
        let model = NoiseModel::new(crate::env::noise::NoiseKind::Uniform, 0.1, 5).unwrap();
        let bias: Fault = "bias:offset=0.5,dims=theta".parse().unwrap();
        let (mut plain, mut biased) = (
            NoiseCore::new(model, 7),
            NoiseCore::with_fault(model, bias, 7),
        );
        for t in 0..40u32 {
            let truth = [0.1, 0.2, 0.3, 0.4];
            let (a, noisy) = plain.continuous_reading(t, truth);
            let (b, corrupted) = biased.continuous_reading(t, truth);
            assert_eq!(noisy, t >= 5, "t {t}");
            assert_eq!(corrupted, t >= 5, "t {t}");
            let want = if t >= 5 { a[2] + 0.5 } else { a[2] };
            assert_eq!((b[0], b[1], b[3]), (a[0], a[1], a[3]), "t {t}");
            assert!(
                (b[2] - want).abs() < 1e-12,
                "t {t}: {} against {want}",
                b[2]
            );
        }
        let lost: Fault = "lost:p=1".parse().unwrap();
        let mut core = NoiseCore::with_fault(model, lost, 7);
        core.continuous_reading(0, [0.0; 4]);
        assert!(!core.lost(), "before the onset nothing is lost");
        for t in 5..10 {
            core.continuous_reading(t, [0.0; 4]);
            assert!(core.lost(), "t {t}");
        }
    }

    /// A plant set during an episode runs from the next one on; the current keeps its own.
    #[test]
    fn a_plant_set_runs_from_the_next_episode() {
        let mut sim = SimCore::new(3);
        let short = Plant::from(Params::parse("length=0.3").unwrap());
        sim.set_plant(short);
        assert_eq!(sim.params(), Params::GYMNASIUM);
        assert_eq!(sim.plant(), short);
        sim.next_episode();
        assert_eq!(sim.params(), short.base);
    }

    #[test]
    fn stale_and_future_commands_change_nothing() {
        let mut sim = SimCore::new(0);
        assert_eq!(sim.classify(0, 0), Verdict::Apply);
        assert_eq!(sim.classify(0, 1), Verdict::Future);
        assert_eq!(sim.classify(1, 0), Verdict::Future);
        let s0 = sim.current();
        assert!(sim.apply(0, 1, 1).is_err());
        assert!(sim.apply(1, 0, 1).is_err());
        assert_eq!(sim.current(), s0);
        sim.apply(0, 0, 1).unwrap();
        assert_eq!(sim.classify(0, 0), Verdict::Stale);
        let e = sim.apply(0, 0, 1).unwrap_err().to_string();
        assert!(e.contains("episode 0 step 1"), "{e}");
    }

    #[test]
    fn an_ended_episode_takes_no_more_commands_until_the_next_starts() {
        let mut sim = SimCore::new(3);
        let mut step = 0;
        while !sim.apply(0, step, 1).unwrap().terminated {
            step += 1;
        }
        assert!(sim.current().terminated);
        assert_eq!(sim.classify(0, step + 1), Verdict::Ended);
        assert!(sim.apply(0, step + 1, 1).is_err());
        sim.next_episode();
        let s = sim.current();
        assert_eq!((s.episode, s.step, s.terminated), (1, 0, false));
    }

    #[test]
    fn episodes_start_from_their_own_seed() {
        let mut a = SimCore::new(10);
        a.next_episode();
        assert_eq!(a.current().state, SimCore::new(11).current().state);
    }

    #[test]
    fn a_noise_injector_joining_mid_episode_draws_what_an_uninterrupted_one_would() {
        let model = NoiseModel::new(crate::env::noise::NoiseKind::Gaussian, 0.2, 3).unwrap();
        let at = |step| SimState {
            episode: 1,
            step,
            state: [0.5; 4],
            terminated: false,
            truncated: false,
        };
        let mut full = NoiseCore::new(model, 9);
        let seen: Vec<SimState> = (0..10).map(|t| full.perturb(&at(t))).collect();
        let mut late = NoiseCore::new(model, 9);
        assert_eq!(late.perturb(&at(6)), seen[6]);
        assert_eq!(late.perturb(&at(7)), seen[7]);
        let mut sim = SimCore::starting_at(9, 1);
        assert_eq!(sim.current().state, SimCore::new(10).current().state);
        sim.next_episode();
        assert_eq!(sim.current().episode, 2);
    }

    #[test]
    fn a_restarted_late_sensor_reports_the_present_not_the_catch_up_s_zero_states() {
        use crate::env::fault::Fault;
        let model = NoiseModel::new(crate::env::noise::NoiseKind::Uniform, 0.0, 0).unwrap();
        let late = Fault::parse("late:steps=2").unwrap();
        let at = |step: u32| SimState {
            episode: 0,
            step,
            state: [0.25 + f64::from(step), -0.5, 0.01, 0.125],
            terminated: false,
            truncated: false,
        };
        // joined at step 100 (a restarted injector): the present, then the past again
        let mut core = NoiseCore::with_fault(model, late, 4);
        assert_eq!(core.perturb(&at(100)).state, at(100).state);
        assert_eq!(core.perturb(&at(101)).state, at(100).state);
        assert_eq!(core.perturb(&at(102)).state, at(100).state);
        assert_eq!(core.perturb(&at(103)).state, at(101).state);
    }

    #[test]
    fn faults_leave_the_white_noise_stream_alone_and_mark_what_they_corrupt() {
        use crate::env::fault::Fault;
        let model = NoiseModel::new(crate::env::noise::NoiseKind::Uniform, 0.3, 5).unwrap();
        let at = |step| SimState {
            episode: 0,
            step,
            state: [0.25, -0.5, 0.01, 0.125],
            terminated: false,
            truncated: false,
        };
        // no fault: bit for bit the model's own draws, corrupted exactly from the warm-up on
        let mut plain = NoiseCore::new(model, 4);
        let mut rng = stream(4, Stream::Noise);
        for t in 0..60 {
            let (seen, corrupted) = plain.perturb_marked(&at(t));
            assert_eq!(seen.state, model.apply(t, at(t).state, &mut rng), "t = {t}");
            assert_eq!(corrupted, t >= 5);
        }
        // bursts: the same noise where a burst is on, the truth elsewhere, marked so
        let mut bursts =
            NoiseCore::with_fault(model, Fault::parse("bursts:on=5,off=5").unwrap(), 4);
        let mut rng = stream(4, Stream::Noise);
        let (mut on, mut off) = (0, 0);
        for t in 0..400 {
            let noisy = model.apply(t, at(t).state, &mut rng);
            let (seen, corrupted) = bursts.perturb_marked(&at(t));
            if corrupted {
                assert_eq!(seen.state, noisy, "t = {t}");
                on += 1;
            } else {
                assert_eq!(seen.state, at(t).state, "t = {t}");
                off += usize::from(t >= 5);
            }
        }
        assert!(
            on > 100 && off > 100,
            "{on} noisy, {off} clean after the warm-up"
        );
        // a fault at σ = 0 still corrupts from the warm-up on
        let clean = NoiseModel::new(crate::env::noise::NoiseKind::Uniform, 0.0, 5).unwrap();
        let mut bias =
            NoiseCore::with_fault(clean, Fault::parse("bias:offset=0.5,dims=x").unwrap(), 4);
        let (seen, corrupted) = bias.perturb_marked(&at(7));
        assert!(corrupted && seen.state[0] == 0.75 && seen.state[1..] == at(7).state[1..]);
        assert!(!bias.perturb_marked(&at(0)).1);
    }

    #[test]
    fn a_plant_change_moves_the_state_otherwise_from_its_step_on() {
        let change = crate::env::plant::Change::parse("step=250,length=0.75").unwrap();
        let plant = Plant {
            change: Some(change),
            ..Plant::default()
        };
        let (mut a, mut b) = (SimCore::new(3), SimCore::with_physics(3, 0, plant));
        for step in 0..252u32 {
            assert_eq!(a.current().state, b.current().state, "step {step}");
            assert_eq!(b.params().length, if step < 250 { 0.5 } else { 0.75 });
            // a fixed pattern of pushes keeps both apart from the policy
            let action = usize::from(step % 3 == 0);
            if a.apply(0, step, action).unwrap().terminated {
                return; // fell before the change: a fixed pattern may; nothing to compare
            }
            b.apply(0, step, action).unwrap();
            if step == 250 {
                assert_ne!(a.current().state, b.current().state, "after the change");
            }
        }
    }

    #[test]
    fn a_plant_with_other_physics_starts_alike_and_moves_otherwise() {
        let long = Params::parse("length=0.65").unwrap();
        let (mut a, mut b) = (SimCore::new(3), SimCore::with_physics(3, 0, long));
        assert_eq!(a.current().state, b.current().state);
        let (sa, sb) = (a.apply(0, 0, 1).unwrap(), b.apply(0, 0, 1).unwrap());
        assert_ne!(sa.obs, sb.obs);
        assert_eq!(sa.obs, {
            let mut e = CartPole::new();
            e.reset_to(SimCore::new(3).current().state);
            e.step(1).obs
        });
    }

    #[test]
    fn noise_restarts_per_episode_and_is_reproducible() {
        let model = NoiseModel::new(crate::env::noise::NoiseKind::Uniform, 0.3, 0).unwrap();
        let s = SimState {
            episode: 2,
            step: 5,
            state: [0.0; 4],
            terminated: false,
            truncated: false,
        };
        let mut n = NoiseCore::new(model, 7);
        let first = n.perturb(&s);
        assert_ne!(first.state, s.state);
        assert_ne!(n.perturb(&s).state, first.state); // the stream moves on within an episode
        assert_eq!(NoiseCore::new(model, 7).perturb(&s), first);
        assert_eq!(
            NoiseCore::new(model, 5)
                .perturb(&SimState { episode: 4, ..s })
                .state,
            first.state
        );
    }
}
