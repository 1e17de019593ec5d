//! A run on this host: its isolated iceoryx2 configuration (prefix and root derived from the run
//! id), node creation and liveness, the run's root and owner file, and clean-up of what a run
//! leaves in shared memory.
//!
//! A run is named by its run id. From it every process (the world, the agents, the recorder)
//! derives the same configuration: its own file prefix and root directory, so that two runs on one
//! machine never see each other's nodes or services, and the same tag carried in every message.

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use std::path::PathBuf;

/// The longest run id (it becomes part of file and service names).
pub const MAX_RUN_ID_LEN: usize = 40;

/// A transport failure, with what was being done.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("invalid run id {0:?}: use 1 to {MAX_RUN_ID_LEN} characters among a-z, 0-9 and '-'")]
    RunId(String),
    #[error("iceoryx2: {what}: {message}")]
    Iceoryx { what: String, message: String },
    #[error("{path}: {reason}")]
    RunRoot { path: String, reason: String },
    #[error("{var} is not a secret: {reason} (expected a decimal number from 1 to 2^64-1)")]
    Secret { var: &'static str, reason: String },
    #[error("{0}")]
    Protocol(String),
    #[error(transparent)]
    Doorbell(#[from] crate::doorbell::DoorbellError),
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

/// The short key of a run in file names: 48 bits of its tag in hex. iceoryx2 puts its event
/// sockets in the run's root, named prefix + a listener id of up to 39 digits, and a unix socket
/// path holds at most 107 bytes: with the run id itself in both the root and the prefix, a run id
/// longer than about 14 characters could make a listener fail to be created.
pub fn run_key(run_id: &str) -> String {
    format!("{:012x}", run_tag(run_id) >> 16)
}

/// The directory holding a run's iceoryx2 node and service files (`$TMPDIR/cogswarm-iceoryx2/
/// <run key>/`; its owner file names the run id).
pub fn run_root(run_id: &str) -> PathBuf {
    std::env::temp_dir()
        .join("cogswarm-iceoryx2")
        .join(run_key(run_id))
}

/// The prefix of a run's shared-memory files in /dev/shm (`csw<run key>_`).
pub fn shm_prefix(run_id: &str) -> String {
    format!("csw{}_", run_key(run_id))
}

/// The iceoryx2 configuration of a run: its own prefix and root, no config file looked up.
pub fn run_config(run_id: &str) -> Result<Config, TransportError> {
    check_run_id(run_id)?;
    let mut config = Config::default();
    config.global.prefix = FileName::new(shm_prefix(run_id).as_bytes())
        .map_err(|e| TransportError::iceoryx("run prefix", e))?;
    // By default every process scans all of the run's nodes (reading each node's details) when
    // it creates its node, when it drops it, and on every service it opens: O(N) each, O(N^2)
    // for a run of N agents, most of the start-up of a large swarm. The run cleans dead nodes
    // itself where it matters: the world when an agent misses a deadline or is killed
    // (`live_nodes`), cogswarm at the end and for crashed runs (`remove_run_resources`).
    config.global.node.cleanup_dead_nodes_on_creation = false;
    config.global.node.cleanup_dead_nodes_on_destruction = false;
    config.global.service.cleanup_dead_nodes_on_open = false;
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

/// The ids of the run's live nodes, after removing the stale resources of its dead ones (`None`
/// when the listing failed).
pub fn live_nodes(config: &Config) -> Option<Vec<u128>> {
    let mut alive = Vec::new();
    Node::<ipc::Service>::list(config, |state| {
        match state {
            NodeState::Alive(view) => alive.push(view.id().value()),
            NodeState::Dead(view) => {
                if let Err(e) = view.try_remove_stale_resources() {
                    tracing::debug!(?e, "cleanup of a dead node reported a failure");
                }
            }
            _ => {}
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

/// Takes write access to the run's shared-memory files away from group and others (iceoryx2
/// creates one small management file writable by all); returns how many files it changed.
pub fn restrict_shm(run_id: &str) -> usize {
    use std::os::unix::fs::PermissionsExt;
    let prefix = shm_prefix(run_id);
    let mut changed = 0;
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for entry in entries.flatten() {
            if !entry.file_name().to_string_lossy().starts_with(&prefix) {
                continue;
            }
            let Ok(meta) = entry.metadata() else { continue };
            let mode = meta.permissions().mode();
            if mode & 0o022 != 0
                && std::fs::set_permissions(
                    entry.path(),
                    std::fs::Permissions::from_mode(mode & !0o022),
                )
                .is_ok()
            {
                changed += 1;
            }
        }
    }
    changed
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

/// The file in a run's root (and the orchestrator's scratch directory) that names the process
/// owning the run: its pid and start time, so that a reused pid is not taken for the owner.
pub const OWNER_FILE: &str = "cogswarm-owner";

/// The start time of process `pid` (clock ticks since boot, field 22 of /proc/PID/stat).
pub fn process_start_time(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name may hold spaces and parentheses: count fields after the last ')'.
    let rest = stat.rsplit_once(')')?.1;
    rest.split_whitespace().nth(19)?.parse().ok()
}

/// Writes `dir/cogswarm-owner` naming this process (pid and start time) and the run.
pub fn write_owner_file(dir: &std::path::Path, run_id: &str) -> std::io::Result<()> {
    use std::os::unix::fs::OpenOptionsExt;
    let me = std::process::id();
    let start = process_start_time(me).unwrap_or(0);
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(dir.join(OWNER_FILE))?;
    std::io::Write::write_all(&mut file, format!("{me} {start} {run_id}\n").as_bytes())
}

/// What `dir/cogswarm-owner` says: whether the owning process lives, and the run id.
fn read_owner(dir: &std::path::Path) -> Option<(bool, String)> {
    let text = std::fs::read_to_string(dir.join(OWNER_FILE)).ok()?;
    let mut parts = text.split_whitespace();
    let pid: u32 = parts.next()?.parse().ok()?;
    let start: u64 = parts.next()?.parse().ok()?;
    let run_id = parts.next()?.to_string();
    let alive = process_start_time(pid).is_some_and(|s| start == 0 || s == start);
    Some((alive, run_id))
}

/// Whether the process named by `dir/cogswarm-owner` lives (`None`: no readable owner file).
pub fn owner_alive(dir: &std::path::Path) -> Option<bool> {
    read_owner(dir).map(|(alive, _)| alive)
}

/// The pid encoded in a run id made by the orchestrator (`r<pid in hex>-...`).
pub fn run_id_pid(run_id: &str) -> Option<u32> {
    let hex = run_id.strip_prefix('r')?.split('-').next()?;
    u32::from_str_radix(hex, 16).ok()
}

/// Creates the run's root directory, readable and writable by this user only (0700), with the
/// owner file in it, before any iceoryx2 resource of the run exists. The parent directory, shared
/// by every user's runs, is created sticky and world-writable like /tmp (01777) if missing.
/// Refuses a root that already exists: run ids are never reused.
pub fn claim_run_root(run_id: &str) -> Result<PathBuf, TransportError> {
    use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
    check_run_id(run_id)?;
    let root = run_root(run_id);
    let parent = root
        .parent()
        .expect("a run root has a parent")
        .to_path_buf();
    let fail = |path: &std::path::Path, reason: String| TransportError::RunRoot {
        path: path.display().to_string(),
        reason,
    };
    if !parent.exists() {
        match std::fs::DirBuilder::new().mode(0o1777).create(&parent) {
            Ok(()) => {
                // The umask may have taken bits away.
                let _ = std::fs::set_permissions(&parent, std::fs::Permissions::from_mode(0o1777));
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(fail(&parent, format!("cannot create: {e}"))),
        }
    }
    match std::fs::DirBuilder::new().mode(0o700).create(&root) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            // A process of the run may have come first (an agent or a bridge started by hand
            // creates the root when it makes its node): take the root over if it is this user's
            // directory and no live run owns it.
            use std::os::unix::fs::MetadataExt;
            let meta = std::fs::symlink_metadata(&root)
                .map_err(|e| fail(&root, format!("cannot inspect: {e}")))?;
            // SAFETY: geteuid has no preconditions.
            let me = unsafe { libc::geteuid() };
            if !meta.is_dir() || meta.uid() != me {
                return Err(fail(
                    &root,
                    "already exists and is not this user's directory: another user's run uses \
                     this run id"
                        .into(),
                ));
            }
            if owner_alive(&root) == Some(true) {
                return Err(fail(
                    &root,
                    "already exists: a live run uses this run id; choose another".into(),
                ));
            }
        }
        Err(e) => return Err(fail(&root, format!("cannot create: {e}"))),
    }
    std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o700))
        .map_err(|e| fail(&root, format!("cannot restrict to its owner: {e}")))?;
    write_owner_file(&root, run_id)
        .map_err(|e| fail(&root, format!("cannot write the owner file: {e}")))?;
    Ok(root)
}

/// Removes what earlier runs left behind when their owner is gone: their iceoryx2 root under
/// `$TMPDIR/cogswarm-iceoryx2/` and their shared memory in /dev/shm. A run is known by the owner
/// file `cogswarm` writes in its root (pid, start time, run id); a run whose owner lives, whose
/// owner is unknown (a world started by hand) or which still has a live node is left alone.
/// Returns the run ids cleaned.
pub fn clean_stale_runs() -> Vec<String> {
    let mut stale: Vec<String> = Vec::new();
    let base = std::env::temp_dir().join("cogswarm-iceoryx2");
    if let Ok(entries) = std::fs::read_dir(&base) {
        for entry in entries.flatten() {
            if let Some((false, id)) = read_owner(&entry.path()) {
                if check_run_id(&id).is_ok() && run_root(&id) == entry.path() {
                    stale.push(id);
                }
            }
        }
    }
    stale.retain(|id| {
        let live = run_config(id)
            .ok()
            .and_then(|config| live_nodes(&config))
            .is_some_and(|alive| !alive.is_empty());
        if live {
            tracing::warn!(run_id = %id, "its owner is gone but a node of it lives: left alone");
        }
        !live
    });
    for id in &stale {
        tracing::info!(run_id = %id, "removing what a crashed run left behind");
        remove_run_resources(id);
    }
    stale
}

/// Wraps an iceoryx2 error with what was being done: `.map_err(iox("open the pose service"))`.
pub fn iox<E: std::fmt::Debug>(what: &str) -> impl FnOnce(E) -> TransportError + '_ {
    move |e| TransportError::iceoryx(what, e)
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

    #[test]
    fn event_socket_paths_fit_whatever_the_run_id() {
        // Root + prefix + the longest listener id (39 digits) + ".event", within 107 bytes.
        let id = "x".repeat(MAX_RUN_ID_LEN);
        let path = format!(
            "{}/{}{}.event",
            run_root(&id).display(),
            shm_prefix(&id),
            u128::MAX
        );
        assert!(path.len() <= 107, "{} bytes: {path}", path.len());
        assert_ne!(run_key("run-a"), run_key("run-b"));
    }

    #[test]
    fn owner_files_name_the_process_and_the_run() {
        let dir = std::env::temp_dir().join(format!("cogswarm-owner-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(owner_alive(&dir), None);
        write_owner_file(&dir, "r1-x").unwrap();
        assert_eq!(read_owner(&dir), Some((true, "r1-x".to_string())));
        std::fs::write(dir.join(OWNER_FILE), "999999999 5 r1-x\n").unwrap();
        assert_eq!(owner_alive(&dir), Some(false));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
