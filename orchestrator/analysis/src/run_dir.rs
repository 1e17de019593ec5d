//! The output contract of a run directory: `summary.json` (schema `cogswarm.summary/1`),
//! `robots.csv`, `modes.csv`, `trajectories.csv`, `scenario.toml`, `faults.json` (schema
//! `cogswarm.faults/1`, written by the orchestrator's `trial`) and `maps/robot-<id>.json`, all
//! written atomically. The types and the csv writers are here; reading them back is
//! [`crate::readers`]'.

use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Version tag of `summary.json`; bump it when a field changes meaning or disappears.
pub const SUMMARY_SCHEMA: &str = "cogswarm.summary/1";

/// The files of a run directory that are read back.
pub const SUMMARY_FILE: &str = "summary.json";
pub const SCENARIO_FILE: &str = "scenario.toml";
pub const MODES_FILE: &str = "modes.csv";
pub const TRAJECTORIES_FILE: &str = "trajectories.csv";
/// Every fault of the run and how it ended (schema [`FAULTS_SCHEMA`]); only in runs with a fault
/// plan or a fault.
pub const FAULTS_FILE: &str = "faults.json";
/// Version tag of `faults.json`.
pub const FAULTS_SCHEMA: &str = "cogswarm.faults/1";
/// The folder of the dumped cognitive maps, `maps/robot-<id>.json`.
pub const MAPS_DIR: &str = "maps";
/// Why a run failed (schema `cogswarm.failure/1`): a run directory holding it is not complete,
/// even when its `summary.json` was written (a map or another file could not be).
pub const FAILURE_FILE: &str = "failure.json";

/// One robot's line of the summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotDetail {
    pub id: u32,
    pub kind: String,
    /// "survived", "starved" or "crashed".
    pub fate: String,
    pub died_at: Option<u64>,
    /// Tick of first discovery of each goal type (index k-1), `null` if never.
    pub discovered_at: Vec<Option<u64>>,
    pub all_goals_at: Option<u64>,
    pub place_cells: u32,
    pub transition_cells: u32,
    pub imitation_ticks: u64,
    /// Robot-ticks other robots spent imitating this one.
    #[serde(default)]
    pub imitated_ticks: u64,
    /// Crowding: moves the world refused because a wall or another body was in the way.
    #[serde(default)]
    pub collisions: u64,
    /// Crowding: ticks the brain's obstacle avoidance turned the heading away from a close ray.
    #[serde(default)]
    pub avoidance_turns: u64,
    /// How many times a new agent took this robot's body over after a fault.
    #[serde(default)]
    pub restarts: u32,
}

/// What the faults of a trial came to (all zero in a run without faults); each fault's story is
/// in `faults.json`.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FaultCounts {
    /// Agents killed by the plan (scheduled or random kills).
    pub kills: u32,
    /// Hangs injected by the plan.
    pub hangs: u32,
    /// Agents declared hung and killed (injected hangs past `hang_ticks_to_crash`, or agents that
    /// stopped answering on their own).
    pub hangs_detected: u32,
    /// Agents found dead after a missed deadline, without a planned kill.
    pub crashes_detected: u32,
    /// Robots' agents lost to anything but the fault plan: found dead (`crash`) or silent
    /// (`stall`) without a planned kill or hang. A run with any is not the run its scenario
    /// describes, whether or not it is `complete`. (Absent in summaries of older versions: 0.)
    #[serde(default)]
    pub unplanned_losses: u32,
    /// New agents that took a body over.
    pub restarts: u32,
}

/// Wall-clock figures of a run; the only part of the summary that may differ between runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    /// From the trial's start to its end: start-up and admission included.
    pub wall_seconds: f64,
    /// Ticks over `wall_seconds`.
    pub ticks_per_second: f64,
    /// From the trial's start to its first recorded tick: the processes' start-up, admission,
    /// the first perception. (Absent in summaries of older versions: 0.)
    #[serde(default)]
    pub startup_seconds: f64,
    /// Ticks per second from the first recorded tick to the last: the run's steady pace,
    /// start-up left out (0 for a run of fewer than two ticks, and in older summaries).
    #[serde(default)]
    pub steady_ticks_per_second: f64,
}

/// `summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub schema: String,
    pub scenario: String,
    /// "inproc" or "process".
    pub engine: String,
    pub seed: u64,
    pub trial: u64,
    pub robots: usize,
    pub steps: u64,
    pub imitation: bool,
    pub goal_types: u32,
    /// Whether the run went to its last tick (false when it was interrupted, its world died or
    /// a results file could not be written: `failure.json` says why). It says nothing of robots
    /// lost outside the fault plan: `faults.unplanned_losses` counts them.
    pub complete: bool,
    pub survivors: usize,
    pub starved: usize,
    pub crashed: usize,
    pub survival_rate: f64,
    pub all_goals_discovered: usize,
    pub mean_all_goals_at: Option<f64>,
    pub median_all_goals_at: Option<f64>,
    pub robots_detail: Vec<RobotDetail>,
    /// What the fault plan did (see `faults.json`).
    #[serde(default)]
    pub faults: FaultCounts,
    pub timing: Timing,
}

