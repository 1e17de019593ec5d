//! `tests` owns the end-to-end tests of cogswarm (in `tests/tests/`): they start the real
//! `cogswarm` binary on real scenario files and read the run directories it writes. This library
//! only finds the binaries and runs them.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output};
use std::time::{Duration, Instant};

/// The directory of the workspace's built binaries (the profile the tests were built with).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("the test binary knows its path");
    // target/<profile>/deps/<test binary>
    exe.parent()
        .and_then(Path::parent)
        .expect("test binaries live in target/<profile>/deps")
        .to_path_buf()
}

/// The path of a workspace binary, checked to exist.
pub fn binary(name: &str) -> PathBuf {
    let path = bin_dir().join(name);
    assert!(
        path.exists(),
        "{} is not built: run the tests with `cargo test --workspace --release`, which builds it",
        path.display()
    );
    path
}

/// Runs `cogswarm` with `args` and returns what it did.
pub fn cogswarm(args: &[&str]) -> Output {
    Command::new(binary("cogswarm"))
        .args(args)
        .env("COGSWARM_LOG", "warn")
        .output()
        .expect("cogswarm starts")
}

/// A fresh temporary directory, removed when dropped.
pub fn temp_dir() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("cogswarm-test-")
        .tempdir()
        .expect("a temporary directory")
}

/// Reads and parses a JSON file.
pub fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: cannot read: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: not JSON: {e}", path.display()))
}

/// The fault records of a run directory (`faults.json`), without their wall-clock part: what
/// must be equal between engines.
pub fn fault_records(dir: &Path) -> Vec<serde_json::Value> {
    let mut records = read_json(&dir.join("faults.json"))["faults"]
        .as_array()
        .expect("a list of faults")
        .clone();
    for r in &mut records {
        if let Some(r) = r.as_object_mut() {
            r.remove("wall");
        }
    }
    records
}

/// A summary with its wall-clock `timing` and `engine` removed: what must be equal between runs.
pub fn comparable(mut summary: serde_json::Value) -> serde_json::Value {
    if let Some(map) = summary.as_object_mut() {
        map.remove("timing");
        map.remove("engine");
    }
    summary
}

/// The pids of live processes whose environment names `parent` as their orchestrator
/// (`COGSWARM_PARENT_PID`), with their command names.
pub fn children_of_orchestrator(parent: u32) -> Vec<(u32, String)> {
    let needle = format!("COGSWARM_PARENT_PID={parent}");
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return out;
    };
    for entry in entries.flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(environ) = std::fs::read(entry.path().join("environ")) else {
            continue;
        };
        let state = std::fs::read_to_string(entry.path().join("stat")).unwrap_or_default();
        // A zombie is not running: it only waits to be reaped.
        let zombie = state
            .rsplit(')')
            .next()
            .is_some_and(|rest| rest.trim_start().starts_with('Z'));
        if !zombie
            && environ
                .split(|&b| b == 0)
                .any(|var| var == needle.as_bytes())
        {
            let comm = std::fs::read_to_string(entry.path().join("comm")).unwrap_or_default();
            out.push((pid, comm.trim().to_string()));
        }
    }
    out
}

/// Polls `check` every 20 ms until it holds or `timeout` passes; returns whether it held.
pub fn eventually(timeout: std::time::Duration, mut check: impl FnMut() -> bool) -> bool {
    let until = std::time::Instant::now() + timeout;
    loop {
        if check() {
            return true;
        }
        if std::time::Instant::now() > until {
            return false;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// `cogswarm run --quiet --out OUT EXTRA...`, ready to spawn, stderr piped.
pub fn cogswarm_run(out: &Path, extra: &[&str]) -> Command {
    let mut command = Command::new(binary("cogswarm"));
    command
        .args(["run", "--quiet", "--out"])
        .arg(out)
        .args(extra)
        .env("COGSWARM_LOG", "warn")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped());
    command
}

/// Runs `cogswarm run` to success and returns its summary.json.
pub fn run_ok(out: &Path, extra: &[&str]) -> serde_json::Value {
    let output = cogswarm_run(out, extra).output().expect("cogswarm starts");
    assert!(
        output.status.success(),
        "cogswarm run {extra:?} failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    read_json(&out.join("summary.json"))
}

/// Every temporary file of an atomic write (`.<name>.tmp-*`) under `dir`, at any depth.
pub fn temporary_files(dir: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(dir) = todo.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            if entry.file_name().to_string_lossy().contains(".tmp-") {
                found.push(path.clone());
            }
            if entry.file_type().is_ok_and(|t| t.is_dir()) {
                todo.push(path);
            }
        }
    }
    found
}

/// Whether the process `pid` was started with `--id ROBOT` (the agent of that robot).
pub fn runs_with_id(pid: u32, robot: u32) -> bool {
    let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
    let args: Vec<&[u8]> = cmdline.split(|&b| b == 0).collect();
    args.windows(2)
        .any(|w| w[0] == b"--id" && w[1] == robot.to_string().as_bytes())
}

/// A child process killed and reaped on drop.
pub struct Reaped(pub Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Waits for `child` to exit; panics after `within`.
pub fn wait_exit(child: &mut Child, within: Duration) -> std::process::ExitStatus {
    let until = Instant::now() + within;
    loop {
        if let Some(status) = child.try_wait().expect("wait") {
            return status;
        }
        assert!(Instant::now() < until, "did not end within {within:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}
