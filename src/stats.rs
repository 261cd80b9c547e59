//! Statistics of episode returns, in one place: summaries, Student-t intervals (statrs),
//! differences paired by seed, percentile-bootstrap intervals (which stay within the returns'
//! range, so never above 500), quantiles and rliable's interquartile mean — what the report,
//! `ipiv eval`, training and calibration use.

use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, StudentsT};

/// Resamples of every bootstrap interval.
pub const BOOTSTRAP_RESAMPLES: usize = 4000;

/// Mean, spread and extremes of a set of episode returns.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct ReturnStats {
    pub episodes: usize,
    pub mean: f64,
    /// Sample standard deviation (n − 1); 0 for one episode.
    pub std: f64,
    pub min: f64,
    pub max: f64,
}

impl ReturnStats {
    /// Statistics of `returns`.
    pub fn of(returns: &[f64]) -> Self {
        let n = returns.len();
        if n == 0 {
            return Self::default();
        }
        let mean = returns.iter().sum::<f64>() / n as f64;
        let var = if n > 1 {
            returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (n - 1) as f64
        } else {
            0.0
        };
        Self {
            episodes: n,
            mean,
            std: var.sqrt(),
            min: returns.iter().copied().fold(f64::INFINITY, f64::min),
            max: returns.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }

    /// Half-width of the 95 % confidence interval of the mean (Student t, n − 1 degrees of
    /// freedom); NaN below two episodes.
    pub fn ci95(&self) -> f64 {
        if self.episodes < 2 {
            return f64::NAN;
        }
        t95((self.episodes - 1) as f64) * self.std / (self.episodes as f64).sqrt()
    }
}

/// The two-sided 95 % critical value of Student's t with `df` degrees of freedom (its 97.5 %
/// quantile); NaN for df < 1 or not finite.
pub fn t95(df: f64) -> f64 {
    if !(df >= 1.0 && df.is_finite()) {
        return f64::NAN;
    }
    StudentsT::new(0.0, 1.0, df).map_or(f64::NAN, |t| t.inverse_cdf(0.975))
}

/// The nearest-rank quantile `p` ∈ [0, 1] of ascending `sorted` values (index round((n − 1)·p));
/// NaN when empty.
pub fn quantile(sorted: &[f64], p: f64) -> f64 {
    match sorted.len() {
        0 => f64::NAN,
        n => sorted[((n - 1) as f64 * p.clamp(0.0, 1.0)).round() as usize],
    }
}

/// The median (the mean of the middle two for an even count); None when empty.
pub fn median(values: &[f64]) -> Option<f64> {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(v[n / 2]),
        _ => Some(0.5 * (v[n / 2 - 1] + v[n / 2])),
    }
}

/// A difference of two methods' returns on the same seeds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Paired {
    /// Seeds both methods ran.
    pub seeds: usize,
    /// Mean of the per-seed differences a − b.
    pub mean: f64,
    /// Half-width of its 95 % confidence interval (Student t over the seeds); 0 when every
    /// seed gave the same difference, NaN below two seeds.
    pub half_width: f64,
}

impl Paired {
    /// Whether the interval contains 0 (the difference is within noise).
    pub fn within_noise(&self) -> bool {
        !(self.mean - self.half_width > 0.0 || self.mean + self.half_width < 0.0)
    }
}

/// The difference a − b paired by seed, over the seeds both have (every method sees the same
/// start states and noise per seed, so the per-seed difference removes the seeds' spread).
pub fn paired(a: &BTreeMap<u64, f64>, b: &BTreeMap<u64, f64>) -> Paired {
    let diffs: Vec<f64> = a
        .iter()
        .filter_map(|(s, x)| b.get(s).map(|y| x - y))
        .collect();
    let st = ReturnStats::of(&diffs);
    Paired {
        seeds: diffs.len(),
        mean: st.mean,
        half_width: st.ci95(),
    }
}

