//! The two-level solver: seeding, OCP1, OCP2, shift and warm start.

use std::time::Instant;

use super::level::{LevelCall, LevelReport, SqpState};
use super::riccati::{Start, WarmState};
use super::{SolveStatus, SqpSettings};
use crate::Result;
use crate::model::State;
use crate::ocp::{OcpProblem, ReferenceLine, Stage, Trajectory};
use crate::risk_map::RiskField;

mod diagnose;
mod seeding;
mod shift;
mod warm;

/// Factor by which each restart of a failed OCP2 raises the Levenberg-Marquardt mu
/// (see `TwoLevelSolver::solve_ocp2`): 1e-4 -> 1e-2 -> 1 with the default
/// `regularization`, still small beside OCP2's objective curvature `2 h w`.
const RESTART_MU_FACTOR: f64 = 100.0;

/// Which start point won OCP1.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SeedInfo {
    /// Index in the seed grid (steering-major), or `usize::MAX` for a warm start.
    pub index: usize,
    /// Constant steering command of the rollout (rad).
    pub steering: f64,
    /// Constant acceleration of the rollout (m/s^2).
    pub accel: f64,
    /// When the rollout starts to steer (s; 0: from the start, straight before).
    #[serde(default)]
    pub switch_time: f64,
    /// J1 of the rollout on the map.
    pub rollout_j1: f64,
    /// True if the start point was the shifted previous solution.
    pub warm: bool,
}

/// What a two-level solve did: costs, iterations, residuals, statuses and times.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SqpResult {
    /// J1 of the steering (OCP2) trajectory.
    pub j1: f64,
    /// J2 of the steering (OCP2) trajectory.
    pub j2: f64,
    /// J1* = J1 of the risk (OCP1) trajectory.
    pub j1_star: f64,
    /// J2 of the risk (OCP1) trajectory.
    pub j2_risk: f64,
    /// eps of the risk constraint (21).
    pub epsilon: f64,
    /// SQP iterations of the winning OCP1 run and of OCP2.
    pub iterations: [usize; 2],
    /// All SQP iterations of the call (every seed's OCP1 run plus OCP2).
    pub total_iterations: usize,
    /// Seeds OCP1 was solved from.
    pub seeds_solved: usize,
    /// Last stationarity residual `||grad L||_inf` per level (-1 if no subproblem was solved).
    pub kkt: [f64; 2],
    /// Constraint violation of the returned iterate per level (-1 if unknown).
    pub violation: [f64; 2],
    /// Status per level (OCP1, OCP2).
    pub status: [SolveStatus; 2],
    /// The start point that won OCP1.
    pub seed: Option<SeedInfo>,
    /// Whether this was a warm solve that did not need to fall back to seeding.
    pub warm: bool,
    /// Seconds in the subproblem solver (clarabel: update + solve; Riccati: conversion
    /// to the stage form + solve).
    pub qp_time: f64,
    /// Interior-point iterations (of the selected subproblem solver) summed over all
    /// subproblems of the call.
    pub qp_iterations: usize,
    /// Seconds integrating with sensitivities.
    pub sens_time: f64,
    /// Seconds evaluating the risk map inside linearisations.
    pub risk_time: f64,
    /// Seconds of the whole call.
    pub total_time: f64,
    /// Times a clarabel object had to be rebuilt because an update was refused (0 with
    /// the Riccati solver).
    pub qp_rebuilds: usize,
    /// Per level (OCP1, OCP2): whether a warm termination test
    /// (`SqpSettings::warm_tol_j1` / `warm_tol_j2`) declared it converged.
    #[serde(default)]
    pub warm_stops: [bool; 2],
    /// Line-search trials (trial points simulated and evaluated) of the whole call.
    #[serde(default)]
    pub trials: usize,
    /// Linearisations (risk residuals with derivatives and sensitivities) made in the
    /// whole call; reused ones are not counted.
    #[serde(default)]
    pub linearizations: usize,
}

/// The two trajectories and the report of a solve.
#[derive(Debug, Clone, PartialEq)]
pub struct TwoLevelResult {
    /// OCP1's risk-minimal trajectory (stage `risk`).
    pub risk: Trajectory,
    /// OCP2's minimal-steering trajectory (stage `steering`).
    pub steering: Trajectory,
    /// Costs, statuses, iterations, times.
    pub result: SqpResult,
}

