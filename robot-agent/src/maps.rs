//! Saved cognitive maps: what `cogswarm run --save-maps DIR` writes for each robot (at the end of
//! the run, or at its death), and what a leader (`kind = "leader"`) starts with.
//!
//! A map file is framed like a checkpoint ([`crate::checkpoint`]: the same 56-byte header, the
//! same checksum, the payload through proto's one bincode codec) with its own magic
//! `CSWMLMAP` and format [`FORMAT`]; the header's protocol slot is 0, since a map outlives the
//! wire protocol it was made under. The payload is a [`LearnedMap`]: place cells, transitions
//! (as they stood at the header's tick), the goal types discovered. A file that is short, of
//! another format, of another length or checksum, whose payload does not decode or is not
//! sound, is refused with the file's name and the reason; the file's size is checked before it
//! is read, and the codec bounds what decoding may allocate.

use crate::brain::LearnedMap;
use crate::checkpoint::{frame, unframe, CheckpointError, CheckpointHeader, Framing, Seal};
use crate::{Brain, BrainConfig};
use proto::wire::codec;
use proto::{RobotKind, Scenario, MAX_MAP_FILE_BYTES};
use std::path::{Path, PathBuf};

/// The first bytes of every map file.
pub const MAGIC: &[u8; 8] = b"CSWMLMAP";
/// Version of the map file layout (header and payload).
pub const FORMAT: u32 = 1;

const FRAMING: Framing = Framing {
    magic: MAGIC,
    format: FORMAT,
    protocol: 0,
};

/// A map file that cannot be written, read or used; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum MapError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a cogswarm map (bad magic bytes)")]
    BadMagic { path: String },
    #[error("{path}: map format {format} (protocol slot {protocol}): this cogswarm reads map format {FORMAT}")]
    Version {
        path: String,
        format: u32,
        protocol: u32,
    },
    #[error("{path}: {size} bytes, more than a map may hold ({MAX_MAP_FILE_BYTES})")]
    TooLarge { path: String, size: u64 },
    #[error("{path}: {reason}")]
    Corrupt { path: String, reason: String },
    #[error("{path}: the map knows {found} goal types, the scenario has {expected}")]
    GoalTypes {
        path: String,
        found: u32,
        expected: u32,
    },
    #[error("robot {robot} is a leader without a map file")]
    NoMap { robot: u32 },
}

/// The map file of `brain`: what it learned, as it stood at its last tick.
pub fn encode(brain: &Brain) -> Vec<u8> {
    let map = brain.learned_map();
    let header = CheckpointHeader {
        robot: brain.id(),
        tick: brain.last_tick(),
        place_cells: map.place_cells().len() as u32,
        transition_cells: map.transitions().len() as u32,
    };
    frame(&FRAMING, &header, &codec::encode(&map), Seal::Checksum)
}

/// Decodes and checks a map file's bytes; `path` names it in errors.
pub fn decode(bytes: &[u8], path: &str) -> Result<(CheckpointHeader, LearnedMap), MapError> {
    let path = path.to_string();
    let (header, payload) = unframe(&FRAMING, bytes, Seal::Checksum).map_err(|e| match e {
        CheckpointError::BadMagic => MapError::BadMagic { path: path.clone() },
        CheckpointError::Version { format, protocol } => MapError::Version {
            path: path.clone(),
            format,
            protocol,
        },
        other => MapError::Corrupt {
            path: path.clone(),
            reason: other.to_string(),
        },
    })?;
    let corrupt = |reason: String| MapError::Corrupt {
        path: path.clone(),
        reason,
    };
    let map: LearnedMap = codec::decode(payload)
        .map_err(|e| corrupt(format!("corrupt: the map does not decode: {}", e.0)))?;
    map.check()
        .map_err(|e| corrupt(format!("corrupt: the map decodes but is not sound: {e}")))?;
    header
        .check_counts("map", map.place_cells().len(), map.transitions().len())
        .map_err(|e| corrupt(format!("corrupt: {e}")))?;
    Ok((header, map))
}

