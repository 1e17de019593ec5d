//! The world's side of the bridges (runs with `bridge.robots`): it admits one bridge per bridged
//! robot (the secret for hand-started processes, or the run's; a bridge whose process died may
//! be replaced), takes the poses each bridge reports (from its own publisher only), and sends
//! each tick's command to the bridge. What a pose means (the checks, holding a stale body) is
//! the world's: `world_server::external`.

use crate::hub::AgentId;
use crate::ports::{self, BodyCommandPublisher, BodyServices, BodySubscriber, ServiceLimits};
use crate::run::{self, iox};
use crate::TransportError;
use iceoryx2::prelude::*;
use proto::messages::MAX_RAYS;
use proto::wire::{
    join_id, BodyCommand, BodyMessage, BodyPose, DropCounts, WireHeader, FLAG_STOP,
    KIND_BODY_COMMAND, KIND_BODY_JOIN, KIND_BODY_POSE, KIND_BODY_SCAN, PROTOCOL_VERSION,
};

/// What a bridge measured of its robot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BodyReading {
    Pose {
        robot: u32,
        pose: BodyPose,
    },
    /// Proximity rays in the world's layout (`count` of `rays` used; the world checks it).
    Scan {
        robot: u32,
        rays: [f64; MAX_RAYS],
        count: usize,
    },
}

/// A bridge's join, decided: the hub answers it on `control`.
#[derive(Clone, Debug, PartialEq)]
pub struct BodyJoinDecision {
    pub robot: u32,
    pub node: [u64; 2],
    /// Accepted, or refused with the reason.
    pub decision: Result<(), String>,
}

/// The bridges of a run.
pub struct BodyHub {
    tag: u64,
    /// Secrets a bridge may show (the hand-started processes', the run's); none: any bridge.
    secrets: Vec<u64>,
    open: bool,
    /// By bridged robot: its id and the bridge carrying it.
    owners: Vec<(u32, Option<AgentId>)>,
    body_in: BodySubscriber,
    command_out: BodyCommandPublisher,
    _services: BodyServices,
}

impl BodyHub {
    /// Creates the run's body services for the `bridged` robots.
    pub fn create(
        node: &Node<ipc::Service>,
        run_id: &str,
        limits: &ServiceLimits,
        bridged: &[u32],
        secret: Option<u64>,
        external_secret: Option<u64>,
    ) -> Result<BodyHub, TransportError> {
        let services = ports::create_bodies(node, run_id, limits)?;
        let body_in = services
            .body
            .subscriber_builder()
            .create()
            .map_err(iox("body subscriber"))?;
        let command_out = services
            .body_command
            .publisher_builder()
            .create()
            .map_err(iox("body-command publisher"))?;
        Ok(BodyHub {
            tag: run::run_tag(run_id),
            secrets: secret.into_iter().chain(external_secret).collect(),
            open: secret.is_none() && external_secret.is_none(),
            owners: bridged.iter().map(|&r| (r, None)).collect(),
            body_in,
            command_out,
            _services: services,
        })
    }

    /// Whether every bridged robot has its bridge.
    pub fn all_joined(&self) -> bool {
        self.owners.iter().all(|(_, o)| o.is_some())
    }

    /// The bridged robots without a bridge.
    pub fn missing(&self) -> Vec<u32> {
        self.owners
            .iter()
            .filter(|(_, o)| o.is_none())
            .map(|(r, _)| *r)
            .collect()
    }

    /// Decides on a bridge's join of `robot` from `node` (publisher `origin`); `alive` lists the
    /// run's live nodes (`None`: unknown), so that a dead bridge's robot can be taken over.
    fn decide(
        &mut self,
        robot: u32,
        secret: u64,
        node: u128,
        origin: u128,
        alive: Option<&[u128]>,
    ) -> Result<(), String> {
        if !self.open && !self.secrets.contains(&secret) {
            return Err("the bridge's secret does not match".into());
        }
        let Some((_, owner)) = self.owners.iter_mut().find(|(r, _)| *r == robot) else {
            return Err(format!(
                "robot {robot}'s body is simulated, not bridged (`bridge.robots`)"
            ));
        };
        match owner {
            Some(o) if o.node == node => Ok(()),
            Some(o) if alive.is_some_and(|alive| alive.contains(&o.node)) => Err(format!(
                "robot {robot}'s body is already carried by a live bridge"
            )),
            _ => {
                *owner = Some(AgentId {
                    node,
                    command_publisher: origin,
                });
                Ok(())
            }
        }
    }

    /// Drains the body service: joins are decided (their answers go to `answers`), poses and
    /// scans from the bridge of their robot go to `readings` in the order they came;
    /// everything else is dropped and counted.
    pub fn receive(
        &mut self,
        config: &iceoryx2::config::Config,
        readings: &mut Vec<BodyReading>,
        answers: &mut Vec<BodyJoinDecision>,
        drops: &mut DropCounts,
    ) -> Result<(), TransportError> {
        while let Some(sample) = self.body_in.receive().map_err(iox("receive bodies"))? {
            let message: BodyMessage = *sample.payload();
            let origin = sample.origin().value();
            drop(sample);
            let header = message.header;
            if header.protocol != PROTOCOL_VERSION {
                drops.wrong_protocol += 1;
                continue;
            }
            if header.run_tag != self.tag {
                drops.wrong_run += 1;
                continue;
            }
            let robot = header.robot_id;
            match header.kind {
                KIND_BODY_JOIN => {
                    let alive = run::live_nodes(config);
                    let node = join_id(message.node_id);
                    let decision =
                        self.decide(robot, message.secret, node, origin, alive.as_deref());
                    match &decision {
                        Ok(()) => tracing::info!(robot, "bridge joined"),
                        Err(reason) => tracing::warn!(robot, %reason, "bridge refused"),
                    }
                    answers.push(BodyJoinDecision {
                        robot,
                        node: message.node_id,
                        decision,
                    });
                }
                KIND_BODY_POSE | KIND_BODY_SCAN => {
                    let owned = self.owners.iter().any(|(r, o)| {
                        *r == robot && o.is_some_and(|o| o.command_publisher == origin)
                    });
                    if !owned {
                        drops.wrong_robot += 1;
                    } else if header.kind == KIND_BODY_POSE {
                        readings.push(BodyReading::Pose {
                            robot,
                            pose: message.pose,
                        });
                    } else {
                        readings.push(BodyReading::Scan {
                            robot,
                            rays: message.rays,
                            count: message.ray_count as usize,
                        });
                    }
                }
                _ => drops.malformed += 1,
            }
        }
        Ok(())
    }

    /// Sends `command` to the bridge of its robot.
    pub fn send(&self, command: BodyCommand) -> Result<(), TransportError> {
        self.command_out
            .send_copy(BodyCommand {
                header: WireHeader::new(
                    KIND_BODY_COMMAND,
                    self.tag,
                    command.header.tick,
                    command.header.robot_id,
                ),
                ..command
            })
            .map_err(iox("send a body command"))?;
        Ok(())
    }

    /// Tells every bridge the run is over after `ticks` ticks.
    pub fn stop(&self, ticks: u64) -> Result<(), TransportError> {
        for &(robot, _) in &self.owners {
            let mut header = WireHeader::new(KIND_BODY_COMMAND, self.tag, ticks, robot);
            header.flags = FLAG_STOP;
            self.command_out
                .send_copy(BodyCommand {
                    header,
                    hold: 1,
                    ..BodyCommand::default()
                })
                .map_err(iox("send the end to a bridge"))?;
        }
        Ok(())
    }
}
