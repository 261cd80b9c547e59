//! Throttled warnings for what can happen every step (ROS's `RCLCPP_WARN_THROTTLE`): the first
//! at once (or the first few, a burst), then at most that many a period, the next one logged
//! saying how many were held back.

use std::time::{Duration, Instant};

/// At most one warning a [`Throttle::PERIOD`] unless told otherwise.
#[derive(Debug, Clone)]
pub struct Throttle {
    period: Duration,
    /// How many it logs a period.
    burst: u32,
    /// The start of the present period, and how many it logged in it.
    last: Option<Instant>,
    logged: u32,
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
        Self::with_burst(period, 1)
    }

    /// Up to `burst` (at least 1) a `period`: a few distinct bad inputs in a row are each
    /// logged, a flood of them is not.
    pub fn with_burst(period: Duration, burst: u32) -> Self {
        Self {
            period,
            burst: burst.max(1),
            last: None,
            logged: 0,
            held: 0,
        }
    }

    /// Whether to log an occurrence at `now`: Some(n) with the n occurrences held back since
    /// the last one logged, or None to hold this one back too.
    pub fn admit(&mut self, now: Instant) -> Option<u64> {
        match self.last {
            Some(t) if now.saturating_duration_since(t) < self.period => {
                if self.logged < self.burst {
                    self.logged += 1;
                    return Some(std::mem::take(&mut self.held));
                }
                self.held += 1;
                None
            }
            _ => {
                self.last = Some(now);
                self.logged = 1;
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

    #[test]
    fn a_burst_logs_the_first_few_of_each_period() {
        let mut t = Throttle::with_burst(Duration::from_millis(100), 3);
        let t0 = Instant::now();
        let ms = |k: u64| t0 + Duration::from_millis(k);
        let got: Vec<_> = (0..5).map(|k| t.admit(ms(k))).collect();
        assert_eq!(got, [Some(0), Some(0), Some(0), None, None]);
        assert_eq!(t.admit(ms(100)), Some(2));
        assert_eq!(t.admit(ms(101)), Some(0));
    }
}
