//! The frames the world and an agent exchange when they share no memory: the socket peer
//! (`link::socket`) and an agent host's relay (`link::hosts`) send the same bytes. Part of the
//! contract, beside the messages it frames.
//!
//! The messages are the contract's own fixed-size `#[repr(C)]` types sent as their bytes, as
//! iceoryx2 copies them into shared memory, except the [`Perception`]: its fixed fields and only
//! the slots its counts fill ([`put_perception`]; the full struct is mostly empty slots). A frame
//! is `[u32 length][u8 kind][body]`:
//! - the join's answer (accepted: the first tick and the scenario; refused: the reason);
//! - a tick: the robot's perception and the published poses of the peers it needs (those in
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
unsafe impl Plain for LandmarkSighting {}
unsafe impl Plain for RobotSighting {}
unsafe impl Plain for GoalSighting {}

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

/// The bytes of a perception's fixed part in [`put_perception`]'s form.
const PERCEPTION_HEAD: usize = 8 + 4 + 4 + 8 + 3 * 8 + 6 * 4 + MAX_GOAL_TYPES * 8;

/// Appends `p` in its sent form: its fixed fields, then only the sightings, rays and goals its
/// counts say it has (a perception's full size is mostly empty slots: 2,248 bytes, where a robot
/// that sees 10 landmarks and 2 robots, with 16 rays, takes 472). [`take_perception`] reads it back with the
/// slots past the counts zero, as the world leaves them.
pub fn put_perception(out: &mut Vec<u8>, p: &Perception) {
    out.reserve(PERCEPTION_HEAD);
    out.extend_from_slice(&p.tick.to_le_bytes());
    out.extend_from_slice(&p.robot_id.to_le_bytes());
    out.extend_from_slice(&p.alive.to_le_bytes());
    out.extend_from_slice(&p.compass.to_le_bytes());
    for v in p.odometry {
        out.extend_from_slice(&v.to_le_bytes());
    }
    let (landmarks, rays, robots, goals) = (p.landmarks(), p.rays(), p.robots(), p.goals());
    for count in [landmarks.len(), rays.len(), robots.len(), goals.len()] {
        out.extend_from_slice(&(count as u32).to_le_bytes());
    }
    out.extend_from_slice(&p.goal_types.to_le_bytes());
    out.extend_from_slice(&p.satisfied_mask.to_le_bytes());
    for v in p.essential {
        out.extend_from_slice(&v.to_le_bytes());
    }
    landmarks.iter().for_each(|l| put(out, l));
    rays.iter()
        .for_each(|r| out.extend_from_slice(&r.to_le_bytes()));
    robots.iter().for_each(|r| put(out, r));
    goals.iter().for_each(|g| put(out, g));
}

/// Reads a frame's fields in order.
struct Fields<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Fields<'a> {
    fn next(&mut self, n: usize) -> Result<&'a [u8], FrameError> {
        let field = self
            .bytes
            .get(self.at..self.at + n)
            .ok_or_else(|| FrameError("a short perception".into()))?;
        self.at += n;
        Ok(field)
    }
    fn u32(&mut self) -> Result<u32, FrameError> {
        Ok(u32::from_le_bytes(
            self.next(4)?.try_into().expect("4 bytes"),
        ))
    }
    fn u64(&mut self) -> Result<u64, FrameError> {
        Ok(u64::from_le_bytes(
            self.next(8)?.try_into().expect("8 bytes"),
        ))
    }
    fn f64(&mut self) -> Result<f64, FrameError> {
        Ok(f64::from_le_bytes(
            self.next(8)?.try_into().expect("8 bytes"),
        ))
    }
    fn plain<T: Plain>(&mut self) -> Result<T, FrameError> {
        Ok(take(self.next(sized::<T>())?).expect("sized"))
    }
}

