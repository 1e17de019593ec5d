//! The world's side of a run: it creates the run's services (sized by [`ServiceLimits`]),
//! admits one agent per robot ([`Admission`]) and exchanges each tick's perceptions for
//! commands over the run's routes to agents ([`crate::exchange`]: the local agents over
//! iceoryx2, [`crate::local`], and the agent hosts' relays over Zenoh, [`crate::hosts`]),
//! carries the bridges' bodies ([`crate::body_hub`]), asks its supervisor (the orchestrator) to
//! act on agents, and streams what happens to the recorder on `events`.
//!
//! It knows nothing of the world's physics: the caller fills each robot's perception through a
//! closure, and decides what a lost agent means (the lockstep in `world-server` does).

use crate::body_hub::{BodyHub, BodyJoinDecision, BodyReading};
use crate::doorbell::Doorbell;
use crate::exchange::{Exchange, ExchangeOptions, Route};
use crate::hosts::{HostGate, HostGateOptions};
use crate::local::{ControlOut, LocalAgents};
use crate::ports::{
    self, BytesPublisher, BytesService, BytesSubscriber, PoseService, ServiceLimits, WorldServices,
};
use crate::remote::RemoteEndpoints;
use crate::run::{self, iox};
use crate::TransportError;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use proto::faults::{FaultAction, FaultPlan, LostAgent, WaitBound};
use proto::wire::{
    codec, BodyCommand, BodyReport, ClockReport, Control, DropCounts, EventEnvelope, FaultReply,
    SupervisorEnvelope, WorldCpu, WorldEvent, PROTOCOL_VERSION,
};
use proto::{Command, PeerPose, Perception};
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

/// How a world hub is set up: its exchange's options, and what the hub adds around them.
pub struct HubOptions {
    pub run_id: String,
    /// The population, the admission's rules and the exchange's deadlines and clock (the tag is
    /// the run id's).
    pub exchange: ExchangeOptions,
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
    /// Robots whose agents run on other hosts and join through their host's relay over Zenoh
    /// ([`crate::hosts`]), with the endpoints the world listens on. They join with
    /// `exchange.external_secret`.
    pub remote: Option<RemoteHubOptions>,
}

/// The remote agents of a run: which robots (each with the one host it must run on, if
/// named: `--remote 30-59@hostb`), and where the world listens for their hosts.
#[derive(Clone, Debug)]
pub struct RemoteHubOptions {
    pub robots: Vec<u32>,
    /// Per robot of `robots`: the host it must run on (`None`: any).
    pub hosts: Vec<Option<String>>,
    pub endpoints: RemoteEndpoints,
}

/// The world's side of a run's services: admission and the tick's exchange over the run's
/// routes to agents ([`Exchange`]: local agents over iceoryx2, remote ones over Zenoh), the
/// bridges of external bodies, fault requests to the supervisor, and the event stream.
pub struct WorldHub {
    options: HubOptions,
    tag: u64,
    exchange: Exchange,
    control: Rc<ControlOut>,
    events: Rc<EventsOut>,
    events_service: BytesService,
    supervisor_service: BytesService,
    supervisor_in: BytesSubscriber,
    request_id: u64,
    /// The bridges, in a run with bridged robots.
    bodies: Option<BodyHub>,
    /// Poses the bridges reported before the first tick asked for them.
    pending_poses: Vec<BodyReading>,
    body_joins: Vec<BodyJoinDecision>,
    /// Robots whose agents are started by hand (external and remote) and whose join was refused
    /// for the secret during admission: when every robot still missing is one, admission cannot
    /// succeed and fails at once.
    refused_at_admission: Vec<Option<String>>,
    /// This process's CPU time when tick 0 began.
    cpu_at_start: WorldCpu,
    _pose: PoseService,
    _control: BytesService,
    // Last: the node outlives every port and service of it.
    node: Node<ipc::Service>,
}

