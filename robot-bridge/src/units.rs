//! The one place where the world's units meet ROS's.
//!
//! The world commands a body with `proto::Command { heading, speed }`: an absolute desired
//! heading (rad) and a fraction of the top speed in [0, 1]. Each tick the body turns towards
//! `heading` the shortest way round by at most `body.max_turn` rad, then moves
//! `speed * body.speed` m along its new heading (`world-server`'s `World::step_into`). ROS drives
//! a base with `geometry_msgs/Twist` in SI rates: `linear.x` m/s forward, `angular.z` rad/s
//! counter-clockwise. At a tick period `dt` s these are the same motion spread over the tick.

use proto::math::wrap_angle;

/// The body's limits, in the world's per-tick units (scenario `[body]` `speed`, `max_turn`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyLimits {
    /// Top speed, m per tick (`body.speed`).
    pub speed_m_per_tick: f64,
    /// Largest turn, rad per tick (`body.max_turn`).
    pub max_turn_rad_per_tick: f64,
}

/// A velocity command in ROS units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CmdVel {
    /// m/s, in [0, speed / dt].
    pub linear_x: f64,
    /// rad/s, in [-max_turn / dt, max_turn / dt].
    pub angular_z: f64,
}

impl CmdVel {
    pub const STOP: CmdVel = CmdVel {
        linear_x: 0.0,
        angular_z: 0.0,
    };
}

/// The Twist that does over one tick of `dt_s` what the world would do with the command
/// (`heading`, `speed`) for a body at `current_yaw`: turn by the wrapped heading error clamped to
/// `max_turn`, move `clamp(speed, 0, 1) * top speed`. A non-finite heading keeps the yaw, a
/// non-finite speed is 0, and a non-positive or non-finite `dt_s` gives [`CmdVel::STOP`], as the
/// world treats such commands.
pub fn command_to_twist(
    heading: f64,
    speed: f64,
    current_yaw: f64,
    limits: &BodyLimits,
    dt_s: f64,
) -> CmdVel {
    if !(dt_s.is_finite() && dt_s > 0.0 && current_yaw.is_finite()) {
        return CmdVel::STOP;
    }
    let max_turn = limits.max_turn_rad_per_tick.max(0.0);
    let turn = if heading.is_finite() {
        wrap_angle(heading - current_yaw).clamp(-max_turn, max_turn)
    } else {
        0.0
    };
    let fraction = if speed.is_finite() {
        speed.clamp(0.0, 1.0)
    } else {
        0.0
    };
    CmdVel {
        linear_x: fraction * limits.speed_m_per_tick.max(0.0) / dt_s,
        angular_z: turn / dt_s,
    }
}

