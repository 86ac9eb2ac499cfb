//! The second-order terms of J1 that its Gauss-Newton model leaves out, for OCP2's
//! Lagrangian Hessian.
//!
//! OCP2's subproblem models the budget `J1 <= J1* + eps` by the Gauss-Newton model
//! `||r + J dw||^2`; its multiplier `lam` then brings `lam 2 J'J` into the Lagrangian's
//! Hessian but not `lam 2 sum_i r_i Hess r_i`. With the constraint active that term is
//! of the same order as `J'J` (the risk field's curvature across a valley), and
//! without it OCP2 converges only linearly (drive objective: 14 iterations on paper
//! case 1, 60 with moving objects on the bench scene).
//!
//! Here each residual's Hessian is taken in the sample's state `(x, y, phi, v)`
//! (the risk field's Hessian through the body point's position, the heading's
//! rotation of the body offset, and the speed factor) and mapped to the interval's
//! `(x_k, u_k)` by the sample's first-order sensitivity (the integrator's own second
//! derivatives are left out: a generalised Gauss-Newton model of the risk). The
//! blocks are indefinite in general (the risk's curvature across a valley is
//! negative on its rim): the cone's `lam 2 J'J` makes the reduced Hessian positive
//! near a solution; where it does not and the subproblem's solve fails, the SQP
//! solves it again without them (`crate::sqp`'s level machine). Projecting each
//! block onto the positive-semidefinite cone instead was tried and gave no gain
//! (paper case 3's scene, drive: 14 OCP2 iterations either way, 7 with the blocks
//! as they are).

use glam::{DMat2, DVec2};

use super::OcpProblem;
use crate::model::{NX, NXU, Sens, State, sens_identity};
use crate::risk_map::{RiskEval, RiskField};

/// A 7x7 block over an interval's `(x_k, u_k)` (the final node uses the top-left 5x5).
pub(crate) type Block = [[f64; NXU]; NXU];

/// The sample-state part: `(x, y, phi, v)`.
const NS: usize = 4;

impl OcpProblem {
    /// Per node / interval `k = 0..=N`, `sum_i 2 r_i Hess r_i` over the J1 residuals of block `k` at `w` (whose node
    /// states must be the simulation of its controls, as every SQP iterate is), in
    /// `out` (resized to N + 1).
    pub(crate) fn risk_curvature(&self, w: &[f64], map: &impl RiskField, out: &mut Vec<Block>) {
        let n = self.intervals();
        let s = self.substeps();
        let hs = self.h() / s as f64;
        let offsets = self.body_offsets();
        out.clear();
        out.resize(n + 1, [[0.0; NXU]; NXU]);
        for (k, block) in out.iter_mut().enumerate().take(n) {
            let u = Self::control(w, k);
            let mut x = Self::state(w, k);
            let (mut sx, mut structured) = (sens_identity(), true);
            for j in 0..s {
                let sc = x[2].sin_cos();
                let wt = if k == 0 && j == 0 { 0.5 * hs } else { hs };
                let t = k as f64 * self.h() + j as f64 * hs;
                let hsm = self.sample_curvature(map, &x, sc, t, wt, &offsets);
                add_congruence(block, &hsm, &sx, NXU);
                self.model
                    .rk4_step_sens_interval(&mut x, sc, &mut sx, &u, hs, &mut structured);
            }
        }
        let xn = Self::state(w, n);
        let t = n as f64 * self.h();
        let hsm = self.sample_curvature(map, &xn, xn[2].sin_cos(), t, 0.5 * hs, &offsets);
        add_congruence(&mut out[n], &hsm, &sens_identity(), NX);
    }

