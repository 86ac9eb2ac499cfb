//! riskplan's planner library. The numerics (`risk_map`, `model`, `ocp`, `sqp`)
//! know nothing about IPC; `cycle` glues them into one planning cycle; only the
//! `daemon` module touches iceoryx2.

pub mod cycle;
pub mod daemon;
pub mod error;
pub mod model;
pub mod ocp;
pub mod risk_map;
pub mod sqp;
pub mod sys;
mod validate;

pub use error::{Error, Result};
