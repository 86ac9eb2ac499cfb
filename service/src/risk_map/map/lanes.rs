//! The power form at several points at once: one point per AVX2 lane, so the Horner
//! steps of four points run as one vector operation each instead of one latency-bound
//! scalar chain per point (the four body points of a J1 sample fill the lanes).
//!
//! Per lane the operations are those of [`PowerForm::eval`] in the same order (the
//! same clamp, cell, Horner steps, scaling and clamp at 0; multiplications and
//! additions, never fused), so every result equals the one-point evaluation bit for
//! bit (tested). Orders other than the fit's 4 x 4, and CPUs without AVX2, evaluate
//! point by point.

use glam::DVec2;

use super::PowerForm;

/// Points per kernel call (one AVX2 vector of f64).
const LANES: usize = 4;

impl PowerForm {
    /// `eval(p, 0)[0]` at every point of `pts` into `out` (of the same length).
    #[inline]
    pub(super) fn values_many(&self, pts: &[DVec2], out: &mut [f64]) {
        self.many::<0>(pts, &mut |i, e| out[i] = e[0]);
    }

    /// `eval(p, 1)`'s value and gradient at every point of `pts` into `out` (of the
    /// same length).
    #[inline]
    pub(super) fn value_gradients_many(&self, pts: &[DVec2], out: &mut [(f64, DVec2)]) {
        self.many::<1>(pts, &mut |i, e| out[i] = (e[0], DVec2::new(e[1], e[2])));
    }

    /// `put(i, [f, f_x, f_y])` for every point `i` of `pts` (the derivatives only for
    /// `N = 1`): the lane kernel for groups of four where it applies, else
    /// [`PowerForm::eval`] point by point.
    #[inline(always)]
    fn many<const N: usize>(&self, pts: &[DVec2], put: &mut impl FnMut(usize, [f64; 3])) {
        #[cfg(target_arch = "x86_64")]
        if (self.k1, self.k2) == (4, 4) && crate::model::avx2() {
            // SAFETY: the CPU has AVX2.
            return unsafe { self.many_avx2::<N>(pts, put) };
        }
        for (i, &p) in pts.iter().enumerate() {
            let e = self.eval(p, N);
            put(i, [e[0], e[1], e[2]]);
        }
    }

