//! The Armijo search of projected Newton along the projection arc `P(c + alpha d)`,
//! with `H trial` summed from `H c + alpha H d_F` where the trial point allows it.

// Index loops mirror the formulas.
#![allow(clippy::needless_range_loop)]

use super::normal_matrix::NormalMatrix;
use super::problem::Problem;
use super::vector::{arr, lanes8, objective};
use super::work::{SPARSE_TRIAL_FRACTION, Work};

/// How an Armijo search ended.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Search {
    /// J at the accepted trial point (the start's J if none was accepted).
    pub(crate) f: f64,
    /// A trial point was accepted (in `w.trial`, `H trial` in `w.htrial`).
    pub(crate) accepted: bool,
    /// The last trial point was `c + d` up to round-off (no entry projected).
    pub(crate) unprojected: bool,
    /// Some trial's `H trial` came from an f64 product.
    pub(crate) by_product: bool,
}

impl Problem<'_> {
    /// Armijo search along the projection arc from `c` (J(c) = `f`) in the direction
    /// `w.dir` (the first trial point also completes the direction: a scaled gradient
    /// step on the active set); `tiny` is the round-off level of the coefficients.
    #[inline(always)]
    pub(crate) fn armijo(&self, w: &mut Work, c: &[f64], mut f: f64, tiny: f64) -> Search {
        let mut alpha = 1.0;
        let mut accepted = false;
        let mut unprojected = false;
        let mut by_product = false;
        let mut rounded = false;
        for k in 0..40 {
            // The first trial point also sums J(trial) as if H trial = H c + H d_F
            // (valid if it is exact).
            let (decrease, exact, f_sum) = if k == 0 {
                first_trial_point(
                    c,
                    &mut w.dir,
                    &w.grad,
                    &w.mask,
                    &w.inv_diag,
                    tiny,
                    &mut w.trial,
                    [&w.hc, &w.hd, self.rhs],
                    &mut w.htrial,
                )
            } else {
                let (d, e) = trial_point(c, &w.dir, &w.grad, &w.mask, alpha, tiny, &mut w.trial);
                (d, e, f64::NAN)
            };
            // The trial point is c + d exactly (no bound hit on the free set, the
            // active entries stay at 0): then H trial = H c + H d_F, with H d_F
            // summed by the CG, and no product is needed.
            let f_trial = if exact && k == 0 {
                f_sum + 0.5 * self.zz
            } else if exact {
                objective_of_sum(&w.trial, &w.hc, &w.hd, self.rhs, self.zz, &mut w.htrial)
            } else if self.h.sparse_trial_product(w, c, alpha, tiny) {
                objective(&w.trial, &w.htrial, self.rhs, self.zz)
            } else if let Some(f32_trial) = self.trial_product32(w, f, decrease) {
                rounded = true;
                f32_trial
            } else {
                self.h.apply(
                    &mut w.products,
                    &mut w.padded,
                    &w.trial,
                    None,
                    &mut w.htrial,
                );
                by_product = true;
                objective(&w.trial, &w.htrial, self.rhs, self.zz)
            };
            unprojected = exact;
            if f_trial <= f + 1e-4 * decrease && decrease <= 0.0 {
                accepted = true;
                f = f_trial;
                break;
            }
            alpha *= 0.5;
        }
        Search {
            f,
            accepted,
            unprojected,
            by_product: by_product && !rounded,
        }
    }

    /// J(trial) with `H trial` by an f32 product (into `w.htrial`), when the CG's
    /// products are f32 and the trial's directional decrease is large enough that f32
    /// rounding (~1e-7 J) cannot decide the Armijo test: an f64 product costs ~4x an
    /// f32 one here. `None` (nothing decided) otherwise or if f32 overflows.
    #[inline(always)]
    fn trial_product32(&self, w: &mut Work, f: f64, decrease: f64) -> Option<f64> {
        if !(self.single_precision() && -decrease > F32_TRIAL_DECREASE * f.abs()) {
            return None;
        }
        self.h.pad32(&mut w.padded32, &w.trial);
        self.h
            .product32_padded(&mut w.products, &w.h32, &w.padded32, &mut w.htrial);
        let ft = objective(&w.trial, &w.htrial, self.rhs, self.zz);
        ft.is_finite().then_some(ft)
    }
}

