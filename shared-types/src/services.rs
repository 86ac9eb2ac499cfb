//! The riskplan iceoryx2 services: names, quality of service, and the one function
//! that opens or creates them, shared by the planner and its clients.
//!
//! iceoryx2's rule is that the creator's QoS settings win and an opener asking for
//! more fails; so every process builds every service through
//! [`open_or_create_services`] and nobody can ask for something different.
//!
//! Names: `riskplan/<instance>/{state,points,reference_line,trajectory,status}`, each
//! paired with an
//! event service `<name>/event` whose `notify()` follows every send, because only an
//! event `Listener` can wake a `WaitSet`.

use iceoryx2::config::Config;
use iceoryx2::node::Node;
use iceoryx2::port::backpressure_strategy::BackpressureStrategy;
use iceoryx2::prelude::{
    AllocationStrategy, FileName, NodeBuilder, NodeName, Path, SemanticString, ServiceName, ipc,
};
use iceoryx2::service::port_factory::{event, publish_subscribe};

use crate::error::TypesError;
use crate::wire::{
    self, CloudHeader, LabeledPoint, PlannerStatus, ReferenceLine, Trajectory, VehicleState,
};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};

/// The iceoryx2 service variant riskplan uses (inter-process, ports `!Send`).
pub type Ipc = ipc::Service;

/// Topic names below the instance prefix.
pub mod topic {
    /// Vehicle states, localisation -> planner.
    pub const STATE: &str = "state";
    /// Labelled point clouds, perception -> planner.
    pub const POINTS: &str = "points";
    /// The drive objective's reference line, route planning -> planner (sent when the
    /// route changes, not every cycle).
    pub const REFERENCE_LINE: &str = "reference_line";
    /// Planned trajectories, planner -> control.
    pub const TRAJECTORY: &str = "trajectory";
    /// Planner health.
    pub const STATUS: &str = "status";
    /// Ownership marker of an instance: a service with one publisher slot that the
    /// running planner holds (see [`super::open_owner_service`]).
    pub const OWNER: &str = "planner";
}

/// The quality of service every riskplan service is created with.
pub mod qos {
    /// Subscriber buffer of the state topic (the planner drains it every cycle and
    /// counts the superseded ones).
    pub const STATE_BUFFER: usize = 16;
    /// Subscriber buffer of the point topic.
    pub const POINTS_BUFFER: usize = 4;
    /// Subscriber buffer of the reference-line topic (the planner takes every line
    /// each wake-up and applies the newest; with safe overflow a burst keeps the
    /// newest).
    pub const REFERENCE_LINE_BUFFER: usize = 4;
    /// Subscriber buffer of the trajectory topic.
    pub const TRAJECTORY_BUFFER: usize = 8;
    /// Subscriber buffer of the status topic.
    pub const STATUS_BUFFER: usize = 2;
    /// History kept for late joiners (a restarted planner gets the last cloud and state;
    /// a new client gets the last trajectory and status).
    pub const HISTORY: usize = 1;
    /// Publishers per topic (several test or replay tools may publish at once).
    pub const MAX_PUBLISHERS: usize = 4;
    /// Subscribers per topic.
    pub const MAX_SUBSCRIBERS: usize = 16;
    /// Nodes per service.
    pub const MAX_NODES: usize = 32;
    /// Samples a subscriber may hold at once.
    pub const MAX_BORROWED: usize = 4;
    /// Notifiers and listeners per event service.
    pub const MAX_EVENT_PORTS: usize = 32;
    /// Initial slice capacity of a cloud publisher; grows in powers of two.
    pub const INITIAL_MAX_POINTS: usize = 4096;
    /// Safe overflow (a full subscriber buffer drops its oldest sample) on the input
    /// topics (state, points, reference line) and the status: the planner drains them every cycle and
    /// counts sequence gaps as dropped, and only the newest status matters.
    pub const SAFE_OVERFLOW_INPUTS: bool = true;
    /// No safe overflow on the trajectory topic: the planner's publisher uses
    /// `BackpressureStrategy::DiscardData` (see [`super::trajectory_publisher`]), so a
    /// full subscriber buffer makes `send` skip that subscriber, which the planner sees
    /// (`send` returns the number of subscribers reached) and counts as undelivered.
    /// The planner never blocks on a reader.
    pub const SAFE_OVERFLOW_TRAJECTORY: bool = false;
}

