//! The fixed-size messages exchanged every tick between the world and the robots.
//!
//! They are plain `#[repr(C)]` structs of numbers and fixed arrays, so that the process engine can
//! place them in shared memory as they are, and the in-process engine passes the very same values.
//! Variable-length parts (landmarks, rays, robots, goals in view) are fixed arrays with a count.

#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// Most landmarks a world may hold (landmark ids are `0..MAX_LANDMARKS`).
pub const MAX_LANDMARKS: usize = 64;
/// Most proximity rays a robot may carry.
pub const MAX_RAYS: usize = 16;
/// Most robots listed in one perception; past it the nearest ones are kept.
pub const MAX_VISIBLE_ROBOTS: usize = 32;
/// Most goal types in a world (goal types are `1..=goal_types`).
pub const MAX_GOAL_TYPES: usize = 8;
/// Most goal discs listed in one perception; past it the nearest ones are kept.
pub const MAX_SENSED_GOALS: usize = 8;

/// What a robot is doing this tick, as reported in its command and its pose.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[repr(u8)]
pub enum Mode {
    /// Correlated random walk.
    #[default]
    Exploring = 0,
    /// Goal-directed: following the propagated motivation gradient or steering to a sensed goal.
    Planning = 1,
    /// Following another robot.
    Imitating = 2,
}

impl Mode {
    /// The wire byte of this mode.
    pub fn to_byte(self) -> u8 {
        self as u8
    }

    /// Decodes a wire byte; `None` for a byte that names no mode.
    pub fn from_byte(byte: u8) -> Option<Mode> {
        match byte {
            0 => Some(Mode::Exploring),
            1 => Some(Mode::Planning),
            2 => Some(Mode::Imitating),
            _ => None,
        }
    }

    /// Lower-case name, as written in CSV headers and logs.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Exploring => "exploring",
            Mode::Planning => "planning",
            Mode::Imitating => "imitating",
        }
    }
}

/// One landmark in the visual field: its id and its absolute azimuth (radians, in [-pi, pi)).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("cogswarm.LandmarkSighting.v1")
)]
#[repr(C)]
pub struct LandmarkSighting {
    pub id: u32,
    pub _pad: u32,
    pub azimuth: f64,
}

/// Another live robot in sight: its id, absolute azimuth (radians) and distance (m).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("cogswarm.RobotSighting.v1")
)]
#[repr(C)]
pub struct RobotSighting {
    pub id: u32,
    pub _pad: u32,
    pub azimuth: f64,
    pub distance: f64,
}

/// A goal disc within the sensing radius: its type (1-based), absolute azimuth and distance to its
/// centre.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("cogswarm.GoalSighting.v1")
)]
#[repr(C)]
pub struct GoalSighting {
    pub goal_type: u32,
    pub _pad: u32,
    pub azimuth: f64,
    pub distance: f64,
}

/// Everything the world tells one robot at the start of a tick.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("cogswarm.Perception.v1")
)]
#[repr(C)]
pub struct Perception {
    /// The tick this perception belongs to.
    pub tick: u64,
    pub robot_id: u32,
    /// 1 while the body lives; 0 once it starved or crashed (the agent then stops).
    pub alive: u32,
    /// Absolute heading of the body (radians, in [-pi, pi)).
    pub compass: f64,
    /// Odometry pose (x, y, heading): only used to publish the robot's pose, never by the map.
    pub odometry: [f64; 3],
    pub landmark_count: u32,
    pub ray_count: u32,
    pub landmarks: [LandmarkSighting; MAX_LANDMARKS],
    /// Distance along each proximity ray to the nearest wall or robot, capped at the ray range.
    /// Ray `i` points at `compass + 2*pi*i/ray_count`.
    pub rays: [f64; MAX_RAYS],
    pub robot_count: u32,
    pub goal_count: u32,
    pub robots: [RobotSighting; MAX_VISIBLE_ROBOTS],
    pub goals: [GoalSighting; MAX_SENSED_GOALS],
    /// Number of goal types K in this world.
    pub goal_types: u32,
    /// Bit `k-1` set when the body touched a goal of type `k` on the previous tick (S(t) = 1).
    pub satisfied_mask: u32,
    /// Interoception: the essential variables e_1..e_K (unused slots are 0).
    pub essential: [f64; MAX_GOAL_TYPES],
}

