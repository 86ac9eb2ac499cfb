//! The assembled problem (9) as the methods see it, their limits and their outcome.

use std::cell::Cell;
use std::time::{Duration, Instant};

use super::FitStatus;
use super::normal_matrix::{MAX_SINGLE_STENCIL, NormalMatrix};
use super::settings::FitSettings;
use super::vector::{lanes8, max_of, objective, projected_gradient_norm};
use super::work::Work;
use crate::sys::YieldTo;

/// The assembled problem (9): H, `A^T z`, `z^T z` and the settings, borrowed from the
/// fitter while a method runs on the fitter's [`Work`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct Problem<'a> {
    pub(crate) h: &'a NormalMatrix,
    /// `A^T z`.
    pub(crate) rhs: &'a [f64],
    /// `z^T z`.
    pub(crate) zz: f64,
    pub(crate) settings: &'a FitSettings,
}

/// How a method's solve ended.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Outcome {
    pub(crate) status: FitStatus,
    /// Outer iterations.
    pub(crate) iterations: usize,
    /// Inner CG iterations (projected Newton only).
    pub(crate) cg_iterations: usize,
    /// `w.hc` holds `H c` for the returned c.
    pub(crate) hc_current: bool,
    /// J(c) and the relative KKT residual at the returned c, if the method computed
    /// them there (NaN otherwise).
    pub(crate) objective: f64,
    pub(crate) kkt_residual: f64,
}

impl Outcome {
    /// An outcome without J and KKT residual.
    pub(crate) fn new(status: FitStatus, iterations: usize, hc_current: bool) -> Self {
        Self {
            status,
            iterations,
            cg_iterations: 0,
            hc_current,
            objective: f64::NAN,
            kkt_residual: f64::NAN,
        }
    }
}

/// The stopping limits of one solve.
pub(crate) struct Limits<'a> {
    pub(crate) start: Instant,
    pub(crate) max_time: Duration,
    pub(crate) max_iterations: usize,
    /// Relative KKT tolerance.
    pub(crate) tol: f64,
    /// Where each iteration first waits while a more urgent thread works.
    pub(crate) yield_to: Option<&'a YieldTo>,
    /// Time waited there (not counted against `max_time`).
    pub(crate) paused: Cell<Duration>,
}

impl Limits<'_> {
    /// The status to stop with after `it` iterations, if a limit is reached; first
    /// waits at the yield gate while it is closed.
    pub(crate) fn stop(&self, it: usize) -> Option<FitStatus> {
        if let Some(y) = self.yield_to {
            self.paused.set(self.paused.get() + y.wait());
        }
        if it >= self.max_iterations {
            Some(FitStatus::MaxIterations)
        } else if self.start.elapsed().saturating_sub(self.paused.get()) > self.max_time {
            Some(FitStatus::TimeLimit)
        } else {
            None
        }
    }
}

impl Problem<'_> {
    /// Scale of the KKT residual.
    #[inline(always)]
    pub(crate) fn kkt_scale(&self) -> f64 {
        let mut m = [0.0_f64; 8];
        lanes8!(self.rhs.len(), [b = self.rhs], [], |l, _v| {
            m[l] = max_of(m[l], b[l].abs());
        });
        let b = m.iter().fold(0.0_f64, |a, &x| max_of(a, x));
        b.max(self.settings.lambda).max(f64::MIN_POSITIVE)
    }

    /// J(c) and the relative KKT residual (one product, into `w.hc`).
    pub(crate) fn objective_and_kkt(&self, w: &mut Work, c: &[f64]) -> (f64, f64) {
        self.h
            .apply(&mut w.products, &mut w.padded, c, None, &mut w.hc);
        let f = objective(c, &w.hc, self.rhs, self.zz);
        let kkt = projected_gradient_norm(c, &w.hc, self.rhs) / self.kkt_scale();
        (f, kkt)
    }

    /// Whether this solve's CG products are f32 ([`FitSettings::single_precision_cg`],
    /// for stencils up to [`MAX_SINGLE_STENCIL`] wide in y; wider ones stay f64).
    pub(crate) fn single_precision(&self) -> bool {
        self.settings.single_precision_cg && self.h.sw <= MAX_SINGLE_STENCIL
    }
}
