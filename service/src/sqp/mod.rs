//! Gauss-Newton SQP for the paper's two-level OCP. The subproblems are solved by a
//! structure-exploiting Riccati interior-point method (`riccati`, the default) or by
//! clarabel (`SqpSettings::qp_solver`).
//!
//! The entry point is [`TwoLevelSolver`]: a caller-owned solver (OpEn style) that holds
//! the iterate, multipliers, penalties and the subproblem solvers' workspaces of both
//! levels, built once per problem shape and updated in place across iterations and
//! cycles (the Riccati solver warm-starts each subproblem from the previous one's
//! multipliers, shifted with `shift`).
//!
//! - [`TwoLevelSolver::solve`] (cold): scores rollouts of constant steering x braking
//!   profiles by their J1 on the map, runs `seed_max_iterations` OCP1 iterations from each
//!   of the best `seeds_to_solve`, continues the best (converged first, then feasible, then
//!   lowest J1, ties broken by J2) to convergence, then solves OCP2 from it. The result names the
//!   winning seed.
//! - [`TwoLevelSolver::shift`] moves both stored solutions forward by `dt`;
//!   [`TwoLevelSolver::solve_warm`] starts OCP1 and OCP2 from them (no seeding unless
//!   the warm OCP1 fails). OCP1 starts from whichever shifted plan has the lower J1 from
//!   the new x0 (the car drives the OCP2 plan, so x0 lies on it); OCP2 from the shifted
//!   OCP2 plan if it meets the new budget J1* + eps, else from the new OCP1 solution.
//!
//! See [`level`] for the SQP iteration (its steps, the regularisation, the merit function
//! and the termination test) and [`subproblem`] for the subproblems and the solvers
//! behind the [`subproblem::Subproblem`] trait.

mod level;
mod qp;
mod riccati;
mod settings;
mod subproblem;
mod two_level;

pub use crate::ocp::{DriveWeights, Objective};
pub use level::{LevelReport, SqpState};
pub use settings::{QpSolverKind, SqpSettings, SqpSettingsBuilder};
pub use two_level::{SeedInfo, SolverSnapshot, SqpResult, TwoLevelResult, TwoLevelSolver};

/// Largest constraint violation (m, m/s, rad) of an iterate that counts as feasible
/// when seeds are compared and when a plan is published (the cycle projects what it
/// publishes onto the bounds).
pub const USABLE_VIOLATION: f64 = 1e-3;

/// How the solve of one level ended. A failed solve is a status, not an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveStatus {
    /// KKT stationarity and constraint violation below their tolerances.
    Converged,
    /// The iteration budget ran out; the best iterate is returned.
    MaxIterations,
    /// `max_duration` ran out; the best (feasible if any) iterate is returned.
    TimeLimit,
    /// The subproblem solver reported the subproblem infeasible.
    InfeasibleSubproblem,
    /// The subproblem solver failed, or the line search found no acceptable step.
    NumericalFailure,
    /// The initial state was not usable (not finite); a fallback trajectory is returned.
    InvalidInput,
    /// The level was not run (e.g. OCP2 after a time-out in OCP1).
    NotRun,
}

impl SolveStatus {
    /// Converged.
    pub fn is_converged(self) -> bool {
        self == SolveStatus::Converged
    }
    /// Whether the returned iterate came from a run that ended regularly (converged or
    /// out of budget), i.e. it is a usable plan.
    pub fn is_usable(self) -> bool {
        matches!(
            self,
            SolveStatus::Converged | SolveStatus::MaxIterations | SolveStatus::TimeLimit
        )
    }
}

#[cfg(test)]
pub(crate) mod tests;

#[cfg(test)]
pub(crate) mod paper_tests;

#[cfg(test)]
mod lateral_tests;
