//! The second level's drive objective and its guarantees on free road (issue #22
//! items 4 and 5): OCP2 is never infeasible, and it drives towards `v_ref`.

use super::*;
use crate::ocp::Objective;
use crate::ocp::test_field::BumpField;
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
            ..Default::default()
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
