//! The planning daemon: the only part of riskplan that touches iceoryx2.
//!
//! It sleeps in a `WaitSet` on the state, point and reference-line events (and an
//! optional interval timer); on each wake-up it applies the reference lines that came
//! (`reference.rs`), takes the newest cloud, validates it in place and hands
//! it (the shared-memory sample itself, no copy) to the background fit thread
//! ([`BackgroundFitter`]), then takes the newest state, runs one planning cycle under
//! the cycle budget on the newest map whose fit has finished, and publishes a
//! trajectory that echoes the state's and the map's cloud sequence numbers, then a
//! [`PlannerStatus`]; the fit in flight steps aside meanwhile (`cycle.fit_yield_ms`).
//! The fit thread wakes the daemon when a fit ends (an eventfd in the WaitSet,
//! [`fit_wake::FitWake`]), which installs its map at once; a state with no usable map
//! (none yet, or too old) waits for the fit in flight instead of getting a fallback
//! (and, if that fit's map does not serve it either, for the held cloud's, up to half
//! the cycle budget). A cloud that arrives during a fit is held and fitted next (a newer
//! one supersedes it). With `cycle.fit_in_background = false` the fit runs inline,
//! before the next state. States and clouds that a newer one replaced before a cycle
//! took them are counted as superseded; sequence gaps (samples lost in a full buffer)
//! as dropped. SIGINT/SIGTERM make the wait return and the daemon exit cleanly.
//!
//! With `cycle.spin_us` > 0 the cycle thread busy-polls its subscribers (and the fit
//! thread's outcome, and the bench's pings) for that long after each input before it
//! sleeps: an input that comes meanwhile is taken without a wake-up through the kernel
//! (counted in `wakeups_polled`), at the price of a busy CPU.
//!
//! Faults (see tests/tests/faults.rs):
//! - One planner per instance: at start the daemon takes the single publisher slot of
//!   `riskplan/<instance>/planner` ([`services::open_owner_service`]). A second planner
//!   with the same instance name gets [`Error::InstanceInUse`] naming the owner's pid;
//!   a crashed owner's slot is freed by iceoryx2's dead-node cleanup first, so a
//!   restart after a crash is never blocked.
//! - Crashed peers: dead nodes are cleaned up at start and then at most once per
//!   [`CLEANUP_PERIOD`] after a cycle (counted in `dead_nodes_cleaned`).
//! - Slow readers: the trajectory publisher skips a subscriber whose buffer is full
//!   (never blocks) and counts it in `undelivered_trajectories`.
//! - Several publishers: sequence gaps are counted per publisher; of the states taken
//!   in one wake-up the planner answers the last one of the publisher with the newest
//!   timestamp (the others are superseded).

pub mod alloc;
#[cfg(feature = "bench")]
pub mod echo;
mod fit_wake;
mod reference;
mod sequences;

use std::hash::{BuildHasher, Hasher};
use std::sync::Arc;
use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::node::Node;
use iceoryx2::node::{NodeState, NodeView};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::PortFactory;
use iceoryx2::prelude::{CallbackProgression, WaitSetBuilder};
use iceoryx2::sample::Sample;
use iceoryx2::waitset::WaitSetRunResult;
use iceoryx2_bb_posix::signal::SignalHandler;
use riskplan_types::services::{self, Ipc, PlannerServices, event_id};
use riskplan_types::wire::{
    CloudHeader, CycleTiming, LabeledPoint, PlanStatus, PlannerStatus, ReferenceLine, Trajectory,
    VehicleState, WIRE_VERSION,
};
use tracing::{debug, error, info, warn};

use crate::cycle::background::{BackgroundFitter, CloudOutcome};
use crate::cycle::{Planner, PlannerConfig};
use crate::{Error, Result, sys};
use fit_wake::FitWake;
use sequences::{Sequences, replaces};

fn ipc(context: &str, e: impl std::fmt::Debug) -> Error {
    Error::Ipc {
        context: context.to_string(),
        message: format!("{e:?}"),
    }
}

impl From<riskplan_types::error::TypesError> for Error {
    fn from(e: riskplan_types::error::TypesError) -> Self {
        match e {
            riskplan_types::error::TypesError::Ipc { context, message } => {
                Error::Ipc { context, message }
            }
            e @ riskplan_types::error::TypesError::IncompatibleWire { .. } => {
                Error::IncompatibleWire(e.to_string())
            }
            other => Error::InvalidInput(other.to_string()),
        }
    }
}

/// What a daemon run did, returned when it ends.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RunSummary {
    /// Trajectories published.
    pub cycles_served: u64,
    /// Cycles longer than the budget.
    pub deadline_misses: u64,
}

