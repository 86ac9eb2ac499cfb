//! The three paper cases on the real fitted risk map (points from B's generator with
//! objects inflated by half the ego's width, fitted by A's default fit), judged with
//! exact geometry (B's `Vehicle::footprint` and `Shape::intersects_convex`), not the map.

use std::sync::OnceLock;

use riskplan_types::cloud::{PointSettings, generate_points};
use riskplan_types::scenario::{Scenario, paper_case};

use super::tests::check_trajectory;
use super::*;
use crate::model::{CarModel, NX};
use crate::ocp::{OcpProblem, Trajectory};
use crate::risk_map::{FitSettings, RECOMMENDED_INFLATE_PER_EGO_WIDTH, RiskMap, fit_risk_map};

/// The fitted map of a (possibly modified) scenario.
/// The paper's objective (`J2 = integral delta_s^2`): these tests pin the paper's
/// results, which the drive objective (the default) does not reproduce.
pub(crate) fn paper() -> SqpSettings {
    SqpSettings {
        objective: Objective::Paper,
        ..SqpSettings::default()
    }
}

pub(crate) fn fit_map(s: &Scenario) -> RiskMap {
    let inflate = RECOMMENDED_INFLATE_PER_EGO_WIDTH * s.vehicle.width;
    let set = PointSettings::default().inflate(inflate);
    let cloud = generate_points(s, &set).expect("points");
    let (map, _) = fit_risk_map(
        s.area,
        cloud.points.iter().map(|p| (p.pos, p.risk)),
        &FitSettings::default(),
    )
    .expect("fit");
    map
}

fn cached(n: usize) -> &'static (Scenario, RiskMap, TwoLevelResult) {
    static CASES: [OnceLock<(Scenario, RiskMap, TwoLevelResult)>; 3] =
        [OnceLock::new(), OnceLock::new(), OnceLock::new()];
    CASES[n - 1].get_or_init(|| {
        let s = paper_case(n as u8).expect("paper case");
        let map = fit_map(&s);
        let p = OcpProblem::from_scenario(&s).expect("problem");
        let mut solver = TwoLevelSolver::new(&p, paper()).expect("solver");
        let r = solver.solve(&map, p.x0);
        (s, map, r)
    })
}

/// States every `step` seconds by fine RK4 re-simulation of the controls.
fn dense_states(model: &CarModel, tr: &Trajectory, step: f64) -> Vec<[f64; NX]> {
    let mut out = Vec::new();
    for (k, u) in tr.controls.iter().enumerate() {
        let dt = tr.t[k + 1] - tr.t[k];
        let m = (dt / step).round().max(1.0) as usize;
        let mut x = tr.states[k];
        out.push(x);
        for _ in 0..m {
            x = model.integrate(&x, u, dt / m as f64, 10);
            out.push(x);
        }
    }
    out
}

/// Smallest clearance (m) between the footprint and any object along the path,
/// negative if they intersect.
fn clearance(s: &Scenario, model: &CarModel, tr: &Trajectory) -> f64 {
    let mut min = f64::INFINITY;
    for x in dense_states(model, tr, 0.01) {
        let fp = s.vehicle.footprint(x[0], x[1], x[2]);
        for o in &s.objects {
            let d = if o.shape.intersects_convex(&fp) {
                -1.0
            } else {
                o.shape.distance_to_convex(&fp)
            };
            min = min.min(d);
        }
    }
    min
}

