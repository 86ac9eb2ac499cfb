//! Fault tests of `riskplan-service` and `riskplan-client`: real processes (the daemon
//! binary, the `riskplan-fault-client` helper binary, this test), real iceoryx2 shared
//! memory, SIGKILL.
//!
//! Every test has its own iceoryx2 prefix (`rpf<pid>x<n>_`) and root directory
//! (a unique temporary directory, `tempfile`), never iceoryx2's defaults; what it leaves under
//! `/dev/shm/<prefix>*` and the root is removed when it ends. Each test checks the
//! accounting of the planner's status: every state that reached the planner was
//! answered or counted (`states_received == cycles_served - timer_cycles +
//! superseded_states + failed_cycles`), and states that never reached it are counted
//! as dropped (sequence gaps per publisher).
//!
//! The daemon binary: `RISKPLAN_SERVICE_BIN`, else the one next to this test's
//! directory (built by `cargo test --workspace`), else built once with
//! `$CARGO build --release -p riskplan-service --bin riskplan-service`.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use iceoryx2::prelude::PortFactory;
use riskplan_client::ClientError;
use riskplan_tests::harness::{
    Harness, MS, WAIT, assert_accounted, lines_of, numbers, served, shm_files, small_cloud,
    wait_line,
};
use riskplan_tests::{ego, info};
use riskplan_types::scenario::paper_case;
use riskplan_types::services::{create_node, open_or_create_services, qos};
use riskplan_types::wire::VehicleState;

/// Starts `riskplan-fault-client` in `h`'s namespace; returns its index in `others` and its stdout.
fn fault_client(
    h: &mut Harness,
    first_seq: u64,
    hold_loan_after: u64,
) -> (usize, Receiver<String>) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_riskplan-fault-client"))
        .args(["--instance", &h.instance])
        .args(["--prefix", &h.prefix])
        .args(["--root", &h.root])
        .args(["--first-seq", &first_seq.to_string()])
        .args(["--hold-loan-after", &hold_loan_after.to_string()])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawning riskplan-fault-client");
    let out = lines_of(child.stdout.take().expect("stdout"), "fault-client");
    h.others.push(child);
    (h.others.len() - 1, out)
}

/// For a daemon whose first state comes with (or right after) its first cloud: it waits
/// up to half the budget for that cloud's fit before it answers `NoCloud`, and a cold
/// fit beside the other tests' daemons on two cores can take 200 ms (half the default).
const FIRST_FIT: &[&str] = &["--budget-ms", "5000"];

/// The two tests with the most processes (and a long cold solve) take turns, so that
/// the two cores are not shared by four planners and clients at once.
static HEAVY: Mutex<()> = Mutex::new(());

