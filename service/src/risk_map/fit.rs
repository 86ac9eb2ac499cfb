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

// Index loops mirror the paper's formulas; `!(a > b)` deliberately treats NaN as invalid.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use std::time::{Duration, Instant};

use glam::DVec2;
use riskplan_types::scenario::Area;
use serde::{Deserialize, Serialize};

use super::basis::{KnotVector, MAX_ORDER};
use super::map::RiskMap;
use crate::error::{Error, Result};

/// Calls the const-generic method `$this.$f::<B>(args)` with `B = $b` (a preconditioner
/// bandwidth `k2 - 1`, at most `MAX_ORDER - 1`), so that its row loops are unrolled.
macro_rules! by_bandwidth {
    ($b:expr, $this:ident . $f:ident ( $($arg:expr),* )) => {
        match $b {
            0 => $this.$f::<0>($($arg),*),
            1 => $this.$f::<1>($($arg),*),
            2 => $this.$f::<2>($($arg),*),
            3 => $this.$f::<3>($($arg),*),
            4 => $this.$f::<4>($($arg),*),
            5 => $this.$f::<5>($($arg),*),
            6 => $this.$f::<6>($($arg),*),
            _ => $this.$f::<{ MAX_ORDER - 1 }>($($arg),*),
        }
    };
}

