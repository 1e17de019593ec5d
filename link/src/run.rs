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
    /// The world is gone (a remote agent saw its liveliness withdrawn): the run is over.
    #[error("the world is gone: {0}")]
    WorldGone(String),
    #[error(transparent)]
    Doorbell(#[from] crate::doorbell::DoorbellError),
}

impl From<proto::frames::FrameError> for TransportError {
    fn from(e: proto::frames::FrameError) -> TransportError {
        TransportError::Protocol(e.0)
    }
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

/// Environment variable of the user's runtime directory (freedesktop): when it is set to a
/// directory of this user's that only they may enter, the runs live in `$XDG_RUNTIME_DIR/cogswarm`.
pub const RUNTIME_DIR_ENV: &str = "XDG_RUNTIME_DIR";

/// The effective uid of this process.
pub fn current_uid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// Whether `path` is a directory (not a symlink) owned by `uid` that group and others cannot
/// enter: `Err` says what is wrong with it.
fn check_private_dir(path: &std::path::Path, uid: u32) -> Result<(), String> {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let meta = std::fs::symlink_metadata(path).map_err(|e| format!("cannot inspect: {e}"))?;
    if meta.file_type().is_symlink() {
        return Err("is a symbolic link: cogswarm never follows one to its runs".into());
    }
    if !meta.is_dir() {
        return Err("is not a directory".into());
    }
    if meta.uid() != uid {
        return Err(format!(
            "belongs to uid {}, not to this user (uid {uid}): another user made it",
            meta.uid()
        ));
    }
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(format!(
            "has mode {mode:04o}: group or others may enter it (it must be 0700)"
        ));
    }
    Ok(())
}

/// Creates `path` readable and writable by its owner only (0700, with no wider window), or, when
/// it exists, checks that it is such a directory of this user's.
fn ensure_private_dir(path: &std::path::Path, uid: u32) -> Result<(), TransportError> {
    use std::os::unix::fs::DirBuilderExt;
    let fail = |reason: String| TransportError::RunRoot {
        path: path.display().to_string(),
        reason,
    };
    match std::fs::DirBuilder::new().mode(0o700).create(path) {
        Ok(()) => {
            // The umask may have taken the owner's own bits away (never added any).
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o700))
                .map_err(|e| fail(format!("cannot restrict to its owner: {e}")))?;
        }
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(fail(format!("cannot create: {e}"))),
    }
    check_private_dir(path, uid).map_err(|reason| {
        fail(format!(
            "{reason}; cogswarm keeps its runs there and refuses to use it (remove it, or set \
             TMPDIR or {RUNTIME_DIR_ENV} to a directory of your own)"
        ))
    })
}

/// The short temporary directory the runs fall back to when `TMPDIR` (and the runtime
/// directory) would make iceoryx2's socket paths too long.
pub const SHORT_TMP: &str = "/tmp";

/// The longest unix socket path that a run root in `dir` (`dir/<run key>`) asks of iceoryx2 for
/// `uid`: root, `/`, the shared-memory prefix, a listener id of up to 39 digits, `.event`.
fn socket_path_need(dir: &std::path::Path, uid: u32) -> usize {
    let key = 12;
    let prefix = format!("csw{uid}-").len() + key + 1;
    dir.as_os_str().len() + 1 + key + 1 + prefix + 39 + ".event".len()
}