    /// [`PowerForm::many`] for order 4 x 4 on AVX2: groups of four points (the last
    /// group padded with its first point, whose extra results are dropped).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn many_avx2<const N: usize>(
        &self,
        pts: &[DVec2],
        put: &mut impl FnMut(usize, [f64; 3]),
    ) {
        for (g, chunk) in pts.chunks(LANES).enumerate() {
            let m = chunk.len();
            let at = |l: usize| chunk[if l < m { l } else { 0 }];
            let p = [at(0), at(1), at(2), at(3)];
            // SAFETY: the CPU has AVX2 (this function's precondition).
            let e = unsafe { self.lanes44::<N>(&p) };
            for (l, e) in e.iter().enumerate().take(chunk.len()) {
                put(g * LANES + l, *e);
            }
        }
    }

    /// `[f, f_x, f_y]` at four points for order 4 x 4: [`PowerForm::eval`]'s steps
    /// (`clamp_to`, `locate`, `horner` with `n = N`, the scaling) lane by lane.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn lanes44<const N: usize>(&self, p: &[DVec2; LANES]) -> [[f64; 3]; LANES] {
        use std::arch::x86_64::*;
        let (px, py) = (
            _mm256_setr_pd(p[0].x, p[1].x, p[2].x, p[3].x),
            _mm256_setr_pd(p[0].y, p[1].y, p[2].y, p[3].y),
        );
        let (x, out_x) = self.clamp_locate(0, px);
        let (y, out_y) = self.clamp_locate(1, py);
        let ((ti, u), (tj, v)) = (x, y);
        // cell offsets (i c1 + j) 16: small integers, exact in f64
        let c1 = _mm256_set1_pd(self.cells[1] as f64);
        let cells = _mm256_cvttpd_epi32(_mm256_add_pd(_mm256_mul_pd(ti, c1), tj));
        let mut idx = [0i32; LANES];
        // SAFETY: `idx` holds four i32 (16 bytes, unaligned store).
        unsafe { _mm_storeu_si128(idx.as_mut_ptr().cast(), cells) };
        let cell = |l: usize| {
            let o = idx[l] as usize * 16;
            &self.table[o..o + 16]
        };
        let a = [cell(0), cell(1), cell(2), cell(3)];
        let zero = _mm256_setzero_pd();
        let (mut r0, mut r1) = ([zero; 4], [zero; 4]);
        for q in (0..4).rev() {
            // row q of each lane's cell (the coefficients of v^q u^0..3), transposed
            // SAFETY: each cell slice has 16 entries, rows q = 0..4 of 4.
            let row = |l: usize| unsafe { _mm256_loadu_pd(a[l][4 * q..4 * q + 4].as_ptr()) };
            let rows = [row(0), row(1), row(2), row(3)];
            let col = transpose4(rows);
            for pr in 0..4 {
                if N >= 1 {
                    r1[pr] = _mm256_add_pd(_mm256_mul_pd(r1[pr], v), r0[pr]);
                }
                r0[pr] = _mm256_add_pd(_mm256_mul_pd(r0[pr], v), col[pr]);
            }
        }
        let (mut f, mut fu, mut fv) = (zero, zero, zero);
        for pr in (0..4).rev() {
            if N >= 1 {
                fu = _mm256_add_pd(_mm256_mul_pd(fu, u), f);
                fv = _mm256_add_pd(_mm256_mul_pd(fv, u), r1[pr]);
            }
            f = _mm256_add_pd(_mm256_mul_pd(f, u), r0[pr]);
        }
        // derivatives across a clamped coordinate are scaled by 0
        let sx = _mm256_blendv_pd(_mm256_set1_pd(self.scale[0]), zero, out_x);
        let sy = _mm256_blendv_pd(_mm256_set1_pd(self.scale[1]), zero, out_y);
        let (fs, gx, gy) = (
            lanes_of(f),
            lanes_of(_mm256_mul_pd(fu, sx)),
            lanes_of(_mm256_mul_pd(fv, sy)),
        );
        std::array::from_fn(|l| {
            // the scalar clamp at 0 (the same result for -0.0 and NaN as `eval`'s)
            let fl = if self.nonneg { fs[l].max(0.0) } else { fs[l] };
            [fl, gx[l], gy[l]]
        })
    }

    /// `clamp_to` and `locate` in direction `d` for four coordinates: `((cell index as
    /// f64, local coordinate), outside mask)`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[inline]
    fn clamp_locate(
        &self,
        d: usize,
        c: std::arch::x86_64::__m256d,
    ) -> (
        (std::arch::x86_64::__m256d, std::arch::x86_64::__m256d),
        std::arch::x86_64::__m256d,
    ) {
        use std::arch::x86_64::*;
        let (lo, hi) = (_mm256_set1_pd(self.origin[d]), _mm256_set1_pd(self.hi[d]));
        // NaN or below lo -> lo; above hi -> hi (`clamp_to`)
        let below = _mm256_cmp_pd::<_CMP_NGE_UQ>(c, lo);
        let above = _mm256_cmp_pd::<_CMP_GT_OQ>(c, hi);
        let c = _mm256_blendv_pd(_mm256_blendv_pd(c, hi, above), lo, below);
        let out = _mm256_or_pd(below, above);
        // s = (c - origin) scale; i = min(trunc(max(s, 0)), cells - 1); local s - i
        let s = _mm256_mul_pd(_mm256_sub_pd(c, lo), _mm256_set1_pd(self.scale[d]));
        let t = _mm256_round_pd::<{ _MM_FROUND_TO_ZERO | _MM_FROUND_NO_EXC }>(_mm256_max_pd(
            s,
            _mm256_setzero_pd(),
        ));
        let i = _mm256_min_pd(t, _mm256_set1_pd((self.cells[d] - 1) as f64));
        ((i, _mm256_sub_pd(s, i)), out)
    }
}

/// The 4 x 4 transpose: lane `l` of result `p` is lane `p` of input `l`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
pub(crate) fn transpose4(r: [std::arch::x86_64::__m256d; 4]) -> [std::arch::x86_64::__m256d; 4] {
    use std::arch::x86_64::*;
    let t0 = _mm256_unpacklo_pd(r[0], r[1]);
    let t1 = _mm256_unpackhi_pd(r[0], r[1]);
    let t2 = _mm256_unpacklo_pd(r[2], r[3]);
    let t3 = _mm256_unpackhi_pd(r[2], r[3]);
    [
        _mm256_permute2f128_pd::<0x20>(t0, t2),
        _mm256_permute2f128_pd::<0x20>(t1, t3),
        _mm256_permute2f128_pd::<0x31>(t0, t2),
        _mm256_permute2f128_pd::<0x31>(t1, t3),
    ]
}