/// Runs `$body` for every entry `i < $n` in chunks of eight lanes: the inputs
/// `$a = slice` are copied into `[f64; 8]` arrays named `$a`, the in-out arrays
/// `$o = slice` likewise and stored back after the body; `$l` is the lane and `$v`
/// whether it is a real entry (false in the zero-padded tail). All loads come before
/// all stores of a chunk, so the compiler vectorises the body (no aliasing to prove).
macro_rules! lanes8 {
    ($n:expr, [$($a:ident = $as:expr),*], [$($o:ident = $os:expr),*], |$l:ident, $v:ident| $body:block) => {{
        let n: usize = $n;
        let full = n - n % 8;
        let mut i0 = 0;
        while i0 < full {
            $(let $a: [f64; 8] = $as[i0..i0 + 8].try_into().expect("eight");)*
            $(let mut $o: [f64; 8] = $os[i0..i0 + 8].try_into().expect("eight");)*
            for $l in 0..8 {
                let $v = true;
                $body
            }
            $($os[i0..i0 + 8].copy_from_slice(&$o);)*
            i0 += 8;
        }
        if full < n {
            let len = n - full;
            $(let mut $a = [0.0_f64; 8]; $a[..len].copy_from_slice(&$as[full..n]);)*
            $(let mut $o = [0.0_f64; 8]; $o[..len].copy_from_slice(&$os[full..n]);)*
            for $l in 0..8 {
                let $v = $l < len;
                $body
            }
            $($os[full..n].copy_from_slice(&$o[..len]);)*
        }
    }};
}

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
    /// is the exact inverse; in general it is symmetric positive definite on F. It
    /// halves the CG iterations of [`Self::LineBlock`] (paper case 1: 17 vs 33 cold,
    /// 8 vs 26 warm, 1 m knots) for about one fifth of a product per iteration more.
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
    /// f32 products in the projected Newton CG (see
    /// [`FitSettings::single_precision_cg`]).
    pub fn single_precision_cg(mut self, on: bool) -> Self {
        self.0.single_precision_cg = on;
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
    inv_diag: Vec<f64>,
    /// Banded Cholesky factors of the x-line blocks, [`LINES`] lines interleaved:
    /// `band[((g n2 + j) k2 + t) LINES + l]` is entry `t` of row `j` of line
    /// `g LINES + l`, the entries of a row being `[1 / L_rr, L_{r,r-1}, ..,
    /// L_{r,r-k2+1}]`.
    band: Vec<f64>,
    /// The entries of H that [`RiskMapFitter::factor_lines`] factors, in the layout
    /// of `band` (gathered once per solve).
    hl: Vec<f64>,
    /// Scratch of the line solves (`n2 x LINES`), then two buffers of `LINES` lines
    /// (the last, partial group of lines, padded with zero lines).
    lanes: Vec<f64>,
    /// Banded Cholesky factors along x of the Kronecker preconditioner, per y index
    /// restricted to the free set: `band_x[(i k1 + t) n2 + j]` = entry `t` of row `i`
    /// of column `j` (`[1 / L_ii, L_{i,i-1}, ..]`).
    band_x: Vec<f64>,
    /// H rounded to f32 for the CG's products (see
    /// [`FitSettings::single_precision_cg`]), by x-line and block of eight y indices:
    /// entry `e` of rows `(i, 8 jb .. 8 jb + 8)` at `h32[((i nb + jb) ss + e) 8 ..]`,
    /// `nb = ceil(n2 / 8)`, zero past `n2` (empty until first used).
    h32: Vec<f32>,
    /// Padded f32 vector of the f32 products, rows of `8 nb + 2 (k2 - 1)` numbers.
    padded32: Vec<f32>,
    /// Free set as 1.0 / 0.0.
    mask: Vec<f64>,
    /// The free set that `band` and `band_x` are the factors of.
    fmask: Vec<f64>,
    /// First y index to refactor per group of lines (see [`RiskMapFitter::refactor`]).
    line_from: Vec<usize>,
    /// Columns to refactor per x index (see [`RiskMapFitter::refactor`]).
    col_range: Vec<(usize, usize)>,
    /// `1 / sqrt(H_ii)` (0 where H_ii = 0).
    isd: Vec<f64>,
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
    /// Entries `(index, trial - (c + alpha d_F))` of a line-search trial point that
    /// differ from the Newton point (see [`RiskMapFitter::sparse_trial_product`]).
    delta: Vec<(u32, f64)>,
    /// `(J(c), relative KKT residual)` at the c that projected Newton returned (its
    /// last objective and gradient pass), so that [`RiskMapFitter::solve`] need not
    /// recompute them; `None` after any other method.
    last: Option<(f64, f64)>,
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
                inv_diag: v(),
                band: vec![0.0; n1.div_ceil(LINES) * LINES * n2 * k2],
                hl: vec![0.0; n1.div_ceil(LINES) * LINES * n2 * k2],
                lanes: vec![0.0; 3 * n2 * LINES],
                band_x: vec![0.0; n * k1],
                mask: v(),
                fmask: v(),
                line_from: vec![0; n1.div_ceil(LINES)],
                col_range: vec![(0, n2); n1],
                isd: v(),
                delta: Vec::with_capacity((n as f64 * SPARSE_TRIAL_FRACTION) as usize + 1),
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
        self.work.last = None;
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
        let last = self
            .work
            .last
            .filter(|(f, k)| f.is_finite() && k.is_finite());
        let (f, kkt) = if let Some(fk) = last {
            fk
        } else if hc_valid {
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
        match mask {
            None => self.pad(padded, x),
            Some(m) => {
                let (k1, k2) = (self.knots_x.order(), self.knots_y.order());
                let n2 = self.n2;
                let p2 = n2 + 2 * (k2 - 1);
                for i in 0..self.n1 {
                    let at = (i + k1 - 1) * p2 + k2 - 1;
                    let dst = &mut padded[at..at + n2];
                    let src = &x[i * n2..(i + 1) * n2];
                    for ((d, &s), &f) in dst.iter_mut().zip(src).zip(&m[i * n2..(i + 1) * n2]) {
                        *d = if f { s } else { 0.0 };
                    }
                }
            }
        }
        self.product_padded::<false>(count, padded, y);
    }

    /// Line `i` of the padded vector (the interior, `n2` numbers).
    #[inline(always)]
    fn padded_line<'a>(&self, padded: &'a mut [f64], i: usize) -> &'a mut [f64] {
        let (k1, k2) = (self.knots_x.order(), self.knots_y.order());
        let p2 = self.n2 + 2 * (k2 - 1);
        let at = (i + k1 - 1) * p2 + k2 - 1;
        &mut padded[at..at + self.n2]
    }

    /// Copy `x` into the interior of the padded vector (its border stays 0), in
    /// chunks of eight numbers copied inline (a line's last chunk overlapping the one
    /// before) rather than one `memcpy` call per line: every product of the CG and of
    /// the fixed point pads its vector first.
    #[inline(always)]
    fn pad(&self, padded: &mut [f64], x: &[f64]) {
        let n2 = self.n2;
        if n2 < 8 {
            for i in 0..self.n1 {
                self.padded_line(padded, i)
                    .copy_from_slice(&x[i * n2..(i + 1) * n2]);
            }
            return;
        }
        for i in 0..self.n1 {
            let line = self.padded_line(padded, i);
            let src = &x[i * n2..(i + 1) * n2];
            let mut j = 0;
            while j + 8 <= n2 {
                line[j..j + 8].copy_from_slice(&src[j..j + 8]);
                j += 8;
            }
            if j < n2 {
                line[n2 - 8..].copy_from_slice(&src[n2 - 8..]);
            }
        }
    }

    /// `y = H x` with `x` already in `padded`; returns `x . y` if `DOT` (else 0).
    #[inline(always)]
    fn product_padded<const DOT: bool>(
        &self,
        count: &mut usize,
        padded: &[f64],
        y: &mut [f64],
    ) -> f64 {
        *count += 1;
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: `simd` is true only if the CPU reported avx2 and fma.
            return unsafe { self.product_avx2::<DOT>(padded, y) };
        }
        self.product::<false, DOT>(padded, y)
    }

    /// [`Self::product`] compiled for AVX2 + FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn product_avx2<const DOT: bool>(&self, padded: &[f64], y: &mut [f64]) -> f64 {
        self.product::<true, DOT>(padded, y)
    }

    /// `x . y` of line `i` (x from `padded`), if `DOT`.
    #[inline(always)]
    fn line_dot<const DOT: bool>(&self, padded: &[f64], yl: &[f64], i: usize) -> f64 {
        if !DOT {
            return 0.0;
        }
        let (k1, k2) = (self.knots_x.order(), self.knots_y.order());
        let p2 = self.n2 + 2 * (k2 - 1);
        let at = (i + k1 - 1) * p2 + k2 - 1;
        dot(&padded[at..at + self.n2], yl)
    }

    /// [`Self::product`] for a stencil width `SW` known at compile time: the `SW`
    /// entries of one stencil row `a` are summed in a register per j (y is loaded and
    /// stored once per `a` instead of once per entry).
    #[inline(always)]
    fn product_fused<const SW: usize, const FMA: bool, const DOT: bool>(
        &self,
        padded: &[f64],
        y: &mut [f64],
    ) -> f64 {
        let k1 = self.knots_x.order();
        let (n1, n2, ss) = (self.n1, self.n2, self.ss);
        let p2 = n2 + SW - 1;
        let mut xy = 0.0;
        for i in 0..n1 {
            let yl = &mut y[i * n2..(i + 1) * n2];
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
                let first = a == 0;
                for j in 0..n2 {
                    let mut acc = if first { 0.0 } else { yl[j] };
                    for b in 0..SW {
                        acc = madd::<FMA>(h[b][j], x[b][j], acc);
                    }
                    yl[j] = acc;
                }
            }
            xy += self.line_dot::<DOT>(padded, yl, i);
        }
        xy
    }

    /// `y = H x` from the padded `x` with H in diagonal (DIA) layout: for each x-line
    /// `i` and stencil entry `(a, b)`, `y[i, ..] += H_ab[i, ..] * x[i + a, b ..]`, all
    /// contiguous in j (vectorised over j, any orders).
    #[inline(always)]
    fn product<const FMA: bool, const DOT: bool>(&self, padded: &[f64], y: &mut [f64]) -> f64 {
        match self.sw {
            7 => return self.product_fused::<7, FMA, DOT>(padded, y),
            5 => return self.product_fused::<5, FMA, DOT>(padded, y),
            _ => {}
        }
        let (k1, k2) = (self.knots_x.order(), self.knots_y.order());
        let (n1, n2, ss) = (self.n1, self.n2, self.ss);
        let p2 = n2 + 2 * (k2 - 1);
        let (sw, rows) = (self.sw, 2 * k1 - 1);
        let mut xy = 0.0;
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
            xy += self.line_dot::<DOT>(padded, yl, i);
        }
        xy
    }

    /// Diagonal of H.
    #[cfg(test)]
    fn diag(&self, row: usize) -> f64 {
        let centre = (self.knots_x.order() - 1) * self.sw + (self.knots_y.order() - 1);
        self.dia[self.dia_index(centre, row / self.n2, row % self.n2)]
    }

    /// Gershgorin bound of the largest eigenvalue of H (largest absolute row sum).
    fn gershgorin(&self) -> f64 {
        const B: usize = 64;
        let n2 = self.n2;
        let mut best = 0.0_f64;
        for line in self.dia.chunks_exact(self.ss * n2) {
            for j0 in (0..n2).step_by(B) {
                let len = B.min(n2 - j0);
                let mut acc = [0.0_f64; B];
                for plane in line.chunks_exact(n2) {
                    for (a, v) in acc.iter_mut().zip(&plane[j0..j0 + len]) {
                        *a += v.abs();
                    }
                }
                best = acc.iter().fold(best, |m, &v| m.max(v));
            }
        }
        best
    }

    /// Scale of the KKT residual.
    #[inline(always)]
    fn kkt_scale(&self) -> f64 {
        let mut m = [0.0_f64; 8];
        lanes8!(self.rhs.len(), [b = self.rhs], [], |l, _v| {
            m[l] = max_of(m[l], b[l].abs());
        });
        let b = m.iter().fold(0.0_f64, |a, &x| max_of(a, x));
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
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: `simd` is true only if the CPU reported avx2 and fma.
            return unsafe { self.fixed_point_avx2(c, lim) };
        }
        self.fixed_point_body(c, lim)
    }

    /// [`Self::fixed_point`] compiled for AVX2 + FMA (its vector loops, as the default
    /// method's).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn fixed_point_avx2(
        &mut self,
        c: &mut [f64],
        lim: &Limits,
    ) -> (FitStatus, usize, usize) {
        self.fixed_point_body(c, lim)
    }

    #[inline(always)]
    fn fixed_point_body(&mut self, c: &mut [f64], lim: &Limits) -> (FitStatus, usize, usize) {
        let gamma = self.settings.step_factor / self.gershgorin();
        let scale = self.kkt_scale();
        let mut w = std::mem::take(&mut self.work);
        let status;
        let mut it: usize = 0;
        self.pad(&mut w.padded, c);
        loop {
            self.product_padded::<false>(&mut w.products, &w.padded, &mut w.hc);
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
            // The update, written into the padded vector of the next product as well.
            let n2 = self.n2;
            for i in 0..self.n1 {
                let line = self.padded_line(&mut w.padded, i);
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
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: `simd` is true only if the CPU reported avx2 and fma.
            return unsafe { self.projected_newton_avx2(c, lim) };
        }
        self.projected_newton_body(c, lim)
    }

    /// [`Self::projected_newton`] compiled for AVX2 + FMA (its vector loops).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn projected_newton_avx2(
        &mut self,
        c: &mut [f64],
        lim: &Limits,
    ) -> (FitStatus, usize, usize) {
        self.projected_newton_body(c, lim)
    }

    #[inline(always)]
    fn projected_newton_body(&mut self, c: &mut [f64], lim: &Limits) -> (FitStatus, usize, usize) {
        let n = c.len();
        let scale = self.kkt_scale();
        let pre = self.settings.preconditioner;
        let single = self.single_precision();
        let mut w = std::mem::take(&mut self.work);
        self.inverse_diagonal(&mut w.inv_diag, &mut w.isd);
        if pre != FitPreconditioner::Jacobi {
            self.gather_lines(&mut w.hl);
        }
        let status;
        let (mut it, mut cg_total) = (0, 0);
        // The last step kept the zero pattern of c and was a full unprojected Newton step:
        // the active set is settled, so solve the free system to the tolerance at once.
        let mut settled = false;
        // The preconditioner's factors are those of the free set in `w.mask`.
        let mut factored = false;
        // `w.band` and `w.band_x` hold the factors of the free set `w.fmask`.
        let mut have_factors = false;
        let cold = c.iter().all(|&v| v == 0.0);
        if cold && self.settings.lumped_start {
            self.lumped_guess(c);
        }
        if single {
            // H c, and H rounded to f32 for the CG, in one pass over H.
            self.product_rounding(&mut w, c);
        } else {
            self.apply(&mut w.products, &mut w.padded, c, None, &mut w.hc);
        }
        // `w.hc` is H c by an f64 product (not summed from the CG's f32 products).
        let mut hc_exact = true;
        let mut f = objective(c, &w.hc, &self.rhs, self.zz);
        if cold && !(f < 0.5 * self.zz) {
            // The guess did not lower J(0) = z^T z / 2: start from 0 after all.
            c.fill(0.0);
            w.hc.fill(0.0);
            f = 0.5 * self.zz;
        }
        loop {
            let (pg, eps, cmax) = gradient_pass(c, &w.hc, &self.rhs, &mut w.grad);

            let kkt = pg / scale;
            w.last = Some((f, kkt));
            if !kkt.is_finite() || !f.is_finite() {
                status = FitStatus::NumericalError;
                break;
            }
            if kkt <= lim.tol && !hc_exact {
                // H c was summed from f32 products: confirm with an f64 one.
                self.apply(&mut w.products, &mut w.padded, c, None, &mut w.hc);
                f = objective(c, &w.hc, &self.rhs, self.zz);
                hc_exact = true;
                continue;
            }
            if kkt <= lim.tol {
                status = FitStatus::Converged;
                break;
            }
            if let Some(s) = lim.stop(it) {
                status = s;
                break;
            }
            // epsilon-active set: c_i <= eps and g_i > 0; the free set F is the rest
            // (where H_ii > 0), as a 0/1 mask.
            let eps = eps.min(1e-3 * (1.0 + cmax));
            // Round-off level of the coefficients (see [`ROUND_OFF`]).
            let tiny = ROUND_OFF * cmax;
            // The CG's start residual r = -g_F as well.
            let (nfree, ndiff, r0) =
                free_set_pass(c, &w.grad, &w.inv_diag, eps, &mut w.mask, &mut w.r);
            let changed = !factored || ndiff > 0;
            // Newton direction on the free set: H_FF d_F = -g_F (inexact, forcing eta).
            let eta = if settled { 0.0 } else { forcing(kkt) };
            // No need to solve beyond the KKT tolerance: the free gradient after a
            // full step is the CG residual, so stop once it is a fraction of it.
            let floor = PCG_TOLERANCE_FRACTION * lim.tol * scale;
            let cg = if nfree > 0 {
                // The factors depend on the free set only: refactor when it changed.
                factored = true;
                if changed && pre != FitPreconditioner::Jacobi {
                    // Partial once factors of an earlier free set exist.
                    self.refactor(&mut w, have_factors);
                    have_factors = true;
                }
                self.pcg(&mut w, r0, eta, floor)
            } else {
                factored = false;
                w.dir.fill(0.0);
                w.hd.fill(0.0);
                0
            };
            cg_total += cg;
            // Armijo search along the projection arc (the first trial point also
            // completes the direction: a scaled gradient step on the active set).
            let mut alpha = 1.0;
            let mut accepted = false;
            let mut unprojected = false;
            // The accepted trial's H trial came from an f64 product.
            let mut by_product = false;
            for k in 0..40 {
                // The first trial point also sums J(trial) as if H trial = H c + H d_F
                // (valid if it is exact).
                let (decrease, exact, f_sum) = if k == 0 {
                    first_trial_point(
                        c,
                        &mut w.dir,
                        &w.grad,
                        &w.mask,
                        &w.inv_diag,
                        tiny,
                        &mut w.trial,
                        [&w.hc, &w.hd, &self.rhs],
                        &mut w.htrial,
                    )
                } else {
                    let (d, e) =
                        trial_point(c, &w.dir, &w.grad, &w.mask, alpha, tiny, &mut w.trial);
                    (d, e, f64::NAN)
                };
                // The trial point is c + d exactly (no bound hit on the free set, the
                // active entries stay at 0): then H trial = H c + H d_F, with H d_F
                // summed by the CG, and no product is needed.
                let f_trial = if exact && k == 0 {
                    f_sum + 0.5 * self.zz
                } else if exact {
                    objective_of_sum(&w.trial, &w.hc, &w.hd, &self.rhs, self.zz, &mut w.htrial)
                } else if self.sparse_trial_product(&mut w, c, alpha, tiny) {
                    objective(&w.trial, &w.htrial, &self.rhs, self.zz)
                } else {
                    self.apply(
                        &mut w.products,
                        &mut w.padded,
                        &w.trial,
                        None,
                        &mut w.htrial,
                    );
                    by_product = true;
                    objective(&w.trial, &w.htrial, &self.rhs, self.zz)
                };
                unprojected = exact;
                if f_trial <= f + 1e-4 * decrease && decrease <= 0.0 {
                    accepted = true;
                    f = f_trial;
                    break;
                }
                alpha *= 0.5;
            }
            if !accepted {
                // Fall back to a projected gradient step 1/L (always a descent).
                let gamma = 1.0 / self.gershgorin();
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
                by_product = true;
            }
            // H trial is exact if it is an f64 product or summed from f64 CG products.
            hc_exact = by_product || (hc_exact && !single);
            let same_pattern = accept_trial(c, &w.trial);
            settled = accepted && unprojected && same_pattern;
            std::mem::swap(&mut w.hc, &mut w.htrial);
            it += 1;
        }
        self.work = w;
        (status, it, cg_total)
    }

    /// `H trial` without a product when the trial point `P(c + alpha d)` differs from
    /// `c + alpha d_F` (d_F = d on the free set) in few entries (the projected ones
    /// and the moved active ones): `H trial = H c + alpha H d_F + H delta`, with
    /// `H d_F` summed by the CG and `H delta` added column by column (H is stored
    /// exactly symmetric, so column q is row q's stencil). Writes `w.htrial`; returns
    /// false (nothing written) if more than [`SPARSE_TRIAL_FRACTION`] of the entries
    /// differ, where a product is cheaper.
    #[inline(always)]
    fn sparse_trial_product(&self, w: &mut Work, c: &[f64], alpha: f64, tiny: f64) -> bool {
        let n = c.len();
        let limit = (n as f64 * SPARSE_TRIAL_FRACTION) as usize;
        w.delta.clear();
        // Eight entries at a time: `H c + alpha H d_F` and the deviations, then the
        // (rare) deviating entries one by one.
        let (mask, dir, trial) = (&w.mask[..n], &w.dir[..n], &w.trial[..n]);
        let (hc, hd, ht) = (&w.hc[..n], &w.hd[..n], &mut w.htrial[..n]);
        for i0 in (0..n).step_by(8) {
            let len = 8.min(n - i0);
            let mut dev = [0.0; 8];
            if len == 8 {
                let (m, di, t, cv) = (
                    arr(&mask[i0..]),
                    arr(&dir[i0..]),
                    arr(&trial[i0..]),
                    arr(&c[i0..]),
                );
                let (h, hdv) = (arr(&hc[i0..]), arr(&hd[i0..]));
                let mut o = [0.0; 8];
                for l in 0..8 {
                    let base = if m[l] > 0.0 {
                        cv[l] + alpha * di[l]
                    } else {
                        cv[l]
                    };
                    dev[l] = t[l] - base;
                    o[l] = h[l] + alpha * hdv[l];
                }
                ht[i0..i0 + 8].copy_from_slice(&o);
            } else {
                for l in 0..len {
                    let i = i0 + l;
                    let base = if mask[i] > 0.0 {
                        c[i] + alpha * dir[i]
                    } else {
                        c[i]
                    };
                    dev[l] = trial[i] - base;
                    ht[i] = hc[i] + alpha * hd[i];
                }
            }
            if dev.iter().any(|v| v.abs() > tiny) {
                for (l, &d) in dev.iter().enumerate() {
                    if d.abs() > tiny {
                        if w.delta.len() >= limit {
                            return false;
                        }
                        w.delta.push(((i0 + l) as u32, d));
                    }
                }
            }
        }

        let (k1, k2) = (self.knots_x.order(), self.knots_y.order());
        let (n1, n2, sw) = (self.n1, self.n2, self.sw);
        for &(q, d) in &w.delta {
            let (iq, jq) = (q as usize / n2, q as usize % n2);
            let a0 = (k1 - 1).saturating_sub(iq);
            let a1 = (2 * k1 - 1).min(n1 + k1 - 1 - iq);
            let b0 = (k2 - 1).saturating_sub(jq);
            let b1 = sw.min(n2 + k2 - 1 - jq);
            for a in a0..a1 {
                // Row (iq + a - (k1 - 1), jq + b - (k2 - 1)), the stencil's first column
                // at `row` (b >= b0 keeps every index in range).
                let row = (iq + a + 1 - k1) * n2 + jq + b0 + 1 - k2;
                for b in b0..b1 {
                    let h = self.dia[self.dia_index(a * sw + b, iq, jq)];
                    w.htrial[row + b - b0] += h * d;
                }
            }
        }
        true
    }

    /// Whether this solve's CG products are f32 ([`FitSettings::single_precision_cg`],
    /// for stencils up to [`MAX_SINGLE_STENCIL`] wide in y; wider ones stay f64).
    fn single_precision(&self) -> bool {
        self.settings.single_precision_cg && self.sw <= MAX_SINGLE_STENCIL
    }

    /// The f32 work buffers ([`Work::h32`], [`Work::padded32`]) in their sizes,
    /// allocated on first use (the padded vector's border stays zero).
    fn allocate_single(&self, w: &mut Work) {
        let nb = self.n2.div_ceil(8);
        let len = self.n1 * nb * self.ss * 8;
        if w.h32.len() != len {
            w.h32 = vec![0.0; len];
        }
        let rows = self.n1 + 2 * (self.knots_x.order() - 1);
        let padded_len = rows * (8 * nb + self.sw - 1);
        if w.padded32.len() != padded_len {
            w.padded32 = vec![0.0; padded_len];
        }
    }

    /// `w.hc = H c` in f64 (as [`Self::apply`]) that also writes H rounded to f32 into
    /// `w.h32`, in one pass over H.
    #[inline(always)]
    fn product_rounding(&self, w: &mut Work, c: &[f64]) {
        self.allocate_single(w);
        self.pad(&mut w.padded, c);
        w.products += 1;
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: `simd` is true only if the CPU reported avx2 and fma.
            unsafe {
                match self.sw {
                    1 => self.product_rounding_avx2::<1>(&w.padded, &mut w.hc, &mut w.h32),
                    3 => self.product_rounding_avx2::<3>(&w.padded, &mut w.hc, &mut w.h32),
                    5 => self.product_rounding_avx2::<5>(&w.padded, &mut w.hc, &mut w.h32),
                    7 => self.product_rounding_avx2::<7>(&w.padded, &mut w.hc, &mut w.h32),
                    _ => self.product_rounding_avx2::<9>(&w.padded, &mut w.hc, &mut w.h32),
                }
            }
            return;
        }
        self.product_rounding_blocks(&w.padded, &mut w.hc, &mut w.h32, 0);
    }

    /// [`Self::product_rounding`] by x-line and block of eight y indices, from block
    /// `first_block` of each line on (the blocks before are done by the caller).
    fn product_rounding_blocks(
        &self,
        padded: &[f64],
        y: &mut [f64],
        h32: &mut [f32],
        first_block: usize,
    ) {
        let (n1, n2, ss, sw) = (self.n1, self.n2, self.ss, self.sw);
        let nb = n2.div_ceil(8);
        let p2 = n2 + sw - 1;
        for i in 0..n1 {
            let planes = &self.dia[i * ss * n2..(i + 1) * ss * n2];
            let line32 = &mut h32[i * nb * ss * 8..(i + 1) * nb * ss * 8];
            let yl = &mut y[i * n2..(i + 1) * n2];
            for (jb, block) in line32
                .chunks_exact_mut(ss * 8)
                .enumerate()
                .skip(first_block)
            {
                let j0 = 8 * jb;
                let len = 8.min(n2 - j0);
                let mut acc = [0.0_f64; 8];
                for (a, out) in block.chunks_exact_mut(sw * 8).enumerate() {
                    let at = (i + a) * p2 + j0;
                    for b in 0..sw {
                        let from = (a * sw + b) * n2 + j0;
                        let h = &planes[from..from + len];
                        for l in 0..len {
                            acc[l] += h[l] * padded[at + b + l];
                            out[b * 8 + l] = h[l] as f32;
                        }
                    }
                }
                yl[j0..j0 + len].copy_from_slice(&acc[..len]);
            }
        }
    }

    /// [`Self::product_rounding`] with AVX2 + FMA for stencil width `SW` in y (at most
    /// [`MAX_SINGLE_STENCIL`]), in the order of [`Self::product_fused`] (H read plane
    /// row by plane row, so the same sums): each vector of four entries is also stored
    /// rounded into its place in the blocked layout; the last, partial block of eight
    /// of each line by [`Self::product_rounding_blocks`].
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn product_rounding_avx2<const SW: usize>(
        &self,
        padded: &[f64],
        y: &mut [f64],
        h32: &mut [f32],
    ) {
        use std::arch::x86_64::*;
        let (n1, n2, ss) = (self.n1, self.n2, self.ss);
        let rows = 2 * self.knots_x.order() - 1;
        let nb = n2.div_ceil(8);
        let p2 = n2 + SW - 1;
        let full = n2 / 8;
        // Every access below is within these lengths (see the SAFETY comment).
        assert!(
            SW == self.sw
                && self.dia.len() >= n1 * ss * n2
                && h32.len() >= n1 * nb * ss * 8
                && padded.len() >= (n1 + rows - 1) * p2
                && y.len() >= n1 * n2
        );
        let (dia, hp, xp, yp) = (
            self.dia.as_ptr(),
            h32.as_mut_ptr(),
            padded.as_ptr(),
            y.as_mut_ptr(),
        );
        for i in 0..n1 {
            // SAFETY: j + 4 <= 8 full <= n2; H entry e of row (i, j + l) at
            // (i ss + e) n2 + j + l < n1 ss n2; its f32 place
            // ((i nb + j / 8) ss + e) 8 + j % 8 + l < n1 nb ss 8; x at
            // (i + a) p2 + j + b + l < (i + a) p2 + n2 + SW - 1 <= (n1 + rows - 1) p2;
            // y at i n2 + j + l < n1 n2.
            unsafe {
                let yl = yp.add(i * n2);
                for a in 0..rows {
                    let x = xp.add((i + a) * p2);
                    for j in (0..8 * full).step_by(4) {
                        let mut acc = if a == 0 {
                            _mm256_setzero_pd()
                        } else {
                            _mm256_loadu_pd(yl.add(j))
                        };
                        let o = hp.add(((i * nb + j / 8) * ss + a * SW) * 8 + j % 8);
                        for b in 0..SW {
                            let h = _mm256_loadu_pd(dia.add((i * ss + a * SW + b) * n2 + j));
                            acc = _mm256_fmadd_pd(h, _mm256_loadu_pd(x.add(j + b)), acc);
                            _mm_storeu_ps(o.add(8 * b), _mm256_cvtpd_ps(h));
                        }
                        _mm256_storeu_pd(yl.add(j), acc);
                    }
                }
            }
        }
        if full < nb {
            self.product_rounding_blocks(padded, y, h32, full);
        }
    }

    /// `x` rounded to f32 into the interior of the f32 padded vector.
    #[inline(always)]
    fn pad32(&self, padded32: &mut [f32], x: &[f64]) {
        let (k1, k2, n2) = (self.knots_x.order(), self.knots_y.order(), self.n2);
        let p2 = 8 * n2.div_ceil(8) + self.sw - 1;
        for (i, src) in x.chunks_exact(n2).enumerate() {
            let at = (i + k1 - 1) * p2 + k2 - 1;
            for (d, &v) in padded32[at..at + n2].iter_mut().zip(src) {
                *d = v as f32;
            }
        }
    }

    /// `y = H x` in f32 (`w.h32`, x in `w.padded32`), widened to f64 into `y`.
    #[inline(always)]
    fn product32_padded(&self, count: &mut usize, h32: &[f32], x32: &[f32], y: &mut [f64]) {
        *count += 1;
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: `simd` is true only if the CPU reported avx2 and fma.
            return unsafe { self.product32_avx2(h32, x32, y) };
        }
        self.product32::<false>(h32, x32, y)
    }

    /// [`Self::product32`] compiled for AVX2 + FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn product32_avx2(&self, h32: &[f32], x32: &[f32], y: &mut [f64]) {
        self.product32::<true>(h32, x32, y)
    }

    #[inline(always)]
    fn product32<const FMA: bool>(&self, h32: &[f32], x32: &[f32], y: &mut [f64]) {
        match self.sw {
            1 => self.product32_blocks::<1, FMA>(h32, x32, y),
            3 => self.product32_blocks::<3, FMA>(h32, x32, y),
            5 => self.product32_blocks::<5, FMA>(h32, x32, y),
            7 => self.product32_blocks::<7, FMA>(h32, x32, y),
            _ => self.product32_blocks::<MAX_SINGLE_STENCIL, FMA>(h32, x32, y),
        }
    }

    /// The f32 product for stencil width `SW` in y: per x-line and block of eight y
    /// indices, the block's `(2 k1 - 1) SW` stencil entries are contiguous (one pointer,
    /// fixed offsets), summed into `SW` independent accumulators of eight lanes.
    #[inline(always)]
    fn product32_blocks<const SW: usize, const FMA: bool>(
        &self,
        h32: &[f32],
        x32: &[f32],
        y: &mut [f64],
    ) {
        let (n1, n2) = (self.n1, self.n2);
        let rows = 2 * self.knots_x.order() - 1;
        let nb = n2.div_ceil(8);
        let p2 = 8 * nb + SW - 1;
        let blk = rows * SW * 8;
        for (i, yl) in y.chunks_exact_mut(n2).enumerate().take(n1) {
            for (jb, yb) in yl.chunks_mut(8).enumerate() {
                let h = &h32[(i * nb + jb) * blk..(i * nb + jb + 1) * blk];
                let mut acc = [[0.0_f32; 8]; SW];
                for (a, ha) in h.chunks_exact(SW * 8).enumerate() {
                    let at = (i + a) * p2 + 8 * jb;
                    let x = &x32[at..at + 8 + SW - 1];
                    for b in 0..SW {
                        for l in 0..8 {
                            acc[b][l] = madd32::<FMA>(ha[b * 8 + l], x[b + l], acc[b][l]);
                        }
                    }
                }
                let mut sum = [0.0_f32; 8];
                for ab in &acc {
                    for l in 0..8 {
                        sum[l] += ab[l];
                    }
                }
                for (o, &v) in yb.iter_mut().zip(&sum) {
                    *o = f64::from(v);
                }
            }
        }
    }

    /// `1 / H_ii` and `1 / sqrt(H_ii)` (0 where `H_ii <= 0`).
    #[inline(always)]
    fn inverse_diagonal(&self, inv_diag: &mut [f64], isd: &mut [f64]) {
        let centre = (self.knots_x.order() - 1) * self.sw + (self.knots_y.order() - 1);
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

    /// Preconditioned CG for H_FF d_F = -g_F (`r0 = g_F . g_F`), from d = 0, to a relative residual of
    /// `eta` (2-norm) or an absolute one of `floor`. Writes d into `w.dir` (zero off
    /// the free set) and `H d` into `w.hd`. Returns the iteration count.
    #[inline(always)]
    fn pcg(&self, w: &mut Work, r0: f64, eta: f64, floor: f64) -> usize {
        let n = w.dir.len();
        let single = self.single_precision();
        self.precondition(w);
        // p = z (also into the padded vector of the first product), r . z.
        w.p.copy_from_slice(&w.z);
        let mut rz = dot(&w.r, &w.z);
        self.pad_direction(w, single);
        let target = (eta * eta * r0).max(floor * floor);
        let max_cg = 500.min(n);
        let mut k = 0;
        while k < max_cg {
            // p is zero off the free set (so is the preconditioned residual): q = H p
            // needs no mask, and it is the full column product, summed into H d.
            let pq = self.cg_product(w, single);
            if !(pq > 0.0) {
                if k == 0 {
                    w.dir.fill(0.0);
                    w.hd.fill(0.0);
                }
                break;
            }
            let alpha = rz / pq;
            let rr = if k == 0 {
                cg_update::<true>(alpha, w)
            } else {
                cg_update::<false>(alpha, w)
            };
            k += 1;
            if rr <= target {
                break;
            }
            self.precondition(w);
            let rz_new = dot(&w.r, &w.z);
            let beta = rz_new / rz;
            rz = rz_new;
            // p = z + beta p in one pass over all entries (one zero-padded tail, not
            // one per line), then copied line by line into the padded vector of the
            // next product.
            axpy_p(beta, &w.z, &mut w.p);
            self.pad_direction(w, single);
        }
        k
    }

    /// `w.q = H w.p` (`w.p` already padded by [`Self::pad_direction`]); returns
    /// `p . q`. In f32 if `single`, unless that overflows (numbers beyond f32's range):
    /// then, as without `single`, in f64.
    #[inline(always)]
    fn cg_product(&self, w: &mut Work, single: bool) -> f64 {
        if single {
            self.product32_padded(&mut w.products, &w.h32, &w.padded32, &mut w.q);
            let pq = dot(&w.p, &w.q);
            if pq.is_finite() {
                return pq;
            }
            self.pad(&mut w.padded, &w.p);
        }
        self.product_padded::<true>(&mut w.products, &w.padded, &mut w.q)
    }

    /// The CG's direction `w.p` into the padded vector of its next product (the f32
    /// one if `single`).
    #[inline(always)]
    fn pad_direction(&self, w: &mut Work, single: bool) {
        if single {
            self.pad32(&mut w.padded32, &w.p);
        } else {
            self.pad(&mut w.padded, &w.p);
        }
    }

    /// `w.z = M^-1 w.r` on the free set (zero elsewhere), `M` the chosen
    /// preconditioner of `H_FF`.
    #[inline(always)]
    fn precondition(&self, w: &mut Work) {
        match self.settings.preconditioner {
            FitPreconditioner::Jacobi => {
                for i in 0..w.z.len() {
                    w.z[i] = w.r[i] * w.inv_diag[i] * w.mask[i];
                }
            }
            FitPreconditioner::LineBlock => {
                self.forward_lines(&w.band, &w.r, &mut w.z, &mut w.lanes);
                self.back_lines(&w.band, &mut w.z, &mut w.lanes);
            }
            FitPreconditioner::Kronecker => {
                self.forward_lines(&w.band, &w.r, &mut w.z, &mut w.lanes);
                self.solve_columns(&w.band_x, &mut w.z);
                self.back_lines(&w.band, &mut w.z, &mut w.lanes);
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
    fn refactor(&self, w: &mut Work, partial: bool) {
        let (n1, n2) = (self.n1, self.n2);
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
        self.factor_lines(&w.hl, &w.mask, &w.line_from, &mut w.band);
        if self.settings.preconditioner == FitPreconditioner::Kronecker {
            self.factor_columns(&w.isd, &w.mask, &w.col_range, &mut w.band_x);
        }
        w.fmask.copy_from_slice(&w.mask);
    }

    /// Banded Cholesky `L L^T` of every x-line block `H_ii` (couplings `(i, j)` -
    /// `(i, j')`, `|j - j'| < k2`) restricted to the free set (`mask`); rows off the
    /// free set are zero rows (their solution is 0); group g of lines from row
    /// `from[g]` on (the rows before are kept). [`LINES`] lines are factored in
    /// lockstep (one lane each), all groups of lines row by row (their recurrences
    /// are independent, so they overlap); layout in `band`: see [`Work::band`]. A
    /// pivot that is not clearly positive (only possible with lambda = 0) is replaced
    /// by the diagonal of H, which keeps the preconditioner symmetric positive
    /// definite.
    #[inline(always)]
    fn factor_lines(&self, hl: &[f64], mask: &[f64], from: &[usize], band: &mut [f64]) {
        match self.knots_y.order() {
            4 => self.factor_lines_k::<4>(hl, mask, from, band),
            3 => self.factor_lines_k::<3>(hl, mask, from, band),
            _ => self.factor_lines_k::<MAX_ORDER>(hl, mask, from, band),
        }
    }

    /// [`Self::factor_lines`] with at most `R >= k2` entries per row (`R = k2` lets
    /// the compiler keep a row in registers).
    #[inline(always)]
    fn factor_lines_k<const R: usize>(
        &self,
        hl: &[f64],
        mask: &[f64],
        from: &[usize],
        band: &mut [f64],
    ) {
        let k2 = self.knots_y.order();
        let b = k2 - 1;
        let (n1, n2) = (self.n1, self.n2);
        let gsz = n2 * k2 * LINES;
        let groups = n1.div_ceil(LINES);
        let load =
            |s: &[f64], at: usize| -> [f64; LINES] { s[at..at + LINES].try_into().expect("LINES") };
        for j in 0..n2 {
            // `R == k2` and the rows past the first b: a constant trip count.
            let tmax = if R == k2 && j >= b { R - 1 } else { b.min(j) };
            for g in 0..groups {
                if j < from[g] {
                    continue;
                }
                let i0 = g * LINES;
                let lanes = LINES.min(n1 - i0);
                let mut m = [0.0; LINES];
                for l in 0..lanes {
                    m[l] = mask[(i0 + l) * n2 + j];
                }
                let at = g * gsz + j * k2 * LINES;
                let mut row = [[0.0; LINES]; R];
                for t in 0..=tmax {
                    row[t] = load(hl, at + t * LINES);
                }
                for t in (1..=tmax).rev() {
                    let prev = at - t * k2 * LINES;
                    let c0 = load(band, prev);
                    let mut v = row[t];
                    for u in t + 1..=tmax {
                        let cu = load(band, prev + (u - t) * LINES);
                        for l in 0..LINES {
                            v[l] -= row[u][l] * cu[l];
                        }
                    }
                    for l in 0..LINES {
                        row[t][l] = v[l] * c0[l] * m[l];
                    }
                }
                let h = row[0];
                let mut d = h;
                for t in 1..=tmax {
                    for l in 0..LINES {
                        d[l] -= row[t][l] * row[t][l];
                    }
                }
                for l in 0..LINES {
                    let dd = if d[l] > 1e-12 * h[l] { d[l] } else { h[l] };
                    row[0][l] = if m[l] > 0.0 { 1.0 / dd.sqrt() } else { 0.0 };
                }
                for t in 0..k2 {
                    band[at + t * LINES..at + (t + 1) * LINES].copy_from_slice(&row[t]);
                }
            }
        }
    }

    /// The entries `H(r, r - t)`, `t < k2`, of the x-line blocks in the layout of
    /// [`Work::band`] (what [`Self::factor_lines`] factors); unused lanes get an
    /// identity row.
    #[inline(always)]
    fn gather_lines(&self, hl: &mut [f64]) {
        let (k1, k2) = (self.knots_x.order(), self.knots_y.order());
        let b = k2 - 1;
        let (n1, n2) = (self.n1, self.n2);
        let mid = (k1 - 1) * self.sw;
        let gsz = n2 * k2 * LINES;
        for g in 0..n1.div_ceil(LINES) {
            let i0 = g * LINES;
            let gb = &mut hl[g * gsz..(g + 1) * gsz];
            for l in 0..LINES {
                for t in 0..k2 {
                    if i0 + l >= n1 {
                        let v = if t == 0 { 1.0 } else { 0.0 };
                        for j in 0..n2 {
                            gb[(j * k2 + t) * LINES + l] = v;
                        }
                        continue;
                    }
                    let at = self.dia_index(mid + b - t, i0 + l, 0);
                    let plane = &self.dia[at..at + n2];
                    for j in 0..n2 {
                        gb[(j * k2 + t) * LINES + l] = plane[j];
                    }
                }
            }
        }
    }

    /// `z = L^-1 r` for every x-line with the factors of [`Self::factor_lines`]
    /// ([`LINES`] lines per pass, one vector lane each; `s` holds the pass's values).
    /// With AVX2 the lines are read and written in 4 x 4 blocks transposed in
    /// registers.
    #[inline(always)]
    fn forward_lines(&self, band: &[f64], r: &[f64], z: &mut [f64], s: &mut [f64]) {
        let k2 = self.knots_y.order();
        let (n1, n2) = (self.n1, self.n2);
        let gsz = n2 * k2 * LINES;
        let gl = n2 * LINES;
        for g in 0..n1.div_ceil(LINES) {
            let i0 = g * LINES;
            let lanes = LINES.min(n1 - i0);
            let gb = &band[g * gsz..(g + 1) * gsz];
            #[cfg(target_arch = "x86_64")]
            if self.simd && lanes < LINES && s.len() >= 3 * gl {
                // The last, partial group: through zero-padded copies of its lines.
                let (s, rest) = s.split_at_mut(gl);
                let (tr, tz) = rest.split_at_mut(gl);
                tr[..lanes * n2].copy_from_slice(&r[i0 * n2..n1 * n2]);
                tr[lanes * n2..gl].fill(0.0);
                // SAFETY: avx2 + fma present; tr and tz hold LINES full lines.
                let j_start = unsafe { self.forward_blocks_avx2(gb, tr, tz, s, 0) };
                for j in j_start..n2 {
                    self.forward_step(gb, tr, tz, s, 0, LINES, j);
                }
                z[i0 * n2..n1 * n2].copy_from_slice(&tz[..lanes * n2]);
                continue;
            }
            #[allow(unused_mut)]
            let mut j_start = 0;
            #[cfg(target_arch = "x86_64")]
            if self.simd && lanes == LINES {
                // SAFETY: avx2 + fma present; the group has LINES full lines.
                j_start = unsafe { self.forward_blocks_avx2(gb, r, z, s, i0) };
            }
            for j in j_start..n2 {
                self.forward_step(gb, r, z, s, i0, lanes, j);
            }
        }
    }

    /// Row `j` of [`Self::forward_lines`] for lines `i0 .. i0 + lanes`.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn forward_step(
        &self,
        gb: &[f64],
        r: &[f64],
        z: &mut [f64],
        s: &mut [f64],
        i0: usize,
        lanes: usize,
        j: usize,
    ) {
        let k2 = self.knots_y.order();
        let n2 = self.n2;
        let mut v = [0.0; LINES];
        for l in 0..lanes {
            v[l] = r[(i0 + l) * n2 + j];
        }
        let row = &gb[j * k2 * LINES..(j + 1) * k2 * LINES];
        for t in 1..=(k2 - 1).min(j) {
            let prev = &s[(j - t) * LINES..(j - t + 1) * LINES];
            for l in 0..LINES {
                v[l] -= row[t * LINES + l] * prev[l];
            }
        }
        for l in 0..LINES {
            v[l] *= row[l];
        }
        s[j * LINES..(j + 1) * LINES].copy_from_slice(&v);
        for l in 0..lanes {
            z[(i0 + l) * n2 + j] = v[l];
        }
    }

    /// The rows `0 .. 4 floor(n2 / 4)` of [`Self::forward_lines`] for the full group
    /// at line `i0`; returns where the rest starts.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn forward_blocks_avx2(
        &self,
        gb: &[f64],
        r: &[f64],
        z: &mut [f64],
        s: &mut [f64],
        i0: usize,
    ) -> usize {
        // SAFETY: avx2 + fma present (this function's contract).
        unsafe {
            by_bandwidth!(
                self.knots_y.order() - 1,
                self.forward_blocks_b(gb, r, z, s, i0)
            )
        }
    }

    /// [`Self::forward_blocks_avx2`] for the bandwidth `B = k2 - 1`: the last `B` rows'
    /// values stay in registers and the oldest coupling is subtracted first, so the
    /// recurrence from one row to the next is one multiply-add and one multiply (the
    /// couplings before row `B` are zero in the factors, so the first rows need no
    /// special case).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn forward_blocks_b<const B: usize>(
        &self,
        gb: &[f64],
        r: &[f64],
        z: &mut [f64],
        s: &mut [f64],
        i0: usize,
    ) -> usize {
        use std::arch::x86_64::*;
        let k2 = self.knots_y.order();
        let n2 = self.n2;
        let jfull = n2 - n2 % 4;
        assert!(B + 1 == k2 && gb.len() >= n2 * k2 * LINES && s.len() >= n2 * LINES);
        assert!(r.len() >= (i0 + LINES) * n2 && z.len() >= (i0 + LINES) * n2);
        let (gp, sp) = (gb.as_ptr(), s.as_mut_ptr());
        // win[t - 1] = the values of row j - t (zero before row 0).
        let mut win = [[_mm256_setzero_pd(); LINES / 4]; B];
        for j0 in (0..jfull).step_by(4) {
            let mut t = [[_mm256_setzero_pd(); 4]; LINES / 4];
            for (h, th) in t.iter_mut().enumerate() {
                let mut rows = [_mm256_setzero_pd(); 4];
                for (l, row) in rows.iter_mut().enumerate() {
                    // SAFETY: (i0 + 4h + l) n2 + j0 + 3 < (i0 + LINES) n2 <= r.len().
                    *row = unsafe { _mm256_loadu_pd(r.as_ptr().add((i0 + 4 * h + l) * n2 + j0)) };
                }
                *th = transpose4(rows);
            }
            for jj in 0..4 {
                let j = j0 + jj;
                // SAFETY: j < n2 and t <= B < k2, so every offset is inside gb and s.
                unsafe {
                    let row = gp.add(j * k2 * LINES);
                    let mut v: [__m256d; LINES / 4] = std::array::from_fn(|h| t[h][jj]);
                    for tt in (1..=B).rev() {
                        for (h, vh) in v.iter_mut().enumerate() {
                            *vh = _mm256_fnmadd_pd(
                                _mm256_loadu_pd(row.add(tt * LINES + 4 * h)),
                                win[tt - 1][h],
                                *vh,
                            );
                        }
                    }
                    for (h, vh) in v.iter_mut().enumerate() {
                        *vh = _mm256_mul_pd(*vh, _mm256_loadu_pd(row.add(4 * h)));
                        _mm256_storeu_pd(sp.add(j * LINES + 4 * h), *vh);
                        t[h][jj] = *vh;
                    }
                    for tt in (1..B).rev() {
                        win[tt] = win[tt - 1];
                    }
                    if B > 0 {
                        win[0] = v;
                    }
                }
            }
            for (h, th) in t.iter().enumerate() {
                let rows = transpose4(*th);
                for (l, row) in rows.iter().enumerate() {
                    // SAFETY: as the loads above.
                    unsafe {
                        _mm256_storeu_pd(z.as_mut_ptr().add((i0 + 4 * h + l) * n2 + j0), *row)
                    };
                }
            }
        }
        jfull
    }

    /// `z = L^-T z` for every x-line (the back substitution of [`Self::forward_lines`]).
    #[inline(always)]
    fn back_lines(&self, band: &[f64], z: &mut [f64], s: &mut [f64]) {
        let k2 = self.knots_y.order();
        let (n1, n2) = (self.n1, self.n2);
        let gsz = n2 * k2 * LINES;
        let gl = n2 * LINES;
        for g in 0..n1.div_ceil(LINES) {
            let i0 = g * LINES;
            let lanes = LINES.min(n1 - i0);
            let gb = &band[g * gsz..(g + 1) * gsz];
            #[cfg(target_arch = "x86_64")]
            if self.simd && lanes < LINES && s.len() >= 2 * gl {
                // The last, partial group: through a zero-padded copy of its lines.
                let (s, rest) = s.split_at_mut(gl);
                let tz = &mut rest[..gl];
                tz[..lanes * n2].copy_from_slice(&z[i0 * n2..n1 * n2]);
                tz[lanes * n2..].fill(0.0);
                let jfull = n2 - n2 % 4;
                for j in (jfull..n2).rev() {
                    self.back_step(gb, tz, s, 0, LINES, j);
                }
                // SAFETY: avx2 + fma present; tz holds LINES full lines.
                unsafe { self.back_blocks_avx2(gb, tz, s, 0, jfull) };
                z[i0 * n2..n1 * n2].copy_from_slice(&tz[..lanes * n2]);
                continue;
            }
            let blocks = cfg!(target_arch = "x86_64") && self.simd && lanes == LINES;
            let jfull = if blocks { n2 - n2 % 4 } else { 0 };
            for j in (jfull..n2).rev() {
                self.back_step(gb, z, s, i0, lanes, j);
            }
            #[cfg(target_arch = "x86_64")]
            if blocks {
                // SAFETY: avx2 + fma present; the group has LINES full lines.
                unsafe { self.back_blocks_avx2(gb, z, s, i0, jfull) };
            }
        }
    }

    /// Row `j` of [`Self::back_lines`] for lines `i0 .. i0 + lanes`.
    #[inline(always)]
    fn back_step(
        &self,
        gb: &[f64],
        z: &mut [f64],
        s: &mut [f64],
        i0: usize,
        lanes: usize,
        j: usize,
    ) {
        let k2 = self.knots_y.order();
        let n2 = self.n2;
        let mut v = [0.0; LINES];
        for l in 0..lanes {
            v[l] = z[(i0 + l) * n2 + j];
        }
        for t in 1..=(k2 - 1).min(n2 - 1 - j) {
            let next = &s[(j + t) * LINES..(j + t + 1) * LINES];
            let lt = &gb[((j + t) * k2 + t) * LINES..((j + t) * k2 + t + 1) * LINES];
            for l in 0..LINES {
                v[l] -= lt[l] * next[l];
            }
        }
        let d = &gb[j * k2 * LINES..(j * k2 + 1) * LINES];
        for l in 0..LINES {
            v[l] *= d[l];
        }
        s[j * LINES..(j + 1) * LINES].copy_from_slice(&v);
        for l in 0..lanes {
            z[(i0 + l) * n2 + j] = v[l];
        }
    }

    /// The rows `jfull - 1 .. 0` (`jfull` a multiple of 4) of [`Self::back_lines`] for
    /// the full group at line `i0`, after the rows above `jfull`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn back_blocks_avx2(
        &self,
        gb: &[f64],
        z: &mut [f64],
        s: &mut [f64],
        i0: usize,
        jfull: usize,
    ) {
        // SAFETY: avx2 + fma present (this function's contract).
        unsafe {
            by_bandwidth!(
                self.knots_y.order() - 1,
                self.back_blocks_b(gb, z, s, i0, jfull)
            )
        }
    }

    /// [`Self::back_blocks_avx2`] for the bandwidth `B = k2 - 1`, the next `B` rows'
    /// values in registers (as [`Self::forward_blocks_b`]).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn back_blocks_b<const B: usize>(
        &self,
        gb: &[f64],
        z: &mut [f64],
        s: &[f64],
        i0: usize,
        jfull: usize,
    ) {
        use std::arch::x86_64::*;
        let k2 = self.knots_y.order();
        let n2 = self.n2;
        assert!(B + 1 == k2 && jfull.is_multiple_of(4) && jfull <= n2);
        assert!(gb.len() >= n2 * k2 * LINES && s.len() >= n2 * LINES);
        assert!(z.len() >= (i0 + LINES) * n2);
        let gp = gb.as_ptr();
        // win[t - 1] = the values of row j + t (zero past the last row): rows from
        // `jfull` on were solved by [`Self::back_step`] into `s`.
        let mut win = [[_mm256_setzero_pd(); LINES / 4]; B];
        for (t, wt) in win.iter_mut().enumerate() {
            let row = jfull + t;
            if row < n2 {
                // SAFETY: row < n2, so the LINES values of row `row` are inside s.
                *wt = std::array::from_fn(|h| unsafe {
                    _mm256_loadu_pd(s.as_ptr().add(row * LINES + 4 * h))
                });
            }
        }
        for j0 in (0..jfull).step_by(4).rev() {
            let mut t = [[_mm256_setzero_pd(); 4]; LINES / 4];
            for (h, th) in t.iter_mut().enumerate() {
                let mut rows = [_mm256_setzero_pd(); 4];
                for (l, row) in rows.iter_mut().enumerate() {
                    // SAFETY: (i0 + 4h + l) n2 + j0 + 3 < (i0 + LINES) n2 <= z.len().
                    *row = unsafe { _mm256_loadu_pd(z.as_ptr().add((i0 + 4 * h + l) * n2 + j0)) };
                }
                *th = transpose4(rows);
            }
            for jj in (0..4).rev() {
                let j = j0 + jj;
                // SAFETY: j + t < n2 (checked) and t < k2, so every offset is inside gb.
                unsafe {
                    let mut v: [__m256d; LINES / 4] = std::array::from_fn(|h| t[h][jj]);
                    for tt in (1..=B).rev() {
                        if j + tt >= n2 {
                            continue;
                        }
                        let lt = gp.add(((j + tt) * k2 + tt) * LINES);
                        for (h, vh) in v.iter_mut().enumerate() {
                            *vh = _mm256_fnmadd_pd(
                                _mm256_loadu_pd(lt.add(4 * h)),
                                win[tt - 1][h],
                                *vh,
                            );
                        }
                    }
                    let d = gp.add(j * k2 * LINES);
                    for (h, vh) in v.iter_mut().enumerate() {
                        *vh = _mm256_mul_pd(*vh, _mm256_loadu_pd(d.add(4 * h)));
                        t[h][jj] = *vh;
                    }
                    for tt in (1..B).rev() {
                        win[tt] = win[tt - 1];
                    }
                    if B > 0 {
                        win[0] = v;
                    }
                }
            }
            for (h, th) in t.iter().enumerate() {
                let rows = transpose4(*th);
                for (l, row) in rows.iter().enumerate() {
                    // SAFETY: as the loads above.
                    unsafe {
                        _mm256_storeu_pd(z.as_mut_ptr().add((i0 + 4 * h + l) * n2 + j0), *row)
                    };
                }
            }
        }
    }

    /// Banded Cholesky along x of the x-coupling of the Kronecker preconditioner,
    /// `C_j(i, i') = H(i j, i' j) / sqrt(H(i j, i j) H(i' j, i' j))` (`isd` = 1 / sqrt
    /// of the diagonal) plus [`KRONECKER_SHIFT`] on the diagonal, restricted to the free
    /// set of column j, all columns at once (vectorised over j); row i only in the
    /// columns `cols[i].0 .. cols[i].1` (the others are kept). Rows off the free set
    /// are zero. Layout: see [`Work::band_x`].
    #[inline(always)]
    fn factor_columns(&self, isd: &[f64], mask: &[f64], cols: &[(usize, usize)], bx: &mut [f64]) {
        let (k1, k2) = (self.knots_x.order(), self.knots_y.order());
        let (n1, n2) = (self.n1, self.n2);
        let b = k1 - 1;
        for i in 0..n1 {
            let (j0, j1) = cols[i];
            if j0 >= j1 {
                continue;
            }
            let w = j1 - j0;
            let tmax = b.min(i);
            let (done, cur) = bx.split_at_mut(i * k1 * n2);
            let cur = &mut cur[..k1 * n2];
            let mi = &mask[i * n2 + j0..i * n2 + j1];
            let si = &isd[i * n2 + j0..i * n2 + j1];
            for t in (1..=tmax).rev() {
                let c = i - t;
                let at = self.dia_index((k1 - 1 - t) * self.sw + k2 - 1, i, j0);
                let plane = &self.dia[at..at + w];
                let sc = &isd[c * n2 + j0..c * n2 + j1];
                let crow = &done[c * k1 * n2..(c + 1) * k1 * n2];
                let (lo, hi) = cur.split_at_mut((t + 1) * n2);
                let dst = &mut lo[t * n2 + j0..t * n2 + j1];
                for j in 0..w {
                    dst[j] = plane[j] * si[j] * sc[j];
                }
                for u in t + 1..=tmax {
                    let a = &hi[(u - t - 1) * n2 + j0..(u - t - 1) * n2 + j1];
                    let e = &crow[(u - t) * n2 + j0..(u - t) * n2 + j1];
                    for j in 0..w {
                        dst[j] -= a[j] * e[j];
                    }
                }
                let c0 = &crow[j0..j1];
                for j in 0..w {
                    dst[j] *= c0[j] * mi[j];
                }
            }
            for t in tmax + 1..k1 {
                cur[t * n2 + j0..t * n2 + j1].fill(0.0);
            }
            let (d0, rest) = cur.split_at_mut(n2);
            let d0 = &mut d0[j0..j1];
            d0.fill(1.0 + KRONECKER_SHIFT);
            for t in 1..=tmax {
                let l = &rest[(t - 1) * n2 + j0..(t - 1) * n2 + j1];
                for j in 0..w {
                    d0[j] -= l[j] * l[j];
                }
            }
            for j in 0..w {
                let d = if d0[j] > 1e-12 {
                    d0[j]
                } else {
                    1.0 + KRONECKER_SHIFT
                };
                d0[j] = mi[j] / d.sqrt();
            }
        }
    }

    /// `z = (L L^T)^-1 z` along x with the factors of [`Self::factor_columns`]. With
    /// AVX2 and cubic x (three couplings) eight columns at a time (the last block
    /// masked) run the whole recurrence over the lines in registers; otherwise line by
    /// line.
    #[inline(always)]
    fn solve_columns(&self, bx: &[f64], z: &mut [f64]) {
        let n2 = self.n2;
        #[cfg(target_arch = "x86_64")]
        if self.simd && self.knots_x.order() == 4 {
            const W: usize = 4 * COLUMN_VECTORS;
            for j in (0..n2).step_by(W) {
                let w = (n2 - j).min(W);
                // SAFETY: avx2 + fma present; columns j .. j + w exist.
                unsafe {
                    match w.div_ceil(4) {
                        1 => self.solve_column_block_avx2::<1>(bx, z, j, w),
                        2 => self.solve_column_block_avx2::<2>(bx, z, j, w),
                        _ => self.solve_column_block_avx2::<COLUMN_VECTORS>(bx, z, j, w),
                    }
                }
            }
            return;
        }
        self.solve_column_range(bx, z, 0..n2);
    }

    /// Forward and back substitution along x of the `w <= 4 H` columns `j .. j + w`
    /// (`H` vectors of four, the last one masked), cubic x (order 4): the last three
    /// lines' values stay in registers.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn solve_column_block_avx2<const H: usize>(
        &self,
        bx: &[f64],
        z: &mut [f64],
        j: usize,
        w: usize,
    ) {
        use std::arch::x86_64::*;
        const K1: usize = 4;
        let (n1, n2) = (self.n1, self.n2);
        assert!(self.knots_x.order() == K1 && w > 4 * (H - 1) && w <= 4 * H && j + w <= n2);
        assert!(bx.len() >= n1 * K1 * n2 && z.len() >= n1 * n2);
        let (bp, zp) = (bx.as_ptr(), z.as_mut_ptr());
        // Lane k of vector h is column j + 4 h + k, active if 4 h + k < w (every
        // vector has at least one active lane).
        let mask: [__m256i; H] = std::array::from_fn(|h| {
            let on = |k: usize| if 4 * h + k < w { -1_i64 } else { 0 };
            _mm256_setr_epi64x(on(0), on(1), on(2), on(3))
        });
        let zero = [_mm256_setzero_pd(); H];
        // SAFETY (every load and store below): offsets `(i K1 + t) n2 + j + 4 h + k`
        // and `i n2 + j + 4 h + k` with i < n1, t < K1 and 4 h + k < w <= n2 - j stay
        // inside bx and z (checked above); masked-off lanes are not accessed.
        // Only the last vector can be partial: the others load and store plainly.
        let full: [bool; H] = std::array::from_fn(|h| 4 * h + 4 <= w);
        let ld = |p: *const f64| -> [__m256d; H] {
            std::array::from_fn(|h| unsafe {
                if full[h] {
                    _mm256_loadu_pd(p.add(4 * h))
                } else {
                    _mm256_maskload_pd(p.add(4 * h), mask[h])
                }
            })
        };
        let st = |p: *mut f64, h: usize, v: __m256d| unsafe {
            if full[h] {
                _mm256_storeu_pd(p.add(4 * h), v)
            } else {
                _mm256_maskstore_pd(p.add(4 * h), mask[h], v)
            }
        };
        let l = |i: usize, t: usize| ld(unsafe { bp.add((i * K1 + t) * n2 + j) });
        let (mut p1, mut p2, mut p3) = (zero, zero, zero);
        for i in 0..n1 {
            let (l1, l2, l3, d) = (l(i, 1), l(i, 2), l(i, 3), l(i, 0));
            let v = ld(unsafe { zp.add(i * n2 + j) });
            let mut out = zero;
            for h in 0..H {
                let mut a = _mm256_fnmadd_pd(l3[h], p3[h], v[h]);
                a = _mm256_fnmadd_pd(l2[h], p2[h], a);
                a = _mm256_fnmadd_pd(l1[h], p1[h], a);
                out[h] = _mm256_mul_pd(a, d[h]);
                st(unsafe { zp.add(i * n2 + j) }, h, out[h]);
            }
            (p3, p2, p1) = (p2, p1, out);
        }
        let (mut q1, mut q2, mut q3) = (zero, zero, zero);
        for i in (0..n1).rev() {
            let m = |t: usize| if i + t < n1 { l(i + t, t) } else { zero };
            let (m1, m2, m3, d) = (m(1), m(2), m(3), l(i, 0));
            let v = ld(unsafe { zp.add(i * n2 + j) });
            let mut out = zero;
            for h in 0..H {
                let mut a = _mm256_fnmadd_pd(m3[h], q3[h], v[h]);
                a = _mm256_fnmadd_pd(m2[h], q2[h], a);
                a = _mm256_fnmadd_pd(m1[h], q1[h], a);
                out[h] = _mm256_mul_pd(a, d[h]);
                st(unsafe { zp.add(i * n2 + j) }, h, out[h]);
            }
            (q3, q2, q1) = (q2, q1, out);
        }
    }

    /// [`Self::solve_columns`] for the columns `cols` (each line in one pass over its
    /// couplings).
    #[inline(always)]
    fn solve_column_range(&self, bx: &[f64], z: &mut [f64], cols: std::ops::Range<usize>) {
        let k1 = self.knots_x.order();
        let (n1, n2) = (self.n1, self.n2);
        let b = k1 - 1;
        let (j0, j1) = (cols.start, cols.end);
        let row = |i: usize, t: usize| &bx[(i * k1 + t) * n2 + j0..(i * k1 + t) * n2 + j1];
        for i in 0..n1 {
            let (lo, hi) = z.split_at_mut(i * n2);
            let zi = &mut hi[j0..j1];
            let d = row(i, 0);
            match b.min(i) {
                3 => {
                    let (l1, l2, l3) = (row(i, 1), row(i, 2), row(i, 3));
                    let (s1, s2, s3) = (
                        &lo[(i - 1) * n2 + j0..(i - 1) * n2 + j1],
                        &lo[(i - 2) * n2 + j0..(i - 2) * n2 + j1],
                        &lo[(i - 3) * n2 + j0..(i - 3) * n2 + j1],
                    );
                    for j in 0..j1 - j0 {
                        zi[j] = (zi[j] - l1[j] * s1[j] - l2[j] * s2[j] - l3[j] * s3[j]) * d[j];
                    }
                }
                tmax => {
                    for t in 1..=tmax {
                        let src = &lo[(i - t) * n2 + j0..(i - t) * n2 + j1];
                        let l = row(i, t);
                        for j in 0..j1 - j0 {
                            zi[j] -= l[j] * src[j];
                        }
                    }
                    for j in 0..j1 - j0 {
                        zi[j] *= d[j];
                    }
                }
            }
        }
        for i in (0..n1).rev() {
            let (lo, hi) = z.split_at_mut((i + 1) * n2);
            let zi = &mut lo[i * n2 + j0..i * n2 + j1];
            let d = row(i, 0);
            match b.min(n1 - 1 - i) {
                3 => {
                    let (l1, l2, l3) = (row(i + 1, 1), row(i + 2, 2), row(i + 3, 3));
                    let (s1, s2, s3) = (
                        &hi[j0..j1],
                        &hi[n2 + j0..n2 + j1],
                        &hi[2 * n2 + j0..2 * n2 + j1],
                    );
                    for j in 0..j1 - j0 {
                        zi[j] = (zi[j] - l1[j] * s1[j] - l2[j] * s2[j] - l3[j] * s3[j]) * d[j];
                    }
                }
                tmax => {
                    for t in 1..=tmax {
                        let src = &hi[(t - 1) * n2 + j0..(t - 1) * n2 + j1];
                        let l = row(i + t, t);
                        for j in 0..j1 - j0 {
                            zi[j] -= l[j] * src[j];
                        }
                    }
                    for j in 0..j1 - j0 {
                        zi[j] *= d[j];
                    }
                }
            }
        }
    }

    /// The lumped quasi-interpolant `c_i = max(0, b_i / sum_j H_ij)` (for a constant
    /// risk v over the support it gives about v).
    #[inline(always)]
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

