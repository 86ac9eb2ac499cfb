//! The x-line block preconditioner (`FitPreconditioner::LineBlock`, also the outer
//! factor of `FitPreconditioner::Kronecker`): a banded Cholesky of each x-line block
//! of H on the free set, [`LINES`] lines in lockstep, AVX2 sweeps when available.

// Index loops mirror the formulas.
#![allow(clippy::needless_range_loop)]

use super::LINES;
use crate::risk_map::basis::MAX_ORDER;
use crate::risk_map::fit::normal_matrix::NormalMatrix;
#[cfg(target_arch = "x86_64")]
use crate::risk_map::map::transpose4;

/// Calls the const-generic method `$this.$f::<B>(args)` with `B = $b` (a preconditioner
/// bandwidth `k2 - 1`, at most `MAX_ORDER - 1`), so that its row loops are unrolled.
macro_rules! by_bandwidth {
    ($b:expr, $this:ident . $f:ident ( $($arg:expr),* )) => {
        match $b {
            0 => $this.$f::<0>($($arg),*),
            1 => $this.$f::<1>($($arg),*),
            2 => $this.$f::<2>($($arg),*),
            3 => $this.$f::<3>($($arg),*),
            4 => $this.$f::<4>($($arg),*),
            5 => $this.$f::<5>($($arg),*),
            6 => $this.$f::<6>($($arg),*),
            _ => $this.$f::<{ MAX_ORDER - 1 }>($($arg),*),
        }
    };
}

impl NormalMatrix {
    /// Banded Cholesky `L L^T` of every x-line block `H_ii` (couplings `(i, j)` -
    /// `(i, j')`, `|j - j'| < k2`) restricted to the free set (`mask`); rows off the
    /// free set are zero rows (their solution is 0); group g of lines from row
    /// `from[g]` on (the rows before are kept). [`LINES`] lines are factored in
    /// lockstep (one lane each), all groups of lines row by row (their recurrences
    /// are independent, so they overlap); layout in `band`: see [`Work::band`](crate::risk_map::fit::work::Work::band). A
    /// pivot that is not clearly positive (only possible with lambda = 0) is replaced
    /// by the diagonal of H, which keeps the preconditioner symmetric positive
    /// definite.
    #[inline(always)]
    pub(crate) fn factor_lines(&self, hl: &[f64], mask: &[f64], from: &[usize], band: &mut [f64]) {
        match self.k2 {
            4 => self.factor_lines_k::<4>(hl, mask, from, band),
            3 => self.factor_lines_k::<3>(hl, mask, from, band),
            _ => self.factor_lines_k::<MAX_ORDER>(hl, mask, from, band),
        }
    }

    /// [`Self::factor_lines`] with at most `R >= k2` entries per row (`R = k2` lets
    /// the compiler keep a row in registers).
    #[inline(always)]
    fn factor_lines_k<const R: usize>(
        &self,
        hl: &[f64],
        mask: &[f64],
        from: &[usize],
        band: &mut [f64],
    ) {
        let k2 = self.k2;
        let b = k2 - 1;
        let (n1, n2) = (self.n1, self.n2);
        let gsz = n2 * k2 * LINES;
        let groups = n1.div_ceil(LINES);
        let load =
            |s: &[f64], at: usize| -> [f64; LINES] { s[at..at + LINES].try_into().expect("LINES") };
        for j in 0..n2 {
            // `R == k2` and the rows past the first b: a constant trip count.
            let tmax = if R == k2 && j >= b { R - 1 } else { b.min(j) };
            for g in 0..groups {
                if j < from[g] {
                    continue;
                }
                let i0 = g * LINES;
                let lanes = LINES.min(n1 - i0);
                let mut m = [0.0; LINES];
                for l in 0..lanes {
                    m[l] = mask[(i0 + l) * n2 + j];
                }
                let at = g * gsz + j * k2 * LINES;
                let mut row = [[0.0; LINES]; R];
                for t in 0..=tmax {
                    row[t] = load(hl, at + t * LINES);
                }
                for t in (1..=tmax).rev() {
                    let prev = at - t * k2 * LINES;
                    let c0 = load(band, prev);
                    let mut v = row[t];
                    for u in t + 1..=tmax {
                        let cu = load(band, prev + (u - t) * LINES);
                        for l in 0..LINES {
                            v[l] -= row[u][l] * cu[l];
                        }
                    }
                    for l in 0..LINES {
                        row[t][l] = v[l] * c0[l] * m[l];
                    }
                }
                let h = row[0];
                let mut d = h;
                for t in 1..=tmax {
                    for l in 0..LINES {
                        d[l] -= row[t][l] * row[t][l];
                    }
                }
                for l in 0..LINES {
                    let dd = if d[l] > 1e-12 * h[l] { d[l] } else { h[l] };
                    row[0][l] = if m[l] > 0.0 { 1.0 / dd.sqrt() } else { 0.0 };
                }
                for t in 0..k2 {
                    band[at + t * LINES..at + (t + 1) * LINES].copy_from_slice(&row[t]);
                }
            }
        }
    }

