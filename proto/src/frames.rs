//! The frames the world and an agent exchange when they share no memory: the socket peer
//! (`link::socket`) and an agent host's relay (`link::hosts`) send the same bytes. Part of the
//! contract, beside the messages it frames.
//!
//! The messages are the contract's own fixed-size `#[repr(C)]` types sent as their bytes, as
//! iceoryx2 copies them into shared memory. A frame is `[u32 length][u8 kind][body]`:
//! - the join's answer (accepted: the first tick and the scenario; refused: the reason);
//! - a tick: the robot's [`Perception`] and the published poses of the peers it needs (those in
//!   sight and its imitation target, as they published them for the previous tick: the brain
//!   reads no others), see [`write_tick`] and [`read_tick`];
//! - the end.
//!
//! Agent to world, the message is one [`AgentMessage`] (the join with the secret, then a command
//! and pose per tick).

use crate::messages::{GoalSighting, LandmarkSighting, RobotSighting};
use crate::wire::{AgentMessage, WireHeader};
use crate::{
    Command, PeerBoard, PeerPose, Perception, MAX_GOAL_TYPES, MAX_LANDMARKS, MAX_RAYS,
    MAX_SENSED_GOALS, MAX_VISIBLE_ROBOTS,
};

/// A frame that is not what the contract says, and why.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct FrameError(pub String);

/// A message sent as its bytes: `#[repr(C)]`, plain numbers and arrays of them (every bit pattern
/// is a value), and no implicit padding (checked below: each size is the sum of its fields').
///
/// # Safety
/// Implement only for such types.
pub unsafe trait Plain: Copy {}
// SAFETY: the layouts below are checked field by field at compile time.
unsafe impl Plain for Perception {}
unsafe impl Plain for PeerPose {}
unsafe impl Plain for AgentMessage {}

pub const fn sized<T>() -> usize {
    std::mem::size_of::<T>()
}
// Each size is the sum of the declared fields (explicit `_pad` fields included): no hidden
// padding, whose bytes would be undefined. A field added to a message must be added here too.
const _: () = assert!(sized::<LandmarkSighting>() == 4 + 4 + 8);
const _: () = assert!(sized::<RobotSighting>() == 4 + 4 + 8 + 8);
const _: () = assert!(sized::<GoalSighting>() == 4 + 4 + 8 + 8);
const _: () = assert!(
    sized::<Perception>()
        == 8 + 4
            + 4
            + 8
            + 3 * 8
            + 4
            + 4
            + MAX_LANDMARKS * sized::<LandmarkSighting>()
            + MAX_RAYS * 8
            + 4
            + 4
            + MAX_VISIBLE_ROBOTS * sized::<RobotSighting>()
            + MAX_SENSED_GOALS * sized::<GoalSighting>()
            + 4
            + 4
            + MAX_GOAL_TYPES * 8
);
const _: () = assert!(sized::<PeerPose>() == 8 + 4 + 1 + 1 + 2 + 4 * 8 + 4 * 4);
const _: () = assert!(sized::<Command>() == 8 + 4 + 1 + 3 + 8 + 8);
const _: () = assert!(sized::<WireHeader>() == 4 + 4 + 8 + 8 + 4 + 4);
const _: () = assert!(
    sized::<AgentMessage>()
        == sized::<WireHeader>() + sized::<Command>() + sized::<PeerPose>() + 8 + 16 + 16
);

pub fn put<T: Plain>(out: &mut Vec<u8>, value: &T) {
    // SAFETY: `T: Plain` has no padding: all its bytes are initialised.
    let bytes =
        unsafe { std::slice::from_raw_parts((value as *const T).cast::<u8>(), sized::<T>()) };
    out.extend_from_slice(bytes);
}

/// The value in the first bytes of `bytes` (None when there are too few).
pub fn take<T: Plain>(bytes: &[u8]) -> Option<T> {
    if bytes.len() < sized::<T>() {
        return None;
    }
    // SAFETY: enough bytes, any bit pattern is a `T: Plain`, and the read is unaligned.
    Some(unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<T>()) })
}

pub const FRAME_JOINED: u8 = 1;
pub const FRAME_REFUSED: u8 = 2;
pub const FRAME_TICK: u8 = 3;
pub const FRAME_END: u8 = 4;
/// The largest frame an agent accepts (a scenario's TOML is the largest).
pub const MAX_FRAME: usize = 1 << 24;

/// Starts a frame of `kind` in `out` (its length is set by [`seal`]).
pub fn begin(out: &mut Vec<u8>, kind: u8) {
    out.clear();
    out.extend_from_slice(&[0, 0, 0, 0, kind]);
}

pub fn seal(out: &mut [u8]) {
    let len = (out.len() - 4) as u32;
    out[..4].copy_from_slice(&len.to_le_bytes());
}