impl WorldHub {
    /// Creates the run's node, services and doorbell. A second world with a run id already in
    /// use fails at its first service, before it touches anything of the running one.
    pub fn create(options: HubOptions) -> Result<WorldHub, TransportError> {
        let run_id = options.run_id.clone();
        let tag = run::run_tag(&run_id);
        let config = run::run_config(&run_id)?;
        let node = run::create_node(&config, "world")?;
        let limits = ServiceLimits::for_robots(options.exchange.robots)
            .with_bridges(options.bridged.len())
            .with_scenario_bytes(options.exchange.scenario_toml.len());
        let perception = ports::create_perception(&node, &run_id, &limits)?;
        // Once the run's first service is ours: a second world of this run id failed above and
        // cannot take the doorbell of this one.
        let doorbell = Doorbell::create(&run_id, options.exchange.robots)?;
        let WorldServices {
            limits,
            perception,
            command,
            command_event,
            pose,
            control,
            events,
            supervisor,
        } = ports::create_rest(&node, &run_id, limits, perception)?;
        let control_out = Rc::new(ControlOut::new(
            ports::fixed_bytes_publisher(
                &control,
                limits.control_message_bytes,
                "control publisher",
            )?,
            tag,
        ));
        // At once: an agent's join sent before the world subscribes would be lost.
        let local = LocalAgents::open(
            options.exchange.robots,
            tag,
            node.config().clone(),
            perception,
            command,
            command_event,
            control_out.clone(),
            doorbell,
        )?;
        // No overflow (the world waits for a slow recorder rather than lose a record), but no
        // wait without an end: past the recorder's bound a send fails.
        let recorder_expired = Arc::new(AtomicBool::new(false));
        let events_publisher = {
            let expired = recorder_expired.clone();
            let bound = options.bounds.recorder;
            events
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
        let events_out = Rc::new(EventsOut {
            publisher: events_publisher,
            tag,
            recorder_expired,
            recorder_bound: options.bounds.recorder,
        });
        let supervisor_in = supervisor
            .subscriber_builder()
            .create()
            .map_err(iox("supervisor subscriber"))?;
        let bodies = if options.bridged.is_empty() {
            None
        } else {
            Some(BodyHub::create(
                &node,
                &run_id,
                &limits,
                &options.bridged,
                options.exchange.secret,
                options.exchange.external_secret,
            )?)
        };
        let mut others: Vec<(Box<dyn Route>, Vec<u32>)> = Vec::new();
        if let Some(r) = &options.remote {
            let secret = options.exchange.external_secret.ok_or_else(|| {
                TransportError::Protocol(
                    "remote robots need the secret their agents join with (the external secret)"
                        .into(),
                )
            })?;
            let gate = HostGate::open(HostGateOptions {
                run_id: run_id.clone(),
                robots: options.exchange.robots,
                remote: r
                    .robots
                    .iter()
                    .copied()
                    .zip(r.hosts.iter().cloned().chain(std::iter::repeat(None)))
                    .collect(),
                endpoints: r.endpoints.clone(),
                secret,
                scenario_toml: options.exchange.scenario_toml.clone(),
            })?;
            others.push((Box::new(gate), r.robots.clone()));
        }
        let exchange = Exchange::new(tag, options.exchange.clone(), Box::new(local), others)?;
        Ok(WorldHub {
            tag,
            exchange,
            control: control_out,
            events: events_out,
            events_service: events,
            supervisor_service: supervisor,
            supervisor_in,
            request_id: 0,
            bodies,
            pending_poses: Vec::new(),
            body_joins: Vec::new(),
            refused_at_admission: vec![None; options.exchange.robots],
            cpu_at_start: WorldCpu::default(),
            _pose: pose,
            _control: control,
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
        self.exchange.drops()
    }

    pub fn options(&self) -> &HubOptions {
        &self.options
    }

    fn stopped(&self) -> bool {
        self.options.stop.load(Ordering::SeqCst)
    }

    /// Publishes the joins the exchange refused as events.
    fn report_refusals(&mut self) -> Result<(), TransportError> {
        for (robot, reason) in self.exchange.take_refusals() {
            self.events.publish(WorldEvent::Refused { robot, reason })?;
        }
        Ok(())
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
            self.exchange.drops_mut(),
        )?;
        for join in std::mem::take(&mut self.body_joins) {
            match join.decision {
                Ok(()) => self.control.publish(Control::BodyAccepted {
                    robot: join.robot,
                    node: join.node,
                    tick: self.exchange.join_tick(),
                    scenario_toml: self.options.exchange.scenario_toml.clone(),
                })?,
                Err(reason) => {
                    self.control.publish(Control::JoinRefused {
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
        self.exchange.begin_tick(tick);
    }

    /// The clock was held (a viewer's pause): a real-time schedule starts again at the next
    /// tick, without counting the hold as an overrun.
    pub fn resume_clock(&mut self) {
        self.exchange.resume_clock();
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

    /// Receives pending joins over every route and answers them (anything else is dropped and
    /// counted).
    fn receive_joins(&mut self) -> Result<(), TransportError> {
        self.exchange.take_joins()?;
        self.report_refusals()
    }

    /// Admission: one agent per robot, every port connected, the recorder listening (and, for a
    /// run that injects faults, the supervisor). Joins are answered during the run too: a second
    /// claim of a robot is refused. Admission fails at once when it cannot succeed: every robot
    /// still without an agent is one whose agents are started by hand, and its join was refused
    /// for the run's secret.
    pub fn admit(&mut self) -> Result<(), HubError> {
        let n = self.options.exchange.robots;
        let started = Instant::now();
        tracing::info!(run_id = %self.options.run_id, robots = n, "waiting for agents");
        loop {
            if self.stopped() {
                return Err(HubError::Stopped);
            }
            self.exchange.take_joins()?;
            for (robot, reason) in self.exchange.take_refusals() {
                let by_hand = self.options.exchange.external.contains(&robot);
                if by_hand && reason.contains("secret does not match") {
                    self.refused_at_admission[robot as usize] = Some(reason.clone());
                }
                self.events.publish(WorldEvent::Refused { robot, reason })?;
            }
            let mut poses = std::mem::take(&mut self.pending_poses);
            self.poll_bodies(&mut poses)?;
            // Before tick 0 only the newest poses matter.
            let keep = 4 * self.options.bridged.len();
            if poses.len() > keep {
                poses.drain(..poses.len() - keep);
            }
            self.pending_poses = poses;
            let bridges = self.bodies.as_ref().is_none_or(BodyHub::all_joined);
            let joined = self.exchange.joined();
            let all_joined = self.exchange.missing().is_empty();
            let connected = self.exchange.connected();
            let supervised = self.options.supervised;
            let recorder =
                !supervised || self.events_service.dynamic_config().number_of_subscribers() >= 1;
            let supervisor_ready = !supervised
                || !self.options.needs_supervisor
                || self
                    .supervisor_service
                    .dynamic_config()
                    .number_of_publishers()
                    >= 1;
            if all_joined && connected && recorder && supervisor_ready && bridges {
                break;
            }
            if let Some(reason) = self.cannot_succeed() {
                let _ = self.events.publish(WorldEvent::Failed {
                    reason: reason.clone(),
                });
                return Err(TransportError::Protocol(reason).into());
            }
            if started.elapsed() > self.options.connect_timeout {
                let missing_bridges = self
                    .bodies
                    .as_ref()
                    .map(BodyHub::missing)
                    .unwrap_or_default();
                let reason = format!(
                    "after {} s (the admission bound, {}) only {joined} of {} agents joined \
                     (recorder connected: {recorder}, supervisor connected: {supervisor_ready}{})",
                    self.options.connect_timeout.as_secs_f64(),
                    expired(WaitBound::ADMISSION, self.options.connect_timeout),
                    self.exchange.served(),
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
            self.exchange.wait_joins(Duration::from_millis(5));
        }
        self.exchange.accept_only(None, 0);
        self.cpu_at_start = run::process_cpu();
        self.events
            .publish(WorldEvent::Started { robots: n as u32 })?;
        tracing::info!(
            seconds = started.elapsed().as_secs_f64(),
            run_id = %self.options.run_id,
            "every agent joined"
        );
        Ok(())
    }

    /// Why admission cannot succeed any more, if it cannot: every robot still without an agent
    /// had its join refused for the secret (its agents, started by hand, hold another one).
    fn cannot_succeed(&self) -> Option<String> {
        let missing = self.exchange.missing();
        if missing.is_empty()
            || missing
                .iter()
                .any(|&k| self.refused_at_admission[k as usize].is_none())
        {
            return None;
        }
        let reason = self.refused_at_admission[missing[0] as usize]
            .clone()
            .unwrap_or_default();
        Some(format!(
            "admission cannot succeed: the joins of robots {} were refused ({reason}), and no \
             other robot is awaited; the agents started by hand must be given the run's \
             COGSWARM_RUN_SECRET",
            robot_ranges(&missing)
        ))
    }

    /// Asks the supervisor to act and waits for its answer.
    pub fn ask(&mut self, tick: u64, action: FaultAction) -> Result<FaultReply, HubError> {
        // An agent on another host: its host's relay does it.
        if let Some(reply) = self.exchange.act(action, self.options.bounds.supervisor) {
            tracing::info!(tick, ?action, "asked the agent's host");
            return Ok(reply?);
        }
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
                let drops = self.exchange.drops_mut();
                match codec::decode::<SupervisorEnvelope>(sample.payload()) {
                    Ok(e) if e.protocol != PROTOCOL_VERSION => drops.wrong_protocol += 1,
                    Ok(e) if e.run_tag != self.tag => drops.wrong_run += 1,
                    Ok(e) if Some(e.secret) != self.options.exchange.secret => {
                        tracing::warn!("a supervisor message without the run's secret dropped");
                        drops.wrong_robot += 1;
                    }
                    Ok(e) if e.reply.id == id => return Ok(e.reply),
                    Ok(_) => drops.wrong_tick += 1,
                    Err(_) => drops.malformed += 1,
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

    /// Waits until the agent of `robot` is no longer alive (its resources cleaned); returns
    /// whether it is gone. The robot's agent is forgotten either way.
    pub fn confirm_gone(&mut self, robot: usize, within: Duration) -> bool {
        self.exchange.confirm_gone(robot, within)
    }

    /// The agent driving `robot` (a relay forwards its agents' joins with their nodes).
    pub fn agent_of(&self, robot: usize) -> Option<AgentId> {
        self.exchange.owner(robot)
    }

    /// Waits, the clock paused, until a new agent of `robot` joined (at most the rejoin bound,
    /// [`HubBounds::rejoin`]); returns whether one did.
    pub fn wait_join(&mut self, robot: usize, tick: u64) -> Result<bool, HubError> {
        self.exchange.accept_only(Some(robot), tick);
        let bound = self.options.bounds.rejoin;
        let until = Instant::now() + bound;
        let joined = loop {
            if let Err(e) = self.receive_joins() {
                self.exchange.accept_only(None, tick);
                return Err(e.into());
            }
            if self.exchange.owner(robot).is_some() {
                break true;
            }
            if self.stopped() {
                self.exchange.accept_only(None, tick);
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
            self.exchange.wait_joins(Duration::from_millis(5));
        };
        self.exchange.accept_only(None, tick);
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

    /// One tick's exchange ([`Exchange::exchange`] over the run's routes): every robot's
    /// perception (filled by `perceive`) out, with the poses the robots published for the
    /// previous tick, and the command and published pose of every `expected` robot into
    /// `commands` and `poses`. An agent that misses the deadline is checked: dead, or alive but
    /// silent past the hang bound (then killed through the supervisor), it is given up and
    /// listed in `lost`.
    #[allow(clippy::too_many_arguments)]
    pub fn exchange(
        &mut self,
        tick: u64,
        expected: &mut [bool],
        perceive: impl FnMut(usize, &mut Perception),
        goal_types: u32,
        published: &[PeerPose],
        commands: &mut [Option<Command>],
        poses: &mut [PeerPose],
        lost: &mut Vec<LostAgent>,
    ) -> Result<(), HubError> {
        let first = lost.len();
        self.exchange.exchange(
            tick, expected, perceive, goal_types, published, commands, poses, lost,
        )?;
        let hung: Vec<u32> = lost[first..]
            .iter()
            .filter(|l| l.stalled)
            .map(|l| l.robot)
            .collect();
        for robot in hung {
            // A hung agent is killed; one its route settled (killed on its host) is forgotten.
            if self.exchange.owner(robot as usize).is_none() {
                continue;
            }
            if self.options.supervised {
                let reply = self.ask(tick, FaultAction::KillAgent { robot })?;
                if let Some(e) = reply.error {
                    tracing::warn!(robot, %e, "the supervisor could not kill the hung agent");
                }
                self.exchange
                    .confirm_gone(robot as usize, self.options.exchange.deadline);
            } else {
                self.exchange.forget(robot as usize);
            }
        }
        self.report_refusals()?;
        Ok(())
    }

    /// This process's CPU time since tick 0 began.
    fn cpu_since_start(&self) -> WorldCpu {
        let now = run::process_cpu();
        WorldCpu {
            user_seconds: now.user_seconds - self.cpu_at_start.user_seconds,
            system_seconds: now.system_seconds - self.cpu_at_start.system_seconds,
        }
    }

    /// How the clock kept time so far.
    pub fn clock_report(&self) -> ClockReport {
        self.exchange.clock_report()
    }

    /// Tells every agent the run is over (a batch flagged STOP, after `ticks_done` ticks).
    pub fn stop_agents(&mut self, ticks_done: u64, goal_types: u32) -> Result<(), TransportError> {
        self.exchange.end(ticks_done, goal_types)?;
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
        let dropped = self.exchange.drops().clone();
        if dropped.total() > 0 {
            tracing::warn!(drops = ?dropped, "messages dropped");
        }
        self.events.publish(WorldEvent::Finished {
            ticks,
            complete,
            dropped,
            clock: self.clock_report(),
            bodies,
            cpu: self.cpu_since_start(),
        })?;
        tracing::info!(ticks, complete, "run finished");
        let until = Instant::now() + self.options.bounds.recorder_linger;
        while self.options.supervised
            && !self.stopped()
            && self.events_service.dynamic_config().number_of_subscribers() > 0
            && Instant::now() < until
        {
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(())
    }
}

/// Robot ids as ranges (`0-3, 7, 30-59`), for messages.
pub fn robot_ranges(robots: &[u32]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < robots.len() {
        let start = robots[i];
        let mut end = start;
        while i + 1 < robots.len() && robots[i + 1] == end + 1 {
            i += 1;
            end = robots[i];
        }
        parts.push(if start == end {
            start.to_string()
        } else {
            format!("{start}-{end}")
        });
        i += 1;
    }
    parts.join(", ")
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
