//! `cogswarm clean`: finds what dead runs of this user left behind and removes it, never a live
//! run's files. It owns the verdict on each leftover: a run root (`<user dir>/<key>/`, with or
//! without an owner file, so also the roots of a world or an agent started by hand), the
//! orchestrators' scratch directories (`<user dir>/runs/<run id>/`), and shared-memory files and
//! doorbells (`/dev/shm/csw<uid>-<key>_*`) whose root is gone.
//!
//! A run is live while its owner (the `cogswarm` named by its owner file) lives or any of its
//! iceoryx2 nodes is alive; a root with neither that is younger than the age bound is kept too
//! (a process of the run may be creating its node right now).

use crate::run::{
    config_in, count_nodes, current_uid, read_owner, reap_dead_nodes, run_id_pid, user_dir,
    TransportError,
};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// What `clean` decided about one leftover.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Verdict {
    pub path: PathBuf,
    /// Removed (or, in a dry run, to be removed).
    pub removed: bool,
    /// Why it was removed or kept.
    pub why: String,
}

/// How to clean.
#[derive(Clone, Copy, Debug)]
pub struct CleanOptions {
    /// A root or file with no owner and no live node is kept while younger than this.
    pub min_age: Duration,
    /// Only decide; remove nothing.
    pub dry_run: bool,
}

impl Default for CleanOptions {
    fn default() -> CleanOptions {
        CleanOptions {
            min_age: Duration::from_secs(60),
            dry_run: false,
        }
    }
}

/// Whether `name` is a run key (12 lower-case hex digits, [`crate::run::run_key`]).
fn is_run_key(name: &str) -> bool {
    name.len() == 12 && name.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f'))
}

fn age(path: &Path) -> Duration {
    std::fs::symlink_metadata(path)
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| t.elapsed().ok())
        .unwrap_or(Duration::ZERO)
}

/// The shared-memory files of the run of `key` (this user's: the prefix holds the uid).
fn shm_files(prefix: &str) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir("/dev/shm")
        .map(|entries| {
            entries
                .flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
                .map(|e| e.path())
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    files
}

/// Decides on (and, unless a dry run, removes) every leftover of this user's dead runs; the
/// verdicts in the order met: run roots, scratch directories, orphaned shared memory.
pub fn clean_dead_runs(options: CleanOptions) -> Result<Vec<Verdict>, TransportError> {
    let base = user_dir()?;
    let uid = current_uid();
    let mut verdicts = Vec::new();
    let mut roots: Vec<PathBuf> = std::fs::read_dir(&base)
        .map(|entries| entries.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    roots.sort();
    let mut keys_with_root = Vec::new();
    for root in roots {
        let Some(key) = root.file_name().map(|n| n.to_string_lossy().into_owned()) else {
            continue;
        };
        if !is_run_key(&key) || !root.is_dir() {
            continue;
        }
        keys_with_root.push(key.clone());
        let prefix = format!("csw{uid}-{key}_");
        let owner = read_owner(&root);
        let keep = |why: String| Verdict {
            path: root.clone(),
            removed: false,
            why,
        };
        if let Some((true, id)) = &owner {
            verdicts.push(keep(format!("run {id}: its owner (cogswarm) is alive")));
            continue;
        }
        let config = config_in(&root, &prefix)?;
        let (alive, dead) = match count_nodes(&config) {
            Some(counts) => counts,
            None => {
                verdicts.push(keep("its nodes could not be listed".into()));
                continue;
            }
        };
        if alive > 0 {
            verdicts.push(keep(format!("{alive} of its iceoryx2 nodes are alive")));
            continue;
        }
        if owner.is_none() && dead == 0 && age(&root) < options.min_age {
            verdicts.push(keep(format!(
                "no owner file and no node yet, and younger than {} s: a run may be starting",
                options.min_age.as_secs()
            )));
            continue;
        }
        if !options.dry_run {
            reap_dead_nodes(&config);
        }
        let why = match &owner {
            Some((_, id)) => format!("run {id}: its owner is gone and none of its nodes is alive"),
            None => "no owner file (a world or an agent started by hand) and none of its nodes \
                     is alive"
                .to_string(),
        };
        for file in shm_files(&prefix) {
            if !options.dry_run {
                let _ = std::fs::remove_file(&file);
            }
            verdicts.push(Verdict {
                path: file,
                removed: true,
                why: format!("shared memory of the dead run {key}"),
            });
        }
        if !options.dry_run {
            let _ = std::fs::remove_dir_all(&root);
        }
        verdicts.push(Verdict {
            path: root,
            removed: true,
            why,
        });
    }
    // The orchestrators' scratch directories: checkpoints, the scenario, logs.
    let mut scratch: Vec<PathBuf> = std::fs::read_dir(base.join("runs"))
        .map(|entries| entries.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    scratch.sort();
    for dir in scratch {
        let id = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let (dead, why) = match read_owner(&dir) {
            Some((true, _)) => (false, "its owner (cogswarm) is alive".to_string()),
            Some((false, _)) => (true, "its owner is gone".to_string()),
            None => match run_id_pid(&id) {
                Some(pid) if !Path::new(&format!("/proc/{pid}")).exists() => (
                    true,
                    format!("no owner file; process {pid} of its run id is gone"),
                ),
                _ if age(&dir) >= options.min_age => (
                    true,
                    format!("no owner file, older than {} s", options.min_age.as_secs()),
                ),
                _ => (
                    false,
                    "no owner file yet: a run may be starting".to_string(),
                ),
            },
        };
        if dead && !options.dry_run {
            let _ = std::fs::remove_dir_all(&dir);
        }
        verdicts.push(Verdict {
            path: dir,
            removed: dead,
            why: format!("scratch directory of run {id}: {why}"),
        });
    }
    // Shared memory of this user's runs whose root is gone: nothing can use it any more.
    let mine = format!("csw{uid}-");
    let mut orphans: Vec<PathBuf> = std::fs::read_dir("/dev/shm")
        .map(|entries| {
            entries
                .flatten()
                .filter(|e| {
                    let name = e.file_name().to_string_lossy().into_owned();
                    name.strip_prefix(&mine)
                        .and_then(|rest| rest.split_once('_'))
                        .is_some_and(|(key, _)| {
                            is_run_key(key) && !keys_with_root.iter().any(|k| k == key)
                        })
                })
                .map(|e| e.path())
                .collect()
        })
        .unwrap_or_default();
    orphans.sort();
    for file in orphans {
        let old = age(&file) >= options.min_age;
        if old && !options.dry_run {
            let _ = std::fs::remove_file(&file);
        }
        verdicts.push(Verdict {
            why: if old {
                "shared memory of a run whose root is gone".into()
            } else {
                format!(
                    "shared memory of a run whose root is gone, but younger than {} s: a run \
                     may be starting",
                    options.min_age.as_secs()
                )
            },
            path: file,
            removed: old,
        });
    }
    Ok(verdicts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_keys_are_twelve_hex_digits() {
        assert!(is_run_key(&crate::run::run_key("demo")));
        for other in ["runs", "0123456789ab0", "0123456789aB", ""] {
            assert!(!is_run_key(other), "{other}");
        }
    }
}
