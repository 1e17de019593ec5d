//! The body's side of the link: what a bridge calls to carry one robot's body in a run. The
//! robot's brain is an ordinary agent ([`crate::AgentLink`]); the bridge stands where the
//! world's simulated body would: it reports the robot's measured pose, and receives, each tick,
//! the command the world wants carried out (the agent's, or a hold).
//!
//! ```no_run
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! use link::body::{BodyJoinOptions, BodyLink, BodyNext};
//! use std::time::Duration;
//! let (mut link, joined) = BodyLink::join(BodyJoinOptions::new("my-run", 3))?;
//! loop {
//!     // link.report_pose(pose)? whenever the robot's tracker has a new one.
//!     match link.next_command(Duration::from_millis(5))? {
//!         BodyNext::Command(c) => { /* drive the wheels: c.command, or stop when c.hold == 1 */ }
//!         BodyNext::Idle => {}
//!         BodyNext::End => break,
//!     }
//! }
//! # let _ = joined; Ok(()) }
//! ```

use crate::agent::JoinError;
use crate::ports::{self, services, BodyCommandSubscriber, BodyPublisher, BytesSubscriber};
use crate::run::{self, iox, service_name};
use crate::secret::{secret_from_env, EXTERNAL_SECRET_ENV, SECRET_ENV};
use crate::TransportError;
use iceoryx2::prelude::*;
use proto::wire::{
    split_id, BodyCommand, BodyMessage, BodyPose, Control, DropCounts, WireHeader, FLAG_STOP,
    KIND_BODY_COMMAND, KIND_BODY_JOIN, KIND_BODY_POSE, KIND_BODY_SCAN,
};
use proto::Scenario;
use std::time::{Duration, Instant};

/// How a bridge joins a run.
#[derive(Clone, Debug)]
pub struct BodyJoinOptions {
    pub run_id: String,
    pub robot: u32,
    /// The secret for hand-started processes (default: `COGSWARM_EXTERNAL_SECRET`, else
    /// `COGSWARM_RUN_SECRET`, else none).
    pub secret: Option<u64>,
    /// Give up joining after this long.
    pub connect_timeout: Duration,
    /// Check that the world lives after this long without a command.
    pub world_timeout: Duration,
}

impl BodyJoinOptions {
    pub fn new(run_id: &str, robot: u32) -> BodyJoinOptions {
        BodyJoinOptions {
            run_id: run_id.to_string(),
            robot,
            secret: None,
            connect_timeout: Duration::from_secs(60),
            world_timeout: Duration::from_secs(2),
        }
    }
}

/// What the world said when it accepted the bridge.
#[derive(Clone, Debug)]
pub struct BodyJoined {
    /// The run's scenario: units (`body.speed`, `body.max_turn`), the arena, the clock.
    pub scenario: Scenario,
    /// The first tick the bridge takes part in.
    pub first_tick: u64,
}

/// What came from the world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BodyNext {
    /// The command of a tick, to carry out until the next one.
    Command(BodyCommand),
    /// Nothing new within the wait.
    Idle,
    /// The run is over: stop the robot.
    End,
}

/// One robot's body in a run, carried by a bridge. The connection is private.
pub struct BodyLink {
    run_id: String,
    robot: u32,
    tag: u64,
    world_timeout: Duration,
    last_heard: Instant,
    body_out: BodyPublisher,
    command_in: BodyCommandSubscriber,
    control_in: BytesSubscriber,
    last_tick: Option<u64>,
    drops: DropCounts,
    node: Node<ipc::Service>,
}

