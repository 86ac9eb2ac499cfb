//! The stall test of the interior-point iteration: it ends solves without progress
//! and leaves converging ones alone.

use super::*;

/// Solves `d` from `start` with and without the stall test.
fn with_and_without_stall_test(
    d: &StageQp,
    tol: f64,
    start: Start,
) -> ((SubproblemStatus, RiccatiQp), (SubproblemStatus, RiccatiQp)) {
    let mut off = settings(tol);
    off.stall_test = false;
    let mut a = RiccatiQp::new(d, off);
    let mut b = RiccatiQp::new(d, settings(tol));
    ((a.solve(d, start), a), (b.solve(d, start), b))
}

/// QPs built to stall: a tolerance below what rounding lets any iterate reach, so that
/// after the first ~15 iterations no residual falls any more. Without the stall test
/// each solve runs to the iteration limit (100); with it, each ends after about 25 with
/// the status and the best iterate it had at the limit, including `Failed` (seed 14 at
/// 1e-30: neither solved at the reduced tolerances nor primal infeasible).
#[test]
fn a_solve_without_progress_ends_early_with_the_status_of_the_limit() {
    let mut failed = 0;
    for (seed, tol) in [
        (4, 1e-17),
        (12, 1e-17),
        (16, 1e-20),
        (14, 1e-30),
        (22, 1e-30),
    ] {
        let mut rng = Rng::new(seed);
        let mut d = random_qp(&mut rng, 10, seed % 2 == 1);
        if d.quad {
            with_budget(&mut d, 0.3);
        }
        let ((st_off, off), (st_on, on)) = with_and_without_stall_test(&d, tol, Start::Cold);
        assert_eq!(
            off.iterations, 100,
            "seed {seed}: the limit without the test"
        );
        assert_eq!((off.stalls, on.stalls), (0, 1), "seed {seed}");
        assert!(on.iterations < 35, "seed {seed}: {} its", on.iterations);
        assert_eq!(st_on, st_off, "seed {seed}");
        assert!(rel_diff(&on.z, &off.z) < 1e-9, "seed {seed}");
        assert!(rel_diff(&on.lam, &off.lam) < 1e-9, "seed {seed}");
        failed += usize::from(st_on == SubproblemStatus::Failed);
    }
    assert_eq!(failed, 1, "the seed-14 case ends failed");
}

/// The stall test on solves that converge: random QPs (with and without the budget,
/// cold and shifted, three tolerances) and the paper's real-time-iteration subproblems
/// end at the same iteration with bit-identical solutions, except where a solve stops
/// improving on its best iterate for 10 iterations (one random QP at 1e-8: the best
/// iterate after 8 iterations has its gap at 3.3e-8, the next 20 iterates jump with
/// stationarity residuals up to 3.3 before the 29th converges); that one ends with the
/// same status, its best iterate, which meets the reduced tolerances.
#[test]
fn the_stall_test_leaves_converging_solves_alone() {
    let mut qps = paper_cycle_qps();
    let mut rng = Rng::new(11);
    for case in 0..16 {
        let mut d = random_qp(&mut rng, 12 + case % 5, case % 2 == 1);
        if d.quad {
            with_budget(&mut d, 0.2 + 0.05 * case as f64);
        }
        qps.push(d);
    }
    let mut ended = 0;
    for (i, d) in qps.iter().enumerate() {
        for (tol, start) in [
            (1e-8, Start::Cold),
            (1e-6, Start::Shifted),
            (1e-3, Start::Cold),
        ] {
            let ((st_off, off), (st_on, on)) = with_and_without_stall_test(d, tol, start);
            assert_eq!(st_off, SubproblemStatus::Solved, "qp {i}");
            assert_eq!(st_on, st_off, "qp {i} tol {tol}");
            if on.stalls == 0 {
                assert_eq!(on.iterations, off.iterations, "qp {i} tol {tol}");
                assert_eq!(
                    (&on.z, &on.lam, on.lg),
                    (&off.z, &off.lam, off.lg),
                    "qp {i}"
                );
            } else {
                ended += 1;
                assert!(on.iterations < off.iterations, "qp {i} tol {tol}");
            }
            let reduced = (0.1 * tol.sqrt()).max(tol);
            check_kkt(d, &on, 10.0 * reduced.max(1e-6));
        }
    }
    assert!(
        ended <= 1,
        "{ended} converging solves ended by the stall test"
    );
}

