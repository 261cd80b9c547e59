//! The node commands' arguments — `ipiv sim`, `noise`, `policy`, `record` and `view` — and the node
//! set's one typed config made of them ([`NodeSet`]): `ipiv run` writes it, and each child it
//! starts (`ipiv sim --node-set FILE` …) reads its own section, so no argument list is rebuilt
//! by hand.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use serde::{Deserialize, Serialize};

use crate::agent::selection::Mode;
use crate::commands::args::{InjectionArgs, PhysicsArgs};
use crate::experiments::protocol::Method;
use crate::ros::framework::context::DdsOptions;

/// The simulator's lockstep re-send interval unless told otherwise (ms).
pub const DEFAULT_RESEND_MS: u64 = 250;

/// Serde for a clap `ValueEnum` through its command-line names (the one table: clap's).
macro_rules! value_enum_serde {
    ($t:ty) => {
        impl Serialize for $t {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str(&value_name(self))
            }
        }

        impl<'de> Deserialize<'de> for $t {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let s = String::deserialize(d)?;
                <$t as clap::ValueEnum>::from_str(&s, false).map_err(serde::de::Error::custom)
            }
        }
    };
}

/// A clap `ValueEnum`'s name on the command line.
pub fn value_name(v: &impl clap::ValueEnum) -> String {
    v.to_possible_value()
        .map(|p| p.get_name().to_string())
        .unwrap_or_default()
}

/// How the DDS context is chosen (besides ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE).
#[derive(Debug, Clone, clap::Args, Serialize, Deserialize)]
pub struct DdsArgs {
    /// Discovery and traffic on 127.0.0.1 only (as ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST).
    #[arg(long)]
    pub localhost_only: bool,
}

impl DdsArgs {
    pub fn options(&self) -> anyhow::Result<DdsOptions> {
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
#[derive(Debug, Clone, Default, clap::Args, Serialize, Deserialize)]
pub struct LifecycleArgs {
    /// Start unconfigured, as a managed lifecycle node: publish nothing until configured and
    /// activated through `~/change_state` (`ros2 lifecycle set /ipiv/sim configure`, then
    /// `activate`; `ipiv run` does it for its children). Without it the node starts active,
    /// and still offers the lifecycle services.
    #[arg(long)]
    pub managed: bool,
}

/// How a node process is scheduled.
#[derive(Debug, Clone, clap::Args, Serialize, Deserialize)]
pub struct SchedArgs {
    /// Run this node under SCHED_FIFO at this priority (1–99; 0: the normal scheduler) — what
    /// `ipiv run --clock real-time` passes its nodes. Without root or CAP_SYS_NICE it is
    /// refused with a warning and the node runs under the normal scheduler.
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u8).range(0..=99))]
    pub rt_priority: u8,
}

impl SchedArgs {
    /// Applies the priority to the calling thread (so to the threads the node starts after
    /// it); a refusal is a warning, not an error.
    pub fn apply(&self) {
        if self.rt_priority > 0 {
            if let Err(e) = crate::ros::framework::priority::set_fifo(self.rt_priority) {
                eprintln!("warning: {e}");
            }
        }
    }
}

/// The simulator's step and re-send periods a command line or node-set file may give (ms).
pub const PERIOD_MS: std::ops::RangeInclusive<u64> = 1..=60_000;

#[derive(Debug, Clone, clap::Args, Serialize, Deserialize)]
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
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(PERIOD_MS))]
    pub period_ms: u64,
    /// Lockstep: re-send the current state this often while no command answers it (1 ms to 60 s).
    #[arg(long, default_value_t = DEFAULT_RESEND_MS,
          value_parser = clap::value_parser!(u64).range(PERIOD_MS))]
    pub resend_ms: u64,
    /// Matched /cartpole/state readers to wait for before the first step (at most 64).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(0..=64))]
    pub readers: u8,
    /// Write the run's summary (returns, steps/s, latency, misses) here as JSON.
    #[arg(long)]
    pub summary: Option<PathBuf>,
    /// Do not print the summary line at the end (`ipiv run` prints its own).
    #[arg(long, hide = true)]
    pub quiet: bool,
    /// Every other argument from the node set's config (its section for this node), as `ipiv
    /// run` starts its children; the rest of the command line is then ignored.
    #[arg(long, hide = true)]
    #[serde(skip)]
    pub node_set: Option<PathBuf>,
}

#[derive(Debug, Clone, clap::Args, Serialize, Deserialize)]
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
    /// Every other argument from the node set's config (its section for this node), as `ipiv
    /// run` starts its children; the rest of the command line is then ignored.
    #[arg(long, hide = true)]
    #[serde(skip)]
    pub node_set: Option<PathBuf>,
}

