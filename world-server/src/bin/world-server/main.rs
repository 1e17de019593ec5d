//! `world-server`: serves one world for one run over iceoryx2.
//!
//! It creates every service of the run with limits sized for the population, admits one agent
//! per robot (checking the run's secret and refusing a second claim of an id), waits until every
//! agent and the recorder are connected, then runs the lockstep clock: apply the faults due at
//! the start of tick t (asking its supervisor, the orchestrator, to kill, stop, resume or restart
//! agents), publish the perceptions of tick t, gather every expected robot's command for t (an
//! agent that misses its deadline is checked with iceoryx2's node liveness: dead, its body crashes
//! or waits for a restart; alive but silent for `hang_ticks_to_crash` deadlines, it is declared
//! hung and killed), apply them in robot-id order, publish the tick's record, go on to t+1.

use anyhow::{bail, Context, Result};
use clap::Parser;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use proto::doorbell::Doorbell;
use proto::events::Death;
use proto::faults::{
    FaultAction, FaultKind, FaultState, FaultWallClock, RestartPolicy, TickFaults,
};
use proto::transport::{self, iox, services};
use proto::wire::{
    codec, join_id, AgentMessage, Control, ControlEnvelope, DropCounts, EventEnvelope, FaultReply,
    SupervisorEnvelope, TickRecord, TickSlot, WireHeader, WorldEvent, FLAG_STOP, KIND_COMMAND,
    KIND_JOIN, KIND_PERCEPTION, PROTOCOL_VERSION,
};
use proto::{Command, PeerPose, Perception, Scenario};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use world_server::World;

#[derive(Parser)]
#[command(
    name = "world-server",
    version,
    about = "Serve one cogswarm world over iceoryx2"
)]
struct Args {
    /// Scenario file (TOML).
    #[arg(long)]
    scenario: PathBuf,
    /// Run id: names the run's services and shared memory (a-z, 0-9, '-').
    #[arg(long)]
    run_id: String,
    /// How long to wait for a robot's command before checking that its agent lives (ms;
    /// default: the scenario's `faults.deadline_ms`).
    #[arg(long)]
    deadline_ms: Option<u64>,
    /// A live agent that sends no command for this long is declared hung (ms; default:
    /// `faults.hang_ticks_to_crash` deadlines).
    #[arg(long)]
    hang_ms: Option<u64>,
    /// How long to wait for every agent and the recorder to connect (s).
    #[arg(long, default_value_t = 60)]
    connect_timeout_s: u64,
    /// Start without waiting for a recorder (nobody gathers the results, nobody supervises: a
    /// scenario that injects faults is refused, and lost agents are never restarted).
    #[arg(long)]
    no_recorder: bool,
    /// Which attempt of the trial this is (a retry leaves out `faults.kill_world`).
    #[arg(long, default_value_t = 0)]
    attempt: u32,
    /// A robot whose agent is started by hand (repeatable): it joins with the secret in
    /// `COGSWARM_EXTERNAL_SECRET`, which admits no other robot.
    #[arg(long, value_name = "K")]
    external: Vec<u32>,
}

