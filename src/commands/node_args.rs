//! The node commands' arguments — `ipiv sim`, `noise`, `policy`, `record` and `view` — as a
//! user types them. A child of `ipiv run` is given its run plan instead (`--plan FILE`,
//! [`crate::ros::launch::plan::RunPlan`]) and reads its own part of it.

use std::path::PathBuf;

use crate::agent::selection::Mode;
use crate::commands::args::{InjectionArgs, PhysicsArgs};
use crate::ros::framework::context::DdsOptions;
use crate::ros::nodes::sim_clock::Clock;

pub use crate::ros::nodes::policy_config::Controller as ControllerArg;

/// A clap `ValueEnum`'s name on the command line.
pub fn value_name(v: &impl clap::ValueEnum) -> String {
    v.to_possible_value()
        .map(|p| p.get_name().to_string())
        .unwrap_or_default()
}

/// How the DDS context is chosen (besides ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE).
#[derive(Debug, Clone, clap::Args)]
pub struct DdsArgs {
    /// Discovery and traffic on 127.0.0.1 only (as ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST).
    #[arg(long)]
    pub localhost_only: bool,
    /// The DDS Security enclave to run in, with ROS_SECURITY_ENABLE=true (as a ROS 2 node's
    /// `--ros-args --enclave`; ROS_SECURITY_ENCLAVE_OVERRIDE wins; default `/`): its files
    /// are ROS_SECURITY_KEYSTORE/enclaves/ENCLAVE.
    #[arg(long, value_name = "ENCLAVE")]
    pub enclave: Option<String>,
}

impl DdsArgs {
    pub fn options(&self) -> anyhow::Result<DdsOptions> {
        if let Some(e) = &self.enclave {
            crate::ros::framework::security::set_enclave_arg(e);
        }
        Ok(DdsOptions::from_env(self.localhost_only)?)
    }
}

/// Which clock the simulator runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ClockArg {
    /// Step as soon as the command for the current step arrives (deterministic).
    Lockstep,
    /// One step every --period-ms; a late command is a deadline miss and the last one is held.
    RealTime,
}

/// Whether a node is managed (REP-2006 lifecycle).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct LifecycleArgs {
    /// Start unconfigured, as a managed lifecycle node: publish nothing until configured and
    /// activated through `~/change_state` (`ros2 lifecycle set /ipiv/sim configure`, then
    /// `activate`; `ipiv run` does it for its children). Without it the node starts active,
    /// and still offers the lifecycle services.
    #[arg(long)]
    pub managed: bool,
}

/// How a node process is scheduled.
#[derive(Debug, Clone, clap::Args)]
pub struct SchedArgs {
    /// Run this node under SCHED_FIFO at this priority (1–99; 0: the normal scheduler) — what
    /// `ipiv run --clock real-time` gives its nodes. Without root or CAP_SYS_NICE it is
    /// refused with a warning and the node runs under the normal scheduler.
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u8).range(0..=i64::from(*crate::ros::framework::priority::FIFO.end())))]
    pub rt_priority: u8,
}

impl SchedArgs {
    /// The SCHED_FIFO priority asked for (None: the normal scheduler).
    pub fn priority(&self) -> Option<crate::ros::framework::priority::Priority> {
        crate::ros::framework::priority::Priority::new(self.rt_priority).ok()
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct SimArgs {
    #[command(flatten)]
    pub dds: DdsArgs,
    #[command(flatten)]
    pub sched: SchedArgs,
    #[command(flatten)]
    pub lifecycle: LifecycleArgs,
    /// Episode k starts from the reset stream of seed SEED_BASE + k (default: the seed
    /// register's reporting range).
    #[arg(long, default_value_t = crate::seed_register::REPORTING.start)]
    pub seed_base: u64,
    /// First episode index (to resume a run).
    #[arg(long, default_value_t = 0)]
    pub start_episode: u32,
    /// Stop after this many episodes (default: run until stopped).
    #[arg(long)]
    pub episodes: Option<u32>,
    #[arg(long, value_enum, default_value = "lockstep")]
    pub clock: ClockArg,
    #[command(flatten)]
    pub plant: PhysicsArgs,
    /// Real-time step period τ (1 ms to 60 s).
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(Clock::PERIOD_MS))]
    pub period_ms: u64,
    /// Lockstep: re-send the current state this often while no command answers it (1 ms to 60 s).
    #[arg(long, default_value_t = Clock::DEFAULT_RESEND_MS,
          value_parser = clap::value_parser!(u64).range(Clock::PERIOD_MS))]
    pub resend_ms: u64,
    /// Matched /cartpole/state readers to wait for before the first step (at most 64).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(0..=64))]
    pub readers: u8,
    /// Real-time: start the clock only once N periods in a row have each seen a command answer
    /// the first state, re-sending it every period until then (0: at once; `ipiv run` asks for
    /// 1, and for a second's worth when secured: a secured node set's paths come up after
    /// they matched).
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub await_answers: u32,
    /// Write the run's summary (returns, steps/s, latency, misses) here as JSON.
    #[arg(long)]
    pub summary: Option<PathBuf>,
    /// Do not print the summary line at the end (`ipiv run` prints its own).
    #[arg(long, hide = true)]
    pub quiet: bool,
    /// This node's part of a run plan, as `ipiv run` starts its children; the rest of the
    /// command line is then ignored.
    #[arg(long, hide = true)]
    pub plan: Option<PathBuf>,
}

