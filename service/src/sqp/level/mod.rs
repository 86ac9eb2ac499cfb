//! One level of the two-level OCP solved by Gauss-Newton SQP.
//!
//! # Steps
//! [`machine`] runs one level as a short sequence of named steps per iteration:
//! linearise (or reuse the linearisation at this point), solve the subproblem (see
//! [`super::subproblem`]; with the elastic budget), check convergence, update the
//! penalties, line search, accept the step (or raise the regularisation), and at the
//! end restore the best iterate. The decisions are pure functions of this module.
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
//! `z_0` the cone's first dual (the multiplier of the squared budget constraint); over
//! the budget, `rho_r` is raised further until the step descends the merit
//! ([`descent_risk_penalty`]: the cone aims `tol_feas` below the budget, which the
//! multiplier rule does not pay for when the excess is far below `tol_feas`).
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
//! starting from OCP1's solution; in OCP2 only after a full step: after a shortened one
//! the next full step was rejected in most iterations of the latency bench, 55 % of the
//! plans' OCP2 iterations were shortened); a linearisation is reused whenever the next one is
//! asked for at the same point within the same solve call (same map).

use super::subproblem::{self, Subproblem};
use super::{SolveStatus, SqpSettings};
use crate::model::{NX, State};
use crate::ocp::{Linearization, OcpProblem, Stage};
use crate::risk_map::RiskField;

mod machine;
#[cfg(test)]
mod tests;

pub(crate) use machine::LevelCall;

/// Caller-owned state of one level: iterate, multipliers, penalties, regularisation, the
/// subproblem solver and the level's buffers, all allocated once (OpEn-style cache).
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
    pub(crate) subproblem: Box<dyn Subproblem>,
    lin: Linearization,
    /// The point `lin` was made at and the solve call (`epoch`) it belongs to: within
    /// one call the map is fixed, so a linearisation at the same `w` is reused.
    lin_w: Vec<f64>,
    lin_epoch: u64,
    /// The current solve call (set by the two-level solver for each call).
    pub(crate) epoch: u64,
    /// Scratch: the linearisation of a line-search trial.
    lin_trial: Linearization,
    /// Scratch: the line-search trial point.
    trial: Vec<f64>,
    /// The best iterate of the current solve call.
    best: BestIterate,
    /// Linearisations reused so far (diagnostics).
    pub(crate) lin_reuses: usize,
    /// Far from a solution: subproblems use `qp_tol_loose` (inexact SQP).
    pub(crate) far: bool,
    /// Set by the caller right before [`SqpState::solve`] when `w`'s node states are
    /// already the forward simulation of its controls from this x0 (the solve then skips
    /// its own); consumed (reset) by every solve.
    pub(crate) simulated_from: Option<State>,
    /// A warm solve: the warm termination tests (`SqpSettings::warm_tol_j1`,
    /// `warm_tol_j2`) apply.
    pub(crate) warm: bool,
    /// OCP1 of a warm solve: J1 of OCP2's own (shifted) start point. OCP2 starts from
    /// OCP1's solution only if that J1 exceeds OCP1's new budget J1* + eps, so OCP1's
    /// last full step is linearised for OCP2 only when that looks likely.
    pub(crate) steering_start_j1: Option<f64>,
    /// OCP2: the budget's curvature blocks ([`OcpProblem::risk_curvature`]) at
    /// `curv_w` in solve call `curv_epoch`.
    curv: Vec<crate::ocp::CurvatureBlock>,
    curv_w: Vec<f64>,
    curv_epoch: u64,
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
            subproblem: subproblem::for_level(p, stage, settings),
            lin: Linearization::default(),
            lin_w: Vec::new(),
            lin_epoch: u64::MAX,
            epoch: 0,
            lin_trial: Linearization::default(),
            trial: vec![0.0; p.nw()],
            best: BestIterate::new(p.nw()),
            lin_reuses: 0,
            far: true,
            simulated_from: None,
            warm: false,
            steering_start_j1: None,
            curv: Vec::new(),
            curv_w: Vec::new(),
            curv_epoch: u64::MAX,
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
        self.subproblem.cold_next();
    }
}