/// Vectors of four columns that the AVX2 x-column solve of the Kronecker
/// preconditioner runs through the lines together (independent recurrences in flight;
/// at 1 m knots 3 was about 10 % faster than 2 in that solve, 4 spills registers).
const COLUMN_VECTORS: usize = 3;

/// Relative round-off level of the coefficients: the CG leaves directions of about
/// 1e-16 max(c) on the degenerate zeros (c = 0, g = 0 on free road, a third of the
/// coefficients), and their projection flips them between 0 and 1e-17 every step.
/// A trial entry within `ROUND_OFF * max(c)` of the Newton point counts as unprojected
/// (its change of `H trial`, below 1e-12 relative, is dropped) and as zero in the
/// zero-pattern test, so the exact and settled paths work on these problems (measured
/// on paper case 1: real projections move entries by more than 1e-8 max(c), round-off
/// by less than 1e-14 max(c)).
const ROUND_OFF: f64 = 1e-12;

/// The line search updates `H trial` entry by entry (instead of a product) while at
/// most this fraction of the coefficients differ from `c + alpha d_F`: an entry costs
/// `(2 k1 - 1)(2 k2 - 1)` multiply-adds on as many cache lines (one per DIA plane), a
/// product as many per coefficient but streamed and vectorised (measured at 1 m knots:
/// about 0.8 us per entry, 37 us per product).
const SPARSE_TRIAL_FRACTION: f64 = 0.015;

