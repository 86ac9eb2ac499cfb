//! A state whose map is still to be fitted waits for it: the real daemon binary over real
//! iceoryx2 shared memory, in its own prefix and root (never iceoryx2's defaults).

use std::time::Duration;

use riskplan_tests::harness::{Harness, MS, WAIT, wire_cloud};
use riskplan_tests::{ego, info};
use riskplan_types::cloud::PointSettings;
use riskplan_types::scenario::paper_case;
use riskplan_types::wire::VehicleState;

/// A state that no installed map serves (the newest is more than `max_cloud_age` older)
/// arrives with its own cloud while an older cloud's fit is in flight: the daemon holds
/// its cloud, and the state waits through both fits for it. Before, the state was
/// planned as soon as the older fit ended, on that cloud's map, and answered
/// `StaleCloud` (seen as a flaky `each_bad_input_gets_its_status_...` on a busy machine).
#[test]
fn a_state_waits_through_an_older_clouds_fit_for_its_own_cloud() {
    let s = paper_case(1).expect("case");
    // the paper's full cloud: its fit takes milliseconds, so the second cloud and the
    // state come while it runs
    let cloud = wire_cloud(&s, &PointSettings::default().inflate(0.9));
    let mut h = Harness::new();
    let mut c = h.client();
    // A generous budget: the wait is bounded by half of it, and a new daemon's first
    // fit alone took 95-213 ms (load 1-3) against the default's 200 ms; what is tested
    // is whom the state waits for, not how long it may.
    h.start(&mut c, &["--budget-ms", "20000"]);
    for round in 1..=5u64 {
        // 3 s apart: more than the default `max_cloud_age` (2 s)
        let (older, own) = (round * 10_000 * MS, round * 10_000 * MS + 3_000 * MS);
        c.publish_points(&cloud, info(&s, older))
            .expect("older cloud");
        // the daemon takes it and starts its fit (if it wakes later, the next cloud
        // supersedes it and the state's map is simply the next fit)
        std::thread::sleep(Duration::from_millis(3));
        let own_seq = c.publish_points(&cloud, info(&s, own)).expect("own cloud");
        c.publish_state(&VehicleState::new(round, own, ego(&s)))
            .expect("state");
        let t = c.wait_answer(round, WAIT).expect("an answer");
        assert!(
            t.plan_status().is_some_and(|st| st.is_planned()),
            "round {round}: {:?}",
            t.plan_status()
        );
        assert_eq!(
            t.cloud_sequence, own_seq,
            "round {round}: planned on its own cloud"
        );
        assert!(t.is_finite());
    }
    assert!(h.alive());
}
