//! How an interior-point solve ends when it does not converge: the best iterate, its
//! classification, and the stall test that ends a solve making no progress.

use super::{Residuals, RiccatiQp};
use crate::sqp::subproblem::SubproblemStatus;

/// Iterations over which the stall test looks back (see [`StallWatch`]).
pub(crate) const STALL_WINDOW: usize = 10;

/// The stall test's least decrease: one of the residuals must fall below this fraction
/// of its value `STALL_WINDOW` iterations earlier.
pub(crate) const STALL_FACTOR: f64 = 0.5;

/// The first iteration at which the stall test can end a solve: a warm start next to
/// the boundary can take 10 blocked steps (lengths ~1e-3, no residual moving) before
/// it converges as fast as any (a random QP warm started with a push of 1e-6, which
/// the stall test at iteration 10 would have called infeasible).
const STALL_START: usize = 2 * STALL_WINDOW;

/// The stall test's floor, relative to the tolerance: a residual this far below it no
/// longer counts (rounding noise there can still make new minima).
const STALL_FLOOR: f64 = 1e-3;

/// The stall test: a solve none of whose residuals (stationarity, primal, gap; each the
/// least seen in this solve, above `STALL_FLOOR * tol`) has halved over the last
/// [`STALL_WINDOW`] iterations (from iteration [`STALL_START`] on) ends there, as at
/// the iteration limit: the best iterate,
/// classified by [`RiccatiQp::finish_best`]. Seen in the closed loop of the latency
/// bench: the gap oscillating with period 4 (e.g. between 0.07 and 0.15, the primal
/// residual at 1e-10) while the two box rows of one control that the objective hardly
/// depends on take turns limiting the step, for all 100 iterations, before the solve was
/// called failed. Each residual separately, because converging solves can spend 10-20
/// iterations with a flat or growing stationarity and gap while their primal residual
/// falls by 0.7 per step (damped steps from an infeasible start).
#[derive(Debug, Clone, Copy)]
pub(crate) struct StallWatch {
    /// The least residuals (dual, primal, gap) so far.
    least: [f64; 3],
    /// `least` after iteration `i`, at `i % STALL_WINDOW`.
    hist: [[f64; 3]; STALL_WINDOW],
    /// Off when false (`IpmSettings::stall_test`).
    on: bool,
}

impl StallWatch {
    pub fn new(on: bool) -> Self {
        StallWatch {
            least: [f64::INFINITY; 3],
            hist: [[f64::INFINITY; 3]; STALL_WINDOW],
            on,
        }
    }

    /// Records the residuals `res` after iteration `it` (counted from 0 in each solve);
    /// true (from `STALL_START` on) if none of their least values has fallen below
    /// `STALL_FACTOR` times the one `STALL_WINDOW` iterations earlier, ignoring values
    /// below `STALL_FLOOR * tol`.
    #[inline(always)]
    pub fn stalled(&mut self, it: u32, res: Residuals, tol: f64) -> bool {
        for (l, v) in self.least.iter_mut().zip([res.dual, res.primal, res.gap]) {
            *l = l.min(v);
        }
        let old = std::mem::replace(&mut self.hist[it as usize % STALL_WINDOW], self.least);
        let floor = STALL_FLOOR * tol;
        let progress = self
            .least
            .iter()
            .zip(&old)
            .any(|(&l, &o)| l.max(floor) < STALL_FACTOR * o);
        self.on && it as usize >= STALL_START && !progress
    }
}

impl RiccatiQp {
    #[inline(always)]
    pub(super) fn save_best(&mut self, merit: f64, res: Residuals) {
        self.best_merit = merit;
        self.best_res = res;
        self.best_is_current = true;
        self.best_g = [self.sg, self.lg];
    }

    /// Returns to the best iterate seen (rounding can make late iterates worse) and
    /// classifies it.
    #[inline(always)]
    pub(super) fn finish_best(&mut self) -> SubproblemStatus {
        if !self.best_merit.is_finite() {
            return SubproblemStatus::Failed;
        }
        if !self.best_is_current {
            self.z.copy_from_slice(&self.best_z);
            self.pi.copy_from_slice(&self.best_pi);
            self.s.copy_from_slice(&self.best_s);
            self.lam.copy_from_slice(&self.best_lam);
        }
        [self.sg, self.lg] = self.best_g;
        self.residuals = self.best_res;
        self.classify(self.best_res)
    }

    /// At the limit: accept reduced tolerances (clarabel's "almost solved"), else say
    /// infeasible if the primal residual is what failed.
    #[inline(always)]
    fn classify(&mut self, res: Residuals) -> SubproblemStatus {
        let tol = self.settings.tol;
        let (rf, rg) = ((tol.sqrt() * 0.1).max(tol), (tol.sqrt() * 0.05).max(tol));
        if res.dual <= rf && res.primal <= rf && res.gap <= rg {
            self.has_solution = true;
            SubproblemStatus::Solved
        } else if res.primal > rf && res.primal.is_finite() {
            SubproblemStatus::Infeasible
        } else {
            SubproblemStatus::Failed
        }
    }
}
