//! `ipiv run`: the three nodes as three processes (`ipiv sim`, `ipiv noise`, `ipiv policy`)
//! plus a monitor node in this process that prints each episode's return and detection
//! statistics. Separate processes, as a ROS user runs them: a node that crashes or is killed
//! takes nothing else down, and each can be restarted alone. Ctrl-C stops all of them.

pub mod orphans;

use std::path::PathBuf;
use std::pin::pin;
use std::process::{Child, Command as Process, Stdio};
use std::time::{Duration, Instant};

use futures::StreamExt;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;

use crate::error::{Error, Result};
use crate::experiments::eval::EpisodeOutcome;
use crate::monitor::Monitor;
use crate::ros::framework::context::{node, DdsOptions};
use crate::ros::framework::runtime;
use crate::ros::{framework::lifecycle, tools::host_port};
use crate::wire::msgs::{CartPoleState, Diagnostics};
use crate::wire::topics;

/// One `ipiv run`.
#[derive(Debug, Clone, PartialEq)]
pub struct LaunchConfig {
    pub dds: DdsOptions,
    pub episodes: u32,
    /// The node set's config every child reads its section of (`ipiv sim --node-set FILE`
    /// …): what each node runs with, how many readers it waits for, and the recorder's.
    pub node_set: PathBuf,
    /// The bag directory the recorder (started when there is one) creates.
    pub record: Option<PathBuf>,
    /// Start the live view (`ipiv view`, its section of the node set's config).
    pub view: bool,
    /// The live view's host port, bound outside the namespace ([`host_port::claim`]): handed
    /// to the view child alone.
    pub host_listener: Option<std::os::fd::RawFd>,
    /// Give up (and stop the nodes) after this long.
    pub timeout: Duration,
    /// The step of the first noisy observation the noise node injects (None: no noise), so
    /// the monitor can tell false alarms from detections.
    pub onset: Option<u32>,
    /// The plant the simulator runs and its seed base, so the monitor scores the plant flag
    /// against its ground truth.
    pub plant: Option<(crate::env::Plant, u64)>,
    /// Restart a noise or policy node that died (exited unsuccessfully), up to this many times
    /// each (as ROS 2 launch's `respawn`); the simulator holds meanwhile. 0: a dead node ends
    /// the run.
    pub respawn: u32,
}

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
        let deadline = Instant::now() + Duration::from_secs(3);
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