/// Lines factored and solved in lockstep by the line-block preconditioners (one
/// vector lane per line).
const LINES: usize = 8;

/// Widest stencil in y (`2 k2 - 1`) whose CG products can be f32
/// ([`FitSettings::single_precision_cg`]); wider ones (order > 5) stay f64.
const MAX_SINGLE_STENCIL: usize = 9;

/// Diagonal shift of the normalised x-coupling of the Kronecker preconditioner.
const KRONECKER_SHIFT: f64 = 0.0;

/// `a . b` with eight partial sums (vectorisable).
#[inline(always)]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let mut s: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    let mut acc = [0.0; 8];
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    for v in acc {
        s += v;
    }
    s
}

/// One CG update: `H d += alpha q`, `d += alpha p` (`=` if `FIRST`: d starts at 0),
/// `r -= alpha q` on the free set; returns `r . r`.
#[inline(always)]
fn cg_update<const FIRST: bool>(alpha: f64, w: &mut Work) -> f64 {
    let n = w.r.len();
    let mut acc = [0.0; 8];
    lanes8!(
        n,
        [q = w.q, p = w.p, m = w.mask],
        [hd = w.hd, dir = w.dir, r = w.r],
        |l, _v| {
            if FIRST {
                hd[l] = alpha * q[l];
                dir[l] = alpha * p[l];
            } else {
                hd[l] += alpha * q[l];
                dir[l] += alpha * p[l];
            }
            r[l] -= alpha * q[l] * m[l];
            acc[l] += r[l] * r[l];
        }
    );
    acc.iter().sum()
}

