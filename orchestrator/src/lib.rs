//! `orchestrator` owns the user's side of cogswarm: reading scenarios, running trials on an
//! engine (in-process here; the process engine spawns the world and the agents), recording what a
//! trial measures, writing the run directory (`summary.json`, `robots.csv`, `modes.csv`, maps),
//! and planning and running sweeps. The `cogswarm` binary is a thin command line over it, and
//! holds every command-line type (clap): the run flags, the fault flags (`fault_flags.rs`) and the
//! subcommands' arguments.
//!
//! `export` writes a finished run as an MCAP file of ROS 2 messages (`cogswarm export --mcap`)
//! through channels a live Foxglove view can share.
//!
//! The format of run and sweep directories, reading them back, the statistics, the report, the
//! figures and the replay are `cogswarm_analysis`'s (orchestrator/analysis), which runs nothing.

pub mod bench;
mod children;
pub mod engine;
pub mod export;
pub mod inproc;
pub mod live;
pub mod plan_check;
pub mod process;
pub mod recorder;
pub mod relay;
pub mod sockets;
pub mod sweep;
mod team;
pub mod trial;

pub use cogswarm_analysis::{ModeCounts, RobotDetail, Summary};
pub use engine::{run_trial, Engine};
pub use trial::{EngineKind, TrialError, TrialOptions, TrialOutput};
