//! CommonRoad lanelets (road polygons) and planning problems (initial state, goal).

use riskplan_types::geometry::Shape;
use roxmltree::{Document, Node};
use serde::Serialize;

use super::obstacles::parse_shape;
use super::xml::{ImportError, child, elements, err, point, req, time_step, value};

/// Lanelet types that are not for driving: never part of the road. Shoulders and
/// bicycle lanes are not road either, so they get the `road_shoulder` risk that
/// everything off the road has.
const NOT_ROAD: [&str; 7] = [
    "sidewalk",
    "crosswalk",
    "border",
    "restricted",
    "restrictedArea",
    "shoulder",
    "bicycleLane",
];

/// One lanelet: its polygon (left bound, then the right bound reversed), whether it
/// is a driving lane, and for the ego's reference line its id, centre line (in
/// driving order) and successors' ids.
#[derive(Debug, Clone)]
pub struct Lanelet {
    pub polygon: Option<Shape>,
    pub road: bool,
    pub id: String,
    pub centre: Vec<[f64; 2]>,
    pub successors: Vec<String>,
}

/// The centre line between a lanelet's bounds: the midpoints of corresponding points
/// (CommonRoad gives both bounds the same number of points); bounds with different
/// counts are resampled at the same fractions of their lengths first.
pub fn centre_line(left: &[[f64; 2]], right: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let mid = |a: [f64; 2], b: [f64; 2]| [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])];
    if left.len() == right.len() {
        return left.iter().zip(right).map(|(&a, &b)| mid(a, b)).collect();
    }
    let n = left.len().max(right.len());
    let (l, r) = (resample(left, n), resample(right, n));
    l.into_iter().zip(r).map(|(a, b)| mid(a, b)).collect()
}

/// `n >= 2` points at equal fractions of the polyline's length.
fn resample(pts: &[[f64; 2]], n: usize) -> Vec<[f64; 2]> {
    let seg = |i: usize| {
        let (a, b) = (pts[i], pts[i + 1]);
        (b[0] - a[0]).hypot(b[1] - a[1])
    };
    let total: f64 = (0..pts.len() - 1).map(seg).sum();
    let mut out = Vec::with_capacity(n);
    let (mut i, mut start) = (0, 0.0);
    for j in 0..n {
        let target = total * j as f64 / (n - 1) as f64;
        while i + 2 < pts.len() && start + seg(i) < target {
            start += seg(i);
            i += 1;
        }
        let len = seg(i);
        let f = if len > 0.0 {
            ((target - start) / len).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (a, b) = (pts[i], pts[i + 1]);
        out.push([a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])]);
    }
    out
}

fn bound(doc: &Document, n: Node, name: &str) -> Result<Vec<[f64; 2]>, ImportError> {
    let b = req(doc, n, name)?;
    let pts = elements(b)
        .filter(|p| p.tag_name().name() == "point")
        .map(|p| point(doc, p))
        .collect::<Result<Vec<_>, _>>()?;
    if pts.len() < 2 {
        return Err(err(
            doc,
            b,
            format!("a bound needs >= 2 points, got {}", pts.len()),
        ));
    }
    Ok(pts)
}

/// Reads a lanelet; a degenerate polygon (zero area) is kept without a polygon and
/// reported.
pub fn parse_lanelet(
    doc: &Document,
    n: Node,
    warnings: &mut Vec<String>,
) -> Result<Lanelet, ImportError> {
    let id = n
        .attribute("id")
        .ok_or_else(|| err(doc, n, "missing attribute id"))?
        .to_string();
    let left = bound(doc, n, "leftBound")?;
    let right = bound(doc, n, "rightBound")?;
    let types: Vec<String> = elements(n)
        .filter(|c| c.tag_name().name() == "laneletType")
        .map(|c| c.text().unwrap_or("").trim().to_string())
        .collect();
    let road = !types.iter().any(|t| NOT_ROAD.contains(&t.as_str()));
    let centre = centre_line(&left, &right);
    let successors = elements(n)
        .filter(|c| c.tag_name().name() == "successor")
        .filter_map(|c| c.attribute("ref").map(str::to_string))
        .collect();
    let mut points = left;
    points.extend(right.into_iter().rev());
    let shape = Shape::Polygon { points };
    let polygon = match shape.validate("lanelet", "polygon") {
        Ok(()) => Some(shape),
        Err(e) => {
            warnings.push(format!(
                "line {}: lanelet {id}: skipped ({e})",
                super::xml::line(doc, n)
            ));
            None
        }
    };
    Ok(Lanelet {
        polygon,
        road,
        id,
        centre,
        successors,
    })
}

/// The planning problem's initial state, CommonRoad's reference point (the vehicle
/// centre).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct InitialState {
    pub x: f64,
    pub y: f64,
    pub phi: f64,
    pub v: f64,
    pub yaw_rate: f64,
    pub step: i64,
}

/// One goal state, kept as data for later use: each present field as its
/// `[min, max]` (exact values give `min == max`), positions as world-frame shapes or
/// lanelet ids.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Goal {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub time_step: Option<[f64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub orientation: Option<[f64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub velocity: Option<[f64; 2]>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub shapes: Vec<Shape>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub lanelets: Vec<String>,
}

/// A planning problem: id, initial state, goals.
#[derive(Debug, Clone)]
pub struct PlanningProblem {
    pub id: String,
    pub initial: InitialState,
    pub goals: Vec<Goal>,
}

fn range(doc: &Document, n: Node) -> Result<[f64; 2], ImportError> {
    if let Some(e) = child(n, "exact") {
        let v = super::xml::number(doc, e)?;
        return Ok([v, v]);
    }
    let a = super::xml::number(doc, req(doc, n, "intervalStart")?)?;
    let b = super::xml::number(doc, req(doc, n, "intervalEnd")?)?;
    Ok([a, b])
}

/// Reads a planning problem.
pub fn parse_problem(doc: &Document, n: Node) -> Result<PlanningProblem, ImportError> {
    let id = n
        .attribute("id")
        .ok_or_else(|| err(doc, n, "missing attribute id"))?
        .to_string();
    let s = req(doc, n, "initialState")?;
    let pos = req(doc, s, "position")?;
    let [x, y] = point(doc, req(doc, pos, "point")?)?;
    let opt = |name: &str| -> Result<f64, ImportError> {
        child(s, name).map_or(Ok(0.0), |c| value(doc, c).map(|v| v.0))
    };
    let initial = InitialState {
        x,
        y,
        phi: value(doc, req(doc, s, "orientation")?)?.0,
        v: value(doc, req(doc, s, "velocity")?)?.0,
        yaw_rate: opt("yawRate")?,
        step: time_step(doc, req(doc, s, "time")?)?,
    };
    let mut goals = Vec::new();
    for g in elements(n).filter(|c| c.tag_name().name() == "goalState") {
        let mut goal = Goal::default();
        for c in elements(g) {
            match c.tag_name().name() {
                "time" => goal.time_step = Some(range(doc, c)?),
                "orientation" => goal.orientation = Some(range(doc, c)?),
                "velocity" => goal.velocity = Some(range(doc, c)?),
                "position" => {
                    let refs: Vec<String> = elements(c)
                        .filter(|l| l.tag_name().name() == "lanelet")
                        .filter_map(|l| l.attribute("ref").map(str::to_string))
                        .collect();
                    if refs.is_empty() {
                        goal.shapes = parse_shape(doc, c)?;
                    } else {
                        goal.lanelets = refs;
                    }
                }
                _ => {}
            }
        }
        goals.push(goal);
    }
    Ok(PlanningProblem { id, initial, goals })
}
