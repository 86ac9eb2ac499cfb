//! The clarabel backend: the subproblem as a conic QP `min 1/2 dw'P dw + q'dw s.t.
//! b - A dw in K` with a fixed pattern (rows in [`Layout`] order: zero cone for the
//! equalities, nonnegative cone for the boxes, OCP2's second-order cone
//! `(t, Q_k' r_k + R_k dw_k)` last).

use clarabel::solver::SupportedConeT;

use super::{
    Layout, Linearised, StepModel, Subproblem, SubproblemStatus, gauss_newton_block,
    gauss_newton_hessian,
};
use crate::model::{NX, NXU};
use crate::ocp::{OcpProblem, Stage};
use crate::sqp::SqpSettings;
use crate::sqp::qp::{Pattern, Qp, QpTolerances};

/// The clarabel subproblem of one level: the QP object, its P pattern (for `P dw`)
/// and scratch.
#[derive(Debug)]
pub(super) struct ClarabelSubproblem {
    layout: Layout,
    qp: Qp,
    p_rows: Vec<usize>,
    p_cols: Vec<usize>,
    pdw: Vec<f64>,
}

impl ClarabelSubproblem {
    /// Builds the patterns and the (not yet factored) clarabel problem.
    pub fn new(layout: Layout, settings: &SqpSettings) -> Self {
        let (n, nw) = (layout.n, layout.nw);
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
        for (i, &(var, _, _)) in layout.boxes.iter().enumerate() {
            ar.push(layout.neq + i);
            ac.push(var);
        }
        let soc_row = layout.soc_row;
        let mut cones = vec![
            SupportedConeT::ZeroConeT(layout.neq),
            SupportedConeT::NonnegativeConeT(layout.boxes.len()),
        ];
        let mut m = soc_row;
        let (mut pr, mut pc) = (Vec::new(), Vec::new());
        match layout.stage {
            Stage::Risk => {
                for k in 0..=n {
                    let base = OcpProblem::xi(k);
                    for a in 0..layout.width(k) {
                        for b in a..layout.width(k) {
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
                // the lateral term's (x_k, y_k) entries, after the diagonal
                if layout.lateral {
                    for k in 1..=n {
                        pr.push(OcpProblem::xi(k));
                        pc.push(OcpProblem::xi(k) + 1);
                    }
                }
                // the cone holds R_k dw_k + d_k per block (see `budget`)
                let mut row = soc_row + 1;
                for k in 0..=n {
                    let width = layout.width(k);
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
        let mut s = ClarabelSubproblem {
            layout,
            qp,
            p_rows: pr,
            p_cols: pc,
            pdw: vec![0.0; nw],
        };
        s.fill_constant_a();
        s
    }

    /// The entries of A that no linearisation changes: `x_0`'s identity, the box signs.
    fn fill_constant_a(&mut self) {
        let a = &mut self.qp.a;
        for v in a.iter_mut().take(NX) {
            *v = 1.0;
        }
        let box0 = NX + self.layout.n * NX * (NXU + 1);
        for (i, &(_, sign, _)) in self.layout.boxes.iter().enumerate() {
            a[box0 + i] = sign;
        }
    }

    /// A's continuity blocks and b's initial state, defects and box rows.
    fn fill_constraints(&mut self, at: &Linearised<'_>) {
        let (qp, l) = (&mut self.qp, &self.layout);
        let mut t = NX;
        for sk in &at.lin.sens[..l.n] {
            for row in sk.iter() {
                for &v in row.iter() {
                    qp.a[t] = -v;
                    t += 1;
                }
                qp.a[t] = 1.0;
                t += 1;
            }
        }
        for i in 0..NX {
            qp.b[i] = at.x0[i] - at.w[i];
        }
        qp.b[NX..NX * (l.n + 1)].copy_from_slice(&at.lin.defects);
        for (i, bx) in l.boxes.iter().enumerate() {
            qp.b[l.neq + i] = Layout::box_rhs(bx, at.w);
        }
    }

    /// OCP1's `P = 2 (J'J + mu I)` (upper triangles in pattern order) and `q = 2 J'r`.
    fn fill_risk_objective(&mut self, at: &Linearised<'_>) {
        let (qp, l) = (&mut self.qp, &self.layout);
        let mut pt = 0;
        for k in 0..=l.n {
            let width = l.width(k);
            let base = OcpProblem::xi(k);
            let (jtj, jtr) = gauss_newton_block(l, at, k);
            for (a, row) in jtj.iter().enumerate().take(width) {
                for (b, &v) in row.iter().enumerate().take(width).skip(a) {
                    qp.p[pt] = gauss_newton_hessian(v, a, b, at.regularization);
                    pt += 1;
                }
                qp.q[base + a] += jtr[a];
            }
        }
    }

    /// OCP2's P and q of `J2 + mu ||dw||^2` ([`OcpProblem::j2_diagonal`] and the
    /// lateral blocks [`OcpProblem::j2_lateral`]), and the cone rows.
    fn fill_steering(&mut self, at: &Linearised<'_>) {
        let (qp, l) = (&mut self.qp, &self.layout);
        let mu = at.regularization;
        for i in 0..l.nw {
            qp.p[i] = 2.0 * mu;
        }
        // P's pattern is the diagonal in variable order, then (x_k, y_k) for k = 1..N
        // with a reference line (see `new`)
        for (i, hd, g) in at.problem.j2_diagonal(at.w) {
            qp.p[i] += hd;
            qp.q[i] = g;
        }
        if l.lateral {
            qp.p[l.nw..l.nw + l.n].iter_mut().for_each(|v| *v = 0.0);
        }
        for t in at.problem.j2_lateral(at.w) {
            let (x, y) = (OcpProblem::xi(t.node), OcpProblem::xi(t.node) + 1);
            qp.p[x] += t.hess[0][0];
            qp.p[y] += t.hess[1][1];
            qp.q[x] += t.grad[0];
            qp.q[y] += t.grad[1];
            // a problem given its line after this solver was built has no slot: the
            // diagonal alone then (a weaker model, never a wrong index)
            if l.lateral {
                qp.p[l.nw + t.node - 1] += t.hess[0][1];
            }
        }
        let mut a_t = NX + l.n * NX * (NXU + 1) + l.boxes.len();
        let mut row = l.soc_row + 1;
        let top = super::budget::budget_blocks(l, at, |_, width, rk, qtr| {
            for i in 0..width {
                qp.b[row + i] = qtr[i];
                for &v in &rk[i][i..width] {
                    qp.a[a_t] = -v;
                    a_t += 1;
                }
            }
            row += width;
        });
        qp.b[l.soc_row] = top;
    }
}

impl Subproblem for ClarabelSubproblem {
    fn layout(&self) -> &Layout {
        &self.layout
    }

    fn fill(&mut self, at: &Linearised<'_>) {
        self.fill_constraints(at);
        self.qp.q.iter_mut().for_each(|v| *v = 0.0);
        match self.layout.stage {
            Stage::Risk => self.fill_risk_objective(at),
            Stage::Steering => self.fill_steering(at),
        }
    }

    fn tolerance(&self) -> f64 {
        self.qp.tolerance()
    }

    fn set_tolerance(&mut self, tol: f64) {
        self.qp.set_tolerance(tol);
    }

    fn solve(&mut self) -> SubproblemStatus {
        self.qp.solve()
    }

    fn last_iterations(&self) -> u32 {
        self.qp.last_iterations
    }

    fn step(&self) -> &[f64] {
        &self.qp.x
    }

    fn multipliers(&self, z: &mut Vec<f64>) {
        z.clone_from(&self.qp.z);
    }

    fn model(&mut self) -> StepModel {
        let dw = &self.qp.x;
        self.qp
            .p_times(&self.p_rows, &self.p_cols, dw, &mut self.pdw);
        StepModel::of(self.qp.q.iter().copied(), dw, &self.pdw)
    }

    fn rebuilds(&self) -> usize {
        self.qp.rebuilds
    }

    #[cfg(test)]
    fn describe(&self) -> String {
        format!(
            "n {} m {} nnz(P) {} nnz(A) {} {}",
            self.qp.q.len(),
            self.qp.b.len(),
            self.qp.p.len(),
            self.qp.a.len(),
            self.qp.linsolver()
        )
    }
}

#[cfg(test)]
impl ClarabelSubproblem {
    /// The filled clarabel arrays converted to the Riccati stage form (how the Riccati
    /// solver was once fed), for comparing the backends' data bit by bit.
    pub(super) fn stage_form(&self) -> crate::sqp::riccati::StageQp {
        let (l, qp) = (&self.layout, &self.qp);
        let bounds: Vec<(usize, f64)> = l.boxes.iter().map(|&(v, sg, _)| (v, sg)).collect();
        let mut d = crate::sqp::riccati::StageQp::new(l.n, &bounds, l.stage == Stage::Steering);
        for k in 0..=l.n {
            let o = OcpProblem::xi(k);
            d.grad[k][..l.width(k)].copy_from_slice(&qp.q[o..o + l.width(k)]);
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
        for k in 0..l.n {
            for r in 0..NX {
                for c in 0..NXU {
                    d.dynamics[k][r][c] = -qp.a[t];
                    t += 1;
                }
                t += 1;
                d.offset[k][r] = qp.b[NX + NX * k + r];
            }
        }
        for i in 0..l.boxes.len() {
            d.bound_rhs[i] = qp.b[l.neq + i];
        }
        if l.stage == Stage::Steering {
            let mut at = t + l.boxes.len();
            let mut row = l.soc_row + 1;
            for k in 0..=l.n {
                for i in 0..l.width(k) {
                    d.quad_d[k][i] = qp.b[row + i];
                    for c in i..l.width(k) {
                        d.quad_r[k][i][c] = -qp.a[at];
                        at += 1;
                    }
                }
                row += l.width(k);
            }
            d.quad_t2 = qp.b[l.soc_row].powi(2);
        }
        d
    }

    /// Sets the step (as if a solve had returned it).
    pub(super) fn set_step(&mut self, dw: &[f64]) {
        self.qp.x.copy_from_slice(dw);
    }
}
