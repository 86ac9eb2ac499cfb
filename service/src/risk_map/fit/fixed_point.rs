//! The paper's projected fixed-point iteration, eq. (11):
//! `c <- P(c - gamma (H c - A^T z))`, `gamma = step_factor / L`, `L` the Gershgorin
//! bound of H.

use super::FitStatus;
use super::problem::{Limits, Outcome, Problem};
use super::simd::simd_pair;
use super::vector::projected_gradient_norm;
use super::work::Work;

impl Problem<'_> {
    simd_pair! {
        /// The paper's eq. (11) from `c` (the solution out); ends with `w.hc = H c`.
        pub(crate) fn fixed_point / fixed_point_avx2(
            &self,
            w: &mut Work,
            c: &mut [f64],
            lim: &Limits,
        ) -> Outcome = plain fixed_point_body if h.simd
    }

    #[inline(always)]
    fn fixed_point_body(&self, w: &mut Work, c: &mut [f64], lim: &Limits) -> Outcome {
        let gamma = self.settings.step_factor / self.h.gershgorin();
        let scale = self.kkt_scale();
        let status;
        let mut it: usize = 0;
        self.h.pad(&mut w.padded, c);
        loop {
            self.h
                .product_padded::<false>(&mut w.products, &w.padded, &mut w.hc);
            let kkt = projected_gradient_norm(c, &w.hc, self.rhs) / scale;
            if !kkt.is_finite() {
                status = FitStatus::NumericalError;
                break;
            }
            if kkt <= lim.tol {
                status = FitStatus::Converged;
                break;
            }
            if let Some(s) = lim.stop(it) {
                status = s;
                break;
            }
            // The update, written into the padded vector of the next product as well.
            let n2 = self.h.n2;
            for i in 0..self.h.n1 {
                let line = self.h.padded_line(&mut w.padded, i);
                let r = i * n2..(i + 1) * n2;
                for (((ci, &h), &b), pv) in c[r.clone()]
                    .iter_mut()
                    .zip(&w.hc[r.clone()])
                    .zip(&self.rhs[r])
                    .zip(line.iter_mut())
                {
                    *ci = (*ci - gamma * (h - b)).max(0.0);
                    *pv = *ci;
                }
            }
            it += 1;
        }
        Outcome::new(status, it, true)
    }
}