/// The iceoryx2 config a planner configuration asks for (its `[service]` prefix and
/// root), or `None` for iceoryx2's global config.
pub fn iceoryx_config(config: &PlannerConfig) -> Result<Option<Config>> {
    let s = &config.service;
    if s.iceoryx_prefix.is_empty() && s.iceoryx_root.is_empty() {
        return Ok(None);
    }
    let prefix = if s.iceoryx_prefix.is_empty() {
        "iox2_"
    } else {
        &s.iceoryx_prefix
    };
    let root = (!s.iceoryx_root.is_empty()).then_some(s.iceoryx_root.as_str());
    Ok(Some(services::config_with_prefix(prefix, root)?))
}

/// How often (at most) the daemon removes what crashed processes left, after a cycle.
pub const CLEANUP_PERIOD: Duration = Duration::from_secs(1);

/// A cloud as received: the shared-memory sample, read in place.
type CloudSample = Sample<Ipc, [LabeledPoint], CloudHeader>;

/// The publish side and the counters of the daemon (everything but the listeners and
/// the WaitSet, which borrow each other).
struct Daemon {
    planner: Planner,
    node: Node<Ipc>,
    services: PlannerServices,
    state_sub: Subscriber<Ipc, VehicleState, ()>,
    cloud_sub: Subscriber<Ipc, [LabeledPoint], CloudHeader>,
    /// Reference lines ([`reference`]).
    line_sub: Subscriber<Ipc, ReferenceLine, ()>,
    traj_pub: Publisher<Ipc, Trajectory, ()>,
    traj_notifier: Notifier<Ipc>,
    status_pub: Publisher<Ipc, PlannerStatus, ()>,
    status_notifier: Notifier<Ipc>,
    /// The instance's ownership marker, held for the daemon's life.
    _owner: Publisher<Ipc, u64, ()>,
    out: Box<Trajectory>,
    status: PlannerStatus,
    budget: Duration,
    state_seen: Sequences,
    cloud_seen: Sequences,
    pending_fit_ns: u64,
    last_cleanup: Instant,
    /// The background fit (`None`: fit inline) and the cloud it is fitting.
    fitter: Option<BackgroundFitter<CloudSample>>,
    /// The newest cloud that arrived while a fit ran; validated when it is submitted.
    next_cloud: Option<CloudSample>,
    /// A cloud was finished with since the last status (publish one).
    status_due: bool,
    /// The fit thread's wake-up (attached to the WaitSet by [`run`]).
    fit_wake: Arc<FitWake>,
    /// `cycle.cpu_latency_us`: the CPU latency request held for the daemon's life.
    _cpu_latency: Option<sys::cpu_latency::CpuLatencyRequest>,
    /// `cycle.spin_us`: how long to poll the inputs before sleeping (zero: never).
    spin: Duration,
    /// `cycle.timer_period_ms` (`None`: no timer) and when the timer last fired (it is
    /// served by the WaitSet: a spin that keeps taking inputs gives way to the WaitSet
    /// once a period has passed since).
    timer_period: Option<Duration>,
    last_timer: Instant,
    /// Subscribers of the trajectory and the status at the last [`Daemon::greet`].
    subscribers: (usize, usize),
}

fn boot_id() -> u64 {
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u32(std::process::id());
    if let Ok(t) = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH) {
        h.write_u128(t.as_nanos());
    }
    h.finish() | 1
}

