//! Import of CommonRoad scenarios (XML, versions 2018b and 2020a) into
//! `risk-scenario/1`: lanelets -> road polygons, obstacles -> objects with their
//! recorded trajectories, the planning problem's initial state -> ego (converted from
//! CommonRoad's vehicle-centre reference point to our rear axle), an axis-aligned
//! window around the ego as the area. See docs/FORMAT.md, "Import from CommonRoad".

mod lane;
mod obstacles;
mod road;
mod xml;

use std::path::Path;
use std::str::FromStr;

use glam::DVec2;
use riskplan_types::scenario::{
    Area, EgoState, Horizon, Object, ObjectState, SCENARIO_FORMAT, Scenario, Vehicle,
    traffic_risk_values,
};
use roxmltree::{Document, Node};
use serde::Serialize;

pub use obstacles::{RawObstacle, Role};
pub use road::{Goal, InitialState};
pub use xml::ImportError;
use xml::{elements, err};

/// Format tag of the import's side file.
pub const IMPORT_INFO_FORMAT: &str = "riskplan-import/1";

/// Relative disagreement between the header's time step and the one the recorded
/// motion shows above which the import warns (and, with `auto`, uses the data's).
const STEP_TOLERANCE: f64 = 0.2;

/// Which time step size the trajectories' times use.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TimeStepChoice {
    /// The header's, unless the recorded motion disagrees by more than 20 %: then
    /// the data's.
    Auto,
    /// The header's `timeStepSize`, always.
    Header,
    /// The one the recorded motion shows (position increments / speed), always.
    Data,
    /// This many seconds.
    Seconds(f64),
}

impl FromStr for TimeStepChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Self::Auto),
            "header" => Ok(Self::Header),
            "data" => Ok(Self::Data),
            _ => match s.parse::<f64>() {
                Ok(v) if v > 0.0 && v.is_finite() => Ok(Self::Seconds(v)),
                _ => Err(format!(
                    "expected auto, header, data or a time step > 0 in seconds, got \"{s}\""
                )),
            },
        }
    }
}

/// Settings of an import.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportOptions {
    /// Id of the planning problem; default the first in the file.
    pub planning_problem: Option<String>,
    /// Window size `[along x, along y]` (m).
    pub window: [f64; 2],
    pub time_step: TimeStepChoice,
    /// The ego vehicle (CommonRoad files do not carry one).
    pub vehicle: Vehicle,
    pub horizon: Horizon,
}

impl Default for ImportOptions {
    fn default() -> Self {
        let paper = riskplan_types::scenario::paper_case(1);
        ImportOptions {
            planning_problem: None,
            window: [100.0, 100.0],
            time_step: TimeStepChoice::Auto,
            vehicle: paper.as_ref().map(|s| s.vehicle).unwrap_or(Vehicle {
                wheelbase: 2.7,
                steer_latency: 0.1,
                length: 4.5,
                width: 1.8,
                rear_overhang: Some(0.9),
                accel_min: -10.0,
                accel_max: 2.0,
                steer_min: -0.4,
                steer_max: 0.4,
            }),
            horizon: Horizon {
                t_final: 2.5,
                intervals: 50,
            },
        }
    }
}

/// What the import found and decided, written beside the scenario.
#[derive(Debug, Clone, Serialize)]
pub struct ImportInfo {
    pub format: &'static str,
    /// File name of the XML (without its directory).
    pub source: String,
    pub benchmark_id: String,
    pub commonroad_version: String,
    pub planning_problem: String,
    pub time_step: TimeStepInfo,
    /// The planning problem's initial state as in the file (vehicle centre).
    pub initial_state: InitialState,
    /// The goal region, kept for later use.
    pub goals: Vec<Goal>,
    pub window: Area,
    pub counts: Counts,
    pub warnings: Vec<String>,
}

/// The time step sizes (s).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct TimeStepInfo {
    /// `timeStepSize` of the header.
    pub header: f64,
    /// Estimated from the recorded motion (None without moving obstacles).
    pub data: Option<f64>,
    /// The one the trajectories' times use.
    pub used: f64,
}

