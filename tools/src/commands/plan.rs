//! `riskplan plan`: points (or a map) -> fit -> OCP1 (risk) -> OCP2 (steering).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use glam::DVec2;
use riskplan_service::ocp::{OcpProblem, Stage, Trajectory};
use riskplan_service::risk_map::{
    FitResult, FitSettings, MovingRisk, MovingRiskSettings, RiskField, RiskMap, SceneRisk,
    static_points,
};
use riskplan_service::sqp::{
    Objective, QpSolverKind, SqpResult, SqpSettings, TwoLevelResult, TwoLevelSolver,
};
use riskplan_types::cloud::generate_points_at;
use riskplan_types::scenario::Scenario;

use super::fit::{FitArgs, read_points};
use super::map::write_map_image;
use super::points::CloudArgs;
use crate::plot::{
    MAP_PATH_COLORS, PathSeries, STAGE_COLORS, TimePanel, TimeSeries, write_time_figure,
};
use crate::scenario_arg::ScenarioArg;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub scenario: ScenarioArg,
    /// Output directory (created if missing).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Fit the map to these labelled points instead of generating them.
    #[arg(long, value_name = "POINTS.csv", conflicts_with = "map")]
    pub points: Option<PathBuf>,
    /// Use this fitted map (`risk-map/1`) instead of fitting one.
    #[arg(long, value_name = "MAP.json")]
    pub map: Option<PathBuf>,
    #[command(flatten)]
    pub options: PlanOptions,
    /// Also render the paper's figures (map with paths; time plots) as PNG.
    #[arg(long)]
    pub png: bool,
}

/// Options of the OCP shared by `plan` and `demo`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlanOptions {
    /// Shooting intervals N (default: the scenario's horizon).
    #[arg(long)]
    pub intervals: Option<usize>,
    /// Risk budget epsilon of OCP2 (J1 <= J1* + epsilon); default 1e-3 * max(J1*, 1).
    #[arg(long)]
    pub epsilon: Option<f64>,
    /// OCP2's objective: `drive` (steering, acceleration and speed tracking to the ego's
    /// `v_ref`, default its initial speed) or `paper` (the paper's J2 = integral
    /// delta_s^2; reproduces the paper's results).
    #[arg(long, default_value = "drive", value_name = "drive|paper")]
    pub objective: Objective,
    #[command(flatten)]
    pub cloud: CloudArgs,
    #[command(flatten)]
    pub fit: FitArgs,
}

/// Everything one offline planning run produced.
pub struct PlanOutput {
    pub scenario: Scenario,
    pub map: RiskMap,
    /// The cloud's moving objects (None: a static scene).
    pub moving: Option<MovingRisk>,
    pub fit_settings: FitSettings,
    pub fit_result: Option<FitResult>,
    pub problem: OcpProblem,
    pub result: TwoLevelResult,
    /// The QP solver of the SQP's subproblems.
    pub qp_solver: QpSolverKind,
}

/// Fits (or reads) the map and solves both levels.
pub fn plan(
    scenario: Scenario,
    opts: &PlanOptions,
    points: Option<&Path>,
    map: Option<&Path>,
) -> Result<PlanOutput> {
    let fit_settings = opts.fit.settings()?;
    let (map, fit_result, moving) = match map {
        Some(path) => (super::map::read_map(path)?, None, None),
        None => {
            let (m, r, moving) = fit_for(&scenario, &fit_settings, &opts.cloud, points)?;
            (m, Some(r), moving)
        }
    };
    let mut problem = OcpProblem::from_scenario(&scenario)?;
    if let Some(n) = opts.intervals {
        problem.set_intervals(n)?;
    }
    problem.set_epsilon(opts.epsilon)?;
    let settings = SqpSettings {
        objective: opts.objective,
        ..SqpSettings::default()
    };
    // the problem reports J2 as the solver computes it
    problem.set_objective(settings.j2_objective())?;
    // the scenario's reference line (if any) pulls with the settings' weight
    problem.set_lateral_weight(settings.drive_w_lat)?;
    let qp_solver = settings.qp_solver;
    let mut solver = TwoLevelSolver::new(&problem, settings)?;
    let e = scenario.ego;
    let scene = SceneRisk::new(&map, moving.as_ref(), 0.0);
    let result = solver.solve(&scene, [e.x, e.y, e.phi, e.v, e.delta]);
    Ok(PlanOutput {
        scenario,
        map,
        moving,
        fit_settings,
        fit_result,
        problem,
        result,
        qp_solver,
    })
}

