//! The non-negative least-squares fit of the risk map, paper eq. (9):
//!
//! minimise J(c) = 1/2 ||A c - z||^2 + lambda/2 ||c||^2 subject to c >= 0,
//!
//! where row `s` of `A` holds the `k1 * k2` non-zero basis products at point `s` and
//! `z_s` its risk value. The normal matrix `H = A^T A + lambda I` is assembled straight
//! into the banded diagonal (DIA) layout that the products `H x` read: coefficient
//! `(i, j)` couples only to `(i + di, j + dj)` with `|di| < k1`, `|dj| < k2`, so H is
//! `(2 k1 - 1) (2 k2 - 1)` planes of `n1 n2` numbers. No dense matrix, no triplets, no
//! second copy. The basis is evaluated in polynomial form per knot span (Horner), the
//! points are bucketed by knot cell and each cell sums only the `P1 x P2` distinct
//! tensor products (10 x 10 for cubic) before touching the planes (see `assembly.rs`).
//! The products `H x` are vectorised along y (AVX2 + FMA when available).
//!
//! Methods: projected Newton (Bertsekas 1982: Newton step on the free variables by
//! preconditioned CG (x-line block Jacobi by default), scaled gradient on the
//! estimated active set, Armijo search along the projection arc), accelerated projected gradient (FISTA with
//! gradient restart) and the paper's projected fixed-point iteration, eq. (11), with
//! step `gamma = step_factor / L`, `L` the Gershgorin bound of `H`.
//!
//! **KKT residual** (the stopping test): the projected gradient `pg_i = g_i` if
//! `c_i > 0`, `min(g_i, 0)` if `c_i = 0` (`g = H c - A^T z`), in the max norm, divided
//! by `max(||A^T z||_inf, lambda)`: the gradient of the data term at `c = 0`, so the
//! residual is relative and independent of the number of points and the risk scale.

// Index loops mirror the paper's formulas; `!(a > b)` deliberately treats NaN as invalid.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use std::time::{Duration, Instant};

use glam::DVec2;
use riskplan_types::scenario::Area;
use serde::{Deserialize, Serialize};

use super::basis::{KnotVector, MAX_ORDER};
use super::map::RiskMap;
use crate::error::{Error, Result};

#[path = "assembly.rs"]
mod assembly;
use assembly::SpanPolynomials;

/// Default orders `[k1, k2]`: cubic, so the map is C2.
pub const DEFAULT_ORDER: [usize; 2] = [4, 4];
/// Default knot spacing (m). Measured on the paper cases (0.25 m points, objects
/// inflated by [`RECOMMENDED_INFLATE_PER_EGO_WIDTH`] x ego width = 0.9 m): with 0.5 m
/// knots and `lambda = 0.1` every object's peak is within 3 % (pedestrians, trucks,
/// cars) to 10 % (trees beside the shoulder) of its class value, Table I's order
/// holds, and free road more than 1 m from objects stays below 0.7. 1 m knots cannot
/// pass: the free-road ringing is 2-4 and, without inflation, the truck (41) peaks
/// above the pedestrians (24-37).
pub const DEFAULT_KNOT_SPACING: f64 = 0.5;
/// Default regularisation lambda (eq. 9). At 0.5 m knots (about 4 points per
/// coefficient at 0.25 m point spacing) lambda = 0.1 damps the overshoot at steps
/// (lambda = 1e-3: pedestrians 43-45, trees 11.8; lambda = 0.5: everything 10 % low).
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

/// Most coefficients a fitter accepts (its stencil then takes about 1.6 GB for cubic).
pub const MAX_COEFFICIENTS: usize = 4_000_000;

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
    /// Block Jacobi over x-lines (the default): for each x index `i` the `n2 x n2`
    /// banded block `H_ii` restricted to the free set, factored by a banded Cholesky
    /// (bandwidth `k2 - 1`, `O(n1 n2 k2^2)` per Newton step). It is exact along y.
    #[default]
    LineBlock,
}

impl std::fmt::Display for FitPreconditioner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Jacobi => "jacobi",
            Self::LineBlock => "line_block",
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
    /// Preconditioner of the projected Newton CG (default: x-line block Jacobi).
    pub preconditioner: FitPreconditioner,
    /// Projected Newton only: a cold start (all coefficients 0) begins at the lumped
    /// quasi-interpolant `c = max(0, A^T z / rowsum(H))` when that lowers J (default
    /// true). The other methods always start at the given coefficients.
    pub lumped_start: bool,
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
        if !(self.knot_spacing.is_finite() && self.knot_spacing > 0.0) {
            return bad(
                "knot_spacing",
                format!("must be > 0 m, got {}", self.knot_spacing),
            );
        }
        if !(self.lambda.is_finite() && self.lambda >= 0.0) {
            return bad("lambda", format!("must be >= 0, got {}", self.lambda));
        }
        if !(self.kkt_tolerance.is_finite() && self.kkt_tolerance > 0.0) {
            return bad(
                "kkt_tolerance",
                format!("must be > 0, got {}", self.kkt_tolerance),
            );
        }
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

impl FitSettingsBuilder {
    /// Orders `[k1, k2]`.
    pub fn order(mut self, order: [usize; 2]) -> Self {
        self.0.order = order;
        self
    }
    /// Knot spacing (m).
    pub fn knot_spacing(mut self, spacing: f64) -> Self {
        self.0.knot_spacing = spacing;
        self
    }
    /// Regularisation lambda.
    pub fn lambda(mut self, lambda: f64) -> Self {
        self.0.lambda = lambda;
        self
    }
    /// Method.
    pub fn method(mut self, method: FitMethod) -> Self {
        self.0.method = method;
        self
    }
    /// Relative KKT tolerance.
    pub fn kkt_tolerance(mut self, tol: f64) -> Self {
        self.0.kkt_tolerance = tol;
        self
    }
    /// Iteration limit.
    pub fn max_iterations(mut self, n: usize) -> Self {
        self.0.max_iterations = n;
        self
    }
    /// Time limit (s).
    pub fn max_time(mut self, seconds: f64) -> Self {
        self.0.max_time = seconds;
        self
    }
    /// Fixed-point step factor.
    pub fn step_factor(mut self, f: f64) -> Self {
        self.0.step_factor = f;
        self
    }
    /// Preconditioner of the projected Newton CG.
    pub fn preconditioner(mut self, p: FitPreconditioner) -> Self {
        self.0.preconditioner = p;
        self
    }
    /// Lumped cold start of projected Newton.
    pub fn lumped_start(mut self, on: bool) -> Self {
        self.0.lumped_start = on;
        self
    }
    /// Validate and return the settings.
    pub fn build(self) -> Result<FitSettings> {
        self.0.validate()?;
        Ok(self.0)
    }
}

