//! Component tests of the fit: the preconditioners, the products, the assembly against
//! dense sums, and the reported objective and KKT residual.

// Index loops mirror the formulas.
#![allow(clippy::needless_range_loop)]

use glam::DVec2;
use riskplan_types::scenario::Area;

use super::precond::LINES;
use super::projected_newton::ROUND_OFF;
use super::simd::simd_available;
use super::vector::dot;
use super::work::Work;
use super::*;
use crate::risk_map::tests::dense_normal_equations;

fn hash(mut x: u64) -> f64 {
    x ^= x >> 33;
    x = x.wrapping_mul(0xff51afd7ed558ccd);
    x ^= x >> 33;
    x = x.wrapping_mul(0xc4ceb9fe1a85ec53);
    x ^= x >> 33;
    (x >> 11) as f64 / (1u64 << 53) as f64
}

/// A 0.25 m grid of `cells[0] x cells[1]` points from (0.125, 0.125), each jittered by
/// up to +-0.1 m from `seed` (a new cloud of the same scene per seed, as the bench's),
/// with the risk `z(p)`.
fn jittered_grid(seed: u64, cells: [usize; 2], z: impl Fn(DVec2) -> f64) -> Vec<(DVec2, f64)> {
    let mut pts = Vec::with_capacity(cells[0] * cells[1]);
    let mut k = 0u64;
    for a in 0..cells[0] {
        for b in 0..cells[1] {
            let jx = 0.2 * (hash(seed + 2 * k) - 0.5);
            let jy = 0.2 * (hash(seed + 2 * k + 1) - 0.5);
            let p = DVec2::new(0.125 + 0.25 * a as f64 + jx, 0.125 + 0.25 * b as f64 + jy);
            pts.push((p, z(p)));
            k += 1;
        }
    }
    pts
}

/// An assembled fitter over a 6 m x 5 m area with random points and risks.
fn assembled(order: [usize; 2], lambda: f64, seed: u64) -> (RiskMapFitter, Vec<(DVec2, f64)>) {
    let area = Area {
        x_min: 0.0,
        x_max: 6.0,
        y_min: -1.0,
        y_max: 4.0,
    };
    let s = FitSettings::builder()
        .order(order)
        .knot_spacing(0.45)
        .lambda(lambda)
        .build()
        .unwrap();
    let mut f = RiskMapFitter::for_area(area, s).unwrap();
    let pts: Vec<(DVec2, f64)> = (0..900u64)
        .map(|k| {
            let p = DVec2::new(
                6.0 * hash(seed + 3 * k),
                -1.0 + 5.0 * hash(seed + 3 * k + 1),
            );
            (p, 40.0 * hash(seed + 3 * k + 2) - 5.0)
        })
        .collect();
    f.assemble(pts.iter().copied());
    (f, pts)
}

#[test]
fn partial_refactorisation_gives_the_factors_of_a_full_one() {
    for (seed, order) in [[4, 4], [3, 2], [2, 5], [1, 3], [5, 1]]
        .into_iter()
        .enumerate()
    {
        let seed = 700 + 100 * seed as u64;
        let (f, _) = assembled(order, 1e-3, seed);
        let n = f.num_coefficients();
        let mut w = f.work.clone();
        f.h.inverse_diagonal(&mut w.inv_diag, &mut w.isd);
        f.h.gather_lines(&mut w.hl);
        let usable = |i: usize, w: &Work| w.inv_diag[i] > 0.0;
        let base: Vec<f64> = (0..n)
            .map(|i| (hash(seed + i as u64) < 0.7 && usable(i, &w)) as u8 as f64)
            .collect();
        let few: Vec<usize> = (0..n)
            .filter(|&i| hash(seed + 5000 + i as u64) < 0.03)
            .collect();
        let many: Vec<usize> = (0..n)
            .filter(|&i| hash(seed + 9000 + i as u64) < 0.3)
            .collect();
        for flips in [vec![0, n - 1], vec![n / 2], few, many, vec![]] {
            let mut next = base.clone();
            for &i in &flips {
                if usable(i, &w) {
                    next[i] = 1.0 - next[i];
                }
            }
            w.mask.copy_from_slice(&base);
            f.problem().refactor(&mut w, false);
            w.mask.copy_from_slice(&next);
            f.problem().refactor(&mut w, true);
            let (band, band_x) = (w.band.clone(), w.band_x.clone());
            f.problem().refactor(&mut w, false);
            assert_eq!(band, w.band, "order {order:?}, flips {flips:?}");
            assert_eq!(band_x, w.band_x, "order {order:?}, flips {flips:?}");
        }
    }
}

