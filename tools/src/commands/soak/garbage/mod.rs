//! `riskplan soak --garbage`: garbage inputs against the private service, each followed
//! by valid ones that must be served as if it never came.
//!
//! Round `i` (of `--cycles`, or until `--max-seconds`) sends one garbage input from
//! [`inputs`] (seeded by `--seed`; the kinds and their expected statuses are listed
//! there), then:
//! - after a garbage **state**: the next valid state;
//! - after a garbage **cloud**: a valid state, which must report the cloud's rejection
//!   (its status, its sequence in `cloud_sequence`; `PlanStatus` docs: a rejected cloud
//!   is answered once, by the next state), then the next valid state.
//!
//! The valid timeline is the normal soak's case with an open-loop ego (the scripted
//! path, so the inputs are the same for a seed whatever the answers): sequence numbers
//! 1, 2, ..., timestamps +100 ms, a valid cloud of the ring every `--cloud-every` valid
//! states. Every input is awaited (its answer, or the cloud finished) before the next.
//!
//! Checked, each failure naming the input kind (exit 1 otherwise):
//! - a garbage state is answered (its own sequence echoed) with its kind's status;
//! - a valid state is answered finite with >= 2 nodes, in the same status class
//!   (planned, solver fallback, rejected) as an in-process [`Planner`] given only the
//!   valid inputs gives it: the valid state as without the garbage;
//! - no answer holds NaN or an infinity;
//! - after every input, the status topic's invariant `states_received == cycles_served
//!   - timer_cycles + superseded_states + failed_cycles` holds, and exactly the
//!   counters the input should move moved ([`checks`]): a garbage sequence number
//!   must not move `dropped_states` or `dropped_clouds`.

mod checks;
mod inputs;
mod report;

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use riskplan_client::{ClientError, CloudInfo};
use riskplan_service::cycle::Planner;
use riskplan_types::wire::{
    CloudHeader, LabeledPoint, PlanStatus, PlannerStatus, Trajectory, VehicleState, WIRE_VERSION,
};

use self::checks::{Failures, Moves, counter_moves, invariant};
use self::inputs::{Garbage, Input, Kind, Limits, Timeline};
use self::report::{GarbageReport, KindReport};
use super::run::Setup;
use super::{Args, CYCLE_DT};
use crate::harness::sim::{ego_array, open_loop_ego};

/// Runs the garbage soak, prints its report; an error (exit 1) if a check failed.
pub(super) fn run(args: &Args) -> Result<()> {
    let report = GarbageSoak::start(args)?.run()?;
    print!("{}", report::summary(&report));
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&report).context("encoding the report")?;
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
        println!("report: {}", path.display());
    }
    if !report.failures.is_empty() {
        bail!("garbage soak failed: {}", report.failures.join("; "));
    }
    Ok(())
}

/// The status class of an answer: what "served as without the garbage" compares.
fn class(status: Option<PlanStatus>) -> &'static str {
    match status {
        Some(s) if s.is_planned() => "planned",
        Some(PlanStatus::Fallback | PlanStatus::SolverFailed) => "solver fallback",
        Some(_) => "rejected",
        None => "unknown status",
    }
}

fn status_name(code: u32) -> String {
    PlanStatus::from_u32(code).map_or_else(|| format!("code {code}"), |s| format!("{s:?}"))
}

/// What came just before a valid state.
#[derive(Debug, Clone, Copy)]
enum After {
    Start,
    State(Kind),
    /// A garbage cloud of this kind and sequence: this state reports its rejection.
    Cloud(Kind, u64),
    /// The valid state after the one that reported a garbage cloud.
    CloudReported(Kind),
}

impl After {
    fn name(self) -> &'static str {
        match self {
            After::Start => "start",
            After::State(k) | After::Cloud(k, _) | After::CloudReported(k) => k.name(),
        }
    }
}

/// The service as the valid inputs alone would leave it: the same daemon code in
/// this process, given the valid clouds and the valid states the service planned on.
struct Reference {
    planner: Planner,
    budget: Duration,
    out: Box<Trajectory>,
}

impl Reference {
    fn plan(&mut self, state: &VehicleState) -> Option<PlanStatus> {
        self.planner.plan(state, self.budget, &mut self.out);
        self.out.plan_status()
    }
}

