//! The wire: envelopes of the fixed-size messages, the variable-size control and event messages,
//! and the one bincode codec every variable-size message goes through.
//!
//! Every message carries the protocol version and the run's tag; a receiver drops (and counts)
//! any message of another version, another run, an unexpected tick, or a robot id that is not its
//! publisher's.

use crate::events::TickEvents;
use crate::faults::{CheckpointRecord, FaultAction, FaultRecord};
use crate::messages::{Command, PeerPose, Perception};
#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// Version of the wire protocol; bumped on any change of a message's layout or meaning.
///
/// 3: `Command.avoiding` (a byte of the former padding) and `TickEvents.collisions`; the body
/// messages of bridges (`BodyMessage`, `BodyCommand`), `Control::BodyAccepted`, and the clock and
/// bodies of `WorldEvent::Finished`.
///
/// 4: every control message starts with a fixed [`ControlAddress`] (who it is for), so that an
/// agent skips the others' answers without decoding them ([`encode_control`], [`decode_control`]).
///
/// 5: every message of the remote (Zenoh) link is sealed by a MAC keyed with the run's secret, and
/// a remote join no longer carries the secret; `DropCounts.unsealed`.
pub const PROTOCOL_VERSION: u32 = 5;

/// The header of every fixed-size message (and the user header of the perception batch).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("cogswarm.WireHeader.v1")
)]
#[repr(C)]
pub struct WireHeader {
    pub protocol: u32,
    /// One of the `KIND_*` constants.
    pub kind: u32,
    /// Tag of the run (derived from the run id): messages of another run are dropped.
    pub run_tag: u64,
    pub tick: u64,
    pub robot_id: u32,
    /// `FLAG_*` bits.
    pub flags: u32,
}

/// The perception batch of one tick (world -> agents).
pub const KIND_PERCEPTION: u32 = 1;
/// An agent asks to drive a body (agent -> world).
pub const KIND_JOIN: u32 = 2;
/// An agent's command and pose for a tick (agent -> world).
pub const KIND_COMMAND: u32 = 3;
/// A robot's pose (agent -> peers).
pub const KIND_POSE: u32 = 4;

/// A bridge asks to carry robot K's body (bridge -> world).
pub const KIND_BODY_JOIN: u32 = 5;
/// A bridge reports robot K's measured pose (bridge -> world).
pub const KIND_BODY_POSE: u32 = 6;
/// The world's command for an external body (world -> bridge).
pub const KIND_BODY_COMMAND: u32 = 7;
/// A bridge reports robot K's measured proximity rays (bridge -> world).
pub const KIND_BODY_SCAN: u32 = 8;

/// On a perception batch or a body command: the run is over, agents and bridges exit.
pub const FLAG_STOP: u32 = 1;

impl WireHeader {
    pub fn new(kind: u32, run_tag: u64, tick: u64, robot_id: u32) -> WireHeader {
        WireHeader {
            protocol: PROTOCOL_VERSION,
            kind,
            run_tag,
            tick,
            robot_id,
            flags: 0,
        }
    }
}

/// One robot's slot of the perception batch of tick t: its perception, and the pose that robot
/// published for tick t-1, relayed verbatim by the world (default when it published none), so that
/// every agent reads its peers' published poses from the one batch instead of N subscriptions.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("cogswarm.TickSlot.v2")
)]
#[repr(C)]
pub struct TickSlot {
    pub perception: Perception,
    pub published_pose: PeerPose,
    /// 1 when the world expects this robot's command for the tick; 0 while its agent is stopped
    /// (a hang) or down: an agent that finds 0 in its slot skips the tick without stepping.
    pub expected: u32,
    pub _pad: u32,
}

impl crate::PeerBoard for [TickSlot] {
    fn published(&self, robot: u32) -> Option<PeerPose> {
        self.get(robot as usize).map(|slot| slot.published_pose)
    }
}

