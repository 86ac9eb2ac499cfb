//! The solvers' work vectors: allocated once per fitter, owned by it and lent to each
//! solve (`&mut Work`), so a solve allocates nothing (the f32 copy of H on first use).

use std::ops::Range;

use super::normal_matrix::LINES;
use super::normal_matrix::NormalMatrix;

/// The line search updates `H trial` entry by entry (instead of a product) while at
/// most this fraction of the coefficients differ from `c + alpha d_F` (measured
/// break-even; BENCHMARKS.md).
pub(crate) const SPARSE_TRIAL_FRACTION: f64 = 0.015;

/// Work vectors of the methods, the CG and the preconditioners.
#[derive(Debug, Clone, Default)]
pub(crate) struct Work {
    /// Padded vector for the stencil product, (n1 + 2(k1-1)) x (n2 + 2(k2-1)).
    pub(crate) padded: Vec<f64>,
    /// The accumulator of [`NormalMatrix::apply_upper`] (the padded vector's size).
    pub(crate) ypad: Vec<f64>,
    pub(crate) hc: Vec<f64>,
    pub(crate) grad: Vec<f64>,
    pub(crate) dir: Vec<f64>,
    pub(crate) trial: Vec<f64>,
    pub(crate) htrial: Vec<f64>,
    /// `H d_F` of the Newton direction on the free set (summed by the CG).
    pub(crate) hd: Vec<f64>,
    pub(crate) r: Vec<f64>,
    pub(crate) z: Vec<f64>,
    pub(crate) p: Vec<f64>,
    pub(crate) q: Vec<f64>,
    pub(crate) inv_diag: Vec<f64>,
    /// Banded Cholesky factors of the x-line blocks, [`LINES`] lines interleaved:
    /// `band[((g n2 + j) k2 + t) LINES + l]` is entry `t` of row `j` of line
    /// `g LINES + l`, the entries of a row being `[1 / L_rr, L_{r,r-1}, ..,
    /// L_{r,r-k2+1}]`.
    pub(crate) band: Vec<f64>,
    /// The entries of H that [`NormalMatrix::factor_lines`] factors, in the layout
    /// of `band` (gathered once per solve).
    pub(crate) hl: Vec<f64>,
    /// Scratch of the line solves (`n2 x LINES`), then two buffers of `LINES` lines
    /// (the last, partial group of lines, padded with zero lines).
    pub(crate) lanes: Vec<f64>,
    /// Banded Cholesky factors along x of the Kronecker preconditioner, per y index
    /// restricted to the free set: `band_x[(i k1 + t) n2 + j]` = entry `t` of row `i`
    /// of column `j` (`[1 / L_ii, L_{i,i-1}, ..]`).
    pub(crate) band_x: Vec<f64>,
    /// H rounded to f32 for the CG's products (see
    /// [`super::FitSettings::single_precision_cg`]), by x-line and block of eight y
    /// indices: entry `e` of rows `(i, 8 jb .. 8 jb + 8)` at `h32[((i nb + jb) ss + e) 8
    /// ..]`, `nb = ceil(n2 / 8)`, zero past `n2` (empty until first used).
    pub(crate) h32: Vec<f32>,
    /// Padded f32 vector of the f32 products, rows of `8 nb + 2 (k2 - 1)` numbers.
    pub(crate) padded32: Vec<f32>,
    /// Free set as 1.0 / 0.0.
    pub(crate) mask: Vec<f64>,
    /// The free set that `band` and `band_x` are the factors of.
    pub(crate) fmask: Vec<f64>,
    /// First y index to refactor per group of lines (see [`Problem::refactor`](super::problem::Problem::refactor)).
    pub(crate) line_from: Vec<usize>,
    /// Columns to refactor per x index (see [`Problem::refactor`](super::problem::Problem::refactor)).
    pub(crate) col_range: Vec<(usize, usize)>,
    /// `1 / sqrt(H_ii)` (0 where H_ii = 0).
    pub(crate) isd: Vec<f64>,
    /// Products `H x` of the current solve.
    pub(crate) products: usize,
    /// `hc = H c` and `h32` (H in f32) were computed by the assembly for the
    /// coefficients the next solve starts from ([`super::RiskMapFitter::fit`]); only
    /// that solve's projected Newton start uses them (then cleared).
    pub(crate) hc_fused: bool,
    /// Entries `(index, trial - (c + alpha d_F))` of a line-search trial point that
    /// differ from the Newton point (see [`NormalMatrix::sparse_trial_product`]).
    pub(crate) delta: Vec<(u32, f64)>,
}

