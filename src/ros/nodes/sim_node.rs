//! The simulator node: publishes the true CartPole state on `/cartpole/state`, applies the
//! commands from `/cartpole/command`, and starts the next seeded episode when one ends.
//!
//! Two clocks:
//! - **lockstep**: the state of step t+1 is published as soon as the command answering step t
//!   arrives; while none arrives, the current state is re-sent every `resend` (so a restarted
//!   noise injector or policy picks the episode up where it stood — the simulator holds);
//! - **real-time**: one step every `period`; the command answering the current step is applied
//!   at the tick, and when none came in time the episode's last command is held (action 0
//!   before any in the episode, as offline)
//!   and a deadline miss is counted. A tick that comes less than half a period after the state
//!   went out (the simulator's own loop ran late and the clock is catching up) is skipped and
//!   counted as an overrun instead.
//!
//! A command with a bad action or force, or for a step no state has reached yet, is logged and
//! rejected; one for an earlier step (stale, or a duplicate answer to a re-sent state) changes
//! nothing. A restarted simulator starts
//! again at `start_episode`.

use std::path::PathBuf;
use std::pin::pin;
use std::time::{Duration, Instant};

use futures::StreamExt;

use crate::env::sim::SimCore;
use crate::error::{Error, Result};
use crate::ros::framework::context::DdsOptions;
use crate::ros::framework::health;
use crate::ros::framework::node::{Identity, NodeSkeleton};
use crate::ros::framework::runtime;
use crate::ros::nodes::sim_clock::{Clock, Flow, SimClock, SimSummary};
use crate::ros::nodes::sim_health::{sim_report, SimHealth};
use crate::wire::msgs::{CartPoleState, Command};
use crate::wire::topics;

/// The simulator's parameters.
#[derive(Debug, Clone, PartialEq)]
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
    /// Write the run's [`SimSummary`] here as JSON when the node stops.
    pub summary: Option<PathBuf>,
}

/// Runs the simulator node until its episodes are done or a stop is requested.
pub fn run(cfg: &SimConfig) -> Result<SimSummary> {
    if cfg.episodes == Some(0) {
        return Err(Error::invalid("episodes", "0 (run at least one episode)"));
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
    let (lifecycle, health) = (sk.lifecycle.clone(), sk.health.clone());

    let sim = SimCore::with_physics(cfg.seed_base, cfg.start_episode, cfg.physics);
    let mut clock = SimClock::new(sim, cfg.clock, cfg.episodes);
    if let Ok(mut h) = health.lock() {
        clock.health(&mut h, false);
    }
    if !sk.wait_for_readers(&state_pub, topics::STATE.name, cfg.readers) {
        return Ok(clock.summary);
    }
    let stop_rx = sk.take_stop();
    let node = sk.node();
    let mut out = |sim: &SimCore| {
        let msg = CartPoleState::from_sim(runtime::header(node, "cartpole"), &sim.current());
        if let Err(e) = state_pub.publish(msg) {
            tracing::error!("publishing {}: {e:?}", topics::STATE.name);
        }
    };

    enum Event {
        Command(Box<ros2_client::ReadResult<(Command, ros2_client::MessageInfo)>>),
        Tick,
        Stop,
    }
    let period = clock.period();
    let probe = matches!(cfg.clock, Clock::RealTime { .. })
        .then(|| crate::ros::framework::floor::Probe::start(period));
    // Only an active node publishes: a managed one starts when activated, from the state it
    // holds (a real-time clock counts no miss for the time it was inactive). The run's time
    // counts from its first activation.
    let mut active = lifecycle.is_active();
    let mut started = active.then(Instant::now);
    if active {
        clock.resume();
        clock.publish(&mut out);
    }
    let commands = command_sub
        .async_stream()
        .map(|r| Event::Command(Box::new(r)));
    let ticks = runtime::ticker(period).map(|_| Event::Tick);
    let stops = stop_rx.map(|_| Event::Stop);
    let mut events = pin!(futures::stream::select(
        commands,
        futures::stream::select(ticks, stops)
    ));
    let mut latency_at = Instant::now();
    futures::executor::block_on(async {
        while let Some(ev) = events.next().await {
            if matches!(ev, Event::Stop) {
                break;
            }
            if !lifecycle.is_active() {
                if active {
                    clock.pause();
                }
                active = false;
                continue;
            }
            if !active {
                // Activated: the held state goes out; a tick now would cut its period short
                // (an overrun), a command is handled as usual.
                active = true;
                started.get_or_insert_with(Instant::now);
                clock.resume();
                clock.publish(&mut out);
                if matches!(ev, Event::Tick) {
                    continue;
                }
            }
            if let Ok(p) = plant.lock() {
                if *p != clock.sim.plant() {
                    clock.sim.set_plant(*p);
                }
            }
            let flow = match ev {
                Event::Stop => break,
                Event::Command(r) => match *r {
                    Ok((cmd, _)) => clock.on_command(&cmd, &mut out),
                    Err(e) => {
                        tracing::warn!("{}: undecodable sample: {e:?}", topics::COMMAND.name);
                        clock.undecodable();
                        Flow::Continue
                    }
                },
                Event::Tick => clock.on_tick(&mut out),
            };
            if let Ok(mut h) = health.lock() {
                let with_latency = latency_at.elapsed() > health::PERIOD / 2;
                clock.health(&mut h, with_latency);
                if with_latency {
                    latency_at = Instant::now();
                }
            }
            if flow == Flow::Done {
                break;
            }
        }
    });
    let misses = std::mem::take(&mut clock.misses);
    let mut summary = clock.finish(started.map_or(0.0, |t| t.elapsed().as_secs_f64()));
    if let Some(p) = probe {
        let floor = p.finish();
        summary.floor_ticks = floor.ticks;
        summary.floor_stalls = floor.stalls.len() as u64;
        summary.floor_late_us_p99 = floor.late_quantile_us(0.99);
        summary.floor_late_us_max = floor.late_quantile_us(1.0);
        summary.misses_platform = floor.platform_misses(&misses) as u64;
        summary.misses_node_set = summary.deadline_misses - summary.misses_platform;
    }
    // Give reliable delivery of the last states time before the participant goes away.
    std::thread::sleep(Duration::from_millis(300));
    if let Some(path) = &cfg.summary {
        let text = serde_json::to_string_pretty(&summary)
            .map_err(|e| Error::invalid("summary", e.to_string()))?;
        crate::agent::checkpoint::write_atomic(path, &text)?;
    }
    Ok(summary)
}
