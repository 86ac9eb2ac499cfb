//! The preconditioned conjugate gradients of the projected Newton step on the free
//! set, with f32 products `H p` when [`FitSettings::single_precision_cg`] is on.

// `!(a > b)` deliberately treats NaN as invalid.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::problem::Problem;
#[cfg(doc)]
use super::settings::FitSettings;
use super::vector::{dot, lanes8, max_of};
use super::work::Work;

impl Problem<'_> {
    /// Preconditioned CG for H_FF d_F = -g_F (`r0 = g_F . g_F`), from d = 0, to a
    /// relative residual of `eta` (2-norm), an absolute one of `floor` (2-norm) or of
    /// `floor_max` (max norm). Writes d into `w.dir` (zero off the free set) and `H d`
    /// into `w.hd`. Returns the iteration count.
    #[inline(always)]
    pub(crate) fn pcg(&self, w: &mut Work, r0: f64, eta: f64, floor: f64, floor_max: f64) -> usize {
        let n = w.dir.len();
        let single = self.single_precision();
        self.precondition(w);
        // p = z (also into the padded vector of the first product), r . z.
        w.p.copy_from_slice(&w.z);
        let mut rz = dot(&w.r, &w.z);
        self.pad_direction(w, single);
        let target = (eta * eta * r0).max(floor * floor);
        let max_cg = 500.min(n);
        let mut k = 0;
        while k < max_cg {
            // p is zero off the free set (so is the preconditioned residual): q = H p
            // needs no mask, and it is the full column product, summed into H d.
            let pq = self.cg_product(w, single);
            if !(pq > 0.0) {
                if k == 0 {
                    w.dir.fill(0.0);
                    w.hd.fill(0.0);
                }
                break;
            }
            let alpha = rz / pq;
            let (rr, rmax) = if k == 0 {
                cg_update::<true>(alpha, w)
            } else {
                cg_update::<false>(alpha, w)
            };
            k += 1;
            if rr <= target || rmax <= floor_max {
                break;
            }
            self.precondition(w);
            let rz_new = dot(&w.r, &w.z);
            let beta = rz_new / rz;
            rz = rz_new;
            // p = z + beta p in one pass over all entries (one zero-padded tail, not
            // one per line), then copied line by line into the padded vector of the
            // next product.
            axpy_p(beta, &w.z, &mut w.p);
            self.pad_direction(w, single);
        }
        k
    }

    /// `w.q = H w.p` (`w.p` already padded by [`Self::pad_direction`]); returns
    /// `p . q`. In f32 if `single`, unless that overflows (numbers beyond f32's range):
    /// then, as without `single`, in f64.
    #[inline(always)]
    fn cg_product(&self, w: &mut Work, single: bool) -> f64 {
        if single {
            self.h
                .product32_padded(&mut w.products, &w.h32, &w.padded32, &mut w.q);
            let pq = dot(&w.p, &w.q);
            if pq.is_finite() {
                return pq;
            }
            self.h.pad(&mut w.padded, &w.p);
        }
        self.h
            .product_padded::<true>(&mut w.products, &w.padded, &mut w.q)
    }

    /// The CG's direction `w.p` into the padded vector of its next product (the f32
    /// one if `single`).
    #[inline(always)]
    fn pad_direction(&self, w: &mut Work, single: bool) {
        if single {
            self.h.pad32(&mut w.padded32, &w.p);
        } else {
            self.h.pad(&mut w.padded, &w.p);
        }
    }
}

/// One CG update: `H d += alpha q`, `d += alpha p` (`=` if `FIRST`: d starts at 0),
/// `r -= alpha q` on the free set; returns `r . r` and `max |r_i|`.
#[inline(always)]
fn cg_update<const FIRST: bool>(alpha: f64, w: &mut Work) -> (f64, f64) {
    let n = w.r.len();
    let mut acc = [0.0; 8];
    let mut mx = [0.0_f64; 8];
    lanes8!(
        n,
        [q = w.q, p = w.p, m = w.mask],
        [hd = w.hd, dir = w.dir, r = w.r],
        |l, _v| {
            if FIRST {
                hd[l] = alpha * q[l];
                dir[l] = alpha * p[l];
            } else {
                hd[l] += alpha * q[l];
                dir[l] += alpha * p[l];
            }
            r[l] -= alpha * q[l] * m[l];
            acc[l] += r[l] * r[l];
            mx[l] = max_of(mx[l], r[l].abs());
        }
    );
    let rmax = mx.iter().fold(0.0_f64, |a, &x| max_of(a, x));
    (acc.iter().sum(), rmax)
}

/// `p = z + beta p` (the CG's search direction update).
#[inline(always)]
fn axpy_p(beta: f64, z: &[f64], p: &mut [f64]) {
    lanes8!(z.len(), [zv = z], [pv = p], |l, _v| {
        pv[l] = zv[l] + beta * pv[l];
    });
}
