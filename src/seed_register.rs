//! The seed register: every range of seeds the project draws, its one use, and whether anyone
//! has looked at what it gives. The code that draws seeds takes its ranges from here.
//!
//! An *episode seed* fixes an evaluation episode: its start state, its noise and its fault
//! (the [`crate::seeding`] streams `Reset`, `Noise`, `Fault` of that seed). Rules:
//!
//! - A range has one use. Figures on a [`Use::Reporting`] range are reported, not "fresh": the
//!   report is regenerated on it after every change.
//! - A claim called "fresh", "unseen" or "held out" is made once, on a [`Use::HeldOut`] range
//!   declared here (in a commit) before its one run, and the entry then records the run.
//! - A range whose results steered a choice (a constant, a pass mark, a selection) is
//!   [`Use::Tuning`] or [`Use::Selection`] from then on, whatever it was declared as; unit tests
//!   that steer a design draw from a tuning range.
//!
//! `ipiv seeds` prints this register; `ipiv eval` names the range its seeds fall in.

use std::fmt;
use std::ops::Range;

/// What a range of seeds is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Use {
    /// Training runs' own draws (a training run's master seed).
    Training,
    /// Training's periodic evaluations (which keep the best weights).
    PeriodicEvaluation,
    /// Detector calibration rollouts (thresholds, delays in `calibration.json`).
    Calibration,
    /// Choosing among candidates (a network, a hold): looked at.
    Selection,
    /// Design and tuning, and unit tests that steer a design: looked at.
    Tuning,
    /// docs/RESULTS.md's tables and `ipiv eval`'s default: looked at, regenerated on every
    /// change; never "fresh".
    Reporting,
    /// Declared for one claim, before its one run.
    HeldOut,
}

impl Use {
    /// Whether results on this range have been seen (so none of them is "fresh" any more).
    pub fn looked_at(self, run: Option<&str>) -> bool {
        !matches!(self, Use::HeldOut) || run.is_some()
    }

    fn name(self) -> &'static str {
        match self {
            Use::Training => "training",
            Use::PeriodicEvaluation => "periodic evaluation",
            Use::Calibration => "calibration",
            Use::Selection => "selection",
            Use::Tuning => "tuning",
            Use::Reporting => "reporting",
            Use::HeldOut => "held out",
        }
    }
}

/// Which numbers a range counts: episode seeds, or training runs' master seeds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Space {
    Episode,
    TrainingRun,
}

/// One entry of the register.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SeedRange {
    pub name: &'static str,
    pub space: Space,
    /// First seed and one past the last.
    pub start: u64,
    pub end: u64,
    pub use_: Use,
    /// What it is used for, and what looked at it.
    pub what: &'static str,
    /// For a held-out range: the commit (or date) of its one run, once made.
    pub run: Option<&'static str>,
}

impl SeedRange {
    pub const fn range(&self) -> Range<u64> {
        self.start..self.end
    }

    pub const fn len(&self) -> u64 {
        self.end - self.start
    }

    pub const fn is_empty(&self) -> bool {
        self.end <= self.start
    }

    /// The first `n` seeds of the range (all of it if shorter).
    pub fn first(&self, n: u64) -> Range<u64> {
        self.start..self.start + n.min(self.len())
    }

    pub fn contains(&self, seed: u64) -> bool {
        self.range().contains(&seed)
    }

    pub fn looked_at(&self) -> bool {
        self.use_.looked_at(self.run)
    }
}

impl fmt::Display for SeedRange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}–{} `{}` ({}{}): {}",
            self.start,
            self.end - 1,
            self.name,
            self.use_.name(),
            match (self.use_, self.run) {
                (Use::HeldOut, Some(r)) => format!(", run once: {r}"),
                (Use::HeldOut, None) => ", not yet run".into(),
                _ => String::new(),
            },
            self.what
        )
    }
}

const fn episode(
    name: &'static str,
    start: u64,
    end: u64,
    use_: Use,
    what: &'static str,
) -> SeedRange {
    SeedRange {
        name,
        space: Space::Episode,
        start,
        end,
        use_,
        what,
        run: None,
    }
}

/// The reporting range: docs/RESULTS.md (the thesis's protocol on its first 10, every other
/// table on all 100) and `ipiv eval`'s default `--seed-base`.
pub const REPORTING: SeedRange = episode(
    "reporting",
    0,
    100,
    Use::Reporting,
    "docs/RESULTS.md (the thesis's protocol on 0–9, every other table on 0–99) and `ipiv eval`'s \
     default. Looked at during design too: a failure on seed 9 prompted the told-nothing \
     filter's white-share floor, and until this register the fading fix's unit test ran on \
     these seeds' noise; the learned filter's losses here after the warm-up (σ ≥ 0.2) \
     prompted relearning the noise on a change (judged on filter-tuning 9000–9499).",
);

