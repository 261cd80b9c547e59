//! A fixed-memory latency histogram for runs of any length: 1 µs bins up to 100 ms, above that
//! an overflow count, and the exact maximum — the median, 99th percentile and maximum the
//! simulator and the platform floor report, without keeping one value per step.

/// Bins of 1 µs cover latencies below this many microseconds.
const BINS: usize = 100_000;

#[derive(Debug, Clone, PartialEq)]
pub struct Histogram {
    counts: Vec<u32>,
    over: u64,
    n: u64,
    max_us: f64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self {
            counts: vec![0; BINS],
            over: 0,
            n: 0,
            max_us: 0.0,
        }
    }
}

impl Histogram {
    /// Records one latency, microseconds (negative or non-finite values count as 0).
    pub fn record(&mut self, us: f64) {
        let us = if us.is_finite() { us.max(0.0) } else { 0.0 };
        self.n += 1;
        self.max_us = self.max_us.max(us);
        match self.counts.get_mut(us as usize) {
            Some(c) => *c = c.saturating_add(1),
            None => self.over += 1,
        }
    }

    /// Values recorded.
    pub fn len(&self) -> u64 {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The `p`-quantile to 1 µs (the maximum for p = 1 and beyond the bins; 0 when empty).
    pub fn quantile_us(&self, p: f64) -> f64 {
        if self.n == 0 {
            return 0.0;
        }
        if p >= 1.0 {
            return self.max_us;
        }
        let rank = ((self.n - 1) as f64 * p.max(0.0)).round() as u64;
        let mut seen = 0u64;
        for (us, &c) in self.counts.iter().enumerate() {
            seen += u64::from(c);
            if seen > rank {
                return us as f64;
            }
        }
        self.max_us
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_the_sorted_values_to_a_microsecond() {
        let mut h = Histogram::default();
        let values: Vec<f64> = (0..1000).map(|k| f64::from(k) * 7.3).collect();
        for &v in &values {
            h.record(v);
        }
        for p in [0.0, 0.5, 0.99] {
            let exact = values[((values.len() - 1) as f64 * p).round() as usize];
            assert!(
                (h.quantile_us(p) - exact).abs() <= 1.0,
                "p{p}: {} vs {exact}",
                h.quantile_us(p)
            );
        }
        assert_eq!(h.quantile_us(1.0), 999.0 * 7.3);
        h.record(5e6); // beyond the bins: counted, and the maximum
        assert_eq!((h.len(), h.quantile_us(1.0)), (1001, 5e6));
        h.record(f64::NAN); // counted as 0 µs
        assert_eq!((h.len(), h.quantile_us(0.0)), (1002, 0.0));
        assert!(Histogram::default().is_empty() && Histogram::default().quantile_us(0.5) == 0.0);
    }
}
