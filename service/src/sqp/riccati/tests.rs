//! Tests of the Riccati interior-point solver: KKT conditions on random
//! stage-structured QPs (boxes active and inactive, random dynamics), agreement with
//! clarabel, the cone form (active and inactive budget), warm start, and the
//! factorisation against a dense solve of the same KKT system; `Start::Shifted` in
//! `tests/shifted.rs`.

#![allow(clippy::needless_range_loop)]

use clarabel::solver::SupportedConeT;

use super::factor::Factor;
use super::ipm::{Residuals, StallWatch};
use super::*;
use crate::model::NU;
use crate::sqp::qp::{Pattern, Qp, QpTolerances};

/// xorshift64*: deterministic test randomness without a crate.
pub(crate) struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let v = self.0.wrapping_mul(0x2545_F491_4F6C_DD1D);
        (v >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in [a, b).
    pub fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.unit()
    }
}

fn width(n: usize, k: usize) -> usize {
    if k < n { NXU } else { NX }
}

/// A random stage QP: random dynamics near a discretised double integrator, random
/// PSD Hessians (some nearly singular, like Gauss-Newton blocks), random linear costs
/// pulling against random one- and two-sided boxes on controls and on states k >= 1.
fn random_qp(rng: &mut Rng, n: usize, quad: bool) -> StageQp {
    let mut bounds = Vec::new();
    for k in 0..n {
        for c in 0..NU {
            bounds.push((NXU * k + NX + c, 1.0));
            bounds.push((NXU * k + NX + c, -1.0));
        }
    }
    for k in 1..=n {
        for c in [0usize, 1, 3] {
            bounds.push((NXU * k + c, -1.0));
            if c != 3 {
                bounds.push((NXU * k + c, 1.0));
            }
        }
    }
    let mut d = StageQp::new(n, &bounds, quad);
    for k in 0..=n {
        let w = width(n, k);
        // H = 2 (L'L + mu I), L random 3 x w (rank deficient) or w x w
        let rows = if rng.unit() < 0.5 { 3 } else { w };
        let mut l = [[0.0; NXU]; NXU];
        for row in l.iter_mut().take(rows) {
            for v in row.iter_mut().take(w) {
                *v = rng.range(-1.0, 1.0);
            }
        }
        let mu = 10f64.powf(rng.range(-6.0, -2.0));
        for a in 0..w {
            for b in 0..w {
                let v: f64 = (0..rows).map(|i| l[i][a] * l[i][b]).sum();
                d.hess[k][a][b] = 2.0 * (v + if a == b { mu } else { 0.0 });
            }
            d.grad[k][a] = rng.range(-3.0, 3.0);
        }
        if quad {
            for a in 0..w {
                for b in a..w {
                    d.quad_r[k][a][b] = rng.range(-0.5, 0.5);
                }
                d.quad_d[k][a] = rng.range(-0.3, 0.3);
            }
        }
    }
    for k in 0..n {
        let s = &mut d.dynamics[k];
        for i in 0..NX {
            s[i][i] = 1.0;
            for a in 0..NXU {
                s[i][a] += rng.range(-0.15, 0.15);
            }
        }
        for i in 0..NX {
            d.offset[k][i] = rng.range(-0.05, 0.05);
        }
    }
    for v in d.x_init.iter_mut() {
        *v = rng.range(-0.5, 0.5);
    }
    // a feasible reference: random controls simulated from x_init; every bound holds
    // it with a random margin in (0.02, 1.5), so with the costs above some bounds are
    // active at the solution, some not
    let mut zref = vec![0.0; d.nz()];
    zref[..NX].copy_from_slice(&d.x_init);
    for k in 0..n {
        for c in 0..NU {
            zref[NXU * k + NX + c] = rng.range(-0.5, 0.5);
        }
        for i in 0..NX {
            zref[NXU * (k + 1) + i] = (0..NXU)
                .map(|a| d.dynamics[k][i][a] * zref[NXU * k + a])
                .sum::<f64>()
                + d.offset[k][i];
        }
    }
    for i in 0..bounds.len() {
        d.bound_rhs[i] = d.bound_sign[i] * zref[d.bound_var[i]] + rng.range(0.02, 1.5);
    }
    d
}

