//! Scenario evaluation: noise nobody announces — bursts, a bias step, a stuck sensor, dropout,
//! lost observations, spikes and a pole ±30 % unlike the filters' model — with the methods
//! told σ, told nothing and not filtering at all, paired by seed (every method sees the same
//! start, noise and fault for a seed), with confidence intervals and detection statistics per
//! scenario.

use std::fmt::Write as _;

use crate::agent::selection::{Mode, SelectionConfig};
use crate::env::fault::Fault;
use crate::env::noise::{NoiseKind, DEFAULT_WARMUP};
use crate::error::Result;
use crate::experiments::protocol::{self, Method, Models, ProtocolConfig, Record};
use crate::stats::{self, ReturnStats};

/// One scenario: white noise σ (uniform, after the thesis's warm-up), a fault, the physics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scenario {
    pub name: &'static str,
    pub sigma: f64,
    /// A [`Fault`] spec.
    pub fault: &'static str,
    /// A [`crate::env::Params::parse`] spec (empty: Gymnasium's).
    pub physics: &'static str,
    /// A [`crate::env::plant::Draw::parse`] spec (empty: not drawn).
    pub draw: &'static str,
    /// A [`crate::env::plant::Change::parse`] spec (empty: no change).
    pub change: &'static str,
    /// Noise-free observations before the noise and the fault (the thesis's 50, or 0).
    pub warmup: u32,
}

impl Scenario {
    /// Its plant.
    pub fn plant(&self) -> Result<crate::env::Plant> {
        crate::env::Plant::from_specs(self.physics, self.draw, self.change)
    }

    /// What an episode of it runs under: uniform white noise σ after its warm-up, its fault
    /// (from the end of the warm-up) and its plant.
    pub fn conditions(&self) -> Result<crate::experiments::eval::Conditions> {
        Ok(crate::experiments::eval::Conditions {
            noise: crate::env::noise::NoiseModel::new(NoiseKind::Uniform, self.sigma, self.warmup)?,
            fault: Fault::parse(self.fault)?,
            physics: self.plant()?,
        })
    }
}

/// The scenario table's columns.
pub const SCENARIOS: [Scenario; 15] = [
    Scenario {
        name: "uniform σ=0.3",
        sigma: 0.3,
        fault: "none",
        physics: "",
        draw: "",
        change: "",
        warmup: DEFAULT_WARMUP,
    },
    Scenario {
        name: "bursts σ=0.4 (≈50 on / 150 off)",
        sigma: 0.4,
        fault: "bursts:on=50,off=150",
        physics: "",
        draw: "",
        change: "",
        warmup: DEFAULT_WARMUP,
    },
    Scenario {
        name: "bias +0.1 rad on θ",
        sigma: 0.0,
        fault: "bias:offset=0.1,dims=theta",
        physics: "",
        draw: "",
        change: "",
        warmup: DEFAULT_WARMUP,
    },
    Scenario {
        name: "drift 0.1 rad per 200 steps on θ",
        sigma: 0.0,
        fault: "drift:rate=0.0005,dims=theta",
        physics: "",
        draw: "",
        change: "",
        warmup: DEFAULT_WARMUP,
    },
    Scenario {
        name: "stuck (≈20 / 100), σ=0.1",
        sigma: 0.1,
        fault: "stuck:on=20,off=100",
        physics: "",
        draw: "",
        change: "",
        warmup: DEFAULT_WARMUP,
    },
    Scenario {
        name: "dropout p=0.2, σ=0.1",
        sigma: 0.1,
        fault: "dropout:p=0.2",
        physics: "",
        draw: "",
        change: "",
        warmup: DEFAULT_WARMUP,
    },
    Scenario {
        name: "lost p=0.2, σ=0.1",
        sigma: 0.1,
        fault: "lost:p=0.2",
        physics: "",
        draw: "",
        change: "",
        warmup: DEFAULT_WARMUP,
    },
    Scenario {
        name: "spikes p=0.02 ±1, σ=0.1",
        sigma: 0.1,
        fault: "spikes:p=0.02,size=1",
        physics: "",
        draw: "",
        change: "",
        warmup: DEFAULT_WARMUP,
    },
    Scenario {
        name: "pole −30 %, σ=0.3",
        sigma: 0.3,
        fault: "none",
        physics: "length=0.35",
        draw: "",
        change: "",
        warmup: DEFAULT_WARMUP,
    },
    Scenario {
        name: "pole +30 %, σ=0.3",
        sigma: 0.3,
        fault: "none",
        physics: "length=0.65",
        draw: "",
        change: "",
        warmup: DEFAULT_WARMUP,
    },
    Scenario {
        name: "physics drawn, σ=0.1",
        sigma: 0.1,
        fault: "none",
        physics: "",
        draw: "standard",
        change: "",
        warmup: DEFAULT_WARMUP,
    },
    Scenario {
        name: "physics drawn, σ=0.3",
        sigma: 0.3,
        fault: "none",
        physics: "",
        draw: "standard",
        change: "",
        warmup: DEFAULT_WARMUP,
    },
    Scenario {
        name: "pole +50 % at step 250, σ=0.2",
        sigma: 0.2,
        fault: "none",
        physics: "",
        draw: "",
        change: "step=250,length=0.75",
        warmup: DEFAULT_WARMUP,
    },
    Scenario {
        name: "quantized from power-on (1 mm, 2π/4096 rad, and per s)",
        sigma: 0.0,
        fault: QUANTIZED,
        physics: "",
        draw: "",
        change: "",
        // a quantized encoder is quantized from its first reading, not after a clean warm-up
        warmup: 0,
    },
    Scenario {
        name: "one step late, σ=0.1",
        sigma: 0.1,
        fault: "late:steps=1",
        physics: "",
        draw: "",
        change: "",
        warmup: DEFAULT_WARMUP,
    },
];

