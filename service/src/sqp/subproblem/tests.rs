//! Tests of the subproblems: the model of OCP2's budget and the two backends'
//! agreement on the data they are filled with.

use super::*;
use crate::ocp::Linearization;

use super::budget::{block_model, gram, gram_fast};

/// `sum ||r + J d||^2` of a block's rows (first `width` columns) and the same from its
/// budget model, `||d_k + R_k d||^2 + perp`.
fn model_and_rows(j: &[[f64; NXU]], r: &[f64], width: usize, d: &[f64; NXU]) -> (f64, f64) {
    let (rk, dk, perp) = block_model(j, r, width);
    let rows: f64 = j
        .iter()
        .zip(r)
        .map(|(row, ri)| (ri + (0..width).map(|c| row[c] * d[c]).sum::<f64>()).powi(2))
        .sum();
    let model: f64 = (0..width)
        .map(|i| (dk[i] + (0..width).map(|c| rk[i][c] * d[c]).sum::<f64>()).powi(2))
        .sum::<f64>()
        + perp;
    (rows, model)
}

/// Rows with entries nonlinear in (row, column): full rank.
fn block(m: usize, scale: f64) -> (Vec<[f64; NXU]>, Vec<f64>) {
    let mut j = vec![[0.0; NXU]; m];
    let mut r = vec![0.0; m];
    for (i, row) in j.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = scale * ((i * 5 + 3 * c * c + i * c) as f64 * 0.61).sin();
        }
        r[i] = scale * (i as f64 * 0.43).cos();
    }
    (j, r)
}

/// The budget model of a block equals its Gauss-Newton model `||r + J d||^2` for any
/// step `d`: full rank, a zero column (the Cholesky's zero pivot), fewer rows than
/// columns (the final node's block), one row, and no row.
#[test]
fn the_budget_model_preserves_the_gauss_newton_model() {
    let (mut j, r) = block(20, 1.0);
    let d = [0.3, -1.0, 0.5, 2.0, 0.1, -0.7, 0.2];
    let check = |j: &[[f64; NXU]], r: &[f64], width: usize, what: &str| {
        let (rows, model) = model_and_rows(j, r, width, &d);
        assert!(
            (rows - model).abs() <= 1e-10 * rows.max(1e-300),
            "{what}: {rows} vs {model}"
        );
        let (rk, _, perp) = block_model(j, r, width);
        assert!(
            perp >= 0.0 && rk.iter().flatten().all(|v| v.is_finite()),
            "{what}"
        );
    };
    check(&j, &r, NXU, "full rank");
    check(&j[..4], &r[..4], NX, "4 rows, width 5");
    check(&j[..1], &r[..1], NXU, "one row");
    check(&j[..0], &r[..0], NXU, "no row");
    for row in j.iter_mut() {
        row[3] = 0.0;
    }
    check(&j, &r, NXU, "a zero column");
    // the residual in J's range: nothing outside the model
    let (j, _) = block(20, 1.0);
    let x = [1.0, -2.0, 0.5, 0.0, 0.3, 1.5, -1.0];
    let r: Vec<f64> = j
        .iter()
        .map(|row| (0..NXU).map(|c| row[c] * x[c]).sum())
        .collect();
    let (_, _, perp) = block_model(&j, &r, NXU);
    let rr: f64 = r.iter().map(|v| v * v).sum();
    assert!(perp <= 1e-12 * rr, "perp {perp} of {rr}");
}

/// The AVX2 build of [`gram`] gives the same bits as the portable one (on a CPU without
/// AVX2 both are the portable one), with `J'r` doubled (OCP1) or not (OCP2).
#[test]
fn gram_fast_is_bit_identical_to_gram() {
    let bits = |g: super::budget::Gram| {
        let mut v: Vec<u64> = g.jtj.iter().flatten().map(|x| x.to_bits()).collect();
        v.extend(g.jtr.iter().map(|x| x.to_bits()));
        v.push(g.rr.to_bits());
        v
    };
    for (m, scale, c) in [
        (20, 1.0, 1.0),
        (40, 1e-3, 2.0),
        (4, 1.0, 2.0),
        (12, 1e-160, 1.0),
    ] {
        let (j, r) = block(m, scale);
        assert_eq!(
            bits(gram(&j, &r, c)),
            bits(gram_fast(&j, &r, c)),
            "{m} rows, scale {scale:e}"
        );
    }
}

