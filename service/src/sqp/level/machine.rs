//! One level's SQP as a state machine: per iteration linearise, solve the subproblem,
//! check convergence, update the penalties, line search, accept (or reject) the step;
//! at the end restore the best iterate.

use std::time::Instant;

use super::{
    Convergence, Costs, LevelReport, Point, SqpState, armijo_accepts, descent_risk_penalty,
    init_mismatch, regularization_after_step, updated_penalties,
};
use crate::model::{NX, State};
use crate::ocp::{Evaluation, J2Objective, OcpProblem, Stage};
use crate::risk_map::RiskField;
use crate::sqp::subproblem::{Linearised, StepModel, SubproblemStatus};
use crate::sqp::{SolveStatus, SqpSettings};

mod diagnose;

/// The relative margin of [`Level::rejecting_j1`]: far above the rounding of the merit's
/// few operations (~1e-15), far below any J1 change that matters.
const REJECT_MARGIN: f64 = 1e-9;

/// The fixed inputs of one level solve.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LevelCall<'a, M> {
    pub problem: &'a OcpProblem,
    pub map: &'a M,
    pub x0: &'a State,
    /// J1* + eps (OCP2; ignored by OCP1).
    pub budget: f64,
    pub max_iter: usize,
    pub deadline: Option<Instant>,
    pub settings: &'a SqpSettings,
}

/// How the level ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Stop {
    /// Converged: the last iterate is returned.
    Converged { warm_stop: bool },
    /// Anything else: the best iterate is returned.
    Ended(SolveStatus),
}

/// The line search's outcome.
#[derive(Debug, Clone, Copy)]
pub(super) struct Search {
    /// The last step length tried.
    pub alpha: f64,
    /// The accepted trial, if any.
    pub accepted: Option<Point>,
    /// Whether the last trial was linearised (not only evaluated).
    pub linearized: bool,
}

/// One level solve in progress: the caller-owned state, the call and the report.
pub(super) struct Level<'s, 'c, M> {
    st: &'s mut SqpState,
    call: &'c LevelCall<'c, M>,
    stage: Stage,
    rep: LevelReport,
    /// Iterations so far (subproblems solved).
    it: usize,
    /// Whether the last subproblem was solved to the loose tolerance.
    loose: bool,
    /// Seconds in the last iteration's subproblem solves (for the trace).
    qp_seconds: f64,
    /// The budget's curvature is off for the rest of this call (a line search found
    /// no acceptable or only a shortened step along a step made with it).
    curvature_off: bool,
    /// Whether the last subproblem was solved with the budget's curvature.
    curvature_used: bool,
    /// Whether the last line search of this call took the full step (OCP2: only then
    /// is the next full step linearised, see [`Level::linearise_full_step`]).
    last_full: bool,
}

impl<'s, 'c, M: RiskField> Level<'s, 'c, M> {
    pub fn new(st: &'s mut SqpState, call: &'c LevelCall<'c, M>) -> Self {
        Level {
            stage: st.subproblem.layout().stage,
            st,
            call,
            rep: LevelReport::start(),
            it: 0,
            loose: false,
            qp_seconds: 0.0,
            curvature_off: false,
            curvature_used: false,
            last_full: true,
        }
    }

    /// Iterates until a stop, then returns the report (and the best iterate).
    pub fn run(mut self) -> LevelReport {
        self.start();
        let stop = loop {
            if let Some(stop) = self.iterate() {
                break stop;
            }
        };
        self.finish(stop)
    }

    /// Makes the start point a forward simulation of its controls from x0 (unless the
    /// caller already did) and forgets the previous call's best iterate.
    pub(super) fn start(&mut self) {
        let (st, x0) = (&mut *self.st, self.call.x0);
        if st.simulated_from.take() != Some(*x0) || st.w[..NX] != x0[..] {
            self.call.problem.simulate(x0, &mut st.w);
        }
        st.best.clear();
        st.trial.resize(st.w.len(), 0.0);
        self.trace_risk_point("start");
    }

