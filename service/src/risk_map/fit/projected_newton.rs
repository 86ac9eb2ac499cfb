//! Projected Newton (Bertsekas 1982): a Newton step on the free variables by
//! preconditioned CG, a scaled gradient step on the epsilon-active set, and an Armijo
//! search along the projection arc (see [`super::line_search`]).

// Index loops mirror the formulas; `!(a > b)` deliberately treats NaN as invalid.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use super::FitStatus;
use super::line_search::accept_trial;
use super::problem::{Limits, Outcome, Problem};
use super::settings::FitPreconditioner;
use super::simd::simd_pair;
use super::vector::{lanes8, max_of, objective};
use super::work::Work;

/// Relative round-off level of the coefficients: a trial entry within `ROUND_OFF *
/// max(c)` of the Newton point counts as unprojected (BENCHMARKS.md, the exact path).
pub(crate) const ROUND_OFF: f64 = 1e-12;

/// CG stops when its residual (2-norm) is below this fraction of the KKT tolerance
/// (in gradient units), or below the forcing term [`forcing`] times the start.
const PCG_TOLERANCE_FRACTION: f64 = 0.3;

/// CG also stops when its residual's max norm is below this fraction of the KKT
/// tolerance (in gradient units): the KKT residual is a max norm, and the free
/// gradient after a full step is the residual, so the 2-norm floor above over-solves
/// (by up to sqrt(n)); 0.8 leaves a fifth of the tolerance for the f32 products'
/// rounding (0.5 ended the bench's refits at 0.34 x the tolerance, a CG iteration
/// more for the same Newton steps; the f64 confirmation still decides).
const PCG_MAX_NORM_FRACTION: f64 = 0.8;

/// Below this relative KKT residual a Newton step is solved to the tolerance's floors
/// (forcing 0): the active set is nearly settled there, and an inexact step ended
/// 1e-6-1e-4 short of the tolerance, so most refits took one more Newton step (a
/// free-set pass, refactorisation, line search and 3-4 CG of its own; BENCHMARKS.md,
/// session 22).
const FULL_STEP_BELOW: f64 = 2e-2;

/// Inexact-Newton forcing term eta(kkt) = kkt^1.5 in [1e-6, 0.1] (relative CG
/// residual; superlinear convergence of order 1.5, measured best in BENCHMARKS.md),
/// 0 below [`FULL_STEP_BELOW`].
fn forcing(kkt: f64) -> f64 {
    if kkt < FULL_STEP_BELOW {
        0.0
    } else {
        (kkt * kkt.sqrt()).clamp(1e-6, 0.1)
    }
}

/// What carries over from one Newton step to the next.
struct Steps {
    /// The last step kept the zero pattern of c and was a full unprojected Newton
    /// step: the active set is settled, so solve the free system to the tolerance.
    settled: bool,
    /// The preconditioner's factors are those of the free set in `w.mask`.
    factored: bool,
    /// `w.band` and `w.band_x` hold the factors of the free set `w.fmask`.
    have_factors: bool,
    /// `w.hc` is H c by an f64 product (not summed from the CG's f32 products).
    hc_exact: bool,
}

