//! Risk that moves with the objects over the horizon (issue #22, items 2 and 3).
//!
//! The paper's map ([`super::RiskMap`]) is static. Points that perception labels with a
//! velocity are taken out of it and become objects predicted over the horizon:
//!
//! # Objects
//! A point is *moving* if its speed exceeds [`MovingRiskSettings::moving_speed`].
//! Moving points closer than `link_distance` whose velocities differ by at most
//! `velocity_tolerance` belong to one object (the points of one tracked object share
//! its velocity; two objects side by side with different velocities stay two). Each
//! object is an oriented box along its mean velocity `v_i` (unit direction `e_i`,
//! normal `n_i = perp(e_i)`): centre `c_i` and half extents `a_i` (along `e_i`), `b_i`
//! spanning its points, and the risk level `R_i`, the largest risk of its points.
//!
//! # Prediction
//! Perception does not know the future: each object keeps its velocity (constant
//! velocity), and its box is inflated on every side by `m(t) = r0 + k max(t, 0)`
//! (`inflation_base`, `inflation_rate`), the uncertainty growing with prediction time
//! `t` (s after the cloud's stamp; a negative `t`, a state stamped before its cloud,
//! moves the box back without shrinking it).
//!
//! # The field
//! `risk_m(p, t) = sum_i R_i f(|dx_i| - A_i(t)) f(|dy_i| - B_i(t))` with
//! `(dx_i, dy_i) = (e_i . q, n_i . q)`, `q = p - (c_i + v_i t)`, `A_i = a_i + m(t)`,
//! `B_i = b_i + m(t)`, and `f(s) = 1 - S(s / W)` for `s` in `[0, W]` (1 before, 0
//! after), `S(u) = 6u^5 - 15u^4 + 10u^3` the quintic smootherstep, `W` the
//! `transition_width`. So the risk is `R_i` in the inflated box and falls to 0 within
//! `W` outside it. `S` is C2 with `S' = S'' = 0` at both ends, so `f` is C2 in `s`;
//! `|d|` only kinks at `d = 0`, where `f` is flat (`s < 0`) or, for a zero extent,
//! `f = 1 - 10 |d|^3 / W^3 + ...` is still C2. The field is C2 in space and C1 in time
//! (C2 too, except at `t = 0` when `k > 0` and the cloud is newer than the state).
//! Overlapping objects add up. Value, gradient and the time derivative are analytic.
//!
//! # In J1
//! The OCP charges moving-object risk with `(v + v_e)` (`exposure_speed`), beside the
//! paper's `v risk` for the static map, so a standing ego in an object's path pays
//! (see [`crate::ocp`]). It reaches the OCP through [`super::RiskField::moving`]; a
//! [`SceneRisk`] pairs a static map with the moving part of its cloud.
//!
//! # The static map
//! The points of moving objects must not also appear frozen in the static map:
//! [`static_points`] relabels them with risk 0 (free road underneath) before the fit.
//! Without velocities (or all below `moving_speed`) it changes nothing.

use glam::{DMat2, DVec2};

use super::{RiskEval, RiskField};

mod cull;
mod group;
mod settings;

pub use settings::{
    DEFAULT_EXPOSURE_SPEED, DEFAULT_INFLATION_BASE, DEFAULT_INFLATION_RATE, DEFAULT_LINK_DISTANCE,
    DEFAULT_MOVING_SPEED, DEFAULT_TRANSITION_WIDTH, DEFAULT_VELOCITY_TOLERANCE, MovingRiskSettings,
    MovingRiskSettingsBuilder,
};

/// One moving object at prediction time 0 (the cloud's stamp).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MovingObject {
    /// Centre of its box (m).
    pub centre: DVec2,
    /// Mean velocity of its points (m/s).
    pub velocity: DVec2,
    /// Unit vector along the velocity: the box's long axis.
    pub direction: DVec2,
    /// Half extent along `direction` (m).
    pub half_length: f64,
    /// Half extent across `direction` (m).
    pub half_width: f64,
    /// Risk level: the largest risk of its points.
    pub risk: f64,
    /// Number of points.
    pub points: usize,
}

