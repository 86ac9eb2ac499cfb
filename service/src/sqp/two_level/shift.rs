//! The shift of a stored plan by the loop's time step: the next cycle's warm start.
//!
//! Why the tail is braked: with the drive objective the plans run to the edge of the
//! area (the end node's position bound is active in most cycles of the latency bench's
//! closed loop), and holding the last control for `dt` puts the shifted end 1-1.5 m
//! outside it. Such a plan is no start for OCP2 (which then started from OCP1's
//! solution or a blend, 9 SQP iterations per median cycle); braked back inside, OCP2
//! keeps its own plan or a blend with it far more often (bench: interior-point
//! iterations per cycle p50 105 -> 73, BENCHMARKS.md).

use crate::model::{NU, NX, State};
use crate::ocp::OcpProblem;

/// How far inside the bounds (m) a braked tail aims: the next cycle's shift starts
/// from there.
const BRAKE_MARGIN: f64 = 0.02;

/// Secant steps on the deceleration before the braking is given up.
const BRAKE_STEPS: usize = 4;

/// `w` shifted by `dt` seconds ([`shift_w`]); if the shifted nodes leave the position
/// bounds (by more than `tol`, m) that `w` met, its acceleration is lowered uniformly
/// until they are inside again ([`brake_into_bounds`]). `scratch` is a buffer of the
/// plan's length.
pub(super) fn shift_plan(
    p: &OcpProblem,
    w: &[f64],
    dt: f64,
    tol: f64,
    scratch: &mut Vec<f64>,
) -> Vec<f64> {
    let mut out = shift_w(p, w, dt);
    if p.position_excess(&out) > tol && p.position_excess(w) <= tol {
        let overshoot = dt * OcpProblem::state(w, p.intervals())[3].max(0.0);
        let braked = brake_into_bounds(p, &mut out, overshoot, scratch);
        tracing::trace!("shift: the tail left the area; braked back inside: {braked}");
    }
    out
}

/// The shifted decision vector: node `k` is the old plan at time `k h + dt`
/// (re-simulated within its interval), the tail extended by holding the last control,
/// the acceleration limited so that v stays >= 0.
fn shift_w(p: &OcpProblem, w: &[f64], dt: f64) -> Vec<f64> {
    let n = p.intervals();
    let h = p.h();
    let s = p.substeps();
    let mut out = vec![0.0; w.len()];
    let state_at = |tau: f64| -> State {
        let i = ((tau / h).floor() as usize).min(n);
        let (xi, ui) = if i < n {
            (OcpProblem::state(w, i), OcpProblem::control(w, i))
        } else {
            (OcpProblem::state(w, n), OcpProblem::control(w, n - 1))
        };
        let rem = tau - i as f64 * h;
        if rem <= 0.0 {
            return xi;
        }
        let u = keep_speed_nonnegative(p, &xi, ui, rem);
        let steps = ((rem / h * s as f64).ceil() as usize).max(1);
        let mut x = p.model.integrate(&xi, &u, rem, steps);
        x[3] = x[3].max(0.0);
        x
    };
    for k in 0..=n {
        let x = state_at(k as f64 * h + dt);
        out[OcpProblem::xi(k)..OcpProblem::xi(k) + NX].copy_from_slice(&x);
    }
    for k in 0..n {
        let tau = k as f64 * h + dt + 1e-9 * h;
        let i = ((tau / h).floor() as usize).min(n - 1);
        let x = OcpProblem::state(&out, k);
        let u = keep_speed_nonnegative(p, &x, OcpProblem::control(w, i), h);
        out[OcpProblem::ui(k)..OcpProblem::ui(k) + NU].copy_from_slice(&u);
    }
    out
}

/// `u` with its acceleration raised so that the speed stays >= 0 over `len` seconds
/// from `x` (within the braking limit).
fn keep_speed_nonnegative(p: &OcpProblem, x: &State, mut u: [f64; NU], len: f64) -> [f64; NU] {
    if len > 0.0 && x[3] + len * u[0] < 0.0 {
        u[0] = (-x[3] / len).clamp(p.vehicle.accel_min, 0.0);
    }
    u
}

/// Lowers the acceleration of every interval of the shifted plan `w` by the same `c`
/// (within the bounds, v >= 0) and re-simulates it from its first node, choosing `c`
/// by secant steps on the largest signed position excess (aiming [`BRAKE_MARGIN`]
/// inside), starting from the `c` that removes `overshoot` (m) of distance over the
/// horizon (`c T^2 / 2`). Steering commands are kept. Returns whether the nodes ended
/// inside the bounds; if not, `w` is left unchanged.
fn brake_into_bounds(p: &OcpProblem, w: &mut [f64], overshoot: f64, base: &mut Vec<f64>) -> bool {
    base.clear();
    base.extend_from_slice(w);
    let t_f = p.t_final();
    let mut c = -2.0 * (overshoot + BRAKE_MARGIN) / (t_f * t_f);
    let (mut c_prev, mut e_prev) = (0.0, signed_position_excess(p, base));
    for _ in 0..BRAKE_STEPS {
        braked(p, base, c, w);
        let e = signed_position_excess(p, w);
        if e <= 0.0 {
            return true;
        }
        let slope = (e - e_prev) / (c - c_prev);
        if !(slope.is_finite() && slope > 0.0) {
            break;
        }
        (c_prev, e_prev) = (c, e);
        c -= (e + BRAKE_MARGIN) / slope;
    }
    w.copy_from_slice(base);
    false
}

/// `base` with every acceleration lowered by `c` (clamped to the bounds and to v >= 0
/// at the nodes), simulated from its first node, into `w`.
fn braked(p: &OcpProblem, base: &[f64], c: f64, w: &mut [f64]) {
    let b = p.bounds();
    let h = p.h();
    let mut x = OcpProblem::state(base, 0);
    w[..NX].copy_from_slice(&x);
    for k in 0..p.intervals() {
        let mut u = OcpProblem::control(base, k);
        u[0] = (u[0] + c).clamp(b.accel[0], b.accel[1]);
        let u = keep_speed_nonnegative(p, &x, u, h);
        w[OcpProblem::ui(k)..OcpProblem::ui(k) + NU].copy_from_slice(&u);
        x = p.model.integrate(&x, &u, h, p.substeps());
        x[3] = x[3].max(0.0);
        w[OcpProblem::xi(k + 1)..OcpProblem::xi(k + 1) + NX].copy_from_slice(&x);
    }
}

/// The largest signed excess (m) of the node positions over their bounds: negative
/// when every node is inside, by the smallest distance to a bound.
fn signed_position_excess(p: &OcpProblem, w: &[f64]) -> f64 {
    let b = p.bounds();
    (1..=p.intervals())
        .map(|k| {
            let x = OcpProblem::state(w, k);
            b.position_excess_at(x[0], x[1])
        })
        .fold(f64::NEG_INFINITY, f64::max)
}

#[cfg(test)]
#[path = "shift_tests.rs"]
mod tests;