impl TwoLevelResult {
    /// Both trajectories as `risk-trajectory/1` files (`solver` = `null`).
    pub fn files(&self, scenario: &str) -> [riskplan_types::formats::TrajectoryFile; 2] {
        let r = &self.result;
        [
            self.risk.to_file(scenario, r.j1_star, r.epsilon),
            self.steering.to_file(scenario, r.j1_star, r.epsilon),
        ]
    }
}

/// The caller-owned two-level solver (see the module docs of [`crate::sqp`]).
#[derive(Debug)]
pub struct TwoLevelSolver {
    problem: OcpProblem,
    settings: SqpSettings,
    risk: SqpState,
    steering: SqpState,
    have_solution: bool,
    /// Scratch for the blended warm start of OCP2 (`warm.rs`).
    blend: Vec<f64>,
    /// Counts `solve`/`solve_warm` calls (the map is fixed within one call, so the
    /// levels reuse a linearisation at the same point only within it).
    epoch: u64,
}

const _: () = {
    const fn assert_send<T: Send>() {}
    assert_send::<TwoLevelSolver>();
};

/// What one solve call fixes for both levels.
struct Call<'a, M> {
    map: &'a M,
    x0: State,
    start: Instant,
    deadline: Option<Instant>,
    /// A warm solve (`solve_warm` that did not fall back to seeding).
    warm: bool,
    /// OCP2's iteration budget (and a warm OCP1's).
    iters: usize,
}

impl<M: RiskField> Call<'_, M> {
    /// The inputs of one level solve in this call.
    fn level<'c>(
        &'c self,
        problem: &'c OcpProblem,
        settings: &'c SqpSettings,
        budget: f64,
        max_iter: usize,
    ) -> LevelCall<'c, M> {
        LevelCall {
            problem,
            map: self.map,
            x0: &self.x0,
            budget,
            max_iter,
            deadline: self.deadline,
            settings,
        }
    }

    fn out_of_time(&self) -> bool {
        self.deadline.is_some_and(|d| Instant::now() >= d)
    }
}

/// OCP1's outcome: its report (with J1 and J2), the start point that won, and how many
/// seeds were solved.
struct Ocp1 {
    report: LevelReport,
    seed: Option<SeedInfo>,
    seeds_solved: usize,
}

/// Seconds in each part of a call, summed over its level solves.
#[derive(Default)]
struct Times {
    qp: f64,
    sens: f64,
    risk: f64,
}

/// Work counted over a call's level solves.
#[derive(Default)]
struct Counts {
    /// SQP iterations.
    iterations: usize,
    /// Interior-point iterations.
    qp_iterations: usize,
    /// Line-search trials.
    trials: usize,
    linearizations: usize,
}

/// Times and counts of a call.
#[derive(Default)]
struct Work {
    times: Times,
    counts: Counts,
}

impl Work {
    fn add(&mut self, r: &LevelReport) {
        self.times.qp += r.qp_time;
        self.counts.qp_iterations += r.qp_iterations;
        self.counts.trials += r.trials;
        self.counts.linearizations += r.linearizations;
        self.times.sens += r.sens_time;
        self.times.risk += r.risk_time;
        self.counts.iterations += r.iterations;
    }

    /// A linearisation made outside the levels (choosing a warm start).
    fn add_linearization(&mut self, sens: f64, risk: f64) {
        self.counts.linearizations += 1;
        self.times.sens += sens;
        self.times.risk += risk;
    }
}

impl TwoLevelSolver {
    /// A solver for `problem`; builds both levels' subproblem patterns.
    pub fn new(problem: &OcpProblem, settings: SqpSettings) -> Result<Self> {
        problem.validate()?;
        settings.validate()?;
        // J2 is the settings' (`SqpSettings::objective`, `drive_w_lat`), whatever
        // `problem` had
        let mut problem = problem.clone();
        problem.set_objective(settings.j2_objective())?;
        problem.set_lateral_weight(settings.drive_w_lat)?;
        Ok(TwoLevelSolver {
            risk: SqpState::new(&problem, Stage::Risk, &settings),
            steering: SqpState::new(&problem, Stage::Steering, &settings),
            blend: vec![0.0; problem.nw()],
            problem,
            settings,
            have_solution: false,
            epoch: 0,
        })
    }

