//! A structure-exploiting primal-dual interior-point QP solver for the SQP's
//! stage-wise subproblems: Mehrotra predictor-corrector, Newton steps by a Riccati
//! recursion over the 7x7 stage blocks (HPIPM-style), one optional convex quadratic
//! (second-order-cone) constraint by a Sherman-Morrison rank-one update.
//!
//! # The problem ([`StageQp`])
//! Variables `z = (x_0, u_0, ..., x_{N-1}, u_{N-1}, x_N)` (the SQP's step `dw`; 5 states,
//! 2 controls per stage, same layout as [`crate::ocp`]'s `w`):
//!
//! ```text
//! min  sum_k 1/2 z_k' H_k z_k + g_k' z_k            (H_k symmetric 7x7, 5x5 for k = N)
//! s.t. x_0 = x_init,  x_{k+1} = [A_k B_k] z_k + c_k  (k = 0..N-1)
//!      sign_i z[var_i] <= b_i                        (box rows: one-sided bounds)
//!      sum_k ||d_k + R_k z_k||^2 <= t2               (optional; OCP2's risk budget (21))
//! ```
//!
//! # Algorithm
//! Inequalities `h_i(z) <= 0` get slacks `s_i = -h_i(z) >= 0` and multipliers
//! `lam_i >= 0`. Each iteration solves the Newton system of the perturbed KKT conditions
//! (`s_i lam_i = sigma mu`) twice (Mehrotra: an affine predictor with `sigma = 0`, then the
//! corrector with `sigma = (mu_aff / mu)^3` and the second-order term
//! `ds_aff dlam_aff`), with one factorisation. Eliminating `ds`, `dlam`
//! leaves an equality-constrained QP in `dz` whose Hessian is
//! `H + 2 lam_g R'R + diag(lam_i / s_i) + (lam_g / s_g) grad g grad g'`:
//! stage-block-diagonal plus, for the quadratic constraint, one rank-one term.
//! The block part is solved by the Riccati recursion
//! (`P_N = Q_N`; `M = Q_k + [A B]' P_{k+1} [A B]`, `P_k = M_xx - M_xu M_uu^-1 M_ux`;
//! O(N (n_x + n_u)^3), a 2x2 inverse per stage) and the rank-one term by
//! Sherman-Morrison: `y2 = K0^-1 (grad g, 0)` once per iteration (a second right-hand
//! side of the same factorisation), `dz = y1 - beta y2`. The equality multipliers are
//! the Riccati costates `pi_k = -(P_k x_k + p_k)`.
//!
//! The recursion is kept in square-root form (`P_k = L_k L_k'`, a positive-semidefinite
//! Cholesky of each Schur complement, pivots lost to cancellation clamped to 0), so `P_k`
//! and `M` stay PSD however large the barrier terms `lam/s` of active state bounds grow;
//! the corrector direction is then iteratively refined (up to 3 steps, kept only while
//! the residual of the full Newton system falls) because those Schur complements cancel
//! large numbers.
//!
//! Step lengths keep `s, lam > 0` (fraction to the boundary 0.995). The iterate may
//! start infeasible (the SQP's shifted iterates can violate the position boxes). The
//! centring target `sigma mu` is floored at a tenth of what the gap test needs.
//!
//! # Termination (all relative, `tol` like clarabel's gap/feasibility tolerances)
//! Stationarity `||r_d||_inf <= tol max(1, ||g||_inf)`, primal residual (equalities,
//! inequalities) `<= tol max(1, ||b||_inf)`, and the complementarity gap
//! `s'lam <= tol max(1, |f(z)|)`. Not converged within `max_iter` (or the step length
//! collapsing, or a failed factorisation): the solver returns to the best iterate seen
//! and accepts it at reduced tolerances (`0.1 sqrt(tol)`, gap `0.05 sqrt(tol)`: 1e-4 and
//! 5e-5 at tol 1e-6, like clarabel's "almost solved"); otherwise a primal residual above
//! them is reported as [`IpmStatus::Infeasible`] and anything else as
//! [`IpmStatus::Failed`].
//!
//! # Warm start and allocation
//! [`RiccatiQp`] (the workspace: iterate, slacks, multipliers, factor) is allocated once
//! per problem shape and owned by the caller (OpEn's cache style); `solve` allocates
//! nothing. [`Start::Dual`] starts a new subproblem of the same shape from `z = 0`
//! (the SQP's next step) with the previous multipliers, raised to at least
//! `IpmSettings::warm_push`, and the new data's slacks at `z = 0`, raised likewise;
//! [`Start::Primal`] also keeps the previous `z` (a re-solve of a perturbed QP). The
//! cold start is `z = 0`, slacks `max(slack, 1)`, multipliers `1 / slack`.
//!
//! Units are those of the SQP variables (m, rad, m/s, m/s^2, rad/s); no scaling is
//! applied.

// dense stage-block linear algebra: index loops are the clearest form
#![allow(clippy::needless_range_loop)]

use crate::model::{NU, NX, NXU, Sens};

#[cfg(test)]
mod tests;

/// A 7x7 stage block (the last stage uses its top-left 5x5).
pub(crate) type Mat7 = [[f64; NXU]; NXU];
type Mat5 = [[f64; NX]; NX];

/// Fraction to the boundary.
const TAU: f64 = 0.995;

/// Iterative refinement of a Newton direction stops once the residual of its linear
/// system is below this fraction of the right-hand side's largest entry.
const REFINE_TOL: f64 = 1e-15;

