//! Tests of the subproblems: the compression of OCP2's cone and the two backends'
//! agreement on the data they are filled with.

use super::*;
use crate::ocp::Linearization;

#[test]
fn compress_preserves_the_gauss_newton_model() {
    let mut j = vec![[0.0; NXU]; 20];
    let mut r = vec![0.0; 20];
    for (i, row) in j.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = ((i * 7 + c) as f64 * 0.37).sin() * if c == 3 { 0.0 } else { 1.0 };
        }
        r[i] = (i as f64 * 0.91).cos();
    }
    let (j0, r0) = (j.clone(), r.clone());
    let (rk, qtr, perp) = compress(&mut j, &mut r, NXU, &mut Vec::new());
    let d = [0.3, -1.0, 0.5, 2.0, 0.1, -0.7, 0.2];
    let full: f64 = (0..20)
        .map(|i| (r0[i] + (0..NXU).map(|c| j0[i][c] * d[c]).sum::<f64>()).powi(2))
        .sum();
    let comp: f64 = (0..NXU)
        .map(|i| (qtr[i] + (0..NXU).map(|c| rk[i][c] * d[c]).sum::<f64>()).powi(2))
        .sum::<f64>()
        + perp;
    assert!((full - comp).abs() < 1e-10 * full, "{full} vs {comp}");
    // fewer rows than columns (the final node block)
    let mut j = j0[..4].to_vec();
    let mut r = r0[..4].to_vec();
    let (rk, qtr, perp) = compress(&mut j, &mut r, NX, &mut Vec::new());
    let full: f64 = (0..4)
        .map(|i| (r0[i] + (0..NX).map(|c| j0[i][c] * d[c]).sum::<f64>()).powi(2))
        .sum();
    let comp: f64 = (0..NX)
        .map(|i| (qtr[i] + (0..NX).map(|c| rk[i][c] * d[c]).sum::<f64>()).powi(2))
        .sum::<f64>()
        + perp;
    assert!((full - comp).abs() < 1e-10 * full, "{full} vs {comp}");
}

/// Leaving a block's exactly-zero rows past the first `width` out of the compression
/// (`gather_nonzero_rows`: the rows of body points with no moving object in reach)
/// gives the same `R_k`, `Q_k' r_k` and `perp` bit for bit (`perp` as `compress_all`
/// sums it, from +0: an empty sum of the left-out rows is -0); zero rows among the
/// first `width` are kept, and so are rows with a NaN.
#[test]
fn compress_without_the_zero_rows_is_bit_identical() {
    let bits = |(rk, qtr, perp): ([[f64; NXU]; NXU], [f64; NXU], f64)| {
        let mut v: Vec<u64> = rk.iter().flatten().map(|x| x.to_bits()).collect();
        v.extend(qtr.iter().map(|x| x.to_bits()));
        v.push((0.0 + perp).to_bits());
        v
    };
    // (rows, width, the zero rows, a signed zero in the others' entries)
    let cases: [(usize, usize, &[usize], bool); 5] = [
        (40, NXU, &[3, 7, 9, 10, 11, 20, 33, 39], false),
        (40, NXU, &[2, 8, 15, 16, 17, 18, 30], true),
        (12, NXU, &[7, 8, 9, 10, 11], false),
        (6, NX, &[0, 5], false),
        (3, NX, &[1], true),
    ];
    for (m, width, zeros, signed) in cases {
        let mut j = vec![[0.0; NXU]; m];
        let mut r = vec![0.0; m];
        for (i, row) in j.iter_mut().enumerate() {
            if zeros.contains(&i) {
                // -0.0 as well as +0.0: both are zero rows
                *row = [if signed { -0.0 } else { 0.0 }; NXU];
                r[i] = if i % 2 == 0 { -0.0 } else { 0.0 };
                continue;
            }
            for (c, v) in row.iter_mut().enumerate() {
                *v = ((i * 5 + 3 * c * c + i * c) as f64 * 0.61).sin();
                if signed && c == 2 {
                    *v = -0.0;
                }
            }
            r[i] = (i as f64 * 0.43).cos();
        }
        let (mut jg, mut rg) = (Vec::new(), Vec::new());
        gather_nonzero_rows(&j, &r, width, &mut jg, &mut rg);
        let kept_zero = zeros.iter().filter(|&&i| i < width).count();
        assert_eq!(
            jg.len(),
            m - zeros.len() + kept_zero,
            "{m} rows, width {width}"
        );
        let full = compress(&mut j.clone(), &mut r.clone(), width, &mut Vec::new());
        let gathered = compress(&mut jg, &mut rg, width, &mut Vec::new());
        assert_eq!(
            bits(full),
            bits(gathered),
            "{m} rows, width {width}, zeros {zeros:?}"
        );
    }
    // a NaN row is not a zero row
    let (j, r) = (
        vec![[0.0; NXU]; 10],
        [vec![0.0; 9], vec![f64::NAN]].concat(),
    );
    let (mut jg, mut rg) = (Vec::new(), Vec::new());
    gather_nonzero_rows(&j, &r, NXU, &mut jg, &mut rg);
    assert_eq!(jg.len(), NXU + 1);
    assert!(rg[NXU].is_nan());
}

