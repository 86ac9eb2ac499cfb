//! A ping/echo peer for the latency benchmark's raw-IPC baseline (`riskplan bench`).
//!
//! The bench publishes a *ping* on `riskplan/<instance>/ping`: a `[LabeledPoint]` slice
//! (any length, so a cloud-sized message can be sent too) with a [`CloudHeader`] whose
//! `sequence` numbers it, followed by a `notify()` on `riskplan/<instance>/ping/event`.
//! The echo peer answers each ping at once with a [`Trajectory`]-sized *pong* on
//! `riskplan/<instance>/pong` (`state_sequence` = the ping's sequence, `cloud_sequence`
//! = its number of points), notified on `riskplan/<instance>/pong/event`. It reads
//! only the header, never the points, so the round trip shows what the transport
//! costs: one small-header message in, one trajectory out, each with a WaitSet
//! wake-up on an event, exactly as in a planning cycle but without the planning.
//!
//! A *busy* ping ([`BUSY`], [`EchoClient::ping_busy`]) makes the peer spin for a given
//! time before it answers, so the bench's side sleeps on the event as long as it does
//! during a planning cycle (a long sleep costs more to wake from than a short one).
//!
//! [`EchoServer::serve`] takes `&self`, so the daemon can attach
//! [`EchoServer::listener`] to its own WaitSet and answer pings between cycles.
//! [`run_standalone`] runs the same server in a WaitSet loop of its own (the
//! `riskplan bench --echo-peer` process). [`EchoClient`] is the bench's side. Both
//! sides open the services through [`open_echo_services`], so their QoS agree.

use std::cell::Cell;
use std::time::{Duration, Instant};

use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{
    AllocationStrategy, CallbackProgression, PortFactory, ServiceName, WaitSetBuilder,
};
use iceoryx2::service::port_factory::{event, publish_subscribe};
use iceoryx2::waitset::WaitSetRunResult;
use riskplan_types::error::TypesError;
use riskplan_types::services::{Ipc, event_name, ipc_error, service_name};
use riskplan_types::wire::{CloudHeader, LabeledPoint, Trajectory, WIRE_VERSION};

/// Topic of the pings (bench -> echo peer).
pub const PING: &str = "ping";
/// Topic of the answers (echo peer -> bench).
pub const PONG: &str = "pong";

/// `CloudHeader::reserved` of a *busy* ping: the peer spins (stays busy, as a planner
/// computing) for `CloudHeader::timestamp_ns` nanoseconds (at most [`MAX_BUSY`]) before
/// it answers, and reports the time it spun in the pong's `timing.cycle_ns`.
pub const BUSY: u32 = 1;
/// Longest spin of a busy ping.
pub const MAX_BUSY: Duration = Duration::from_secs(2);

/// Subscriber buffer of both topics.
const BUFFER: usize = 4;
/// Ports and nodes per service.
const MAX_PORTS: usize = 8;
/// Initial slice capacity of a ping publisher (grows in powers of two).
const INITIAL_PING_POINTS: usize = 1024;

/// The ping and pong services of one instance, each with its event service.
#[derive(Debug)]
pub struct EchoServices {
    /// Pings: a point slice with a cloud header.
    pub ping: publish_subscribe::PortFactory<Ipc, [LabeledPoint], CloudHeader>,
    /// Wake-ups of the echo peer.
    pub ping_event: event::PortFactory<Ipc>,
    /// Pongs: a trajectory.
    pub pong: publish_subscribe::PortFactory<Ipc, Trajectory, ()>,
    /// Wake-ups of the bench.
    pub pong_event: event::PortFactory<Ipc>,
}

fn sn(name: &str) -> Result<ServiceName, TypesError> {
    ServiceName::new(name).map_err(|e| ipc_error(format!("service name {name:?}"), e))
}

fn open_event(
    node: &Node<Ipc>,
    instance: &str,
    topic: &str,
) -> Result<event::PortFactory<Ipc>, TypesError> {
    let name = event_name(instance, topic);
    node.service_builder(&sn(&name)?)
        .event()
        .max_notifiers(MAX_PORTS)
        .max_listeners(MAX_PORTS)
        .max_nodes(MAX_PORTS)
        .open_or_create()
        .map_err(|e| ipc_error(format!("opening service {name:?}"), e))
}