/// Where this user's runs live, given the runtime directory (`$XDG_RUNTIME_DIR`), the temporary
/// directory and the uid: `<runtime dir>/cogswarm` when the runtime directory is an absolute
/// path to this user's directory that only they may enter, else `<tmp>/cogswarm-<uid>`; when
/// that is too long for iceoryx2's socket paths (a cluster job's `TMPDIR` such as
/// `/var/tmp/job.12345`), the short `/tmp/cogswarm-<uid>`, and only when even that is too long,
/// an error. The choice depends on the environment alone, so every process of a run makes it
/// alike. Created 0700 if missing, checked if present (owned by `uid`, not a symlink, no group or
/// other bits).
pub fn private_runs_dir(
    runtime_dir: Option<&std::ffi::OsStr>,
    tmp: &std::path::Path,
    uid: u32,
) -> Result<PathBuf, TransportError> {
    let runtime = runtime_dir
        .map(PathBuf::from)
        .filter(|dir| dir.is_absolute())
        .filter(|dir| {
            use std::os::unix::fs::{MetadataExt, PermissionsExt};
            std::fs::metadata(dir)
                .is_ok_and(|m| m.is_dir() && m.uid() == uid && m.permissions().mode() & 0o077 == 0)
        });
    let short = std::path::Path::new(SHORT_TMP).join(format!("cogswarm-{uid}"));
    let candidates: Vec<PathBuf> = runtime
        .map(|runtime| runtime.join("cogswarm"))
        .into_iter()
        .chain([tmp.join(format!("cogswarm-{uid}")), short])
        .collect();
    let Some(dir) = candidates
        .iter()
        .find(|dir| socket_path_need(dir, uid) <= MAX_SOCKET_PATH)
    else {
        return Err(TransportError::RunRoot {
            path: candidates[0].display().to_string(),
            reason: format!(
                "too long: iceoryx2's sockets in it would need {} bytes, a unix socket path \
                 holds {MAX_SOCKET_PATH}, and {} is too long as well",
                socket_path_need(&candidates[0], uid),
                candidates[candidates.len() - 1].display()
            ),
        });
    };
    if *dir != candidates[0] {
        tracing::debug!(
            too_long = %candidates[0].display(),
            runs = %dir.display(),
            "the temporary directory is too long for iceoryx2's sockets: the runs live in a \
             short one"
        );
    }
    ensure_private_dir(dir, uid)?;
    Ok(dir.clone())
}

/// This user's directory of runs (see [`private_runs_dir`]): every process of a run, started by
/// `cogswarm` or by hand, resolves the same one from the same environment.
pub fn user_dir() -> Result<PathBuf, TransportError> {
    private_runs_dir(
        std::env::var_os(RUNTIME_DIR_ENV).as_deref(),
        &std::env::temp_dir(),
        current_uid(),
    )
}

/// The directory holding a run's iceoryx2 node and service files (`<user dir>/<run key>/`, see
/// [`user_dir`]; its owner file names the run id).
pub fn run_root(run_id: &str) -> Result<PathBuf, TransportError> {
    Ok(user_dir()?.join(run_key(run_id)))
}

/// The directory of the orchestrators' scratch directories (`<user dir>/runs/`), private.
pub fn scratch_base() -> Result<PathBuf, TransportError> {
    let base = user_dir()?.join("runs");
    ensure_private_dir(&base, current_uid())?;
    Ok(base)
}

/// The prefix of a run's shared-memory files in /dev/shm (`csw<uid>-<run key>_`): the uid keeps
/// another user's files from ever bearing one of our names.
pub fn shm_prefix(run_id: &str) -> String {
    format!("csw{}-{}_", current_uid(), run_key(run_id))
}

/// The longest unix socket path (`sun_path` holds 108 bytes, the last a NUL).
const MAX_SOCKET_PATH: usize = 107;

/// Refuses a run root so long that iceoryx2's event sockets in it (prefix + a listener id of up
/// to 39 digits + `.event`) would not fit a unix socket path.
fn check_root_length(root: &std::path::Path, run_id: &str) -> Result<(), TransportError> {
    let longest = root.as_os_str().len() + 1 + shm_prefix(run_id).len() + 39 + ".event".len();
    if longest > MAX_SOCKET_PATH {
        return Err(TransportError::RunRoot {
            path: root.display().to_string(),
            reason: format!(
                "too long: iceoryx2's sockets in it would need {longest} bytes, a unix socket \
                 path holds {MAX_SOCKET_PATH}; set TMPDIR (or {RUNTIME_DIR_ENV}) to a shorter \
                 directory"
            ),
        });
    }
    Ok(())
}

/// The files in /dev/shm bearing the run's prefix that belong to another user, with their owner:
/// planted there, since this user's processes made every file of ours.
pub fn foreign_shm_files(run_id: &str) -> Vec<(PathBuf, u32)> {
    use std::os::unix::fs::MetadataExt;
    let prefix = shm_prefix(run_id);
    let me = current_uid();
    let Ok(entries) = std::fs::read_dir("/dev/shm") else {
        return Vec::new();
    };
    entries
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .filter_map(|e| {
            // Relative to the directory (fstatat), not following a symlink: one lookup, not a
            // walk of the whole path, for each of the run's files (about five per agent).
            let owner = e.metadata().ok()?.uid();
            (owner != me).then(|| (e.path(), owner))
        })
        .collect()
}