/// What acts in the policy node.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ControllerArg {
    /// IPIV-DQN with the selection mode.
    Ipiv,
    /// The reference LQR on the observation.
    Lqr,
    /// The LQR on a (linear) Kalman filter's estimate (what --kf-sigma says: told σ, or
    /// nothing).
    #[value(name = "lqr+kf")]
    LqrKf,
    /// The LQR on an extended Kalman filter's estimate (what --kf-sigma says).
    #[value(name = "lqr+ekf")]
    LqrEkf,
}

value_enum_serde!(ClockArg);
value_enum_serde!(ControllerArg);

impl ControllerArg {
    /// The evaluation method it is, with IPIV's `mode` and a filter told nothing (`auto`) or
    /// the noise. (The LQR on a linear filter told nothing has no method of its own.)
    pub fn method(self, mode: Mode, auto: bool) -> Method {
        match (self, auto) {
            (Self::Ipiv, false) => Method::Ipiv(mode),
            (Self::Ipiv, true) if mode.needs_estimate() => Method::IpivAuto(mode),
            (Self::Ipiv, true) => Method::Ipiv(mode),
            (Self::Lqr, _) => Method::Lqr,
            (Self::LqrKf, _) => Method::LqrKf, // `ipiv run` refuses it told nothing
            (Self::LqrEkf, false) => Method::LqrEkf,
            (Self::LqrEkf, true) => Method::LqrEkfAuto,
        }
    }
}

/// The policy's model and selection arguments (shared by `ipiv policy` and `ipiv run`).
#[derive(Debug, Clone, clap::Args, Serialize, Deserialize)]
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

#[derive(Debug, Clone, clap::Args, Serialize, Deserialize)]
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
    /// Every other argument from the node set's config (its section for this node), as `ipiv
    /// run` starts its children; the rest of the command line is then ignored.
    #[arg(long, hide = true)]
    #[serde(skip)]
    pub node_set: Option<PathBuf>,
}

#[derive(Debug, Clone, clap::Args, Serialize, Deserialize)]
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
    /// Every other argument from the node set's config (its section for this node), as `ipiv
    /// run` starts its children; the rest of the command line is then ignored.
    #[arg(long, hide = true)]
    #[serde(skip)]
    pub node_set: Option<PathBuf>,
}

#[derive(Debug, Clone, clap::Args, Serialize, Deserialize)]
pub struct ViewArgs {
    #[command(flatten)]
    pub dds: DdsArgs,
    /// The address to serve the Foxglove WebSocket protocol on (host:port; port 0 picks one).
    #[arg(long, default_value = crate::ros::tools::live_view::DEFAULT_ADDR)]
    pub addr: String,
    /// Stop after this many seconds (default: until Ctrl-C / SIGTERM).
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Every other argument from the node set's config (its section for this node), as `ipiv
    /// run` starts its children; the rest of the command line is then ignored.
    #[arg(long, hide = true)]
    #[serde(skip)]
    pub node_set: Option<PathBuf>,
}

/// The node set's config: every child's arguments, and the recorder's and the live view's when
/// there are those.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct NodeSet {
    pub sim: SimArgs,
    pub noise: NoiseArgs,
    pub policy: PolicyArgs,
    pub record: Option<RecordArgs>,
    #[serde(default)]
    pub view: Option<ViewArgs>,
}

impl NodeSet {
    /// Writes the config as JSON to `path`.
    pub fn write(&self, path: &Path) -> anyhow::Result<()> {
        let text = serde_json::to_string_pretty(self)?;
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
    }

