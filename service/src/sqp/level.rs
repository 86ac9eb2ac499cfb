//! One level of the two-level OCP solved by Gauss-Newton SQP.
//!
//! # Subproblems
//! At the iterate `w` the step `dw` solves (variables `dw`; by the Riccati interior-point
//! method of [`super::riccati`] or by clarabel, `SqpSettings::qp_solver`; both get the
//! same data, the clarabel arrays are filled and converted to the stage form):
//! - OCP1: `min ||r + J dw||^2 + mu ||dw||^2` (P = 2(J'J + mu I), block diagonal
//!   7x7 per interval), s.t. the linearised continuity `x_{k+1} + dx_{k+1} =
//!   F + S_k (dx_k, du_k)`, the fixed initial state `x_0 + dx_0 = x0` (zero cone), and
//!   the box bounds as `NonnegativeConeT` rows `hi - w - dw >= 0`, `w + dw - lo >= 0`.
//! - OCP2: `min J2(w + dw) + mu ||dw||^2` (exact, J2 is quadratic) s.t. the same and the
//!   Gauss-Newton model of (21), `(sqrt(J1* + eps), r + J dw) in SOC`.
//!
//! # Regularisation (Levenberg-Marquardt)
//! mu starts at `regularization`; after a full step it is divided by 10 (down to
//! `regularization_min`), after a shortened step multiplied by 2, after a failed line
//! search multiplied by 10 and the step is retried (up to `regularization_max`).
//!
//! # Iterates are simulations
//! Every iterate's node states are a forward simulation of its controls from `x0`
//! (the start point is projected that way, and each line-search trial `u + alpha du`
//! is re-simulated): the defects are zero at every iterate, the subproblem is still
//! the sparse multiple-shooting QP (which equals the condensed one at zero defects).
//! Without this, OCP2 (whose objective has no curvature in the states) crept along
//! with tiny steps limited by the defects' nonlinearity.
//!
//! # Elastic risk budget
//! If an OCP2 iterate exceeds the budget (a shifted warm start can) and the cone model
//! cannot reach it, the subproblem is re-solved with the budget relaxed halfway to the
//! iterate's J1, then to J1 itself (where `dw = 0` is feasible); the merit function keeps
//! penalising the excess over the true budget.
//!
//! # Globalisation
//! l1 merit `phi(w) = f(w) + rho (||defects||_1 + ||x_0 - x0||_1) + rho_r max(0, J1(w) -
//! J1* - eps)` (the last term in OCP2 only), Armijo backtracking on
//! `D = grad f' dw - rho ||c||_1 - rho_r max(0, J1 - B)`. Penalty update before the
//! line search: `rho = max(rho, 1.1 ||z_eq||_inf + 1e-4)` with `z_eq` the subproblem's
//! equality multipliers, and `rho_r = max(rho_r, 1.1 z_0 / (2 sqrt(B)) + 1e-4)` with
//! `z_0` the cone's first dual (the multiplier of the squared budget constraint).
//!
//! # Termination
//! Converged when the constraint violation (largest defect, initial-state mismatch,
//! budget excess) is `<= tol_feas`, the risk budget holds exactly (the cone is tightened
//! by `tol_feas` for that), and the Lagrangian's gradient
//! `||grad f + A' z||_inf = ||P dw||_inf <= tol_kkt max(1, ||grad f||_inf)`, or the step is
//! below `tol_step`, or (OCP1 only) the Gauss-Newton model predicts a J1 decrease of at most
//! `tol_j1_star * eps`: J1* is only used through the budget J1* + eps (this ends the slow
//! linear Gauss-Newton tail on a flat risk valley). The inexact-SQP flag only goes from
//! loose to exact within one start point.
//!
//! Warm solves (`TwoLevelSolver::solve_warm`) add one test per level, on the model's
//! predicted decrease `pred = -(q'dw + dw'P dw / 2)` of an exact subproblem: a feasible
//! iterate is converged when `pred <= warm_tol_j1 * eps` (OCP1) or
//! `pred <= warm_tol_j2 * max(J2, 1e-6)` (OCP2), either for the next step (the iterate is
//! returned as it is) or for the full step (alpha = 1) that led to it (the iterate after
//! the step is returned, feasibility checked there). `LevelReport::warm_stop` says when
//! this test, not the cold ones, ended a level.
//!
//! # Work per iteration
//! Every iterate is a simulation, so the line search evaluates a trial with one fused
//! pass (`OcpProblem::simulate_evaluate`). The full step (alpha = 1) is linearised
//! instead when that linearisation will likely be used (the next iteration, or OCP2
//! starting from OCP1's solution); a linearisation is reused whenever the next one is
//! asked for at the same point within the same solve call (same map).

use std::time::Instant;

use clarabel::solver::SupportedConeT;

use super::qp::{Pattern, Qp, QpTolerances};
use super::riccati::{IpmSettings, RiccatiQp, SHIFTED_MAX_ITER, StageQp, Start, WarmState};
use super::settings::QpSolverKind;
use super::subproblem::SubproblemStatus;
use super::{SolveStatus, SqpSettings};
use crate::model::{NX, NXU, State};
use crate::ocp::{Evaluation, Linearization, OcpProblem, Stage};
use crate::risk_map::RiskField;

/// The subproblem's fixed structure for one level and problem shape.
#[derive(Debug)]
pub(crate) struct LevelQp {
    stage: Stage,
    qp: Qp,
    p_rows: Vec<usize>,
    p_cols: Vec<usize>,
    /// (variable, +1 upper / -1 lower, bound)
    boxes: Vec<(usize, f64, f64)>,
    neq: usize,
    soc_row: usize,
    nw: usize,
    n: usize,
    s: usize,
    nb: usize,
    pdw: Vec<f64>,
    jbuf: Vec<[f64; NXU]>,
    rbuf: Vec<f64>,
    vbuf: Vec<f64>,
    /// Which solver runs the subproblems.
    kind: QpSolverKind,
    /// The Riccati interior-point solver's data and workspace (used if `kind` is
    /// `Riccati`; the clarabel arrays are still filled and converted, so both solvers
    /// see the same subproblem).
    stage_qp: StageQp,
    ipm: RiccatiQp,
    /// How the next Riccati solve starts (cold after a new SQP start point, else from
    /// the previous subproblem's multipliers and slacks if `qp_warm_start`).
    next_start: Start,
    warm_start: bool,
    /// Warm-start pushes: within an SQP start point, and for the first subproblem after
    /// a shift (`SqpSettings::qp_warm_push`, `qp_warm_push_shift`).
    push: f64,
    push_shift: f64,
    /// `SqpSettings::qp_warm_after_shift`.
    warm_after_shift: bool,
    next_push: f64,
    last_iterations: u32,
}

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