/// Choosing the companion network and the main job's hold.
pub const SELECTION: SeedRange = episode(
    "selection",
    5000,
    5200,
    Use::Selection,
    "the companion network `models/ipiv-noisy/estimate` among 12 training seeds (5000–5199); \
     the main job's hold among 0, 3, 5, 10, 20, 50 (5000–5099).",
);

/// The told-nothing filter's design.
pub const FILTER_TUNING: SeedRange = episode(
    "filter-tuning",
    9000,
    9500,
    Use::Tuning,
    "the told-nothing filter's constants (12 configurations) and its white-share floor (4) on \
     9000–9099, the fading fix judged on σ-step episodes 9000–9499; once reported as \"seeds no \
     choice saw\" (9000–9199). The filter's unit tests draw their noise here.",
);

/// Scenario checks beside the reporting range, first called fresh.
pub const SCENARIO_CHECKS_A: SeedRange = episode(
    "scenario-checks-a",
    30000,
    30200,
    Use::Tuning,
    "scenario figures reported under three filter versions (once called fresh); the shipped \
     companion's unit test (30000–30029).",
);

/// The second set of scenario checks.
pub const SCENARIO_CHECKS_B: SeedRange = episode(
    "scenario-checks-b",
    70000,
    70200,
    Use::Tuning,
    "scenario figures reported under two filter versions (once called fresh).",
);

/// Unit tests that check a shipped artifact (not steering a design).
pub const UNIT_TEST_CHECKS: SeedRange = episode(
    "unit-test-checks",
    10_000,
    10_100,
    Use::Tuning,
    "unit tests that check the shipped agents: the default detector's false-alarm budget \
     (10000–10059). Run on every test run, so looked at.",
);

/// Training's periodic evaluations: evaluation k of a run uses 20 seeds from
/// `start + 20 k`.
pub const PERIODIC_EVALUATION: SeedRange = episode(
    "periodic-evaluation",
    1_000_000,
    2_000_000,
    Use::PeriodicEvaluation,
    "training's periodic evaluations (20 seeds each, evaluation k from 1 000 000 + 20 k), \
     which keep the best weights and stop a run at a perfect mean.",
);

/// Noiseless calibration rollouts.
pub const CALIBRATION: SeedRange = episode(
    "calibration",
    2_000_000,
    2_500_000,
    Use::Calibration,
    "`ipiv calibrate`'s noiseless rollouts (the first --episodes of them): the AIS, the \
     false-alarm thresholds.",
);

/// Noisy calibration rollouts (the delays written to calibration.json).
pub const DETECTION_CALIBRATION: SeedRange = episode(
    "detection-calibration",
    2_500_000,
    3_000_000,
    Use::Calibration,
    "`ipiv calibrate`'s noisy rollouts: the detection delays in calibration.json, and the \
     exploration that chose the width-motion statistic (its seeds were not recorded; it is \
     believed to have used calibration rollouts).",
);

/// The learned filter's prior: the training plant's transitions it is identified from.
pub const IDENTIFICATION: SeedRange = episode(
    "identification",
    3_000_000,
    3_000_100,
    Use::Calibration,
    "the learned filter's prior model: least squares on the transitions of 100 episodes of \
     the training plant under random actions (`control::identify::nominal`).",
);

/// Issue 27's first claim: noise from the first reading, the default mode told nothing.
pub const HELD_OUT_WARMUP_0: SeedRange = SeedRange {
    // its one run: `ipiv eval` at 6a161ad (issue 27's closing note has the figures)
    run: Some("6a161ad"),
    ..episode(
        "held-out-warmup-0",
        100_000,
        100_100,
        Use::HeldOut,
        "noise from the first reading (--warmup 0), the default mode told nothing, σ = 0 … 0.5.",
    )
};

/// Issue 27: the pole 30 % shorter and longer than the filters' model.
pub const HELD_OUT_POLE_LENGTH: SeedRange = SeedRange {
    // its one run: `ipiv eval` at 6a161ad (issue 27's closing note has the figures)
    run: Some("6a161ad"),
    ..episode(
        "held-out-pole-length",
        101_000,
        101_100,
        Use::HeldOut,
        "the pole's half-length 0.35 and 0.65 m at σ = 0.3, the default mode told nothing.",
    )
};

/// Issue 27: physics drawn per episode.
pub const HELD_OUT_DRAWN_PHYSICS: SeedRange = SeedRange {
    // its one run: `ipiv eval` at 6a161ad (issue 27's closing note has the figures)
    run: Some("6a161ad"),
    ..episode(
        "held-out-drawn-physics",
        102_000,
        102_100,
        Use::HeldOut,
        "physics drawn per episode from ranges, σ = 0.1 and 0.3, beside the oracle.",
    )
};

