//! Order statistics of samples, the one percentile definition of every figure the
//! tools print, and histograms (a text one for reports, a constant-memory one for
//! long runs).
//!
//! **Percentiles** are Hyndman & Fan type 7 (numpy's default): linear interpolation
//! between the two closest ranks, see [`quantile`]. The constant-memory
//! [`LogHistogram`] applies the same rule to its buckets (error documented there).

/// Order statistics of a set of samples (same unit as the samples); percentiles by
/// [`quantile`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    /// Number of samples.
    pub n: usize,
    pub min: f64,
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
    pub mean: f64,
}

/// The `q`-quantile (`0 <= q <= 1`) of `sorted` (ascending; NaN if empty): THE
/// percentile definition of the tools. Linear interpolation between the closest ranks
/// (Hyndman & Fan type 7, numpy's default): with `h = (n - 1) q`,
/// `x[floor h] + (h - floor h) (x[floor h + 1] - x[floor h])` (0-based ranks).
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    let n = sorted.len();
    if n == 0 {
        return f64::NAN;
    }
    interpolate(n as u64, q, |r| sorted[r as usize])
}

/// Type 7 over `n` order statistics given by `at(rank)` (0-based): shared by
/// [`quantile`] and [`LogHistogram::quantile`] so both follow one definition.
fn interpolate(n: u64, q: f64, at: impl Fn(u64) -> f64) -> f64 {
    let h = (n - 1) as f64 * q.clamp(0.0, 1.0);
    let lo = (h.floor() as u64).min(n - 1);
    let hi = (lo + 1).min(n - 1);
    let (a, b) = (at(lo), at(hi));
    a + (h - lo as f64) * (b - a)
}

/// The summary of `samples` (non-finite ones are ignored); `None` if none is left.
pub fn summarize(samples: &[f64]) -> Option<Summary> {
    let mut s: Vec<f64> = samples.iter().copied().filter(|v| v.is_finite()).collect();
    if s.is_empty() {
        return None;
    }
    s.sort_by(f64::total_cmp);
    Some(Summary {
        n: s.len(),
        min: s[0],
        p50: quantile(&s, 0.5),
        p90: quantile(&s, 0.9),
        p99: quantile(&s, 0.99),
        p999: quantile(&s, 0.999),
        max: s[s.len() - 1],
        mean: s.iter().sum::<f64>() / s.len() as f64,
    })
}

/// A histogram with equal-width bins over `[lo, hi)` plus an overflow count (`>= hi`)
/// and an underflow count (`< lo`).
#[derive(Debug, Clone, PartialEq)]
pub struct Histogram {
    pub lo: f64,
    pub hi: f64,
    pub counts: Vec<u64>,
    pub underflow: u64,
    pub overflow: u64,
}

impl Histogram {
    /// `bins` equal bins over `[lo, hi)` (`bins >= 1`, `hi > lo`; degenerate ranges are
    /// widened to `[lo, lo + 1)`).
    pub fn new(samples: &[f64], lo: f64, hi: f64, bins: usize) -> Self {
        let bins = bins.max(1);
        let hi = if hi > lo { hi } else { lo + 1.0 };
        let mut h = Histogram {
            lo,
            hi,
            counts: vec![0; bins],
            underflow: 0,
            overflow: 0,
        };
        let width = (hi - lo) / bins as f64;
        for &v in samples.iter().filter(|v| v.is_finite()) {
            if v < lo {
                h.underflow += 1;
            } else if v >= hi {
                h.overflow += 1;
            } else {
                let k = (((v - lo) / width) as usize).min(bins - 1);
                h.counts[k] += 1;
            }
        }
        h
    }

    /// Bins from the minimum to the 99.9th percentile, so one outlier does not squash
    /// the picture (the rest lands in the overflow line).
    pub fn auto(samples: &[f64], bins: usize) -> Option<Self> {
        let s = summarize(samples)?;
        let hi = if s.p999 > s.min { s.p999 } else { s.max };
        // The top edge is exclusive: nudge it so the p99.9 sample itself is in range.
        let hi = hi + (hi - s.min).abs() * 1e-9 + f64::MIN_POSITIVE;
        Some(Self::new(samples, s.min, hi, bins))
    }

