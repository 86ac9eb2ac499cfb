//! A planned trajectory: node times, states, controls and its costs.

use crate::model::{CarModel, Control, State};

pub use riskplan_types::formats::Stage;
use riskplan_types::formats::{TRAJECTORY_FORMAT, TrajectoryFile};

/// A trajectory on the shooting grid: `N + 1` node times and states, `N` controls
/// (constant on each interval).
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// Level that produced it.
    pub stage: Stage,
    /// Node times `t_0 .. t_N` (s), starting at 0.
    pub t: Vec<f64>,
    /// States `(x, y, phi, v, delta)` at the nodes.
    pub states: Vec<State>,
    /// Controls `(a, delta_s)` per interval.
    pub controls: Vec<Control>,
    /// J1 of this trajectory (eq. 17).
    pub j1: f64,
    /// J2 of this trajectory (eq. 20).
    pub j2: f64,
}

impl Trajectory {
    /// Builds a trajectory from a decision vector `w` of an OCP with `n` intervals.
    pub fn from_w(stage: Stage, t: Vec<f64>, w: &[f64], j1: f64, j2: f64) -> Self {
        let n = t.len().saturating_sub(1);
        let states = (0..=n).map(|k| super::OcpProblem::state(w, k)).collect();
        let controls = (0..n).map(|k| super::OcpProblem::control(w, k)).collect();
        Trajectory {
            stage,
            t,
            states,
            controls,
            j1,
            j2,
        }
    }

    /// Number of shooting intervals.
    pub fn intervals(&self) -> usize {
        self.controls.len()
    }

    /// The state after driving this trajectory's controls from `x` for `dt` s (or to
    /// its end, if shorter) with `model`, 20 RK4 steps per interval, the speed kept
    /// >= 0: where a car that follows the plan for one cycle ends up.
    pub fn drive(&self, model: &CarModel, x: &State, dt: f64) -> State {
        let mut x = *x;
        let mut t = 0.0;
        for (k, u) in self.controls.iter().enumerate() {
            let len = (self.t[k + 1] - self.t[k]).min(dt - t);
            if len <= 1e-12 {
                break;
            }
            x = model.integrate(&x, u, len, 20);
            x[3] = x[3].max(0.0);
            t += len;
        }
        x
    }
}

impl Trajectory {
    /// The `risk-trajectory/1` file of this trajectory (`solver` left `null`; callers
    /// may put a serialised [`crate::sqp::SqpResult`] there). For stage `risk` the
    /// format wants `j1_star = j1` and `epsilon = 0`.
    pub fn to_file(&self, scenario: &str, j1_star: f64, epsilon: f64) -> TrajectoryFile {
        let col = |i: usize| self.states.iter().map(|x| x[i]).collect::<Vec<f64>>();
        let (j1_star, epsilon) = match self.stage {
            Stage::Risk => (self.j1, 0.0),
            Stage::Steering => (j1_star, epsilon),
        };
        TrajectoryFile {
            format: TRAJECTORY_FORMAT.to_string(),
            scenario: scenario.to_string(),
            stage: self.stage,
            t: self.t.clone(),
            x: col(0),
            y: col(1),
            phi: col(2),
            v: col(3),
            delta: col(4),
            a: self.controls.iter().map(|u| u[0]).collect(),
            delta_s: self.controls.iter().map(|u| u[1]).collect(),
            j1: self.j1,
            j2: self.j2,
            j1_star,
            epsilon,
            solver: Default::default(),
            j1_quadrature: None,
        }
    }
}
