//! The world's side of the agent link: it creates the run's services (sized by
//! [`ServiceLimits`]), admits one agent per robot ([`Admission`]), exchanges each tick's
//! perceptions for commands with deadlines, asks its supervisor (the orchestrator) to act on
//! agents, and streams what happens to the recorder on `events`.
//!
//! It knows nothing of the world's physics: the caller fills each robot's perception through a
//! closure, and decides what a lost agent means (the lockstep in `world-server` does).

use crate::body_hub::{BodyHub, BodyJoinDecision, BodyReading};
use crate::doorbell::Doorbell;
use crate::pace::Pacer;
use crate::ports::{
    self, BytesPublisher, BytesSubscriber, CommandListener, CommandSubscriber, PerceptionPublisher,
    ServiceLimits, WorldServices,
};
use crate::remote::{RemoteEndpoints, RemoteGate, RemoteMessage};
use crate::run::{self, iox};
use crate::TransportError;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use proto::faults::{FaultAction, FaultPlan, LostAgent, WaitBound};
use proto::wire::{
    codec, encode_control, join_id, AgentMessage, BodyCommand, BodyReport, ClockReport, Control,
    ControlEnvelope, DropCounts, EventEnvelope, FaultReply, SupervisorEnvelope, TickSlot,
    WireHeader, WorldEvent, FLAG_STOP, KIND_COMMAND, KIND_JOIN, KIND_PERCEPTION, PROTOCOL_VERSION,
};
use proto::{ClockMode, ClockParams, Command, PeerPose, Perception};
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The world's bounded waits besides admission (`HubOptions::connect_timeout`) and the
/// exchange's deadlines, each from its `[faults]` key ([`WaitBound`]); an expired one names its
/// key and value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HubBounds {
    /// A restarted agent's join (`faults.rejoin_timeout_ms`).
    pub rejoin: Duration,
    /// The supervisor's answer to a fault request (`faults.supervisor_timeout_ms`).
    pub supervisor: Duration,
    /// A world that asked to be killed waits this long for it (`faults.kill_world_timeout_ms`).
    pub kill_world: Duration,
    /// The recorder's back-pressure: the wait for room for one event (`faults.recorder_timeout_ms`).
    pub recorder: Duration,
    /// After the end, the wait for the recorder to read everything (`faults.recorder_linger_ms`).
    pub recorder_linger: Duration,
}

impl HubBounds {
    /// The bounds of `plan`.
    pub fn of(plan: &FaultPlan) -> HubBounds {
        HubBounds {
            rejoin: WaitBound::REJOIN.duration(plan),
            supervisor: WaitBound::SUPERVISOR.duration(plan),
            kill_world: WaitBound::KILL_WORLD.duration(plan),
            recorder: WaitBound::RECORDER.duration(plan),
            recorder_linger: WaitBound::RECORDER_LINGER.duration(plan),
        }
    }
}

impl Default for HubBounds {
    fn default() -> HubBounds {
        HubBounds::of(&FaultPlan::default())
    }
}

/// How `bound` names itself on expiry, with the value in force.
fn expired(bound: WaitBound, value: Duration) -> String {
    bound.describe(value.as_millis() as u64)
}

/// Why the hub stopped what it was doing.
#[derive(Debug, thiserror::Error)]
pub enum HubError {
    /// The run was stopped (SIGTERM, Ctrl-C) while the hub waited.
    #[error("stopped")]
    Stopped,
    #[error(transparent)]
    Transport(#[from] TransportError),
}

/// What the world knows of the agent driving one robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AgentId {
    /// Its iceoryx2 node (dead-node detection).
    pub node: u128,
    /// Its command publisher: a command from any other publisher is not this robot's.
    pub command_publisher: u128,
}

/// Who may drive which robot: the secret check, one agent per robot, the robots left to agents
/// started by hand. Pure: no transport, unit-tested on its own.
#[derive(Clone, Debug)]
pub struct Admission {
    /// The secret of the agents the orchestrator starts (`None`: a world started by hand
    /// without one admits any agent).
    secret: Option<u64>,
    /// The secret of agents started by hand, for the `external` robots only.
    external_secret: Option<u64>,
    external: Vec<u32>,
    agents: Vec<Option<AgentId>>,
    /// Which robots may join now (every one during admission, a restarting one later).
    accepting: Vec<bool>,
}

impl Admission {
    pub fn new(
        robots: usize,
        secret: Option<u64>,
        external_secret: Option<u64>,
        external: Vec<u32>,
    ) -> Admission {
        Admission {
            secret,
            external_secret,
            external,
            agents: vec![None; robots],
            accepting: vec![true; robots],
        }
    }

    /// Decides on a join of `robot` showing `secret` from the agent whose node is `node`, sent
    /// from its command publisher `origin`. Accepted, the agent now drives the robot; refused,
    /// the reason says why.
    pub fn decide(
        &mut self,
        robot: u32,
        secret: u64,
        node: u128,
        origin: u128,
    ) -> Result<(), String> {
        let n = self.agents.len();
        let ours = self.secret.is_none_or(|s| s == secret);
        let by_hand = self.external_secret == Some(secret);
        if robot as usize >= n {
            return Err(format!("no robot {robot} in this run (robots are 0..{n})"));
        }
        if !ours && !by_hand {
            return Err("the run's secret does not match".to_string());
        }
        if !ours && !self.external.contains(&robot) {
            return Err(format!(
                "robot {robot} is already driven by another agent (cogswarm started one for it; \
                 only the robots given to `--external` take agents started by hand)"
            ));
        }
        match self.agents[robot as usize] {
            Some(a) if a.node != node => {
                Err(format!("robot {robot} is already driven by another agent"))
            }
            Some(_) => Ok(()),
            None if !self.accepting[robot as usize] => Err(format!(
                "robot {robot} has no body to drive now (its agent is down or gone)"
            )),
            None => {
                self.agents[robot as usize] = Some(AgentId {
                    node,
                    command_publisher: origin,
                });
                Ok(())
            }
        }
    }

