//! The sensor monitor's evidence ([`crate::agent::sensor_monitor`]) on a sensor with its own
//! noise σ₀ from power-on: its thresholds calibrated on episodes of that sensor at its normal,
//! then, per σ the noise rises to and per scenario on top of σ₀, each part scored alone and
//! the combination (and the combination or the "degraded since power-on" verdict) against
//! the steps' ground truth (worse than σ₀), beside chance — the main job's controller deciding,
//! as `ipiv run` does. Also the plant flag's share of the corrupted steps (a sensor fault it
//! should leave alone) and of the clean steps.

use std::fmt::Write as _;
use std::ops::Range;

use crate::agent::selection::Mode;
use crate::agent::sensor_monitor::{SensorReading, SensorThresholds};
use crate::agent::{Checkpoint, PiController};
use crate::env::fault::Fault;
use crate::env::noise::{NoiseKind, NoiseModel, DEFAULT_WARMUP};
use crate::error::{Error, Result};
use crate::experiments::eval::{trace_episode_in, Conditions, TracedStep};
use crate::experiments::scenarios::{Scenario, SCENARIOS};
use crate::report::chance::{pct, scored, Scored, SIGMAS};

/// The detectors a row scores, in its order.
pub const DETECTORS: [&str; 6] = [
    "intervals alone",
    "innovation alone",
    "CUSUM alone",
    "innovation and CUSUM (no intervals)",
    "combination (the flag)",
    "flag or degraded",
];

/// One row of the evidence: what ran, each detector's score, and the plant flag's shares of
/// the corrupted and of the clean steps.
pub struct Row {
    pub label: String,
    pub scores: Vec<Scored>,
    /// The plant flag's share of the corrupted steps (raised, not left to the sensor) and of
    /// the clean steps (the same two).
    pub plant: [f64; 4],
}

/// The main job's controller (`ipiv-estimate-auto`, its calibrated rule, hold 10, the
/// told-nothing learned filter and the companion) with a sensor monitor at `thresholds`.
fn main_job(agent: &Checkpoint, thresholds: SensorThresholds) -> Result<PiController> {
    let selection = crate::experiments::scenarios::main_job_selection(agent)?;
    Ok(PiController::new(
        agent.policy(),
        None,
        selection.with_mode(Mode::Estimate),
        Some(crate::control::KalmanFilter::adaptive(
            crate::control::Model::Learned,
        )),
    )?
    .with_estimate_net(agent.estimate_policy())
    .with_sensor_monitor(thresholds))
}

/// The traced episodes of `seeds` under `conditions`, on both cores.
fn traces(
    controller: &PiController,
    conditions: &Conditions,
    seeds: Range<u64>,
) -> Result<Vec<Vec<TracedStep>>> {
    let seeds: Vec<u64> = seeds.collect();
    let half = seeds.len().div_ceil(2).max(1);
    std::thread::scope(|scope| {
        let jobs: Vec<_> = seeds
            .chunks(half)
            .map(|chunk| {
                let mut c = controller.clone();
                scope.spawn(move || {
                    chunk
                        .iter()
                        .map(|&seed| trace_episode_in(&mut c, conditions, seed))
                        .collect::<Result<Vec<_>>>()
                })
            })
            .collect();
        let mut out = Vec::new();
        for j in jobs {
            out.extend(
                j.join()
                    .map_err(|_| Error::invalid("trace", "a thread panicked"))??,
            );
        }
        Ok(out)
    })
}

/// A sensor at σ₀ and nothing else, after the thesis's warm-up.
fn at_normal(baseline: f64) -> Result<NoiseModel> {
    NoiseModel::new(NoiseKind::Uniform, 0.0, DEFAULT_WARMUP)?.with_baseline(baseline)
}

