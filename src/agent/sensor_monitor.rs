//! The sensor's word on each reading against its own normal: the told-nothing filter's
//! innovations in units of what they were after power-on, tested one reading at a time and by
//! CUSUMs for slow changes, beside the intervals' statistic, under one false-alarm budget; and
//! a "degraded since power-on" verdict.
//!
//! A real sensor is never noiseless, so the question is not "is this reading noisy?" but "has
//! this sensor become worse than its own normal?". The monitor learns that normal per
//! component: the mean |ν| of the filter's innovations over [`NORMAL_READINGS`] readings from
//! the [`NORMAL_FROM`]-th on (the filter converges over the first ones), their largest tenth
//! left out (a spike at power-on is no normal), at least [`MIN_NORMAL`]. So |z| is 1 on average
//! at the normal, and every CUSUM below falls there. From then on, with z = ν / normal:
//! - `innovation`: max over components of |z|, one reading at a time (noise rising, spikes, a
//!   jump);
//! - `cusum`: per component three CUSUMs of the clipped z (c = clamp(z, ±[`CLIP`])): the mean
//!   going up, g⁺ = max(0, g⁺ + c − k), or down, g⁻ = max(0, g⁻ − c − k), and the spread
//!   growing, gˢ = max(0, gˢ + min(|z|, 2·[`CLIP`]) − 1 − k), k = [`CUSUM_SLACK`]; each in units
//!   of its own calibrated scale (a filter's θ̇ innovations are correlated at its normal, its x
//!   innovations are not), and the part's statistic their maximum. A bias that grows slowly,
//!   which no single reading shows; the clip keeps a burst or a spike, zero-mean, from
//!   charging the mean's CUSUMs, and none climbs past [`CUSUM_CEILING`] times the latch level
//!   (so most forget a burst within a few dozen readings of its end; the shipped θ̇ spread
//!   CUSUM, whose scale is the largest, takes a few hundred);
//! - `intervals`: the intervals' own statistic (the thesis's detector, or width motion), from
//!   the first reading.
//!
//! Each part fires above its own threshold; the thresholds ([`SensorThresholds::calibrate`])
//! split one false-alarm budget α among the three (each at the 1 − α/3 quantile of its
//! statistic on calibration readings of a sensor at its normal: Bonferroni, so the parts'
//! union fires on at most α of those readings). The flag is any part firing, or a reading the
//! filter could not use (missing, frozen, past its gate), which the budget does not count.
//! A component the filter tested on none of the normal's readings (missing or frozen from
//! power-on) has no normal and is never tested. The verdict "degraded since power-on"
//! latches when the CUSUM statistic passes its latch level, the 1 − α quantile of its largest
//! value over a calibration episode (so at most α of the episodes at the normal ever latch),
//! and holds until the monitor is reset (power-on, a reset of the plant).

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Readings after power-on before the normal is learnt from (the filter converges).
pub const NORMAL_FROM: u32 = 10;
/// Readings the normal is learnt from.
pub const NORMAL_READINGS: u32 = 30;
/// The least normal innovation per component (observation units: 1 mm, 1 mrad, and per
/// second): below it a sensor's innovations are the model's rounding, not its noise.
pub const MIN_NORMAL: f64 = 1e-3;
/// The CUSUMs' slack k, in units of the normal.
pub const CUSUM_SLACK: f64 = 0.5;
/// Where the mean's CUSUMs clip z (a sensor at a uniform normal reads |z| ≤ 2).
pub const CLIP: f64 = 2.0;
/// Where a CUSUM stops climbing, as a multiple of the latch level.
pub const CUSUM_CEILING: f64 = 1.1;
/// The least calibrated scale of a CUSUM (one that never leaves 0 at its normal).
const MIN_SCALE: f64 = 1.0;

/// The CUSUMs per component: mean up, mean down, spread.
pub type Cusums = [[f64; 3]; 4];

/// One value per part of the monitor.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Parts<T> {
    pub innovation: T,
    pub cusum: T,
    pub intervals: T,
}

impl<T: Copy> Parts<T> {
    /// The three, in the order innovation, CUSUM, intervals.
    pub fn each(&self) -> [T; 3] {
        [self.innovation, self.cusum, self.intervals]
    }
}

