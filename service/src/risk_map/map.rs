//! The fitted risk map: a tensor-product B-spline, paper eq. (2).

// Index loops mirror the paper's formulas; `!(a > b)` deliberately treats NaN as invalid.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use glam::{DMat2, DVec2};
use riskplan_types::formats::RiskMapFile;
use riskplan_types::scenario::Area;

use super::basis::{BasisDerivatives, BasisValues, KnotVector, MAX_ORDER};
use super::{RiskEval, RiskField};
use crate::error::{Error, Result};

mod lanes;

/// The 4 x 4 transpose of AVX2 rows (shared with the fit's line blocks).
#[cfg(target_arch = "x86_64")]
pub(crate) use lanes::transpose4;

/// `risk(x, y) = sum_i sum_j c_ij B_i^k1(x) B_j^k2(y)` on the area spanned by the knots.
///
/// Coefficients are stored x-index major: `c_ij = coefficients[i * n2 + j]`.
///
/// **Outside the area** the point is clamped to the area (constant continuation): the
/// value is the value at the nearest point of the area and the derivative across a
/// clamped coordinate is zero (so the gradient is zero outside in that direction, and
/// entirely zero beyond a corner). This keeps a planner from exploiting an unknown
/// region outside the map.
///
/// **Evaluation.** With uniform knots in both directions (what the fit builds) the map
/// also keeps a power-form copy: one `k1 x k2` polynomial per knot cell in the cell's
/// local coordinates, rebuilt with every new set of coefficients. [`RiskField::risk`],
/// [`RiskField::value_gradient`] and [`RiskField::eval`] then evaluate by a direct cell
/// lookup and Horner's scheme (no span search, no basis recursion); they agree with
/// the B-spline sums to rounding (~1e-15 relative; tested) and with each other exactly.
/// Other knots use the B-spline sums.
#[derive(Debug, Clone, PartialEq)]
pub struct RiskMap {
    knots_x: KnotVector,
    knots_y: KnotVector,
    coefficients: Vec<f64>,
    power: Option<PowerForm>,
}

/// The power form of a map with uniform knots: cell `(i, j)` (x span `i`, y span `j`)
/// holds `a[q * k1 + p]`, the coefficient of `u^p v^q` with `u = (x - x_i) / h_x`,
/// `v = (y - y_j) / h_y` (the cell's lower-left corner `(x_i, y_j)`); the `k1`
/// coefficients of one power of `v` are adjacent, so [`horner`]'s Horner steps in `v`
/// run on all rows `p` at once (vector instructions).
#[derive(Debug, Clone)]
struct PowerForm {
    k1: usize,
    k2: usize,
    cells: [usize; 2],
    origin: [f64; 2],
    /// The domain's upper ends (m).
    hi: [f64; 2],
    /// `1 / h` per direction (1/m).
    scale: [f64; 2],
    table: Vec<f64>,
    /// All B-spline coefficients are >= 0 (as the fit's are), so the spline is >= 0:
    /// values are clamped at 0 against the power form's rounding (a few 1e-17 below
    /// 0 where the spline is 0).
    nonneg: bool,
    /// Per direction and span: the span's basis functions in power form.
    mx: Vec<[[f64; MAX_ORDER]; MAX_ORDER]>,
    my: Vec<[[f64; MAX_ORDER]; MAX_ORDER]>,
    /// Scratch of [`PowerForm::refill`]: every coefficient row transformed along y.
    ty: Vec<f64>,
}

impl PartialEq for PowerForm {
    /// Derived data: equal knots and coefficients give equal tables (the scratch and
    /// the span matrices are not compared).
    fn eq(&self, o: &Self) -> bool {
        (
            self.k1,
            self.k2,
            self.cells,
            self.origin,
            self.hi,
            self.scale,
            self.nonneg,
        ) == (o.k1, o.k2, o.cells, o.origin, o.hi, o.scale, o.nonneg)
            && self.table == o.table
    }
}

impl PowerForm {
    /// The power form of the spline, or `None` unless both knot vectors are uniform.
    fn build(kx: &KnotVector, ky: &KnotVector, c: &[f64]) -> Option<Self> {
        let (hx, hy) = (kx.uniform_spacing()?, ky.uniform_spacing()?);
        let (k1, k2) = (kx.order(), ky.order());
        let (n1, n2) = (kx.num_basis(), ky.num_basis());
        let cells = [n1 + 1 - k1, n2 + 1 - k2];
        let ((x0, x1), (y0, y1)) = (kx.domain(), ky.domain());
        let mut pf = Self {
            k1,
            k2,
            cells,
            origin: [x0, y0],
            hi: [x1, y1],
            scale: [1.0 / hx, 1.0 / hy],
            table: vec![0.0; cells[0] * cells[1] * k1 * k2],
            nonneg: false,
            mx: (0..cells[0])
                .map(|i| kx.span_power_form(i + k1 - 1, hx))
                .collect(),
            my: (0..cells[1])
                .map(|j| ky.span_power_form(j + k2 - 1, hy))
                .collect(),
            ty: vec![0.0; n1 * cells[1] * k2],
        };
        pf.refill(c);
        Some(pf)
    }

