//! The process engine: one `world-server` process and one `robot-agent` process per robot,
//! lockstep over iceoryx2; this side spawns them, records what the world reports, supervises them
//! for the world's fault plan (kills, stops, resumes and restarts agents when the world asks, at
//! the tick it asks), stops and reaps them, and removes what the run left in shared memory.
//!
//! At start it removes what earlier runs left when their `cogswarm` died (see
//! [`transport::clean_stale_runs`]). A run's iceoryx2 root and scratch directory are readable and
//! writable by the user only (0700); iceoryx2 creates its shared memory owner-only (0600).

use crate::recorder::Recorder;
use crate::trial::{AgentExits, TrialError, TrialOptions, TrialOutput};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use proto::faults::{CheckpointRecord, FaultAction};
use proto::transport::{self, services};
use proto::wire::{
    codec, DropCounts, EventEnvelope, FaultReply, SupervisorEnvelope, WorldEvent, PROTOCOL_VERSION,
};
use proto::Scenario;
use robot_agent::{checkpoint, CognitiveMapDump};
use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// How long children get to exit after the run ends or is stopped, before they are killed.
const EXIT_GRACE: Duration = Duration::from_secs(2);
/// How often exited agents are reaped during a run (an unreaped agent still looks alive).
const REAP_EVERY: Duration = Duration::from_millis(50);

/// What went wrong in a process run.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    #[error("cannot find the {0} binary next to cogswarm (looked in {1}); build the workspace with `cargo build --release`")]
    MissingBinary(&'static str, String),
    #[error("cannot start {what}: {source}")]
    Spawn {
        what: String,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Transport(#[from] transport::TransportError),
    #[error("the world failed: {0}")]
    WorldFailed(String),
    #[error(
        "the world exited ({status}) at tick {tick}, before the run finished; {agents}; see {log}"
    )]
    WorldDied {
        status: String,
        log: String,
        /// Ticks recorded before it died.
        tick: u64,
        agents: Box<AgentExits>,
    },
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

/// A fresh run id: unique on this machine, never part of any result. It starts with this
/// process's pid in hex (`r<pid>-`), which tells a later run whether its owner is gone.
pub fn new_run_id() -> String {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!(
        "r{:x}-{:x}-{}",
        std::process::id(),
        nanos,
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )
}

/// The directory holding the workspace's binaries: `COGSWARM_BIN_DIR`, else beside this one.
pub fn bin_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("COGSWARM_BIN_DIR") {
        return PathBuf::from(dir);
    }
    let exe = std::env::current_exe().unwrap_or_default();
    let dir = exe.parent().map(Path::to_path_buf).unwrap_or_default();
    // Test binaries live in target/<profile>/deps; the real ones one level up.
    if dir.ends_with("deps") {
        dir.parent().map(Path::to_path_buf).unwrap_or(dir)
    } else {
        dir
    }
}

fn binary(name: &'static str) -> Result<PathBuf, ProcessError> {
    let dir = bin_dir();
    let path = dir.join(name);
    if path.exists() {
        Ok(path)
    } else {
        Err(ProcessError::MissingBinary(name, dir.display().to_string()))
    }
}

/// The directory of the orchestrators' scratch directories (one per run).
fn scratch_base() -> PathBuf {
    std::env::temp_dir().join("cogswarm-runs")
}

/// The processes of one run, killed and reaped when dropped.
struct Swarm {
    world: Child,
    /// By robot id; `None` for an external agent (not started by cogswarm).
    agents: Vec<Option<Child>>,
}

impl Swarm {
    fn all(&mut self) -> impl Iterator<Item = &mut Child> {
        std::iter::once(&mut self.world).chain(self.agents.iter_mut().flatten())
    }

