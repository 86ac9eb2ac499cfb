//! The two-level solve of one cycle: the OCP of the configured car over the map's
//! area, warm-started from the previous solution shifted by the elapsed time.

use std::collections::BTreeMap;
use std::time::Duration;

use riskplan_types::scenario::{Area, EgoState, Horizon, SCENARIO_FORMAT, Scenario};
use riskplan_types::wire::{MAX_NODES, PlanStatus, Trajectory, stage};

use super::config::PlannerConfig;
use crate::Result;
use crate::model::idx;
use crate::ocp::{Bounds, OcpProblem, ReferenceLine, Trajectory as OcpTrajectory};
use crate::risk_map::RiskField;
use crate::sqp::{SolverSnapshot, SqpSettings, TwoLevelSolver};

/// How the solve of one cycle went.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveReport {
    /// Ok / BudgetExhausted (a planned trajectory) or why there is none.
    pub status: PlanStatus,
    /// SQP iterations of OCP1 and OCP2.
    pub iterations: [u32; 2],
    /// Time of OCP1 (ns).
    pub ocp1_ns: u64,
    /// Time of OCP2 (ns).
    pub ocp2_ns: u64,
    /// True when the solve started from the shifted previous solution.
    pub warm: bool,
    /// The solve's work, both levels: interior-point (QP) iterations, line-search
    /// trials and linearisations made (not reused).
    pub work: CycleWork,
}

/// What a cycle's solve did (both levels), for benchmarks and logs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CycleWork {
    /// Interior-point iterations of the QP subproblems.
    pub qp_iterations: u32,
    /// Line-search trial points evaluated.
    pub trials: u32,
    /// Linearisations of the OCP made (not reused).
    pub linearizations: u32,
}

impl Default for SolveReport {
    fn default() -> Self {
        Self {
            status: PlanStatus::Fallback,
            iterations: [0, 0],
            ocp1_ns: 0,
            ocp2_ns: 0,
            warm: false,
            work: CycleWork::default(),
        }
    }
}

/// A reference solve of the cycle's problem: as many SQP iterations as a cold solve may
/// take and no time budget; `Converged` also ends only by the cold termination tests,
/// `Uncapped` keeps the warm ones (what the iteration cap alone costs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Reference {
    Converged,
    #[cfg(test)]
    Uncapped,
}

impl Reference {
    /// The cycle's settings made this reference's.
    fn adjust(self, settings: &mut SqpSettings) {
        settings.warm_max_iterations = settings.max_iterations;
        settings.max_duration = None;
        if self == Reference::Converged {
            // converged by the cold tests (stationarity, step): the warm tests on the
            // predicted decrease would stop it where the plan stopped
            settings.warm_tol_j1 = 0.0;
            settings.warm_tol_j2 = 0.0;
            // and by stationarity, not by OCP2's cold J2 test either (a reference at
            // least as converged as any plan)
            settings.tol_j2 = 0.0;
            // and by the plain Gauss-Newton model: the true problem's optimum whatever
            // the plan's model (from the bench's warm starts it went deeper than the
            // scaled one in 221 of 281 cycles)
            settings.warm_ocp1_track_scale = 1.0;
        }
    }
}

/// The OCP and the two-level solver for the current area; the solver holds the
/// warm start (the previous solution, shifted each cycle).
pub(super) struct Solver {
    config: PlannerConfig,
    solver: Option<TwoLevelSolver>,
    /// Solve a reference instead of the cycle's plan (see
    /// [`super::Planner::plan_converged`]).
    pub(super) reference: Option<Reference>,
    /// Largest constraint violation accepted as "feasible" (m, rad, m/s).
    feasibility: f64,
    /// The drive objective's reference line (from the wire), also given to the solver
    /// of a new area.
    line: Option<ReferenceLine>,
}

