use glam::DVec2;

use super::*;

/// The points of a `length x width` box at `centre` on a `spacing` grid, axis-aligned,
/// all with `velocity` and `risk`.
fn box_points(
    centre: DVec2,
    length: f64,
    width: f64,
    spacing: f64,
    risk: f64,
    velocity: DVec2,
) -> Vec<(DVec2, f64, DVec2)> {
    let (nx, ny) = ((length / spacing) as usize, (width / spacing) as usize);
    let mut out = Vec::new();
    for i in 0..=nx {
        for j in 0..=ny {
            let p = centre
                + DVec2::new(
                    i as f64 * spacing - 0.5 * length,
                    j as f64 * spacing - 0.5 * width,
                );
            out.push((p, risk, velocity));
        }
    }
    out
}

fn one_car(velocity: DVec2) -> MovingRisk {
    let pts = box_points(DVec2::new(0.0, 0.0), 4.5, 2.0, 0.25, 20.0, velocity);
    MovingRisk::from_points(pts.into_iter(), &MovingRiskSettings::default())
}

#[test]
fn a_box_of_points_is_one_object_with_its_extent_and_risk() {
    let mut pts = box_points(
        DVec2::new(3.0, -2.0),
        4.5,
        2.0,
        0.25,
        20.0,
        DVec2::new(5.0, 0.0),
    );
    // a pedestrian-risk point on the object, with the tracker's jitter in its velocity
    pts.push((DVec2::new(3.0, -2.0), 40.0, DVec2::new(5.1, 0.1)));
    let m = MovingRisk::from_points(pts.into_iter(), &MovingRiskSettings::default());
    assert_eq!(m.objects().len(), 1);
    let o = m.objects()[0];
    // the jittered point tilts the mean velocity by 1e-4 rad: all within 1 mm
    assert!((o.centre - DVec2::new(3.0, -2.0)).length() < 1e-3, "{o:?}");
    assert!(
        (o.half_length - 2.25).abs() < 1e-3 && (o.half_width - 1.0).abs() < 1e-3,
        "{o:?}"
    );
    assert!((o.direction - DVec2::X).length() < 0.01);
    assert_eq!(o.risk, 40.0);
}

#[test]
fn objects_with_different_velocities_are_two_even_side_by_side() {
    // two cars in adjacent lanes, 0.5 m apart (closer than the link distance)
    let mut pts = box_points(
        DVec2::new(0.0, 0.0),
        4.5,
        2.0,
        0.25,
        20.0,
        DVec2::new(8.0, 0.0),
    );
    pts.extend(box_points(
        DVec2::new(0.0, 2.3),
        4.5,
        2.0,
        0.25,
        20.0,
        DVec2::new(-8.0, 0.0),
    ));
    // a third with the same velocity as the first, far away
    pts.extend(box_points(
        DVec2::new(30.0, 0.0),
        4.5,
        2.0,
        0.25,
        30.0,
        DVec2::new(8.0, 0.0),
    ));
    // static points (a parked car, the road) are no object
    pts.extend(box_points(
        DVec2::new(10.0, 5.0),
        4.5,
        2.0,
        0.25,
        20.0,
        DVec2::ZERO,
    ));
    pts.extend(box_points(
        DVec2::new(10.0, -5.0),
        20.0,
        2.0,
        0.25,
        0.0,
        DVec2::new(0.1, 0.0),
    ));
    let m = MovingRisk::from_points(pts.into_iter(), &MovingRiskSettings::default());
    assert_eq!(m.objects().len(), 3, "{:#?}", m.objects());
    let o = m.objects();
    assert!(o[0].velocity.x > 0.0 && o[1].velocity.x < 0.0);
    assert!((o[1].direction + DVec2::X).length() < 1e-9);
    assert!((o[2].centre.x - 30.0).abs() < 1e-9 && o[2].risk == 30.0);
}

