//! Micro-benchmarks of the kernels under one planning cycle (paper case 1, the
//! `riskplan points` cloud: 0.25 m jittered grid, about 42k points, objects inflated
//! by half the ego width; A's default fit settings, N = 50):
//!
//! - `eval_derivs`: `RiskMap::eval` (value, gradient, Hessian) at 1000 random points
//!   of the area (the time per evaluation is the median / 1000);
//! - `risk_many_x1000/power`, `value_gradient_many_x1000/power`: the same 1000 points
//!   in one `RiskField::risk_many` / `value_gradient_many` call (four points per AVX2
//!   lane group; the numbers of the one-point calls, bit for bit);
//! - `assemble_42k`: `RiskMapFitter::assemble` (normal matrix `A^T A + lambda I`,
//!   `A^T z`) of the whole cloud;
//! - `fit_warm_42k`: one fit (assemble + projected Newton) warm from the converged
//!   coefficients, as the daemon refits every cycle;
//! - `fit_cold_42k`: the same from zero coefficients;
//! - `linearize_n50`: `OcpProblem::linearize` (defects, RK4 sensitivities, the J1
//!   residuals and their Jacobian rows: ~1000 risk evaluations with derivatives) at the
//!   converged steering plan, N = 50;
//! - `simulate_evaluate_n50`: `OcpProblem::simulate_evaluate` (a line-search trial:
//!   forward simulation and J1, J2; ~1000 risk values) at the same plan;
//! - `sqp_iteration_both_levels/{riccati,clarabel}`: one SQP iteration of each level.
//!   The subproblem solver is private to `riskplan_service::sqp`, so this is
//!   `TwoLevelSolver::solve_warm` after `restore` and `shift(0.1)` with
//!   `warm_max_iterations = 1` (one linearisation + one QP per level, two in all), with
//!   each `SqpSettings::qp_solver`;
//! - `qp_solve/{riccati,clarabel}`: one QP solve, i.e. the subproblem-solver part of that
//!   call only (its `qp_time`, fill conversion + solve, per subproblem), measured with
//!   `iter_custom` from the solver's own clock.
//!
//! Run: `cargo bench -p riskplan-service --bench kernels`

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use glam::DVec2;
use riskplan_service::ocp::{Linearization, OcpProblem, Stage};
use riskplan_service::risk_map::{
    FitSettings, RECOMMENDED_INFLATE_PER_EGO_WIDTH, RiskField, RiskMapFitter,
};
use riskplan_service::sqp::{QpSolverKind, SqpSettings, TwoLevelSolver};
use riskplan_types::cloud::{PointSettings, SplitMix64, generate_points};
use riskplan_types::scenario::paper_case;

