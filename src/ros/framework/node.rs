//! One node's skeleton, shared by the simulator, the noise injector and the policy: the stop
//! signal, the DDS context, the node with its parameter and lifecycle services, its
//! `/diagnostics` reporter and its spinner — set up in that order, torn down in the order that
//! stops every background task while the participant still runs — and the wait for matched
//! readers before the first sample, and the node's loop ([`NodeSkeleton::run_loop`]). A node
//! supplies its name, its parameter services, its health counters and their report; between
//! [`NodeSkeleton::new`] and [`NodeSkeleton::start`] it creates its publishers and
//! subscriptions; what it does with each input and tick is a [`NodeLoop`].

use std::time::{Duration, Instant};

use futures::channel::mpsc::UnboundedReceiver;
use ros2_client::{Context, Node, NodeOptions, Publisher, Subscription};

use crate::error::Result;
use crate::ros::framework::context::{node, DdsOptions, Participant};
use crate::ros::framework::health::{self, Report, Reporter, Shared};
use crate::ros::framework::lifecycle::{self, Lifecycle, LifecycleServices};
use crate::ros::framework::parameter_services::ParameterServices;
use crate::ros::framework::runtime::{self, ServiceThread};
use crate::wire::topics::Topic;

/// Under `use_sim_time`, a thread following `/clock` on `node` for
/// [`crate::ros::framework::ros_time`] (dropping it stops it); None otherwise.
fn follow_clock(ctx: &Context, node: &mut Node) -> Result<Option<ServiceThread>> {
    use futures::StreamExt;
    if !crate::ros::framework::ros_time::use_sim_time() {
        return Ok(None);
    }
    let topic = Topic::<crate::wire::robot_msgs::Clock>::named("/clock")?;
    let clock = runtime::subscription_with(ctx, node, topic, crate::wire::topics::sensor_qos())?;
    let thread = ServiceThread::spawn("clock", move |stop| {
        futures::executor::block_on(async {
            let mut ticks = std::pin::pin!(clock.async_stream().take_until(stop));
            while let Some(t) = ticks.next().await {
                if let Ok((c, _)) = t {
                    crate::ros::framework::ros_time::set(c.clock);
                }
            }
        })
    })?;
    Ok(Some(thread))
}

/// Whether a node goes on after an event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    Continue,
    /// Its work is done (the simulator's episodes): the loop ends.
    Done,
}

/// What a node does; the skeleton's loop calls it while the node is active (an inactive
/// node publishes nothing) and tells it when that changes.
pub trait NodeLoop {
    /// The message of the node's one input topic.
    type Input;
    /// One sample of the input.
    fn on_input(&mut self, input: Self::Input) -> Flow;
    /// A sample of the input that could not be decoded (the skeleton has logged it).
    fn on_undecodable(&mut self) -> Flow {
        Flow::Continue
    }
    /// A tick of the node's period (a node run with one).
    fn on_tick(&mut self) -> Flow {
        Flow::Continue
    }
    /// The node became active: started active, or activated through its lifecycle.
    fn on_activate(&mut self) {}
    /// The node was deactivated.
    fn on_deactivate(&mut self) {}
}

/// What names a node: its name under `/ipiv` and its `/diagnostics` status line.
#[derive(Debug, Clone, Copy)]
pub struct Identity {
    pub name: &'static str,
    pub description: &'static str,
}

/// A node being set up, then running; `H` its health counters.
pub struct NodeSkeleton<H> {
    // Fields drop in this order: the reporter and the services first, then the node (which
    // tells the spinner to stop), then the spinner's guard (which waits for it while the
    // participant still runs: [`runtime::spawn_spinner`]), then the context. A node's own
    // publishers and subscriptions, created after the skeleton, drop before all of them.
    reporter: Option<Reporter>,
    _clock: Option<ServiceThread>,
    _lifecycle_services: LifecycleServices,
    _parameters: ParameterServices,
    node: Node,
    spinner: Option<ServiceThread>,
    ctx: Participant,
    identity: Identity,
    /// How long its writers wait for their readers ([`DdsOptions::discovery_timeout_s`]).
    give_up: Option<Duration>,
    /// When its first wait for readers began.
    waiting_since: Option<Instant>,
    /// Whether the node is active (a managed node starts unconfigured).
    pub lifecycle: Lifecycle,
    /// The counters its `/diagnostics` report reads.
    pub health: Shared<H>,
    stop: UnboundedReceiver<()>,
}

