//! Clouds and the maps the states are planned on: superseded states, a burst of clouds
//! fitted in the background, the inline fit, and the cloud sent just before a state.

use super::*;

#[test]
fn every_state_is_answered_or_counted_as_superseded() {
    let _cpu = CPU.read();
    let s = paper_case(1).expect("case");
    let mut h = Harness::new(&[]);
    let mut c = h.client();
    h.start(&mut c);
    c.publish_points(&case_cloud_small(&s), info(&s, 0))
        .expect("cloud");
    // A burst: the planner is busy with the first while the others queue up.
    let n = 6u64;
    for seq in 1..=n {
        c.publish_state(&VehicleState::new(seq, seq * MS, ego(&s)))
            .expect("state");
    }
    // The answers seen (a slow reader sees only the newest of those that came since
    // its last read, so the planner's own count of cycles is the number answered).
    let mut answered = std::collections::BTreeSet::new();
    let mut after = 0;
    while !answered.contains(&n) {
        let t = c.wait_trajectory(after, WAIT).expect("a trajectory");
        assert!(t.is_finite());
        answered.insert(t.state_sequence);
        after = t.sequence;
    }
    // the status published after the last answer's cycle
    let st = c
        .wait_status(WAIT, |st| st.cycles_served >= after)
        .expect("status");
    assert_eq!(st.dropped_states, 0);
    assert!(
        answered.len() as u64 <= st.cycles_served,
        "{answered:?} {st:?}"
    );
    assert_eq!(
        st.cycles_served + st.superseded_states,
        n,
        "answered {} (seen {answered:?}), superseded {}",
        st.cycles_served,
        st.superseded_states
    );
}

/// The background fit: a burst of full-size clouds, each followed at once by a state,
/// arrives faster than the planner fits. Every state is answered without waiting for
/// the fits (planned on the newest map ready, which never goes back), every cloud is
/// accounted for (fitted or superseded, none lost), and the newest cloud's map ends up
/// in use: no newest input is lost.
#[test]
fn a_burst_of_clouds_is_fitted_in_the_background_and_ends_on_the_newest() {
    let _cpu = CPU.read();
    let s = paper_case(1).expect("case");
    let mut h = Harness::new(&[]);
    let mut c = h.client();
    h.start(&mut c);
    let first = c
        .publish_points(&case_cloud_small(&s), info(&s, 0))
        .expect("cloud");
    c.wait_cloud_taken(first, WAIT).expect("first map");
    let big = case_cloud(&s);
    let burst = 8u64;
    let mut last_cloud = first;
    let mut map_seen = first;
    for k in 1..=burst {
        let ts = k * 20 * MS;
        last_cloud = c.publish_points(&big, info(&s, ts)).expect("cloud");
        c.publish_state(&VehicleState::new(k, ts, ego(&s)))
            .expect("state");
        let t = answer(&mut c, k);
        assert!(
            statuses(&t).is_some_and(|st| st.is_planned()),
            "state {k}: {:?}",
            statuses(&t)
        );
        assert!(
            t.cloud_sequence >= map_seen && t.cloud_sequence <= last_cloud,
            "state {k} planned on cloud {} (newest ready before: {map_seen}, newest sent: \
             {last_cloud})",
            t.cloud_sequence
        );
        map_seen = t.cloud_sequence;
    }
    let st = c
        .wait_cloud_taken(last_cloud, WAIT)
        .expect("the last cloud");
    assert_eq!(
        st.map_cloud_sequence, last_cloud,
        "the newest cloud's map is in use"
    );
    assert_eq!(st.clouds_received, burst + 1);
    assert_eq!(st.clouds_finished, st.clouds_received, "none held or lost");
    assert_eq!(st.fits + st.superseded_clouds, st.clouds_received);
    assert_eq!(st.fit_in_flight, 0);
    assert!(st.last_fit_ns > 0);
    // The next state is planned on it.
    let ts = (burst + 1) * 20 * MS;
    c.publish_state(&VehicleState::new(burst + 1, ts, ego(&s)))
        .expect("state");
    assert_eq!(answer(&mut c, burst + 1).cloud_sequence, last_cloud);
}

/// `--fit-inline` (`cycle.fit_in_background = false`): the daemon fits on its own thread before it
/// takes the state, so a state published right after its cloud is planned on it.
#[test]
fn the_inline_fit_plans_each_state_on_the_cloud_before_it() {
    let _cpu = CPU.read();
    let s = paper_case(2).expect("case");
    let mut h = Harness::new(&["--fit-inline"]);
    let mut c = h.client();
    h.start(&mut c);
    for k in 1..=4u64 {
        let ts = k * 100 * MS;
        let cloud = c
            .publish_points(&case_cloud_small(&s), info(&s, ts))
            .expect("cloud");
        c.publish_state(&VehicleState::new(k, ts, ego(&s)))
            .expect("state");
        let t = answer(&mut c, k);
        assert!(statuses(&t).is_some_and(|st| st.is_planned()));
        assert_eq!(
            t.cloud_sequence, cloud,
            "state {k} planned on its own cloud"
        );
    }
}

#[test]
fn a_state_is_planned_on_the_cloud_sent_just_before_it_while_an_older_cloud_is_fitted() {
    let _cpu = CPU.read();
    let s = paper_case(2).expect("case");
    // The inline fit keeps the daemon between taking the clouds and taking the states
    // for a while: what is sent meanwhile is what a wake-up by another event races with.
    let mut h = Harness::new(&["--fit-inline"]);
    let mut c = h.client();
    h.start(&mut c);
    let big = case_cloud(&s);
    for k in 1..=6u64 {
        let ts = k * 100 * MS;
        let older = c.publish_points(&big, info(&s, ts)).expect("cloud");
        // The daemon wakes to the older cloud and fits it; then its own cloud and state.
        std::thread::sleep(Duration::from_millis(3));
        let own = c
            .publish_points(&case_cloud_small(&s), info(&s, ts + MS))
            .expect("cloud");
        c.publish_state(&VehicleState::new(k, ts + MS, ego(&s)))
            .expect("state");
        let t = answer(&mut c, k);
        assert!(statuses(&t).is_some_and(|st| st.is_planned()));
        assert_eq!(
            t.cloud_sequence, own,
            "state {k} planned on the cloud sent just before it (not {older})"
        );
    }
}
