//! The SQP's subproblems and the solvers behind them.
//!
//! At the iterate `w` the step `dw` solves (variables `dw`):
//! - OCP1: `min ||r + J dw||^2 + mu ||dw||^2` (P = 2(J'J + mu I), block diagonal
//!   7x7 per interval), s.t. the linearised continuity `x_{k+1} + dx_{k+1} =
//!   F + S_k (dx_k, du_k)`, the fixed initial state `x_0 + dx_0 = x0`, and the box
//!   bounds `hi - w - dw >= 0`, `w + dw - lo >= 0`.
//! - OCP2: `min J2(w + dw) + mu ||dw||^2` (exact where J2 is quadratic; the drive
//!   objective's lateral term by its Gauss-Newton model, a 2x2 block on each node's
//!   `(x_k, y_k)`: [`crate::ocp::OcpProblem::j2_lateral`]) s.t. the same and the
//!   Gauss-Newton model of (21), `sum_k ||d_k + R_k dw_k||^2 <= t^2` with `R_k'R_k =
//!   J_k'J_k` and `perp_k = ||r_k||^2 - ||d_k||^2` (see [`budget`]), `t^2 = J1* + eps -
//!   tol_feas - sum_k perp_k`.
//!
//! [`Subproblem`] is the solver-independent interface; each backend has its own file
//! and fills its own data layout from the linearisation: [`riccati`] (the stage form of
//! [`crate::sqp::riccati`], the default) and [`clarabel`] (a conic QP with a fixed
//! sparsity pattern). Both receive the same f64 values, summed in the same order.

mod budget;
mod clarabel;
mod riccati;
pub(crate) mod status;

use std::ops::Range;

use super::SqpSettings;
use super::riccati::{Start, WarmState};
use super::settings::QpSolverKind;
use crate::model::{NX, NXU, State};
use crate::ocp::{Linearization, OcpProblem, Stage};
pub(crate) use status::SubproblemStatus;

/// What a subproblem is built from: the linearisation `lin` at the iterate `w`, the
/// Levenberg-Marquardt `mu` and (OCP2) the risk budget `J1* + eps`, tightened by
/// `tol_feas` so that a converged J1 meets the budget itself.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Linearised<'a> {
    pub problem: &'a OcpProblem,
    pub w: &'a [f64],
    pub x0: &'a State,
    pub lin: &'a Linearization,
    pub regularization: f64,
    pub budget: f64,
    pub tol_feas: f64,
    /// OCP2: the budget's second-order terms per block at `w`
    /// ([`OcpProblem::risk_curvature`]), weighted in the Hessian by the last
    /// subproblem's budget multiplier ([`Subproblem::curvature_weight`]).
    pub curvature: Option<&'a [crate::ocp::CurvatureBlock]>,
    /// OCP1: the scale `s` of the Gauss-Newton Hessian's along-track part, `2 (D J'J D
    /// + mu I)` ([`scale_along_track`]; 1: the plain model, bit for bit). The gradient
    /// `2 J'r` is not scaled.
    pub track_scale: f64,
}

/// `g <- D g D` for OCP1's block `g = J_k'J_k` (symmetric, first `width` rows and
/// columns) at heading `phi`: `D = diag(n n' + s t t', s, 1, ...)` on `(x, y)`, the
/// heading, the rest, with `t = (cos phi, sin phi)`, `n` its normal. `D` is symmetric,
/// so `D g D` stays PSD. Why: a step that slides the samples along a fixed path moves
/// the nodes along `t` and turns their heading, two parts of `J dw` that nearly cancel
/// (in the bench's slow warm tails their squares are ~12x `||J dw||^2`); along that
/// valley J1 is nearly linear and `2 J'J`'s curvature spurious. Scaling both by `s`
/// keeps the cancellation; the normal (lateral) part keeps its curvature.
fn scale_along_track(g: &mut [[f64; NXU]; NXU], width: usize, phi: f64, s: f64) {
    let (sn, cs) = phi.sin_cos();
    let p = [
        [sn * sn + s * cs * cs, (s - 1.0) * sn * cs],
        [(s - 1.0) * sn * cs, cs * cs + s * sn * sn],
    ];
    // rows, then columns (D symmetric)
    let [g0, g1, g2, ..] = g;
    for ((x0, x1), x2) in g0
        .iter_mut()
        .zip(g1.iter_mut())
        .zip(g2.iter_mut())
        .take(width)
    {
        (*x0, *x1) = (p[0][0] * *x0 + p[0][1] * *x1, p[1][0] * *x0 + p[1][1] * *x1);
        *x2 *= s;
    }
    for row in g.iter_mut().take(width) {
        let (c0, c1) = (row[0], row[1]);
        row[0] = p[0][0] * c0 + p[0][1] * c1;
        row[1] = p[1][0] * c0 + p[1][1] * c1;
        row[2] *= s;
    }
}

