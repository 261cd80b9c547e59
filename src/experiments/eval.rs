//! Evaluation rollouts: an actor (a greedy network, the IPIV controller, or a reference LQR) on (optionally
//! noisy) CartPole episodes, one episode per seed, each seed giving its own reset and noise
//! streams so that every method sees the same start state and the same noise sequence.

use crate::agent::selection::Used;
use crate::agent::{PiController, Policy};
use crate::control::{NisMonitor, ReferenceController};
use crate::env::fault::Fault;
use crate::env::noise::NoiseModel;
use crate::env::sim::{NoiseCore, SimCore};
use crate::env::Plant;
use crate::env::OBS_DIM;
use crate::error::Result;

/// What an actor did in one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Act {
    pub action: usize,
    /// The step was flagged by the intervals (always false for actors without intervals).
    pub flagged: bool,
    /// The detector itself fired this step (a flag can also be held from an earlier firing).
    pub fired: bool,
    /// The action came from the mode's alternative (rolling, backup, estimate; see
    /// [`crate::agent::selection::is_alternative`]).
    pub alternative: bool,
    /// Which mechanism chose the action (None for plain networks and the reference controllers).
    pub used: Option<Used>,
    pub invalid_input: bool,
    /// The plant flag ("the plant is not the model": the learned filter's coefficients have
    /// moved), for actors whose filter learns its model.
    pub plant_flagged: Option<bool>,
}

impl Act {
    /// An action from an actor without intervals (a network alone, a filtered network, a
    /// reference controller): never flagged, never an alternative.
    pub fn plain(action: usize, invalid_input: bool) -> Self {
        Self {
            action,
            flagged: false,
            fired: false,
            alternative: false,
            used: None,
            invalid_input,
            plant_flagged: None,
        }
    }

    /// With the plant flag of `filter`'s belief.
    fn with_plant(mut self, filter: Option<&crate::control::KalmanFilter>) -> Self {
        self.plant_flagged = filter.and_then(|f| f.plant_belief()).map(|b| b.departs());
        self
    }
}

/// Anything that maps observations to actions over an episode.
pub trait Actor {
    /// Starts a new episode.
    fn reset(&mut self);
    /// Acts on the observation of step `step` of the episode.
    fn act(&mut self, step: u32, obs: &[f32; OBS_DIM]) -> Result<Act>;
    /// Step `step` passed without an observation (lost): no action is asked for (the plant
    /// holds the last one); a filter predicts through it.
    fn missed(&mut self, step: u32);
    /// The plant's physics this step: told only to the oracle (every other actor ignores it).
    fn told_plant(&mut self, _params: &crate::env::Params) {}
}

impl Actor for Policy {
    fn reset(&mut self) {}

    fn missed(&mut self, _step: u32) {}

    fn act(&mut self, _step: u32, obs: &[f32; OBS_DIM]) -> Result<Act> {
        let d = Policy::act(self, obs)?;
        Ok(Act::plain(d.action, d.invalid_input))
    }
}

impl Actor for PiController {
    fn reset(&mut self) {
        PiController::reset(self);
    }

    fn missed(&mut self, step: u32) {
        PiController::missed(self, step);
    }

    fn act(&mut self, step: u32, obs: &[f32; OBS_DIM]) -> Result<Act> {
        let (d, invalid_input) = self.decide(step, obs)?;
        Ok(Act {
            action: d.action,
            flagged: d.flagged,
            // a firing that flags: one vetoed as a clean sensor's detects nothing, unless it
            // falls within the hold of an earlier unvetoed one (the diagnostics carry no veto:
            // the monitor reads the same from them)
            fired: d.fired && d.flagged,
            alternative: d.alternative(),
            used: Some(d.used),
            invalid_input,
            plant_flagged: d.plant.map(|b| b.departs()),
        })
    }
}

/// A network acting on a Kalman filter's estimate of the state (the filter told the noise).
#[derive(Debug, Clone)]
pub struct FilteredPolicy {
    pub policy: Policy,
    pub filter: crate::control::KalmanFilter,
}

