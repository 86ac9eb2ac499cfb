use glam::DVec2;
use riskplan_types::scenario::Scenario;

use super::test_field::{Bump, BumpField};
use super::*;

pub(crate) fn case(n: usize) -> Scenario {
    let text = match n {
        1 => include_str!("../../../scenarios/paper-case-1.json"),
        2 => include_str!("../../../scenarios/paper-case-2.json"),
        _ => include_str!("../../../scenarios/paper-case-3.json"),
    };
    serde_json::from_str(text).expect("embedded scenario parses")
}

fn field() -> BumpField {
    BumpField {
        min: DVec2::new(-25.0, -5.0),
        max: DVec2::new(35.0, 39.0),
        bumps: vec![
            Bump {
                center: DVec2::new(20.0, 17.5),
                radius: 3.0,
                height: 20.0,
            },
            Bump {
                center: DVec2::new(14.0, 15.0),
                radius: 2.0,
                height: 40.0,
            },
        ],
    }
}

fn test_w(p: &OcpProblem) -> Vec<f64> {
    let mut w = p.rollout(&p.x0, [-3.0, 0.1]);
    // perturb so that defects are nonzero
    for (i, v) in w.iter_mut().enumerate() {
        *v += 1e-2 * ((i as f64) * 0.7).sin();
    }
    w
}

#[test]
fn linearization_matches_finite_differences() {
    let mut p = OcpProblem::from_scenario(&case(1)).unwrap();
    p.set_intervals(10).unwrap();
    let map = field();
    let w = test_w(&p);
    let mut lin = Linearization::default();
    p.linearize(&w, &map, &mut lin);
    assert!(lin.j1 > 1.0, "test point should see risk, J1 = {}", lin.j1);
    let ev = p.evaluate(&w, &map);
    assert!((ev.j1 - lin.j1).abs() < 1e-9 * lin.j1.max(1.0));
    let s = p.substeps();
    let nb = p.body_points();
    let e = 1e-6;
    for k in 0..p.intervals() {
        for c in 0..NXU {
            let i = OcpProblem::xi(k) + c;
            let (mut wp, mut wm) = (w.clone(), w.clone());
            wp[i] += e;
            wm[i] -= e;
            let (mut lp, mut lm) = (Linearization::default(), Linearization::default());
            p.linearize(&wp, &map, &mut lp);
            p.linearize(&wm, &map, &mut lm);
            for r in 0..NX {
                let fd = (lp.defects[NX * k + r] - lm.defects[NX * k + r]) / (2.0 * e);
                let an = lin.sens[k][r][c];
                assert!(
                    (fd - an).abs() < 1e-5 * (1.0 + an.abs()),
                    "defect {k},{r},{c}: {fd} vs {an}"
                );
            }
            for ri in k * s * nb..(k + 1) * s * nb {
                let fd = (lp.r[ri] - lm.r[ri]) / (2.0 * e);
                let an = lin.jr[ri][c];
                assert!(
                    (fd - an).abs() < 1e-5 * (1.0 + an.abs()),
                    "residual {ri} col {c}: {fd} vs {an}"
                );
            }
        }
    }
}

#[test]
fn quadrature_weights_and_sampling_rule() {
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let total: f64 = p.samples().iter().map(|s| s.weight).sum();
    assert!((total - p.t_final()).abs() < 1e-12);
    let hs = p.h() / p.substeps() as f64;
    assert!(p.design_speed() * hs <= 0.25 + 1e-12);
    assert_eq!(p.n_residuals(), p.samples().len() * p.body_points());
    let off = p.body_offsets();
    assert_eq!(off[0], 0.0);
    assert!((off[off.len() - 1] - 3.6).abs() < 1e-12);
    // constant integrand v^2 risk^2 = 1 integrates exactly
    let uniform = BumpField {
        min: DVec2::new(-25.0, -5.0),
        max: DVec2::new(35.0, 39.0),
        bumps: vec![Bump {
            center: DVec2::new(0.0, 0.0),
            radius: 1e6,
            height: 1.0,
        }],
    };
    let mut w = p.rollout(&p.x0, [0.0, 0.0]);
    for k in 0..=p.intervals() {
        w[OcpProblem::xi(k) + 3] = 1.0;
    }
    let j1 = p.evaluate(&w, &uniform).j1;
    assert!((j1 - p.t_final()).abs() < 1e-6, "{j1}");
}

