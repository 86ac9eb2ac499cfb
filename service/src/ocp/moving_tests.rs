//! J1 with moving objects (issue #22): the second residual, its Jacobian, the static
//! scene unchanged, and exposure while standing.

use glam::DVec2;

use super::test_field::{Bump, BumpField};
use super::tests::case;
use super::*;
use crate::risk_map::{MovingRisk, MovingRiskSettings, MovingView, SceneRisk};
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

/// A deterministic uniform number in [0, 1) (a 64-bit LCG's high bits).
fn uniform(state: &mut u64) -> f64 {
    *state = state
        .wrapping_mul(6_364_136_223_846_793_005)
        .wrapping_add(1_442_695_040_888_963_407);
    (*state >> 11) as f64 / (1u64 << 53) as f64
}

/// Eight objects (cars, a cyclist, pedestrians; their own velocities) around the
/// origin, and `n` sample states `(x, t)` of OCP times `t` in [-0.3, 2.7] seen from
/// `time_offset` 0.3: the rear axle (body offset 0, so exactly there) or another body
/// point on an object's support edge (`|dx| = A + W` or `|dy| = B + W` at the sample's
/// prediction time), its box edge, its corners, inside, or 3 to 13 m off, with
/// random headings, speeds (some negative) and steering.
pub(crate) fn edge_traffic(p: &OcpProblem, n: usize) -> (MovingRisk, Vec<(State, f64)>) {
    let mut rng = 11u64;
    let mut pts = Vec::new();
    for i in 0..8 {
        let centre = DVec2::new((i % 4) as f64 * 9.0 - 13.0, (i / 4) as f64 * 8.0 - 4.0);
        let v = DVec2::from_angle(uniform(&mut rng) * 6.3) * (0.8 + 12.0 * uniform(&mut rng));
        let (l, w) = [(4.5, 2.0), (1.75, 0.5), (0.5, 0.5)][i % 3];
        let (nx, ny) = ((l / 0.25) as usize, (w / 0.25) as usize);
        for a in 0..=nx {
            for b in 0..=ny {
                let d = DVec2::new(a as f64 * 0.25 - 0.5 * l, b as f64 * 0.25 - 0.5 * w);
                pts.push((centre + d, 10.0 + 3.0 * i as f64, v));
            }
        }
    }
    let set = MovingRiskSettings::default();
    let mv = MovingRisk::from_points(pts.into_iter(), &set);
    assert_eq!(mv.objects().len(), 8);
    let offsets = p.body_offsets();
    let wd = set.transition_width;
    let samples = (0..n)
        .map(|i| {
            let t = -0.3 + 3.0 * uniform(&mut rng);
            let o = mv.objects()[i % 8];
            let tau = 0.3 + t;
            let m = mv.inflation(tau);
            let (a, b) = (o.half_length + m, o.half_width + m);
            let pick = |r: &mut u64, ext: f64| {
                let u = uniform(r);
                let s = if uniform(r) < 0.5 { -1.0 } else { 1.0 };
                s * match (u * 7.0) as usize {
                    0 | 1 => ext + wd,
                    2 => ext,
                    3 => (ext + wd) * (1.0 + 1e-15),
                    4 => (ext + wd) * uniform(r),
                    5 => ext + wd + 3.0 + 10.0 * uniform(r),
                    _ => 0.0,
                }
            };
            let (dx, dy) = (pick(&mut rng, a), pick(&mut rng, b));
            let at = o.centre + o.velocity * tau + o.direction * dx + o.direction.perp() * dy;
            let phi = uniform(&mut rng) * 6.3 - 3.15;
            let d = if i % 2 == 0 {
                0.0
            } else {
                offsets[i % offsets.len()]
            };
            let x: State = [
                at.x - d * phi.cos(),
                at.y - d * phi.sin(),
                phi,
                -1.0 + 21.0 * uniform(&mut rng),
                0.3 * uniform(&mut rng) - 0.15,
            ];
            (x, t)
        })
        .collect();
    (mv, samples)
}

/// A random 5 x 7 sensitivity.
fn random_sens(rng: &mut u64) -> Sens {
    let mut sx = [[0.0; NXU]; NX];
    for row in sx.iter_mut() {
        for v in row.iter_mut() {
            *v = 2.0 * uniform(rng) - 1.0;
        }
    }
    sx
}

