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

// Index loops mirror the general kernel's, entry for entry.
#![allow(clippy::needless_range_loop)]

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
            #[cfg(target_arch = "x86_64")]
            let done = if avx2() {
                // SAFETY: the CPU has AVX2.
                unsafe { self.interval_step_avx2(x, sc, s, u, h) }
            } else {
                self.interval_step_kernel(x, sc, s, u, h)
            };
            #[cfg(not(target_arch = "x86_64"))]
            let done = self.interval_step_kernel(x, sc, s, u, h);
            if done {
                return;
            }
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

    /// `rk4_step_sens_kernel` on the computed entries; false (with `x` and `s`
    /// untouched) if a stage's Jacobian entries were not all finite.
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
        // stage derivatives of the computed entries, and the stage sensitivities'
        // rows 2-4 (the only rows `A` reads) in columns 3..7
        let mut d = [Stage::default(); 4];
        let mut ss = [[0.0; W]; 3];
        for (r, row) in ss.iter_mut().enumerate() {
            row.copy_from_slice(&s[r + 2][C0..]);
        }
        // column 2 of rows 2 and 3 (read by rows 0 and 1): fixed, as in `s`
        let fixed = [s[2][2], s[3][2]];
        let mut finite = self.interval_stage(x, sc, &ss, fixed, u, &mut d[0]);
        let x2 = axpy(x, 0.5 * h, &d[0].k);
        interval_saxpy(s, 0.5 * h, &d[0], &mut ss);
        let sc2 = sin_cos_near(sc, phi, x2[2]);
        finite &= self.interval_stage(&x2, sc2, &ss, fixed, u, &mut d[1]);
        let x3 = axpy(x, 0.5 * h, &d[1].k);
        interval_saxpy(s, 0.5 * h, &d[1], &mut ss);
        let sc3 = sin_cos_near(sc, phi, x3[2]);
        finite &= self.interval_stage(&x3, sc3, &ss, fixed, u, &mut d[2]);
        let x4 = axpy(x, h, &d[2].k);
        interval_saxpy(s, h, &d[2], &mut ss);
        let sc4 = sin_cos_near(sc, phi, x4[2]);
        finite &= self.interval_stage(&x4, sc4, &ss, fixed, u, &mut d[3]);
        if !finite {
            return false;
        }
        let w = h / 6.0;
        let [d1, d2, d3, d4] = &d;
        for i in 0..NX {
            x[i] += w * (d1.k[i] + 2.0 * d2.k[i] + 2.0 * d3.k[i] + d4.k[i]);
            for c in 0..W {
                let sum = d1.cols[i][c] + 2.0 * d2.cols[i][c] + 2.0 * d3.cols[i][c] + d4.cols[i][c];
                s[i][C0 + c] += w * sum;
            }
        }
        for i in 0..2 {
            s[i][2] += w * (d1.col2[i] + 2.0 * d2.col2[i] + 2.0 * d3.col2[i] + d4.col2[i]);
        }
        true
    }

    /// `stage_sens` on the computed entries (`ss`: rows 2-4, columns 3..7 of the stage
    /// sensitivity; `fixed`: its column 2 in rows 2 and 3); whether the Jacobian entries
    /// that multiply the skipped ones are finite.
    #[inline(always)]
    fn interval_stage(
        &self,
        xs: &State,
        sc: (f64, f64),
        ss: &[[f64; W]; 3],
        fixed: [f64; 2],
        u: &Control,
        out: &mut Stage,
    ) -> bool {
        let (f, j) = self.f_jac_sc(xs, sc, u);
        out.k = f;
        let dk = &mut out.cols;
        let [s2, s3, s4] = ss;
        for c in 0..W {
            dk[0][c] = j[0][2] * s2[c] + j[0][3] * s3[c];
            dk[1][c] = j[1][2] * s2[c] + j[1][3] * s3[c];
            dk[2][c] = j[2][3] * s3[c] + j[2][4] * s4[c];
            dk[3][c] = 0.0;
            dk[4][c] = j[4][4] * s4[c];
        }
        out.col2[0] = j[0][2] * fixed[0] + j[0][3] * fixed[1];
        out.col2[1] = j[1][2] * fixed[0] + j[1][3] * fixed[1];
        dk[3][5 - C0] += j[3][5];
        dk[4][6 - C0] += j[4][6];
        // one sum: NaN or infinite if any term is (or, harmlessly, if it overflows)
        (j[0][2] + j[0][3] + j[1][2] + j[1][3] + j[2][3] + j[2][4] + j[4][4]).is_finite()
    }
}

/// Columns computed in every row (3..7).
const W: usize = NXU - C0;

/// One stage's `k = f` and the computed entries of its sensitivity derivative: all
/// rows in columns 3..7, rows 0 and 1 in column 2.
#[derive(Clone, Copy, Default)]
struct Stage {
    k: State,
    cols: [[f64; W]; NX],
    col2: [f64; 2],
}

/// `saxpy_into` on the rows 2-4 of the stage sensitivity that the next stage reads.
#[inline(always)]
fn interval_saxpy(s: &Sens, a: f64, d: &Stage, o: &mut [[f64; W]; 3]) {
    for (r, row) in o.iter_mut().enumerate() {
        for c in 0..W {
            row[c] = s[r + 2][C0 + c] + a * d.cols[r + 2][c];
        }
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