/// The parts' names, in [`Parts::each`]'s order.
pub const PART_NAMES: [&str; 3] = ["innovation", "cusum", "intervals"];

/// Each part's threshold, the CUSUMs' scales, the verdict's latch level and the budget they
/// were calibrated at.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SensorThresholds {
    pub thresholds: Parts<f64>,
    pub cusum_scale: Cusums,
    pub latch: f64,
    /// The false-alarm budget α for the whole (a share of readings; of episodes, the latch).
    pub budget: f64,
    /// What they were calibrated on: the range of the sensor's own noise σ₀ (uniform; each
    /// threshold the largest of the calibrations at its ends and its middle) and the episodes
    /// per σ₀.
    #[serde(default)]
    pub baselines: [f64; 2],
    #[serde(default)]
    pub episodes: u64,
}

/// The false-alarm budget's rule: a share in (0, 0.5), refused naming `field`.
pub fn check_budget(field: &str, budget: f64) -> Result<()> {
    if budget.is_finite() && budget > 0.0 && budget < 0.5 {
        return Ok(());
    }
    Err(Error::invalid(
        field,
        format!(
            "{} (a false-alarm budget is a share in (0, 0.5))",
            crate::error::shown(budget)
        ),
    ))
}

/// The nearest-rank quantile `q` of the finite values of `v`, or a refusal naming `name`.
fn quantile_of(mut v: Vec<f64>, q: f64, name: &str) -> Result<f64> {
    v.retain(|s| s.is_finite());
    v.sort_by(f64::total_cmp);
    match crate::stats::quantile(&v, q) {
        h if h.is_finite() => Ok(h),
        _ => Err(Error::invalid(
            name,
            "no calibration reading has a finite statistic",
        )),
    }
}

impl SensorThresholds {
    /// Thresholds that never fire, the CUSUMs unscaled (the statistics alone, for calibration
    /// and curves).
    pub fn never() -> Self {
        Self {
            thresholds: Parts {
                innovation: f64::INFINITY,
                cusum: f64::INFINITY,
                intervals: f64::INFINITY,
            },
            cusum_scale: [[1.0; 3]; 4],
            latch: f64::INFINITY,
            budget: 0.25,
            baselines: [0.0; 2],
            episodes: 0,
        }
    }

    /// The most cautious of `each`: every threshold, scale and the latch the largest of them
    /// (calibrations of one monitor at several σ₀; so the budget holds at each of them).
    pub fn most_cautious(each: &[Self]) -> Option<Self> {
        let mut it = each.iter().copied();
        let mut out = it.next()?;
        for t in it {
            let (a, b) = (&mut out.thresholds, t.thresholds);
            a.innovation = a.innovation.max(b.innovation);
            a.cusum = a.cusum.max(b.cusum);
            a.intervals = a.intervals.max(b.intervals);
            for (x, y) in out
                .cusum_scale
                .iter_mut()
                .flatten()
                .zip(t.cusum_scale.iter().flatten())
            {
                *x = x.max(*y);
            }
            out.latch = out.latch.max(t.latch);
        }
        Some(out)
    }

    /// Checks a calibration read from a file: the budget a share in (0, 0.5), every threshold
    /// and the latch finite and > 0, every scale finite and at least 1; refused by name.
    pub fn validate(&self) -> Result<()> {
        check_budget("sensor.budget", self.budget)?;
        let t = self.thresholds;
        for (name, v) in [
            ("sensor.thresholds.innovation", t.innovation),
            ("sensor.thresholds.cusum", t.cusum),
            ("sensor.thresholds.intervals", t.intervals),
            ("sensor.latch", self.latch),
        ] {
            crate::agent::detector::check_ais(name, v)?;
        }
        if let Some(c) = self
            .cusum_scale
            .iter()
            .flatten()
            .find(|c| !(c.is_finite() && **c >= MIN_SCALE))
        {
            return Err(Error::invalid(
                "sensor.cusum_scale",
                format!(
                    "{} (each scale is a finite number ≥ {MIN_SCALE})",
                    crate::error::shown(*c)
                ),
            ));
        }
        Ok(())
    }