/// The OCP of the configured car over `area` (the scenario's ego is a design state in
/// the middle of the area; each solve gets the real initial state).
pub(super) fn problem_for(config: &PlannerConfig, area: Area) -> Result<OcpProblem> {
    let risk_values: BTreeMap<String, f64> = config
        .risk
        .classes
        .iter()
        .map(|c| (c.name.clone(), c.risk))
        .collect();
    let scenario = Scenario {
        format: SCENARIO_FORMAT.into(),
        name: config.service.instance.clone(),
        description: String::new(),
        risk_values,
        area,
        roads: Vec::new(),
        ego: EgoState {
            x: 0.5 * (area.x_min + area.x_max),
            y: 0.5 * (area.y_min + area.y_max),
            phi: 0.0,
            v: config.horizon.design_speed,
            delta: 0.0,
            v_ref: None,
        },
        // the line comes from the wire ([`Solver::set_reference_line`])
        reference_line: None,
        vehicle: config.vehicle.to_vehicle(),
        horizon: Horizon {
            t_final: config.horizon.t_final,
            intervals: config.horizon.intervals,
        },
        objects: Vec::new(),
    };
    let mut problem = OcpProblem::from_scenario(&scenario)?;
    problem.set_epsilon(config.horizon.epsilon)?;
    Ok(problem)
}

impl Solver {
    pub(super) fn new(config: &PlannerConfig) -> Result<Self> {
        Ok(Self {
            config: config.clone(),
            solver: None,
            reference: None,
            feasibility: crate::sqp::USABLE_VIOLATION,
            line: None,
        })
    }

    /// A solver for a new map area (installed with [`Solver::install`]).
    pub(super) fn build(&self, area: Area) -> Result<TwoLevelSolver> {
        let mut problem = problem_for(&self.config, area)?;
        // before the solver is built: its subproblems' pattern has the line's entries
        problem.set_reference_line(self.line.clone());
        TwoLevelSolver::new(&problem, self.config.sqp.clone())
    }

    /// Sets the reference line for the next solves (`None`: none), on the solver in use
    /// and on those built for new areas. A changed line makes the next solve cold: a
    /// warm OCP2 from the plan of the old objective stops at it after one iteration
    /// (measured on paper case 1: its convergence test is met, the lateral term's
    /// gradient is small beside the rest of J2's), so the line would act only after
    /// the next cold solve. The same line again changes nothing.
    pub(super) fn set_reference_line(&mut self, line: Option<ReferenceLine>) {
        if line == self.line {
            return;
        }
        if let Some(s) = self.solver.as_mut() {
            s.set_reference_line(line.clone());
            s.reset();
        }
        self.line = line;
    }

    /// Takes a solver built for a new area (the warm start is lost).
    pub(super) fn install(&mut self, solver: TwoLevelSolver) {
        self.solver = Some(solver);
    }

    /// The warm start and settings, to return to with [`Solver::restore`].
    pub(super) fn snapshot(&self) -> Option<(SolverSnapshot, SqpSettings)> {
        self.solver
            .as_ref()
            .map(|s| (s.snapshot(), s.settings().clone()))
    }

    /// Returns to a [`Solver::snapshot`] (of the same solver).
    pub(super) fn restore(&mut self, snap: Option<(SolverSnapshot, SqpSettings)>) {
        if let (Some(s), Some((warm, settings))) = (self.solver.as_mut(), snap) {
            s.restore(&warm);
            // the settings were valid when taken
            let _ = s.set_settings(settings);
        }
    }

    /// Drops the warm start (the next solve is cold).
    pub(super) fn forget(&mut self) {
        if let Some(s) = self.solver.as_mut() {
            s.reset();
        }
    }

    /// Sets the drive objective's reference speed (m/s) for the next solves.
    pub(super) fn set_v_ref(&mut self, v_ref: f64) -> Result<()> {
        match self.solver.as_mut() {
            Some(s) => s.set_v_ref(Some(v_ref)),
            None => Ok(()),
        }
    }

