//! The bad-input suite over the wire: a table of bad values for every field of every
//! message the service reads ([`VehicleState`], [`CloudHeader`], [`LabeledPoint`]),
//! sent to the real daemon binary through the real client.
//!
//! For each case the answer carries the documented [`PlanStatus`], and the next good
//! input is served normally *as if the bad one never came*: planned (Ok or
//! BudgetExhausted), finite, warm (the warm start survived), on the last good map
//! (`cloud_sequence`), from the state it was given. At the end the daemon's counters
//! ([`riskplan_types::wire::PlannerStatus`]) account for every state and cloud, and
//! the number of fits equals the number of clouds accepted (a rejected cloud never
//! refits the map).
//!
//! One daemon per table (states, clouds), each in a private iceoryx2 namespace
//! (unique prefix and root; never iceoryx2's defaults), removed when the test ends.
//! The vehicle drives along its own plans: each good state is node 1 (50 ms) of the
//! previous plan, so the warm start is exercised as in operation.
//!
//! The daemon binary: `RISKPLAN_SERVICE_BIN`, else the one next to this test, else
//! built once with `$CARGO build --release -p riskplan-service --bin riskplan-service`.

use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use riskplan_client::PlannerClient;
use riskplan_service::cycle::PlannerConfig;
use riskplan_tests::service_bin;
use riskplan_types::cloud::{PointSettings, generate_points};
use riskplan_types::scenario::{Scenario, paper_case};
use riskplan_types::services::config_with_prefix;
use riskplan_types::wire::{
    CloudHeader, LabeledPoint, PlanStatus, PlannerStatus, Trajectory, VehicleState, WIRE_VERSION,
};

const WAIT: Duration = Duration::from_secs(120);
const MS: u64 = 1_000_000;
/// Node spacing of the default horizon (2.5 s / 50 intervals).
const NODE_NS: u64 = 50 * MS;
/// The daemon's `--max-points` in these tests.
const MAX_POINTS: usize = 5000;
/// The default `cycle.max_cloud_age_ms`.
const MAX_AGE_NS: u64 = 2000 * MS;

/// A private iceoryx2 namespace and its daemon; everything removed on drop.
struct Harness {
    instance: String,
    prefix: String,
    root: String,
    child: Option<Child>,
    /// The root's directory, removed on drop (after `Drop::drop` has stopped the
    /// daemon), also when the test fails.
    _root_dir: tempfile::TempDir,
}

