//! Fit tests: KKT conditions, method agreement, warm starts and fidelity on the paper
//! cases.

// Index loops mirror the paper's formulas; `!(a > b)` deliberately treats NaN as invalid.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use glam::DVec2;
use riskplan_types::cloud::{CloudPoint, Labeller, PointSettings, generate_points};
use riskplan_types::geometry::Shape;
use riskplan_types::scenario::{Area, Scenario};

use super::fit::{DEFAULT_KNOT_SPACING, DEFAULT_LAMBDA};
use super::*;

/// Half the paper ego's width (m): objects are inflated by it before labelling.
const INFLATE: f64 = 0.9;

#[test]
fn recommended_inflation_is_half_the_paper_ego_width() {
    let s = paper_case(1);
    assert!((s.vehicle.width * fit::RECOMMENDED_INFLATE_PER_EGO_WIDTH - INFLATE).abs() < 1e-12);
}

fn paper_case(n: u8) -> Scenario {
    riskplan_types::scenario::paper_case(n).unwrap()
}

/// Signed distance (m) from `p` to a shape (negative inside).
fn sdf(shape: &Shape, p: DVec2) -> f64 {
    shape.signed_distance(p)
}

fn risk_of(s: &Scenario, class: &str) -> f64 {
    s.risk_values[class]
}

/// A deterministic pseudo-random number in [0, 1) from `x` (the tests' clouds).
pub(crate) fn hash(mut x: u64) -> f64 {
    x ^= x >> 33;
    x = x.wrapping_mul(0xff51afd7ed558ccd);
    x ^= x >> 33;
    x = x.wrapping_mul(0xc4ceb9fe1a85ec53);
    x ^= x >> 33;
    (x >> 11) as f64 / (1u64 << 53) as f64
}

/// The fit's normal equations summed densely point by point with the Piegl-Tiller
/// basis: `(A^T A + lambda I, A^T z, z^T z)` (the reference the assemblies are tested
/// against).
pub(crate) fn dense_normal_equations(
    pts: &[(DVec2, f64)],
    (kx, ky): (&KnotVector, &KnotVector),
    lambda: f64,
) -> (Vec<f64>, Vec<f64>, f64) {
    use super::basis::MAX_ORDER;
    let (k1, k2, n2) = (kx.order(), ky.order(), ky.num_basis());
    let n = kx.num_basis() * n2;
    let mut dense = vec![0.0; n * n];
    let mut rhs = vec![0.0; n];
    let mut zz = 0.0;
    for &(p, z) in pts {
        let (sx, sy) = (kx.find_span(p.x), ky.find_span(p.y));
        let (mut bx, mut by) = ([0.0; MAX_ORDER], [0.0; MAX_ORDER]);
        kx.basis(p.x, sx, &mut bx);
        ky.basis(p.y, sy, &mut by);
        let idx = |a: usize, b: usize| (sx + 1 - k1 + a) * n2 + sy + 1 - k2 + b;
        for a in 0..k1 {
            for b in 0..k2 {
                rhs[idx(a, b)] += bx[a] * by[b] * z;
                for c in 0..k1 {
                    for d in 0..k2 {
                        dense[idx(a, b) * n + idx(c, d)] += bx[a] * by[b] * bx[c] * by[d];
                    }
                }
            }
        }
        zz += z * z;
    }
    for i in 0..n {
        dense[i * n + i] += lambda;
    }
    (dense, rhs, zz)
}

/// The labelled cloud of helper B's generator (0.25 m jittered grid).
pub(super) fn points(s: &Scenario, spacing: f64, inflate: f64, seed: u64) -> Vec<CloudPoint> {
    let settings = PointSettings {
        spacing,
        inflate,
        seed,
        ..PointSettings::default()
    };
    generate_points(s, &settings).unwrap().points
}

fn fit_case(s: &Scenario, pts: &[CloudPoint], settings: &FitSettings) -> (RiskMap, FitResult) {
    fit_risk_map(s.area, pts.iter().map(|p| (p.pos, p.risk)), settings).unwrap()
}

