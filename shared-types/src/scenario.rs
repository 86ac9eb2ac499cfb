//! The `risk-scenario/1` file format (specified in docs/FORMAT.md).
//!
//! Units: metres, seconds, radians; angles counter-clockwise from +x.

use std::collections::BTreeMap;
use std::path::Path;

use glam::DVec2;

use serde::{Deserialize, Serialize};

use crate::error::TypesError;
use crate::geometry::Shape;

/// The format tag every scenario file carries.
pub const SCENARIO_FORMAT: &str = "risk-scenario/1";

/// Largest `horizon.intervals` N a scenario file may ask for (the OCP's size grows
/// with N; a corrupt N must not make a planner allocate without bound).
pub const MAX_INTERVALS_FILE: usize = 100_000;

mod file;

/// Most points a reference line may have (the lateral term scans them per node).
pub const MAX_REFERENCE_LINE_POINTS: usize = 10_000;

/// A scenario: the area, the roads, the objects, the ego and the horizon.
// Read and written through its file form (`file::ScenarioFile`): the same keys, except
// that `reference_line` is the file's `ego.reference_line`.
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "file::ScenarioFile", into = "file::ScenarioFile")]
pub struct Scenario {
    /// Always [`SCENARIO_FORMAT`].
    pub format: String,
    /// Name of the scenario (used in file names and reports).
    pub name: String,
    /// Free text about the scenario (optional).
    pub description: String,
    /// Class name -> risk value (Table I of the paper). Must contain `free` and
    /// `road_shoulder`.
    pub risk_values: BTreeMap<String, f64>,
    /// The risk map's domain.
    pub area: Area,
    /// Shapes whose union is the drivable surface.
    pub roads: Vec<Shape>,
    /// Initial state of the ego (rear-axle midpoint).
    pub ego: EgoState,
    /// The ego's reference line, `[x, y]` points (m) in driving order (the file's
    /// `ego.reference_line`; optional): the drive objective's lateral term pulls the
    /// plan towards it.
    pub reference_line: Option<Vec<[f64; 2]>>,
    /// The ego's dimensions and limits.
    pub vehicle: Vehicle,
    /// The planning horizon and its discretisation.
    pub horizon: Horizon,
    /// The objects on and beside the roads (optional; none: free roads).
    pub objects: Vec<Object>,
}

/// An axis-aligned rectangle `[x_min, x_max] x [y_min, y_max]` (m).
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Area {
    /// Lower x bound (m).
    pub x_min: f64,
    /// Upper x bound (m).
    pub x_max: f64,
    /// Lower y bound (m).
    pub y_min: f64,
    /// Upper y bound (m).
    pub y_max: f64,
}

/// The ego's state: rear-axle midpoint (m), yaw (rad), speed (m/s), steering angle (rad).
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EgoState {
    /// Rear-axle midpoint x (m).
    pub x: f64,
    /// Rear-axle midpoint y (m).
    pub y: f64,
    /// Yaw (rad, counter-clockwise from +x).
    pub phi: f64,
    /// Speed (m/s).
    pub v: f64,
    /// Steering angle (rad).
    pub delta: f64,
    /// Desired speed (m/s) of the drive objective (`[sqp] objective = "drive"`); absent:
    /// the initial speed `v`. Optional, so files without it keep their meaning. Always
    /// serialised (`null` when absent): the stream's frames carry an `EgoState` in
    /// bincode, which is not self-describing, so a skipped field shifts every byte
    /// after it (a stream written with `skip_serializing_if` here failed to decode).
    #[serde(default)]
    pub v_ref: Option<f64>,
}

/// Vehicle parameters and control bounds (paper eq. 18).
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vehicle {
    /// Wheelbase L (m).
    pub wheelbase: f64,
    /// Steering latency dT (s).
    pub steer_latency: f64,
    /// Body length (m).
    pub length: f64,
    /// Body width (m).
    pub width: f64,
    /// Rear bumper to rear axle (m); default `(length - wheelbase) / 2`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rear_overhang: Option<f64>,
    /// Acceleration bounds (m/s^2).
    pub accel_min: f64,
    /// Largest acceleration (m/s^2).
    pub accel_max: f64,
    /// Steering-angle command bounds (rad).
    pub steer_min: f64,
    /// Largest steering-angle command (rad).
    pub steer_max: f64,
}

