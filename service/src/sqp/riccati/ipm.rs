//! The interior-point iteration: workspace, start, residuals, Mehrotra predictor-
//! corrector with iterative refinement ([`refine`]: the Newton system's residual and the
//! refinement step; [`end`]: the stall test and the classification of the end).

mod end;
mod refine;

use super::factor::{Factor, Rhs};
use super::stage::{StageQp, Transposed, W8, quad_stage, stage_gradient, step_into, times};
use super::{
    IpmSettings, LANES, Mat7, REFINE_FRAC, REFINE_TOL, SHIFTED_MU0, SHIFTED_SLACK_MIN, Start, TAU,
    WARM_RESTART_FACTOR, dot, lanes_sum, max_abs,
};
use crate::model::{NX, NXU};
use crate::sqp::subproblem::SubproblemStatus;
pub(super) use end::StallWatch;

/// The multipliers (and primal point) a warm start needs; see
/// [`RiccatiQp::warm_state`].
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct WarmState {
    z: Vec<f64>,
    pi: Vec<f64>,
    lam: Vec<f64>,
    lg: f64,
    has_solution: bool,
}

/// Per-iteration residual norms (for the termination test and diagnostics).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct Residuals {
    /// `||r_d||_inf / max(1, ||g||_inf)`.
    pub dual: f64,
    /// Primal residual (equalities and inequalities) relative to `max(1, ||b||_inf)`.
    pub primal: f64,
    /// Complementarity gap `s'lam / max(1, |f|)`.
    pub gap: f64,
}

/// The caller-owned interior-point workspace of one problem shape (see the module docs).
#[derive(Debug, Clone)]
pub(crate) struct RiccatiQp {
    n: usize,
    pub(super) fac: Factor,
    /// Primal solution `z` (the SQP's `dw`).
    pub z: Vec<f64>,
    /// Equality multipliers `pi_0..pi_N` (5 each; the initial-state row first).
    pub pi: Vec<f64>,
    /// Box slacks.
    pub s: Vec<f64>,
    /// Box multipliers.
    pub lam: Vec<f64>,
    /// Quadratic-constraint slack and multiplier.
    pub sg: f64,
    /// See `sg`.
    pub lg: f64,
    pub(super) rd: Vec<f64>,
    re: Vec<f64>,
    rp: Vec<f64>,
    rpg: f64,
    rc: Vec<f64>,
    rcg: f64,
    qlin: Vec<f64>,
    dz: Vec<f64>,
    dpi: Vec<f64>,
    ds: Vec<f64>,
    dl: Vec<f64>,
    dsg: f64,
    dlg: f64,
    ds_aff: Vec<f64>,
    dl_aff: Vec<f64>,
    dsg_aff: f64,
    dlg_aff: f64,
    /// `grad g(z)` and `y2 = K0^-1 (grad g, 0)`.
    ag: Vec<f64>,
    pub(super) y2z: Vec<f64>,
    y2pi: Vec<f64>,
    rho: f64,
    ay2: f64,
    /// Per iteration: `1 / s_i`, `1 / lam_i` and the barrier diagonal
    /// `sum_i lam_i / s_i e_{var_i}` (length `7N + 5`).
    inv_s: Vec<f64>,
    inv_lam: Vec<f64>,
    bdiag: Vec<f64>,
    /// Per solve: `max(1, ||g||_inf)` and `max(1, ||b||_inf)` of the data.
    gscale: f64,
    bscale: f64,
    /// Refinement scratch.
    res_q: Vec<f64>,
    res_c: Vec<f64>,
    ez: Vec<f64>,
    epi: Vec<f64>,
    pub(super) rhs_scale: f64,
    /// `max |res_q|`, `max |res_c|` of the last `kkt_residual`.
    kkt_max: [f64; 2],
    /// [`REFINE_FRAC`] (0 in tests: refine as before it existed).
    pub(super) refine_frac: f64,
    /// `max(1, |f(z)|)` at the last residual evaluation.
    pub(super) f_scale: f64,
    /// Whether this iteration's corrector is refined.
    pub(super) need_refine: bool,
    /// The best iterate of the current solve (largest relative residual).
    best_merit: f64,
    best_res: Residuals,
    best_z: Vec<f64>,
    best_pi: Vec<f64>,
    best_s: Vec<f64>,
    best_lam: Vec<f64>,
    best_g: [f64; 2],
    /// The stall test of the current solve.
    stall: StallWatch,
    /// Whether the best iterate is the current one (saved by reference: the next step
    /// writes the new iterate into the `best_*` buffers and swaps them in, no copy).
    best_is_current: bool,
    /// `R_k' R_k` per stage.
    rtr: Vec<Mat7>,
    /// The data's blocks transposed (per solve).
    tr: Transposed,
    quad_y: Vec<[f64; NXU]>,
    /// Settings.
    pub settings: IpmSettings,
    /// Iterations of the last solve.
    pub iterations: u32,
    /// Iterative-refinement steps taken (all solves; diagnostics).
    pub refinements: u64,
    /// Warm restarts taken (all solves; diagnostics, see `IpmSettings::restart_below`).
    pub restarts: u64,
    /// [`Start::Shifted`] solves that did not converge within
    /// `IpmSettings::shifted_max_iter` and were solved again from `Cold` (all solves;
    /// diagnostics).
    pub shifted_fallbacks: u64,
    /// Solves ended by the stall test (all solves; diagnostics).
    pub stalls: u64,
    /// Residuals at the end of the last solve.
    pub residuals: Residuals,
    /// Whether the workspace holds a solution (a warm start is possible).
    pub has_solution: bool,
    /// Whether the workspace held a solution when the current solve started (its
    /// multipliers are then the floors of a warm [`Start::Shifted`]).
    pub(super) had_solution: bool,
}