#[test]
fn bad_problems_give_clear_errors() {
    let mut s = case(1);
    s.horizon.intervals = 0;
    let e = OcpProblem::from_scenario(&s).unwrap_err().to_string();
    assert!(e.contains("intervals"), "{e}");

    let mut s = case(1);
    s.horizon.t_final = 0.0;
    let e = OcpProblem::from_scenario(&s).unwrap_err().to_string();
    assert!(e.contains("t_final"), "{e}");
    s.horizon.t_final = f64::NAN;
    assert!(OcpProblem::from_scenario(&s).is_err());

    let mut s = case(1);
    s.vehicle.accel_min = 3.0;
    let e = OcpProblem::from_scenario(&s).unwrap_err().to_string();
    assert!(e.contains("inverted"), "{e}");
    let mut s = case(1);
    s.vehicle.steer_min = 0.5;
    assert!(
        OcpProblem::from_scenario(&s)
            .unwrap_err()
            .to_string()
            .contains("steer")
    );

    let mut s = case(1);
    s.ego.x = 100.0;
    let e = OcpProblem::from_scenario(&s).unwrap_err().to_string();
    assert!(e.contains("initial position"), "{e}");
    let mut s = case(1);
    s.ego.v = -1.0;
    assert!(
        OcpProblem::from_scenario(&s)
            .unwrap_err()
            .to_string()
            .contains("speed")
    );
    let mut s = case(1);
    s.ego.delta = 1.0;
    assert!(
        OcpProblem::from_scenario(&s)
            .unwrap_err()
            .to_string()
            .contains("steering")
    );

    let mut p = OcpProblem::from_scenario(&case(1)).unwrap();
    assert!(p.set_intervals(0).is_err());
    assert_eq!(p.intervals(), 50, "a refused setter keeps the old value");
    assert!(p.set_t_final(-1.0).is_err());
    assert!(p.set_epsilon(Some(-1.0)).is_err());
    assert!(p.set_epsilon(Some(0.01)).is_ok());
    assert_eq!(p.epsilon_for(5.0), 0.01);
    p.set_epsilon(None).unwrap();
    assert_eq!(p.epsilon_for(5000.0), 5.0);
    assert_eq!(p.epsilon_for(0.0), 1e-3);
}

#[test]
fn rollout_keeps_speed_nonnegative() {
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let w = p.rollout(&p.x0, [-10.0, 0.0]);
    for k in 0..=p.intervals() {
        assert!(OcpProblem::state(&w, k)[3] >= 0.0);
    }
    let ev = p.evaluate(&w, &field());
    assert!(ev.defect_inf < 1e-9, "{}", ev.defect_inf);
}

#[test]
fn simulate_evaluate_equals_simulate_then_evaluate() {
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let map = field();
    let x0 = [26.0, 17.3, 3.1, 18.0, 0.02];
    let mut a = test_w(&p);
    let mut b = a.clone();
    p.simulate(&x0, &mut a);
    let ev = p.evaluate(&a, &map);
    let fused = p.simulate_evaluate(&x0, &mut b, &map);
    assert_eq!(a, b, "node states");
    assert!(ev.j1 > 1e-3, "the path should see risk, J1 = {}", ev.j1);
    assert_eq!(ev.j1, fused.j1);
    assert_eq!(ev.j2, fused.j2);
    assert_eq!(ev.defect_inf, 0.0);
    assert_eq!(fused.defect_l1, 0.0);
}

#[test]
fn simulate_linearize_equals_simulate_then_linearize() {
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let map = field();
    let x0 = [26.0, 17.3, 3.1, 18.0, 0.02];
    let mut a = test_w(&p);
    let mut b = a.clone();
    p.simulate(&x0, &mut a);
    let mut la = Linearization::default();
    p.linearize(&a, &map, &mut la);
    let mut lb = Linearization::default();
    p.simulate_linearize(&x0, &mut b, &map, &mut lb);
    assert_eq!(a, b, "node states");
    assert!(la.j1 > 1e-3, "the path should see risk, J1 = {}", la.j1);
    assert_eq!(la.defects, lb.defects);
    assert!(lb.defects.iter().all(|&d| d == 0.0));
    assert_eq!(la.sens, lb.sens);
    assert_eq!(la.r, lb.r);
    assert_eq!(la.jr, lb.jr);
    assert_eq!((la.j1, la.j2), (lb.j1, lb.j2));
}

/// Up to its limit `simulate_evaluate_below` is `simulate_evaluate`, bit for bit; above
/// it (the whole J1, or a J1 reached only late in the horizon) it gives up.
#[test]
fn simulate_evaluate_below_gives_up_exactly_above_the_limit() {
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let map = field();
    let x0 = [26.0, 17.3, 3.1, 18.0, 0.02];
    let w = test_w(&p);
    let (mut a, mut b) = (w.clone(), w.clone());
    let full = p.simulate_evaluate(&x0, &mut a, &map);
    assert!(full.j1 > 1e-3, "the path should see risk, J1 = {}", full.j1);
    for limit in [f64::INFINITY, full.j1, 2.0 * full.j1] {
        b.clone_from(&w);
        let ev = p.simulate_evaluate_below(&x0, &mut b, &map, limit);
        assert_eq!(ev, Some(full), "limit {limit}");
        assert_eq!(a, b, "node states, limit {limit}");
    }
    for limit in [0.0, 0.5 * full.j1, full.j1 * (1.0 - 1e-12)] {
        b.clone_from(&w);
        let ev = p.simulate_evaluate_below(&x0, &mut b, &map, limit);
        assert_eq!(ev, None, "limit {limit} < J1 {}", full.j1);
    }
}