/// `moving_cost` and `moving_residuals` (culled per sample) against the sums over all
/// objects at one sample, bit for bit; returns the body points with risk.
fn check_culled_sample(mv: MovingView<'_>, x: &State, t: f64, sx: &Sens, c: f64) -> usize {
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let offsets = p.body_offsets();
    let nb = offsets.len();
    let ve = mv.risk.exposure_speed();
    let (sn, cs) = x[2].sin_cos();
    let mut hit = 0;
    // the J1 running cost of the line search
    let (mut want, weight) = (0.0, x[3] + ve);
    for &d in &offsets {
        let r = mv.risk_at(DVec2::new(x[0] + d * cs, x[1] + d * sn), t);
        hit += usize::from(r > 0.0);
        want += (weight * if r.is_finite() { r } else { 0.0 }).powi(2);
    }
    let pass = MovingPass::of(Some(mv), &offsets);
    let got = moving_cost(pass, x, (sn, cs), t, &offsets);
    assert_eq!(got.to_bits(), (want / nb as f64).to_bits(), "{x:?} {t}");
    // the residuals and their Jacobian rows of a linearisation
    let (mut r, mut jr) = (vec![0.0; nb], vec![[0.0; NXU]; nb]);
    let pass = pass.expect("moving objects");
    let acc = moving_residuals(pass, x, (sn, cs), sx, c, t, &offsets, &mut r, &mut jr);
    let cw = c * (x[3] + ve);
    let mut want = 0.0;
    for (b, &d) in offsets.iter().enumerate() {
        let (v, g) = mv.value_gradient(DVec2::new(x[0] + d * cs, x[1] + d * sn), t);
        let (risk, g) = sanitize(v, g);
        assert_eq!(r[b].to_bits(), (cw * risk).to_bits(), "{x:?} {t} {b}");
        want += r[b] * r[b];
        let ds = [
            cw * g.x,
            cw * g.y,
            cw * d * (-sn * g.x + cs * g.y),
            c * risk,
        ];
        for col in 0..NXU {
            let mut a = 0.0;
            for (m, dsm) in ds.iter().enumerate() {
                a += dsm * sx[m][col];
            }
            assert_eq!(jr[b][col].to_bits(), a.to_bits(), "{x:?} {t} {b} {col}");
        }
    }
    assert_eq!(acc.to_bits(), want.to_bits());
    hit
}

#[test]
fn culled_moving_terms_equal_the_full_sums_bit_for_bit() {
    let (p, _) = problem_and_w();
    let offsets = p.body_offsets();
    let (risk, samples) = edge_traffic(&p, 6000);
    let mv = MovingView {
        risk: &risk,
        time_offset: 0.3,
    };
    let mut rng = 5u64;
    let (mut empty, mut hit) = (0, 0);
    for &(x, t) in &samples {
        let disc = BodyDisc::of(&offsets);
        empty += usize::from(body_near(mv, &x, x[2].sin_cos(), t, disc).is_empty());
        let sx = random_sens(&mut rng);
        hit += check_culled_sample(mv, &x, t, &sx, 0.05 + uniform(&mut rng));
    }
    // the samples meet the objects' slopes, and most are culled to no object at all
    assert!(hit > 5000, "{hit} body points with risk");
    assert!(empty > 800, "{empty} samples with no object in reach");
    // non-finite numbers give the NaNs (or zeros) of the full sums: sensitivities,
    // weights, speeds, headings and positions
    let far: State = [500.0, 500.0, 0.3, 10.0, 0.0];
    let (near_x, near_t) = samples[0];
    for (x, t) in [(far, 1.0), (near_x, near_t)] {
        for odd in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e300] {
            let mut sx = random_sens(&mut rng);
            sx[2][4] = odd;
            check_culled_sample(mv, &x, t, &sx, 0.1);
            let sx = random_sens(&mut rng);
            check_culled_sample(mv, &x, t, &sx, odd);
            for i in 0..4 {
                let mut y = x;
                y[i] = odd;
                check_culled_sample(mv, &y, t, &sx, 0.1);
            }
        }
    }
}
