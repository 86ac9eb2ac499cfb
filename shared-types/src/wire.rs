//! The `#[repr(C)]` wire types of the riskplan iceoryx2 service.
//!
//! Every type here is `ZeroCopySend` with an explicit `type_name`, so the planner and
//! its clients agree on the layout whatever module path they are compiled from. Every
//! message starts with a `version` field that must equal [`WIRE_VERSION`].
//!
//! Units: metres, seconds, radians, metres per second; timestamps are nanoseconds
//! of the publisher's clock (the vehicle's clock: the planner only compares
//! timestamps with each other, never with its own clock).

use iceoryx2::prelude::ZeroCopySend;

/// Version of the wire format; bump on any layout change.
///
/// Version 3 added the reference-line message ([`ReferenceLine`], its own topic) and
/// appended its counters to the status (`riskplan::PlannerStatus/2`); version 2 added
/// the point velocities ([`LabeledPoint::vx`], [`LabeledPoint::vy`])
/// and the desired speed [`VehicleState::v_ref`]; the iceoryx2 type names of the
/// changed types carry the layout version (`riskplan::LabeledPoint/2`,
/// `riskplan::VehicleState/2`), so a process built with version 1 cannot even open
/// the services of a version-2 planner (see [`crate::services::open_or_create_services`],
/// which names both versions in its error).
pub const WIRE_VERSION: u32 = 3;

/// The iceoryx2 type names of this build's message types, for error messages.
pub const WIRE_TYPE_NAMES: [&str; 6] = [
    "riskplan::LabeledPoint/2",
    "riskplan::CloudHeader/1",
    "riskplan::VehicleState/2",
    "riskplan::Trajectory/1",
    "riskplan::PlannerStatus/2",
    "riskplan::ReferenceLine/1",
];

/// Largest speed (m/s) a point may carry, `sqrt(vx^2 + vy^2)`: 100 m/s (360 km/h) is
/// beyond any road user; a point faster than that (or with a non-finite velocity) makes
/// the planner reject the cloud with [`PlanStatus::PointsOutsideArea`].
pub const MAX_POINT_SPEED: f32 = 100.0;

/// [`VehicleState::v_ref`] meaning "no desired speed given": the planner uses the
/// state's own speed ([`VehicleState::desired_speed`]). Any negative value means the
/// same; NaN and infinities are refused ([`PlanStatus::NonFinite`]).
pub const V_REF_UNSET: f64 = -1.0;

/// Capacity of a [`Trajectory`]: the largest number of shooting intervals N.
pub const MAX_INTERVALS: usize = 256;

/// Number of nodes a [`Trajectory`] can hold (`MAX_INTERVALS + 1`).
pub const MAX_NODES: usize = MAX_INTERVALS + 1;

/// The default class-id table: `(id, name)`: the paper's Table I, then the traffic
/// classes of CommonRoad imports (`scenario::traffic_risk_values`). The risk *values*
/// are the planner's configuration, never the perception's; perception only labels
/// points with ids.
pub const DEFAULT_CLASSES: [(u32, &str); 8] = [
    (0, "free"),
    (1, "road_shoulder"),
    (2, "pedestrian"),
    (3, "truck"),
    (4, "car"),
    (5, "tree"),
    (6, "cyclist"),
    (7, "static_obstacle"),
];

/// Id of a class name in [`DEFAULT_CLASSES`].
pub fn default_class_id(name: &str) -> Option<u32> {
    DEFAULT_CLASSES
        .iter()
        .find(|(_, n)| *n == name)
        .map(|(id, _)| *id)
}

/// One labelled perception point: position (m), class id and velocity (m/s, world
/// frame, from the tracker; 0 for the static scene).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("riskplan::LabeledPoint/2")]
pub struct LabeledPoint {
    /// x (m).
    pub x: f32,
    /// y (m).
    pub y: f32,
    /// Class id, mapped to a risk value by the planner's risk table.
    pub class: u32,
    /// Velocity along x (m/s, world frame); finite, and `|(vx, vy)| <=`
    /// [`MAX_POINT_SPEED`].
    pub vx: f32,
    /// Velocity along y (m/s, world frame).
    pub vy: f32,
}

impl LabeledPoint {
    /// A point at rest.
    pub fn new(x: f32, y: f32, class: u32) -> Self {
        Self {
            x,
            y,
            class,
            vx: 0.0,
            vy: 0.0,
        }
    }

    /// The point with velocity `(vx, vy)` (m/s).
    pub fn with_velocity(mut self, vx: f32, vy: f32) -> Self {
        self.vx = vx;
        self.vy = vy;
        self
    }