/// H(r, r + di n2 + dj) from the row-major stencil.
fn entry(f: &RiskMapFitter, r: usize, di: isize, dj: isize) -> f64 {
    let (k1, k2) = (f.h.k1 as isize, f.h.k2 as isize);
    let e = ((di + k1 - 1) * f.h.sw as isize + dj + k2 - 1) as usize;
    f.h.dia[f.h.dia_index(e, r / f.h.n2, r % f.h.n2)]
}

#[test]
fn line_block_preconditioner_solves_each_free_block_exactly() {
    for (seed, order) in [[4, 4], [3, 2], [2, 5], [1, 3], [5, 1]]
        .into_iter()
        .enumerate()
    {
        let (f, _) = assembled(order, [0.1, 1e-3, 0.0, 1.0, 0.01][seed], seed as u64);
        let n = f.num_coefficients();
        let free: Vec<bool> = (0..n)
            .map(|i| hash(1000 + i as u64) < 0.7 && f.h.diag(i) > 0.0)
            .collect();
        let r: Vec<f64> = (0..n)
            .map(|i| {
                if free[i] {
                    hash(5000 + i as u64) - 0.5
                } else {
                    0.0
                }
            })
            .collect();
        let mask: Vec<f64> = free.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
        let mut band = f.work.band.clone();
        let mut hl = f.work.hl.clone();
        let mut lanes = f.work.lanes.clone();
        f.h.gather_lines(&mut hl);
        f.h.factor_lines(&hl, &mask, &vec![0; f.h.n1.div_ceil(LINES)], &mut band);
        let mut z = vec![f64::NAN; n];
        f.h.forward_lines(&band, &r, &mut z, &mut lanes);
        f.h.back_lines(&band, &mut z, &mut lanes);
        let (n2, b) = (f.h.n2 as isize, order[1] as isize - 1);
        for row in 0..n {
            if !free[row] {
                assert_eq!(z[row], 0.0);
                continue;
            }
            let j = row as isize % n2;
            let mut bz = 0.0;
            for dj in -b..=b {
                let c = row as isize + dj;
                if j + dj >= 0 && j + dj < n2 && free[c as usize] {
                    bz += entry(&f, row, 0, dj) * z[c as usize];
                }
            }
            assert!(
                (bz - r[row]).abs() <= 1e-9 * (1.0 + r[row].abs()),
                "order {order:?} row {row}: {bz} vs {}",
                r[row]
            );
        }
    }
}

#[test]
fn avx2_sweeps_match_the_scalar_sweeps() {
    // The AVX2 line sweeps (previous rows in registers, any bandwidth, n2 with and
    // without a tail of rows) and column blocks against the plain row-by-row code.
    if !simd_available() {
        return;
    }
    for (seed, order) in [[4, 4], [3, 2], [2, 5], [1, 3], [5, 1], [4, 4]]
        .into_iter()
        .enumerate()
    {
        let (mut f, _) = assembled(order, 0.05, 900 + seed as u64);
        let n = f.num_coefficients();
        let mut w = f.work.clone();
        f.h.inverse_diagonal(&mut w.inv_diag, &mut w.isd);
        let all = seed == 5;
        for i in 0..n {
            let free = (all || hash(2000 + i as u64) < 0.7) && w.inv_diag[i] > 0.0;
            w.mask[i] = if free { 1.0 } else { 0.0 };
        }
        f.h.gather_lines(&mut w.hl);
        f.problem().refactor(&mut w, false);
        let r: Vec<f64> = (0..n)
            .map(|i| (hash(3000 + i as u64) - 0.5) * w.mask[i])
            .collect();
        let sweeps = |f: &RiskMapFitter, w: &mut Work| -> [Vec<f64>; 3] {
            let mut z = vec![f64::NAN; n];
            f.h.forward_lines(&w.band, &r, &mut z, &mut w.lanes);
            let lines = z.clone();
            f.h.solve_columns(&w.band_x, &mut z);
            let columns = z.clone();
            f.h.back_lines(&w.band, &mut z, &mut w.lanes);
            [lines, columns, z]
        };
        let fast = sweeps(&f, &mut w);
        f.h.simd = false;
        let plain = sweeps(&f, &mut w);
        for (stage, (a, b)) in fast.iter().zip(&plain).enumerate() {
            let size = b.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
            assert!(size > 0.0, "{order:?} stage {stage}");
            for i in 0..n {
                assert!(
                    (a[i] - b[i]).abs() <= 1e-12 * size,
                    "{order:?} stage {stage} entry {i}: {} vs {}",
                    a[i],
                    b[i]
                );
            }
        }
    }
}

