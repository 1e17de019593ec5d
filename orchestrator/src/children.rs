//! The processes of a run, whoever starts them (the process engine, the socket peer, a host's
//! relay): the executable they are started from, the run's place (id, secret, scratch
//! directory), spawning a role (`cogswarm world`, `cogswarm agent`) with its log, the private
//! directories, supervising agents for the fault plan ([`Supervision`]: spawn, kill, stop,
//! resume, restart from a checkpoint), and winding them down (wait, then kill and reap).

use crate::trial::ProcessError;
use link::process::{PARENT_ENV, RUN_ID_ENV};
use link::run as transport;
use link::secret::SECRET_ENV;
use proto::faults::{CheckpointRecord, FaultAction};
use proto::wire::FaultReply;
use robot_agent::{checkpoint, CognitiveMapDump};
use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// How long children get to exit after the run ends or is stopped, before they are killed.
pub(crate) const EXIT_GRACE: Duration = Duration::from_secs(2);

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

/// Environment variable naming the executable that runs the world and the agents (default: this
/// one when it is `cogswarm`, else the `cogswarm` beside it, as for test and bench binaries).
pub const EXE_ENV: &str = "COGSWARM_EXE";

/// The executable whose `world` and `agent` subcommands the process engine starts.
pub fn executable() -> Result<PathBuf, ProcessError> {
    if let Some(path) = std::env::var_os(EXE_ENV) {
        return Ok(PathBuf::from(path));
    }
    let exe = std::env::current_exe()
        .map_err(|e| ProcessError::MissingExecutable(format!("this executable ({e})")))?;
    if exe.file_stem().is_some_and(|stem| stem == "cogswarm") {
        return Ok(exe);
    }
    // A test or bench binary in target/<profile>/deps: cogswarm is one level up.
    let dir = exe.parent().map(Path::to_path_buf).unwrap_or_default();
    let dir = if dir.ends_with("deps") {
        dir.parent().map(Path::to_path_buf).unwrap_or(dir)
    } else {
        dir
    };
    let path = dir.join("cogswarm");
    if path.exists() {
        Ok(path)
    } else {
        Err(ProcessError::MissingExecutable(path.display().to_string()))
    }
}

/// The directory of the orchestrators' scratch directories (one per run), in this user's
/// private directory of runs.
pub(crate) fn scratch_base() -> Result<PathBuf, ProcessError> {
    Ok(transport::scratch_base()?)
}

/// Waits up to `grace` for every one of `children` to exit, then kills and reaps the rest.
pub(crate) fn wind_down(children: &mut [&mut Child], grace: Duration) {
    let until = Instant::now() + grace;
    loop {
        let mut running = 0;
        for child in children.iter_mut() {
            if matches!(child.try_wait(), Ok(None)) {
                running += 1;
            }
        }
        if running == 0 || Instant::now() >= until {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    for child in children.iter_mut() {
        if matches!(child.try_wait(), Ok(None)) {
            let _ = child.kill();
        }
        let _ = child.wait();
    }
}

/// What every process of a run is started with: the run id and secret (in its environment), and
/// the run's scratch directory (its working directory).
pub(crate) struct RunPlace<'a> {
    pub run_id: &'a str,
    pub secret: u64,
    pub scratch: &'a Path,
}

impl RunPlace<'_> {
    /// `path` as a child names it: relative to the scratch directory (its working directory)
    /// when it lies inside, so that no argv holds the scratch directory's name, the run id.
    pub fn arg(&self, path: &Path) -> String {
        path.strip_prefix(self.scratch)
            .unwrap_or(path)
            .display()
            .to_string()
    }
}

/// Starts one role of the run (`world` or `agent`) from the executable, in its own process group,
/// in the run's scratch directory, its stderr to `log`, with the run id, the run's secret (and
/// `env`) in its environment. Nothing in its argv names the run: another local user can read
/// argv (`/proc/PID/cmdline`), not the environment nor the working directory.
pub(crate) fn spawn_role(
    program: &Path,
    place: &RunPlace,
    role: &str,
    args: &[String],
    log: std::fs::File,
    env: &[(&str, String)],
    what: String,
) -> Result<Child, ProcessError> {
    Command::new(program)
        .arg(role)
        .args(args)
        .current_dir(place.scratch)
        .envs(env.iter().map(|(k, v)| (*k, v.as_str())))
        .env(RUN_ID_ENV, place.run_id)
        .env(SECRET_ENV, place.secret.to_string())
        .env(PARENT_ENV, std::process::id().to_string())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log)
        // Their own process group: a terminal's Ctrl-C reaches cogswarm only, which stops them.
        .process_group(0)
        .spawn()
        .map_err(|source| ProcessError::Spawn { what, source })
}

pub(crate) fn log_file(path: &Path, append: bool) -> Result<std::fs::File, ProcessError> {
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

/// Creates `dir` readable and writable by this user only, and names this process its owner (its
/// parent, [`scratch_base`], is this user's and private already).
pub(crate) fn private_dir(dir: &Path, run_id: &str) -> Result<(), ProcessError> {
    let io = |source| ProcessError::Io {
        path: dir.display().to_string(),
        source,
    };
    std::fs::DirBuilder::new()
        .mode(0o700)
        .create(dir)
        .map_err(io)?;
    std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700)).map_err(io)?;
    transport::write_owner_file(dir, run_id).map_err(io)
}

