//! The fallback trajectory: brake at `accel_min` (limited so the speed stays >= 0)
//! and hold the steering angle, integrated with the car model over the horizon.

use riskplan_types::wire::{MAX_NODES, Trajectory};

use super::config::PlannerConfig;
use crate::model::CarModel;

/// RK4 substeps per shooting interval of the fallback rollout.
const SUBSTEPS: usize = 4;

/// Writes the fallback from `x0` into `out` (nodes, controls, times, J2 of the
/// configured objective, with `v_ref` the initial speed as in the cycle's OCP; J1
/// unknown without a map and reported as 0). Non-finite entries of `x0` are replaced by 0, and
/// the steering angle is clamped to its bounds, so the result is always finite.
pub(super) fn write(config: &PlannerConfig, x0: &[f64; 5], out: &mut Trajectory) {
    let v = &config.vehicle;
    let model = CarModel {
        wheelbase: v.wheelbase,
        steer_latency: v.steer_latency,
    };
    let n = config.horizon.intervals.min(MAX_NODES - 1);
    let h = config.horizon.t_final / n as f64;
    let mut x = x0.map(|c| if c.is_finite() { c } else { 0.0 });
    x[3] = x[3].max(0.0);
    x[4] = x[4].clamp(v.steer_min, v.steer_max);
    let hold = x[4];
    let v_ref = x[3];
    for k in 0..n {
        out.t[k] = k as f64 * h;
        out.states[k] = x;
        // Brake at the limit, but no harder than needed to reach v = 0 within the interval.
        let a = v.accel_min.max(-x[3] / h).min(0.0);
        out.controls[k] = [a, hold];
        let mut next = model.integrate(&x, &[a, hold], h, SUBSTEPS);
        next[3] = next[3].max(0.0);
        if !next.iter().all(|c| c.is_finite()) {
            next = x;
            next[3] = 0.0;
        }
        x = next;
    }
    out.t[n] = n as f64 * h;
    out.states[n] = x;
    out.num_nodes = (n + 1) as u32;
    let speeds = out.states[1..=n].iter().map(|s| s[3]);
    let j2 = config
        .sqp
        .j2_objective()
        .of_plan(h, &out.controls[..n], speeds, v_ref);
    out.j1 = 0.0;
    // a garbage state (speeds near f64::MAX, stopped by the finite-state guard above)
    // overflows the drive J2's speed term: saturate, the output stays finite
    out.j2 = if j2.is_finite() { j2 } else { f64::MAX };
    out.j1_star = 0.0;
    out.epsilon = 0.0;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn brakes_to_rest_and_holds_steering() {
        let config = PlannerConfig::default();
        let mut out = Trajectory::default();
        write(&config, &[0.0, 0.0, 0.0, 20.0, 0.1], &mut out);
        let nodes = out.node_states();
        assert_eq!(nodes.len(), config.horizon.intervals + 1);
        assert!(out.is_finite());
        // 20 m/s at -10 m/s^2 stops after 2 s < 2.5 s.
        assert_eq!(nodes.last().map(|s| s[3]), Some(0.0));
        assert!(nodes.windows(2).all(|w| w[1][3] <= w[0][3]));
        assert!(
            out.node_controls()
                .iter()
                .all(|u| u[1] == 0.1 && u[0] >= -10.0)
        );
        let mut bad = Trajectory::default();
        write(
            &config,
            &[f64::NAN, f64::INFINITY, 0.0, -3.0, 9.0],
            &mut bad,
        );
        assert!(bad.is_finite());
        assert_eq!(bad.node_controls()[0][1], config.vehicle.steer_max);
    }

    /// The fallback reports the configured objective's J2: the paper's `sum h delta^2`,
    /// or the drive objective's terms (braking costs `w_a a^2` and the lost speed).
    #[test]
    fn reports_the_configured_objectives_j2() {
        use crate::sqp::Objective;
        let x0 = [0.0, 0.0, 0.0, 8.0, 0.05];
        let mut config = PlannerConfig::default();
        let n = config.horizon.intervals;
        let h = config.horizon.t_final / n as f64;
        config.sqp.objective = Objective::Paper;
        let mut out = Trajectory::default();
        write(&config, &x0, &mut out);
        let paper = (0..n).map(|_| h * 0.05f64.powi(2)).sum::<f64>();
        assert!(
            (out.j2 - paper).abs() <= 1e-12 * paper,
            "{} vs {paper}",
            out.j2
        );
        config.sqp.objective = Objective::Drive;
        let mut out = Trajectory::default();
        write(&config, &x0, &mut out);
        let wt = config.sqp.drive_weights();
        let nodes = out.node_states();
        let drive: f64 = out
            .node_controls()
            .iter()
            .map(|u| h * (wt.delta * u[1] * u[1] + wt.accel * u[0] * u[0]))
            .chain(
                nodes[1..]
                    .iter()
                    .map(|s| h * wt.speed * (s[3] - 8.0).powi(2)),
            )
            .sum();
        assert!(drive > paper);
        assert!(
            (out.j2 - drive).abs() <= 1e-12 * drive,
            "{} vs {drive}",
            out.j2
        );
    }
}