impl Perception {
    /// An empty perception of a live robot at tick 0.
    pub fn empty(robot_id: u32, goal_types: u32) -> Perception {
        Perception {
            tick: 0,
            robot_id,
            alive: 1,
            compass: 0.0,
            odometry: [0.0; 3],
            landmark_count: 0,
            ray_count: 0,
            landmarks: [LandmarkSighting::default(); MAX_LANDMARKS],
            rays: [0.0; MAX_RAYS],
            robot_count: 0,
            goal_count: 0,
            robots: [RobotSighting::default(); MAX_VISIBLE_ROBOTS],
            goals: [GoalSighting::default(); MAX_SENSED_GOALS],
            goal_types,
            satisfied_mask: 0,
            essential: [0.0; MAX_GOAL_TYPES],
        }
    }

    /// The landmarks in view.
    pub fn landmarks(&self) -> &[LandmarkSighting] {
        &self.landmarks[..(self.landmark_count as usize).min(MAX_LANDMARKS)]
    }

    /// The proximity ray readings.
    pub fn rays(&self) -> &[f64] {
        &self.rays[..(self.ray_count as usize).min(MAX_RAYS)]
    }

    /// The robots in sight.
    pub fn robots(&self) -> &[RobotSighting] {
        &self.robots[..(self.robot_count as usize).min(MAX_VISIBLE_ROBOTS)]
    }

    /// The goals within sensing range.
    pub fn goals(&self) -> &[GoalSighting] {
        &self.goals[..(self.goal_count as usize).min(MAX_SENSED_GOALS)]
    }

    /// The essential variables e_1..e_K.
    pub fn essential(&self) -> &[f64] {
        &self.essential[..(self.goal_types as usize).min(MAX_GOAL_TYPES)]
    }
}

/// What a robot asks of its body for one tick.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("cogswarm.Command.v1")
)]
#[repr(C)]
pub struct Command {
    pub tick: u64,
    pub robot_id: u32,
    /// [`Mode`] as a byte.
    pub mode: u8,
    /// 1 when obstacle avoidance turned the heading away this tick (a proximity ray read closer
    /// than `brain.avoid_distance`): the brain's half of the crowding count.
    pub avoiding: u8,
    pub _pad: [u8; 2],
    /// Desired absolute heading (radians); the body turns towards it by at most `max_turn`.
    pub heading: f64,
    /// Fraction of the top speed, in [0, 1].
    pub speed: f64,
}

/// What a robot publishes of itself each tick, for its peers (imitation) and the recorder.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(
    feature = "zero-copy",
    derive(ZeroCopySend),
    type_name("cogswarm.PeerPose.v1")
)]
#[repr(C)]
pub struct PeerPose {
    pub tick: u64,
    pub robot_id: u32,
    /// 1 while the robot lives.
    pub alive: u8,
    /// [`Mode`] as a byte.
    pub mode: u8,
    pub _pad: [u8; 2],
    /// Odometry pose.
    pub x: f64,
    pub y: f64,
    pub heading: f64,
    /// Direction of movement the robot chose this tick (radians): what an imitator follows.
    pub move_heading: f64,
    /// Number of goal types discovered (N_D).
    pub discovered: u32,
    pub place_cells: u32,
    pub transition_cells: u32,
    pub imitation_target: i32,
}

/// Where a brain reads the poses its peers published for the previous tick: a slice indexed by
/// robot id in the in-process engine, the perception batch itself in the process engine (read in
/// shared memory, without copying the N poses out).
pub trait PeerBoard {
    /// What robot `robot` published, if the board holds anything for it (the reader checks the
    /// robot id, the tick and `alive` of what it gets).
    fn published(&self, robot: u32) -> Option<PeerPose>;
}

impl PeerBoard for [PeerPose] {
    fn published(&self, robot: u32) -> Option<PeerPose> {
        self.get(robot as usize).copied()
    }
}