    /// True when the velocity is finite and at most [`MAX_POINT_SPEED`] (NaN fails).
    pub fn velocity_is_valid(&self) -> bool {
        self.vx.is_finite()
            && self.vy.is_finite()
            && self.vx * self.vx + self.vy * self.vy <= MAX_POINT_SPEED * MAX_POINT_SPEED
    }
}

/// The user header of a point-cloud sample (the payload is a `[LabeledPoint]` slice).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("riskplan::CloudHeader/1")]
pub struct CloudHeader {
    /// Must be [`WIRE_VERSION`].
    pub version: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Increases by one per cloud of this publisher.
    pub sequence: u64,
    /// Acquisition time (ns, vehicle clock).
    pub timestamp_ns: u64,
    /// The risk map's domain (m).
    pub x_min: f64,
    /// Upper x bound of the domain (m).
    pub x_max: f64,
    /// Lower y bound of the domain (m).
    pub y_min: f64,
    /// Upper y bound of the domain (m).
    pub y_max: f64,
    /// Number of points the sender meant to send (must equal the slice length).
    pub num_points: u64,
}

/// The ego's state at `timestamp_ns`: rear-axle midpoint, yaw, speed, steering angle,
/// and the desired speed. `Default` is all zeros except `v_ref` ([`V_REF_UNSET`]).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("riskplan::VehicleState/2")]
pub struct VehicleState {
    /// Must be [`WIRE_VERSION`].
    pub version: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Increases by one per state of this publisher. It identifies the state (echoed in
    /// [`Trajectory::state_sequence`]) and counts losses (gaps); it does not order
    /// states: a duplicate or restarted sequence with a newer timestamp is planned.
    pub sequence: u64,
    /// Measurement time (ns, vehicle clock). This orders states: one not newer than
    /// the last *planned* state is answered with [`PlanStatus::StateOutOfOrder`].
    pub timestamp_ns: u64,
    /// Rear-axle midpoint (m).
    pub x: f64,
    /// Rear-axle midpoint y (m).
    pub y: f64,
    /// Yaw (rad, counter-clockwise from +x).
    pub phi: f64,
    /// Speed (m/s).
    pub v: f64,
    /// Steering angle (rad).
    pub delta: f64,
    /// Desired speed (m/s, e.g. the speed limit), for the planner's drive objective.
    /// A negative value ([`V_REF_UNSET`]) means "not given": the planner uses the
    /// state's own speed. Must be finite ([`PlanStatus::NonFinite`]) and at most the
    /// planner's `cycle.max_speed` ([`PlanStatus::InvalidState`]).
    pub v_ref: f64,
}

impl Default for VehicleState {
    fn default() -> Self {
        Self {
            version: 0,
            reserved: 0,
            sequence: 0,
            timestamp_ns: 0,
            x: 0.0,
            y: 0.0,
            phi: 0.0,
            v: 0.0,
            delta: 0.0,
            v_ref: V_REF_UNSET,
        }
    }
}

impl VehicleState {
    /// A state with [`WIRE_VERSION`] set and no desired speed ([`V_REF_UNSET`]).
    pub fn new(sequence: u64, timestamp_ns: u64, x: [f64; 5]) -> Self {
        Self {
            version: WIRE_VERSION,
            reserved: 0,
            sequence,
            timestamp_ns,
            x: x[0],
            y: x[1],
            phi: x[2],
            v: x[3],
            delta: x[4],
            v_ref: V_REF_UNSET,
        }
    }

    /// The state with desired speed `v_ref` (m/s; negative: not given).
    pub fn with_v_ref(mut self, v_ref: f64) -> Self {
        self.v_ref = v_ref;
        self
    }

    /// True when [`VehicleState::v_ref`] gives a desired speed (finite and >= 0).
    pub fn has_v_ref(&self) -> bool {
        self.v_ref.is_finite() && self.v_ref >= 0.0
    }

    /// The speed to plan for (m/s): `v_ref` when given, else the state's own speed
    /// (at least 0). Finite for a finite state.
    pub fn desired_speed(&self) -> f64 {
        if self.has_v_ref() {
            self.v_ref
        } else {
            self.v.max(0.0)
        }
    }

