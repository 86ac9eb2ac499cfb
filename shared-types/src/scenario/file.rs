//! The file form of [`Scenario`]: the same keys, except that the ego's optional
//! `reference_line` sits in the file's `ego` object but beside [`Scenario::ego`] in the
//! type. [`EgoState`] stays a small `Copy` state (the stream's frames carry it in
//! bincode, whose layout a new field would change); the line is the scenario's, not
//! a state's.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::{Area, EgoState, Horizon, Object, Scenario};
use crate::geometry::Shape;

/// A scenario: the area, the roads, the objects, the ego and the horizon.
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename = "Scenario")]
pub(super) struct ScenarioFile {
    /// Always [`super::SCENARIO_FORMAT`].
    format: String,
    /// Name of the scenario (used in file names and reports).
    name: String,
    /// Free text about the scenario (optional).
    #[serde(default)]
    description: String,
    /// Class name -> risk value (Table I of the paper). Must contain `free` and
    /// `road_shoulder`.
    risk_values: BTreeMap<String, f64>,
    /// The risk map's domain.
    area: Area,
    /// Shapes whose union is the drivable surface.
    roads: Vec<Shape>,
    /// Initial state of the ego (rear-axle midpoint) and its reference line.
    ego: EgoFile,
    /// The ego's dimensions and limits.
    vehicle: super::Vehicle,
    /// The planning horizon and its discretisation.
    horizon: Horizon,
    /// The objects on and beside the roads (optional; none: free roads).
    #[serde(default)]
    objects: Vec<Object>,
}

/// The ego's state: rear-axle midpoint (m), yaw (rad), speed (m/s), steering angle
/// (rad); optionally its desired speed and reference line.
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename = "EgoState")]
struct EgoFile {
    /// Rear-axle midpoint x (m).
    x: f64,
    /// Rear-axle midpoint y (m).
    y: f64,
    /// Yaw (rad, counter-clockwise from +x).
    phi: f64,
    /// Speed (m/s).
    v: f64,
    /// Steering angle (rad).
    delta: f64,
    /// Desired speed (m/s) of the drive objective (`[sqp] objective = "drive"`); absent:
    /// the initial speed `v`.
    #[serde(default)]
    v_ref: Option<f64>,
    /// The line the ego should keep to (e.g. its lane's centre line): `[x, y]` points
    /// (m) in driving order, at least 2 distinct ones. The drive objective adds the
    /// squared lateral offset of the rear-axle midpoint from it (`[sqp] drive_w_lat`);
    /// absent: no lateral term.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    reference_line: Option<Vec<[f64; 2]>>,
}

impl From<ScenarioFile> for Scenario {
    fn from(f: ScenarioFile) -> Scenario {
        let e = f.ego;
        Scenario {
            format: f.format,
            name: f.name,
            description: f.description,
            risk_values: f.risk_values,
            area: f.area,
            roads: f.roads,
            ego: EgoState {
                x: e.x,
                y: e.y,
                phi: e.phi,
                v: e.v,
                delta: e.delta,
                v_ref: e.v_ref,
            },
            reference_line: e.reference_line,
            vehicle: f.vehicle,
            horizon: f.horizon,
            objects: f.objects,
        }
    }
}

impl From<Scenario> for ScenarioFile {
    fn from(s: Scenario) -> ScenarioFile {
        let e = s.ego;
        ScenarioFile {
            format: s.format,
            name: s.name,
            description: s.description,
            risk_values: s.risk_values,
            area: s.area,
            roads: s.roads,
            ego: EgoFile {
                x: e.x,
                y: e.y,
                phi: e.phi,
                v: e.v,
                delta: e.delta,
                v_ref: e.v_ref,
                reference_line: s.reference_line,
            },
            vehicle: s.vehicle,
            horizon: s.horizon,
            objects: s.objects,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Scenario, paper_case};

    #[test]
    fn a_reference_line_round_trips_under_ego_and_files_without_one_keep_their_text() {
        let base = paper_case(1).unwrap();
        let text = base.to_json_string_pretty().unwrap();
        assert!(!text.contains("reference_line"), "absent: not written");
        let mut s = base.clone();
        s.reference_line = Some(vec![[27.0, 17.0], [0.0, 17.5], [-20.0, 19.0]]);
        let text = s.to_json_string_pretty().unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["ego"]["reference_line"][2][1], 19.0);
        assert!(v.get("reference_line").is_none(), "it lives under ego");
        assert_eq!(Scenario::from_json_str(&text).unwrap(), s);
        // unknown keys under ego are still refused
        let bad = text.replacen("\"reference_line\"", "\"reference_lane\"", 1);
        let e = Scenario::from_json_str(&bad).unwrap_err().to_string();
        assert!(e.contains("reference_lane"), "{e}");
    }

    #[test]
    fn a_bad_reference_line_is_a_clear_error() {
        let with = |line: Vec<[f64; 2]>| {
            let mut s = paper_case(1).unwrap();
            s.reference_line = Some(line);
            s.validate().map_err(|e| e.to_string())
        };
        assert!(with(vec![[0.0, 0.0], [1.0, 0.0]]).is_ok());
        for (line, want) in [
            (vec![], "at least 2 distinct points"),
            (vec![[1.0, 2.0]], "at least 2 distinct points"),
            (vec![[1.0, 2.0], [1.0, 2.0]], "all the same"),
            (vec![[0.0, 0.0], [f64::NAN, 1.0]], "ego.reference_line[1]"),
            (vec![[0.0, 0.0], [1.0, f64::INFINITY]], "must be finite"),
            (
                vec![[0.0, 0.0]; super::super::MAX_REFERENCE_LINE_POINTS + 1],
                "at most",
            ),
        ] {
            let e = with(line).unwrap_err();
            assert!(e.contains(want) && e.contains("ego.reference_line"), "{e}");
        }
        // in JSON: a non-number point is serde's error, naming the key's path
        let text = paper_case(1)
            .unwrap()
            .to_json_string_pretty()
            .unwrap()
            .replacen(
                "\"v_ref\": null",
                "\"v_ref\": null, \"reference_line\": [[0, \"a\"]]",
                1,
            );
        assert!(Scenario::from_json_str(&text).is_err());
    }
}
