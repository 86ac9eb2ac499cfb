//! An independent judge of a planned trajectory on a scenario. It shares no code
//! with the planner's bookkeeping: its own car model and RK4, its own footprint,
//! and only the scenario's shape geometry.
//!
//! - Dynamics: the controls are re-simulated from the scenario's ego state with RK4
//!   at `FINE_STEP`; each node must match within `POS_TOL` (1 cm) in position and
//!   `OTHER_TOL` in yaw, speed and steering angle.
//! - Bounds: controls within the vehicle's bounds, speed >= 0 along the fine path,
//!   node positions inside the area.
//! - Collisions of the exact footprint (the `length` x `width` rectangle starting
//!   `rear_overhang` behind the rear axle) along the fine path: (a) with every object
//!   frozen at t0, (b) with every object moving along its recorded trajectory (objects
//!   without one stand still; a recording that has ended is not judged).
//!   A moving contact is "hit from behind" when, at the first contact, the object's
//!   centre is behind the ego's centre (in the ego's frame) and it is faster along the
//!   ego's heading than the ego, or the ego stands (v < 0.1 m/s); otherwise the ego
//!   "drove into" it.
//! - Road: footprint boundary points (corners and every 0.25 m along the edges) must
//!   each lie in some road shape, checked every `ROAD_STEP`.

use glam::DVec2;
use riskplan_types::geometry::Shape;
use riskplan_types::scenario::{Scenario, Vehicle};
use serde::{Deserialize, Serialize};

/// Re-simulation step (s).
pub const FINE_STEP: f64 = 1e-3;
/// Position tolerance of the re-simulation (m).
pub const POS_TOL: f64 = 0.01;
/// Tolerance of yaw (rad), speed (m/s) and steering angle (rad).
pub const OTHER_TOL: f64 = 0.01;
/// Tolerance of the control and speed bounds.
pub const BOUND_TOL: f64 = 1e-6;
/// Step of the road check (s): it is the costliest check, and the ego moves at most
/// a few decimetres in it.
pub const ROAD_STEP: f64 = 0.01;

/// A trajectory to judge: node times, states `(x, y, phi, v, delta)` and the
/// piecewise-constant controls `(a, delta_s)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    pub t: Vec<f64>,
    pub states: Vec<[f64; 5]>,
    pub controls: Vec<[f64; 2]>,
}

/// The first contact with an object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Contact {
    /// Time (s).
    pub t: f64,
    /// Index in the scenario's objects.
    pub object: usize,
    pub class: String,
    /// `drove_into` or `hit_from_behind` (moving objects); `drove_into` for frozen ones.
    pub kind: String,
}

/// The verdict on one trajectory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    /// Dynamics and bounds kept.
    pub valid: bool,
    /// Largest node position error against the re-simulation (m).
    pub dynamics_error: f64,
    /// Largest node yaw / speed / steering error against the re-simulation.
    pub dynamics_error_other: f64,
    /// Largest violation of a control, speed or area bound (0 if kept).
    pub bound_violation: f64,
    pub collision_frozen: Option<Contact>,
    pub collision_moving: Option<Contact>,
    /// No contact with frozen nor moving objects.
    pub collision_free: bool,
    /// The footprint stays on the road.
    pub on_road: bool,
    /// First time the footprint leaves the road (s).
    pub off_road_t: Option<f64>,
    /// Smallest footprint-object distance, objects frozen / moving (m); None without
    /// objects.
    pub clearance_frozen: Option<f64>,
    pub clearance_moving: Option<f64>,
    /// Path length of the re-simulated rear axle (m).
    pub distance: f64,
    /// Speed at the end (m/s).
    pub final_speed: f64,
}

/// The kinematic single-track model (paper Sec. III-A), written here again on
/// purpose: the judge must not trust the planner's model code.
fn rhs(x: &[f64; 5], u: &[f64; 2], veh: &Vehicle) -> [f64; 5] {
    [
        x[3] * x[2].cos(),
        x[3] * x[2].sin(),
        x[3] * x[4].tan() / veh.wheelbase,
        u[0],
        (u[1] - x[4]) / veh.steer_latency,
    ]
}

