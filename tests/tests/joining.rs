//! Clients that join a running, idle planner: the real daemon binary over real iceoryx2
//! shared memory, each test in its own prefix and root (never iceoryx2's defaults).
//!
//! iceoryx2 hands a publisher's history (the planner's last trajectory and status) to
//! a new subscriber only when the publisher updates its connections; an idle planner
//! sends nothing, so it does that when a client says hello (`PlannerClient::connect`
//! does) and, for subscribers that do not, at least once per
//! `services::CONNECTIONS_PERIOD`.

use std::time::{Duration, Instant};

use riskplan_tests::harness::{Harness, WAIT, assert_accounted, served};
use riskplan_types::scenario::paper_case;
use riskplan_types::services::{CONNECTIONS_PERIOD, create_node, open_or_create_services};

/// How soon a joining client must see the planner (issue #18).
const JOIN: Duration = Duration::from_millis(100);

#[test]
fn clients_joining_an_idle_planner_get_its_status_and_last_trajectory_at_once() {
    let s = paper_case(1).expect("case");
    let mut h = Harness::new();
    let mut c = h.client();
    let (pid, _) = h.start(&mut c, &[]);

    // Before any trajectory: a new client gets the status.
    std::thread::sleep(Duration::from_millis(1500));
    let mut early = h.client();
    let st = early
        .wait_for_service(JOIN)
        .expect("the idle planner's status within 100 ms");
    assert_eq!(st.pid, u64::from(pid));
    assert!(early.latest_trajectory().is_none(), "none published yet");

    let last = served(&mut c, &s, 1);
    // Idle for several seconds (longer than the connections period), then 20 clients
    // join one after another, each a new process-local node and set of ports.
    std::thread::sleep(3 * CONNECTIONS_PERIOD);
    for i in 0..20 {
        let start = Instant::now();
        let mut joiner = h.client();
        let st = joiner
            .wait_for_service(JOIN)
            .unwrap_or_else(|e| panic!("client {i}: no status within 100 ms: {e}"));
        assert_eq!(st.pid, u64::from(pid), "client {i}");
        assert_eq!(st.cycles_served, 1, "client {i}: the current status");
        let t = loop {
            if let Some(t) = joiner.latest_trajectory() {
                break *t;
            }
            assert!(
                start.elapsed() < JOIN,
                "client {i}: no trajectory within 100 ms"
            );
            std::thread::sleep(Duration::from_millis(1));
        };
        assert_eq!(t.sequence, last.sequence, "client {i}: the last trajectory");
        assert_eq!(t.state_sequence, 1);
        assert_eq!(t.states, last.states, "client {i}: intact");
        drop(joiner);
        std::thread::sleep(Duration::from_millis(100));
    }
    let st = c
        .wait_status(WAIT, |st| st.cycles_served >= 1)
        .expect("status");
    assert_accounted(&st);
    assert!(h.alive());
}

#[test]
fn a_subscriber_that_says_no_hello_gets_the_status_within_the_connections_period() {
    let mut h = Harness::new();
    let mut c = h.client();
    let (pid, _) = h.start(&mut c, &[]);
    std::thread::sleep(Duration::from_millis(500));
    // A bare iceoryx2 subscriber, as another team's code would open it.
    let node = create_node("joining-test-bare", Some(&h.config())).expect("node");
    let services = open_or_create_services(&node, &h.instance).expect("services");
    let subscriber = services
        .status
        .data
        .subscriber_builder()
        .create()
        .expect("subscriber");
    let start = Instant::now();
    let status = loop {
        if let Some(sample) = subscriber.receive().expect("receive") {
            break *sample.payload();
        }
        assert!(
            start.elapsed() < 3 * CONNECTIONS_PERIOD,
            "no status after {:?}",
            start.elapsed()
        );
        std::thread::sleep(Duration::from_millis(5));
    };
    assert_eq!(status.pid, u64::from(pid));
    assert!(h.alive());
}