/// Below its limit `simulate_linearize_below` is `simulate_linearize`, bit for bit; a
/// limit under J1 (the whole J1, or a J1 only reached late in the horizon) makes it give
/// up and leave `w` as it was.
#[test]
fn simulate_linearize_below_gives_up_above_the_limit() {
    let p = OcpProblem::from_scenario(&case(1)).unwrap();
    let map = field();
    let x0 = [26.0, 17.3, 3.1, 18.0, 0.02];
    let w = test_w(&p);
    let (mut a, mut b) = (w.clone(), w.clone());
    let (mut la, mut lb) = (Linearization::default(), Linearization::default());
    p.simulate_linearize(&x0, &mut a, &map, &mut la);
    assert!(la.j1 > 1e-3, "the path should see risk, J1 = {}", la.j1);
    for limit in [f64::INFINITY, la.j1, 2.0 * la.j1] {
        b.clone_from(&w);
        assert!(p.simulate_linearize_below(&x0, &mut b, &map, &mut lb, limit));
        assert_eq!(a, b, "node states, limit {limit}");
        assert_eq!(la.defects, lb.defects);
        assert_eq!(la.sens, lb.sens);
        assert_eq!(la.r, lb.r);
        assert_eq!(la.jr, lb.jr);
        assert_eq!((la.j1, la.j2), (lb.j1, lb.j2));
    }
    for limit in [0.0, 0.5 * la.j1, la.j1 * (1.0 - 1e-9)] {
        b.clone_from(&w);
        assert!(
            !p.simulate_linearize_below(&x0, &mut b, &map, &mut lb, limit),
            "limit {limit} < J1 {}",
            la.j1
        );
        assert_eq!(b, w, "w untouched, limit {limit}");
    }
}

/// A risk map seen one point at a time (the trait's default `*_many`): the reference
/// for the batched evaluations.
struct PointByPoint<'a>(&'a crate::risk_map::RiskMap);

impl RiskField for PointByPoint<'_> {
    fn risk(&self, p: DVec2) -> f64 {
        self.0.risk(p)
    }
    fn eval(&self, p: DVec2) -> crate::risk_map::RiskEval {
        self.0.eval(p)
    }
    fn value_gradient(&self, p: DVec2) -> (f64, DVec2) {
        self.0.value_gradient(p)
    }
}

/// The trials' and linearisations' batched risk (several substeps' body points per
/// map call, four per AVX2 lane group) gives the one-point-at-a-time results bit for
/// bit, for body-point counts that fill the groups, leave remainders, and exceed a
/// trial's batch.
#[test]
fn batched_risk_evaluations_are_bit_identical_to_one_point_at_a_time() {
    use crate::risk_map::{KnotVector, RiskMap};
    let mut p = OcpProblem::from_scenario(&case(1)).unwrap();
    let a = p.area;
    let kx = KnotVector::uniform(a.x_min, a.x_max, 1.0, 4).unwrap();
    let ky = KnotVector::uniform(a.y_min, a.y_max, 1.0, 4).unwrap();
    let n = kx.num_basis() * ky.num_basis();
    let c = (0..n)
        .map(|i| (5.0 * (i as f64 * 0.37).sin()).max(0.0))
        .collect();
    let map = RiskMap::new(kx, ky, c).unwrap();
    assert!(map.has_power_form());
    let x0 = [26.0, 17.3, 3.1, 18.0, 0.02];
    for nb in [4, 3, 9, 40] {
        p.set_body_points(nb).unwrap();
        let (mut wa, mut wb) = (test_w(&p), test_w(&p));
        let ea = p.simulate_evaluate(&x0, &mut wa, &map);
        let eb = p.simulate_evaluate(&x0, &mut wb, &PointByPoint(&map));
        assert!(ea.j1 > 1e-3, "{nb} body points: J1 {}", ea.j1);
        assert_eq!(ea.j1.to_bits(), eb.j1.to_bits(), "{nb} body points");
        assert_eq!(wa, wb);
        let (mut la, mut lb) = (Linearization::default(), Linearization::default());
        p.linearize(&wa, &map, &mut la);
        p.linearize(&wa, &PointByPoint(&map), &mut lb);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&la.r), bits(&lb.r), "{nb} body points");
        assert_eq!(la.jr, lb.jr);
        assert_eq!(la.j1.to_bits(), lb.j1.to_bits());
    }
}
