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
//!   Gauss-Newton model of (21), `sum_k ||Q_k' r_k + R_k dw_k||^2 <= t^2` (see
//!   [`compress`]), `t^2 = J1* + eps - tol_feas - ||(I - Q Q') r||^2`.
//!
//! [`Subproblem`] is the solver-independent interface; each backend has its own file
//! and fills its own data layout from the linearisation: [`riccati`] (the stage form of
//! [`crate::sqp::riccati`], the default) and [`clarabel`] (a conic QP with a fixed
//! sparsity pattern). Both receive the same f64 values, summed in the same order.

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

/// OCP1's block `k`: the upper triangle of `J_k'J_k` and `2 J_k'r_k`, row by row into
/// fixed-size accumulators (the 28 + 7 sums are independent: no chain of additions).
#[inline]
fn gauss_newton_block(
    layout: &Layout,
    lin: &Linearization,
    k: usize,
) -> ([[f64; NXU]; NXU], [f64; NXU]) {
    let rows = layout.block_rows(k, lin.residuals_per_sample());
    let mut jtj = [[0.0; NXU]; NXU];
    let mut jtr = [0.0; NXU];
    for (j, &r) in lin.jr[rows.clone()].iter().zip(&lin.r[rows]) {
        for a in 0..NXU {
            for b in a..NXU {
                jtj[a][b] += j[a] * j[b];
            }
            jtr[a] += 2.0 * j[a] * r;
        }
    }
    (jtj, jtr)
}

/// OCP1's Hessian entry `(a, b)` from `J'J`: `2 (J'J + mu I)`.
#[inline]
fn gauss_newton_hessian(jtj: f64, a: usize, b: usize, mu: f64) -> f64 {
    2.0 * jtj + if a == b { 2.0 * mu } else { 0.0 }
}

/// OCP2's budget blocks: the scratch of [`compress`] (grown once to a block's rows).
#[derive(Debug, Default)]
struct BudgetBlocks {
    j: Vec<[f64; NXU]>,
    r: Vec<f64>,
    v: Vec<f64>,
}

impl BudgetBlocks {
    /// Compresses every block of `lin` and hands `(k, width, R_k, Q_k' r_k)` to `put`;
    /// returns the cone's right-hand side `t` (see the module docs).
    fn compress_all(
        &mut self,
        layout: &Layout,
        at: &Linearised<'_>,
        mut put: impl FnMut(usize, usize, &[[f64; NXU]; NXU], &[f64; NXU]),
    ) -> f64 {
        let mut perp2 = 0.0;
        for k in 0..=layout.n {
            let width = layout.width(k);
            let rows = layout.block_rows(k, at.lin.residuals_per_sample());
            let (jr, r) = (&at.lin.jr[rows.clone()], &at.lin.r[rows]);
            gather_nonzero_rows(jr, r, width, &mut self.j, &mut self.r);
            let (rk, qtr, pp) = compress_fast(&mut self.j, &mut self.r, width, &mut self.v);
            perp2 += pp;
            put(k, width, &rk, &qtr);
        }
        // tightened by tol_feas so that the converged J1 is <= J1* + eps itself
        let tight = (at.budget - at.tol_feas).max(0.5 * at.budget);
        (tight - perp2).max(0.0).sqrt()
    }
}

/// The rows of a block to compress into `j` and `r`: all but those past the first
/// `width` whose residual and Jacobian row are exactly zero (a body point with no risk
/// in reach: most rows of the moving objects). Such a row adds +-0 to every sum of
/// [`compress`] and stays zero under its reflections, and past the first `width` rows
/// it is never a pivot, so leaving it out gives the same `R_k`, `Q_k' r_k` and `perp`
/// bit for bit (a NaN row is kept: NaN != 0).
fn gather_nonzero_rows(
    jr: &[[f64; NXU]],
    r: &[f64],
    width: usize,
    j: &mut Vec<[f64; NXU]>,
    r_out: &mut Vec<f64>,
) {
    j.clear();
    r_out.clear();
    for (i, (row, &ri)) in jr.iter().zip(r).enumerate() {
        if i < width || ri != 0.0 || row.iter().any(|&x| x != 0.0) {
            j.push(*row);
            r_out.push(ri);
        }
    }
}

/// [`compress`], compiled for AVX2 where the CPU has it (bit-identical: the same
/// operations in wider vectors, see [`crate::model::avx2`]).
fn compress_fast(
    j: &mut [[f64; NXU]],
    r: &mut [f64],
    width: usize,
    v: &mut Vec<f64>,
) -> ([[f64; NXU]; NXU], [f64; NXU], f64) {
    #[cfg(target_arch = "x86_64")]
    if crate::model::avx2() {
        // SAFETY: the CPU has AVX2.
        return unsafe { compress_avx2(j, r, width, v) };
    }
    compress(j, r, width, v)
}

