//! The run plan: every process `ipiv run` starts and what each runs with, decided once by the
//! launcher and written to one file; each child reads its own part (`ipiv sim --plan FILE` …).
//! Every part deserialises through its type's constructor (σ through `NoiseModel::new`, the
//! clock's period through `Clock::new`, the plant through `Plant::from_specs`, a priority
//! through `Priority::new` …) and the whole through [`RunPlan::new`], so a file is checked as
//! a command line is, and by the same code.

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::control::KfSigma;
use crate::env::fault::FaultKind;
use crate::error::{Error, Result};
use crate::experiments::protocol::Method;
use crate::ros::framework::priority::Priority;
use crate::ros::nodes::noise_node::NoiseConfig;
use crate::ros::nodes::policy_config::{Controller, PolicySpec};
use crate::ros::nodes::sim_clock::Clock;
use crate::ros::nodes::sim_node::SimConfig;
use crate::ros::tools::live_view::ViewConfig;
use crate::ros::tools::recorder::RecordConfig;

/// How the three nodes are scheduled (the launcher, monitor, recorder and live view always run
/// under the normal scheduler, so they never delay a node).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scheduler {
    /// None was asked for.
    Normal,
    /// SCHED_FIFO was asked for and refused (the launcher tried it first).
    Refused,
    /// SCHED_FIFO at this priority, granted to the launcher.
    Fifo(Priority),
}

impl Scheduler {
    /// The priority the nodes apply (only a granted one: a refused one would warn three
    /// times more).
    pub fn priority(self) -> Option<Priority> {
        match self {
            Self::Fifo(p) => Some(p),
            _ => None,
        }
    }

    /// What a run's summary says of it.
    pub fn describe(self) -> String {
        match self {
            Self::Fifo(p) => format!(
                "SCHED_FIFO priority {} for the sim, noise and policy nodes",
                u8::from(p)
            ),
            Self::Refused => "the normal scheduler (SCHED_FIFO refused)".to_string(),
            Self::Normal => "the normal scheduler".to_string(),
        }
    }
}

/// One `ipiv run`: its processes' configs and the launcher's own settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Parts", into = "Parts")]
pub struct RunPlan(Parts);

/// A run plan's parts, before [`RunPlan::new`] has checked them together.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Parts {
    pub sim: SimConfig,
    pub noise: NoiseConfig,
    pub policy: PolicySpec,
    /// The recorder (None: no bag).
    pub record: Option<RecordConfig>,
    /// The live view (None: none).
    pub view: Option<ViewConfig>,
    pub scheduler: Scheduler,
    /// Stop everything after this long.
    pub timeout: Duration,
    /// Restart a noise or policy node that died, up to this many times each (ROS 2 launch's
    /// `respawn`); the simulator is paused meanwhile and re-admits the new node before it steps on.
    pub respawn: u32,
    /// Run on the host's network; otherwise the plan runs only inside a private network
    /// namespace.
    pub host_network: bool,
    /// Also write the episodes as JSON here.
    pub json: Option<PathBuf>,
    /// DDS Security: the SROS2 keystore in which every process runs in its own enclave
    /// (`/ipiv/sim`, `/ipiv/noise`, `/ipiv/policy`, `/ipiv/monitor`, `/ipiv/recorder`,
    /// `/ipiv/live_view`), enforced; None: plain DDS.
    pub security: Option<PathBuf>,
}

/// What in a run plan's parts does not go together (each part is checked by its own type).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// No episodes, or no bound on them.
    #[error(
        "episodes: {} (a run runs at least one episode, and a known number)",
        .0.map_or("unbounded".to_string(), |n| n.to_string())
    )]
    Episodes(Option<u32>),
    /// Episode k's seed is `seed_base + k`, past u64.
    #[error(
        "--seed-base {seed_base} with --episodes {episodes}: the seeds would pass {}",
        u64::MAX
    )]
    SeedsOverflow { seed_base: u64, episodes: u32 },
    /// A lockstep simulator waits for the answer to every state, and a lost one gets none.
    #[error(
        "--fault {0} with --clock lockstep: a lockstep simulator waits for the answer to every \
         state, and a lost observation gets none; use --clock real-time (the simulator holds \
         the last command meanwhile)"
    )]
    LostUnderLockstep(crate::env::fault::Fault),
    /// Parts that must agree do not (hand-edited): the nodes' domain, or the seeds of the
    /// simulator and the injector.
    #[error("the run plan's parts disagree on {0}")]
    Disagree(&'static str),
    /// The linear filter has no told-nothing variant.
    #[error(
        "--controller lqr+kf is the linear filter told σ (the model-based ceiling): give \
         --kf-sigma told or a σ, or use lqr+ekf, which also runs told nothing"
    )]
    LinearFilterToldNothing,
}

