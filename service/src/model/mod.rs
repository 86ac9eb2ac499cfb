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
            x[3] * x[4].tan() / self.wheelbase,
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
        let t = x[4].tan();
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
        // dk/dp = A ss + [0 | B], using the sparsity of A = df/dx: rows 0, 1 depend on
        // (phi, v), row 2 on (v, delta), row 3 on nothing, row 4 on delta
        let stage = |xs: &State, sc: (f64, f64), ss: &Sens| -> (State, Sens) {
            let (k, j) = self.f_jac_sc(xs, sc, u);
            let mut dk = [[0.0; NXU]; NX];
            for c in 0..NXU {
                dk[0][c] = j[0][2] * ss[2][c] + j[0][3] * ss[3][c];
                dk[1][c] = j[1][2] * ss[2][c] + j[1][3] * ss[3][c];
                dk[2][c] = j[2][3] * ss[3][c] + j[2][4] * ss[4][c];
                dk[4][c] = j[4][4] * ss[4][c];
            }
            dk[3][5] += j[3][5];
            dk[4][6] += j[4][6];
            (k, dk)
        };
        let phi = x[2];
        let (k1, d1) = stage(x, sc, s);
        let x2 = axpy(x, 0.5 * h, &k1);
        let sc2 = sin_cos_near(sc, phi, x2[2]);
        let (k2, d2) = stage(&x2, sc2, &saxpy(s, 0.5 * h, &d1));
        let x3 = axpy(x, 0.5 * h, &k2);
        let sc3 = sin_cos_near(sc, phi, x3[2]);
        let (k3, d3) = stage(&x3, sc3, &saxpy(s, 0.5 * h, &d2));
        let x4 = axpy(x, h, &k3);
        let sc4 = sin_cos_near(sc, phi, x4[2]);
        let (k4, d4) = stage(&x4, sc4, &saxpy(s, h, &d3));
        let mut xo = *x;
        let mut so = *s;
        let w = h / 6.0;
        for i in 0..NX {
            xo[i] += w * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            for c in 0..NXU {
                so[i][c] += w * (d1[i][c] + 2.0 * d2[i][c] + 2.0 * d3[i][c] + d4[i][c]);
            }
        }
        (xo, so)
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

fn axpy(x: &State, a: f64, y: &State) -> State {
    let mut o = *x;
    for i in 0..NX {
        o[i] += a * y[i];
    }
    o
}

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
            let mut r = || uniform(&mut rng);
            let x = [
                100.0 * r() - 50.0,
                100.0 * r() - 50.0,
                20.0 * r() - 10.0,
                30.0 * r(),
                1.0 * r() - 0.5,
            ];
            let u = [10.0 * r() - 5.0, 1.0 * r() - 0.5];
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
    fn straight_line_is_exact() {
        let m = car();
        let x = [1.0, -2.0, 0.5, 10.0, 0.0];
        let y = m.integrate(&x, &[0.0, 0.0], 2.0, 3);
        assert!((y[0] - (1.0 + 20.0 * 0.5f64.cos())).abs() < 1e-12);
        assert!((y[1] - (-2.0 + 20.0 * 0.5f64.sin())).abs() < 1e-12);
    }
}