/// The AVX2 build of [`compress`] gives the same bits as the portable one (on a CPU
/// without AVX2 both are the portable one).
#[test]
fn compress_fast_is_bit_identical_to_compress() {
    for (m, width, scale) in [
        (20, NXU, 1.0),
        (40, NXU, 1e-3),
        (4, NX, 1.0),
        (12, NXU, 1e-160),
    ] {
        let mut j = vec![[0.0; NXU]; m];
        let mut r = vec![0.0; m];
        for (i, row) in j.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = scale * ((i * 5 + 3 * c * c + i * c) as f64 * 0.61).sin();
            }
            r[i] = scale * (i as f64 * 0.43).cos();
        }
        let (mut j2, mut r2) = (j.clone(), r.clone());
        let a = compress(&mut j, &mut r, width, &mut Vec::new());
        let b = compress_fast(&mut j2, &mut r2, width, &mut Vec::new());
        let bits = |(rk, qtr, perp): &([[f64; NXU]; NXU], [f64; NXU], f64)| {
            let mut v: Vec<u64> = rk.iter().flatten().map(|x| x.to_bits()).collect();
            v.extend(qtr.iter().map(|x| x.to_bits()));
            v.push(perp.to_bits());
            v
        };
        assert_eq!(
            bits(&a),
            bits(&b),
            "{m} rows, width {width}, scale {scale:e}"
        );
        assert_eq!(
            (j.concat(), r),
            (j2.concat(), r2),
            "{m} rows: the overwritten block"
        );
    }
}

/// A block of residuals near 1e-160 (free road: the fitted map's risk along the path)
/// compresses to the same R and Q'r as the block at 1 scaled by 1e-160 (up to
/// rounding), with no NaN. Before the columns were scaled, `v'v` underflowed, `2 / v'v`
/// was infinite and R came out NaN (OCP2's factorisation failed on the cut-in scene).
#[test]
fn compress_of_a_vanishing_block_is_finite_and_scales() {
    let mut j = vec![[0.0; NXU]; 12];
    let mut r = vec![0.0; 12];
    for (i, row) in j.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            // nonlinear in (i, c): full rank (sin(a i + b c) would be rank 2, and the
            // reflections of its rounding noise arbitrary)
            *v = ((i * 5 + 3 * c * c + i * c) as f64 * 0.61).sin();
        }
        r[i] = (i as f64 * 0.43).cos();
    }
    let (rk1, qtr1, _) = compress(&mut j.clone(), &mut r.clone(), NXU, &mut Vec::new());
    for scale in [1e-156, 1e-160, 1e-200, 1e-300] {
        let mut js: Vec<[f64; NXU]> = j.iter().map(|row| row.map(|v| v * scale)).collect();
        let mut rs: Vec<f64> = r.iter().map(|v| v * scale).collect();
        let (rk, qtr, perp) = compress(&mut js, &mut rs, NXU, &mut Vec::new());
        assert!(perp.is_finite() && perp >= 0.0, "{scale:e}: perp {perp}");
        for i in 0..NXU {
            assert!(
                (qtr[i] / scale - qtr1[i]).abs() <= 1e-12,
                "{scale:e} Q'r[{i}]: {} vs {}",
                qtr[i] / scale,
                qtr1[i]
            );
            for c in i..NXU {
                let (a, b) = (rk[i][c] / scale, rk1[i][c]);
                assert!((a - b).abs() <= 1e-12, "{scale:e} R[{i}][{c}]: {a} vs {b}");
            }
        }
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
/// latter also with a reference line: the lateral term's 2x2 blocks).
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
        for (stage, budget) in [
            (Stage::Risk, 0.0),
            (Stage::Steering, 2.0 * lin.j1 + 1.0),
            (Stage::Steering, 0.5 * lin.j1),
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
    assert_eq!(checked, 18);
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
