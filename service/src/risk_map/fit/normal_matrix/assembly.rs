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
        self.locate_with(self.uniform(), kv, x)
    }

    /// [`Self::locate`] with its equal-span numbers `fast` taken out once (see
    /// [`Self::uniform`]): a loop over a cloud keeps them in registers.
    #[inline(always)]
    pub(super) fn locate_with(
        &self,
        fast: Option<UniformCells<'_>>,
        kv: &KnotVector,
        x: f64,
    ) -> (usize, f64) {
        match fast.and_then(|f| f.locate(x)) {
            Some(found) => found,
            None => self.locate_slow(kv, x),
        }
    }

    /// The equal-span fast path's numbers (`None` for unequal spans).
    #[inline(always)]
    pub(super) fn uniform(&self) -> Option<UniformCells<'_>> {
        (self.scale > 0.0).then(|| UniformCells {
            x0: self.start[0],
            end: self.end,
            scale: self.scale,
            bounds: &self.bounds,
        })
    }

    /// [`Self::locate`] when the guessed cell is wrong (rare; out of the hot loop).
    #[cold]
    #[inline(never)]
    fn locate_slow(&self, kv: &KnotVector, x: f64) -> (usize, f64) {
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

/// The equal-span cell guess of [`SpanPolynomials::locate`], its numbers copied out.
#[derive(Debug, Clone, Copy)]
pub(super) struct UniformCells<'a> {
    x0: f64,
    end: f64,
    scale: f64,
    bounds: &'a [[f64; 4]],
}

impl UniformCells<'_> {
    /// The guessed cell and `u` if the guess holds `x` (nearly always; its bounds
    /// decide, so it is the cell `cell_of` returns, and the same `u`).
    #[inline(always)]
    fn locate(self, x: f64) -> Option<(usize, f64)> {
        if !(x > self.x0 && x < self.end) {
            return None;
        }
        // Finite and >= 0 here, where `as i64` truncates as `as usize` does (one
        // conversion; the unsigned one takes two and a select).
        let last = self.bounds.len() - 1;
        let guess = (((x - self.x0) * self.scale) as i64 as usize).min(last);
        let [lo, hi, inv, _] = self.bounds[guess];
        (x >= lo && x < hi).then_some((guess, (x - lo) * inv))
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
    /// Per knot cell: where its points start in `sorted` and how many there are (the
    /// cell kernel's input; with [`Self::place_direct`]'s gaps between cells), and
    /// the direct placement's `[next, end]` slots.
    first: Vec<u32>,
    count: Vec<u32>,
    fill: Vec<[u32; 2]>,
    /// Points past their cell's room in the direct placement, in input order.
    overflow: Vec<([f64; 3], u32)>,
    /// Room for this many points more than the last cloud had, per cell (grown when
    /// a cloud overflows it).
    slack: u32,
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

/// Most points the bucketing sizes its buffers for from an iterator's upper bound
/// alone (more come by push).
const MAX_PRESIZE: usize = 1 << 20;

/// The knots of the fit, x and y.
pub(crate) type Knots<'a> = [&'a KnotVector; 2];

/// Whether `p` lies in the area (closed) and `z` is finite.
fn usable(knots: Knots<'_>, p: DVec2, z: f64) -> bool {
    usable_in(area_of(knots), p, z)
}

/// The area `[x_min, x_max, y_min, y_max]` of `knots` (their domains).
#[inline(always)]
fn area_of([kx, ky]: Knots<'_>) -> [f64; 4] {
    let ((xa, xb), (ya, yb)) = (kx.domain(), ky.domain());
    [xa, xb, ya, yb]
}