/// Eight numbers from `s` (at least eight long) as an array.
#[inline(always)]
fn arr(s: &[f64]) -> [f64; 8] {
    s[..8].try_into().expect("eight")
}

/// `p = z + beta p` (the CG's search direction update).
#[inline(always)]
fn axpy_p(beta: f64, z: &[f64], p: &mut [f64]) {
    lanes8!(z.len(), [zv = z], [pv = p], |l, _v| {
        pv[l] = zv[l] + beta * pv[l];
    });
}

/// The free set of a Newton step: entry i is free unless `c_i <= eps` and `g_i > 0`
/// (epsilon-active), and only where `H_ii > 0` (`inv_diag > 0`); written into `mask`
/// (1.0 / 0.0) with the CG's start residual `r = -g_F`. Returns the free count, the
/// number of entries whose mask changed and `r . r`.
#[inline(always)]
fn free_set_pass(
    c: &[f64],
    g: &[f64],
    inv_diag: &[f64],
    eps: f64,
    mask: &mut [f64],
    r: &mut [f64],
) -> (usize, usize, f64) {
    let (mut nf, mut nc, mut rr) = ([0.0; 8], [0.0; 8], [0.0; 8]);
    lanes8!(
        c.len(),
        [cv = c, gv = g, d = inv_diag],
        [m = mask, rv = r],
        |l, valid| {
            let active = cv[l] <= eps && gv[l] > 0.0;
            let v = if !active && d[l] > 0.0 { 1.0 } else { 0.0 };
            nc[l] += if m[l] != v { 1.0 } else { 0.0 };
            nf[l] += v;
            m[l] = v;
            rv[l] = -gv[l] * v;
            rr[l] += rv[l] * rv[l];
            let _ = valid;
        }
    );
    let sum = |v: [f64; 8]| v.iter().sum::<f64>();
    (sum(nf) as usize, sum(nc) as usize, sum(rr))
}

