//! The report's detection against chance: the default detector's statistic scored on every
//! decided step against the step's ground truth — hits on corrupted steps and false alarms on
//! clean ones at the calibrated threshold, the ROC curve and its area — per σ and per
//! scenario, beside a detector that fires at random at the calibrated rate (episodes
//! detected, median delay), and the two ROC figures.

use std::fmt::Write as _;
use std::ops::Range;
use std::path::Path;

use crate::agent::selection::{Mode, SelectionParts};
use crate::agent::{Checkpoint, PiController};
use crate::env::noise::{NoiseKind, NoiseModel, DEFAULT_WARMUP};
use crate::env::Params;
use crate::error::{Error, Result};
use crate::experiments::eval::{trace_episode_in, Conditions, TracedStep};
use crate::experiments::scenarios::{Scenario, SCENARIOS};

/// The σ rows (the thesis's noisy σ).
pub const SIGMAS: [f64; 5] = [0.1, 0.2, 0.3, 0.4, 0.5];

/// Points a figure's curve keeps at most.
const CURVE_POINTS: usize = 400;

/// The detector scored on one set of episodes.
#[derive(Debug, Clone, PartialEq)]
pub struct Scored {
    /// Clean decided steps, and the share the detector fired on (false alarms).
    pub clean_steps: u64,
    pub false_alarms: f64,
    /// Corrupted decided steps, and the share it fired on (hits).
    pub corrupted_steps: u64,
    pub hits: f64,
    /// The ROC curve's area, and the curve.
    pub roc_area: Option<f64>,
    pub roc: Vec<(f64, f64)>,
    /// Episodes with a corrupted decided step, the share the detector fired on a corrupted
    /// step of, and the median steps from the first corrupted observation to that firing.
    pub reached: u64,
    pub detected: f64,
    pub median_delay: Option<f64>,
    /// The same two for a detector firing at random with probability `rate` per step, on the
    /// same episodes (exact expectations, no draws).
    pub chance_detected: f64,
    pub chance_median_delay: Option<f64>,
}

/// A step's score: +∞ for an observation with a non-finite component (the policy flags it
/// whatever the statistic, at every threshold), else the detector's statistic, or −∞ where
/// that is not finite (a non-finite statistic never fires). So the curve passes through the
/// calibrated threshold's (false alarms, hits).
fn score(t: &TracedStep) -> f64 {
    let s = t.decision.statistic;
    if t.invalid_input {
        f64::INFINITY
    } else if s.is_finite() {
        s
    } else {
        f64::NEG_INFINITY
    }
}

/// Scores `episodes`, with `extra_clean` (more clean steps' decisions, e.g. the σ = 0
/// episodes) among the negatives; `rate` is the random detector's firing probability.
pub fn scored(episodes: &[Vec<TracedStep>], extra_clean: &[TracedStep], rate: f64) -> Scored {
    let (mut pos, mut neg) = (Vec::new(), Vec::new());
    let (mut hits, mut false_alarms) = (0u64, 0u64);
    for t in episodes.iter().flatten().chain(extra_clean) {
        if t.corrupted {
            pos.push(score(t));
            hits += u64::from(t.decision.fired);
        } else {
            neg.push(score(t));
            false_alarms += u64::from(t.decision.fired);
        }
    }
    let (mut reached, mut delays) = (0u64, Vec::new());
    // the random detector: each corrupted step since the onset, with the probability that it
    // is the first to fire (p (1 − p)^k for the episode's k-th corrupted step)
    let (mut events, mut chance_detected) = (Vec::new(), 0.0);
    let q = 1.0 - rate;
    for e in episodes {
        let corrupted: Vec<u32> = e
            .iter()
            .filter(|t| t.corrupted)
            .filter_map(|t| t.since_onset)
            .collect();
        if corrupted.is_empty() {
            continue;
        }
        reached += 1;
        delays.extend(
            e.iter()
                .find(|t| t.corrupted && t.decision.fired)
                .and_then(|t| t.since_onset)
                .map(f64::from),
        );
        for (k, &since) in corrupted.iter().enumerate() {
            events.push((since, rate * q.powi(k as i32)));
        }
        chance_detected += 1.0 - q.powi(corrupted.len() as i32);
    }
    events.sort_by_key(|e| e.0);
    let mut acc = 0.0;
    let chance_median_delay = (chance_detected > 0.0)
        .then(|| {
            events.iter().find_map(|&(since, p)| {
                acc += p;
                (acc >= 0.5 * chance_detected).then_some(f64::from(since))
            })
        })
        .flatten();
    let share = |n: u64, of: usize| crate::stats::share(n, of as u64);
    Scored {
        clean_steps: neg.len() as u64,
        false_alarms: share(false_alarms, neg.len()),
        corrupted_steps: pos.len() as u64,
        hits: share(hits, pos.len()),
        roc_area: crate::stats::roc_area(&pos, &neg),
        roc: crate::stats::roc(&pos, &neg),
        reached,
        detected: share(delays.len() as u64, reached as usize),
        median_delay: crate::stats::median(&delays),
        chance_detected: if reached == 0 {
            f64::NAN
        } else {
            chance_detected / reached as f64
        },
        chance_median_delay,
    }
}

