//! Tests of the assembly: the kernels against the per-point and dense references.

use super::*;
use crate::risk_map::fit::{FitSettings, RiskMapFitter};
use crate::risk_map::tests::{dense_normal_equations, hash};

/// Clamped non-uniform knots over `[lo, lo + 3]` (a double interior knot if k >= 2).
fn knots(k: usize, lo: f64) -> KnotVector {
    let mut t = vec![lo; k];
    let interior: &[f64] = if k >= 2 {
        &[0.3, 0.9, 0.9, 1.25, 1.7, 2.2, 2.6]
    } else {
        &[0.3, 0.9, 1.25, 1.7, 2.2, 2.6]
    };
    t.extend(interior.iter().map(|v| lo + v));
    t.extend(std::iter::repeat_n(lo + 3.0, k));
    KnotVector::new(t, k).unwrap()
}

#[test]
fn span_polynomials_equal_the_basis_recursion() {
    for k in 1..=MAX_ORDER {
        for kv in [
            knots(k, -1.0),
            KnotVector::uniform(0.0, 5.0, 0.7, k).unwrap(),
        ] {
            let poly = SpanPolynomials::new(&kv);
            let (lo, hi) = kv.domain();
            for s in 0..400u64 {
                let x = match s {
                    0 => lo,
                    1 => hi,
                    2 => lo + 0.9,
                    _ => lo + (hi - lo) * hash(s + 100 * k as u64),
                };
                let span = kv.find_span(x);
                let mut want = [0.0; MAX_ORDER];
                kv.basis(x, span, &mut want);
                let (c, u) = poly.locate(&kv, x);
                assert_eq!(c + k - 1, span);
                let mut got = [0.0; MAX_ORDER];
                poly.eval_any(c, u, &mut got);
                for a in 0..k {
                    assert!(
                        (got[a] - want[a]).abs() <= 1e-13,
                        "k {k} x {x}: {got:?} vs {want:?}"
                    );
                }
            }
        }
    }
}

/// The DIA assembly (bucketed kernels for orders (2,2), (3,3), (4,4), per point
/// otherwise) against a dense sum over the points with the Piegl-Tiller basis, on
/// non-uniform knots with a double knot: every entry of H, A^T z and z^T z to
/// 1e-12 relative to the largest entry.
#[test]
fn dia_assembly_equals_the_dense_reference_for_orders_1_to_5() {
    for k1 in 1..=5 {
        for k2 in 1..=5 {
            let (kx, ky) = (knots(k1, -1.0), knots(k2, 2.0));
            let lambda = 0.03;
            let s = FitSettings::builder().lambda(lambda).build().unwrap();
            let mut f = RiskMapFitter::new(kx.clone(), ky.clone(), s).unwrap();
            let seed = 1000 * (k1 * 8 + k2) as u64;
            let mut pts: Vec<(DVec2, f64)> = (0..700u64)
                .map(|m| {
                    let p = DVec2::new(
                        -1.0 + 3.0 * hash(seed + 3 * m),
                        2.0 + 3.0 * hash(seed + 3 * m + 1),
                    );
                    (p, 40.0 * hash(seed + 3 * m + 2) - 5.0)
                })
                .collect();
            // Points on knots, corners and edges.
            for (x, y) in [
                (-1.0, 2.0),
                (2.0, 5.0),
                (-0.1, 2.9),
                (2.0, 3.25),
                (0.7, 5.0),
            ] {
                pts.push((DVec2::new(x, y), 7.0));
            }
            f.assemble(pts.iter().copied());
            let (n1, n2) = (kx.num_basis(), ky.num_basis());
            let n = n1 * n2;
            let (dense, rhs, zz) = dense_normal_equations(&pts, (&kx, &ky), lambda);
            let hmax = dense.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
            let bmax = rhs.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
            assert!((f.zz - zz).abs() <= 1e-12 * zz);
            let (sw, ss) = (2 * k2 - 1, (2 * k1 - 1) * (2 * k2 - 1));
            for r in 0..n {
                assert!((f.rhs[r] - rhs[r]).abs() <= 1e-12 * bmax, "{k1} {k2} {r}");
                let (i, j) = (r / n2, r % n2);
                for e in 0..ss {
                    let (di, dj) = ((e / sw) as isize - k1 as isize + 1, (e % sw) as isize);
                    let dj = dj - k2 as isize + 1;
                    let (i2, j2) = (i as isize + di, j as isize + dj);
                    let inside = i2 >= 0 && j2 >= 0 && i2 < n1 as isize && j2 < n2 as isize;
                    let want = if inside {
                        dense[r * n + (i2 as usize) * n2 + j2 as usize]
                    } else {
                        0.0
                    };
                    let got = f.h.dia[f.h.dia_index(e, i, j)];
                    assert!(
                        (got - want).abs() <= 1e-12 * hmax,
                        "orders ({k1},{k2}) row {r} entry ({di},{dj}): {got} vs {want}"
                    );
                }
            }
            // Off-stencil couplings are zero in the dense sum.
            for r in 0..n {
                for c in 0..n {
                    let (di, dj) = (
                        (c / n2) as isize - (r / n2) as isize,
                        (c % n2) as isize - (r % n2) as isize,
                    );
                    if di.unsigned_abs() >= k1 || dj.unsigned_abs() >= k2 {
                        assert_eq!(dense[r * n + c], 0.0);
                    }
                }
            }
        }
    }
}