/// `grad = H c - A^T z`; returns the max norm of the projected gradient, the largest
/// `|c - P(c - grad)|` and the largest coefficient.
#[inline(always)]
fn gradient_pass(c: &[f64], hc: &[f64], b: &[f64], grad: &mut [f64]) -> (f64, f64, f64) {
    let mut m = [[0.0_f64; 8]; 3];
    lanes8!(c.len(), [cv = c, h = hc, bv = b], [g = grad], |l, _v| {
        g[l] = h[l] - bv[l];
        let pg = if cv[l] > 0.0 || g[l] < 0.0 { g[l] } else { 0.0 };
        let t = cv[l] - g[l];
        let step = cv[l] - if t > 0.0 { t } else { 0.0 };
        m[0][l] = max_of(m[0][l], pg.abs());
        m[1][l] = max_of(m[1][l], step.abs());
        m[2][l] = max_of(m[2][l], cv[l]);
    });
    let red = |v: [f64; 8]| v.iter().fold(0.0_f64, |a, &x| max_of(a, x));
    (red(m[0]), red(m[1]), red(m[2]))
}

/// `max(a, b)` as a compare and select (vectorises to `maxpd`; a NaN `b` is ignored).
#[inline(always)]
fn max_of(a: f64, b: f64) -> f64 {
    if b > a { b } else { a }
}

