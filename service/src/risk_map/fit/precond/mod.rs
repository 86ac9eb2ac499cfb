//! Preconditioners of the projected Newton CG on the free set (see
//! [`FitPreconditioner`]): [`jacobi`], [`line_block`] and the [`kronecker`] x factor.

mod jacobi;
mod kronecker;
mod line_block;

pub(crate) use super::normal_matrix::LINES;
use super::problem::Problem;
use super::settings::FitPreconditioner;
use super::work::Work;

impl Problem<'_> {
    /// `w.z = M^-1 w.r` on the free set (zero elsewhere), `M` the chosen
    /// preconditioner of `H_FF`.
    #[inline(always)]
    pub(crate) fn precondition(&self, w: &mut Work) {
        match self.settings.preconditioner {
            FitPreconditioner::Jacobi => jacobi::precondition(w),
            FitPreconditioner::LineBlock => {
                self.h.forward_lines(&w.band, &w.r, &mut w.z, &mut w.lanes);
                self.h.back_lines(&w.band, &mut w.z, &mut w.lanes);
            }
            FitPreconditioner::Kronecker => {
                self.h.forward_lines(&w.band, &w.r, &mut w.z, &mut w.lanes);
                self.h.solve_columns(&w.band_x, &mut w.z);
                self.h.back_lines(&w.band, &mut w.z, &mut w.lanes);
            }
        }
    }

    /// Factor the preconditioner ([`FitPreconditioner::LineBlock`] or
    /// [`FitPreconditioner::Kronecker`]) for the free set `w.mask`. If `partial`, the
    /// factors in `w.band` / `w.band_x` are those of the free set `w.fmask` and only
    /// the rows from the first one whose free set changed are refactored: per group
    /// of [`LINES`] x-lines from the first changed y index, along x from the first
    /// changed x index (a banded Cholesky row depends on the rows before it only, so
    /// the factors are the same as a full factorisation's, bit for bit).
    #[inline(always)]
    pub(crate) fn refactor(&self, w: &mut Work, partial: bool) {
        let (n1, n2) = (self.h.n1, self.h.n2);
        let groups = n1.div_ceil(LINES);
        w.line_from.clear();
        w.line_from.resize(groups, if partial { n2 } else { 0 });
        w.col_range.clear();
        w.col_range.resize(n1, (0, n2));
        if partial {
            // Column j is refactored from its first changed x index on: row i over
            // the span of the columns changed in rows up to i.
            let (mut lo, mut hi) = (n2, 0);
            for i in 0..n1 {
                let r = i * n2..(i + 1) * n2;
                let (now, then) = (&w.mask[r.clone()], &w.fmask[r]);
                if now != then {
                    let differs = |(a, b): (&f64, &f64)| a != b;
                    let first = now.iter().zip(then).position(differs).unwrap_or(0);
                    let last = n2
                        - now
                            .iter()
                            .rev()
                            .zip(then.iter().rev())
                            .position(differs)
                            .unwrap_or(0);
                    let g = i / LINES;
                    w.line_from[g] = w.line_from[g].min(first);
                    (lo, hi) = (lo.min(first), hi.max(last));
                }
                w.col_range[i] = (lo, hi);
            }
        }
        self.h
            .factor_lines(&w.hl, &w.mask, &w.line_from, &mut w.band);
        if self.settings.preconditioner == FitPreconditioner::Kronecker {
            self.h
                .factor_columns(&w.isd, &w.mask, &w.col_range, &mut w.band_x);
        }
        w.fmask.copy_from_slice(&w.mask);
    }
}
