//! The policy on a robot's stream of stamped readings (the robot contract): no episodes and no
//! step counter. A reading is placed from its stamp on the controller's grid of
//! [`PERIOD_S`]-long periods, counted from the last reset (the networks and the filters step
//! at CartPole's 20 ms); the first reading of a new period is decided, later ones in the same
//! period are not (the controller keeps its own rate, whatever the sensor's), periods without
//! a reading are predicted through, and a reading older than the newest decided is dropped. The
//! plant's resets — time going back further than [`Timing::max_gap_s`], a gap longer than
//! that, positions the filter cannot explain for [`Timing::jump_periods`] decisions running,
//! or a reset asked for — restart the filter and the selector.

use crate::agent::policy_core::{Outcome, PolicyCore};
use crate::agent::selection::Decision;
use crate::env::TAU;
use crate::error::{Error, Result};

/// The controller's period: CartPole-v1's step, the one its networks and filters know.
pub const PERIOD_S: f64 = TAU;

/// How readings are placed in time and when a plant is taken to have been reset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    /// The longest gap predicted over, and the furthest back a stamp may go before the
    /// plant's time is taken to have restarted (seconds).
    pub max_gap_s: f64,
    /// A stamp this close before a period's start counts in that period (a sensor's jitter).
    pub tolerance_s: f64,
    /// Decisions running whose reading is beyond the filter's explanation before a reset.
    pub jump_periods: u32,
    /// What is beyond it: a largest innovation over this many standard deviations, with the
    /// cart's or the pole's position further than [`Self::jump_floor`] from the estimate.
    pub jump_sigmas: f64,
    /// Metres for the cart, radians for the pole.
    pub jump_floor: [f64; 2],
    /// What the plant starts from after a power-on or a reset asked for (standard deviations
    /// around rest, upright at the origin; None: nothing known, the first reading is taken as
    /// it is). A jump or a gap says nothing of where the plant is, so it starts from the
    /// reading.
    pub start: Option<[f64; 4]>,
}

/// CartPole-v1's start: every component uniform in ±0.05, standard deviation 0.05/√3.
pub const GYMNASIUM_START: [f64; 4] = [0.05 / 1.732_050_807_568_877_2; 4];

impl Default for Timing {
    fn default() -> Self {
        Self {
            max_gap_s: 1.0,
            tolerance_s: PERIOD_S / 10.0,
            jump_periods: 3,
            jump_sigmas: 8.0,
            jump_floor: [0.1, 0.1],
            start: Some(GYMNASIUM_START),
        }
    }
}

/// Why the controllers started afresh.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResetCause {
    /// The first reading.
    PowerOn,
    /// A reset of the plant was announced (the node's `~/reset`: put back at its start).
    Asked,
    /// New settings (a parameter change): the controllers start afresh where the plant is.
    Settings,
    /// The stamps went back further than the longest gap: the plant's clock restarted.
    TimeBack,
    /// No reading for longer than the longest gap.
    Gap,
    /// The readings jumped where the filter could not follow (the plant was moved or reset).
    Jump,
}

impl ResetCause {
    pub fn name(self) -> &'static str {
        match self {
            Self::PowerOn => "power-on",
            Self::Asked => "asked",
            Self::Settings => "new settings",
            Self::TimeBack => "time went back",
            Self::Gap => "gap",
            Self::Jump => "jump",
        }
    }
}

/// What one reading led to.
#[derive(Debug, Clone, PartialEq)]
pub enum Reading {
    /// A new decision, for the period `period` since the last reset (`reset`: this reading
    /// started it).
    Decided {
        decision: Box<Decision>,
        period: u32,
        reset: Option<ResetCause>,
        /// Periods since the last decision that had no reading (predicted through).
        missed: u32,
    },
    /// The period was decided already (a sensor faster than the controller).
    SamePeriod,
    /// Older than the newest reading decided: dropped.
    Stale,
}

/// The policy over a robot's readings.
#[derive(Debug, Clone)]
pub struct RobotCore {
    core: PolicyCore,
    timing: Timing,
    /// The stamp of the first reading since the last reset: period 0.
    origin: Option<f64>,
    /// The newest period decided and its reading's stamp.
    newest: Option<(u32, f64)>,
    resets: u32,
    /// A restart asked for, at the next reading (stamped after `asked_after`, when given).
    asked: Option<ResetCause>,
    asked_after: Option<f64>,
    /// Decisions running whose reading the filter could not explain.
    far: Option<Far>,
}