    /// The entries `H(r, r - t)`, `t < k2`, of the x-line blocks in the layout of
    /// [`Work::band`](crate::risk_map::fit::work::Work::band) (what [`Self::factor_lines`] factors); unused lanes get an
    /// identity row.
    #[inline(always)]
    pub(crate) fn gather_lines(&self, hl: &mut [f64]) {
        let (k1, k2) = (self.k1, self.k2);
        let b = k2 - 1;
        let (n1, n2) = (self.n1, self.n2);
        let mid = (k1 - 1) * self.sw;
        let gsz = n2 * k2 * LINES;
        for g in 0..n1.div_ceil(LINES) {
            let i0 = g * LINES;
            let gb = &mut hl[g * gsz..(g + 1) * gsz];
            for l in 0..LINES {
                for t in 0..k2 {
                    if i0 + l >= n1 {
                        let v = if t == 0 { 1.0 } else { 0.0 };
                        for j in 0..n2 {
                            gb[(j * k2 + t) * LINES + l] = v;
                        }
                        continue;
                    }
                    let at = self.dia_index(mid + b - t, i0 + l, 0);
                    let plane = &self.dia[at..at + n2];
                    for j in 0..n2 {
                        gb[(j * k2 + t) * LINES + l] = plane[j];
                    }
                }
            }
        }
    }

    /// `z = L^-1 r` for every x-line with the factors of [`Self::factor_lines`]
    /// ([`LINES`] lines per pass, one vector lane each; `s` holds the pass's values).
    /// With AVX2 the lines are read and written in 4 x 4 blocks transposed in
    /// registers.
    #[inline(always)]
    pub(crate) fn forward_lines(&self, band: &[f64], r: &[f64], z: &mut [f64], s: &mut [f64]) {
        let k2 = self.k2;
        let (n1, n2) = (self.n1, self.n2);
        let gsz = n2 * k2 * LINES;
        let gl = n2 * LINES;
        for g in 0..n1.div_ceil(LINES) {
            let i0 = g * LINES;
            let lanes = LINES.min(n1 - i0);
            let gb = &band[g * gsz..(g + 1) * gsz];
            #[cfg(target_arch = "x86_64")]
            if self.simd && lanes < LINES && s.len() >= 3 * gl {
                // The last, partial group: through zero-padded copies of its lines.
                let (s, rest) = s.split_at_mut(gl);
                let (tr, tz) = rest.split_at_mut(gl);
                tr[..lanes * n2].copy_from_slice(&r[i0 * n2..n1 * n2]);
                tr[lanes * n2..gl].fill(0.0);
                // SAFETY: avx2 + fma present; tr and tz hold LINES full lines.
                let j_start = unsafe { self.forward_blocks_avx2(gb, tr, tz, s, 0) };
                for j in j_start..n2 {
                    self.forward_step(gb, tr, tz, s, 0, LINES, j);
                }
                z[i0 * n2..n1 * n2].copy_from_slice(&tz[..lanes * n2]);
                continue;
            }
            #[allow(unused_mut)]
            let mut j_start = 0;
            #[cfg(target_arch = "x86_64")]
            if self.simd && lanes == LINES {
                // SAFETY: avx2 + fma present; the group has LINES full lines.
                j_start = unsafe { self.forward_blocks_avx2(gb, r, z, s, i0) };
            }
            for j in j_start..n2 {
                self.forward_step(gb, r, z, s, i0, lanes, j);
            }
        }
    }

