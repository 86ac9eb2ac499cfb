//! Tests of the level: each step of the state machine and its decisions.

use super::machine::Level;
use super::*;
use crate::sqp::subproblem::StepModel;
use crate::sqp::tests::{bump_field, case};

fn point(f: f64, viol: f64, merit: f64) -> Point {
    Point {
        f,
        excess: 0.0,
        j1: f,
        j2: 2.0 * f,
        viol,
        merit,
    }
}

fn model(stat: f64, step: f64, q_dw: f64, dw_p_dw: f64) -> StepModel {
    StepModel {
        stationarity: stat,
        gradient_scale: 1.0,
        step,
        q_dw,
        dw_p_dw,
    }
}

/// The best iterate: feasible before infeasible, then the lower objective (the merit
/// among infeasible ones); it replaces the last iterate only if it beats it.
#[test]
fn best_iterate_prefers_feasible_then_lower_cost() {
    let tol = 1e-6;
    let mut best = BestIterate::new(3);
    best.consider(&[1.0; 3], &point(5.0, 1.0, 9.0), tol);
    best.consider(&[2.0; 3], &point(4.0, 1.0, 10.0), tol); // worse merit
    assert_eq!(best.w, [1.0; 3]);
    best.consider(&[3.0; 3], &point(7.0, 0.0, 7.0), tol); // first feasible
    assert_eq!(best.w, [3.0; 3]);
    best.consider(&[4.0; 3], &point(1.0, 1.0, 1.0), tol); // infeasible never wins
    best.consider(&[5.0; 3], &point(6.0, 0.0, 6.0), tol);
    assert_eq!((best.w.as_slice(), best.j1), ([5.0; 3].as_slice(), 6.0));
    let mut last = LevelReport::start();
    (last.j1, last.j2, last.violation) = (6.5, 13.0, 0.0);
    assert!(best.beats(&last, Stage::Risk, tol));
    assert!(best.beats(&last, Stage::Steering, tol));
    last.j1 = 5.0;
    assert!(!best.beats(&last, Stage::Risk, tol));
    last.violation = 1.0; // an infeasible last iterate loses to a feasible best
    assert!(best.beats(&last, Stage::Risk, tol));
    last.j1 = f64::NAN;
    assert!(best.beats(&last, Stage::Risk, tol));
    best.clear();
    assert!(!best.beats(&last, Stage::Risk, tol));
}

/// The convergence check: a feasible point with a small gradient, a small step, (OCP1) a
/// small predicted J1 decrease or (warm) a small prediction converges; a loose
/// subproblem is confirmed by an exact one; an infeasible point never converges.
#[test]
fn convergence_check_names_the_test_that_ended_the_level() {
    let set = SqpSettings::default();
    let feasible = point(1.0, 0.0, 1.0);
    let far = model(1.0, 1.0, -1.0, 1.0); // pred 0.5
    let judge = |cur: &Point, m: &StepModel, stage, warm, loose| {
        Convergence::judge(&set, stage, cur, m, 1e-2, (None, warm), loose)
    };
    use Convergence::*;
    assert_eq!(
        judge(&feasible, &far, Stage::Steering, None, false),
        Continue
    );
    let flat = model(0.1 * set.tol_kkt, 1.0, -1.0, 1.0);
    let done = Converged { warm_stop: false };
    assert_eq!(judge(&feasible, &flat, Stage::Steering, None, false), done);
    let short = model(1.0, 0.1 * set.tol_step, -1.0, 1.0);
    assert_eq!(judge(&feasible, &short, Stage::Steering, None, false), done);
    let tiny = model(1.0, 1.0, -1e-12, 0.0);
    assert_eq!(judge(&feasible, &tiny, Stage::Risk, None, false), done);
    assert_eq!(
        judge(&feasible, &tiny, Stage::Steering, None, false),
        Continue
    );
    let warm = Some(1.0);
    let warm_done = Converged { warm_stop: true };
    assert_eq!(
        judge(&feasible, &far, Stage::Steering, warm, false),
        warm_done
    );
    assert_eq!(
        judge(&feasible, &far, Stage::Steering, warm, true),
        Continue
    );
    assert_eq!(
        judge(&feasible, &flat, Stage::Risk, None, true),
        ConfirmExact
    );
    let infeasible = point(1.0, 1.0, 2.0);
    assert_eq!(
        judge(&infeasible, &flat, Stage::Risk, None, false),
        Continue
    );
    let over = Point {
        excess: 1e-3,
        ..feasible
    };
    assert_eq!(judge(&over, &flat, Stage::Steering, None, false), Continue);
    // OCP2's cold J2 test (`tol_j2`): a prediction within the threshold ends the level
    // as a cold test (not a warm stop), only from an exact subproblem at a feasible point
    let j2 = |cur: &Point, m: &StepModel, t: f64, loose| {
        Convergence::judge(&set, Stage::Steering, cur, m, 1e-2, (Some(t), None), loose)
    };
    assert_eq!(j2(&feasible, &far, 1.0, false), done);
    assert_eq!(j2(&feasible, &far, 0.25, false), Continue);
    assert_eq!(j2(&feasible, &far, 1.0, true), Continue);
    assert_eq!(j2(&over, &far, 1.0, false), Continue);
}