/// A quantized sensor: 1 mm and 1 mm/s on the cart, 2π/4096 rad and rad/s (a 12-bit encoder)
/// on the pole.
pub const QUANTIZED: &str = "quantized:res=0.001+0.001+0.0015339808+0.0015339808";

/// The table's rows: the model-based ceilings told σ (and the EKF told nothing), always-filtered
/// (told σ and told nothing), the PI-triggered modes (told σ and told nothing), always-raw,
/// vanilla.
pub const METHODS: [Method; 13] = [
    Method::Oracle,
    Method::LqrKf,
    Method::LqrEkf,
    Method::LqrEkfPhysicsAuto,
    Method::LqrEkfAuto,
    Method::Ipiv(Mode::Filtered),
    Method::IpivAuto(Mode::Filtered),
    Method::Ipiv(Mode::Estimate),
    Method::IpivAuto(Mode::Estimate),
    Method::IpivAuto(Mode::ModelBackup),
    Method::Ipiv(Mode::Rolling),
    Method::Ipiv(Mode::None),
    Method::Vanilla,
];

/// The PI-triggered mode told nothing, and what the issue compares it with: always-raw and
/// always-filtered (told nothing).
pub const PI_TRIGGERED: Method = Method::IpivAuto(Mode::Estimate);
pub const ALWAYS_RAW: Method = Method::Ipiv(Mode::None);
pub const ALWAYS_FILTERED: Method = Method::IpivAuto(Mode::Filtered);
/// The PI-triggered mode whose flagged steps the model-based controller (LQR on the same
/// estimate, told nothing) takes: the intervals choose between the network on the raw
/// observation and the model.
pub const PI_TRIGGERED_MODEL: Method = Method::IpivAuto(Mode::ModelBackup);

/// The main job's selection on `agent`: its calibrated default rule and threshold, flags held
/// [`crate::agent::selection::MAIN_JOB_HOLD`] steps, the thesis's K, W and w.
pub fn main_job_selection(agent: &crate::agent::Checkpoint) -> Result<SelectionConfig> {
    let setting = agent.setting(None)?;
    crate::agent::selection::SelectionParts {
        statistic: setting.statistic,
        hold: crate::agent::selection::MAIN_JOB_HOLD,
        ..crate::agent::selection::SelectionParts::thesis(Mode::None, setting.ais)
    }
    .build()
}