    /// Recomputes the table for new coefficients (same knots); allocates nothing.
    fn refill(&mut self, c: &[f64]) {
        self.nonneg = c.iter().all(|&v| v >= 0.0);
        match (self.k1, self.k2) {
            (4, 4) => self.fill_fast::<4, 4>(c),
            (3, 3) => self.fill_fast::<3, 3>(c),
            (k1, k2) => self.fill(c, k1, k2),
        }
    }

    /// [`Self::fill_rows`] compiled for AVX2 where the CPU has it (a refit's map is
    /// refilled on the fit's thread: ~0.4 ms scalar for the default 0.5 m knots).
    #[inline(always)]
    fn fill_fast<const K1: usize, const K2: usize>(&mut self, c: &[f64]) {
        #[cfg(target_arch = "x86_64")]
        if crate::model::avx2() {
            // SAFETY: the CPU has AVX2.
            return unsafe { self.fill_rows_avx2::<K1, K2>(c) };
        }
        self.fill_rows::<K1, K2>(c)
    }

    /// [`Self::fill_rows`] compiled for AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn fill_rows_avx2<const K1: usize, const K2: usize>(&mut self, c: &[f64]) {
        self.fill_rows::<K1, K2>(c)
    }

    /// [`Self::fill`] for constant orders, each output row of `K2` (then `K1`) numbers
    /// summed as one vector: the same products added in the same order (no fused
    /// multiply-add), so the same bits, in a quarter of the instructions.
    #[inline(always)]
    fn fill_rows<const K1: usize, const K2: usize>(&mut self, c: &[f64]) {
        let [c0, c1] = self.cells;
        let n2 = c1 + K2 - 1;
        let n1 = c0 + K1 - 1;
        let line = c1 * K2;
        for (i, t) in self.ty[..n1 * line].chunks_exact_mut(line).enumerate() {
            let row = &c[i * n2..(i + 1) * n2];
            for (j, (t, m)) in t.chunks_exact_mut(K2).zip(&self.my).enumerate() {
                let mut acc = [0.0; K2];
                for s in 0..K2 {
                    let cs = row[j + s];
                    for q in 0..K2 {
                        acc[q] += cs * m[s][q];
                    }
                }
                t.copy_from_slice(&acc);
            }
        }
        let kk = K1 * K2;
        let cells = self.table[..c0 * c1 * kk].chunks_exact_mut(c1 * kk);
        for (i, (out, m)) in cells.zip(&self.mx).enumerate() {
            let ty: [&[f64]; K1] =
                std::array::from_fn(|r| &self.ty[(i + r) * line..(i + r + 1) * line]);
            for (j, a) in out.chunks_exact_mut(kk).enumerate() {
                for q in 0..K2 {
                    let mut acc = [0.0; K1];
                    for r in 0..K1 {
                        let t = ty[r][j * K2 + q];
                        for p in 0..K1 {
                            acc[p] += m[r][p] * t;
                        }
                    }
                    a[q * K1..(q + 1) * K1].copy_from_slice(&acc);
                }
            }
        }
    }

    /// `ty[i][j][q] = sum_s c[i][j + s] my[j][s][q]` for every coefficient row `i` and
    /// y span `j`, then `a[i][j][p][q] = sum_r mx[i][r][p] ty[i + r][j][q]`.
    #[inline(always)]
    fn fill(&mut self, c: &[f64], k1: usize, k2: usize) {
        let [c0, c1] = self.cells;
        let n2 = c1 + k2 - 1;
        let n1 = c0 + k1 - 1;
        for i in 0..n1 {
            for j in 0..c1 {
                let row = &c[i * n2 + j..i * n2 + j + k2];
                let m = &self.my[j];
                let t = &mut self.ty[(i * c1 + j) * k2..(i * c1 + j + 1) * k2];
                for q in 0..k2 {
                    let mut acc = 0.0;
                    for s in 0..k2 {
                        acc += row[s] * m[s][q];
                    }
                    t[q] = acc;
                }
            }
        }
        let kk = k1 * k2;
        for i in 0..c0 {
            let m = &self.mx[i];
            for j in 0..c1 {
                let a = &mut self.table[(i * c1 + j) * kk..(i * c1 + j + 1) * kk];
                for p in 0..k1 {
                    for q in 0..k2 {
                        let mut acc = 0.0;
                        for r in 0..k1 {
                            acc += m[r][p] * self.ty[((i + r) * c1 + j) * k2 + q];
                        }
                        a[q * k1 + p] = acc;
                    }
                }
            }
        }
    }

    /// The cell index and local coordinate of a (clamped) coordinate `v` in direction `d`.
    #[inline(always)]
    fn locate(&self, d: usize, v: f64) -> (usize, f64) {
        let s = (v - self.origin[d]) * self.scale[d];
        // v is clamped to the domain, so s >= 0 (up to rounding): truncation is floor
        let i = (s.max(0.0) as usize).min(self.cells[d] - 1);
        (i, s - i as f64)
    }

    #[inline(always)]
    fn cell(&self, x: f64, y: f64) -> (&[f64], f64, f64) {
        let (i, u) = self.locate(0, x);
        let (j, v) = self.locate(1, y);
        let kk = self.k1 * self.k2;
        let o = (i * self.cells[1] + j) * kk;
        (&self.table[o..o + kk], u, v)
    }

    /// Value, `d/du`, `d/dv`, `d2/du2`, `d2/dudv`, `d2/dv2` in local coordinates
    /// (derivatives up to order `n`; the others 0). The value is computed the same way
    /// whatever `n`.
    #[inline(always)]
    fn local(&self, a: &[f64], u: f64, v: f64, n: usize) -> [f64; 6] {
        // constant orders let the compiler unroll the loops (the fit's default is 4 x 4)
        match (self.k1, self.k2) {
            (4, 4) => horner(a, 4, 4, u, v, n),
            (3, 3) => horner(a, 3, 3, u, v, n),
            (k1, k2) => horner(a, k1, k2, u, v, n),
        }
    }

    /// Value and derivatives up to order `n` at the clamped point `(x, y)` in map
    /// units; derivative rows across a clamped coordinate zeroed.
    #[inline(always)]
    fn eval(&self, p: DVec2, n: usize) -> [f64; 6] {
        let (lo_x, hi_x) = self.bounds(0);
        let (lo_y, hi_y) = self.bounds(1);
        let (x, out_x) = clamp_to(p.x, lo_x, hi_x);
        let (y, out_y) = clamp_to(p.y, lo_y, hi_y);
        let (a, u, v) = self.cell(x, y);
        let [f, fu, fv, fuu, fuv, fvv] = self.local(a, u, v, n);
        let f = if self.nonneg { f.max(0.0) } else { f };
        let [sx, sy] = [
            if out_x { 0.0 } else { self.scale[0] },
            if out_y { 0.0 } else { self.scale[1] },
        ];
        [
            f,
            fu * sx,
            fv * sy,
            fuu * sx * sx,
            fuv * sx * sy,
            fvv * sy * sy,
        ]
    }

    /// [`PowerForm::eval`] compiled for AVX2 where the CPU has it (bit-identical: the
    /// same operations in wider vectors, see [`crate::model::avx2`]).
    #[inline(always)]
    fn eval_fast<const N: usize>(&self, p: DVec2) -> [f64; 6] {
        #[cfg(target_arch = "x86_64")]
        if crate::model::avx2() {
            // SAFETY: the CPU has AVX2.
            return unsafe { self.eval_avx2::<N>(p) };
        }
        self.eval(p, N)
    }

    /// [`PowerForm::eval`] compiled for AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn eval_avx2<const N: usize>(&self, p: DVec2) -> [f64; 6] {
        self.eval(p, N)
    }

    /// The domain `[lo, hi]` in direction `d` (m).
    #[inline(always)]
    fn bounds(&self, d: usize) -> (f64, f64) {
        (self.origin[d], self.hi[d])
    }
}

