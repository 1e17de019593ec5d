//! `robot-agent`: one robot's brain in its own process, wired to the world and its peers over
//! iceoryx2.
//!
//! It joins the run (naming its robot id, with the run's secret), receives the scenario from the
//! world, then each tick: reads its slot of the perception batch, reads the poses its peers
//! published for the previous tick, steps its brain, publishes its own pose and its command.
//!
//! With `--checkpoint-dir` it writes a checkpoint of its brain there every
//! `faults.checkpoint_every` ticks, before it sends the command of that tick (so the world holds
//! the command only once the checkpoint is whole); with `--resume` it starts from that checkpoint
//! (a corrupt or foreign one is refused with the reason, and the brain starts with an empty map).

use anyhow::{anyhow, bail, Context, Result};
use clap::Parser;
use iceoryx2::prelude::*;
use proto::doorbell::Doorbell;
use proto::transport::{self, iox, services, TransportError};
use proto::wire::{
    codec, split_id, AgentMessage, Control, ControlEnvelope, DropCounts, PoseMessage, TickSlot,
    WireHeader, FLAG_STOP, KIND_COMMAND, KIND_JOIN, KIND_PERCEPTION, KIND_POSE, PROTOCOL_VERSION,
};
use proto::Scenario;
use robot_agent::{checkpoint, Brain, BrainConfig};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(
    name = "robot-agent",
    version,
    about = "Run one cogswarm robot's brain over iceoryx2"
)]
struct Args {
    /// Run id of the world to join.
    #[arg(long)]
    run_id: String,
    /// The robot this agent drives.
    #[arg(long)]
    id: u32,
    /// Write the cognitive map to DIR/robot-<id>.json when the robot dies or the run ends.
    #[arg(long, value_name = "DIR")]
    maps_dir: Option<PathBuf>,
    /// Give up joining after this long (s).
    #[arg(long, default_value_t = 60)]
    connect_timeout_s: u64,
    /// Check that the world lives after this long without a tick (ms).
    #[arg(long, default_value_t = 1000)]
    world_timeout_ms: u64,
    /// Write a checkpoint of the brain to DIR/robot-<id>.ckpt every `faults.checkpoint_every`
    /// ticks.
    #[arg(long, value_name = "DIR")]
    checkpoint_dir: Option<PathBuf>,
    /// Start from the checkpoint in --checkpoint-dir (a restart after a fault).
    #[arg(long, requires = "checkpoint_dir")]
    resume: bool,
}

/// Exit code of an agent whose join was refused.
const EXIT_REFUSED: u8 = 2;

fn main() -> std::process::ExitCode {
    transport::start_process("warn");
    let args = Args::parse();
    match run(&args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            let refused = e.downcast_ref::<Refused>().is_some();
            eprintln!("robot-agent {}: error: {e:#}", args.id);
            std::process::ExitCode::from(if refused { EXIT_REFUSED } else { 1 })
        }
    }
}

/// The world refused this agent's join.
#[derive(Debug, thiserror::Error)]
#[error("the world refused robot {robot}: {reason}")]
struct Refused {
    robot: u32,
    reason: String,
}

