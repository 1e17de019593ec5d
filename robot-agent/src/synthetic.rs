//! Synthetic perceptions for tests and benchmarks: what a robot sees of a ring of landmarks from
//! a given pose, without a world. Not used by either engine.

use proto::math::{atan2, sin_cos};
use proto::{LandmarkSighting, Perception};
use std::f64::consts::TAU;

/// The perception of robot `robot_id` at (x, y) facing `heading`, seeing every landmark of a ring
/// of `landmarks` points of radius `radius`, with essential variables `essential` and the goal
/// types of `satisfied_mask` just touched.
pub fn ring_perception(
    tick: u64,
    pose: [f64; 3],
    landmarks: usize,
    radius: f64,
    essential: &[f64],
    satisfied_mask: u32,
) -> Perception {
    let [x, y, heading] = pose;
    let mut p = Perception::empty(0, essential.len() as u32);
    p.tick = tick;
    p.compass = heading;
    p.odometry = pose;
    let n = landmarks.min(p.landmarks.len());
    p.landmark_count = n as u32;
    for (i, slot) in p.landmarks[..n].iter_mut().enumerate() {
        let a = TAU * i as f64 / landmarks as f64;
        let (sin, cos) = sin_cos(a);
        let (lx, ly) = (radius * cos, radius * sin);
        *slot = LandmarkSighting {
            id: i as u32,
            _pad: 0,
            azimuth: atan2(ly - y, lx - x),
        };
    }
    let k = essential.len().min(p.essential.len());
    p.essential[..k].copy_from_slice(&essential[..k]);
    p.satisfied_mask = satisfied_mask;
    p
}
