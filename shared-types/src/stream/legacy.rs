//! The legacy layouts of stream files, versions 1 and 2 (read only): each is decoded
//! into its own types and upgraded to the current [`Frame`] / [`StreamHeader`].

use super::{Frame, StreamHeader, StreamPoint};
use crate::scenario::EgoState;

/// The version-1 layout of a frame (points without velocities), read and upgraded.
pub(super) mod v1 {
    use serde::Deserialize;

    #[derive(Deserialize)]
    pub(in crate::stream) struct Ego {
        pub x: f64,
        pub y: f64,
        pub phi: f64,
        pub v: f64,
        pub delta: f64,
    }

    #[derive(Deserialize)]
    pub(in crate::stream) struct Point {
        pub x: f32,
        pub y: f32,
        pub class: u32,
    }

    #[derive(Deserialize)]
    pub(in crate::stream) struct Frame {
        pub time: f64,
        pub ego: Option<Ego>,
        pub points: Vec<Point>,
    }
}

/// The stream header of versions 1 and 2 (no objective), read and upgraded.
pub(super) mod v2 {
    use crate::stream::RiskClass;
    use serde::Deserialize;

    #[derive(Deserialize)]
    pub(in crate::stream) struct Header {
        pub scenario_name: String,
        pub scenario_json: String,
        pub frame_rate: f64,
        pub risk_table: Vec<RiskClass>,
        pub closed_loop: bool,
        pub note: String,
    }
}

/// A version 1-2 header: no objective (the default).
pub(super) fn upgrade_header(old: v2::Header) -> StreamHeader {
    StreamHeader {
        scenario_name: old.scenario_name,
        scenario_json: old.scenario_json,
        frame_rate: old.frame_rate,
        risk_table: old.risk_table,
        closed_loop: old.closed_loop,
        note: old.note,
        objective: None,
    }
}

/// A version-1 frame: its points at rest, its ego without a reference speed.
pub(super) fn upgrade_frame(old: v1::Frame) -> Frame {
    Frame {
        time: old.time,
        ego: old.ego.map(|e| EgoState {
            x: e.x,
            y: e.y,
            phi: e.phi,
            v: e.v,
            delta: e.delta,
            v_ref: None,
        }),
        points: old
            .points
            .into_iter()
            .map(|p| StreamPoint {
                x: p.x,
                y: p.y,
                class: p.class,
                vx: 0.0,
                vy: 0.0,
            })
            .collect(),
    }
}
