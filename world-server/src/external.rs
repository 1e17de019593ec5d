//! External bodies (`bridge.robots`): robots whose pose is measured outside the world (a
//! physical robot's tracker or odometry, through a bridge), not integrated by it.
//!
//! Pure: the caller passes the poses and the world's clock. Each tick the newest pose a bridge
//! reported is checked (finite, its centre inside the arena's box, newer than the last accepted
//! one, no faster than `bridge.max_speed_factor` times the top speed since it) and, accepted,
//! placed in the world, so the body's perception, its collisions with simulated robots, its
//! goals and its metabolism follow reality. A body whose newest accepted pose is older than
//! `bridge.pose_timeout_ms` is *held*: its command is a stop until a fresh pose comes. It is
//! counted, never killed: a robot that lost its tracker is not dead.

use crate::World;
use proto::wire::{BodyCommand, BodyPose, BodyReport, WireHeader};
use proto::{Command, Scenario};

/// Why a pose was refused.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum PoseRefusal {
    #[error("the pose is not finite")]
    NonFinite,
    #[error("the pose ({x:.3}, {y:.3}) lies outside the arena")]
    OutsideArena { x: f64, y: f64 },
    #[error("the pose is no newer than the last accepted one")]
    OutOfOrder,
    #[error("the pose implies {speed:.2} m/s, above the plausible {limit:.2} m/s")]
    ImplausibleSpeed { speed: f64, limit: f64 },
    #[error(
        "the scan has {got} rays where the body has {want}, or a ray is negative or not finite"
    )]
    BadScan { got: usize, want: usize },
}

/// One external body.
#[derive(Clone, Debug)]
struct Tracked {
    robot: u32,
    /// The last accepted pose and when it was accepted (world clock, ns).
    last: Option<(BodyPose, u64)>,
    held: bool,
    /// The last measured proximity rays and when they came (world clock, ns).
    scan: Option<(Vec<f64>, u64)>,
    report: BodyReport,
}

/// The external bodies of a world.
#[derive(Clone, Debug)]
pub struct ExternalBodies {
    bodies: Vec<Tracked>,
    half_w: f64,
    half_h: f64,
    /// Largest plausible speed (m/s).
    max_speed: f64,
    /// Slack for tracking noise (m): one body radius.
    slack: f64,
    timeout_ns: u64,
    /// The body's proximity rays: their number and range (a measured ray is capped at it).
    rays: usize,
    ray_range: f64,
}