/// The four lanes of `v`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn lanes_of(v: std::arch::x86_64::__m256d) -> [f64; 4] {
    let mut o = [0.0; 4];
    // SAFETY: `o` holds four f64 (unaligned store).
    unsafe { std::arch::x86_64::_mm256_storeu_pd(o.as_mut_ptr(), v) };
    o
}

#[cfg(test)]
mod tests {
    use super::super::RiskMap;
    use super::super::tests::pseudo_random;
    use crate::risk_map::{KnotVector, RiskField};
    use glam::DVec2;

    /// A uniform map of order `k x k`; `signed`: coefficients of both signs, else >= 0
    /// with zero patches (where the clamp at 0 acts).
    fn map(k: usize, signed: bool, seed: &mut u64) -> RiskMap {
        let kx = KnotVector::uniform(-3.0, 4.0, 0.9, k).unwrap();
        let ky = KnotVector::uniform(-1.0, 2.5, 0.6, k).unwrap();
        let n = kx.num_basis() * ky.num_basis();
        let c = (0..n)
            .map(|_| {
                let r = pseudo_random(seed);
                match signed {
                    true => 20.0 * r - 10.0,
                    false if r < 0.4 => 0.0,
                    false => 10.0 * r,
                }
            })
            .collect();
        RiskMap::new(kx, ky, c).unwrap()
    }

    /// Points inside, outside, on the knots and the domain's edges, and NaN.
    fn points(n: usize, seed: &mut u64) -> Vec<DVec2> {
        let special = [
            DVec2::new(f64::NAN, 0.3),
            DVec2::new(0.2, f64::NAN),
            DVec2::new(-3.0, -1.0),
            DVec2::new(4.0, 2.5),
            DVec2::new(-3.0 + 0.9 * 3.0, -1.0 + 0.6 * 2.0),
            DVec2::new(1e300, -1e300),
            DVec2::new(f64::INFINITY, f64::NEG_INFINITY),
        ];
        let mut pts: Vec<DVec2> = (0..n)
            .map(|_| {
                DVec2::new(
                    -3.5 + 8.0 * pseudo_random(seed),
                    -1.5 + 4.5 * pseudo_random(seed),
                )
            })
            .collect();
        for (i, s) in special.iter().enumerate() {
            let at = (7 * i) % n.max(1);
            if at < pts.len() {
                pts[at] = *s;
            }
        }
        pts
    }

    #[test]
    fn many_points_at_once_are_bit_identical_to_one_at_a_time() {
        let mut seed = 17;
        for (k, signed) in [(4, false), (4, true), (3, false), (5, true)] {
            let m = map(k, signed, &mut seed);
            assert!(m.has_power_form());
            for len in (0..=9).chain([64, 251]) {
                let pts = points(len, &mut seed);
                let mut vals = vec![f64::NAN; len];
                let mut vgs = vec![(f64::NAN, DVec2::NAN); len];
                m.risk_many(&pts, &mut vals);
                m.value_gradient_many(&pts, &mut vgs);
                for (i, &p) in pts.iter().enumerate() {
                    let at = format!("order {k} signed {signed} len {len} at {p}");
                    assert_eq!(vals[i].to_bits(), m.risk(p).to_bits(), "{at}");
                    let (v, g) = m.value_gradient(p);
                    let bits = |(v, g): (f64, DVec2)| [v, g.x, g.y].map(f64::to_bits);
                    assert_eq!(bits(vgs[i]), bits((v, g)), "{at}");
                }
            }
        }
    }

    #[test]
    fn many_points_without_the_power_form_use_the_spline_sums() {
        let mut seed = 23;
        let m = map(4, true, &mut seed).with_power_form(false);
        let pts = points(11, &mut seed);
        let mut vals = vec![0.0; pts.len()];
        m.risk_many(&pts, &mut vals);
        for (v, &p) in vals.iter().zip(&pts) {
            assert_eq!(v.to_bits(), m.risk(p).to_bits(), "at {p}");
        }
    }
}