/// What a supervisor of agent processes needs to start them and act on them for the world:
/// `cogswarm run`'s for the agents of the world's host, an agent host's relay's for its own.
pub(crate) struct Supervision<'a> {
    /// The robots whose agents run on other hosts: their hosts' relays act on them.
    pub remote: &'a [u32],
    pub exe: PathBuf,
    pub logs: &'a Path,
    pub place: RunPlace<'a>,
    pub secret: u64,
    pub maps_dir: Option<PathBuf>,
    pub save_maps: Option<PathBuf>,
    pub checkpoint_dir: Option<PathBuf>,
    /// Where the agents write checkpoints for a live view when the scenario makes none (no
    /// restart reads them).
    pub view_maps: Option<PathBuf>,
}

impl Supervision<'_> {
    fn agent_args(&self, robot: usize, resume: bool) -> Vec<String> {
        let mut args = vec!["--id".to_string(), robot.to_string()];
        if let Some(dir) = &self.maps_dir {
            args.push("--maps-dir".into());
            args.push(self.place.arg(dir));
        }
        if let Some(dir) = &self.save_maps {
            args.push("--save-maps".into());
            args.push(dir.display().to_string());
        }
        if let Some(dir) = &self.checkpoint_dir {
            args.push("--checkpoint-dir".into());
            args.push(self.place.arg(dir));
            if resume {
                args.push("--resume".into());
            }
        } else if let Some(dir) = &self.view_maps {
            // The view's own checkpoints: one robot's a tick, not all at once.
            args.push("--checkpoint-dir".into());
            args.push(self.place.arg(dir));
            args.push("--checkpoint-phase".into());
            args.push(robot.to_string());
        }
        args
    }

    pub(crate) fn agent_log(&self, robot: usize) -> PathBuf {
        self.logs.join(format!("robot-{robot}.log"))
    }

    pub(crate) fn spawn_agent(&self, robot: usize, resume: bool) -> Result<Child, ProcessError> {
        let log = log_file(&self.agent_log(robot), resume)?;
        spawn_role(
            &self.exe,
            &self.place,
            "agent",
            &self.agent_args(robot, resume),
            log,
            &[],
            format!("the agent of robot {robot}"),
        )
    }

    /// Carries out one of the world's fault requests on the agents (by robot id; `None`: not
    /// started here).
    pub(crate) fn act(
        &self,
        agents: &mut [Option<Child>],
        tick: u64,
        action: FaultAction,
    ) -> FaultReply {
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
        let robot = action_robot(action);
        if self.remote.contains(&(robot as u32)) {
            // The world asks its host's relay (`link::hosts`), never this supervisor: a request
            // for a remote agent here is refused.
            reply.error = Some(format!(
                "robot {robot}'s agent is remote: its host's relay acts on it ({action:?})"
            ));
            return reply;
        }
        if robot != usize::MAX
            && robot >= agents.len()
            && !matches!(action, FaultAction::CrashBody { .. })
        {
            // A request the world would never make (a forged one): refused, never a panic.
            reply.error = Some(format!(
                "no robot {robot}: the robots are 0..{}",
                agents.len()
            ));
            return reply;
        }
        let result: Result<(), String> = match action {
            FaultAction::KillAgent { robot } => match agents[robot as usize].as_mut() {
                Some(child) => {
                    if matches!(child.try_wait(), Ok(None)) {
                        let _ = child.kill();
                    }
                    child.wait().map(|_| ()).map_err(|e| e.to_string())
                }
                None => Err(external(robot)),
            },
            FaultAction::StopAgent { robot } => match agents[robot as usize].as_mut() {
                Some(child) => signal(child, libc::SIGSTOP).map(|()| wait_stopped(child.id())),
                None => Err(external(robot)),
            },
            FaultAction::ResumeAgent { robot } => match agents[robot as usize].as_mut() {
                Some(child) => signal(child, libc::SIGCONT),
                None => Err(external(robot)),
            },
            FaultAction::RestartAgent { .. } if agents[action_robot(action)].is_none() => {
                Err(external(action_robot(action) as u32))
            }
            FaultAction::RestartAgent { robot, restart, .. } => {
                let r = robot as usize;
                if let Some(old) = agents[r].as_mut() {
                    if matches!(old.try_wait(), Ok(None)) {
                        let _ = old.kill();
                    }
                    let _ = old.wait();
                }
                if let Some(dir) = &self.checkpoint_dir {
                    // The very check the agent makes: the same verdict.
                    let key = checkpoint::CheckpointKey::from_secret(self.secret);
                    match checkpoint::read(dir, robot, &key) {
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
                        agents[r] = Some(child);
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

/// Reads the maps the agents wrote when they stopped. An agent killed by a fault (and not
/// restarted) wrote none: its robot has no map.
pub(crate) fn read_maps(dir: &Path, n: usize) -> Result<Vec<CognitiveMapDump>, ProcessError> {
    let mut maps = Vec::with_capacity(n);
    for id in 0..n {
        let path = robot_agent::agent::map_path(dir, id as u32);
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

/// The robot an agent action is about.
pub(crate) fn action_robot(action: FaultAction) -> usize {
    match action {
        FaultAction::KillAgent { robot }
        | FaultAction::StopAgent { robot }
        | FaultAction::ResumeAgent { robot }
        | FaultAction::CrashBody { robot }
        | FaultAction::RestartAgent { robot, .. } => robot as usize,
        FaultAction::KillWorld => usize::MAX,
    }
}