/// Refuses a run whose shared-memory names were taken by another user's files.
fn refuse_foreign_shm(run_id: &str) -> Result<(), TransportError> {
    match foreign_shm_files(run_id).first() {
        None => Ok(()),
        Some((path, owner)) => Err(TransportError::RunRoot {
            path: path.display().to_string(),
            reason: format!(
                "bears this run's name but belongs to uid {owner}, not to this user (uid {}): \
                 another user planted it; cogswarm never uses a file it does not own (remove it \
                 as its owner or root, or use another run id)",
                current_uid()
            ),
        }),
    }
}

/// The iceoryx2 configuration of a run: its own prefix and root, no config file looked up.
pub fn run_config(run_id: &str) -> Result<Config, TransportError> {
    check_run_id(run_id)?;
    let root = run_root(run_id)?;
    check_root_length(&root, run_id)?;
    refuse_foreign_shm(run_id)?;
    config_in(&root, &shm_prefix(run_id))
}

/// The iceoryx2 configuration of the run whose root is `root` and whose shared-memory prefix is
/// `prefix` (both derive from its key alone: a run's nodes can be listed without its run id).
pub(crate) fn config_in(root: &std::path::Path, prefix: &str) -> Result<Config, TransportError> {
    let mut config = Config::default();
    config.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|e| TransportError::iceoryx("run prefix", e))?;
    // By default every process scans all of the run's nodes (reading each node's details) when
    // it creates its node, when it drops it, and on every service it opens: O(N) each, O(N^2)
    // for a run of N agents, most of the start-up of a large swarm. The run cleans dead nodes
    // itself where it matters: the world when an agent misses a deadline or is killed
    // (`live_nodes`), cogswarm at the end and for crashed runs (`remove_run_resources`).
    config.global.node.cleanup_dead_nodes_on_creation = false;
    config.global.node.cleanup_dead_nodes_on_destruction = false;
    config.global.service.cleanup_dead_nodes_on_open = false;
    let root = format!("{}/", root.display());
    config.global.set_root_path(
        &iceoryx2::prelude::Path::new(root.as_bytes())
            .map_err(|e| TransportError::iceoryx("run root", e))?,
    );
    Ok(config)
}

/// The name of one of a run's services.
pub fn service_name(run_id: &str, service: &str) -> Result<ServiceName, TransportError> {
    ServiceName::new(&proto::names::service(run_id, service))
        .map_err(|e| TransportError::iceoryx(format!("service name {service}"), e))
}

/// Creates a node of the run, named `name`, with iceoryx2's own signal handling off (the
/// processes handle their signals themselves).
pub fn create_node(config: &Config, name: &str) -> Result<Node<ipc::Service>, TransportError> {
    let node_name =
        NodeName::new(name).map_err(|e| TransportError::iceoryx(format!("node name {name}"), e))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| TransportError::iceoryx(format!("create node {name}"), e))?;
    // The run's global management file is made open to all by whichever node creates it: close
    // it to this user at once. Only that file is looked at (its name ends in `.global_mgmt`):
    // checking every file of the run, about five per agent, made each of N agents stat O(N)
    // files as it started.
    restrict_shm_matching(
        &String::from_utf8_lossy(config.global.prefix.as_bytes()),
        |name| name.ends_with(GLOBAL_MGMT_SUFFIX),
    );
    Ok(node)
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

/// How many of the run's nodes are alive and how many dead, nothing removed (`None` when the
/// listing failed).
pub fn count_nodes(config: &Config) -> Option<(usize, usize)> {
    let (mut alive, mut dead) = (0, 0);
    Node::<ipc::Service>::list(config, |state| {
        match state {
            NodeState::Alive(_) => alive += 1,
            NodeState::Dead(_) => dead += 1,
            _ => {}
        }
        CallbackProgression::Continue
    })
    .ok()?;
    Some((alive, dead))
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
    if let Ok(root) = run_root(run_id) {
        let _ = std::fs::remove_dir_all(root);
    }
}

/// Takes every access to the run's shared-memory files away from group and others (iceoryx2
/// creates each node's management file readable and writable by all); returns how many files it
/// changed.
pub fn restrict_shm(run_id: &str) -> usize {
    restrict_shm_prefix(&shm_prefix(run_id))
}

