//! Bodies: pose, essential variables, fate, and the events a tick emits about them.

pub use proto::events::{Death, Discovery, Fate, TickEvents};
use proto::DeadBodies;
use serde::{Deserialize, Serialize};

/// One robot's body, owned by the world.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Body {
    pub id: u32,
    /// Centre of the disc (m).
    pub x: f64,
    pub y: f64,
    /// Absolute heading (rad, in [-pi, pi)).
    pub heading: f64,
    /// Essential variables e_1..e_K (index k-1), in (0, 1].
    pub essential: Vec<f64>,
    pub fate: Fate,
    /// The tick it starved or crashed.
    pub died_at: Option<u64>,
    /// Per goal type (index k-1): the tick the body first touched a goal of that type.
    pub discovered_at: Vec<Option<u64>>,
    /// Bit k-1 set when the body touched a goal of type k on the last step.
    pub satisfied_mask: u32,
}

impl Body {
    pub fn is_alive(&self) -> bool {
        self.fate == Fate::Alive
    }

    /// Whether this body blocks others: alive, crashed, or starved and left as an obstacle.
    #[inline]
    pub fn is_obstacle(&self, dead_bodies: DeadBodies) -> bool {
        match self.fate {
            Fate::Alive | Fate::Crashed => true,
            Fate::Starved => dead_bodies == DeadBodies::Obstacle,
        }
    }

    /// Number of goal types discovered (N_D).
    pub fn discovered(&self) -> u32 {
        self.discovered_at.iter().filter(|d| d.is_some()).count() as u32
    }

    /// The position as a point.
    #[inline]
    pub fn pos(&self) -> [f64; 2] {
        [self.x, self.y]
    }
}