/// Issue 27: a plant that changes mid-episode, quantized and late sensors.
pub const HELD_OUT_SENSORS: SeedRange = SeedRange {
    // its one run: `ipiv eval` at 6a161ad (issue 27's closing note has the figures)
    run: Some("6a161ad"),
    ..episode(
        "held-out-plant-change-and-sensors",
        103_000,
        103_100,
        Use::HeldOut,
        "a plant that changes at step 250 (σ = 0.2), a quantized sensor, a one-step-late sensor.",
    )
};

/// Issue 27: the quantized sensor's noise flag once the filter floors its noise estimate at
/// the sensor's rounding (declared after the first sensor range was spent).
pub const HELD_OUT_QUANTIZED: SeedRange = SeedRange {
    // its one run: `ipiv eval --scenarios` at 8b29a73
    run: Some("8b29a73"),
    ..episode(
        "held-out-quantized",
        104_000,
        104_100,
        Use::HeldOut,
        "a quantized sensor (1 mm and 1 mm/s, 2π/4096 rad and rad/s) after the warm-up: the \
     default mode's return and its share of steps flagged as noise.",
    )
};

/// Issue 27: the noise flag as the sensor's verdict — a firing is no noise flag while the
/// told-nothing filter takes the sensor for clean — and the quantized sensor from power-on
/// (declared before its one run, after the two sensor ranges above were spent).
pub const HELD_OUT_SENSOR_VERDICT: SeedRange = SeedRange {
    // its one run: `ipiv eval --scenarios --seeds 100 --seed-base 105000` at 9426830, where a
    // veto on a step the detector did not fire carried over to the next step's firing (the
    // returns are untouched, the flags were too few); its flags are superseded by
    // held-out-main-job-at-close
    run: Some("9426830"),
    ..episode(
        "held-out-sensor-verdict",
        105_000,
        105_100,
        Use::HeldOut,
        "the scenario table with the noise flag as the sensor's verdict: the quantized sensor \
     from power-on (the default mode's return, ≥ 495, and its steps flagged as noise, ≤ 1 %), \
     the noise flag on the clean steps of a ±30 % pole (≤ 5 %), every scenario's detection.",
    )
};

/// Issue 27: the main job's σ sweep, with the thesis's warm-up and with noise from the first
/// reading, and the scenario table, at the code issue 27 closes with (the first held-out sweep,
/// 100000–100099, ran before the rounding floor, the frozen rule and the relearning; the
/// sensor-verdict run, 105000–105099, with a veto that carried over to the next step;
/// declared before its one run).
pub const HELD_OUT_MAIN_JOB_AT_CLOSE: SeedRange = SeedRange {
    // its one run at ff9d841: `ipiv eval --ipiv models/ipiv-noisy --methods
    // ipiv-estimate-auto,lqr+ekf-auto --hold 10 --seeds 100 --seed-base 106000`, the same with
    // `--warmup 0`, and `ipiv eval --scenarios --seeds 100 --seed-base 106000`
    run: Some("ff9d841"),
    ..episode(
    "held-out-main-job-at-close",
    106_000,
    106_100,
    Use::HeldOut,
    "the main job (ipiv-estimate-auto, hold 10) at σ = 0 … 0.5, after the warm-up (≥ 495 at σ ≤ \
     0.3, ≥ 480 at 0.4 and 0.5) and from the first reading (≥ 495 at σ ≤ 0.3, ≥ 470 at 0.4 and \
     0.5), beside lqr+ekf-auto; and the scenario table (pole ±30 % ≥ 480, drawn physics ≥ 490 / \
     ≥ 470, the change ≥ 470, the quantized sensor ≥ 495 with ≤ 1 % of its steps flagged as \
     noise, clean steps of a ±30 % pole ≤ 5 % flagged, every scenario's detection).",
    )
};

/// Issue 29: adversarial observations.
pub const HELD_OUT_ATTACKS: SeedRange = SeedRange {
    // its one run: the five `ipiv eval --attack` runs of docs/ATTACKS.md, begun at a38a21a
    // (two printed before a machine restart lost the files) and made again in full at
    // 45c89b4, with the same figures for the two
    run: Some("a38a21a"),
    ..episode(
        "held-out-attacks",
        110_000,
        110_100,
        Use::HeldOut,
        "adversarial observations (PGD, transfer, detector-aware, pipeline), ε ∈ {0.02 … 0.5}.",
    )
};

/// After issue 29: a noise flag on the told-nothing filter's innovation (which separated
/// attacked steps from clean ones where the intervals' statistic did not), declared before it
/// is built: its noise and attack detection, and the returns under it.
pub const HELD_OUT_INNOVATION_FLAG: SeedRange = episode(
    "held-out-innovation-flag",
    113_000,
    113_100,
    Use::HeldOut,
    "a noise flag on the filter's innovation: false alarms, detection of noise and attacks, returns.",
);

