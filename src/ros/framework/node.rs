//! One node's skeleton, shared by the simulator, the noise injector and the policy: the stop
//! signal, the DDS context, the node with its parameter and lifecycle services, its
//! `/diagnostics` reporter and its spinner — set up in that order, torn down in the order that
//! stops every background task while the participant still runs — and the wait for matched
//! readers before the first sample. A node supplies its name, its parameter services, its
//! health counters and their report; between [`NodeSkeleton::new`] and [`NodeSkeleton::start`]
//! it creates its publishers and subscriptions; then it runs its own loop.

use std::time::Duration;

use futures::channel::mpsc::UnboundedReceiver;
use ros2_client::{Context, Node, NodeOptions, Publisher, Subscription};

use crate::error::Result;
use crate::ros::framework::context::{node, DdsOptions};
use crate::ros::framework::health::{self, Report, Reporter, Shared};
use crate::ros::framework::lifecycle::{self, Lifecycle, LifecycleServices};
use crate::ros::framework::parameter_services::ParameterServices;
use crate::ros::framework::runtime::{self, ServiceThread};
use crate::wire::topics::Topic;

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
    _lifecycle_services: LifecycleServices,
    _parameters: ParameterServices,
    node: Node,
    spinner: Option<ServiceThread>,
    ctx: Context,
    identity: Identity,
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
        let lifecycle = Lifecycle::new(managed);
        let lifecycle_services = lifecycle::serve(&mut node, lifecycle.clone())?;
        Ok(Self {
            reporter: None,
            _lifecycle_services: lifecycle_services,
            _parameters: parameters,
            node,
            spinner: None,
            ctx,
            identity,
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

    /// Waits until `n` readers of `publisher` (on `topic`) are matched; false if stopped
    /// first.
    pub fn wait_for_readers<M: serde::Serialize>(
        &mut self,
        publisher: &Publisher<M>,
        topic: &str,
        n: usize,
    ) -> bool {
        runtime::wait_for_readers(&self.node, publisher, topic, n, &mut self.stop)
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
}
