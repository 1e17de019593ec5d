//! Sweeps: a sweep file names a base scenario and the parameters to vary (crossed or one at a
//! time, by dotted scenario key); it expands to a plan of conditions, each run for `trials`
//! trials, and the plan runs its trials in parallel into a sweep directory:
//!
//! ```text
//! DIR/sweep.json                              the plan (schema `cogswarm.sweep/1`)
//! DIR/trials/<condition-id>/trial-<k>/        one run directory per trial
//! ```
//!
//! (the format of both: `cogswarm_analysis::{sweep_dir, run_dir}`).
//!
//! A trial's directory is written under a temporary name and renamed once complete, so a trial
//! directory that exists is complete: re-running the sweep skips it (resume), and `--shard i/n`
//! runs only every n-th trial so that shards can run anywhere and be merged by `cogswarm report`.
//!
//! A trial whose files cannot be written (a full disk, a file-size limit, a folder in the way)
//! fails alone: what could be written is put in place with a `failure.json` naming each file that
//! failed and why (so the trial is not complete, and a re-run runs it again), the failure is
//! listed in `DIR/failures.json` (`failures-<i>-of-<n>.json` for a shard), and the sweep goes on
//! with the other trials ([`SweepOutcome::failed`]).
//!
//! Keys and values are those of the one override grammar (`proto::overrides`): they apply to the
//! base scenario's TOML value tree and the result is deserialised again (`deny_unknown_fields`)
//! and validated, so every scenario key can be varied and a wrong key or value is an error naming
//! the sweep file and the key.

use crate::engine::run_trial_retrying;
use crate::trial::{EngineKind, TrialError, TrialOptions, WriteFailure};
use cogswarm_analysis::readers::{read_plan, ReadError, RunDir};
use cogswarm_analysis::run_dir::{write_atomic, Summary, WriteError, FAILURE_FILE};
use cogswarm_analysis::sweep_dir::{
    override_label, show_value, trial_dir, Cell, Condition, Design, Factor, Override, SweepPlan,
    IMITATION_KEY, PLAN_SCHEMA,
};
use proto::overrides::{flatten, read_tree, scenario_tree};
use proto::Scenario;
use serde::Deserialize;
use std::collections::VecDeque;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// The embedded default sweep, also shipped as `sweeps/paper.toml`.
pub const PAPER_SWEEP_TOML: &str = include_str!("../../sweeps/paper.toml");
/// How the embedded sweep is named in messages.
pub const PAPER_SWEEP_SOURCE: &str = "<embedded paper sweep>";
/// The key that sets the population.
pub use proto::overrides::ROBOTS_KEY;

