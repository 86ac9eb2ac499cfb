//! What a replay measured, and its tables.

use std::collections::BTreeMap;

use riskplan_service::risk_map::FitSettings;
use riskplan_types::scenario::Scenario;
use riskplan_types::stream::{Frame, StreamHeader, TrajectorySummary};
use riskplan_types::wire::PlanStatus;

use crate::harness::sim::DrivenSample;
use crate::harness::stats::{Summary, summarize};

/// The summary of the finite values (the tools' one percentile definition,
/// [`crate::harness::stats`]); `None` if there are none.
fn percentiles(values: impl IntoIterator<Item = f64>) -> Option<Summary> {
    summarize(&values.into_iter().collect::<Vec<f64>>())
}

/// The name of a status code (`unknown(N)` for a code this build does not know).
pub fn status_name(code: u32) -> String {
    PlanStatus::from_u32(code).map_or_else(|| format!("unknown({code})"), |s| format!("{s:?}"))
}

/// One replayed frame.
#[derive(Debug, Clone)]
pub struct FrameResult {
    /// Frame index in the stream.
    pub frame: usize,
    /// Stream time (s).
    pub time: f64,
    /// The ego state published `[x, y, phi, v, delta]`.
    pub state: [f64; 5],
    /// The planner's answer (`None`: none came within the timeout).
    pub answer: Option<TrajectorySummary>,
    /// From publishing the cloud to receiving the trajectory (ms).
    pub frame_latency_ms: Option<f64>,
    /// Clearance (m) of the published state to the objects at the frame's time.
    pub clearance: f64,
    /// Smallest clearance (m) along the answer's plan (objects moved to each node's time).
    pub plan_clearance: f64,
}

impl FrameResult {
    /// Latency from publishing the state to receiving its trajectory (ms).
    pub fn latency_ms(&self) -> Option<f64> {
        self.answer.as_ref().map(|a| a.latency_ns as f64 * 1e-6)
    }
}

/// Everything a replay measured.
#[derive(Debug, Clone)]
pub struct ReplayReport {
    /// The stream's scenario and header.
    pub scenario: Scenario,
    pub header: StreamHeader,
    /// The ego was driven by the answers.
    pub closed_loop: bool,
    /// Frames were published at the stream's rate.
    pub realtime: bool,
    /// The planner instance replayed to.
    pub instance: String,
    /// The frames in order.
    pub frames: Vec<FrameResult>,
    /// The driven path: the simulated ego (closed loop) or the stream's states.
    pub driven: Vec<DrivenSample>,
    /// Smallest clearance (m) along the driven path, and its stream time (s).
    pub min_clearance: f64,
    pub min_clearance_time: f64,
    /// The last frame (its cloud gives the map of the figures).
    pub last_frame: Option<Frame>,
    /// The fit settings of the planner (for the figures' offline map).
    pub fit_settings: FitSettings,
    /// The planner's cycle budget (ms), from its status.
    pub budget_ms: Option<f64>,
    /// Deadline misses the planner counted during the replay (its status).
    pub service_deadline_misses: Option<u64>,
    /// Wall time of the replay (s).
    pub wall_time: f64,
    /// Points of the reference line the service planned with (the scenario's
    /// `ego.reference_line`, or its first window; 0: none).
    pub reference_line_points: u32,
    /// Points of the scenario's `ego.reference_line` (0: none).
    pub reference_line_length: usize,
    /// The lines sent (the first before frame 0; more as windows of a long line).
    pub reference_lines: Vec<super::line::LineWindow>,
    /// The service's line counters over the replay, from its status at the end:
    /// (received, refused).
    pub reference_lines_counted: Option<(u64, u64)>,
}

impl ReplayReport {
    /// Frames with an answer.
    pub fn answered(&self) -> usize {
        self.frames.iter().filter(|f| f.answer.is_some()).count()
    }

    /// Latency state published -> trajectory received (ms).
    pub fn latency_ms(&self) -> Option<Summary> {
        percentiles(self.frames.iter().filter_map(FrameResult::latency_ms))
    }

    /// The planner's own cycle time (ms).
    pub fn cycle_ms(&self) -> Option<Summary> {
        percentiles(self.answers().map(|a| a.timing.cycle_ns as f64 * 1e-6))
    }

    fn answers(&self) -> impl Iterator<Item = &TrajectorySummary> {
        self.frames.iter().filter_map(|f| f.answer.as_ref())
    }

    /// Answers per status, and `no answer` for frames without one.
    pub fn statuses(&self) -> BTreeMap<String, usize> {
        let mut m = BTreeMap::new();
        for f in &self.frames {
            let k = f
                .answer
                .as_ref()
                .map_or_else(|| "no answer".to_string(), |a| status_name(a.status));
            *m.entry(k).or_insert(0) += 1;
        }
        m
    }

    /// Cycles longer than the budget: the planner's counter, else counted from the
    /// answers' cycle times.
    pub fn deadline_misses(&self) -> u64 {
        if let Some(n) = self.service_deadline_misses {
            return n;
        }
        let Some(b) = self.budget_ms else { return 0 };
        self.answers()
            .filter(|a| a.timing.cycle_ns as f64 * 1e-6 > b)
            .count() as u64
    }

    /// Frames whose latency exceeded the frame period 1 / rate.
    pub fn late_frames(&self) -> usize {
        let period_ms = 1e3 / self.header.frame_rate;
        self.frames
            .iter()
            .filter(|f| f.latency_ms().is_none_or(|l| l > period_ms))
            .count()
    }

    /// Smallest clearance of the answered plans (m).
    pub fn min_plan_clearance(&self) -> f64 {
        self.frames
            .iter()
            .map(|f| f.plan_clearance)
            .fold(f64::INFINITY, f64::min)
    }

