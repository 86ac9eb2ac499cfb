//! Assembly of `H = A^T A + lambda I`, `A^T z` and `z^T z` straight into the diagonal
//! (DIA) layout that the products `H x` read (see [`NormalMatrix::dia`]).
//!
//! The basis is evaluated in polynomial form: on knot span `s` each of the `k` non-zero
//! basis functions is a polynomial of degree `k - 1` in the local coordinate
//! `u = (x - t_s) / (t_{s+1} - t_s)` in `[0, 1]`, its coefficients computed once per
//! knot vector by the Cox-de Boor recursion (6)-(7) on polynomials (any order, any
//! knots). A point then costs `k - 1` fused multiply-adds per basis function (Horner).
//!
//! For fixed orders the points are bucketed by knot cell (counting sort, O(points),
//! buffers kept in the fitter). A point's outer product `(bx bx^T) (x) (by by^T)` has
//! only `P1 x P2` distinct numbers (`P = k (k + 1) / 2` products `b_a b_b`, `a <= b`,
//! per direction: 10 x 10 for cubic), so each cell sums `px py^T` (100 multiply-adds
//! per point for cubic instead of 136 for the upper half of the 16 x 16 block); the
//! cells' sums become the DIA planes in [`cells`] (four cells per vector, each x-line
//! of H written once).

// `!(a > b)` deliberately treats NaN as invalid.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use glam::DVec2;

mod cells;

use super::NormalMatrix;
use crate::risk_map::basis::{KnotVector, MAX_ORDER};
use crate::risk_map::fit::simd::{simd_available, simd_pair};
use crate::risk_map::fit::work::Work;

/// Polynomial coefficients of the non-zero basis functions on every knot span of one
/// direction.
#[derive(Debug, Clone)]
pub(crate) struct SpanPolynomials {
    k: usize,
    /// `coef[(cell * k + p) * k + a]`: coefficient of `u^p` of `B_{cell + a}` on
    /// span `cell + k - 1` (zero on empty spans).
    coef: Vec<f64>,
    /// Left knot of each cell (m).
    start: Vec<f64>,
    /// `1 / (t_{s+1} - t_s)` of each cell (0 on empty spans).
    inv_width: Vec<f64>,
    /// `1 / spacing` of equal spans (else 0) and the domain's right end (m).
    scale: f64,
    end: f64,
    /// Per cell `[start, upper, inv_width]` side by side (upper = the next cell's
    /// start, infinite for the last), so the usual locate reads one cache line.
    bounds: Vec<[f64; 4]>,
}

impl SpanPolynomials {
    /// Cox-de Boor on polynomials in `u`: `x - t_i = (t_s - t_i) + h u`.
    pub(super) fn new(kv: &KnotVector) -> Self {
        let k = kv.order();
        let t = kv.knots();
        let cells = kv.num_basis() + 1 - k;
        let mut coef = vec![0.0; cells * k * k];
        let mut start = vec![0.0; cells];
        let mut inv_width = vec![0.0; cells];
        for c in 0..cells {
            let s = c + k - 1;
            let h = t[s + 1] - t[s];
            start[c] = t[s];
            if !(h > 0.0) {
                continue;
            }
            inv_width[c] = 1.0 / h;
            // cur[r][d]: coefficient of u^d of N_{s - p + 1 + r, p} at order p.
            let mut cur = [[0.0; MAX_ORDER]; MAX_ORDER];
            cur[0][0] = 1.0;
            for p in 2..=k {
                let mut next = [[0.0; MAX_ORDER]; MAX_ORDER];
                for r in 0..p {
                    let i = s + 1 + r - p;
                    // (x - t_i) / (t_{i+p-1} - t_i) N_{i,p-1}; N_{i,p-1} is cur[r - 1].
                    if r >= 1 {
                        let d = t[i + p - 1] - t[i];
                        if d > 0.0 {
                            mul_linear(&cur[r - 1], (t[s] - t[i]) / d, h / d, &mut next[r]);
                        }
                    }
                    // (t_{i+p} - x) / (t_{i+p} - t_{i+1}) N_{i+1,p-1}; that is cur[r].
                    if r + 1 < p {
                        let d = t[i + p] - t[i + 1];
                        if d > 0.0 {
                            mul_linear(&cur[r], (t[i + p] - t[s]) / d, -h / d, &mut next[r]);
                        }
                    }
                }
                cur = next;
            }
            for (a, poly) in cur.iter().enumerate().take(k) {
                for (p, &v) in poly.iter().enumerate().take(k) {
                    coef[(c * k + p) * k + a] = v;
                }
            }
        }
        let bounds = (0..cells)
            .map(|c| {
                let upper = start.get(c + 1).copied().unwrap_or(f64::INFINITY);
                [start[c], upper, inv_width[c], 0.0]
            })
            .collect();
        Self {
            k,
            coef,
            start,
            inv_width,
            scale: kv.uniform_spacing().map_or(0.0, |h| 1.0 / h),
            end: kv.domain().1,
            bounds,
        }
    }