/// `z = M^-1 r` of the fitter's preconditioner on the free set `mask`.
fn preconditioned(f: &RiskMapFitter, mask: &[f64], r: &[f64]) -> Vec<f64> {
    let mut w = f.work.clone();
    f.h.inverse_diagonal(&mut w.inv_diag, &mut w.isd);
    w.mask.copy_from_slice(mask);
    f.h.gather_lines(&mut w.hl);
    f.problem().refactor(&mut w, false);
    w.r.copy_from_slice(r);
    w.z.fill(f64::NAN);
    f.problem().precondition(&mut w);
    w.z
}

#[test]
fn kronecker_preconditioner_is_exact_for_a_kronecker_matrix_and_spd_on_a_free_set() {
    for (seed, order) in [[4, 4], [3, 2], [2, 5], [1, 3], [5, 1]]
        .into_iter()
        .enumerate()
    {
        let (mut f, _) = assembled(order, 0.0, 300 + seed as u64);
        let (n1, n2, n) = (f.h.n1, f.h.n2, f.num_coefficients());
        let (k1, k2) = (order[0] as isize, order[1] as isize);
        // H = G_x (x) G_y with random symmetric banded, diagonally dominant factors.
        let band = |m: usize, k: isize, salt: u64| -> Vec<Vec<f64>> {
            let mut g = vec![vec![0.0; m]; m];
            for a in 0..m {
                for d in 1..k {
                    let b = a + d as usize;
                    if b < m {
                        let v = hash(salt + (a * 31 + b) as u64) - 0.3;
                        g[a][b] = v;
                        g[b][a] = v;
                    }
                }
            }
            for a in 0..m {
                g[a][a] =
                    0.5 + hash(salt + 7 * a as u64) + g[a].iter().map(|v| v.abs()).sum::<f64>();
            }
            g
        };
        let (gx, gy) = (band(n1, k1, 11), band(n2, k2, 23));
        for r in 0..n {
            let (i, j) = ((r / n2) as isize, (r % n2) as isize);
            for di in -(k1 - 1)..k1 {
                for dj in -(k2 - 1)..k2 {
                    let e = ((di + k1 - 1) * f.h.sw as isize + dj + k2 - 1) as usize;
                    let (i2, j2) = (i + di, j + dj);
                    let inside = i2 >= 0 && j2 >= 0 && i2 < n1 as isize && j2 < n2 as isize;
                    let at = f.h.dia_index(e, i as usize, j as usize);
                    f.h.dia[at] = if inside {
                        gx[i as usize][i2 as usize] * gy[j as usize][j2 as usize]
                    } else {
                        0.0
                    };
                }
            }
        }
        let r: Vec<f64> = (0..n).map(|i| hash(5000 + i as u64) - 0.5).collect();
        let z = preconditioned(&f, &vec![1.0; n], &r);
        let mut hz = vec![0.0; n];
        let mut padded = f.work.padded.clone();
        f.h.apply(&mut 0, &mut padded, &z, None, &mut hz);
        for i in 0..n {
            assert!(
                (hz[i] - r[i]).abs() <= 1e-9 * (1.0 + r[i].abs()),
                "order {order:?} row {i}: {} vs {}",
                hz[i],
                r[i]
            );
        }
        // On a random free set of the assembled (non-Kronecker) H: zero off the
        // free set, symmetric, positive definite.
        let (f, _) = assembled(order, [0.1, 1e-3, 0.0, 1.0, 0.01][seed], seed as u64);
        let mask: Vec<f64> = (0..n)
            .map(|i| {
                if hash(1000 + i as u64) < 0.7 && f.h.diag(i) > 0.0 {
                    1.0
                } else {
                    0.0
                }
            })
            .collect();
        let on = |v: Vec<f64>| -> Vec<f64> { v.iter().zip(&mask).map(|(a, m)| a * m).collect() };
        let r1 = on((0..n).map(|i| hash(6000 + i as u64) - 0.5).collect());
        let r2 = on((0..n).map(|i| hash(8000 + i as u64) - 0.5).collect());
        let (z1, z2) = (
            preconditioned(&f, &mask, &r1),
            preconditioned(&f, &mask, &r2),
        );
        for i in 0..n {
            if mask[i] == 0.0 {
                assert_eq!((z1[i], z2[i]), (0.0, 0.0));
            }
        }
        let (a, b) = (dot(&z1, &r2), dot(&z2, &r1));
        assert!(
            (a - b).abs() <= 1e-10 * (a.abs() + b.abs() + 1e-300),
            "{order:?}: {a} vs {b}"
        );
        assert!(dot(&z1, &r1) > 0.0 && dot(&z2, &r2) > 0.0);
    }
}