/// The poses an agent was sent with its perception: those of the robots in sight and of its
/// imitation target, as they published them for the previous tick.
#[derive(Clone, Debug, Default)]
pub struct SentPoses(pub Vec<PeerPose>);

impl PeerBoard for SentPoses {
    fn published(&self, robot: u32) -> Option<PeerPose> {
        self.0.iter().find(|p| p.robot_id == robot).copied()
    }
}

/// Writes the tick frame of the robot whose perception is `perception`: the perception, then the
/// poses in `published` of the robots it sees and of its imitation target (`published` is
/// indexed by robot id).
pub fn write_tick(out: &mut Vec<u8>, perception: &Perception, published: &[PeerPose]) {
    begin(out, FRAME_TICK);
    put(out, perception);
    let me = perception.robot_id as usize;
    let target = published.get(me).map_or(-1, |p| p.imitation_target);
    let sighted = perception.robots().iter().map(|r| r.id);
    let needed = sighted.chain(
        u32::try_from(target)
            .ok()
            .filter(|&t| !perception.robots().iter().any(|r| r.id == t)),
    );
    for robot in needed {
        if let Some(pose) = published.get(robot as usize) {
            put(out, pose);
        }
    }
    seal(out);
}

/// Reads the body of a tick frame (after its kind byte) into `perception` and `peers`, checking
/// that it is the perception of `robot`.
pub fn read_tick(
    body: &[u8],
    robot: u32,
    perception: &mut Perception,
    peers: &mut SentPoses,
) -> Result<(), FrameError> {
    let read: Perception = take(body).ok_or_else(|| FrameError("a short perception".into()))?;
    let poses = &body[sized::<Perception>()..];
    if !poses.len().is_multiple_of(sized::<PeerPose>()) {
        return Err(FrameError(format!(
            "a tick frame's poses are {} bytes, not a whole number of poses",
            poses.len()
        )));
    }
    if read.robot_id != robot {
        return Err(FrameError(format!(
            "robot {robot} got the perception of robot {}",
            read.robot_id
        )));
    }
    peers.0.clear();
    peers.0.extend(
        poses
            .chunks_exact(sized::<PeerPose>())
            .filter_map(take::<PeerPose>),
    );
    *perception = read;
    Ok(())
}

/// What the world's next frame says to an agent that shares no memory with it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameNext {
    /// A tick to step: the agent's perception and peers hold it.
    Tick(u64),
    /// The run is over.
    End,
    /// This robot's body died at `tick`.
    BodyDead { tick: u64 },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_message_sent_as_its_bytes_reads_back_as_the_same_value() {
        let mut p = Perception::empty(7, 3);
        p.tick = 41;
        p.compass = -1.25;
        p.robot_count = 1;
        p.robots[0].id = 3;
        p.robots[0].distance = 0.5;
        p.essential[2] = 0.75;
        let pose = PeerPose {
            robot_id: 3,
            tick: 40,
            alive: 1,
            imitation_target: -1,
            move_heading: 2.0,
            ..PeerPose::default()
        };
        let mut out = Vec::new();
        put(&mut out, &p);
        put(&mut out, &pose);
        assert_eq!(out.len(), sized::<Perception>() + sized::<PeerPose>());
        assert_eq!(take::<Perception>(&out), Some(p));
        assert_eq!(take::<PeerPose>(&out[sized::<Perception>()..]), Some(pose));
        assert_eq!(take::<PeerPose>(&out[..10]), None);
    }

    #[test]
    fn a_tick_frame_carries_the_poses_in_sight_and_of_the_target() {
        let mut p = Perception::empty(0, 2);
        p.robot_count = 1;
        p.robots[0].id = 2;
        let mut published: Vec<PeerPose> = (0..4)
            .map(|i| PeerPose {
                robot_id: i,
                tick: 9,
                ..PeerPose::default()
            })
            .collect();
        published[0].imitation_target = 3;
        let mut out = Vec::new();
        write_tick(&mut out, &p, &published);
        assert_eq!(out[4], FRAME_TICK);
        let (mut got, mut peers) = (Perception::empty(0, 2), SentPoses::default());
        read_tick(&out[5..], 0, &mut got, &mut peers).unwrap();
        assert_eq!(got, p);
        let ids: Vec<u32> = peers.0.iter().map(|p| p.robot_id).collect();
        assert_eq!(ids, vec![2, 3]);
        assert_eq!(peers.published(3).map(|p| p.tick), Some(9));
        let wrong = read_tick(&out[5..], 1, &mut got, &mut peers).unwrap_err();
        assert!(
            wrong
                .to_string()
                .contains("robot 1 got the perception of robot 0"),
            "{wrong}"
        );
        let short = read_tick(&out[5..out.len() - 3], 0, &mut got, &mut peers).unwrap_err();
        assert!(short.to_string().contains("whole number"), "{short}");
    }
}
