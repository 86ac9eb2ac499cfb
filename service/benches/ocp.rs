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
    FitSettings, RECOMMENDED_INFLATE_PER_EGO_WIDTH, RiskField, RiskMap, fit_risk_map,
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

/// This thread's CPU time (s) from `CLOCK_THREAD_CPUTIME_ID`, which includes the
/// running slice (schedstat advances at the scheduler's accounting points only).
fn thread_cpu_precise() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid out pointer to a timespec
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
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

/// The criterion filter given on the command line (`cargo bench --bench ocp -- FILTER`),
/// so the untimed summary passes of benches that are filtered out are skipped too.
fn filter() -> Option<String> {
    std::env::args()
        .skip(1)
        .find(|a| !a.starts_with('-') && a != "ocp")
}

fn wants(name: &str) -> bool {
    filter().is_none_or(|f| name.contains(&f))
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
                let name = format!("cold/{kn}/case{n}/N{intervals}");
                let warm_name = format!("warm_cycle/{kn}/case{n}/N{intervals}");
                if !(wants(&name) || intervals == 50 && wants(&warm_name)) {
                    continue;
                }
                let mut solver = TwoLevelSolver::new(&p, base.clone()).expect("solver");
                let first = solver.solve(map, p.x0).result;
                report(&name, &first);
                if wants(&name) {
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
                }
                if intervals != 50 || !wants(&warm_name) {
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
                let name = warm_name;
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
    changed_map_benches(&mut g, &cases, &mut rows);
    g.finish();
    summary(&rows);
    closed_loop_summary(&cases);
}

/// A risk field that counts its evaluations (value only / with derivatives): a
/// load-independent measure of the risk-map work of a solve.
struct Counting<'a> {
    map: &'a RiskMap,
    values: std::cell::Cell<u64>,
    derivs: std::cell::Cell<u64>,
}

impl RiskField for Counting<'_> {
    fn risk(&self, p: glam::DVec2) -> f64 {
        self.values.set(self.values.get() + 1);
        self.map.risk(p)
    }
    fn eval(&self, p: glam::DVec2) -> riskplan_service::risk_map::RiskEval {
        self.derivs.set(self.derivs.get() + 1);
        self.map.eval(p)
    }
}

/// The map of `s` at time `t` with every object displaced by the bench workload's
/// wobble offset of cycle `k` (within 5 cm, `tools`' `Workload::offset`) and the
/// cloud's jitter seed `1 + k`: what the service refits every cycle.
fn moved_map(s: &Scenario, k: usize, t: f64) -> RiskMap {
    let mut m = s.at_time(t);
    for (i, o) in m.objects.iter_mut().enumerate() {
        let (fi, fk) = (i as f64, k as f64);
        let r = 0.05 * (0.5 + 0.5 * (1.3 * fk + 2.1 * fi).sin().abs());
        o.shape = o
            .shape
            .translated(r * glam::DVec2::from_angle(2.399_963 * fk + 0.7 * fi));
    }
    let set = PointSettings::default()
        .inflate(RECOMMENDED_INFLATE_PER_EGO_WIDTH * s.vehicle.width)
        .seed(1 + k as u64);
    let cloud = generate_points(&m, &set).expect("points");
    fit_risk_map(
        m.area,
        cloud.points.iter().map(|p| (p.pos, p.risk)),
        &FitSettings::default(),
    )
    .expect("fit")
    .0
}

/// The warm-cycle settings of the changed-map benches, all with the bench's 50 ms budget:
/// the defaults; the defaults without the warm termination tests (`warm_tol_j1 =
/// warm_tol_j2 = 0`, the behaviour before them); one SQP iteration per level
/// (real-time iteration).
fn warm_variants() -> Vec<(&'static str, SqpSettings)> {
    let base = SqpSettings::default();
    vec![
        (
            "default",
            SqpSettings {
                max_duration: Some(0.05),
                ..base.clone()
            },
        ),
        (
            "exact",
            SqpSettings {
                warm_tol_j1: 0.0,
                warm_tol_j2: 0.0,
                max_duration: Some(0.05),
                ..base.clone()
            },
        ),
        (
            "rti",
            SqpSettings {
                warm_max_iterations: 1,
                max_duration: Some(0.05),
                ..base
            },
        ),
    ]
}

/// `warm_changed/{default,rti}/caseN/N50`: shift the converged cold solution by 0.1 s and
/// warm re-solve from the state the plan predicts on a map refitted from a new cloud with
/// every object moved by up to 5 cm (a closed-loop cycle of the latency bench, the fit
/// excluded).
fn changed_map_benches(
    g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    cases: &[(u8, Scenario, RiskMap)],
    rows: &mut Vec<Row>,
) {
    for (vname, set) in warm_variants() {
        for (n, s, map) in cases {
            let name = format!("warm_changed/{vname}/case{n}/N50");
            if !wants(&name) {
                continue;
            }
            let p = OcpProblem::from_scenario(s).expect("problem");
            let moved = moved_map(s, 1, 0.1);
            let mut solver = TwoLevelSolver::new(&p, SqpSettings::default()).expect("solver");
            let cold = solver.solve(map, p.x0);
            assert_eq!(cold.result.status, [SolveStatus::Converged; 2]);
            solver.set_settings(set.clone()).expect("settings");
            let snap = solver.snapshot();
            let k = (0.1 / p.h()).round() as usize;
            let x1 = cold.steering.states[k];
            solver.shift(0.1);
            let first = solver.solve_warm(&moved, x1).result;
            report(&name, &first);
            let (w, cpu) = wall_cpu(41, || {
                solver.restore(&snap);
                solver.shift(0.1);
                black_box(solver.solve_warm(&moved, x1));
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
                    black_box(solver.solve_warm(&moved, x1))
                })
            });
        }
    }
}