#[test]
fn dia_product_and_bucketed_assembly_match_direct_sums() {
    for (seed, order) in [[4, 4], [3, 3], [2, 2], [3, 5]].into_iter().enumerate() {
        let (f, pts) = assembled(order, 0.05, 77 + seed as u64);
        let n = f.num_coefficients();
        // Assembly: against the plain per-point sum of A^T A, A^T z, z^T z.
        let (k1, k2) = (order[0], order[1]);
        let (dense, rhs, zz) = dense_normal_equations(&pts, (&f.knots_x, &f.knots_y), 0.05);
        assert!((f.zz - zz).abs() <= 1e-9 * zz);
        for r in 0..n {
            assert!((f.rhs[r] - rhs[r]).abs() <= 1e-9 * (1.0 + rhs[r].abs()));
            let (i, j) = ((r / f.h.n2) as isize, (r % f.h.n2) as isize);
            for di in -(k1 as isize - 1)..k1 as isize {
                for dj in -(k2 as isize - 1)..k2 as isize {
                    let (i2, j2) = (i + di, j + dj);
                    if i2 < 0 || j2 < 0 || i2 >= f.h.n1 as isize || j2 >= f.h.n2 as isize {
                        continue;
                    }
                    let c = (i2 * f.h.n2 as isize + j2) as usize;
                    let want = dense[r * n + c];
                    let got = entry(&f, r, di, dj);
                    assert!((got - want).abs() <= 1e-9 * (1.0 + want.abs()), "{r} {c}");
                }
            }
        }
        // Product: DIA (with and without a mask) against the dense matrix.
        let x: Vec<f64> = (0..n).map(|i| hash(9000 + i as u64) - 0.3).collect();
        let mask: Vec<bool> = (0..n).map(|i| hash(7000 + i as u64) < 0.6).collect();
        for m in [None, Some(&mask[..])] {
            let mut padded = f.work.padded.clone();
            let mut y = vec![0.0; n];
            f.h.apply(&mut 0, &mut padded, &x, m, &mut y);
            for r in 0..n {
                let want: f64 = (0..n)
                    .filter(|&c| m.is_none_or(|m| m[c]))
                    .map(|c| dense[r * n + c] * x[c])
                    .sum();
                assert!((y[r] - want).abs() <= 1e-9 * (1.0 + want.abs()), "{r}");
            }
        }
    }
}

#[test]
fn pad_writes_each_line_into_its_padded_place() {
    for (seed, order) in [[4, 4], [3, 2], [2, 5], [1, 3], [5, 1]]
        .into_iter()
        .enumerate()
    {
        let (f, _) = assembled(order, 0.1, 70 + seed as u64);
        let n = f.num_coefficients();
        let x: Vec<f64> = (0..n).map(|i| hash(900 + i as u64) - 0.5).collect();
        let len = f.work.padded.len();
        let (mut a, mut b) = (vec![0.0; len], vec![0.0; len]);
        // the reference: one plain copy per line
        let n2 = f.h.n2;
        for i in 0..f.h.n1 {
            f.h.padded_line(&mut a, i)
                .copy_from_slice(&x[i * n2..(i + 1) * n2]);
        }
        f.h.pad(&mut b, &x);
        assert!(a.iter().zip(&b).all(|(u, v)| u.to_bits() == v.to_bits()));
        assert!(a.iter().filter(|v| **v != 0.0).count() > n / 2);
    }
}

#[test]
fn projected_newton_reports_the_objective_and_kkt_of_its_solution() {
    // [6, 6]: a stencil too wide for the f32 CG products (f64 ones instead).
    for (seed, order) in [[4, 4], [3, 2], [2, 5], [1, 3], [5, 1], [6, 6]]
        .into_iter()
        .enumerate()
    {
        let (mut f, _) = assembled(order, 0.1, 80 + seed as u64);
        let n = f.num_coefficients();
        let mut c = vec![0.0; n];
        for kind in ["cold", "warm"] {
            if kind == "warm" {
                for (i, v) in c.iter_mut().enumerate() {
                    *v *= 0.9 + 0.2 * hash(1000 + i as u64);
                }
            }
            let res = f.solve(&mut c);
            assert_eq!(res.status, FitStatus::Converged, "{order:?} {kind}");
            let (obj, kkt) = f.objective_and_kkt(&c);
            assert!(
                (res.objective - obj).abs() <= 1e-10 * (1.0 + obj.abs()),
                "{order:?} {kind}: J {} vs {obj}",
                res.objective
            );
            assert!(
                (res.kkt_residual - kkt).abs() <= 1e-9,
                "{order:?} {kind}: KKT {} vs {kkt}",
                res.kkt_residual
            );
            assert!(kkt <= f.settings.kkt_tolerance * 1.001, "{order:?} {kind}");
        }
    }
}