    /// One SQP iteration; `Some` ends the level.
    fn iterate(&mut self) -> Option<Stop> {
        if self.it >= self.call.max_iter {
            return Some(Stop::Ended(SolveStatus::MaxIterations));
        }
        if self.call.deadline.is_some_and(|d| Instant::now() >= d) {
            return Some(Stop::Ended(SolveStatus::TimeLimit));
        }
        let (costs, cur) = self.linearise();
        let model = match self.solve_subproblem(&cur) {
            Ok(model) => model,
            // a failed solve retries with more damping, as after a rejected step
            Err(None) => return self.reject(),
            Err(Some(stop)) => return Some(stop),
        };
        match self.check_convergence(&cur, &model) {
            Convergence::Continue => {}
            Convergence::ConfirmExact => {
                self.st.far = false;
                return None;
            }
            Convergence::Converged { warm_stop } => {
                tracing::trace!(
                    "{:?} converged at it {} (warm_stop {warm_stop}): j1 {:.9e} pred {:.3e} stat {:.2e}",
                    self.stage,
                    self.it,
                    cur.j1,
                    model.predicted_decrease(),
                    model.stationarity,
                );
                self.trace_risk_point("end");
                return Some(Stop::Converged { warm_stop });
            }
        }
        self.update_penalties(&cur, &model);
        let search = self.line_search(&costs, &model);
        match search.accepted {
            Some(tp) => self.accept(&tp, &search, &model),
            None => self.reject(),
        }
    }

    /// Linearises at the iterate, or reuses the linearisation made at this very point in
    /// this call (the accepted full step's, or OCP1's last point handed to OCP2); returns
    /// its costs and the point, which the best iterate and the report take.
    pub(super) fn linearise(&mut self) -> (Costs, Point) {
        let st = &mut *self.st;
        if st.lin_epoch == st.epoch && st.lin_w == st.w {
            st.lin_reuses += 1;
        } else {
            self.call
                .problem
                .linearize(&st.w, self.call.map, &mut st.lin);
            self.rep.linearizations += 1;
            st.lin_w.clone_from(&st.w);
            st.lin_epoch = st.epoch;
            self.rep.sens_time += st.lin.sens_time;
            self.rep.risk_time += st.lin.risk_time;
        }
        let costs = Costs {
            j1: st.lin.j1,
            j2: st.lin.j2,
            defect_l1: st.lin.defects.iter().map(|v| v.abs()).sum(),
            defect_inf: st.lin.defects.iter().fold(0.0f64, |a, v| a.max(v.abs())),
        };
        let cur = self.point(&costs, &self.st.w);
        self.st
            .best
            .consider(&self.st.w, &cur, self.call.settings.tol_feas);
        self.report_point(&cur);
        (costs, cur)
    }