impl Harness {
    fn start(args: &[&str]) -> (Self, PlannerClient) {
        static N: AtomicU32 = AtomicU32::new(0);
        let id = format!(
            "{}b{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        );
        let root_dir = tempfile::Builder::new()
            .prefix("riskplan-tests-bad-")
            .tempdir()
            .expect("root dir");
        let mut h = Self {
            instance: format!("bad{id}"),
            prefix: format!("rpbad{id}_"),
            root: format!("{}/", root_dir.path().display()),
            _root_dir: root_dir,
            child: None,
        };
        let config = config_with_prefix(&h.prefix, Some(&h.root)).expect("iceoryx2 config");
        let mut client = PlannerClient::connect_with_config(&h.instance, &config).expect("client");
        let child = Command::new(service_bin())
            .args(["--instance", &h.instance])
            .args(["--iceoryx-prefix", &h.prefix])
            .args(["--iceoryx-root", &h.root])
            .args(args)
            .env("RUST_LOG", "error")
            .stdin(Stdio::null())
            .spawn()
            .expect("spawning riskplan-service");
        let pid = child.id() as u64;
        h.child = Some(child);
        client
            .wait_status(WAIT, |s| s.pid == pid)
            .expect("the service comes up");
        (h, client)
    }

    fn alive(&mut self) -> bool {
        self.child
            .as_mut()
            .is_some_and(|c| matches!(c.try_wait(), Ok(None)))
    }
}

impl Drop for Harness {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
        if let Ok(dir) = std::fs::read_dir("/dev/shm") {
            for e in dir.flatten() {
                if e.file_name().to_string_lossy().starts_with(&self.prefix) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
    }
}

/// Paper case 1's cloud on a `spacing` grid, objects inflated by half the car's width.
fn cloud(s: &Scenario, spacing: f64) -> Vec<LabeledPoint> {
    let table = PlannerConfig::default().risk;
    let settings = PointSettings::default()
        .spacing(spacing)
        .inflate(0.5 * s.vehicle.width);
    let cloud = generate_points(s, &settings).expect("points");
    cloud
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
        .collect()
}

/// One client driving one daemon: it keeps the last planned answer (the vehicle
/// drives along it), the map's cloud and the counts the daemon must report.
struct Drive {
    client: PlannerClient,
    scenario: Scenario,
    points: Vec<LabeledPoint>,
    /// The last planned answer (the reference state is its node 0).
    last: Option<Trajectory>,
    /// Sequence of the last trajectory received.
    trajectory_seq: u64,
    /// The next state and cloud sequence numbers.
    state_seq: u64,
    cloud_seq: u64,
    /// The cloud the map in use was fitted from: (sequence, timestamp).
    map: Option<(u64, u64)>,
    /// Counts: states and clouds sent, clouds accepted, answers per status code.
    states_sent: u64,
    clouds_sent: u64,
    clouds_accepted: u64,
    counts: [u64; 16],
    /// The loss and supersede counters of the last answer.
    counters: [u64; 4],
    /// The case table with outcomes, printed at the end (`--nocapture`).
    log: Vec<String>,
}

impl Drive {
    fn new(client: PlannerClient) -> Self {
        let scenario = paper_case(1).expect("paper case 1");
        let points = cloud(&scenario, 1.0);
        assert!(points.len() <= MAX_POINTS);
        Self {
            client,
            scenario,
            points,
            last: None,
            trajectory_seq: 0,
            state_seq: 0,
            cloud_seq: 0,
            map: None,
            states_sent: 0,
            clouds_sent: 0,
            clouds_accepted: 0,
            counts: [0; 16],
            counters: [0; 4],
            log: Vec::new(),
        }
    }

    /// The reference time: the last planned state's timestamp.
    fn now(&self) -> u64 {
        self.last.map_or(10_000 * MS, |t| t.state_timestamp_ns)
    }

    /// A state newer than the reference (by 1 ms): what a bad state edits.
    fn probe_state(&mut self) -> VehicleState {
        self.state_seq += 1;
        let x = self.last.map_or_else(
            || {
                let e = &self.scenario.ego;
                [e.x, e.y, e.phi, e.v, e.delta]
            },
            |t| t.states[0],
        );
        VehicleState::new(self.state_seq, self.now() + MS, x)
    }

    /// A header of a good cloud, newer than the map's: what a bad cloud edits.
    fn probe_header(&mut self, n: usize) -> CloudHeader {
        self.cloud_seq += 1;
        let a = &self.scenario.area;
        let ts = self
            .map
            .map_or(self.now(), |(_, t)| (t + MS).max(self.now()));
        CloudHeader {
            version: WIRE_VERSION,
            reserved: 0,
            sequence: self.cloud_seq,
            timestamp_ns: ts,
            x_min: a.x_min,
            x_max: a.x_max,
            y_min: a.y_min,
            y_max: a.y_max,
            num_points: n as u64,
        }
    }