/// Issue 29: the clean rollouts of the vanilla network whose states' standard deviations
/// scale an attack's box (`ipiv eval --attack` measures and prints them).
pub const ATTACK_SCALE: SeedRange = episode(
    "attack-scale",
    112_000,
    112_020,
    Use::Calibration,
    "clean-state standard deviations that scale the attacks' ε-box (20 clean episodes).",
);

/// Issue 29: designing the attacks and their evaluation (looked at).
pub const ATTACK_TUNING: SeedRange = episode(
    "attack-tuning",
    111_000,
    111_100,
    Use::Tuning,
    "adversarial observations while the attacks and their table are built.",
);

/// Training runs' master seeds. These overlap one another by design (seed 0 is both the
/// shipped agents' and the first of the spread): a master seed is a run's identity, not a
/// draw anyone looks at.
pub const TRAINING_RUNS: [SeedRange; 3] = [
    SeedRange {
        name: "shipped-agents",
        space: Space::TrainingRun,
        start: 0,
        end: 1,
        use_: Use::Training,
        what: "`models/vanilla`, `models/sa-dqn`, `models/ipiv`, `models/ipiv-noisy`.",
        run: None,
    },
    SeedRange {
        name: "training-spread",
        space: Space::TrainingRun,
        start: 0,
        end: 3,
        use_: Use::Training,
        what: "docs/RESULTS.md's training-seed robustness (`ipiv report --train-seeds 3`).",
        run: None,
    },
    SeedRange {
        name: "companion-candidates",
        space: Space::TrainingRun,
        start: 0,
        end: 12,
        use_: Use::Selection,
        what: "the companion network's candidates; seed 10 was chosen on `selection`.",
        run: None,
    },
];

/// The robot contract's design: MuJoCo plant episodes (its start states from seed k, the
/// injector's noise stream from the run's seed base).
pub const ROBOT_TUNING: SeedRange = episode(
    "robot-tuning",
    120_000,
    120_100,
    Use::Tuning,
    "the robot contract's design on the MuJoCo plant (`tests/bench-robot`): the first sweeps \
     over σ and the variants, the start of an episode after a reset.",
);

/// Issue 40's claim: the robot contract on a MuJoCo plant nobody here wrote.
pub const HELD_OUT_ROBOT: SeedRange = SeedRange {
    // its one run: `tests/bench-robot --episodes 100 --seed-base 121000` at ba7bd87 (issue 40's
    // note has the figures)
    run: Some("ba7bd87"),
    ..episode(
        "held-out-robot",
        121_000,
        121_100,
        Use::HeldOut,
        "dm_control's cart-pole through /joint_states and effort commands in sim time, noise \
         from power-on, the main job's policy told nothing, σ = 0 … 0.5 beside the oracle, and \
         the four shipped variants at σ = 0 and 0.2 (`tests/bench-robot`).",
    )
};

/// The robot contract's continuous runs, designed on these: MuJoCo plant seed bases (the start
/// state from the base, the injector's noise stream from it), one run each.
pub const ROBOT_PUSH_TUNING: SeedRange = episode(
    "robot-push-tuning",
    130_000,
    130_100,
    Use::Tuning,
    "the rail guard and the continuous pushed run (`tests/bench-robot --continuous-s`): the \
     cart running off the rail without the guard, the oracle's largest push (0.6 m/s with σ \
     0.1 → 0.3 → 0.1, on bases 130000–130002), the policy's falls, the continuous test's run.",
);

/// Issue 40's continuous run: 10 minutes of sim time, pushed every 5 s by the oracle's largest
/// push on the tuning bases (0.6 m/s), σ 0.1, set to 0.3 at 200 s and to 0.1 at 400 s by the
/// injector's set_parameters; the pass mark, the issue's: no fall in any of the five runs.
pub const HELD_OUT_ROBOT_PUSH: SeedRange = SeedRange {
    // its one run at 49cf158: the policy held all five runs for the whole 600 s (the oracle fell
    // in one, 131004, at 202 s); docs/LIMITS.md and issue 40's note have the table
    run: Some("49cf158"),
    ..episode(
        "held-out-robot-push",
        131_000,
        131_005,
        Use::HeldOut,
        "issue 40's continuous run, one run per base 131000–131004: `tests/bench-robot \
         --continuous-s 600 --push-every-s 5 --push-dv 0.6 --set-sigma 200:0.3,400:0.1 \
         --sigmas 0.1 --runs 5 --seed-base 131000`, the oracle beside it; pass: no fall in any \
         run.",
    )
};

/// Issue 41: the sensor monitor's thresholds (`ipiv eval --sensor-evidence`): episodes of the
/// main job on a sensor at its own normal σ₀ and nothing else.
pub const SENSOR_CALIBRATION: SeedRange = episode(
    "sensor-calibration",
    3_100_000,
    3_101_000,
    Use::Calibration,
    "the sensor monitor's thresholds: the first --sensor-episodes episodes of the main job \
     on a sensor at its normal σ₀ (`ipiv eval --sensor-evidence`).",
);