impl LevelQp {
    /// Builds the pattern and the (not yet factored) clarabel problem.
    pub fn new(p: &OcpProblem, stage: Stage, settings: &SqpSettings) -> Self {
        let n = p.intervals();
        let nw = p.nw();
        let s = p.substeps();
        let nb = p.body_points();
        let neq = NX * (n + 1);
        let boxes = box_rows(p);
        let (mut ar, mut ac) = (Vec::new(), Vec::new());
        for i in 0..NX {
            ar.push(i);
            ac.push(i);
        }
        for k in 0..n {
            for r in 0..NX {
                let row = NX + NX * k + r;
                for c in 0..NXU {
                    ar.push(row);
                    ac.push(OcpProblem::xi(k) + c);
                }
                ar.push(row);
                ac.push(OcpProblem::xi(k + 1) + r);
            }
        }
        for (i, &(var, _, _)) in boxes.iter().enumerate() {
            ar.push(neq + i);
            ac.push(var);
        }
        let soc_row = neq + boxes.len();
        let mut cones = vec![
            SupportedConeT::ZeroConeT(neq),
            SupportedConeT::NonnegativeConeT(boxes.len()),
        ];
        let mut m = soc_row;
        let (mut pr, mut pc) = (Vec::new(), Vec::new());
        match stage {
            Stage::Risk => {
                for k in 0..=n {
                    let width = if k < n { NXU } else { NX };
                    let base = OcpProblem::xi(k);
                    for a in 0..width {
                        for b in a..width {
                            pr.push(base + a);
                            pc.push(base + b);
                        }
                    }
                }
            }
            Stage::Steering => {
                for i in 0..nw {
                    pr.push(i);
                    pc.push(i);
                }
                // the cone holds R_k dw_k + Q_k' r_k per block (see `compress`)
                let mut row = soc_row + 1;
                for k in 0..=n {
                    let width = if k < n { NXU } else { NX };
                    let base = OcpProblem::xi(k);
                    for i in 0..width {
                        for c in i..width {
                            ar.push(row + i);
                            ac.push(base + c);
                        }
                    }
                    row += width;
                }
                cones.push(SupportedConeT::SecondOrderConeT(row - soc_row));
                m = row;
            }
        }
        let qp = Qp::new(
            Pattern::new(nw, nw, &pr, &pc),
            Pattern::new(m, nw, &ar, &ac),
            cones,
            QpTolerances {
                tol: settings.qp_tol,
                max_iter: settings.qp_max_iter,
            },
        );
        let bounds: Vec<(usize, f64)> = boxes.iter().map(|&(v, sg, _)| (v, sg)).collect();
        let stage_qp = StageQp::new(n, &bounds, stage == Stage::Steering);
        let ipm = RiccatiQp::new(
            &stage_qp,
            IpmSettings {
                tol: settings.qp_tol,
                max_iter: settings.qp_max_iter,
                warm_push: settings.qp_warm_push,
                // off: see `riccati::WARM_RESTART_BELOW` for what it did
                restart_below: 0.0,
                shifted_max_iter: SHIFTED_MAX_ITER,
            },
        );
        let mut lq = LevelQp {
            kind: settings.qp_solver,
            stage_qp,
            ipm,
            next_start: Start::Cold,
            warm_start: settings.qp_warm_start,
            push: settings.qp_warm_push,
            push_shift: settings.qp_warm_push_shift,
            warm_after_shift: settings.qp_warm_after_shift,
            next_push: settings.qp_warm_push,
            last_iterations: 0,
            stage,
            qp,
            p_rows: pr,
            p_cols: pc,
            boxes,
            neq,
            soc_row,
            nw,
            n,
            s,
            nb,
            pdw: vec![0.0; nw],
            jbuf: Vec::new(),
            rbuf: Vec::new(),
            vbuf: Vec::new(),
        };
        lq.fill_constant_a();
        lq
    }

    fn fill_constant_a(&mut self) {
        let a = &mut self.qp.a;
        for v in a.iter_mut().take(NX) {
            *v = 1.0;
        }
        let box0 = NX + self.n * NX * (NXU + 1);
        for (i, &(_, sign, _)) in self.boxes.iter().enumerate() {
            a[box0 + i] = sign;
        }
    }