    /// The problem.
    pub fn problem(&self) -> &OcpProblem {
        &self.problem
    }
    /// The settings.
    pub fn settings(&self) -> &SqpSettings {
        &self.settings
    }
    /// Replaces the settings (validated); the subproblems are rebuilt if their
    /// tolerances changed.
    pub fn set_settings(&mut self, settings: SqpSettings) -> Result<()> {
        settings.validate()?;
        let rebuild = settings.qp_tol != self.settings.qp_tol
            || settings.qp_max_iter != self.settings.qp_max_iter
            || settings.qp_solver != self.settings.qp_solver
            || settings.qp_warm_start != self.settings.qp_warm_start
            || settings.qp_warm_push != self.settings.qp_warm_push
            || settings.qp_warm_after_shift != self.settings.qp_warm_after_shift
            || settings.qp_warm_push_shift != self.settings.qp_warm_push_shift
            || settings.qp_shifted_warm != self.settings.qp_shifted_warm;
        self.problem.set_objective(settings.j2_objective())?;
        self.problem.set_lateral_weight(settings.drive_w_lat)?;
        self.settings = settings;
        if rebuild {
            let (w1, w2) = (self.risk.w.clone(), self.steering.w.clone());
            self.risk = SqpState::new(&self.problem, Stage::Risk, &self.settings);
            self.steering = SqpState::new(&self.problem, Stage::Steering, &self.settings);
            self.risk.w = w1;
            self.steering.w = w2;
        }
        Ok(())
    }
    /// Sets the drive objective's reference speed (m/s; `None` = the problem's initial
    /// speed) for the next solves, e.g. from each vehicle state's desired speed.
    pub fn set_v_ref(&mut self, v_ref: Option<f64>) -> Result<()> {
        self.problem.set_v_ref(v_ref)
    }
    /// Sets the drive objective's reference line (`None`: no lateral term) for the next
    /// solves. The warm start stays valid (the constraints do not change, only OCP2's
    /// objective): a line that appears or goes rebuilds the subproblems (their
    /// Hessian pattern has the lateral entries only with a line) and keeps the
    /// iterates, multipliers and warm-start state; replacing a line rebuilds nothing.
    pub fn set_reference_line(&mut self, line: Option<ReferenceLine>) {
        let toggled = line.is_some() != self.problem.reference_line().is_some();
        self.problem.set_reference_line(line);
        if toggled {
            let kept = self.snapshot();
            self.risk = SqpState::new(&self.problem, Stage::Risk, &self.settings);
            self.steering = SqpState::new(&self.problem, Stage::Steering, &self.settings);
            self.restore(&kept);
        }
    }
    /// The caller-owned state of a level.
    pub fn state(&self, stage: Stage) -> &SqpState {
        match stage {
            Stage::Risk => &self.risk,
            Stage::Steering => &self.steering,
        }
    }
    /// Whether a previous solution is stored (a warm solve is possible).
    pub fn has_solution(&self) -> bool {
        self.have_solution
    }
    /// A copy of both levels' iterates, multipliers and penalties and the Riccati
    /// subproblem solver's warm-start multipliers (not the clarabel objects), to return
    /// to with [`TwoLevelSolver::restore`].
    pub fn snapshot(&self) -> SolverSnapshot {
        SolverSnapshot {
            risk: Saved::of(&self.risk),
            steering: Saved::of(&self.steering),
            have_solution: self.have_solution,
        }
    }
    /// Returns to a snapshot taken from this solver (same problem shape; a snapshot of
    /// another shape is ignored).
    pub fn restore(&mut self, s: &SolverSnapshot) {
        if s.risk.w.len() != self.risk.w.len() {
            return;
        }
        s.risk.clone().restore(&mut self.risk);
        s.steering.clone().restore(&mut self.steering);
        self.have_solution = s.have_solution;
    }
    /// Forgets the stored solution (the next warm solve is cold).
    pub fn reset(&mut self) {
        self.have_solution = false;
    }

    /// A new solve call: linearisations of earlier calls (other maps) are not reused.
    fn new_epoch(&mut self) {
        self.epoch = self.epoch.wrapping_add(1);
        self.risk.epoch = self.epoch;
        self.steering.epoch = self.epoch;
    }

    fn deadline(&self, start: Instant) -> Option<Instant> {
        self.settings
            .max_duration
            .map(|d| start + std::time::Duration::from_secs_f64(d))
    }