#[test]
fn killed_clients_mid_publish_are_cleaned_up_and_a_new_client_is_served() {
    let _heavy = HEAVY.lock();
    let s = paper_case(1).expect("case");
    let mut h = Harness::new();
    let mut c = h.client();
    h.start(&mut c, FIRST_FIT);

    // 1: a client streaming clouds (loaned and copied) and states, killed right after
    // a send, i.e. in the middle of its publish loop.
    let (i1, out1) = fault_client(&mut h, 1, 0);
    let mut seen1 = Vec::new();
    wait_line(&out1, &mut seen1, |l| l.starts_with("ANSWERED 3")).expect("fault client 1 streams");
    wait_line(&out1, &mut seen1, |l| l.starts_with("SENT-STATE")).expect("a send");
    h.kill_other(i1, &out1, &mut seen1);
    let states1 = numbers(&seen1, "SENT-STATE ");
    let last1 = *states1.last().expect("states sent");
    assert!(h.alive(), "the service survives a killed client");

    // 2: a client that is killed while it holds a loaned, half-written cloud sample
    // (and another client of the same process keeps streaming).
    let first2 = last1 + 100;
    let (i2, out2) = fault_client(&mut h, first2, 2);
    let mut seen2 = Vec::new();
    wait_line(&out2, &mut seen2, |l| l.starts_with("HOLDING-LOAN")).expect("holding a loan");
    wait_line(&out2, &mut seen2, |l| l.starts_with("SENT-STATE")).expect("a send");
    h.kill_other(i2, &out2, &mut seen2);
    let states2 = numbers(&seen2, "SENT-STATE ");
    let last2 = *states2.last().expect("states sent");
    assert!(
        h.alive(),
        "the service survives a client killed holding a loan"
    );

    // The service removes the dead nodes itself (at most once per second after a
    // cycle): this process's client neither creates nodes nor times out meanwhile, so
    // nothing else cleans up.
    let mut seq = last2 + 100;
    let mut sent_by_c = 0;
    let start = Instant::now();
    let status = loop {
        served(&mut c, &s, seq);
        sent_by_c += 1;
        seq += 1;
        let st = c
            .wait_status(WAIT, |st| st.cycles_served > 0)
            .expect("status");
        if st.dead_nodes_cleaned > 0 && h.nodes().1 == 0 {
            break st;
        }
        assert!(
            start.elapsed() < WAIT,
            "the service did not clean up: {st:?}"
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(status.dead_nodes_cleaned >= 1, "{status:?}");
    let (alive, dead) = h.nodes();
    assert_eq!(dead, 0, "no dead node left: {alive:?}");
    let service_node = format!("riskplan-service-{}", h.instance);
    assert_eq!(
        alive.iter().filter(|n| **n == service_node).count(),
        1,
        "{alive:?}"
    );
    // Only this process's client still publishes (the dead clients' ports are gone).
    {
        let node = create_node("fault-test-observer", Some(&h.config())).expect("node");
        let services = open_or_create_services(&node, &h.instance).expect("services");
        assert_eq!(
            services.state.data.dynamic_config().number_of_publishers(),
            1
        );
        assert_eq!(
            services.points.data.dynamic_config().number_of_publishers(),
            1
        );
    }

    // A new client is served normally.
    let mut c2 = h.client();
    let t = served(&mut c2, &s, seq);
    sent_by_c += 1;
    let st = c2
        .wait_status(WAIT, |st| st.cycles_served >= t.sequence)
        .expect("status");
    assert!(h.alive());

    // Accounting: every state sent reached the planner or is counted as dropped; a
    // fault client may have sent one state more than it printed before it died.
    assert_accounted(&st);
    let printed = states1.len() as u64 + states2.len() as u64 + sent_by_c;
    let reached = st.states_received + st.dropped_states;
    assert!(
        (printed..=printed + 2).contains(&reached),
        "printed {printed} states, received {} + dropped {}",
        st.states_received,
        st.dropped_states
    );
    let clouds_printed = numbers(&seen1, "SENT-CLOUD ").len() as u64
        + numbers(&seen2, "SENT-CLOUD ").len() as u64
        + sent_by_c;
    let clouds_reached = st.clouds_received + st.dropped_clouds;
    assert!(
        (clouds_printed..=clouds_printed + 2).contains(&clouds_reached),
        "printed {clouds_printed} clouds, received {} + dropped {}",
        st.clouds_received,
        st.dropped_clouds
    );
    eprintln!(
        "accounting: {printed} states printed, {} received, {} superseded, {} dropped, \
         {} cycles; {} undelivered trajectories; {} dead nodes cleaned",
        st.states_received,
        st.superseded_states,
        st.dropped_states,
        st.cycles_served,
        st.undelivered_trajectories,
        st.dead_nodes_cleaned
    );
}

#[test]
fn killed_service_mid_cycle_restarts_and_answers_the_state_in_flight() {
    let _heavy = HEAVY.lock();
    let s = paper_case(1).expect("case");
    let mut h = Harness::new();
    let mut c = h.client();
    // A long cold solve (N = 120, no budget cut), so that the kill lands mid-cycle.
    let (pid1, st1) = h.start(
        &mut c,
        &[
            "--intervals",
            "120",
            "--budget-ms",
            "120000",
            "--log",
            "warn,riskplan_service::daemon=debug",
        ],
    );
    let points = small_cloud(&s);
    let cloud_seq = c.publish_points(&points, info(&s, 0)).expect("cloud");
    c.publish_state(&VehicleState::new(1, 0, ego(&s)))
        .expect("state");
    let mut log = Vec::new();
    let log_rx = h.log.take().expect("log");
    wait_line(&log_rx, &mut log, |l| {
        l.contains("cycle start") && l.contains("state=1")
    })
    .expect("the service starts the cycle of state 1");
    h.kill();

    // The dead planner never answered; the client's wait ends with a clear error.
    match c.wait_answer(1, Duration::from_secs(2)) {
        Err(ClientError::ServiceNotRunning { instance }) => assert_eq!(instance, h.instance),
        other => panic!("expected ServiceNotRunning, got {other:?}"),
    }
    assert!(!c.is_service_running());

    // Restart under the same instance name: the dead owner does not block it.
    let (pid2, st2) = h.start(&mut c, FIRST_FIT);
    assert_ne!(pid1, pid2);
    assert_ne!(st1.boot_id, st2.boot_id);
    // The new planner removed the dead one's node and ports.
    let (alive, dead) = h.nodes();
    assert_eq!(dead, 0, "{alive:?}");
    let service_node = format!("riskplan-service-{}", h.instance);
    assert_eq!(
        alive.iter().filter(|n| **n == service_node).count(),
        1,
        "{alive:?}"
    );

    // The client noticed the new boot id: reported once, then the state that was in
    // flight (re-offered from the state topic's history) is answered by the new one.
    match c.wait_answer(1, WAIT) {
        Err(ClientError::ServiceRestarted {
            old_boot_id,
            new_boot_id,
        }) => {
            assert_eq!(old_boot_id, st1.boot_id);
            assert_eq!(new_boot_id, st2.boot_id);
        }
        other => panic!("expected ServiceRestarted, got {other:?}"),
    }
    let t = c
        .wait_answer(1, WAIT)
        .expect("the state in flight is answered");
    assert_eq!(t.boot_id, st2.boot_id);
    assert_eq!(t.cloud_sequence, cloud_seq);
    assert_eq!(t.num_nodes, 51, "the new planner's N = 50");
    assert!(t.is_finite());
    assert!(
        t.plan_status().is_some_and(|st| st.is_planned()),
        "{:?}",
        t.plan_status()
    );
    // Then it serves normally.
    let next = served(&mut c, &s, 2);
    assert_eq!(next.boot_id, st2.boot_id);
    let st = c
        .wait_status(WAIT, |st| st.cycles_served >= next.sequence)
        .expect("status");
    assert_eq!(st.pid, u64::from(pid2));
    assert_accounted(&st);
    assert_eq!(st.states_received, 2, "state 1 (re-offered) and state 2");
    assert_eq!(st.dropped_states, 0);
    assert!(h.alive());
}

#[test]
fn a_subscriber_that_stops_reading_does_not_block_the_planner_and_is_counted() {
    let s = paper_case(1).expect("case");
    let mut h = Harness::new();
    let mut c = h.client();
    h.start(&mut c, &[]);
    // A trajectory subscriber (another node, this process) that never reads.
    let node = create_node("stalled-reader", Some(&h.config())).expect("node");
    let services = open_or_create_services(&node, &h.instance).expect("services");
    let stalled = services
        .trajectory
        .data
        .subscriber_builder()
        .create()
        .expect("subscriber");
    c.publish_points(&small_cloud(&s), info(&s, 0))
        .expect("cloud");
    let n = qos::TRAJECTORY_BUFFER as u64 + 6;
    for seq in 1..=n {
        c.publish_state(&VehicleState::new(seq, seq * 10 * MS, ego(&s)))
            .expect("state");
        let t = c
            .wait_answer(seq, WAIT)
            .expect("answered despite the stalled reader");
        assert!(t.is_finite());
    }
    let st = c
        .wait_status(WAIT, |st| st.cycles_served >= n)
        .expect("status");
    assert!(h.alive());
    assert_accounted(&st);
    assert_eq!(st.states_received, n);
    // The stalled reader kept the first trajectories its buffer holds; each later one
    // was skipped for it (the planner did not wait) and counted.
    let mut got = Vec::new();
    while let Some(sample) = stalled.receive().expect("receive") {
        got.push(sample.payload().sequence);
    }
    assert!(
        !got.is_empty() && got.len() <= qos::TRAJECTORY_BUFFER,
        "{got:?}"
    );
    assert_eq!(
        got.len() as u64 + st.undelivered_trajectories,
        st.cycles_served,
        "received {got:?}, undelivered {}",
        st.undelivered_trajectories
    );
    assert!(st.undelivered_trajectories >= n - qos::TRAJECTORY_BUFFER as u64);
    // Its oldest trajectories, in order: nothing newer overwrote them.
    assert!(got.windows(2).all(|w| w[0] < w[1]), "{got:?}");
    // After it reads again, it gets the next trajectory.
    served(&mut c, &s, n + 1);
    let sample = stalled.receive().expect("receive").expect("the next one");
    assert_eq!(sample.payload().state_sequence, n + 1);
}

#[test]
fn a_second_service_with_the_same_instance_refuses_and_the_first_keeps_serving() {
    let s = paper_case(1).expect("case");
    let mut h = Harness::new();
    let mut c = h.client();
    let (pid1, st1) = h.start(&mut c, FIRST_FIT);
    let mut second = h.service_command(&[]).spawn().expect("second service");
    let err = lines_of(second.stderr.take().expect("stderr"), "second");
    let start = Instant::now();
    let code = loop {
        if let Some(code) = second.try_wait().expect("wait") {
            break code;
        }
        if start.elapsed() > WAIT {
            let _ = second.kill();
            panic!("the second service did not refuse");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let stderr: Vec<String> = err.iter().collect();
    let stderr = stderr.join("\n");
    assert!(!code.success(), "exit status {code:?}");
    assert!(
        stderr.contains(&format!("instance `{}`", h.instance))
            && stderr.contains(&pid1.to_string()),
        "the refusal names the instance and the running pid: {stderr}"
    );
    // The first keeps serving, alone.
    assert!(h.alive());
    let t = served(&mut c, &s, 1);
    assert_eq!(t.boot_id, st1.boot_id);
    let st = c
        .wait_status(WAIT, |st| st.cycles_served >= 1)
        .expect("status");
    assert_eq!(st.pid, u64::from(pid1));
    assert_accounted(&st);
    let service_node = format!("riskplan-service-{}", h.instance);
    let (alive, _) = h.nodes();
    assert_eq!(
        alive.iter().filter(|n| **n == service_node).count(),
        1,
        "{alive:?}"
    );
    // A SIGKILLed owner does not block the next start.
    h.kill();
    let (pid3, _) = h.start(&mut c, FIRST_FIT);
    assert_ne!(pid3, pid1);
    let _ = c.wait_answer(u64::MAX, Duration::ZERO); // the restart report
    served(&mut c, &s, 2);
}

#[test]
fn a_client_started_before_the_service_waits_and_is_then_served() {
    let s = paper_case(1).expect("case");
    let mut h = Harness::new();
    // No service yet: connecting succeeds (the client creates the services).
    let mut c = h.client();
    assert!(!c.is_service_running());
    let cloud_seq = c
        .publish_points(&small_cloud(&s), info(&s, 0))
        .expect("cloud");
    c.publish_state(&VehicleState::new(1, 0, ego(&s)))
        .expect("state");
    match c.wait_answer(1, Duration::from_millis(500)) {
        Err(ClientError::ServiceNotRunning { instance }) => assert_eq!(instance, h.instance),
        other => panic!("expected ServiceNotRunning, got {other:?}"),
    }
    match c.wait_for_service(Duration::from_millis(300)) {
        Err(ClientError::ServiceNotRunning { .. }) => {}
        other => panic!("expected ServiceNotRunning, got {other:?}"),
    }
    let pid = h.spawn(FIRST_FIT);
    let st = c.wait_for_service(WAIT).expect("the service comes up");
    assert_eq!(st.pid, u64::from(pid));
    // What was published before the service existed is answered now, on the early cloud.
    let t = c.wait_answer(1, WAIT).expect("the early state is answered");
    assert_eq!(t.cloud_sequence, cloud_seq, "{:?}", t.plan_status());
    assert_eq!(t.boot_id, st.boot_id);
    assert!(
        t.plan_status().is_some_and(|p| p.is_planned()),
        "{:?}",
        t.plan_status()
    );
    let st = c
        .wait_status(WAIT, |st| st.cycles_served >= t.sequence)
        .expect("status");
    assert_accounted(&st);
    assert_eq!(st.states_received, 1);
    assert_eq!(st.clouds_received, 1);
    served(&mut c, &s, 2);
}

/// What iceoryx2 creates, and with which permissions: shared memory under
/// `/dev/shm/<prefix>*`, node and service files under the root path.
#[test]
fn shared_memory_and_iceoryx_files_are_private_to_the_user() {
    let s = paper_case(1).expect("case");
    let mut h = Harness::new();
    let mut c = h.client();
    h.start(&mut c, FIRST_FIT);
    served(&mut c, &s, 1);
    let shm = shm_files(&h.prefix);
    assert!(
        !shm.is_empty(),
        "shared memory under /dev/shm/{}*",
        h.prefix
    );
    let mut files = Vec::new();
    collect_files(Path::new(&h.root), &mut files);
    assert!(!files.is_empty(), "files under {}", h.root);
    files.push(PathBuf::from(&h.root));
    let mut report = Vec::new();
    let mut suspects = Vec::new();
    for path in shm.iter().chain(&files) {
        match permission_violation(path) {
            Ok(Some(line)) => suspects.push((path.clone(), line)),
            Ok(None) => report.push(path.display().to_string()),
            // Removed between the listing and the stat (a connection closing): nothing
            // left to leak.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => panic!("metadata of {}: {e}", path.display()),
        }
    }
    // A file caught between its creation and iceoryx2's chmod is looked at again a
    // moment later: what must hold is the steady state, checked on the same file.
    std::thread::sleep(Duration::from_millis(200));
    let mut violations = Vec::new();
    for (path, first) in suspects {
        match permission_violation(&path) {
            Ok(Some(line)) => violations.push(line),
            Ok(None) => report.push(format!("{} (was {first})", path.display())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => panic!("metadata of {}: {e}", path.display()),
        }
    }
    assert!(violations.is_empty(), "not private: {violations:#?}");
    eprintln!("{}", report.join("\n"));
}

/// `Some("mode path")` if `path` is writable by group or others (a directory) or
/// accessible by them at all (a file); iceoryx2's node-id counter `.global_mgmt` is
/// created world-writable on purpose (compiled in, no config setting changes it) and
/// holds no payload.
fn permission_violation(path: &Path) -> std::io::Result<Option<String>> {
    let meta = std::fs::symlink_metadata(path)?;
    let mode = meta.permissions().mode() & 0o777;
    let name = path.to_string_lossy();
    let bad = if meta.is_dir() {
        mode & 0o022 != 0
    } else if name.ends_with(".global_mgmt") {
        false
    } else {
        // Payload segments, dynamic configs, connections, event sockets, node and
        // service files: owner only.
        mode & 0o077 != 0
    };
    Ok(bad.then(|| format!("{mode:o} {name}")))
}

fn collect_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let path = e.path();
        out.push(path.clone());
        if path.is_dir() {
            collect_files(&path, out);
        }
    }
}