/// `v` clamped to `[lo, hi]` (NaN to `lo`), and whether it was outside.
#[inline(always)]
fn clamp_to(v: f64, lo: f64, hi: f64) -> (f64, bool) {
    if v.is_nan() || v < lo {
        (lo, true)
    } else if v > hi {
        (hi, true)
    } else {
        (v, false)
    }
}

/// Horner's scheme for `sum_pq a[q k1 + p] u^p v^q` and its derivatives up to order `n`:
/// `[f, f_u, f_v, f_uu, f_uv, f_vv]`. First Horner in `v` for every row `p` (the rows
/// side by side: independent, vectorised), then in `u` over the rows; the same
/// operations in the same order per row as one row after the other (bit for bit).
#[inline(always)]
fn horner(a: &[f64], k1: usize, k2: usize, u: f64, v: f64, n: usize) -> [f64; 6] {
    // per row p: r, r', r'' in v
    let (mut r0, mut r1, mut r2) = ([0.0; MAX_ORDER], [0.0; MAX_ORDER], [0.0; MAX_ORDER]);
    for q in (0..k2).rev() {
        let col = &a[q * k1..q * k1 + k1];
        for p in 0..k1 {
            if n >= 2 {
                r2[p] = r2[p] * v + 2.0 * r1[p];
            }
            if n >= 1 {
                r1[p] = r1[p] * v + r0[p];
            }
            r0[p] = r0[p] * v + col[p];
        }
    }
    let (mut f, mut fu, mut fv, mut fuu, mut fuv, mut fvv) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    // Horner in u over the rows
    for p in (0..k1).rev() {
        if n >= 2 {
            fuu = fuu * u + 2.0 * fu;
            fuv = fuv * u + fv;
            fvv = fvv * u + r2[p];
        }
        if n >= 1 {
            fu = fu * u + f;
            fv = fv * u + r1[p];
        }
        f = f * u + r0[p];
    }
    [f, fu, fv, fuu, fuv, fvv]
}

