//! The cell kernel of the bucketed assembly, in two steps per column of knot cells `cx`:
//!
//! 1. [`LANES`] neighbouring cells along y at a time, one per vector lane (their points
//!    taken in lockstep, a missing point as a zero weight): each cell's `P1 x P2` sums
//!    `px py^T` and `K1 x K2` sums `bx by^T z`, accumulated in registers over the
//!    points and stored as vectors into the column's slot of a ring buffer, laid out
//!    `[sum][cy]` (contiguous along y, zero-padded at both ends);
//! 2. x-line `i` of H and of `A^T z` as soon as its last column is summed: every
//!    DIA plane `(di, dj)`, upper and lower, is the sum over the cells `(cx, cy)`
//!    sharing its two supports of one ring row shifted by `aj = j - cy`, written once
//!    (no zeroing of H, no read-modify-write, no mirroring pass).
//!
//! The sums are added in the order of the one-cell-at-a-time kernel that this replaced
//! (points in bucket order, cells by `cx` ascending then `cy` descending), so H, `A^T z`
//! and `z^T z` are bit for bit the same.

use super::{Buffers, Polys, Sums, pair};
use crate::risk_map::fit::normal_matrix::prefetch;
use crate::risk_map::fit::simd::madd;

/// Cells summed side by side (one vector lane each).
pub(super) const LANES: usize = 4;
/// Points per lane evaluated into the stack buffers before they are summed.
const SLOTS: usize = 8;
/// Zeros before (and after) a ring row: `j - aj` reaches `-(k2 - 1)`; a multiple of
/// [`LANES`] keeps the lanes' stores aligned to the row's start.
const PAD: usize = 8;
/// y indices of one DIA plane summed in registers at a time.
const BLOCK: usize = 16;

/// The basis coefficients of `LANES` cells along y lane by lane:
/// `out[(g * k + p) * k + a][l]` is the coefficient of `v^p` of the basis function `a`
/// of cell `LANES g + l` (0 past the last cell).
pub(super) fn lane_coefficients(poly: &super::SpanPolynomials) -> Vec<[f64; LANES]> {
    let k = poly.k;
    let cells = poly.start.len();
    let groups = cells.div_ceil(LANES);
    let mut out = vec![[0.0; LANES]; groups * k * k];
    for g in 0..groups {
        for l in 0..LANES.min(cells - g * LANES) {
            let cf = poly.cell(g * LANES + l);
            for pa in 0..k * k {
                out[g * k * k + pa][l] = cf[pa];
            }
        }
    }
    out
}

/// Sizes of the ring of column sums.
#[derive(Clone, Copy)]
struct Ring {
    /// Rows per column (`P1 P2` sums of H, then `K1 K2` of `A^T z`), row length.
    rows: usize,
    stride: usize,
}

impl Polys {
    /// H (all planes, lambda on the diagonal), `A^T z` and `z^T z` from the bucketed
    /// points in `buf` (see the module doc).
    #[inline(always)]
    pub(super) fn cells<
        const FMA: bool,
        const K1: usize,
        const K2: usize,
        const P1: usize,
        const P2: usize,
    >(
        &self,
        buf: &mut Buffers,
        lambda: f64,
        out: &mut Sums<'_>,
    ) {
        let (n1, n2) = (out.h.n1, out.h.n2);
        let (ncx, ncy) = (n1 + 1 - K1, n2 + 1 - K2);
        let ring = Ring {
            rows: P1 * P2 + K1 * K2,
            stride: PAD + n2.div_ceil(BLOCK) * BLOCK,
        };
        // The pads are never written: zeroed once, when the ring is sized.
        let len = K1 * ring.rows * ring.stride;
        if buf.colbuf.len() != len {
            buf.colbuf.clear();
            buf.colbuf.resize(len, 0.0);
        }
        let sum_lower = self.sum_lower;
        // z^T z in bucket order (as the one-cell kernel summed it), summed group by
        // group as the column kernel reads the points.
        let mut zz = 0.0;
        for cx in 0..ncx {
            let slot = (cx % K1) * ring.rows * ring.stride;
            let col = &mut buf.colbuf[slot..slot + ring.rows * ring.stride];
            let cells = [
                &buf.first[cx * ncy..(cx + 1) * ncy],
                &buf.count[cx * ncy..(cx + 1) * ncy],
            ];
            self.column::<FMA, K1, K2, P1, P2>(cx, cells, &buf.sorted, ring, col, &mut zz);
            gather_line::<K1, K2, P1, P2>(cx, ncx, &buf.colbuf, ring, lambda, sum_lower, out);
            fused_line(cx, out);
        }
        for i in ncx..n1 {
            gather_line::<K1, K2, P1, P2>(i, ncx, &buf.colbuf, ring, lambda, sum_lower, out);
            fused_line(i, out);
        }
        *out.zz += zz;
    }