/// A line-search trial's `H trial` may be an f32 product while its directional
/// decrease exceeds this fraction of J (far from the solution; see
/// [`Problem::trial_product32`]).
const F32_TRIAL_DECREASE: f64 = 1e-3;

impl NormalMatrix {
    /// `H trial` without a product when the trial point `P(c + alpha d)` differs from
    /// `c + alpha d_F` (d_F = d on the free set) in few entries (the projected ones
    /// and the moved active ones): `H trial = H c + alpha H d_F + H delta`, with
    /// `H d_F` summed by the CG and `H delta` added column by column (H is stored
    /// exactly symmetric, so column q is row q's stencil). Writes `w.htrial`; returns
    /// false (nothing written) if more than [`SPARSE_TRIAL_FRACTION`] of the entries
    /// differ, where a product is cheaper.
    #[inline(always)]
    pub(crate) fn sparse_trial_product(
        &self,
        w: &mut Work,
        c: &[f64],
        alpha: f64,
        tiny: f64,
    ) -> bool {
        let n = c.len();
        let limit = (n as f64 * SPARSE_TRIAL_FRACTION) as usize;
        w.delta.clear();
        // Eight entries at a time: `H c + alpha H d_F` and the deviations, then the
        // (rare) deviating entries one by one.
        let (mask, dir, trial) = (&w.mask[..n], &w.dir[..n], &w.trial[..n]);
        let (hc, hd, ht) = (&w.hc[..n], &w.hd[..n], &mut w.htrial[..n]);
        for i0 in (0..n).step_by(8) {
            let len = 8.min(n - i0);
            let mut dev = [0.0; 8];
            if len == 8 {
                let (m, di, t, cv) = (
                    arr(&mask[i0..]),
                    arr(&dir[i0..]),
                    arr(&trial[i0..]),
                    arr(&c[i0..]),
                );
                let (h, hdv) = (arr(&hc[i0..]), arr(&hd[i0..]));
                let mut o = [0.0; 8];
                for l in 0..8 {
                    let base = if m[l] > 0.0 {
                        cv[l] + alpha * di[l]
                    } else {
                        cv[l]
                    };
                    dev[l] = t[l] - base;
                    o[l] = h[l] + alpha * hdv[l];
                }
                ht[i0..i0 + 8].copy_from_slice(&o);
            } else {
                for l in 0..len {
                    let i = i0 + l;
                    let base = if mask[i] > 0.0 {
                        c[i] + alpha * dir[i]
                    } else {
                        c[i]
                    };
                    dev[l] = trial[i] - base;
                    ht[i] = hc[i] + alpha * hd[i];
                }
            }
            if dev.iter().any(|v| v.abs() > tiny) {
                for (l, &d) in dev.iter().enumerate() {
                    if d.abs() > tiny {
                        if w.delta.len() >= limit {
                            return false;
                        }
                        w.delta.push(((i0 + l) as u32, d));
                    }
                }
            }
        }

        let (k1, k2) = (self.k1, self.k2);
        let (n1, n2, sw) = (self.n1, self.n2, self.sw);
        for &(q, d) in &w.delta {
            let (iq, jq) = (q as usize / n2, q as usize % n2);
            let a0 = (k1 - 1).saturating_sub(iq);
            let a1 = (2 * k1 - 1).min(n1 + k1 - 1 - iq);
            let b0 = (k2 - 1).saturating_sub(jq);
            let b1 = sw.min(n2 + k2 - 1 - jq);
            for a in a0..a1 {
                // Row (iq + a - (k1 - 1), jq + b - (k2 - 1)), the stencil's first column
                // at `row` (b >= b0 keeps every index in range).
                let row = (iq + a + 1 - k1) * n2 + jq + b0 + 1 - k2;
                for b in b0..b1 {
                    let h = self.dia[self.dia_index(a * sw + b, iq, jq)];
                    w.htrial[row + b - b0] += h * d;
                }
            }
        }
        true
    }
}

