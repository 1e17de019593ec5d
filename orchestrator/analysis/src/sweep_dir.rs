//! The format of a sweep directory, as `cogswarm sweep` writes it and `cogswarm report` reads it:
//!
//! ```text
//! DIR/sweep.json                              the plan (schema `cogswarm.sweep/1`)
//! DIR/trials/<condition-id>/trial-<k>/        one run directory per trial (see run_dir.rs)
//! ```
//!
//! The plan is the sweep file expanded: every condition (the base scenario with some overrides,
//! its scenario kept as TOML), every cell (the conditions that differ only by the contrast), and
//! what to run. Expanding a sweep file into a plan, and running it, is the orchestrator's
//! (`orchestrator::sweep`); this module only says what a plan holds, where its trials live, and
//! how overrides are shown.

use crate::run_dir::{write_file, WriteError};
use proto::Scenario;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Version tag of `sweep.json`.
pub const PLAN_SCHEMA: &str = "cogswarm.sweep/1";
/// The default contrast, when it is a crossed factor.
pub const IMITATION_KEY: &str = "imitation.enabled";
/// The plan's file in a sweep directory.
pub const PLAN_FILE: &str = "sweep.json";

/// How a factor is varied.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Design {
    Crossed,
    OneAtATime,
}

/// One varied parameter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Factor {
    pub key: String,
    pub values: Vec<toml::Value>,
    pub design: Design,
}

/// A (key, value) override of the base scenario.
pub type Override = (String, toml::Value);

/// One condition: the base scenario with some overrides, run for every trial.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Condition {
    /// Directory name under `trials/`: the overrides as `key=value` joined by `+`, or `base`.
    pub id: String,
    pub overrides: Vec<Override>,
    pub robots: usize,
    /// The condition's scenario (trial 0) as TOML.
    pub scenario: String,
}

impl Condition {
    /// The condition's scenario for trial `k`.
    pub fn scenario_for(&self, k: u64) -> Scenario {
        let mut s = Scenario::from_toml_str(&self.scenario, &self.id)
            .expect("a planned condition's scenario is valid");
        s.trial = k;
        s
    }
}

/// What the report compares: the arms of one cell differ only by the contrast's value.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// The cell's overrides other than the contrast, as `key=value+...`, or `base`.
    pub id: String,
    /// The crossed factors' values (contrast excluded).
    pub crossed: Vec<Override>,
    /// The one-at-a-time factor varied in this cell, `None` for the baseline.
    pub variant: Option<Override>,
    /// The condition of each contrast value, in the contrast's order (one arm without contrast).
    pub arms: Vec<String>,
}

/// A sweep expanded: every condition, every cell, what to run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepPlan {
    pub schema: String,
    pub name: String,
    /// The sweep file (or `<embedded paper sweep>`).
    pub source: String,
    /// The base scenario as named in the sweep file.
    pub base: String,
    pub trials: u64,
    pub steps: u64,
    /// The contrast factor, if any (its first value is the control).
    pub contrast: Option<Factor>,
    pub factors: Vec<Factor>,
    pub set: Vec<Override>,
    pub detail_trials: Vec<u64>,
    pub trajectory_every: u64,
    pub conditions: Vec<Condition>,
    pub cells: Vec<Cell>,
}

impl SweepPlan {
    /// Every trial of the plan in a fixed order (condition by condition, trial by trial); the
    /// index in this list decides the shard.
    pub fn trials(&self) -> Vec<(usize, u64)> {
        (0..self.conditions.len())
            .flat_map(|c| (0..self.trials).map(move |k| (c, k)))
            .collect()
    }

    pub fn condition(&self, id: &str) -> Option<&Condition> {
        self.conditions.iter().find(|c| c.id == id)
    }

    /// Whether two plans run the same conditions for the same number of ticks (the trial count
    /// may differ: a sweep can be extended).
    pub fn same_design(&self, other: &SweepPlan) -> bool {
        self.steps == other.steps && self.conditions == other.conditions
    }

    /// Writes `DIR/sweep.json` atomically.
    pub fn write(&self, dir: &Path) -> Result<(), WriteError> {
        let json = serde_json::to_vec_pretty(self).expect("plans serialise");
        write_file(&dir.join(PLAN_FILE), &json)
    }
}

/// The directory of trial `k` of condition `id`.
pub fn trial_dir(dir: &Path, id: &str, k: u64) -> PathBuf {
    dir.join("trials").join(id).join(format!("trial-{k}"))
}

/// A value as written in a condition id or a message.
pub use proto::overrides::show_value;

/// A readable label of overrides: `key = value, ...`, or `base`.
pub fn override_label(overrides: &[Override]) -> String {
    if overrides.is_empty() {
        return "base".into();
    }
    overrides
        .iter()
        .map(|(k, v)| format!("{k} = {}", show_value(v)))
        .collect::<Vec<_>>()
        .join(", ")
}
