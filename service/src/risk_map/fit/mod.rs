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
//! tensor products (10 x 10 for cubic) before touching the planes (see
//! `normal_matrix/assembly.rs`).
//! The products `H x` are vectorised along y (AVX2 + FMA when available).
//!
//! Methods: projected Newton (Bertsekas 1982: Newton step on the free variables by
//! preconditioned CG, scaled gradient on the estimated active set, Armijo search along
//! the projection arc), accelerated projected gradient (FISTA with gradient restart) and
//! the paper's projected fixed-point iteration, eq. (11), with step
//! `gamma = step_factor / L`, `L` the Gershgorin bound of `H`. The default CG
//! preconditioner ([`FitPreconditioner::Kronecker`]) is exact along y (banded Cholesky
//! of the x-line blocks on the free set) and models the coupling along x by the
//! normalised x-coupling of H per y index (banded Cholesky along x): exact when H is a
//! Kronecker product, about 2x fewer CG iterations than the x-line blocks alone.
//!
//! **KKT residual** (the stopping test): the projected gradient `pg_i = g_i` if
//! `c_i > 0`, `min(g_i, 0)` if `c_i = 0` (`g = H c - A^T z`), in the max norm, divided
//! by `max(||A^T z||_inf, lambda)`: the gradient of the data term at `c = 0`, so the
//! residual is relative and independent of the number of points and the risk scale.
//!
//! Layout: `settings` (what to solve), `normal_matrix` (H, its products and the
//! assembly), one file per method (`fixed_point`, `fista`, `projected_newton` with
//! `line_search`, `pcg` and `precond`), `work` (the solvers' work vectors, owned by the
//! fitter and lent to each solve) and `simd` (the one AVX2 / portable dispatch).

use std::cell::Cell;
use std::time::{Duration, Instant};

use glam::DVec2;
use riskplan_types::formats::RiskMapFile;
use riskplan_types::scenario::Area;
use serde::{Deserialize, Serialize};

use super::basis::KnotVector;
use super::map::RiskMap;
use crate::error::{Error, Result};
use crate::sys::YieldTo;

mod fista;
mod fixed_point;
mod line_search;
mod normal_matrix;
mod pcg;
mod precond;
mod problem;
mod projected_newton;
mod settings;
mod simd;
mod vector;
mod work;

#[cfg(test)]
mod tests;

use normal_matrix::NormalMatrix;
use normal_matrix::assembly;
use normal_matrix::assembly::Assembly;
use problem::{Limits, Problem};
pub use settings::{
    DEFAULT_KKT_TOLERANCE, DEFAULT_KNOT_SPACING, DEFAULT_LAMBDA, DEFAULT_MAX_ITERATIONS,
    DEFAULT_MAX_TIME, DEFAULT_ORDER, FitMethod, FitPreconditioner, FitSettings, FitSettingsBuilder,
    RECOMMENDED_INFLATE_PER_EGO_WIDTH,
};
use vector::{objective, projected_gradient_norm};
use work::Work;

/// Most coefficients a fitter accepts (its stencil then takes about 1.6 GB for cubic).
pub const MAX_COEFFICIENTS: usize = 4_000_000;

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
    /// How the fit ended.
    pub status: FitStatus,
    /// The method that solved it.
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
    /// Coefficients of the map (`n1 * n2`).
    #[serde(default)]
    pub coefficients: usize,
    /// Coefficients with fewer than [`SPARSE_SUPPORT_POINTS`] points in their support
    /// (`k1 x k2` knot cells): the cloud is too sparse for the knots there, and the map
    /// follows the regularisation (towards zero risk), not the data.
    #[serde(default)]
    pub sparse_coefficients: usize,
}

/// See [`FitResult::sparse_coefficients`].
pub const SPARSE_SUPPORT_POINTS: usize = assembly::SPARSE_SUPPORT_POINTS as usize;