impl Problem<'_> {
    simd_pair! {
        /// Projected Newton from `c` (the solution out).
        pub(crate) fn projected_newton / projected_newton_avx2(
            &self,
            w: &mut Work,
            c: &mut [f64],
            lim: &Limits,
        ) -> Outcome = plain projected_newton_body if h.simd
    }

    #[inline(always)]
    fn projected_newton_body(&self, w: &mut Work, c: &mut [f64], lim: &Limits) -> Outcome {
        let n = c.len();
        let scale = self.kkt_scale();
        let single = self.single_precision();
        let mut f = self.newton_start(w, c, single);
        let status;
        let (mut it, mut cg_total) = (0, 0);
        let mut st = Steps {
            settled: false,
            factored: false,
            have_factors: false,
            hc_exact: true,
        };
        let mut last;
        loop {
            let (pg, eps, cmax) = gradient_pass(c, &w.hc, self.rhs, &mut w.grad);

            let kkt = pg / scale;
            last = (f, kkt);
            if !kkt.is_finite() || !f.is_finite() {
                status = FitStatus::NumericalError;
                break;
            }
            if kkt <= lim.tol && !st.hc_exact {
                // H c was summed from f32 products: confirm with an f64 one (H is cold
                // after the f32 CG: the upper half's product reads half of it).
                self.h
                    .apply_upper(&mut w.products, &mut w.padded, &mut w.ypad, c, &mut w.hc);
                f = objective(c, &w.hc, self.rhs, self.zz);
                st.hc_exact = true;
                continue;
            }
            if kkt <= lim.tol {
                status = FitStatus::Converged;
                break;
            }
            if let Some(s) = lim.stop(it) {
                status = s;
                break;
            }
            // epsilon-active set: c_i <= eps and g_i >= 0; the free set F is the rest
            // (where H_ii > 0), as a 0/1 mask (see [`free_set_pass`] for g_i = 0).
            let eps = eps.min(1e-3 * (1.0 + cmax));
            // Round-off level of the coefficients (see [`ROUND_OFF`]).
            let tiny = ROUND_OFF * cmax;
            cg_total += self.newton_direction(w, c, &mut st, kkt, eps, lim, scale);
            let mut search = self.armijo(w, c, f, tiny);
            if !search.accepted {
                search.f = self.gradient_step(w, c, n);
                search.by_product = true;
            }
            f = search.f;
            // H trial is exact if it is an f64 product or summed from f64 CG products.
            st.hc_exact = search.by_product || (st.hc_exact && !single);
            let same_pattern = accept_trial(c, &w.trial);
            st.settled = search.accepted && search.unprojected && same_pattern;
            std::mem::swap(&mut w.hc, &mut w.htrial);
            it += 1;
        }
        Outcome {
            status,
            iterations: it,
            cg_iterations: cg_total,
            hc_current: true,
            objective: last.0,
            kkt_residual: last.1,
        }
    }

    /// The start: the diagonal (and the line blocks) of H, the lumped guess of a cold
    /// start, `w.hc = H c` (and H in f32 if `single`); returns J(c).
    #[inline(always)]
    fn newton_start(&self, w: &mut Work, c: &mut [f64], single: bool) -> f64 {
        self.h.inverse_diagonal(&mut w.inv_diag, &mut w.isd);
        if self.settings.preconditioner != FitPreconditioner::Jacobi {
            self.h.gather_lines(&mut w.hl);
        }
        let cold = c.iter().all(|&v| v == 0.0);
        if cold && self.settings.lumped_start {
            self.lumped_guess(c);
        }
        if single && w.hc_fused && !cold {
            // The assembly did the pass below for these c (see `RiskMapFitter::fit`).
            w.products += 1;
        } else if single {
            // H c, and H rounded to f32 for the CG, in one pass over H.
            w.product_rounding(self.h, c);
        } else {
            self.h
                .apply(&mut w.products, &mut w.padded, c, None, &mut w.hc);
        }
        let mut f = objective(c, &w.hc, self.rhs, self.zz);
        if cold && !(f < 0.5 * self.zz) {
            // The guess did not lower J(0) = z^T z / 2: start from 0 after all.
            c.fill(0.0);
            w.hc.fill(0.0);
            f = 0.5 * self.zz;
        }
        f
    }

    /// The free set at `c` (epsilon-active set `eps`) and the Newton direction on it,
    /// `H_FF d_F = -g_F` by PCG into `w.dir` (with `H d_F` in `w.hd`); returns the CG
    /// iterations.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn newton_direction(
        &self,
        w: &mut Work,
        c: &[f64],
        st: &mut Steps,
        kkt: f64,
        eps: f64,
        lim: &Limits,
        scale: f64,
    ) -> usize {
        // The CG's start residual r = -g_F as well.
        let (nfree, ndiff, r0) = free_set_pass(c, &w.grad, &w.inv_diag, eps, &mut w.mask, &mut w.r);
        let changed = !st.factored || ndiff > 0;
        // Newton direction on the free set: H_FF d_F = -g_F (inexact, forcing eta).
        let eta = if st.settled { 0.0 } else { forcing(kkt) };
        // No need to solve beyond the KKT tolerance: the free gradient after a
        // full step is the CG residual, so stop once it is a fraction of it.
        let floor = PCG_TOLERANCE_FRACTION * lim.tol * scale;
        if nfree > 0 {
            // The factors depend on the free set only: refactor when it changed.
            st.factored = true;
            if changed && self.settings.preconditioner != FitPreconditioner::Jacobi {
                // Partial once factors of an earlier free set exist.
                self.refactor(w, st.have_factors);
                st.have_factors = true;
            }
            let floor_max = PCG_MAX_NORM_FRACTION * lim.tol * scale;
            self.pcg(w, r0, eta, floor, floor_max)
        } else {
            st.factored = false;
            w.dir.fill(0.0);
            w.hd.fill(0.0);
            0
        }
    }

    /// The fallback when the search failed: a projected gradient step 1/L (always a
    /// descent) into `w.trial`, `w.htrial`; returns its J.
    #[inline(always)]
    fn gradient_step(&self, w: &mut Work, c: &[f64], n: usize) -> f64 {
        let gamma = 1.0 / self.h.gershgorin();
        for i in 0..n {
            w.trial[i] = (c[i] - gamma * w.grad[i]).max(0.0);
        }
        self.h.apply(
            &mut w.products,
            &mut w.padded,
            &w.trial,
            None,
            &mut w.htrial,
        );
        objective(&w.trial, &w.htrial, self.rhs, self.zz)
    }

    /// The lumped quasi-interpolant `c_i = max(0, b_i / sum_j H_ij)` (for a constant
    /// risk v over the support it gives about v).
    #[inline(always)]
    fn lumped_guess(&self, c: &mut [f64]) {
        c.fill(0.0);
        let h = self.h;
        for (line, out) in h
            .dia
            .chunks_exact(h.ss * h.n2)
            .zip(c.chunks_exact_mut(h.n2))
        {
            for plane in line.chunks_exact(h.n2) {
                for (s, v) in out.iter_mut().zip(plane) {
                    *s += v;
                }
            }
        }
        for (ci, b) in c.iter_mut().zip(self.rhs) {
            *ci = if *ci > 0.0 { (b / *ci).max(0.0) } else { 0.0 };
        }
    }
}