fn check_case(n: usize) {
    let (s, _map, r) = cached(n);
    let p = OcpProblem::from_scenario(s).unwrap();
    let res = &r.result;
    eprintln!(
        "case {n}: status {:?} it {:?} total {} J1* {:.4e} J1 {:.4e} eps {:.1e} J2 risk {:.4e} J2 steering {:.4e} seed {:?} time {:.1} ms (qp {:.1} sens {:.1} risk {:.1})",
        res.status,
        res.iterations,
        res.total_iterations,
        res.j1_star,
        res.j1,
        res.epsilon,
        res.j2_risk,
        res.j2,
        res.seed.map(|s| (s.index, s.steering, s.accel)),
        res.total_time * 1e3,
        res.qp_time * 1e3,
        res.sens_time * 1e3,
        res.risk_time * 1e3
    );
    assert_eq!(res.status, [SolveStatus::Converged; 2], "case {n}");
    check_trajectory(&p, &r.risk, &p.x0);
    check_trajectory(&p, &r.steering, &p.x0);
    assert!(
        res.j1 <= res.j1_star + res.epsilon * (1.0 + 1e-6),
        "case {n}: J1 {} > J1* {} + eps {}",
        res.j1,
        res.j1_star,
        res.epsilon
    );
    assert!(
        res.j2 <= res.j2_risk + 1e-9,
        "case {n}: J2 steering {} > J2 risk {}",
        res.j2,
        res.j2_risk
    );
    for tr in [&r.risk, &r.steering] {
        let c = clearance(s, &p.model, tr);
        eprintln!("case {n} {:?}: clearance {c:.3} m", tr.stage);
        assert!(
            c > 0.0,
            "case {n} {:?}: the footprint hits an object",
            tr.stage
        );
    }
    for f in r.files(&s.name) {
        f.validate().expect("trajectory file validates");
    }
}

#[test]
fn paper_case_1() {
    check_case(1);
}

#[test]
fn paper_case_2() {
    check_case(2);
}

#[test]
fn paper_case_3() {
    check_case(3);
}

#[test]
fn paper_case_warm_start() {
    let (s, map, _) = cached(1);
    let p = OcpProblem::from_scenario(s).unwrap();
    let mut solver = TwoLevelSolver::new(&p, paper()).unwrap();
    let cold = solver.solve(map, p.x0);
    assert_eq!(cold.result.status, [SolveStatus::Converged; 2]);
    let again = solver.solve_warm(map, p.x0);
    eprintln!(
        "re-solve: {:?} {:?}",
        again.result.iterations, again.result.status
    );
    assert!(again.result.warm);
    assert!(
        again.result.iterations.iter().all(|&i| i <= 2),
        "{:?}",
        again.result.iterations
    );

    // shift by one interval, move the first object (a pedestrian) by 0.2 m, refit
    solver.shift(p.h());
    let x1 = again.steering.states[1];
    let mut moved = s.clone();
    moved.objects[0].shape = moved.objects[0]
        .shape
        .translated(glam::DVec2::new(0.0, 0.2));
    let map2 = fit_map(&moved);
    let warm = solver.solve_warm(&map2, x1);
    let mut fresh = TwoLevelSolver::new(&p, paper()).unwrap();
    let cold2 = fresh.solve(&map2, x1);
    eprintln!(
        "after shift: warm {:?} {:?} ({}), cold {:?} {:?} ({})",
        warm.result.iterations,
        warm.result.status,
        warm.result.total_iterations,
        cold2.result.iterations,
        cold2.result.status,
        cold2.result.total_iterations
    );
    assert!(warm.result.warm);
    assert!(warm.result.total_iterations < cold2.result.total_iterations);
    check_trajectory(&p, &warm.steering, &x1);
}

/// The subproblem of `stage` at `w` (mu 1e-4, tol_feas 1e-6) for `set`'s solver.
fn filled_subproblem(
    p: &OcpProblem,
    stage: crate::ocp::Stage,
    set: &SqpSettings,
    w: &[f64],
    lin: &crate::ocp::Linearization,
    budget: f64,
) -> Box<dyn super::subproblem::Subproblem> {
    let mut sub = super::subproblem::for_level(p, stage, set);
    sub.fill(&super::subproblem::Linearised {
        problem: p,
        w,
        x0: &p.x0,
        lin,
        regularization: 1e-4,
        budget,
        tol_feas: 1e-6,
        curvature: None,
        track_scale: 1.0,
    });
    sub
}