    /// `[x, y, phi, v, delta]`.
    pub fn as_array(&self) -> [f64; 5] {
        [self.x, self.y, self.phi, self.v, self.delta]
    }
}

/// How a planning cycle ended. Carried on the wire as `u32` ([`Trajectory::status`]);
/// decode with [`PlanStatus::from_u32`], which maps unknown values to `None`.
///
/// A rejected cloud (codes 3-7, 9, 12-14 for a cloud) is reported once, by the answer to
/// the next state, which is a fallback; the last good map stays in use for the states
/// after it. A rejected state changes nothing: the reference state and the warm start
/// are those of the last planned state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum PlanStatus {
    /// OCP1 and OCP2 converged; the trajectory is the two-level solution.
    Ok = 0,
    /// The cycle budget ran out or the SQP hit its iteration limit; the trajectory is
    /// the best feasible iterate found.
    BudgetExhausted = 1,
    /// The solver found no feasible iterate; the trajectory is the fallback (brake at
    /// `accel_min`, hold the steering angle).
    Fallback = 2,
    /// The state (its `v_ref` included) or the cloud header held NaN or infinite values
    /// (fallback).
    NonFinite = 3,
    /// A point lies outside the cloud's area, a point coordinate is not finite, or a
    /// point's velocity is not finite or faster than [`MAX_POINT_SPEED`] (fallback).
    PointsOutsideArea = 4,
    /// The cloud has no points (fallback).
    EmptyCloud = 5,
    /// The cloud has more points than `max_points`, or its header disagrees with its
    /// length (fallback).
    CloudOverCapacity = 6,
    /// A point has a class id missing from the risk table (fallback).
    UnknownClass = 7,
    /// The state's timestamp is not newer than the last planned state's (a duplicate or
    /// a reordered delivery); fallback from that state; the warm start is kept.
    StateOutOfOrder = 8,
    /// The map's cloud and the state are more than `max_cloud_age` apart (in either
    /// direction), or, as the answer to a cloud, the cloud is not newer than the map's
    /// own cloud (duplicate or reordered delivery; the map is kept). Fallback.
    StaleCloud = 9,
    /// No cloud has arrived yet (fallback).
    NoCloud = 10,
    /// The solver failed (numerical failure in a QP); fallback.
    SolverFailed = 11,
    /// The cloud's area is degenerate or gives too many coefficients (fallback).
    InvalidArea = 12,
    /// The message's `version` is not [`WIRE_VERSION`] (fallback).
    VersionMismatch = 13,
    /// The risk map fit failed (fallback).
    FitFailed = 14,
    /// The state is outside the planner's bounds: position outside the map area shrunk
    /// by the body length, speed below -0.1 m/s (smaller negative speeds are standstill
    /// noise, planned from 0) or above `cycle.max_speed`, |yaw| above 1e4 rad, or
    /// steering angle outside its bounds, or a desired speed `v_ref` above
    /// `cycle.max_speed` (fallback; the warm start is kept).
    InvalidState = 15,
}

impl PlanStatus {
    /// All statuses, in code order.
    pub const ALL: [PlanStatus; 16] = [
        PlanStatus::Ok,
        PlanStatus::BudgetExhausted,
        PlanStatus::Fallback,
        PlanStatus::NonFinite,
        PlanStatus::PointsOutsideArea,
        PlanStatus::EmptyCloud,
        PlanStatus::CloudOverCapacity,
        PlanStatus::UnknownClass,
        PlanStatus::StateOutOfOrder,
        PlanStatus::StaleCloud,
        PlanStatus::NoCloud,
        PlanStatus::SolverFailed,
        PlanStatus::InvalidArea,
        PlanStatus::VersionMismatch,
        PlanStatus::FitFailed,
        PlanStatus::InvalidState,
    ];

    /// Decodes a wire value; `None` for a code this build does not know.
    pub fn from_u32(code: u32) -> Option<Self> {
        Self::ALL.get(code as usize).copied()
    }

    /// The wire value.
    pub fn code(self) -> u32 {
        self as u32
    }

    /// True when the trajectory is an optimiser result (converged or best feasible).
    pub fn is_planned(self) -> bool {
        matches!(self, PlanStatus::Ok | PlanStatus::BudgetExhausted)
    }
}

/// Which stage produced the trajectory ([`Trajectory::stage`]).
pub mod stage {
    /// The fallback (no optimiser result).
    pub const FALLBACK: u32 = 0;
    /// OCP1 (risk) only.
    pub const RISK: u32 = 1;
    /// OCP2 (steering, with J1 <= J1* + eps).
    pub const STEERING: u32 = 2;
}

/// Time spent in one cycle (ns, the planner's monotonic clock).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("riskplan::CycleTiming/1")]
pub struct CycleTiming {
    /// Receiving and validating the inputs (cloud read in place).
    pub receive_ns: u64,
    /// Risk-map fit (0 when the cloud did not change).
    pub fit_ns: u64,
    /// OCP1.
    pub ocp1_ns: u64,
    /// OCP2.
    pub ocp2_ns: u64,
    /// The whole cycle, from the wake-up to the publish.
    pub cycle_ns: u64,
}