/// The free set of a Newton step: entry i is free unless `c_i <= eps` and `g_i >= 0`
/// (epsilon-active), and only where `H_ii > 0` (`inv_diag > 0`); written into `mask`
/// (1.0 / 0.0) with the CG's start residual `r = -g_F`. Returns the free count, the
/// number of entries whose mask changed and `r . r`.
///
/// `g_i = 0` at `c_i = 0` is active (Bertsekas's rule frees it): the zero-risk region's
/// coefficients, at 0 with their neighbours and data, have exactly that gradient, and
/// freeing them let the Newton step ring through the region (half up, half projected),
/// the next step zero them again (BENCHMARKS.md, session 19).
#[inline(always)]
fn free_set_pass(
    c: &[f64],
    g: &[f64],
    inv_diag: &[f64],
    eps: f64,
    mask: &mut [f64],
    r: &mut [f64],
) -> (usize, usize, f64) {
    let (mut nf, mut nc, mut rr) = ([0.0; 8], [0.0; 8], [0.0; 8]);
    lanes8!(
        c.len(),
        [cv = c, gv = g, d = inv_diag],
        [m = mask, rv = r],
        |l, valid| {
            let active = cv[l] <= eps && gv[l] >= 0.0;
            let v = if !active && d[l] > 0.0 { 1.0 } else { 0.0 };
            nc[l] += if m[l] != v { 1.0 } else { 0.0 };
            nf[l] += v;
            m[l] = v;
            rv[l] = -gv[l] * v;
            rr[l] += rv[l] * rv[l];
            let _ = valid;
        }
    );
    let sum = |v: [f64; 8]| v.iter().sum::<f64>();
    (sum(nf) as usize, sum(nc) as usize, sum(rr))
}

/// `grad = H c - A^T z`; returns the max norm of the projected gradient, the largest
/// `|c - P(c - grad)|` and the largest coefficient.
#[inline(always)]
fn gradient_pass(c: &[f64], hc: &[f64], b: &[f64], grad: &mut [f64]) -> (f64, f64, f64) {
    let mut m = [[0.0_f64; 8]; 3];
    lanes8!(c.len(), [cv = c, h = hc, bv = b], [g = grad], |l, _v| {
        g[l] = h[l] - bv[l];
        let pg = if cv[l] > 0.0 || g[l] < 0.0 { g[l] } else { 0.0 };
        let t = cv[l] - g[l];
        let step = cv[l] - if t > 0.0 { t } else { 0.0 };
        m[0][l] = max_of(m[0][l], pg.abs());
        m[1][l] = max_of(m[1][l], step.abs());
        m[2][l] = max_of(m[2][l], cv[l]);
    });
    let red = |v: [f64; 8]| v.iter().fold(0.0_f64, |a, &x| max_of(a, x));
    (red(m[0]), red(m[1]), red(m[2]))
}