/// Per-object fidelity: (class, class value, peak, mean) over the object's own shape.
pub(super) fn object_fidelity(s: &Scenario, map: &RiskMap) -> Vec<(String, f64, f64, f64)> {
    let h = 0.05;
    let a = s.area;
    let mut rows = Vec::new();
    for o in &s.objects {
        let (mut peak, mut sum, mut count) = (0.0_f64, 0.0, 0);
        let nx = ((a.x_max - a.x_min) / h) as usize;
        let ny = ((a.y_max - a.y_min) / h) as usize;
        let c = match &o.shape {
            Shape::Circle { center, .. } | Shape::Rect { center, .. } => DVec2::from(*center),
            Shape::Polygon { points } => DVec2::from(points[0]),
        };
        for i in 0..nx {
            let x = a.x_min + (i as f64 + 0.5) * h;
            if (x - c.x).abs() > 15.0 {
                continue;
            }
            for j in 0..ny {
                let p = DVec2::new(x, a.y_min + (j as f64 + 0.5) * h);
                if (p.y - c.y).abs() > 15.0 || sdf(&o.shape, p) > 0.0 {
                    continue;
                }
                let v = map.risk(p);
                peak = peak.max(v);
                sum += v;
                count += 1;
            }
        }
        rows.push((
            o.class.clone(),
            risk_of(s, &o.class),
            peak,
            sum / count.max(1) as f64,
        ));
    }
    rows
}

/// Largest |map| on free road more than 1 m from objects (inflated) and road edges.
fn free_road_error(s: &Scenario, map: &RiskMap, inflate: f64) -> f64 {
    let h = 0.1;
    let a = s.area;
    let mut worst = 0.0_f64;
    let nx = ((a.x_max - a.x_min) / h) as usize;
    let ny = ((a.y_max - a.y_min) / h) as usize;
    for i in 0..nx {
        for j in 0..ny {
            let p = DVec2::new(
                a.x_min + (i as f64 + 0.5) * h,
                a.y_min + (j as f64 + 0.5) * h,
            );
            let depth = s
                .roads
                .iter()
                .map(|r| -sdf(r, p))
                .fold(f64::NEG_INFINITY, f64::max);
            let clear = s.objects.iter().all(|o| sdf(&o.shape, p) - inflate > 1.0);
            if depth > 1.0 && clear {
                worst = worst.max(map.risk(p).abs());
            }
        }
    }
    worst
}

/// Largest relative error |map - v| / v at points of an object class v whose label is
/// v everywhere within `depth` m (sampled on two rings): inside the labelled region,
/// at least `depth` from its edge.
fn interior_error(s: &Scenario, map: &RiskMap, inflate: f64, depth: f64) -> f64 {
    let h = 0.1;
    let a = s.area;
    let labeller = Labeller::new(s, inflate).unwrap();
    let classes: Vec<f64> = s.objects.iter().map(|o| risk_of(s, &o.class)).collect();
    let ring: Vec<DVec2> = (0..24)
        .flat_map(|k| {
            let d = DVec2::from_angle(std::f64::consts::TAU * k as f64 / 24.0);
            [d * depth, d * depth * 0.5]
        })
        .collect();
    let mut worst = 0.0_f64;
    let mut where_ = (DVec2::ZERO, 0.0, 0.0);
    let nx = ((a.x_max - a.x_min) / h) as usize;
    let ny = ((a.y_max - a.y_min) / h) as usize;
    for i in 0..nx {
        for j in 0..ny {
            let p = DVec2::new(
                a.x_min + (i as f64 + 0.5) * h,
                a.y_min + (j as f64 + 0.5) * h,
            );
            let (v, _) = labeller.label(p);
            let in_object = s.objects.iter().any(|o| sdf(&o.shape, p) <= inflate);
            if !in_object || !classes.contains(&v) || v <= 0.0 {
                continue;
            }
            if ring.iter().any(|&d| labeller.label(p + d).0 != v) {
                continue;
            }
            let e = (map.risk(p) - v).abs() / v;
            if e > worst {
                worst = e;
                where_ = (p, v, map.risk(p));
            }
        }
    }
    eprintln!("worst interior point {where_:?}");
    worst
}