/// A planned trajectory: `num_nodes` node times and states, `num_nodes - 1` controls
/// (constant on each shooting interval). Entries past the valid count are zero.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("riskplan::Trajectory/1")]
pub struct Trajectory {
    /// Must be [`WIRE_VERSION`].
    pub version: u32,
    /// A [`PlanStatus`] code.
    pub status: u32,
    /// A [`stage`] constant.
    pub stage: u32,
    /// Number of valid nodes (N + 1; 0 only if no state was ever valid).
    pub num_nodes: u32,
    /// Increases by one per trajectory of this planner process.
    pub sequence: u64,
    /// Random per planner process start; a change means the planner restarted.
    pub boot_id: u64,
    /// Sequence of the vehicle state this trajectory answers.
    pub state_sequence: u64,
    /// Timestamp of that state (ns); node time 0 is this instant.
    pub state_timestamp_ns: u64,
    /// Sequence of the cloud whose map was used (0: none).
    pub cloud_sequence: u64,
    /// SQP iterations of OCP1 and OCP2.
    pub sqp_iterations_ocp1: u32,
    /// SQP iterations of OCP2.
    pub sqp_iterations_ocp2: u32,
    /// 1 when the SQP started from the previous solution shifted by the elapsed time
    /// (warm start), 0 for a cold (seeded) solve or no solve.
    pub warm_start: u32,
    /// Seeds OCP1 was solved from (0 on a warm start that needed none).
    pub seeds_solved: u32,
    /// J1 (eq. 17), J2 (eq. 20), J1* (OCP1's optimum), epsilon (eq. 21).
    pub j1: f64,
    /// J2 of this trajectory (OCP2's objective, eq. 20 for `paper`).
    pub j2: f64,
    /// J1* (OCP1's optimum).
    pub j1_star: f64,
    /// Risk budget epsilon of OCP2 (eq. 21).
    pub epsilon: f64,
    /// Time breakdown of this cycle.
    pub timing: CycleTiming,
    /// Inputs not answered individually, cumulative since the start: states and clouds
    /// superseded by a newer one before a cycle took them, and sequence gaps (samples
    /// lost before they reached the planner).
    pub superseded_states: u64,
    /// Clouds superseded by a newer one before a fit took them.
    pub superseded_clouds: u64,
    /// States lost before they reached the planner (sequence gaps).
    pub dropped_states: u64,
    /// Clouds lost before they reached the planner (sequence gaps).
    pub dropped_clouds: u64,
    /// Node times (s) from the state's timestamp.
    pub t: [f64; MAX_NODES],
    /// States `[x, y, phi, v, delta]` at the nodes.
    pub states: [[f64; 5]; MAX_NODES],
    /// Controls `[a, delta_s]` on the intervals (m/s^2, rad).
    pub controls: [[f64; 2]; MAX_INTERVALS],
}

impl Default for Trajectory {
    fn default() -> Self {
        Self {
            version: WIRE_VERSION,
            status: PlanStatus::NoCloud as u32,
            stage: stage::FALLBACK,
            num_nodes: 0,
            sequence: 0,
            boot_id: 0,
            state_sequence: 0,
            state_timestamp_ns: 0,
            cloud_sequence: 0,
            sqp_iterations_ocp1: 0,
            sqp_iterations_ocp2: 0,
            warm_start: 0,
            seeds_solved: 0,
            j1: 0.0,
            j2: 0.0,
            j1_star: 0.0,
            epsilon: 0.0,
            timing: CycleTiming::default(),
            superseded_states: 0,
            superseded_clouds: 0,
            dropped_states: 0,
            dropped_clouds: 0,
            t: [0.0; MAX_NODES],
            states: [[0.0; 5]; MAX_NODES],
            controls: [[0.0; 2]; MAX_INTERVALS],
        }
    }
}

impl Trajectory {
    /// The decoded status; `None` for an unknown code.
    pub fn plan_status(&self) -> Option<PlanStatus> {
        PlanStatus::from_u32(self.status)
    }

    /// The valid node times.
    pub fn times(&self) -> &[f64] {
        &self.t[..self.nodes()]
    }

    /// The valid states.
    pub fn node_states(&self) -> &[[f64; 5]] {
        &self.states[..self.nodes()]
    }

    /// The valid controls (one fewer than the nodes).
    pub fn node_controls(&self) -> &[[f64; 2]] {
        &self.controls[..self.nodes().saturating_sub(1)]
    }

    /// Number of valid nodes, clamped to the capacity (a corrupt count is not UB).
    pub fn nodes(&self) -> usize {
        (self.num_nodes as usize).min(MAX_NODES)
    }