/// The lower DIA planes copied from their mirrors (the default) equal the summed
/// ones (the reference path) bit for bit, with H, `A^T z` and `z^T z` otherwise
/// the same too: both kernels (AVX2 + FMA where the CPU has them, portable),
/// orders 2 to 4, uniform 0.5 m knots and non-uniform ones with a double knot, a
/// cloud with empty and crowded cells and points on knot lines.
#[test]
fn mirrored_lower_planes_equal_the_summed_ones_bit_for_bit() {
    for k in 2..=4 {
        let layouts = [
            (knots(k, -1.0), knots(k, 2.0)),
            (
                KnotVector::uniform(-6.0, 5.5, 0.5, k).unwrap(),
                KnotVector::uniform(2.0, 9.0, 0.5, k).unwrap(),
            ),
        ];
        for (kx, ky) in layouts {
            let ((xa, xb), (ya, yb)) = (kx.domain(), ky.domain());
            let mut pts: Vec<(DVec2, f64)> = (0..2500u64)
                .map(|m| {
                    let (u, v) = (hash(3 * m + 7), hash(3 * m + 8));
                    let p = DVec2::new(xa + (xb - xa) * u * u, ya + (yb - ya) * v);
                    (p, 30.0 * hash(3 * m + 9) - 4.0)
                })
                .collect();
            for &x in kx.knots() {
                pts.push((DVec2::new(x, ya + 0.3 * (yb - ya)), 2.0));
            }
            for simd in [false, simd_available()] {
                let mut sums = Vec::new();
                for sum_lower in [false, true] {
                    let mut h = NormalMatrix::new(&kx, &ky);
                    h.dia.fill(f64::NAN);
                    let mut rhs = vec![f64::NAN; h.n1 * h.n2];
                    let mut a = Assembly::new([&kx, &ky]);
                    a.polys.simd = simd;
                    a.polys.sum_lower = sum_lower;
                    let done = a.run(
                        [&kx, &ky],
                        0.02,
                        pts.iter().copied(),
                        &mut h,
                        &mut rhs,
                        None,
                    );
                    assert_eq!(done.used, pts.len());
                    sums.push((h.dia, rhs, done.zz));
                }
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert!(
                    sums[0].0.iter().all(|v| v.is_finite()),
                    "every entry written"
                );
                assert_eq!(
                    bits(&sums[0].0),
                    bits(&sums[1].0),
                    "H, order {k}, simd {simd}"
                );
                assert_eq!(bits(&sums[0].1), bits(&sums[1].1), "A^T z");
                assert_eq!(sums[0].2.to_bits(), sums[1].2.to_bits(), "z^T z");
            }
        }
    }
}

/// The uniform-knot fast path of the cell search is `find_span` exactly: on every
/// knot, one ulp either side of it, at the ends, outside and at random.
#[test]
fn cell_search_equals_find_span() {
    for (lo, hi, h, k) in [
        (-30.0, 30.0, 0.5, 4),
        (-22.0, 22.0, 0.5, 4),
        (0.1, 7.3, 0.7, 3),
    ] {
        let kv = KnotVector::uniform(lo, hi, h, k).unwrap();
        let poly = SpanPolynomials::new(&kv);
        assert!(poly.scale > 0.0);
        let mut xs = vec![lo, hi, lo - 1.0, hi + 1.0, f64::NAN];
        for &t in kv.knots() {
            xs.extend([t, t.next_down(), t.next_up()]);
        }
        xs.extend((0..2000u64).map(|s| lo + (hi - lo) * hash(s + 17)));
        for x in xs {
            let want = kv.find_span(x) + 1 - k;
            assert_eq!(poly.cell_of(&kv, x), want, "x {x}");
            // The fast path of `locate`: the same cell and bit for bit the same u.
            let (c, u) = poly.locate(&kv, x);
            let u_want = (x - poly.start[want]) * poly.inv_width[want];
            assert_eq!(c, want, "x {x}");
            assert_eq!(u.to_bits(), u_want.to_bits(), "x {x}");
        }
    }
}

