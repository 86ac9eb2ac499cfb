//! Settings of the fit: [`FitSettings`], its builder and defaults, and the method and
//! preconditioner choices.

// `!(a > b)` deliberately treats NaN as invalid.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::risk_map::basis::MAX_ORDER;
use crate::validate;

/// Default orders `[k1, k2]`: cubic, so the map is C2.
pub const DEFAULT_ORDER: [usize; 2] = [4, 4];
/// Default knot spacing (m): the coarsest that keeps every paper-case peak within 10 % of
/// its class value with free road below 0.7 (BENCHMARKS.md, fidelity).
pub const DEFAULT_KNOT_SPACING: f64 = 0.5;
/// Default regularisation lambda (eq. 9): damps the overshoot at steps at 0.5 m knots
/// (BENCHMARKS.md, fidelity).
pub const DEFAULT_LAMBDA: f64 = 0.1;
/// Objects should be inflated by this fraction of the ego's width (i.e. half the
/// width, 0.9 m for the paper's car) before labelling the points (the point
/// generator's `inflate`), so that the map accounts for the ego's shape.
pub const RECOMMENDED_INFLATE_PER_EGO_WIDTH: f64 = 0.5;
/// Default KKT tolerance (relative, see the module doc).
pub const DEFAULT_KKT_TOLERANCE: f64 = 1e-6;
/// Default iteration limit (outer iterations; the fixed point needs many).
pub const DEFAULT_MAX_ITERATIONS: usize = 100_000;
/// Default time limit of one solve (s).
pub const DEFAULT_MAX_TIME: f64 = 10.0;

/// How the fit (9) is solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FitMethod {
    /// Projected Newton with preconditioned CG on the free set (the default).
    #[default]
    ProjectedNewton,
    /// Accelerated projected gradient (FISTA) with gradient-based restart, step 1/L.
    AcceleratedGradient,
    /// The paper's projected fixed-point iteration, eq. (11), step `step_factor / L`.
    FixedPoint,
}

impl std::fmt::Display for FitMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::ProjectedNewton => "projected_newton",
            Self::AcceleratedGradient => "accelerated_gradient",
            Self::FixedPoint => "fixed_point",
        })
    }
}

impl std::str::FromStr for FitMethod {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "projected_newton" | "newton" => Ok(Self::ProjectedNewton),
            "accelerated_gradient" | "fista" => Ok(Self::AcceleratedGradient),
            "fixed_point" | "paper" => Ok(Self::FixedPoint),
            _ => Err(Error::InvalidSetting {
                name: "method",
                reason: format!(
                    "unknown method `{s}` (projected_newton, accelerated_gradient, fixed_point)"
                ),
            }),
        }
    }
}

/// Preconditioner of the conjugate-gradient Newton step (projected Newton only).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FitPreconditioner {
    /// Diagonal of `H` (helper A's first version).
    Jacobi,
    /// Block Jacobi over x-lines: for each x index `i` the `n2 x n2` banded block
    /// `H_ii` restricted to the free set, factored by a banded Cholesky (bandwidth
    /// `k2 - 1`, `O(n1 n2 k2^2)` per Newton step). It is exact along y only.
    LineBlock,
    /// The default: x-line blocks times an x-direction factor, `M = L (C (x) I) L^T`
    /// on the free set F, with `L L^T` the x-line blocks of [`Self::LineBlock`] (exact
    /// along y) and, for each y index j, `C_j` the diagonally normalised coupling of H
    /// along x, `C_j(i, i') = H(ij, i'j) / sqrt(H(ij, ij) H(i'j, i'j))`, restricted to
    /// F and factored by a banded Cholesky along x (vectorised over j). If H is a
    /// Kronecker product `G_x (x) G_y` (uniform point density, lambda = 0, all free) it
    /// is the exact inverse; in general it is symmetric positive definite on F. About
    /// half the CG iterations of [`Self::LineBlock`] (BENCHMARKS.md).
    #[default]
    Kronecker,
}

impl std::fmt::Display for FitPreconditioner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Jacobi => "jacobi",
            Self::LineBlock => "line_block",
            Self::Kronecker => "kronecker",
        })
    }
}