/// Check the KKT conditions of (9) directly, with A and H applied point by point
/// (independently of the stencil): c >= 0; g >= -tol where c = 0; |g| <= tol where
/// c > 0, tol relative to max |A^T z|.
fn check_kkt(map: &RiskMap, pts: &[(DVec2, f64)], lambda: f64, tol: f64) {
    let c = map.coefficients();
    assert!(c.iter().all(|&v| v >= 0.0));
    let [k1, k2] = map.order();
    let n2 = map.shape()[1];
    let mut g: Vec<f64> = c.iter().map(|v| lambda * v).collect();
    let mut b = vec![0.0; c.len()];
    for &(p, z) in pts {
        let kx = map.knots_x();
        let ky = map.knots_y();
        let (sx, sy) = (kx.find_span(p.x), ky.find_span(p.y));
        let mut bx = [0.0; MAX_ORDER];
        let mut by = [0.0; MAX_ORDER];
        kx.basis(p.x, sx, &mut bx);
        ky.basis(p.y, sy, &mut by);
        let r = map.risk(p) - z;
        for a in 0..k1 {
            for bb in 0..k2 {
                let idx = (sx + 1 - k1 + a) * n2 + sy + 1 - k2 + bb;
                g[idx] += r * bx[a] * by[bb];
                b[idx] += z * bx[a] * by[bb];
            }
        }
    }
    let scale = b.iter().fold(lambda, |m, v| m.max(v.abs()));
    for i in 0..c.len() {
        let gi = g[i] / scale;
        if c[i] > 0.0 {
            assert!(
                gi.abs() <= tol,
                "coefficient {i} = {} > 0 but gradient {gi}",
                c[i]
            );
        } else {
            assert!(gi >= -tol, "coefficient {i} = 0 but gradient {gi}");
        }
    }
}

fn settings(method: FitMethod) -> FitSettings {
    FitSettings::builder().method(method).build().unwrap()
}

#[test]
fn settings_validate_and_deserialize() {
    assert!(FitSettings::builder().lambda(-1.0).build().is_err());
    assert!(FitSettings::builder().order([0, 4]).build().is_err());
    assert!(FitSettings::builder().knot_spacing(0.0).build().is_err());
    assert!(
        FitSettings::builder()
            .kkt_tolerance(f64::NAN)
            .build()
            .is_err()
    );
    assert!(FitSettings::builder().step_factor(2.0).build().is_err());
    let s: FitSettings = toml::from_str("lambda = 0.1\nmethod = \"fixed_point\"").unwrap();
    assert_eq!(s.method, FitMethod::FixedPoint);
    assert_eq!(s.order, [4, 4]);
    assert_eq!(
        toml::from_str::<FitSettings>("").unwrap(),
        FitSettings::default()
    );
    assert!(toml::from_str::<FitSettings>("lamda = 1").is_err());
    assert_eq!(
        "newton".parse::<FitMethod>().unwrap(),
        FitMethod::ProjectedNewton
    );
}

#[test]
fn bad_input_is_skipped_and_counted() {
    let area = Area {
        x_min: 0.0,
        x_max: 4.0,
        y_min: 0.0,
        y_max: 3.0,
    };
    let pts = vec![
        (DVec2::new(1.0, 1.0), 5.0),
        (DVec2::new(f64::NAN, 1.0), 5.0),
        (DVec2::new(1.0, 1.0), f64::INFINITY),
        (DVec2::new(9.0, 1.0), 5.0),
    ];
    let (map, r) = fit_risk_map(area, pts, &FitSettings::default()).unwrap();
    assert_eq!((r.points_used, r.points_skipped), (1, 3));
    assert_eq!(r.status, FitStatus::Converged);
    assert!(map.coefficients().iter().all(|c| c.is_finite()));
    let (map, r) = fit_risk_map(area, Vec::new(), &FitSettings::default()).unwrap();
    assert_eq!(r.status, FitStatus::NoData);
    assert!(map.coefficients().iter().all(|&c| c == 0.0));
    let mut fitter = RiskMapFitter::for_area(area, FitSettings::default()).unwrap();
    let mut wrong = vec![0.0; 3];
    assert_eq!(
        fitter.fit(Vec::new(), &mut wrong).status,
        FitStatus::InvalidInput
    );
}

