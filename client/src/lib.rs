//! Client of the riskplan planning service, for co-located processes (localisation,
//! perception, control) on the same host: publish vehicle states and labelled point
//! clouds, read planned trajectories, all over iceoryx2 shared memory.
//!
//! The services are opened with the same QoS the planner uses
//! ([`riskplan_types::services::open_or_create_services`]), so a client may start
//! before or after the planner.
//!
//! # Faults
//!
//! - **No planner yet**: [`PlannerClient::connect`] succeeds without a planner (it
//!   creates the services); inputs published meanwhile wait in the topics' history
//!   (the last state and the last cloud). [`PlannerClient::wait_for_service`] blocks
//!   until a planner is up; a `wait_*` call ends with
//!   [`ClientError::ServiceNotRunning`] after its timeout while none is.
//! - **A planner (re)starts**: the client notices the new boot id (from its status or
//!   a trajectory) and re-offers its last state and cloud to it (iceoryx2 history), so
//!   a state that was in flight when the old planner died, or that was published
//!   before any planner ran, is answered by the new one. The next `wait_*` call reports
//!   [`ClientError::ServiceRestarted`] once; call it again for the answer.
//! - **The client reads slowly**: the planner never waits for it; trajectories that
//!   do not fit in the subscriber's buffer are not delivered to it (the planner counts
//!   them in `PlannerStatus::undelivered_trajectories`).
//!
//! # Example
//!
//! `examples/client_loop.rs` is a complete loop against a running planner
//! (`cargo run --release -p riskplan-client --example client_loop -- car1`); in short:
//!
//! ```no_run
//! use std::time::Duration;
//! use riskplan_client::{ClientError, CloudInfo, PlannerClient};
//! use riskplan_types::wire::{LabeledPoint, VehicleState};
//!
//! fn main() -> Result<(), ClientError> {
//!     let mut client = PlannerClient::connect("car1")?;
//!
//!     // Perception: a cloud, written straight into shared memory (zero copy).
//!     let area = CloudInfo { timestamp_ns: 0, x_min: -25.0, x_max: 35.0, y_min: -5.0, y_max: 39.0 };
//!     let mut cloud = client.loan_points(2)?;
//!     cloud.points_mut()[0] = LabeledPoint { x: 5.0, y: 17.0, class: 0, vx: 0.0, vy: 0.0 };
//!     cloud.points_mut()[1] = LabeledPoint { x: 5.0, y: 25.0, class: 2, vx: 0.0, vy: 0.0 };
//!     let cloud_sequence = cloud.send(area)?;
//!
//!     // Localisation: the ego's state; each state triggers one planning cycle.
//!     let state = VehicleState::new(1, 0, [27.0, 17.0, std::f64::consts::PI, 20.0, 0.0]);
//!     client.publish_state(&state)?;
//!
//!     // Control: block (on an event, not by polling) until the answer arrives.
//!     match client.wait_trajectory(0, Duration::from_secs(2)) {
//!         Ok(trajectory) => {
//!             assert_eq!(trajectory.state_sequence, 1);
//!             println!(
//!                 "status {:?}, cloud {cloud_sequence}, first controls {:?}",
//!                 trajectory.plan_status(),
//!                 trajectory.node_controls().first()
//!             );
//!         }
//!         Err(ClientError::ServiceNotRunning { .. }) => eprintln!("start riskplan-service first"),
//!         Err(ClientError::ServiceRestarted { .. }) => {
//!             // The planner restarted: trajectory sequence numbers start again at 1.
//!             let _newest = client.latest_trajectory();
//!         }
//!         Err(e) => return Err(e),
//!     }
//!     Ok(())
//! }
//! ```

#![warn(missing_docs)]

mod unanswered;

use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::node::Node;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::{EventId, PortFactory};
use iceoryx2::sample_mut::SampleMut;
use riskplan_types::error::TypesError;
use riskplan_types::services::{self, Ipc, PlannerServices};
use riskplan_types::wire::{
    CloudHeader, LabeledPoint, MAX_REFERENCE_COORDINATE, MAX_REFERENCE_POINTS, PlannerStatus,
    ReferenceLine, ReferenceLineStatus, Trajectory, VehicleState, WIRE_VERSION,
};

