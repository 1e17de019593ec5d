//! One robot's brain as a process of a run (feature `agent`): [`run`] joins the run through
//! `link::AgentLink`, builds the brain from the scenario the world sends, then steps it on every
//! tick's perception (read in place in shared memory) and sends back its command and pose.
//!
//! With a checkpoint directory it writes a checkpoint of its brain there every
//! `faults.checkpoint_every` ticks, before it sends the command of that tick (so the world holds
//! the command only once the checkpoint is whole); with `resume` it starts from that checkpoint
//! (a corrupt or foreign one is refused with the reason, and the brain starts with an empty map).
//! The `robot-agent` binary and `cogswarm agent` are thin commands over [`run`].

use crate::{checkpoint, maps, Brain};
use link::{AgentLink, JoinError, JoinOptions, Next, TransportError};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The command line of an agent process (`robot-agent`, `cogswarm agent`): one definition for
/// both binaries.
#[derive(Clone, Debug, clap::Args)]
pub struct AgentArgs {
    /// Run id of the world to join.
    #[arg(long)]
    pub run_id: String,
    /// The robot this agent drives.
    #[arg(long)]
    pub id: u32,
    /// Write the cognitive map to DIR/robot-<id>.json when the robot dies or the run ends.
    #[arg(long, value_name = "DIR")]
    pub maps_dir: Option<PathBuf>,
    /// Write the learned map to DIR/robot-<id>.map (`maps`, the file a leader starts from) when
    /// the robot dies or the run ends.
    #[arg(long, value_name = "DIR")]
    pub save_maps: Option<PathBuf>,
    /// Give up joining after this long (s).
    #[arg(long, default_value_t = 60)]
    pub connect_timeout_s: u64,
    /// Check that the world lives after this long without a tick (ms).
    #[arg(long, default_value_t = 1000)]
    pub world_timeout_ms: u64,
    /// Write a checkpoint of the brain to DIR/robot-<id>.ckpt every `faults.checkpoint_every`
    /// ticks.
    #[arg(long, value_name = "DIR")]
    pub checkpoint_dir: Option<PathBuf>,
    /// Start from the checkpoint in --checkpoint-dir (a restart after a fault).
    #[arg(long, requires = "checkpoint_dir")]
    pub resume: bool,
}

/// Exit code of an agent whose join was refused.
pub const EXIT_REFUSED: u8 = 2;

/// Why an agent stopped before the end of the run.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error(transparent)]
    Join(#[from] JoinError),
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error(transparent)]
    LearnedMap(#[from] maps::MapError),
    #[error("{path}: cannot write the cognitive map: {source}")]
    Map {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

/// Runs an agent process: logging, [`run`], the exit code (2 when the world refused the join).
pub fn main_with(args: &AgentArgs) -> std::process::ExitCode {
    link::process::start_process("robot-agent", "warn");
    match run(args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            let refused = matches!(e, AgentError::Join(JoinError::Refused { .. }));
            eprintln!("robot-agent {}: error: {e}", args.id);
            std::process::ExitCode::from(if refused { EXIT_REFUSED } else { 1 })
        }
    }
}

/// Drives robot `args.id` of run `args.run_id` until the run ends or its body dies.
pub fn run(args: &AgentArgs) -> Result<(), AgentError> {
    let id = args.id;
    let mut options = JoinOptions::new(&args.run_id, id);
    options.connect_timeout = Duration::from_secs(args.connect_timeout_s);
    options.world_timeout = Duration::from_millis(args.world_timeout_ms);
    let (mut link, joined) = AgentLink::join(options)?;
    let scenario = joined.scenario;
    // The run's checkpoints are keyed by its secret (a hand-started agent without one keys its
    // own by secret 0: no run's supervisor will take them).
    let key = checkpoint::CheckpointKey::from_secret(
        link::secret::secret_from_env(link::secret::SECRET_ENV)?.unwrap_or(0),
    );
    // A leader reads its map from the absolute path the scenario names (made absolute where
    // the scenario file was read), so an agent started in any directory finds it.
    let mut brain = match (&args.checkpoint_dir, args.resume) {
        (Some(dir), true) => match resume(dir, id, &key) {
            Some(brain) => brain,
            None => maps::brain_for_robot(&scenario, id)?,
        },
        _ => maps::brain_for_robot(&scenario, id)?,
    };
    let checkpoints = args
        .checkpoint_dir
        .as_ref()
        .map(|dir| (dir.clone(), scenario.faults.checkpoint_every));

    // The lockstep loop: the batch of tick t holds this robot's perception and the poses its
    // peers published for tick t-1.
    loop {
        let (tick, out) = match link.next_tick()? {
            Next::Tick(view) => (
                view.tick(),
                brain.step_reading(view.perception(), view.peers()),
            ),
            Next::Skip => continue,
            Next::End | Next::BodyDead { .. } => break,
        };
        if let Some((dir, every)) = &checkpoints {
            if let Some(label) = proto::faults::checkpoint_after(tick, *every) {
                if let Err(e) = checkpoint::write(dir, &brain, label, &key) {
                    tracing::warn!(robot = id, tick, "cannot write a checkpoint: {e}");
                }
            }
        }
        link.send(tick, out.command, out.pose)?;
    }
    if link.drops().total() > 0 {
        tracing::warn!(robot = id, drops = ?link.drops(), "messages dropped");
    }
    if let Some(dir) = &args.maps_dir {
        write_map(dir, &brain)?;
    }
    if let Some(dir) = &args.save_maps {
        maps::write(dir, &brain)?;
    }
    Ok(())
}

/// The brain of the checkpoint in `dir`, if there is a sound one.
fn resume(dir: &Path, id: u32, key: &checkpoint::CheckpointKey) -> Option<Brain> {
    match checkpoint::read(dir, id, key) {
        Ok(Some((header, brain))) => {
            tracing::info!(
                robot = id,
                checkpoint_tick = header.tick,
                place_cells = header.place_cells,
                "resumed from the checkpoint"
            );
            Some(brain)
        }
        Ok(None) => {
            tracing::info!(robot = id, "no checkpoint yet: starting with an empty map");
            None
        }
        Err(e) => {
            tracing::error!(
                robot = id,
                "refused the checkpoint {}: {e}; starting with an empty map",
                checkpoint::path(dir, id).display()
            );
            None
        }
    }
}

/// The file an agent writes its cognitive map to.
pub fn map_path(dir: &Path, robot: u32) -> PathBuf {
    dir.join(format!("robot-{robot}.json"))
}

/// Writes the brain's cognitive map atomically to DIR/robot-<id>.json.
fn write_map(dir: &Path, brain: &Brain) -> Result<(), AgentError> {
    let path = map_path(dir, brain.id());
    let fail = |source| AgentError::Map {
        path: path.display().to_string(),
        source,
    };
    let json = serde_json::to_vec(&brain.dump())
        .map_err(|e| fail(std::io::Error::new(std::io::ErrorKind::InvalidData, e)))?;
    proto::files::write_atomic(&path, &json).map_err(fail)
}
