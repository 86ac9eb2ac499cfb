//! J1 with moving objects (issue #22): the second residual, its Jacobian, the static
//! scene unchanged, and exposure while standing.

use glam::DVec2;

use super::test_field::{Bump, BumpField};
use super::tests::case;
use super::*;
use crate::risk_map::{MovingRisk, MovingRiskSettings, SceneRisk};
use crate::sqp::{SqpSettings, TwoLevelSolver};

/// A `length x width` box of points at `centre`, axis-aligned, moving at `velocity`.
fn object(centre: DVec2, length: f64, width: f64, risk: f64, velocity: DVec2) -> MovingRisk {
    let mut pts = Vec::new();
    let (nx, ny) = ((length / 0.25) as usize, (width / 0.25) as usize);
    for i in 0..=nx {
        for j in 0..=ny {
            let d = DVec2::new(
                i as f64 * 0.25 - 0.5 * length,
                j as f64 * 0.25 - 0.5 * width,
            );
            pts.push((centre + d, risk, velocity));
        }
    }
    MovingRisk::from_points(pts.into_iter(), &MovingRiskSettings::default())
}

fn bumps() -> BumpField {
    BumpField {
        min: DVec2::new(-25.0, -5.0),
        max: DVec2::new(35.0, 39.0),
        bumps: vec![Bump {
            center: DVec2::new(20.0, 17.5),
            radius: 3.0,
            height: 20.0,
        }],
    }
}

/// Paper case 1 (the ego at (27, 17) heading -x at 20 m/s) on 10 intervals, a rollout
/// perturbed so that the defects are non-zero.
fn problem_and_w() -> (OcpProblem, Vec<f64>) {
    let mut p = OcpProblem::from_scenario(&case(1)).unwrap();
    p.set_intervals(10).unwrap();
    let mut w = p.rollout(&p.x0, [-3.0, 0.1]);
    for (i, v) in w.iter_mut().enumerate() {
        *v += 1e-2 * ((i as f64) * 0.7).sin();
    }
    (p, w)
}

#[test]
fn moving_residuals_match_finite_differences() {
    let (p, w) = problem_and_w();
    let map = bumps();
    // a car crossing the ego's path from below, at the time the ego passes
    let car = object(DVec2::new(12.0, 8.0), 4.5, 2.0, 20.0, DVec2::new(0.0, 6.0));
    let scene = SceneRisk::new(&map, Some(&car), 0.2);
    let mut lin = Linearization::default();
    p.linearize(&w, &scene, &mut lin);
    let nb = p.body_points();
    assert_eq!(lin.residuals_per_sample(), 2 * nb);
    assert_eq!(lin.r.len(), 2 * p.n_residuals());
    assert_eq!(p.n_residuals_on(&scene), 2 * p.n_residuals());
    let moving_rows = lin.r.len() / (2 * nb);
    let moving: f64 = (0..moving_rows)
        .flat_map(|i| (0..nb).map(move |b| (2 * i + 1) * nb + b))
        .map(|ri| lin.r[ri] * lin.r[ri])
        .sum();
    assert!(
        moving > 1.0,
        "the car must be met: moving part of J1 {moving}"
    );
    let ev = p.evaluate(&w, &scene);
    assert!(
        (ev.j1 - lin.j1).abs() < 1e-9 * lin.j1,
        "{} vs {}",
        ev.j1,
        lin.j1
    );
    let s = p.substeps();
    let q = 2 * nb;
    let e = 1e-6;
    for k in 0..=p.intervals() {
        let width = if k < p.intervals() { NXU } else { NX };
        let rows = if k < p.intervals() {
            k * s * q..(k + 1) * s * q
        } else {
            k * s * q..k * s * q + q
        };
        for c in 0..width {
            let i = OcpProblem::xi(k) + c;
            let (mut wp, mut wm) = (w.clone(), w.clone());
            wp[i] += e;
            wm[i] -= e;
            let (mut lp, mut lm) = (Linearization::default(), Linearization::default());
            p.linearize(&wp, &scene, &mut lp);
            p.linearize(&wm, &scene, &mut lm);
            for ri in rows.clone() {
                let fd = (lp.r[ri] - lm.r[ri]) / (2.0 * e);
                let an = lin.jr[ri][c];
                assert!(
                    (fd - an).abs() < 1e-5 * (1.0 + an.abs()),
                    "residual {ri} col {c}: {fd} vs {an}"
                );
            }
        }
    }
}