    /// The agent driving `robot`, if any.
    pub fn owner(&self, robot: usize) -> Option<AgentId> {
        self.agents.get(robot).copied().flatten()
    }

    /// Forgets the agent of `robot` (it died or was killed).
    pub fn forget(&mut self, robot: usize) {
        self.agents[robot] = None;
    }

    /// How many robots have an agent.
    pub fn joined(&self) -> usize {
        self.agents.iter().filter(|a| a.is_some()).count()
    }

    /// Lets `robot` (alone) join from now on, or no robot at all with `None`.
    pub fn accept_only(&mut self, robot: Option<usize>) {
        for (i, accepting) in self.accepting.iter_mut().enumerate() {
            *accepting = Some(i) == robot;
        }
    }
}

/// The events the world streams to its recorder (`events`), shareable between the hub and the
/// lockstep's tick sink.
pub struct EventsOut {
    publisher: BytesPublisher,
    tag: u64,
    /// Set by the publisher's back-pressure handler when the recorder left no room for
    /// [`HubBounds::recorder`].
    recorder_expired: Arc<AtomicBool>,
    recorder_bound: Duration,
}

impl EventsOut {
    pub fn publish(&self, event: WorldEvent) -> Result<(), TransportError> {
        let envelope = EventEnvelope {
            protocol: PROTOCOL_VERSION,
            run_tag: self.tag,
            event,
        };
        ports::send_bytes(&self.publisher, &codec::encode(&envelope)).map_err(|e| {
            if self.recorder_expired.load(Ordering::SeqCst) {
                TransportError::Protocol(format!(
                    "the recorder took no event for {} ms (its back-pressure bound, {})",
                    self.recorder_bound.as_millis(),
                    expired(WaitBound::RECORDER, self.recorder_bound)
                ))
            } else {
                e
            }
        })
    }
}

/// How a world hub is set up.
pub struct HubOptions {
    pub run_id: String,
    pub robots: usize,
    /// The scenario each accepted agent builds its brain from.
    pub scenario_toml: String,
    pub secret: Option<u64>,
    pub external_secret: Option<u64>,
    pub external: Vec<u32>,
    /// How long to wait for a robot's command before checking that its agent lives.
    pub deadline: Duration,
    /// A live agent silent for this long is declared hung.
    pub hang: Duration,
    /// Admission's bound: how long to wait for every agent, the recorder and the supervisor
    /// to connect (`faults.admission_timeout_ms`).
    pub connect_timeout: Duration,
    /// The other waits' bounds.
    pub bounds: HubBounds,
    /// Whether a recorder (and supervisor) takes part: without one the world starts at once.
    pub supervised: bool,
    /// Whether the run needs the supervisor connected before tick 0 (it injects faults).
    pub needs_supervisor: bool,
    /// Set by a signal handler: every wait ends with [`HubError::Stopped`].
    pub stop: Arc<AtomicBool>,
    /// Robots whose bodies come through bridges (`bridge.robots`): their bridges join before
    /// tick 0 like the agents.
    pub bridged: Vec<u32>,
    /// The lockstep, or the real-time clock (`[clock]`).
    pub clock: ClockParams,
    /// Robots whose agents run on other hosts and join over Zenoh ([`crate::remote`]), with
    /// the endpoints the world listens on. They join with `external_secret`.
    pub remote: Option<RemoteHubOptions>,
}

/// The remote agents of a run: which robots, and where the world listens for them.
#[derive(Clone, Debug)]
pub struct RemoteHubOptions {
    pub robots: Vec<u32>,
    pub endpoints: RemoteEndpoints,
}

