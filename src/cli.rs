//! The `ipiv` command line (clap derive): train, eval, calibrate and bench.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{bail, Context};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use crate::agent::calibration::{
    calibrate, AisRule, DEFAULT_BUDGET, DEFAULT_CALIBRATION_EPISODES, DETECTION_SIGMAS,
};
use crate::agent::checkpoint::CALIBRATION_FILE;
use crate::agent::detector::Statistic;
use crate::agent::selection::{Mode, SelectionConfig};
use crate::agent::{Checkpoint, PiController};
use crate::config::{Algo, Config};
use crate::noise::{NoiseKind, NoiseModel, DEFAULT_WARMUP};
use crate::protocol::{self, Method, Models, ProtocolConfig};
use crate::{bench, report, shipped, train};

/// IPIV-DQN: a Double DQN whose prediction intervals say when to distrust the sensors.
#[derive(Debug, Parser)]
#[command(name = "ipiv", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Train an agent and write a checkpoint directory.
    Train(TrainArgs),
    /// The thesis's protocol: methods × σ × seeds; prints Tables 5.2 and 5.3 (shipped agents
    /// by default).
    Eval(EvalArgs),
    /// Calibrate an IPIV checkpoint's acceptable interval size (AIS) on noiseless rollouts.
    Calibrate(CalibrateArgs),
    /// Regenerate docs/RESULTS.md: the protocol on the shipped agents beside the thesis's
    /// tables, plus vanilla vs IPIV over several training seeds (trained, or reused, here).
    Report(ReportArgs),
    /// Measure environment steps/s, updates/s and policy latency.
    Bench(BenchArgs),
    /// The node set over DDS: simulator, noise injector and IPIV policy as three processes,
    /// for a few episodes; prints each episode's return and detection statistics.
    Run(crate::ros::commands::RunArgs),
    /// The simulator node (publishes /cartpole/state, applies /cartpole/command).
    Sim(crate::ros::commands::SimArgs),
    /// The noise-injector node (/cartpole/state → /cartpole/observation).
    Noise(crate::ros::commands::NoiseArgs),
    /// The IPIV-DQN policy node (/cartpole/observation → /cartpole/command, /ipiv/diagnostics).
    Policy(crate::ros::commands::PolicyArgs),
    /// Record every topic of the node set into a rosbag2-compatible MCAP bag.
    Record(crate::ros::commands::RecordArgs),
    /// Inspect bags.
    #[command(subcommand)]
    Bag(crate::bag::commands::BagCommand),
    /// Evaluate from a bag: returns, detection and width statistics; --redecide re-runs a policy.
    Replay(crate::bag::commands::ReplayArgs),
}

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Agent to train: vanilla, ipiv or sa-dqn (ignored when --config names one with `algo`).
    #[arg(long, default_value = "ipiv")]
    pub algo: Algo,
    /// A TOML config (for instance a checkpoint's config.toml) to train from.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override the config's master seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override train.total_steps.
    #[arg(long)]
    pub total_steps: Option<u64>,
    /// Checkpoint directory (default: runs/<algo>-seed<seed>).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Methods, comma-separated: the thesis's vanilla, sa-dqn, ipiv-none, ipiv-rolling,
    /// ipiv-backup, ipiv-rolling+backup; ours ipiv-estimate, ipiv-filtered, ipiv-hybrid; the
    /// reference controllers lqr, lqr+kf, lqr+ekf (filters are told the noise model).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "vanilla,sa-dqn,ipiv-none,ipiv-rolling,ipiv-backup,ipiv-rolling+backup"
    )]
    pub methods: Vec<Method>,
    /// Noise scales σ (raw state units), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "0,0.1,0.2,0.3,0.4,0.5")]
    pub sigma: Vec<f64>,
    /// Episodes (seeds) per method and σ.
    #[arg(long, default_value_t = 10)]
    pub seeds: u64,
    /// First seed; episode k uses seed `seed_base + k` for its start state and its noise.
    #[arg(long, default_value_t = 0)]
    pub seed_base: u64,
    /// Noise model: uniform (the thesis's) or gaussian.
    #[arg(long, default_value = "uniform")]
    pub noise: NoiseKind,
    /// Noise-free observations at the start of each episode.
    #[arg(long, default_value_t = DEFAULT_WARMUP)]
    pub warmup: u32,
    /// A sensor fault besides the noise, from the end of the warm-up: none, bursts, bias,
    /// stuck, dropout or spikes, as KIND[:KEY=VALUE,…] (e.g. bursts:on=50,off=150; the fault
    /// table in docs/RESULTS.md).
    #[arg(long, default_value = "none")]
    pub fault: crate::fault::Fault,
    /// The plant's physics, as NAME=VALUE,… over Gymnasium's constants (gravity, masscart,
    /// masspole, length, force_mag; e.g. length=0.65): model mismatch, which the filters do not
    /// know.
    #[arg(long, default_value = "", value_parser = parse_physics)]
    pub physics: crate::env::Params,
    /// Scenario table instead of the σ table: every scenario of `ipiv report`'s "Noise nobody
    /// announces" (bursts, bias, stuck, dropout, spikes, ±30 % pole length) with its own
    /// methods, σ, faults and physics (only --seeds, --seed-base, the checkpoints, the detector
    /// flags and --csv apply; the default IPIV agent is the noise-aware one, hold 10).
    #[arg(long)]
    pub scenarios: bool,
    /// Vanilla checkpoint (also IPIV's backup network); default: the shipped one.
    #[arg(long)]
    pub vanilla: Option<PathBuf>,
    /// SA-DQN checkpoint; default: the shipped one.
    #[arg(long)]
    pub sa_dqn: Option<PathBuf>,
    /// IPIV checkpoint; default: the shipped one.
    #[arg(long)]
    pub ipiv: Option<PathBuf>,
    #[command(flatten)]
    pub selection: SelectionArgs,
    /// Process model of the filter of ipiv-estimate and ipiv-filtered: nonlinear or linear.
    #[arg(long, default_value = "nonlinear")]
    pub kf_model: crate::control::Model,
    /// Also write every episode as CSV here.
    #[arg(long)]
    pub csv: Option<PathBuf>,
}