fn random_problem(seed: u64, k: [usize; 2]) -> (Area, Vec<(DVec2, f64)>) {
    let area = Area {
        x_min: -3.0,
        x_max: 7.0,
        y_min: 1.0,
        y_max: 9.0,
    };
    let m = 300 + (hash(seed) * 1500.0) as usize;
    let pts = (0..m as u64)
        .map(|s| {
            let p = DVec2::new(
                -3.0 + 10.0 * hash(seed * 7919 + 3 * s),
                1.0 + 8.0 * hash(seed * 7919 + 3 * s + 1),
            );
            // Blobs of risk and random noise, some negative targets too.
            let blob = 30.0 * (-(p - DVec2::new(2.0, 5.0)).length_squared() / 2.0).exp();
            let noise = 8.0 * (hash(seed * 7919 + 3 * s + 2) - 0.6) * (k[0] as f64 / 4.0);
            (p, blob + noise)
        })
        .collect();
    (area, pts)
}

#[test]
fn kkt_holds_and_methods_agree_on_random_problems() {
    for seed in 1..6u64 {
        let order = [[4, 4], [3, 2], [2, 5], [4, 4], [1, 3]][seed as usize - 1];
        let (area, pts) = random_problem(seed, order);
        let spacing = 0.4 + 0.3 * hash(seed + 100);
        let lambda = [1e-3, 0.1, 1e-2, 1.0, 1e-2][seed as usize - 1];
        let mut objectives = Vec::new();
        for method in [
            FitMethod::ProjectedNewton,
            FitMethod::AcceleratedGradient,
            FitMethod::FixedPoint,
        ] {
            let s = FitSettings::builder()
                .order(order)
                .knot_spacing(spacing)
                .lambda(lambda)
                .method(method)
                .kkt_tolerance(1e-7)
                .max_iterations(2_000_000)
                .build()
                .unwrap();
            let (map, r) = fit_risk_map(area, pts.iter().copied(), &s).unwrap();
            assert_eq!(
                r.status,
                FitStatus::Converged,
                "seed {seed} {method}: {r:?}"
            );
            assert!(r.kkt_residual <= 1e-7);
            check_kkt(&map, &pts, lambda, 1e-6);
            objectives.push(r.objective);
        }
        let best = objectives.iter().copied().fold(f64::INFINITY, f64::min);
        for o in &objectives {
            assert!(
                (o - best) <= 1e-6 * best.max(1.0),
                "seed {seed}: {objectives:?}"
            );
        }
    }
}

#[test]
fn paper_cases_kkt_methods_agree_and_map_non_negative() {
    for case in 1..=3 {
        let s = paper_case(case);
        let pts = points(&s, 0.25, INFLATE, 1);
        let pairs: Vec<_> = pts.iter().map(|p| (p.pos, p.risk)).collect();
        let (map, r) = fit_case(&s, &pts, &settings(FitMethod::ProjectedNewton));
        assert_eq!(r.status, FitStatus::Converged, "{r:?}");
        check_kkt(&map, &pairs, DEFAULT_LAMBDA_FOR_TESTS, 2e-6);
        let (_, ra) = fit_case(&s, &pts, &settings(FitMethod::AcceleratedGradient));
        assert_eq!(ra.status, FitStatus::Converged, "{ra:?}");
        assert!(
            (ra.objective - r.objective).abs() <= 1e-6 * r.objective,
            "{ra:?} vs {r:?}"
        );
        // Map >= 0, sampled densely, also outside the area.
        let a = s.area;
        for i in 0..400 {
            for j in 0..300 {
                let p = DVec2::new(
                    a.x_min - 2.0 + (a.x_max - a.x_min + 4.0) * i as f64 / 399.0,
                    a.y_min - 2.0 + (a.y_max - a.y_min + 4.0) * j as f64 / 299.0,
                );
                assert!(map.risk(p) >= 0.0);
            }
        }
    }
}

const DEFAULT_LAMBDA_FOR_TESTS: f64 = fit::DEFAULT_LAMBDA;