/// The fitted static map, its fit, and the cloud's moving objects (`None` for a
/// static scene: the paper's problem, bit for bit).
fn fit_for(
    scenario: &Scenario,
    settings: &FitSettings,
    cloud: &CloudArgs,
    points: Option<&Path>,
) -> Result<(RiskMap, FitResult, Option<MovingRisk>)> {
    let pts: Vec<(DVec2, f64, DVec2)> = match points {
        Some(path) => read_points(path, &scenario.area)?
            .cloud
            .points
            .iter()
            .map(|p| (p.pos, p.risk, p.vel))
            .collect(),
        // the scene at t = 0 with each point's velocity (moving objects' points move)
        None => generate_points_at(scenario, 0.0, &cloud.settings(scenario.vehicle.width))?
            .points
            .iter()
            .map(|p| (p.pos, p.risk, p.vel))
            .collect(),
    };
    let motion = MovingRiskSettings::default();
    let moving =
        Some(MovingRisk::from_points(pts.iter().copied(), &motion)).filter(|m| !m.is_empty());
    let (map, result) = riskplan_service::risk_map::fit_risk_map(
        scenario.area,
        static_points(pts.into_iter(), &motion),
        settings,
    )?;
    super::fit::print_fit(&map, &result);
    Ok((map, result, moving))
}

pub fn run(args: Args) -> Result<()> {
    let scenario = args.scenario.load()?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let out = plan(
        scenario,
        &args.options,
        args.points.as_deref(),
        args.map.as_deref(),
    )?;
    print_summary(&out);
    write_outputs(&out, &args.out, args.png)
}

