//! The bench's text report: the figures of a workload (percentiles by the tools' one
//! definition, [`crate::harness::stats::quantile`]), its detailed tables and the
//! sweep tables.

use riskplan_types::wire::PlanStatus;

use super::FRAME_RATE;
use super::args::{BenchOptions, FitCpu};
use super::measure::{BenchReport, InProcSample, RunResult};
use super::peer::FullSample;
use super::reference::{J2_FACTOR, QualitySample};
use crate::harness::stats::{Histogram, Summary, summarize};

/// What the report says about the CPU latency bound asked for and the one in force.
fn cpu_latency_line(asked: Option<u32>, in_force: Option<u32>) -> String {
    let force = match in_force {
        // the kernel's "no request" value is 2,000,000,000 µs
        Some(us) if us >= 1_000_000_000 => "none in force".to_string(),
        Some(us) => format!("{us} µs in force"),
        None => format!("{} unreadable", riskplan_service::sys::cpu_latency::DEVICE),
    };
    match asked {
        Some(us) => format!("CPU latency bound: {us} µs held by the service ({force})"),
        None => format!("CPU latency bound: none asked ({force}; the kernel's idle states)"),
    }
}

fn ms(ns: f64) -> f64 {
    ns * 1e-6
}

fn steady_full(r: &RunResult) -> impl Iterator<Item = &FullSample> {
    r.full.iter().filter(|s| !s.episode_start)
}

fn steady_inproc(r: &RunResult) -> impl Iterator<Item = &InProcSample> {
    r.inproc.iter().filter(|s| !s.episode_start)
}

fn sum_of<T>(it: impl Iterator<Item = T>, f: impl Fn(T) -> f64) -> Option<Summary> {
    summarize(&it.map(f).collect::<Vec<f64>>())
}

/// Medians and percentiles of one workload, the figures the tables print (ns).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Figures {
    pub full: Summary,
    pub raw: Summary,
    pub raw_cloud: Summary,
    /// The one-point pings split: the first of each block (right after its full cycles)
    /// and the back-to-back rest (`None` if a part has no sample).
    pub raw_first: Option<Summary>,
    pub raw_rest: Option<Summary>,
    /// `None` without busy pings.
    pub raw_busy: Option<Summary>,
    pub inproc: Summary,
    pub receive: Summary,
    pub fit: Summary,
    pub ocp1: Summary,
    pub ocp2: Summary,
    /// OCP1 + OCP2 (the solver's measured total; the split above is an estimate).
    pub ocp: Summary,
    /// The rest of the service's time: whole cycle - receive - fit - OCP1 - OCP2
    /// (clamped at 0; state handling, shift, copying the answer, publishing).
    pub rest: Summary,
    pub service: Summary,
    /// SQP iterations of OCP1 and OCP2.
    pub iterations: [Summary; 2],
    pub ipc_wait: Summary,
    /// Publishing the state (part of `ipc_wait`).
    pub state_publish: Summary,
    /// `ipc_wait` of the first cycle of each block, and of the others.
    pub ipc_wait_first: Option<Summary>,
    pub ipc_wait_rest: Option<Summary>,
    pub inproc_fit: Summary,
    pub inproc_ocp: Summary,
    /// (OCP1 + OCP2 time) / (OCP1 + OCP2 SQP iterations) of the full cycles.
    pub per_iteration: Option<Summary>,
}

