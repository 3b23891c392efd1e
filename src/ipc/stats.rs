//! Tick-timing statistics of a real-time loop: a histogram of lateness (how long after its
//! deadline a tick started) at 1 µs resolution up to 50 ms, exact maximum, late-tick count.
//! Recording never allocates.

/// Histogram buckets (1 µs each); later ticks fall in the last one.
pub const BUCKETS: usize = 50_000;

/// Lateness statistics.
#[derive(Clone, Debug)]
pub struct TickStats {
    counts: Vec<u32>,
    ticks: u64,
    late: u64,
    max_ns: u64,
    sum_ns: u128,
    late_threshold_ns: u64,
}

/// A summary of [`TickStats`].
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Summary {
    /// Ticks recorded.
    pub ticks: u64,
    /// Ticks later than the threshold.
    pub late_ticks: u64,
    /// The threshold (µs).
    pub late_threshold_us: f64,
    /// Median lateness (µs).
    pub p50_us: f64,
    /// 99th percentile (µs).
    pub p99_us: f64,
    /// 99.9th percentile (µs).
    pub p999_us: f64,
    /// Largest lateness (µs).
    pub max_us: f64,
    /// Mean lateness (µs).
    pub mean_us: f64,
}

impl TickStats {
    /// Empty statistics; a tick is late when it starts more than `late_threshold_ns` after
    /// its deadline.
    pub fn new(late_threshold_ns: u64) -> TickStats {
        TickStats {
            counts: vec![0; BUCKETS],
            ticks: 0,
            late: 0,
            max_ns: 0,
            sum_ns: 0,
            late_threshold_ns,
        }
    }

    /// Records one tick's lateness.
    #[inline]
    pub fn record(&mut self, lateness_ns: u64) {
        let b = ((lateness_ns / 1000) as usize).min(BUCKETS - 1);
        self.counts[b] = self.counts[b].saturating_add(1);
        self.ticks += 1;
        self.sum_ns += lateness_ns as u128;
        self.max_ns = self.max_ns.max(lateness_ns);
        if lateness_ns > self.late_threshold_ns {
            self.late += 1;
        }
    }

    /// Writes every page of the histogram once (so that recording never faults).
    pub fn prefault(&mut self) {
        // SAFETY: the histogram is plain integers, all initialised.
        unsafe { super::rt::prefault(&mut self.counts) };
    }

    /// Ticks recorded.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// Late ticks.
    pub fn late(&self) -> u64 {
        self.late
    }

    /// Largest lateness (ns).
    pub fn max_ns(&self) -> u64 {
        self.max_ns
    }

    /// The lateness (ns, upper edge of its bucket) below which a fraction `q` of ticks lie.
    pub fn quantile_ns(&self, q: f64) -> u64 {
        if self.ticks == 0 {
            return 0;
        }
        let want = ((q * self.ticks as f64).ceil() as u64).clamp(1, self.ticks);
        let mut seen = 0u64;
        for (b, &c) in self.counts.iter().enumerate() {
            seen += c as u64;
            if seen >= want {
                return (((b + 1) * 1000) as u64).min(self.max_ns.max(1));
            }
        }
        self.max_ns
    }

    /// The summary.
    pub fn summary(&self) -> Summary {
        let us = |ns: u64| ns as f64 / 1000.0;
        Summary {
            ticks: self.ticks,
            late_ticks: self.late,
            late_threshold_us: us(self.late_threshold_ns),
            p50_us: us(self.quantile_ns(0.5)),
            p99_us: us(self.quantile_ns(0.99)),
            p999_us: us(self.quantile_ns(0.999)),
            max_us: us(self.max_ns),
            mean_us: if self.ticks > 0 {
                self.sum_ns as f64 / self.ticks as f64 / 1000.0
            } else {
                0.0
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles() {
        let mut s = TickStats::new(1_000_000);
        for i in 0..1000u64 {
            s.record(i * 1000 + 500);
        }
        s.record(2_000_000);
        let m = s.summary();
        assert_eq!(m.ticks, 1001);
        assert_eq!(m.late_ticks, 1);
        assert!((m.p50_us - 501.0).abs() <= 1.0, "{m:?}");
        assert!((m.max_us - 2000.0).abs() < 1e-9);
    }
}