/// Thresholds at `budget` from `seeds` episodes of the main job (Gymnasium's plant) on a
/// sensor at each of σ₀ = `lo`, its middle to `hi`, and `hi`: the most cautious of the three
/// calibrations ([`SensorThresholds::most_cautious`]), so the budget holds across the range.
pub fn calibrate(
    agent: &Checkpoint,
    [lo, hi]: [f64; 2],
    budget: f64,
    seeds: Range<u64>,
) -> Result<SensorThresholds> {
    if lo > hi {
        return Err(Error::invalid(
            "baseline range",
            format!("{lo}…{hi} (the low end first)"),
        ));
    }
    let c = main_job(agent, SensorThresholds::never())?;
    let each = [lo, 0.5 * (lo + hi), hi]
        .iter()
        .map(|&b| {
            let episodes: Vec<Vec<SensorReading>> =
                traces(&c, &Conditions::from(at_normal(b)?), seeds.clone())?
                    .iter()
                    .map(|e| e.iter().filter_map(|t| t.decision.sensor).collect())
                    .collect();
            SensorThresholds::calibrate(&episodes, budget)
        })
        .collect::<Result<Vec<_>>>()?;
    let most = SensorThresholds::most_cautious(&each).expect("three calibrations");
    Ok(SensorThresholds {
        baselines: [lo, hi],
        ..most
    })
}

/// Step `t` as detector `k` of [`DETECTORS`] sees it: its score (fired, and the statistic the
/// ROC sweeps: a part's own, the combination's largest statistic over its threshold; an
/// unusable reading scores +∞ for every detector, as it flags whatever the statistics say).
fn as_detector(t: &TracedStep, k: usize) -> TracedStep {
    let mut out = *t;
    let Some(s) = t.decision.sensor else {
        out.decision.statistic = f64::NEG_INFINITY;
        out.decision.fired = false;
        return out;
    };
    let (st, fi) = (s.statistics.each(), s.fired.each());
    let (statistic, fired) = match k {
        0..=2 => (st[(k + 2) % 3], fi[(k + 2) % 3]),
        3 => (s.largest_ratio(2), fi[0] || fi[1]),
        _ => (s.largest_ratio(3), s.flagged),
    };
    // what flags whatever the statistics say: an unusable reading, and (the last detector)
    // the latched verdict
    let forced = s.unusable || (k == 5 && s.degraded);
    out.decision.statistic = statistic;
    out.decision.fired = fired || forced;
    out.invalid_input = forced;
    out
}

/// The plant flag's shares of the corrupted steps and of the clean ones: as raised, and not
/// left to the sensor.
fn plant_shares(episodes: &[Vec<TracedStep>], clean: &[Vec<TracedStep>]) -> [f64; 4] {
    let mut n = [0u64; 6]; // corrupted: steps, raised, kept; clean: the same
    for e in episodes.iter().chain(clean) {
        for t in e {
            let raised = t.decision.plant.is_some_and(|b| b.departs());
            let left = t.decision.sensor.is_some_and(|s| s.plant_left_to_sensor);
            let k = if t.corrupted { 0 } else { 3 };
            n[k] += 1;
            n[k + 1] += u64::from(raised);
            n[k + 2] += u64::from(raised && !left);
        }
    }
    let share = crate::stats::share;
    [
        share(n[1], n[0]),
        share(n[2], n[0]),
        share(n[4], n[3]),
        share(n[5], n[3]),
    ]
}

fn row(label: String, episodes: &[Vec<TracedStep>], clean: &[Vec<TracedStep>], rate: f64) -> Row {
    let scores = (0..DETECTORS.len())
        .map(|k| {
            let e: Vec<Vec<TracedStep>> = episodes
                .iter()
                .map(|ep| ep.iter().map(|t| as_detector(t, k)).collect())
                .collect();
            let c: Vec<TracedStep> = clean.iter().flatten().map(|t| as_detector(t, k)).collect();
            scored(&e, &c, rate)
        })
        .collect();
    Row {
        label,
        scores,
        plant: plant_shares(episodes, clean),
    }
}

