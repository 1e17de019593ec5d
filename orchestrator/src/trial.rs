//! One trial, whichever engine runs it: options, output, and writing the run directory.

use crate::outputs::{modes_csv, robots_csv, write_atomic, ModeCounts, Summary};
use proto::Scenario;
use robot_agent::CognitiveMapDump;
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// Which engine runs a trial.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum EngineKind {
    /// World and brains in one process.
    Inproc,
}

impl EngineKind {
    pub fn name(self) -> &'static str {
        match self {
            EngineKind::Inproc => "inproc",
        }
    }
}

/// A progress callback, called with the number of ticks done.
pub type Progress = Box<dyn Fn(u64) + Send + Sync>;

/// How to run a trial.
pub struct TrialOptions {
    pub dump_maps: bool,
    /// Set to stop the trial early (Ctrl-C); what was gathered is kept, marked incomplete.
    pub stop: Arc<AtomicBool>,
    pub progress: Option<Progress>,
}

impl Default for TrialOptions {
    fn default() -> Self {
        TrialOptions {
            dump_maps: false,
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
}

/// Why a trial could not run.
#[derive(Debug, thiserror::Error)]
pub enum TrialError {
    #[error(transparent)]
    World(#[from] world_server::WorldError),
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
