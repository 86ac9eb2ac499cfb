//! A trace of how far the warm OCP2 moves from its start point and where on the
//! horizon (issue #19: the early frames of the latency bench's episodes need 9-11 OCP2
//! iterations). Only when `riskplan_service::sqp::two_level` traces; it copies the
//! start and evaluates both points, so it changes no iterate and no count.
//!
//! Each line: the start's and the end's J1 and J2, the budget and J1*, then per fifth of
//! the horizon (nodes 0-9, 10-19, 20-29, 30-39, 40-N) the mean distance of the node
//! positions (m), and the node-sampled risk `h sum_k r(x_k, t_k)` of start and end.

use super::{Call, TwoLevelSolver};
use crate::ocp::OcpProblem;
use crate::risk_map::RiskField;
use crate::sqp::level::LevelReport;

/// Parts of the horizon the trace splits its figures into.
const PARTS: usize = 5;

/// The node-sampled risk `h sum_k r(x_k, t_k)` of `w` per fifth of the horizon.
pub(super) fn part_risk(p: &OcpProblem, map: &impl RiskField, w: &[f64]) -> [f64; PARTS] {
    let (h, offsets) = (p.h(), p.body_offsets());
    let mut r = [0.0; PARTS];
    for k in 0..=p.intervals() {
        let x = OcpProblem::state(w, k);
        r[(k / 10).min(PARTS - 1)] += h * p.running_cost_at(map, &x, k as f64 * h, &offsets);
    }
    r
}

/// `v` as comma-separated numbers for a trace line.
pub(super) fn list(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:.2e}"))
        .collect::<Vec<_>>()
        .join(",")
}

impl TwoLevelSolver {
    /// A copy of OCP2's start point if the trace is on (warm solves only).
    pub(super) fn ocp2_start_copy<M>(&self, call: &Call<'_, M>) -> Option<Vec<f64>> {
        (call.warm && tracing::enabled!(tracing::Level::TRACE)).then(|| self.steering.w.clone())
    }

    /// Traces OCP2's path from `start` to its end point (see the module docs).
    pub(super) fn trace_ocp2_path<M: RiskField>(
        &self,
        call: &Call<'_, M>,
        start: &[f64],
        rep1: &LevelReport,
        rep2: Option<&LevelReport>,
    ) {
        let Some(rep2) = rep2 else { return };
        let p = &self.problem;
        let end = &self.steering.w;
        let (e0, e1) = (p.evaluate(start, call.map), p.evaluate(end, call.map));
        let mut dist = [0.0; PARTS];
        let mut count = [0usize; PARTS];
        let (mut dmax, mut kmax, mut dv) = (0.0f64, 0, 0.0f64);
        for k in 0..=p.intervals() {
            let part = (k / 10).min(PARTS - 1);
            let (a, b) = (OcpProblem::state(start, k), OcpProblem::state(end, k));
            let d = (a[0] - b[0]).hypot(a[1] - b[1]);
            dist[part] += d;
            count[part] += 1;
            if d > dmax {
                (dmax, kmax) = (d, k);
            }
            dv = dv.max((a[3] - b[3]).abs());
        }
        let mean: Vec<f64> = dist
            .iter()
            .zip(&count)
            .map(|(d, c)| d / *c as f64)
            .collect();
        let budget = rep1.j1 + p.epsilon_for(rep1.j1);
        tracing::trace!(
            "OCP2 path: its {} {:?} j1* {:.6e} budget {:.6e} start j1 {:.6e} j2 {:.6e} end j1 {:.6e} j2 {:.6e} dist {} max {:.3} at {kmax} dv {:.3} risk0 {} risk1 {}",
            rep2.iterations,
            rep2.status,
            rep1.j1,
            budget,
            e0.j1,
            e0.j2,
            e1.j1,
            e1.j2,
            list(&mean),
            dmax,
            dv,
            list(&part_risk(p, call.map, start)),
            list(&part_risk(p, call.map, end)),
        );
    }
}
