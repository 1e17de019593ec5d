//! What a tick emits about the bodies: discoveries and deaths, and the fate of a body. The world
//! produces them; the recorder and the wire carry them.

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
    /// Robots whose move the world refused this tick (a wall or another body in the way): the
    /// world's half of the crowding count.
    pub collisions: Vec<u32>,
}

impl TickEvents {
    pub fn is_empty(&self) -> bool {
        self.discoveries.is_empty() && self.deaths.is_empty() && self.collisions.is_empty()
    }

    pub fn clear(&mut self) {
        self.discoveries.clear();
        self.deaths.clear();
        self.collisions.clear();
    }
}