impl RiskMap {
    /// A map from knots and `n1 * n2` finite coefficients (x index major).
    pub fn new(knots_x: KnotVector, knots_y: KnotVector, coefficients: Vec<f64>) -> Result<Self> {
        let (n1, n2) = (knots_x.num_basis(), knots_y.num_basis());
        if coefficients.len() != n1 * n2 {
            return Err(Error::InvalidInput(format!(
                "risk map needs {n1} x {n2} = {} coefficients, got {}",
                n1 * n2,
                coefficients.len()
            )));
        }
        if let Some(i) = coefficients.iter().position(|c| !c.is_finite()) {
            return Err(Error::InvalidInput(format!(
                "risk map coefficient ({}, {}) is not finite",
                i / n2,
                i % n2
            )));
        }
        let power = PowerForm::build(&knots_x, &knots_y, &coefficients);
        Ok(Self {
            knots_x,
            knots_y,
            coefficients,
            power,
        })
    }

    /// The same map with (`true`, where the knots allow it) or without its power-form
    /// copy; without it every evaluation goes through the B-spline sums (a reference for
    /// tests and benchmarks).
    pub fn with_power_form(mut self, on: bool) -> Self {
        self.power = if on {
            PowerForm::build(&self.knots_x, &self.knots_y, &self.coefficients)
        } else {
            None
        };
        self
    }

    /// Whether evaluations use the power-form copy (see the type's docs).
    pub fn has_power_form(&self) -> bool {
        self.power.is_some()
    }

    /// The area covered by the knots (m).
    pub fn area(&self) -> Area {
        let (x_min, x_max) = self.knots_x.domain();
        let (y_min, y_max) = self.knots_y.domain();
        Area {
            x_min,
            x_max,
            y_min,
            y_max,
        }
    }

    /// The smallest knot spacing in either direction (m): features narrower than this
    /// are smoothed out, so a quadrature along a path should sample finer than this.
    pub fn knot_spacing(&self) -> f64 {
        self.knots_x.min_spacing().min(self.knots_y.min_spacing())
    }

    /// Orders `[k1, k2]`.
    pub fn order(&self) -> [usize; 2] {
        [self.knots_x.order(), self.knots_y.order()]
    }

    /// Number of coefficients `[n1, n2]`.
    pub fn shape(&self) -> [usize; 2] {
        [self.knots_x.num_basis(), self.knots_y.num_basis()]
    }

    /// Knots in x.
    pub fn knots_x(&self) -> &KnotVector {
        &self.knots_x
    }

    /// Knots in y.
    pub fn knots_y(&self) -> &KnotVector {
        &self.knots_y
    }

    /// Coefficients, x index major.
    pub fn coefficients(&self) -> &[f64] {
        &self.coefficients
    }

    /// Coefficient `c_ij`.
    pub fn coefficient(&self, i: usize, j: usize) -> f64 {
        self.coefficients[i * self.knots_y.num_basis() + j]
    }

    /// Replace the coefficients (same layout), e.g. after a refit.
    pub fn set_coefficients(&mut self, coefficients: &[f64]) -> Result<()> {
        if coefficients.len() != self.coefficients.len() {
            return Err(Error::InvalidInput(format!(
                "expected {} coefficients, got {}",
                self.coefficients.len(),
                coefficients.len()
            )));
        }
        if coefficients.iter().any(|c| !c.is_finite()) {
            return Err(Error::InvalidInput("non-finite coefficient".into()));
        }
        self.coefficients.copy_from_slice(coefficients);
        if let Some(pf) = self.power.as_mut() {
            pf.refill(&self.coefficients);
        }
        Ok(())
    }

    /// The `risk-map/1` file of this map: `lambda` of the fit and `fit`, the free-form
    /// record of the fit (`null` if none; [`RiskMap::to_file`] writes a
    /// [`FitResult`](super::FitResult)); `area` is the knot domain.
    pub(crate) fn to_file_with(&self, lambda: f64, fit: serde_json::Value) -> RiskMapFile {
        RiskMapFile::from_flat(
            self.order(),
            self.knots_x.knots().to_vec(),
            self.knots_y.knots().to_vec(),
            &self.coefficients,
            lambda,
            fit,
            Some(self.area()),
        )
    }

    /// A map from a `risk-map/1` file, validated (orders, clamped knots, an n1 x n2
    /// table of finite coefficients). The map's area is the knot domain; a recorded
    /// `area` must agree with it (to 1e-9 m).
    pub fn from_file(file: &RiskMapFile) -> Result<Self> {
        let [k1, k2] = file.order;
        let kx = KnotVector::new(file.knots_x.clone(), k1)
            .map_err(|e| Error::InvalidInput(format!("risk map knots_x: {e}")))?;
        let ky = KnotVector::new(file.knots_y.clone(), k2)
            .map_err(|e| Error::InvalidInput(format!("risk map knots_y: {e}")))?;
        let (n1, n2) = (kx.num_basis(), ky.num_basis());
        if file.coefficients.len() != n1 || file.coefficients.iter().any(|r| r.len() != n2) {
            return Err(Error::InvalidInput(format!(
                "risk map coefficients must be {n1} rows (x) by {n2} columns (y) for these knots"
            )));
        }
        let map = Self::new(kx, ky, file.coefficients.concat())?;
        if let Some(a) = file.area {
            let b = map.area();
            let off = [
                a.x_min - b.x_min,
                a.x_max - b.x_max,
                a.y_min - b.y_min,
                a.y_max - b.y_max,
            ];
            if off.iter().any(|d| !(d.abs() <= 1e-9)) {
                return Err(Error::InvalidInput(format!(
                    "risk map area {a:?} differs from the knots' domain {b:?}"
                )));
            }
        }
        Ok(map)
    }

