//! The simulator node: publishes the true CartPole state on `/cartpole/state`, applies the
//! commands from `/cartpole/command`, and starts the next seeded episode when one ends.
//!
//! Two clocks:
//! - **lockstep**: the state of step t+1 is published as soon as the command answering step t
//!   arrives; while none arrives, the current state is re-sent every `resend` (so a restarted
//!   noise injector or policy picks the episode up where it stood — the simulator holds);
//! - **real-time**: one step every `period`; the command answering the current step is applied
//!   at the tick, and when none came in time the last command is held (action 0 before any)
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
use serde::Serialize;

use crate::error::{Error, Result};
use crate::ros::context::{node, DdsOptions};
use crate::ros::runtime;
use crate::sim::{SimCore, Verdict};
use crate::wire::msgs::{CartPoleState, Command};
use crate::wire::topics;

/// How the simulator advances.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Clock {
    Lockstep { resend: Duration },
    RealTime { period: Duration },
}

/// The simulator's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    pub dds: DdsOptions,
    /// Episode k starts from the reset stream of seed `seed_base + k`.
    pub seed_base: u64,
    pub start_episode: u32,
    /// Stop after this many episodes (None: run until stopped).
    pub episodes: Option<u32>,
    pub clock: Clock,
    /// The plant's physics (Gymnasium's unless a run studies model mismatch).
    pub physics: crate::env::Params,
    /// Matched `/cartpole/state` readers to wait for before the first step.
    pub readers: usize,
    /// Write the run's [`SimSummary`] here as JSON when the node stops.
    pub summary: Option<PathBuf>,
}

/// What the simulator saw, written when it stops.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct SimSummary {
    /// Episode index and return of every finished episode.
    pub episodes: Vec<(u32, f64)>,
    pub steps: u64,
    pub states_published: u64,
    pub wall_s: f64,
    pub steps_per_s: f64,
    /// Commands with a bad action or force, or for a step not yet reached.
    pub commands_rejected: u64,
    /// Commands for an earlier step than the current one (or while between steps).
    pub commands_stale: u64,
    /// Lockstep: states re-sent while waiting. Real-time: steps that held the last command.
    pub resends: u64,
    pub deadline_misses: u64,
    /// Real-time: ticks skipped because the simulator itself ran late (its state had gone out
    /// less than half a period before the tick).
    pub overruns: u64,
    /// State published → its command received, microseconds (median, 99th percentile, max).
    pub latency_us_p50: f64,
    pub latency_us_p99: f64,
    pub latency_us_max: f64,
    /// Real-time: how late the latest-arriving missed command was (0: none arrived late).
    pub late_us_max: f64,
    /// The longest the simulator went without a step (a stalled or restarting graph), seconds.
    pub max_hold_s: f64,
    /// Real-time: the platform's floor, a bare timer beside the simulator at its period
    /// ([`crate::ros::floor`]): ticks, how many woke more than 10 ms late, the 99th percentile
    /// and maximum lateness (µs).
    pub floor_ticks: u64,
    pub floor_stalls: u64,
    pub floor_late_us_p99: f64,
    pub floor_late_us_max: f64,
    /// Real-time: deadline misses that overlap a stall of the bare timer (the platform's), and
    /// the rest (attributable to the node set).
    pub misses_platform: u64,
    pub misses_node_set: u64,
}