/// The stage-structured QP (see the module docs). Filled by the caller; all vectors
/// sized by [`StageQp::new`].
#[derive(Debug, Clone)]
pub(crate) struct StageQp {
    n: usize,
    /// Hessian blocks `H_k` (full symmetric storage), `N + 1` of them.
    pub hess: Vec<Mat7>,
    /// Linear cost per stage.
    pub grad: Vec<[f64; NXU]>,
    /// `[A_k B_k]` per interval.
    pub dynamics: Vec<Sens>,
    /// `c_k` per interval.
    pub offset: Vec<[f64; NX]>,
    /// The fixed `x_0`.
    pub x_init: [f64; NX],
    /// Box rows: variable index (in `z`), sign (+1 upper, -1 lower) and right-hand side
    /// (`sign z[var] <= rhs`).
    pub bound_var: Vec<usize>,
    /// See `bound_var`.
    pub bound_sign: Vec<f64>,
    /// See `bound_var`.
    pub bound_rhs: Vec<f64>,
    /// Whether the quadratic constraint is present.
    pub quad: bool,
    /// `R_k` per stage (quadratic constraint).
    pub quad_r: Vec<Mat7>,
    /// `d_k` per stage (quadratic constraint).
    pub quad_d: Vec<[f64; NXU]>,
    /// Right-hand side `t2` of the quadratic constraint.
    pub quad_t2: f64,
}

impl StageQp {
    /// Zero data for `n` intervals with the given box rows (variable, sign).
    pub fn new(n: usize, bounds: &[(usize, f64)], quad: bool) -> Self {
        StageQp {
            n,
            hess: vec![[[0.0; NXU]; NXU]; n + 1],
            grad: vec![[0.0; NXU]; n + 1],
            dynamics: vec![[[0.0; NXU]; NX]; n],
            offset: vec![[0.0; NX]; n],
            x_init: [0.0; NX],
            bound_var: bounds.iter().map(|b| b.0).collect(),
            bound_sign: bounds.iter().map(|b| b.1).collect(),
            bound_rhs: vec![0.0; bounds.len()],
            quad,
            quad_r: vec![[[0.0; NXU]; NXU]; if quad { n + 1 } else { 0 }],
            quad_d: vec![[0.0; NXU]; if quad { n + 1 } else { 0 }],
            quad_t2: 0.0,
        }
    }
    /// Intervals N.
    #[cfg(test)]
    pub fn intervals(&self) -> usize {
        self.n
    }
    /// Number of variables `7N + 5`.
    pub fn nz(&self) -> usize {
        NXU * self.n + NX
    }
    fn width(&self, k: usize) -> usize {
        if k < self.n { NXU } else { NX }
    }
    /// `H z` (the QP's Hessian times `z`, no barrier terms).
    #[cfg(test)]
    pub fn hess_times(&self, z: &[f64], out: &mut [f64]) {
        for k in 0..=self.n {
            let w = self.width(k);
            let o = NXU * k;
            for a in 0..w {
                out[o + a] = (0..w).map(|b| self.hess[k][a][b] * z[o + b]).sum();
            }
        }
    }
    /// The objective `1/2 z'Hz + g'z` (the solver sums it inside `residuals`).
    #[cfg(test)]
    pub fn objective(&self, z: &[f64]) -> f64 {
        let mut f = 0.0;
        for k in 0..=self.n {
            let w = self.width(k);
            let o = NXU * k;
            for a in 0..w {
                let hz: f64 = (0..w).map(|b| self.hess[k][a][b] * z[o + b]).sum();
                f += z[o + a] * (0.5 * hz + self.grad[k][a]);
            }
        }
        f
    }
    /// `sum_k ||d_k + R_k z_k||^2 - t2` (0 without the constraint).
    pub fn quad_value(&self, z: &[f64]) -> f64 {
        if !self.quad {
            return 0.0;
        }
        let mut g = -self.quad_t2;
        for k in 0..=self.n {
            let w = self.width(k);
            let o = NXU * k;
            for a in 0..w {
                let y = self.quad_d[k][a]
                    + (0..w).map(|b| self.quad_r[k][a][b] * z[o + b]).sum::<f64>();
                g += y * y;
            }
        }
        g
    }
}

/// How the interior-point solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum IpmStatus {
    /// Converged to the tolerance (or to the reduced tolerances at the limit).
    Solved,
    /// The primal residual did not vanish (inconsistent constraints, most likely the
    /// quadratic budget cannot be met).
    Infeasible,
    /// Non-finite numbers, a factorisation that lost definiteness, or no progress.
    Failed,
}

/// Where an interior-point solve starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Start {
    /// `z = 0`, slacks and multipliers from a fixed heuristic.
    Cold,
    /// `z = 0`, the previous solve's multipliers (pushed away from 0), slacks from the
    /// data at `z = 0` (pushed likewise).
    Dual,
    /// The previous solve's `z` and multipliers, slacks from the data at that `z` (all
    /// pushed away from 0).
    #[cfg_attr(not(test), allow(dead_code))]
    Primal,
}

/// Tolerance and iteration limit.
#[derive(Debug, Clone, Copy)]
pub(crate) struct IpmSettings {
    /// Relative tolerance (stationarity, feasibility, gap).
    pub tol: f64,
    /// Interior-point iteration limit.
    pub max_iter: u32,
    /// Warm start: slacks and multipliers are pushed to at least this (relative to
    /// the cold start's 1).
    pub warm_push: f64,
    /// Warm start too close to the boundary: if the first step length of a warm solve
    /// is below this, the solve starts again from the same warm point with the push
    /// raised by [`WARM_RESTART_FACTOR`] (0 = never).
    pub restart_below: f64,
}

/// The push factor of a warm restart (see `IpmSettings::restart_below`).
pub(crate) const WARM_RESTART_FACTOR: f64 = 100.0;

/// `IpmSettings::restart_below` that was tried for the SQP's subproblems (not used:
/// `LevelQp` runs with 0). After a shift, a bound that became active on the new map but
/// carries only the pushed multiplier can block the first steps (lengths 0.003-0.17 for
/// 4 iterations on paper case 1 with a 5 cm object move); restarting at 0.05 saved 3.8
/// IPM iterations per real-time-iteration cycle there, but cost 2 on an unchanged map
/// (7 -> 9) and was neutral on the other paths.
#[cfg_attr(not(test), allow(dead_code))]
pub(crate) const WARM_RESTART_BELOW: f64 = 0.05;

