//! Two-level OCP benchmarks on the paper cases (risk map fitted once, outside the
//! timing): cold solves (seeding included) at N = 50 and N = 100, and warm cycles
//! (shift by 0.1 s, then one budgeted warm re-solve of both levels) at N = 50, each
//! with both subproblem solvers (`riccati`, `clarabel`) in the same run. Ends with a
//! summary of median wall and thread-CPU times, the QP / sensitivities / risk split and
//! the Riccati : clarabel CPU ratio.
//!
//! Run: `cargo bench -p riskplan-service --bench ocp`

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use riskplan_service::ocp::OcpProblem;
use riskplan_service::risk_map::{
    FitSettings, RECOMMENDED_INFLATE_PER_EGO_WIDTH, RiskMap, fit_risk_map,
};
use riskplan_service::sqp::{QpSolverKind, SolveStatus, SqpSettings, TwoLevelSolver};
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
        "{name}: status {:?} iterations {:?} total {} (ipm {}) | total {:.2} ms, qp {:.2} ms, sens {:.2} ms, risk {:.2} ms",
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

/// Median wall and mean thread-CPU milliseconds of `reps` runs of `f` (CPU time excludes
/// waiting for a core, so it is the load-independent figure on a busy machine; the
/// mean over all runs, because this kernel's schedstat advances in 4 ms ticks).
fn wall_cpu(reps: usize, mut f: impl FnMut()) -> (f64, f64) {
    let mut wall = Vec::new();
    let c0 = thread_cpu();
    for _ in 0..reps {
        let t = std::time::Instant::now();
        f();
        wall.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let cpu = (thread_cpu() - c0) * 1e3 / reps as f64;
    wall.sort_by(f64::total_cmp);
    (wall[wall.len() / 2], cpu)
}

/// One row of the end-of-run summary: bench name, median wall and thread-CPU ms, and the
/// QP split of one solve (qp / sens / risk / total ms, interior-point iterations).
struct Row {
    name: String,
    wall: f64,
    cpu: f64,
    split: [f64; 4],
    qp_its: usize,
}

fn split(r: &riskplan_service::sqp::SqpResult) -> ([f64; 4], usize) {
    (
        [
            r.qp_time * 1e3,
            r.sens_time * 1e3,
            r.risk_time * 1e3,
            r.total_time * 1e3,
        ],
        r.qp_iterations,
    )
}

fn kind_name(k: QpSolverKind) -> &'static str {
    match k {
        QpSolverKind::Riccati => "riccati",
        QpSolverKind::Clarabel => "clarabel",
    }
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("ocp");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));
    let mut rows: Vec<Row> = Vec::new();
    let cases: Vec<(u8, Scenario, RiskMap)> = (1..=3u8)
        .map(|n| {
            let (s, m) = fitted(n);
            (n, s, m)
        })
        .collect();
    for kind in [QpSolverKind::Riccati, QpSolverKind::Clarabel] {
        let kn = kind_name(kind);
        let base = SqpSettings::builder()
            .qp_solver(kind)
            .build()
            .expect("settings");
        for (n, s, map) in &cases {
            let (n, map) = (*n, map);
            for intervals in [50usize, 100] {
                let mut p = OcpProblem::from_scenario(s).expect("problem");
                p.set_intervals(intervals).expect("N");
                let mut solver = TwoLevelSolver::new(&p, base.clone()).expect("solver");
                let first = solver.solve(map, p.x0).result;
                let name = format!("cold/{kn}/case{n}/N{intervals}");
                report(&name, &first);
                let (w, cpu) = wall_cpu(5, || {
                    black_box(solver.solve(map, p.x0));
                });
                eprintln!("{name}: 5 runs: median wall {w:.1} ms, mean cpu {cpu:.1} ms");
                let (sp, its) = split(&first);
                rows.push(Row {
                    name: name.clone(),
                    wall: w,
                    cpu,
                    split: sp,
                    qp_its: its,
                });
                g.bench_function(name, |b| b.iter(|| black_box(solver.solve(map, p.x0))));
                if intervals != 50 {
                    continue;
                }
                // warm cycle: shift by 0.1 s, re-solve from the state the plan predicts;
                // the cold solve runs to convergence (no time budget), the warm
                // settings (one SQP iteration per level, 50 ms budget) apply from the
                // cycle on
                let warm_set = SqpSettings {
                    warm_max_iterations: 1,
                    max_duration: Some(0.05),
                    ..base.clone()
                };
                let mut solver = TwoLevelSolver::new(&p, base.clone()).expect("solver");
                let cold = solver.solve(map, p.x0);
                assert_eq!(cold.result.status, [SolveStatus::Converged; 2]);
                solver.set_settings(warm_set).expect("settings");
                let snap = solver.snapshot();
                let k = (0.1 / p.h()).round() as usize;
                let x1 = cold.steering.states[k];
                solver.shift(0.1);
                let first = solver.solve_warm(map, x1).result;
                let name = format!("warm_cycle/{kn}/case{n}/N{intervals}");
                report(&name, &first);
                let (w, cpu) = wall_cpu(41, || {
                    solver.restore(&snap);
                    solver.shift(0.1);
                    black_box(solver.solve_warm(map, x1));
                });
                eprintln!("{name}: 41 runs: median wall {w:.2} ms, mean cpu {cpu:.2} ms");
                let (sp, its) = split(&first);
                rows.push(Row {
                    name: name.clone(),
                    wall: w,
                    cpu,
                    split: sp,
                    qp_its: its,
                });
                g.bench_function(name, |b| {
                    b.iter(|| {
                        solver.restore(&snap);
                        solver.shift(0.1);
                        black_box(solver.solve_warm(map, x1))
                    })
                });
            }
        }
    }
    g.finish();
    summary(&rows);
}

/// Prints the summary table: medians of wall and thread CPU time per bench, the QP /
/// sensitivities / risk split of one solve, and the Riccati : clarabel CPU ratio.
fn summary(rows: &[Row]) {
    eprintln!(
        "\nsummary (ms; wall = median, cpu = mean thread CPU of 5 cold / 41 warm runs; split of one solve: qp / sens / risk / total ms; IPM iterations)"
    );
    eprintln!(
        "{:<32} {:>9} {:>9} {:>30} {:>6} {:>18}",
        "bench", "wall", "cpu", "qp/sens/risk/total", "ipm", "cpu riccati:clar"
    );
    for r in rows {
        let other = r.name.replace("/riccati/", "/clarabel/");
        let ratio = if other != r.name {
            rows.iter()
                .find(|o| o.name == other)
                .map(|o| format!("{:.3}", r.cpu / o.cpu))
                .unwrap_or_default()
        } else {
            String::new()
        };
        eprintln!(
            "{:<32} {:>9.2} {:>9.2} {:>30} {:>6} {:>18}",
            r.name,
            r.wall,
            r.cpu,
            format!(
                "{:.2}/{:.2}/{:.2}/{:.2}",
                r.split[0], r.split[1], r.split[2], r.split[3]
            ),
            r.qp_its,
            ratio
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
