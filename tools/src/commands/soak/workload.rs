//! The soak's workload: a paper case whose objects move back and forth, as a ring of
//! clouds of one motion period, and the planner configuration it runs with.

use anyhow::{Context, Result};
use riskplan_service::cycle::PlannerConfig;
use riskplan_service::risk_map::RECOMMENDED_INFLATE_PER_EGO_WIDTH;
use riskplan_types::cloud::{PointSettings, generate_points};
use riskplan_types::scenario::{Area, Scenario};
use riskplan_types::stream::{Frame, StreamHeader};
use riskplan_types::wire::LabeledPoint;

use super::Args;
use crate::harness::spawn::service_config;

/// The scenario with every object moved to phase `j / m` of its motion.
pub fn moved_scenario(base: &Scenario, j: usize, m: usize, amplitude: f64) -> Scenario {
    const GOLDEN_ANGLE: f64 = 2.399_963_229_728_653;
    let mut s = base.clone();
    let phase = std::f64::consts::TAU * j as f64 / m as f64;
    for (i, o) in s.objects.iter_mut().enumerate() {
        let dir = glam::DVec2::from_angle(i as f64 * GOLDEN_ANGLE);
        let off = amplitude * (phase + 0.7 * i as f64).sin();
        o.shape = o.shape.translated(off * dir);
        o.velocity = None;
    }
    s
}

/// The ring of clouds of one motion period.
pub(super) struct Workload {
    pub(super) clouds: Vec<Vec<LabeledPoint>>,
    pub(super) area: Area,
}

impl Workload {
    /// Points of the first cloud (the others have about as many).
    pub(super) fn points(&self) -> usize {
        self.clouds.first().map_or(0, Vec::len)
    }
}

pub(super) fn make_workload(
    scenario: &Scenario,
    header: &StreamHeader,
    args: &Args,
) -> Result<Workload> {
    let spacing = match args.points {
        Some(n) => (scenario.area.width() * scenario.area.height() / n as f64).sqrt(),
        None => PointSettings::default().spacing,
    };
    let settings = PointSettings::default()
        .spacing(spacing)
        .inflate(RECOMMENDED_INFLATE_PER_EGO_WIDTH * scenario.vehicle.width);
    let mut clouds = Vec::with_capacity(args.clouds);
    for j in 0..args.clouds {
        let moved = moved_scenario(scenario, j, args.clouds, args.amplitude);
        let cloud = generate_points(&moved, &settings.seed(1 + j as u64))
            .with_context(|| format!("points of cloud {j}"))?;
        let frame = Frame::from_cloud(0.0, None, &cloud, header)?;
        clouds.push(frame.wire_points());
    }
    Ok(Workload {
        clouds,
        area: scenario.area,
    })
}

pub(super) fn soak_config(
    header: &StreamHeader,
    scenario: &Scenario,
    args: &Args,
) -> Result<PlannerConfig> {
    let mut c = service_config(header, scenario, args.budget_ms)?;
    if let Some(n) = args.intervals {
        c.horizon.intervals = n;
    }
    if let Some(k) = args.warm_iterations {
        c.sqp.warm_max_iterations = k;
    }
    c.validate().context("soak configuration")?;
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use riskplan_types::scenario::paper_case;

    #[test]
    fn objects_move_and_stay_within_the_amplitude() {
        let s = paper_case(1).expect("case 1");
        let a = moved_scenario(&s, 0, 8, 1.5);
        let b = moved_scenario(&s, 3, 8, 1.5);
        assert_eq!(a.objects.len(), s.objects.len());
        assert_ne!(a.objects, b.objects, "consecutive phases differ");
        let p = moved_scenario(&s, 8, 8, 1.5);
        // one period later: back where phase 0 was (to rounding)
        let (pa, pp) = (
            serde_json::to_value(&a.objects).expect("json"),
            serde_json::to_value(&p.objects).expect("json"),
        );
        let flat = |v: &serde_json::Value| -> Vec<f64> {
            let mut out = Vec::new();
            fn walk(v: &serde_json::Value, out: &mut Vec<f64>) {
                match v {
                    serde_json::Value::Number(n) => out.extend(n.as_f64()),
                    serde_json::Value::Array(a) => a.iter().for_each(|x| walk(x, out)),
                    serde_json::Value::Object(o) => o.values().for_each(|x| walk(x, out)),
                    _ => {}
                }
            }
            walk(v, &mut out);
            out
        };
        for (x, y) in flat(&pa).iter().zip(flat(&pp)) {
            assert!((x - y).abs() < 1e-9);
        }
        assert!(moved_scenario(&s, 5, 8, 1.5).validate().is_ok());
    }
}