impl SqpState {
    /// Solves this level from `w` for `call` (see [`machine`]).
    pub(crate) fn solve(&mut self, call: &LevelCall<'_, impl RiskField>) -> LevelReport {
        machine::Level::new(self, call).run()
    }
}

impl LevelReport {
    /// A report before the first iteration.
    pub(in crate::sqp) fn start() -> Self {
        LevelReport {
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
        }
    }

    /// This report continued by `more` (a second run from this one's end point): the
    /// end point's costs and status, the work of both.
    pub(crate) fn continued_by(&self, more: &LevelReport) -> LevelReport {
        LevelReport {
            iterations: self.iterations + more.iterations,
            qp_time: self.qp_time + more.qp_time,
            qp_iterations: self.qp_iterations + more.qp_iterations,
            trials: self.trials + more.trials,
            linearizations: self.linearizations + more.linearizations,
            sens_time: self.sens_time + more.sens_time,
            risk_time: self.risk_time + more.risk_time,
            ..*more
        }
    }
}

/// `||x_0 - x0||_1` and `||x_0 - x0||_inf` of the iterate `w`.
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

/// The costs and defects of an iterate (from its linearisation or a trial evaluation).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Costs {
    j1: f64,
    j2: f64,
    defect_l1: f64,
    defect_inf: f64,
}

/// An iterate judged by the level: objective, violation and merit.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Point {
    /// The level's objective: J1 (OCP1) or J2 (OCP2).
    f: f64,
    /// J1 - budget if positive (OCP2).
    excess: f64,
    j1: f64,
    j2: f64,
    /// Largest defect, initial-state or position mismatch, or budget excess.
    viol: f64,
    merit: f64,
}

/// The best iterate of one solve call: feasible ones first, then the lowest objective
/// (the merit while infeasible). Its buffer is allocated once, with the level.
#[derive(Debug, Clone)]
struct BestIterate {
    held: bool,
    feasible: bool,
    /// The objective, or the merit if infeasible.
    key: f64,
    w: Vec<f64>,
    j1: f64,
    j2: f64,
    violation: f64,
}

impl BestIterate {
    fn new(nw: usize) -> Self {
        BestIterate {
            held: false,
            feasible: false,
            key: f64::INFINITY,
            w: Vec::with_capacity(nw),
            j1: f64::NAN,
            j2: f64::NAN,
            violation: f64::INFINITY,
        }
    }

    /// Forgets the held iterate (a new solve call).
    fn clear(&mut self) {
        self.held = false;
    }

    /// Keeps `w` if it beats the held iterate.
    fn consider(&mut self, w: &[f64], pt: &Point, tol_feas: f64) {
        let feas = pt.viol <= tol_feas;
        let key = if feas { pt.f } else { pt.merit };
        let better =
            !self.held || (feas && !self.feasible) || (feas == self.feasible && key < self.key);
        if better {
            self.held = true;
            self.feasible = feas;
            self.key = key;
            self.w.clear();
            self.w.extend_from_slice(w);
            self.j1 = pt.j1;
            self.j2 = pt.j2;
            self.violation = pt.viol;
        }
    }

    /// Whether the held iterate should be returned instead of the last one (`last`):
    /// feasible first, then the lower objective; always if the last has no J1.
    fn beats(&self, last: &LevelReport, stage: Stage, tol_feas: f64) -> bool {
        if !self.held {
            return false;
        }
        let last_feasible = last.violation <= tol_feas;
        let (last_f, best_f) = match stage {
            Stage::Risk => (last.j1, self.j1),
            Stage::Steering => (last.j2, self.j2),
        };
        (self.feasible && !last_feasible)
            || (self.feasible == last_feasible && best_f < last_f)
            || !last.j1.is_finite()
    }
}

/// What the convergence check found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Convergence {
    /// Not converged: take a step.
    Continue,
    /// Converged by a loose (inexact) subproblem: confirm with an exact one here.
    ConfirmExact,
    /// Converged; `warm_stop` if only the warm test said so.
    Converged { warm_stop: bool },
}

