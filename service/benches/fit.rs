//! Benchmark of the risk-map fit (issue 2, "Performance"): paper case 1 over its
//! 60 m x 44 m area, 0.25 m points (about 42,000) and 0.125 m points (4x), objects
//! inflated by 0.9 m; 1 m knots (the scale, 2,961 coefficients) and the
//! default 0.5 m knots (11,193 coefficients).
//!
//! Measured: assembly alone; cold fit (assembly included, c = 0); warm refit after
//! the truck moved 0.3 m (new points, assembly included, warm start from the old
//! solution); for each method at the same KKT tolerance. The paper's fixed-point
//! iteration is too slow for criterion and is timed manually in the same run; the
//! ratio fixed point / default is printed at the end.
//!
//! Run: `cargo bench -p riskplan-service --bench fit`

use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use glam::DVec2;
use riskplan_service::risk_map::{FitMethod, FitResult, FitSettings, RiskMapFitter};
use riskplan_types::cloud::{PointSettings, generate_points};
use riskplan_types::geometry::Shape;
use riskplan_types::scenario::{Scenario, paper_case};

const INFLATE: f64 = 0.9;
const TOL: f64 = 1e-6;

/// The KKT tolerance of the run (`FIT_BENCH_TOL` overrides [`TOL`]).
fn tol() -> f64 {
    std::env::var("FIT_BENCH_TOL")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(TOL)
}

struct Case {
    label: String,
    knots: f64,
    points: Vec<(DVec2, f64)>,
    moved: Vec<(DVec2, f64)>,
}

fn cloud(s: &Scenario, spacing: f64) -> Vec<(DVec2, f64)> {
    let ps = PointSettings {
        spacing,
        inflate: INFLATE,
        ..PointSettings::default()
    };
    generate_points(s, &ps)
        .expect("paper case points")
        .points
        .iter()
        .map(|p| (p.pos, p.risk))
        .collect()
}

fn cases() -> Vec<Case> {
    let s = paper_case(1).expect("paper case 1");
    let mut moved = s.clone();
    for o in moved.objects.iter_mut().filter(|o| o.class == "truck") {
        if let Shape::Rect { center, .. } = &mut o.shape {
            center[0] += 0.3;
        }
    }
    let mut out = Vec::new();
    for knots in [1.0, 0.5] {
        for (spacing, name) in [(0.25, "42k"), (0.125, "169k")] {
            out.push(Case {
                label: format!("knots{knots}m/{name}"),
                knots,
                points: cloud(&s, spacing),
                moved: cloud(&moved, spacing),
            });
        }
    }
    out
}

fn settings(knots: f64, method: FitMethod) -> FitSettings {
    FitSettings::builder()
        .knot_spacing(knots)
        .method(method)
        .kkt_tolerance(tol())
        .max_iterations(10_000_000)
        .max_time(120.0)
        .build()
        .expect("valid settings")
}

fn fitter(case: &Case, method: FitMethod) -> RiskMapFitter {
    let s = paper_case(1).expect("paper case 1");
    RiskMapFitter::for_area(s.area, settings(case.knots, method)).expect("fitter")
}

/// The solution of the unmoved scene (warm start of the refit).
fn base_solution(case: &Case) -> Vec<f64> {
    let mut f = fitter(case, FitMethod::ProjectedNewton);
    let mut c = vec![0.0; f.num_coefficients()];
    f.fit(case.points.iter().copied(), &mut c);
    c
}