/// [`compress`] compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn compress_avx2(
    j: &mut [[f64; NXU]],
    r: &mut [f64],
    width: usize,
    v: &mut Vec<f64>,
) -> ([[f64; NXU]; NXU], [f64; NXU], f64) {
    compress(j, r, width, v)
}

/// Householder QR of one block's residual Jacobian `J_k` (rows `j`, first `width`
/// columns): returns `R_k` (upper triangular, rows beyond the row count are 0), `Q_k' r_k`
/// (first `width` entries) and `||(I - Q_k Q_k') r_k||^2`, so that
/// `||r_k + J_k d||^2 = ||Q_k' r_k + R_k d||^2 + perp`. This shrinks OCP2's cone from one
/// row per residual to `7N + 5` rows; J is overwritten.
#[inline(always)]
pub(crate) fn compress(
    j: &mut [[f64; NXU]],
    r: &mut [f64],
    width: usize,
    v: &mut Vec<f64>,
) -> ([[f64; NXU]; NXU], [f64; NXU], f64) {
    let m = j.len();
    let steps = width.min(m);
    for c in 0..steps {
        let sc = householder_scale((c..m).map(|i| j[i][c]));
        let norm = (c..m).map(|i| (j[i][c] * sc).powi(2)).sum::<f64>().sqrt();
        if norm == 0.0 {
            continue;
        }
        let alpha = if j[c][c] > 0.0 { -norm } else { norm };
        // v = x - alpha e1 (times `sc`: the reflection I - 2 vv'/v'v does not depend
        // on v's length), stored in a scratch column (caller-owned: no allocation
        // once it has grown to the block's row count)
        v.clear();
        v.extend((c..m).map(|i| j[i][c] * sc));
        v[0] -= alpha;
        let vv: f64 = v.iter().map(|x| x * x).sum();
        if vv == 0.0 {
            continue;
        }
        // v'J (columns c..width) and v'r in one pass over the rows: independent sums
        let mut d = [0.0; NXU];
        let mut dr = 0.0;
        for ((row, &ri), &vi) in j[c..].iter().zip(&r[c..]).zip(v.iter()) {
            for cc in c..NXU {
                d[cc] += vi * row[cc];
            }
            dr += vi * ri;
        }
        let f = 2.0 / vv;
        for dc in d.iter_mut() {
            *dc *= f;
        }
        let dr = dr * f;
        for ((row, ri), &vi) in j[c..].iter_mut().zip(r[c..].iter_mut()).zip(v.iter()) {
            for cc in c..width {
                row[cc] -= d[cc] * vi;
            }
            *ri -= dr * vi;
        }
    }
    let mut rk = [[0.0; NXU]; NXU];
    let mut qtr = [0.0; NXU];
    for i in 0..steps {
        for c in i..width {
            rk[i][c] = j[i][c];
        }
        qtr[i] = r[i];
    }
    let perp = r[steps..].iter().map(|x| x * x).sum();
    (rk, qtr, perp)
}

/// Columns whose largest entry lies outside `[HOUSEHOLDER_SAFE, 1 / HOUSEHOLDER_SAFE]`
/// are scaled before their Householder vector is formed. Below about 1.5e-154 the
/// squares in `v'v` underflow (to 0 or to subnormals), so `2 / v'v` overflows to
/// infinity and the reflection fills the block with NaN: on free road (the
/// CommonRoad cut-in scene, J1* = 1e-20) the fitted map's risk is ~1e-160 along
/// most of the path, and the NaN in `R_k` made OCP2's first Riccati factorisation
/// fail. 1e-150 keeps `v'v >= 2e-300` (normal); inside the range the factor is
/// exactly 1, so those columns are reflected bit for bit as before.
const HOUSEHOLDER_SAFE: f64 = 1e-150;

/// The factor a column is multiplied by before forming its Householder vector: 1
/// inside the safe range, else the reciprocal of its largest entry (a power of two,
/// so the scaling itself is exact); 0 for a column too small to scale (every entry
/// below `f64::MIN_POSITIVE`: its contribution to `||r + J d||^2` is below 1e-600,
/// and it is left as it is).
fn householder_scale(col: impl Iterator<Item = f64>) -> f64 {
    let big = col.fold(0.0f64, |m, x| m.max(x.abs()));
    if (HOUSEHOLDER_SAFE..=1.0 / HOUSEHOLDER_SAFE).contains(&big) {
        return 1.0;
    }
    if !(big >= f64::MIN_POSITIVE && big.is_finite()) {
        return 0.0;
    }
    // 2^-e with 2^e the power of two at or above `big`: exact, and `big * sc` in (0.5, 1]
    let e = big.log2().ceil() as i32;
    2f64.powi(-e)
}

#[cfg(test)]
mod tests;