    /// Waits up to `grace` for every child to exit, then kills and reaps the rest.
    fn wind_down(&mut self, grace: Duration) {
        let until = Instant::now() + grace;
        loop {
            let mut running = 0;
            for child in self.all() {
                if matches!(child.try_wait(), Ok(None)) {
                    running += 1;
                }
            }
            if running == 0 || Instant::now() >= until {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        for child in self.all() {
            if matches!(child.try_wait(), Ok(None)) {
                let _ = child.kill();
            }
            let _ = child.wait();
        }
    }

    /// Reaps the agents that exited (so that iceoryx2 sees their nodes dead).
    fn reap_exited(&mut self) {
        for child in self.agents.iter_mut().flatten() {
            let _ = child.try_wait();
        }
    }

    /// After the world's death: gives the agents `grace` to notice and exit, then kills the rest.
    fn watch_agents_exit(&mut self, grace: Duration) -> AgentExits {
        let started = Instant::now();
        let mut running: Vec<usize> = (0..self.agents.len())
            .filter(|&i| {
                self.agents[i]
                    .as_mut()
                    .is_some_and(|c| matches!(c.try_wait(), Ok(None)))
            })
            .collect();
        let mut exits = AgentExits {
            running: running.len(),
            ..AgentExits::default()
        };
        while !running.is_empty() && started.elapsed() < grace {
            running.retain(|&i| {
                let child = self.agents[i].as_mut().expect("a running agent");
                if matches!(child.try_wait(), Ok(None)) {
                    return true;
                }
                exits.exited_on_their_own += 1;
                exits.slowest_exit_ms = Some(started.elapsed().as_secs_f64() * 1e3);
                false
            });
            std::thread::sleep(Duration::from_millis(5));
        }
        for &i in &running {
            tracing::warn!(
                robot = i,
                "the agent did not exit after the world's death: killed"
            );
            if let Some(child) = self.agents[i].as_mut() {
                let _ = child.kill();
                let _ = child.wait();
            }
        }
        exits.killed = running.len();
        exits
    }
}

impl Drop for Swarm {
    fn drop(&mut self) {
        self.wind_down(Duration::ZERO);
    }
}

fn spawn(
    program: &Path,
    args: &[String],
    log: std::fs::File,
    secret: u64,
    what: String,
) -> Result<Child, ProcessError> {
    spawn_with(program, args, log, secret, &[], what)
}

fn spawn_with(
    program: &Path,
    args: &[String],
    log: std::fs::File,
    secret: u64,
    env: &[(&str, String)],
    what: String,
) -> Result<Child, ProcessError> {
    Command::new(program)
        .args(args)
        .envs(env.iter().map(|(k, v)| (*k, v.as_str())))
        .env(transport::SECRET_ENV, secret.to_string())
        .env(transport::PARENT_ENV, std::process::id().to_string())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log)
        // Their own process group: a terminal's Ctrl-C reaches cogswarm only, which stops them.
        .process_group(0)
        .spawn()
        .map_err(|source| ProcessError::Spawn { what, source })
}

fn log_file(path: &Path, append: bool) -> Result<std::fs::File, ProcessError> {
    std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .append(append)
        .truncate(!append)
        .open(path)
        .map_err(|source| ProcessError::Io {
            path: path.display().to_string(),
            source,
        })
}

/// Creates `dir` readable and writable by this user only, and names this process its owner.
fn private_dir(dir: &Path, run_id: &str) -> Result<(), ProcessError> {
    let io = |source| ProcessError::Io {
        path: dir.display().to_string(),
        source,
    };
    if let Some(parent) = dir.parent() {
        if !parent.exists() {
            // Shared by every user's runs, like /tmp.
            match std::fs::DirBuilder::new().mode(0o1777).create(parent) {
                Ok(()) => {
                    let _ =
                        std::fs::set_permissions(parent, std::fs::Permissions::from_mode(0o1777));
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
                Err(e) => return Err(io(e)),
            }
        }
    }
    std::fs::DirBuilder::new()
        .mode(0o700)
        .create(dir)
        .map_err(io)?;
    std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700)).map_err(io)?;
    transport::write_owner_file(dir, run_id).map_err(io)
}

/// Removes what crashed runs left: their iceoryx2 resources and scratch directories.
fn clean_stale() {
    let cleaned = transport::clean_stale_runs();
    if let Ok(entries) = std::fs::read_dir(scratch_base()) {
        for entry in entries.flatten() {
            let id = entry.file_name().to_string_lossy().into_owned();
            let dead = match transport::owner_alive(&entry.path()) {
                Some(alive) => !alive,
                None => transport::run_id_pid(&id)
                    .is_some_and(|pid| !Path::new(&format!("/proc/{pid}")).exists()),
            };
            if dead || cleaned.contains(&id) {
                tracing::info!(run_id = %id, "removing the scratch directory of a crashed run");
                let _ = std::fs::remove_dir_all(entry.path());
            }
        }
    }
}