#[derive(Debug, Clone, clap::Args)]
pub struct NoiseArgs {
    #[command(flatten)]
    pub dds: DdsArgs,
    #[command(flatten)]
    pub sched: SchedArgs,
    #[command(flatten)]
    pub lifecycle: LifecycleArgs,
    /// Noise scale σ (raw state units; one outside its range is refused, naming it); ROS
    /// parameter `sigma`.
    #[arg(long, default_value_t = 0.0)]
    pub sigma: f64,
    #[command(flatten)]
    pub injection: InjectionArgs,
    /// Episode k draws its noise from seed SEED_BASE + k (default: the seed register's
    /// reporting range).
    #[arg(long, default_value_t = crate::seed_register::REPORTING.start)]
    pub seed_base: u64,
    /// Matched /cartpole/observation readers to wait for before the first sample (at most 64).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(0..=64))]
    pub readers: u8,
    #[command(flatten)]
    pub robot: NoiseRobotArgs,
    /// This node's part of a run plan, as `ipiv run` starts its children; the rest of the
    /// command line is then ignored.
    #[arg(long, hide = true)]
    pub plan: Option<PathBuf>,
}

/// The noise injector's robot contract ([`crate::ros::nodes::robot_noise`]).
#[derive(Debug, Clone, clap::Args)]
pub struct NoiseRobotArgs {
    /// Perturb a robot's sensor_msgs/JointState instead of the lab's states: the cart's and
    /// the pole's positions and velocities, from power-on (no episodes).
    #[arg(long = "robot")]
    pub robot: bool,
    /// The true joint states to read (with --robot; its --warmup counts readings from
    /// power-on: 0 for noise from the first).
    #[arg(long = "joint-states", default_value = crate::wire::topics::JOINT_STATES)]
    pub input: String,
    /// The perturbed copy to publish (with --robot).
    #[arg(long = "noisy-joint-states", default_value = crate::wire::topics::NOISY_JOINT_STATES)]
    pub output: String,
    #[command(flatten)]
    pub joints: JointArgs,
}

impl NoiseRobotArgs {
    /// The contract asked for (None without --robot), checked.
    pub fn contract(&self) -> anyhow::Result<Option<crate::ros::nodes::robot_noise::RobotNoise>> {
        if !self.robot {
            return Ok(None);
        }
        let c = crate::ros::nodes::robot_noise::RobotNoise {
            input: self.input.clone(),
            output: self.output.clone(),
            joints: self.joints.joints(),
        };
        c.validate()?;
        Ok(Some(c))
    }
}

/// The policy's model and selection arguments (shared by `ipiv policy` and `ipiv run`).
#[derive(Debug, Clone, clap::Args)]
pub struct PolicyModelArgs {
    /// IPIV checkpoint; default: the shipped one.
    #[arg(long)]
    pub ipiv: Option<PathBuf>,
    /// Vanilla checkpoint for the backup modes; default: the shipped one.
    #[arg(long)]
    pub vanilla: Option<PathBuf>,
    /// Selection mode (ROS parameter `mode`): none, rolling, backup, rolling+backup, estimate,
    /// filtered, hybrid or model-backup; default: none for `ipiv policy`, estimate for `ipiv run` (which
    /// tells the policy's filter the noise it injects).
    #[arg(long)]
    pub mode: Option<Mode>,
    /// AIS (ROS parameter `ais`), K, W and w.
    #[command(flatten)]
    pub selection: crate::commands::args::SelectionArgs,
    /// What acts: IPIV-DQN, or a reference LQR (the IPIV network still evaluates every step
    /// and the diagnostics report its intervals, with used = lqr).
    #[arg(long, value_enum, default_value = "ipiv")]
    pub controller: ControllerArg,
}