/// A sweep that cannot be planned or run.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    #[error("{file}: cannot read: {source}")]
    Read {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: invalid sweep file: {message}")]
    Parse { file: String, message: String },
    #[error("{file}: `{key}`: {reason}")]
    Invalid {
        file: String,
        key: String,
        reason: String,
    },
    #[error("{file}: base scenario: {source}")]
    Base {
        file: String,
        #[source]
        source: proto::ScenarioError,
    },
    #[error("{path}: {reason}")]
    Dir { path: String, reason: String },
    /// A file of the sweep directory (its plan, a trial's summary) that cannot be read.
    #[error(transparent)]
    ReadDir(#[from] ReadError),
    /// The plan that cannot be written.
    #[error(transparent)]
    WritePlan(#[from] WriteError),
    #[error("{path}: cannot write: {source}")]
    Write {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("trial {condition}/trial-{trial}: {source}")]
    Trial {
        condition: String,
        trial: u64,
        #[source]
        source: TrialError,
    },
}

/// The sweep file as written.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepFile {
    name: String,
    #[serde(default = "default_base")]
    base: String,
    #[serde(default = "default_trials")]
    trials: u64,
    steps: Option<u64>,
    contrast: Option<String>,
    #[serde(default = "default_detail_trials")]
    detail_trials: Vec<u64>,
    #[serde(default = "default_trajectory_every")]
    trajectory_every: u64,
    #[serde(default)]
    set: toml::Table,
    #[serde(default)]
    crossed: toml::Table,
    #[serde(default)]
    one_at_a_time: toml::Table,
}

/// Largest `trials` of a sweep.
pub const MAX_TRIALS: u64 = 10_000;

/// Largest number of conditions a sweep expands to (before equal ones are merged).
pub const MAX_CONDITIONS: usize = 1_000;

/// Largest number of trials in a sweep (conditions times `trials`).
pub const MAX_SWEEP_TRIALS: u64 = 100_000;

fn default_base() -> String {
    "paper".into()
}
fn default_trials() -> u64 {
    10
}
fn default_detail_trials() -> Vec<u64> {
    vec![0]
}
fn default_trajectory_every() -> u64 {
    20
}

/// Changes to a sweep file from the command line.
#[derive(Clone, Debug, Default)]
pub struct PlanOverrides {
    pub trials: Option<u64>,
    pub steps: Option<u64>,
}

/// Making a plan: a sweep file expanded into the conditions and cells that `sweep.json` keeps.
/// (What a plan holds is `cogswarm_analysis::sweep_dir`'s; making one is the orchestrator's.)
pub trait SweepPlanning: Sized {
    /// The embedded paper sweep.
    fn paper(cli: &PlanOverrides) -> Result<Self, SweepError>;
    /// Reads and expands a sweep file.
    fn from_file(path: &Path, cli: &PlanOverrides) -> Result<Self, SweepError>;
    /// Parses and expands sweep text; `file` names it in errors, `dir` anchors a relative base.
    fn from_toml_str(
        text: &str,
        file: &str,
        dir: &Path,
        cli: &PlanOverrides,
    ) -> Result<Self, SweepError>;
}

impl SweepPlanning for SweepPlan {
    fn paper(cli: &PlanOverrides) -> Result<SweepPlan, SweepError> {
        SweepPlan::from_toml_str(PAPER_SWEEP_TOML, PAPER_SWEEP_SOURCE, Path::new("."), cli)
    }

    fn from_file(path: &Path, cli: &PlanOverrides) -> Result<SweepPlan, SweepError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| SweepError::Read {
            file: file.clone(),
            source,
        })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        SweepPlan::from_toml_str(&text, &file, dir, cli)
    }

    fn from_toml_str(
        text: &str,
        file: &str,
        dir: &Path,
        cli: &PlanOverrides,
    ) -> Result<SweepPlan, SweepError> {
        let raw: SweepFile = toml::from_str(text).map_err(|e| SweepError::Parse {
            file: file.to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        proto::check_name(&raw.name).map_err(|reason| invalid(file, "name", reason))?;
        let trials = cli.trials.unwrap_or(raw.trials);
        if !(1..=MAX_TRIALS).contains(&trials) {
            return Err(invalid(
                file,
                "trials",
                format!("must lie in 1..={MAX_TRIALS}, got {trials}"),
            ));
        }
        let base = base_scenario(&raw.base, dir, file)?;
        let set = flatten(&raw.set);
        let factors = parse_factors(&raw, file)?;
        check_no_trial_key(&set, &factors, file)?;
        // Every value alone must make a valid scenario: errors then name the key.
        let fixed = fixed_tree(&base, &set, cli.steps.or(raw.steps), file)?;
        let steps = fixed_scenario(&base, &fixed, &set, file)?.steps;
        check_factor_values(&fixed, &factors, file)?;
        let contrast_key = contrast_key(raw.contrast.as_ref(), &factors, file)?;
        for &k in &raw.detail_trials {
            if k >= trials {
                tracing::debug!(trial = k, trials, "detail trial beyond the trial count");
            }
        }
        check_size(&factors, trials, file)?;
        let (conditions, mut cells) = expand(&fixed, &factors, contrast_key.as_ref(), file)?;
        // Arms in the contrast's order.
        if let Some(key) = &contrast_key {
            let contrast = factors.iter().find(|f| &f.key == key).expect("checked");
            order_arms(&mut cells, &conditions, contrast);
        }
        let contrast = contrast_key.and_then(|k| factors.iter().find(|f| f.key == k).cloned());
        Ok(SweepPlan {
            schema: PLAN_SCHEMA.to_string(),
            name: raw.name,
            source: file.to_string(),
            base: raw.base,
            trials,
            steps,
            contrast,
            factors,
            set,
            detail_trials: raw.detail_trials,
            trajectory_every: raw.trajectory_every,
            conditions,
            cells,
        })
    }
}

/// The error of sweep file `file` at `key`.
fn invalid(file: &str, key: &str, reason: String) -> SweepError {
    SweepError::Invalid {
        file: file.to_string(),
        key: key.to_string(),
        reason,
    }
}

/// The base scenario: the embedded `paper` one, or a scenario file relative to `dir`.
fn base_scenario(base: &str, dir: &Path, file: &str) -> Result<Scenario, SweepError> {
    if base == "paper" {
        return Ok(Scenario::paper());
    }
    let path = dir.join(base);
    Scenario::from_file(&path).map_err(|source| SweepError::Base {
        file: file.to_string(),
        source,
    })
}

/// The factors of `[crossed]` then of `[one_at_a_time]`: each a non-empty list, no key twice.
fn parse_factors(raw: &SweepFile, file: &str) -> Result<Vec<Factor>, SweepError> {
    let mut factors = Vec::new();
    for (table, design, section) in [
        (&raw.crossed, Design::Crossed, "crossed"),
        (&raw.one_at_a_time, Design::OneAtATime, "one_at_a_time"),
    ] {
        for (key, value) in flatten(table) {
            let toml::Value::Array(values) = value else {
                return Err(invalid(
                    file,
                    &format!("{section}.{key}"),
                    "must be a list of values".into(),
                ));
            };
            if values.is_empty() {
                return Err(invalid(
                    file,
                    &format!("{section}.{key}"),
                    "must list at least one value".into(),
                ));
            }
            if factors.iter().any(|f: &Factor| f.key == key) {
                return Err(invalid(file, &key, "is varied twice".into()));
            }
            factors.push(Factor {
                key,
                values,
                design,
            });
        }
    }
    Ok(factors)
}

/// Refuses `trial` among the set keys and the factors: the sweep numbers the trials itself.
fn check_no_trial_key(set: &[Override], factors: &[Factor], file: &str) -> Result<(), SweepError> {
    for key in set
        .iter()
        .map(|(k, _)| k)
        .chain(factors.iter().map(|f| &f.key))
    {
        if key == "trial" {
            return Err(invalid(
                file,
                key,
                "is set by the sweep (trial k of every condition runs with trial = k)".into(),
            ));
        }
    }
    Ok(())
}

/// The base scenario's tree with the `[set]` overrides and the steps (the command line's, else
/// the file's) applied.
fn fixed_tree(
    base: &Scenario,
    set: &[Override],
    steps: Option<u64>,
    file: &str,
) -> Result<toml::Value, SweepError> {
    let mut fixed = scenario_tree(base);
    for (key, value) in set {
        set_key(&mut fixed, key, value.clone()).map_err(|r| invalid(file, key, r))?;
    }
    if let Some(steps) = steps {
        let steps = i64::try_from(steps).map_err(|_| {
            invalid(
                file,
                "steps",
                format!("must lie in 1..={}, got {steps}", proto::MAX_STEPS),
            )
        })?;
        set_key(&mut fixed, "steps", toml::Value::Integer(steps))
            .map_err(|r| invalid(file, "steps", r))?;
    }
    Ok(fixed)
}

/// The fixed tree as a scenario; when it is invalid, the error names the `[set]` key that is
/// wrong by itself, if one is.
fn fixed_scenario(
    base: &Scenario,
    fixed: &toml::Value,
    set: &[Override],
    file: &str,
) -> Result<Scenario, SweepError> {
    match scenario_from_value(fixed, file, "set") {
        Ok(s) => Ok(s),
        Err(e) => {
            let alone = scenario_tree(base);
            for (key, value) in set {
                let mut tree = alone.clone();
                if set_key(&mut tree, key, value.clone()).is_ok() {
                    let what = format!("set.{key} = {}", show_value(value));
                    scenario_from_value(&tree, file, &what)?;
                }
            }
            Err(e)
        }
    }
}

/// Checks that every value of every factor, alone on the fixed tree, makes a valid scenario.
fn check_factor_values(
    fixed: &toml::Value,
    factors: &[Factor],
    file: &str,
) -> Result<(), SweepError> {
    for f in factors {
        for v in &f.values {
            let mut tree = fixed.clone();
            set_key(&mut tree, &f.key, v.clone()).map_err(|r| invalid(file, &f.key, r))?;
            scenario_from_value(&tree, file, &format!("{} = {}", f.key, show_value(v)))?;
        }
    }
    Ok(())
}

/// The factor the arms contrast: the file's `contrast`, which must be a crossed factor, else
/// `imitation.enabled` when it is crossed.
fn contrast_key(
    contrast: Option<&String>,
    factors: &[Factor],
    file: &str,
) -> Result<Option<String>, SweepError> {
    match contrast {
        Some(key) => {
            if !factors
                .iter()
                .any(|f| &f.key == key && f.design == Design::Crossed)
            {
                return Err(invalid(
                    file,
                    "contrast",
                    format!("`{key}` is not one of the [crossed] factors"),
                ));
            }
            Ok(Some(key.clone()))
        }
        None => Ok(factors
            .iter()
            .find(|f| f.key == IMITATION_KEY && f.design == Design::Crossed)
            .map(|f| f.key.clone())),
    }
}

/// Bounds the expansion, with checked arithmetic, before anything is expanded: at most
/// [`MAX_CONDITIONS`] conditions (the crossed product times the baseline and each
/// one-at-a-time value) and [`MAX_SWEEP_TRIALS`] trials.
fn check_size(factors: &[Factor], trials: u64, file: &str) -> Result<(), SweepError> {
    let count = factors
        .iter()
        .filter(|f| f.design == Design::Crossed)
        .try_fold(1usize, |n, f| n.checked_mul(f.values.len()))
        .and_then(|product| {
            factors
                .iter()
                .filter(|f| f.design == Design::OneAtATime)
                .try_fold(1usize, |n, f| n.checked_add(f.values.len()))
                .and_then(|variants| product.checked_mul(variants))
        })
        .filter(|&n| n <= MAX_CONDITIONS);
    let Some(count) = count else {
        let sizes: Vec<String> = factors
            .iter()
            .map(|f| format!("{} x{}", f.key, f.values.len()))
            .collect();
        return Err(invalid(
            file,
            "crossed",
            format!(
                "at most {MAX_CONDITIONS} conditions (the crossed product times 1 + the \
                 one-at-a-time values); these factors give more: {}",
                sizes.join(", ")
            ),
        ));
    };
    if (count as u64).saturating_mul(trials) > MAX_SWEEP_TRIALS {
        return Err(invalid(
            file,
            "trials",
            format!(
                "at most {MAX_SWEEP_TRIALS} trials in a sweep; {count} conditions x \
                 {trials} trials is {}",
                (count as u64).saturating_mul(trials)
            ),
        ));
    }
    Ok(())
}

/// The baseline (`None`) then each one-at-a-time value, in the file's order.
fn one_at_a_time_variants(factors: &[Factor]) -> Vec<Option<Override>> {
    let mut variants: Vec<Option<Override>> = vec![None];
    for f in factors.iter().filter(|f| f.design == Design::OneAtATime) {
        variants.extend(f.values.iter().map(|v| Some((f.key.clone(), v.clone()))));
    }
    variants
}

/// Every combination of the crossed factors' values, the first factor varying slowest.
fn crossed_combinations(factors: &[Factor]) -> Vec<Vec<Override>> {
    let mut combos: Vec<Vec<Override>> = vec![Vec::new()];
    for f in factors.iter().filter(|f| f.design == Design::Crossed) {
        combos = combos
            .into_iter()
            .flat_map(|c| {
                f.values.iter().map(move |v| {
                    let mut c = c.clone();
                    c.push((f.key.clone(), v.clone()));
                    c
                })
            })
            .collect();
    }
    combos
}

/// Expands the factors into conditions and cells: the crossed product, times the baseline and
/// each one-at-a-time value; a cell groups the conditions that differ only by the contrast.
fn expand(
    fixed: &toml::Value,
    factors: &[Factor],
    contrast_key: Option<&String>,
    file: &str,
) -> Result<(Vec<Condition>, Vec<Cell>), SweepError> {
    let variants = one_at_a_time_variants(factors);
    let combos = crossed_combinations(factors);
    let mut conditions: Vec<Condition> = Vec::new();
    let mut cells: Vec<Cell> = Vec::new();
    for variant in &variants {
        for combo in &combos {
            let mut overrides = combo.clone();
            if let Some(v) = variant {
                overrides.push(v.clone());
            }
            let condition = make_condition(fixed, &overrides, file)?;
            // A value equal to the base's (or any two overrides giving the same scenario)
            // is one condition, run once, under the first id that named it.
            let id = match conditions
                .iter()
                .find(|c| c.id == condition.id || c.scenario == condition.scenario)
            {
                Some(existing) => existing.id.clone(),
                None => {
                    let id = condition.id.clone();
                    conditions.push(condition);
                    id
                }
            };
            let rest: Vec<Override> = combo
                .iter()
                .filter(|(k, _)| Some(k) != contrast_key)
                .cloned()
                .collect();
            let mut cell_overrides = rest.clone();
            if let Some(v) = variant {
                cell_overrides.push(v.clone());
            }
            let cell_id = override_id(&cell_overrides);
            match cells.iter_mut().find(|c| c.id == cell_id) {
                Some(cell) => cell.arms.push(id),
                None => cells.push(Cell {
                    id: cell_id,
                    crossed: rest,
                    variant: variant.clone(),
                    arms: vec![id],
                }),
            }
        }
    }
    Ok((conditions, cells))
}

/// Sorts every cell's arms in the order of the contrast factor's values (and drops repeats).
fn order_arms(cells: &mut [Cell], conditions: &[Condition], contrast: &Factor) {
    let key = &contrast.key;
    for cell in cells {
        let position = |id: &String| {
            let c = conditions.iter().find(|c| &c.id == id).expect("planned");
            let v = c
                .overrides
                .iter()
                .find(|(k, _)| k == key)
                .map(|(_, v)| v.clone());
            contrast
                .values
                .iter()
                .position(|x| Some(x) == v.as_ref())
                .unwrap_or(usize::MAX)
        };
        cell.arms.sort_by_key(position);
        cell.arms.dedup();
    }
}

/// `key=value` pairs joined by `+` (characters other than letters, digits, `.`, `_` and `-` in
/// values become `_`), or `base` for none.
pub fn override_id(overrides: &[Override]) -> String {
    if overrides.is_empty() {
        return "base".into();
    }
    let clean = |s: &str| -> String {
        s.chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') {
                    c
                } else {
                    '_'
                }
            })
            .collect()
    };
    overrides
        .iter()
        .map(|(k, v)| format!("{}={}", clean(k), clean(&show_value(v))))
        .collect::<Vec<_>>()
        .join("+")
}

