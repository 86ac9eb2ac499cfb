//! `Start::Shifted`, the IPM's start after a real-time-iteration shift: from scratch
//! (slacks and multipliers at the shifted barrier parameter) and warm (the previous
//! solve's multipliers as floors), and its fallback to `Start::Cold`.

use super::*;

/// `Start::Shifted` (a cold start with the smaller box barrier parameter, no previous
/// solution needed): every box row starts at slack >= `SHIFTED_SLACK_MIN` with
/// `s lam = SHIFTED_MU0`; it solves random stage QPs (with and without the quadratic
/// constraint) to the KKT conditions, and a real-time-iteration cycle's two paper
/// subproblems in fewer iterations than `Start::Cold`.
#[test]
fn shifted_start_solves_and_saves_iterations_near_a_solution() {
    let mut rng = Rng::new(11);
    for case in 0..12 {
        let n = 3 + case % 9;
        let quad = case % 2 == 1;
        let mut d = random_qp(&mut rng, n, quad);
        if quad {
            // active (0.3) or inactive (3) budget, as in the cone test
            with_budget(&mut d, if case % 4 == 1 { 0.3 } else { 3.0 });
        }
        let mut ipm = RiccatiQp::new(&d, settings(1e-8));
        ipm.initialize(&d, Start::Shifted);
        for i in 0..d.bound_var.len() {
            assert!(ipm.s[i] >= SHIFTED_SLACK_MIN, "case {case} row {i}");
            let c = ipm.s[i] * ipm.lam[i];
            assert!((c - SHIFTED_MU0).abs() <= 1e-15, "case {case} row {i}: {c}");
        }
        let st = ipm.solve(&d, Start::Shifted);
        assert_eq!(
            st,
            SubproblemStatus::Solved,
            "case {case}: {:?}",
            ipm.residuals
        );
        check_kkt(&d, &ipm, 1e-6);
    }
    let (mut cold, mut shifted) = (0, 0);
    for d in paper_closed_loop_qps(8) {
        for (start, its) in [(Start::Cold, &mut cold), (Start::Shifted, &mut shifted)] {
            let mut ipm = RiccatiQp::new(&d, settings(1e-6));
            assert_eq!(ipm.solve(&d, start), SubproblemStatus::Solved, "{start:?}");
            check_kkt(&d, &ipm, 1e-4);
            *its += ipm.iterations;
        }
    }
    eprintln!("closed-loop subproblems: {cold} iterations cold, {shifted} shifted");
    assert!(shifted < cold, "{shifted} vs {cold}");
}

/// A `Start::Shifted` solve not converged within `shifted_max_iter` is solved again from
/// `Cold`: the result is a cold solve's, bit for bit, and the iterations count both.
#[test]
fn shifted_start_falls_back_to_cold_when_slow() {
    let mut rng = Rng::new(3);
    for case in 0..4 {
        let mut d = random_qp(&mut rng, 6 + case, case % 2 == 1);
        if case % 2 == 1 {
            with_budget(&mut d, 0.3);
        }
        let mut cold = RiccatiQp::new(&d, settings(1e-8));
        assert_eq!(cold.solve(&d, Start::Cold), SubproblemStatus::Solved);
        let mut set = settings(1e-8);
        set.shifted_max_iter = 2;
        let mut ipm = RiccatiQp::new(&d, set);
        assert_eq!(ipm.solve(&d, Start::Shifted), SubproblemStatus::Solved);
        assert_eq!(ipm.shifted_fallbacks, 1, "case {case}");
        assert_eq!(ipm.iterations, cold.iterations + 2, "case {case}");
        assert_eq!(ipm.z, cold.z, "case {case}");
        assert_eq!((&ipm.lam, ipm.lg), (&cold.lam, cold.lg), "case {case}");
        // within the limit: no fallback
        let mut ipm = RiccatiQp::new(&d, settings(1e-8));
        assert_eq!(ipm.solve(&d, Start::Shifted), SubproblemStatus::Solved);
        assert_eq!(
            ipm.shifted_fallbacks, 0,
            "case {case}: {} its",
            ipm.iterations
        );
    }
}