/// A block of residuals near 1e-160 (free road: the fitted map's risk along the path)
/// has the model of the block at 1 scaled by 1e-160 (up to rounding), with no NaN and
/// no underflow to a zero model; a NaN or infinite entry gives a NaN `R_k` (the
/// subproblem's factorisation then fails), not a model that leaves it out.
#[test]
fn the_budget_model_of_a_vanishing_block_is_finite_and_scales() {
    let (j, r) = block(12, 1.0);
    let (rk1, d1, p1) = block_model(&j, &r, NXU);
    for scale in [1e-140, 1e-156, 1e-160, 1e-200, 1e-300] {
        let js: Vec<[f64; NXU]> = j.iter().map(|row| row.map(|v| v * scale)).collect();
        let rs: Vec<f64> = r.iter().map(|v| v * scale).collect();
        let (rk, d, perp) = block_model(&js, &rs, NXU);
        assert!(perp.is_finite() && perp >= 0.0, "{scale:e}: perp {perp}");
        // (perp itself is subnormal or zero below scale ~1e-146)
        assert!(
            p1 * scale * scale < 1e-290 || (perp / scale / scale - p1).abs() <= 1e-9 * p1,
            "{scale:e}: perp {} vs {p1}",
            perp / scale / scale
        );
        for i in 0..NXU {
            let tol = 1e-9 * rk1[i][i].abs().max(1.0);
            assert!((d[i] / scale - d1[i]).abs() <= tol, "{scale:e} d[{i}]");
            for c in i..NXU {
                let (a, b) = (rk[i][c] / scale, rk1[i][c]);
                assert!((a - b).abs() <= tol, "{scale:e} R[{i}][{c}]: {a} vs {b}");
            }
        }
    }
    for bad in [f64::NAN, f64::INFINITY] {
        let (mut j, r) = block(12, 1e-160);
        j[5][2] = bad;
        assert!(block_model(&j, &r, NXU).0[0][0].is_nan(), "{bad}");
        let (j, mut r) = block(12, 1.0);
        r[7] = bad;
        assert!(block_model(&j, &r, NXU).0[0][0].is_nan(), "{bad}");
    }
}

/// Every f64 of a stage form, in a fixed order (for bitwise comparisons).
fn stage_bits(d: &crate::sqp::riccati::StageQp) -> Vec<u64> {
    let mut out = Vec::new();
    let mut put = |v: &f64| out.push(v.to_bits());
    d.hess.iter().flatten().flatten().for_each(&mut put);
    d.grad.iter().flatten().for_each(&mut put);
    d.dynamics.iter().flatten().flatten().for_each(&mut put);
    d.offset.iter().flatten().for_each(&mut put);
    d.x_init.iter().for_each(&mut put);
    d.bound_rhs.iter().for_each(&mut put);
    d.quad_r.iter().flatten().flatten().for_each(&mut put);
    d.quad_d.iter().flatten().for_each(&mut put);
    put(&d.quad_t2);
    out
}

/// The Riccati backend, filled in stage form from the linearisation, gets the same f64
/// values as the clarabel backend's arrays converted to the stage form; both give the
/// same quadratic model of a step, bit for bit (OCP1, OCP2 with a loose and a tight
/// budget, a rollout and a shifted iterate; the paper's and the drive objective, the
/// latter also with a reference line: the lateral term's 2x2 blocks; OCP1 also with
/// the along-track scale).
#[test]
fn both_backends_get_the_same_numbers() {
    use crate::ocp::{DriveWeights, J2Objective};
    use crate::sqp::tests::{bump_field, case};
    let p0 = OcpProblem::from_scenario(&case(1)).unwrap();
    let map = bump_field(17.0);
    let set = SqpSettings::default();
    let mut checked = 0;
    let drive = J2Objective::Drive(DriveWeights {
        delta: 3.0,
        accel: 0.7,
        speed: 1.3,
    });
    let line = crate::ocp::ReferenceLine::new(
        &[[30.0, 18.0], [10.0, 19.5], [0.0, 25.0], [-5.0, 40.0]],
        crate::ocp::DEFAULT_OFFSET_CAP,
    )
    .unwrap();
    let cases = [
        (J2Objective::Paper, None),
        (drive, None),
        (drive, Some(line)),
    ];
    for (j2, line, w) in cases.into_iter().flat_map(|(j2, line)| {
        [
            (j2, line.clone(), p0.rollout(&p0.x0, [-3.0, 0.1])),
            (
                j2,
                line,
                p0.rollout(&[0.1, -0.2, 1.6, 9.0, 0.05], [0.5, -0.2]),
            ),
        ]
    }) {
        let mut p = p0.clone();
        p.set_reference_line(line);
        p.set_objective(j2).unwrap();
        p.set_v_ref(Some(11.0)).unwrap();
        let mut lin = Linearization::default();
        p.linearize(&w, &map, &mut lin);
        for (stage, budget, track_scale) in [
            (Stage::Risk, 0.0, 1.0),
            (Stage::Risk, 0.0, 0.4),
            (Stage::Steering, 2.0 * lin.j1 + 1.0, 1.0),
            (Stage::Steering, 0.5 * lin.j1, 1.0),
        ] {
            let x0 = [0.01, -0.02, 1.5, 9.5, 0.0];
            let at = Linearised {
                problem: &p,
                w: &w,
                x0: &x0,
                lin: &lin,
                regularization: 1.7e-3,
                budget,
                tol_feas: 1e-6,
                curvature: None,
                track_scale,
            };
            let mut cl = clarabel::ClarabelSubproblem::new(Layout::new(&p, stage), &set);
            let mut ri = riccati::RiccatiSubproblem::new(Layout::new(&p, stage), &set);
            cl.fill(&at);
            ri.fill(&at);
            let direct = ri.stage_qp().unwrap();
            assert_eq!(
                stage_bits(direct),
                stage_bits(&cl.stage_form()),
                "{stage:?}"
            );
            let dw: Vec<f64> = (0..p.nw())
                .map(|i| (i as f64 * 0.37).sin() * 1e-2)
                .collect();
            cl.set_step(&dw);
            ri.set_step(&dw);
            let (a, b) = (cl.model(), ri.model());
            let bits = |m: StepModel| {
                [m.stationarity, m.gradient_scale, m.step, m.q_dw, m.dw_p_dw].map(f64::to_bits)
            };
            assert_eq!(bits(a), bits(b), "{stage:?}");
            checked += 1;
        }
    }
    assert_eq!(checked, 24);
}