/// Errors of the client.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// No trajectory arrived in time, although a planner is running.
    #[error("no trajectory within {waited:?}")]
    Timeout {
        /// How long the call waited.
        waited: Duration,
    },
    /// No planner publishes on this instance.
    #[error("no planner is running for instance `{instance}`")]
    ServiceNotRunning {
        /// The instance name.
        instance: String,
    },
    /// A planner process other than the one seen before announced itself (a status or
    /// a trajectory with a new boot id): the planner restarted. Reported once, by the
    /// next `wait_*` call; the client has re-offered its last state and cloud to the
    /// new planner, so calling the wait again gets their answer. The new planner's
    /// trajectory sequence numbers start again at 1.
    #[error("the planner restarted (boot id {old_boot_id:#x} -> {new_boot_id:#x})")]
    ServiceRestarted {
        /// Boot id of the planner seen before.
        old_boot_id: u64,
        /// Boot id of the planner now.
        new_boot_id: u64,
    },
    /// A signal (SIGINT, SIGTERM) interrupted a wait: the caller should finish up (e.g.
    /// report what it has) and exit.
    #[error("interrupted by a signal while waiting")]
    Interrupted,
    /// An argument cannot be used (e.g. a bad instance name).
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    /// A reference line the planner would refuse; nothing was sent.
    #[error("reference line of {points} points refused: {reason}")]
    InvalidReferenceLine {
        /// Number of points given.
        points: usize,
        /// Why the planner would refuse it.
        status: ReferenceLineStatus,
        /// The explanation.
        reason: String,
    },
    /// The instance's services were created by a planner (or client) of another
    /// riskplan wire version: iceoryx2 refuses to open them. `message` names the
    /// service and this build's wire version and type names.
    #[error("{message}")]
    IncompatibleVersion {
        /// The service that was refused, e.g. `riskplan/car1/points`.
        service: String,
        /// The whole explanation.
        message: String,
    },
    /// An iceoryx2 call failed.
    #[error("iceoryx2: {context}: {message}")]
    Ipc {
        /// What was being done.
        context: String,
        /// iceoryx2's error.
        message: String,
    },
}

impl From<TypesError> for ClientError {
    fn from(e: TypesError) -> Self {
        match e {
            TypesError::Ipc { context, message } => ClientError::Ipc { context, message },
            TypesError::IncompatibleWire { ref service, .. } => ClientError::IncompatibleVersion {
                service: service.clone(),
                message: e.to_string(),
            },
            other => ClientError::InvalidArgument(other.to_string()),
        }
    }
}

/// A listener's wait error: [`ClientError::Interrupted`] for a signal, else `Ipc`.
fn wait_error(context: &str, e: ListenerWaitError) -> ClientError {
    match e {
        ListenerWaitError::InterruptSignal => ClientError::Interrupted,
        e => ipc(context, e),
    }
}

/// How often [`PlannerClient::wait_for_service`] repeats its hello.
const HELLO_PERIOD: Duration = Duration::from_millis(50);

fn ipc(context: &str, e: impl std::fmt::Debug) -> ClientError {
    ClientError::Ipc {
        context: context.to_string(),
        message: format!("{e:?}"),
    }
}

/// Timestamp and area of a cloud (the header fields the caller chooses).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CloudInfo {
    /// Acquisition time (ns, vehicle clock).
    pub timestamp_ns: u64,
    /// The area the points cover (m).
    pub x_min: f64,
    /// Upper x bound of the area (m).
    pub x_max: f64,
    /// Lower y bound of the area (m).
    pub y_min: f64,
    /// Upper y bound of the area (m).
    pub y_max: f64,
}

