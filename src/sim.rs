//! The pure cores behind the simulator and noise-injector nodes: a seeded sequence of CartPole
//! episodes stepped by commands that must answer the current step (lockstep), and per-episode
//! seeded observation noise. The offline evaluation runs on exactly these cores, so the ROS graph
//! built on them reproduces its returns.

use rand_chacha::ChaCha8Rng;

use crate::env::{CartPole, Step};
use crate::error::{Error, Result};
use crate::noise::NoiseModel;
use crate::seeding::{stream, Stream};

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
/// (wrapping past `u64::MAX`).
#[derive(Debug, Clone)]
pub struct SimCore {
    seed_base: u64,
    episode: u32,
    env: CartPole,
    last: Option<Step>,
}

impl SimCore {
    /// Starts episode 0.
    pub fn new(seed_base: u64) -> Self {
        Self::starting_at(seed_base, 0)
    }

    /// Starts at `episode` (as if episodes `0..episode` had been run).
    pub fn starting_at(seed_base: u64, episode: u32) -> Self {
        let mut sim = Self {
            seed_base,
            episode,
            env: CartPole::new(),
            last: None,
        };
        sim.start(episode);
        sim
    }

    fn start(&mut self, episode: u32) {
        self.episode = episode;
        self.env.reset(&mut stream(
            self.seed_base.wrapping_add(u64::from(episode)),
            Stream::Reset,
        ));
        self.last = None;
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

    /// Applies `action` if the command answers the current `(episode, step)`; a stale or
    /// future command is an error that changes nothing.
    pub fn apply(&mut self, episode: u32, step: u32, action: usize) -> Result<Step> {
        let now = self.current();
        if (episode, step) != (now.episode, now.step) || now.terminated || now.truncated {
            return Err(Error::invalid(
                "command",
                format!(
                    "answers episode {episode} step {step}, but the simulator is at episode {} step {}{}",
                    now.episode,
                    now.step,
                    if now.terminated || now.truncated { " (ended)" } else { "" }
                ),
            ));
        }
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

/// Per-episode seeded noise: episode k draws from the noise stream of seed `seed_base + k`.
#[derive(Debug, Clone)]
pub struct NoiseCore {
    model: NoiseModel,
    seed_base: u64,
    episode: Option<u32>,
    rng: ChaCha8Rng,
}

impl NoiseCore {
    /// A noise injector for `model`.
    pub fn new(model: NoiseModel, seed_base: u64) -> Self {
        Self {
            model,
            seed_base,
            episode: None,
            rng: stream(seed_base, Stream::Noise),
        }
    }

    /// Replaces the model (σ or kind changed at run time); the episode's stream continues.
    pub fn set_model(&mut self, model: NoiseModel) {
        self.model = model;
    }

    /// The model in use.
    pub fn model(&self) -> NoiseModel {
        self.model
    }

    /// The perturbed copy of `s` (a new episode restarts the stream). Meant to see every step
    /// of an episode in order; joining an episode at step t > 0 (a restarted noise injector)
    /// first draws what steps `0..t` would have drawn, so the noise equals an uninterrupted
    /// run's as long as the model did not change during the episode. The catch-up is bounded
    /// by the episode length (the wire boundary refuses larger steps).
    pub fn perturb(&mut self, s: &SimState) -> SimState {
        // A new episode, or its first step again (a simulator restarted at the same episode):
        // the episode's own stream from its start.
        if self.episode != Some(s.episode) || s.step == 0 {
            self.episode = Some(s.episode);
            self.rng = stream(
                self.seed_base.wrapping_add(u64::from(s.episode)),
                Stream::Noise,
            );
            for t in 0..s.step.min(crate::env::MAX_EPISODE_STEPS) {
                self.model.apply(t, [0.0; 4], &mut self.rng);
            }
        }
        SimState {
            state: self.model.apply(s.step, s.state, &mut self.rng),
            ..*s
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stale_and_future_commands_change_nothing() {
        let mut sim = SimCore::new(0);
        let s0 = sim.current();
        assert!(sim.apply(0, 1, 1).is_err());
        assert!(sim.apply(1, 0, 1).is_err());
        assert_eq!(sim.current(), s0);
        sim.apply(0, 0, 1).unwrap();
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
        let model = NoiseModel::new(crate::noise::NoiseKind::Gaussian, 0.2, 3).unwrap();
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
    fn noise_restarts_per_episode_and_is_reproducible() {
        let model = NoiseModel::new(crate::noise::NoiseKind::Uniform, 0.3, 0).unwrap();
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
