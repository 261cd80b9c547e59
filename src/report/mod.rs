//! `docs/RESULTS.md`: the protocol's tables for the shipped agents beside the thesis's, with
//! confidence intervals, differences against vanilla, detection statistics, and the
//! training-seed spread of vanilla versus IPIV.

use std::fmt::Write as _;

use crate::agent::selection::Mode;
use crate::agent::{Calibration, ReturnStats};
use crate::experiments::protocol::{self, Method, ProtocolConfig, Record};
use crate::stats;

pub mod brief;
pub mod chance;
pub mod flags;
pub mod generate;
pub mod sensor;

/// Thesis Table 5.2 (mean, std) for σ = 0, 0.1, …, 0.5.
pub const THESIS_TABLE_5_2: [(Method, [(f64, f64); 6]); 6] = [
    (
        Method::Vanilla,
        [
            (343.93, 43.54),
            (252.12, 68.16),
            (208.8, 45.27),
            (169.27, 26.81),
            (149.9, 24.33),
            (120.88, 13.99),
        ],
    ),
    (
        Method::SaDqn,
        [
            (500.0, 0.0),
            (212.78, 173.78),
            (62.06, 10.28),
            (58.78, 8.57),
            (57.47, 5.92),
            (56.67, 4.91),
        ],
    ),
    (
        Method::Ipiv(Mode::None),
        [
            (268.01, 87.82),
            (243.4, 116.38),
            (195.85, 71.06),
            (156.57, 32.19),
            (140.72, 25.65),
            (129.65, 18.08),
        ],
    ),
    (
        Method::Ipiv(Mode::Rolling),
        [
            (289.91, 77.74),
            (269.27, 94.54),
            (217.82, 54.51),
            (182.82, 35.13),
            (151.15, 17.65),
            (132.15, 13.67),
        ],
    ),
    (
        Method::Ipiv(Mode::Backup),
        [
            (288.98, 76.59),
            (266.37, 94.19),
            (213.62, 54.07),
            (187.82, 34.02),
            (152.73, 19.07),
            (132.12, 15.56),
        ],
    ),
    (
        Method::Ipiv(Mode::RollingBackup),
        [
            (288.98, 76.59),
            (270.18, 90.41),
            (225.25, 50.67),
            (193.32, 33.84),
            (154.48, 18.13),
            (143.9, 15.43),
        ],
    ),
];

/// Thesis Table 5.3 for σ = 0.1 … 0.5: episodes with noise detected (%), steps until the AIS is
/// first exceeded, steps using backup/rolling (%).
pub const THESIS_TABLE_5_3: [(f64, f64, f64, f64); 5] = [
    (0.1, 67.0, 108.1, 14.0),
    (0.2, 82.0, 78.4, 16.0),
    (0.3, 90.0, 29.1, 22.0),
    (0.4, 98.0, 16.3, 24.0),
    (0.5, 100.0, 7.7, 31.0),
];

/// One training seed's evaluation for a robustness table: two methods' episode returns per σ
/// (vanilla and IPIV; or two modes of the noise-trained IPIV agent).
#[derive(Debug, Clone)]
pub struct SeedRow {
    pub train_seed: u64,
    pub first: Vec<Vec<f64>>,
    pub second: Vec<Vec<f64>>,
}

/// The section beyond the thesis: the model-based ceiling and the estimate modes on a longer
/// σ list, and optionally the same protocol on agents trained with observation noise.
#[derive(Clone, Copy)]
pub struct Beyond<'a> {
    pub cfg: &'a ProtocolConfig,
    pub records: &'a [Record],
    /// (protocol, records, train.obs_noise_max) of the noise-trained agents.
    pub noise_trained: Option<(&'a ProtocolConfig, &'a [Record], f64)>,
    /// The noise-trained IPIV agent at each training seed: rolling / filtered.
    pub noisy_seed_rows: &'a [SeedRow],
}

