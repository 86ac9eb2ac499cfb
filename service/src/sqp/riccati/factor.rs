//! The Riccati recursion of the Newton systems, kept in factored form (`P_k = L_k D_k
//! L_k'`), and its solve.

use super::{Mat5, Mat7};
use crate::model::{NU, NX, NXU, Sens};

/// `M_uu^-1` and the feedback gain `K` of one stage.
type StageGain = ([[f64; NU]; NU], [[f64; NX]; NU]);

/// Right-hand sides one sweep of [`Factor::solve_n`] can take.
const RHS_MAX: usize = 2;

/// The Riccati factorisation and its solve scratch.
#[derive(Debug, Clone)]
pub(super) struct Factor {
    /// Modified Hessians `Q_k`.
    pub(super) qm: Vec<Mat7>,
    /// `P_k`.
    pub(super) pm: Vec<Mat5>,
    /// `M_uu^-1`.
    pub(super) inv: Vec<[[f64; NU]; NU]>,
    /// Feedback `K_k = -M_uu^-1 M_ux`.
    pub(super) gain: Vec<[[f64; NX]; NU]>,
    /// Solve scratch: `p_k`, feed-forward `k_k` (one vector per right-hand side of
    /// `solve_n`: a single solve reads contiguous entries).
    pub(super) p: [Vec<[f64; NX]>; RHS_MAX],
    pub(super) kff: [Vec<[f64; NU]>; RHS_MAX],
}

impl Factor {
    pub(super) fn new(n: usize) -> Self {
        Factor {
            qm: vec![[[0.0; NXU]; NXU]; n + 1],
            pm: vec![[[0.0; NX]; NX]; n + 1],
            inv: vec![[[0.0; NU]; NU]; n],
            gain: vec![[[0.0; NX]; NU]; n],
            p: std::array::from_fn(|_| vec![[0.0; NX]; n + 1]),
            kff: std::array::from_fn(|_| vec![[0.0; NU]; n]),
        }
    }

    /// Backward Riccati recursion on `qm` in factored form: `P_k = L_k D_k L_k'` from a
    /// positive-semidefinite LDL' of the Schur complement (pivots lost to cancellation
    /// are clamped to 0), so every `P_k` and `M` stays PSD however large the barrier
    /// terms of active state bounds become. False if an `M_uu` is not positive definite.
    ///
    /// Per stage: `L'[A B]` (L unit lower triangular), the upper triangle of
    /// `M = Q_k + (L'[A B])' D (L'[A B])`, the 2x2 inverse of `M_uu` by its determinant,
    /// the gain and the Schur complement (see [`stage`]), no `[A B]'P` (the solve forms
    /// `[A B]'(P c + p)` itself). The stage's loops have constant trip counts (column
    /// indices as const parameters where the compiler would not unroll otherwise): at
    /// N = 50 this took the factorisation from 7.3 to 5.3 us
    /// (`riccati_kernel_timing_diagnostic`), so it ran at the throughput of its scalar
    /// code, not at the latency of its chain.
    #[cfg(test)]
    pub(super) fn factor(&mut self, dynamics: &[Sens]) -> bool {
        self.factor_with(dynamics, |_, _| {})
    }

    /// [`Factor::factor`] with `qm[k]` written by `make_q(k, &mut qm[k])` just before
    /// stage `k` uses it (stage `N` first): the blocks' arithmetic then overlaps the
    /// recursion's chain of dependent operations.
    #[inline(always)]
    pub(super) fn factor_with(
        &mut self,
        dynamics: &[Sens],
        mut make_q: impl FnMut(usize, &mut Mat7),
    ) -> bool {
        let n = self.pm.len() - 1;
        make_q(n, &mut self.qm[n]);
        let mut s = [[0.0; NX]; NX];
        for (i, row) in s.iter_mut().enumerate() {
            row.copy_from_slice(&self.qm[n][i][..NX]);
        }
        let (mut l, mut dg) = ([[0.0; NX]; NX], [0.0; NX]);
        ldl_psd(&s, &mut l, &mut dg);
        ldlt(&l, &dg, &mut self.pm[n]);
        for k in (0..n).rev() {
            make_q(k, &mut self.qm[k]);
            let Some((inv, gain)) = stage(&l, &dg, &dynamics[k], &self.qm[k], &mut s) else {
                return false;
            };
            ldl_psd(&s, &mut l, &mut dg);
            ldlt(&l, &dg, &mut self.pm[k]);
            self.inv[k] = inv;
            self.gain[k] = gain;
        }
        true
    }