impl RiccatiQp {
    /// A workspace for `data`'s shape.
    pub fn new(data: &StageQp, settings: IpmSettings) -> Self {
        let n = data.n;
        let nz = data.nz();
        let nb = data.bound_var.len();
        let npi = NX * (n + 1);
        RiccatiQp {
            n,
            fac: Factor::new(n),
            z: vec![0.0; nz],
            pi: vec![0.0; npi],
            s: vec![1.0; nb],
            lam: vec![1.0; nb],
            sg: 1.0,
            lg: 1.0,
            rd: vec![0.0; nz],
            re: vec![0.0; npi],
            rp: vec![0.0; nb],
            rpg: 0.0,
            rc: vec![0.0; nb],
            rcg: 0.0,
            qlin: vec![0.0; nz],
            dz: vec![0.0; nz],
            dpi: vec![0.0; npi],
            ds: vec![0.0; nb],
            dl: vec![0.0; nb],
            dsg: 0.0,
            dlg: 0.0,
            ds_aff: vec![0.0; nb],
            dl_aff: vec![0.0; nb],
            dsg_aff: 0.0,
            dlg_aff: 0.0,
            ag: vec![0.0; nz],
            y2z: vec![0.0; nz],
            y2pi: vec![0.0; npi],
            rho: 0.0,
            ay2: 0.0,
            inv_s: vec![1.0; nb],
            inv_lam: vec![1.0; nb],
            bdiag: vec![0.0; nz],
            gscale: 1.0,
            bscale: 1.0,
            res_q: vec![0.0; nz],
            res_c: vec![0.0; npi],
            ez: vec![0.0; nz],
            epi: vec![0.0; npi],
            rhs_scale: 1.0,
            kkt_max: [0.0; 2],
            refine_frac: REFINE_FRAC,
            f_scale: 1.0,
            need_refine: true,
            best_merit: f64::INFINITY,
            best_res: Residuals::default(),
            best_z: vec![0.0; nz],
            best_pi: vec![0.0; npi],
            best_s: vec![0.0; nb],
            best_lam: vec![0.0; nb],
            best_g: [0.0; 2],
            best_is_current: false,
            stall: StallWatch::new(settings.stall_test),
            rtr: vec![[[0.0; NXU]; NXU]; n + 1],
            tr: Transposed::of(data),
            quad_y: vec![[0.0; NXU]; n + 1],
            settings,
            iterations: 0,
            refinements: 0,
            restarts: 0,
            shifted_fallbacks: 0,
            stalls: 0,
            residuals: Residuals::default(),
            has_solution: false,
            had_solution: false,
        }
    }

    /// The part of the workspace a later warm start uses (for snapshots).
    pub fn warm_state(&self) -> WarmState {
        WarmState {
            z: self.z.clone(),
            pi: self.pi.clone(),
            lam: self.lam.clone(),
            lg: self.lg,
            has_solution: self.has_solution,
        }
    }

    /// Returns to a [`RiccatiQp::warm_state`] of the same shape (others are ignored).
    pub fn set_warm_state(&mut self, w: &WarmState) {
        if w.z.len() != self.z.len() || w.lam.len() != self.lam.len() {
            return;
        }
        self.z.copy_from_slice(&w.z);
        self.pi.copy_from_slice(&w.pi);
        self.lam.copy_from_slice(&w.lam);
        self.lg = w.lg;
        self.has_solution = w.has_solution;
    }

