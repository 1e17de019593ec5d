//! One trial, whichever engine runs it: its options, its output and writing the run directory,
//! and how it fails. Every engine speaks this vocabulary; the dispatch to them is
//! [`crate::engine`]'s.

use cogswarm_analysis::run_dir::{
    modes_csv, robots_csv, trajectories_csv, write_atomic, ModeCounts, Summary, TrajectoryPoint,
};
use proto::Scenario;
use robot_agent::CognitiveMapDump;
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// Which engine runs a trial.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EngineKind {
    /// A world-server process and one robot-agent process per robot, over iceoryx2.
    Process,
    /// World and brains in one process.
    Inproc,
    /// The socket peer: the world in this process, one robot-agent process per robot, over
    /// Unix domain sockets (what iceoryx2 is measured against; no faults).
    Sockets,
}

impl EngineKind {
    pub const ALL: [EngineKind; 3] = [EngineKind::Process, EngineKind::Inproc, EngineKind::Sockets];

    /// The engine of a name (`process`, `inproc`).
    pub fn from_name(name: &str) -> Option<EngineKind> {
        EngineKind::ALL.into_iter().find(|e| e.name() == name)
    }

    pub fn name(self) -> &'static str {
        match self {
            EngineKind::Inproc => "inproc",
            EngineKind::Process => "process",
            EngineKind::Sockets => "sockets",
        }
    }
}

/// A way of running a trial: where the world and the brains are.
pub trait Engine: Sync {
    /// Which engine this is.
    fn kind(&self) -> EngineKind;
    /// Why this engine cannot run `scenario` with `options`, found before anything starts;
    /// `None` (the default) when it can.
    fn refusal(&self, _scenario: &Scenario, _options: &TrialOptions) -> Option<String> {
        None
    }
    /// Runs attempt `attempt` of one trial (1 for a retry, which leaves out
    /// `faults.kill_world`).
    fn run_attempt(
        &self,
        scenario: &Scenario,
        options: &TrialOptions,
        attempt: u32,
    ) -> Result<TrialOutput, TrialError>;
}

/// A progress callback, called with the number of ticks done.
pub type Progress = Box<dyn Fn(u64) + Send + Sync>;

/// How to run a trial.
pub struct TrialOptions {
    pub dump_maps: bool,
    /// Write every robot's learned map to DIR/robot-<id>.map (`robot_agent::maps`) at the end
    /// of the run, or at its death: the files a leader starts from. An absolute path.
    pub save_maps: Option<std::path::PathBuf>,
    /// Keep every live robot's pose every this many ticks in `trajectories.csv` (0: none).
    pub trajectory_every: u64,
    /// Where the process engine writes the per-process logs (default: a scratch directory).
    pub log_dir: Option<std::path::PathBuf>,
    /// The process engine's run id (default: a fresh one); it names the run's services.
    pub run_id: Option<String>,
    /// Robots whose agent the process engine does not start: a bridge or a hand-started
    /// `robot-agent` joins for them (the world waits for it).
    pub external_agents: Vec<u32>,
    /// Robots whose agents run on other hosts and join over Zenoh (`--remote`), with the
    /// endpoints the world listens on: the process engine starts no agent for them.
    pub remote: Option<link::hub::RemoteHubOptions>,
    /// Set to stop the trial early (Ctrl-C); what was gathered is kept, marked incomplete.
    pub stop: Arc<AtomicBool>,
    pub progress: Option<Progress>,
    /// The process engine's progress watchdog: a run whose world sends nothing (no tick, no
    /// fault request) for this long is ended with a failure naming it (default:
    /// [`crate::process::default_watchdog`], longer than every wait the world may make).
    pub watchdog: Option<std::time::Duration>,
    /// Serve a live view of the run (`--view`): where the lockstep runs, in this process or in
    /// the world process.
    pub view: Option<view::ViewPlan>,
}

impl Default for TrialOptions {
    fn default() -> Self {
        TrialOptions {
            dump_maps: false,
            save_maps: None,
            trajectory_every: 0,
            log_dir: None,
            run_id: None,
            external_agents: Vec::new(),
            remote: None,
            stop: Arc::new(AtomicBool::new(false)),
            progress: None,
            watchdog: None,
            view: None,
        }
    }
}

/// What a trial produced.
#[derive(Clone, Debug)]
pub struct TrialOutput {
    pub summary: Summary,
    pub modes: Vec<ModeCounts>,
    pub maps: Option<Vec<CognitiveMapDump>>,
    pub trajectories: Vec<TrajectoryPoint>,
    /// Messages the transport dropped (process engine only), written to `transport.json`.
    pub dropped: Option<proto::wire::DropCounts>,
    /// How the world's clock kept time (process engine only), in `transport.json`.
    pub clock: Option<proto::wire::ClockReport>,
    /// What each external body's bridge sent (runs with `bridge.robots`), in `transport.json`.
    pub bodies: Vec<proto::wire::BodyReport>,
    /// The world process's CPU time over the ticks (process engine only), in `transport.json`.
    pub world_cpu: Option<proto::wire::WorldCpu>,
    /// Every fault and how it ended, written to `faults.json`.
    pub faults: Vec<proto::faults::FaultRecord>,
    /// Which attempt of the trial this is (1 after a retry).
    pub attempt: u32,
}

