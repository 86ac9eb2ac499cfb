//! Percentiles and text histograms of latency samples.

/// Order statistics of a set of samples (same unit as the samples).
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

/// The `q`-quantile (`0 <= q <= 1`) of `sorted` (ascending, non-empty), linearly
/// interpolated between the closest ranks (Hyndman & Fan type 7, numpy's default):
/// `h = (n - 1) q`, `x[floor h] + (h - floor h) (x[floor h + 1] - x[floor h])`.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    let n = sorted.len();
    if n == 0 {
        return f64::NAN;
    }
    let h = (n - 1) as f64 * q.clamp(0.0, 1.0);
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(n - 1);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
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
}