/// A shift by a fraction of an interval moves the Riccati workspace's multipliers along
/// by linear interpolation (stage `k` from the old `k + 1.25`; the tail repeats the
/// last stage), a whole-interval shift copies them exactly, and both make the next
/// solve start from `Start::Shifted`.
#[test]
fn shift_moves_the_multipliers_by_interpolation() {
    let p = OcpProblem::from_scenario(&crate::sqp::tests::case(1)).unwrap();
    let n = p.intervals();
    let set = SqpSettings::default();
    let mut ri = riccati::RiccatiSubproblem::new(Layout::new(&p, Stage::Steering), &set);
    // pi: stage index + i / 10; box rows: 4 per interval, then 5 per node 1..N
    let fill = |ri: &mut riccati::RiccatiSubproblem| {
        let (pi, lam, _) = ri.warm_multipliers();
        for (j, v) in pi.iter_mut().enumerate() {
            *v = (j / NX) as f64 + (j % NX) as f64 / 10.0;
        }
        for (j, v) in lam.iter_mut().enumerate() {
            *v = if j < 4 * n {
                (j / 4) as f64 + (j % 4) as f64 / 10.0
            } else {
                100.0 + ((j - 4 * n) / 5) as f64 + ((j - 4 * n) % 5) as f64 / 10.0
            };
        }
    };
    fill(&mut ri);
    ri.shift_fraction(1.25);
    let (pi, lam, start) = ri.warm_multipliers();
    assert_eq!(start, Start::Shifted);
    let want = |k: usize, last: usize| (k as f64 + 1.25).min(last as f64);
    for k in 0..=n {
        for i in 0..NX {
            let v = pi[NX * k + i] - i as f64 / 10.0;
            assert!((v - want(k, n)).abs() < 1e-12, "pi {k}/{i}: {v}");
        }
    }
    for k in 0..n {
        for i in 0..4 {
            let v = lam[4 * k + i] - i as f64 / 10.0;
            assert!(
                (v - want(k, n - 1)).abs() < 1e-12,
                "control row {k}/{i}: {v}"
            );
        }
        for i in 0..5 {
            let v = lam[4 * n + 5 * k + i] - 100.0 - i as f64 / 10.0;
            assert!((v - want(k, n - 1)).abs() < 1e-12, "state row {k}/{i}: {v}");
        }
    }
    fill(&mut ri);
    ri.shift_warm(2);
    let (pi, lam, start) = ri.warm_multipliers();
    assert_eq!(start, Start::Shifted);
    assert_eq!(pi[0], 2.0);
    assert_eq!(pi[NX * n], n as f64);
    assert_eq!(lam[4 * n], 102.0);
    assert_eq!(lam[4 * n - 4], (n - 1) as f64);
}