    /// True when every valid number is finite.
    pub fn is_finite(&self) -> bool {
        let scalars = [self.j1, self.j2, self.j1_star, self.epsilon];
        scalars.iter().all(|v| v.is_finite())
            && self.times().iter().all(|v| v.is_finite())
            && self.node_states().iter().flatten().all(|v| v.is_finite())
            && self.node_controls().iter().flatten().all(|v| v.is_finite())
    }
}

/// Capacity of a [`ReferenceLine`]: 256 points (4 KiB). A lane's centre line sampled
/// every 1-2 m covers 250-500 m with it, several horizons at motorway speed (30 m/s
/// for 5 s is 150 m); a longer route is sent as its window around the ego (as
/// `riskplan replay` does) and re-sent as the ego drives on, which also keeps the
/// planner's nearest-piece search (linear in the points, per node) short.
pub const MAX_REFERENCE_POINTS: usize = 256;

/// Largest |coordinate| (m) of a reference-line point (the bound of a cloud's area).
pub const MAX_REFERENCE_COORDINATE: f64 = 1e6;

/// The drive objective's reference line, client -> planner, on its own topic
/// (`reference_line`): `count` points `[x, y]` (m, world frame, the frame of the
/// states and clouds) in driving order. The planner pulls the plan towards the line
/// (the lateral term of `[sqp] drive_w_lat`) from the next cycle on, until another
/// line replaces it; `count = 0` clears it. A refused line changes nothing (the line
/// in use stays); see [`ReferenceLine::check`] and [`PlannerStatus`]'s
/// `reference_lines_rejected`, `last_reference_line_status`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("riskplan::ReferenceLine/1")]
pub struct ReferenceLine {
    /// Must be [`WIRE_VERSION`].
    pub version: u32,
    /// Number of valid points: 0 (clear the line) or 2..=[`MAX_REFERENCE_POINTS`].
    pub count: u32,
    /// Increases by one per line of this publisher (echoed in the status).
    pub sequence: u64,
    /// The points `[x, y]` (m); entries past `count` are ignored.
    pub points: [[f64; 2]; MAX_REFERENCE_POINTS],
}

impl Default for ReferenceLine {
    fn default() -> Self {
        Self::clear(0)
    }
}

impl ReferenceLine {
    /// The message that clears the line.
    pub fn clear(sequence: u64) -> Self {
        Self {
            version: WIRE_VERSION,
            count: 0,
            sequence,
            points: [[0.0; 2]; MAX_REFERENCE_POINTS],
        }
    }

    /// The line through `points` (m), checked as the planner checks it: `Err` with the
    /// status the planner would answer (too many or too few points, a non-finite or
    /// too distant point, all points the same). An empty slice is refused too (send
    /// [`ReferenceLine::clear`] to clear).
    pub fn from_points(sequence: u64, points: &[[f64; 2]]) -> Result<Self, ReferenceLineStatus> {
        if points.len() > MAX_REFERENCE_POINTS {
            return Err(ReferenceLineStatus::OverCapacity);
        }
        if points.len() < 2 {
            return Err(ReferenceLineStatus::TooFewPoints);
        }
        let mut line = Self::clear(sequence);
        line.points[..points.len()].copy_from_slice(points);
        line.count = points.len() as u32;
        match line.check() {
            ReferenceLineStatus::Accepted => Ok(line),
            refused => Err(refused),
        }
    }

    /// The valid points (at most the capacity: a corrupt count is not UB).
    pub fn line_points(&self) -> &[[f64; 2]] {
        &self.points[..(self.count as usize).min(MAX_REFERENCE_POINTS)]
    }

    /// What the planner makes of this message before building the line:
    /// [`ReferenceLineStatus::Accepted`] or [`ReferenceLineStatus::Cleared`] if it is
    /// usable, else why not. Reads in place, allocates nothing.
    pub fn check(&self) -> ReferenceLineStatus {
        if self.version != WIRE_VERSION {
            return ReferenceLineStatus::VersionMismatch;
        }
        match self.count as usize {
            0 => return ReferenceLineStatus::Cleared,
            1 => return ReferenceLineStatus::TooFewPoints,
            n if n > MAX_REFERENCE_POINTS => return ReferenceLineStatus::OverCapacity,
            _ => {}
        }
        let points = self.line_points();
        let usable = |c: f64| c.is_finite() && c.abs() <= MAX_REFERENCE_COORDINATE;
        if !points.iter().flatten().all(|&c| usable(c)) {
            return ReferenceLineStatus::NonFinite;
        }
        // at least two distinct points (the planner's `SAME_POINT`, 1 nm)
        let [x0, y0] = points[0];
        if !points.iter().any(|&[x, y]| (x - x0).hypot(y - y0) > 1e-9) {
            return ReferenceLineStatus::TooFewPoints;
        }
        ReferenceLineStatus::Accepted
    }
}