/// Everything the report needs.
pub struct ReportInput<'a> {
    pub command: &'a str,
    pub cfg: &'a ProtocolConfig,
    pub records: &'a [Record],
    pub calibration: Option<&'a Calibration>,
    pub seed_rows: &'a [SeedRow],
    pub seed_mode: Mode,
    /// The rolling modes re-run with the thesis's PastAvgWindow (W = 30): config and records.
    pub window30: Option<(&'a ProtocolConfig, &'a [Record])>,
    pub beyond: Option<Beyond<'a>>,
    /// The "In brief" section's body ([`crate::report::brief`]), Markdown.
    pub brief: Option<&'a str>,
    /// The section on the calibrated detector ([`crate::report::flags`]), Markdown.
    pub flags: Option<&'a str>,
    /// The section on noise nobody announces ([`crate::experiments::scenarios`]), Markdown.
    pub scenarios: Option<&'a str>,
    /// Figures drawn next to the report: (path relative to it, caption).
    pub figures: &'a [(String, String)],
}

/// One episode's decisions, labelled, for the interval-width figures.
pub struct Trace {
    pub label: String,
    pub decisions: Vec<crate::agent::selection::Decision>,
}

/// Draws the report's figures into `dir` (named `prefix/…` in the report): Fig. 5.1 (return
/// per method and σ), Fig. 5.2 (percent versus vanilla), one interval-width figure per entry of
/// `widths` (title, traces, AIS; Fig. 5.3/5.4), and the return-versus-σ curves beyond the thesis.
pub fn draw_figures(
    dir: &std::path::Path,
    prefix: &str,
    cfg: &ProtocolConfig,
    records: &[Record],
    beyond: Option<&Beyond>,
    widths: &[(String, Vec<Trace>, f64)],
) -> crate::error::Result<Vec<(String, String)>> {
    std::fs::create_dir_all(dir).map_err(|e| crate::error::Error::io(dir, e))?;
    let mut figs = Vec::new();
    return_figures(dir, prefix, cfg, records, &mut figs)?;
    width_figures(dir, prefix, widths, &mut figs)?;
    if let Some(b) = beyond {
        figs.push(beyond_figure(dir, prefix, b)?);
    }
    Ok(figs)
}

fn mean_return(recs: &[Record], m: Method, s: f64) -> f64 {
    protocol::returns(recs, m, s).mean
}

/// Fig. 5.1 (return per method and σ) and, with vanilla among the methods, Fig. 5.2.
fn return_figures(
    dir: &std::path::Path,
    prefix: &str,
    cfg: &ProtocolConfig,
    records: &[Record],
    figs: &mut Vec<(String, String)>,
) -> crate::error::Result<()> {
    use crate::plot;
    let groups: Vec<String> = cfg.sigmas.iter().map(|s| format!("σ = {s}")).collect();
    let mean = mean_return;
    let series: Vec<(String, Vec<f64>)> = cfg
        .methods
        .iter()
        .map(|&m| {
            (
                m.name(),
                cfg.sigmas.iter().map(|&s| mean(records, m, s)).collect(),
            )
        })
        .collect();
    let name = "fig5_1_returns.png";
    plot::grouped_bars(
        &dir.join(name),
        "Fig. 5.1 — episode return per method and σ (mean over seeds)",
        "return",
        &groups,
        &series,
    )?;
    figs.push((
        format!("{prefix}/{name}"),
        "Fig. 5.1 — mean return per method and σ".into(),
    ));
    if cfg.methods.contains(&Method::Vanilla) {
        let pct: Vec<(String, Vec<f64>)> = cfg
            .methods
            .iter()
            .filter(|m| **m != Method::Vanilla)
            .map(|&m| {
                let v = cfg
                    .sigmas
                    .iter()
                    .map(|&s| {
                        let base = mean(records, Method::Vanilla, s);
                        100.0 * (mean(records, m, s) - base) / base.max(1.0)
                    })
                    .collect();
                (m.name(), v)
            })
            .collect();
        let name = "fig5_2_vs_vanilla.png";
        plot::grouped_bars(
            &dir.join(name),
            "Fig. 5.2 — return relative to vanilla DQN (%)",
            "% versus vanilla",
            &groups,
            &pct,
        )?;
        figs.push((
            format!("{prefix}/{name}"),
            "Fig. 5.2 — percent versus vanilla".into(),
        ));
    }
    Ok(())
}