/// The SQP's real subproblems (paper case 1, both levels; OCP2 with an inactive and an
/// active risk budget) solved by the Riccati interior-point method and by clarabel:
/// same status, same step, same equality multipliers.
#[test]
fn riccati_and_clarabel_agree_on_paper_subproblems() {
    use super::subproblem::SubproblemStatus;
    let (s, map, r) = cached(1);
    let p = OcpProblem::from_scenario(s).unwrap();
    let solved = r.risk.clone();
    let mut w_opt = vec![0.0; p.nw()];
    for k in 0..=p.intervals() {
        w_opt[OcpProblem::xi(k)..OcpProblem::xi(k) + NX].copy_from_slice(&solved.states[k]);
        if k < p.intervals() {
            w_opt[OcpProblem::ui(k)..OcpProblem::ui(k) + 2].copy_from_slice(&solved.controls[k]);
        }
    }
    let rollout = p.rollout(&p.x0, [-5.0, 0.1]);
    let mut checked = 0;
    // both J2s: the drive objective adds curvature on the accelerations and node speeds
    let objectives = [
        crate::ocp::J2Objective::Paper,
        crate::ocp::J2Objective::Drive(DriveWeights::DEFAULT),
    ];
    for (j2, w) in objectives
        .into_iter()
        .flat_map(|j2| [(j2, rollout.clone()), (j2, w_opt.clone())])
    {
        let mut p = p.clone();
        p.set_objective(j2).unwrap();
        let p = &p;
        let mut lin = crate::ocp::Linearization::default();
        p.linearize(&w, map, &mut lin);
        for (stage, budget) in [
            (crate::ocp::Stage::Risk, 0.0),
            (crate::ocp::Stage::Steering, 2.0 * lin.j1 + 1.0),
            (crate::ocp::Stage::Steering, 0.9 * lin.j1 + 1e-4),
        ] {
            let mut out = Vec::new();
            for kind in [QpSolverKind::Riccati, QpSolverKind::Clarabel] {
                let set = SqpSettings::builder()
                    .objective(Objective::Paper)
                    .qp_solver(kind)
                    .qp_tol(1e-8)
                    .build()
                    .unwrap();
                let mut sub = filled_subproblem(p, stage, &set, &w, &lin, budget);
                let st = sub.solve();
                let mut z = Vec::new();
                sub.multipliers(&mut z);
                let f = -sub.model().predicted_decrease();
                let x = sub.step();
                out.push((st, x.to_vec(), z[..NX * (p.intervals() + 1)].to_vec(), f));
            }
            assert_eq!(
                out[0].0, out[1].0,
                "{j2:?} {stage:?} budget {budget}: statuses differ"
            );
            if out[0].0 != SubproblemStatus::Solved {
                continue;
            }
            // the objective is flat along the Levenberg-Marquardt-only directions (curvature
            // 2 mu), so a gap tolerance tol fixes the step only to ~sqrt(tol / mu): compare
            // the optimal values tightly and the steps to that accuracy
            let (f0, f1) = (out[0].3, out[1].3);
            assert!(
                (f0 - f1).abs() <= 1e-6 * f1.abs().max(1.0),
                "{stage:?} budget {budget}: optimal values {f0} vs {f1}"
            );
            let scale = out[1].1.iter().fold(1.0f64, |m, v| m.max(v.abs()));
            let dx = out[0]
                .1
                .iter()
                .zip(&out[1].1)
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            assert!(
                dx <= 1e-2 * scale,
                "{stage:?} budget {budget}: steps differ by {dx} (scale {scale})"
            );
            let zs = out[1].2.iter().fold(1.0f64, |m, v| m.max(v.abs()));
            let dz = out[0]
                .2
                .iter()
                .zip(&out[1].2)
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            assert!(
                dz <= 1e-2 * zs,
                "{stage:?} budget {budget}: multipliers differ by {dz} (scale {zs})"
            );
            checked += 1;
        }
    }
    assert!(checked >= 8, "only {checked} subproblems were solvable");
}