impl Vehicle {
    /// Rear bumper to rear axle (m), with the format's default.
    pub fn rear_overhang(&self) -> f64 {
        self.rear_overhang
            .unwrap_or((self.length - self.wheelbase) / 2.0)
    }

    /// The car's footprint at rear-axle position `(x, y)` and yaw `phi`: the
    /// `length` x `width` rectangle starting `rear_overhang` behind the rear axle.
    /// Corners counter-clockwise: rear right, front right, front left, rear left.
    pub fn footprint(&self, x: f64, y: f64, phi: f64) -> [DVec2; 4] {
        crate::geometry::body_footprint([x, y, phi], self.rear_overhang(), self.length, self.width)
    }
}

/// The planning horizon: `[0, t_final]` (s) in `intervals` shooting intervals N.
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Horizon {
    /// Horizon length t_final (s), > 0.
    pub t_final: f64,
    /// Number N of shooting intervals, >= 1.
    pub intervals: usize,
}

/// An object: a class (key of `risk_values`) and a shape; optionally moving.
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Object {
    /// Class name, a key of the scenario's `risk_values`.
    pub class: String,
    /// Outline (m), at the first recorded pose for a recorded object.
    pub shape: Shape,
    /// Velocity (m/s) for objects that move in a stream.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "pair::optional"
    )]
    pub velocity: Option<[f64; 2]>,
    /// Recorded (ground-truth) motion: poses at increasing times, the first at the
    /// pose where `shape` is given (see [`Object::shape_at`]). Absent for objects
    /// without a recording; files without it load and save unchanged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trajectory: Option<Vec<ObjectState>>,
}

/// One recorded state of a moving object: time (s from the scenario's t = 0),
/// reference-point position (m), orientation (rad) and speed (m/s).
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectState {
    /// Time (s from the scenario's t = 0).
    pub t: f64,
    /// Reference point x (m).
    pub x: f64,
    /// Reference point y (m).
    pub y: f64,
    /// Orientation (rad, counter-clockwise from +x).
    pub phi: f64,
    /// Speed (m/s).
    pub v: f64,
}