/// Untimed by criterion: 20 closed-loop cycles of 0.1 s per case and warm variant (the
/// ego drives the steering plan, a new map every cycle as in [`moved_map`]), repeated
/// `OCP_CL_REPS` (3) times from the same cold solution; prints per-cycle SQP iterations and the
/// distribution of the cycle's wall time and the mean thread CPU time.
fn closed_loop_summary(cases: &[(u8, Scenario, RiskMap)]) {
    const CYCLES: usize = 20;
    // OCP_CL_REPS: repetitions of the 20 cycles (default 3); the difference of
    // `perf stat -e instructions:u` between two values gives instructions per cycle
    let reps: usize = std::env::var("OCP_CL_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3)
        .max(1);
    for (n, s, map) in cases {
        let vars: Vec<_> = warm_variants()
            .into_iter()
            .filter(|(v, _)| wants(&format!("closed_loop/{v}/case{n}/")))
            .collect();
        if vars.is_empty() {
            continue;
        }
        let p = OcpProblem::from_scenario(s).expect("problem");
        let maps: Vec<RiskMap> = (1..=CYCLES)
            .map(|k| moved_map(s, k, 0.1 * k as f64))
            .collect();
        for (vname, set) in vars {
            let mut solver = TwoLevelSolver::new(&p, SqpSettings::default()).expect("solver");
            let cold = solver.solve(map, p.x0);
            solver.set_settings(set.clone()).expect("settings");
            let snap = solver.snapshot();
            let mut walls = Vec::new();
            // per cycle: the least wall time and QP time over the repetitions (the
            // cycles are deterministic, so the minimum is robust against a busy machine)
            let mut least = [f64::INFINITY; CYCLES];
            let mut least_qp = [f64::INFINITY; CYCLES];
            let mut least_cpu = [f64::INFINITY; CYCLES];
            let mut cpu = 0.0;
            let mut its = Vec::new();
            let mut ipm = 0;
            let (mut trials, mut lins) = (0, 0);
            let mut worst_excess: f64 = f64::NEG_INFINITY;
            let mut warm_stops = 0;
            let mut evals = [0u64; 2];
            let (mut sum_j1s, mut sum_j2) = (0.0, 0.0);
            let mut statuses = std::collections::BTreeMap::<String, usize>::new();
            for rep in 0..reps {
                solver.restore(&snap);
                let mut r = cold.clone();
                let mut x = p.x0;
                for (ci, m) in maps.iter().enumerate() {
                    x = r.steering.drive(&p.model, &x, 0.1);
                    let c0 = thread_cpu();
                    let p0 = thread_cpu_precise();
                    let t0 = std::time::Instant::now();
                    solver.shift(0.1);
                    if rep == 0 {
                        // first repetition: count the risk-map evaluations (a
                        // counter increment per call, ~1 ns against 50-150 ns)
                        let cm = Counting {
                            map: m,
                            values: 0.into(),
                            derivs: 0.into(),
                        };
                        r = solver.solve_warm(&cm, x);
                        evals[0] += cm.values.get();
                        evals[1] += cm.derivs.get();
                    } else {
                        r = solver.solve_warm(m, x);
                    }
                    let wall = t0.elapsed().as_secs_f64() * 1e3;
                    walls.push(wall);
                    least[ci] = least[ci].min(wall);
                    least_qp[ci] = least_qp[ci].min(r.result.qp_time * 1e3);
                    least_cpu[ci] = least_cpu[ci].min((thread_cpu_precise() - p0) * 1e3);
                    cpu += thread_cpu() - c0;
                    let res = &r.result;
                    if rep == 0 {
                        its.push(res.iterations);
                        ipm += res.qp_iterations;
                        trials += res.trials;
                        lins += res.linearizations;
                        worst_excess = worst_excess.max(res.j1 - res.j1_star - res.epsilon);
                        *statuses.entry(format!("{:?}", res.status)).or_default() += 1;
                        warm_stops += res.warm_stops.iter().filter(|&&b| b).count();
                        sum_j1s += res.j1_star;
                        sum_j2 += res.j2;
                    }
                }
            }
            let nc = walls.len();
            walls.sort_by(f64::total_cmp);
            let q = |f: f64| walls[((nc - 1) as f64 * f).round() as usize];
            eprintln!(
                "closed_loop/{vname}/case{n}/N50: least over the repetitions, mean over the cycles: wall {:.3} ms, cpu {:.3} ms, qp {:.3} ms",
                least.iter().sum::<f64>() / CYCLES as f64,
                least_cpu.iter().sum::<f64>() / CYCLES as f64,
                least_qp.iter().sum::<f64>() / CYCLES as f64
            );
            eprintln!(
                "closed_loop/{vname}/case{n}/N50: {CYCLES} cycles x {reps}: wall p50 {:.2} p90 {:.2} p99 {:.2} max {:.2} ms, mean cpu {:.2} ms; \
                 SQP its {:?}, IPM its per cycle {:.1}, line-search trials {:.2} and linearisations {:.2} per cycle, max J1 - J1* - eps {:.2e}, statuses {:?}, warm stops {}, mean J1* {:.5e} mean J2 {:.5e}; risk-map evaluations per cycle: {} value, {} with derivatives",
                q(0.5),
                q(0.9),
                q(0.99),
                walls[nc - 1],
                cpu * 1e3 / nc as f64,
                its,
                ipm as f64 / CYCLES as f64,
                trials as f64 / CYCLES as f64,
                lins as f64 / CYCLES as f64,
                worst_excess,
                statuses,
                warm_stops,
                sum_j1s / CYCLES as f64,
                sum_j2 / CYCLES as f64,
                evals[0] / CYCLES as u64,
                evals[1] / CYCLES as u64
            );
        }
    }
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