/// The moving objects of one cloud and how they are predicted; see the module docs.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MovingRisk {
    objects: Vec<MovingObject>,
    /// The first 64 objects' centres, velocities and `hypot(a_i + W, b_i + W)`: with
    /// `sqrt(2) m(t)` added, the radius around its centre outside which an object's term
    /// is 0 ([`MovingRisk::near`]).
    lanes: cull::Lanes,
    inflation_base: f64,
    inflation_rate: f64,
    /// `1 / W`.
    inv_width: f64,
    exposure_speed: f64,
}

impl MovingRisk {
    /// No moving objects (the static scene).
    pub fn empty(settings: &MovingRiskSettings) -> Self {
        Self {
            objects: Vec::new(),
            lanes: cull::Lanes::default(),
            inflation_base: settings.inflation_base,
            inflation_rate: settings.inflation_rate,
            inv_width: 1.0 / settings.transition_width,
            exposure_speed: settings.exposure_speed,
        }
    }

    /// The objects of labelled points `(position m, risk, velocity m/s)`: points moving
    /// faster than `moving_speed` are grouped (see the module docs); the others, and
    /// points with a non-finite number, are ignored. `settings` must be valid
    /// ([`MovingRiskSettings::validate`]).
    pub fn from_points(
        points: impl Iterator<Item = (DVec2, f64, DVec2)>,
        settings: &MovingRiskSettings,
    ) -> Self {
        let moving: Vec<group::MovingPoint> = points
            .filter(|&(p, r, v)| p.is_finite() && r.is_finite() && settings.is_moving(v))
            .map(|(p, r, v)| (p, r.max(0.0), v))
            .collect();
        let objects = group::group(&moving, settings);
        let w = settings.transition_width;
        let reach = objects
            .iter()
            .map(|o| (o.half_length + w).hypot(o.half_width + w));
        Self {
            lanes: cull::Lanes::new(&objects, reach),
            objects,
            ..Self::empty(settings)
        }
    }

    /// The objects, in the order of their first points.
    pub fn objects(&self) -> &[MovingObject] {
        &self.objects
    }

    /// True if there is no moving object.
    pub fn is_empty(&self) -> bool {
        self.objects.is_empty()
    }

    /// `v_e` of J1's moving-object residuals (m/s).
    pub fn exposure_speed(&self) -> f64 {
        self.exposure_speed
    }

    /// The inflation `m(t)` of every half extent at prediction time `t` (m).
    pub fn inflation(&self, t: f64) -> f64 {
        self.inflation_base + self.inflation_rate * t.max(0.0)
    }

    /// `risk_m(p, t)` (fast path of [`MovingRisk::eval_dt`]).
    pub fn risk(&self, p: DVec2, t: f64) -> f64 {
        self.fold(self.objects.iter(), p, t, |_, _| {})
    }

    /// The objects whose term can be nonzero somewhere in the disc of `radius` (m)
    /// around `centre` at time `t`: a cheap bound (one distance per object) that the
    /// `*_near` evaluations use to skip the others. Exact: the skipped terms are 0, and
    /// the kept ones are summed in the same order, so the `*_near` results equal the
    /// full ones bit for bit for every point of the disc.
    pub fn near(&self, centre: DVec2, radius: f64, t: f64) -> Near {
        // |q| >= hypot(A + W, B + W) puts q outside the box grown by W on some axis;
        // hypot(a + m + W, b + m + W) <= hypot(a + W, b + W) + sqrt(2) m; the margin
        // covers rounding (coordinates of metres to kilometres)
        let grow = std::f64::consts::SQRT_2 * self.inflation(t) + radius + 1e-6;
        Near {
            bits: self.lanes.bits(centre, grow, t),
            rest: self.objects.len() > cull::CULLED,
        }
    }

    /// [`MovingRisk::risk`] at a point of the disc of `near`.
    pub fn risk_near(&self, near: Near, p: DVec2, t: f64) -> f64 {
        self.fold(near.objects(&self.objects), p, t, |_, _| {})
    }