#[test]
fn f32_product_matches_the_f64_product_to_its_rounding() {
    // y widths 12-16 (a partial block of eight) and 5 (one partial block only).
    let narrow = |order: [usize; 2]| {
        let area = Area {
            x_min: 0.0,
            x_max: 3.0,
            y_min: 0.0,
            y_max: 1.0,
        };
        let s = FitSettings::builder()
            .order(order)
            .knot_spacing(0.5)
            .build()
            .unwrap();
        let mut f = RiskMapFitter::for_area(area, s).unwrap();
        let pts = (0..200u64).map(|k| {
            let p = DVec2::new(3.0 * hash(3 * k), hash(3 * k + 1));
            (p, 10.0 * hash(3 * k + 2))
        });
        f.assemble(pts);
        f
    };
    let cases = [[4, 4], [3, 3], [2, 2], [3, 5], [1, 1], [5, 2]]
        .into_iter()
        .enumerate()
        .map(|(seed, order)| (order, assembled(order, 0.05, 60 + seed as u64).0))
        .chain([([4, 4], narrow([4, 4])), ([2, 3], narrow([2, 3]))]);
    for (order, f) in cases {
        assert!(f.problem().single_precision(), "{order:?}");
        let n = f.num_coefficients();
        let mut w = f.work.clone();
        w.allocate_single(&f.h);
        let x: Vec<f64> = (0..n).map(|i| hash(900 + i as u64) - 0.4).collect();
        let ax: Vec<f64> = x.iter().map(|v| v.abs()).collect();
        let (mut y, mut y32, mut bound) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        let mut count = 0;
        f.h.apply(&mut count, &mut w.padded, &x, None, &mut y);
        // H >= 0 entrywise, so H |x| bounds the sums' magnitudes.
        f.h.apply(&mut count, &mut w.padded, &ax, None, &mut bound);
        // The f64 product that rounds H on the way: the same sums as the DIA
        // product, and every stencil entry rounded into its place.
        w.product_rounding(&f.h, &x);
        for r in 0..n {
            assert!((w.hc[r] - y[r]).abs() <= 1e-12 * bound[r], "{order:?} {r}");
        }
        let nb = f.h.n2.div_ceil(8);
        let check_h32 = |h32: &[f32]| {
            for (k, &v) in f.h.dia.iter().enumerate() {
                let (i, e, j) = (k / (f.h.ss * f.h.n2), k / f.h.n2 % f.h.ss, k % f.h.n2);
                let at = ((i * nb + j / 8) * f.h.ss + e) * 8 + j % 8;
                assert_eq!(h32[at], v as f32, "{order:?} entry {k}");
            }
        };
        check_h32(&w.h32);
        // The portable blocks (all of them) give the same.
        let (mut hc, mut h32) = (vec![0.0; n], vec![0.0; w.h32.len()]);
        f.h.product_rounding_blocks(&w.padded, &mut hc, &mut h32, 0, 0..f.h.n1);
        check_h32(&h32);
        for r in 0..n {
            assert!((hc[r] - y[r]).abs() <= 1e-12 * bound[r], "{order:?} {r}");
        }
        f.h.pad32(&mut w.padded32, &x);
        f.h.product32_padded(&mut count, &w.h32, &w.padded32, &mut y32);
        for r in 0..n {
            let err = (y32[r] - y[r]).abs();
            assert!(
                err <= 4e-6 * bound[r] && bound[r] > 0.0,
                "{order:?} row {r}: {} vs {} (bound {})",
                y32[r],
                y[r],
                bound[r]
            );
        }
        // The scalar kernel gives the same sums (up to the fused rounding).
        let mut ys = vec![0.0; n];
        f.h.product32::<false>(&w.h32, &w.padded32, &mut ys);
        for r in 0..n {
            assert!((ys[r] - y32[r]).abs() <= 1e-6 * bound[r], "{order:?} {r}");
        }
    }
}