/// The same QP for clarabel: `min 1/2 z'Pz + q'z, b - Az in K`.
fn clarabel_of(d: &StageQp, tol: f64) -> Qp {
    let n = d.intervals();
    let nz = d.nz();
    let (mut pr, mut pc, mut pv) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..=n {
        let w = width(n, k);
        for a in 0..w {
            for b in a..w {
                pr.push(NXU * k + a);
                pc.push(NXU * k + b);
                pv.push(d.hess[k][a][b]);
            }
        }
    }
    let (mut ar, mut ac, mut av, mut bv) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for i in 0..NX {
        ar.push(i);
        ac.push(i);
        av.push(1.0);
        bv.push(d.x_init[i]);
    }
    for k in 0..n {
        for i in 0..NX {
            let row = NX * (k + 1) + i;
            for a in 0..NXU {
                ar.push(row);
                ac.push(NXU * k + a);
                av.push(-d.dynamics[k][i][a]);
            }
            ar.push(row);
            ac.push(NXU * (k + 1) + i);
            av.push(1.0);
            bv.push(d.offset[k][i]);
        }
    }
    let neq = bv.len();
    for i in 0..d.bound_var.len() {
        ar.push(bv.len());
        ac.push(d.bound_var[i]);
        av.push(d.bound_sign[i]);
        bv.push(d.bound_rhs[i]);
    }
    let mut cones = vec![
        SupportedConeT::ZeroConeT(neq),
        SupportedConeT::NonnegativeConeT(d.bound_var.len()),
    ];
    if d.quad {
        let row0 = bv.len();
        bv.push(d.quad_t2.sqrt());
        for k in 0..=n {
            let w = width(n, k);
            for a in 0..w {
                let row = bv.len();
                for b in 0..w {
                    if d.quad_r[k][a][b] != 0.0 {
                        ar.push(row);
                        ac.push(NXU * k + b);
                        av.push(-d.quad_r[k][a][b]);
                    }
                }
                bv.push(d.quad_d[k][a]);
            }
        }
        cones.push(SupportedConeT::SecondOrderConeT(bv.len() - row0));
    }
    let m = bv.len();
    let mut qp = Qp::new(
        Pattern::new(nz, nz, &pr, &pc),
        Pattern::new(m, nz, &ar, &ac),
        cones,
        QpTolerances { tol, max_iter: 200 },
    );
    qp.p = pv;
    qp.a = av;
    qp.b = bv;
    for k in 0..=n {
        for a in 0..width(n, k) {
            qp.q[NXU * k + a] = d.grad[k][a];
        }
    }
    qp
}

fn settings(tol: f64) -> IpmSettings {
    IpmSettings {
        tol,
        max_iter: 100,
        warm_push: 1e-2,
        restart_below: 0.0,
        shifted_max_iter: SHIFTED_MAX_ITER,
        shifted_warm: true,
        stall_test: true,
    }
}