    /// [`MovingRisk::value_gradient`] at a point of the disc of `near`.
    pub fn value_gradient_near(&self, near: Near, p: DVec2, t: f64) -> (f64, DVec2) {
        let mut grad = DVec2::ZERO;
        let value = self.fold(near.objects(&self.objects), p, t, |g, _| grad += g);
        let (v, g, _) = sanitize(value, grad, 0.0);
        (v, g)
    }

    /// `risk_m(p, t)` and its gradient in `p` (1/m).
    pub fn value_gradient(&self, p: DVec2, t: f64) -> (f64, DVec2) {
        let (v, g, _) = self.eval_dt(p, t);
        (v, g)
    }

    /// `risk_m(p, t)`, its gradient in `p` (1/m) and its derivative in `t` (1/s).
    pub fn eval_dt(&self, p: DVec2, t: f64) -> (f64, DVec2, f64) {
        let mut grad = DVec2::ZERO;
        let mut dt = 0.0;
        let value = self.fold(self.objects.iter(), p, t, |g, d| {
            grad += g;
            dt += d;
        });
        sanitize(value, grad, dt)
    }

    /// `risk_m(p, t)`, its gradient and its Hessian in `p` (1/m^2), for the second-order
    /// terms of OCP2's risk budget (`crate::ocp`'s risk curvature).
    pub fn value_gradient_hessian(&self, p: DVec2, t: f64) -> RiskEval {
        self.vgh(self.objects.iter(), p, t)
    }

    /// [`MovingRisk::value_gradient_hessian`] at a point of the disc of `near`.
    pub fn value_gradient_hessian_near(&self, near: Near, p: DVec2, t: f64) -> RiskEval {
        self.vgh(near.objects(&self.objects), p, t)
    }

    /// [`MovingRisk::value_gradient_hessian`] over `objects`.
    fn vgh<'a>(
        &self,
        objects: impl Iterator<Item = &'a MovingObject>,
        p: DVec2,
        t: f64,
    ) -> RiskEval {
        let m = self.inflation(t);
        let iw = self.inv_width;
        let (mut value, mut grad, mut hess) = (0.0, DVec2::ZERO, DMat2::ZERO);
        for o in objects {
            let q = p - (o.centre + o.velocity * t);
            let e = o.direction;
            let (dx, dy) = (e.dot(q), e.perp_dot(q));
            let (ux, uy) = (
                (dx.abs() - o.half_length - m) * iw,
                (dy.abs() - o.half_width - m) * iw,
            );
            if ux >= 1.0 || uy >= 1.0 {
                continue;
            }
            let ((fx, fx1, fx2), (fy, fy1, fy2)) = (fall2(ux), fall2(uy));
            value += o.risk * fx * fy;
            // d u_x / d p = sign(dx) e / W, d u_y / d p = sign(dy) n / W
            let ex = e * (dx.signum() * iw);
            let ny = e.perp() * (dy.signum() * iw);
            grad += ex * (o.risk * fx1 * fy) + ny * (o.risk * fx * fy1);
            let outer = |a: DVec2, b: DVec2| DMat2::from_cols(a * b.x, a * b.y);
            hess += outer(ex, ex) * (o.risk * fx2 * fy)
                + outer(ny, ny) * (o.risk * fx * fy2)
                + (outer(ex, ny) + outer(ny, ex)) * (o.risk * fx1 * fy1);
        }
        let ok = value.is_finite() && grad.is_finite() && hess.is_finite();
        if ok {
            RiskEval { value, grad, hess }
        } else {
            RiskEval {
                value: 0.0,
                grad: DVec2::ZERO,
                hess: DMat2::ZERO,
            }
        }
    }

    /// The sum over `objects`; `each(grad, dt)` receives every object's derivatives
    /// (not called for objects out of reach, whose term is 0).
    #[inline]
    fn fold<'a>(
        &self,
        objects: impl Iterator<Item = &'a MovingObject>,
        p: DVec2,
        t: f64,
        mut each: impl FnMut(DVec2, f64),
    ) -> f64 {
        let m = self.inflation(t);
        let dm = if t > 0.0 { self.inflation_rate } else { 0.0 };
        let iw = self.inv_width;
        let mut value = 0.0;
        for o in objects {
            let q = p - (o.centre + o.velocity * t);
            let e = o.direction;
            let (dx, dy) = (e.dot(q), e.perp_dot(q));
            let (ux, uy) = (
                (dx.abs() - o.half_length - m) * iw,
                (dy.abs() - o.half_width - m) * iw,
            );
            if ux >= 1.0 || uy >= 1.0 {
                continue;
            }
            let ((fx, fx1), (fy, fy1)) = (fall(ux), fall(uy));
            value += o.risk * fx * fy;
            // d u / d s = 1 / W; d s_x / d p = sign(dx) e, d s_y / d p = sign(dy) n
            let (gx, gy) = (o.risk * fx1 * fy * iw, o.risk * fx * fy1 * iw);
            let (sx, sy) = (dx.signum(), dy.signum());
            let grad = e * (gx * sx) + e.perp() * (gy * sy);
            // d s_x / d t = -sign(dx) e.v - m', d s_y / d t = -sign(dy) n.v - m'
            let dt = gx * (-sx * e.dot(o.velocity) - dm) + gy * (-sy * e.perp_dot(o.velocity) - dm);
            each(grad, dt);
        }
        if value.is_finite() { value } else { 0.0 }
    }
}