/// A run of readings displaced one way from the filter's estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Far {
    /// 0: the cart's position, 2: the pole's angle.
    component: usize,
    sign: f64,
    periods: u32,
}

impl RobotCore {
    /// The robot loop over `core` (made continuous: no episode length).
    pub fn new(core: PolicyCore, timing: Timing) -> Self {
        Self {
            core: core.continuous(),
            timing,
            origin: None,
            newest: None,
            resets: 0,
            asked: None,
            asked_after: None,
            far: None,
        }
    }

    /// The policy core (its controllers replaced on a settings change).
    pub fn core_mut(&mut self) -> &mut PolicyCore {
        &mut self.core
    }

    /// Restarts since the power-on (the diagnostics' `episode`).
    pub fn resets(&self) -> u32 {
        self.resets
    }

    /// The plant was put back at its start at `instant` (the node's time, seconds; None: now):
    /// the controllers start afresh, from the start prior ([`Timing::start`]), at the first
    /// reading stamped after it — not at a reading of the plant before it, still on its way.
    pub fn reset(&mut self, instant: Option<f64>) {
        self.asked = Some(ResetCause::Asked);
        self.asked_after = instant;
    }

    /// Whether a reset asked for waits for a reading stamped after its instant.
    pub fn reset_pending(&self) -> bool {
        self.asked == Some(ResetCause::Asked)
    }

    /// New settings: the controllers start afresh at the next reading, from that reading.
    pub fn restart_controllers(&mut self) {
        self.asked.get_or_insert(ResetCause::Settings);
    }

    /// The node's clock went back (`/clock` under `use_sim_time`: the simulator reset): the
    /// controllers start afresh at the next reading, whatever its stamp.
    pub fn clock_went_back(&mut self) {
        self.asked.get_or_insert(ResetCause::TimeBack);
        self.asked_after = None; // an instant on the clock before it went back says nothing
    }

    /// The stamp of the newest reading decided since the last restart (None before the
    /// first).
    pub fn newest_stamp(&self) -> Option<f64> {
        self.newest.map(|(_, stamp)| stamp)
    }

    /// Refuses a stamp further ahead of the node's clock `now_s` than the longest gap (a
    /// sensor whose clock is out of step with the node's): taken, it would be the newest, and
    /// every right one after it would read as time going back.
    pub fn check_not_ahead(&self, stamp_s: f64, now_s: f64) -> Result<()> {
        let ahead = stamp_s - now_s;
        if ahead > self.timing.max_gap_s {
            return Err(Error::invalid(
                "stamp",
                format!(
                    "{stamp_s:.3} s is {ahead:.3} s ahead of this node's clock ({now_s:.3} s): \
                     the sensor's clock is out of step with the node's (sync the machines' \
                     clocks; under use_sim_time, the node follows the plant's /clock)"
                ),
            ));
        }
        Ok(())
    }

    /// Takes the reading `state` (`[x, x_dot, theta, theta_dot]`) stamped `stamp_s`
    /// seconds.
    pub fn reading(&mut self, stamp_s: f64, state: &[f64; 4]) -> Result<Reading> {
        if !stamp_s.is_finite() {
            return Err(Error::invalid(
                "stamp",
                format!("{stamp_s} s (must be finite)"),
            ));
        }
        let t = self.timing;
        let cause = match (self.origin, self.newest) {
            // whatever was asked before the first reading, this is the power-on
            (None, _) | (_, None) => Some(ResetCause::PowerOn),
            _ if self.asked.is_some() && self.asked_after.is_none_or(|t| stamp_s > t) => self.asked,
            (Some(_), Some((_, last))) if stamp_s < last - t.max_gap_s => {
                Some(ResetCause::TimeBack)
            }
            (Some(_), Some((_, last))) if stamp_s > last + t.max_gap_s => Some(ResetCause::Gap),
            (Some(_), Some((_, last))) if stamp_s < last => return Ok(Reading::Stale),
            _ => None,
        };
        if let Some(cause) = cause {
            return self.restart(cause, stamp_s, state);
        }
        let origin = self.origin.unwrap_or(stamp_s);
        let period = period_of(stamp_s - origin, t.tolerance_s);
        let (last_period, _) = self.newest.unwrap_or((0, stamp_s));
        if period <= last_period {
            return Ok(Reading::SamePeriod);
        }
        let obs = state.map(|v| v as f32);
        let (decision, missed) = match self.core.observe(self.resets, period, false, &obs)? {
            Outcome::Decided { decision, .. } => (decision, period - last_period - 1),
            other => {
                return Err(Error::invalid(
                    "reading",
                    format!("period {period} since the last reset was not decided: {other:?}"),
                ))
            }
        };
        self.newest = Some((period, stamp_s));
        self.far = self.beyond_the_filter(&decision, state);
        if self.far.is_some_and(|f| f.periods >= t.jump_periods) {
            return self.restart(ResetCause::Jump, stamp_s, state);
        }
        Ok(Reading::Decided {
            decision: Box::new(decision),
            period,
            reset: None,
            missed,
        })
    }

