//! [`LocalAgents`]: the [`Route`] to the agents on the world's host, over iceoryx2 (the
//! `perception` batch out, the `command` shards in, join answers on `control`) and the futex
//! doorbell (the tick's ring, the answers' count, the join words).

use crate::doorbell::Doorbell;
use crate::exchange::{Arrival, JoinAnswer, Proof, Route};
use crate::hub::AgentId;
use crate::ports::{
    self, BytesPublisher, CommandListener, CommandService, CommandSubscriber, EventService,
    PerceptionPublisher, PerceptionService,
};
use crate::run::{self, iox};
use crate::TransportError;
use iceoryx2::config::Config;
use iceoryx2::prelude::*;
use proto::wire::{
    encode_control, join_id, AgentMessage, Control, ControlEnvelope, DropCounts, TickSlot,
    WireHeader, FLAG_STOP, KIND_JOIN, KIND_PERCEPTION, PROTOCOL_VERSION,
};
use proto::{PeerPose, Perception};
use std::rc::Rc;
use std::time::Duration;

/// The world's `control` publisher (join answers to agents and bridges), shared by the local
/// route and the bridges' side of the hub.
pub struct ControlOut {
    publisher: BytesPublisher,
    tag: u64,
}

impl ControlOut {
    pub fn new(publisher: BytesPublisher, tag: u64) -> ControlOut {
        ControlOut { publisher, tag }
    }

    pub fn publish(&self, control: Control) -> Result<(), TransportError> {
        let envelope = ControlEnvelope {
            protocol: PROTOCOL_VERSION,
            run_tag: self.tag,
            control,
        };
        ports::send_bytes(&self.publisher, &encode_control(&envelope))
    }
}

/// The world's subscribers of the command service's shards, read as one queue: each shard is
/// drained in turn, starting where the last receive found nothing.
struct CommandInbox {
    shards: Vec<CommandSubscriber>,
    /// The shard to look at first.
    next: usize,
    /// The run's population: robot ids below it have a shard.
    robots: usize,
}

impl CommandInbox {
    /// The next message of any shard, with its publisher's id. A message for a robot of the run
    /// that came on another robot's shard is dropped and counted as `wrong_robot`: a robot's
    /// agent sends on its own shard only.
    fn receive(
        &mut self,
        drops: &mut DropCounts,
    ) -> Result<Option<(AgentMessage, u128)>, iceoryx2::port::ReceiveError> {
        let shards = self.shards.len();
        let mut looked = 0;
        while looked < shards {
            let shard = self.next;
            let Some(sample) = self.shards[shard].receive()? else {
                self.next = (shard + 1) % shards;
                looked += 1;
                continue;
            };
            let message = *sample.payload();
            let origin = sample.origin().value();
            drop(sample);
            let robot = message.header.robot_id;
            if (robot as usize) < self.robots && ports::command_shard(robot) != shard {
                drops.wrong_robot += 1;
                continue;
            }
            return Ok(Some((message, origin)));
        }
        Ok(None)
    }
}

/// The agents on the world's host: one process per robot on iceoryx2 and the doorbell.
pub struct LocalAgents {
    robots: usize,
    tag: u64,
    config: Config,
    perception: PerceptionService,
    perception_out: PerceptionPublisher,
    command_in: CommandInbox,
    command_listener: CommandListener,
    control: Rc<ControlOut>,
    doorbell: Doorbell,
    /// The live nodes at the last refresh (`None`: they could not be listed).
    alive: Option<Vec<u128>>,
    // Last: the services outlive their ports.
    _command: Vec<CommandService>,
    _command_event: EventService,
}

impl LocalAgents {
    /// The route over the run's `perception`, `command` and `control` services and its
    /// doorbell; subscribes to every command shard at once (a join sent before would be lost).
    #[allow(clippy::too_many_arguments)]
    pub fn open(
        robots: usize,
        tag: u64,
        config: Config,
        perception: PerceptionService,
        command: Vec<CommandService>,
        command_event: EventService,
        control: Rc<ControlOut>,
        doorbell: Doorbell,
    ) -> Result<LocalAgents, TransportError> {
        let command_in = CommandInbox {
            shards: command
                .iter()
                .map(|shard| {
                    shard
                        .subscriber_builder()
                        .create()
                        .map_err(iox("command subscriber"))
                })
                .collect::<Result<_, _>>()?,
            next: 0,
            robots,
        };
        let command_listener = command_event
            .listener_builder()
            .create()
            .map_err(iox("command listener"))?;
        let perception_out = perception
            .publisher_builder()
            .initial_max_slice_len(robots)
            .create()
            .map_err(iox("perception publisher"))?;
        Ok(LocalAgents {
            robots,
            tag,
            config,
            perception,
            perception_out,
            command_in,
            command_listener,
            control,
            doorbell,
            alive: None,
            _command: command,
            _command_event: command_event,
        })
    }
}