    /// Solves the equality-constrained QP `min 1/2 z'Qz + (qs q)'z` s.t.
    /// `x_0 = cs c_0`, `x_{k+1} = [A B] z_k + cs c_{k+1}` (`c` flat, 5 per node),
    /// i.e. the KKT system `[Q E'; E 0] (z, pi) = (-qs q, cs c)`. Writes `z`, `pi`.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub(super) fn solve(
        &mut self,
        dynamics: &[Sens],
        q: &[f64],
        qs: f64,
        c: &[f64],
        cs: f64,
        z: &mut [f64],
        pi: &mut [f64],
    ) {
        let n = self.pm.len() - 1;
        let on = NXU * n;
        for i in 0..NX {
            self.p[0][n][i] = qs * q[on + i];
        }
        for k in (0..n).rev() {
            let d = &dynamics[k];
            let qk: &[f64; NXU] = q[NXU * k..].first_chunk().expect("q has 7N + 5 entries");
            let cn: &[f64; NX] = c[NX * (k + 1)..]
                .first_chunk()
                .expect("c has 5N + 5 entries");
            // t = P_{k+1} (cs c_{k+1}) + p_{k+1}; m = qs q_k + D' t
            let (p1, pm1) = (&self.p[0][k + 1], &self.pm[k + 1]);
            // P symmetric bit for bit (`ldlt`): its rows as columns, whole vectors
            let mut t = *p1;
            for j in 0..NX {
                let c = cs * cn[j];
                for i in 0..NX {
                    t[i] += pm1[j][i] * c;
                }
            }
            let mut m = [0.0; NXU];
            for a in 0..NXU {
                let mut v = qs * qk[a];
                for j in 0..NX {
                    v += d[j][a] * t[j];
                }
                m[a] = v;
            }
            let inv = &self.inv[k];
            let (mu0, mu1) = (m[NX], m[NX + 1]);
            self.kff[0][k] = [
                -(inv[0][0] * mu0 + inv[0][1] * mu1),
                -(inv[1][0] * mu0 + inv[1][1] * mu1),
            ];
            let g = &self.gain[k];
            let mut pk = [0.0; NX];
            for i in 0..NX {
                pk[i] = m[i] + g[0][i] * mu0 + g[1][i] * mu1;
            }
            self.p[0][k] = pk;
        }
        let mut x = [0.0; NX];
        for (i, v) in x.iter_mut().enumerate() {
            *v = cs * c[i];
        }
        for k in 0..=n {
            let o = NXU * k;
            z[o..o + NX].copy_from_slice(&x);
            let (pk, pv) = (&self.pm[k], &self.p[0][k]);
            costate(pk, pv, &x, &mut pi[NX * k..]);
            if k == n {
                break;
            }
            let g = &self.gain[k];
            let kf = &self.kff[0][k];
            let mut zk = [0.0; NXU];
            zk[..NX].copy_from_slice(&x);
            for r in 0..NU {
                let mut v = kf[r];
                for j in 0..NX {
                    v += g[r][j] * x[j];
                }
                zk[NX + r] = v;
            }
            z[o + NX] = zk[NX];
            z[o + NX + 1] = zk[NX + 1];
            let d = &dynamics[k];
            let cn = &c[NX * (k + 1)..NX * (k + 2)];
            for i in 0..NX {
                let mut v = cs * cn[i];
                for a in 0..NXU {
                    v += d[i][a] * zk[a];
                }
                x[i] = v;
            }
        }
    }

    /// [`Factor::solve`] for `R` (1 or 2) right-hand sides in one sweep: each one's
    /// operations are those of its own solve, in the same order (the same results, bit
    /// for bit), interleaved so that the two chains of dependent operations overlap and
    /// the factor is read once. (`solve` keeps its own loop: through this one a single
    /// right-hand side measured 3 % slower.)
    #[inline(always)]
    pub(super) fn solve_n<const R: usize>(
        &mut self,
        dynamics: &[Sens],
        rhs: [Rhs<'_>; R],
        out: [(&mut [f64], &mut [f64]); R],
    ) {
        const { assert!(R >= 1 && R <= RHS_MAX) };
        let n = self.pm.len() - 1;
        let on = NXU * n;
        for (r, b) in rhs.iter().enumerate() {
            for i in 0..NX {
                self.p[r][n][i] = b.qs * b.q[on + i];
            }
        }
        for k in (0..n).rev() {
            let d = &dynamics[k];
            let (inv, g) = (&self.inv[k], &self.gain[k]);
            for (r, b) in rhs.iter().enumerate() {
                let qk: &[f64; NXU] = b.q[NXU * k..].first_chunk().expect("q has 7N + 5");
                let cn: &[f64; NX] = b.c[NX * (k + 1)..]
                    .first_chunk()
                    .expect("c has 5N + 5 entries");
                // t = P_{k+1} (cs c_{k+1}) + p_{k+1}; m = qs q_k + D' t
                let (p1, pm1) = (&self.p[r][k + 1], &self.pm[k + 1]);
                // P symmetric bit for bit (`ldlt`): its rows as columns, whole vectors
                let mut t = *p1;
                for j in 0..NX {
                    let c = b.cs * cn[j];
                    for i in 0..NX {
                        t[i] += pm1[j][i] * c;
                    }
                }
                let mut m = [0.0; NXU];
                for a in 0..NXU {
                    let mut v = b.qs * qk[a];
                    for j in 0..NX {
                        v += d[j][a] * t[j];
                    }
                    m[a] = v;
                }
                let (mu0, mu1) = (m[NX], m[NX + 1]);
                self.kff[r][k] = [
                    -(inv[0][0] * mu0 + inv[0][1] * mu1),
                    -(inv[1][0] * mu0 + inv[1][1] * mu1),
                ];
                let mut pk = [0.0; NX];
                for i in 0..NX {
                    pk[i] = m[i] + g[0][i] * mu0 + g[1][i] * mu1;
                }
                self.p[r][k] = pk;
            }
        }
        let mut x = [[0.0; NX]; R];
        for (xr, b) in x.iter_mut().zip(&rhs) {
            for (i, v) in xr.iter_mut().enumerate() {
                *v = b.cs * b.c[i];
            }
        }
        let mut out = out;
        for k in 0..=n {
            let o = NXU * k;
            let pk = &self.pm[k];
            for (r, (z, pi)) in out.iter_mut().enumerate() {
                let (x, pv) = (&x[r], &self.p[r][k]);
                z[o..o + NX].copy_from_slice(x);
                costate(pk, pv, x, &mut pi[NX * k..]);
            }
            if k == n {
                break;
            }
            let (g, d) = (&self.gain[k], &dynamics[k]);
            for (r, ((z, _), b)) in out.iter_mut().zip(&rhs).enumerate() {
                let (kf, xr) = (&self.kff[r][k], &mut x[r]);
                let mut zk = [0.0; NXU];
                zk[..NX].copy_from_slice(xr);
                for u in 0..NU {
                    let mut v = kf[u];
                    for j in 0..NX {
                        v += g[u][j] * xr[j];
                    }
                    zk[NX + u] = v;
                }
                z[o + NX] = zk[NX];
                z[o + NX + 1] = zk[NX + 1];
                let cn = &b.c[NX * (k + 1)..NX * (k + 2)];
                for i in 0..NX {
                    let mut v = b.cs * cn[i];
                    for a in 0..NXU {
                        v += d[i][a] * zk[a];
                    }
                    xr[i] = v;
                }
            }
        }
    }
}

