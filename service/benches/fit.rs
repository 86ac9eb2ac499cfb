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
//! Run: `cargo bench -p riskplan-service --bench fit` (`FIT_BENCH_KNOTS=0.5,0.7`: other
//! knot spacings; `FIT_BENCH_42K_ONLY=1`: without the 4x clouds).

use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use glam::DVec2;
use riskplan_service::risk_map::{
    FitMethod, FitPreconditioner, FitResult, FitSettings, RiskMapFitter,
};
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
    // `FIT_BENCH_KNOTS` (comma separated, m) replaces the knot spacings, e.g. to price
    // a default spacing against the fidelity table.
    let spacings: Vec<f64> = std::env::var("FIT_BENCH_KNOTS")
        .ok()
        .map(|v| v.split(',').filter_map(|k| k.trim().parse().ok()).collect())
        .filter(|v: &Vec<f64>| !v.is_empty())
        .unwrap_or_else(|| vec![1.0, 0.5]);
    let mut out = Vec::new();
    for knots in spacings {
        for (spacing, name) in [(0.25, "42k"), (0.125, "169k")] {
            if name == "169k" && std::env::var_os("FIT_BENCH_42K_ONLY").is_some() {
                continue;
            }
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

/// A method with its options, as compared in the summary.
#[derive(Clone, Copy)]
struct Variant {
    name: &'static str,
    method: FitMethod,
    preconditioner: FitPreconditioner,
    lumped_start: bool,
    single_precision_cg: bool,
}

/// The default (projected Newton, Kronecker preconditioner, f32 products in the CG), the
/// same with f64 products in the CG (the default until session 8), the x-line block
/// Jacobi preconditioner, helper A's first projected Newton (Jacobi, cold start at 0),
/// FISTA.
const VARIANTS: [Variant; 5] = [
    Variant {
        name: "projected_newton",
        method: FitMethod::ProjectedNewton,
        preconditioner: FitPreconditioner::Kronecker,
        lumped_start: true,
        single_precision_cg: true,
    },
    Variant {
        name: "newton_f64_cg",
        method: FitMethod::ProjectedNewton,
        preconditioner: FitPreconditioner::Kronecker,
        lumped_start: true,
        single_precision_cg: false,
    },
    Variant {
        name: "newton_line_block",
        method: FitMethod::ProjectedNewton,
        preconditioner: FitPreconditioner::LineBlock,
        lumped_start: true,
        single_precision_cg: true,
    },
    Variant {
        name: "newton_jacobi_zero",
        method: FitMethod::ProjectedNewton,
        preconditioner: FitPreconditioner::Jacobi,
        lumped_start: false,
        single_precision_cg: true,
    },
    Variant {
        name: "accelerated_gradient",
        method: FitMethod::AcceleratedGradient,
        preconditioner: FitPreconditioner::LineBlock,
        lumped_start: true,
        single_precision_cg: true,
    },
];

const FIXED_POINT: Variant = Variant {
    name: "fixed_point",
    method: FitMethod::FixedPoint,
    preconditioner: FitPreconditioner::LineBlock,
    lumped_start: true,
    single_precision_cg: false,
};

fn settings(knots: f64, v: Variant) -> FitSettings {
    FitSettings::builder()
        .knot_spacing(knots)
        .method(v.method)
        .preconditioner(v.preconditioner)
        .lumped_start(v.lumped_start)
        .single_precision_cg(v.single_precision_cg)
        .kkt_tolerance(tol())
        .max_iterations(10_000_000)
        .max_time(120.0)
        .build()
        .expect("valid settings")
}

fn fitter(case: &Case, v: Variant) -> RiskMapFitter {
    let s = paper_case(1).expect("paper case 1");
    RiskMapFitter::for_area(s.area, settings(case.knots, v)).expect("fitter")
}

/// The solution of the unmoved scene (warm start of the refit).
fn base_solution(case: &Case) -> Vec<f64> {
    let mut f = fitter(case, VARIANTS[0]);
    let mut c = vec![0.0; f.num_coefficients()];
    f.fit(case.points.iter().copied(), &mut c);
    c
}

fn bench(c: &mut Criterion) {
    let mut cases = cases();
    if std::env::var_os("FIT_BENCH_FIRST_ONLY").is_some() {
        cases.truncate(1);
    }
    if let Some(n) = std::env::var("FIT_BENCH_SOLVES")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        solves_only(&cases, n);
        return;
    }
    if let Some(n) = std::env::var("FIT_BENCH_ASSEMBLIES")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        assemblies_only(&cases, n);
        return;
    }
    if std::env::var_os("FIT_BENCH_SUMMARY_ONLY").is_some() {
        fixed_point_and_summary(&cases);
        return;
    }
    let methods = VARIANTS;
    {
        let mut g = c.benchmark_group("fit/assembly");
        for case in &cases {
            let mut f = fitter(case, VARIANTS[0]);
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
                g.bench_function(BenchmarkId::new(method.name, &case.label), |b| {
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

/// `FIT_BENCH_SOLVES=n` (for `perf stat -e cycles:u`, robust on a shared machine):
/// assemble once, then `n` solves of case `FIT_BENCH_CASE` (index, default 0), kind
/// `FIT_BENCH_KIND` (`cold` or `warm`, default cold), variant `FIT_BENCH_METHOD`
/// (a variant name or `fixed_point`, default `projected_newton`). Run with n = 0 too
/// and subtract: the setup (points, assembly) is the same.
fn solves_only(cases: &[Case], n: usize) {
    let env = |k: &str| std::env::var(k).ok();
    let case = &cases[env("FIT_BENCH_CASE")
        .and_then(|v| v.parse::<usize>().ok())
        .unwrap_or(0)
        .min(cases.len() - 1)];
    let warm = env("FIT_BENCH_KIND").as_deref() == Some("warm");
    let name = env("FIT_BENCH_METHOD").unwrap_or_else(|| "projected_newton".into());
    let v = VARIANTS
        .into_iter()
        .chain([FIXED_POINT])
        .find(|v| v.name == name)
        .expect("known variant");
    let start = if warm {
        base_solution(case)
    } else {
        vec![0.0; fitter(case, v).num_coefficients()]
    };
    let mut f = fitter(case, v);
    f.assemble(
        if warm { &case.moved } else { &case.points }
            .iter()
            .copied(),
    );
    let mut c = start.clone();
    let mut last = None;
    let mut times = Vec::with_capacity(n);
    for _ in 0..n {
        c.copy_from_slice(&start);
        let r = f.solve(&mut c);
        times.push(r.solve_time * 1e3);
        last = Some(r);
    }
    // The first solves pay the work buffers' page faults: the later ones are the
    // steady state of a long-running fitter.
    if n > 5 {
        let mut later = times[5..].to_vec();
        later.sort_by(f64::total_cmp);
        println!(
            "first solves ms {:.3?}; later: min {:.3} median {:.3} p90 {:.3}",
            &times[..5],
            later[0],
            later[later.len() / 2],
            later[later.len() * 9 / 10]
        );
    }
    if let Some(r) = last {
        println!(
            "{} {} {} x{n}: iterations {} cg {} products {} kkt {:.2e} {:?}",
            case.label,
            if warm { "warm" } else { "cold" },
            v.name,
            r.iterations,
            r.cg_iterations,
            r.products,
            r.kkt_residual,
            r.status
        );
    }
}

/// `FIT_BENCH_ASSEMBLIES=n` (for `perf stat -e cycles:u`, as [`solves_only`]): `n`
/// assemblies of case `FIT_BENCH_CASE` (the moved cloud if `FIT_BENCH_KIND=warm`),
/// with the thread's CPU time per assembly.
fn assemblies_only(cases: &[Case], n: usize) {
    let case = &cases[std::env::var("FIT_BENCH_CASE")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .unwrap_or(0)
        .min(cases.len() - 1)];
    let warm = std::env::var("FIT_BENCH_KIND").ok().as_deref() == Some("warm");
    let data = if warm { &case.moved } else { &case.points };
    let mut f = fitter(case, VARIANTS[0]);
    let (mut times, mut walls) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for _ in 0..n {
        let (c0, t0) = (cpu_ms(), Instant::now());
        f.assemble(data.iter().copied());
        walls.push(t0.elapsed().as_secs_f64() * 1e3);
        times.push(cpu_ms() - c0);
    }
    if n > 0 {
        let [mean, ..] = mean_min_max(&times);
        let [median, lo, _] = stats(walls);
        println!(
            "{} x{n} assemblies: cpu ms mean {mean:.3} ({:.0} ns/pt); wall ms min {lo:.3} \
             median {median:.3}",
            case.label,
            mean * 1e6 / data.len() as f64
        );
    }
}

/// Timings of repeated fits (ms): median, min and max of the wall time of
/// `RiskMapFitter::fit` and of its solve, and the on-CPU time of this thread for the
/// fit, and for the solve and the assembly called apart (no fused start; robust
/// against other processes taking the CPU).
struct Timing {
    fit: [f64; 3],
    solve: [f64; 3],
    cpu_fit: [f64; 3],
    cpu_solve: [f64; 3],
    cpu_assembly: [f64; 3],
    last: FitResult,
}

/// On-CPU time of this thread (ms) from `/proc/thread-self/schedstat` (Linux; NaN
/// elsewhere).
fn cpu_ms() -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<f64>().ok())
        .map_or(f64::NAN, |ns| ns * 1e-6)
}

/// Mean of per-round means (with their min and max): the CPU clock advances in
/// scheduler ticks, so single readings are quantised, their mean is not biased.
fn mean_stats(v: Vec<[f64; 3]>) -> [f64; 3] {
    let m: Vec<f64> = v.iter().map(|t| t[0]).collect();
    let mean = m.iter().sum::<f64>() / m.len() as f64;
    [
        mean,
        m.iter().copied().fold(f64::INFINITY, f64::min),
        m.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    ]
}

/// Mean, min and max.
fn mean_min_max(v: &[f64]) -> [f64; 3] {
    [
        v.iter().sum::<f64>() / v.len() as f64,
        v.iter().copied().fold(f64::INFINITY, f64::min),
        v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    ]
}

fn stats(mut v: Vec<f64>) -> [f64; 3] {
    v.sort_by(f64::total_cmp);
    [v[v.len() / 2], v[0], v[v.len() - 1]]
}

fn time_runs(f: &mut RiskMapFitter, data: &[(DVec2, f64)], start: &[f64], runs: usize) -> Timing {
    let (mut fits, mut solves) = (Vec::new(), Vec::new());
    let (mut cfits, mut csolves, mut casm) = (Vec::new(), Vec::new(), Vec::new());
    let mut last = None;
    let mut c = start.to_vec();
    for _ in 0..runs {
        // The fit as the service calls it (a warm one has its start fused into the
        // assembly); then `assemble` + `solve` apart, to split the CPU time.
        c.copy_from_slice(start);
        let t = Instant::now();
        let c0 = cpu_ms();
        let r = f.fit(data.iter().copied(), &mut c);
        cfits.push(cpu_ms() - c0);
        fits.push(t.elapsed().as_secs_f64() * 1e3);
        c.copy_from_slice(start);
        let c0 = cpu_ms();
        f.assemble(data.iter().copied());
        let c1 = cpu_ms();
        let apart = f.solve(&mut c);
        let c2 = cpu_ms();
        assert_eq!(
            apart.products, r.products,
            "the fused start changes nothing"
        );
        solves.push(r.solve_time * 1e3);
        csolves.push(c2 - c1);
        casm.push(c1 - c0);
        last = Some(r);
    }
    Timing {
        fit: stats(fits),
        solve: stats(solves),
        cpu_fit: mean_min_max(&cfits),
        cpu_solve: mean_min_max(&csolves),
        cpu_assembly: mean_min_max(&casm),
        last: last.expect("at least one run"),
    }
}

fn ms(t: [f64; 3]) -> String {
    format!("{:.2} [{:.2}-{:.2}]", t[0], t[1], t[2])
}

/// Manual timing of every variant and of the paper's fixed point, interleaved in
/// rounds (`FIT_BENCH_ROUNDS`, default 3) so that all see the same machine load; the
/// ratios are per round (fixed point / variant, medians of the round medians).
fn fixed_point_and_summary(cases: &[Case]) {
    let rounds: usize = std::env::var("FIT_BENCH_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    println!(
        "\nfit summary (KKT tolerance {:e}; ms as median [min-max] over all runs; FP/x = \
         fixed-point time / variant time, median [min-max] over {rounds} rounds; \
         cpu = on-CPU time of the thread, mean [min-max of the round means], ratio of \
         round means; fit = `RiskMapFitter::fit`, solve cpu and asm cpu of `assemble` \
         and `solve` called apart, without the fused warm start):",
        tol()
    );
    println!(
        "{:5} {:15} {:21} {:>22} {:>22} {:>22} {:>22} {:>19} {:>6} {:>6} {:>6} {:>9} {:>8} {:>19} {:>19} {:>19}",
        "kind",
        "case",
        "method",
        "fit ms",
        "solve ms",
        "fit cpu ms",
        "solve cpu ms",
        "asm cpu ns/pt",
        "iters",
        "cg",
        "Hx",
        "kkt",
        "status",
        "FP/fit",
        "FP/solve",
        "FP/solve cpu"
    );
    for case in cases {
        let zero = vec![0.0; fitter(case, FIXED_POINT).num_coefficients()];
        let base = base_solution(case);
        for (kind, start, data) in [("cold", &zero, &case.points), ("warm", &base, &case.moved)] {
            let mut all: Vec<Variant> = VARIANTS.to_vec();
            if let Ok(keep) = std::env::var("FIT_BENCH_VARIANTS") {
                all.retain(|v| keep.split(',').any(|k| k == v.name));
            }
            // `FIT_BENCH_NO_FIXED_POINT` (for profiling): ratios are then to the last variant.
            if std::env::var_os("FIT_BENCH_NO_FIXED_POINT").is_none() {
                all.push(FIXED_POINT);
            }
            let mut fitters: Vec<RiskMapFitter> = all.iter().map(|v| fitter(case, *v)).collect();
            let mut per_round: Vec<Vec<Timing>> = Vec::new();
            for _ in 0..rounds {
                let mut row = Vec::new();
                for (v, f) in all.iter().zip(fitters.iter_mut()) {
                    let runs = if v.method == FitMethod::FixedPoint {
                        3
                    } else {
                        15
                    };
                    row.push(time_runs(f, data, start, runs));
                }
                per_round.push(row);
            }
            let fp = all.len() - 1;
            for (k, v) in all.iter().enumerate() {
                let fit = stats(per_round.iter().flat_map(|r| r[k].fit).collect());
                let solve = stats(per_round.iter().flat_map(|r| r[k].solve).collect());
                let cfit = mean_stats(per_round.iter().map(|r| r[k].cpu_fit).collect());
                let csolve = mean_stats(per_round.iter().map(|r| r[k].cpu_solve).collect());
                let casm = mean_stats(per_round.iter().map(|r| r[k].cpu_assembly).collect());
                let used = per_round[0][k].last.points_used.max(1) as f64;
                let asm_ns = casm.map(|t| t * 1e6 / used);
                let ratio_cpu = stats(
                    per_round
                        .iter()
                        .map(|r| r[fp].cpu_solve[0] / r[k].cpu_solve[0])
                        .collect(),
                );
                let ratio_fit = stats(
                    per_round
                        .iter()
                        .map(|r| r[fp].fit[0] / r[k].fit[0])
                        .collect(),
                );
                let ratio_solve = stats(
                    per_round
                        .iter()
                        .map(|r| r[fp].solve[0] / r[k].solve[0])
                        .collect(),
                );
                let last = &per_round[rounds - 1][k].last;
                println!(
                    "{kind:5} {:15} {:21} {:>22} {:>22} {:>22} {:>22} {:>19} {:6} {:6} {:6} {:9.2e} {:>8} {:>19} {:>19} {:>19}",
                    case.label,
                    v.name,
                    ms(fit),
                    ms(solve),
                    ms(cfit),
                    ms(csolve),
                    format!("{:.0} [{:.0}-{:.0}]", asm_ns[0], asm_ns[1], asm_ns[2]),
                    last.iterations,
                    last.cg_iterations,
                    last.products,
                    last.kkt_residual,
                    format!("{:?}", last.status),
                    format!(
                        "{:.1} [{:.1}-{:.1}]",
                        ratio_fit[0], ratio_fit[1], ratio_fit[2]
                    ),
                    format!(
                        "{:.1} [{:.1}-{:.1}]",
                        ratio_solve[0], ratio_solve[1], ratio_solve[2]
                    ),
                    format!(
                        "{:.1} [{:.1}-{:.1}]",
                        ratio_cpu[0], ratio_cpu[1], ratio_cpu[2]
                    ),
                );
            }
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
