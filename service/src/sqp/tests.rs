use glam::DVec2;

use super::*;
use crate::model::{CarModel, State};
use crate::ocp::test_field::{Bump, BumpField};
use crate::ocp::{OcpProblem, Trajectory};

pub(crate) fn case(n: usize) -> riskplan_types::scenario::Scenario {
    let text = match n {
        1 => include_str!("../../../scenarios/paper-case-1.json"),
        2 => include_str!("../../../scenarios/paper-case-2.json"),
        _ => include_str!("../../../scenarios/paper-case-3.json"),
    };
    serde_json::from_str(text).expect("embedded scenario parses")
}

pub(crate) fn bump_field(y: f64) -> BumpField {
    BumpField {
        min: DVec2::new(-25.0, -5.0),
        max: DVec2::new(35.0, 39.0),
        bumps: vec![
            Bump {
                center: DVec2::new(8.0, y),
                radius: 3.0,
                height: 30.0,
            },
            Bump {
                center: DVec2::new(0.0, 21.0),
                radius: 2.5,
                height: 20.0,
            },
        ],
    }
}

/// Independent fine RK4 re-simulation of a trajectory's controls from its x0.
pub(crate) fn resimulate(model: &CarModel, tr: &Trajectory, substeps: usize) -> Vec<State> {
    let mut x = tr.states[0];
    let mut out = vec![x];
    for (k, u) in tr.controls.iter().enumerate() {
        let dt = tr.t[k + 1] - tr.t[k];
        let h = dt / substeps as f64;
        for _ in 0..substeps {
            x = model.rk4_step(&x, u, h);
        }
        out.push(x);
    }
    out
}

pub(crate) fn check_trajectory(p: &OcpProblem, tr: &Trajectory, x0: &State) {
    assert_eq!(tr.states.len(), p.intervals() + 1);
    for (a, b) in tr.states[0].iter().zip(x0) {
        assert!((a - b).abs() < 1e-6, "initial state");
    }
    let sim = resimulate(&p.model, tr, 200);
    for (k, (a, b)) in sim.iter().zip(&tr.states).enumerate() {
        let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
        assert!(d < 0.01, "node {k}: re-simulation differs by {d} m");
    }
    let b = p.bounds();
    let tol = 1e-6;
    for u in &tr.controls {
        assert!(
            u[0] >= b.accel[0] - tol && u[0] <= b.accel[1] + tol,
            "accel {u:?}"
        );
        assert!(
            u[1] >= b.steer[0] - tol && u[1] <= b.steer[1] + tol,
            "steer {u:?}"
        );
    }
    for x in &tr.states[1..] {
        assert!(x[3] >= -tol, "v >= 0: {x:?}");
        assert!(
            x[0] >= b.x[0] - tol
                && x[0] <= b.x[1] + tol
                && x[1] >= b.y[0] - tol
                && x[1] <= b.y[1] + tol
        );
    }
    assert!(tr.states.iter().flatten().all(|v| v.is_finite()));
}

fn solver() -> (OcpProblem, TwoLevelSolver) {
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let s = TwoLevelSolver::new(&p, SqpSettings::default()).unwrap();
    (p, s)
}

