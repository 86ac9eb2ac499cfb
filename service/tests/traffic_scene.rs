//! The traffic scene of the solve benchmarks (`benches/common/traffic.rs`) is what it
//! claims: 10 road users found as 10 moving objects, none near the ego's start or its
//! first 1.5 s whether it keeps its speed or brakes hard, and some in the ego's path
//! later in the horizon (a follower if it brakes hard, cross traffic where the static
//! plan stops), so the moving risk shapes the plan.

#[path = "../benches/common/traffic.rs"]
mod traffic;

use glam::DVec2;
use riskplan_service::model::State;
use riskplan_service::ocp::OcpProblem;
use riskplan_service::risk_map::{MovingRisk, SceneRisk};
use riskplan_service::sqp::{SqpSettings, TwoLevelSolver};

/// Largest moving risk over the ego's body points at each node of `states`.
fn moving_risk_along(p: &OcpProblem, mv: &MovingRisk, states: &[State]) -> Vec<f64> {
    let offsets = p.body_offsets();
    let h = p.h();
    states
        .iter()
        .enumerate()
        .map(|(k, x)| {
            let e = DVec2::from_angle(x[2]);
            offsets
                .iter()
                .map(|&d| mv.risk(DVec2::new(x[0], x[1]) + e * d, k as f64 * h))
                .fold(0.0, f64::max)
        })
        .collect()
}

fn nodes(w: &[f64], n: usize) -> Vec<State> {
    (0..=n).map(|k| OcpProblem::state(w, k)).collect()
}

#[test]
fn traffic_scene_has_ten_objects_and_none_near_the_ego_early() {
    let t = traffic::traffic();
    let objects = t.moving.objects();
    assert_eq!(objects.len(), traffic::ROAD_USERS.len());
    let mut speeds: Vec<f64> = objects.iter().map(|o| o.velocity.length()).collect();
    let mut want: Vec<f64> = traffic::ROAD_USERS.iter().map(|u| u.4).collect();
    speeds.sort_by(f64::total_cmp);
    want.sort_by(f64::total_cmp);
    for (s, w) in speeds.iter().zip(&want) {
        assert!((s - w).abs() < 1e-9, "speeds {speeds:?} vs {want:?}");
    }
    let p = OcpProblem::from_scenario(&t.scenario).expect("problem");
    let n = p.intervals();
    let early = (1.5 / p.h()).round() as usize;
    for (what, u) in [
        ("constant speed", [0.0, 0.0]),
        ("hard braking", [-10.0, 0.0]),
    ] {
        let along = moving_risk_along(&p, &t.moving, &nodes(&p.rollout(&p.x0, u), n));
        assert!(
            along[..=early].iter().all(|&r| r == 0.0),
            "{what}: moving risk in the first 1.5 s: {along:?}"
        );
        if what == "constant speed" {
            assert!(along.iter().all(|&r| r == 0.0), "{what}: {along:?}");
        } else {
            // the follower reaches an ego that brakes hard
            assert!(along[early..].iter().any(|&r| r > 0.0), "{what}: {along:?}");
        }
    }
}

#[test]
fn traffic_scene_crosses_the_static_plan_later_in_the_horizon() {
    let t = traffic::traffic();
    let ps = OcpProblem::from_scenario(&t.static_scenario).expect("problem");
    // the constant-control seeds only: their OCP1 plan on paper case 3 stops in the
    // crossing (the default seeds find a path past it, see `SqpSettings::seed_switch`)
    let set = SqpSettings::builder()
        .seed_switch(vec![0.0])
        .build()
        .expect("settings");
    let mut solver = TwoLevelSolver::new(&ps, set).expect("solver");
    let r = solver.solve(&SceneRisk::new(&t.static_map, None, 0.0), ps.x0);
    let early = (1.5 / ps.h()).round() as usize;
    // that plan stops in the crossing: cross traffic reaches it late
    let along = moving_risk_along(&ps, &t.moving, &r.risk.states);
    assert!(along[..=early].iter().all(|&r| r == 0.0), "{along:?}");
    assert!(along[early..].iter().any(|&r| r > 0.0), "{along:?}");
    // so with the moving objects the least risk is higher than the static plan's
    let pm = OcpProblem::from_scenario(&t.scenario).expect("problem");
    let mut w = vec![0.0; pm.nw()];
    for (k, u) in r.risk.controls.iter().enumerate() {
        w[OcpProblem::ui(k)..OcpProblem::ui(k) + 2].copy_from_slice(u);
    }
    let on_static = pm.simulate_evaluate(&pm.x0, &mut w, &SceneRisk::new(&t.map, None, 0.0));
    let on_moving = pm.simulate_evaluate(
        &pm.x0,
        &mut w,
        &SceneRisk::new(&t.map, Some(&t.moving), 0.0),
    );
    assert!(
        on_moving.j1 > 10.0 * on_static.j1 + 1.0,
        "J1 of the static plan: {} static, {} with the moving objects",
        on_static.j1,
        on_moving.j1
    );
}

#[test]
fn traffic_scene_ocp2_keeps_its_curvature_and_converges_in_few_iterations() {
    // with the moving objects OCP2's budget curvature survives a halved step; turning it
    // off at the first shortened step left OCP2 at 44 Gauss-Newton iterations here
    let t = traffic::traffic();
    let pm = OcpProblem::from_scenario(&t.scenario).expect("problem");
    let mut solver = TwoLevelSolver::new(&pm, SqpSettings::default()).expect("solver");
    let r = solver
        .solve(&SceneRisk::new(&t.map, Some(&t.moving), 0.0), pm.x0)
        .result;
    assert!(r.status.iter().all(|s| s.is_converged()), "{:?}", r.status);
    assert!(r.iterations[1] <= 15, "OCP2 iterations {:?}", r.iterations);
    assert!(
        r.j1 <= r.j1_star + r.epsilon + 1e-6,
        "{} > {} + {}",
        r.j1,
        r.j1_star,
        r.epsilon
    );
}