    /// Total count, including under- and overflow.
    #[cfg(test)]
    pub fn total(&self) -> u64 {
        self.counts.iter().sum::<u64>() + self.underflow + self.overflow
    }

    /// Lines `[lo, hi) count ####`, bars scaled to `width` characters; values are
    /// printed with `unit` after dividing by `scale`.
    pub fn render(&self, scale: f64, unit: &str, width: usize) -> String {
        let peak = self
            .counts
            .iter()
            .copied()
            .chain([self.overflow, self.underflow])
            .max()
            .unwrap_or(0)
            .max(1);
        let bar = |c: u64| "#".repeat(((c as f64 / peak as f64) * width as f64).ceil() as usize);
        let w = (self.hi - self.lo) / self.counts.len() as f64;
        let mut out = String::new();
        if self.underflow > 0 {
            out += &format!(
                "  {:>21} {:>6} {}\n",
                format!("< {:.3}", self.lo / scale),
                self.underflow,
                bar(self.underflow)
            );
        }
        for (k, &c) in self.counts.iter().enumerate() {
            let a = self.lo + k as f64 * w;
            out += &format!(
                "  {:>9.3} - {:>9.3} {:>6} {}\n",
                a / scale,
                (a + w) / scale,
                c,
                bar(c)
            );
        }
        if self.overflow > 0 {
            out += &format!(
                "  {:>21} {:>6} {}\n",
                format!(">= {:.3}", self.hi / scale),
                self.overflow,
                bar(self.overflow)
            );
        }
        out += &format!("  ({unit})\n");
        out
    }
}

/// Relative width of a [`LogHistogram`] bucket (0.5 %).
const RATIO: f64 = 1.005;
/// Smallest value told apart (ns): 1 µs; everything below lands in bucket 0.
const FLOOR_NS: f64 = 1e3;
/// Buckets: 1 µs * 1.005^4200 ~ 1300 s, far beyond any answer timeout.
const BUCKETS: usize = 4200;

/// A histogram of durations (ns) with logarithmic buckets 0.5 % wide, in constant
/// memory whatever the number of samples (a long soak's bookkeeping must not grow, or
/// it would hide or fake a leak). Count, min, max and mean are exact.
///
/// Its [`quantile`](Self::quantile) follows [`quantile`]'s type-7 rule with each order
/// statistic taken as the geometric middle of its bucket (clamped to the exact min and
/// max; the lowest and highest ranks are the exact min and max): every figure is within
/// 0.25 % of the exact type-7 value (1 µs absolute below 1 µs).
#[derive(Debug, Clone)]
pub struct LogHistogram {
    counts: Vec<u64>,
    n: u64,
    sum_ns: f64,
    min_ns: u64,
    max_ns: u64,
}

impl Default for LogHistogram {
    fn default() -> Self {
        Self {
            counts: vec![0; BUCKETS],
            n: 0,
            sum_ns: 0.0,
            min_ns: u64::MAX,
            max_ns: 0,
        }
    }
}

impl LogHistogram {
    fn bucket(ns: u64) -> usize {
        let v = ns as f64;
        if v <= FLOOR_NS {
            return 0;
        }
        let k = ((v / FLOOR_NS).ln() / RATIO.ln()).floor();
        (k.max(0.0) as usize).min(BUCKETS - 1)
    }

    /// Counts one duration (ns).
    pub fn add(&mut self, ns: u64) {
        self.counts[Self::bucket(ns)] += 1;
        self.n += 1;
        self.sum_ns += ns as f64;
        self.min_ns = self.min_ns.min(ns);
        self.max_ns = self.max_ns.max(ns);
    }

    /// The order statistic of 0-based `rank` (ns), to the bucket's resolution.
    fn order_statistic(&self, rank: u64) -> f64 {
        if rank == 0 {
            return self.min_ns as f64;
        }
        if rank + 1 >= self.n {
            return self.max_ns as f64;
        }
        let mut seen = 0u64;
        for (k, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen > rank {
                let mid = FLOOR_NS * RATIO.powf(k as f64 + 0.5);
                return mid.clamp(self.min_ns as f64, self.max_ns as f64);
            }
        }
        self.max_ns as f64
    }

    /// The `q`-quantile (ns) by the type-7 rule (see the type's docs); `None` when empty.
    pub fn quantile(&self, q: f64) -> Option<f64> {
        (self.n > 0).then(|| interpolate(self.n, q, |r| self.order_statistic(r)))
    }