/// Runs the simulator node until its episodes are done or a stop is requested.
pub fn run(cfg: &SimConfig) -> Result<SimSummary> {
    if cfg.episodes == Some(0) {
        return Err(Error::invalid("episodes", "0 (run at least one episode)"));
    }
    let mut stop_rx = runtime::stop_signal()?;
    let ctx = cfg.dds.context()?;
    let mut node = node(&ctx, "sim", ros2_client::NodeOptions::new())?;
    let state_pub = runtime::publisher::<CartPoleState>(&ctx, &mut node, topics::STATE)?;
    let command_sub = runtime::subscription::<Command>(&ctx, &mut node, topics::COMMAND)?;
    runtime::spawn_spinner(&mut node)?;

    let mut sim = SimCore::with_physics(cfg.seed_base, cfg.start_episode, cfg.physics);
    let mut summary = SimSummary::default();
    if !runtime::wait_for_readers(
        &node,
        &state_pub,
        topics::STATE.name,
        cfg.readers,
        &mut stop_rx,
    ) {
        return Ok(summary);
    }

    let publish = |sim: &SimCore, summary: &mut SimSummary| -> Instant {
        let msg = CartPoleState::from_sim(runtime::header(&node, "cartpole"), &sim.current());
        if let Err(e) = state_pub.publish(msg) {
            tracing::error!("publishing {}: {e:?}", topics::STATE.name);
        }
        summary.states_published += 1;
        Instant::now()
    };

    enum Event {
        Command(Box<ros2_client::ReadResult<(Command, ros2_client::MessageInfo)>>),
        Tick,
        Stop,
    }
    let period = match cfg.clock {
        Clock::Lockstep { resend } => resend,
        Clock::RealTime { period } => period,
    };
    let started = Instant::now();
    let probe = matches!(cfg.clock, Clock::RealTime { .. })
        .then(|| crate::ros::floor::Probe::start(period));
    let mut misses: Vec<(Instant, Instant)> = Vec::new();
    let mut published_at = publish(&sim, &mut summary);
    let commands = command_sub
        .async_stream()
        .map(|r| Event::Command(Box::new(r)));
    let ticks = runtime::ticker(period).map(|_| Event::Tick);
    let stops = stop_rx.map(|_| Event::Stop);
    let mut events = pin!(futures::stream::select(
        commands,
        futures::stream::select(ticks, stops)
    ));

    let mut latencies = crate::ros::latency::Histogram::default();
    let mut last_step_at = Instant::now();
    let mut pending: Option<usize> = None; // real-time: the answer to the current step
    let mut missed: Option<(u32, u32, Instant)> = None; // real-time: the last step that missed
    let mut held = 0usize; // real-time: the last applied action
    let mut steps_at_last_tick = 0u64;
    let mut finished = 0u32;
    futures::executor::block_on(async {
        while let Some(ev) = events.next().await {
            let action = match ev {
                Event::Stop => break,
                Event::Command(r) => {
                    let cmd = match *r {
                        Ok((cmd, _)) => cmd,
                        Err(e) => {
                            tracing::warn!("{}: undecodable sample: {e:?}", topics::COMMAND.name);
                            summary.commands_rejected += 1;
                            continue;
                        }
                    };
                    let a = match cmd.checked_action() {
                        Ok(a) => a,
                        Err(e) => {
                            tracing::warn!("rejected command: {e}");
                            summary.commands_rejected += 1;
                            continue;
                        }
                    };
                    let now = sim.current();
                    let verdict = sim.classify(cmd.episode, cmd.step);
                    if verdict == Verdict::Future {
                        tracing::warn!(
                            "rejected command: Command.step {} of episode {} answers no state yet published (at episode {} step {})",
                            cmd.step,
                            cmd.episode,
                            now.episode,
                            now.step
                        );
                        summary.commands_rejected += 1;
                        continue;
                    }
                    // stale, for an ended episode, or a second answer to this tick's state
                    if verdict != Verdict::Apply || pending.is_some() {
                        tracing::debug!(
                            "stale command for episode {} step {} (at episode {} step {})",
                            cmd.episode,
                            cmd.step,
                            now.episode,
                            now.step
                        );
                        summary.commands_stale += 1;
                        if let Some((ep, st, at)) = missed {
                            if (cmd.episode, cmd.step) == (ep, st) {
                                let late = at.elapsed().as_secs_f64() * 1e6;
                                tracing::warn!(
                                    "command for episode {ep} step {st} came {:.1} ms after its state, past the {:.0} ms deadline",
                                    late / 1e3,
                                    period.as_secs_f64() * 1e3
                                );
                                summary.late_us_max = summary.late_us_max.max(late);
                                missed = None;
                            }
                        }
                        continue;
                    }
                    latencies.record(published_at.elapsed().as_secs_f64() * 1e6);
                    match cfg.clock {
                        Clock::Lockstep { .. } => a,
                        Clock::RealTime { .. } => {
                            pending = Some(a);
                            continue;
                        }
                    }
                }
                Event::Tick => match cfg.clock {
                    Clock::Lockstep { .. } => {
                        if summary.steps == steps_at_last_tick {
                            summary.resends += 1;
                            published_at = publish(&sim, &mut summary);
                        }
                        steps_at_last_tick = summary.steps;
                        continue;
                    }
                    Clock::RealTime { .. } => match pending.take() {
                        Some(a) => a,
                        // A tick that was queued while this loop stalled fires right after the
                        // state went out: the command still has its period, so this is the
                        // simulator's overrun, not the policy's miss. Step at the next tick.
                        None if published_at.elapsed() < period / 2 => {
                            summary.overruns += 1;
                            continue;
                        }
                        None => {
                            summary.deadline_misses += 1;
                            misses.push((published_at, Instant::now()));
                            summary.resends += 1;
                            let now = sim.current();
                            missed = Some((now.episode, now.step, published_at));
                            held
                        }
                    },
                },
            };
            held = action;
            let now = sim.current();
            let step = match sim.apply(now.episode, now.step, action) {
                Ok(s) => s,
                Err(e) => {
                    tracing::error!("simulator refused its own step: {e}");
                    continue;
                }
            };
            summary.steps += 1;
            summary.max_hold_s = summary.max_hold_s.max(last_step_at.elapsed().as_secs_f64());
            last_step_at = Instant::now();
            published_at = publish(&sim, &mut summary);
            if step.terminated || step.truncated {
                let done = sim.current();
                summary.episodes.push((done.episode, f64::from(done.step)));
                tracing::info!("episode {} return {}", done.episode, done.step);
                finished += 1;
                if cfg.episodes == Some(finished) {
                    break;
                }
                sim.next_episode();
                published_at = publish(&sim, &mut summary);
            }
        }
    });
    summary.wall_s = started.elapsed().as_secs_f64();
    if let Some(p) = probe {
        let floor = p.finish();
        summary.floor_ticks = floor.ticks;
        summary.floor_stalls = floor.stalls.len() as u64;
        summary.floor_late_us_p99 = floor.late_quantile_us(0.99);
        summary.floor_late_us_max = floor.late_quantile_us(1.0);
        summary.misses_platform = floor.platform_misses(&misses) as u64;
        summary.misses_node_set = summary.deadline_misses - summary.misses_platform;
    }
    summary.steps_per_s = summary.steps as f64 / summary.wall_s.max(1e-9);
    summary.latency_us_p50 = latencies.quantile_us(0.5);
    summary.latency_us_p99 = latencies.quantile_us(0.99);
    summary.latency_us_max = latencies.quantile_us(1.0);
    // Give reliable delivery of the last states time before the participant goes away.
    std::thread::sleep(Duration::from_millis(300));
    if let Some(path) = &cfg.summary {
        let text = serde_json::to_string_pretty(&summary)
            .map_err(|e| Error::invalid("summary", e.to_string()))?;
        crate::agent::checkpoint::write_atomic(path, &text)?;
    }
    Ok(summary)
}
