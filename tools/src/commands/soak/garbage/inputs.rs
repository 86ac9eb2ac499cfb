//! The garbage inputs: a seeded generator of states and clouds whose fields hold
//! random bit patterns (NaN, infinities, huge, negative, zero, fully random bits), each
//! built so that one field is certainly bad and answered with a known [`PlanStatus`].
//!
//! The planner checks a message's fields in a fixed order (see
//! `riskplan_service::cycle`); a garbage input of kind K makes K's field bad, keeps
//! the fields checked before it valid and fills those checked after it (and the ones
//! never checked: sequence numbers, `reserved`) with garbage. The inputs depend on the
//! seed and on the valid timeline only (never on answers), so a seed replays exactly.

use riskplan_service::cycle::{MAX_ABS_COORDINATE, MAX_ABS_YAW, PlannerConfig, SPEED_TOLERANCE};
use riskplan_types::scenario::Area;
use riskplan_types::wire::{CloudHeader, LabeledPoint, PlanStatus, VehicleState, WIRE_VERSION};

/// SplitMix64: small, seedable, the same sequence on every platform.
#[derive(Debug, Clone)]
pub(super) struct Rng(u64);

impl Rng {
    pub(super) fn new(seed: u64) -> Self {
        Self(seed)
    }

    pub(super) fn u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n >= 1`; the modulo bias is irrelevant here).
    pub(super) fn below(&mut self, n: u64) -> u64 {
        self.u64() % n.max(1)
    }

    /// Uniform in `[0, 1)`.
    fn unit(&mut self) -> f64 {
        (self.u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    fn pick<T: Copy>(&mut self, xs: &[T]) -> T {
        xs[self.below(xs.len() as u64) as usize]
    }

    /// Any u64: the edges, the known overflow traps, small values, random bits.
    fn any_u64(&mut self) -> u64 {
        match self.below(4) {
            0 => self.pick(&[
                0,
                1,
                2,
                u64::MAX,
                u64::MAX - 1,
                1 << 62,
                1 << 63,
                (1 << 63) - 1,
            ]),
            1 => self.pick(&[u64::from(u32::MAX), 1 << 32, 1 << 53]),
            2 => self.below(1000),
            _ => self.u64(),
        }
    }

    fn any_u32(&mut self) -> u32 {
        match self.below(3) {
            0 => self.pick(&[0, 1, 2, u32::MAX, u32::MAX - 1, 1 << 31]),
            1 => self.below(64) as u32,
            _ => self.u64() as u32,
        }
    }

    /// Any f64: NaN, infinities, zeros, extremes, subnormals, random bits.
    fn any_f64(&mut self) -> f64 {
        match self.below(3) {
            0 => self.special_f64(),
            1 => (self.unit() - 0.5) * 2e3,
            _ => f64::from_bits(self.u64()),
        }
    }

    fn special_f64(&mut self) -> f64 {
        self.pick(&[
            f64::NAN,
            -f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            0.0,
            -0.0,
            f64::MAX,
            f64::MIN,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            5e-324,
            1e300,
            -1e300,
            1e18,
            -1e18,
            -1.0,
        ])
    }

    /// A finite f64 of any kind (garbage that still passes the finiteness check).
    fn finite_f64(&mut self) -> f64 {
        loop {
            let v = self.any_f64();
            if v.is_finite() {
                return v;
            }
        }
    }

    /// NaN (of any payload) or an infinity.
    fn nonfinite_f64(&mut self) -> f64 {
        match self.below(4) {
            0 => f64::INFINITY,
            1 => f64::NEG_INFINITY,
            2 => f64::NAN,
            // exponent all ones, random sign and mantissa: an infinity or a NaN
            _ => f64::from_bits(self.u64() | 0x7FF0_0000_0000_0000),
        }
    }

    fn any_f32(&mut self) -> f32 {
        match self.below(3) {
            0 => self.pick(&[
                f32::NAN,
                f32::INFINITY,
                f32::NEG_INFINITY,
                0.0,
                -0.0,
                f32::MAX,
                f32::MIN,
                f32::MIN_POSITIVE,
                1e30,
                -1e30,
            ]),
            1 => ((self.unit() - 0.5) * 2e3) as f32,
            _ => f32::from_bits(self.u64() as u32),
        }
    }

    /// A version other than [`WIRE_VERSION`].
    fn bad_version(&mut self) -> u32 {
        loop {
            let v = self.any_u32();
            if v != WIRE_VERSION {
                return v;
            }
        }
    }
}

/// What a garbage input is made of, by the field that is certainly bad.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(super) enum Kind {
    /// `version` wrong, every other field garbage.
    StateVersion,
    /// A non-finite state variable, the others and the timestamp garbage.
    StateNonFinite,
    /// A timestamp not newer than the last planned state's, the state garbage but finite.
    StateOutOfOrder,
    /// Speed, yaw or steering out of bounds, the position garbage but finite.
    StateBounds,
    /// The position outside the map area, the rest valid.
    StatePosition,
    /// A timestamp far beyond the map's cloud (up to `u64::MAX`), position garbage.
    StateFuture,
    /// `version` wrong, every other field (and the points) garbage.
    CloudVersion,
    /// A timestamp not newer than the map's (within `max_cloud_age`, or anywhere
    /// before it), the rest garbage.
    CloudStale,
    /// A non-finite area bound, the rest garbage.
    CloudAreaNonFinite,
    /// A finite but empty, inverted, huge or over-fine area, the rest garbage.
    CloudAreaInvalid,
    /// No points, `num_points` garbage.
    CloudEmpty,
    /// `num_points` other than the slice length, the points garbage.
    CloudCount,
    /// A point outside the area or non-finite, classes garbage.
    CloudPoints,
    /// Points inside the area, one class id unknown.
    CloudClass,
}

impl Kind {
    pub(super) const STATES: [Kind; 6] = [
        Kind::StateVersion,
        Kind::StateNonFinite,
        Kind::StateOutOfOrder,
        Kind::StateBounds,
        Kind::StatePosition,
        Kind::StateFuture,
    ];
    pub(super) const CLOUDS: [Kind; 8] = [
        Kind::CloudVersion,
        Kind::CloudStale,
        Kind::CloudAreaNonFinite,
        Kind::CloudAreaInvalid,
        Kind::CloudEmpty,
        Kind::CloudCount,
        Kind::CloudPoints,
        Kind::CloudClass,
    ];

    /// The kebab-case name used in the report.
    pub(super) fn name(self) -> &'static str {
        match self {
            Kind::StateVersion => "state-version",
            Kind::StateNonFinite => "state-non-finite",
            Kind::StateOutOfOrder => "state-out-of-order",
            Kind::StateBounds => "state-bounds",
            Kind::StatePosition => "state-position",
            Kind::StateFuture => "state-future",
            Kind::CloudVersion => "cloud-version",
            Kind::CloudStale => "cloud-stale",
            Kind::CloudAreaNonFinite => "cloud-area-non-finite",
            Kind::CloudAreaInvalid => "cloud-area-invalid",
            Kind::CloudEmpty => "cloud-empty",
            Kind::CloudCount => "cloud-count",
            Kind::CloudPoints => "cloud-points",
            Kind::CloudClass => "cloud-class",
        }
    }

    /// The status the planner answers it with (a state of [`Kind::StateOutOfOrder`]:
    /// while a state newer than it was planned, which the run checks).
    pub(super) fn status(self) -> PlanStatus {
        match self {
            Kind::StateVersion | Kind::CloudVersion => PlanStatus::VersionMismatch,
            Kind::StateNonFinite | Kind::CloudAreaNonFinite => PlanStatus::NonFinite,
            Kind::StateOutOfOrder => PlanStatus::StateOutOfOrder,
            Kind::StateBounds | Kind::StatePosition => PlanStatus::InvalidState,
            Kind::StateFuture | Kind::CloudStale => PlanStatus::StaleCloud,
            Kind::CloudAreaInvalid => PlanStatus::InvalidArea,
            Kind::CloudEmpty => PlanStatus::EmptyCloud,
            Kind::CloudCount => PlanStatus::CloudOverCapacity,
            Kind::CloudPoints => PlanStatus::PointsOutsideArea,
            Kind::CloudClass => PlanStatus::UnknownClass,
        }
    }
}

/// A garbage input and what it is.
#[derive(Debug, Clone)]
pub(super) enum Input {
    State(VehicleState),
    Cloud(CloudHeader, Vec<LabeledPoint>),
}

/// Where the valid timeline stands when a garbage input is made.
#[derive(Debug, Clone, Copy)]
pub(super) struct Timeline {
    /// Timestamp of the last valid state sent (ns).
    pub(super) last_state_ns: u64,
    /// Timestamp of the last valid cloud sent, the map's (ns).
    pub(super) map_ns: u64,
    /// The valid state that follows (its `[x, y, phi, v, delta]`).
    pub(super) next_state: [f64; 5],
}

/// What the garbage must stay clear of: the planner's bounds and tables.
#[derive(Debug, Clone)]
pub(super) struct Limits {
    area: Area,
    steer: [f64; 2],
    max_speed: f64,
    max_age_ns: u64,
    classes: Vec<u32>,
}

impl Limits {
    pub(super) fn new(config: &PlannerConfig, area: Area) -> Self {
        Self {
            area,
            steer: [config.vehicle.steer_min, config.vehicle.steer_max],
            max_speed: config.cycle.max_speed,
            max_age_ns: config.max_cloud_age_ns(),
            classes: config.risk.classes.iter().map(|c| c.id).collect(),
        }
    }
}

/// The seeded source of garbage inputs.
#[derive(Debug, Clone)]
pub(super) struct Garbage {
    rng: Rng,
    limits: Limits,
}

impl Garbage {
    pub(super) fn new(seed: u64, limits: Limits) -> Self {
        Self {
            rng: Rng::new(seed),
            limits,
        }
    }

    /// The next garbage input: a state or a cloud, of a kind drawn uniformly.
    /// `cloud` is a valid cloud some cloud kinds corrupt a few points of.
    pub(super) fn next(&mut self, at: &Timeline, cloud: &[LabeledPoint]) -> (Kind, Input) {
        let all: Vec<Kind> = Kind::STATES.iter().chain(&Kind::CLOUDS).copied().collect();
        let kind = self.rng.pick(&all);
        let input = match kind {
            Kind::StateVersion
            | Kind::StateNonFinite
            | Kind::StateOutOfOrder
            | Kind::StateBounds
            | Kind::StatePosition
            | Kind::StateFuture => Input::State(self.state(kind, at)),
            _ => {
                let (h, p) = self.cloud(kind, at, cloud);
                Input::Cloud(h, p)
            }
        };
        (kind, input)
    }

    /// A garbage state of `kind`.
    pub(super) fn state(&mut self, kind: Kind, at: &Timeline) -> VehicleState {
        let r = &mut self.rng;
        let mut s = VehicleState {
            version: WIRE_VERSION,
            reserved: r.any_u32(),
            sequence: r.any_u64(),
            // newer than the last valid state, older than the next one: a fresh stamp
            timestamp_ns: at.last_state_ns + 1 + r.below(99_000_000),
            x: r.finite_f64(),
            y: r.finite_f64(),
            phi: r.finite_f64(),
            v: r.finite_f64(),
            delta: r.finite_f64(),
            v_ref: riskplan_types::wire::V_REF_UNSET,
        };
        // a valid desired speed (unset, or within 0..max_speed) unless a field checked
        // before it is bad
        s.v_ref = match r.below(3) {
            0 => riskplan_types::wire::V_REF_UNSET,
            1 => -r.unit() * 1e300,
            _ => r.unit() * self.limits.max_speed,
        };
        let [x, y, phi, v, delta] = at.next_state;
        match kind {
            Kind::StateVersion => {
                s.version = r.bad_version();
                s.timestamp_ns = r.any_u64();
                [s.x, s.y, s.phi, s.v, s.delta] = std::array::from_fn(|_| r.any_f64());
                s.v_ref = r.any_f64();
            }
            Kind::StateNonFinite => {
                s.timestamp_ns = r.any_u64();
                // the five variables and v_ref: one certainly not finite
                let mut f: [f64; 6] = std::array::from_fn(|_| r.any_f64());
                f[r.below(6) as usize] = r.nonfinite_f64();
                [s.x, s.y, s.phi, s.v, s.delta, s.v_ref] = f;
            }
            Kind::StateOutOfOrder => {
                s.timestamp_ns = match r.below(3) {
                    0 => at.last_state_ns,
                    1 => 0,
                    _ => r.below(at.last_state_ns + 1),
                };
            }
            Kind::StateBounds => self.out_of_bounds(&mut s),
            Kind::StatePosition => {
                (s.phi, s.v, s.delta) = (phi, v, delta);
                (s.x, s.y) = self.outside_area(x, y);
            }
            Kind::StateFuture => {
                (s.phi, s.v, s.delta) = (phi, v, delta);
                let past_age = at.map_ns.saturating_add(self.limits.max_age_ns + 1);
                s.timestamp_ns = match r.below(3) {
                    0 => u64::MAX,
                    1 => past_age.saturating_add(r.below(1 << 40)),
                    _ => past_age.saturating_add(r.u64() >> 1),
                };
            }
            _ => unreachable!("not a state kind: {kind:?}"),
        }
        s
    }

    /// Makes speed, yaw or steering of `s` (one or more) out of the planner's bounds.
    fn out_of_bounds(&mut self, s: &mut VehicleState) {
        let r = &mut self.rng;
        let [lo, hi] = self.limits.steer;
        let max_speed = self.limits.max_speed;
        let bad = 1 + r.below(15);
        if bad & 1 != 0 {
            s.v = r.pick(&[
                -SPEED_TOLERANCE * 2.0,
                -1e300,
                f64::MIN,
                max_speed * 1.01,
                1e300,
                f64::MAX,
            ]);
        }
        if bad & 2 != 0 {
            s.phi = r.pick(&[MAX_ABS_YAW * 1.001, -MAX_ABS_YAW * 1.5, 1e300, f64::MIN]);
        }
        if bad & 4 != 0 {
            s.delta = r.pick(&[hi + 1e-3, lo - 1e-3, 1e300, f64::MIN, hi * 10.0]);
        }
        if bad & 8 != 0 {
            s.v_ref = r.pick(&[max_speed * 1.01, 1e300, f64::MAX]);
        }
    }

    /// A position outside the map area (far or just outside), from the valid `(x, y)`.
    fn outside_area(&mut self, x: f64, y: f64) -> (f64, f64) {
        let r = &mut self.rng;
        let a = self.limits.area;
        let far = |r: &mut Rng, lo: f64, hi: f64| match r.below(4) {
            0 => hi + 1.0 + r.unit() * 100.0,
            1 => lo - 1.0 - r.unit() * 100.0,
            2 => r.pick(&[f64::MAX, f64::MIN, 1e300, -1e300]),
            _ => {
                let v = r.finite_f64();
                if v > hi + 1.0 || v < lo - 1.0 {
                    v
                } else {
                    hi + 1e6
                }
            }
        };
        match r.below(3) {
            0 => (far(r, a.x_min, a.x_max), y),
            1 => (x, far(r, a.y_min, a.y_max)),
            _ => (far(r, a.x_min, a.x_max), far(r, a.y_min, a.y_max)),
        }
    }

    /// A garbage cloud of `kind`: its header and points.
    pub(super) fn cloud(
        &mut self,
        kind: Kind,
        at: &Timeline,
        valid: &[LabeledPoint],
    ) -> (CloudHeader, Vec<LabeledPoint>) {
        let r = &mut self.rng;
        let a = self.limits.area;
        let mut points: Vec<LabeledPoint> =
            (0..1 + r.below(16)).map(|_| self.any_point()).collect();
        let r = &mut self.rng;
        let mut h = CloudHeader {
            version: WIRE_VERSION,
            reserved: r.any_u32(),
            sequence: r.any_u64(),
            timestamp_ns: fresh_cloud_ns(r, at.map_ns),
            x_min: a.x_min,
            x_max: a.x_max,
            y_min: a.y_min,
            y_max: a.y_max,
            num_points: 0,
        };
        match kind {
            Kind::CloudVersion => {
                h.version = r.bad_version();
                h.timestamp_ns = r.any_u64();
                self.garbage_area(&mut h);
            }
            Kind::CloudStale => {
                // Within max_cloud_age of the map (a reordered delivery) or anywhere
                // before it, 0 included (a replay, a reset clock).
                let back = match r.below(2) {
                    0 => r.below(at.map_ns.min(self.limits.max_age_ns) + 1),
                    _ => r.below(at.map_ns + 1),
                };
                h.timestamp_ns = at.map_ns - back;
                self.garbage_area(&mut h);
            }
            Kind::CloudAreaNonFinite => {
                self.garbage_area(&mut h);
                let r = &mut self.rng;
                let bad = r.below(4);
                let v = r.nonfinite_f64();
                match bad {
                    0 => h.x_min = v,
                    1 => h.x_max = v,
                    2 => h.y_min = v,
                    _ => h.y_max = v,
                }
            }
            Kind::CloudAreaInvalid => self.invalid_area(&mut h),
            Kind::CloudEmpty => points.clear(),
            Kind::CloudCount => {}
            Kind::CloudPoints => {
                points = self.some_valid(valid, points);
                let i = self.rng.below(points.len() as u64) as usize;
                points[i] = self.outside_point();
            }
            Kind::CloudClass => {
                points = self.some_valid(valid, Vec::new());
                let i = self.rng.below(points.len() as u64) as usize;
                points[i].class = self.unknown_class();
            }
            _ => unreachable!("not a cloud kind: {kind:?}"),
        }
        let r = &mut self.rng;
        let len = points.len() as u64;
        h.num_points = match kind {
            Kind::CloudCount => loop {
                let n = match r.below(3) {
                    0 => len + 1,
                    1 => len - 1,
                    _ => r.any_u64(),
                };
                if n != len {
                    break n;
                }
            },
            Kind::CloudVersion
            | Kind::CloudStale
            | Kind::CloudAreaNonFinite
            | Kind::CloudAreaInvalid
            | Kind::CloudEmpty => r.any_u64(),
            _ => len,
        };
        (h, points)
    }

    /// Garbage in all four area bounds.
    fn garbage_area(&mut self, h: &mut CloudHeader) {
        let r = &mut self.rng;
        [h.x_min, h.x_max, h.y_min, h.y_max] = std::array::from_fn(|_| r.any_f64());
    }

    /// A finite area the planner refuses: empty or inverted, beyond
    /// `MAX_ABS_COORDINATE`, or too many coefficients.
    fn invalid_area(&mut self, h: &mut CloudHeader) {
        let r = &mut self.rng;
        let (x0, x1, y0, y1) = (h.x_min, h.x_max, h.y_min, h.y_max);
        let big = MAX_ABS_COORDINATE;
        [h.x_min, h.x_max, h.y_min, h.y_max] = match r.below(5) {
            0 => [x1, x0, y0, y1],
            1 => [x0, x1, y1, y1],
            2 => [x0, big * (1.0 + r.unit()) + 1.0, y0, y1],
            3 => [-big, big, -big, big],
            _ => [f64::MIN, f64::MAX, y0, y1],
        };
    }

    /// A point with garbage coordinates and class.
    fn any_point(&mut self) -> LabeledPoint {
        let r = &mut self.rng;
        LabeledPoint {
            x: r.any_f32(),
            y: r.any_f32(),
            class: r.any_u32(),
            vx: r.any_f32(),
            vy: r.any_f32(),
        }
    }

    /// A point certainly outside the area (or not finite).
    fn outside_point(&mut self) -> LabeledPoint {
        let a = self.limits.area;
        let r = &mut self.rng;
        let class = r.any_u32();
        if r.below(5) == 0 {
            // inside the area, its velocity not finite or too fast
            let v = r.pick(&[f32::NAN, f32::INFINITY, -f32::INFINITY, 101.0, -1e30]);
            let p = LabeledPoint::new(a.x_min as f32, a.y_min as f32, class);
            return if r.below(2) == 0 {
                p.with_velocity(v, 0.0)
            } else {
                p.with_velocity(0.0, v)
            };
        }
        let (x, y) = match r.below(4) {
            0 => (f32::NAN, a.y_min as f32),
            1 => (
                a.x_min as f32,
                r.pick(&[f32::INFINITY, f32::NEG_INFINITY, f32::NAN]),
            ),
            2 => ((a.x_max + 1.0 + r.unit() * 1e3) as f32, a.y_min as f32),
            _ => (a.x_min as f32, (a.y_min - 1.0 - r.unit() * 1e3) as f32),
        };
        LabeledPoint::new(x, y, class)
    }

    /// Valid points: the valid cloud (sometimes), else a few random ones inside the area;
    /// `fallback` if given and the draw says so.
    fn some_valid(
        &mut self,
        valid: &[LabeledPoint],
        fallback: Vec<LabeledPoint>,
    ) -> Vec<LabeledPoint> {
        let r = &mut self.rng;
        if !valid.is_empty() && r.below(4) == 0 {
            return valid.to_vec();
        }
        if !fallback.is_empty() && r.below(2) == 0 {
            return fallback;
        }
        let a = self.limits.area;
        let n = 1 + r.below(16);
        (0..n)
            .map(|_| LabeledPoint {
                x: (a.x_min + r.unit() * (a.x_max - a.x_min)) as f32,
                y: (a.y_min + r.unit() * (a.y_max - a.y_min)) as f32,
                class: r.pick(&self.limits.classes),
                // a tracker's velocities, within the planner's bound
                vx: ((r.unit() - 0.5) * 60.0) as f32,
                vy: ((r.unit() - 0.5) * 60.0) as f32,
            })
            .map(|p| LabeledPoint {
                // f32 rounding must not push a point out of the area
                x: p.x.clamp(a.x_min as f32, a.x_max as f32),
                y: p.y.clamp(a.y_min as f32, a.y_max as f32),
                ..p
            })
            .collect()
    }

    /// A class id missing from the risk table.
    fn unknown_class(&mut self) -> u32 {
        loop {
            let c = self.rng.any_u32();
            if !self.limits.classes.contains(&c) {
                return c;
            }
        }
    }
}

/// A cloud timestamp the stale check lets through: newer than the map's (a cloud
/// older than the map is stale however old it is, while the states agree with the
/// map's stamp, as they do here).
fn fresh_cloud_ns(r: &mut Rng, map_ns: u64) -> u64 {
    match r.below(3) {
        0 => u64::MAX,
        1 => map_ns + 1 + r.below(u64::MAX - map_ns - 1),
        _ => map_ns + 1 + r.below(100_000_000),
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use riskplan_service::cycle::{Planner, validate_cloud};
    use riskplan_types::cloud::{PointSettings, generate_points};
    use riskplan_types::scenario::paper_case;
    use riskplan_types::stream::{Frame, StreamHeader};
    use riskplan_types::wire::Trajectory;

    use super::*;
    use crate::harness::sim::ego_array;
    use crate::harness::spawn::service_config;

    /// Every kind, many draws: the library planner answers each garbage state with
    /// its kind's status and refuses each garbage cloud with it (the daemon runs the
    /// same code). Also: one seed, one sequence of inputs.
    #[test]
    fn each_kind_gets_its_status_from_the_planner() {
        let s = paper_case(1).expect("case 1");
        let header = StreamHeader::from_scenario(&s, 10.0, true, "test").expect("header");
        let config = service_config(&header, &s, None).expect("config");
        let settings = PointSettings::default().spacing(1.0);
        let cloud = generate_points(&s, &settings).expect("points");
        let points = Frame::from_cloud(0.0, None, &cloud, &header)
            .expect("frame")
            .wire_points();
        let a = s.area;
        let ts = 2_000_000_000;
        let h = CloudHeader {
            version: WIRE_VERSION,
            reserved: 0,
            sequence: 1,
            timestamp_ns: ts,
            x_min: a.x_min,
            x_max: a.x_max,
            y_min: a.y_min,
            y_max: a.y_max,
            num_points: points.len() as u64,
        };
        let mut planner = Planner::new(config.clone()).expect("planner");
        assert!(planner.on_cloud(&h, &points).rejected.is_none());
        let x = ego_array(&s.ego);
        let mut out = Box::<Trajectory>::default();
        let budget = Duration::from_secs(5);
        planner.plan(&VehicleState::new(1, ts, x), budget, &mut out);
        assert!(out.plan_status().is_some_and(PlanStatus::is_planned));
        let at = Timeline {
            last_state_ns: ts,
            map_ns: ts,
            next_state: x,
        };
        let mut g = Garbage::new(7, Limits::new(&config, a));
        for kind in Kind::STATES {
            for i in 0..40 {
                let st = g.state(kind, &at);
                planner.plan(&st, budget, &mut out);
                assert_eq!(
                    out.plan_status(),
                    Some(kind.status()),
                    "{kind:?} #{i}: {st:?}"
                );
                assert!(out.is_finite() && out.nodes() >= 2, "{kind:?}: {st:?}");
            }
        }
        for kind in Kind::CLOUDS {
            for i in 0..40 {
                let (gh, gp) = g.cloud(kind, &at, &points);
                let got = validate_cloud(&config, Some(ts), &gh, &gp);
                assert_eq!(got.err(), Some(kind.status()), "{kind:?} #{i}: {gh:?}");
            }
        }
        let draw = |seed| {
            let mut g = Garbage::new(seed, Limits::new(&config, a));
            (0..50)
                .map(|_| format!("{:?}", g.next(&at, &points[..10])))
                .collect::<Vec<_>>()
        };
        assert_eq!(draw(3), draw(3));
        assert_ne!(draw(3), draw(4));
    }
}
