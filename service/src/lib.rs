//! riskplan's planner library: Wang & Gerdts' risk-based path planning as numerics, one
//! planning cycle, and the daemon around it.
//!
//! The layers, each using only those above it:
//! 1. [`sys`], `validate`, `builder`: the operating system (thread scheduling, the CPU
//!    latency request), range checks and the one builder style of the settings.
//! 2. The numerics, which know nothing about IPC: [`risk_map`] (the B-spline basis, the
//!    risk map, and its non-negative least-squares fit), [`model`] (the kinematic
//!    single-track car), [`ocp`] (the discretised two-level OCP, J1 and J2) and [`sqp`]
//!    (the Gauss-Newton SQP of both levels, its QP subproblems, seeding and warm start).
//! 3. [`cycle`]: one planning cycle without IPC ([`cycle::Planner`]: validate the inputs,
//!    refit the map, shift and solve, answer every state).
//! 4. `daemon`: the only module that touches iceoryx2 (the `riskplan-service` binary;
//!    feature `daemon`).
//!
//! # Features
//! - `cli` (default): the `riskplan-service` binary, with its command line (clap), error
//!   reports (anyhow) and log output (tracing-subscriber); implies `daemon`.
//! - `daemon`: the `daemon` module, the service's iceoryx2 loop, to run the planner in a
//!   thread of your own process (`daemon::run`), without the binary's dependencies.
//! - `bench`: the raw-IPC echo of `riskplan bench` in the daemon; implies `daemon`.
//!
//! A library user who plans in-process (points -> fit -> two-level plan, see
//! `examples/offline_plan.rs`) takes `default-features = false` and links only the
//! numerics and `riskplan-types`.
//!
//! Where to extend it:
//! - a new QP backend for the SQP's subproblems: a file in `sqp/subproblem/` that
//!   implements its `Subproblem` trait (the Riccati and clarabel adapters are the
//!   examples), selected by [`sqp::SqpSettings::qp_solver`];
//! - a new fit method: a file in `risk_map/fit/` beside `fixed_point.rs`, `fista.rs` and
//!   `projected_newton.rs`, selected by [`risk_map::FitSettings::method`];
//! - a new risk term in J1: the OCP evaluates the risk through [`risk_map::RiskField`]
//!   (which [`risk_map::RiskMap`] implements), in [`ocp`]'s running cost.

#![warn(missing_docs)]

mod builder;
pub mod cycle;
#[cfg(feature = "daemon")]
pub mod daemon;
pub mod error;
#[cfg(feature = "cli")]
pub mod logging;
pub mod model;
pub mod ocp;
pub mod risk_map;
pub mod sqp;
pub mod sys;
mod validate;

pub use error::{Error, Result};