/// Padded row width of the stage kernel's 5x7 products (two 4-wide vectors).
const W8: usize = 8;

/// One stage of [`Factor::factor_with`]: from the factors `L`, `dg` of `P_{k+1}`, the
/// dynamics `D = [A B]` and `Q_k`, the 2x2 `M_uu^-1` and the gain (returned; None if
/// `M_uu` is not positive definite) and the Schur complement into `s`. `M`'s upper
/// triangle is formed by columns (`mc[b][a] = M[a][b]`, `a <= b`) from 8-wide padded
/// rows, so the products run as whole vectors; every entry is the same sum in the same
/// order as the plain triple loop's.
#[inline(always)]
fn stage(l: &Mat5, dg: &[f64; NX], d: &Sens, q: &Mat7, s: &mut Mat5) -> Option<StageGain> {
    // L'D (5x7), L unit lower triangular: row i = D[i] + sum_{j > i} L[j][i] D[j]
    let mut ltd = [[0.0; W8]; NX];
    let mut sd = [[0.0; W8]; NX];
    ltd_row::<0>(l, dg, d, &mut ltd, &mut sd);
    ltd_row::<1>(l, dg, d, &mut ltd, &mut sd);
    ltd_row::<2>(l, dg, d, &mut ltd, &mut sd);
    ltd_row::<3>(l, dg, d, &mut ltd, &mut sd);
    ltd_row::<4>(l, dg, d, &mut ltd, &mut sd);
    // upper triangle of M = Q + (L'D)' diag(dg) (L'D), column b: a in 0..=b
    let mut mc = [[0.0; W8]; NXU];
    m_column::<0, 4>(&sd, &ltd, q, &mut mc[0]);
    m_column::<1, 4>(&sd, &ltd, q, &mut mc[1]);
    m_column::<2, 4>(&sd, &ltd, q, &mut mc[2]);
    m_column::<3, 4>(&sd, &ltd, q, &mut mc[3]);
    m_column::<4, W8>(&sd, &ltd, q, &mut mc[4]);
    m_column::<5, W8>(&sd, &ltd, q, &mut mc[5]);
    m_column::<6, W8>(&sd, &ltd, q, &mut mc[6]);
    let (u0, u1) = (NX, NX + 1);
    let (a00, a01, a11) = (mc[u0][u0], mc[u1][u0], mc[u1][u1]);
    // 2x2 inverse by its determinant: positive definite only
    let det = a00 * a11 - a01 * a01;
    if !(a00 > 0.0 && det > 0.0 && det.is_finite() && a00.is_finite()) {
        return None;
    }
    let r = 1.0 / det;
    let inv = [[a11 * r, -a01 * r], [-a01 * r, a00 * r]];
    // gain K = -M_uu^-1 M_ux (M_ux[r][j] = M[j][u_r] = mc[u_r][j])
    let mut gain = [[0.0; NX]; NU];
    for j in 0..NX {
        let (x0, x1) = (mc[u0][j], mc[u1][j]);
        gain[0][j] = -(inv[0][0] * x0 + inv[0][1] * x1);
        gain[1][j] = -(inv[1][0] * x0 + inv[1][1] * x1);
    }
    // Schur complement, column j: S[i][j] = M[i][j] + M[i][u0] K0j + M[i][u1] K1j
    for j in 0..NX {
        let mut col = [0.0; W8];
        let len = if j < 4 { 4 } else { W8 };
        for i in 0..len {
            col[i] = mc[j][i] + mc[u0][i] * gain[0][j] + mc[u1][i] * gain[1][j];
        }
        for i in 0..=j {
            s[i][j] = col[i];
            s[j][i] = col[i];
        }
    }
    Some((inv, gain))
}