impl Actor for FilteredPolicy {
    fn reset(&mut self) {
        self.filter.reset();
    }

    fn missed(&mut self, step: u32) {
        self.filter.missed(step);
    }

    fn act(&mut self, step: u32, obs: &[f32; OBS_DIM]) -> Result<Act> {
        let e = self.filter.observe(step, obs);
        let d = self.policy.act(&e.state.map(|v| v as f32))?;
        self.filter.applied(crate::env::Physics::force(d.action));
        Ok(Act::plain(d.action, obs.iter().any(|v| !v.is_finite())).with_plant(Some(&self.filter)))
    }
}

impl Actor for ReferenceController {
    fn reset(&mut self) {
        ReferenceController::reset(self);
    }

    fn missed(&mut self, step: u32) {
        ReferenceController::missed(self, step);
    }

    fn told_plant(&mut self, params: &crate::env::Params) {
        ReferenceController::told_plant(self, params);
    }

    fn act(&mut self, step: u32, obs: &[f32; OBS_DIM]) -> Result<Act> {
        let (action, _) = ReferenceController::act(self, step, obs);
        Ok(Act::plain(action, obs.iter().any(|v| !v.is_finite())).with_plant(self.filter()))
    }
}

/// A detector's flags in one episode, split at the noise onset (the first noisy observation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FlagCounts {
    /// Steps before the onset (all of them without noise) and how many of those flagged:
    /// false alarms.
    pub clean_steps: u32,
    pub clean_flagged: u32,
    /// Steps from the onset on, and how many of those flagged.
    pub noisy_steps: u32,
    pub noisy_flagged: u32,
    /// Steps from the onset to the detector's first firing at or after it (0: on the first
    /// noisy step) — firing, not a flag held over from a false alarm before the onset; None
    /// without noise, without a firing after the onset, or if it ended before.
    pub delay: Option<u32>,
}

impl FlagCounts {
    /// Counts step `t`'s plant flag against its ground truth: whether the plant `params` that
    /// ran then differs from the training plant (its linearised coefficients beyond
    /// [`crate::control::kalman::PLANT_TOLERANCE`]); `onset` is the first step on another plant
    /// so far, updated here (the delay runs from it). Offline and the monitor both score so.
    pub fn count_plant_step(
        &mut self,
        onset: &mut Option<u32>,
        t: u32,
        flagged: bool,
        params: &crate::env::Params,
    ) {
        let differs =
            crate::control::identify::differs(params, crate::control::kalman::PLANT_TOLERANCE);
        if differs && onset.is_none() {
            *onset = Some(t);
        }
        self.count_step(flagged, flagged, differs, onset.map(|o| t - o));
    }

    /// Counts step `t`'s flag against `onset` (None: no noise in the episode), where the flag
    /// is the detector's own firing (no hold).
    pub fn count(&mut self, t: u32, flagged: bool, onset: Option<u32>) {
        self.count_held(t, flagged, flagged, onset);
    }

    /// Counts step `t`: `flagged` as published (held), `fired` whether the detector itself
    /// fired this step.
    pub fn count_held(&mut self, t: u32, flagged: bool, fired: bool, onset: Option<u32>) {
        let since = onset.filter(|&o| t >= o).map(|o| t - o);
        self.count_step(flagged, fired, since.is_some(), since);
    }

    /// Counts one step against the ground truth: `corrupted` whether its observation differed
    /// from the truth (noise or a fault: a clean step's flag is a false alarm, also between
    /// bursts), `since_onset` the steps since the episode's first corrupted observation.
    pub fn count_step(
        &mut self,
        flagged: bool,
        fired: bool,
        corrupted: bool,
        since_onset: Option<u32>,
    ) {
        if corrupted {
            self.noisy_steps += 1;
            self.noisy_flagged += u32::from(flagged);
        } else {
            self.clean_steps += 1;
            self.clean_flagged += u32::from(flagged);
        }
        if let Some(d) = since_onset {
            // detection is a firing on a corrupted step (not a false alarm between bursts)
            if fired && corrupted && self.delay.is_none() {
                self.delay = Some(d);
            }
        }
    }

