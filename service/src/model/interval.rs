//! The RK4 step with sensitivities on a shooting interval's own sensitivity: the
//! entries that stay fixed are skipped.
//!
//! Propagated from `[I | 0]` by the car's dynamics, an interval's sensitivity keeps
//! columns 0 and 1 (d / d(x_k, y_k)) at the identity's, and column 2 (d / d phi_k) at
//! it in rows 2-4: no stage derivative reaches them (`A` couples rows 0 and 1 only
//! to phi and v, phi to v and delta; v and delta to nothing else). The general step
//! computes these entries as `e + a (+-0)` = `e` (products of finite Jacobian entries
//! with the zeros of the other rows), so skipping them changes no bit; the other 22
//! of the 35 entries are computed by the general step's expressions, in 4-wide
//! vectors (columns 3-6) and two scalars (rows 0, 1 of column 2). Tested bit for bit
//! against [`CarModel::rk4_step_sens_in_place`].

use super::{CarModel, Control, NX, NXU, Sens, State, avx2, axpy, sin_cos_near};

/// The first column computed in all rows (columns 3..7); rows 0 and 1 also column 2.
const C0: usize = 3;

impl CarModel {
    /// [`CarModel::rk4_step_sens_in_place`] on a shooting interval's sensitivity,
    /// bit for bit, skipping 13 of the 35 entries. `structured` is true at the interval's start
    /// (`s` = [`super::sens_identity`]) and says whether `s` still has the structure
    /// this step relies on: after a stage Jacobian that was not finite (NaN or
    /// overflowing states) the step is made by the general kernel and `structured`
    /// becomes false, and so are the interval's further steps.
    #[inline]
    pub fn rk4_step_sens_interval(
        &self,
        x: &mut State,
        sc: (f64, f64),
        s: &mut Sens,
        u: &Control,
        h: f64,
        structured: &mut bool,
    ) {
        if *structured {
            let (x0, s0) = (*x, *s);
            #[cfg(target_arch = "x86_64")]
            if avx2() {
                // SAFETY: the CPU has AVX2.
                if unsafe { self.interval_step_avx2(x, sc, s, u, h) } {
                    return;
                }
            } else if self.interval_step_kernel(x, sc, s, u, h) {
                return;
            }
            #[cfg(not(target_arch = "x86_64"))]
            if self.interval_step_kernel(x, sc, s, u, h) {
                return;
            }
            (*x, *s) = (x0, s0);
            *structured = false;
        }
        self.rk4_step_sens_in_place(x, sc, s, u, h);
    }

    /// [`CarModel::interval_step_kernel`] compiled for AVX2 (bit-identical, see
    /// [`avx2`]).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn interval_step_avx2(
        &self,
        x: &mut State,
        sc: (f64, f64),
        s: &mut Sens,
        u: &Control,
        h: f64,
    ) -> bool {
        self.interval_step_kernel(x, sc, s, u, h)
    }

    /// `rk4_step_sens_kernel` on the computed entries; false if a stage's Jacobian
    /// entries were not all finite (`x` and `s` are then partly updated).
    #[inline(always)]
    fn interval_step_kernel(
        &self,
        x: &mut State,
        sc: (f64, f64),
        s: &mut Sens,
        u: &Control,
        h: f64,
    ) -> bool {
        let phi = x[2];
        let (mut k1, mut k2, mut k3, mut k4) = ([0.0; NX], [0.0; NX], [0.0; NX], [0.0; NX]);
        let mut d = [[[0.0; NXU]; NX]; 4];
        // the skipped entries of the stage sensitivities are those of `s`
        let mut ss = *s;
        let mut finite = self.interval_stage(x, sc, s, u, &mut k1, &mut d[0]);
        let x2 = axpy(x, 0.5 * h, &k1);
        let sc2 = sin_cos_near(sc, phi, x2[2]);
        interval_saxpy(s, 0.5 * h, &d[0], &mut ss);
        finite &= self.interval_stage(&x2, sc2, &ss, u, &mut k2, &mut d[1]);
        let x3 = axpy(x, 0.5 * h, &k2);
        let sc3 = sin_cos_near(sc, phi, x3[2]);
        interval_saxpy(s, 0.5 * h, &d[1], &mut ss);
        finite &= self.interval_stage(&x3, sc3, &ss, u, &mut k3, &mut d[2]);
        let x4 = axpy(x, h, &k3);
        let sc4 = sin_cos_near(sc, phi, x4[2]);
        interval_saxpy(s, h, &d[2], &mut ss);
        finite &= self.interval_stage(&x4, sc4, &ss, u, &mut k4, &mut d[3]);
        let w = h / 6.0;
        let [d1, d2, d3, d4] = &d;
        for i in 0..NX {
            x[i] += w * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            for c in C0..NXU {
                s[i][c] += w * (d1[i][c] + 2.0 * d2[i][c] + 2.0 * d3[i][c] + d4[i][c]);
            }
        }
        for i in 0..2 {
            let c = 2;
            s[i][c] += w * (d1[i][c] + 2.0 * d2[i][c] + 2.0 * d3[i][c] + d4[i][c]);
        }
        finite
    }

    /// `stage_sens` on the computed entries; whether the Jacobian entries that
    /// multiply the skipped ones are finite.
    #[inline(always)]
    fn interval_stage(
        &self,
        xs: &State,
        sc: (f64, f64),
        ss: &Sens,
        u: &Control,
        k: &mut State,
        dk: &mut Sens,
    ) -> bool {
        let (f, j) = self.f_jac_sc(xs, sc, u);
        *k = f;
        for c in C0..NXU {
            dk[0][c] = j[0][2] * ss[2][c] + j[0][3] * ss[3][c];
            dk[1][c] = j[1][2] * ss[2][c] + j[1][3] * ss[3][c];
            dk[2][c] = j[2][3] * ss[3][c] + j[2][4] * ss[4][c];
            dk[3][c] = 0.0;
            dk[4][c] = j[4][4] * ss[4][c];
        }
        let c = 2;
        dk[0][c] = j[0][2] * ss[2][c] + j[0][3] * ss[3][c];
        dk[1][c] = j[1][2] * ss[2][c] + j[1][3] * ss[3][c];
        dk[3][5] += j[3][5];
        dk[4][6] += j[4][6];
        // one sum: NaN or infinite if any term is (or, harmlessly, if it overflows)
        (j[0][2] + j[0][3] + j[1][2] + j[1][3] + j[2][3] + j[2][4] + j[4][4]).is_finite()
    }
}