impl RunPlan {
    /// The plan of `parts`, or what in them does not go together: a run of no episodes, seeds
    /// past u64, a lost observation under a lockstep clock (which waits for every answer),
    /// the linear filter told nothing.
    pub fn new(parts: Parts) -> std::result::Result<Self, PlanError> {
        let episodes = match parts.sim.episodes {
            Some(n) if n > 0 => n,
            n => return Err(PlanError::Episodes(n)),
        };
        let seed_base = parts.sim.seed_base;
        if seed_base.checked_add(u64::from(episodes)).is_none() {
            return Err(PlanError::SeedsOverflow {
                seed_base,
                episodes,
            });
        }
        let p = &parts;
        let doms = [
            Some(p.noise.dds),
            Some(p.policy.dds),
            p.record.as_ref().map(|r| r.dds),
        ];
        if doms.iter().flatten().any(|d| *d != p.sim.dds) {
            return Err(PlanError::Disagree("the DDS domain"));
        }
        if p.noise.seed_base != seed_base {
            return Err(PlanError::Disagree("the seed base"));
        }
        let lockstep = matches!(parts.sim.clock, Clock::Lockstep { .. });
        if lockstep && parts.noise.fault.kind() == FaultKind::Lost {
            return Err(PlanError::LostUnderLockstep(parts.noise.fault));
        }
        let policy = &parts.policy;
        if policy.controller == Controller::LqrKf && policy.filter.sigma == KfSigma::Auto {
            return Err(PlanError::LinearFilterToldNothing);
        }
        Ok(Self(parts))
    }

    /// The plan with the nodes scheduled by `s` (no other part depends on it).
    pub fn scheduled(mut self, s: Scheduler) -> Self {
        self.0.scheduler = s;
        self
    }

    /// Its parts.
    pub fn parts(&self) -> &Parts {
        &self.0
    }

    /// Episodes to run (at least one).
    pub fn episodes(&self) -> u32 {
        self.0.sim.episodes.unwrap_or(1)
    }

    /// The step of the first noisy observation the injector makes (None: no noise, no fault),
    /// so the monitor can tell false alarms from detections.
    pub fn onset(&self) -> Option<u32> {
        let noise = &self.0.noise;
        let corrupted = noise.fault.kind() != FaultKind::None || noise.attack.is_some();
        crate::experiments::eval::onset(&noise.model).or(corrupted.then_some(noise.model.warmup()))
    }

    /// Whether the policy's filter is told nothing about the noise.
    pub fn told_nothing(&self) -> bool {
        self.0.policy.filter.sigma == KfSigma::Auto
    }

    /// The offline method this run is: told nothing, or told σ (the injected one's
    /// counterpart; [`RunPlan::told_other`] says when it is another).
    pub fn method(&self) -> Method {
        let p = &self.0.policy;
        p.controller.method(p.selection.mode(), self.told_nothing())
    }

    /// The σ the filter is told when it is not the injected one.
    pub fn told_other(&self) -> Option<f64> {
        match self.0.policy.filter.sigma {
            KfSigma::Told(s) if s != self.0.noise.model.sigma() => Some(s),
            _ => None,
        }
    }

    /// Writes the plan as JSON to `path`.
    pub fn write(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(|e| Error::Config {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        std::fs::write(path, text).map_err(|e| Error::io(path, e))
    }

    /// Reads a plan [`RunPlan::write`] wrote; a part that its constructor refuses is named.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        serde_json::from_str(&text).map_err(|e| Error::Config {
            path: path.to_path_buf(),
            message: format!("not a run plan: {e}"),
        })
    }
}

impl TryFrom<Parts> for RunPlan {
    type Error = PlanError;
    fn try_from(parts: Parts) -> std::result::Result<Self, PlanError> {
        Self::new(parts)
    }
}