/// The inverse of [`command_to_twist`]: the (heading, speed fraction) command the Twist stands for
/// at `current_yaw`, clamped to the body's limits (speed fraction in [0, 1]).
pub fn twist_to_command(
    twist: CmdVel,
    current_yaw: f64,
    limits: &BodyLimits,
    dt_s: f64,
) -> (f64, f64) {
    let turn =
        (twist.angular_z * dt_s).clamp(-limits.max_turn_rad_per_tick, limits.max_turn_rad_per_tick);
    let fraction = if limits.speed_m_per_tick > 0.0 {
        (twist.linear_x * dt_s / limits.speed_m_per_tick).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (wrap_angle(current_yaw + turn), fraction)
}

/// A measured speed (m/s) as the world's m per tick at a tick period of `dt_s`.
pub fn m_per_s_to_m_per_tick(speed_m_s: f64, dt_s: f64) -> f64 {
    speed_m_s * dt_s
}

/// The world's m per tick as m/s at a tick period of `dt_s`.
pub fn m_per_tick_to_m_per_s(speed_m_per_tick: f64, dt_s: f64) -> f64 {
    speed_m_per_tick / dt_s
}

/// A laser scan as the world's proximity rays: ray `i` points at `2*pi*i/rays` from the
/// robot's heading and reads the nearest return within half a ray's sector either side, less the
/// body's `radius` (the world's rays measure from the body's surface), within `[0, range]`. A
/// sector with no valid return reads `range` (nothing within reach).
pub fn scan_to_rays(
    angle_min: f64,
    angle_increment: f64,
    ranges: &[f64],
    rays: usize,
    radius: f64,
    range: f64,
) -> Vec<f64> {
    let mut out = vec![range; rays];
    if rays == 0 || !angle_min.is_finite() || !angle_increment.is_finite() {
        return out;
    }
    let sector = std::f64::consts::TAU / rays as f64;
    for (j, &r) in ranges.iter().enumerate() {
        if !r.is_finite() || r <= 0.0 {
            continue;
        }
        let angle = (angle_min + j as f64 * angle_increment).rem_euclid(std::f64::consts::TAU);
        let i = ((angle / sector).round() as usize) % rays;
        let d = (r - radius).clamp(0.0, range);
        if d < out[i] {
            out[i] = d;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    const LIMITS: BodyLimits = BodyLimits {
        speed_m_per_tick: 0.05,
        max_turn_rad_per_tick: 0.3,
    };

    #[test]
    fn a_straight_command_at_full_speed() {
        let c = command_to_twist(1.0, 1.0, 1.0, &LIMITS, 0.1);
        assert!((c.linear_x - 0.5).abs() < 1e-12);
        assert_eq!(c.angular_z, 0.0);
    }

    #[test]
    fn turns_and_speeds_are_clamped() {
        let c = command_to_twist(2.0, 3.0, 0.0, &LIMITS, 0.1);
        assert!((c.angular_z - 3.0).abs() < 1e-12, "{c:?}");
        assert!((c.linear_x - 0.5).abs() < 1e-12);
        let c = command_to_twist(-2.0, -1.0, 0.0, &LIMITS, 0.1);
        assert!((c.angular_z + 3.0).abs() < 1e-12);
        assert_eq!(c.linear_x, 0.0);
    }

    #[test]
    fn the_turn_goes_the_short_way_across_pi() {
        // From just below +pi to just above -pi: a small positive turn, not almost 2 pi.
        let c = command_to_twist(-PI + 0.05, 0.5, PI - 0.05, &LIMITS, 0.1);
        assert!((c.angular_z - 1.0).abs() < 1e-9, "{c:?}");
        let c = command_to_twist(PI - 0.05, 0.5, -PI + 0.05, &LIMITS, 0.1);
        assert!((c.angular_z + 1.0).abs() < 1e-9, "{c:?}");
    }

    #[test]
    fn round_trips_within_the_limits() {
        for yaw10 in -31..=31 {
            let yaw = f64::from(yaw10) / 10.0;
            for d in [-0.3, -0.1, 0.0, 0.2, 0.3] {
                for speed in [0.0, 0.25, 1.0] {
                    let heading = wrap_angle(yaw + d);
                    let tw = command_to_twist(heading, speed, yaw, &LIMITS, 0.05);
                    let (h, s) = twist_to_command(tw, yaw, &LIMITS, 0.05);
                    assert!(wrap_angle(h - heading).abs() < 1e-9, "{yaw} {d}");
                    assert!((s - speed).abs() < 1e-12);
                }
            }
        }
    }

    #[test]
    fn bad_inputs_stop_or_keep_heading() {
        assert_eq!(command_to_twist(1.0, 1.0, 0.0, &LIMITS, 0.0), CmdVel::STOP);
        assert_eq!(
            command_to_twist(1.0, 1.0, 0.0, &LIMITS, f64::NAN),
            CmdVel::STOP
        );
        let c = command_to_twist(f64::NAN, f64::INFINITY, 0.0, &LIMITS, 0.1);
        assert_eq!(c, CmdVel::STOP);
    }

    #[test]
    fn speed_units_invert() {
        let v = m_per_tick_to_m_per_s(0.05, 0.1);
        assert!((v - 0.5).abs() < 1e-12);
        assert!((m_per_s_to_m_per_tick(v, 0.1) - 0.05).abs() < 1e-12);
    }

    #[test]
    fn a_scan_becomes_the_worlds_rays_from_the_surface_capped_at_the_range() {
        // 36 returns every 10 degrees from -180: a wall 0.5 m ahead, 0.2 m to the left.
        let mut ranges = vec![5.0; 36];
        ranges[18] = 0.5; // 0 rad
        ranges[27] = 0.2; // +90 degrees
        ranges[0] = f64::NAN;
        let rays = scan_to_rays(-PI, 10f64.to_radians(), &ranges, 8, 0.1, 0.4);
        assert_eq!(rays.len(), 8);
        assert!(
            (rays[0] - 0.4).abs() < 1e-12,
            "0.5 - 0.1 capped at 0.4: {rays:?}"
        );
        assert!((rays[2] - 0.1).abs() < 1e-12, "{rays:?}");
        assert!(rays[4] == 0.4 && rays[6] == 0.4, "{rays:?}");
        assert_eq!(scan_to_rays(0.0, 0.1, &[], 4, 0.1, 0.4), vec![0.4; 4]);
    }
}
