//! The two baselines every scene is judged beside: straight braking at `accel_min`
//! (the speed held at 0 once reached), and constant speed and steering.

use riskplan_types::scenario::Scenario;

use super::validate::{Plan, resimulate};

/// A plan on the scenario's horizon grid from a control law `u(k, state)`, its
/// states re-simulated by the judge's own integrator.
fn rollout(s: &Scenario, law: impl Fn(&[f64; 5], f64) -> [f64; 2]) -> Plan {
    let n = s.horizon.intervals;
    let h = s.horizon.t_final / n as f64;
    let t: Vec<f64> = (0..=n).map(|k| k as f64 * h).collect();
    let e = s.ego;
    let mut x = [e.x, e.y, e.phi, e.v, e.delta];
    let mut controls = Vec::with_capacity(n);
    let mut states = vec![x];
    for k in 0..n {
        let u = law(&x, h);
        controls.push(u);
        let step = Plan {
            t: vec![t[k], t[k + 1]],
            states: vec![x],
            controls: vec![u],
        };
        x = resimulate(x, &step, &s.vehicle).1[1];
        states.push(x);
    }
    Plan {
        t,
        states,
        controls,
    }
}

/// Brake at `accel_min` with the steering commanded straight (0), never below
/// standstill: on the interval where the car stops, the deceleration that stops it
/// exactly at the node.
pub fn braking(s: &Scenario) -> Plan {
    let a_min = s.vehicle.accel_min;
    rollout(s, |x, h| [a_min.max(-x[3] / h), 0.0])
}

/// Keep the speed and the steering angle of t0.
pub fn constant(s: &Scenario) -> Plan {
    let delta = s.ego.delta;
    rollout(s, |_, _| [0.0, delta])
}