#[test]
#[ignore = "diagnostic: Riccati IPM iterations with and without the subproblem warm start"]
fn riccati_warm_start_diagnostic() {
    for n in 1..=3 {
        let (s, map, _) = cached(n);
        let p = OcpProblem::from_scenario(s).unwrap();
        for (warm, push) in [
            (false, 1e-2),
            (true, 1e-1),
            (true, 1e-2),
            (true, 1e-3),
            (true, 1e-4),
        ] {
            let set = SqpSettings::builder()
                .objective(Objective::Paper)
                .qp_warm_start(warm)
                .qp_warm_push(push)
                .qp_warm_after_shift(warm)
                .qp_warm_push_shift(push)
                .build()
                .unwrap();
            let mut solver = TwoLevelSolver::new(&p, set.clone()).unwrap();
            let r = solver.solve(map, p.x0);
            let snap = solver.snapshot();
            let k = (0.1 / p.h()).round() as usize;
            let x1 = r.steering.states[k];
            solver
                .set_settings(SqpSettings {
                    warm_max_iterations: 1,
                    ..set
                })
                .unwrap();
            solver.restore(&snap);
            solver.shift(0.1);
            let rw = solver.solve_warm(map, x1).result;
            let refs = solver
                .state(crate::ocp::Stage::Risk)
                .subproblem
                .refinements()
                + solver
                    .state(crate::ocp::Stage::Steering)
                    .subproblem
                    .refinements();
            eprintln!("refinements {refs}");
            eprintln!(
                "case {n} warm {warm} push {push:.0e}: cold {:?} its {:?} total {} ipm {} qp {:.1} ms total {:.1} ms | warm cycle {:?} ipm {} qp {:.2} ms",
                r.result.status,
                r.result.iterations,
                r.result.total_iterations,
                r.result.qp_iterations,
                r.result.qp_time * 1e3,
                r.result.total_time * 1e3,
                rw.status,
                rw.qp_iterations,
                rw.qp_time * 1e3
            );
        }
    }
}

#[test]
#[ignore = "diagnostic: prints clarabel timing of one subproblem"]
fn qp_timing_diagnostic() {
    let s = paper_case(1).unwrap();
    let map = fit_map(&s);
    let p = OcpProblem::from_scenario(&s).unwrap();
    for stage in [crate::ocp::Stage::Risk, crate::ocp::Stage::Steering] {
        let set = SqpSettings::builder()
            .objective(Objective::Paper)
            .qp_solver(QpSolverKind::Clarabel)
            .build()
            .unwrap();
        let w = p.rollout(&p.x0, [-5.0, 0.1]);
        let mut lin = crate::ocp::Linearization::default();
        p.linearize(&w, &map, &mut lin);
        let mut lq = filled_subproblem(&p, stage, &set, &w, &lin, lin.j1 * 2.0 + 1.0);
        let cpu = || {
            let st = std::fs::read_to_string("/proc/thread-self/stat").unwrap_or_default();
            let f: Vec<String> = st
                .rsplit(')')
                .next()
                .unwrap_or("")
                .split_whitespace()
                .map(String::from)
                .collect();
            let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
            (tick(11) + tick(12)) / 100.0
        };
        let t = std::time::Instant::now();
        let c0 = cpu();
        let n = 200;
        for _ in 0..n {
            lq.solve();
        }
        eprintln!(
            "{stage:?}: cpu {:.3} ms per QP",
            (cpu() - c0) * 1e3 / n as f64
        );
        eprintln!(
            "{stage:?}: {:.3} ms per QP, {} clarabel iterations, {}",
            t.elapsed().as_secs_f64() * 1e3 / n as f64,
            lq.last_iterations(),
            lq.describe()
        );
    }
}