    /// Knot cell (span - (k - 1)) and local coordinate `u` of `x` (in the domain).
    #[inline(always)]
    pub(super) fn locate(&self, kv: &KnotVector, x: f64) -> (usize, f64) {
        // Equal spans: the guessed cell is nearly always right; its bounds decide (the
        // cell `cell_of` returns, and the same `u`).
        if self.scale > 0.0 && x > self.start[0] && x < self.end {
            let last = self.bounds.len() - 1;
            let guess = (((x - self.start[0]) * self.scale) as usize).min(last);
            let [lo, hi, inv, _] = self.bounds[guess];
            if x >= lo && x < hi {
                return (guess, (x - lo) * inv);
            }
        }
        let c = self.cell_of(kv, x);
        (c, (x - self.start[c]) * self.inv_width[c])
    }

    /// The cell of [`KnotVector::find_span`], for equal spans by a guess and one
    /// branch-free correction each way (the guess is off by at most one cell through
    /// rounding), checked: anything else goes to `find_span`.
    #[inline(always)]
    fn cell_of(&self, kv: &KnotVector, x: f64) -> usize {
        let last = self.start.len() - 1;
        if self.scale > 0.0 && x > self.start[0] && x < self.end {
            let guess = (((x - self.start[0]) * self.scale) as usize).min(last);
            let c = guess - usize::from(guess > 0 && x < self.start[guess]);
            let c = c + usize::from(c < last && x >= self.start[c + 1]);
            let above = c == last || x < self.start[c + 1];
            if x >= self.start[c] && above {
                return c;
            }
        }
        kv.find_span(x) + 1 - self.k
    }

    /// The coefficients of cell `c`, `[p][a]` with stride `k`.
    #[inline(always)]
    fn cell(&self, c: usize) -> &[f64] {
        &self.coef[c * self.k * self.k..(c + 1) * self.k * self.k]
    }

    /// The `k` basis values at `u` in cell `c` into `out[..k]` (any order).
    #[inline]
    pub(super) fn eval_any(&self, c: usize, u: f64, out: &mut [f64; MAX_ORDER]) {
        let k = self.k;
        let cf = self.cell(c);
        out[..k].copy_from_slice(&cf[(k - 1) * k..k * k]);
        for p in (0..k - 1).rev() {
            for a in 0..k {
                out[a] = out[a] * u + cf[p * k + a];
            }
        }
    }
}

/// `out += poly * (a0 + a1 u)` (coefficients in increasing degree).
fn mul_linear(poly: &[f64; MAX_ORDER], a0: f64, a1: f64, out: &mut [f64; MAX_ORDER]) {
    for d in (0..MAX_ORDER).rev() {
        let lower = if d > 0 { poly[d - 1] } else { 0.0 };
        out[d] += a0 * poly[d] + a1 * lower;
    }
}

/// The assembly's basis polynomials and buffers (grown on demand, kept by the fitter).
#[derive(Debug, Clone)]
pub(crate) struct Assembly {
    polys: Polys,
    buf: Buffers,
}

/// The basis in polynomial form on each knot span, x and y.
#[derive(Debug, Clone)]
struct Polys {
    poly_x: SpanPolynomials,
    poly_y: SpanPolynomials,
    /// `poly_y`'s coefficients lane by lane (see [`cells::lane_coefficients`]).
    lanes_y: Vec<[f64; cells::LANES]>,
    /// AVX2 + FMA kernels available (checked once at construction).
    simd: bool,
    /// Sum the lower DIA planes too instead of copying their mirrors (the reference
    /// path of the tests; see `cells::gather_line`).
    sum_lower: bool,
}

/// The bucketing buffers (apart from [`Polys`], so the cell kernel gets both as
/// arguments that cannot alias).
#[derive(Debug, Clone, Default)]
struct Buffers {
    /// Usable points `[u, v, z]` (local coordinates in their cell) in input order,
    /// their knot cell, the cell offsets of the counting sort, its cursors, and the
    /// points in cell order (moved once, so the cell kernel reads them in sequence).
    raw: Vec<[f64; 3]>,
    cell: Vec<u32>,
    start: Vec<u32>,
    cursor: Vec<u32>,
    sorted: Vec<[f64; 3]>,
    /// Running counts of points over the knot cells of the per-point path (as
    /// `start` of the bucketed one), and the support counts' scratch (see
    /// [`sparse_coefficients`]).
    counts: Vec<u32>,
    support: Vec<u32>,
    /// The ring of the last `k1` columns of cells' sums, `[column][sum][cy]` (see
    /// [`cells`]).
    colbuf: Vec<f64>,
}