/// Issue 41: the sensor monitor's design, looked at.
pub const SENSOR_MONITOR_TUNING: SeedRange = episode(
    "sensor-monitor-tuning",
    132_000,
    132_100,
    Use::Tuning,
    "the sensor monitor's design (`ipiv eval --sensor-evidence`): its constants, its parts and \
     their combination, on σ₀ = 0.02.",
);

/// Issue 41's claim for the sensor monitor, declared before its one run at the shipped
/// thresholds: `ipiv eval --sensor-evidence --seeds 100 --seed-base 133000` at
/// `--baseline-sigma` 0.01, 0.02 and 0.03.
pub const HELD_OUT_SENSOR_MONITOR: SeedRange = SeedRange {
    // its one run at f2d94db, the three σ₀ (issue 41's note and docs/LIMITS.md have the
    // figures): every pass mark met but one — the flag's false alarms in the bursts row, 16.4 %
    // (σ₀ 0.03) to 23.1 % (0.01) of the steps between bursts, which the ground truth counts
    // clean (every other row on Gymnasium's plant ≤ 0.4 %)
    run: Some("f2d94db"),
    ..episode(
    "held-out-sensor-monitor",
    133_000,
    133_100,
    Use::HeldOut,
    "the sensor monitor at σ₀ = 0.01, 0.02 and 0.03 with the shipped thresholds; pass, at each: \
     the flag's false alarms ≤ 1 % in every row on Gymnasium's plant; its ROC area ≥ 0.95 when \
     σ rises to 0.1 and ≥ 0.99 at σ ≥ 0.2, median delay ≤ 3; the θ bias detected (flag or \
     verdict) in ≥ 99 % of episodes, median delay ≤ 10, ROC of flag or verdict ≥ 0.9, the \
     plant flag not left to the sensor on ≤ 10 % of its steps; stuck, spikes and dropout ROC \
     ≥ 0.9; the flag on the clean steps of the ±30 % poles and of drawn physics ≤ 2 %; the \
     drift's detection and delay reported.",
    )
};

/// Issue 41's claim for the sensor monitor under attack on a sensor with its own noise,
/// declared before its one run: `ipiv eval --attack pgd` and `--attack pgd-pipeline`, each with
/// `--ipiv models/ipiv-noisy --methods vanilla,ipiv-estimate-auto --baseline-sigma 0.02 --hold
/// 10 --seeds 100 --seed-base 134000`.
pub const HELD_OUT_ATTACKS_ON_BASELINE: SeedRange = SeedRange {
    // its one run: PGD at 9b4e995, the pipeline attack right after (the binary rebuilt at
    // e717705 meanwhile, which changed only `ipiv calibrate --sensor`'s refusal order); passed:
    // vanilla ≤ 450 under PGD at ε 0.2 and 0.5 (317.5, 79.3), the monitor's ROC 0.999, 1.000;
    // under the pipeline attack at ε 0.1, 0.2, 0.5 (414.1, 215.6, 64.3), the monitor's ROC
    // 0.996, 0.999, 1.000 (issue 41's note and docs/LIMITS.md have the tables)
    run: Some("9b4e995"),
    ..episode(
        "held-out-attacks-on-baseline",
        134_000,
        134_100,
        Use::HeldOut,
        "PGD and the pipeline attack on a sensor at σ₀ = 0.02, ε ∈ {0.02 … 0.5}; pass: the \
         sensor monitor's per-step ROC area ≥ 0.95 at every ε where the attack costs vanilla \
         ≥ 10 % of its return (its mean ≤ 450).",
    )
};

/// Issue 41's stealthy attack, declared before its one run (not run yet): `ipiv eval --attack
/// pgd-stealthy --ipiv models/ipiv-noisy --methods vanilla,sa-dqn,ipiv-estimate-auto
/// --baseline-sigma 0.02 --hold 10 --seeds 100 --seed-base 135000`.
pub const HELD_OUT_STEALTHY: SeedRange = SeedRange {
    // its one run at d70e189: the mark missed at ε 0.02 and 0.1 (the main job 498.8 and 496.1
    // against SA-DQN's 500.0 and 496.4, within each other's intervals), met at 0.05, 0.2, 0.5
    // (500.0, 486.1, 491.6 against 498.5, 468.0, 343.1); the monitor's ROC 0.589 … 0.993, and it
    // flags 1.8–41.6 % of the attack's steps (issue 41's note and docs/LIMITS.md)
    run: Some("d70e189"),
    ..episode(
    "held-out-stealthy",
    135_000,
    135_100,
    Use::HeldOut,
    "the stealthy attack (the pipeline attack kept under the whole sensor monitor) on a sensor \
     at σ₀ = 0.02, ε ∈ {0.02 … 0.5}; pass: the main job's mean return ≥ SA-DQN's at every ε; \
     reported: what staying hidden costs (its returns against the pipeline attack's) and the \
     share of its attacked steps the monitor flags.",
    )
};

