//! Moving-object risk (issue #22) on the traffic scene (`common/traffic.rs`: paper case
//! 3 with 10 road users moving along its roads, about 42k points): building
//! [`MovingRisk`] from the cloud (the extra cost of a new cloud), the relabelling pass of
//! the static fit, and the risk evaluation per J1 sample, static map alone vs static map
//! plus the moving objects, and one whole J1 linearisation (N = 50) and one line-search
//! trial (`simulate_evaluate`) on both; then the two-level solve at N = 50, cold and warm
//! (a closed loop of 0.05 s steps along the plan, restarted cold every 10 cycles), paper
//! case 3 alone vs the traffic scene, side by side in one run.
//!
//! Run: `cargo bench -p riskplan-service --bench moving`

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use glam::DVec2;
use riskplan_service::ocp::{Linearization, OcpProblem};
use riskplan_service::risk_map::{
    MovingRisk, MovingRiskSettings, RiskField, RiskMap, SceneRisk, static_points,
};
use riskplan_service::sqp::{SqpSettings, TwoLevelSolver};

#[path = "common/traffic.rs"]
mod traffic;

fn moving(c: &mut Criterion) {
    let traffic::Traffic {
        scenario: s,
        points: pts,
        map,
        moving: mv,
        static_scenario,
        static_map,
    } = traffic::traffic();
    let set = MovingRiskSettings::default();
    eprintln!(
        "cloud: {} points, {} moving objects",
        pts.len(),
        mv.objects().len()
    );
    assert_eq!(mv.objects().len(), 10);
    c.bench_function("moving/build_42k_10_objects", |b| {
        b.iter(|| MovingRisk::from_points(black_box(&pts).iter().copied(), &set))
    });
    c.bench_function("moving/static_points_42k", |b| {
        b.iter(|| {
            static_points(black_box(&pts).iter().copied(), &set)
                .map(|(_, r)| r)
                .sum::<f64>()
        })
    });
    // sample points over the whole area (most far from every moving object, as along a
    // planned path) and at times over the horizon
    let a = s.area;
    let samples: Vec<(DVec2, f64)> = (0..4096)
        .map(|i| {
            let (fx, fy) = (
                (i as f64 * 0.618_034).fract(),
                (i as f64 * 0.754_877).fract(),
            );
            let p = DVec2::new(
                a.x_min + (a.x_max - a.x_min) * fx,
                a.y_min + (a.y_max - a.y_min) * fy,
            );
            (p, 2.5 * (i as f64 / 4096.0))
        })
        .collect();
    c.bench_function("moving/eval_4096_static", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for &(p, _) in black_box(&samples) {
                let (v, g) = map.value_gradient(p);
                acc += v + g.x;
            }
            acc
        })
    });
    c.bench_function("moving/eval_4096_static_plus_moving", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for &(p, t) in black_box(&samples) {
                let (v, g) = map.value_gradient(p);
                let (vm, gm) = mv.value_gradient(p, t);
                acc += v + g.x + vm + gm.x;
            }
            acc
        })
    });
    // a J1 sample as the OCP evaluates it: the moving risk at the ego's 4 body points
    // (rear axle to front bumper, 3.6 m), all objects at each point, or culled once per
    // sample (`MovingRisk::near` of the disc spanning the body, as `crate::ocp` does)
    let body = [0.0, 1.2, 2.4, 3.6];
    let heading: Vec<DVec2> = (0..samples.len())
        .map(|i| DVec2::from_angle(i as f64 * 2.399_963))
        .collect();
    c.bench_function("moving/body_4096x4_moving_full", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for (&(p, t), &e) in black_box(&samples).iter().zip(&heading) {
                for d in body {
                    let (vm, gm) = mv.value_gradient(p + e * d, t);
                    acc += vm + gm.x;
                }
            }
            acc
        })
    });
    c.bench_function("moving/body_4096x4_moving_culled", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for (&(p, t), &e) in black_box(&samples).iter().zip(&heading) {
                let near = mv.near(p + e * 1.8, 1.8, t);
                for d in body {
                    let (vm, gm) = mv.value_gradient_near(near, p + e * d, t);
                    acc += vm + gm.x;
                }
            }
            acc
        })
    });
    let p = OcpProblem::from_scenario(&s).expect("problem");
    let w = p.rollout(&p.x0, [0.0, 0.05]);
    let mut lin = Linearization::default();
    c.bench_function("moving/linearize_n50_static", |b| {
        b.iter(|| p.linearize(black_box(&w), &map, &mut lin))
    });
    let scene = SceneRisk::new(&map, Some(&mv), 0.0);
    c.bench_function("moving/linearize_n50_static_plus_moving", |b| {
        b.iter(|| p.linearize(black_box(&w), &scene, &mut lin))
    });
    // one line-search trial of the SQP (simulation, J1 and J2, no derivatives)
    let mut ws = w.clone();
    c.bench_function("moving/simulate_evaluate_n50_static", |b| {
        b.iter(|| p.simulate_evaluate(&p.x0, black_box(&mut ws), &map))
    });
    c.bench_function("moving/simulate_evaluate_n50_static_plus_moving", |b| {
        b.iter(|| p.simulate_evaluate(&p.x0, black_box(&mut ws), &scene))
    });
    // the static case: paper case 3 alone (its own cloud and map)
    let ps = OcpProblem::from_scenario(&static_scenario).expect("problem");
    let cases = [
        ("static", &ps, &static_map, None),
        ("moving", &p, &map, Some(&mv)),
    ];
    for (name, p, map, moving) in cases {
        let x0 = p.x0;
        let mut solver = TwoLevelSolver::new(p, SqpSettings::default()).expect("solver");
        c.bench_function(&format!("moving/solve_cold_n50_{name}"), |b| {
            b.iter(|| solver.solve(&SceneRisk::new(map, moving, 0.0), black_box(x0)))
        });
        c.bench_function(&format!("moving/solve_warm_n50_{name}"), |b| {
            b.iter_custom(|iters| warm_cycles(&mut solver, map, moving, x0, iters))
        });
    }
}

/// `iters` warm cycles of a closed loop: each starts from the last plan's state at
/// `DT` (the prediction of the moving objects one step older), shifted warm start;
/// a cold solve (not timed) every 10 cycles brings the ego back to `x0`.
fn warm_cycles(
    solver: &mut TwoLevelSolver,
    map: &RiskMap,
    moving: Option<&MovingRisk>,
    x0: [f64; 5],
    iters: u64,
) -> Duration {
    const DT: f64 = 0.05;
    let mut total = Duration::ZERO;
    let mut x = x0;
    let mut age = 0.0;
    for i in 0..iters {
        if i % 10 == 0 {
            (x, age) = (x0, 0.0);
            let r = solver.solve(&SceneRisk::new(map, moving, age), x);
            x = r.steering.states.get(1).copied().unwrap_or(x0);
            age += DT;
        }
        solver.shift(DT);
        let t = Instant::now();
        let r = solver.solve_warm(&SceneRisk::new(map, moving, age), black_box(x));
        total += t.elapsed();
        x = r.steering.states.get(1).copied().unwrap_or(x0);
        age += DT;
    }
    total
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .sample_size(20)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    targets = moving
}
criterion_main!(benches);
