//! The stage-structured QP of the Riccati solver and its per-stage kernels.

use super::Mat7;
use crate::model::{NX, NXU, Sens};

/// The stage-structured QP (see the module docs). Filled by the caller; all vectors
/// sized by [`StageQp::new`].
#[derive(Debug, Clone)]
pub(crate) struct StageQp {
    pub(super) n: usize,
    /// Hessian blocks `H_k` (full symmetric storage), `N + 1` of them.
    pub hess: Vec<Mat7>,
    /// Linear cost per stage.
    pub grad: Vec<[f64; NXU]>,
    /// `[A_k B_k]` per interval.
    pub dynamics: Vec<Sens>,
    /// `c_k` per interval.
    pub offset: Vec<[f64; NX]>,
    /// The fixed `x_0`.
    pub x_init: [f64; NX],
    /// Box rows: variable index (in `z`), sign (+1 upper, -1 lower) and right-hand side
    /// (`sign z[var] <= rhs`).
    pub bound_var: Vec<usize>,
    /// See `bound_var`.
    pub bound_sign: Vec<f64>,
    /// See `bound_var`.
    pub bound_rhs: Vec<f64>,
    /// Whether the quadratic constraint is present.
    pub quad: bool,
    /// `R_k` per stage (quadratic constraint).
    pub quad_r: Vec<Mat7>,
    /// `d_k` per stage (quadratic constraint).
    pub quad_d: Vec<[f64; NXU]>,
    /// Right-hand side `t2` of the quadratic constraint.
    pub quad_t2: f64,
}

impl StageQp {
    /// Zero data for `n` intervals with the given box rows (variable, sign).
    pub fn new(n: usize, bounds: &[(usize, f64)], quad: bool) -> Self {
        StageQp {
            n,
            hess: vec![[[0.0; NXU]; NXU]; n + 1],
            grad: vec![[0.0; NXU]; n + 1],
            dynamics: vec![[[0.0; NXU]; NX]; n],
            offset: vec![[0.0; NX]; n],
            x_init: [0.0; NX],
            bound_var: bounds.iter().map(|b| b.0).collect(),
            bound_sign: bounds.iter().map(|b| b.1).collect(),
            bound_rhs: vec![0.0; bounds.len()],
            quad,
            quad_r: vec![[[0.0; NXU]; NXU]; if quad { n + 1 } else { 0 }],
            quad_d: vec![[0.0; NXU]; if quad { n + 1 } else { 0 }],
            quad_t2: 0.0,
        }
    }
    /// Intervals N.
    #[cfg(test)]
    pub fn intervals(&self) -> usize {
        self.n
    }
    /// Number of variables `7N + 5`.
    pub fn nz(&self) -> usize {
        NXU * self.n + NX
    }
    pub(super) fn width(&self, k: usize) -> usize {
        if k < self.n { NXU } else { NX }
    }
    /// `H z` (the QP's Hessian times `z`, no barrier terms).
    #[cfg(test)]
    pub fn hess_times(&self, z: &[f64], out: &mut [f64]) {
        for k in 0..=self.n {
            let w = self.width(k);
            let o = NXU * k;
            for a in 0..w {
                out[o + a] = (0..w).map(|b| self.hess[k][a][b] * z[o + b]).sum();
            }
        }
    }
    /// The objective `1/2 z'Hz + g'z` (the solver sums it inside `residuals`).
    #[cfg(test)]
    pub fn objective(&self, z: &[f64]) -> f64 {
        let mut f = 0.0;
        for k in 0..=self.n {
            let w = self.width(k);
            let o = NXU * k;
            for a in 0..w {
                let hz: f64 = (0..w).map(|b| self.hess[k][a][b] * z[o + b]).sum();
                f += z[o + a] * (0.5 * hz + self.grad[k][a]);
            }
        }
        f
    }
    /// `sum_k ||d_k + R_k z_k||^2 - t2` (0 without the constraint).
    #[inline(always)]
    pub fn quad_value(&self, z: &[f64]) -> f64 {
        if !self.quad {
            return 0.0;
        }
        let mut g = -self.quad_t2;
        for k in 0..=self.n {
            let w = self.width(k);
            let o = NXU * k;
            for a in 0..w {
                let y = self.quad_d[k][a]
                    + (0..w).map(|b| self.quad_r[k][a][b] * z[o + b]).sum::<f64>();
                g += y * y;
            }
        }
        g
    }
}

