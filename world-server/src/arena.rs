//! The arena: the outer box and inner walls as segments, the landmarks, the goal discs.

use crate::geometry::Segment;
use proto::{Goal, Scenario};

/// The static part of the world, fixed at creation.
#[derive(Clone, Debug, PartialEq)]
pub struct Arena {
    /// Half the box's width and height: the box spans [-half_w, half_w] x [-half_h, half_h].
    pub half_w: f64,
    pub half_h: f64,
    /// Every wall: the outer box's four sides first, then the inner walls in scenario order.
    pub walls: Vec<Segment>,
    /// Index in `walls` of the first inner wall (always 4).
    pub inner_start: usize,
    /// Landmark positions, in id order (ring first, then the listed points).
    pub landmarks: Vec<[f64; 2]>,
    pub goals: Vec<Goal>,
}

impl Arena {
    pub fn from_scenario(scenario: &Scenario) -> Arena {
        let (hw, hh) = (scenario.arena.width / 2.0, scenario.arena.height / 2.0);
        let mut walls = vec![
            Segment::new([-hw, -hh], [hw, -hh]),
            Segment::new([hw, -hh], [hw, hh]),
            Segment::new([hw, hh], [-hw, hh]),
            Segment::new([-hw, hh], [-hw, -hh]),
        ];
        let inner_start = walls.len();
        walls.extend(
            scenario
                .arena
                .walls
                .iter()
                .map(|w| Segment::new([w[0], w[1]], [w[2], w[3]])),
        );
        Arena {
            half_w: hw,
            half_h: hh,
            walls,
            inner_start,
            landmarks: scenario.landmark_positions(),
            goals: scenario.goals.clone(),
        }
    }

    /// The inner walls (those that may hide landmarks).
    pub fn inner_walls(&self) -> &[Segment] {
        &self.walls[self.inner_start..]
    }
}
