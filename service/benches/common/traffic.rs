//! The moving scene of the solve benchmarks (issue #22's performance targets at N = 50
//! with 10 moving objects), shared by `benches/moving.rs`, `examples/sqp_profile.rs`
//! and `tests/traffic_scene.rs` (each includes this file with `#[path]`).
//!
//! Paper case 3's intersection (its roads, standing objects and ego: (27, 17) heading
//! west at 20 m/s) with 10 road users moving along its roads at constant velocity,
//! labelled by `generate_points` as a perception stack reports them: points at the
//! default 0.25 m spacing with the velocity of the object they belong to, shapes
//! inflated by half the ego's width like the standing objects. None is near the ego's
//! start; a slow car ahead, a southbound and a northbound car at the crossing and a
//! pedestrian stepping onto the road reach the ego's path late in the horizon, and a
//! follower punishes hard braking.
#![allow(dead_code)] // each includer uses a part

use glam::DVec2;
use riskplan_service::risk_map::{
    FitSettings, MovingRisk, MovingRiskSettings, RECOMMENDED_INFLATE_PER_EGO_WIDTH, RiskMap,
    fit_risk_map, static_points,
};
use riskplan_types::cloud::{PointSettings, generate_points};
use riskplan_types::geometry::Shape;
use riskplan_types::scenario::{Object, Scenario, paper_case, traffic_risk_values};

/// East, north, west, south (rad).
const E: f64 = 0.0;
const N: f64 = std::f64::consts::FRAC_PI_2;
const W: f64 = std::f64::consts::PI;
const S: f64 = -std::f64::consts::FRAC_PI_2;

/// Class, centre, `[length, width]`, heading, speed (see [`ROAD_USERS`]).
pub type RoadUser = (&'static str, [f64; 2], [f64; 2], f64, f64);

/// The road users: class, centre (m), `[length, width]` (m; a circle of radius
/// `width / 2` for a pedestrian), heading (rad), speed (m/s). Lanes: the horizontal
/// road spans y 10..24 (eastbound below y = 17, westbound above), the vertical one
/// x -4..10 (northbound right of x = 3, southbound left of it).
pub const ROAD_USERS: [RoadUser; 10] = [
    // ahead in the ego's direction, pulling away
    ("car", [-10.0, 18.75], [4.5, 1.8], W, 12.0),
    // southbound towards the crossing: on the ego's line after about 1.7 s
    ("car", [1.25, 36.1], [4.5, 1.8], S, 8.0),
    // northbound, leaving the crossing
    ("car", [8.25, 27.0], [4.5, 1.8], N, 7.0),
    // follower in the ego's lane: in its way only if it brakes hard
    ("car", [34.7, 17.0], [4.5, 1.8], W, 10.0),
    // oncoming in the eastbound lane
    ("car", [-20.0, 12.0], [4.5, 1.8], E, 11.0),
    // southbound, leaving the crossing
    ("car", [1.25, 3.0], [4.5, 1.8], S, 9.0),
    // cyclist at the eastbound lane's edge
    ("cyclist", [-22.0, 10.8], [1.8, 0.6], E, 5.0),
    // pedestrian stepping onto the road from the north kerb, west of the crossing
    ("pedestrian", [-15.5, 24.0], [0.6, 0.6], S, 1.4),
    // pedestrian crossing from the south kerb further west
    ("pedestrian", [-19.0, 9.8], [0.6, 0.6], N, 1.2),
    // pedestrian crossing the vertical road south of the crossing, from its east kerb
    ("pedestrian", [10.5, 1.5], [0.6, 0.6], W, 1.4),
];

/// The scene: the scenario with its moving road users, its cloud and what the planner
/// builds from it, beside paper case 3 alone (the static case).
pub struct Traffic {
    /// Paper case 3 with [`ROAD_USERS`] (and the `cyclist` risk of the traffic table).
    pub scenario: Scenario,
    /// The labelled cloud: position, risk, velocity.
    pub points: Vec<(DVec2, f64, DVec2)>,
    /// The static map as the daemon fits it: the cloud's `static_points`.
    pub map: RiskMap,
    /// The moving objects of the cloud (default settings).
    pub moving: MovingRisk,
    /// Paper case 3 alone and its map: the static case.
    pub static_scenario: Scenario,
    /// The map of paper case 3's own cloud.
    pub static_map: RiskMap,
}

/// Paper case 3 with the moving road users.
pub fn scenario() -> Scenario {
    let mut s = paper_case(3).expect("paper case 3");
    s.name = "paper-case-3-traffic".into();
    s.risk_values
        .insert("cyclist".into(), traffic_risk_values()["cyclist"]);
    for &(class, c, [l, w], heading, speed) in &ROAD_USERS {
        let shape = if class == "pedestrian" {
            Shape::Circle {
                center: c,
                radius: 0.5 * w,
            }
        } else {
            Shape::Rect {
                center: c,
                size: [l, w],
                heading,
            }
        };
        let v = DVec2::from_angle(heading) * speed;
        s.objects.push(Object {
            class: class.into(),
            shape,
            velocity: Some([v.x, v.y]),
            trajectory: None,
        });
    }
    s
}

/// Points of `s` (default spacing, inflated by half the ego's width) and their fit.
fn cloud_and_map(s: &Scenario) -> (Vec<(DVec2, f64, DVec2)>, RiskMap) {
    let inflate = RECOMMENDED_INFLATE_PER_EGO_WIDTH * s.vehicle.width;
    let cloud = generate_points(s, &PointSettings::default().inflate(inflate)).expect("points");
    let points: Vec<_> = cloud
        .points
        .iter()
        .map(|p| (p.pos, p.risk, p.vel))
        .collect();
    let set = MovingRiskSettings::default();
    let (map, _) = fit_risk_map(
        s.area,
        static_points(points.iter().copied(), &set),
        &FitSettings::default(),
    )
    .expect("fit");
    (points, map)
}

/// The scene (two fits: about a second in release).
pub fn traffic() -> Traffic {
    let scenario = scenario();
    let (points, map) = cloud_and_map(&scenario);
    let moving = MovingRisk::from_points(points.iter().copied(), &MovingRiskSettings::default());
    let static_scenario = paper_case(3).expect("paper case 3");
    let (_, static_map) = cloud_and_map(&static_scenario);
    Traffic {
        scenario,
        points,
        map,
        moving,
        static_scenario,
        static_map,
    }
}