/// Row `I` of `L'D` (padded) and of `diag(dg) L'D`.
#[inline(always)]
fn ltd_row<const I: usize>(
    l: &Mat5,
    dg: &[f64; NX],
    d: &Sens,
    ltd: &mut [[f64; W8]; NX],
    sd: &mut [[f64; W8]; NX],
) {
    let mut row = [0.0; W8];
    row[..NXU].copy_from_slice(&d[I]);
    for j in I + 1..NX {
        let c = l[j][I];
        for a in 0..NXU {
            row[a] += c * d[j][a];
        }
    }
    for a in 0..W8 {
        sd[I][a] = dg[I] * row[a];
    }
    ltd[I] = row;
}

/// Column `B` of `M`'s upper triangle (entries `0..=B`; `LEN >= B + 1` computed).
#[inline(always)]
fn m_column<const B: usize, const LEN: usize>(
    sd: &[[f64; W8]; NX],
    ltd: &[[f64; W8]; NX],
    q: &Mat7,
    out: &mut [f64; W8],
) {
    let mut v = [0.0; W8];
    for i in 0..NX {
        let c = ltd[i][B];
        for a in 0..LEN {
            v[a] += sd[i][a] * c;
        }
    }
    for a in 0..=B {
        out[a] = q[a][B] + v[a];
    }
}

