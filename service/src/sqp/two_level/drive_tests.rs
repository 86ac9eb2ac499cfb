//! The second level's drive objective and its guarantees on free road (issue #22
//! items 4 and 5): OCP2 is never infeasible, and it drives towards `v_ref`.

use super::*;
use crate::ocp::Objective;
use crate::ocp::test_field::BumpField;
use crate::sqp::SqpSettingsBuilder;
use crate::sqp::tests::case;
use glam::DVec2;

/// Free road: no risk anywhere (J1* = 0 exactly on every path inside the area).
fn free_road() -> BumpField {
    BumpField {
        min: DVec2::new(-25.0, -5.0),
        max: DVec2::new(35.0, 39.0),
        bumps: Vec::new(),
    }
}

/// Free road with a faint uniform risk (`1e-10`, no gradient): J1* about 1e-20, the
/// CommonRoad cut-in scene's, where OCP1's braking seed wins by a hair.
#[derive(Debug, Clone)]
struct Faint;

impl crate::risk_map::RiskField for Faint {
    fn risk(&self, _p: DVec2) -> f64 {
        1e-10
    }
    fn eval(&self, _p: DVec2) -> crate::risk_map::RiskEval {
        crate::risk_map::RiskEval {
            value: 1e-10,
            grad: DVec2::ZERO,
            hess: glam::DMat2::ZERO,
        }
    }
}

/// Free road as the fitted B-spline map gives it where nothing was labelled: risk and
/// slope ~`self.0` (NNLS coefficients that are zero but for rounding), so J1's residuals
/// and Jacobian entries are about as small. Near 1e-155 their squares are subnormal.
#[derive(Debug, Clone)]
struct Vanishing(f64);

impl crate::risk_map::RiskField for Vanishing {
    fn risk(&self, p: DVec2) -> f64 {
        self.eval(p).value
    }
    fn eval(&self, p: DVec2) -> crate::risk_map::RiskEval {
        let s = self.0;
        crate::risk_map::RiskEval {
            value: s * (2.0 + (0.1 * p.x).sin()),
            grad: DVec2::new(0.1 * s * (0.1 * p.x).cos(), 0.0),
            hess: glam::DMat2::from_cols(
                DVec2::new(-0.01 * s * (0.1 * p.x).sin(), 0.0),
                DVec2::ZERO,
            ),
        }
    }
}

/// OCP2 on a vanishing risk field (the CommonRoad cut-in scene's free road, J1* far
/// below any tolerance) converges with either objective and backend: the cone's blocks
/// are compressed without underflow (before the fix: NaN in R, the Riccati
/// factorisation failed at OCP2's first interior-point iteration and OCP2 ended
/// `NumericalFailure`).
#[test]
fn ocp2_on_a_vanishing_risk_field_converges() {
    for objective in [Objective::Paper, Objective::Drive] {
        for kind in [
            super::super::QpSolverKind::Riccati,
            super::super::QpSolverKind::Clarabel,
        ] {
            // the residuals' squares subnormal, or (1e-170) zero
            for scale in [1e-153, 1e-154, 1e-155, 1e-156, 1e-157, 1e-158, 1e-170] {
                let p = free_problem(6.0);
                let set = SqpSettings::builder()
                    .objective(objective)
                    .qp_solver(kind)
                    .build()
                    .unwrap();
                let mut solver = TwoLevelSolver::new(&p, set).unwrap();
                let r = solver.solve(&Vanishing(scale), p.x0).result;
                assert_eq!(
                    r.status,
                    [SolveStatus::Converged; 2],
                    "{objective:?} {kind:?} {scale:e}: J1 {:e} J2 {:e} J1* {:e}",
                    r.j1,
                    r.j2,
                    r.j1_star
                );
                assert!(r.j2.is_finite() && r.j1 <= r.j1_star + r.epsilon);
                assert!(solver.steering.w.iter().all(|v| v.is_finite()));
            }
        }
    }
}

/// Paper case 1's car on free road, `v0` m/s straight along +y.
fn free_problem(v0: f64) -> OcpProblem {
    let mut s = case(1);
    s.ego.v = v0;
    OcpProblem::from_scenario(&s).unwrap()
}