    /// Writes the subproblem at `w` (linearisation `lin`) with regularisation `mu` and,
    /// for OCP2, budget `budget = J1* + eps`.
    #[allow(clippy::too_many_arguments)]
    fn fill(
        &mut self,
        p: &OcpProblem,
        w: &[f64],
        x0: &State,
        lin: &Linearization,
        mu: f64,
        budget: f64,
        tol_feas: f64,
    ) {
        let n = self.n;
        let qp = &mut self.qp;
        // A: continuity blocks
        let mut t = NX;
        for k in 0..n {
            let sk = &lin.sens[k];
            for row in sk.iter() {
                for &v in row.iter() {
                    qp.a[t] = -v;
                    t += 1;
                }
                qp.a[t] = 1.0;
                t += 1;
            }
        }
        // b: initial state, defects, boxes
        for i in 0..NX {
            qp.b[i] = x0[i] - w[i];
        }
        qp.b[NX..NX * (n + 1)].copy_from_slice(&lin.defects);
        for (i, &(var, sign, bound)) in self.boxes.iter().enumerate() {
            qp.b[self.neq + i] = if sign > 0.0 {
                bound - w[var]
            } else {
                w[var] - bound
            };
        }
        qp.q.iter_mut().for_each(|v| *v = 0.0);
        match self.stage {
            Stage::Risk => {
                let mut pt = 0;
                for k in 0..=n {
                    let width = if k < n { NXU } else { NX };
                    let base = OcpProblem::xi(k);
                    let lo = k * self.s * self.nb;
                    let hi = if k < n {
                        lo + self.s * self.nb
                    } else {
                        lo + self.nb
                    };
                    // J_k'J_k and J_k'r_k, row by row into fixed-size accumulators (the
                    // 28 + 7 sums are independent: no chain of dependent additions)
                    let mut jtj = [[0.0; NXU]; NXU];
                    let mut jtr = [0.0; NXU];
                    for (j, &r) in lin.jr[lo..hi].iter().zip(&lin.r[lo..hi]) {
                        for a in 0..NXU {
                            for b in a..NXU {
                                jtj[a][b] += j[a] * j[b];
                            }
                            jtr[a] += 2.0 * j[a] * r;
                        }
                    }
                    for (a, row) in jtj.iter().enumerate().take(width) {
                        for (b, &v) in row.iter().enumerate().take(width).skip(a) {
                            qp.p[pt] = 2.0 * v + if a == b { 2.0 * mu } else { 0.0 };
                            pt += 1;
                        }
                        qp.q[base + a] += jtr[a];
                    }
                }
            }
            Stage::Steering => {
                let h = p.h();
                for i in 0..self.nw {
                    qp.p[i] = 2.0 * mu;
                }
                for k in 0..n {
                    let i = OcpProblem::ui(k) + 1;
                    qp.p[i] += 2.0 * h;
                    qp.q[i] = 2.0 * h * w[i];
                }
                let mut at = NX + n * NX * (NXU + 1) + self.boxes.len();
                let mut row = self.soc_row + 1;
                let mut perp2 = 0.0;
                for k in 0..=n {
                    let width = if k < n { NXU } else { NX };
                    let lo = k * self.s * self.nb;
                    let hi = if k < n {
                        lo + self.s * self.nb
                    } else {
                        lo + self.nb
                    };
                    self.jbuf.clear();
                    self.jbuf.extend_from_slice(&lin.jr[lo..hi]);
                    self.rbuf.clear();
                    self.rbuf.extend_from_slice(&lin.r[lo..hi]);
                    let (rk, qtr, pp) =
                        compress(&mut self.jbuf, &mut self.rbuf, width, &mut self.vbuf);
                    perp2 += pp;
                    for i in 0..width {
                        qp.b[row + i] = qtr[i];
                        for &v in &rk[i][i..width] {
                            qp.a[at] = -v;
                            at += 1;
                        }
                    }
                    row += width;
                }
                // tightened by tol_feas so that the converged J1 is <= J1* + eps itself
                let tight = (budget - tol_feas).max(0.5 * budget);
                qp.b[self.soc_row] = (tight - perp2).max(0.0).sqrt();
            }
        }
    }

    /// The subproblem tolerance in use.
    pub fn tolerance(&self) -> f64 {
        match self.kind {
            QpSolverKind::Clarabel => self.qp.tolerance(),
            QpSolverKind::Riccati => self.ipm.settings.tol,
        }
    }

    /// Sets the subproblem tolerance (both solvers; no rebuild).
    pub fn set_tolerance(&mut self, tol: f64) {
        self.qp.set_tolerance(tol);
        if tol.is_finite() && tol > 0.0 {
            self.ipm.settings.tol = tol;
        }
    }

    /// The next Riccati solve starts cold (a new SQP start point).
    pub fn cold_next(&mut self) {
        self.next_start = Start::Cold;
    }

    /// The next Riccati solve starts cold with the smaller barrier parameter of
    /// [`Start::Shifted`] (a start point near a solution: a shifted plan, or OCP1's new
    /// solution as OCP2's warm-cycle start).
    pub(crate) fn shifted_next(&mut self) {
        self.next_start = Start::Shifted;
    }

    /// Riccati refinement steps so far (diagnostics).
    pub fn refinements(&self) -> u64 {
        self.ipm.refinements
    }

    /// The Riccati solver's warm-start state (multipliers and how the next solve starts).
    pub(crate) fn warm_state(&self) -> (WarmState, Start) {
        (self.ipm.warm_state(), self.next_start)
    }

    /// Returns to a [`LevelQp::warm_state`].
    pub(crate) fn set_warm_state(&mut self, w: &(WarmState, Start)) {
        self.ipm.set_warm_state(&w.0);
        self.next_start = w.1;
    }

    /// Shifts the Riccati multipliers by `stages` shooting intervals (the SQP's
    /// [`crate::sqp::TwoLevelSolver::shift`] by a whole number of intervals): interval /
    /// node `k` takes the old `k + stages`, the tail repeats the last one. The next
    /// subproblem then starts from them (its slacks come from the new iterate) if
    /// `qp_warm_after_shift`, else from [`Start::Shifted`]; a shift by the whole horizon
    /// or more starts cold.
    pub(crate) fn shift_warm(&mut self, stages: usize) {
        let n = self.n;
        if stages == 0 {
            return;
        }
        if stages >= n {
            self.next_start = Start::Cold;
            return;
        }
        if !self.warm_after_shift {
            self.next_start = Start::Shifted;
            return;
        }
        self.next_push = self.push_shift;
        let pi = &mut self.ipm.pi;
        for k in 0..=n {
            let src = (k + stages).min(n);
            for i in 0..NX {
                pi[NX * k + i] = pi[NX * src + i];
            }
        }
        // box rows: 4 per interval (controls), then 5 per node k = 1..N (see `box_rows`)
        let lam = &mut self.ipm.lam;
        for k in 0..n {
            let src = (k + stages).min(n - 1);
            for i in 0..4 {
                lam[4 * k + i] = lam[4 * src + i];
            }
        }
        let base = 4 * n;
        for k in 1..=n {
            let src = (k + stages).min(n);
            for i in 0..5 {
                lam[base + 5 * (k - 1) + i] = lam[base + 5 * (src - 1) + i];
            }
        }
    }

    /// Interior-point iterations of the last subproblem.
    pub fn last_iterations(&self) -> u32 {
        self.last_iterations
    }

    /// Solves the filled subproblem with the selected solver; the step lands in
    /// `qp.x`, the multipliers in `qp.z` (clarabel's layout for both solvers).
    pub fn solve(&mut self) -> SubproblemStatus {
        match self.kind {
            QpSolverKind::Clarabel => {
                let st = self.qp.solve();
                self.last_iterations = self.qp.last_iterations;
                st
            }
            QpSolverKind::Riccati => self.solve_riccati(),
        }
    }

