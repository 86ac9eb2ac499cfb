//! Accelerated projected gradient (FISTA) with gradient-based restart (O'Donoghue &
//! Candes), step 1/L.

// Index loops mirror the formulas.
#![allow(clippy::needless_range_loop)]

use super::FitStatus;
use super::problem::{Limits, Outcome, Problem};
use super::vector::projected_gradient_norm;
use super::work::Work;

impl Problem<'_> {
    /// FISTA with gradient restart (O'Donoghue & Candes), step 1/L.
    pub(crate) fn accelerated_gradient(
        &self,
        w: &mut Work,
        c: &mut [f64],
        lim: &Limits,
    ) -> Outcome {
        let step = 1.0 / self.h.gershgorin();
        let scale = self.kkt_scale();
        // y = extrapolated point (w.trial), c_prev in w.dir.
        w.trial.copy_from_slice(c);
        w.dir.copy_from_slice(c);
        let mut t = 1.0_f64;
        let status;
        let mut it: usize = 0;
        loop {
            // Check KKT at c every few iterations (costs one product).
            if it.is_multiple_of(10) {
                self.h
                    .apply(&mut w.products, &mut w.padded, c, None, &mut w.hc);
                let kkt = projected_gradient_norm(c, &w.hc, self.rhs) / scale;
                if !kkt.is_finite() {
                    status = FitStatus::NumericalError;
                    break;
                }
                if kkt <= lim.tol {
                    status = FitStatus::Converged;
                    break;
                }
            }
            if let Some(s) = lim.stop(it) {
                status = s;
                break;
            }
            self.h.apply(
                &mut w.products,
                &mut w.padded,
                &w.trial,
                None,
                &mut w.htrial,
            );
            // c_new = P(y - step * g(y)); restart if (y - c_new)^T (c_new - c) > 0.
            w.dir.copy_from_slice(c);
            let mut restart = 0.0;
            for i in 0..c.len() {
                let g = w.htrial[i] - self.rhs[i];
                let cn = (w.trial[i] - step * g).max(0.0);
                restart += (w.trial[i] - cn) * (cn - w.dir[i]);
                c[i] = cn;
            }
            if restart > 0.0 {
                t = 1.0;
                w.trial.copy_from_slice(c);
            } else {
                let t_next = 0.5 * (1.0 + (1.0 + 4.0 * t * t).sqrt());
                let beta = (t - 1.0) / t_next;
                for i in 0..c.len() {
                    w.trial[i] = c[i] + beta * (c[i] - w.dir[i]);
                }
                t = t_next;
            }
            it += 1;
        }
        // `w.hc` is H c only if the last check stopped the iteration.
        Outcome::new(status, it, status == FitStatus::Converged)
    }
}