/// What the section produced.
pub struct ChanceSection {
    pub markdown: String,
    pub figures: Vec<(String, String)>,
    /// The random detector's firing probability (the calibration's false-alarm rate).
    pub rate: f64,
    pub threshold: f64,
    pub by_sigma: Vec<(f64, Scored)>,
    pub by_scenario: Vec<(Scenario, Scored)>,
}

/// The traced episodes of the detector on `agent` (mode none) under `conditions`.
fn traces(
    controller: &mut PiController,
    conditions: &Conditions,
    seeds: Range<u64>,
) -> Result<Vec<Vec<TracedStep>>> {
    seeds
        .map(|seed| trace_episode_in(controller, conditions, seed))
        .collect()
}

/// A share as a percentage with one decimal (– where there is none).
pub(crate) fn pct(x: f64) -> String {
    if x.is_nan() {
        "–".into()
    } else {
        format!("{:.1} %", 100.0 * x)
    }
}

fn row(label: &str, s: &Scored) -> String {
    let delay = |d: Option<f64>| d.map_or("–".into(), |d| format!("{d:.0}"));
    format!(
        "| {label} | {} ({}) | {} ({}) | {} | {} | {} | {} | {} |\n",
        pct(s.false_alarms),
        s.clean_steps,
        pct(s.hits),
        s.corrupted_steps,
        s.roc_area.map_or("–".into(), |a| format!("{a:.3}")),
        pct(s.detected),
        pct(s.chance_detected),
        delay(s.median_delay),
        delay(s.chance_median_delay),
    )
}

const HEADER: &str = " | clean steps flagged (of) | corrupted steps flagged (of) | ROC area | episodes \
                      detected | by chance | median delay (steps) | by chance |\n|---|---|---|---|---|---|---|---|\n";

/// A curve thinned to at most [`CURVE_POINTS`] points (the last kept).
fn thinned(c: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let k = c.len().div_ceil(CURVE_POINTS).max(1);
    let mut out: Vec<(f64, f64)> = c.iter().step_by(k).copied().collect();
    if let Some(&last) = c.last() {
        if out.last() != Some(&last) {
            out.push(last);
        }
    }
    out
}

/// Draws ROC curves `series` into `dir/name`; returns the figure's (path, caption), the
/// caption's middle `what` ("per σ, … (seeds a–b").
fn roc_figure(
    dir: &Path,
    prefix: &str,
    name: &str,
    title: &str,
    series: &[(String, Vec<(f64, f64)>)],
    what: &str,
) -> Result<(String, String)> {
    crate::plot::lines(
        &dir.join(name),
        title,
        (
            "clean steps flagged (false-positive rate)",
            "corrupted steps flagged (true-positive rate)",
        ),
        series,
        &[],
        crate::plot::Legend::LowerRight,
    )?;
    Ok((
        format!("{prefix}/{name}"),
        format!("ROC of the default detector's statistic {what}; the diagonal is chance)"),
    ))
}