/// The condition for `overrides` on the fixed tree. With imitation off, the other `imitation.*`
/// keys change nothing (the brain never reads them), so they are dropped: conditions that differ
/// only by them are one condition, run once.
fn make_condition(
    fixed: &toml::Value,
    overrides: &[Override],
    file: &str,
) -> Result<Condition, SweepError> {
    let apply = |overrides: &[Override]| -> Result<(toml::Value, Scenario), SweepError> {
        let mut tree = fixed.clone();
        for (k, v) in overrides {
            set_key(&mut tree, k, v.clone()).map_err(|reason| SweepError::Invalid {
                file: file.to_string(),
                key: k.clone(),
                reason,
            })?;
        }
        let scenario = scenario_from_value(&tree, file, &override_label(overrides))?;
        Ok((tree, scenario))
    };
    let (_, scenario) = apply(overrides)?;
    let (effective, scenario) = if scenario.imitation.enabled {
        (overrides.to_vec(), scenario)
    } else {
        let kept: Vec<Override> = overrides
            .iter()
            .filter(|(k, _)| !(k.starts_with("imitation.") && k != IMITATION_KEY))
            .cloned()
            .collect();
        let (_, s) = apply(&kept)?;
        (kept, s)
    };
    Ok(Condition {
        id: override_id(&effective),
        overrides: effective,
        robots: scenario.robot_count(),
        scenario: scenario.to_toml_string(),
    })
}