/// Checks the KKT conditions of `d` at the solver's `(z, pi, lam, lg)`, computed here
/// independently of the solver's residual code. Returns the number of active boxes.
fn check_kkt(d: &StageQp, ipm: &RiccatiQp, tol: f64) -> usize {
    let n = d.intervals();
    let nz = d.nz();
    let z = &ipm.z;
    // stationarity: H z + g + E'pi + sum sign lam e + lg grad g = 0
    let mut grad = vec![0.0; nz];
    d.hess_times(z, &mut grad);
    for k in 0..=n {
        for a in 0..width(n, k) {
            grad[NXU * k + a] += d.grad[k][a];
        }
        for i in 0..NX {
            grad[NXU * k + i] += ipm.pi[NX * k + i];
        }
        if k < n {
            for i in 0..NX {
                for a in 0..NXU {
                    grad[NXU * k + a] -= d.dynamics[k][i][a] * ipm.pi[NX * (k + 1) + i];
                }
            }
        }
    }
    let mut active = 0;
    for i in 0..d.bound_var.len() {
        let v = d.bound_var[i];
        grad[v] += d.bound_sign[i] * ipm.lam[i];
        let slack = d.bound_rhs[i] - d.bound_sign[i] * z[v];
        assert!(slack >= -tol, "box {i} violated: slack {slack}");
        assert!(ipm.lam[i] >= 0.0, "box {i}: multiplier {} < 0", ipm.lam[i]);
        assert!(
            (slack * ipm.lam[i]).abs() <= tol,
            "box {i}: complementarity {} (slack {slack}, lam {})",
            slack * ipm.lam[i],
            ipm.lam[i]
        );
        if slack < 1e-4 {
            active += 1;
        }
    }
    if d.quad {
        let g = d.quad_value(z);
        assert!(g <= tol, "quadratic constraint violated: {g}");
        assert!(ipm.lg >= 0.0);
        assert!(
            (g * ipm.lg).abs() <= tol,
            "quad complementarity {}",
            g * ipm.lg
        );
        for k in 0..=n {
            let w = width(n, k);
            for b in 0..w {
                let mut v = 0.0;
                for a in 0..w {
                    let y = d.quad_d[k][a]
                        + (0..w)
                            .map(|c| d.quad_r[k][a][c] * z[NXU * k + c])
                            .sum::<f64>();
                    v += 2.0 * d.quad_r[k][a][b] * y;
                }
                grad[NXU * k + b] += ipm.lg * v;
            }
        }
    }
    let stat = grad.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(stat <= tol * 10.0, "stationarity {stat}");
    // dynamics
    for i in 0..NX {
        assert!((z[i] - d.x_init[i]).abs() <= tol, "initial state");
    }
    for k in 0..n {
        for i in 0..NX {
            let f: f64 = (0..NXU).map(|a| d.dynamics[k][i][a] * z[NXU * k + a]).sum();
            let e = z[NXU * (k + 1) + i] - f - d.offset[k][i];
            assert!(e.abs() <= tol, "dynamics {k}/{i}: {e}");
        }
    }
    active
}

#[test]
fn random_stage_qps_satisfy_kkt_and_agree_with_clarabel() {
    let mut rng = Rng::new(7);
    let mut active_total = 0;
    let mut inactive_total = 0;
    for case in 0..12 {
        let n = 3 + case % 9;
        let d = random_qp(&mut rng, n, false);
        let mut ipm = RiccatiQp::new(&d, settings(1e-8));
        let st = ipm.solve(&d, Start::Cold);
        assert_eq!(
            st,
            SubproblemStatus::Solved,
            "case {case}: {:?}",
            ipm.residuals
        );
        let active = check_kkt(&d, &ipm, 1e-6);
        active_total += active;
        inactive_total += d.bound_var.len() - active;
        let mut cl = clarabel_of(&d, 1e-9);
        assert_eq!(cl.solve(), SubproblemStatus::Solved);
        let diff = ipm
            .z
            .iter()
            .zip(&cl.x)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        let scale = cl.x.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        assert!(
            diff <= 1e-5 * scale,
            "case {case}: |z - z_clarabel| = {diff}"
        );
        // the equality multipliers are clarabel's zero-cone duals
        let neq = NX * (n + 1);
        let dpi = ipm
            .pi
            .iter()
            .zip(&cl.z[..neq])
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        let zscale = cl.z.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        assert!(
            dpi <= 1e-4 * zscale,
            "case {case}: multipliers differ by {dpi}"
        );
        assert!(
            ipm.iterations < 40,
            "case {case}: {} iterations",
            ipm.iterations
        );
    }
    assert!(
        active_total > 10 && inactive_total > 10,
        "{active_total} {inactive_total}"
    );
}