/// A connection to one planner instance. Ports of iceoryx2's `ipc` service are not
/// `Send`: create one client per thread.
pub struct PlannerClient {
    instance: String,
    node: Node<Ipc>,
    services: PlannerServices,
    state_publisher: Publisher<Ipc, VehicleState, ()>,
    state_notifier: Notifier<Ipc>,
    cloud_publisher: Publisher<Ipc, [LabeledPoint], CloudHeader>,
    cloud_notifier: Notifier<Ipc>,
    line_publisher: Publisher<Ipc, ReferenceLine, ()>,
    line_notifier: Notifier<Ipc>,
    trajectory_subscriber: Subscriber<Ipc, Trajectory, ()>,
    trajectory_listener: Listener<Ipc>,
    status_subscriber: Subscriber<Ipc, PlannerStatus, ()>,
    status_listener: Listener<Ipc>,
    latest: Option<Box<Trajectory>>,
    /// A match that arrived together with a restart report, returned by the next wait.
    pending: Option<Box<Trajectory>>,
    latest_status: Option<PlannerStatus>,
    /// Boot id of the planner seen last (from a trajectory or a status).
    boot_id: Option<u64>,
    /// Boot ids seen before (their late samples are no restart).
    old_boots: Vec<u64>,
    /// A restart noticed but not yet reported: (first old boot id, newest boot id).
    restart: Option<(u64, u64)>,
    sent_state: bool,
    sent_cloud: bool,
    sent_line: bool,
    cloud_sequence: u64,
    line_sequence: u64,
    /// How long a `wait_*` call busy-polls before it blocks on the event (see
    /// [`PlannerClient::set_spin`]).
    spin: Duration,
    /// This client's states not yet answered, and those lost at planner restarts.
    unanswered: unanswered::Unanswered,
}

impl std::fmt::Debug for PlannerClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlannerClient")
            .field("instance", &self.instance)
            .field("boot_id", &self.boot_id)
            .field("cloud_sequence", &self.cloud_sequence)
            .finish_non_exhaustive()
    }
}

/// A loaned cloud in shared memory: fill [`points_mut`](Self::points_mut), then
/// [`send`](Self::send). Dropping it without sending returns the memory.
pub struct PointsLoan<'c> {
    sample: SampleMut<Ipc, [LabeledPoint], CloudHeader>,
    client: &'c mut PlannerClient,
}

impl PointsLoan<'_> {
    /// The points, in shared memory (initialised to zero).
    pub fn points_mut(&mut self) -> &mut [LabeledPoint] {
        self.sample.payload_mut()
    }

    /// Sends the cloud with `info`; returns its sequence number.
    pub fn send(self, info: CloudInfo) -> Result<u64, ClientError> {
        let PointsLoan { mut sample, client } = self;
        client.cloud_sequence += 1;
        let n = sample.payload().len() as u64;
        *sample.user_header_mut() = header(client.cloud_sequence, n, &info);
        sample.send().map_err(|e| ipc("sending cloud", e))?;
        client.notify_cloud()?;
        Ok(client.cloud_sequence)
    }
}

fn header(sequence: u64, num_points: u64, info: &CloudInfo) -> CloudHeader {
    CloudHeader {
        version: WIRE_VERSION,
        reserved: 0,
        sequence,
        timestamp_ns: info.timestamp_ns,
        x_min: info.x_min,
        x_max: info.x_max,
        y_min: info.y_min,
        y_max: info.y_max,
        num_points,
    }
}

impl PlannerClient {
    /// Connects to planner `instance` with iceoryx2's global configuration.
    pub fn connect(instance: &str) -> Result<Self, ClientError> {
        Self::connect_impl(instance, None)
    }

    /// Connects with a custom iceoryx2 [`Config`] (e.g. a private `global.prefix`, see
    /// [`riskplan_types::services::config_with_prefix`]); the planner must use the same.
    pub fn connect_with_config(instance: &str, config: &Config) -> Result<Self, ClientError> {
        Self::connect_impl(instance, Some(config))
    }

