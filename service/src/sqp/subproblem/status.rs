//! How a subproblem solve ended: the one status both backends report (a leaf module,
//! so the clarabel wrapper `sqp/qp.rs` can name it without importing the trait's module).

/// How a subproblem solve ended (both backends).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum SubproblemStatus {
    /// Solved, or solved to the backend's reduced "almost solved" tolerances: usable.
    Solved,
    /// Primal or dual infeasible (most likely the quadratic risk budget cannot be met).
    Infeasible,
    /// Anything else: non-finite numbers, a lost factorisation, iterations, no progress.
    Failed,
}