impl Figures {
    /// `None` if a measurement has no steady-state sample.
    pub fn of(r: &RunResult) -> Option<Self> {
        let raw: Vec<f64> = r.raw_ns.iter().map(|&v| v as f64).collect();
        let raw_cloud: Vec<f64> = r.raw_cloud_ns.iter().map(|&v| v as f64).collect();
        let first_of_block = |i: &usize| r.raw_block_starts.binary_search(i).is_ok();
        let (first, rest): (Vec<f64>, Vec<f64>) = (
            (0..raw.len())
                .filter(first_of_block)
                .map(|i| raw[i])
                .collect(),
            (0..raw.len())
                .filter(|i| !first_of_block(i))
                .map(|i| raw[i])
                .collect(),
        );
        Some(Self {
            full: sum_of(steady_full(r), |s| s.latency_ns as f64)?,
            raw: summarize(&raw)?,
            raw_cloud: summarize(&raw_cloud)?,
            raw_first: summarize(&first),
            raw_rest: summarize(&rest),
            raw_busy: summarize(&r.raw_busy_ns.iter().map(|&v| v as f64).collect::<Vec<_>>()),
            inproc: sum_of(steady_inproc(r), |s| s.total_ns as f64)?,
            receive: sum_of(steady_full(r), |s| s.receive_ns as f64)?,
            fit: sum_of(steady_full(r), |s| s.fit_ns as f64)?,
            ocp1: sum_of(steady_full(r), |s| s.ocp1_ns as f64)?,
            ocp2: sum_of(steady_full(r), |s| s.ocp2_ns as f64)?,
            ocp: sum_of(steady_full(r), |s| (s.ocp1_ns + s.ocp2_ns) as f64)?,
            rest: sum_of(steady_full(r), |s| {
                let fit = if s.fit_in_background { 0 } else { s.fit_ns };
                let parts = s.receive_ns + fit + s.ocp1_ns + s.ocp2_ns;
                s.service_ns.saturating_sub(parts) as f64
            })?,
            service: sum_of(steady_full(r), |s| s.service_ns as f64)?,
            iterations: [
                sum_of(steady_full(r), |s| f64::from(s.iterations[0]))?,
                sum_of(steady_full(r), |s| f64::from(s.iterations[1]))?,
            ],
            ipc_wait: sum_of(steady_full(r), |s| s.ipc_wait_ns.max(0) as f64)?,
            state_publish: sum_of(steady_full(r), |s| s.state_publish_ns as f64)?,
            ipc_wait_first: sum_of(steady_full(r).filter(|s| s.block_start), |s| {
                s.ipc_wait_ns.max(0) as f64
            }),
            ipc_wait_rest: sum_of(steady_full(r).filter(|s| !s.block_start), |s| {
                s.ipc_wait_ns.max(0) as f64
            }),
            inproc_fit: sum_of(steady_inproc(r), |s| s.fit_ns as f64)?,
            inproc_ocp: sum_of(steady_inproc(r), |s| (s.ocp1_ns + s.ocp2_ns) as f64)?,
            per_iteration: sum_of(steady_full(r), |s| {
                let it = s.iterations[0] + s.iterations[1];
                if it == 0 {
                    f64::NAN
                } else {
                    (s.ocp1_ns + s.ocp2_ns) as f64 / f64::from(it)
                }
            }),
        })
    }

    /// Full cycle / (raw IPC + in-process planning), on medians.
    pub fn ratio_p50(&self) -> f64 {
        self.full.p50 / (self.raw.p50 + self.inproc.p50)
    }

    /// The same on the 99th percentiles.
    pub fn ratio_p99(&self) -> f64 {
        self.full.p99 / (self.raw.p99 + self.inproc.p99)
    }
}

fn row_ms(name: &str, s: &Summary) -> String {
    format!(
        "  {name:<28} {:>6} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3}\n",
        s.n,
        ms(s.min),
        ms(s.p50),
        ms(s.p90),
        ms(s.p99),
        ms(s.p999),
        ms(s.max)
    )
}

fn row_us(name: &str, s: &Summary) -> String {
    format!(
        "  {name:<28} {:>6} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1}\n",
        s.n,
        s.min * 1e-3,
        s.p50 * 1e-3,
        s.p90 * 1e-3,
        s.p99 * 1e-3,
        s.p999 * 1e-3,
        s.max * 1e-3
    )
}