/// The penalty update: rho rises to 1.1 the largest equality multiplier (plus 1e-4),
/// rho_r (OCP2) to 1.1 the budget multiplier, and neither ever falls.
#[test]
fn penalties_rise_to_the_multipliers_and_never_fall() {
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let set = SqpSettings::default();
    for stage in [Stage::Risk, Stage::Steering] {
        let st = SqpState::new(&p, stage, &set);
        let rows = st.subproblem.layout();
        let mut z = vec![0.0; rows.soc_row + 1];
        z[3] = -2.0;
        z[rows.soc_row] = 8.0;
        let (rho, rho_r) = updated_penalties((1.0, 1.0), &z, rows, 4.0);
        assert_eq!(rho, 1.1 * 2.0 + 1e-4);
        let want_r = if stage == Stage::Steering {
            1.1 * 2.0 + 1e-4
        } else {
            1.0
        };
        assert_eq!(rho_r, want_r, "{stage:?}");
        assert_eq!(updated_penalties((50.0, 60.0), &z, rows, 4.0), (50.0, 60.0));
    }
}

/// The descent rule for rho_r: an uphill OCP2 step from an iterate over the budget
/// (restoring `e` to `tol_feas` below the budget costs more J2 than `rho_r e` credits)
/// raises rho_r to `(q'dw + dw'P dw / 2) / (e / 2)`, so the merit's direction is
/// negative; within the budget, or with a step already downhill, rho_r stays.
#[test]
fn risk_penalty_rises_until_the_restoring_step_descends() {
    let uphill = model(1e-2, 1e-1, 0.04, 0.004);
    let e = 1e-9;
    let rho_r = descent_risk_penalty(5e4, &uphill, e);
    assert_eq!(rho_r, 0.042 / (0.5 * e) + 1e-4);
    assert!(uphill.q_dw - rho_r * e < 0.0);
    assert_eq!(descent_risk_penalty(5e4, &uphill, 0.0), 5e4);
    let downhill = model(1e-2, 1e-1, -0.04, 0.004);
    assert_eq!(descent_risk_penalty(5e4, &downhill, e), 5e4);
    // a large excess: the multiplier rule's rho_r already pays for the step
    assert_eq!(descent_risk_penalty(5e4, &uphill, 1e-3), 5e4);
}

