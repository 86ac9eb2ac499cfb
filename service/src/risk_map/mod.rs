//! The paper's risk map (Sec. II): a tensor-product B-spline fitted to labelled points.
//!
//! This module knows nothing of IPC. The planner only sees a risk map through
//! [`RiskField`], so the OCP can be tested on analytic fields too.

use glam::{DMat2, DVec2};

/// The risk and its first and second derivatives at a point.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RiskEval {
    /// risk(x, y) (dimensionless, the units of the risk table).
    pub value: f64,
    /// Gradient (1/m).
    pub grad: DVec2,
    /// Hessian (1/m^2); column-major as glam stores it.
    pub hess: DMat2,
}

/// Anything the planner can ask for a risk value with derivatives.
///
/// Outside its domain a field must stay finite; the B-spline risk map clamps the
/// point to its area (constant continuation), so its gradient is zero outside.
pub trait RiskField {
    /// Risk only (fast path).
    fn risk(&self, p: DVec2) -> f64;
    /// Risk, gradient and Hessian.
    fn eval(&self, p: DVec2) -> RiskEval;
    /// Risk and gradient only (what the OCP's Gauss-Newton model needs); the same
    /// numbers as `eval`'s.
    fn value_gradient(&self, p: DVec2) -> (f64, DVec2) {
        let e = self.eval(p);
        (e.value, e.grad)
    }
    /// [`RiskField::risk`] at every point of `pts` into `out` (of the same length),
    /// bit for bit; a field may evaluate several points at once (the body points of
    /// one J1 sample).
    fn risk_many(&self, pts: &[DVec2], out: &mut [f64]) {
        for (o, &p) in out.iter_mut().zip(pts) {
            *o = self.risk(p);
        }
    }
    /// [`RiskField::value_gradient`] at every point of `pts` into `out` (of the same
    /// length), bit for bit, as [`RiskField::risk_many`].
    fn value_gradient_many(&self, pts: &[DVec2], out: &mut [(f64, DVec2)]) {
        for (o, &p) in out.iter_mut().zip(pts) {
            *o = self.value_gradient(p);
        }
    }
    /// The moving objects of the same cloud, if any (`None`: a static scene, and J1 is
    /// the paper's). See [`moving`].
    fn moving(&self) -> Option<MovingView<'_>> {
        None
    }
}

mod basis;

pub use basis::{KnotVector, MAX_ORDER};
mod fit;
mod map;
pub mod moving;

pub use fit::{
    DEFAULT_KKT_TOLERANCE, DEFAULT_KNOT_SPACING, DEFAULT_LAMBDA, DEFAULT_MAX_ITERATIONS,
    DEFAULT_MAX_TIME, DEFAULT_ORDER, FitMethod, FitPreconditioner, FitResult, FitSettings,
    FitSettingsBuilder, FitStatus, RECOMMENDED_INFLATE_PER_EGO_WIDTH, RiskMapFitter,
    SPARSE_SUPPORT_POINTS, fit_risk_map,
};
pub use map::RiskMap;
pub use moving::{
    MovingObject, MovingRisk, MovingRiskSettings, MovingView, Near, SceneRisk, static_points,
};

#[cfg(test)]
mod tests;