/// Points whose iterator reports `hint` as its length, right or wrong.
struct Hinted<I> {
    inner: I,
    hint: (usize, Option<usize>),
}

impl<I: Iterator> Iterator for Hinted<I> {
    type Item = I::Item;
    fn next(&mut self) -> Option<I::Item> {
        self.inner.next()
    }
    fn size_hint(&self) -> (usize, Option<usize>) {
        self.hint
    }
}

/// The bucketing writes its buffers by index up to the iterator's bound and grows
/// them past it: H, `A^T z`, `z^T z` and the counts are bit for bit a fresh
/// assembly's whatever the length hint says (too short, none, too long) and after
/// a larger cloud (whose points stay in the buffers beyond this one's).
#[test]
fn bucketing_is_exact_whatever_the_length_hint_and_the_cloud_before() {
    let (kx, ky) = (
        KnotVector::uniform(0.0, 6.0, 0.5, 4).unwrap(),
        KnotVector::uniform(-2.0, 3.0, 0.5, 4).unwrap(),
    );
    let cloud = |n: u64, seed: u64| -> Vec<(DVec2, f64)> {
        (0..n)
            .map(|m| {
                let s = 3 * (m + seed);
                // some outside the area, one non-finite: skipped
                let p = DVec2::new(-0.5 + 7.0 * hash(s), -2.2 + 5.4 * hash(s + 1));
                let z = if m == 7 { f64::NAN } else { 20.0 * hash(s + 2) };
                (p, z)
            })
            .collect()
    };
    let (big, small) = (cloud(5000, 1), cloud(1200, 9000));
    let assemble = |a: &mut Assembly, pts: &[(DVec2, f64)], hint| {
        let mut h = NormalMatrix::new(&kx, &ky);
        let mut rhs = vec![f64::NAN; h.n1 * h.n2];
        h.dia.fill(f64::NAN);
        let points = Hinted {
            inner: pts.iter().copied(),
            hint,
        };
        let done = a.run([&kx, &ky], 0.01, points, &mut h, &mut rhs, None);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        (
            bits(&h.dia),
            bits(&rhs),
            done.zz.to_bits(),
            done.used,
            done.skipped,
            done.sparse,
        )
    };
    for pts in [&big, &small] {
        let n = pts.len();
        let want = assemble(&mut Assembly::new([&kx, &ky]), pts, (n, Some(n)));
        assert!(
            want.3 > n / 2 && want.4 > 0,
            "used {} skipped {}",
            want.3,
            want.4
        );
        for hint in [(0, Some(10)), (0, None), (2 * n, Some(3 * n)), (n, Some(n))] {
            let mut reused = Assembly::new([&kx, &ky]);
            assemble(&mut reused, &big, (0, Some(big.len())));
            assert!(assemble(&mut reused, pts, hint) == want, "hint {hint:?}");
            assert!(
                assemble(&mut Assembly::new([&kx, &ky]), pts, hint) == want,
                "hint {hint:?}"
            );
        }
    }
}