    /// The readings running that the filter could not explain, with `state`'s: the first
    /// with its innovation past [`Timing::jump_sigmas`] and a position further than the floor
    /// from the estimate, the next ones displaced the same way past the floor (the adaptive
    /// filter skips the first ones and then takes the sensor for noisier: noise scatters both
    /// ways, a moved plant stays on one side).
    fn beyond_the_filter(&self, d: &Decision, state: &[f64; 4]) -> Option<Far> {
        let est = d.estimate?;
        let t = self.timing;
        let off = |i: usize, floor: f64| {
            let r = state[i] - est[i];
            (r.abs() > floor).then_some(r.signum())
        };
        let displaced = [(0, off(0, t.jump_floor[0])), (2, off(2, t.jump_floor[1]))];
        match self.far {
            Some(f) => displaced
                .iter()
                .any(|&(i, s)| i == f.component && s == Some(f.sign))
                .then_some(Far {
                    periods: f.periods + 1,
                    ..f
                }),
            None if d.innovation.is_some_and(|v| v > t.jump_sigmas) => {
                displaced.iter().find_map(|&(component, s)| {
                    s.map(|sign| Far {
                        component,
                        sign,
                        periods: 1,
                    })
                })
            }
            None => None,
        }
    }

    /// Starts the controllers afresh at this reading (period 0 of reset `resets`).
    fn restart(&mut self, cause: ResetCause, stamp_s: f64, state: &[f64; 4]) -> Result<Reading> {
        if self.origin.is_some() {
            self.resets = self.resets.wrapping_add(1);
        }
        self.asked = None;
        self.asked_after = None;
        self.far = None;
        self.origin = Some(stamp_s);
        self.newest = Some((0, stamp_s));
        if let (Some(std), ResetCause::PowerOn | ResetCause::Asked) = (self.timing.start, cause) {
            self.core.expect_start(std);
        }
        // the plant's restarts (power-on, `~/reset`) start the sensor monitor afresh; the others
        // (a gap, a jump, the clock back, new settings) are no new sensor
        if !matches!(cause, ResetCause::PowerOn | ResetCause::Asked) {
            self.core.keep_sensor_at_restart();
        }
        let obs = state.map(|v| v as f32);
        match self.core.observe(self.resets, 0, false, &obs)? {
            Outcome::Decided { decision, .. } => Ok(Reading::Decided {
                decision: Box::new(decision),
                period: 0,
                reset: Some(cause),
                missed: 0,
            }),
            other => Err(Error::invalid(
                "reading",
                format!("the first period after a reset was not decided: {other:?}"),
            )),
        }
    }
}