#[test]
fn risk_values_beyond_f32_range_are_fitted_with_f64_products() {
    let (mut f, pts) = assembled([4, 4], 0.1, 90);
    // Risk values ~1e40: H p overflows f32, so the CG takes f64 products.
    f.assemble(pts.iter().map(|&(p, z)| (p, 1e40 * z.abs())));
    let n = f.num_coefficients();
    let mut c = vec![0.0; n];
    let res = f.solve(&mut c);
    assert_eq!(res.status, FitStatus::Converged, "{res:?}");
    let (obj, kkt) = f.objective_and_kkt(&c);
    assert!(
        obj.is_finite() && kkt <= f.settings.kkt_tolerance * 1.001,
        "{kkt}"
    );
    assert!(c.iter().all(|v| v.is_finite() && *v >= 0.0));
}

#[test]
fn sparse_trial_product_equals_the_full_product() {
    for (seed, order) in [[4, 4], [3, 2], [2, 5], [1, 3], [5, 1]]
        .into_iter()
        .enumerate()
    {
        let (f, _) = assembled(order, 0.1, 40 + seed as u64);
        let n = f.num_coefficients();
        let mut w = f.work.clone();
        let c: Vec<f64> = (0..n)
            .map(|i| (hash(100 + i as u64) - 0.3).max(0.0))
            .collect();
        for i in 0..n {
            w.mask[i] = if hash(300 + i as u64) < 0.7 { 1.0 } else { 0.0 };
            w.dir[i] = hash(500 + i as u64) - 0.5;
        }
        let alpha = 0.5;
        let mut count = 0;
        let mut padded = w.padded.clone();
        let mut hc = vec![0.0; n];
        f.h.apply(&mut count, &mut padded, &c, None, &mut hc);
        let dfree: Vec<f64> = (0..n).map(|i| w.dir[i] * w.mask[i]).collect();
        let mut hd = vec![0.0; n];
        f.h.apply(&mut count, &mut padded, &dfree, None, &mut hd);
        w.hc.copy_from_slice(&hc);
        w.hd.copy_from_slice(&hd);
        // The Newton point c + alpha d_F, changed in the first and the last entry
        // (corners: the stencil clipped at the borders; at most
        // SPARSE_TRIAL_FRACTION n = 2 entries here) and by round-off (dropped).
        for i in 0..n {
            w.trial[i] = if w.mask[i] > 0.0 {
                c[i] + alpha * w.dir[i]
            } else {
                c[i]
            };
        }
        let tiny = ROUND_OFF;
        w.trial[0] += 0.25;
        w.trial[n - 1] -= 0.125;
        w.trial[n / 3] += 0.1 * tiny;
        assert!(f.h.sparse_trial_product(&mut w, &c, alpha, tiny));
        assert_eq!(w.delta.len(), 2);
        let mut want = vec![0.0; n];
        let mut trial = w.trial.clone();
        trial[n / 3] -= 0.1 * tiny;
        f.h.apply(&mut count, &mut padded, &trial, None, &mut want);
        for i in 0..n {
            assert!(
                (w.htrial[i] - want[i]).abs() <= 1e-10 * (1.0 + want[i].abs()),
                "order {order:?} row {i}: {} vs {}",
                w.htrial[i],
                want[i]
            );
        }
        // Too many changed entries: no result, a product is cheaper.
        for i in 0..n {
            w.trial[i] += 1.0;
        }
        assert!(!f.h.sparse_trial_product(&mut w, &c, alpha, tiny));
    }
}

/// A warm `fit` computes its start's `H c` and the f32 copy of H inside the assembly:
/// the same solve, bit for bit, as `assemble` then `solve` (bucketed cubic and the
/// per-point path of other orders; a warm start with negative and non-finite entries,
/// projected first), and the next solve after a plain `assemble` does not reuse it.
#[test]
fn warm_fit_with_the_fused_start_equals_assemble_then_solve() {
    for (seed, order) in [[4, 4], [3, 5], [2, 2]].into_iter().enumerate() {
        let seed = 500 + 7 * seed as u64;
        let (mut fused, _) = assembled(order, 0.1, seed);
        let mut warm = vec![0.0; fused.num_coefficients()];
        fused.solve(&mut warm);
        warm[3] = -1.0;
        warm[5] = f64::NAN;
        let mut apart = fused.clone();
        let (_, cloud) = assembled(order, 0.1, seed + 1);
        let (mut c1, mut c2) = (warm.clone(), warm.clone());
        let r1 = fused.fit(cloud.iter().copied(), &mut c1);
        apart.assemble(cloud.iter().copied());
        let r2 = apart.solve(&mut c2);
        assert_eq!(r1.status, FitStatus::Converged, "{order:?}");
        let bits = |c: &[f64]| c.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&c1), bits(&c2), "{order:?}");
        assert_eq!(
            (r1.iterations, r1.cg_iterations, r1.products),
            (r2.iterations, r2.cg_iterations, r2.products),
            "{order:?}"
        );
        assert_eq!(r1.objective.to_bits(), r2.objective.to_bits(), "{order:?}");
        assert_eq!(r1.kkt_residual.to_bits(), r2.kkt_residual.to_bits());
        // A plain assemble of another cloud: the solve computes its own start.
        let (_, other) = assembled(order, 0.1, seed + 2);
        let (mut c3, mut c4) = (warm.clone(), warm.clone());
        fused.assemble(other.iter().copied());
        let r3 = fused.solve(&mut c3);
        apart.assemble(other.iter().copied());
        let r4 = apart.solve(&mut c4);
        assert_eq!(bits(&c3), bits(&c4), "{order:?}");
        assert_eq!(r3.objective.to_bits(), r4.objective.to_bits(), "{order:?}");
    }
}

