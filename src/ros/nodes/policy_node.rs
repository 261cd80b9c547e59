//! The policy node: IPIV-DQN with a PI-triggered selection mode. Subscribes to the perturbed
//! state (`/cartpole/observation`), publishes the command (`/cartpole/command`) and what it saw
//! and decided (`/ipiv/diagnostics`) for every step — the same [`PiController`] the offline
//! evaluation runs.
//!
//! ROS parameters, settable at run time ([`crate::ros::nodes::policy_parameters`]): `mode`, `ais` and
//! `kf_sigma`. A bad value or unknown name is logged and refused; a change applies from the
//! next step and restarts the selector's history.
//!
//! An observation with a non-finite component is logged (at most one line a second, counting
//! the rest: every one is flagged in the diagnostics); the policy acts on it with those
//! components read as 0 (as offline) and says so in the diagnostics (`invalid_input`), so the
//! loop never stalls. A re-sent observation (same episode and step) gets the same command
//! again without a new decision; an ended episode's last observation gets none. A restarted
//! policy node starts with an empty selector history.

use std::pin::pin;
use std::sync::{Arc, Mutex};

use futures::StreamExt;

use crate::agent::{Outcome, PolicyCore};
use crate::error::Result;
use crate::ros::framework::health;
use crate::ros::framework::log_throttle::Throttle;
use crate::ros::framework::node::{Identity, NodeSkeleton};
use crate::ros::framework::runtime;
use crate::ros::nodes::policy_config::{controller_for, PolicyConfig};
use crate::ros::nodes::policy_health::{policy_report, PolicyHealth};
use crate::ros::nodes::policy_parameters::{self as parameters, told, Settings};
use crate::wire::msgs::{CartPoleState, Command, Diagnostics};
use crate::wire::topics;

/// Runs the policy node until a stop is requested.
pub fn run(cfg: &PolicyConfig) -> Result<()> {
    let initial = Settings {
        selection: cfg.selection,
        kf_sigma: cfg.filter.as_ref().map(told),
    };
    let (controller, reference) = controller_for(cfg, initial)?;
    let shared = Arc::new(Mutex::new(initial));
    let mut sk = NodeSkeleton::new(
        Identity {
            name: "policy",
            description: "policy: IPIV-DQN",
        },
        &cfg.dds,
        cfg.managed,
        PolicyHealth::new(&cfg.controller, &cfg.selection),
        |node| parameters::serve(node, &shared, cfg.backup.is_some(), &cfg.controller),
    )?;
    let command_pub = sk.publisher::<Command>(topics::COMMAND)?;
    let diag_pub = sk.publisher::<Diagnostics>(topics::DIAGNOSTICS)?;
    let obs_sub = sk.subscription::<CartPoleState>(topics::OBSERVATION)?;
    sk.start(policy_report())?;
    if !sk.wait_for_readers(&command_pub, topics::COMMAND.name, cfg.command_readers)
        || !sk.wait_for_readers(&diag_pub, topics::DIAGNOSTICS.name, cfg.diagnostics_readers)
    {
        return Ok(());
    }
    let (lifecycle, health, stop_rx) = (sk.lifecycle.clone(), sk.health.clone(), sk.take_stop());
    let node = sk.node();

    let mut settings = initial;
    let mut bad_input_log = Throttle::default();
    let mut core = PolicyCore::new(controller, reference);
    let mut last_command: Option<Command> = None;
    let mut observations = pin!(runtime::samples_until_stopped(
        &obs_sub,
        topics::OBSERVATION.name,
        stop_rx
    ));
    futures::executor::block_on(async {
        while let Some(obs) = observations.next().await {
            if !lifecycle.is_active() {
                continue; // not active: publishes nothing
            }
            health::update(&health, |h| h.inputs += 1);
            let wanted = shared.lock().map(|s| *s).unwrap_or(settings);
            if wanted != settings {
                match controller_for(cfg, wanted) {
                    Ok((c, r)) => {
                        core.replace(c, r);
                        settings = wanted;
                    }
                    Err(e) => tracing::error!("keeping the old settings: {e}"),
                }
            }
            if let Err(e) = obs.state() {
                // Every step under a dropout fault: throttled (the diagnostics flag each one).
                if let Some(held) = bad_input_log.admit(std::time::Instant::now()) {
                    tracing::warn!(
                        "acting on a bad observation, non-finite parts read as 0: {e}{}",
                        Throttle::suffix(held)
                    );
                }
            }
            let input = [obs.x, obs.x_dot, obs.theta, obs.theta_dot].map(|v| v as f32);
            let ended = obs.terminated || obs.truncated;
            let (decision, invalid) = match core.observe(obs.episode, obs.step, ended, &input) {
                Ok(Outcome::Decided {
                    decision,
                    invalid_input,
                }) => (decision, invalid_input),
                Ok(Outcome::Repeat { decision, .. }) => {
                    // The same observation again: the same command (as first sent).
                    let cmd = match last_command
                        .as_ref()
                        .filter(|c| (c.episode, c.step) == (obs.episode, obs.step))
                    {
                        Some(c) => c.clone(),
                        None => Command::new(
                            runtime::header(node, "cartpole"),
                            obs.episode,
                            obs.step,
                            decision.action,
                        ),
                    };
                    if let Err(e) = command_pub.publish(cmd) {
                        tracing::error!("publishing {}: {e:?}", topics::COMMAND.name);
                    }
                    continue;
                }
                Ok(Outcome::Ended) => continue, // the episode ended: nothing to decide
                Ok(Outcome::Stale) => {
                    health::update(&health, |h| h.dropped_stale += 1);
                    if core.stale() == 1 {
                        tracing::warn!(
                            "dropped observation for episode {} step {}: older than episode {:?} already decided (logged once)",
                            obs.episode,
                            obs.step,
                            core.newest()
                        );
                    }
                    continue;
                }
                Ok(Outcome::OutOfRange) => {
                    health::update(&health, |h| h.dropped_out_of_range += 1);
                    tracing::warn!(
                        "dropped observation: CartPoleState.step: {} at episode {} (CartPole-v1 episodes end by step {})",
                        obs.step,
                        obs.episode,
                        crate::env::MAX_EPISODE_STEPS
                    );
                    continue;
                }
                Err(e) => {
                    tracing::error!(
                        "no decision for episode {} step {}: {e}",
                        obs.episode,
                        obs.step
                    );
                    continue;
                }
            };
            let header = runtime::header(node, "cartpole");
            let cmd = Command::new(header.clone(), obs.episode, obs.step, decision.action);
            if let Err(e) = command_pub.publish(cmd.clone()) {
                tracing::error!("publishing {}: {e:?}", topics::COMMAND.name);
            }
            let diag = Diagnostics::from_decision(
                header,
                obs.episode,
                obs.step,
                &decision,
                invalid,
                &settings.selection,
                &cfg.controller,
            );
            if let Err(e) = diag_pub.publish(diag) {
                tracing::error!("publishing {}: {e:?}", topics::DIAGNOSTICS.name);
            }
            last_command = Some(cmd);
            let missed = core.missed();
            health::update(&health, |h| {
                h.decided(&decision, invalid, &settings.selection);
                h.missed = missed;
            });
        }
    });
    if core.stale() > 0 {
        tracing::info!("dropped {} stale observation(s) in all", core.stale());
    }
    // Let reliable delivery of the last samples finish before the participant goes away.
    std::thread::sleep(std::time::Duration::from_millis(100));
    Ok(())
}