/// The first trial point `P(c + d)` (alpha = 1), completing the direction `d` on the
/// active set with the scaled gradient step `-g_i / H_ii`; returns as [`trial_point`]
/// and `J(trial) - z^T z / 2` with `H trial = hc + hd` (written into `ht`; that is
/// H trial if the trial point is exact), `[hc, hd, b] = hd_b`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn first_trial_point(
    c: &[f64],
    d: &mut [f64],
    g: &[f64],
    mask: &[f64],
    inv_diag: &[f64],
    tiny: f64,
    trial: &mut [f64],
    hd_b: [&[f64]; 3],
    ht: &mut [f64],
) -> (f64, bool, f64) {
    let [hc, hd, b] = hd_b;
    let mut decrease = [0.0; 8];
    let mut inexact = [0.0; 8];
    let mut obj = [0.0; 8];
    lanes8!(
        c.len(),
        [
            cv = c,
            gv = g,
            m = mask,
            id = inv_diag,
            h = hc,
            hdv = hd,
            bv = b
        ],
        [dv = d, t = trial, o = ht],
        |l, _v| {
            dv[l] = m[l] * dv[l] - (1.0 - m[l]) * gv[l] * id[l];
            let step = cv[l] + dv[l];
            t[l] = if step > 0.0 { step } else { 0.0 };
            let dev = if m[l] > 0.0 {
                t[l] - step
            } else {
                t[l] - cv[l]
            };
            inexact[l] += if dev.abs() <= tiny { 0.0 } else { 1.0 };
            decrease[l] += gv[l] * (t[l] - cv[l]);
            o[l] = h[l] + hdv[l];
            obj[l] += t[l] * (0.5 * o[l] - bv[l]);
        }
    );
    (
        decrease.iter().sum(),
        inexact.iter().sum::<f64>() == 0.0,
        obj.iter().sum(),
    )
}

/// J(t) with `H t = hc + hd` (written into `ht`).
#[inline(always)]
pub(crate) fn objective_of_sum(
    t: &[f64],
    hc: &[f64],
    hd: &[f64],
    b: &[f64],
    zz: f64,
    ht: &mut [f64],
) -> f64 {
    let mut acc = [0.0; 8];
    lanes8!(
        t.len(),
        [tv = t, h = hc, d = hd, bv = b],
        [o = ht],
        |l, _v| {
            o[l] = h[l] + d[l];
            acc[l] += tv[l] * (0.5 * o[l] - bv[l]);
        }
    );
    acc.iter().sum::<f64>() + 0.5 * zz
}

/// Trial point `P(c + alpha d)` of the projection arc; returns the directional
/// decrease `g . (trial - c)` and whether the trial is `c + d` up to `tiny` per entry
/// (alpha = 1, no free entry projected, no active entry moved; see [`super::projected_newton::ROUND_OFF`]).
#[inline(always)]
pub(crate) fn trial_point(
    c: &[f64],
    d: &[f64],
    g: &[f64],
    mask: &[f64],
    alpha: f64,
    tiny: f64,
    trial: &mut [f64],
) -> (f64, bool) {
    let mut decrease = [0.0; 8];
    let mut inexact = [0.0; 8];
    lanes8!(
        c.len(),
        [cv = c, dv = d, gv = g, m = mask],
        [t = trial],
        |l, _v| {
            let step = cv[l] + alpha * dv[l];
            t[l] = if step > 0.0 { step } else { 0.0 };
            let dev = if m[l] > 0.0 {
                t[l] - (cv[l] + dv[l])
            } else {
                t[l] - cv[l]
            };
            inexact[l] += if dev.abs() <= tiny { 0.0 } else { 1.0 };
            decrease[l] += gv[l] * (t[l] - cv[l]);
        }
    );
    let decrease: f64 = decrease.iter().sum();
    (decrease, alpha == 1.0 && inexact.iter().sum::<f64>() == 0.0)
}

/// `c = trial`; returns whether the zero pattern (`c_i > 0`) is unchanged.
#[inline(always)]
pub(crate) fn accept_trial(c: &mut [f64], trial: &[f64]) -> bool {
    let mut diff = [0.0; 8];
    lanes8!(c.len(), [t = trial], [cv = c], |l, _v| {
        diff[l] += if (cv[l] > 0.0) != (t[l] > 0.0) {
            1.0
        } else {
            0.0
        };
        cv[l] = t[l];
    });
    diff.iter().sum::<f64>() == 0.0
}