/// A random cloud over uniform 0.5 m cubic knots (the default) with points on knot
/// lines, on the edges and corners, several cells empty and some crowded: the
/// bucketed kernel (four cells per vector, H written line by line) against the
/// per-point reference, every entry of H, A^T z and z^T z to 1e-12 relative to the
/// largest; the lower planes are exactly the mirrored upper ones (the solver's
/// sparse trial product relies on it).
#[test]
fn bucketed_kernel_equals_the_per_point_assembly_on_default_knots() {
    let (kx, ky) = (
        KnotVector::uniform(-6.0, 5.5, 0.5, 4).unwrap(),
        KnotVector::uniform(2.0, 9.0, 0.5, 4).unwrap(),
    );
    let mut pts: Vec<(DVec2, f64)> = Vec::new();
    for m in 0..3000u64 {
        let (u, v) = (hash(3 * m), hash(3 * m + 1));
        // The cloud thins out towards +x: empty cells there, crowded ones at -x.
        let p = DVec2::new(-6.0 + 11.5 * u * u, 2.0 + 7.0 * v);
        pts.push((p, 30.0 * hash(3 * m + 2) - 4.0));
    }
    for (a, &x) in kx.knots().iter().enumerate() {
        for &y in &ky.knots()[..ky.knots().len() - 1] {
            pts.push((DVec2::new(x, y), a as f64 * 0.1));
        }
    }
    for (x, y) in [
        (-6.0, 2.0),
        (5.5, 9.0),
        (-6.0, 9.0),
        (5.5, 2.0),
        (1.3, 9.0),
        (5.5, 4.4),
    ] {
        pts.push((DVec2::new(x, y), 3.0));
    }
    let lambda = 0.01;
    let (mut h, mut h_ref) = (NormalMatrix::new(&kx, &ky), NormalMatrix::new(&kx, &ky));
    let n = h.n1 * h.n2;
    let (mut rhs, mut rhs_ref) = (vec![f64::NAN; n], vec![f64::NAN; n]);
    h.dia.fill(f64::NAN);
    let mut a = Assembly::new([&kx, &ky]);
    let done = a.run(
        [&kx, &ky],
        lambda,
        pts.iter().copied(),
        &mut h,
        &mut rhs,
        None,
    );
    let (mut zz_ref, mut sums) = (0.0, 0);
    let mut out = Sums {
        h: &mut h_ref,
        rhs: &mut rhs_ref,
        zz: &mut zz_ref,
        fused: None,
    };
    a.per_point_any([&kx, &ky], lambda, pts.iter().copied(), &mut out);
    assert_eq!(done.used, pts.len());
    assert!((done.zz - zz_ref).abs() <= 1e-12 * zz_ref);
    let hmax = h_ref.dia.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    let bmax = rhs_ref.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    for (k, (&got, &want)) in h.dia.iter().zip(&h_ref.dia).enumerate() {
        assert!(
            (got - want).abs() <= 1e-12 * hmax,
            "H entry {k}: {got} vs {want}"
        );
        sums += usize::from(want != 0.0);
    }
    for (got, want) in rhs.iter().zip(&rhs_ref) {
        assert!((got - want).abs() <= 1e-12 * bmax, "{got} vs {want}");
    }
    assert!(sums > n * 30, "a dense stencil: {sums} non-zero entries");
    // Exact symmetry: entry (di, dj) of row (i, j) is entry (-di, -dj) of row
    // (i + di, j + dj).
    let (k1, k2, sw) = (h.k1 as isize, h.k2 as isize, h.sw);
    for i in 0..h.n1 as isize {
        for j in 0..h.n2 as isize {
            for di in 1 - k1..k1 {
                for dj in 1 - k2..k2 {
                    let (i2, j2) = (i + di, j + dj);
                    if i2 < 0 || j2 < 0 || i2 >= h.n1 as isize || j2 >= h.n2 as isize {
                        continue;
                    }
                    let e = ((di + k1 - 1) as usize) * sw + (dj + k2 - 1) as usize;
                    let e2 = ((k1 - 1 - di) as usize) * sw + (k2 - 1 - dj) as usize;
                    let a = h.dia[h.dia_index(e, i as usize, j as usize)];
                    let b = h.dia[h.dia_index(e2, i2 as usize, j2 as usize)];
                    assert_eq!(a.to_bits(), b.to_bits(), "({i},{j}) ({di},{dj})");
                }
            }
        }
    }
}