/// The detector's rule and threshold (shared by `eval`, `run`, `policy` and `replay`).
#[derive(Debug, Clone, clap::Args)]
pub struct DetectorArgs {
    /// The detector rule from the checkpoint's calibration.json: motion (the widths' step-to-step
    /// motion at the calibrated false-alarm budget), quantile (the widest interval at that
    /// budget) or mean (the thesis's AIS: mean width, tested against the widest interval);
    /// default: the calibration's own.
    #[arg(long)]
    pub ais_rule: Option<AisRule>,
    /// Acceptable interval size (raw Q units): the threshold of the rule's statistic (without
    /// --ais-rule: of the widest interval, as in the thesis); default: the calibrated one.
    #[arg(long)]
    pub ais: Option<f64>,
    /// Hysteresis: keep a step flagged while the detector fired within the last N steps
    /// (0: the thesis's per-step flag; 500 latches it for the episode); default 0, 10 in
    /// `ipiv run`.
    #[arg(long)]
    pub hold: Option<u32>,
}

/// The PI-triggered selection's parameters (shared by `eval`, `run` and `policy`).
#[derive(Debug, Clone, clap::Args)]
pub struct SelectionArgs {
    #[command(flatten)]
    pub detector: DetectorArgs,
    /// K: backup acts once the current step and the previous K are flagged.
    #[arg(long, default_value_t = 3)]
    pub backup_after: u32,
    /// W: previous steps averaged by the rolling average.
    #[arg(long, default_value_t = 1)]
    pub window: usize,
    /// w: weight of the rolling average against the current Q.
    #[arg(long, default_value_t = 0.5)]
    pub blend: f64,
}

impl DetectorArgs {
    /// The detector: (statistic, threshold) of --ais-rule (or the calibration's default), with
    /// --ais replacing the threshold; --ais alone bounds the widest interval.
    pub fn detector(&self, ckpt: Option<&Checkpoint>) -> anyhow::Result<(Statistic, f64)> {
        match (self.ais, self.ais_rule) {
            (Some(ais), None) => Ok((Statistic::Widest, ais)),
            (Some(ais), Some(rule)) => Ok((rule.statistic(), ais)),
            (None, rule) => {
                let ckpt = ckpt.context("no IPIV checkpoint to take the AIS from; pass --ais")?;
                let s = ckpt.setting(rule)?;
                Ok((s.statistic, s.ais))
            }
        }
    }
}

impl SelectionArgs {
    /// The selection for `mode` with the detector of [`DetectorArgs::detector`].
    pub fn resolve(
        &self,
        mode: Mode,
        ckpt: Option<&Checkpoint>,
    ) -> anyhow::Result<SelectionConfig> {
        let (statistic, ais) = self.detector.detector(ckpt)?;
        let cfg = SelectionConfig {
            statistic,
            hold: self.detector.hold.unwrap_or(0),
            ..self.config(mode, ais)
        };
        cfg.validate()?;
        Ok(cfg)
    }

    /// The selection for `mode` at single-step threshold `ais`.
    pub fn config(&self, mode: Mode, ais: f64) -> SelectionConfig {
        SelectionConfig {
            mode,
            ais,
            statistic: Statistic::Widest,
            hold: 0,
            backup_after: self.backup_after,
            window: self.window,
            blend: self.blend,
        }
    }
}