    /// Reads the config `ipiv run` wrote.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the node set's config {}", path.display()))?;
        let set: Self = serde_json::from_str(&text)
            .with_context(|| format!("the node set's config {}", path.display()))?;
        set.validate()
            .with_context(|| format!("the node set's config {}", path.display()))?;
        Ok(set)
    }

    /// What clap checks on a command line, checked again for a file: the simulator's periods,
    /// the physics' bounds, the scheduler priority's range and the live view's address.
    fn validate(&self) -> anyhow::Result<()> {
        for (name, ms) in [
            ("sim.period_ms", self.sim.period_ms),
            ("sim.resend_ms", self.sim.resend_ms),
        ] {
            if !PERIOD_MS.contains(&ms) {
                anyhow::bail!(
                    "{name} = {ms} is outside {}–{} (ms)",
                    PERIOD_MS.start(),
                    PERIOD_MS.end()
                );
            }
        }
        crate::env::Params::parse(&self.sim.plant.physics.spec())
            .map_err(|e| anyhow::anyhow!("sim.plant.physics: {e}"))?;
        if let Some(view) = &self.view {
            parse_addr(&view.addr).map_err(|e| anyhow::anyhow!("view.addr: {e}"))?;
        }
        for (who, p) in [
            ("sim", self.sim.sched.rt_priority),
            ("noise", self.noise.sched.rt_priority),
            ("policy", self.policy.sched.rt_priority),
        ] {
            if p > 99 {
                anyhow::bail!("{who}.sched.rt_priority = {p} is outside 0–99");
            }
        }
        Ok(())
    }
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
    use clap::Parser;

    /// The children read exactly what the launcher meant: each section, parsed from a command
    /// line with every setting away from its default, survives the file unchanged.
    #[test]
    fn a_node_set_reads_back_what_was_written() {
        let parse = |args: &[&str]| crate::cli::Cli::try_parse_from(args).unwrap().command;
        use crate::cli::Command;
        let Command::Sim(sim) = parse(&[
            "ipiv",
            "sim",
            "--seed-base",
            "7",
            "--start-episode",
            "3",
            "--episodes",
            "2",
            "--clock",
            "real-time",
            "--physics",
            "length=0.65",
            "--period-ms",
            "30",
            "--resend-ms",
            "100",
            "--readers",
            "4",
            "--summary",
            "/tmp/s.json",
            "--quiet",
            "--rt-priority",
            "5",
            "--localhost-only",
            "--managed",
        ]) else {
            unreachable!()
        };
        let Command::Noise(noise) = parse(&[
            "ipiv",
            "noise",
            "--sigma",
            "0.3",
            "--noise",
            "gaussian",
            "--warmup",
            "20",
            "--fault",
            "bursts:on=50,off=150,dims=theta",
            "--seed-base",
            "9",
            "--readers",
            "3",
        ]) else {
            unreachable!()
        };
        let Command::Policy(policy) = parse(&[
            "ipiv",
            "policy",
            "--mode",
            "rolling+backup",
            "--controller",
            "lqr+ekf",
            "--ais-rule",
            "quantile",
            "--ais",
            "2.5",
            "--hold",
            "4",
            "--backup-after",
            "2",
            "--window",
            "30",
            "--blend",
            "0.25",
            "--kf-sigma",
            "0.2",
            "--kf-noise",
            "gaussian",
            "--kf-model",
            "linear",
            "--kf-warmup",
            "10",
            "--command-readers",
            "3",
            "--diagnostics-readers",
            "2",
            "--ipiv",
            "models/ipiv",
            "--vanilla",
            "models/vanilla",
            "--managed",
        ]) else {
            unreachable!()
        };
        let Command::Record(record) = parse(&[
            "ipiv",
            "record",
            "--out",
            "/tmp/bag",
            "--zstd",
            "--duration-s",
            "2.5",
        ]) else {
            unreachable!()
        };
        let Command::View(view) = parse(&[
            "ipiv",
            "view",
            "--addr",
            "127.0.0.1:9001",
            "--duration-s",
            "4",
        ]) else {
            unreachable!()
        };
        let set = NodeSet {
            sim,
            noise,
            policy,
            record: Some(record),
            view: Some(view),
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("node-set.json");
        set.write(&path).unwrap();
        let back = NodeSet::load(&path).unwrap();
        assert_eq!(format!("{back:?}"), format!("{set:?}"));
        assert!(back.sim.lifecycle.managed && back.policy.lifecycle.managed);
        // A damaged file is refused by name, not half read.
        std::fs::write(&path, r#"{"sim": {"seed_base": -1}}"#).unwrap();
        let e = format!("{:#}", NodeSet::load(&path).unwrap_err());
        assert!(e.contains("invalid value: integer `-1`"), "{e}");
        // So is one clap would have refused: a priority past SCHED_FIFO's range.
        let mut bad = set.clone();
        bad.policy.sched.rt_priority = 120;
        bad.write(&path).unwrap();
        let e = format!("{:#}", NodeSet::load(&path).unwrap_err());
        assert!(e.contains("policy.sched.rt_priority = 120"), "{e}");
        // And a live view's address that is not one.
        let mut bad = set.clone();
        if let Some(v) = &mut bad.view {
            v.addr = "127.0.0.1:99999".into();
        }
        bad.write(&path).unwrap();
        let e = format!("{:#}", NodeSet::load(&path).unwrap_err());
        assert!(e.contains("view.addr") && e.contains("99999"), "{e}");
        // A drawn plant's range and a plant change out of bounds, named as on the command line.
        for (field, value, says) in [
            (
                "physics_draw",
                "length=0.8..0.3",
                "minimum 0.8 is above its maximum 0.3",
            ),
            ("physics_draw", "masscart=0..2", "masscart = 0 is outside"),
            (
                "plant_change",
                "step=900,length=0.7",
                "step = 900 is outside 1..499",
            ),
            (
                "plant_change",
                "step=250,length=-1",
                "length = -1 is outside",
            ),
        ] {
            let mut json = serde_json::to_value(&set).unwrap();
            json["sim"]["plant"][field] = serde_json::Value::String(value.into());
            std::fs::write(&path, json.to_string()).unwrap();
            let e = format!("{:#}", NodeSet::load(&path).unwrap_err());
            let named = field.replace('_', "-");
            assert!(
                e.contains(&named) && e.contains(says),
                "{field} = {value}: {e}"
            );
        }
    }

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
