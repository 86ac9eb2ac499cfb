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
//! The recursion is kept in factored form (`P_k = L_k D_k L_k'`, a positive-semidefinite
//! LDL' of each Schur complement, pivots lost to cancellation clamped to 0; the
//! square-root form without its square roots), so `P_k` and `M` stay PSD however large
//! the barrier terms `lam/s` of active state bounds grow;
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
//! cold start is `z = 0`, slacks `max(slack, 1)`, multipliers `1 / slack`;
//! [`Start::Shifted`] is a cold start with ten times smaller slack floor and
//! complementarity on the box rows, for a subproblem near a solution.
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
    /// `z = 0` with a smaller barrier parameter on the box rows than `Cold`: slacks
    /// `max(slack, SHIFTED_SLACK_MIN)`, multipliers `SHIFTED_MU0 / slack` (the
    /// quadratic constraint as `Cold`). For a subproblem at a point near a solution
    /// (the first one after a shift), whose step is small and whose box multipliers
    /// are mostly 0: see [`SHIFTED_MU0`]. Needs no previous solve.
    Shifted,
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
    /// [`Start::Shifted`]: iterations after which a solve that has not converged
    /// starts again from `Cold` (the SQP uses [`SHIFTED_MAX_ITER`]).
    pub shifted_max_iter: u32,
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

/// [`Start::Shifted`]: the least initial slack of a box row (in the units of its
/// variable: m, m/s, rad, m/s^2).
pub(crate) const SHIFTED_SLACK_MIN: f64 = 0.1;

/// [`Start::Shifted`]: the initial complementarity `s_i lam_i` of every box row
/// (`Cold` has 1). Closed loop with one SQP iteration per level (paper cases 1-3, 20
/// cycles each, a refitted map every cycle) the two subproblems of a cycle took 16.9
/// interior-point iterations together from `Cold` and 13.8 from this start (37.9 and
/// 34.4 with up to 10 SQP iterations per level); with every cold start changed, slack
/// floors of 0.05-0.3 and values of 0.01-0.3 gave 12.4-14.5, while a slack floor of
/// 0.01 let the two rows of one steering command trade the step limit back and forth
/// for 100 iterations. Cold solves (seeding, far from a solution) took about 4 % more
/// iterations from it, so they keep `Cold`.
pub(crate) const SHIFTED_MU0: f64 = 0.1;

/// [`Start::Shifted`]: iterations after which the SQP's subproblem solves that have not
/// converged start again from `Cold` (`IpmSettings::shifted_max_iter`). From a point
/// near a solution the subproblems converge in 5-15 iterations; a steering command at
/// one bound can make the predictor-corrector swap the step limit between its two box
/// rows for up to `qp_max_iter` iterations (closed loop, a real-time-iteration cycle of
/// the latency bench: 116 interior-point iterations, against 33 at most from `Cold`).
pub(crate) const SHIFTED_MAX_ITER: u32 = 20;

