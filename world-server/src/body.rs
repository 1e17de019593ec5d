//! Bodies: pose, essential variables, fate, and the events a tick emits about them.

use proto::DeadBodies;
use serde::{Deserialize, Serialize};

/// How a body stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Fate {
    /// Alive: moves, decays, eats.
    Alive,
    /// Died the first tick an essential variable fell below `death_threshold`.
    Starved,
    /// Its process disappeared: it stands still where it was, always an obstacle.
    Crashed,
}

impl Fate {
    /// Lower-case name, as written in events and reports: "alive", "starved" or "crashed".
    pub fn name(self) -> &'static str {
        match self {
            Fate::Alive => "alive",
            Fate::Starved => "starved",
            Fate::Crashed => "crashed",
        }
    }
}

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

/// A body touched a goal of a type for the first time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Discovery {
    pub robot: u32,
    pub goal_type: u32,
    pub tick: u64,
}

/// A body died (starved) or its process disappeared (crashed).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Death {
    pub robot: u32,
    pub tick: u64,
    pub fate: Fate,
}

/// What happened during one step, in robot-id order.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TickEvents {
    pub discoveries: Vec<Discovery>,
    pub deaths: Vec<Death>,
}

impl TickEvents {
    pub fn is_empty(&self) -> bool {
        self.discoveries.is_empty() && self.deaths.is_empty()
    }

    pub fn clear(&mut self) {
        self.discoveries.clear();
        self.deaths.clear();
    }
}