    /// Cold two-level solve from `x0`: seeding, OCP1 from the best seeds, OCP2.
    pub fn solve(&mut self, map: &impl RiskField, x0: [f64; 5]) -> TwoLevelResult {
        let start = Instant::now();
        if let Some(r) = self.reject_input(map, &x0, start) {
            return r;
        }
        let call = Call {
            map,
            x0: sanitize_state(x0),
            start,
            deadline: self.deadline(start),
            warm: false,
            iters: self.settings.max_iterations,
        };
        let mut work = Work::default();
        self.new_epoch();
        self.risk.warm = false;
        self.risk.steering_start_j1 = None;
        self.steering.warm = false;
        self.risk.simulated_from = None;
        self.steering.simulated_from = None;
        let Some(ocp1) = self.seeded_ocp1(&call, &mut work) else {
            return self.fallback(map, &call.x0, start, SolveStatus::NumericalFailure);
        };
        self.steering.start_from(&self.risk);
        self.steering.reset(&self.settings);
        self.finish(&call, ocp1, work)
    }

    /// OCP2 after OCP1, then the result of the call.
    fn finish<M: RiskField>(
        &mut self,
        call: &Call<'_, M>,
        ocp1: Ocp1,
        mut work: Work,
    ) -> TwoLevelResult {
        let start = self.ocp2_start_copy(call);
        let rep2 = self.solve_ocp2(call, &ocp1.report, &mut work);
        if let Some(w) = start {
            self.trace_ocp2_path(call, &w, &ocp1.report, rep2.as_ref());
        }
        self.result(call, &ocp1, rep2, work)
    }

    /// OCP2 from the steering state's start point, to the budget J1* + eps of OCP1's
    /// report (None if the time is up).
    ///
    /// OCP2 is never infeasible: OCP1's solution meets the budget (`J1 = J1* <= J1* +
    /// eps`), so its subproblem has the feasible step `dw = 0`, and a subproblem
    /// reported infeasible (or failed) is a numerical failure, not a property of the
    /// problem. Measured on the CommonRoad cut-in scene (free road, J1* = 1e-20, the
    /// ego braked to a stop): the Riccati factorisation of OCP2's first subproblem
    /// failed. So an OCP2 that ends unusably restarts from OCP1's solution (a warm one
    /// first as it is, since its start was the shifted plan), then with the
    /// Levenberg-Marquardt mu raised by [`RESTART_MU_FACTOR`] per attempt (a better
    /// conditioned subproblem; the step it takes is still checked by the merit line
    /// search on the true problem). If every attempt fails, OCP2 returns OCP1's solution
    /// with `NumericalFailure`: a feasible plan, and a status that says the solver, not
    /// the problem, failed.
    fn solve_ocp2<M: RiskField>(
        &mut self,
        call: &Call<'_, M>,
        rep1: &LevelReport,
        work: &mut Work,
    ) -> Option<LevelReport> {
        let budget = rep1.j1 + self.problem.epsilon_for(rep1.j1);
        if call.out_of_time() {
            return None;
        }
        let level = call.level(&self.problem, &self.settings, budget, call.iters);
        let mut rep = self.steering.solve(&level);
        let factors: &[f64] = if call.warm {
            &[
                1.0,
                RESTART_MU_FACTOR,
                RESTART_MU_FACTOR * RESTART_MU_FACTOR,
            ]
        } else {
            &[RESTART_MU_FACTOR, RESTART_MU_FACTOR * RESTART_MU_FACTOR]
        };
        for &f in factors {
            if rep.status.is_usable() || call.out_of_time() {
                break;
            }
            tracing::debug!(
                "OCP2 {:?}: restart from the OCP1 solution with mu x {f:e}",
                rep.status
            );
            work.add(&rep);
            self.steering.start_from(&self.risk);
            self.steering.reset(&self.settings);
            self.steering.regularization =
                (self.settings.regularization * f).min(self.settings.regularization_max);
            rep = self.steering.solve(&level);
        }
        if rep.status.is_usable() {
            return Some(rep);
        }
        // nothing better found: OCP1's solution, feasible for OCP2, with a status that
        // names the solver's failure (never "infeasible": a feasible point is known)
        work.add(&rep);
        self.steering.start_from(&self.risk);
        // (its work is counted above: the report carries none) at OCP1's point, with
        // OCP1's costs (no NaN: the report is published)
        Some(LevelReport {
            status: SolveStatus::NumericalFailure,
            violation: rep1.violation,
            j1: rep1.j1,
            j2: rep1.j2,
            ..LevelReport::start()
        })
    }