impl Route for LocalAgents {
    fn name(&self) -> &'static str {
        "iceoryx2"
    }

    fn connected(&self, admitted: usize) -> bool {
        self.perception.dynamic_config().number_of_subscribers() >= admitted
    }

    fn send_tick(
        &mut self,
        tick: u64,
        mine: &[bool],
        expected: &[bool],
        awaited: usize,
        perceive: &mut dyn FnMut(usize, &mut Perception),
        goal_types: u32,
        published: &[PeerPose],
    ) -> Result<(), TransportError> {
        let n = self.robots;
        let mut batch = self
            .perception_out
            .loan_slice_uninit(n)
            .map_err(iox("loan a perception batch"))?;
        *batch.user_header_mut() = WireHeader::new(KIND_PERCEPTION, self.tag, tick, u32::MAX);
        // Armed before the batch goes out: an agent may take it before the ring.
        self.doorbell.arm(tick, awaited);
        // Every slot carries the pose its robot published (agents read their peers' there); a
        // robot of another route gets no perception here.
        let batch = batch.write_from_fn(|i| {
            let mut perception = Perception::empty(i as u32, goal_types);
            if mine[i] {
                perceive(i, &mut perception);
            }
            TickSlot {
                perception,
                published_pose: published[i],
                expected: u32::from(expected[i] && mine[i]),
                _pad: 0,
            }
        });
        batch.send().map_err(iox("send the perceptions"))?;
        self.doorbell.ring();
        Ok(())
    }

    fn receive(
        &mut self,
        out: &mut Vec<Arrival>,
        drops: &mut DropCounts,
    ) -> Result<(), TransportError> {
        while let Some((message, origin)) = self
            .command_in
            .receive(drops)
            .map_err(iox("receive from the agents"))?
        {
            let header = message.header;
            out.push(
                if header.kind == KIND_JOIN && header.protocol == PROTOCOL_VERSION {
                    Arrival::Join {
                        message,
                        node: join_id(message.node_id),
                        origin,
                        proof: Proof::Secret(message.secret),
                    }
                } else {
                    Arrival::Command { message, origin }
                },
            );
        }
        Ok(())
    }

    fn wait(&mut self, tick: u64, timeout: Duration, _drops: &mut DropCounts) -> bool {
        if self.doorbell.awaited(tick) == 0 {
            return false;
        }
        self.doorbell.wait_answers(tick, timeout);
        true
    }

    fn wait_joins(&mut self, timeout: Duration) {
        let _ = self.command_listener.timed_wait(|_| {}, timeout);
    }

    fn refresh_liveness(&mut self) {
        self.alive = run::live_nodes(&self.config);
    }

    fn alive(&self, agent: AgentId) -> Option<bool> {
        self.alive.as_ref().map(|alive| alive.contains(&agent.node))
    }

    fn gave_up(&mut self, _robot: usize, tick: u64) {
        self.doorbell.answer(tick);
    }

    fn answer_join(
        &mut self,
        message: &AgentMessage,
        _node: u128,
        answer: JoinAnswer<'_>,
    ) -> Result<(), TransportError> {
        let robot = message.header.robot_id;
        let answered = self.control.publish(match answer {
            JoinAnswer::Accepted {
                tick,
                scenario_toml,
            } => Control::JoinAccepted {
                robot,
                node: message.node_id,
                tick,
                scenario_toml: scenario_toml.to_string(),
            },
            JoinAnswer::Refused(reason) => Control::JoinRefused {
                robot,
                node: message.node_id,
                reason: reason.to_string(),
            },
        });
        // The agents of this robot sleep on its join word, not on the others' answers.
        self.doorbell.answered_join(robot);
        answered
    }

    fn end(&mut self, ticks: u64, goal_types: u32) -> Result<(), TransportError> {
        let mut batch = self
            .perception_out
            .loan_slice_uninit(0)
            .map_err(iox("loan the stop message"))?;
        let mut header = WireHeader::new(KIND_PERCEPTION, self.tag, ticks, u32::MAX);
        header.flags = FLAG_STOP;
        *batch.user_header_mut() = header;
        let batch = batch.write_from_fn(|i| TickSlot {
            perception: Perception::empty(i as u32, goal_types),
            published_pose: PeerPose::default(),
            expected: 0,
            _pad: 0,
        });
        batch.send().map_err(iox("send the stop message"))?;
        self.doorbell.ring();
        Ok(())
    }
}
