//! One trial, whichever engine runs it: options, output, and writing the run directory.

use crate::outputs::{
    modes_csv, robots_csv, trajectories_csv, write_atomic, ModeCounts, Summary, TrajectoryPoint,
};
use proto::Scenario;
use robot_agent::CognitiveMapDump;
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// Which engine runs a trial.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum EngineKind {
    /// A world-server process and one robot-agent process per robot, over iceoryx2.
    Process,
    /// World and brains in one process.
    Inproc,
}

impl EngineKind {
    pub fn name(self) -> &'static str {
        match self {
            EngineKind::Inproc => "inproc",
            EngineKind::Process => "process",
        }
    }
}

/// A progress callback, called with the number of ticks done.
pub type Progress = Box<dyn Fn(u64) + Send + Sync>;

/// How to run a trial.
pub struct TrialOptions {
    pub dump_maps: bool,
    /// Keep every live robot's pose every this many ticks in `trajectories.csv` (0: none).
    pub trajectory_every: u64,
    /// Where the process engine writes the per-process logs (default: a scratch directory).
    pub log_dir: Option<std::path::PathBuf>,
    /// The process engine's run id (default: a fresh one); it names the run's services.
    pub run_id: Option<String>,
    /// Set to stop the trial early (Ctrl-C); what was gathered is kept, marked incomplete.
    pub stop: Arc<AtomicBool>,
    pub progress: Option<Progress>,
}

impl Default for TrialOptions {
    fn default() -> Self {
        TrialOptions {
            dump_maps: false,
            trajectory_every: 0,
            log_dir: None,
            run_id: None,
            stop: Arc::new(AtomicBool::new(false)),
            progress: None,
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
}

/// Why a trial could not run.
#[derive(Debug, thiserror::Error)]
pub enum TrialError {
    #[error(transparent)]
    World(#[from] world_server::WorldError),
    #[error(transparent)]
    Process(#[from] crate::process::ProcessError),
    #[error("{path}: cannot write: {source}")]
    Write {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

/// Runs one trial on the chosen engine.
pub fn run_trial(
    scenario: &Scenario,
    engine: EngineKind,
    options: &TrialOptions,
) -> Result<TrialOutput, TrialError> {
    match engine {
        EngineKind::Inproc => crate::inproc::run(scenario, options),
        EngineKind::Process => crate::process::run(scenario, options),
    }
}

impl TrialOutput {
    /// Writes the run directory: scenario.toml, summary.json, robots.csv, modes.csv and, with
    /// dumped maps, maps/robot-<id>.json. Every file is written atomically; summary.json last.
    pub fn write(&self, scenario: &Scenario, dir: &Path) -> Result<(), TrialError> {
        let put = |name: &str, bytes: &[u8]| {
            let path = dir.join(name);
            write_atomic(&path, bytes).map_err(|source| TrialError::Write {
                path: path.display().to_string(),
                source,
            })
        };
        put("scenario.toml", scenario.to_toml_string().as_bytes())?;
        put("robots.csv", robots_csv(&self.summary).as_bytes())?;
        put("modes.csv", modes_csv(&self.modes).as_bytes())?;
        if let Some(dropped) = &self.dropped {
            let json = serde_json::to_vec_pretty(&serde_json::json!({ "dropped": dropped }))
                .expect("counts serialise");
            put("transport.json", &json)?;
        }
        if !self.trajectories.is_empty() {
            put(
                "trajectories.csv",
                trajectories_csv(&self.trajectories).as_bytes(),
            )?;
        }
        if let Some(maps) = &self.maps {
            for map in maps {
                let json = serde_json::to_vec(map).expect("maps serialise");
                put(&format!("maps/robot-{}.json", map.robot_id), &json)?;
            }
        }
        let json = serde_json::to_vec_pretty(&self.summary).expect("summaries serialise");
        put("summary.json", &json)
    }
}