/// Writes `NAME.map.json`, `NAME.risk.json`, `NAME.steering.json` and, with `png`, the figures.
pub fn write_outputs(out: &PlanOutput, dir: &Path, png: bool) -> Result<()> {
    let name = &out.scenario.name;
    let file = |suffix: &str| dir.join(format!("{name}.{suffix}"));
    let map_file = out
        .map
        .to_file(out.fit_settings.lambda, out.fit_result.as_ref());
    std::fs::write(file("map.json"), serde_json::to_string_pretty(&map_file)?)?;
    let r = &out.result.result;
    for traj in [&out.result.risk, &out.result.steering] {
        let mut tf = traj.to_file(name, r.j1_star, r.epsilon);
        tf.solver = solver_info(r, out.qp_solver);
        tf.j1_quadrature = Some(riskplan_types::formats::J1Quadrature {
            rule: "trapezoid".into(),
            samples_per_interval: out.problem.substeps(),
            body_offsets: out.problem.body_offsets(),
        });
        let path = file(&format!("{}.json", stage_name(traj.stage)));
        std::fs::write(&path, serde_json::to_string_pretty(&tf)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if png {
        write_figures(out, &file("map.png"), &file("time.png"))?;
    }
    println!("-> {}/{name}.*", dir.display());
    Ok(())
}

/// The paper's figures: the map with both paths, and the time plots of both levels.
pub fn write_figures(out: &PlanOutput, map_png: &Path, time_png: &Path) -> Result<()> {
    let stages = [&out.result.risk, &out.result.steering];
    let paths: Vec<PathSeries> = stages
        .iter()
        .zip(MAP_PATH_COLORS)
        .map(|(t, color)| PathSeries {
            label: stage_label(t.stage).to_string(),
            points: t.states.iter().map(|s| DVec2::new(s[0], s[1])).collect(),
            color,
        })
        .collect();
    let title = format!("{}: risk map and paths", out.scenario.name);
    write_map_image(map_png, &title, &out.map, Some(&out.scenario), &paths, &[])?;
    let panels = time_panels(&stages, &out.map);
    write_time_figure(
        time_png,
        &format!("{}: controls and states", out.scenario.name),
        &panels,
    )
}

fn stage_label(stage: Stage) -> &'static str {
    match stage {
        Stage::Risk => "OCP1 (min risk)",
        Stage::Steering => "OCP2 (min steering)",
    }
}

/// Steering angle, acceleration, velocity and risk along the path, one curve per stage.
pub fn time_panels(stages: &[&Trajectory], map: &RiskMap) -> Vec<TimePanel> {
    let series = |f: &dyn Fn(&Trajectory) -> Vec<f64>, steps: bool| -> Vec<TimeSeries> {
        stages
            .iter()
            .zip(STAGE_COLORS)
            .map(|(t, color)| TimeSeries {
                label: stage_label(t.stage).to_string(),
                t: t.t.clone(),
                values: f(t),
                color,
                steps,
            })
            .collect()
    };
    vec![
        TimePanel {
            y_label: "steering angle delta (rad)".into(),
            series: series(&|t| t.states.iter().map(|s| s[4]).collect(), false),
        },
        TimePanel {
            y_label: "acceleration a (m/s^2)".into(),
            series: series(&|t| t.controls.iter().map(|u| u[0]).collect(), true),
        },
        TimePanel {
            y_label: "velocity v (m/s)".into(),
            series: series(&|t| t.states.iter().map(|s| s[3]).collect(), false),
        },
        TimePanel {
            y_label: "risk at rear axle".into(),
            series: series(
                &|t| {
                    t.states
                        .iter()
                        .map(|s| map.risk(DVec2::new(s[0], s[1])))
                        .collect()
                },
                false,
            ),
        },
    ]
}

/// Smallest distance (m) between the ego's footprint at the nodes and any object.
pub fn min_clearance(scenario: &Scenario, traj: &Trajectory) -> f64 {
    traj.states
        .iter()
        .flat_map(|s| {
            let fp = scenario.vehicle.footprint(s[0], s[1], s[2]);
            scenario
                .objects
                .iter()
                .map(move |o| o.shape.distance_to_convex(&fp))
        })
        .fold(f64::INFINITY, f64::min)
}

/// The summary table of both levels.
pub fn print_summary(out: &PlanOutput) {
    let r = &out.result.result;
    println!(
        "{}: N = {} shooting intervals over {} s, epsilon {}",
        out.scenario.name,
        out.problem.intervals(),
        out.problem.t_final(),
        out.problem
            .epsilon_setting()
            .map_or("1e-3 * max(J1*, 1)".to_string(), |e| e.to_string())
    );
    if let Some(m) = &out.moving {
        println!(
            "{} moving objects, predicted at constant velocity (J1 charges them at v + {} m/s)",
            m.objects().len(),
            m.exposure_speed()
        );
    }
    println!(
        "{:<9} {:>11} {:>11} {:>11} {:>10} {:>6} {:>13}",
        "stage", "J1", "J2", "J1*", "epsilon", "iters", "clearance (m)"
    );
    for (t, iters) in [
        (&out.result.risk, r.iterations[0]),
        (&out.result.steering, r.iterations[1]),
    ] {
        println!(
            "{:<9} {:>11.4e} {:>11.4e} {:>11.4e} {:>10.2e} {:>6} {:>13.2}",
            stage_name(t.stage),
            t.j1,
            t.j2,
            r.j1_star,
            r.epsilon,
            iters,
            min_clearance(&out.scenario, t)
        );
    }
    let seed = r.seed.as_ref().map_or("none".to_string(), |s| {
        if s.warm {
            "warm start".to_string()
        } else {
            format!(
                "#{} (steer {:+.2} rad, accel {:+.1} m/s^2)",
                s.index, s.steering, s.accel
            )
        }
    });
    println!(
        "status: OCP1 {:?}, OCP2 {:?}; KKT {:.1e} / {:.1e}; violation {:.1e} / {:.1e}; seeds solved {}, winner {seed}",
        r.status[0],
        r.status[1],
        r.kkt[0],
        r.kkt[1],
        r.violation[0],
        r.violation[1],
        r.seeds_solved
    );
    println!(
        "time: {:.1} ms total ({:.1} ms QP, {:.1} ms sensitivities, {:.1} ms risk evaluation)",
        r.total_time * 1e3,
        r.qp_time * 1e3,
        r.sens_time * 1e3,
        r.risk_time * 1e3
    );
}

fn stage_name(stage: Stage) -> &'static str {
    match stage {
        Stage::Risk => "risk",
        Stage::Steering => "steering",
    }
}

