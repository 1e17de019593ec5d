//! Imitation (eq. 4): when to start, whom to follow, how to steer, when to stop.

use crate::angles::{difference, heading_of, unit};
use proto::{FollowRule, RobotSighting, TargetRule};
use serde::{Deserialize, Serialize};

/// Probability per tick of starting to imitate: `eta * exp(-rho * N_D)`.
pub fn imitation_probability(eta: f64, rho: f64, discovered: u32) -> f64 {
    eta * proto::math::exp(-rho * f64::from(discovered))
}

/// The target among the visible robots: the only one, or by `rule` (closest azimuth to the
/// imitator's heading, or nearest); ties go to the lowest id. `None` when nobody is in sight.
pub fn choose_target(visible: &[RobotSighting], heading: f64, rule: TargetRule) -> Option<u32> {
    let key = |r: &RobotSighting| match rule {
        TargetRule::ClosestAzimuth => difference(r.azimuth, heading).abs(),
        TargetRule::Nearest => r.distance,
    };
    visible
        .iter()
        .min_by(|a, b| key(a).total_cmp(&key(b)).then(a.id.cmp(&b.id)))
        .map(|r| r.id)
}

/// The heading an imitator steers to: the sum of a unit vector towards the target and a unit
/// vector along the target's direction of movement (or one of them, by `rule`).
pub fn follow_heading(rule: FollowRule, target_azimuth: f64, target_motion: Option<f64>) -> f64 {
    let towards = unit(target_azimuth);
    let along = target_motion.map(unit);
    let v = match (rule, along) {
        (FollowRule::Azimuth, _) | (_, None) => towards,
        (FollowRule::Heading, Some(a)) => a,
        (FollowRule::AzimuthAndHeading, Some(a)) => [towards[0] + a[0], towards[1] + a[1]],
    };
    heading_of(v).unwrap_or(target_azimuth)
}

/// Why an imitation episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum StopReason {
    Lost,
    MaxTicks,
    TargetDead,
    Planning,
    /// A goal of a type never discovered came in sense (`approach_unknown_goals`).
    UnknownGoal,
}

/// An imitation episode in progress.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Imitation {
    pub target: u32,
    pub ticks: u32,
    pub unseen_ticks: u32,
    /// The target's azimuth when last seen.
    pub last_azimuth: f64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn seen(id: u32, azimuth: f64, distance: f64) -> RobotSighting {
        RobotSighting {
            id,
            _pad: 0,
            azimuth,
            distance,
        }
    }

    #[test]
    fn probability_follows_eq_4() {
        assert_eq!(imitation_probability(0.01, 0.5, 0), 0.01);
        assert!((imitation_probability(0.01, 0.5, 2) - 0.01 * (-1.0f64).exp()).abs() < 1e-15);
        assert!(imitation_probability(0.3, 2.0, 3) < imitation_probability(0.3, 2.0, 1));
    }

    #[test]
    fn the_target_is_the_only_robot_or_the_closest_in_azimuth() {
        assert_eq!(choose_target(&[], 0.0, TargetRule::ClosestAzimuth), None);
        assert_eq!(
            choose_target(&[seen(7, PI - 0.1, 1.0)], 0.0, TargetRule::ClosestAzimuth),
            Some(7)
        );
        let many = [
            seen(1, 1.0, 0.3),
            seen(2, -0.2, 1.9),
            seen(3, PI - 0.01, 0.5),
        ];
        assert_eq!(
            choose_target(&many, 0.0, TargetRule::ClosestAzimuth),
            Some(2)
        );
        assert_eq!(
            choose_target(&many, 3.1, TargetRule::ClosestAzimuth),
            Some(3)
        );
        // Wrap-around: heading -3.1 is closest to azimuth pi - 0.01.
        assert_eq!(
            choose_target(&many, -3.1, TargetRule::ClosestAzimuth),
            Some(3)
        );
        assert_eq!(choose_target(&many, 0.0, TargetRule::Nearest), Some(1));
    }

    #[test]
    fn following_sums_the_two_unit_vectors() {
        let h = follow_heading(FollowRule::AzimuthAndHeading, 0.0, Some(PI / 2.0));
        assert!((h - PI / 4.0).abs() < 1e-12);
        assert_eq!(follow_heading(FollowRule::Azimuth, 0.5, Some(2.0)), 0.5);
        assert_eq!(follow_heading(FollowRule::Heading, 0.5, Some(2.0)), 2.0);
        assert_eq!(
            follow_heading(FollowRule::AzimuthAndHeading, 0.5, None),
            0.5
        );
    }
}