/// Opens (or creates) the ping/pong services of `instance` with one QoS for both sides.
pub fn open_echo_services(node: &Node<Ipc>, instance: &str) -> Result<EchoServices, TypesError> {
    riskplan_types::services::validate_instance(instance)?;
    let name = service_name(instance, PING);
    let ping = node
        .service_builder(&sn(&name)?)
        .publish_subscribe::<[LabeledPoint]>()
        .user_header::<CloudHeader>()
        .subscriber_max_buffer_size(BUFFER)
        .history_size(0)
        .max_publishers(MAX_PORTS)
        .max_subscribers(MAX_PORTS)
        .max_nodes(MAX_PORTS)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| ipc_error(format!("opening service {name:?}"), e))?;
    let name = service_name(instance, PONG);
    let pong = node
        .service_builder(&sn(&name)?)
        .publish_subscribe::<Trajectory>()
        .subscriber_max_buffer_size(BUFFER)
        .history_size(0)
        .max_publishers(MAX_PORTS)
        .max_subscribers(MAX_PORTS)
        .max_nodes(MAX_PORTS)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| ipc_error(format!("opening service {name:?}"), e))?;
    Ok(EchoServices {
        ping,
        ping_event: open_event(node, instance, PING)?,
        pong,
        pong_event: open_event(node, instance, PONG)?,
    })
}

/// The echo peer: answers every ping with a trajectory-sized pong.
pub struct EchoServer {
    _services: EchoServices,
    subscriber: Subscriber<Ipc, [LabeledPoint], CloudHeader>,
    listener: Listener<Ipc>,
    publisher: Publisher<Ipc, Trajectory, ()>,
    notifier: Notifier<Ipc>,
    template: Box<Trajectory>,
    answered: Cell<u64>,
}

impl std::fmt::Debug for EchoServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EchoServer")
            .field("answered", &self.answered.get())
            .finish_non_exhaustive()
    }
}

impl EchoServer {
    /// The echo peer of `instance` on `node`.
    pub fn new(node: &Node<Ipc>, instance: &str) -> Result<Self, TypesError> {
        let services = open_echo_services(node, instance)?;
        let subscriber = services
            .ping
            .subscriber_builder()
            .create()
            .map_err(|e| ipc_error("creating ping subscriber", e))?;
        let listener = services
            .ping_event
            .listener_builder()
            .create()
            .map_err(|e| ipc_error("creating ping listener", e))?;
        let publisher = services
            .pong
            .publisher_builder()
            .create()
            .map_err(|e| ipc_error("creating pong publisher", e))?;
        let notifier = services
            .pong_event
            .notifier_builder()
            .create()
            .map_err(|e| ipc_error("creating pong notifier", e))?;
        Ok(Self {
            _services: services,
            subscriber,
            listener,
            publisher,
            notifier,
            template: Box::default(),
            answered: Cell::new(0),
        })
    }

