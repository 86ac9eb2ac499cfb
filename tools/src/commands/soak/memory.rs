//! Resident memory of a process (`/proc/<pid>/status`), its samples over a soak and
//! their least-squares growth rate.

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

/// Memory of both processes at one cycle count.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MemorySample {
    /// Cycles done when the sample was taken.
    pub cycle: usize,
    /// Seconds since the start of the loop.
    pub elapsed_s: f64,
    pub service: Rss,
    pub client: Rss,
}

/// How one process's memory developed after the warm-up (KiB).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Growth {
    pub start_kib: u64,
    pub end_kib: u64,
    pub max_kib: u64,
    /// `end - start` of `VmRSS`.
    pub end_minus_start_kib: i64,
    /// Least-squares slope of `VmRSS` over the samples (KiB per 1000 cycles).
    pub slope_kib_per_1000: f64,
    /// The slope times the measured cycles: the fitted growth over the run (KiB).
    pub fitted_growth_kib: f64,
    /// The same two for `RssAnon` (heap: where a leak shows first).
    pub anon_end_minus_start_kib: i64,
    pub anon_slope_kib_per_1000: f64,
    /// Within the threshold on both measures.
    pub flat: bool,
}

pub(super) fn growth(
    samples: &[MemorySample],
    pick: impl Fn(&MemorySample) -> Rss,
    max: f64,
) -> Growth {
    let first = samples.first().map(&pick).unwrap_or_default();
    let last = samples.last().map(&pick).unwrap_or_default();
    let span = match (samples.first(), samples.last()) {
        (Some(a), Some(b)) => (b.cycle - a.cycle) as f64,
        _ => 0.0,
    };
    let fit = |f: &dyn Fn(&Rss) -> u64| {
        let pts: Vec<(f64, f64)> = samples
            .iter()
            .map(|s| (s.cycle as f64 / 1000.0, f(&pick(s)) as f64))
            .collect();
        slope(&pts).unwrap_or(0.0)
    };
    let slope = fit(&|r| r.vm_rss_kib);
    let end_minus_start = last.vm_rss_kib as i64 - first.vm_rss_kib as i64;
    let fitted = slope * span / 1000.0;
    Growth {
        start_kib: first.vm_rss_kib,
        end_kib: last.vm_rss_kib,
        max_kib: samples
            .iter()
            .map(|s| pick(s).vm_rss_kib)
            .max()
            .unwrap_or(0),
        end_minus_start_kib: end_minus_start,
        slope_kib_per_1000: slope,
        fitted_growth_kib: fitted,
        anon_end_minus_start_kib: last.anon_kib as i64 - first.anon_kib as i64,
        anon_slope_kib_per_1000: fit(&|r| r.anon_kib),
        flat: (end_minus_start as f64) <= max && fitted <= max,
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
    fn growth_flags_a_leak_and_passes_flat_memory() {
        let sample = |cycle: usize, kib: u64| MemorySample {
            cycle,
            elapsed_s: 0.0,
            service: Rss {
                vm_rss_kib: kib,
                anon_kib: kib / 2,
                shmem_kib: 0,
                hwm_kib: kib,
            },
            client: Rss::default(),
        };
        let flat: Vec<_> = (0..20).map(|i| sample(100 + 100 * i, 50_000)).collect();
        let g = growth(&flat, |s| s.service, 1024.0);
        assert!(g.flat);
        assert_eq!(g.end_minus_start_kib, 0);
        assert_eq!(g.slope_kib_per_1000, 0.0);
        // 10 KiB per cycle: 10_000 KiB per 1000 cycles, ~19 MiB over the run.
        let leak: Vec<_> = (0..20)
            .map(|i| sample(100 + 100 * i, 50_000 + 1000 * i as u64))
            .collect();
        let g = growth(&leak, |s| s.service, 1024.0);
        assert!(!g.flat);
        assert!((g.slope_kib_per_1000 - 10_000.0).abs() < 1e-6);
        assert!((g.fitted_growth_kib - 19_000.0).abs() < 1e-6);
    }
}