    /// The counts of a sequence of (step, flagged, fired).
    pub fn of(flags: impl IntoIterator<Item = (u32, bool, bool)>, onset: Option<u32>) -> Self {
        let mut c = Self::default();
        for (t, f, fired) in flags {
            c.count_held(t, f, fired, onset);
        }
        c
    }
}

/// The step of the first noisy observation under `noise`, if it has noise.
pub fn onset(noise: &NoiseModel) -> Option<u32> {
    noise.onset()
}

/// What an episode runs under: the observation noise, a sensor fault and the plant (fixed,
/// drawn per episode, changed at a step; which the controllers and their filters are not
/// told).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Conditions {
    pub noise: NoiseModel,
    pub fault: Fault,
    pub physics: Plant,
}

impl From<NoiseModel> for Conditions {
    fn from(noise: NoiseModel) -> Self {
        Self {
            noise,
            fault: Fault::none(),
            physics: Plant::default(),
        }
    }
}

/// What one evaluation episode produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeOutcome {
    /// The undiscounted return (= steps survived, at most 500).
    pub ret: f64,
    pub steps: u32,
    /// Steps decided on an observation: all but the lost ones (the flag shares' denominator;
    /// in a monitored run, the steps whose decision came in).
    pub decided: u32,
    /// Steps the intervals flagged.
    pub flagged_steps: u32,
    /// Step index of the first flagged step, if any.
    pub first_flag: Option<u32>,
    /// Steps whose action came from the mode's alternative (rolling average, backup network,
    /// state estimate; IPIV-DQN in the hybrid).
    pub alternative_steps: u32,
    /// Steps at which the observation had a non-finite component.
    pub invalid_inputs: u32,
    /// Steps the plant flag was up ("the plant is not the model"; 0 for actors whose filter
    /// does not learn its model).
    pub plant_flagged_steps: u32,
    /// The intervals' flags against the noise onset.
    pub flags: FlagCounts,
    /// The model-based reference detector's flags on the same observations, when run.
    pub nis: Option<FlagCounts>,
    /// The plant flag against its ground truth (the plant differs from the training one by
    /// more than [`crate::control::kalman::PLANT_TOLERANCE`] in a linearised coefficient),
    /// the delay from the first step it differs; for actors whose filter learns its model.
    pub plant: Option<FlagCounts>,
}

/// Runs one episode of `actor` under `noise`; the seed fixes the start state and the noise.
/// It drives the same cores as the simulator and noise-injector nodes ([`SimCore`],
/// [`NoiseCore`]), so the ROS graph in lockstep reproduces these returns.
pub fn run_episode(actor: &mut dyn Actor, noise: &NoiseModel, seed: u64) -> Result<EpisodeOutcome> {
    run_episode_with(actor, noise, seed, None)
}

/// [`run_episode`], with the model-based reference detector (a [`NisMonitor`] flagging when
/// the NIS exceeds the threshold) watching the same observations and actions.
pub fn run_episode_with(
    actor: &mut dyn Actor,
    noise: &NoiseModel,
    seed: u64,
    nis_threshold: Option<f64>,
) -> Result<EpisodeOutcome> {
    run_episode_in(actor, &Conditions::from(*noise), seed, nis_threshold)
}

/// [`run_episode_with`] under a fault and other physics; flags are counted against each step's
/// ground truth (was the observation corrupted), the delay from the first corrupted one.
pub fn run_episode_in(
    actor: &mut dyn Actor,
    conditions: &Conditions,
    seed: u64,
    nis_threshold: Option<f64>,
) -> Result<EpisodeOutcome> {
    run_episode_under(actor, conditions, seed, nis_threshold, None)
}

/// `attacker`'s observation of `seen` (none when it was lost: nothing reaches anybody, and a
/// pipeline attack's copy predicts through it); whether the step counts as attacked.
fn attack(
    attacker: Option<&mut crate::agent::attack::Attacker>,
    noise: &NoiseCore,
    seed: u64,
    seen: &mut crate::env::sim::SimState,
) -> Result<bool> {
    let Some(a) = attacker else {
        return Ok(false);
    };
    if noise.lost() {
        a.missed(seed, seen.step);
        return Ok(false);
    }
    seen.state = a.observe(seed, seen.step, &seen.state)?;
    Ok(seen.step >= a.from_step())
}