/// How a solve ended. Only `Converged` guarantees the KKT tolerance; the others still
/// return the best feasible (c >= 0) coefficients found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FitStatus {
    /// KKT residual <= tolerance.
    Converged,
    /// Iteration limit reached.
    MaxIterations,
    /// Time limit reached.
    TimeLimit,
    /// No points inside the area: the solution is c = 0.
    NoData,
    /// A non-finite number appeared; the coefficients are the last finite iterate.
    NumericalError,
    /// The coefficient slice has the wrong length; nothing was done.
    InvalidInput,
}

/// What a fit did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitResult {
    pub status: FitStatus,
    pub method: FitMethod,
    /// Outer iterations (Newton steps, or gradient steps).
    pub iterations: usize,
    /// Inner CG iterations (projected Newton only).
    pub cg_iterations: usize,
    /// Products `H x` with the normal matrix in the solve (the unit of work shared by
    /// all methods; the fixed point needs one per iteration), including the final
    /// KKT evaluation.
    #[serde(default)]
    pub products: usize,
    /// J(c) of eq. (9) at the returned coefficients.
    pub objective: f64,
    /// Relative KKT residual at the returned coefficients (see the module doc).
    pub kkt_residual: f64,
    /// Time to assemble A^T A + lambda I and A^T z (s).
    pub assembly_time: f64,
    /// Time of the solve (s).
    pub solve_time: f64,
    /// Points inside the area that were used.
    pub points_used: usize,
    /// Points skipped (non-finite, or outside the area).
    pub points_skipped: usize,
}

/// A caller-owned fitter for one knot layout: owns the banded normal matrix, the
/// right-hand side and all solver work vectors, allocated once, reused for every refit
/// (no allocation in [`RiskMapFitter::fit`] once the point buffers have grown to the
/// largest cloud seen).
#[derive(Debug, Clone)]
pub struct RiskMapFitter {
    knots_x: KnotVector,
    knots_y: KnotVector,
    settings: FitSettings,
    n1: usize,
    n2: usize,
    /// Stencil width in y (2 k2 - 1) and size ((2 k1 - 1)(2 k2 - 1)).
    sw: usize,
    ss: usize,
    /// H = A^T A + lambda I in diagonal layout by x-line: entry `e` (stencil position
    /// `(di, dj)`, `e = (di + k1 - 1) sw + dj + k2 - 1`) of row `(i, j)` at
    /// `dia[(i ss + e) n2 + j]`, so the `ss` planes of one x-line are contiguous.
    dia: Vec<f64>,
    /// Polynomial form of the basis on each knot span, x and y.
    poly_x: SpanPolynomials,
    poly_y: SpanPolynomials,
    /// A^T z.
    rhs: Vec<f64>,
    /// z^T z.
    zz: f64,
    points_used: usize,
    points_skipped: usize,
    assembly_time: f64,
    /// AVX2 + FMA kernels available (checked once at construction).
    simd: bool,
    work: Work,
}

#[derive(Debug, Clone, Default)]
struct Work {
    /// Padded vector for the stencil product, (n1 + 2(k1-1)) x (n2 + 2(k2-1)).
    padded: Vec<f64>,
    hc: Vec<f64>,
    grad: Vec<f64>,
    dir: Vec<f64>,
    trial: Vec<f64>,
    htrial: Vec<f64>,
    /// `H d_F` of the Newton direction on the free set (summed by the CG).
    hd: Vec<f64>,
    r: Vec<f64>,
    z: Vec<f64>,
    p: Vec<f64>,
    q: Vec<f64>,
    free: Vec<bool>,
    inv_diag: Vec<f64>,
    /// Banded Cholesky factors of the x-line blocks, `k2` numbers per row:
    /// `[1 / L_rr, L_{r,r-1}, .., L_{r,r-k2+1}]`.
    band: Vec<f64>,
    /// Assembly buffers (grown on demand, kept): usable points `[x, y, z]`, their knot
    /// cell, the cell offsets of the counting sort, its cursors, the sorted points.
    raw: Vec<[f64; 3]>,
    cell: Vec<u32>,
    start: Vec<u32>,
    cursor: Vec<u32>,
    sorted: Vec<[f64; 3]>,
    /// DIA offsets of the entries of one cell's block and their index in its sums.
    flush: Vec<(usize, usize)>,
    /// One column of cells' sums during the assembly, `[sum][cy]`.
    colbuf: Vec<f64>,
    /// Products `H x` of the current solve.
    products: usize,
}

impl RiskMapFitter {
    /// A fitter for uniform knots over `area` with the settings' order and spacing.
    pub fn for_area(area: Area, settings: FitSettings) -> Result<Self> {
        settings.validate()?;
        check_area(&area)?;
        let kx = KnotVector::uniform(
            area.x_min,
            area.x_max,
            settings.knot_spacing,
            settings.order[0],
        )?;
        let ky = KnotVector::uniform(
            area.y_min,
            area.y_max,
            settings.knot_spacing,
            settings.order[1],
        )?;
        Self::new(kx, ky, settings)
    }