    /// Sends a state and returns its answer (the next trajectory: one per state).
    fn send_state(&mut self, s: &VehicleState) -> Trajectory {
        self.client.publish_state(s).expect("publish state");
        self.states_sent += 1;
        let t = self
            .client
            .wait_trajectory(self.trajectory_seq, WAIT)
            .expect("an answer");
        self.trajectory_seq = t.sequence;
        assert_eq!(t.version, WIRE_VERSION);
        assert_eq!(t.state_sequence, s.sequence, "the answer echoes the state");
        assert_eq!(t.state_timestamp_ns, s.timestamp_ns);
        assert!(t.is_finite(), "no NaN out: {s:?}");
        assert!(t.num_nodes > 1, "a trajectory");
        assert_within_bounds(&t);
        self.counters = counters(&t);
        if let Some(c) = self.counts.get_mut(t.status as usize) {
            *c += 1;
        }
        t
    }

    fn send_cloud(&mut self, h: &CloudHeader, points: &[LabeledPoint]) {
        self.client
            .publish_points_with_header(h, points)
            .expect("publish cloud");
        self.clouds_sent += 1;
        riskplan_tests::wait_clouds_finished(&mut self.client, self.clouds_sent);
    }

    /// A good cloud (the map from now on).
    fn good_cloud(&mut self) {
        let pts = std::mem::take(&mut self.points);
        let h = self.probe_header(pts.len());
        self.send_cloud(&h, &pts);
        self.points = pts;
        self.accepted(&h);
    }

    fn accepted(&mut self, h: &CloudHeader) {
        self.map = Some((h.sequence, h.timestamp_ns));
        self.clouds_accepted += 1;
    }

    /// The next good state: node 1 of the last plan, 50 ms later. Asserts it is served
    /// normally: planned, warm, on the map in use, from that very state.
    fn good_state(&mut self, case: &str) -> Trajectory {
        if self
            .map
            .is_some_and(|(_, ts)| self.now() + NODE_NS > ts + MAX_AGE_NS / 2)
        {
            self.good_cloud(); // keep the map fresh
        }
        self.state_seq += 1;
        let (ts, x) = match &self.last {
            Some(t) => (t.state_timestamp_ns + NODE_NS, t.states[1]),
            None => {
                let e = &self.scenario.ego;
                (self.now(), [e.x, e.y, e.phi, e.v, e.delta])
            }
        };
        let s = VehicleState::new(self.state_seq, ts, x);
        let t = self.send_state(&s);
        self.check_served(case, &s, &t);
        t
    }

    fn check_served(&mut self, case: &str, s: &VehicleState, t: &Trajectory) {
        let status = t.plan_status();
        assert!(
            status.is_some_and(|st| st.is_planned()),
            "after `{case}`: the next good input is planned, got {status:?}"
        );
        assert_eq!(
            Some(t.cloud_sequence),
            self.map.map(|m| m.0),
            "after `{case}`: planned on the last good map"
        );
        if self.last.is_some() {
            assert_eq!(t.warm_start, 1, "after `{case}`: the warm start is kept");
        }
        let mut x0 = s.as_array();
        x0[3] = x0[3].max(0.0);
        assert_eq!(t.node_states()[0], x0, "after `{case}`: from its state");
        self.last = Some(*t);
    }

    fn record(&mut self, table: &str, case: &str, expected: &str, got: Option<PlanStatus>) {
        self.log.push(format!(
            "| {table} | {case} | {expected} | {got:?}, next good input served |"
        ));
    }

