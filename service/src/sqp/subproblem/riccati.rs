//! The Riccati backend: the subproblem in the stage form of
//! [`crate::sqp::riccati::StageQp`], filled from the linearisation block by block, and
//! the warm starts across subproblems.

use super::{
    Layout, Linearised, StepModel, Subproblem, SubproblemStatus, gauss_newton_block,
    gauss_newton_hessian,
};
use crate::model::{NX, NXU};
use crate::ocp::{OcpProblem, Stage};
use crate::sqp::SqpSettings;
use crate::sqp::riccati::{IpmSettings, RiccatiQp, SHIFTED_MAX_ITER, StageQp, Start, WarmState};

/// The Riccati subproblem of one level: stage data, the interior-point workspace and
/// how the next solve starts.
#[derive(Debug)]
pub(super) struct RiccatiSubproblem {
    layout: Layout,
    data: StageQp,
    ipm: RiccatiQp,
    /// How the next solve starts (cold after a new SQP start point, else from the
    /// previous subproblem's multipliers and slacks if `qp_warm_start`).
    next_start: Start,
    warm_start: bool,
    /// Warm-start pushes: within an SQP start point, and for the first subproblem after
    /// a shift (`SqpSettings::qp_warm_push`, `qp_warm_push_shift`).
    push: f64,
    push_shift: f64,
    /// `SqpSettings::qp_warm_after_shift`.
    warm_after_shift: bool,
    next_push: f64,
    pdw: Vec<f64>,
    /// OCP2: the last usable solve's budget multiplier (the weight of the budget's
    /// curvature in the next Hessian); 0 after a cold start.
    curv_lam: f64,
    /// Whether the filled Hessian has off-diagonal entries (OCP2 with curvature or the
    /// lateral term).
    dense: bool,
}

impl RiccatiSubproblem {
    pub fn new(layout: Layout, settings: &SqpSettings) -> Self {
        let bounds: Vec<(usize, f64)> = layout.boxes.iter().map(|&(v, sg, _)| (v, sg)).collect();
        let data = StageQp::new(layout.n, &bounds, layout.stage == Stage::Steering);
        let ipm = RiccatiQp::new(
            &data,
            IpmSettings {
                tol: settings.qp_tol,
                max_iter: settings.qp_max_iter,
                warm_push: settings.qp_warm_push,
                // off: see `riccati::WARM_RESTART_BELOW` for what it did
                restart_below: 0.0,
                shifted_max_iter: SHIFTED_MAX_ITER,
                shifted_warm: settings.qp_shifted_warm,
                stall_test: true,
            },
        );
        RiccatiSubproblem {
            pdw: vec![0.0; layout.nw],
            layout,
            data,
            ipm,
            next_start: Start::Cold,
            warm_start: settings.qp_warm_start,
            push: settings.qp_warm_push,
            push_shift: settings.qp_warm_push_shift,
            warm_after_shift: settings.qp_warm_after_shift,
            next_push: settings.qp_warm_push,
            curv_lam: 0.0,
            dense: false,
        }
    }

    /// Dynamics, offsets (the defects), the initial state and the box right-hand sides.
    fn fill_constraints(&mut self, at: &Linearised<'_>) {
        let (d, l) = (&mut self.data, &self.layout);
        for i in 0..NX {
            d.x_init[i] = at.x0[i] - at.w[i];
        }
        for k in 0..l.n {
            d.dynamics[k] = at.lin.sens[k];
            d.offset[k].copy_from_slice(&at.lin.defects[NX * k..NX * (k + 1)]);
        }
        for (rhs, bx) in d.bound_rhs.iter_mut().zip(&l.boxes) {
            *rhs = Layout::box_rhs(bx, at.w);
        }
    }

    /// OCP1's `H_k = 2 (J_k'J_k + mu I)` and `g_k = 2 J_k'r_k`.
    fn fill_risk_objective(&mut self, at: &Linearised<'_>) {
        let (d, l) = (&mut self.data, &self.layout);
        for k in 0..=l.n {
            let width = l.width(k);
            let (jtj, jtr) = gauss_newton_block(l, at, k);
            let h = &mut d.hess[k];
            for a in 0..width {
                for b in a..width {
                    let v = gauss_newton_hessian(jtj[a][b], a, b, at.regularization);
                    h[a][b] = v;
                    h[b][a] = v;
                }
                d.grad[k][a] += jtr[a];
            }
        }
    }