    fn connect_impl(instance: &str, config: Option<&Config>) -> Result<Self, ClientError> {
        services::validate_instance(instance)?;
        let node = services::create_node(&format!("riskplan-client-{instance}"), config)?;
        let services = services::open_or_create_services(&node, instance)?;
        let state_publisher = services
            .state
            .data
            .publisher_builder()
            .create()
            .map_err(|e| ipc("creating state publisher", e))?;
        let state_notifier = services
            .state
            .event
            .notifier_builder()
            .create()
            .map_err(|e| ipc("creating state notifier", e))?;
        let cloud_publisher = services::cloud_publisher(&services.points)?;
        let cloud_notifier = services
            .points
            .event
            .notifier_builder()
            .create()
            .map_err(|e| ipc("creating cloud notifier", e))?;
        let line_publisher = services
            .reference_line
            .data
            .publisher_builder()
            .create()
            .map_err(|e| ipc("creating reference-line publisher", e))?;
        let line_notifier = services
            .reference_line
            .event
            .notifier_builder()
            .create()
            .map_err(|e| ipc("creating reference-line notifier", e))?;
        let trajectory_subscriber = services
            .trajectory
            .data
            .subscriber_builder()
            .create()
            .map_err(|e| ipc("creating trajectory subscriber", e))?;
        let trajectory_listener = services
            .trajectory
            .event
            .listener_builder()
            .create()
            .map_err(|e| ipc("creating trajectory listener", e))?;
        let status_subscriber = services
            .status
            .data
            .subscriber_builder()
            .create()
            .map_err(|e| ipc("creating status subscriber", e))?;
        let status_listener = services
            .status
            .event
            .listener_builder()
            .create()
            .map_err(|e| ipc("creating status listener", e))?;
        let client = Self {
            instance: instance.to_string(),
            node,
            services,
            state_publisher,
            state_notifier,
            cloud_publisher,
            cloud_notifier,
            line_publisher,
            line_notifier,
            trajectory_subscriber,
            trajectory_listener,
            status_subscriber,
            status_listener,
            latest: None,
            pending: None,
            latest_status: None,
            boot_id: None,
            old_boots: Vec::new(),
            restart: None,
            sent_state: false,
            sent_cloud: false,
            sent_line: false,
            cloud_sequence: 0,
            line_sequence: 0,
            spin: Duration::ZERO,
            unanswered: unanswered::Unanswered::new(),
        };
        client.hello()?;
        Ok(client)
    }

    /// Tells a running planner that this client connected, so that it delivers its
    /// last trajectory and status at once (see [`services::event_id::HELLO`]); without
    /// a planner it reaches nobody, and a planner that starts later announces itself.
    fn hello(&self) -> Result<(), ClientError> {
        self.state_notifier
            .notify_with_custom_event_id(EventId::new(services::event_id::HELLO))
            .map(|_| ())
            .map_err(|e| ipc("notifying the planner of a new client", e))
    }

    /// Makes SIGINT and SIGTERM end a blocking `wait_*` call with
    /// [`ClientError::Interrupted`] instead of killing the process (iceoryx2's
    /// process-wide signal handler; opt-in, because it changes the process's signal
    /// handling). Returns `Interrupted` if such a signal already arrived.
    pub fn catch_termination_signals(&self) -> Result<(), ClientError> {
        self.node
            .wait(Duration::ZERO)
            .map_err(|_| ClientError::Interrupted)
    }

    /// True once SIGINT or SIGTERM arrived since [`Self::catch_termination_signals`]
    /// (a signal that came while the caller was not blocked in a `wait_*` does not
    /// interrupt anything: a loop checks this once per round).
    pub fn termination_requested(&self) -> bool {
        self.node.wait(Duration::ZERO).is_err()
    }

    /// The instance name.
    pub fn instance(&self) -> &str {
        &self.instance
    }

    /// Publishes a vehicle state (sent as given; set `version` to [`WIRE_VERSION`],
    /// e.g. with [`VehicleState::new`]). Each state triggers one planning cycle.
    pub fn publish_state(&mut self, state: &VehicleState) -> Result<(), ClientError> {
        // A planner that (re)started since the last cloud (or line) gets it from the
        // history now, before the state that triggers its cycle.
        self.cloud_publisher
            .update_connections()
            .map_err(|e| ipc("updating cloud connections", e))?;
        if self.sent_line {
            self.line_publisher
                .update_connections()
                .map_err(|e| ipc("updating reference-line connections", e))?;
        }
        self.state_publisher
            .send_copy(*state)
            .map_err(|e| ipc("sending state", e))?;
        self.sent_state = true;
        self.unanswered.published(state.sequence);
        self.state_notifier
            .notify()
            .map_err(|e| ipc("notifying state", e))?;
        Ok(())
    }