/// What the planner made of a [`ReferenceLine`] message
/// ([`PlannerStatus::last_reference_line_status`]). A refused line (codes 2-6) changes
/// nothing: the line in use (or none) stays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum ReferenceLineStatus {
    /// The line is in use from the next cycle.
    Accepted = 0,
    /// `count = 0`: no line from the next cycle (no lateral term).
    Cleared = 1,
    /// The message's `version` is not [`WIRE_VERSION`].
    VersionMismatch = 2,
    /// A point is NaN, infinite or farther than [`MAX_REFERENCE_COORDINATE`] from the
    /// origin.
    NonFinite = 3,
    /// One point, or all points the same: no direction.
    TooFewPoints = 4,
    /// `count` exceeds [`MAX_REFERENCE_POINTS`].
    OverCapacity = 5,
    /// The line turns straight back on itself at a point (no lateral side there).
    Degenerate = 6,
}

impl ReferenceLineStatus {
    /// All statuses, in code order.
    pub const ALL: [ReferenceLineStatus; 7] = [
        ReferenceLineStatus::Accepted,
        ReferenceLineStatus::Cleared,
        ReferenceLineStatus::VersionMismatch,
        ReferenceLineStatus::NonFinite,
        ReferenceLineStatus::TooFewPoints,
        ReferenceLineStatus::OverCapacity,
        ReferenceLineStatus::Degenerate,
    ];

    /// Decodes a wire value; `None` for a code this build does not know.
    pub fn from_u32(code: u32) -> Option<Self> {
        Self::ALL.get(code as usize).copied()
    }

    /// The wire value.
    pub fn code(self) -> u32 {
        self as u32
    }

    /// True when the planner took the message (a new line, or cleared).
    pub fn is_applied(self) -> bool {
        matches!(
            self,
            ReferenceLineStatus::Accepted | ReferenceLineStatus::Cleared
        )
    }
}

/// A fixed-size summary of the configuration in force (see the service's config).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("riskplan::ConfigSummary/1")]
pub struct ConfigSummary {
    /// Horizon t_final (s) and shooting intervals N.
    pub t_final: f64,
    /// Shooting intervals N.
    pub intervals: u32,
    /// B-spline orders k1, k2.
    pub order_x: u32,
    /// B-spline order k2 (along y).
    pub order_y: u32,
    /// Number of risk classes in the table (the first 16 are listed below).
    pub num_classes: u32,
    /// Knot spacing (m) and regularisation lambda of the fit.
    pub spacing: f64,
    /// Regularisation lambda of the fit.
    pub lambda: f64,
    /// OCP2's epsilon.
    pub epsilon: f64,
    /// Per-cycle budget (ns).
    pub cycle_budget_ns: u64,
    /// Largest cloud accepted.
    pub max_points: u64,
    /// Oldest cloud accepted, relative to the state (ns).
    pub max_cloud_age_ns: u64,
    /// Fixed-rate timer period (ns, 0: off).
    pub timer_period_ns: u64,
    /// SQP iteration limit per stage.
    pub sqp_max_iterations: u32,
    /// Vehicle wheelbase (m).
    pub wheelbase: f32,
    /// Class ids and risk values of the table (first 16; unused entries zero).
    pub class_ids: [u32; 16],
    /// Risk values of `class_ids`, in the same order.
    pub class_risks: [f32; 16],
}

