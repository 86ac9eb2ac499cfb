//! Tests of the two-level solver: shifts and the warm OCP1 start.

use super::warm::WARM_BLEND;
use super::*;
use crate::ocp::Linearization;
use crate::sqp::tests::{bump_field, case};

/// Paper case 1 on a bump field, solved cold with the paper's J2 (both levels
/// converged; the tests below were measured on its plans).
fn solved_case1() -> (OcpProblem, impl RiskField, TwoLevelSolver, TwoLevelResult) {
    let mut p = OcpProblem::from_scenario(&case(1)).unwrap();
    // the test's own evaluations (J2 of the fresh linearisation) use the solver's J2
    p.set_objective(crate::ocp::J2Objective::Paper).unwrap();
    let map = bump_field(17.0);
    let mut solver = TwoLevelSolver::new(&p, crate::sqp::paper_tests::paper()).unwrap();
    let cold = solver.solve(&map, p.x0);
    assert_eq!(cold.result.status, [SolveStatus::Converged; 2]);
    (p, map, solver, cold)
}

/// After a shift within the horizon both levels' next subproblems start from
/// `Start::Shifted`; after a shift by the whole horizon or more, cold.
#[test]
fn a_shift_within_the_horizon_starts_the_subproblems_shifted() {
    let (p, _, mut solver, _) = solved_case1();
    let snap = solver.snapshot();
    let tf = p.t_final();
    for (dt, want) in [
        (0.1, Start::Shifted),
        (0.5 * p.h(), Start::Shifted),
        (tf, Start::Cold),
        (1.5 * tf, Start::Cold),
    ] {
        solver.restore(&snap);
        solver.shift(dt);
        for st in [&solver.risk, &solver.steering] {
            assert_eq!(st.subproblem.warm_state().1, want, "dt {dt}");
        }
    }
}

/// The warm OCP1 start: the shifted plan with the lower J1 from x0 (the rule checked
/// against plain simulations of both plans), its linearisation kept for OCP1's first
/// iteration (equal to a fresh one), and, when the OCP2 plan wins, one linearisation
/// shared with OCP2 (the OCP1 plan's given up early).
#[test]
fn warm_risk_start_takes_the_lower_j1_and_shares_its_linearisation() {
    let (p, map, mut solver, cold) = solved_case1();
    solver.shift(0.1);
    let x0 = cold.steering.states[(0.1 / p.h()).round() as usize];
    let snap = solver.snapshot();
    // a plan with a constant steering command: the one (inside the area) with the
    // highest J1 from x0
    let steer = |w: &[f64], d: f64| {
        let mut w = w.to_vec();
        for k in 0..p.intervals() {
            w[OcpProblem::ui(k) + 1] = d;
        }
        p.simulate_evaluate(&x0, &mut w, &map);
        w
    };
    let j1_of = |d: f64| {
        let mut w = steer(&solver.steering.w, d);
        let ev = p.simulate_evaluate(&x0, &mut w, &map);
        if p.position_excess(&w) == 0.0 {
            ev.j1
        } else {
            -1.0
        }
    };
    let worst = [-0.3, -0.2, -0.1, -0.05, 0.05, 0.1, 0.2, 0.3]
        .into_iter()
        .max_by(|a, b| j1_of(*a).total_cmp(&j1_of(*b)))
        .unwrap();
    let bad = |w: &[f64]| steer(w, worst);
    for spoil in ["risk", "steering"] {
        solver.restore(&snap);
        if spoil == "risk" {
            solver.risk.w = bad(&solver.risk.w);
        } else {
            solver.steering.w = bad(&solver.steering.w);
        }
        let (mut wr, mut ws) = (solver.risk.w.clone(), solver.steering.w.clone());
        let jr = p.simulate_evaluate(&x0, &mut wr, &map).j1;
        let js = p.simulate_evaluate(&x0, &mut ws, &map).j1;
        assert!(
            p.position_excess(&wr) == 0.0 && p.position_excess(&ws) == 0.0,
            "{spoil}"
        );
        let ocp2_wins = js < jr;
        assert_eq!(ocp2_wins, spoil == "risk", "J1 risk {jr} steering {js}");
        solver.new_epoch();
        let mut work = Work::default();
        let j = solver.choose_warm_risk_start(&map, &x0, &mut work);
        assert_eq!(j, js, "{spoil}");
        assert_eq!(solver.steering.w, ws, "{spoil}");
        let start = if ocp2_wins { &ws } else { &wr };
        assert_eq!(&solver.risk.w, start, "{spoil}");
        let mut fresh = Linearization::default();
        p.linearize(start, &map, &mut fresh);
        let mut states = vec![&solver.risk];
        if ocp2_wins {
            states.push(&solver.steering);
        }
        for st in states {
            let l = st.kept_linearization().expect("a kept linearisation");
            assert_eq!(l.sens, fresh.sens, "{spoil}");
            assert_eq!(l.r, fresh.r, "{spoil}");
            assert_eq!(l.jr, fresh.jr, "{spoil}");
            assert_eq!((l.j1, l.j2), (fresh.j1, fresh.j2), "{spoil}");
        }
        assert_eq!(
            work.counts.linearizations,
            1 + usize::from(ocp2_wins),
            "{spoil}"
        );
    }
}