/// The records of every scenario, in [`SCENARIOS`]' order.
pub fn run(
    methods: &[Method],
    models: &Models,
    selection: SelectionConfig,
    seeds: u64,
    seed_base: u64,
    on_episode: &mut dyn FnMut(),
) -> Result<Vec<(Scenario, Vec<Record>)>> {
    SCENARIOS
        .iter()
        .map(|sc| {
            let cfg = ProtocolConfig {
                methods: methods.to_vec(),
                sigmas: vec![sc.sigma],
                fault: Fault::parse(sc.fault)?,
                physics: sc.plant()?,
                warmup: sc.warmup,
                ..base_config(selection, seeds, seed_base)
            };
            Ok((*sc, protocol::run(&cfg, models, on_episode)?))
        })
        .collect()
}

fn header(first: &str) -> String {
    let mut s = format!("| {first} |");
    for sc in SCENARIOS {
        let _ = write!(s, " {} |", sc.name);
    }
    s.push_str("\n|---|");
    s.push_str(&"---|".repeat(SCENARIOS.len()));
    s.push('\n');
    s
}

/// Returns per method and scenario: mean ± std, and the 95 % bootstrap interval of the mean.
pub fn returns_table(results: &[(Scenario, Vec<Record>)], methods: &[Method]) -> String {
    let mut s = header("method (mean ± std [95 % CI])");
    for &m in methods {
        let _ = write!(s, "| {} |", m.name());
        for (sc, records) in results {
            let r = protocol::episode_returns(records, m, sc.sigma);
            let st = ReturnStats::of(&r);
            let ci = stats::bootstrap_ci95(&r, protocol::CI_SEED)
                .map_or("–".into(), |(lo, hi)| format!("[{lo:.1}, {hi:.1}]"));
            let _ = write!(s, " {:.1} ± {:.1} {ci} |", st.mean, st.std);
        }
        s.push('\n');
    }
    s
}

/// The PI-triggered modes told nothing against always-raw and always-filtered (told nothing,
/// the like-for-like ablation, and told σ, the `filtered` row), paired by seed (mean
/// difference ± its 95 % t half-width; *noise* where the interval covers 0).
pub fn paired_table(results: &[(Scenario, Vec<Record>)]) -> String {
    let mut s = header("paired difference");
    for (pi, other, what) in [
        (PI_TRIGGERED, ALWAYS_RAW, "always raw"),
        (PI_TRIGGERED, ALWAYS_FILTERED, "always filtered"),
        (
            PI_TRIGGERED,
            Method::Ipiv(Mode::Filtered),
            "always filtered, told σ",
        ),
        (PI_TRIGGERED, Method::Ipiv(Mode::Estimate), "told σ"),
        (PI_TRIGGERED_MODEL, ALWAYS_RAW, "always raw"),
        (PI_TRIGGERED_MODEL, ALWAYS_FILTERED, "always filtered"),
        (
            PI_TRIGGERED_MODEL,
            Method::Ipiv(Mode::Filtered),
            "always filtered, told σ",
        ),
    ] {
        let _ = write!(s, "| {} − {} ({what}) |", pi.name(), other.name());
        for (sc, records) in results {
            let p = protocol::paired(records, pi, records, other, sc.sigma);
            let _ = write!(s, " {} |", protocol::paired_cell(p));
        }
        s.push('\n');
    }
    s
}