/// The Riccati factorisation and its solve scratch.
#[derive(Debug, Clone)]
struct Factor {
    /// Modified Hessians `Q_k`.
    qm: Vec<Mat7>,
    /// `P_k`.
    pm: Vec<Mat5>,
    /// `[A B]' P_{k+1}` (7x5).
    atp: Vec<[[f64; NX]; NXU]>,
    /// `M_uu^-1`.
    inv: Vec<[[f64; NU]; NU]>,
    /// Feedback `K_k = -M_uu^-1 M_ux`.
    gain: Vec<[[f64; NX]; NU]>,
    /// Solve scratch: `p_k`, feed-forward `k_k`.
    p: Vec<[f64; NX]>,
    kff: Vec<[f64; NU]>,
}

impl Factor {
    fn new(n: usize) -> Self {
        Factor {
            qm: vec![[[0.0; NXU]; NXU]; n + 1],
            pm: vec![[[0.0; NX]; NX]; n + 1],
            atp: vec![[[0.0; NX]; NXU]; n],
            inv: vec![[[0.0; NU]; NU]; n],
            gain: vec![[[0.0; NX]; NU]; n],
            p: vec![[0.0; NX]; n + 1],
            kff: vec![[0.0; NU]; n],
        }
    }

    /// Backward Riccati recursion on `qm` in square-root form: `P_k = L_k L_k'` with
    /// `L_k` from a positive-semidefinite Cholesky of the Schur complement (pivots lost
    /// to cancellation are clamped to 0), so every `P_k` and `M` stays PSD however large
    /// the barrier terms of active state bounds become. False if an `M_uu` is not
    /// positive definite.
    fn factor(&mut self, dynamics: &[Sens]) -> bool {
        let n = self.pm.len() - 1;
        let mut s = [[0.0; NX]; NX];
        for (i, row) in s.iter_mut().enumerate() {
            row.copy_from_slice(&self.qm[n][i][..NX]);
        }
        let mut l = chol_psd(&s);
        self.pm[n] = llt(&l);
        for k in (0..n).rev() {
            let d = &dynamics[k];
            // L'D (5x7)
            let mut ltd = [[0.0; NXU]; NX];
            for (i, row) in ltd.iter_mut().enumerate() {
                for (a, v) in row.iter_mut().enumerate() {
                    *v = (i..NX).map(|j| l[j][i] * d[j][a]).sum();
                }
            }
            let p1 = &self.pm[k + 1];
            let mut atp = [[0.0; NX]; NXU];
            for (a, row) in atp.iter_mut().enumerate() {
                for (j, v) in row.iter_mut().enumerate() {
                    *v = (0..NX).map(|i| d[i][a] * p1[i][j]).sum();
                }
            }
            let mut m = self.qm[k];
            for a in 0..NXU {
                for b in a..NXU {
                    let v: f64 = (0..NX).map(|i| ltd[i][a] * ltd[i][b]).sum();
                    m[a][b] += v;
                    m[b][a] = m[a][b];
                }
            }
            let (u0, u1) = (NX, NX + 1);
            let (a00, a01, a11) = (m[u0][u0], m[u0][u1], m[u1][u1]);
            // 2x2 inverse through the Schur complement (LDL'): positive pivots only
            let schur = a11 - a01 * a01 / a00;
            if !(a00 > 0.0 && schur > 0.0 && schur.is_finite() && a00.is_finite()) {
                return false;
            }
            let (i11, r) = (1.0 / schur, a01 / a00);
            let inv = [[1.0 / a00 + r * r * i11, -r * i11], [-r * i11, i11]];
            let mut gain = [[0.0; NX]; NU];
            for (r, row) in gain.iter_mut().enumerate() {
                for (j, v) in row.iter_mut().enumerate() {
                    *v = -(inv[r][0] * m[u0][j] + inv[r][1] * m[u1][j]);
                }
            }
            for i in 0..NX {
                for j in i..NX {
                    let v = m[i][j] + m[i][u0] * gain[0][j] + m[i][u1] * gain[1][j];
                    s[i][j] = v;
                    s[j][i] = v;
                }
            }
            l = chol_psd(&s);
            self.pm[k] = llt(&l);
            self.atp[k] = atp;
            self.inv[k] = inv;
            self.gain[k] = gain;
        }
        true
    }

    /// Solves the equality-constrained QP `min 1/2 z'Qz + (qs q)'z` s.t.
    /// `x_0 = cs c_0`, `x_{k+1} = [A B] z_k + cs c_{k+1}` (`c` flat, 5 per node),
    /// i.e. the KKT system `[Q E'; E 0] (z, pi) = (-qs q, cs c)`. Writes `z`, `pi`.
    #[allow(clippy::too_many_arguments)]
    fn solve(
        &mut self,
        dynamics: &[Sens],
        q: &[f64],
        qs: f64,
        c: &[f64],
        cs: f64,
        z: &mut [f64],
        pi: &mut [f64],
    ) {
        let n = self.pm.len() - 1;
        let on = NXU * n;
        for i in 0..NX {
            self.p[n][i] = qs * q[on + i];
        }
        for k in (0..n).rev() {
            let d = &dynamics[k];
            let o = NXU * k;
            let cn = &c[NX * (k + 1)..NX * (k + 2)];
            let p1 = self.p[k + 1];
            let atp = &self.atp[k];
            let mut m = [0.0; NXU];
            for (a, v) in m.iter_mut().enumerate() {
                let mut acc = qs * q[o + a];
                for j in 0..NX {
                    acc += atp[a][j] * cs * cn[j] + d[j][a] * p1[j];
                }
                *v = acc;
            }
            let inv = &self.inv[k];
            let (mu0, mu1) = (m[NX], m[NX + 1]);
            self.kff[k] = [
                -(inv[0][0] * mu0 + inv[0][1] * mu1),
                -(inv[1][0] * mu0 + inv[1][1] * mu1),
            ];
            let g = &self.gain[k];
            for i in 0..NX {
                self.p[k][i] = m[i] + g[0][i] * mu0 + g[1][i] * mu1;
            }
        }
        let mut x = [0.0; NX];
        for (i, v) in x.iter_mut().enumerate() {
            *v = cs * c[i];
        }
        for k in 0..=n {
            let o = NXU * k;
            z[o..o + NX].copy_from_slice(&x);
            let pk = &self.pm[k];
            for i in 0..NX {
                pi[NX * k + i] = -((0..NX).map(|j| pk[i][j] * x[j]).sum::<f64>() + self.p[k][i]);
            }
            if k == n {
                break;
            }
            let g = &self.gain[k];
            for r in 0..NU {
                z[o + NX + r] = (0..NX).map(|j| g[r][j] * x[j]).sum::<f64>() + self.kff[k][r];
            }
            let d = &dynamics[k];
            let cn = &c[NX * (k + 1)..NX * (k + 2)];
            for i in 0..NX {
                x[i] = (0..NXU).map(|a| d[i][a] * z[o + a]).sum::<f64>() + cs * cn[i];
            }
        }
    }
}

