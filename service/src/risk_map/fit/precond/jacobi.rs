//! The Jacobi preconditioner (`FitPreconditioner::Jacobi`) and the inverse diagonal
//! that the free set and the Kronecker factor use too.

// Index loops mirror the formulas.
#![allow(clippy::needless_range_loop)]

use crate::risk_map::fit::normal_matrix::NormalMatrix;
use crate::risk_map::fit::work::Work;

impl NormalMatrix {
    /// `1 / H_ii` and `1 / sqrt(H_ii)` (0 where `H_ii <= 0`).
    #[inline(always)]
    pub(crate) fn inverse_diagonal(&self, inv_diag: &mut [f64], isd: &mut [f64]) {
        let centre = (self.k1 - 1) * self.sw + (self.k2 - 1);
        let n2 = self.n2;
        for i in 0..self.n1 {
            let at = self.dia_index(centre, i, 0);
            let d = &self.dia[at..at + n2];
            let inv = &mut inv_diag[i * n2..(i + 1) * n2];
            let s = &mut isd[i * n2..(i + 1) * n2];
            for j in 0..n2 {
                let v = if d[j] > 0.0 { 1.0 / d[j] } else { 0.0 };
                inv[j] = v;
                s[j] = v.sqrt();
            }
        }
    }
}

/// `w.z = D^-1 w.r` on the free set (zero elsewhere), `D` the diagonal of H.
#[inline(always)]
pub(crate) fn precondition(w: &mut Work) {
    for i in 0..w.z.len() {
        w.z[i] = w.r[i] * w.inv_diag[i] * w.mask[i];
    }
}