/// The planner's health, published after every cycle and at start.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("riskplan::PlannerStatus/2")]
pub struct PlannerStatus {
    /// Must be [`WIRE_VERSION`].
    pub version: u32,
    /// [`PlanStatus`] code of the last cycle.
    pub last_status: u32,
    /// Random per process start (as in [`Trajectory::boot_id`]).
    pub boot_id: u64,
    /// The planner's process id.
    pub pid: u64,
    /// Increases per status message.
    pub sequence: u64,
    /// Cycles answered (trajectories published).
    pub cycles_served: u64,
    /// Cycles whose wall time exceeded the cycle budget.
    pub deadline_misses: u64,
    /// Cumulative counters as in [`Trajectory`].
    pub superseded_states: u64,
    /// Clouds superseded by a newer one before a fit took them.
    pub superseded_clouds: u64,
    /// States lost before they reached the planner (sequence gaps).
    pub dropped_states: u64,
    /// Clouds lost before they reached the planner (sequence gaps).
    pub dropped_clouds: u64,
    /// Clouds received, and fits run.
    pub clouds_received: u64,
    /// Risk-map fits run.
    pub fits: u64,
    /// Cycles per [`PlanStatus`] code (index = code, first 16 codes).
    pub status_counts: [u64; 16],
    /// Heap allocations and bytes made while receiving and validating the last cloud
    /// (the zero-copy check: independent of the number of points).
    pub last_receive_allocations: u64,
    /// Heap bytes allocated while receiving and validating the last cloud.
    pub last_receive_bytes: u64,
    /// Number of points of the last cloud received.
    pub last_cloud_points: u64,
    /// Timing of the last cycle.
    pub last_timing: CycleTiming,
    /// The configuration in force.
    pub config: ConfigSummary,
    // Fault accounting (appended; the layout before is unchanged). With these,
    // `states_received == cycles_served - timer_cycles + superseded_states + failed_cycles`:
    // every state that reached the planner was answered or counted.
    /// States received (every state taken from the topic, answered or superseded).
    pub states_received: u64,
    /// Cycles run by the fixed-rate timer without a new state.
    pub timer_cycles: u64,
    /// Cycles that took a state but could not publish its answer (an iceoryx2 failure).
    pub failed_cycles: u64,
    /// Trajectories not delivered to a subscriber because its buffer was full (a
    /// subscriber that stopped reading, or a dead one not yet cleaned up), summed over
    /// subscribers. The planner never waits for a reader.
    pub undelivered_trajectories: u64,
    /// Dead nodes (crashed processes) whose resources this planner removed.
    pub dead_nodes_cleaned: u64,
    // The background fit (appended).
    /// Sequence number of the newest cloud the planner has finished with: its map is in
    /// use, or it was rejected (0 before the first). A client that needs a state planned
    /// on the cloud it just published waits until this reaches the cloud's sequence
    /// (`PlannerClient::wait_cloud_taken`).
    pub last_cloud_sequence: u64,
    /// Sequence number of the cloud whose map is in use (0 = no map yet).
    pub map_cloud_sequence: u64,
    /// Wall time of the last fit (ns), assembly included; it ran beside the cycles.
    pub last_fit_ns: u64,
    /// 1 while a fit runs on the background thread, else 0.
    pub fit_in_flight: u64,
    /// Clouds received that the planner is done with: fitted, rejected or superseded.
    /// `clouds_received - clouds_finished` clouds are being fitted or held for the next
    /// fit (at most 2).
    pub clouds_finished: u64,
    /// Inputs (states, clouds, pings, finished fits) the cycle thread took while it
    /// busy-polled (`cycle.spin_us`), without a wake-up from its `WaitSet` (a wake-up
    /// that finds several counts as one).
    pub wakeups_polled: u64,
    // The reference line (appended in wire version 3).
    /// Reference-line messages received (every one taken from the topic).
    pub reference_lines_received: u64,
    /// Reference-line messages refused (the line in use stayed).
    pub reference_lines_rejected: u64,
    /// [`ReferenceLine::sequence`] of the newest line message the planner has finished
    /// with (applied or refused; 0 before the first). A client that needs its next
    /// state planned with the line it just sent waits until this reaches the line's
    /// sequence (`PlannerClient::wait_reference_line_taken`).
    pub last_reference_line_sequence: u64,
    /// [`ReferenceLineStatus`] code of that message.
    pub last_reference_line_status: u32,
    /// Points of the line in use (0: none, the drive objective has no lateral term).
    pub reference_line_points: u32,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_round_trips_and_unknown_codes_are_none() {
        for s in PlanStatus::ALL {
            assert_eq!(PlanStatus::from_u32(s.code()), Some(s));
        }
        assert_eq!(PlanStatus::from_u32(PlanStatus::ALL.len() as u32), None);
        assert_eq!(PlanStatus::from_u32(u32::MAX), None);
    }

    #[test]
    fn trajectory_capacity_and_corrupt_count() {
        let mut t = Trajectory::default();
        const { assert!(MAX_INTERVALS >= 200) };
        t.num_nodes = u32::MAX;
        assert_eq!(t.nodes(), MAX_NODES);
        assert_eq!(t.node_controls().len(), MAX_INTERVALS);
        assert!(t.is_finite());
        t.states[3][1] = f64::NAN;
        assert!(!t.is_finite());
    }

    #[test]
    fn type_names_carry_the_layout_version() {
        use iceoryx2::prelude::ZeroCopySend;
        // SAFETY: `type_name` only returns the derive's string.
        let names = unsafe {
            [
                <LabeledPoint as ZeroCopySend>::type_name(),
                <CloudHeader as ZeroCopySend>::type_name(),
                <VehicleState as ZeroCopySend>::type_name(),
                <Trajectory as ZeroCopySend>::type_name(),
                <PlannerStatus as ZeroCopySend>::type_name(),
                <ReferenceLine as ZeroCopySend>::type_name(),
            ]
        };
        assert_eq!(names, WIRE_TYPE_NAMES);
        assert_eq!(WIRE_VERSION, 3);
        assert_eq!(
            std::mem::size_of::<ReferenceLine>(),
            16 + 16 * MAX_REFERENCE_POINTS
        );
        assert_eq!(std::mem::size_of::<LabeledPoint>(), 20);
    }