/// The Riccati factorisation and its solve scratch.
#[derive(Debug, Clone)]
struct Factor {
    /// Modified Hessians `Q_k`.
    qm: Vec<Mat7>,
    /// `P_k`.
    pm: Vec<Mat5>,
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
            inv: vec![[[0.0; NU]; NU]; n],
            gain: vec![[[0.0; NX]; NU]; n],
            p: vec![[0.0; NX]; n + 1],
            kff: vec![[0.0; NU]; n],
        }
    }

    /// Backward Riccati recursion on `qm` in factored form: `P_k = L_k D_k L_k'` from a
    /// positive-semidefinite LDL' of the Schur complement (pivots lost to cancellation
    /// are clamped to 0), so every `P_k` and `M` stays PSD however large the barrier
    /// terms of active state bounds become. False if an `M_uu` is not positive definite.
    ///
    /// Per stage: `L'[A B]` (L unit lower triangular), the upper triangle of
    /// `M = Q_k + (L'[A B])' D (L'[A B])`, the 2x2 inverse of `M_uu` by its determinant,
    /// the gain and the Schur complement; fixed-size loops (unrolled by the compiler), no
    /// `[A B]'P` (the solve forms `[A B]'(P c + p)` itself). The recursion is one chain
    /// of dependent operations (6 divisions per stage), so it runs at the latency of
    /// that chain: AVX2 code measured the same.
    fn factor(&mut self, dynamics: &[Sens]) -> bool {
        let n = self.pm.len() - 1;
        let mut s = [[0.0; NX]; NX];
        for (i, row) in s.iter_mut().enumerate() {
            row.copy_from_slice(&self.qm[n][i][..NX]);
        }
        let (mut l, mut dg) = ldl_psd(&s);
        self.pm[n] = ldlt(&l, &dg);
        for k in (0..n).rev() {
            let d = &dynamics[k];
            // L'D (5x7), L unit lower triangular: row i = D[i] + sum_{j > i} L[j][i] D[j]
            let mut ltd = [[0.0; NXU]; NX];
            let mut sd = [[0.0; NXU]; NX];
            for i in 0..NX {
                let mut row = d[i];
                for j in i + 1..NX {
                    let c = l[j][i];
                    for a in 0..NXU {
                        row[a] += c * d[j][a];
                    }
                }
                for a in 0..NXU {
                    sd[i][a] = dg[i] * row[a];
                }
                ltd[i] = row;
            }
            // upper triangle of M = Q + (L'D)' diag(dg) (L'D)
            let mut m = self.qm[k];
            for a in 0..NXU {
                for b in a..NXU {
                    let mut v = 0.0;
                    for i in 0..NX {
                        v += sd[i][a] * ltd[i][b];
                    }
                    m[a][b] += v;
                }
            }
            let (u0, u1) = (NX, NX + 1);
            let (a00, a01, a11) = (m[u0][u0], m[u0][u1], m[u1][u1]);
            // 2x2 inverse by its determinant: positive definite only
            let det = a00 * a11 - a01 * a01;
            if !(a00 > 0.0 && det > 0.0 && det.is_finite() && a00.is_finite()) {
                return false;
            }
            let r = 1.0 / det;
            let inv = [[a11 * r, -a01 * r], [-a01 * r, a00 * r]];
            // gain K = -M_uu^-1 M_ux (M_ux[r][j] = m[j][u_r] in the upper triangle)
            let mut gain = [[0.0; NX]; NU];
            for j in 0..NX {
                let (x0, x1) = (m[j][u0], m[j][u1]);
                gain[0][j] = -(inv[0][0] * x0 + inv[0][1] * x1);
                gain[1][j] = -(inv[1][0] * x0 + inv[1][1] * x1);
            }
            for i in 0..NX {
                for j in i..NX {
                    let v = m[i][j] + m[i][u0] * gain[0][j] + m[i][u1] * gain[1][j];
                    s[i][j] = v;
                    s[j][i] = v;
                }
            }
            (l, dg) = ldl_psd(&s);
            self.pm[k] = ldlt(&l, &dg);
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
            let qk: &[f64; NXU] = q[NXU * k..].first_chunk().expect("q has 7N + 5 entries");
            let cn: &[f64; NX] = c[NX * (k + 1)..]
                .first_chunk()
                .expect("c has 5N + 5 entries");
            // t = P_{k+1} (cs c_{k+1}) + p_{k+1}; m = qs q_k + D' t
            let (p1, pm1) = (&self.p[k + 1], &self.pm[k + 1]);
            let mut t = [0.0; NX];
            for i in 0..NX {
                let mut v = p1[i];
                for j in 0..NX {
                    v += pm1[i][j] * (cs * cn[j]);
                }
                t[i] = v;
            }
            let mut m = [0.0; NXU];
            for a in 0..NXU {
                let mut v = qs * qk[a];
                for j in 0..NX {
                    v += d[j][a] * t[j];
                }
                m[a] = v;
            }
            let inv = &self.inv[k];
            let (mu0, mu1) = (m[NX], m[NX + 1]);
            self.kff[k] = [
                -(inv[0][0] * mu0 + inv[0][1] * mu1),
                -(inv[1][0] * mu0 + inv[1][1] * mu1),
            ];
            let g = &self.gain[k];
            let mut pk = [0.0; NX];
            for i in 0..NX {
                pk[i] = m[i] + g[0][i] * mu0 + g[1][i] * mu1;
            }
            self.p[k] = pk;
        }
        let mut x = [0.0; NX];
        for (i, v) in x.iter_mut().enumerate() {
            *v = cs * c[i];
        }
        for k in 0..=n {
            let o = NXU * k;
            z[o..o + NX].copy_from_slice(&x);
            let (pk, pv) = (&self.pm[k], &self.p[k]);
            let pik: &mut [f64; NX] = pi[NX * k..]
                .first_chunk_mut()
                .expect("pi has 5N + 5 entries");
            for i in 0..NX {
                let mut v = pv[i];
                for j in 0..NX {
                    v += pk[i][j] * x[j];
                }
                pik[i] = -v;
            }
            if k == n {
                break;
            }
            let g = &self.gain[k];
            let kf = &self.kff[k];
            let mut zk = [0.0; NXU];
            zk[..NX].copy_from_slice(&x);
            for r in 0..NU {
                let mut v = kf[r];
                for j in 0..NX {
                    v += g[r][j] * x[j];
                }
                zk[NX + r] = v;
            }
            z[o + NX] = zk[NX];
            z[o + NX + 1] = zk[NX + 1];
            let d = &dynamics[k];
            let cn = &c[NX * (k + 1)..NX * (k + 2)];
            for i in 0..NX {
                let mut v = cs * cn[i];
                for a in 0..NXU {
                    v += d[i][a] * zk[a];
                }
                x[i] = v;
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
    /// Per iteration: `1 / s_i`, `1 / lam_i` and the barrier diagonal
    /// `sum_i lam_i / s_i e_{var_i}` (length `7N + 5`).
    inv_s: Vec<f64>,
    inv_lam: Vec<f64>,
    bdiag: Vec<f64>,
    /// Per solve: `max(1, ||g||_inf)` and `max(1, ||b||_inf)` of the data.
    gscale: f64,
    bscale: f64,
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
    /// [`Start::Shifted`] solves that did not converge within
    /// `IpmSettings::shifted_max_iter` and were solved again from `Cold` (all solves;
    /// diagnostics).
    pub shifted_fallbacks: u64,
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
            inv_s: vec![1.0; nb],
            inv_lam: vec![1.0; nb],
            bdiag: vec![0.0; nz],
            gscale: 1.0,
            bscale: 1.0,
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
            shifted_fallbacks: 0,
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

    /// Solves `data` from `start`; the solution lands in `z`, `pi`, `lam`, `lg`. A
    /// [`Start::Shifted`] solve that has not converged to the full tolerance within
    /// `IpmSettings::shifted_max_iter` iterations is solved again from `Cold`
    /// (`iterations` counts both).
    pub fn solve(&mut self, data: &StageQp, start: Start) -> IpmStatus {
        let max_iter = self.settings.max_iter;
        if start != Start::Shifted {
            return self.solve_from(data, start, max_iter);
        }
        let st = self.solve_from(data, start, max_iter.min(self.settings.shifted_max_iter));
        let tol = self.settings.tol;
        let r = self.residuals;
        if st == IpmStatus::Solved && r.dual <= tol && r.primal <= tol && r.gap <= tol {
            return st;
        }
        self.shifted_fallbacks += 1;
        let first = self.iterations;
        let st = self.solve_from(data, Start::Cold, max_iter);
        self.iterations += first;
        st
    }

    /// [`RiccatiQp::solve`] without the fallback, stopping after `max_iter` iterations.
    fn solve_from(&mut self, data: &StageQp, start: Start, max_iter: u32) -> IpmStatus {
        if !self.fits(data) {
            return IpmStatus::Failed;
        }
        // a warm start needs a previous solution
        let start = match start {
            Start::Dual | Start::Primal if !self.has_solution => Start::Cold,
            s => s,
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
            if it >= max_iter || stalled {
                self.iterations = it;
                return self.finish_best();
            }
            it += 1;
            match self.iterate(data) {
                Some(alpha)
                    if it == 1
                        && matches!(start, Start::Dual | Start::Primal)
                        && alpha < self.settings.restart_below =>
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
        // the termination test's scales are fixed by the data
        let mut gmax: f64 = 1.0;
        for k in 0..=self.n {
            for a in 0..self.width(k) {
                gmax = gmax.max(data.grad[k][a].abs());
            }
        }
        let mut bmax: f64 = data.bound_rhs.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        if data.quad {
            bmax = bmax.max(data.quad_t2.abs());
        }
        bmax = data.x_init.iter().fold(bmax, |m, v| m.max(v.abs()));
        for c in &data.offset {
            bmax = c.iter().fold(bmax, |m, v| m.max(v.abs()));
        }
        self.gscale = gmax;
        self.bscale = bmax;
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
            Start::Cold | Start::Shifted => {
                let (s_min, mu0) = if start == Start::Cold {
                    (1.0, 1.0)
                } else {
                    (SHIFTED_SLACK_MIN, SHIFTED_MU0)
                };
                self.z.iter_mut().for_each(|v| *v = 0.0);
                self.pi.iter_mut().for_each(|v| *v = 0.0);
                for i in 0..self.s.len() {
                    let s = Self::slack(data, &self.z, i).max(s_min);
                    self.s[i] = s;
                    self.lam[i] = mu0 / s;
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
        // the objective, summed in the same order as `StageQp::objective`
        let mut f = 0.0;
        for i in 0..NX {
            self.re[i] = z[i] - data.x_init[i];
        }
        for k in 0..=n {
            let o = NXU * k;
            let pik: &[f64; NX] = pi[NX * k..].first_chunk().expect("5N + 5 costates");
            if k == n {
                let rd: &mut [f64; NX] = self.rd[o..].first_chunk_mut().expect("7N + 5");
                let zk: &[f64; NX] = z[o..].first_chunk().expect("7N + 5");
                f += stage_gradient(&data.hess[k], &data.grad[k], zk, rd);
                for a in 0..NX {
                    rd[a] += pik[a];
                }
                break;
            }
            let rd: &mut [f64; NXU] = self.rd[o..].first_chunk_mut().expect("7N + 5");
            let zk: &[f64; NXU + NX] = z[o..].first_chunk().expect("7N + 5");
            let zs: &[f64; NXU] = zk.first_chunk().expect("7 of 12");
            f += stage_gradient(&data.hess[k], &data.grad[k], zs, rd);
            let pin: &[f64; NX] = pi[NX * (k + 1)..].first_chunk().expect("5N + 5");
            let d = &data.dynamics[k];
            // rd_k += E_k' pi: + pi_k on the states, - D_k' pi_{k+1}
            let mut dtp = [0.0; NXU];
            for i in 0..NX {
                for a in 0..NXU {
                    dtp[a] += d[i][a] * pin[i];
                }
            }
            for a in 0..NX {
                rd[a] += pik[a];
            }
            for a in 0..NXU {
                rd[a] -= dtp[a];
            }
            // continuity: x_{k+1} - D_k z_k - c_k
            let re: &mut [f64; NX] = self.re[NX * (k + 1)..].first_chunk_mut().expect("5N + 5");
            for i in 0..NX {
                let mut v = 0.0;
                for a in 0..NXU {
                    v += d[i][a] * zs[a];
                }
                re[i] = zk[NXU + i] - v - data.offset[k][i];
            }
        }
        let rd = &mut self.rd[..];
        for ((((rp, &v), &sg), &rhs), (&s, &l)) in self
            .rp
            .iter_mut()
            .zip(&data.bound_var)
            .zip(&data.bound_sign)
            .zip(&data.bound_rhs)
            .zip(self.s.iter().zip(&self.lam))
        {
            rd[v] += sg * l;
            *rp = sg * z[v] - rhs + s;
        }
        let mut pmax = max_abs(&self.rp);
        let mut gap = dot(&self.s, &self.lam);
        if data.quad {
            let mut g = -data.quad_t2;
            for k in 0..=n {
                let o = NXU * k;
                g += if k < n {
                    quad_stage::<NXU>(
                        data,
                        k,
                        z,
                        self.lg,
                        &mut self.quad_y[k],
                        &mut self.ag[o..],
                        &mut self.rd[o..],
                    )
                } else {
                    quad_stage::<NX>(
                        data,
                        k,
                        z,
                        self.lg,
                        &mut self.quad_y[k],
                        &mut self.ag[o..],
                        &mut self.rd[o..],
                    )
                };
            }
            self.rpg = g + self.sg;
            pmax = pmax.max(self.rpg.abs());
            gap += self.sg * self.lg;
        }
        pmax = pmax.max(max_abs(&self.re));
        let dmax = max_abs(&self.rd);
        self.f_scale = f.abs().max(1.0);
        Residuals {
            dual: dmax / self.gscale,
            primal: pmax / self.bscale,
            gap: gap / f.abs().max(1.0),
        }
    }

    /// One Mehrotra predictor-corrector iteration; the step length, or None if the
    /// factorisation failed.
    fn iterate(&mut self, data: &StageQp) -> Option<f64> {
        let n = self.n;
        // reciprocals of the slacks and multipliers, the barrier diagonal lam / s
        self.bdiag.fill(0.0);
        for (is, &s) in self.inv_s.iter_mut().zip(&self.s) {
            *is = 1.0 / s;
        }
        for (il, &l) in self.inv_lam.iter_mut().zip(&self.lam) {
            *il = 1.0 / l;
        }
        let bdiag = &mut self.bdiag[..];
        let mut bmax = [0.0f64; LANES];
        for (i, ((&v, &is), &l)) in data
            .bound_var
            .iter()
            .zip(&self.inv_s)
            .zip(&self.lam)
            .enumerate()
        {
            let b = l * is;
            let m = &mut bmax[i % LANES];
            if b > *m {
                *m = b;
            }
            bdiag[v] += b;
        }
        let bmax = bmax.iter().fold(0.0f64, |a, &b| a.max(b));
        // modified Hessians
        let lg2 = 2.0 * self.lg;
        for k in 0..=n {
            let mut q = data.hess[k];
            if data.quad {
                let rtr = &self.rtr[k];
                for a in 0..NXU {
                    for b in 0..NXU {
                        q[a][b] += lg2 * rtr[a][b];
                    }
                }
            }
            for a in 0..self.width(k) {
                q[a][a] += self.bdiag[NXU * k + a];
            }
            self.fac.qm[k] = q;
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
        for ((rc, &s), &l) in self.rc.iter_mut().zip(&self.s).zip(&self.lam) {
            *rc = s * l;
        }
        self.rcg = self.sg * self.lg;
        self.direction(data, false);
        let a_aff = self.max_step(data.quad);
        let mut mu_aff = lanes_sum(
            self.s
                .iter()
                .zip(&self.ds)
                .zip(self.lam.iter().zip(&self.dl))
                .map(|((&s, &ds), (&l, &dl))| (s + a_aff * ds) * (l + a_aff * dl)),
        );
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
        for (((rc, &s), &l), (&ds, &dl)) in self
            .rc
            .iter_mut()
            .zip(&self.s)
            .zip(&self.lam)
            .zip(self.ds_aff.iter().zip(&self.dl_aff))
        {
            *rc = s * l + ds * dl - target;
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
        for (s, &d) in self.s.iter_mut().zip(&self.ds) {
            *s += alpha * d;
        }
        for (l, &d) in self.lam.iter_mut().zip(&self.dl) {
            *l += alpha * d;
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
        let qlin = &mut self.qlin[..];
        for (((&v, &sg), (&l, &rp)), (&rc, &is)) in data
            .bound_var
            .iter()
            .zip(&data.bound_sign)
            .zip(self.lam.iter().zip(&self.rp))
            .zip(self.rc.iter().zip(&self.inv_s))
        {
            qlin[v] += sg * (l * rp - rc) * is;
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
        let dz = &self.dz[..];
        for (((ds, dl), (&v, &sg)), ((&rp, &rc), (&l, &is))) in self
            .ds
            .iter_mut()
            .zip(self.dl.iter_mut())
            .zip(data.bound_var.iter().zip(&data.bound_sign))
            .zip(
                self.rp
                    .iter()
                    .zip(&self.rc)
                    .zip(self.lam.iter().zip(&self.inv_s)),
            )
        {
            let d = -rp - sg * dz[v];
            *ds = d;
            *dl = (-rc - l * d) * is;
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
        let (dz, dpi, qlin, re, ag) = (
            &self.dz[..],
            &self.dpi[..],
            &self.qlin[..],
            &self.re[..],
            &self.ag[..],
        );
        let (res_q, res_c) = (&mut self.res_q[..], &mut self.res_c[..]);
        for i in 0..NX {
            res_c[i] = -re[i] - dz[i];
        }
        for k in 0..=n {
            let o = NXU * k;
            let q = &self.fac.qm[k];
            let pik: &[f64; NX] = dpi[NX * k..].first_chunk().expect("5N + 5");
            if k == n {
                let zk: &[f64; NX] = dz[o..].first_chunk().expect("7N + 5");
                for a in 0..NX {
                    let mut v = 0.0;
                    for b in 0..NX {
                        v += q[a][b] * zk[b];
                    }
                    v += pik[a];
                    if data.quad {
                        v += adz * ag[o + a];
                    }
                    res_q[o + a] = -qlin[o + a] - v;
                }
                break;
            }
            let zk: &[f64; NXU + NX] = dz[o..].first_chunk().expect("7N + 5");
            let pin: &[f64; NX] = dpi[NX * (k + 1)..].first_chunk().expect("5N + 5");
            let d = &data.dynamics[k];
            let mut dtp = [0.0; NXU];
            for i in 0..NX {
                for a in 0..NXU {
                    dtp[a] += d[i][a] * pin[i];
                }
            }
            for a in 0..NXU {
                let mut v = 0.0;
                for b in 0..NXU {
                    v += q[a][b] * zk[b];
                }
                if a < NX {
                    v += pik[a];
                }
                v -= dtp[a];
                if data.quad {
                    v += adz * ag[o + a];
                }
                res_q[o + a] = -qlin[o + a] - v;
            }
            for i in 0..NX {
                let mut f = 0.0;
                for a in 0..NXU {
                    f += d[i][a] * zk[a];
                }
                res_c[NX * (k + 1) + i] = -re[NX * (k + 1) + i] - (zk[NXU + i] - f);
            }
        }
        let rmax = max_abs(res_q).max(max_abs(res_c));
        let smax = max_abs(qlin).max(max_abs(re));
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

    /// Largest step in (0, 1] keeping slacks and multipliers nonnegative:
    /// `1 / max(1, max_i -ds_i / s_i, max_i -dl_i / lam_i)` by the iteration's
    /// reciprocals (no division per row; `LANES` independent maxima).
    fn max_step(&self, quad: bool) -> f64 {
        let mut r = [1.0f64; LANES];
        let rows = self
            .ds
            .iter()
            .zip(&self.inv_s)
            .zip(self.dl.iter().zip(&self.inv_lam));
        for (i, ((&ds, &is), (&dl, &il))) in rows.enumerate() {
            let m = &mut r[i % LANES];
            let (a, b) = (-ds * is, -dl * il);
            if a > *m {
                *m = a;
            }
            if b > *m {
                *m = b;
            }
        }
        let mut r = r.iter().fold(1.0f64, |a, &b| a.max(b));
        if quad {
            r = r.max(-self.dsg / self.sg).max(-self.dlg / self.lg);
        }
        1.0 / r
    }
}

/// One stage of the QP's gradient at `z` (its first `W` entries, the stage's variables):
/// writes `rd[a] = (H z)[a] + g[a]` and returns the stage's objective
/// `z'(H z / 2 + g)`. Fixed width, so the loops unroll.
#[inline(always)]
fn stage_gradient<const W: usize>(
    h: &Mat7,
    g: &[f64; NXU],
    z: &[f64; W],
    rd: &mut [f64; W],
) -> f64 {
    let mut f = 0.0;
    for a in 0..W {
        let mut hz = 0.0;
        for b in 0..W {
            hz += h[a][b] * z[b];
        }
        rd[a] = hz + g[a];
        f += z[a] * (0.5 * hz + g[a]);
    }
    f
}

/// The quadratic constraint's terms of stage `k` (width `W`): `y = d_k + R_k z_k` into
/// `y`, `grad g = 2 R_k' y` into `ag`, `lg grad g` added to `rd`; returns `||y||^2`.
#[inline(always)]
fn quad_stage<const W: usize>(
    data: &StageQp,
    k: usize,
    z: &[f64],
    lg: f64,
    y: &mut [f64; NXU],
    ag: &mut [f64],
    rd: &mut [f64],
) -> f64 {
    let r = &data.quad_r[k];
    let zk: &[f64; W] = z[NXU * k..].first_chunk().expect("7N + 5");
    let (ag, rd): (&mut [f64; W], &mut [f64; W]) = (
        ag.first_chunk_mut().expect("7N + 5"),
        rd.first_chunk_mut().expect("7N + 5"),
    );
    let mut g = 0.0;
    for a in 0..W {
        let mut v = data.quad_d[k][a];
        for b in 0..W {
            v += r[a][b] * zk[b];
        }
        y[a] = v;
        g += v * v;
    }
    let mut rty = [0.0; W];
    for a in 0..W {
        for b in 0..W {
            rty[b] += r[a][b] * y[a];
        }
    }
    for b in 0..W {
        let v = 2.0 * rty[b];
        ag[b] = v;
        rd[b] += lg * v;
    }
    g
}

/// `L D L'` factors of a symmetric positive-semidefinite 5x5 matrix (`L` unit lower
/// triangular, `d >= 0`); a pivot that is not clearly positive (cancellation) gives
/// `d_j = 0` and a zero column below it. No square roots: one division per column.
#[inline]
fn ldl_psd(s: &Mat5) -> (Mat5, [f64; NX]) {
    let mut l = [[0.0; NX]; NX];
    let mut d = [0.0; NX];
    // w[i][m] = L[i][m] d[m]
    let mut w = [[0.0; NX]; NX];
    for j in 0..NX {
        let mut dj = s[j][j];
        for m in 0..j {
            dj -= w[j][m] * l[j][m];
        }
        l[j][j] = 1.0;
        if !(dj > 1e-13 * s[j][j].abs() && dj.is_finite()) {
            continue;
        }
        d[j] = dj;
        w[j][j] = dj;
        let r = 1.0 / dj;
        for i in j + 1..NX {
            let mut v = s[i][j];
            for m in 0..j {
                v -= w[i][m] * l[j][m];
            }
            w[i][j] = v;
            l[i][j] = v * r;
        }
    }
    (l, d)
}

/// `L diag(d) L'` (symmetric by construction).
#[inline]
fn ldlt(l: &Mat5, d: &[f64; NX]) -> Mat5 {
    let mut p = [[0.0; NX]; NX];
    for i in 0..NX {
        for j in 0..=i {
            let mut v = 0.0;
            for m in 0..=j {
                v += l[i][m] * d[m] * l[j][m];
            }
            p[i][j] = v;
            p[j][i] = v;
        }
    }
    p
}

/// Independent accumulators of the vector reductions: a sum or maximum over a long
/// vector is otherwise one chain of dependent additions (4 cycles each).
const LANES: usize = 4;

/// `a . b` with `LANES` partial sums.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    lanes_sum(a.iter().zip(b).map(|(x, y)| x * y))
}

/// The sum of `it` with `LANES` partial sums.
#[inline]
fn lanes_sum(it: impl Iterator<Item = f64>) -> f64 {
    let mut acc = [0.0; LANES];
    for (i, v) in it.enumerate() {
        acc[i % LANES] += v;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

/// `max_i |v_i|` (0 for an empty slice; NaN entries are ignored, as by `f64::max`).
fn max_abs(v: &[f64]) -> f64 {
    let mut acc = [0.0f64; LANES];
    for (i, x) in v.iter().enumerate() {
        let a = x.abs();
        let m = &mut acc[i % LANES];
        if a > *m {
            *m = a;
        }
    }
    acc.iter().fold(0.0f64, |a, &b| a.max(b))
}
