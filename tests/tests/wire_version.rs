//! Wire versions 2 and 3 end to end (issue #22): a cloud with point velocities and a state
//! with a desired speed reach the real planner intact and are planned; services made
//! by a process of wire version 1 are refused by the client and by the planner with an
//! error that names the service and the versions, never read as garbage.

use std::time::{Duration, Instant};

use iceoryx2::prelude::{ServiceName, ZeroCopySend};
use riskplan_client::ClientError;
use riskplan_tests::harness::{Harness, MS, WAIT, lines_of, small_cloud};
use riskplan_tests::{ego, info};
use riskplan_types::scenario::paper_case;
use riskplan_types::services::{create_node, open_or_create_services, service_name, topic};
use riskplan_types::wire::{CloudHeader, VehicleState, WIRE_VERSION};

/// The wire-1 types, as the previous release declares them.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("riskplan::LabeledPoint/1")]
struct LabeledPointV1 {
    x: f32,
    y: f32,
    class: u32,
}

#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("riskplan::VehicleState/1")]
struct VehicleStateV1 {
    version: u32,
    reserved: u32,
    sequence: u64,
    timestamp_ns: u64,
    x: f64,
    y: f64,
    phi: f64,
    v: f64,
    delta: f64,
}

#[test]
fn a_moving_cloud_and_a_desired_speed_arrive_intact_and_are_planned() {
    let s = paper_case(1).expect("case");
    let mut h = Harness::new();
    let mut c = h.client();
    h.start(&mut c, &[]);
    // A second subscriber on the points topic sees what the planner receives.
    let node = create_node("wire-v2-reader", Some(&h.config())).expect("node");
    let services = open_or_create_services(&node, &h.instance).expect("services");
    let reader = services
        .points
        .data
        .subscriber_builder()
        .create()
        .expect("subscriber");
    let mut cloud = small_cloud(&s);
    for (k, p) in cloud.iter_mut().enumerate() {
        if k % 3 == 0 {
            *p = p.with_velocity(-2.5 + k as f32 * 1e-3, 0.75);
        }
    }
    let ts = 10 * MS;
    let seq = c.publish_points(&cloud, info(&s, ts)).expect("cloud");
    let got = reader.receive().expect("receive").expect("the cloud");
    assert_eq!(
        got.payload(),
        cloud.as_slice(),
        "points and velocities intact"
    );
    assert_eq!(got.user_header().sequence, seq);
    drop(got);
    c.wait_cloud_taken(seq, WAIT).expect("taken");
    let state = VehicleState::new(1, ts, ego(&s)).with_v_ref(12.5);
    c.publish_state(&state).expect("state");
    let t = c.wait_answer(1, WAIT).expect("answer");
    assert!(
        t.plan_status().is_some_and(|st| st.is_planned()),
        "{:?}",
        t.plan_status()
    );
    assert_eq!(t.cloud_sequence, seq, "planned on the moving cloud's map");
}

/// Creates the points and state services of `instance` as a wire-1 process would.
fn old_services(h: &Harness) -> impl Sized {
    let node = create_node("wire-v1", Some(&h.config())).expect("node");
    let points = node
        .service_builder(
            &ServiceName::new(&service_name(&h.instance, topic::POINTS)).expect("name"),
        )
        .publish_subscribe::<[LabeledPointV1]>()
        .user_header::<CloudHeader>()
        .open_or_create()
        .expect("old points service");
    let state = node
        .service_builder(&ServiceName::new(&service_name(&h.instance, topic::STATE)).expect("name"))
        .publish_subscribe::<VehicleStateV1>()
        .open_or_create()
        .expect("old state service");
    (node, points, state)
}

#[test]
fn services_of_wire_version_1_are_refused_by_client_and_planner_naming_the_versions() {
    let h = Harness::new();
    let _old = old_services(&h);
    // The client.
    let Err(e) = riskplan_client::PlannerClient::connect_with_config(&h.instance, &h.config())
    else {
        panic!("a client of wire {WIRE_VERSION} must refuse wire-1 services");
    };
    let ClientError::IncompatibleVersion { service, message } = &e else {
        panic!("not IncompatibleVersion: {e:?}");
    };
    assert_eq!(
        *service,
        service_name(&h.instance, topic::STATE),
        "the first service opened"
    );
    for part in [
        &format!("wire version {WIRE_VERSION}"),
        "riskplan::VehicleState/2",
        service.as_str(),
    ] {
        assert!(message.contains(part), "{message:?} lacks {part:?}");
    }
    // The planner exits non-zero with the same explanation.
    let mut planner = h.service_command(&[]).spawn().expect("service");
    let err = lines_of(planner.stderr.take().expect("stderr"), "service");
    let start = Instant::now();
    let code = loop {
        if let Some(code) = planner.try_wait().expect("wait") {
            break code;
        }
        if start.elapsed() > WAIT {
            let _ = planner.kill();
            panic!("the planner did not refuse the old services");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let stderr: Vec<String> = err.iter().collect();
    let stderr = stderr.join("\n");
    assert!(!code.success(), "exit status {code:?}");
    assert!(
        stderr.contains(&format!("wire version {WIRE_VERSION}")) && stderr.contains(&h.instance),
        "the refusal names the version and the service: {stderr}"
    );
}