/// `t2` between the smallest reachable and the unconstrained value of the quadratic:
/// `frac` near 0 = tight (active), large = inactive.
fn with_budget(d: &mut StageQp, frac: f64) -> (f64, f64) {
    // the unconstrained (budget-free) solution's quadratic value
    let mut free = d.clone();
    free.quad = false;
    let mut ipm = RiccatiQp::new(&free, settings(1e-8));
    assert_eq!(ipm.solve(&free, Start::Cold), SubproblemStatus::Solved);
    d.quad_t2 = 0.0;
    let g_free = d.quad_value(&ipm.z);
    // the smallest reachable value: minimise the quadratic itself
    let mut minq = d.clone();
    minq.quad = false;
    for k in 0..=d.intervals() {
        let w = width(d.intervals(), k);
        for a in 0..w {
            for b in 0..w {
                minq.hess[k][a][b] = 2.0
                    * (0..w)
                        .map(|i| d.quad_r[k][i][a] * d.quad_r[k][i][b])
                        .sum::<f64>()
                    + if a == b { 1e-4 } else { 0.0 };
            }
            minq.grad[k][a] = 2.0
                * (0..w)
                    .map(|i| d.quad_r[k][i][a] * d.quad_d[k][i])
                    .sum::<f64>();
        }
    }
    let mut ipm = RiccatiQp::new(&minq, settings(1e-8));
    assert_eq!(ipm.solve(&minq, Start::Cold), SubproblemStatus::Solved);
    let g_min = d.quad_value(&ipm.z);
    d.quad_t2 = g_min + frac * (g_free - g_min);
    (g_min, g_free)
}

#[test]
fn cone_form_satisfies_kkt_and_agrees_with_clarabel() {
    let mut rng = Rng::new(11);
    let mut its = Vec::new();
    for case in 0..10 {
        let n = 4 + case % 7;
        let mut d = random_qp(&mut rng, n, true);
        let frac = if case % 2 == 0 { 0.3 } else { 3.0 };
        let (g_min, g_free) = with_budget(&mut d, frac);
        assert!(g_free > g_min + 1e-6, "case {case}: budget range empty");
        let mut ipm = RiccatiQp::new(&d, settings(1e-8));
        let st = ipm.solve(&d, Start::Cold);
        assert_eq!(
            st,
            SubproblemStatus::Solved,
            "case {case}: {:?}",
            ipm.residuals
        );
        check_kkt(&d, &ipm, 1e-6);
        let g = d.quad_value(&ipm.z);
        if frac < 1.0 {
            assert!(
                g.abs() < 1e-6 && ipm.lg > 1e-6,
                "case {case}: active, g {g} lg {}",
                ipm.lg
            );
        } else {
            assert!(
                g < -1e-3 && ipm.lg < 1e-6,
                "case {case}: inactive, g {g} lg {}",
                ipm.lg
            );
        }
        let mut cl = clarabel_of(&d, 1e-9);
        assert_eq!(cl.solve(), SubproblemStatus::Solved, "case {case}");
        let diff = ipm
            .z
            .iter()
            .zip(&cl.x)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        let scale = cl.x.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        assert!(
            diff <= 1e-4 * scale,
            "case {case}: |z - z_clarabel| = {diff}"
        );
        its.push(ipm.iterations);
    }
    // typical solves take 8-20 iterations; a rare hard one may use the limit and end
    // at the reduced tolerances (its KKT conditions were checked above)
    its.sort_unstable();
    assert!(its[its.len() / 2] < 30, "iterations {its:?}");
}

#[test]
fn unreachable_budget_is_reported_infeasible() {
    let mut rng = Rng::new(5);
    let mut d = random_qp(&mut rng, 6, true);
    let (g_min, _) = with_budget(&mut d, 0.0);
    d.quad_t2 = g_min - 0.05 * g_min.abs().max(1e-2);
    let mut ipm = RiccatiQp::new(&d, settings(1e-8));
    assert_eq!(ipm.solve(&d, Start::Cold), SubproblemStatus::Infeasible);
    assert!(ipm.z.iter().all(|v| v.is_finite()));
}

