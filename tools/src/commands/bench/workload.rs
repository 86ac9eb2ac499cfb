//! The clouds of a bench workload: a new labelled cloud every cycle.
//!
//! Cycle `k` (counted from the start of a workload), at time `t` of its episode, gets
//! `generate_points` of the case at `t` (objects with a velocity moved by it) with every
//! object displaced by a small wobble (amplitude `wobble` m, a different
//! offset per object and cycle, as a perception stack's object estimates jitter) and
//! the jitter seed `1 + k`: no two cycles of a workload send the same cloud, so the
//! service refits its map every cycle from points it has not seen. The full cycles
//! and the in-process baseline get the same cloud for the same `k`.

use anyhow::{Context, Result};
use glam::DVec2;
use riskplan_service::risk_map::RECOMMENDED_INFLATE_PER_EGO_WIDTH;
use riskplan_types::cloud::{PointSettings, generate_points};
use riskplan_types::scenario::{Area, Scenario};
use riskplan_types::stream::{Frame, StreamHeader};
use riskplan_types::wire::LabeledPoint;

/// Default wobble of the objects between clouds (m).
pub const DEFAULT_WOBBLE: f64 = 0.05;

/// The cloud source of one workload (cloud size x N).
#[derive(Debug, Clone)]
pub struct Workload {
    pub label: String,
    pub area: Area,
    /// Points of the first cloud (all are within a few points of it).
    pub points: usize,
    scenario: Scenario,
    header: StreamHeader,
    settings: PointSettings,
    wobble: f64,
}

impl Workload {
    /// Clouds of `scenario` with grid `spacing` (m) and object wobble `wobble` (m).
    pub fn new(
        scenario: &Scenario,
        header: &StreamHeader,
        spacing: f64,
        wobble: f64,
        label: String,
    ) -> Result<Self> {
        let settings = PointSettings::default()
            .spacing(spacing)
            .inflate(RECOMMENDED_INFLATE_PER_EGO_WIDTH * scenario.vehicle.width);
        let mut w = Self {
            label,
            area: scenario.area,
            points: 0,
            scenario: scenario.clone(),
            header: header.clone(),
            settings,
            wobble,
        };
        w.points = w.cloud(0, 0.0)?.len();
        Ok(w)
    }

    /// The displacement (m) of object `i` in cycle `k`: within a disc of radius `wobble`.
    pub fn offset(&self, i: usize, k: usize) -> DVec2 {
        let (i, k) = (i as f64, k as f64);
        let r = self.wobble * (0.5 + 0.5 * (1.3 * k + 2.1 * i).sin().abs());
        r * DVec2::from_angle(2.399_963 * k + 0.7 * i)
    }

    /// The cloud of cycle `k`, at time `t` (s) of its episode.
    pub fn cloud(&self, k: usize, t: f64) -> Result<Vec<LabeledPoint>> {
        let mut s = self.scenario.at_time(t);
        for (i, o) in s.objects.iter_mut().enumerate() {
            o.shape = o.shape.translated(self.offset(i, k));
        }
        let cloud = generate_points(&s, &self.settings.seed(1 + k as u64))
            .with_context(|| format!("points of cycle {k}"))?;
        let frame = Frame::from_cloud(0.0, None, &cloud, &self.header)?;
        Ok(frame.wire_points())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use riskplan_types::scenario::paper_case;

    #[test]
    fn every_cycle_gets_a_different_cloud_and_small_offsets() {
        let s = paper_case(1).expect("case 1");
        let h = StreamHeader::from_scenario(&s, 10.0, false, "test").expect("header");
        let w = Workload::new(&s, &h, 1.0, DEFAULT_WOBBLE, "t".into()).expect("workload");
        let a = w.cloud(3, 0.3).expect("cloud 3");
        let b = w.cloud(4, 0.4).expect("cloud 4");
        assert_ne!(a, b);
        assert_eq!(a, w.cloud(3, 0.3).expect("cloud 3 again"), "deterministic");
        for k in 0..50 {
            for i in 0..s.objects.len() {
                let d = w.offset(i, k).length();
                assert!((0.5 * DEFAULT_WOBBLE - 1e-12..=DEFAULT_WOBBLE + 1e-12).contains(&d));
            }
        }
    }
}