/// How the agents of a run took the world's death.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct AgentExits {
    /// Agents still running when the world died.
    pub running: usize,
    /// Of them, those that noticed and exited on their own within the grace period.
    pub exited_on_their_own: usize,
    /// Those that had to be killed.
    pub killed: usize,
    /// When the last of those that exited on their own did, after the world's death (ms).
    pub slowest_exit_ms: Option<f64>,
}

impl std::fmt::Display for AgentExits {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} of {} agents exited on their own",
            self.exited_on_their_own, self.running
        )?;
        if let Some(ms) = self.slowest_exit_ms {
            write!(f, " within {:.0} ms", ms)?;
        }
        if self.killed > 0 {
            write!(f, ", {} had to be killed", self.killed)?;
        }
        Ok(())
    }
}

/// What went wrong in a process run.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    #[error("cannot find the cogswarm executable that runs the world and the agents (looked for {0}); set COGSWARM_EXE to its path")]
    MissingExecutable(String),
    #[error("cannot start {what}: {source}")]
    Spawn {
        what: String,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Transport(#[from] link::TransportError),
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
        /// What was gathered until then (marked incomplete).
        gathered: Option<Box<TrialOutput>>,
    },
    #[error("robot {robot}'s agent exited ({status}) before the run started, during admission; see {log}")]
    AgentDiedAtAdmission {
        robot: usize,
        status: String,
        log: String,
    },
    #[error(
        "the world sent nothing for {} s (the progress watchdog) after tick {tick}: it was killed; {agents}; see {log}",
        after.as_secs_f64()
    )]
    Stalled {
        after: std::time::Duration,
        log: String,
        /// Ticks recorded before the world stalled.
        tick: u64,
        agents: Box<AgentExits>,
        /// What was gathered until then (marked incomplete).
        gathered: Option<Box<TrialOutput>>,
    },
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

