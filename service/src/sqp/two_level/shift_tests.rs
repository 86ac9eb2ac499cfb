//! Tests of the shift: the tail braked back inside the area, unchanged elsewhere.

use super::*;
use crate::sqp::tests::case;

/// Paper case 1's problem and a straight plan at constant speed from its x0 whose end
/// node lies `gap` m inside the area's bound ahead of it (the area moved to put it
/// there), as the drive objective's plans end at the area's edge.
fn plan_ending_near_the_edge(gap: f64) -> (OcpProblem, Vec<f64>) {
    let mut p = OcpProblem::from_scenario(&case(1)).unwrap();
    let w = p.rollout(&p.x0, [0.0, 0.0]);
    let end = OcpProblem::state(&w, p.intervals());
    let m = p.bounds().x[0] - p.area.x_min;
    let (dx, dy) = (end[0] - p.x0[0], end[1] - p.x0[1]);
    match (dx.abs() > dy.abs(), dx > 0.0, dy > 0.0) {
        (true, true, _) => p.area.x_max = end[0] + m + gap,
        (true, false, _) => p.area.x_min = end[0] - m - gap,
        (false, _, true) => p.area.y_max = end[1] + m + gap,
        (false, _, false) => p.area.y_min = end[1] - m - gap,
    }
    assert!(p.position_excess(&w) == 0.0, "the plan is inside the area");
    (p, w)
}

#[test]
fn a_tail_that_leaves_the_area_is_braked_back_inside_with_the_same_steering() {
    let (p, w) = plan_ending_near_the_edge(0.05);
    let (dt, tol) = (0.1, 1e-6);
    let plain = shift_w(&p, &w, dt);
    let v_end = OcpProblem::state(&w, p.intervals())[3];
    assert!(
        p.position_excess(&plain) > 0.5 * v_end * dt,
        "the held tail leaves the area by {}",
        p.position_excess(&plain)
    );
    let mut scratch = Vec::new();
    let out = shift_plan(&p, &w, dt, tol, &mut scratch);
    let e = signed_position_excess(&p, &out);
    assert!((-0.1..=0.0).contains(&e), "inside, near the edge: {e}");
    assert_eq!(out[..NX], plain[..NX], "the first node is the state at dt");
    let c = out[OcpProblem::ui(0)] - plain[OcpProblem::ui(0)];
    assert!(c < 0.0, "braked: {c}");
    for k in 0..p.intervals() {
        let (uo, up) = (OcpProblem::control(&out, k), OcpProblem::control(&plain, k));
        assert_eq!(uo[1], up[1], "steering command of interval {k}");
        assert!(
            (uo[0] - up[0] - c).abs() < 1e-12,
            "the same deceleration on interval {k}"
        );
    }
    // the braked plan is a simulation of its controls
    let mut sim = out.clone();
    p.simulate(&OcpProblem::state(&out, 0), &mut sim);
    let d = sim
        .iter()
        .zip(&out)
        .fold(0.0f64, |a, (x, y)| a.max((x - y).abs()));
    assert!(d < 1e-9, "a simulation: {d}");
}

#[test]
fn a_plan_that_stays_inside_or_was_outside_is_shifted_by_holding_its_tail() {
    let mut scratch = Vec::new();
    // far from the edge: the shifted tail stays inside
    let (p, w) = plan_ending_near_the_edge(5.0);
    let out = shift_plan(&p, &w, 0.1, 1e-6, &mut scratch);
    assert_eq!(out, shift_w(&p, &w, 0.1));
    assert_eq!(p.position_excess(&out), 0.0);
    // a plan already outside is not this shift's to repair
    let (mut p, w) = plan_ending_near_the_edge(0.05);
    p.area.y_max = p.area.y_max.min(OcpProblem::state(&w, 5)[1]);
    p.area.x_max = p.area.x_max.min(OcpProblem::state(&w, 5)[0]);
    p.area.y_min = p.area.y_min.max(OcpProblem::state(&w, 5)[1]);
    p.area.x_min = p.area.x_min.max(OcpProblem::state(&w, 5)[0]);
    assert!(p.position_excess(&w) > 0.0);
    let out = shift_plan(&p, &w, 0.1, 1e-6, &mut scratch);
    assert_eq!(out, shift_w(&p, &w, 0.1));
}

#[test]
fn a_standing_plan_is_shifted_in_place() {
    let (p, _) = plan_ending_near_the_edge(0.05);
    let mut x0 = p.x0;
    x0[3] = 0.0;
    let w = p.rollout(&x0, [0.0, 0.0]);
    let mut scratch = Vec::new();
    let out = shift_plan(&p, &w, 0.1, 1e-6, &mut scratch);
    assert_eq!(out, shift_w(&p, &w, 0.1));
    assert!(out.iter().all(|v| v.is_finite()));
    assert_eq!(OcpProblem::state(&out, p.intervals())[..2], x0[..2]);
}