/// One right-hand side of [`Factor::solve_n`]: `(-qs q, cs c)`.
pub(super) struct Rhs<'a> {
    pub q: &'a [f64],
    pub qs: f64,
    pub c: &'a [f64],
    pub cs: f64,
}

/// `L D L'` factors of a symmetric positive-semidefinite 5x5 matrix (`L` unit lower
/// triangular, `d >= 0`); a pivot that is not clearly positive (cancellation) gives
/// `d_j = 0` and a zero column below it. No square roots: one division per column.
#[inline(always)]
fn ldl_psd(s: &Mat5, l: &mut Mat5, d: &mut [f64; NX]) {
    *l = [[0.0; NX]; NX];
    *d = [0.0; NX];
    // w[i][m] = L[i][m] d[m]
    let mut w = [[0.0; NX]; NX];
    // one column at a time, the column index a constant: every loop unrolls
    ldl_column::<0>(s, l, &mut w, d);
    ldl_column::<1>(s, l, &mut w, d);
    ldl_column::<2>(s, l, &mut w, d);
    ldl_column::<3>(s, l, &mut w, d);
    ldl_column::<4>(s, l, &mut w, d);
}

/// Column `J` of [`ldl_psd`].
#[inline(always)]
fn ldl_column<const J: usize>(s: &Mat5, l: &mut Mat5, w: &mut Mat5, d: &mut [f64; NX]) {
    let mut dj = s[J][J];
    for m in 0..J {
        dj -= w[J][m] * l[J][m];
    }
    l[J][J] = 1.0;
    if !(dj > 1e-13 * s[J][J].abs() && dj.is_finite()) {
        return;
    }
    d[J] = dj;
    w[J][J] = dj;
    let r = 1.0 / dj;
    for i in J + 1..NX {
        let mut v = s[i][J];
        for m in 0..J {
            v -= w[i][m] * l[J][m];
        }
        w[i][J] = v;
        l[i][J] = v * r;
    }
}

/// `p = L diag(d) L'` (symmetric by construction; written in place, no copy).
#[inline(always)]
fn ldlt(l: &Mat5, d: &[f64; NX], p: &mut Mat5) {
    // ldt[m][i] = l[i][m] d[m] (L diag(d) transposed, padded): the products once, and
    // P's columns as whole vectors
    let mut ldt = [[0.0; W8]; NX];
    for m in 0..NX {
        for i in m..NX {
            ldt[m][i] = l[i][m] * d[m];
        }
    }
    ldlt_column::<0>(l, &ldt, p);
    ldlt_column::<1>(l, &ldt, p);
    ldlt_column::<2>(l, &ldt, p);
    ldlt_column::<3>(l, &ldt, p);
    ldlt_column::<4>(l, &ldt, p);
}

/// Column `J` of [`ldlt`]: `P[i][J] = sum_{m <= J} (l[i][m] d[m]) l[J][m]`, `i >= J`,
/// into both triangles.
#[inline(always)]
fn ldlt_column<const J: usize>(l: &Mat5, ldt: &[[f64; W8]; NX], p: &mut Mat5) {
    let mut v = [0.0; W8];
    for m in 0..=J {
        let c = l[J][m];
        for i in 0..W8 {
            v[i] += ldt[m][i] * c;
        }
    }
    for i in J..NX {
        p[i][J] = v[i];
        p[J][i] = v[i];
    }
}

/// The costate `pi_k = -(P_k x_k + p_k)` of stage `k` into the first `NX` entries of `pi`.
#[inline(always)]
fn costate(pk: &[[f64; NX]; NX], pv: &[f64; NX], x: &[f64; NX], pi: &mut [f64]) {
    let pik: &mut [f64; NX] = pi.first_chunk_mut().expect("pi has 5N + 5 entries");
    // P symmetric bit for bit (`ldlt`): its rows as columns, whole vectors
    let mut v = *pv;
    for j in 0..NX {
        for i in 0..NX {
            v[i] += pk[j][i] * x[j];
        }
    }
    for i in 0..NX {
        pik[i] = -v[i];
    }
}