    /// A fitter for given knots (the settings' order and spacing are ignored).
    pub fn new(knots_x: KnotVector, knots_y: KnotVector, settings: FitSettings) -> Result<Self> {
        settings.validate()?;
        let (k1, k2) = (knots_x.order(), knots_y.order());
        let (n1, n2) = (knots_x.num_basis(), knots_y.num_basis());
        let n = n1 * n2;
        if n > MAX_COEFFICIENTS {
            return Err(Error::InvalidInput(format!(
                "{n1} x {n2} coefficients is too many"
            )));
        }
        let sw = 2 * k2 - 1;
        let ss = (2 * k1 - 1) * sw;
        let padded_len = (n1 + 2 * (k1 - 1)) * (n2 + 2 * (k2 - 1));
        let v = || vec![0.0; n];
        let (poly_x, poly_y) = (
            SpanPolynomials::new(&knots_x),
            SpanPolynomials::new(&knots_y),
        );
        Ok(Self {
            knots_x,
            knots_y,
            settings,
            n1,
            n2,
            sw,
            ss,
            dia: vec![0.0; n * ss],
            poly_x,
            poly_y,
            rhs: v(),
            zz: 0.0,
            points_used: 0,
            points_skipped: 0,
            assembly_time: 0.0,
            simd: simd_available(),
            work: Work {
                padded: vec![0.0; padded_len],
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
                free: vec![false; n],
                inv_diag: v(),
                band: vec![0.0; n * k2],
                ..Work::default()
            },
        })
    }

    /// Number of coefficients `n1 * n2`.
    pub fn num_coefficients(&self) -> usize {
        self.n1 * self.n2
    }

    /// The settings.
    pub fn settings(&self) -> &FitSettings {
        &self.settings
    }

    /// Change method, tolerance, limits or lambda (order and spacing are fixed by the
    /// knots). Takes effect at the next `assemble`/`fit`.
    pub fn set_settings(&mut self, settings: FitSettings) -> Result<()> {
        settings.validate()?;
        self.settings = settings;
        Ok(())
    }

    /// Knots in x and y.
    pub fn knots(&self) -> (&KnotVector, &KnotVector) {
        (&self.knots_x, &self.knots_y)
    }

    /// A risk map from this fitter's knots and `coeffs`.
    pub fn to_map(&self, coeffs: &[f64]) -> Result<RiskMap> {
        RiskMap::new(self.knots_x.clone(), self.knots_y.clone(), coeffs.to_vec())
    }

    /// Assemble `A^T A + lambda I`, `A^T z` and `z^T z` from `(position (m), risk)`
    /// pairs. Points that are not finite or lie outside the area are skipped (counted).
    /// Returns the number of points used.
    pub fn assemble(&mut self, points: impl IntoIterator<Item = (DVec2, f64)>) -> usize {
        let start = Instant::now();
        let (used, skipped) = self.assemble_dia(points);
        self.points_used = used;
        self.points_skipped = skipped;
        self.assembly_time = start.elapsed().as_secs_f64();
        used
    }

    /// Whether `p` lies in the area (closed) and `z` is finite.
    fn usable(&self, p: DVec2, z: f64) -> bool {
        let (xa, xb) = self.knots_x.domain();
        let (ya, yb) = self.knots_y.domain();
        p.x >= xa && p.x <= xb && p.y >= ya && p.y <= yb && z.is_finite()
    }

    /// Assemble from `points` and solve; `coeffs` (length `n1 * n2`, x index major) is
    /// the warm start in and the solution out.
    pub fn fit(
        &mut self,
        points: impl IntoIterator<Item = (DVec2, f64)>,
        coeffs: &mut [f64],
    ) -> FitResult {
        self.assemble(points);
        self.solve(coeffs)
    }

    /// Solve with the last assembled data; `coeffs` is the warm start in and the
    /// solution out (projected onto c >= 0 first; non-finite entries become 0).
    pub fn solve(&mut self, coeffs: &mut [f64]) -> FitResult {
        let start = Instant::now();
        let mut result = FitResult {
            status: FitStatus::InvalidInput,
            method: self.settings.method,
            iterations: 0,
            cg_iterations: 0,
            products: 0,
            objective: f64::NAN,
            kkt_residual: f64::NAN,
            assembly_time: self.assembly_time,
            solve_time: 0.0,
            points_used: self.points_used,
            points_skipped: self.points_skipped,
        };
        if coeffs.len() != self.num_coefficients() {
            result.objective = 0.0;
            result.kkt_residual = 0.0;
            return result;
        }
        for c in coeffs.iter_mut() {
            *c = if c.is_finite() { c.max(0.0) } else { 0.0 };
        }
        if self.points_used == 0 && self.settings.lambda == 0.0 {
            coeffs.fill(0.0);
            result.status = FitStatus::NoData;
            result.objective = 0.0;
            result.kkt_residual = 0.0;
            return result;
        }
        let limit = Limits {
            start,
            max_time: Duration::from_secs_f64(self.settings.max_time.min(1e6)),
            max_iterations: self.settings.max_iterations,
            tol: self.settings.kkt_tolerance,
        };
        self.work.products = 0;
        let (status, iters, cg) = match self.settings.method {
            FitMethod::ProjectedNewton => self.projected_newton(coeffs, &limit),
            FitMethod::AcceleratedGradient => self.accelerated_gradient(coeffs, &limit),
            FitMethod::FixedPoint => self.fixed_point(coeffs, &limit),
        };
        // The fixed point and projected Newton end with `work.hc = H c` for the
        // returned c (FISTA only when it stopped at a KKT check): reuse it.
        let hc_valid = match self.settings.method {
            FitMethod::FixedPoint | FitMethod::ProjectedNewton => true,
            FitMethod::AcceleratedGradient => status == FitStatus::Converged,
        };
        let (f, kkt) = if hc_valid {
            let hc = &self.work.hc;
            (
                objective(coeffs, hc, &self.rhs, self.zz),
                projected_gradient_norm(coeffs, hc, &self.rhs) / self.kkt_scale(),
            )
        } else {
            self.objective_and_kkt(coeffs)
        };
        result.status = if self.points_used == 0 && status == FitStatus::Converged {
            FitStatus::NoData
        } else {
            status
        };
        result.iterations = iters;
        result.cg_iterations = cg;
        result.products = self.work.products;
        result.objective = f;
        result.kkt_residual = kkt;
        result.solve_time = start.elapsed().as_secs_f64();
        result
    }

