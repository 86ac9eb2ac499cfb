//! The per-scene figure of `riskplan eval`: the fitted map, the planner's path and the
//! two baselines', and the scene over time (every [`FRAME`] s, the moving objects'
//! outlines and the ego's footprint along the plan, darker to lighter as time goes on),
//! so one sees who is where when.

use std::path::Path;

use anyhow::Result;
use glam::DVec2;
use plotters::style::RGBColor;
use riskplan_service::risk_map::RiskMap;
use riskplan_types::scenario::Scenario;

use super::baselines;
use super::validate::Plan;
use crate::plot::{MAP_PATH_COLORS, PathSeries};

/// Time between the drawn instants (s).
pub const FRAME: f64 = 0.5;

/// Writes `DIR/NAME.png` for scene `s` planned as `p` on `map`.
pub fn write_png(map: &RiskMap, s: &Scenario, p: &Plan, dir: &Path) -> Result<()> {
    let pts = |pl: &Plan| pl.states.iter().map(|x| DVec2::new(x[0], x[1])).collect();
    let paths = vec![
        PathSeries {
            label: "planner (OCP2)".into(),
            points: pts(p),
            color: MAP_PATH_COLORS[0],
        },
        PathSeries {
            label: "brake".into(),
            points: pts(&baselines::braking(s)),
            color: MAP_PATH_COLORS[1],
        },
        PathSeries {
            label: "constant".into(),
            points: pts(&baselines::constant(s)),
            color: MAP_PATH_COLORS[3],
        },
    ];
    crate::commands::map::write_map_image(
        &dir.join(format!("{}.png", s.name)),
        &format!(
            "{}: planner and baselines; objects and ego every {FRAME} s",
            s.name
        ),
        map,
        Some(s),
        &paths,
        &timed_outlines(s, p),
    )
}

/// Outlines of the moving objects and of the ego's footprint at `FRAME, 2 FRAME, ...`
/// up to the plan's end, shaded by time.
pub fn timed_outlines(s: &Scenario, p: &Plan) -> Vec<(Vec<DVec2>, RGBColor)> {
    let t_end = p.t.last().copied().unwrap_or(0.0);
    let frames = (t_end / FRAME + 1e-9).floor() as usize;
    let mut out = Vec::new();
    for f in 1..=frames {
        let t = f as f64 * FRAME;
        let fade = f as f64 / frames.max(1) as f64;
        let at = s.at_time(t);
        for (o, now) in s.objects.iter().zip(&at.objects) {
            if o.trajectory.is_some() || o.velocity.is_some() {
                out.push((now.shape.outline(), shade([245, 130, 48], fade)));
            }
        }
        if let Some(x) = state_at(p, t) {
            let fp = s.vehicle.footprint(x[0], x[1], x[2]).to_vec();
            out.push((fp, shade([230, 25, 75], fade)));
        }
    }
    out
}

/// The plan's state at time `t`, linear between nodes (None outside the plan).
fn state_at(p: &Plan, t: f64) -> Option<[f64; 5]> {
    let k = p.t.windows(2).position(|w| w[0] <= t && t <= w[1])?;
    let (t0, t1) = (p.t[k], p.t[k + 1]);
    let a = if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 };
    let (x0, x1) = (p.states[k], p.states[k + 1]);
    Some(std::array::from_fn(|i| x0[i] + a * (x1[i] - x0[i])))
}

/// `rgb` blended towards white by `fade` in [0, 1] (up to 70 %).
fn shade(rgb: [u8; 3], fade: f64) -> RGBColor {
    let mix = |c: u8| (c as f64 + 0.7 * fade * (255.0 - c as f64)).round() as u8;
    RGBColor(mix(rgb[0]), mix(rgb[1]), mix(rgb[2]))
}