/// Detection per scenario for the PI-triggered mode told nothing, against each step's ground
/// truth (was the observation corrupted): flagged clean steps, flagged corrupted steps,
/// episodes detected, median delay from the first corrupted observation.
pub fn detection_table(results: &[(Scenario, Vec<Record>)]) -> String {
    let mut s = header(&format!("{} detection", PI_TRIGGERED.name()));
    let pct = |x: f64| {
        if x.is_nan() {
            "–".to_string()
        } else {
            format!("{:.1} %", 100.0 * x)
        }
    };
    type Cell = fn(&protocol::DetectorStats, &dyn Fn(f64) -> String) -> String;
    let rows: [(&str, Cell); 4] = [
        ("clean steps flagged", |d, pct| pct(d.false_alarm_rate)),
        ("corrupted steps flagged", |d, pct| pct(d.noisy_flagged)),
        ("episodes detected", |d, pct| pct(d.detected)),
        ("median delay (steps)", |d, _| {
            d.delay_median.map_or("–".into(), |m| format!("{m:.0}"))
        }),
    ];
    for (label, cell) in rows {
        let _ = write!(s, "| {label} |");
        for (sc, records) in results {
            let d = protocol::detector_stats(records, PI_TRIGGERED, sc.sigma);
            let _ = write!(s, " {} |", cell(&d, &pct));
        }
        s.push('\n');
    }
    // The second flag, against its own ground truth: the plant differs from the training one
    // by more than the flag's tolerance in a linearised coefficient.
    type PlantCell = fn(&[crate::experiments::eval::FlagCounts], &dyn Fn(f64) -> String) -> String;
    let plant_rows: [(&str, PlantCell); 3] = [
        (
            "plant flag: steps on the training plant flagged",
            |c, pct| pct(plant_share(c, false)),
        ),
        ("plant flag: steps on another plant flagged", |c, pct| {
            pct(plant_share(c, true))
        }),
        ("plant flag: median delay (steps)", |c, _| {
            let v: Vec<f64> = c.iter().filter_map(|f| f.delay.map(f64::from)).collect();
            crate::stats::median(&v).map_or("–".into(), |m| format!("{m:.0}"))
        }),
    ];
    for (label, cell) in plant_rows {
        let _ = write!(s, "| {label} |");
        for (sc, records) in results {
            let _ = write!(s, " {} |", cell(&plant_counts(records, sc.sigma), &pct));
        }
        s.push('\n');
    }
    s
}

/// The plant flag's counts per episode of the PI-triggered mode in one scenario's `records`.
pub fn plant_counts(records: &[Record], sigma: f64) -> Vec<crate::experiments::eval::FlagCounts> {
    records
        .iter()
        .filter(|r| r.method == PI_TRIGGERED && r.sigma == sigma)
        .filter_map(|r| r.outcome.plant)
        .collect()
}

/// The share of steps the plant flag flagged among those on another plant (`other`) or on
/// the training plant (NaN without such steps).
pub fn plant_share(counts: &[crate::experiments::eval::FlagCounts], other: bool) -> f64 {
    let pick = |f: &crate::experiments::eval::FlagCounts| {
        if other {
            (f.noisy_flagged, f.noisy_steps)
        } else {
            (f.clean_flagged, f.clean_steps)
        }
    };
    let (n, d) = counts
        .iter()
        .map(pick)
        .fold((0u64, 0u64), |(n, d), (a, b)| {
            (n + u64::from(a), d + u64::from(b))
        });
    crate::stats::share(n, d)
}

/// What the scenario tables assume, in words.
pub fn note(seeds: u64, seed_base: u64) -> String {
    format!(
        "{seeds} episodes per scenario and method, seeds {seed_base}–{}, paired by seed (the same \
         start, noise and fault for every method); uniform white noise after the thesis's 50 clean \
         steps, faults from then on (`--fault`, the table above); plants unlike the training \
         one: the pole's half-length 0.35 or 0.65 m (`--physics`), physics drawn per episode \
         from half-length 0.3–0.8 m, cart 0.5–2 kg, pole 0.05–0.2 kg, force 8–12 N \
         (`--physics-draw standard`), the pole lengthened by half at step 250 \
         (`--plant-change`), which no controller is told but the oracle. *-auto* methods are \
         told nothing about the noise or the physics (`--kf-sigma auto`, `--kf-model learned`: \
         the filter estimates the noise from its innovations and learns its model; it still \
         gets the clean warm-up); the others' filters are told σ and the training plant's \
         physics (and nothing about the fault). Detection is scored against each step's ground truth: a flag on a clean \
         step — between bursts too — is a false alarm; a lost observation is no step to \
         score (nothing was decided on it: the plant held the last action, the filters \
         predicted through it).",
        seed_base + seeds - 1
    )
}