    /// The trajectories and report of a call from both levels' reports (`rep2` None:
    /// OCP2 did not run and returns OCP1's plan).
    fn result<M: RiskField>(
        &mut self,
        call: &Call<'_, M>,
        ocp1: &Ocp1,
        rep2: Option<LevelReport>,
        mut work: Work,
    ) -> TwoLevelResult {
        let rep1 = &ocp1.report;
        let j1_star = rep1.j1;
        let epsilon = self.problem.epsilon_for(j1_star);
        let (status2, it2, kkt2, viol2, ev2) = match &rep2 {
            Some(r) => {
                work.add(r);
                let c = with_costs(&self.problem, *r, &self.steering.w, call.map);
                (r.status, r.iterations, r.kkt, r.violation, c)
            }
            None => {
                self.steering.w.clone_from(&self.risk.w);
                (SolveStatus::NotRun, 0, f64::NAN, rep1.violation, *rep1)
            }
        };
        self.have_solution = true;
        if let Some(r2) = &rep2 {
            self.log_summary(call, rep1, r2);
        }
        let t = self.problem.node_times();
        let (times, counts) = (&work.times, &work.counts);
        let result = SqpResult {
            j1: ev2.j1,
            j2: ev2.j2,
            j1_star,
            j2_risk: rep1.j2,
            epsilon,
            iterations: [rep1.iterations, it2],
            total_iterations: counts.iterations,
            seeds_solved: ocp1.seeds_solved,
            kkt: [finite_or(rep1.kkt, -1.0), finite_or(kkt2, -1.0)],
            violation: [finite_or(rep1.violation, -1.0), finite_or(viol2, -1.0)],
            status: [rep1.status, status2],
            seed: ocp1.seed,
            warm: call.warm,
            qp_time: times.qp,
            qp_iterations: counts.qp_iterations,
            sens_time: times.sens,
            risk_time: times.risk,
            total_time: call.start.elapsed().as_secs_f64(),
            qp_rebuilds: self.risk.subproblem.rebuilds() + self.steering.subproblem.rebuilds(),
            warm_stops: [rep1.warm_stop, rep2.as_ref().is_some_and(|r| r.warm_stop)],
            trials: counts.trials,
            linearizations: counts.linearizations,
        };
        TwoLevelResult {
            risk: Trajectory::from_w(Stage::Risk, t.clone(), &self.risk.w, rep1.j1, rep1.j2),
            steering: Trajectory::from_w(Stage::Steering, t, &self.steering.w, ev2.j1, ev2.j2),
            result,
        }
    }

    fn log_summary<M>(&self, call: &Call<'_, M>, rep1: &LevelReport, rep2: &LevelReport) {
        let l = |r: &LevelReport| {
            format!(
                "{:?} its {} ipm {} trials {} lin {} qp {:.3} sens {:.3} risk {:.3}",
                r.status,
                r.iterations,
                r.qp_iterations,
                r.trials,
                r.linearizations,
                r.qp_time * 1e3,
                r.sens_time * 1e3,
                r.risk_time * 1e3
            )
        };
        tracing::debug!(
            "cycle summary: warm {} total {:.3} ms | OCP1 {} | OCP2 {} | refinements so far {}",
            call.warm,
            call.start.elapsed().as_secs_f64() * 1e3,
            l(rep1),
            l(rep2),
            self.risk.subproblem.refinements() + self.steering.subproblem.refinements()
        );
    }

    /// A non-finite initial state gets the fallback plan and status `InvalidInput`.
    fn reject_input(
        &mut self,
        map: &impl RiskField,
        x0: &State,
        start: Instant,
    ) -> Option<TwoLevelResult> {
        if x0.iter().all(|v| v.is_finite()) {
            None
        } else {
            Some(self.fallback(map, &sanitize_state(*x0), start, SolveStatus::InvalidInput))
        }
    }