/// What an assembly counted.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Assembled {
    /// Points used and skipped (non-finite, or outside the area).
    pub(crate) used: usize,
    pub(crate) skipped: usize,
    /// `z^T z` of the used points.
    pub(crate) zz: f64,
    /// Coefficients with fewer than [`SPARSE_SUPPORT_POINTS`] points in their support.
    pub(crate) sparse: usize,
}

/// A coefficient with fewer points than this in its support (`k1 x k2` knot cells) is
/// set by the regularisation rather than the data (see [`sparse_coefficients`]).
pub(crate) const SPARSE_SUPPORT_POINTS: u32 = 2;

/// The knots of the fit, x and y.
pub(crate) type Knots<'a> = [&'a KnotVector; 2];

/// Whether `p` lies in the area (closed) and `z` is finite.
fn usable([kx, ky]: Knots<'_>, p: DVec2, z: f64) -> bool {
    let (xa, xb) = kx.domain();
    let (ya, yb) = ky.domain();
    p.x >= xa && p.x <= xb && p.y >= ya && p.y <= yb && z.is_finite()
}

impl Assembly {
    /// The polynomials of `knots` and empty buffers.
    pub(crate) fn new([kx, ky]: Knots<'_>) -> Self {
        let poly_y = SpanPolynomials::new(ky);
        Self {
            polys: Polys {
                poly_x: SpanPolynomials::new(kx),
                lanes_y: cells::lane_coefficients(&poly_y),
                poly_y,
                simd: simd_available(),
                sum_lower: false,
            },
            buf: Buffers::default(),
        }
    }

    /// Assemble `H = A^T A + lambda I` into `h` and `A^T z` into `rhs` (both zeroed
    /// here) from `points`. With `fused` (its padded vector holding c, its f32 buffers
    /// allocated) also `fused.hc = H c` and H rounded to f32 into `fused.h32`
    /// ([`Work::product_rounding_lines`]), line by line as each x-line of H is complete
    /// and still in cache.
    pub(crate) fn run(
        &mut self,
        knots: Knots<'_>,
        lambda: f64,
        points: impl IntoIterator<Item = (DVec2, f64)>,
        h: &mut NormalMatrix,
        rhs: &mut [f64],
        fused: Option<&mut Work>,
    ) -> Assembled {
        let mut zz = 0.0;
        let (k1, k2) = (h.k1, h.k2);
        let mut out = Sums {
            h: &mut *h,
            rhs: &mut *rhs,
            zz: &mut zz,
            fused,
        };
        // The bucketed kernels write every entry of H and A^T z.
        let (used, skipped) = match (k1, k2) {
            (4, 4) => self.bucketed::<4, 4, 10, 10>(knots, lambda, points, &mut out),
            (3, 3) => self.bucketed::<3, 3, 6, 6>(knots, lambda, points, &mut out),
            (2, 2) => self.bucketed::<2, 2, 3, 3>(knots, lambda, points, &mut out),
            _ => self.per_point_any(knots, lambda, points, &mut out),
        };
        // Points per cell: the counting sort's offsets, or the per-point path's counts.
        let buf = &mut self.buf;
        let ncy = h.n2 + 1 - k2;
        let prefix = if matches!((k1, k2), (4, 4) | (3, 3) | (2, 2)) {
            &buf.start
        } else {
            &buf.counts
        };
        let sparse = sparse_coefficients([h.n1, h.n2], [k1, k2], ncy, prefix, &mut buf.support);
        Assembled {
            used,
            skipped,
            zz,
            sparse,
        }
    }