    /// Solves the subproblem at the iterate. Elastic budget: if the iterate exceeds the
    /// risk budget and the cone model cannot reach it, aim halfway, then at the current
    /// J1 (where dw = 0 is feasible). An iterate within the budget keeps dw = 0
    /// feasible too: the cone (tightened by `tol_feas`) aims at most at its J1 (else,
    /// with J1 within `tol_feas` below the budget, the step only restores J1 at a cost
    /// in J2 that the merit, with no excess there, always rejects). Counts the
    /// iteration; keeps the multipliers. `Err(None)`: the solver failed on this
    /// subproblem (the caller raises the regularisation and iterates again), e.g. the
    /// interior point stalling between the two bounds of a control that J1 hardly
    /// depends on (a direction of curvature ~ mu; measured in the bad-input test's
    /// closed loop, where the warm OCP1 then fell back to a cold solve; the IPM's stall
    /// test now ends such a solve after 25-35 iterations instead of 100).
    pub(super) fn solve_subproblem(&mut self, cur: &Point) -> Result<StepModel, Option<Stop>> {
        let curvature = self.curvature();
        let (st, set) = (&mut *self.st, self.call.settings);
        let mut status = SubproblemStatus::Infeasible;
        let mut seconds = 0.0;
        let within = self.stage == Stage::Steering && cur.excess <= 0.0;
        let track_scale = if self.stage == Stage::Risk && st.warm {
            set.warm_ocp1_track_scale
        } else {
            1.0
        };
        for relax in [0.0, 0.5, 1.0] {
            if relax > 0.0 && !(self.stage == Stage::Steering && cur.excess > 0.0) {
                break;
            }
            let budget = self.call.budget
                + relax * cur.excess
                + if relax >= 1.0 { set.tol_feas } else { 0.0 };
            let budget = if within {
                budget.max(cur.j1 + set.tol_feas)
            } else {
                budget
            };
            // with the budget's curvature the subproblem may be nonconvex: if its solve
            // fails (or reports it infeasible), solve it again without (the Gauss-Newton
            // model, convex, where dw = 0 is feasible within the budget)
            for with_curvature in [curvature, false] {
                st.subproblem.fill(&Linearised {
                    problem: self.call.problem,
                    w: &st.w,
                    x0: self.call.x0,
                    lin: &st.lin,
                    regularization: st.regularization,
                    budget,
                    tol_feas: set.tol_feas,
                    curvature: with_curvature.then_some(&st.curv[..]),
                    track_scale,
                });
                let tol = if st.far { set.qp_tol_loose } else { set.qp_tol };
                st.subproblem.set_tolerance(tol);
                let t0 = Instant::now();
                status = st.subproblem.solve();
                seconds += t0.elapsed().as_secs_f64();
                self.rep.qp_iterations += st.subproblem.last_iterations() as usize;
                self.curvature_used = with_curvature;
                if !with_curvature || status == SubproblemStatus::Solved {
                    break;
                }
                tracing::debug!("OCP2 subproblem with the budget's curvature failed: without");
            }
            if status != SubproblemStatus::Infeasible {
                break;
            }
        }
        self.rep.qp_time += seconds;
        self.qp_seconds = seconds;
        self.it += 1;
        self.rep.iterations = self.it;
        match status {
            SubproblemStatus::Solved => {}
            SubproblemStatus::Infeasible => {
                return Err(Some(Stop::Ended(SolveStatus::InfeasibleSubproblem)));
            }
            SubproblemStatus::Failed => {
                st.subproblem.cold_next();
                return Err(None);
            }
        }
        let model = st.subproblem.model();
        self.rep.kkt = model.stationarity;
        st.subproblem.multipliers(&mut st.z);
        Ok(model)
    }

    /// OCP2 of a cold solve under the drive objective (`SqpSettings::ocp2_curvature`),
    /// once the last subproblem gave a budget multiplier: makes sure `st.curv` holds the budget's
    /// curvature at the iterate (computed once per point and call); true if it does.
    fn curvature(&mut self) -> bool {
        let (st, call) = (&mut *self.st, self.call);
        let wanted = self.stage == Stage::Steering
            && !self.curvature_off
            && !st.warm
            && call.settings.ocp2_curvature
            && matches!(call.problem.objective(), J2Objective::Drive(_))
            && st.subproblem.curvature_weight() > 0.0;
        if wanted && !(st.curv_epoch == st.epoch && st.curv_w == st.w) {
            let t0 = Instant::now();
            call.problem.risk_curvature(&st.w, call.map, &mut st.curv);
            self.rep.risk_time += t0.elapsed().as_secs_f64();
            st.curv_w.clone_from(&st.w);
            st.curv_epoch = st.epoch;
        }
        wanted
    }

    /// The termination tests at the iterate (see [`Convergence::judge`]). Once near a
    /// solution the subproblems stay exact (a loose step and prediction are too
    /// inaccurate there; see `SqpSettings::qp_tol_loose`).
    pub(super) fn check_convergence(&mut self, cur: &Point, model: &StepModel) -> Convergence {
        let set = self.call.settings;
        self.loose = self.st.subproblem.tolerance() > set.qp_tol;
        self.st.far = self.st.far
            && model.stationarity > set.qp_loose_above * set.tol_kkt * model.gradient_scale
            && model.step > set.tol_step;
        Convergence::judge(
            set,
            self.stage,
            cur,
            model,
            self.call.problem.epsilon_for(cur.j1),
            (
                self.j2_threshold(cur.j2),
                self.warm_threshold(cur.j1, cur.j2),
            ),
            self.loose,
        )
    }

