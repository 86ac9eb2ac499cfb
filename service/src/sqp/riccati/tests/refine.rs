//! Iterative refinement of the corrector: skipped where the Newton system's residual
//! already meets `REFINE_FRAC` of the termination tolerances, and the solutions the
//! same as with refinement to `REFINE_TOL`.

use super::*;

/// The paper's closed-loop subproblems (OCP1 and OCP2 with an active risk budget: the
/// barrier terms that make refinement necessary) and random QPs with an active budget.
fn refinement_qps() -> Vec<StageQp> {
    let mut qps = paper_closed_loop_qps(3);
    let mut rng = Rng::new(23);
    for case in 0..6 {
        let mut d = random_qp(&mut rng, 4 + 3 * case, true);
        with_budget(&mut d, 0.3);
        qps.push(d);
    }
    qps
}

/// Runs the iteration of `solve_from` by hand from `Cold` and checks every corrector
/// with refinement enabled: one that took no refinement step has a Newton residual
/// within `REFINE_FRAC` of the tolerances (or `REFINE_TOL` of its right-hand side).
/// Both cases must occur. Fails if refinement were skipped on a residual above them.
#[test]
fn refinement_is_skipped_only_where_the_newton_residual_meets_the_tolerance() {
    let (mut skipped, mut refined) = (0, 0);
    let qps = refinement_qps();
    // the tighter tolerance reaches larger barrier terms (more refined correctors)
    for (q, d, tol) in [1e-6, 1e-8]
        .into_iter()
        .flat_map(|tol| qps.iter().enumerate().map(move |(q, d)| (q, d, tol)))
    {
        let mut ipm = RiccatiQp::new(d, settings(tol));
        ipm.precompute(d);
        ipm.initialize(d, Start::Cold);
        let mut converged = false;
        for _ in 0..100 {
            let res = ipm.residuals(d);
            ipm.residuals = res;
            if res.dual <= tol && res.primal <= tol && res.gap <= tol {
                converged = true;
                break;
            }
            let before = ipm.refinements;
            assert!(ipm.iterate(d).is_some(), "qp {q}: factorisation failed");
            if !ipm.need_refine {
                continue;
            }
            // the corrector's final residual (the step changes neither dz nor the system)
            let r = ipm.kkt_residual(d);
            if ipm.refinements == before {
                skipped += 1;
                assert!(
                    ipm.newton_residual_small() || r <= REFINE_TOL * ipm.rhs_scale,
                    "qp {q}: refinement skipped at residual {r:.3e} (tol {tol})"
                );
            } else {
                refined += 1;
            }
        }
        assert!(
            converged,
            "qp {q} at {tol}: not converged ({:?})",
            ipm.residuals
        );
    }
    eprintln!("correctors: {skipped} not refined, {refined} refined");
    assert!(
        skipped > 0 && refined > 0,
        "{skipped} skipped, {refined} refined"
    );
}

/// The same QPs solved with the skip and with refinement to `REFINE_TOL` only (as
/// before `REFINE_FRAC`): both solved, both at the KKT conditions, the same solution
/// and iteration count, and fewer refinement steps with the skip. Fails if a skipped
/// refinement cost accuracy or iterations.
#[test]
fn skipping_refinement_keeps_the_solution_of_full_refinement() {
    let tol = 1e-6;
    let (mut steps_skip, mut steps_full) = (0, 0);
    for (q, d) in refinement_qps().iter().enumerate() {
        let mut full = RiccatiQp::new(d, settings(tol));
        full.refine_frac = 0.0;
        assert_eq!(
            full.solve(d, Start::Cold),
            SubproblemStatus::Solved,
            "qp {q}"
        );
        let mut skip = RiccatiQp::new(d, settings(tol));
        assert_eq!(
            skip.solve(d, Start::Cold),
            SubproblemStatus::Solved,
            "qp {q}"
        );
        check_kkt(d, &skip, 1e-4);
        assert!(
            skip.iterations <= full.iterations,
            "qp {q}: {} iterations with the skip, {} without",
            skip.iterations,
            full.iterations
        );
        let (ff, fs) = (d.objective(&full.z), d.objective(&skip.z));
        assert!(
            (ff - fs).abs() <= 1e-6 * ff.abs().max(1.0),
            "qp {q}: objective {fs} vs {ff}"
        );
        let dl = (full.lg - skip.lg).abs() / full.lg.abs().max(1.0);
        assert!(
            dl <= 1e-4,
            "qp {q}: budget multiplier {} vs {}",
            skip.lg,
            full.lg
        );
        steps_skip += skip.refinements;
        steps_full += full.refinements;
    }
    eprintln!("refinement steps: {steps_skip} with the skip, {steps_full} without");
    assert!(steps_skip < steps_full, "{steps_skip} vs {steps_full}");
}

/// The Newton system's residual of a stage by `Q`'s rows as columns (`SYM`, taken when
/// every `H_k` is symmetric bit for bit) gives the plain loop's bits, with and without
/// the quadratic constraint's term; the symmetry test takes the fast path on symmetric
/// Hessians only. Fails if the vectorised sums change an operation's order.
#[test]
fn symmetric_kkt_residual_matches_the_plain_loop_bit_for_bit() {
    use super::super::stage::{KktStage, Transposed};
    let mut rng = Rng::new(41);
    let mut d = random_qp(&mut rng, 6, true);
    let tr = Transposed::of(&d);
    assert!(tr.hess_symmetric, "random_qp's Hessians are symmetric");
    let mut v = |len: usize| -> Vec<f64> { (0..len).map(|_| rng.range(-2.0, 2.0)).collect() };
    for k in 0..6 {
        let (zk, pik, pin, qlin, ag, re) = (v(NXU + NX), v(NX), v(NX), v(NXU), v(NXU), v(NX));
        let stage = KktStage {
            q: &d.hess[k],
            d: &d.dynamics[k],
            dt: &tr.dynamics[k],
            zk: zk[..].try_into().expect("12"),
            pik: pik[..].try_into().expect("5"),
            pin: pin[..].try_into().expect("5"),
            qlin: qlin[..].try_into().expect("7"),
            ag: ag[..].try_into().expect("7"),
            re: re[..].try_into().expect("5"),
        };
        let run = |quad: bool, sym: bool| {
            let (mut rq, mut rc) = ([0.0; NXU], [0.0; NX]);
            match (quad, sym) {
                (true, true) => stage.residual::<true, true>(0.7, &mut rq, &mut rc),
                (true, false) => stage.residual::<true, false>(0.7, &mut rq, &mut rc),
                (false, true) => stage.residual::<false, true>(0.7, &mut rq, &mut rc),
                (false, false) => stage.residual::<false, false>(0.7, &mut rq, &mut rc),
            }
            let bits: Vec<u64> = rq.iter().chain(&rc).map(|x| x.to_bits()).collect();
            assert!(rq.iter().any(|x| *x != 0.0), "stage {k}: a zero residual");
            bits
        };
        for quad in [false, true] {
            assert_eq!(run(quad, true), run(quad, false), "stage {k}, quad {quad}");
        }
    }
    d.hess[2][0][1] += 1e-9;
    assert!(
        !Transposed::of(&d).hess_symmetric,
        "an asymmetric H_k took the fast path"
    );
}