/// What the policy's Kalman filter is told about the noise (shared by `policy` and `replay
/// --redecide`).
#[derive(Debug, Clone, clap::Args)]
pub struct EstimatorArgs {
    /// The state estimate's noise: auto (told nothing: it estimates the noise from its own
    /// innovations and follows changes) or a σ it is told (with --kf-noise and --kf-warmup).
    /// The modes estimate, filtered and model-backup act on the estimate; every diagnostics
    /// message carries it and the noise the filter assumed.
    #[arg(long, default_value = "auto")]
    pub kf_sigma: crate::control::KfSigma,
    /// The noise kind the filter assumes when told σ.
    #[arg(long, default_value = "uniform")]
    pub kf_noise: NoiseKind,
    /// The filter's process model: nonlinear (an EKF on CartPole's own step) or linear.
    #[arg(long, default_value = "nonlinear")]
    pub kf_model: crate::control::Model,
    /// Noise-free observations at the start of each episode the filter assumes when told σ.
    #[arg(long, default_value_t = DEFAULT_WARMUP)]
    pub kf_warmup: u32,
}

impl EstimatorArgs {
    /// The filter with process model `model` (σ checked as the noise injector checks it).
    pub fn filter_with(
        &self,
        model: crate::control::Model,
    ) -> anyhow::Result<crate::control::KalmanFilter> {
        self.kf_sigma
            .filter(model, self.kf_noise, self.kf_warmup)
            .with_context(|| format!("--kf-sigma {}", self.kf_sigma))
    }

    /// The filter with the --kf-model process model.
    pub fn filter(&self) -> anyhow::Result<crate::control::KalmanFilter> {
        self.filter_with(self.kf_model)
    }
}

#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// IPIV checkpoint directory; calibration.json is written into it.
    #[arg(long)]
    pub model: PathBuf,
    /// Noiseless episodes to roll out (and half as many noisy ones per σ, for the recorded
    /// detection delays).
    #[arg(long, default_value_t = DEFAULT_CALIBRATION_EPISODES)]
    pub episodes: u64,
    /// False-alarm budget: the share of clean steps allowed to flag, in (0, 1).
    #[arg(long, default_value_t = DEFAULT_BUDGET)]
    pub budget: f64,
    /// The rule the checkpoint uses by default: motion, quantile or mean.
    #[arg(long, default_value = "motion")]
    pub rule: AisRule,
}

#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// Where to write the report.
    #[arg(long, default_value = "docs/RESULTS.md")]
    pub out: PathBuf,
    /// Episodes (seeds) per method and σ.
    #[arg(long, default_value_t = 10)]
    pub seeds: u64,
    /// Training seeds for the robustness section (0 skips it).
    #[arg(long, default_value_t = 3)]
    pub train_seeds: u64,
    /// IPIV selection mode for the robustness section.
    #[arg(long, default_value = "none")]
    pub seed_mode: Mode,
    /// Where the robustness runs are trained (reused when already there).
    #[arg(long, default_value = "runs/report")]
    pub runs: PathBuf,
    /// Seeds per method and σ of the section beyond the thesis (model-based ceiling, estimate
    /// modes, σ up to 1.0; 0 skips it).
    #[arg(long, default_value_t = 100)]
    pub beyond_seeds: u64,
}

#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// A few seconds instead of the full measurement.
    #[arg(long)]
    pub quick: bool,
    /// Print JSON instead of Markdown.
    #[arg(long)]
    pub json: bool,
}

/// Parses the command line and runs it.
pub fn run() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "warn,rustdds=error,usvg=error".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::Train(a) => train_cmd(a),
        Command::Eval(a) => eval_cmd(a),
        Command::Calibrate(a) => calibrate_cmd(a),
        Command::Report(a) => report_cmd(a),
        Command::Bench(a) => bench_cmd(a),
        Command::Run(a) => crate::ros::commands::run(a),
        Command::Sim(a) => crate::ros::commands::sim(a),
        Command::Noise(a) => crate::ros::commands::noise(a),
        Command::Policy(a) => crate::ros::commands::policy(a),
        Command::Record(a) => crate::ros::commands::record(a),
        Command::Bag(c) => crate::bag::commands::bag(c),
        Command::Replay(a) => crate::bag::commands::replay(a),
    }
}

