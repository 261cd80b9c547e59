//! The rail guard of a robot's continuous run: near the end of the cart's rail, the LQR on the
//! state estimate (which holds the cart at the rail's middle) acts in place of the networks
//! until the cart is back near the middle. CartPole-v1's networks were trained on 500-step
//! episodes that end at the rail, so nothing taught them to keep the cart centred for minutes:
//! under heavy noise and pushes they let it wander off the rail with the pole upright. The lab's
//! episodes (the thesis's evaluation) run without it.

use crate::error::{Error, Result};

/// Past this share of the half-travel, where the cart will be in [`LOOKAHEAD_S`], the guard
/// takes over.
pub const ENTER: f64 = 0.5;
/// Within this share of the half-travel (the cart's position now), it hands back.
pub const EXIT: f64 = 0.15;
/// How far ahead the guard looks at the cart's velocity, seconds.
pub const LOOKAHEAD_S: f64 = 0.5;
/// CartPole-v1's rail: an episode ends 2.4 m from the middle.
pub const CARTPOLE_HALF_TRAVEL_M: f64 = 2.4;

/// The guard over a rail of half-travel `half_travel_m` around the cart's 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RailGuard {
    half_travel_m: f64,
    acting: bool,
}

impl RailGuard {
    /// A guard for a rail reaching `half_travel_m` metres either side of the cart's 0; it must
    /// be finite and in (0, 1000].
    pub fn new(half_travel_m: f64) -> Result<Self> {
        if !(half_travel_m.is_finite() && half_travel_m > 0.0 && half_travel_m <= 1000.0) {
            return Err(Error::invalid(
                "rail",
                format!("{half_travel_m} m (the cart's travel either side of 0, in (0, 1000]; 0 for no guard)"),
            ));
        }
        Ok(Self {
            half_travel_m,
            acting: false,
        })
    }

    /// The guard for `half_travel_m` (0: none).
    pub fn optional(half_travel_m: f64) -> Result<Option<Self>> {
        if half_travel_m == 0.0 {
            Ok(None)
        } else {
            Self::new(half_travel_m).map(Some)
        }
    }

    /// Whether the guard acts at the estimated state `[x, ẋ, θ, θ̇]`.
    pub fn acts(&mut self, state: &[f64; 4]) -> bool {
        let (x, v) = (state[0], state[1]);
        if (x + v * LOOKAHEAD_S).abs() > ENTER * self.half_travel_m {
            self.acting = true;
        } else if x.abs() < EXIT * self.half_travel_m {
            self.acting = false;
        }
        self.acting
    }

    /// A new start (a reset of the plant): the guard waits for the rail's end again.
    pub fn reset(&mut self) {
        self.acting = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn it_takes_over_heading_for_the_rails_end_and_hands_back_near_the_middle() {
        let mut g = RailGuard::new(1.8).unwrap();
        // in the middle and slow: the networks act
        assert!(!g.acts(&[0.3, 0.2, 0.0, 0.0]));
        // 0.8 m out at 0.4 m/s: in half a second past 0.9 m, so the guard acts
        assert!(g.acts(&[0.8, 0.4, 0.0, 0.0]));
        // on its way back it keeps acting until within 0.27 m of the middle
        assert!(g.acts(&[0.5, -0.5, 0.0, 0.0]));
        assert!(g.acts(&[0.3, -0.1, 0.0, 0.0]));
        assert!(!g.acts(&[0.2, -0.1, 0.0, 0.0]));
        // either side
        assert!(g.acts(&[-1.0, 0.0, 0.0, 0.0]));
        g.reset();
        assert!(!g.acts(&[0.3, 0.0, 0.0, 0.0]));
        assert!(RailGuard::optional(0.0).unwrap().is_none());
        for bad in [-1.0, f64::NAN, f64::INFINITY, 1e4] {
            let e = RailGuard::new(bad).unwrap_err().to_string();
            assert!(e.contains("rail"), "{e}");
        }
    }
}