/// OCP2's warm start when its shifted plan misses the budget: the first blend toward
/// OCP1's solution (in `WARM_BLEND` order) whose simulation from x0 is inside the area
/// and within the budget, simulated from x0; with no such blend the iterate is left
/// as it was.
#[test]
fn ocp2_starts_from_the_first_blend_within_the_budget() {
    let (p, map, mut solver, cold) = solved_case1();
    solver.shift(0.1);
    let x0 = cold.steering.states[(0.1 / p.h()).round() as usize];
    // OCP2's shifted plan spoiled by a hard constant steering (J1 far above J1*), and
    // OCP1's shifted plan simulated from x0 as the new OCP1 solution
    let steered = |d: f64| {
        let mut w = solver.steering.w.clone();
        for k in 0..p.intervals() {
            w[OcpProblem::ui(k) + 1] = d;
        }
        let j1 = p.simulate_evaluate(&x0, &mut w, &map).j1;
        let inside = p.position_excess(&w) == 0.0;
        (if inside { j1 } else { -1.0 }, w)
    };
    let (j_spoiled, w) = [-0.3, -0.2, -0.1, -0.05, 0.05, 0.1, 0.2, 0.3]
        .into_iter()
        .map(steered)
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .unwrap();
    solver.steering.w = w;
    let j_star = p.simulate_evaluate(&x0, &mut solver.risk.w, &map).j1;
    let budget = j_star + p.epsilon_for(j_star);
    assert!(j_spoiled > budget, "J1 {j_spoiled} budget {budget}");
    let (w1, w2) = (solver.risk.w.clone(), solver.steering.w.clone());
    let blend = |theta: f64| {
        let mut w: Vec<f64> = w2
            .iter()
            .zip(&w1)
            .map(|(a, b)| a + theta * (b - a))
            .collect();
        let j1 = p.simulate_evaluate(&x0, &mut w, &map).j1;
        (j1, p.position_excess(&w), w)
    };
    let want = WARM_BLEND
        .iter()
        .map(|&t| (t, blend(t)))
        .find(|(_, (j1, excess, _))| *j1 <= budget && *excess <= solver.settings.tol_feas);
    let (theta, (j1, _, w)) = want.expect("a blend within the budget on this case");
    let mut work = Work::default();
    let got = solver.blended_steering_start(&map, &x0, budget, &mut work);
    assert_eq!(got, Some((theta, j1)));
    assert!(j1 <= budget);
    assert_eq!(solver.steering.w, w);
    // no blend can meet a budget below J1*'s: nothing changes
    let before = solver.steering.w.clone();
    let none = solver.blended_steering_start(&map, &x0, -1.0, &mut work);
    assert_eq!(none, None);
    assert_eq!(solver.steering.w, before);
}