    /// The sums of column `cx` (its cells' first points in `sorted` and their counts,
    /// `ncy` each) into its ring slot `col`, [`LANES`] cells at a time; `zz += z^2`
    /// over its points in bucket order (a group's cells are in order in `sorted`: the
    /// serial sum runs beside the group's sums, on points in cache, instead of one
    /// more pass over the cloud).
    #[inline(always)]
    fn column<
        const FMA: bool,
        const K1: usize,
        const K2: usize,
        const P1: usize,
        const P2: usize,
    >(
        &self,
        cx: usize,
        [first, counts]: [&[u32]; 2],
        sorted: &[[f64; 3]],
        ring: Ring,
        col: &mut [f64],
        zz: &mut f64,
    ) {
        let ncy = first.len().min(counts.len());
        let groups = ncy.div_ceil(LANES);
        let cf = self.poly_x.cell(cx);
        let mut xc = [[0.0; K1]; K1];
        for p in 0..K1 {
            xc[p].copy_from_slice(&cf[p * K1..(p + 1) * K1]);
        }
        let stride = ring.stride;
        // The points' products, slot by slot (only the first `ns` slots are read).
        let mut px = [[[0.0; LANES]; P1]; SLOTS];
        let mut py = [[[0.0; LANES]; P2]; SLOTS];
        let mut bz = [[[0.0; LANES]; K1]; SLOTS];
        let mut by = [[[0.0; LANES]; K2]; SLOTS];
        for g in 0..groups {
            let cy0 = g * LANES;
            let mut at = [0usize; LANES];
            let mut count = [0usize; LANES];
            for l in 0..LANES.min(ncy - cy0) {
                at[l] = first[cy0 + l] as usize;
                count[l] = counts[cy0 + l] as usize;
            }
            let most = count.iter().copied().max().unwrap_or(0);
            // The next group's first points (contiguous unless a cell has room to spare).
            if let Some(&next) = first.get(cy0 + LANES) {
                let from = sorted.as_ptr().wrapping_add(next as usize).cast::<u8>();
                for c in 0..6 {
                    prefetch(from.wrapping_add(64 * c));
                }
            }
            // The group's cells are in order in `sorted`; between them only the zeros
            // of unused room, which add exactly 0.
            let last = LANES.min(ncy - cy0) - 1;
            for p in &sorted[at[0]..at[last] + count[last]] {
                *zz = madd::<FMA>(p[2], p[2], *zz);
            }
            let ycf = &self.lanes_y[g * K2 * K2..(g + 1) * K2 * K2];
            let base = PAD + cy0;
            let mut s0 = 0;
            loop {
                let ns = SLOTS.min(most - s0);
                for s in 0..ns {
                    let (mut u, mut v, mut z) = ([0.0; LANES], [0.0; LANES], [0.0; LANES]);
                    let mut w = [0.0; LANES];
                    for l in 0..LANES {
                        if s0 + s < count[l] {
                            [u[l], v[l], z[l]] = sorted[at[l] + s0 + s];
                            w[l] = 1.0;
                        }
                    }
                    // The basis values (Horner, as `SpanPolynomials::eval_any`).
                    let mut bx = [[0.0; LANES]; K1];
                    for a in 0..K1 {
                        bx[a] = [xc[K1 - 1][a]; LANES];
                    }
                    for p in (0..K1 - 1).rev() {
                        for a in 0..K1 {
                            for l in 0..LANES {
                                bx[a][l] = madd::<FMA>(bx[a][l], u[l], xc[p][a]);
                            }
                        }
                    }
                    let mut byv = [[0.0; LANES]; K2];
                    byv.copy_from_slice(&ycf[(K2 - 1) * K2..K2 * K2]);
                    for p in (0..K2 - 1).rev() {
                        for a in 0..K2 {
                            let c = ycf[p * K2 + a];
                            for l in 0..LANES {
                                byv[a][l] = madd::<FMA>(byv[a][l], v[l], c[l]);
                            }
                        }
                    }
                    // The pair products in [`pair`] order; a missing point has weight
                    // 0 (exact: m + px 0 = m).
                    let mut q = 0;
                    for a in 0..K1 {
                        for c in a..K1 {
                            for l in 0..LANES {
                                px[s][q][l] = bx[a][l] * bx[c][l];
                            }
                            q += 1;
                        }
                    }
                    let mut q = 0;
                    for a in 0..K2 {
                        for c in a..K2 {
                            for l in 0..LANES {
                                py[s][q][l] = byv[a][l] * byv[c][l] * w[l];
                            }
                            q += 1;
                        }
                    }
                    for a in 0..K1 {
                        for l in 0..LANES {
                            bz[s][a][l] = bx[a][l] * z[l];
                        }
                    }
                    by[s] = byv;
                }
                let first = s0 == 0;
                for p in 0..P1 {
                    let rows = &mut col[p * P2 * stride..(p + 1) * P2 * stride];
                    sum_rows::<FMA, P2, P1>(first, ns, &px, p, &py, rows, stride, base);
                }
                let rz = &mut col[P1 * P2 * stride..];
                for a in 0..K1 {
                    let rows = &mut rz[a * K2 * stride..(a + 1) * K2 * stride];
                    sum_rows::<FMA, K2, K1>(first, ns, &bz, a, &by, rows, stride, base);
                }
                s0 += ns;
                if s0 >= most {
                    break;
                }
            }
        }
    }
}

