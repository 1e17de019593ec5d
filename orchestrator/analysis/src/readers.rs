//! The one set of readers of run and sweep directories: everything the report, the figures, the
//! replay and a resumed sweep read from disk goes through here, and a file that is absent when it
//! must be there, unreadable, or not what cogswarm writes is a [`ReadError`] naming the file and
//! the reason (never a panic).

use crate::run_dir::{
    ModeCounts, Summary, TrajectoryPoint, FAILURE_FILE, FAULTS_FILE, FAULTS_SCHEMA, MAPS_DIR,
    MODES_FILE, SCENARIO_FILE, SUMMARY_FILE, TRAJECTORIES_FILE,
};
use crate::sweep_dir::{
    override_label, show_value, trial_dir, Cell, SweepPlan, PLAN_FILE, PLAN_SCHEMA,
};
use proto::faults::FaultRecord;
use proto::{Mode, Scenario};
use robot_agent::CognitiveMapDump;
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

/// Checks a summary read back before anything is sized by it: the counts within the scenario's
/// bounds, one detail per robot with its own id and one discovery per goal type.
fn check_summary(s: &Summary) -> Result<(), String> {
    if s.robots == 0 || s.robots > proto::MAX_ROBOTS {
        return Err(format!(
            "robots: must lie in 1..={}, got {}",
            proto::MAX_ROBOTS,
            s.robots
        ));
    }
    if s.steps == 0 || s.steps > proto::MAX_STEPS {
        return Err(format!(
            "steps: must lie in 1..={}, got {}",
            proto::MAX_STEPS,
            s.steps
        ));
    }
    if s.goal_types as usize > proto::MAX_GOAL_TYPES {
        return Err(format!(
            "goal_types: at most {}, got {}",
            proto::MAX_GOAL_TYPES,
            s.goal_types
        ));
    }
    if s.robots_detail.len() != s.robots {
        return Err(format!(
            "robots_detail: {} entries for {} robots",
            s.robots_detail.len(),
            s.robots
        ));
    }
    for (i, r) in s.robots_detail.iter().enumerate() {
        if r.id as usize != i {
            return Err(format!("robots_detail[{i}].id: must be {i}, got {}", r.id));
        }
        if r.discovered_at.len() != s.goal_types as usize {
            return Err(format!(
                "robots_detail[{i}].discovered_at: {} entries for {} goal types",
                r.discovered_at.len(),
                s.goal_types
            ));
        }
    }
    Ok(())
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
        let summary: Summary = serde_json::from_str(&text)
            .map_err(|e| invalid(&path, format!("not a run summary: {e}")))?;
        check_summary(&summary).map_err(|reason| invalid(&path, reason))?;
        Ok(summary)
    }

    /// `summary.json` if the run is complete; `Ok(None)` if the file is absent, the run was
    /// interrupted, or a `failure.json` says some of its files could not be written. A sweep's
    /// trial directory is complete once its summary is there (it is written last, and the
    /// directory is renamed into place only then) and no failure is.
    pub fn complete_summary(&self) -> Result<Option<Summary>, ReadError> {
        if !self.path.join(SUMMARY_FILE).exists() || self.path.join(FAILURE_FILE).exists() {
            return Ok(None);
        }
        let summary = self.summary()?;
        Ok(summary.complete.then_some(summary))
    }

    /// `scenario.toml`: the scenario the run ran.
    pub fn scenario(&self) -> Result<Scenario, ReadError> {
        Ok(Scenario::from_file_as_written(
            &self.path.join(SCENARIO_FILE),
        )?)
    }

    /// `modes.csv`: robots in each mode at every tick.
    pub fn modes(&self) -> Result<Vec<ModeCounts>, ReadError> {
        let header = "tick,exploring,planning,imitating,starved,crashed";
        csv_rows(&self.path.join(MODES_FILE), header, |f| {
            Some(ModeCounts {
                tick: f[0].parse().ok()?,
                exploring: f[1].parse().ok()?,
                planning: f[2].parse().ok()?,
                imitating: f[3].parse().ok()?,
                starved: f[4].parse().ok()?,
                crashed: f[5].parse().ok()?,
            })
        })
    }

    /// Whether the run kept its trajectories (`--trajectory-every N`, a sweep's detailed trials).
    pub fn has_trajectories(&self) -> bool {
        self.path.join(TRAJECTORIES_FILE).exists()
    }

    /// Whether the run dumped its robots' cognitive maps.
    pub fn has_maps(&self) -> bool {
        self.path.join(MAPS_DIR).exists()
    }

    /// `trajectories.csv` (tick, id, x, y, heading, mode, discovered); `Ok(None)` if the run
    /// kept none.
    pub fn trajectories(&self) -> Result<Option<Vec<TrajectoryPoint>>, ReadError> {
        let path = self.path.join(TRAJECTORIES_FILE);
        if !path.exists() {
            return Ok(None);
        }
        let header = "tick,id,x,y,heading,mode,discovered";
        csv_rows(&path, header, |f| {
            let mode = [Mode::Exploring, Mode::Planning, Mode::Imitating]
                .into_iter()
                .find(|m| m.name() == f[5])?;
            Some(TrajectoryPoint {
                tick: f[0].parse().ok()?,
                id: f[1].parse().ok()?,
                x: f[2].parse().ok()?,
                y: f[3].parse().ok()?,
                heading: f[4].parse().ok()?,
                mode: mode.to_byte(),
                discovered: f[6].parse().ok()?,
            })
        })
        .map(Some)
    }

    /// The `faults` of `faults.json`: every fault and how it ended, in the order they happened;
    /// `Ok(None)` if the run has no such file (no fault plan and no fault).
    pub fn faults(&self) -> Result<Option<Vec<FaultRecord>>, ReadError> {
        #[derive(serde::Deserialize)]
        struct FaultsFile {
            schema: String,
            faults: Vec<FaultRecord>,
        }
        let path = self.path.join(FAULTS_FILE);
        if !path.exists() {
            return Ok(None);
        }
        let text = read_text(&path)?;
        let file: FaultsFile = serde_json::from_str(&text)
            .map_err(|e| invalid(&path, format!("not a faults file: {e}")))?;
        if file.schema != FAULTS_SCHEMA {
            return Err(invalid(
                &path,
                format!("schema: expected {FAULTS_SCHEMA}, got {}", file.schema),
            ));
        }
        Ok(Some(file.faults))
    }

    /// `maps/robot-<id>.json`; `Ok(None)` if the run did not dump it.
    pub fn map(&self, robot: u32) -> Result<Option<CognitiveMapDump>, ReadError> {
        let path = self.path.join(MAPS_DIR).join(format!("robot-{robot}.json"));
        if !path.exists() {
            return Ok(None);
        }
        let text = read_text(&path)?;
        let map: CognitiveMapDump = serde_json::from_str(&text)
            .map_err(|e| invalid(&path, format!("not a cognitive map: {e}")))?;
        map.check(robot)
            .map_err(|reason| invalid(&path, format!("not a sound cognitive map: {reason}")))?;
        Ok(Some(map))
    }
}