impl Daemon {
    fn new(config: PlannerConfig, iox: Option<&Config>) -> Result<Self> {
        let instance = config.service.instance.clone();
        let node = services::create_node(&format!("riskplan-service-{instance}"), iox)?;
        // iceoryx2 installs its SIGINT/SIGTERM handler lazily, at the first check of a
        // termination request. Check once now: a signal that arrives after the first
        // status is published but before the first wait then ends the daemon cleanly
        // instead of killing it by the signal's default action.
        node.wait(Duration::ZERO)
            .map_err(|e| ipc("termination requested while starting", e))?;
        let cleanup = node.try_cleanup_dead_nodes();
        info!(?cleanup, "cleaned up what dead nodes left");
        let (owner, cleaned) = claim_instance(&node, &instance)?;
        let services = services::open_or_create_services(&node, &instance)?;
        let state_sub = services
            .state
            .data
            .subscriber_builder()
            .create()
            .map_err(|e| ipc("creating state subscriber", e))?;
        let cloud_sub = services
            .points
            .data
            .subscriber_builder()
            .create()
            .map_err(|e| ipc("creating cloud subscriber", e))?;
        let line_sub = services
            .reference_line
            .data
            .subscriber_builder()
            .create()
            .map_err(|e| ipc("creating reference-line subscriber", e))?;
        let traj_pub = services::trajectory_publisher(&services.trajectory)?;
        let traj_notifier = services
            .trajectory
            .event
            .notifier_builder()
            .create()
            .map_err(|e| ipc("creating trajectory notifier", e))?;
        let status_pub = services
            .status
            .data
            .publisher_builder()
            .create()
            .map_err(|e| ipc("creating status publisher", e))?;
        let status_notifier = services
            .status
            .event
            .notifier_builder()
            .create()
            .map_err(|e| ipc("creating status notifier", e))?;
        let status = PlannerStatus {
            version: WIRE_VERSION,
            last_status: PlanStatus::NoCloud.code(),
            boot_id: boot_id(),
            pid: std::process::id() as u64,
            config: config.summary(),
            dead_nodes_cleaned: cleanup.cleanups + cleaned,
            ..PlannerStatus::default()
        };
        let budget = Duration::from_nanos(config.budget_ns());
        let spin = Duration::from_micros(config.cycle.spin_us.into());
        let timer_period = (config.cycle.timer_period_ms > 0.0)
            .then(|| Duration::from_secs_f64(config.cycle.timer_period_ms * 1e-3));
        let mut out = Box::<Trajectory>::default();
        out.boot_id = status.boot_id;
        let fit_wake = FitWake::new()?;
        let fitter = if config.cycle.fit_in_background {
            let wake = Arc::clone(&fit_wake);
            Some(BackgroundFitter::spawn_with_wake(
                &config,
                alloc::counters,
                move || wake.notify(),
            )?)
        } else {
            None
        };
        // After the fit thread is spawned: only the cycle thread runs in real time.
        sys::set_realtime(config.cycle.realtime_priority)?;
        let cpu_latency = config
            .cycle
            .cpu_latency_us
            .map(sys::cpu_latency::CpuLatencyRequest::hold)
            .transpose()?;
        let planner = Planner::new(config)?;
        Ok(Self {
            planner,
            node,
            services,
            state_sub,
            cloud_sub,
            line_sub,
            traj_pub,
            traj_notifier,
            status_pub,
            status_notifier,
            _owner: owner,
            out,
            status,
            budget,
            state_seen: Sequences::new(),
            cloud_seen: Sequences::new(),
            pending_fit_ns: 0,
            last_cleanup: Instant::now(),
            fitter,
            next_cloud: None,
            status_due: false,
            fit_wake,
            _cpu_latency: cpu_latency,
            spin,
            timer_period,
            last_timer: Instant::now(),
            subscribers: (0, 0),
        })
    }

    /// Removes what dead nodes left (at most once per [`CLEANUP_PERIOD`]); publishes a
    /// status when it removed something.
    fn cleanup_if_due(&mut self) -> Result<()> {
        if self.last_cleanup.elapsed() < CLEANUP_PERIOD {
            return Ok(());
        }
        self.last_cleanup = Instant::now();
        let cleanup = self.node.try_cleanup_dead_nodes();
        if cleanup.cleanups + cleanup.failed_cleanups > 0 {
            info!(?cleanup, "cleaned up what dead nodes left");
        }
        if cleanup.cleanups > 0 {
            self.status.dead_nodes_cleaned += cleanup.cleanups;
            self.publish_status()?;
        }
        Ok(())
    }

    /// Takes every cloud that arrived and starts on the newest (held if a fit runs);
    /// returns the receive + validation time (ns) of a cloud started now.
    fn take_clouds(&mut self) -> Result<Option<u64>> {
        let start = Instant::now();
        let mut newest = self.next_cloud.take();
        let mut candidate = newest.as_ref().map(|s| {
            (
                s.header().publisher_id().value(),
                s.user_header().timestamp_ns,
            )
        });
        while let Some(sample) = self
            .cloud_sub
            .receive()
            .map_err(|e| ipc("receiving cloud", e))?
        {
            self.status.clouds_received += 1;
            let publisher = sample.header().publisher_id().value();
            debug!(
                publisher,
                seq = sample.user_header().sequence,
                "RACE cloud received"
            );
            let ts = sample.user_header().timestamp_ns;
            if replaces(candidate, publisher, ts) {
                candidate = Some((publisher, ts));
                if let Some(old) = newest.replace(sample) {
                    self.supersede_cloud(&old);
                }
            } else {
                self.supersede_cloud(&sample);
            }
        }
        let Some(sample) = newest else {
            return Ok(None);
        };
        if self.fitter.as_ref().is_some_and(|f| f.is_busy()) {
            self.next_cloud = Some(sample);
            return Ok(None);
        }
        self.start_cloud(sample, start).map(Some)
    }