/// The multipliers (and primal point) a warm start needs; see
/// [`RiccatiQp::warm_state`].
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct WarmState {
    z: Vec<f64>,
    pi: Vec<f64>,
    lam: Vec<f64>,
    lg: f64,
    has_solution: bool,
}

/// Per-iteration residual norms (for the termination test and diagnostics).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct Residuals {
    /// `||r_d||_inf / max(1, ||g||_inf)`.
    pub dual: f64,
    /// Primal residual (equalities and inequalities) relative to `max(1, ||b||_inf)`.
    pub primal: f64,
    /// Complementarity gap `s'lam / max(1, |f|)`.
    pub gap: f64,
}

/// The caller-owned interior-point workspace of one problem shape (see the module docs).
#[derive(Debug, Clone)]
pub(crate) struct RiccatiQp {
    n: usize,
    fac: Factor,
    /// Primal solution `z` (the SQP's `dw`).
    pub z: Vec<f64>,
    /// Equality multipliers `pi_0..pi_N` (5 each; the initial-state row first).
    pub pi: Vec<f64>,
    /// Box slacks.
    pub s: Vec<f64>,
    /// Box multipliers.
    pub lam: Vec<f64>,
    /// Quadratic-constraint slack and multiplier.
    pub sg: f64,
    /// See `sg`.
    pub lg: f64,
    rd: Vec<f64>,
    re: Vec<f64>,
    rp: Vec<f64>,
    rpg: f64,
    rc: Vec<f64>,
    rcg: f64,
    qlin: Vec<f64>,
    dz: Vec<f64>,
    dpi: Vec<f64>,
    ds: Vec<f64>,
    dl: Vec<f64>,
    dsg: f64,
    dlg: f64,
    ds_aff: Vec<f64>,
    dl_aff: Vec<f64>,
    dsg_aff: f64,
    dlg_aff: f64,
    /// `grad g(z)` and `y2 = K0^-1 (grad g, 0)`.
    ag: Vec<f64>,
    y2z: Vec<f64>,
    y2pi: Vec<f64>,
    rho: f64,
    ay2: f64,
    /// Refinement scratch.
    res_q: Vec<f64>,
    res_c: Vec<f64>,
    ez: Vec<f64>,
    epi: Vec<f64>,
    rhs_scale: f64,
    /// `max(1, |f(z)|)` at the last residual evaluation.
    f_scale: f64,
    /// Whether this iteration's corrector is refined.
    need_refine: bool,
    /// The best iterate of the current solve (largest relative residual).
    best_merit: f64,
    best_res: Residuals,
    best_z: Vec<f64>,
    best_pi: Vec<f64>,
    best_s: Vec<f64>,
    best_lam: Vec<f64>,
    best_g: [f64; 2],
    /// `R_k' R_k` per stage.
    rtr: Vec<Mat7>,
    quad_y: Vec<[f64; NXU]>,
    /// Settings.
    pub settings: IpmSettings,
    /// Iterations of the last solve.
    pub iterations: u32,
    /// Iterative-refinement steps taken (all solves; diagnostics).
    pub refinements: u64,
    /// Warm restarts taken (all solves; diagnostics, see `IpmSettings::restart_below`).
    pub restarts: u64,
    /// Residuals at the end of the last solve.
    pub residuals: Residuals,
    /// Whether the workspace holds a solution (a warm start is possible).
    pub has_solution: bool,
}

impl RiccatiQp {
    /// A workspace for `data`'s shape.
    pub fn new(data: &StageQp, settings: IpmSettings) -> Self {
        let n = data.n;
        let nz = data.nz();
        let nb = data.bound_var.len();
        let npi = NX * (n + 1);
        RiccatiQp {
            n,
            fac: Factor::new(n),
            z: vec![0.0; nz],
            pi: vec![0.0; npi],
            s: vec![1.0; nb],
            lam: vec![1.0; nb],
            sg: 1.0,
            lg: 1.0,
            rd: vec![0.0; nz],
            re: vec![0.0; npi],
            rp: vec![0.0; nb],
            rpg: 0.0,
            rc: vec![0.0; nb],
            rcg: 0.0,
            qlin: vec![0.0; nz],
            dz: vec![0.0; nz],
            dpi: vec![0.0; npi],
            ds: vec![0.0; nb],
            dl: vec![0.0; nb],
            dsg: 0.0,
            dlg: 0.0,
            ds_aff: vec![0.0; nb],
            dl_aff: vec![0.0; nb],
            dsg_aff: 0.0,
            dlg_aff: 0.0,
            ag: vec![0.0; nz],
            y2z: vec![0.0; nz],
            y2pi: vec![0.0; npi],
            rho: 0.0,
            ay2: 0.0,
            res_q: vec![0.0; nz],
            res_c: vec![0.0; npi],
            ez: vec![0.0; nz],
            epi: vec![0.0; npi],
            rhs_scale: 1.0,
            f_scale: 1.0,
            need_refine: true,
            best_merit: f64::INFINITY,
            best_res: Residuals::default(),
            best_z: vec![0.0; nz],
            best_pi: vec![0.0; npi],
            best_s: vec![0.0; nb],
            best_lam: vec![0.0; nb],
            best_g: [0.0; 2],
            rtr: vec![[[0.0; NXU]; NXU]; n + 1],
            quad_y: vec![[0.0; NXU]; n + 1],
            settings,
            iterations: 0,
            refinements: 0,
            restarts: 0,
            residuals: Residuals::default(),
            has_solution: false,
        }
    }