    /// The daemon's counters agree with what was sent and answered.
    fn check_counters(&mut self) -> PlannerStatus {
        let served = self.states_sent;
        let st = self
            .client
            .wait_status(WAIT, |st| st.cycles_served >= served)
            .expect("status");
        assert_eq!(st.cycles_served, self.states_sent, "every state answered");
        assert_eq!(st.superseded_states, 0);
        assert_eq!(st.clouds_received, self.clouds_sent, "every cloud taken");
        assert_eq!(st.superseded_clouds, 0);
        assert_eq!(
            st.fits, self.clouds_accepted,
            "a fit per accepted cloud, none per rejected one"
        );
        assert_eq!(st.status_counts, self.counts, "answers per status");
        assert_eq!(st.deadline_misses, 0, "budget of the tests is generous");
        st
    }
}

/// The loss and supersede counters an answer carries.
fn counters(t: &Trajectory) -> [u64; 4] {
    [
        t.dropped_states,
        t.dropped_clouds,
        t.superseded_states,
        t.superseded_clouds,
    ]
}

/// A rejected input moved no counter but the rejections' (`status_counts`): the
/// answers after it carry the loss and supersede counters of the one before it.
fn assert_moved_nothing(case: &str, before: [u64; 4], t: &Trajectory) {
    assert_eq!(
        counters(t),
        before,
        "`{case}`: [dropped states, dropped clouds, superseded states, superseded clouds]"
    );
}

/// What leaves the planner keeps the bounds it claims exactly: speeds >= 0, controls
/// and steering angles within the vehicle's limits.
fn assert_within_bounds(t: &Trajectory) {
    let v = PlannerConfig::default().vehicle;
    for x in t.node_states() {
        assert!(x[3] >= 0.0, "node speed {} < 0", x[3]);
        assert!(
            (v.steer_min..=v.steer_max).contains(&x[4]),
            "steering {}",
            x[4]
        );
    }
    for u in t.node_controls() {
        assert!(
            (v.accel_min..=v.accel_max).contains(&u[0]),
            "acceleration {}",
            u[0]
        );
        assert!(
            (v.steer_min..=v.steer_max).contains(&u[1]),
            "steering command {}",
            u[1]
        );
    }
}

type StateEdit = fn(&mut VehicleState, &Drive);

/// The state table: (case, edit of a good state, documented status; `None` = planned).
fn state_cases() -> Vec<(&'static str, StateEdit, Option<PlanStatus>)> {
    use PlanStatus::*;
    vec![
        ("version 0", |s, _| s.version = 0, Some(VersionMismatch)),
        (
            "version 1 (the old wire)",
            |s, _| s.version = 1,
            Some(VersionMismatch),
        ),
        (
            "next version",
            |s, _| s.version = WIRE_VERSION + 1,
            Some(VersionMismatch),
        ),
        ("v_ref NaN", |s, _| s.v_ref = f64::NAN, Some(NonFinite)),
        (
            "v_ref -inf",
            |s, _| s.v_ref = f64::NEG_INFINITY,
            Some(NonFinite),
        ),
        (
            "v_ref above max_speed",
            |s, _| s.v_ref = 1e6,
            Some(InvalidState),
        ),
        ("v_ref given (planned)", |s, _| s.v_ref = 5.0, None),
        ("v_ref not given (planned)", |s, _| s.v_ref = -1.0, None),
        (
            "version u32::MAX",
            |s, _| s.version = u32::MAX,
            Some(VersionMismatch),
        ),
        ("reserved != 0 (ignored)", |s, _| s.reserved = 7, None),
        ("x NaN", |s, _| s.x = f64::NAN, Some(NonFinite)),
        (
            "all NaN, sequence 2^62",
            |s, _| {
                (s.x, s.y, s.phi, s.v, s.delta) =
                    (f64::NAN, f64::NAN, f64::NAN, f64::NAN, f64::NAN);
                s.sequence = 1 << 62
            },
            Some(NonFinite),
        ),
        (
            "x outside the area, sequence 2^62",
            |s, _| {
                s.x = 1000.0;
                s.sequence = 1 << 62
            },
            Some(InvalidState),
        ),
        ("x +inf", |s, _| s.x = f64::INFINITY, Some(NonFinite)),
        ("y -inf", |s, _| s.y = f64::NEG_INFINITY, Some(NonFinite)),
        ("phi NaN", |s, _| s.phi = f64::NAN, Some(NonFinite)),
        ("v +inf", |s, _| s.v = f64::INFINITY, Some(NonFinite)),
        ("v NaN", |s, _| s.v = f64::NAN, Some(NonFinite)),
        (
            "delta -inf",
            |s, _| s.delta = f64::NEG_INFINITY,
            Some(NonFinite),
        ),
        ("x huge (1e300)", |s, _| s.x = 1e300, Some(InvalidState)),
        ("x = f64::MAX", |s, _| s.x = f64::MAX, Some(InvalidState)),
        (
            "x outside the area",
            |s, _| s.x = 1000.0,
            Some(InvalidState),
        ),
        ("y below the area", |s, _| s.y = -100.0, Some(InvalidState)),
        (
            "x inside the area, within the body margin",
            |s, _| s.x = 34.0,
            Some(InvalidState),
        ),
        ("v = -1 m/s", |s, _| s.v = -1.0, Some(InvalidState)),
        ("v = -f64::MAX", |s, _| s.v = -f64::MAX, Some(InvalidState)),
        ("v huge (1e6 m/s)", |s, _| s.v = 1e6, Some(InvalidState)),
        (
            "delta > steer_max",
            |s, _| s.delta = 0.41,
            Some(InvalidState),
        ),
        (
            "delta < steer_min",
            |s, _| s.delta = -0.41,
            Some(InvalidState),
        ),
        ("phi huge (1e300)", |s, _| s.phi = 1e300, Some(InvalidState)),
        ("phi 1e5 rad", |s, _| s.phi = -1e5, Some(InvalidState)),
        (
            "timestamp = last planned (duplicate)",
            |s, d| s.timestamp_ns = d.now(),
            Some(StateOutOfOrder),
        ),
        (
            "timestamp older than the last planned",
            |s, d| s.timestamp_ns = d.now() - MS,
            Some(StateOutOfOrder),
        ),
        (
            "timestamp 0",
            |s, _| s.timestamp_ns = 0,
            Some(StateOutOfOrder),
        ),
        (
            "timestamp u64::MAX",
            |s, _| s.timestamp_ns = u64::MAX,
            Some(StaleCloud),
        ),
        (
            "timestamp 10 s ahead",
            |s, d| s.timestamp_ns = d.now() + 10_000 * MS,
            Some(StaleCloud),
        ),
        (
            "timestamp 10 s ahead, sequence 2^62",
            |s, d| {
                s.timestamp_ns = d.now() + 10_000 * MS;
                s.sequence = 1 << 62
            },
            Some(StaleCloud),
        ),
        (
            "sequence duplicate (newer time)",
            |s, _| s.sequence -= 1,
            None,
        ),
        ("sequence 0 (restart)", |s, _| s.sequence = 0, None),
        ("sequence u64::MAX", |s, _| s.sequence = u64::MAX, None),
        ("v = -0.05 m/s (standstill noise)", |s, _| s.v = -0.05, None),
    ]
}

#[test]
fn every_bad_state_field_gets_its_status_and_changes_nothing() {
    let (mut h, client) = Harness::start(&["--max-points", "5000", "--budget-ms", "5000"]);
    let mut d = Drive::new(client);
    // Before any cloud.
    let s = d.probe_state();
    let t = d.send_state(&s);
    assert_eq!(t.plan_status(), Some(PlanStatus::NoCloud));
    d.record("state", "no cloud yet", "NoCloud", t.plan_status());
    d.good_cloud();
    d.good_state("start");
    // A rejected state numbered 2^62 does not hide a real gap of 5 right after it.
    let before = d.counters;
    let mut s = d.probe_state();
    (s.x, s.sequence) = (f64::NAN, 1 << 62);
    assert_eq!(d.send_state(&s).plan_status(), Some(PlanStatus::NonFinite));
    d.state_seq += 5;
    d.good_state("a gap of 5 after sequence 2^62");
    assert_eq!(d.counters[0], before[0] + 5, "the gap of 5 is counted");
    d.record(
        "state",
        "NaN, sequence 2^62, then a gap of 5",
        "dropped_states +5",
        None,
    );
    for (case, edit, expected) in state_cases() {
        let before = d.counters;
        let mut s = d.probe_state();
        edit(&mut s, &d);
        let t = d.send_state(&s);
        match expected {
            Some(status) => {
                assert_eq!(t.plan_status(), Some(status), "state case `{case}`");
                assert_moved_nothing(case, before, &t);
                assert_eq!(t.stage, riskplan_types::wire::stage::FALLBACK);
                assert!(
                    t.node_states().iter().all(|x| x[3] >= 0.0),
                    "`{case}`: the fallback never reverses"
                );
                d.record("state", case, &format!("{status:?}"), t.plan_status());
                let t = d.good_state(case);
                assert_moved_nothing(case, before, &t);
            }
            None => {
                d.check_served(case, &s, &t);
                d.record("state", case, "planned", t.plan_status());
                d.good_state(case);
            }
        }
    }
    d.record(
        "state",
        "5 sequence numbers skipped",
        "dropped_states 5",
        None,
    );
    d.check_counters();
    assert!(h.alive(), "the service survived every bad state");
    eprintln!("{}", d.log.join("\n"));
}

type CloudEdit = fn(&mut CloudHeader, &mut Vec<LabeledPoint>, &Drive);

fn point(x: f32, y: f32, class: u32) -> LabeledPoint {
    LabeledPoint::new(x, y, class)
}

/// The cloud table: (case, edit of a good cloud, documented status; `None` = accepted).
fn cloud_cases() -> Vec<(&'static str, CloudEdit, Option<PlanStatus>)> {
    use PlanStatus::*;
    vec![
        ("version 0", |h, _, _| h.version = 0, Some(VersionMismatch)),
        (
            "version 1 (the old wire)",
            |h, _, _| h.version = 1,
            Some(VersionMismatch),
        ),
        (
            "next version",
            |h, _, _| h.version = WIRE_VERSION + 1,
            Some(VersionMismatch),
        ),
        ("reserved != 0 (ignored)", |h, _, _| h.reserved = 1, None),
        ("x_min NaN", |h, _, _| h.x_min = f64::NAN, Some(NonFinite)),
        (
            "x_max +inf",
            |h, _, _| h.x_max = f64::INFINITY,
            Some(NonFinite),
        ),
        (
            "y_min -inf",
            |h, _, _| h.y_min = f64::NEG_INFINITY,
            Some(NonFinite),
        ),
        ("y_max NaN", |h, _, _| h.y_max = f64::NAN, Some(NonFinite)),
        (
            "x inverted",
            |h, _, _| std::mem::swap(&mut h.x_min, &mut h.x_max),
            Some(InvalidArea),
        ),
        (
            "y inverted",
            |h, _, _| std::mem::swap(&mut h.y_min, &mut h.y_max),
            Some(InvalidArea),
        ),
        ("zero width", |h, _, _| h.x_max = h.x_min, Some(InvalidArea)),
        (
            "zero height",
            |h, _, _| h.y_min = h.y_max,
            Some(InvalidArea),
        ),
        (
            "huge area (+-1e300)",
            |h, _, _| (h.x_min, h.x_max) = (-1e300, 1e300),
            Some(InvalidArea),
        ),
        (
            "area too large for max_coefficients",
            |h, _, _| h.x_max = h.x_min + 5000.0,
            Some(InvalidArea),
        ),
        (
            "area 1e9 m from the origin",
            |h, _, _| (h.x_min, h.x_max) = (1e9, 1e9 + 60.0),
            Some(InvalidArea),
        ),
        (
            "zero points",
            |h, p, _| {
                p.clear();
                h.num_points = 0
            },
            Some(EmptyCloud),
        ),
        (
            "zero points, num_points 5",
            |h, p, _| {
                p.clear();
                h.num_points = 5
            },
            Some(EmptyCloud),
        ),
        (
            "num_points = len + 1",
            |h, _, _| h.num_points += 1,
            Some(CloudOverCapacity),
        ),
        (
            "num_points = len - 1",
            |h, _, _| h.num_points -= 1,
            Some(CloudOverCapacity),
        ),
        (
            "num_points u64::MAX",
            |h, _, _| h.num_points = u64::MAX,
            Some(CloudOverCapacity),
        ),
        (
            "max_points + 1 points",
            |h, p, _| {
                p.resize(MAX_POINTS + 1, point(0.0, 17.0, 0));
                h.num_points = p.len() as u64
            },
            Some(CloudOverCapacity),
        ),
        (
            "a point x NaN",
            |_, p, _| p[7].x = f32::NAN,
            Some(PointsOutsideArea),
        ),
        (
            "a point y +inf",
            |_, p, _| p[8].y = f32::INFINITY,
            Some(PointsOutsideArea),
        ),
        (
            "a point x -inf",
            |_, p, _| p[9].x = f32::NEG_INFINITY,
            Some(PointsOutsideArea),
        ),
        (
            "a point x f32::MAX",
            |_, p, _| p[10].x = f32::MAX,
            Some(PointsOutsideArea),
        ),
        (
            "a point vx NaN",
            |_, p, _| p[14].vx = f32::NAN,
            Some(PointsOutsideArea),
        ),
        (
            "a point vy -inf",
            |_, p, _| p[15].vy = f32::NEG_INFINITY,
            Some(PointsOutsideArea),
        ),
        (
            "a point vx 1e6 m/s (absurd)",
            |_, p, _| p[16].vx = 1e6,
            Some(PointsOutsideArea),
        ),
        (
            "a point at 101 m/s (above MAX_POINT_SPEED)",
            |_, p, _| (p[17].vx, p[17].vy) = (71.5, -71.5),
            Some(PointsOutsideArea),
        ),
        (
            "every point moving at 30 m/s (accepted)",
            |_, p, _| p.iter_mut().for_each(|q| (q.vx, q.vy) = (-30.0, 0.5)),
            None,
        ),
        (
            "a point 1 m right of the area",
            |_, p, _| p[11].x = 36.0,
            Some(PointsOutsideArea),
        ),
        (
            "a point 1 m below the area",
            |_, p, _| p[12].y = -6.0,
            Some(PointsOutsideArea),
        ),
        (
            "class 8 (one past the default table)",
            |_, p, _| p[13].class = riskplan_types::wire::DEFAULT_CLASSES.len() as u32,
            Some(UnknownClass),
        ),
        (
            "class u32::MAX",
            |_, p, _| p[14].class = u32::MAX,
            Some(UnknownClass),
        ),
        (
            "timestamp = the map's (duplicate delivery)",
            |h, _, d| {
                let (seq, ts) = d.map.expect("a map");
                (h.sequence, h.timestamp_ns) = (seq, ts)
            },
            Some(StaleCloud),
        ),
        (
            "timestamp older than the map's",
            |h, _, d| h.timestamp_ns = d.map.expect("a map").1 - MS,
            Some(StaleCloud),
        ),
        (
            "timestamp 3 s older than the map's (beyond max_cloud_age)",
            |h, _, d| h.timestamp_ns = d.map.expect("a map").1 - 3 * MAX_AGE_NS / 2,
            Some(StaleCloud),
        ),
        (
            "timestamp 0",
            |h, _, _| h.timestamp_ns = 0,
            Some(StaleCloud),
        ),
        (
            "a point outside, sequence 2^62",
            |h, p, _| {
                p[0].x = (h.x_max + 1.0) as f32;
                h.sequence = 1 << 62
            },
            Some(PointsOutsideArea),
        ),
        (
            "sequence duplicate (newer time)",
            |h, _, d| h.sequence = d.map.expect("a map").0,
            None,
        ),
        ("sequence 1 (restart)", |h, _, _| h.sequence = 1, None),
        ("sequence u64::MAX", |h, _, _| h.sequence = u64::MAX, None),
        (
            "points on the area's boundary",
            |h, p, _| {
                p[0] = point(h.x_min as f32, h.y_min as f32, 0);
                p[1] = point(h.x_max as f32, h.y_max as f32, 1)
            },
            None,
        ),
    ]
}

#[test]
fn every_bad_cloud_field_gets_its_status_and_keeps_the_last_good_map() {
    let (mut h, client) = Harness::start(&["--max-points", "5000", "--budget-ms", "5000"]);
    let mut d = Drive::new(client);
    // Before any good cloud: a rejected cloud's status answers every state.
    let mut pts = d.points.clone();
    pts[3].class = 99;
    let head = d.probe_header(pts.len());
    d.send_cloud(&head, &pts);
    for _ in 0..2 {
        let s = d.probe_state();
        let t = d.send_state(&s);
        assert_eq!(t.plan_status(), Some(PlanStatus::UnknownClass));
        assert_eq!(t.cloud_sequence, head.sequence);
    }
    d.record(
        "cloud",
        "rejected before any good cloud (2 states)",
        "UnknownClass on each",
        Some(PlanStatus::UnknownClass),
    );
    d.good_cloud();
    d.good_state("start");
    // More points than the publisher's initial slice (4096): accepted.
    let big = cloud(&d.scenario, 0.8);
    assert!(big.len() > 4096 && big.len() <= MAX_POINTS, "{}", big.len());
    let head = d.probe_header(big.len());
    d.send_cloud(&head, &big);
    d.accepted(&head);
    let t = d.good_state("4097+ points");
    d.record(
        "cloud",
        "more than 4096 points",
        "accepted",
        t.plan_status(),
    );

    for (case, edit, expected) in cloud_cases() {
        let before = d.counters;
        let mut pts = d.points.clone();
        let mut head = d.probe_header(pts.len());
        edit(&mut head, &mut pts, &d);
        d.send_cloud(&head, &pts);
        match expected {
            Some(status) => {
                // The next state reports the rejection once (a fallback) ...
                let s = d.probe_state();
                let t = d.send_state(&s);
                assert_eq!(t.plan_status(), Some(status), "cloud case `{case}`");
                assert_eq!(t.cloud_sequence, head.sequence, "`{case}`: names the cloud");
                assert_eq!(t.stage, riskplan_types::wire::stage::FALLBACK);
                assert_moved_nothing(case, before, &t);
                d.record("cloud", case, &format!("{status:?}"), t.plan_status());
                // ... and the one after it is planned on the last good map, warm.
                let t = d.good_state(case);
                assert_moved_nothing(case, before, &t);
            }
            None => {
                d.accepted(&head);
                d.record("cloud", case, "accepted", None);
                d.good_state(case);
            }
        }
    }
    // A cloud from the future (a corrupt timestamp, or the clock jumped) is taken: the
    // planner cannot tell the two apart. States are answered StaleCloud until a cloud
    // with a sane time replaces it; then they are planned again, warm.
    let ahead = d.now() + 10_000 * MS;
    for (case, ts) in [
        ("timestamp 10 s ahead (taken, states stale)", ahead),
        ("timestamp u64::MAX (taken, states stale)", u64::MAX),
    ] {
        let mut head = d.probe_header(d.points.len());
        head.timestamp_ns = ts;
        let pts = d.points.clone();
        d.send_cloud(&head, &pts);
        d.clouds_accepted += 1;
        let s = d.probe_state();
        let t = d.send_state(&s);
        assert_eq!(t.plan_status(), Some(PlanStatus::StaleCloud), "{case}");
        assert_eq!(t.cloud_sequence, head.sequence, "{case}");
        d.record("cloud", case, "StaleCloud", t.plan_status());
        d.good_cloud();
        d.good_state(case);
    }
    d.check_counters();
    assert!(h.alive(), "the service survived every bad cloud");
    eprintln!("{}", d.log.join("\n"));
}
