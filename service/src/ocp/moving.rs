//! J1's moving-object terms at one sample (issue #22): the objects in reach of the body
//! (culled once per sample by the disc spanning the body points), the running cost
//! `((v + v_e) risk_m)^2` of the line search and the residuals with their Jacobian rows of
//! a linearisation. See the parent module for where they enter J1.

use glam::DVec2;

use super::{jacobian_row, sanitize};
use crate::model::{NXU, Sens, State};
use crate::risk_map::{MovingView, Near};

/// `sum_b ((v + v_e) risk_m(p_b, t))^2 / n_b` at one state (0 without moving objects).
pub(super) fn moving_cost(
    moving: Option<MovingPass<'_>>,
    x: &State,
    (s, c): (f64, f64),
    t: f64,
    offsets: &[f64],
) -> f64 {
    let Some(MovingPass { mv, disc }) = moving else {
        return 0.0;
    };
    let weight = x[3] + mv.risk.exposure_speed();
    let near = body_near(mv, x, (s, c), t, disc);
    if near.is_empty() && weight.is_finite() {
        // the loop below would sum (weight 0)^2 = +0.0 per body point
        return 0.0;
    }
    let mut acc = 0.0;
    for &d in offsets {
        // no object in reach (most samples): the 0.0 of a sum over none, unevaluated
        let r = if near.is_empty() {
            0.0
        } else {
            mv.risk_near(near, DVec2::new(x[0] + d * c, x[1] + d * s), t)
        };
        let r = if r.is_finite() { r } else { 0.0 };
        acc += (weight * r).powi(2);
    }
    acc / offsets.len() as f64
}

/// The body points' offsets along the heading as a disc: the middle of their span and
/// half its length (m).
#[derive(Debug, Clone, Copy)]
pub(crate) struct BodyDisc {
    mid: f64,
    half: f64,
}

impl BodyDisc {
    pub(crate) fn of(offsets: &[f64]) -> Self {
        let (lo, hi) = offsets
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &d| {
                (lo.min(d), hi.max(d))
            });
        Self {
            mid: 0.5 * (lo + hi),
            half: 0.5 * (hi - lo),
        }
    }
}

/// The moving objects as one pass over the J1 samples sees them: the view, and the
/// disc of the body offsets (once per pass, not per sample).
#[derive(Debug, Clone, Copy)]
pub(super) struct MovingPass<'a> {
    mv: MovingView<'a>,
    disc: BodyDisc,
}

impl<'a> MovingPass<'a> {
    pub(super) fn of(mv: Option<MovingView<'a>>, offsets: &[f64]) -> Option<Self> {
        mv.map(|mv| Self {
            mv,
            disc: BodyDisc::of(offsets),
        })
    }
}

/// The moving objects that can reach one of the body points of state `x` at OCP time
/// `t` ([`MovingView::near`] of the disc spanning them): one distance per object and
/// sample instead of a box test per object and body point.
#[inline]
pub(crate) fn body_near(
    mv: MovingView<'_>,
    x: &State,
    (sn, cs): (f64, f64),
    t: f64,
    disc: BodyDisc,
) -> Near {
    let centre = DVec2::new(x[0] + disc.mid * cs, x[1] + disc.mid * sn);
    // the body points lie on the segment, within half its length of its middle (the
    // rounding of `x + d cos` is covered by `near`'s margin)
    mv.near(centre, disc.half, t)
}

/// The moving residuals `c (v + v_e) risk_m(p_b, t)` (`c = sqrt(wt / nb)`) at state `x`
/// with sensitivity `sx`, and their Jacobian rows; returns their sum of squares.
#[allow(clippy::too_many_arguments)]
pub(super) fn moving_residuals(
    MovingPass { mv, disc }: MovingPass<'_>,
    x: &State,
    (sn, cs): (f64, f64),
    sx: &Sens,
    c: f64,
    t: f64,
    offsets: &[f64],
    r: &mut [f64],
    jr: &mut [[f64; NXU]],
) -> f64 {
    let cw = c * (x[3] + mv.risk.exposure_speed());
    let near = body_near(mv, x, (sn, cs), t, disc);
    if near.is_empty()
        && let Some(acc) = zero_residuals(cw, c, (sn, cs), sx, offsets, r, jr)
    {
        return acc;
    }
    let mut acc = 0.0;
    for (b, &d) in offsets.iter().enumerate() {
        let p = DVec2::new(x[0] + d * cs, x[1] + d * sn);
        let (value, grad) = if near.is_empty() {
            (0.0, DVec2::ZERO)
        } else {
            mv.value_gradient_near(near, p, t)
        };
        let (risk, g) = sanitize(value, grad);
        r[b] = cw * risk;
        acc += r[b] * r[b];
        // d r / d state: the sample's time is fixed, only the position and v move it
        let ds = [
            cw * g.x,
            cw * g.y,
            cw * d * (-sn * g.x + cs * g.y),
            c * risk,
        ];
        jr[b] = jacobian_row(&ds, sx);
    }
    acc
}

/// [`moving_residuals`] of a sample with no object in reach (risk and gradient 0), the
/// same numbers without the products: `r = cw 0` and Jacobian entries that sum products
/// of a signed zero with `sx`, so `+0.0` wherever every factor is finite. `None`, with
/// nothing written, if a factor is not finite (the general path then gives its NaNs).
fn zero_residuals(
    cw: f64,
    c: f64,
    (sn, cs): (f64, f64),
    sx: &Sens,
    offsets: &[f64],
    r: &mut [f64],
    jr: &mut [[f64; NXU]],
) -> Option<f64> {
    // the rows of `sx` that the Jacobian rows read, and the factors of
    // `ds = [cw 0, cw 0, (cw d) (-sn 0 + cs 0), c 0]`
    let finite = sx[..4]
        .iter()
        .flatten()
        .fold(true, |ok, v| ok & v.is_finite())
        & (c.is_finite() & cw.is_finite() & sn.is_finite() & cs.is_finite())
        & offsets
            .iter()
            .fold(true, |ok, &d| ok & (cw * d).is_finite());
    if !finite {
        return None;
    }
    let mut acc = 0.0;
    for (b, row) in jr.iter_mut().enumerate().take(offsets.len()) {
        r[b] = cw * 0.0;
        acc += r[b] * r[b];
        *row = [0.0; NXU];
    }
    Some(acc)
}