impl From<RunPlan> for Parts {
    fn from(plan: RunPlan) -> Self {
        plan.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::selection::{Mode, SelectionConfig};
    use crate::control::{FilterSpec, Model};
    use crate::env::noise::{NoiseKind, NoiseModel};
    use crate::ros::framework::context::DdsOptions;

    /// A plan with every setting away from its default.
    fn parts() -> Parts {
        let dds = DdsOptions {
            domain_id: 17,
            localhost_only: true,
            discovery_timeout_s: Some(30),
        };
        Parts {
            sim: SimConfig {
                managed: true,
                dds,
                seed_base: 7,
                start_episode: 0,
                episodes: Some(3),
                clock: Clock::new(true, 30, "period").unwrap(),
                physics: crate::env::Plant::from_specs(
                    "length=0.65",
                    "masscart=0.5..2",
                    "step=250,length=0.75",
                )
                .unwrap(),
                readers: 4,
                await_answers: 50,
                summary: Some("/tmp/s.json".into()),
            },
            noise: NoiseConfig {
                managed: true,
                dds,
                model: NoiseModel::new(NoiseKind::Gaussian, 0.3, 20).unwrap(),
                fault: "bursts:on=50,off=150,dims=theta".parse().unwrap(),
                seed_base: 7,
                readers: 4,
                attack: None,
                robot: Some(crate::ros::nodes::robot_noise::RobotNoise {
                    input: "/joint_states".into(),
                    output: "/joint_states/noisy".into(),
                    joints: crate::ros::nodes::robot_contract::RobotContract::defaults().joints,
                }),
            },
            policy: PolicySpec {
                managed: true,
                dds,
                ipiv: Some("models/ipiv".into()),
                vanilla: None,
                selection: SelectionConfig::thesis(Mode::RollingBackup, 2.5).unwrap(),
                filter: FilterSpec {
                    sigma: KfSigma::Told(0.2),
                    noise: NoiseKind::Gaussian,
                    model: Model::Linear,
                    warmup: 10,
                },
                controller: Controller::LqrEkf,
                command_readers: 3,
                diagnostics_readers: 2,
                robot: Some(crate::ros::nodes::robot_contract::RobotContract::defaults()),
            },
            record: Some(RecordConfig {
                dds,
                out: "/tmp/bag".into(),
                zstd: true,
                duration: Some(Duration::from_millis(2500)),
                robot: Default::default(),
            }),
            view: Some(ViewConfig {
                dds,
                addr: "127.0.0.1:9001".parse().unwrap(),
                duration: None,
                robot: Default::default(),
            }),
            scheduler: Scheduler::Fifo(Priority::new(5).unwrap()),
            timeout: Duration::from_secs(60),
            respawn: 2,
            host_network: false,
            security: None,
            json: Some("/tmp/run.json".into()),
        }
    }

    /// The children read exactly what the launcher meant: the plan survives its file.
    #[test]
    fn a_plan_reads_back_what_was_written() {
        let plan = RunPlan::new(parts()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("plan.json");
        plan.write(&path).unwrap();
        assert_eq!(RunPlan::load(&path).unwrap(), plan);
    }

    /// A file is checked by the constructors a command line goes through: each value out of
    /// its range is refused, naming what is wrong, and so is a field no part has.
    #[test]
    fn a_damaged_plan_is_refused_naming_what_is_wrong() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("plan.json");
        let good = serde_json::to_value(RunPlan::new(parts()).unwrap()).unwrap();
        type Edit = fn(&mut serde_json::Value);
        let cases: [(Edit, &str); 13] = [
            (|v| v["noise"]["model"]["sigma"] = 11.0.into(), "sigma"),
            (
                |v| v["noise"]["model"]["sigma"] = (-0.1).into(),
                "the noise scale",
            ),
            (
                |v| v["sim"]["clock"]["period_ms"] = 0.into(),
                "clock.period_ms",
            ),
            (
                |v| v["sim"]["clock"]["period_ms"] = 60_001.into(),
                "outside 1–60000",
            ),
            (
                |v| v["scheduler"]["fifo"] = 120.into(),
                "SCHED_FIFO priorities are 1–99",
            ),
            (
                |v| v["sim"]["dds"]["domain_id"] = 300.into(),
                "dds.domain_id",
            ),
            (
                |v| v["sim"]["physics"]["physics_draw"] = "length=0.8..0.3".into(),
                "minimum 0.8 is above its maximum 0.3",
            ),
            (
                |v| v["sim"]["physics"]["plant_change"] = "step=900,length=0.7".into(),
                "step = 900 is outside 1..499",
            ),
            (|v| v["policy"]["selection"]["ais"] = (-1.0).into(), "ais"),
            (|v| v["noise"]["fault"] = "lost".into(), "--clock lockstep"),
            (|v| v["sim"]["episodes"] = 0.into(), "at least one episode"),
            (|v| v["policy"]["extra"] = 1.into(), "unknown field `extra`"),
            (
                |v| v["noise"]["seed_base"] = 8.into(),
                "disagree on the seed base",
            ),
        ];
        for (k, (edit, says)) in cases.iter().enumerate() {
            let mut v = good.clone();
            if *says == "--clock lockstep" {
                v["sim"]["clock"]["real_time"] = false.into();
            }
            edit(&mut v);
            std::fs::write(&path, v.to_string()).unwrap();
            let e = RunPlan::load(&path).unwrap_err().to_string();
            assert!(e.contains(says) && e.contains("plan.json"), "case {k}: {e}");
        }
        // The seeds past u64 and the linear filter told nothing, which no one part sees.
        let mut p = parts();
        p.sim.seed_base = u64::MAX - 1;
        assert_eq!(
            RunPlan::new(p).unwrap_err(),
            PlanError::SeedsOverflow {
                seed_base: u64::MAX - 1,
                episodes: 3
            }
        );
        let mut p = parts();
        p.policy.controller = Controller::LqrKf;
        p.policy.filter.sigma = KfSigma::Auto;
        assert_eq!(
            RunPlan::new(p).unwrap_err(),
            PlanError::LinearFilterToldNothing
        );
    }

    #[test]
    fn the_scheduler_gives_the_nodes_only_a_granted_priority() {
        let p = Priority::new(5).unwrap();
        assert_eq!(Scheduler::Fifo(p).priority(), Some(p));
        assert_eq!(Scheduler::Refused.priority(), None);
        assert!(Scheduler::Refused.describe().contains("refused"));
        assert!(Priority::new(0).is_err() && Priority::new(100).is_err());
    }
}
