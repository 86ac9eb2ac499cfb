//! The clarabel subproblems: a fixed sparsity pattern per problem shape and a solver
//! object that is built once and then updated (`update_P/A/q/b`).
//!
//! The matrices are described by a fixed list of (row, column) triplets; each
//! iteration writes the values in that same order (explicit zeros allowed), and the
//! pattern scatters them into the CSC value array. Presolve and zero dropping are off,
//! so clarabel always accepts the updates; if it ever refuses, the solver object is
//! rebuilt and `rebuilds` counts it.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};

use super::subproblem::status::SubproblemStatus;

/// A CSC pattern built from a fixed triplet order.
#[derive(Debug, Clone)]
pub(crate) struct Pattern {
    m: usize,
    n: usize,
    colptr: Vec<usize>,
    rowval: Vec<usize>,
    /// Triplet index -> position in the CSC value array.
    slot: Vec<usize>,
}

impl Pattern {
    /// Builds the pattern of an `m x n` matrix from triplets (must be unique).
    pub fn new(m: usize, n: usize, rows: &[usize], cols: &[usize]) -> Self {
        let nnz = rows.len();
        let mut order: Vec<usize> = (0..nnz).collect();
        order.sort_by_key(|&t| (cols[t], rows[t]));
        let mut colptr = vec![0usize; n + 1];
        let mut rowval = Vec::with_capacity(nnz);
        let mut slot = vec![0usize; nnz];
        for (pos, &t) in order.iter().enumerate() {
            colptr[cols[t] + 1] += 1;
            rowval.push(rows[t]);
            slot[t] = pos;
        }
        for j in 0..n {
            colptr[j + 1] += colptr[j];
        }
        Pattern {
            m,
            n,
            colptr,
            rowval,
            slot,
        }
    }

    /// Scatters triplet-ordered values into CSC order.
    pub fn scatter(&self, vals: &[f64], nz: &mut Vec<f64>) {
        nz.resize(self.slot.len(), 0.0);
        for (t, &s) in self.slot.iter().enumerate() {
            nz[s] = vals[t];
        }
    }

    /// The CSC matrix with the given (CSC-ordered) values.
    pub fn matrix(&self, nz: &[f64]) -> CscMatrix<f64> {
        CscMatrix::new(
            self.m,
            self.n,
            self.colptr.clone(),
            self.rowval.clone(),
            nz.to_vec(),
        )
    }
}

/// Tolerances and limits of the clarabel subproblems.
#[derive(Debug, Clone, Copy)]
pub(crate) struct QpTolerances {
    pub tol: f64,
    pub max_iter: u32,
}

/// A conic QP `min 1/2 z'Pz + q'z  s.t.  b - Az in K` with a fixed pattern.
pub(crate) struct Qp {
    p_pat: Pattern,
    a_pat: Pattern,
    cones: Vec<SupportedConeT<f64>>,
    settings: DefaultSettings<f64>,
    solver: Option<DefaultSolver<f64>>,
    /// P values (upper triangle) in triplet order.
    pub p: Vec<f64>,
    /// A values in triplet order.
    pub a: Vec<f64>,
    /// Linear cost.
    pub q: Vec<f64>,
    /// Right-hand side.
    pub b: Vec<f64>,
    p_nz: Vec<f64>,
    a_nz: Vec<f64>,
    /// Primal solution.
    pub x: Vec<f64>,
    /// Dual solution.
    pub z: Vec<f64>,
    /// Times the solver object was (re)built.
    pub builds: usize,
    /// clarabel iterations of the last solve.
    pub last_iterations: u32,
    /// Times an update was refused and the solver rebuilt.
    pub rebuilds: usize,
}

// clarabel's solver holds only owned data and `Send + Sync` callbacks.
const _: () = {
    const fn assert_send<T: Send>() {}
    assert_send::<DefaultSolver<f64>>();
};

impl std::fmt::Debug for Qp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Qp")
            .field("n", &self.q.len())
            .field("m", &self.b.len())
            .field("builds", &self.builds)
            .field("rebuilds", &self.rebuilds)
            .finish()
    }
}

impl Qp {
    /// A QP with the given patterns (P upper triangular) and cones.
    pub fn new(
        p_pat: Pattern,
        a_pat: Pattern,
        cones: Vec<SupportedConeT<f64>>,
        tol: QpTolerances,
    ) -> Self {
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .presolve_enable(false)
            .input_sparse_dropzeros(false)
            .tol_gap_abs(tol.tol)
            .tol_gap_rel(tol.tol)
            .tol_feas(tol.tol)
            .tol_ktratio(tol.tol * 10.0)
            .max_iter(tol.max_iter)
            .equilibrate_enable(false)
            // refinement stays on (DESIGN.md 6); its default 1e-13 target made it run its
            // full 10 steps on every solve here, about half of clarabel's time
            .iterative_refinement_reltol(1e-10)
            .iterative_refinement_abstol(1e-10)
            .build()
            .unwrap_or_default();
        let n = a_pat.n;
        let m = a_pat.m;
        Qp {
            p: vec![0.0; p_pat.slot.len()],
            a: vec![0.0; a_pat.slot.len()],
            p_pat,
            a_pat,
            cones,
            settings,
            solver: None,
            q: vec![0.0; n],
            b: vec![0.0; m],
            p_nz: Vec::new(),
            a_nz: Vec::new(),
            x: vec![0.0; n],
            z: vec![0.0; m],
            builds: 0,
            last_iterations: 0,
            rebuilds: 0,
        }
    }