    /// Accounts for a cloud that a newer one replaced before a fit took it.
    fn supersede_cloud(&mut self, sample: &CloudSample) {
        self.status.superseded_clouds += 1;
        self.status.clouds_finished += 1;
        self.cloud_seen.superseded(
            sample.header().publisher_id().value(),
            sample.user_header().sequence,
        );
    }

    /// Starts on a cloud: hands it to the background fit thread (which validates it in
    /// place and fits it), or validates and fits it here (inline); returns the time
    /// spent on this thread (ns).
    fn start_cloud(&mut self, sample: CloudSample, start: Instant) -> Result<u64> {
        let header = *sample.user_header();
        self.status.last_cloud_points = sample.len() as u64;
        let Some(fitter) = self.fitter.as_mut() else {
            let outcome = self.planner.take_cloud(&header, &sample, alloc::counters);
            let receive_ns = start.elapsed().as_nanos() as u64 - outcome.fit_ns();
            self.finish_cloud(outcome, &sample);
            return Ok(receive_ns);
        };
        let spare = self.planner.take_spare();
        let map_ts = self.planner.order_timestamp();
        // SAFETY: the sample's payload is in shared memory that stays mapped and
        // unwritten while the sample is held (by the fitter, until the outcome is taken).
        if unsafe { fitter.submit(header, map_ts, sample, spare) }.is_err() {
            return Err(Error::FitThread("it does not take clouds".into()));
        }
        self.status.fit_in_flight = 1;
        Ok(start.elapsed().as_nanos() as u64)
    }

    /// Installs the background fit's map (or its rejection) if it has ended (waiting up
    /// to `wait`), then starts on the held cloud; true if a fit ended.
    fn poll_fit(&mut self, wait: Duration) -> Result<bool> {
        let Some(fitter) = self.fitter.as_mut() else {
            return Ok(false);
        };
        let taken = if wait.is_zero() {
            fitter.try_take()?
        } else {
            fitter.take_timeout(wait)?
        };
        let Some((outcome, sample)) = taken else {
            return Ok(false);
        };
        self.status.fit_in_flight = 0;
        self.finish_cloud(outcome, &sample);
        drop(sample);
        if let Some(next) = self.next_cloud.take() {
            self.start_cloud(next, Instant::now())?;
        }
        Ok(true)
    }

    /// Applies what the fit made of a cloud and accounts for it (fitted or rejected).
    fn finish_cloud(&mut self, outcome: CloudOutcome, sample: &CloudSample) {
        let header = outcome.header;
        let points = sample.len();
        let publisher = sample.header().publisher_id().value();
        (
            self.status.last_receive_allocations,
            self.status.last_receive_bytes,
        ) = outcome.validate_allocations;
        let report = self.planner.apply_background(outcome, sample);
        self.pending_fit_ns += report.fit_ns;
        if report.fit.is_some() {
            self.status.last_fit_ns = report.fit_ns;
        }
        self.status.last_cloud_sequence = header.sequence;
        self.status.clouds_finished += 1;
        self.status_due = true;
        self.status.map_cloud_sequence = self.planner.map_sequence().unwrap_or(0);
        match report.rejected {
            Some(_) => self.cloud_seen.rejected(publisher),
            None => {
                self.status.dropped_clouds += self.cloud_seen.accepted(publisher, header.sequence);
            }
        }
        match report.rejected {
            Some(status) => warn!(
                sequence = header.sequence,
                points,
                ?status,
                "cloud rejected"
            ),
            None => debug!(
                sequence = header.sequence,
                points,
                fit_ms = report.fit_ns as f64 * 1e-6,
                "cloud fitted"
            ),
        }
    }

    /// Takes every state that arrived; returns the newest and its publisher (the
    /// others are superseded).
    fn take_states(&mut self) -> Result<Option<(u128, VehicleState)>> {
        let mut newest: Option<(u128, VehicleState)> = None;
        let mut received = 0u64;
        while let Some(sample) = self
            .state_sub
            .receive()
            .map_err(|e| ipc("receiving state", e))?
        {
            received += 1;
            let publisher = sample.header().publisher_id().value();
            let s = *sample.payload();
            let candidate = newest.map(|(p, n)| (p, n.timestamp_ns));
            if replaces(candidate, publisher, s.timestamp_ns) {
                if let Some((old, o)) = newest.replace((publisher, s)) {
                    self.state_seen.superseded(old, o.sequence);
                }
            } else {
                self.state_seen.superseded(publisher, s.sequence);
            }
        }
        self.status.states_received += received;
        if received > 1 {
            self.status.superseded_states += received - 1;
        }
        Ok(newest)
    }

