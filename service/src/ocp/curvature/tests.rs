//! The budget's curvature against finite differences.

use glam::DVec2;

use super::super::test_field::{Bump, BumpField};
use super::super::tests::case;
use super::*;
use crate::risk_map::{MovingRisk, MovingRiskSettings, SceneRisk};

/// A car of points at `centre`, axis-aligned, moving at `velocity`.
fn car(centre: DVec2, velocity: DVec2) -> MovingRisk {
    let mut pts = Vec::new();
    for i in 0..=18 {
        for j in 0..=8 {
            let d = DVec2::new(i as f64 * 0.25 - 2.25, j as f64 * 0.25 - 1.0);
            pts.push((centre + d, 20.0, velocity));
        }
    }
    MovingRisk::from_points(pts.into_iter(), &MovingRiskSettings::default())
}

/// The residuals of one sample at the state `s = (x, y, phi, v)` (`delta` 0).
fn residuals(p: &OcpProblem, scene: &impl RiskField, s: [f64; 4], t: f64, wt: f64) -> Vec<f64> {
    let offsets = p.body_offsets();
    let c = (wt / offsets.len() as f64).sqrt();
    let mv = scene.moving().expect("moving objects");
    let mut out = Vec::new();
    for &d in &offsets {
        let q = DVec2::new(s[0] + d * s[2].cos(), s[1] + d * s[2].sin());
        out.push(c * s[3] * scene.risk(q));
        out.push(c * (s[3] + mv.risk.exposure_speed()) * mv.risk_at(q, t));
    }
    out
}

/// `sample_curvature` = the Hessian of `sum r^2` in `(x, y, phi, v)` minus its
/// Gauss-Newton part `2 sum grad r grad r'`, both by central differences (to 1e-4
/// of the largest entry: the moving field is steep), at states
/// where the body is on the slopes of a static bump and of a moving car.
#[test]
fn sample_curvature_is_the_hessian_minus_its_gauss_newton_part() {
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let bump = Bump {
        center: DVec2::new(20.0, 17.5),
        radius: 3.0,
        height: 20.0,
    };
    for (bumps, centre) in [
        (vec![bump], DVec2::new(-20.0, 30.0)),
        (vec![], DVec2::new(14.0, 10.0)),
        (vec![bump], DVec2::new(14.0, 10.0)),
    ] {
        let map = BumpField {
            min: DVec2::new(-25.0, -5.0),
            max: DVec2::new(35.0, 39.0),
            bumps,
        };
        let mv = car(centre, DVec2::new(0.0, 6.0));
        check_sample_curvature(&p, &SceneRisk::new(&map, Some(&mv), 0.0));
    }
}

fn check_sample_curvature(p: &OcpProblem, scene: &impl RiskField) {
    let (t, wt) = (0.6, 0.01);
    let h = 1e-4;
    let mut seen = false;
    for s in [
        [17.5, 16.0, 2.8, 12.0],
        [15.0, 15.5, 3.3, 8.0],
        [19.0, 19.0, 3.0, 15.0],
    ] {
        let x: State = [s[0], s[1], s[2], s[3], 0.0];
        let got = p.sample_curvature(scene, &x, s[2].sin_cos(), t, wt, &p.body_offsets());
        let at = |ds: &[(usize, f64)]| {
            let mut q = s;
            for &(i, d) in ds {
                q[i] += d;
            }
            residuals(p, scene, q, t, wt)
        };
        let f = |r: Vec<f64>| r.iter().map(|v| v * v).sum::<f64>();
        let r0 = at(&[]);
        let grads: Vec<[f64; 4]> = (0..r0.len())
            .map(|m| std::array::from_fn(|i| (at(&[(i, h)])[m] - at(&[(i, -h)])[m]) / (2.0 * h)))
            .collect();
        let mut scale: f64 = 0.0;
        let mut want = [[0.0; 4]; 4];
        for i in 0..4 {
            for j in 0..4 {
                let hess = (f(at(&[(i, h), (j, h)]))
                    - f(at(&[(i, h), (j, -h)]))
                    - f(at(&[(i, -h), (j, h)]))
                    + f(at(&[(i, -h), (j, -h)])))
                    / (4.0 * h * h);
                let gn: f64 = grads.iter().map(|g| 2.0 * g[i] * g[j]).sum();
                want[i][j] = hess - gn;
                scale = scale.max(hess.abs()).max(gn.abs());
            }
        }
        let big = want.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
        seen |= big > 1e-3 * scale;
        for i in 0..4 {
            for j in 0..4 {
                assert!(
                    (got[i][j] - want[i][j]).abs() <= 1e-4 * scale + 1e-9,
                    "({i}, {j}) at {s:?}: {} vs {} (scale {scale:e})",
                    got[i][j],
                    want[i][j]
                );
            }
        }
    }
    assert!(seen, "no second-order term at any state");
}

