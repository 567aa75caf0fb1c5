//! A fixed-bucket latency histogram that records without allocating: 1 µs buckets up to 2 ms,
//! 100 µs buckets up to 100 ms, and an overflow bucket, with the exact minimum and maximum.

/// 1 µs buckets below this \[µs\].
const FINE_LIMIT_US: u64 = 2_000;
/// 100 µs buckets below this \[µs\].
const COARSE_LIMIT_US: u64 = 100_000;
const COARSE_STEP_US: u64 = 100;
const BUCKETS: usize =
    FINE_LIMIT_US as usize + ((COARSE_LIMIT_US - FINE_LIMIT_US) / COARSE_STEP_US) as usize + 1;

/// Latency histogram in nanoseconds; `record` is O(1) and allocation-free.
#[derive(Clone)]
pub struct Histogram {
    counts: [u64; BUCKETS],
    total: u64,
    min_ns: u64,
    max_ns: u64,
    sum_ns: u128,
}

impl std::fmt::Debug for Histogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Histogram")
            .field("count", &self.total)
            .field("min_ns", &self.min_ns)
            .field("max_ns", &self.max_ns)
            .finish()
    }
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

/// The five figures a latency report quotes \[µs\] (also the JSON object scripts read).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Summary {
    /// Smallest value.
    pub min_us: f64,
    /// Median.
    pub p50_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// 99.9th percentile.
    pub p999_us: f64,
    /// Largest value.
    pub max_us: f64,
}

impl Histogram {
    /// An empty histogram.
    pub const fn new() -> Histogram {
        Histogram {
            counts: [0; BUCKETS],
            total: 0,
            min_ns: u64::MAX,
            max_ns: 0,
            sum_ns: 0,
        }
    }

    fn bucket(us: u64) -> usize {
        if us < FINE_LIMIT_US {
            us as usize
        } else if us < COARSE_LIMIT_US {
            (FINE_LIMIT_US + (us - FINE_LIMIT_US) / COARSE_STEP_US) as usize
        } else {
            BUCKETS - 1
        }
    }

    /// Lower edge of a bucket \[µs\].
    fn bucket_floor_us(b: usize) -> u64 {
        let b = b as u64;
        if b < FINE_LIMIT_US {
            b
        } else {
            FINE_LIMIT_US + (b - FINE_LIMIT_US) * COARSE_STEP_US
        }
    }

    /// Records one value \[ns\].
    #[inline]
    pub fn record(&mut self, ns: u64) {
        self.counts[Self::bucket(ns / 1000)] += 1;
        self.total += 1;
        self.min_ns = self.min_ns.min(ns);
        self.max_ns = self.max_ns.max(ns);
        self.sum_ns += u128::from(ns);
    }

    /// Number of values recorded.
    pub fn count(&self) -> u64 {
        self.total
    }

    /// Mean \[µs\].
    pub fn mean_us(&self) -> f64 {
        if self.total == 0 {
            0.0
        } else {
            self.sum_ns as f64 / self.total as f64 / 1000.0
        }
    }

    /// The value \[µs\] below which a share `q` (0..1) of the values lie, to the bucket's
    /// resolution (1 µs below 2 ms), clamped to the exact min and max.
    pub fn quantile_us(&self, q: f64) -> f64 {
        if self.total == 0 {
            return 0.0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (b, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                let v = Self::bucket_floor_us(b) as f64;
                return v.clamp(self.min_ns as f64 / 1000.0, self.max_ns as f64 / 1000.0);
            }
        }
        self.max_ns as f64 / 1000.0
    }

    /// min / p50 / p99 / p99.9 / max.
    pub fn summary(&self) -> Summary {
        if self.total == 0 {
            return Summary::default();
        }
        Summary {
            min_us: self.min_ns as f64 / 1000.0,
            p50_us: self.quantile_us(0.5),
            p99_us: self.quantile_us(0.99),
            p999_us: self.quantile_us(0.999),
            max_us: self.max_ns as f64 / 1000.0,
        }
    }

    /// Adds another histogram's counts.
    pub fn merge(&mut self, other: &Histogram) {
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            *a += b;
        }
        self.total += other.total;
        self.min_ns = self.min_ns.min(other.min_ns);
        self.max_ns = self.max_ns.max(other.max_ns);
        self.sum_ns += other.sum_ns;
    }

    /// Non-empty buckets as (lower edge µs, count), for plots.
    pub fn buckets(&self) -> impl Iterator<Item = (u64, u64)> + '_ {
        self.counts
            .iter()
            .enumerate()
            .filter(|(_, c)| **c > 0)
            .map(|(b, c)| (Self::bucket_floor_us(b), *c))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn quantiles_of_a_uniform_run() {
        let mut h = Histogram::new();
        for us in 1..=1000u64 {
            h.record(us * 1000 + 500);
        }
        let s = h.summary();
        assert_eq!(s.min_us, 1.5);
        assert_eq!(s.max_us, 1000.5);
        assert_eq!(s.p50_us, 500.0);
        assert_eq!(s.p99_us, 990.0);
        assert_eq!(s.p999_us, 999.0);
    }

    #[test]
    fn coarse_and_overflow_buckets() {
        let mut h = Histogram::new();
        h.record(5_000_000); // 5 ms
        h.record(250_000_000); // 250 ms: overflow
        assert_eq!(h.quantile_us(0.5), 5000.0);
        assert_eq!(h.summary().max_us, 250_000.0);
        assert_eq!(h.buckets().count(), 2);
    }

    proptest! {
        #[test]
        fn quantile_is_within_one_bucket_of_exact(mut v in prop::collection::vec(0u64..3_000_000, 1..400), q in 0.0f64..1.0) {
            let mut h = Histogram::new();
            for &x in &v { h.record(x); }
            v.sort();
            let rank = ((q * v.len() as f64).ceil() as usize).max(1);
            let exact = v[rank - 1] as f64 / 1000.0;
            let got = h.quantile_us(q);
            let resolution = if exact < 2000.0 { 1.0 } else { 100.0 };
            prop_assert!(got <= exact + 1e-9 && got > exact - resolution - 1e-9, "{got} vs {exact}");
        }
    }
}
