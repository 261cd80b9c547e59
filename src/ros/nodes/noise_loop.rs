//! What the noise injector does with each true state: perturbs it with the episode's noise
//! and fault ([`NoiseCore`]) and, under an attack, the attacker's perturbation, and publishes
//! the copy — the same copy again for a re-sent state,
//! nothing for a lost one — taking the model and fault its ROS parameters set from the next
//! state on, and counting every state in its health.

use std::sync::{Arc, Mutex};

use ros2_client::Publisher;

use crate::agent::attack::Attacker;
use crate::env::order::{InputOrder, Order};
use crate::env::sim::{NoiseCore, SimState};
use crate::ros::framework::health::{self, Shared};
use crate::ros::framework::log_throttle::Throttle;
use crate::ros::framework::node::{Flow, NodeLoop};
use crate::ros::nodes::noise_health::NoiseHealth;
use crate::ros::nodes::noise_parameters::Injection;
use crate::wire::msgs::CartPoleState;
use crate::wire::topics;

/// The noise injector's state between states.
pub struct NoiseLoop {
    pub core: NoiseCore,
    pub order: InputOrder,
    /// What its parameters set.
    pub wanted: Arc<Mutex<Injection>>,
    pub health: Shared<NoiseHealth>,
    pub out: Publisher<CartPoleState>,
    /// An attack on each new state after the noise, and the seed base its episodes' seeds
    /// count from.
    pub attack: Option<(Attacker, u64)>,
    /// The last perturbed state and whether it was lost, for re-sent inputs.
    last: Option<(SimState, bool)>,
    lost_resends: Throttle,
}

impl NoiseLoop {
    pub fn new(
        core: NoiseCore,
        wanted: Arc<Mutex<Injection>>,
        health: Shared<NoiseHealth>,
        out: Publisher<CartPoleState>,
    ) -> Self {
        Self {
            core,
            order: InputOrder::default(),
            wanted,
            health,
            out,
            attack: None,
            last: None,
            lost_resends: Throttle::new(std::time::Duration::from_secs(5)),
        }
    }

    /// One update of the counters per state, whichever way it goes.
    fn count(&self, f: impl FnOnce(&mut NoiseHealth)) {
        health::update(&self.health, |h| {
            h.states += 1;
            f(h)
        })
    }

    /// The perturbed copy of `s`, in `order` (a new state: the parameters' model and fault
    /// first), and whether it is lost; None for a stale state.
    fn perturbed(&mut self, order: Order, s: &SimState) -> Option<(SimState, bool)> {
        match (order, self.last) {
            (Order::Stale, _) => {
                if self.order.stale == 1 {
                    tracing::warn!(
                        "dropped state for episode {} step {}: older than episode {:?} already perturbed (logged once; `ipiv noise` counts them)",
                        s.episode,
                        s.step,
                        self.order.newest()
                    );
                }
                self.count(|h| h.dropped_stale += 1);
                None
            }
            (Order::Repeat, Some(l)) => Some(l),
            _ => {
                if let Ok(m) = self.wanted.lock() {
                    if m.model != self.core.model() {
                        self.core.set_model(m.model);
                    }
                    if m.fault != self.core.fault() {
                        self.core.set_fault(m.fault);
                    }
                    if let (Some(e), Some((a, _))) = (m.epsilon, self.attack.as_mut()) {
                        if e != a.epsilon() {
                            match a.set_epsilon(e) {
                                Ok(()) => tracing::info!("attack now ε = {e}"),
                                Err(err) => tracing::error!("attack_epsilon {e}: {err}"),
                            }
                        }
                    }
                }
                let mut seen = self.core.perturb(s);
                // a lost one reaches nobody: nothing to attack (a pipeline's copy predicts)
                let lost = self.core.lost();
                if let Some((a, seed_base)) = self.attack.as_mut() {
                    a.set_from(self.core.model().warmup()); // follows the `warmup` parameter
                    let seed = seed_base.wrapping_add(u64::from(s.episode));
                    if lost {
                        a.missed(seed, s.step);
                        return Some((seen, true));
                    }
                    match a.observe(seed, s.step, &seen.state) {
                        Ok(attacked) => seen.state = attacked,
                        // (offline such an error ends the evaluation; the node keeps running)
                        Err(e) => tracing::error!("no attack on step {}: {e}", s.step),
                    }
                }
                Some((seen, self.core.lost()))
            }
        }
    }
}

impl NodeLoop for NoiseLoop {
    type Input = CartPoleState;

    fn on_input(&mut self, msg: CartPoleState) -> Flow {
        let s = match msg.to_sim() {
            Ok(s) => s,
            Err(e) => {
                tracing::warn!("dropped state: {e}");
                self.count(|h| h.dropped_non_finite += 1);
                return Flow::Continue;
            }
        };
        let order = self.order.classify(s.episode, s.step);
        let repeat = order == Order::Repeat;
        let Some((seen, lost)) = self.perturbed(order, &s) else {
            return Flow::Continue;
        };
        self.last = Some((seen, lost));
        let (model, fault) = (self.core.model(), self.core.fault());
        if lost {
            self.count(|h| {
                h.lost += u64::from(!repeat);
                h.model = Some(model);
                h.fault = fault;
            });
            if repeat {
                if let Some(held) = self.lost_resends.admit(std::time::Instant::now()) {
                    tracing::warn!(
                        "episode {} step {} re-sent, but the fault lost its observation: a lockstep simulator waits for an answer that never comes (run the lost fault on a real-time clock){}",
                        s.episode,
                        s.step,
                        Throttle::suffix(held)
                    );
                }
            }
            return Flow::Continue;
        }
        self.count(|h| {
            h.observations += 1;
            h.model = Some(model);
            h.fault = fault;
        });
        if let Err(e) = self.out.publish(CartPoleState::from_sim(msg.header, &seen)) {
            tracing::error!("publishing {}: {e:?}", topics::OBSERVATION.name);
        }
        Flow::Continue
    }
}