/// The sparse-coefficient count: a dense cloud over the whole area has none; a cloud
/// over the left half only (and a few scattered points on the right) has the right
/// half's coefficients, as counted point by point from the basis supports (cubic,
/// bucketed; order 5 x 3, per point).
#[test]
fn coefficients_without_points_in_their_support_are_counted() {
    let area = Area {
        x_min: 0.0,
        x_max: 8.0,
        y_min: 0.0,
        y_max: 6.0,
    };
    let grid = |spacing: f64, x_max: f64| {
        let mut pts = Vec::new();
        let (mut x, mut k) = (0.5 * spacing, 0u64);
        while x < x_max {
            let mut y = 0.5 * spacing;
            while y < 6.0 {
                pts.push((DVec2::new(x, y), 10.0 * hash(k)));
                (y, k) = (y + spacing, k + 1);
            }
            x += spacing;
        }
        pts
    };
    for order in [[4, 4], [5, 3]] {
        let s = FitSettings::builder()
            .order(order)
            .knot_spacing(0.5)
            .build()
            .unwrap();
        let mut f = RiskMapFitter::for_area(area, s).unwrap();
        let mut c = vec![0.0; f.num_coefficients()];
        let dense = f.fit(grid(0.25, 8.0), &mut c);
        assert_eq!(dense.sparse_coefficients, 0, "{order:?}");
        assert_eq!(dense.coefficients, f.num_coefficients());
        let mut half = grid(0.25, 4.0);
        half.extend([(6.1, 1.2), (7.3, 4.4), (5.2, 5.9)].map(|(x, y)| (DVec2::new(x, y), 1.0)));
        // Point by point: each point adds 1 to the k1 x k2 coefficients of its cell.
        let (kx, ky) = f.knots();
        let (n1, n2) = (kx.num_basis(), ky.num_basis());
        let mut support = vec![0usize; n1 * n2];
        for (p, _) in &half {
            let (sx, sy) = (kx.find_span(p.x), ky.find_span(p.y));
            for i in sx + 1 - order[0]..=sx {
                for j in sy + 1 - order[1]..=sy {
                    support[i * n2 + j] += 1;
                }
            }
        }
        let want = support
            .iter()
            .filter(|&&m| m < SPARSE_SUPPORT_POINTS)
            .count();
        assert!(want > n1 * n2 / 3, "{order:?}: {want} of {}", n1 * n2);
        let sparse = f.fit(half.iter().copied(), &mut c);
        assert_eq!(sparse.sparse_coefficients, want, "{order:?}");
    }
}

