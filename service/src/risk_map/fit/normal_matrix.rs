//! The banded normal matrix `H = A^T A + lambda I` in diagonal (DIA) layout and its
//! products `H x`: f64 (any orders, fused kernels for stencil widths 5 and 7) and f32
//! for the CG (blocked layout, eight lanes), each AVX2 + FMA when available.

// Index loops mirror the formulas.
#![allow(clippy::needless_range_loop)]

pub(crate) mod assembly;

use std::ops::Range;

use super::simd::{madd, madd32, simd_available, simd_pair};
use super::vector::dot;
use crate::risk_map::basis::KnotVector;

/// Widest stencil in y (`2 k2 - 1`) whose CG products can be f32
/// ([`super::FitSettings::single_precision_cg`]); wider ones (order > 5) stay f64.
pub(crate) const MAX_SINGLE_STENCIL: usize = 9;
/// Lines factored and solved in lockstep by the line-block preconditioners (one
/// vector lane per line).
pub(crate) const LINES: usize = 8;

/// `H` for one knot layout: coefficient `(i, j)` couples only to `(i + di, j + dj)`
/// with `|di| < k1`, `|dj| < k2`, so H is `(2 k1 - 1) (2 k2 - 1)` planes of `n1 n2`.
#[derive(Debug, Clone)]
pub(crate) struct NormalMatrix {
    /// Orders in x and y.
    pub(crate) k1: usize,
    pub(crate) k2: usize,
    /// Coefficients in x and y.
    pub(crate) n1: usize,
    pub(crate) n2: usize,
    /// Stencil width in y (2 k2 - 1) and size ((2 k1 - 1)(2 k2 - 1)).
    pub(crate) sw: usize,
    pub(crate) ss: usize,
    /// H = A^T A + lambda I in diagonal layout by x-line: entry `e` (stencil position
    /// `(di, dj)`, `e = (di + k1 - 1) sw + dj + k2 - 1`) of row `(i, j)` at
    /// `dia[(i ss + e) n2 + j]`, so the `ss` planes of one x-line are contiguous.
    pub(crate) dia: Vec<f64>,
    /// AVX2 + FMA kernels available (checked once at construction).
    pub(crate) simd: bool,
}

impl NormalMatrix {
    /// A zero matrix for the knots `knots_x`, `knots_y`.
    pub(crate) fn new(knots_x: &KnotVector, knots_y: &KnotVector) -> Self {
        let (k1, k2) = (knots_x.order(), knots_y.order());
        let (n1, n2) = (knots_x.num_basis(), knots_y.num_basis());
        let sw = 2 * k2 - 1;
        let ss = (2 * k1 - 1) * sw;
        Self {
            k1,
            k2,
            n1,
            n2,
            sw,
            ss,
            dia: vec![0.0; n1 * n2 * ss],
            simd: simd_available(),
        }
    }

    /// Offset of DIA entry `e` of row `(i, j)`.
    #[inline(always)]
    pub(crate) fn dia_index(&self, e: usize, i: usize, j: usize) -> usize {
        (i * self.ss + e) * self.n2 + j
    }

    /// `y = H x` through the padded stencil product.
    pub(crate) fn apply(
        &self,
        count: &mut usize,
        padded: &mut [f64],
        x: &[f64],
        mask: Option<&[bool]>,
        y: &mut [f64],
    ) {
        match mask {
            None => self.pad(padded, x),
            Some(m) => {
                let (k1, k2) = (self.k1, self.k2);
                let n2 = self.n2;
                let p2 = n2 + 2 * (k2 - 1);
                for i in 0..self.n1 {
                    let at = (i + k1 - 1) * p2 + k2 - 1;
                    let dst = &mut padded[at..at + n2];
                    let src = &x[i * n2..(i + 1) * n2];
                    for ((d, &s), &f) in dst.iter_mut().zip(src).zip(&m[i * n2..(i + 1) * n2]) {
                        *d = if f { s } else { 0.0 };
                    }
                }
            }
        }
        self.product_padded::<false>(count, padded, y);
    }