/// The detector alone: `agent`'s IPIV network acting on the raw reading (mode none), its
/// calibrated rule and threshold watching.
fn detector_alone(agent: &Checkpoint) -> Result<PiController> {
    let setting = agent.setting(None)?;
    PiController::new(
        agent.policy(),
        None,
        SelectionParts {
            statistic: setting.statistic,
            ..SelectionParts::thesis(Mode::None, setting.ais)
        }
        .build()?,
        None,
    )
}

/// The detector's statistic on every step, scored per σ and per scenario against the clean
/// steps (under each scenario's plant too).
type ScoredRuns = (Vec<(f64, Scored)>, Vec<(Scenario, Scored)>);

fn scored_runs(agent: &Checkpoint, seeds: &Range<u64>, rate: f64) -> Result<ScoredRuns> {
    let mut controller = detector_alone(agent)?;
    let uniform = |sigma: f64| -> Result<Conditions> {
        Ok(Conditions::from(NoiseModel::new(
            NoiseKind::Uniform,
            sigma,
            DEFAULT_WARMUP,
        )?))
    };
    let clean: Vec<TracedStep> = traces(&mut controller, &uniform(0.0)?, seeds.clone())?
        .into_iter()
        .flatten()
        .collect();
    let mut by_sigma = Vec::new();
    for sigma in SIGMAS {
        let e = traces(&mut controller, &uniform(sigma)?, seeds.clone())?;
        by_sigma.push((sigma, scored(&e, &clean, rate)));
    }
    let mut by_scenario = Vec::new();
    // the clean episodes under each plant: the negatives beside every scenario's own clean steps
    let mut clean_under: Vec<(crate::env::Plant, Vec<TracedStep>)> =
        vec![(Params::GYMNASIUM.into(), clean)];
    for sc in SCENARIOS {
        let physics = sc.plant()?;
        if !clean_under.iter().any(|(p, _)| *p == physics) {
            let c = Conditions {
                physics,
                ..uniform(0.0)?
            };
            let steps = traces(&mut controller, &c, seeds.clone())?;
            clean_under.push((physics, steps.into_iter().flatten().collect()));
        }
        let e = traces(&mut controller, &sc.conditions()?, seeds.clone())?;
        let extra = (clean_under.iter().find(|(p, _)| *p == physics))
            .map_or(&[][..], |(_, steps)| steps.as_slice());
        by_scenario.push((sc, scored(&e, extra, rate)));
    }
    Ok((by_sigma, by_scenario))
}