    /// One wake-up: the newest state, then lines and clouds (or, on the timer, the last
    /// state again), plan and publish.
    fn serve(&mut self, woke: Instant, timer: bool) -> Result<()> {
        self.poll_fit(Duration::ZERO)?;
        // States first: a client sends its line and cloud before its state, so what it
        // sent for a state taken now is in their queues too, whatever woke the planner.
        let taken = self.take_states()?;
        let state = taken.map(|(_, s)| s);
        self.take_reference_lines()?;
        let receive_ns = self.take_clouds()?.unwrap_or(0);
        if state.is_some_and(|s| self.planner.needs_map(&s)) {
            // No usable map: wait for the fits in flight (up to half the budget), through
            // an older cloud's fit to the held cloud's, which may be this state's.
            let wait = self.budget.mul_f64(0.5);
            while state.is_some_and(|s| self.planner.needs_map(&s)) {
                let left = wait.saturating_sub(woke.elapsed());
                if left.is_zero() || !self.poll_fit(left)? {
                    break;
                }
            }
        }
        let remaining = self.budget.saturating_sub(woke.elapsed()).mul_f64(0.85);
        let fit_waits = self.fitter.as_ref().and_then(|f| f.yield_to_cycle());
        let report = match state {
            Some(s) => {
                debug!(state = s.sequence, "cycle start");
                self.planner.plan(&s, remaining, &mut self.out)
            }
            None if timer => match self.planner.replan(remaining, &mut self.out) {
                Some(r) => r,
                None => return Ok(()),
            },
            None => return Ok(()),
        };
        if let Some((publisher, s)) = taken {
            // Only a state planned on (the new reference) moves the loss count's mark.
            if self.planner.last_planned_state() == Some(&s) {
                self.status.dropped_states += self.state_seen.accepted(publisher, s.sequence);
            } else {
                self.state_seen.rejected(publisher);
            }
        }
        let served = self.status.cycles_served;
        let result = self.publish(woke, receive_ns, &report);
        // open only now: the client wakes to its answer while the fit still waits
        drop(fit_waits);
        if self.status.cycles_served > served {
            if state.is_none() {
                self.status.timer_cycles += 1;
            }
        } else if state.is_some() {
            // The state was taken but its answer could not be sent: counted.
            self.status.failed_cycles += 1;
        }
        result
    }

    fn publish(
        &mut self,
        woke: Instant,
        receive_ns: u64,
        report: &crate::cycle::SolveReport,
    ) -> Result<()> {
        let s = &mut self.status;
        let out = &mut self.out;
        out.sequence = s.cycles_served + 1;
        out.boot_id = s.boot_id;
        out.timing = CycleTiming {
            receive_ns,
            fit_ns: std::mem::take(&mut self.pending_fit_ns),
            ocp1_ns: report.ocp1_ns,
            ocp2_ns: report.ocp2_ns,
            cycle_ns: 0,
        };
        out.superseded_states = s.superseded_states;
        out.superseded_clouds = s.superseded_clouds;
        out.dropped_states = s.dropped_states;
        out.dropped_clouds = s.dropped_clouds;
        out.timing.cycle_ns = woke.elapsed().as_nanos() as u64;
        let sample = self
            .traj_pub
            .loan_uninit()
            .map_err(|e| ipc("loaning trajectory", e))?;
        let sample = sample.write_payload(**out);
        let reached = sample.send().map_err(|e| ipc("sending trajectory", e))?;
        s.cycles_served += 1;
        // Subscribers skipped because their buffer was full (DiscardData, no overflow).
        let subscribers = self
            .services
            .trajectory
            .data
            .dynamic_config()
            .number_of_subscribers();
        s.undelivered_trajectories += subscribers.saturating_sub(reached) as u64;
        self.traj_notifier
            .notify()
            .map_err(|e| ipc("notifying trajectory", e))?;
        if out.timing.cycle_ns > self.budget.as_nanos() as u64 {
            s.deadline_misses += 1;
            warn!(
                cycle_ms = out.timing.cycle_ns as f64 * 1e-6,
                budget_ms = self.budget.as_secs_f64() * 1e3,
                "deadline missed"
            );
        }
        s.last_status = out.status;
        if let Some(c) = s.status_counts.get_mut(out.status as usize) {
            *c += 1;
        }
        s.last_timing = out.timing;
        debug!(
            state = out.state_sequence,
            cloud = out.cloud_sequence,
            status = ?out.plan_status(),
            iterations = ?report.iterations,
            warm = report.warm,
            cycle_ms = out.timing.cycle_ns as f64 * 1e-6,
            "cycle"
        );
        self.publish_status()
    }