    /// Bucket the usable points by knot cell (`[u, v, z]` in `raw`, counting sort into
    /// `sorted`, offsets in `start`), then run the cell kernel.
    fn bucketed<const K1: usize, const K2: usize, const P1: usize, const P2: usize>(
        &mut self,
        knots: Knots<'_>,
        lambda: f64,
        points: impl IntoIterator<Item = (DVec2, f64)>,
        out: &mut Sums<'_>,
    ) -> (usize, usize) {
        let (ncx, ncy) = (out.h.n1 + 1 - K1, out.h.n2 + 1 - K2);
        let cells = ncx * ncy;
        let Buffers {
            raw,
            cell,
            start,
            cursor,
            sorted,
            ..
        } = &mut self.buf;
        let (px, py) = (&self.polys.poly_x, &self.polys.poly_y);
        raw.clear();
        cell.clear();
        // The counting sort's counts (at `c + 1`) in the same pass.
        start.clear();
        start.resize(cells + 1, 0);
        let mut skipped = 0;
        for (p, z) in points {
            if !usable(knots, p, z) {
                skipped += 1;
                continue;
            }
            let (cx, u) = px.locate(knots[0], p.x);
            let (cy, v) = py.locate(knots[1], p.y);
            let c = cx * ncy + cy;
            raw.push([u, v, z]);
            cell.push(c as u32);
            start[c + 1] += 1;
        }
        let used = raw.len();
        for k in 1..=cells {
            start[k] += start[k - 1];
        }
        cursor.clear();
        cursor.extend_from_slice(&start[..cells]);
        sorted.clear();
        sorted.resize(used, [0.0; 3]);
        for (p, &c) in raw.iter().zip(cell.iter()) {
            let d = &mut cursor[c as usize];
            sorted[*d as usize] = *p;
            *d += 1;
        }
        self.polys
            .cells_simd::<K1, K2, P1, P2>(&mut self.buf, lambda, out);
        (used, skipped)
    }

    /// Any orders: each point adds the upper half of its outer product to the DIA
    /// planes directly (no bucketing), then the lower half by symmetry and lambda.
    fn per_point_any(
        &mut self,
        knots: Knots<'_>,
        lambda: f64,
        points: impl IntoIterator<Item = (DVec2, f64)>,
        out: &mut Sums<'_>,
    ) -> (usize, usize) {
        out.h.dia.fill(0.0);
        out.rhs.fill(0.0);
        let (k1, k2) = (out.h.k1, out.h.k2);
        let (sw, ss, n2) = (out.h.sw, out.h.ss, out.h.n2);
        let (mut used, mut skipped) = (0, 0);
        let mut bx = [0.0; MAX_ORDER];
        let mut by = [0.0; MAX_ORDER];
        let ncy = n2 + 1 - k2;
        // Points per cell at `c + 1`, summed into running counts at the end.
        let counts = &mut self.buf.counts;
        counts.clear();
        counts.resize((out.h.n1 + 1 - k1) * ncy + 1, 0);
        for (p, z) in points {
            if !usable(knots, p, z) {
                skipped += 1;
                continue;
            }
            used += 1;
            let (cx, u) = self.polys.poly_x.locate(knots[0], p.x);
            let (cy, v) = self.polys.poly_y.locate(knots[1], p.y);
            counts[cx * ncy + cy + 1] += 1;
            self.polys.poly_x.eval_any(cx, u, &mut bx);
            self.polys.poly_y.eval_any(cy, v, &mut by);
            for ai in 0..k1 {
                for aj in 0..k2 {
                    let wa = bx[ai] * by[aj];
                    out.rhs[(cx + ai) * n2 + cy + aj] += wa * z;
                    let base = ((cx + ai) * ss) * n2 + cy + aj;
                    for bi in ai..k1 {
                        let s = wa * bx[bi];
                        let first = if bi == ai { aj } else { 0 };
                        for bj in first..k2 {
                            let e = (bi + k1 - 1 - ai) * sw + (bj + k2 - 1 - aj);
                            out.h.dia[base + e * n2] += s * by[bj];
                        }
                    }
                }
            }
            *out.zz += z * z;
        }
        for c in 1..self.buf.counts.len() {
            self.buf.counts[c] += self.buf.counts[c - 1];
        }
        let h = &mut *out.h;
        h.mirror_dia();
        let centre = (k1 - 1) * h.sw + (k2 - 1);
        for i in 0..h.n1 {
            let at = h.dia_index(centre, i, 0);
            for v in &mut h.dia[at..at + h.n2] {
                *v += lambda;
            }
        }
        if let Some(w) = out.fused.as_deref_mut() {
            w.product_rounding_lines(out.h, 0..out.h.n1);
        }
        (used, skipped)
    }
}

impl Polys {
    simd_pair! {
        /// [`Self::cells`] for this CPU.
        fn cells_simd / cells_avx2 <K1: usize, K2: usize, P1: usize, P2: usize>(
            &self,
            buf: &mut Buffers,
            lambda: f64,
            out: &mut Sums<'_>,
        ) -> () = cells if simd
    }
}

/// Where the assembly sums: H, `A^T z` and `z^T z`; and the fused product, if any
/// (see [`Assembly::run`]).
struct Sums<'a> {
    h: &'a mut NormalMatrix,
    rhs: &'a mut [f64],
    zz: &'a mut f64,
    fused: Option<&'a mut Work>,
}

