//! Resident memory of a process (`/proc/<pid>/status`), a least-squares growth rate,
//! and a constant-memory latency histogram: the soak's own bookkeeping must not grow
//! with the number of cycles, or it would hide (or fake) a leak in the client.

use serde::Serialize;

/// Resident-set figures of one process (KiB), from `/proc/<pid>/status`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Rss {
    /// `VmRSS`: all resident pages (anonymous + file + shared memory).
    pub vm_rss_kib: u64,
    /// `RssAnon`: resident anonymous pages (the heap and stacks: where a leak shows).
    pub anon_kib: u64,
    /// `RssShmem`: resident shared memory (the iceoryx2 segments this process touched).
    pub shmem_kib: u64,
    /// `VmHWM`: the peak `VmRSS`.
    pub hwm_kib: u64,
}

/// The figures of `/proc/<pid>/status`; `None` if the process is gone or the file
/// cannot be read.
pub fn read_rss(pid: u32) -> Option<Rss> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    Some(parse_status(&text))
}

/// Parses the `Vm*`/`Rss*` lines of a `/proc/<pid>/status` text (missing lines: 0).
pub fn parse_status(text: &str) -> Rss {
    let mut r = Rss::default();
    for line in text.lines() {
        let Some((key, rest)) = line.split_once(':') else {
            continue;
        };
        let kib = rest
            .split_whitespace()
            .next()
            .and_then(|v| v.parse::<u64>().ok())
            .unwrap_or(0);
        match key {
            "VmRSS" => r.vm_rss_kib = kib,
            "RssAnon" => r.anon_kib = kib,
            "RssShmem" => r.shmem_kib = kib,
            "VmHWM" => r.hwm_kib = kib,
            _ => {}
        }
    }
    r
}

/// Least-squares slope of `y` over `x` (`None` with fewer than two distinct `x`).
pub fn slope(points: &[(f64, f64)]) -> Option<f64> {
    let n = points.len() as f64;
    if points.len() < 2 {
        return None;
    }
    let mx = points.iter().map(|p| p.0).sum::<f64>() / n;
    let my = points.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    (sxx > 0.0).then(|| sxy / sxx)
}

/// Relative width of a [`LogHistogram`] bucket: values are kept to 0.5 %.
const RATIO: f64 = 1.005;
/// Smallest value told apart (ns): 1 µs; everything below lands in bucket 0.
const FLOOR_NS: f64 = 1e3;
/// Buckets: 1 µs * 1.005^4200 ~ 1300 s, far beyond any answer timeout.
const BUCKETS: usize = 4200;

/// A histogram of durations with logarithmic buckets (0.5 % wide): percentiles to
/// 0.5 % in constant memory, whatever the number of samples. Min, max and mean exact.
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

/// Percentiles of a [`LogHistogram`] (ms).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    pub n: u64,
    pub min_ms: f64,
    pub p50_ms: f64,
    pub p90_ms: f64,
    pub p99_ms: f64,
    pub p999_ms: f64,
    pub max_ms: f64,
    pub mean_ms: f64,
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

    /// The `q`-quantile (ns, nearest rank, the geometric middle of its bucket clamped
    /// to the exact min/max); `None` when empty.
    pub fn quantile_ns(&self, q: f64) -> Option<f64> {
        if self.n == 0 {
            return None;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.n as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (k, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                let mid = FLOOR_NS * RATIO.powf(k as f64 + 0.5);
                return Some(mid.clamp(self.min_ns as f64, self.max_ns as f64));
            }
        }
        Some(self.max_ns as f64)
    }

    /// The percentiles (ms); `None` when empty.
    pub fn percentiles(&self) -> Option<Percentiles> {
        let q = |p| self.quantile_ns(p).map(|v| v * 1e-6);
        Some(Percentiles {
            n: self.n,
            min_ms: self.min_ns as f64 * 1e-6,
            p50_ms: q(0.5)?,
            p90_ms: q(0.9)?,
            p99_ms: q(0.99)?,
            p999_ms: q(0.999)?,
            max_ms: self.max_ns as f64 * 1e-6,
            mean_ms: self.sum_ns / self.n as f64 * 1e-6,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_proc_status_lines() {
        let text = "Name:\triskplan\nVmHWM:\t  2048 kB\nVmRSS:\t  1500 kB\nRssAnon:\t   700 kB\n\
                    RssFile:\t   300 kB\nRssShmem:\t   500 kB\nThreads:\t4\n";
        let r = parse_status(text);
        assert_eq!(
            r,
            Rss {
                vm_rss_kib: 1500,
                anon_kib: 700,
                shmem_kib: 500,
                hwm_kib: 2048
            }
        );
        let me = read_rss(std::process::id()).expect("own status");
        assert!(me.vm_rss_kib > 0 && me.hwm_kib >= me.vm_rss_kib);
    }

    #[test]
    fn slope_of_a_line_and_of_noise_free_flat_data() {
        let line: Vec<(f64, f64)> = (0..10).map(|i| (i as f64, 3.0 * i as f64 + 7.0)).collect();
        assert!((slope(&line).expect("slope") - 3.0).abs() < 1e-12);
        let flat: Vec<(f64, f64)> = (0..10).map(|i| (i as f64, 5.0)).collect();
        assert_eq!(slope(&flat), Some(0.0));
        assert_eq!(slope(&[(1.0, 2.0)]), None);
        assert_eq!(slope(&[(1.0, 2.0), (1.0, 3.0)]), None);
    }

    #[test]
    fn histogram_percentiles_within_half_a_percent() {
        let mut h = LogHistogram::default();
        // 1..=1000 ms, uniformly.
        for i in 1..=1000u64 {
            h.add(i * 1_000_000);
        }
        let p = h.percentiles().expect("percentiles");
        assert_eq!(p.n, 1000);
        for (got, want) in [(p.p50_ms, 500.0), (p.p90_ms, 900.0), (p.p99_ms, 990.0)] {
            assert!((got / want - 1.0).abs() < 0.006, "{got} vs {want}");
        }
        assert_eq!(p.min_ms, 1.0);
        assert_eq!(p.max_ms, 1000.0);
        assert!((p.mean_ms - 500.5).abs() < 1e-9);
        assert!(LogHistogram::default().percentiles().is_none());
        // Tiny and huge values land in the end buckets without panicking.
        h.add(0);
        h.add(u64::MAX);
        assert!(h.percentiles().is_some());
    }
}