/// Every episode range, in the order `ipiv seeds` prints them.
pub const EPISODE_RANGES: [SeedRange; 30] = [
    REPORTING,
    SELECTION,
    FILTER_TUNING,
    SCENARIO_CHECKS_A,
    SCENARIO_CHECKS_B,
    UNIT_TEST_CHECKS,
    HELD_OUT_WARMUP_0,
    HELD_OUT_POLE_LENGTH,
    HELD_OUT_DRAWN_PHYSICS,
    HELD_OUT_SENSORS,
    HELD_OUT_QUANTIZED,
    HELD_OUT_SENSOR_VERDICT,
    HELD_OUT_MAIN_JOB_AT_CLOSE,
    HELD_OUT_ATTACKS,
    HELD_OUT_INNOVATION_FLAG,
    ATTACK_SCALE,
    ATTACK_TUNING,
    ROBOT_TUNING,
    HELD_OUT_ROBOT,
    ROBOT_PUSH_TUNING,
    HELD_OUT_ROBOT_PUSH,
    SENSOR_MONITOR_TUNING,
    HELD_OUT_SENSOR_MONITOR,
    HELD_OUT_ATTACKS_ON_BASELINE,
    HELD_OUT_STEALTHY,
    PERIODIC_EVALUATION,
    CALIBRATION,
    DETECTION_CALIBRATION,
    IDENTIFICATION,
    SENSOR_CALIBRATION,
];

/// Where episode seeds `seeds` lie: each registered range they touch, and how many of them
/// lie in none.
pub fn locate(seeds: Range<u64>) -> (Vec<&'static SeedRange>, u64) {
    if seeds.is_empty() {
        return (Vec::new(), 0);
    }
    let touched: Vec<&SeedRange> = EPISODE_RANGES
        .iter()
        .filter(|r| r.start < seeds.end && seeds.start < r.end)
        .collect();
    let covered: u64 = touched
        .iter()
        .map(|r| seeds.end.min(r.end) - seeds.start.max(r.start))
        .sum();
    (
        touched,
        seeds
            .end
            .saturating_sub(seeds.start)
            .saturating_sub(covered),
    )
}

/// A line (or a few) saying which registered ranges episode seeds `seeds` lie in, for a
/// command's output: a figure is only as fresh as its range.
pub fn describe(seeds: Range<u64>) -> String {
    if seeds.is_empty() {
        return "No seeds".to_string();
    }
    let (touched, outside) = locate(seeds.clone());
    let mut s = format!("Seeds {}–{}", seeds.start, seeds.end - 1);
    match touched.as_slice() {
        [] => s.push_str(" lie in no registered range"),
        [r] if outside == 0 => {
            s.push_str(&format!(" lie in {r}"));
        }
        rs => {
            s.push_str(" touch:");
            for r in rs {
                s.push_str(&format!("\n  {r}"));
            }
            if outside > 0 {
                s.push_str(&format!("\n  and {outside} seeds in no registered range"));
            }
        }
    }
    if outside > 0 {
        s.push_str(" (declare a range in src/seed_register.rs before reporting from it)");
    }
    for r in touched.iter().filter(|r| r.use_ == Use::HeldOut) {
        match r.run {
            None => s.push_str(&format!(
                "\n`{}` is held out for one claim: this is its one run — record it (`run`) in \
                 src/seed_register.rs with what it showed",
                r.name
            )),
            Some(run) => s.push_str(&format!(
                "\n`{}` was run once already ({run}): its figures are no longer fresh",
                r.name
            )),
        }
    }
    s
}

/// The register as Markdown (`ipiv seeds`).
pub fn markdown() -> String {
    let mut s = String::from("| seeds | name | use | what |\n|---|---|---|---|\n");
    for r in EPISODE_RANGES.iter() {
        let use_ = match (r.use_, r.run) {
            (Use::HeldOut, Some(run)) => format!("held out, run once ({run})"),
            (Use::HeldOut, None) => "held out, not yet run".into(),
            (u, _) => u.name().into(),
        };
        s.push_str(&format!(
            "| {}–{} | `{}` | {use_} | {} |\n",
            r.start,
            r.end - 1,
            r.name,
            r.what
        ));
    }
    s.push_str(
        "\nTraining runs' master seeds:\n\n| seeds | name | use | what |\n|---|---|---|---|\n",
    );
    for r in TRAINING_RUNS.iter() {
        s.push_str(&format!(
            "| {}–{} | `{}` | {} | {} |\n",
            r.start,
            r.end - 1,
            r.name,
            r.use_.name(),
            r.what
        ));
    }
    s
}

/// Words that call a result fresh; a sentence with one must not name a looked-at range.
pub const FRESH_WORDS: [&str; 7] = [
    "fresh",
    "unseen",
    "no choice saw",
    "nobody had used",
    "never looked at",
    "held-out",
    "held out",
];