/// Robots in each mode at one tick, and the dead so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModeCounts {
    pub tick: u64,
    pub exploring: u32,
    pub planning: u32,
    pub imitating: u32,
    pub starved: u32,
    pub crashed: u32,
}

/// One robot's published pose at one tick, as kept in `trajectories.csv`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryPoint {
    pub tick: u64,
    pub id: u32,
    pub x: f64,
    pub y: f64,
    pub heading: f64,
    /// "exploring", "planning" or "imitating".
    pub mode: u8,
    pub discovered: u32,
}

/// `trajectories.csv`: tick, id, x, y, heading, mode, discovered.
pub fn trajectories_csv(points: &[TrajectoryPoint]) -> String {
    let mut out = String::from("tick,id,x,y,heading,mode,discovered\n");
    for p in points {
        let mode = proto::Mode::from_byte(p.mode).unwrap_or_default().name();
        let _ = writeln!(
            out,
            "{},{},{:.4},{:.4},{:.4},{},{}",
            p.tick, p.id, p.x, p.y, p.heading, mode, p.discovered
        );
    }
    out
}

/// The one atomic write (temporary file, fsync, rename, fsync of the directory).
pub use proto::files::write_atomic;

/// A file of a run or sweep directory that could not be written.
#[derive(Debug, thiserror::Error)]
#[error("{}: cannot write: {source}", path.display())]
pub struct WriteError {
    pub path: PathBuf,
    #[source]
    pub source: std::io::Error,
}

/// [`write_atomic`], with the path in the error.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    write_atomic(path, bytes).map_err(|source| WriteError {
        path: path.to_path_buf(),
        source,
    })
}

/// `robots.csv`: the summary's per-robot fields, flattened (one `discovered_at_k` per goal type).
pub fn robots_csv(summary: &Summary) -> String {
    let mut out = String::from("id,kind,fate,died_at");
    for k in 1..=summary.goal_types {
        let _ = write!(out, ",discovered_at_{k}");
    }
    out.push_str(
        ",all_goals_at,place_cells,transition_cells,imitation_ticks,restarts,collisions,avoidance_turns\n",
    );
    let opt = |v: Option<u64>| v.map(|t| t.to_string()).unwrap_or_default();
    for r in &summary.robots_detail {
        let _ = write!(out, "{},{},{},{}", r.id, r.kind, r.fate, opt(r.died_at));
        for d in &r.discovered_at {
            let _ = write!(out, ",{}", opt(*d));
        }
        let _ = writeln!(
            out,
            ",{},{},{},{},{},{},{}",
            opt(r.all_goals_at),
            r.place_cells,
            r.transition_cells,
            r.imitation_ticks,
            r.restarts,
            r.collisions,
            r.avoidance_turns
        );
    }
    out
}

/// `modes.csv`: one row per tick.
pub fn modes_csv(modes: &[ModeCounts]) -> String {
    let mut out = String::from("tick,exploring,planning,imitating,starved,crashed\n");
    for m in modes {
        let _ = writeln!(
            out,
            "{},{},{},{},{},{}",
            m.tick, m.exploring, m.planning, m.imitating, m.starved, m.crashed
        );
    }
    out
}

/// Mean and median of a list of ticks; `None` for an empty list.
pub fn mean_and_median(values: &[u64]) -> (Option<f64>, Option<f64>) {
    if values.is_empty() {
        return (None, None);
    }
    let mut sorted = values.to_vec();
    sorted.sort_unstable();
    let n = sorted.len();
    let mean = sorted.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
    let median = if n % 2 == 1 {
        sorted[n / 2] as f64
    } else {
        (sorted[n / 2 - 1] as f64 + sorted[n / 2] as f64) / 2.0
    };
    (Some(mean), Some(median))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_median_of_odd_and_even_lists() {
        assert_eq!(mean_and_median(&[]), (None, None));
        assert_eq!(mean_and_median(&[5, 1, 3]), (Some(3.0), Some(3.0)));
        assert_eq!(mean_and_median(&[4, 1, 3, 10]), (Some(4.5), Some(3.5)));
    }

    #[test]
    fn atomic_write_leaves_only_the_final_file() {
        let dir = std::env::temp_dir().join(format!("cogswarm-atomic-{}", std::process::id()));
        let path = dir.join("a.json");
        write_atomic(&path, b"one").unwrap();
        write_atomic(&path, b"two").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