/// Fig. 5.3/5.4: the widest interval over one episode.
fn width_figures(
    dir: &std::path::Path,
    prefix: &str,
    widths: &[(String, Vec<Trace>, f64)],
    figs: &mut Vec<(String, String)>,
) -> crate::error::Result<()> {
    use crate::plot;
    for (k, (title, traces, ais)) in widths.iter().enumerate() {
        let series: Vec<(String, Vec<(f64, f64)>)> = traces
            .iter()
            .map(|t| {
                let pts = t
                    .decisions
                    .iter()
                    .enumerate()
                    .map(|(i, d)| {
                        (
                            i as f64,
                            d.width.iter().fold(0.0f32, |a, &w| a.max(w)) as f64,
                        )
                    })
                    .collect();
                (t.label.clone(), pts)
            })
            .collect();
        let name = format!("fig5_{}_width.png", 3 + k);
        plot::lines(
            &dir.join(&name),
            title,
            ("step", "widest interval U − L"),
            &series,
            &[(format!("AIS {ais:.2}"), *ais)],
            plot::Legend::UpperRight,
        )?;
        figs.push((format!("{prefix}/{name}"), title.clone()));
    }
    Ok(())
}

/// Beyond the thesis: mean return versus σ.
fn beyond_figure(
    dir: &std::path::Path,
    prefix: &str,
    b: &Beyond,
) -> crate::error::Result<(String, String)> {
    use crate::plot;
    let mean = mean_return;
    let mut series: Vec<(String, Vec<(f64, f64)>)> = b
        .cfg
        .methods
        .iter()
        .map(|&m| {
            let pts = b
                .cfg
                .sigmas
                .iter()
                .map(|&s| (s, mean(b.records, m, s)))
                .collect();
            (m.name(), pts)
        })
        .collect();
    if let Some((ncfg, nrec, _)) = b.noise_trained {
        for &m in ncfg
            .methods
            .iter()
            .filter(|m| **m == Method::Ipiv(Mode::Filtered))
        {
            let pts = ncfg.sigmas.iter().map(|&s| (s, mean(nrec, m, s))).collect();
            series.push((format!("{} (noise-trained)", m.name()), pts));
        }
    }
    let name = "beyond_returns.png";
    plot::lines(
        &dir.join(name),
        "Beyond the thesis — mean return versus σ",
        ("σ", "return"),
        &series,
        &[],
        plot::Legend::LowerLeft,
    )?;
    Ok((
        format!("{prefix}/{name}"),
        "Beyond the thesis — mean return versus σ".into(),
    ))
}