/// One complete trial as read from its directory.
#[derive(Clone, Debug)]
pub struct TrialData {
    /// Index of its condition in the plan.
    pub condition: usize,
    pub trial: u64,
    /// Its run directory.
    pub run: RunDir,
    pub summary: Summary,
}

/// A sweep's plan and the trials found in its directory.
#[derive(Clone, Debug)]
pub struct SweepData {
    pub dir: PathBuf,
    pub plan: SweepPlan,
    /// In the plan's order: condition by condition, trial by trial.
    pub trials: Vec<TrialData>,
    /// Planned trials not (or not completely) there.
    pub missing: Vec<(String, u64)>,
}

impl SweepData {
    /// Reads the plan and every complete trial of `dir` (none may be there yet).
    pub fn load(dir: &Path) -> Result<SweepData, ReadError> {
        let plan = read_plan(dir)?;
        let mut trials = Vec::new();
        let mut missing = Vec::new();
        for (c, k) in plan.trials() {
            let id = &plan.conditions[c].id;
            let run = RunDir::new(trial_dir(dir, id, k));
            match run.complete_summary()? {
                Some(summary) => trials.push(TrialData {
                    condition: c,
                    trial: k,
                    run,
                    summary,
                }),
                None => missing.push((id.clone(), k)),
            }
        }
        Ok(SweepData {
            dir: dir.to_path_buf(),
            plan,
            trials,
            missing,
        })
    }