    /// OCP2's cold termination threshold on the predicted J2 decrease at J2 = `j2`
    /// (`SqpSettings::tol_j2`): cold solves under the drive objective only.
    fn j2_threshold(&self, j2: f64) -> Option<f64> {
        let set = self.call.settings;
        let applies = self.stage == Stage::Steering
            && !self.st.warm
            && set.tol_j2 > 0.0
            && matches!(self.call.problem.objective(), J2Objective::Drive(_));
        applies.then(|| set.tol_j2 * j2.max(1e-6))
    }

    /// Raises the penalties to the subproblem's multipliers, and the risk penalty
    /// further if the step would not descend the merit at the budget excess of `cur`
    /// (see [`descent_risk_penalty`]).
    pub(super) fn update_penalties(&mut self, cur: &Point, model: &StepModel) {
        let st = &mut *self.st;
        (st.penalty, st.risk_penalty) = updated_penalties(
            (st.penalty, st.risk_penalty),
            &st.z,
            st.subproblem.layout(),
            self.call.budget,
        );
        st.risk_penalty = descent_risk_penalty(st.risk_penalty, model, cur.excess);
    }

    /// Armijo backtracking on the merit along the step from the iterate (`costs`); each
    /// trial is re-simulated from x0 and evaluated, the full step linearised instead if
    /// that linearisation will likely be used.
    pub(super) fn line_search(&mut self, costs: &Costs, model: &StepModel) -> Search {
        let set = self.call.settings;
        let cur = self.point(costs, &self.st.w);
        let (m_l1, _) = init_mismatch(&self.st.w, self.call.x0);
        let st = &*self.st;
        let dir =
            (model.q_dw - st.penalty * (costs.defect_l1 + m_l1) - st.risk_penalty * cur.excess)
                .min(0.0);
        let lin_full_step = self.linearise_full_step(&cur, model);
        let mut search = Search {
            alpha: 1.0,
            accepted: None,
            linearized: false,
        };
        while search.alpha >= set.min_step {
            let alpha = search.alpha;
            search.linearized = alpha == 1.0 && lin_full_step;
            let limit = self.rejecting_j1(&cur, alpha, dir);
            if let Some(ev) = self.trial(alpha, search.linearized, limit) {
                let tp = self.point(&ev, &self.st.trial);
                if armijo_accepts(tp.merit, cur.merit, alpha, dir, set.armijo) {
                    search.accepted = Some(tp);
                    break;
                }
            }
            search.alpha *= set.backtrack;
        }
        self.trace(&cur, model, &search, dir);
        self.trace_full_step(&cur, model, &search, dir);
        self.trace_risk_step(&cur, model, &search);
        self.last_full = search.accepted.is_some() && search.alpha == 1.0;
        search
    }

    /// Whether the full step is linearised rather than only evaluated: when its
    /// linearisation will likely be used, by the next iteration or (OCP1) by OCP2
    /// starting from OCP1's solution; not when a warm level is about to stop there,
    /// nor (OCP2) after a shortened step (bit-identical iterates either way).
    fn linearise_full_step(&self, cur: &Point, model: &StepModel) -> bool {
        let pred = model.predicted_decrease();
        let likely_stop = self
            .warm_threshold(cur.j1, cur.j2)
            .is_some_and(|t| pred <= t);
        let next_iteration = self.it < self.call.max_iter && !likely_stop;
        // OCP1's last step: OCP2 takes it (and its linearisation) only if OCP2's own start
        // exceeds the new budget; predicted with the model's J1 after the step (a Gauss-
        // Newton step gains at most about its prediction)
        let p = self.call.problem;
        let ocp2_own_start = self.st.steering_start_j1.is_some_and(|j| {
            let j1 = (cur.j1 - pred).max(0.0);
            j <= j1 + p.epsilon_for(j1)
        });
        match self.stage {
            Stage::Risk => next_iteration || !ocp2_own_start,
            // after a shortened step the next full step is rejected more often than not
            // (J1's model misses the risk along it, see `diagnose`): evaluate it only,
            // and linearise the point the line search accepts in the next iteration
            Stage::Steering => next_iteration && self.last_full,
        }
    }

