//! End-to-end tests of `riskplan-service`: the real daemon binary as a child process,
//! real iceoryx2 shared memory, the real client crate.
//!
//! Every test gets its own iceoryx2 prefix and root directory (never iceoryx2's
//! defaults), so parallel tests never see each other; what they leave under
//! `/dev/shm/<prefix>*` and the root directory is removed when the test ends.
//!
//! The daemon binary is built once per run with
//! `$CARGO build --release -p riskplan-service --bin riskplan-service`, or taken from
//! `RISKPLAN_SERVICE_BIN` if set.

use std::process::{Child, Command, Stdio};
use std::sync::RwLock;
use std::time::{Duration, Instant};

use riskplan_client::{ClientError, PlannerClient};
use riskplan_service::cycle::{Planner, PlannerConfig};
use riskplan_service::daemon::echo::EchoClient;
use riskplan_tests::{ego, info, service_bin, unique};
use riskplan_types::cloud::{PointSettings, generate_points};
use riskplan_types::scenario::{Scenario, paper_case};
use riskplan_types::services::{config_with_prefix, create_node};
use riskplan_types::wire::{
    LabeledPoint, PlanStatus, PlannerStatus, Trajectory, VehicleState, WIRE_VERSION,
};

#[path = "service/clouds.rs"]
mod clouds;

const WAIT: Duration = Duration::from_secs(60);
const MS: u64 = 1_000_000;

/// Tests that count deadline misses take this exclusively; the others share it, so a
/// budget is never judged while other daemons load the two cores.
static CPU: RwLock<()> = RwLock::new(());

/// One test's private iceoryx2 namespace and its daemon.
struct Harness {
    instance: String,
    prefix: String,
    root: String,
    child: Option<Child>,
    args: Vec<String>,
    /// The root's directory, removed on drop (after `Drop::drop` has stopped the
    /// daemon), also when the test fails.
    _root_dir: tempfile::TempDir,
}

impl Harness {
    fn new(args: &[&str]) -> Self {
        let id = unique();
        let root_dir = tempfile::Builder::new()
            .prefix("riskplan-tests-")
            .tempdir()
            .expect("root dir");
        Self {
            instance: format!("t{id}"),
            prefix: format!("rpt{id}_"),
            root: format!("{}/", root_dir.path().display()),
            _root_dir: root_dir,
            child: None,
            args: args.iter().map(|s| s.to_string()).collect(),
        }
    }

    fn config(&self) -> iceoryx2::config::Config {
        config_with_prefix(&self.prefix, Some(&self.root)).expect("iceoryx2 config")
    }

    fn client(&self) -> PlannerClient {
        PlannerClient::connect_with_config(&self.instance, &self.config()).expect("client")
    }

    /// Starts the daemon and waits for its first status message.
    fn start(&mut self, client: &mut PlannerClient) -> u32 {
        let child = Command::new(service_bin())
            .args(["--instance", &self.instance])
            .args(["--iceoryx-prefix", &self.prefix])
            .args(["--iceoryx-root", &self.root])
            .args(&self.args)
            .env("RUST_LOG", "error")
            .stdin(Stdio::null())
            .spawn()
            .expect("spawning riskplan-service");
        let pid = child.id();
        self.child = Some(child);
        client
            .wait_status(WAIT, |s| s.pid == pid as u64)
            .expect("the service comes up");
        pid
    }

    fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    fn alive(&mut self) -> bool {
        self.child
            .as_mut()
            .is_some_and(|c| matches!(c.try_wait(), Ok(None)))
    }
}