    fn build(&mut self) -> bool {
        let p = self.p_pat.matrix(&self.p_nz);
        let a = self.a_pat.matrix(&self.a_nz);
        match DefaultSolver::new(&p, &self.q, &a, &self.b, &self.cones, self.settings.clone()) {
            Ok(s) => {
                self.solver = Some(s);
                self.builds += 1;
                true
            }
            Err(_) => {
                self.solver = None;
                false
            }
        }
    }

    /// The current clarabel tolerance (gap and feasibility).
    pub fn tolerance(&self) -> f64 {
        self.settings.tol_feas
    }

    /// Sets clarabel's gap/feasibility tolerance for the next solves (kept in the solver
    /// object: no rebuild, no new symbolic factorisation).
    pub fn set_tolerance(&mut self, tol: f64) {
        if tol == self.settings.tol_feas || !(tol.is_finite() && tol > 0.0) {
            return;
        }
        let mut s = self.settings.clone();
        s.tol_gap_abs = tol;
        s.tol_gap_rel = tol;
        s.tol_feas = tol;
        s.tol_ktratio = tol * 10.0;
        if let Some(solver) = self.solver.as_mut()
            && solver.update_settings(s.clone()).is_err()
        {
            return;
        }
        self.settings = s;
    }

    /// Solves with the current `p, a, q, b`; the solution lands in `x`, `z`.
    pub fn solve(&mut self) -> SubproblemStatus {
        self.p_pat.scatter(&self.p, &mut self.p_nz);
        self.a_pat.scatter(&self.a, &mut self.a_nz);
        let updated = match self.solver.as_mut() {
            Some(s) => s
                .update_P(&self.p_nz)
                .and_then(|_| s.update_A(&self.a_nz))
                .and_then(|_| s.update_q(&self.q))
                .and_then(|_| s.update_b(&self.b))
                .is_ok(),
            None => false,
        };
        if !updated {
            if self.solver.is_some() {
                self.rebuilds += 1;
            }
            if !self.build() {
                return SubproblemStatus::Failed;
            }
        }
        let Some(s) = self.solver.as_mut() else {
            return SubproblemStatus::Failed;
        };
        s.solve();
        let sol = &s.solution;
        self.last_iterations = sol.iterations;
        match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                if sol.x.iter().chain(sol.z.iter()).any(|v| !v.is_finite()) {
                    return SubproblemStatus::Failed;
                }
                self.x.copy_from_slice(&sol.x);
                self.z.copy_from_slice(&sol.z);
                SubproblemStatus::Solved
            }
            SolverStatus::PrimalInfeasible
            | SolverStatus::AlmostPrimalInfeasible
            | SolverStatus::DualInfeasible
            | SolverStatus::AlmostDualInfeasible => SubproblemStatus::Infeasible,
            _ => SubproblemStatus::Failed,
        }
    }

    /// clarabel's linear-solver info (nnz of KKT and L), for diagnostics.
    #[cfg(test)]
    pub fn linsolver(&self) -> String {
        self.solver
            .as_ref()
            .map(|s| format!("{:?}", s.info.linsolver))
            .unwrap_or_default()
    }

    /// `P z` for the symmetric P stored as its upper triangle (triplet order given).
    pub fn p_times(&self, rows: &[usize], cols: &[usize], z: &[f64], out: &mut [f64]) {
        out.iter_mut().for_each(|v| *v = 0.0);
        for t in 0..self.p.len() {
            let (i, j, v) = (rows[t], cols[t], self.p[t]);
            out[i] += v * z[j];
            if i != j {
                out[j] += v * z[i];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_qp_solves_and_updates_in_place() {
        // min 1/2 (z0^2 + z1^2) - z0  s.t. z0 + z1 = 1, z1 >= 0.2
        let p_rows = [0, 1];
        let p_cols = [0, 1];
        let a_rows = [0, 0, 1];
        let a_cols = [0, 1, 1];
        let mut qp = Qp::new(
            Pattern::new(2, 2, &p_rows, &p_cols),
            Pattern::new(2, 2, &a_rows, &a_cols),
            vec![
                SupportedConeT::ZeroConeT(1),
                SupportedConeT::NonnegativeConeT(1),
            ],
            QpTolerances {
                tol: 1e-8,
                max_iter: 100,
            },
        );
        qp.p = vec![1.0, 1.0];
        qp.a = vec![1.0, 1.0, -1.0];
        qp.q = vec![-1.0, 0.0];
        qp.b = vec![1.0, -0.2];
        assert_eq!(qp.solve(), SubproblemStatus::Solved);
        assert!(
            (qp.x[0] - 0.8).abs() < 1e-6 && (qp.x[1] - 0.2).abs() < 1e-6,
            "{:?}",
            qp.x
        );
        // change the data, same pattern; an explicit zero in A
        qp.a = vec![1.0, 0.0, -1.0];
        qp.b = vec![0.5, -0.2];
        assert_eq!(qp.solve(), SubproblemStatus::Solved);
        assert!((qp.x[0] - 0.5).abs() < 1e-6, "{:?}", qp.x);
        assert_eq!(qp.builds, 1);
        assert_eq!(qp.rebuilds, 0);
        // infeasible: z1 >= 2 and z1 <= ... via z0 + 0 z1 = 0.5 is fine; make b inconsistent
        qp.a = vec![0.0, 0.0, -1.0];
        qp.b = vec![1.0, -0.2];
        assert_eq!(qp.solve(), SubproblemStatus::Infeasible);
    }
}