    /// The part of the workspace a later warm start uses (for snapshots).
    pub fn warm_state(&self) -> WarmState {
        WarmState {
            z: self.z.clone(),
            pi: self.pi.clone(),
            lam: self.lam.clone(),
            lg: self.lg,
            has_solution: self.has_solution,
        }
    }

    /// Returns to a [`RiccatiQp::warm_state`] of the same shape (others are ignored).
    pub fn set_warm_state(&mut self, w: &WarmState) {
        if w.z.len() != self.z.len() || w.lam.len() != self.lam.len() {
            return;
        }
        self.z.copy_from_slice(&w.z);
        self.pi.copy_from_slice(&w.pi);
        self.lam.copy_from_slice(&w.lam);
        self.lg = w.lg;
        self.has_solution = w.has_solution;
    }

    /// Whether the workspace fits `data`'s shape.
    pub fn fits(&self, data: &StageQp) -> bool {
        data.n == self.n && data.bound_var.len() == self.s.len()
    }

    fn width(&self, k: usize) -> usize {
        if k < self.n { NXU } else { NX }
    }

    /// Solves `data` from `start`; the solution lands in `z`, `pi`, `lam`, `lg`.
    pub fn solve(&mut self, data: &StageQp, start: Start) -> IpmStatus {
        if !self.fits(data) {
            return IpmStatus::Failed;
        }
        let start = if self.has_solution {
            start
        } else {
            Start::Cold
        };
        self.has_solution = false;
        self.precompute(data);
        self.initialize(data, start);
        self.best_merit = f64::INFINITY;
        let tol = self.settings.tol;
        let mut it = 0u32;
        let mut stalled = false;
        loop {
            let res = self.residuals(data);
            self.residuals = res;
            tracing::trace!(
                "riccati ipm it {it} {res:?} lg {:.3e} sg {:.3e}",
                self.lg,
                self.sg
            );
            if !(res.dual.is_finite() && res.primal.is_finite() && res.gap.is_finite()) {
                self.iterations = it;
                return self.finish_best();
            }
            if res.dual <= tol && res.primal <= tol && res.gap <= tol {
                break;
            }
            let merit = res.dual.max(res.primal).max(res.gap);
            if merit < self.best_merit {
                self.save_best(merit, res);
            }
            if it >= self.settings.max_iter || stalled {
                self.iterations = it;
                return self.finish_best();
            }
            it += 1;
            match self.iterate(data) {
                Some(alpha)
                    if it == 1 && start != Start::Cold && alpha < self.settings.restart_below =>
                {
                    // a warm start too close to the boundary: start again from the warm
                    // multipliers (barely moved by the short step) with a larger push
                    let p = self.settings.warm_push;
                    self.settings.warm_push = (p * WARM_RESTART_FACTOR).min(1.0);
                    self.initialize(data, start);
                    self.settings.warm_push = p;
                    self.restarts += 1;
                }
                Some(alpha) => stalled = alpha < 1e-10,
                None => {
                    tracing::debug!("riccati ipm: factorisation failed at iteration {it}");
                    self.iterations = it;
                    return self.finish_best();
                }
            }
        }
        self.iterations = it;
        self.has_solution = true;
        IpmStatus::Solved
    }

    fn save_best(&mut self, merit: f64, res: Residuals) {
        self.best_merit = merit;
        self.best_res = res;
        self.best_z.copy_from_slice(&self.z);
        self.best_pi.copy_from_slice(&self.pi);
        self.best_s.copy_from_slice(&self.s);
        self.best_lam.copy_from_slice(&self.lam);
        self.best_g = [self.sg, self.lg];
    }

    /// Returns to the best iterate seen (rounding can make late iterates worse) and
    /// classifies it.
    fn finish_best(&mut self) -> IpmStatus {
        if !self.best_merit.is_finite() {
            return IpmStatus::Failed;
        }
        self.z.copy_from_slice(&self.best_z);
        self.pi.copy_from_slice(&self.best_pi);
        self.s.copy_from_slice(&self.best_s);
        self.lam.copy_from_slice(&self.best_lam);
        [self.sg, self.lg] = self.best_g;
        self.residuals = self.best_res;
        self.classify(self.best_res)
    }

    /// At the limit: accept reduced tolerances (clarabel's "almost solved"), else say
    /// infeasible if the primal residual is what failed.
    fn classify(&mut self, res: Residuals) -> IpmStatus {
        let tol = self.settings.tol;
        let (rf, rg) = ((tol.sqrt() * 0.1).max(tol), (tol.sqrt() * 0.05).max(tol));
        if res.dual <= rf && res.primal <= rf && res.gap <= rg {
            self.has_solution = true;
            IpmStatus::Solved
        } else if res.primal > rf && res.primal.is_finite() {
            IpmStatus::Infeasible
        } else {
            IpmStatus::Failed
        }
    }

    fn precompute(&mut self, data: &StageQp) {
        if !data.quad {
            return;
        }
        for k in 0..=self.n {
            let w = self.width(k);
            let r = &data.quad_r[k];
            for a in 0..w {
                for b in 0..w {
                    self.rtr[k][a][b] = (0..w).map(|i| r[i][a] * r[i][b]).sum();
                }
            }
        }
    }

    /// Slack of box row `i` at `z`.
    fn slack(data: &StageQp, z: &[f64], i: usize) -> f64 {
        data.bound_rhs[i] - data.bound_sign[i] * z[data.bound_var[i]]
    }