impl ExternalBodies {
    pub fn new(scenario: &Scenario) -> ExternalBodies {
        let tick_s = scenario.clock.tick_ms as f64 / 1e3;
        ExternalBodies {
            bodies: scenario
                .bridge
                .robots
                .iter()
                .map(|&robot| Tracked {
                    robot,
                    last: None,
                    held: true,
                    scan: None,
                    report: BodyReport {
                        robot,
                        ..BodyReport::default()
                    },
                })
                .collect(),
            half_w: scenario.arena.width / 2.0,
            half_h: scenario.arena.height / 2.0,
            max_speed: scenario.bridge.max_speed_factor * scenario.body.speed / tick_s,
            slack: scenario.body.radius,
            timeout_ns: scenario.bridge.pose_timeout_ms.saturating_mul(1_000_000),
            rays: scenario.perception.n_proximity,
            ray_range: scenario.perception.proximity_range,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.bodies.is_empty()
    }

    /// The bodies the world has accepted no pose of yet: they have never been placed, and tick 0
    /// waits for them (`bridge.first_pose_timeout_ms`).
    pub fn without_a_pose(&self) -> Vec<u32> {
        self.bodies
            .iter()
            .filter(|b| b.last.is_none())
            .map(|b| b.robot)
            .collect()
    }

    /// What became of `robot`'s poses so far, in words (for an error naming the robot).
    pub fn describe(&self, robot: u32) -> String {
        let Some(b) = self.bodies.iter().find(|b| b.robot == robot) else {
            return format!("robot {robot} is not bridged");
        };
        let r = &b.report.poses_refused;
        format!(
            "robot {robot}: {} poses accepted, {} refused (not finite {}, outside the arena {}, \
             out of order {}, implausible speed {})",
            b.report.poses_accepted,
            r.total(),
            r.non_finite,
            r.outside_arena,
            r.out_of_order,
            r.implausible_speed
        )
    }

    fn tracked(&mut self, robot: u32) -> Option<&mut Tracked> {
        self.bodies.iter_mut().find(|b| b.robot == robot)
    }

    /// Checks `pose` of `robot` against its last accepted one.
    fn check(&self, last: Option<&BodyPose>, pose: &BodyPose) -> Result<(), PoseRefusal> {
        if !(pose.x.is_finite() && pose.y.is_finite() && pose.heading.is_finite()) {
            return Err(PoseRefusal::NonFinite);
        }
        if pose.x.abs() > self.half_w || pose.y.abs() > self.half_h {
            return Err(PoseRefusal::OutsideArena {
                x: pose.x,
                y: pose.y,
            });
        }
        let Some(last) = last else {
            return Ok(());
        };
        if pose.stamp_ns <= last.stamp_ns {
            return Err(PoseRefusal::OutOfOrder);
        }
        let dt = (pose.stamp_ns - last.stamp_ns) as f64 / 1e9;
        let dist = (pose.x - last.x).hypot(pose.y - last.y);
        if dist > self.max_speed * dt + self.slack {
            return Err(PoseRefusal::ImplausibleSpeed {
                speed: dist / dt,
                limit: self.max_speed,
            });
        }
        Ok(())
    }

    /// Takes a pose `robot`'s bridge reported, received at `now_ns` (world clock): accepted, it
    /// is the body's newest; refused, it is counted by reason. Poses of robots that are not
    /// external are ignored (`Ok` is never claimed for them).
    pub fn offer(&mut self, robot: u32, pose: BodyPose, now_ns: u64) -> Result<(), PoseRefusal> {
        let last = self
            .bodies
            .iter()
            .find(|b| b.robot == robot)
            .and_then(|b| b.last.as_ref().map(|(p, _)| *p));
        let verdict = self.check(last.as_ref(), &pose);
        let Some(body) = self.tracked(robot) else {
            return verdict;
        };
        let refused = &mut body.report.poses_refused;
        match verdict {
            Ok(()) => {
                body.last = Some((pose, now_ns));
                body.report.poses_accepted += 1;
            }
            Err(PoseRefusal::NonFinite) => refused.non_finite += 1,
            Err(PoseRefusal::OutsideArena { .. }) => refused.outside_arena += 1,
            Err(PoseRefusal::OutOfOrder) => refused.out_of_order += 1,
            Err(PoseRefusal::ImplausibleSpeed { .. }) => refused.implausible_speed += 1,
            Err(PoseRefusal::BadScan { .. }) => body.report.scans_refused += 1,
        }
        verdict
    }

    /// Takes measured proximity rays of `robot` (a laser scan in the world's ray layout),
    /// received at `now_ns`: they replace the simulated rays in its perception while fresh.
    /// Refused (and counted as malformed) unless there is one finite, non-negative distance per
    /// ray; each is capped at the rays' range.
    pub fn offer_scan(&mut self, robot: u32, rays: &[f64], now_ns: u64) -> Result<(), PoseRefusal> {
        let (want, range) = (self.rays, self.ray_range);
        let Some(body) = self.tracked(robot) else {
            return Ok(());
        };
        if rays.len() != want || rays.iter().any(|r| !r.is_finite() || *r < 0.0) {
            body.report.scans_refused += 1;
            return Err(PoseRefusal::BadScan {
                got: rays.len(),
                want,
            });
        }
        let capped = rays.iter().map(|r| r.min(range)).collect();
        body.scan = Some((capped, now_ns));
        body.report.scans_accepted += 1;
        Ok(())
    }

    /// The measured rays of `robot` if fresh at `now_ns`.
    pub fn fresh_scan(&self, robot: u32, now_ns: u64) -> Option<&[f64]> {
        let body = self.bodies.iter().find(|b| b.robot == robot)?;
        let (rays, at) = body.scan.as_ref()?;
        (now_ns.saturating_sub(*at) <= self.timeout_ns).then_some(rays.as_slice())
    }

    /// The start of a tick at `now_ns`: every body with a fresh accepted pose stands there in
    /// `world`; the others are held (counted).
    pub fn apply(&mut self, world: &mut World, now_ns: u64) {
        for body in &mut self.bodies {
            let fresh = body
                .last
                .filter(|(_, at)| now_ns.saturating_sub(*at) <= self.timeout_ns);
            match fresh {
                Some((pose, _)) => {
                    world.set_external_pose(body.robot, pose.x, pose.y, pose.heading);
                    if body.held {
                        tracing::info!(robot = body.robot, "external body moving");
                    }
                    body.held = false;
                }
                None => {
                    if !body.held {
                        body.report.holds += 1;
                        tracing::warn!(
                            robot = body.robot,
                            "no fresh pose from the bridge: the body is held"
                        );
                    }
                    body.held = true;
                    body.report.held_ticks += 1;
                }
            }
        }
    }

    /// The commands of tick `tick` for each external body's bridge: the agent's command, or a
    /// hold (a stale pose, no command, a dead body).
    pub fn commands<'a>(
        &'a self,
        tick: u64,
        world: &'a World,
        commands: &'a [Option<Command>],
    ) -> impl Iterator<Item = BodyCommand> + 'a {
        self.bodies.iter().map(move |body| {
            let i = body.robot as usize;
            let alive = world.bodies().get(i).is_some_and(|b| b.is_alive());
            let command = commands.get(i).copied().flatten();
            let b = &world.bodies()[i];
            BodyCommand {
                header: WireHeader::new(0, 0, tick, body.robot),
                command: command.unwrap_or_default(),
                pose: BodyPose {
                    stamp_ns: body.last.map_or(0, |(p, _)| p.stamp_ns),
                    x: b.x,
                    y: b.y,
                    heading: b.heading,
                },
                hold: u32::from(body.held || command.is_none() || !alive),
                alive: u32::from(alive),
            }
        })
    }

    /// What became of each external body's poses so far.
    pub fn reports(&self) -> Vec<BodyReport> {
        self.bodies.iter().map(|b| b.report.clone()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::ClockMode;

    fn scenario() -> Scenario {
        let mut s = Scenario::paper();
        s.set_robot_count(3);
        s.clock.mode = ClockMode::Realtime;
        s.clock.tick_ms = 100;
        s.bridge.robots = vec![1];
        s.validate("test").unwrap();
        s
    }

    fn pose(stamp_ms: u64, x: f64, y: f64) -> BodyPose {
        BodyPose {
            stamp_ns: stamp_ms * 1_000_000,
            x,
            y,
            heading: 0.5,
        }
    }

    const MS: u64 = 1_000_000;

    #[test]
    fn an_accepted_pose_places_the_body_and_a_stale_one_holds_it() {
        let s = scenario();
        let mut world = World::new(&s).unwrap();
        let mut ext = ExternalBodies::new(&s);
        // Held until a first pose comes.
        ext.apply(&mut world, 0);
        assert_eq!(ext.reports()[0].held_ticks, 1);
        assert!(ext.offer(1, pose(1000, 0.2, 0.3), 10 * MS).is_ok());
        ext.apply(&mut world, 20 * MS);
        assert_eq!(world.bodies()[1].pos(), [0.2, 0.3]);
        let c: Vec<_> = ext.commands(0, &world, &[None, None, None]).collect();
        assert_eq!(c[0].hold, 1, "no command from the agent: hold");
        let command = Command {
            speed: 1.0,
            ..Command::default()
        };
        let c: Vec<_> = ext
            .commands(0, &world, &[None, Some(command), None])
            .collect();
        assert_eq!((c[0].hold, c[0].alive, c[0].command.speed), (0, 1, 1.0));
        // A step does not move the external body, whatever its command.
        world.step(&[None, Some(command), None]);
        assert_eq!(world.bodies()[1].pos(), [0.2, 0.3]);
        // 300 ms after the last pose: still fresh; past it: held, counted once.
        ext.apply(&mut world, 310 * MS);
        assert_eq!(ext.reports()[0].holds, 0);
        ext.apply(&mut world, 311 * MS);
        ext.apply(&mut world, 400 * MS);
        let r = &ext.reports()[0];
        assert_eq!((r.holds, r.held_ticks, r.poses_accepted), (1, 3, 1));
        let c: Vec<_> = ext
            .commands(1, &world, &[None, Some(command), None])
            .collect();
        assert_eq!(c[0].hold, 1);
    }

    #[test]
    fn bad_poses_are_refused_and_counted_by_reason() {
        let s = scenario();
        let mut ext = ExternalBodies::new(&s);
        assert_eq!(
            ext.offer(1, pose(0, f64::NAN, 0.0), 0),
            Err(PoseRefusal::NonFinite)
        );
        assert!(matches!(
            ext.offer(1, pose(0, 5.5, 0.0), 0),
            Err(PoseRefusal::OutsideArena { .. })
        ));
        assert!(ext.offer(1, pose(1000, 0.0, 0.0), 0).is_ok());
        assert_eq!(
            ext.offer(1, pose(1000, 0.01, 0.0), 0),
            Err(PoseRefusal::OutOfOrder)
        );
        // Top speed 0.05 m per 100 ms tick = 0.5 m/s; x3 = 1.5 m/s, plus one radius of slack:
        // 1.6 m in one second is plausible, 2 m is not.
        assert!(ext.offer(1, pose(2000, 1.6, 0.0), 0).is_ok());
        assert!(matches!(
            ext.offer(1, pose(3000, 3.7, 0.0), 0),
            Err(PoseRefusal::ImplausibleSpeed { .. })
        ));
        let refused = &ext.reports()[0].poses_refused;
        assert_eq!(
            (
                refused.non_finite,
                refused.outside_arena,
                refused.out_of_order,
                refused.implausible_speed
            ),
            (1, 1, 1, 1)
        );
        assert_eq!(ext.reports()[0].poses_accepted, 2);
    }

    #[test]
    fn a_measured_scan_replaces_the_rays_while_fresh_and_a_bad_one_is_refused() {
        let s = scenario();
        let mut ext = ExternalBodies::new(&s);
        let n = s.perception.n_proximity;
        let mut rays = vec![0.1; n];
        rays[0] = 9.0;
        assert!(ext.offer_scan(1, &rays, 0).is_ok());
        let fresh = ext.fresh_scan(1, 100 * MS).unwrap();
        assert_eq!(
            fresh[0], s.perception.proximity_range,
            "capped at the range"
        );
        assert_eq!(fresh[1], 0.1);
        assert!(ext.fresh_scan(1, 301 * MS).is_none(), "stale");
        assert!(ext.offer_scan(1, &rays[..n - 1], 0).is_err());
        rays[2] = f64::NAN;
        assert!(ext.offer_scan(1, &rays, 0).is_err());
        let r = &ext.reports()[0];
        assert_eq!((r.scans_accepted, r.scans_refused), (1, 2));
    }

    #[test]
    fn a_simulated_body_ignores_external_poses() {
        let s = scenario();
        let mut world = World::new(&s).unwrap();
        let before = world.bodies()[0].pos();
        assert!(!world.set_external_pose(0, 0.0, 0.0, 0.0));
        assert_eq!(world.bodies()[0].pos(), before);
        assert!(world.is_external(1) && !world.is_external(0));
    }
}