/// The world's side of a run's services.
pub struct WorldHub {
    options: HubOptions,
    tag: u64,
    services: WorldServices,
    doorbell: Doorbell,
    admission: Admission,
    drops: DropCounts,
    join_tick: u64,
    request_id: u64,
    perception_out: PerceptionPublisher,
    command_in: CommandInbox,
    command_listener: CommandListener,
    control_out: BytesPublisher,
    events: Rc<EventsOut>,
    supervisor_in: BytesSubscriber,
    /// The bridges, in a run with bridged robots.
    bodies: Option<BodyHub>,
    /// Poses the bridges reported before the first tick asked for them.
    pending_poses: Vec<BodyReading>,
    body_joins: Vec<BodyJoinDecision>,
    /// The real-time clock, in a real-time run.
    pacer: Option<Pacer>,
    /// Real-time runs: each robot's last command and pose (a late robot keeps them), and since
    /// when it has been late.
    held: Vec<Option<(Command, PeerPose)>>,
    late_since: Vec<Option<Instant>>,
    /// The remote agents' Zenoh gate, in a run with remote robots, and its buffers.
    remote: Option<RemoteGate>,
    remote_in: Vec<RemoteMessage>,
    remote_perceptions: Vec<Perception>,
    // Last: the node outlives every port and service of it.
    node: Node<ipc::Service>,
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

impl WorldHub {
    /// Creates the run's node, services and doorbell. A second world with a run id already in
    /// use fails at its first service, before it touches anything of the running one.
    pub fn create(options: HubOptions) -> Result<WorldHub, TransportError> {
        let run_id = options.run_id.clone();
        let config = run::run_config(&run_id)?;
        let node = run::create_node(&config, "world")?;
        let limits = ServiceLimits::for_robots(options.robots)
            .with_bridges(options.bridged.len())
            .with_scenario_bytes(options.scenario_toml.len());
        let perception = ports::create_perception(&node, &run_id, &limits)?;
        // Once the run's first service is ours: a second world of this run id failed above and
        // cannot take the doorbell of this one.
        let doorbell = Doorbell::create(&run_id, options.robots)?;
        let services = ports::create_rest(&node, &run_id, limits, perception)?;
        // At once: an agent's join sent before the world subscribes would be lost.
        let command_in = CommandInbox {
            shards: services
                .command
                .iter()
                .map(|shard| {
                    shard
                        .subscriber_builder()
                        .create()
                        .map_err(iox("command subscriber"))
                })
                .collect::<Result<_, _>>()?,
            next: 0,
            robots: options.robots,
        };
        let command_listener = services
            .command_event
            .listener_builder()
            .create()
            .map_err(iox("command listener"))?;
        let perception_out = services
            .perception
            .publisher_builder()
            .initial_max_slice_len(options.robots)
            .create()
            .map_err(iox("perception publisher"))?;
        let control_out = ports::fixed_bytes_publisher(
            &services.control,
            limits.control_message_bytes,
            "control publisher",
        )?;
        // No overflow (the world waits for a slow recorder rather than lose a record), but no
        // wait without an end: past the recorder's bound a send fails.
        let recorder_expired = Arc::new(AtomicBool::new(false));
        let events_publisher = {
            let expired = recorder_expired.clone();
            let bound = options.bounds.recorder;
            services
                .events
                .publisher_builder()
                .initial_max_slice_len(limits.event_message_bytes)
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .set_backpressure_handler(move |info: &BackpressureInfo| {
                    if info.elapsed_time >= bound {
                        expired.store(true, Ordering::SeqCst);
                        BackpressureAction::DiscardDataAndFail
                    } else {
                        BackpressureAction::Retry
                    }
                })
                .create()
                .map_err(iox("events publisher"))?
        };
        let events = Rc::new(EventsOut {
            publisher: events_publisher,
            tag: run::run_tag(&run_id),
            recorder_expired,
            recorder_bound: options.bounds.recorder,
        });
        let supervisor_in = services
            .supervisor
            .subscriber_builder()
            .create()
            .map_err(iox("supervisor subscriber"))?;
        let admission = Admission::new(
            options.robots,
            options.secret,
            options.external_secret,
            options.external.clone(),
        );
        let bodies = if options.bridged.is_empty() {
            None
        } else {
            Some(BodyHub::create(
                &node,
                &run_id,
                &limits,
                &options.bridged,
                options.secret,
                options.external_secret,
            )?)
        };
        let pacer = (options.clock.mode == ClockMode::Realtime).then(|| Pacer::new(&options.clock));
        let remote = match &options.remote {
            Some(r) => Some(RemoteGate::open(
                &run_id,
                options.robots,
                &r.robots,
                &r.endpoints,
                options.external_secret.ok_or_else(|| {
                    TransportError::Protocol(
                        "remote robots need the secret their agents join with (the \
                         external secret)"
                            .into(),
                    )
                })?,
            )?),
            None => None,
        };
        Ok(WorldHub {
            tag: run::run_tag(&run_id),
            services,
            doorbell,
            admission,
            drops: DropCounts::default(),
            join_tick: 0,
            request_id: 0,
            perception_out,
            command_in,
            command_listener,
            control_out,
            events,
            supervisor_in,
            bodies,
            pending_poses: Vec::new(),
            body_joins: Vec::new(),
            pacer,
            held: vec![None; options.robots],
            late_since: vec![None; options.robots],
            remote,
            remote_in: Vec::new(),
            remote_perceptions: Vec::new(),
            options,
            node,
        })
    }

    /// The events stream, for the lockstep's tick sink.
    pub fn events(&self) -> Rc<EventsOut> {
        self.events.clone()
    }

    /// What the hub dropped so far.
    pub fn drops(&self) -> &DropCounts {
        &self.drops
    }

    pub fn options(&self) -> &HubOptions {
        &self.options
    }

    fn stopped(&self) -> bool {
        self.options.stop.load(Ordering::SeqCst)
    }

    fn publish_control(&self, control: Control) -> Result<(), TransportError> {
        let envelope = ControlEnvelope {
            protocol: PROTOCOL_VERSION,
            run_tag: self.tag,
            control,
        };
        ports::send_bytes(&self.control_out, &encode_control(&envelope))
    }

    /// Answers a join: accepted when the robot may join now, with the right secret, and is not
    /// driven by another agent.
    fn answer_join(&mut self, message: &AgentMessage, origin: u128) -> Result<(), TransportError> {
        let robot = message.header.robot_id;
        let node = join_id(message.node_id);
        // A remote robot joins over Zenoh only, a local one over iceoryx2 only.
        if self.is_remote(robot as usize) {
            self.drops.wrong_robot += 1;
            return Ok(());
        }
        let answered = match self.admission.decide(robot, message.secret, node, origin) {
            Err(reason) => {
                tracing::warn!(robot, %reason, "join refused");
                self.publish_control(Control::JoinRefused {
                    robot,
                    node: message.node_id,
                    reason: reason.clone(),
                })?;
                self.events.publish(WorldEvent::Refused { robot, reason })
            }
            Ok(()) => self.publish_control(Control::JoinAccepted {
                robot,
                node: message.node_id,
                tick: self.join_tick,
                scenario_toml: self.options.scenario_toml.clone(),
            }),
        };
        // The agents of this robot sleep on its join word, not on the others' answers.
        self.doorbell.answered_join(robot);
        answered
    }