    /// A J1 above which a trial of step length `alpha` from `cur` is rejected whatever
    /// its other terms (Armijo's bound on the merit, whose terms are all >= 0: OCP1's
    /// merit is at least J1, OCP2's at least `rho_r (J1 - budget)`), with a margin so
    /// that rounding never turns away a trial the full evaluation would accept.
    fn rejecting_j1(&self, cur: &Point, alpha: f64, dir: f64) -> f64 {
        let set = self.call.settings;
        let bound = cur.merit + set.armijo * alpha * dir + 1e-14 * cur.merit.abs();
        let limit = match self.stage {
            Stage::Risk => bound.max(0.0),
            Stage::Steering if self.st.risk_penalty > 0.0 => {
                self.call.budget + bound.max(0.0) / self.st.risk_penalty
            }
            Stage::Steering => f64::INFINITY,
        };
        limit * (1.0 + REJECT_MARGIN)
    }

    /// The trial `w + alpha dw`, simulated from x0 into `trial` and evaluated (or
    /// linearised into `lin_trial`); `None` once its J1 is known to exceed `limit`
    /// (the trial is rejected, `trial` and `lin_trial` are not usable).
    fn trial(&mut self, alpha: f64, linearize: bool, limit: f64) -> Option<Costs> {
        let (st, p, map, x0) = (
            &mut *self.st,
            self.call.problem,
            self.call.map,
            self.call.x0,
        );
        let dw = st.subproblem.step();
        for ((t, &w), &d) in st.trial.iter_mut().zip(&st.w).zip(dw) {
            *t = w + alpha * d;
        }
        self.rep.trials += 1;
        let ev = if linearize {
            self.rep.linearizations += 1;
            let lt = &mut st.lin_trial;
            let done = p.simulate_linearize_below(x0, &mut st.trial, map, lt, limit);
            self.rep.sens_time += lt.sens_time;
            self.rep.risk_time += lt.risk_time;
            if !done {
                return None;
            }
            Evaluation {
                j1: lt.j1,
                j2: lt.j2,
                defect_l1: lt.defects.iter().map(|v| v.abs()).sum(),
                defect_inf: lt.defects.iter().fold(0.0f64, |a, v| a.max(v.abs())),
            }
        } else {
            p.simulate_evaluate_below(x0, &mut st.trial, map, limit)?
        };
        Some(Costs {
            j1: ev.j1,
            j2: ev.j2,
            defect_l1: ev.defect_l1,
            defect_inf: ev.defect_inf,
        })
    }

    /// Takes the accepted trial as the iterate (with its linearisation, if made) and
    /// adapts the regularisation. Warm solves: a full step whose predicted decrease was
    /// small to a feasible point ends the level there.
    pub(super) fn accept(
        &mut self,
        tp: &Point,
        search: &Search,
        model: &StepModel,
    ) -> Option<Stop> {
        // a shortened step: the model with the budget's curvature is no better than
        // the Gauss-Newton one here (far from a solution, or nonconvex); stop paying
        // for it in this call. With moving objects only below a quarter: a step the
        // line search merely halved still decreased the merit, and turning the
        // curvature off there left OCP2 creeping at the Gauss-Newton model's linear
        // rate (the moving bench's traffic scene: 44 iterations instead of 8). Static
        // scenes keep the rule their pinned results were made with.
        let shortened = if self.call.map.moving().is_some() {
            0.25
        } else {
            1.0
        };
        self.curvature_off |= self.curvature_used && search.alpha < shortened;
        let (st, set) = (&mut *self.st, self.call.settings);
        std::mem::swap(&mut st.w, &mut st.trial);
        if search.linearized {
            std::mem::swap(&mut st.lin, &mut st.lin_trial);
            st.lin_w.clone_from(&st.w);
            st.lin_epoch = st.epoch;
        }
        st.best.consider(&st.w, tp, set.tol_feas);
        self.report_point(tp);
        let st = &mut *self.st;
        st.regularization = regularization_after_step(st.regularization, search.alpha, set);
        let pred = model.predicted_decrease();
        let warm_stop = search.alpha == 1.0
            && !self.loose
            && tp.viol <= set.tol_feas
            && tp.excess <= 0.0
            && self.warm_threshold(tp.j1, tp.j2).is_some_and(|t| pred <= t);
        warm_stop.then_some(Stop::Converged { warm_stop: true })
    }