impl NormalMatrix {
    /// Fill the lower DIA planes from the upper ones: `H((i,j), (i+di, j+dj)) =
    /// H((i+di, j+dj), (i,j))`.
    fn mirror_dia(&mut self) {
        let (k1, k2) = (self.k1, self.k2);
        let (n1, n2, sw) = (self.n1, self.n2 as isize, self.sw);
        for di in 0..k1 {
            for dj in -(k2 as isize - 1)..k2 as isize {
                if di == 0 && dj <= 0 {
                    continue;
                }
                let e = (di + k1 - 1) * sw + (dj + k2 as isize - 1) as usize;
                let e2 = (k1 - 1 - di) * sw + (k2 as isize - 1 - dj) as usize;
                let (j0, j1) = ((-dj).max(0), (n2 - dj).min(n2));
                let len = (j1 - j0) as usize;
                for i in 0..n1.saturating_sub(di) {
                    let src = self.dia_index(e, i, j0 as usize);
                    let dst = self.dia_index(e2, i + di, (j0 + dj) as usize);
                    self.dia.copy_within(src..src + len, dst);
                }
            }
        }
    }
}

/// The coefficients with fewer than [`SPARSE_SUPPORT_POINTS`] points in their support
/// (coefficient `(i, j)` covers the knot cells `i - k1 + 1 ..= i` by `j - k2 + 1 ..= j`
/// that exist), from the running count of points over the cells `cx * ncy + cy`
/// (`prefix[c]` = points in the cells before `c`); `support` is scratch. There the fit
/// follows the regularisation (towards 0: no risk), not the data.
fn sparse_coefficients(
    [n1, n2]: [usize; 2],
    [k1, k2]: [usize; 2],
    ncy: usize,
    prefix: &[u32],
    support: &mut Vec<u32>,
) -> usize {
    let ncx = n1 + 1 - k1;
    // Along y first: support[cx n2 + j] = the points of cells (cx, j - k2 + 1 ..= j).
    // (Then one line of support counts per coefficient.)
    support.clear();
    support.resize((ncx + 1) * n2, 0);
    let (support, points) = support.split_at_mut(ncx * n2);
    for cx in 0..ncx {
        let column = &prefix[cx * ncy..(cx + 1) * ncy + 1];
        for (j, s) in support[cx * n2..(cx + 1) * n2].iter_mut().enumerate() {
            let (lo, hi) = ((j + 1).saturating_sub(k2), j.min(ncy - 1));
            *s = column[hi + 1] - column[lo];
        }
    }
    let mut sparse = 0;
    for i in 0..n1 {
        points.fill(0);
        for cx in (i + 1).saturating_sub(k1)..=i.min(ncx - 1) {
            for (p, s) in points.iter_mut().zip(&support[cx * n2..(cx + 1) * n2]) {
                *p += s;
            }
        }
        sparse += points
            .iter()
            .filter(|&&p| p < SPARSE_SUPPORT_POINTS)
            .count();
    }
    sparse
}

