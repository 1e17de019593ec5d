//! `replay.html`: one trial to watch in a browser, as a single self-contained file (inline
//! script and style, the trial's data embedded as JSON, nothing fetched): the arena's walls,
//! landmarks and goals, the robots coloured by mode with their trails, play, pause and scrub,
//! and, for a robot picked with the mouse, its cognitive map (from `maps/`).
//!
//! It needs a run directory with `trajectories.csv` (`cogswarm run --trajectory-every N`, or a
//! sweep's detailed trials); maps are shown when the run dumped them.
//!
//! The page writes `ready: ...` into its `#status` element (attribute `data-state="ready"`) once
//! it has drawn its first frame, and `error: ...` on a script error, so that a headless browser
//! can check it. Opening it with `#select=ID&frame=F` picks robot ID and shows frame F at load.

use crate::readers::{ReadError, RunDir};
use crate::run_dir::{write_file, WriteError, TRAJECTORIES_FILE};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

const TEMPLATE: &str = include_str!("../assets/replay.html");
const PLACEHOLDER: &str = "/*__COGSWARM_DATA__*/";

/// A replay page that cannot be made.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error(
        "{}: missing: the run kept no trajectories (run it with --trajectory-every N)",
        path.display()
    )]
    NoTrajectories { path: PathBuf },
    #[error(transparent)]
    Write(#[from] WriteError),
}

#[derive(Serialize)]
struct ArenaData {
    hw: f64,
    hh: f64,
    walls: Vec<[f64; 4]>,
    landmarks: Vec<[f64; 2]>,
    /// [type, x, y, radius]
    goals: Vec<[f64; 4]>,
}

#[derive(Serialize)]
struct Frame {
    t: u64,
    /// Per robot id: [x, y, mode, discovered] or null when not alive.
    p: Vec<Option<(f64, f64, u8, u32)>>,
}

#[derive(Serialize)]
struct RobotInfo {
    kind: String,
    fate: String,
    died_at: Option<u64>,
    discovered_at: Vec<Option<u64>>,
    all_goals_at: Option<u64>,
    imitation_ticks: u64,
}

#[derive(Serialize)]
struct MapData {
    /// Per place-cell id: [x, y, tag mask] (null for a missing id).
    cells: Vec<Option<(f64, f64, u32)>>,
    /// [from, to, weight relative to the strongest]
    edges: Vec<(u32, u32, f64)>,
}

#[derive(Serialize)]
struct ReplayData {
    title: String,
    steps: u64,
    robots: usize,
    radius: f64,
    arena: ArenaData,
    frames: Vec<Frame>,
    #[serde(rename = "robotInfo")]
    robot_info: Vec<RobotInfo>,
    maps: BTreeMap<String, MapData>,
}

fn round(v: f64, digits: i32) -> f64 {
    let f = 10f64.powi(digits);
    (v * f).round() / f
}

/// Writes the replay page of the run directory `run` to `out`.
pub fn write_replay(run: &Path, out: &Path) -> Result<(), ReplayError> {
    let run = RunDir::new(run);
    let summary = run.summary()?;
    let scenario = run.scenario()?;
    let rows = run
        .trajectories()?
        .ok_or_else(|| ReplayError::NoTrajectories {
            path: run.path().join(TRAJECTORIES_FILE),
        })?;
    let n = summary.robots;
    let mut frames: Vec<Frame> = Vec::new();
    for r in &rows {
        if frames.last().is_none_or(|f| f.t != r.tick) {
            frames.push(Frame {
                t: r.tick,
                p: vec![None; n],
            });
        }
        let frame = frames.last_mut().expect("just pushed");
        if let Some(slot) = frame.p.get_mut(r.id as usize) {
            *slot = Some((round(r.x, 3), round(r.y, 3), r.mode.min(2), r.discovered));
        }
    }
    let mut maps = BTreeMap::new();
    for id in 0..n as u32 {
        if let Some(map) = run.map(id)? {
            let size = map
                .place_cells
                .iter()
                .map(|c| c.id as usize + 1)
                .max()
                .unwrap_or(0);
            let mut cells = vec![None; size];
            for c in &map.place_cells {
                let mask = c
                    .motivations
                    .iter()
                    .filter(|&&k| (1..=32).contains(&k))
                    .fold(0u32, |m, &k| m | 1 << (k - 1));
                cells[c.id as usize] = Some((
                    round(c.recruited_at[0], 3),
                    round(c.recruited_at[1], 3),
                    mask,
                ));
            }
            let max_w = map
                .transitions
                .iter()
                .map(|t| t.weight)
                .fold(0.0, f64::max)
                .max(1e-12);
            let edges = map
                .transitions
                .iter()
                .map(|t| (t.from, t.to, round(t.weight / max_w, 3)))
                .collect();
            maps.insert(id.to_string(), MapData { cells, edges });
        }
    }
    let data = ReplayData {
        title: format!(
            "cogswarm replay: {}, seed {}, trial {}, {} robots, imitation {}, {} ticks ({} of {} survived)",
            summary.scenario,
            summary.seed,
            summary.trial,
            summary.robots,
            if summary.imitation { "on" } else { "off" },
            summary.steps,
            summary.survivors,
            summary.robots
        ),
        steps: summary.steps,
        robots: n,
        radius: scenario.body.radius,
        arena: ArenaData {
            hw: scenario.arena.width / 2.0,
            hh: scenario.arena.height / 2.0,
            walls: scenario.arena.walls.clone(),
            landmarks: scenario.landmark_positions(),
            goals: scenario.goal_discs(),
        },
        frames,
        robot_info: summary
            .robots_detail
            .iter()
            .map(|r| RobotInfo {
                kind: r.kind.clone(),
                fate: r.fate.clone(),
                died_at: r.died_at,
                discovered_at: r.discovered_at.clone(),
                all_goals_at: r.all_goals_at,
                imitation_ticks: r.imitation_ticks,
            })
            .collect(),
        maps,
    };
    // Inside a <script> element, "</" must not appear.
    let json = serde_json::to_string(&data)
        .expect("replay data serialises")
        .replace("</", "<\\/");
    let html = TEMPLATE.replacen(PLACEHOLDER, &json, 1);
    Ok(write_file(out, html.as_bytes())?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_template_has_one_data_slot_and_no_network() {
        assert_eq!(TEMPLATE.matches(PLACEHOLDER).count(), 1);
        for banned in [
            "http://",
            "https://",
            "src=",
            "fetch(",
            "XMLHttpRequest",
            "import ",
        ] {
            assert!(
                !TEMPLATE.contains(banned),
                "the page must load nothing: {banned}"
            );
        }
    }
}