/// Retries `open` until the world has created the service or `deadline` passes.
fn open_retrying<T, E: std::fmt::Debug>(
    what: &str,
    deadline: Instant,
    mut open: impl FnMut() -> Result<T, E>,
) -> Result<T> {
    loop {
        match open() {
            Ok(v) => return Ok(v),
            Err(e) if Instant::now() < deadline => {
                tracing::debug!(what, ?e, "not there yet");
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => return Err(TransportError::iceoryx(what, e).into()),
        }
    }
}

fn run(args: &Args) -> Result<()> {
    let run_id = args.run_id.as_str();
    let id = args.id;
    let tag = transport::run_tag(run_id);
    let secret: u64 = match std::env::var(transport::SECRET_ENV) {
        Ok(v) => v
            .parse()
            .with_context(|| format!("{} is not a number", transport::SECRET_ENV))?,
        Err(_) => 0,
    };
    let config = transport::run_config(run_id)?;
    let node = transport::create_node(&config, &format!("robot-{id}"))?;
    let deadline = Instant::now() + Duration::from_secs(args.connect_timeout_s);
    let name = |s: &str| transport::service_name(run_id, s);

    let perception = open_retrying("open the perception service", deadline, || {
        node.service_builder(&name(services::PERCEPTION).expect("valid name"))
            .publish_subscribe::<[TickSlot]>()
            .user_header::<WireHeader>()
            .open()
    })?;
    let command = open_retrying("open the command service", deadline, || {
        node.service_builder(&name(services::COMMAND).expect("valid name"))
            .publish_subscribe::<AgentMessage>()
            .open()
    })?;
    let command_event = open_retrying("open the command event", deadline, || {
        node.service_builder(&name(services::COMMAND).expect("valid name"))
            .event()
            .open()
    })?;
    let pose = open_retrying("open the pose service", deadline, || {
        node.service_builder(&name(services::POSE).expect("valid name"))
            .publish_subscribe::<PoseMessage>()
            .open()
    })?;
    let control = open_retrying("open the control service", deadline, || {
        node.service_builder(&name(services::CONTROL).expect("valid name"))
            .publish_subscribe::<[u8]>()
            .open()
    })?;

    let perception_in = perception
        .subscriber_builder()
        .create()
        .map_err(iox("perception subscriber"))?;
    // The world makes its doorbell just after its first service. Its ring count is read before
    // the join: the first batch may be rung before the join's answer is read.
    let doorbell = open_retrying("open the run's doorbell", deadline, || {
        Doorbell::open(run_id)
    })?;
    let mut rings = doorbell.rings();
    let command_out = command
        .publisher_builder()
        .create()
        .map_err(iox("command publisher"))?;
    let command_notifier = command_event
        .notifier_builder()
        .create()
        .map_err(iox("command notifier"))?;
    let pose_out = pose
        .publisher_builder()
        .create()
        .map_err(iox("pose publisher"))?;
    let control_in = control
        .subscriber_builder()
        .create()
        .map_err(iox("control subscriber"))?;

    // Join: ask for the body until the world answers.
    let node_id = split_id(node.id().value());
    let join = AgentMessage {
        header: WireHeader::new(KIND_JOIN, tag, 0, id),
        secret,
        node_id,
        pose_publisher: split_id(pose_out.id().value()),
        ..AgentMessage::default()
    };
    let mut scenario: Option<(Scenario, u64)> = None;
    let mut last_join = None::<Instant>;
    let mut drops = DropCounts::default();
    while scenario.is_none() {
        if Instant::now() > deadline {
            bail!("no answer from the world of run {run_id} to the join of robot {id}");
        }
        // Only once the world subscribes (a message sent before is lost), then every 200 ms.
        let world_listens = command.dynamic_config().number_of_subscribers() > 0;
        if world_listens && last_join.is_none_or(|t| t.elapsed() > Duration::from_millis(200)) {
            command_out
                .send_copy(join)
                .map_err(iox("send the join request"))?;
            command_notifier.notify().map_err(iox("notify the join"))?;
            last_join = Some(Instant::now());
        }
        while let Some(control) = receive_control(&control_in, tag, &mut drops)? {
            match control {
                Control::JoinAccepted {
                    robot,
                    node,
                    tick,
                    scenario_toml,
                } if robot == id && node == node_id => {
                    let s = Scenario::from_toml_str(&scenario_toml, "the world's scenario")
                        .context("the world sent a scenario this agent cannot use")?;
                    scenario = Some((s, tick));
                }
                Control::JoinRefused {
                    robot,
                    node,
                    reason,
                } if robot == id && node == node_id => return Err(Refused { robot, reason }.into()),
                _ => {}
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let (scenario, first_tick) = scenario.expect("joined");
    tracing::info!(robot = id, run_id, tick = first_tick, "joined");
    let fresh = || {
        Brain::new(
            id,
            BrainConfig::for_robot(&scenario, id),
            scenario.seed,
            scenario.trial,
        )
    };
    let mut brain = match (&args.checkpoint_dir, args.resume) {
        (Some(dir), true) => match checkpoint::read(dir, id) {
            Ok(Some((header, brain))) => {
                tracing::info!(
                    robot = id,
                    checkpoint_tick = header.tick,
                    place_cells = header.place_cells,
                    "resumed from the checkpoint"
                );
                brain
            }
            Ok(None) => {
                tracing::info!(robot = id, "no checkpoint yet: starting with an empty map");
                fresh()
            }
            Err(e) => {
                tracing::error!(
                    robot = id,
                    "refused the checkpoint {}: {e}; starting with an empty map",
                    checkpoint::path(dir, id).display()
                );
                fresh()
            }
        },
        _ => fresh(),
    };
    let checkpoints = args
        .checkpoint_dir
        .as_ref()
        .map(|dir| (dir.clone(), scenario.faults.checkpoint_every));

    // The lockstep loop: the batch of tick t holds this robot's perception and the poses its
    // peers published for tick t-1.
    let mut next_tick = first_tick;
    // Since when no batch came (None while they come).
    let mut silent_since: Option<Instant> = None;
    loop {
        doorbell.wait_past(rings, Duration::from_millis(100));
        rings = doorbell.rings();
        let mut batch = None;
        while let Some(sample) = perception_in
            .receive()
            .map_err(iox("receive perceptions"))?
        {
            if !drops.admit(sample.user_header(), tag, KIND_PERCEPTION) {
                continue;
            }
            batch = Some(sample);
        }
        let Some(batch) = batch else {
            let since = *silent_since.get_or_insert_with(Instant::now);
            if since.elapsed() > Duration::from_millis(args.world_timeout_ms) {
                if transport::node_alive(&config, "world") == Some(false) {
                    bail!("the world of run {run_id} is gone");
                }
                silent_since = None;
            }
            continue;
        };
        silent_since = None;
        let header = *batch.user_header();
        if header.flags & FLAG_STOP != 0 {
            tracing::info!(robot = id, tick = header.tick, "the run is over");
            break;
        }
        // A tick ahead is normal after a stop (SIGSTOP): the world went on without this robot.
        if header.tick < next_tick {
            drops.wrong_tick += 1;
            continue;
        }
        let tick = header.tick;
        next_tick = tick + 1;
        let slots = batch.payload();
        let Some(slot) = slots.get(id as usize) else {
            bail!("the perception batch of tick {tick} has no slot for robot {id}");
        };
        if slot.expected == 0 {
            // The world does not expect this robot this tick (it was stopped): skip it.
            continue;
        }
        if slot.perception.robot_id != id {
            drops.wrong_robot += 1;
            continue;
        }
        if slot.perception.alive == 0 {
            tracing::info!(robot = id, tick, "the body died");
            break;
        }
        // The brain reads its perception and its peers' poses in the batch, in shared memory.
        let out = brain.step_reading(&slot.perception, slots);
        drop(batch);
        if let Some((dir, every)) = &checkpoints {
            if let Some(label) = proto::faults::checkpoint_after(tick, *every) {
                if let Err(e) = checkpoint::write(dir, &brain, label) {
                    tracing::warn!(robot = id, tick, "cannot write a checkpoint: {e}");
                }
            }
        }
        pose_out
            .send_copy(PoseMessage {
                header: WireHeader::new(KIND_POSE, tag, tick, id),
                pose: out.pose,
            })
            .map_err(iox("publish the pose"))?;
        command_out
            .send_copy(AgentMessage {
                header: WireHeader::new(KIND_COMMAND, tag, tick, id),
                command: out.command,
                pose: out.pose,
                ..AgentMessage::default()
            })
            .map_err(iox("send the command"))?;
        doorbell.answer(tick);
    }
    if drops.total() > 0 {
        tracing::warn!(robot = id, ?drops, "messages dropped");
    }
    if let Some(dir) = &args.maps_dir {
        write_map(dir, &brain)?;
    }
    Ok(())
}

/// The next control message of this run, if any (others are dropped and counted).
fn receive_control(
    subscriber: &iceoryx2::port::subscriber::Subscriber<ipc::Service, [u8], ()>,
    tag: u64,
    drops: &mut DropCounts,
) -> Result<Option<Control>> {
    while let Some(sample) = subscriber
        .receive()
        .map_err(iox("receive control messages"))?
    {
        match codec::decode::<ControlEnvelope>(sample.payload()) {
            Ok(envelope) if envelope.protocol != PROTOCOL_VERSION => drops.wrong_protocol += 1,
            Ok(envelope) if envelope.run_tag != tag => drops.wrong_run += 1,
            Ok(envelope) => return Ok(Some(envelope.control)),
            Err(e) => {
                tracing::warn!(%e, "undecodable control message dropped");
                drops.malformed += 1;
            }
        }
    }
    Ok(None)
}

/// Writes the brain's cognitive map atomically to DIR/robot-<id>.json.
fn write_map(dir: &std::path::Path, brain: &Brain) -> Result<()> {
    let path = dir.join(format!("robot-{}.json", brain.id()));
    let json = serde_json::to_vec(&brain.dump()).map_err(|e| anyhow!("{e}"))?;
    proto::files::write_atomic(&path, &json)
        .with_context(|| format!("{}: cannot write", path.display()))
}