/// [`usable`] with the area taken out once (a loop over a cloud keeps it in
/// registers instead of reloading the knots' ends per point).
#[inline(always)]
fn usable_in([xa, xb, ya, yb]: [f64; 4], p: DVec2, z: f64) -> bool {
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

    /// Bucket the usable points by knot cell (see [`Buffers::place_direct`] and
    /// [`Buffers::place_sorted`]), then run the cell kernel.
    fn bucketed<const K1: usize, const K2: usize, const P1: usize, const P2: usize>(
        &mut self,
        knots: Knots<'_>,
        lambda: f64,
        points: impl IntoIterator<Item = (DVec2, f64)>,
        out: &mut Sums<'_>,
    ) -> (usize, usize) {
        let (ncx, ncy) = (out.h.n1 + 1 - K1, out.h.n2 + 1 - K2);
        let cells = ncx * ncy;
        let (px, py) = (&self.polys.poly_x, &self.polys.poly_y);
        let at = Locator {
            knots,
            area: area_of(knots),
            polys: [px, py],
            fast: [px.uniform(), py.uniform()],
            ncy,
        };
        let buf = &mut self.buf;
        let (used, skipped) = if buf.count.len() == cells {
            buf.place_direct(&at, points)
        } else {
            buf.place_sorted(&at, points, cells)
        };
        // The running counts (`start`), for the sparse coefficients.
        buf.start.clear();
        buf.start.push(0);
        let mut total = 0;
        for &n in &buf.count {
            total += n;
            buf.start.push(total);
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

impl Buffers {
    /// Counting sort: the usable points `[u, v, z]` into `raw` in input order, their
    /// cells into `cell`, then into cell order in `sorted` (`first`, `count`).
    fn place_sorted(
        &mut self,
        at: &Locator<'_>,
        points: impl IntoIterator<Item = (DVec2, f64)>,
        cells: usize,
    ) -> (usize, usize) {
        let Buffers {
            raw,
            cell,
            start,
            cursor,
            sorted,
            first,
            count,
            ..
        } = self;
        // The counting sort's counts (at `c + 1`) in the same pass.
        start.clear();
        start.resize(cells + 1, 0);
        let mut skipped = 0;
        // `raw` and `cell` keep their length (the largest cloud's, at least the
        // iterator's bound) and are written by index, their pointers held in
        // registers; `used` says how many of them this cloud filled. Past that
        // length (an iterator longer than its bound) they grow by push.
        let mut points = points.into_iter();
        let (lower, upper) = points.size_hint();
        let want = upper.unwrap_or(lower).min(lower.max(MAX_PRESIZE));
        if raw.len() < want {
            raw.resize(want, [0.0; 3]);
            cell.resize(want, 0);
        }
        let mut used = 0;
        {
            let len = raw.len().min(cell.len());
            let (raw, cell) = (&mut raw[..len], &mut cell[..len]);
            while used < cell.len() {
                let Some((p, z)) = points.next() else { break };
                let Some((point, c)) = at.bucket(p, z) else {
                    skipped += 1;
                    continue;
                };
                raw[used] = point;
                cell[used] = c as u32;
                start[c + 1] += 1;
                used += 1;
            }
        }
        for (p, z) in points {
            let Some((point, c)) = at.bucket(p, z) else {
                skipped += 1;
                continue;
            };
            raw.truncate(used);
            cell.truncate(used);
            raw.push(point);
            cell.push(c as u32);
            start[c + 1] += 1;
            used += 1;
        }
        count.clear();
        count.extend_from_slice(&start[1..]);
        for k in 1..=cells {
            start[k] += start[k - 1];
        }
        first.clear();
        first.extend_from_slice(&start[..cells]);
        cursor.clear();
        cursor.extend_from_slice(&start[..cells]);
        // Zeroed before the scatter writes every slot (the counts sum to `used`): the
        // zeroing's sequential stores bring the lines into cache for the scatter's
        // scattered ones (0.8x the bucketing's time of a scatter into cold lines).
        sorted.clear();
        sorted.resize(used, [0.0; 3]);
        for (p, &c) in raw[..used].iter().zip(&cell[..used]) {
            let d = &mut cursor[c as usize];
            sorted[*d as usize] = *p;
            *d += 1;
        }
        (used, skipped)
    }

    /// The points straight into their cell's room in `sorted`, in one pass: each cell
    /// has room for the last cloud's count of it (`count`) plus `slack`, so a cloud
    /// like the last needs no second pass (the counting sort's copy in input order and
    /// scatter). A cell's points are in input order either way, so the cell kernel
    /// sums the same numbers in the same order. Points past their cell's room wait in
    /// `overflow`; if any, the cells are compacted into cell order with them
    /// (each cell's placed points, then its overflow ones) and `slack` grows.
    fn place_direct(
        &mut self,
        at: &Locator<'_>,
        points: impl IntoIterator<Item = (DVec2, f64)>,
    ) -> (usize, usize) {
        let Buffers {
            raw,
            cursor,
            sorted,
            first,
            count,
            fill,
            overflow,
            slack,
            ..
        } = self;
        let cells = count.len();
        fill.clear();
        first.clear();
        let mut room = 0u32;
        for &n in count.iter() {
            let end = room.saturating_add(n).saturating_add(*slack);
            first.push(room);
            fill.push([room, end]);
            room = end;
        }
        // Zeroed so the placement's scattered stores find their lines in cache (as
        // the counting sort's scatter); the gaps are never read.
        sorted.resize(room as usize, [0.0; 3]);
        sorted.as_flattened_mut().fill(0.0);
        overflow.clear();
        let (mut used, mut skipped) = (0, 0);
        for (p, z) in points {
            let Some((point, c)) = at.bucket(p, z) else {
                skipped += 1;
                continue;
            };
            used += 1;
            let f = &mut fill[c];
            match sorted.get_mut(f[0] as usize).filter(|_| f[0] < f[1]) {
                Some(slot) => {
                    *slot = point;
                    f[0] += 1;
                }
                None => overflow.push((point, c as u32)),
            }
        }
        for ((n, f), &a) in count.iter_mut().zip(fill.iter()).zip(first.iter()) {
            *n = f[0] - a;
        }
        if overflow.is_empty() {
            return (used, skipped);
        }
        // Compact: each cell's placed points, then its overflow points, at its start.
        *slack = (*slack * 2).clamp(1, MAX_SLACK);
        for &(_, c) in overflow.iter() {
            count[c as usize] += 1;
        }
        raw.clear();
        raw.resize(used, [0.0; 3]);
        cursor.clear();
        let mut start = 0;
        for c in 0..cells {
            let placed = (fill[c][0] - first[c]) as usize;
            let from = first[c] as usize;
            raw[start..start + placed].copy_from_slice(&sorted[from..from + placed]);
            first[c] = start as u32;
            cursor.push((start + placed) as u32);
            start += count[c] as usize;
        }
        for &(p, c) in overflow.iter() {
            let d = &mut cursor[c as usize];
            raw[*d as usize] = p;
            *d += 1;
        }
        std::mem::swap(raw, sorted);
        (used, skipped)
    }
}

/// Most room per cell beyond the last cloud's count of it (see
/// [`Buffers::place_direct`]).
const MAX_SLACK: u32 = 4;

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

/// The knot cell search of the bucketing, its equal-span numbers taken out once.
struct Locator<'a> {
    knots: Knots<'a>,
    /// [`area_of`] the knots.
    area: [f64; 4],
    polys: [&'a SpanPolynomials; 2],
    fast: [Option<UniformCells<'a>>; 2],
    ncy: usize,
}

impl Locator<'_> {
    /// `[u, v, z]` and the cell of a usable point (`None`: skipped).
    #[inline(always)]
    fn bucket(&self, p: DVec2, z: f64) -> Option<([f64; 3], usize)> {
        if !usable_in(self.area, p, z) {
            return None;
        }
        let (cx, u) = self.polys[0].locate_with(self.fast[0], self.knots[0], p.x);
        let (cy, v) = self.polys[1].locate_with(self.fast[1], self.knots[1], p.y);
        Some(([u, v, z], cx * self.ncy + cy))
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
mod tests;