/// Counts of what the file holds and what was kept.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq, Eq)]
pub struct Counts {
    pub lanelets: usize,
    pub lanelets_not_road: usize,
    pub lanelets_outside: usize,
    pub roads: usize,
    pub obstacles: usize,
    pub dynamic_obstacles: usize,
    pub obstacles_outside: usize,
    /// Obstacles that do not exist at the ego's initial time.
    pub obstacles_absent: usize,
    /// Obstacles that are the ego itself (recorded at the ego's initial pose, as
    /// scenes converted from OpenSCENARIO do): dropped.
    pub obstacles_ego: usize,
    pub obstacles_kept: usize,
    /// Objects of the scenario (a shape group gives one object per shape).
    pub objects: usize,
    /// `<state>` elements of all `<trajectory>`s.
    pub trajectory_states: usize,
    pub planning_problems: usize,
}

/// A scenario and what the import found.
#[derive(Debug, Clone)]
pub struct Imported {
    pub scenario: Scenario,
    pub info: ImportInfo,
}

/// Reads and imports a CommonRoad XML file.
pub fn import_file(path: &Path, opts: &ImportOptions) -> Result<Imported, ImportError> {
    let text = std::fs::read_to_string(path).map_err(|source| ImportError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "commonroad".into());
    let source = path
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    import_str(&text, &name, &source, opts)
}

/// Everything read from the file before the window is applied.
struct Parsed {
    lanelets: Vec<road::Lanelet>,
    obstacles: Vec<RawObstacle>,
    problems: Vec<road::PlanningProblem>,
    counts: Counts,
}

fn parse_root(
    doc: &Document,
    root: Node,
    warnings: &mut Vec<String>,
) -> Result<Parsed, ImportError> {
    let mut p = Parsed {
        lanelets: Vec::new(),
        obstacles: Vec::new(),
        problems: Vec::new(),
        counts: Counts::default(),
    };
    for c in elements(root) {
        match c.tag_name().name() {
            "lanelet" => p.lanelets.push(road::parse_lanelet(doc, c, warnings)?),
            "staticObstacle" | "dynamicObstacle" | "environmentObstacle" | "obstacle" => {
                p.obstacles.push(obstacles::parse(doc, c, warnings)?)
            }
            "planningProblem" => p.problems.push(road::parse_problem(doc, c)?),
            // Known and not needed by the planner.
            "location" | "scenarioTags" | "trafficSign" | "trafficLight" | "intersection"
            | "geoReference" => {}
            other => warnings.push(format!(
                "line {}: <{other}> not supported, ignored",
                xml::line(doc, c)
            )),
        }
    }
    p.counts.lanelets = p.lanelets.len();
    p.counts.obstacles = p.obstacles.len();
    p.counts.dynamic_obstacles = p
        .obstacles
        .iter()
        .filter(|o| o.role == Role::Dynamic)
        .count();
    p.counts.trajectory_states = p.obstacles.iter().map(|o| o.trajectory_states).sum();
    p.counts.planning_problems = p.problems.len();
    Ok(p)
}

/// Imports CommonRoad XML text; `name` becomes the scenario's name, `source` is the
/// file name recorded in the info.
pub fn import_str(
    text: &str,
    name: &str,
    source: &str,
    opts: &ImportOptions,
) -> Result<Imported, ImportError> {
    let doc = Document::parse(text)?;
    let root = doc.root_element();
    if root.tag_name().name() != "commonRoad" {
        return Err(err(&doc, root, "the root element must be <commonRoad>"));
    }
    let header = root
        .attribute("timeStepSize")
        .ok_or_else(|| err(&doc, root, "missing attribute timeStepSize"))?;
    let header: f64 = match header.trim().parse::<f64>() {
        Ok(v) if v > 0.0 && v.is_finite() => v,
        _ => {
            return Err(err(
                &doc,
                root,
                format!("timeStepSize must be a number > 0, got \"{header}\""),
            ));
        }
    };
    let mut warnings = Vec::new();
    let parsed = parse_root(&doc, root, &mut warnings)?;
    let problem = pick_problem(&doc, root, &parsed.problems, opts)?;
    let data = data_time_step(&parsed.obstacles);
    let used = choose_time_step(header, data, opts.time_step, &mut warnings);
    let (ego, delta_warning) = ego_state(&problem.initial, &opts.vehicle);
    warnings.extend(delta_warning);
    let window = window_around(&ego, opts)?;
    let mut counts = parsed.counts;
    let roads = roads_in(&parsed.lanelets, &window, &mut counts);
    if roads.is_empty() {
        warnings.push("no road lanelet in the window: the whole area is road shoulder".into());
    }
    let objects = objects_in(
        &parsed.obstacles,
        &problem.initial,
        used,
        &window,
        &mut counts,
    );
    let (reference_line, along) = ego_reference_line(&parsed.lanelets, &ego, opts);
    if reference_line.is_none() {
        warnings
            .push("no driving lanelet contains the ego going its way: no reference line".into());
    }
    let scenario = Scenario {
        format: SCENARIO_FORMAT.into(),
        name: name.to_string(),
        description: format!(
            "CommonRoad {} (version {}), planning problem {}, imported by riskplan import{along}",
            root.attribute("benchmarkID").unwrap_or("?"),
            root.attribute("commonRoadVersion").unwrap_or("?"),
            problem.id
        ),
        risk_values: traffic_risk_values(),
        area: window,
        roads,
        ego,
        reference_line,
        vehicle: opts.vehicle,
        horizon: opts.horizon,
        objects,
    };
    scenario.validate()?;
    for w in &warnings {
        tracing::warn!("{source}: {w}");
    }
    let info = ImportInfo {
        format: IMPORT_INFO_FORMAT,
        source: source.to_string(),
        benchmark_id: root.attribute("benchmarkID").unwrap_or("").to_string(),
        commonroad_version: root
            .attribute("commonRoadVersion")
            .unwrap_or("")
            .to_string(),
        planning_problem: problem.id.clone(),
        time_step: TimeStepInfo { header, data, used },
        initial_state: problem.initial,
        goals: problem.goals.clone(),
        window,
        counts,
        warnings,
    };
    Ok(Imported { scenario, info })
}