/// An agent's message to the world: a join request or a command (with the pose it published).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("cogswarm.AgentMessage.v1")
)]
#[repr(C)]
pub struct AgentMessage {
    pub header: WireHeader,
    pub command: Command,
    pub pose: PeerPose,
    /// On a join: the run's secret (0 when the run has none).
    pub secret: u64,
    /// On a join: the id of the agent's iceoryx2 node and of its pose publisher, as (high, low).
    pub node_id: [u64; 2],
    pub pose_publisher: [u64; 2],
}

impl AgentMessage {
    /// The command and published pose of `robot` for `tick`, in the run tagged `tag`: what every
    /// agent link sends each tick (a remote agent also names its node in `node_id`).
    pub fn command(tag: u64, tick: u64, robot: u32, command: Command, pose: PeerPose) -> Self {
        AgentMessage {
            header: WireHeader::new(KIND_COMMAND, tag, tick, robot),
            command,
            pose,
            ..AgentMessage::default()
        }
    }
}

/// A robot's pose as published to its peers.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("cogswarm.PoseMessage.v1")
)]
#[repr(C)]
pub struct PoseMessage {
    pub header: WireHeader,
    pub pose: PeerPose,
}

/// A measured pose of an external body, in the world's frame (m, rad).
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("cogswarm.BodyPose.v1")
)]
#[repr(C)]
pub struct BodyPose {
    /// When it was measured, on the robot's (or tracker's) clock (ns): orders the poses and
    /// gives the speed between two of them.
    pub stamp_ns: u64,
    pub x: f64,
    pub y: f64,
    pub heading: f64,
}

/// A bridge's message to the world: a join (with the secret), a measured pose, or measured
/// proximity rays (a laser scan, in the world's ray layout).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("cogswarm.BodyMessage.v1")
)]
#[repr(C)]
pub struct BodyMessage {
    /// `KIND_BODY_JOIN` or `KIND_BODY_POSE`; `robot_id` is the body's robot.
    pub header: WireHeader,
    /// On a join: the secret for hand-started processes (0 when the run has none).
    pub secret: u64,
    /// On a join: the bridge's iceoryx2 node, as (high, low).
    pub node_id: [u64; 2],
    /// On a pose (and on a scan: when it was measured, in `stamp_ns`).
    pub pose: BodyPose,
    /// On a scan: the distance along each proximity ray from the body's surface to the nearest
    /// obstacle (m), ray `i` at `heading + 2*pi*i/ray_count`, as the world's own rays.
    pub ray_count: u32,
    pub _pad: u32,
    pub rays: [f64; crate::messages::MAX_RAYS],
}

/// What the world asks of an external body for one tick (world -> its bridge).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("cogswarm.BodyCommand.v1")
)]
#[repr(C)]
pub struct BodyCommand {
    /// `KIND_BODY_COMMAND` (`FLAG_STOP` at the end of the run); the tick and the robot.
    pub header: WireHeader,
    /// The agent's command for the tick (heading and fraction of top speed, world units).
    pub command: Command,
    /// The pose the world used for the tick (the newest accepted one).
    pub pose: BodyPose,
    /// 1: the body must stand still (its pose is stale, its agent gave no command, or it is
    /// dead); the bridge then sends a zero velocity.
    pub hold: u32,
    /// 1 while the body lives.
    pub alive: u32,
}

/// Splits a u128 id into the (high, low) pair carried on the wire.
pub fn split_id(id: u128) -> [u64; 2] {
    [(id >> 64) as u64, id as u64]
}

/// Joins a (high, low) pair back into a u128 id.
pub fn join_id(parts: [u64; 2]) -> u128 {
    (u128::from(parts[0]) << 64) | u128::from(parts[1])
}

/// The world's control messages to agents.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Control {
    /// Robot `robot` may drive its body, from the agent whose node is `node`, from tick `tick`
    /// on; here is the scenario its brain is built from, as TOML.
    JoinAccepted {
        robot: u32,
        node: [u64; 2],
        tick: u64,
        scenario_toml: String,
    },
    /// The join of the agent (or bridge) whose node is `node` was refused.
    JoinRefused {
        robot: u32,
        node: [u64; 2],
        reason: String,
    },
    /// The bridge whose node is `node` carries robot `robot`'s body from tick `tick` on; here
    /// is the scenario (its units, arena and clock).
    BodyAccepted {
        robot: u32,
        node: [u64; 2],
        tick: u64,
        scenario_toml: String,
    },
}