/// `z^T z`, summed group by group inside the cell kernel, is the serial sum over the
/// points in bucket order bit for bit (both kernels, orders 2 to 4, a y cell count
/// that is no multiple of the lanes, empty and crowded cells, points outside).
#[test]
fn z_t_z_is_the_serial_sum_in_bucket_order_bit_for_bit() {
    for k in 2..=4 {
        let kx = KnotVector::uniform(-6.0, 5.5, 0.5, k).unwrap();
        let ky = KnotVector::uniform(2.0, 9.3, 0.5, k).unwrap();
        let ((xa, xb), (ya, yb)) = (kx.domain(), ky.domain());
        let pts: Vec<(DVec2, f64)> = (0..3000u64)
            .map(|m| {
                let (u, v) = (hash(3 * m + 17), hash(3 * m + 18));
                let p = DVec2::new(xa - 0.5 + (xb - xa + 1.0) * u * u, ya + (yb - ya) * v);
                (p, 30.0 * hash(3 * m + 19) - 4.0)
            })
            .collect();
        for simd in [false, simd_available()] {
            let mut h = NormalMatrix::new(&kx, &ky);
            let mut rhs = vec![0.0; h.n1 * h.n2];
            let mut a = Assembly::new([&kx, &ky]);
            a.polys.simd = simd;
            let done = a.run(
                [&kx, &ky],
                0.02,
                pts.iter().copied(),
                &mut h,
                &mut rhs,
                None,
            );
            assert!(done.skipped > 0 && done.used == a.buf.sorted.len());
            let serial = a.buf.sorted.iter().fold(0.0, |s: f64, p| {
                if simd {
                    p[2].mul_add(p[2], s)
                } else {
                    p[2] * p[2] + s
                }
            });
            assert_eq!(
                done.zz.to_bits(),
                serial.to_bits(),
                "order {k}, simd {simd}"
            );
        }
    }
}

/// The direct placement (each cell's room from the last cloud's count) against the
/// counting sort of a fresh assembly, bit for bit (H, `A^T z`, `z^T z`, counts,
/// sparse coefficients), over a sequence of clouds: jittered grids like the bench's
/// (the same count per cell, a new jitter each), one with crowded cells (overflow:
/// compacted), one with fewer points (cells with room to spare: gaps), one with
/// points outside and non-finite, then the crowded one again (with slack).
#[test]
fn direct_placement_equals_the_counting_sort_bit_for_bit() {
    let (kx, ky) = (
        KnotVector::uniform(0.0, 6.0, 0.5, 4).unwrap(),
        KnotVector::uniform(-2.0, 3.0, 0.5, 4).unwrap(),
    );
    // A 0.25 m grid, jittered within its sub-cells (4 points per knot cell).
    let grid = |seed: u64, keep: &dyn Fn(usize) -> bool| -> Vec<(DVec2, f64)> {
        let mut out = Vec::new();
        for j in 0..20 {
            for i in 0..24 {
                let m = (j * 24 + i) as u64;
                if !keep(m as usize) {
                    continue;
                }
                let s = 3 * (m + 1000 * seed);
                let p = DVec2::new(
                    (i as f64 + 0.5 + 0.5 * (hash(s) - 0.5)) * 0.25,
                    -2.0 + (j as f64 + 0.5 + 0.5 * (hash(s + 1) - 0.5)) * 0.25,
                );
                out.push((p, 10.0 * hash(s + 2)));
            }
        }
        out
    };
    let all = |_: usize| true;
    let mut crowded = grid(3, &all);
    crowded.extend((0..40).map(|m| (DVec2::new(1.1 + 0.01 * m as f64, 0.3), 1.0 + m as f64)));
    let sparse = grid(4, &|m| m % 3 != 0);
    let mut odd = grid(5, &all);
    odd.insert(17, (DVec2::new(-1.0, 0.0), 1.0));
    odd.insert(40, (DVec2::new(1.0, 0.0), f64::INFINITY));
    let clouds = [
        grid(1, &all),
        grid(2, &all),
        crowded.clone(),
        grid(6, &all),
        sparse,
        odd,
        crowded,
        grid(7, &all),
    ];
    let assemble = |a: &mut Assembly, pts: &[(DVec2, f64)]| {
        let mut h = NormalMatrix::new(&kx, &ky);
        let mut rhs = vec![f64::NAN; h.n1 * h.n2];
        h.dia.fill(f64::NAN);
        let done = a.run(
            [&kx, &ky],
            0.01,
            pts.iter().copied(),
            &mut h,
            &mut rhs,
            None,
        );
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let counts = a.buf.start.clone();
        (
            bits(&h.dia),
            bits(&rhs),
            done.zz.to_bits(),
            [done.used, done.skipped, done.sparse],
            counts,
        )
    };
    let mut reused = Assembly::new([&kx, &ky]);
    for (n, pts) in clouds.iter().enumerate() {
        let want = assemble(&mut Assembly::new([&kx, &ky]), pts);
        let direct = !reused.buf.count.is_empty();
        let got = assemble(&mut reused, pts);
        assert!(got == want, "cloud {n} (direct {direct})");
        assert_eq!(direct, n > 0);
    }
    // The jittered grids need no compaction: the crowded cloud grew the slack.
    assert!(reused.buf.slack >= 1);
}