/// The garbage soak while it runs.
struct GarbageSoak<'a> {
    args: &'a Args,
    setup: Setup,
    reference: Reference,
    garbage: Garbage,
    /// The open-loop ego's state at each frame of an episode.
    script: Vec<[f64; 5]>,
    /// Valid states sent so far (the next one's sequence is this + 1).
    valid_states: u64,
    valid_clouds: u64,
    cloud_due: bool,
    /// Timestamps of the last valid state and cloud, and of the newest state planned.
    last_state_ns: u64,
    map_ns: u64,
    planned_ns: Option<u64>,
    /// Trajectory sequence of the last answer (the next answer's is greater).
    last_answer: u64,
    status: PlannerStatus,
    timeout: Duration,
    kinds: BTreeMap<Kind, KindReport>,
    valid_statuses: BTreeMap<String, u64>,
    failures: Failures,
    interrupted: bool,
}

/// How a round ended.
enum Flow {
    Next,
    Stop,
}

impl<'a> GarbageSoak<'a> {
    fn start(args: &'a Args) -> Result<Self> {
        let mut setup = Setup::new(args)?;
        let timeout = Duration::from_secs_f64(args.timeout);
        let status = setup
            .conn
            .client
            .wait_status(timeout, |_| true)
            .context("waiting for the service's first status")?;
        let s = &setup.scenario;
        let script = (0..args.episode_frames)
            .map(|k| ego_array(&open_loop_ego(&s.vehicle, &s.ego, k as f64 * CYCLE_DT)))
            .collect();
        let config = setup.config.clone();
        let budget = Duration::from_nanos(config.budget_ns()).mul_f64(0.85);
        let limits = Limits::new(&config, setup.workload.area);
        Ok(Self {
            args,
            reference: Reference {
                planner: Planner::new(config).context("the reference planner")?,
                budget,
                out: Box::default(),
            },
            garbage: Garbage::new(args.seed, limits),
            script,
            valid_states: 0,
            valid_clouds: 0,
            cloud_due: false,
            last_state_ns: 0,
            map_ns: 0,
            planned_ns: None,
            last_answer: status.cycles_served,
            status,
            timeout,
            kinds: BTreeMap::new(),
            valid_statuses: BTreeMap::new(),
            failures: Failures::default(),
            interrupted: false,
            setup,
        })
    }

    /// The rounds, then the report.
    fn run(mut self) -> Result<GarbageReport> {
        let started = Instant::now();
        let mut rounds = 0;
        let mut flow = self.valid_state(After::Start)?;
        while matches!(flow, Flow::Next) && rounds < self.args.cycles {
            if self
                .args
                .max_seconds
                .is_some_and(|s| started.elapsed().as_secs_f64() >= s)
            {
                break;
            }
            if self.setup.conn.client.termination_requested() {
                self.interrupted = true;
                break;
            }
            flow = self.round()?;
            rounds += 1;
        }
        Ok(self.report(rounds, started.elapsed().as_secs_f64()))
    }

    /// One garbage input and the valid states after it.
    fn round(&mut self) -> Result<Flow> {
        let n = self.valid_states as usize;
        let at = Timeline {
            last_state_ns: self.last_state_ns,
            map_ns: self.map_ns,
            next_state: self.script[n % self.script.len()],
        };
        let w = &self.setup.workload;
        let ring = &w.clouds[self.valid_clouds as usize % w.clouds.len()];
        let (kind, input) = self.garbage.next(&at, ring);
        self.kinds.entry(kind).or_default().sent += 1;
        match input {
            Input::State(s) => {
                if let Flow::Stop = self.garbage_state(kind, &s)? {
                    return Ok(Flow::Stop);
                }
                self.valid_state(After::State(kind))
            }
            Input::Cloud(h, points) => {
                if let Flow::Stop = self.garbage_cloud(kind, &h, &points)? {
                    return Ok(Flow::Stop);
                }
                if let Flow::Stop = self.valid_state(After::Cloud(kind, h.sequence))? {
                    return Ok(Flow::Stop);
                }
                self.valid_state(After::CloudReported(kind))
            }
        }
    }