fn rk4(x: &[f64; 5], u: &[f64; 2], h: f64, veh: &Vehicle) -> [f64; 5] {
    let add = |a: &[f64; 5], b: &[f64; 5], s: f64| std::array::from_fn(|i| a[i] + s * b[i]);
    let k1 = rhs(x, u, veh);
    let k2 = rhs(&add(x, &k1, 0.5 * h), u, veh);
    let k3 = rhs(&add(x, &k2, 0.5 * h), u, veh);
    let k4 = rhs(&add(x, &k3, h), u, veh);
    std::array::from_fn(|i| x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
}

/// The footprint's corners at rear-axle pose `(p, phi)`.
pub fn footprint(p: DVec2, phi: f64, veh: &Vehicle) -> [DVec2; 4] {
    let f = DVec2::from_angle(phi);
    let l = f.perp();
    let rear = p - veh.rear_overhang() * f;
    let front = rear + veh.length * f;
    let w = 0.5 * veh.width * l;
    [rear - w, front - w, front + w, rear + w]
}

/// One point of the fine path: time (s) and state.
pub type FinePoint = (f64, [f64; 5]);

/// The fine path: `(t, state)` every `FINE_STEP` (each interval split evenly) and
/// the re-simulated state at each node.
pub fn resimulate(x0: [f64; 5], plan: &Plan, veh: &Vehicle) -> (Vec<FinePoint>, Vec<[f64; 5]>) {
    let mut x = x0;
    let mut fine = vec![(plan.t.first().copied().unwrap_or(0.0), x)];
    let mut nodes = vec![x];
    for (k, u) in plan.controls.iter().enumerate() {
        let (t0, t1) = (plan.t[k], plan.t[k + 1]);
        let m = (((t1 - t0) / FINE_STEP).ceil() as usize).max(1);
        let h = (t1 - t0) / m as f64;
        for j in 1..=m {
            x = rk4(&x, u, h, veh);
            fine.push((t0 + j as f64 * h, x));
        }
        nodes.push(x);
    }
    (fine, nodes)
}

fn bound_violation(s: &Scenario, plan: &Plan, fine: &[FinePoint]) -> f64 {
    let v = &s.vehicle;
    let out = |x: f64, lo: f64, hi: f64| (lo - x).max(x - hi).max(0.0);
    let mut worst: f64 = 0.0;
    for u in &plan.controls {
        worst = worst.max(out(u[0], v.accel_min, v.accel_max));
        worst = worst.max(out(u[1], v.steer_min, v.steer_max));
    }
    for (_, x) in fine {
        worst = worst.max((-x[3]).max(0.0));
    }
    let a = &s.area;
    for x in &plan.states {
        worst = worst
            .max(out(x[0], a.x_min, a.x_max))
            .max(out(x[1], a.y_min, a.y_max));
    }
    worst
}

/// Judges `plan` on `s` (starting from `s.ego`). Never panics; non-finite plans are
/// simply invalid (their errors are reported as infinite -> `f64::MAX`).
pub fn judge(s: &Scenario, plan: &Plan) -> Verdict {
    let veh = &s.vehicle;
    let e = s.ego;
    let x0 = [e.x, e.y, e.phi, e.v, e.delta];
    let shape_ok = plan.t.len() == plan.states.len()
        && plan.controls.len() + 1 == plan.states.len()
        && !plan.states.is_empty();
    if !shape_ok {
        return invalid_verdict();
    }
    let (fine, nodes) = resimulate(x0, plan, veh);
    let (mut pos_err, mut other_err) = (0.0f64, 0.0f64);
    for (a, b) in plan.states.iter().zip(&nodes) {
        pos_err = pos_err.max(DVec2::new(a[0] - b[0], a[1] - b[1]).length());
        for i in 2..5 {
            other_err = other_err.max((a[i] - b[i]).abs());
        }
    }
    let finite = |x: f64| if x.is_finite() { x } else { f64::MAX };
    let (pos_err, other_err) = (finite(pos_err), finite(other_err));
    let bv = finite(bound_violation(s, plan, &fine));
    let valid = pos_err <= POS_TOL && other_err <= OTHER_TOL && bv <= BOUND_TOL;
    let (collision_frozen, clearance_frozen) = collisions(s, &fine, false);
    let (collision_moving, clearance_moving) = collisions(s, &fine, true);
    let off_road_t = off_road(s, &fine);
    let distance = fine
        .windows(2)
        .map(|w| DVec2::new(w[1].1[0] - w[0].1[0], w[1].1[1] - w[0].1[1]).length())
        .sum::<f64>();
    let final_speed = fine.last().map_or(0.0, |f| f.1[3]);
    Verdict {
        valid,
        dynamics_error: pos_err,
        dynamics_error_other: other_err,
        bound_violation: bv,
        collision_free: collision_frozen.is_none() && collision_moving.is_none(),
        collision_frozen,
        collision_moving,
        on_road: off_road_t.is_none(),
        off_road_t,
        clearance_frozen,
        clearance_moving,
        distance: finite(distance),
        final_speed: finite(final_speed),
    }
}

fn invalid_verdict() -> Verdict {
    Verdict {
        valid: false,
        dynamics_error: f64::MAX,
        dynamics_error_other: f64::MAX,
        bound_violation: f64::MAX,
        collision_frozen: None,
        collision_moving: None,
        collision_free: false,
        on_road: false,
        off_road_t: None,
        clearance_frozen: None,
        clearance_moving: None,
        distance: 0.0,
        final_speed: 0.0,
    }
}

/// First contact and smallest clearance along the fine path, objects frozen at t0
/// or moving along their recordings.
fn collisions(s: &Scenario, fine: &[FinePoint], moving: bool) -> (Option<Contact>, Option<f64>) {
    let mut first: Option<Contact> = None;
    let mut clearance: Option<f64> = None;
    for &(t, x) in fine {
        let p = DVec2::new(x[0], x[1]);
        let fp = footprint(p, x[2], &s.vehicle);
        for (i, o) in s.objects.iter().enumerate() {
            let shape = if moving {
                o.shape_at(t)
            } else {
                Some(o.shape.clone())
            };
            let Some(shape) = shape else { continue };
            let d = shape.distance_to_convex(&fp);
            if d.is_finite() {
                clearance = Some(clearance.map_or(d, |c: f64| c.min(d)));
            }
            if first.is_none() && shape.intersects_convex(&fp) {
                let kind = if moving && struck_from_behind(o, &shape, t, &x, &s.vehicle) {
                    "hit_from_behind"
                } else {
                    "drove_into"
                };
                first = Some(Contact {
                    t,
                    object: i,
                    class: o.class.clone(),
                    kind: kind.into(),
                });
            }
        }
    }
    (first, clearance)
}

/// Whether the object ran into the ego (see the module docs).
fn struck_from_behind(
    o: &riskplan_types::scenario::Object,
    shape: &Shape,
    t: f64,
    x: &[f64; 5],
    veh: &Vehicle,
) -> bool {
    if x[3] < 0.1 {
        return true;
    }
    let heading = DVec2::from_angle(x[2]);
    let centre = DVec2::new(x[0], x[1]) + (0.5 * veh.length - veh.rear_overhang()) * heading;
    let (lo, hi) = shape.bounding_box();
    let behind = (0.5 * (lo + hi) - centre).dot(heading) < 0.0;
    let dt = 0.05;
    let vel = match (o.pose_at(t - dt), o.pose_at(t + dt)) {
        (Some(a), Some(b)) => (b.0 - a.0) / (2.0 * dt),
        (Some(a), None) => o.pose_at(t).map_or(DVec2::ZERO, |c| (c.0 - a.0) / dt),
        (None, Some(b)) => o.pose_at(t).map_or(DVec2::ZERO, |c| (b.0 - c.0) / dt),
        (None, None) => DVec2::ZERO,
    };
    behind && vel.dot(heading) > x[3]
}

/// Boundary points of the footprint: corners and every 0.25 m along the edges.
fn boundary_points(fp: &[DVec2; 4]) -> Vec<DVec2> {
    let mut out = Vec::new();
    for i in 0..4 {
        let (a, b) = (fp[i], fp[(i + 1) % 4]);
        let n = ((a.distance(b) / 0.25).ceil() as usize).max(1);
        out.extend((0..n).map(|j| a.lerp(b, j as f64 / n as f64)));
    }
    out
}

/// First time (s) a footprint boundary point lies on no road shape.
fn off_road(s: &Scenario, fine: &[FinePoint]) -> Option<f64> {
    let boxes: Vec<(DVec2, DVec2)> = s.roads.iter().map(Shape::bounding_box).collect();
    let every = ((ROAD_STEP / FINE_STEP).round() as usize).max(1);
    let n = fine.len();
    for (k, &(t, x)) in fine.iter().enumerate() {
        if k % every != 0 && k + 1 != n {
            continue;
        }
        let fp = footprint(DVec2::new(x[0], x[1]), x[2], &s.vehicle);
        let on = boundary_points(&fp).into_iter().all(|q| {
            s.roads.iter().zip(&boxes).any(|(r, (lo, hi))| {
                q.x >= lo.x - 1e-9
                    && q.y >= lo.y - 1e-9
                    && q.x <= hi.x + 1e-9
                    && q.y <= hi.y + 1e-9
                    && r.contains(q)
            })
        });
        if !on {
            return Some(t);
        }
    }
    None
}
