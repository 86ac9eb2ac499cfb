//! A line-search trial's shooting interval: the RK4 substeps and their J1 terms,
//! the risk at the body points of several substeps in one map call.

use glam::DVec2;

use super::OcpProblem;
use super::moving::{MovingPass, moving_cost};
use crate::model::{Control, NX, State};
use crate::risk_map::RiskField;

impl OcpProblem {
    /// Interval `k` of a trial: the RK4 substeps from `x` (to its end) with control
    /// `u`, each substep's J1 terms added to `j1` in order. Compiled for AVX2 where the
    /// CPU has it (bit-identical, see [`crate::model::avx2`]; one dispatch per
    /// interval).
    #[inline]
    pub(super) fn trial_interval(
        &self,
        map: &impl RiskField,
        pass: &TrialPass<'_>,
        u: &Control,
        x: &mut State,
        j1: &mut f64,
    ) {
        #[cfg(target_arch = "x86_64")]
        if crate::model::avx2() {
            // SAFETY: the CPU has AVX2.
            return unsafe { self.trial_interval_avx2(map, pass, u, x, j1) };
        }
        self.trial_interval_kernel(map, pass, u, x, j1)
    }

    /// [`OcpProblem::trial_interval_kernel`] compiled for AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn trial_interval_avx2(
        &self,
        map: &impl RiskField,
        pass: &TrialPass<'_>,
        u: &Control,
        x: &mut State,
        j1: &mut f64,
    ) {
        self.trial_interval_kernel(map, pass, u, x, j1)
    }

    /// The body of [`OcpProblem::trial_interval`].
    #[inline(always)]
    fn trial_interval_kernel(
        &self,
        map: &impl RiskField,
        pass: &TrialPass<'_>,
        u: &Control,
        x: &mut State,
        j1: &mut f64,
    ) {
        let TrialPass {
            moving,
            offsets,
            k,
            s,
            h,
        } = *pass;
        let hs = h / s as f64;
        let nb = offsets.len();
        // the substeps in batches: their states first (the RK4 chain), then the risk at
        // all their body points in one map call (independent lane groups), then the J1
        // terms in the order of the one-sample-at-a-time loop
        let per = (TRIAL_POINTS / nb.max(1)).max(1);
        let mut states = [([0.0; NX], (0.0, 0.0)); TRIAL_POINTS];
        let (mut pts, mut rs) = ([DVec2::ZERO; TRIAL_POINTS], [0.0; TRIAL_POINTS]);
        for j0 in (0..s).step_by(per) {
            let m = per.min(s - j0);
            for st in &mut states[..m] {
                let sc = x[2].sin_cos();
                *st = (*x, sc);
                *x = self.model.rk4_step_sc(x, sc, u, hs);
            }
            let batched = m * nb <= TRIAL_POINTS;
            if batched {
                for (i, (xj, (sn, cs))) in states[..m].iter().enumerate() {
                    for (p, &d) in pts[i * nb..(i + 1) * nb].iter_mut().zip(offsets) {
                        *p = DVec2::new(xj[0] + d * cs, xj[1] + d * sn);
                    }
                }
                map.risk_many(&pts[..m * nb], &mut rs[..m * nb]);
            }
            for (i, (xj, sc)) in states[..m].iter().enumerate() {
                let j = j0 + i;
                let wt = if k == 0 && j == 0 { 0.5 * hs } else { hs };
                let cost = if batched {
                    static_cost(xj, &rs[i * nb..(i + 1) * nb])
                } else {
                    self.running_cost_sc(map, xj, *sc, offsets)
                };
                *j1 += wt * cost;
                if moving.is_some() {
                    let t = k as f64 * h + j as f64 * hs;
                    *j1 += wt * moving_cost(moving, xj, *sc, t, offsets);
                }
            }
        }
    }
}

/// What [`OcpProblem::trial_interval`] needs of its pass: the moving objects, the body
/// offsets, the interval's index `k`, substeps `s` and length `h` (s).
pub(super) struct TrialPass<'a> {
    pub(super) moving: Option<MovingPass<'a>>,
    pub(super) offsets: &'a [f64],
    pub(super) k: usize,
    pub(super) s: usize,
    pub(super) h: f64,
}

/// Body points per [`RiskField::risk_many`] call of a trial's interval (its substeps'
/// body points, as many substeps as fit).
const TRIAL_POINTS: usize = 32;

/// `sum_b (v risk_b)^2 / n_b` at state `x` from the risk at its body points (a
/// non-finite risk counts 0): [`OcpProblem::running_cost_sc`]'s sum, in its order.
#[inline(always)]
fn static_cost(x: &State, risk: &[f64]) -> f64 {
    let mut acc = 0.0;
    for &r in risk {
        let r = if r.is_finite() { r } else { 0.0 };
        acc += (x[3] * r).powi(2);
    }
    acc / risk.len() as f64
}