/// Event ids on the state event service `riskplan/<instance>/state/event`.
pub mod event_id {
    /// A state was sent (the default id of every notifier).
    pub const INPUT: usize = 0;
    /// A client connected: the planner delivers its last trajectory and status to new
    /// subscribers (iceoryx2 delivers a publisher's history only when it updates its
    /// connections, which an idle planner would not do) and publishes a fresh status.
    /// A subscriber that does not send it gets the same within
    /// [`super::CONNECTIONS_PERIOD`].
    pub const HELLO: usize = 1;
}

/// How often, at most, an idle planner looks for new subscribers on its own.
pub const CONNECTIONS_PERIOD: std::time::Duration = std::time::Duration::from_secs(1);

/// Longest accepted instance name.
pub const MAX_INSTANCE_LEN: usize = 64;

/// Checks an instance name: 1..=64 characters of `[A-Za-z0-9_-]`.
pub fn validate_instance(instance: &str) -> Result<(), TypesError> {
    let ok = !instance.is_empty()
        && instance.len() <= MAX_INSTANCE_LEN
        && instance
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(TypesError::field(
            "service",
            "instance",
            format!("must be 1..={MAX_INSTANCE_LEN} characters of [A-Za-z0-9_-], got {instance:?}"),
        ))
    }
}

/// `riskplan/<instance>/<topic>`.
pub fn service_name(instance: &str, topic: &str) -> String {
    format!("riskplan/{instance}/{topic}")
}

/// `riskplan/<instance>/<topic>/event`.
pub fn event_name(instance: &str, topic: &str) -> String {
    format!("riskplan/{instance}/{topic}/event")
}

fn ipc_err(context: impl Into<String>, e: impl std::fmt::Debug) -> TypesError {
    TypesError::Ipc {
        context: context.into(),
        message: format!("{e:?}"),
    }
}

/// An iceoryx2 [`Config`] with its own file prefix and root directory, so that
/// parallel tests (or several planners) never meet by accident.
///
/// `prefix` becomes the prefix of every shared-memory file (`/dev/shm/<prefix>*`);
/// `root` (absolute, e.g. `/tmp/riskplan-test-42/`) holds the node and service files.
pub fn config_with_prefix(prefix: &str, root: Option<&str>) -> Result<Config, TypesError> {
    let mut config = Config::default();
    config.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|e| ipc_err(format!("prefix {prefix:?}"), e))?;
    if let Some(root) = root {
        let root = if root.ends_with('/') {
            root.to_string()
        } else {
            format!("{root}/")
        };
        let path = Path::new(root.as_bytes()).map_err(|e| ipc_err(format!("root {root:?}"), e))?;
        config.global.set_root_path(&path);
    }
    Ok(config)
}

/// Creates a node named `name`, with `config` or iceoryx2's global config. A new
/// node removes what dead nodes (crashed processes) left behind.
pub fn create_node(name: &str, config: Option<&Config>) -> Result<Node<Ipc>, TypesError> {
    let node_name = NodeName::new(name).map_err(|e| ipc_err(format!("node name {name:?}"), e))?;
    let mut builder = NodeBuilder::new().name(&node_name);
    if let Some(config) = config {
        builder = builder.config(config);
    }
    builder
        .create::<Ipc>()
        .map_err(|e| ipc_err(format!("creating node {name:?}"), e))
}

/// A publish-subscribe service and its paired event service.
#[derive(Debug)]
pub struct Topic<
    Payload: std::fmt::Debug + iceoryx2::prelude::IceoryxSend + ?Sized,
    Header: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend,