impl PolicyModelArgs {
    /// The selection mode (none unless given).
    pub fn mode(&self) -> Mode {
        self.mode.unwrap_or(Mode::None)
    }
}

/// The names of a cart-pole's two joints in a robot's JointState.
#[derive(Debug, Clone, clap::Args)]
pub struct JointArgs {
    /// The cart's prismatic joint in the JointState (dm_control's cart-pole: `slider`).
    #[arg(long, default_value = "slider")]
    pub cart_joint: String,
    /// The pole's revolute joint, 0 rad upright (dm_control's cart-pole: `hinge_1`).
    #[arg(long, default_value = "hinge_1")]
    pub pole_joint: String,
}

impl JointArgs {
    pub fn joints(&self) -> crate::wire::robot_msgs::CartPoleJoints {
        crate::wire::robot_msgs::CartPoleJoints {
            cart: self.cart_joint.clone(),
            pole: self.pole_joint.clone(),
        }
    }
}

/// The policy's robot contract ([`crate::ros::nodes::robot_contract`]).
#[derive(Debug, Clone, clap::Args)]
pub struct PolicyRobotArgs {
    /// Speak the robot contract instead of the lab's: sensor_msgs/JointState in, a ros2_control
    /// effort controller's std_msgs/Float64MultiArray out, no episodes; a decision per 20-ms
    /// period from the readings' stamps.
    #[arg(long)]
    pub robot: bool,
    /// The JointState topic to read (with --robot).
    #[arg(long, default_value = crate::wire::topics::JOINT_STATES)]
    pub joint_states: String,
    #[command(flatten)]
    pub joints: JointArgs,
    /// The effort controller's commands topic (with --robot).
    #[arg(long, default_value = crate::wire::topics::EFFORT_COMMANDS)]
    pub commands: String,
    /// The joints the effort controller owns, in its order, comma-separated; the cart's gets
    /// the force, the others 0 (default: the cart's joint alone).
    #[arg(long, value_delimiter = ',')]
    pub controller_joints: Vec<String>,
    /// An action's force on the cart, newtons.
    #[arg(long, default_value_t = crate::env::Params::default().force_mag)]
    pub force: f64,
    /// Also publish the cart's force as std_msgs/Float64 on this topic.
    #[arg(long, value_name = "TOPIC")]
    pub effort_topic: Option<String>,
    /// Where the diagnostics go (with --robot; a second robot's policy: its own).
    #[arg(long, value_name = "TOPIC", default_value = "/ipiv/diagnostics")]
    pub diagnostics_topic: String,
    /// The cart's travel either side of its 0 on the rail, metres (with --robot): when the
    /// estimate heads past half of it, the LQR on the estimate brings the cart back to the
    /// middle before the networks act again (used = rail); 0: no guard. Default: CartPole-v1's
    /// 2.4 m; dm_control's cart-pole: 1.8.
    #[arg(long, value_name = "M", default_value_t = crate::agent::rail_guard::CARTPOLE_HALF_TRAVEL_M)]
    pub rail: f64,
}

impl PolicyRobotArgs {
    /// The contract asked for (None without --robot), checked.
    pub fn contract(
        &self,
    ) -> anyhow::Result<Option<crate::ros::nodes::robot_contract::RobotContract>> {
        if !self.robot {
            return Ok(None);
        }
        let c = crate::ros::nodes::robot_contract::RobotContract {
            joint_states: self.joint_states.clone(),
            joints: self.joints.joints(),
            commands: self.commands.clone(),
            controller_joints: if self.controller_joints.is_empty() {
                vec![self.joints.cart_joint.clone()]
            } else {
                self.controller_joints.clone()
            },
            force: self.force,
            effort: self.effort_topic.clone(),
            diagnostics: self.diagnostics_topic.clone(),
            rail: self.rail,
        };
        c.validate()?;
        Ok(Some(c))
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct PolicyArgs {
    #[command(flatten)]
    pub dds: DdsArgs,
    #[command(flatten)]
    pub sched: SchedArgs,
    #[command(flatten)]
    pub lifecycle: LifecycleArgs,
    #[command(flatten)]
    pub model: PolicyModelArgs,
    #[command(flatten)]
    pub estimator: crate::commands::args::EstimatorArgs,
    /// Matched /cartpole/command readers to wait for before the first decision (at most 64).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(0..=64))]
    pub command_readers: u8,
    /// Matched /ipiv/diagnostics readers to wait for before the first decision (at most 64).
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u8).range(0..=64))]
    pub diagnostics_readers: u8,
    #[command(flatten)]
    pub robot: PolicyRobotArgs,
    /// This node's part of a run plan, as `ipiv run` starts its children; the rest of the
    /// command line is then ignored.
    #[arg(long, hide = true)]
    pub plan: Option<PathBuf>,
}