    /// OCP2's `H_k`, `g_k` of `J2 + mu ||dw||^2` ([`OcpProblem::j2_diagonal`], and the
    /// lateral blocks [`OcpProblem::j2_lateral`]), and the budget blocks.
    fn fill_steering(&mut self, at: &Linearised<'_>) {
        let (d, l) = (&mut self.data, &self.layout);
        for k in 0..=l.n {
            for a in 0..l.width(k) {
                d.hess[k][a][a] = 2.0 * at.regularization;
            }
        }
        // J2 is separable: its terms land on the stage (node / interval) of their index
        for (i, hd, g) in at.problem.j2_diagonal(at.w) {
            let (k, a) = (i / NXU, i % NXU);
            d.hess[k][a][a] += hd;
            d.grad[k][a] = g;
        }
        // the lateral term's 2x2 blocks on (x_k, y_k) (no diagonal term is on x or y)
        self.dense = false;
        for t in at.problem.j2_lateral(at.w) {
            let (h, g) = (&mut d.hess[t.node], &mut d.grad[t.node]);
            for (a, (row, trow)) in h.iter_mut().zip(&t.hess).enumerate() {
                row[0] += trow[0];
                row[1] += trow[1];
                g[a] += t.grad[a];
            }
            self.dense = true;
        }
        // the budget's second-order terms times its multiplier (the Lagrangian's
        // Hessian; the cone brings the Gauss-Newton part itself)
        if let Some(curv) = at.curvature
            && self.curv_lam > 0.0
        {
            self.dense = true;
            for (k, c) in curv.iter().enumerate().take(l.n + 1) {
                let width = l.width(k);
                for (row, crow) in d.hess[k].iter_mut().zip(c).take(width) {
                    for (h, cv) in row.iter_mut().zip(crow).take(width) {
                        *h += self.curv_lam * cv;
                    }
                }
            }
        }
        let top = super::budget::budget_blocks(l, at, |k, width, rk, qtr| {
            d.quad_r[k] = [[0.0; NXU]; NXU];
            d.quad_d[k] = [0.0; NXU];
            for i in 0..width {
                d.quad_d[k][i] = qtr[i];
                d.quad_r[k][i][i..width].copy_from_slice(&rk[i][i..width]);
            }
        });
        d.quad_t2 = top.powi(2);
    }

    /// `P dw` summed as the clarabel backend sums its pattern (upper triangle, block
    /// by block; OCP2's diagonal entry by entry).
    fn hess_times_step(&mut self) {
        let (d, l, dw, out) = (&self.data, &self.layout, &self.ipm.z, &mut self.pdw);
        out.iter_mut().for_each(|v| *v = 0.0);
        for k in 0..=l.n {
            let base = OcpProblem::xi(k);
            let h = &d.hess[k];
            for a in 0..l.width(k) {
                if l.stage == Stage::Steering && !self.dense {
                    out[base + a] += h[a][a] * dw[base + a];
                    continue;
                }
                for b in a..l.width(k) {
                    out[base + a] += h[a][b] * dw[base + b];
                    if a != b {
                        out[base + b] += h[a][b] * dw[base + a];
                    }
                }
            }
        }
    }
}

impl RiccatiSubproblem {
    /// Moves the workspace's equality and box multipliers by `whole + frac` intervals:
    /// stage `k` takes the old `k + whole` and `k + whole + 1` interpolated by `frac`
    /// (the tail repeats the last stage).
    fn shift_multipliers(&mut self, whole: usize, frac: f64) {
        let n = self.layout.n;
        // block `k` of `v` (`count` blocks of `w`) takes the old blocks `k + whole` and
        // `k + whole + 1` (ascending: both are read before they are overwritten)
        let shift = |v: &mut [f64], w: usize, count: usize| {
            for k in 0..count {
                let a = (k + whole).min(count - 1);
                let b = (k + whole + 1).min(count - 1);
                for i in 0..w {
                    let va = v[w * a + i];
                    v[w * k + i] = if frac == 0.0 {
                        va
                    } else {
                        (1.0 - frac) * va + frac * v[w * b + i]
                    };
                }
            }
        };
        shift(&mut self.ipm.pi, NX, n + 1);
        // box rows: 4 per interval (controls), then 5 per node k = 1..N (see `box_rows`)
        let (controls, states) = self.ipm.lam.split_at_mut(4 * n);
        shift(controls, 4, n);
        shift(states, 5, n);
    }
}

impl Subproblem for RiccatiSubproblem {
    fn layout(&self) -> &Layout {
        &self.layout
    }

    fn fill(&mut self, at: &Linearised<'_>) {
        self.fill_constraints(at);
        for k in 0..=self.layout.n {
            self.data.hess[k] = [[0.0; NXU]; NXU];
            self.data.grad[k] = [0.0; NXU];
        }
        match self.layout.stage {
            Stage::Risk => self.fill_risk_objective(at),
            Stage::Steering => self.fill_steering(at),
        }
    }

    fn tolerance(&self) -> f64 {
        self.ipm.settings.tol
    }

    fn set_tolerance(&mut self, tol: f64) {
        if tol.is_finite() && tol > 0.0 {
            self.ipm.settings.tol = tol;
        }
    }

