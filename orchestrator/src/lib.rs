//! `orchestrator` owns the user's side of cogswarm: reading scenarios, running trials on an
//! engine (in-process here; the process engine spawns the world and the agents), recording what a
//! trial measures, and writing the run directory (`summary.json`, `robots.csv`, `modes.csv`,
//! maps). The `cogswarm` binary is a thin command line over it.

pub mod bench;
pub mod faults;
pub mod inproc;
pub mod process;
pub mod recorder;
pub mod sweep;
pub mod trial;

pub use cogswarm_analysis::{ModeCounts, RobotDetail, Summary};
pub use trial::{run_trial, EngineKind, TrialError, TrialOptions, TrialOutput};
