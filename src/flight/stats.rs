//! Loop statistics with fixed buckets: no allocation while recording.

/// A histogram of microseconds in 1 µs buckets up to `BUCKETS`, with the exact maximum.
#[derive(Debug, Clone)]
pub struct Histogram {
    counts: Vec<u64>,
    overflow: u64,
    max: f64,
    total: u64,
}

const BUCKETS: usize = 5000;

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

impl Histogram {
    pub fn new() -> Self {
        Self {
            counts: vec![0; BUCKETS],
            overflow: 0,
            max: 0.0,
            total: 0,
        }
    }

    /// Records a value [µs] (negative values count as 0).
    #[inline]
    pub fn record(&mut self, us: f64) {
        let v = us.max(0.0);
        self.max = self.max.max(v);
        self.total += 1;
        let b = v as usize;
        if b < BUCKETS {
            self.counts[b] += 1;
        } else {
            self.overflow += 1;
        }
    }

    pub fn count(&self) -> u64 {
        self.total
    }

    pub fn max(&self) -> f64 {
        self.max
    }

    /// The q-quantile [µs] (upper edge of its bucket, but never above the maximum seen).
    pub fn quantile(&self, q: f64) -> f64 {
        if self.total == 0 {
            return 0.0;
        }
        let want = (q * self.total as f64).ceil().max(1.0) as u64;
        let mut seen = 0;
        for (i, c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= want {
                return ((i + 1) as f64).min(self.max);
            }
        }
        self.max
    }
}

/// Running mean and standard deviation (Welford).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Running {
    n: u64,
    mean: f64,
    m2: f64,
}

impl Running {
    #[inline]
    pub fn push(&mut self, x: f64) {
        self.n += 1;
        let d = x - self.mean;
        self.mean += d / self.n as f64;
        self.m2 += d * (x - self.mean);
    }
    pub fn count(&self) -> u64 {
        self.n
    }
    pub fn mean(&self) -> f64 {
        if self.n == 0 {
            f64::NAN
        } else {
            self.mean
        }
    }
    /// Population standard deviation.
    pub fn std(&self) -> f64 {
        if self.n == 0 {
            f64::NAN
        } else {
            (self.m2 / self.n as f64).sqrt()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{Histogram, Running};

    #[test]
    fn quantiles_and_moments() {
        let mut h = Histogram::new();
        for i in 0..100 {
            h.record(i as f64 + 0.5);
        }
        assert_eq!(h.quantile(0.5), 50.0);
        assert_eq!(h.quantile(0.99), 99.0);
        let mut z = Histogram::new();
        z.record(0.0);
        assert_eq!(z.quantile(0.5), 0.0);
        assert_eq!(h.max(), 99.5);
        let mut r = Running::default();
        for x in [1.0, 2.0, 3.0, 4.0] {
            r.push(x);
        }
        assert_eq!(r.mean(), 2.5);
        assert!((r.std() - 1.25f64.sqrt()).abs() < 1e-15);
    }
}