/// The map file of robot `robot` in `dir`.
pub fn path(dir: &Path, robot: u32) -> PathBuf {
    dir.join(format!("robot-{robot}.map"))
}

/// Writes `brain`'s map to DIR/robot-<id>.map with the one atomic write (durable: a map is
/// kept, unlike a checkpoint).
pub fn write(dir: &Path, brain: &Brain) -> Result<PathBuf, MapError> {
    let target = path(dir, brain.id());
    let io = |source| MapError::Io {
        path: target.display().to_string(),
        source,
    };
    std::fs::create_dir_all(dir).map_err(io)?;
    proto::files::write_atomic(&target, &encode(brain)).map_err(io)?;
    Ok(target)
}

/// Reads and checks the map file at `file`, its size checked before it is read.
pub fn read(file: &Path) -> Result<(CheckpointHeader, LearnedMap), MapError> {
    let name = file.display().to_string();
    let io = |source| MapError::Io {
        path: name.clone(),
        source,
    };
    let size = std::fs::metadata(file).map_err(io)?.len();
    if size > MAX_MAP_FILE_BYTES {
        return Err(MapError::TooLarge { path: name, size });
    }
    let bytes = std::fs::read(file).map_err(io)?;
    decode(&bytes, &name)
}

/// The map file robot `id` of `scenario` starts with: its group's `map`, if it is a leader.
pub fn map_file(scenario: &Scenario, id: u32) -> Option<&Path> {
    let mut first = 0usize;
    for g in &scenario.robot_groups {
        if (id as usize) < first + g.count {
            return g.map.as_deref().filter(|_| g.kind == RobotKind::Leader);
        }
        first += g.count;
    }
    None
}

/// A leader's map, read and checked against `scenario` (its goal types).
fn leader_map(
    scenario: &Scenario,
    file: &Path,
) -> Result<(CheckpointHeader, LearnedMap), MapError> {
    let (header, map) = read(file)?;
    if map.goal_types() != scenario.goal_types() {
        return Err(MapError::GoalTypes {
            path: file.display().to_string(),
            found: map.goal_types(),
            expected: scenario.goal_types(),
        });
    }
    Ok((header, map))
}

/// Reads and checks every leader's map of `scenario` (each file once): what a run does before
/// it starts, so that a missing or corrupt map is an error naming the file, not a failed agent.
pub fn check_scenario(scenario: &Scenario) -> Result<(), MapError> {
    let mut seen: Vec<&Path> = Vec::new();
    for (i, g) in scenario.robot_groups.iter().enumerate() {
        if g.kind != RobotKind::Leader {
            continue;
        }
        let file = g
            .map
            .as_deref()
            .ok_or(MapError::NoMap { robot: i as u32 })?;
        if !seen.contains(&file) {
            leader_map(scenario, file)?;
            seen.push(file);
        }
    }
    Ok(())
}