    /// The trials of the conditions named.
    pub fn trials_of<'a>(
        &'a self,
        conditions: &'a [String],
    ) -> impl Iterator<Item = &'a TrialData> {
        self.trials
            .iter()
            .filter(move |t| conditions.contains(&self.plan.conditions[t.condition].id))
    }

    /// A trial of a condition, if present.
    pub fn trial(&self, condition: &str, k: u64) -> Option<&TrialData> {
        self.trials
            .iter()
            .find(|t| self.plan.conditions[t.condition].id == condition && t.trial == k)
    }

    /// How an arm (a condition) is named in tables: the contrast's value (`off`/`on` for a
    /// boolean), or the condition id without a contrast.
    pub fn arm_label(&self, condition: &str) -> String {
        let Some(contrast) = &self.plan.contrast else {
            return condition.to_string();
        };
        let value = self
            .plan
            .condition(condition)
            .and_then(|c| c.overrides.iter().find(|(k, _)| k == &contrast.key))
            .map(|(_, v)| v.clone());
        match value {
            Some(toml::Value::Boolean(b)) => if b { "on" } else { "off" }.to_string(),
            Some(v) => show_value(&v),
            None => "base".into(),
        }
    }

    /// A readable label of a cell.
    pub fn cell_label(cell: &Cell) -> String {
        let mut all = cell.crossed.clone();
        all.extend(cell.variant.clone());
        override_label(&all)
    }

    /// The cell shown in the map and trajectory figures: the baseline cell with the most robots.
    pub fn showcase_cell(&self) -> Option<&Cell> {
        let plan = &self.plan;
        plan.cells
            .iter()
            .filter(|c| c.variant.is_none())
            .max_by_key(|c| {
                c.arms
                    .iter()
                    .filter_map(|id| plan.condition(id))
                    .map(|c| c.robots)
                    .max()
                    .unwrap_or(0)
            })
            .or_else(|| plan.cells.first())
    }

    /// The detailed trial (maps and trajectories) of the showcase cell's treatment arm (`treated`)
    /// or control arm.
    pub fn showcase_trial(&self, treated: bool) -> Option<&TrialData> {
        let cell = self.showcase_cell()?;
        let id = if treated {
            cell.arms.last()?
        } else {
            cell.arms.first()?
        };
        self.plan
            .detail_trials
            .iter()
            .filter_map(|&k| self.trial(id, k))
            .find(|t| t.run.has_trajectories() || t.run.has_maps())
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

/// The rows of the csv file `path`, whose first line must be `header` exactly: every non-empty
/// line has as many fields as the header and is parsed by `row`; a line it cannot parse is an
/// error naming the file and the line.
fn csv_rows<T>(
    path: &Path,
    header: &str,
    row: impl Fn(&[&str]) -> Option<T>,
) -> Result<Vec<T>, ReadError> {
    let text = read_text(path)?;
    let mut lines = text.lines();
    let first = lines.next().unwrap_or_default();
    if first != header {
        return Err(invalid(path, format!("unexpected header {first:?}")));
    }
    let columns = header.split(',').count();
    lines
        .enumerate()
        .filter(|(_, l)| !l.is_empty())
        .map(|(i, line)| {
            let fields: Vec<&str> = line.split(',').collect();
            (fields.len() == columns)
                .then(|| row(&fields))
                .flatten()
                .ok_or_else(|| invalid(path, format!("line {}: cannot parse {line:?}", i + 2)))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faults_parse_and_a_wrong_schema_is_named() {
        let dir = std::env::temp_dir().join(format!("cogswarm-faults-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let run = RunDir::new(&dir);
        assert!(run.faults().unwrap().is_none());
        let path = dir.join(FAULTS_FILE);
        std::fs::write(
            &path,
            r#"{"schema": "cogswarm.faults/1", "attempt": 1, "plan": {}, "faults": [
                {"kind": "kill", "robot": 3, "tick": 50, "detected_at": 51, "outcome": "crashed"}]}"#,
        )
        .unwrap();
        let faults = run.faults().unwrap().unwrap();
        assert_eq!(faults.len(), 1);
        assert_eq!((faults[0].robot, faults[0].tick), (Some(3), 50));
        std::fs::write(&path, r#"{"schema": "cogswarm.faults/9", "faults": []}"#).unwrap();
        let err = run.faults().unwrap_err().to_string();
        assert!(
            err.contains("faults.json") && err.contains("schema"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn trajectories_parse_and_reject_garbage() {
        let dir = std::env::temp_dir().join(format!("cogswarm-traj-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("trajectories.csv");
        let run = RunDir::new(&dir);
        std::fs::write(
            &path,
            "tick,id,x,y,heading,mode,discovered\n0,1,0.5,-1.25,3.1,imitating,2\n",
        )
        .unwrap();
        let rows = run.trajectories().unwrap().unwrap();
        assert_eq!(rows.len(), 1);
        assert_eq!((rows[0].id, rows[0].mode, rows[0].discovered), (1, 2, 2));
        std::fs::write(
            &path,
            "tick,id,x,y,heading,mode,discovered\n0,1,zz,0,0,planning,0\n",
        )
        .unwrap();
        assert!(run
            .trajectories()
            .unwrap_err()
            .to_string()
            .contains("line 2"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn bad_or_missing_files_are_errors_naming_the_file() {
        let dir = std::env::temp_dir().join(format!("cogswarm-readers-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("maps")).unwrap();
        let run = RunDir::new(&dir);
        // Absent: optional files are None, required ones are errors.
        assert!(run.complete_summary().unwrap().is_none());
        assert!(run.trajectories().unwrap().is_none());
        assert!(run.map(3).unwrap().is_none());
        let names = |e: ReadError, file: &str| {
            let text = e.to_string();
            assert!(text.contains(file), "{text}");
            text
        };
        assert!(names(run.summary().unwrap_err(), "summary.json").contains("cannot read"));
        names(run.modes().unwrap_err(), "modes.csv");
        names(run.scenario().unwrap_err(), "scenario.toml");
        names(read_plan(&dir).unwrap_err(), "sweep.json");
        // Present but not what cogswarm writes.
        std::fs::write(dir.join("summary.json"), "{\"schema\": 1}").unwrap();
        assert!(names(run.summary().unwrap_err(), "summary.json").contains("not a run summary"));
        assert!(run.complete_summary().is_err());
        std::fs::write(dir.join("modes.csv"), "tick,imitating\n0,1\n").unwrap();
        assert!(names(run.modes().unwrap_err(), "modes.csv").contains("header"));
        std::fs::write(
            dir.join("modes.csv"),
            "tick,exploring,planning,imitating,starved,crashed\n0,1,2,x,0,0\n",
        )
        .unwrap();
        assert!(names(run.modes().unwrap_err(), "modes.csv").contains("line 2"));
        std::fs::write(dir.join("maps").join("robot-3.json"), "[").unwrap();
        assert!(names(run.map(3).unwrap_err(), "robot-3.json").contains("not a cognitive map"));
        std::fs::write(dir.join("sweep.json"), "{}").unwrap();
        names(read_plan(&dir).unwrap_err(), "sweep.json");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