/// Renders `docs/RESULTS.md`.
pub fn markdown(r: &ReportInput) -> String {
    let cfg = r.cfg;
    let mut s = String::from("# Results\n\n");
    let _ = writeln!(
        s,
        "Generated by `{}`; do not edit by hand. CartPole-v1, {} seeds per σ (seeds {}–{}, the same start \
         state and noise sequence for every method), uniform noise U(s − σ, s + σ) on all four state \
         dimensions after a noise-free warm-up of {} observations. Agents: the shipped `models/` \
         (trained with the defaults, seed 0). AIS {:.3}, backup after K = {}, rolling window W = {}, \
         blend w = {}.\n",
        r.command,
        cfg.seeds,
        cfg.seed_base,
        cfg.seed_base + cfg.seeds - 1,
        cfg.warmup,
        cfg.selection.ais(),
        cfg.selection.backup_after(),
        cfg.selection.window(),
        cfg.selection.blend()
    );
    if let Some(c) = r.calibration {
        let _ = writeln!(
            s,
            "AIS calibration (thesis §4.3, mean width over all actions on the first {} of {} noiseless \
             calibration episodes): **{:.3}** (the thesis hard-codes 40, in its own Q scale); widest interval per \
             step over all {} episodes ({} steps) p50 {:.3}, p90 {:.3}, p95 {:.3}, p99 {:.3}, max {:.3}. These \
             reproduction tables use this mean rule; the calibrated detector is in \"Flags that mean noise\" \
             below.\n",
            crate::agent::calibration::THESIS_CALIBRATION_EPISODES.min(c.episodes as usize),
            c.episodes, c.mean_width, c.episodes, c.steps, c.p50, c.p90, c.p95, c.p99, c.max
        );
    }
    if let Some(b) = r.brief {
        let _ = writeln!(s, "{}\n\n{}\n\n{b}", brief::HEADING, brief::INTRO);
    }
    s += "## Table 5.2 — episode return, mean ± std\n\nOurs:\n\n";
    s += &protocol::returns_table(cfg, r.records);
    s += "\nThe thesis's:\n\n";
    s += &thesis_table(cfg);
    let _ = write!(s, "\n{}\n\n", protocol::ci_note());
    s += &protocol::ci_table(cfg, r.records);
    s += "\n## Against vanilla\n\nDifference to our vanilla DQN, paired by seed (both see the same start \
          states and noise): the mean per-seed difference with its 95 % confidence interval \
          (Student t over the seeds); *noise* marks a difference whose interval contains 0.\n\n";
    s += &diff_table(cfg, r.records);
    s += "\n## The protocol as run, where it departs from the thesis's text\n\n\
          - **Rolling window.** Table 5.1 sets PastAvgWindow = 30; the tables above use W = 1, \
          Eq. 4.10 (the previous step's interval midpoint blended half and half with the current \
          Q). The rows below re-run the rolling modes with W = 30 (the mean of the last 30 stored \
          outputs, as the authors' code; blend 0.5), same seeds.\n\
          - **EpsLimit.** Backup acts once the current step and the previous K = 3 are flagged, \
          i.e. on the 4th consecutive flag — what the authors' code does; Table 5.1 describes \
          EpsLimit = 3 as the number of consecutive flagged steps.\n\
          - **Flag rates.** \"Flagged steps\" and \"alternative steps\" in Table 5.3 are pooled \
          over every step of a cell (a long episode weighs more); \"episodes flagged\" and \
          \"steps until first flag\" are per episode, like the thesis's trajectory columns.\n";
    if let Some((c, recs)) = r.window30 {
        s += "\nThe rolling modes with W = 30 (mean ± std; then the paired difference to W = 1 on \
              the same seeds):\n\n";
        s += &protocol::returns_table(c, recs);
        s += "\n";
        s += &protocol::method_table(c, "W = 30 − W = 1", &c.methods, |m, sigma| {
            protocol::paired_cell(protocol::paired(recs, m, r.records, m, sigma))
        });
    }
    s += "\n## Table 5.3 — noise detection\n\nOurs (steps are counted from the episode's start; the \
          warm-up ends at step ";
    let _ = write!(s, "{}):\n\n", cfg.warmup);
    s += &protocol::detection_table(cfg, r.records);
    s += "\nThe thesis's (one IPIV variant):\n\n| σ | trajectories with noise detected | steps until AIS | steps using backup/rolling |\n|---|---|---|---|\n";
    for (sigma, traj, steps, share) in THESIS_TABLE_5_3 {
        let _ = writeln!(s, "| {sigma} | {traj:.0} % | {steps} | {share:.0} % |");
    }
    if !r.seed_rows.is_empty() {
        let _ = write!(
            s,
            "\n## Training-seed robustness\n\nVanilla and IPIV ({}) trained with the defaults at each \
             training seed, each evaluated with its own networks (IPIV's backup is the same seed's \
             vanilla) on the seeds above; mean return per σ.\n\n",
            r.seed_mode
        );
        s += &seed_table(cfg, r.seed_rows, "training seed: vanilla / ipiv");
    }
    if let Some(f) = r.flags {
        s += f;
    }
    if let Some(sc) = r.scenarios {
        s += sc;
    }
    if let Some(b) = &r.beyond {
        s += &beyond(b);
    }
    if !r.figures.is_empty() {
        s += "\n## Figures\n\n";
        for (path, caption) in r.figures {
            let _ = writeln!(s, "![{caption}]({path})\n");
        }
    }
    s
}

/// Mean return below which a method counts as broken at a σ (90 % of the 500 ceiling).
const BROKEN_BELOW: f64 = 450.0;