/// Reads a perception written by [`put_perception`] from the start of `bytes`: the perception
/// and the bytes it took.
pub fn take_perception(bytes: &[u8]) -> Result<(Perception, usize), FrameError> {
    let mut f = Fields { bytes, at: 0 };
    let mut p = Perception::empty(0, 0);
    p.tick = f.u64()?;
    p.robot_id = f.u32()?;
    p.alive = f.u32()?;
    p.compass = f.f64()?;
    for v in &mut p.odometry {
        *v = f.f64()?;
    }
    let mut counts = [0usize; 4];
    for c in &mut counts {
        *c = f.u32()? as usize;
    }
    let [landmarks, rays, robots, goals] = counts;
    for (what, count, most) in [
        ("landmarks", landmarks, MAX_LANDMARKS),
        ("rays", rays, MAX_RAYS),
        ("robots in sight", robots, MAX_VISIBLE_ROBOTS),
        ("goals in range", goals, MAX_SENSED_GOALS),
    ] {
        if count > most {
            return Err(FrameError(format!(
                "robot {}'s perception has {count} {what}, more than {most}",
                p.robot_id
            )));
        }
    }
    p.goal_types = f.u32()?;
    p.satisfied_mask = f.u32()?;
    for v in &mut p.essential {
        *v = f.f64()?;
    }
    p.landmark_count = landmarks as u32;
    p.ray_count = rays as u32;
    p.robot_count = robots as u32;
    p.goal_count = goals as u32;
    for l in &mut p.landmarks[..landmarks] {
        *l = f.plain()?;
    }
    for r in &mut p.rays[..rays] {
        *r = f.f64()?;
    }
    for r in &mut p.robots[..robots] {
        *r = f.plain()?;
    }
    for g in &mut p.goals[..goals] {
        *g = f.plain()?;
    }
    Ok((p, f.at))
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
    put_perception(out, perception);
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
    let (read, used) = take_perception(body)?;
    let poses = &body[used..];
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

    /// A perception as the world fills one: some of each kind of slot, the rest empty.
    fn seen(landmarks: usize, robots: usize, goals: usize) -> Perception {
        let mut p = Perception::empty(7, 3);
        p.tick = 41;
        p.alive = 1;
        p.compass = -1.25;
        p.odometry = [0.5, -2.0, 3.0];
        p.landmark_count = landmarks as u32;
        for (i, l) in p.landmarks[..landmarks].iter_mut().enumerate() {
            l.id = i as u32 + 1;
            l.azimuth = 0.1 * i as f64;
        }
        p.ray_count = MAX_RAYS as u32;
        for (i, r) in p.rays.iter_mut().enumerate() {
            *r = 0.25 + i as f64;
        }
        p.robot_count = robots as u32;
        for (i, r) in p.robots[..robots].iter_mut().enumerate() {
            r.id = 10 + i as u32;
            r.azimuth = -0.5;
            r.distance = 1.0 + i as f64;
        }
        p.goal_count = goals as u32;
        for (i, g) in p.goals[..goals].iter_mut().enumerate() {
            g.goal_type = 1 + i as u32;
            g.distance = 0.75;
        }
        p.satisfied_mask = 0b101;
        p.essential[..3].copy_from_slice(&[0.25, 0.5, 1.0]);
        p
    }

    #[test]
    fn a_perception_is_sent_without_its_empty_slots_and_reads_back_the_same() {
        for (landmarks, robots, goals) in [
            (0, 0, 0),
            (10, 2, 0),
            (3, 1, 2),
            (MAX_LANDMARKS, MAX_VISIBLE_ROBOTS, MAX_SENSED_GOALS),
        ] {
            let p = seen(landmarks, robots, goals);
            let mut out = vec![9];
            put_perception(&mut out, &p);
            let (read, used) = take_perception(&out[1..]).unwrap();
            assert_eq!(
                read, p,
                "{landmarks} landmarks, {robots} robots, {goals} goals"
            );
            assert_eq!(used, out.len() - 1);
            assert_eq!(
                used,
                PERCEPTION_HEAD + landmarks * 16 + MAX_RAYS * 8 + (robots + goals) * 24
            );
            assert!(used <= sized::<Perception>());
            let short = take_perception(&out[1..out.len() - 1]).unwrap_err();
            assert_eq!(short.to_string(), "a short perception");
        }
        assert_eq!(
            {
                let mut out = Vec::new();
                put_perception(&mut out, &seen(10, 2, 0));
                out.len()
            },
            472
        );
        // Counts past the slots a perception has are refused, naming them.
        let mut out = Vec::new();
        put_perception(&mut out, &seen(1, 1, 0));
        let robots_at = 8 + 4 + 4 + 8 + 3 * 8 + 2 * 4;
        out[robots_at..robots_at + 4].copy_from_slice(&33u32.to_le_bytes());
        let err = take_perception(&out).unwrap_err();
        assert_eq!(
            err.to_string(),
            "robot 7's perception has 33 robots in sight, more than 32"
        );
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