impl BodyLink {
    /// Joins the run as robot `robot`'s body: opens the run's body services (retrying until
    /// the world made them), asks with the secret until the world answers.
    pub fn join(options: BodyJoinOptions) -> Result<(BodyLink, BodyJoined), JoinError> {
        let BodyJoinOptions {
            run_id,
            robot,
            secret,
            connect_timeout,
            world_timeout,
        } = options;
        let secret = match secret {
            Some(s) => s,
            None => match secret_from_env(EXTERNAL_SECRET_ENV)? {
                Some(s) => s,
                None => secret_from_env(SECRET_ENV)?.unwrap_or(0),
            },
        };
        let tag = run::run_tag(&run_id);
        let config = run::run_config(&run_id)?;
        let node = run::create_node(&config, &format!("bridge-{robot}"))?;
        let deadline = Instant::now() + connect_timeout;
        let never = || None;
        let body_name = service_name(&run_id, services::BODY)?;
        let body = ports::open_retrying(
            "open the body service (does the run have `bridge.robots`?)",
            deadline,
            never,
            || {
                node.service_builder(&body_name)
                    .publish_subscribe::<BodyMessage>()
                    .open()
            },
        )?;
        let command_name = service_name(&run_id, services::BODY_COMMAND)?;
        let body_command =
            ports::open_retrying("open the body-command service", deadline, never, || {
                node.service_builder(&command_name)
                    .publish_subscribe::<BodyCommand>()
                    .open()
            })?;
        let control = ports::open_bytes(&node, &run_id, services::CONTROL, deadline, never)?;
        let node_id = split_id(node.id().value());
        let mut link = BodyLink {
            body_out: body
                .publisher_builder()
                .create()
                .map_err(iox("body publisher"))?,
            command_in: body_command
                .subscriber_builder()
                .create()
                .map_err(iox("body-command subscriber"))?,
            control_in: control
                .subscriber_builder()
                .create()
                .map_err(iox("control subscriber"))?,
            run_id,
            robot,
            tag,
            world_timeout,
            last_heard: Instant::now(),
            last_tick: None,
            drops: DropCounts::default(),
            node,
        };
        let join = BodyMessage {
            header: WireHeader::new(KIND_BODY_JOIN, tag, 0, robot),
            secret,
            node_id,
            ..BodyMessage::default()
        };
        let mut last_join = None::<Instant>;
        loop {
            if Instant::now() > deadline {
                return Err(TransportError::Protocol(format!(
                    "no answer from the world of run {} to the bridge of robot {robot}",
                    link.run_id
                ))
                .into());
            }
            let world_listens = body.dynamic_config().number_of_subscribers() > 0;
            if world_listens && last_join.is_none_or(|t| t.elapsed() > Duration::from_millis(200)) {
                link.body_out
                    .send_copy(join)
                    .map_err(iox("send the bridge's join"))?;
                last_join = Some(Instant::now());
            }
            while let Some(control) =
                ports::receive_control(&link.control_in, link.tag, robot, node_id, &mut link.drops)?
            {
                match control {
                    Control::BodyAccepted {
                        robot: r,
                        node,
                        tick,
                        scenario_toml,
                    } if r == robot && node == node_id => {
                        let scenario =
                            Scenario::from_toml_str(&scenario_toml, "the world's scenario")?;
                        tracing::info!(robot, run_id = %link.run_id, tick, "bridge joined");
                        link.last_heard = Instant::now();
                        return Ok((
                            link,
                            BodyJoined {
                                scenario,
                                first_tick: tick,
                            },
                        ));
                    }
                    Control::JoinRefused {
                        robot: r,
                        node,
                        reason,
                    } if r == robot && node == node_id => {
                        return Err(JoinError::Refused { robot, reason })
                    }
                    _ => {}
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    pub fn robot(&self) -> u32 {
        self.robot
    }

    /// What this bridge dropped of the world's messages so far.
    pub fn drops(&self) -> &DropCounts {
        &self.drops
    }

    /// Reports the robot's newest measured pose (the world checks it: finite, inside the
    /// arena, a plausible speed since the last one, newer than the last one).
    pub fn report_pose(&mut self, pose: BodyPose) -> Result<(), TransportError> {
        self.body_out
            .send_copy(BodyMessage {
                header: WireHeader::new(KIND_BODY_POSE, self.tag, 0, self.robot),
                pose,
                ..BodyMessage::default()
            })
            .map_err(iox("send the pose"))?;
        Ok(())
    }

    /// Reports the robot's measured proximity rays (a laser scan converted to the world's ray
    /// layout: ray `i` at `heading + 2*pi*i/n`, distance from the body's surface), measured at
    /// `stamp_ns`; the world uses them in place of its simulated rays while they are fresh. At
    /// most `proto::messages::MAX_RAYS` rays are sent.
    pub fn report_scan(&mut self, stamp_ns: u64, rays: &[f64]) -> Result<(), TransportError> {
        let mut message = BodyMessage {
            header: WireHeader::new(KIND_BODY_SCAN, self.tag, 0, self.robot),
            ..BodyMessage::default()
        };
        message.pose.stamp_ns = stamp_ns;
        let n = rays.len().min(message.rays.len());
        message.rays[..n].copy_from_slice(&rays[..n]);
        message.ray_count = rays.len() as u32;
        self.body_out
            .send_copy(message)
            .map_err(iox("send the scan"))?;
        Ok(())
    }

    /// The newest command of the world, waiting at most `wait` for one (older ones queued
    /// behind it are skipped: only the newest is to be carried out). An error once the world
    /// is gone.
    pub fn next_command(&mut self, wait: Duration) -> Result<BodyNext, TransportError> {
        let until = Instant::now() + wait;
        loop {
            let mut newest: Option<BodyCommand> = None;
            while let Some(sample) = self
                .command_in
                .receive()
                .map_err(iox("receive body commands"))?
            {
                let c = *sample.payload();
                if !self.drops.admit(&c.header, self.tag, KIND_BODY_COMMAND) {
                    continue;
                }
                if c.header.robot_id != self.robot {
                    continue;
                }
                if c.header.flags & FLAG_STOP != 0 {
                    tracing::info!(robot = self.robot, "the run is over");
                    return Ok(BodyNext::End);
                }
                if self.last_tick.is_some_and(|t| c.header.tick <= t) {
                    self.drops.wrong_tick += 1;
                    continue;
                }
                newest = Some(c);
            }
            if let Some(c) = newest {
                self.last_tick = Some(c.header.tick);
                self.last_heard = Instant::now();
                return Ok(BodyNext::Command(c));
            }
            if self.last_heard.elapsed() > self.world_timeout {
                if run::node_alive(self.node.config(), "world") == Some(false) {
                    return Err(TransportError::Protocol(format!(
                        "the world of run {} is gone",
                        self.run_id
                    )));
                }
                self.last_heard = Instant::now();
            }
            let now = Instant::now();
            if now >= until {
                return Ok(BodyNext::Idle);
            }
            std::thread::sleep((until - now).min(Duration::from_millis(1)));
        }
    }
}