    /// Sends a garbage state and checks its answer and the counters.
    fn garbage_state(&mut self, kind: Kind, s: &VehicleState) -> Result<Flow> {
        let what = format!(
            "garbage state `{}` (sequence {:#x}, timestamp {:#x})",
            kind.name(),
            s.sequence,
            s.timestamp_ns
        );
        self.setup
            .conn
            .client
            .publish_state(s)
            .context("publishing a garbage state")?;
        let Some(a) = self.answer(kind.name(), &what)? else {
            return Ok(Flow::Stop);
        };
        let name = status_name(a.status);
        *self
            .kinds
            .entry(kind)
            .or_default()
            .statuses
            .entry(name.clone())
            .or_default() += 1;
        let out_of_order = self.planned_ns.is_some_and(|p| s.timestamp_ns <= p);
        let status = a.plan_status();
        let ok = match kind {
            Kind::StateOutOfOrder if !out_of_order => status.is_some_and(|s| !s.is_planned()),
            _ => status == Some(kind.status()),
        };
        if !ok {
            let want = format!("{:?}", kind.status());
            self.fail(
                "status",
                kind.name(),
                format!("{what} answered {name}, expected {want}"),
            );
        }
        if a.state_sequence != s.sequence {
            let got = a.state_sequence;
            self.fail(
                "echo",
                kind.name(),
                format!("{what} answered for state {got:#x}"),
            );
        }
        self.check_usable(&a, kind.name(), &what);
        self.settle(kind.name(), &what, Moves::State { code: a.status })
    }

    /// Sends a garbage cloud and waits until the service is done with it.
    fn garbage_cloud(
        &mut self,
        kind: Kind,
        h: &CloudHeader,
        points: &[LabeledPoint],
    ) -> Result<Flow> {
        let what = format!(
            "garbage cloud `{}` (sequence {:#x}, {} points, num_points {:#x})",
            kind.name(),
            h.sequence,
            points.len(),
            h.num_points
        );
        self.setup
            .conn
            .client
            .publish_points_with_header(h, points)
            .context("publishing a garbage cloud")?;
        self.settle(kind.name(), &what, Moves::Cloud { valid: false })
    }

    /// The next valid state of the timeline (with the valid cloud due before it, unless
    /// it must report a garbage cloud), and the checks of its answer.
    fn valid_state(&mut self, after: After) -> Result<Flow> {
        let n = self.valid_states;
        let ts = 1_000_000_000 + n * (CYCLE_DT * 1e9) as u64;
        self.cloud_due |= n.is_multiple_of(self.args.cloud_every as u64);
        if self.cloud_due
            && !matches!(after, After::Cloud(..))
            && let Flow::Stop = self.valid_cloud(ts)?
        {
            return Ok(Flow::Stop);
        }
        let state = VehicleState::new(n + 1, ts, self.script[n as usize % self.script.len()]);
        self.valid_states += 1;
        self.last_state_ns = ts;
        let what = format!("valid state {} after `{}`", n + 1, after.name());
        let client = &mut self.setup.conn.client;
        client.publish_state(&state).context("publishing a state")?;
        let Some(a) = self.answer(after.name(), &what)? else {
            return Ok(Flow::Stop);
        };
        *self
            .valid_statuses
            .entry(status_name(a.status))
            .or_default() += 1;
        if a.state_sequence != state.sequence {
            let got = a.state_sequence;
            self.fail(
                "echo",
                after.name(),
                format!("{what} answered for state {got}"),
            );
        }
        self.check_usable(&a, after.name(), &what);
        self.check_as_without_garbage(after, &state, &a, &what);
        if a.plan_status().is_some_and(PlanStatus::is_planned) {
            self.planned_ns = Some(ts);
        }
        self.settle(after.name(), &what, Moves::State { code: a.status })
    }

    /// The answer to a valid state against what it would be without the garbage: the
    /// rejection of the garbage cloud before it, or the reference planner's class.
    fn check_as_without_garbage(
        &mut self,
        after: After,
        state: &VehicleState,
        a: &Trajectory,
        what: &str,
    ) {
        let got = a.plan_status();
        if let After::Cloud(kind, seq) = after {
            // The service did not plan on this state (it answered the cloud): neither does
            // the reference.
            if got != Some(kind.status()) || a.cloud_sequence != seq {
                self.fail(
                    "cloud rejection",
                    kind.name(),
                    format!(
                        "{what} answered {} for cloud {:#x}, expected {:?} for the garbage cloud {seq:#x}",
                        status_name(a.status),
                        a.cloud_sequence,
                        kind.status()
                    ),
                );
            }
            return;
        }
        let want = self.reference.plan(state);
        if class(got) != class(want) {
            self.fail(
                "valid state",
                after.name(),
                format!(
                    "{what} answered {} ({}), without the garbage {} ({})",
                    status_name(a.status),
                    class(got),
                    want.map_or_else(|| "?".to_string(), |s| format!("{s:?}")),
                    class(want)
                ),
            );
        }
    }

