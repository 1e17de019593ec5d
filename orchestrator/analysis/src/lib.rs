//! `cogswarm-analysis` owns what cogswarm makes of its results once they are on disk: the format
//! of a run directory (`summary.json`, `robots.csv`, `modes.csv`, `trajectories.csv`) and the
//! statistics computed from it. It runs nothing and talks to no process: no transport, no
//! command line.

pub mod figures;
pub mod readers;
pub mod replay;
pub mod report;
pub mod run_dir;
pub mod stats;
pub mod sweep_dir;
pub mod sweep_stats;

pub use run_dir::{ModeCounts, RobotDetail, Summary};