    #[test]
    fn point_velocities_and_desired_speed() {
        let p = LabeledPoint::new(1.0, 2.0, 4).with_velocity(3.0, -4.0);
        assert_eq!((p.vx, p.vy), (3.0, -4.0));
        assert!(p.velocity_is_valid());
        assert!(LabeledPoint::new(0.0, 0.0, 0).velocity_is_valid());
        for (vx, vy) in [
            (f32::NAN, 0.0),
            (0.0, f32::INFINITY),
            (MAX_POINT_SPEED, 1.0),
            (1e30, 1e30),
        ] {
            assert!(!p.with_velocity(vx, vy).velocity_is_valid(), "{vx} {vy}");
        }
        let s = VehicleState::new(1, 2, [0.0, 0.0, 0.0, 5.0, 0.0]);
        assert_eq!(s.v_ref, V_REF_UNSET);
        assert!(!s.has_v_ref());
        assert_eq!(s.desired_speed(), 5.0);
        assert_eq!(s.with_v_ref(13.9).desired_speed(), 13.9);
        assert_eq!(s.with_v_ref(0.0).desired_speed(), 0.0);
        assert_eq!(VehicleState::default().v_ref, V_REF_UNSET);
    }

    #[test]
    fn reference_line_checks_are_the_planners() {
        let line =
            ReferenceLine::from_points(7, &[[0.0, 1.0], [10.0, 1.0], [20.0, 3.0]]).expect("a line");
        assert_eq!(
            (line.version, line.count, line.sequence),
            (WIRE_VERSION, 3, 7)
        );
        assert_eq!(line.line_points()[2], [20.0, 3.0]);
        assert_eq!(line.check(), ReferenceLineStatus::Accepted);
        assert_eq!(
            ReferenceLine::clear(8).check(),
            ReferenceLineStatus::Cleared
        );
        assert!(ReferenceLineStatus::Cleared.is_applied());
        // a repeated point is fine as long as two differ
        assert!(ReferenceLine::from_points(1, &[[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]]).is_ok());
        let too_many = vec![[0.0, 0.0]; MAX_REFERENCE_POINTS + 1];
        let far = MAX_REFERENCE_COORDINATE * 1.5;
        for (points, want) in [
            (vec![[0.0, 0.0]], ReferenceLineStatus::TooFewPoints),
            (vec![], ReferenceLineStatus::TooFewPoints),
            (vec![[2.0, 2.0]; 5], ReferenceLineStatus::TooFewPoints),
            (too_many, ReferenceLineStatus::OverCapacity),
            (
                vec![[0.0, 0.0], [f64::NAN, 1.0]],
                ReferenceLineStatus::NonFinite,
            ),
            (
                vec![[0.0, f64::INFINITY], [1.0, 1.0]],
                ReferenceLineStatus::NonFinite,
            ),
            (vec![[0.0, 0.0], [far, 0.0]], ReferenceLineStatus::NonFinite),
        ] {
            assert_eq!(
                ReferenceLine::from_points(1, &points),
                Err(want),
                "{points:?}"
            );
        }
        // what a corrupt or foreign message holds
        let mut bad = line;
        bad.count = 1;
        assert_eq!(bad.check(), ReferenceLineStatus::TooFewPoints);
        bad.count = u32::MAX;
        assert_eq!(bad.check(), ReferenceLineStatus::OverCapacity);
        assert_eq!(bad.line_points().len(), MAX_REFERENCE_POINTS);
        bad = line;
        bad.version = 2;
        assert_eq!(bad.check(), ReferenceLineStatus::VersionMismatch);
        bad = line;
        bad.points[1][0] = f64::NAN;
        assert_eq!(bad.check(), ReferenceLineStatus::NonFinite);
        // points past `count` are not read
        bad = line;
        bad.points[3] = [f64::NAN, f64::NAN];
        assert_eq!(bad.check(), ReferenceLineStatus::Accepted);
        for s in ReferenceLineStatus::ALL {
            assert_eq!(ReferenceLineStatus::from_u32(s.code()), Some(s));
        }
        assert_eq!(ReferenceLineStatus::from_u32(7), None);
    }

    #[test]
    fn class_table() {
        assert_eq!(default_class_id("pedestrian"), Some(2));
        assert_eq!(default_class_id("unicorn"), None);
    }
}