/// The evidence on `seeds`: per σ (risen from σ₀ at the warm-up's end) and per scenario (its
/// noise, fault and plant on top of σ₀), with the clean episodes (σ₀ alone) under each plant
/// among the negatives.
pub fn evidence(
    agent: &Checkpoint,
    thresholds: SensorThresholds,
    baseline: f64,
    seeds: Range<u64>,
    progress: &mut dyn FnMut(&str),
) -> Result<Vec<Row>> {
    let c = main_job(agent, thresholds)?;
    let rate = thresholds.budget;
    let mut clean_under: Vec<(crate::env::Plant, Vec<Vec<TracedStep>>)> = Vec::new();
    let mut clean_for = |physics: crate::env::Plant| -> Result<Vec<Vec<TracedStep>>> {
        if let Some((_, steps)) = clean_under.iter().find(|(p, _)| *p == physics) {
            return Ok(steps.clone());
        }
        let cond = Conditions {
            noise: at_normal(baseline)?,
            fault: Fault::none(),
            physics,
        };
        let steps = traces(&c, &cond, seeds.clone())?;
        clean_under.push((physics, steps.clone()));
        Ok(steps)
    };
    let mut rows = Vec::new();
    for sigma in SIGMAS {
        progress(&format!("σ {sigma}"));
        let noise =
            NoiseModel::new(NoiseKind::Uniform, sigma, DEFAULT_WARMUP)?.with_baseline(baseline)?;
        let e = traces(&c, &Conditions::from(noise), seeds.clone())?;
        let clean = clean_for(crate::env::Plant::default())?;
        rows.push(row(format!("σ {baseline} → {sigma}"), &e, &clean, rate));
    }
    for sc in SCENARIOS {
        progress(sc.name);
        let cond = on_baseline(&sc, baseline)?;
        let e = traces(&c, &cond, seeds.clone())?;
        let clean = clean_for(cond.physics)?;
        rows.push(row(sc.name.to_string(), &e, &clean, rate));
    }
    Ok(rows)
}

/// A scenario's conditions on a sensor whose own noise is σ₀.
fn on_baseline(sc: &Scenario, baseline: f64) -> Result<Conditions> {
    let c = sc.conditions()?;
    Ok(Conditions {
        noise: c.noise.with_baseline(baseline)?,
        ..c
    })
}

/// The thresholds in one line.
pub fn thresholds_line(thresholds: &SensorThresholds) -> String {
    let t = thresholds.thresholds;
    format!(
        "thresholds at a false-alarm budget of {} (each part at 1 − budget/3), calibrated at σ₀ = {} … {} on {} episodes each: innovation {:.2}, CUSUM {:.2}, intervals {:.3}; the verdict's latch {:.2}; the CUSUMs' scales (mean up, down, spread) {}",
        pct(thresholds.budget),
        thresholds.baselines[0],
        thresholds.baselines[1],
        thresholds.episodes,
        t.innovation,
        t.cusum,
        t.intervals,
        thresholds.latch,
        ["x", "ẋ", "θ", "θ̇"]
            .iter()
            .zip(thresholds.cusum_scale)
            .map(|(d, c)| format!("{d} {:.1}/{:.1}/{:.1}", c[0], c[1], c[2]))
            .collect::<Vec<_>>()
            .join(", ")
    )
}

/// The whole of `ipiv eval --sensor-evidence`'s output (docs/SENSOR.md is one): what ran, on
/// which seeds, the thresholds, then one table per row.
pub fn document(
    agent: &Checkpoint,
    thresholds: &SensorThresholds,
    whose: &str,
    baseline: f64,
    seeds: Range<u64>,
    rows: &[Row],
) -> String {
    format!(
        "# The sensor monitor's evidence\n\n\
         Generated by `ipiv eval --sensor-evidence --baseline-sigma {baseline} --seeds {} --seed-base {}` \
         (`tests/docs.rs` regenerates it and compares). The main job (ipiv {}, mode estimate told \
         nothing, hold 10) decides; its sensor has its own uniform noise σ₀ = {baseline} from \
         power-on, and each σ row or scenario comes on top of it (from the end of the 50-step \
         warm-up). Ground truth: a step is corrupted when its reading is worse than σ₀ (noise \
         above it, a fault); the clean steps are the rest, with as many episodes of the sensor \
         at its normal under the row's plant. Per detector: the per-step ROC area of its \
         statistic, hits and false alarms at its threshold, the episodes detected and the \
         median delay after the onset, beside a detector firing at random at the budget's \
         rate. \"flag or degraded\" adds the latched verdict. The plant flag's shares are of \
         the corrupted and of the clean steps, as raised and as not left to the sensor \
         ([`src/agent/sensor_monitor.rs`](../src/agent/sensor_monitor.rs)).\n\n{}\n\n\
         Thresholds: {whose}.\n\n{}",
        seeds.end - seeds.start,
        seeds.start,
        agent.source.display(),
        crate::seed_register::describe(seeds.clone()),
        markdown(thresholds, rows)
    )
}

