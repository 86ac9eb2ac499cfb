//! One level of the two-level OCP solved by Gauss-Newton SQP.
//!
//! # Subproblems
//! At the iterate `w` the step `dw` solves (variables `dw`; by the Riccati interior-point
//! method of [`super::riccati`] or by clarabel, `SqpSettings::qp_solver`; both get the
//! same data, the clarabel arrays are filled and converted to the stage form):
//! - OCP1: `min ||r + J dw||^2 + mu ||dw||^2` (P = 2(J'J + mu I), block diagonal
//!   7x7 per interval), s.t. the linearised continuity `x_{k+1} + dx_{k+1} =
//!   F + S_k (dx_k, du_k)`, the fixed initial state `x_0 + dx_0 = x0` (zero cone), and
//!   the box bounds as `NonnegativeConeT` rows `hi - w - dw >= 0`, `w + dw - lo >= 0`.
//! - OCP2: `min J2(w + dw) + mu ||dw||^2` (exact, J2 is quadratic) s.t. the same and the
//!   Gauss-Newton model of (21), `(sqrt(J1* + eps), r + J dw) in SOC`.
//!
//! # Regularisation (Levenberg-Marquardt)
//! mu starts at `regularization`; after a full step it is divided by 10 (down to
//! `regularization_min`), after a shortened step multiplied by 2, after a failed line
//! search multiplied by 10 and the step is retried (up to `regularization_max`).
//!
//! # Iterates are simulations
//! Every iterate's node states are a forward simulation of its controls from `x0`
//! (the start point is projected that way, and each line-search trial `u + alpha du`
//! is re-simulated): the defects are zero at every iterate, the subproblem is still
//! the sparse multiple-shooting QP (which equals the condensed one at zero defects).
//! Without this, OCP2 (whose objective has no curvature in the states) crept along
//! with tiny steps limited by the defects' nonlinearity.
//!
//! # Elastic risk budget
//! If an OCP2 iterate exceeds the budget (a shifted warm start can) and the cone model
//! cannot reach it, the subproblem is re-solved with the budget relaxed halfway to the
//! iterate's J1, then to J1 itself (where `dw = 0` is feasible); the merit function keeps
//! penalising the excess over the true budget.
//!
//! # Globalisation
//! l1 merit `phi(w) = f(w) + rho (||defects||_1 + ||x_0 - x0||_1) + rho_r max(0, J1(w) -
//! J1* - eps)` (the last term in OCP2 only), Armijo backtracking on
//! `D = grad f' dw - rho ||c||_1 - rho_r max(0, J1 - B)`. Penalty update before the
//! line search: `rho = max(rho, 1.1 ||z_eq||_inf + 1e-4)` with `z_eq` the subproblem's
//! equality multipliers, and `rho_r = max(rho_r, 1.1 z_0 / (2 sqrt(B)) + 1e-4)` with
//! `z_0` the cone's first dual (the multiplier of the squared budget constraint).
//!
//! # Termination
//! Converged when the constraint violation (largest defect, initial-state mismatch,
//! budget excess) is `<= tol_feas`, the risk budget holds exactly (the cone is tightened
//! by `tol_feas` for that), and the Lagrangian's gradient
//! `||grad f + A' z||_inf = ||P dw||_inf <= tol_kkt max(1, ||grad f||_inf)`, or the step is
//! below `tol_step`, or (OCP1 only) the Gauss-Newton model predicts a J1 decrease of at most
//! `tol_j1_star * eps`: J1* is only used through the budget J1* + eps (this ends the slow
//! linear Gauss-Newton tail on a flat risk valley). The inexact-SQP flag only goes from
//! loose to exact within one start point.
//!
//! Warm solves (`TwoLevelSolver::solve_warm`) add one test per level, on the model's
//! predicted decrease `pred = -(q'dw + dw'P dw / 2)` of an exact subproblem: a feasible
//! iterate is converged when `pred <= warm_tol_j1 * eps` (OCP1) or
//! `pred <= warm_tol_j2 * max(J2, 1e-6)` (OCP2), either for the next step (the iterate is
//! returned as it is) or for the full step (alpha = 1) that led to it (the iterate after
//! the step is returned, feasibility checked there). `LevelReport::warm_stop` says when
//! this test, not the cold ones, ended a level.
//!
//! # Work per iteration
//! Every iterate is a simulation, so the line search evaluates a trial with one fused
//! pass (`OcpProblem::simulate_evaluate`). The full step (alpha = 1) is linearised
//! instead when that linearisation will likely be used (the next iteration, or OCP2
//! starting from OCP1's solution); a linearisation is reused whenever the next one is
//! asked for at the same point within the same solve call (same map).