    /// True when a state, a cloud or a reference line waits in its subscriber.
    fn input_waiting(&self) -> Result<bool> {
        let state = self.state_sub.has_samples();
        let state = state.map_err(|e| ipc("polling states", e))?;
        let cloud = self.cloud_sub.has_samples();
        let cloud = cloud.map_err(|e| ipc("polling clouds", e))?;
        let line = self.line_sub.has_samples();
        Ok(state || cloud || line.map_err(|e| ipc("polling reference lines", e))?)
    }

    /// Busy-polls the inputs for up to `self.spin` after the last one (see
    /// `cycle.spin_us`): answers pings and installs a finished fit as they come (each
    /// restarts the window), and looks for a termination request (a flag the signal
    /// handler sets: no syscall, unlike `Node::wait`, whose `nanosleep(0)` costs tens
    /// of µs here). Ends early (`Idle`) when the timer is due, so that the WaitSet
    /// serves it.
    fn spin_for_input(&mut self, mut serve_pings: impl FnMut() -> Result<u64>) -> Result<Spin> {
        let mut since = Instant::now();
        while since.elapsed() < self.spin {
            if self
                .timer_period
                .is_some_and(|p| self.last_timer.elapsed() >= p)
            {
                return Ok(Spin::Idle);
            }
            if self.input_waiting()? {
                self.status.wakeups_polled += 1;
                return Ok(Spin::Input);
            }
            if SignalHandler::termination_requested() {
                return Ok(Spin::Terminate);
            }
            let mut found = u64::from(self.poll_fit(Duration::ZERO)?);
            if found > 0 && self.status_due {
                self.publish_status()?;
            }
            found += serve_pings()?;
            if found > 0 {
                self.status.wakeups_polled += found;
                since = Instant::now();
            }
            std::hint::spin_loop();
        }
        Ok(Spin::Idle)
    }

    /// Hands the last trajectory and status to subscribers that connected since the
    /// last send (iceoryx2 delivers a publisher's history only when it updates its
    /// connections, which an idle planner would not do) and wakes them with a fresh
    /// status. On a client's hello always; on the periodic check only when the number
    /// of subscribers changed.
    fn greet(&mut self, hello: bool) -> Result<()> {
        let subscribers = (
            self.services
                .trajectory
                .data
                .dynamic_config()
                .number_of_subscribers(),
            self.services
                .status
                .data
                .dynamic_config()
                .number_of_subscribers(),
        );
        if !hello && subscribers == self.subscribers {
            return Ok(());
        }
        self.subscribers = subscribers;
        self.traj_pub
            .update_connections()
            .map_err(|e| ipc("updating trajectory connections", e))?;
        self.publish_status()?;
        if self.status.cycles_served > 0 {
            self.traj_notifier
                .notify()
                .map_err(|e| ipc("notifying trajectory", e))?;
        }
        Ok(())
    }

    fn publish_status(&mut self) -> Result<()> {
        self.status_due = false;
        self.status.sequence += 1;
        self.status.fits = self.planner.fits();
        self.status_pub
            .send_copy(self.status)
            .map_err(|e| ipc("sending status", e))?;
        self.status_notifier
            .notify()
            .map_err(|e| ipc("notifying status", e))?;
        Ok(())
    }
}

/// How [`Daemon::spin_for_input`] ended.
enum Spin {
    /// A state or a cloud waits: serve it.
    Input,
    /// The window ran out: sleep in the WaitSet.
    Idle,
    /// SIGINT or SIGTERM came.
    Terminate,
}

/// Takes a listener's pending events; true if a client's hello was among them.
fn drain(listener: &Listener<Ipc>) -> bool {
    let mut hello = false;
    if let Err(e) = listener.try_wait(|a| hello |= a.id.as_value() == event_id::HELLO) {
        warn!(error = ?e, "listener");
    }
    hello
}