    /// Loans room for `n` points in shared memory (zero copy). The slice grows in
    /// powers of two as needed.
    pub fn loan_points(&mut self, n: usize) -> Result<PointsLoan<'_>, ClientError> {
        let sample = self
            .cloud_publisher
            .loan_slice_uninit(n)
            .map_err(|e| ipc("loaning cloud", e))?;
        let sample = sample.write_from_fn(|_| LabeledPoint::default());
        Ok(PointsLoan {
            sample,
            client: self,
        })
    }

    /// Copies `points` into shared memory and sends them with `info`; returns the
    /// cloud's sequence number.
    pub fn publish_points(
        &mut self,
        points: &[LabeledPoint],
        info: CloudInfo,
    ) -> Result<u64, ClientError> {
        self.cloud_sequence += 1;
        let head = header(self.cloud_sequence, points.len() as u64, &info);
        self.publish_points_with_header(&head, points)?;
        Ok(self.cloud_sequence)
    }

    /// Sends `points` with a header exactly as given (for replay tools and tests that
    /// need to send inconsistent headers).
    pub fn publish_points_with_header(
        &mut self,
        head: &CloudHeader,
        points: &[LabeledPoint],
    ) -> Result<(), ClientError> {
        let mut sample = self
            .cloud_publisher
            .loan_slice_uninit(points.len())
            .map_err(|e| ipc("loaning cloud", e))?;
        *sample.user_header_mut() = *head;
        let sample = sample.write_from_slice(points);
        sample.send().map_err(|e| ipc("sending cloud", e))?;
        self.notify_cloud()
    }

    fn notify_cloud(&mut self) -> Result<(), ClientError> {
        self.sent_cloud = true;
        self.cloud_notifier
            .notify()
            .map(|_| ())
            .map_err(|e| ipc("notifying cloud", e))
    }

    /// Notes a planner boot id seen on a trajectory or a status. A boot id not seen
    /// before is a new planner process: a restart if another one was seen before
    /// (reported by the next `wait_*` call), and in any case the last state and cloud
    /// are re-offered to it.
    fn note_boot(&mut self, boot: u64) -> Result<(), ClientError> {
        if self.boot_id == Some(boot) || self.old_boots.contains(&boot) {
            return Ok(());
        }
        if let Some(old) = self.boot_id.replace(boot) {
            if self.old_boots.len() >= 8 {
                self.old_boots.remove(0);
            }
            self.old_boots.push(old);
            let first = self.restart.map_or(old, |(first, _)| first);
            self.restart = Some((first, boot));
            self.unanswered.restarted();
        }
        self.resync()
    }

    /// Re-offers the last cloud and state to a planner that connected since they were
    /// sent: the publishers deliver their history (one sample each) to new subscribers
    /// when they update their connections; the notifications wake the planner.
    fn resync(&mut self) -> Result<(), ClientError> {
        if self.sent_cloud {
            self.cloud_publisher
                .update_connections()
                .map_err(|e| ipc("updating cloud connections", e))?;
            self.cloud_notifier
                .notify()
                .map_err(|e| ipc("notifying cloud", e))?;
        }
        if self.sent_line {
            self.line_publisher
                .update_connections()
                .map_err(|e| ipc("updating reference-line connections", e))?;
            self.line_notifier
                .notify()
                .map_err(|e| ipc("notifying reference line", e))?;
        }
        if self.sent_state {
            self.state_publisher
                .update_connections()
                .map_err(|e| ipc("updating state connections", e))?;
            self.state_notifier
                .notify()
                .map_err(|e| ipc("notifying state", e))?;
        }
        Ok(())
    }

    /// Takes every trajectory that arrived; returns the newest one matching `accept`.
    fn drain(
        &mut self,
        mut accept: impl FnMut(&Trajectory) -> bool,
    ) -> Result<Option<Box<Trajectory>>, ClientError> {
        let mut found = None;
        loop {
            let sample = match self.trajectory_subscriber.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(e) => return Err(ipc("receiving trajectory", e)),
            };
            let t: &Trajectory = sample.payload();
            if t.version != WIRE_VERSION {
                continue;
            }
            self.note_boot(t.boot_id)?;
            if Some(t.boot_id) == self.boot_id {
                self.unanswered.answered(t.state_sequence);
            }
            let boxed = Box::new(*t);
            if accept(&boxed) {
                found = Some(boxed.clone());
            }
            if Some(boxed.boot_id) == self.boot_id {
                self.latest = Some(boxed);
            }
        }
        Ok(found)
    }

    /// The newest trajectory of the current planner received so far (takes what
    /// arrived, never blocks). A restart seen here is reported by the next `wait_*` call.
    pub fn latest_trajectory(&mut self) -> Option<&Trajectory> {
        let _ = self.drain(|_| false);
        self.latest.as_deref()
    }

    /// Makes the `wait_*` calls busy-poll for an answer for up to `spin` before they
    /// block on the trajectory event (default zero: block at once). For a client with a
    /// CPU of its own that waits for answers it expects within `spin`: the answer is
    /// taken without a wake-up from idle (on this project's VM ~40-50 µs less latency),
    /// at the price of that CPU spinning meanwhile.
    pub fn set_spin(&mut self, spin: Duration) {
        self.spin = spin;
    }

    /// Blocks until a trajectory with `sequence > after_seq` arrives (the planner's own
    /// counter, starting at 1), or `timeout` passes. Waits on the trajectory event, not
    /// by polling.
    ///
    /// Errors: [`ClientError::ServiceRestarted`] once when a new planner process was
    /// noticed (call again, with `after_seq = 0`: its numbers start again at 1; the
    /// last state was re-offered to it), [`ClientError::ServiceNotRunning`] or
    /// [`ClientError::Timeout`] when nothing came in time.
    pub fn wait_trajectory(
        &mut self,
        after_seq: u64,
        timeout: Duration,
    ) -> Result<Trajectory, ClientError> {
        self.wait_for(timeout, |t| t.sequence > after_seq)
    }

    /// Blocks until the trajectory answering the state with `state_sequence` arrives.
    pub fn wait_answer(
        &mut self,
        state_sequence: u64,
        timeout: Duration,
    ) -> Result<Trajectory, ClientError> {
        self.wait_for(timeout, |t| t.state_sequence == state_sequence)
    }

    fn wait_for(
        &mut self,
        timeout: Duration,
        mut accept: impl FnMut(&Trajectory) -> bool,
    ) -> Result<Trajectory, ClientError> {
        let start = Instant::now();
        if let Some(t) = self.pending.take()
            && accept(&t)
        {
            return Ok(*t);
        }
        loop {
            let found = self.drain(&mut accept)?;
            // A planner that just started announces itself by a status (and a
            // trajectory-event wake-up): noting its boot re-offers the last inputs.
            self.status()?;
            if let Some((old_boot_id, new_boot_id)) = self.restart.take() {
                self.pending = found;
                return Err(ClientError::ServiceRestarted {
                    old_boot_id,
                    new_boot_id,
                });
            }
            if let Some(t) = found {
                if !self.spin.is_zero() {
                    // The events of answers taken by polling: drained, so the next
                    // blocking wait does not wake for them.
                    self.trajectory_listener
                        .try_wait(|_| {})
                        .map_err(|e| wait_error("draining the trajectory event", e))?;
                }
                return Ok(*t);
            }
            let waited = start.elapsed();
            if waited >= timeout {
                return Err(self.nothing_came(waited));
            }
            if waited < self.spin {
                std::hint::spin_loop();
                continue;
            }
            self.trajectory_listener
                .timed_wait(|_| {}, timeout - waited)
                .map_err(|e| wait_error("waiting on trajectory event", e))?;
        }
    }

    fn nothing_came(&self, waited: Duration) -> ClientError {
        if self.is_service_running() {
            ClientError::Timeout { waited }
        } else {
            ClientError::ServiceNotRunning {
                instance: self.instance.clone(),
            }
        }
    }

    /// True when a planner publishes trajectories on this instance (dead processes are
    /// cleaned up first, so a killed planner does not count).
    pub fn is_service_running(&self) -> bool {
        self.node.try_cleanup_dead_nodes();
        self.services
            .trajectory
            .data
            .dynamic_config()
            .number_of_publishers()
            > 0
    }

    /// The newest status of the current planner received so far (takes what arrived,
    /// never blocks). A new planner seen here is handled as in [`Self::wait_trajectory`].
    pub fn status(&mut self) -> Result<Option<PlannerStatus>, ClientError> {
        while let Some(sample) = self
            .status_subscriber
            .receive()
            .map_err(|e| ipc("receiving status", e))?
        {
            let s = *sample.payload();
            drop(sample);
            if s.version != WIRE_VERSION {
                continue;
            }
            self.note_boot(s.boot_id)?;
            if Some(s.boot_id) == self.boot_id {
                self.latest_status = Some(s);
            }
        }
        Ok(self.latest_status)
    }

    /// Blocks (on the status event) until a planner serves this instance, or `timeout`
    /// passes; returns its first status. For a client started before the planner:
    /// inputs published before are then answered (they are re-offered to it).
    ///
    /// Errors: [`ClientError::ServiceNotRunning`] when no planner came in time.
    pub fn wait_for_service(&mut self, timeout: Duration) -> Result<PlannerStatus, ClientError> {
        let start = Instant::now();
        let mut dead = None;
        let mut asked = start;
        loop {
            let status = self.status()?;
            if self.is_service_running() {
                if let Some(s) = status
                    && Some(s.boot_id) != dead
                {
                    return Ok(s);
                }
            } else {
                // What was seen so far came from a planner that is gone.
                dead = self.boot_id;
            }
            let waited = start.elapsed();
            if waited >= timeout {
                return Err(self.nothing_came(waited));
            }
            if asked.elapsed() >= HELLO_PERIOD {
                // A planner that was starting when the last hello went out.
                self.hello()?;
                asked = Instant::now();
            }
            self.status_listener
                .timed_wait(|_| {}, (timeout - waited).min(HELLO_PERIOD))
                .map_err(|e| wait_error("waiting on status event", e))?;
        }
    }

    /// Blocks (on the status event) until a status accepted by `accept` arrives, or
    /// `timeout` passes; e.g. `|s| s.pid == pid` to wait for a planner process to be up.
    pub fn wait_status(
        &mut self,
        timeout: Duration,
        mut accept: impl FnMut(&PlannerStatus) -> bool,
    ) -> Result<PlannerStatus, ClientError> {
        let start = Instant::now();
        loop {
            if let Some(s) = self.status()?
                && accept(&s)
            {
                return Ok(s);
            }
            let waited = start.elapsed();
            if waited >= timeout {
                return Err(self.nothing_came(waited));
            }
            self.status_listener
                .timed_wait(|_| {}, timeout - waited)
                .map_err(|e| wait_error("waiting on status event", e))?;
        }
    }

    /// Blocks until the planner has finished with the cloud of `sequence` (the value
    /// [`Self::publish_points`] returned): its map is in use, or it was rejected, or a
    /// newer cloud of this client replaced it. The planner fits clouds in the
    /// background and plans each state on the newest map ready, so a client that needs
    /// its next state planned on this cloud calls this first. Returns that status.
    ///
    /// Errors: [`ClientError::ServiceNotRunning`] (or a timeout error) when no such
    /// status came within `timeout`.
    pub fn wait_cloud_taken(
        &mut self,
        sequence: u64,
        timeout: Duration,
    ) -> Result<PlannerStatus, ClientError> {
        self.wait_status(timeout, |s| s.last_cloud_sequence >= sequence)
    }

    /// Sends the drive objective's reference line: `points` `[x, y]` (m, world frame,
    /// in driving order; 2..=[`MAX_REFERENCE_POINTS`], finite, not all the same). The
    /// planner uses it from the next cycle (a state published after this call is
    /// planned with it) until another line or [`Self::clear_reference_line`]; a
    /// restarted planner gets it again. Returns the line's sequence number (see
    /// [`Self::wait_reference_line_taken`]).
    ///
    /// Errors: [`ClientError::InvalidReferenceLine`] for a line the planner would
    /// refuse (nothing is sent); a line that turns straight back on itself is refused
    /// by the planner only (`ReferenceLineStatus::Degenerate` in its status).
    pub fn send_reference_line(&mut self, points: &[[f64; 2]]) -> Result<u64, ClientError> {
        let line = ReferenceLine::from_points(self.line_sequence + 1, points)
            .map_err(|status| line_error(points, status))?;
        self.send_line(line)
    }

    /// Clears the reference line: from the next cycle the drive objective has no
    /// lateral term. Returns the message's sequence number.
    pub fn clear_reference_line(&mut self) -> Result<u64, ClientError> {
        self.send_line(ReferenceLine::clear(self.line_sequence + 1))
    }

    /// Sends a reference-line message exactly as given (for tests and tools that need
    /// to send one the planner refuses); the client's next line sequence continues
    /// after it.
    pub fn send_reference_line_message(&mut self, line: &ReferenceLine) -> Result<(), ClientError> {
        self.line_publisher
            .send_copy(*line)
            .map_err(|e| ipc("sending reference line", e))?;
        self.sent_line = true;
        self.line_sequence = self.line_sequence.max(line.sequence);
        self.line_notifier
            .notify()
            .map(|_| ())
            .map_err(|e| ipc("notifying reference line", e))
    }

    fn send_line(&mut self, line: ReferenceLine) -> Result<u64, ClientError> {
        self.send_reference_line_message(&line)?;
        Ok(line.sequence)
    }

    /// Blocks until the planner has finished with the reference-line message of
    /// `sequence` (applied or refused); returns that status (its
    /// `last_reference_line_status` says which).
    pub fn wait_reference_line_taken(
        &mut self,
        sequence: u64,
        timeout: Duration,
    ) -> Result<PlannerStatus, ClientError> {
        self.wait_status(timeout, |s| s.last_reference_line_sequence >= sequence)
    }

    /// States this client published that no planner will answer: those that reached
    /// a planner process which exited (or was killed) before it answered them, or were
    /// published while none ran, counted when the next planner is noticed. The newest
    /// of them is not among them: it is re-offered to the new planner. The planners'
    /// own counters cannot see these (the README's "every input is answered or
    /// counted" relies on this count across restarts).
    pub fn states_unanswered_at_restart(&self) -> u64 {
        self.unanswered.lost()
    }

    /// Boot id of the planner seen last (`None` before its first status or trajectory).
    pub fn planner_boot_id(&self) -> Option<u64> {
        self.boot_id
    }
}