/// Starts the node set, prints each episode as it ends (through `on_episode`), and stops
/// everything after `episodes` episodes, on Ctrl-C, on timeout, or when a node dies.
pub fn run(
    cfg: &LaunchConfig,
    on_episode: &mut dyn FnMut(u32, &EpisodeOutcome),
) -> Result<LaunchReport> {
    if cfg.episodes == 0 {
        return Err(Error::invalid("episodes", "0 (run at least one episode)"));
    }
    let stop_rx = runtime::stop_signal()?;
    let ctx = cfg.dds.context()?;
    // Declared before the node, so the node drops first (which tells its spinner to stop) and
    // the spinner then ends while the participant still runs ([`runtime::spawn_spinner`]).
    let _spinner;
    let mut node = node(&ctx, "monitor", ros2_client::NodeOptions::new())?;
    let state_sub = runtime::subscription::<CartPoleState>(&ctx, &mut node, topics::STATE)?;
    let diag_sub = runtime::subscription::<Diagnostics>(&ctx, &mut node, topics::DIAGNOSTICS)?;
    let obs_sub = runtime::subscription::<CartPoleState>(&ctx, &mut node, topics::OBSERVATION)?;
    // Also a reader of the other two topics, as the nodes count it (their samples are kept by
    // no one here; the recorder reads every topic).
    let _obs_sub = runtime::subscription::<CartPoleState>(&ctx, &mut node, topics::OBSERVATION)?;
    let _command_sub =
        runtime::subscription::<crate::wire::msgs::Command>(&ctx, &mut node, topics::COMMAND)?;
    // The simulator's parameter changes: a plant set during the run is no longer the one the
    // monitor scores the plant flag against.
    let param_sub = runtime::subscription::<crate::wire::rcl_interfaces::ParameterEvent>(
        &ctx,
        &mut node,
        topics::PARAMETER_EVENTS,
    )?;
    // The children start unconfigured (managed); each is configured and activated as soon as
    // its lifecycle services answer: downstream first, so the simulator starts last.
    let mut lifecycle_clients = std::collections::BTreeMap::new();
    for name in ["policy", "noise", "sim"] {
        lifecycle_clients.insert(name, lifecycle::change_state_client(&mut node, name)?);
    }
    _spinner = runtime::spawn_spinner(&mut node)?;
    let (activate_tx, activate_rx) = futures::channel::mpsc::unbounded::<&'static str>();
    for name in ["policy", "noise", "sim"] {
        let _ = activate_tx.unbounded_send(name);
    }
    let clients_ref = &lifecycle_clients;
    let activations = activate_rx.then(move |name| async move {
        let r = match clients_ref.get(name) {
            Some(c) => lifecycle::activate(c).await,
            None => Err("no such node".to_string()),
        };
        Event::Activated(name, r)
    });

    // Each child reads its own section of the node set's config.
    let args = ["--node-set".to_string(), cfg.node_set.display().to_string()];
    // The observers of the node set: the recorder and the live view.
    let mut recorder = Nodes(Vec::new());
    if cfg.record.is_some() {
        Nodes::spawn("record", &args, None, &mut recorder)?;
    }
    if cfg.view {
        let spawned = Nodes::spawn("view", &args, cfg.host_listener, &mut recorder);
        // The view has its copy of the host port (if any): ours closes, so once the view is
        // gone a client is refused instead of left waiting.
        if let Some(fd) = cfg.host_listener {
            host_port::close(fd);
        }
        spawned?;
    }
    let mut nodes = Nodes(Vec::new());
    for name in ["policy", "noise", "sim"] {
        Nodes::spawn(name, &args, None, &mut nodes)?;
    }

    enum Event {
        State(Box<ros2_client::ReadResult<(CartPoleState, ros2_client::MessageInfo)>>),
        Obs(Box<ros2_client::ReadResult<(CartPoleState, ros2_client::MessageInfo)>>),
        Diag(Box<ros2_client::ReadResult<(Diagnostics, ros2_client::MessageInfo)>>),
        Param(Option<crate::wire::rcl_interfaces::ParameterEvent>),
        Tick,
        Stop,
        Activated(&'static str, std::result::Result<(), String>),
    }
    let started = Instant::now();
    let mut monitor = Monitor::default();
    monitor.onset = cfg.onset;
    monitor.plant = cfg.plant;
    monitor.track_observations = true;
    let mut events = pin!(futures::stream::select(
        futures::stream::select(
            futures::stream::select(
                state_sub.async_stream().map(|r| Event::State(Box::new(r))),
                obs_sub.async_stream().map(|r| Event::Obs(Box::new(r))),
            ),
            futures::stream::select(
                diag_sub.async_stream().map(|r| Event::Diag(Box::new(r))),
                param_sub
                    .async_stream()
                    .map(|r| Event::Param(r.ok().map(|(e, _)| e))),
            ),
        ),
        futures::stream::select(
            futures::stream::select(
                runtime::ticker(Duration::from_millis(100)).map(|_| Event::Tick),
                stop_rx.map(|_| Event::Stop),
            ),
            activations,
        ),
    ));
    let mut sim_done_at: Option<Instant> = None;
    // The live view exited after the run started (it goes on without it).
    let mut view_gone = false;
    let mut restarts: std::collections::BTreeMap<&'static str, u32> = Default::default();
    let outcome: Result<()> = futures::executor::block_on(async {
        while let Some(ev) = events.next().await {
            // A message that completed an episode, or nothing.
            let completed = match ev {
                Event::Stop => return Err(Error::Interrupted),
                Event::Activated(name, Ok(())) => {
                    tracing::info!("the {name} node is active");
                    None
                }
                Event::Activated(name, Err(e)) => {
                    return Err(Error::process(
                        "run",
                        format!("activating the {name} node: {e}"),
                    ))
                }
                Event::State(r) => match *r {
                    Ok((s, _)) => monitor.on_state(&s),
                    Err(e) => {
                        tracing::warn!("{}: undecodable sample: {e:?}", topics::STATE.name);
                        None
                    }
                },
                Event::Obs(r) => match *r {
                    Ok((o, _)) => monitor.on_observation(&o),
                    Err(e) => {
                        tracing::warn!("{}: undecodable sample: {e:?}", topics::OBSERVATION.name);
                        None
                    }
                },
                Event::Diag(r) => match *r {
                    Ok((d, _)) => monitor.on_diagnostics_completing(&d),
                    Err(e) => {
                        tracing::warn!("{}: undecodable sample: {e:?}", topics::DIAGNOSTICS.name);
                        None
                    }
                },
                Event::Param(e) => {
                    if let Some(e) = e {
                        monitor.on_parameter_event(&e);
                    }
                    None
                }
                Event::Tick => {
                    if started.elapsed() > cfg.timeout {
                        return Err(Error::Timeout(format!(
                            "after {:.0} s with {} of {} episodes",
                            cfg.timeout.as_secs_f64(),
                            monitor.finished.len(),
                            cfg.episodes
                        )));
                    }
                    match nodes.exited() {
                        Some(("sim", s)) if s.success() => {
                            // Its last states may still be in flight: allow a moment.
                            let at = *sim_done_at.get_or_insert_with(Instant::now);
                            if at.elapsed() > Duration::from_secs(2) {
                                for (e, o, missing) in monitor.finish_incomplete() {
                                    tracing::warn!(
                                        "episode {e}: {missing} step(s) without diagnostics"
                                    );
                                    on_episode(e, &o);
                                }
                                if monitor.finished.len() >= cfg.episodes as usize {
                                    return Ok(());
                                }
                                return Err(Error::process(
                                    "run",
                                    format!(
                                        "the simulator finished, but the monitor saw only {} of {} episodes",
                                        monitor.finished.len(),
                                        cfg.episodes
                                    ),
                                ));
                            }
                        }
                        Some((name, s))
                            if name != "sim"
                                && !s.success()
                                && restarts.get(name).copied().unwrap_or(0) < cfg.respawn =>
                        {
                            let k = restarts.entry(name).or_insert(0);
                            *k += 1;
                            tracing::warn!(
                                "the {name} node exited ({s}); restarting it ({} of {})",
                                k,
                                cfg.respawn
                            );
                            eprintln!(
                                "the {name} node exited ({s}); restarting it ({k} of {})",
                                cfg.respawn
                            );
                            nodes.respawn(name)?;
                            // It starts unconfigured again.
                            let _ = activate_tx.unbounded_send(name);
                        }
                        Some((name, s)) => {
                            let why = if name == "sim" {
                                "the simulator is not respawned: its episodes would start over"
                                    .to_string()
                            } else if cfg.respawn > 0 {
                                format!(
                                    "restarted {} times already (--respawn {})",
                                    cfg.respawn, cfg.respawn
                                )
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
                    // A recorder that died loses the bag: the run ends. A live view that died
                    // before the first state (its port in use, say) would hold every node
                    // waiting for its reader: the run ends too; later the run goes on without
                    // it.
                    for (name, s) in recorder.all_exited() {
                        if name == "view" && monitor.states_received > 0 {
                            if !view_gone {
                                view_gone = true;
                                eprintln!("the live view exited ({s}); the run goes on without it");
                            }
                            continue;
                        }
                        return Err(Error::process(
                            "run",
                            format!(
                                "the {name} node exited early ({s}; its own message above says why)"
                            ),
                        ));
                    }
                    None
                }
            };
            if let Some((e, o)) = completed {
                on_episode(e, &o);
                if monitor.finished.len() >= cfg.episodes as usize {
                    return Ok(());
                }
            }
        }
        Ok(())
    });
    if outcome.is_ok() {
        // The simulator ends by itself after its last episode; the noise injector and the
        // policy may still be sending that episode's last samples. Give them a moment.
        let deadline = Instant::now() + Duration::from_secs(3);
        while Instant::now() < deadline
            && nodes
                .0
                .iter_mut()
                .any(|(n, _, c)| *n == "sim" && c.try_wait().ok().flatten().is_none())
        {
            std::thread::sleep(Duration::from_millis(10));
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    nodes.stop();
    // The recorder and the live view last, once every publisher is gone, so they have every
    // message.
    std::thread::sleep(Duration::from_millis(300));
    recorder.stop();
    for (name, _, c) in &mut recorder.0 {
        if let Ok(status) = c.wait() {
            // (A live view that died once the run was under way does not fail it.)
            let view_ran = *name == "view" && (view_gone || monitor.states_received > 0);
            if !status.success() && outcome.is_ok() && !view_ran {
                return Err(Error::process(*name, format!("exited with {status}")));
            }
        }
    }
    outcome?;
    Ok(LaunchReport {
        episodes: monitor.finished.iter().map(|(&k, &o)| (k, o)).collect(),
        wall_s: started.elapsed().as_secs_f64(),
        states_received: monitor.states_received,
        diagnostics_received: monitor.diagnostics_received,
        bag: cfg.record.clone(),
    })
}