/// On a map without risk the curvature is 0, and everything stays finite.
#[test]
fn risk_curvature_of_a_riskless_map_is_zero() {
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let map = BumpField {
        min: DVec2::new(-25.0, -5.0),
        max: DVec2::new(35.0, 39.0),
        bumps: vec![],
    };
    let w = p.rollout(&p.x0, [-2.0, 0.05]);
    let mut out = Vec::new();
    p.risk_curvature(&w, &map, &mut out);
    assert_eq!(out.len(), p.intervals() + 1);
    assert!(out.iter().flatten().flatten().all(|&v| v == 0.0));
}

/// The moving part of `sample_curvature` (culled per sample) equals the sum over all
/// objects bit for bit, at body points on, inside and outside the objects' supports.
#[test]
fn culled_moving_curvature_equals_the_full_sum_bit_for_bit() {
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let offsets = p.body_offsets();
    let (risk, samples) = super::super::moving_tests::edge_traffic(&p, 4000);
    // free road: the static residuals are 0 and add nothing
    let road = BumpField {
        min: DVec2::new(-60.0, -60.0),
        max: DVec2::new(60.0, 60.0),
        bumps: vec![],
    };
    let scene = SceneRisk::new(&road, Some(&risk), 0.3);
    let mv = scene.moving().expect("moving objects");
    let bits = |h: &[[f64; NS]; NS]| h.map(|row| row.map(f64::to_bits));
    let mut nonzero = 0;
    for (i, (x, t)) in samples.into_iter().enumerate() {
        let sc = x[2].sin_cos();
        let wt = 0.001 + 0.01 * (i % 7) as f64;
        let got = p.sample_curvature(&scene, &x, sc, t, wt, &offsets);
        let c = (wt / offsets.len() as f64).sqrt();
        let mut want = [[0.0; NS]; NS];
        for &d in &offsets {
            let q = DVec2::new(x[0] + d * sc.1, x[1] + d * sc.0);
            let e = sanitize(mv.value_gradient_hessian(q, t));
            add_residual_hessian(&mut want, &e, c, x[3] + risk.exposure_speed(), d, sc);
        }
        assert_eq!(bits(&got), bits(&want), "{x:?} {t}");
        nonzero += usize::from(want.iter().flatten().any(|&v| v != 0.0));
    }
    assert!(nonzero > 1000, "{nonzero} samples with curvature");
    // non-finite speeds (the residual's weight): the same NaNs, culled or not
    for v in [f64::NAN, f64::INFINITY, -f64::INFINITY] {
        for x in [[50.0, 50.0, 0.3, v, 0.0], [-13.0, -4.0, 0.3, v, 0.0]] {
            let sc = x[2].sin_cos();
            let got = p.sample_curvature(&scene, &x, sc, 0.5, 0.01, &offsets);
            let c = (0.01 / offsets.len() as f64).sqrt();
            let mut want = [[0.0; NS]; NS];
            for &d in &offsets {
                let q = DVec2::new(x[0] + d * sc.1, x[1] + d * sc.0);
                add_residual_hessian(&mut want, &sanitize(road.eval(q)), c, v, d, sc);
                let e = sanitize(mv.value_gradient_hessian(q, 0.5));
                add_residual_hessian(&mut want, &e, c, v + risk.exposure_speed(), d, sc);
            }
            assert_eq!(bits(&got), bits(&want), "{x:?}");
        }
    }
}