/// A warm refit of a jittered cloud with a zero-risk region (a 10-risk disc on zero
/// risk, 0.25 m grid, 0.5 m cubic knots): it converges, and every line-search trial's
/// `H trial` is summed from the CG's products (products = CG + the start's + the f64
/// confirmation). The zero region's coefficients sit at 0 with a zero gradient; were
/// they free, the Newton step would ring through the region and its projected trial
/// point need full products (BENCHMARKS.md, session 19).
#[test]
fn a_warm_refit_keeps_the_zero_region_at_rest() {
    let area = Area {
        x_min: 0.0,
        x_max: 10.0,
        y_min: 0.0,
        y_max: 8.0,
    };
    let cloud = |seed: u64| {
        jittered_grid(seed, [40, 32], |p| {
            if p.distance(DVec2::new(4.0, 4.0)) < 1.6 {
                10.0
            } else {
                0.0
            }
        })
    };
    let s = FitSettings::builder().knot_spacing(0.5).build().unwrap();
    let mut f = RiskMapFitter::for_area(area, s).unwrap();
    let mut c = vec![0.0; f.num_coefficients()];
    assert_eq!(f.fit(cloud(1), &mut c).status, FitStatus::Converged);
    let zeros = c.iter().filter(|&&v| v == 0.0).count();
    assert!(zeros > c.len() / 3, "a zero region: {zeros} of {}", c.len());
    for seed in 2..6 {
        let res = f.fit(cloud(1000 * seed), &mut c);
        assert_eq!(res.status, FitStatus::Converged, "seed {seed}");
        assert!(res.kkt_residual <= f.settings.kkt_tolerance, "seed {seed}");
        assert!(res.iterations >= 1, "seed {seed}: a refit, not a no-op");
        assert!(
            res.products <= res.cg_iterations + 2,
            "seed {seed}: {} products, {} CG",
            res.products,
            res.cg_iterations
        );
    }
}

/// The upper-half product (the f64 confirmation's) equals the full stencil product to
/// round-off, for several orders (bucketed and per-point assemblies), from a padded
/// accumulator left dirty by an earlier call.
#[test]
fn upper_half_product_equals_the_full_product() {
    for (seed, order) in [[4, 4], [3, 2], [2, 5], [1, 3], [5, 1]]
        .into_iter()
        .enumerate()
    {
        let (f, _) = assembled(order, 0.05, 300 + seed as u64);
        let h = &f.h;
        let mut w = Work::new(h);
        let n = h.n1 * h.n2;
        w.ypad.fill(7.0);
        for round in 0..2u64 {
            let x: Vec<f64> = (0..n)
                .map(|i| hash(round * 7919 + i as u64) - 0.3)
                .collect();
            let (mut full, mut upper) = (vec![0.0; n], vec![0.0; n]);
            let mut count = 0;
            h.apply(&mut count, &mut w.padded, &x, None, &mut full);
            h.apply_upper(&mut count, &mut w.padded, &mut w.ypad, &x, &mut upper);
            assert_eq!(count, 2, "one product each");
            let scale = full.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
            for (a, b) in full.iter().zip(&upper) {
                assert!((a - b).abs() <= 1e-13 * scale, "{order:?}: {a} vs {b}");
            }
        }
    }
}

/// Warm refits as the bench's (each cloud a new jitter of a 0.25 m grid, the risk's
/// edges wobbling 5 cm, 0.5 m cubic knots): each converges within the tolerance, and a
/// step begun below the full-step threshold is the last one, so the refits take at
/// most 3 Newton steps each (with an inexact step there, most took 4; BENCHMARKS.md,
/// session 22).
#[test]
fn warm_refits_of_new_jitter_end_with_the_full_step() {
    let area = Area {
        x_min: 0.0,
        x_max: 16.0,
        y_min: 0.0,
        y_max: 10.0,
    };
    let cloud = |seed: u64| {
        let centre = DVec2::new(6.0, 5.0) + 0.05 * DVec2::from_angle(seed as f64);
        jittered_grid(seed, [64, 40], |p| {
            let d = p - centre;
            if d.x.abs() < 2.2 && d.y.abs() < 1.1 {
                10.0
            } else if p.x > 11.0 {
                1.0 + 0.1 * p.y
            } else {
                0.0
            }
        })
    };
    let s = FitSettings::builder().knot_spacing(0.5).build().unwrap();
    let mut f = RiskMapFitter::for_area(area, s).unwrap();
    let mut c = vec![0.0; f.num_coefficients()];
    assert_eq!(f.fit(cloud(1), &mut c).status, FitStatus::Converged);
    let mut newton = Vec::new();
    for seed in 2..10 {
        let res = f.fit(cloud(1000 * seed), &mut c);
        assert_eq!(res.status, FitStatus::Converged, "seed {seed}");
        assert!(res.kkt_residual <= f.settings.kkt_tolerance, "seed {seed}");
        // The returned residual is the f64 one: recompute it from the coefficients.
        let (_, kkt) = f.objective_and_kkt(&c);
        assert!(kkt <= f.settings.kkt_tolerance, "seed {seed}: {kkt:e}");
        eprintln!(
            "seed {seed}: newton {} cg {} products {} kkt {:e}",
            res.iterations, res.cg_iterations, res.products, res.kkt_residual
        );
        newton.push(res.iterations);
    }
    assert!(
        newton.iter().all(|&n| n <= 3),
        "Newton steps per refit {newton:?}"
    );
}