    /// Whether the agent of `robot` is remote (joins and steps over Zenoh).
    fn is_remote(&self, robot: usize) -> bool {
        self.remote.as_ref().is_some_and(|g| g.is_remote(robot))
    }

    /// Answers a remote agent's join over Zenoh, as [`WorldHub::answer_join`] does a local one's.
    fn answer_remote_join(&mut self, m: &RemoteMessage) -> Result<(), TransportError> {
        let robot = m.message.header.robot_id;
        if !self.is_remote(robot as usize) {
            self.drops.wrong_robot += 1;
            return Ok(());
        }
        let gate = self.remote.as_mut().expect("a remote robot has a gate");
        // A join is taken from a live agent only: one replayed from a dead agent admits nobody
        // (the agent asks again every 200 ms, by when its token has come).
        if !gate.alive(m.node) {
            return Ok(());
        }
        // A sealed join proves the secret the remote robots join with; an unsealed one is from
        // an agent holding another secret.
        let decision = if m.sealed {
            self.admission.decide(
                robot,
                self.options.external_secret.unwrap_or(0),
                m.node,
                m.node,
            )
        } else {
            Err("the run's secret does not match (the join's seal)".to_string())
        };
        match decision {
            Ok(()) => gate.answer_join(
                robot,
                m.node,
                Ok((self.join_tick, &self.options.scenario_toml)),
            ),
            Err(reason) => {
                tracing::warn!(robot, %reason, "remote join refused");
                gate.answer_join(robot, m.node, Err(&reason))?;
                self.events.publish(WorldEvent::Refused { robot, reason })
            }
        }
    }

    /// Takes the remote agents' messages: joins are answered, commands of `tick` for expected
    /// robots go into `commands` and `poses` (returns how many); anything else is dropped and
    /// counted.
    fn receive_remote(
        &mut self,
        tick: Option<u64>,
        expected: &[bool],
        commands: &mut [Option<Command>],
        poses: &mut [PeerPose],
    ) -> Result<usize, TransportError> {
        let Some(gate) = self.remote.as_mut() else {
            return Ok(0);
        };
        let mut messages = std::mem::take(&mut self.remote_in);
        gate.receive(&mut messages, &mut self.drops);
        let mut filled = 0;
        for m in messages.drain(..) {
            let header = m.message.header;
            if header.kind == KIND_JOIN && header.protocol == PROTOCOL_VERSION {
                if self.drops.admit(&header, self.tag, KIND_JOIN) {
                    self.answer_remote_join(&m)?;
                }
                continue;
            }
            if !self.drops.admit(&header, self.tag, KIND_COMMAND) {
                continue;
            }
            if tick != Some(header.tick) || tick != Some(m.message.command.tick) {
                self.drops.wrong_tick += 1;
                continue;
            }
            if self.accept_command(&m.message, m.node, true, expected, commands, poses) {
                filled += 1;
            }
        }
        self.remote_in = messages;
        Ok(filled)
    }

    /// Takes a command of this tick from the agent `origin` if it drives the robot it names, over
    /// that robot's transport (`remote`: Zenoh, else iceoryx2), and that robot's command is still
    /// awaited; returns whether it was taken.
    fn accept_command(
        &mut self,
        message: &AgentMessage,
        origin: u128,
        remote: bool,
        expected: &[bool],
        commands: &mut [Option<Command>],
        poses: &mut [PeerPose],
    ) -> bool {
        let robot = message.header.robot_id as usize;
        if self.is_remote(robot) != remote
            || self
                .admission
                .owner(robot)
                .is_none_or(|a| a.command_publisher != origin)
            || message.command.robot_id as usize != robot
            || message.pose.robot_id as usize != robot
        {
            self.drops.wrong_robot += 1;
            return false;
        }
        if commands[robot].is_some() || !expected[robot] {
            return false;
        }
        commands[robot] = Some(message.command);
        poses[robot] = message.pose;
        if self.pacer.is_some() {
            self.held[robot] = Some((message.command, message.pose));
            self.late_since[robot] = None;
        }
        true
    }

    /// Takes the bridges' messages: answers their joins, keeps their poses in `poses`.
    fn poll_bodies(&mut self, poses: &mut Vec<BodyReading>) -> Result<(), TransportError> {
        let Some(bodies) = self.bodies.as_mut() else {
            return Ok(());
        };
        bodies.receive(
            self.node.config(),
            poses,
            &mut self.body_joins,
            &mut self.drops,
        )?;
        for join in std::mem::take(&mut self.body_joins) {
            match join.decision {
                Ok(()) => self.publish_control(Control::BodyAccepted {
                    robot: join.robot,
                    node: join.node,
                    tick: self.join_tick,
                    scenario_toml: self.options.scenario_toml.clone(),
                })?,
                Err(reason) => {
                    self.publish_control(Control::JoinRefused {
                        robot: join.robot,
                        node: join.node,
                        reason: reason.clone(),
                    })?;
                    self.events.publish(WorldEvent::Refused {
                        robot: join.robot,
                        reason,
                    })?;
                }
            }
        }
        Ok(())
    }

