//! The Riccati solve of two right-hand sides in one sweep (the predictor and the
//! quadratic constraint's `y2`).

use super::*;

/// `solve_n` with two right-hand sides gives, bit for bit, what two `solve` calls give
/// (random factorisations from solved QPs, random right-hand sides, both scalings and
/// a zero `cs` as for `y2`). Fails if the interleaving changed an operation's order.
#[test]
fn two_right_hand_sides_in_one_sweep_match_two_solves_bit_for_bit() {
    let mut rng = Rng::new(31);
    for case in 0..8 {
        let n = 2 + 5 * case;
        let mut d = random_qp(&mut rng, n, true);
        with_budget(&mut d, 0.3);
        let mut ipm = RiccatiQp::new(&d, settings(1e-6));
        assert_eq!(ipm.solve(&d, Start::Cold), SubproblemStatus::Solved);
        let (nz, npi) = (d.nz(), NX * (n + 1));
        let vec = |rng: &mut Rng, len| (0..len).map(|_| rng.range(-3.0, 3.0)).collect();
        let (q1, c1, q2, c2): (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) = (
            vec(&mut rng, nz),
            vec(&mut rng, npi),
            vec(&mut rng, nz),
            vec(&mut rng, npi),
        );
        let (qs1, cs1, qs2, cs2) = (1.0, -1.0, -1.0, if case % 2 == 0 { 0.0 } else { 0.5 });
        let mut one = [vec![0.0; nz], vec![0.0; npi], vec![0.0; nz], vec![0.0; npi]];
        let fac = &mut ipm.fac;
        let [z1, p1, z2, p2] = &mut one;
        fac.solve(&d.dynamics, &q1, qs1, &c1, cs1, z1, p1);
        fac.solve(&d.dynamics, &q2, qs2, &c2, cs2, z2, p2);
        let mut two = [vec![0.0; nz], vec![0.0; npi], vec![0.0; nz], vec![0.0; npi]];
        let [y1, r1, y2, r2] = &mut two;
        let rhs = |q, qs, c, cs| super::super::factor::Rhs { q, qs, c, cs };
        fac.solve_n(
            &d.dynamics,
            [rhs(&q1, qs1, &c1, cs1), rhs(&q2, qs2, &c2, cs2)],
            [(&mut y1[..], &mut r1[..]), (&mut y2[..], &mut r2[..])],
        );
        for (a, b) in one.iter().zip(&two) {
            assert!(a.iter().any(|v| *v != 0.0), "case {case}: a zero solution");
            let same = a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
            assert!(same, "case {case}: the sweep differs from the solves");
        }
    }
}

/// The budget blocks' `R'R` by rows ([`super::super::ipm::gram_rows`]) equals, bit for
/// bit, the scalar `(0..w).map(|i| r[i][a] * r[i][b]).sum()` it replaced (random
/// upper-triangular and full blocks with +0, -0, tiny and huge entries, both widths),
/// and leaves the entries outside the leading block untouched.
#[test]
fn budget_gram_rows_match_the_scalar_sums_bit_for_bit() {
    use super::super::ipm::gram_rows;
    let mut rng = Rng::new(77);
    let pick = |rng: &mut Rng| match (rng.unit() * 8.0) as u32 {
        0 => 0.0,
        1 => -0.0,
        2 => rng.range(-1e-160, 1e-160),
        3 => rng.range(-1e150, 1e150),
        _ => rng.range(-3.0, 3.0),
    };
    for case in 0..400 {
        let upper = case % 2 == 0;
        let mut r = [[0.0; NXU]; NXU];
        for i in 0..NXU {
            for c in 0..NXU {
                r[i][c] = if upper && c < i { 0.0 } else { pick(&mut rng) };
            }
        }
        for w in [NX, NXU] {
            let mut out = [[f64::NAN; NXU]; NXU];
            if w == NX {
                gram_rows::<NX>(&r, &mut out);
            } else {
                gram_rows::<NXU>(&r, &mut out);
            }
            for a in 0..NXU {
                for b in 0..NXU {
                    if a < w && b < w {
                        let want: f64 = (0..w).map(|i| r[i][a] * r[i][b]).sum();
                        assert_eq!(
                            out[a][b].to_bits(),
                            want.to_bits(),
                            "case {case} w {w} ({a}, {b})"
                        );
                    } else {
                        assert!(
                            out[a][b].is_nan(),
                            "entry ({a}, {b}) outside {w}x{w} written"
                        );
                    }
                }
            }
        }
    }
}