/// Runs the daemon until SIGINT or SIGTERM.
pub fn run(config: PlannerConfig, iox: Option<&Config>) -> Result<RunSummary> {
    let timer_period = config.cycle.timer_period_ms;
    let instance = config.service.instance.clone();
    let mut daemon = Daemon::new(config, iox).inspect_err(|e| error!(error = %e, "start"))?;
    let state_listener = daemon
        .services
        .state
        .event
        .listener_builder()
        .create()
        .map_err(|e| ipc("creating state listener", e))?;
    let cloud_listener = daemon
        .services
        .points
        .event
        .listener_builder()
        .create()
        .map_err(|e| ipc("creating cloud listener", e))?;
    let line_listener = daemon
        .services
        .reference_line
        .event
        .listener_builder()
        .create()
        .map_err(|e| ipc("creating reference-line listener", e))?;
    let waitset = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(|e| ipc("creating waitset", e))?;
    let state_guard = waitset
        .attach_notification(&state_listener)
        .map_err(|e| ipc("attaching state listener", e))?;
    let cloud_guard = waitset
        .attach_notification(&cloud_listener)
        .map_err(|e| ipc("attaching cloud listener", e))?;
    let line_guard = waitset
        .attach_notification(&line_listener)
        .map_err(|e| ipc("attaching reference-line listener", e))?;
    let fit_wake = Arc::clone(&daemon.fit_wake);
    let fit_guard = waitset
        .attach_notification(&*fit_wake)
        .map_err(|e| ipc("attaching the fit thread's wake-up", e))?;
    let connections_guard = waitset
        .attach_interval(services::CONNECTIONS_PERIOD)
        .map_err(|e| ipc("attaching the connections check", e))?;
    let timer_guard = if timer_period > 0.0 {
        Some(
            waitset
                .attach_interval(Duration::from_secs_f64(timer_period * 1e-3))
                .map_err(|e| ipc("attaching timer", e))?,
        )
    } else {
        None
    };
    // `riskplan bench`'s raw-IPC baseline (feature `bench`): answer pings in this
    // WaitSet (see echo.rs). Optional: the planner runs without it if it cannot be set up.
    #[cfg(feature = "bench")]
    let echo = echo::EchoServer::new(&daemon.node, &instance)
        .inspect_err(|e| warn!(error = %e, "no echo service"))
        .ok();
    #[cfg(feature = "bench")]
    let echo_guard = echo
        .as_ref()
        .and_then(|e| waitset.attach_notification(e.listener()).ok());
    #[cfg(feature = "bench")]
    let serve_pings = || -> Result<u64> {
        match &echo {
            Some(e) if e.has_pings()? => Ok(e.serve()?),
            _ => Ok(0),
        }
    };
    #[cfg(not(feature = "bench"))]
    let serve_pings = || -> Result<u64> { Ok(0) };
    daemon.publish_status()?;
    // Wake clients blocked on the trajectory event too: they read the new status and
    // re-offer their last inputs to this planner (see `PlannerClient`).
    daemon
        .traj_notifier
        .notify()
        .map_err(|e| ipc("notifying trajectory", e))?;
    info!(
        instance,
        boot_id = format!("{:#x}", daemon.status.boot_id),
        "riskplan-service ready"
    );
    // What a late start finds in the history (the last cloud and state) is served now.
    daemon.serve(Instant::now(), false)?;
    loop {
        let mut woke = None;
        let mut timer = false;
        let mut hello = false;
        let mut connections_due = false;
        let mut failure = None;
        let polled = match daemon.spin_for_input(serve_pings) {
            Ok(Spin::Input) => true,
            Ok(Spin::Idle) => false,
            Ok(Spin::Terminate) => {
                info!("termination requested");
                break;
            }
            Err(e @ Error::FitThread(_)) => {
                error!(error = %e, "stopping");
                return Err(e);
            }
            Err(e) => {
                warn!(error = %e, "polling the inputs");
                false
            }
        };
        if polled {
            woke = Some(Instant::now());
        }
        let on_event = |id: iceoryx2::waitset::WaitSetAttachmentId<Ipc>| {
            #[cfg(feature = "bench")]
            if let (Some(g), Some(e)) = (&echo_guard, &echo)
                && id.has_event_from(g)
            {
                if let Err(e) = e.serve() {
                    warn!(error = %e, "echo ping");
                }
                return CallbackProgression::Continue;
            }
            if id.has_event_from(&fit_guard) {
                // A fit ended: installed below (not a cycle trigger).
                fit_wake.drain();
                return CallbackProgression::Continue;
            }
            if id.has_event_from(&connections_guard) {
                connections_due = true;
                return CallbackProgression::Continue;
            }
            woke.get_or_insert_with(Instant::now);
            if id.has_event_from(&state_guard) {
                hello |= drain(&state_listener);
            } else if id.has_event_from(&cloud_guard) {
                hello |= drain(&cloud_listener);
            } else if id.has_event_from(&line_guard) {
                // taken by `serve`, which plans only if a state or the timer came too
                hello |= drain(&line_listener);
            } else if timer_guard.as_ref().is_some_and(|g| id.has_event_from(g)) {
                timer = true;
            }
            CallbackProgression::Continue
        };
        let result = if polled {
            // Taken by polling: no sleep (a termination request is checked below).
            Ok(WaitSetRunResult::AllEventsHandled)
        } else {
            waitset.wait_and_process_once(on_event)
        };
        match result {
            Ok(WaitSetRunResult::Interrupt) | Ok(WaitSetRunResult::TerminationRequest) => {
                info!("termination requested");
                break;
            }
            Ok(_) => {}
            Err(e) => {
                failure = Some(ipc("waiting", e));
            }
        }
        if let Some(e) = failure {
            return Err(e);
        }
        if timer {
            daemon.last_timer = Instant::now();
        }
        let mut served = match woke {
            Some(woke) => daemon.serve(woke, timer),
            None => daemon.poll_fit(Duration::ZERO).map(|_| ()),
        };
        if served.is_ok() && daemon.status_due {
            // A cloud fitted or rejected without a cycle after it: tell waiting clients.
            served = daemon.publish_status();
        }
        if let Err(e) = served {
            if matches!(e, Error::FitThread(_)) {
                error!(error = %e, "stopping");
                return Err(e);
            }
            warn!(error = %e, "cycle failed");
        }
        if polled {
            // The events of inputs taken by polling, drained once the answer is out (the
            // next spin polls the subscribers before any sleep, so nothing is missed).
            hello |= drain(&state_listener);
            hello |= drain(&cloud_listener);
            hello |= drain(&line_listener);
            // No wait came to see a termination request: look for it here.
            if SignalHandler::termination_requested() {
                info!("termination requested");
                break;
            }
        }
        if (hello || connections_due)
            && let Err(e) = daemon.greet(hello)
        {
            warn!(error = %e, "greeting new subscribers");
        }
        if let Err(e) = daemon.cleanup_if_due() {
            warn!(error = %e, "dead-node cleanup");
        }
    }
    let _ = &daemon.node;
    let summary = RunSummary {
        cycles_served: daemon.status.cycles_served,
        deadline_misses: daemon.status.deadline_misses,
    };
    info!(?summary, "riskplan-service stopped");
    Ok(summary)
}