    /// The start of `tick`: in a real-time run, waits for its slot (an overrun is counted).
    pub fn begin_tick(&mut self, tick: u64) {
        if let Some(pacer) = self.pacer.as_mut() {
            pacer.begin(tick);
        }
    }

    /// What the bridges reported since the last call (the oldest first), their joins answered
    /// on the way.
    pub fn receive_bodies(&mut self, poses: &mut Vec<BodyReading>) -> Result<(), TransportError> {
        poses.append(&mut self.pending_poses);
        self.poll_bodies(poses)
    }

    /// Sends an external body's command of a tick to its bridge.
    pub fn send_body_command(&self, command: BodyCommand) -> Result<(), TransportError> {
        match &self.bodies {
            Some(bodies) => bodies.send(command),
            None => Ok(()),
        }
    }

    /// Receives pending joins (anything else is dropped and counted).
    fn receive_joins(&mut self) -> Result<(), TransportError> {
        while let Some((message, origin)) = self
            .command_in
            .receive(&mut self.drops)
            .map_err(iox("receive a join"))?
        {
            if message.header.kind == KIND_COMMAND && message.header.protocol == PROTOCOL_VERSION {
                self.drops.wrong_tick += 1;
                continue;
            }
            if self.drops.admit(&message.header, self.tag, KIND_JOIN) {
                self.answer_join(&message, origin)?;
            }
        }
        self.receive_remote(None, &[], &mut [], &mut [])?;
        Ok(())
    }

    /// Admission: one agent per robot, every port connected, the recorder listening (and, for a
    /// run that injects faults, the supervisor). Joins are answered during the run too: a second
    /// claim of a robot is refused.
    pub fn admit(&mut self) -> Result<(), HubError> {
        let n = self.options.robots;
        let started = Instant::now();
        tracing::info!(run_id = %self.options.run_id, robots = n, "waiting for agents");
        loop {
            if self.stopped() {
                return Err(HubError::Stopped);
            }
            self.receive_joins()?;
            let mut poses = std::mem::take(&mut self.pending_poses);
            self.poll_bodies(&mut poses)?;
            // Before tick 0 only the newest poses matter.
            let keep = 4 * self.options.bridged.len();
            if poses.len() > keep {
                poses.drain(..poses.len() - keep);
            }
            self.pending_poses = poses;
            let bridges = self.bodies.as_ref().is_none_or(BodyHub::all_joined);
            let joined = self.admission.joined();
            let local = n - self.remote.as_ref().map_or(0, |g| g.robots().len());
            let connected = self
                .services
                .perception
                .dynamic_config()
                .number_of_subscribers()
                >= local;
            let supervised = self.options.supervised;
            let recorder = !supervised
                || self
                    .services
                    .events
                    .dynamic_config()
                    .number_of_subscribers()
                    >= 1;
            let supervisor_ready = !supervised
                || !self.options.needs_supervisor
                || self
                    .services
                    .supervisor
                    .dynamic_config()
                    .number_of_publishers()
                    >= 1;
            if joined == n && connected && recorder && supervisor_ready && bridges {
                break;
            }
            if started.elapsed() > self.options.connect_timeout {
                let missing_bridges = self
                    .bodies
                    .as_ref()
                    .map(BodyHub::missing)
                    .unwrap_or_default();
                let reason = format!(
                    "after {} s (the admission bound, {}) only {joined} of {n} agents joined \
                     (recorder connected: {recorder}, supervisor connected: {supervisor_ready}{})",
                    self.options.connect_timeout.as_secs_f64(),
                    expired(WaitBound::ADMISSION, self.options.connect_timeout),
                    if missing_bridges.is_empty() {
                        String::new()
                    } else {
                        format!(", no bridge yet for robots {missing_bridges:?}")
                    }
                );
                let _ = self.events.publish(WorldEvent::Failed {
                    reason: reason.clone(),
                });
                return Err(TransportError::Protocol(reason).into());
            }
            let _ = self
                .command_listener
                .timed_wait(|_| {}, Duration::from_millis(5));
        }
        self.admission.accept_only(None);
        self.events
            .publish(WorldEvent::Started { robots: n as u32 })?;
        tracing::info!(
            seconds = started.elapsed().as_secs_f64(),
            run_id = %self.options.run_id,
            "every agent joined"
        );
        Ok(())
    }