/// The 95 % percentile-bootstrap interval of the mean of `values` ([`BOOTSTRAP_RESAMPLES`]
/// resamples, drawn from a generator seeded with `seed`, so reproducible). It lies within
/// [min, max] of the values — never above 500 for returns. Equal values give a zero-width
/// interval: that says these episodes agree, not that the mean is certain. None when empty.
pub fn bootstrap_ci95(values: &[f64], seed: u64) -> Option<(f64, f64)> {
    if values.is_empty() {
        return None;
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let n = values.len();
    let mut means: Vec<f64> = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| (0..n).map(|_| values[rng.random_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    Some((quantile(&means, 0.025), quantile(&means, 0.975)))
}

/// The interquartile mean as rliable computes it (`scipy.stats.trim_mean(x, 0.25)`): the
/// mean of the sorted values left after dropping ⌊n/4⌋ from each end; NaN when empty.
pub fn iqm(values: &[f64]) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let cut = v.len() / 4;
    let kept = &v[cut..v.len() - cut];
    if kept.is_empty() {
        return f64::NAN;
    }
    kept.iter().sum::<f64>() / kept.len() as f64
}

/// The IQM over every episode of every run (training seed), with the 95 % interval of a
/// bootstrap over the runs (each resample draws runs with replacement and pools their
/// episodes), as rliable does across training seeds. None without runs.
pub fn iqm_over_runs(runs: &[Vec<f64>], seed: u64) -> Option<(f64, (f64, f64))> {
    let pooled: Vec<f64> = runs.iter().flatten().copied().collect();
    if runs.is_empty() || pooled.is_empty() {
        return None;
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut stats: Vec<f64> = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| {
            let sample: Vec<f64> = (0..runs.len())
                .flat_map(|_| runs[rng.random_range(0..runs.len())].iter().copied())
                .collect();
            iqm(&sample)
        })
        .collect();
    stats.sort_by(f64::total_cmp);
    Some((
        iqm(&pooled),
        (quantile(&stats, 0.025), quantile(&stats, 0.975)),
    ))
}

/// `n` of `of` as a share (NaN when there is nothing to share).
pub fn share(n: u64, of: u64) -> f64 {
    if of == 0 {
        f64::NAN
    } else {
        n as f64 / of as f64
    }
}

/// Positives' and negatives' scores in one list, each marked (true: a positive).
fn labelled(positives: &[f64], negatives: &[f64]) -> Vec<(f64, bool)> {
    positives
        .iter()
        .map(|&v| (v, true))
        .chain(negatives.iter().map(|&v| (v, false)))
        .collect()
}

/// A detector's ROC curve from its scores on positives (steps it should flag) and negatives
/// (steps it should not), a step firing when its score exceeds the threshold: (false-positive
/// rate, true-positive rate) from (0, 0) to (1, 1), one point per distinct score. Scores
/// compare by [`f64::total_cmp`]; give a step that can never fire −∞. Empty when either side
/// is.
pub fn roc(positives: &[f64], negatives: &[f64]) -> Vec<(f64, f64)> {
    if positives.is_empty() || negatives.is_empty() {
        return Vec::new();
    }
    let mut all = labelled(positives, negatives);
    all.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (np, nn) = (positives.len() as f64, negatives.len() as f64);
    let (mut tp, mut fp) = (0usize, 0usize);
    let mut out = vec![(0.0, 0.0)];
    let mut i = 0;
    while i < all.len() {
        let v = all[i].0;
        while i < all.len() && all[i].0.total_cmp(&v).is_eq() {
            if all[i].1 {
                tp += 1;
            } else {
                fp += 1;
            }
            i += 1;
        }
        out.push((fp as f64 / nn, tp as f64 / np));
    }
    out
}

/// The area under the ROC curve: the probability that a positive outscores a negative, a tie
/// counting half (the Mann–Whitney U over the product of the counts). `None` when either side
/// is empty.
pub fn roc_area(positives: &[f64], negatives: &[f64]) -> Option<f64> {
    if positives.is_empty() || negatives.is_empty() {
        return None;
    }
    let mut all = labelled(positives, negatives);
    all.sort_by(|a, b| a.0.total_cmp(&b.0));
    // ranks from 1, ties sharing their mean rank
    let mut rank_sum = 0.0;
    let mut i = 0;
    while i < all.len() {
        let mut j = i;
        while j < all.len() && all[j].0.total_cmp(&all[i].0).is_eq() {
            j += 1;
        }
        let mean_rank = (i + 1 + j) as f64 / 2.0;
        rank_sum += mean_rank * all[i..j].iter().filter(|e| e.1).count() as f64;
        i = j;
    }
    let (np, nn) = (positives.len() as f64, negatives.len() as f64);
    Some((rank_sum - np * (np + 1.0) / 2.0) / (np * nn))
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn roc_area_is_one_for_separated_scores_a_half_for_chance_and_counts_ties_half() {
        assert_eq!(roc_area(&[3.0, 4.0], &[1.0, 2.0]), Some(1.0));
        assert_eq!(roc_area(&[1.0, 2.0], &[3.0, 4.0]), Some(0.0));
        assert_eq!(roc_area(&[1.0], &[1.0]), Some(0.5));
        // one of the four pairs is won, one tied: (1 + 0.5) / 4
        assert_eq!(roc_area(&[2.0, 0.0], &[2.0, 1.0]), Some(0.375));
        assert_eq!(roc_area(&[], &[1.0]), None);
        // a never-firing step (−∞) loses to every finite score
        assert_eq!(roc_area(&[f64::NEG_INFINITY], &[0.0]), Some(0.0));
    }

    #[test]
    fn the_roc_curve_runs_from_the_origin_to_one_one_and_its_trapezoids_give_the_area() {
        let (p, n) = ([0.9, 0.8, 0.4, 0.4, 0.1], [0.7, 0.4, 0.3, 0.2]);
        let c = roc(&p, &n);
        assert_eq!(c.first(), Some(&(0.0, 0.0)));
        assert_eq!(c.last(), Some(&(1.0, 1.0)));
        assert!(c.windows(2).all(|w| w[1].0 >= w[0].0 && w[1].1 >= w[0].1));
        let trapezoids: f64 = c
            .windows(2)
            .map(|w| (w[1].0 - w[0].0) * (w[1].1 + w[0].1) / 2.0)
            .sum();
        assert!((trapezoids - roc_area(&p, &n).unwrap()).abs() < 1e-12);
    }

    #[test]
    fn return_stats_and_their_t_interval() {
        let s = ReturnStats::of(&[1.0, 2.0, 3.0]);
        assert_eq!((s.mean, s.std, s.min, s.max), (2.0, 1.0, 1.0, 3.0));
        assert!((s.ci95() - 4.302653 / 3f64.sqrt()).abs() < 1e-5);
        assert!(ReturnStats::of(&[5.0]).ci95().is_nan());
    }

    /// Critical values from a printed t table (NIST/SEMATECH e-Handbook, 1.3.6.7.2, and
    /// R's qt(0.975, df)), including degrees of freedom between and beyond a 30-row table.
    #[test]
    fn t_critical_values_match_published_ones_at_any_degrees_of_freedom() {
        for (df, t) in [
            (1.0, 12.706),
            (2.0, 4.303),
            (9.0, 2.262),
            (29.0, 2.045),
            (45.0, 2.014),
            (99.0, 1.984),
            (199.0, 1.972),
            (1000.0, 1.962),
        ] {
            assert!((t95(df) - t).abs() < 1.5e-3, "df {df}: {} vs {t}", t95(df));
        }
        assert!(t95(0.5).is_nan() && t95(f64::NAN).is_nan());
    }

    #[test]
    fn quantiles_and_medians() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(median(&v), Some(2.5));
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[]), None);
        assert_eq!((quantile(&v, 0.0), quantile(&v, 1.0)), (1.0, 4.0));
        assert_eq!(quantile(&v, 0.5), 3.0); // round(1.5) = 2
        assert!(quantile(&[], 0.5).is_nan());
    }

    #[test]
    fn pairing_by_seed_removes_the_seeds_spread_that_welch_keeps() {
        // b = a − 1 on every seed, a spread widely: the paired difference is exactly 1.
        let a: BTreeMap<u64, f64> = (0..10).map(|s| (s, 50.0 * s as f64)).collect();
        let b: BTreeMap<u64, f64> = a.iter().map(|(s, x)| (*s, x - 1.0)).collect();
        let p = paired(&a, &b);
        assert_eq!((p.seeds, p.mean, p.half_width), (10, 1.0, 0.0));
        assert!(!p.within_noise());
        // A seed only one side has is left out.
        let mut c = b.clone();
        c.remove(&3);
        assert_eq!(paired(&a, &c).seeds, 9);
    }

    #[test]
    fn bootstrap_intervals_stay_within_the_returns_and_are_reproducible() {
        let near_cap: Vec<f64> = (0..20).map(|i| if i < 2 { 420.0 } else { 500.0 }).collect();
        let (lo, hi) = bootstrap_ci95(&near_cap, 7).unwrap();
        assert!(lo >= 420.0 && hi <= 500.0 && lo < hi, "[{lo}, {hi}]");
        // Student t on the same values reaches past the cap.
        let s = ReturnStats::of(&near_cap);
        assert!(s.mean + s.ci95() > 500.0);
        assert_eq!(bootstrap_ci95(&near_cap, 7), Some((lo, hi)));
        assert_eq!(bootstrap_ci95(&[500.0; 10], 1), Some((500.0, 500.0)));
        assert_eq!(bootstrap_ci95(&[], 1), None);
    }

    /// Values from scipy: trim_mean([0, 1, 2, 100], 0.25) = 1.5, trim_mean([0, 0, 30, 100,
    /// 100], 0.25) = 43.33… (one whole value off each end; a fractional trim gives 42).
    #[test]
    fn the_interquartile_mean_trims_a_quarter_from_each_end() {
        assert_eq!(iqm(&[0.0, 1.0, 2.0, 100.0]), 1.5);
        assert!((iqm(&[100.0, 0.0, 30.0, 100.0, 0.0]) - 130.0 / 3.0).abs() < 1e-12);
        assert_eq!(iqm(&[7.0]), 7.0);
        assert!(iqm(&[]).is_nan());
        let (point, (lo, hi)) =
            iqm_over_runs(&[vec![1.0, 2.0], vec![3.0, 4.0], vec![5.0]], 3).unwrap();
        assert!(lo <= point && point <= hi);
        assert!(iqm_over_runs(&[], 3).is_none());
    }
}