#[test]
fn no_velocities_give_no_objects_and_an_unchanged_static_cloud() {
    let pts = box_points(DVec2::ZERO, 4.0, 2.0, 0.5, 20.0, DVec2::ZERO);
    let s = MovingRiskSettings::default();
    assert!(MovingRisk::from_points(pts.iter().copied(), &s).is_empty());
    let stat: Vec<_> = static_points(pts.iter().copied(), &s).collect();
    assert!(stat.iter().zip(&pts).all(|(a, b)| a.0 == b.0 && a.1 == b.1));
    // moving points become free road for the static fit
    let mv = box_points(DVec2::ZERO, 4.0, 2.0, 0.5, 20.0, DVec2::new(0.0, 3.0));
    assert!(static_points(mv.into_iter(), &s).all(|(_, r)| r == 0.0));
    // NaN velocities are not moving; NaN positions are no object
    let bad = [
        (DVec2::ZERO, 1.0, DVec2::NAN),
        (DVec2::NAN, 1.0, DVec2::X * 5.0),
    ];
    assert!(MovingRisk::from_points(bad.into_iter(), &s).is_empty());
}

#[test]
fn risk_gradient_and_time_derivative_match_finite_differences() {
    // a diagonal object, so both frame axes mix x and y
    let v = DVec2::new(4.0, 3.0);
    let mut pts = box_points(DVec2::ZERO, 4.0, 2.0, 0.25, 20.0, v);
    let rot = DVec2::new(0.8, 0.6);
    for p in &mut pts {
        p.0 = rot.rotate(p.0);
    }
    let m = MovingRisk::from_points(pts.into_iter(), &MovingRiskSettings::default());
    assert_eq!(m.objects().len(), 1);
    let e = 1e-6;
    let mut checked = 0;
    for i in 0..400 {
        for t in [0.3, 1.0, 2.2] {
            // quasi-random points around the predicted box, through its transition band
            let (fx, fy) = (
                (i as f64 * 0.618_034).fract(),
                (i as f64 * 0.754_877).fract(),
            );
            let p = m.objects()[0].centre + v * t + DVec2::new(8.0 * fx - 4.0, 6.0 * fy - 3.0);
            let (r, g, dt) = m.eval_dt(p, t);
            assert_eq!(r, m.risk(p, t));
            let fx = (m.risk(p + DVec2::X * e, t) - m.risk(p - DVec2::X * e, t)) / (2.0 * e);
            let fy = (m.risk(p + DVec2::Y * e, t) - m.risk(p - DVec2::Y * e, t)) / (2.0 * e);
            let ft = (m.risk(p, t + e) - m.risk(p, t - e)) / (2.0 * e);
            let tol = 1e-5 * (1.0 + g.length() + dt.abs());
            assert!(
                (fx - g.x).abs() < tol && (fy - g.y).abs() < tol,
                "{p} {t}: {g} vs {fx},{fy}"
            );
            assert!((ft - dt).abs() < tol, "{p} {t}: dt {dt} vs {ft}");
            // C2 in space: the gradient's own differences are finite and consistent
            // from both sides (no jump in the Hessian)
            let gp = m.value_gradient(p + DVec2::X * 1e-6, t).1;
            let gm = m.value_gradient(p - DVec2::X * 1e-6, t).1;
            let h = (gp - g) / 1e-6;
            let hm = (g - gm) / 1e-6;
            assert!(
                (h - hm).length() < 1e-3 * (1.0 + h.length()),
                "{p} {t}: {h} vs {hm}"
            );
            checked += usize::from(g.length() > 1e-3);
        }
    }
    assert!(
        checked > 100,
        "the points must probe the transition band ({checked})"
    );
}