fn bench(c: &mut Criterion) {
    let s = paper_case(1).expect("paper case 1");
    let set = PointSettings::default().inflate(RECOMMENDED_INFLATE_PER_EGO_WIDTH * s.vehicle.width);
    let cloud = generate_points(&s, &set).expect("points");
    let pts: Vec<(DVec2, f64)> = cloud.points.iter().map(|p| (p.pos, p.risk)).collect();
    eprintln!("kernels: paper case 1, {} points", pts.len());

    let mut fitter = RiskMapFitter::for_area(s.area, FitSettings::default()).expect("fitter");
    let mut coeffs = vec![0.0; fitter.num_coefficients()];
    let cold = fitter.fit(pts.iter().copied(), &mut coeffs);
    eprintln!("kernels: cold fit {cold:?}");
    let converged = coeffs.clone();
    let map = fitter.to_map(&coeffs).expect("map");

    let mut g = c.benchmark_group("kernels");
    g.sample_size(15)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(2));

    let mut rng = SplitMix64::new(7);
    let a = s.area;
    let probes: Vec<DVec2> = (0..1000)
        .map(|_| {
            DVec2::new(
                a.x_min + rng.uniform() * a.width(),
                a.y_min + rng.uniform() * a.height(),
            )
        })
        .collect();
    // the OCP's risk terms: value only (line search) and value + gradient
    // (linearisation), through the power form (default) and the B-spline sums
    let spline = map.clone().with_power_form(false);
    eprintln!(
        "kernels: the fitted map ({:?} coefficients) has a power form: {}",
        map.shape(),
        map.has_power_form()
    );
    // what a new set of coefficients costs on top of the fit (`set_coefficients`
    // rebuilds the power form on the thread that installs the map)
    let mut refit = map.clone();
    g.bench_function("power_form_build", |b| {
        b.iter(|| {
            refit.set_coefficients(&coeffs).expect("coefficients");
            black_box(refit.risk(DVec2::ZERO))
        })
    });
    for (name, m) in [("power", &map), ("bspline", &spline)] {
        g.bench_function(format!("risk_x1000/{name}"), |b| {
            b.iter(|| black_box(probes.iter().map(|p| m.risk(*p)).sum::<f64>()))
        });
        g.bench_function(format!("value_gradient_x1000/{name}"), |b| {
            b.iter(|| {
                let mut acc = 0.0;
                for p in &probes {
                    let (v, gr) = m.value_gradient(*p);
                    acc += v + gr.x + gr.y;
                }
                black_box(acc)
            })
        });
    }
    // the same 1000 points in one call each (the OCP's batched path: four points per
    // AVX2 lane group, bit-identical to the one-point calls)
    let mut values = vec![0.0; probes.len()];
    let mut vgs = vec![(0.0, DVec2::ZERO); probes.len()];
    g.bench_function("risk_many_x1000/power", |b| {
        b.iter(|| {
            map.risk_many(&probes, &mut values);
            black_box(values[0])
        })
    });
    g.bench_function("value_gradient_many_x1000/power", |b| {
        b.iter(|| {
            map.value_gradient_many(&probes, &mut vgs);
            black_box(vgs[0].0)
        })
    });
    g.bench_function("eval_derivs_x1000", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for p in &probes {
                let e = map.eval(*p);
                acc += e.value + e.grad.x + e.hess.x_axis.x;
            }
            black_box(acc)
        })
    });

    g.bench_function("assemble_42k", |b| {
        b.iter(|| black_box(fitter.assemble(pts.iter().copied())))
    });
    g.bench_function("fit_warm_42k", |b| {
        b.iter(|| {
            coeffs.copy_from_slice(&converged);
            black_box(fitter.fit(pts.iter().copied(), &mut coeffs))
        })
    });
    g.bench_function("fit_cold_42k", |b| {
        b.iter(|| {
            coeffs.fill(0.0);
            black_box(fitter.fit(pts.iter().copied(), &mut coeffs))
        })
    });

    let p = OcpProblem::from_scenario(&s).expect("problem");
    // the OCP's evaluation kernels at the converged case-1 steering plan
    {
        let mut solver = TwoLevelSolver::new(&p, SqpSettings::default()).expect("solver");
        let r = solver.solve(&map, p.x0);
        let w0 = solver.state(Stage::Steering).w.clone();
        let mut lin = Linearization::default();
        p.linearize(&w0, &map, &mut lin);
        eprintln!(
            "kernels: linearize at the case-1 plan ({} residuals, J1 {:.4e} = {:.4e} of the solve)",
            lin.r.len(),
            lin.j1,
            r.result.j1
        );
        // the default map (power form) and the same map through the B-spline sums
        for (suffix, m) in [("", &map), ("/bspline", &spline)] {
            g.bench_function(format!("linearize_n50{suffix}"), |b| {
                b.iter(|| {
                    p.linearize(&w0, m, &mut lin);
                    black_box(lin.j1)
                })
            });
            let mut w = w0.clone();
            g.bench_function(format!("simulate_evaluate_n50{suffix}"), |b| {
                b.iter(|| black_box(p.simulate_evaluate(&p.x0, &mut w, m)))
            });
        }
    }
    for kind in [QpSolverKind::Riccati, QpSolverKind::Clarabel] {
        let kn = match kind {
            QpSolverKind::Riccati => "riccati",
            QpSolverKind::Clarabel => "clarabel",
        };
        let one = SqpSettings::builder()
            .warm_max_iterations(1)
            .qp_solver(kind)
            .build()
            .expect("settings");
        let mut solver = TwoLevelSolver::new(&p, one).expect("solver");
        let cold = solver.solve(&map, p.x0);
        let snap = solver.snapshot();
        let k = (0.1 / p.h()).round() as usize;
        let x1 = cold.steering.states[k];
        solver.shift(0.1);
        let r = solver.solve_warm(&map, x1).result;
        eprintln!(
            "kernels ({kn}): one warm iteration per level: status {:?} iterations {:?}, total {:.3} ms, \
             qp {:.3} ms ({} interior-point iterations), sens {:.3} ms, risk {:.3} ms",
            r.status,
            r.iterations,
            r.total_time * 1e3,
            r.qp_time * 1e3,
            r.qp_iterations,
            r.sens_time * 1e3,
            r.risk_time * 1e3
        );
        g.bench_function(format!("sqp_iteration_both_levels/{kn}"), |b| {
            b.iter(|| {
                solver.restore(&snap);
                solver.shift(0.1);
                black_box(solver.solve_warm(&map, x1))
            })
        });
        let mut seen = std::collections::BTreeMap::<[usize; 2], usize>::new();
        g.bench_function(format!("qp_solve/{kn}"), |b| {
            b.iter_custom(|iters| {
                let mut total = 0.0;
                for _ in 0..iters {
                    solver.restore(&snap);
                    solver.shift(0.1);
                    let r = solver.solve_warm(&map, x1).result;
                    *seen.entry(r.iterations).or_default() += 1;
                    let subproblems = (r.iterations[0] + r.iterations[1]).max(1);
                    total += r.qp_time / subproblems as f64;
                }
                Duration::from_secs_f64(total)
            })
        });
        eprintln!("kernels ({kn}): qp_solve: SQP iterations (OCP1, OCP2) seen -> calls: {seen:?}");
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