    fn solve(&mut self) -> SubproblemStatus {
        let start = if self.warm_start {
            self.next_start
        } else {
            Start::Cold
        };
        self.ipm.settings.warm_push = self.next_push;
        self.next_push = self.push;
        let st = self.ipm.solve(&self.data, start);
        let usable = st == SubproblemStatus::Solved && self.ipm.z.iter().all(|v| v.is_finite());
        self.next_start = if usable { Start::Dual } else { Start::Cold };
        if self.layout.stage == Stage::Steering {
            let lg = self.ipm.lg;
            self.curv_lam = if usable && lg.is_finite() && lg > 0.0 {
                lg
            } else {
                0.0
            };
        }
        match st {
            SubproblemStatus::Solved if !usable => SubproblemStatus::Failed,
            st => st,
        }
    }

    fn last_iterations(&self) -> u32 {
        self.ipm.iterations
    }

    fn step(&self) -> &[f64] {
        &self.ipm.z
    }

    /// Equality duals = costates, box duals, and the cone dual `(2 lam_g t, -2 lam_g (d
    /// + R dz))` of the squared constraint's multiplier `lam_g`.
    fn multipliers(&self, z: &mut Vec<f64>) {
        let (l, ipm, d) = (&self.layout, &self.ipm, &self.data);
        let nbox = l.boxes.len();
        let m = match l.stage {
            Stage::Risk => l.soc_row,
            Stage::Steering => l.soc_row + 1 + l.nw,
        };
        z.resize(m, 0.0);
        z[..l.neq].copy_from_slice(&ipm.pi);
        z[l.neq..l.neq + nbox].copy_from_slice(&ipm.lam);
        if l.stage == Stage::Risk {
            return;
        }
        let lg = ipm.lg;
        z[l.soc_row] = 2.0 * lg * d.quad_t2.sqrt();
        let mut row = l.soc_row + 1;
        for k in 0..=l.n {
            let width = l.width(k);
            let o = OcpProblem::xi(k);
            for i in 0..width {
                let y = d.quad_d[k][i]
                    + (i..width)
                        .map(|c| d.quad_r[k][i][c] * ipm.z[o + c])
                        .sum::<f64>();
                z[row + i] = -2.0 * lg * y;
            }
            row += width;
        }
    }

    fn model(&mut self) -> StepModel {
        self.hess_times_step();
        let (d, l) = (&self.data, &self.layout);
        let q = (0..=l.n).flat_map(|k| d.grad[k][..l.width(k)].iter().copied());
        StepModel::of(q, &self.ipm.z, &self.pdw)
    }

    fn cold_next(&mut self) {
        self.next_start = Start::Cold;
        self.curv_lam = 0.0;
    }

    fn curvature_weight(&self) -> f64 {
        self.curv_lam
    }

    fn shifted_next(&mut self) {
        self.next_start = Start::Shifted;
    }

    /// Interval / node `k` takes the old `k + stages`, the tail repeats the last one.
    /// The next subproblem then starts from them (its slacks come from the new iterate)
    /// if `qp_warm_after_shift`, else from [`Start::Shifted`]; a shift by the whole
    /// horizon or more starts cold.
    fn shift_warm(&mut self, stages: usize) {
        let n = self.layout.n;
        if stages == 0 {
            return;
        }
        if stages >= n {
            self.next_start = Start::Cold;
            return;
        }
        self.shift_multipliers(stages, 0.0);
        if !self.warm_after_shift {
            self.next_start = Start::Shifted;
            return;
        }
        self.next_push = self.push_shift;
    }

    /// As `shift_warm` for a fraction of an interval (the multipliers interpolated);
    /// the next subproblem starts from [`Start::Shifted`].
    fn shift_fraction(&mut self, stages: f64) {
        self.next_start = Start::Shifted;
        if stages.is_finite() && stages > 0.0 && stages < self.layout.n as f64 {
            let whole = stages.floor();
            self.shift_multipliers(whole as usize, stages - whole);
        }
    }

    fn warm_state(&self) -> (WarmState, Start) {
        (self.ipm.warm_state(), self.next_start)
    }

    fn set_warm_state(&mut self, w: &(WarmState, Start)) {
        self.ipm.set_warm_state(&w.0);
        self.next_start = w.1;
    }

    fn refinements(&self) -> u64 {
        self.ipm.refinements
    }

    #[cfg(test)]
    fn stage_qp(&self) -> Option<&StageQp> {
        Some(&self.data)
    }
}

#[cfg(test)]
impl RiccatiSubproblem {
    /// Sets the step (as if a solve had returned it).
    pub(super) fn set_step(&mut self, dw: &[f64]) {
        self.ipm.z.copy_from_slice(dw);
    }
    /// The workspace's equality and box multipliers and the next start.
    pub(super) fn warm_multipliers(&mut self) -> (&mut Vec<f64>, &mut Vec<f64>, Start) {
        (&mut self.ipm.pi, &mut self.ipm.lam, self.next_start)
    }
}