/// One stage of the QP's gradient at `z` (its first `W` entries, the stage's variables):
/// writes `rd[a] = (H z)[a] + g[a]` and returns the stage's objective
/// `z'(H z / 2 + g)`; `ht` is `H` transposed ([`Transposed`]). Fixed width, so the loops
/// unroll.
#[inline(always)]
pub(super) fn stage_gradient<const W: usize>(
    ht: &Tr7,
    g: &[f64; NXU],
    z: &[f64; W],
    rd: &mut [f64; W],
) -> f64 {
    let hz = times(&[0.0; W8], ht, z);
    let mut f = 0.0;
    for a in 0..W {
        rd[a] = hz[a] + g[a];
        f += z[a] * (0.5 * hz[a] + g[a]);
    }
    f
}

/// Padded row width of the transposed blocks (two 4-wide vectors).
pub(super) const W8: usize = 8;

/// A block transposed, rows padded to [`W8`] with zeros: `t[b][a] = m[a][b]`.
pub(super) type Tr7 = [[f64; W8]; NXU];

/// The data's blocks transposed, once per solve: the products `m z` of the residuals
/// then run over whole rows of `m'` (vectors over the result's entries) instead of one
/// dependent sum per entry, each entry the same sum in the same order.
#[derive(Debug, Clone)]
pub(super) struct Transposed {
    /// `H_k'`.
    pub hess: Vec<Tr7>,
    /// `[A_k B_k]'`.
    pub dynamics: Vec<Tr7>,
    /// `R_k'` (the quadratic constraint; empty without it).
    pub quad_r: Vec<Tr7>,
    /// Whether every `H_k` is symmetric bit for bit (then so is every modified Hessian
    /// `Q_k`: `R_k'R_k` and the barrier diagonal are).
    pub hess_symmetric: bool,
}

impl Transposed {
    /// `data`'s blocks transposed (a workspace of its shape; [`Transposed::fill`] again
    /// when the data change).
    pub fn of(data: &StageQp) -> Self {
        let z = [[0.0; W8]; NXU];
        let mut t = Transposed {
            hess: vec![z; data.n + 1],
            dynamics: vec![z; data.n],
            quad_r: vec![z; data.quad_r.len()],
            hess_symmetric: false,
        };
        t.fill(data);
        t
    }

    /// Transposes `data`'s blocks (the workspace's shape fits `data`).
    #[inline(always)]
    pub fn fill(&mut self, data: &StageQp) {
        for (t, m) in self.hess.iter_mut().zip(&data.hess) {
            transpose(m, t);
        }
        self.hess_symmetric = data.hess.iter().zip(&self.hess).all(|(h, t)| {
            (0..NXU).all(|a| (0..NXU).all(|b| h[a][b].to_bits() == t[a][b].to_bits()))
        });
        for (t, m) in self.dynamics.iter_mut().zip(&data.dynamics) {
            transpose(m, t);
        }
        if data.quad {
            for (t, m) in self.quad_r.iter_mut().zip(&data.quad_r) {
                transpose(m, t);
            }
        }
    }
}

/// `t = m'` (rows padded with zeros).
#[inline(always)]
fn transpose<const R: usize>(m: &[[f64; NXU]; R], t: &mut Tr7) {
    *t = [[0.0; W8]; NXU];
    for a in 0..R {
        for b in 0..NXU {
            t[b][a] = m[a][b];
        }
    }
}

/// `init + m z` from `t = m'` ([`Tr7`]): entry `a` is `init[a] + m[a][0] z[0] + ... +
/// m[a][W-1] z[W-1]`, summed in that order (as the plain loop over `b`).
#[inline(always)]
pub(super) fn times<const W: usize>(init: &[f64; W8], t: &Tr7, z: &[f64; W]) -> [f64; W8] {
    let mut v = *init;
    for b in 0..W {
        let zb = z[b];
        for a in 0..W8 {
            v[a] += t[b][a] * zb;
        }
    }
    v
}