/// The evidence as Markdown: the thresholds, then one table per row.
pub fn markdown(thresholds: &SensorThresholds, rows: &[Row]) -> String {
    let mut s = format!("The monitor's {}.\n", thresholds_line(thresholds));
    let delay = |d: Option<f64>| d.map_or("–".into(), |d| format!("{d:.0}"));
    for r in rows {
        let _ = write!(
            s,
            "\n**{}** (plant flag on {} of the corrupted steps, {} not left to the sensor; on {} of the clean, {})\n\n\
             | detector | ROC area | hits | false alarms | episodes detected | median delay | chance: detected | chance: delay |\n\
             |---|---|---|---|---|---|---|---|\n",
            r.label,
            pct(r.plant[0]),
            pct(r.plant[1]),
            pct(r.plant[2]),
            pct(r.plant[3])
        );
        for (name, sc) in DETECTORS.iter().zip(&r.scores) {
            let _ = writeln!(
                s,
                "| {name} | {} | {} | {} | {} | {} | {} | {} |",
                sc.roc_area.map_or("–".into(), |a| format!("{a:.3}")),
                pct(sc.hits),
                pct(sc.false_alarms),
                pct(sc.detected),
                delay(sc.median_delay),
                pct(sc.chance_detected),
                delay(sc.chance_median_delay),
            );
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The default agent's thresholds in `models/ipiv-noisy/calibration.json` are what
    /// `ipiv calibrate --sensor` gives from its recorded range, budget and episodes.
    #[test]
    fn the_shipped_sensor_thresholds_are_what_calibration_gives() {
        let agent = crate::experiments::shipped::noise_aware().unwrap();
        let shipped = agent
            .calibration()
            .unwrap()
            .sensor
            .expect("shipped thresholds");
        shipped.validate().unwrap();
        let seeds = crate::seed_register::SENSOR_CALIBRATION.first(shipped.episodes);
        let again = calibrate(&agent, shipped.baselines, shipped.budget, seeds).unwrap();
        assert_eq!(again, shipped);
    }

    /// On the monitor's tuning seeds, at σ₀ = 0.02 with the shipped thresholds: the noise
    /// risen to 0.1 found at once, a θ bias found in every episode (by the flag or the
    /// verdict) and left to the sensor by the plant flag, and the budget kept on clean steps,
    /// those of a 30 % shorter pole too.
    #[test]
    fn on_its_tuning_seeds_the_monitor_finds_risen_noise_and_a_bias_within_its_budget() {
        let agent = crate::experiments::shipped::noise_aware().unwrap();
        let t = agent.calibration().unwrap().sensor.unwrap();
        let seeds = crate::seed_register::SENSOR_MONITOR_TUNING.first(20);
        let rows = evidence(&agent, t, 0.02, seeds, &mut |_| {}).unwrap();
        let find = |label: &str| rows.iter().find(|r| r.label.starts_with(label)).unwrap();
        let (flag, verdict) = (4, 5);
        let risen = &find("σ 0.02 → 0.1").scores[flag];
        assert!(risen.roc_area.unwrap() >= 0.95, "{:?}", risen.roc_area);
        assert!(risen.false_alarms <= 0.01, "{}", risen.false_alarms);
        assert!(risen.median_delay.unwrap() <= 3.0);
        let bias = find("bias");
        assert!(
            bias.scores[verdict].detected >= 0.99,
            "{}",
            bias.scores[verdict].detected
        );
        assert!(bias.scores[verdict].roc_area.unwrap() >= 0.9);
        assert!(
            bias.plant[1] <= 0.1,
            "plant flag kept on {} of the bias's steps",
            bias.plant[1]
        );
        assert!(
            bias.plant[0] > 0.5,
            "the plant flag rose on {} only: nothing was left",
            bias.plant[0]
        );
        let short = &find("pole −30").scores[flag];
        assert!(short.false_alarms <= 0.02, "{}", short.false_alarms);
    }
}