/// Index of the unordered pair `(a, b)` of `0..k` in the order `(0,0), (0,1), ..,
/// (0,k-1), (1,1), ..`.
#[inline(always)]
const fn pair(k: usize, a: usize, b: usize) -> usize {
    let (a, b) = if a <= b { (a, b) } else { (b, a) };
    a * k - a * a.saturating_sub(1) / 2 + (b - a)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::risk_map::fit::{FitSettings, RiskMapFitter};

    fn hash(mut x: u64) -> f64 {
        x ^= x >> 33;
        x = x.wrapping_mul(0xff51afd7ed558ccd);
        x ^= x >> 33;
        x = x.wrapping_mul(0xc4ceb9fe1a85ec53);
        x ^= x >> 33;
        (x >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Clamped non-uniform knots over `[lo, lo + 3]` (a double interior knot if k >= 2).
    fn knots(k: usize, lo: f64) -> KnotVector {
        let mut t = vec![lo; k];
        let interior: &[f64] = if k >= 2 {
            &[0.3, 0.9, 0.9, 1.25, 1.7, 2.2, 2.6]
        } else {
            &[0.3, 0.9, 1.25, 1.7, 2.2, 2.6]
        };
        t.extend(interior.iter().map(|v| lo + v));
        t.extend(std::iter::repeat_n(lo + 3.0, k));
        KnotVector::new(t, k).unwrap()
    }

    #[test]
    fn span_polynomials_equal_the_basis_recursion() {
        for k in 1..=MAX_ORDER {
            for kv in [
                knots(k, -1.0),
                KnotVector::uniform(0.0, 5.0, 0.7, k).unwrap(),
            ] {
                let poly = SpanPolynomials::new(&kv);
                let (lo, hi) = kv.domain();
                for s in 0..400u64 {
                    let x = match s {
                        0 => lo,
                        1 => hi,
                        2 => lo + 0.9,
                        _ => lo + (hi - lo) * hash(s + 100 * k as u64),
                    };
                    let span = kv.find_span(x);
                    let mut want = [0.0; MAX_ORDER];
                    kv.basis(x, span, &mut want);
                    let (c, u) = poly.locate(&kv, x);
                    assert_eq!(c + k - 1, span);
                    let mut got = [0.0; MAX_ORDER];
                    poly.eval_any(c, u, &mut got);
                    for a in 0..k {
                        assert!(
                            (got[a] - want[a]).abs() <= 1e-13,
                            "k {k} x {x}: {got:?} vs {want:?}"
                        );
                    }
                }
            }
        }
    }

    /// The DIA assembly (bucketed kernels for orders (2,2), (3,3), (4,4), per point
    /// otherwise) against a dense sum over the points with the Piegl-Tiller basis, on
    /// non-uniform knots with a double knot: every entry of H, A^T z and z^T z to
    /// 1e-12 relative to the largest entry.
    #[test]
    fn dia_assembly_equals_the_dense_reference_for_orders_1_to_5() {
        for k1 in 1..=5 {
            for k2 in 1..=5 {
                let (kx, ky) = (knots(k1, -1.0), knots(k2, 2.0));
                let lambda = 0.03;
                let s = FitSettings::builder().lambda(lambda).build().unwrap();
                let mut f = RiskMapFitter::new(kx.clone(), ky.clone(), s).unwrap();
                let seed = 1000 * (k1 * 8 + k2) as u64;
                let mut pts: Vec<(DVec2, f64)> = (0..700u64)
                    .map(|m| {
                        let p = DVec2::new(
                            -1.0 + 3.0 * hash(seed + 3 * m),
                            2.0 + 3.0 * hash(seed + 3 * m + 1),
                        );
                        (p, 40.0 * hash(seed + 3 * m + 2) - 5.0)
                    })
                    .collect();
                // Points on knots, corners and edges.
                for (x, y) in [
                    (-1.0, 2.0),
                    (2.0, 5.0),
                    (-0.1, 2.9),
                    (2.0, 3.25),
                    (0.7, 5.0),
                ] {
                    pts.push((DVec2::new(x, y), 7.0));
                }
                f.assemble(pts.iter().copied());
                let (n1, n2) = (kx.num_basis(), ky.num_basis());
                let n = n1 * n2;
                let mut dense = vec![0.0; n * n];
                let mut rhs = vec![0.0; n];
                let mut zz = 0.0;
                for &(p, z) in &pts {
                    let (sx, sy) = (kx.find_span(p.x), ky.find_span(p.y));
                    let (mut bx, mut by) = ([0.0; MAX_ORDER], [0.0; MAX_ORDER]);
                    kx.basis(p.x, sx, &mut bx);
                    ky.basis(p.y, sy, &mut by);
                    let idx = |a: usize, b: usize| (sx + 1 - k1 + a) * n2 + sy + 1 - k2 + b;
                    for a in 0..k1 {
                        for b in 0..k2 {
                            rhs[idx(a, b)] += bx[a] * by[b] * z;
                            for c in 0..k1 {
                                for d in 0..k2 {
                                    dense[idx(a, b) * n + idx(c, d)] +=
                                        bx[a] * by[b] * bx[c] * by[d];
                                }
                            }
                        }
                    }
                    zz += z * z;
                }
                for i in 0..n {
                    dense[i * n + i] += lambda;
                }
                let hmax = dense.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
                let bmax = rhs.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
                assert!((f.zz - zz).abs() <= 1e-12 * zz);
                let (sw, ss) = (2 * k2 - 1, (2 * k1 - 1) * (2 * k2 - 1));
                for r in 0..n {
                    assert!((f.rhs[r] - rhs[r]).abs() <= 1e-12 * bmax, "{k1} {k2} {r}");
                    let (i, j) = (r / n2, r % n2);
                    for e in 0..ss {
                        let (di, dj) = ((e / sw) as isize - k1 as isize + 1, (e % sw) as isize);
                        let dj = dj - k2 as isize + 1;
                        let (i2, j2) = (i as isize + di, j as isize + dj);
                        let inside = i2 >= 0 && j2 >= 0 && i2 < n1 as isize && j2 < n2 as isize;
                        let want = if inside {
                            dense[r * n + (i2 as usize) * n2 + j2 as usize]
                        } else {
                            0.0
                        };
                        let got = f.h.dia[f.h.dia_index(e, i, j)];
                        assert!(
                            (got - want).abs() <= 1e-12 * hmax,
                            "orders ({k1},{k2}) row {r} entry ({di},{dj}): {got} vs {want}"
                        );
                    }
                }
                // Off-stencil couplings are zero in the dense sum.
                for r in 0..n {
                    for c in 0..n {
                        let (di, dj) = (
                            (c / n2) as isize - (r / n2) as isize,
                            (c % n2) as isize - (r % n2) as isize,
                        );
                        if di.unsigned_abs() >= k1 || dj.unsigned_abs() >= k2 {
                            assert_eq!(dense[r * n + c], 0.0);
                        }
                    }
                }
            }
        }
    }

    /// The lower DIA planes copied from their mirrors (the default) equal the summed
    /// ones (the reference path) bit for bit, with H, `A^T z` and `z^T z` otherwise
    /// the same too: both kernels (AVX2 + FMA where the CPU has them, portable),
    /// orders 2 to 4, uniform 0.5 m knots and non-uniform ones with a double knot, a
    /// cloud with empty and crowded cells and points on knot lines.
    #[test]
    fn mirrored_lower_planes_equal_the_summed_ones_bit_for_bit() {
        for k in 2..=4 {
            let layouts = [
                (knots(k, -1.0), knots(k, 2.0)),
                (
                    KnotVector::uniform(-6.0, 5.5, 0.5, k).unwrap(),
                    KnotVector::uniform(2.0, 9.0, 0.5, k).unwrap(),
                ),
            ];
            for (kx, ky) in layouts {
                let ((xa, xb), (ya, yb)) = (kx.domain(), ky.domain());
                let mut pts: Vec<(DVec2, f64)> = (0..2500u64)
                    .map(|m| {
                        let (u, v) = (hash(3 * m + 7), hash(3 * m + 8));
                        let p = DVec2::new(xa + (xb - xa) * u * u, ya + (yb - ya) * v);
                        (p, 30.0 * hash(3 * m + 9) - 4.0)
                    })
                    .collect();
                for &x in kx.knots() {
                    pts.push((DVec2::new(x, ya + 0.3 * (yb - ya)), 2.0));
                }
                for simd in [false, simd_available()] {
                    let mut sums = Vec::new();
                    for sum_lower in [false, true] {
                        let mut h = NormalMatrix::new(&kx, &ky);
                        h.dia.fill(f64::NAN);
                        let mut rhs = vec![f64::NAN; h.n1 * h.n2];
                        let mut a = Assembly::new([&kx, &ky]);
                        a.polys.simd = simd;
                        a.polys.sum_lower = sum_lower;
                        let done = a.run(
                            [&kx, &ky],
                            0.02,
                            pts.iter().copied(),
                            &mut h,
                            &mut rhs,
                            None,
                        );
                        assert_eq!(done.used, pts.len());
                        sums.push((h.dia, rhs, done.zz));
                    }
                    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert!(
                        sums[0].0.iter().all(|v| v.is_finite()),
                        "every entry written"
                    );
                    assert_eq!(
                        bits(&sums[0].0),
                        bits(&sums[1].0),
                        "H, order {k}, simd {simd}"
                    );
                    assert_eq!(bits(&sums[0].1), bits(&sums[1].1), "A^T z");
                    assert_eq!(sums[0].2.to_bits(), sums[1].2.to_bits(), "z^T z");
                }
            }
        }
    }

    /// The uniform-knot fast path of the cell search is `find_span` exactly: on every
    /// knot, one ulp either side of it, at the ends, outside and at random.
    #[test]
    fn cell_search_equals_find_span() {
        for (lo, hi, h, k) in [
            (-30.0, 30.0, 0.5, 4),
            (-22.0, 22.0, 0.5, 4),
            (0.1, 7.3, 0.7, 3),
        ] {
            let kv = KnotVector::uniform(lo, hi, h, k).unwrap();
            let poly = SpanPolynomials::new(&kv);
            assert!(poly.scale > 0.0);
            let mut xs = vec![lo, hi, lo - 1.0, hi + 1.0, f64::NAN];
            for &t in kv.knots() {
                xs.extend([t, t.next_down(), t.next_up()]);
            }
            xs.extend((0..2000u64).map(|s| lo + (hi - lo) * hash(s + 17)));
            for x in xs {
                let want = kv.find_span(x) + 1 - k;
                assert_eq!(poly.cell_of(&kv, x), want, "x {x}");
                // The fast path of `locate`: the same cell and bit for bit the same u.
                let (c, u) = poly.locate(&kv, x);
                let u_want = (x - poly.start[want]) * poly.inv_width[want];
                assert_eq!(c, want, "x {x}");
                assert_eq!(u.to_bits(), u_want.to_bits(), "x {x}");
            }
        }
    }

    /// A random cloud over uniform 0.5 m cubic knots (the default) with points on knot
    /// lines, on the edges and corners, several cells empty and some crowded: the
    /// bucketed kernel (four cells per vector, H written line by line) against the
    /// per-point reference, every entry of H, A^T z and z^T z to 1e-12 relative to the
    /// largest; the lower planes are exactly the mirrored upper ones (the solver's
    /// sparse trial product relies on it).
    #[test]
    fn bucketed_kernel_equals_the_per_point_assembly_on_default_knots() {
        let (kx, ky) = (
            KnotVector::uniform(-6.0, 5.5, 0.5, 4).unwrap(),
            KnotVector::uniform(2.0, 9.0, 0.5, 4).unwrap(),
        );
        let mut pts: Vec<(DVec2, f64)> = Vec::new();
        for m in 0..3000u64 {
            let (u, v) = (hash(3 * m), hash(3 * m + 1));
            // The cloud thins out towards +x: empty cells there, crowded ones at -x.
            let p = DVec2::new(-6.0 + 11.5 * u * u, 2.0 + 7.0 * v);
            pts.push((p, 30.0 * hash(3 * m + 2) - 4.0));
        }
        for (a, &x) in kx.knots().iter().enumerate() {
            for &y in &ky.knots()[..ky.knots().len() - 1] {
                pts.push((DVec2::new(x, y), a as f64 * 0.1));
            }
        }
        for (x, y) in [
            (-6.0, 2.0),
            (5.5, 9.0),
            (-6.0, 9.0),
            (5.5, 2.0),
            (1.3, 9.0),
            (5.5, 4.4),
        ] {
            pts.push((DVec2::new(x, y), 3.0));
        }
        let lambda = 0.01;
        let (mut h, mut h_ref) = (NormalMatrix::new(&kx, &ky), NormalMatrix::new(&kx, &ky));
        let n = h.n1 * h.n2;
        let (mut rhs, mut rhs_ref) = (vec![f64::NAN; n], vec![f64::NAN; n]);
        h.dia.fill(f64::NAN);
        let mut a = Assembly::new([&kx, &ky]);
        let done = a.run(
            [&kx, &ky],
            lambda,
            pts.iter().copied(),
            &mut h,
            &mut rhs,
            None,
        );
        let (mut zz_ref, mut sums) = (0.0, 0);
        let mut out = Sums {
            h: &mut h_ref,
            rhs: &mut rhs_ref,
            zz: &mut zz_ref,
            fused: None,
        };
        a.per_point_any([&kx, &ky], lambda, pts.iter().copied(), &mut out);
        assert_eq!(done.used, pts.len());
        assert!((done.zz - zz_ref).abs() <= 1e-12 * zz_ref);
        let hmax = h_ref.dia.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let bmax = rhs_ref.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        for (k, (&got, &want)) in h.dia.iter().zip(&h_ref.dia).enumerate() {
            assert!(
                (got - want).abs() <= 1e-12 * hmax,
                "H entry {k}: {got} vs {want}"
            );
            sums += usize::from(want != 0.0);
        }
        for (got, want) in rhs.iter().zip(&rhs_ref) {
            assert!((got - want).abs() <= 1e-12 * bmax, "{got} vs {want}");
        }
        assert!(sums > n * 30, "a dense stencil: {sums} non-zero entries");
        // Exact symmetry: entry (di, dj) of row (i, j) is entry (-di, -dj) of row
        // (i + di, j + dj).
        let (k1, k2, sw) = (h.k1 as isize, h.k2 as isize, h.sw);
        for i in 0..h.n1 as isize {
            for j in 0..h.n2 as isize {
                for di in 1 - k1..k1 {
                    for dj in 1 - k2..k2 {
                        let (i2, j2) = (i + di, j + dj);
                        if i2 < 0 || j2 < 0 || i2 >= h.n1 as isize || j2 >= h.n2 as isize {
                            continue;
                        }
                        let e = ((di + k1 - 1) as usize) * sw + (dj + k2 - 1) as usize;
                        let e2 = ((k1 - 1 - di) as usize) * sw + (k2 - 1 - dj) as usize;
                        let a = h.dia[h.dia_index(e, i as usize, j as usize)];
                        let b = h.dia[h.dia_index(e2, i2 as usize, j2 as usize)];
                        assert_eq!(a.to_bits(), b.to_bits(), "({i},{j}) ({di},{dj})");
                    }
                }
            }
        }
    }
}