/// Deserialises and validates a scenario tree; `what` names the overrides in errors.
fn scenario_from_value(tree: &toml::Value, file: &str, what: &str) -> Result<Scenario, SweepError> {
    let scenario = read_tree(tree).map_err(|reason| SweepError::Invalid {
        file: file.to_string(),
        key: what.to_string(),
        reason,
    })?;
    scenario.validate(file).map_err(|e| SweepError::Invalid {
        file: file.to_string(),
        key: what.to_string(),
        reason: match e {
            proto::ScenarioError::Invalid { key, reason, .. } => {
                format!("makes scenario key `{key}` invalid: {reason}")
            }
            other => other.to_string(),
        },
    })?;
    Ok(scenario)
}

/// Sets a dotted key (`a.b`, `goal[1].x`, `robots = N`) in a TOML tree: the override
/// `key = value` of the one grammar; the error is its reason.
fn set_key(tree: &mut toml::Value, key: &str, value: toml::Value) -> Result<(), String> {
    proto::overrides::Override::set(key, value)
        .apply(tree)
        .map_err(|e| e.reason().to_string())
}

/// Which trials a process runs: shard `index` (1-based) of `count`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    pub const ALL: Shard = Shard { index: 1, count: 1 };

    /// Parses `i/n` with 1 <= i <= n.
    pub fn parse(text: &str) -> Result<Shard, String> {
        let (i, n) = text
            .split_once('/')
            .ok_or_else(|| format!("expected i/n (e.g. 1/4), got {text:?}"))?;
        let index: usize = i
            .trim()
            .parse()
            .map_err(|_| format!("bad shard index {i:?}"))?;
        let count: usize = n
            .trim()
            .parse()
            .map_err(|_| format!("bad shard count {n:?}"))?;
        if count == 0 || index == 0 || index > count {
            return Err(format!("the shard must satisfy 1 <= i <= n, got {text:?}"));
        }
        Ok(Shard { index, count })
    }

    /// The shard a cluster's job array gives this process, read through `env` (the process's
    /// environment in use): Slurm's `SLURM_ARRAY_TASK_ID` with `SLURM_ARRAY_TASK_MIN` and
    /// `SLURM_ARRAY_TASK_COUNT` (a contiguous `--array=A-B`), or a Kubernetes Indexed Job's
    /// 0-based `JOB_COMPLETION_INDEX` with `count` (the Job's `completions`, which Kubernetes does
    /// not put in the environment). `None` outside a job array; an error names the variable that
    /// is wrong.
    pub fn from_env(
        env: impl Fn(&str) -> Option<String>,
        count: Option<usize>,
    ) -> Result<Option<(Shard, &'static str)>, String> {
        let number = |var: &str| -> Result<Option<usize>, String> {
            env(var)
                .map(|v| {
                    v.trim()
                        .parse::<usize>()
                        .map_err(|_| format!("{var}={v:?} is not a whole number"))
                })
                .transpose()
        };
        if let Some(id) = number("SLURM_ARRAY_TASK_ID")? {
            let min = number("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
            let tasks = match (number("SLURM_ARRAY_TASK_COUNT")?, count) {
                (_, Some(n)) => n,
                (Some(n), None) => n,
                (None, None) => {
                    return Err("SLURM_ARRAY_TASK_ID is set but SLURM_ARRAY_TASK_COUNT is not:                                 give --shard-count"
                        .into())
                }
            };
            let max = number("SLURM_ARRAY_TASK_MAX")?;
            if max.is_some_and(|max| max + 1 != min + tasks) {
                return Err(format!(
                    "the Slurm array {min}-{} has gaps or steps ({tasks} tasks): shards need a                      contiguous --array=A-B, or give --shard i/n",
                    max.unwrap_or_default()
                ));
            }
            if id < min {
                return Err(format!(
                    "SLURM_ARRAY_TASK_ID={id} is below SLURM_ARRAY_TASK_MIN={min}"
                ));
            }
            let shard = Shard::parse(&format!("{}/{tasks}", id - min + 1))
                .map_err(|e| format!("the Slurm array task: {e}"))?;
            return Ok(Some((shard, "Slurm job array")));
        }
        if let Some(index) = number("JOB_COMPLETION_INDEX")? {
            let Some(n) = count else {
                return Err("JOB_COMPLETION_INDEX is set (a Kubernetes Indexed Job) but not the                             number of shards: give --shard-count (the Job's completions)"
                    .into());
            };
            let shard = Shard::parse(&format!("{}/{n}", index + 1))
                .map_err(|e| format!("JOB_COMPLETION_INDEX={index} with --shard-count {n}: {e}"))?;
            return Ok(Some((shard, "Kubernetes Indexed Job")));
        }
        Ok(None)
    }

    /// Whether the trial at `position` in the plan's order belongs to this shard.
    pub fn owns(self, position: usize) -> bool {
        position % self.count == self.index - 1
    }
}

/// What a sweep reports while it runs.
#[derive(Clone, Debug)]
pub enum SweepEvent {
    /// Before the first trial: how many trials this run will do, and the work (robot-ticks).
    Planned {
        to_run: usize,
        already_complete: usize,
        other_shards: usize,
        work: u64,
    },
    /// More robot-ticks done.
    Work(u64),
    /// A trial ran but its results could not all be written: it failed, the sweep goes on.
    TrialFailed(TrialFailure),
    /// A trial finished and its directory is in place.
    TrialDone {
        condition: String,
        trial: u64,
        survival_rate: f64,
        wall_seconds: f64,
        done: usize,
        of: usize,
    },
}

