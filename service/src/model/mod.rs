//! The paper's vehicle model (Sec. III-A): a kinematic single-track car.
//!
//! States `x = (x, y, phi, v, delta)` (rear-axle midpoint in m, yaw in rad, speed in
//! m/s, steering angle in rad), controls `u = (a, delta_s)` (acceleration in m/s^2,
//! steering-angle command in rad), eqs. (12)-(16):
//!
//! ```text
//! x' = v cos(phi),  y' = v sin(phi),  phi' = v tan(delta) / L,
//! v' = a,           delta' = (delta_s - delta) / dT
//! ```
//!
//! The integrator is the classical RK4 with `substeps` equal steps per shooting
//! interval; its forward sensitivities are exact (the analytic Jacobians of `f`
//! propagated through the four stages, i.e. the derivative of the discrete map).

/// Number of states.
pub const NX: usize = 5;
/// Number of controls.
pub const NU: usize = 2;
/// States plus controls of one shooting interval.
pub const NXU: usize = NX + NU;

/// A state `(x, y, phi, v, delta)`.
pub type State = [f64; NX];
/// A control `(a, delta_s)`.
pub type Control = [f64; NU];
/// Sensitivity of a state with respect to `(x_k, u_k)`: 5 rows, 7 columns
/// (columns 0..5 the interval's start state, 5..7 its control).
pub type Sens = [[f64; NXU]; NX];

/// Indices of the state components.
pub mod idx {
    /// x position (m).
    pub const X: usize = 0;
    /// y position (m).
    pub const Y: usize = 1;
    /// Yaw angle phi (rad).
    pub const PHI: usize = 2;
    /// Speed v (m/s).
    pub const V: usize = 3;
    /// Steering angle delta (rad).
    pub const DELTA: usize = 4;
    /// Acceleration a (m/s^2), index into a control.
    pub const A: usize = 0;
    /// Steering command delta_s (rad), index into a control.
    pub const DELTA_S: usize = 1;
}

/// The kinematic single-track car with wheelbase `L` and steering latency `dT`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CarModel {
    /// Wheelbase L (m).
    pub wheelbase: f64,
    /// Steering latency dT (s).
    pub steer_latency: f64,
}

/// Identity sensitivity `[I | 0]`.
pub fn sens_identity() -> Sens {
    let mut s = [[0.0; NXU]; NX];
    for (i, row) in s.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    s
}

impl CarModel {
    /// Right-hand side f(x, u).
    pub fn f(&self, x: &State, u: &Control) -> State {
        self.f_sc(x, x[2].sin_cos(), u)
    }

    /// [`CarModel::f`] with `(sin phi, cos phi)` of `x` given (bit-identical).
    #[inline]
    fn f_sc(&self, x: &State, (s, c): (f64, f64), u: &Control) -> State {
        [
            x[3] * c,
            x[3] * s,
            x[3] * tan_steer(x[4]) / self.wheelbase,
            u[0],
            (u[1] - x[4]) / self.steer_latency,
        ]
    }

    /// Jacobians `df/dx` (5x5) and `df/du` (5x2), stored as one 5x7 matrix `[A | B]`.
    pub fn jac(&self, x: &State, u: &Control) -> Sens {
        self.f_jac(x, u).1
    }

    /// One RK4 step of length `h` without sensitivities.
    pub fn rk4_step(&self, x: &State, u: &Control, h: f64) -> State {
        self.rk4_step_sc(x, x[2].sin_cos(), u, h)
    }