#[test]
fn fixed_point_reaches_the_same_objective_on_a_paper_case() {
    let s = paper_case(1);
    let pts = points(&s, 0.25, INFLATE, 1);
    let (_, rn) = fit_case(&s, &pts, &settings(FitMethod::ProjectedNewton));
    let fp = FitSettings::builder()
        .method(FitMethod::FixedPoint)
        .step_factor(1.9)
        .build()
        .unwrap();
    let (_, rf) = fit_case(&s, &pts, &fp);
    assert_eq!(rf.status, FitStatus::Converged, "{rf:?}");
    assert!(
        (rf.objective - rn.objective).abs() <= 1e-6 * rn.objective,
        "{rf:?} vs {rn:?}"
    );
}

#[test]
fn warm_start_is_fast_and_a_small_change_needs_fewer_iterations_than_cold() {
    // The default method; FISTA's warm restarts are not guaranteed to be shorter.
    {
        let method = FitMethod::ProjectedNewton;
        let mut s = paper_case(1);
        let pts = points(&s, 0.25, INFLATE, 1);
        let mut fitter = RiskMapFitter::for_area(s.area, settings(method)).unwrap();
        let mut c = vec![0.0; fitter.num_coefficients()];
        let cold = fitter.fit(pts.iter().map(|p| (p.pos, p.risk)), &mut c);
        let again = fitter.fit(pts.iter().map(|p| (p.pos, p.risk)), &mut c);
        assert_eq!(again.status, FitStatus::Converged);
        assert!(again.iterations <= 1, "{method}: {again:?}");
        // Move the truck 0.3 m.
        let truck = s.objects.iter_mut().find(|o| o.class == "truck").unwrap();
        if let Shape::Rect { center, .. } = &mut truck.shape {
            center[0] += 0.3;
        }
        let moved = points(&s, 0.25, INFLATE, 1);
        let warm = fitter.fit(moved.iter().map(|p| (p.pos, p.risk)), &mut c);
        let mut c0 = vec![0.0; c.len()];
        let cold_moved = fitter.fit(moved.iter().map(|p| (p.pos, p.risk)), &mut c0);
        assert_eq!(warm.status, FitStatus::Converged);
        assert!(
            warm.iterations < cold_moved.iterations,
            "{method}: warm {warm:?} cold {cold_moved:?}"
        );
        assert!((warm.objective - cold_moved.objective).abs() <= 1e-6 * warm.objective);
        assert!(cold.iterations > 1);
    }
}

#[test]
fn paper_case_fidelity() {
    for case in 1..=3 {
        let s = paper_case(case);
        let pts = points(&s, 0.25, INFLATE, 1);
        let (map, _) = fit_case(&s, &pts, &FitSettings::default());
        let rows = object_fidelity(&s, &map);
        for (class, value, peak, mean) in &rows {
            eprintln!("case {case} {class:>10} value {value:5.1} peak {peak:6.2} mean {mean:6.2}");
        }
        for (class, value, peak, _) in &rows {
            assert!(
                (peak - value).abs() <= 0.15 * value,
                "case {case}: {class} peak {peak} vs {value}"
            );
        }
        let ped_min = rows
            .iter()
            .filter(|r| r.0 == "pedestrian")
            .map(|r| r.2)
            .fold(f64::INFINITY, f64::min);
        let truck_max = rows
            .iter()
            .filter(|r| r.0 == "truck")
            .map(|r| r.2)
            .fold(0.0, f64::max);
        assert!(
            ped_min > truck_max,
            "case {case}: pedestrian {ped_min} <= truck {truck_max}"
        );
        let free = free_road_error(&s, &map, INFLATE);
        eprintln!("case {case} free-road error {free:.3}");
        assert!(free < 1.0, "case {case}: free road error {free}");
        let interior_half = interior_error(&s, &map, INFLATE, 0.5);
        let interior = interior_error(&s, &map, INFLATE, INTERIOR_DEPTH);
        eprintln!(
            "case {case} interior relative error: >= 0.5 m inside {interior_half:.3}, >= {INTERIOR_DEPTH} m inside {interior:.3}"
        );
        assert!(
            interior <= INTERIOR_TOLERANCE,
            "case {case}: interior error {interior}"
        );
    }
}

/// Relative tolerance |map - v| / v inside objects (label v everywhere within
/// [`INTERIOR_DEPTH`]), with the default knots, lambda and the 0.9 m inflation.
const INTERIOR_TOLERANCE: f64 = 0.15;
/// Distance (m) from any change of label for the interior test.
const INTERIOR_DEPTH: f64 = 1.0;