impl Work {
    /// The work vectors for `h`'s layout.
    pub(crate) fn new(h: &NormalMatrix) -> Self {
        let (k1, k2, n1, n2) = (h.k1, h.k2, h.n1, h.n2);
        let n = n1 * n2;
        let padded_len = (n1 + 2 * (k1 - 1)) * (n2 + 2 * (k2 - 1));
        let v = || vec![0.0; n];
        Work {
            padded: vec![0.0; padded_len],
            ypad: vec![0.0; padded_len],
            hc: v(),
            grad: v(),
            dir: v(),
            trial: v(),
            htrial: v(),
            hd: v(),
            r: v(),
            z: v(),
            p: v(),
            q: v(),
            inv_diag: v(),
            band: vec![0.0; n1.div_ceil(LINES) * LINES * n2 * k2],
            hl: vec![0.0; n1.div_ceil(LINES) * LINES * n2 * k2],
            lanes: vec![0.0; 3 * n2 * LINES],
            band_x: vec![0.0; n * k1],
            mask: v(),
            fmask: v(),
            line_from: vec![0; n1.div_ceil(LINES)],
            col_range: vec![(0, n2); n1],
            isd: v(),
            delta: Vec::with_capacity((n as f64 * SPARSE_TRIAL_FRACTION) as usize + 1),
            ..Work::default()
        }
    }

    /// The f32 work buffers ([`Work::h32`], [`Work::padded32`]) in their sizes for `h`,
    /// allocated on first use (the padded vector's border stays zero).
    pub(crate) fn allocate_single(&mut self, h: &NormalMatrix) {
        let nb = h.n2.div_ceil(8);
        let len = h.n1 * nb * h.ss * 8;
        if self.h32.len() != len {
            self.h32 = vec![0.0; len];
        }
        let rows = h.n1 + 2 * (h.k1 - 1);
        let padded_len = rows * (8 * nb + h.sw - 1);
        if self.padded32.len() != padded_len {
            self.padded32 = vec![0.0; padded_len];
        }
    }

    /// `self.hc = H c` in f64 (as [`NormalMatrix::apply`]) that also writes H rounded to
    /// f32 into `self.h32`, in one pass over H.
    #[inline(always)]
    pub(crate) fn product_rounding(&mut self, h: &NormalMatrix, c: &[f64]) {
        self.allocate_single(h);
        h.pad(&mut self.padded, c);
        self.products += 1;
        self.product_rounding_lines(h, 0..h.n1);
    }

    /// [`Self::product_rounding`] on the x-lines `lines` only, with `c` already in
    /// `self.padded` and the f32 buffers allocated (counts no product): the fused
    /// assembly calls it as each line of H is complete.
    #[inline(always)]
    pub(crate) fn product_rounding_lines(&mut self, h: &NormalMatrix, lines: Range<usize>) {
        let w = self;
        #[cfg(target_arch = "x86_64")]
        if h.simd {
            let (p, hc, h32) = (&w.padded, &mut w.hc, &mut w.h32);
            // SAFETY: `simd` is true only if the CPU reported avx2 and fma.
            unsafe {
                match h.sw {
                    1 => h.product_rounding_avx2::<1>(p, hc, h32, lines),
                    3 => h.product_rounding_avx2::<3>(p, hc, h32, lines),
                    5 => h.product_rounding_avx2::<5>(p, hc, h32, lines),
                    7 => h.product_rounding_avx2::<7>(p, hc, h32, lines),
                    _ => h.product_rounding_avx2::<9>(p, hc, h32, lines),
                }
            }
            return;
        }
        h.product_rounding_blocks(&w.padded, &mut w.hc, &mut w.h32, 0, lines);
    }
}