    /// The listener to attach to a WaitSet; call [`EchoServer::serve`] when it fires.
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }

    /// Pings answered so far.
    pub fn answered(&self) -> u64 {
        self.answered.get()
    }

    /// True when a ping waits (polled, without draining its event).
    pub fn has_pings(&self) -> Result<bool, TypesError> {
        self.subscriber
            .has_samples()
            .map_err(|e| ipc_error("polling pings", e))
    }

    /// Answers every ping that arrived, then drains the ping event (after the answers,
    /// so the drain is not on the round trip) and answers the pings that came before
    /// the drain; returns how many it answered.
    pub fn serve(&self) -> Result<u64, TypesError> {
        let mut n = self.answer_all()?;
        loop {
            self.listener
                .try_wait(|_| {})
                .map_err(|e| ipc_error("draining ping event", e))?;
            if !self.has_pings()? {
                return Ok(n);
            }
            n += self.answer_all()?;
        }
    }

    /// Answers every ping waiting in the subscriber; returns how many.
    fn answer_all(&self) -> Result<u64, TypesError> {
        let mut n = 0;
        while let Some(ping) = self
            .subscriber
            .receive()
            .map_err(|e| ipc_error("receiving ping", e))?
        {
            let header = *ping.user_header();
            drop(ping);
            let busy = if header.reserved == BUSY {
                let start = Instant::now();
                let until = Duration::from_nanos(header.timestamp_ns).min(MAX_BUSY);
                while start.elapsed() < until {
                    std::hint::spin_loop();
                }
                start.elapsed().as_nanos() as u64
            } else {
                0
            };
            // Built like the daemon's answer: a whole Trajectory copied into the loan.
            let mut answer = *self.template;
            answer.version = WIRE_VERSION;
            answer.state_sequence = header.sequence;
            answer.state_timestamp_ns = header.timestamp_ns;
            answer.cloud_sequence = header.num_points;
            answer.sequence = self.answered.get() + 1;
            answer.timing.cycle_ns = busy;
            let sample = self
                .publisher
                .loan_uninit()
                .map_err(|e| ipc_error("loaning pong", e))?;
            sample
                .write_payload(answer)
                .send()
                .map_err(|e| ipc_error("sending pong", e))?;
            self.notifier
                .notify()
                .map_err(|e| ipc_error("notifying pong", e))?;
            self.answered.set(self.answered.get() + 1);
            n += 1;
        }
        Ok(n)
    }
}

/// Runs an echo peer for `instance` in its own WaitSet loop until SIGINT/SIGTERM.
/// Returns the number of pings answered.
pub fn run_standalone(node: &Node<Ipc>, instance: &str) -> Result<u64, TypesError> {
    run_until(node, instance, &|| false)
}

/// Runs an echo peer for `instance` until SIGINT/SIGTERM or until `stop()` returns
/// true (checked at least every 100 ms). Returns the number of pings answered.
pub fn run_until(
    node: &Node<Ipc>,
    instance: &str,
    stop: &dyn Fn() -> bool,
) -> Result<u64, TypesError> {
    let server = EchoServer::new(node, instance)?;
    let waitset = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(|e| ipc_error("creating waitset", e))?;
    let guard = waitset
        .attach_notification(server.listener())
        .map_err(|e| ipc_error("attaching ping listener", e))?;
    while !stop() {
        let mut failure = None;
        let result = waitset.wait_and_process_once_with_timeout(
            |id| {
                if id.has_event_from(&guard)
                    && let Err(e) = server.serve()
                {
                    failure = Some(e);
                }
                CallbackProgression::Continue
            },
            Duration::from_millis(100),
        );
        match result {
            Ok(WaitSetRunResult::Interrupt) | Ok(WaitSetRunResult::TerminationRequest) => break,
            Ok(_) => {}
            Err(e) => return Err(ipc_error("waiting", e)),
        }
        if let Some(e) = failure {
            return Err(e);
        }
    }
    Ok(server.answered())
}

/// The bench's side: sends pings, waits for the pongs on the pong event (busy-polling
/// first only with [`EchoClient::set_spin`]).
pub struct EchoClient {
    services: EchoServices,
    publisher: Publisher<Ipc, [LabeledPoint], CloudHeader>,
    notifier: Notifier<Ipc>,
    subscriber: Subscriber<Ipc, Trajectory, ()>,
    listener: Listener<Ipc>,
    sequence: u64,
    /// The last answer, copied out of shared memory (as the planner client does).
    last: Box<Trajectory>,
    /// Busy-polling before blocking, as `PlannerClient::set_spin`.
    spin: Duration,
}

impl std::fmt::Debug for EchoClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EchoClient")
            .field("sequence", &self.sequence)
            .finish_non_exhaustive()
    }
}

/// How a ping went.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PingResult {
    /// From just before the ping's `send` to the pong copied out (the round trip).
    pub round_trip: Duration,
    /// Writing the ping's points into the loan (before the clock starts).
    pub fill: Duration,
    /// How long the peer spun before answering (busy pings only).
    pub peer_busy: Duration,
}

