//! Resident memory of a process (`/proc/<pid>/status`), a least-squares growth rate,
//! and the report's latency percentiles.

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

/// Latency percentiles in the report (ms), from the tools' one definition
/// ([`crate::harness::stats::LogHistogram`] follows it to its bucket width).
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

impl Percentiles {
    /// A summary in ns, in ms.
    pub fn from_ns(s: &crate::harness::stats::Summary) -> Self {
        Self {
            n: s.n as u64,
            min_ms: s.min * 1e-6,
            p50_ms: s.p50 * 1e-6,
            p90_ms: s.p90 * 1e-6,
            p99_ms: s.p99 * 1e-6,
            p999_ms: s.p999 * 1e-6,
            max_ms: s.max * 1e-6,
            mean_ms: s.mean * 1e-6,
        }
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
}