/// Levenberg-Marquardt: a full step divides mu by 10, a shortened one doubles it,
/// within the settings' limits; Armijo accepts a sufficient decrease only.
#[test]
fn regularisation_and_armijo_follow_the_step() {
    let set = SqpSettings::default();
    let mu = 1e-3;
    assert_eq!(
        regularization_after_step(mu, 1.0, &set),
        (mu / 10.0).max(set.regularization_min)
    );
    assert_eq!(regularization_after_step(mu, 0.5, &set), 2.0 * mu);
    let min = set.regularization_min;
    assert_eq!(regularization_after_step(min, 1.0, &set), min);
    let max = set.regularization_max;
    assert_eq!(regularization_after_step(max, 0.5, &set), max);
    assert!(armijo_accepts(0.9, 1.0, 1.0, -1.0, 1e-4));
    assert!(!armijo_accepts(1.0, 1.0, 1.0, -1.0, 1e-4));
    assert!(!armijo_accepts(f64::NAN, 1.0, 1.0, -1.0, 1e-4));
    assert!(armijo_accepts(1.0, 1.0, 1.0, 0.0, 1e-4));
}

/// The steps on a real level (paper case 1's OCP1 from a rollout): the first
/// linearisation is made, the second at the same point in the same call reused; the
/// subproblem counts an iteration and its multipliers; the line search accepts a step
/// with Armijo's decrease of the merit, which the iterate and the best iterate take.
#[test]
fn the_steps_of_one_iteration() {
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let map = bump_field(17.0);
    let set = SqpSettings::default();
    let mut st = SqpState::new(&p, Stage::Risk, &set);
    st.w = p.rollout(&p.x0, [-2.0, 0.1]);
    let call = LevelCall {
        problem: &p,
        map: &map,
        x0: &p.x0,
        budget: 0.0,
        max_iter: 10,
        deadline: None,
        settings: &set,
    };
    let mut level = Level::new(&mut st, &call);
    level.start();
    let (costs, cur) = level.linearise();
    let (again, cur2) = level.linearise();
    assert_eq!((costs, cur), (again, cur2));
    assert_eq!(level.report().linearizations, 1);
    let model = level.solve_subproblem(&cur).expect("solved");
    assert_eq!(level.report().iterations, 1);
    assert_eq!(level.check_convergence(&cur, &model), Convergence::Continue);
    level.update_penalties(&cur, &model);
    let search = level.line_search(&costs, &model);
    let tp = search.accepted.expect("a step");
    assert!(tp.merit < cur.merit);
    assert_eq!(level.accept(&tp, &search, &model), None);
    let rep = level.report();
    assert_eq!((rep.j1, rep.violation), (tp.j1, tp.viol));
    assert_eq!(st.lin_reuses, 1);
    let zeq = st.z[..NX * (p.intervals() + 1)]
        .iter()
        .fold(0.0f64, |a, v| a.max(v.abs()));
    assert!(st.penalty >= 1.1 * zeq + 1e-4 && st.penalty >= set.penalty_init);
}

/// A level that runs out of iterations returns its best iterate, which is the last
/// accepted one unless a worse point came after it.
#[test]
fn a_level_out_of_iterations_keeps_the_best_iterate() {
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let map = bump_field(17.0);
    let set = SqpSettings::default();
    let mut st = SqpState::new(&p, Stage::Risk, &set);
    st.w = p.rollout(&p.x0, [-2.0, 0.1]);
    let call = LevelCall {
        problem: &p,
        map: &map,
        x0: &p.x0,
        budget: 0.0,
        max_iter: 1,
        deadline: None,
        settings: &set,
    };
    let rep = st.solve(&call);
    assert_eq!(rep.status, SolveStatus::MaxIterations);
    assert_eq!(rep.iterations, 1);
    let ev = p.evaluate(&st.w, &map);
    assert_eq!((ev.j1, ev.j2), (rep.j1, rep.j2));
    assert!(rep.j1 <= st.best.j1 || !st.best.held);
}