impl EchoClient {
    /// A client of the echo peer of `instance`.
    pub fn new(node: &Node<Ipc>, instance: &str) -> Result<Self, TypesError> {
        let services = open_echo_services(node, instance)?;
        let publisher = services
            .ping
            .publisher_builder()
            .initial_max_slice_len(INITIAL_PING_POINTS)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| ipc_error("creating ping publisher", e))?;
        let notifier = services
            .ping_event
            .notifier_builder()
            .create()
            .map_err(|e| ipc_error("creating ping notifier", e))?;
        let subscriber = services
            .pong
            .subscriber_builder()
            .create()
            .map_err(|e| ipc_error("creating pong subscriber", e))?;
        let listener = services
            .pong_event
            .listener_builder()
            .create()
            .map_err(|e| ipc_error("creating pong listener", e))?;
        Ok(Self {
            services,
            publisher,
            notifier,
            subscriber,
            listener,
            sequence: 0,
            last: Box::default(),
            spin: Duration::ZERO,
        })
    }

    /// Busy-polls for a pong for up to `spin` before blocking on the pong event, as
    /// `PlannerClient::set_spin` does for trajectories (the same wake-up mechanism).
    pub fn set_spin(&mut self, spin: Duration) {
        self.spin = spin;
    }

    /// True when an echo peer (a pong publisher) is up.
    pub fn peer_present(&self) -> bool {
        self.services.pong.dynamic_config().number_of_publishers() > 0
    }

    /// The last answer received.
    pub fn last(&self) -> &Trajectory {
        &self.last
    }

    /// Sends one ping of `points` points (at least 1) and waits up to `timeout` for
    /// its pong. `Ok(None)` on a time-out.
    pub fn ping(
        &mut self,
        points: usize,
        timeout: Duration,
    ) -> Result<Option<PingResult>, TypesError> {
        self.ping_busy(points, Duration::ZERO, timeout)
    }

    /// As [`EchoClient::ping`], but the peer stays busy for `busy` (a [`BUSY`] ping)
    /// before it answers, while this side sleeps on the pong event, as in a planning
    /// cycle. Subtract [`PingResult::peer_busy`] from the round trip for the IPC part.
    pub fn ping_busy(
        &mut self,
        points: usize,
        busy: Duration,
        timeout: Duration,
    ) -> Result<Option<PingResult>, TypesError> {
        let n = points.max(1);
        let fill_start = Instant::now();
        let sample = self
            .publisher
            .loan_slice_uninit(n)
            .map_err(|e| ipc_error("loaning ping", e))?;
        let mut sample = sample.write_from_fn(|i| LabeledPoint {
            x: i as f32,
            y: 0.0,
            class: 0,
            vx: 0.0,
            vy: 0.0,
        });
        self.sequence += 1;
        let seq = self.sequence;
        let busy = busy.min(MAX_BUSY);
        *sample.user_header_mut() = CloudHeader {
            version: WIRE_VERSION,
            reserved: if busy.is_zero() { 0 } else { BUSY },
            sequence: seq,
            timestamp_ns: busy.as_nanos() as u64,
            num_points: n as u64,
            ..CloudHeader::default()
        };
        let fill = fill_start.elapsed();
        let start = Instant::now();
        sample.send().map_err(|e| ipc_error("sending ping", e))?;
        self.notifier
            .notify()
            .map_err(|e| ipc_error("notifying ping", e))?;
        loop {
            while let Some(pong) = self
                .subscriber
                .receive()
                .map_err(|e| ipc_error("receiving pong", e))?
            {
                if pong.payload().state_sequence == seq {
                    let round_trip = start.elapsed();
                    *self.last = *pong.payload();
                    drop(pong);
                    if !self.spin.is_zero() {
                        // The events of answers taken by polling: drained, so the next
                        // blocking wait does not wake for them.
                        self.listener
                            .try_wait(|_| {})
                            .map_err(|e| ipc_error("draining pong event", e))?;
                    }
                    return Ok(Some(PingResult {
                        round_trip,
                        fill,
                        peer_busy: Duration::from_nanos(self.last.timing.cycle_ns),
                    }));
                }
            }
            let waited = start.elapsed();
            if waited >= timeout {
                return Ok(None);
            }
            if waited < self.spin {
                std::hint::spin_loop();
                continue;
            }
            self.listener
                .timed_wait(|_| {}, timeout - waited)
                .map_err(|e| ipc_error("waiting on pong event", e))?;
        }
    }
}