/// How many times a start retries the ownership marker after removing a dead owner.
const CLAIM_ATTEMPTS: usize = 20;

/// Takes the instance's ownership marker (see [`services::open_owner_service`]):
/// returns the held publisher and the number of dead nodes removed on the way, or
/// [`Error::InstanceInUse`] with the live owner's pid.
fn claim_instance(node: &Node<Ipc>, instance: &str) -> Result<(Publisher<Ipc, u64, ()>, u64)> {
    let owner = services::open_owner_service(node, instance)?;
    let mut cleaned = 0;
    for _ in 0..CLAIM_ATTEMPTS {
        match owner.publisher_builder().create() {
            Ok(publisher) => {
                publisher
                    .send_copy(u64::from(std::process::id()))
                    .map_err(|e| ipc("announcing the instance owner", e))?;
                return Ok((publisher, cleaned));
            }
            Err(PublisherCreateError::ExceedsMaxSupportedPublishers) => {}
            Err(e) => return Err(ipc("creating the instance owner marker", e)),
        }
        // Somebody holds the slot: a live planner refuses us; a dead one is removed.
        let mut holders = Vec::new();
        owner.dynamic_config().list_publishers(|p| {
            holders.push(p.node_id);
            CallbackProgression::Continue
        });
        let mut live = Vec::new();
        for id in holders {
            if let Ok(Some(NodeState::Alive(view))) = Node::<Ipc>::state_of(node.config(), id) {
                live.push(match view.details() {
                    Some(d) => d.process_id().value().to_string(),
                    None => "unknown".to_string(),
                });
            }
        }
        if !live.is_empty() {
            return Err(Error::InstanceInUse {
                instance: instance.to_string(),
                pid: live.join(", "),
            });
        }
        let cleanup = node.blocking_cleanup_dead_nodes(Duration::from_secs(1));
        cleaned += cleanup.cleanups;
        info!(?cleanup, "removed a dead planner of this instance");
        std::thread::sleep(Duration::from_millis(50));
    }
    Err(Error::InstanceInUse {
        instance: instance.to_string(),
        pid: "unknown: a dead owner's resources could not be removed".to_string(),
    })
}
