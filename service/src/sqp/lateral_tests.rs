//! The drive objective's lateral term in the two-level solve (issue #22 item 4): a plan
//! moves toward a reference line offset from it, and OCP2 keeps `J1 <= J1* + eps`.

use glam::DVec2;

use super::{QpSolverKind, SolveStatus, SqpSettings, TwoLevelSolver};
use crate::ocp::test_field::BumpField;
use crate::ocp::{DEFAULT_OFFSET_CAP, OcpProblem, ReferenceLine, Stage};
use crate::risk_map::RiskField;

/// Free road over paper case 1's area.
fn free_road() -> BumpField {
    BumpField {
        min: DVec2::new(-25.0, -5.0),
        max: DVec2::new(35.0, 39.0),
        bumps: Vec::new(),
    }
}

/// Paper case 1's car at `v0` m/s, heading -x from (27, 17).
fn problem(v0: f64) -> OcpProblem {
    let mut s = super::tests::case(1);
    s.ego.v = v0;
    OcpProblem::from_scenario(&s).unwrap()
}

/// The node positions of `w` moved `by` metres to their left (the heading's normal).
fn shifted_path(p: &OcpProblem, w: &[f64], by: f64) -> Vec<[f64; 2]> {
    (0..=p.intervals())
        .map(|k| {
            let x = OcpProblem::state(w, k);
            let n = DVec2::new(-x[2].sin(), x[2].cos());
            [x[0] + by * n.x, x[1] + by * n.y]
        })
        .collect()
}

/// Mean |offset| of the nodes k = 1..N from `line` (m).
fn mean_offset(p: &OcpProblem, w: &[f64], line: &ReferenceLine) -> f64 {
    let n = p.intervals();
    (1..=n)
        .map(|k| {
            let x = OcpProblem::state(w, k);
            line.signed_distance(DVec2::new(x[0], x[1])).0.abs()
        })
        .sum::<f64>()
        / n as f64
}

/// Solves `p` (with `kind`) on `map`; returns the OCP2 iterate and the result.
fn solve(p: &OcpProblem, map: &impl RiskField, kind: QpSolverKind) -> (Vec<f64>, super::SqpResult) {
    let set = SqpSettings::builder()
        .qp_solver(kind)
        .drive_w_lat(p.lateral_weight())
        .build()
        .unwrap();
    let mut solver = TwoLevelSolver::new(p, set).unwrap();
    let r = solver.solve(map, p.x0).result;
    (solver.state(Stage::Steering).w.clone(), r)
}

/// The plan without a line, then with a line 1 m to its left: both levels converge,
/// OCP2 keeps the risk budget, the plan moves toward the line, and its J2 (with the
/// line) is at most that of the plan without the line, which is feasible for it (the
/// same OCP1, the same budget): OCP2 did not stop at a worse point. On free road and
/// on paper case 1's fitted map (where OCP1 brakes and the budget binds), both
/// backends.
#[test]
fn a_plan_moves_toward_a_line_offset_by_one_metre() {
    let s = riskplan_types::scenario::paper_case(1).expect("paper case");
    let fitted = super::paper_tests::fit_map(&s);
    for kind in [QpSolverKind::Riccati, QpSolverKind::Clarabel] {
        moves_toward_the_line("free road", &problem(8.0), &free_road(), kind);
        let case1 = OcpProblem::from_scenario(&s).unwrap();
        moves_toward_the_line("paper case 1", &case1, &fitted, kind);
    }
}

