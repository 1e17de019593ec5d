//! The run's services, defined once for both sides: their names, their payloads, their limits
//! (every size derived from the population in [`ServiceLimits`]), how the world creates them and
//! how the other processes open them (one helper, retrying until the world made them).
//!
//! | service | pattern | who | payload |
//! | --- | --- | --- | --- |
//! | `perception` | pub/sub `[TickSlot]`, `WireHeader` user header | world -> N agents | per robot: its perception and the pose it published for t-1 |
//! | `command.<s>` | pub/sub `AgentMessage`, one service per [`COMMAND_SHARD_ROBOTS`] robots (robot `r` on shard `r / COMMAND_SHARD_ROBOTS`) | N agents -> world | joins, then per tick the command and the published pose |
//! | `command` | event (joins only) | N agents -> world | wakes the world for a join |
//! | `pose` | pub/sub `PoseMessage` | N agents -> observers | each robot's published pose (sent while an observer subscribes) |
//! | `control` | pub/sub bytes (bincode) | world -> agents | join accepted (with the scenario) or refused |
//! | `events` | pub/sub bytes, no overflow | world -> recorder | started, refused, tick records, fault requests, finished, failed |
//! | `supervisor` | pub/sub bytes | `cogswarm` -> world | answers to the world's fault requests, with the run's secret |
//! | `body` | pub/sub `BodyMessage` | bridges -> world | a bridge's join, then its robot's measured poses (runs with bridged robots only) |
//! | `body-command` | pub/sub `BodyCommand` | world -> bridges | per tick, each external body's command (runs with bridged robots only) |

use crate::run::{iox, service_name};
use crate::TransportError;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use proto::wire::{
    decode_control, AgentMessage, BodyCommand, BodyMessage, Control, ControlAddress, DropCounts,
    PoseMessage, TickSlot, WireHeader, PROTOCOL_VERSION,
};
use std::time::{Duration, Instant};

/// The services of a run, by name: the contract's (`proto::names`).
pub use proto::names::services;

/// Every size of a run's services, derived from the number of robots in one place.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ServiceLimits {
    pub robots: usize,
    /// Nodes of the run: the world, N agents, the recorder, and room for observers, a bridge and
    /// processes that come and go (a restarted agent's node exists beside its dead one's until
    /// the dead one is cleaned).
    pub nodes: usize,
    /// Subscribers of the perception batch: N agents and a few observers.
    pub perception_subscribers: usize,
    /// Publishers of `command`: N agents and spares for restarts and hand-started agents.
    pub command_publishers: usize,
    /// Processes besides the world that may watch the pose service.
    pub pose_observers: usize,
    /// Samples an agent's command may queue at the world.
    pub command_buffer: usize,
    /// Event records the recorder may lag behind before the world waits for it.
    pub events_buffer: usize,
    /// Bytes a control message may hold (join answers carry the scenario, about 2 KiB for
    /// `paper`): the world sizes it from its scenario ([`ServiceLimits::with_scenario_bytes`]).
    pub control_message_bytes: usize,
    /// Control messages a subscriber may hold unread (the oldest are overwritten). Every agent
    /// that has not joined yet receives every answer; it skips the others' by their address, and
    /// sleeps until its own is published (its join word), so that it must only drain its queue
    /// before this many more answers follow its own. One lost is sent again on the agent's next
    /// join (after 200 ms, backing off). The world's control segment holds
    /// `subscribers x (control_buffer + 2)` messages of `control_message_bytes`.
    pub control_buffer: usize,
    /// Bytes an event starts with (a tick record of N robots; it grows by powers of two).
    pub event_message_bytes: usize,
    /// Bytes a supervisor answer starts with.
    pub supervisor_message_bytes: usize,
    /// Bridges that may connect (one per bridged robot, and spares for restarts).
    pub bridges: usize,
    /// Poses a bridge may queue at the world between two ticks (older ones are overwritten: only
    /// the newest matters).
    pub body_buffer: usize,
}

impl ServiceLimits {
    /// Spare nodes and publishers beyond the population.
    const SPARE: usize = 8;

    /// How many shards the command service has ([`COMMAND_SHARD_ROBOTS`] robots each).
    pub fn command_shards(&self) -> usize {
        self.robots.div_ceil(COMMAND_SHARD_ROBOTS).max(1)
    }