    /// True when `x0` is inside the OCP's bounds.
    pub(super) fn accepts(&self, x0: &[f64; 5]) -> bool {
        self.solver
            .as_ref()
            .is_some_and(|s| s.check_initial_state(x0).is_ok())
    }

    /// Solves OCP1 then OCP2 from `x0`, warm from the previous solution shifted by `dt`
    /// (s) when there is one and `dt` is inside the horizon, within `budget`; writes
    /// the two-level trajectory (or OCP1's if OCP2 gave nothing usable) into `out`.
    pub(super) fn solve(
        &mut self,
        map: &impl RiskField,
        x0: [f64; 5],
        dt: f64,
        budget: Duration,
        out: &mut Trajectory,
    ) -> SolveReport {
        let t_final = self.config.horizon.t_final;
        let feasibility = self.feasibility;
        let Some(solver) = self.solver.as_mut() else {
            return SolveReport::default();
        };
        let bounds = solver.problem().bounds();
        let mut settings = solver.settings().clone();
        settings.max_duration = Some(budget.as_secs_f64().max(1e-4));
        if let Some(reference) = self.reference {
            reference.adjust(&mut settings);
        }
        if solver.set_settings(settings).is_err() {
            return SolveReport {
                status: PlanStatus::SolverFailed,
                ..SolveReport::default()
            };
        }
        let warm = solver.has_solution() && dt >= 0.0 && dt < t_final;
        let r = if warm {
            solver.shift(dt);
            solver.solve_warm(map, x0)
        } else {
            solver.solve(map, x0)
        };
        let res = &r.result;
        let [s1, s2] = res.status;
        let ok1 = s1.is_usable() && res.violation[0] <= feasibility;
        let ok2 = s2.is_usable() && res.violation[1] <= feasibility;
        let total_ns = (res.total_time * 1e9) as u64;
        let its = [res.iterations[0] as u32, res.iterations[1] as u32];
        // The solver reports one time for both levels: split it by iterations.
        let share = its[0] as f64 / (its[0] + its[1]).max(1) as f64;
        let ocp1_ns = (total_ns as f64 * share) as u64;
        let mut report = SolveReport {
            status: PlanStatus::SolverFailed,
            iterations: its,
            ocp1_ns,
            ocp2_ns: total_ns - ocp1_ns.min(total_ns),
            warm: res.warm,
            work: CycleWork {
                qp_iterations: res.qp_iterations as u32,
                trials: res.trials as u32,
                linearizations: res.linearizations as u32,
            },
        };
        let (traj, stage_code, converged) = if ok2 {
            (
                &r.steering,
                stage::STEERING,
                s1.is_converged() && s2.is_converged(),
            )
        } else if ok1 {
            (&r.risk, stage::RISK, false)
        } else {
            return report;
        };
        if !write_trajectory(traj, &bounds, out) {
            return report;
        }
        out.stage = stage_code;
        out.j1 = traj.j1;
        out.j2 = traj.j2;
        out.j1_star = res.j1_star;
        out.epsilon = res.epsilon;
        out.sqp_iterations_ocp1 = its[0];
        out.sqp_iterations_ocp2 = its[1];
        out.warm_start = u32::from(res.warm);
        out.seeds_solved = res.seeds_solved as u32;
        report.status = if converged {
            PlanStatus::Ok
        } else {
            PlanStatus::BudgetExhausted
        };
        out.status = report.status.code();
        report
    }
}

/// Copies an OCP trajectory into the wire type, projected onto the OCP's bounds (a
/// solution accepted as feasible may violate them by up to the feasibility tolerance,
/// 1e-3; what leaves the planner keeps them exactly); false if it does not fit or
/// holds a non-finite number.
fn write_trajectory(t: &OcpTrajectory, bounds: &Bounds, out: &mut Trajectory) -> bool {
    let n = t.states.len();
    if n == 0 || n > MAX_NODES || t.t.len() != n || t.controls.len() + 1 != n {
        return false;
    }
    out.t[..n].copy_from_slice(&t.t);
    out.states[..n].copy_from_slice(&t.states);
    out.controls[..n - 1].copy_from_slice(&t.controls);
    project(bounds, &mut out.states[..n], &mut out.controls[..n - 1]);
    out.num_nodes = n as u32;
    let scalars = [t.j1, t.j2];
    scalars.iter().all(|v| v.is_finite()) && out.is_finite()
}