    /// Publishes the next valid cloud of the ring, stamped `ts`, and waits for its map.
    fn valid_cloud(&mut self, ts: u64) -> Result<Flow> {
        let w = &self.setup.workload;
        let points = &w.clouds[self.valid_clouds as usize % w.clouds.len()];
        let a = w.area;
        let info = CloudInfo {
            timestamp_ns: ts,
            x_min: a.x_min,
            x_max: a.x_max,
            y_min: a.y_min,
            y_max: a.y_max,
        };
        let client = &mut self.setup.conn.client;
        let sequence = client
            .publish_points(points, info)
            .context("publishing a cloud")?;
        let header = CloudHeader {
            version: WIRE_VERSION,
            reserved: 0,
            sequence,
            timestamp_ns: ts,
            x_min: a.x_min,
            x_max: a.x_max,
            y_min: a.y_min,
            y_max: a.y_max,
            num_points: points.len() as u64,
        };
        self.reference.planner.on_cloud(&header, points);
        self.valid_clouds += 1;
        self.cloud_due = false;
        self.map_ns = ts;
        let what = format!("valid cloud {sequence}");
        self.settle("valid", &what, Moves::Cloud { valid: true })
    }

    /// The next answer (`None`: none came, recorded as a failure; the run stops).
    fn answer(&mut self, kind: &str, what: &str) -> Result<Option<Trajectory>> {
        let client = &mut self.setup.conn.client;
        match client.wait_trajectory(self.last_answer, self.timeout) {
            Ok(a) => {
                self.last_answer = a.sequence;
                Ok(Some(a))
            }
            Err(ClientError::Interrupted) => {
                self.interrupted = true;
                Ok(None)
            }
            Err(e @ (ClientError::Timeout { .. } | ClientError::ServiceRestarted { .. })) => {
                self.fail("answer", kind, format!("{what}: {e}"));
                Ok(None)
            }
            Err(e) => Err(e).with_context(|| {
                format!(
                    "waiting for the answer to {what}\n{}",
                    self.setup.conn.spawned.log_tail()
                )
            }),
        }
    }

    /// An answer must be usable: a known status, finite, at least 2 nodes.
    fn check_usable(&mut self, a: &Trajectory, kind: &str, what: &str) {
        if !a.is_finite() {
            self.fail(
                "NaN",
                kind,
                format!("{what}: the answer holds NaN or an infinity"),
            );
        }
        if a.plan_status().is_none() || a.nodes() < 2 {
            let (code, nodes) = (a.status, a.nodes());
            self.fail(
                "unusable",
                kind,
                format!("{what}: status code {code}, {nodes} nodes"),
            );
        }
    }

    /// Waits for the status after an input and checks the counters it moved.
    fn settle(&mut self, kind: &str, what: &str, moves: Moves) -> Result<Flow> {
        let before = self.status;
        let client = &mut self.setup.conn.client;
        let after = match moves {
            Moves::State { .. } => {
                client.wait_status(self.timeout, |s| s.cycles_served > before.cycles_served)
            }
            Moves::Cloud { .. } => {
                client.wait_status(self.timeout, |s| s.clouds_finished > before.clouds_finished)
            }
        };
        let after = match after {
            Ok(s) => s,
            Err(ClientError::Interrupted) => {
                self.interrupted = true;
                return Ok(Flow::Stop);
            }
            Err(e) => {
                self.fail("status", kind, format!("no status after {what}: {e}"));
                return Ok(Flow::Stop);
            }
        };
        for (counter, message) in counter_moves(&before, &after, moves) {
            self.fail(&counter, kind, format!("{message} after {what}"));
        }
        if let Some(message) = invariant(&after) {
            self.fail("invariant", kind, format!("{message} after {what}"));
        }
        self.status = after;
        Ok(Flow::Next)
    }

    fn fail(&mut self, what: &str, kind: &str, message: String) {
        self.failures.add(what, kind, message);
    }

    fn report(self, rounds: usize, wall_s: f64) -> GarbageReport {
        let mut failures = self.failures.lines();
        if self.interrupted {
            failures.push(format!(
                "interrupted by a signal after {rounds} garbage inputs"
            ));
        }
        GarbageReport {
            case: self.args.case,
            seed: self.args.seed,
            service: if self.args.in_process {
                "in-process"
            } else {
                "spawn"
            },
            inputs_requested: self.args.cycles,
            garbage_inputs: rounds,
            valid_states: self.valid_states,
            valid_clouds: self.valid_clouds,
            points_per_cloud: self.setup.workload.points(),
            wall_s,
            kinds: self
                .kinds
                .into_iter()
                .map(|(k, v)| (k.name().to_string(), v))
                .collect(),
            valid_statuses: self.valid_statuses,
            end_status: report::EndCounters::of(&self.status),
            interrupted: self.interrupted,
            failures,
        }
    }
}