fn bench(c: &mut Criterion) {
    let mut cases = cases();
    if std::env::var_os("FIT_BENCH_FIRST_ONLY").is_some() {
        cases.truncate(1);
    }
    if std::env::var_os("FIT_BENCH_SUMMARY_ONLY").is_some() {
        fixed_point_and_summary(&cases);
        return;
    }
    let methods = [FitMethod::ProjectedNewton, FitMethod::AcceleratedGradient];
    {
        let mut g = c.benchmark_group("fit/assembly");
        for case in &cases {
            let mut f = fitter(case, FitMethod::ProjectedNewton);
            g.bench_function(BenchmarkId::from_parameter(&case.label), |b| {
                b.iter(|| f.assemble(case.points.iter().copied()))
            });
        }
        g.finish();
    }
    for (kind, warm) in [("cold", false), ("warm", true)] {
        let mut g = c.benchmark_group(format!("fit/{kind}"));
        for case in &cases {
            let start = base_solution(case);
            let data = if warm { &case.moved } else { &case.points };
            for method in methods {
                let mut f = fitter(case, method);
                let mut coeffs = vec![0.0; f.num_coefficients()];
                let reset = |c: &mut Vec<f64>| {
                    if warm {
                        c.copy_from_slice(&start)
                    } else {
                        c.fill(0.0)
                    }
                };
                g.bench_function(BenchmarkId::new(method.to_string(), &case.label), |b| {
                    b.iter(|| {
                        reset(&mut coeffs);
                        f.fit(data.iter().copied(), &mut coeffs)
                    })
                });
            }
        }
        g.finish();
    }
    if std::env::var_os("FIT_BENCH_NO_SUMMARY").is_none() {
        fixed_point_and_summary(&cases);
    }
}

/// Median wall time of `runs` fits, median solve time (s) and the last result.
fn time_runs(
    f: &mut RiskMapFitter,
    data: &[(DVec2, f64)],
    start: &[f64],
    runs: usize,
) -> (Duration, f64, FitResult) {
    let mut times = Vec::new();
    let mut solves = Vec::new();
    let mut last = None;
    let mut c = start.to_vec();
    for _ in 0..runs {
        c.copy_from_slice(start);
        let t = Instant::now();
        let r = f.fit(data.iter().copied(), &mut c);
        times.push(t.elapsed());
        solves.push(r.solve_time);
        last = Some(r);
    }
    times.sort();
    solves.sort_by(f64::total_cmp);
    (
        times[times.len() / 2],
        solves[solves.len() / 2],
        last.expect("at least one run"),
    )
}

fn fixed_point_and_summary(cases: &[Case]) {
    println!(
        "\nfit summary (KKT tolerance {:e}; times are medians of manual runs):",
        tol()
    );
    println!(
        "{:5} {:17} {:21} {:>9} {:>9} {:>7} {:>7} {:>13} {:>9} {:>8} {:>8}",
        "kind",
        "case",
        "method",
        "fit ms",
        "solve ms",
        "iters",
        "cg",
        "objective",
        "kkt",
        "FP/fit",
        "FP/solve"
    );
    for case in cases {
        let zero = vec![0.0; fitter(case, FitMethod::FixedPoint).num_coefficients()];
        let base = base_solution(case);
        for (kind, start, data) in [("cold", &zero, &case.points), ("warm", &base, &case.moved)] {
            let mut fp = fitter(case, FitMethod::FixedPoint);
            let runs = if case.knots < 1.0 { 1 } else { 3 };
            let (t_fp, s_fp, r_fp) = time_runs(&mut fp, data, start, runs);
            for method in [FitMethod::ProjectedNewton, FitMethod::AcceleratedGradient] {
                let mut f = fitter(case, method);
                let (t, st, r) = time_runs(&mut f, data, start, 11);
                println!(
                    "{kind:5} {:17} {:21} {:9.3} {:9.3} {:7} {:7} {:13.4} {:9.2e} {:8.1} {:8.1}",
                    case.label,
                    method.to_string(),
                    t.as_secs_f64() * 1e3,
                    st * 1e3,
                    r.iterations,
                    r.cg_iterations,
                    r.objective,
                    r.kkt_residual,
                    t_fp.as_secs_f64() / t.as_secs_f64(),
                    s_fp / st
                );
            }
            println!(
                "{kind:5} {:17} {:21} {:9.3} {:9.3} {:7} {:7} {:13.4} {:9.2e} {:>8} {:>8} ({:?}, {} run(s))",
                case.label,
                "fixed_point",
                t_fp.as_secs_f64() * 1e3,
                s_fp * 1e3,
                r_fp.iterations,
                0,
                r_fp.objective,
                r_fp.kkt_residual,
                "1.0",
                "1.0",
                r_fp.status,
                runs
            );
        }
    }
}

fn config() -> Criterion {
    Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(1))
}

criterion_group! {
    name = benches;
    config = config();
    targets = bench
}
criterion_main!(benches);