    /// Row `j` of [`Self::forward_lines`] for lines `i0 .. i0 + lanes`.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn forward_step(
        &self,
        gb: &[f64],
        r: &[f64],
        z: &mut [f64],
        s: &mut [f64],
        i0: usize,
        lanes: usize,
        j: usize,
    ) {
        let k2 = self.k2;
        let n2 = self.n2;
        let mut v = [0.0; LINES];
        for l in 0..lanes {
            v[l] = r[(i0 + l) * n2 + j];
        }
        let row = &gb[j * k2 * LINES..(j + 1) * k2 * LINES];
        for t in 1..=(k2 - 1).min(j) {
            let prev = &s[(j - t) * LINES..(j - t + 1) * LINES];
            for l in 0..LINES {
                v[l] -= row[t * LINES + l] * prev[l];
            }
        }
        for l in 0..LINES {
            v[l] *= row[l];
        }
        s[j * LINES..(j + 1) * LINES].copy_from_slice(&v);
        for l in 0..lanes {
            z[(i0 + l) * n2 + j] = v[l];
        }
    }

    /// The rows `0 .. 4 floor(n2 / 4)` of [`Self::forward_lines`] for the full group
    /// at line `i0`; returns where the rest starts.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn forward_blocks_avx2(
        &self,
        gb: &[f64],
        r: &[f64],
        z: &mut [f64],
        s: &mut [f64],
        i0: usize,
    ) -> usize {
        // SAFETY: avx2 + fma present (this function's contract).
        unsafe { by_bandwidth!(self.k2 - 1, self.forward_blocks_b(gb, r, z, s, i0)) }
    }

    /// [`Self::forward_blocks_avx2`] for the bandwidth `B = k2 - 1`: the last `B` rows'
    /// values stay in registers and the oldest coupling is subtracted first, so the
    /// recurrence from one row to the next is one multiply-add and one multiply (the
    /// couplings before row `B` are zero in the factors, so the first rows need no
    /// special case).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn forward_blocks_b<const B: usize>(
        &self,
        gb: &[f64],
        r: &[f64],
        z: &mut [f64],
        s: &mut [f64],
        i0: usize,
    ) -> usize {
        use std::arch::x86_64::*;
        let k2 = self.k2;
        let n2 = self.n2;
        let jfull = n2 - n2 % 4;
        assert!(B + 1 == k2 && gb.len() >= n2 * k2 * LINES && s.len() >= n2 * LINES);
        assert!(r.len() >= (i0 + LINES) * n2 && z.len() >= (i0 + LINES) * n2);
        let (gp, sp) = (gb.as_ptr(), s.as_mut_ptr());
        // win[t - 1] = the values of row j - t (zero before row 0).
        let mut win = [[_mm256_setzero_pd(); LINES / 4]; B];
        for j0 in (0..jfull).step_by(4) {
            let mut t = [[_mm256_setzero_pd(); 4]; LINES / 4];
            for (h, th) in t.iter_mut().enumerate() {
                let mut rows = [_mm256_setzero_pd(); 4];
                for (l, row) in rows.iter_mut().enumerate() {
                    // SAFETY: (i0 + 4h + l) n2 + j0 + 3 < (i0 + LINES) n2 <= r.len().
                    *row = unsafe { _mm256_loadu_pd(r.as_ptr().add((i0 + 4 * h + l) * n2 + j0)) };
                }
                *th = transpose4(rows);
            }
            for jj in 0..4 {
                let j = j0 + jj;
                // SAFETY: j < n2 and t <= B < k2, so every offset is inside gb and s.
                unsafe {
                    let row = gp.add(j * k2 * LINES);
                    let mut v: [__m256d; LINES / 4] = std::array::from_fn(|h| t[h][jj]);
                    for tt in (1..=B).rev() {
                        for (h, vh) in v.iter_mut().enumerate() {
                            *vh = _mm256_fnmadd_pd(
                                _mm256_loadu_pd(row.add(tt * LINES + 4 * h)),
                                win[tt - 1][h],
                                *vh,
                            );
                        }
                    }
                    for (h, vh) in v.iter_mut().enumerate() {
                        *vh = _mm256_mul_pd(*vh, _mm256_loadu_pd(row.add(4 * h)));
                        _mm256_storeu_pd(sp.add(j * LINES + 4 * h), *vh);
                        t[h][jj] = *vh;
                    }
                    for tt in (1..B).rev() {
                        win[tt] = win[tt - 1];
                    }
                    if B > 0 {
                        win[0] = v;
                    }
                }
            }
            for (h, th) in t.iter().enumerate() {
                let rows = transpose4(*th);
                for (l, row) in rows.iter().enumerate() {
                    // SAFETY: as the loads above.
                    unsafe {
                        _mm256_storeu_pd(z.as_mut_ptr().add((i0 + 4 * h + l) * n2 + j0), *row)
                    };
                }
            }
        }
        jfull
    }

    /// `z = L^-T z` for every x-line (the back substitution of [`Self::forward_lines`]).
    #[inline(always)]
    pub(crate) fn back_lines(&self, band: &[f64], z: &mut [f64], s: &mut [f64]) {
        let k2 = self.k2;
        let (n1, n2) = (self.n1, self.n2);
        let gsz = n2 * k2 * LINES;
        let gl = n2 * LINES;
        for g in 0..n1.div_ceil(LINES) {
            let i0 = g * LINES;
            let lanes = LINES.min(n1 - i0);
            let gb = &band[g * gsz..(g + 1) * gsz];
            #[cfg(target_arch = "x86_64")]
            if self.simd && lanes < LINES && s.len() >= 2 * gl {
                // The last, partial group: through a zero-padded copy of its lines.
                let (s, rest) = s.split_at_mut(gl);
                let tz = &mut rest[..gl];
                tz[..lanes * n2].copy_from_slice(&z[i0 * n2..n1 * n2]);
                tz[lanes * n2..].fill(0.0);
                let jfull = n2 - n2 % 4;
                for j in (jfull..n2).rev() {
                    self.back_step(gb, tz, s, 0, LINES, j);
                }
                // SAFETY: avx2 + fma present; tz holds LINES full lines.
                unsafe { self.back_blocks_avx2(gb, tz, s, 0, jfull) };
                z[i0 * n2..n1 * n2].copy_from_slice(&tz[..lanes * n2]);
                continue;
            }
            let blocks = cfg!(target_arch = "x86_64") && self.simd && lanes == LINES;
            let jfull = if blocks { n2 - n2 % 4 } else { 0 };
            for j in (jfull..n2).rev() {
                self.back_step(gb, z, s, i0, lanes, j);
            }
            #[cfg(target_arch = "x86_64")]
            if blocks {
                // SAFETY: avx2 + fma present; the group has LINES full lines.
                unsafe { self.back_blocks_avx2(gb, z, s, i0, jfull) };
            }
        }
    }

    /// Row `j` of [`Self::back_lines`] for lines `i0 .. i0 + lanes`.
    #[inline(always)]
    fn back_step(
        &self,
        gb: &[f64],
        z: &mut [f64],
        s: &mut [f64],
        i0: usize,
        lanes: usize,
        j: usize,
    ) {
        let k2 = self.k2;
        let n2 = self.n2;
        let mut v = [0.0; LINES];
        for l in 0..lanes {
            v[l] = z[(i0 + l) * n2 + j];
        }
        for t in 1..=(k2 - 1).min(n2 - 1 - j) {
            let next = &s[(j + t) * LINES..(j + t + 1) * LINES];
            let lt = &gb[((j + t) * k2 + t) * LINES..((j + t) * k2 + t + 1) * LINES];
            for l in 0..LINES {
                v[l] -= lt[l] * next[l];
            }
        }
        let d = &gb[j * k2 * LINES..(j * k2 + 1) * LINES];
        for l in 0..LINES {
            v[l] *= d[l];
        }
        s[j * LINES..(j + 1) * LINES].copy_from_slice(&v);
        for l in 0..lanes {
            z[(i0 + l) * n2 + j] = v[l];
        }
    }

    /// The rows `jfull - 1 .. 0` (`jfull` a multiple of 4) of [`Self::back_lines`] for
    /// the full group at line `i0`, after the rows above `jfull`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn back_blocks_avx2(
        &self,
        gb: &[f64],
        z: &mut [f64],
        s: &mut [f64],
        i0: usize,
        jfull: usize,
    ) {
        // SAFETY: avx2 + fma present (this function's contract).
        unsafe { by_bandwidth!(self.k2 - 1, self.back_blocks_b(gb, z, s, i0, jfull)) }
    }

    /// [`Self::back_blocks_avx2`] for the bandwidth `B = k2 - 1`, the next `B` rows'
    /// values in registers (as [`Self::forward_blocks_b`]).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn back_blocks_b<const B: usize>(
        &self,
        gb: &[f64],
        z: &mut [f64],
        s: &[f64],
        i0: usize,
        jfull: usize,
    ) {
        use std::arch::x86_64::*;
        let k2 = self.k2;
        let n2 = self.n2;
        assert!(B + 1 == k2 && jfull.is_multiple_of(4) && jfull <= n2);
        assert!(gb.len() >= n2 * k2 * LINES && s.len() >= n2 * LINES);
        assert!(z.len() >= (i0 + LINES) * n2);
        let gp = gb.as_ptr();
        // win[t - 1] = the values of row j + t (zero past the last row): rows from
        // `jfull` on were solved by [`Self::back_step`] into `s`.
        let mut win = [[_mm256_setzero_pd(); LINES / 4]; B];
        for (t, wt) in win.iter_mut().enumerate() {
            let row = jfull + t;
            if row < n2 {
                // SAFETY: row < n2, so the LINES values of row `row` are inside s.
                *wt = std::array::from_fn(|h| unsafe {
                    _mm256_loadu_pd(s.as_ptr().add(row * LINES + 4 * h))
                });
            }
        }
        for j0 in (0..jfull).step_by(4).rev() {
            let mut t = [[_mm256_setzero_pd(); 4]; LINES / 4];
            for (h, th) in t.iter_mut().enumerate() {
                let mut rows = [_mm256_setzero_pd(); 4];
                for (l, row) in rows.iter_mut().enumerate() {
                    // SAFETY: (i0 + 4h + l) n2 + j0 + 3 < (i0 + LINES) n2 <= z.len().
                    *row = unsafe { _mm256_loadu_pd(z.as_ptr().add((i0 + 4 * h + l) * n2 + j0)) };
                }
                *th = transpose4(rows);
            }
            for jj in (0..4).rev() {
                let j = j0 + jj;
                // SAFETY: j + t < n2 (checked) and t < k2, so every offset is inside gb.
                unsafe {
                    let mut v: [__m256d; LINES / 4] = std::array::from_fn(|h| t[h][jj]);
                    for tt in (1..=B).rev() {
                        if j + tt >= n2 {
                            continue;
                        }
                        let lt = gp.add(((j + tt) * k2 + tt) * LINES);
                        for (h, vh) in v.iter_mut().enumerate() {
                            *vh = _mm256_fnmadd_pd(
                                _mm256_loadu_pd(lt.add(4 * h)),
                                win[tt - 1][h],
                                *vh,
                            );
                        }
                    }
                    let d = gp.add(j * k2 * LINES);
                    for (h, vh) in v.iter_mut().enumerate() {
                        *vh = _mm256_mul_pd(*vh, _mm256_loadu_pd(d.add(4 * h)));
                        t[h][jj] = *vh;
                    }
                    for tt in (1..B).rev() {
                        win[tt] = win[tt - 1];
                    }
                    if B > 0 {
                        win[0] = v;
                    }
                }
            }
            for (h, th) in t.iter().enumerate() {
                let rows = transpose4(*th);
                for (l, row) in rows.iter().enumerate() {
                    // SAFETY: as the loads above.
                    unsafe {
                        _mm256_storeu_pd(z.as_mut_ptr().add((i0 + 4 * h + l) * n2 + j0), *row)
                    };
                }
            }
        }
    }
}