/// The section's text: what is measured, then the tables per σ and per scenario.
fn markdown(
    setting: &crate::agent::calibration::RuleSetting,
    rate: f64,
    seeds: &Range<u64>,
    (by_sigma, by_scenario): &ScoredRuns,
) -> String {
    let mut s = String::from("\n### Detection against chance\n\n");
    let _ = write!(
        s,
        "The detector alone: its statistic (`{}`) on every decided step of the default agent's \
         IPIV network acting on the raw reading (mode `none`, so the flags change no action and \
         one rollout scores every threshold), against the step's ground truth — was the \
         observation corrupted, by noise or a fault? At the calibrated threshold {:.3}: the \
         share of clean steps it flags (false alarms) and of corrupted steps (hits). Over every \
         threshold: the area under the ROC curve, the probability that a corrupted step \
         outscores a clean one (0.5 is chance, 1 a perfect separation). Beside them, a detector \
         that fires at random on each step with the calibration's false-alarm rate p = {}: its \
         hit rate is p and its ROC area 0.5 by construction; on the same episodes it detects an \
         episode with n corrupted steps with probability 1 − (1 − p)ⁿ, and its median delay is \
         the (lower) median of its delay distribution pooled over the episodes it detects, \
         computed from the same episodes without draws (the detector's own median delay is the \
         median over its detected episodes). Delay: steps from the first corrupted observation \
         to the first firing on a corrupted step. A step whose observation has a non-finite \
         component is flagged whatever the statistic (it counts as above every threshold). No \
         hold here: the main job holds a flag 10 steps, which flags more clean steps \
         (\"Returns with the calibrated detector\"). Seeds {}–{}.\n\n",
        setting.statistic,
        setting.ais,
        pct(rate),
        seeds.start,
        seeds.end - 1
    );
    s += "Per σ (uniform noise after the 50 clean steps of the warm-up; clean steps: the σ = 0 \
          episodes and the warm-up):\n\n| σ";
    s += HEADER;
    for (sigma, r) in by_sigma {
        s += &row(&crate::error::shown(*sigma), r);
    }
    s += "\nPer scenario (\"Scenarios\" below; clean steps: those whose observation was the true \
          state — the warm-up, between bursts and fault periods, and the σ = 0 episodes under the \
          scenario's plant):\n\n| scenario";
    s += HEADER;
    for (sc, r) in by_scenario {
        s += &row(sc.name, r);
    }
    s
}

/// The ROC figures per σ and per scenario.
fn figures(
    dir: &Path,
    prefix: &str,
    seeds: &Range<u64>,
    (by_sigma, by_scenario): &ScoredRuns,
) -> Result<Vec<(String, String)>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let chance = ("chance".to_string(), vec![(0.0, 0.0), (1.0, 1.0)]);
    let mut figures = Vec::new();
    let sigma_series: Vec<(String, Vec<(f64, f64)>)> = by_sigma
        .iter()
        .map(|(sigma, r)| {
            (
                format!(
                    "σ = {} (area {:.3})",
                    crate::error::shown(*sigma),
                    r.roc_area.unwrap_or(f64::NAN)
                ),
                thinned(&r.roc),
            )
        })
        .chain(std::iter::once(chance.clone()))
        .collect();
    figures.push(roc_figure(
        dir,
        prefix,
        "roc_sigma.png",
        "The detector's ROC per σ (default agent, mode none)",
        &sigma_series,
        &format!(
            "per σ, clean steps against noisy ones (seeds {}–{}",
            seeds.start,
            seeds.end - 1
        ),
    )?);
    let scenario_series: Vec<(String, Vec<(f64, f64)>)> = by_scenario
        .iter()
        .filter(|(_, r)| !r.roc.is_empty())
        .map(|(sc, r)| {
            (
                format!("{} ({:.3})", sc.name, r.roc_area.unwrap_or(f64::NAN)),
                thinned(&r.roc),
            )
        })
        .chain(std::iter::once(chance))
        .collect();
    figures.push(roc_figure(
        dir,
        prefix,
        "roc_scenarios.png",
        "The detector's ROC per scenario (default agent, mode none)",
        &scenario_series,
        &format!(
            "per scenario, clean steps against corrupted ones (seeds {}–{}",
            seeds.start,
            seeds.end - 1
        ),
    )?);
    Ok(figures)
}