#[test]
fn the_prediction_moves_the_box_and_grows_it_with_time() {
    let v = DVec2::new(10.0, 0.0);
    let m = one_car(v);
    let o = m.objects()[0];
    for t in [0.0, 0.5, 1.0, 2.5] {
        let c = o.centre + v * t;
        // the predicted position is inside: full risk at the centre and at the
        // inflated corner
        assert_eq!(m.risk(c, t), 20.0);
        let grow = m.inflation(t);
        assert!((grow - 0.5 * t).abs() < 1e-12);
        let corner = c + DVec2::new(o.half_length + grow, o.half_width + grow) * 0.999;
        assert_eq!(m.risk(corner, t), 20.0, "t = {t}");
        // and beyond the transition width nothing
        let out = c + DVec2::new(o.half_length + grow + 0.5 + 1e-9, 0.0);
        assert_eq!(m.risk(out, t), 0.0, "t = {t}");
    }
    // where the car was is free once it has left
    assert_eq!(m.risk(o.centre, 2.0), 0.0);
    // a point 20 m ahead: the risk rises as the car approaches, to full
    let ahead = o.centre + DVec2::new(20.0, 0.0);
    let rs: Vec<f64> = (0..=30).map(|i| m.risk(ahead, 0.1 * i as f64)).collect();
    assert!(rs[..=20].windows(2).all(|w| w[1] >= w[0]), "{rs:?}");
    assert_eq!(rs[0], 0.0);
    assert_eq!(rs[20], 20.0);
    // the growing box reaches it earlier than the bare one would
    let bare = MovingRisk::from_points(
        box_points(DVec2::ZERO, 4.5, 2.0, 0.25, 20.0, v).into_iter(),
        &MovingRiskSettings::builder()
            .inflation_rate(0.0)
            .build()
            .unwrap(),
    );
    assert!(m.risk(ahead, 1.7) > bare.risk(ahead, 1.7));
}

#[test]
fn settings_are_validated_by_name() {
    assert!(MovingRiskSettings::default().validate().is_ok());
    for bad in [f64::NAN, -1.0, f64::INFINITY] {
        let e = MovingRiskSettings::builder()
            .inflation_rate(bad)
            .build()
            .unwrap_err();
        assert!(e.to_string().contains("inflation_rate"), "{e}");
        assert!(
            MovingRiskSettings::builder()
                .exposure_speed(bad)
                .build()
                .is_err()
        );
    }
    assert!(
        MovingRiskSettings::builder()
            .transition_width(0.0)
            .build()
            .is_err()
    );
    assert!(
        MovingRiskSettings::builder()
            .link_distance(0.0)
            .build()
            .is_err()
    );
    assert!(
        MovingRiskSettings::builder()
            .moving_speed(0.0)
            .build()
            .is_err()
    );
}

#[test]
fn a_scene_without_moving_objects_is_the_static_map() {
    struct Flat;
    impl RiskField for Flat {
        fn risk(&self, _: DVec2) -> f64 {
            1.0
        }
        fn eval(&self, _: DVec2) -> RiskEval {
            RiskEval {
                value: 1.0,
                ..Default::default()
            }
        }
    }
    let empty = MovingRisk::empty(&MovingRiskSettings::default());
    assert!(SceneRisk::new(&Flat, Some(&empty), 0.0).moving().is_none());
    assert!(SceneRisk::new(&Flat, None, 0.0).moving().is_none());
    let car = one_car(DVec2::new(5.0, 0.0));
    let s = SceneRisk::new(&Flat, Some(&car), f64::NAN);
    let mv = s.moving().expect("moving objects");
    assert_eq!(mv.time_offset, 0.0);
    assert_eq!(s.risk(DVec2::ZERO), 1.0);
    // the offset shifts the OCP's clock onto the prediction's
    let s = SceneRisk::new(&Flat, Some(&car), 1.0);
    let mv = s.moving().unwrap();
    assert_eq!(
        mv.risk_at(DVec2::new(5.0, 0.0), 0.0),
        car.risk(DVec2::new(5.0, 0.0), 1.0)
    );
}