/// The client's error for a line that [`ReferenceLine::from_points`] refused.
fn line_error(points: &[[f64; 2]], status: ReferenceLineStatus) -> ClientError {
    let n = points.len();
    let reason = match status {
        ReferenceLineStatus::OverCapacity => {
            format!("more than {MAX_REFERENCE_POINTS} points (send the part ahead of the ego)")
        }
        ReferenceLineStatus::NonFinite => {
            let i = points
                .iter()
                .position(|p| {
                    !p.iter()
                        .all(|c| c.is_finite() && c.abs() <= MAX_REFERENCE_COORDINATE)
                })
                .unwrap_or(0);
            format!(
                "point {i} {:?} is not finite or farther than {MAX_REFERENCE_COORDINATE} m",
                points.get(i)
            )
        }
        ReferenceLineStatus::TooFewPoints => {
            "a line needs at least 2 distinct points (use clear_reference_line to clear it)".into()
        }
        other => format!("{other:?}"),
    };
    ClientError::InvalidReferenceLine {
        points: n,
        status,
        reason,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_reference_lines_are_refused_with_the_planners_reason() {
        let cases: [(Vec<[f64; 2]>, ReferenceLineStatus, &str); 5] = [
            (
                vec![[0.0, 0.0]; MAX_REFERENCE_POINTS + 1],
                ReferenceLineStatus::OverCapacity,
                "more than 256 points",
            ),
            (
                vec![[0.0, 0.0], [1.0, f64::NAN]],
                ReferenceLineStatus::NonFinite,
                "point 1",
            ),
            (
                vec![[0.0, 0.0], [1.0, 1.0], [2e6, 0.0]],
                ReferenceLineStatus::NonFinite,
                "point 2",
            ),
            (
                vec![[3.0, 4.0]],
                ReferenceLineStatus::TooFewPoints,
                "2 distinct",
            ),
            (
                vec![[3.0, 4.0]; 3],
                ReferenceLineStatus::TooFewPoints,
                "2 distinct",
            ),
        ];
        for (points, want, text) in cases {
            let e = ReferenceLine::from_points(1, &points)
                .map_err(|s| line_error(&points, s))
                .expect_err("refused");
            let ClientError::InvalidReferenceLine {
                points: n, status, ..
            } = &e
            else {
                panic!("{e:?}");
            };
            assert_eq!((*n, *status), (points.len(), want));
            assert!(e.to_string().contains(text), "{e} lacks {text:?}");
        }
    }
}