fn beyond(b: &Beyond) -> String {
    let cfg = b.cfg;
    let mut s = String::new();
    let _ = write!(
        s,
        "\n## Beyond the thesis: a model-based ceiling and PI-triggered estimation\n\n\
         {} seeds per σ (seeds {}–{}), σ up to {}. `lqr`: an LQR gain (state cost diag(1, 1, 10, 1), \
         force cost 0.1) on CartPole linearised at upright and discretised with τ = 0.02; the action \
         is the sign of its force. `lqr+kf`: the same LQR on a Kalman filter over the same linear \
         model; `lqr+ekf`: on an extended Kalman filter whose prediction is CartPole's own step. \
         Both filters know the physics, the force they applied, and the noise model — its kind, σ \
         (uniform: variance σ²/3) and the warm-up; nothing is learned. `ipiv-estimate` \
         (PI-triggered estimation): the IPIV agent acts on the observation while its intervals do \
         not flag the step, on the EKF's estimate while they do. `ipiv-filtered`: always on the \
         estimate — the ablation that separates the intervals' contribution from the filter's. \
         `ipiv-hybrid` (the thesis's suggestion): the vanilla network while unflagged, IPIV-DQN \
         while flagged. A method counts as broken at a σ where its mean return is below {BROKEN_BELOW:.0}.\n\n",
        cfg.seeds,
        cfg.seed_base,
        cfg.seed_base + cfg.seeds - 1,
        cfg.sigmas.last().copied().unwrap_or(0.0)
    );
    s += &protocol::returns_table(cfg, b.records);
    let _ = write!(s, "\n{}\n\n", protocol::ci_note());
    s += &protocol::ci_table(cfg, b.records);
    s += "\nWhere each method breaks (first σ with a mean return below ";
    let _ = write!(
        s,
        "{BROKEN_BELOW:.0}):\n\n| method | breaks at σ |\n|---|---|\n"
    );
    for &m in &cfg.methods {
        let at = cfg
            .sigmas
            .iter()
            .find(|&&sigma| protocol::returns(b.records, m, sigma).mean < BROKEN_BELOW)
            .map_or(
                format!(
                    "not within σ ≤ {}",
                    cfg.sigmas.last().copied().unwrap_or(0.0)
                ),
                |sg| sg.to_string(),
            );
        let _ = writeln!(s, "| {} | {at} |", m.name());
    }
    let gated: Vec<Method> = cfg
        .methods
        .iter()
        .copied()
        .filter(|m| matches!(m, Method::Ipiv(Mode::Estimate | Mode::Hybrid | Mode::None)))
        .collect();
    if !gated.is_empty() {
        s += "\nHow often the intervals switched input (the last column: steps acted on the estimate \
              in `ipiv-estimate`, by IPIV-DQN in `ipiv-hybrid`):\n\n";
        let sub = ProtocolConfig {
            methods: gated,
            ..cfg.clone()
        };
        s += &protocol::detection_table(&sub, b.records);
    }
    if let Some((ncfg, nrec, max)) = b.noise_trained {
        let _ = write!(
            s,
            "\n### Noise-aware training\n\nVanilla and IPIV trained (seed 0, 100 k steps, otherwise the \
             defaults) with observation noise: each training episode draws σ ~ U(0, {max}) \
             (`train.obs_noise_max = {max}`); evaluated as above with their own networks (the IPIV \
             agent is the one shipped as `models/ipiv-noisy`):\n\n"
        );
        let mut t = protocol::header(ncfg, "method (noise-trained)");
        for &m in &ncfg.methods {
            let _ = write!(t, "| {} |", m.name());
            for &sigma in &ncfg.sigmas {
                let r = protocol::returns(nrec, m, sigma);
                let _ = write!(t, " {:.1} ± {:.1} |", r.mean, r.ci95());
            }
            t += "\n";
        }
        s += &t;
        s += "\n(mean ± half-width of its 95 % confidence interval; the backup modes back up to the \
              noise-trained vanilla)\n";
    }
    if !b.noisy_seed_rows.is_empty() {
        s += "\nThe noise-trained IPIV agent at each training seed (the same training config; mean return \
              per σ, `ipiv-rolling` / `ipiv-filtered`):\n\n";
        s += &seed_table(cfg, b.noisy_seed_rows, "training seed: rolling / filtered");
    }
    // What the intervals add: flag-gated estimation against always filtering.
    let (est, filt) = (Method::Ipiv(Mode::Estimate), Method::Ipiv(Mode::Filtered));
    let mut agents: Vec<(&str, &ProtocolConfig, &[Record])> = vec![("shipped", cfg, b.records)];
    if let Some((ncfg, nrec, _)) = b.noise_trained {
        agents.push(("noise-trained", ncfg, nrec));
    }
    if agents
        .iter()
        .all(|(_, c, _)| c.methods.contains(&est) && c.methods.contains(&filt))
    {
        s += "\n### What the intervals add\n\n`ipiv-estimate` − `ipiv-filtered`: the return of switching to \
              the estimate only on flagged steps, minus always acting on it, paired by seed (95 % CI, \
              Student t over the seeds; *noise* \
              marks an interval containing 0). Positive cells would credit the intervals; zero or \
              negative ones mean the gain is the filter's.\n\n";
        let mut t = protocol::header(cfg, "agent");
        for (name, c, recs) in &agents {
            let _ = write!(t, "| {name} |");
            for &sigma in &c.sigmas {
                let p = protocol::paired(recs, est, recs, filt, sigma);
                let _ = write!(t, " {} |", protocol::paired_cell(p));
            }
            t += "\n";
        }
        s += &t;
    }
    s
}