    /// Calibrates on `episodes` of a sensor at its normal, read by a monitor at
    /// [`Self::never`]: each CUSUM's scale and each part's threshold at the 1 − `budget`/3
    /// quantile of the readings (non-finite values — the normal not yet learnt — left out), the
    /// latch at the 1 − `budget` quantile of the episodes' largest CUSUM statistic.
    pub fn calibrate(episodes: &[Vec<SensorReading>], budget: f64) -> Result<Self> {
        check_budget("budget", budget)?;
        let q = 1.0 - budget / 3.0;
        let all = || episodes.iter().flatten();
        let mut cusum_scale = [[1.0; 3]; 4];
        for (i, row) in cusum_scale.iter_mut().enumerate() {
            for (j, c) in row.iter_mut().enumerate() {
                *c = quantile_of(all().map(|r| r.cusums[i][j]).collect(), q, "cusum")?
                    .max(MIN_SCALE);
            }
        }
        let scaled = |r: &SensorReading| cusum_statistic(&r.cusums, &cusum_scale);
        let latch = quantile_of(
            episodes
                .iter()
                .map(|e| e.iter().map(scaled).fold(f64::NAN, f64::max))
                .collect(),
            1.0 - budget,
            "latch",
        )?;
        Ok(Self {
            thresholds: Parts {
                innovation: quantile_of(
                    all().map(|r| r.statistics.innovation).collect(),
                    q,
                    "innovation",
                )?,
                cusum: quantile_of(all().map(scaled).collect(), q, "cusum")?,
                intervals: quantile_of(
                    all().map(|r| r.statistics.intervals).collect(),
                    q,
                    "intervals",
                )?,
            },
            cusum_scale,
            latch,
            budget,
            baselines: [0.0; 2],
            episodes: episodes.len() as u64,
        })
    }
}

/// The CUSUM part's statistic: the largest CUSUM in units of its scale (NaN when none is
/// finite).
fn cusum_statistic(g: &Cusums, scale: &Cusums) -> f64 {
    (0..4)
        .flat_map(|i| (0..3).map(move |j| (i, j)))
        .map(|(i, j)| g[i][j] / scale[i][j])
        .fold(f64::NAN, f64::max)
}

/// The monitor's word on one reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorReading {
    /// Each part's statistic (NaN where it cannot test yet: the innovation's parts before the
    /// normal is learnt).
    pub statistics: Parts<f64>,
    pub thresholds: Parts<f64>,
    pub fired: Parts<bool>,
    /// The CUSUMs themselves, unscaled (NaN before the normal is learnt).
    pub cusums: Cusums,
    /// The filter could not use a component of the reading (missing, frozen, past its gate).
    pub unusable: bool,
    /// The flag: a part fired or the reading was unusable.
    pub flagged: bool,
    /// The sensor has been worse than its normal since power-on (latched).
    pub degraded: bool,
    /// The plant flag is raised, and left to the sensor: the verdict latched before the plant
    /// flag first rose since power-on (a sensor fault whose onset the monitor saw first; a
    /// θ offset, once settled, reads to a learned model as another plant).
    pub plant_left_to_sensor: bool,
}

impl SensorReading {
    /// The reading's score as one detector: +∞ for an unusable reading (flagged whatever the
    /// statistics), else the largest part's statistic over its threshold (above 1: a part
    /// fired), −∞ where no part can test. A ROC curve over it passes through the flag.
    pub fn score(&self) -> f64 {
        if self.unusable {
            return f64::INFINITY;
        }
        self.largest_ratio(3)
    }

    /// The largest statistic over its threshold among the first `parts` parts in
    /// [`Parts::each`]'s order (2: the innovation's two, without the intervals); −∞ where none
    /// can test.
    pub fn largest_ratio(&self, parts: usize) -> f64 {
        let (s, t) = (self.statistics.each(), self.thresholds.each());
        (0..parts.min(3))
            .map(|i| s[i] / t[i])
            .filter(|r| r.is_finite())
            .fold(f64::NEG_INFINITY, f64::max)
    }
}

/// One monitor per sensor; [`SensorMonitor::reset`] at power-on and at a reset of the plant.
#[derive(Debug, Clone)]
pub struct SensorMonitor {
    thresholds: SensorThresholds,
    readings: u32,
    samples: [Vec<f64>; 4],
    normal: Option<[f64; 4]>,
    g: Cusums,
    degraded: bool,
    /// Which came first since power-on: the verdict (true) or the plant flag (false).
    sensor_first: Option<bool>,
}

