//! The policy node: IPIV-DQN with a PI-triggered selection mode. Subscribes to the perturbed
//! state (`/cartpole/observation`), publishes the command (`/cartpole/command`) and what it saw
//! and decided (`/ipiv/diagnostics`) for every step — the same [`crate::agent::PiController`] the offline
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

use std::sync::{Arc, Mutex};

use crate::agent::PolicyCore;
use crate::error::Result;
use crate::ros::framework::node::{Identity, NodeSkeleton};
use crate::ros::nodes::policy_config::{self, PolicyConfig};
use crate::ros::nodes::policy_health::{policy_report, PolicyHealth};
use crate::ros::nodes::policy_loop::PolicyLoop;
use crate::ros::nodes::policy_parameters as parameters;
use crate::wire::msgs::{CartPoleState, Command, Diagnostics};
use crate::wire::topics;

/// Runs the policy node until a stop is requested.
pub fn run(cfg: &PolicyConfig) -> Result<()> {
    if let Some(robot) = &cfg.robot {
        return crate::ros::nodes::robot_policy::run(cfg, robot);
    }
    let (initial, controller, reference) = policy_config::initial(cfg)?;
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
    if !sk.wait_for_readers(&command_pub, topics::COMMAND.name, cfg.command_readers)?
        || !sk.wait_for_readers(&diag_pub, topics::DIAGNOSTICS.name, cfg.diagnostics_readers)?
    {
        return Ok(());
    }
    let stop = sk.take_stop();
    let core = PolicyCore::new(controller, reference);
    let (health, node) = (sk.health.clone(), sk.node());
    let mut logic = PolicyLoop::new(
        cfg,
        core,
        initial,
        shared,
        health,
        node,
        command_pub,
        diag_pub,
    );
    sk.run_loop(stop, &obs_sub, topics::OBSERVATION.name, None, &mut logic);
    let core = &logic.core;
    if core.stale() > 0 {
        tracing::info!("dropped {} stale observation(s) in all", core.stale());
    }
    // Let reliable delivery of the last samples finish before the participant goes away.
    std::thread::sleep(std::time::Duration::from_millis(100));
    Ok(())
}
