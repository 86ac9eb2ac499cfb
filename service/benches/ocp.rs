//! Two-level OCP benchmarks on the paper cases (risk map fitted once, outside the
//! timing): cold solves (seeding included) at N = 50 and N = 100, and warm cycles
//! (shift by 0.1 s, then one budgeted warm re-solve of both levels) at N = 50.
//!
//! Run: `cargo bench -p riskplan-service --bench ocp`

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use riskplan_service::ocp::OcpProblem;
use riskplan_service::risk_map::{
    FitSettings, RECOMMENDED_INFLATE_PER_EGO_WIDTH, RiskMap, fit_risk_map,
};
use riskplan_service::sqp::{SolveStatus, SqpSettings, TwoLevelSolver};
use riskplan_types::cloud::{PointSettings, generate_points};
use riskplan_types::scenario::{Scenario, paper_case};

fn fitted(n: u8) -> (Scenario, RiskMap) {
    let s = paper_case(n).expect("paper case");
    let set = PointSettings::default().inflate(RECOMMENDED_INFLATE_PER_EGO_WIDTH * s.vehicle.width);
    let cloud = generate_points(&s, &set).expect("points");
    let (map, _) = fit_risk_map(
        s.area,
        cloud.points.iter().map(|p| (p.pos, p.risk)),
        &FitSettings::default(),
    )
    .expect("fit");
    (s, map)
}

fn report(name: &str, r: &riskplan_service::sqp::SqpResult) {
    eprintln!(
        "{name}: status {:?} iterations {:?} total {} (clarabel {}) | total {:.2} ms, qp {:.2} ms, sens {:.2} ms, risk {:.2} ms",
        r.status,
        r.iterations,
        r.total_iterations,
        r.qp_iterations,
        r.total_time * 1e3,
        r.qp_time * 1e3,
        r.sens_time * 1e3,
        r.risk_time * 1e3
    );
}

/// CPU time of this thread in seconds (`/proc/thread-self/schedstat`, ns), 0 if unknown.
fn thread_cpu() -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<f64>().ok())
        .map_or(0.0, |ns| ns * 1e-9)
}

/// Median wall and CPU milliseconds of `reps` runs of `f` (CPU time excludes waiting
/// for a core, so it is the load-independent figure on a busy machine).
fn wall_cpu(reps: usize, mut f: impl FnMut()) -> (f64, f64) {
    let (mut wall, mut cpu) = (Vec::new(), Vec::new());
    for _ in 0..reps {
        let (t, c) = (std::time::Instant::now(), thread_cpu());
        f();
        cpu.push((thread_cpu() - c) * 1e3);
        wall.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let med = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    (med(&mut wall), med(&mut cpu))
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("ocp");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));
    for n in 1..=3u8 {
        let (s, map) = fitted(n);
        for intervals in [50usize, 100] {
            let mut p = OcpProblem::from_scenario(&s).expect("problem");
            p.set_intervals(intervals).expect("N");
            let mut solver = TwoLevelSolver::new(&p, SqpSettings::default()).expect("solver");
            report(
                &format!("case {n} N={intervals} cold"),
                &solver.solve(&map, p.x0).result,
            );
            let (w, cpu) = wall_cpu(5, || {
                black_box(solver.solve(&map, p.x0));
            });
            eprintln!("case {n} N={intervals} cold: median of 5: wall {w:.1} ms, cpu {cpu:.1} ms");
            g.bench_function(format!("cold/case{n}/N{intervals}"), |b| {
                b.iter(|| black_box(solver.solve(&map, p.x0)))
            });
            if intervals == 50 {
                // the same solve with exact subproblems throughout (before the inexact SQP)
                let exact = SqpSettings::builder()
                    .qp_tol_loose(SqpSettings::default().qp_tol)
                    .build()
                    .expect("settings");
                let mut solver = TwoLevelSolver::new(&p, exact).expect("solver");
                report(
                    &format!("case {n} N={intervals} cold exact-QP"),
                    &solver.solve(&map, p.x0).result,
                );
                let (w, cpu) = wall_cpu(5, || {
                    black_box(solver.solve(&map, p.x0));
                });
                eprintln!(
                    "case {n} N={intervals} cold exact-QP: median of 5: wall {w:.1} ms, cpu {cpu:.1} ms"
                );
                g.bench_function(format!("cold_exact_qp/case{n}/N{intervals}"), |b| {
                    b.iter(|| black_box(solver.solve(&map, p.x0)))
                });
            }
            if intervals != 50 {
                continue;
            }
            // warm cycle: shift by 0.1 s, re-solve from the state the plan predicts
            let warm_set = SqpSettings::builder()
                .warm_max_iterations(1)
                .max_duration(Some(0.05))
                .build()
                .expect("settings");
            // the cold solve runs to convergence (no time budget); the warm settings
            // apply from the cycle on
            let mut solver = TwoLevelSolver::new(&p, SqpSettings::default()).expect("solver");
            let cold = solver.solve(&map, p.x0);
            assert_eq!(cold.result.status, [SolveStatus::Converged; 2]);
            solver.set_settings(warm_set).expect("settings");
            let snap = solver.snapshot();
            let k = (0.1 / p.h()).round() as usize;
            let x1 = cold.steering.states[k];
            solver.shift(0.1);
            report(
                &format!("case {n} warm cycle"),
                &solver.solve_warm(&map, x1).result,
            );
            let (w, cpu) = wall_cpu(21, || {
                solver.restore(&snap);
                solver.shift(0.1);
                black_box(solver.solve_warm(&map, x1));
            });
            eprintln!("case {n} warm cycle: median of 21: wall {w:.2} ms, cpu {cpu:.2} ms");
            g.bench_function(format!("warm_cycle/case{n}/N{intervals}"), |b| {
                b.iter(|| {
                    solver.restore(&snap);
                    solver.shift(0.1);
                    black_box(solver.solve_warm(&map, x1))
                })
            });
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