impl Object {
    /// The pose `(position, orientation)` at time `t` (s) along the recorded
    /// trajectory, linearly interpolated between states (the orientation along the
    /// shorter arc); `None` without a trajectory or outside its time span, where the
    /// recording says nothing about the object.
    pub fn pose_at(&self, t: f64) -> Option<(DVec2, f64)> {
        let tr = self.trajectory.as_deref()?;
        let first = tr.first()?;
        let last = tr.last()?;
        // A small tolerance so the end states themselves are inside the span
        // despite rounding of `step * dt`.
        const EPS: f64 = 1e-9;
        if !(t >= first.t - EPS && t <= last.t + EPS) {
            return None;
        }
        let i = tr.partition_point(|s| s.t <= t).clamp(1, tr.len().max(1)) - 1;
        let a = tr[i];
        let Some(b) = tr.get(i + 1) else {
            return Some((DVec2::new(a.x, a.y), a.phi));
        };
        let dt = b.t - a.t;
        let s = if dt > 0.0 {
            ((t - a.t) / dt).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let pa = DVec2::new(a.x, a.y);
        let pb = DVec2::new(b.x, b.y);
        let dphi = (b.phi - a.phi + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        Some((pa.lerp(pb, s), a.phi + s * dphi))
    }

    /// The rigid motion at time `t` (s): `(reference point, its velocity (m/s), yaw
    /// rate (rad/s))`, so a point `p` of the object moves at
    /// `velocity + yaw_rate * perp(p - reference)` ([`Object::point_velocity_at`]).
    ///
    /// With a recorded `trajectory`: the finite difference of the two recorded states
    /// around `t` (the motion [`Object::pose_at`] interpolates), the reference point at
    /// its pose at `t`; before the recording's start and after its end the object
    /// stands where [`Scenario::at_time`] shows it (velocity 0). Without one, the
    /// constant `velocity` (yaw rate 0) and the reference point moved by `velocity * t`;
    /// an object with neither stands still. The reference point of a trajectory is the
    /// recorded `(x, y)`; without one it is the origin (any point: no rotation).
    pub fn motion_at(&self, t: f64) -> (DVec2, DVec2, f64) {
        if let Some(tr) = self.trajectory.as_deref()
            && let (Some(first), Some(last)) = (tr.first(), tr.last())
        {
            let tc = t.clamp(first.t, last.t);
            let (p, _) = self
                .pose_at(tc)
                .unwrap_or((DVec2::new(first.x, first.y), first.phi));
            if !(t >= first.t && t <= last.t) || tr.len() < 2 {
                return (p, DVec2::ZERO, 0.0);
            }
            // The segment [a, b] holding t (the last one for t at the end).
            let i = tr.partition_point(|s| s.t <= t).clamp(1, tr.len() - 1) - 1;
            let (a, b) = (tr[i], tr[i + 1]);
            let dt = b.t - a.t;
            if dt.is_nan() || dt <= 0.0 {
                return (p, DVec2::ZERO, 0.0);
            }
            let v = (DVec2::new(b.x, b.y) - DVec2::new(a.x, a.y)) / dt;
            let dphi = (b.phi - a.phi + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            return (p, v, dphi / dt);
        }
        match self.velocity {
            Some([vx, vy]) => {
                let v = DVec2::new(vx, vy);
                (t * v, v, 0.0)
            }
            None => (DVec2::ZERO, DVec2::ZERO, 0.0),
        }
    }

    /// The velocity (m/s, world frame) at time `t` of the object's point that is at
    /// `p` then (see [`Object::motion_at`]); 0 for a static object.
    pub fn point_velocity_at(&self, t: f64, p: DVec2) -> DVec2 {
        let (reference, v, omega) = self.motion_at(t);
        v + omega * (p - reference).perp()
    }

    /// The shape at time `t` (s) as [`Scenario::at_time`] shows it: along the recorded
    /// trajectory (before its start at the first pose, after its end at the last),
    /// else moved by `velocity * t`, else `shape` itself.
    pub fn shape_at_time(&self, t: f64) -> Shape {
        if let Some(tr) = self.trajectory.as_deref()
            && let (Some(first), Some(last)) = (tr.first(), tr.last())
        {
            return self
                .shape_at(t.clamp(first.t, last.t))
                .unwrap_or_else(|| self.shape.clone());
        }
        match self.velocity {
            Some([vx, vy]) => self.shape.translated(t * DVec2::new(vx, vy)),
            None => self.shape.clone(),
        }
    }

    /// The shape at time `t` (s) along the recorded trajectory: `shape` moved
    /// rigidly from the first state's pose to the pose at `t`. Without a trajectory
    /// the shape itself (a static object); `None` outside the recording's span.
    pub fn shape_at(&self, t: f64) -> Option<Shape> {
        let Some(tr) = self.trajectory.as_deref() else {
            return Some(self.shape.clone());
        };
        let first = tr.first()?;
        let (p, phi) = self.pose_at(t)?;
        Some(
            self.shape
                .rigidly_moved(DVec2::new(first.x, first.y), first.phi, p, phi),
        )
    }
}

/// Deserialisers of fixed pairs `[a, b]` whose errors say "invalid length 3" for
/// `[a, b, c]` (serde_json's own says "trailing characters" there).
pub(crate) mod pair {
    use serde::de::{Deserialize, Deserializer, Error};

    fn exact<'de, D: Deserializer<'de>, T>(v: Vec<T>) -> Result<[T; 2], D::Error> {
        let n = v.len();
        <[T; 2]>::try_from(v).map_err(|_| D::Error::invalid_length(n, &"an array of 2"))
    }

    /// `[T; 2]`.
    pub(crate) fn required<'de, D, T>(d: D) -> Result<[T; 2], D::Error>
    where
        D: Deserializer<'de>,
        T: Deserialize<'de>,
    {
        exact::<D, T>(Vec::<T>::deserialize(d)?)
    }

    /// `Option<[T; 2]>` (`null` is `None`).
    pub(crate) fn optional<'de, D, T>(d: D) -> Result<Option<[T; 2]>, D::Error>
    where
        D: Deserializer<'de>,
        T: Deserialize<'de>,
    {
        Option::<Vec<T>>::deserialize(d)?
            .map(exact::<D, T>)
            .transpose()
    }
}

/// Table I of the paper extended for traffic scenes: `cyclist` (35) between
/// pedestrian (40) and truck (30), and `static_obstacle` (10, buildings, pillars,
/// construction zones) beside `tree`. The values are configuration; these are the
/// defaults an import writes into a scenario, to be edited there.
pub fn traffic_risk_values() -> BTreeMap<String, f64> {
    [
        ("pedestrian", 40.0),
        ("cyclist", 35.0),
        ("truck", 30.0),
        ("car", 20.0),
        ("tree", 10.0),
        ("static_obstacle", 10.0),
        ("road_shoulder", 10.0),
        ("free", 0.0),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect()
}

/// The three paper cases (Wang & Gerdts, Sec. IV), embedded in the binary.
const PAPER_CASES: [&str; 3] = [
    include_str!("../../scenarios/paper-case-1.json"),
    include_str!("../../scenarios/paper-case-2.json"),
    include_str!("../../scenarios/paper-case-3.json"),
];

/// Paper case `n` (1, 2 or 3), from the copies embedded at build time; `None`
/// for any other `n`.
pub fn paper_case(n: u8) -> Option<Scenario> {
    let text = PAPER_CASES.get(usize::from(n).checked_sub(1)?)?;
    Scenario::from_json_str(text).ok()
}

/// `what` of the scenario's [`TypesError::Field`] errors.
const WHAT: &str = "scenario";

fn field_err(path: impl Into<String>, message: impl Into<String>) -> TypesError {
    TypesError::field(WHAT, path, message)
}

fn check_finite(path: &str, x: f64) -> Result<(), TypesError> {
    if x.is_finite() {
        Ok(())
    } else {
        Err(field_err(path, format!("must be finite, got {x}")))
    }
}

fn check_positive(path: &str, x: f64) -> Result<(), TypesError> {
    if x > 0.0 && x.is_finite() {
        Ok(())
    } else {
        Err(field_err(path, format!("must be > 0 and finite, got {x}")))
    }
}

impl Area {
    /// Width `x_max - x_min` (m).
    pub fn width(&self) -> f64 {
        self.x_max - self.x_min
    }

    /// Height `y_max - y_min` (m).
    pub fn height(&self) -> f64 {
        self.y_max - self.y_min
    }

    /// Whether `p` lies in the closed area.
    pub fn contains(&self, p: DVec2) -> bool {
        p.x >= self.x_min && p.x <= self.x_max && p.y >= self.y_min && p.y <= self.y_max
    }

    /// The nearest point of the area to `p` (coordinates clamped). A NaN
    /// coordinate maps to the area's lower bound.
    pub fn clamp(&self, p: DVec2) -> DVec2 {
        let c = |v: f64, lo: f64, hi: f64| if v.is_nan() { lo } else { v.clamp(lo, hi) };
        DVec2::new(
            c(p.x, self.x_min, self.x_max),
            c(p.y, self.y_min, self.y_max),
        )
    }

    /// Checks that all bounds are finite and the area is non-empty
    /// (`x_min < x_max`, `y_min < y_max`). `path` names it in messages.
    pub fn validate(&self, what: &'static str, path: &str) -> Result<(), TypesError> {
        for (name, v) in [
            ("x_min", self.x_min),
            ("x_max", self.x_max),
            ("y_min", self.y_min),
            ("y_max", self.y_max),
        ] {
            if !v.is_finite() {
                return Err(TypesError::field(
                    what,
                    format!("{path}.{name}"),
                    format!("must be finite, got {v}"),
                ));
            }
        }
        if self.x_min >= self.x_max {
            return Err(TypesError::field(
                what,
                format!("{path}.x_max"),
                format!(
                    "area is empty: x_max ({}) must be > x_min ({})",
                    self.x_max, self.x_min
                ),
            ));
        }
        if self.y_min >= self.y_max {
            return Err(TypesError::field(
                what,
                format!("{path}.y_max"),
                format!(
                    "area is empty: y_max ({}) must be > y_min ({})",
                    self.y_max, self.y_min
                ),
            ));
        }
        Ok(())
    }
}

/// A recorded trajectory needs at least one state, finite values and strictly
/// increasing times (so [`Object::pose_at`] can search it).
fn validate_trajectory(i: usize, tr: &[ObjectState]) -> Result<(), TypesError> {
    if tr.is_empty() {
        return Err(field_err(
            format!("objects[{i}].trajectory"),
            "must hold at least one state (omit the key for none)",
        ));
    }
    for (k, s) in tr.iter().enumerate() {
        for (name, x) in [
            ("t", s.t),
            ("x", s.x),
            ("y", s.y),
            ("phi", s.phi),
            ("v", s.v),
        ] {
            check_finite(&format!("objects[{i}].trajectory[{k}].{name}"), x)?;
        }
        if k > 0 && s.t <= tr[k - 1].t {
            return Err(field_err(
                format!("objects[{i}].trajectory[{k}].t"),
                format!(
                    "times must increase strictly, got {} after {}",
                    s.t,
                    tr[k - 1].t
                ),
            ));
        }
    }
    Ok(())
}

impl Scenario {
    /// Parses a scenario from JSON and [validates](Scenario::validate) it.
    /// An unknown shape `type` or key gives serde's message, which names it.
    pub fn from_json_str(text: &str) -> Result<Scenario, TypesError> {
        let s: Scenario =
            serde_json::from_str(text).map_err(|source| TypesError::Json { what: WHAT, source })?;
        s.validate()?;
        Ok(s)
    }

    /// Reads, parses and validates a scenario file; errors carry the file name.
    pub fn from_path(path: impl AsRef<Path>) -> Result<Scenario, TypesError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .map_err(|e| TypesError::io("reading scenario", e).in_file(path))?;
        Scenario::from_json_str(&text).map_err(|e| e.in_file(path))
    }

    /// Pretty-printed JSON of the scenario.
    pub fn to_json_string_pretty(&self) -> Result<String, TypesError> {
        serde_json::to_string_pretty(self).map_err(|source| TypesError::Json { what: WHAT, source })
    }

    /// The scenario at time `t` (s): every object with a recorded `trajectory` at
    /// its recorded pose (before the recording's start its first pose, after its end
    /// its last: a perception simulation keeps seeing it where it was last), every
    /// other object with a `velocity` moved by `velocity * t` (constant-velocity
    /// motion, the paper's future work on dynamic obstacles). Everything else is
    /// unchanged.
    pub fn at_time(&self, t: f64) -> Scenario {
        let mut s = self.clone();
        for o in &mut s.objects {
            o.shape = o.shape_at_time(t);
        }
        s
    }

    /// The risk value of `class`, if the scenario's table has it.
    pub fn risk_of(&self, class: &str) -> Option<f64> {
        self.risk_values.get(class).copied()
    }

    /// Checks everything a planner relies on; the error names the field path
    /// (e.g. `objects[2].shape.radius`).
    pub fn validate(&self) -> Result<(), TypesError> {
        if self.format != SCENARIO_FORMAT {
            return Err(field_err(
                "format",
                format!("expected \"{SCENARIO_FORMAT}\", got \"{}\"", self.format),
            ));
        }
        if self.name.trim().is_empty() {
            return Err(field_err("name", "must not be empty"));
        }
        self.validate_risk_values()?;
        self.area.validate(WHAT, "area")?;
        for (i, r) in self.roads.iter().enumerate() {
            r.validate(WHAT, &format!("roads[{i}]"))?;
        }
        for (i, o) in self.objects.iter().enumerate() {
            if !self.risk_values.contains_key(&o.class) {
                return Err(field_err(
                    format!("objects[{i}].class"),
                    format!(
                        "class \"{}\" is not in risk_values (known: {})",
                        o.class,
                        self.class_list()
                    ),
                ));
            }
            o.shape.validate(WHAT, &format!("objects[{i}].shape"))?;
            if let Some(v) = o.velocity
                && !(v[0].is_finite() && v[1].is_finite())
            {
                return Err(field_err(
                    format!("objects[{i}].velocity"),
                    format!("must be finite, got [{}, {}]", v[0], v[1]),
                ));
            }
            if let Some(tr) = &o.trajectory {
                validate_trajectory(i, tr)?;
            }
        }
        self.validate_horizon()?;
        self.validate_vehicle()?;
        self.validate_ego()?;
        self.validate_reference_line()
    }

    /// At most [`MAX_REFERENCE_LINE_POINTS`] finite points, at least 2 distinct.
    fn validate_reference_line(&self) -> Result<(), TypesError> {
        let Some(line) = &self.reference_line else {
            return Ok(());
        };
        const PATH: &str = "ego.reference_line";
        if line.len() > MAX_REFERENCE_LINE_POINTS {
            return Err(field_err(
                PATH,
                format!(
                    "has {} points, at most {MAX_REFERENCE_LINE_POINTS} are allowed",
                    line.len()
                ),
            ));
        }
        for (i, &[x, y]) in line.iter().enumerate() {
            if !(x.is_finite() && y.is_finite()) {
                return Err(field_err(
                    format!("{PATH}[{i}]"),
                    format!("must be finite, got [{x}, {y}]"),
                ));
            }
        }
        let first = line.first().map(|&[x, y]| DVec2::new(x, y));
        let distinct = line
            .iter()
            .any(|&[x, y]| first.is_some_and(|f| (DVec2::new(x, y) - f).length() > 1e-9));
        if !distinct {
            return Err(field_err(
                PATH,
                format!(
                    "needs at least 2 distinct points [x, y] (m), got {} ({})",
                    line.len(),
                    if line.is_empty() {
                        "none"
                    } else {
                        "all the same"
                    }
                ),
            ));
        }
        Ok(())
    }

    fn class_list(&self) -> String {
        self.risk_values
            .keys()
            .map(String::as_str)
            .collect::<Vec<_>>()
            .join(", ")
    }

    fn validate_risk_values(&self) -> Result<(), TypesError> {
        for (k, v) in &self.risk_values {
            if !(v.is_finite() && *v >= 0.0) {
                return Err(field_err(
                    format!("risk_values.{k}"),
                    format!("must be finite and >= 0, got {v}"),
                ));
            }
        }
        for required in ["free", "road_shoulder"] {
            if !self.risk_values.contains_key(required) {
                return Err(field_err(
                    format!("risk_values.{required}"),
                    format!(
                        "missing: every scenario needs the classes `free` and `road_shoulder` (has: {})",
                        self.class_list()
                    ),
                ));
            }
        }
        Ok(())
    }

    fn validate_horizon(&self) -> Result<(), TypesError> {
        check_positive("horizon.t_final", self.horizon.t_final)?;
        if self.horizon.intervals == 0 {
            return Err(field_err(
                "horizon.intervals",
                "must be >= 1 (the number of shooting intervals N), got 0",
            ));
        }
        if self.horizon.intervals > MAX_INTERVALS_FILE {
            return Err(field_err(
                "horizon.intervals",
                format!(
                    "must be at most {MAX_INTERVALS_FILE}, got {}",
                    self.horizon.intervals
                ),
            ));
        }
        Ok(())
    }

    fn validate_vehicle(&self) -> Result<(), TypesError> {
        let v = &self.vehicle;
        check_positive("vehicle.wheelbase", v.wheelbase)?;
        check_positive("vehicle.steer_latency", v.steer_latency)?;
        check_positive("vehicle.length", v.length)?;
        check_positive("vehicle.width", v.width)?;
        let ro = v.rear_overhang();
        if !(ro.is_finite() && ro >= 0.0 && ro <= v.length) {
            let how = if v.rear_overhang.is_some() {
                ""
            } else {
                " (default (length - wheelbase) / 2)"
            };
            return Err(field_err(
                "vehicle.rear_overhang",
                format!("must be in [0, length = {}], got {ro}{how}", v.length),
            ));
        }
        for (name, x) in [
            ("vehicle.accel_min", v.accel_min),
            ("vehicle.accel_max", v.accel_max),
            ("vehicle.steer_min", v.steer_min),
            ("vehicle.steer_max", v.steer_max),
        ] {
            check_finite(name, x)?;
        }
        if v.accel_min >= v.accel_max {
            return Err(field_err(
                "vehicle.accel_max",
                format!("must be > accel_min ({}), got {}", v.accel_min, v.accel_max),
            ));
        }
        if v.steer_min >= v.steer_max {
            return Err(field_err(
                "vehicle.steer_max",
                format!("must be > steer_min ({}), got {}", v.steer_min, v.steer_max),
            ));
        }
        Ok(())
    }

    fn validate_ego(&self) -> Result<(), TypesError> {
        let e = &self.ego;
        for (name, x) in [
            ("ego.x", e.x),
            ("ego.y", e.y),
            ("ego.phi", e.phi),
            ("ego.v", e.v),
            ("ego.delta", e.delta),
        ] {
            check_finite(name, x)?;
        }
        if e.v < 0.0 {
            return Err(field_err("ego.v", format!("must be >= 0, got {}", e.v)));
        }
        let a = &self.area;
        if !a.contains(DVec2::new(e.x, e.y)) {
            return Err(field_err(
                "ego",
                format!(
                    "position ({}, {}) is outside the area [{}, {}] x [{}, {}]",
                    e.x, e.y, a.x_min, a.x_max, a.y_min, a.y_max
                ),
            ));
        }
        let v = &self.vehicle;
        if e.delta < v.steer_min || e.delta > v.steer_max {
            return Err(field_err(
                "ego.delta",
                format!(
                    "must be within the steering bounds [{}, {}], got {}",
                    v.steer_min, v.steer_max, e.delta
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn case1() -> Scenario {
        paper_case(1).expect("paper case 1 parses and validates")
    }

    fn err_of(s: &Scenario) -> String {
        s.validate().expect_err("must be invalid").to_string()
    }

    #[test]
    fn paper_cases_round_trip() {
        for n in 1..=3 {
            let s = paper_case(n).unwrap_or_else(|| panic!("paper case {n}"));
            assert_eq!(s.name, format!("paper-case-{n}"));
            s.validate().unwrap();
            let text = s.to_json_string_pretty().unwrap();
            let back = Scenario::from_json_str(&text).unwrap();
            assert_eq!(s, back);
        }
        assert!(paper_case(0).is_none());
        assert!(paper_case(4).is_none());
    }

    #[test]
    fn from_path_names_the_file() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        let p = dir.join("bad.json");
        let mut s = case1();
        s.horizon.intervals = 0;
        std::fs::write(&p, serde_json::to_string(&s).unwrap()).unwrap();
        let e = Scenario::from_path(&p).unwrap_err().to_string();
        assert!(
            e.contains("bad.json") && e.contains("`horizon.intervals`"),
            "{e}"
        );
        let e = Scenario::from_path(dir.join("missing.json"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing.json"), "{e}");
        std::fs::write(&p, serde_json::to_string(&case1()).unwrap()).unwrap();
        assert_eq!(Scenario::from_path(&p).unwrap(), case1());
    }

    #[test]
    fn unknown_shape_type_is_named() {
        let text =
            case1()
                .to_json_string_pretty()
                .unwrap()
                .replacen("\"circle\"", "\"ellipse\"", 1);
        let e = Scenario::from_json_str(&text).unwrap_err().to_string();
        assert!(
            e.contains("ellipse") && e.starts_with("scenario: invalid JSON"),
            "{e}"
        );
    }

    #[test]
    fn each_validation_error_names_the_field() {
        type Edit = fn(&mut Scenario);
        let cases: Vec<(Edit, &str)> = vec![
            (|s| s.format = "risk-scenario/2".into(), "`format`"),
            (|s| s.name = " ".into(), "`name`"),
            (|s| s.area.x_max = s.area.x_min, "`area.x_max`"),
            (|s| s.area.y_min = f64::NAN, "`area.y_min`"),
            (|s| s.area.y_max = -100.0, "`area.y_max`"),
            (
                |s| {
                    s.objects[2].shape = Shape::Circle {
                        center: [0.0, 0.0],
                        radius: -1.0,
                    }
                },
                "`objects[2].shape.radius`",
            ),
            (
                |s| {
                    s.roads[1] = Shape::Rect {
                        center: [0.0, 0.0],
                        size: [0.0, 1.0],
                        heading: 0.0,
                    }
                },
                "`roads[1].size[0]`",
            ),
            (
                |s| {
                    s.objects[0].shape = Shape::Polygon {
                        points: vec![[0.0, 0.0], [1.0, 0.0]],
                    }
                },
                "`objects[0].shape.points`",
            ),
            (
                |s| s.objects[4].class = "unicorn".into(),
                "`objects[4].class`",
            ),
            (
                |s| s.objects[1].velocity = Some([f64::INFINITY, 0.0]),
                "`objects[1].velocity`",
            ),
            (
                |s| {
                    s.risk_values.insert("car".into(), -5.0);
                },
                "`risk_values.car`",
            ),
            (
                |s| {
                    s.risk_values.remove("free");
                },
                "`risk_values.free`",
            ),
            (
                |s| {
                    s.risk_values.remove("road_shoulder");
                },
                "`risk_values.road_shoulder`",
            ),
            (|s| s.horizon.t_final = 0.0, "`horizon.t_final`"),
            (|s| s.horizon.intervals = 0, "`horizon.intervals`"),
            (|s| s.vehicle.wheelbase = -2.7, "`vehicle.wheelbase`"),
            (|s| s.vehicle.steer_latency = 0.0, "`vehicle.steer_latency`"),
            (|s| s.vehicle.length = f64::NAN, "`vehicle.length`"),
            (|s| s.vehicle.width = 0.0, "`vehicle.width`"),
            (
                |s| s.vehicle.rear_overhang = Some(-0.1),
                "`vehicle.rear_overhang`",
            ),
            (|s| s.vehicle.accel_min = 3.0, "`vehicle.accel_max`"),
            (|s| s.vehicle.steer_max = -0.5, "`vehicle.steer_max`"),
            (|s| s.vehicle.steer_min = f64::NAN, "`vehicle.steer_min`"),
            (|s| s.ego.phi = f64::NAN, "`ego.phi`"),
            (|s| s.ego.v = -1.0, "`ego.v`"),
            (|s| s.ego.x = 1000.0, "`ego`"),
            (|s| s.ego.delta = 0.5, "`ego.delta`"),
        ];
        for (i, (edit, needle)) in cases.into_iter().enumerate() {
            let mut s = case1();
            edit(&mut s);
            let e = err_of(&s);
            assert!(
                e.starts_with("scenario field ") && e.contains(needle),
                "case {i}: expected {needle} in: {e}"
            );
        }
    }

    #[test]
    fn objects_move_with_their_velocity() {
        let mut s = case1();
        s.objects[0].velocity = Some([1.0, -2.0]);
        let later = s.at_time(0.5);
        assert_eq!(
            later.objects[0].shape,
            Shape::Circle {
                center: [14.5, 10.0],
                radius: 0.5
            }
        );
        assert_eq!(later.objects[1], s.objects[1]);
    }

    #[test]
    fn trajectories_are_optional_and_move_the_shape_rigidly() {
        let mut s = case1();
        let plain = s.to_json_string_pretty().unwrap();
        assert!(!plain.contains("trajectory"), "no key without a trajectory");
        s.objects[1].shape = Shape::Rect {
            center: [2.0, 0.0],
            size: [4.0, 2.0],
            heading: 0.0,
        };
        s.objects[1].trajectory = Some(vec![
            ObjectState {
                t: 0.0,
                x: 0.0,
                y: 0.0,
                phi: 0.0,
                v: 1.0,
            },
            ObjectState {
                t: 1.0,
                x: 0.0,
                y: 2.0,
                phi: std::f64::consts::FRAC_PI_2,
                v: 1.0,
            },
        ]);
        let back = Scenario::from_json_str(&s.to_json_string_pretty().unwrap()).unwrap();
        assert_eq!(back, s);
        let Some(Shape::Rect {
            center, heading, ..
        }) = s.objects[1].shape_at(1.0)
        else {
            panic!("a rect at t = 1");
        };
        assert!((center[0] - 0.0).abs() < 1e-12 && (center[1] - 4.0).abs() < 1e-12);
        assert!((heading - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!(s.objects[1].shape_at(1.5).is_none(), "after the recording");
        // A stream sees the recorded pose, and the last one after the recording.
        s.objects[1].velocity = Some([100.0, 0.0]);
        assert_eq!(
            Some(s.at_time(1.0).objects[1].shape.clone()),
            s.objects[1].shape_at(1.0)
        );
        assert_eq!(
            Some(s.at_time(9.0).objects[1].shape.clone()),
            s.objects[1].shape_at(1.0)
        );
        assert_eq!(s.objects[0].shape_at(7.0), Some(s.objects[0].shape.clone()));
        let mut bad = s.clone();
        bad.objects[1].trajectory.as_mut().unwrap()[1].t = 0.0;
        assert!(err_of(&bad).contains("`objects[1].trajectory[1].t`"));
        bad.objects[1].trajectory = Some(vec![]);
        assert!(err_of(&bad).contains("`objects[1].trajectory`"));
    }

    #[test]
    fn area_helpers() {
        let a = case1().area;
        assert_eq!(a.width(), 60.0);
        assert_eq!(a.height(), 44.0);
        assert!(a.contains(DVec2::new(-25.0, 39.0)));
        assert!(!a.contains(DVec2::new(-25.1, 0.0)));
        assert_eq!(a.clamp(DVec2::new(100.0, f64::NAN)), DVec2::new(35.0, -5.0));
    }
}