/// The fused product on x-line `i` of H, just written (see `Assembly::run`).
#[inline(always)]
fn fused_line(i: usize, out: &mut Sums<'_>) {
    if let Some(w) = out.fused.as_deref_mut() {
        w.product_rounding_lines(out.h, i..i + 1);
    }
}

/// Rows `q` of `rows` (stride `stride`, lanes at `base`) `+= sum_s left[s][p] right[s][q]`
/// over the first `ns` slots, summed in registers (`=` if `first`).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn sum_rows<const FMA: bool, const Q: usize, const L: usize>(
    first: bool,
    ns: usize,
    left: &[[[f64; LANES]; L]; SLOTS],
    p: usize,
    right: &[[[f64; LANES]; Q]; SLOTS],
    rows: &mut [f64],
    stride: usize,
    base: usize,
) {
    let mut acc = [[0.0; LANES]; Q];
    if !first {
        for q in 0..Q {
            acc[q].copy_from_slice(&rows[q * stride + base..q * stride + base + LANES]);
        }
    }
    for s in 0..ns {
        let a = left[s][p];
        for q in 0..Q {
            for l in 0..LANES {
                acc[q][l] = madd::<FMA>(a[l], right[s][q][l], acc[q][l]);
            }
        }
    }
    for q in 0..Q {
        rows[q * stride + base..q * stride + base + LANES].copy_from_slice(&acc[q]);
    }
}

/// x-line `i` of H (all `ss` planes, lambda added to the diagonal after the sum) and of
/// `A^T z` from the ring (columns `i - K1 + 1 ..= i` that exist, `ncx` in all). The
/// upper planes are summed; the lower ones are copied from their mirrors in this line
/// and the lines before (written already), unless `sum_lower` (the reference path of
/// the tests): the same numbers, as the sums of a lower entry and of its mirror add
/// the same terms in the same order.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn gather_line<const K1: usize, const K2: usize, const P1: usize, const P2: usize>(
    i: usize,
    ncx: usize,
    colbuf: &[f64],
    ring: Ring,
    lambda: f64,
    sum_lower: bool,
    out: &mut Sums<'_>,
) {
    let (n2, ss, sw) = (out.h.n2, out.h.ss, out.h.sw);
    let (before, rest) = out.h.dia.split_at_mut(i * ss * n2);
    let line = &mut rest[..ss * n2];
    let centre = (K1 - 1) * sw + K2 - 1;
    let (k1, k2) = (K1 as isize, K2 as isize);
    let ii = i as isize;
    let width = n2.div_ceil(BLOCK) * BLOCK;
    // Where y index -(K2 - 1) of ring row m of column cx is.
    let row =
        |cx: isize, m: usize| ((cx as usize % K1) * ring.rows + m) * ring.stride + PAD + 1 - K2;
    // The ring offsets of one plane's terms (`colbuf[off + j]` adds to y index j), in
    // the order of the sum.
    let mut terms = [0usize; MAX_TERMS];
    for a in 0..2 * K1 - 1 {
        let di = a as isize - (k1 - 1);
        // Cells with both x supports: cx in [i - k1 + 1, i] and [i + di - k1 + 1, i + di].
        let lo = 0.max(ii - (k1 - 1)).max(ii + di - (k1 - 1));
        let hi = (ncx as isize - 1).min(ii).min(ii + di);
        for b in 0..sw {
            let dj = b as isize - (k2 - 1);
            let (aj0, aj1) = ((-dj).max(0), (k2 - 1).min(k2 - 1 - dj));
            let mut nt = 0;
            for cx in lo..=hi {
                let (ai, bi) = ((ii - cx) as usize, (ii + di - cx) as usize);
                let mx = pair(K1, ai, bi) * P2;
                for aj in aj0..=aj1 {
                    let m = mx + pair(K2, aj as usize, (aj + dj) as usize);
                    // Ring row m at y index j - aj (its pads are zero).
                    terms[nt] = row(cx, m) + (k2 - 1 - aj) as usize;
                    nt += 1;
                }
            }
            let e = a * sw + b;
            if e < centre && !sum_lower {
                continue;
            }
            let add = if di == 0 && dj == 0 { lambda } else { 0.0 };
            let plane = &mut line[e * n2..(e + 1) * n2];
            sum_terms(colbuf, &terms[..nt], width, add, plane);
        }
    }
    if !sum_lower {
        mirror_lower([K1, K2], i, n2, before, line);
    }
    // A^T z: cells cx in [i - k1 + 1, i], ai = i - cx, y offsets aj.
    let rz0 = P1 * P2;
    let (lo, hi) = (0.max(ii - (k1 - 1)), (ncx as isize - 1).min(ii));
    let mut nt = 0;
    for cx in lo..=hi {
        let ai = (ii - cx) as usize;
        for aj in 0..K2 {
            terms[nt] = row(cx, rz0 + ai * K2 + aj) + K2 - 1 - aj;
            nt += 1;
        }
    }
    sum_terms(
        colbuf,
        &terms[..nt],
        width,
        0.0,
        &mut out.rhs[i * n2..(i + 1) * n2],
    );
}

