//! `world-server`: serves one world for one run over iceoryx2.
//!
//! It creates every service of the run with limits sized for the population, admits one agent
//! per robot (checking the run's secret and refusing a second claim of an id), waits until every
//! agent and the recorder are connected, then runs the lockstep clock: publish the perceptions of
//! tick t, gather every live robot's command for t, apply them in robot-id order, publish the
//! tick's record, go on to t+1.

use anyhow::{bail, Context, Result};
use clap::Parser;
use iceoryx2::prelude::*;
use proto::transport::{self, services, TransportError};
use proto::wire::{
    codec, join_id, AgentMessage, Control, ControlEnvelope, DropCounts, EventEnvelope, TickRecord,
    TickSlot, WireHeader, WorldEvent, FLAG_STOP, KIND_COMMAND, KIND_JOIN, KIND_PERCEPTION,
    PROTOCOL_VERSION,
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
    /// How long to wait for a robot's command before checking that its agent lives (ms).
    #[arg(long, default_value_t = 2000)]
    deadline_ms: u64,
    /// A live agent that sends no command for this long is given up on (its body crashes) (ms).
    #[arg(long, default_value_t = 30_000)]
    hang_ms: u64,
    /// How long to wait for every agent and the recorder to connect (s).
    #[arg(long, default_value_t = 60)]
    connect_timeout_s: u64,
    /// Start without waiting for a recorder (nobody gathers the results).
    #[arg(long)]
    no_recorder: bool,
}