/// A linearisation the SQP reuses (the accepted full step's, or OCP1's handed to
/// OCP2) equals a fresh one at the same point, bit for bit.
#[test]
fn reused_linearisations_equal_fresh_ones() {
    use crate::sqp::{SqpSettings, TwoLevelSolver};
    let p = OcpProblem::from_scenario(&crate::sqp::tests::case(1)).unwrap();
    let map = crate::sqp::tests::bump_field(17.0);
    let mut solver = TwoLevelSolver::new(&p, SqpSettings::default()).unwrap();
    let cold = solver.solve(&map, p.x0);
    assert!(cold.result.status[0].is_usable());
    solver.shift(0.1);
    let warm = solver.solve_warm(&map, cold.steering.states[2]);
    assert!(warm.result.warm);
    let mut reuses = 0;
    let mut checked = 0;
    for stage in [Stage::Risk, Stage::Steering] {
        let st = solver.state(stage);
        reuses += st.lin_reuses;
        if st.lin_epoch != st.epoch || st.lin_w.is_empty() {
            continue;
        }
        let mut fresh = Linearization::default();
        p.linearize(&st.lin_w, &map, &mut fresh);
        let l = &st.lin;
        assert_eq!(l.defects, fresh.defects, "{stage:?}");
        assert_eq!(l.sens, fresh.sens, "{stage:?}");
        assert_eq!(l.r, fresh.r, "{stage:?}");
        assert_eq!(l.jr, fresh.jr, "{stage:?}");
        assert_eq!((l.j1, l.j2), (fresh.j1, fresh.j2), "{stage:?}");
        // the iterates are simulations: no defects at all
        assert!(l.defects.iter().all(|&d| d == 0.0), "{stage:?}");
        checked += 1;
    }
    assert!(
        checked > 0 && reuses > 0,
        "checked {checked} reuses {reuses}"
    );
}

/// The level's buffers (iterate, trial, best iterate) are allocated once, with the
/// state: solve calls only swap them.
#[test]
fn solves_reuse_the_level_buffers() {
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let map = bump_field(17.0);
    let set = SqpSettings::default();
    let mut st = SqpState::new(&p, Stage::Risk, &set);
    st.w = p.rollout(&p.x0, [-2.0, 0.1]);
    st.w.reserve_exact(0);
    let buffers = |st: &SqpState| {
        let mut b = [st.w.as_ptr(), st.trial.as_ptr(), st.best.w.as_ptr()];
        b.sort();
        b
    };
    let call = LevelCall {
        problem: &p,
        map: &map,
        x0: &p.x0,
        budget: 0.0,
        max_iter: 3,
        deadline: None,
        settings: &set,
    };
    st.solve(&call);
    let before = buffers(&st);
    for max_iter in [1, 4] {
        st.solve(&LevelCall { max_iter, ..call });
        assert_eq!(buffers(&st), before);
    }
}

/// A subproblem the solver fails on is no end of the level: the solve says so
/// (`Err(None)`), and the level goes on with more regularisation instead of ending
/// with `NumericalFailure` at that iteration.
#[test]
fn a_failed_subproblem_retries_with_more_damping() {
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let map = bump_field(17.0);
    // three interior-point iterations reach a primal but no dual solution: the first
    // solve fails (neither solved nor infeasible)
    let set = SqpSettings::builder().qp_max_iter(3).build().unwrap();
    let mut st = SqpState::new(&p, Stage::Risk, &set);
    st.w = p.rollout(&p.x0, [-2.0, 0.1]);
    let call = LevelCall {
        problem: &p,
        map: &map,
        x0: &p.x0,
        budget: 0.0,
        max_iter: 20,
        deadline: None,
        settings: &set,
    };
    let mut level = Level::new(&mut st, &call);
    level.start();
    let (_, cur) = level.linearise();
    let first = level.solve_subproblem(&cur);
    assert!(matches!(first, Err(None)), "{first:?}");
    let rep = st.solve(&call);
    assert!(rep.iterations > 1, "{rep:?}");
    assert!(
        st.regularization > set.regularization,
        "{}",
        st.regularization
    );
}
