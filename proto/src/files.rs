//! Files written whole or not at all: the one atomic write every crate uses for its outputs
//! (run and sweep directories, reports, figures, cognitive maps, checkpoints).

use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Tells apart the temporary files of one process (threads may write beside each other).
static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// How [`write_atomic_with`] writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WriteOptions {
    /// Permission bits of the new file, before the umask (e.g. 0o600 for a file only its owner
    /// may read; ignored off Unix).
    pub mode: u32,
    /// fsync the file before the rename and the directory after it, so that the new file
    /// survives a crash of the machine. Without it the write is still atomic for every reader
    /// and survives the writer's death (a kill), not a power cut.
    pub durable: bool,
}

impl Default for WriteOptions {
    /// The permissions of [`File::create`] (0o666 before the umask), durable.
    fn default() -> Self {
        WriteOptions {
            mode: 0o666,
            durable: true,
        }
    }
}

/// Writes `bytes` to `path` atomically and durably, with the permissions of [`File::create`]:
/// [`write_atomic_with`] and the default [`WriteOptions`].
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_atomic_with(path, bytes, WriteOptions::default())
}

/// Writes `bytes` to `path` atomically:
///
/// 1. creates `path`'s parent directory if it is missing;
/// 2. writes a temporary file in that directory, `.<name>.tmp-<pid>-<n>` (a name no other
///    process or thread uses), and (durable) fsyncs it;
/// 3. renames it onto `path` (a reader sees the old file or the new one, never a part);
/// 4. (durable) fsyncs the directory, so that the rename survives a crash of the machine.
///
/// On an error the temporary file is removed, and the error (of the failing step's kind) says
/// which step failed on which path.
pub fn write_atomic_with(path: &Path, bytes: &[u8], options: WriteOptions) -> io::Result<()> {
    let name = path.file_name().ok_or_else(|| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("{}: not a file name", path.display()),
        )
    })?;
    let dir = match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => dir,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(dir).map_err(context("cannot create the directory", dir))?;
    let tmp = dir.join(format!(
        ".{}.tmp-{}-{}",
        name.to_string_lossy(),
        std::process::id(),
        TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    if let Err(e) = write_new(&tmp, bytes, options) {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    if let Err(e) = std::fs::rename(&tmp, path) {
        let _ = std::fs::remove_file(&tmp);
        return Err(io::Error::new(
            e.kind(),
            format!("cannot rename {} to {}: {e}", tmp.display(), path.display()),
        ));
    }
    if !options.durable {
        return Ok(());
    }
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(context("cannot sync the directory", dir))
}

/// Creates `tmp` (it must not exist), writes `bytes` and, durable, fsyncs it.
fn write_new(tmp: &Path, bytes: &[u8], options: WriteOptions) -> io::Result<()> {
    let mut open = OpenOptions::new();
    open.write(true).create_new(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut open, options.mode);
    let mut file = open.open(tmp).map_err(context("cannot create", tmp))?;
    file.write_all(bytes)
        .map_err(context("cannot write", tmp))?;
    if options.durable {
        file.sync_all().map_err(context("cannot sync", tmp))?;
    }
    Ok(())
}

/// Wraps an I/O error with what was being done to which path, keeping its kind.
fn context(what: &'static str, path: &Path) -> impl FnOnce(io::Error) -> io::Error {
    let path: PathBuf = path.to_path_buf();
    move |e| io::Error::new(e.kind(), format!("{what} {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fresh empty directory for one test.
    fn scratch(test: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "cogswarm-files-{test}-{}-{}",
            std::process::id(),
            TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn names(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn replaces_the_content_and_leaves_no_temporary_file() {
        let dir = scratch("replace");
        let path = dir.join("a.json");
        write_atomic(&path, b"one").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"one");
        write_atomic(&path, b"two, longer than one").unwrap();
        write_atomic(&path, b"3").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"3");
        assert_eq!(names(&dir), vec!["a.json"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn creates_missing_parent_directories() {
        let dir = scratch("parents");
        let path = dir.join("x").join("y").join("z.txt");
        write_atomic(&path, b"deep").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"deep");
        assert_eq!(names(&dir.join("x").join("y")), vec!["z.txt"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[cfg(unix)]
    #[test]
    fn the_mode_is_the_files() {
        use std::os::unix::fs::PermissionsExt;
        let dir = scratch("mode");
        let path = dir.join("secret");
        let private = WriteOptions {
            mode: 0o600,
            durable: false,
        };
        write_atomic_with(&path, b"s", private).unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
        write_atomic_with(&path, b"t", WriteOptions::default()).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"t");
        assert_eq!(names(&dir), vec!["secret"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_failed_write_leaves_no_temporary_file_and_the_old_content() {
        let dir = scratch("fail");
        // The target is a non-empty directory: the rename fails after the temporary file is
        // written.
        let path = dir.join("taken");
        std::fs::create_dir_all(path.join("inside")).unwrap();
        let e = write_atomic(&path, b"new").unwrap_err();
        assert!(e.to_string().contains("cannot rename"), "{e}");
        assert!(e.to_string().contains("taken"), "{e}");
        assert_eq!(names(&dir), vec!["taken"]);
        assert!(path.join("inside").is_dir());
        // A parent that is a file: the directory cannot be created; nothing is left.
        let file = dir.join("plain");
        write_atomic(&file, b"old").unwrap();
        let e = write_atomic(&file.join("child"), b"x").unwrap_err();
        assert!(e.to_string().contains("cannot create the directory"), "{e}");
        assert_eq!(std::fs::read(&file).unwrap(), b"old");
        assert_eq!(names(&dir), vec!["plain", "taken"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_path_without_a_file_name_is_refused() {
        let e = write_atomic(Path::new("/"), b"x").unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput);
    }

    #[test]
    fn threads_writing_beside_each_other_do_not_collide() {
        let dir = scratch("threads");
        std::thread::scope(|s| {
            for t in 0..8 {
                let dir = &dir;
                s.spawn(move || {
                    for i in 0..20 {
                        write_atomic(&dir.join("shared"), format!("{t}-{i}").as_bytes()).unwrap();
                    }
                });
            }
        });
        assert_eq!(names(&dir), vec!["shared"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