/// [`a_plan_moves_toward_a_line_offset_by_one_metre`] on one scene.
fn moves_toward_the_line(name: &str, base: &OcpProblem, map: &impl RiskField, kind: QpSolverKind) {
    let (w0, r0) = solve(base, map, kind);
    assert_eq!(r0.status, [SolveStatus::Converged; 2], "{name} {kind:?}");
    let line = ReferenceLine::new(&shifted_path(base, &w0, 1.0), DEFAULT_OFFSET_CAP).unwrap();
    let mut p = base.clone();
    p.set_reference_line(Some(line.clone()));
    let (w, r) = solve(&p, map, kind);
    let ctx = format!(
        "{name} {kind:?}: J1 {:e} J1* {:e} eps {:e}, J2 {} (without the line {})",
        r.j1, r.j1_star, r.epsilon, r.j2, r0.j2
    );
    assert_eq!(r.status, [SolveStatus::Converged; 2], "{ctx}");
    assert!(r.j1 <= r.j1_star + r.epsilon, "{ctx}");
    assert!(
        r.violation[1] <= 1e-6,
        "{ctx}: violation {}",
        r.violation[1]
    );
    // the no-line plan is feasible here: the solution is at least as good
    let j2_of_w0 = p.j2(&w0);
    assert!(
        r.j2 <= j2_of_w0 * (1.0 + 1e-6),
        "{ctx}: J2 of w0 {j2_of_w0}"
    );
    assert!((r.j2 - p.j2(&w)).abs() <= 1e-9 * r.j2, "{ctx}");
    let (before, after) = (mean_offset(&p, &w0, &line), mean_offset(&p, &w, &line));
    eprintln!("{ctx}: mean offset {before:.3} -> {after:.3} m");
    assert!(before > 0.8, "{ctx}: {before}");
    assert!(
        after < before - 0.1,
        "{ctx}: mean offset {before} -> {after}"
    );
}

/// The measurement behind `DEFAULT_LATERAL_WEIGHT` (run with `--ignored --nocapture`):
/// for each `w_lat`, the plan with a line 1 m to the left of the no-line plan on free
/// road (8 m/s, as the test above) and on paper case 1's fitted map (20 m/s, the budget
/// binding): mean and final offset, largest steering command and J2 parts, OCP2
/// iterations.
#[test]
#[ignore = "a measurement: prints the table behind the default w_lat"]
fn measure_lateral_weight() {
    let s = riskplan_types::scenario::paper_case(1).expect("paper case");
    let fitted = super::paper_tests::fit_map(&s);
    eprintln!(
        "scene | w_lat | mean |d| m | final |d| m | max |delta_s| rad | J2 | J1/(J1*+eps) | OCP2 it"
    );
    sweep("free road 8 m/s", &problem(8.0), &free_road());
    sweep(
        "paper case 1",
        &OcpProblem::from_scenario(&s).unwrap(),
        &fitted,
    );
}

/// One scene of [`measure_lateral_weight`].
fn sweep(name: &str, base: &OcpProblem, map: &impl RiskField) {
    let (w0, _) = solve(base, map, QpSolverKind::Riccati);
    let line = ReferenceLine::new(&shifted_path(base, &w0, 1.0), DEFAULT_OFFSET_CAP).unwrap();
    for w_lat in [0.0, 0.1, 0.3, 1.0, 3.0, 10.0] {
        let mut p = base.clone();
        p.set_reference_line(Some(line.clone()));
        p.set_lateral_weight(w_lat).unwrap();
        let (w, r) = solve(&p, map, QpSolverKind::Riccati);
        let n = p.intervals();
        let xn = OcpProblem::state(&w, n);
        let fin = line.signed_distance(DVec2::new(xn[0], xn[1])).0.abs();
        let ds = (0..n)
            .map(|k| OcpProblem::control(&w, k)[1].abs())
            .fold(0.0, f64::max);
        eprintln!(
            "{name} | {w_lat} | {:.3} | {fin:.3} | {ds:.4} | {:.4} | {:.4} | {} {:?}",
            mean_offset(&p, &w, &line),
            r.j2,
            r.j1 / (r.j1_star + r.epsilon),
            r.iterations[1],
            r.status
        );
    }
}

/// `SqpSettings::drive_w_lat` is the weight the two-level solver's problem carries,
/// whatever the problem came with, on `new` and on `set_settings`.
#[test]
fn the_solver_takes_the_lateral_weight_from_its_settings() {
    let mut p = OcpProblem::from_scenario(&crate::sqp::tests::case(1)).unwrap();
    p.set_lateral_weight(0.7).unwrap();
    let set = SqpSettings::builder().drive_w_lat(0.0).build().unwrap();
    let mut solver = TwoLevelSolver::new(&p, set.clone()).unwrap();
    assert_eq!(solver.problem().lateral_weight(), 0.0);
    let mut set = set;
    set.drive_w_lat = 0.5;
    solver.set_settings(set).unwrap();
    assert_eq!(solver.problem().lateral_weight(), 0.5);
}