#[test]
#[ignore = "diagnostic: iteration counts of seeding settings"]
fn seeding_diagnostic() {
    for n in 1..=3 {
        let (s, map, _) = cached(n);
        let p = OcpProblem::from_scenario(s).unwrap();
        for (k, it) in [(3, 3), (3, 4), (5, 3), (15, 2)] {
            let set = SqpSettings::builder()
                .objective(Objective::Paper)
                .seeds_to_solve(k)
                .seed_max_iterations(it)
                .build()
                .unwrap();
            let mut solver = TwoLevelSolver::new(&p, set).unwrap();
            let r = solver.solve(map, p.x0).result;
            eprintln!(
                "case {n} seeds {k} x {it}: {:?} it {:?} total {} J1* {:.4e} J2 {:.4e} seed {:?} {:.0} ms",
                r.status,
                r.iterations,
                r.total_iterations,
                r.j1_star,
                r.j2,
                r.seed.map(|s| s.index),
                r.total_time * 1e3
            );
        }
    }
}

#[test]
#[ignore = "diagnostic: one warm cycle (shift 0.1 s) with trace"]
fn warm_cycle_diagnostic() {
    let (s, map, _) = cached(1);
    let p = OcpProblem::from_scenario(s).unwrap();
    let set = SqpSettings::builder()
        .objective(Objective::Paper)
        .warm_max_iterations(1)
        .build()
        .unwrap();
    let mut solver = TwoLevelSolver::new(&p, set).unwrap();
    let cold = solver.solve(map, p.x0);
    let x1 = cold.steering.states[2];
    solver.shift(0.1);
    let r = solver.solve_warm(map, x1).result;
    eprintln!(
        "warm: {:?} {:?} clarabel {} qp {:.1} ms total {:.1} ms",
        r.status,
        r.iterations,
        r.qp_iterations,
        r.qp_time * 1e3,
        r.total_time * 1e3
    );
}

#[test]
#[ignore = "diagnostic: clarabel iterations of the inexact SQP (qp_tol_loose)"]
fn inexact_sqp_diagnostic() {
    for n in 1..=3 {
        let (s, map, _) = cached(n);
        let p = OcpProblem::from_scenario(s).unwrap();
        for (loose, above) in [(3e-3, 10.0), (1e-2, 10.0), (1e-3, 30.0), (1e-2, 30.0)] {
            let set = SqpSettings::builder()
                .objective(Objective::Paper)
                .qp_tol_loose(loose)
                .qp_loose_above(above)
                .build()
                .unwrap();
            let mut solver = TwoLevelSolver::new(&p, set).unwrap();
            let r = solver.solve(map, p.x0).result;
            eprintln!(
                "case {n} loose {loose:.0e} above {above}: {:?} it {:?} total {} clarabel {} J1* {:.5e} J2 {:.5e}",
                r.status, r.iterations, r.total_iterations, r.qp_iterations, r.j1_star, r.j2
            );
        }
    }
}

#[test]
fn paper_case_2_inexact_matches_exact_subproblems() {
    // case 2 has a non-zero J1*: the inexact SQP (default qp_tol_loose) must reach the
    // same optimal values as exact subproblems throughout
    let (s, map, inexact) = cached(2);
    let p = OcpProblem::from_scenario(s).unwrap();
    let set = SqpSettings::builder()
        .objective(Objective::Paper)
        .qp_tol_loose(paper().qp_tol)
        .build()
        .unwrap();
    let exact = TwoLevelSolver::new(&p, set)
        .unwrap()
        .solve(map, p.x0)
        .result;
    let r = &inexact.result;
    assert_eq!(exact.status, [SolveStatus::Converged; 2]);
    assert_eq!(r.status, [SolveStatus::Converged; 2]);
    let rel = |a: f64, b: f64| (a - b).abs() / a.abs().max(b.abs()).max(1e-3);
    assert!(
        rel(exact.j1_star, r.j1_star) < 1e-3,
        "{} vs {}",
        exact.j1_star,
        r.j1_star
    );
    assert!(rel(exact.j2, r.j2) < 1e-2, "{} vs {}", exact.j2, r.j2);
    assert!(exact.qp_iterations > r.qp_iterations);
}