/// How the name of iceoryx2's global management file of a run ends (`<prefix><hash>_node.
/// <version>.global_mgmt` in /dev/shm).
const GLOBAL_MGMT_SUFFIX: &str = ".global_mgmt";

/// [`restrict_shm`] for the files of `prefix`, this user's only.
fn restrict_shm_prefix(prefix: &str) -> usize {
    restrict_shm_matching(prefix, |_| true)
}

/// [`restrict_shm_prefix`] for the files of `prefix` whose name passes `wanted` (tested before
/// anything else is done with the file).
fn restrict_shm_matching(prefix: &str, wanted: impl Fn(&str) -> bool) -> usize {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let me = current_uid();
    let mut changed = 0;
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for entry in entries.flatten() {
            let name = entry.file_name();
            let name = name.to_string_lossy();
            if !name.starts_with(prefix) || !wanted(&name) {
                continue;
            }
            let Ok(meta) = entry.metadata() else {
                continue;
            };
            let mode = meta.permissions().mode();
            if meta.is_file()
                && meta.uid() == me
                && mode & 0o077 != 0
                && std::fs::set_permissions(
                    entry.path(),
                    std::fs::Permissions::from_mode(mode & !0o077),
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
    if let Ok(root) = run_root(run_id) {
        if root.exists() {
            out.push(root);
        }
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

/// This process's CPU time so far, every thread of it (`getrusage(RUSAGE_SELF)`).
pub fn process_cpu() -> proto::wire::WorldCpu {
    // SAFETY: getrusage only writes the struct it is given.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: a valid pointer to a rusage struct; RUSAGE_SELF cannot fail.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) };
    let seconds = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    proto::wire::WorldCpu {
        user_seconds: seconds(usage.ru_utime),
        system_seconds: seconds(usage.ru_stime),
    }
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
pub(crate) fn read_owner(dir: &std::path::Path) -> Option<(bool, String)> {
    let text = std::fs::read_to_string(dir.join(OWNER_FILE)).ok()?;
    let mut parts = text.split_whitespace();
    let pid: u32 = parts.next()?.parse().ok()?;
    let start: u64 = parts.next()?.parse().ok()?;
    let run_id = parts.next()?.to_string();
    let alive =
        process_start_time(pid).is_some_and(|s| start == 0 || s == start) && !process_exited(pid);
    Some((alive, run_id))
}

/// Whether process `pid` has exited but is not yet reaped by its parent (a zombie): it holds
/// nothing of a run any more.
fn process_exited(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|stat| {
            let state = stat.rsplit_once(')')?.1.split_whitespace().next()?;
            Some(matches!(state, "Z" | "X"))
        })
        .unwrap_or(false)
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

/// Creates the run's root directory in this user's private directory ([`user_dir`]), readable
/// and writable by this user only (0700), with the owner file in it, before any iceoryx2 resource
/// of the run exists. Refuses a root that a live run owns (run ids are never reused), a root too
/// long for iceoryx2's sockets, and shared memory of the run's name that another user planted.
pub fn claim_run_root(run_id: &str) -> Result<PathBuf, TransportError> {
    use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
    check_run_id(run_id)?;
    let root = run_root(run_id)?;
    check_root_length(&root, run_id)?;
    refuse_foreign_shm(run_id)?;
    let fail = |path: &std::path::Path, reason: String| TransportError::RunRoot {
        path: path.display().to_string(),
        reason,
    };
    match std::fs::DirBuilder::new().mode(0o700).create(&root) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            // A process of the run may have come first (an agent or a bridge started by hand
            // creates the root when it makes its node): take the root over if it is this user's
            // directory and no live run owns it.
            // (Its mode is iceoryx2's: restricted below; the user's directory above is private.)
            let meta = std::fs::symlink_metadata(&root)
                .map_err(|e| fail(&root, format!("cannot inspect: {e}")))?;
            if meta.file_type().is_symlink() || !meta.is_dir() {
                return Err(fail(&root, "already exists and is not a directory".into()));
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
/// this user's directory ([`user_dir`]) and their shared memory in /dev/shm. A run is known by the owner
/// file `cogswarm` writes in its root (pid, start time, run id); a run whose owner lives, whose
/// owner is unknown (a world started by hand) or which still has a live node is left alone.
/// Returns the run ids cleaned.
pub fn clean_stale_runs() -> Vec<String> {
    let mut stale: Vec<String> = Vec::new();
    let Ok(base) = user_dir() else {
        return stale;
    };
    if let Ok(entries) = std::fs::read_dir(&base) {
        for entry in entries.flatten() {
            if let Some((false, id)) = read_owner(&entry.path()) {
                if check_run_id(&id).is_ok() && base.join(run_key(&id)) == entry.path() {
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
    use std::path::Path;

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
        let root = run_root(&id).unwrap();
        let path = format!("{}/{}{}.event", root.display(), shm_prefix(&id), u128::MAX);
        assert!(
            path.len() <= MAX_SOCKET_PATH,
            "{} bytes: {path}",
            path.len()
        );
        assert!(check_root_length(&root, &id).is_ok());
        let deep = Path::new("/tmp").join("d".repeat(60)).join(run_key(&id));
        let e = check_root_length(&deep, &id).unwrap_err().to_string();
        assert!(e.contains("too long") && e.contains("TMPDIR"), "{e}");
        assert_ne!(run_key("run-a"), run_key("run-b"));
    }

    /// A scratch directory of this test, removed when dropped: short, so that the runs'
    /// directory in it is not too long for iceoryx2's sockets (it would fall back to /tmp).
    struct Scratch(PathBuf);
    impl Scratch {
        fn new(name: &str) -> Scratch {
            let dir = Path::new(SHORT_TMP).join(format!("c{name}{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).unwrap();
            Scratch(dir)
        }
    }
    impl Drop for Scratch {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn mode_of(path: &Path) -> u32 {
        use std::os::unix::fs::PermissionsExt;
        std::fs::symlink_metadata(path)
            .unwrap()
            .permissions()
            .mode()
            & 0o777
    }

    /// The per-user directory is made 0700, re-used when it is ours, and refused (never followed)
    /// when it is a symlink, another user's or open to group or others.
    #[test]
    fn the_users_directory_of_runs_is_private_and_a_planted_one_is_refused() {
        use std::os::unix::fs::PermissionsExt;
        let tmp = Scratch::new("u");
        let me = current_uid();
        let dir = private_runs_dir(None, &tmp.0, me).unwrap();
        assert_eq!(dir, tmp.0.join(format!("cogswarm-{me}")));
        assert_eq!(mode_of(&dir), 0o700);
        assert_eq!(private_runs_dir(None, &tmp.0, me).unwrap(), dir);

        // A runtime directory of ours, 0700: the runs go there; one open to others is passed over.
        let runtime = tmp.0.join("runtime");
        std::fs::create_dir(&runtime).unwrap();
        std::fs::set_permissions(&runtime, std::fs::Permissions::from_mode(0o700)).unwrap();
        let got = private_runs_dir(Some(runtime.as_os_str()), &tmp.0, me).unwrap();
        assert_eq!(got, runtime.join("cogswarm"));
        assert_eq!(mode_of(&got), 0o700);
        std::fs::set_permissions(&runtime, std::fs::Permissions::from_mode(0o755)).unwrap();
        assert_eq!(
            private_runs_dir(Some(runtime.as_os_str()), &tmp.0, me).unwrap(),
            dir
        );
        assert_eq!(
            private_runs_dir(Some(std::ffi::OsStr::new("relative")), &tmp.0, me).unwrap(),
            dir
        );

        // Open to others: refused, naming the mode, not loosened or used.
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755)).unwrap();
        let e = private_runs_dir(None, &tmp.0, me).unwrap_err().to_string();
        assert!(
            e.contains("0755") && e.contains(&dir.display().to_string()),
            "{e}"
        );
        assert_eq!(mode_of(&dir), 0o755);
        std::fs::remove_dir(&dir).unwrap();

        // A symlink to a directory of ours, 0700: refused, not followed.
        let target = tmp.0.join("elsewhere");
        std::fs::create_dir(&target).unwrap();
        std::fs::set_permissions(&target, std::fs::Permissions::from_mode(0o700)).unwrap();
        std::os::unix::fs::symlink(&target, &dir).unwrap();
        let e = private_runs_dir(None, &tmp.0, me).unwrap_err().to_string();
        assert!(e.contains("symbolic link"), "{e}");
        std::fs::remove_file(&dir).unwrap();

        // Another user's (we stand for another uid by asking for a uid we are not).
        std::fs::create_dir(&dir).unwrap();
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).unwrap();
        let e = private_runs_dir(None, &tmp.0, me + 1)
            .unwrap_err()
            .to_string();
        assert!(e.contains(&format!("belongs to uid {me}")), "{e}");

        // A plain file in its place.
        std::fs::remove_dir(&dir).unwrap();
        std::fs::write(&dir, "x").unwrap();
        let e = private_runs_dir(None, &tmp.0, me).unwrap_err().to_string();
        assert!(e.contains("not a directory"), "{e}");
    }

    /// A cluster job's TMPDIR (18 characters and more) is too long for iceoryx2's sockets: the
    /// runs go to the short /tmp/cogswarm-<uid> instead, and a root there fits any run id.
    #[test]
    fn a_long_tmpdir_falls_back_to_a_short_private_directory() {
        let me = current_uid();
        let short = Path::new(SHORT_TMP).join(format!("cogswarm-{me}"));
        // The TMPDIRs of 18 characters are too long for uid 1000 (112 bytes).
        for long in ["/tmp/slurm-1234567", "/var/tmp/job.12345"] {
            let need = socket_path_need(&Path::new(long).join("cogswarm-1000"), 1000);
            assert_eq!(need, 112, "{long}");
        }
        // Too long for any uid (this test may run as root, whose uid is short).
        for long in [
            "/var/tmp/slurm-job-12345678".to_owned(),
            format!("/scratch/{}", "d".repeat(80)),
        ] {
            assert!(socket_path_need(&Path::new(&long).join(format!("cogswarm-{me}")), me) > 107);
            let got = private_runs_dir(None, Path::new(&long), me).unwrap();
            assert_eq!(got, short, "{long}");
            let runtime = Path::new(&long).join("runtime");
            let got = private_runs_dir(Some(runtime.as_os_str()), Path::new(&long), me).unwrap();
            assert_eq!(got, short, "{long}");
        }
        let id = "x".repeat(MAX_RUN_ID_LEN);
        assert!(check_root_length(&short.join(run_key(&id)), &id).is_ok());
        // uid 1000 in /tmp: the ordinary case fits as it did.
        assert!(socket_path_need(Path::new("/tmp/cogswarm-1000"), 1000) <= MAX_SOCKET_PATH);
    }

    /// Shared memory of the run's name that another user made is refused by every process of
    /// the run (its configuration) and by `cogswarm` claiming the root, naming file and owner.
    #[test]
    fn shared_memory_planted_by_another_user_is_refused_naming_it() {
        if current_uid() != 0 {
            eprintln!("skipped: only root can give a file to another uid");
            return;
        }
        let id = format!("t-planted-{}", std::process::id());
        let planted = Path::new("/dev/shm").join(format!("{}management", shm_prefix(&id)));
        std::fs::write(&planted, "x").unwrap();
        std::os::unix::fs::chown(&planted, Some(65534), Some(65534)).unwrap();
        let errors = [
            run_config(&id).map(|_| ()).unwrap_err(),
            claim_run_root(&id).map(|_| ()).unwrap_err(),
        ];
        for e in errors {
            let text = e.to_string();
            assert!(
                text.contains(&planted.display().to_string())
                    && text.contains("belongs to uid 65534"),
                "{text}"
            );
        }
        assert_eq!(foreign_shm_files(&id), vec![(planted.clone(), 65534)]);
        std::fs::remove_file(&planted).unwrap();
        assert!(run_root(&id).is_ok_and(|root| !root.exists()));
    }

    #[test]
    fn the_shared_memory_names_carry_the_uid() {
        let prefix = shm_prefix("r-1");
        assert!(
            prefix.starts_with(&format!("csw{}-", current_uid())),
            "{prefix}"
        );
        assert!(FileName::new(prefix.as_bytes()).is_ok());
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
        // An owner that exited but is not reaped yet (a killed relay whose parent has not
        // waited for it) is dead too.
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let start = std::time::Instant::now();
        while !process_exited(child.id()) {
            assert!(start.elapsed().as_secs() < 10, "`true` did not exit");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        let child_start = process_start_time(child.id()).unwrap();
        std::fs::write(
            dir.join(OWNER_FILE),
            format!("{} {child_start} r1-x\n", child.id()),
        )
        .unwrap();
        assert_eq!(owner_alive(&dir), Some(false));
        child.wait().unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