    /// Fallback plan: brake at the limit and hold the steering angle.
    fn fallback(
        &mut self,
        map: &impl RiskField,
        x0: &State,
        start: Instant,
        status: SolveStatus,
    ) -> TwoLevelResult {
        let p = &self.problem;
        let b = p.bounds();
        let w = p.rollout(
            x0,
            [p.vehicle.accel_min, x0[4].clamp(b.steer[0], b.steer[1])],
        );
        let t = p.node_times();
        let ev = p.evaluate(&w, map);
        let (j1, j2) = (ev.j1, ev.j2);
        let result = SqpResult {
            j1,
            j2,
            j1_star: j1,
            j2_risk: j2,
            epsilon: p.epsilon_for(j1),
            iterations: [0, 0],
            total_iterations: 0,
            seeds_solved: 0,
            kkt: [-1.0, -1.0],
            violation: [-1.0, -1.0],
            status: [status, SolveStatus::NotRun],
            seed: None,
            warm: false,
            qp_time: 0.0,
            qp_iterations: 0,
            sens_time: 0.0,
            risk_time: 0.0,
            total_time: start.elapsed().as_secs_f64(),
            qp_rebuilds: 0,
            warm_stops: [false; 2],
            trials: 0,
            linearizations: 0,
        };
        self.have_solution = false;
        TwoLevelResult {
            risk: Trajectory::from_w(Stage::Risk, t.clone(), &w, j1, j2),
            steering: Trajectory::from_w(Stage::Steering, t, &w, j1, j2),
            result,
        }
    }

    /// Checks that an initial state is inside the bounds, with a clear error.
    pub fn check_initial_state(&self, x0: &State) -> Result<()> {
        self.problem.check_initial_state(x0)
    }
}

/// Both levels' iterates, multipliers and penalties (see [`TwoLevelSolver::snapshot`]).
#[derive(Debug, Clone)]
pub struct SolverSnapshot {
    risk: Saved,
    steering: Saved,
    have_solution: bool,
}

/// A level's iterate, multipliers, penalties and regularisation, and the Riccati
/// solver's warm-start multipliers (not the clarabel object).
#[derive(Debug, Clone)]
struct Saved {
    w: Vec<f64>,
    z: Vec<f64>,
    penalty: f64,
    risk_penalty: f64,
    regularization: f64,
    ipm: (WarmState, Start),
}

impl Saved {
    fn of(s: &SqpState) -> Self {
        Saved {
            w: s.w.clone(),
            z: s.z.clone(),
            penalty: s.penalty,
            risk_penalty: s.risk_penalty,
            regularization: s.regularization,
            ipm: s.subproblem.warm_state(),
        }
    }
    fn restore(self, s: &mut SqpState) {
        s.w = self.w;
        s.z = self.z;
        s.penalty = self.penalty;
        s.risk_penalty = self.risk_penalty;
        s.regularization = self.regularization;
        s.subproblem.set_warm_state(&self.ipm);
    }
}

/// `rep` with J1 and J2 of the iterate `w` it returned: a level solve reports them
/// (from the linearisation or the accepted line-search trial at `w`); only a level that
/// ended before its first evaluation needs them evaluated here.
fn with_costs(p: &OcpProblem, rep: LevelReport, w: &[f64], map: &impl RiskField) -> LevelReport {
    if rep.j1.is_finite() && rep.j2.is_finite() {
        return rep;
    }
    let ev = p.evaluate(w, map);
    LevelReport {
        j1: ev.j1,
        j2: ev.j2,
        ..rep
    }
}

fn finite_or(v: f64, d: f64) -> f64 {
    if v.is_finite() { v } else { d }
}

fn sanitize_state(mut x: State) -> State {
    for v in x.iter_mut() {
        if !v.is_finite() {
            *v = 0.0;
        }
    }
    x[3] = x[3].max(0.0);
    x
}

/// OCP1 run `a` beats `b`: converged first, then lower J1, ties (1e-9 + 1e-6 J1) by J2.
/// True if `a` is the better OCP1 run: converged first, then feasible (an iterate
/// outside the area reads a risk of about 0 there, so its J1 says nothing), then the
/// lower J1, ties broken by J2.
fn better(a: &LevelReport, b: &LevelReport) -> bool {
    let (ca, cb) = (a.status.is_converged(), b.status.is_converged());
    if ca != cb {
        return ca;
    }
    let feasible = |r: &LevelReport| (0.0..=super::USABLE_VIOLATION).contains(&r.violation);
    let (fa, fb) = (feasible(a), feasible(b));
    if fa != fb {
        return fa;
    }
    let tol = 1e-9 + 1e-6 * a.j1.abs().max(b.j1.abs());
    if (a.j1 - b.j1).abs() <= tol {
        a.j2 < b.j2
    } else {
        a.j1 < b.j1
    }
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod drive_tests;