#[test]
fn ocp2_on_free_road_is_never_infeasible() {
    for objective in [Objective::Paper, Objective::Drive] {
        for kind in [
            super::super::QpSolverKind::Riccati,
            super::super::QpSolverKind::Clarabel,
        ] {
            let p = free_problem(6.0);
            let set = SqpSettings::builder()
                .objective(objective)
                .qp_solver(kind)
                .build()
                .unwrap();
            let mut solver = TwoLevelSolver::new(&p, set).unwrap();
            let r = solver.solve(&free_road(), p.x0).result;
            eprintln!(
                "{objective:?} {kind:?}: {:?} J1 {} J2 {} J1* {}",
                r.status, r.j1, r.j2, r.j1_star
            );
            let r = solver.solve(&Faint, p.x0).result;
            eprintln!(
                "faint {objective:?} {kind:?}: {:?} J1 {} J2 {} J1* {} seed {:?}",
                r.status, r.j1, r.j2, r.j1_star, r.seed
            );
            assert!(
                r.status[0].is_usable(),
                "{objective:?} {kind:?}: {:?}",
                r.status
            );
            assert!(
                r.status[1].is_usable(),
                "{objective:?} {kind:?}: OCP2 {:?}",
                r.status
            );
            assert!(r.j2.is_finite() && r.j1 <= r.j1_star + r.epsilon);
        }
    }
}

/// The drive J2 and its terms from `j2_diagonal` against central finite differences
/// (J2 is quadratic, so the differences are exact up to rounding).
#[test]
fn drive_j2_gradient_and_hessian_match_finite_differences() {
    let mut p = free_problem(6.0);
    p.set_objective(crate::ocp::J2Objective::Drive(crate::ocp::DriveWeights {
        delta: 3.0,
        accel: 0.7,
        speed: 1.3,
    }))
    .unwrap();
    p.set_v_ref(Some(9.0)).unwrap();
    let w = p.rollout(&p.x0, [0.8, 0.05]);
    let terms: std::collections::HashMap<usize, (f64, f64)> =
        p.j2_diagonal(&w).map(|(i, h, g)| (i, (h, g))).collect();
    let step = 1e-4;
    for i in 0..p.nw() {
        let at = |d: f64| {
            let mut v = w.clone();
            v[i] += d;
            p.j2(&v)
        };
        let (f0, fp, fm) = (at(0.0), at(step), at(-step));
        let g = (fp - fm) / (2.0 * step);
        let h = (fp - 2.0 * f0 + fm) / (step * step);
        let (he, ge) = terms.get(&i).copied().unwrap_or((0.0, 0.0));
        assert!(
            (g - ge).abs() <= 1e-6 * ge.abs().max(1.0),
            "w[{i}]: grad {g} vs {ge}"
        );
        assert!(
            (h - he).abs() <= 1e-4 * he.abs().max(1.0),
            "w[{i}]: hess {h} vs {he}"
        );
    }
    assert!(terms.keys().all(|&i| i < p.nw()));
}

/// Free straight road, v0 below v_ref: the drive plan accelerates towards v_ref
/// (final speed closer to it than v0) and keeps J1 <= J1* + eps.
#[test]
fn drive_plan_on_free_road_accelerates_towards_v_ref() {
    let mut p = free_problem(4.0);
    p.set_v_ref(Some(10.0)).unwrap();
    for kind in [
        super::super::QpSolverKind::Riccati,
        super::super::QpSolverKind::Clarabel,
    ] {
        let set = SqpSettings::builder().qp_solver(kind).build().unwrap();
        let mut solver = TwoLevelSolver::new(&p, set).unwrap();
        let r = solver.solve(&free_road(), p.x0);
        let v_end = r.steering.states.last().unwrap()[3];
        assert!(
            r.result.status[1].is_usable(),
            "{kind:?}: {:?}",
            r.result.status
        );
        assert!(
            (v_end - 10.0).abs() < (4.0f64 - 10.0).abs() - 2.0,
            "{kind:?}: final speed {v_end}"
        );
        assert!(r.result.j1 <= r.result.j1_star + r.result.epsilon);
        assert!(r.result.j2.is_finite());
    }
}

#[test]
fn objective_names_parse_and_a_bad_one_is_a_clear_error() {
    assert_eq!("drive".parse::<Objective>(), Ok(Objective::Drive));
    assert_eq!("paper".parse::<Objective>(), Ok(Objective::Paper));
    let e = "fast".parse::<Objective>().unwrap_err();
    assert!(
        e.contains("fast") && e.contains("drive") && e.contains("paper"),
        "{e}"
    );
    let s: SqpSettings = toml::from_str("objective = \"paper\"\ndrive_w_v = 2.0\n").unwrap();
    assert_eq!((s.objective, s.drive_w_v), (Objective::Paper, 2.0));
    assert!(SqpSettings::builder().drive_w_a(-1.0).build().is_err());
}

