//! The replay's figures: the driven path over the risk map, the driven states and
//! controls over time, and the latency over time.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use glam::DVec2;
use plotters::style::RGBColor;
use riskplan_service::risk_map::{RiskField, RiskMap, fit_risk_map};

use super::report::ReplayReport;
use crate::harness::sim::objects_at;
use crate::plot::{
    MapFigure, PathSeries, RiskGrid, STAGE_COLORS, TimePanel, TimeSeries, write_map_figure,
    write_time_figure,
};

/// Cell size of the rendered heat map (m).
const RENDER_CELL: f64 = 0.2;

/// Curve colours of the time plots (visible on white).
const COLORS: [RGBColor; 3] = [
    RGBColor(230, 25, 75),
    RGBColor(0, 130, 200),
    RGBColor(60, 60, 60),
];

/// The files [`write_figures`] wrote.
#[derive(Debug, Clone)]
pub struct FigureFiles {
    /// Risk map with the driven path and the last plan.
    pub map: PathBuf,
    /// Steering angle, acceleration, speed and risk along the driven path.
    pub time: PathBuf,
    /// Latency and planner cycle time per frame, SQP iterations.
    pub latency: PathBuf,
}

/// The map of the figures: the planner does not publish its map, so the last
/// frame's cloud is fitted offline with the planner's fit settings.
pub fn offline_map(r: &ReplayReport) -> Result<Option<RiskMap>> {
    let Some(frame) = &r.last_frame else {
        return Ok(None);
    };
    let cloud = frame.to_cloud(&r.header);
    if cloud.is_empty() {
        return Ok(None);
    }
    let pts = cloud.points.iter().map(|p| (p.pos, p.risk));
    let (map, _) = fit_risk_map(r.scenario.area, pts, &r.fit_settings)
        .context("fitting the map of the last frame")?;
    Ok(Some(map))
}

/// Writes `driven-map.png`, `driven-time.png` and `latency.png` into `dir`.
pub fn write_figures(r: &ReplayReport, dir: &Path) -> Result<FigureFiles> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let files = FigureFiles {
        map: dir.join("driven-map.png"),
        time: dir.join("driven-time.png"),
        latency: dir.join("latency.png"),
    };
    let map = offline_map(r)?;
    write_map(r, map.as_ref(), &files.map)?;
    write_time(r, map.as_ref(), &files.time)?;
    write_latency(r, &files.latency)?;
    Ok(files)
}

fn write_map(r: &ReplayReport, map: Option<&RiskMap>, path: &Path) -> Result<()> {
    let grid = match map {
        Some(m) => RiskGrid::sample(m.area(), RENDER_CELL, |p| m.risk(p)),
        None => RiskGrid::sample(r.scenario.area, 1.0, |_| 0.0),
    };
    let t_last = r.last_frame.as_ref().map_or(0.0, |f| f.time);
    let outlines: Vec<Vec<DVec2>> = objects_at(&r.scenario, t_last)
        .iter()
        .map(|s| s.outline())
        .collect();
    let mut paths = vec![PathSeries {
        label: if r.closed_loop {
            "driven path (closed loop)"
        } else {
            "ego path (stream)"
        }
        .into(),
        points: r
            .driven
            .iter()
            .map(|s| DVec2::new(s.state[0], s.state[1]))
            .collect(),
        color: STAGE_COLORS[0],
    }];
    if let Some(a) = r.frames.iter().rev().find_map(|f| f.answer.as_ref()) {
        paths.push(PathSeries {
            label: "last plan".into(),
            points: (0..a.nodes())
                .filter_map(|k| a.state(k))
                .map(|s| DVec2::new(s[0], s[1]))
                .collect(),
            color: STAGE_COLORS[1],
        });
    }
    let title = format!(
        "{}: replay, risk map of the last frame (t = {t_last:.2} s)",
        r.scenario.name
    );
    write_map_figure(
        path,
        &MapFigure {
            title: &title,
            grid: &grid,
            outlines: &outlines,
            timed: &[],
            paths: &paths,
        },
    )
}

fn series(label: &str, t: Vec<f64>, values: Vec<f64>, color: RGBColor) -> TimeSeries {
    TimeSeries {
        label: label.into(),
        t,
        values,
        color,
        steps: false,
    }
}

fn write_time(r: &ReplayReport, map: Option<&RiskMap>, path: &Path) -> Result<()> {
    let t: Vec<f64> = r.driven.iter().map(|s| s.t).collect();
    let col = |f: &dyn Fn(&crate::harness::sim::DrivenSample) -> f64| {
        r.driven.iter().map(f).collect::<Vec<f64>>()
    };
    let label = if r.closed_loop {
        "driven"
    } else {
        "stream ego"
    };
    let mut panels = vec![
        TimePanel {
            y_label: "steering angle delta (rad)".into(),
            series: vec![series(label, t.clone(), col(&|s| s.state[4]), COLORS[0])],
        },
        TimePanel {
            y_label: "acceleration a (m/s^2)".into(),
            series: vec![series(
                if r.closed_loop {
                    "applied"
                } else {
                    "planned (first control)"
                },
                t.clone(),
                col(&|s| s.control[0]),
                COLORS[0],
            )],
        },
        TimePanel {
            y_label: "velocity v (m/s)".into(),
            series: vec![series(label, t.clone(), col(&|s| s.state[3]), COLORS[0])],
        },
    ];
    if let Some(m) = map {
        panels.push(TimePanel {
            y_label: "risk at rear axle".into(),
            series: vec![series(
                label,
                t,
                col(&|s| m.risk(DVec2::new(s.state[0], s.state[1]))),
                COLORS[0],
            )],
        });
    }
    let title = format!("{}: replay, {} states and controls", r.scenario.name, label);
    write_time_figure(path, &title, &panels)
}

fn write_latency(r: &ReplayReport, path: &Path) -> Result<()> {
    let answered: Vec<_> = r
        .frames
        .iter()
        .filter_map(|f| f.answer.as_ref().map(|a| (f.time, a)))
        .collect();
    let t: Vec<f64> = answered.iter().map(|(t, _)| *t).collect();
    let mut lat = vec![
        series(
            "state -> trajectory",
            t.clone(),
            answered
                .iter()
                .map(|(_, a)| a.latency_ns as f64 * 1e-6)
                .collect(),
            COLORS[0],
        ),
        series(
            "planner cycle",
            t.clone(),
            answered
                .iter()
                .map(|(_, a)| a.timing.cycle_ns as f64 * 1e-6)
                .collect(),
            COLORS[1],
        ),
    ];
    if let (Some(b), Some(t0), Some(t1)) = (r.budget_ms, t.first(), t.last()) {
        lat.push(series(
            "cycle budget",
            vec![*t0, *t1],
            vec![b, b],
            COLORS[2],
        ));
    }
    let iters = vec![
        series(
            "OCP1",
            t.clone(),
            answered
                .iter()
                .map(|(_, a)| f64::from(a.iterations_ocp1))
                .collect(),
            COLORS[0],
        ),
        series(
            "OCP2",
            t,
            answered
                .iter()
                .map(|(_, a)| f64::from(a.iterations_ocp2))
                .collect(),
            COLORS[1],
        ),
    ];
    let panels = [
        TimePanel {
            y_label: "latency (ms)".into(),
            series: lat,
        },
        TimePanel {
            y_label: "SQP iterations".into(),
            series: iters,
        },
    ];
    let title = format!("{}: replay latency per frame", r.scenario.name);
    write_time_figure(path, &title, &panels)
}