/// A caller-owned fitter for one knot layout: owns the banded normal matrix, the
/// right-hand side and all solver work vectors, allocated once, reused for every refit
/// (no allocation in [`RiskMapFitter::fit`] once the point buffers have grown to the
/// largest cloud seen).
#[derive(Debug, Clone)]
pub struct RiskMapFitter {
    knots_x: KnotVector,
    knots_y: KnotVector,
    settings: FitSettings,
    /// H = A^T A + lambda I.
    h: NormalMatrix,
    /// A^T z.
    rhs: Vec<f64>,
    /// z^T z.
    zz: f64,
    points_used: usize,
    points_skipped: usize,
    /// See [`FitResult::sparse_coefficients`].
    sparse: usize,
    assembly_time: f64,
    /// The assembly's basis polynomials and buffers.
    assembly: Assembly,
    /// The solvers' work vectors, lent to each solve.
    work: Work,
    /// Where the solve steps aside for a more urgent thread ([`Self::set_yield`]).
    yield_to: Option<YieldTo>,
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
        let (n1, n2) = (knots_x.num_basis(), knots_y.num_basis());
        let n = n1 * n2;
        if n > MAX_COEFFICIENTS {
            return Err(Error::InvalidInput(format!(
                "{n1} x {n2} coefficients is too many"
            )));
        }
        let h = NormalMatrix::new(&knots_x, &knots_y);
        let assembly = Assembly::new([&knots_x, &knots_y]);
        let work = Work::new(&h);
        Ok(Self {
            knots_x,
            knots_y,
            settings,
            h,
            rhs: vec![0.0; n],
            zz: 0.0,
            points_used: 0,
            points_skipped: 0,
            sparse: 0,
            assembly_time: 0.0,
            assembly,
            work,
            yield_to: None,
        })
    }

    /// The solve waits at `yield_to`'s gate at the start of each iteration while it is
    /// closed (the daemon's planning cycle), until `yield_to.until` at the latest; the
    /// time waited does not count against `max_time`. `None`: it never waits.
    pub fn set_yield(&mut self, yield_to: Option<YieldTo>) {
        self.yield_to = yield_to;
    }

    /// Number of coefficients `n1 * n2`.
    pub fn num_coefficients(&self) -> usize {
        self.h.n1 * self.h.n2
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
        self.assemble_fused(points, false)
    }

    /// [`Self::assemble`]; if `fused`, also `H c` and H in f32 for the solve's start
    /// with c in `work.padded` (see [`Work::hc_fused`]).
    fn assemble_fused(
        &mut self,
        points: impl IntoIterator<Item = (DVec2, f64)>,
        fused: bool,
    ) -> usize {
        let start = Instant::now();
        let knots = [&self.knots_x, &self.knots_y];
        let lambda = self.settings.lambda;
        self.work.hc_fused = fused;
        let work = fused.then_some(&mut self.work);
        let done = self
            .assembly
            .run(knots, lambda, points, &mut self.h, &mut self.rhs, work);
        self.zz = done.zz;
        self.points_used = done.used;
        self.points_skipped = done.skipped;
        self.sparse = done.sparse;
        self.assembly_time = start.elapsed().as_secs_f64();
        done.used
    }

    /// Assemble from `points` and solve; `coeffs` (length `n1 * n2`, x index major) is
    /// the warm start in and the solution out.
    ///
    /// A warm start of the default solve (projected Newton, f32 CG products) has its
    /// first product `H c` and the f32 copy of H computed by the assembly, each x-line
    /// of H as soon as it is summed (still in cache), instead of one more pass over
    /// the 4 MB of H at the solve's start: the same sums, so the same result; the time
    /// moves from `solve_time` to `assembly_time`.
    pub fn fit(
        &mut self,
        points: impl IntoIterator<Item = (DVec2, f64)>,
        coeffs: &mut [f64],
    ) -> FitResult {
        let fused = coeffs.len() == self.num_coefficients()
            && self.settings.method == FitMethod::ProjectedNewton
            && self.problem_single_precision()
            && {
                // The solve's projection, done first (it leaves these c unchanged).
                project(coeffs);
                coeffs.iter().any(|&c| c != 0.0)
            };
        if fused {
            self.work.allocate_single(&self.h);
            self.h.pad(&mut self.work.padded, coeffs);
        }
        self.assemble_fused(points, fused);
        self.solve(coeffs)
    }

    /// Whether a solve's CG products are f32 (see [`Problem::single_precision`]).
    fn problem_single_precision(&self) -> bool {
        Problem {
            h: &self.h,
            rhs: &self.rhs,
            zz: self.zz,
            settings: &self.settings,
        }
        .single_precision()
    }

    /// Solve with the last assembled data; `coeffs` is the warm start in and the
    /// solution out (projected onto c >= 0 first; non-finite entries become 0).
    pub fn solve(&mut self, coeffs: &mut [f64]) -> FitResult {
        let start = Instant::now();
        // The fused product is for the coefficients `fit` passed, this solve only.
        let fused = std::mem::take(&mut self.work.hc_fused);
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
            coefficients: self.num_coefficients(),
            sparse_coefficients: self.sparse,
        };
        if coeffs.len() != self.num_coefficients() {
            result.objective = 0.0;
            result.kkt_residual = 0.0;
            return result;
        }
        project(coeffs);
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
            yield_to: self.yield_to.as_ref(),
            paused: Cell::new(Duration::ZERO),
        };
        let p = Problem {
            h: &self.h,
            rhs: &self.rhs,
            zz: self.zz,
            settings: &self.settings,
        };
        let w = &mut self.work;
        w.products = 0;
        w.hc_fused = fused;
        let out = match self.settings.method {
            FitMethod::ProjectedNewton => p.projected_newton(w, coeffs, &limit),
            FitMethod::AcceleratedGradient => p.accelerated_gradient(w, coeffs, &limit),
            FitMethod::FixedPoint => p.fixed_point(w, coeffs, &limit),
        };
        w.hc_fused = false;
        // J and the KKT residual as the method found them at the returned c, else from
        // `w.hc = H c` if it ended with that, else by one more product.
        let (f, kkt) = if out.objective.is_finite() && out.kkt_residual.is_finite() {
            (out.objective, out.kkt_residual)
        } else if out.hc_current {
            let hc = &w.hc;
            (
                objective(coeffs, hc, &self.rhs, self.zz),
                projected_gradient_norm(coeffs, hc, &self.rhs) / p.kkt_scale(),
            )
        } else {
            p.objective_and_kkt(w, coeffs)
        };
        let status = out.status;
        result.status = if self.points_used == 0 && status == FitStatus::Converged {
            FitStatus::NoData
        } else {
            status
        };
        result.iterations = out.iterations;
        result.cg_iterations = out.cg_iterations;
        result.products = w.products;
        result.objective = f;
        result.kkt_residual = kkt;
        result.solve_time = start.elapsed().as_secs_f64();
        result
    }

    /// The assembled problem.
    #[cfg(test)]
    fn problem(&self) -> Problem<'_> {
        Problem {
            h: &self.h,
            rhs: &self.rhs,
            zz: self.zz,
            settings: &self.settings,
        }
    }

    /// J(c) and the relative KKT residual with the assembled data.
    #[cfg(test)]
    fn objective_and_kkt(&mut self, c: &[f64]) -> (f64, f64) {
        let p = Problem {
            h: &self.h,
            rhs: &self.rhs,
            zz: self.zz,
            settings: &self.settings,
        };
        p.objective_and_kkt(&mut self.work, c)
    }
}

/// The solve's start on `c >= 0`: negative entries become 0, non-finite ones too.
fn project(coeffs: &mut [f64]) {
    for c in coeffs.iter_mut() {
        *c = if c.is_finite() { c.max(0.0) } else { 0.0 };
    }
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

impl RiskMap {
    /// The `risk-map/1` file of this map: `lambda` of the fit and, if given, the fit's
    /// result in `fit`; `area` is the knot domain.
    pub fn to_file(&self, lambda: f64, fit: Option<&FitResult>) -> RiskMapFile {
        let fit = fit
            .and_then(|r| serde_json::to_value(r).ok())
            .unwrap_or(serde_json::Value::Null);
        self.to_file_with(lambda, fit)
    }
}