> {
    /// The data.
    pub data: publish_subscribe::PortFactory<Ipc, Payload, Header>,
    /// The wake-ups: notify after each send.
    pub event: event::PortFactory<Ipc>,
    /// The data service's name.
    pub name: String,
}

/// All services of one planner instance.
#[derive(Debug)]
pub struct PlannerServices {
    /// Vehicle states.
    pub state: Topic<VehicleState, ()>,
    /// Point clouds: a `[LabeledPoint]` slice with a [`CloudHeader`].
    pub points: Topic<[LabeledPoint], CloudHeader>,
    /// The drive objective's reference line.
    pub reference_line: Topic<ReferenceLine, ()>,
    /// Planned trajectories.
    pub trajectory: Topic<Trajectory, ()>,
    /// Planner health.
    pub status: Topic<PlannerStatus, ()>,
}

fn open_event(
    node: &Node<Ipc>,
    instance: &str,
    topic: &str,
) -> Result<event::PortFactory<Ipc>, TypesError> {
    let name = event_name(instance, topic);
    let sn = ServiceName::new(&name).map_err(|e| ipc_err(format!("service name {name:?}"), e))?;
    node.service_builder(&sn)
        .event()
        .max_notifiers(qos::MAX_EVENT_PORTS)
        .max_listeners(qos::MAX_EVENT_PORTS)
        .max_nodes(qos::MAX_NODES)
        .open_or_create()
        .map_err(|e| ipc_err(format!("opening service {name:?}"), e))
}

/// The error of opening the publish-subscribe service `name` whose types are
/// `expected`: [`TypesError::IncompatibleWire`] when iceoryx2 finds other message types
/// (another riskplan wire version created it), else [`TypesError::Ipc`].
fn open_err(name: &str, expected: &str, e: PublishSubscribeOpenOrCreateError) -> TypesError {
    match e {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            PublishSubscribeOpenError::IncompatibleTypes,
        ) => TypesError::IncompatibleWire {
            service: name.to_string(),
            expected: expected.to_string(),
            version: wire::WIRE_VERSION,
        },
        other => ipc_err(format!("opening service {name:?}"), other),
    }
}

fn sn(name: &str) -> Result<ServiceName, TypesError> {
    ServiceName::new(name).map_err(|e| ipc_err(format!("service name {name:?}"), e))
}

/// Opens (or creates, if this process comes first) every service of `instance`,
/// always with the QoS of [`qos`].
pub fn open_or_create_services(
    node: &Node<Ipc>,
    instance: &str,
) -> Result<PlannerServices, TypesError> {
    validate_instance(instance)?;

    // One QoS for every topic: `$builder` is the typed publish-subscribe builder.
    macro_rules! topic {
        ($topic:expr, $buffer:expr, $overflow:expr, $types:expr, |$b:ident| $typed:expr) => {{
            let name = service_name(instance, $topic);
            let $b = node.service_builder(&sn(&name)?);
            Topic {
                data: $typed
                    .subscriber_max_buffer_size($buffer)
                    .history_size(qos::HISTORY)
                    .max_publishers(qos::MAX_PUBLISHERS)
                    .max_subscribers(qos::MAX_SUBSCRIBERS)
                    .max_nodes(qos::MAX_NODES)
                    .subscriber_max_borrowed_samples(qos::MAX_BORROWED)
                    .enable_safe_overflow($overflow)
                    .open_or_create()
                    .map_err(|e| open_err(&name, $types, e))?,
                event: open_event(node, instance, $topic)?,
                name,
            }
        }};
    }
    let inputs = qos::SAFE_OVERFLOW_INPUTS;
    let [
        point_type,
        header_type,
        state_type,
        trajectory_type,
        status_type,
        line_type,
    ] = wire::WIRE_TYPE_NAMES;
    let state = topic!(topic::STATE, qos::STATE_BUFFER, inputs, state_type, |b| {
        b.publish_subscribe::<VehicleState>()
    });
    let points_types = format!("[{point_type}] with header {header_type}");
    let points = topic!(
        topic::POINTS,
        qos::POINTS_BUFFER,
        inputs,
        &points_types,
        |b| b
            .publish_subscribe::<[LabeledPoint]>()
            .user_header::<CloudHeader>()
    );
    let reference_line = topic!(
        topic::REFERENCE_LINE,
        qos::REFERENCE_LINE_BUFFER,
        inputs,
        line_type,
        |b| b.publish_subscribe::<ReferenceLine>()
    );
    let trajectory = topic!(
        topic::TRAJECTORY,
        qos::TRAJECTORY_BUFFER,
        qos::SAFE_OVERFLOW_TRAJECTORY,
        trajectory_type,
        |b| b.publish_subscribe::<Trajectory>()
    );
    let status = topic!(
        topic::STATUS,
        qos::STATUS_BUFFER,
        inputs,
        status_type,
        |b| b.publish_subscribe::<PlannerStatus>()
    );

    Ok(PlannerServices {
        state,
        points,
        reference_line,
        trajectory,
        status,
    })
}

