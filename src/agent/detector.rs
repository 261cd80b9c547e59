//! The noise detector behind every flag. Two statistics of the prediction intervals, each
//! tested against a threshold (the AIS) one step at a time:
//! - `widest`: the step's widest interval, max_a (U_a − L_a) — the thesis's test;
//! - `motion`: how far the interval widths moved since the previous step,
//!   Σ_a |w_a,t − w_a,t−1| (0 on an episode's first step). Clean trajectories are smooth, so
//!   the widths of a noise-aware agent drift slowly; a noisy observation makes them jump.
//!
//! Calibration ([`crate::agent::calibration`]) runs this very type over noiseless rollouts, so
//! the statistic calibrated is the statistic flagged.

use crate::env::N_ACTIONS;
use crate::error::Result;

/// Which statistic of the intervals a detector tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, strum::IntoStaticStr, strum::VariantArray)]
#[strum(serialize_all = "kebab-case")]
pub enum Statistic {
    /// max_a (U_a − L_a).
    #[default]
    Widest,
    /// Σ_a |w_a,t − w_a,t−1|.
    Motion,
}

crate::names::named_enum!(Statistic, "statistic", "detector statistic");

/// The step's widest interval (raw Q units).
pub fn widest(width: &[f32; N_ACTIONS]) -> f64 {
    width.iter().map(|&w| f64::from(w)).fold(f64::MIN, f64::max)
}

/// The AIS's rule, for every threshold a detector may test (a selection's AIS, a calibration's
/// widths and budgeted thresholds): a finite number > 0, refused naming `field`.
pub fn check_ais(field: &str, ais: f64) -> Result<()> {
    if ais.is_finite() && ais > 0.0 {
        return Ok(());
    }
    Err(crate::error::Error::invalid(
        field,
        format!("{} (must be a finite number > 0)", crate::error::shown(ais)),
    ))
}

/// Whether a step whose statistic is `statistic` is flagged against `ais`: the flag's rule,
/// which the offline detector and the monitor of a recorded run both apply. A non-finite
/// statistic never flags.
pub fn fires(statistic: f64, ais: f64) -> bool {
    statistic.is_finite() && statistic > ais
}

/// A per-episode detector; [`Detector::reset`] at every episode start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detector {
    statistic: Statistic,
    ais: f64,
    previous: Option<[f32; N_ACTIONS]>,
}

impl Detector {
    /// Flags a step when its `statistic` exceeds `ais`.
    pub fn new(statistic: Statistic, ais: f64) -> Self {
        Self {
            statistic,
            ais,
            previous: None,
        }
    }

    /// The statistic of a step with interval widths `width` (advancing the episode).
    pub fn statistic(&mut self, width: &[f32; N_ACTIONS]) -> f64 {
        match self.statistic {
            Statistic::Widest => widest(width),
            Statistic::Motion => {
                let m = self.previous.map_or(0.0, |p| {
                    (0..N_ACTIONS)
                        .map(|i| f64::from((width[i] - p[i]).abs()))
                        .sum()
                });
                self.previous = Some(*width);
                m
            }
        }
    }

    /// Takes one step's widths; (the statistic, whether the step is flagged). A non-finite
    /// statistic never flags.
    pub fn update(&mut self, width: &[f32; N_ACTIONS]) -> (f64, bool) {
        let s = self.statistic(width);
        (s, fires(s, self.ais))
    }

    /// Forgets the episode.
    pub fn reset(&mut self) {
        self.previous = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_widest_rule_is_strictly_wider_than_the_ais_on_the_widest_action() {
        let mut d = Detector::new(Statistic::Widest, 5.0);
        assert_eq!(d.update(&[1.0, 5.0]), (5.0, false));
        assert_eq!(d.update(&[5.5, 1.0]), (5.5, true));
        assert!(
            !d.update(&[f32::NAN, 1.0]).1,
            "NaN is ignored by the widest"
        );
        assert!(
            !d.update(&[f32::INFINITY, 1.0]).1,
            "an infinite width never flags"
        );
    }

    #[test]
    fn motion_sums_the_change_of_every_width_and_starts_at_zero() {
        let mut d = Detector::new(Statistic::Motion, 1.0);
        assert_eq!(d.update(&[50.0, 60.0]), (0.0, false), "first step");
        assert_eq!(d.update(&[50.5, 59.75]), (0.75, false));
        assert_eq!(d.update(&[51.0, 60.5]), (1.25, true));
        d.reset();
        assert_eq!(d.update(&[10.0, 10.0]), (0.0, false), "reset forgets");
    }

    #[test]
    fn names_round_trip_and_unknown_ones_are_named() {
        for &s in <Statistic as strum::VariantArray>::VARIANTS {
            assert_eq!(s.name().parse::<Statistic>().unwrap(), s);
        }
        assert!("cusum"
            .parse::<Statistic>()
            .unwrap_err()
            .to_string()
            .contains("cusum"));
    }
}