    /// Publishers of one shard of `command`: its robots' agents and spares for restarts and
    /// hand-started agents.
    pub fn command_shard_publishers(&self) -> usize {
        self.robots.min(COMMAND_SHARD_ROBOTS) + Self::SPARE
    }

    pub fn for_robots(robots: usize) -> ServiceLimits {
        ServiceLimits {
            robots,
            nodes: robots + Self::SPARE,
            perception_subscribers: robots + 4,
            command_publishers: robots + Self::SPARE,
            pose_observers: 4,
            command_buffer: 8,
            events_buffer: 256,
            control_message_bytes: 4096,
            control_buffer: 16,
            event_message_bytes: 16 * 1024,
            supervisor_message_bytes: 1024,
            bridges: 0,
            body_buffer: 16,
        }
    }

    /// Room in a control message for a scenario of `toml_bytes` bytes (its TOML text), besides
    /// the address, the envelope's fields and a refusal's reason.
    pub fn with_scenario_bytes(mut self, toml_bytes: usize) -> ServiceLimits {
        self.control_message_bytes = self.control_message_bytes.max(toml_bytes + 1024);
        self
    }

    /// The limits of a run with `bridged` robots whose bodies come through bridges.
    pub fn with_bridges(mut self, bridged: usize) -> ServiceLimits {
        self.bridges = if bridged == 0 { 0 } else { bridged + 2 };
        self.nodes += self.bridges;
        self
    }
}

pub type PerceptionService = publish_subscribe::PortFactory<ipc::Service, [TickSlot], WireHeader>;
pub type CommandService = publish_subscribe::PortFactory<ipc::Service, AgentMessage, ()>;
pub type PoseService = publish_subscribe::PortFactory<ipc::Service, PoseMessage, ()>;
pub type BytesService = publish_subscribe::PortFactory<ipc::Service, [u8], ()>;
pub type EventService = event::PortFactory<ipc::Service>;
pub type BytesPublisher = Publisher<ipc::Service, [u8], ()>;
pub type BytesSubscriber = Subscriber<ipc::Service, [u8], ()>;
pub type PerceptionPublisher = Publisher<ipc::Service, [TickSlot], WireHeader>;
pub type PerceptionSubscriber = Subscriber<ipc::Service, [TickSlot], WireHeader>;
pub type CommandPublisher = Publisher<ipc::Service, AgentMessage, ()>;
pub type CommandSubscriber = Subscriber<ipc::Service, AgentMessage, ()>;
pub type PosePublisher = Publisher<ipc::Service, PoseMessage, ()>;
pub type CommandListener = Listener<ipc::Service>;
pub type BodyService = publish_subscribe::PortFactory<ipc::Service, BodyMessage, ()>;
pub type BodyCommandService = publish_subscribe::PortFactory<ipc::Service, BodyCommand, ()>;
pub type BodyPublisher = Publisher<ipc::Service, BodyMessage, ()>;
pub type BodySubscriber = Subscriber<ipc::Service, BodyMessage, ()>;
pub type BodyCommandPublisher = Publisher<ipc::Service, BodyCommand, ()>;
pub type BodyCommandSubscriber = Subscriber<ipc::Service, BodyCommand, ()>;
pub type CommandNotifier = Notifier<ipc::Service>;

/// Robots per shard of the command service. iceoryx2 0.10's `Subscriber::receive` looks through
/// the subscriber's connections from the first each time, so draining one command from each of
/// N publishers costs N^2/2 looks: 500,000 a tick at 1,000 robots, a quarter of the world's
/// time (BENCHMARKS.md). With shards of 32 it is N * 16.
pub const COMMAND_SHARD_ROBOTS: usize = 32;

/// The shard of the command service robot `robot` sends on.
pub fn command_shard(robot: u32) -> usize {
    robot as usize / COMMAND_SHARD_ROBOTS
}

/// The name of shard `shard` of the command service (under `cogswarm/<run id>/`).
pub fn command_shard_name(shard: usize) -> String {
    proto::names::command_shard(shard)
}

