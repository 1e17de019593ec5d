//! Imitation (eq. 4): when to start, whom to follow, how to steer, when to stop.

use crate::angles::{difference, heading_of, unit};
use proto::{FollowRule, PeerPose, PreferRule, RobotSighting, TargetRule};
use serde::{Deserialize, Serialize};
use std::borrow::Cow;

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

/// The visible robots an imitator that has discovered `own_discovered` goal types prefers by
/// `rule`, judged by what each published (`pose_of`); all of `visible` when none is preferred
/// (or with [`PreferRule::Any`]).
pub fn preferred_targets(
    visible: &[RobotSighting],
    rule: PreferRule,
    own_discovered: u32,
    pose_of: impl Fn(u32) -> Option<PeerPose>,
) -> Cow<'_, [RobotSighting]> {
    if rule == PreferRule::Any {
        return Cow::Borrowed(visible);
    }
    let prefers = |pose: &PeerPose| match rule {
        PreferRule::Any => true,
        PreferRule::Planning => pose.mode == proto::Mode::Planning.to_byte(),
        PreferRule::Knowing => pose.discovered > own_discovered,
    };
    let chosen: Vec<RobotSighting> = visible
        .iter()
        .filter(|r| pose_of(r.id).is_some_and(|pose| prefers(&pose)))
        .copied()
        .collect();
    if chosen.is_empty() {
        Cow::Borrowed(visible)
    } else {
        Cow::Owned(chosen)
    }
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

    fn published(id: u32, mode: proto::Mode, discovered: u32) -> PeerPose {
        PeerPose {
            robot_id: id,
            mode: mode.to_byte(),
            discovered,
            ..PeerPose::default()
        }
    }

    #[test]
    fn a_preference_narrows_the_targets_and_falls_back_to_every_visible_robot() {
        use proto::Mode;
        let visible = [seen(1, 0.0, 1.0), seen(2, 1.0, 1.0), seen(3, 2.0, 1.0)];
        let poses = [
            published(1, Mode::Exploring, 0),
            published(2, Mode::Planning, 1),
            published(3, Mode::Imitating, 2),
        ];
        let pose_of = |id: u32| poses.iter().find(|p| p.robot_id == id).copied();
        let ids = |rule, own| -> Vec<u32> {
            preferred_targets(&visible, rule, own, pose_of)
                .iter()
                .map(|r| r.id)
                .collect()
        };
        assert_eq!(ids(PreferRule::Any, 0), vec![1, 2, 3]);
        assert_eq!(ids(PreferRule::Planning, 0), vec![2]);
        assert_eq!(ids(PreferRule::Knowing, 0), vec![2, 3]);
        assert_eq!(ids(PreferRule::Knowing, 1), vec![3]);
        // Nobody preferred: every visible robot stays a candidate.
        assert_eq!(ids(PreferRule::Knowing, 2), vec![1, 2, 3]);
        let no_planner = |id: u32| Some(published(id, Mode::Exploring, 3));
        assert_eq!(
            preferred_targets(&visible, PreferRule::Planning, 0, no_planner).len(),
            3
        );
        // With a preference, the target rule chooses among the preferred robots only.
        let knowing = preferred_targets(&visible, PreferRule::Knowing, 1, pose_of);
        assert_eq!(
            choose_target(&knowing, 0.0, TargetRule::ClosestAzimuth),
            Some(3)
        );
        assert_eq!(
            choose_target(&visible, 0.0, TargetRule::ClosestAzimuth),
            Some(1)
        );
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
