//! OCP2's risk budget (21) in the subproblem: the Gauss-Newton model of J1, block by
//! block, `||r_k + J_k d||^2 = ||d_k + R_k d||^2 + perp_k` with `R_k'R_k = J_k'J_k`
//! (7x7, or 5x5 for the final node), from the block's Gram sums in one pass over its
//! residual rows and a Cholesky factorisation of the Gram matrix.
//!
//! A Householder QR of `J_k` gives the same model; it was replaced because its column
//! steps depend on each other and it took 8.7 % of the moving warm cycle's time
//! (`sqp_profile`), for a model whose only use is the value, gradient and Hessian of a
//! quadratic form: the Gram matrix carries all of them, and its rounding (`eps
//! ||J_k||^2`) is far below the budget's `epsilon`.

use super::{Layout, Linearised};
use crate::model::NXU;

/// A Cholesky pivot at or below this fraction of the Gram matrix's largest diagonal
/// entry is a direction `J_k` does not see (a rank-deficient block, e.g. fewer rows than
/// columns): its row of `R_k` is 0, and the linear term along it (at most `||r_k||`
/// times that direction's `||J_k v||`, below `1e-6 ||J_k|| ||r_k||`) goes into `perp_k`.
/// At this size the pivots' own rounding (`~ eps ||J_k||^2`) is 100 times smaller.
const PIVOT_REL: f64 = 1e-12;

/// Gram sums at or below this (the squares of entries near 1e-140) are recomputed from
/// rows scaled by a power of two: below about 1e-292 the squares lose their precision
/// as subnormals (on free road, the CommonRoad cut-in scene, J1* = 1e-20, the fitted
/// map's risk is ~1e-160 along most of the path).
const GRAM_TINY: f64 = 1e-280;

/// One block's Gram sums: the upper triangle of `J_k'J_k`, `c J_k'r_k` and `r_k'r_k`.
#[derive(Debug, Clone, Copy)]
pub(super) struct Gram {
    pub jtj: [[f64; NXU]; NXU],
    pub jtr: [f64; NXU],
    pub rr: f64,
}

/// The Gram sums of the rows `jr`, `r` (all 7 columns), with `J'r` times `c` (OCP1's
/// gradient uses `c = 2`; the doubling is exact): row by row into fixed-size
/// accumulators, so the 36 sums are independent (no chain of additions).
#[inline(always)]
pub(super) fn gram(jr: &[[f64; NXU]], r: &[f64], c: f64) -> Gram {
    let mut jtj = [[0.0; NXU]; NXU];
    let mut jtr = [0.0; NXU];
    let mut rr = 0.0;
    for (j, &r) in jr.iter().zip(r) {
        for a in 0..NXU {
            for b in a..NXU {
                jtj[a][b] += j[a] * j[b];
            }
            jtr[a] += c * j[a] * r;
        }
        rr += r * r;
    }
    Gram { jtj, jtr, rr }
}

/// [`gram`] compiled for AVX2 where the CPU has it (bit-identical: the same operations
/// in wider vectors, see [`crate::model::avx2`]).
pub(super) fn gram_fast(jr: &[[f64; NXU]], r: &[f64], c: f64) -> Gram {
    #[cfg(target_arch = "x86_64")]
    if crate::model::avx2() {
        // SAFETY: the CPU has AVX2.
        return unsafe { gram_avx2(jr, r, c) };
    }
    gram(jr, r, c)
}

/// [`gram`] compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn gram_avx2(jr: &[[f64; NXU]], r: &[f64], c: f64) -> Gram {
    gram(jr, r, c)
}

/// One block's model: `R_k` (upper triangular, first `width` rows and columns), `d_k`
/// and `perp_k`.
pub(crate) type BlockModel = ([[f64; NXU]; NXU], [f64; NXU], f64);