/// [`run_episode_in`] with an `attacker` making the observations from its first step on (an
/// attacked observation is a corrupted one, the ground truth its flags are scored against).
pub fn run_episode_under(
    actor: &mut dyn Actor,
    conditions: &Conditions,
    seed: u64,
    nis_threshold: Option<f64>,
    mut attacker: Option<&mut crate::agent::attack::Attacker>,
) -> Result<EpisodeOutcome> {
    let mut onset: Option<u32> = None;
    let mut sim = SimCore::with_physics(seed, 0, conditions.physics);
    let mut noise = NoiseCore::with_fault(conditions.noise, conditions.fault, seed);
    let mut nis = nis_threshold.map(|t| (NisMonitor::new(), t, FlagCounts::default()));
    actor.reset();
    let mut out = EpisodeOutcome {
        ret: 0.0,
        steps: 0,
        decided: 0,
        flagged_steps: 0,
        first_flag: None,
        alternative_steps: 0,
        invalid_inputs: 0,
        plant_flagged_steps: 0,
        flags: FlagCounts::default(),
        nis: None,
        plant: None,
    };
    let mut plant_onset: Option<u32> = None;
    // The oracle is told the plant that moves the state next (so it predicts each transition
    // with the physics that made it; its gain follows one step after a change).
    actor.told_plant(&sim.params());
    // The action the plant holds when an observation is lost (the simulator's real-time rule:
    // the last command; 0 before any).
    let mut held = 0;
    loop {
        let (mut seen, mut corrupted) = noise.perturb_marked(&sim.current());
        corrupted |= attack(attacker.as_deref_mut(), &noise, seed, &mut seen)?;
        if corrupted && onset.is_none() {
            onset = Some(seen.step);
        }
        let action = if noise.lost() {
            // Nobody sees this step: no decision and no flag to score; a filter predicts.
            actor.missed(seen.step);
            if let Some((m, _, _)) = nis.as_mut() {
                m.observe(&[f32::NAN; 4]);
                m.applied(crate::env::Physics::force(held));
            }
            held
        } else {
            let since = onset.map(|o| seen.step - o);
            let obs = seen.state.map(|v| v as f32);
            let a = actor.act(seen.step, &obs)?;
            out.flags.count_step(a.flagged, a.fired, corrupted, since);
            if let Some(flag) = a.plant_flagged {
                out.plant_flagged_steps += u32::from(flag);
                out.plant
                    .get_or_insert_with(FlagCounts::default)
                    .count_plant_step(&mut plant_onset, seen.step, flag, &sim.params());
            }
            if let Some((m, threshold, counts)) = nis.as_mut() {
                let flagged = m.observe(&obs).is_some_and(|v| v > *threshold);
                counts.count_step(flagged, flagged, corrupted, since);
                m.applied(crate::env::Physics::force(a.action));
                out.nis = Some(*counts);
            }
            out.decided += 1;
            out.invalid_inputs += u32::from(a.invalid_input);
            if a.flagged {
                out.flagged_steps += 1;
                out.first_flag.get_or_insert(seen.step);
            }
            out.alternative_steps += u32::from(a.alternative);
            a.action
        };
        held = action;
        actor.told_plant(&sim.params());
        let step = sim.apply(seen.episode, seen.step, action)?;
        out.ret += f64::from(step.reward);
        out.steps += 1;
        if step.terminated || step.truncated {
            return Ok(out);
        }
    }
}

/// One episode of the IPIV controller under `noise`, every decision kept (for the report's
/// interval-width figures).
pub fn trace_episode(
    controller: &mut PiController,
    noise: &NoiseModel,
    seed: u64,
) -> Result<Vec<crate::agent::selection::Decision>> {
    Ok(
        trace_episode_in(controller, &Conditions::from(*noise), seed)?
            .into_iter()
            .map(|t| t.decision)
            .collect(),
    )
}