/// The period a reading `elapsed_s` after the origin falls in: a stamp up to `tolerance_s`
/// early counts in the next period.
fn period_of(elapsed_s: f64, tolerance_s: f64) -> u32 {
    let p = ((elapsed_s + tolerance_s) / PERIOD_S).floor();
    if p <= 0.0 {
        0
    } else if p >= f64::from(u32::MAX) {
        u32::MAX
    } else {
        p as u32
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::selection::Mode;
    use crate::agent::PiController;
    use crate::control::KfSigma;
    use crate::env::Physics;

    fn robot() -> RobotCore {
        RobotCore::new(PolicyCore::new(controller(), None), Timing::default())
    }

    /// A robot loop whose actions the LQR takes (on the reading), as a balancing controller.
    fn robot_with_lqr() -> RobotCore {
        let lqr = crate::control::ReferenceController::new(None);
        RobotCore::new(PolicyCore::new(controller(), Some(lqr)), Timing::default())
    }

    /// The IPIV controller on an untrained network, with the told-nothing learning filter.
    fn controller() -> PiController {
        let filter = KfSigma::Auto
            .filter(
                crate::control::Model::Learned,
                crate::env::noise::NoiseKind::Uniform,
                0,
            )
            .unwrap();
        crate::agent::policy_core::untrained_controller(Mode::Estimate, Some(filter))
    }

    fn decided(r: Reading) -> (u32, Option<ResetCause>, u32) {
        match r {
            Reading::Decided {
                period,
                reset,
                missed,
                ..
            } => (period, reset, missed),
            other => panic!("not decided: {other:?}"),
        }
    }

    const S: [f64; 4] = [0.0, 0.0, 0.01, 0.0];

    #[test]
    fn readings_are_decided_once_per_period_from_their_stamps() {
        let mut r = robot();
        assert_eq!(
            decided(r.reading(100.0, &S).unwrap()),
            (0, Some(ResetCause::PowerOn), 0)
        );
        // a 1 kHz sensor: the rest of the period is not decided again
        for k in 1..18 {
            assert_eq!(
                r.reading(100.0 + 0.001 * k as f64, &S).unwrap(),
                Reading::SamePeriod
            );
        }
        // a little early still counts in the next period (jitter)
        assert_eq!(decided(r.reading(100.0195, &S).unwrap()), (1, None, 0));
        // two periods without a reading are predicted through
        assert_eq!(decided(r.reading(100.08, &S).unwrap()), (4, None, 2));
        // a late reading from before the newest is dropped
        assert_eq!(r.reading(100.05, &S).unwrap(), Reading::Stale);
        assert!(r
            .reading(f64::NAN, &S)
            .unwrap_err()
            .to_string()
            .contains("stamp"));
    }

    #[test]
    fn a_plant_reset_restarts_the_controllers() {
        let mut r = robot();
        r.clock_went_back(); // before the first reading: that is still the power-on
        assert_eq!(
            decided(r.reading(5.0, &S).unwrap()),
            (0, Some(ResetCause::PowerOn), 0)
        );
        decided(r.reading(5.02, &S).unwrap());
        // a simulator reset its clock
        assert_eq!(
            decided(r.reading(0.0, &S).unwrap()),
            (0, Some(ResetCause::TimeBack), 0)
        );
        // nothing for two seconds
        assert_eq!(
            decided(r.reading(2.5, &S).unwrap()),
            (0, Some(ResetCause::Gap), 0)
        );
        r.reset(Some(2.51));
        r.restart_controllers(); // an announced reset is not taken back by new settings
                                 // a reading from before the reset, still on its way, is the old plant's
        assert_eq!(r.reading(2.505, &S).unwrap(), Reading::SamePeriod);
        assert!(r.reset_pending());
        assert_eq!(
            decided(r.reading(2.52, &S).unwrap()),
            (0, Some(ResetCause::Asked), 0)
        );
        r.restart_controllers();
        assert_eq!(
            decided(r.reading(2.54, &S).unwrap()),
            (0, Some(ResetCause::Settings), 0)
        );
        assert_eq!(r.resets(), 4);
        // the node's /clock went back by less than the longest gap: not stale, a restart
        r.clock_went_back();
        assert_eq!(
            decided(r.reading(2.3, &S).unwrap()),
            (0, Some(ResetCause::TimeBack), 0)
        );
        assert_eq!(r.resets(), 5);
        // a stamp more than the longest gap ahead of the node's clock is refused by name
        r.check_not_ahead(3.3, 2.5).unwrap();
        let e = r.check_not_ahead(1e9, 2.5).unwrap_err().to_string();
        assert!(e.contains("ahead of this node's clock"), "{e}");
        // four seconds balancing a CartPole (the LQR acting; the filter learns the sensor is
        // clean), then the cart put down half a metre away: a jump within a few periods
        let mut r = robot_with_lqr();
        let mut state = S;
        let mut causes = Vec::new();
        for k in 0..210 {
            if k == 200 {
                state[0] += 0.5;
            }
            let Reading::Decided {
                decision, reset, ..
            } = r.reading(PERIOD_S * f64::from(k), &state).unwrap()
            else {
                panic!("period {k} not decided");
            };
            causes.push(reset);
            state = crate::env::Params::default().step(state, Physics::force(decision.action));
        }
        assert_eq!(causes[0], Some(ResetCause::PowerOn));
        assert!(causes[1..200].iter().all(Option::is_none), "{causes:?}");
        let jump = causes.iter().rposition(|c| *c == Some(ResetCause::Jump));
        assert_eq!(
            jump,
            Some(199 + Timing::default().jump_periods as usize),
            "{causes:?}"
        );
        assert_eq!(r.resets(), 1);
    }
}
