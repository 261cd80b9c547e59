//! Scenario evaluation: noise nobody announces — bursts, a bias step, a stuck sensor, dropout,
//! spikes and a pole ±30 % unlike the filters' model — with the methods told σ, told nothing
//! and not filtering at all, paired by seed (every method sees the same start, noise and fault
//! for a seed), with confidence intervals and detection statistics per scenario.

use std::fmt::Write as _;

use crate::agent::selection::{Mode, SelectionConfig};
use crate::env::Params;
use crate::error::Result;
use crate::fault::Fault;
use crate::noise::{NoiseKind, DEFAULT_WARMUP};
use crate::protocol::{self, Method, Models, ProtocolConfig, Record};
use crate::stats::{self, ReturnStats};

/// One scenario: white noise σ (uniform, after the thesis's warm-up), a fault, the physics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scenario {
    pub name: &'static str,
    pub sigma: f64,
    /// A [`Fault`] spec.
    pub fault: &'static str,
    /// A [`Params::parse`] spec (empty: Gymnasium's).
    pub physics: &'static str,
}

/// The scenario table's columns.
pub const SCENARIOS: [Scenario; 8] = [
    Scenario {
        name: "uniform σ=0.3",
        sigma: 0.3,
        fault: "none",
        physics: "",
    },
    Scenario {
        name: "bursts σ=0.4 (≈50 on / 150 off)",
        sigma: 0.4,
        fault: "bursts:on=50,off=150",
        physics: "",
    },
    Scenario {
        name: "bias +0.1 rad on θ",
        sigma: 0.0,
        fault: "bias:offset=0.1,dims=theta",
        physics: "",
    },
    Scenario {
        name: "stuck (≈20 / 100), σ=0.1",
        sigma: 0.1,
        fault: "stuck:on=20,off=100",
        physics: "",
    },
    Scenario {
        name: "dropout p=0.2, σ=0.1",
        sigma: 0.1,
        fault: "dropout:p=0.2",
        physics: "",
    },
    Scenario {
        name: "spikes p=0.02 ±1, σ=0.1",
        sigma: 0.1,
        fault: "spikes:p=0.02,size=1",
        physics: "",
    },
    Scenario {
        name: "pole −30 %, σ=0.3",
        sigma: 0.3,
        fault: "none",
        physics: "length=0.35",
    },
    Scenario {
        name: "pole +30 %, σ=0.3",
        sigma: 0.3,
        fault: "none",
        physics: "length=0.65",
    },
];

/// The table's rows: the model-based ceiling told σ, always-filtered (told σ and told nothing),
/// the PI-triggered modes (told σ and told nothing), always-raw, vanilla.
pub const METHODS: [Method; 9] = [
    Method::LqrEkf,
    Method::LqrEkfAuto,
    Method::Ipiv(Mode::Filtered),
    Method::IpivAuto(Mode::Filtered),
    Method::Ipiv(Mode::Estimate),
    Method::IpivAuto(Mode::Estimate),
    Method::Ipiv(Mode::Rolling),
    Method::Ipiv(Mode::None),
    Method::Vanilla,
];

/// The PI-triggered mode told nothing, and what the issue compares it with: always-raw and
/// always-filtered (told nothing).
pub const PI_TRIGGERED: Method = Method::IpivAuto(Mode::Estimate);
pub const ALWAYS_RAW: Method = Method::Ipiv(Mode::None);
pub const ALWAYS_FILTERED: Method = Method::IpivAuto(Mode::Filtered);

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
                seeds,
                seed_base,
                noise: NoiseKind::Uniform,
                warmup: DEFAULT_WARMUP,
                selection,
                filter: crate::control::Model::Nonlinear,
                fault: Fault::parse(sc.fault)?,
                physics: Params::parse(sc.physics)?,
                nis_threshold: None,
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

/// The PI-triggered mode told nothing against always-raw and always-filtered, paired by seed
/// (mean difference ± its 95 % t half-width; *noise* where the interval covers 0).
pub fn paired_table(results: &[(Scenario, Vec<Record>)]) -> String {
    let mut s = header("paired difference");
    for (label, other) in [
        ("ipiv-estimate-auto − always raw (ipiv-none)", ALWAYS_RAW),
        (
            "ipiv-estimate-auto − always filtered (ipiv-filtered-auto)",
            ALWAYS_FILTERED,
        ),
        (
            "ipiv-estimate-auto − ipiv-estimate (told σ)",
            Method::Ipiv(Mode::Estimate),
        ),
    ] {
        let _ = write!(s, "| {label} |");
        for (sc, records) in results {
            let p = protocol::paired(records, PI_TRIGGERED, records, other, sc.sigma);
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
    s
}

/// What the scenario tables assume, in words.
pub fn note(seeds: u64, seed_base: u64) -> String {
    format!(
        "{seeds} episodes per scenario and method, seeds {seed_base}–{}, paired by seed (the same \
         start, noise and fault for every method); uniform white noise after the thesis's 50 clean \
         steps, faults from then on (`--fault`, the README's fault table), the pole's half-length \
         0.35 or 0.65 m in the plant while every filter keeps Gymnasium's 0.5 (`--physics`). \
         *-auto* methods are told nothing about the noise (`--kf-sigma auto`: the filter \
         estimates it from its innovations); the others' filters are told σ (and nothing about \
         the fault). Detection is scored against each step's ground truth: a flag on a clean \
         step — between bursts too — is a false alarm.",
        seed_base + seeds - 1
    )
}