    /// `sum_b 2 r_b Hess r_b` in the sample state `(x, y, phi, v)` at state `x` (with
    /// `(sin phi, cos phi)` = `sc`), time `t` and quadrature weight `wt`: the static
    /// residuals `c v risk(p_b)` and, with moving objects, `c (v + v_e) risk_m(p_b, t)`.
    pub(crate) fn sample_curvature(
        &self,
        map: &impl RiskField,
        x: &State,
        (sn, cs): (f64, f64),
        t: f64,
        wt: f64,
        offsets: &[f64],
    ) -> [[f64; NS]; NS] {
        let c = (wt / offsets.len() as f64).sqrt();
        let v = x[3];
        let moving = map.moving();
        let disc = super::moving::BodyDisc::of(offsets);
        let near = moving.map(|mv| super::moving::body_near(mv, x, (sn, cs), t, disc));
        let mut hs = [[0.0; NS]; NS];
        for &d in offsets {
            let p = DVec2::new(x[0] + d * cs, x[1] + d * sn);
            let e = sanitize(map.eval(p));
            add_residual_hessian(&mut hs, &e, c, v, d, (sn, cs));
            if let (Some(mv), Some(near)) = (moving, near) {
                // no object in reach: the zeros of a sum over none (not
                // `RiskEval::default()`, whose Hessian is glam's identity)
                let e = if near.is_empty() {
                    RiskEval {
                        value: 0.0,
                        grad: DVec2::ZERO,
                        hess: DMat2::ZERO,
                    }
                } else {
                    sanitize(mv.value_gradient_hessian_near(near, p, t))
                };
                add_residual_hessian(&mut hs, &e, c, v + mv.risk.exposure_speed(), d, (sn, cs));
            }
        }
        hs
    }
}

/// Adds `2 r Hess r` of the residual `r = c s risk(p)` (`s` the speed factor, `v` or
/// `v + v_e`; `p = (x, y) + d (cos phi, sin phi)`) in `(x, y, phi, v)` to `hs`.
fn add_residual_hessian(
    hs: &mut [[f64; NS]; NS],
    e: &RiskEval,
    c: f64,
    s: f64,
    d: f64,
    (sn, cs): (f64, f64),
) {
    let r = c * s * e.value;
    if r == 0.0 {
        return;
    }
    // d p / d (x, y, phi) and d^2 p / d phi^2
    let cols = [DVec2::X, DVec2::Y, DVec2::new(-d * sn, d * cs)];
    let pp = DVec2::new(-d * cs, -d * sn);
    let hp: [DVec2; 3] = cols.map(|cj| e.hess * cj);
    for a in 0..3 {
        for b in 0..3 {
            let mut h = cols[a].dot(hp[b]);
            if a == 2 && b == 2 {
                h += e.grad.dot(pp);
            }
            hs[a][b] += 2.0 * r * c * s * h;
        }
        // d^2 r / d v d (x, y, phi) = c d risk / d (x, y, phi)
        let m = 2.0 * r * c * e.grad.dot(cols[a]);
        hs[a][3] += m;
        hs[3][a] += m;
    }
}

/// A non-finite evaluation counts as 0 (no NaN may enter the solver).
fn sanitize(e: RiskEval) -> RiskEval {
    if e.value.is_finite() && e.grad.is_finite() && e.hess.is_finite() {
        e
    } else {
        RiskEval {
            value: 0.0,
            grad: DVec2::ZERO,
            hess: DMat2::ZERO,
        }
    }
}

/// `block += S' hs S` with `S` the first four rows of the sensitivity `sx` (columns
/// `0..width`).
fn add_congruence(block: &mut Block, hs: &[[f64; NS]; NS], sx: &Sens, width: usize) {
    // t = hs S (4 x width)
    let mut t = [[0.0; NXU]; NS];
    for a in 0..NS {
        for col in 0..width {
            t[a][col] = (0..NS).map(|m| hs[a][m] * sx[m][col]).sum();
        }
    }
    for i in 0..width {
        for j in 0..width {
            block[i][j] += (0..NS).map(|m| sx[m][i] * t[m][j]).sum::<f64>();
        }
    }
}

#[cfg(test)]
mod tests;