fn main() -> std::process::ExitCode {
    transport::start_process("info");
    match serve(Args::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            eprintln!("world-server: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// How many processes besides the world may watch the pose service.
const POSE_OBSERVERS: usize = 4;
/// How long the supervisor may take to answer a fault request.
const SUPERVISOR_TIMEOUT: Duration = Duration::from_secs(30);

/// What the world knows of the agent driving one robot.
#[derive(Clone, Copy, Debug)]
struct Agent {
    node: u128,
    command_publisher: u128,
}

/// The run was stopped (SIGTERM) while the world waited on something.
#[derive(Debug, thiserror::Error)]
#[error("stopped")]
struct Stopped;

/// The world's side of the run: its ports, the agents it admitted, what it dropped.
struct Server {
    run_id: String,
    tag: u64,
    secret: u64,
    /// The secret of agents started by hand, for the `external` robots only.
    external_secret: Option<u64>,
    external: Vec<u32>,
    config: Config,
    n: usize,
    scenario_toml: String,
    stop: Arc<AtomicBool>,
    deadline: Duration,
    connect_timeout: Duration,
    drops: DropCounts,
    agents: Vec<Option<Agent>>,
    /// Which robots may join now (every one during admission, a restarting one later).
    accepting: Vec<bool>,
    /// The tick a join accepted now starts at.
    join_tick: u64,
    /// When each stopped (hung) agent was stopped.
    stopped_at: Vec<Option<Instant>>,
    request_id: u64,
    command_in: Subscriber<ipc::Service, AgentMessage, ()>,
    command_listener: Listener<ipc::Service>,
    control_out: Publisher<ipc::Service, [u8], ()>,
    events_out: Publisher<ipc::Service, [u8], ()>,
    supervisor_in: Subscriber<ipc::Service, [u8], ()>,
}

impl Server {
    fn stopped(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    fn send_bytes(publisher: &Publisher<ipc::Service, [u8], ()>, bytes: &[u8]) -> Result<()> {
        let sample = publisher
            .loan_slice_uninit(bytes.len())
            .map_err(iox("loan a message"))?;
        let sample = sample.write_from_slice(bytes);
        sample.send().map_err(iox("send a message"))?;
        Ok(())
    }

    fn publish_event(&self, event: WorldEvent) -> Result<()> {
        let envelope = EventEnvelope {
            protocol: PROTOCOL_VERSION,
            run_tag: self.tag,
            event,
        };
        Self::send_bytes(&self.events_out, &codec::encode(&envelope))
    }

    fn publish_control(&self, control: Control) -> Result<()> {
        let envelope = ControlEnvelope {
            protocol: PROTOCOL_VERSION,
            run_tag: self.tag,
            control,
        };
        Self::send_bytes(&self.control_out, &codec::encode(&envelope))
    }

    /// Answers a join: accepted when the robot may join now, with the right secret, and is not
    /// driven by another agent.
    fn answer_join(&mut self, message: &AgentMessage, origin: u128) -> Result<()> {
        let n = self.n;
        let robot = message.header.robot_id;
        let node_id = join_id(message.node_id);
        let ours = self.secret == 0 || message.secret == self.secret;
        let by_hand = self.external_secret == Some(message.secret);
        let refusal = if robot as usize >= n {
            Some(format!("no robot {robot} in this run (robots are 0..{n})"))
        } else if !ours && !by_hand {
            Some("the run's secret does not match".to_string())
        } else if !ours && !self.external.contains(&robot) {
            Some(format!(
                "robot {robot} is already driven by another agent (cogswarm started one for it; \
                 only the robots given to `--external` take agents started by hand)"
            ))
        } else {
            match self.agents[robot as usize] {
                Some(a) if a.node != node_id => {
                    Some(format!("robot {robot} is already driven by another agent"))
                }
                Some(_) => None,
                None if !self.accepting[robot as usize] => Some(format!(
                    "robot {robot} has no body to drive now (its agent is down or gone)"
                )),
                None => None,
            }
        };
        match refusal {
            Some(reason) => {
                tracing::warn!(robot, %reason, "join refused");
                self.publish_control(Control::JoinRefused {
                    robot,
                    node: message.node_id,
                    reason: reason.clone(),
                })?;
                self.publish_event(WorldEvent::Refused { robot, reason })
            }
            None => {
                self.agents[robot as usize] = Some(Agent {
                    node: node_id,
                    command_publisher: origin,
                });
                self.publish_control(Control::JoinAccepted {
                    robot,
                    node: message.node_id,
                    tick: self.join_tick,
                    scenario_toml: self.scenario_toml.clone(),
                })
            }
        }
    }

    /// Receives pending joins (anything else is dropped and counted).
    fn receive_joins(&mut self) -> Result<()> {
        while let Some(sample) = self.command_in.receive().map_err(iox("receive a join"))? {
            let message = *sample.payload();
            let origin = sample.origin().value();
            drop(sample);
            if message.header.kind == KIND_COMMAND && message.header.protocol == PROTOCOL_VERSION {
                self.drops.wrong_tick += 1;
                continue;
            }
            if self.drops.admit(&message.header, self.tag, KIND_JOIN) {
                self.answer_join(&message, origin)?;
            }
        }
        Ok(())
    }

    /// Asks the supervisor to act and waits for its answer.
    fn ask(&mut self, tick: u64, action: FaultAction) -> Result<FaultReply> {
        self.request_id += 1;
        let id = self.request_id;
        self.publish_event(WorldEvent::FaultRequest { id, tick, action })?;
        let until = Instant::now() + SUPERVISOR_TIMEOUT;
        loop {
            while let Some(sample) = self
                .supervisor_in
                .receive()
                .map_err(iox("receive from the supervisor"))?
            {
                match codec::decode::<SupervisorEnvelope>(sample.payload()) {
                    Ok(e) if e.protocol != PROTOCOL_VERSION => self.drops.wrong_protocol += 1,
                    Ok(e) if e.run_tag != self.tag => self.drops.wrong_run += 1,
                    Ok(e) if e.secret != self.secret => {
                        tracing::warn!("a supervisor message without the run's secret dropped");
                        self.drops.wrong_robot += 1;
                    }
                    Ok(e) if e.reply.id == id => return Ok(e.reply),
                    Ok(_) => self.drops.wrong_tick += 1,
                    Err(_) => self.drops.malformed += 1,
                }
            }
            if self.stopped() {
                return Err(Stopped.into());
            }
            if Instant::now() > until {
                bail!(
                    "the supervisor did not answer the request {action:?} of tick {tick} within {} s",
                    SUPERVISOR_TIMEOUT.as_secs()
                );
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    /// Waits until the node of the agent of `robot` is no longer alive (its resources cleaned);
    /// returns whether it is gone.
    fn confirm_gone(&mut self, robot: usize, within: Duration) -> bool {
        let Some(agent) = self.agents[robot] else {
            return true;
        };
        let until = Instant::now() + within;
        loop {
            if let Some(alive) = transport::live_nodes(&self.config) {
                if !alive.contains(&agent.node) {
                    self.agents[robot] = None;
                    return true;
                }
            }
            if Instant::now() > until {
                return false;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Waits, the clock paused, until a new agent of `robot` joined.
    fn wait_join(&mut self, robot: usize, tick: u64) -> Result<bool> {
        self.accepting[robot] = true;
        self.join_tick = tick;
        let until = Instant::now() + self.connect_timeout;
        let joined = loop {
            self.receive_joins()?;
            if self.agents[robot].is_some() {
                break true;
            }
            if self.stopped() {
                self.accepting[robot] = false;
                return Err(Stopped.into());
            }
            if Instant::now() > until {
                break false;
            }
            let _ = self
                .command_listener
                .timed_wait(|_| {}, Duration::from_millis(5));
        };
        self.accepting[robot] = false;
        Ok(joined)
    }

    /// Applies the faults due at the start of `tick`, in order; crash deaths go to `deaths`.
    /// Publishes the records of what was decided.
    fn apply_faults(
        &mut self,
        world: &mut World,
        faults: &mut FaultState,
        tick: u64,
        mut due: TickFaults,
        deaths: &mut Vec<Death>,
    ) -> Result<()> {
        let done = self.apply_actions(world, faults, tick, &mut due, deaths);
        // What was decided is recorded even when the run stops halfway.
        for record in due.records {
            self.publish_event(WorldEvent::Fault(record))?;
        }
        done
    }

    fn apply_actions(
        &mut self,
        world: &mut World,
        faults: &mut FaultState,
        tick: u64,
        due: &mut TickFaults,
        deaths: &mut Vec<Death>,
    ) -> Result<()> {
        for action in due.actions.clone() {
            match action {
                FaultAction::KillAgent { robot } => {
                    // A hung agent's fault began when it was stopped.
                    let started = self.stopped_at[robot as usize]
                        .take()
                        .unwrap_or_else(Instant::now);
                    if let Some(e) = self.ask(tick, action)?.error {
                        tracing::warn!(robot, %e, "the supervisor could not kill the agent");
                    }
                    let gone = self.confirm_gone(robot as usize, self.deadline);
                    let ms = started.elapsed().as_secs_f64() * 1e3;
                    if !gone {
                        tracing::warn!(robot, "the killed agent's node still looks alive");
                        self.agents[robot as usize] = None;
                    }
                    tracing::info!(robot, tick, detection_ms = ms, "agent killed and seen gone");
                    if let Some(record) = due.records.iter_mut().rev().find(|r| {
                        r.robot == Some(robot)
                            && matches!(r.kind, FaultKind::Kill | FaultKind::Hang)
                            && r.wall.is_none()
                    }) {
                        record.wall = Some(FaultWallClock {
                            detection_ms: Some(ms),
                            rejoin_ms: None,
                        });
                    }
                }
                FaultAction::StopAgent { robot } | FaultAction::ResumeAgent { robot } => {
                    self.stopped_at[robot as usize] =
                        matches!(action, FaultAction::StopAgent { .. }).then(Instant::now);
                    if let Some(e) = self.ask(tick, action)?.error {
                        tracing::warn!(robot, %e, "the supervisor could not signal the agent");
                    }
                }
                FaultAction::CrashBody { robot } => {
                    if let Some(death) = world.crash(robot) {
                        deaths.push(death);
                    }
                }
                FaultAction::RestartAgent { robot, record, .. } => {
                    let started = Instant::now();
                    let reply = self.ask(tick, action)?;
                    due.records[record].checkpoint = reply.checkpoint.clone();
                    due.records[record].checkpoint_error = reply.checkpoint_error.clone();
                    let joined = match reply.error {
                        Some(e) => {
                            tracing::warn!(robot, %e, "the supervisor could not restart the agent");
                            false
                        }
                        None => self.wait_join(robot as usize, tick)?,
                    };
                    if joined {
                        let ms = started.elapsed().as_secs_f64() * 1e3;
                        tracing::info!(robot, tick, rejoin_ms = ms, "restarted agent joined");
                        due.records[record].wall = Some(FaultWallClock {
                            detection_ms: None,
                            rejoin_ms: Some(ms),
                        });
                    } else {
                        tracing::warn!(
                            robot,
                            tick,
                            "the restarted agent never joined: its body crashes"
                        );
                        let crash = faults.restart_failed(robot, &mut due.records[record]);
                        if let (FaultAction::CrashBody { robot }, Some(death)) =
                            (crash, world.crash(robot))
                        {
                            debug_assert_eq!(death.robot, robot);
                            deaths.push(death);
                        }
                    }
                }
                FaultAction::KillWorld => {
                    for record in due.records.drain(..) {
                        self.publish_event(WorldEvent::Fault(record))?;
                    }
                    tracing::warn!(tick, "the fault plan kills the world now");
                    self.request_id += 1;
                    self.publish_event(WorldEvent::FaultRequest {
                        id: self.request_id,
                        tick,
                        action,
                    })?;
                    let until = Instant::now() + Duration::from_secs(10);
                    while Instant::now() < until && !self.stopped() {
                        std::thread::sleep(Duration::from_millis(10));
                    }
                    bail!("the supervisor did not kill the world at tick {tick}");
                }
            }
        }
        Ok(())
    }
}

fn serve(args: Args) -> Result<()> {
    let scenario = Scenario::from_file(&args.scenario)?;
    let mut world = World::new(&scenario).context("cannot build the world")?;
    let n = world.robot_count();
    let run_id = args.run_id.as_str();
    let tag = transport::run_tag(run_id);
    let secret: u64 = match std::env::var(transport::SECRET_ENV) {
        Ok(v) => v
            .parse()
            .with_context(|| format!("{} is not a number", transport::SECRET_ENV))?,
        Err(_) => 0,
    };
    let external_secret: Option<u64> = match std::env::var(transport::EXTERNAL_SECRET_ENV) {
        Ok(v) => Some(
            v.parse()
                .with_context(|| format!("{} is not a number", transport::EXTERNAL_SECRET_ENV))?,
        ),
        Err(_) => None,
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("cannot install the signal handler")?;
    }
    let supervised = !args.no_recorder;
    let mut plan = scenario.faults.clone();
    if !supervised {
        if plan.injects_faults() {
            bail!(
                "{}: the scenario injects faults (`[faults]`): that needs cogswarm, which kills \
                 and restarts the agents; run it with `cogswarm run`",
                args.scenario.display()
            );
        }
        if plan.restart == RestartPolicy::OnFailure {
            tracing::warn!("without a supervisor, lost agents cannot be restarted");
            plan.restart = RestartPolicy::Never;
        }
    }
    let mut faults = FaultState::new(
        &plan,
        scenario.seed,
        scenario.trial,
        n,
        scenario.steps,
        args.attempt,
    );
    let deadline = Duration::from_millis(args.deadline_ms.unwrap_or(plan.deadline_ms));
    let hang = args
        .hang_ms
        .map_or(deadline * plan.hang_ticks_to_crash, Duration::from_millis);

    let config = transport::run_config(run_id)?;
    let node = transport::create_node(&config, "world")?;
    let nodes = n + 8;
    let name = |s: &str| transport::service_name(run_id, s);

    let perception = node
        .service_builder(&name(services::PERCEPTION)?)
        .publish_subscribe::<[TickSlot]>()
        .user_header::<WireHeader>()
        .max_publishers(2)
        .max_subscribers(n + 4)
        .max_nodes(nodes)
        .subscriber_max_buffer_size(2)
        .history_size(0)
        .create()
        .map_err(iox("create the perception service"))?;
    // Once the run's first service is ours: a second world of this run id failed above and
    // cannot take the doorbell of this one.
    let doorbell = Doorbell::create(run_id)?;
    let command = node
        .service_builder(&name(services::COMMAND)?)
        .publish_subscribe::<AgentMessage>()
        .max_publishers(n + 8)
        .max_subscribers(2)
        .max_nodes(nodes)
        .subscriber_max_buffer_size(8)
        .history_size(0)
        .create()
        .map_err(iox("create the command service"))?;
    // At once: an agent's join sent before the world subscribes would be lost.
    let command_in = command
        .subscriber_builder()
        .create()
        .map_err(iox("command subscriber"))?;
    let command_event = node
        .service_builder(&name(services::COMMAND)?)
        .event()
        .max_listeners(2)
        .max_notifiers(n + 8)
        .max_nodes(nodes)
        .create()
        .map_err(iox("create the command event"))?;
    let _pose = node
        .service_builder(&name(services::POSE)?)
        .publish_subscribe::<proto::wire::PoseMessage>()
        .max_publishers(n + 4)
        // Observers only (a recorder, a bridge, a viewer): peers read the relayed poses.
        .max_subscribers(POSE_OBSERVERS)
        .max_nodes(nodes)
        .subscriber_max_buffer_size(4)
        .history_size(0)
        .create()
        .map_err(iox("create the pose service"))?;
    let control = node
        .service_builder(&name(services::CONTROL)?)
        .publish_subscribe::<[u8]>()
        .max_publishers(2)
        .max_subscribers(n + 8)
        .max_nodes(nodes)
        .subscriber_max_buffer_size(16)
        .history_size(0)
        .create()
        .map_err(iox("create the control service"))?;
    let events = node
        .service_builder(&name(services::EVENTS)?)
        .publish_subscribe::<[u8]>()
        .max_publishers(2)
        .max_subscribers(2)
        .max_nodes(nodes)
        .subscriber_max_buffer_size(256)
        .enable_safe_overflow(false)
        .history_size(0)
        .create()
        .map_err(iox("create the events service"))?;
    let supervisor = node
        .service_builder(&name(services::SUPERVISOR)?)
        .publish_subscribe::<[u8]>()
        .max_publishers(2)
        .max_subscribers(2)
        .max_nodes(nodes)
        .subscriber_max_buffer_size(16)
        .history_size(0)
        .create()
        .map_err(iox("create the supervisor service"))?;

    let perception_out = perception
        .publisher_builder()
        .initial_max_slice_len(n)
        .create()
        .map_err(iox("perception publisher"))?;
    let mut server = Server {
        run_id: run_id.to_string(),
        tag,
        secret,
        external_secret,
        external: args.external.clone(),
        config,
        n,
        scenario_toml: scenario.to_toml_string(),
        stop: stop.clone(),
        deadline,
        connect_timeout: Duration::from_secs(args.connect_timeout_s),
        drops: DropCounts::default(),
        agents: vec![None; n],
        accepting: vec![true; n],
        join_tick: 0,
        stopped_at: vec![None; n],
        request_id: 0,
        command_in,
        command_listener: command_event
            .listener_builder()
            .create()
            .map_err(iox("command listener"))?,
        control_out: control
            .publisher_builder()
            .initial_max_slice_len(4096)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(iox("control publisher"))?,
        events_out: events
            .publisher_builder()
            .initial_max_slice_len(16 * 1024)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(iox("events publisher"))?,
        supervisor_in: supervisor
            .subscriber_builder()
            .create()
            .map_err(iox("supervisor subscriber"))?,
    };

    // Admission: one agent per robot, every port connected, the recorder listening (and, for a
    // faulty run, the supervisor). Joins are answered during the run too: a second claim of a
    // robot is refused.
    let started = Instant::now();
    tracing::info!(run_id, robots = n, "waiting for agents");
    loop {
        if server.stopped() {
            bail!("stopped before every agent joined");
        }
        server.receive_joins()?;
        let joined = server.agents.iter().filter(|a| a.is_some()).count();
        let connected = perception.dynamic_config().number_of_subscribers() >= n;
        let recorder = !supervised || events.dynamic_config().number_of_subscribers() >= 1;
        let supervisor_ready = !supervised
            || !faults.needs_supervisor()
            || supervisor.dynamic_config().number_of_publishers() >= 1;
        if joined == n && connected && recorder && supervisor_ready {
            break;
        }
        if started.elapsed() > server.connect_timeout {
            let reason = format!(
                "after {} s only {joined} of {n} agents joined (recorder connected: {recorder}, \
                 supervisor connected: {supervisor_ready})",
                args.connect_timeout_s
            );
            let _ = server.publish_event(WorldEvent::Failed {
                reason: reason.clone(),
            });
            bail!(reason);
        }
        let _ = server
            .command_listener
            .timed_wait(|_| {}, Duration::from_millis(5));
    }
    server.accepting.iter_mut().for_each(|a| *a = false);
    server.publish_event(WorldEvent::Started { robots: n as u32 })?;
    tracing::info!(
        seconds = started.elapsed().as_secs_f64(),
        run_id = %server.run_id,
        "every agent joined"
    );

    // The lockstep clock.
    let goal_types = world.goal_types();
    let mut commands: Vec<Option<Command>> = vec![None; n];
    let mut poses: Vec<PeerPose> = vec![PeerPose::default(); n];
    // The poses the robots published for the previous tick, relayed in the next batch.
    let mut published: Vec<PeerPose> = vec![PeerPose::default(); n];
    let mut expected = vec![false; n];
    let mut crash_deaths: Vec<Death> = Vec::new();
    let mut ticks_done = 0;
    'clock: for tick in 0..scenario.steps {
        if server.stopped() {
            break;
        }
        crash_deaths.clear();
        if faults.due(tick) {
            let due = faults.begin_tick(tick, |r| world.bodies()[r as usize].is_alive());
            match server.apply_faults(&mut world, &mut faults, tick, due, &mut crash_deaths) {
                Ok(()) => {}
                Err(e) if e.is::<Stopped>() => break 'clock,
                Err(e) => {
                    let _ = server.publish_event(WorldEvent::Failed {
                        reason: format!("{e:#}"),
                    });
                    return Err(e);
                }
            }
        }
        let mut missing = 0;
        for (i, e) in expected.iter_mut().enumerate() {
            *e = world.bodies()[i].is_alive() && faults.expects(i);
            missing += usize::from(*e);
        }
        let mut batch = perception_out
            .loan_slice_uninit(n)
            .map_err(iox("loan a perception batch"))?;
        *batch.user_header_mut() = WireHeader::new(KIND_PERCEPTION, tag, tick, u32::MAX);
        // Armed before the batch goes out: an agent may take it before the ring.
        doorbell.arm(tick, missing);
        let batch = batch.write_from_fn(|i| {
            let mut perception = Perception::empty(i as u32, goal_types);
            world.perceive(i as u32, &mut perception);
            TickSlot {
                perception,
                published_pose: published[i],
                expected: u32::from(expected[i]),
                _pad: 0,
            }
        });
        batch.send().map_err(iox("send the perceptions"))?;
        doorbell.ring();

        commands.iter_mut().for_each(|c| *c = None);
        poses.iter_mut().for_each(|p| *p = PeerPose::default());
        let tick_started = Instant::now();
        let mut next_check = deadline;
        let mut poll = Duration::from_micros(50);
        while missing > 0 {
            while let Some(sample) = server
                .command_in
                .receive()
                .map_err(iox("receive a command"))?
            {
                let message = *sample.payload();
                let origin = sample.origin().value();
                drop(sample);
                if message.header.kind == KIND_JOIN && message.header.protocol == PROTOCOL_VERSION {
                    if server.drops.admit(&message.header, tag, KIND_JOIN) {
                        server.answer_join(&message, origin)?;
                    }
                    continue;
                }
                if !server.drops.admit(&message.header, tag, KIND_COMMAND) {
                    continue;
                }
                if message.header.tick != tick || message.command.tick != tick {
                    server.drops.wrong_tick += 1;
                    continue;
                }
                let robot = message.header.robot_id as usize;
                let owner = server.agents.get(robot).copied().flatten();
                if owner.is_none_or(|a| a.command_publisher != origin)
                    || message.command.robot_id as usize != robot
                    || message.pose.robot_id as usize != robot
                {
                    server.drops.wrong_robot += 1;
                    continue;
                }
                if commands[robot].is_none() && expected[robot] {
                    commands[robot] = Some(message.command);
                    poses[robot] = message.pose;
                    missing -= 1;
                }
            }
            if missing == 0 {
                break;
            }
            let waited = tick_started.elapsed();
            if waited >= next_check {
                // A missed deadline: is the agent dead (a crash) or silent (a stall)?
                let alive = transport::live_nodes(&server.config);
                for robot in 0..n {
                    if !expected[robot] || commands[robot].is_some() {
                        continue;
                    }
                    let dead = match (server.agents[robot], &alive) {
                        (None, _) => true,
                        (Some(agent), Some(alive)) => !alive.contains(&agent.node),
                        (Some(_), None) => false,
                    };
                    let stalled = !dead && waited >= hang;
                    if !dead && !stalled {
                        continue;
                    }
                    tracing::warn!(
                        robot,
                        tick,
                        dead,
                        waited_ms = waited.as_secs_f64() * 1e3,
                        "agent lost"
                    );
                    if stalled && supervised {
                        match server.ask(
                            tick,
                            FaultAction::KillAgent {
                                robot: robot as u32,
                            },
                        ) {
                            Ok(reply) => {
                                if let Some(e) = reply.error {
                                    tracing::warn!(robot, %e, "the supervisor could not kill the hung agent");
                                }
                            }
                            Err(e) if e.is::<Stopped>() => break 'clock,
                            Err(e) => return Err(e),
                        }
                        server.confirm_gone(robot, deadline);
                    }
                    server.agents[robot] = None;
                    expected[robot] = false;
                    missing -= 1;
                    // Its answer will not come: the others' last one wakes the world.
                    doorbell.answer(tick);
                    let mut lost = faults.lost(robot as u32, tick, stalled);
                    let ms = tick_started.elapsed().as_secs_f64() * 1e3;
                    for record in &mut lost.records {
                        record.wall = Some(FaultWallClock {
                            detection_ms: Some(ms),
                            rejoin_ms: None,
                        });
                    }
                    if let Err(e) =
                        server.apply_faults(&mut world, &mut faults, tick, lost, &mut crash_deaths)
                    {
                        if e.is::<Stopped>() {
                            break 'clock;
                        }
                        return Err(e);
                    }
                }
                next_check = tick_started.elapsed() + deadline;
                continue;
            }
            if doorbell.awaited(tick) == 0 {
                // Every awaited agent said it answered, yet a command is missing (it was dropped
                // as invalid, or someone else answered): poll, backing off, until the deadline's
                // check.
                std::thread::sleep(poll);
                poll = (poll * 2).min(Duration::from_millis(2));
            } else {
                doorbell.wait_answers(tick, (next_check - waited).min(deadline));
            }
        }
        let mut events_of_tick = world.step(&commands);
        crash_deaths.append(&mut events_of_tick.deaths);
        std::mem::swap(&mut events_of_tick.deaths, &mut crash_deaths);
        server.publish_event(WorldEvent::Tick(TickRecord {
            tick,
            commands: commands.clone(),
            poses: poses.clone(),
            events: events_of_tick,
        }))?;
        std::mem::swap(&mut published, &mut poses);
        ticks_done = tick + 1;
    }

    // The end: agents stop, the recorder learns how it ended.
    let mut batch = perception_out
        .loan_slice_uninit(0)
        .map_err(iox("loan the stop message"))?;
    let mut header = WireHeader::new(KIND_PERCEPTION, tag, ticks_done, u32::MAX);
    header.flags = FLAG_STOP;
    *batch.user_header_mut() = header;
    let batch = batch.write_from_fn(|i| TickSlot {
        perception: Perception::empty(i as u32, goal_types),
        published_pose: PeerPose::default(),
        expected: 0,
        _pad: 0,
    });
    batch.send().map_err(iox("send the stop message"))?;
    doorbell.ring();
    let complete = ticks_done >= scenario.steps;
    if complete {
        // Agents still stopped at the end cannot see it: they are killed.
        for record in faults.finish() {
            if let Some(robot) = record.robot {
                if let Err(e) = server.ask(ticks_done, FaultAction::KillAgent { robot }) {
                    tracing::warn!(robot, "cannot have the stopped agent killed: {e:#}");
                }
            }
            server.publish_event(WorldEvent::Fault(record))?;
        }
    }
    if server.drops.total() > 0 {
        tracing::warn!(drops = ?server.drops, "messages dropped");
    }
    let dropped = server.drops.clone();
    server.publish_event(WorldEvent::Finished {
        ticks: ticks_done,
        complete,
        dropped,
    })?;
    tracing::info!(ticks = ticks_done, complete, "run finished");
    // The recorder maps the events' memory lazily: stay until it has read everything (it lets go
    // of its subscription then), or it could find the memory gone with the world.
    let until = Instant::now() + Duration::from_secs(3);
    while supervised
        && !server.stopped()
        && events.dynamic_config().number_of_subscribers() > 0
        && Instant::now() < until
    {
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(())
}