fn main() -> std::process::ExitCode {
    transport::exit_with_parent();
    let filter = tracing_subscriber::EnvFilter::try_from_env("COGSWARM_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    transport::set_iceoryx_log_level(false);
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

/// What the world knows of the agent driving one robot.
#[derive(Clone, Copy, Debug)]
struct Agent {
    node: u128,
    command_publisher: u128,
}

fn iox<E: std::fmt::Debug>(what: &str) -> impl FnOnce(E) -> TransportError + '_ {
    move |e| TransportError::iceoryx(what, e)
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
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("cannot install the signal handler")?;
    }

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
    let perception_event = node
        .service_builder(&name(services::PERCEPTION)?)
        .event()
        .max_listeners(n + 4)
        .max_notifiers(2)
        .max_nodes(nodes)
        .create()
        .map_err(iox("create the perception event"))?;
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

    let perception_out = perception
        .publisher_builder()
        .initial_max_slice_len(n)
        .create()
        .map_err(iox("perception publisher"))?;
    let perception_notifier = perception_event
        .notifier_builder()
        .create()
        .map_err(iox("perception notifier"))?;
    let command_in = command
        .subscriber_builder()
        .create()
        .map_err(iox("command subscriber"))?;
    let command_listener = command_event
        .listener_builder()
        .create()
        .map_err(iox("command listener"))?;
    let control_out = control
        .publisher_builder()
        .initial_max_slice_len(4096)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(iox("control publisher"))?;
    let events_out = events
        .publisher_builder()
        .initial_max_slice_len(16 * 1024)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(iox("events publisher"))?;

    let send_bytes = |publisher: &iceoryx2::port::publisher::Publisher<ipc::Service, [u8], ()>,
                      bytes: &[u8]|
     -> Result<()> {
        let sample = publisher
            .loan_slice_uninit(bytes.len())
            .map_err(iox("loan a message"))?;
        let sample = sample.write_from_slice(bytes);
        sample.send().map_err(iox("send a message"))?;
        Ok(())
    };
    let publish_event = |event: WorldEvent| -> Result<()> {
        let envelope = EventEnvelope {
            protocol: PROTOCOL_VERSION,
            run_tag: tag,
            event,
        };
        send_bytes(&events_out, &codec::encode(&envelope))
    };
    let publish_control = |control: Control| -> Result<()> {
        let envelope = ControlEnvelope {
            protocol: PROTOCOL_VERSION,
            run_tag: tag,
            control,
        };
        send_bytes(&control_out, &codec::encode(&envelope))
    };

    // Admission: one agent per robot, every port connected, the recorder listening. Joins are
    // answered during the run too: a second claim of a robot is refused.
    let mut drops = DropCounts::default();
    let mut agents: Vec<Option<Agent>> = vec![None; n];
    let answer_join = |agents: &mut [Option<Agent>], message: &AgentMessage, origin: u128| -> Result<()> {
        let robot = message.header.robot_id;
        let node_id = join_id(message.node_id);
        let refusal = if robot as usize >= n {
            Some(format!("no robot {robot} in this run (robots are 0..{n})"))
        } else if secret != 0 && message.secret != secret {
            Some("the run's secret does not match".to_string())
        } else {
            match agents[robot as usize] {
                Some(a) if a.node != node_id => {
                    Some(format!("robot {robot} is already driven by another agent"))
                }
                _ => None,
            }
        };
        match refusal {
            Some(reason) => {
                tracing::warn!(robot, %reason, "join refused");
                publish_control(Control::JoinRefused {
                    robot,
                    node: message.node_id,
                    reason: reason.clone(),
                })?;
                publish_event(WorldEvent::Refused { robot, reason })
            }
            None => {
                agents[robot as usize] = Some(Agent {
                    node: node_id,
                    command_publisher: origin,
                });
                publish_control(Control::JoinAccepted {
                    robot,
                    node: message.node_id,
                    scenario: Box::new(scenario.clone()),
                })
            }
        }
    };
    let started = Instant::now();
    tracing::info!(run_id, robots = n, "waiting for agents");
    loop {
        if stop.load(Ordering::SeqCst) {
            bail!("stopped before every agent joined");
        }
        while let Some(sample) = command_in.receive().map_err(iox("receive a join"))? {
            let message = *sample.payload();
            if drops.admit(&message.header, tag, KIND_JOIN) {
                answer_join(&mut agents, &message, sample.origin().value())?;
            }
        }
        let joined = agents.iter().filter(|a| a.is_some()).count();
        let connected = perception.dynamic_config().number_of_subscribers() >= n
            && perception_event.dynamic_config().number_of_listeners() >= n;
        let recorder = args.no_recorder || events.dynamic_config().number_of_subscribers() >= 1;
        if joined == n && connected && recorder {
            break;
        }
        if started.elapsed() > Duration::from_secs(args.connect_timeout_s) {
            let reason = format!(
                "after {} s only {joined} of {n} agents joined (recorder connected: {recorder})",
                args.connect_timeout_s
            );
            let _ = publish_event(WorldEvent::Failed {
                reason: reason.clone(),
            });
            bail!(reason);
        }
        let _ = command_listener.timed_wait(|_| {}, Duration::from_millis(5));
    }
    publish_event(WorldEvent::Started { robots: n as u32 })?;
    tracing::info!(
        seconds = started.elapsed().as_secs_f64(),
        "every agent joined"
    );

    // The lockstep clock.
    let goal_types = world.goal_types();
    let deadline = Duration::from_millis(args.deadline_ms);
    let hang = Duration::from_millis(args.hang_ms);
    let mut commands: Vec<Option<Command>> = vec![None; n];
    let mut poses: Vec<PeerPose> = vec![PeerPose::default(); n];
    // The poses the robots published for the previous tick, relayed in the next batch.
    let mut published: Vec<PeerPose> = vec![PeerPose::default(); n];
    let mut crashed = vec![false; n];
    let mut ticks_done = 0;
    for tick in 0..scenario.steps {
        if stop.load(Ordering::SeqCst) {
            break;
        }
        let mut batch = perception_out
            .loan_slice_uninit(n)
            .map_err(iox("loan a perception batch"))?;
        *batch.user_header_mut() = WireHeader::new(KIND_PERCEPTION, tag, tick, u32::MAX);
        let batch = batch.write_from_fn(|i| {
            let mut perception = Perception::empty(i as u32, goal_types);
            world.perceive(i as u32, &mut perception);
            TickSlot {
                perception,
                published_pose: published[i],
            }
        });
        batch.send().map_err(iox("send the perceptions"))?;
        perception_notifier
            .notify()
            .map_err(iox("notify the perceptions"))?;

        commands.iter_mut().for_each(|c| *c = None);
        poses.iter_mut().for_each(|p| *p = PeerPose::default());
        let expected: Vec<usize> = (0..n)
            .filter(|&i| world.bodies()[i].is_alive() && !crashed[i])
            .collect();
        let mut missing = expected.len();
        let tick_started = Instant::now();
        let mut next_check = deadline;
        let mut crash_deaths = Vec::new();
        while missing > 0 {
            while let Some(sample) = command_in.receive().map_err(iox("receive a command"))? {
                let message = *sample.payload();
                if message.header.kind == KIND_JOIN && message.header.protocol == PROTOCOL_VERSION {
                    if drops.admit(&message.header, tag, KIND_JOIN) {
                        answer_join(&mut agents, &message, sample.origin().value())?;
                    }
                    continue;
                }
                if !drops.admit(&message.header, tag, KIND_COMMAND) {
                    continue;
                }
                if message.header.tick != tick || message.command.tick != tick {
                    drops.wrong_tick += 1;
                    continue;
                }
                let robot = message.header.robot_id as usize;
                let owner = agents.get(robot).copied().flatten();
                if owner.is_none_or(|a| a.command_publisher != sample.origin().value())
                    || message.command.robot_id as usize != robot
                    || message.pose.robot_id as usize != robot
                {
                    drops.wrong_robot += 1;
                    continue;
                }
                if commands[robot].is_none() && expected.contains(&robot) {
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
                let dead = transport::reap_dead_nodes(&config);
                for &robot in &expected {
                    let Some(agent) = agents[robot] else { continue };
                    if commands[robot].is_none() && (dead.contains(&agent.node) || waited >= hang) {
                        tracing::warn!(
                            robot,
                            tick,
                            agent_dead = dead.contains(&agent.node),
                            "agent lost: its body crashes"
                        );
                        crashed[robot] = true;
                        if let Some(death) = world.crash(robot as u32) {
                            crash_deaths.push(death);
                        }
                        missing -= 1;
                    }
                }
                next_check = waited + deadline;
                continue;
            }
            let _ = command_listener.timed_wait(|_| {}, (next_check - waited).min(deadline));
        }
        let mut events_of_tick = world.step(&commands);
        crash_deaths.append(&mut events_of_tick.deaths);
        events_of_tick.deaths = crash_deaths;
        publish_event(WorldEvent::Tick(TickRecord {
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
    });
    batch.send().map_err(iox("send the stop message"))?;
    perception_notifier
        .notify()
        .map_err(iox("notify the stop message"))?;
    let complete = ticks_done >= scenario.steps;
    if drops.total() > 0 {
        tracing::warn!(?drops, "messages dropped");
    }
    publish_event(WorldEvent::Finished {
        ticks: ticks_done,
        complete,
        dropped: drops,
    })?;
    tracing::info!(ticks = ticks_done, complete, "run finished");
    Ok(())
}