    fn initialize(&mut self, data: &StageQp, start: Start) {
        match start {
            Start::Cold => {
                self.z.iter_mut().for_each(|v| *v = 0.0);
                self.pi.iter_mut().for_each(|v| *v = 0.0);
                for i in 0..self.s.len() {
                    let s = Self::slack(data, &self.z, i).max(1.0);
                    self.s[i] = s;
                    self.lam[i] = 1.0 / s;
                }
                if data.quad {
                    let sg = (-data.quad_value(&self.z)).max(1.0);
                    self.sg = sg;
                    self.lg = 1.0 / sg;
                }
            }
            Start::Dual | Start::Primal => {
                if start == Start::Dual {
                    self.z.iter_mut().for_each(|v| *v = 0.0);
                }
                let push = self.settings.warm_push;
                for i in 0..self.s.len() {
                    self.s[i] = Self::slack(data, &self.z, i).max(push);
                    self.lam[i] = self.lam[i].max(push);
                }
                if data.quad {
                    self.sg = (-data.quad_value(&self.z)).max(push);
                    self.lg = self.lg.max(push);
                }
            }
        }
    }

    /// Residuals at the current point; fills `rd`, `re`, `rp`, `rpg`, `ag`, `quad_y`.
    fn residuals(&mut self, data: &StageQp) -> Residuals {
        let n = self.n;
        let (z, pi) = (&self.z, &self.pi);
        let mut gmax: f64 = 0.0;
        // the objective, summed in the same order as `StageQp::objective`
        let mut f = 0.0;
        for k in 0..=n {
            let o = NXU * k;
            let (fk, gk) = if k < n {
                stage_gradient::<NXU>(&data.hess[k], &data.grad[k], &z[o..], &mut self.rd[o..])
            } else {
                stage_gradient::<NX>(&data.hess[k], &data.grad[k], &z[o..], &mut self.rd[o..])
            };
            f += fk;
            gmax = gmax.max(gk);
            for a in 0..NX {
                self.rd[o + a] += pi[NX * k + a];
            }
            if k < n {
                let d = &data.dynamics[k];
                for a in 0..NXU {
                    self.rd[o + a] -= (0..NX).map(|i| d[i][a] * pi[NX * (k + 1) + i]).sum::<f64>();
                }
            }
        }
        let mut bmax: f64 = 0.0;
        let mut pmax: f64 = 0.0;
        let mut gap = 0.0;
        for i in 0..self.s.len() {
            let v = data.bound_var[i];
            self.rd[v] += data.bound_sign[i] * self.lam[i];
            self.rp[i] = data.bound_sign[i] * z[v] - data.bound_rhs[i] + self.s[i];
            bmax = bmax.max(data.bound_rhs[i].abs());
            pmax = pmax.max(self.rp[i].abs());
            gap += self.s[i] * self.lam[i];
        }
        if data.quad {
            let mut g = -data.quad_t2;
            for k in 0..=n {
                let w = self.width(k);
                let o = NXU * k;
                let r = &data.quad_r[k];
                for a in 0..w {
                    let y = data.quad_d[k][a] + (0..w).map(|b| r[a][b] * z[o + b]).sum::<f64>();
                    self.quad_y[k][a] = y;
                    g += y * y;
                }
                for b in 0..w {
                    let v = 2.0 * (0..w).map(|a| r[a][b] * self.quad_y[k][a]).sum::<f64>();
                    self.ag[o + b] = v;
                    self.rd[o + b] += self.lg * v;
                }
            }
            self.rpg = g + self.sg;
            bmax = bmax.max(data.quad_t2.abs());
            pmax = pmax.max(self.rpg.abs());
            gap += self.sg * self.lg;
        }
        for i in 0..NX {
            self.re[i] = z[i] - data.x_init[i];
            bmax = bmax.max(data.x_init[i].abs());
        }
        for k in 0..n {
            let d = &data.dynamics[k];
            let o = NXU * k;
            for i in 0..NX {
                let f: f64 = (0..NXU).map(|a| d[i][a] * z[o + a]).sum();
                self.re[NX * (k + 1) + i] = z[o + NXU + i] - f - data.offset[k][i];
                bmax = bmax.max(data.offset[k][i].abs());
            }
        }
        pmax = self.re.iter().fold(pmax, |m, v| m.max(v.abs()));
        let dmax = self.rd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        self.f_scale = f.abs().max(1.0);
        Residuals {
            dual: dmax / gmax.max(1.0),
            primal: pmax / bmax.max(1.0),
            gap: gap / f.abs().max(1.0),
        }
    }