    fn solve_riccati(&mut self) -> SubproblemStatus {
        self.fill_stage();
        let start = if self.warm_start {
            self.next_start
        } else {
            Start::Cold
        };
        self.ipm.settings.warm_push = self.next_push;
        self.next_push = self.push;
        let st = self.ipm.solve(&self.stage_qp, start);
        self.last_iterations = self.ipm.iterations;
        match st {
            SubproblemStatus::Solved => {
                if self.ipm.z.iter().any(|v| !v.is_finite()) {
                    self.next_start = Start::Cold;
                    return SubproblemStatus::Failed;
                }
                self.write_back();
                self.next_start = Start::Dual;
                SubproblemStatus::Solved
            }
            SubproblemStatus::Infeasible => {
                self.next_start = Start::Cold;
                SubproblemStatus::Infeasible
            }
            SubproblemStatus::Failed => {
                self.next_start = Start::Cold;
                SubproblemStatus::Failed
            }
        }
    }

    /// Converts the filled clarabel arrays into the stage form (same subproblem).
    fn fill_stage(&mut self) {
        let n = self.n;
        let qp = &self.qp;
        let d = &mut self.stage_qp;
        for k in 0..=n {
            d.hess[k] = [[0.0; NXU]; NXU];
            let width = if k < n { NXU } else { NX };
            d.grad[k] = [0.0; NXU];
            d.grad[k][..width].copy_from_slice(&qp.q[OcpProblem::xi(k)..OcpProblem::xi(k) + width]);
        }
        for t in 0..qp.p.len() {
            let (i, j) = (self.p_rows[t], self.p_cols[t]);
            let k = i / NXU;
            let (a, b) = (i % NXU, j - NXU * k);
            d.hess[k][a][b] = qp.p[t];
            d.hess[k][b][a] = qp.p[t];
        }
        d.x_init.copy_from_slice(&qp.b[..NX]);
        let mut t = NX;
        for k in 0..n {
            for r in 0..NX {
                for c in 0..NXU {
                    d.dynamics[k][r][c] = -qp.a[t];
                    t += 1;
                }
                t += 1;
                d.offset[k][r] = qp.b[NX + NX * k + r];
            }
        }
        for i in 0..self.boxes.len() {
            d.bound_rhs[i] = qp.b[self.neq + i];
        }
        if self.stage == Stage::Steering {
            let mut at = t + self.boxes.len();
            let mut row = self.soc_row + 1;
            for k in 0..=n {
                let width = if k < n { NXU } else { NX };
                d.quad_r[k] = [[0.0; NXU]; NXU];
                d.quad_d[k] = [0.0; NXU];
                for i in 0..width {
                    d.quad_d[k][i] = qp.b[row + i];
                    for c in i..width {
                        d.quad_r[k][i][c] = -qp.a[at];
                        at += 1;
                    }
                }
                row += width;
            }
            d.quad_t2 = qp.b[self.soc_row].powi(2);
        }
    }

    /// Writes the Riccati solution into clarabel's `x`, `z` layout: equality duals =
    /// costates, box duals, and the cone dual `(2 lam_g t, -2 lam_g (d + R dz))` of the
    /// squared constraint's multiplier `lam_g`.
    fn write_back(&mut self) {
        let ipm = &self.ipm;
        let qp = &mut self.qp;
        qp.x.copy_from_slice(&ipm.z);
        qp.z[..self.neq].copy_from_slice(&ipm.pi);
        qp.z[self.neq..self.neq + self.boxes.len()].copy_from_slice(&ipm.lam);
        if self.stage == Stage::Steering {
            let d = &self.stage_qp;
            let lg = ipm.lg;
            qp.z[self.soc_row] = 2.0 * lg * d.quad_t2.sqrt();
            let mut row = self.soc_row + 1;
            for k in 0..=self.n {
                let width = if k < self.n { NXU } else { NX };
                let o = OcpProblem::xi(k);
                for i in 0..width {
                    let y = d.quad_d[k][i]
                        + (i..width)
                            .map(|c| d.quad_r[k][i][c] * ipm.z[o + c])
                            .sum::<f64>();
                    qp.z[row + i] = -2.0 * lg * y;
                }
                row += width;
            }
        }
    }

    #[cfg(test)]
    pub(crate) fn fill_for_test(
        &mut self,
        p: &OcpProblem,
        w: &[f64],
        x0: &State,
        lin: &Linearization,
        mu: f64,
        budget: f64,
    ) {
        self.fill(p, w, x0, lin, mu, budget, 1e-6);
    }
    /// The subproblem objective `q'x + x'Px / 2` at `x`.
    #[cfg(test)]
    pub(crate) fn objective_for_test(&self, x: &[f64]) -> f64 {
        let mut px = vec![0.0; x.len()];
        self.qp.p_times(&self.p_rows, &self.p_cols, x, &mut px);
        x.iter()
            .zip(&px)
            .zip(&self.qp.q)
            .map(|((x, px), q)| q * x + 0.5 * x * px)
            .sum()
    }
    /// The stage form of the last subproblem (the Riccati solver's input).
    #[cfg(test)]
    pub(crate) fn stage_qp_for_test(&self) -> &StageQp {
        &self.stage_qp
    }
    #[cfg(test)]
    pub(crate) fn step_for_test(&self) -> (&[f64], &[f64]) {
        (&self.qp.x, &self.qp.z)
    }
    #[cfg(test)]
    pub(crate) fn solve_for_test(&mut self) -> SubproblemStatus {
        self.solve()
    }
    #[cfg(test)]
    pub(crate) fn describe(&self) -> String {
        format!(
            "n {} m {} nnz(P) {} nnz(A) {} {}",
            self.qp.q.len(),
            self.qp.b.len(),
            self.qp.p.len(),
            self.qp.a.len(),
            self.qp.linsolver()
        )
    }
    /// Rebuild count of the clarabel object.
    pub fn rebuilds(&self) -> usize {
        self.qp.rebuilds
    }
}

