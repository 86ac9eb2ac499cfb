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
//! side of the same factorisation, solved in the predictor's sweep), `dz = y1 - beta
//! y2`. The equality multipliers are
//! the Riccati costates `pi_k = -(P_k x_k + p_k)`.
//!
//! The recursion is kept in factored form (`P_k = L_k D_k L_k'`, a positive-semidefinite
//! LDL' of each Schur complement, pivots lost to cancellation clamped to 0; the
//! square-root form without its square roots), so `P_k` and `M` stay PSD however large
//! the barrier terms `lam/s` of active state bounds grow;
//! the corrector direction is then iteratively refined (up to 3 steps, kept only while
//! the residual of the full Newton system falls, and only while that residual is above
//! a hundredth of the termination tolerances) because those Schur complements cancel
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
//! collapsing, a failed factorisation, or no residual halving over 10 iterations: the
//! stall test of `ipm::end`): the solver returns to the best iterate seen
//! and accepts it at reduced tolerances (`0.1 sqrt(tol)`, gap `0.05 sqrt(tol)`: 1e-4 and
//! 5e-5 at tol 1e-6, like clarabel's "almost solved"); otherwise a primal residual above
//! them is reported as [`SubproblemStatus::Infeasible`] and anything else as
//! [`SubproblemStatus::Failed`].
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
//!
//! # Files
//! [`stage`]: the problem data and its per-stage kernels; [`factor`]: the Riccati
//! recursion in factored form; [`ipm`]: the predictor-corrector iteration (`ipm/end.rs`:
//! the stall test and the classification of the end).

// dense stage-block linear algebra: index loops are the clearest form
#![allow(clippy::needless_range_loop)]

use crate::model::{NX, NXU};

mod factor;
mod ipm;
mod stage;

#[cfg(test)]
mod tests;

#[cfg(test)]
pub(crate) use super::subproblem::SubproblemStatus;
pub(crate) use ipm::{RiccatiQp, WarmState};
pub(crate) use stage::StageQp;

/// A 7x7 stage block (the last stage uses its top-left 5x5).
pub(crate) type Mat7 = [[f64; NXU]; NXU];
type Mat5 = [[f64; NX]; NX];

/// Fraction to the boundary.
const TAU: f64 = 0.995;

/// Iterative refinement of a Newton direction stops once the residual of its linear
/// system is below this fraction of the right-hand side's largest entry.
const REFINE_TOL: f64 = 1e-15;

/// ... or once that residual is below this fraction of the termination test's
/// tolerances (`tol max(1, ||g||_inf)` on the stationarity rows, `tol max(1,
/// ||b||_inf)` on the equalities): the step's new residuals are then set by the
/// iteration, not by the linear solve. Closed loop (`sqp_profile`, paper case 3, 100
/// warm cycles) this skipped 57 % of the refinement steps (13,731 -> 5,874 in 12,000
/// interior-point iterations) with every iteration count unchanged.
const REFINE_FRAC: f64 = 1e-2;

/// Where an interior-point solve starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Start {
    /// `z = 0`, slacks and multipliers from a fixed heuristic.
    Cold,
    /// `z = 0` with a smaller barrier parameter on the box rows than `Cold`: slacks
    /// `max(slack, SHIFTED_SLACK_MIN)`, multipliers `SHIFTED_MU0 / slack` (the
    /// quadratic constraint as `Cold`). For a subproblem at a point near a solution
    /// (the first one after a shift), whose step is small and whose box multipliers
    /// are mostly 0: see [`SHIFTED_MU0`]. Needs no previous solve; with one (and
    /// `IpmSettings::shifted_warm`) the workspace's multipliers (the previous solve's,
    /// shifted along by the caller) are floors: `lam_i = max(SHIFTED_MU0 / s_i,
    /// lam_i)`, the quadratic constraint's `lam_g = max(lam_g, SHIFTED_MU0 / max(1,
    /// -g(0)))` with `s_g = max(-g(0), SHIFTED_MU0 / lam_g)`. The equality multipliers
    /// start at 0 (a full Newton step sets them whatever their start).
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
    /// [`Start::Shifted`] with a previous solution in the workspace: its multipliers
    /// (box rows and the quadratic constraint) are floors of the start's.
    pub shifted_warm: bool,
    /// End a solve none of whose residuals has halved over `STALL_WINDOW` (10) iterations
    /// as at the iteration limit (see `ipm::end::StallWatch`).
    pub stall_test: bool,
}

/// The push factor of a warm restart (see `IpmSettings::restart_below`).
pub(crate) const WARM_RESTART_FACTOR: f64 = 100.0;

/// `IpmSettings::restart_below` that was tried for the SQP's subproblems (not used:
/// the SQP runs with 0). After a shift, a bound that became active on the new map but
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

/// Independent accumulators of the vector reductions: a sum or maximum over a long
/// vector is otherwise one chain of dependent additions (4 cycles each).
const LANES: usize = 4;

/// `a . b` with `LANES` partial sums (entry `i` into sum `i % LANES`, in order).
#[inline(always)]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    lanes_sum(n, |i| a[i] * b[i])
}

/// `sum_i f(i)` over `0..n` with `LANES` partial sums: `f(i)` goes into sum `i % LANES`
/// (whole blocks of `LANES` first, so the loop vectorises; the same order as a plain
/// `acc[i % LANES] += f(i)`).
#[inline(always)]
fn lanes_sum(n: usize, f: impl Fn(usize) -> f64) -> f64 {
    let mut acc = [0.0; LANES];
    let whole = n - n % LANES;
    for q in (0..whole).step_by(LANES) {
        for (j, a) in acc.iter_mut().enumerate() {
            *a += f(q + j);
        }
    }
    for (j, i) in (whole..n).enumerate() {
        acc[j] += f(i);
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

/// The `LANES` partial maxima of `init` and `f(i)`, `i` in `0..n` (`f(i)` into maximum
/// `i % LANES`; NaN values are ignored).
#[inline(always)]
fn lanes_max(n: usize, init: f64, f: impl Fn(usize) -> f64) -> [f64; LANES] {
    let mut acc = [init; LANES];
    let whole = n - n % LANES;
    for q in (0..whole).step_by(LANES) {
        for (j, m) in acc.iter_mut().enumerate() {
            let a = f(q + j);
            if a > *m {
                *m = a;
            }
        }
    }
    for (j, i) in (whole..n).enumerate() {
        let a = f(i);
        if a > acc[j] {
            acc[j] = a;
        }
    }
    acc
}

/// `max_i |v_i|` (0 for an empty slice; NaN entries are ignored, as by `f64::max`).
#[inline(always)]
fn max_abs(v: &[f64]) -> f64 {
    lanes_max(v.len(), 0.0, |i| v[i].abs())
        .iter()
        .fold(0.0f64, |a, &b| a.max(b))
}
