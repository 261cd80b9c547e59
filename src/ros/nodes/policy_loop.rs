//! What the policy does with each observation: the settings its ROS parameters chose (a change
//! rebuilds the controller), one decision of its [`PolicyCore`], the command and the
//! diagnostics published — the same command again for a re-sent observation, nothing for an
//! ended episode's last one or a stale one — and its health counted.

use std::sync::{Arc, Mutex};

use ros2_client::{Node, Publisher};

use crate::agent::selection::Decision;
use crate::agent::{Outcome, PolicyCore};
use crate::ros::framework::health::{self, Shared};
use crate::ros::framework::log_throttle::Throttle;
use crate::ros::framework::node::{Flow, NodeLoop};
use crate::ros::framework::runtime;
use crate::ros::nodes::policy_config::{self, PolicyConfig};
use crate::ros::nodes::policy_health::PolicyHealth;
use crate::ros::nodes::policy_parameters::Settings;
use crate::wire::msgs::{CartPoleState, Command, Diagnostics};
use crate::wire::topics;

/// The policy node's state between observations.
pub struct PolicyLoop<'a> {
    pub cfg: &'a PolicyConfig,
    pub core: PolicyCore,
    pub settings: Settings,
    /// What its parameters set.
    pub wanted: Arc<Mutex<Settings>>,
    pub health: Shared<PolicyHealth>,
    pub node: &'a Node,
    pub commands: Publisher<Command>,
    pub diagnostics: Publisher<Diagnostics>,
    last_command: Option<Command>,
    bad_input_log: Throttle,
}

impl<'a> PolicyLoop<'a> {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        cfg: &'a PolicyConfig,
        core: PolicyCore,
        settings: Settings,
        wanted: Arc<Mutex<Settings>>,
        health: Shared<PolicyHealth>,
        node: &'a Node,
        commands: Publisher<Command>,
        diagnostics: Publisher<Diagnostics>,
    ) -> Self {
        Self {
            cfg,
            core,
            settings,
            wanted,
            health,
            node,
            commands,
            diagnostics,
            last_command: None,
            bad_input_log: Throttle::default(),
        }
    }

    /// The settings the parameters want, from this step on (the old ones kept if the
    /// controller cannot be built for them).
    fn follow_parameters(&mut self) {
        if let Some(s) =
            policy_config::follow_parameters(self.cfg, self.settings, &self.wanted, &mut self.core)
        {
            self.settings = s;
        }
    }

    fn publish_command(&self, cmd: Command) {
        if let Err(e) = self.commands.publish(cmd) {
            tracing::error!("publishing {}: {e:?}", topics::COMMAND.name);
        }
    }

    /// The same observation again: the same command (as first sent).
    fn repeat(&self, obs: &CartPoleState, decision: &Decision) {
        let cmd = match (self.last_command.as_ref())
            .filter(|c| (c.episode, c.step) == (obs.episode, obs.step))
        {
            Some(c) => c.clone(),
            None => Command::new(
                runtime::header("cartpole"),
                obs.episode,
                obs.step,
                decision.action,
            ),
        };
        self.publish_command(cmd);
    }

    /// A new decision: its command, its diagnostics, its counts.
    fn decided(&mut self, obs: &CartPoleState, decision: &Decision, invalid: bool) {
        let header = runtime::header("cartpole");
        let cmd = Command::new(header.clone(), obs.episode, obs.step, decision.action);
        self.publish_command(cmd.clone());
        let diag = Diagnostics::from_decision(
            header,
            obs.episode,
            obs.step,
            decision,
            invalid,
            &self.settings.selection,
            &self.cfg.controller,
        );
        if let Err(e) = self.diagnostics.publish(diag) {
            tracing::error!("publishing {}: {e:?}", topics::DIAGNOSTICS.name);
        }
        self.last_command = Some(cmd);
        let (missed, selection) = (self.core.missed(), self.settings.selection);
        health::update(&self.health, |h| {
            h.decided(decision, invalid, &selection);
            h.missed = missed;
        });
    }
}

impl NodeLoop for PolicyLoop<'_> {
    type Input = CartPoleState;

    fn on_input(&mut self, obs: CartPoleState) -> Flow {
        health::update(&self.health, |h| h.inputs += 1);
        self.follow_parameters();
        if let Err(e) = obs.state() {
            // Every step under a dropout fault: throttled (the diagnostics flag each one).
            if let Some(held) = self.bad_input_log.admit(std::time::Instant::now()) {
                tracing::warn!(
                    "acting on a bad observation, non-finite parts read as 0: {e}{}",
                    Throttle::suffix(held)
                );
            }
        }
        let input = [obs.x, obs.x_dot, obs.theta, obs.theta_dot].map(|v| v as f32);
        let ended = obs.terminated || obs.truncated;
        match self.core.observe(obs.episode, obs.step, ended, &input) {
            Ok(Outcome::Decided {
                decision,
                invalid_input,
            }) => self.decided(&obs, &decision, invalid_input),
            Ok(Outcome::Repeat { decision, .. }) => self.repeat(&obs, &decision),
            Ok(Outcome::Ended) => {} // the episode ended: nothing to decide
            Ok(Outcome::Stale) => {
                health::update(&self.health, |h| h.dropped_stale += 1);
                if self.core.stale() == 1 {
                    tracing::warn!(
                        "dropped observation for episode {} step {}: older than episode {:?} already decided (logged once)",
                        obs.episode,
                        obs.step,
                        self.core.newest()
                    );
                }
            }
            Ok(Outcome::OutOfRange) => {
                health::update(&self.health, |h| h.dropped_out_of_range += 1);
                tracing::warn!(
                    "dropped observation: CartPoleState.step: {} at episode {} (CartPole-v1 episodes end by step {})",
                    obs.step,
                    obs.episode,
                    crate::env::MAX_EPISODE_STEPS
                );
            }
            Err(e) => tracing::error!(
                "no decision for episode {} step {}: {e}",
                obs.episode,
                obs.step
            ),
        }
        Flow::Continue
    }
}