/// Runs the section on the default agent over episode seeds `seeds`; figures go to `dir`,
/// named `prefix/…`.
pub fn run(
    agent: &Checkpoint,
    seeds: Range<u64>,
    dir: &Path,
    prefix: &str,
) -> Result<ChanceSection> {
    let setting = agent.setting(None)?;
    let rate = setting.false_alarm_rate;
    if !(rate > 0.0 && rate < 1.0) {
        return Err(Error::invalid(
            "calibration",
            format!("the default rule has no false-alarm rate to compare with ({rate})"),
        ));
    }
    let runs = scored_runs(agent, &seeds, rate)?;
    let markdown = markdown(&setting, rate, &seeds, &runs);
    let figures = figures(dir, prefix, &seeds, &runs)?;
    let (by_sigma, by_scenario) = runs;
    Ok(ChanceSection {
        markdown,
        figures,
        rate,
        threshold: setting.ais,
        by_sigma,
        by_scenario,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::selection::Decision;

    fn step(step: u32, statistic: f64, fired: bool, corrupted: bool, onset: u32) -> TracedStep {
        let decision = Decision {
            action: 0,
            q: [0.0; 2],
            lower: [0.0; 2],
            upper: [0.0; 2],
            width: [0.0; 2],
            ais: 1.0,
            detector: crate::agent::detector::Statistic::Motion,
            statistic,
            fired,
            flagged: fired,
            consecutive: 0,
            mode: Mode::None,
            used: crate::agent::selection::Used::Ipiv,
            estimate: None,
            estimator_reset: false,
            skipped: 0,
            noise_std: None,
            innovation: None,
            plant: None,
            residual: None,
            sensor: None,
        };
        TracedStep {
            step,
            decision,
            observed: [0.0; 4],
            corrupted,
            since_onset: (step >= onset).then(|| step - onset),
            invalid_input: false,
        }
    }

    /// An episode: `clean` clean steps, then corrupted ones firing at the given offsets.
    fn episode(clean: u32, corrupted: u32, fires_at: &[u32]) -> Vec<TracedStep> {
        (0..clean + corrupted)
            .map(|t| {
                let c = t >= clean;
                let fired = c && fires_at.contains(&(t - clean));
                step(t, if fired { 2.0 } else { 0.5 }, fired, c, clean)
            })
            .collect()
    }

    #[test]
    fn a_random_detector_detects_one_minus_q_to_the_n_and_its_median_delay_is_geometric() {
        // one long corrupted stretch: the first firing at delay d has P(D ≤ d) = 1 − 0.99^(d+1)
        // (conditioning on one within 10 000 steps changes nothing visible), which reaches ½ at
        // d + 1 ≥ ln 2 / −ln 0.99 ≈ 68.97: d = 68
        let e = vec![episode(50, 10_000, &[])];
        let s = scored(&e, &[], 0.01);
        assert!((s.chance_detected - (1.0 - 0.99f64.powi(10_000))).abs() < 1e-12);
        assert_eq!(s.chance_median_delay, Some(68.0));
        assert_eq!(s.detected, 0.0);
        assert_eq!(s.median_delay, None);
        // short episodes are seldom detected by chance
        let short = vec![episode(50, 10, &[]); 3];
        let s = scored(&short, &[], 0.01);
        assert!((s.chance_detected - (1.0 - 0.99f64.powi(10))).abs() < 1e-12);
    }

    #[test]
    fn hits_false_alarms_delay_and_area_follow_the_firings() {
        let e = vec![episode(50, 100, &[4, 5]), episode(50, 100, &[0])];
        let s = scored(&e, &[], 0.01);
        assert_eq!((s.clean_steps, s.corrupted_steps), (100, 200));
        assert_eq!(s.false_alarms, 0.0);
        assert!((s.hits - 3.0 / 200.0).abs() < 1e-12);
        assert_eq!(s.reached, 2);
        assert_eq!(s.detected, 1.0);
        assert_eq!(s.median_delay, Some(2.0)); // delays 4 and 0
                                               // 3 of 200 corrupted steps outscore every clean one, the rest tie with them
        let area = s.roc_area.unwrap();
        assert!((area - (3.0 + 197.0 * 0.5) / 200.0).abs() < 1e-12, "{area}");
        // a false alarm in the warm-up counts against it; extra clean steps join the negatives
        let mut with_alarm = episode(50, 10, &[]);
        with_alarm[3] = step(3, 2.0, true, false, 50);
        let more = episode(20, 0, &[]);
        let s = scored(&[with_alarm], &more, 0.01);
        assert_eq!(s.clean_steps, 70);
        assert!((s.false_alarms - 1.0 / 70.0).abs() < 1e-12);
        // a non-finite statistic never outscores anything
        let nan = vec![vec![
            step(60, f64::NAN, false, true, 50),
            step(0, 0.1, false, false, 50),
        ]];
        assert_eq!(scored(&nan, &[], 0.01).roc_area, Some(0.0));
        // a non-finite input is flagged at every threshold: it outscores everything
        let mut invalid = step(60, 0.0, true, true, 50);
        invalid.invalid_input = true;
        let e = vec![vec![invalid, step(0, 5.0, false, false, 50)]];
        assert_eq!(scored(&e, &[], 0.01).roc_area, Some(1.0));
    }

    #[test]
    fn the_random_detector_s_median_delay_pools_episodes_of_different_lengths_and_gaps() {
        // p = 0.1. Episode A: corrupted steps 0–9 after its onset; B: 0–2, then a burst at
        // 100–104. The k-th corrupted step of an episode is the first firing with probability
        // 0.1 · 0.9^k; detected: A 1 − 0.9^10, B 1 − 0.9^8 (1.2208 in all, 0.6104 each). Pooled
        // by delay: 0.2 at 0, 0.38 by 1, 0.542 by 2, then only A's 0.0729 at 3: 0.6149 ≥ half
        // of 1.2208, so the median is 3 (not 100, where B's burst is).
        let a = episode(50, 10, &[]);
        let mut b: Vec<TracedStep> = (0..50).map(|t| step(t, 0.5, false, false, 50)).collect();
        for since in [0, 1, 2, 100, 101, 102, 103, 104] {
            b.push(step(50 + since, 0.5, false, true, 50));
        }
        let s = scored(&[a, b], &[], 0.1);
        let expected = ((1.0 - 0.9f64.powi(10)) + (1.0 - 0.9f64.powi(8))) / 2.0;
        assert!(
            (s.chance_detected - expected).abs() < 1e-12,
            "{}",
            s.chance_detected
        );
        assert_eq!(s.chance_median_delay, Some(3.0));
    }

    #[test]
    fn a_traced_episode_scores_as_the_evaluation_scores_it() {
        // bursts (clean steps between corrupted ones), lost observations (no decided step),
        // dropout (non-finite components, flagged whatever the statistic)
        let mut c = detector_alone(&crate::experiments::shipped::noise_aware().unwrap()).unwrap();
        for fault in ["bursts", "lost", "dropout"] {
            let sc = SCENARIOS
                .iter()
                .find(|s| s.fault.starts_with(fault))
                .unwrap();
            let conditions = sc.conditions().unwrap();
            for seed in crate::seed_register::FILTER_TUNING.first(4) {
                let o = crate::experiments::eval::run_episode_in(&mut c, &conditions, seed, None)
                    .unwrap();
                let t = trace_episode_in(&mut c, &conditions, seed).unwrap();
                let count = |corrupted: bool, fired: bool| {
                    t.iter()
                        .filter(|s| s.corrupted == corrupted && (!fired || s.decision.fired))
                        .count() as u32
                };
                let delay = t
                    .iter()
                    .find(|s| s.corrupted && s.decision.fired)
                    .and_then(|s| s.since_onset);
                let f = o.flags;
                assert_eq!(
                    (
                        f.clean_steps,
                        f.clean_flagged,
                        f.noisy_steps,
                        f.noisy_flagged,
                        f.delay
                    ),
                    (
                        count(false, false),
                        count(false, true),
                        count(true, false),
                        count(true, true),
                        delay
                    ),
                    "{fault}, seed {seed}"
                );
                assert_eq!(o.decided as usize, t.len(), "{fault}, seed {seed}");
                assert!(t.iter().any(|s| s.corrupted) && t.iter().any(|s| !s.corrupted));
            }
        }
    }
}