fn train_cmd(a: TrainArgs) -> anyhow::Result<()> {
    let mut cfg = match &a.config {
        Some(p) => {
            let mut c = Config::load(p)?;
            // A config without an `algo` key (say, one that only sets train.obs_noise_max)
            // trains the --algo agent.
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            let names_algo = text
                .parse::<toml::Table>()
                .is_ok_and(|t| t.contains_key("algo"));
            if !names_algo {
                c.algo = a.algo;
            }
            c
        }
        None => Config::for_algo(a.algo),
    };
    if let Some(s) = a.seed {
        cfg.seed = s;
    }
    if let Some(n) = a.total_steps {
        cfg.train.total_steps = n;
    }
    cfg.validate()?;
    let out = a
        .out
        .unwrap_or_else(|| PathBuf::from(format!("runs/{}-seed{}", cfg.algo, cfg.seed)));
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))
        .context("installing the Ctrl-C handler")?;
    let bar = ProgressBar::new(cfg.train.total_steps);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} steps {msg} [{elapsed} < {eta}]")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let summary = train::train(&cfg, &out, &stop, &mut |p| {
        bar.set_position(p.step);
        bar.set_message(format!(
            "ep {} last {:.0} best eval {:.1}",
            p.episodes, p.last_return, p.best_eval
        ));
    })
    .with_context(|| format!("training {} into {}", cfg.algo, out.display()))?;
    bar.finish_and_clear();
    println!(
        "{} seed {}: saved step {} eval {:.1} ± {:.1} ({} episodes); {} steps, {} updates, {:.1} s, {:.0} updates/s{}",
        cfg.algo,
        cfg.seed,
        summary.saved_step,
        summary.saved_eval.mean,
        summary.saved_eval.std,
        summary.saved_eval.episodes,
        summary.env_steps,
        summary.updates,
        summary.wall_time_s,
        summary.updates_per_s,
        if summary.interrupted { " (interrupted)" } else { "" }
    );
    println!("checkpoint: {}", out.display());
    Ok(())
}