/// A cloud publisher: starts with room for [`qos::INITIAL_MAX_POINTS`] points and grows
/// in powers of two, so any cloud up to the planner's `max_points` can be loaned.
pub fn cloud_publisher(
    points: &Topic<[LabeledPoint], CloudHeader>,
) -> Result<iceoryx2::port::publisher::Publisher<Ipc, [LabeledPoint], CloudHeader>, TypesError> {
    points
        .data
        .publisher_builder()
        .initial_max_slice_len(qos::INITIAL_MAX_POINTS)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(|e| ipc_err(format!("creating publisher of {:?}", points.name), e))
}

/// The trajectory publisher: `BackpressureStrategy::DiscardData`, so a subscriber whose
/// buffer is full is skipped instead of blocking the planner (the topic has no safe
/// overflow, see [`qos::SAFE_OVERFLOW_TRAJECTORY`]); `send` returns how many
/// subscribers were reached.
pub fn trajectory_publisher(
    trajectory: &Topic<Trajectory, ()>,
) -> Result<iceoryx2::port::publisher::Publisher<Ipc, Trajectory, ()>, TypesError> {
    trajectory
        .data
        .publisher_builder()
        .backpressure_strategy(BackpressureStrategy::DiscardData)
        .create()
        .map_err(|e| ipc_err(format!("creating publisher of {:?}", trajectory.name), e))
}

/// The instance's ownership marker `riskplan/<instance>/planner`: a publish-subscribe
/// service of the owner's process id with exactly one publisher slot. The planner that
/// creates the publisher owns the instance; a second planner's publisher creation
/// fails with `ExceedsMaxSupportedPublishers` (iceoryx2 registers ports atomically, so
/// two planners starting at once cannot both win). A crashed owner's slot is freed by
/// iceoryx2's dead-node cleanup.
pub fn open_owner_service(
    node: &Node<Ipc>,
    instance: &str,
) -> Result<publish_subscribe::PortFactory<Ipc, u64, ()>, TypesError> {
    validate_instance(instance)?;
    let name = service_name(instance, topic::OWNER);
    node.service_builder(&sn(&name)?)
        .publish_subscribe::<u64>()
        .max_publishers(1)
        .max_subscribers(qos::MAX_SUBSCRIBERS)
        .max_nodes(qos::MAX_NODES)
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| ipc_err(format!("opening service {name:?}"), e))
}

