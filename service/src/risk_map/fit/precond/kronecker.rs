//! The x-direction factor of `FitPreconditioner::Kronecker`: a banded Cholesky along
//! x of the normalised x-coupling of H per y index, vectorised over the columns.

// Index loops mirror the formulas.
#![allow(clippy::needless_range_loop)]

use crate::risk_map::fit::normal_matrix::NormalMatrix;

/// Vectors of four columns that the AVX2 x-column solve runs through the lines together
/// (3 measured fastest; BENCHMARKS.md).
const COLUMN_VECTORS: usize = 3;

/// Diagonal shift of the normalised x-coupling of the Kronecker preconditioner.
const KRONECKER_SHIFT: f64 = 0.0;

impl NormalMatrix {
    /// Banded Cholesky along x of the x-coupling of the Kronecker preconditioner,
    /// `C_j(i, i') = H(i j, i' j) / sqrt(H(i j, i j) H(i' j, i' j))` (`isd` = 1 / sqrt
    /// of the diagonal) plus [`KRONECKER_SHIFT`] on the diagonal, restricted to the free
    /// set of column j, all columns at once (vectorised over j); row i only in the
    /// columns `cols[i].0 .. cols[i].1` (the others are kept). Rows off the free set
    /// are zero. Layout: see [`Work::band_x`](crate::risk_map::fit::work::Work::band_x).
    #[inline(always)]
    pub(crate) fn factor_columns(
        &self,
        isd: &[f64],
        mask: &[f64],
        cols: &[(usize, usize)],
        bx: &mut [f64],
    ) {
        let (k1, k2) = (self.k1, self.k2);
        let (n1, n2) = (self.n1, self.n2);
        let b = k1 - 1;
        for i in 0..n1 {
            let (j0, j1) = cols[i];
            if j0 >= j1 {
                continue;
            }
            let w = j1 - j0;
            let tmax = b.min(i);
            let (done, cur) = bx.split_at_mut(i * k1 * n2);
            let cur = &mut cur[..k1 * n2];
            let mi = &mask[i * n2 + j0..i * n2 + j1];
            let si = &isd[i * n2 + j0..i * n2 + j1];
            for t in (1..=tmax).rev() {
                let c = i - t;
                let at = self.dia_index((k1 - 1 - t) * self.sw + k2 - 1, i, j0);
                let plane = &self.dia[at..at + w];
                let sc = &isd[c * n2 + j0..c * n2 + j1];
                let crow = &done[c * k1 * n2..(c + 1) * k1 * n2];
                let (lo, hi) = cur.split_at_mut((t + 1) * n2);
                let dst = &mut lo[t * n2 + j0..t * n2 + j1];
                for j in 0..w {
                    dst[j] = plane[j] * si[j] * sc[j];
                }
                for u in t + 1..=tmax {
                    let a = &hi[(u - t - 1) * n2 + j0..(u - t - 1) * n2 + j1];
                    let e = &crow[(u - t) * n2 + j0..(u - t) * n2 + j1];
                    for j in 0..w {
                        dst[j] -= a[j] * e[j];
                    }
                }
                let c0 = &crow[j0..j1];
                for j in 0..w {
                    dst[j] *= c0[j] * mi[j];
                }
            }
            for t in tmax + 1..k1 {
                cur[t * n2 + j0..t * n2 + j1].fill(0.0);
            }
            let (d0, rest) = cur.split_at_mut(n2);
            let d0 = &mut d0[j0..j1];
            d0.fill(1.0 + KRONECKER_SHIFT);
            for t in 1..=tmax {
                let l = &rest[(t - 1) * n2 + j0..(t - 1) * n2 + j1];
                for j in 0..w {
                    d0[j] -= l[j] * l[j];
                }
            }
            for j in 0..w {
                let d = if d0[j] > 1e-12 {
                    d0[j]
                } else {
                    1.0 + KRONECKER_SHIFT
                };
                d0[j] = mi[j] / d.sqrt();
            }
        }
    }

