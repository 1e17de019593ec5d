//! `cogswarm-analysis` owns what cogswarm makes of its results once they are on disk: the format
//! of run and sweep directories, the one set of readers for them, the statistics, and what
//! `cogswarm report` and `cogswarm replay` write (`report.md`, `report.json`, `trials.csv`,
//! `robots.csv`, figures, `replay.html`). It runs no trial and talks to no process: no transport,
//! no command line (clap, indicatif and ctrlc stay in the `cogswarm` binary); running trials and
//! sweeps is `orchestrator`'s.
//!
//! | module | owns | imports (within the crate) |
//! | --- | --- | --- |
//! | [`run_dir`] | a run directory's format: `Summary`, `RobotDetail`, `ModeCounts`, `TrajectoryPoint`, the csv writers, `write_atomic` | - |
//! | [`sweep_dir`] | a sweep directory's format: the plan of `sweep.json`, `trials/<condition>/trial-<k>`, how overrides are shown | `run_dir` |
//! | [`readers`] | every read of a run or sweep directory (`RunDir`, `SweepData`, `read_plan`), `ReadError` | `run_dir`, `sweep_dir` |
//! | [`stats`] | the statistical methods (intervals, Mann-Whitney, Fisher, Kaplan-Meier, Holm) | - |
//! | [`sweep_stats`] | the statistics of a sweep: per trial, per arm, compared, sensitivity (`Analysis`) | `readers`, `stats`, `sweep_dir`, `run_dir` |
//! | [`figures`] | the report's figures (SVG and PNG) | `readers`, `sweep_stats`, `stats`, `sweep_dir`, `run_dir` |
//! | [`replay`] | `replay.html` of one run directory | `readers`, `run_dir` |
//! | [`report`] | `cogswarm report`: the report's files, figures and replays | `figures`, `replay`, `sweep_stats`, `readers`, `stats`, `sweep_dir`, `run_dir` |
//!
//! The imports form no cycle: `figures` and `replay` never import `report`, and nothing but
//! `readers` reads a file of a run or sweep directory (writes go through `run_dir::write_file`).

pub mod extras_md;
pub mod figures;
pub mod map_shape;
pub mod readers;
pub mod replay;
pub mod report;
pub mod run_dir;
pub mod section_six;
pub mod stats;
pub mod sweep_dir;
pub mod sweep_stats;

pub use readers::{ReadError, RunDir, SweepData};
pub use run_dir::{ModeCounts, RobotDetail, Summary};
