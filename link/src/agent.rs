//! The agent's side of the link: what a process that drives one robot (the `robot-agent`, a
//! bridge, a test process) calls to join a run and take part in its lockstep.
//!
//! ```no_run
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! use link::{AgentLink, JoinOptions, Next};
//! let (mut link, joined) = AgentLink::join(JoinOptions::new("my-run", 3))?;
//! loop {
//!     let (tick, command, pose) = match link.next_tick()? {
//!         Next::Tick(view) => {
//!             // view.perception(), view.peers(): read in place, in shared memory.
//!             (view.tick(), proto::Command::default(), proto::PeerPose::default())
//!         }
//!         Next::Skip => continue,
//!         Next::End | Next::BodyDead { .. } => break,
//!     };
//!     link.send(tick, command, pose)?;
//! }
//! # let _ = joined; Ok(()) }
//! ```

use crate::doorbell::Doorbell;
use crate::ports::AgentPorts;
use crate::run::{self, iox};
use crate::secret::{secret_from_env, SECRET_ENV};
use crate::TransportError;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use proto::wire::{
    split_id, AgentMessage, Control, DropCounts, PoseMessage, TickSlot, WireHeader, FLAG_STOP,
    KIND_JOIN, KIND_PERCEPTION, KIND_POSE,
};
use proto::{Command, PeerPose, Perception, Scenario};
use std::time::{Duration, Instant};

/// How long an agent waits for the answer to its join before it sends the join again (the answer
/// may have been lost to a full control queue); the wait doubles up to [`MAX_JOIN_RESEND`].
const FIRST_JOIN_RESEND: Duration = Duration::from_millis(200);
const MAX_JOIN_RESEND: Duration = Duration::from_millis(1600);
/// How soon a join whose answer was lost to the control queue goes again (at most this often,
/// so that agents starved of a core do not push each other's answers out in a storm).
const LOST_ANSWER_RESEND: Duration = Duration::from_millis(20);
/// How long after its last join an agent sends it again: soon when the answer was lost,
/// else after the backoff.
fn resend_wait(answer_lost: bool, backoff: Duration) -> Duration {
    if answer_lost {
        LOST_ANSWER_RESEND
    } else {
        backoff
    }
}

/// How long an agent sleeps on the doorbell, at most, while batches come.
const TICK_WAIT: Duration = Duration::from_millis(100);

/// How to join a run.
#[derive(Clone, Debug)]
pub struct JoinOptions {
    pub run_id: String,
    pub robot: u32,
    /// The run's secret (default: from `COGSWARM_RUN_SECRET`, none when unset).
    pub secret: Option<u64>,
    /// Give up joining after this long.
    pub connect_timeout: Duration,
    /// Check that the world lives after this long without a batch (by the world's lock on the
    /// run's doorbell: one system call, however large the swarm).
    pub world_timeout: Duration,
}

impl JoinOptions {
    pub fn new(run_id: &str, robot: u32) -> JoinOptions {
        JoinOptions {
            run_id: run_id.to_string(),
            robot,
            secret: None,
            connect_timeout: Duration::from_secs(60),
            world_timeout: Duration::from_secs(1),
        }
    }
}

/// What the world said when it accepted the join.
#[derive(Clone, Debug)]
pub struct Joined {
    /// The run's scenario, that the brain is built from.
    pub scenario: Scenario,
    /// The first tick this agent takes part in.
    pub first_tick: u64,
}

/// Why joining failed.
#[derive(Debug, thiserror::Error)]
pub enum JoinError {
    /// The world refused this agent (wrong secret, robot driven already, no such robot).
    #[error("the world refused robot {robot}: {reason}")]
    Refused { robot: u32, reason: String },
    #[error("the world sent a scenario this agent cannot use: {0}")]
    Scenario(#[from] proto::ScenarioError),
    #[error(transparent)]
    Transport(#[from] TransportError),
}

/// What the next batch says.
pub enum Next<'a> {
    /// A tick to step: this robot's perception and the peers' published poses.
    Tick(TickView<'a>),
    /// Nothing for this robot now (the world does not expect it, or a message was dropped).
    Skip,
    /// The run is over.
    End,
    /// This robot's body died at `tick`.
    BodyDead { tick: u64 },
}

/// One tick's batch, read in place: valid until the next call on the link.
pub struct TickView<'a> {
    sample: Sample<ipc::Service, [TickSlot], WireHeader>,
    robot: usize,
    _link: std::marker::PhantomData<&'a mut AgentLink>,
}

impl TickView<'_> {
    pub fn tick(&self) -> u64 {
        self.sample.user_header().tick
    }

    /// This robot's perception.
    pub fn perception(&self) -> &Perception {
        &self.sample.payload()[self.robot].perception
    }

    /// Every robot's slot: the poses they published for the previous tick
    /// (`proto::PeerBoard`).
    pub fn peers(&self) -> &[TickSlot] {
        self.sample.payload()
    }
}