/// Closed-loop cycles: the ego drives the first `dt` of each steering plan (the car
/// model integrated from the plan's initial state), the solver is shifted by `dt` and
/// warm-solved from the reached state. Returns each warm result and its x0.
fn closed_loop(
    s: &Scenario,
    map: &RiskMap,
    set: SqpSettings,
    cycles: usize,
    dt: f64,
) -> Vec<(TwoLevelResult, [f64; NX])> {
    closed_loop_maps(s, map, &|_| None, set, cycles, dt)
}

/// [`closed_loop`] with the map of cycle `k` (1-based) from `map_of(k)`, the cold
/// solve's (`map`) where it gives `None`.
fn closed_loop_maps(
    s: &Scenario,
    map: &RiskMap,
    map_of: &dyn Fn(usize) -> Option<RiskMap>,
    set: SqpSettings,
    cycles: usize,
    dt: f64,
) -> Vec<(TwoLevelResult, [f64; NX])> {
    let p = OcpProblem::from_scenario(s).unwrap();
    let mut solver = TwoLevelSolver::new(&p, set).unwrap();
    let mut r = solver.solve(map, p.x0);
    assert_eq!(r.result.status, [SolveStatus::Converged; 2]);
    let mut x = p.x0;
    let mut out = Vec::new();
    for cycle in 1..=cycles {
        let fitted = map_of(cycle);
        let map = fitted.as_ref().unwrap_or(map);
        x = r.steering.drive(&p.model, &x, dt);
        solver.shift(dt);
        r = solver.solve_warm(map, x);
        out.push((r.clone(), x));
    }
    out
}

#[test]
fn paper_case_3_closed_loop_warm_cycles_converge() {
    // the car drives the steering plan, so x0 is off the risk plan: the warm OCP1
    // must still converge within the warm budget every cycle, and every plan must be
    // collision-free by exact geometry
    let (s, map, _) = cached(3);
    let p = OcpProblem::from_scenario(s).unwrap();
    let set = paper();
    let budget = set.warm_max_iterations;
    for (i, (r, x0)) in closed_loop(s, map, set, 10, 0.1).iter().enumerate() {
        let res = &r.result;
        eprintln!(
            "cycle {}: {:?} it {:?} J1* {:.4e} J1 {:.4e} J2 {:.4e}",
            i + 1,
            res.status,
            res.iterations,
            res.j1_star,
            res.j1,
            res.j2
        );
        assert!(res.warm, "cycle {}: fell back to a cold solve", i + 1);
        assert_eq!(res.status, [SolveStatus::Converged; 2], "cycle {}", i + 1);
        assert!(
            res.iterations.iter().all(|&it| it <= budget),
            "cycle {}: {:?}",
            i + 1,
            res.iterations
        );
        assert!(
            res.j1 <= res.j1_star + res.epsilon * (1.0 + 1e-6),
            "cycle {}: J1 {} > J1* {} + eps {}",
            i + 1,
            res.j1,
            res.j1_star,
            res.epsilon
        );
        check_trajectory(&p, &r.risk, x0);
        check_trajectory(&p, &r.steering, x0);
        for tr in [&r.risk, &r.steering] {
            let c = clearance(s, &p.model, tr);
            assert!(
                c > 0.0,
                "cycle {} {:?}: footprint hits an object",
                i + 1,
                tr.stage
            );
        }
    }
}