    /// No acceptable step: raise the regularisation for the next try.
    pub(super) fn reject(&mut self) -> Option<Stop> {
        // a step of the (possibly nonconvex) model with the budget's curvature that
        // the merit rejects: the Gauss-Newton model from here on
        self.curvature_off |= self.curvature_used;
        let st = &mut *self.st;
        st.regularization *= 10.0;
        (st.regularization > self.call.settings.regularization_max)
            .then_some(Stop::Ended(SolveStatus::NumericalFailure))
    }

    /// The report with the stop's status; a level that did not converge returns its
    /// best iterate (feasible first) instead of the last one.
    fn finish(mut self, stop: Stop) -> LevelReport {
        match stop {
            Stop::Converged { warm_stop } => {
                self.rep.status = SolveStatus::Converged;
                self.rep.warm_stop = warm_stop;
            }
            Stop::Ended(status) => {
                self.rep.status = status;
                self.restore_best();
            }
        }
        self.rep
    }

    /// Returns to the best iterate if it beats the last one.
    pub(super) fn restore_best(&mut self) {
        let (st, tol) = (&mut *self.st, self.call.settings.tol_feas);
        if st.best.beats(&self.rep, self.stage, tol) {
            std::mem::swap(&mut st.w, &mut st.best.w);
            st.best.held = false;
            self.rep.j1 = st.best.j1;
            self.rep.j2 = st.best.j2;
            self.rep.violation = st.best.violation;
        }
    }

    /// The point of an iterate `w` with `costs`, at the current penalties.
    fn point(&self, costs: &Costs, w: &[f64]) -> Point {
        let p = self.call.problem;
        let (m_l1, m_inf) = init_mismatch(w, self.call.x0);
        let pe = p.position_excess(w);
        let (m_l1, m_inf) = (m_l1 + pe, m_inf.max(pe));
        let (rho, rho_r) = (self.st.penalty, self.st.risk_penalty);
        let excess = if self.stage == Stage::Steering {
            (costs.j1 - self.call.budget).max(0.0)
        } else {
            0.0
        };
        let f = if self.stage == Stage::Risk {
            costs.j1
        } else {
            costs.j2
        };
        Point {
            f,
            j1: costs.j1,
            j2: costs.j2,
            excess,
            viol: costs.defect_inf.max(m_inf).max(excess),
            merit: f + rho * (costs.defect_l1 + m_l1) + rho_r * excess,
        }
    }

    fn report_point(&mut self, pt: &Point) {
        self.rep.j1 = pt.j1;
        self.rep.j2 = pt.j2;
        self.rep.violation = pt.viol;
    }

    /// The warm termination threshold on the model's predicted decrease at a point with
    /// costs (j1, j2), if the warm tests apply (see `SqpSettings::warm_tol_j1`).
    fn warm_threshold(&self, j1: f64, j2: f64) -> Option<f64> {
        if !self.st.warm {
            return None;
        }
        let set = self.call.settings;
        let t = match self.stage {
            Stage::Risk => set.warm_tol_j1 * self.call.problem.epsilon_for(j1),
            Stage::Steering => set.warm_tol_j2 * j2.max(1e-6),
        };
        (t > 0.0).then_some(t)
    }

    fn trace(&self, cur: &Point, model: &StepModel, search: &Search, dir: f64) {
        let st = &*self.st;
        tracing::trace!(
            "{:?} it {} qp {} its {:.2} ms f {:.6e} j1 {:.3e} viol {:.2e} stat {:.2e}/{:.2e} step {:.2e} alpha {:.3e} mu {:.1e} rho {:.1e} rho_r {:.1e} dir {:.2e}",
            self.stage,
            self.it,
            st.subproblem.last_iterations(),
            self.qp_seconds * 1e3,
            cur.f,
            cur.j1,
            cur.viol,
            model.stationarity,
            model.gradient_scale,
            model.step,
            search.alpha,
            st.regularization,
            st.penalty,
            st.risk_penalty,
            dir
        );
    }
}

#[cfg(test)]
impl<M> Level<'_, '_, M> {
    /// The report so far.
    pub(super) fn report(&self) -> LevelReport {
        self.rep
    }
}