    /// One Mehrotra predictor-corrector iteration; the step length, or None if the
    /// factorisation failed.
    fn iterate(&mut self, data: &StageQp) -> Option<f64> {
        let n = self.n;
        // modified Hessians
        for k in 0..=n {
            self.fac.qm[k] = data.hess[k];
            if data.quad {
                let w = self.width(k);
                for a in 0..w {
                    for b in 0..w {
                        self.fac.qm[k][a][b] += 2.0 * self.lg * self.rtr[k][a][b];
                    }
                }
            }
        }
        let mut bmax: f64 = 0.0;
        for i in 0..self.s.len() {
            let v = data.bound_var[i];
            let b = self.lam[i] / self.s[i];
            bmax = bmax.max(b);
            self.fac.qm[v / NXU][v % NXU][v % NXU] += b;
        }
        // refinement only pays once barrier terms are large enough for the Schur
        // complements' cancellation to matter (error ~ eps max(lam/s))
        self.need_refine = bmax > 1e6 || (data.quad && self.lg / self.sg > 1e6);
        if !self.fac.factor(&data.dynamics) {
            return None;
        }
        if data.quad {
            self.fac.solve(
                &data.dynamics,
                &self.ag,
                -1.0,
                &self.re,
                0.0,
                &mut self.y2z,
                &mut self.y2pi,
            );
            self.rho = self.lg / self.sg;
            self.ay2 = dot(&self.ag, &self.y2z);
        }
        let m = (self.s.len() + usize::from(data.quad)) as f64;
        let mu = (dot(&self.s, &self.lam) + if data.quad { self.sg * self.lg } else { 0.0 })
            / m.max(1.0);
        // predictor
        for i in 0..self.s.len() {
            self.rc[i] = self.s[i] * self.lam[i];
        }
        self.rcg = self.sg * self.lg;
        self.direction(data, false);
        let a_aff = self.max_step(data.quad);
        let mut mu_aff = 0.0;
        for i in 0..self.s.len() {
            mu_aff += (self.s[i] + a_aff * self.ds[i]) * (self.lam[i] + a_aff * self.dl[i]);
        }
        if data.quad {
            mu_aff += (self.sg + a_aff * self.dsg) * (self.lg + a_aff * self.dlg);
        }
        mu_aff /= m.max(1.0);
        let sigma = if mu > 0.0 {
            (mu_aff / mu).clamp(0.0, 1.0).powi(3)
        } else {
            0.0
        };
        // centring target, floored at a tenth of what the gap test needs: slacks far
        // below the tolerance only amplify the rounding of `r_p / s`
        let target = (sigma * mu).max(0.1 * self.settings.tol * self.f_scale / m.max(1.0));
        std::mem::swap(&mut self.ds, &mut self.ds_aff);
        std::mem::swap(&mut self.dl, &mut self.dl_aff);
        self.dsg_aff = self.dsg;
        self.dlg_aff = self.dlg;
        // corrector
        for i in 0..self.s.len() {
            self.rc[i] = self.s[i] * self.lam[i] + self.ds_aff[i] * self.dl_aff[i] - target;
        }
        self.rcg = self.sg * self.lg + self.dsg_aff * self.dlg_aff - target;
        self.direction(data, self.need_refine);
        let alpha = (TAU * self.max_step(data.quad)).min(1.0);
        if tracing::enabled!(tracing::Level::TRACE) {
            // which slack or multiplier limits the step
            let (mut worst, mut wi, mut kind) = (f64::INFINITY, usize::MAX, "");
            for i in 0..self.s.len() {
                if self.ds[i] < 0.0 && -self.s[i] / self.ds[i] < worst {
                    (worst, wi, kind) = (-self.s[i] / self.ds[i], i, "s");
                }
                if self.dl[i] < 0.0 && -self.lam[i] / self.dl[i] < worst {
                    (worst, wi, kind) = (-self.lam[i] / self.dl[i], i, "lam");
                }
            }
            let (s, l) = if wi < self.s.len() {
                (self.s[wi], self.lam[wi])
            } else {
                (0.0, 0.0)
            };
            tracing::trace!(
                "riccati ipm step: a_aff {a_aff:.3e} sigma {sigma:.3e} alpha {alpha:.3e} limited by {kind} of box row {wi} (var {}, s {s:.3e}, lam {l:.3e}, rp {:.3e})",
                if wi < self.s.len() {
                    data.bound_var[wi]
                } else {
                    0
                },
                if wi < self.s.len() { self.rp[wi] } else { 0.0 }
            );
        }
        for (z, d) in self.z.iter_mut().zip(&self.dz) {
            *z += alpha * d;
        }
        for (p, d) in self.pi.iter_mut().zip(&self.dpi) {
            *p += alpha * d;
        }
        for i in 0..self.s.len() {
            self.s[i] += alpha * self.ds[i];
            self.lam[i] += alpha * self.dl[i];
        }
        if data.quad {
            self.sg += alpha * self.dsg;
            self.lg += alpha * self.dlg;
        }
        Some(alpha)
    }

    /// The Newton direction for the complementarity residual `rc`, `rcg` (with
    /// iterative refinement if `refine`); writes `dz, dpi, ds, dl, dsg, dlg`.
    fn direction(&mut self, data: &StageQp, refine: bool) {
        self.qlin.copy_from_slice(&self.rd);
        for i in 0..self.s.len() {
            self.qlin[data.bound_var[i]] +=
                data.bound_sign[i] * (self.lam[i] * self.rp[i] - self.rc[i]) / self.s[i];
        }
        if data.quad {
            let c = (self.lg * self.rpg - self.rcg) / self.sg;
            for (q, a) in self.qlin.iter_mut().zip(&self.ag) {
                *q += c * a;
            }
        }
        // K (dz, dpi) = (-qlin, -re), K = K0 + rho a a'; then iterative refinement
        // (the Schur complements of active state bounds cancel large barrier terms, so
        // a factor-and-solve is only accurate to ~ eps max(lam/s))
        self.full_solve(data, 1.0, -1.0);
        // the predictor only sets the centring parameter: refine the corrector only
        let mut r = if refine { self.kkt_residual(data) } else { 0.0 };
        for _ in 0..if refine { 3 } else { 0 } {
            if r <= REFINE_TOL * self.rhs_scale {
                break;
            }
            self.refine(data);
            self.refinements += 1;
            let r2 = self.kkt_residual(data);
            if r2.is_nan() || r2 >= r {
                // no progress: keep the unrefined direction
                std::mem::swap(&mut self.dz, &mut self.ez);
                std::mem::swap(&mut self.dpi, &mut self.epi);
                break;
            }
            r = r2;
        }
        if data.quad {
            self.dsg = -self.rpg - dot(&self.ag, &self.dz);
            self.dlg = (-self.rcg - self.lg * self.dsg) / self.sg;
        }
        for i in 0..self.s.len() {
            self.ds[i] = -self.rp[i] - data.bound_sign[i] * self.dz[data.bound_var[i]];
            self.dl[i] = (-self.rc[i] - self.lam[i] * self.ds[i]) / self.s[i];
        }
    }

    /// Solves `K (dz, dpi) = (-qs qlin, cs re)` with Sherman-Morrison for the quadratic
    /// constraint's rank-one term (`y2` computed per factorisation).
    fn full_solve(&mut self, data: &StageQp, qs: f64, cs: f64) {
        self.fac.solve(
            &data.dynamics,
            &self.qlin,
            qs,
            &self.re,
            cs,
            &mut self.dz,
            &mut self.dpi,
        );
        if data.quad {
            let beta = self.rho * dot(&self.ag, &self.dz) / (1.0 + self.rho * self.ay2);
            for (d, y) in self.dz.iter_mut().zip(&self.y2z) {
                *d -= beta * y;
            }
            for (d, y) in self.dpi.iter_mut().zip(&self.y2pi) {
                *d -= beta * y;
            }
        }
    }