/// The seeds a piece of prose names: the numbers after the word "seed"/"seeds" (a list of
/// them, or ranges `a–b`, `a..b`), and both ends of every range `a–b` anywhere in it. `_` and
/// a thin space may separate thousands; a plain space, a comma or a line break ends a number.
pub fn named_seeds(text: &str) -> Vec<u64> {
    let lower = text.to_lowercase();
    let mut out = Vec::new();
    let mut rest = lower.as_str();
    while let Some(i) = rest.find("seed") {
        rest = &rest[i + 4..];
        let after = rest.trim_start_matches('s');
        // the numbers right after: "seeds 9000–9199", "seed 9", "seeds 30000–30199 and 70000"
        let mut t = after;
        loop {
            t = t.trim_start_matches([' ', '(', '`', ':', '=', '\n', '/', '*', '#', '>']);
            let (n, used) = number(t);
            let Some(n) = n else { break };
            out.push(n);
            t = &t[used..];
            let next = t.trim_start_matches([' ']);
            if let Some(r) = next
                .strip_prefix('–')
                .or_else(|| next.strip_prefix('-'))
                .or_else(|| next.strip_prefix("..="))
                .or_else(|| next.strip_prefix(".."))
                .or_else(|| next.strip_prefix("and "))
                .or_else(|| next.strip_prefix(", "))
            {
                t = r;
            } else {
                break;
            }
        }
    }
    // every range a–b (en dash) anywhere: "on 30000–30199 (fresh)"
    let mut t = lower.as_str();
    while let Some(i) = t.find('–') {
        let before = &t[..i];
        let digits_before: String = before
            .chars()
            .rev()
            .take_while(|c| c.is_ascii_digit() || *c == '_')
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect();
        let after = &t[i + '–'.len_utf8()..];
        let (b, _) = number(after);
        if let (Ok(a), Some(b)) = (digits_before.replace('_', "").parse::<u64>(), b) {
            out.push(a);
            out.push(b);
        }
        t = after;
    }
    out.sort_unstable();
    out.dedup();
    out
}

/// A number at the start of `t` and the bytes it took.
fn number(t: &str) -> (Option<u64>, usize) {
    let mut digits = String::new();
    let mut used = 0;
    let mut chars = t.char_indices().peekable();
    while let Some(&(i, c)) = chars.peek() {
        if c.is_ascii_digit() {
            digits.push(c);
            used = i + c.len_utf8();
        } else if matches!(c, '_' | '\u{2009}' | '\u{202f}')
            && !digits.is_empty()
            && t[i + c.len_utf8()..]
                .chars()
                .take(3)
                .filter(char::is_ascii_digit)
                .count()
                == 3
        {
            // a thousands separator: three digits follow
        } else {
            break;
        }
        chars.next();
    }
    (digits.parse().ok(), used)
}

/// Words that make a claim of freshness; such a claim must name the held-out range it is on.
const CLAIM_WORDS: [&str; 4] = ["fresh", "unseen", "no choice saw", "nobody had used"];