    /// Asks the supervisor to act and waits for its answer.
    pub fn ask(&mut self, tick: u64, action: FaultAction) -> Result<FaultReply, HubError> {
        self.request_id += 1;
        let id = self.request_id;
        self.events
            .publish(WorldEvent::FaultRequest { id, tick, action })?;
        let bound = self.options.bounds.supervisor;
        let until = Instant::now() + bound;
        loop {
            while let Some(sample) = self
                .supervisor_in
                .receive()
                .map_err(iox("receive from the supervisor"))?
            {
                match codec::decode::<SupervisorEnvelope>(sample.payload()) {
                    Ok(e) if e.protocol != PROTOCOL_VERSION => self.drops.wrong_protocol += 1,
                    Ok(e) if e.run_tag != self.tag => self.drops.wrong_run += 1,
                    Ok(e) if Some(e.secret) != self.options.secret => {
                        tracing::warn!("a supervisor message without the run's secret dropped");
                        self.drops.wrong_robot += 1;
                    }
                    Ok(e) if e.reply.id == id => return Ok(e.reply),
                    Ok(_) => self.drops.wrong_tick += 1,
                    Err(_) => self.drops.malformed += 1,
                }
            }
            if self.stopped() {
                return Err(HubError::Stopped);
            }
            if Instant::now() > until {
                return Err(TransportError::Protocol(format!(
                    "the supervisor did not answer the request {action:?} of tick {tick} within \
                     {} ms ({})",
                    bound.as_millis(),
                    expired(WaitBound::SUPERVISOR, bound)
                ))
                .into());
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    /// Waits until the node of the agent of `robot` is no longer alive (its resources cleaned);
    /// returns whether it is gone. The robot's agent is forgotten either way.
    pub fn confirm_gone(&mut self, robot: usize, within: Duration) -> bool {
        let Some(agent) = self.admission.owner(robot) else {
            return true;
        };
        let until = Instant::now() + within;
        let gone = loop {
            if let Some(gate) = self.remote.as_mut().filter(|g| g.is_remote(robot)) {
                if !gate.alive(agent.node) {
                    break true;
                }
            } else if let Some(alive) = run::live_nodes(self.node.config()) {
                if !alive.contains(&agent.node) {
                    break true;
                }
            }
            if Instant::now() > until {
                break false;
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        self.admission.forget(robot);
        gone
    }

    /// Waits, the clock paused, until a new agent of `robot` joined (at most the rejoin bound,
    /// [`HubBounds::rejoin`]); returns whether one did.
    pub fn wait_join(&mut self, robot: usize, tick: u64) -> Result<bool, HubError> {
        self.admission.accept_only(Some(robot));
        self.join_tick = tick;
        let bound = self.options.bounds.rejoin;
        let until = Instant::now() + bound;
        let joined = loop {
            if let Err(e) = self.receive_joins() {
                self.admission.accept_only(None);
                return Err(e.into());
            }
            if self.admission.owner(robot).is_some() {
                break true;
            }
            if self.stopped() {
                self.admission.accept_only(None);
                return Err(HubError::Stopped);
            }
            if Instant::now() > until {
                tracing::warn!(
                    robot,
                    tick,
                    "the restarted agent did not join within {} ms ({})",
                    bound.as_millis(),
                    expired(WaitBound::REJOIN, bound)
                );
                break false;
            }
            let _ = self
                .command_listener
                .timed_wait(|_| {}, Duration::from_millis(5));
        };
        self.admission.accept_only(None);
        Ok(joined)
    }

    /// Asks the supervisor to kill this world (the fault plan's `kill_world`) and waits for it;
    /// returns only if nobody did.
    pub fn await_own_death(&mut self, tick: u64) -> TransportError {
        tracing::warn!(tick, "the fault plan kills the world now");
        self.request_id += 1;
        if let Err(e) = self.events.publish(WorldEvent::FaultRequest {
            id: self.request_id,
            tick,
            action: FaultAction::KillWorld,
        }) {
            return e;
        }
        let bound = self.options.bounds.kill_world;
        let until = Instant::now() + bound;
        while Instant::now() < until && !self.stopped() {
            std::thread::sleep(Duration::from_millis(10));
        }
        TransportError::Protocol(format!(
            "the supervisor did not kill the world at tick {tick} within {} ms ({})",
            bound.as_millis(),
            expired(WaitBound::KILL_WORLD, bound)
        ))
    }

    /// One tick's exchange: sends every robot's perception (filled by `perceive`) with the poses
    /// the robots published for the previous tick, then gathers the command and published pose of
    /// every `expected` robot into `commands` and `poses`. An agent that misses the deadline is
    /// checked: dead, or alive but silent past the hang bound (then killed through the
    /// supervisor), it is given up and listed in `lost`.
    #[allow(clippy::too_many_arguments)]
    pub fn exchange(
        &mut self,
        tick: u64,
        expected: &mut [bool],
        mut perceive: impl FnMut(usize, &mut Perception),
        goal_types: u32,
        published: &[PeerPose],
        commands: &mut [Option<Command>],
        poses: &mut [PeerPose],
        lost: &mut Vec<LostAgent>,
    ) -> Result<(), HubError> {
        let n = self.options.robots;
        let mut missing = expected.iter().filter(|&&e| e).count();
        let mut remote_missing = match &self.remote {
            Some(gate) => gate
                .robots()
                .iter()
                .filter(|&&k| expected[k as usize])
                .count(),
            None => 0,
        };
        let mut batch = self
            .perception_out
            .loan_slice_uninit(n)
            .map_err(iox("loan a perception batch"))?;
        *batch.user_header_mut() = WireHeader::new(KIND_PERCEPTION, self.tag, tick, u32::MAX);
        // Armed before the batch goes out: an agent may take it before the ring. Remote agents
        // answer over Zenoh, not on the doorbell.
        self.doorbell.arm(tick, missing - remote_missing);
        let batch = batch.write_from_fn(|i| {
            let mut perception = Perception::empty(i as u32, goal_types);
            perceive(i, &mut perception);
            TickSlot {
                perception,
                published_pose: published[i],
                expected: u32::from(expected[i]),
                _pad: 0,
            }
        });
        if let Some(gate) = &self.remote {
            // The remote robots' perceptions, sent over Zenoh once the local batch is out: those
            // expected, and a body's death once.
            self.remote_perceptions.clear();
            for &k in gate.robots() {
                let slot = &batch.payload()[k as usize];
                if expected[k as usize]
                    || (slot.perception.alive == 0 && self.admission.owner(k as usize).is_some())
                {
                    self.remote_perceptions.push(slot.perception);
                }
            }
        }
        batch.send().map_err(iox("send the perceptions"))?;
        self.doorbell.ring();
        if let Some(gate) = self.remote.as_mut() {
            for perception in &self.remote_perceptions {
                gate.send_tick(perception, published)?;
            }
        }

        commands.iter_mut().for_each(|c| *c = None);
        poses.iter_mut().for_each(|p| *p = PeerPose::default());
        let deadline = self.options.deadline;
        let hang = self.options.hang;
        let tick_started = Instant::now();
        let window_end = self.pacer.as_ref().map(|p| p.window_end(tick));
        let mut next_check = deadline;
        let mut poll = Duration::from_micros(50);
        while missing > 0 {
            while let Some((message, origin)) = self
                .command_in
                .receive(&mut self.drops)
                .map_err(iox("receive a command"))?
            {
                if message.header.kind == KIND_JOIN && message.header.protocol == PROTOCOL_VERSION {
                    if self.drops.admit(&message.header, self.tag, KIND_JOIN) {
                        self.answer_join(&message, origin)?;
                    }
                    continue;
                }
                if !self.drops.admit(&message.header, self.tag, KIND_COMMAND) {
                    continue;
                }
                if message.header.tick != tick || message.command.tick != tick {
                    self.drops.wrong_tick += 1;
                    continue;
                }
                if self.accept_command(&message, origin, false, expected, commands, poses) {
                    missing -= 1;
                }
            }
            // Drained every round, awaited or not: a full queue would block Zenoh's receiver.
            if self.remote.is_some() {
                let got = self.receive_remote(Some(tick), expected, commands, poses)?;
                missing -= got;
                remote_missing -= got;
            }
            if missing == 0 {
                break;
            }
            if window_end.is_some_and(|end| Instant::now() >= end) {
                self.close_window(tick, tick_started, expected, commands, poses, lost)?;
                break;
            }
            let waited = tick_started.elapsed();
            if waited >= next_check {
                // A missed deadline: is the agent dead (a crash) or silent (a stall)?
                let alive = run::live_nodes(self.node.config());
                for robot in 0..n {
                    if !expected[robot] || commands[robot].is_some() {
                        continue;
                    }
                    let dead = self.agent_dead(robot, alive.as_deref());
                    let stalled = !dead && waited >= hang;
                    if !dead && !stalled {
                        continue;
                    }
                    if self.is_remote(robot) {
                        remote_missing -= 1;
                    }
                    self.give_up(robot, tick, dead, stalled, tick_started, expected, lost)?;
                    missing -= 1;
                }
                next_check = tick_started.elapsed() + deadline;
                continue;
            }
            let to_window = window_end.map_or(Duration::MAX, |end| {
                end.saturating_duration_since(Instant::now())
            });
            let wait = (next_check - waited).min(deadline).min(to_window);
            if self.doorbell.awaited(tick) != 0 {
                self.doorbell.wait_answers(tick, wait);
            } else if remote_missing > 0 && missing == remote_missing {
                // Only remote agents are still awaited: wait for their commands over Zenoh.
                if let Some(gate) = self.remote.as_mut() {
                    gate.wait(wait, &mut self.drops);
                }
            } else {
                // Every awaited agent said it answered, yet a command is missing (it was dropped
                // as invalid, or someone else answered): poll, backing off, until the deadline's
                // check.
                std::thread::sleep(poll.min(to_window));
                poll = (poll * 2).min(Duration::from_millis(2));
            }
        }
        Ok(())
    }

    /// Gives up the agent of `robot` at `tick`: dead, or alive but silent past the hang bound
    /// (`stalled`: then killed through the supervisor when there is one). Its robot is no longer
    /// expected and goes into `lost`.
    #[allow(clippy::too_many_arguments)]
    fn give_up(
        &mut self,
        robot: usize,
        tick: u64,
        dead: bool,
        stalled: bool,
        tick_started: Instant,
        expected: &mut [bool],
        lost: &mut Vec<LostAgent>,
    ) -> Result<(), HubError> {
        tracing::warn!(
            robot,
            tick,
            dead,
            waited_ms = tick_started.elapsed().as_secs_f64() * 1e3,
            "agent lost"
        );
        if stalled && self.options.supervised {
            let reply = self.ask(
                tick,
                FaultAction::KillAgent {
                    robot: robot as u32,
                },
            )?;
            if let Some(e) = reply.error {
                tracing::warn!(robot, %e, "the supervisor could not kill the hung agent");
            }
            self.confirm_gone(robot, self.options.deadline);
        }
        self.admission.forget(robot);
        self.held[robot] = None;
        self.late_since[robot] = None;
        expected[robot] = false;
        // Its answer will not come: the others' last one wakes the world.
        if !self.is_remote(robot) {
            self.doorbell.answer(tick);
        }
        lost.push(LostAgent {
            robot: robot as u32,
            stalled,
            detection_ms: tick_started.elapsed().as_secs_f64() * 1e3,
        });
        Ok(())
    }

    /// Whether the agent of `robot` is gone: none drives it, or its node is not among the
    /// `alive` (unknown when the nodes could not be listed: then not dead).
    fn agent_dead(&mut self, robot: usize, alive: Option<&[u128]>) -> bool {
        if let Some(gate) = self.remote.as_mut().filter(|g| g.is_remote(robot)) {
            return self
                .admission
                .owner(robot)
                .is_none_or(|agent| !gate.alive(agent.node));
        }
        match (self.admission.owner(robot), alive) {
            (None, _) => true,
            (Some(agent), Some(alive)) => !alive.contains(&agent.node),
            (Some(_), None) => false,
        }
    }

    /// The end of a real-time tick's window: each robot still without a command is dead (given
    /// up), late past the hang bound (given up as stalled), or late: it keeps its previous
    /// command and pose, counted.
    fn close_window(
        &mut self,
        tick: u64,
        tick_started: Instant,
        expected: &mut [bool],
        commands: &mut [Option<Command>],
        poses: &mut [PeerPose],
        lost: &mut Vec<LostAgent>,
    ) -> Result<(), HubError> {
        let alive = run::live_nodes(self.node.config());
        for robot in 0..self.options.robots {
            if !expected[robot] || commands[robot].is_some() {
                continue;
            }
            let dead = self.agent_dead(robot, alive.as_deref());
            let since = *self.late_since[robot].get_or_insert(tick_started);
            let stalled = !dead && since.elapsed() >= self.options.hang;
            if dead || stalled {
                self.give_up(robot, tick, dead, stalled, tick_started, expected, lost)?;
                continue;
            }
            if let Some(pacer) = self.pacer.as_mut() {
                pacer.late(robot);
            }
            if let Some((command, pose)) = self.held[robot] {
                commands[robot] = Some(command);
                poses[robot] = pose;
            }
        }
        Ok(())
    }

    /// How the clock kept time so far.
    pub fn clock_report(&self) -> ClockReport {
        match &self.pacer {
            Some(pacer) => pacer.report().clone(),
            None => ClockReport {
                mode: ClockMode::Lockstep.name().to_string(),
                tick_ms: self.options.clock.tick_ms,
                ..ClockReport::default()
            },
        }
    }

    /// Tells every agent the run is over (a batch flagged STOP, after `ticks_done` ticks).
    pub fn stop_agents(&mut self, ticks_done: u64, goal_types: u32) -> Result<(), TransportError> {
        let mut batch = self
            .perception_out
            .loan_slice_uninit(0)
            .map_err(iox("loan the stop message"))?;
        let mut header = WireHeader::new(KIND_PERCEPTION, self.tag, ticks_done, u32::MAX);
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
        if let Some(gate) = self.remote.as_mut() {
            gate.send_end(ticks_done)?;
        }
        if let Some(bodies) = &self.bodies {
            bodies.stop(ticks_done)?;
        }
        Ok(())
    }

    /// Tells the recorder how the run ended, then stays until it has read everything (it lets
    /// go of its subscription then), or it could find the memory gone with the world.
    pub fn finish(
        &mut self,
        ticks: u64,
        complete: bool,
        bodies: Vec<BodyReport>,
    ) -> Result<(), TransportError> {
        if self.drops.total() > 0 {
            tracing::warn!(drops = ?self.drops, "messages dropped");
        }
        self.events.publish(WorldEvent::Finished {
            ticks,
            complete,
            dropped: self.drops.clone(),
            clock: self.clock_report(),
            bodies,
        })?;
        tracing::info!(ticks, complete, "run finished");
        let until = Instant::now() + self.options.bounds.recorder_linger;
        while self.options.supervised
            && !self.stopped()
            && self
                .services
                .events
                .dynamic_config()
                .number_of_subscribers()
                > 0
            && Instant::now() < until
        {
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn admission_takes_one_agent_per_robot_with_the_secret() {
        let mut a = Admission::new(3, Some(7), None, vec![]);
        assert!(a.decide(0, 7, 100, 1).is_ok());
        // The same agent asking again is still accepted (a retried join).
        assert!(a.decide(0, 7, 100, 1).is_ok());
        let second = a.decide(0, 7, 200, 2).unwrap_err();
        assert!(second.contains("already driven"), "{second}");
        let secret = a.decide(1, 8, 300, 3).unwrap_err();
        assert!(secret.contains("secret does not match"), "{secret}");
        let range = a.decide(3, 7, 400, 4).unwrap_err();
        assert!(range.contains("no robot 3"), "{range}");
        assert_eq!(a.joined(), 1);
        assert_eq!(
            a.owner(0),
            Some(AgentId {
                node: 100,
                command_publisher: 1
            })
        );
    }

    #[test]
    fn agents_started_by_hand_take_only_the_external_robots() {
        let mut a = Admission::new(3, Some(7), Some(9), vec![2]);
        let taken = a.decide(1, 9, 100, 1).unwrap_err();
        assert!(taken.contains("--external"), "{taken}");
        assert!(a.decide(2, 9, 100, 1).is_ok());
        // A world without a secret admits anyone.
        let mut open = Admission::new(1, None, None, vec![]);
        assert!(open.decide(0, 12345, 1, 1).is_ok());
    }

    #[test]
    fn after_admission_only_a_restarting_robot_may_join() {
        let mut a = Admission::new(2, Some(7), None, vec![]);
        assert!(a.decide(0, 7, 100, 1).is_ok());
        assert!(a.decide(1, 7, 101, 2).is_ok());
        a.accept_only(None);
        a.forget(1);
        let down = a.decide(1, 7, 102, 3).unwrap_err();
        assert!(down.contains("no body to drive now"), "{down}");
        a.accept_only(Some(1));
        assert!(a.decide(1, 7, 102, 3).is_ok());
        assert_eq!(a.owner(1).map(|o| o.node), Some(102));
    }
}