    /// [`CarModel::rk4_step`] with `(sin phi, cos phi)` of `x` given (the caller has it
    /// already, e.g. for a running-cost sample at `x`); bit-identical.
    #[inline]
    pub fn rk4_step_sc(&self, x: &State, sc: (f64, f64), u: &Control, h: f64) -> State {
        let phi = x[2];
        let k1 = self.f_sc(x, sc, u);
        let x2 = axpy(x, 0.5 * h, &k1);
        let k2 = self.f_sc(&x2, sin_cos_near(sc, phi, x2[2]), u);
        let x3 = axpy(x, 0.5 * h, &k2);
        let k3 = self.f_sc(&x3, sin_cos_near(sc, phi, x3[2]), u);
        let x4 = axpy(x, h, &k3);
        let k4 = self.f_sc(&x4, sin_cos_near(sc, phi, x4[2]), u);
        let mut out = *x;
        for i in 0..NX {
            out[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        out
    }

    /// `f(x, u)` and its Jacobian `[A | B]` with one `sin_cos` and one `tan` (the
    /// integrators' inner kernel; its `f` equals [`CarModel::f`]).
    #[inline]
    pub fn f_jac(&self, x: &State, u: &Control) -> (State, Sens) {
        self.f_jac_sc(x, x[2].sin_cos(), u)
    }

    /// [`CarModel::f_jac`] with `(sin phi, cos phi)` of `x` given.
    #[inline]
    fn f_jac_sc(&self, x: &State, (s, c): (f64, f64), u: &Control) -> (State, Sens) {
        // the same expressions as `f` (bit-identical results)
        let t = tan_steer(x[4]);
        let l = self.wheelbase;
        let it = 1.0 / self.steer_latency;
        let f = [
            x[3] * c,
            x[3] * s,
            x[3] * t / l,
            u[0],
            (u[1] - x[4]) / self.steer_latency,
        ];
        let mut j = [[0.0; NXU]; NX];
        j[0][2] = -x[3] * s;
        j[0][3] = c;
        j[1][2] = x[3] * c;
        j[1][3] = s;
        j[2][3] = t / l;
        j[2][4] = x[3] * (1.0 + t * t) / l;
        j[3][5] = 1.0;
        j[4][4] = -it;
        j[4][6] = it;
        (f, j)
    }

    /// One RK4 step of length `h` that also propagates the sensitivity `s`
    /// (d state / d (x_k, u_k)) exactly through the four stages.
    pub fn rk4_step_sens(&self, x: &State, s: &Sens, u: &Control, h: f64) -> (State, Sens) {
        self.rk4_step_sens_sc(x, x[2].sin_cos(), s, u, h)
    }

    /// [`CarModel::rk4_step_sens`] with `(sin phi, cos phi)` of `x` given; bit-identical.
    #[inline]
    pub fn rk4_step_sens_sc(
        &self,
        x: &State,
        sc: (f64, f64),
        s: &Sens,
        u: &Control,
        h: f64,
    ) -> (State, Sens) {
        let (mut xo, mut so) = (*x, *s);
        self.rk4_step_sens_in_place(&mut xo, sc, &mut so, u, h);
        (xo, so)
    }

    /// [`CarModel::rk4_step_sens_sc`] on `x` and `s` in place (no 5x7 matrices returned
    /// by value: the integrators' inner loop); bit-identical. Runs its kernel compiled
    /// for AVX2 where the CPU has it ([`avx2`]: wider vectors, the same operations).
    #[inline]
    pub fn rk4_step_sens_in_place(
        &self,
        x: &mut State,
        sc: (f64, f64),
        s: &mut Sens,
        u: &Control,
        h: f64,
    ) {
        #[cfg(target_arch = "x86_64")]
        if avx2() {
            // SAFETY: the CPU has AVX2.
            return unsafe { self.rk4_step_sens_avx2(x, sc, s, u, h) };
        }
        self.rk4_step_sens_kernel(x, sc, s, u, h)
    }

    /// [`CarModel::rk4_step_sens_kernel`] compiled for AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn rk4_step_sens_avx2(
        &self,
        x: &mut State,
        sc: (f64, f64),
        s: &mut Sens,
        u: &Control,
        h: f64,
    ) {
        self.rk4_step_sens_kernel(x, sc, s, u, h)
    }

    /// The body of [`CarModel::rk4_step_sens_in_place`].
    #[inline(always)]
    fn rk4_step_sens_kernel(
        &self,
        x: &mut State,
        sc: (f64, f64),
        s: &mut Sens,
        u: &Control,
        h: f64,
    ) {
        let phi = x[2];
        let (mut k1, mut k2, mut k3, mut k4) = ([0.0; NX], [0.0; NX], [0.0; NX], [0.0; NX]);
        let mut d = [[[0.0; NXU]; NX]; 4];
        let mut ss = [[0.0; NXU]; NX];
        self.stage_sens(x, sc, s, u, &mut k1, &mut d[0]);
        let x2 = axpy(x, 0.5 * h, &k1);
        let sc2 = sin_cos_near(sc, phi, x2[2]);
        saxpy_into(s, 0.5 * h, &d[0], &mut ss);
        self.stage_sens(&x2, sc2, &ss, u, &mut k2, &mut d[1]);
        let x3 = axpy(x, 0.5 * h, &k2);
        let sc3 = sin_cos_near(sc, phi, x3[2]);
        saxpy_into(s, 0.5 * h, &d[1], &mut ss);
        self.stage_sens(&x3, sc3, &ss, u, &mut k3, &mut d[2]);
        let x4 = axpy(x, h, &k3);
        let sc4 = sin_cos_near(sc, phi, x4[2]);
        saxpy_into(s, h, &d[2], &mut ss);
        self.stage_sens(&x4, sc4, &ss, u, &mut k4, &mut d[3]);
        let w = h / 6.0;
        let [d1, d2, d3, d4] = &d;
        for i in 0..NX {
            x[i] += w * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            for c in 0..NXU {
                s[i][c] += w * (d1[i][c] + 2.0 * d2[i][c] + 2.0 * d3[i][c] + d4[i][c]);
            }
        }
    }

    /// One RK4 stage with sensitivities: `k = f(xs, u)` and `dk = A ss + [0 | B]`, using
    /// the sparsity of `A = df/dx`: rows 0, 1 depend on (phi, v), row 2 on (v, delta),
    /// row 3 on nothing, row 4 on delta.
    #[inline(always)]
    fn stage_sens(
        &self,
        xs: &State,
        sc: (f64, f64),
        ss: &Sens,
        u: &Control,
        k: &mut State,
        dk: &mut Sens,
    ) {
        let (f, j) = self.f_jac_sc(xs, sc, u);
        *k = f;
        for c in 0..NXU {
            dk[0][c] = j[0][2] * ss[2][c] + j[0][3] * ss[3][c];
            dk[1][c] = j[1][2] * ss[2][c] + j[1][3] * ss[3][c];
            dk[2][c] = j[2][3] * ss[3][c] + j[2][4] * ss[4][c];
            dk[3][c] = 0.0;
            dk[4][c] = j[4][4] * ss[4][c];
        }
        dk[3][5] += j[3][5];
        dk[4][6] += j[4][6];
    }

    /// Integrates `substeps` RK4 steps over a shooting interval of length `dt`
    /// from `x` with constant control `u`; returns the end state.
    pub fn integrate(&self, x: &State, u: &Control, dt: f64, substeps: usize) -> State {
        let n = substeps.max(1);
        let h = dt / n as f64;
        let mut s = *x;
        for _ in 0..n {
            s = self.rk4_step(&s, u, h);
        }
        s
    }
}

mod interval;

/// Largest `|a - phi|` (rad) for which [`sin_cos_near`] uses its polynomials.
///
/// The truncation errors of the polynomials below are at most `|d|^10 / 11!` (sine,
/// relative) and `|d|^12 / 12!` (cosine minus one, absolute), i.e. below 3e-20 at
/// `|d| = 1/16`: far below one ulp of the result.
pub(crate) const SIN_COS_NEAR_BOUND: f64 = 0.0625;

/// `(sin a, cos a)` from `(s, c) = (sin phi, cos phi)` of a nearby angle `phi`, by the
/// addition theorem with Taylor polynomials of `d = a - phi` (an RK4 stage heading is
/// the step's start heading plus a small increment). Within a few ulps of
/// `a.sin_cos()`; falls back to it for `|d| >` [`SIN_COS_NEAR_BOUND`].
#[inline]
pub(crate) fn sin_cos_near((s, c): (f64, f64), phi: f64, a: f64) -> (f64, f64) {
    let d = a - phi;
    if d.abs() > SIN_COS_NEAR_BOUND {
        return a.sin_cos();
    }
    let d2 = d * d;
    let d4 = d2 * d2;
    // sin d = d (1 - d^2/3! + d^4/5! - d^6/7! + d^8/9!), Estrin's scheme in d^2
    let sp = (1.0 - d2 * (1.0 / 6.0))
        + d4 * ((1.0 / 120.0 - d2 * (1.0 / 5040.0)) + d4 * (1.0 / 362_880.0));
    let sd = d * sp;
    // cos d - 1 = -d^2/2! + d^4/4! - d^6/6! + d^8/8! - d^10/10!
    let cp = (-0.5 + d2 * (1.0 / 24.0))
        + d4 * ((-1.0 / 720.0 + d2 * (1.0 / 40_320.0)) - d4 * (1.0 / 3_628_800.0));
    let cm1 = d2 * cp;
    (s + (c * sd + s * cm1), c + (c * cm1 - s * sd))
}

/// Whether the CPU has AVX2: the integrators' and the risk map's kernels then run
/// compiled for it. Without FMA (Rust never contracts `a * b + c`), so the results are
/// bit-identical to the baseline x86-64 build's, only in wider vectors. The standard
/// library caches the detection (one atomic load).
#[inline(always)]
pub(crate) fn avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Largest `|a|` (rad) for which [`tan_steer`] uses its rational function: pi/4, the
/// interval of the approximation (steering angles are far inside it).
pub(crate) const TAN_STEER_BOUND: f64 = std::f64::consts::FRAC_PI_4;

/// `tan a` for a steering angle: on `|a| <=` [`TAN_STEER_BOUND`] Cephes' rational
/// approximation `a + a z P(z) / Q(z)`, `z = a^2` (S. L. Moshier, Cephes Math Library,
/// `tan.c`, peak relative error 1e-16), within an ulp of libm's `tan` (tested)
/// and cheaper (libm's `tan` saves and restores the rounding mode on every call; four
/// calls per RK4 step made it 5 % of a warm cycle's profile, and this takes 3-5 % off
/// the linearisation and the line search's evaluation); libm beyond.
// the coefficients as Cephes prints them (the compiler rounds them to the same doubles)
#[allow(clippy::excessive_precision)]
#[inline]
pub(crate) fn tan_steer(a: f64) -> f64 {
    if a.is_nan() || a.abs() > TAN_STEER_BOUND {
        return a.tan();
    }
    let z = a * a;
    let p = (-1.309_369_391_813_837_776_46e4 * z + 1.153_516_648_385_874_161_40e6) * z
        - 1.795_652_519_764_848_779_88e7;
    let q = (((z + 1.368_129_634_706_929_546_78e4) * z - 1.320_892_344_402_109_674_47e6) * z
        + 2.500_838_018_233_579_158_39e7)
        * z
        - 5.386_957_559_294_546_298_81e7;
    a + a * (z * p / q)
}

fn axpy(x: &State, a: f64, y: &State) -> State {
    let mut o = *x;
    for i in 0..NX {
        o[i] += a * y[i];
    }
    o
}

/// `o = x + a y` (elementwise, as [`saxpy`]).
#[inline(always)]
fn saxpy_into(x: &Sens, a: f64, y: &Sens, o: &mut Sens) {
    for i in 0..NX {
        for c in 0..NXU {
            o[i][c] = x[i][c] + a * y[i][c];
        }
    }
}

#[cfg(test)]
fn saxpy(x: &Sens, a: f64, y: &Sens) -> Sens {
    let mut o = *x;
    for i in 0..NX {
        for c in 0..NXU {
            o[i][c] += a * y[i][c];
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    fn car() -> CarModel {
        CarModel {
            wheelbase: 2.7,
            steer_latency: 0.1,
        }
    }

    fn integrate_sens(m: &CarModel, x: &State, u: &Control, dt: f64, n: usize) -> (State, Sens) {
        let h = dt / n as f64;
        let mut xs = *x;
        let mut s = sens_identity();
        for _ in 0..n {
            (xs, s) = m.rk4_step_sens(&xs, &s, u, h);
        }
        (xs, s)
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let m = car();
        let x = [1.0, 2.0, 0.7, 12.0, 0.2];
        let u = [-3.0, -0.3];
        let j = m.jac(&x, &u);
        let e = 1e-6;
        for c in 0..NXU {
            let (mut xp, mut xm, mut up, mut um) = (x, x, u, u);
            if c < NX {
                xp[c] += e;
                xm[c] -= e;
            } else {
                up[c - NX] += e;
                um[c - NX] -= e;
            }
            let fp = m.f(&xp, &up);
            let fm = m.f(&xm, &um);
            for i in 0..NX {
                let fd = (fp[i] - fm[i]) / (2.0 * e);
                assert!(
                    (fd - j[i][c]).abs() < 1e-6,
                    "df{i}/d{c}: {fd} vs {}",
                    j[i][c]
                );
            }
        }
    }

    #[test]
    fn fused_f_jac_equals_f_and_jac() {
        let m = car();
        for (x, u) in [
            ([1.0, 2.0, 0.7, 12.0, 0.2], [-3.0, -0.3]),
            ([-5.0, 0.5, -2.9, 0.0, -0.45], [2.0, 0.4]),
        ] {
            let (f, j) = m.f_jac(&x, &u);
            let (f0, j0) = (m.f(&x, &u), m.jac(&x, &u));
            for i in 0..NX {
                assert_eq!(f[i], f0[i]);
                for c in 0..NXU {
                    assert_eq!(j[i][c], j0[i][c]);
                }
            }
        }
    }

    #[test]
    fn rk4_sensitivities_match_finite_differences() {
        let m = car();
        let x = [27.0, 17.0, 3.0, 20.0, 0.1];
        let u = [-6.0, 0.35];
        let (_, s) = integrate_sens(&m, &x, &u, 0.05, 3);
        let e = 1e-6;
        for c in 0..NXU {
            let (mut xp, mut xm, mut up, mut um) = (x, x, u, u);
            if c < NX {
                xp[c] += e;
                xm[c] -= e;
            } else {
                up[c - NX] += e;
                um[c - NX] -= e;
            }
            let fp = m.integrate(&xp, &up, 0.05, 3);
            let fm = m.integrate(&xm, &um, 0.05, 3);
            for i in 0..NX {
                let fd = (fp[i] - fm[i]) / (2.0 * e);
                let tol = 1e-6 * (1.0 + s[i][c].abs());
                assert!(
                    (fd - s[i][c]).abs() < tol,
                    "dF{i}/d{c}: {fd} vs {}",
                    s[i][c]
                );
            }
        }
    }

    #[test]
    fn rk4_is_fourth_order() {
        let m = car();
        // delta starts at delta_s + 0.05 so the latency mode is excited but not stiff
        let x = [0.0, 0.0, 0.3, 15.0, 0.25];
        let u = [-4.0, 0.2];
        let t = 2.0;
        let reference = m.integrate(&x, &u, t, 8192);
        let err = |n: usize| {
            let y = m.integrate(&x, &u, t, n);
            (0..NX)
                .map(|i| (y[i] - reference[i]).abs())
                .fold(0.0, f64::max)
        };
        let (e1, e2, e3) = (err(80), err(160), err(320));
        eprintln!("errors {e1:e} {e2:e} {e3:e}");
        let p1 = (e1 / e2).log2();
        let p2 = (e2 / e3).log2();
        assert!(p1 > 3.7 && p1 < 4.3, "observed order {p1}");
        assert!(p2 > 3.7 && p2 < 4.3, "observed order {p2}");
    }

    /// Deterministic uniform numbers in [0, 1) (xorshift64*).
    /// A state and control over the ranges the RK4 tests cover (positions +-50 m,
    /// headings +-10 rad, speeds 0-30 m/s, steering +-0.5 rad, accelerations +-5 m/s^2).
    fn random_step_input(rng: &mut u64) -> (State, Control) {
        let mut r = || uniform(rng);
        let x = [
            100.0 * r() - 50.0,
            100.0 * r() - 50.0,
            20.0 * r() - 10.0,
            30.0 * r(),
            1.0 * r() - 0.5,
        ];
        (x, [10.0 * r() - 5.0, 1.0 * r() - 0.5])
    }

    fn uniform(state: &mut u64) -> f64 {
        *state ^= *state >> 12;
        *state ^= *state << 25;
        *state ^= *state >> 27;
        (state.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }

    #[test]
    fn sin_cos_near_is_within_few_ulps() {
        let mut rng = 0x9e37_79b9_7f4a_7c15u64;
        let (mut worst_rel, mut worst_abs) = (0.0f64, 0.0f64);
        for i in 0..400_000 {
            let phi = 20.0 * uniform(&mut rng) - 10.0;
            // |d| up to twice the bound (the fallback), mostly small
            let scale = [
                1e-6,
                1e-3,
                0.03,
                SIN_COS_NEAR_BOUND,
                2.0 * SIN_COS_NEAR_BOUND,
            ][i % 5];
            let a = phi + scale * (2.0 * uniform(&mut rng) - 1.0);
            let (s, c) = sin_cos_near(phi.sin_cos(), phi, a);
            let (s0, c0) = a.sin_cos();
            for (v, v0) in [(s, s0), (c, c0)] {
                let e = (v - v0).abs();
                worst_abs = worst_abs.max(e);
                // relative to the result away from its zeros; near them the absolute
                // error counts (below the effect of one ulp of the angle a)
                if v0.abs() > 0.1 {
                    worst_rel = worst_rel.max(e / v0.abs());
                }
            }
        }
        eprintln!("sin_cos_near: max rel error {worst_rel:e}, max abs error {worst_abs:e}");
        assert!(worst_rel <= 4e-16, "max relative error {worst_rel:e}");
        assert!(worst_abs <= 4e-16, "max absolute error {worst_abs:e}");
    }

    #[test]
    fn tan_steer_is_within_an_ulp_of_libm() {
        let mut rng = 0x51ab_2c3d_4e5f_6071u64;
        let mut worst_ulps = 0.0f64;
        let mut n = 0usize;
        for i in 0..1_000_000 {
            // the steering range (+-0.4 rad on the paper's car) densely, the whole
            // interval of the approximation, tiny angles and the libm fallback beyond
            let scale = [0.5, TAN_STEER_BOUND, 1e-3, 1e-9, 3.0][i % 5];
            let a = scale * (2.0 * uniform(&mut rng) - 1.0);
            let (t, t0) = (tan_steer(a), a.tan());
            assert!(t.is_finite(), "tan_steer({a}) = {t}");
            if a.abs() > TAN_STEER_BOUND {
                assert_eq!(t.to_bits(), t0.to_bits(), "beyond the bound: libm at {a}");
                continue;
            }
            // in units of the ulp of libm's result (2^-52 of its binade)
            let ulp = f64::EPSILON * 2f64.powi(t0.abs().log2().floor() as i32);
            let e = (t - t0).abs() / ulp;
            worst_ulps = worst_ulps.max(e);
            n += (e > 0.0) as usize;
            assert_eq!(t.signum(), t0.signum(), "sign at {a}");
        }
        eprintln!("tan_steer: max {worst_ulps} ulp from libm, {n} of 1e6 differ");
        assert!(worst_ulps <= 1.0, "max {worst_ulps} ulp");
        assert_eq!(tan_steer(0.0).to_bits(), 0.0f64.to_bits());
        assert_eq!(tan_steer(-0.0).to_bits(), (-0.0f64).to_bits());
        assert!(tan_steer(f64::NAN).is_nan());
        // odd: the same magnitude on both sides
        for a in [1e-300, 0.1, 0.4, 0.785] {
            assert_eq!(tan_steer(-a), -tan_steer(a));
        }
    }

    /// RK4 step with `sin_cos` at every stage, the reference for the fast step.
    fn rk4_step_sens_reference(
        m: &CarModel,
        x: &State,
        s: &Sens,
        u: &Control,
        h: f64,
    ) -> (State, Sens) {
        let stage = |xs: &State, ss: &Sens| -> (State, Sens) {
            let (k, j) = m.f_jac(xs, u);
            let mut dk = [[0.0; NXU]; NX];
            for i in 0..NX {
                for c in 0..NXU {
                    let mut v = if c >= NX { j[i][c] } else { 0.0 };
                    for r in 0..NX {
                        v += j[i][r] * ss[r][c];
                    }
                    dk[i][c] = v;
                }
            }
            (k, dk)
        };
        let (k1, d1) = stage(x, s);
        let (k2, d2) = stage(&axpy(x, 0.5 * h, &k1), &saxpy(s, 0.5 * h, &d1));
        let (k3, d3) = stage(&axpy(x, 0.5 * h, &k2), &saxpy(s, 0.5 * h, &d2));
        let (k4, d4) = stage(&axpy(x, h, &k3), &saxpy(s, h, &d3));
        let (mut xo, mut so) = (*x, *s);
        for i in 0..NX {
            xo[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            for c in 0..NXU {
                so[i][c] += h / 6.0 * (d1[i][c] + 2.0 * d2[i][c] + 2.0 * d3[i][c] + d4[i][c]);
            }
        }
        (xo, so)
    }

    #[test]
    fn rk4_step_matches_sin_cos_reference() {
        let m = car();
        let mut rng = 0x1234_5678_9abc_def1u64;
        let mut worst = 0.0f64;
        for _ in 0..20_000 {
            let (x, u) = random_step_input(&mut rng);
            let mut r = || uniform(&mut rng);
            // steps up to 0.1 s: heading increments beyond the bound occur too
            let h = 0.1 * r();
            let s0 = sens_identity();
            let (xr, sr) = rk4_step_sens_reference(&m, &x, &s0, &u, h);
            let (xf, sf) = m.rk4_step_sens(&x, &s0, &u, h);
            let xp = m.rk4_step(&x, &u, h);
            for i in 0..NX {
                assert_eq!(xf[i], xp[i], "state of rk4_step and rk4_step_sens differ");
                let scale = x.iter().map(|v| v.abs()).fold(1.0, f64::max);
                worst = worst.max((xf[i] - xr[i]).abs() / scale);
                let sscale = sr.iter().flatten().map(|v| v.abs()).fold(1.0, f64::max);
                for c in 0..NXU {
                    worst = worst.max((sf[i][c] - sr[i][c]).abs() / sscale);
                }
            }
        }
        eprintln!("rk4 fast vs reference: max relative difference {worst:e}");
        assert!(worst <= 1e-14, "max relative difference {worst:e}");
    }

    #[test]
    fn avx2_step_is_bit_identical_to_the_portable_one() {
        let m = car();
        let mut rng = 0x0bad_cafe_1234_5678u64;
        for _ in 0..20_000 {
            let (x, u) = random_step_input(&mut rng);
            let mut r = || uniform(&mut rng);
            let h = 0.1 * r();
            let mut s = sens_identity();
            for row in s.iter_mut() {
                for v in row.iter_mut() {
                    *v += 0.1 * r();
                }
            }
            let sc = x[2].sin_cos();
            let (mut xa, mut sa) = (x, s);
            m.rk4_step_sens_kernel(&mut xa, sc, &mut sa, &u, h);
            let (xb, sb) = m.rk4_step_sens_sc(&x, sc, &s, &u, h);
            let bits = |x: &State, s: &Sens| -> Vec<u64> {
                x.iter()
                    .chain(s.iter().flatten())
                    .map(|v| v.to_bits())
                    .collect()
            };
            assert_eq!(bits(&xa, &sa), bits(&xb, &sb), "at {x:?}, {u:?}, h {h}");
        }
        eprintln!("AVX2 available: {}", avx2());
    }

    #[test]
    fn straight_line_is_exact() {
        let m = car();
        let x = [1.0, -2.0, 0.5, 10.0, 0.0];
        let y = m.integrate(&x, &[0.0, 0.0], 2.0, 3);
        assert!((y[0] - (1.0 + 20.0 * 0.5f64.cos())).abs() < 1e-12);
        assert!((y[1] - (-2.0 + 20.0 * 0.5f64.sin())).abs() < 1e-12);
    }
}
