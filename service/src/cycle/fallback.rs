//! The fallback trajectory: brake at `accel_min` (limited so the speed stays >= 0)
//! and hold the steering angle, integrated with the car model over the horizon.

use riskplan_types::wire::{MAX_NODES, Trajectory};

use super::config::PlannerConfig;
use crate::model::CarModel;

/// RK4 substeps per shooting interval of the fallback rollout.
const SUBSTEPS: usize = 4;

/// Writes the fallback from `x0` into `out` (nodes, controls, times, J2; J1 unknown
/// without a map and reported as 0). Non-finite entries of `x0` are replaced by 0, and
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
    let mut j2 = 0.0;
    for k in 0..n {
        out.t[k] = k as f64 * h;
        out.states[k] = x;
        // Brake at the limit, but no harder than needed to reach v = 0 within the interval.
        let a = v.accel_min.max(-x[3] / h).min(0.0);
        out.controls[k] = [a, hold];
        j2 += h * hold * hold;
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
    out.j1 = 0.0;
    out.j2 = j2;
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
}