impl Convergence {
    /// The termination tests (module docs) at `cur` with the step's model: stationarity
    /// `stat <= tol_kkt gscale`, `step <= tol_step`, (OCP1) the predicted decrease within
    /// `tol_j1_star eps`, (OCP2, exact) within `j2_threshold`, or (warm, exact) within
    /// `warm_threshold`.
    fn judge(
        set: &SqpSettings,
        stage: Stage,
        cur: &Point,
        model: &subproblem::StepModel,
        eps: f64,
        (j2_threshold, warm_threshold): (Option<f64>, Option<f64>),
        loose: bool,
    ) -> Convergence {
        let pred = model.predicted_decrease();
        let j1_known = stage == Stage::Risk && pred <= set.tol_j1_star * eps;
        let j2_known = !loose && j2_threshold.is_some_and(|t| pred <= t);
        let warm_known = !loose && warm_threshold.is_some_and(|t| pred <= t);
        let cold_known = model.stationarity <= set.tol_kkt * model.gradient_scale
            || model.step <= set.tol_step
            || j1_known
            || j2_known;
        if !(cur.viol <= set.tol_feas && cur.excess <= 0.0 && (cold_known || warm_known)) {
            Convergence::Continue
        } else if loose {
            Convergence::ConfirmExact
        } else {
            Convergence::Converged {
                warm_stop: warm_known && !cold_known,
            }
        }
    }
}

/// The penalties after a subproblem with multipliers `z` (rows of `rows`): `rho >= 1.1
/// ||z_eq||_inf + 1e-4`, and (OCP2) `rho_r >= 1.1 z_0 / (2 sqrt(budget)) + 1e-4`.
fn updated_penalties(
    (rho, rho_r): (f64, f64),
    z: &[f64],
    rows: &subproblem::Layout,
    budget: f64,
) -> (f64, f64) {
    let zeq = z[..rows.neq].iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let rho = rho.max(1.1 * zeq + 1e-4);
    if rows.stage != Stage::Steering {
        return (rho, rho_r);
    }
    let t = budget.max(1e-12).sqrt();
    let lam = z[rows.soc_row].abs() / (2.0 * t);
    (rho, rho_r.max(1.1 * lam + 1e-4))
}

/// The risk penalty `rho_r` raised so that an OCP2 step from an iterate over the
/// budget (by `excess > 0`) descends the merit: the cone aims `tol_feas` below the
/// budget, so restoring an excess `e` costs about `lam (e + tol_feas)` in J2 while the
/// merit only credits `rho_r e`; for `e` well below `tol_feas` the multiplier rule of
/// [`updated_penalties`] leaves the step uphill (Armijo direction clamped to 0) and the
/// line search crawls. Nocedal & Wright (18.36) with `rho = 1/2`: `rho_r >= (q'dw +
/// dw'P dw / 2) / (e / 2)`, applied only when the current `rho_r` falls short (an
/// iterate within the budget, or a step already downhill, keeps `rho_r`).
fn descent_risk_penalty(rho_r: f64, model: &subproblem::StepModel, excess: f64) -> f64 {
    let uphill = model.q_dw + 0.5 * model.dw_p_dw;
    if !(excess > 0.0 && uphill > 0.5 * rho_r * excess) {
        return rho_r;
    }
    let need = uphill / (0.5 * excess);
    if need.is_finite() {
        rho_r.max(need + 1e-4)
    } else {
        rho_r
    }
}

/// The Levenberg-Marquardt mu after an accepted step of length `alpha`: divided by 10
/// after a full step, doubled after a shortened one (within the settings' limits).
fn regularization_after_step(mu: f64, alpha: f64, set: &SqpSettings) -> f64 {
    if alpha == 1.0 {
        (mu / 10.0).max(set.regularization_min)
    } else {
        (mu * 2.0).min(set.regularization_max)
    }
}

/// Armijo's test of a trial merit against the current one along `dir` (with a
/// rounding allowance of 1e-14 of the merit).
fn armijo_accepts(trial: f64, cur: f64, alpha: f64, dir: f64, armijo: f64) -> bool {
    trial.is_finite() && trial <= cur + armijo * alpha * dir + 1e-14 * cur.abs()
}
