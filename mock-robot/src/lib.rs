//! `mock-robot` owns a stand-in for a physical ROS 2 robot, for tests and demos: the pure parts
//! live here (differential-drive kinematics with seeded Gaussian noise, the safety stop, the
//! outgoing link's faults: latency, drops, reordering, silences, and a rectangular arena's laser
//! scan); the binary (`src/main.rs`) speaks ROS 2 over Zenoh through `hiroz`, the Rust client a
//! ROS 2 user would use, so the bridge is checked against an implementation that is not its own.

use std::collections::VecDeque;
use std::time::Duration;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// A planar pose (m, m, rad).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

/// The base's limits and noise.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BaseParams {
    /// m/s, |linear.x| is clamped to it.
    pub max_linear: f64,
    /// rad/s, |angular.z| is clamped to it.
    pub max_angular: f64,
    /// Standard deviation of the noise added to the achieved linear speed (m/s).
    pub noise_linear: f64,
    /// Standard deviation of the noise added to the achieved turn rate (rad/s).
    pub noise_angular: f64,
    /// No command for this long stops the base (a real base's command watchdog).
    pub cmd_timeout: Duration,
}

/// A differential-drive base integrating its commanded velocities.
pub struct Base {
    pub pose: Pose2,
    params: BaseParams,
    /// The commanded (linear, angular) velocity and its age.
    cmd: (f64, f64),
    since_cmd: Duration,
    rng: ChaCha8Rng,
    /// The achieved velocity of the last step (m/s, rad/s).
    pub velocity: (f64, f64),
}

fn clamp_finite(v: f64, max: f64) -> f64 {
    if v.is_finite() {
        v.clamp(-max, max)
    } else {
        0.0
    }
}

fn noise(rng: &mut ChaCha8Rng, sd: f64) -> f64 {
    match Normal::new(0.0, sd) {
        Ok(n) if sd > 0.0 => n.sample(rng),
        _ => 0.0,
    }
}

impl Base {
    pub fn new(start: Pose2, params: BaseParams, rng: ChaCha8Rng) -> Base {
        Base {
            pose: start,
            params,
            cmd: (0.0, 0.0),
            since_cmd: params.cmd_timeout,
            rng,
            velocity: (0.0, 0.0),
        }
    }

    /// A new velocity command (clamped to the limits; a non-finite part is 0).
    pub fn command(&mut self, linear: f64, angular: f64) {
        self.cmd = (
            clamp_finite(linear, self.params.max_linear),
            clamp_finite(angular, self.params.max_angular),
        );
        self.since_cmd = Duration::ZERO;
    }

    /// Whether the safety stop holds the base (no command for `cmd_timeout`).
    pub fn stopped_by_watchdog(&self) -> bool {
        self.since_cmd >= self.params.cmd_timeout
    }

    /// Moves for `dt`: the commanded velocity (zero under the safety stop) plus noise while
    /// moving, integrated along the arc's mid heading.
    pub fn step(&mut self, dt: Duration) {
        self.since_cmd = self.since_cmd.saturating_add(dt);
        let (v, w) = if self.stopped_by_watchdog() {
            (0.0, 0.0)
        } else {
            self.cmd
        };
        let moving = v != 0.0 || w != 0.0;
        let (v, w) = if moving {
            (
                v + noise(&mut self.rng, self.params.noise_linear),
                w + noise(&mut self.rng, self.params.noise_angular),
            )
        } else {
            (0.0, 0.0)
        };
        let dt = dt.as_secs_f64();
        let mid = self.pose.yaw + 0.5 * w * dt;
        self.pose.x += v * dt * mid.cos();
        self.pose.y += v * dt * mid.sin();
        self.pose.yaw = wrap(self.pose.yaw + w * dt);
        self.velocity = (v, w);
    }
}

/// An angle in (-pi, pi].
pub fn wrap(a: f64) -> f64 {
    let r = a.rem_euclid(std::f64::consts::TAU);
    if r > std::f64::consts::PI {
        r - std::f64::consts::TAU
    } else {
        r
    }
}

/// The outgoing link's faults.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkFaults {
    /// Every message is delivered this late.
    pub latency: Duration,
    /// Probability that a message is dropped.
    pub drop_prob: f64,
    /// Probability that a message is held back long enough for the next ones to overtake it.
    pub reorder_prob: f64,
    /// How long a reordered message is held back beyond `latency`.
    pub reorder_hold: Duration,
    /// A silence: from this time after start, for `silent_for` (None: for ever), nothing is sent
    /// and commands are not heard.
    pub silent_after: Option<Duration>,
    pub silent_for: Option<Duration>,
}

impl LinkFaults {
    /// Whether the link is silent at `t` since start.
    pub fn silent_at(&self, t: Duration) -> bool {
        match self.silent_after {
            Some(a) if t >= a => self.silent_for.is_none_or(|f| t < a + f),
            _ => false,
        }
    }
}

/// Messages waiting to go out, each with its due time (since start).
pub struct Outbox<T> {
    faults: LinkFaults,
    queue: VecDeque<(Duration, T)>,
    rng: ChaCha8Rng,
    pub dropped: u64,
    pub reordered: u64,
}

impl<T> Outbox<T> {
    pub fn new(faults: LinkFaults, rng: ChaCha8Rng) -> Outbox<T> {
        Outbox {
            faults,
            queue: VecDeque::new(),
            rng,
            dropped: 0,
            reordered: 0,
        }
    }