/// A callback for sweep events (called from worker threads).
pub type SweepProgress = Arc<dyn Fn(&SweepEvent) + Send + Sync>;

/// How to run a sweep.
pub struct SweepOptions {
    pub engine: EngineKind,
    /// Trials run at once.
    pub jobs: usize,
    pub shard: Shard,
    /// Set to stop (Ctrl-C): running trials are abandoned, complete ones are kept.
    pub stop: Arc<AtomicBool>,
    pub progress: Option<SweepProgress>,
}

/// What a sweep run did.
#[derive(Clone, Debug, PartialEq)]
pub struct SweepOutcome {
    /// Trials run now.
    pub ran: usize,
    /// Trials of this shard found complete and skipped.
    pub already_complete: usize,
    /// Trials left to other shards.
    pub other_shards: usize,
    /// Whether the run stopped before its last trial.
    pub interrupted: bool,
    pub wall_seconds: f64,
    /// Sum of the trials' own wall times.
    pub trial_seconds: f64,
    /// Trials that ran but whose results could not be written (each also in
    /// [`SweepOutcome::failures_file`] and, when it could be written, the trial's `failure.json`).
    pub failed: Vec<TrialFailure>,
    /// Where the failures are listed (`DIR/failures.json`, or `DIR/failures-<i>-of-<n>.json` for
    /// a shard); removed when a run of the sweep has none.
    pub failures_file: std::path::PathBuf,
}

/// Schema of a sweep's `failures.json`.
pub const FAILURES_SCHEMA: &str = "cogswarm.sweep-failures/1";

/// A trial that ran but whose results could not be written.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct TrialFailure {
    pub condition: String,
    pub trial: u64,
    /// The trial's directory: what could be written is there, with `failure.json`, unless
    /// `recorded_in_dir` is false (the directory itself could not be made or put in place).
    pub dir: String,
    pub reason: String,
    /// Each file that could not be written, and why.
    pub unwritten: Vec<WriteFailure>,
    pub recorded_in_dir: bool,
}

impl std::fmt::Display for TrialFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}/trial-{}: {}",
            self.condition, self.trial, self.reason
        )
    }
}

/// The file that lists a sweep's failed trials, for `shard`.
pub fn failures_file(dir: &Path, shard: Shard) -> std::path::PathBuf {
    if shard == Shard::ALL {
        dir.join("failures.json")
    } else {
        dir.join(format!("failures-{}-of-{}.json", shard.index, shard.count))
    }
}

/// Writes (or, with no failure, removes) the list of failed trials.
fn record_failures(file: &Path, plan: &SweepPlan, shard: Shard, failed: &[TrialFailure]) {
    if failed.is_empty() {
        if let Err(e) = std::fs::remove_file(file) {
            if e.kind() != std::io::ErrorKind::NotFound {
                tracing::warn!("{}: cannot remove: {e}", file.display());
            }
        }
        return;
    }
    let json = serde_json::json!({
        "schema": FAILURES_SCHEMA,
        "sweep": plan.name,
        "shard": format!("{}/{}", shard.index, shard.count),
        "failed": failed,
    });
    let bytes = serde_json::to_vec_pretty(&json).expect("failures serialise");
    if let Err(e) = write_atomic(file, &bytes) {
        tracing::error!(
            "{}: cannot write the list of failed trials: {e}",
            file.display()
        );
    }
}

/// What became of one trial of the sweep.
enum TrialRun {
    Done(Box<Summary>),
    /// It ran, but its results could not all be written.
    Failed(TrialFailure),
    /// It was stopped (the user, or another trial's error).
    Stopped,
}

struct Job {
    condition: usize,
    trial: u64,
    work: u64,
}

