//! What a soak run measured (its JSON report), what makes it fail, and its text.

use std::collections::BTreeMap;

use serde::Serialize;

use super::memory::{Growth, MemorySample};
use crate::harness::stats::Summary;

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
    pub(super) fn from_ns(s: &Summary) -> Self {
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

/// States that got no answer, by reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Unanswered {
    /// Timed out, and the service counted a superseded or dropped state meanwhile.
    pub superseded_or_dropped: u64,
    /// The answer came from a restarted planner (a new boot id).
    pub restart: u64,
    /// Timed out with nothing counted: a lost input.
    pub without_reason: u64,
}

/// Clouds published and what the service says it did with them (counter differences).
/// The service fits in the background and drives as fast as it answers, so clouds that
/// arrive during a fit are superseded by newer ones: `received = fits + superseded +
/// rejected + in_flight`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct CloudAccounting {
    pub published: u64,
    pub received: u64,
    pub fits: u64,
    pub superseded: u64,
    pub dropped: u64,
    /// Received but not finished at the end (being fitted, or held for the next fit).
    pub in_flight: u64,
}

/// Everything a soak run measured.
#[derive(Debug, Clone, Serialize)]
pub struct SoakReport {
    pub case: u8,
    pub mode: &'static str,
    /// Cycles done (fewer than requested if `--max-seconds` stopped the run).
    pub cycles: usize,
    pub cycles_requested: usize,
    pub warmup: usize,
    pub points_per_cloud: usize,
    pub clouds: usize,
    pub cloud_every: usize,
    pub intervals: usize,
    pub budget_ms: f64,
    pub warm_iterations: usize,
    /// Unix time (s) of the start, and the load averages at start and end.
    pub started_unix_s: u64,
    pub load_start: [f64; 3],
    pub load_end: [f64; 3],
    pub wall_s: f64,
    /// Cycles per second after the warm-up.
    pub cycles_per_s: f64,
    pub answered: u64,
    pub unanswered: Unanswered,
    /// Answers that cannot be used: unknown status code, non-finite numbers, < 2 nodes.
    pub unusable: u64,
    pub statuses: BTreeMap<String, u64>,
    /// The service's deadline misses, in all and after the warm-up.
    pub deadline_misses: Option<u64>,
    pub deadline_misses_measured: Option<u64>,
    /// State published -> trajectory received, after the warm-up.
    pub latency: Option<Percentiles>,
    /// The service's own cycle time (`timing.cycle_ns`), after the warm-up.
    pub service_cycle: Option<Percentiles>,
    pub cloud_accounting: CloudAccounting,
    pub max_growth_kib: f64,
    pub service_pid: u32,
    pub client_pid: u32,
    pub service_memory: Growth,
    pub client_memory: Growth,
    pub memory_samples: Vec<MemorySample>,
    /// A signal ended the run early (the report covers `cycles`).
    pub interrupted: bool,
    /// Why the run failed (empty: passed).
    pub failures: Vec<String>,
}

pub(super) fn load_average() -> [f64; 3] {
    let text = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let mut it = text
        .split_whitespace()
        .map(|v| v.parse().unwrap_or(f64::NAN));
    [
        it.next().unwrap_or(f64::NAN),
        it.next().unwrap_or(f64::NAN),
        it.next().unwrap_or(f64::NAN),
    ]
}

/// What makes a run fail.
pub(super) fn failures(r: &SoakReport) -> Vec<String> {
    let mut f = Vec::new();
    if r.interrupted {
        f.push(format!(
            "interrupted by a signal after {} of {} cycles (this report covers those)",
            r.cycles, r.cycles_requested
        ));
    }
    let mem = |name: &str, g: &Growth, f: &mut Vec<String>| {
        if !g.flat {
            f.push(format!(
                "{name} memory grew: VmRSS end - start {} KiB, fitted {:.0} KiB \
                 (slope {:.1} KiB / 1000 cycles), allowed {} KiB",
                g.end_minus_start_kib, g.fitted_growth_kib, g.slope_kib_per_1000, r.max_growth_kib
            ));
        }
    };
    mem("service", &r.service_memory, &mut f);
    if r.service_pid != r.client_pid {
        mem("client", &r.client_memory, &mut f);
    }
    if r.unanswered.without_reason > 0 {
        f.push(format!(
            "{} states went unanswered without a reason the service counted",
            r.unanswered.without_reason
        ));
    }
    if r.unusable > 0 {
        f.push(format!(
            "{} answers were unusable (unknown status, non-finite, < 2 nodes)",
            r.unusable
        ));
    }
    let a = &r.cloud_accounting;
    if a.received + a.dropped < a.published {
        f.push(format!(
            "clouds: {} published, only {} received and {} counted as dropped",
            a.published, a.received, a.dropped
        ));
    }
    f
}