#[test]
#[ignore = "diagnostic: closed-loop warm cycles, per-iteration trace with RUST_LOG=riskplan_service::sqp=trace"]
fn closed_loop_diagnostic() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_test_writer()
        .try_init();
    let (s, map, _) = cached(3);
    // C3_RESEED=1: a new cloud (jitter seed) every cycle, as the demo's stream does
    let reseed = std::env::var("C3_RESEED").is_ok();
    let map_of = |k: usize| {
        reseed.then(|| {
            let inflate = RECOMMENDED_INFLATE_PER_EGO_WIDTH * s.vehicle.width;
            let set = PointSettings::default().inflate(inflate).seed(1 + k as u64);
            let cloud = generate_points(s, &set).expect("points");
            fit_risk_map(
                s.area,
                cloud.points.iter().map(|p| (p.pos, p.risk)),
                &FitSettings::default(),
            )
            .expect("fit")
            .0
        })
    };
    // C3_CLARABEL=1: the same with clarabel subproblems
    let kind = if std::env::var("C3_CLARABEL").is_ok() {
        QpSolverKind::Clarabel
    } else {
        QpSolverKind::Riccati
    };
    let set = SqpSettings::builder()
        .objective(Objective::Paper)
        .qp_solver(kind)
        .build()
        .unwrap();
    let runs = closed_loop_maps(s, map, &map_of, set, 20, 0.1);
    for (i, (r, _)) in runs.iter().enumerate() {
        let res = &r.result;
        eprintln!(
            "{kind:?} cycle {}: {:?} it {:?} total {} ipm {} kkt {:?} J1* {:.4e} J1 {:.4e} J2 {:.4e} v0 {:.2}",
            i + 1,
            res.status,
            res.iterations,
            res.total_iterations,
            res.qp_iterations,
            res.kkt,
            res.j1_star,
            res.j1,
            res.j2,
            r.steering.states[0][3]
        );
    }
}

/// The fitted map of `s` at time `t` with every object moved by the latency bench's
/// wobble offset of cycle `k` (within 5 cm) and the cloud's jitter seed `1 + k`.
pub(crate) fn moved_map(s: &Scenario, k: usize, t: f64) -> RiskMap {
    let mut m = s.at_time(t);
    for (i, o) in m.objects.iter_mut().enumerate() {
        let (fi, fk) = (i as f64, k as f64);
        let r = 0.05 * (0.5 + 0.5 * (1.3 * fk + 2.1 * fi).sin().abs());
        o.shape = o
            .shape
            .translated(r * glam::DVec2::from_angle(2.399_963 * fk + 0.7 * fi));
    }
    let inflate = RECOMMENDED_INFLATE_PER_EGO_WIDTH * s.vehicle.width;
    let set = PointSettings::default().inflate(inflate).seed(1 + k as u64);
    let cloud = generate_points(&m, &set).expect("points");
    fit_risk_map(
        m.area,
        cloud.points.iter().map(|p| (p.pos, p.risk)),
        &FitSettings::default(),
    )
    .expect("fit")
    .0
}

#[test]
#[ignore = "diagnostic: one warm cycle on a changed map, trace with RUST_LOG=riskplan_service::sqp=trace"]
fn warm_changed_map_diagnostic() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_test_writer()
        .try_init();
    let n: usize = std::env::var("CASE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    let (s, _, cold) = cached(n);
    let p = OcpProblem::from_scenario(s).unwrap();
    let map2 = moved_map(s, 1, 0.1);
    let mut solver = TwoLevelSolver::new(&p, paper()).unwrap();
    let c = solver.solve(&cached(n).1, p.x0);
    assert_eq!(c.result.status, cold.result.status);
    // WARM_ITS=1: real-time iteration
    if let Some(its) = std::env::var("WARM_ITS").ok().and_then(|v| v.parse().ok()) {
        let set = SqpSettings::builder()
            .objective(Objective::Paper)
            .warm_max_iterations(its)
            .build()
            .unwrap();
        solver.set_settings(set).unwrap();
    }
    solver.shift(0.1);
    let r = solver.solve_warm(&map2, c.steering.states[2]).result;
    eprintln!(
        "warm changed: {:?} {:?} ipm {} J1* {:.6e} J1 {:.6e} eps {:.2e} J2 {:.6e} (risk {:.6e})",
        r.status, r.iterations, r.qp_iterations, r.j1_star, r.j1, r.epsilon, r.j2, r.j2_risk
    );
}

