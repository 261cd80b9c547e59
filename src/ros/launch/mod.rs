//! `ipiv run`: the three nodes as three processes (`ipiv sim`, `ipiv noise`, `ipiv policy`)
//! plus a monitor node in this process that prints each episode's return and detection
//! statistics. Separate processes, as a ROS user runs them: a node that crashes or is killed
//! takes nothing else down, and each can be restarted alone. Ctrl-C stops all of them.

pub mod orphans;
pub mod plan;

use std::path::{Path, PathBuf};
use std::pin::pin;
use std::process::{Child, Command as Process, Stdio};
use std::time::{Duration, Instant};

use futures::StreamExt;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;

use crate::error::{Error, Result, DISCOVERY_STALLED_EXIT};
use crate::experiments::eval::EpisodeOutcome;
use crate::monitor::Monitor;
use crate::ros::framework::context::{node, CLOSE_WITHIN};
use crate::ros::framework::runtime;
use crate::ros::launch::plan::RunPlan;
use crate::ros::{framework::lifecycle, tools::host_port};
use crate::wire::msgs::{CartPoleState, Diagnostics};
use crate::wire::topics;

/// What the monitor saw.
#[derive(Debug, Clone)]
pub struct LaunchReport {
    /// Episode index and outcome, in order.
    pub episodes: Vec<(u32, EpisodeOutcome)>,
    pub wall_s: f64,
    pub states_received: u64,
    pub diagnostics_received: u64,
    /// The bag recorded, if any.
    pub bag: Option<PathBuf>,
}