    /// Queues `msg` made at `t` (or drops it, as the faults say).
    pub fn push(&mut self, t: Duration, msg: T) {
        if self.faults.silent_at(t) {
            return;
        }
        if self.rng.random::<f64>() < self.faults.drop_prob {
            self.dropped += 1;
            return;
        }
        let mut due = t + self.faults.latency;
        if self.rng.random::<f64>() < self.faults.reorder_prob {
            due += self.faults.reorder_hold;
            self.reordered += 1;
        }
        let at = self
            .queue
            .iter()
            .position(|(d, _)| *d > due)
            .unwrap_or(self.queue.len());
        self.queue.insert(at, (due, msg));
    }

    /// The messages due at `t`, in due order (none while silent: they are lost).
    pub fn due(&mut self, t: Duration) -> Vec<T> {
        let mut out = Vec::new();
        while self.queue.front().is_some_and(|(d, _)| *d <= t) {
            if let Some((_, m)) = self.queue.pop_front() {
                if !self.faults.silent_at(t) {
                    out.push(m);
                }
            }
        }
        out
    }
}

/// The distance from `(x, y)` along `angle` to the walls of the arena `[0, w] x [0, h]`
/// (`None` from outside it).
pub fn ray_to_walls(x: f64, y: f64, angle: f64, w: f64, h: f64) -> Option<f64> {
    if !(0.0..=w).contains(&x) || !(0.0..=h).contains(&y) {
        return None;
    }
    let (s, c) = angle.sin_cos();
    let tx = if c > 1e-12 {
        (w - x) / c
    } else if c < -1e-12 {
        -x / c
    } else {
        f64::INFINITY
    };
    let ty = if s > 1e-12 {
        (h - y) / s
    } else if s < -1e-12 {
        -y / s
    } else {
        f64::INFINITY
    };
    Some(tx.min(ty))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn params() -> BaseParams {
        BaseParams {
            max_linear: 0.5,
            max_angular: 2.0,
            noise_linear: 0.0,
            noise_angular: 0.0,
            cmd_timeout: Duration::from_millis(500),
        }
    }

    #[test]
    fn the_base_drives_clamps_and_stops_without_commands() {
        let start = Pose2 {
            x: 1.0,
            y: 1.0,
            yaw: 0.0,
        };
        let mut b = Base::new(start, params(), ChaCha8Rng::seed_from_u64(1));
        b.command(9.0, 0.0);
        for _ in 0..10 {
            b.step(Duration::from_millis(20));
        }
        assert!((b.pose.x - 1.1).abs() < 1e-9, "{:?}", b.pose);
        for _ in 0..50 {
            b.step(Duration::from_millis(20));
        }
        // 0.5 s of command timeout: it moved 0.25 m then stopped.
        assert!((b.pose.x - 1.25).abs() < 0.011, "{:?}", b.pose);
        assert!(b.stopped_by_watchdog());
    }

    #[test]
    fn noise_is_seeded() {
        let run = |seed| {
            let p = BaseParams {
                noise_linear: 0.05,
                noise_angular: 0.1,
                ..params()
            };
            let mut b = Base::new(
                Pose2 {
                    x: 0.0,
                    y: 0.0,
                    yaw: 0.0,
                },
                p,
                ChaCha8Rng::seed_from_u64(seed),
            );
            b.command(0.3, 0.2);
            for _ in 0..20 {
                b.step(Duration::from_millis(20));
            }
            b.pose
        };
        assert_eq!(run(7), run(7));
        assert_ne!(run(7), run(8));
    }

    #[test]
    fn the_outbox_delays_drops_reorders_and_goes_silent() {
        let faults = LinkFaults {
            latency: Duration::from_millis(30),
            drop_prob: 0.0,
            reorder_prob: 0.0,
            reorder_hold: Duration::from_millis(50),
            silent_after: Some(Duration::from_millis(100)),
            silent_for: Some(Duration::from_millis(100)),
        };
        let ms = Duration::from_millis;
        let mut o = Outbox::new(faults, ChaCha8Rng::seed_from_u64(1));
        o.push(ms(0), 0);
        assert!(o.due(ms(20)).is_empty());
        assert_eq!(o.due(ms(30)), vec![0]);
        o.push(ms(150), 1);
        o.push(ms(210), 2);
        assert_eq!(o.due(ms(300)), vec![2]);
        let mut r = Outbox::new(
            LinkFaults {
                reorder_prob: 1.0,
                ..faults
            },
            ChaCha8Rng::seed_from_u64(1),
        );
        r.push(ms(0), 0);
        let mut d = Outbox::new(
            LinkFaults {
                drop_prob: 1.0,
                ..faults
            },
            ChaCha8Rng::seed_from_u64(1),
        );
        d.push(ms(0), 0);
        assert!(d.due(ms(99)).is_empty() && d.dropped == 1);
        assert!(r.due(ms(40)).is_empty());
        assert_eq!(r.due(ms(80)), vec![0]);
    }

    #[test]
    fn rays_hit_the_nearest_wall() {
        let r = |a| ray_to_walls(1.0, 1.0, a, 4.0, 2.0).unwrap();
        assert!((r(0.0) - 3.0).abs() < 1e-9);
        assert!((r(std::f64::consts::FRAC_PI_2) - 1.0).abs() < 1e-9);
        assert!((r(std::f64::consts::PI) - 1.0).abs() < 1e-9);
        assert!(ray_to_walls(5.0, 1.0, 0.0, 4.0, 2.0).is_none());
    }
}
