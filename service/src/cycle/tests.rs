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
            pts.push(LabeledPoint {
                x,
                y,
                class,
                vx: 0.0,
                vy: 0.0,
            });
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
                vx: 0.0,
                vy: 0.0,
            }],
            PlanStatus::PointsOutsideArea,
        ),
        (
            header(3, 1),
            vec![LabeledPoint {
                x: f32::NAN,
                y: 0.0,
                class: 0,
                vx: 0.0,
                vy: 0.0,
            }],
            PlanStatus::PointsOutsideArea,
        ),
        (
            header(4, 1),
            vec![LabeledPoint {
                x: 0.0,
                y: 0.0,
                class: 99,
                vx: 0.0,
                vy: 0.0,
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
    let t = plan(&mut p, &state(6, 50));
    assert_eq!(t.plan_status(), Some(PlanStatus::StateOutOfOrder));
    let t = plan(&mut p, &state(7, 100));
    assert_eq!(
        t.plan_status(),
        Some(PlanStatus::StateOutOfOrder),
        "duplicate"
    );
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

fn planned(t: &Trajectory) -> bool {
    t.plan_status().is_some_and(|s| s.is_planned())
}

/// A plan, then `bad` (a bad state at +1 ms), then the plan's node 1 (+50 ms): that
/// one is planned warm from the first plan, as if the bad state never came.
fn bad_state_changes_nothing(p: &mut Planner, first: &Trajectory, bad: VehicleState) -> PlanStatus {
    let t = plan(p, &bad);
    let status = t.plan_status().expect("known status");
    assert!(!status.is_planned(), "{bad:?} was planned");
    assert_eq!(t.stage, stage::FALLBACK);
    let ts = first.state_timestamp_ns;
    let next = VehicleState::new(first.state_sequence + 2, ts + 50_000_000, first.states[1]);
    let t = plan(p, &next);
    assert!(planned(&t), "after {bad:?}: {:?}", t.plan_status());
    assert_eq!(t.warm_start, 1, "after {bad:?} the warm start is kept");
    status
}

#[test]
fn rejected_states_do_not_touch_the_reference_or_the_warm_start() {
    let mut p = planner();
    let good = grid_cloud();
    assert_eq!(p.on_cloud(&header(1, good.len()), &good).rejected, None);
    let mut t = plan(&mut p, &state(1, 0));
    assert!(planned(&t));
    type Case = (&'static str, fn(&mut VehicleState), PlanStatus);
    let cases: Vec<Case> = vec![
        ("v < -tolerance", |s| s.v = -1.0, PlanStatus::InvalidState),
        ("v huge", |s| s.v = 1e6, PlanStatus::InvalidState),
        ("phi huge", |s| s.phi = 1e300, PlanStatus::InvalidState),
        ("delta > max", |s| s.delta = 0.5, PlanStatus::InvalidState),
        ("x outside", |s| s.x = 1e300, PlanStatus::InvalidState),
        ("y -inf", |s| s.y = f64::NEG_INFINITY, PlanStatus::NonFinite),
        (
            "version 1 (old)",
            |s| s.version = 1,
            PlanStatus::VersionMismatch,
        ),
        ("v_ref NaN", |s| s.v_ref = f64::NAN, PlanStatus::NonFinite),
        ("v_ref huge", |s| s.v_ref = 1e6, PlanStatus::InvalidState),
        (
            "far future",
            |s| s.timestamp_ns = u64::MAX,
            PlanStatus::StaleCloud,
        ),
        (
            "time back",
            |s| s.timestamp_ns = 0,
            PlanStatus::StateOutOfOrder,
        ),
    ];
    for (what, edit, expected) in cases {
        let mut bad = VehicleState::new(
            t.state_sequence + 1,
            t.state_timestamp_ns + 1_000_000,
            t.states[0],
        );
        edit(&mut bad);
        let got = bad_state_changes_nothing(&mut p, &t, bad);
        assert_eq!(got, expected, "{what}");
        t = p_last(&mut p);
    }
}

/// Replans the last planned state (the timer path) to get its trajectory.
fn p_last(p: &mut Planner) -> Trajectory {
    let mut out = Trajectory::default();
    let r = p
        .replan(Duration::from_millis(500), &mut out)
        .expect("a last state");
    assert!(r.status.is_planned(), "{r:?}");
    out
}

#[test]
fn the_timer_plans_a_state_that_came_before_the_first_map() {
    let mut p = planner();
    let budget = Duration::from_millis(500);
    let mut out = Trajectory::default();
    assert!(p.replan(budget, &mut out).is_none(), "nothing to plan yet");
    let t = plan(&mut p, &state(1, 0));
    assert_eq!(t.plan_status(), Some(PlanStatus::NoCloud));
    // A rejected first cloud: the next state gets its status, and waits too.
    assert!(p.on_cloud(&header(1, 0), &[]).rejected.is_some());
    let t = plan(&mut p, &state(2, 100));
    assert_eq!(t.plan_status(), Some(PlanStatus::EmptyCloud));
    let good = grid_cloud();
    assert_eq!(p.on_cloud(&header(2, good.len()), &good).rejected, None);
    let r = p.replan(budget, &mut out).expect("the state that waited");
    assert!(r.status.is_planned(), "{r:?}");
    assert_eq!(out.state_sequence, 2);
    assert!(out.is_finite());
    assert_eq!(p.last_planned_state().map(|s| s.sequence), Some(2));
}

#[test]
fn a_rejected_cloud_is_reported_once_and_keeps_the_map() {
    let mut p = planner();
    let good = grid_cloud();
    let mut h = header(10, good.len());
    h.timestamp_ns = 1_000_000_000;
    assert_eq!(p.on_cloud(&h, &good).rejected, None);
    let fits = p.fits();
    let t = plan(&mut p, &state(1, 1000));
    assert!(planned(&t));
    let mut bad = h;
    bad.sequence = 11;
    bad.timestamp_ns += 1;
    bad.x_min = 36.0; // inverted
    assert_eq!(
        p.on_cloud(&bad, &good).rejected,
        Some(PlanStatus::InvalidArea)
    );
    // Reordered / duplicate delivery: not newer than the map's cloud.
    assert_eq!(p.on_cloud(&h, &good).rejected, Some(PlanStatus::StaleCloud));
    assert_eq!(p.fits(), fits);
    assert_eq!(p.map_sequence(), Some(10));
    let r = plan(&mut p, &state(2, 1001));
    assert_eq!(r.plan_status(), Some(PlanStatus::StaleCloud));
    assert_eq!(r.cloud_sequence, 10);
    let t2 = plan(&mut p, &VehicleState::new(3, 1_050_000_000, t.states[1]));
    assert!(planned(&t2), "{:?}", t2.plan_status());
    assert_eq!(t2.cloud_sequence, 10);
    assert_eq!(t2.warm_start, 1);
    // A restarted publisher (sequence 1, newer time) is taken.
    let mut again = h;
    again.sequence = 1;
    again.timestamp_ns = 1_060_000_000;
    assert_eq!(p.on_cloud(&again, &good).rejected, None);
    assert_eq!(p.map_sequence(), Some(1));
}

#[test]
fn corrupt_future_timestamps_cannot_lock_the_planner() {
    let mut p = planner();
    let good = grid_cloud();
    let mut future = header(1, good.len());
    future.timestamp_ns = u64::MAX - 1;
    assert_eq!(p.on_cloud(&future, &good).rejected, None);
    let t = plan(&mut p, &state(1, 100));
    assert_eq!(t.plan_status(), Some(PlanStatus::StaleCloud));
    // A state from the same future is planned on the future map...
    let t = plan(
        &mut p,
        &VehicleState::new(2, u64::MAX - 1, state(0, 0).as_array()),
    );
    assert!(planned(&t));
    // ...but a cloud with a sane time is taken (much older than the suspect map) and
    // resets the reference, so sane states are planned again.
    let mut sane = header(2, good.len());
    sane.timestamp_ns = 200_000_000;
    assert_eq!(p.on_cloud(&sane, &good).rejected, None);
    let t = plan(&mut p, &state(3, 300));
    assert!(planned(&t), "{:?}", t.plan_status());
}

#[test]
fn a_cloud_stamped_long_before_the_map_is_rejected_and_the_map_kept() {
    let mut p = planner();
    let good = grid_cloud();
    let mut h = header(10, good.len());
    h.timestamp_ns = 10_000_000_000;
    assert_eq!(p.on_cloud(&h, &good).rejected, None);
    let t = plan(&mut p, &state(1, 10_050));
    assert!(planned(&t), "{:?}", t.plan_status());
    let fits = p.fits();
    // Stamped at 0, and 3 s before the map (more than max_cloud_age, 2 s): both are
    // rejected, each answered once, and the map stays.
    for (seq, ts, state_seq, state_ms) in [(11, 0, 2, 10_100), (12, 7_000_000_000, 4, 10_200)] {
        let mut old = h;
        old.sequence = seq;
        old.timestamp_ns = ts;
        assert_eq!(
            p.on_cloud(&old, &good).rejected,
            Some(PlanStatus::StaleCloud)
        );
        assert_eq!(p.map_sequence(), Some(10));
        assert_eq!(p.fits(), fits);
        let r = plan(&mut p, &state(state_seq, state_ms));
        assert_eq!(r.plan_status(), Some(PlanStatus::StaleCloud));
        assert_eq!(r.cloud_sequence, seq);
        let t = plan(&mut p, &state(state_seq + 1, state_ms + 50));
        assert!(planned(&t), "{:?}", t.plan_status());
        assert_eq!(t.cloud_sequence, 10, "planned on the map kept");
    }
}

#[test]
fn slightly_negative_speed_is_standstill_and_sequences_may_restart() {
    let mut p = planner();
    let good = grid_cloud();
    assert_eq!(p.on_cloud(&header(1, good.len()), &good).rejected, None);
    let mut s = state(100, 0);
    s.v = -0.05;
    let t = plan(&mut p, &s);
    assert!(planned(&t), "{:?}", t.plan_status());
    assert_eq!(t.states[0][3], 0.0);
    // The publisher restarted: sequence 1 again, newer time.
    let t = plan(&mut p, &state(1, 100));
    assert!(planned(&t), "{:?}", t.plan_status());
}

#[test]
fn huge_and_tiny_areas_and_reserved_fields() {
    let p = planner();
    let pts = [LabeledPoint {
        x: 0.0,
        y: 0.0,
        class: 0,
        vx: 0.0,
        vy: 0.0,
    }];
    let check = |x_min: f64, x_max: f64| {
        let h = CloudHeader {
            x_min,
            x_max,
            y_min: -1.0,
            y_max: 1.0,
            ..header(1, 1)
        };
        p.validate_cloud(&h, &pts)
    };
    assert_eq!(check(-1e300, 1e300), Err(PlanStatus::InvalidArea));
    assert_eq!(check(-f64::MAX, f64::MAX), Err(PlanStatus::InvalidArea));
    assert_eq!(check(1e39, 1e39 + 1e30), Err(PlanStatus::InvalidArea));
    assert_eq!(check(0.0, 0.0), Err(PlanStatus::InvalidArea));
    assert_eq!(check(-0.0, 0.0), Err(PlanStatus::InvalidArea));
    assert_eq!(check(-1.0, f64::INFINITY), Err(PlanStatus::NonFinite));
    assert!(check(-1e-6, 1e-6).is_ok());
    let h = CloudHeader {
        reserved: 7,
        ..header(1, 1)
    };
    assert!(p.validate_cloud(&h, &pts).is_ok(), "reserved is ignored");
    let h = CloudHeader {
        num_points: 0,
        ..header(1, 1)
    };
    assert_eq!(
        p.validate_cloud(&h, &pts),
        Err(PlanStatus::CloudOverCapacity)
    );
    let edge = [LabeledPoint {
        x: -25.0,
        y: 39.0,
        class: 5,
        vx: 0.0,
        vy: 0.0,
    }];
    assert!(
        p.validate_cloud(&header(1, 1), &edge).is_ok(),
        "boundary is inside"
    );
    let big = [LabeledPoint {
        x: f32::MAX,
        y: 0.0,
        class: 0,
        vx: 0.0,
        vy: 0.0,
    }];
    assert_eq!(
        p.validate_cloud(&header(1, 1), &big),
        Err(PlanStatus::PointsOutsideArea)
    );
}

#[test]
fn a_tiny_area_is_answered_without_panic() {
    let mut p = planner();
    let h = CloudHeader {
        x_min: -1e-6,
        x_max: 1e-6,
        y_min: -1e-6,
        y_max: 1e-6,
        ..header(1, 1)
    };
    let pts = [LabeledPoint {
        x: 0.0,
        y: 0.0,
        class: 0,
        vx: 0.0,
        vy: 0.0,
    }];
    let r = p.on_cloud(&h, &pts);
    let t = plan(&mut p, &VehicleState::new(1, 0, [0.0; 5]));
    let st = t.plan_status().expect("status");
    assert!(!st.is_planned(), "{r:?} {st:?}");
}

/// The same cloud with the road band moved by `dy` (m): another map.
fn moved_cloud(dy: f32) -> Vec<LabeledPoint> {
    let mut pts = grid_cloud();
    for p in &mut pts {
        p.class = if (10.0 + dy..24.0 + dy).contains(&p.y) {
            0
        } else {
            1
        };
    }
    pts
}

#[test]
fn a_background_fit_gives_the_inline_fit_and_states_meanwhile_use_the_old_map() {
    let config = PlannerConfig::default();
    let (first, second) = (grid_cloud(), moved_cloud(2.0));
    let h1 = header(1, first.len());
    let h2 = CloudHeader {
        timestamp_ns: 50_000_000,
        ..header(2, second.len())
    };
    // Reference: both clouds fitted inline.
    let mut inline = Planner::new(config.clone()).expect("planner");
    assert_eq!(inline.on_cloud(&h1, &first).rejected, None);
    assert_eq!(inline.on_cloud(&h2, &second).rejected, None);

    let mut p = Planner::new(config.clone()).expect("planner");
    let mut bg = background::BackgroundFitter::spawn(&config, || (0, 0)).expect("fit thread");
    let mut fit_in_background = |p: &mut Planner, h: &CloudHeader, pts: &[LabeledPoint]| {
        let spare = p.take_spare();
        // SAFETY: a Vec's buffer does not move when the Vec is moved.
        unsafe { bg.submit(*h, p.map_timestamp(), pts.to_vec(), spare) }.expect("idle");
        assert!(bg.is_busy());
        // SAFETY: as above.
        let refused = unsafe { bg.submit(*h, None, Vec::new(), None) };
        assert!(refused.is_err(), "one cloud at a time");
        let plan_meanwhile = plan(p, &state(h.sequence, 100 * h.sequence));
        let (outcome, owner) = bg
            .take_timeout(Duration::from_secs(30))
            .expect("alive")
            .expect("fitted");
        assert_eq!(owner, pts, "the points come back untouched");
        assert!(!bg.is_busy());
        assert_eq!(p.apply_background(outcome, &owner).rejected, None);
        plan_meanwhile
    };
    let t = fit_in_background(&mut p, &h1, &first);
    assert_eq!(
        t.plan_status(),
        Some(PlanStatus::NoCloud),
        "no map while fitting"
    );
    let before = p.map().expect("map").coefficients().to_vec();
    let t = fit_in_background(&mut p, &h2, &second);
    // The state planned during the second fit used the first map.
    assert!(t.plan_status().is_some_and(|s| s.is_planned()));
    assert_eq!(t.cloud_sequence, 1);
    assert_eq!(p.map_sequence(), Some(2));
    let t = plan(&mut p, &state(3, 300));
    assert_eq!(t.cloud_sequence, 2);
    // Same warm start (cloud 1's coefficients) -> the same fit as inline.
    let (a, b) = (p.map().expect("map"), inline.map().expect("map"));
    let diff = a
        .coefficients()
        .iter()
        .zip(b.coefficients())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(diff < 1e-9, "background and inline fits differ by {diff}");
    assert_ne!(a.coefficients(), &before[..], "the new map is installed");
}

/// The fit thread applies `cycle.fit_priority` before its first fit: SCHED_BATCH at
/// nice 10 by default (`low`: it never preempts the cycle on waking), SCHED_IDLE for
/// `idle` (a waking cycle preempts it at once), the process's own for `normal`; none
/// needs a privilege.
#[test]
fn the_fit_thread_runs_at_its_configured_priority() {
    let cloud = grid_cloud();
    for (priority, policy, nice) in [
        (None, libc::SCHED_BATCH, Some(10)),
        (Some(FitPriority::Idle), libc::SCHED_IDLE, None),
        (Some(FitPriority::Normal), libc::SCHED_OTHER, None),
    ] {
        let mut config = PlannerConfig::default();
        if let Some(p) = priority {
            config.cycle.fit_priority = p;
        }
        let mut bg = background::BackgroundFitter::spawn(&config, || (0, 0)).expect("fit thread");
        // SAFETY: a Vec's buffer does not move when the Vec is moved.
        unsafe { bg.submit(header(1, cloud.len()), None, cloud.clone(), None) }.expect("idle");
        let (outcome, _) = bg
            .take_timeout(Duration::from_secs(60))
            .expect("alive")
            .expect("fitted");
        assert!(outcome.fit.is_ok(), "{priority:?}: the cloud is fitted");
        let tid = bg.thread_id().expect("the fit thread has started");
        // SAFETY: queries the scheduling of a live thread of this process.
        let got = unsafe { libc::sched_getscheduler(tid) };
        assert_eq!(
            got, policy,
            "{priority:?}: scheduling policy of the fit thread"
        );
        if let Some(want) = nice {
            // SAFETY: getpriority of a thread id (Linux), 0 = this thread.
            let (n, own) = unsafe {
                (
                    libc::getpriority(libc::PRIO_PROCESS, tid as libc::id_t),
                    libc::getpriority(libc::PRIO_PROCESS, 0),
                )
            };
            // A test run at a higher nice cannot lower it for the fit thread.
            assert_eq!(
                n,
                want.max(own),
                "{priority:?}: nice value of the fit thread"
            );
        }
    }
}

#[test]
fn a_background_rejection_keeps_the_map_and_is_reported_once() {
    let config = PlannerConfig::default();
    let mut p = Planner::new(config.clone()).expect("planner");
    let good = grid_cloud();
    assert_eq!(p.on_cloud(&header(1, good.len()), &good).rejected, None);
    let before = p.map().expect("map").coefficients().to_vec();
    let mut bg = background::BackgroundFitter::spawn(&config, || (0, 0)).expect("fit thread");
    let mut bad = good.clone();
    bad[7].x = f32::NAN;
    let h = CloudHeader {
        timestamp_ns: 50_000_000,
        ..header(2, bad.len())
    };
    // SAFETY: a Vec's buffer does not move when the Vec is moved.
    unsafe { bg.submit(h, p.map_timestamp(), bad, p.take_spare()) }.expect("idle");
    let (outcome, bad) = bg
        .take_timeout(Duration::from_secs(30))
        .expect("alive")
        .expect("validated");
    assert_eq!(
        p.apply_background(outcome, &bad).rejected,
        Some(PlanStatus::PointsOutsideArea)
    );
    assert_eq!(p.map().expect("map").coefficients(), &before[..]);
    let t = plan(&mut p, &state(1, 100));
    assert_eq!(t.plan_status(), Some(PlanStatus::PointsOutsideArea));
    assert_eq!(t.cloud_sequence, 2);
    let t = plan(&mut p, &state(2, 200));
    assert!(t.plan_status().is_some_and(|s| s.is_planned()));
    assert_eq!(t.cloud_sequence, 1, "planned on the last good map");
}

#[test]
fn needs_map_until_a_fresh_map_is_in_use() {
    let mut p = planner();
    assert!(p.needs_map(&state(1, 0)));
    let good = grid_cloud();
    assert_eq!(p.on_cloud(&header(1, good.len()), &good).rejected, None);
    assert!(!p.needs_map(&state(1, 100)));
    let too_late = p.config().cycle.max_cloud_age_ms as u64 + 1;
    assert!(p.needs_map(&state(2, too_late)), "a stale map is no map");
}

#[test]
fn a_refit_is_written_into_the_map_it_replaces_and_swapped_in() {
    use crate::risk_map::RiskField;
    let mut p = planner();
    let clouds = [grid_cloud(), moved_cloud(2.0), moved_cloud(-2.0)];
    let mut replaced = Vec::new();
    for (i, pts) in clouds.iter().enumerate() {
        let h = CloudHeader {
            timestamp_ns: 50_000_000 * i as u64,
            ..header(i as u64 + 1, pts.len())
        };
        if let Some(m) = p.map() {
            replaced.push(m.coefficients().to_vec());
        }
        assert_eq!(p.on_cloud(&h, pts).rejected, None, "cloud {i}");
        let map = p.map().expect("map");
        assert!(map.has_power_form(), "the fit builds the evaluation tables");
        // The map in use evaluates its own coefficients (its tables were refilled).
        let fresh = RiskMap::new(
            map.knots_x().clone(),
            map.knots_y().clone(),
            map.coefficients().to_vec(),
        )
        .expect("map");
        for (x, y) in [(-20.0, 12.0), (5.0, 9.5), (20.0, 17.5), (33.3, 23.9)] {
            let q = glam::DVec2::new(x, y);
            assert!(
                (map.risk(q) - fresh.risk(q)).abs() < 1e-12,
                "cloud {i} at {q}"
            );
        }
    }
    // After a refit the planner keeps the map it replaced (the previous cloud's), and
    // the next refit is written into that one.
    let spare = p.take_spare().expect("a spare map after a refit");
    assert_eq!(spare.coefficients(), &replaced[1][..]);
    assert_ne!(spare.coefficients(), p.map().expect("map").coefficients());
}

/// Paper case 1's cloud at spacing `spacing` (m), labelled by the default risk table.
fn case1_cloud(spacing: f64) -> (CloudHeader, Vec<LabeledPoint>) {
    case1_cloud_seeded(spacing, None)
}

/// [`case1_cloud`] with the points' jitter seed `seed` (None: the default).
fn case1_cloud_seeded(spacing: f64, seed: Option<u64>) -> (CloudHeader, Vec<LabeledPoint>) {
    use riskplan_types::cloud::{PointSettings, generate_points};
    let s = riskplan_types::scenario::paper_case(1).expect("case 1");
    let table = PlannerConfig::default().risk;
    let mut settings = PointSettings::default()
        .spacing(spacing)
        .inflate(0.5 * s.vehicle.width);
    if let Some(seed) = seed {
        settings = settings.seed(seed);
    }
    let cloud = generate_points(&s, &settings).expect("points");
    let points: Vec<LabeledPoint> = cloud
        .points
        .iter()
        .map(|p| LabeledPoint {
            x: p.pos.x as f32,
            y: p.pos.y as f32,
            class: table
                .id_of(cloud.class_name(p).expect("class"))
                .expect("class in the table"),
            vx: 0.0,
            vy: 0.0,
        })
        .collect();
    let h = CloudHeader {
        version: WIRE_VERSION,
        reserved: 0,
        sequence: 1,
        timestamp_ns: 0,
        x_min: s.area.x_min,
        x_max: s.area.x_max,
        y_min: s.area.y_min,
        y_max: s.area.y_max,
        num_points: points.len() as u64,
    };
    (h, points)
}

/// Issue #18: on paper case 1's cloud, this valid state (near the area's east edge,
/// heading towards it, steering hard left) was answered `SolverFailed` 3 times out of
/// 3. Every seed but full braking on full lock leaves the area; the infeasible seeds
/// read a risk of ~0 outside the map, and the seed comparison preferred that J1 to the
/// feasible seed. The state and its neighbours are planned wherever braking at the
/// limit on full lock stays inside the bounds.
#[test]
fn states_heading_for_the_area_edge_are_planned_when_a_braking_plan_exists() {
    let (h, pts) = case1_cloud(0.5);
    let mut p = planner();
    assert_eq!(p.on_cloud(&h, &pts).rejected, None);
    let problem = solve::problem_for(p.config(), p.area.expect("area")).expect("problem");
    let b = problem.bounds();
    let (mut checked, mut seq) = (0, 0);
    for dx in [-0.5, 0.0, 0.5] {
        for dphi in [-0.1, 0.0, 0.1] {
            for dv in [-1.0, 0.0, 1.0] {
                for delta in [0.3, 0.39, 0.4] {
                    let x = [28.159 + dx, 18.699, 0.633 + dphi, 8.678 + dv, delta];
                    let lock = problem.rollout(&x, [b.accel[0], b.steer[1]]);
                    if problem.position_excess(&lock) > 0.0 {
                        continue; // no plan inside the bounds is known
                    }
                    checked += 1;
                    seq += 1;
                    // A fresh planner per state: the report was on a fresh one.
                    let mut p = planner();
                    assert_eq!(p.on_cloud(&h, &pts).rejected, None);
                    let t = plan(&mut p, &VehicleState::new(seq, 1_000_000, x));
                    assert!(planned(&t), "{x:?}: {:?}", t.plan_status());
                }
            }
        }
    }
    assert!(checked >= 40, "only {checked} of 81 neighbours checked");
}

/// The ego after 0.1 s along `t` (node 2 at h = 0.05 s), as the next state.
fn followed(t: &Trajectory, seq: u64, t_ms: u64) -> VehicleState {
    VehicleState::new(seq, t_ms * 1_000_000, t.node_states()[2])
}

#[test]
fn a_converged_reference_solve_leaves_the_next_plan_unchanged() {
    let mut cloud = grid_cloud();
    // a car-sized object on the lane ahead, so that the plans steer and brake
    for p in cloud
        .iter_mut()
        .filter(|p| (8.0..=13.0).contains(&p.x) && (15.0..=19.0).contains(&p.y))
    {
        p.class = 2;
    }
    let run = |reference: bool| {
        let mut p = planner();
        p.on_cloud(&header(1, cloud.len()), &cloud);
        let mut s = state(1, 0);
        let mut outs = Vec::new();
        for k in 0..5u64 {
            if reference {
                let mut r = Trajectory::default();
                p.plan_converged(&s, &mut r);
                assert!(planned(&r), "{:?}", r.plan_status());
                assert!(r.j1 <= r.j1_star + r.epsilon * (1.0 + 1e-9));
            }
            let t = plan(&mut p, &s);
            assert!(planned(&t), "{:?}", t.plan_status());
            s = followed(&t, k + 2, 100 * (k + 1));
            outs.push(t);
        }
        outs
    };
    let (plain, with_reference) = (run(false), run(true));
    for (k, (a, b)) in plain.iter().zip(&with_reference).enumerate() {
        assert_eq!(a.node_states(), b.node_states(), "cycle {k}");
        assert_eq!(a.node_controls(), b.node_controls(), "cycle {k}");
        assert_eq!(
            (a.j1.to_bits(), a.j2.to_bits()),
            (b.j1.to_bits(), b.j2.to_bits())
        );
        assert_eq!(a.status, b.status);
        assert_eq!(a.sqp_iterations_ocp2, b.sqp_iterations_ocp2, "cycle {k}");
    }
}

/// Issue #19: at the defaults, the warm iteration cap costs a warm cycle's plan
/// nothing: it is `Ok` and as good as the solve of the same problem without the cap and
/// the time budget (the same termination tests: `Planner::plan_uncapped`). A closed
/// loop on paper case 1 with a new cloud every cycle (a new jitter of the points, so a
/// new map). These cycles take 9-18 OCP2 iterations; with the earlier warm cap of 10 per
/// level, half of such cycles in the latency bench ended `BudgetExhausted` with J2 up
/// to 10x the uncapped one. (The first, cold, solve has its own cap and is not
/// checked.) Against a solve converged by the cold tests alone the warm tests'
/// shortcut shows: `riskplan bench` reports that distribution.
#[test]
fn warm_plans_at_the_defaults_are_ok_and_as_good_as_without_the_iteration_cap() {
    let ego = riskplan_types::scenario::paper_case(1).expect("case 1").ego;
    let mut p = planner();
    let mut s = VehicleState::new(1, 0, [ego.x, ego.y, ego.phi, ego.v, ego.delta]);
    for k in 0..8u64 {
        let (mut h, pts) = case1_cloud_seeded(0.5, Some(1 + k));
        h.sequence = 1 + k;
        h.timestamp_ns = 100_000_000 * k;
        assert_eq!(p.on_cloud(&h, &pts).rejected, None);
        let mut r = Trajectory::default();
        if k > 0 {
            p.plan_uncapped(&s, &mut r);
        }
        let t = plan(&mut p, &s);
        if k > 0 {
            assert_eq!(t.plan_status(), Some(PlanStatus::Ok), "cycle {k}");
            assert!(
                t.j1 <= r.j1 + r.epsilon,
                "cycle {k}: J1 {} vs {}",
                t.j1,
                r.j1
            );
            assert!(t.j2 <= 1.05 * r.j2, "cycle {k}: J2 {} vs {}", t.j2, r.j2);
        }
        s = followed(&t, k + 2, 100 * (k + 1));
    }
}
