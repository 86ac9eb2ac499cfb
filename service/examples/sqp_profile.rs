//! Profile of the two-level solve at N = 50: paper case 3 alone (static) and the traffic
//! scene of the moving bench (`benches/common/traffic.rs`: paper case 3 with 10 road
//! users moving along its roads); cold solves and a warm closed loop of 0.05 s steps,
//! with SQP and IPM iteration counts and the qp / sens / risk split.
//!
//! `cargo run --release -p riskplan-service --example sqp_profile`; environment:
//! `NOCURV=1` turns `[sqp] ocp2_curvature` off (the A/B), `COLD=1` only the cold solves,
//! `REPS=n` cold solves per case (for `perf record`), `ONLY=static|moving` one case,
//! `V=1` per-solve lines, `TR=1` one traced solve.
use riskplan_service::ocp::OcpProblem;
use riskplan_service::risk_map::{MovingRisk, RiskMap, SceneRisk};
use riskplan_service::sqp::{SqpResult, SqpSettings, TwoLevelSolver};
use std::hint::black_box;
use std::time::Instant;

#[path = "../benches/common/traffic.rs"]
mod traffic;

fn line(tag: &str, r: &SqpResult) {
    println!(
        "{tag} j1 {:.4e} j2 {:.4e} j1* {:.4e} it {:?} tot {} qpit {} st {:?} t {:.2} ms qp {:.2} sens {:.2} risk {:.2} trials {} lins {} warmstop {:?}",
        r.j1,
        r.j2,
        r.j1_star,
        r.iterations,
        r.total_iterations,
        r.qp_iterations,
        r.status,
        r.total_time * 1e3,
        r.qp_time * 1e3,
        r.sens_time * 1e3,
        r.risk_time * 1e3,
        r.trials,
        r.linearizations,
        r.warm_stops
    );
}

/// The cold start the traffic scene would need: the static part solved cold, then a
/// warm solve with the moving objects from its plan (no shift). The cold solve on the
/// whole scene ends in a costlier local minimum (standing in the crossing); this prints
/// what the static plan as OCP1's start gives, and its time.
fn via_static(solver: &mut TwoLevelSolver, map: &RiskMap, mv: &MovingRisk, x0: [f64; 5]) {
    let mut times = vec![];
    for i in 0..5 {
        let t = Instant::now();
        solver.solve(&SceneRisk::new(map, None, 0.0), black_box(x0));
        let r = solver.solve_warm(&SceneRisk::new(map, Some(mv), 0.0), black_box(x0));
        times.push(t.elapsed().as_secs_f64() * 1e3);
        if i == 0 {
            line("moving via static", &r.result);
        }
    }
    times.sort_by(f64::total_cmp);
    println!(
        "moving via static (static cold + warm with the objects) median {:.2} ms",
        times[2]
    );
}

fn main() {
    if std::env::var("TR").is_ok() {
        tracing_subscriber::fmt()
            .with_max_level(tracing::Level::TRACE)
            .with_writer(std::io::stderr)
            .init();
    }
    let only_cold = std::env::var("COLD").is_ok();
    let only = std::env::var("ONLY").ok();
    let reps: usize = std::env::var("REPS")
        .ok()
        .and_then(|r| r.parse().ok())
        .unwrap_or(0);
    let t = traffic::traffic();
    let pm = OcpProblem::from_scenario(&t.scenario).expect("problem");
    let ps = OcpProblem::from_scenario(&t.static_scenario).expect("problem");
    let verbose = std::env::var("V").is_ok();
    let cases = [
        ("static", &ps, &t.static_map, None),
        ("moving", &pm, &t.map, Some(&t.moving)),
    ];
    for (name, p, map, moving) in cases {
        let x0 = p.x0;
        let set = SqpSettings {
            ocp2_curvature: std::env::var("NOCURV").is_err(),
            ..SqpSettings::default()
        };
        let mut solver = TwoLevelSolver::new(p, set).expect("solver");
        let mut times = vec![];
        if only.as_deref().is_some_and(|o| o != name) {
            continue;
        }
        for i in 0..(if only_cold { reps.max(1) } else { reps.max(5) }) {
            let t = Instant::now();
            let r = solver.solve(&SceneRisk::new(map, moving, 0.0), black_box(x0));
            times.push(t.elapsed().as_secs_f64() * 1e3);
            if i == 0 {
                line(&format!("{name} cold"), &r.result);
            }
        }
        times.sort_by(f64::total_cmp);
        println!("{name} cold median {:.2} ms", times[times.len() / 2]);
        if moving.is_some() {
            via_static(&mut solver, map, &t.moving, x0);
        }
        if only_cold {
            continue;
        }
        let mut wt = vec![];
        let (mut qpit, mut it2, mut conv, mut nw) = (0usize, 0usize, 0usize, 0usize);
        let mut qpt = vec![];
        let mut x = x0;
        let mut age = 0.0;
        for i in 0..100 {
            if i % 10 == 0 {
                (x, age) = (x0, 0.0);
                let r = solver.solve(&SceneRisk::new(map, moving, age), x);
                x = r.steering.states.get(1).copied().unwrap_or(x0);
                age += 0.05;
            }
            solver.shift(0.05);
            let t = Instant::now();
            let r = solver.solve_warm(&SceneRisk::new(map, moving, age), black_box(x));
            wt.push(t.elapsed().as_secs_f64() * 1e3);
            qpit += r.result.qp_iterations;
            qpt.push(r.result.qp_time * 1e3);
            it2 += r.result.iterations[1];
            nw += 1;
            if r.result.status.iter().all(|s| s.is_converged()) {
                conv += 1;
            }
            if verbose || i < 3 {
                line(&format!("{name} warm{i}"), &r.result);
            }
            x = r.steering.states.get(1).copied().unwrap_or(x0);
            age += 0.05;
        }
        let qsum: f64 = qpt.iter().sum();
        qpt.sort_by(f64::total_cmp);
        println!(
            "{name} warm qp: median {:.3} ms per cycle, {:.1} us per interior-point iteration",
            qpt[qpt.len() / 2],
            qsum * 1e3 / qpit.max(1) as f64
        );
        let mut s = wt.clone();
        s.sort_by(f64::total_cmp);
        println!(
            "{name} warm: qp iterations per cycle {:.1}, OCP2 iterations {:.2}, converged {conv}/{nw}",
            qpit as f64 / nw as f64,
            it2 as f64 / nw as f64
        );
        println!(
            "{name} warm mean {:.2} median {:.2} p90 {:.2} max {:.2}",
            wt.iter().sum::<f64>() / wt.len() as f64,
            s[50],
            s[90],
            s[99]
        );
    }
}