/// The objects of [`MovingRisk::near`]: a bit per object among the first 64 (in their
/// order); objects after the 64th are always kept (never culled).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Near {
    bits: u64,
    /// There are objects after the 64th (always kept).
    rest: bool,
}

impl Near {
    /// The kept objects of `objects` (the slice `near` was made from), in order.
    #[inline]
    fn objects(self, objects: &[MovingObject]) -> impl Iterator<Item = &MovingObject> {
        let mut bits = self.bits;
        std::iter::from_fn(move || {
            (bits != 0).then(|| {
                let i = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                &objects[i]
            })
        })
        .chain(objects.iter().skip(cull::CULLED))
    }

    /// Number of kept objects among the first 64.
    pub fn count(self) -> u32 {
        self.bits.count_ones()
    }

    /// True if no object is kept: every `*_near` evaluation in its disc is then 0 (value
    /// 0.0, gradient and Hessian zero, the numbers of a sum over no object).
    pub fn is_empty(self) -> bool {
        self.bits == 0 && !self.rest
    }
}

/// `f(u) = 1 - S(u)` on `[0, 1]` (1 below, 0 above) and `f'(u)`; `S` the quintic
/// smootherstep.
#[inline]
fn fall(u: f64) -> (f64, f64) {
    if u <= 0.0 {
        return (1.0, 0.0);
    }
    let w = 1.0 - u;
    let s = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
    (1.0 - s, -30.0 * u * u * w * w)
}

/// `f(u)`, `f'(u)` and `f''(u)` (see [`fall`]).
#[inline]
fn fall2(u: f64) -> (f64, f64, f64) {
    if u <= 0.0 {
        return (1.0, 0.0, 0.0);
    }
    let (f, f1) = fall(u);
    (f, f1, -60.0 * u * (1.0 - u) * (1.0 - 2.0 * u))
}

/// Replaces non-finite numbers by 0 (no NaN may enter the solver).
fn sanitize(v: f64, g: DVec2, dt: f64) -> (f64, DVec2, f64) {
    (
        if v.is_finite() { v } else { 0.0 },
        if g.is_finite() { g } else { DVec2::ZERO },
        if dt.is_finite() { dt } else { 0.0 },
    )
}

/// The points as the static fit must see them: moving points (faster than
/// `moving_speed`) relabelled with risk 0, the free road under a moving object;
/// without velocities nothing changes.
pub fn static_points<'a>(
    points: impl Iterator<Item = (DVec2, f64, DVec2)> + 'a,
    settings: &'a MovingRiskSettings,
) -> impl Iterator<Item = (DVec2, f64)> + 'a {
    points.map(move |(p, r, v)| (p, if settings.is_moving(v) { 0.0 } else { r }))
}

