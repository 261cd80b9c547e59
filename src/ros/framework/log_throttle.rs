//! Throttled warnings for what can happen every step (ROS's `RCLCPP_WARN_THROTTLE`): the first
//! at once, then at most one a period, saying how many it stands for.

use std::time::{Duration, Instant};

/// At most one warning a [`Throttle::PERIOD`] unless told otherwise.
#[derive(Debug, Clone)]
pub struct Throttle {
    period: Duration,
    last: Option<Instant>,
    held: u64,
}

impl Default for Throttle {
    fn default() -> Self {
        Self::new(Self::PERIOD)
    }
}

impl Throttle {
    /// The default period.
    pub const PERIOD: Duration = Duration::from_secs(1);

    pub fn new(period: Duration) -> Self {
        Self {
            period,
            last: None,
            held: 0,
        }
    }

    /// Whether to log an occurrence at `now`: Some(n) with the n occurrences held back since
    /// the last one logged, or None to hold this one back too.
    pub fn admit(&mut self, now: Instant) -> Option<u64> {
        match self.last {
            Some(t) if now.saturating_duration_since(t) < self.period => {
                self.held += 1;
                None
            }
            _ => {
                self.last = Some(now);
                Some(std::mem::take(&mut self.held))
            }
        }
    }

    /// " (and N more like it since the last one logged)" for a held count, or "".
    pub fn suffix(held: u64) -> String {
        if held == 0 {
            String::new()
        } else {
            format!(" (and {held} more like it since the last one logged)")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_is_logged_then_one_a_period_counting_the_rest() {
        let mut t = Throttle::new(Duration::from_millis(100));
        let t0 = Instant::now();
        assert_eq!(t.admit(t0), Some(0));
        for k in 1..=5 {
            assert_eq!(t.admit(t0 + Duration::from_millis(10 * k)), None);
        }
        assert_eq!(t.admit(t0 + Duration::from_millis(100)), Some(5));
        assert_eq!(t.admit(t0 + Duration::from_millis(150)), None);
        assert_eq!(t.admit(t0 + Duration::from_millis(400)), Some(1));
        assert_eq!(Throttle::suffix(0), "");
        assert!(Throttle::suffix(3).contains("3 more"));
    }
}