impl Control {
    /// Who the message is for: the robot and the node of the agent (or bridge) that asked.
    pub fn addressee(&self) -> (u32, [u64; 2]) {
        match self {
            Control::JoinAccepted { robot, node, .. }
            | Control::JoinRefused { robot, node, .. }
            | Control::BodyAccepted { robot, node, .. } => (*robot, *node),
        }
    }
}

/// A control message with the header that ties it to a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControlEnvelope {
    pub protocol: u32,
    pub run_tag: u64,
    pub control: Control,
}

/// The bytes of the [`ControlAddress`] every control message starts with.
pub const CONTROL_ADDRESS_BYTES: usize = 32;

/// The fixed-size head of every control message on the wire, before its bincode envelope: the
/// protocol, the run and who the message is for, read without decoding the rest. Every agent
/// waiting to join reads every answer the world publishes on `control` (iceoryx2 has no
/// addressed sending); with the address it skips the others' in a few comparisons instead of
/// decoding each (an acceptance carries the scenario's TOML text). Little-endian: protocol
/// (u32), robot (u32), run tag (u64), node (2 x u64).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ControlAddress {
    pub protocol: u32,
    pub robot: u32,
    pub run_tag: u64,
    pub node: [u64; 2],
}

impl ControlAddress {
    /// The address of `envelope`.
    pub fn of(envelope: &ControlEnvelope) -> ControlAddress {
        let (robot, node) = envelope.control.addressee();
        ControlAddress {
            protocol: envelope.protocol,
            robot,
            run_tag: envelope.run_tag,
            node,
        }
    }

    pub fn to_bytes(self) -> [u8; CONTROL_ADDRESS_BYTES] {
        let mut out = [0u8; CONTROL_ADDRESS_BYTES];
        out[0..4].copy_from_slice(&self.protocol.to_le_bytes());
        out[4..8].copy_from_slice(&self.robot.to_le_bytes());
        out[8..16].copy_from_slice(&self.run_tag.to_le_bytes());
        out[16..24].copy_from_slice(&self.node[0].to_le_bytes());
        out[24..32].copy_from_slice(&self.node[1].to_le_bytes());
        out
    }

    /// The address at the start of a control message (`None` when it is too short to hold one).
    pub fn read(bytes: &[u8]) -> Option<ControlAddress> {
        let head = bytes.get(..CONTROL_ADDRESS_BYTES)?;
        let u32_at = |i: usize| u32::from_le_bytes(head[i..i + 4].try_into().expect("4 bytes"));
        let u64_at = |i: usize| u64::from_le_bytes(head[i..i + 8].try_into().expect("8 bytes"));
        Some(ControlAddress {
            protocol: u32_at(0),
            robot: u32_at(4),
            run_tag: u64_at(8),
            node: [u64_at(16), u64_at(24)],
        })
    }
}

/// Encodes a control message: its address, then the envelope.
pub fn encode_control(envelope: &ControlEnvelope) -> Vec<u8> {
    let mut bytes = ControlAddress::of(envelope).to_bytes().to_vec();
    bytes.extend_from_slice(&codec::encode(envelope));
    bytes
}

/// Decodes a control message, refusing one whose envelope does not say what its address says.
pub fn decode_control(bytes: &[u8]) -> Result<ControlEnvelope, codec::DecodeError> {
    let address = ControlAddress::read(bytes)
        .ok_or_else(|| codec::DecodeError("too short for a control address".into()))?;
    let envelope: ControlEnvelope = codec::decode(&bytes[CONTROL_ADDRESS_BYTES..])?;
    if ControlAddress::of(&envelope) != address {
        return Err(codec::DecodeError(
            "the control message's address does not match its envelope".into(),
        ));
    }
    Ok(envelope)
}

/// Everything the recorder needs of one tick, exactly what the in-process engine hands it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TickRecord {
    pub tick: u64,
    pub commands: Vec<Option<Command>>,
    pub poses: Vec<PeerPose>,
    pub events: TickEvents,
}