#[test]
fn warm_started_resolve_takes_fewer_iterations() {
    let mut rng = Rng::new(3);
    let mut cold_total = 0;
    let mut warm_total = 0;
    for case in 0..8 {
        let n = 20;
        let mut d = random_qp(&mut rng, n, case % 2 == 1);
        if d.quad {
            with_budget(&mut d, 0.5);
        }
        let mut ipm = RiccatiQp::new(&d, settings(1e-8));
        assert_eq!(ipm.solve(&d, Start::Cold), SubproblemStatus::Solved);
        // perturb the linear cost slightly, re-solve warm and cold
        for k in 0..=n {
            for a in 0..width(n, k) {
                d.grad[k][a] *= 1.0 + rng.range(-0.01, 0.01);
            }
        }
        assert_eq!(ipm.solve(&d, Start::Primal), SubproblemStatus::Solved);
        let warm = ipm.iterations;
        check_kkt(&d, &ipm, 1e-5);
        let mut fresh = RiccatiQp::new(&d, settings(1e-8));
        assert_eq!(fresh.solve(&d, Start::Cold), SubproblemStatus::Solved);
        let cold = fresh.iterations;
        eprintln!("case {case}: cold {cold} warm {warm}");
        cold_total += cold;
        warm_total += warm;
    }
    assert!(
        warm_total < cold_total,
        "warm {warm_total} vs cold {cold_total}"
    );
}

/// Dense LU with partial pivoting: solves `a x = b` in place.
fn dense_solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Vec<f64> {
    let n = b.len();
    for c in 0..n {
        let p = (c..n)
            .max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))
            .unwrap_or(c);
        a.swap(c, p);
        b.swap(c, p);
        for r in c + 1..n {
            let f = a[r][c] / a[c][c];
            if f != 0.0 {
                for k in c..n {
                    a[r][k] -= f * a[c][k];
                }
                b[r] -= f * b[c];
            }
        }
    }
    let mut x = vec![0.0; n];
    for r in (0..n).rev() {
        let s: f64 = (r + 1..n).map(|k| a[r][k] * x[k]).sum();
        x[r] = (b[r] - s) / a[r][r];
    }
    x
}

#[test]
fn riccati_factorisation_matches_a_dense_kkt_solve() {
    let mut rng = Rng::new(19);
    for n in [1usize, 2, 4] {
        let d = random_qp(&mut rng, n, false);
        let mut f = Factor::new(n);
        for k in 0..=n {
            f.qm[k] = d.hess[k];
            for a in 0..width(n, k) {
                f.qm[k][a][a] += rng.range(0.0, 2.0); // barrier-like diagonal
            }
        }
        assert!(f.factor(&d.dynamics));
        let nz = d.nz();
        let npi = NX * (n + 1);
        let q: Vec<f64> = (0..nz).map(|_| rng.range(-1.0, 1.0)).collect();
        let c: Vec<f64> = (0..npi).map(|_| rng.range(-1.0, 1.0)).collect();
        let (mut z, mut pi) = (vec![0.0; nz], vec![0.0; npi]);
        f.solve(&d.dynamics, &q, 1.0, &c, 1.0, &mut z, &mut pi);
        // dense KKT [Q E'; E 0] (z, pi) = (-q, c), E rows: x_0; x_{k+1} - [A B] z_k
        let dim = nz + npi;
        let mut a = vec![vec![0.0; dim]; dim];
        for k in 0..=n {
            let w = width(n, k);
            for i in 0..w {
                for j in 0..w {
                    a[NXU * k + i][NXU * k + j] = f.qm[k][i][j];
                }
            }
        }
        let mut e = vec![vec![0.0; nz]; npi];
        for i in 0..NX {
            e[i][i] = 1.0;
        }
        for k in 0..n {
            for i in 0..NX {
                e[NX * (k + 1) + i][NXU * (k + 1) + i] = 1.0;
                for j in 0..NXU {
                    e[NX * (k + 1) + i][NXU * k + j] = -d.dynamics[k][i][j];
                }
            }
        }
        for r in 0..npi {
            for j in 0..nz {
                a[nz + r][j] = e[r][j];
                a[j][nz + r] = e[r][j];
            }
        }
        let mut b: Vec<f64> = q.iter().map(|v| -v).collect();
        b.extend_from_slice(&c);
        let x = dense_solve(a, b);
        for i in 0..nz {
            assert!(
                (x[i] - z[i]).abs() < 1e-9 * (1.0 + x[i].abs()),
                "n {n}: z[{i}] {} vs {}",
                z[i],
                x[i]
            );
        }
        for i in 0..npi {
            assert!(
                (x[nz + i] - pi[i]).abs() < 1e-8 * (1.0 + x[nz + i].abs()),
                "n {n}: pi[{i}] {} vs {}",
                pi[i],
                x[nz + i]
            );
        }
    }
}