/// One robot's agent in a run: joined, then stepping in lockstep. The connection is private:
/// the world is reached through these few calls only.
pub struct AgentLink {
    run_id: String,
    robot: u32,
    tag: u64,
    world_timeout: Duration,
    /// The current wait before the next liveness check of the world (backs off only when the
    /// doorbell's lock cannot be tested and the run's nodes are listed instead).
    liveness_after: Duration,
    ports: AgentPorts,
    doorbell: Doorbell,
    rings: u32,
    next_tick: u64,
    /// Whether a tick came since the join (its first is logged: the world admitted every agent).
    ticked: bool,
    silent_since: Option<Instant>,
    drops: DropCounts,
    node: Node<ipc::Service>,
}

impl AgentLink {
    /// Joins the run: opens its services (retrying until the world made them), asks for the
    /// robot's body with the secret until the world answers, and returns the scenario.
    pub fn join(options: JoinOptions) -> Result<(AgentLink, Joined), JoinError> {
        let JoinOptions {
            run_id,
            robot,
            secret,
            connect_timeout,
            world_timeout,
        } = options;
        let secret = match secret {
            Some(s) => s,
            None => secret_from_env(SECRET_ENV)?.unwrap_or(0),
        };
        let tag = run::run_tag(&run_id);
        let config = run::run_config(&run_id)?;
        let node = run::create_node(&config, &format!("robot-{robot}"))?;
        let deadline = Instant::now() + connect_timeout;
        let ports = AgentPorts::open(&node, &run_id, robot, deadline)?;
        // The world makes its doorbell just after its first service. Its ring count is read
        // before the join: the first batch may be rung before the join's answer is read.
        let doorbell = crate::ports::open_retrying(
            "open the run's doorbell",
            deadline,
            || None,
            || Doorbell::open(&run_id),
        )?;
        let rings = doorbell.rings();
        let node_id = split_id(node.id().value());
        let join = AgentMessage {
            header: WireHeader::new(KIND_JOIN, tag, 0, robot),
            secret,
            node_id,
            pose_publisher: split_id(ports.pose_out.id().value()),
            ..AgentMessage::default()
        };
        let mut link = AgentLink {
            run_id,
            robot,
            tag,
            world_timeout,
            liveness_after: world_timeout,
            ports,
            doorbell,
            rings,
            next_tick: 0,
            ticked: false,
            silent_since: None,
            drops: DropCounts::default(),
            node,
        };
        let mut last_join = None::<Instant>;
        let mut resend_after = FIRST_JOIN_RESEND;
        // This robot's join word when the join was last sent: once it moved, the world
        // answered, and an answer not in the queue then was lost to it (overwritten while this
        // agent waited for a core): the join goes again after LOST_ANSWER_RESEND, not after the
        // backoff (which it doubles, as any resend).
        let mut word_at_send = None::<u32>;
        let mut answer_lost = false;
        loop {
            if Instant::now() > deadline {
                return Err(TransportError::Protocol(format!(
                    "no answer from the world of run {} to the join of robot {robot}",
                    link.run_id
                ))
                .into());
            }
            // Only once the world subscribes (a message sent before is lost); again when no
            // answer came (one lost to a full queue), backing off.
            let world_listens = link.ports.command.dynamic_config().number_of_subscribers() > 0;
            let wait_to_send = resend_wait(answer_lost, resend_after);
            if world_listens && last_join.is_none_or(|t| t.elapsed() > wait_to_send) {
                word_at_send = link.doorbell.joins(robot);
                answer_lost = false;
                if last_join.is_some() {
                    tracing::debug!(robot, "no answer to the join yet: sending it again");
                    resend_after = (resend_after * 2).min(MAX_JOIN_RESEND);
                }
                link.ports
                    .command_out
                    .send_copy(join)
                    .map_err(iox("send the join request"))?;
                link.ports
                    .command_notifier
                    .notify()
                    .map_err(iox("notify the join"))?;
                last_join = Some(Instant::now());
            }
            // Read before the queue is drained: an answer published after the drain moves it.
            let answers_seen = link.doorbell.joins(robot);
            while let Some(control) = link.receive_control(node_id)? {
                match control {
                    Control::JoinAccepted {
                        tick,
                        scenario_toml,
                        ..
                    } => {
                        let scenario =
                            Scenario::from_toml_str(&scenario_toml, "the world's scenario")?;
                        link.next_tick = tick;
                        tracing::info!(robot, run_id = %link.run_id, tick, "joined");
                        return Ok((
                            link,
                            Joined {
                                scenario,
                                first_tick: tick,
                            },
                        ));
                    }
                    Control::JoinRefused { reason, .. } => {
                        return Err(JoinError::Refused { robot, reason })
                    }
                    Control::BodyAccepted { .. } => {}
                }
            }
            if answers_seen.is_some() && word_at_send.is_some() && answers_seen != word_at_send {
                tracing::debug!(robot, "the answer to the join was lost: sending it again");
                word_at_send = answers_seen;
                answer_lost = true;
            }
            match (world_listens, answers_seen) {
                // Asleep until the world answers this robot (its join word moves), or it is time
                // to send the join again: not woken by the other agents' answers.
                (true, Some(seen)) => {
                    let wait_to_send = resend_wait(answer_lost, resend_after);
                    let next_send = last_join
                        .map_or(Duration::ZERO, |t| wait_to_send.saturating_sub(t.elapsed()));
                    link.doorbell.wait_join(robot, seen, next_send);
                }
                // The world does not listen yet, or the run has no such robot (its answer, a
                // refusal, is polled for).
                _ => std::thread::sleep(Duration::from_millis(5)),
            }
        }
    }