impl SensorMonitor {
    pub fn new(thresholds: SensorThresholds) -> Self {
        Self {
            thresholds,
            readings: 0,
            samples: Default::default(),
            normal: None,
            g: [[0.0; 3]; 4],
            degraded: false,
            sensor_first: None,
        }
    }

    /// Forgets the sensor's normal and the verdict: the next reading is a power-on's.
    pub fn reset(&mut self) {
        *self = Self::new(self.thresholds);
    }

    /// The normal it learnt (None before [`NORMAL_FROM`] + [`NORMAL_READINGS`] readings).
    pub fn normal(&self) -> Option<[f64; 4]> {
        self.normal
    }

    /// Takes one reading: the filter's innovation per component (`residual`, NaN where it was
    /// not tested), the intervals' statistic, whether the filter could not use the reading and
    /// whether the plant flag is raised.
    pub fn update(
        &mut self,
        residual: &[f64; 4],
        intervals: f64,
        unusable: bool,
        plant_flag: bool,
    ) -> SensorReading {
        self.readings += 1;
        let (innovation, cusums) = match self.normal {
            Some(normal) => self.test(residual, &normal),
            None => {
                self.learn(residual);
                (f64::NAN, [[f64::NAN; 3]; 4])
            }
        };
        let cusum = cusum_statistic(&cusums, &self.thresholds.cusum_scale);
        let t = self.thresholds.thresholds;
        let fires = |s: f64, h: f64| s.is_finite() && s > h;
        let fired = Parts {
            innovation: fires(innovation, t.innovation),
            cusum: fires(cusum, t.cusum),
            intervals: fires(intervals, t.intervals),
        };
        self.degraded |= fires(cusum, self.thresholds.latch);
        if self.sensor_first.is_none() && (self.degraded || plant_flag) {
            self.sensor_first = Some(self.degraded);
        }
        SensorReading {
            statistics: Parts {
                innovation,
                cusum,
                intervals,
            },
            thresholds: t,
            fired,
            cusums,
            unusable,
            flagged: unusable || fired.each().iter().any(|&f| f),
            degraded: self.degraded,
            plant_left_to_sensor: plant_flag && self.sensor_first == Some(true),
        }
    }

    /// Before the normal is learnt: keeps the window's |ν|, and learns the normal at its end.
    fn learn(&mut self, residual: &[f64; 4]) {
        if self.readings <= NORMAL_FROM {
            return;
        }
        for (s, r) in self.samples.iter_mut().zip(residual) {
            if r.is_finite() {
                s.push(r.abs());
            }
        }
        if self.readings == NORMAL_FROM + NORMAL_READINGS {
            self.normal = Some(std::array::from_fn(|i| {
                let mut v = std::mem::take(&mut self.samples[i]);
                v.sort_by(f64::total_cmp);
                v.truncate((v.len() * 9).div_ceil(10));
                match v.iter().sum::<f64>() / v.len() as f64 {
                    m if m.is_finite() => m.max(MIN_NORMAL),
                    _ => f64::NAN,
                }
            }));
        }
    }