use std::time::Instant;

use super::subproblem::{self, Linearised, Subproblem, SubproblemStatus};
use super::{SolveStatus, SqpSettings};
use crate::model::{NX, State};
use crate::ocp::{Evaluation, Linearization, OcpProblem, Stage};
use crate::risk_map::RiskField;

/// Caller-owned state of one level: iterate, multipliers, penalties, regularisation and
/// the clarabel object (OpEn-style cache).
#[derive(Debug)]
pub struct SqpState {
    /// The iterate `w` (see [`crate::ocp`] for its layout).
    pub w: Vec<f64>,
    /// Multipliers of the last subproblem (equality rows, boxes, cone).
    pub z: Vec<f64>,
    /// l1 penalty on defects.
    pub penalty: f64,
    /// Penalty on the risk-budget excess (OCP2).
    pub risk_penalty: f64,
    /// Current Levenberg-Marquardt mu.
    pub regularization: f64,
    pub(crate) qp: Box<dyn Subproblem>,
    lin: Linearization,
    /// The point `lin` was made at and the solve call (`epoch`) it belongs to: within
    /// one call the map is fixed, so a linearisation at the same `w` is reused.
    lin_w: Vec<f64>,
    lin_epoch: u64,
    /// The current solve call (set by the two-level solver for each call).
    pub(crate) epoch: u64,
    /// Scratch: the linearisation of a line-search trial.
    lin_trial: Linearization,
    /// Linearisations reused so far (diagnostics).
    pub(crate) lin_reuses: usize,
    /// Far from a solution: subproblems use `qp_tol_loose` (inexact SQP).
    pub(crate) far: bool,
    /// Set by the caller right before `solve_level` when `w`'s node states are already
    /// the forward simulation of its controls from this x0 (`solve_level` then skips its
    /// own); consumed (reset) by every `solve_level` call.
    pub(crate) simulated_from: Option<State>,
    /// A warm solve: the warm termination tests (`SqpSettings::warm_tol_j1`,
    /// `warm_tol_j2`) apply.
    pub(crate) warm: bool,
    /// OCP1 of a warm solve: J1 of OCP2's own (shifted) start point. OCP2 starts from
    /// OCP1's solution only if that J1 exceeds OCP1's new budget J1* + eps, so OCP1's
    /// last full step is linearised for OCP2 only when that looks likely.
    pub(crate) steering_start_j1: Option<f64>,
}

/// What one level's solve did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LevelReport {
    /// How it ended.
    pub status: SolveStatus,
    /// SQP iterations (subproblems solved).
    pub iterations: usize,
    /// Last stationarity residual `||grad L||_inf`.
    pub kkt: f64,
    /// Constraint violation of the returned iterate.
    pub violation: f64,
    /// J1 of the returned iterate.
    pub j1: f64,
    /// J2 of the returned iterate.
    pub j2: f64,
    /// Seconds in the subproblem solver.
    pub qp_time: f64,
    /// Interior-point iterations summed over the subproblems.
    pub qp_iterations: usize,
    /// Seconds integrating with sensitivities.
    pub sens_time: f64,
    /// Seconds evaluating the risk map (linearisation).
    pub risk_time: f64,
    /// Whether a warm termination test (`SqpSettings::warm_tol_j1` / `warm_tol_j2`)
    /// ended the level (status `Converged`).
    pub warm_stop: bool,
    /// Line-search trials (simulations of a trial point) over all iterations.
    pub trials: usize,
    /// Linearisations made (not reused).
    pub linearizations: usize,
}