    /// The next control message of this run for this robot's agent (node `node`), if any
    /// (others' are skipped; those of another run or protocol dropped and counted).
    fn receive_control(&mut self, node: [u64; 2]) -> Result<Option<Control>, TransportError> {
        crate::ports::receive_control(
            &self.ports.control_in,
            self.tag,
            self.robot,
            node,
            &mut self.drops,
        )
    }

    pub fn robot(&self) -> u32 {
        self.robot
    }

    /// What this agent dropped so far.
    pub fn drops(&self) -> &DropCounts {
        &self.drops
    }

    /// Waits for the next batch of the run (checking, when none comes for the world timeout,
    /// that the world still lives; an error once it is gone).
    pub fn next_tick(&mut self) -> Result<Next<'_>, TransportError> {
        loop {
            // While no batch comes (admission, a restart's rejoin) the wait is as long as the
            // next liveness check: a ring wakes the agent either way.
            let wait = match self.silent_since {
                Some(since) => self
                    .liveness_after
                    .saturating_sub(since.elapsed())
                    .max(TICK_WAIT),
                None => TICK_WAIT,
            };
            self.doorbell.wait_past(self.rings, wait);
            self.rings = self.doorbell.rings();
            let mut batch = None;
            while let Some(sample) = self
                .ports
                .perception_in
                .receive()
                .map_err(iox("receive perceptions"))?
            {
                if !self
                    .drops
                    .admit(sample.user_header(), self.tag, KIND_PERCEPTION)
                {
                    continue;
                }
                batch = Some(sample);
            }
            let Some(batch) = batch else {
                let since = *self.silent_since.get_or_insert_with(Instant::now);
                if since.elapsed() > self.liveness_after {
                    // The world's lock on the doorbell, one system call; when it cannot be
                    // tested, the run's node list (O(N)), and then less often.
                    let alive = match self.doorbell.world_alive() {
                        Some(alive) => alive,
                        None => {
                            self.liveness_after =
                                (self.liveness_after * 2).min(self.world_timeout * 8);
                            run::node_alive(self.node.config(), "world") != Some(false)
                        }
                    };
                    if !alive {
                        return Err(TransportError::Protocol(format!(
                            "the world of run {} is gone",
                            self.run_id
                        )));
                    }
                    self.silent_since = None;
                }
                continue;
            };
            self.silent_since = None;
            self.liveness_after = self.world_timeout;
            let header = *batch.user_header();
            if header.flags & FLAG_STOP != 0 {
                tracing::info!(robot = self.robot, tick = header.tick, "the run is over");
                return Ok(Next::End);
            }
            // A tick ahead is normal after a stop (SIGSTOP): the world went on without it.
            if header.tick < self.next_tick {
                self.drops.wrong_tick += 1;
                return Ok(Next::Skip);
            }
            let tick = header.tick;
            self.next_tick = tick + 1;
            let robot = self.robot as usize;
            let Some(slot) = batch.payload().get(robot) else {
                return Err(TransportError::Protocol(format!(
                    "the perception batch of tick {tick} has no slot for robot {robot}"
                )));
            };
            if slot.expected == 0 {
                // The world does not expect this robot this tick (it was stopped): skip it.
                return Ok(Next::Skip);
            }
            if slot.perception.robot_id != self.robot {
                self.drops.wrong_robot += 1;
                return Ok(Next::Skip);
            }
            if slot.perception.alive == 0 {
                tracing::info!(robot, tick, "the body died");
                return Ok(Next::BodyDead { tick });
            }
            if !self.ticked {
                self.ticked = true;
                tracing::info!(robot, tick, "the first tick");
            }
            return Ok(Next::Tick(TickView {
                sample: batch,
                robot,
                _link: std::marker::PhantomData,
            }));
        }
    }

    /// Sends this robot's command and published pose for `tick`, and answers the doorbell.
    pub fn send(
        &mut self,
        tick: u64,
        command: Command,
        pose: PeerPose,
    ) -> Result<(), TransportError> {
        // For observers only (peers read the poses relayed in the batch): not sent while none
        // subscribes, which saves a loan, a copy and a send per agent per tick.
        if self.ports.pose.dynamic_config().number_of_subscribers() > 0 {
            self.ports
                .pose_out
                .send_copy(PoseMessage {
                    header: WireHeader::new(KIND_POSE, self.tag, tick, self.robot),
                    pose,
                })
                .map_err(iox("publish the pose"))?;
        }
        self.ports
            .command_out
            .send_copy(AgentMessage::command(
                self.tag, tick, self.robot, command, pose,
            ))
            .map_err(iox("send the command"))?;
        self.doorbell.answer(tick);
        Ok(())
    }
}