/// Clamps node states (position, speed, steering angle) and controls onto `bounds`.
/// NaN stays NaN (the finiteness check after it rejects the trajectory).
fn project(bounds: &Bounds, states: &mut [[f64; 5]], controls: &mut [[f64; 2]]) {
    let clamp = |v: f64, [lo, hi]: [f64; 2]| {
        if v < lo {
            lo
        } else if v > hi {
            hi
        } else {
            v
        }
    };
    for x in states {
        x[idx::X] = clamp(x[idx::X], bounds.x);
        x[idx::Y] = clamp(x[idx::Y], bounds.y);
        x[idx::V] = clamp(x[idx::V], [bounds.v_min, f64::INFINITY]);
        x[idx::DELTA] = clamp(x[idx::DELTA], bounds.steer);
    }
    for u in controls {
        u[0] = clamp(u[0], bounds.accel);
        u[1] = clamp(u[1], bounds.steer);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bench's reference converges by the cold tests and the plain Gauss-Newton
    /// model, without cap or budget; the uncapped one keeps the cycle's termination
    /// tests.
    #[test]
    fn a_converged_reference_ends_by_the_cold_tests_only() {
        let cycle = SqpSettings {
            max_duration: Some(0.4),
            warm_ocp1_track_scale: 0.7,
            ..SqpSettings::default()
        };
        assert!(cycle.warm_tol_j1 > 0.0 && cycle.warm_tol_j2 > 0.0);
        let mut converged = cycle.clone();
        Reference::Converged.adjust(&mut converged);
        assert_eq!((converged.warm_tol_j1, converged.warm_tol_j2), (0.0, 0.0));
        assert_eq!(converged.tol_j2, 0.0);
        assert!(cycle.tol_j2 > 0.0);
        assert_eq!(converged.warm_ocp1_track_scale, 1.0);
        let mut uncapped = cycle.clone();
        Reference::Uncapped.adjust(&mut uncapped);
        assert_eq!(uncapped.warm_tol_j1, cycle.warm_tol_j1);
        assert_eq!(uncapped.warm_tol_j2, cycle.warm_tol_j2);
        for s in [&converged, &uncapped] {
            assert_eq!(s.warm_max_iterations, cycle.max_iterations);
            assert_eq!(s.max_duration, None);
            s.validate().expect("valid");
        }
    }

    #[test]
    fn published_plans_are_projected_onto_the_bounds() {
        let b = Bounds {
            accel: [-8.0, 4.0],
            steer: [-0.4, 0.4],
            x: [0.0, 10.0],
            y: [-5.0, 5.0],
            v_min: 0.0,
        };
        // What six BudgetExhausted and one Ok answer carried: a node speed of -3.1e-4
        // and a steering command of -0.4000032.
        let mut states = [
            [1.0, 0.0, 0.0, 2.0, 0.1],
            [2.0, 5.0 + 1e-4, 0.0, -3.1e-4, -0.4000032],
        ];
        let mut controls = [[-8.0 - 1e-5, -0.4000032], [f64::NAN, 0.1]];
        project(&b, &mut states, &mut controls);
        assert_eq!(states[0], [1.0, 0.0, 0.0, 2.0, 0.1], "inside: unchanged");
        assert_eq!(states[1], [2.0, 5.0, 0.0, 0.0, -0.4]);
        assert_eq!(controls[0], [-8.0, -0.4]);
        assert!(
            controls[1][0].is_nan(),
            "NaN is not hidden by the projection"
        );
    }
}