fn pick_problem<'p>(
    doc: &Document,
    root: Node,
    problems: &'p [road::PlanningProblem],
    opts: &ImportOptions,
) -> Result<&'p road::PlanningProblem, ImportError> {
    match &opts.planning_problem {
        Some(id) => problems.iter().find(|p| &p.id == id).ok_or_else(|| {
            ImportError::Option(format!(
                "no planning problem with id {id} (the file has: {})",
                problems
                    .iter()
                    .map(|p| p.id.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        }),
        None => problems
            .first()
            .ok_or_else(|| err(doc, root, "no <planningProblem>: nothing to plan for")),
    }
}

/// Seconds per time step that the recorded motion shows: the sum of the position
/// increments over the sum of (mean speed x steps), over all moving obstacles' state
/// pairs (speed above 0.5 m/s, where the ratio means something).
pub fn data_time_step(obstacles: &[RawObstacle]) -> Option<f64> {
    let (mut dist, mut speed_steps) = (0.0, 0.0);
    for o in obstacles.iter().filter(|o| o.role == Role::Dynamic) {
        for w in o.states.windows(2) {
            let vm = 0.5 * (w[0].v + w[1].v);
            if vm > 0.5 {
                dist += DVec2::from(w[1].pos).distance(DVec2::from(w[0].pos));
                speed_steps += vm * (w[1].step - w[0].step) as f64;
            }
        }
    }
    (speed_steps > 0.0 && dist > 0.0).then(|| dist / speed_steps)
}

/// The time step to use. A data step within 10 % of an integer multiple (or
/// fraction) of the header's is snapped to it: the typical mismatch is a recording
/// down-sampled by an integer factor without the header being updated.
fn choose_time_step(
    header: f64,
    data: Option<f64>,
    choice: TimeStepChoice,
    warnings: &mut Vec<String>,
) -> f64 {
    let snapped = data.map(|d| {
        let r = d / header;
        let (k, up) = if r >= 1.0 {
            (r.round(), true)
        } else {
            ((1.0 / r).round(), false)
        };
        let rr = if up { r } else { 1.0 / r };
        match (k >= 1.0 && (rr - k).abs() <= 0.1 * k, up) {
            (true, true) => header * k,
            (true, false) => header / k,
            (false, _) => d,
        }
    });
    let disagree = data.is_some_and(|d| (d / header - 1.0).abs() > STEP_TOLERANCE);
    if disagree && let (Some(d), Some(s)) = (data, snapped) {
        warnings.push(format!(
            "recorded motion disagrees with timeStepSize {header} s: position increments / (velocity x steps) give {d:.4} s per step (factor {:.2}); {}",
            d / header,
            match choice {
                TimeStepChoice::Auto | TimeStepChoice::Data => format!("using {s} s (--time-step header keeps the header's)"),
                TimeStepChoice::Header => "keeping the header's (--time-step header)".into(),
                TimeStepChoice::Seconds(v) => format!("using {v} s (--time-step)"),
            }
        ));
    }
    match choice {
        TimeStepChoice::Header => header,
        TimeStepChoice::Seconds(v) => v,
        TimeStepChoice::Data => snapped.unwrap_or(header),
        TimeStepChoice::Auto => {
            if disagree {
                snapped.unwrap_or(header)
            } else {
                header
            }
        }
    }
}

/// Our ego state (rear axle) from CommonRoad's initial state (vehicle centre): the
/// rear axle lies `length / 2 - rear_overhang` behind the centre along the heading.
/// The steering angle is the one that gives the recorded yaw rate at the recorded
/// speed, `atan(yaw_rate L / v)`, clamped to the steering bounds (reported).
pub fn ego_state(s: &InitialState, vehicle: &Vehicle) -> (EgoState, Option<String>) {
    let back = 0.5 * vehicle.length - vehicle.rear_overhang();
    let dir = DVec2::from_angle(s.phi);
    let p = DVec2::new(s.x, s.y) - back * dir;
    let v = s.v.max(0.0);
    let mut warning = (s.v < 0.0).then(|| format!("initial speed {} < 0 set to 0", s.v));
    let raw = if v > 0.1 {
        (s.yaw_rate * vehicle.wheelbase / v).atan()
    } else {
        0.0
    };
    let delta = raw.clamp(vehicle.steer_min, vehicle.steer_max);
    if delta != raw {
        warning = Some(format!(
            "initial steering angle {raw:.3} rad (from the yaw rate) clamped to {delta:.3}"
        ));
    }
    (
        EgoState {
            x: p.x,
            y: p.y,
            phi: s.phi,
            v,
            delta,
            v_ref: None,
        },
        warning,
    )
}

/// The ego's reference line ([`lane::reference_line`] from CommonRoad's reference
/// point, the vehicle centre), reaching 1.5 times the horizon's travel at the design
/// speed `v + max(a_max, 0) t_final` plus 10 m ahead, and the text naming its lanelets
/// for the scenario's description (empty without a line).
fn ego_reference_line(
    lanelets: &[road::Lanelet],
    ego: &EgoState,
    opts: &ImportOptions,
) -> (Option<Vec<[f64; 2]>>, String) {
    let t = opts.horizon.t_final;
    let ahead = 1.5 * (ego.v + opts.vehicle.accel_max.max(0.0) * t) * t + 10.0;
    let centre = ego_centre(ego, &opts.vehicle);
    match lane::reference_line(lanelets, centre, ego.phi, ahead) {
        Some((line, ids)) => (
            Some(line),
            format!("; reference line along lanelets {}", ids.join(", ")),
        ),
        None => (None, String::new()),
    }
}

/// The vehicle-centre position of an ego state: the inverse of [`ego_state`]'s
/// conversion.
pub fn ego_centre(e: &EgoState, vehicle: &Vehicle) -> DVec2 {
    let back = 0.5 * vehicle.length - vehicle.rear_overhang();
    DVec2::new(e.x, e.y) + back * DVec2::from_angle(e.phi)
}

/// The axis-aligned window: `window[0]` along x, `window[1]` along y, centred half
/// the constant-speed travel over the horizon ahead of the ego (`v t_final / 2`
/// along the heading), then moved back as needed so the ego's rear axle stays at
/// least a body length + 2 m inside every edge (the planner keeps its nodes a body
/// length inside the area).
fn window_around(ego: &EgoState, opts: &ImportOptions) -> Result<Area, ImportError> {
    let [lx, ly] = opts.window;
    let margin = opts.vehicle.length + 2.0;
    if !(lx.is_finite() && ly.is_finite() && lx > 2.0 * margin && ly > 2.0 * margin) {
        return Err(ImportError::Option(format!(
            "--window {lx}x{ly}: both sides must be finite and > {} m (two body lengths + 4 m)",
            2.0 * margin
        )));
    }
    let ahead = 0.5 * ego.v * opts.horizon.t_final;
    let c = DVec2::new(ego.x, ego.y) + ahead * DVec2::from_angle(ego.phi);
    let (hx, hy) = (0.5 * lx - margin, 0.5 * ly - margin);
    let cx = c.x.clamp(ego.x - hx, ego.x + hx);
    let cy = c.y.clamp(ego.y - hy, ego.y + hy);
    Ok(Area {
        x_min: cx - 0.5 * lx,
        x_max: cx + 0.5 * lx,
        y_min: cy - 0.5 * ly,
        y_max: cy + 0.5 * ly,
    })
}

fn overlaps(area: &Area, (lo, hi): (DVec2, DVec2)) -> bool {
    lo.x <= area.x_max && hi.x >= area.x_min && lo.y <= area.y_max && hi.y >= area.y_min
}

fn roads_in(
    lanelets: &[road::Lanelet],
    window: &Area,
    counts: &mut Counts,
) -> Vec<riskplan_types::geometry::Shape> {
    let mut roads = Vec::new();
    for l in lanelets {
        if !l.road {
            counts.lanelets_not_road += 1;
            continue;
        }
        let Some(p) = &l.polygon else { continue };
        if overlaps(window, p.bounding_box()) {
            roads.push(p.clone());
        } else {
            counts.lanelets_outside += 1;
        }
    }
    counts.roads = roads.len();
    roads
}

/// The pose of an obstacle at time step `step` (linear between the bracketing
/// states), `None` if it does not exist then.
fn pose_at_step(o: &RawObstacle, step: i64) -> Option<obstacles::RawState> {
    let first = o.states.first()?;
    if o.role == Role::Static || o.states.len() == 1 {
        return (step >= first.step || o.role == Role::Static).then_some(*first);
    }
    let i = o.states.iter().rposition(|s| s.step <= step)?;
    let a = o.states[i];
    if a.step == step {
        return Some(a);
    }
    let b = o.states.get(i + 1)?;
    let s = (step - a.step) as f64 / (b.step - a.step) as f64;
    let pa = DVec2::from(a.pos);
    let p = pa.lerp(DVec2::from(b.pos), s);
    Some(obstacles::RawState {
        step,
        pos: [p.x, p.y],
        phi: a.phi + s * (b.phi - a.phi),
        v: a.v + s * (b.v - a.v),
    })
}

/// Whether an obstacle's pose is the ego's initial pose (within 0.5 m and 0.2 rad):
/// the ego recorded as an obstacle.
fn is_ego(s: &obstacles::RawState, ego: &InitialState) -> bool {
    let dphi = (s.phi - ego.phi + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
        - std::f64::consts::PI;
    DVec2::from(s.pos).distance(DVec2::new(ego.x, ego.y)) < 0.5 && dphi.abs() < 0.2
}

/// The scenario's objects: each obstacle that exists at the ego's initial step `t0`,
/// is not the ego itself and overlaps the window, posed at `t0`; moving ones carry
/// their recording from `t0` on (`t = (step - t0) dt`) and their velocity at `t0`.
fn objects_in(
    obstacles: &[RawObstacle],
    ego: &InitialState,
    dt: f64,
    window: &Area,
    counts: &mut Counts,
) -> Vec<Object> {
    let t0 = ego.step;
    let mut out = Vec::new();
    for o in obstacles {
        let Some(s0) = pose_at_step(o, t0) else {
            counts.obstacles_absent += 1;
            continue;
        };
        if o.role == Role::Dynamic && is_ego(&s0, ego) {
            counts.obstacles_ego += 1;
            continue;
        }
        let p0 = DVec2::from(s0.pos);
        let shapes: Vec<_> = o
            .shapes
            .iter()
            .map(|sh| sh.rigidly_moved(DVec2::ZERO, 0.0, p0, s0.phi))
            .collect();
        if !shapes.iter().any(|s| overlaps(window, s.bounding_box())) {
            counts.obstacles_outside += 1;
            continue;
        }
        counts.obstacles_kept += 1;
        let trajectory = (o.role == Role::Dynamic && o.states.len() > 1).then(|| {
            let mut tr = vec![s0];
            tr.extend(o.states.iter().filter(|s| s.step > t0).copied());
            tr.iter()
                .map(|s| ObjectState {
                    t: (s.step - t0) as f64 * dt,
                    x: s.pos[0],
                    y: s.pos[1],
                    phi: s.phi,
                    v: s.v,
                })
                .collect::<Vec<_>>()
        });
        let velocity = (o.role == Role::Dynamic).then(|| {
            let d = s0.v * DVec2::from_angle(s0.phi);
            [d.x, d.y]
        });
        for shape in shapes {
            out.push(Object {
                class: o.class.to_string(),
                shape,
                velocity,
                trajectory: trajectory.clone(),
            });
        }
    }
    counts.objects = out.len();
    out
}

#[cfg(test)]
pub(crate) mod tests;