    /// Clamp `v` to the knot domain; `true` if it was outside.
    fn clamp(kv: &KnotVector, v: f64) -> (f64, bool) {
        let (a, b) = kv.domain();
        clamp_to(v, a, b)
    }

    /// Index of the first coefficient of the active block for spans `(sx, sy)`.
    fn block_start(&self, sx: usize, sy: usize) -> (usize, usize) {
        (sx + 1 - self.knots_x.order(), sy + 1 - self.knots_y.order())
    }
}

impl RiskMap {
    /// The basis rows `0..=n` in x and y at the clamped point (derivative rows of a
    /// clamped coordinate zeroed) and the first coefficient of the active block.
    fn basis_at(&self, p: DVec2, n: usize) -> (BasisDerivatives, BasisDerivatives, usize, usize) {
        let (x, out_x) = Self::clamp(&self.knots_x, p.x);
        let (y, out_y) = Self::clamp(&self.knots_y, p.y);
        let (sx, sy) = (self.knots_x.find_span(x), self.knots_y.find_span(y));
        let mut dx: BasisDerivatives = [[0.0; MAX_ORDER]; 3];
        let mut dy: BasisDerivatives = [[0.0; MAX_ORDER]; 3];
        self.knots_x.basis_derivatives_upto(x, sx, n, &mut dx);
        self.knots_y.basis_derivatives_upto(y, sy, n, &mut dy);
        if out_x {
            dx[1] = [0.0; MAX_ORDER];
            dx[2] = [0.0; MAX_ORDER];
        }
        if out_y {
            dy[1] = [0.0; MAX_ORDER];
            dy[2] = [0.0; MAX_ORDER];
        }
        let (i0, j0) = self.block_start(sx, sy);
        (dx, dy, i0, j0)
    }
}

impl RiskField for RiskMap {
    fn value_gradient(&self, p: DVec2) -> (f64, DVec2) {
        if let Some(pf) = &self.power {
            let e = pf.eval_fast::<1>(p);
            return (e[0], DVec2::new(e[1], e[2]));
        }
        let (dx, dy, i0, j0) = self.basis_at(p, 1);
        let (k1, k2, n2) = (
            self.knots_x.order(),
            self.knots_y.order(),
            self.knots_y.num_basis(),
        );
        // The same sums, in the same order, as `eval` (bit-identical value and gradient).
        let (mut v, mut gx, mut gy) = (0.0, 0.0, 0.0);
        for a in 0..k1 {
            let row = &self.coefficients[(i0 + a) * n2 + j0..(i0 + a) * n2 + j0 + k2];
            let (mut s0, mut s1) = (0.0, 0.0);
            for (b, &c) in row.iter().enumerate() {
                s0 += c * dy[0][b];
                s1 += c * dy[1][b];
            }
            v += dx[0][a] * s0;
            gx += dx[1][a] * s0;
            gy += dx[0][a] * s1;
        }
        (v, DVec2::new(gx, gy))
    }

    #[inline]
    fn risk_many(&self, pts: &[DVec2], out: &mut [f64]) {
        match &self.power {
            Some(pf) => pf.values_many(pts, out),
            None => pts.iter().zip(out).for_each(|(&p, o)| *o = self.risk(p)),
        }
    }

    #[inline]
    fn value_gradient_many(&self, pts: &[DVec2], out: &mut [(f64, DVec2)]) {
        match &self.power {
            Some(pf) => pf.value_gradients_many(pts, out),
            None => pts
                .iter()
                .zip(out)
                .for_each(|(&p, o)| *o = self.value_gradient(p)),
        }
    }

    fn risk(&self, p: DVec2) -> f64 {
        if let Some(pf) = &self.power {
            // the value alone gains nothing from AVX2 (measured: the extra call costs more)
            return pf.eval(p, 0)[0];
        }
        let (x, _) = Self::clamp(&self.knots_x, p.x);
        let (y, _) = Self::clamp(&self.knots_y, p.y);
        let (sx, sy) = (self.knots_x.find_span(x), self.knots_y.find_span(y));
        let mut bx: BasisValues = [0.0; MAX_ORDER];
        let mut by: BasisValues = [0.0; MAX_ORDER];
        self.knots_x.basis(x, sx, &mut bx);
        self.knots_y.basis(y, sy, &mut by);
        let (i0, j0) = self.block_start(sx, sy);
        let (k1, k2, n2) = (
            self.knots_x.order(),
            self.knots_y.order(),
            self.knots_y.num_basis(),
        );
        let mut value = 0.0;
        for (a, &wx) in bx.iter().enumerate().take(k1) {
            let row = &self.coefficients[(i0 + a) * n2 + j0..(i0 + a) * n2 + j0 + k2];
            let s: f64 = row.iter().zip(&by[..k2]).map(|(c, w)| c * w).sum();
            value += wx * s;
        }
        value
    }