/// Fidelity table for the notes: `cargo test -p riskplan-service --lib fidelity_table -- --ignored --nocapture`.
#[test]
#[ignore]
fn fidelity_table() {
    let combos: Vec<(f64, f64, f64)> = match std::env::var("FIDELITY_COMBOS") {
        Ok(v) => v
            .split(';')
            .map(|t| {
                let f: Vec<f64> = t.split(',').map(|x| x.trim().parse().unwrap()).collect();
                (f[0], f[1], f[2])
            })
            .collect(),
        Err(_) => vec![
            (1.0, 0.0, 1e-3),
            (1.0, 0.9, 1e-3),
            (1.0, 0.9, 1.0),
            (0.5, 0.0, 1e-3),
            (0.5, 0.9, 1e-3),
            (DEFAULT_KNOT_SPACING, INFLATE, DEFAULT_LAMBDA),
        ],
    };
    for (spacing, inflate, lambda) in combos {
        let fs = FitSettings::builder()
            .knot_spacing(spacing)
            .lambda(lambda)
            .build()
            .unwrap();
        for case in 1..=3 {
            let s = paper_case(case);
            let pts = points(&s, 0.25, inflate, 1);
            let (map, r) = fit_case(&s, &pts, &fs);
            let rows = object_fidelity(&s, &map);
            let mut summary =
                std::collections::BTreeMap::<String, (f64, f64, f64, f64, f64)>::new();
            for (class, value, peak, mean) in &rows {
                let e = summary.entry(class.clone()).or_insert((
                    *value,
                    f64::INFINITY,
                    0.0,
                    f64::INFINITY,
                    0.0,
                ));
                e.1 = e.1.min(*peak);
                e.2 = e.2.max(*peak);
                e.3 = e.3.min(*mean);
                e.4 = e.4.max(*mean);
            }
            let line: Vec<String> = summary
                .iter()
                .map(|(c, v)| {
                    format!(
                        "{c} {:.0}: peak {:.1}-{:.1} mean {:.1}-{:.1}",
                        v.0, v.1, v.2, v.3, v.4
                    )
                })
                .collect();
            println!(
                "knots {spacing} inflate {inflate} lambda {lambda} case {case}: {} | free {:.2} | interior {:.2} | {:?} it {}",
                line.join("; "),
                free_road_error(&s, &map, inflate),
                interior_error(&s, &map, inflate, 0.5),
                r.status,
                r.iterations
            );
        }
    }
}

#[test]
fn every_preconditioner_and_start_satisfies_kkt_on_random_problems() {
    for seed in 11..17u64 {
        let order = [[4, 4], [3, 3], [2, 5], [4, 2], [1, 3], [5, 4]][(seed - 11) as usize];
        let (area, pts) = random_problem(seed, order);
        let lambda = [1e-3, 0.1, 1e-2, 1.0, 1e-2, 0.0][(seed - 11) as usize];
        let mut objectives = Vec::new();
        for pre in [
            FitPreconditioner::Kronecker,
            FitPreconditioner::LineBlock,
            FitPreconditioner::Jacobi,
        ] {
            for (lumped, single) in [(true, true), (false, true), (true, false)] {
                let s = FitSettings::builder()
                    .order(order)
                    .knot_spacing(0.5)
                    .lambda(lambda)
                    .preconditioner(pre)
                    .lumped_start(lumped)
                    .single_precision_cg(single)
                    .kkt_tolerance(1e-8)
                    .build()
                    .unwrap();
                let (map, r) = fit_risk_map(area, pts.iter().copied(), &s).unwrap();
                assert_eq!(
                    r.status,
                    FitStatus::Converged,
                    "seed {seed} {pre} single {single}: {r:?}"
                );
                check_kkt(&map, &pts, lambda, 1e-7);
                objectives.push(r.objective);
            }
        }
        let best = objectives.iter().copied().fold(f64::INFINITY, f64::min);
        for o in &objectives {
            assert!(
                (o - best) <= 1e-7 * best.max(1.0),
                "seed {seed}: {objectives:?}"
            );
        }
    }
}