/// What the policy told nothing did when σ was stepped 0 → [`STEP_SIGMA`] at step
/// [`STEP_UP`] and back to 0 at [`STEP_DOWN`] of an episode (what `ros2 param set /ipiv/noise
/// sigma …` does at run time).
#[derive(Debug, Clone, PartialEq)]
pub struct SigmaStep {
    /// Per episode: steps until the filter's θ noise estimate was within a factor 2 of the
    /// truth after the rise, and below a tenth of it after the fall (None: not within the
    /// episode), and the return.
    pub rises: Vec<Option<u32>>,
    pub falls: Vec<Option<u32>>,
    pub returns: Vec<f64>,
}

/// The stepped σ and the steps it changes at.
pub const STEP_SIGMA: f64 = 0.4;
pub const STEP_UP: u32 = 150;
pub const STEP_DOWN: u32 = 330;

/// Runs `method` (an IPIV mode told nothing) on `seeds` with σ stepped as [`SigmaStep`] says.
pub fn sigma_step(
    models: &Models,
    selection: SelectionConfig,
    mode: Mode,
    seeds: impl IntoIterator<Item = u64>,
) -> Result<SigmaStep> {
    use crate::env::noise::NoiseModel;
    use crate::env::sim::{NoiseCore, SimCore};
    let need = |p: &Option<crate::agent::Policy>, what: &str| {
        p.clone()
            .ok_or_else(|| crate::error::Error::invalid(what, "the σ-step run needs it"))
    };
    let mut controller = crate::agent::PiController::new(
        need(&models.ipiv, "ipiv model")?,
        models.vanilla.clone(),
        selection.with_mode(mode),
        Some(crate::control::KalmanFilter::adaptive(
            crate::control::Model::Nonlinear,
        )),
    )?
    .with_estimate_net(models.ipiv_estimate.clone());
    let clean = NoiseModel::new(NoiseKind::Uniform, 0.0, 0)?;
    let noisy = NoiseModel::new(NoiseKind::Uniform, STEP_SIGMA, 0)?;
    let truth = STEP_SIGMA / 3f64.sqrt();
    let mut out = SigmaStep {
        rises: vec![],
        falls: vec![],
        returns: vec![],
    };
    for seed in seeds {
        let mut sim = SimCore::new(seed);
        let mut noise = NoiseCore::new(clean, seed);
        controller.reset();
        let (mut rise, mut fall, mut ret) = (None, None, 0.0);
        loop {
            let t = sim.current().step;
            noise.set_model(if (STEP_UP..STEP_DOWN).contains(&t) {
                noisy
            } else {
                clean
            });
            let seen = noise.perturb(&sim.current());
            let (d, _) = controller.decide(t, &seen.state.map(|v| v as f32))?;
            let std = d.noise_std.map_or(0.0, |s| s[2]);
            if (STEP_UP..STEP_DOWN).contains(&t)
                && rise.is_none()
                && crate::control::kalman::noise_followed(std, truth)
            {
                rise = Some(t - STEP_UP);
            }
            if t >= STEP_DOWN && fall.is_none() && crate::control::kalman::noise_gone(std, truth) {
                fall = Some(t - STEP_DOWN);
            }
            let step = sim.apply(seen.episode, t, d.action)?;
            ret += f64::from(step.reward);
            if step.terminated || step.truncated {
                break;
            }
        }
        out.rises.push(rise);
        out.falls.push(fall);
        out.returns.push(ret);
    }
    Ok(out)
}

/// The σ-step result in words and numbers.
pub fn sigma_step_text(s: &SigmaStep, mode: Mode) -> String {
    let summary = |v: &[Option<u32>]| {
        let got: Vec<f64> = v.iter().flatten().map(|&x| f64::from(x)).collect();
        let max = got.iter().copied().fold(f64::NAN, f64::max);
        format!(
            "median {}, max {} steps ({} of {} episodes reached it)",
            stats::median(&got).map_or("–".into(), |m| format!("{m:.0}")),
            if max.is_nan() {
                "–".into()
            } else {
                format!("{max:.0}")
            },
            got.len(),
            v.len()
        )
    };
    let st = ReturnStats::of(&s.returns);
    format!(
        "σ stepped 0 → {STEP_SIGMA} at step {STEP_UP} and back to 0 at step {STEP_DOWN} (uniform), \
         `ipiv-{mode}-auto` told nothing: its filter's θ noise estimate came within a factor 2 of \
         the truth {}; back below a tenth of it {}; return {:.1} ± {:.1} over {} episodes (the \
         over-DDS version, σ set by an rclpy parameter client, is a test of the test command).\n",
        summary(&s.rises),
        summary(&s.falls),
        st.mean,
        st.std,
        s.returns.len()
    )
}