    fn eval(&self, p: DVec2) -> RiskEval {
        if let Some(pf) = &self.power {
            let [v, gx, gy, hxx, hxy, hyy] = pf.eval_fast::<2>(p);
            return RiskEval {
                value: v,
                grad: DVec2::new(gx, gy),
                hess: DMat2::from_cols(DVec2::new(hxx, hxy), DVec2::new(hxy, hyy)),
            };
        }
        let (dx, dy, i0, j0) = self.basis_at(p, 2);
        let (k1, k2, n2) = (
            self.knots_x.order(),
            self.knots_y.order(),
            self.knots_y.num_basis(),
        );
        // s[d] = sum_j c_ij d^d B_j(y) for each row i, then combine with the x basis.
        let (mut v, mut gx, mut gy, mut hxx, mut hxy, mut hyy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        for a in 0..k1 {
            let row = &self.coefficients[(i0 + a) * n2 + j0..(i0 + a) * n2 + j0 + k2];
            let (mut s0, mut s1, mut s2) = (0.0, 0.0, 0.0);
            for (b, &c) in row.iter().enumerate() {
                s0 += c * dy[0][b];
                s1 += c * dy[1][b];
                s2 += c * dy[2][b];
            }
            v += dx[0][a] * s0;
            gx += dx[1][a] * s0;
            gy += dx[0][a] * s1;
            hxx += dx[2][a] * s0;
            hxy += dx[1][a] * s1;
            hyy += dx[0][a] * s2;
        }
        RiskEval {
            value: v,
            grad: DVec2::new(gx, gy),
            hess: DMat2::from_cols(DVec2::new(hxx, hxy), DVec2::new(hxy, hyy)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(super) fn pseudo_random(seed: &mut u64) -> f64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64) / ((1u64 << 53) as f64)
    }

    fn test_map(k1: usize, k2: usize) -> RiskMap {
        let kx = KnotVector::uniform(-3.0, 4.0, 0.9, k1).unwrap();
        let ky = KnotVector::new(
            [vec![-1.0; k2], vec![-0.2, 0.5, 0.6, 1.7], vec![2.5; k2]].concat(),
            k2,
        )
        .unwrap();
        let mut seed = 7;
        let n = kx.num_basis() * ky.num_basis();
        let c = (0..n).map(|_| 10.0 * pseudo_random(&mut seed)).collect();
        RiskMap::new(kx, ky, c).unwrap()
    }

    /// The constant-order refill (vector rows, AVX2 where the CPU has it, and its
    /// portable twin) gives the generic loop's table bit for bit, on a refit's new
    /// coefficients (zeros and negative ones among them) too.
    #[test]
    fn constant_order_refill_equals_the_generic_fill_bit_for_bit() {
        fn check<const K: usize>() {
            let mut map = uniform_map(K, K);
            let mut seed = 5;
            let c: Vec<f64> = (0..map.coefficients.len())
                .map(|i| {
                    let r = 50.0 * pseudo_random(&mut seed) - 1.0;
                    if i % 7 == 0 { 0.0 } else { r }
                })
                .collect();
            map.set_coefficients(&c).unwrap();
            let pf = map.power.as_mut().unwrap();
            let fast = pf.table.clone();
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            pf.table.fill(f64::NAN);
            pf.fill(&c, K, K);
            let generic = pf.table.clone();
            assert!(generic.iter().all(|v| v.is_finite()));
            assert_eq!(bits(&fast), bits(&generic), "order {K}");
            pf.table.fill(f64::NAN);
            pf.fill_rows::<K, K>(&c);
            assert_eq!(bits(&pf.table), bits(&generic), "order {K}");
        }
        check::<4>();
        check::<3>();
    }

    /// As [`test_map`] with uniform knots in both directions (the power form is used).
    fn uniform_map(k1: usize, k2: usize) -> RiskMap {
        let kx = KnotVector::uniform(-3.0, 4.0, 0.9, k1).unwrap();
        let ky = KnotVector::uniform(-1.0, 2.5, 0.6, k2).unwrap();
        let mut seed = 11;
        let n = kx.num_basis() * ky.num_basis();
        let c = (0..n).map(|_| 10.0 * pseudo_random(&mut seed)).collect();
        let map = RiskMap::new(kx, ky, c).unwrap();
        assert!(map.power.is_some());
        map
    }

    #[test]
    fn power_form_agrees_with_the_b_spline_sums() {
        for k1 in 1..=5 {
            for k2 in 1..=5 {
                let map = uniform_map(k1, k2);
                let spline = RiskMap {
                    power: None,
                    ..map.clone()
                };
                let mut seed = 5;
                for m in 0..600 {
                    let p = if m == 0 {
                        DVec2::new(f64::NAN, 0.3)
                    } else {
                        DVec2::new(
                            -3.5 + 8.0 * pseudo_random(&mut seed),
                            -1.5 + 4.5 * pseudo_random(&mut seed),
                        )
                    };
                    let (a, b) = (map.eval(p), spline.eval(p));
                    let at = format!("order ({k1}, {k2}) at {p:?}: {a:?} vs {b:?}");
                    // coefficients up to 10, knot spacing 0.6-0.9 m
                    assert!((a.value - b.value).abs() <= 1e-12, "{at}");
                    assert!((a.value - map.risk(p)).abs() == 0.0, "{at}");
                    assert!((a.grad - b.grad).length() <= 1e-10, "{at}");
                    let dh = (a.hess - b.hess).to_cols_array();
                    assert!(dh.iter().all(|d| d.abs() <= 1e-9), "{at}");
                    // clamped coordinates: exactly zero derivatives on both paths
                    assert_eq!(a.grad.x == 0.0, b.grad.x == 0.0, "{at}");
                    assert_eq!(a.grad.y == 0.0, b.grad.y == 0.0, "{at}");
                }
                // a refit (same knots) rebuilds the power form
                let c2: Vec<f64> = map.coefficients().iter().map(|c| 1.0 - c).collect();
                let (mut m2, mut s2) = (map.clone(), spline.clone());
                m2.set_coefficients(&c2).unwrap();
                s2.set_coefficients(&c2).unwrap();
                s2.power = None;
                let p = DVec2::new(0.37, 0.81);
                assert!((m2.risk(p) - s2.risk(p)).abs() <= 1e-12);
            }
        }
    }

    /// Horner's scheme one row after the other (rows `p`, then `v` within a row).
    fn horner_row_by_row(a: &[f64], k1: usize, k2: usize, u: f64, v: f64) -> [f64; 6] {
        let (mut f, mut fu, mut fv, mut fuu, mut fuv, mut fvv) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        for p in (0..k1).rev() {
            let (mut r0, mut r1, mut r2) = (0.0, 0.0, 0.0);
            for q in (0..k2).rev() {
                r2 = r2 * v + 2.0 * r1;
                r1 = r1 * v + r0;
                r0 = r0 * v + a[q * k1 + p];
            }
            fuu = fuu * u + 2.0 * fu;
            fuv = fuv * u + fv;
            fvv = fvv * u + r2;
            fu = fu * u + f;
            fv = fv * u + r1;
            f = f * u + r0;
        }
        [f, fu, fv, fuu, fuv, fvv]
    }

    #[test]
    fn horner_is_bit_identical_to_row_by_row() {
        let mut seed = 9;
        for (k1, k2) in [(4, 4), (3, 3), (2, 5), (5, 1), (8, 8)] {
            for _ in 0..500 {
                let a: Vec<f64> = (0..k1 * k2)
                    .map(|_| 20.0 * pseudo_random(&mut seed) - 10.0)
                    .collect();
                let (u, v) = (pseudo_random(&mut seed), pseudo_random(&mut seed));
                let r = horner_row_by_row(&a, k1, k2, u, v);
                for n in 0..=2 {
                    let h = horner(&a, k1, k2, u, v, n);
                    // derivatives above n are not computed; the value always is
                    for d in 0..6 {
                        let order = [0, 1, 1, 2, 2, 2][d];
                        if order <= n {
                            assert_eq!(h[d].to_bits(), r[d].to_bits(), "({k1}, {k2}) n {n} d {d}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn avx2_evaluation_is_bit_identical_to_the_portable_one() {
        for (k1, k2) in [(4, 4), (3, 3), (2, 5)] {
            let map = uniform_map(k1, k2);
            let pf = map.power.as_ref().unwrap();
            let mut seed = 13;
            for _ in 0..2000 {
                let p = DVec2::new(
                    -3.5 + 8.0 * pseudo_random(&mut seed),
                    -1.5 + 4.5 * pseudo_random(&mut seed),
                );
                let bits = |e: [f64; 6]| e.map(f64::to_bits);
                assert_eq!(bits(pf.eval_fast::<0>(p)), bits(pf.eval(p, 0)), "{p}");
                assert_eq!(bits(pf.eval_fast::<1>(p)), bits(pf.eval(p, 1)), "{p}");
                assert_eq!(bits(pf.eval_fast::<2>(p)), bits(pf.eval(p, 2)), "{p}");
            }
        }
    }

    #[test]
    fn value_gradient_is_bit_identical_to_eval() {
        for k1 in 1..=5 {
            for k2 in 1..=5 {
                for map in [test_map(k1, k2), uniform_map(k1, k2)] {
                    value_gradient_equals_eval(&map, k1, k2);
                }
            }
        }
    }

    fn value_gradient_equals_eval(map: &RiskMap, k1: usize, k2: usize) {
        let mut seed = 5;
        for _ in 0..400 {
            let p = DVec2::new(
                -3.5 + 8.0 * pseudo_random(&mut seed),
                -1.5 + 4.5 * pseudo_random(&mut seed),
            );
            let e = map.eval(p);
            let (v, g) = map.value_gradient(p);
            assert_eq!(
                (v.to_bits(), g.x.to_bits(), g.y.to_bits()),
                (e.value.to_bits(), e.grad.x.to_bits(), e.grad.y.to_bits()),
                "order ({k1}, {k2}) at {p:?}"
            );
        }
    }

    /// Direct evaluation of eq. (2) with all basis functions.
    fn direct(map: &RiskMap, p: DVec2) -> f64 {
        let [n1, n2] = map.shape();
        let mut v = 0.0;
        let (sx, sy) = (map.knots_x.find_span(p.x), map.knots_y.find_span(p.y));
        let mut bx = [0.0; MAX_ORDER];
        let mut by = [0.0; MAX_ORDER];
        map.knots_x.basis(p.x, sx, &mut bx);
        map.knots_y.basis(p.y, sy, &mut by);
        for i in 0..n1 {
            for j in 0..n2 {
                let a = i as isize - (sx + 1 - map.order()[0]) as isize;
                let b = j as isize - (sy + 1 - map.order()[1]) as isize;
                if (0..map.order()[0] as isize).contains(&a)
                    && (0..map.order()[1] as isize).contains(&b)
                {
                    v += map.coefficient(i, j) * bx[a as usize] * by[b as usize];
                }
            }
        }
        v
    }

    #[test]
    fn value_gradient_hessian_match_finite_differences() {
        for (k1, k2) in [(4, 4), (3, 5), (2, 4), (6, 3)] {
            let map = test_map(k1, k2);
            let mut seed = 3;
            for _ in 0..300 {
                let p = DVec2::new(
                    -3.0 + 7.0 * pseudo_random(&mut seed),
                    -1.0 + 3.5 * pseudo_random(&mut seed),
                );
                let e = map.eval(p);
                assert!((e.value - map.risk(p)).abs() < 1e-12);
                assert!((e.value - direct(&map, p)).abs() < 1e-12);
                let h = 1e-5;
                let (ex, ey) = (DVec2::X * h, DVec2::Y * h);
                let fd_gx = (map.risk(p + ex) - map.risk(p - ex)) / (2.0 * h);
                let fd_gy = (map.risk(p + ey) - map.risk(p - ey)) / (2.0 * h);
                let tol = 1e-5 * (1.0 + e.grad.length());
                assert!(
                    (e.grad - DVec2::new(fd_gx, fd_gy)).length() < tol,
                    "{k1},{k2} at {p}"
                );
                let gxp = map.eval(p + ex).grad;
                let gxm = map.eval(p - ex).grad;
                let gyp = map.eval(p + ey).grad;
                let gym = map.eval(p - ey).grad;
                let hx = (gxp - gxm) / (2.0 * h);
                let hy = (gyp - gym) / (2.0 * h);
                let tol = 1e-4 * (1.0 + e.hess.col(0).length() + e.hess.col(1).length());
                // Only the order >= 3 directions are C1 in the gradient.
                if k1 >= 3 && k2 >= 3 {
                    assert!(
                        (e.hess.col(0) - hx).length() < tol,
                        "{k1},{k2} at {p}: {:?} vs {hx}",
                        e.hess
                    );
                    assert!((e.hess.col(1) - hy).length() < tol);
                }
                assert_eq!(e.hess.col(0).y, e.hess.col(1).x);
            }
        }
    }

    #[test]
    fn outside_the_area_is_clamped_with_zero_normal_derivative() {
        let map = test_map(4, 4);
        let inside = DVec2::new(4.0, 1.0);
        let outside = DVec2::new(9.0, 1.0);
        let (ei, eo) = (map.eval(inside), map.eval(outside));
        assert!((ei.value - eo.value).abs() < 1e-12);
        assert_eq!(eo.grad.x, 0.0);
        assert!((eo.grad.y - ei.grad.y).abs() < 1e-12);
        assert_eq!(eo.hess.col(0), DVec2::ZERO);
        let corner = map.eval(DVec2::new(-10.0, -10.0));
        assert_eq!(corner.grad, DVec2::ZERO);
        assert!((corner.value - map.risk(DVec2::new(-3.0, -1.0))).abs() < 1e-12);
        assert!(map.eval(DVec2::new(f64::NAN, 0.0)).value.is_finite());
    }

    #[test]
    fn file_round_trip() {
        let map = test_map(4, 3);
        let file = map.to_file(0.1, None);
        file.validate().unwrap();
        let text = file.to_json_string_pretty().unwrap();
        let back = RiskMap::from_file(&RiskMapFile::from_json_str(&text).unwrap()).unwrap();
        assert_eq!(back, map);
        let mut bad = file.clone();
        bad.coefficients[0].pop();
        assert!(RiskMap::from_file(&bad).is_err());
        let mut bad = file.clone();
        bad.knots_x[1] = 7.0;
        assert!(RiskMap::from_file(&bad).is_err());
        let mut bad = file;
        if let Some(a) = bad.area.as_mut() {
            a.x_max += 1.0;
        }
        assert!(RiskMap::from_file(&bad).is_err());
    }

    #[test]
    fn map_accessors() {
        let map = test_map(4, 3);
        let a = map.area();
        assert_eq!((a.x_min, a.x_max, a.y_min, a.y_max), (-3.0, 4.0, -1.0, 2.5));
        assert!((map.knot_spacing() - 0.1).abs() < 1e-12);
        assert!(RiskMap::new(map.knots_x().clone(), map.knots_y().clone(), vec![0.0; 3]).is_err());
    }
}