/// Householder QR of one block's residual Jacobian `J_k` (rows `j`, first `width`
/// columns): returns `R_k` (upper triangular, rows beyond the row count are 0), `Q_k' r_k`
/// (first `width` entries) and `||(I - Q_k Q_k') r_k||^2`, so that
/// `||r_k + J_k d||^2 = ||Q_k' r_k + R_k d||^2 + perp`. This shrinks OCP2's cone from one
/// row per residual to `7N + 5` rows; J is overwritten.
fn compress(
    j: &mut [[f64; NXU]],
    r: &mut [f64],
    width: usize,
    v: &mut Vec<f64>,
) -> ([[f64; NXU]; NXU], [f64; NXU], f64) {
    let m = j.len();
    let steps = width.min(m);
    for c in 0..steps {
        let norm = (c..m).map(|i| j[i][c] * j[i][c]).sum::<f64>().sqrt();
        if norm == 0.0 {
            continue;
        }
        let alpha = if j[c][c] > 0.0 { -norm } else { norm };
        // v = x - alpha e1, stored in a scratch column (caller-owned: no allocation
        // once it has grown to the block's row count)
        v.clear();
        v.extend((c..m).map(|i| j[i][c]));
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

/// Caller-owned state of one level: iterate, multipliers, penalties, regularisation and
/// the clarabel object (OpEn-style cache).
#[derive(Debug)]
pub struct SqpState {
    /// The iterate `w` (see [`crate::ocp`] for its layout).
    pub w: Vec<f64>,
    /// Multipliers of the last subproblem (equality rows, boxes, cone).
    pub z: Vec<f64>,
    /// l1 penalty on defects.
    pub penalty: f64,
    /// Penalty on the risk-budget excess (OCP2).
    pub risk_penalty: f64,
    /// Current Levenberg-Marquardt mu.
    pub regularization: f64,
    pub(crate) qp: LevelQp,
    lin: Linearization,
    /// The point `lin` was made at and the solve call (`epoch`) it belongs to: within
    /// one call the map is fixed, so a linearisation at the same `w` is reused.
    lin_w: Vec<f64>,
    lin_epoch: u64,
    /// The current solve call (set by the two-level solver for each call).
    pub(crate) epoch: u64,
    /// Scratch: the linearisation of a line-search trial.
    lin_trial: Linearization,
    /// Linearisations reused so far (diagnostics).
    pub(crate) lin_reuses: usize,
    /// Far from a solution: subproblems use `qp_tol_loose` (inexact SQP).
    pub(crate) far: bool,
    /// Set by the caller right before `solve_level` when `w`'s node states are already
    /// the forward simulation of its controls from this x0 (`solve_level` then skips its
    /// own); consumed (reset) by every `solve_level` call.
    pub(crate) simulated_from: Option<State>,
    /// A warm solve: the warm termination tests (`SqpSettings::warm_tol_j1`,
    /// `warm_tol_j2`) apply.
    pub(crate) warm: bool,
    /// OCP1 of a warm solve: J1 of OCP2's own (shifted) start point. OCP2 starts from
    /// OCP1's solution only if that J1 exceeds OCP1's new budget J1* + eps, so OCP1's
    /// last full step is linearised for OCP2 only when that looks likely.
    pub(crate) steering_start_j1: Option<f64>,
}

/// What one level's solve did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LevelReport {
    /// How it ended.
    pub status: SolveStatus,
    /// SQP iterations (subproblems solved).
    pub iterations: usize,
    /// Last stationarity residual `||grad L||_inf`.
    pub kkt: f64,
    /// Constraint violation of the returned iterate.
    pub violation: f64,
    /// J1 of the returned iterate.
    pub j1: f64,
    /// J2 of the returned iterate.
    pub j2: f64,
    /// Seconds in the subproblem solver.
    pub qp_time: f64,
    /// Interior-point iterations summed over the subproblems.
    pub qp_iterations: usize,
    /// Seconds integrating with sensitivities.
    pub sens_time: f64,
    /// Seconds evaluating the risk map (linearisation).
    pub risk_time: f64,
    /// Whether a warm termination test (`SqpSettings::warm_tol_j1` / `warm_tol_j2`)
    /// ended the level (status `Converged`).
    pub warm_stop: bool,
    /// Line-search trials (simulations of a trial point) over all iterations.
    pub trials: usize,
    /// Linearisations made (not reused).
    pub linearizations: usize,
}

impl SqpState {
    /// A state for `stage` of problem `p`, iterate zero.
    pub(crate) fn new(p: &OcpProblem, stage: Stage, settings: &SqpSettings) -> Self {
        SqpState {
            w: vec![0.0; p.nw()],
            z: Vec::new(),
            penalty: settings.penalty_init,
            risk_penalty: settings.risk_penalty_init,
            regularization: settings.regularization,
            qp: LevelQp::new(p, stage, settings),
            lin: Linearization::default(),
            lin_w: Vec::new(),
            lin_epoch: u64::MAX,
            epoch: 0,
            lin_trial: Linearization::default(),
            lin_reuses: 0,
            far: true,
            simulated_from: None,
            warm: false,
            steering_start_j1: None,
        }
    }

    /// Takes `other`'s iterate and its linearisation cache (OCP2 starting from OCP1's
    /// solution: same point, same map within one call).
    pub(crate) fn start_from(&mut self, other: &SqpState) {
        self.w.clone_from(&other.w);
        if other.lin_epoch == other.epoch && other.lin_w == other.w {
            self.lin.clone_from(&other.lin);
            self.lin_w.clone_from(&other.lin_w);
            self.lin_epoch = other.lin_epoch;
        }
    }

    /// Simulates the iterate's controls from `x0` into its node states and linearises
    /// there, in one pass ([`OcpProblem::simulate_linearize_below`]); the linearisation
    /// is kept for this solve call, so the level's first iteration reuses it. Gives up
    /// once the partial J1 exceeds `limit` (J1 `None`; the iterate is then not
    /// simulated and no linearisation is kept). Returns J1 and the seconds spent in
    /// sensitivities and risk evaluation.
    pub(crate) fn simulate_linearize_below(
        &mut self,
        p: &OcpProblem,
        x0: &State,
        map: &impl RiskField,
        limit: f64,
    ) -> (Option<f64>, f64, f64) {
        let done = p.simulate_linearize_below(x0, &mut self.w, map, &mut self.lin, limit);
        if done {
            self.lin_w.clone_from(&self.w);
            self.lin_epoch = self.epoch;
        } else {
            self.lin_w.clear();
        }
        let j1 = done.then_some(self.lin.j1);
        (j1, self.lin.sens_time, self.lin.risk_time)
    }

    /// Linearises at the iterate ([`OcpProblem::linearize`]) and keeps it for this
    /// solve call (a level starting here, or taking this iterate with
    /// [`SqpState::start_from`], reuses it). Returns the seconds spent in
    /// sensitivities and risk evaluation.
    pub(crate) fn linearize(&mut self, p: &OcpProblem, map: &impl RiskField) -> (f64, f64) {
        p.linearize(&self.w, map, &mut self.lin);
        self.lin_w.clone_from(&self.w);
        self.lin_epoch = self.epoch;
        (self.lin.sens_time, self.lin.risk_time)
    }

    /// The linearisation kept for the current iterate in this solve call, if any.
    #[cfg(test)]
    pub(crate) fn kept_linearization(&self) -> Option<&Linearization> {
        (self.lin_epoch == self.epoch && self.lin_w == self.w).then_some(&self.lin)
    }

    /// Resets penalties and regularisation (new start point).
    pub(crate) fn reset(&mut self, settings: &SqpSettings) {
        self.penalty = settings.penalty_init;
        self.risk_penalty = settings.risk_penalty_init;
        self.regularization = settings.regularization;
        self.z.clear();
        self.far = true;
        self.qp.cold_next();
    }
}

fn init_mismatch(w: &[f64], x0: &State) -> (f64, f64) {
    let mut l1 = 0.0;
    let mut inf: f64 = 0.0;
    for i in 0..NX {
        let d = (w[i] - x0[i]).abs();
        l1 += d;
        inf = inf.max(d);
    }
    (l1, inf)
}

struct Point {
    f: f64,
    /// J1 - budget if positive (OCP2).
    excess: f64,
    j1: f64,
    j2: f64,
    viol: f64,
    merit: f64,
}

/// Solves one level from `st.w`. `budget` = J1* + eps (ignored by OCP1).
#[allow(clippy::too_many_arguments)]
pub(crate) fn solve_level(
    p: &OcpProblem,
    map: &impl RiskField,
    st: &mut SqpState,
    x0: &State,
    budget: f64,
    max_iter: usize,
    deadline: Option<Instant>,
    set: &SqpSettings,
) -> LevelReport {
    let stage = st.qp.stage;
    let st_warm = st.warm;
    let mut rep = LevelReport {
        status: SolveStatus::MaxIterations,
        iterations: 0,
        kkt: f64::INFINITY,
        violation: f64::INFINITY,
        j1: f64::NAN,
        j2: f64::NAN,
        qp_time: 0.0,
        qp_iterations: 0,
        sens_time: 0.0,
        risk_time: 0.0,
        warm_stop: false,
        trials: 0,
        linearizations: 0,
    };
    // the warm termination threshold on the model's predicted decrease at a point with
    // costs (j1, j2), if the warm tests apply (see `SqpSettings::warm_tol_j1`)
    let warm_threshold = |j1: f64, j2: f64| -> Option<f64> {
        if !st_warm {
            return None;
        }
        let t = match stage {
            Stage::Risk => set.warm_tol_j1 * p.epsilon_for(j1),
            Stage::Steering => set.warm_tol_j2 * j2.max(1e-6),
        };
        (t > 0.0).then_some(t)
    };
    let point = |j1: f64, j2: f64, d_l1: f64, d_inf: f64, w: &[f64], rho: f64, rho_r: f64| {
        let (m_l1, m_inf) = init_mismatch(w, x0);
        let pe = p.position_excess(w);
        let (m_l1, m_inf) = (m_l1 + pe, m_inf.max(pe));
        let excess = if stage == Stage::Steering {
            (j1 - budget).max(0.0)
        } else {
            0.0
        };
        let f = if stage == Stage::Risk { j1 } else { j2 };
        Point {
            f,
            j1,
            j2,
            excess,
            viol: d_inf.max(m_inf).max(excess),
            merit: f + rho * (d_l1 + m_l1) + rho_r * excess,
        }
    };
    // best iterate so far: (feasible?, f or merit, w, J1, J2, violation)
    type Best = Option<(bool, f64, Vec<f64>, f64, f64, f64)>;
    let mut best: Best = None;
    let consider = |best: &mut Best, w: &[f64], pt: &Point| {
        let feas = pt.viol <= set.tol_feas;
        let key = if feas { pt.f } else { pt.merit };
        let better = match best {
            None => true,
            Some((bf, bk, ..)) => (feas && !*bf) || (feas == *bf && key < *bk),
        };
        if better {
            *best = Some((feas, key, w.to_vec(), pt.j1, pt.j2, pt.viol));
        }
    };
    let mut trial = vec![0.0; st.w.len()];
    // every iterate is a forward simulation of its controls from x0 (no defects)
    if st.simulated_from.take() != Some(*x0) || st.w[..NX] != x0[..] {
        p.simulate(x0, &mut st.w);
    }
    let mut finished = false;
    let mut it = 0;
    while it < max_iter {
        if deadline.is_some_and(|d| Instant::now() >= d) {
            rep.status = SolveStatus::TimeLimit;
            break;
        }
        // reuse the linearisation if it was made at this very point in this call (the
        // accepted full step of the line search, or OCP1's last point handed to OCP2)
        if st.lin_epoch == st.epoch && st.lin_w == st.w {
            st.lin_reuses += 1;
        } else {
            p.linearize(&st.w, map, &mut st.lin);
            rep.linearizations += 1;
            st.lin_w.clone_from(&st.w);
            st.lin_epoch = st.epoch;
            rep.sens_time += st.lin.sens_time;
            rep.risk_time += st.lin.risk_time;
        }
        let d_l1: f64 = st.lin.defects.iter().map(|v| v.abs()).sum();
        let d_inf = st.lin.defects.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let cur = point(
            st.lin.j1,
            st.lin.j2,
            d_l1,
            d_inf,
            &st.w,
            st.penalty,
            st.risk_penalty,
        );
        consider(&mut best, &st.w, &cur);
        rep.j1 = cur.j1;
        rep.j2 = cur.j2;
        rep.violation = cur.viol;
        // elastic budget: if the iterate exceeds the risk budget and the cone model
        // cannot reach it, aim halfway, then at the current J1 (dw = 0 is feasible)
        let mut qs = SubproblemStatus::Infeasible;
        let mut tq = 0.0;
        for relax in [0.0, 0.5, 1.0] {
            if relax > 0.0 && !(stage == Stage::Steering && cur.excess > 0.0) {
                break;
            }
            let b = budget + relax * cur.excess + if relax >= 1.0 { set.tol_feas } else { 0.0 };
            st.qp
                .fill(p, &st.w, x0, &st.lin, st.regularization, b, set.tol_feas);
            st.qp
                .set_tolerance(if st.far { set.qp_tol_loose } else { set.qp_tol });
            let t0 = Instant::now();
            qs = st.qp.solve();
            tq += t0.elapsed().as_secs_f64();
            rep.qp_iterations += st.qp.last_iterations() as usize;
            if qs != SubproblemStatus::Infeasible {
                break;
            }
        }
        rep.qp_time += tq;
        it += 1;
        rep.iterations = it;
        match qs {
            SubproblemStatus::Solved => {}
            SubproblemStatus::Infeasible => {
                rep.status = SolveStatus::InfeasibleSubproblem;
                break;
            }
            SubproblemStatus::Failed => {
                rep.status = SolveStatus::NumericalFailure;
                break;
            }
        }
        let lq = &mut st.qp;
        let dw = &lq.qp.x;
        lq.qp.p_times(&lq.p_rows, &lq.p_cols, dw, &mut lq.pdw);
        let stat = lq.pdw.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let gscale = lq.qp.q.iter().fold(1.0f64, |a, v| a.max(v.abs()));
        let step = dw.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        rep.kkt = stat;
        st.z.clone_from(&lq.qp.z);
        let loose = lq.tolerance() > set.qp_tol;
        // once near a solution, stay exact (a loose subproblem's step and predicted
        // decrease are too inaccurate there; see `SqpSettings::qp_tol_loose`)
        st.far = st.far && stat > set.qp_loose_above * set.tol_kkt * gscale && step > set.tol_step;
        // OCP1: J1* is only needed to within a small fraction of eps (see tol_j1_star);
        // the Gauss-Newton model's predicted decrease is -(q'dw + dw'P dw / 2)
        let pred = {
            let qdw: f64 = lq.qp.q.iter().zip(dw).map(|(a, b)| a * b).sum();
            let dpd: f64 = lq.pdw.iter().zip(dw).map(|(a, b)| a * b).sum();
            -(qdw + 0.5 * dpd)
        };
        let j1_known = stage == Stage::Risk && pred <= set.tol_j1_star * p.epsilon_for(cur.j1);
        // warm solves: the predicted decrease is small against eps (OCP1) or J2 (OCP2)
        let warm_known = !loose && warm_threshold(cur.j1, cur.j2).is_some_and(|t| pred <= t);
        if cur.viol <= set.tol_feas
            && cur.excess <= 0.0
            && (stat <= set.tol_kkt * gscale || step <= set.tol_step || j1_known || warm_known)
        {
            if loose {
                // inexact subproblem: confirm with an exact one at the same point
                st.far = false;
                continue;
            }
            rep.status = SolveStatus::Converged;
            rep.warm_stop =
                warm_known && !(stat <= set.tol_kkt * gscale || step <= set.tol_step || j1_known);
            finished = true;
            break;
        }
        // penalty update
        let zeq = lq.qp.z[..lq.neq].iter().fold(0.0f64, |a, v| a.max(v.abs()));
        st.penalty = st.penalty.max(1.1 * zeq + 1e-4);
        if stage == Stage::Steering {
            let t = budget.max(1e-12).sqrt();
            let lam = lq.qp.z[lq.soc_row].abs() / (2.0 * t);
            st.risk_penalty = st.risk_penalty.max(1.1 * lam + 1e-4);
        }
        let cur = point(
            st.lin.j1,
            st.lin.j2,
            d_l1,
            d_inf,
            &st.w,
            st.penalty,
            st.risk_penalty,
        );
        let gdw: f64 = lq.qp.q.iter().zip(dw).map(|(a, b)| a * b).sum();
        let (m_l1, _) = init_mismatch(&st.w, x0);
        let excess = if stage == Stage::Steering {
            (cur.j1 - budget).max(0.0)
        } else {
            0.0
        };
        let dir = (gdw - st.penalty * (d_l1 + m_l1) - st.risk_penalty * excess).min(0.0);
        // line search
        let mut alpha = 1.0;
        let mut accepted = None;
        // the full step is linearised rather than only evaluated when its linearisation
        // will likely be used: by the next iteration, or (OCP1) by OCP2 starting from
        // OCP1's solution; not when a warm OCP2 is about to stop there
        let likely_stop = warm_threshold(cur.j1, cur.j2).is_some_and(|t| pred <= t);
        let next_iteration = it < max_iter && !likely_stop;
        // OCP1's last step: OCP2 takes it (and its linearisation) only if OCP2's own start
        // exceeds the new budget; predicted with the model's J1 after the step (a Gauss-
        // Newton step gains at most about its prediction)
        let ocp2_own_start = st.steering_start_j1.is_some_and(|j| {
            let j1 = (cur.j1 - pred).max(0.0);
            j <= j1 + p.epsilon_for(j1)
        });
        let lin_full_step = match stage {
            Stage::Risk => next_iteration || !ocp2_own_start,
            Stage::Steering => next_iteration,
        };
        let mut trial_linearized = false;
        while alpha >= set.min_step {
            for i in 0..trial.len() {
                trial[i] = st.w[i] + alpha * dw[i];
            }
            trial_linearized = alpha == 1.0 && lin_full_step;
            rep.trials += 1;
            let ev = if trial_linearized {
                rep.linearizations += 1;
                let lt = &mut st.lin_trial;
                p.simulate_linearize(x0, &mut trial, map, lt);
                rep.sens_time += lt.sens_time;
                rep.risk_time += lt.risk_time;
                Evaluation {
                    j1: lt.j1,
                    j2: lt.j2,
                    defect_l1: lt.defects.iter().map(|v| v.abs()).sum(),
                    defect_inf: lt.defects.iter().fold(0.0f64, |a, v| a.max(v.abs())),
                }
            } else {
                p.simulate_evaluate(x0, &mut trial, map)
            };
            let tp = point(
                ev.j1,
                ev.j2,
                ev.defect_l1,
                ev.defect_inf,
                &trial,
                st.penalty,
                st.risk_penalty,
            );
            if tp.merit.is_finite()
                && tp.merit <= cur.merit + set.armijo * alpha * dir + 1e-14 * cur.merit.abs()
            {
                accepted = Some(tp);
                break;
            }
            alpha *= set.backtrack;
        }
        {
            tracing::trace!(
                "{stage:?} it {it} qp {} its {:.2} ms f {:.6e} j1 {:.3e} viol {:.2e} stat {:.2e}/{:.2e} step {:.2e} alpha {alpha:.3e} mu {:.1e} rho {:.1e} rho_r {:.1e} dir {:.2e}",
                st.qp.last_iterations(),
                tq * 1e3,
                cur.f,
                cur.j1,
                cur.viol,
                stat,
                gscale,
                step,
                st.regularization,
                st.penalty,
                st.risk_penalty,
                dir
            );
        }
        match accepted {
            Some(tp) => {
                std::mem::swap(&mut st.w, &mut trial);
                if trial_linearized {
                    std::mem::swap(&mut st.lin, &mut st.lin_trial);
                    st.lin_w.clone_from(&st.w);
                    st.lin_epoch = st.epoch;
                }
                consider(&mut best, &st.w, &tp);
                rep.j1 = tp.j1;
                rep.j2 = tp.j2;
                rep.violation = tp.viol;
                st.regularization = if alpha == 1.0 {
                    (st.regularization / 10.0).max(set.regularization_min)
                } else {
                    (st.regularization * 2.0).min(set.regularization_max)
                };
                // warm solves: a full step whose predicted decrease was small against
                // eps (OCP1) or J2 (OCP2) to a feasible point ends the level there
                if alpha == 1.0
                    && !loose
                    && tp.viol <= set.tol_feas
                    && tp.excess <= 0.0
                    && warm_threshold(tp.j1, tp.j2).is_some_and(|t| pred <= t)
                {
                    rep.status = SolveStatus::Converged;
                    rep.warm_stop = true;
                    finished = true;
                    break;
                }
            }
            None => {
                st.regularization *= 10.0;
                if st.regularization > set.regularization_max {
                    rep.status = SolveStatus::NumericalFailure;
                    break;
                }
            }
        }
    }
    if !finished && let Some((feas, _, w, j1, j2, viol)) = best {
        // return the best iterate (feasible first) instead of the last one
        let last_feasible = rep.violation <= set.tol_feas;
        let last_f = if stage == Stage::Risk { rep.j1 } else { rep.j2 };
        let best_f = if stage == Stage::Risk { j1 } else { j2 };
        if (feas && !last_feasible)
            || (feas == last_feasible && best_f < last_f)
            || !rep.j1.is_finite()
        {
            st.w = w;
            rep.j1 = j1;
            rep.j2 = j2;
            rep.violation = viol;
        }
    }
    rep
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A linearisation the SQP reuses (the accepted full step's, or OCP1's handed to
    /// OCP2) equals a fresh one at the same point, bit for bit.
    #[test]
    fn reused_linearisations_equal_fresh_ones() {
        use crate::sqp::{SqpSettings, TwoLevelSolver};
        let p = OcpProblem::from_scenario(&crate::sqp::tests::case(1)).unwrap();
        let map = crate::sqp::tests::bump_field(17.0);
        let mut solver = TwoLevelSolver::new(&p, SqpSettings::default()).unwrap();
        let cold = solver.solve(&map, p.x0);
        assert!(cold.result.status[0].is_usable());
        solver.shift(0.1);
        let warm = solver.solve_warm(&map, cold.steering.states[2]);
        assert!(warm.result.warm);
        let mut reuses = 0;
        let mut checked = 0;
        for stage in [Stage::Risk, Stage::Steering] {
            let st = solver.state(stage);
            reuses += st.lin_reuses;
            if st.lin_epoch != st.epoch || st.lin_w.is_empty() {
                continue;
            }
            let mut fresh = Linearization::default();
            p.linearize(&st.lin_w, &map, &mut fresh);
            let l = &st.lin;
            assert_eq!(l.defects, fresh.defects, "{stage:?}");
            assert_eq!(l.sens, fresh.sens, "{stage:?}");
            assert_eq!(l.r, fresh.r, "{stage:?}");
            assert_eq!(l.jr, fresh.jr, "{stage:?}");
            assert_eq!((l.j1, l.j2), (fresh.j1, fresh.j2), "{stage:?}");
            // the iterates are simulations: no defects at all
            assert!(l.defects.iter().all(|&d| d == 0.0), "{stage:?}");
            checked += 1;
        }
        assert!(
            checked > 0 && reuses > 0,
            "checked {checked} reuses {reuses}"
        );
    }

    #[test]
    fn compress_preserves_the_gauss_newton_model() {
        let mut j = vec![[0.0; NXU]; 20];
        let mut r = vec![0.0; 20];
        for (i, row) in j.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = ((i * 7 + c) as f64 * 0.37).sin() * if c == 3 { 0.0 } else { 1.0 };
            }
            r[i] = (i as f64 * 0.91).cos();
        }
        let (j0, r0) = (j.clone(), r.clone());
        let (rk, qtr, perp) = compress(&mut j, &mut r, NXU, &mut Vec::new());
        let d = [0.3, -1.0, 0.5, 2.0, 0.1, -0.7, 0.2];
        let full: f64 = (0..20)
            .map(|i| (r0[i] + (0..NXU).map(|c| j0[i][c] * d[c]).sum::<f64>()).powi(2))
            .sum();
        let comp: f64 = (0..NXU)
            .map(|i| (qtr[i] + (0..NXU).map(|c| rk[i][c] * d[c]).sum::<f64>()).powi(2))
            .sum::<f64>()
            + perp;
        assert!((full - comp).abs() < 1e-10 * full, "{full} vs {comp}");
        // fewer rows than columns (the final node block)
        let mut j = j0[..4].to_vec();
        let mut r = r0[..4].to_vec();
        let (rk, qtr, perp) = compress(&mut j, &mut r, NX, &mut Vec::new());
        let full: f64 = (0..4)
            .map(|i| (r0[i] + (0..NX).map(|c| j0[i][c] * d[c]).sum::<f64>()).powi(2))
            .sum();
        let comp: f64 = (0..NX)
            .map(|i| (qtr[i] + (0..NX).map(|c| rk[i][c] * d[c]).sum::<f64>()).powi(2))
            .sum::<f64>()
            + perp;
        assert!((full - comp).abs() < 1e-10 * full, "{full} vs {comp}");
    }
}
