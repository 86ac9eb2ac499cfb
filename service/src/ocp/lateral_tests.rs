//! The drive objective's lateral term on the OCP (issue #22 item 4): J2's gradient and
//! Gauss-Newton blocks against finite differences, the term's absence without a line,
//! and a line the plan already follows costing nothing.

use glam::DVec2;

use super::tests::case;
use super::*;

/// Paper case 1's car at `v0` m/s, heading -x from (27, 17), the drive objective.
fn problem(v0: f64) -> OcpProblem {
    let mut s = case(1);
    s.ego.v = v0;
    OcpProblem::from_scenario(&s).unwrap()
}

/// The node positions of `w`.
fn path(p: &OcpProblem, w: &[f64]) -> Vec<[f64; 2]> {
    (0..=p.intervals())
        .map(|k| {
            let x = OcpProblem::state(w, k);
            [x[0], x[1]]
        })
        .collect()
}

/// A turning line: an arc of radius 30 m left of the car's start, then straight.
fn curved_line() -> ReferenceLine {
    let mut pts: Vec<[f64; 2]> = (0..=20)
        .map(|i| {
            let a = 0.6 * i as f64 / 20.0;
            [27.0 - 30.0 * a.sin(), 18.0 - 30.0 + 30.0 * a.cos()]
        })
        .collect();
    pts.push([-20.0, -14.0]);
    ReferenceLine::new(&pts, DEFAULT_OFFSET_CAP).unwrap()
}

/// J2 with the lateral term: its gradient (the diagonal terms' plus the lateral
/// blocks') against central differences of `j2`, and each lateral block's Hessian
/// against `2 J'J` of the residual `sqrt(h w_lat) D` by finite differences.
#[test]
fn lateral_j2_gradient_and_blocks_match_finite_differences() {
    let mut p = problem(8.0);
    p.set_reference_line(Some(curved_line()));
    p.set_lateral_weight(0.7).unwrap();
    p.set_v_ref(Some(9.0)).unwrap();
    let mut w = p.rollout(&p.x0, [0.5, 0.15]);
    // off the line by up to several metres (past the cap at the end)
    for k in 0..=p.intervals() {
        w[OcpProblem::xi(k) + 1] += 0.1 * k as f64;
    }
    let mut grad = vec![0.0; p.nw()];
    for (i, _, g) in p.j2_diagonal(&w) {
        grad[i] += g;
    }
    let lateral: Vec<LateralTerm> = p.j2_lateral(&w).collect();
    assert_eq!(lateral.len(), p.intervals());
    for t in &lateral {
        let i = OcpProblem::xi(t.node);
        grad[i] += t.grad[0];
        grad[i + 1] += t.grad[1];
    }
    let step = 1e-6;
    for (i, &ge) in grad.iter().enumerate() {
        let at = |d: f64| {
            let mut v = w.clone();
            v[i] += d;
            p.j2(&v)
        };
        let g = (at(step) - at(-step)) / (2.0 * step);
        assert!(
            (g - ge).abs() <= 1e-6 * ge.abs().max(1.0),
            "w[{i}]: grad {g} vs {ge}"
        );
    }
    // the Gauss-Newton block is 2 J'J of the residual r = sqrt(h w_lat) D
    let line = p.reference_line().unwrap().clone();
    let c = (p.h() * 0.7).sqrt();
    for t in &lateral {
        let x = OcpProblem::state(&w, t.node);
        let q = DVec2::new(x[0], x[1]);
        let r = |e: DVec2| c * line.offset(q + e).0;
        let jr = [
            (r(DVec2::X * step) - r(-DVec2::X * step)) / (2.0 * step),
            (r(DVec2::Y * step) - r(-DVec2::Y * step)) / (2.0 * step),
        ];
        for a in 0..2 {
            for b in 0..2 {
                let want = 2.0 * jr[a] * jr[b];
                assert!(
                    (t.hess[a][b] - want).abs() <= 1e-6 * want.abs().max(1e-3),
                    "node {}: H[{a}][{b}] {} vs {want}",
                    t.node,
                    t.hess[a][b]
                );
            }
        }
        assert!(t.hess[0][0] >= 0.0 && t.hess[1][1] >= 0.0);
    }
}

/// No line, `w_lat = 0` or the paper's J2: no lateral term, and J2 is the one without a
/// line bit for bit.
#[test]
fn without_a_line_or_weight_j2_is_unchanged() {
    let base = problem(8.0);
    let w = base.rollout(&base.x0, [0.5, 0.15]);
    let j2 = base.j2(&w);
    assert_eq!(base.j2_lateral(&w).count(), 0);
    let mut off = base.clone();
    off.set_reference_line(Some(curved_line()));
    off.set_lateral_weight(0.0).unwrap();
    assert_eq!(off.j2(&w).to_bits(), j2.to_bits());
    assert_eq!(off.j2_lateral(&w).count(), 0);
    let mut paper = base.clone();
    paper.set_objective(J2Objective::Paper).unwrap();
    let j2_paper = paper.j2(&w);
    paper.set_reference_line(Some(curved_line()));
    assert_eq!(paper.j2(&w).to_bits(), j2_paper.to_bits());
    assert_eq!(paper.j2_lateral(&w).count(), 0);
    assert!(base.clone().set_lateral_weight(f64::NAN).is_err());
    assert!(base.clone().set_lateral_weight(-1.0).is_err());
}

/// A line along the plan adds nothing: J2 with it equals J2 without, for a straight
/// plan (the line through its start and end) and a turning one (the line through its
/// node positions: the rounded corners of a dense polyline stay within 1 mm of it).
#[test]
fn a_line_along_the_plan_costs_nothing() {
    let base = problem(8.0);
    for (u, tol) in [([0.5, 0.0], 1e-12), ([0.3, 0.1], 1e-6)] {
        let w = base.rollout(&base.x0, u);
        let nodes = path(&base, &w);
        let mut p = base.clone();
        p.set_reference_line(Some(
            ReferenceLine::new(&nodes, DEFAULT_OFFSET_CAP).unwrap(),
        ));
        let (with, without) = (p.j2(&w), base.j2(&w));
        assert!(
            (with - without).abs() <= tol * without,
            "{u:?}: J2 {with} with the line, {without} without"
        );
        // and its gradient `2 h w_lat D grad D` vanishes there (|D| <= 1 mm)
        for t in p.j2_lateral(&w) {
            let bound = 2.0 * p.h() * p.lateral_weight() * 1e-3;
            assert!(t.grad[0].abs().max(t.grad[1].abs()) <= bound, "{t:?}");
        }
    }
}

/// A scenario's `ego.reference_line` becomes the problem's line (no line: none); a
/// line the geometry cannot use is a clear error.
#[test]
fn the_scenario_line_reaches_the_problem() {
    let mut s = case(1);
    assert!(
        OcpProblem::from_scenario(&s)
            .unwrap()
            .reference_line()
            .is_none()
    );
    s.reference_line = Some(vec![[27.0, 17.0], [0.0, 17.0]]);
    let p = OcpProblem::from_scenario(&s).unwrap();
    let line = p.reference_line().expect("the scenario's line");
    assert!((line.signed_distance(DVec2::new(10.0, 18.0)).0 + 1.0).abs() < 1e-12);
    s.reference_line = Some(vec![[27.0, 17.0], [0.0, 17.0], [20.0, 17.0]]);
    let e = OcpProblem::from_scenario(&s).unwrap_err().to_string();
    assert!(e.contains("turns straight back"), "{e}");
}