/// Runs one trial with a world process and one agent process per robot.
pub fn run(scenario: &Scenario, options: &TrialOptions) -> Result<TrialOutput, TrialError> {
    run_attempt(scenario, options, 0)
}

/// Runs attempt `attempt` of one trial with a world process and one agent process per robot.
pub fn run_attempt(
    scenario: &Scenario,
    options: &TrialOptions,
    attempt: u32,
) -> Result<TrialOutput, TrialError> {
    let started = Instant::now();
    clean_stale();
    let run_id = match &options.run_id {
        Some(id) => {
            transport::check_run_id(id).map_err(ProcessError::from)?;
            // A retry cannot reuse the first attempt's resources.
            if attempt > 0 {
                format!("{id}-a{attempt}")
            } else {
                id.clone()
            }
        }
        None => new_run_id(),
    };
    // The agents cogswarm starts get a fresh secret of their own; the user's secret (if any)
    // admits agents started by hand, for the robots left to them only.
    let secret = rand::random::<u64>() | 1;
    let user_secret: Option<u64> = std::env::var(transport::SECRET_ENV)
        .ok()
        .and_then(|v| v.parse().ok());
    transport::claim_run_root(&run_id).map_err(ProcessError::from)?;
    let scratch = scratch_base().join(&run_id);
    let result = private_dir(&scratch, &run_id)
        .map_err(TrialError::from)
        .and_then(|()| {
            run_in(
                scenario,
                options,
                &run_id,
                (secret, user_secret),
                &scratch,
                started,
                attempt,
            )
        });
    transport::remove_run_resources(&run_id);
    let _ = std::fs::remove_dir_all(&scratch);
    result
}

type EventsService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], ()>;

/// What the supervisor needs to act for the world.
struct Supervision<'a> {
    agent_bin: PathBuf,
    logs: &'a Path,
    run_id: &'a str,
    secret: u64,
    maps_dir: Option<PathBuf>,
    checkpoint_dir: Option<PathBuf>,
}

impl Supervision<'_> {
    fn agent_args(&self, robot: usize, resume: bool) -> Vec<String> {
        let mut args = vec![
            "--run-id".to_string(),
            self.run_id.to_string(),
            "--id".to_string(),
            robot.to_string(),
        ];
        if let Some(dir) = &self.maps_dir {
            args.push("--maps-dir".into());
            args.push(dir.display().to_string());
        }
        if let Some(dir) = &self.checkpoint_dir {
            args.push("--checkpoint-dir".into());
            args.push(dir.display().to_string());
            if resume {
                args.push("--resume".into());
            }
        }
        args
    }

    fn spawn_agent(&self, robot: usize, resume: bool) -> Result<Child, ProcessError> {
        let log = log_file(&self.logs.join(format!("robot-{robot}.log")), resume)?;
        spawn(
            &self.agent_bin,
            &self.agent_args(robot, resume),
            log,
            self.secret,
            format!("the agent of robot {robot}"),
        )
    }

    /// Carries out one of the world's fault requests on the swarm.
    fn act(&self, swarm: &mut Swarm, tick: u64, action: FaultAction) -> FaultReply {
        let mut reply = FaultReply {
            id: 0,
            error: None,
            checkpoint: None,
            checkpoint_error: None,
        };
        let signal = |child: &mut Child, signal: i32| -> Result<(), String> {
            if !matches!(child.try_wait(), Ok(None)) {
                return Err("the agent is not running".into());
            }
            // SAFETY: kill(2) on our own, not yet reaped, child.
            if unsafe { libc::kill(child.id() as i32, signal) } != 0 {
                return Err(format!("kill: {}", std::io::Error::last_os_error()));
            }
            Ok(())
        };
        let external =
            |robot: u32| format!("robot {robot}'s agent is external: cogswarm did not start it");
        let result: Result<(), String> = match action {
            FaultAction::KillAgent { robot } => match swarm.agents[robot as usize].as_mut() {
                Some(child) => {
                    if matches!(child.try_wait(), Ok(None)) {
                        let _ = child.kill();
                    }
                    child.wait().map(|_| ()).map_err(|e| e.to_string())
                }
                None => Err(external(robot)),
            },
            FaultAction::StopAgent { robot } => match swarm.agents[robot as usize].as_mut() {
                Some(child) => signal(child, libc::SIGSTOP).map(|()| wait_stopped(child.id())),
                None => Err(external(robot)),
            },
            FaultAction::ResumeAgent { robot } => match swarm.agents[robot as usize].as_mut() {
                Some(child) => signal(child, libc::SIGCONT),
                None => Err(external(robot)),
            },
            FaultAction::RestartAgent { .. } if swarm.agents[action_robot(action)].is_none() => {
                Err(external(action_robot(action) as u32))
            }
            FaultAction::RestartAgent { robot, restart, .. } => {
                let r = robot as usize;
                if let Some(old) = swarm.agents[r].as_mut() {
                    if matches!(old.try_wait(), Ok(None)) {
                        let _ = old.kill();
                    }
                    let _ = old.wait();
                }
                if let Some(dir) = &self.checkpoint_dir {
                    // The very check the agent makes: the same verdict.
                    match checkpoint::read(dir, robot) {
                        Ok(Some((header, _))) => {
                            reply.checkpoint = Some(CheckpointRecord {
                                tick: header.tick,
                                place_cells: header.place_cells,
                                transition_cells: header.transition_cells,
                            });
                        }
                        Ok(None) => {}
                        Err(e) => reply.checkpoint_error = Some(e.to_string()),
                    }
                }
                tracing::info!(robot, tick, restart, checkpoint = ?reply.checkpoint, "restarting the agent");
                match self.spawn_agent(r, true) {
                    Ok(child) => {
                        swarm.agents[r] = Some(child);
                        Ok(())
                    }
                    Err(e) => Err(e.to_string()),
                }
            }
            FaultAction::CrashBody { .. } | FaultAction::KillWorld => {
                Err(format!("{action:?} is not the supervisor's to do"))
            }
        };
        reply.error = result.err();
        reply
    }
}