/// Messages that the transport dropped, by reason.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct DropCounts {
    pub wrong_protocol: u64,
    pub wrong_run: u64,
    pub wrong_tick: u64,
    pub wrong_robot: u64,
    pub malformed: u64,
    /// Fault requests the supervisor refused: the fault plan (or the world's rules for lost
    /// agents) could not have produced them.
    pub off_plan_requests: u64,
    /// Remote-link messages whose seal (a MAC keyed by the run's secret) did not verify: sent by
    /// a party without the secret, or altered on the way.
    pub unsealed: u64,
}

impl DropCounts {
    pub fn total(&self) -> u64 {
        self.wrong_protocol
            + self.wrong_run
            + self.wrong_tick
            + self.wrong_robot
            + self.malformed
            + self.off_plan_requests
            + self.unsealed
    }

    /// Checks a header against what is expected; counts and returns false when it must be dropped.
    pub fn admit(&mut self, header: &WireHeader, run_tag: u64, kind: u32) -> bool {
        if header.protocol != PROTOCOL_VERSION {
            self.wrong_protocol += 1;
            false
        } else if header.run_tag != run_tag {
            self.wrong_run += 1;
            false
        } else if header.kind != kind {
            self.malformed += 1;
            false
        } else {
            true
        }
    }

    pub fn add(&mut self, other: &DropCounts) {
        self.wrong_protocol += other.wrong_protocol;
        self.wrong_run += other.wrong_run;
        self.wrong_tick += other.wrong_tick;
        self.wrong_robot += other.wrong_robot;
        self.malformed += other.malformed;
        self.off_plan_requests += other.off_plan_requests;
        self.unsealed += other.unsealed;
    }
}

/// The world process's CPU time (every thread of it, user and system, as `getrusage` counts
/// it) from tick 0 to the end of the run: what the world's side of the ticks cost
/// (`transport.json`: `world_cpu`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WorldCpu {
    pub user_seconds: f64,
    pub system_seconds: f64,
}

/// How the world's clock kept time over a run (`transport.json`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ClockReport {
    /// "lockstep" or "realtime".
    pub mode: String,
    pub tick_ms: u64,
    /// Real-time ticks that started later than their slot (the previous tick overran).
    pub overruns: u64,
    /// The latest a tick started after its slot (ms).
    pub max_overrun_ms: f64,
    /// Commands that missed their tick's window: the robot kept its previous command.
    pub late_commands: u64,
    /// Late commands by robot id (robots never late left out).
    pub late_by_robot: std::collections::BTreeMap<u32, u64>,
}

/// Poses an external body's bridge sent that the world refused, by reason.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PoseRefusals {
    pub non_finite: u64,
    pub outside_arena: u64,
    pub implausible_speed: u64,
    /// Older than (or as old as) the last accepted pose.
    pub out_of_order: u64,
}

impl PoseRefusals {
    pub fn total(&self) -> u64 {
        self.non_finite + self.outside_arena + self.implausible_speed + self.out_of_order
    }
}

/// One external body over a run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BodyReport {
    pub robot: u32,
    pub poses_accepted: u64,
    pub poses_refused: PoseRefusals,
    /// Ticks the body was held for want of a fresh pose.
    pub held_ticks: u64,
    /// Times it went from moving to held.
    pub holds: u64,
    /// Measured proximity scans taken in place of the simulated rays, and refused.
    pub scans_accepted: u64,
    pub scans_refused: u64,
}