/// The warm termination tests (`warm_tol_j1`, `warm_tol_j2`) on a warm cycle whose map was
/// refitted after every object moved by up to 5 cm: where they stop a level early, fewer
/// SQP iterations than the same cycle without them (at least one case), J1* within eps
/// of that exact solve's, and the guarantees intact (converged, J1 <= J1* + eps,
/// consistent and collision-free trajectories).
#[test]
fn warm_termination_on_a_changed_map_keeps_the_guarantees() {
    let mut stopped_early = 0;
    for n in [1, 2] {
        let (s, map, _) = cached(n);
        let p = OcpProblem::from_scenario(s).unwrap();
        let moved = moved_map(s, 1, 0.1);
        let exact_set = SqpSettings::builder()
            .objective(Objective::Paper)
            .warm_tol_j1(0.0)
            .warm_tol_j2(0.0)
            .build()
            .unwrap();
        let mut runs = Vec::new();
        for set in [paper(), exact_set] {
            let mut solver = TwoLevelSolver::new(&p, set).unwrap();
            let cold = solver.solve(map, p.x0);
            assert_eq!(cold.result.status, [SolveStatus::Converged; 2]);
            let x1 = cold.steering.states[2];
            solver.shift(0.1);
            runs.push((solver.solve_warm(&moved, x1), x1));
        }
        let (fast, exact) = (&runs[0].0.result, &runs[1].0.result);
        eprintln!(
            "case {n}: warm rule {:?} {:?} stops {:?} J1* {:.6e} J2 {:.6e}; exact {:?} {:?} J1* {:.6e} J2 {:.6e}",
            fast.status,
            fast.iterations,
            fast.warm_stops,
            fast.j1_star,
            fast.j2,
            exact.status,
            exact.iterations,
            exact.j1_star,
            exact.j2
        );
        assert!(fast.warm && exact.warm);
        assert_eq!(exact.warm_stops, [false; 2]);
        // case 2's OCP1 is a large-residual Gauss-Newton tail (J1* ~ 2, each step
        // predicts 1-2 eps): it runs out of the warm budget either way
        for l in 0..2 {
            assert!(fast.status[l].is_usable(), "{:?}", fast.status);
            if exact.status[l].is_converged() {
                assert!(fast.status[l].is_converged(), "{:?}", fast.status);
            }
        }
        assert_eq!(fast.status[1], SolveStatus::Converged);
        let (fi, ei) = (fast.iterations, exact.iterations);
        if fast.warm_stops.iter().any(|&b| b) {
            stopped_early += 1;
            assert!(fi[0] + fi[1] < ei[0] + ei[1], "{fi:?} vs {ei:?}");
        } else {
            assert_eq!(fi, ei, "without a warm stop the solves are the same");
        }
        assert!(
            (fast.j1_star - exact.j1_star).abs() <= fast.epsilon,
            "J1* {} vs exact {} (eps {})",
            fast.j1_star,
            exact.j1_star,
            fast.epsilon
        );
        assert!(fast.j1 <= fast.j1_star + fast.epsilon * (1.0 + 1e-6));
        assert!(
            fast.j2 <= 1.05 * exact.j2 + 1e-9,
            "J2 {} vs {}",
            fast.j2,
            exact.j2
        );
        let (r, x1) = &runs[0];
        check_trajectory(&p, &r.risk, x1);
        check_trajectory(&p, &r.steering, x1);
        for tr in [&r.risk, &r.steering] {
            assert!(clearance(s, &p.model, tr) > 0.0, "case {n} {:?}", tr.stage);
        }
    }
    assert!(
        stopped_early >= 1,
        "the warm rules never stopped a level early"
    );
}