/// The newborn brain of robot `id` of `scenario`: an empty map, or a leader's saved one.
pub fn brain_for_robot(scenario: &Scenario, id: u32) -> Result<Brain, MapError> {
    let config = BrainConfig::for_robot(scenario, id);
    if config.kind != RobotKind::Leader {
        return Ok(Brain::new(id, config, scenario.seed, scenario.trial));
    }
    let file = map_file(scenario, id).ok_or(MapError::NoMap { robot: id })?;
    let (header, map) = leader_map(scenario, file)?;
    Ok(Brain::with_map(
        id,
        config,
        scenario.seed,
        scenario.trial,
        map,
        header.tick,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::{PeerPose, Perception};

    /// A brain that has walked a little, learned places and found goal type 1.
    fn trained(id: u32, ticks: u64) -> (Brain, Scenario) {
        let scenario = Scenario::paper();
        let mut brain = Brain::new(id, BrainConfig::for_robot(&scenario, id), 3, 0);
        let mut p = Perception::empty(id, scenario.goal_types());
        p.essential[..3].copy_from_slice(&[1.0, 1.0, 1.0]);
        for t in 0..ticks {
            p.tick = t;
            p.compass = (t as f64 * 0.05).sin();
            for (i, l) in p.landmarks.iter_mut().enumerate().take(8) {
                l.id = i as u32;
                l.azimuth = (i as f64 * 0.8 + t as f64 * 0.01).sin() * 3.0;
            }
            p.landmark_count = 8;
            p.satisfied_mask = u32::from(t == ticks / 2);
            brain.step(&p, &[PeerPose::default(); 4]);
        }
        (brain, scenario)
    }

    fn error(bytes: &[u8]) -> String {
        decode(bytes, "m.map").map(|_| ()).unwrap_err().to_string()
    }

    #[test]
    fn a_saved_map_loads_back_equal_and_a_leader_starts_with_it() {
        let (brain, scenario) = trained(4, 300);
        assert!(
            brain.transitions().len() > 1,
            "the brain learned transitions"
        );
        let bytes = encode(&brain);
        let (header, map) = decode(&bytes, "m.map").unwrap();
        assert_eq!(
            (header.robot, header.tick, header.place_cells as usize),
            (4, 299, brain.place_cells().len())
        );
        // The map read back is the brain's, byte for byte through the codec.
        assert_eq!(
            codec::encode(&map),
            codec::encode(&brain.learned_map()),
            "the map round-trips"
        );
        // A leader built from it holds the same place cells and the same transitions, with the
        // weights of the save's tick now at tick 0.
        let leader = Brain::with_map(
            7,
            BrainConfig::for_robot(&scenario, 7),
            1,
            0,
            map,
            header.tick,
        );
        assert_eq!(leader.discovered_count(), 1, "goal type 1 stays discovered");
        let (a, b) = (brain.dump(), leader.dump());
        assert_eq!(a.place_cells, b.place_cells);
        assert_eq!(a.transitions, b.transitions);
    }

    #[test]
    fn corrupt_truncated_and_foreign_maps_are_refused_naming_the_file() {
        let (brain, _) = trained(0, 120);
        let bytes = encode(&brain);
        assert!(error(&bytes[..20]).starts_with("m.map: truncated"));
        assert!(error(&bytes[..bytes.len() - 3]).contains("truncated"));
        let mut flipped = bytes.clone();
        let at = bytes.len() - 10;
        flipped[at] ^= 0x01;
        assert!(error(&flipped).contains("checksum"));
        let mut version = bytes.clone();
        version[8] = 2;
        assert_eq!(
            error(&version),
            "m.map: map format 2 (protocol slot 0): this cogswarm reads map format 1"
        );
        // A checkpoint is not a map.
        let ckpt = crate::checkpoint::encode(
            &brain,
            120,
            &crate::checkpoint::CheckpointKey::from_secret(1),
        );
        assert!(error(&ckpt).contains("not a cogswarm map"));
    }

    #[test]
    fn a_valid_checksum_over_an_unsound_map_is_refused() {
        let (brain, _) = trained(0, 120);
        for case in 0..Brain::FORGERIES {
            let forged = brain.forged(case, 5);
            let map = forged.learned_map();
            if map.check().is_ok() {
                continue; // a forgery of the behaviour state, not of the map
            }
            let bytes = encode(&forged);
            let e = error(&bytes);
            assert!(e.contains("not sound"), "case {case}: {e}");
        }
    }

    #[test]
    fn a_missing_or_foreign_map_file_is_an_error_naming_it() {
        let dir = std::env::temp_dir().join(format!("cogswarm-maps-{}", std::process::id()));
        let (brain, _) = trained(2, 80);
        let written = write(&dir, &brain).unwrap();
        assert_eq!(written, path(&dir, 2));
        assert!(read(&written).is_ok());
        let missing = dir.join("none.map");
        let e = read(&missing).unwrap_err().to_string();
        assert!(e.starts_with(&missing.display().to_string()), "{e}");
        let mut scenario = Scenario::paper();
        scenario.goals.truncate(2);
        let e = leader_map(&scenario, &written).unwrap_err().to_string();
        assert!(e.contains("knows 3 goal types, the scenario has 2"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