    /// Whether the workspace fits `data`'s shape.
    pub fn fits(&self, data: &StageQp) -> bool {
        data.n == self.n && data.bound_var.len() == self.s.len()
    }

    #[inline(always)]
    fn width(&self, k: usize) -> usize {
        if k < self.n { NXU } else { NX }
    }

    /// Solves `data` from `start`; the solution lands in `z`, `pi`, `lam`, `lg`. A
    /// [`Start::Shifted`] solve that has not converged to the full tolerance within
    /// `IpmSettings::shifted_max_iter` iterations is solved again from `Cold`
    /// (`iterations` counts both).
    pub fn solve(&mut self, data: &StageQp, start: Start) -> SubproblemStatus {
        let max_iter = self.settings.max_iter;
        if start != Start::Shifted {
            return self.solve_from(data, start, max_iter);
        }
        let st = self.solve_from(data, start, max_iter.min(self.settings.shifted_max_iter));
        let tol = self.settings.tol;
        let r = self.residuals;
        if st == SubproblemStatus::Solved && r.dual <= tol && r.primal <= tol && r.gap <= tol {
            return st;
        }
        self.shifted_fallbacks += 1;
        let first = self.iterations;
        let st = self.solve_from(data, Start::Cold, max_iter);
        self.iterations += first;
        st
    }

    /// [`RiccatiQp::solve`] without the fallback, stopping after `max_iter` iterations.
    /// Compiled twice: for the baseline target and with AVX2 (chosen at run time). No
    /// FMA: the AVX2 code rounds exactly as the baseline code (same operations in the
    /// same order, wider registers), so the results do not depend on the CPU.
    fn solve_from(&mut self, data: &StageQp, start: Start, max_iter: u32) -> SubproblemStatus {
        #[cfg(target_arch = "x86_64")]
        if avx2_available() {
            // SAFETY: the CPU supports AVX2 (checked above)
            return unsafe { self.solve_from_avx2(data, start, max_iter) };
        }
        self.solve_from_impl(data, start, max_iter)
    }