/// A warm `Start::Shifted` (the previous solve's multipliers as floors) on a perturbed
/// QP, as after a shift: the start keeps the previous box and budget multipliers where
/// they exceed the shifted start's, and the solve reaches the KKT point of a cold solve
/// of the same QP (random QPs with and without the quadratic constraint, active and
/// inactive).
#[test]
fn shifted_warm_start_reaches_the_cold_kkt_point() {
    let mut rng = Rng::new(29);
    for case in 0..12 {
        let n = 4 + case % 7;
        let quad = case % 2 == 1;
        let mut d = random_qp(&mut rng, n, quad);
        if quad {
            with_budget(&mut d, if case % 4 == 1 { 0.3 } else { 3.0 });
        }
        let mut warm = RiccatiQp::new(&d, settings(1e-8));
        assert_eq!(warm.solve(&d, Start::Cold), SubproblemStatus::Solved);
        let (lam0, lg0) = (warm.lam.clone(), warm.lg);
        // the next cycle's QP: data moved a little
        let mut d2 = d.clone();
        for k in 0..=n {
            for a in 0..width(n, k) {
                d2.grad[k][a] += 0.05 * rng.range(-1.0, 1.0);
            }
        }
        for x in d2.x_init.iter_mut() {
            *x += 0.01 * rng.range(-1.0, 1.0);
        }
        if quad {
            d2.quad_t2 *= 1.0 + 0.02 * rng.range(-1.0, 1.0);
        }
        // the start: floors from the previous multipliers
        let mut start = warm.clone();
        start.had_solution = true;
        start.initialize(&d2, Start::Shifted);
        for i in 0..d2.bound_var.len() {
            let floor = SHIFTED_MU0 / start.s[i];
            assert_eq!(start.lam[i], floor.max(lam0[i]), "case {case} row {i}");
        }
        if quad {
            assert!(start.lg >= lg0, "case {case}: {} < {lg0}", start.lg);
            assert!(start.sg > 0.0 && start.sg * start.lg >= SHIFTED_MU0 * (1.0 - 1e-12));
        }
        let st = warm.solve(&d2, Start::Shifted);
        assert_eq!(st, SubproblemStatus::Solved, "case {case}");
        assert_eq!(warm.shifted_fallbacks, 0, "case {case}");
        check_kkt(&d2, &warm, 1e-6);
        let mut cold = RiccatiQp::new(&d2, settings(1e-8));
        assert_eq!(cold.solve(&d2, Start::Cold), SubproblemStatus::Solved);
        check_kkt(&d2, &cold, 1e-6);
        let dz = rel_diff(&cold.z, &warm.z);
        assert!(dz <= 1e-5, "case {case}: z differs by {dz:.2e}");
        // without the option the shifted start ignores the previous solve
        let mut off = cold.clone();
        off.settings.shifted_warm = false;
        off.had_solution = true;
        off.initialize(&d2, Start::Shifted);
        for i in 0..d2.bound_var.len() {
            assert_eq!(off.lam[i], SHIFTED_MU0 / off.s[i], "case {case} row {i}");
        }
    }
}

/// The closed-loop paper subproblems in sequence, each from a warm `Start::Shifted`
/// after the previous one of its level (as the SQP's first subproblem after a shift):
/// every solve meets the KKT conditions and the optimal value of a cold solve of the
/// same subproblem.
#[test]
fn shifted_warm_start_solves_closed_loop_subproblems_like_cold() {
    let qps = paper_closed_loop_qps(8);
    let (mut its_warm, mut its_cold) = (0, 0);
    for level in 0..2 {
        let mut warm: Option<RiccatiQp> = None;
        for d in qps.iter().skip(level).step_by(2) {
            let mut cold = RiccatiQp::new(d, settings(1e-6));
            assert_eq!(cold.solve(d, Start::Cold), SubproblemStatus::Solved);
            check_kkt(d, &cold, 1e-4);
            let Some(w) = warm.as_mut() else {
                warm = Some(cold);
                continue;
            };
            its_cold += cold.iterations;
            assert_eq!(w.solve(d, Start::Shifted), SubproblemStatus::Solved);
            check_kkt(d, w, 1e-4);
            its_warm += w.iterations;
            // OCP1's Gauss-Newton Hessian is nearly singular along the path (z itself
            // is determined only loosely by a 1e-6 tolerance): compare the optimal value
            let (fc, fw) = (d.objective(&cold.z), d.objective(&w.z));
            let tol = 1e-5 * fc.abs().max(1.0);
            assert!(
                (fc - fw).abs() <= tol,
                "level {level}: objective {fw} vs {fc}"
            );
        }
    }
    eprintln!("closed-loop subproblems: {its_cold} iterations cold, {its_warm} warm shifted");
}
