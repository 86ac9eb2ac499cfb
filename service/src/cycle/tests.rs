use super::*;

fn header(seq: u64, n: usize) -> CloudHeader {
    CloudHeader {
        version: WIRE_VERSION,
        reserved: 0,
        sequence: seq,
        timestamp_ns: 0,
        x_min: -25.0,
        x_max: 35.0,
        y_min: -5.0,
        y_max: 39.0,
        num_points: n as u64,
    }
}

fn grid_cloud() -> Vec<LabeledPoint> {
    let mut pts = Vec::new();
    for i in 0..=60 {
        for j in 0..=44 {
            let (x, y) = (-25.0 + i as f32, -5.0 + j as f32);
            let class = if (10.0..24.0).contains(&y) { 0 } else { 1 };
            pts.push(LabeledPoint { x, y, class });
        }
    }
    pts
}

fn state(seq: u64, t_ms: u64) -> VehicleState {
    VehicleState::new(
        seq,
        t_ms * 1_000_000,
        [27.0, 17.0, std::f64::consts::PI, 20.0, 0.0],
    )
}

fn planner() -> Planner {
    Planner::new(PlannerConfig::default()).expect("planner")
}

fn plan(p: &mut Planner, s: &VehicleState) -> Trajectory {
    let mut out = Trajectory::default();
    p.plan(s, Duration::from_millis(500), &mut out);
    assert!(out.is_finite());
    assert_eq!(out.state_sequence, s.sequence);
    out
}

#[test]
fn no_cloud_then_each_bad_cloud_has_its_status() {
    let mut p = planner();
    let t = plan(&mut p, &state(1, 0));
    assert_eq!(t.plan_status(), Some(PlanStatus::NoCloud));
    assert_eq!(t.num_nodes as usize, p.config().horizon.intervals + 1);

    let good = grid_cloud();
    let cases: Vec<(CloudHeader, Vec<LabeledPoint>, PlanStatus)> = vec![
        (header(1, 0), vec![], PlanStatus::EmptyCloud),
        (
            header(2, 1),
            vec![LabeledPoint {
                x: 100.0,
                y: 0.0,
                class: 0,
            }],
            PlanStatus::PointsOutsideArea,
        ),
        (
            header(3, 1),
            vec![LabeledPoint {
                x: f32::NAN,
                y: 0.0,
                class: 0,
            }],
            PlanStatus::PointsOutsideArea,
        ),
        (
            header(4, 1),
            vec![LabeledPoint {
                x: 0.0,
                y: 0.0,
                class: 99,
            }],
            PlanStatus::UnknownClass,
        ),
        (
            CloudHeader {
                x_max: f64::NAN,
                ..header(5, good.len())
            },
            good.clone(),
            PlanStatus::NonFinite,
        ),
        (
            header(6, good.len() + 1),
            good.clone(),
            PlanStatus::CloudOverCapacity,
        ),
    ];
    for (i, (h, pts, status)) in cases.into_iter().enumerate() {
        let r = p.on_cloud(&h, &pts);
        assert_eq!(r.rejected, Some(status));
        let t = plan(&mut p, &state(2 + i as u64, 10 * (i as u64 + 1)));
        assert_eq!(t.plan_status(), Some(status), "case {i}");
        assert_eq!(t.cloud_sequence, h.sequence);
    }
    let r = p.on_cloud(&header(7, good.len()), &good);
    assert_eq!(r.rejected, None);
    assert!(p.map().is_some());
}

#[test]
fn bad_states_are_answered() {
    let mut p = planner();
    let good = grid_cloud();
    assert_eq!(p.on_cloud(&header(1, good.len()), &good).rejected, None);
    let _ = plan(&mut p, &state(5, 100));
    let t = plan(&mut p, &state(4, 200));
    assert_eq!(t.plan_status(), Some(PlanStatus::StateOutOfOrder));
    let mut nan = state(6, 300);
    nan.v = f64::NAN;
    let t = plan(&mut p, &nan);
    assert_eq!(t.plan_status(), Some(PlanStatus::NonFinite));
    let t = plan(&mut p, &state(7, 10_000));
    assert_eq!(t.plan_status(), Some(PlanStatus::StaleCloud));
    let mut outside = state(8, 10_001);
    outside.x = 1000.0;
    let t = plan(&mut p, &outside);
    assert!(matches!(
        t.plan_status(),
        Some(PlanStatus::StaleCloud | PlanStatus::InvalidState)
    ));
}

#[test]
fn good_inputs_are_planned_and_the_next_cycle_is_warm() {
    let mut p = planner();
    let good = grid_cloud();
    assert_eq!(p.on_cloud(&header(1, good.len()), &good).rejected, None);
    let mut out = Trajectory::default();
    let cold = p.plan(&state(1, 0), Duration::from_secs(5), &mut out);
    assert!(cold.status.is_planned(), "{cold:?}");
    assert!(out.is_finite());
    assert_eq!(out.num_nodes as usize, p.config().horizon.intervals + 1);
    assert!(!cold.warm);
    // Advance 0.1 s along the plan: node 2 of 50 over 2.5 s.
    let x = out.states[2];
    let next = VehicleState::new(2, 100_000_000, x);
    let warm = p.plan(&next, Duration::from_secs(5), &mut out);
    assert!(warm.status.is_planned(), "{warm:?}");
    assert!(warm.warm, "{warm:?}");
    assert!(
        warm.iterations[0] + warm.iterations[1] <= cold.iterations[0] + cold.iterations[1],
        "warm {warm:?} vs cold {cold:?}"
    );
}