#[test]
fn settings_builder_validation_and_toml() {
    assert!(SqpSettings::default().validate().is_ok());
    let e = SqpSettings::builder()
        .max_iterations(0)
        .build()
        .unwrap_err()
        .to_string();
    assert!(e.contains("max_iterations"), "{e}");
    let e = SqpSettings::builder()
        .tol_kkt(-1.0)
        .build()
        .unwrap_err()
        .to_string();
    assert!(e.contains("tol_kkt"), "{e}");
    assert!(
        SqpSettings::builder()
            .max_duration(Some(0.0))
            .build()
            .is_err()
    );
    assert!(SqpSettings::builder().seed_braking(vec![]).build().is_err());
    assert!(SqpSettings::builder().backtrack(1.5).build().is_err());
    let s: SqpSettings = toml::from_str("max_iterations = 7\nmax_duration = 0.05\n").unwrap();
    assert_eq!(s.max_iterations, 7);
    assert_eq!(s.max_duration, Some(0.05));
    assert_eq!(s.tol_kkt, SqpSettings::default().tol_kkt);
    let back: SqpSettings = toml::from_str(&toml::to_string(&s).unwrap()).unwrap();
    assert_eq!(back, s);
    assert!(toml::from_str::<SqpSettings>("no_such_field = 1").is_err());
    // the subproblem solver: default Riccati, clarabel selectable from TOML
    assert_eq!(SqpSettings::default().qp_solver, QpSolverKind::Riccati);
    let s: SqpSettings = toml::from_str("qp_solver = \"clarabel\"\n").unwrap();
    assert_eq!(s.qp_solver, QpSolverKind::Clarabel);
    assert!(toml::from_str::<SqpSettings>("qp_solver = \"osqp\"").is_err());
    let e = SqpSettings::builder()
        .qp_warm_push(0.0)
        .build()
        .unwrap_err()
        .to_string();
    assert!(e.contains("qp_warm_push"), "{e}");
    assert!(SqpSettings::builder().qp_warm_push(2.0).build().is_err());
    assert!(
        SqpSettings::builder()
            .qp_warm_push_shift(f64::NAN)
            .build()
            .is_err()
    );
    for gap in [0.0, -1.0, f64::NAN] {
        let e = SqpSettings::builder()
            .warm_max_gap(gap)
            .build()
            .unwrap_err()
            .to_string();
        assert!(e.contains("warm_max_gap"), "{e}");
    }
    assert!(
        SqpSettings::builder()
            .warm_max_gap(f64::INFINITY)
            .build()
            .is_ok()
    );
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let bad = SqpSettings {
        seeds_to_solve: 0,
        ..Default::default()
    };
    assert!(TwoLevelSolver::new(&p, bad).is_err());
    // the inexact-SQP tolerance may not be tighter than the exact one
    assert!(SqpSettings::builder().qp_tol_loose(1e-8).build().is_err());
    assert!(SqpSettings::builder().qp_loose_above(0.5).build().is_err());
    assert!(
        SqpSettings::builder()
            .qp_tol_loose(SqpSettings::default().qp_tol)
            .build()
            .is_ok()
    );
    // the warm termination tolerances: >= 0 (0 = off), finite; TOML may turn them off
    let e = SqpSettings::builder()
        .warm_tol_j1(-0.1)
        .build()
        .unwrap_err()
        .to_string();
    assert!(e.contains("warm_tol_j1"), "{e}");
    let e = SqpSettings::builder()
        .warm_tol_j2(f64::INFINITY)
        .build()
        .unwrap_err()
        .to_string();
    assert!(e.contains("warm_tol_j2"), "{e}");
    // warm OCP1's along-track scale: finite and > 0
    for bad in [0.0, -0.5, f64::NAN, f64::INFINITY] {
        let e = SqpSettings::builder()
            .warm_ocp1_track_scale(bad)
            .build()
            .unwrap_err()
            .to_string();
        assert!(e.contains("warm_ocp1_track_scale"), "{e}");
    }
    let s: SqpSettings = toml::from_str("warm_ocp1_track_scale = 0.7\n").unwrap();
    assert!(s.validate().is_ok());
    let s: SqpSettings = toml::from_str("warm_tol_j1 = 0.0\nwarm_tol_j2 = 0.0\n").unwrap();
    assert!(s.validate().is_ok());
    assert_eq!((s.warm_tol_j1, s.warm_tol_j2), (0.0, 0.0));
}