/// The along-track scale (warm OCP1, `SqpSettings::warm_ocp1_track_scale`): each block
/// of the Hessian is `2 (D G D + mu I)` with `G` the plain block's `J'J` and `D` the
/// symmetric `diag(n n' + s t t', s, 1, ...)`; it stays positive definite, a step that
/// moves a node along its heading and turns it gets `s^2` the plain curvature, one across
/// it (or in the speed, the controls) the plain one; the gradient is the plain one bit
/// for bit, and a scale of 1 is the plain Hessian bit for bit.
#[test]
fn the_along_track_scale_gives_d_jtj_d_and_keeps_the_gradient() {
    use crate::sqp::tests::{bump_field, case};
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let map = bump_field(17.0);
    let set = SqpSettings::default();
    let w = p.rollout(&[0.1, -0.2, 1.6, 9.0, 0.05], [0.5, -0.2]);
    let mut lin = Linearization::default();
    p.linearize(&w, &map, &mut lin);
    let mu = 1.7e-3;
    let fill = |s: f64| {
        let at = Linearised {
            problem: &p,
            w: &w,
            x0: &p.x0,
            lin: &lin,
            regularization: mu,
            budget: 0.0,
            tol_feas: 1e-6,
            curvature: None,
            track_scale: s,
        };
        let mut ri = riccati::RiccatiSubproblem::new(Layout::new(&p, Stage::Risk), &set);
        ri.fill(&at);
        let qp = ri.stage_qp().unwrap();
        (qp.hess.clone(), qp.grad.clone())
    };
    let (h1, g1) = fill(1.0);
    let (h1_again, _) = fill(1.0);
    let bits = |h: &[[[f64; NXU]; NXU]]| {
        h.iter()
            .flatten()
            .flatten()
            .map(|v| v.to_bits())
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&h1), bits(&h1_again));
    let s = 0.4;
    let (hs, gs) = fill(s);
    assert_eq!(
        g1.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>(),
        gs.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>(),
        "the gradient is not scaled"
    );
    let quad = |h: &[[f64; NXU]; NXU], x: &[f64; NXU]| -> f64 {
        (0..NXU)
            .map(|a| (0..NXU).map(|b| x[a] * h[a][b] * x[b]).sum::<f64>())
            .sum()
    };
    let n = p.intervals();
    for k in 0..=n {
        let width = if k < n { NXU } else { NX };
        let (sn, cs) = w[OcpProblem::xi(k) + 2].sin_cos();
        // D explicitly, and D G D against the filled block
        let mut d = [[0.0; NXU]; NXU];
        for (i, row) in d.iter_mut().enumerate() {
            row[i] = 1.0;
        }
        d[0][0] = sn * sn + s * cs * cs;
        d[1][1] = cs * cs + s * sn * sn;
        (d[0][1], d[1][0]) = ((s - 1.0) * sn * cs, (s - 1.0) * sn * cs);
        d[2][2] = s;
        let g = |a: usize, b: usize| (h1[k][a][b] - if a == b { 2.0 * mu } else { 0.0 }) / 2.0;
        let big = (0..width).fold(0.0f64, |m, a| m.max(h1[k][a][a].abs()));
        let mut hd = [[0.0; NXU]; NXU];
        for a in 0..width {
            for b in 0..width {
                let dgd: f64 = (0..width)
                    .map(|i| (0..width).map(|j| d[a][i] * g(i, j) * d[j][b]).sum::<f64>())
                    .sum();
                let want = 2.0 * dgd + if a == b { 2.0 * mu } else { 0.0 };
                assert!(
                    (hs[k][a][b] - want).abs() <= 1e-12 * big.max(1.0),
                    "block {k} ({a}, {b})"
                );
                assert_eq!(hs[k][a][b].to_bits(), hs[k][b][a].to_bits(), "symmetric");
                hd[a][b] = hs[k][a][b] - if a == b { 2.0 * mu } else { 0.0 };
            }
        }
        // positive definite: a Cholesky of H_k (mu > 0) has positive pivots
        let mut l = hs[k];
        for j in 0..width {
            let piv = l[j][j] - (0..j).map(|c| l[j][c] * l[j][c]).sum::<f64>();
            assert!(piv > 0.0, "block {k}: pivot {j} = {piv}");
            l[j][j] = piv.sqrt();
            for i in j + 1..width {
                l[i][j] = (l[i][j] - (0..j).map(|c| l[i][c] * l[j][c]).sum::<f64>()) / l[j][j];
            }
        }
        // a step along the heading with a turn: s^2 the plain curvature; across it, or
        // in the speed and the controls: the plain curvature
        let g0: [[f64; NXU]; NXU] = std::array::from_fn(|a| {
            std::array::from_fn(|b| if a < width && b < width { g(a, b) } else { 0.0 })
        });
        let along = [0.7 * cs, 0.7 * sn, -0.3, 0.0, 0.0, 0.0, 0.0];
        let mut across = [-1.1 * sn, 1.1 * cs, 0.0, 0.4, 0.2, 0.0, 0.0];
        if width == NXU {
            across[5] = -0.5;
            across[6] = 0.8;
        }
        let tol = 1e-10 * big.max(1.0);
        assert!(
            (quad(&hd, &along) / 2.0 - s * s * quad(&g0, &along)).abs() <= tol,
            "block {k}"
        );
        assert!(
            (quad(&hd, &across) / 2.0 - quad(&g0, &across)).abs() <= tol,
            "block {k}"
        );
    }
}