/// `ipiv eval --scenarios`: the scenario table on the default agent (the main job's setting:
/// flags held 10 steps unless --hold says otherwise).
fn scenarios_cmd(mut a: EvalArgs) -> anyhow::Result<()> {
    let vanilla = load_agent(&a.vanilla, Algo::Vanilla)?;
    let ipiv = load_policy_agent(&a.ipiv)?;
    a.selection
        .detector
        .hold
        .get_or_insert(crate::agent::selection::MAIN_JOB_HOLD);
    let selection = a.selection.resolve(Mode::None, Some(&ipiv))?;
    let models = Models {
        vanilla: Some(vanilla.policy()),
        sa_dqn: None,
        ipiv: Some(ipiv.policy()),
        ipiv_estimate: ipiv.estimate_policy(),
    };
    if a.seeds == 0 || a.seed_base.checked_add(a.seeds).is_none() {
        bail!("--seeds {} from --seed-base {}: need at least one seed, and the seeds must not pass {}", a.seeds, a.seed_base, u64::MAX);
    }
    let methods = crate::scenarios::METHODS;
    let bar =
        ProgressBar::new((crate::scenarios::SCENARIOS.len() * methods.len()) as u64 * a.seeds);
    let started = std::time::Instant::now();
    let results = crate::scenarios::run(
        &methods,
        &models,
        selection,
        a.seeds,
        a.seed_base,
        &mut || bar.inc(1),
    )?;
    bar.finish_and_clear();
    println!(
        "Noise nobody announces: ipiv {} (hold {}), in {:.1} s. {}\n\n{}\n{}\n{}",
        ipiv.source.display(),
        selection.hold,
        started.elapsed().as_secs_f64(),
        crate::scenarios::note(a.seeds, a.seed_base),
        crate::scenarios::returns_table(&results, &methods),
        crate::scenarios::paired_table(&results),
        crate::scenarios::detection_table(&results)
    );
    if let Some(p) = &a.csv {
        // one CSV with the scenario as its first column
        let mut out = String::new();
        for (k, (sc, records)) in results.iter().enumerate() {
            for (i, line) in protocol::csv(records).lines().enumerate() {
                match (i, k) {
                    (0, 0) => out.push_str(&format!("scenario,{line}\n")),
                    (0, _) => {}
                    _ => out.push_str(&format!("\"{}\",{line}\n", sc.name)),
                }
            }
        }
        std::fs::write(p, out).with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

/// `--physics`: Gymnasium's constants changed by NAME=VALUE,….
pub fn parse_physics(s: &str) -> Result<crate::env::Params, String> {
    crate::env::Params::parse(s).map_err(|e| e.to_string())
}

/// Loads `path` (or the shipped agent) and checks that it is an `algo` agent.
pub fn load_agent(path: &Option<PathBuf>, algo: Algo) -> anyhow::Result<Checkpoint> {
    let ckpt = match path {
        Some(p) => Checkpoint::load(p)?,
        None => shipped::load(algo)?,
    };
    if ckpt.config.algo != algo {
        bail!(
            "checkpoint {}: is a {} agent, but --{} needs a {} agent",
            ckpt.source.display(),
            ckpt.config.algo,
            algo,
            algo
        );
    }
    Ok(ckpt)
}

/// The IPIV agent of the policy node and the node set: `path`, or by default the shipped
/// noise-aware agent, whose intervals see noise (the thesis-protocol agent's do not).
pub fn load_policy_agent(path: &Option<PathBuf>) -> anyhow::Result<Checkpoint> {
    match path {
        Some(_) => load_agent(path, Algo::Ipiv),
        None => Ok(shipped::noise_aware()?),
    }
}

fn eval_cmd(a: EvalArgs) -> anyhow::Result<()> {
    if a.scenarios {
        return scenarios_cmd(a);
    }
    let uses = |f: fn(&Method) -> bool| a.methods.iter().any(f);
    let vanilla_needed = uses(|m| m.needs_vanilla());
    let vanilla = vanilla_needed
        .then(|| load_agent(&a.vanilla, Algo::Vanilla))
        .transpose()?;
    let sa_dqn = uses(|m| *m == Method::SaDqn)
        .then(|| load_agent(&a.sa_dqn, Algo::SaDqn))
        .transpose()?;
    let ipiv = uses(|m| m.ipiv_mode().is_some())
        .then(|| load_agent(&a.ipiv, Algo::Ipiv))
        .transpose()?;
    let selection = match &ipiv {
        Some(c) => a.selection.resolve(Mode::None, Some(c))?,
        None => a.selection.config(Mode::None, f64::NAN), // unused: no IPIV method
    };
    let ais = selection.ais;
    let cfg = ProtocolConfig {
        methods: a.methods.clone(),
        sigmas: a.sigma.clone(),
        seeds: a.seeds,
        seed_base: a.seed_base,
        noise: a.noise,
        warmup: a.warmup,
        selection,
        filter: a.kf_model,
        fault: a.fault,
        physics: a.physics,
        nis_threshold: ipiv
            .as_ref()
            .and_then(|c| c.calibration.as_ref())
            .and_then(|c| c.budgeted.as_ref())
            .map(|b| b.nis_threshold),
    };
    cfg.validate()?;
    let models = Models {
        vanilla: vanilla.as_ref().map(Checkpoint::policy),
        sa_dqn: sa_dqn.as_ref().map(Checkpoint::policy),
        ipiv: ipiv.as_ref().map(Checkpoint::policy),
        ipiv_estimate: ipiv.as_ref().and_then(Checkpoint::estimate_policy),
    };
    let total = (cfg.methods.len() * cfg.sigmas.len()) as u64 * cfg.seeds;
    let bar = ProgressBar::new(total);
    let started = std::time::Instant::now();
    let records = protocol::run(&cfg, &models, &mut || bar.inc(1))?;
    bar.finish_and_clear();
    let names = |c: &Option<Checkpoint>| {
        c.as_ref()
            .map_or("–".into(), |c| c.source.display().to_string())
    };
    println!(
        "CartPole-v1, {} noise after {} clean steps, seeds {}..{} per σ; vanilla {}, sa-dqn {}, ipiv {}; AIS {:.2} on the {} statistic, K {}, W {}, w {}; {} episodes in {:.1} s\n",
        a.noise.name(),
        a.warmup,
        a.seed_base,
        a.seed_base + a.seeds - 1,
        names(&vanilla),
        names(&sa_dqn),
        names(&ipiv),
        ais,
        selection.statistic,
        a.selection.backup_after,
        a.selection.window,
        a.selection.blend,
        records.len(),
        started.elapsed().as_secs_f64()
    );
    println!(
        "Episode return, mean ± std (Table 5.2)\n\n{}",
        protocol::returns_table(&cfg, &records)
    );
    println!(
        "{}\n\n{}",
        protocol::ci_note(),
        protocol::ci_table(&cfg, &records)
    );
    if cfg.methods.iter().any(|m| m.ipiv_mode().is_some()) {
        println!(
            "Noise detection (Table 5.3)\n\n{}",
            protocol::detection_table(&cfg, &records)
        );
        println!(
            "Noise detection as a detector (noise onset at step {}; NIS reference: a Kalman filter assuming clean sensors, at the calibration's budget)\n\n{}",
            a.warmup,
            protocol::detector_table(&cfg, &records)
        );
    }
    if let Some(path) = &a.csv {
        std::fs::write(path, protocol::csv(&records))
            .with_context(|| format!("writing {}", path.display()))?;
        println!("episodes: {}", path.display());
    }
    Ok(())
}

fn calibrate_cmd(a: CalibrateArgs) -> anyhow::Result<()> {
    let ckpt = Checkpoint::load(&a.model)?;
    if ckpt.config.algo != Algo::Ipiv {
        bail!(
            "checkpoint {}: is a {} agent; only IPIV agents have intervals to calibrate",
            a.model.display(),
            ckpt.config.algo
        );
    }
    let cal = calibrate(&ckpt.policy(), a.episodes, a.budget, a.rule)?;
    Checkpoint::save_calibration(&a.model, &cal)?;
    let b = cal
        .budgeted
        .as_ref()
        .context("calibration without a budget")?;
    let rate = |r: f64| format!("{:.2} %", 100.0 * r);
    println!(
        "{} noiseless episodes, {} steps (seeds from {}); widest interval p50 {:.3}, p90 {:.3}, p95 {:.3}, p99 {:.3}, max {:.3}",
        cal.episodes, cal.steps, cal.seed_base, cal.p50, cal.p90, cal.p95, cal.p99, cal.max,
    );
    println!(
        "mean rule (thesis): AIS {:.3} on the widest interval",
        cal.mean_width
    );
    for (name, s) in [("quantile", &b.quantile), ("motion", &b.motion)] {
        println!(
            "{name} rule: AIS {:.3} on the {} statistic, clean steps flagged {}; median delay after onset at σ {:?}: {} steps",
            s.ais,
            s.statistic,
            rate(s.false_alarm_rate),
            DETECTION_SIGMAS,
            s.median_delay
                .iter()
                .map(|d| d.map_or("–".to_string(), |d| format!("{d:.1}")))
                .collect::<Vec<_>>()
                .join(" / ")
        );
    }
    println!(
        "NIS reference: threshold {:.4e}, clean steps flagged {}\nbudget {}, default rule {}\nwrote {}",
        b.nis_threshold,
        rate(b.nis_false_alarm_rate),
        rate(b.budget),
        b.default_rule,
        a.model.join(CALIBRATION_FILE).display()
    );
    Ok(())
}

/// The protocol with the thesis's σ list and selection parameters.
fn thesis_protocol(methods: Vec<Method>, seeds: u64, ais: f64) -> ProtocolConfig {
    ProtocolConfig {
        methods,
        sigmas: vec![0.0, 0.1, 0.2, 0.3, 0.4, 0.5],
        seeds,
        seed_base: 0,
        noise: NoiseKind::Uniform,
        warmup: DEFAULT_WARMUP,
        selection: SelectionConfig::thesis(Mode::None, ais),
        filter: crate::control::Model::default(),
        fault: crate::fault::Fault::none(),
        physics: crate::env::Params::GYMNASIUM,
        nis_threshold: None,
    }
}

/// Noise-aware training's departures from the defaults.
#[derive(Debug, Clone, Copy)]
struct NoisyTraining {
    obs_noise_max: f64,
    total_steps: u64,
}

/// The report's noise-aware training (models/ipiv-noisy was trained so): σ ~ U(0, 0.5) per
/// episode, and 100 k steps, since its periodic evaluation (at σ = 0.25) seldom stops it early.
const NOISY: NoisyTraining = NoisyTraining {
    obs_noise_max: 0.5,
    total_steps: 100_000,
};

/// Trains `algo` at `seed` with the defaults (or noise-aware) into `dir`, unless a checkpoint
/// is already there.
fn trained(
    algo: Algo,
    seed: u64,
    noise: Option<NoisyTraining>,
    dir: &std::path::Path,
) -> anyhow::Result<Checkpoint> {
    let mut cfg = Config {
        seed,
        ..Config::for_algo(algo)
    };
    if let Some(n) = noise {
        cfg.train.obs_noise_max = n.obs_noise_max;
        cfg.train.total_steps = n.total_steps;
    }
    if dir.join(crate::agent::checkpoint::SUMMARY_FILE).is_file() {
        let ckpt = Checkpoint::load(dir)?;
        if ckpt.config == cfg {
            return Ok(ckpt);
        }
        eprintln!(
            "{}: trained with another config; training it again",
            dir.display()
        );
    }
    eprintln!("training {algo} seed {seed} into {}", dir.display());
    train::train(&cfg, dir, &AtomicBool::new(false), &mut |_| {})?;
    Ok(Checkpoint::load(dir)?)
}

fn report_cmd(a: ReportArgs) -> anyhow::Result<()> {
    let (vanilla, sa_dqn, ipiv) = (
        shipped::load(Algo::Vanilla)?,
        shipped::load(Algo::SaDqn)?,
        shipped::load(Algo::Ipiv)?,
    );
    let cfg = thesis_protocol(Method::ALL.to_vec(), a.seeds, ipiv.thesis_ais()?);
    let models = Models {
        vanilla: Some(vanilla.policy()),
        sa_dqn: Some(sa_dqn.policy()),
        ipiv: Some(ipiv.policy()),
        ipiv_estimate: ipiv.estimate_policy(),
    };
    let records = protocol::run(&cfg, &models, &mut || {})?;
    // The rolling modes with the thesis's PastAvgWindow = 30.
    let window30_cfg = ProtocolConfig {
        methods: vec![
            Method::Ipiv(Mode::Rolling),
            Method::Ipiv(Mode::RollingBackup),
        ],
        selection: SelectionConfig {
            window: 30,
            ..cfg.selection
        },
        ..cfg.clone()
    };
    let window30 = protocol::run(&window30_cfg, &models, &mut || {})?;
    let mut seed_rows = Vec::new();
    for seed in 0..a.train_seeds {
        let v = trained(
            Algo::Vanilla,
            seed,
            None,
            &a.runs.join(format!("vanilla-seed{seed}")),
        )?;
        let i = trained(
            Algo::Ipiv,
            seed,
            None,
            &a.runs.join(format!("ipiv-seed{seed}")),
        )?;
        let method = Method::Ipiv(a.seed_mode);
        let c = thesis_protocol(vec![Method::Vanilla, method], a.seeds, i.thesis_ais()?);
        let m = Models {
            vanilla: Some(v.policy()),
            sa_dqn: None,
            ipiv: Some(i.policy()),
            ipiv_estimate: i.estimate_policy(),
        };
        let r = protocol::run(&c, &m, &mut || {})?;
        seed_rows.push(report::SeedRow {
            train_seed: seed,
            first: c
                .sigmas
                .iter()
                .map(|&s| protocol::episode_returns(&r, Method::Vanilla, s))
                .collect(),
            second: c
                .sigmas
                .iter()
                .map(|&s| protocol::episode_returns(&r, method, s))
                .collect(),
        });
    }
    // Beyond the thesis: the ceiling and the estimate modes, σ up to 1.0.
    let sigmas = vec![0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.75, 1.0];
    let beyond_methods = vec![
        Method::Vanilla,
        Method::Ipiv(Mode::None),
        Method::Ipiv(Mode::Estimate),
        Method::Ipiv(Mode::Filtered),
        Method::Ipiv(Mode::Hybrid),
        Method::Lqr,
        Method::LqrKf,
        Method::LqrEkf,
    ];
    let beyond_cfg = ProtocolConfig {
        sigmas: sigmas.clone(),
        ..thesis_protocol(beyond_methods, a.beyond_seeds, ipiv.thesis_ais()?)
    };
    let beyond_records = if a.beyond_seeds > 0 {
        protocol::run(&beyond_cfg, &models, &mut || {})?
    } else {
        Vec::new()
    };
    // Noise-aware training (with the robustness runs): seed 0, σ ~ U(0, 0.5) per episode.
    let noisy = if a.beyond_seeds > 0 && a.train_seeds > 0 {
        let v = trained(
            Algo::Vanilla,
            0,
            Some(NOISY),
            &a.runs.join("vanilla-noisy-seed0"),
        )?;
        let i = trained(Algo::Ipiv, 0, Some(NOISY), &a.runs.join("ipiv-noisy-seed0"))?;
        let c = ProtocolConfig {
            sigmas: sigmas.clone(),
            ..thesis_protocol(
                std::iter::once(Method::Vanilla)
                    .chain(Method::IPIV_MODES)
                    .collect(),
                a.beyond_seeds,
                i.thesis_ais()?,
            )
        };
        let m = Models {
            vanilla: Some(v.policy()),
            sa_dqn: None,
            ipiv: Some(i.policy()),
            ipiv_estimate: i.estimate_policy(),
        };
        let r = protocol::run(&c, &m, &mut || {})?;
        Some((c, r, i))
    } else {
        None
    };
    // The noise-trained IPIV agent over the training seeds: rolling and filtered.
    let mut noisy_seed_rows = Vec::new();
    if a.beyond_seeds > 0 {
        for seed in 0..a.train_seeds {
            let dir = a.runs.join(format!("ipiv-noisy-seed{seed}"));
            let i = trained(Algo::Ipiv, seed, Some(NOISY), &dir)?;
            let (rolling, filtered) = (Method::Ipiv(Mode::Rolling), Method::Ipiv(Mode::Filtered));
            let c = ProtocolConfig {
                sigmas: sigmas.clone(),
                ..thesis_protocol(vec![rolling, filtered], a.beyond_seeds, i.thesis_ais()?)
            };
            let m = Models {
                vanilla: None,
                sa_dqn: None,
                ipiv: Some(i.policy()),
                ipiv_estimate: i.estimate_policy(),
            };
            let r = protocol::run(&c, &m, &mut || {})?;
            let per = |method| {
                c.sigmas
                    .iter()
                    .map(|&s| protocol::episode_returns(&r, method, s))
                    .collect()
            };
            noisy_seed_rows.push(report::SeedRow {
                train_seed: seed,
                first: per(rolling),
                second: per(filtered),
            });
        }
    }
    let command = format!(
        "ipiv report --seeds {} --train-seeds {} --seed-mode {} --beyond-seeds {}",
        a.seeds, a.train_seeds, a.seed_mode, a.beyond_seeds
    );
    let beyond = (a.beyond_seeds > 0).then(|| report::Beyond {
        cfg: &beyond_cfg,
        records: &beyond_records,
        noise_trained: noisy
            .as_ref()
            .map(|(c, r, _)| (c, r.as_slice(), NOISY.obs_noise_max)),
        noisy_seed_rows: &noisy_seed_rows,
    });
    // Fig. 5.3/5.4: the widest interval over one episode (seed 0), noiseless and at σ = 0.3.
    let trace =
        |agent: &Checkpoint, label: &str| -> anyhow::Result<(String, Vec<report::Trace>, f64)> {
            let ais = agent.thesis_ais()?;
            let mut traces = Vec::new();
            for sigma in [0.0, 0.3] {
                let mut c = PiController::new(
                    agent.policy(),
                    None,
                    SelectionConfig::thesis(Mode::None, ais),
                    None,
                )?;
                let noise = NoiseModel::new(NoiseKind::Uniform, sigma, DEFAULT_WARMUP)?;
                traces.push(report::Trace {
                    label: format!("σ = {sigma}"),
                    decisions: crate::eval::trace_episode(&mut c, &noise, 0)?,
                });
            }
            Ok((
                format!(
                    "Fig. 5.{} — interval width and AIS over one episode, {label}",
                    3
                ),
                traces,
                ais,
            ))
        };
    let mut widths = vec![trace(&ipiv, "shipped IPIV agent")?];
    if let Some((_, _, i)) = &noisy {
        let (mut title, t, ais) = trace(i, "noise-trained IPIV agent")?;
        title = title.replacen("5.3", "5.4", 1);
        widths.push((title, t, ais));
    }
    let fig_dir = a
        .out
        .parent()
        .unwrap_or(std::path::Path::new("."))
        .join("figures");
    let mut figures = report::draw_figures(
        &fig_dir,
        "figures",
        &cfg,
        &records,
        beyond.as_ref(),
        &widths,
    )?;
    // The calibrated detector on the default agent (shipped: no training needed).
    let flags = (a.beyond_seeds > 0)
        .then(|| {
            crate::flags_report::run(
                &shipped::noise_aware()?,
                &vanilla.policy(),
                a.beyond_seeds,
                &fig_dir,
                "figures",
            )
        })
        .transpose()?;
    if let Some(f) = &flags {
        figures.extend(f.figures.iter().cloned());
    }
    // Noise nobody announces: told nothing, faults and model mismatch, on the default agent.
    let scenarios = (a.beyond_seeds > 0)
        .then(|| -> anyhow::Result<String> {
            let agent = shipped::noise_aware()?;
            let sel = crate::scenarios::main_job_selection(&agent)?;
            let models = Models {
                vanilla: Some(vanilla.policy()),
                sa_dqn: None,
                ipiv: Some(agent.policy()),
                ipiv_estimate: agent.estimate_policy(),
            };
            let sweep_cfg = crate::scenarios::sweep_config(sel, a.beyond_seeds, 0);
            let sweep = protocol::run(&sweep_cfg, &models, &mut || {})?;
            let results = crate::scenarios::run(
                &crate::scenarios::METHODS,
                &models,
                sel,
                a.beyond_seeds,
                0,
                &mut || {},
            )?;
            let step =
                crate::scenarios::sigma_step(&models, sel, Mode::Estimate, 0..a.beyond_seeds)?;
            Ok(crate::scenarios::markdown(
                (&sweep_cfg, &sweep),
                &results,
                &step,
                a.beyond_seeds,
                0,
            ))
        })
        .transpose()?;
    let text = report::markdown(&report::ReportInput {
        command: &command,
        cfg: &cfg,
        records: &records,
        calibration: ipiv.calibration.as_ref(),
        seed_rows: &seed_rows,
        seed_mode: a.seed_mode,
        window30: Some((&window30_cfg, &window30)),
        beyond,
        flags: flags.as_ref().map(|f| f.markdown.as_str()),
        scenarios: scenarios.as_deref(),
        figures: &figures,
    });
    if let Some(parent) = a.out.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    std::fs::write(&a.out, text).with_context(|| format!("writing {}", a.out.display()))?;
    println!("wrote {}", a.out.display());
    Ok(())
}

fn bench_cmd(a: BenchArgs) -> anyhow::Result<()> {
    let size = if a.quick {
        bench::BenchSize::quick()
    } else {
        bench::BenchSize::full()
    };
    let report = bench::run(size)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.to_markdown());
    }
    Ok(())
}
