//! What `replay`, `bench` and `soak` share: a private planning service
//! ([`spawn`]), the simulated ego that follows the planner's answers ([`sim`]), and the
//! statistics of what they measure ([`stats`]).
//!
//! Every percentile the tools print is computed by [`stats::quantile`]'s rule
//! (Hyndman & Fan type 7, linear interpolation between the closest ranks), from
//! stored samples or, in the soak, from a constant-memory histogram that follows the
//! same rule to within its bucket width ([`stats::LogHistogram`]).

pub mod sim;
pub mod spawn;
pub mod stats;