/// Runs the plan's trials (those of `options.shard` not yet complete) into `dir`.
pub fn run_sweep(
    plan: &SweepPlan,
    dir: &Path,
    options: &SweepOptions,
) -> Result<SweepOutcome, SweepError> {
    let started = Instant::now();
    let dir_err = |reason: String| SweepError::Dir {
        path: dir.display().to_string(),
        reason,
    };
    if dir.join("sweep.json").exists() {
        let old = read_plan(dir)?;
        if !old.same_design(plan) {
            return Err(dir_err(format!(
                "already holds sweep {:?} ({} conditions, {} ticks) with another design; \
                 choose another --out",
                old.name,
                old.conditions.len(),
                old.steps
            )));
        }
    }
    std::fs::create_dir_all(dir).map_err(|e| dir_err(format!("cannot create: {e}")))?;
    plan.write(dir)?;

    let mut jobs = Vec::new();
    let (mut already_complete, mut other_shards) = (0, 0);
    for (position, (c, k)) in plan.trials().into_iter().enumerate() {
        if !options.shard.owns(position) {
            other_shards += 1;
            continue;
        }
        let condition = &plan.conditions[c];
        let path = trial_dir(dir, &condition.id, k);
        if let Some(summary) = RunDir::new(&path).complete_summary()? {
            let expected = condition.scenario_for(k).to_toml_string();
            let found = std::fs::read_to_string(path.join("scenario.toml")).unwrap_or_default();
            if found != expected || summary.trial != k {
                return Err(SweepError::Dir {
                    path: path.display().to_string(),
                    reason: "holds a trial of another scenario than this sweep's".into(),
                });
            }
            already_complete += 1;
            continue;
        }
        jobs.push(Job {
            condition: c,
            trial: k,
            work: condition.robots as u64 * plan.steps,
        });
    }
    // Longest first, for a short tail; the results do not depend on the order.
    jobs.sort_by_key(|j| std::cmp::Reverse(j.work));
    let total = jobs.len();
    let work: u64 = jobs.iter().map(|j| j.work).sum();
    let emit = |event: SweepEvent| {
        if let Some(p) = &options.progress {
            p(&event);
        }
    };
    emit(SweepEvent::Planned {
        to_run: total,
        already_complete,
        other_shards,
        work,
    });

    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let workers = options.jobs.max(1).min(total.max(1));
    let threads_per_trial = (cores / workers).max(1);
    let queue = Mutex::new(jobs.into_iter().collect::<VecDeque<Job>>());
    let first_error: Mutex<Option<SweepError>> = Mutex::new(None);
    let failures_path = failures_file(dir, options.shard);
    let failed: Mutex<Vec<TrialFailure>> = Mutex::new(Vec::new());
    let done = AtomicU64::new(0);
    let trial_seconds = Mutex::new(0.0f64);
    let abort = Arc::new(AtomicBool::new(false));
    // Stop the trials when the user asks or when another trial failed.
    let stop_watch = {
        let (user, abort) = (options.stop.clone(), abort.clone());
        move || user.load(Ordering::Relaxed) || abort.load(Ordering::Relaxed)
    };

    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                let pool = match rayon::ThreadPoolBuilder::new()
                    .num_threads(threads_per_trial)
                    .build()
                {
                    Ok(pool) => pool,
                    Err(e) => {
                        abort.store(true, Ordering::SeqCst);
                        first_error
                            .lock()
                            .expect("lock")
                            .get_or_insert(dir_err(format!("cannot start a thread pool: {e}")));
                        return;
                    }
                };
                loop {
                    if stop_watch() {
                        return;
                    }
                    let Some(job) = queue.lock().expect("lock").pop_front() else {
                        return;
                    };
                    let result = pool.install(|| run_one(plan, dir, &job, options, &abort));
                    match result {
                        Ok(TrialRun::Failed(failure)) => {
                            tracing::error!("trial {failure}; the sweep goes on");
                            let mut failed = failed.lock().expect("lock");
                            failed.push(failure.clone());
                            record_failures(&failures_path, plan, options.shard, &failed);
                            drop(failed);
                            emit(SweepEvent::TrialFailed(failure));
                        }
                        Ok(TrialRun::Done(summary)) => {
                            let n = done.fetch_add(1, Ordering::SeqCst) as usize + 1;
                            *trial_seconds.lock().expect("lock") += summary.timing.wall_seconds;
                            emit(SweepEvent::TrialDone {
                                condition: plan.conditions[job.condition].id.clone(),
                                trial: job.trial,
                                survival_rate: summary.survival_rate,
                                wall_seconds: summary.timing.wall_seconds,
                                done: n,
                                of: total,
                            });
                        }
                        Ok(TrialRun::Stopped) => return,
                        Err(e) => {
                            abort.store(true, Ordering::SeqCst);
                            first_error.lock().expect("lock").get_or_insert(e);
                            return;
                        }
                    }
                }
            });
        }
    });
    let mut failed = failed.into_inner().expect("lock");
    failed.sort_by(|a, b| (&a.condition, a.trial).cmp(&(&b.condition, b.trial)));
    let ran = done.load(Ordering::SeqCst) as usize;
    let interrupted = ran + failed.len() < total;
    // A run that went through every trial says which failed, if any (an interrupted one keeps
    // the older list: those trials may not have run again).
    if !failed.is_empty() || !interrupted {
        record_failures(&failures_path, plan, options.shard, &failed);
    }
    if let Some(e) = first_error.into_inner().expect("lock") {
        return Err(e);
    }
    Ok(SweepOutcome {
        ran,
        already_complete,
        other_shards,
        interrupted,
        wall_seconds: started.elapsed().as_secs_f64(),
        trial_seconds: trial_seconds.into_inner().expect("lock"),
        failed,
        failures_file: failures_path,
    })
}