#[test]
fn two_levels_converge_on_an_analytic_field() {
    let (p, mut s) = solver();
    let map = bump_field(17.0);
    let r = s.solve(&map, p.x0);
    let res = &r.result;
    eprintln!("{res:#?}");
    assert_eq!(res.status, [SolveStatus::Converged; 2]);
    check_trajectory(&p, &r.risk, &p.x0);
    check_trajectory(&p, &r.steering, &p.x0);
    assert!(
        res.j1 <= res.j1_star + res.epsilon * (1.0 + 1e-6),
        "{} > {} + {}",
        res.j1,
        res.j1_star,
        res.epsilon
    );
    assert!(
        res.j2 <= res.j2_risk + 1e-9,
        "J2 steering {} > J2 risk {}",
        res.j2,
        res.j2_risk
    );
    assert!(res.seed.is_some());
    assert_eq!(res.qp_rebuilds, 0);
}

/// Both subproblem solvers drive the SQP to the same two-level solution (clarabel stays
/// available behind `qp_solver`).
#[test]
fn riccati_and_clarabel_subproblems_give_the_same_plan() {
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let map = bump_field(17.0);
    let mut out = Vec::new();
    for kind in [QpSolverKind::Riccati, QpSolverKind::Clarabel] {
        let set = SqpSettings::builder().qp_solver(kind).build().unwrap();
        let mut s = TwoLevelSolver::new(&p, set).unwrap();
        let r = s.solve(&map, p.x0);
        assert_eq!(r.result.status, [SolveStatus::Converged; 2], "{kind:?}");
        check_trajectory(&p, &r.steering, &p.x0);
        assert!(r.result.j1 <= r.result.j1_star + r.result.epsilon * (1.0 + 1e-6));
        // after a shift the warm solve (shifted subproblem multipliers for Riccati)
        s.shift(2.0 * p.h());
        let x1 = r.steering.states[2];
        let w = s.solve_warm(&map, x1);
        assert!(
            w.result.warm && w.result.status.iter().all(|s| s.is_usable()),
            "{kind:?}"
        );
        out.push(r.result);
    }
    let rel = |a: f64, b: f64| (a - b).abs() / a.abs().max(b.abs()).max(1e-12);
    assert!(
        rel(out[0].j1_star, out[1].j1_star) < 1e-3,
        "J1* {} vs {}",
        out[0].j1_star,
        out[1].j1_star
    );
    assert!(
        rel(out[0].j2, out[1].j2) < 1e-2,
        "J2 {} vs {}",
        out[0].j2,
        out[1].j2
    );
}

#[test]
fn warm_start_from_own_solution_and_after_a_shift() {
    let (p, mut s) = solver();
    let map = bump_field(17.0);
    let cold = s.solve(&map, p.x0);
    assert_eq!(cold.result.status, [SolveStatus::Converged; 2]);
    let again = s.solve_warm(&map, p.x0);
    eprintln!(
        "re-solve {:?} {:?}",
        again.result.iterations, again.result.status
    );
    assert!(again.result.warm);
    assert!(
        again.result.iterations[0] <= 2 && again.result.iterations[1] <= 2,
        "{:?}",
        again.result.iterations
    );
    assert_eq!(again.result.status, [SolveStatus::Converged; 2]);

    // shift by one interval, start from where the plan says the car is, move the obstacle
    s.shift(p.h());
    let x1 = again.steering.states[1];
    let moved = bump_field(17.3);
    let warm = s.solve_warm(&moved, x1);
    let mut cold_solver = TwoLevelSolver::new(&p, SqpSettings::default()).unwrap();
    let cold = cold_solver.solve(&moved, x1);
    eprintln!(
        "warm {:?} {:?} cold {:?} {:?}",
        warm.result.iterations,
        warm.result.status,
        cold.result.iterations,
        cold.result.total_iterations
    );
    assert!(warm.result.status.iter().all(|s| s.is_usable()));
    assert!(warm.result.total_iterations < cold.result.total_iterations);
    check_trajectory(&p, &warm.steering, &x1);
}

#[test]
fn bad_input_state_gives_status_not_nan() {
    let (p, mut s) = solver();
    let map = bump_field(17.0);
    let mut x0 = p.x0;
    x0[0] = f64::NAN;
    let r = s.solve(&map, x0);
    assert_eq!(r.result.status[0], SolveStatus::InvalidInput);
    assert!(r.steering.states.iter().flatten().all(|v| v.is_finite()));
    assert!(s.check_initial_state(&x0).is_err());
}