impl SqpState {
    /// A state for `stage` of problem `p`, iterate zero.
    pub(crate) fn new(p: &OcpProblem, stage: Stage, settings: &SqpSettings) -> Self {
        SqpState {
            w: vec![0.0; p.nw()],
            z: Vec::new(),
            penalty: settings.penalty_init,
            risk_penalty: settings.risk_penalty_init,
            regularization: settings.regularization,
            qp: subproblem::for_level(p, stage, settings),
            lin: Linearization::default(),
            lin_w: Vec::new(),
            lin_epoch: u64::MAX,
            epoch: 0,
            lin_trial: Linearization::default(),
            lin_reuses: 0,
            far: true,
            simulated_from: None,
            warm: false,
            steering_start_j1: None,
        }
    }

    /// Takes `other`'s iterate and its linearisation cache (OCP2 starting from OCP1's
    /// solution: same point, same map within one call).
    pub(crate) fn start_from(&mut self, other: &SqpState) {
        self.w.clone_from(&other.w);
        if other.lin_epoch == other.epoch && other.lin_w == other.w {
            self.lin.clone_from(&other.lin);
            self.lin_w.clone_from(&other.lin_w);
            self.lin_epoch = other.lin_epoch;
        }
    }

    /// Simulates the iterate's controls from `x0` into its node states and linearises
    /// there, in one pass ([`OcpProblem::simulate_linearize_below`]); the linearisation
    /// is kept for this solve call, so the level's first iteration reuses it. Gives up
    /// once the partial J1 exceeds `limit` (J1 `None`; the iterate is then not
    /// simulated and no linearisation is kept). Returns J1 and the seconds spent in
    /// sensitivities and risk evaluation.
    pub(crate) fn simulate_linearize_below(
        &mut self,
        p: &OcpProblem,
        x0: &State,
        map: &impl RiskField,
        limit: f64,
    ) -> (Option<f64>, f64, f64) {
        let done = p.simulate_linearize_below(x0, &mut self.w, map, &mut self.lin, limit);
        if done {
            self.lin_w.clone_from(&self.w);
            self.lin_epoch = self.epoch;
        } else {
            self.lin_w.clear();
        }
        let j1 = done.then_some(self.lin.j1);
        (j1, self.lin.sens_time, self.lin.risk_time)
    }

    /// Linearises at the iterate ([`OcpProblem::linearize`]) and keeps it for this
    /// solve call (a level starting here, or taking this iterate with
    /// [`SqpState::start_from`], reuses it). Returns the seconds spent in
    /// sensitivities and risk evaluation.
    pub(crate) fn linearize(&mut self, p: &OcpProblem, map: &impl RiskField) -> (f64, f64) {
        p.linearize(&self.w, map, &mut self.lin);
        self.lin_w.clone_from(&self.w);
        self.lin_epoch = self.epoch;
        (self.lin.sens_time, self.lin.risk_time)
    }

    /// The linearisation kept for the current iterate in this solve call, if any.
    #[cfg(test)]
    pub(crate) fn kept_linearization(&self) -> Option<&Linearization> {
        (self.lin_epoch == self.epoch && self.lin_w == self.w).then_some(&self.lin)
    }

    /// Resets penalties and regularisation (new start point).
    pub(crate) fn reset(&mut self, settings: &SqpSettings) {
        self.penalty = settings.penalty_init;
        self.risk_penalty = settings.risk_penalty_init;
        self.regularization = settings.regularization;
        self.z.clear();
        self.far = true;
        self.qp.cold_next();
    }
}