    /// The per-reading statistic against `normal`, and the CUSUMs advanced (a component not
    /// tested this reading keeps its CUSUMs).
    fn test(&mut self, residual: &[f64; 4], normal: &[f64; 4]) -> (f64, Cusums) {
        let mut innovation = f64::NAN;
        for i in 0..4 {
            let z = residual[i] / normal[i];
            if !z.is_finite() {
                continue;
            }
            let c = z.clamp(-CLIP, CLIP);
            let g = &mut self.g[i];
            g[0] = (g[0] + c - CUSUM_SLACK).max(0.0);
            g[1] = (g[1] - c - CUSUM_SLACK).max(0.0);
            g[2] = (g[2] + z.abs().min(2.0 * CLIP) - 1.0 - CUSUM_SLACK).max(0.0);
            // none climbs past the latch's reach: once there, the verdict holds what it found,
            // and a CUSUM capped there frees the flag sooner after a burst
            for (gj, scale) in g.iter_mut().zip(&self.thresholds.cusum_scale[i]) {
                *gj = gj.min(CUSUM_CEILING * self.thresholds.latch * scale);
            }
            innovation = innovation.max(z.abs());
        }
        (innovation, self.g)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    fn thresholds(innovation: f64, cusum: f64, intervals: f64) -> SensorThresholds {
        SensorThresholds {
            thresholds: Parts {
                innovation,
                cusum,
                intervals,
            },
            latch: 2.0 * cusum,
            budget: 0.01,
            ..SensorThresholds::never()
        }
    }

    /// Residuals of a sensor at its normal: uniform within ±`scale`.
    fn normal_residual(rng: &mut impl Rng, scale: f64) -> [f64; 4] {
        std::array::from_fn(|_| rng.random_range(-scale..scale))
    }

    fn stream(seed: u64) -> impl Rng {
        let first = crate::seed_register::SENSOR_MONITOR_TUNING.start;
        crate::seeding::stream(first + seed, crate::seeding::Stream::Noise)
    }

    #[test]
    fn the_normal_is_learnt_after_power_on_and_a_jump_beyond_it_fires_then_latches() {
        let mut rng = stream(0);
        let mut m = SensorMonitor::new(thresholds(4.0, 20.0, 1.0));
        for t in 1..=NORMAL_FROM + NORMAL_READINGS {
            let r = m.update(&normal_residual(&mut rng, 0.02), 0.5, false, false);
            assert!(
                r.statistics.innovation.is_nan(),
                "reading {t}: still learning"
            );
            assert!(!r.flagged && !r.degraded);
        }
        let normal = m.normal().unwrap();
        // |U(−0.02, 0.02)| without its largest tenth: 0.009 on average
        assert!(
            normal.iter().all(|&n| (0.006..0.012).contains(&n)),
            "{normal:?}"
        );
        let mut fired = 0;
        for _ in 0..500 {
            let r = m.update(&normal_residual(&mut rng, 0.02), 0.5, false, false);
            fired += u32::from(r.flagged);
            assert!(!r.degraded, "{r:?}");
        }
        assert!(
            fired <= 2,
            "a sensor at its normal fired {fired} times of 500"
        );
        // a jump of 0.1 on θ: ten of its normal, and it stays
        let mut jumped = 0;
        for k in 1..=40 {
            let mut r = normal_residual(&mut rng, 0.02);
            r[2] += 0.1;
            let s = m.update(&r, 0.5, false, false);
            assert!(s.fired.innovation && s.flagged, "{s:?}");
            if s.degraded {
                jumped = k;
                break;
            }
        }
        // the spread's CUSUM climbs 2.5 a reading (|z| clipped at 4), the mean's 1.5, to the latch at 40
        assert!((10..=30).contains(&jumped), "latched after {jumped}");
        assert!(
            m.update(&[0.0; 4], 0.5, false, false).degraded,
            "and it holds"
        );
        m.reset();
        assert!(m.normal().is_none() && !m.update(&[0.0; 4], 0.5, false, false).degraded);
    }

    #[test]
    fn a_slow_bias_no_reading_shows_is_found_by_the_cusum_and_bursts_do_not_charge_it() {
        let mut rng = stream(1);
        let mut m = SensorMonitor::new(thresholds(4.0, 30.0, f64::INFINITY));
        for _ in 0..NORMAL_FROM + NORMAL_READINGS {
            m.update(&normal_residual(&mut rng, 0.02), 0.0, false, false);
        }
        let normal = m.normal().unwrap()[2];
        // a zero-mean burst five times the normal: the spread's CUSUM and the per-reading
        // test's, not the mean's
        let mut burst = m.clone();
        let (mut mean, mut spread) = (0.0f64, 0.0f64);
        for _ in 0..50 {
            let s = burst.update(&normal_residual(&mut rng, 0.1), 0.0, false, false);
            mean = mean.max(s.cusums[2][0].max(s.cusums[2][1]));
            spread = s.cusums[2][2];
        }
        assert!(mean < 20.0, "the mean's CUSUM reached {mean} in a burst");
        assert!(spread > 40.0, "the spread's CUSUM reached {spread} only");
        let mut first = None;
        for t in 0..300u32 {
            let mut r = normal_residual(&mut rng, 0.02);
            r[2] += normal; // one normal's worth on θ, every reading
            let s = m.update(&r, 0.0, false, false);
            if s.fired.cusum {
                first.get_or_insert(t);
            }
        }
        let first = first.expect("the CUSUM never fired");
        assert!((20..120).contains(&first), "fired after {first} readings");
    }

    #[test]
    fn a_plant_flag_after_the_verdict_is_left_to_the_sensor_and_one_before_it_is_not() {
        let mut rng = stream(2);
        let (mut sensor, mut plant) = (
            SensorMonitor::new(thresholds(4.0, 20.0, f64::INFINITY)),
            SensorMonitor::new(thresholds(4.0, 20.0, f64::INFINITY)),
        );
        for _ in 0..NORMAL_FROM + NORMAL_READINGS {
            let r = normal_residual(&mut rng, 0.02);
            sensor.update(&r, 0.0, false, false);
            plant.update(&r, 0.0, false, false);
        }
        // a jump the verdict latches on, then the plant flag: the sensor's
        let mut r = normal_residual(&mut rng, 0.02);
        r[2] += 0.1;
        for _ in 0..30 {
            sensor.update(&r, 0.0, false, false);
        }
        let s = sensor.update(&r, 0.0, false, true);
        assert!(s.degraded && s.plant_left_to_sensor, "{s:?}");
        // the plant flag first, then the verdict: the plant's
        plant.update(&normal_residual(&mut rng, 0.02), 0.0, false, true);
        for _ in 0..30 {
            plant.update(&r, 0.0, false, true);
        }
        let p = plant.update(&r, 0.0, false, true);
        assert!(p.degraded && !p.plant_left_to_sensor, "{p:?}");
        assert!(
            !sensor.update(&r, 0.0, false, false).plant_left_to_sensor,
            "no flag, none left"
        );
    }

    #[test]
    fn the_intervals_fire_from_the_first_reading_and_an_unusable_reading_flags() {
        let mut m = SensorMonitor::new(thresholds(4.0, 20.0, 1.0));
        let r = m.update(&[f64::NAN; 4], 2.0, false, false);
        assert!(r.fired.intervals && r.flagged && !r.degraded);
        let r = m.update(&[f64::NAN; 4], 0.5, true, false);
        assert!(r.flagged && r.unusable && !r.fired.each().iter().any(|&f| f));
        assert!(
            !m.update(&[f64::NAN; 4], f64::NAN, false, false).flagged,
            "NaN never fires"
        );
    }

    #[test]
    fn calibration_scales_each_cusum_splits_the_budget_and_refuses_a_budget_by_name() {
        let reading = |i: u32, e: u32| {
            let s = f64::from(i);
            let mut cusums = [[s; 3]; 4];
            cusums[3][2] = 10.0 * s; // a CUSUM that runs higher at the normal
            SensorReading {
                statistics: Parts {
                    innovation: s,
                    cusum: f64::NAN,
                    intervals: 2.0 * s,
                },
                thresholds: SensorThresholds::never().thresholds,
                fired: Parts::default(),
                cusums: if i < 10 { [[f64::NAN; 3]; 4] } else { cusums },
                unusable: false,
                flagged: false,
                degraded: e > 1000,
                plant_left_to_sensor: false,
            }
        };
        let episodes: Vec<Vec<SensorReading>> = (0..30)
            .map(|e| (0..100).map(|i| reading(i + 100 * e, e)).collect())
            .collect();
        let t = SensorThresholds::calibrate(&episodes, 0.03).unwrap();
        // each at the 99 % quantile of 0 … 2999
        assert!((t.thresholds.innovation - 2969.0).abs() < 2.0, "{t:?}");
        assert!((t.thresholds.intervals - 2.0 * 2969.0).abs() < 4.0, "{t:?}");
        assert!((t.cusum_scale[0][0] - 2969.0).abs() < 2.0, "{t:?}");
        assert!((t.cusum_scale[3][2] - 29690.0).abs() < 20.0, "{t:?}");
        // scaled, every CUSUM reads the same: its 99 % quantile is 1; the latch, the 97 %
        // quantile of the 30 episodes' largest (episode 28's, 2899 / 2969)
        assert!((t.thresholds.cusum - 1.0).abs() < 1e-3, "{t:?}");
        assert!((t.latch - 2899.0 / 2969.0).abs() < 1e-3, "{t:?}");
        for bad in [0.0, 0.5, -0.1, f64::NAN, f64::INFINITY] {
            let e = SensorThresholds::calibrate(&episodes, bad)
                .unwrap_err()
                .to_string();
            assert!(e.contains("budget"), "{bad}: {e}");
        }
    }
}
