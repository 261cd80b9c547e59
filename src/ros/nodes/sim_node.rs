//! The simulator node: publishes the true CartPole state on `/cartpole/state`, applies the
//! commands from `/cartpole/command`, and starts the next seeded episode when one ends — on a
//! lockstep clock (the next state as soon as the command answering this one arrives; re-sent
//! while none does, so the simulator holds) or a real-time one (a step every period; a late
//! command is a deadline miss and the last one is held): [`SimClock`]. A bad command is logged
//! and rejected, a stale one changes nothing. A restarted simulator starts again at
//! `start_episode`.

use std::path::PathBuf;
use std::time::Duration;

use crate::env::sim::SimCore;
use crate::error::{Error, Result};
use crate::ros::framework::context::DdsOptions;
use crate::ros::framework::node::{Identity, NodeSkeleton};
use crate::ros::nodes::sim_clock::{Clock, SimClock, SimSummary};
use crate::ros::nodes::sim_health::{sim_report, SimHealth};
use crate::ros::nodes::sim_loop::SimLoop;
use crate::wire::msgs::{CartPoleState, Command};
use crate::wire::topics;

/// The simulator's parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// Start unconfigured (a managed lifecycle node) instead of active.
    pub managed: bool,
    pub dds: DdsOptions,
    /// Episode k starts from the reset stream of seed `seed_base + k`.
    pub seed_base: u64,
    pub start_episode: u32,
    /// Stop after this many episodes (None: run until stopped).
    pub episodes: Option<u32>,
    pub clock: Clock,
    /// The plant (Gymnasium's unless a run studies model mismatch: other constants, drawn per
    /// episode, changed at a step).
    pub physics: crate::env::Plant,
    /// Matched `/cartpole/state` readers to wait for before the first step.
    pub readers: usize,
    /// Real-time: start the clock only once this many periods in a row have each seen a
    /// command answer the first state (re-sent every period until then); 0: at once.
    pub await_answers: u32,
    /// Write the run's [`SimSummary`] here as JSON when the node stops.
    pub summary: Option<PathBuf>,
}

/// Runs the simulator node until its episodes are done or a stop is requested.
pub fn run(cfg: &SimConfig) -> Result<SimSummary> {
    if cfg.episodes == Some(0) {
        return Err(Error::invalid("episodes", "0 (run at least one episode)"));
    }
    if cfg
        .start_episode
        .checked_add(cfg.episodes.unwrap_or(1))
        .is_none()
    {
        let n = cfg
            .episodes
            .map_or("running until stopped".into(), |n| format!("{n} episodes"));
        let why = format!(
            "{} with {n}: the episode index would pass the wire's uint32",
            cfg.start_episode
        );
        return Err(Error::invalid("--start-episode", why));
    }
    // the plant its parameters set, run from the next episode on
    let plant = std::sync::Arc::new(std::sync::Mutex::new(cfg.physics));
    let mut sk = NodeSkeleton::new(
        Identity {
            name: "sim",
            description: "sim: CartPole simulator",
        },
        &cfg.dds,
        cfg.managed,
        SimHealth::default(),
        |node| {
            crate::ros::nodes::sim_parameters::serve(node, cfg.clock, plant.clone(), cfg.seed_base)
        },
    )?;
    let state_pub = sk.publisher::<CartPoleState>(topics::STATE)?;
    let command_sub = sk.subscription::<Command>(topics::COMMAND)?;
    sk.start(sim_report())?;
    let health = sk.health.clone();

    let sim = SimCore::with_physics(cfg.seed_base, cfg.start_episode, cfg.physics);
    let clock =
        SimClock::new(sim, cfg.clock, cfg.episodes).awaiting_steady_answers(cfg.await_answers);
    if let Ok(mut h) = health.lock() {
        clock.health(&mut h, false);
    }
    if !sk.wait_for_readers(&state_pub, topics::STATE.name, cfg.readers)? {
        return Ok(clock.summary);
    }
    let stop = sk.take_stop();
    let probe = matches!(cfg.clock, Clock::RealTime { .. })
        .then(|| crate::ros::framework::floor::Probe::start(clock.period()));
    let period = clock.period();
    let mut logic = SimLoop::new(clock, plant, health, state_pub);
    sk.run_loop(
        stop,
        &command_sub,
        topics::COMMAND.name,
        Some(period),
        &mut logic,
    );
    let (mut clock, started) = (logic.clock, logic.started);
    let misses = std::mem::take(&mut clock.misses);
    let mut summary = clock.finish(started.map_or(0.0, |t| t.elapsed().as_secs_f64()));
    if let Some(p) = probe {
        summary.add_floor(&p.finish(), &misses);
    }
    // Give reliable delivery of the last states time before the participant goes away.
    std::thread::sleep(Duration::from_millis(300));
    if let Some(path) = &cfg.summary {
        summary.write(path)?;
    }
    Ok(summary)
}