fn init_mismatch(w: &[f64], x0: &State) -> (f64, f64) {
    let mut l1 = 0.0;
    let mut inf: f64 = 0.0;
    for i in 0..NX {
        let d = (w[i] - x0[i]).abs();
        l1 += d;
        inf = inf.max(d);
    }
    (l1, inf)
}

struct Point {
    f: f64,
    /// J1 - budget if positive (OCP2).
    excess: f64,
    j1: f64,
    j2: f64,
    viol: f64,
    merit: f64,
}

/// Solves one level from `st.w`. `budget` = J1* + eps (ignored by OCP1).
#[allow(clippy::too_many_arguments)]
pub(crate) fn solve_level(
    p: &OcpProblem,
    map: &impl RiskField,
    st: &mut SqpState,
    x0: &State,
    budget: f64,
    max_iter: usize,
    deadline: Option<Instant>,
    set: &SqpSettings,
) -> LevelReport {
    let stage = st.qp.layout().stage;
    let st_warm = st.warm;
    let mut rep = LevelReport {
        status: SolveStatus::MaxIterations,
        iterations: 0,
        kkt: f64::INFINITY,
        violation: f64::INFINITY,
        j1: f64::NAN,
        j2: f64::NAN,
        qp_time: 0.0,
        qp_iterations: 0,
        sens_time: 0.0,
        risk_time: 0.0,
        warm_stop: false,
        trials: 0,
        linearizations: 0,
    };
    // the warm termination threshold on the model's predicted decrease at a point with
    // costs (j1, j2), if the warm tests apply (see `SqpSettings::warm_tol_j1`)
    let warm_threshold = |j1: f64, j2: f64| -> Option<f64> {
        if !st_warm {
            return None;
        }
        let t = match stage {
            Stage::Risk => set.warm_tol_j1 * p.epsilon_for(j1),
            Stage::Steering => set.warm_tol_j2 * j2.max(1e-6),
        };
        (t > 0.0).then_some(t)
    };
    let point = |j1: f64, j2: f64, d_l1: f64, d_inf: f64, w: &[f64], rho: f64, rho_r: f64| {
        let (m_l1, m_inf) = init_mismatch(w, x0);
        let pe = p.position_excess(w);
        let (m_l1, m_inf) = (m_l1 + pe, m_inf.max(pe));
        let excess = if stage == Stage::Steering {
            (j1 - budget).max(0.0)
        } else {
            0.0
        };
        let f = if stage == Stage::Risk { j1 } else { j2 };
        Point {
            f,
            j1,
            j2,
            excess,
            viol: d_inf.max(m_inf).max(excess),
            merit: f + rho * (d_l1 + m_l1) + rho_r * excess,
        }
    };
    // best iterate so far: (feasible?, f or merit, w, J1, J2, violation)
    type Best = Option<(bool, f64, Vec<f64>, f64, f64, f64)>;
    let mut best: Best = None;
    let consider = |best: &mut Best, w: &[f64], pt: &Point| {
        let feas = pt.viol <= set.tol_feas;
        let key = if feas { pt.f } else { pt.merit };
        let better = match best {
            None => true,
            Some((bf, bk, ..)) => (feas && !*bf) || (feas == *bf && key < *bk),
        };
        if better {
            *best = Some((feas, key, w.to_vec(), pt.j1, pt.j2, pt.viol));
        }
    };
    let mut trial = vec![0.0; st.w.len()];
    // every iterate is a forward simulation of its controls from x0 (no defects)
    if st.simulated_from.take() != Some(*x0) || st.w[..NX] != x0[..] {
        p.simulate(x0, &mut st.w);
    }
    let mut finished = false;
    let mut it = 0;
    while it < max_iter {
        if deadline.is_some_and(|d| Instant::now() >= d) {
            rep.status = SolveStatus::TimeLimit;
            break;
        }
        // reuse the linearisation if it was made at this very point in this call (the
        // accepted full step of the line search, or OCP1's last point handed to OCP2)
        if st.lin_epoch == st.epoch && st.lin_w == st.w {
            st.lin_reuses += 1;
        } else {
            p.linearize(&st.w, map, &mut st.lin);
            rep.linearizations += 1;
            st.lin_w.clone_from(&st.w);
            st.lin_epoch = st.epoch;
            rep.sens_time += st.lin.sens_time;
            rep.risk_time += st.lin.risk_time;
        }
        let d_l1: f64 = st.lin.defects.iter().map(|v| v.abs()).sum();
        let d_inf = st.lin.defects.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let cur = point(
            st.lin.j1,
            st.lin.j2,
            d_l1,
            d_inf,
            &st.w,
            st.penalty,
            st.risk_penalty,
        );
        consider(&mut best, &st.w, &cur);
        rep.j1 = cur.j1;
        rep.j2 = cur.j2;
        rep.violation = cur.viol;
        // elastic budget: if the iterate exceeds the risk budget and the cone model
        // cannot reach it, aim halfway, then at the current J1 (dw = 0 is feasible)
        let mut qs = SubproblemStatus::Infeasible;
        let mut tq = 0.0;
        for relax in [0.0, 0.5, 1.0] {
            if relax > 0.0 && !(stage == Stage::Steering && cur.excess > 0.0) {
                break;
            }
            let b = budget + relax * cur.excess + if relax >= 1.0 { set.tol_feas } else { 0.0 };
            st.qp.fill(&Linearised {
                problem: p,
                w: &st.w,
                x0,
                lin: &st.lin,
                regularization: st.regularization,
                budget: b,
                tol_feas: set.tol_feas,
            });
            st.qp
                .set_tolerance(if st.far { set.qp_tol_loose } else { set.qp_tol });
            let t0 = Instant::now();
            qs = st.qp.solve();
            tq += t0.elapsed().as_secs_f64();
            rep.qp_iterations += st.qp.last_iterations() as usize;
            if qs != SubproblemStatus::Infeasible {
                break;
            }
        }
        rep.qp_time += tq;
        it += 1;
        rep.iterations = it;
        match qs {
            SubproblemStatus::Solved => {}
            SubproblemStatus::Infeasible => {
                rep.status = SolveStatus::InfeasibleSubproblem;
                break;
            }
            SubproblemStatus::Failed => {
                rep.status = SolveStatus::NumericalFailure;
                break;
            }
        }
        let model = st.qp.model();
        let dw = st.qp.step();
        let (stat, gscale, step) = (model.stationarity, model.gradient_scale, model.step);
        rep.kkt = stat;
        st.qp.multipliers(&mut st.z);
        let loose = st.qp.tolerance() > set.qp_tol;
        // once near a solution, stay exact (a loose subproblem's step and predicted
        // decrease are too inaccurate there; see `SqpSettings::qp_tol_loose`)
        st.far = st.far && stat > set.qp_loose_above * set.tol_kkt * gscale && step > set.tol_step;
        // OCP1: J1* is only needed to within a small fraction of eps (see tol_j1_star);
        // the Gauss-Newton model's predicted decrease is -(q'dw + dw'P dw / 2)
        let pred = model.predicted_decrease();
        let j1_known = stage == Stage::Risk && pred <= set.tol_j1_star * p.epsilon_for(cur.j1);
        // warm solves: the predicted decrease is small against eps (OCP1) or J2 (OCP2)
        let warm_known = !loose && warm_threshold(cur.j1, cur.j2).is_some_and(|t| pred <= t);
        if cur.viol <= set.tol_feas
            && cur.excess <= 0.0
            && (stat <= set.tol_kkt * gscale || step <= set.tol_step || j1_known || warm_known)
        {
            if loose {
                // inexact subproblem: confirm with an exact one at the same point
                st.far = false;
                continue;
            }
            rep.status = SolveStatus::Converged;
            rep.warm_stop =
                warm_known && !(stat <= set.tol_kkt * gscale || step <= set.tol_step || j1_known);
            finished = true;
            break;
        }
        // penalty update
        let rows = st.qp.layout();
        let zeq = st.z[..rows.neq].iter().fold(0.0f64, |a, v| a.max(v.abs()));
        st.penalty = st.penalty.max(1.1 * zeq + 1e-4);
        if stage == Stage::Steering {
            let t = budget.max(1e-12).sqrt();
            let lam = st.z[rows.soc_row].abs() / (2.0 * t);
            st.risk_penalty = st.risk_penalty.max(1.1 * lam + 1e-4);
        }
        let cur = point(
            st.lin.j1,
            st.lin.j2,
            d_l1,
            d_inf,
            &st.w,
            st.penalty,
            st.risk_penalty,
        );
        let gdw = model.q_dw;
        let (m_l1, _) = init_mismatch(&st.w, x0);
        let excess = if stage == Stage::Steering {
            (cur.j1 - budget).max(0.0)
        } else {
            0.0
        };
        let dir = (gdw - st.penalty * (d_l1 + m_l1) - st.risk_penalty * excess).min(0.0);
        // line search
        let mut alpha = 1.0;
        let mut accepted = None;
        // the full step is linearised rather than only evaluated when its linearisation
        // will likely be used: by the next iteration, or (OCP1) by OCP2 starting from
        // OCP1's solution; not when a warm OCP2 is about to stop there
        let likely_stop = warm_threshold(cur.j1, cur.j2).is_some_and(|t| pred <= t);
        let next_iteration = it < max_iter && !likely_stop;
        // OCP1's last step: OCP2 takes it (and its linearisation) only if OCP2's own start
        // exceeds the new budget; predicted with the model's J1 after the step (a Gauss-
        // Newton step gains at most about its prediction)
        let ocp2_own_start = st.steering_start_j1.is_some_and(|j| {
            let j1 = (cur.j1 - pred).max(0.0);
            j <= j1 + p.epsilon_for(j1)
        });
        let lin_full_step = match stage {
            Stage::Risk => next_iteration || !ocp2_own_start,
            Stage::Steering => next_iteration,
        };
        let mut trial_linearized = false;
        while alpha >= set.min_step {
            for i in 0..trial.len() {
                trial[i] = st.w[i] + alpha * dw[i];
            }
            trial_linearized = alpha == 1.0 && lin_full_step;
            rep.trials += 1;
            let ev = if trial_linearized {
                rep.linearizations += 1;
                let lt = &mut st.lin_trial;
                p.simulate_linearize(x0, &mut trial, map, lt);
                rep.sens_time += lt.sens_time;
                rep.risk_time += lt.risk_time;
                Evaluation {
                    j1: lt.j1,
                    j2: lt.j2,
                    defect_l1: lt.defects.iter().map(|v| v.abs()).sum(),
                    defect_inf: lt.defects.iter().fold(0.0f64, |a, v| a.max(v.abs())),
                }
            } else {
                p.simulate_evaluate(x0, &mut trial, map)
            };
            let tp = point(
                ev.j1,
                ev.j2,
                ev.defect_l1,
                ev.defect_inf,
                &trial,
                st.penalty,
                st.risk_penalty,
            );
            if tp.merit.is_finite()
                && tp.merit <= cur.merit + set.armijo * alpha * dir + 1e-14 * cur.merit.abs()
            {
                accepted = Some(tp);
                break;
            }
            alpha *= set.backtrack;
        }
        {
            tracing::trace!(
                "{stage:?} it {it} qp {} its {:.2} ms f {:.6e} j1 {:.3e} viol {:.2e} stat {:.2e}/{:.2e} step {:.2e} alpha {alpha:.3e} mu {:.1e} rho {:.1e} rho_r {:.1e} dir {:.2e}",
                st.qp.last_iterations(),
                tq * 1e3,
                cur.f,
                cur.j1,
                cur.viol,
                stat,
                gscale,
                step,
                st.regularization,
                st.penalty,
                st.risk_penalty,
                dir
            );
        }
        match accepted {
            Some(tp) => {
                std::mem::swap(&mut st.w, &mut trial);
                if trial_linearized {
                    std::mem::swap(&mut st.lin, &mut st.lin_trial);
                    st.lin_w.clone_from(&st.w);
                    st.lin_epoch = st.epoch;
                }
                consider(&mut best, &st.w, &tp);
                rep.j1 = tp.j1;
                rep.j2 = tp.j2;
                rep.violation = tp.viol;
                st.regularization = if alpha == 1.0 {
                    (st.regularization / 10.0).max(set.regularization_min)
                } else {
                    (st.regularization * 2.0).min(set.regularization_max)
                };
                // warm solves: a full step whose predicted decrease was small against
                // eps (OCP1) or J2 (OCP2) to a feasible point ends the level there
                if alpha == 1.0
                    && !loose
                    && tp.viol <= set.tol_feas
                    && tp.excess <= 0.0
                    && warm_threshold(tp.j1, tp.j2).is_some_and(|t| pred <= t)
                {
                    rep.status = SolveStatus::Converged;
                    rep.warm_stop = true;
                    finished = true;
                    break;
                }
            }
            None => {
                st.regularization *= 10.0;
                if st.regularization > set.regularization_max {
                    rep.status = SolveStatus::NumericalFailure;
                    break;
                }
            }
        }
    }
    if !finished && let Some((feas, _, w, j1, j2, viol)) = best {
        // return the best iterate (feasible first) instead of the last one
        let last_feasible = rep.violation <= set.tol_feas;
        let last_f = if stage == Stage::Risk { rep.j1 } else { rep.j2 };
        let best_f = if stage == Stage::Risk { j1 } else { j2 };
        if (feas && !last_feasible)
            || (feas == last_feasible && best_f < last_f)
            || !rep.j1.is_finite()
        {
            st.w = w;
            rep.j1 = j1;
            rep.j2 = j2;
            rep.violation = viol;
        }
    }
    rep
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A linearisation the SQP reuses (the accepted full step's, or OCP1's handed to
    /// OCP2) equals a fresh one at the same point, bit for bit.
    #[test]
    fn reused_linearisations_equal_fresh_ones() {
        use crate::sqp::{SqpSettings, TwoLevelSolver};
        let p = OcpProblem::from_scenario(&crate::sqp::tests::case(1)).unwrap();
        let map = crate::sqp::tests::bump_field(17.0);
        let mut solver = TwoLevelSolver::new(&p, SqpSettings::default()).unwrap();
        let cold = solver.solve(&map, p.x0);
        assert!(cold.result.status[0].is_usable());
        solver.shift(0.1);
        let warm = solver.solve_warm(&map, cold.steering.states[2]);
        assert!(warm.result.warm);
        let mut reuses = 0;
        let mut checked = 0;
        for stage in [Stage::Risk, Stage::Steering] {
            let st = solver.state(stage);
            reuses += st.lin_reuses;
            if st.lin_epoch != st.epoch || st.lin_w.is_empty() {
                continue;
            }
            let mut fresh = Linearization::default();
            p.linearize(&st.lin_w, &map, &mut fresh);
            let l = &st.lin;
            assert_eq!(l.defects, fresh.defects, "{stage:?}");
            assert_eq!(l.sens, fresh.sens, "{stage:?}");
            assert_eq!(l.r, fresh.r, "{stage:?}");
            assert_eq!(l.jr, fresh.jr, "{stage:?}");
            assert_eq!((l.j1, l.j2), (fresh.j1, fresh.j2), "{stage:?}");
            // the iterates are simulations: no defects at all
            assert!(l.defects.iter().all(|&d| d == 0.0), "{stage:?}");
            checked += 1;
        }
        assert!(
            checked > 0 && reuses > 0,
            "checked {checked} reuses {reuses}"
        );
    }
}