/// The told-nothing σ sweep: each filter told σ (and the physics) beside the same controller
/// told nothing (the learned filter), and the LQR on the filter told the physics only.
pub fn sweep_methods() -> &'static [Method] {
    // the table's rows from lqr+ekf to ipiv-estimate-auto (a test pins the ends)
    &METHODS[2..9]
}

/// The sweep's protocol: the thesis's σ grid and warm-up, uniform noise.
pub fn sweep_config(selection: SelectionConfig, seeds: u64, seed_base: u64) -> ProtocolConfig {
    ProtocolConfig {
        methods: sweep_methods().to_vec(),
        sigmas: vec![0.0, 0.1, 0.2, 0.3, 0.4, 0.5],
        ..base_config(selection, seeds, seed_base)
    }
}

/// What every run of this module shares: uniform noise after the thesis's warm-up, the EKF,
/// no fault, Gymnasium's physics (the callers set methods, σ and the scenario).
fn base_config(selection: SelectionConfig, seeds: u64, seed_base: u64) -> ProtocolConfig {
    ProtocolConfig {
        methods: Vec::new(),
        sigmas: Vec::new(),
        seeds,
        seed_base,
        noise: NoiseKind::Uniform,
        warmup: DEFAULT_WARMUP,
        baseline: 0.0,
        selection,
        filter: crate::control::Model::Nonlinear,
        fault: Fault::none(),
        physics: crate::env::Plant::default(),
        nis_threshold: None,
    }
}