    /// [`RiccatiQp::solve_from`] with AVX2 code generation.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    pub(super) fn solve_from_avx2(
        &mut self,
        data: &StageQp,
        start: Start,
        max_iter: u32,
    ) -> SubproblemStatus {
        self.solve_from_impl(data, start, max_iter)
    }

    /// The body of [`RiccatiQp::solve_from`] (inlined into both versions, with the
    /// kernels it calls).
    #[inline(always)]
    pub(super) fn solve_from_impl(
        &mut self,
        data: &StageQp,
        start: Start,
        max_iter: u32,
    ) -> SubproblemStatus {
        if !self.fits(data) {
            return SubproblemStatus::Failed;
        }
        // a warm start needs a previous solution
        let start = match start {
            Start::Dual | Start::Primal if !self.has_solution => Start::Cold,
            s => s,
        };
        self.had_solution = self.has_solution;
        self.has_solution = false;
        self.precompute(data);
        self.initialize(data, start);
        self.best_merit = f64::INFINITY;
        self.best_is_current = false;
        self.stall = StallWatch::new(self.settings.stall_test);
        let tol = self.settings.tol;
        let mut it = 0u32;
        let mut stalled = false;
        loop {
            let res = self.residuals(data);
            self.residuals = res;
            tracing::trace!(
                "riccati ipm it {it} {res:?} lg {:.3e} sg {:.3e}",
                self.lg,
                self.sg
            );
            if !(res.dual.is_finite() && res.primal.is_finite() && res.gap.is_finite()) {
                self.iterations = it;
                return self.finish_best();
            }
            if res.dual <= tol && res.primal <= tol && res.gap <= tol {
                break;
            }
            let merit = res.dual.max(res.primal).max(res.gap);
            if merit < self.best_merit {
                self.save_best(merit, res);
            }
            if it >= max_iter || stalled {
                self.iterations = it;
                return self.finish_best();
            }
            if self.stall.stalled(it, res, tol) {
                tracing::debug!("riccati ipm: no progress at iteration {it} ({res:?})");
                self.stalls += 1;
                self.iterations = it;
                return self.finish_best();
            }
            it += 1;
            match self.iterate(data) {
                Some(alpha)
                    if it == 1
                        && matches!(start, Start::Dual | Start::Primal)
                        && alpha < self.settings.restart_below =>
                {
                    // a warm start too close to the boundary: start again from the warm
                    // multipliers (barely moved by the short step) with a larger push
                    let p = self.settings.warm_push;
                    self.settings.warm_push = (p * WARM_RESTART_FACTOR).min(1.0);
                    self.initialize(data, start);
                    self.settings.warm_push = p;
                    self.restarts += 1;
                }
                Some(alpha) => stalled = alpha < 1e-10,
                None => {
                    tracing::debug!("riccati ipm: factorisation failed at iteration {it}");
                    self.iterations = it;
                    return self.finish_best();
                }
            }
        }
        self.iterations = it;
        self.has_solution = true;
        SubproblemStatus::Solved
    }

    #[inline(always)]
    pub(super) fn precompute(&mut self, data: &StageQp) {
        // the termination test's scales are fixed by the data
        let mut gmax: f64 = 1.0;
        for k in 0..=self.n {
            for a in 0..self.width(k) {
                gmax = gmax.max(data.grad[k][a].abs());
            }
        }
        let mut bmax: f64 = data.bound_rhs.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        if data.quad {
            bmax = bmax.max(data.quad_t2.abs());
        }
        bmax = data.x_init.iter().fold(bmax, |m, v| m.max(v.abs()));
        for c in &data.offset {
            bmax = c.iter().fold(bmax, |m, v| m.max(v.abs()));
        }
        self.gscale = gmax;
        self.bscale = bmax;
        self.tr.fill(data);
        if !data.quad {
            return;
        }
        let n = self.n;
        for (k, (rtr, r)) in self.rtr.iter_mut().zip(&data.quad_r).enumerate() {
            if k < n {
                gram_rows::<NXU>(r, rtr);
            } else {
                gram_rows::<NX>(r, rtr);
            }
        }
    }

    /// Slack of box row `i` at `z`.
    #[inline(always)]
    fn slack(data: &StageQp, z: &[f64], i: usize) -> f64 {
        data.bound_rhs[i] - data.bound_sign[i] * z[data.bound_var[i]]
    }

    #[inline(always)]
    pub(super) fn initialize(&mut self, data: &StageQp, start: Start) {
        match start {
            Start::Cold | Start::Shifted => {
                let (s_min, mu0) = if start == Start::Cold {
                    (1.0, 1.0)
                } else {
                    (SHIFTED_SLACK_MIN, SHIFTED_MU0)
                };
                // a shifted start keeps the previous solve's (shifted) multipliers where
                // they are larger: the rows active there start near their multipliers
                let warm =
                    start == Start::Shifted && self.had_solution && self.settings.shifted_warm;
                self.z.iter_mut().for_each(|v| *v = 0.0);
                self.pi.iter_mut().for_each(|v| *v = 0.0);
                for i in 0..self.s.len() {
                    let s = Self::slack(data, &self.z, i).max(s_min);
                    self.s[i] = s;
                    let prev = self.lam[i];
                    self.lam[i] = if warm && prev.is_finite() {
                        (mu0 / s).max(prev)
                    } else {
                        mu0 / s
                    };
                }
                if data.quad {
                    let g0 = -data.quad_value(&self.z);
                    let prev = self.lg;
                    if warm && prev.is_finite() && prev > 0.0 {
                        // the budget multiplier (4.9e4 on paper case 3) from 1 took 20
                        // steps; s_g lam_g = mu0 unless the budget has room
                        let lg = prev.max(mu0 / g0.max(1.0));
                        self.lg = lg;
                        self.sg = g0.max(mu0 / lg);
                    } else {
                        let sg = g0.max(1.0);
                        self.sg = sg;
                        self.lg = 1.0 / sg;
                    }
                }
            }
            Start::Dual | Start::Primal => {
                if start == Start::Dual {
                    self.z.iter_mut().for_each(|v| *v = 0.0);
                }
                let push = self.settings.warm_push;
                for i in 0..self.s.len() {
                    self.s[i] = Self::slack(data, &self.z, i).max(push);
                    self.lam[i] = self.lam[i].max(push);
                }
                if data.quad {
                    self.sg = (-data.quad_value(&self.z)).max(push);
                    self.lg = self.lg.max(push);
                }
            }
        }
    }

    /// Residuals at the current point; fills `rd`, `re`, `rp`, `rpg`, `ag`, `quad_y`.
    #[inline(always)]
    pub(super) fn residuals(&mut self, data: &StageQp) -> Residuals {
        let n = self.n;
        let (z, pi) = (&self.z[..], &self.pi[..]);
        // the objective, summed in the same order as `StageQp::objective`
        let mut f = 0.0;
        for i in 0..NX {
            self.re[i] = z[i] - data.x_init[i];
        }
        for k in 0..=n {
            let o = NXU * k;
            let pik: &[f64; NX] = pi[NX * k..].first_chunk().expect("5N + 5 costates");
            if k == n {
                let rd: &mut [f64; NX] = self.rd[o..].first_chunk_mut().expect("7N + 5");
                let zk: &[f64; NX] = z[o..].first_chunk().expect("7N + 5");
                f += stage_gradient(&self.tr.hess[k], &data.grad[k], zk, rd);
                for a in 0..NX {
                    rd[a] += pik[a];
                }
                break;
            }
            let rd: &mut [f64; NXU] = self.rd[o..].first_chunk_mut().expect("7N + 5");
            let zk: &[f64; NXU + NX] = z[o..].first_chunk().expect("7N + 5");
            let zs: &[f64; NXU] = zk.first_chunk().expect("7 of 12");
            f += stage_gradient(&self.tr.hess[k], &data.grad[k], zs, rd);
            let pin: &[f64; NX] = pi[NX * (k + 1)..].first_chunk().expect("5N + 5");
            let d = &data.dynamics[k];
            // rd_k += E_k' pi: + pi_k on the states, - D_k' pi_{k+1}
            let mut dtp = [0.0; NXU];
            for i in 0..NX {
                for a in 0..NXU {
                    dtp[a] += d[i][a] * pin[i];
                }
            }
            for a in 0..NX {
                rd[a] += pik[a];
            }
            for a in 0..NXU {
                rd[a] -= dtp[a];
            }
            // continuity: x_{k+1} - D_k z_k - c_k
            let re: &mut [f64; NX] = self.re[NX * (k + 1)..].first_chunk_mut().expect("5N + 5");
            let dz = times(&[0.0; W8], &self.tr.dynamics[k], zs);
            for i in 0..NX {
                re[i] = zk[NXU + i] - dz[i] - data.offset[k][i];
            }
        }
        let rd = &mut self.rd[..];
        for ((((rp, &v), &sg), &rhs), (&s, &l)) in self
            .rp
            .iter_mut()
            .zip(&data.bound_var)
            .zip(&data.bound_sign)
            .zip(&data.bound_rhs)
            .zip(self.s.iter().zip(&self.lam))
        {
            rd[v] += sg * l;
            *rp = sg * z[v] - rhs + s;
        }
        let mut pmax = max_abs(&self.rp);
        let mut gap = dot(&self.s, &self.lam);
        if data.quad {
            let mut g = -data.quad_t2;
            for k in 0..=n {
                let o = NXU * k;
                g += if k < n {
                    quad_stage::<NXU>(
                        data,
                        &self.tr.quad_r[k],
                        k,
                        z,
                        self.lg,
                        &mut self.quad_y[k],
                        &mut self.ag[o..],
                        &mut self.rd[o..],
                    )
                } else {
                    quad_stage::<NX>(
                        data,
                        &self.tr.quad_r[k],
                        k,
                        z,
                        self.lg,
                        &mut self.quad_y[k],
                        &mut self.ag[o..],
                        &mut self.rd[o..],
                    )
                };
            }
            self.rpg = g + self.sg;
            pmax = pmax.max(self.rpg.abs());
            gap += self.sg * self.lg;
        }
        pmax = pmax.max(max_abs(&self.re));
        let dmax = max_abs(&self.rd);
        self.f_scale = f.abs().max(1.0);
        Residuals {
            dual: dmax / self.gscale,
            primal: pmax / self.bscale,
            gap: gap / f.abs().max(1.0),
        }
    }

    /// The reciprocals `1 / s`, `1 / lam` and the barrier diagonal `lam / s` of this
    /// iteration; returns the largest `lam_i / s_i`.
    #[inline(always)]
    fn barrier_terms(&mut self, data: &StageQp) -> f64 {
        // reciprocals of the slacks and multipliers, the barrier diagonal lam / s
        self.bdiag.fill(0.0);
        for (is, &s) in self.inv_s.iter_mut().zip(&self.s) {
            *is = 1.0 / s;
        }
        for (il, &l) in self.inv_lam.iter_mut().zip(&self.lam) {
            *il = 1.0 / l;
        }
        let bdiag = &mut self.bdiag[..];
        let mut bmax = [0.0f64; LANES];
        for (i, ((&v, &is), &l)) in data
            .bound_var
            .iter()
            .zip(&self.inv_s)
            .zip(&self.lam)
            .enumerate()
        {
            let b = l * is;
            let m = &mut bmax[i % LANES];
            if b > *m {
                *m = b;
            }
            bdiag[v] += b;
        }
        bmax.iter().fold(0.0f64, |a, &b| a.max(b))
    }

    /// One Mehrotra predictor-corrector iteration; the step length, or None if the
    /// factorisation failed.
    #[inline(always)]
    pub(super) fn iterate(&mut self, data: &StageQp) -> Option<f64> {
        let bmax = self.barrier_terms(data);
        // refinement only pays once barrier terms are large enough for the Schur
        // complements' cancellation to matter (error ~ eps max(lam/s))
        self.need_refine = bmax > 1e6 || (data.quad && self.lg / self.sg > 1e6);
        // the modified Hessians Q_k = H_k + 2 lam_g R_k'R_k + diag(barrier), each
        // written as the factorisation reaches it
        let (lg2, n) = (2.0 * self.lg, self.n);
        let (rtr, bdiag) = (&self.rtr, &self.bdiag);
        let ok = self.fac.factor_with(&data.dynamics, |k, q| {
            let h = &data.hess[k];
            if data.quad {
                let rtr = &rtr[k];
                for a in 0..NXU {
                    for b in 0..NXU {
                        q[a][b] = h[a][b] + lg2 * rtr[a][b];
                    }
                }
            } else {
                *q = *h;
            }
            let w = if k < n { NXU } else { NX };
            let bd = &bdiag[NXU * k..NXU * k + w];
            for a in 0..w {
                q[a][a] += bd[a];
            }
        });
        if !ok {
            return None;
        }
        let m = (self.s.len() + usize::from(data.quad)) as f64;
        let mu = (dot(&self.s, &self.lam) + if data.quad { self.sg * self.lg } else { 0.0 })
            / m.max(1.0);
        // predictor
        for ((rc, &s), &l) in self.rc.iter_mut().zip(&self.s).zip(&self.lam) {
            *rc = s * l;
        }
        self.rcg = self.sg * self.lg;
        if data.quad {
            // y2 = K0^-1 (grad g, 0) in the predictor's sweep
            self.rho = self.lg / self.sg;
            self.newton_rhs(data);
            self.fac.solve_n(
                &data.dynamics,
                [
                    Rhs {
                        q: &self.qlin,
                        qs: 1.0,
                        c: &self.re,
                        cs: -1.0,
                    },
                    Rhs {
                        q: &self.ag,
                        qs: -1.0,
                        c: &self.re,
                        cs: 0.0,
                    },
                ],
                [
                    (&mut self.dz, &mut self.dpi),
                    (&mut self.y2z, &mut self.y2pi),
                ],
            );
            self.ay2 = dot(&self.ag, &self.y2z);
            self.sherman_morrison();
            self.finish_direction(data, false);
        } else {
            self.direction(data, false);
        }
        let a_aff = self.max_step(data.quad);
        let nb = self.s.len();
        let (s, ds, l, dl) = (
            &self.s[..nb],
            &self.ds[..nb],
            &self.lam[..nb],
            &self.dl[..nb],
        );
        let mut mu_aff = lanes_sum(nb, |i| (s[i] + a_aff * ds[i]) * (l[i] + a_aff * dl[i]));
        if data.quad {
            mu_aff += (self.sg + a_aff * self.dsg) * (self.lg + a_aff * self.dlg);
        }
        mu_aff /= m.max(1.0);
        let sigma = if mu > 0.0 {
            (mu_aff / mu).clamp(0.0, 1.0).powi(3)
        } else {
            0.0
        };
        // centring target, floored at a tenth of what the gap test needs: slacks far
        // below the tolerance only amplify the rounding of `r_p / s`
        let target = (sigma * mu).max(0.1 * self.settings.tol * self.f_scale / m.max(1.0));
        std::mem::swap(&mut self.ds, &mut self.ds_aff);
        std::mem::swap(&mut self.dl, &mut self.dl_aff);
        self.dsg_aff = self.dsg;
        self.dlg_aff = self.dlg;
        // corrector
        for (((rc, &s), &l), (&ds, &dl)) in self
            .rc
            .iter_mut()
            .zip(&self.s)
            .zip(&self.lam)
            .zip(self.ds_aff.iter().zip(&self.dl_aff))
        {
            *rc = s * l + ds * dl - target;
        }
        self.rcg = self.sg * self.lg + self.dsg_aff * self.dlg_aff - target;
        self.direction(data, self.need_refine);
        let alpha = (TAU * self.max_step(data.quad)).min(1.0);
        if tracing::enabled!(tracing::Level::TRACE) {
            self.trace_step(data, a_aff, sigma, alpha);
        }
        if self.best_is_current {
            // keep the saved iterate: the new one goes into the best buffers, swapped in
            step_into(&mut self.best_z, &self.z, &self.dz, alpha);
            step_into(&mut self.best_pi, &self.pi, &self.dpi, alpha);
            step_into(&mut self.best_s, &self.s, &self.ds, alpha);
            step_into(&mut self.best_lam, &self.lam, &self.dl, alpha);
            std::mem::swap(&mut self.z, &mut self.best_z);
            std::mem::swap(&mut self.pi, &mut self.best_pi);
            std::mem::swap(&mut self.s, &mut self.best_s);
            std::mem::swap(&mut self.lam, &mut self.best_lam);
            self.best_is_current = false;
        } else {
            for (z, d) in self.z.iter_mut().zip(&self.dz) {
                *z += alpha * d;
            }
            for (p, d) in self.pi.iter_mut().zip(&self.dpi) {
                *p += alpha * d;
            }
            for (s, &d) in self.s.iter_mut().zip(&self.ds) {
                *s += alpha * d;
            }
            for (l, &d) in self.lam.iter_mut().zip(&self.dl) {
                *l += alpha * d;
            }
        }
        if data.quad {
            self.sg += alpha * self.dsg;
            self.lg += alpha * self.dlg;
        }
        Some(alpha)
    }

    /// Traces which slack or multiplier limits the step.
    fn trace_step(&self, data: &StageQp, a_aff: f64, sigma: f64, alpha: f64) {
        // which slack or multiplier limits the step
        let (mut worst, mut wi, mut kind) = (f64::INFINITY, usize::MAX, "");
        for i in 0..self.s.len() {
            if self.ds[i] < 0.0 && -self.s[i] / self.ds[i] < worst {
                (worst, wi, kind) = (-self.s[i] / self.ds[i], i, "s");
            }
            if self.dl[i] < 0.0 && -self.lam[i] / self.dl[i] < worst {
                (worst, wi, kind) = (-self.lam[i] / self.dl[i], i, "lam");
            }
        }
        let (s, l) = if wi < self.s.len() {
            (self.s[wi], self.lam[wi])
        } else {
            (0.0, 0.0)
        };
        tracing::trace!(
            "riccati ipm step: a_aff {a_aff:.3e} sigma {sigma:.3e} alpha {alpha:.3e} limited by {kind} of box row {wi} (var {}, s {s:.3e}, lam {l:.3e}, rp {:.3e})",
            if wi < self.s.len() {
                data.bound_var[wi]
            } else {
                0
            },
            if wi < self.s.len() { self.rp[wi] } else { 0.0 }
        );
    }

    /// The Newton direction for the complementarity residual `rc`, `rcg` (with
    /// iterative refinement if `refine`); writes `dz, dpi, ds, dl, dsg, dlg`.
    #[inline(always)]
    pub(super) fn direction(&mut self, data: &StageQp, refine: bool) {
        self.newton_rhs(data);
        // K (dz, dpi) = (-qlin, -re), K = K0 + rho a a'
        self.full_solve(data, 1.0, -1.0);
        self.finish_direction(data, refine);
    }

    /// The reduced right-hand side `qlin` of the Newton system (`rd` with the
    /// eliminated slack and multiplier rows).
    #[inline(always)]
    fn newton_rhs(&mut self, data: &StageQp) {
        self.qlin.copy_from_slice(&self.rd);
        let qlin = &mut self.qlin[..];
        for (((&v, &sg), (&l, &rp)), (&rc, &is)) in data
            .bound_var
            .iter()
            .zip(&data.bound_sign)
            .zip(self.lam.iter().zip(&self.rp))
            .zip(self.rc.iter().zip(&self.inv_s))
        {
            qlin[v] += sg * (l * rp - rc) * is;
        }
        if data.quad {
            let c = (self.lg * self.rpg - self.rcg) / self.sg;
            for (q, a) in self.qlin.iter_mut().zip(&self.ag) {
                *q += c * a;
            }
        }
    }

    /// The rest of [`RiccatiQp::direction`] after the solve of `(dz, dpi)`: iterative
    /// refinement if `refine` (the Schur complements of active state bounds cancel
    /// large barrier terms, so a factor-and-solve is only accurate to ~ eps
    /// max(lam/s)), then `dsg, dlg, ds, dl`.
    #[inline(always)]
    fn finish_direction(&mut self, data: &StageQp, refine: bool) {
        // the predictor only sets the centring parameter: refine the corrector only
        let mut r = 0.0;
        if refine {
            // the right-hand side is the same for every residual of this direction
            let smax = max_abs(&self.qlin).max(max_abs(&self.re));
            self.rhs_scale = smax.max(1e-300);
            r = self.kkt_residual(data);
        }
        for _ in 0..if refine { 3 } else { 0 } {
            if r <= REFINE_TOL * self.rhs_scale || self.newton_residual_small() {
                break;
            }
            self.refine(data);
            self.refinements += 1;
            let r2 = self.kkt_residual(data);
            if r2.is_nan() || r2 >= r {
                // no progress: keep the unrefined direction
                std::mem::swap(&mut self.dz, &mut self.ez);
                std::mem::swap(&mut self.dpi, &mut self.epi);
                break;
            }
            r = r2;
        }
        if data.quad {
            self.dsg = -self.rpg - dot(&self.ag, &self.dz);
            self.dlg = (-self.rcg - self.lg * self.dsg) / self.sg;
        }
        let dz = &self.dz[..];
        for (((ds, dl), (&v, &sg)), ((&rp, &rc), (&l, &is))) in self
            .ds
            .iter_mut()
            .zip(self.dl.iter_mut())
            .zip(data.bound_var.iter().zip(&data.bound_sign))
            .zip(
                self.rp
                    .iter()
                    .zip(&self.rc)
                    .zip(self.lam.iter().zip(&self.inv_s)),
            )
        {
            let d = -rp - sg * dz[v];
            *ds = d;
            *dl = (-rc - l * d) * is;
        }
    }

    /// Solves `K (dz, dpi) = (-qs qlin, cs re)` with Sherman-Morrison for the quadratic
    /// constraint's rank-one term (`y2` from the predictor's sweep of this
    /// factorisation).
    #[inline(always)]
    pub(super) fn full_solve(&mut self, data: &StageQp, qs: f64, cs: f64) {
        self.fac.solve(
            &data.dynamics,
            &self.qlin,
            qs,
            &self.re,
            cs,
            &mut self.dz,
            &mut self.dpi,
        );
        if data.quad {
            self.sherman_morrison();
        }
    }

    /// `(dz, dpi) -= beta y2`: from the solve with `K0` to one with `K0 + rho a a'`.
    #[inline(always)]
    fn sherman_morrison(&mut self) {
        let beta = self.rho * dot(&self.ag, &self.dz) / (1.0 + self.rho * self.ay2);
        for (d, y) in self.dz.iter_mut().zip(&self.y2z) {
            *d -= beta * y;
        }
        for (d, y) in self.dpi.iter_mut().zip(&self.y2pi) {
            *d -= beta * y;
        }
    }

    /// Largest step in (0, 1] keeping slacks and multipliers nonnegative:
    /// `1 / max(1, max_i -ds_i / s_i, max_i -dl_i / lam_i)` by the iteration's
    /// reciprocals (no division per row; `LANES` independent maxima).
    #[inline(always)]
    fn max_step(&self, quad: bool) -> f64 {
        let nb = self.s.len();
        let (ds, is, dl, il) = (
            &self.ds[..nb],
            &self.inv_s[..nb],
            &self.dl[..nb],
            &self.inv_lam[..nb],
        );
        let row = |m: &mut f64, i: usize| {
            let (a, b) = (-ds[i] * is[i], -dl[i] * il[i]);
            if a > *m {
                *m = a;
            }
            if b > *m {
                *m = b;
            }
        };
        // row i into maximum i % LANES, whole blocks first (vectorises)
        let mut r = [1.0f64; LANES];
        let whole = nb - nb % LANES;
        for q in (0..whole).step_by(LANES) {
            for (j, m) in r.iter_mut().enumerate() {
                row(m, q + j);
            }
        }
        for (j, i) in (whole..nb).enumerate() {
            row(&mut r[j], i);
        }
        let mut r = r.iter().fold(1.0f64, |a, &b| a.max(b));
        if quad {
            r = r.max(-self.dsg / self.sg).max(-self.dlg / self.lg);
        }
        1.0 / r
    }
}

/// `R'R` of a budget block's leading `W x W` part (the rest of `out` untouched):
/// `out[a][b] = sum_i r[i][a] r[i][b]` over `i` in order from -0.0, as
/// `Iterator::sum` adds (the same operations per entry), a whole row `b = 0..W` at
/// once so that it vectorises (the scalar sums were 2-3 % of the warm cycle's IPM).
#[inline(always)]
pub(super) fn gram_rows<const W: usize>(r: &Mat7, out: &mut Mat7) {
    for (a, row) in out.iter_mut().enumerate().take(W) {
        let mut acc = [-0.0f64; W];
        for ri in r.iter().take(W) {
            let ria = ri[a];
            for (s, &rib) in acc.iter_mut().zip(&ri[..W]) {
                *s += ria * rib;
            }
        }
        row[..W].copy_from_slice(&acc);
    }
}

/// Whether the AVX2 version of the solve can run (detected once, cached by std).
#[cfg(target_arch = "x86_64")]
fn avx2_available() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
}