/// The sentences of `text` that call seeds fresh wrongly: (the sentence, why). A sentence that
/// calls seeds fresh (a word of [`FRESH_WORDS`] and the word "seed") must name a range, and
/// every seed it names must lie in a held-out range not yet run.
pub fn stale_fresh_claims(text: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let sentences = text
        .split("\n\n")
        .flat_map(|paragraph| paragraph.split(". "))
        .flat_map(|s| s.split("; "));
    for sentence in sentences {
        let lower = sentence.to_lowercase();
        if !FRESH_WORDS.iter().any(|w| lower.contains(w)) || !lower.contains("seed") {
            continue;
        }
        let named = named_seeds(sentence);
        if named.is_empty() {
            if CLAIM_WORDS.iter().any(|w| lower.contains(w)) {
                out.push((
                    sentence.trim().to_string(),
                    "calls seeds fresh without naming their held-out range".to_string(),
                ));
            }
            continue;
        }
        for &seed in &named {
            let why = match EPISODE_RANGES.iter().find(|r| r.contains(seed)) {
                Some(r) if r.looked_at() => format!(
                    "names `{}` ({}–{}), which has been looked at",
                    r.name,
                    r.start,
                    r.end - 1
                ),
                Some(_) => continue,
                None => format!(
                    "names seed {seed}, which lies in no registered range (declare it first)"
                ),
            };
            out.push((sentence.trim().to_string(), why));
            break;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episode_ranges_are_non_empty_and_disjoint() {
        for (i, a) in EPISODE_RANGES.iter().enumerate() {
            assert!(!a.is_empty(), "{a}");
            assert_eq!(a.space, Space::Episode, "{a}");
            for b in &EPISODE_RANGES[i + 1..] {
                assert!(
                    a.end <= b.start || b.end <= a.start,
                    "{} and {} overlap",
                    a.name,
                    b.name
                );
            }
        }
        let mut names: Vec<&str> = EPISODE_RANGES.iter().map(|r| r.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), EPISODE_RANGES.len(), "a name is used twice");
    }

    #[test]
    fn a_held_out_range_is_unlooked_at_until_its_run() {
        assert!(!HELD_OUT_INNOVATION_FLAG.looked_at());
        assert!(HELD_OUT_ATTACKS.looked_at(), "run once, for issue 29");
        assert!(HELD_OUT_WARMUP_0.looked_at(), "run once, for issue 27");
        let run = SeedRange {
            run: Some("abc1234"),
            ..HELD_OUT_INNOVATION_FLAG
        };
        assert!(run.looked_at());
        assert!(REPORTING.looked_at() && FILTER_TUNING.looked_at());
    }

    #[test]
    fn it_locates_seeds_and_names_what_is_unregistered() {
        assert_eq!(locate(0..100), (vec![&EPISODE_RANGES[0]], 0));
        let (touched, outside) = locate(9000..9200);
        assert_eq!(touched, vec![&FILTER_TUNING]);
        assert_eq!(outside, 0);
        let (touched, outside) = locate(50..250);
        assert_eq!(touched, vec![&REPORTING]);
        assert_eq!(outside, 150);
        assert!(describe(50..250).contains("declare a range"));
        assert!(describe(0..100).contains("`reporting`"));
        assert!(describe(40_000..40_100).contains("no registered range"));
        assert!(describe(113_000..113_100).contains("its one run"));
        assert_eq!(describe(5..5), "No seeds");
        #[allow(clippy::reversed_empty_ranges)]
        let inverted = 9..3;
        assert_eq!(locate(inverted).1, 0);
    }

    #[test]
    fn it_reads_the_seeds_prose_names() {
        assert_eq!(named_seeds("on seeds 9000–9199, and"), vec![9000, 9199]);
        assert_eq!(named_seeds("seed 9 of the range"), vec![9]);
        assert_eq!(
            named_seeds("seeds 30000–30199 and 70000–70199 (200)"),
            vec![30000, 30199, 70000, 70199]
        );
        assert_eq!(named_seeds("seeds from 1 000 000"), Vec::<u64>::new());
        assert_eq!(
            named_seeds("seeds: 1\u{2009}000\u{2009}000 on"),
            vec![1_000_000]
        );
        // a plain space ends a number: a count after a range is not part of it
        assert_eq!(named_seeds("seeds 0–99 100 episodes"), vec![0, 99]);
        // a range anywhere, and seeds named across a line break of a doc comment
        assert_eq!(
            named_seeds("on fresh seeds (200): 30000–30199"),
            vec![200, 30000, 30199]
        );
        assert_eq!(named_seeds("the seeds\n/// 9000–9099"), vec![9000, 9099]);
        assert_eq!(
            named_seeds("seeds 2_000_000..2_000_100"),
            vec![2_000_000, 2_000_100]
        );
        assert_eq!(named_seeds("σ = 0.1 at 500 steps"), Vec::<u64>::new());
    }

    #[test]
    fn a_fresh_claim_on_a_looked_at_range_is_found_and_one_on_a_held_out_range_is_not() {
        let stale = "On seeds no choice saw the pair holds: 500 on seeds 9000–9199. Next.";
        let found = stale_fresh_claims(stale);
        assert_eq!(found.len(), 1, "{found:?}");
        assert!(found[0].1.contains("`filter-tuning`"), "{found:?}");
        // a fresh claim that names no range at all
        assert_eq!(
            stale_fresh_claims("Measured on 100 fresh seeds per σ.").len(),
            1
        );
        assert!(stale_fresh_claims("From a fresh clone it builds.").is_empty());
        assert_eq!(
            stale_fresh_claims("On fresh seeds 30000–30199 (200): +92.5").len(),
            1
        );
        assert!(stale_fresh_claims("On fresh seeds 113000–113099 it holds.").is_empty());
        // a held-out range once run is looked at
        assert_eq!(
            stale_fresh_claims("On fresh seeds 100000–100099 it holds.").len(),
            1
        );
        // unregistered seeds are no held-out range; a count before the range hides nothing
        assert_eq!(
            stale_fresh_claims("On fresh seeds 40000–40099 it holds.").len(),
            1
        );
        assert_eq!(
            stale_fresh_claims("On fresh seeds (200): 30000–30199.").len(),
            1
        );
        assert_eq!(
            stale_fresh_claims("Held out seeds 9000–9099 say so.").len(),
            1
        );
        assert!(stale_fresh_claims("On tuning seeds 9000–9199 it holds.").is_empty());
        assert!(
            stale_fresh_claims("It is fresh. Seeds 0–99 report; seeds 9000–9099 tune.").is_empty()
        );
    }
}
