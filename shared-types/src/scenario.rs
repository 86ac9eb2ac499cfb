//! The `risk-scenario/1` file format (see `../shared/scenarios/FORMAT.md`).
//!
//! Units: metres, seconds, radians; angles counter-clockwise from +x.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::geometry::Shape;

/// The format tag every scenario file carries.
pub const SCENARIO_FORMAT: &str = "risk-scenario/1";

/// A scenario: the area, the roads, the objects, the ego and the horizon.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Always [`SCENARIO_FORMAT`].
    pub format: String,
    pub name: String,
    #[serde(default)]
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
    pub vehicle: Vehicle,
    pub horizon: Horizon,
    #[serde(default)]
    pub objects: Vec<Object>,
}

/// An axis-aligned rectangle `[x_min, x_max] x [y_min, y_max]` (m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Area {
    pub x_min: f64,
    pub x_max: f64,
    pub y_min: f64,
    pub y_max: f64,
}

/// The ego's state: rear-axle midpoint (m), yaw (rad), speed (m/s), steering angle (rad).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EgoState {
    pub x: f64,
    pub y: f64,
    pub phi: f64,
    pub v: f64,
    pub delta: f64,
}

/// Vehicle parameters and control bounds (paper eq. 18).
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
    pub accel_max: f64,
    /// Steering-angle command bounds (rad).
    pub steer_min: f64,
    pub steer_max: f64,
}

impl Vehicle {
    /// Rear bumper to rear axle (m), with the format's default.
    pub fn rear_overhang(&self) -> f64 {
        self.rear_overhang
            .unwrap_or((self.length - self.wheelbase) / 2.0)
    }
}

/// The planning horizon: `[0, t_final]` (s) in `intervals` shooting intervals N.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Horizon {
    pub t_final: f64,
    pub intervals: usize,
}

/// An object: a class (key of `risk_values`) and a shape; optionally moving.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Object {
    pub class: String,
    pub shape: Shape,
    /// Velocity (m/s) for objects that move in a stream.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity: Option<[f64; 2]>,
}