/// The lower planes `e < centre` of x-line `i` (`line`) from their upper mirrors
/// `ss - 1 - e`: `H((i,j), (i+di, j+dj))` is entry `(-di, -dj)` of row `(i+di, j+dj)`,
/// in this line (`di = 0`) or in `before` (the lines `0..i`); 0 outside the grid.
#[inline(always)]
fn mirror_lower([k1, k2]: [usize; 2], i: usize, n2: usize, before: &[f64], line: &mut [f64]) {
    let sw = 2 * k2 - 1;
    let ss = (2 * k1 - 1) * sw;
    let centre = (k1 - 1) * sw + k2 - 1;
    for e in 0..centre {
        let (a, b) = (e / sw, e % sw);
        // di <= 0 here; the mirror's row (i + di, j + dj).
        let up = k1 - 1 - a;
        let dj = b as isize - (k2 as isize - 1);
        let e2 = ss - 1 - e;
        let (lo, hi) = if dj < 0 {
            ((-dj) as usize, n2)
        } else {
            (0, n2 - dj as usize)
        };
        let shift = |j: usize| (j as isize + dj) as usize;
        if up == 0 {
            // Same line: plane e2 > e, split there.
            let (dst, src) = line.split_at_mut(e2 * n2);
            let dst = &mut dst[e * n2..(e + 1) * n2];
            let src = &src[..n2];
            dst[..lo].fill(0.0);
            dst[lo..hi].copy_from_slice(&src[shift(lo)..shift(hi)]);
            dst[hi..].fill(0.0);
        } else if up <= i {
            let at = ((i - up) * ss + e2) * n2;
            let src = &before[at..at + n2];
            let dst = &mut line[e * n2..(e + 1) * n2];
            dst[..lo].fill(0.0);
            dst[lo..hi].copy_from_slice(&src[shift(lo)..shift(hi)]);
            dst[hi..].fill(0.0);
        } else {
            line[e * n2..(e + 1) * n2].fill(0.0);
        }
    }
}

/// Most terms of one DIA entry's sum (cells sharing two supports).
const MAX_TERMS: usize = crate::risk_map::basis::MAX_ORDER * crate::risk_map::basis::MAX_ORDER;

/// `out[j] = sum_t src[terms[t] + j] + add`, summed in the order of `terms` (from 0),
/// [`BLOCK`] indices at a time in registers; `src` holds `width >= out.len()` numbers
/// from each term's offset.
#[inline(always)]
fn sum_terms(src: &[f64], terms: &[usize], width: usize, add: f64, out: &mut [f64]) {
    for &t in terms {
        assert!(t + width <= src.len());
    }
    for j0 in (0..out.len()).step_by(BLOCK) {
        let mut acc = [0.0; BLOCK];
        for &t in terms {
            add_block(&mut acc, &src[t + j0..t + j0 + BLOCK]);
        }
        if add != 0.0 {
            for v in &mut acc {
                *v += add;
            }
        }
        if j0 + BLOCK <= out.len() {
            out[j0..j0 + BLOCK].copy_from_slice(&acc);
        } else {
            for (o, &v) in out[j0..].iter_mut().zip(&acc) {
                *o = v;
            }
        }
    }
}

/// `acc += src` (one bounds check, then a vector loop).
#[inline(always)]
fn add_block(acc: &mut [f64; BLOCK], src: &[f64]) {
    let src: &[f64; BLOCK] = src.try_into().expect("BLOCK numbers");
    for l in 0..BLOCK {
        acc[l] += src[l];
    }
}
