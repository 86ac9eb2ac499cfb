//! The garbage soak's report (JSON with `--json`) and its text.

use std::collections::BTreeMap;

use riskplan_types::wire::PlannerStatus;
use serde::Serialize;

/// What one kind of garbage input got.
#[derive(Debug, Clone, Default, Serialize)]
pub(super) struct KindReport {
    pub(super) sent: u64,
    /// The answers to it (garbage states; a garbage cloud's rejection is checked on the
    /// valid state after it).
    pub(super) statuses: BTreeMap<String, u64>,
}

/// The service's counters at the end.
#[derive(Debug, Clone, Copy, Serialize)]
pub(super) struct EndCounters {
    pub(super) states_received: u64,
    pub(super) cycles_served: u64,
    pub(super) timer_cycles: u64,
    pub(super) superseded_states: u64,
    pub(super) failed_cycles: u64,
    pub(super) dropped_states: u64,
    pub(super) clouds_received: u64,
    pub(super) clouds_finished: u64,
    pub(super) fits: u64,
    pub(super) superseded_clouds: u64,
    pub(super) dropped_clouds: u64,
}

impl EndCounters {
    pub(super) fn of(s: &PlannerStatus) -> Self {
        Self {
            states_received: s.states_received,
            cycles_served: s.cycles_served,
            timer_cycles: s.timer_cycles,
            superseded_states: s.superseded_states,
            failed_cycles: s.failed_cycles,
            dropped_states: s.dropped_states,
            clouds_received: s.clouds_received,
            clouds_finished: s.clouds_finished,
            fits: s.fits,
            superseded_clouds: s.superseded_clouds,
            dropped_clouds: s.dropped_clouds,
        }
    }
}

/// Everything a garbage soak did and found.
#[derive(Debug, Clone, Serialize)]
pub(super) struct GarbageReport {
    pub(super) case: u8,
    pub(super) seed: u64,
    /// `spawn` or `in-process`.
    pub(super) service: &'static str,
    pub(super) inputs_requested: usize,
    /// Garbage inputs sent (fewer than requested after `--max-seconds` or a failure
    /// that ends the run).
    pub(super) garbage_inputs: usize,
    pub(super) valid_states: u64,
    pub(super) valid_clouds: u64,
    pub(super) points_per_cloud: usize,
    pub(super) wall_s: f64,
    /// By kind (`state-version`, `cloud-empty`, ...).
    pub(super) kinds: BTreeMap<String, KindReport>,
    /// The answers to the valid states.
    pub(super) valid_statuses: BTreeMap<String, u64>,
    pub(super) end_status: EndCounters,
    pub(super) interrupted: bool,
    /// Why the run failed (empty: passed).
    pub(super) failures: Vec<String>,
}

fn counts(m: &BTreeMap<String, u64>) -> String {
    let v: Vec<String> = m.iter().map(|(k, n)| format!("{k} {n}")).collect();
    v.join(", ")
}

/// The report as text.
pub(super) fn summary(r: &GarbageReport) -> String {
    let mut o = format!(
        "riskplan soak --garbage: paper case {} ({}), seed {}, {} garbage inputs (of {} \
         requested), {} valid states, {} valid clouds of {} points, {:.1} s\n",
        r.case,
        r.service,
        r.seed,
        r.garbage_inputs,
        r.inputs_requested,
        r.valid_states,
        r.valid_clouds,
        r.points_per_cloud,
        r.wall_s
    );
    for (kind, k) in &r.kinds {
        o += &format!("  {kind:<22} {:>6} sent", k.sent);
        if !k.statuses.is_empty() {
            o += &format!("; answered {}", counts(&k.statuses));
        }
        o += "\n";
    }
    o += &format!("valid states answered: {}\n", counts(&r.valid_statuses));
    let c = &r.end_status;
    o += &format!(
        "service counters: states received {}, cycles served {}, timer {}, superseded {}, \
         failed {}, dropped states {}; clouds received {}, finished {}, fits {}, superseded {}, \
         dropped {}\n",
        c.states_received,
        c.cycles_served,
        c.timer_cycles,
        c.superseded_states,
        c.failed_cycles,
        c.dropped_states,
        c.clouds_received,
        c.clouds_finished,
        c.fits,
        c.superseded_clouds,
        c.dropped_clouds
    );
    if r.failures.is_empty() {
        o += "verdict: PASS (every garbage input rejected with its status, every valid state \
              served as without it, counters balanced, no NaN)\n";
    } else {
        o += "verdict: FAIL\n";
        for f in &r.failures {
            o += &format!("  - {f}\n");
        }
    }
    o
}
