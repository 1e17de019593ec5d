//! The one set of readers of run and sweep directories: everything the report, the figures, the
//! replay and a resumed sweep read from disk goes through here, and a file that is absent when it
//! must be there, unreadable, or not what cogswarm writes is a [`ReadError`] naming the file and
//! the reason (never a panic).

use crate::run_dir::{Summary, SUMMARY_FILE};
use crate::sweep_dir::{SweepPlan, PLAN_FILE, PLAN_SCHEMA};
use std::path::{Path, PathBuf};

/// A file of a run or sweep directory that could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be read (absent, or unreadable).
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file is there, but it is not what cogswarm writes.
    #[error("{}: {reason}", path.display())]
    Invalid { path: PathBuf, reason: String },
    /// The run's `scenario.toml` (the scenario's error names the file).
    #[error(transparent)]
    Scenario(#[from] proto::ScenarioError),
}

fn read_text(path: &Path) -> Result<String, ReadError> {
    std::fs::read_to_string(path).map_err(|source| ReadError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn invalid(path: &Path, reason: String) -> ReadError {
    ReadError::Invalid {
        path: path.to_path_buf(),
        reason,
    }
}

/// A run directory: `cogswarm run --out DIR`, or a sweep's `DIR/trials/<condition>/trial-<k>`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunDir {
    path: PathBuf,
}

impl RunDir {
    pub fn new(path: impl Into<PathBuf>) -> RunDir {
        RunDir { path: path.into() }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// `summary.json`.
    pub fn summary(&self) -> Result<Summary, ReadError> {
        let path = self.path.join(SUMMARY_FILE);
        let text = read_text(&path)?;
        serde_json::from_str(&text).map_err(|e| invalid(&path, format!("not a run summary: {e}")))
    }

    /// `summary.json` if the run is complete; `Ok(None)` if the file is absent or the run was
    /// interrupted. A sweep's trial directory is complete once its summary is there (it is
    /// written last, and the directory is renamed into place only then).
    pub fn complete_summary(&self) -> Result<Option<Summary>, ReadError> {
        if !self.path.join(SUMMARY_FILE).exists() {
            return Ok(None);
        }
        let summary = self.summary()?;
        Ok(summary.complete.then_some(summary))
    }
}

/// Reads a sweep directory's plan, `DIR/sweep.json`.
pub fn read_plan(dir: &Path) -> Result<SweepPlan, ReadError> {
    let path = dir.join(PLAN_FILE);
    let text = read_text(&path)?;
    let plan: SweepPlan = serde_json::from_str(&text)
        .map_err(|e| invalid(&path, format!("invalid sweep file: {e}")))?;
    if plan.schema != PLAN_SCHEMA {
        return Err(invalid(
            &path,
            format!(
                "invalid sweep file: schema {:?}, expected {PLAN_SCHEMA:?}",
                plan.schema
            ),
        ));
    }
    Ok(plan)
}
