//! The ego states the bench sends: closed loop (the ego follows the plans it gets) or
//! open loop (a fixed scripted path).
//!
//! Closed loop: the state of cycle `k + 1` is the state of cycle `k` integrated along
//! the controls of the trajectory that answered it for one cycle period (1 / frame
//! rate), with the replay's simulation ([`Driver`]: the planner's car model, RK4 in
//! substeps, speed clamped at 0, last control held past the horizon, braking without a
//! usable plan). A vehicle that follows its plan is where the planner's shifted warm
//! start expects it, so this is the workload a deployed planner sees.
//!
//! Open loop: the stream's scripted ego (constant speed, steering held,
//! [`open_loop_ego`]), whatever the planner answers: the shifted warm start is off by
//! the difference between the script and the plan.
//!
//! Both restart from the case's start state at the first frame of every episode.

use riskplan_types::scenario::{Scenario, Vehicle};
use riskplan_types::stream::TrajectorySummary;
use riskplan_types::wire::Trajectory;
use serde::Serialize;

use crate::harness::sim::{Driver, ego_array, open_loop_ego};

/// Where the ego states of the bench come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, clap::ValueEnum)]
pub enum EgoMode {
    /// The ego follows each received trajectory for one cycle period.
    #[default]
    Closed,
    /// A fixed scripted path (constant speed, steering held), ignoring the answers.
    Open,
}

/// The state `x` integrated for `period` seconds along the controls of `answer` (node
/// time 0 = now), with the replay's simulation of the planner's car model. Without a
/// usable plan (no nodes, non-finite controls) the ego brakes at `accel_min`, holding
/// its steering angle.
pub fn closed_loop_step(
    vehicle: &Vehicle,
    x: [f64; 5],
    answer: &Trajectory,
    period: f64,
) -> [f64; 5] {
    let mut driver = Driver::new(vehicle, 0.0, x);
    driver.follow(0.0, &TrajectorySummary::from_wire(answer, 0));
    driver.advance_to(period);
    driver.state()
}

/// The plan's own position (m) at node time `t` of `answer`, linearly interpolated
/// between nodes; `None` without nodes or past the horizon.
pub fn planned_position(answer: &Trajectory, t: f64) -> Option<[f64; 2]> {
    let times = answer.times();
    let states = answer.node_states();
    let k = times.partition_point(|&tk| tk <= t);
    if k == 0 || k >= times.len() {
        return None;
    }
    let (t0, t1) = (times[k - 1], times[k]);
    let f = if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 };
    let (a, b) = (states[k - 1], states[k]);
    Some([a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])])
}

/// The ego of one measurement series (the full cycles, or the in-process cycles:
/// each follows its own answers).
#[derive(Debug, Clone)]
pub struct Ego {
    mode: EgoMode,
    vehicle: Vehicle,
    start: [f64; 5],
    /// Open loop: the scripted state of each frame of an episode.
    script: Vec<[f64; 5]>,
    period: f64,
    state: [f64; 5],
    /// Where the last answer planned the ego one period after the state it answered.
    expected: Option<[f64; 2]>,
}

impl Ego {
    /// The ego of `scenario` in episodes of `frames` frames, `period` seconds apart.
    pub fn new(mode: EgoMode, scenario: &Scenario, frames: usize, period: f64) -> Self {
        let start = ego_array(&scenario.ego);
        let script = match mode {
            EgoMode::Closed => Vec::new(),
            EgoMode::Open => (0..frames)
                .map(|k| {
                    ego_array(&open_loop_ego(
                        &scenario.vehicle,
                        &scenario.ego,
                        k as f64 * period,
                    ))
                })
                .collect(),
        };
        Self {
            mode,
            vehicle: scenario.vehicle,
            start,
            script,
            period,
            state: start,
            expected: None,
        }
    }

    /// The state to send at frame `frame` of an episode (0 restarts the episode), and
    /// its *warm-start gap*: the distance (m) between this state's position and where
    /// the previous answer planned the ego to be now (NaN at an episode start or
    /// without a previous plan). The planner's shifted warm start is off by about this
    /// much: ~0 in closed loop (up to the plan's own shooting defects), the script's
    /// deviation from the plan in open loop.
    pub fn state_at(&mut self, frame: usize) -> ([f64; 5], f64) {
        if frame == 0 {
            self.state = self.start;
            self.expected = None;
        }
        let x = match self.mode {
            EgoMode::Closed => self.state,
            EgoMode::Open => self.script[frame % self.script.len().max(1)],
        };
        let gap = self
            .expected
            .map_or(f64::NAN, |p| (p[0] - x[0]).hypot(p[1] - x[1]));
        (x, gap)
    }