/// The robot an agent action is about.
fn action_robot(action: FaultAction) -> usize {
    match action {
        FaultAction::KillAgent { robot }
        | FaultAction::StopAgent { robot }
        | FaultAction::ResumeAgent { robot }
        | FaultAction::CrashBody { robot }
        | FaultAction::RestartAgent { robot, .. } => robot as usize,
        FaultAction::KillWorld => usize::MAX,
    }
}

/// Waits (at most 1 s) until process `pid` shows as stopped in /proc.
fn wait_stopped(pid: u32) {
    let until = Instant::now() + Duration::from_secs(1);
    while Instant::now() < until {
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
        let state = stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.trim_start().chars().next());
        if matches!(state, Some('T' | 't') | None) {
            return;
        }
        std::thread::sleep(Duration::from_micros(200));
    }
}

fn run_in(
    scenario: &Scenario,
    options: &TrialOptions,
    run_id: &str,
    (secret, user_secret): (u64, Option<u64>),
    scratch: &Path,
    started: Instant,
    attempt: u32,
) -> Result<TrialOutput, TrialError> {
    let n = scenario.robot_count();
    let logs = options
        .log_dir
        .clone()
        .unwrap_or_else(|| scratch.join("logs"));
    std::fs::create_dir_all(&logs).map_err(|source| ProcessError::Io {
        path: logs.display().to_string(),
        source,
    })?;
    let scenario_path = scratch.join("scenario.toml");
    std::fs::write(&scenario_path, scenario.to_toml_string()).map_err(|source| {
        ProcessError::Io {
            path: scenario_path.display().to_string(),
            source,
        }
    })?;
    let maps_dir = scratch.join("maps");
    let checkpoint_dir = scenario
        .faults
        .checkpoints()
        .then(|| scratch.join("checkpoints"));
    if let Some(dir) = &checkpoint_dir {
        std::fs::create_dir_all(dir).map_err(|source| ProcessError::Io {
            path: dir.display().to_string(),
            source,
        })?;
    }

    // The recorder's node and subscriber exist before the world starts its clock: the world
    // waits for them.
    let config = transport::run_config(run_id).map_err(ProcessError::from)?;
    let node = transport::create_node(&config, "recorder").map_err(ProcessError::from)?;
    transport::restrict_shm(run_id);

    let world_log = logs.join("world.log");
    let mut world_args = vec![
        "--scenario".into(),
        scenario_path.display().to_string(),
        "--run-id".into(),
        run_id.into(),
        "--attempt".into(),
        attempt.to_string(),
    ];
    for k in &options.external_agents {
        world_args.push("--external".into());
        world_args.push(k.to_string());
    }
    let external_secret: Vec<(&str, String)> = user_secret
        .map(|s| (transport::EXTERNAL_SECRET_ENV, s.to_string()))
        .into_iter()
        .collect();
    let world = spawn_with(
        &binary("world-server")?,
        &world_args,
        log_file(&world_log, false)?,
        secret,
        &external_secret,
        "the world".into(),
    )?;
    let mut swarm = Swarm {
        world,
        agents: Vec::with_capacity(n),
    };
    let supervision = Supervision {
        agent_bin: binary("robot-agent")?,
        logs: &logs,
        run_id,
        secret,
        maps_dir: options.dump_maps.then(|| maps_dir.clone()),
        checkpoint_dir: checkpoint_dir.clone(),
    };
    let events = open_bytes_service(&node, run_id, services::EVENTS, &mut swarm, &world_log)?;
    let subscriber = events
        .subscriber_builder()
        .buffer_size(256)
        .create()
        .map_err(|e| {
            ProcessError::from(transport::TransportError::iceoryx("events subscriber", e))
        })?;
    let supervisor_service =
        open_bytes_service(&node, run_id, services::SUPERVISOR, &mut swarm, &world_log)?;
    let supervisor: Publisher<ipc::Service, [u8], ()> = supervisor_service
        .publisher_builder()
        .initial_max_slice_len(1024)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(|e| {
            ProcessError::from(transport::TransportError::iceoryx(
                "supervisor publisher",
                e,
            ))
        })?;
    // Every service exists now: no other user may write into the run's shared memory.
    transport::restrict_shm(run_id);
    // The agents start once the world's services exist: they join at once, in robot-id order of
    // their start, rather than racing each other (and any process started by hand) in retries.
    for id in 0..n {
        if options.external_agents.contains(&(id as u32)) {
            tracing::info!(robot = id, run_id, "waiting for an external agent to join");
            swarm.agents.push(None);
            continue;
        }
        let child = supervision.spawn_agent(id, false)?;
        swarm.agents.push(Some(child));
    }

    let tag = transport::run_tag(run_id);
    let mut recorder = Recorder::new(scenario, options.trajectory_every);
    let mut dropped = DropCounts::default();
    let mut stop_sent = false;
    let mut stop_deadline = None;
    let mut finished = false;
    let mut last_reap = Instant::now();
    while !finished {
        if options.stop.load(Ordering::Relaxed) && !stop_sent {
            // SAFETY: kill(2) on our own child's pid.
            unsafe {
                libc::kill(swarm.world.id() as i32, libc::SIGTERM);
            }
            stop_sent = true;
            stop_deadline = Some(Instant::now() + EXIT_GRACE);
        }
        let mut got_any = false;
        while let Some(sample) = subscriber.receive().map_err(|e| {
            ProcessError::from(transport::TransportError::iceoryx("receive events", e))
        })? {
            got_any = true;
            let envelope = match codec::decode::<EventEnvelope>(sample.payload()) {
                Ok(e) if e.protocol == PROTOCOL_VERSION && e.run_tag == tag => e,
                Ok(_) | Err(_) => {
                    dropped.malformed += 1;
                    continue;
                }
            };
            drop(sample);
            match envelope.event {
                WorldEvent::Started { robots } => {
                    tracing::info!(robots, run_id, "every agent joined, tick 0");
                }
                WorldEvent::Refused { robot, reason } => {
                    tracing::warn!(robot, %reason, "the world refused an agent");
                }
                WorldEvent::Tick(record) => {
                    recorder.record_tick(
                        record.tick,
                        &record.commands,
                        &record.poses,
                        &record.events,
                    );
                    if let Some(progress) = &options.progress {
                        progress(record.tick + 1);
                    }
                }
                WorldEvent::Fault(record) => {
                    tracing::info!(?record, "fault");
                    recorder.record_fault(record);
                }
                WorldEvent::FaultRequest {
                    tick,
                    action: FaultAction::KillWorld,
                    ..
                } => {
                    tracing::warn!(tick, "killing the world, as the fault plan says");
                    let _ = swarm.world.kill();
                    let _ = swarm.world.wait();
                    let agents = swarm.watch_agents_exit(EXIT_GRACE);
                    tracing::warn!(tick, %agents, "the world is dead");
                    return Err(TrialError::WorldKilled {
                        tick,
                        agents: Some(Box::new(agents)),
                    });
                }
                WorldEvent::FaultRequest { id, tick, action } => {
                    let mut reply = supervision.act(&mut swarm, tick, action);
                    reply.id = id;
                    if let Some(e) = &reply.error {
                        tracing::warn!(?action, tick, %e, "a fault request failed");
                    }
                    let bytes = codec::encode(&SupervisorEnvelope {
                        protocol: PROTOCOL_VERSION,
                        run_tag: tag,
                        secret,
                        reply,
                    });
                    let sent = supervisor
                        .loan_slice_uninit(bytes.len())
                        .map(|s| s.write_from_slice(&bytes))
                        .map_err(|e| format!("{e:?}"))
                        .and_then(|s| s.send().map_err(|e| format!("{e:?}")));
                    if let Err(e) = sent {
                        return Err(ProcessError::from(transport::TransportError::iceoryx(
                            "answer the world",
                            e,
                        ))
                        .into());
                    }
                }
                WorldEvent::Finished { dropped: d, .. } => {
                    dropped.add(&d);
                    finished = true;
                    break;
                }
                WorldEvent::Failed { reason } => {
                    return Err(ProcessError::WorldFailed(reason).into());
                }
            }
        }
        if finished {
            break;
        }
        if last_reap.elapsed() >= REAP_EVERY {
            swarm.reap_exited();
            last_reap = Instant::now();
        }
        if !got_any {
            if let Ok(Some(status)) = swarm.world.try_wait() {
                // Drain what it published before exiting, then give up.
                if subscriber.has_samples().unwrap_or(false) {
                    continue;
                }
                if stop_sent {
                    break;
                }
                let agents = swarm.watch_agents_exit(EXIT_GRACE);
                return Err(ProcessError::WorldDied {
                    status: status.to_string(),
                    log: world_log.display().to_string(),
                    tick: recorder.ticks_done(),
                    agents: Box::new(agents),
                }
                .into());
            }
            if stop_deadline.is_some_and(|d| Instant::now() > d) {
                tracing::warn!("the world did not stop in time; killing the swarm");
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    // Let go of the events first: the world waits for that to exit.
    drop(subscriber);
    drop(events);
    swarm.wind_down(EXIT_GRACE);
    drop(supervisor);
    drop(supervisor_service);
    drop(node);

    let maps = if options.dump_maps {
        Some(read_maps(&maps_dir, n)?)
    } else {
        None
    };
    let summary = recorder.summary("process", started.elapsed().as_secs_f64());
    Ok(TrialOutput {
        summary,
        modes: recorder.modes().to_vec(),
        maps,
        trajectories: recorder.trajectories().to_vec(),
        dropped: Some(dropped),
        faults: recorder.faults().to_vec(),
        attempt,
    })
}

/// Opens one of the world's byte services, waiting for the world to create it.
fn open_bytes_service(
    node: &Node<ipc::Service>,
    run_id: &str,
    service: &str,
    swarm: &mut Swarm,
    world_log: &Path,
) -> Result<EventsService, ProcessError> {
    let name = transport::service_name(run_id, service)?;
    let until = Instant::now() + Duration::from_secs(30);
    loop {
        match node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .open()
        {
            Ok(service) => return Ok(service),
            Err(e) => {
                if let Ok(Some(status)) = swarm.world.try_wait() {
                    let agents = swarm.watch_agents_exit(EXIT_GRACE);
                    return Err(ProcessError::WorldDied {
                        status: status.to_string(),
                        log: world_log.display().to_string(),
                        tick: 0,
                        agents: Box::new(agents),
                    });
                }
                if Instant::now() > until {
                    return Err(transport::TransportError::iceoryx(
                        format!("open the {service} service"),
                        e,
                    )
                    .into());
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
}

/// Reads the maps the agents wrote when they stopped. An agent killed by a fault (and not
/// restarted) wrote none: its robot has no map.
fn read_maps(dir: &Path, n: usize) -> Result<Vec<CognitiveMapDump>, ProcessError> {
    let mut maps = Vec::with_capacity(n);
    for id in 0..n {
        let path = dir.join(format!("robot-{id}.json"));
        let io = |source| ProcessError::Io {
            path: path.display().to_string(),
            source,
        };
        let text = match std::fs::read(&path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
            Err(e) => return Err(io(e)),
        };
        maps.push(
            serde_json::from_slice(&text)
                .map_err(|e| io(std::io::Error::new(std::io::ErrorKind::InvalidData, e)))?,
        );
    }
    Ok(maps)
}