/// `Status count, ...` of a series of status codes.
fn status_counts(codes: impl Iterator<Item = u32>) -> String {
    let mut counts = std::collections::BTreeMap::<String, usize>::new();
    for c in codes {
        let name =
            PlanStatus::from_u32(c).map_or_else(|| format!("code {c}"), |p| format!("{p:?}"));
        *counts.entry(name).or_default() += 1;
    }
    counts
        .iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn status_line(r: &RunResult) -> String {
    status_counts(r.full.iter().map(|s| s.status))
}

fn inproc_status_line(r: &RunResult) -> String {
    status_counts(r.inproc.iter().map(|s| s.status))
}

/// The in-process cycles' solver work (episode starts left out): what the OCP time is
/// made of.
fn inproc_work_line(r: &RunResult) -> String {
    let steady = || r.inproc.iter().filter(|s| !s.episode_start);
    let (Some(qp), Some(tr), Some(li)) = (
        sum_of(steady(), |s| f64::from(s.qp_iterations)),
        sum_of(steady(), |s| f64::from(s.trials)),
        sum_of(steady(), |s| f64::from(s.linearizations)),
    ) else {
        return String::new();
    };
    format!(
        "in-process work per cycle (both levels): interior-point iterations p50 {:.0} p99 {:.0} \
         max {:.0}; line-search trials p50 {:.0} p99 {:.0}; linearisations p50 {:.0} p99 {:.0}\n",
        qp.p50, qp.p99, qp.max, tr.p50, tr.p99, li.p50, li.p99
    )
}

/// Medians of the OCP time and SQP iterations by frame of the episode (frame 0, the
/// jump back to the start, included): how fast the warm start settles after a jump.
fn by_frame(r: &RunResult) -> String {
    let e = r.episode_frames.max(1);
    let mut o = String::from("by frame of the episode (p50 OCP1+OCP2 ms / SQP its OCP1+OCP2):");
    for f in 0..e {
        let at = || r.full.iter().enumerate().filter(move |(i, _)| i % e == f);
        let ocp = sum_of(at(), |(_, s)| ms((s.ocp1_ns + s.ocp2_ns) as f64));
        let its = sum_of(at(), |(_, s)| f64::from(s.iterations[0] + s.iterations[1]));
        if let (Some(a), Some(b)) = (ocp, its) {
            o += &format!(" {f}: {:.1}/{:.0}", a.p50, b.p50);
        }
    }
    o + "\n"
}

/// The detailed report of one workload.
pub(super) fn detail(r: &RunResult) -> String {
    let Some(f) = Figures::of(r) else {
        return format!("{}: no steady-state samples\n", r.label);
    };
    let mut o = format!(
        "{}: N = {}, {} points per cloud, {:?}-loop ego, echo peer: {:?}\n",
        r.label, r.intervals, r.points, r.ego, r.echo
    );
    o += &tables(r, &f);
    o += &notes(r, &f);
    o += &service_line(r);
    o += &quality_lines(r);
    let lat: Vec<f64> = steady_full(r).map(|s| s.latency_ns as f64).collect();
    if let Some(h) = Histogram::auto(&lat, 20) {
        o += "histogram of the full-cycle latency:\n";
        o += &h.render(1e6, "ms", 50);
    }
    o
}

/// The percentile tables of the full cycle, its breakdown, the baselines and the IPC.
fn tables(r: &RunResult, f: &Figures) -> String {
    let head = format!(
        "  {:<28} {:>6} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
        "", "n", "min", "p50", "p90", "p99", "p99.9", "max"
    );
    let mut o = String::new();
    o += &format!(
        "full cycle over IPC (ms; first cycle of each episode left out; breakdown = the \
         trajectory's timing fields):\n{head}"
    );
    o += &row_ms("latency state -> trajectory", &f.full);
    o += &row_ms("  service: receive+validate", &f.receive);
    o += &row_ms("  service: fit", &f.fit);
    o += &row_ms("  service: OCP1 (est. split)", &f.ocp1);
    o += &row_ms("  service: OCP2 (est. split)", &f.ocp2);
    o += &row_ms("  service: OCP1+OCP2", &f.ocp);
    o += &row_ms("  service: rest of cycle", &f.rest);
    o += &row_ms("  service: whole cycle", &f.service);
    o += "baselines (same run, in turns of blocks):\n";
    o += &row_ms("(2) in-process planning", &f.inproc);
    o += &row_ms("    in-process: fit", &f.inproc_fit);
    o += &row_ms("    in-process: OCP1+OCP2", &f.inproc_ocp);
    o += &format!("IPC (µs):\n{head}");
    o += &row_us("IPC + waiting (lat - svc)", &f.ipc_wait);
    o += &row_us("    of which: publish state", &f.state_publish);
    if let (Some(first), Some(rest)) = (&f.ipc_wait_first, &f.ipc_wait_rest) {
        o += &row_us("    1st cycle of block", first);
        o += &row_us("    the other cycles", rest);
    }
    o += &row_us("(1) raw round trip, 1 point", &f.raw);
    o += &row_us(&format!("    raw, {} points", r.points), &f.raw_cloud);
    if let (Some(first), Some(rest)) = (&f.raw_first, &f.raw_rest) {
        o += &row_us("    raw, 1 pt, 1st of block", first);
        o += &row_us("    raw, 1 pt, the others", rest);
    }
    if let Some(b) = &f.raw_busy {
        o += &row_us("    raw, peer busy (- busy)", b);
    }
    o += &format!(
        "IPC overhead (1) = {:.1} µs p50, {:.1} µs p99; planning (2) = {:.3} ms p50, {:.3} ms p99\n",
        f.raw.p50 * 1e-3,
        f.raw.p99 * 1e-3,
        ms(f.inproc.p50),
        ms(f.inproc.p99)
    );
    o += &format!(
        "full / ((1) + (2)) = {:.3} on medians, {:.3} on p99\n",
        f.ratio_p50(),
        f.ratio_p99()
    );
    o
}

/// The notes under the tables: episode starts, the background fit, statuses, SQP
/// iterations, solver work, warm start.
fn notes(r: &RunResult, f: &Figures) -> String {
    let mut o = String::new();
    let starts: Vec<f64> = r
        .full
        .iter()
        .filter(|s| s.episode_start)
        .map(|s| s.latency_ns as f64)
        .collect();
    if let Some(s) = summarize(&starts) {
        o += &format!(
            "episode starts (left out): {} cycles, latency p50 {:.3} ms, max {:.3} ms\n",
            s.n,
            ms(s.p50),
            ms(s.max)
        );
    }
    if let Some(m) = sum_of(steady_full(r).filter(|s| s.fit_in_background), |s| {
        s.map_ns as f64
    }) {
        let lag = |k: u64| steady_full(r).filter(|s| s.map_lag == k).count();
        o += &format!(
            "fit on the service's background thread, beside the cycle (`service: fit` = the \
             fit that ended before the cycle): cloud published -> its map in use (the map's \
             age when it is installed) p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms; answers \
             planned on this cycle's cloud {}, on the previous cloud's map {}, older {}\n",
            ms(m.p50),
            ms(m.p99),
            ms(m.max),
            lag(0),
            lag(1),
            steady_full(r).filter(|s| s.map_lag > 1).count()
        );
    }
    let warm = steady_full(r).filter(|s| s.warm).count();
    let n = steady_full(r).count();
    let split = r.full.iter().filter(|s| !s.fit_in_cycle).count();
    let neg = r.full.iter().filter(|s| s.ipc_wait_ns < 0).count();
    let [it1, it2] = f.iterations;
    o += &format!(
        "statuses: {}; warm starts {warm}/{n}; fit in an earlier wake-up than the cycle: \
         {split}; latency < service time: {neg}\n",
        status_line(r),
    );
    o += &format!(
        "SQP iterations per cycle: OCP1 p50 {:.0} p99 {:.0} max {:.0}; OCP2 p50 {:.0} p99 {:.0} \
         max {:.0}; in-process statuses: {}\n",
        it1.p50,
        it1.p99,
        it1.max,
        it2.p50,
        it2.p99,
        it2.max,
        inproc_status_line(r)
    );
    o += &inproc_work_line(r);
    o += &by_frame(r);
    if let Some(g) = sum_of(steady_full(r), |s| s.start_gap_m * 1e3) {
        o += &format!(
            "warm-start gap (state sent vs where the previous answer planned it, mm): \
             p50 {:.3} p90 {:.3} p99 {:.3} max {:.3}\n",
            g.p50, g.p90, g.p99, g.max
        );
    }
    o
}

/// The service's counters over the workload.
fn service_line(r: &RunResult) -> String {
    let mut o = String::new();
    if let Some(d) = r.deadline_misses {
        o += &format!("service deadline misses: {d}");
    }
    if let Some(p) = r.wakeups_polled.filter(|&p| p > 0) {
        o += &format!("; inputs taken by the service's busy-polling: {p}");
    }
    if let (Some(a), Some(b)) = (r.receive_allocations, r.receive_bytes) {
        o += &format!("; receive+validate of the last cloud: {a} allocations, {b} bytes");
    }
    o += "\n";
    o
}

/// One line per workload of a sweep.
pub(super) fn sweep_table(title: &str, runs: &[RunResult]) -> String {
    let mut o = format!(
        "{title}\n  {:<24} {:>7} {:>4} | {:>19} | {:>19} | {:>8} {:>8} {:>6} {:>8} | {:>6}\n",
        "workload",
        "points",
        "N",
        "full p50 / p99 ms",
        "inproc p50 / p99 ms",
        "fit ms",
        "OCP ms",
        "SQP it",
        "ms/it",
        "ratio"
    );
    o += &format!(
        "  {:<24} {:>7} {:>4}   {:>19}   {:>19}   {:>8} {:>8} {:>6} {:>8}   {:>6}\n",
        "", "", "", "", "", "p50", "p50", "p50", "p50", "p50"
    );
    for r in runs {
        let Some(f) = Figures::of(r) else {
            o += &format!("  {:<24} no samples\n", r.label);
            continue;
        };
        let its = sum_of(steady_full(r), |s| {
            f64::from(s.iterations[0] + s.iterations[1])
        });
        o += &format!(
            "  {:<24} {:>7} {:>4} | {:>9.3} {:>9.3} | {:>9.3} {:>9.3} | {:>8.3} {:>8.3} {:>6.0} {:>8.3} | {:>6.3}\n",
            r.label,
            r.points,
            r.intervals,
            ms(f.full.p50),
            ms(f.full.p99),
            ms(f.inproc.p50),
            ms(f.inproc.p99),
            ms(f.fit.p50),
            ms(f.ocp1.p50 + f.ocp2.p50),
            its.map_or(f64::NAN, |s| s.p50),
            f.per_iteration.map_or(f64::NAN, |s| ms(s.p50)),
            f.ratio_p50()
        );
        let busy = f.raw_busy.map_or_else(
            || "-".to_string(),
            |b| format!("{:.1} / {:.1}", b.p50 * 1e-3, b.p99 * 1e-3),
        );
        o += &format!(
            "  {:<24} IPC µs p50 / p99: raw 1 pt {:.1} / {:.1}, raw {} pts {:.1} / {:.1}, raw busy {busy}, \
             lat-svc {:.1} / {:.1}; statuses {}\n",
            "",
            f.raw.p50 * 1e-3,
            f.raw.p99 * 1e-3,
            r.points,
            f.raw_cloud.p50 * 1e-3,
            f.raw_cloud.p99 * 1e-3,
            f.ipc_wait.p50 * 1e-3,
            f.ipc_wait.p99 * 1e-3,
            status_line(r)
        );
    }
    o
}

/// The settings line of a run: what was measured, and how it was scheduled.
fn settings_line(opts: &BenchOptions, report: &BenchReport) -> String {
    format!(
        "riskplan bench: paper case {}, {:?}-loop ego, {} cycles (sweeps {}), {}, block {}, episode {} \
         frames at {} Hz, object wobble {} m, warm SQP iterations {}, fit {}, scheduling {}\n",
        report.case,
        opts.ego,
        opts.cycles,
        opts.sweep_cycles,
        if !report.pinned {
            "not pinned"
        } else if opts.fit_cpu == FitCpu::Cycle {
            "bench on CPU 0, service cycle thread + fit thread + echo on CPU 1"
        } else {
            "bench + service fit thread on CPU 0, service cycle thread + echo on CPU 1"
        },
        opts.block,
        opts.episode_frames,
        FRAME_RATE,
        opts.wobble,
        opts.warm_iterations
            .map_or_else(|| "service default".to_string(), |k| k.to_string()),
        if opts.fit_in_background {
            "in the background"
        } else {
            "inline"
        },
        if opts.realtime > 0 {
            format!(
                "SCHED_FIFO {} (bench and service cycle threads), fit thread {:?}, yields {} ms",
                opts.realtime, opts.fit_priority, opts.fit_yield_ms
            )
        } else {
            format!(
                "normal, fit thread {:?}, yields {} ms",
                opts.fit_priority, opts.fit_yield_ms
            )
        }
    )
}

/// The real-time targets (issue #19): full cycle over IPC p50 and p99, in-process warm
/// cycle p99 (ms), the share of published plans of converged quality (against the
/// quality reference; without it, the share that say `Ok`), and the warm fit p50 (ms).
pub const TARGETS: Targets = Targets {
    full_p50_ms: 2.0,
    full_p99_ms: 5.0,
    inproc_p99_ms: 2.0,
    ok_share: 0.99,
    fit_p50_ms: 5.0,
};

/// See [`TARGETS`].
#[derive(Debug, Clone, Copy)]
pub struct Targets {
    pub full_p50_ms: f64,
    pub full_p99_ms: f64,
    pub inproc_p99_ms: f64,
    pub ok_share: f64,
    pub fit_p50_ms: f64,
}

/// `targets: ...: met | not met`, the main run against [`TARGETS`].
pub(super) fn verdict_line(r: &RunResult) -> String {
    let Some(f) = Figures::of(r) else {
        return "targets: no steady-state samples: not met\n".to_string();
    };
    let t = TARGETS;
    let steady: Vec<&FullSample> = steady_full(r).collect();
    let ok = steady
        .iter()
        .filter(|s| PlanStatus::from_u32(s.status) == Some(PlanStatus::Ok))
        .count() as f64
        / steady.len().max(1) as f64;
    let checks = [
        (
            format!("full p50 {:.2} <= {} ms", ms(f.full.p50), t.full_p50_ms),
            ms(f.full.p50) <= t.full_p50_ms,
        ),
        (
            format!("full p99 {:.2} <= {} ms", ms(f.full.p99), t.full_p99_ms),
            ms(f.full.p99) <= t.full_p99_ms,
        ),
        (
            format!(
                "in-process p99 {:.2} <= {} ms",
                ms(f.inproc.p99),
                t.inproc_p99_ms
            ),
            ms(f.inproc.p99) <= t.inproc_p99_ms,
        ),
        match quality_share(r) {
            // of converged quality (the reference's bounds): an `Ok` may be a warm
            // stop on the predicted decrease, which is not convergence by the cold
            // tests, so the share of `Ok` alone does not meet it
            Some(q) => (
                format!(
                    "Ok {:.1} %, quality {:.1} % >= {} %",
                    100.0 * ok,
                    100.0 * q,
                    100.0 * t.ok_share
                ),
                q >= t.ok_share,
            ),
            None => (
                format!("Ok {:.1} % >= {} %", 100.0 * ok, 100.0 * t.ok_share),
                ok >= t.ok_share,
            ),
        },
        (
            format!("fit p50 {:.2} <= {} ms", ms(f.inproc_fit.p50), t.fit_p50_ms),
            ms(f.inproc_fit.p50) <= t.fit_p50_ms,
        ),
    ];
    let mut checks = checks.to_vec();
    if !r.quality.is_empty() {
        let [a, b] = collisions(r);
        let n = r.full.len() + r.quality.len();
        checks.push((format!("collisions {} of {n}", a + b), a + b == 0));
    }
    let met = checks.iter().all(|(_, ok)| *ok);
    let parts: Vec<String> = checks
        .iter()
        .map(|(text, ok)| format!("{text}{}", if *ok { "" } else { " (missed)" }))
        .collect();
    format!(
        "targets: {}: {}\n",
        parts.join(", "),
        if met { "met" } else { "not met" }
    )
}

/// The whole text report of a run (without the wall time).
pub(super) fn full_report(opts: &BenchOptions, report: &BenchReport) -> String {
    let mut o = settings_line(opts, report);
    if !opts.client_spin.is_zero() {
        o += &format!(
            "the bench busy-polls up to {} µs for each answer and pong before blocking\n",
            opts.client_spin.as_micros()
        );
    }
    if opts.service_spin_us > 0 {
        o += &format!(
            "the service busy-polls up to {} µs after each input before it sleeps\n",
            opts.service_spin_us
        );
    }
    o += &cpu_latency_line(opts.cpu_latency_us, report.cpu_latency_in_force_us);
    o += "\n\n";
    o += &detail(&report.main);
    if !report.points_sweep.is_empty() {
        o += "\n";
        o += &sweep_table(
            "sweep over cloud size (zero copy: raw IPC flat):",
            &report.points_sweep,
        );
    }
    if !report.intervals_sweep.is_empty() {
        o += "\n";
        o += &sweep_table("sweep over shooting intervals N:", &report.intervals_sweep);
    }
    o += "\n";
    o += &verdict_line(&report.main);
    o
}

fn steady_quality(r: &RunResult) -> impl Iterator<Item = &QualitySample> {
    r.quality.iter().filter(|q| !q.episode_start)
}

/// The answers' quality against the converged reference (see [`super::reference`]):
/// the share within both bounds, and `None` without reference samples.
fn quality_share(r: &RunResult) -> Option<f64> {
    let n = steady_quality(r).count();
    (n > 0).then(|| steady_quality(r).filter(|q| q.passes()).count() as f64 / n as f64)
}

/// Plans that touch a true object (clearance <= 0, or not a number): the answers over
/// IPC, and the in-process plans checked against the reference.
fn collisions(r: &RunResult) -> [usize; 2] {
    let touches = |c: f64| c.is_nan() || c <= 0.0;
    [
        r.full.iter().filter(|s| touches(s.clearance)).count(),
        r.quality.iter().filter(|q| touches(q.clearance)).count(),
    ]
}

/// The share within both bounds by frame of the episode (frame 0, a cold solve on both
/// sides, left out): where after the jump back to the start the plans fall short.
fn quality_by_frame(r: &RunResult) -> String {
    let e = r.episode_frames.max(1);
    let mut o = String::from("  both by frame of the episode (%):");
    for f in 1..e {
        let at = r
            .quality
            .iter()
            .enumerate()
            .filter(|(i, q)| i % e == f && !q.episode_start);
        let (n, pass) = at.fold((0usize, 0usize), |(n, p), (_, q)| {
            (n + 1, p + usize::from(q.passes()))
        });
        if n > 0 {
            o += &format!(" {f}: {:.0}", 100.0 * pass as f64 / n as f64);
        }
    }
    o + "\n"
}

/// The quality section of the report (empty without reference samples).
fn quality_lines(r: &RunResult) -> String {
    let (Some(share), Some(j1), Some(j2), Some(cl), Some(cf)) = (
        quality_share(r),
        sum_of(steady_quality(r), |q| q.j1_excess()),
        sum_of(steady_quality(r), |q| q.j2_ratio()),
        sum_of(r.quality.iter(), |q| q.clearance),
        sum_of(r.full.iter(), |s| s.clearance),
    ) else {
        return String::new();
    };
    let [cols_full, cols_inproc] = collisions(r);
    let n = steady_quality(r).count();
    let pct = |f: &dyn Fn(&QualitySample) -> bool| {
        100.0 * steady_quality(r).filter(|q| f(q)).count() as f64 / n as f64
    };
    let converged = steady_quality(r)
        .filter(|q| q.reference_converged())
        .count();
    let by_status = status_counts(steady_quality(r).filter(|q| !q.passes()).map(|q| q.status));
    format!(
        "quality of the in-process plans against a converged solve of the same problem \
         (same map, state and warm start; {n} steady cycles, the reference converged in \
         {converged}):\n\
         \x20 (J1 - J1_ref) / eps_ref: p50 {:.3} p90 {:.3} p99 {:.3} max {:.3}; <= 1 in {:.1} %\n\
         \x20 J2 / J2_ref: p50 {:.4} p90 {:.4} p99 {:.4} max {:.4}; <= {J2_FACTOR} in {:.1} %\n\
         \x20 both: {:.1} % (outside, by the plan's status: {})\n\
         {}\
         clearance of the plans from the true objects: over IPC min {:.3} m, {cols_full} \
         collisions in {}; in-process min {:.3} m, {cols_inproc} collisions in {}\n",
        j1.p50,
        j1.p90,
        j1.p99,
        j1.max,
        pct(&|q| q.j1_excess() <= 1.0),
        j2.p50,
        j2.p90,
        j2.p99,
        j2.max,
        pct(&|q| q.j2_ratio() <= J2_FACTOR),
        100.0 * share,
        if by_status.is_empty() {
            "none".to_string()
        } else {
            by_status
        },
        quality_by_frame(r),
        cf.min,
        r.full.len(),
        cl.min,
        r.quality.len(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::commands::bench::args::EchoMode;
    use crate::commands::bench::ego::EgoMode;

    fn sample(episode_start: bool, j1_excess: f64) -> QualitySample {
        QualitySample {
            episode_start,
            status: 0,
            status_ref: 0,
            j1: 1e-3 * (1.0 + j1_excess),
            j2: 1.0,
            j1_ref: 1e-3,
            j2_ref: 1.0,
            j1_star_ref: 0.0,
            eps_ref: 1e-3,
            clearance: 1.0,
        }
    }

    /// Episodes of 4 frames: frame 2 always outside, frame 3 in half the episodes.
    #[test]
    fn quality_by_frame_counts_each_frame_of_the_episodes() {
        let quality = (0..8)
            .map(|i| match i % 4 {
                0 => sample(true, 0.0),
                2 => sample(false, 3.0),
                3 if i < 4 => sample(false, 1.5),
                _ => sample(false, 0.5),
            })
            .collect();
        let r = RunResult {
            label: String::new(),
            intervals: 50,
            points: 0,
            echo: EchoMode::Daemon,
            ego: EgoMode::Closed,
            episode_frames: 4,
            full: Vec::new(),
            raw_ns: Vec::new(),
            raw_cloud_ns: Vec::new(),
            raw_block_starts: Vec::new(),
            raw_busy_ns: Vec::new(),
            inproc: Vec::new(),
            quality,
            deadline_misses: None,
            wakeups_polled: None,
            receive_allocations: None,
            receive_bytes: None,
        };
        assert_eq!(
            quality_by_frame(&r),
            "  both by frame of the episode (%): 1: 100 2: 0 3: 50\n"
        );
    }
}