/// A deterministic uniform number in [0, 1) (a 64-bit LCG's high bits).
fn uniform(state: &mut u64) -> f64 {
    *state = state
        .wrapping_mul(6_364_136_223_846_793_005)
        .wrapping_add(1_442_695_040_888_963_407);
    (*state >> 11) as f64 / (1u64 << 53) as f64
}

#[test]
fn culling_by_near_gives_the_full_sums_bit_for_bit() {
    // 70 objects (more than the 64 that `near` culls) on a 10 m grid, each with its own
    // velocity, so boxes of every orientation and speed cross the samples' discs
    let mut rng = 7u64;
    let mut pts = Vec::new();
    for i in 0..70 {
        let centre = DVec2::new((i % 10) as f64 * 10.0, (i / 10) as f64 * 10.0);
        let v = DVec2::from_angle(uniform(&mut rng) * 6.3) * (1.0 + 13.0 * uniform(&mut rng));
        let risk = 10.0 + 30.0 * uniform(&mut rng);
        pts.extend(box_points(centre, 3.0, 1.5, 0.25, risk, v));
    }
    let m = MovingRisk::from_points(pts.into_iter(), &MovingRiskSettings::default());
    assert_eq!(m.objects().len(), 70);
    let (mut nonzero, mut culled) = (0, 0);
    for _ in 0..4000 {
        let centre = DVec2::new(
            -10.0 + 110.0 * uniform(&mut rng),
            -10.0 + 80.0 * uniform(&mut rng),
        );
        let radius = 3.0 * uniform(&mut rng);
        let t = -0.5 + 3.5 * uniform(&mut rng);
        let near = m.near(centre, radius, t);
        culled += usize::from(near.count() < 64);
        for _ in 0..4 {
            let p =
                centre + DVec2::from_angle(uniform(&mut rng) * 6.3) * radius * uniform(&mut rng);
            let full = m.value_gradient_hessian(p, t);
            let cut = m.value_gradient_hessian_near(near, p, t);
            assert_eq!(full.value.to_bits(), cut.value.to_bits(), "{p} {t}");
            assert_eq!(full.grad, cut.grad, "{p} {t}");
            assert_eq!(full.hess, cut.hess, "{p} {t}");
            let (v, g) = m.value_gradient(p, t);
            let (vc, gc) = m.value_gradient_near(near, p, t);
            assert_eq!((v.to_bits(), g), (vc.to_bits(), gc), "{p} {t}");
            assert_eq!(m.risk(p, t).to_bits(), m.risk_near(near, p, t).to_bits());
            nonzero += usize::from(v > 0.0);
        }
    }
    // the samples hit objects often, and the bound drops most objects for most discs
    assert!(nonzero > 1000, "{nonzero} samples with risk");
    assert!(culled > 3000, "{culled} discs culled");
}

#[test]
fn near_keeps_an_object_whose_box_reaches_the_disc() {
    // a car at the origin moving +x at 10 m/s: at t = 1 its box (grown by m(1) and W)
    // ends at x = 10 + 2.25 + 0.5 + 0.5; a disc just beyond keeps it only if it reaches
    let m = one_car(DVec2::new(10.0, 0.0));
    let edge = 10.0 + 2.25 + m.inflation(1.0) + DEFAULT_TRANSITION_WIDTH;
    let p = DVec2::new(edge - 0.01, 0.0);
    assert!(m.risk(p, 1.0) > 0.0);
    let near = m.near(DVec2::new(edge + 0.5, 0.0), 0.52, 1.0);
    assert_eq!(near.count(), 1);
    assert_eq!(m.risk_near(near, p, 1.0), m.risk(p, 1.0));
    // far away (the reach bound is a disc around the box's corners: about 4 m here)
    assert_eq!(m.near(DVec2::new(edge + 3.0, 3.0), 0.5, 1.0).count(), 0);
    assert_eq!(m.near(DVec2::new(0.0, 0.0), 0.5, 1.0).count(), 0);
}