/// Paper case 1 on its fitted map with the drive objective (OCP1 brakes fully, v_ref =
/// the initial 20 m/s): OCP2's iterates reach J1 within `tol_feas` below the budget
/// J1* + eps, where the subproblem's cone (tightened by `tol_feas`) excluded `dw = 0`;
/// its step then only restored J1 at a cost in J2 that the merit (whose excess is
/// measured against the budget itself, 0 there) always rejected, until the raised mu
/// passed `regularization_max` (before the fix: OCP2 `NumericalFailure`, every
/// restart too). Both backends.
#[test]
fn drive_ocp2_on_paper_case_1_converges() {
    let s = riskplan_types::scenario::paper_case(1).expect("paper case");
    let map = crate::sqp::paper_tests::fit_map(&s);
    let p = OcpProblem::from_scenario(&s).expect("problem");
    for kind in [
        super::super::QpSolverKind::Riccati,
        super::super::QpSolverKind::Clarabel,
    ] {
        let set = SqpSettings::builder()
            .objective(Objective::Drive)
            .qp_solver(kind)
            .build()
            .unwrap();
        let mut solver = TwoLevelSolver::new(&p, set).unwrap();
        let r = solver.solve(&map, p.x0).result;
        assert_eq!(
            r.status,
            [SolveStatus::Converged; 2],
            "{kind:?}: J1 {:e} J2 {:e} J1* {:e}",
            r.j1,
            r.j2,
            r.j1_star
        );
        assert!(r.j1 <= r.j1_star + r.epsilon, "{kind:?}: J1 {:e}", r.j1);
        assert!(
            r.j2.is_finite() && r.j2 < r.j2_risk,
            "{kind:?}: J2 {:e}",
            r.j2
        );
    }
}

/// A cold solve of paper case `case` on its fitted map under the drive objective, with
/// the settings the builder function makes from the defaults.
fn drive_paper_case(
    case: u8,
) -> impl Fn(&dyn Fn(SqpSettingsBuilder) -> SqpSettingsBuilder) -> SqpResult {
    let s = riskplan_types::scenario::paper_case(case).expect("paper case");
    let map = crate::sqp::paper_tests::fit_map(&s);
    let p = OcpProblem::from_scenario(&s).expect("problem");
    move |tweak| {
        let set = tweak(SqpSettings::builder().objective(Objective::Drive))
            .build()
            .unwrap();
        TwoLevelSolver::new(&p, set)
            .unwrap()
            .solve(&map, p.x0)
            .result
    }
}

/// The budget's curvature in OCP2's Hessian (`SqpSettings::ocp2_curvature`): on paper
/// case 1 under the drive objective OCP2 converges within 12 iterations (11; 17 with
/// the Gauss-Newton model alone, which converges only linearly there), to a J2 within
/// 0.1 % of the Gauss-Newton run's, meeting the budget; the curvature off gives the
/// old iteration count back (the switch works).
#[test]
fn drive_ocp2_with_the_budgets_curvature_converges_in_fewer_iterations() {
    let solve = drive_paper_case(1);
    let (with, without) = (
        solve(&|b| b.ocp2_curvature(true)),
        solve(&|b| b.ocp2_curvature(false)),
    );
    for r in [&with, &without] {
        assert_eq!(r.status, [SolveStatus::Converged; 2], "{r:?}");
        assert!(r.j1 <= r.j1_star + r.epsilon, "J1 {:e}", r.j1);
    }
    assert!(
        with.iterations[1] <= 12,
        "OCP2 iterations with the curvature {}",
        with.iterations[1]
    );
    assert!(
        without.iterations[1] > with.iterations[1],
        "without {} with {}",
        without.iterations[1],
        with.iterations[1]
    );
    assert!(
        (with.j2 - without.j2).abs() <= 1e-3 * without.j2,
        "J2 {} vs {}",
        with.j2,
        without.j2
    );
}

/// OCP2's cold J2 test (`SqpSettings::tol_j2`): on the three paper cases under the
/// drive objective it ends OCP2 no later than the stationarity test alone (case 2:
/// 7 iterations against 9), at a J2 within 0.1 % of the one converged by
/// stationarity, inside the budget; off, the iterations are the old ones.
#[test]
fn the_cold_j2_test_ends_the_crawl_at_a_j2_within_a_tenth_of_a_percent() {
    let mut fewer = 0;
    for case in 1..=3 {
        let solve = drive_paper_case(case);
        let (with, without) = (solve(&|b| b), solve(&|b| b.tol_j2(0.0)));
        for r in [&with, &without] {
            assert_eq!(r.status, [SolveStatus::Converged; 2], "case {case}: {r:?}");
            assert!(r.j1 <= r.j1_star + r.epsilon, "case {case}: J1 {:e}", r.j1);
        }
        assert!(
            with.iterations[1] <= without.iterations[1],
            "case {case}: OCP2 {} with the test, {} without",
            with.iterations[1],
            without.iterations[1]
        );
        fewer += usize::from(with.iterations[1] < without.iterations[1]);
        assert!(
            (with.j2 - without.j2).abs() <= 1e-3 * without.j2,
            "case {case}: J2 {} vs {}",
            with.j2,
            without.j2
        );
    }
    assert!(fewer > 0, "the test ended no OCP2 earlier");
}