#[test]
fn solve_allocates_nothing_and_keeps_the_shape() {
    // the workspace's buffers keep their addresses across solves (no reallocation)
    let mut rng = Rng::new(23);
    let d = random_qp(&mut rng, 10, true);
    let mut d = d;
    with_budget(&mut d, 0.5);
    let mut ipm = RiccatiQp::new(&d, settings(1e-8));
    let ptrs = (
        ipm.z.as_ptr(),
        ipm.lam.as_ptr(),
        ipm.fac.pm.as_ptr(),
        ipm.y2z.as_ptr(),
    );
    for start in [Start::Cold, Start::Dual, Start::Primal] {
        assert_eq!(ipm.solve(&d, start), SubproblemStatus::Solved);
    }
    assert_eq!(
        ptrs,
        (
            ipm.z.as_ptr(),
            ipm.lam.as_ptr(),
            ipm.fac.pm.as_ptr(),
            ipm.y2z.as_ptr()
        )
    );
}

#[test]
fn fused_residual_pass_gives_the_objective_and_the_gradient() {
    // `residuals` sums the objective in the same pass as the gradient `H z + g`
    let mut rng = Rng::new(31);
    for n in [1, 4, 9] {
        let d = random_qp(&mut rng, n, false);
        let mut ipm = RiccatiQp::new(&d, settings(1e-8));
        let z: Vec<f64> = (0..d.nz()).map(|_| rng.range(-1.0, 1.0)).collect();
        ipm.z.copy_from_slice(&z);
        ipm.pi.iter_mut().for_each(|v| *v = 0.0);
        ipm.lam.iter_mut().for_each(|v| *v = 0.0);
        ipm.residuals(&d);
        let f = d.objective(&z);
        assert!(
            (ipm.f_scale - f.abs().max(1.0)).abs() <= 1e-12 * ipm.f_scale,
            "N {n}: {} vs {f}",
            ipm.f_scale
        );
        let mut hz = vec![0.0; d.nz()];
        d.hess_times(&z, &mut hz);
        for k in 0..=n {
            for a in 0..width(n, k) {
                let i = NXU * k + a;
                // pi = 0 and lam = 0: the costate and box terms vanish
                let want = hz[i] + d.grad[k][a];
                assert!(
                    (ipm.rd[i] - want).abs() <= 1e-12 * (1.0 + want.abs()),
                    "N {n} k {k} a {a}"
                );
            }
        }
    }
}

#[test]
fn warm_restart_from_a_blocked_start_still_solves() {
    // a warm start from the multipliers of a QP whose linear cost pulled the other way,
    // with a tiny push: the first step is blocked, the solver restarts with a larger
    // push and must still meet the KKT conditions; counted against the same solves
    // without the restart
    let mut rng = Rng::new(41);
    let (mut restarts, mut its_on, mut its_off, mut off_failed) = (0, 0, 0, 0);
    for case in 0..8 {
        let n = 15;
        let mut d = random_qp(&mut rng, n, case % 2 == 1);
        if d.quad {
            with_budget(&mut d, 0.5);
        }
        let mut on = RiccatiQp::new(&d, settings(1e-8));
        assert_eq!(on.solve(&d, Start::Cold), SubproblemStatus::Solved);
        let mut off = on.clone();
        for k in 0..=n {
            for a in 0..width(n, k) {
                d.grad[k][a] = -d.grad[k][a];
            }
        }
        on.settings.warm_push = 1e-6;
        on.settings.restart_below = WARM_RESTART_BELOW;
        off.settings.warm_push = 1e-6;
        let before = on.restarts;
        assert_eq!(
            on.solve(&d, Start::Dual),
            SubproblemStatus::Solved,
            "case {case}"
        );
        check_kkt(&d, &on, 1e-5);
        restarts += on.restarts - before;
        its_on += on.iterations;
        // without the restart the same start may not even get there in 100 iterations
        if off.solve(&d, Start::Dual) == SubproblemStatus::Solved {
            check_kkt(&d, &off, 1e-5);
            for (a, b) in on.z.iter().zip(&off.z) {
                assert!(
                    (a - b).abs() <= 1e-4 * (1.0 + b.abs()),
                    "case {case}: {a} vs {b}"
                );
            }
        } else {
            off_failed += 1;
        }
        its_off += off.iterations;
    }
    eprintln!(
        "restarts {restarts}, iterations with {its_on}, without {its_off} ({off_failed} not solved without)"
    );
    assert!(restarts > 0, "no warm start was blocked");
}