    /// `z = (L L^T)^-1 z` along x with the factors of [`Self::factor_columns`]. With
    /// AVX2 and cubic x (three couplings) eight columns at a time (the last block
    /// masked) run the whole recurrence over the lines in registers; otherwise line by
    /// line.
    #[inline(always)]
    pub(crate) fn solve_columns(&self, bx: &[f64], z: &mut [f64]) {
        let n2 = self.n2;
        #[cfg(target_arch = "x86_64")]
        if self.simd && self.k1 == 4 {
            const W: usize = 4 * COLUMN_VECTORS;
            for j in (0..n2).step_by(W) {
                let w = (n2 - j).min(W);
                // SAFETY: avx2 + fma present; columns j .. j + w exist.
                unsafe {
                    match w.div_ceil(4) {
                        1 => self.solve_column_block_avx2::<1>(bx, z, j, w),
                        2 => self.solve_column_block_avx2::<2>(bx, z, j, w),
                        _ => self.solve_column_block_avx2::<COLUMN_VECTORS>(bx, z, j, w),
                    }
                }
            }
            return;
        }
        self.solve_column_range(bx, z, 0..n2);
    }

    /// Forward and back substitution along x of the `w <= 4 H` columns `j .. j + w`
    /// (`H` vectors of four, the last one masked), cubic x (order 4): the last three
    /// lines' values stay in registers.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn solve_column_block_avx2<const H: usize>(
        &self,
        bx: &[f64],
        z: &mut [f64],
        j: usize,
        w: usize,
    ) {
        use std::arch::x86_64::*;
        const K1: usize = 4;
        let (n1, n2) = (self.n1, self.n2);
        assert!(self.k1 == K1 && w > 4 * (H - 1) && w <= 4 * H && j + w <= n2);
        assert!(bx.len() >= n1 * K1 * n2 && z.len() >= n1 * n2);
        let (bp, zp) = (bx.as_ptr(), z.as_mut_ptr());
        // Lane k of vector h is column j + 4 h + k, active if 4 h + k < w (every
        // vector has at least one active lane).
        let mask: [__m256i; H] = std::array::from_fn(|h| {
            let on = |k: usize| if 4 * h + k < w { -1_i64 } else { 0 };
            _mm256_setr_epi64x(on(0), on(1), on(2), on(3))
        });
        let zero = [_mm256_setzero_pd(); H];
        // SAFETY (every load and store below): offsets `(i K1 + t) n2 + j + 4 h + k`
        // and `i n2 + j + 4 h + k` with i < n1, t < K1 and 4 h + k < w <= n2 - j stay
        // inside bx and z (checked above); masked-off lanes are not accessed.
        // Only the last vector can be partial: the others load and store plainly.
        let full: [bool; H] = std::array::from_fn(|h| 4 * h + 4 <= w);
        let ld = |p: *const f64| -> [__m256d; H] {
            std::array::from_fn(|h| unsafe {
                if full[h] {
                    _mm256_loadu_pd(p.add(4 * h))
                } else {
                    _mm256_maskload_pd(p.add(4 * h), mask[h])
                }
            })
        };
        let st = |p: *mut f64, h: usize, v: __m256d| unsafe {
            if full[h] {
                _mm256_storeu_pd(p.add(4 * h), v)
            } else {
                _mm256_maskstore_pd(p.add(4 * h), mask[h], v)
            }
        };
        let l = |i: usize, t: usize| ld(unsafe { bp.add((i * K1 + t) * n2 + j) });
        let (mut p1, mut p2, mut p3) = (zero, zero, zero);
        for i in 0..n1 {
            let (l1, l2, l3, d) = (l(i, 1), l(i, 2), l(i, 3), l(i, 0));
            let v = ld(unsafe { zp.add(i * n2 + j) });
            let mut out = zero;
            for h in 0..H {
                let mut a = _mm256_fnmadd_pd(l3[h], p3[h], v[h]);
                a = _mm256_fnmadd_pd(l2[h], p2[h], a);
                a = _mm256_fnmadd_pd(l1[h], p1[h], a);
                out[h] = _mm256_mul_pd(a, d[h]);
                st(unsafe { zp.add(i * n2 + j) }, h, out[h]);
            }
            (p3, p2, p1) = (p2, p1, out);
        }
        let (mut q1, mut q2, mut q3) = (zero, zero, zero);
        for i in (0..n1).rev() {
            let m = |t: usize| if i + t < n1 { l(i + t, t) } else { zero };
            let (m1, m2, m3, d) = (m(1), m(2), m(3), l(i, 0));
            let v = ld(unsafe { zp.add(i * n2 + j) });
            let mut out = zero;
            for h in 0..H {
                let mut a = _mm256_fnmadd_pd(m3[h], q3[h], v[h]);
                a = _mm256_fnmadd_pd(m2[h], q2[h], a);
                a = _mm256_fnmadd_pd(m1[h], q1[h], a);
                out[h] = _mm256_mul_pd(a, d[h]);
                st(unsafe { zp.add(i * n2 + j) }, h, out[h]);
            }
            (q3, q2, q1) = (q2, q1, out);
        }
    }

    /// [`Self::solve_columns`] for the columns `cols` (each line in one pass over its
    /// couplings).
    #[inline(always)]
    fn solve_column_range(&self, bx: &[f64], z: &mut [f64], cols: std::ops::Range<usize>) {
        let k1 = self.k1;
        let (n1, n2) = (self.n1, self.n2);
        let b = k1 - 1;
        let (j0, j1) = (cols.start, cols.end);
        let row = |i: usize, t: usize| &bx[(i * k1 + t) * n2 + j0..(i * k1 + t) * n2 + j1];
        for i in 0..n1 {
            let (lo, hi) = z.split_at_mut(i * n2);
            let zi = &mut hi[j0..j1];
            let d = row(i, 0);
            match b.min(i) {
                3 => {
                    let (l1, l2, l3) = (row(i, 1), row(i, 2), row(i, 3));
                    let (s1, s2, s3) = (
                        &lo[(i - 1) * n2 + j0..(i - 1) * n2 + j1],
                        &lo[(i - 2) * n2 + j0..(i - 2) * n2 + j1],
                        &lo[(i - 3) * n2 + j0..(i - 3) * n2 + j1],
                    );
                    for j in 0..j1 - j0 {
                        zi[j] = (zi[j] - l1[j] * s1[j] - l2[j] * s2[j] - l3[j] * s3[j]) * d[j];
                    }
                }
                tmax => {
                    for t in 1..=tmax {
                        let src = &lo[(i - t) * n2 + j0..(i - t) * n2 + j1];
                        let l = row(i, t);
                        for j in 0..j1 - j0 {
                            zi[j] -= l[j] * src[j];
                        }
                    }
                    for j in 0..j1 - j0 {
                        zi[j] *= d[j];
                    }
                }
            }
        }
        for i in (0..n1).rev() {
            let (lo, hi) = z.split_at_mut((i + 1) * n2);
            let zi = &mut lo[i * n2 + j0..i * n2 + j1];
            let d = row(i, 0);
            match b.min(n1 - 1 - i) {
                3 => {
                    let (l1, l2, l3) = (row(i + 1, 1), row(i + 2, 2), row(i + 3, 3));
                    let (s1, s2, s3) = (
                        &hi[j0..j1],
                        &hi[n2 + j0..n2 + j1],
                        &hi[2 * n2 + j0..2 * n2 + j1],
                    );
                    for j in 0..j1 - j0 {
                        zi[j] = (zi[j] - l1[j] * s1[j] - l2[j] * s2[j] - l3[j] * s3[j]) * d[j];
                    }
                }
                tmax => {
                    for t in 1..=tmax {
                        let src = &hi[(t - 1) * n2 + j0..(t - 1) * n2 + j1];
                        let l = row(i + t, t);
                        for j in 0..j1 - j0 {
                            zi[j] -= l[j] * src[j];
                        }
                    }
                    for j in 0..j1 - j0 {
                        zi[j] *= d[j];
                    }
                }
            }
        }
    }
}