    /// Residual of the Newton system at `(dz, dpi)`: writes `res_q = -qlin - K_zz dz -
    /// E'dpi`, `res_c = -re - E dz`; returns its largest entry.
    fn kkt_residual(&mut self, data: &StageQp) -> f64 {
        let n = self.n;
        let adz = if data.quad {
            self.rho * dot(&self.ag, &self.dz)
        } else {
            0.0
        };
        let mut rmax: f64 = 0.0;
        let mut smax: f64 = 0.0;
        for k in 0..=n {
            let w = self.width(k);
            let o = NXU * k;
            let q = &self.fac.qm[k];
            for a in 0..w {
                let mut v: f64 = (0..w).map(|b| q[a][b] * self.dz[o + b]).sum();
                if a < NX {
                    v += self.dpi[NX * k + a];
                }
                if k < n {
                    v -= (0..NX)
                        .map(|i| data.dynamics[k][i][a] * self.dpi[NX * (k + 1) + i])
                        .sum::<f64>();
                }
                if data.quad {
                    v += adz * self.ag[o + a];
                }
                let r = -self.qlin[o + a] - v;
                self.res_q[o + a] = r;
                rmax = rmax.max(r.abs());
                smax = smax.max(self.qlin[o + a].abs());
            }
        }
        for i in 0..NX {
            let r = -self.re[i] - self.dz[i];
            self.res_c[i] = r;
            rmax = rmax.max(r.abs());
        }
        for k in 0..n {
            let o = NXU * k;
            for i in 0..NX {
                let f: f64 = (0..NXU)
                    .map(|a| data.dynamics[k][i][a] * self.dz[o + a])
                    .sum();
                let r = -self.re[NX * (k + 1) + i] - (self.dz[o + NXU + i] - f);
                self.res_c[NX * (k + 1) + i] = r;
                rmax = rmax.max(r.abs());
            }
        }
        smax = self.re.iter().fold(smax, |m, v| m.max(v.abs()));
        self.rhs_scale = smax.max(1e-300);
        rmax
    }

    /// One refinement step: solves `K (ez, epi) = (res_q, res_c)` and adds it.
    fn refine(&mut self, data: &StageQp) {
        std::mem::swap(&mut self.dz, &mut self.ez);
        std::mem::swap(&mut self.dpi, &mut self.epi);
        std::mem::swap(&mut self.qlin, &mut self.res_q);
        std::mem::swap(&mut self.re, &mut self.res_c);
        // now qlin = res_q, re = res_c: K (dz, dpi) = (-(-1) res_q, 1 res_c)
        self.full_solve(data, -1.0, 1.0);
        std::mem::swap(&mut self.qlin, &mut self.res_q);
        std::mem::swap(&mut self.re, &mut self.res_c);
        for (e, d) in self.ez.iter().zip(self.dz.iter_mut()) {
            *d += e;
        }
        for (e, d) in self.epi.iter().zip(self.dpi.iter_mut()) {
            *d += e;
        }
    }

    /// Largest step in (0, 1] keeping slacks and multipliers nonnegative.
    fn max_step(&self, quad: bool) -> f64 {
        let mut a: f64 = 1.0;
        let mut upd = |v: f64, d: f64| {
            if d < 0.0 {
                a = a.min(-v / d);
            }
        };
        for i in 0..self.s.len() {
            upd(self.s[i], self.ds[i]);
            upd(self.lam[i], self.dl[i]);
        }
        if quad {
            upd(self.sg, self.dsg);
            upd(self.lg, self.dlg);
        }
        a
    }
}

/// One stage of the QP's gradient at `z` (its first `W` entries, the stage's variables):
/// writes `rd[a] = (H z)[a] + g[a]` and returns the stage's objective
/// `z'(H z / 2 + g)` and `max |g_a|`. Fixed width, so the loops unroll.
#[inline(always)]
fn stage_gradient<const W: usize>(
    h: &Mat7,
    g: &[f64; NXU],
    z: &[f64],
    rd: &mut [f64],
) -> (f64, f64) {
    let (z, rd) = (&z[..W], &mut rd[..W]);
    let mut f = 0.0;
    let mut gmax: f64 = 0.0;
    for a in 0..W {
        let mut hz = 0.0;
        for b in 0..W {
            hz += h[a][b] * z[b];
        }
        gmax = gmax.max(g[a].abs());
        rd[a] = hz + g[a];
        f += z[a] * (0.5 * hz + g[a]);
    }
    (f, gmax)
}

/// Lower Cholesky factor of a symmetric positive-semidefinite 5x5 matrix; a pivot
/// that is not clearly positive (cancellation) gives a zero column.
fn chol_psd(s: &Mat5) -> Mat5 {
    let mut l = [[0.0; NX]; NX];
    for j in 0..NX {
        let d = s[j][j] - (0..j).map(|m| l[j][m] * l[j][m]).sum::<f64>();
        if d.is_nan() || d <= 1e-13 * s[j][j].abs() || !d.is_finite() {
            continue;
        }
        let ljj = d.sqrt();
        l[j][j] = ljj;
        for i in j + 1..NX {
            l[i][j] = (s[i][j] - (0..j).map(|m| l[i][m] * l[j][m]).sum::<f64>()) / ljj;
        }
    }
    l
}

/// `L L'` (symmetric by construction).
fn llt(l: &Mat5) -> Mat5 {
    let mut p = [[0.0; NX]; NX];
    for i in 0..NX {
        for j in 0..=i {
            let v: f64 = (0..=j).map(|m| l[i][m] * l[j][m]).sum();
            p[i][j] = v;
            p[j][i] = v;
        }
    }
    p
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}