/// The moving part as the OCP sees it: the objects and the time of the OCP's `t = 0`
/// (the state's stamp) on the prediction's clock (s after the cloud's stamp).
#[derive(Debug, Clone, Copy)]
pub struct MovingView<'a> {
    /// The objects.
    pub risk: &'a MovingRisk,
    /// Prediction time of the OCP's `t = 0` (s): state stamp minus cloud stamp.
    pub time_offset: f64,
}

impl MovingView<'_> {
    /// `risk_m` and its gradient at OCP time `t` (s after the state).
    #[inline]
    pub fn value_gradient(&self, p: DVec2, t: f64) -> (f64, DVec2) {
        self.risk.value_gradient(p, self.time_offset + t)
    }
    /// `risk_m`, its gradient and Hessian at OCP time `t`.
    #[inline]
    pub fn value_gradient_hessian(&self, p: DVec2, t: f64) -> RiskEval {
        self.risk.value_gradient_hessian(p, self.time_offset + t)
    }
    /// `risk_m` at OCP time `t`.
    #[inline]
    pub fn risk_at(&self, p: DVec2, t: f64) -> f64 {
        self.risk.risk(p, self.time_offset + t)
    }
    /// [`MovingRisk::near`] at OCP time `t`.
    #[inline]
    pub fn near(&self, centre: DVec2, radius: f64, t: f64) -> Near {
        self.risk.near(centre, radius, self.time_offset + t)
    }
    /// [`MovingView::risk_at`] at a point of the disc of `near`.
    #[inline]
    pub fn risk_near(&self, near: Near, p: DVec2, t: f64) -> f64 {
        self.risk.risk_near(near, p, self.time_offset + t)
    }
    /// [`MovingView::value_gradient`] at a point of the disc of `near`.
    #[inline]
    pub fn value_gradient_near(&self, near: Near, p: DVec2, t: f64) -> (f64, DVec2) {
        self.risk.value_gradient_near(near, p, self.time_offset + t)
    }
    /// [`MovingView::value_gradient_hessian`] at a point of the disc of `near`.
    #[inline]
    pub fn value_gradient_hessian_near(&self, near: Near, p: DVec2, t: f64) -> RiskEval {
        self.risk
            .value_gradient_hessian_near(near, p, self.time_offset + t)
    }
}

/// A static map with the moving objects of the same cloud: what a cycle plans on.
/// Without moving objects it is the static map, bit for bit.
#[derive(Debug, Clone, Copy)]
pub struct SceneRisk<'a, M> {
    map: &'a M,
    moving: Option<MovingView<'a>>,
}

impl<'a, M: RiskField> SceneRisk<'a, M> {
    /// `map` with `moving` (ignored when it has no object) seen from a state stamped
    /// `time_offset` s after the cloud (a non-finite offset counts as 0).
    pub fn new(map: &'a M, moving: Option<&'a MovingRisk>, time_offset: f64) -> Self {
        let time_offset = if time_offset.is_finite() {
            time_offset
        } else {
            0.0
        };
        Self {
            map,
            moving: moving
                .filter(|m| !m.is_empty())
                .map(|risk| MovingView { risk, time_offset }),
        }
    }
}

impl<M: RiskField> RiskField for SceneRisk<'_, M> {
    #[inline]
    fn risk(&self, p: DVec2) -> f64 {
        self.map.risk(p)
    }
    #[inline]
    fn eval(&self, p: DVec2) -> RiskEval {
        self.map.eval(p)
    }
    #[inline]
    fn value_gradient(&self, p: DVec2) -> (f64, DVec2) {
        self.map.value_gradient(p)
    }
    #[inline]
    fn risk_many(&self, pts: &[DVec2], out: &mut [f64]) {
        self.map.risk_many(pts, out)
    }
    #[inline]
    fn value_gradient_many(&self, pts: &[DVec2], out: &mut [(f64, DVec2)]) {
        self.map.value_gradient_many(pts, out)
    }
    #[inline]
    fn moving(&self) -> Option<MovingView<'_>> {
        self.moving
    }
}

#[cfg(test)]
mod tests;
