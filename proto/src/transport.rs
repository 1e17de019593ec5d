//! The iceoryx2 side of the contract: the run's isolated iceoryx2 configuration, the service names
//! under the run's prefix, node creation, and clean-up of what a run leaves in shared memory.
//!
//! A run is named by its run id. From it every process (the world, the agents, the recorder)
//! derives the same configuration: its own file prefix and root directory, so that two runs on one
//! machine never see each other's nodes or services, and the same tag carried in every message.

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use std::path::PathBuf;

/// The longest run id (it becomes part of file and service names).
pub const MAX_RUN_ID_LEN: usize = 40;

/// Environment variable that hands the run's secret to the processes the orchestrator starts.
pub const SECRET_ENV: &str = "COGSWARM_RUN_SECRET";

/// A transport failure, with what was being done.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("invalid run id {0:?}: use 1 to {MAX_RUN_ID_LEN} characters among a-z, 0-9 and '-'")]
    RunId(String),
    #[error("iceoryx2: {what}: {message}")]
    Iceoryx { what: String, message: String },
}

impl TransportError {
    /// Wraps an iceoryx2 error with what was being done.
    pub fn iceoryx(what: impl Into<String>, error: impl std::fmt::Debug) -> TransportError {
        TransportError::Iceoryx {
            what: what.into(),
            message: format!("{error:?}"),
        }
    }
}

/// Checks a run id.
pub fn check_run_id(run_id: &str) -> Result<(), TransportError> {
    let ok = !run_id.is_empty()
        && run_id.len() <= MAX_RUN_ID_LEN
        && run_id
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-');
    if ok {
        Ok(())
    } else {
        Err(TransportError::RunId(run_id.to_string()))
    }
}

/// The tag of a run, carried in every message: a hash of the run id (FNV-1a).
pub fn run_tag(run_id: &str) -> u64 {
    run_id.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The directory holding a run's iceoryx2 node and service files.
pub fn run_root(run_id: &str) -> PathBuf {
    std::env::temp_dir().join("cogswarm-iceoryx2").join(run_id)
}

/// The prefix of a run's shared-memory files in /dev/shm.
pub fn shm_prefix(run_id: &str) -> String {
    format!("cogswarm-{run_id}_")
}

/// The iceoryx2 configuration of a run: its own prefix and root, no config file looked up.
pub fn run_config(run_id: &str) -> Result<Config, TransportError> {
    check_run_id(run_id)?;
    let mut config = Config::default();
    config.global.prefix = FileName::new(shm_prefix(run_id).as_bytes())
        .map_err(|e| TransportError::iceoryx("run prefix", e))?;
    let root = format!("{}/", run_root(run_id).display());
    config.global.set_root_path(
        &iceoryx2::prelude::Path::new(root.as_bytes())
            .map_err(|e| TransportError::iceoryx("run root", e))?,
    );
    Ok(config)
}

/// The name of one of a run's services.
pub fn service_name(run_id: &str, service: &str) -> Result<ServiceName, TransportError> {
    ServiceName::new(&format!("cogswarm/{run_id}/{service}"))
        .map_err(|e| TransportError::iceoryx(format!("service name {service}"), e))
}

/// The services of a run.
pub mod services {
    /// Perception batch of each tick (world -> agents), with its event.
    pub const PERCEPTION: &str = "perception";
    /// Joins and commands (agents -> world), with its event.
    pub const COMMAND: &str = "command";
    /// Poses (agents -> peers).
    pub const POSE: &str = "pose";
    /// Control (world -> agents): join answers, roster.
    pub const CONTROL: &str = "control";
    /// Events (world -> recorder).
    pub const EVENTS: &str = "events";
}

/// Creates a node of the run, named `name`, with iceoryx2's own signal handling off (the
/// processes handle their signals themselves).
pub fn create_node(config: &Config, name: &str) -> Result<Node<ipc::Service>, TransportError> {
    let node_name =
        NodeName::new(name).map_err(|e| TransportError::iceoryx(format!("node name {name}"), e))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| TransportError::iceoryx(format!("create node {name}"), e))
}

/// Whether a node of the run named `name` is alive (`None` when the listing failed).
pub fn node_alive(config: &Config, name: &str) -> Option<bool> {
    let mut alive = false;
    Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Alive(view) = state {
            if view
                .details()
                .as_ref()
                .is_some_and(|d| d.name().as_str() == name)
            {
                alive = true;
            }
        }
        CallbackProgression::Continue
    })
    .ok()?;
    Some(alive)
}

/// The ids of the run's dead nodes, after removing their stale resources.
pub fn reap_dead_nodes(config: &Config) -> Vec<u128> {
    let mut dead = Vec::new();
    let _ = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view.id().value());
            if let Err(e) = view.try_remove_stale_resources() {
                tracing::debug!(?e, "cleanup of a dead node reported a failure");
            }
        }
        CallbackProgression::Continue
    });
    dead
}

/// Removes everything a run left behind: dead nodes' resources, its shared-memory files and its
/// root directory. Call it once every process of the run has exited.
pub fn remove_run_resources(run_id: &str) {
    if let Ok(config) = run_config(run_id) {
        reap_dead_nodes(&config);
    }
    let prefix = shm_prefix(run_id);
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for entry in entries.flatten() {
            if entry.file_name().to_string_lossy().starts_with(&prefix) {
                let _ = std::fs::remove_file(entry.path());
            }
        }
    }
    let _ = std::fs::remove_dir_all(run_root(run_id));
}

/// The shared-memory files and the root directory a run still holds (empty once cleaned).
pub fn run_leftovers(run_id: &str) -> Vec<PathBuf> {
    let prefix = shm_prefix(run_id);
    let mut out: Vec<PathBuf> = std::fs::read_dir("/dev/shm")
        .map(|entries| {
            entries
                .flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
                .map(|e| e.path())
                .collect()
        })
        .unwrap_or_default();
    let root = run_root(run_id);
    if root.exists() {
        out.push(root);
    }
    out
}

/// Silences iceoryx2's own logging below `level` (it logs to stderr on its own otherwise).
pub fn set_iceoryx_log_level(verbose: bool) {
    iceoryx2::prelude::set_log_level(if verbose {
        LogLevel::Info
    } else {
        LogLevel::Error
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_ids_are_checked_and_tags_differ() {
        assert!(check_run_id("r-1a2b").is_ok());
        for bad in ["", "UPPER", "a/b", "a_b", &"x".repeat(41)] {
            assert!(check_run_id(bad).is_err(), "{bad:?}");
        }
        assert_ne!(run_tag("run-a"), run_tag("run-b"));
        assert_eq!(run_tag("run-a"), run_tag("run-a"));
    }
}

/// Environment variable naming the pid of the orchestrator that started a process.
pub const PARENT_ENV: &str = "COGSWARM_PARENT_PID";

/// When started by an orchestrator (its pid in [`PARENT_ENV`]), asks the kernel to kill this
/// process when that parent dies, and exits at once if it is already gone.
pub fn exit_with_parent() {
    let Some(parent) = std::env::var(PARENT_ENV)
        .ok()
        .and_then(|v| v.parse::<i32>().ok())
    else {
        return;
    };
    // SAFETY: prctl(PR_SET_PDEATHSIG) and getppid have no memory effects.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
        if libc::getppid() != parent {
            std::process::exit(3);
        }
    }
}