impl<H: Send + 'static> NodeSkeleton<H> {
    /// The node `identity` on `dds`, started unconfigured if `managed`, with the parameter
    /// services `parameters` serves on it and `health` for its counters; Ctrl-C or SIGTERM
    /// from now on stops it.
    pub fn new(
        identity: Identity,
        dds: &DdsOptions,
        managed: bool,
        health: H,
        parameters: impl FnOnce(&mut Node) -> Result<ParameterServices>,
    ) -> Result<Self> {
        let stop = runtime::stop_signal()?;
        let ctx = dds.context()?;
        let mut node = node(
            &ctx,
            identity.name,
            NodeOptions::new().start_parameter_services(false),
        )?;
        let parameters = parameters(&mut node)?;
        let clock = follow_clock(&ctx, &mut node)?;
        let lifecycle = Lifecycle::new(managed);
        let lifecycle_services = lifecycle::serve(&mut node, lifecycle.clone())?;
        Ok(Self {
            reporter: None,
            _clock: clock,
            _lifecycle_services: lifecycle_services,
            _parameters: parameters,
            node,
            spinner: None,
            ctx,
            identity,
            give_up: dds
                .discovery_timeout_s
                .map(|s| Duration::from_secs(s.into())),
            waiting_since: None,
            lifecycle,
            health: std::sync::Arc::new(std::sync::Mutex::new(health)),
            stop,
        })
    }

    /// A publisher on `t` ([`runtime::publisher`]).
    pub fn publisher<M: serde::Serialize>(&mut self, t: Topic<M>) -> Result<Publisher<M>> {
        runtime::publisher(&self.ctx, &mut self.node, t)
    }

    /// A subscription to `t` ([`runtime::subscription`]).
    pub fn subscription<M: 'static>(&mut self, t: Topic<M>) -> Result<Subscription<M>> {
        runtime::subscription(&self.ctx, &mut self.node, t)
    }

    /// A subscription to `t` requesting `qos` ([`runtime::subscription_with`]).
    pub fn subscription_with<M: 'static>(
        &mut self,
        t: Topic<M>,
        qos: ros2_client::QosProfile,
    ) -> Result<Subscription<M>> {
        runtime::subscription_with(&self.ctx, &mut self.node, t, qos)
    }

    /// Starts the `/diagnostics` reporter (`report` reads the counters once a second) and the
    /// spinner: the node is on the graph.
    pub fn start(
        &mut self,
        report: impl FnMut(&H, Duration) -> Report + Send + 'static,
    ) -> Result<()> {
        self.reporter = Some(health::start(
            &self.ctx,
            &mut self.node,
            self.identity.description,
            self.lifecycle.clone(),
            self.health.clone(),
            report,
        )?);
        self.spinner = Some(runtime::spawn_spinner(&mut self.node)?);
        Ok(())
    }

    /// Waits until `n` readers of `publisher` (on `topic`) are matched; Ok(false) if stopped
    /// first, [`crate::Error::DiscoveryStalled`] past the DDS options' discovery timeout.
    pub fn wait_for_readers<M: serde::Serialize>(
        &mut self,
        publisher: &Publisher<M>,
        topic: &str,
        n: usize,
    ) -> Result<bool> {
        // (one limit for all the node's waits, from the first)
        let give_up = (self.give_up)
            .map(|limit| (*self.waiting_since.get_or_insert_with(Instant::now), limit));
        runtime::wait_for_readers(&self.node, publisher, topic, n, give_up, &mut self.stop)
    }

    /// The stop signal, handed to the node's loop after its reader waits (the skeleton keeps
    /// a closed one).
    pub fn take_stop(&mut self) -> UnboundedReceiver<()> {
        std::mem::replace(&mut self.stop, futures::channel::mpsc::unbounded().1)
    }

    /// The node, for what needs it beyond publishers and subscriptions (header stamps).
    pub fn node(&self) -> &Node {
        &self.node
    }

    /// Runs `logic` on the samples of `input` (on `topic`) and, given a `tick` period, on its
    /// ticks, until `stop` ([`NodeSkeleton::take_stop`]) or it is done. A tick that comes with
    /// an activation is skipped: the activation restarts the node's period.
    pub fn run_loop<L: NodeLoop>(
        &self,
        stop: UnboundedReceiver<()>,
        input: &Subscription<L::Input>,
        topic: &str,
        tick: Option<Duration>,
        logic: &mut L,
    ) where
        L::Input: serde::de::DeserializeOwned + 'static,
    {
        use futures::StreamExt;
        enum Event<M> {
            Input(Option<M>),
            Tick,
            Stop,
        }
        let inputs = input.async_stream().map(|r| {
            Event::Input(
                r.map(|(m, _)| m)
                    .map_err(|e| tracing::warn!("{topic}: undecodable sample: {e:?}"))
                    .ok(),
            )
        });
        let ticks = match tick {
            Some(period) => runtime::ticker(period).map(|_| Event::Tick).left_stream(),
            None => futures::stream::pending().right_stream(),
        };
        let stops = stop.map(|_| Event::Stop);
        let mut events = std::pin::pin!(futures::stream::select(
            inputs,
            futures::stream::select(ticks, stops)
        ));
        let mut active = self.lifecycle.is_active();
        let mut activations = self.lifecycle.activations();
        if active {
            logic.on_activate();
        }
        futures::executor::block_on(async {
            while let Some(ev) = events.next().await {
                if matches!(ev, Event::Stop) {
                    break;
                }
                // Deactivated and activated again since the last event (a long period): it
                // pauses and resumes all the same.
                if active && self.lifecycle.activations() != activations {
                    logic.on_deactivate();
                    active = false;
                }
                if !self.lifecycle.is_active() {
                    if active {
                        logic.on_deactivate();
                    }
                    active = false;
                    continue;
                }
                if !active {
                    active = true;
                    activations = self.lifecycle.activations();
                    logic.on_activate();
                    if matches!(ev, Event::Tick) {
                        continue;
                    }
                }
                let flow = match ev {
                    Event::Input(Some(m)) => logic.on_input(m),
                    Event::Input(None) => logic.on_undecodable(),
                    Event::Tick => logic.on_tick(),
                    Event::Stop => break,
                };
                if flow == Flow::Done {
                    break;
                }
            }
        });
    }
}
