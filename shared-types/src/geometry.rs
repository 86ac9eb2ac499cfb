//! Shapes of the scenario format and the geometry on them.

use serde::{Deserialize, Serialize};

/// A shape of the scenario format. Coordinates in metres, heading in radians.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase", deny_unknown_fields)]
pub enum Shape {
    Circle { center: [f64; 2], radius: f64 },
    /// `size = [length, width]`, length along `heading`.
    Rect {
        center: [f64; 2],
        size: [f64; 2],
        #[serde(default)]
        heading: f64,
    },
    /// A simple polygon, either orientation.
    Polygon { points: Vec<[f64; 2]> },
}
