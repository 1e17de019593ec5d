//! One robot's brain as a process of a run (feature `agent`): [`run`] joins the run through
//! `link::AgentLink`, builds the brain from the scenario the world sends, then steps it on every
//! tick's perception (read in place in shared memory) and sends back its command and pose.
//!
//! With a checkpoint directory it writes a checkpoint of its brain there every
//! `faults.checkpoint_every` ticks, before it sends the command of that tick (so the world holds
//! the command only once the checkpoint is whole); with `resume` it starts from that checkpoint
//! (a corrupt or foreign one is refused with the reason, and the brain starts with an empty map).
//! With `--socket` it joins over a Unix domain socket instead (the socket peer, `link::socket`);
//! one loop, [`drive`], steps the brain over either link ([`TickLink`]). An agent on another
//! host than the world's is an ordinary agent of its host's relay (`cogswarm agents`), on
//! iceoryx2 like any other.
//!
//! The `robot-agent` binary and `cogswarm agent` are thin commands over [`run`].

use crate::{checkpoint, maps, Brain, StepOutput};
use link::socket::SocketAgent;
use link::{AgentLink, JoinError, JoinOptions, Next, TransportError};
use proto::frames::FrameNext;
use proto::{Command, PeerPose, Scenario};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The command line of an agent process (`robot-agent`, `cogswarm agent`): one definition for
/// both binaries.
#[derive(Clone, Debug, clap::Args)]
pub struct AgentArgs {
    /// Run id of the world to join (default: `COGSWARM_RUN_ID`, which the orchestrator sets).
    #[arg(long, env = link::process::RUN_ID_ENV, hide_env_values = true)]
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
    /// Shift the checkpoint schedule by this many ticks: checkpoints that only a live view reads
    /// (`cogswarm run --view`), spread over the robots so that they do not all write at one
    /// tick. A restart never reads them.
    #[arg(long, default_value_t = 0, requires = "checkpoint_dir", hide = true)]
    pub checkpoint_phase: u64,
    /// Start from the checkpoint in --checkpoint-dir (a restart after a fault).
    #[arg(long, requires = "checkpoint_dir")]
    pub resume: bool,
    /// Join over this Unix domain socket instead of iceoryx2 (the socket peer of `cogswarm
    /// bench`; the run id still tags the messages).
    #[arg(long, value_name = "PATH")]
    pub socket: Option<PathBuf>,
}

/// What an agent's link gave for the next tick, the brain stepped on it.
pub enum Stepped {
    /// The brain stepped on tick `0`: send its output.
    Tick(u64, StepOutput),
    /// Nothing to do this time.
    Skip,
    /// The run is over, or this robot's body died.
    End,
}

/// The link an agent's loop runs over: iceoryx2 ([`AgentLink`]) or a Unix socket
/// ([`SocketAgent`]). One loop ([`drive`]) steps the brain over either.
pub trait TickLink {
    /// Waits for the next tick and steps `brain` on its perception and the peers' poses.
    fn step_next(&mut self, brain: &mut Brain) -> Result<Stepped, TransportError>;
    /// Sends the command and published pose of `tick`.
    fn send(&mut self, tick: u64, command: Command, pose: PeerPose) -> Result<(), TransportError>;
}

impl TickLink for AgentLink {
    fn step_next(&mut self, brain: &mut Brain) -> Result<Stepped, TransportError> {
        Ok(match self.next_tick()? {
            Next::Tick(view) => Stepped::Tick(
                view.tick(),
                brain.step_reading(view.perception(), view.peers()),
            ),
            Next::Skip => Stepped::Skip,
            Next::End | Next::BodyDead { .. } => {
                if self.drops().total() > 0 {
                    tracing::warn!(robot = self.robot(), drops = ?self.drops(), "messages dropped");
                }
                Stepped::End
            }
        })
    }

    fn send(&mut self, tick: u64, command: Command, pose: PeerPose) -> Result<(), TransportError> {
        AgentLink::send(self, tick, command, pose)
    }
}

/// The links that hold a whole frame per tick (the socket peer's and Zenoh's): the same
/// [`TickLink`] over their `next_tick`, `perception`, `peers` and `send`.
macro_rules! frame_tick_link {
    ($link:ty) => {
        impl TickLink for $link {
            fn step_next(&mut self, brain: &mut Brain) -> Result<Stepped, TransportError> {
                Ok(match self.next_tick()? {
                    FrameNext::Tick(tick) => {
                        Stepped::Tick(tick, brain.step_reading(self.perception(), self.peers()))
                    }
                    FrameNext::End | FrameNext::BodyDead { .. } => Stepped::End,
                })
            }

            fn send(
                &mut self,
                tick: u64,
                command: Command,
                pose: PeerPose,
            ) -> Result<(), TransportError> {
                <$link>::send(self, tick, command, pose)
            }
        }
    };
}

frame_tick_link!(SocketAgent);

/// Exit code of an agent whose join was refused.
pub const EXIT_REFUSED: u8 = 2;
/// Exit code of an agent that found its world gone (the run is over or failed: restarting it
/// is of no use).
pub const EXIT_WORLD_GONE: u8 = 3;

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
            let code = match e {
                AgentError::Join(JoinError::Refused { .. }) => EXIT_REFUSED,
                AgentError::Transport(TransportError::WorldGone(_)) => EXIT_WORLD_GONE,
                _ => 1,
            };
            eprintln!("robot-agent {}: error: {e}", args.id);
            std::process::ExitCode::from(code)
        }
    }
}

/// Drives robot `args.id` of run `args.run_id` until the run ends or its body dies.
pub fn run(args: &AgentArgs) -> Result<(), AgentError> {
    let id = args.id;
    let connect_timeout = Duration::from_secs(args.connect_timeout_s);
    if let Some(path) = &args.socket {
        let secret = link::secret::secret_from_env(link::secret::SECRET_ENV)?.unwrap_or(0);
        let (link, joined) = SocketAgent::join(path, &args.run_id, id, secret, connect_timeout)?;
        return drive(link, &joined.scenario, args);
    }
    let mut options = JoinOptions::new(&args.run_id, id);
    options.connect_timeout = connect_timeout;
    options.world_timeout = Duration::from_millis(args.world_timeout_ms);
    let (link, joined) = AgentLink::join(options)?;
    drive(link, &joined.scenario, args)
}

/// The agent's loop over any link: builds (or resumes) the brain, steps it on every tick,
/// checkpoints it, sends its output, and writes its map at the end.
pub fn drive(
    mut link: impl TickLink,
    scenario: &Scenario,
    args: &AgentArgs,
) -> Result<(), AgentError> {
    let id = args.id;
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
            None => maps::brain_for_robot(scenario, id)?,
        },
        _ => maps::brain_for_robot(scenario, id)?,
    };
    let checkpoints = args
        .checkpoint_dir
        .as_ref()
        .map(|dir| (dir.clone(), scenario.faults.checkpoint_every));

    // The lockstep loop: each tick brings this robot's perception and the poses its peers
    // published for tick t-1.
    loop {
        let (tick, out) = match link.step_next(&mut brain)? {
            Stepped::Tick(tick, out) => (tick, out),
            Stepped::Skip => continue,
            Stepped::End => break,
        };
        if let Some((dir, every)) = &checkpoints {
            if proto::faults::checkpoint_after(tick + args.checkpoint_phase, *every).is_some() {
                if let Err(e) = checkpoint::write(dir, &brain, tick + 1, &key) {
                    tracing::warn!(robot = id, tick, "cannot write a checkpoint: {e}");
                }
            }
        }
        link.send(tick, out.command, out.pose)?;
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