/// The first trial point `P(c + d)` (alpha = 1), completing the direction `d` on the
/// active set with the scaled gradient step `-g_i / H_ii`; returns as [`trial_point`]
/// and `J(trial) - z^T z / 2` with `H trial = hc + hd` (written into `ht`; that is
/// H trial if the trial point is exact), `[hc, hd, b] = hd_b`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn first_trial_point(
    c: &[f64],
    d: &mut [f64],
    g: &[f64],
    mask: &[f64],
    inv_diag: &[f64],
    tiny: f64,
    trial: &mut [f64],
    hd_b: [&[f64]; 3],
    ht: &mut [f64],
) -> (f64, bool, f64) {
    let [hc, hd, b] = hd_b;
    let mut decrease = [0.0; 8];
    let mut inexact = [0.0; 8];
    let mut obj = [0.0; 8];
    lanes8!(
        c.len(),
        [
            cv = c,
            gv = g,
            m = mask,
            id = inv_diag,
            h = hc,
            hdv = hd,
            bv = b
        ],
        [dv = d, t = trial, o = ht],
        |l, _v| {
            dv[l] = m[l] * dv[l] - (1.0 - m[l]) * gv[l] * id[l];
            let step = cv[l] + dv[l];
            t[l] = if step > 0.0 { step } else { 0.0 };
            let dev = if m[l] > 0.0 {
                t[l] - step
            } else {
                t[l] - cv[l]
            };
            inexact[l] += if dev.abs() <= tiny { 0.0 } else { 1.0 };
            decrease[l] += gv[l] * (t[l] - cv[l]);
            o[l] = h[l] + hdv[l];
            obj[l] += t[l] * (0.5 * o[l] - bv[l]);
        }
    );
    (
        decrease.iter().sum(),
        inexact.iter().sum::<f64>() == 0.0,
        obj.iter().sum(),
    )
}

/// J(t) with `H t = hc + hd` (written into `ht`).
#[inline(always)]
fn objective_of_sum(t: &[f64], hc: &[f64], hd: &[f64], b: &[f64], zz: f64, ht: &mut [f64]) -> f64 {
    let mut acc = [0.0; 8];
    lanes8!(
        t.len(),
        [tv = t, h = hc, d = hd, bv = b],
        [o = ht],
        |l, _v| {
            o[l] = h[l] + d[l];
            acc[l] += tv[l] * (0.5 * o[l] - bv[l]);
        }
    );
    acc.iter().sum::<f64>() + 0.5 * zz
}

/// Trial point `P(c + alpha d)` of the projection arc; returns the directional
/// decrease `g . (trial - c)` and whether the trial is `c + d` up to `tiny` per entry
/// (alpha = 1, no free entry projected, no active entry moved; see [`ROUND_OFF`]).
#[inline(always)]
fn trial_point(
    c: &[f64],
    d: &[f64],
    g: &[f64],
    mask: &[f64],
    alpha: f64,
    tiny: f64,
    trial: &mut [f64],
) -> (f64, bool) {
    let mut decrease = [0.0; 8];
    let mut inexact = [0.0; 8];
    lanes8!(
        c.len(),
        [cv = c, dv = d, gv = g, m = mask],
        [t = trial],
        |l, _v| {
            let step = cv[l] + alpha * dv[l];
            t[l] = if step > 0.0 { step } else { 0.0 };
            let dev = if m[l] > 0.0 {
                t[l] - (cv[l] + dv[l])
            } else {
                t[l] - cv[l]
            };
            inexact[l] += if dev.abs() <= tiny { 0.0 } else { 1.0 };
            decrease[l] += gv[l] * (t[l] - cv[l]);
        }
    );
    let decrease: f64 = decrease.iter().sum();
    (decrease, alpha == 1.0 && inexact.iter().sum::<f64>() == 0.0)
}

/// `c = trial`; returns whether the zero pattern (`c_i > 0`) is unchanged.
#[inline(always)]
fn accept_trial(c: &mut [f64], trial: &[f64]) -> bool {
    let mut diff = [0.0; 8];
    lanes8!(c.len(), [t = trial], [cv = c], |l, _v| {
        diff[l] += if (cv[l] > 0.0) != (t[l] > 0.0) {
            1.0
        } else {
            0.0
        };
        cv[l] = t[l];
    });
    diff.iter().sum::<f64>() == 0.0
}

/// Transpose of a 4 x 4 block of doubles held as four rows.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn transpose4(r: [std::arch::x86_64::__m256d; 4]) -> [std::arch::x86_64::__m256d; 4] {
    use std::arch::x86_64::*;
    let t0 = _mm256_unpacklo_pd(r[0], r[1]);
    let t1 = _mm256_unpackhi_pd(r[0], r[1]);
    let t2 = _mm256_unpacklo_pd(r[2], r[3]);
    let t3 = _mm256_unpackhi_pd(r[2], r[3]);
    [
        _mm256_permute2f128_pd(t0, t2, 0x20),
        _mm256_permute2f128_pd(t1, t3, 0x20),
        _mm256_permute2f128_pd(t0, t2, 0x31),
        _mm256_permute2f128_pd(t1, t3, 0x31),
    ]
}

/// `a * b + c`, fused when `FMA` (only in code compiled with the fma feature).
#[inline(always)]
fn madd<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

/// [`madd`] in f32.
#[inline(always)]
fn madd32<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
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

/// Inexact-Newton forcing term eta(kkt) = kkt^1.5 in [1e-6, 0.1] (relative CG
/// residual; superlinear convergence of order 1.5). Measured on paper case 1 with the
/// Kronecker preconditioner (whose CG iterations each cut the residual ~5x, so a
/// tighter solve is cheap next to a Newton step): against sqrt(kkt), 4-5 instead of
/// 5-6 Newton steps cold and 3-4 instead of 4-5 warm.
fn forcing(kkt: f64) -> f64 {
    (kkt * kkt.sqrt()).clamp(1e-6, 0.1)
}

/// J(c) = 1/2 c^T H c - b^T c + 1/2 z^T z.
#[inline(always)]
fn objective(c: &[f64], hc: &[f64], b: &[f64], zz: f64) -> f64 {
    let n = c.len();
    let full = n - n % 8;
    let mut acc = [0.0; 8];
    for i0 in (0..full).step_by(8) {
        for l in 0..8 {
            let i = i0 + l;
            acc[l] += c[i] * (0.5 * hc[i] - b[i]);
        }
    }
    let mut s = 0.0;
    for i in full..n {
        s += c[i] * (0.5 * hc[i] - b[i]);
    }
    for v in acc {
        s += v;
    }
    s + 0.5 * zz
}