/// Settings of the fit. Build with [`FitSettings::builder`] or deserialize (every field
/// has a default); check with [`FitSettings::validate`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FitSettings {
    /// B-spline orders `[k1, k2]` (degree + 1), 1..=8.
    pub order: [usize; 2],
    /// Knot spacing (m); the area is split into `ceil(extent / spacing)` equal spans.
    pub knot_spacing: f64,
    /// Regularisation lambda >= 0 of eq. (9) (> 0 makes the problem strictly convex).
    pub lambda: f64,
    /// Solution method.
    pub method: FitMethod,
    /// Stop when the relative KKT residual is at most this.
    pub kkt_tolerance: f64,
    /// Limit on outer iterations.
    pub max_iterations: usize,
    /// Limit on the solve time (s).
    pub max_time: f64,
    /// Fixed-point step `gamma = step_factor / L` in (0, 2) (paper: gamma in (0, 1)).
    pub step_factor: f64,
    /// Preconditioner of the projected Newton CG (default: [`FitPreconditioner::Kronecker`]).
    pub preconditioner: FitPreconditioner,
    /// Projected Newton only: a cold start (all coefficients 0) begins at the lumped
    /// quasi-interpolant `c = max(0, A^T z / rowsum(H))` when that lowers J (default
    /// true). The other methods always start at the given coefficients.
    pub lumped_start: bool,
    /// Projected Newton only: the CG's products `H p` are computed in f32 (H and p
    /// rounded to f32, eight lanes per vector: the products dominate the solve). The
    /// gradient, the line search and the returned KKT residual use the f64 H: the solve
    /// ends only once an f64 product confirms the KKT tolerance (default true).
    pub single_precision_cg: bool,
}

impl Default for FitSettings {
    fn default() -> Self {
        Self {
            order: DEFAULT_ORDER,
            knot_spacing: DEFAULT_KNOT_SPACING,
            lambda: DEFAULT_LAMBDA,
            method: FitMethod::default(),
            kkt_tolerance: DEFAULT_KKT_TOLERANCE,
            max_iterations: DEFAULT_MAX_ITERATIONS,
            max_time: DEFAULT_MAX_TIME,
            step_factor: 1.0,
            preconditioner: FitPreconditioner::default(),
            lumped_start: true,
            single_precision_cg: true,
        }
    }
}

impl FitSettings {
    /// A builder starting from the defaults.
    pub fn builder() -> FitSettingsBuilder {
        FitSettingsBuilder(Self::default())
    }

    /// Check every field; the error names the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |name: &'static str, reason: String| Err(Error::InvalidSetting { name, reason });
        if self.order.iter().any(|k| !(1..=MAX_ORDER).contains(k)) {
            return bad(
                "order",
                format!(
                    "each order must be in 1..={MAX_ORDER}, got {:?}",
                    self.order
                ),
            );
        }
        validate::positive("knot_spacing", self.knot_spacing)?;
        validate::non_negative("lambda", self.lambda)?;
        validate::positive("kkt_tolerance", self.kkt_tolerance)?;
        if self.max_iterations == 0 {
            return bad("max_iterations", "must be >= 1".into());
        }
        if !(self.max_time > 0.0) || self.max_time.is_nan() {
            return bad("max_time", format!("must be > 0 s, got {}", self.max_time));
        }
        if !(self.step_factor > 0.0 && self.step_factor < 2.0) {
            return bad(
                "step_factor",
                format!("must be in (0, 2), got {}", self.step_factor),
            );
        }
        Ok(())
    }
}

/// Builder of [`FitSettings`] (Clarabel style); [`FitSettingsBuilder::build`] validates.
#[derive(Debug, Clone)]
pub struct FitSettingsBuilder(FitSettings);

crate::builder::setters!(
    FitSettingsBuilder,
    FitSettings {
        order: [usize; 2],
        knot_spacing: f64,
        lambda: f64,
        method: FitMethod,
        kkt_tolerance: f64,
        max_iterations: usize,
        max_time: f64,
        step_factor: f64,
        preconditioner: FitPreconditioner,
        lumped_start: bool,
        single_precision_cg: bool,
    }
);

impl FitSettingsBuilder {
    /// Validate and return the settings.
    pub fn build(self) -> Result<FitSettings> {
        self.0.validate()?;
        Ok(self.0)
    }
}
