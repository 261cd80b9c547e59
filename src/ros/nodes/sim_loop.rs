//! What the simulator does with each command and each tick of its clock ([`SimClock`]): the
//! plant its ROS parameters set taken from the next episode on, the state published when the
//! clock says (a re-sent state with the stamp it was first sent with: the same reading), the
//! clock paused while the node is inactive, and its health updated after each event (the
//! latency at most twice a reporting period).

use std::sync::{Arc, Mutex};
use std::time::Instant;

use ros2_client::Publisher;

use crate::env::sim::SimCore;
use crate::env::Plant;
use crate::ros::framework::health::{self, Shared};
use crate::ros::framework::node::{Flow, NodeLoop};
use crate::ros::framework::runtime;
use crate::ros::nodes::sim_clock::SimClock;
use crate::ros::nodes::sim_health::SimHealth;
use crate::wire::msgs::{CartPoleState, Command, Header};
use crate::wire::topics;

/// The simulator node's state between events.
pub struct SimLoop {
    pub clock: SimClock,
    /// What its parameters set.
    pub plant: Arc<Mutex<Plant>>,
    pub health: Shared<SimHealth>,
    /// When it was first active: the run's time counts from there.
    pub started: Option<Instant>,
    states: Publisher<CartPoleState>,
    /// The (episode, step) last published and the header it went out with.
    stamped: Option<((u32, u32), Header)>,
    latency_at: Instant,
}

impl SimLoop {
    pub fn new(
        clock: SimClock,
        plant: Arc<Mutex<Plant>>,
        health: Shared<SimHealth>,
        states: Publisher<CartPoleState>,
    ) -> Self {
        Self {
            clock,
            plant,
            health,
            started: None,
            states,
            stamped: None,
            latency_at: Instant::now(),
        }
    }

    /// Runs `f` on the clock with the publisher of its states, between taking the plant the
    /// parameters set and updating the health.
    fn step(&mut self, f: impl FnOnce(&mut SimClock, &mut dyn FnMut(&SimCore)) -> Flow) -> Flow {
        if let Ok(p) = self.plant.lock() {
            if *p != self.clock.sim.plant() {
                self.clock.sim.set_plant(*p);
            }
        }
        let (states, stamped) = (&self.states, &mut self.stamped);
        let flow = f(&mut self.clock, &mut |sim: &SimCore| {
            publish(states, stamped, sim)
        });
        if let Ok(mut h) = self.health.lock() {
            let with_latency = self.latency_at.elapsed() > health::PERIOD / 2;
            self.clock.health(&mut h, with_latency);
            if with_latency {
                self.latency_at = Instant::now();
            }
        }
        flow
    }
}

/// Publishes the simulator's current state: stamped now, or, sent again, with the stamp it was
/// first sent with (`stamped`: the last state's (episode, step) and header).
fn publish(
    states: &Publisher<CartPoleState>,
    stamped: &mut Option<((u32, u32), Header)>,
    sim: &SimCore,
) {
    let now = sim.current();
    let key = (now.episode, now.step);
    let header = match stamped {
        Some((k, h)) if *k == key => h.clone(),
        _ => {
            let h = runtime::header("cartpole");
            *stamped = Some((key, h.clone()));
            h
        }
    };
    let msg = CartPoleState::from_sim(header, &now);
    if let Err(e) = states.publish(msg) {
        tracing::error!("publishing {}: {e:?}", topics::STATE.name);
    }
}

impl NodeLoop for SimLoop {
    type Input = Command;

    fn on_input(&mut self, cmd: Command) -> Flow {
        self.step(|clock, out| clock.on_command(&cmd, out))
    }

    fn on_undecodable(&mut self) -> Flow {
        self.step(|clock, _| {
            clock.undecodable();
            Flow::Continue
        })
    }

    fn on_tick(&mut self) -> Flow {
        self.step(|clock, out| clock.on_tick(out))
    }

    /// The held state goes out (a real-time clock counts no miss for the time it was
    /// inactive).
    fn on_activate(&mut self) {
        self.started.get_or_insert_with(Instant::now);
        self.clock.resume();
        let (states, stamped) = (&self.states, &mut self.stamped);
        self.clock.publish(&mut |sim| publish(states, stamped, sim));
    }

    fn on_deactivate(&mut self) {
        self.clock.pause();
    }
}