fn pct_line(name: &str, p: Option<&Percentiles>) -> String {
    match p {
        Some(p) => format!(
            "  {name:<28} {:>7} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3}\n",
            p.n, p.min_ms, p.p50_ms, p.p90_ms, p.p99_ms, p.p999_ms, p.max_ms, p.mean_ms
        ),
        None => format!("  {name:<28} no samples\n"),
    }
}

fn growth_line(name: &str, g: &Growth) -> String {
    format!(
        "  {name:<8} VmRSS start {} KiB, end {} KiB, max {} KiB, end - start {:+} KiB, \
         slope {:+.1} KiB / 1000 cycles (fitted {:+.0} KiB); RssAnon end - start {:+} KiB, \
         slope {:+.1}; {}\n",
        g.start_kib,
        g.end_kib,
        g.max_kib,
        g.end_minus_start_kib,
        g.slope_kib_per_1000,
        g.fitted_growth_kib,
        g.anon_end_minus_start_kib,
        g.anon_slope_kib_per_1000,
        if g.flat { "flat" } else { "GROWS" }
    )
}

/// The report as text.
pub(super) fn summary(r: &SoakReport) -> String {
    let mut o = format!(
        "riskplan soak: paper case {} ({}), {} cycles ({} warm-up), {} clouds of {} points, \
         a new one every {} cycles, N = {}, budget {} ms, warm SQP iterations {}\n",
        r.case,
        r.mode,
        if r.cycles == r.cycles_requested {
            r.cycles.to_string()
        } else {
            format!("{} (of {} requested)", r.cycles, r.cycles_requested)
        },
        r.warmup,
        r.clouds,
        r.points_per_cloud,
        r.cloud_every,
        r.intervals,
        r.budget_ms,
        r.warm_iterations
    );
    o += &format!(
        "wall {:.1} s, {:.2} cycles/s after the warm-up; load average {:.2} {:.2} {:.2} -> {:.2} {:.2} {:.2}\n",
        r.wall_s,
        r.cycles_per_s,
        r.load_start[0],
        r.load_start[1],
        r.load_start[2],
        r.load_end[0],
        r.load_end[1],
        r.load_end[2]
    );
    o += &format!(
        "  {:<28} {:>7} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
        "(ms, after the warm-up)", "n", "min", "p50", "p90", "p99", "p99.9", "max", "mean"
    );
    o += &pct_line("latency state -> trajectory", r.latency.as_ref());
    o += &pct_line("service cycle", r.service_cycle.as_ref());
    let st: Vec<String> = r.statuses.iter().map(|(k, v)| format!("{k} {v}")).collect();
    o += &format!(
        "answered {} of {}; statuses: {}; unusable answers {}\n",
        r.answered,
        r.cycles,
        st.join(", "),
        r.unusable
    );
    let u = &r.unanswered;
    o += &format!(
        "unanswered: {} without reason, {} superseded/dropped (counted by the service), {} across a restart\n",
        u.without_reason, u.superseded_or_dropped, u.restart
    );
    let opt = |v: Option<u64>| v.map_or_else(|| "?".to_string(), |v| v.to_string());
    o += &format!(
        "deadline misses (service): {} in all, {} after the warm-up\n",
        opt(r.deadline_misses),
        opt(r.deadline_misses_measured)
    );
    let a = &r.cloud_accounting;
    o += &format!(
        "clouds: {} published, {} received, {} fits, {} superseded, {} dropped, {} in flight at the end\n",
        a.published, a.received, a.fits, a.superseded, a.dropped, a.in_flight
    );
    o += &format!(
        "memory after the warm-up ({} samples, threshold {} KiB):\n",
        r.memory_samples.len(),
        r.max_growth_kib
    );
    o += &growth_line("service", &r.service_memory);
    if r.service_pid == r.client_pid {
        o += "  client   (the same process: --in-process)\n";
    } else {
        o += &growth_line("client", &r.client_memory);
    }
    if r.failures.is_empty() {
        o += "verdict: PASS (memory flat, every state answered, every answer usable)\n";
    } else {
        o += "verdict: FAIL\n";
        for f in &r.failures {
            o += &format!("  - {f}\n");
        }
    }
    o
}