/// Wraps an iceoryx2 error of `context` (for callers building ports).
pub fn ipc_error(context: impl Into<String>, e: impl std::fmt::Debug) -> TypesError {
    ipc_err(context, e)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn instance_names() {
        assert!(validate_instance("car-1_a").is_ok());
        assert!(validate_instance("").is_err());
        assert!(validate_instance("a/b").is_err());
        assert!(validate_instance(&"x".repeat(65)).is_err());
        assert_eq!(service_name("a", topic::STATE), "riskplan/a/state");
        assert_eq!(event_name("a", topic::POINTS), "riskplan/a/points/event");
    }

    use iceoryx2::prelude::ZeroCopySend;

    /// The wire-1 point, as a planner or client of the previous release declares it.
    #[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
    #[repr(C)]
    #[type_name("riskplan::LabeledPoint/1")]
    struct LabeledPointV1 {
        x: f32,
        y: f32,
        class: u32,
    }

    fn remove_files(prefix: &str, root: &str) {
        let _ = std::fs::remove_dir_all(root);
        if let Ok(dir) = std::fs::read_dir("/dev/shm") {
            for e in dir.flatten() {
                if e.file_name().to_string_lossy().starts_with(prefix) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
    }

    #[test]
    fn services_of_an_older_wire_version_are_refused_naming_the_versions() {
        let pid = std::process::id();
        let prefix = format!("rpunitv{pid}_");
        let root = format!("/tmp/riskplan-unit-v{pid}/");
        let config = config_with_prefix(&prefix, Some(&root)).expect("config");
        {
            let node = create_node("old", Some(&config)).expect("node");
            let name = service_name("old", topic::POINTS);
            // What a wire-1 process creates: the old point type under the same name.
            let _old = node
                .service_builder(&sn(&name).expect("name"))
                .publish_subscribe::<[LabeledPointV1]>()
                .user_header::<CloudHeader>()
                .open_or_create()
                .expect("old service");
            let Err(e) = open_or_create_services(&node, "old") else {
                panic!("an old-version service is refused");
            };
            assert!(
                matches!(&e, TypesError::IncompatibleWire { service, version: 3, .. }
                    if service == "riskplan/old/points"),
                "{e:?}"
            );
            let text = e.to_string();
            for part in [
                "riskplan/old/points",
                "wire version 3",
                "riskplan::LabeledPoint/2",
            ] {
                assert!(text.contains(part), "{text:?} lacks {part:?}");
            }
        }
        remove_files(&prefix, &root);
    }

    #[test]
    fn services_open_twice_with_the_same_qos() {
        let pid = std::process::id();
        let prefix = format!("rpunit{pid}_");
        let root = format!("/tmp/riskplan-unit-{pid}/");
        let config = config_with_prefix(&prefix, Some(&root)).expect("config");
        {
            let node = create_node("unit", Some(&config)).expect("node");
            let a = open_or_create_services(&node, "unit").expect("create");
            let b = open_or_create_services(&node, "unit").expect("open");
            let publisher = cloud_publisher(&a.points).expect("publisher");
            let subscriber = b
                .points
                .data
                .subscriber_builder()
                .create()
                .expect("subscriber");
            let n = 3 * qos::INITIAL_MAX_POINTS;
            let mut sample = publisher.loan_slice_uninit(n).expect("loan grows");
            sample.user_header_mut().num_points = n as u64;
            let sample = sample
                .write_from_fn(|i| LabeledPoint::new(i as f32, 0.0, 0).with_velocity(1.5, -2.0));
            sample.send().expect("send");
            let got = subscriber.receive().expect("receive").expect("a sample");
            assert_eq!(got.payload().len(), n);
            assert_eq!(got.user_header().num_points, n as u64);
            assert_eq!(got.payload()[n - 1].x, (n - 1) as f32);
            assert_eq!(
                (got.payload()[n - 1].vx, got.payload()[n - 1].vy),
                (1.5, -2.0)
            );
        }
        let _ = std::fs::remove_dir_all(&root);
        if let Ok(dir) = std::fs::read_dir("/dev/shm") {
            for e in dir.flatten() {
                if e.file_name().to_string_lossy().starts_with(&prefix) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
    }
}