    /// True when the driven footprint never touched an object.
    pub fn collision_free(&self) -> bool {
        self.min_clearance > 0.0
    }
}

/// The column titles of [`frame_line`].
pub fn frame_header() -> String {
    format!(
        "{:>5} {:>7} {:>7} {:<17} {:>10} {:>10} {:>7} {:>9} {:>9} {:>9}",
        "frame",
        "t (s)",
        "v (m/s)",
        "status",
        "J1",
        "J2",
        "SQP it",
        "lat (ms)",
        "cyc (ms)",
        "clear (m)"
    )
}

/// One line per frame: status, J1, J2, SQP iterations (OCP1+OCP2), latency, cycle
/// time, clearance of the published state.
pub fn frame_line(f: &FrameResult) -> String {
    match &f.answer {
        Some(a) => format!(
            "{:>5} {:>7.3} {:>7.2} {:<17} {:>10.3e} {:>10.3e} {:>3}+{:<3} {:>9.2} {:>9.2} {:>9.2}",
            f.frame,
            f.time,
            f.state[3],
            status_name(a.status),
            a.j1,
            a.j2,
            a.iterations_ocp1,
            a.iterations_ocp2,
            a.latency_ns as f64 * 1e-6,
            a.timing.cycle_ns as f64 * 1e-6,
            f.clearance
        ),
        None => format!(
            "{:>5} {:>7.3} {:>7.2} {:<17} {:>10} {:>10} {:>7} {:>9} {:>9} {:>9.2}",
            f.frame, f.time, f.state[3], "no answer", "-", "-", "-", "-", "-", f.clearance
        ),
    }
}

fn percentile_row(name: &str, p: Option<Summary>) -> String {
    match p {
        Some(p) => format!(
            "{name:<34} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>6}",
            p.p50, p.p90, p.p99, p.max, p.mean, p.n
        ),
        None => format!("{name:<34} {:>8}", "-"),
    }
}

/// The end-of-replay table.
pub fn summary_table(r: &ReplayReport) -> String {
    let mut out = String::new();
    let mode = if r.realtime {
        "real time"
    } else {
        "as fast as possible"
    };
    let lp = if r.closed_loop {
        "closed loop"
    } else {
        "open loop"
    };
    out.push_str(&format!(
        "replay of {} to instance `{}`: {} frames at {} Hz, {lp}, {mode}, {:.2} s wall time\n",
        r.scenario.name,
        r.instance,
        r.frames.len(),
        r.header.frame_rate,
        r.wall_time
    ));
    if r.reference_line_points > 0 {
        out.push_str(&reference_line_text(r));
    }
    out.push_str(&format!(
        "{:<34} {:>8} {:>8} {:>8} {:>8} {:>8} {:>6}\n",
        "(ms)", "p50", "p90", "p99", "max", "mean", "n"
    ));
    out.push_str(&percentile_row(
        "latency state -> trajectory",
        r.latency_ms(),
    ));
    out.push('\n');
    out.push_str(&percentile_row(
        "latency cloud -> trajectory",
        percentiles(r.frames.iter().filter_map(|f| f.frame_latency_ms)),
    ));
    out.push('\n');
    out.push_str(&percentile_row("planner cycle time", r.cycle_ms()));
    out.push('\n');
    let budget = r.budget_ms.map_or("?".to_string(), |b| format!("{b} ms"));
    out.push_str(&format!(
        "deadline misses: {} (cycle > budget {budget}); frames answered later than 1/rate = {:.1} ms: {}\n",
        r.deadline_misses(),
        1e3 / r.header.frame_rate,
        r.late_frames()
    ));
    let statuses: Vec<String> = r
        .statuses()
        .iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect();
    out.push_str(&format!(
        "answers: {} of {}; statuses: {}\n",
        r.answered(),
        r.frames.len(),
        statuses.join(", ")
    ));
    out.push_str(&format!(
        "minimum clearance to objects (exact footprint geometry): {} {:.3} m at t = {:.2} s ({}); planned paths {:.3} m\n",
        if r.closed_loop { "driven path" } else { "the stream's ego path" },
        r.min_clearance,
        r.min_clearance_time,
        if r.collision_free() { "collision-free" } else { "COLLISION" },
        r.min_plan_clearance()
    ));
    out
}

/// The summary's line about the reference line (one window, or the windows sent and
/// the service's counters).
fn reference_line_text(r: &ReplayReport) -> String {
    if r.reference_lines.len() <= 1 && r.reference_line_length == r.reference_line_points as usize {
        return format!(
            "reference line: {} points (the scenario's ego.reference_line)\n",
            r.reference_line_points
        );
    }
    let counted = r
        .reference_lines_counted
        .map_or("no status".to_string(), |(n, refused)| {
            format!("{n} received, {refused} refused")
        });
    format!(
        "reference line: {} points (the scenario's ego.reference_line) in windows of at most \
         {}: {} windows sent (the service counted {counted})\n",
        r.reference_line_length,
        riskplan_types::wire::MAX_REFERENCE_POINTS,
        r.reference_lines.len()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_interpolate_between_ranks() {
        let p = percentiles((1..=100).map(f64::from)).expect("values");
        assert!((p.p50 - 50.5).abs() < 1e-12 && (p.p99 - 99.01).abs() < 1e-9);
        assert_eq!((p.max, p.n), (100.0, 100));
        let one = percentiles([f64::NAN, 3.0]).expect("one finite value");
        assert_eq!((one.p50, one.p99, one.n), (3.0, 3.0, 1));
        assert!(percentiles([f64::NAN]).is_none());
    }

    #[test]
    fn status_names() {
        assert_eq!(status_name(0), "Ok");
        assert_eq!(status_name(999), "unknown(999)");
    }
}