/// The quadratic constraint's terms of stage `k` (width `W`): `y = d_k + R_k z_k` into
/// `y`, `grad g = 2 R_k' y` into `ag`, `lg grad g` added to `rd`; returns `||y||^2`
/// (`rt = R_k'`, [`Transposed`]).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn quad_stage<const W: usize>(
    data: &StageQp,
    rt: &Tr7,
    k: usize,
    z: &[f64],
    lg: f64,
    y: &mut [f64; NXU],
    ag: &mut [f64],
    rd: &mut [f64],
) -> f64 {
    let r = &data.quad_r[k];
    let zk: &[f64; W] = z[NXU * k..].first_chunk().expect("7N + 5");
    let (ag, rd): (&mut [f64; W], &mut [f64; W]) = (
        ag.first_chunk_mut().expect("7N + 5"),
        rd.first_chunk_mut().expect("7N + 5"),
    );
    let mut d = [0.0; W8];
    d[..NXU].copy_from_slice(&data.quad_d[k]);
    let yv = times(&d, rt, zk);
    let mut g = 0.0;
    for a in 0..W {
        let v = yv[a];
        y[a] = v;
        g += v * v;
    }
    let mut rty = [0.0; W];
    for a in 0..W {
        for b in 0..W {
            rty[b] += r[a][b] * y[a];
        }
    }
    for b in 0..W {
        let v = 2.0 * rty[b];
        ag[b] = v;
        rd[b] += lg * v;
    }
    g
}

/// One interval's data of `RiccatiQp::kkt_residual` (fixed sizes: no bounds checks).
pub(super) struct KktStage<'a> {
    pub q: &'a Mat7,
    pub d: &'a Sens,
    /// `d` transposed ([`Transposed`]).
    pub dt: &'a Tr7,
    pub zk: &'a [f64; NXU + NX],
    pub pik: &'a [f64; NX],
    pub pin: &'a [f64; NX],
    pub qlin: &'a [f64; NXU],
    pub ag: &'a [f64; NXU],
    pub re: &'a [f64; NX],
}

impl KktStage<'_> {
    /// `rq = -qlin - (Q z + E'pi + adz ag)` of the stage's variables, `rc = -re -
    /// (x_{k+1} - D z_k)` of the next node; the quadratic constraint's term only if
    /// `QUAD`. `SYM`: `Q` is symmetric bit for bit, so `Q z` runs over its rows as
    /// columns (whole-row vectors, the same sums in the same order).
    #[inline(always)]
    pub(super) fn residual<const QUAD: bool, const SYM: bool>(
        &self,
        adz: f64,
        rq: &mut [f64; NXU],
        rc: &mut [f64; NX],
    ) {
        let (q, d, zk) = (self.q, self.d, self.zk);
        let mut dtp = [0.0; NXU];
        for i in 0..NX {
            for a in 0..NXU {
                dtp[a] += d[i][a] * self.pin[i];
            }
        }
        let mut qz = [0.0; NXU];
        if SYM {
            for b in 0..NXU {
                let zb = zk[b];
                for a in 0..NXU {
                    qz[a] += q[b][a] * zb;
                }
            }
        } else {
            for a in 0..NXU {
                for b in 0..NXU {
                    qz[a] += q[a][b] * zk[b];
                }
            }
        }
        for a in 0..NXU {
            let mut v = qz[a];
            if a < NX {
                v += self.pik[a];
            }
            v -= dtp[a];
            if QUAD {
                v += adz * self.ag[a];
            }
            rq[a] = -self.qlin[a] - v;
        }
        let dz = times(
            &[0.0; W8],
            self.dt,
            zk.first_chunk::<NXU>().expect("7 of 12"),
        );
        for i in 0..NX {
            rc[i] = -self.re[i] - (zk[NXU + i] - dz[i]);
        }
    }
}

/// `dst = src + alpha d`.
#[inline(always)]
pub(super) fn step_into(dst: &mut [f64], src: &[f64], d: &[f64], alpha: f64) {
    for ((o, &x), &v) in dst.iter_mut().zip(src).zip(d) {
        *o = x + alpha * v;
    }
}