fn thesis_table(cfg: &ProtocolConfig) -> String {
    let mut s = String::from(
        "| method | σ=0 | σ=0.1 | σ=0.2 | σ=0.3 | σ=0.4 | σ=0.5 |\n|---|---|---|---|---|---|---|\n",
    );
    for (m, cells) in THESIS_TABLE_5_2
        .iter()
        .filter(|(m, _)| cfg.methods.contains(m))
    {
        let _ = write!(s, "| {} |", m.name());
        for (mean, std) in cells {
            let _ = write!(s, " {mean:.2} ± {std:.2} |");
        }
        s += "\n";
    }
    s
}

fn diff_table(cfg: &ProtocolConfig, records: &[Record]) -> String {
    let others = cfg.methods.iter().filter(|m| **m != Method::Vanilla);
    protocol::method_table(cfg, "method − vanilla", others, |m, sigma| {
        protocol::paired_cell(protocol::paired(
            records,
            m,
            records,
            Method::Vanilla,
            sigma,
        ))
    })
}

fn seed_table(cfg: &ProtocolConfig, rows: &[SeedRow], label: &str) -> String {
    let mean = |v: &[f64]| ReturnStats::of(v).mean;
    let mut s = protocol::header(cfg, label);
    for row in rows {
        let _ = write!(s, "| {} |", row.train_seed);
        for (v, i) in row.first.iter().zip(&row.second) {
            let _ = write!(s, " {:.1} / {:.1} |", mean(v), mean(i));
        }
        s += "\n";
    }
    s += "| mean ± std over seeds |";
    for k in 0..cfg.sigmas.len() {
        let v = ReturnStats::of(&rows.iter().map(|r| mean(&r.first[k])).collect::<Vec<_>>());
        let i = ReturnStats::of(&rows.iter().map(|r| mean(&r.second[k])).collect::<Vec<_>>());
        let _ = write!(
            s,
            " {:.1} ± {:.1} / {:.1} ± {:.1} |",
            v.mean, v.std, i.mean, i.std
        );
    }
    s += "\n| IQM [95 % CI] over seeds × episodes |";
    for k in 0..cfg.sigmas.len() {
        let cell = |pick: fn(&SeedRow) -> &Vec<Vec<f64>>| {
            let runs: Vec<Vec<f64>> = rows.iter().map(|r| pick(r)[k].clone()).collect();
            match stats::iqm_over_runs(&runs, protocol::CI_SEED) {
                Some((m, (lo, hi))) => format!("{m:.1} [{lo:.1}, {hi:.1}]"),
                None => "–".into(),
            }
        };
        let _ = write!(s, " {} / {} |", cell(|r| &r.first), cell(|r| &r.second));
    }
    s + "\n\nIQM: the interquartile mean of every episode of every training seed (rliable's \
         aggregate, scipy's 25 % trimmed mean), its interval from a bootstrap over the training seeds (each resample draws \
         seeds with replacement); with few training seeds the interval is coarse.\n"
}