/// The stall test on residuals recorded in the latency bench's closed loop (OCP2,
/// tol 1e-6): the gap settles into a period-4 oscillation between 0.07 and 0.15 from
/// iteration 25 on (the primal residual at 1e-10, two box rows of one steering rate
/// taking turns limiting the step), which ran for all 100 iterations before the solve
/// was called failed; the test ends it within 10 iterations of the last real progress.
/// A converging solve of the same bench (tol 1e-3) whose stationarity and gap stay flat
/// for 15 iterations while its primal residual falls is left alone.
#[test]
fn the_stall_test_ends_the_recorded_oscillation_and_not_a_slow_solve() {
    let stalled: [[f64; 3]; 29] = [
        [69.7, 2.24e-3, 2942.0],
        [60.2, 1.94e-3, 861.0],
        [10.0, 3.25e-4, 589.0],
        [1.96, 6.40e-5, 23.6],
        [1.80, 5.90e-5, 24.0],
        [0.498, 1.71e-5, 5.76],
        [0.376, 1.33e-5, 5.90],
        [0.150, 5.04e-6, 2.18],
        [0.106, 3.18e-6, 2.19],
        [0.110, 1.12e-6, 0.766],
        [0.0632, 6.33e-7, 0.817],
        [0.0418, 2.74e-7, 0.376],
        [0.0199, 1.25e-7, 0.432],
        [0.0148, 4.94e-8, 0.179],
        [6.14e-3, 2.07e-8, 0.248],
        [4.21e-3, 9.76e-9, 0.127],
        [1.85e-3, 3.53e-9, 0.196],
        [1.78e-3, 1.58e-9, 0.0880],
        [5.88e-4, 6.50e-10, 0.161],
        [5.88e-4, 3.50e-10, 0.0866],
        [6.66e-4, 2.14e-10, 0.157],
        [7.45e-4, 1.47e-10, 0.0734],
        [2.30e-4, 1.58e-10, 0.147],
        [3.08e-4, 1.01e-10, 0.0808],
        [6.23e-4, 1.41e-10, 0.151],
        [6.64e-4, 1.09e-10, 0.0720],
        [1.98e-4, 1.45e-10, 0.145],
        [2.81e-4, 9.40e-11, 0.0808],
        [6.25e-4, 1.39e-10, 0.151],
    ];
    let res = |r: &[f64; 3]| Residuals {
        dual: r[0],
        primal: r[1],
        gap: r[2],
    };
    let mut watch = StallWatch::new(true);
    // the recorded iterations, then the oscillation's period repeated
    let fired = (0..100u32).find(|&it| {
        let i = it as usize;
        let r = if i < stalled.len() {
            stalled[i]
        } else {
            stalled[stalled.len() - 4 + (i - stalled.len()) % 4]
        };
        watch.stalled(it, res(&r), 1e-6)
    });
    assert_eq!(fired, Some(32), "the last progress: the stationarity at 22");
    let slow: [[f64; 3]; 27] = [
        [1.24, 2.15e-2, 451.0],
        [1.28, 3.99e-2, 1.09],
        [12.2, 4.69e-2, 0.876],
        [7.07, 5.20e-2, 0.741],
        [9.30, 2.41e-2, 0.274],
        [9.94, 1.82e-2, 0.242],
        [16.7, 1.13e-2, 0.200],
        [15.0, 9.36e-3, 0.179],
        [14.5, 6.50e-3, 0.165],
        [16.9, 4.72e-3, 0.158],
        [19.2, 3.38e-3, 0.135],
        [19.0, 2.52e-3, 0.130],
        [20.4, 1.88e-3, 0.125],
        [24.6, 1.35e-3, 0.124],
        [26.2, 1.07e-3, 0.130],
        [23.5, 8.09e-4, 0.132],
        [23.7, 5.35e-4, 0.118],
        [42.3, 3.63e-4, 0.129],
        [46.3, 2.11e-4, 0.133],
        [49.4, 1.42e-4, 0.106],
        [94.2, 6.68e-5, 0.105],
        [88.7, 4.19e-5, 0.0757],
        [73.7, 2.89e-5, 0.0657],
        [69.7, 1.09e-5, 0.0556],
        [35.8, 8.90e-7, 0.0317],
        [0.130, 2.06e-8, 3.85e-4],
        [5.40e-4, 1.27e-10, 1.02e-4],
    ];
    let mut watch = StallWatch::new(true);
    for (it, r) in slow.iter().enumerate() {
        assert!(!watch.stalled(it as u32, res(r), 1e-3), "iteration {it}");
    }
}