/// A clamped knot vector of order `k` over [a, b] with interior knots graded
/// towards `a` (spacing growing geometrically), and a double knot.
fn graded_knots(a: f64, b: f64, k: usize, spans: usize, seed: u64) -> KnotVector {
    let mut t = vec![a; k];
    let mut x = 0.0;
    let mut inner = Vec::new();
    for s in 1..spans {
        x += 1.0 + 0.15 * s as f64 + 0.5 * hash(seed + s as u64);
        inner.push(x);
    }
    let total = x + 1.0 + 0.15 * spans as f64;
    for v in &inner {
        t.push(a + (b - a) * v / total);
    }
    // A double knot in the middle (C^{k-3} there; still a valid basis).
    if k >= 2 {
        let mid = t[k + inner.len() / 2];
        t.push(mid);
        t.sort_by(f64::total_cmp);
    }
    t.extend(std::iter::repeat_n(b, k));
    KnotVector::new(t, k).unwrap()
}

#[test]
fn kronecker_preconditioner_reaches_kkt_on_non_uniform_problems() {
    // Non-uniform knots in both directions, a point density that varies by 20x over the
    // area (dense near a corner, sparse elsewhere, and an empty strip with no data at
    // all), lambda = 0 and > 0: the default (Kronecker-preconditioned projected
    // Newton) must satisfy the KKT conditions of (9), checked point by point, and reach
    // the objective of the Jacobi-preconditioned and fixed-point solves.
    for (case, (order, lambda)) in [
        ([4, 4], 0.0),
        ([4, 4], 0.1),
        ([3, 2], 1e-3),
        ([2, 5], 0.0),
        ([5, 3], 1.0),
        ([4, 4], 1e-2),
    ]
    .into_iter()
    .enumerate()
    {
        let seed = 40 + case as u64;
        let kx = graded_knots(-3.0, 7.0, order[0], 14, seed);
        let ky = graded_knots(1.0, 9.0, order[1], 11, seed + 7);
        let mut pts = Vec::new();
        for s in 0..4000u64 {
            // Density ~ 1 / (0.05 + u v): many points near (-3, 1).
            let (u, v) = (hash(seed * 31 + 3 * s), hash(seed * 31 + 3 * s + 1));
            let (u, v) = (u * u, v.powf(1.5));
            let p = DVec2::new(-3.0 + 10.0 * u, 1.0 + 8.0 * v);
            if (4.0..4.8).contains(&p.x) {
                continue; // no data in this strip
            }
            let blob = 30.0 * (-(p - DVec2::new(1.0, 4.0)).length_squared() / 3.0).exp();
            let step = if p.y > 6.0 && p.x < 2.0 { 20.0 } else { 0.0 };
            let noise = 6.0 * (hash(seed * 31 + 3 * s + 2) - 0.6);
            pts.push((p, blob + step + noise));
        }
        let mut objectives = Vec::new();
        for (method, pre) in [
            (FitMethod::ProjectedNewton, FitPreconditioner::Kronecker),
            (FitMethod::ProjectedNewton, FitPreconditioner::Jacobi),
            (FitMethod::FixedPoint, FitPreconditioner::Kronecker),
        ] {
            let s = FitSettings::builder()
                .order(order)
                .lambda(lambda)
                .method(method)
                .preconditioner(pre)
                .kkt_tolerance(1e-9)
                .max_iterations(2_000_000)
                .max_time(60.0)
                .build()
                .unwrap();
            let mut f = RiskMapFitter::new(kx.clone(), ky.clone(), s).unwrap();
            let mut c = vec![0.0; f.num_coefficients()];
            let r = f.fit(pts.iter().copied(), &mut c);
            assert_eq!(
                r.status,
                FitStatus::Converged,
                "case {case} {method} {pre}: {r:?}"
            );
            check_kkt(&f.to_map(&c).unwrap(), &pts, lambda, 1e-8);
            objectives.push((r.objective, r.cg_iterations));
        }
        let best = objectives.iter().map(|o| o.0).fold(f64::INFINITY, f64::min);
        for o in &objectives {
            assert!(
                o.0 - best <= 1e-7 * best.max(1.0),
                "case {case}: {objectives:?}"
            );
        }
    }
}