    /// `y = H x` through the padded stencil product.
    fn apply(
        &self,
        count: &mut usize,
        padded: &mut [f64],
        x: &[f64],
        mask: Option<&[bool]>,
        y: &mut [f64],
    ) {
        *count += 1;
        let (k1, k2) = (self.knots_x.order(), self.knots_y.order());
        let (n1, n2) = (self.n1, self.n2);
        let p2 = n2 + 2 * (k2 - 1);
        for i in 0..n1 {
            let dst = &mut padded[(i + k1 - 1) * p2 + k2 - 1..(i + k1 - 1) * p2 + k2 - 1 + n2];
            let src = &x[i * n2..(i + 1) * n2];
            match mask {
                None => dst.copy_from_slice(src),
                Some(m) => {
                    for ((d, &s), &f) in dst.iter_mut().zip(src).zip(&m[i * n2..(i + 1) * n2]) {
                        *d = if f { s } else { 0.0 };
                    }
                }
            }
        }
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: `simd` is true only if the CPU reported avx2 and fma.
            unsafe { self.product_avx2(padded, y) };
            return;
        }
        self.product::<false>(padded, y)
    }

    /// [`Self::product`] compiled for AVX2 + FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn product_avx2(&self, padded: &[f64], y: &mut [f64]) {
        self.product::<true>(padded, y)
    }

    /// [`Self::product`] for a stencil width `SW` known at compile time: the `SW`
    /// entries of one stencil row `a` are summed in a register per j (y is loaded and
    /// stored once per `a` instead of once per entry).
    #[inline(always)]
    fn product_fused<const SW: usize, const FMA: bool>(&self, padded: &[f64], y: &mut [f64]) {
        let k1 = self.knots_x.order();
        let (n1, n2, ss) = (self.n1, self.n2, self.ss);
        let p2 = n2 + SW - 1;
        for i in 0..n1 {
            let yl = &mut y[i * n2..(i + 1) * n2];
            yl.fill(0.0);
            let line = &self.dia[i * ss * n2..(i + 1) * ss * n2];
            for a in 0..2 * k1 - 1 {
                let xrow = &padded[(i + a) * p2..(i + a + 1) * p2];
                let hrow = &line[a * SW * n2..(a + 1) * SW * n2];
                let mut h: [&[f64]; SW] = [&[]; SW];
                let mut x: [&[f64]; SW] = [&[]; SW];
                for b in 0..SW {
                    h[b] = &hrow[b * n2..(b + 1) * n2];
                    x[b] = &xrow[b..b + n2];
                }
                for j in 0..n2 {
                    let mut acc = yl[j];
                    for b in 0..SW {
                        acc = madd::<FMA>(h[b][j], x[b][j], acc);
                    }
                    yl[j] = acc;
                }
            }
        }
    }

    /// `y = H x` from the padded `x` with H in diagonal (DIA) layout: for each x-line
    /// `i` and stencil entry `(a, b)`, `y[i, ..] += H_ab[i, ..] * x[i + a, b ..]`, all
    /// contiguous in j (vectorised over j, any orders).
    #[inline(always)]
    fn product<const FMA: bool>(&self, padded: &[f64], y: &mut [f64]) {
        match self.sw {
            7 => return self.product_fused::<7, FMA>(padded, y),
            5 => return self.product_fused::<5, FMA>(padded, y),
            _ => {}
        }
        let (k1, k2) = (self.knots_x.order(), self.knots_y.order());
        let (n1, n2, ss) = (self.n1, self.n2, self.ss);
        let p2 = n2 + 2 * (k2 - 1);
        let (sw, rows) = (self.sw, 2 * k1 - 1);
        for i in 0..n1 {
            let yl = &mut y[i * n2..(i + 1) * n2];
            yl.fill(0.0);
            let line = &self.dia[i * ss * n2..(i + 1) * ss * n2];
            for a in 0..rows {
                let xrow = &padded[(i + a) * p2..(i + a + 1) * p2];
                for b in 0..sw {
                    let e = a * sw + b;
                    let h = &line[e * n2..(e + 1) * n2];
                    let x = &xrow[b..b + n2];
                    for ((yv, &hv), &xv) in yl.iter_mut().zip(h).zip(x) {
                        *yv = madd::<FMA>(hv, xv, *yv);
                    }
                }
            }
        }
    }

    /// Diagonal of H.
    fn diag(&self, row: usize) -> f64 {
        let centre = (self.knots_x.order() - 1) * self.sw + (self.knots_y.order() - 1);
        self.dia[self.dia_index(centre, row / self.n2, row % self.n2)]
    }

    /// Gershgorin bound of the largest eigenvalue of H (largest absolute row sum).
    fn gershgorin(&self) -> f64 {
        let n2 = self.n2;
        let mut best = 0.0_f64;
        for line in self.dia.chunks_exact(self.ss * n2) {
            for j in 0..n2 {
                let s: f64 = (0..self.ss).map(|e| line[e * n2 + j].abs()).sum();
                best = best.max(s);
            }
        }
        best
    }

    /// Scale of the KKT residual.
    fn kkt_scale(&self) -> f64 {
        let b = self.rhs.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        b.max(self.settings.lambda).max(f64::MIN_POSITIVE)
    }

    /// J(c) and the relative KKT residual.
    fn objective_and_kkt(&mut self, c: &[f64]) -> (f64, f64) {
        let mut padded = std::mem::take(&mut self.work.padded);
        let mut hc = std::mem::take(&mut self.work.hc);
        let mut count = 0;
        self.apply(&mut count, &mut padded, c, None, &mut hc);
        self.work.products += count;
        let f = objective(c, &hc, &self.rhs, self.zz);
        let kkt = projected_gradient_norm(c, &hc, &self.rhs) / self.kkt_scale();
        self.work.padded = padded;
        self.work.hc = hc;
        (f, kkt)
    }

    /// The paper's eq. (11): c <- P(c - gamma (H c - A^T z)), gamma = step_factor / L.
    fn fixed_point(&mut self, c: &mut [f64], lim: &Limits) -> (FitStatus, usize, usize) {
        let gamma = self.settings.step_factor / self.gershgorin();
        let scale = self.kkt_scale();
        let mut w = std::mem::take(&mut self.work);
        let status;
        let mut it: usize = 0;
        loop {
            self.apply(&mut w.products, &mut w.padded, c, None, &mut w.hc);
            let kkt = projected_gradient_norm(c, &w.hc, &self.rhs) / scale;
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
            for ((ci, &h), &b) in c.iter_mut().zip(&w.hc).zip(&self.rhs) {
                *ci = (*ci - gamma * (h - b)).max(0.0);
            }
            it += 1;
        }
        self.work = w;
        (status, it, 0)
    }

    /// FISTA with gradient restart (O'Donoghue & Candes), step 1/L.
    fn accelerated_gradient(&mut self, c: &mut [f64], lim: &Limits) -> (FitStatus, usize, usize) {
        let step = 1.0 / self.gershgorin();
        let scale = self.kkt_scale();
        let mut w = std::mem::take(&mut self.work);
        // y = extrapolated point (w.trial), c_prev in w.dir.
        w.trial.copy_from_slice(c);
        w.dir.copy_from_slice(c);
        let mut t = 1.0_f64;
        let status;
        let mut it: usize = 0;
        loop {
            // Check KKT at c every few iterations (costs one product).
            if it.is_multiple_of(10) {
                self.apply(&mut w.products, &mut w.padded, c, None, &mut w.hc);
                let kkt = projected_gradient_norm(c, &w.hc, &self.rhs) / scale;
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
            self.apply(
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
        self.work = w;
        (status, it, 0)
    }

    /// Projected Newton (Bertsekas): Newton step on the free set by PCG, scaled
    /// gradient step on the epsilon-active set, Armijo search along the projection arc.
    fn projected_newton(&mut self, c: &mut [f64], lim: &Limits) -> (FitStatus, usize, usize) {
        let n = c.len();
        let scale = self.kkt_scale();
        let mut w = std::mem::take(&mut self.work);
        for row in 0..n {
            let d = self.diag(row);
            w.inv_diag[row] = if d > 0.0 { 1.0 / d } else { 0.0 };
        }
        let l_bound = self.gershgorin();
        let status;
        let (mut it, mut cg_total) = (0, 0);
        // The last step kept the zero pattern of c and was a full unprojected Newton step:
        // the active set is settled, so solve the free system to the tolerance at once.
        let mut settled = false;
        let cold = c.iter().all(|&v| v == 0.0);
        if cold && self.settings.lumped_start {
            self.lumped_guess(c);
        }
        self.apply(&mut w.products, &mut w.padded, c, None, &mut w.hc);
        let mut f = objective(c, &w.hc, &self.rhs, self.zz);
        if cold && !(f < 0.5 * self.zz) {
            // The guess did not lower J(0) = z^T z / 2: start from 0 after all.
            c.fill(0.0);
            w.hc.fill(0.0);
            f = 0.5 * self.zz;
        }
        loop {
            for i in 0..n {
                w.grad[i] = w.hc[i] - self.rhs[i];
            }
            let kkt = projected_gradient_norm(c, &w.hc, &self.rhs) / scale;
            if !kkt.is_finite() || !f.is_finite() {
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
            // epsilon-active set: c_i <= eps and g_i > 0.
            let mut eps = 0.0_f64;
            for i in 0..n {
                eps = eps.max((c[i] - (c[i] - w.grad[i]).max(0.0)).abs());
            }
            let eps = eps.min(1e-3 * (1.0 + c.iter().fold(0.0_f64, |m, v| m.max(*v))));
            let mut any_free = false;
            for i in 0..n {
                w.free[i] = !(c[i] <= eps && w.grad[i] > 0.0) && w.inv_diag[i] > 0.0;
                any_free |= w.free[i];
            }
            // Newton direction on the free set: H_FF d_F = -g_F (inexact, forcing eta).
            let eta = if settled { 0.0 } else { forcing(kkt) };
            // No need to solve beyond the KKT tolerance: the free gradient after a
            // full step is the CG residual, so stop once it is a fraction of it.
            let floor = PCG_TOLERANCE_FRACTION * lim.tol * scale;
            if any_free && self.settings.preconditioner == FitPreconditioner::LineBlock {
                self.factor_line_blocks(&w.free, &mut w.band);
            }
            let cg = if any_free {
                self.pcg(&mut w, eta, floor)
            } else {
                w.hd.fill(0.0);
                0
            };
            cg_total += cg;
            for i in 0..n {
                if !w.free[i] {
                    w.dir[i] = -w.grad[i] * w.inv_diag[i];
                }
            }
            // Armijo search along the projection arc.
            let mut alpha = 1.0;
            let mut accepted = false;
            let mut unprojected = false;
            for _ in 0..40 {
                let mut decrease = 0.0;
                // Whether the trial point is c + d_F exactly (no bound hit on the free
                // set, the active entries stay at 0): then H trial = H c + H d_F, with
                // H d_F summed by the CG, and no product is needed.
                let mut exact = alpha == 1.0;
                for i in 0..n {
                    let t = (c[i] + alpha * w.dir[i]).max(0.0);
                    exact &= if w.free[i] {
                        t == c[i] + w.dir[i]
                    } else {
                        t == 0.0 && c[i] == 0.0
                    };
                    w.trial[i] = t;
                    decrease += w.grad[i] * (t - c[i]);
                }
                if exact {
                    for i in 0..n {
                        w.htrial[i] = w.hc[i] + w.hd[i];
                    }
                } else {
                    self.apply(
                        &mut w.products,
                        &mut w.padded,
                        &w.trial,
                        None,
                        &mut w.htrial,
                    );
                }
                unprojected = exact;
                let f_trial = objective(&w.trial, &w.htrial, &self.rhs, self.zz);
                if f_trial <= f + 1e-4 * decrease && decrease <= 0.0 {
                    accepted = true;
                    f = f_trial;
                    break;
                }
                alpha *= 0.5;
            }
            if !accepted {
                // Fall back to a projected gradient step 1/L (always a descent).
                let gamma = 1.0 / l_bound;
                for i in 0..n {
                    w.trial[i] = (c[i] - gamma * w.grad[i]).max(0.0);
                }
                self.apply(
                    &mut w.products,
                    &mut w.padded,
                    &w.trial,
                    None,
                    &mut w.htrial,
                );
                f = objective(&w.trial, &w.htrial, &self.rhs, self.zz);
            }
            settled = accepted
                && unprojected
                && c.iter()
                    .zip(&w.trial)
                    .all(|(&a, &b)| (a > 0.0) == (b > 0.0));
            c.copy_from_slice(&w.trial);
            std::mem::swap(&mut w.hc, &mut w.htrial);
            it += 1;
        }
        self.work = w;
        (status, it, cg_total)
    }

    /// Preconditioned CG for H_FF d_F = -g_F, from d = 0, to a relative residual of
    /// `eta` (2-norm) or an absolute one of `floor`. Writes d into `w.dir` (free
    /// entries). Returns the iteration count.
    fn pcg(&self, w: &mut Work, eta: f64, floor: f64) -> usize {
        let n = w.dir.len();
        let mut r0 = 0.0;
        for i in 0..n {
            w.dir[i] = 0.0;
            w.hd[i] = 0.0;
            w.r[i] = if w.free[i] { -w.grad[i] } else { 0.0 };
            r0 += w.r[i] * w.r[i];
        }
        self.precondition(w);
        let mut rz = dot(&w.r, &w.z);
        w.p.copy_from_slice(&w.z);
        let target = (eta * eta * r0).max(floor * floor);
        let max_cg = 500.min(n);
        let mut k = 0;
        while k < max_cg {
            // p is zero off the free set (so is the preconditioned residual): q = H p
            // needs no mask, and it is the full column product, summed into H d.
            self.apply(&mut w.products, &mut w.padded, &w.p, None, &mut w.q);
            let mut pq = 0.0;
            for i in 0..n {
                if w.free[i] {
                    pq += w.p[i] * w.q[i];
                }
            }
            if !(pq > 0.0) {
                break;
            }
            let alpha = rz / pq;
            let mut rr = 0.0;
            for i in 0..n {
                w.hd[i] += alpha * w.q[i];
                if w.free[i] {
                    w.dir[i] += alpha * w.p[i];
                    w.r[i] -= alpha * w.q[i];
                    rr += w.r[i] * w.r[i];
                }
            }
            k += 1;
            if rr <= target {
                break;
            }
            self.precondition(w);
            let rz_new = dot(&w.r, &w.z);
            let beta = rz_new / rz;
            rz = rz_new;
            for i in 0..n {
                if w.free[i] {
                    w.p[i] = w.z[i] + beta * w.p[i];
                }
            }
        }
        k
    }

    /// `w.z = M^-1 w.r` on the free set (zero elsewhere), `M` the chosen
    /// preconditioner of `H_FF`.
    fn precondition(&self, w: &mut Work) {
        match self.settings.preconditioner {
            FitPreconditioner::Jacobi => {
                for i in 0..w.z.len() {
                    w.z[i] = if w.free[i] {
                        w.r[i] * w.inv_diag[i]
                    } else {
                        0.0
                    };
                }
            }
            FitPreconditioner::LineBlock => self.solve_line_blocks(&w.band, &w.r, &mut w.z),
        }
    }

    /// Banded Cholesky `L L^T` of every x-line block `H_ii` (couplings `(i, j)` -
    /// `(i, j')`, `|j - j'| < k2`) restricted to `free`; rows off the free set become
    /// zero rows (their solution is 0). Layout in `band`: see [`Work::band`]. A pivot
    /// that is not clearly positive (only possible with lambda = 0) is replaced by the
    /// diagonal of H, which keeps the preconditioner symmetric positive definite.
    fn factor_line_blocks(&self, free: &[bool], band: &mut [f64]) {
        let (k1, k2) = (self.knots_x.order(), self.knots_y.order());
        let b = k2 - 1;
        let (n1, n2) = (self.n1, self.n2);
        // Offset of the di = 0 row of a stencil; entry dj is at `mid + b + dj`.
        let mid = (k1 - 1) * self.sw;
        // H(r, r + dj) for dj = -b..=b.
        let h = |r: usize, dj: usize| self.dia[self.dia_index(mid + dj, r / n2, r % n2)];
        for i in 0..n1 {
            for j in 0..n2 {
                let r = i * n2 + j;
                let mut st = [0.0; MAX_ORDER];
                for (t, v) in st.iter_mut().enumerate().take(b + 1) {
                    *v = h(r, b - t);
                }
                // st[t] = H(r, r - t).
                band[r * k2..(r + 1) * k2].fill(0.0);
                if !free[r] || !(st[0] > 0.0) {
                    continue;
                }
                let tmax = b.min(j);
                for t in (1..=tmax).rev() {
                    let c = r - t;
                    if !free[c] {
                        continue;
                    }
                    let mut v = st[t];
                    for u in t + 1..=tmax {
                        v -= band[r * k2 + u] * band[c * k2 + u - t];
                    }
                    band[r * k2 + t] = v * band[c * k2];
                }
                let mut d = st[0];
                for t in 1..=tmax {
                    d -= band[r * k2 + t] * band[r * k2 + t];
                }
                if !(d > 1e-12 * st[0]) {
                    d = st[0];
                }
                band[r * k2] = 1.0 / d.sqrt();
            }
        }
    }

    /// `z = (L L^T)^-1 r` line by line with the factors of [`Self::factor_line_blocks`]
    /// (eight lines in lockstep: independent recurrences overlap in the CPU).
    fn solve_line_blocks(&self, band: &[f64], r: &[f64], z: &mut [f64]) {
        let mut i = 0;
        while i + 8 <= self.n1 {
            self.solve_lines::<8>(band, r, z, i);
            i += 8;
        }
        while i + 4 <= self.n1 {
            self.solve_lines::<4>(band, r, z, i);
            i += 4;
        }
        while i < self.n1 {
            self.solve_lines::<1>(band, r, z, i);
            i += 1;
        }
    }

    /// Forward and back substitution of lines `i0 .. i0 + L`.
    #[inline(always)]
    fn solve_lines<const L: usize>(&self, band: &[f64], r: &[f64], z: &mut [f64], i0: usize) {
        let k2 = self.knots_y.order();
        let b = k2 - 1;
        let n2 = self.n2;
        for j in 0..n2 {
            for l in 0..L {
                let row = (i0 + l) * n2 + j;
                let mut v = r[row];
                for t in 1..=b.min(j) {
                    v -= band[row * k2 + t] * z[row - t];
                }
                z[row] = v * band[row * k2];
            }
        }
        for j in (0..n2).rev() {
            for l in 0..L {
                let row = (i0 + l) * n2 + j;
                let mut v = z[row];
                for t in 1..=b.min(n2 - 1 - j) {
                    v -= band[(row + t) * k2 + t] * z[row + t];
                }
                z[row] = v * band[row * k2];
            }
        }
    }

    /// The lumped quasi-interpolant `c_i = max(0, b_i / sum_j H_ij)` (for a constant
    /// risk v over the support it gives about v).
    fn lumped_guess(&self, c: &mut [f64]) {
        c.fill(0.0);
        for (line, out) in self
            .dia
            .chunks_exact(self.ss * self.n2)
            .zip(c.chunks_exact_mut(self.n2))
        {
            for plane in line.chunks_exact(self.n2) {
                for (s, v) in out.iter_mut().zip(plane) {
                    *s += v;
                }
            }
        }
        for (ci, b) in c.iter_mut().zip(&self.rhs) {
            *ci = if *ci > 0.0 { (b / *ci).max(0.0) } else { 0.0 };
        }
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// `a * b + c`, fused when `FMA` (only in code compiled with the fma feature).
#[inline(always)]
fn madd<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

/// Whether the AVX2 + FMA kernels can run on this CPU.
fn simd_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

struct Limits {
    start: Instant,
    max_time: Duration,
    max_iterations: usize,
    tol: f64,
}

impl Limits {
    fn stop(&self, it: usize) -> Option<FitStatus> {
        if it >= self.max_iterations {
            Some(FitStatus::MaxIterations)
        } else if self.start.elapsed() > self.max_time {
            Some(FitStatus::TimeLimit)
        } else {
            None
        }
    }
}

/// CG stops when its residual (2-norm) is below this fraction of the KKT tolerance
/// (in gradient units), or below the forcing term [`forcing`] times the start.
const PCG_TOLERANCE_FRACTION: f64 = 0.3;

/// Inexact-Newton forcing term eta(kkt) = sqrt(kkt) in [1e-6, 0.1] (relative CG
/// residual; superlinear convergence). Measured on paper case 1: eta = 0.1 and
/// eta = kkt need the same total CG work (53-68 iterations).
fn forcing(kkt: f64) -> f64 {
    kkt.sqrt().clamp(1e-6, 0.1)
}

/// J(c) = 1/2 c^T H c - b^T c + 1/2 z^T z.
fn objective(c: &[f64], hc: &[f64], b: &[f64], zz: f64) -> f64 {
    let mut s = 0.0;
    for i in 0..c.len() {
        s += c[i] * (0.5 * hc[i] - b[i]);
    }
    s + 0.5 * zz
}

/// Max norm of the projected gradient of (9) at c >= 0.
fn projected_gradient_norm(c: &[f64], hc: &[f64], b: &[f64]) -> f64 {
    let mut m = 0.0_f64;
    for i in 0..c.len() {
        let g = hc[i] - b[i];
        let pg = if c[i] > 0.0 { g } else { g.min(0.0) };
        m = m.max(pg.abs());
    }
    m
}

fn check_area(area: &Area) -> Result<()> {
    let ok = [area.x_min, area.x_max, area.y_min, area.y_max]
        .iter()
        .all(|v| v.is_finite())
        && area.x_min < area.x_max
        && area.y_min < area.y_max;
    if ok {
        Ok(())
    } else {
        Err(Error::InvalidInput(format!(
            "area [{}, {}] x [{}, {}] must be finite and non-empty",
            area.x_min, area.x_max, area.y_min, area.y_max
        )))
    }
}

/// Fit a risk map over `area` from `(position (m), risk)` points with uniform knots
/// (`settings.order`, `settings.knot_spacing`), cold start. For repeated fits keep a
/// [`RiskMapFitter`] and warm-start it instead.
pub fn fit_risk_map(
    area: Area,
    points: impl IntoIterator<Item = (DVec2, f64)>,
    settings: &FitSettings,
) -> Result<(RiskMap, FitResult)> {
    let mut fitter = RiskMapFitter::for_area(area, settings.clone())?;
    let mut coeffs = vec![0.0; fitter.num_coefficients()];
    let result = fitter.fit(points, &mut coeffs);
    let map = fitter.to_map(&coeffs)?;
    Ok((map, result))
}

#[cfg(test)]
mod component_tests {
    use super::*;

    fn hash(mut x: u64) -> f64 {
        x ^= x >> 33;
        x = x.wrapping_mul(0xff51afd7ed558ccd);
        x ^= x >> 33;
        x = x.wrapping_mul(0xc4ceb9fe1a85ec53);
        x ^= x >> 33;
        (x >> 11) as f64 / (1u64 << 53) as f64
    }

    /// An assembled fitter over a 6 m x 5 m area with random points and risks.
    fn assembled(order: [usize; 2], lambda: f64, seed: u64) -> (RiskMapFitter, Vec<(DVec2, f64)>) {
        let area = Area {
            x_min: 0.0,
            x_max: 6.0,
            y_min: -1.0,
            y_max: 4.0,
        };
        let s = FitSettings::builder()
            .order(order)
            .knot_spacing(0.45)
            .lambda(lambda)
            .build()
            .unwrap();
        let mut f = RiskMapFitter::for_area(area, s).unwrap();
        let pts: Vec<(DVec2, f64)> = (0..900u64)
            .map(|k| {
                let p = DVec2::new(
                    6.0 * hash(seed + 3 * k),
                    -1.0 + 5.0 * hash(seed + 3 * k + 1),
                );
                (p, 40.0 * hash(seed + 3 * k + 2) - 5.0)
            })
            .collect();
        f.assemble(pts.iter().copied());
        (f, pts)
    }

    /// H(r, r + di n2 + dj) from the row-major stencil.
    fn entry(f: &RiskMapFitter, r: usize, di: isize, dj: isize) -> f64 {
        let (k1, k2) = (f.knots_x.order() as isize, f.knots_y.order() as isize);
        let e = ((di + k1 - 1) * f.sw as isize + dj + k2 - 1) as usize;
        f.dia[f.dia_index(e, r / f.n2, r % f.n2)]
    }

    #[test]
    fn line_block_preconditioner_solves_each_free_block_exactly() {
        for (seed, order) in [[4, 4], [3, 2], [2, 5], [1, 3], [5, 1]]
            .into_iter()
            .enumerate()
        {
            let (mut f, _) = assembled(order, [0.1, 1e-3, 0.0, 1.0, 0.01][seed], seed as u64);
            let n = f.num_coefficients();
            let free: Vec<bool> = (0..n)
                .map(|i| hash(1000 + i as u64) < 0.7 && f.diag(i) > 0.0)
                .collect();
            let r: Vec<f64> = (0..n)
                .map(|i| {
                    if free[i] {
                        hash(5000 + i as u64) - 0.5
                    } else {
                        0.0
                    }
                })
                .collect();
            let mut band = std::mem::take(&mut f.work.band);
            f.factor_line_blocks(&free, &mut band);
            let mut z = vec![f64::NAN; n];
            f.solve_line_blocks(&band, &r, &mut z);
            let (n2, b) = (f.n2 as isize, order[1] as isize - 1);
            for row in 0..n {
                if !free[row] {
                    assert_eq!(z[row], 0.0);
                    continue;
                }
                let j = row as isize % n2;
                let mut bz = 0.0;
                for dj in -b..=b {
                    let c = row as isize + dj;
                    if j + dj >= 0 && j + dj < n2 && free[c as usize] {
                        bz += entry(&f, row, 0, dj) * z[c as usize];
                    }
                }
                assert!(
                    (bz - r[row]).abs() <= 1e-9 * (1.0 + r[row].abs()),
                    "order {order:?} row {row}: {bz} vs {}",
                    r[row]
                );
            }
        }
    }

    #[test]
    fn dia_product_and_bucketed_assembly_match_direct_sums() {
        for (seed, order) in [[4, 4], [3, 3], [2, 2], [3, 5]].into_iter().enumerate() {
            let (mut f, pts) = assembled(order, 0.05, 77 + seed as u64);
            let n = f.num_coefficients();
            // Assembly: against the plain per-point sum of A^T A, A^T z, z^T z.
            let (k1, k2) = (order[0], order[1]);
            let mut dense = vec![0.0; n * n];
            let mut rhs = vec![0.0; n];
            let mut zz = 0.0;
            for &(p, z) in &pts {
                let (sx, sy) = (f.knots_x.find_span(p.x), f.knots_y.find_span(p.y));
                let (mut bx, mut by) = ([0.0; MAX_ORDER], [0.0; MAX_ORDER]);
                f.knots_x.basis(p.x, sx, &mut bx);
                f.knots_y.basis(p.y, sy, &mut by);
                let idx = |a: usize, b: usize| (sx + 1 - k1 + a) * f.n2 + sy + 1 - k2 + b;
                for a in 0..k1 {
                    for b in 0..k2 {
                        rhs[idx(a, b)] += bx[a] * by[b] * z;
                        for c in 0..k1 {
                            for d in 0..k2 {
                                dense[idx(a, b) * n + idx(c, d)] += bx[a] * by[b] * bx[c] * by[d];
                            }
                        }
                    }
                }
                zz += z * z;
            }
            for i in 0..n {
                dense[i * n + i] += 0.05;
            }
            assert!((f.zz - zz).abs() <= 1e-9 * zz);
            for r in 0..n {
                assert!((f.rhs[r] - rhs[r]).abs() <= 1e-9 * (1.0 + rhs[r].abs()));
                let (i, j) = ((r / f.n2) as isize, (r % f.n2) as isize);
                for di in -(k1 as isize - 1)..k1 as isize {
                    for dj in -(k2 as isize - 1)..k2 as isize {
                        let (i2, j2) = (i + di, j + dj);
                        if i2 < 0 || j2 < 0 || i2 >= f.n1 as isize || j2 >= f.n2 as isize {
                            continue;
                        }
                        let c = (i2 * f.n2 as isize + j2) as usize;
                        let want = dense[r * n + c];
                        let got = entry(&f, r, di, dj);
                        assert!((got - want).abs() <= 1e-9 * (1.0 + want.abs()), "{r} {c}");
                    }
                }
            }
            // Product: DIA (with and without a mask) against the dense matrix.
            let x: Vec<f64> = (0..n).map(|i| hash(9000 + i as u64) - 0.3).collect();
            let mask: Vec<bool> = (0..n).map(|i| hash(7000 + i as u64) < 0.6).collect();
            for m in [None, Some(&mask[..])] {
                let mut padded = std::mem::take(&mut f.work.padded);
                let mut y = vec![0.0; n];
                f.apply(&mut 0, &mut padded, &x, m, &mut y);
                f.work.padded = padded;
                for r in 0..n {
                    let want: f64 = (0..n)
                        .filter(|&c| m.is_none_or(|m| m[c]))
                        .map(|c| dense[r * n + c] * x[c])
                        .sum();
                    assert!((y[r] - want).abs() <= 1e-9 * (1.0 + want.abs()), "{r}");
                }
            }
        }
    }
}