/// `saxpy_into` on the computed entries.
#[inline(always)]
fn interval_saxpy(x: &Sens, a: f64, y: &Sens, o: &mut Sens) {
    for i in 0..NX {
        for c in C0..NXU {
            o[i][c] = x[i][c] + a * y[i][c];
        }
    }
    for i in 0..2 {
        o[i][2] = x[i][2] + a * y[i][2];
    }
}

#[cfg(test)]
mod tests {
    use super::super::sens_identity;
    use super::*;

    fn uniform(state: &mut u64) -> f64 {
        *state ^= *state >> 12;
        *state ^= *state << 25;
        *state ^= *state >> 27;
        (state.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }

    fn bits(x: &State, s: &Sens) -> Vec<u64> {
        x.iter()
            .chain(s.iter().flatten())
            .map(|v| v.to_bits())
            .collect()
    }

    /// Whole intervals (up to 12 substeps from `[I | 0]`) by both steps, compared bit for
    /// bit after every substep: random states, standing and reversing speeds, zero and
    /// large steering, zero steps and controls.
    #[test]
    fn interval_step_is_bit_identical_to_the_general_one() {
        let m = CarModel {
            wheelbase: 2.7,
            steer_latency: 0.1,
        };
        let mut rng = 0x7f4a_7c15_9e37_79b9u64;
        for i in 0..20_000 {
            let mut r = || uniform(&mut rng);
            let v = match i % 5 {
                0 => 0.0,
                1 => -2.0 * r(),
                _ => 30.0 * r(),
            };
            let delta = [0.0, -0.0, 0.7 * r() - 0.35, 1.5 * r() - 0.75, 0.5][i % 5];
            let mut x = [
                100.0 * r() - 50.0,
                100.0 * r() - 50.0,
                20.0 * r() - 10.0,
                v,
                delta,
            ];
            let u = match i % 7 {
                0 => [0.0, 0.0],
                _ => [10.0 * r() - 5.0, r() - 0.5],
            };
            let h = [0.0, 0.1 * r(), 0.02][i % 3];
            let (mut xg, mut sg) = (x, sens_identity());
            let (mut s, mut structured) = (sens_identity(), true);
            for step in 0..1 + i % 12 {
                let sc = x[2].sin_cos();
                m.rk4_step_sens_interval(&mut x, sc, &mut s, &u, h, &mut structured);
                m.rk4_step_sens_in_place(&mut xg, sc, &mut sg, &u, h);
                assert!(structured, "case {i} step {step}");
                assert_eq!(bits(&x, &s), bits(&xg, &sg), "case {i} step {step}");
            }
        }
    }

    /// A non-finite state makes the step fall back to the general kernel (with its
    /// NaN where the interval step would keep the identity's entries).
    #[test]
    fn non_finite_stages_fall_back_to_the_general_step() {
        let m = CarModel {
            wheelbase: 2.7,
            steer_latency: 0.1,
        };
        for bad in [f64::NAN, f64::INFINITY, 1e300] {
            let x0 = [1.0, 2.0, 0.3, bad, 0.1];
            let u = [1.0, 0.2];
            let (mut x, mut s, mut structured) = (x0, sens_identity(), true);
            let (mut xg, mut sg) = (x0, sens_identity());
            for _ in 0..3 {
                let sc = x[2].sin_cos();
                m.rk4_step_sens_interval(&mut x, sc, &mut s, &u, 0.05, &mut structured);
                m.rk4_step_sens_in_place(&mut xg, sc, &mut sg, &u, 0.05);
                assert_eq!(bits(&x, &s), bits(&xg, &sg), "v = {bad}");
            }
            // huge but finite: the structure holds (and the same bits above)
            assert_eq!(structured, bad == 1e300, "v = {bad}");
        }
    }
}