/// The budget model of one block's rows (`jr`, `r`; first `width` columns): see the
/// module docs. Blocks whose squares would be subnormal are scaled by a power of two
/// first (exact), and the result scaled back; a NaN or infinite entry gives a NaN
/// `R_k` (the subproblem's factorisation then fails, as for any NaN data).
pub(crate) fn block_model(jr: &[[f64; NXU]], r: &[f64], width: usize) -> BlockModel {
    let g = gram_fast(jr, r, 1.0);
    let big = (0..width).fold(g.rr, |m, a| m.max(g.jtj[a][a]));
    if big > GRAM_TINY && big.is_finite() {
        return cholesky(&g, width);
    }
    let entry_max = jr
        .iter()
        .zip(r)
        .map(|(row, &ri)| row[..width].iter().fold(ri.abs(), |m, x| m.max(x.abs())))
        .fold(0.0f64, f64::max);
    if entry_max < f64::MIN_POSITIVE {
        // zero or subnormal entries: their squares' sum is below 1e-600, no model
        return cholesky(&g, width);
    }
    if !entry_max.is_finite() {
        let mut rk = [[0.0; NXU]; NXU];
        rk[0][0] = f64::NAN;
        return (rk, [0.0; NXU], 0.0);
    }
    // 2^-e with 2^e at or above the largest entry: exact, entries then in (0.5, 1]
    let sc = 2f64.powi(-(entry_max.log2().ceil() as i32));
    let scaled = gram_scaled(jr, r, sc);
    let (mut rk, mut d, perp) = cholesky(&scaled, width);
    for (row, di) in rk.iter_mut().zip(d.iter_mut()) {
        row.iter_mut().for_each(|v| *v /= sc);
        *di /= sc;
    }
    (rk, d, perp / (sc * sc))
}

/// [`gram`] of the rows times `sc` (a power of two: exact unless it underflows); only
/// for the rare blocks of [`GRAM_TINY`], so not vectorised.
fn gram_scaled(jr: &[[f64; NXU]], r: &[f64], sc: f64) -> Gram {
    let mut jtj = [[0.0; NXU]; NXU];
    let mut jtr = [0.0; NXU];
    let mut rr = 0.0;
    for (row, &ri) in jr.iter().zip(r) {
        let (j, ri) = (row.map(|v| v * sc), ri * sc);
        for a in 0..NXU {
            for b in a..NXU {
                jtj[a][b] += j[a] * j[b];
            }
            jtr[a] += j[a] * ri;
        }
        rr += ri * ri;
    }
    Gram { jtj, jtr, rr }
}

/// `R` with `R'R = J'J` (positive-semidefinite Cholesky: pivots at or below
/// [`PIVOT_REL`] of the largest diagonal give zero rows), `d = R^-T J'r` on the kept
/// rows, and `perp = max(0, r'r - d'd)`.
fn cholesky(g: &Gram, width: usize) -> BlockModel {
    let mut rk = [[0.0; NXU]; NXU];
    let mut d = [0.0; NXU];
    if g.jtj.iter().flatten().chain(&g.jtr).any(|v| !v.is_finite()) || !g.rr.is_finite() {
        rk[0][0] = f64::NAN;
        return (rk, d, 0.0);
    }
    let dmax = (0..width).fold(0.0f64, |m, a| m.max(g.jtj[a][a]));
    let floor = PIVOT_REL * dmax;
    for i in 0..width {
        let p = g.jtj[i][i] - (0..i).map(|k| rk[k][i] * rk[k][i]).sum::<f64>();
        if p.is_nan() || p <= floor {
            continue;
        }
        let rii = p.sqrt();
        rk[i][i] = rii;
        for c in i + 1..width {
            let s = g.jtj[i][c] - (0..i).map(|k| rk[k][i] * rk[k][c]).sum::<f64>();
            rk[i][c] = s / rii;
        }
        d[i] = (g.jtr[i] - (0..i).map(|k| rk[k][i] * d[k]).sum::<f64>()) / rii;
    }
    let dd: f64 = d.iter().map(|x| x * x).sum();
    (rk, d, (g.rr - dd).max(0.0))
}

/// OCP2's budget: every block of the linearisation to its model, handed to `put` as
/// `(k, width, R_k, d_k)`; returns the cone's right-hand side `t` (see the module docs
/// of [`super`]).
pub(super) fn budget_blocks(
    layout: &Layout,
    at: &Linearised<'_>,
    mut put: impl FnMut(usize, usize, &[[f64; NXU]; NXU], &[f64; NXU]),
) -> f64 {
    let mut perp2 = 0.0;
    for k in 0..=layout.n {
        let width = layout.width(k);
        let rows = layout.block_rows(k, at.lin.residuals_per_sample());
        let (rk, d, pp) = block_model(&at.lin.jr[rows.clone()], &at.lin.r[rows], width);
        perp2 += pp;
        put(k, width, &rk, &d);
    }
    // tightened by tol_feas so that the converged J1 is <= J1* + eps itself
    let tight = (at.budget - at.tol_feas).max(0.5 * at.budget);
    (tight - perp2).max(0.0).sqrt()
}