/// The quadratic model of the last step `dw`: what the SQP's tests need from it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct StepModel {
    /// `||P dw||_inf` (= the Lagrangian's gradient at the subproblem's solution).
    pub stationarity: f64,
    /// `max(1, ||q||_inf)`.
    pub gradient_scale: f64,
    /// `||dw||_inf`.
    pub step: f64,
    /// `q'dw`.
    pub q_dw: f64,
    /// `dw'P dw`.
    pub dw_p_dw: f64,
}

impl StepModel {
    /// The terms from `q`, `dw` and `P dw` (each sum in index order).
    fn of(q: impl Iterator<Item = f64> + Clone, dw: &[f64], pdw: &[f64]) -> Self {
        StepModel {
            stationarity: pdw.iter().fold(0.0f64, |a, v| a.max(v.abs())),
            gradient_scale: q.clone().fold(1.0f64, |a, v| a.max(v.abs())),
            step: dw.iter().fold(0.0f64, |a, v| a.max(v.abs())),
            q_dw: q.zip(dw).map(|(a, b)| a * b).sum(),
            dw_p_dw: pdw.iter().zip(dw).map(|(a, b)| a * b).sum(),
        }
    }

    /// The model's predicted decrease `-(q'dw + dw'P dw / 2)`.
    pub fn predicted_decrease(&self) -> f64 {
        -(self.q_dw + 0.5 * self.dw_p_dw)
    }
}

/// A subproblem solver of one level and problem shape, built once and refilled every
/// SQP iteration.
pub(crate) trait Subproblem: std::fmt::Debug + Send {
    /// The rows and blocks of this level's subproblem.
    fn layout(&self) -> &Layout;
    /// Writes the subproblem of `at`.
    fn fill(&mut self, at: &Linearised<'_>);
    /// The solver tolerance in use.
    fn tolerance(&self) -> f64;
    /// Sets the solver tolerance for the next solves (no rebuild).
    fn set_tolerance(&mut self, tol: f64);
    /// Solves the filled subproblem.
    fn solve(&mut self) -> SubproblemStatus;
    /// Interior-point iterations of the last solve.
    fn last_iterations(&self) -> u32;
    /// The step `dw` of the last solve.
    fn step(&self) -> &[f64];
    /// The last solve's multipliers in row order ([`Layout`]: equalities, boxes, cone).
    fn multipliers(&self, z: &mut Vec<f64>);
    /// The quadratic model of the last step.
    fn model(&mut self) -> StepModel;

    // Warm starts across subproblems: only the Riccati solver has them.

    /// The next solve starts cold (a new SQP start point).
    fn cold_next(&mut self) {}
    /// The next solve starts from a point near a solution ([`Start::Shifted`]).
    fn shifted_next(&mut self) {}
    /// The multipliers follow a shift of the plan by `stages` intervals.
    fn shift_warm(&mut self, _stages: usize) {}
    /// The multipliers follow a shift of the plan by `stages` (a fraction of) intervals,
    /// interpolated; the next solve starts from [`Start::Shifted`].
    fn shift_fraction(&mut self, _stages: f64) {
        self.shifted_next();
    }
    /// The warm-start state, for snapshots.
    fn warm_state(&self) -> (WarmState, Start) {
        (WarmState::default(), Start::Cold)
    }
    /// Returns to a [`Subproblem::warm_state`].
    fn set_warm_state(&mut self, _w: &(WarmState, Start)) {}
    /// The weight of [`Linearised::curvature`] in the next subproblem's Hessian: the
    /// last OCP2 subproblem's budget multiplier (0: not used, nothing to compute).
    fn curvature_weight(&self) -> f64 {
        0.0
    }
    /// Iterative-refinement steps so far (diagnostics).
    fn refinements(&self) -> u64 {
        0
    }
    /// Times a solver object was rebuilt because an update was refused.
    fn rebuilds(&self) -> usize {
        0
    }
    /// The stage form of the last subproblem (Riccati only).
    #[cfg(test)]
    fn stage_qp(&self) -> Option<&super::riccati::StageQp> {
        None
    }
    /// Sizes and the linear solver's fill, for diagnostics.
    #[cfg(test)]
    fn describe(&self) -> String {
        String::new()
    }
}

/// The subproblem solver `settings.qp_solver` for `stage` of `p`.
pub(crate) fn for_level(
    p: &OcpProblem,
    stage: Stage,
    settings: &SqpSettings,
) -> Box<dyn Subproblem> {
    let layout = Layout::new(p, stage);
    match settings.qp_solver {
        QpSolverKind::Riccati => Box::new(riccati::RiccatiSubproblem::new(layout, settings)),
        QpSolverKind::Clarabel => Box::new(clarabel::ClarabelSubproblem::new(layout, settings)),
    }
}

/// The rows (equalities, boxes, then OCP2's cone) and residual blocks of one level's
/// subproblem.
#[derive(Debug, Clone)]
pub(crate) struct Layout {
    pub stage: Stage,
    /// Intervals N.
    pub n: usize,
    /// Variables `7N + 5`.
    pub nw: usize,
    /// Substeps per interval: times the residuals per sample, the rows of a block.
    substeps: usize,
    /// Box rows: (variable, +1 upper / -1 lower, bound).
    pub boxes: Vec<(usize, f64, f64)>,
    /// Equality rows `5 (N + 1)`: the initial state, then continuity per interval.
    pub neq: usize,
    /// The cone's first row (OCP2), right after the boxes.
    pub soc_row: usize,
    /// The problem has a reference line: OCP2's Hessian has the `(x_k, y_k)` entries
    /// of the lateral term (none otherwise: the paper's and today's patterns).
    pub lateral: bool,
}

impl Layout {
    fn new(p: &OcpProblem, stage: Stage) -> Self {
        let n = p.intervals();
        let boxes = box_rows(p);
        let neq = NX * (n + 1);
        Layout {
            stage,
            n,
            nw: p.nw(),
            substeps: p.substeps(),
            soc_row: neq + boxes.len(),
            boxes,
            neq,
            lateral: p.reference_line().is_some(),
        }
    }