/// The two subproblems (OCP1, OCP2) of a real-time-iteration cycle of paper case 1 on a
/// map refitted after the objects moved (the closed-loop bench's second cycle).
fn paper_cycle_qps() -> Vec<StageQp> {
    use crate::ocp::{OcpProblem, Stage};
    use crate::sqp::paper_tests::{fit_map, moved_map};
    use crate::sqp::{SqpSettings, TwoLevelSolver};
    let s = riskplan_types::scenario::paper_case(1).expect("case");
    let map = fit_map(&s);
    let p = OcpProblem::from_scenario(&s).expect("problem");
    let mut solver = TwoLevelSolver::new(&p, crate::sqp::paper_tests::paper()).expect("solver");
    let cold = solver.solve(&map, p.x0);
    let set = SqpSettings::builder()
        .warm_max_iterations(1)
        .build()
        .expect("settings");
    solver.set_settings(set).expect("settings");
    solver.shift(0.1);
    let moved = moved_map(&s, 1, 0.1);
    solver.solve_warm(&moved, cold.steering.states[2]);
    [Stage::Risk, Stage::Steering]
        .map(|st| {
            solver
                .state(st)
                .subproblem
                .stage_qp()
                .expect("the Riccati backend")
                .clone()
        })
        .to_vec()
}

#[test]
#[ignore = "diagnostic: prints the time of the interior-point kernels on paper subproblems"]
fn riccati_kernel_timing_diagnostic() {
    let least = |reps: usize, f: &mut dyn FnMut()| {
        let mut best = f64::INFINITY;
        for _ in 0..reps {
            let t = std::time::Instant::now();
            f();
            best = best.min(t.elapsed().as_secs_f64() * 1e6);
        }
        best
    };
    for (name, d) in ["OCP1", "OCP2"].iter().zip(paper_cycle_qps()) {
        let mut ipm = RiccatiQp::new(&d, settings(1e-6));
        assert_eq!(ipm.solve(&d, Start::Cold), SubproblemStatus::Solved);
        let its = ipm.iterations;
        let refs = ipm.refinements;
        ipm.solve(&d, Start::Cold);
        let refs = ipm.refinements - refs;
        let solve = least(300, &mut || {
            ipm.solve(&d, Start::Cold);
        });
        // the kernels at the solution's last iterate
        ipm.residuals(&d);
        let res = least(2000, &mut || {
            ipm.residuals(&d);
        });
        let it = least(2000, &mut || {
            let mut w = ipm.clone();
            w.iterate(&d);
        });
        let clone = least(2000, &mut || {
            let w = ipm.clone();
            std::hint::black_box(&w);
        });
        let fac = least(2000, &mut || {
            ipm.fac.factor(&d.dynamics);
        });
        let sol = least(2000, &mut || {
            ipm.full_solve(&d, 1.0, -1.0);
        });
        let dir = least(2000, &mut || {
            ipm.direction(&d, false);
        });
        eprintln!(
            "{name}: solve {solve:.1} us ({its} iterations, {:.1} us each, {refs} refinement steps); per iteration: residuals {res:.2}, iterate {:.2}, factor {fac:.2}, full_solve {sol:.2}, direction {dir:.2} us",
            solve / its as f64,
            it - clone
        );
    }
}

