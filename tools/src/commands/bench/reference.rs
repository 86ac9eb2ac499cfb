//! The quality of the planned answers (issue #19): each in-process cycle's plan (the
//! service's cycle, called directly) against a fully converged solve of the same
//! problem, and the clearance of every plan from the true objects.
//!
//! Before each in-process `plan`, [`riskplan_service::cycle::Planner::plan_converged`]
//! solves the same problem (same map, same state, same warm start) with as many SQP
//! iterations as a cold solve may take, no time budget and only the cold termination
//! tests (a warm stop on the predicted decrease would end it where the plan ended), and
//! leaves the planner as it was. The plan passes when `J1 <= J1_ref + eps_ref` and `J2 <= 1.05 J2_ref`. The
//! clearance (exact geometry: the car's footprint at each node and 3 points between
//! nodes against the scenario's true objects, without the clouds' wobble, at the
//! node's time) is checked for every answer, over IPC and in-process.

use riskplan_types::scenario::Scenario;
use riskplan_types::stream::TrajectorySummary;
use riskplan_types::wire::{PlanStatus, Trajectory};
use serde::Serialize;

use crate::harness::sim::plan_clearance;

/// `J2 <= J2_FACTOR * J2_ref` is the bound on the second level.
pub const J2_FACTOR: f64 = 1.05;

/// One answer against its converged reference.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct QualitySample {
    /// The first cycle of an episode (a cold solve on both sides).
    pub episode_start: bool,
    /// The plan's status, and the reference's.
    pub status: u32,
    pub status_ref: u32,
    /// The plan's J1 and J2, and the reference's J1, J2, J1* and epsilon.
    pub j1: f64,
    pub j2: f64,
    pub j1_ref: f64,
    pub j2_ref: f64,
    pub j1_star_ref: f64,
    pub eps_ref: f64,
    /// Smallest clearance (m) of the plan from the true objects.
    pub clearance: f64,
}

impl QualitySample {
    /// The comparison of `plan` with its converged reference `r`.
    pub fn of(plan: &Trajectory, r: &Trajectory, episode_start: bool) -> Self {
        Self {
            episode_start,
            status: plan.status,
            status_ref: r.status,
            j1: plan.j1,
            j2: plan.j2,
            j1_ref: r.j1,
            j2_ref: r.j2,
            j1_star_ref: r.j1_star,
            eps_ref: r.epsilon,
            clearance: f64::INFINITY,
        }
    }

    /// `(J1 - J1_ref) / eps_ref`: the plan passes the first level at <= 1.
    pub fn j1_excess(&self) -> f64 {
        (self.j1 - self.j1_ref) / self.eps_ref
    }

    /// `J2 / J2_ref` (1 when both are 0): the plan passes the second level at <= 1.05.
    pub fn j2_ratio(&self) -> f64 {
        if self.j2 == self.j2_ref {
            1.0
        } else {
            self.j2 / self.j2_ref
        }
    }

    /// Both levels within their bounds.
    pub fn passes(&self) -> bool {
        self.j1_excess() <= 1.0 && self.j2_ratio() <= J2_FACTOR
    }

    /// The reference itself converged (else the comparison says less).
    pub fn reference_converged(&self) -> bool {
        PlanStatus::from_u32(self.status_ref) == Some(PlanStatus::Ok)
    }
}

/// Smallest clearance (m) of `answer`, planned at time `start` (s) of `scenario`'s
/// stream, from the scenario's true objects (infinite for an unplanned answer).
pub fn answer_clearance(scenario: &Scenario, start: f64, answer: &TrajectorySummary) -> f64 {
    if answer.plan_status().is_some_and(|s| s.is_planned()) {
        plan_clearance(scenario, start, answer)
    } else {
        f64::INFINITY
    }
}
