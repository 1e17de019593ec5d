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

use crate::figures::read_map;
use crate::report::ReportError;
use cogswarm_analysis::run_dir::{write_atomic, Summary};
use proto::Scenario;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

const TEMPLATE: &str = include_str!("../assets/replay.html");
const PLACEHOLDER: &str = "/*__COGSWARM_DATA__*/";

/// One line of `trajectories.csv`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrajectoryRow {
    pub tick: u64,
    pub id: u32,
    pub x: f64,
    pub y: f64,
    pub heading: f64,
    /// 0 exploring, 1 planning, 2 imitating.
    pub mode: u8,
    pub discovered: u32,
}

/// Reads `trajectories.csv` (tick, id, x, y, heading, mode, discovered).
pub fn read_trajectories(path: &Path) -> Result<Vec<TrajectoryRow>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read: {e}"))?;
    let mut lines = text.lines();
    let header = lines.next().unwrap_or_default();
    if header != "tick,id,x,y,heading,mode,discovered" {
        return Err(format!("unexpected header {header:?}"));
    }
    lines
        .enumerate()
        .filter(|(_, l)| !l.is_empty())
        .map(|(i, line)| {
            let bad = || format!("line {}: cannot parse {line:?}", i + 2);
            let f: Vec<&str> = line.split(',').collect();
            if f.len() != 7 {
                return Err(bad());
            }
            let mode = match f[5] {
                "exploring" => 0,
                "planning" => 1,
                "imitating" => 2,
                _ => return Err(bad()),
            };
            Ok(TrajectoryRow {
                tick: f[0].parse().map_err(|_| bad())?,
                id: f[1].parse().map_err(|_| bad())?,
                x: f[2].parse().map_err(|_| bad())?,
                y: f[3].parse().map_err(|_| bad())?,
                heading: f[4].parse().map_err(|_| bad())?,
                mode,
                discovered: f[6].parse().map_err(|_| bad())?,
            })
        })
        .collect()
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
pub fn write_replay(run: &Path, out: &Path) -> Result<(), ReportError> {
    let read = |name: &str| -> Result<String, ReportError> {
        let path = run.join(name);
        std::fs::read_to_string(&path).map_err(|e| ReportError::Read {
            path: path.display().to_string(),
            reason: format!("cannot read: {e}"),
        })
    };
    let summary: Summary =
        serde_json::from_str(&read("summary.json")?).map_err(|e| ReportError::Read {
            path: run.join("summary.json").display().to_string(),
            reason: format!("not a run summary: {e}"),
        })?;
    let scenario_path = run.join("scenario.toml");
    let scenario = Scenario::from_file(&scenario_path).map_err(|e| ReportError::Read {
        path: scenario_path.display().to_string(),
        reason: e.to_string(),
    })?;
    let traj_path = run.join("trajectories.csv");
    if !traj_path.exists() {
        return Err(ReportError::Read {
            path: traj_path.display().to_string(),
            reason: "missing: the run kept no trajectories (run it with --trajectory-every N)"
                .into(),
        });
    }
    let rows = read_trajectories(&traj_path).map_err(|reason| ReportError::Read {
        path: traj_path.display().to_string(),
        reason,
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
        if let Some(map) = read_map(run, id)? {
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
            goals: scenario
                .goals
                .iter()
                .map(|g| [f64::from(g.goal_type), g.x, g.y, g.radius])
                .collect(),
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
    write_atomic(out, html.as_bytes()).map_err(|source| ReportError::Write {
        path: out.display().to_string(),
        source,
    })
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

    #[test]
    fn trajectories_parse_and_reject_garbage() {
        let dir = std::env::temp_dir().join(format!("cogswarm-traj-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("trajectories.csv");
        std::fs::write(
            &path,
            "tick,id,x,y,heading,mode,discovered\n0,1,0.5,-1.25,3.1,imitating,2\n",
        )
        .unwrap();
        let rows = read_trajectories(&path).unwrap();
        assert_eq!(rows.len(), 1);
        assert_eq!((rows[0].id, rows[0].mode, rows[0].discovered), (1, 2, 2));
        std::fs::write(
            &path,
            "tick,id,x,y,heading,mode,discovered\n0,1,zz,0,0,planning,0\n",
        )
        .unwrap();
        assert!(read_trajectories(&path).unwrap_err().contains("line 2"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