    /// Takes the answer to the state last sent (`x`, from [`Ego::state_at`]): closed
    /// loop, the next state follows it.
    pub fn follow(&mut self, x: [f64; 5], answer: &Trajectory) {
        self.expected = planned_position(answer, self.period);
        if self.mode == EgoMode::Closed {
            self.state = closed_loop_step(&self.vehicle, x, answer, self.period);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use riskplan_types::scenario::paper_case;
    use riskplan_types::wire::MAX_INTERVALS;

    /// A trajectory from `x0` with constant control `u` on `n` intervals of `dt`
    /// (the states are not used by the step; only node times and controls).
    fn constant_plan(x0: [f64; 5], u: [f64; 2], n: usize, dt: f64) -> Trajectory {
        assert!(n <= MAX_INTERVALS);
        let mut t = Trajectory {
            num_nodes: (n + 1) as u32,
            ..Trajectory::default()
        };
        for k in 0..=n {
            t.t[k] = k as f64 * dt;
            t.states[k] = x0;
        }
        for k in 0..n {
            t.controls[k] = u;
        }
        t
    }

    #[test]
    fn constant_acceleration_straight_gives_the_analytic_position() {
        let s = paper_case(1).expect("case 1");
        // Heading 0.3 rad, no steering: a straight line along the heading.
        let x0 = [2.0, -1.0, 0.3, 8.0, 0.0];
        let a = 1.5;
        let plan = constant_plan(x0, [a, 0.0], 50, 0.06);
        let tp = 0.1;
        let x = closed_loop_step(&s.vehicle, x0, &plan, tp);
        let dist = x0[3] * tp + 0.5 * a * tp * tp;
        assert!((x[0] - (x0[0] + dist * x0[2].cos())).abs() < 1e-9, "{x:?}");
        assert!((x[1] - (x0[1] + dist * x0[2].sin())).abs() < 1e-9, "{x:?}");
        assert!((x[2] - x0[2]).abs() < 1e-12);
        assert!((x[3] - (x0[3] + a * tp)).abs() < 1e-9);
        assert!(x[4].abs() < 1e-12);
        // The plan's own states (all x0 here) are `dist` away from where it drives.
        let p = planned_position(&plan, tp).expect("inside the horizon");
        assert_eq!(p, [x0[0], x0[1]]);
        assert!(planned_position(&plan, 100.0).is_none());
    }

    #[test]
    fn constant_steering_at_constant_speed_follows_a_circle() {
        let s = paper_case(1).expect("case 1");
        let l = s.vehicle.wheelbase;
        // Steering angle already at its command: delta stays, the path is a circle of
        // radius L / tan(delta) (kinematic bicycle at the rear axle).
        let delta: f64 = 0.1;
        let x0 = [0.0, 0.0, 0.0, 5.0, delta];
        let plan = constant_plan(x0, [0.0, delta], 10, 0.1);
        let tp = 0.4;
        let x = closed_loop_step(&s.vehicle, x0, &plan, tp);
        let r = l / delta.tan();
        let phi = x0[3] * tp / r;
        assert!((x[2] - phi).abs() < 1e-8, "{x:?}");
        assert!((x[0] - r * phi.sin()).abs() < 1e-6, "{x:?}");
        assert!((x[1] - r * (1.0 - phi.cos())).abs() < 1e-6, "{x:?}");
        assert!((x[3] - x0[3]).abs() < 1e-12);
    }

    #[test]
    fn an_empty_answer_brakes_and_episodes_restart() {
        let s = paper_case(1).expect("case 1");
        let mut ego = Ego::new(EgoMode::Closed, &s, 4, 0.1);
        let (x0, gap) = ego.state_at(0);
        assert_eq!(x0, ego_array(&s.ego));
        assert!(gap.is_nan());
        ego.follow(x0, &Trajectory::default());
        let (x1, gap) = ego.state_at(1);
        assert!(gap.is_nan(), "no plan, no gap");
        let v = (x0[3] + s.vehicle.accel_min * 0.1).max(0.0);
        assert!((x1[3] - v).abs() < 1e-9, "{x1:?}");
        // A consistent constant-speed plan: the next state is where it planned.
        let plan = constant_plan(x1, [0.0, 0.0], 10, 0.1);
        let mut p = plan;
        for k in 0..=10 {
            let d = x1[3] * k as f64 * 0.1;
            p.states[k][0] = x1[0] + d * x1[2].cos();
            p.states[k][1] = x1[1] + d * x1[2].sin();
        }
        ego.follow(x1, &p);
        let (_, gap) = ego.state_at(2);
        assert!(gap < 1e-9, "{gap}");
        assert_eq!(ego.state_at(0).0, x0);
        // Open loop ignores the answers.
        let mut open = Ego::new(EgoMode::Open, &s, 4, 0.1);
        let (a, _) = open.state_at(2);
        open.follow(a, &Trajectory::default());
        assert_eq!(open.state_at(2).0, a);
    }
}