/// The world's messages to the orchestrator (or whoever records the run).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum WorldEvent {
    /// Every agent joined; tick 0 follows.
    Started { robots: u32 },
    /// A robot's agent was refused.
    Refused { robot: u32, reason: String },
    /// One tick was applied.
    Tick(TickRecord),
    /// The run ended: at its last tick (`complete`) or stopped early.
    Finished {
        ticks: u64,
        complete: bool,
        dropped: DropCounts,
        /// How the clock kept time (real-time runs: overruns and late commands).
        clock: ClockReport,
        /// What each external body's bridge sent and what became of it.
        bodies: Vec<BodyReport>,
        /// The world process's own CPU time from tick 0 to the end.
        cpu: WorldCpu,
    },
    /// The world could not go on.
    Failed { reason: String },
    /// A fault happened or was decided (written to `faults.json`).
    Fault(FaultRecord),
    /// The world asks its supervisor (the orchestrator) to act on an agent or on itself, at the
    /// start of tick `tick`, and waits for the answer with the same `id`.
    FaultRequest {
        id: u64,
        tick: u64,
        action: FaultAction,
    },
    /// A viewer holds the clock before tick `tick` (`cogswarm run --view`, paused); sent about
    /// once a second while it lasts, so that the supervisor knows the world lives.
    Held { tick: u64 },
}

/// The supervisor's answer to a [`WorldEvent::FaultRequest`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FaultReply {
    pub id: u64,
    /// `None` when done; otherwise why it could not be done.
    pub error: Option<String>,
    /// For a restart: the checkpoint the new agent starts from (`None`: an empty map).
    pub checkpoint: Option<CheckpointRecord>,
    /// For a restart: why a checkpoint present was refused.
    pub checkpoint_error: Option<String>,
}

/// A supervisor message with what ties it to a run and proves its origin (the run's secret).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SupervisorEnvelope {
    pub protocol: u32,
    pub run_tag: u64,
    pub secret: u64,
    pub reply: FaultReply,
}

/// A [`WorldEvent`] with the header that ties it to a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EventEnvelope {
    pub protocol: u32,
    pub run_tag: u64,
    pub event: WorldEvent,
}

/// The bincode codec of every variable-size message.
pub mod codec {
    use serde::{de::DeserializeOwned, Serialize};

    /// A message that could not be decoded.
    #[derive(Debug, thiserror::Error)]
    #[error("undecodable message: {0}")]
    pub struct DecodeError(pub String);

    fn config() -> impl bincode::config::Config {
        bincode::config::standard().with_limit::<{ 64 * 1024 * 1024 }>()
    }

    /// Encodes a message.
    pub fn encode<T: Serialize>(value: &T) -> Vec<u8> {
        bincode::serde::encode_to_vec(value, config()).expect("in-memory encoding cannot fail")
    }

