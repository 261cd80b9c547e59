//! The platform's real-time floor, measured beside the node set: a bare timer thread that
//! sleeps to each tick of the simulator's period and records how late it woke. A stall of the
//! machine (a VM descheduled, a page fault storm) delays it as much as any node, so a deadline
//! miss that coincides with one of its stalls is the platform's, not the node set's.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::ros::framework::latency::Histogram;

/// A timer woken later than this past its tick counts as stalled.
pub const STALL: Duration = Duration::from_millis(10);

/// What the bare timer saw.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Floor {
    pub ticks: u64,
    /// Wake-up lateness of the ticks, microseconds.
    pub late: Histogram,
    /// (tick, woke) of every stall.
    pub stalls: Vec<(Instant, Instant)>,
}

impl Floor {
    /// The `p`-quantile of the lateness, microseconds (0 without ticks).
    pub fn late_quantile_us(&self, p: f64) -> f64 {
        self.late.quantile_us(p)
    }

    /// How many of the `misses` — (state published, tick that found no command) — overlap a
    /// stall of the bare timer.
    pub fn platform_misses(&self, misses: &[(Instant, Instant)]) -> usize {
        misses
            .iter()
            .filter(|(from, to)| self.stalls.iter().any(|(a, b)| a <= to && b >= from))
            .count()
    }
}

/// The running probe; [`Probe::finish`] stops it.
pub struct Probe {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Floor>>,
}

impl Probe {
    /// Starts a bare timer at `period`.
    pub fn start(period: Duration) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name("floor".into())
            .spawn(move || {
                let mut floor = Floor::default();
                let start = Instant::now();
                let mut k: u32 = 1;
                while !flag.load(Ordering::Relaxed) {
                    let due = start + period * k;
                    if let Some(d) = due.checked_duration_since(Instant::now()) {
                        std::thread::sleep(d);
                    }
                    let woke = Instant::now();
                    let late = woke.saturating_duration_since(due);
                    floor.ticks += 1;
                    floor.late.record(late.as_secs_f64() * 1e6);
                    if late > STALL {
                        floor.stalls.push((due, woke));
                    }
                    k = k.saturating_add(1);
                }
                floor
            })
            .ok();
        Self { stop, thread }
    }

    /// Stops the timer and returns what it saw (empty if its thread could not start).
    pub fn finish(mut self) -> Floor {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .take()
            .and_then(|t| t.join().ok())
            .unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_miss_is_the_platforms_when_a_stall_overlaps_it() {
        let t0 = Instant::now();
        let ms = |n: u64| t0 + Duration::from_millis(n);
        let mut late = Histogram::default();
        for us in [0.0, 10.0, 25_000.0] {
            late.record(us);
        }
        let floor = Floor {
            ticks: 3,
            late,
            stalls: vec![(ms(100), ms(125))],
        };
        let misses = [(ms(90), ms(110)), (ms(120), ms(140)), (ms(200), ms(220))];
        assert_eq!(floor.platform_misses(&misses), 2);
        assert_eq!(floor.late_quantile_us(1.0), 25_000.0);
    }

    #[test]
    fn the_probe_never_ticks_before_its_period() {
        let started = Instant::now();
        let p = Probe::start(Duration::from_millis(2));
        std::thread::sleep(Duration::from_millis(50));
        let f = p.finish();
        let most = started.elapsed().as_millis() as u64 / 2 + 1;
        assert!(
            (1..=most).contains(&f.ticks),
            "{} ticks, at most {most}",
            f.ticks
        );
        assert_eq!(f.late.len(), f.ticks);
    }
}