    /// The summary (ns) with the same figures as [`summarize`]; `None` when empty.
    pub fn summary(&self) -> Option<Summary> {
        let q = |p| self.quantile(p);
        Some(Summary {
            n: self.n as usize,
            min: self.min_ns as f64,
            p50: q(0.5)?,
            p90: q(0.9)?,
            p99: q(0.99)?,
            p999: q(0.999)?,
            max: self.max_ns as f64,
            mean: self.sum_ns / self.n as f64,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_between_ranks() {
        let x: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(quantile(&x, 0.0), 1.0);
        assert_eq!(quantile(&x, 1.0), 100.0);
        assert!((quantile(&x, 0.5) - 50.5).abs() < 1e-12);
        assert!((quantile(&x, 0.99) - 99.01).abs() < 1e-9);
        assert_eq!(quantile(&[7.0], 0.999), 7.0);
        assert!(quantile(&[], 0.5).is_nan());
    }

    #[test]
    fn summary_ignores_order_and_non_finite() {
        let mut x: Vec<f64> = (0..1000).map(|i| f64::from((i * 7919) % 1000)).collect();
        x.push(f64::NAN);
        x.push(f64::INFINITY);
        let s = summarize(&x).expect("samples");
        assert_eq!(s.n, 1000);
        assert_eq!((s.min, s.max), (0.0, 999.0));
        assert!((s.p50 - 499.5).abs() < 1e-9);
        assert!((s.p90 - 899.1).abs() < 1e-9);
        assert!((s.p999 - 998.001).abs() < 1e-9);
        assert!((s.mean - 499.5).abs() < 1e-9);
        assert!(s.min <= s.p50 && s.p50 <= s.p90 && s.p90 <= s.p99 && s.p99 <= s.p999);
        assert!(summarize(&[f64::NAN]).is_none());
    }

    #[test]
    fn histogram_counts_every_sample_once() {
        let x = [0.0, 0.5, 0.99, 1.0, 2.5, 3.999, 4.0, 10.0, -1.0];
        let h = Histogram::new(&x, 0.0, 4.0, 4);
        assert_eq!(h.counts, vec![3, 1, 1, 1]);
        assert_eq!((h.underflow, h.overflow), (1, 2));
        assert_eq!(h.total(), x.len() as u64);
        let text = h.render(1.0, "ms", 10);
        assert_eq!(text.lines().count(), 4 + 2 + 1);
        assert!(text.contains("##########"));

        let y: Vec<f64> = (0..1000).map(f64::from).collect();
        let a = Histogram::auto(&y, 10).expect("samples");
        assert_eq!(a.total(), 1000);
        assert_eq!(a.underflow, 0);
        // everything up to the 99.9th percentile is inside the bins
        assert!(a.overflow <= 1, "overflow {}", a.overflow);
        assert_eq!(a.counts.iter().sum::<u64>() + a.overflow, 1000);
    }

    #[test]
    fn log_histogram_follows_type_7_within_its_bucket_error() {
        let mut h = LogHistogram::default();
        // 1..=1000 ms, uniformly.
        let exact: Vec<f64> = (1..=1000u64).map(|i| (i * 1_000_000) as f64).collect();
        for &v in &exact {
            h.add(v as u64);
        }
        let s = h.summary().expect("summary");
        let e = summarize(&exact).expect("exact");
        assert_eq!(s.n, 1000);
        for (got, want) in [
            (s.p50, e.p50),
            (s.p90, e.p90),
            (s.p99, e.p99),
            (s.p999, e.p999),
        ] {
            assert!((got / want - 1.0).abs() < 0.0026, "{got} vs {want}");
        }
        assert_eq!((s.min, s.max), (1e6, 1e9));
        assert!((s.mean - 500.5e6).abs() < 1e-3);
        assert_eq!(h.quantile(0.0), Some(1e6));
        assert_eq!(h.quantile(1.0), Some(1e9));
        assert!(LogHistogram::default().summary().is_none());
        // Tiny and huge values land in the end buckets without panicking.
        h.add(0);
        h.add(u64::MAX);
        assert!(h.summary().is_some());
        let mut one = LogHistogram::default();
        one.add(5_000);
        assert_eq!(one.quantile(0.99), Some(5_000.0));
    }
}