/// Every service of a run, as the world creates them.
pub struct WorldServices {
    pub limits: ServiceLimits,
    pub perception: PerceptionService,
    /// The command service's shards, shard `s` for robots `32 s .. 32 s + 31`.
    pub command: Vec<CommandService>,
    pub command_event: EventService,
    pub pose: PoseService,
    pub control: BytesService,
    pub events: BytesService,
    pub supervisor: BytesService,
}

/// Creates a run's `perception` service: the first, so that a second world started with the
/// same run id fails here, before it touches anything of the running one.
pub fn create_perception(
    node: &Node<ipc::Service>,
    run_id: &str,
    limits: &ServiceLimits,
) -> Result<PerceptionService, TransportError> {
    node.service_builder(&service_name(run_id, services::PERCEPTION)?)
        .publish_subscribe::<[TickSlot]>()
        .user_header::<WireHeader>()
        // The world is its only publisher: no other process can send a batch.
        .max_publishers(1)
        .max_subscribers(limits.perception_subscribers)
        .max_nodes(limits.nodes)
        .subscriber_max_buffer_size(2)
        .history_size(0)
        .create()
        .map_err(iox("create the perception service"))
}

/// Creates the run's other services (after [`create_perception`]).
pub fn create_rest(
    node: &Node<ipc::Service>,
    run_id: &str,
    limits: ServiceLimits,
    perception: PerceptionService,
) -> Result<WorldServices, TransportError> {
    let name = |s: &str| service_name(run_id, s);
    let nodes = limits.nodes;
    let command = (0..limits.command_shards())
        .map(|shard| {
            node.service_builder(&name(&command_shard_name(shard))?)
                .publish_subscribe::<AgentMessage>()
                .max_publishers(limits.command_shard_publishers())
                // The world is its only reader.
                .max_subscribers(1)
                .max_nodes(nodes)
                .subscriber_max_buffer_size(limits.command_buffer)
                .history_size(0)
                .create()
                .map_err(iox("create the command service"))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let command_event = node
        .service_builder(&name(services::COMMAND)?)
        .event()
        .max_listeners(1)
        .max_notifiers(limits.command_publishers)
        .max_nodes(nodes)
        .create()
        .map_err(iox("create the command event"))?;
    let pose = node
        .service_builder(&name(services::POSE)?)
        .publish_subscribe::<PoseMessage>()
        .max_publishers(limits.command_publishers)
        // Observers only (a recorder, a bridge, a viewer): peers read the relayed poses.
        .max_subscribers(limits.pose_observers)
        .max_nodes(nodes)
        .subscriber_max_buffer_size(4)
        .history_size(0)
        .create()
        .map_err(iox("create the pose service"))?;
    // One publisher of `control` and `events` (the world): a second one, any other process's,
    // is refused by iceoryx2 when it is created. `supervisor` keeps two: its answers carry the
    // run's secret, checked by the world (a forged one is dropped and counted).
    let bytes = |service: &'static str, subscribers: usize, buffer: usize, safe_overflow: bool| {
        let publishers = if service == services::SUPERVISOR {
            2
        } else {
            1
        };
        node.service_builder(&name(service)?)
            .publish_subscribe::<[u8]>()
            .max_publishers(publishers)
            .max_subscribers(subscribers)
            .max_nodes(nodes)
            .subscriber_max_buffer_size(buffer)
            .enable_safe_overflow(safe_overflow)
            .history_size(0)
            .create()
            .map_err(iox(match service {
                services::CONTROL => "create the control service",
                services::EVENTS => "create the events service",
                _ => "create the supervisor service",
            }))
    };
    let control = bytes(
        services::CONTROL,
        limits.robots + ServiceLimits::SPARE + limits.bridges,
        limits.control_buffer,
        true,
    )?;
    // No overflow: the world waits for a slow recorder rather than lose a record.
    // One reader each: the recorder of `events` (so no other subscriber can hold the world back:
    // the service waits for its readers), the world of `supervisor`.
    let events = bytes(services::EVENTS, 1, limits.events_buffer, false)?;
    let supervisor = bytes(services::SUPERVISOR, 1, 16, true)?;
    Ok(WorldServices {
        limits,
        perception,
        command,
        command_event,
        pose,
        control,
        events,
        supervisor,
    })
}

/// The services of a run's external bodies (created by the world when it has bridged robots).
pub struct BodyServices {
    pub body: BodyService,
    pub body_command: BodyCommandService,
}

/// Creates `body` and `body-command` for `limits.bridges` bridges.
pub fn create_bodies(
    node: &Node<ipc::Service>,
    run_id: &str,
    limits: &ServiceLimits,
) -> Result<BodyServices, TransportError> {
    let body = node
        .service_builder(&service_name(run_id, services::BODY)?)
        .publish_subscribe::<BodyMessage>()
        .max_publishers(limits.bridges)
        // The world is its only reader.
        .max_subscribers(1)
        .max_nodes(limits.nodes)
        .subscriber_max_buffer_size(limits.body_buffer)
        .enable_safe_overflow(true)
        .history_size(0)
        .create()
        .map_err(iox("create the body service"))?;
    let body_command = node
        .service_builder(&service_name(run_id, services::BODY_COMMAND)?)
        .publish_subscribe::<BodyCommand>()
        // The world is its only publisher.
        .max_publishers(1)
        .max_subscribers(limits.bridges)
        .max_nodes(limits.nodes)
        .subscriber_max_buffer_size(4)
        .enable_safe_overflow(true)
        .history_size(0)
        .create()
        .map_err(iox("create the body-command service"))?;
    Ok(BodyServices { body, body_command })
}

/// A publisher of variable-size messages that grow by powers of two from `initial_bytes`.
pub fn bytes_publisher(
    service: &BytesService,
    initial_bytes: usize,
    what: &str,
) -> Result<BytesPublisher, TransportError> {
    service
        .publisher_builder()
        .initial_max_slice_len(initial_bytes)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(iox(what))
}

/// A publisher of variable-size messages of at most `max_bytes`, in one segment allocated once
/// (`control`). A growing publisher (`bytes_publisher`) may reallocate its segment up to 255
/// times, and every connection to one of its subscribers is sized for all of those segments:
/// for `control`, which every agent subscribes to, that made each connection about 4.6 MiB at
/// 1,000 robots (a chunk list of the publisher's 18,000 samples per possible segment), 4.6 GiB
/// of shared memory zeroed during admission. With one segment a connection is about 18 KiB.
pub fn fixed_bytes_publisher(
    service: &BytesService,
    max_bytes: usize,
    what: &str,
) -> Result<BytesPublisher, TransportError> {
    service
        .publisher_builder()
        .initial_max_slice_len(max_bytes)
        .allocation_strategy(AllocationStrategy::Static)
        .create()
        .map_err(iox(what))
}

/// Sends one variable-size message.
pub fn send_bytes(publisher: &BytesPublisher, bytes: &[u8]) -> Result<(), TransportError> {
    let sample = publisher
        .loan_slice_uninit(bytes.len())
        .map_err(iox("loan a message"))?;
    sample
        .write_from_slice(bytes)
        .send()
        .map_err(iox("send a message"))?;
    Ok(())
}

/// The next control message of the run tagged `tag` on `control_in` addressed to `robot`'s
/// agent (or bridge) whose node is `node`, if any. Messages for others are skipped by their
/// address alone, never decoded; those of another protocol or run, and undecodable ones, are
/// dropped and counted in `drops`.
pub fn receive_control(
    control_in: &BytesSubscriber,
    tag: u64,
    robot: u32,
    node: [u64; 2],
    drops: &mut DropCounts,
) -> Result<Option<Control>, TransportError> {
    while let Some(sample) = control_in
        .receive()
        .map_err(iox("receive control messages"))?
    {
        let bytes = sample.payload();
        let Some(address) = ControlAddress::read(bytes) else {
            drops.malformed += 1;
            continue;
        };
        if address.protocol != PROTOCOL_VERSION {
            drops.wrong_protocol += 1;
            continue;
        }
        if address.run_tag != tag {
            drops.wrong_run += 1;
            continue;
        }
        if address.robot != robot || address.node != node {
            // Another agent's answer.
            continue;
        }
        match decode_control(bytes) {
            Ok(envelope) => return Ok(Some(envelope.control)),
            Err(e) => {
                tracing::warn!(%e, "undecodable control message dropped");
                drops.malformed += 1;
            }
        }
    }
    Ok(None)
}

/// Opens a service the world creates, retrying until it exists, `deadline` passes, or
/// `give_up` says the world is gone (then the error is `give_up`'s).
pub fn open_retrying<T, E: std::fmt::Debug>(
    what: &str,
    deadline: Instant,
    mut give_up: impl FnMut() -> Option<TransportError>,
    mut open: impl FnMut() -> Result<T, E>,
) -> Result<T, TransportError> {
    loop {
        match open() {
            Ok(v) => return Ok(v),
            Err(e) => {
                if let Some(reason) = give_up() {
                    return Err(reason);
                }
                if Instant::now() >= deadline {
                    return Err(TransportError::iceoryx(what, e));
                }
                tracing::debug!(what, ?e, "not there yet");
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
}

/// Opens one of the run's byte services (control, events, supervisor), retrying.
pub fn open_bytes(
    node: &Node<ipc::Service>,
    run_id: &str,
    service: &'static str,
    deadline: Instant,
    give_up: impl FnMut() -> Option<TransportError>,
) -> Result<BytesService, TransportError> {
    let name = service_name(run_id, service)?;
    open_retrying(
        &format!("open the {service} service"),
        deadline,
        give_up,
        || {
            node.service_builder(&name)
                .publish_subscribe::<[u8]>()
                .open()
        },
    )
}

/// The ports an agent's process holds: what it opens of the run's services. Used by
/// [`crate::AgentLink`], and by test processes that speak the wire without joining.
pub struct AgentPorts {
    pub perception: PerceptionService,
    pub command: CommandService,
    pub pose: PoseService,
    pub perception_in: PerceptionSubscriber,
    pub command_out: CommandPublisher,
    pub command_notifier: CommandNotifier,
    pub pose_out: PosePublisher,
    pub control_in: BytesSubscriber,
}

impl AgentPorts {
    /// Opens the agent's side of every service of the run for robot `robot` (its shard of
    /// `command`), retrying until `deadline` (the world may still be creating them).
    pub fn open(
        node: &Node<ipc::Service>,
        run_id: &str,
        robot: u32,
        deadline: Instant,
    ) -> Result<AgentPorts, TransportError> {
        let name = |s: &str| service_name(run_id, s);
        let never = || None;
        let perception_name = name(services::PERCEPTION)?;
        let perception = open_retrying("open the perception service", deadline, never, || {
            node.service_builder(&perception_name)
                .publish_subscribe::<[TickSlot]>()
                .user_header::<WireHeader>()
                .open()
        })?;
        // The world makes every shard before the join event: once the event opens, a shard
        // that does not open is past the run's robots. Such a robot's agent joins on shard 0,
        // where the world refuses it, naming the run's robots, as it refuses any robot it lacks.
        let command_name = name(services::COMMAND)?;
        let command_event = open_retrying("open the command event", deadline, never, || {
            node.service_builder(&command_name).event().open()
        })?;
        let open_shard = |shard: usize| -> Result<CommandService, TransportError> {
            let shard_name = name(&command_shard_name(shard))?;
            open_retrying("open the command service", deadline, never, || {
                node.service_builder(&shard_name)
                    .publish_subscribe::<AgentMessage>()
                    .open()
            })
        };
        let own = name(&command_shard_name(command_shard(robot)))?;
        let command = match node
            .service_builder(&own)
            .publish_subscribe::<AgentMessage>()
            .open()
        {
            Ok(service) => service,
            Err(_) => open_shard(0)?,
        };
        let pose_name = name(services::POSE)?;
        let pose = open_retrying("open the pose service", deadline, never, || {
            node.service_builder(&pose_name)
                .publish_subscribe::<PoseMessage>()
                .open()
        })?;
        let control = open_bytes(node, run_id, services::CONTROL, deadline, never)?;
        Ok(AgentPorts {
            perception_in: perception
                .subscriber_builder()
                .create()
                .map_err(iox("perception subscriber"))?,
            command_out: command
                .publisher_builder()
                .create()
                .map_err(iox("command publisher"))?,
            command_notifier: command_event
                .notifier_builder()
                .create()
                .map_err(iox("command notifier"))?,
            pose_out: pose
                .publisher_builder()
                .create()
                .map_err(iox("pose publisher"))?,
            control_in: control
                .subscriber_builder()
                .create()
                .map_err(iox("control subscriber"))?,
            perception,
            command,
            pose,
        })
    }
}
