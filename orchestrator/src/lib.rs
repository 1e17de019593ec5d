//! `orchestrator` owns the user's side of cogswarm: reading scenarios, running trials on an
//! engine (in-process here; the process engine spawns the world and the agents), recording what a
//! trial measures, and writing the run directory (`summary.json`, `robots.csv`, `modes.csv`,
//! maps). The `cogswarm` binary is a thin command line over it, and holds every command-line type
//! (clap): the run flags, the fault flags (`fault_flags.rs`) and the subcommands' arguments.

pub mod bench;
pub mod figures;
pub mod inproc;
pub mod outputs;
pub mod process;
pub mod recorder;
pub mod replay;
pub mod report;
pub mod stats;
pub mod sweep;
pub mod trial;

pub use outputs::{ModeCounts, RobotDetail, Summary};
pub use trial::{run_trial, EngineKind, TrialError, TrialOptions, TrialOutput};