/// The subproblems (OCP1, OCP2) of the first `cycles` real-time-iteration cycles of
/// paper case 1 in closed loop (the car drives 0.1 s of the steering plan, the map is
/// refitted after the objects moved, as in the closed-loop bench).
fn paper_closed_loop_qps(cycles: usize) -> Vec<StageQp> {
    use crate::ocp::{OcpProblem, Stage};
    use crate::sqp::paper_tests::{fit_map, moved_map, paper};
    use crate::sqp::{Objective, SqpSettings, TwoLevelSolver};
    let s = riskplan_types::scenario::paper_case(1).expect("case");
    let p = OcpProblem::from_scenario(&s).expect("problem");
    // the paper's J2: the iteration counts below were measured on the paper's plans
    let mut solver = TwoLevelSolver::new(&p, paper()).expect("solver");
    let mut r = solver.solve(&fit_map(&s), p.x0);
    let set = SqpSettings::builder()
        .warm_max_iterations(1)
        .objective(Objective::Paper)
        .build()
        .expect("settings");
    solver.set_settings(set).expect("settings");
    let mut out = Vec::new();
    let mut x = p.x0;
    for k in 1..=cycles {
        x = r.steering.drive(&p.model, &x, 0.1);
        solver.shift(0.1);
        r = solver.solve_warm(&moved_map(&s, k, 0.1 * k as f64), x);
        for st in [Stage::Risk, Stage::Steering] {
            out.push(
                solver
                    .state(st)
                    .subproblem
                    .stage_qp()
                    .expect("the Riccati backend")
                    .clone(),
            );
        }
    }
    out
}

/// The largest `|a_i - b_i|` relative to `max(1, ||a||_inf)`.
fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let scale = a.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
        / scale
}

/// The AVX2 build of the solve (chosen at run time) rounds exactly as the baseline build:
/// same iterates, multipliers, iteration and refinement counts, bit for bit, on random
/// stage QPs (with and without the quadratic constraint, active and inactive budget)
/// and on a real-time-iteration cycle's two paper subproblems (refined directions). Fails
/// if the kernels ever let the compiler fuse or reorder operations for one target only.
#[test]
fn avx2_build_of_the_solve_is_bit_identical_to_the_baseline() {
    #[cfg(target_arch = "x86_64")]
    {
        if !std::arch::is_x86_feature_detected!("avx2") {
            return;
        }
        let mut rng = Rng::new(23);
        let mut qps: Vec<StageQp> = (0..8)
            .map(|case| {
                let quad = case % 2 == 1;
                let mut d = random_qp(&mut rng, 4 + case, quad);
                if quad {
                    with_budget(&mut d, if case % 4 == 1 { 0.3 } else { 3.0 });
                }
                d
            })
            .collect();
        qps.extend(paper_cycle_qps());
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let mut refined = 0;
        for (i, d) in qps.iter().enumerate() {
            let mut base = RiccatiQp::new(d, settings(1e-8));
            let mut wide = base.clone();
            let sb = base.solve_from_impl(d, Start::Cold, 200);
            // SAFETY: the CPU supports AVX2 (checked above)
            let sw = unsafe { wide.solve_from_avx2(d, Start::Cold, 200) };
            assert_eq!(sb, sw, "qp {i}");
            assert_eq!(base.iterations, wide.iterations, "qp {i}");
            assert_eq!(base.refinements, wide.refinements, "qp {i}");
            assert_eq!(bits(&base.z), bits(&wide.z), "qp {i}: z");
            assert_eq!(bits(&base.pi), bits(&wide.pi), "qp {i}: pi");
            assert_eq!(bits(&base.lam), bits(&wide.lam), "qp {i}: lam");
            assert_eq!(base.lg.to_bits(), wide.lg.to_bits(), "qp {i}: lam_g");
            refined += base.refinements;
        }
        assert!(refined > 0, "no solve refined a direction");
    }
}

mod refine;
mod shifted;
/// The IPM's stall test (`ipm/end.rs`).
mod stall;
mod sweep;