#[test]
fn time_budget_returns_a_plan() {
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let set = SqpSettings::builder()
        .max_duration(Some(1e-4))
        .build()
        .unwrap();
    let mut s = TwoLevelSolver::new(&p, set).unwrap();
    let r = s.solve(&bump_field(17.0), p.x0);
    assert!(
        r.result.status.contains(&SolveStatus::TimeLimit)
            || r.result.status[1] == SolveStatus::NotRun,
        "{:?}",
        r.result.status
    );
    assert!(r.steering.states.iter().flatten().all(|v| v.is_finite()));
}

#[test]
fn inexact_subproblems_reach_the_exact_solution() {
    // loose clarabel tolerances far from the solution (inexact SQP) must not change what
    // the SQP converges to: J1* and J2 agree within the SQP tolerances
    let (p, _) = solver();
    let map = bump_field(17.0);
    let exact_set = SqpSettings::builder()
        .qp_tol_loose(SqpSettings::default().qp_tol)
        .build()
        .unwrap();
    let mut exact = TwoLevelSolver::new(&p, exact_set).unwrap();
    let mut inexact = TwoLevelSolver::new(&p, SqpSettings::default()).unwrap();
    let (e, i) = (exact.solve(&map, p.x0), inexact.solve(&map, p.x0));
    eprintln!(
        "exact J1* {:.6e} J2 {:.6e} it {:?} | inexact J1* {:.6e} J2 {:.6e} it {:?}",
        e.result.j1_star,
        e.result.j2,
        e.result.iterations,
        i.result.j1_star,
        i.result.j2,
        i.result.iterations
    );
    assert_eq!(e.result.status, [SolveStatus::Converged; 2]);
    assert_eq!(i.result.status, [SolveStatus::Converged; 2]);
    check_trajectory(&p, &i.steering, &p.x0);
    let rel = |a: f64, b: f64| (a - b).abs() / a.abs().max(b.abs()).max(1e-3);
    assert!(
        rel(e.result.j1_star, i.result.j1_star) < 1e-2,
        "J1* {} vs {}",
        e.result.j1_star,
        i.result.j1_star
    );
    assert!(
        rel(e.result.j2, i.result.j2) < 1e-2,
        "J2 {} vs {}",
        e.result.j2,
        i.result.j2
    );
    // (the plans themselves may differ by decimetres: J2 is flat along the budget)
    let r = &i.result;
    assert!(r.j1 <= r.j1_star + r.epsilon * (1.0 + 1e-6));
}

/// A warm solve from a state far from the shifted plan (a reset of the car) solves cold,
/// with seeding, unless `warm_max_gap` allows it; near the plan it stays warm.
#[test]
fn a_far_initial_state_gets_a_cold_solve() {
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let map = bump_field(17.0);
    for (gap, far, warm) in [
        (1.0, true, false),
        (f64::INFINITY, true, true),
        (1.0, false, true),
    ] {
        let set = SqpSettings::builder().warm_max_gap(gap).build().unwrap();
        let mut solver = TwoLevelSolver::new(&p, set).unwrap();
        let cold = solver.solve(&map, p.x0);
        assert!(cold.result.status[0].is_usable());
        let k = (0.1 / p.h()).round() as usize;
        let mut x1 = cold.steering.states[k];
        if far {
            // back to the start: about 1.5 m behind the shifted plan's first node
            x1 = p.x0;
        }
        solver.shift(0.1);
        let w = &solver.state(crate::ocp::Stage::Steering).w;
        let d = (w[0] - x1[0]).hypot(w[1] - x1[1]);
        assert_eq!(d > 1.0, far, "gap {d}");
        let r = solver.solve_warm(&map, x1);
        assert_eq!(r.result.warm, warm, "gap setting {gap}, far {far}");
        assert_eq!(r.result.seeds_solved > 0, !warm);
        assert!(r.result.status[0].is_usable(), "{:?}", r.result.status);
        assert_eq!(r.steering.states[0], x1);
    }
}