    /// Line `i` of the padded vector (the interior, `n2` numbers).
    #[inline(always)]
    pub(crate) fn padded_line<'a>(&self, padded: &'a mut [f64], i: usize) -> &'a mut [f64] {
        let (k1, k2) = (self.k1, self.k2);
        let p2 = self.n2 + 2 * (k2 - 1);
        let at = (i + k1 - 1) * p2 + k2 - 1;
        &mut padded[at..at + self.n2]
    }

    /// Copy `x` into the interior of the padded vector (its border stays 0), in
    /// chunks of eight numbers copied inline (a line's last chunk overlapping the one
    /// before) rather than one `memcpy` call per line: every product of the CG and of
    /// the fixed point pads its vector first.
    #[inline(always)]
    pub(crate) fn pad(&self, padded: &mut [f64], x: &[f64]) {
        let n2 = self.n2;
        if n2 < 8 {
            for i in 0..self.n1 {
                self.padded_line(padded, i)
                    .copy_from_slice(&x[i * n2..(i + 1) * n2]);
            }
            return;
        }
        for i in 0..self.n1 {
            let line = self.padded_line(padded, i);
            let src = &x[i * n2..(i + 1) * n2];
            let mut j = 0;
            while j + 8 <= n2 {
                line[j..j + 8].copy_from_slice(&src[j..j + 8]);
                j += 8;
            }
            if j < n2 {
                line[n2 - 8..].copy_from_slice(&src[n2 - 8..]);
            }
        }
    }

    /// `y = H x` with `x` already in `padded`; returns `x . y` if `DOT` (else 0).
    #[inline(always)]
    pub(crate) fn product_padded<const DOT: bool>(
        &self,
        count: &mut usize,
        padded: &[f64],
        y: &mut [f64],
    ) -> f64 {
        *count += 1;
        self.product_simd::<DOT>(padded, y)
    }

    simd_pair! {
        /// `y = H x` with `x` in `padded`, by [`Self::product`].
        fn product_simd / product_avx2 <DOT: bool>(&self, padded: &[f64], y: &mut [f64]) -> f64
            = product if simd
    }

    /// `x . y` of line `i` (x from `padded`), if `DOT`.
    #[inline(always)]
    fn line_dot<const DOT: bool>(&self, padded: &[f64], yl: &[f64], i: usize) -> f64 {
        if !DOT {
            return 0.0;
        }
        let (k1, k2) = (self.k1, self.k2);
        let p2 = self.n2 + 2 * (k2 - 1);
        let at = (i + k1 - 1) * p2 + k2 - 1;
        dot(&padded[at..at + self.n2], yl)
    }

    /// [`Self::product`] for a stencil width `SW` known at compile time: the `SW`
    /// entries of one stencil row `a` are summed in a register per j (y is loaded and
    /// stored once per `a` instead of once per entry).
    #[inline(always)]
    fn product_fused<const SW: usize, const FMA: bool, const DOT: bool>(
        &self,
        padded: &[f64],
        y: &mut [f64],
    ) -> f64 {
        let k1 = self.k1;
        let (n1, n2, ss) = (self.n1, self.n2, self.ss);
        let p2 = n2 + SW - 1;
        let mut xy = 0.0;
        for i in 0..n1 {
            let yl = &mut y[i * n2..(i + 1) * n2];
            let line = &self.dia[i * ss * n2..(i + 1) * ss * n2];
            for a in 0..2 * k1 - 1 {
                let xrow = &padded[(i + a) * p2..(i + a + 1) * p2];
                let hrow = &line[a * SW * n2..(a + 1) * SW * n2];
                let mut h: [&[f64]; SW] = [&[]; SW];
                let mut x: [&[f64]; SW] = [&[]; SW];
                for b in 0..SW {
                    h[b] = &hrow[b * n2..(b + 1) * n2];
                    x[b] = &xrow[b..b + n2];
                }
                let first = a == 0;
                for j in 0..n2 {
                    let mut acc = if first { 0.0 } else { yl[j] };
                    for b in 0..SW {
                        acc = madd::<FMA>(h[b][j], x[b][j], acc);
                    }
                    yl[j] = acc;
                }
            }
            xy += self.line_dot::<DOT>(padded, yl, i);
        }
        xy
    }

    /// `y = H x` from the padded `x` with H in diagonal (DIA) layout: for each x-line
    /// `i` and stencil entry `(a, b)`, `y[i, ..] += H_ab[i, ..] * x[i + a, b ..]`, all
    /// contiguous in j (vectorised over j, any orders).
    #[inline(always)]
    fn product<const FMA: bool, const DOT: bool>(&self, padded: &[f64], y: &mut [f64]) -> f64 {
        match self.sw {
            7 => return self.product_fused::<7, FMA, DOT>(padded, y),
            5 => return self.product_fused::<5, FMA, DOT>(padded, y),
            _ => {}
        }
        let (k1, k2) = (self.k1, self.k2);
        let (n1, n2, ss) = (self.n1, self.n2, self.ss);
        let p2 = n2 + 2 * (k2 - 1);
        let (sw, rows) = (self.sw, 2 * k1 - 1);
        let mut xy = 0.0;
        for i in 0..n1 {
            let yl = &mut y[i * n2..(i + 1) * n2];
            yl.fill(0.0);
            let line = &self.dia[i * ss * n2..(i + 1) * ss * n2];
            for a in 0..rows {
                let xrow = &padded[(i + a) * p2..(i + a + 1) * p2];
                for b in 0..sw {
                    let e = a * sw + b;
                    let h = &line[e * n2..(e + 1) * n2];
                    let x = &xrow[b..b + n2];
                    for ((yv, &hv), &xv) in yl.iter_mut().zip(h).zip(x) {
                        *yv = madd::<FMA>(hv, xv, *yv);
                    }
                }
            }
            xy += self.line_dot::<DOT>(padded, yl, i);
        }
        xy
    }

    /// `y = H x` reading only the upper half of the stencil (the centre and the
    /// entries after it): H is stored exactly symmetric, so entry `-e` of row
    /// `(i, j) + e` is entry `e` of row `(i, j)`. Half of H's memory traffic for a
    /// product whose H is cold (the f64 confirmation after the f32 CG); `ypad` (the
    /// padded vector's size) is its accumulator. Same numbers as [`Self::apply`] up to
    /// the summation order.
    pub(crate) fn apply_upper(
        &self,
        count: &mut usize,
        padded: &mut [f64],
        ypad: &mut [f64],
        x: &[f64],
        y: &mut [f64],
    ) {
        *count += 1;
        self.pad(padded, x);
        self.product_upper_simd(padded, ypad, y);
    }

    simd_pair! {
        /// [`Self::product_upper`], AVX2 + FMA where available.
        fn product_upper_simd / product_upper_avx2 <>(&self, padded: &[f64], ypad: &mut [f64], y: &mut [f64]) -> ()
            = product_upper if simd
    }

    /// Per x-line `i`: `y_i += H_e x_(i + e)` over the upper entries `e` (a gather into
    /// line i), then `y_(i + e) += H_e x_i` over those after the centre (a scatter into
    /// the padded accumulator; each entry's loop over j is free of dependences).
    #[inline(always)]
    fn product_upper<const FMA: bool>(&self, padded: &[f64], ypad: &mut [f64], y: &mut [f64]) {
        let (k1, k2) = (self.k1, self.k2);
        let (n1, n2, ss, sw) = (self.n1, self.n2, self.ss, self.sw);
        let p2 = n2 + 2 * (k2 - 1);
        let centre = (k1 - 1) * sw + k2 - 1;
        ypad.fill(0.0);
        for i in 0..n1 {
            let line = &self.dia[i * ss * n2..(i + 1) * ss * n2];
            let own = (i + k1 - 1) * p2 + k2 - 1;
            for e in centre..ss {
                let (a, b) = (e / sw, e % sw);
                let h = &line[e * n2..(e + 1) * n2];
                // H is cold here (after the f32 CG): the next line's plane meanwhile.
                let next = h.as_ptr().wrapping_add(ss * n2);
                for c in (0..n2).step_by(8) {
                    prefetch(next.wrapping_add(c));
                }
                let x = &padded[(i + a) * p2 + b..(i + a) * p2 + b + n2];
                let yl = &mut ypad[own..own + n2];
                for ((yv, &hv), &xv) in yl.iter_mut().zip(h).zip(x) {
                    *yv = madd::<FMA>(hv, xv, *yv);
                }
            }
            let xs = &padded[own..own + n2];
            for e in centre + 1..ss {
                let (a, b) = (e / sw, e % sw);
                let h = &line[e * n2..(e + 1) * n2];
                let at = (i + a) * p2 + b;
                let yl = &mut ypad[at..at + n2];
                for ((yv, &hv), &xv) in yl.iter_mut().zip(h).zip(xs) {
                    *yv = madd::<FMA>(hv, xv, *yv);
                }
            }
        }
        for i in 0..n1 {
            let own = (i + k1 - 1) * p2 + k2 - 1;
            y[i * n2..(i + 1) * n2].copy_from_slice(&ypad[own..own + n2]);
        }
    }

    /// Diagonal of H.
    #[cfg(test)]
    pub(crate) fn diag(&self, row: usize) -> f64 {
        let centre = (self.k1 - 1) * self.sw + (self.k2 - 1);
        self.dia[self.dia_index(centre, row / self.n2, row % self.n2)]
    }

    /// Gershgorin bound of the largest eigenvalue of H (largest absolute row sum).
    pub(crate) fn gershgorin(&self) -> f64 {
        const B: usize = 64;
        let n2 = self.n2;
        let mut best = 0.0_f64;
        for line in self.dia.chunks_exact(self.ss * n2) {
            for j0 in (0..n2).step_by(B) {
                let len = B.min(n2 - j0);
                let mut acc = [0.0_f64; B];
                for plane in line.chunks_exact(n2) {
                    for (a, v) in acc.iter_mut().zip(&plane[j0..j0 + len]) {
                        *a += v.abs();
                    }
                }
                best = acc.iter().fold(best, |m, &v| m.max(v));
            }
        }
        best
    }

    /// [`super::work::Work::product_rounding`] on the x-lines `lines`, by block of eight
    /// y indices, from block `first_block` of each line on (the blocks before are done
    /// by the caller).
    pub(crate) fn product_rounding_blocks(
        &self,
        padded: &[f64],
        y: &mut [f64],
        h32: &mut [f32],
        first_block: usize,
        lines: Range<usize>,
    ) {
        let (n2, ss, sw) = (self.n2, self.ss, self.sw);
        let nb = n2.div_ceil(8);
        let p2 = n2 + sw - 1;
        for i in lines {
            let planes = &self.dia[i * ss * n2..(i + 1) * ss * n2];
            let line32 = &mut h32[i * nb * ss * 8..(i + 1) * nb * ss * 8];
            let yl = &mut y[i * n2..(i + 1) * n2];
            for (jb, block) in line32
                .chunks_exact_mut(ss * 8)
                .enumerate()
                .skip(first_block)
            {
                let j0 = 8 * jb;
                let len = 8.min(n2 - j0);
                let mut acc = [0.0_f64; 8];
                for (a, out) in block.chunks_exact_mut(sw * 8).enumerate() {
                    let at = (i + a) * p2 + j0;
                    for b in 0..sw {
                        let from = (a * sw + b) * n2 + j0;
                        let h = &planes[from..from + len];
                        for l in 0..len {
                            acc[l] += h[l] * padded[at + b + l];
                            out[b * 8 + l] = h[l] as f32;
                        }
                    }
                }
                yl[j0..j0 + len].copy_from_slice(&acc[..len]);
            }
        }
    }

    /// [`super::work::Work::product_rounding`] with AVX2 + FMA for stencil width `SW` in y (at most
    /// [`MAX_SINGLE_STENCIL`]) on the x-lines `lines`, in the order of
    /// [`Self::product_fused`] (H read plane row by plane row, so the same sums): each
    /// vector of four entries is also stored rounded into its place in the blocked
    /// layout; the last, partial block of eight of each line by
    /// [`Self::product_rounding_blocks`].
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    pub(crate) unsafe fn product_rounding_avx2<const SW: usize>(
        &self,
        padded: &[f64],
        y: &mut [f64],
        h32: &mut [f32],
        lines: Range<usize>,
    ) {
        use std::arch::x86_64::*;
        let (n1, n2, ss) = (self.n1, self.n2, self.ss);
        let rows = 2 * self.k1 - 1;
        let nb = n2.div_ceil(8);
        let p2 = n2 + SW - 1;
        let full = n2 / 8;
        // Every access below is within these lengths (see the SAFETY comment).
        assert!(
            SW == self.sw
                && self.dia.len() >= n1 * ss * n2
                && h32.len() >= n1 * nb * ss * 8
                && padded.len() >= (n1 + rows - 1) * p2
                && y.len() >= n1 * n2
                && lines.end <= n1
        );
        let (dia, hp, xp, yp) = (
            self.dia.as_ptr(),
            h32.as_mut_ptr(),
            padded.as_ptr(),
            y.as_mut_ptr(),
        );
        for i in lines.clone() {
            // SAFETY: i < n1; j + 4 <= 8 full <= n2; H entry e of row (i, j + l) at
            // (i ss + e) n2 + j + l < n1 ss n2; its f32 place
            // ((i nb + j / 8) ss + e) 8 + j % 8 + l < n1 nb ss 8; x at
            // (i + a) p2 + j + b + l < (i + a) p2 + n2 + SW - 1 <= (n1 + rows - 1) p2;
            // y at i n2 + j + l < n1 n2.
            unsafe {
                let yl = yp.add(i * n2);
                for a in 0..rows {
                    let x = xp.add((i + a) * p2);
                    for j in (0..8 * full).step_by(4) {
                        let mut acc = if a == 0 {
                            _mm256_setzero_pd()
                        } else {
                            _mm256_loadu_pd(yl.add(j))
                        };
                        let o = hp.add(((i * nb + j / 8) * ss + a * SW) * 8 + j % 8);
                        for b in 0..SW {
                            let h = _mm256_loadu_pd(dia.add((i * ss + a * SW + b) * n2 + j));
                            acc = _mm256_fmadd_pd(h, _mm256_loadu_pd(x.add(j + b)), acc);
                            _mm_storeu_ps(o.add(8 * b), _mm256_cvtpd_ps(h));
                        }
                        _mm256_storeu_pd(yl.add(j), acc);
                    }
                }
            }
        }
        if full < nb {
            self.product_rounding_blocks(padded, y, h32, full, lines);
        }
    }

    /// `x` rounded to f32 into the interior of the f32 padded vector.
    #[inline(always)]
    pub(crate) fn pad32(&self, padded32: &mut [f32], x: &[f64]) {
        let (k1, k2, n2) = (self.k1, self.k2, self.n2);
        let p2 = 8 * n2.div_ceil(8) + self.sw - 1;
        for (i, src) in x.chunks_exact(n2).enumerate() {
            let at = (i + k1 - 1) * p2 + k2 - 1;
            for (d, &v) in padded32[at..at + n2].iter_mut().zip(src) {
                *d = v as f32;
            }
        }
    }

    /// `y = H x` in f32 (`w.h32`, x in `w.padded32`), widened to f64 into `y`.
    #[inline(always)]
    pub(crate) fn product32_padded(
        &self,
        count: &mut usize,
        h32: &[f32],
        x32: &[f32],
        y: &mut [f64],
    ) {
        *count += 1;
        self.product32_simd(h32, x32, y)
    }

    simd_pair! {
        /// `y = H x` in f32, by [`Self::product32`].
        fn product32_simd / product32_avx2 <>(&self, h32: &[f32], x32: &[f32], y: &mut [f64]) -> ()
            = product32 if simd
    }

    /// The f32 product, by stencil width.
    #[inline(always)]
    pub(crate) fn product32<const FMA: bool>(&self, h32: &[f32], x32: &[f32], y: &mut [f64]) {
        match self.sw {
            1 => self.product32_blocks::<1, FMA>(h32, x32, y),
            3 => self.product32_blocks::<3, FMA>(h32, x32, y),
            5 => self.product32_blocks::<5, FMA>(h32, x32, y),
            7 => self.product32_blocks::<7, FMA>(h32, x32, y),
            _ => self.product32_blocks::<MAX_SINGLE_STENCIL, FMA>(h32, x32, y),
        }
    }

    /// The f32 product for stencil width `SW` in y: per x-line and block of eight y
    /// indices, the block's `(2 k1 - 1) SW` stencil entries are contiguous (one pointer,
    /// fixed offsets), summed into `SW` independent accumulators of eight lanes.
    #[inline(always)]
    fn product32_blocks<const SW: usize, const FMA: bool>(
        &self,
        h32: &[f32],
        x32: &[f32],
        y: &mut [f64],
    ) {
        let (n1, n2) = (self.n1, self.n2);
        let rows = 2 * self.k1 - 1;
        let nb = n2.div_ceil(8);
        let p2 = 8 * nb + SW - 1;
        let blk = rows * SW * 8;
        for (i, yl) in y.chunks_exact_mut(n2).enumerate().take(n1) {
            for (jb, yb) in yl.chunks_mut(8).enumerate() {
                let h = &h32[(i * nb + jb) * blk..(i * nb + jb + 1) * blk];
                let mut acc = [[0.0_f32; 8]; SW];
                // H streams from beyond L2: the block after next, a row at a time.
                let ahead = h.as_ptr().wrapping_add(PREFETCH_BLOCKS * blk);
                for (a, ha) in h.chunks_exact(SW * 8).enumerate() {
                    for c in 0..SW.div_ceil(2) {
                        prefetch(ahead.wrapping_add(a * SW * 8 + 16 * c));
                    }
                    let at = (i + a) * p2 + 8 * jb;
                    let x = &x32[at..at + 8 + SW - 1];
                    for b in 0..SW {
                        for l in 0..8 {
                            acc[b][l] = madd32::<FMA>(ha[b * 8 + l], x[b + l], acc[b][l]);
                        }
                    }
                }
                let mut sum = [0.0_f32; 8];
                for ab in &acc {
                    for l in 0..8 {
                        sum[l] += ab[l];
                    }
                }
                for (o, &v) in yb.iter_mut().zip(&sum) {
                    *o = f64::from(v);
                }
            }
        }
    }
}

/// Blocks ahead of the f32 product's current one that it prefetches.
const PREFETCH_BLOCKS: usize = 2;

/// Prefetch the cache line at `at` into L1 (no effect on memory; any address).
#[inline(always)]
pub(crate) fn prefetch<T>(at: *const T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch neither reads nor writes memory, whatever the address.
    unsafe {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        _mm_prefetch::<_MM_HINT_T0>(at.cast());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = at;
}