/// Why a trial could not run.
#[derive(Debug, thiserror::Error)]
pub enum TrialError {
    #[error(transparent)]
    World(#[from] world_server::WorldError),
    #[error(transparent)]
    Process(#[from] ProcessError),
    /// Files of the run directory that could not be written (every one that failed; the others
    /// were written).
    #[error("{dir}: {} of the run's files could not be written: {}", failed.len(), failed.iter().map(|f| format!("{}: {}", f.path, f.reason)).collect::<Vec<_>>().join("; "))]
    Write {
        dir: String,
        failed: Vec<WriteFailure>,
    },
    /// A leader's map could not be read, or a saved map could not be written.
    #[error(transparent)]
    Map(#[from] robot_agent::maps::MapError),
    /// The engine cannot run this trial (the socket peer and faults).
    #[error("{0}")]
    Unsupported(String),
    /// The engine failed under the trial.
    #[error("the engine failed: {0}")]
    Engine(String),
    /// The run was stopped early by Ctrl-C, SIGTERM or SIGHUP; what was gathered is written,
    /// marked incomplete.
    #[error("the run was interrupted (Ctrl-C, SIGTERM or SIGHUP) at tick {tick}; what was gathered is kept, marked incomplete")]
    Interrupted { tick: u64 },
    /// The fault plan killed the world (`faults.kill_world`): the trial failed.
    #[error("the world was killed at tick {tick} by the fault plan (`faults.kill_world`){}", agents.as_ref().map(|a| format!("; {a}")).unwrap_or_default())]
    WorldKilled {
        tick: u64,
        /// Process engine only.
        agents: Option<Box<AgentExits>>,
        /// What was gathered until then (marked incomplete).
        gathered: Option<Box<TrialOutput>>,
    },
}

/// A file of the run directory that could not be written, and why.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct WriteFailure {
    pub path: String,
    pub reason: String,
}

impl TrialError {
    /// Whether the world died under the trial (killed, crashed or failed): a sweep retries such a
    /// trial once, from scratch.
    pub fn is_world_failure(&self) -> bool {
        matches!(
            self,
            TrialError::WorldKilled { .. }
                | TrialError::Process(
                    ProcessError::WorldDied { .. } | ProcessError::WorldFailed(_)
                )
        )
    }

    /// `failure.json`: why the trial failed, for whoever finds its directory.
    pub fn failure_json(&self, scenario: &Scenario, engine: EngineKind) -> serde_json::Value {
        let mut value = serde_json::json!({
            "schema": "cogswarm.failure/1",
            "scenario": scenario.name,
            "seed": scenario.seed,
            "trial": scenario.trial,
            "engine": engine.name(),
            "complete": false,
            "world_failure": self.is_world_failure(),
            "reason": format!("{self}"),
        });
        let agents = match self {
            TrialError::WorldKilled { tick, agents, .. } => {
                value["world_killed_at"] = serde_json::json!(tick);
                agents.as_deref().cloned()
            }
            TrialError::Process(ProcessError::WorldDied { agents, .. }) => {
                Some(agents.as_ref().clone())
            }
            TrialError::Process(ProcessError::Stalled { agents, after, .. }) => {
                value["watchdog_s"] = serde_json::json!(after.as_secs_f64());
                Some(agents.as_ref().clone())
            }
            TrialError::Write { failed, .. } => {
                value["unwritten"] = serde_json::to_value(failed).expect("paths serialise");
                None
            }
            TrialError::Interrupted { tick } => {
                value["interrupted_at"] = serde_json::json!(tick);
                None
            }
            _ => None,
        };
        if let Some(agents) = agents {
            value["agents"] = serde_json::to_value(agents).expect("counts serialise");
        }
        value
    }

    /// What the trial gathered before it failed, if its engine kept it (a world that died,
    /// was killed or was ended by the watchdog), to be written marked incomplete.
    pub fn take_gathered(&mut self) -> Option<TrialOutput> {
        let gathered = match self {
            TrialError::WorldKilled { gathered, .. }
            | TrialError::Process(
                ProcessError::WorldDied { gathered, .. } | ProcessError::Stalled { gathered, .. },
            ) => gathered.take(),
            _ => None,
        };
        gathered.map(|g| *g)
    }
}

impl TrialOutput {
    /// Writes the run directory: scenario.toml, summary.json, robots.csv, modes.csv and, with
    /// dumped maps, maps/robot-<id>.json. Every file is written atomically (a file that cannot be
    /// written leaves no temporary file); summary.json last. Best effort: a file that fails does
    /// not stop the others, and the error lists every file that failed.
    pub fn write(&self, scenario: &Scenario, dir: &Path) -> Result<(), TrialError> {
        let mut failed = Vec::new();
        let mut put = |name: &str, bytes: &[u8]| {
            let path = dir.join(name);
            if let Err(e) = write_atomic(&path, bytes) {
                tracing::error!("{}: cannot write: {e}", path.display());
                failed.push(WriteFailure {
                    path: path.display().to_string(),
                    reason: e.to_string(),
                });
            }
        };
        put("scenario.toml", scenario.to_toml_string().as_bytes());
        put("robots.csv", robots_csv(&self.summary).as_bytes());
        put("modes.csv", modes_csv(&self.modes).as_bytes());
        if !self.faults.is_empty() || !scenario.faults.is_default() {
            let json = serde_json::to_vec_pretty(&serde_json::json!({
                "schema": cogswarm_analysis::run_dir::FAULTS_SCHEMA,
                "attempt": self.attempt,
                "plan": scenario.faults,
                "faults": self.faults,
            }))
            .expect("faults serialise");
            put("faults.json", &json);
        }
        if let Some(dropped) = &self.dropped {
            let mut report = serde_json::json!({ "dropped": dropped });
            if let Some(clock) = &self.clock {
                report["clock"] = serde_json::json!(clock);
            }
            if !self.bodies.is_empty() {
                report["bodies"] = serde_json::json!(self.bodies);
            }
            if let Some(cpu) = &self.world_cpu {
                let robot_ticks = (self.summary.robots as f64) * (self.summary.steps as f64);
                let seconds = cpu.user_seconds + cpu.system_seconds;
                report["world_cpu"] = serde_json::json!({
                    "user_seconds": cpu.user_seconds,
                    "system_seconds": cpu.system_seconds,
                    "us_per_robot_tick": if robot_ticks > 0.0 { seconds * 1e6 / robot_ticks } else { 0.0 },
                });
            }
            let json = serde_json::to_vec_pretty(&report).expect("counts serialise");
            put("transport.json", &json);
        }
        if !self.trajectories.is_empty() {
            put(
                "trajectories.csv",
                trajectories_csv(&self.trajectories).as_bytes(),
            );
        }
        if let Some(maps) = &self.maps {
            for map in maps {
                let json = serde_json::to_vec(map).expect("maps serialise");
                put(&format!("maps/robot-{}.json", map.robot_id), &json);
            }
        }
        let json = serde_json::to_vec_pretty(&self.summary).expect("summaries serialise");
        put("summary.json", &json);
        if failed.is_empty() {
            Ok(())
        } else {
            Err(TrialError::Write {
                dir: dir.display().to_string(),
                failed,
            })
        }
    }
}