/// The `solver` object of a `risk-trajectory/1` file.
fn solver_info(r: &SqpResult, qp: QpSolverKind) -> serde_json::Value {
    let method = match qp {
        QpSolverKind::Riccati => "gauss-newton SQP, Riccati interior-point QP subproblems",
        QpSolverKind::Clarabel => "gauss-newton SQP, clarabel QP/SOCP subproblems",
    };
    serde_json::json!({
        "method": method,
        "status": [format!("{:?}", r.status[0]), format!("{:?}", r.status[1])],
        "iterations": r.iterations,
        "kkt": r.kkt,
        "violation": r.violation,
        "seeds_solved": r.seeds_solved,
        "seed": r.seed.as_ref().map(|s| serde_json::json!({"index": s.index, "steering": s.steering, "accel": s.accel, "rollout_j1": s.rollout_j1, "warm": s.warm})),
        "time_s": {"total": r.total_time, "qp": r.qp_time, "sensitivities": r.sens_time, "risk": r.risk_time},
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;
    use riskplan_types::formats::TrajectoryFile;
    use riskplan_types::scenario::paper_case;

    #[derive(Parser)]
    struct Opts {
        #[command(flatten)]
        options: PlanOptions,
    }

    fn defaults() -> PlanOptions {
        Opts::parse_from(["test"]).options
    }

    fn png_size(path: &Path) -> (u32, u32) {
        let bytes = std::fs::read(path).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{} is not a PNG", path.display());
        let be = |r: std::ops::Range<usize>| u32::from_be_bytes(bytes[r].try_into().unwrap());
        (be(16..20), be(20..24))
    }

    /// The offline pipeline of `riskplan plan --case N --png` on every paper case: files
    /// that parse and validate in their formats, a map that round-trips, paths that keep
    /// clear of every object, and figures of the expected size.
    #[test]
    fn plan_writes_valid_files_and_figures_for_each_paper_case() {
        // removed on drop, also when the test fails
        let tmp = tempfile::Builder::new()
            .prefix("riskplan-plan-test-")
            .tempdir()
            .unwrap();
        let dir = tmp.path().to_path_buf();
        for case in 1..=3 {
            let scenario = paper_case(case).unwrap();
            let name = scenario.name.clone();
            let out = plan(scenario, &defaults(), None, None).unwrap();
            write_outputs(&out, &dir, true).unwrap();
            for stage in ["risk", "steering"] {
                let f =
                    TrajectoryFile::from_path(dir.join(format!("{name}.{stage}.json"))).unwrap();
                f.validate().unwrap();
                assert_eq!(f.intervals(), out.problem.intervals());
                assert_eq!(f.scenario, name);
            }
            let map = super::super::map::read_map(&dir.join(format!("{name}.map.json"))).unwrap();
            assert_eq!(map, out.map, "map file must round-trip");
            for t in [&out.result.risk, &out.result.steering] {
                let c = min_clearance(&out.scenario, t);
                assert!(
                    c > 0.0,
                    "{name} {:?}: footprint touches an object (clearance {c})",
                    t.stage
                );
            }
            assert_eq!(png_size(&dir.join(format!("{name}.map.png"))).0, 1000);
            assert_eq!(
                png_size(&dir.join(format!("{name}.time.png"))),
                (900, 60 + 4 * 220)
            );
        }
    }
}