#[derive(Debug, Clone, clap::Args)]
pub struct RecordArgs {
    #[command(flatten)]
    pub dds: DdsArgs,
    /// The bag directory to create (default: bags/<date-time>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Compress chunks with zstd.
    #[arg(long)]
    pub zstd: bool,
    /// Stop after this many seconds (default: until Ctrl-C / SIGTERM).
    #[arg(long)]
    pub duration_s: Option<f64>,
    #[command(flatten)]
    pub robot: RobotTopicArgs,
    /// This node's part of a run plan, as `ipiv run` starts its children; the rest of the
    /// command line is then ignored.
    #[arg(long, hide = true)]
    pub plan: Option<PathBuf>,
}

/// A robot's topics a recorder or the live view takes besides the node set's.
#[derive(Debug, Clone, clap::Args)]
pub struct RobotTopicArgs {
    /// A robot's topics too (the robot contract's): its joint states, true and perturbed,
    /// and its effort controller's commands.
    #[arg(long)]
    pub robot: bool,
    /// A sensor_msgs/JointState topic, with --robot (repeatable; default /joint_states and
    /// /joint_states/noisy).
    #[arg(long = "joint-states", requires = "robot", value_name = "TOPIC")]
    pub joint_states: Vec<String>,
    /// An effort controller's std_msgs/Float64MultiArray commands topic, with --robot
    /// (repeatable; default /effort_controller/commands).
    #[arg(long = "commands", requires = "robot", value_name = "TOPIC")]
    pub commands: Vec<String>,
}

impl RobotTopicArgs {
    /// The topics: none without --robot; else those given, or the robot contract's defaults.
    pub fn topics(&self) -> crate::ros::tools::tap::RobotTopics {
        if !self.robot {
            return Default::default();
        }
        let or = |given: &[String], default: &[&str]| -> Vec<String> {
            if given.is_empty() {
                default.iter().map(|s| s.to_string()).collect()
            } else {
                given.to_vec()
            }
        };
        use crate::wire::topics::{EFFORT_COMMANDS, JOINT_STATES, NOISY_JOINT_STATES};
        crate::ros::tools::tap::RobotTopics {
            joint_states: or(&self.joint_states, &[JOINT_STATES, NOISY_JOINT_STATES]),
            commands: or(&self.commands, &[EFFORT_COMMANDS]),
        }
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct ViewArgs {
    #[command(flatten)]
    pub dds: DdsArgs,
    #[command(flatten)]
    pub robot: RobotTopicArgs,
    /// The address to serve the Foxglove WebSocket protocol on (host:port; port 0 picks one).
    #[arg(long, default_value = crate::ros::tools::live_view::DEFAULT_ADDR)]
    pub addr: String,
    /// Stop after this many seconds (default: until Ctrl-C / SIGTERM).
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// This node's part of a run plan, as `ipiv run` starts its children; the rest of the
    /// command line is then ignored.
    #[arg(long, hide = true)]
    pub plan: Option<PathBuf>,
}

/// A live view's `host:port` (an IP address, `localhost`, or `[v6]:port`), or why not.
pub fn parse_addr(s: &str) -> anyhow::Result<std::net::SocketAddr> {
    let s = s.trim();
    let with_ip = match s.strip_prefix("localhost:") {
        Some(port) => format!("127.0.0.1:{port}"),
        None => s.to_string(),
    };
    with_ip.parse().map_err(|_| {
        anyhow::anyhow!(
            "{s:?} is not an address to listen on (expected IP:PORT, e.g. {})",
            crate::ros::tools::live_view::DEFAULT_ADDR
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_live_view_address_is_an_ip_and_port_or_refused_by_name() {
        assert_eq!(parse_addr("127.0.0.1:8765").unwrap().port(), 8765);
        assert_eq!(
            parse_addr("localhost:9000").unwrap(),
            "127.0.0.1:9000".parse().unwrap()
        );
        assert!(parse_addr("[::1]:0").unwrap().is_ipv6());
        for bad in ["8765", "127.0.0.1", "127.0.0.1:http", "host:1", ":8765", ""] {
            let e = parse_addr(bad).unwrap_err().to_string();
            assert!(
                e.contains(&format!("{bad:?}")) && e.contains("IP:PORT"),
                "{e}"
            );
        }
    }
}