    /// Variables of node / interval `k`: 7, or 5 for the final node.
    pub fn width(&self, k: usize) -> usize {
        if k < self.n { NXU } else { NX }
    }

    /// The residual rows of block `k` (its substeps' residuals; the final node's), with
    /// `per_sample` residuals per sample ([`Linearization::residuals_per_sample`]).
    fn block_rows(&self, k: usize, per_sample: usize) -> Range<usize> {
        let lo = k * self.substeps * per_sample;
        let hi = if k < self.n {
            lo + self.substeps * per_sample
        } else {
            lo + per_sample
        };
        lo..hi
    }

    /// The right-hand side of box row `(var, sign, bound)` at `w`: the slack of `w`.
    fn box_rhs(&(var, sign, bound): &(usize, f64, f64), w: &[f64]) -> f64 {
        if sign > 0.0 {
            bound - w[var]
        } else {
            w[var] - bound
        }
    }
}

/// The box rows: 4 per interval (controls), then 5 per node k = 1..N.
fn box_rows(p: &OcpProblem) -> Vec<(usize, f64, f64)> {
    let b = p.bounds();
    let n = p.intervals();
    let mut out = Vec::with_capacity(9 * n);
    for k in 0..n {
        let u = OcpProblem::ui(k);
        out.push((u, 1.0, b.accel[1]));
        out.push((u, -1.0, b.accel[0]));
        out.push((u + 1, 1.0, b.steer[1]));
        out.push((u + 1, -1.0, b.steer[0]));
    }
    for k in 1..=n {
        let x = OcpProblem::xi(k);
        out.push((x, 1.0, b.x[1]));
        out.push((x, -1.0, b.x[0]));
        out.push((x + 1, 1.0, b.y[1]));
        out.push((x + 1, -1.0, b.y[0]));
        out.push((x + 3, -1.0, b.v_min));
    }
    out
}

/// OCP1's block `k`: the upper triangle of `J_k'J_k` (of `D_k J_k'J_k D_k` unless
/// `at.track_scale` is 1: [`scale_along_track`]) and `2 J_k'r_k` ([`budget::gram`]).
#[inline]
fn gauss_newton_block(
    layout: &Layout,
    at: &Linearised<'_>,
    k: usize,
) -> ([[f64; NXU]; NXU], [f64; NXU]) {
    let lin = at.lin;
    let rows = layout.block_rows(k, lin.residuals_per_sample());
    let mut g = budget::gram_fast(&lin.jr[rows.clone()], &lin.r[rows], 2.0);
    if at.track_scale != 1.0 {
        let width = layout.width(k);
        for a in 0..width {
            for b in 0..a {
                g.jtj[a][b] = g.jtj[b][a];
            }
        }
        let phi = at.w[OcpProblem::xi(k) + 2];
        scale_along_track(&mut g.jtj, width, phi, at.track_scale);
    }
    (g.jtj, g.jtr)
}

/// OCP1's Hessian entry `(a, b)` from `J'J`: `2 (J'J + mu I)`.
#[inline]
fn gauss_newton_hessian(jtj: f64, a: usize, b: usize, mu: f64) -> f64 {
    2.0 * jtj + if a == b { 2.0 * mu } else { 0.0 }
}

#[cfg(test)]
mod tests;