impl Drop for Harness {
    fn drop(&mut self) {
        self.kill();
        if let Ok(dir) = std::fs::read_dir("/dev/shm") {
            for e in dir.flatten() {
                if e.file_name().to_string_lossy().starts_with(&self.prefix) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
    }
}

/// A paper case's cloud as wire points (class ids from the planner's default table);
/// objects inflated by half the ego's width, as the OCP expects.
fn case_cloud(scenario: &Scenario) -> Vec<LabeledPoint> {
    let table = PlannerConfig::default().risk;
    let inflate = 0.5 * scenario.vehicle.width;
    let cloud =
        generate_points(scenario, &PointSettings::default().inflate(inflate)).expect("points");
    cloud
        .points
        .iter()
        .map(|p| {
            let name = cloud.class_name(p).expect("class");
            LabeledPoint {
                x: p.pos.x as f32,
                y: p.pos.y as f32,
                class: table.id_of(name).expect("class in the table"),
                vx: 0.0,
                vy: 0.0,
            }
        })
        .collect()
}

fn answer(c: &mut PlannerClient, seq: u64) -> Trajectory {
    let t = c.wait_answer(seq, WAIT).expect("an answer");
    assert_eq!(t.version, WIRE_VERSION);
    assert!(t.is_finite(), "finite trajectory");
    assert!(t.num_nodes > 1);
    t
}

/// True when the footprint at every node, and at 4 points between nodes, misses
/// every object of the scenario.
fn collision_free(s: &Scenario, t: &Trajectory) -> Result<(), String> {
    let nodes = t.node_states();
    for (k, w) in nodes.windows(2).enumerate() {
        for j in 0..4 {
            let f = j as f64 / 4.0;
            let x = w[0][0] + f * (w[1][0] - w[0][0]);
            let y = w[0][1] + f * (w[1][1] - w[0][1]);
            let phi = w[0][2] + f * (w[1][2] - w[0][2]);
            let foot = s.vehicle.footprint(x, y, phi);
            for (i, o) in s.objects.iter().enumerate() {
                if o.shape.intersects_convex(&foot) {
                    return Err(format!(
                        "node {k}+{f}: footprint hits object {i} ({})",
                        o.class
                    ));
                }
            }
        }
    }
    Ok(())
}

fn statuses(t: &Trajectory) -> Option<PlanStatus> {
    t.plan_status()
}

#[test]
fn paper_case_is_answered_like_the_offline_planner_and_collision_free() {
    let _cpu = CPU.read();
    let scenario = paper_case(1).expect("paper case 1");
    // A generous budget, so neither side is cut by time and both are deterministic.
    let mut h = Harness::new(&["--budget-ms", "20000"]);
    let mut c = h.client();
    h.start(&mut c);
    let points = case_cloud(&scenario);
    let cloud_seq = c
        .publish_points(&points, info(&scenario, 0))
        .expect("cloud");
    let state = VehicleState::new(1, 0, ego(&scenario));
    c.publish_state(&state).expect("state");
    let t = answer(&mut c, 1);
    assert_eq!(t.cloud_sequence, cloud_seq);
    assert!(
        statuses(&t).is_some_and(|s| s.is_planned()),
        "status {:?}",
        statuses(&t)
    );

    // The offline library with the same settings and inputs.
    let mut config = PlannerConfig::default();
    config.cycle.budget_ms = 20000.0;
    let mut planner = Planner::new(config).expect("planner");
    let header = riskplan_types::wire::CloudHeader {
        version: WIRE_VERSION,
        sequence: cloud_seq,
        num_points: points.len() as u64,
        x_min: scenario.area.x_min,
        x_max: scenario.area.x_max,
        y_min: scenario.area.y_min,
        y_max: scenario.area.y_max,
        ..Default::default()
    };
    assert_eq!(planner.on_cloud(&header, &points).rejected, None);
    let mut offline = Trajectory::default();
    planner.plan(&state, Duration::from_secs(20), &mut offline);
    assert_eq!(offline.status, t.status);
    assert_eq!(offline.num_nodes, t.num_nodes);
    let worst = offline
        .node_states()
        .iter()
        .zip(t.node_states())
        .flat_map(|(a, b)| a.iter().zip(b).map(|(x, y)| (x - y).abs()))
        .fold(0.0, f64::max);
    assert!(worst <= 1e-6, "service and offline differ by {worst}");
    assert!((offline.j1 - t.j1).abs() <= 1e-6 * (1.0 + t.j1.abs()));
    collision_free(&scenario, &t).expect("collision-free");
    // The plan starts at the state it answers.
    assert_eq!(t.node_states()[0], state.as_array());
}

/// A cold, unbounded offline solve of `state` on `points` (a fresh planner).
fn offline_cold(s: &Scenario, points: &[LabeledPoint], state: &VehicleState) -> Trajectory {
    let mut config = PlannerConfig::default();
    config.cycle.budget_ms = 20000.0;
    let mut planner = Planner::new(config).expect("planner");
    let header = riskplan_types::wire::CloudHeader {
        version: WIRE_VERSION,
        sequence: 1,
        num_points: points.len() as u64,
        x_min: s.area.x_min,
        x_max: s.area.x_max,
        y_min: s.area.y_min,
        y_max: s.area.y_max,
        ..Default::default()
    };
    assert_eq!(planner.on_cloud(&header, points).rejected, None);
    let mut out = Trajectory::default();
    planner.plan(state, Duration::from_secs(20), &mut out);
    out
}

fn iterations(t: &Trajectory) -> u32 {
    t.sqp_iterations_ocp1 + t.sqp_iterations_ocp2
}

#[test]
fn advancing_states_are_each_answered_warm_without_deadline_misses() {
    let _cpu = CPU.write();
    let scenario = paper_case(2).expect("paper case 2");
    let mut h = Harness::new(&[]);
    let mut c = h.client();
    h.start(&mut c);
    let points = case_cloud(&scenario);
    c.publish_points(&points, info(&scenario, 0))
        .expect("cloud");
    let mut x = ego(&scenario);
    let dt_ns = 100 * MS;
    let mut warm_total = 0;
    let mut cold_total = 0;
    for seq in 1..=6u64 {
        let state = VehicleState::new(seq, (seq - 1) * dt_ns, x);
        c.publish_state(&state).expect("state");
        let t = answer(&mut c, seq);
        assert!(
            statuses(&t).is_some_and(|s| s.is_planned()),
            "cycle {seq}: {:?}",
            statuses(&t)
        );
        assert_eq!(t.node_states()[0], state.as_array());
        if seq > 1 {
            assert_eq!(t.warm_start, 1, "cycle {seq} is warm");
            let cold = offline_cold(&scenario, &points, &state);
            warm_total += iterations(&t);
            cold_total += iterations(&cold);
        } else {
            assert_eq!(t.warm_start, 0, "the first cycle is cold");
        }
        eprintln!(
            "cycle {seq}: {:?} stage {} iterations {}+{} warm {} j1 {:.4} cycle {:.1} ms, {:?}",
            statuses(&t),
            t.stage,
            t.sqp_iterations_ocp1,
            t.sqp_iterations_ocp2,
            t.warm_start,
            t.j1,
            t.timing.cycle_ns as f64 * 1e-6,
            collision_free(&scenario, &t)
        );
        // Advance 0.1 s along the plan.
        let k = (0.1 / (t.t[1] - t.t[0])).round() as usize;
        x = t.node_states()[k.min(t.nodes() - 1)];
    }
    assert!(
        warm_total < cold_total,
        "warm cycles took {warm_total} SQP iterations, cold solves of the same states {cold_total}"
    );
    let status = c
        .wait_status(WAIT, |s| s.cycles_served >= 6)
        .expect("status");
    assert_eq!(status.deadline_misses, 0, "{status:?}");
    assert_eq!(status.superseded_states + status.dropped_states, 0);
}

/// A client that busy-polls (`set_spin`) for longer than a cycle takes every answer
/// while polling, never blocking on the event: every state is still answered, each by
/// its own trajectory, nothing fails on the planner's side, and the client blocks on
/// the event again once the spin is off.
#[test]
fn a_busy_polling_client_gets_every_answer() {
    let _cpu = CPU.read();
    let scenario = paper_case(1).expect("paper case 1");
    let mut h = Harness::new(&["--intervals", "10"]);
    let mut c = h.client();
    h.start(&mut c);
    c.set_spin(Duration::from_secs(5));
    let cycles = 100u64;
    let status = one_cloud_then_states(&mut c, &scenario, cycles);
    assert_eq!(status.failed_cycles, 0, "{status:?}");
    assert_eq!(status.superseded_states + status.dropped_states, 0);
    // The service does not spin by default: every input came by a wake-up.
    assert_eq!(status.wakeups_polled, 0);
    // Blocking again (no spin): the next answer still comes by its event.
    c.set_spin(Duration::ZERO);
    let state = VehicleState::new(cycles + 1, (cycles + 1) * MS, ego(&scenario));
    c.publish_state(&state).expect("state");
    assert_eq!(answer(&mut c, cycles + 1).state_sequence, cycles + 1);
}

/// Publishes a small cloud of `scenario`, then states 1..=`cycles`, each after the
/// answer to the one before; checks that each answer is its state's, starting at it;
/// returns the status once all are served.
fn one_cloud_then_states(c: &mut PlannerClient, scenario: &Scenario, cycles: u64) -> PlannerStatus {
    c.publish_points(&case_cloud_small(scenario), info(scenario, 0))
        .expect("cloud");
    for seq in 1..=cycles {
        let state = VehicleState::new(seq, seq * MS, ego(scenario));
        c.publish_state(&state).expect("state");
        let t = answer(c, seq);
        assert_eq!(t.state_sequence, seq);
        assert_eq!(t.node_states()[0], state.as_array());
    }
    c.wait_status(WAIT, |s| s.cycles_served >= cycles)
        .expect("status")
}

/// A service that busy-polls its inputs (`--spin-us`) for longer than the client takes
/// to send the next one takes the states and clouds by polling, not by wake-ups, and
/// answers each intact; a SIGTERM during a spin still ends it cleanly.
#[test]
fn a_busy_polling_service_answers_every_state_and_stops_on_sigterm() {
    // A spinning daemon keeps a CPU busy: no other daemon of these tests beside it.
    let _cpu = CPU.write();
    let scenario = paper_case(1).expect("paper case 1");
    let mut h = Harness::new(&["--intervals", "10", "--spin-us", "500000"]);
    let mut c = h.client();
    let pid = h.start(&mut c);
    let cycles = 20u64;
    let status = one_cloud_then_states(&mut c, &scenario, cycles);
    assert_eq!(status.failed_cycles, 0, "{status:?}");
    assert_eq!(status.superseded_states + status.dropped_states, 0);
    // Each state comes well within the spin after the answer before it (a stall of
    // the test beyond 0.5 s would let the service sleep, so not all are asserted).
    assert!(
        status.wakeups_polled > cycles / 2,
        "polled {} of {cycles} states",
        status.wakeups_polled
    );
    sigterm_ends_it_cleanly(&mut h, pid);
}

/// The daemon answers the bench's raw-IPC pings (`daemon::echo`) intact, both when it
/// sleeps on their event and when it busy-polls for them (`--spin-us`, where they are
/// counted as polled); small and cloud-sized pings alternate.
#[test]
fn pings_are_answered_intact_by_a_sleeping_and_a_busy_polling_service() {
    // A spinning daemon keeps a CPU busy: no other daemon of these tests beside it.
    let _cpu = CPU.write();
    let pings = 40u64;
    for spin in [None, Some("1000000")] {
        let args: Vec<&str> = spin.map_or_else(Vec::new, |us| vec!["--spin-us", us]);
        let mut h = Harness::new(&args);
        let mut c = h.client();
        h.start(&mut c);
        let node =
            create_node(&format!("echo-test-{}", unique()), Some(&h.config())).expect("node");
        let mut echo = EchoClient::new(&node, &h.instance).expect("echo client");
        for (seq, points) in (1..=pings).zip([1usize, 1000, 1, 40_000].into_iter().cycle()) {
            let p = echo.ping(points, WAIT).expect("ping").expect("a pong");
            assert_eq!(echo.last().state_sequence, seq, "{spin:?}");
            assert_eq!(echo.last().cloud_sequence, points as u64, "{spin:?}");
            assert_eq!(echo.last().version, WIRE_VERSION);
            assert!(p.round_trip > Duration::ZERO);
        }
        // A state (answered without a map) makes the daemon publish its counters.
        c.publish_state(&VehicleState::new(
            1,
            MS,
            ego(&paper_case(1).expect("case")),
        ))
        .expect("state");
        c.wait_answer(1, WAIT).expect("an answer");
        let status = c
            .wait_status(WAIT, |s| s.cycles_served >= 1)
            .expect("status");
        match spin {
            // back to back, each ping comes well within the spin after the one before
            Some(_) => assert!(status.wakeups_polled >= pings / 2, "{status:?}"),
            None => assert_eq!(status.wakeups_polled, 0, "{status:?}"),
        }
    }
}

/// A spinning service still serves its timer while inputs keep it busy: with a cloud
/// every 20 ms for 1.5 s (well within a 1 s spin, so it never sleeps on its own) and no
/// new state, the 100 ms timer keeps re-planning the last state.
#[test]
fn the_timer_replans_while_a_busy_polling_service_takes_clouds() {
    // A spinning daemon keeps a CPU busy: no other daemon of these tests beside it.
    let _cpu = CPU.write();
    let s = paper_case(1).expect("case");
    let args = [
        "--timer-period-ms",
        "100",
        "--intervals",
        "10",
        "--spin-us",
        "1000000",
    ];
    let mut h = Harness::new(&args);
    let mut c = h.client();
    h.start(&mut c);
    let cloud = case_cloud_small(&s);
    c.publish_points(&cloud, info(&s, 0)).expect("cloud");
    c.wait_status(WAIT, |st| st.map_cloud_sequence >= 1)
        .expect("the map");
    c.publish_state(&VehicleState::new(1, 0, ego(&s)))
        .expect("state");
    let first = answer(&mut c, 1);
    let start = Instant::now();
    let mut clouds = 1;
    while start.elapsed() < Duration::from_millis(1500) {
        let ts = start.elapsed().as_nanos() as u64;
        c.publish_points(&cloud, info(&s, ts)).expect("cloud");
        clouds += 1;
        std::thread::sleep(Duration::from_millis(20));
    }
    let again = c
        .wait_trajectory(first.sequence, WAIT)
        .expect("a timer cycle");
    assert_eq!(again.state_sequence, 1);
    assert!(again.is_finite());
    let status = c
        .wait_status(WAIT, |st| st.clouds_received >= clouds)
        .expect("status");
    // About 15 timer cycles came while the clouds did; without the spin giving way to
    // the timer there would be at most the one due when the clouds began.
    assert!(status.timer_cycles >= 3, "{status:?}");
    assert!(status.wakeups_polled >= clouds / 2, "{status:?}");
}

fn planned_again(c: &mut PlannerClient, s: &Scenario, seq: u64, ts: u64) {
    c.publish_points(&case_cloud_small(s), info(s, ts))
        .expect("good cloud");
    c.publish_state(&VehicleState::new(seq, ts, ego(s)))
        .expect("state");
    let t = answer(c, seq);
    assert!(
        statuses(&t).is_some_and(|st| st.is_planned()),
        "a good input after a bad one: {:?}",
        statuses(&t)
    );
}

/// A coarser cloud (1 m grid) for tests that only need a valid map.
fn case_cloud_small(s: &Scenario) -> Vec<LabeledPoint> {
    let table = PlannerConfig::default().risk;
    let cloud =
        generate_points(s, &PointSettings::default().spacing(1.0).inflate(0.9)).expect("points");
    cloud
        .points
        .iter()
        .map(|p| LabeledPoint {
            x: p.pos.x as f32,
            y: p.pos.y as f32,
            class: table
                .id_of(cloud.class_name(p).unwrap_or("free"))
                .unwrap_or(0),
            vx: 0.0,
            vy: 0.0,
        })
        .collect()
}

#[test]
fn each_bad_input_gets_its_status_and_the_next_good_input_is_served() {
    let _cpu = CPU.read();
    let s = paper_case(1).expect("case");
    let mut h = Harness::new(&["--max-points", "5000"]);
    let mut c = h.client();
    h.start(&mut c);
    let mut seq = 0u64;
    let mut ts = 0u64;
    let next = |seq: &mut u64, ts: &mut u64| {
        *seq += 1;
        *ts += 100 * MS;
        (*seq, *ts)
    };

    // No cloud yet.
    let (q, t) = next(&mut seq, &mut ts);
    c.publish_state(&VehicleState::new(q, t, ego(&s)))
        .expect("state");
    assert_eq!(statuses(&answer(&mut c, q)), Some(PlanStatus::NoCloud));

    let good = case_cloud_small(&s);
    assert!(good.len() <= 5000, "{}", good.len());
    let bad_clouds: Vec<(&str, Vec<LabeledPoint>, PlanStatus)> = vec![
        ("empty", vec![], PlanStatus::EmptyCloud),
        (
            "outside",
            vec![LabeledPoint {
                x: 500.0,
                y: 0.0,
                class: 0,
                vx: 0.0,
                vy: 0.0,
            }],
            PlanStatus::PointsOutsideArea,
        ),
        (
            "nan",
            vec![LabeledPoint {
                x: f32::NAN,
                y: 3.0,
                class: 0,
                vx: 0.0,
                vy: 0.0,
            }],
            PlanStatus::PointsOutsideArea,
        ),
        (
            "unknown class",
            vec![LabeledPoint {
                x: 0.0,
                y: 3.0,
                class: 77,
                vx: 0.0,
                vy: 0.0,
            }],
            PlanStatus::UnknownClass,
        ),
        (
            "over capacity",
            vec![
                LabeledPoint {
                    x: 0.0,
                    y: 3.0,
                    class: 0,
                    vx: 0.0,
                    vy: 0.0,
                };
                5001
            ],
            PlanStatus::CloudOverCapacity,
        ),
    ];
    for (what, pts, status) in bad_clouds {
        let (q, t) = next(&mut seq, &mut ts);
        let cloud = c.publish_points(&pts, info(&s, t)).expect("cloud");
        // The cloud is validated on the fit thread: wait for its verdict.
        c.wait_cloud_taken(cloud, WAIT).expect("cloud taken");
        c.publish_state(&VehicleState::new(q, t, ego(&s)))
            .expect("state");
        let tr = answer(&mut c, q);
        assert_eq!(statuses(&tr), Some(status), "{what}");
        let (q, t) = next(&mut seq, &mut ts);
        planned_again(&mut c, &s, q, t);
    }

    // A cloud with a NaN area.
    let (q, t) = next(&mut seq, &mut ts);
    let mut bad_area = info(&s, t);
    bad_area.x_max = f64::NAN;
    let cloud = c.publish_points(&good, bad_area).expect("cloud");
    c.wait_cloud_taken(cloud, WAIT).expect("cloud taken");
    c.publish_state(&VehicleState::new(q, t, ego(&s)))
        .expect("state");
    assert_eq!(statuses(&answer(&mut c, q)), Some(PlanStatus::NonFinite));
    let (q, t) = next(&mut seq, &mut ts);
    planned_again(&mut c, &s, q, t);

    // A stale cloud: the state is 10 s newer than the cloud.
    let (q, t) = next(&mut seq, &mut ts);
    c.publish_points(&good, info(&s, t)).expect("cloud");
    ts += 10_000 * MS;
    c.publish_state(&VehicleState::new(q, ts, ego(&s)))
        .expect("state");
    assert_eq!(statuses(&answer(&mut c, q)), Some(PlanStatus::StaleCloud));
    let (q, t) = next(&mut seq, &mut ts);
    planned_again(&mut c, &s, q, t);

    // Bad states.
    let (q, t) = next(&mut seq, &mut ts);
    let mut x = ego(&s);
    x[3] = f64::NAN;
    c.publish_state(&VehicleState::new(q, t, x)).expect("state");
    assert_eq!(statuses(&answer(&mut c, q)), Some(PlanStatus::NonFinite));
    let (q, t) = next(&mut seq, &mut ts);
    x[3] = f64::INFINITY;
    c.publish_state(&VehicleState::new(q, t, x)).expect("state");
    assert_eq!(statuses(&answer(&mut c, q)), Some(PlanStatus::NonFinite));
    // Older than the last good state (sequence and time go back).
    let old = VehicleState::new(1, 1, ego(&s));
    c.publish_state(&old).expect("state");
    let tr = c
        .wait_for_test(|t| t.state_sequence == 1 && t.state_timestamp_ns == 1)
        .expect("answer to the old state");
    assert_eq!(statuses(&tr), Some(PlanStatus::StateOutOfOrder));
    assert!(tr.is_finite());
    // A wrong wire version.
    let (q, t) = next(&mut seq, &mut ts);
    let mut v = VehicleState::new(q, t, ego(&s));
    v.version = 99;
    c.publish_state(&v).expect("state");
    assert_eq!(
        statuses(&answer(&mut c, q)),
        Some(PlanStatus::VersionMismatch)
    );
    // Outside the map.
    let (q, t) = next(&mut seq, &mut ts);
    let mut x = ego(&s);
    x[0] = 1000.0;
    c.publish_state(&VehicleState::new(q, t, x)).expect("state");
    assert_eq!(statuses(&answer(&mut c, q)), Some(PlanStatus::InvalidState));
    let (q, t) = next(&mut seq, &mut ts);
    planned_again(&mut c, &s, q, t);
    assert!(h.alive(), "the service survived every bad input");
}

/// Extension used above: wait for any trajectory matching a predicate.
trait WaitFor {
    fn wait_for_test(
        &mut self,
        f: impl FnMut(&Trajectory) -> bool,
    ) -> Result<Trajectory, ClientError>;
}

impl WaitFor for PlannerClient {
    fn wait_for_test(
        &mut self,
        mut f: impl FnMut(&Trajectory) -> bool,
    ) -> Result<Trajectory, ClientError> {
        let start = Instant::now();
        let mut after = 0;
        while start.elapsed() < WAIT {
            let t = self.wait_trajectory(after, WAIT)?;
            if f(&t) {
                return Ok(t);
            }
            after = t.sequence;
        }
        Err(ClientError::Timeout { waited: WAIT })
    }
}

/// Not a test on its own: the body of the client child process that
/// `killed_client_does_not_stop_the_service` starts (this binary, re-executed).
#[test]
fn client_child_process() {
    let (Ok(instance), Ok(prefix), Ok(root)) = (
        std::env::var("RISKPLAN_CHILD_INSTANCE"),
        std::env::var("RISKPLAN_CHILD_PREFIX"),
        std::env::var("RISKPLAN_CHILD_ROOT"),
    ) else {
        return;
    };
    let config = config_with_prefix(&prefix, Some(&root)).expect("config");
    let mut c = PlannerClient::connect_with_config(&instance, &config).expect("client");
    let s = paper_case(1).expect("case");
    c.publish_points(&case_cloud_small(&s), info(&s, 0))
        .expect("cloud");
    // Stream states until killed; tell the parent once the first answer arrived.
    for seq in 1.. {
        c.publish_state(&VehicleState::new(seq, seq * 10 * MS, ego(&s)))
            .expect("state");
        if c.wait_answer(seq, WAIT).is_ok() && seq == 3 {
            println!("CHILD-STREAMING");
        }
    }
}

#[test]
fn killed_client_does_not_stop_the_service() {
    let _cpu = CPU.read();
    let s = paper_case(1).expect("case");
    let mut h = Harness::new(&[]);
    let mut c = h.client();
    h.start(&mut c);
    let mut child = Command::new(std::env::current_exe().expect("test binary"))
        .args([
            "--exact",
            "client_child_process",
            "--nocapture",
            "--test-threads",
            "1",
        ])
        .env("RISKPLAN_CHILD_INSTANCE", &h.instance)
        .env("RISKPLAN_CHILD_PREFIX", &h.prefix)
        .env("RISKPLAN_CHILD_ROOT", &h.root)
        .stdout(Stdio::piped())
        .spawn()
        .expect("client child");
    // Wait until the child streams.
    let mut out = child.stdout.take().expect("stdout");
    let mut seen = String::new();
    let start = Instant::now();
    let mut buf = [0u8; 256];
    while !seen.contains("CHILD-STREAMING") && start.elapsed() < WAIT {
        use std::io::Read;
        match out.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => seen.push_str(&String::from_utf8_lossy(&buf[..n])),
        }
    }
    assert!(seen.contains("CHILD-STREAMING"), "child output: {seen}");
    child.kill().expect("SIGKILL the client");
    let _ = child.wait();
    std::thread::sleep(Duration::from_millis(100));
    assert!(h.alive(), "the service survives a killed client");
    // A new client (its states are newer than the dead client's) is served.
    let base = 1_000_000u64;
    c.publish_points(&case_cloud_small(&s), info(&s, base * MS))
        .expect("cloud");
    c.publish_state(&VehicleState::new(base, base * MS, ego(&s)))
        .expect("state");
    let t = answer(&mut c, base);
    assert!(
        statuses(&t).is_some_and(|st| st.is_planned()),
        "{:?}",
        statuses(&t)
    );
}

#[test]
fn killed_service_restarts_and_the_client_recovers() {
    let _cpu = CPU.read();
    let s = paper_case(3).expect("case");
    let mut h = Harness::new(&[]);
    let mut c = h.client();
    h.start(&mut c);
    let cloud = c
        .publish_points(&case_cloud_small(&s), info(&s, 0))
        .expect("cloud");
    c.publish_state(&VehicleState::new(1, 0, ego(&s)))
        .expect("state");
    let first = answer(&mut c, 1);
    let t0 = Instant::now();
    h.kill();
    eprintln!("killed {:?}", t0.elapsed());
    // Nothing answers while it is down.
    match c.wait_trajectory(first.sequence, Duration::from_millis(300)) {
        Err(ClientError::ServiceNotRunning { .. }) => {}
        other => panic!("expected ServiceNotRunning, got {other:?}"),
    }
    eprintln!("not running {:?}", t0.elapsed());
    h.start(&mut c);
    eprintln!("restarted {:?}", t0.elapsed());
    // The history's cloud is fitted on the restarted service's fit thread; a state
    // planned before its map is ready would get NoCloud (after half the budget), so
    // wait for it as a client that needs its cloud planned on does. Another client
    // watches, so that `c` is the first to see the restart.
    let mut watcher = h.client();
    watcher
        .wait_status(WAIT, |st| {
            st.boot_id != first.boot_id && st.last_cloud_sequence >= cloud
        })
        .expect("the restarted service fits the cloud in the history");
    // The restarted service finds the last cloud and state in the topics' history and
    // answers; the client reports the restart once, then serves normally.
    c.publish_state(&VehicleState::new(2, 100 * MS, ego(&s)))
        .expect("state");
    let t = match c.wait_answer(2, WAIT) {
        Err(ClientError::ServiceRestarted {
            old_boot_id,
            new_boot_id,
        }) => {
            assert_eq!(old_boot_id, first.boot_id);
            assert_ne!(new_boot_id, first.boot_id);
            c.wait_answer(2, WAIT).or_else(|_| {
                c.latest_trajectory()
                    .copied()
                    .filter(|t| t.state_sequence == 2)
                    .ok_or(ClientError::Timeout { waited: WAIT })
            })
        }
        other => other,
    }
    .expect("an answer from the restarted service");
    eprintln!("answered {:?}", t0.elapsed());
    assert_ne!(t.boot_id, first.boot_id);
    assert!(t.is_finite());
    assert!(
        statuses(&t).is_some_and(|st| st.is_planned()),
        "{:?}",
        statuses(&t)
    );
}

fn receive_stats(c: &mut PlannerClient, n: usize, seq: u64, s: &Scenario) -> PlannerStatus {
    // n points spread over the free road.
    let pts: Vec<LabeledPoint> = (0..n)
        .map(|i| LabeledPoint {
            x: (-20.0 + 50.0 * (i as f64 / n as f64)) as f32,
            y: 17.0 + ((i % 7) as f32 - 3.0),
            class: 0,
            vx: 0.0,
            vy: 0.0,
        })
        .collect();
    let mut loan = c.loan_points(n).expect("loan");
    loan.points_mut().copy_from_slice(&pts);
    let cloud = loan.send(info(s, seq * MS)).expect("send");
    c.publish_state(&VehicleState::new(seq, seq * MS, ego(s)))
        .expect("state");
    let _ = answer(c, seq);
    c.wait_status(WAIT, |st| {
        st.last_cloud_points == n as u64 && st.cycles_served >= seq
    })
    .inspect(|st| assert!(st.clouds_received >= cloud))
    .expect("status")
}

#[test]
fn a_cloud_is_read_in_place() {
    let _cpu = CPU.read();
    let s = paper_case(1).expect("case");
    let mut h = Harness::new(&[]);
    let mut c = h.client();
    h.start(&mut c);
    let small = receive_stats(&mut c, 1_000, 1, &s);
    let large = receive_stats(&mut c, 150_000, 2, &s);
    // 150k points are 1.8 MB; receiving and validating them allocates nothing that
    // grows with the points (the counting allocator in the daemon sees the same).
    assert!(
        large.last_receive_bytes <= small.last_receive_bytes + 256,
        "small {} B, large {} B",
        small.last_receive_bytes,
        large.last_receive_bytes
    );
    assert!(large.last_receive_bytes < 4096, "{large:?}");
    eprintln!(
        "receive+validate: 1k points {} ns, 150k points {} ns; allocations {} / {}",
        small.last_timing.receive_ns,
        large.last_timing.receive_ns,
        small.last_receive_allocations,
        large.last_receive_allocations
    );
}

#[test]
fn the_timer_replans_without_new_states_and_status_reports_the_config() {
    let _cpu = CPU.read();
    let s = paper_case(1).expect("case");
    let mut h = Harness::new(&["--timer-period-ms", "100", "--intervals", "40"]);
    let mut c = h.client();
    h.start(&mut c);
    let st = c.status().expect("status").expect("a status");
    assert_eq!(st.config.intervals, 40);
    assert_eq!(st.config.timer_period_ns, 100 * MS);
    assert_eq!(st.config.class_risks[2], 40.0);
    c.publish_points(&case_cloud_small(&s), info(&s, 0))
        .expect("cloud");
    // The state comes once the map is in use, so that the first answer is planned (on
    // a loaded machine the fit can outlast the state's wait for it).
    c.wait_status(WAIT, |st| st.map_cloud_sequence >= 1)
        .expect("the map");
    c.publish_state(&VehicleState::new(1, 0, ego(&s)))
        .expect("state");
    let first = answer(&mut c, 1);
    assert_eq!(first.num_nodes, 41);
    let again = c
        .wait_trajectory(first.sequence, WAIT)
        .expect("a timer cycle");
    assert_eq!(again.state_sequence, 1);
    assert!(again.is_finite());
}

#[test]
fn sigterm_ends_the_service_cleanly() {
    let _cpu = CPU.read();
    let mut h = Harness::new(&[]);
    let mut c = h.client();
    let pid = h.start(&mut c);
    sigterm_ends_it_cleanly(&mut h, pid);
    assert!(!c.is_service_running());
}

/// Sends SIGTERM to the harness's service and asserts it exits with success.
fn sigterm_ends_it_cleanly(h: &mut Harness, pid: u32) {
    let st = Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status()
        .expect("kill -TERM");
    assert!(st.success());
    let mut child = h.child.take().expect("child");
    let start = Instant::now();
    let code = loop {
        if let Some(code) = child.try_wait().expect("wait") {
            break code;
        }
        assert!(
            start.elapsed() < WAIT,
            "the service did not stop after SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(code.success(), "exit status {code:?}");
}

#[test]
fn print_config_gives_a_config_that_reads_back() {
    let out = Command::new(service_bin())
        .args(["--print-config", "--budget-ms", "123", "--instance", "x1"])
        .output()
        .expect("run");
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).expect("utf8");
    let config = PlannerConfig::from_toml(&text).expect("reads back");
    assert_eq!(config.cycle.budget_ms, 123.0);
    assert_eq!(config.service.instance, "x1");
    let bad = Command::new(service_bin())
        .args(["--print-config", "--intervals", "0"])
        .output()
        .expect("run");
    assert!(!bad.status.success());
}