/// One decided step of a traced episode.
#[derive(Debug, Clone, Copy)]
pub struct TracedStep {
    pub step: u32,
    pub decision: crate::agent::selection::Decision,
    /// The observation the controller decided on.
    pub observed: [f32; OBS_DIM],
    /// Whether the observation differed from the true state (noise or a fault).
    pub corrupted: bool,
    /// Steps since the episode's first corrupted observation, if there was one.
    pub since_onset: Option<u32>,
    /// The observation had a non-finite component (the policy flags such a step whatever its
    /// statistic).
    pub invalid_input: bool,
}

/// [`trace_episode`] under a fault and other physics: every decided step with its ground
/// truth, as [`run_episode_in`] scores it (a lost observation is no decided step; the plant
/// holds the last command).
pub fn trace_episode_in(
    controller: &mut PiController,
    conditions: &Conditions,
    seed: u64,
) -> Result<Vec<TracedStep>> {
    trace_episode_under(controller, conditions, seed, None)
}

/// [`trace_episode_in`] with an `attacker` making the observations (as [`run_episode_under`]).
pub fn trace_episode_under(
    controller: &mut PiController,
    conditions: &Conditions,
    seed: u64,
    mut attacker: Option<&mut crate::agent::attack::Attacker>,
) -> Result<Vec<TracedStep>> {
    let mut sim = SimCore::with_physics(seed, 0, conditions.physics);
    let mut noise = NoiseCore::with_fault(conditions.noise, conditions.fault, seed);
    controller.reset();
    let (mut out, mut onset, mut held) = (Vec::new(), None::<u32>, 0);
    loop {
        let (mut seen, mut corrupted) = noise.perturb_marked(&sim.current());
        corrupted |= attack(attacker.as_deref_mut(), &noise, seed, &mut seen)?;
        if corrupted && onset.is_none() {
            onset = Some(seen.step);
        }
        let action = if noise.lost() {
            controller.missed(seen.step);
            held
        } else {
            let observed = seen.state.map(|v| v as f32);
            let (d, invalid_input) = controller.decide(seen.step, &observed)?;
            out.push(TracedStep {
                step: seen.step,
                decision: d,
                observed,
                corrupted,
                since_onset: onset.map(|o| seen.step - o),
                invalid_input,
            });
            d.action
        };
        held = action;
        let step = sim.apply(seen.episode, seen.step, action)?;
        if step.terminated || step.truncated {
            return Ok(out);
        }
    }
}

/// The returns of any `actor` over `seeds`, one episode each.
pub fn actor_returns(
    actor: &mut dyn Actor,
    noise: &NoiseModel,
    seeds: impl IntoIterator<Item = u64>,
) -> Result<Vec<f64>> {
    seeds
        .into_iter()
        .map(|s| run_episode(actor, noise, s).map(|o| o.ret))
        .collect()
}

/// The returns of a greedy `policy` over `seeds`, one episode each.
pub fn returns(
    policy: &Policy,
    noise: &NoiseModel,
    seeds: impl IntoIterator<Item = u64>,
) -> Result<Vec<f64>> {
    let mut actor = policy.clone();
    seeds
        .into_iter()
        .map(|s| run_episode(&mut actor, noise, s).map(|o| o.ret))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::QNetwork;
    use crate::config::{Algo, Config};
    use crate::seeding::{stream, Stream};
    use candle_nn::VarMap;

    #[test]
    fn the_same_seed_gives_the_same_episode() {
        let cfg = Config::for_algo(Algo::Vanilla);
        let net = QNetwork::new(&cfg, &VarMap::new(), &mut stream(1, Stream::Init)).unwrap();
        let p = Policy::new(net);
        let noise = NoiseModel::new(crate::env::noise::NoiseKind::Uniform, 0.2, 0).unwrap();
        let a = returns(&p, &noise, 0..5).unwrap();
        assert_eq!(a, returns(&p, &noise, 0..5).unwrap());
        assert!(a.iter().all(|r| (1.0..=500.0).contains(r)));
    }
}