/// The node processes: (node name, its arguments, the process).
struct Nodes(Vec<(&'static str, Vec<String>, Child)>);

impl Nodes {
    /// Starts node `name`; `listener`: a descriptor it alone inherits ([`host_port::hand_to`]).
    fn start(
        name: &'static str,
        args: &[String],
        listener: Option<std::os::fd::RawFd>,
    ) -> Result<Child> {
        let exe = std::env::current_exe()
            .map_err(|e| Error::process("ipiv executable", e.to_string()))?;
        let mut cmd = Process::new(exe);
        cmd.arg(name).args(args).stdin(Stdio::null());
        host_port::hand_to(&mut cmd, listener);
        // Killed outright, the launcher takes its children with it.
        orphans::die_with_parent(&mut cmd);
        cmd.spawn()
            .map_err(|e| Error::process(format!("starting the {name} node"), e.to_string()))
    }

    fn spawn(
        name: &'static str,
        args: &[String],
        listener: Option<std::os::fd::RawFd>,
        list: &mut Nodes,
    ) -> Result<()> {
        let child = Self::start(name, args, listener)?;
        list.0.push((name, args.to_vec(), child));
        Ok(())
    }

    /// Starts node `name` again with its arguments (its old process has exited).
    fn respawn(&mut self, name: &str) -> Result<()> {
        if let Some((n, args, child)) = self.0.iter_mut().find(|(n, _, _)| *n == name) {
            *child = Self::start(n, args, None)?;
        }
        Ok(())
    }

    /// The first node that exited, with its status.
    fn exited(&mut self) -> Option<(&'static str, std::process::ExitStatus)> {
        self.all_exited().into_iter().next()
    }

    /// Every node that exited, with its status, in start order.
    fn all_exited(&mut self) -> Vec<(&'static str, std::process::ExitStatus)> {
        self.0
            .iter_mut()
            .filter_map(|(n, _, c)| c.try_wait().ok().flatten().map(|s| (*n, s)))
            .collect()
    }

    /// SIGINT to every node still running, then SIGKILL after a grace period.
    fn stop(&mut self) {
        for (_, _, c) in &mut self.0 {
            if c.try_wait().ok().flatten().is_none() {
                let _ = kill(Pid::from_raw(c.id() as i32), Signal::SIGINT);
            }
        }
        // (longer than a participant may take to close: a stuck one is left behind after it)
        let deadline = Instant::now() + CLOSE_WITHIN + Duration::from_secs(4);
        for (name, _, c) in &mut self.0 {
            while c.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(10));
            }
            if c.try_wait().ok().flatten().is_none() {
                tracing::warn!("{name} node did not stop on SIGINT; killing it");
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}

impl Drop for Nodes {
    fn drop(&mut self) {
        self.stop();
    }
}

/// What the launcher's loop reacts to.
enum Event {
    State(Box<ros2_client::ReadResult<(CartPoleState, ros2_client::MessageInfo)>>),
    Obs(Box<ros2_client::ReadResult<(CartPoleState, ros2_client::MessageInfo)>>),
    Diag(Box<ros2_client::ReadResult<(Diagnostics, ros2_client::MessageInfo)>>),
    Param(Option<crate::wire::rcl_interfaces::ParameterEvent>),
    Tick,
    Stop,
    Changed(&'static str, Change, std::result::Result<(), String>),
}

/// A lifecycle change the launcher asks of a node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Change {
    /// Configure and activate it (it starts, or was restarted, unconfigured).
    Activate,
    /// Pause it: the simulator, while a dead node is restarted, so that no step goes by
    /// unanswered; activated again, it waits for a steady loop before it steps on.
    Deactivate,
}

/// How often the launcher looks for a node that exited: within a fraction of the real-time
/// clock's 20 ms period, so that the simulator is paused before it misses more than a step or
/// two of a node that died.
const WATCH_PERIOD: Duration = Duration::from_millis(5);

/// The monitor node in this process: a reader of every topic (as the nodes count readers), of
/// the simulator's parameter changes (a plant set during the run is no longer the one the
/// plant flag is scored against) and a lifecycle client of each node.
struct MonitorNode {
    // Fields drop in this order: the readers and clients, then the node (which tells the
    // spinner to stop), then the spinner's guard (which waits for it while the participant
    // still runs: [`runtime::spawn_spinner`]), then the context.
    state: ros2_client::Subscription<CartPoleState>,
    obs: ros2_client::Subscription<CartPoleState>,
    diag: ros2_client::Subscription<Diagnostics>,
    params: ros2_client::Subscription<crate::wire::rcl_interfaces::ParameterEvent>,
    // A reader of the fourth topic too (the nodes count one monitor reader per topic); its
    // samples are kept by no one here.
    _command: ros2_client::Subscription<crate::wire::msgs::Command>,
    lifecycle: std::collections::BTreeMap<&'static str, lifecycle::ChangeStateClient>,
    _node: ros2_client::Node,
    _spinner: runtime::ServiceThread,
    _ctx: crate::ros::framework::context::Participant,
}

/// The nodes, downstream first: each is configured and activated as soon as its lifecycle
/// services answer, so the simulator starts last.
const NODES: [&str; 3] = ["policy", "noise", "sim"];

impl MonitorNode {
    fn new(dds: &crate::ros::framework::context::DdsOptions) -> Result<Self> {
        let ctx = dds.context()?;
        let mut node = node(&ctx, "monitor", ros2_client::NodeOptions::new())?;
        let sub =
            |node: &mut ros2_client::Node, t| runtime::subscription::<CartPoleState>(&ctx, node, t);
        let state = sub(&mut node, topics::STATE)?;
        let obs = sub(&mut node, topics::OBSERVATION)?;
        let command = runtime::subscription(&ctx, &mut node, topics::COMMAND)?;
        let diag = runtime::subscription(&ctx, &mut node, topics::DIAGNOSTICS)?;
        let params = runtime::subscription(&ctx, &mut node, topics::PARAMETER_EVENTS)?;
        let mut clients = std::collections::BTreeMap::new();
        for name in NODES {
            clients.insert(name, lifecycle::change_state_client(&mut node, name)?);
        }
        Ok(Self {
            _spinner: runtime::spawn_spinner(&mut node)?,
            state,
            obs,
            diag,
            params,
            _command: command,
            lifecycle: clients,
            _node: node,
            _ctx: ctx,
        })
    }
}

/// What the supervisor decides after a tick.
enum Verdict {
    GoOn,
    /// Every episode is in.
    Done,
}

/// The child processes and what became of them: restarts made, the simulator's end, a live
/// view gone.
struct Supervisor<'a> {
    plan: &'a RunPlan,
    nodes: Nodes,
    /// The recorder and the live view.
    observers: Nodes,
    started: Instant,
    sim_done_at: Option<Instant>,
    /// The live view exited after the run started (it goes on without it).
    view_gone: bool,
    restarts: std::collections::BTreeMap<&'static str, u32>,
    /// Fresh starts after a discovery stall, per node ([`Supervisor::start_afresh`]).
    fresh_starts: std::collections::BTreeMap<&'static str, u32>,
    /// The nodes asked to activate whose activation has not answered yet (named if the run
    /// times out).
    inactive: std::collections::BTreeSet<&'static str>,
}

impl<'a> Supervisor<'a> {
    /// Starts the observers (so they miss nothing), then the nodes; each child reads its own
    /// part of the plan in `plan_file`.
    fn start(
        plan: &'a RunPlan,
        plan_file: &Path,
        host_listener: Option<std::os::fd::RawFd>,
    ) -> Result<Self> {
        let args = ["--plan".to_string(), plan_file.display().to_string()];
        let mut observers = Nodes(Vec::new());
        if plan.parts().record.is_some() {
            Nodes::spawn("record", &args, None, &mut observers)?;
        }
        if plan.parts().view.is_some() {
            let spawned = Nodes::spawn("view", &args, host_listener, &mut observers);
            // The view has its copy of the host port (if any): ours closes, so once the view
            // is gone a client is refused instead of left waiting.
            if let Some(fd) = host_listener {
                host_port::close(fd);
            }
            spawned?;
        }
        let mut nodes = Nodes(Vec::new());
        for name in NODES {
            Nodes::spawn(name, &args, None, &mut nodes)?;
        }
        Ok(Self {
            plan,
            nodes,
            observers,
            started: Instant::now(),
            sim_done_at: None,
            view_gone: false,
            restarts: Default::default(),
            fresh_starts: Default::default(),
            inactive: NODES.into_iter().collect(),
        })
    }

    /// Every [`WATCH_PERIOD`]: the time limit, a node that exited (the simulator done, or one
    /// to restart, or the end of the run), an observer that died.
    fn on_tick(
        &mut self,
        monitor: &mut Monitor,
        on_episode: &mut dyn FnMut(u32, &EpisodeOutcome),
        change: &futures::channel::mpsc::UnboundedSender<(&'static str, Change)>,
    ) -> Result<Verdict> {
        let (episodes, respawn) = (self.plan.episodes(), self.plan.parts().respawn);
        let timeout = self.plan.parts().timeout;
        if self.started.elapsed() > timeout {
            let inactive = match self.inactive.is_empty() {
                true => String::new(),
                false => format!(
                    "; not active yet: {} (its change_state service never answered)",
                    self.inactive.iter().copied().collect::<Vec<_>>().join(", ")
                ),
            };
            return Err(Error::Timeout(format!(
                "after {:.0} s with {} of {episodes} episodes{inactive}",
                timeout.as_secs_f64(),
                monitor.finished.len(),
            )));
        }
        match self.nodes.exited() {
            Some(("sim", s)) if s.success() => {
                // Its last states may still be in flight: allow a moment.
                let at = *self.sim_done_at.get_or_insert_with(Instant::now);
                if at.elapsed() > Duration::from_secs(2) {
                    for (e, o, missing) in monitor.finish_incomplete() {
                        tracing::warn!("episode {e}: {missing} step(s) without diagnostics");
                        on_episode(e, &o);
                    }
                    if monitor.finished.len() >= episodes as usize {
                        return Ok(Verdict::Done);
                    }
                    return Err(Error::process(
                        "run",
                        format!(
                            "the simulator finished, but the monitor saw only {} of {episodes} episodes",
                            monitor.finished.len(),
                        ),
                    ));
                }
            }
            Some((name, s)) if s.code() == Some(i32::from(DISCOVERY_STALLED_EXIT)) => {
                self.start_afresh(name, change)?;
            }
            Some((name, s))
                if name != "sim"
                    && !s.success()
                    && self.restarts.get(name).copied().unwrap_or(0) < respawn =>
            {
                let k = self.restarts.entry(name).or_insert(0);
                *k += 1;
                tracing::warn!("the {name} node exited ({s}); restarting it ({k} of {respawn})");
                eprintln!("the {name} node exited ({s}); restarting it ({k} of {respawn})");
                // In order: the simulator pauses (no step goes by unanswered), the node starts
                // again unconfigured and is activated, and then the simulator, which steps on
                // once the new node answers it steadily (its secured paths up).
                let _ = change.unbounded_send(("sim", Change::Deactivate));
                self.nodes.respawn(name)?;
                self.inactive.extend([name, "sim"]);
                let _ = change.unbounded_send((name, Change::Activate));
                let _ = change.unbounded_send(("sim", Change::Activate));
            }
            Some((name, s)) => {
                let why = if name == "sim" {
                    "the simulator is not respawned: its episodes would start over".to_string()
                } else if respawn > 0 {
                    format!("restarted {respawn} times already (--respawn {respawn})")
                } else {
                    "--respawn N restarts a dead noise or policy node".to_string()
                };
                return Err(Error::process(
                    "run",
                    format!("the {name} node exited early ({s}); {why}"),
                ));
            }
            None => {}
        }
        // A recorder that died loses the bag: the run ends. A live view that died before the
        // first state (its port in use, say) would hold every node waiting for its reader:
        // the run ends too; later the run goes on without it.
        for (name, s) in self.observers.all_exited() {
            if name == "view" && monitor.states_received > 0 {
                if !self.view_gone {
                    self.view_gone = true;
                    eprintln!("the live view exited ({s}); the run goes on without it");
                }
                continue;
            }
            return Err(Error::process(
                "run",
                format!("the {name} node exited early ({s}; its own message above says why)"),
            ));
        }
        Ok(Verdict::GoOn)
    }

    /// Starts node `name` again after it gave up on discovery ([`DISCOVERY_STALLED_EXIT`]:
    /// before its first sample on the node set's topics, so nothing is lost, and not counted
    /// against `--respawn`): a new participant starts discovery and, secured, the key exchange
    /// over with every peer. The simulator is not paused (a request to a simulator being
    /// started afresh itself could fail the run): it cannot step past a node that never
    /// answered, since its clock starts only on answers (lockstep: each step's; real time: the
    /// first period's, and a steady loop's after a respawn). Bounded by the run's time limit.
    fn start_afresh(
        &mut self,
        name: &'static str,
        change: &futures::channel::mpsc::UnboundedSender<(&'static str, Change)>,
    ) -> Result<()> {
        let k = self.fresh_starts.entry(name).or_insert(0);
        *k += 1;
        let why = format!(
            "the {name} node gave up waiting for its readers (its message above says which); \
             starting it afresh on a new participant (fresh start {k})"
        );
        tracing::warn!("{why}");
        eprintln!("{why}");
        self.nodes.respawn(name)?;
        self.inactive.insert(name);
        let _ = change.unbounded_send((name, Change::Activate));
        Ok(())
    }

    /// Stops the nodes, then the observers once every publisher is gone (so they have every
    /// message); a finished run lets the nodes send their last samples first.
    fn finish(mut self, outcome: Result<()>, monitor: &Monitor) -> Result<()> {
        if outcome.is_ok() {
            // The simulator ends by itself after its last episode; the noise injector and the
            // policy may still be sending that episode's last samples. Give them a moment.
            let deadline = Instant::now() + Duration::from_secs(3);
            while Instant::now() < deadline
                && self
                    .nodes
                    .0
                    .iter_mut()
                    .any(|(n, _, c)| *n == "sim" && c.try_wait().ok().flatten().is_none())
            {
                std::thread::sleep(Duration::from_millis(10));
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        self.nodes.stop();
        std::thread::sleep(Duration::from_millis(300));
        self.observers.stop();
        for (name, _, c) in &mut self.observers.0 {
            if let Ok(status) = c.wait() {
                // (A live view that died once the run was under way does not fail it.)
                let view_ran = *name == "view" && (self.view_gone || monitor.states_received > 0);
                if !status.success() && outcome.is_ok() && !view_ran {
                    return Err(Error::process(*name, format!("exited with {status}")));
                }
            }
        }
        outcome
    }
}

/// A sample the monitor reads, or a warning for one it cannot; the episode it completed.
fn on_sample(monitor: &mut Monitor, ev: Event) -> Option<(u32, EpisodeOutcome)> {
    fn read<M>(
        r: ros2_client::ReadResult<(M, ros2_client::MessageInfo)>,
        topic: &str,
    ) -> Option<M> {
        r.map(|(m, _)| m)
            .map_err(|e| tracing::warn!("{topic}: undecodable sample: {e:?}"))
            .ok()
    }
    match ev {
        Event::State(r) => read(*r, topics::STATE.name).and_then(|s| monitor.on_state(&s)),
        Event::Obs(r) => {
            read(*r, topics::OBSERVATION.name).and_then(|o| monitor.on_observation(&o))
        }
        Event::Diag(r) => {
            read(*r, topics::DIAGNOSTICS.name).and_then(|d| monitor.on_diagnostics_completing(&d))
        }
        Event::Param(Some(e)) => {
            monitor.on_parameter_event(&e);
            None
        }
        _ => None,
    }
}

/// Runs `plan` (written to `plan_file`, which each child reads): starts the node set, prints
/// each episode as it ends (through `on_episode`), and stops everything after its episodes, on
/// Ctrl-C, on timeout, or when a node dies. `host_listener`: the live view's host port, bound
/// outside the namespace ([`host_port::claim`]), handed to the view alone.
pub fn run(
    plan: &RunPlan,
    plan_file: &Path,
    host_listener: Option<std::os::fd::RawFd>,
    on_episode: &mut dyn FnMut(u32, &EpisodeOutcome),
) -> Result<LaunchReport> {
    let stop_rx = runtime::stop_signal()?;
    let mon = MonitorNode::new(&plan.parts().sim.dds)?;
    // The children start unconfigured (managed); each is activated as its services answer.
    // The changes are made one at a time, in the order asked.
    let (change_tx, change_rx) = futures::channel::mpsc::unbounded::<(&'static str, Change)>();
    for name in NODES {
        let _ = change_tx.unbounded_send((name, Change::Activate));
    }
    let clients = &mon.lifecycle;
    // (a try takes a second or more: activation may take the whole time limit)
    let tries = u32::try_from(plan.parts().timeout.as_secs().max(60)).unwrap_or(u32::MAX);
    let changes = change_rx.then(move |(name, change)| async move {
        let r = match (clients.get(name), change) {
            (Some(c), Change::Activate) => lifecycle::activate(c, tries).await,
            (Some(c), Change::Deactivate) => lifecycle::deactivate(c).await,
            (None, _) => Err("no such node".to_string()),
        };
        Event::Changed(name, change, r)
    });
    let mut sup = Supervisor::start(plan, plan_file, host_listener)?;
    let mut monitor = Monitor::default();
    monitor.onset = plan.onset();
    monitor.plant = Some((plan.parts().sim.physics, plan.parts().sim.seed_base));
    monitor.track_observations = true;
    let samples = futures::stream::select(
        futures::stream::select(
            mon.state.async_stream().map(|r| Event::State(Box::new(r))),
            mon.obs.async_stream().map(|r| Event::Obs(Box::new(r))),
        ),
        futures::stream::select(
            mon.diag.async_stream().map(|r| Event::Diag(Box::new(r))),
            mon.params
                .async_stream()
                .map(|r| Event::Param(r.ok().map(|(e, _)| e))),
        ),
    );
    let control = futures::stream::select(
        futures::stream::select(
            runtime::ticker(WATCH_PERIOD).map(|_| Event::Tick),
            stop_rx.map(|_| Event::Stop),
        ),
        changes,
    );
    let mut events = pin!(futures::stream::select(samples, control));
    let outcome: Result<()> = futures::executor::block_on(async {
        while let Some(ev) = events.next().await {
            let completed = match ev {
                Event::Stop => return Err(Error::Interrupted),
                Event::Changed(name, change, Ok(())) => {
                    if matches!(change, Change::Activate) {
                        sup.inactive.remove(name);
                    }
                    let now = match change {
                        Change::Activate => "active",
                        Change::Deactivate => "paused",
                    };
                    tracing::info!("the {name} node is {now}");
                    None
                }
                Event::Changed(name, change, Err(e)) => {
                    let doing = match change {
                        Change::Activate => "activating",
                        Change::Deactivate => "pausing",
                    };
                    let why = format!("{doing} the {name} node: {e}");
                    return Err(Error::process("run", why));
                }
                Event::Tick => match sup.on_tick(&mut monitor, on_episode, &change_tx)? {
                    Verdict::Done => return Ok(()),
                    Verdict::GoOn => None,
                },
                ev => on_sample(&mut monitor, ev),
            };
            if let Some((e, o)) = completed {
                on_episode(e, &o);
                if monitor.finished.len() >= plan.episodes() as usize {
                    return Ok(());
                }
            }
        }
        Ok(())
    });
    let started = sup.started;
    sup.finish(outcome, &monitor)?;
    let wall_s = started.elapsed().as_secs_f64();
    Ok(LaunchReport {
        episodes: monitor.finished.iter().map(|(&k, &o)| (k, o)).collect(),
        wall_s,
        states_received: monitor.states_received,
        diagnostics_received: monitor.diagnostics_received,
        bag: plan.parts().record.as_ref().map(|r| r.out.clone()),
    })
}