/// Runs one trial and puts its directory in place.
fn run_one(
    plan: &SweepPlan,
    dir: &Path,
    job: &Job,
    options: &SweepOptions,
    abort: &Arc<AtomicBool>,
) -> Result<TrialRun, SweepError> {
    let condition = &plan.conditions[job.condition];
    let scenario = condition.scenario_for(job.trial);
    let detail = plan.detail_trials.contains(&job.trial);
    let robots = condition.robots as u64;
    let stop = Arc::new(AtomicBool::new(false));
    // The trial polls its own flag; this callback raises it when the user or a failed trial
    // stops the sweep, and reports the work done.
    let progress: crate::trial::Progress = {
        let report = options.progress.clone();
        let user = options.stop.clone();
        let abort = abort.clone();
        let stop = stop.clone();
        let last = AtomicU64::new(0);
        Box::new(move |ticks: u64| {
            if user.load(Ordering::Relaxed) || abort.load(Ordering::Relaxed) {
                stop.store(true, Ordering::Relaxed);
            }
            if ticks.is_multiple_of(200) {
                if let Some(p) = &report {
                    let before = last.swap(ticks, Ordering::Relaxed);
                    p(&SweepEvent::Work(ticks.saturating_sub(before) * robots));
                }
            }
        })
    };
    let trial_options = TrialOptions {
        dump_maps: detail,
        trajectory_every: if detail { plan.trajectory_every } else { 0 },
        stop,
        progress: Some(progress),
        // The process engine's per-process logs, beside (not inside) the trial's directory.
        log_dir: (options.engine != EngineKind::Inproc).then(|| {
            dir.join("logs")
                .join(&condition.id)
                .join(format!("trial-{}", job.trial))
        }),
        ..TrialOptions::default()
    };
    // A trial whose world died under it is retried once, from scratch (issue 5).
    let output =
        run_trial_retrying(&scenario, options.engine, &trial_options).map_err(|source| {
            SweepError::Trial {
                condition: condition.id.clone(),
                trial: job.trial,
                source,
            }
        })?;
    if !output.summary.complete {
        return Ok(TrialRun::Stopped);
    }
    if let Some(p) = &options.progress {
        let rest = plan.steps - plan.steps / 200 * 200;
        if rest > 0 {
            p(&SweepEvent::Work(rest * robots));
        }
    }
    let last = trial_dir(dir, &condition.id, job.trial);
    let failure = |reason: String, unwritten: Vec<WriteFailure>, recorded_in_dir: bool| {
        TrialRun::Failed(TrialFailure {
            condition: condition.id.clone(),
            trial: job.trial,
            dir: last.display().to_string(),
            reason,
            unwritten,
            recorded_in_dir,
        })
    };
    let parent = last.parent().expect("a trial dir has a parent");
    let name = format!("trial-{}", job.trial);
    if let Err(e) = std::fs::create_dir_all(parent) {
        return Ok(failure(
            format!("{}: cannot create: {e}", parent.display()),
            Vec::new(),
            false,
        ));
    }
    // Leftovers of this trial from a killed run.
    if let Ok(entries) = std::fs::read_dir(parent) {
        for entry in entries.flatten() {
            let file = entry.file_name().to_string_lossy().into_owned();
            if file.starts_with(&format!(".{name}.tmp-")) {
                let _ = std::fs::remove_dir_all(entry.path());
            }
        }
    }
    let tmp = parent.join(format!(".{name}.tmp-{}", std::process::id()));
    let written = output.write(&scenario, &tmp);
    // What could not be written: the trial failed. What could is kept, beside a failure.json
    // that says what is missing (so that the trial is not taken for complete).
    let mut unwritten = None;
    if let Err(e) = written {
        // Named as they will be once the directory is in place.
        let e = match e {
            TrialError::Write { failed, .. } => {
                let (from, to) = (tmp.display().to_string(), last.display().to_string());
                TrialError::Write {
                    dir: to.clone(),
                    failed: failed
                        .into_iter()
                        .map(|f| WriteFailure {
                            path: f.path.replacen(&from, &to, 1),
                            reason: f.reason.replace(&from, &to),
                        })
                        .collect(),
                }
            }
            other => other,
        };
        let record = e.failure_json(&scenario, options.engine);
        let bytes = serde_json::to_vec_pretty(&record).expect("a failure serialises");
        let recorded = write_atomic(&tmp.join(FAILURE_FILE), &bytes);
        if let Err(w) = &recorded {
            tracing::error!("{}: cannot write: {w}", tmp.join(FAILURE_FILE).display());
        }
        let reason = e.to_string();
        let failed = match e {
            TrialError::Write { failed, .. } => failed,
            _ => Vec::new(),
        };
        unwritten = Some((reason, failed, recorded.is_ok()));
    }
    if unwritten.as_ref().is_some_and(|(_, _, recorded)| !recorded) {
        // Without its failure.json the directory would look complete: not put in place.
        let _ = std::fs::remove_dir_all(&tmp);
        let (reason, failed, _) = unwritten.expect("checked");
        return Ok(failure(reason, failed, false));
    }
    if last.exists() {
        // An incomplete directory of an older version, or of a failed run: replace it.
        let _ = std::fs::remove_dir_all(&last);
    }
    if let Err(e) = std::fs::rename(&tmp, &last) {
        let _ = std::fs::remove_dir_all(&tmp);
        let mut reason = format!("{}: cannot put the trial in place: {e}", last.display());
        let mut failed = Vec::new();
        if let Some((cause, unwritten, _)) = unwritten {
            reason = format!("{cause}; {reason}");
            failed = unwritten;
        }
        return Ok(failure(reason, failed, false));
    }
    Ok(match unwritten {
        Some((reason, failed, recorded)) => failure(reason, failed, recorded),
        None => TrialRun::Done(Box::new(output.summary)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(vars: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |key| {
            vars.iter()
                .find(|(k, _)| *k == key)
                .map(|(_, v)| v.to_string())
        }
    }

    #[test]
    fn job_arrays_choose_the_shard_or_say_which_variable_is_wrong() {
        let shard = |index, count| Shard { index, count };
        assert_eq!(Shard::from_env(env(&[]), None), Ok(None));
        // Slurm: `--array=0-3`, task 2 is the third shard of four; `--array=1-4` likewise.
        let slurm = [
            ("SLURM_ARRAY_TASK_ID", "2"),
            ("SLURM_ARRAY_TASK_MIN", "0"),
            ("SLURM_ARRAY_TASK_MAX", "3"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ];
        assert_eq!(
            Shard::from_env(env(&slurm), None),
            Ok(Some((shard(3, 4), "Slurm job array")))
        );
        let one_based = [
            ("SLURM_ARRAY_TASK_ID", "4"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_MAX", "4"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ];
        assert_eq!(
            Shard::from_env(env(&one_based), None).unwrap().unwrap().0,
            shard(4, 4)
        );
        // A stepped array (`--array=0-6:2`) is not a set of shards.
        let stepped = [
            ("SLURM_ARRAY_TASK_ID", "2"),
            ("SLURM_ARRAY_TASK_MIN", "0"),
            ("SLURM_ARRAY_TASK_MAX", "6"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ];
        assert!(Shard::from_env(env(&stepped), None)
            .unwrap_err()
            .contains("contiguous"));
        let bad = [("SLURM_ARRAY_TASK_ID", "x")];
        assert!(Shard::from_env(env(&bad), None)
            .unwrap_err()
            .contains("SLURM_ARRAY_TASK_ID"));
        // Kubernetes: a 0-based index, the count given.
        let k8s = [("JOB_COMPLETION_INDEX", "0")];
        assert_eq!(
            Shard::from_env(env(&k8s), Some(3)),
            Ok(Some((shard(1, 3), "Kubernetes Indexed Job")))
        );
        assert!(Shard::from_env(env(&k8s), None)
            .unwrap_err()
            .contains("--shard-count"));
        let past = [("JOB_COMPLETION_INDEX", "3")];
        assert!(Shard::from_env(env(&past), Some(3)).is_err());
    }

    fn plan(text: &str) -> Result<SweepPlan, SweepError> {
        SweepPlan::from_toml_str(text, "test.toml", Path::new("."), &PlanOverrides::default())
    }

    fn plan_with(
        text: &str,
        trials: Option<u64>,
        steps: Option<u64>,
    ) -> Result<SweepPlan, SweepError> {
        let cli = PlanOverrides { trials, steps };
        SweepPlan::from_toml_str(text, "test.toml", Path::new("."), &cli)
    }

    #[test]
    fn the_paper_sweep_is_the_papers_design() {
        let p = SweepPlan::paper(&PlanOverrides::default()).unwrap();
        assert_eq!((p.trials, p.steps), (10, 20_000));
        assert_eq!(p.conditions.len(), 8);
        assert_eq!(p.trials().len(), 80);
        assert_eq!(p.cells.len(), 4);
        assert_eq!(p.contrast.as_ref().unwrap().key, IMITATION_KEY);
        assert_eq!(p.conditions[0].id, "imitation.enabled=false+robots=20");
        assert_eq!(p.conditions[7].id, "imitation.enabled=true+robots=60");
        assert_eq!(p.cells[3].id, "robots=60");
        assert_eq!(
            p.cells[3].arms,
            vec![
                "imitation.enabled=false+robots=60".to_string(),
                "imitation.enabled=true+robots=60".to_string()
            ]
        );
        let s = p.conditions[7].scenario_for(3);
        assert_eq!(
            (s.robot_count(), s.trial, s.imitation.enabled),
            (60, 3, true)
        );
        let cli = PlanOverrides {
            trials: Some(2),
            steps: Some(500),
        };
        let small = SweepPlan::paper(&cli).unwrap();
        assert_eq!((small.trials, small.steps), (2, 500));
        assert_eq!(small.conditions[0].scenario_for(0).steps, 500);
    }

    #[test]
    fn any_scenario_key_can_vary_one_at_a_time() {
        let p = plan(
            r#"
name = "s"
[set]
robots = 30
[crossed]
imitation.enabled = [false, true]
[one_at_a_time]
"imitation.eta" = [0.001, 0.1]
"imitation.who" = ["needy"]
body.alpha = [0.0006]
"goal[0].x" = [-3.0]
"brain.gamma" = [0.9]
"#,
        )
        .unwrap();
        // Baseline off/on, then eta x2, who, alpha, goal: imitation-off variants of imitation
        // keys are the baseline off condition.
        let ids: Vec<&str> = p.conditions.iter().map(|c| c.id.as_str()).collect();
        assert_eq!(
            ids,
            vec![
                "imitation.enabled=false",
                "imitation.enabled=true",
                "imitation.enabled=true+imitation.eta=0.001",
                "imitation.enabled=true+imitation.eta=0.1",
                "imitation.enabled=true+imitation.who=needy",
                "imitation.enabled=false+body.alpha=0.0006",
                "imitation.enabled=true+body.alpha=0.0006",
                "imitation.enabled=false+goal_0_.x=-3",
                "imitation.enabled=true+goal_0_.x=-3",
            ]
        );
        // gamma = 0.9 is the base's value: its cell compares the base conditions.
        assert_eq!(p.cells.len(), 7);
        assert_eq!(p.cells[6].id, "brain.gamma=0.9");
        assert_eq!(
            p.cells[6].arms,
            vec!["imitation.enabled=false", "imitation.enabled=true"]
        );
        assert_eq!(p.cells[1].id, "imitation.eta=0.001");
        assert_eq!(
            p.cells[1].arms,
            vec![
                "imitation.enabled=false",
                "imitation.enabled=true+imitation.eta=0.001"
            ]
        );
        let s = p
            .condition("imitation.enabled=true+imitation.eta=0.1")
            .unwrap();
        let s = s.scenario_for(0);
        assert_eq!((s.imitation.eta, s.robot_count()), (0.1, 30));
        let g = p.condition("imitation.enabled=true+goal_0_.x=-3").unwrap();
        assert_eq!(g.scenario_for(0).goals[0].x, -3.0);
    }

    fn error(text: &str) -> String {
        plan(text).unwrap_err().to_string()
    }

    #[test]
    fn sweeps_too_large_to_expand_are_refused_before_expansion() {
        let e = error("name = \"s\"\ntrials = 9000000000000000000\n");
        assert!(e.contains("trials") && e.contains("1..=10000"), "{e}");
        let e = plan_with("name = \"s\"\n", Some(u64::MAX), None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("trials"), "{e}");
        let e = plan_with("name = \"s\"\n", None, Some(u64::MAX))
            .unwrap_err()
            .to_string();
        assert!(e.contains("steps") && e.contains("100000000"), "{e}");
        // 40^4 = 2.56 million conditions, every value valid alone: refused by its size, at once.
        let list = |f: &dyn Fn(u32) -> String| (1..=40).map(f).collect::<Vec<_>>().join(", ");
        let text = format!(
            "name = \"s\"\n[crossed]\nseed = [{}]\nsteps = [{}]\n\"imitation.eta\" = [{}]\n\
             \"body.alpha\" = [{}]\n",
            list(&|k| k.to_string()),
            list(&|k| k.to_string()),
            list(&|k| format!("{}", f64::from(k) / 100.0)),
            list(&|k| format!("{}", f64::from(k) / 10000.0)),
        );
        let e = error(&text);
        assert!(
            e.contains("crossed")
                && e.contains("at most 1000 conditions")
                && e.contains("seed x40"),
            "{e}"
        );
        // 100 conditions of 10000 trials each: a million trials.
        let text = format!(
            "name = \"s\"\ntrials = 10000\n[crossed]\nseed = [{}]\n",
            (1..=100)
                .map(|k| k.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
        let e = error(&text);
        assert!(e.contains("at most 100000 trials"), "{e}");
    }

    #[test]
    fn bad_keys_and_values_name_the_file_and_the_key() {
        let e = error("name = \"s\"\n[crossed]\n\"imitation.etaa\" = [0.1]\n");
        assert!(
            e.contains("test.toml") && e.contains("imitation.etaa"),
            "{e}"
        );
        assert!(e.contains("unknown field"), "{e}");
        let e = error("name = \"s\"\n[crossed]\n\"imitation.eta\" = [2.0]\n");
        assert!(
            e.contains("test.toml") && e.contains("imitation.eta"),
            "{e}"
        );
        let e = error("name = \"s\"\n[crossed]\n\"imitation.who\" = [\"everyone\"]\n");
        assert!(e.contains("imitation.who"), "{e}");
        let e = error("name = \"s\"\n[crossed]\nrobots = 20\n");
        assert!(e.contains("crossed.robots") && e.contains("list"), "{e}");
        let e = error("name = \"s\"\n[crossed]\nrobots = [0]\n");
        assert!(e.contains("robots"), "{e}");
        let e = error("name = \"s\"\n[crossed]\n\"steps.x\" = [1]\n");
        assert!(e.contains("steps.x") && e.contains("not a table"), "{e}");
        let e = error("name = \"s\"\n[crossed]\n\"goal[7].x\" = [1.0]\n");
        assert!(e.contains("goal[7].x"), "{e}");
        let e = error("name = \"s\"\nbogus = 1\n");
        assert!(e.contains("test.toml") && e.contains("bogus"), "{e}");
        let e = error("name = \"s\"\ncontrast = \"body.alpha\"\n");
        assert!(e.contains("contrast"), "{e}");
        let e = error("name = \"s\"\n[crossed]\ntrial = [1, 2]\n");
        assert!(e.contains("trial"), "{e}");
    }

    #[test]
    fn shards_partition_the_trials() {
        let s = Shard::parse("2/3").unwrap();
        assert_eq!(s, Shard { index: 2, count: 3 });
        let owned: Vec<usize> = (0..7).filter(|&p| s.owns(p)).collect();
        assert_eq!(owned, vec![1, 4]);
        assert!(Shard::parse("0/2").is_err());
        assert!(Shard::parse("3/2").is_err());
        assert!(Shard::parse("12").is_err());
        assert!((0..10).all(|p| Shard::ALL.owns(p)));
    }
}