/// The report's section "Noise nobody announces".
pub fn markdown(
    sweep: (&ProtocolConfig, &[Record]),
    warmup0: (&ProtocolConfig, &[Record]),
    results: &[(Scenario, Vec<Record>)],
    step: &SigmaStep,
    seeds: u64,
    seed_base: u64,
) -> String {
    let (cfg, records) = sweep;
    let mut s = String::from(
        "\n## Noise nobody announces\n\nThe filters above are told the noise (kind, σ, warm-up). \
         Here they are also run told nothing (`-auto`, `--kf-sigma auto`, the policy's default): \
         the filter estimates each dimension's measurement variance from the white part of its \
         innovations over 30 steps, skips an outlying or frozen reading (and the modes that act \
         on the estimate flag it), and inflates its prior when its innovations correlate in \
         time (a plant unlike its model). Told nothing means no physics either: its model is a \
         linear model of the accelerations identified on the training plant's transitions and \
         learnt online in an augmented state (`--kf-model learned`; `lqr+ekf-auto-told-physics` \
         is the same filter on the simulator's own step, the `oracle` the LQR and EKF told the \
         true plant and σ). When its coefficients move beyond 15 % of the training plant's the \
         plant flag rises, and the modes that act on the estimate hand the action to the LQR \
         on it (the networks learnt on another plant). Its constants were chosen among 12 configurations, and the floor \
         under its noise estimate (at least ¾ of the innovations' white part) among 4, on the \
         tuning seeds 9000–9099 (`ipiv tune-filter` scores them and their neighbours there); \
         the tables below use the reporting seeds.\n\n### Told nothing, σ = 0 … 0.5\n\n",
    );
    s += &protocol::returns_table(cfg, records);
    s += "\n";
    s += &protocol::ci_table(cfg, records);
    s += "\n";
    s += &protocol::header(cfg, "paired by seed");
    for (a, b) in [
        (
            Method::IpivAuto(Mode::Estimate),
            Method::Ipiv(Mode::Estimate),
        ),
        (Method::LqrEkfAuto, Method::LqrEkf),
    ] {
        let _ = write!(s, "| {} − {} |", a.name(), b.name());
        for &sg in &cfg.sigmas {
            let p = protocol::paired(records, a, records, b, sg);
            let told = protocol::returns(records, b, sg).mean;
            let auto = protocol::returns(records, a, sg).mean;
            let _ = write!(
                s,
                " {} ({:.1} % of told) |",
                protocol::paired_cell(p),
                100.0 * auto / told.max(1e-9)
            );
        }
        s.push('\n');
    }
    s += "\n";
    s += &sigma_step_text(step, Mode::Estimate);
    let (cfg0, records0) = warmup0;
    let _ = write!(
        s,
        "\n### Told nothing, noise from the first reading\n\nThe same sweep with no warm-up \
         (`--warmup {}`): the noise starts at the reset observation, as a real sensor's does \
         from power-on. The filters told σ are told that too; those told nothing doubt their \
         first readings (a wide measurement variance they forget as their window fills).\n\n",
        cfg0.warmup
    );
    s += &protocol::returns_table(cfg0, records0);
    s += "\n";
    s += &protocol::ci_table(cfg0, records0);
    s += "\n";
    s += &protocol::header(cfg0, "with the warm-up − without (paired by seed)");
    for &m in &cfg0.methods {
        let _ = write!(s, "| {} |", m.name());
        for &sg in &cfg0.sigmas {
            let p = protocol::paired(records, m, records0, m, sg);
            let _ = write!(s, " {} |", protocol::paired_cell(p));
        }
        s.push('\n');
    }
    s += "\n### Scenarios\n\nThe fault models (`--fault KIND[:KEY=VALUE,…]`, the noise node's `fault` \
          parameter; `on`/`off` are mean period lengths in steps, `dims` a `+`-joined subset of \
          x, x_dot, theta, theta_dot, all by default):\n\n| fault | what it does while active | keys (defaults) |\n|---|---|---|\n";
    for row in crate::env::fault::FaultKind::TABLE {
        let _ = writeln!(s, "| `{}` | {} | {} |", row.kind, row.what, row.keys);
    }
    let epsilons = crate::agent::attack::DEFAULT_EPSILONS.map(|e| e.to_string());
    let _ = write!(
        s,
        "\nThe attacks (`--attack KIND[:KEY=VALUE,…]`, `ipiv run --attack`; the noise node's \
          `attack_epsilon` parameter; `ipiv eval --attack` without eps runs ε = {}; measured \
          in `docs/ATTACKS.md`):\n\n| attack | what it sends | keys (defaults) |\n|---|---|---|\n",
        epsilons.join(", ")
    );
    for (kind, what, keys) in crate::agent::attack::Kind::TABLE {
        let _ = writeln!(s, "| `{}` | {what} | {keys} |", kind.name());
    }
    s += "\n";
    s += &note(seeds, seed_base);
    s += "\n\n";
    s += &returns_table(results, &METHODS);
    s +=
        "\nThe PI-triggered modes told nothing against acting on the raw observation always and on \
          the estimate always — told nothing too (the like-for-like ablation: the same filter) \
          and told σ (the `filtered` row, whose filter knows the noise but not the fault) — and \
          `estimate` against itself told σ. `estimate` gives flagged steps to the network on the estimate — in the corrupted steps, \
          which the white noise beside a fault keeps flagged, what always-filtered does — and \
          `model-backup` to the LQR on the same estimate, which can differ from it only by \
          the controller:\n\n";
    s += &paired_table(results);
    s += "\n";
    s += &detection_table(results);
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::{KalmanFilter, ReferenceController};
    use crate::experiments::eval::{run_episode_in, Act, Actor};

    /// An actor that notes, per decided step, whether the whole observation repeated the
    /// previous one bit for bit (the whole sensor frozen).
    struct FreezeWatch {
        inner: ReferenceController,
        last: Option<[f32; 4]>,
        frozen: Vec<(u32, bool)>,
    }

    impl Actor for FreezeWatch {
        fn reset(&mut self) {
            self.inner.reset();
            self.last = None;
            self.frozen.clear();
        }
        fn missed(&mut self, step: u32) {
            self.inner.missed(step);
        }
        fn act(&mut self, step: u32, obs: &[f32; 4]) -> Result<Act> {
            let same = self
                .last
                .is_some_and(|l| l.map(f32::to_bits) == obs.map(f32::to_bits));
            self.frozen.push((step, same));
            self.last = Some(*obs);
            let (action, _) = self.inner.act(step, obs);
            Ok(Act::plain(action, false))
        }
    }

    #[test]
    fn the_sweep_runs_from_the_ekf_told_the_physics_to_the_default() {
        let m = sweep_methods();
        assert_eq!(m.first(), Some(&Method::LqrEkf));
        assert!(m.contains(&Method::LqrEkfPhysicsAuto) && m.contains(&Method::LqrEkfAuto));
        assert_eq!(m.last(), Some(&PI_TRIGGERED));
    }

    /// docs/LIMITS.md's claim that the stuck-sensor column is information-bound: every episode the
    /// LQR on the told-nothing estimate (told the physics) loses there ends inside a
    /// whole-sensor freeze of 20 or more steps (the fault's mean) without a new reading, or
    /// within 2 steps of one's end — where the error of any prediction grows with the unstable
    /// pole, whichever controller acts — while most freezes are shorter. (Tuning seeds
    /// 9000–9099, after issue 27's changes to the filter: 22 lost, in freezes of
    /// 21–76 steps; 154 of the 408 freezes last 20 or more. Before them, with 25 as the bound:
    /// 16 lost, in freezes of 37–64 steps, 117 of 426. On the reporting seeds 0–99, where the
    /// claim was first made, before the first-reading doubt: 21 lost, in freezes of 29–74.)
    #[test]
    fn told_nothing_the_stuck_episodes_lost_end_in_long_freezes() {
        let sc = SCENARIOS
            .iter()
            .find(|s| s.fault.starts_with("stuck"))
            .unwrap();
        let conditions = sc.conditions().unwrap();
        let mut actor = FreezeWatch {
            inner: ReferenceController::new(Some(KalmanFilter::adaptive(
                crate::control::Model::Nonlinear,
            ))),
            last: None,
            frozen: Vec::new(),
        };
        // Freezes are counted in decided steps without a new reading; the fault's mean active
        // period is 20 steps (geometric), so "long" means at least that.
        const LONG: usize = 20;
        let runs = |frozen: &[(u32, bool)]| -> Vec<usize> {
            frozen
                .split(|&(_, f)| !f)
                .map(<[_]>::len)
                .filter(|&n| n > 0)
                .collect()
        };
        let (mut lost, mut all_freezes, mut fatal) = (0, Vec::new(), Vec::new());
        for seed in crate::seed_register::FILTER_TUNING.first(100) {
            let out = run_episode_in(&mut actor, &conditions, seed, None).unwrap();
            all_freezes.extend(runs(&actor.frozen));
            if out.ret >= 500.0 {
                continue;
            }
            lost += 1;
            // the freeze the fall came in, or at most 2 decided steps after
            let n = actor.frozen.len();
            let tail = &actor.frozen[n.saturating_sub(3)..];
            let end = tail
                .iter()
                .rposition(|&(_, f)| f)
                .map(|i| n - tail.len() + i);
            let len = end.map_or(0, |e| {
                actor.frozen[..=e]
                    .iter()
                    .rev()
                    .take_while(|&&(_, f)| f)
                    .count()
            });
            assert!(
                len >= LONG,
                "seed {seed}: fell at step {} after a freeze of {len} steps",
                out.steps
            );
            fatal.push(len);
        }
        let long = all_freezes.iter().filter(|&&n| n >= LONG).count();
        println!(
            "{lost} lost, in freezes of {fatal:?} steps; {long} of the {} freezes are long",
            all_freezes.len()
        );
        assert!(
            long * 2 < all_freezes.len(),
            "{long} of {} freezes are long: most are, so falls in long ones say nothing",
            all_freezes.len()
        );
        // the scenario loses episodes at all (the claim is about something)
        assert!(lost >= 5, "only {lost} episodes lost: {fatal:?}");
    }
}