    /// Decodes a message, refusing trailing bytes.
    pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, DecodeError> {
        let (value, used) = bincode::serde::decode_from_slice(bytes, config())
            .map_err(|e| DecodeError(e.to_string()))?;
        if used != bytes.len() {
            return Err(DecodeError(format!(
                "{} trailing bytes after the message",
                bytes.len() - used
            )));
        }
        Ok(value)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn events_round_trip() {
        let event = EventEnvelope {
            protocol: PROTOCOL_VERSION,
            run_tag: 42,
            event: WorldEvent::Tick(TickRecord {
                tick: 7,
                commands: vec![None, Some(Command::default())],
                poses: vec![PeerPose::default(); 2],
                events: TickEvents::default(),
            }),
        };
        let bytes = codec::encode(&event);
        assert_eq!(codec::decode::<EventEnvelope>(&bytes).unwrap(), event);
        assert!(codec::decode::<EventEnvelope>(&bytes[..bytes.len() - 1]).is_err());
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(codec::decode::<EventEnvelope>(&longer).is_err());
    }

    #[test]
    fn a_control_message_is_addressed_and_its_address_must_match() {
        let envelope = ControlEnvelope {
            protocol: PROTOCOL_VERSION,
            run_tag: 42,
            control: Control::JoinAccepted {
                robot: 7,
                node: [1, u64::MAX],
                tick: 3,
                scenario_toml: "name = \"x\"".into(),
            },
        };
        let bytes = encode_control(&envelope);
        assert_eq!(
            ControlAddress::read(&bytes),
            Some(ControlAddress {
                protocol: PROTOCOL_VERSION,
                robot: 7,
                run_tag: 42,
                node: [1, u64::MAX],
            })
        );
        assert_eq!(decode_control(&bytes).unwrap(), envelope);
        // An address that names another robot than the envelope is refused.
        let mut forged = bytes.clone();
        forged[4] = 8;
        assert!(decode_control(&forged).is_err());
        assert!(ControlAddress::read(&bytes[..CONTROL_ADDRESS_BYTES - 1]).is_none());
        assert!(decode_control(&bytes[..CONTROL_ADDRESS_BYTES]).is_err());
    }

    #[test]
    fn ids_split_and_join() {
        let id = 0x0123_4567_89ab_cdef_fedc_ba98_7654_3210u128;
        assert_eq!(join_id(split_id(id)), id);
    }

    #[test]
    fn headers_of_another_version_or_run_are_dropped_and_counted() {
        let mut drops = DropCounts::default();
        let good = WireHeader::new(KIND_COMMAND, 9, 0, 1);
        assert!(drops.admit(&good, 9, KIND_COMMAND));
        assert!(!drops.admit(
            &WireHeader {
                protocol: PROTOCOL_VERSION + 1,
                ..good
            },
            9,
            KIND_COMMAND
        ));
        assert!(!drops.admit(&good, 8, KIND_COMMAND));
        assert!(!drops.admit(&good, 9, KIND_POSE));
        assert_eq!(
            (drops.wrong_protocol, drops.wrong_run, drops.malformed),
            (1, 1, 1)
        );
        assert_eq!(drops.total(), 3);
    }

    proptest! {
        /// No byte string makes a decoder panic.
        #[test]
        fn decoding_garbage_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
            let _ = codec::decode::<EventEnvelope>(&bytes);
            let _ = codec::decode::<ControlEnvelope>(&bytes);
            let _ = decode_control(&bytes);
            let _ = codec::decode::<SupervisorEnvelope>(&bytes);
        }

        /// A valid message cut short or with a byte changed is refused or decodes to some value,
        /// never a panic.
        #[test]
        fn mangled_messages_never_panic(cut in 0usize..400, at in 0usize..400, byte in any::<u8>()) {
            let messages = [
                codec::encode(&EventEnvelope {
                    protocol: PROTOCOL_VERSION,
                    run_tag: 1,
                    event: WorldEvent::Fault(crate::faults::FaultRecord {
                        kind: crate::faults::FaultKind::Restart,
                        robot: Some(3),
                        tick: 9,
                        detected_at: None,
                        outcome: crate::faults::FaultOutcome::Restarted,
                        restart_at: None,
                        restart: Some(1),
                        checkpoint: Some(CheckpointRecord { tick: 5, place_cells: 4, transition_cells: 2 }),
                        checkpoint_error: Some("bad".into()),
                        place_cells_after: None,
                        wall: None,
                    }),
                }),
                codec::encode(&EventEnvelope {
                    protocol: PROTOCOL_VERSION,
                    run_tag: 1,
                    event: WorldEvent::FaultRequest { id: 4, tick: 8, action: FaultAction::KillWorld },
                }),
                codec::encode(&SupervisorEnvelope {
                    protocol: PROTOCOL_VERSION,
                    run_tag: 1,
                    secret: 7,
                    reply: FaultReply { id: 4, error: Some("no".into()), checkpoint: None, checkpoint_error: None },
                }),
                codec::encode(&ControlEnvelope {
                    protocol: PROTOCOL_VERSION,
                    run_tag: 1,
                    control: Control::JoinAccepted { robot: 1, node: [2, 3], tick: 0, scenario_toml: "name = 1".into() },
                }),
                encode_control(&ControlEnvelope {
                    protocol: PROTOCOL_VERSION,
                    run_tag: 1,
                    control: Control::JoinRefused { robot: 1, node: [2, 3], reason: "no".into() },
                }),
            ];
            for bytes in messages {
                let mut bytes = bytes[..cut.min(bytes.len())].to_vec();
                if at < bytes.len() {
                    bytes[at] = byte;
                }
                let _ = codec::decode::<EventEnvelope>(&bytes);
                let _ = codec::decode::<SupervisorEnvelope>(&bytes);
                let _ = codec::decode::<ControlEnvelope>(&bytes);
                let _ = decode_control(&bytes);
            }
        }
    }
}