/// Max norm of the projected gradient of (9) at c >= 0 (the KKT residual of every
/// method).
#[inline(always)]
fn projected_gradient_norm(c: &[f64], hc: &[f64], b: &[f64]) -> f64 {
    let n = c.len();
    let full = n - n % 8;
    let pg = |i: usize| {
        let g = hc[i] - b[i];
        (if c[i] > 0.0 { g } else { g.min(0.0) }).abs()
    };
    let mut acc = [0.0_f64; 8];
    for i0 in (0..full).step_by(8) {
        for l in 0..8 {
            acc[l] = acc[l].max(pg(i0 + l));
        }
    }
    let mut m = 0.0_f64;
    for i in full..n {
        m = m.max(pg(i));
    }
    acc.iter().fold(m, |m, &v| m.max(v))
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

    #[test]
    fn partial_refactorisation_gives_the_factors_of_a_full_one() {
        for (seed, order) in [[4, 4], [3, 2], [2, 5], [1, 3], [5, 1]]
            .into_iter()
            .enumerate()
        {
            let seed = 700 + 100 * seed as u64;
            let (mut f, _) = assembled(order, 1e-3, seed);
            let n = f.num_coefficients();
            let mut w = std::mem::take(&mut f.work);
            f.inverse_diagonal(&mut w.inv_diag, &mut w.isd);
            f.gather_lines(&mut w.hl);
            let usable = |i: usize, w: &Work| w.inv_diag[i] > 0.0;
            let base: Vec<f64> = (0..n)
                .map(|i| (hash(seed + i as u64) < 0.7 && usable(i, &w)) as u8 as f64)
                .collect();
            let few: Vec<usize> = (0..n)
                .filter(|&i| hash(seed + 5000 + i as u64) < 0.03)
                .collect();
            let many: Vec<usize> = (0..n)
                .filter(|&i| hash(seed + 9000 + i as u64) < 0.3)
                .collect();
            for flips in [vec![0, n - 1], vec![n / 2], few, many, vec![]] {
                let mut next = base.clone();
                for &i in &flips {
                    if usable(i, &w) {
                        next[i] = 1.0 - next[i];
                    }
                }
                w.mask.copy_from_slice(&base);
                f.refactor(&mut w, false);
                w.mask.copy_from_slice(&next);
                f.refactor(&mut w, true);
                let (band, band_x) = (w.band.clone(), w.band_x.clone());
                f.refactor(&mut w, false);
                assert_eq!(band, w.band, "order {order:?}, flips {flips:?}");
                assert_eq!(band_x, w.band_x, "order {order:?}, flips {flips:?}");
            }
            f.work = w;
        }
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
            let mask: Vec<f64> = free.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
            let mut band = std::mem::take(&mut f.work.band);
            let mut hl = std::mem::take(&mut f.work.hl);
            let mut lanes = std::mem::take(&mut f.work.lanes);
            f.gather_lines(&mut hl);
            f.factor_lines(&hl, &mask, &vec![0; f.n1.div_ceil(LINES)], &mut band);
            let mut z = vec![f64::NAN; n];
            f.forward_lines(&band, &r, &mut z, &mut lanes);
            f.back_lines(&band, &mut z, &mut lanes);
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
    fn avx2_sweeps_match_the_scalar_sweeps() {
        // The AVX2 line sweeps (previous rows in registers, any bandwidth, n2 with and
        // without a tail of rows) and column blocks against the plain row-by-row code.
        if !simd_available() {
            return;
        }
        for (seed, order) in [[4, 4], [3, 2], [2, 5], [1, 3], [5, 1], [4, 4]]
            .into_iter()
            .enumerate()
        {
            let (mut f, _) = assembled(order, 0.05, 900 + seed as u64);
            let n = f.num_coefficients();
            let mut w = std::mem::take(&mut f.work);
            f.inverse_diagonal(&mut w.inv_diag, &mut w.isd);
            let all = seed == 5;
            for i in 0..n {
                let free = (all || hash(2000 + i as u64) < 0.7) && w.inv_diag[i] > 0.0;
                w.mask[i] = if free { 1.0 } else { 0.0 };
            }
            f.gather_lines(&mut w.hl);
            f.refactor(&mut w, false);
            let r: Vec<f64> = (0..n)
                .map(|i| (hash(3000 + i as u64) - 0.5) * w.mask[i])
                .collect();
            let sweeps = |f: &RiskMapFitter, w: &mut Work| -> [Vec<f64>; 3] {
                let mut z = vec![f64::NAN; n];
                f.forward_lines(&w.band, &r, &mut z, &mut w.lanes);
                let lines = z.clone();
                f.solve_columns(&w.band_x, &mut z);
                let columns = z.clone();
                f.back_lines(&w.band, &mut z, &mut w.lanes);
                [lines, columns, z]
            };
            let fast = sweeps(&f, &mut w);
            f.simd = false;
            let plain = sweeps(&f, &mut w);
            for (stage, (a, b)) in fast.iter().zip(&plain).enumerate() {
                let size = b.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
                assert!(size > 0.0, "{order:?} stage {stage}");
                for i in 0..n {
                    assert!(
                        (a[i] - b[i]).abs() <= 1e-12 * size,
                        "{order:?} stage {stage} entry {i}: {} vs {}",
                        a[i],
                        b[i]
                    );
                }
            }
            f.work = w;
        }
    }

    /// `z = M^-1 r` of the fitter's preconditioner on the free set `mask`.
    fn preconditioned(f: &mut RiskMapFitter, mask: &[f64], r: &[f64]) -> Vec<f64> {
        let mut w = std::mem::take(&mut f.work);
        f.inverse_diagonal(&mut w.inv_diag, &mut w.isd);
        w.mask.copy_from_slice(mask);
        f.gather_lines(&mut w.hl);
        f.refactor(&mut w, false);
        w.r.copy_from_slice(r);
        w.z.fill(f64::NAN);
        f.precondition(&mut w);
        let z = w.z.clone();
        f.work = w;
        z
    }

    #[test]
    fn kronecker_preconditioner_is_exact_for_a_kronecker_matrix_and_spd_on_a_free_set() {
        for (seed, order) in [[4, 4], [3, 2], [2, 5], [1, 3], [5, 1]]
            .into_iter()
            .enumerate()
        {
            let (mut f, _) = assembled(order, 0.0, 300 + seed as u64);
            let (n1, n2, n) = (f.n1, f.n2, f.num_coefficients());
            let (k1, k2) = (order[0] as isize, order[1] as isize);
            // H = G_x (x) G_y with random symmetric banded, diagonally dominant factors.
            let band = |m: usize, k: isize, salt: u64| -> Vec<Vec<f64>> {
                let mut g = vec![vec![0.0; m]; m];
                for a in 0..m {
                    for d in 1..k {
                        let b = a + d as usize;
                        if b < m {
                            let v = hash(salt + (a * 31 + b) as u64) - 0.3;
                            g[a][b] = v;
                            g[b][a] = v;
                        }
                    }
                }
                for a in 0..m {
                    g[a][a] =
                        0.5 + hash(salt + 7 * a as u64) + g[a].iter().map(|v| v.abs()).sum::<f64>();
                }
                g
            };
            let (gx, gy) = (band(n1, k1, 11), band(n2, k2, 23));
            for r in 0..n {
                let (i, j) = ((r / n2) as isize, (r % n2) as isize);
                for di in -(k1 - 1)..k1 {
                    for dj in -(k2 - 1)..k2 {
                        let e = ((di + k1 - 1) * f.sw as isize + dj + k2 - 1) as usize;
                        let (i2, j2) = (i + di, j + dj);
                        let inside = i2 >= 0 && j2 >= 0 && i2 < n1 as isize && j2 < n2 as isize;
                        let at = f.dia_index(e, i as usize, j as usize);
                        f.dia[at] = if inside {
                            gx[i as usize][i2 as usize] * gy[j as usize][j2 as usize]
                        } else {
                            0.0
                        };
                    }
                }
            }
            let r: Vec<f64> = (0..n).map(|i| hash(5000 + i as u64) - 0.5).collect();
            let z = preconditioned(&mut f, &vec![1.0; n], &r);
            let mut hz = vec![0.0; n];
            let mut padded = std::mem::take(&mut f.work.padded);
            f.apply(&mut 0, &mut padded, &z, None, &mut hz);
            f.work.padded = padded;
            for i in 0..n {
                assert!(
                    (hz[i] - r[i]).abs() <= 1e-9 * (1.0 + r[i].abs()),
                    "order {order:?} row {i}: {} vs {}",
                    hz[i],
                    r[i]
                );
            }
            // On a random free set of the assembled (non-Kronecker) H: zero off the
            // free set, symmetric, positive definite.
            let (mut f, _) = assembled(order, [0.1, 1e-3, 0.0, 1.0, 0.01][seed], seed as u64);
            let mask: Vec<f64> = (0..n)
                .map(|i| {
                    if hash(1000 + i as u64) < 0.7 && f.diag(i) > 0.0 {
                        1.0
                    } else {
                        0.0
                    }
                })
                .collect();
            let on =
                |v: Vec<f64>| -> Vec<f64> { v.iter().zip(&mask).map(|(a, m)| a * m).collect() };
            let r1 = on((0..n).map(|i| hash(6000 + i as u64) - 0.5).collect());
            let r2 = on((0..n).map(|i| hash(8000 + i as u64) - 0.5).collect());
            let (z1, z2) = (
                preconditioned(&mut f, &mask, &r1),
                preconditioned(&mut f, &mask, &r2),
            );
            for i in 0..n {
                if mask[i] == 0.0 {
                    assert_eq!((z1[i], z2[i]), (0.0, 0.0));
                }
            }
            let (a, b) = (dot(&z1, &r2), dot(&z2, &r1));
            assert!(
                (a - b).abs() <= 1e-10 * (a.abs() + b.abs() + 1e-300),
                "{order:?}: {a} vs {b}"
            );
            assert!(dot(&z1, &r1) > 0.0 && dot(&z2, &r2) > 0.0);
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

    #[test]
    fn pad_writes_each_line_into_its_padded_place() {
        for (seed, order) in [[4, 4], [3, 2], [2, 5], [1, 3], [5, 1]]
            .into_iter()
            .enumerate()
        {
            let (f, _) = assembled(order, 0.1, 70 + seed as u64);
            let n = f.num_coefficients();
            let x: Vec<f64> = (0..n).map(|i| hash(900 + i as u64) - 0.5).collect();
            let len = f.work.padded.len();
            let (mut a, mut b) = (vec![0.0; len], vec![0.0; len]);
            // the reference: one plain copy per line
            let n2 = f.n2;
            for i in 0..f.n1 {
                f.padded_line(&mut a, i)
                    .copy_from_slice(&x[i * n2..(i + 1) * n2]);
            }
            f.pad(&mut b, &x);
            assert!(a.iter().zip(&b).all(|(u, v)| u.to_bits() == v.to_bits()));
            assert!(a.iter().filter(|v| **v != 0.0).count() > n / 2);
        }
    }

    #[test]
    fn projected_newton_reports_the_objective_and_kkt_of_its_solution() {
        // [6, 6]: a stencil too wide for the f32 CG products (f64 ones instead).
        for (seed, order) in [[4, 4], [3, 2], [2, 5], [1, 3], [5, 1], [6, 6]]
            .into_iter()
            .enumerate()
        {
            let (mut f, _) = assembled(order, 0.1, 80 + seed as u64);
            let n = f.num_coefficients();
            let mut c = vec![0.0; n];
            for kind in ["cold", "warm"] {
                if kind == "warm" {
                    for (i, v) in c.iter_mut().enumerate() {
                        *v *= 0.9 + 0.2 * hash(1000 + i as u64);
                    }
                }
                let res = f.solve(&mut c);
                assert_eq!(res.status, FitStatus::Converged, "{order:?} {kind}");
                let (obj, kkt) = f.objective_and_kkt(&c);
                assert!(
                    (res.objective - obj).abs() <= 1e-10 * (1.0 + obj.abs()),
                    "{order:?} {kind}: J {} vs {obj}",
                    res.objective
                );
                assert!(
                    (res.kkt_residual - kkt).abs() <= 1e-9,
                    "{order:?} {kind}: KKT {} vs {kkt}",
                    res.kkt_residual
                );
                assert!(kkt <= f.settings.kkt_tolerance * 1.001, "{order:?} {kind}");
            }
        }
    }

    #[test]
    fn f32_product_matches_the_f64_product_to_its_rounding() {
        // y widths 12-16 (a partial block of eight) and 5 (one partial block only).
        let narrow = |order: [usize; 2]| {
            let area = Area {
                x_min: 0.0,
                x_max: 3.0,
                y_min: 0.0,
                y_max: 1.0,
            };
            let s = FitSettings::builder()
                .order(order)
                .knot_spacing(0.5)
                .build()
                .unwrap();
            let mut f = RiskMapFitter::for_area(area, s).unwrap();
            let pts = (0..200u64).map(|k| {
                let p = DVec2::new(3.0 * hash(3 * k), hash(3 * k + 1));
                (p, 10.0 * hash(3 * k + 2))
            });
            f.assemble(pts);
            f
        };
        let cases = [[4, 4], [3, 3], [2, 2], [3, 5], [1, 1], [5, 2]]
            .into_iter()
            .enumerate()
            .map(|(seed, order)| (order, assembled(order, 0.05, 60 + seed as u64).0))
            .chain([([4, 4], narrow([4, 4])), ([2, 3], narrow([2, 3]))]);
        for (order, mut f) in cases {
            assert!(f.single_precision(), "{order:?}");
            let n = f.num_coefficients();
            let mut w = std::mem::take(&mut f.work);
            f.allocate_single(&mut w);
            let x: Vec<f64> = (0..n).map(|i| hash(900 + i as u64) - 0.4).collect();
            let ax: Vec<f64> = x.iter().map(|v| v.abs()).collect();
            let (mut y, mut y32, mut bound) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
            let mut count = 0;
            f.apply(&mut count, &mut w.padded, &x, None, &mut y);
            // H >= 0 entrywise, so H |x| bounds the sums' magnitudes.
            f.apply(&mut count, &mut w.padded, &ax, None, &mut bound);
            // The f64 product that rounds H on the way: the same sums as the DIA
            // product, and every stencil entry rounded into its place.
            f.product_rounding(&mut w, &x);
            for r in 0..n {
                assert!((w.hc[r] - y[r]).abs() <= 1e-12 * bound[r], "{order:?} {r}");
            }
            let nb = f.n2.div_ceil(8);
            let check_h32 = |h32: &[f32]| {
                for (k, &v) in f.dia.iter().enumerate() {
                    let (i, e, j) = (k / (f.ss * f.n2), k / f.n2 % f.ss, k % f.n2);
                    let at = ((i * nb + j / 8) * f.ss + e) * 8 + j % 8;
                    assert_eq!(h32[at], v as f32, "{order:?} entry {k}");
                }
            };
            check_h32(&w.h32);
            // The portable blocks (all of them) give the same.
            let (mut hc, mut h32) = (vec![0.0; n], vec![0.0; w.h32.len()]);
            f.product_rounding_blocks(&w.padded, &mut hc, &mut h32, 0);
            check_h32(&h32);
            for r in 0..n {
                assert!((hc[r] - y[r]).abs() <= 1e-12 * bound[r], "{order:?} {r}");
            }
            f.pad32(&mut w.padded32, &x);
            f.product32_padded(&mut count, &w.h32, &w.padded32, &mut y32);
            for r in 0..n {
                let err = (y32[r] - y[r]).abs();
                assert!(
                    err <= 4e-6 * bound[r] && bound[r] > 0.0,
                    "{order:?} row {r}: {} vs {} (bound {})",
                    y32[r],
                    y[r],
                    bound[r]
                );
            }
            // The scalar kernel gives the same sums (up to the fused rounding).
            let mut ys = vec![0.0; n];
            f.product32::<false>(&w.h32, &w.padded32, &mut ys);
            for r in 0..n {
                assert!((ys[r] - y32[r]).abs() <= 1e-6 * bound[r], "{order:?} {r}");
            }
        }
    }

    #[test]
    fn risk_values_beyond_f32_range_are_fitted_with_f64_products() {
        let (mut f, pts) = assembled([4, 4], 0.1, 90);
        // Risk values ~1e40: H p overflows f32, so the CG takes f64 products.
        f.assemble(pts.iter().map(|&(p, z)| (p, 1e40 * z.abs())));
        let n = f.num_coefficients();
        let mut c = vec![0.0; n];
        let res = f.solve(&mut c);
        assert_eq!(res.status, FitStatus::Converged, "{res:?}");
        let (obj, kkt) = f.objective_and_kkt(&c);
        assert!(
            obj.is_finite() && kkt <= f.settings.kkt_tolerance * 1.001,
            "{kkt}"
        );
        assert!(c.iter().all(|v| v.is_finite() && *v >= 0.0));
    }

    #[test]
    fn sparse_trial_product_equals_the_full_product() {
        for (seed, order) in [[4, 4], [3, 2], [2, 5], [1, 3], [5, 1]]
            .into_iter()
            .enumerate()
        {
            let (mut f, _) = assembled(order, 0.1, 40 + seed as u64);
            let n = f.num_coefficients();
            let mut w = std::mem::take(&mut f.work);
            let c: Vec<f64> = (0..n)
                .map(|i| (hash(100 + i as u64) - 0.3).max(0.0))
                .collect();
            for i in 0..n {
                w.mask[i] = if hash(300 + i as u64) < 0.7 { 1.0 } else { 0.0 };
                w.dir[i] = hash(500 + i as u64) - 0.5;
            }
            let alpha = 0.5;
            let mut count = 0;
            let mut padded = std::mem::take(&mut w.padded);
            let mut hc = vec![0.0; n];
            f.apply(&mut count, &mut padded, &c, None, &mut hc);
            let dfree: Vec<f64> = (0..n).map(|i| w.dir[i] * w.mask[i]).collect();
            let mut hd = vec![0.0; n];
            f.apply(&mut count, &mut padded, &dfree, None, &mut hd);
            w.hc.copy_from_slice(&hc);
            w.hd.copy_from_slice(&hd);
            // The Newton point c + alpha d_F, changed in the first and the last entry
            // (corners: the stencil clipped at the borders; at most
            // SPARSE_TRIAL_FRACTION n = 2 entries here) and by round-off (dropped).
            for i in 0..n {
                w.trial[i] = if w.mask[i] > 0.0 {
                    c[i] + alpha * w.dir[i]
                } else {
                    c[i]
                };
            }
            let tiny = ROUND_OFF;
            w.trial[0] += 0.25;
            w.trial[n - 1] -= 0.125;
            w.trial[n / 3] += 0.1 * tiny;
            assert!(f.sparse_trial_product(&mut w, &c, alpha, tiny));
            assert_eq!(w.delta.len(), 2);
            let mut want = vec![0.0; n];
            let mut trial = w.trial.clone();
            trial[n / 3] -= 0.1 * tiny;
            f.apply(&mut count, &mut padded, &trial, None, &mut want);
            for i in 0..n {
                assert!(
                    (w.htrial[i] - want[i]).abs() <= 1e-10 * (1.0 + want[i].abs()),
                    "order {order:?} row {i}: {} vs {}",
                    w.htrial[i],
                    want[i]
                );
            }
            // Too many changed entries: no result, a product is cheaper.
            for i in 0..n {
                w.trial[i] += 1.0;
            }
            assert!(!f.sparse_trial_product(&mut w, &c, alpha, tiny));
        }
    }
}
