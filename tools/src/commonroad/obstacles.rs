//! CommonRoad obstacles (2020a `staticObstacle` / `dynamicObstacle` /
//! `environmentObstacle`, 2018b `obstacle` with a `role`): type, shape, states.

use riskplan_types::geometry::Shape;
use roxmltree::{Document, Node};

use super::xml::{ImportError, child, elements, err, num_child, point, req, time_step, value};

/// Whether an obstacle moves (has a recorded trajectory) or stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Static,
    Dynamic,
}

/// One state of an obstacle's recording, at an integer time step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawState {
    pub step: i64,
    pub pos: [f64; 2],
    pub phi: f64,
    pub v: f64,
}

/// An obstacle as read: shapes in its local frame, states sorted by time step
/// (the initial state first).
#[derive(Debug, Clone)]
pub struct RawObstacle {
    pub role: Role,
    /// Our class.
    pub class: &'static str,
    pub shapes: Vec<Shape>,
    pub states: Vec<RawState>,
    /// States in `<trajectory>` (without the initial state).
    pub trajectory_states: usize,
}

/// Our class of a CommonRoad obstacle type; `None` for unknown types.
pub fn class_of(kind: &str) -> Option<&'static str> {
    Some(match kind {
        "pedestrian" => "pedestrian",
        "bicycle" => "cyclist",
        "car" | "taxi" | "motorcycle" | "priorityVehicle" | "parkedVehicle" => "car",
        "truck" | "bus" | "train" => "truck",
        "building" | "pillar" | "constructionZone" | "roadBoundary" | "median_strip" => {
            "static_obstacle"
        }
        _ => return None,
    })
}

/// Reads one obstacle element; `tag` is its element name. Unknown child elements
/// and unknown types become warnings.
pub fn parse(
    doc: &Document,
    n: Node,
    warnings: &mut Vec<String>,
) -> Result<RawObstacle, ImportError> {
    let id = n
        .attribute("id")
        .ok_or_else(|| err(doc, n, "missing attribute id"))?
        .to_string();
    let role = match n.tag_name().name() {
        "dynamicObstacle" => Role::Dynamic,
        "staticObstacle" | "environmentObstacle" => Role::Static,
        _ => {
            let r = req(doc, n, "role")?;
            match r.text().unwrap_or("").trim() {
                "dynamic" => Role::Dynamic,
                "static" => Role::Static,
                other => return Err(err(doc, r, format!("unknown role \"{other}\""))),
            }
        }
    };
    let t = req(doc, n, "type")?;
    let kind = t.text().unwrap_or("").trim().to_string();
    let class = match class_of(&kind) {
        Some(c) => c,
        None => {
            warnings.push(format!(
                "line {}: obstacle {id}: unknown type \"{kind}\", imported as car",
                super::xml::line(doc, t)
            ));
            "car"
        }
    };
    let shapes = parse_shape(doc, req(doc, n, "shape")?)?;
    let mut states = Vec::new();
    let mut trajectory_states = 0;
    if let Some(s0) = child(n, "initialState") {
        states.push(parse_state(doc, s0)?);
    }
    for c in elements(n) {
        match c.tag_name().name() {
            "type" | "role" | "shape" | "initialState" => {}
            "trajectory" => {
                for s in elements(c).filter(|s| s.tag_name().name() == "state") {
                    states.push(parse_state(doc, s)?);
                    trajectory_states += 1;
                }
            }
            other => warnings.push(format!(
                "line {}: obstacle {id}: <{other}> not supported, ignored{}",
                super::xml::line(doc, c),
                if other == "occupancySet" {
                    " (the obstacle is treated as frozen)"
                } else {
                    ""
                }
            )),
        }
    }
    if states.is_empty() {
        // 2020a environment obstacles have no state: their shape is in world coordinates.
        if n.tag_name().name() != "environmentObstacle" {
            return Err(err(doc, n, "missing <initialState>"));
        }
        states.push(RawState {
            step: 0,
            pos: [0.0, 0.0],
            phi: 0.0,
            v: 0.0,
        });
    }
    for w in states.windows(2) {
        if w[1].step <= w[0].step {
            return Err(err(
                doc,
                n,
                format!(
                    "time steps must increase: state at step {} follows step {}",
                    w[1].step, w[0].step
                ),
            ));
        }
    }
    Ok(RawObstacle {
        role,
        class,
        shapes,
        states,
        trajectory_states,
    })
}

/// A state: position point, orientation, time step, velocity (0 if absent, as for
/// parked obstacles).
fn parse_state(doc: &Document, s: Node) -> Result<RawState, ImportError> {
    let pos_el = req(doc, s, "position")?;
    let pos = match child(pos_el, "point") {
        Some(p) => point(doc, p)?,
        None => {
            return Err(err(
                doc,
                pos_el,
                "only a <point> position is supported for obstacle states",
            ));
        }
    };
    let phi = match child(s, "orientation") {
        Some(o) => value(doc, o)?.0,
        None => 0.0,
    };
    let step = time_step(doc, req(doc, s, "time")?)?;
    let v = match child(s, "velocity") {
        Some(v) => value(doc, v)?.0,
        None => 0.0,
    };
    Ok(RawState { step, pos, phi, v })
}

/// A `<shape>` (or goal `<position>`) element: rectangles, circles and polygons,
/// possibly grouped in `<shapeGroup>`; other children are an error.
pub fn parse_shape(doc: &Document, n: Node) -> Result<Vec<Shape>, ImportError> {
    let mut out = Vec::new();
    for c in elements(n) {
        match c.tag_name().name() {
            "rectangle" => {
                let center = child(c, "center").map(|p| point(doc, p)).transpose()?;
                let heading = match child(c, "orientation") {
                    Some(o) => super::xml::number(doc, o)?,
                    None => 0.0,
                };
                out.push(Shape::Rect {
                    center: center.unwrap_or([0.0, 0.0]),
                    size: [num_child(doc, c, "length")?, num_child(doc, c, "width")?],
                    heading,
                });
            }
            "circle" => {
                let center = child(c, "center").map(|p| point(doc, p)).transpose()?;
                out.push(Shape::Circle {
                    center: center.unwrap_or([0.0, 0.0]),
                    radius: num_child(doc, c, "radius")?,
                });
            }
            "polygon" => {
                let pts = elements(c)
                    .filter(|p| p.tag_name().name() == "point")
                    .map(|p| point(doc, p))
                    .collect::<Result<Vec<_>, _>>()?;
                out.push(Shape::Polygon { points: pts });
            }
            "shapeGroup" => out.extend(parse_shape(doc, c)?),
            other => return Err(err(doc, c, format!("unsupported shape <{other}>"))),
        }
        let last = out.last().cloned();
        if let Some(s) = last
            && let Err(e) = s.validate("shape", c.tag_name().name())
        {
            return Err(err(doc, c, e.to_string()));
        }
    }
    if out.is_empty() {
        return Err(err(doc, n, "no rectangle, circle or polygon"));
    }
    Ok(out)
}
