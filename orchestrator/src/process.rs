//! The process engine: one `world-server` process and one `robot-agent` process per robot,
//! lockstep over iceoryx2; this side spawns them, records what the world reports, stops and reaps
//! them, and removes what the run left in shared memory.

use crate::recorder::Recorder;
use crate::trial::{TrialError, TrialOptions, TrialOutput};
use iceoryx2::prelude::*;
use proto::transport::{self, services};
use proto::wire::{codec, DropCounts, EventEnvelope, WorldEvent, PROTOCOL_VERSION};
use proto::Scenario;
use robot_agent::CognitiveMapDump;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// How long children get to exit after the run ends or is stopped, before they are killed.
const EXIT_GRACE: Duration = Duration::from_secs(2);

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
    #[error("the world exited ({status}) before the run finished; see {log}")]
    WorldDied { status: String, log: String },
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

/// A fresh run id: unique on this machine, never part of any result.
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

/// The processes of one run, killed and reaped when dropped.
struct Swarm {
    world: Child,
    agents: Vec<Child>,
}

impl Swarm {
    fn all(&mut self) -> impl Iterator<Item = &mut Child> {
        std::iter::once(&mut self.world).chain(self.agents.iter_mut())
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
}

impl Drop for Swarm {
    fn drop(&mut self) {
        self.wind_down(Duration::ZERO);
    }
}

fn spawn(
    program: &Path,
    args: &[String],
    log: &Path,
    secret: u64,
    what: String,
) -> Result<Child, ProcessError> {
    let log_file = std::fs::File::create(log).map_err(|source| ProcessError::Io {
        path: log.display().to_string(),
        source,
    })?;
    Command::new(program)
        .args(args)
        .env(transport::SECRET_ENV, secret.to_string())
        .env(transport::PARENT_ENV, std::process::id().to_string())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log_file)
        // Their own process group: a terminal's Ctrl-C reaches cogswarm only, which stops them.
        .process_group(0)
        .spawn()
        .map_err(|source| ProcessError::Spawn { what, source })
}

/// Runs one trial with a world process and one agent process per robot.
pub fn run(scenario: &Scenario, options: &TrialOptions) -> Result<TrialOutput, TrialError> {
    let started = Instant::now();
    let run_id = match &options.run_id {
        Some(id) => {
            transport::check_run_id(id).map_err(ProcessError::from)?;
            id.clone()
        }
        None => new_run_id(),
    };
    let secret = match std::env::var(transport::SECRET_ENV) {
        Ok(v) => v.parse().unwrap_or_else(|_| rand::random::<u64>() | 1),
        Err(_) => rand::random::<u64>() | 1,
    };
    let scratch = std::env::temp_dir().join("cogswarm-runs").join(&run_id);
    let io_err = |path: &Path| {
        let path = path.display().to_string();
        move |source| ProcessError::Io { path, source }
    };
    std::fs::create_dir_all(&scratch).map_err(io_err(&scratch))?;
    let result = run_in(scenario, options, &run_id, secret, &scratch, started);
    transport::remove_run_resources(&run_id);
    let _ = std::fs::remove_dir_all(&scratch);
    result
}

fn run_in(
    scenario: &Scenario,
    options: &TrialOptions,
    run_id: &str,
    secret: u64,
    scratch: &Path,
    started: Instant,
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

    // The recorder's node and subscriber exist before the world starts its clock: the world
    // waits for them.
    let config = transport::run_config(run_id).map_err(ProcessError::from)?;
    let node = transport::create_node(&config, "recorder").map_err(ProcessError::from)?;

    let world_log = logs.join("world.log");
    let world = spawn(
        &binary("world-server")?,
        &[
            "--scenario".into(),
            scenario_path.display().to_string(),
            "--run-id".into(),
            run_id.into(),
        ],
        &world_log,
        secret,
        "the world".into(),
    )?;
    let mut swarm = Swarm {
        world,
        agents: Vec::with_capacity(n),
    };
    let agent_bin = binary("robot-agent")?;
    for id in 0..n {
        let mut args = vec![
            "--run-id".to_string(),
            run_id.to_string(),
            "--id".to_string(),
            id.to_string(),
        ];
        if options.dump_maps {
            args.push("--maps-dir".into());
            args.push(maps_dir.display().to_string());
        }
        let child = spawn(
            &agent_bin,
            &args,
            &logs.join(format!("robot-{id}.log")),
            secret,
            format!("the agent of robot {id}"),
        )?;
        swarm.agents.push(child);
    }

    let events = open_events(&node, run_id, &mut swarm, &world_log)?;
    let subscriber = events
        .subscriber_builder()
        .buffer_size(256)
        .create()
        .map_err(|e| {
            ProcessError::from(transport::TransportError::iceoryx("events subscriber", e))
        })?;
    let tag = transport::run_tag(run_id);
    let mut recorder = Recorder::new(scenario, options.trajectory_every);
    let mut dropped = DropCounts::default();
    let mut stop_sent = false;
    let mut stop_deadline = None;
    let mut finished = false;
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
        if !got_any {
            if let Ok(Some(status)) = swarm.world.try_wait() {
                // Drain what it published before exiting, then give up.
                if subscriber.has_samples().unwrap_or(false) {
                    continue;
                }
                if stop_sent {
                    break;
                }
                return Err(ProcessError::WorldDied {
                    status: status.to_string(),
                    log: world_log.display().to_string(),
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
    swarm.wind_down(EXIT_GRACE);
    drop(subscriber);
    drop(events);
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
    })
}

type EventsService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], ()>;

/// Opens the world's events service, waiting for the world to create it.
fn open_events(
    node: &Node<ipc::Service>,
    run_id: &str,
    swarm: &mut Swarm,
    world_log: &Path,
) -> Result<EventsService, ProcessError> {
    let name = transport::service_name(run_id, services::EVENTS)?;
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
                    return Err(ProcessError::WorldDied {
                        status: status.to_string(),
                        log: world_log.display().to_string(),
                    });
                }
                if Instant::now() > until {
                    return Err(
                        transport::TransportError::iceoryx("open the events service", e).into(),
                    );
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
}

/// Reads the maps the agents wrote when they stopped.
fn read_maps(dir: &Path, n: usize) -> Result<Vec<CognitiveMapDump>, ProcessError> {
    (0..n)
        .map(|id| {
            let path = dir.join(format!("robot-{id}.json"));
            let io = |source| ProcessError::Io {
                path: path.display().to_string(),
                source,
            };
            let text = std::fs::read(&path).map_err(io)?;
            serde_json::from_slice(&text)
                .map_err(|e| io(std::io::Error::new(std::io::ErrorKind::InvalidData, e)))
        })
        .collect()
}