#[test]
fn a_scene_without_moving_objects_gives_todays_j1_bit_for_bit() {
    let (p, w) = problem_and_w();
    let map = bumps();
    let none = MovingRisk::empty(&MovingRiskSettings::default());
    // velocities below the moving speed: no object either
    let slow = object(DVec2::new(12.0, 8.0), 4.5, 2.0, 20.0, DVec2::new(0.0, 0.2));
    assert!(slow.is_empty());
    let mut today = Linearization::default();
    p.linearize(&w, &map, &mut today);
    for scene in [
        SceneRisk::new(&map, None, 0.0),
        SceneRisk::new(&map, Some(&none), 0.3),
        SceneRisk::new(&map, Some(&slow), 0.3),
    ] {
        let mut lin = Linearization::default();
        p.linearize(&w, &scene, &mut lin);
        assert_eq!(lin.r, today.r);
        assert_eq!(lin.jr, today.jr);
        assert_eq!(lin.j1.to_bits(), today.j1.to_bits());
        assert_eq!(lin.residuals_per_sample(), p.body_points());
        assert_eq!(p.evaluate(&w, &scene), p.evaluate(&w, &map));
        let (mut wa, mut wb) = (w.clone(), w.clone());
        assert_eq!(
            p.simulate_evaluate(&p.x0, &mut wa, &scene),
            p.simulate_evaluate(&p.x0, &mut wb, &map)
        );
    }
}

/// A straight road along +x (free: static risk 0), the ego at the origin at 5 m/s and a
/// car 15 m behind it at 8 m/s in the same lane. Constant speed keeps clear of it over
/// the 2.5 s horizon; braking to a stop is caught up with after 1.6 s.
fn follower_scene() -> (OcpProblem, BumpField, MovingRisk) {
    let mut s = case(1);
    s.area = riskplan_types::scenario::Area {
        x_min: -40.0,
        x_max: 60.0,
        y_min: -12.0,
        y_max: 12.0,
    };
    s.ego.x = 0.0;
    s.ego.y = 0.0;
    s.ego.phi = 0.0;
    s.ego.v = 5.0;
    s.ego.delta = 0.0;
    s.objects.clear();
    let mut p = OcpProblem::from_scenario(&s).unwrap();
    p.set_intervals(25).unwrap();
    let road = BumpField {
        min: DVec2::new(-40.0, -12.0),
        max: DVec2::new(60.0, 12.0),
        bumps: Vec::new(),
    };
    let follower = object(DVec2::new(-15.0, 0.0), 4.5, 2.0, 20.0, DVec2::new(8.0, 0.0));
    (p, road, follower)
}

#[test]
fn a_standing_ego_in_the_path_of_a_follower_pays() {
    let (p, road, follower) = follower_scene();
    let scene = SceneRisk::new(&road, Some(&follower), 0.0);
    let brake = p.rollout(&p.x0, [p.vehicle.accel_min, 0.0]);
    let stands = OcpProblem::state(&brake, p.intervals())[3];
    assert!(stands < 1e-9, "the rollout stops ({stands})");
    let j1 = p.evaluate(&brake, &scene).j1;
    assert!(j1 > 1.0, "standing in the follower's path: J1 = {j1}");
    // the paper's weighting alone would not see it: the static map is free and the
    // moving part weighted by v alone vanishes at v = 0
    assert_eq!(p.evaluate(&brake, &road).j1, 0.0);
    let keep = p.rollout(&p.x0, [0.0, 0.0]);
    let j1_keep = p.evaluate(&keep, &scene).j1;
    assert!(
        j1_keep < 1e-3 * j1,
        "keeping speed stays clear: {j1_keep} vs {j1}"
    );
}

#[test]
fn ocp1_does_not_stand_in_front_of_a_follower_when_the_road_ahead_is_free() {
    let (p, road, follower) = follower_scene();
    let scene = SceneRisk::new(&road, Some(&follower), 0.0);
    let mut solver = TwoLevelSolver::new(&p, SqpSettings::default()).unwrap();
    let r = solver.solve(&scene, p.x0);
    let brake = p.rollout(&p.x0, [p.vehicle.accel_min, 0.0]);
    let j1_brake = p.evaluate(&brake, &scene).j1;
    for t in [&r.risk, &r.steering] {
        let last = t.states.last().unwrap();
        assert!(last[3] > 2.0, "{:?} ends at {} m/s", t.stage, last[3]);
        assert!(
            t.j1 < 1e-3 * j1_brake,
            "{:?}: J1 {} vs braking {j1_brake}",
            t.stage,
            t.j1
        );
        // and it is never inside the follower's predicted (uninflated) box
        for (k, x) in t.states.iter().enumerate() {
            let tk = t.t[k];
            let front = -15.0 + 2.25 + 8.0 * tk;
            assert!(
                x[0] > front || x[1].abs() > 2.0,
                "{:?} node {k}: {x:?}",
                t.stage
            );
        }
    }
    // with the follower gone from the scene the same solve is free to stop: J1 = 0
    // everywhere, so only the moving part kept the plan going
    assert_eq!(p.evaluate(&brake, &road).j1, 0.0);
}
