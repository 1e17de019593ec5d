//! A run is private to its user: a process of another uid (65534, through util-linux's
//! `setpriv`) plants the run's directory and shared-memory names before a run and tries to read
//! and write a running one. The run succeeds or refuses naming the planted file, and the other
//! user gets nothing. Needs root (CI runs as root); skipped with the reason otherwise.

use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::{Command, Output};
use std::time::{Duration, Instant};
use tests::{cogswarm_run, temp_dir};

const OTHER_UID: u32 = 65534;

/// Why this test cannot run here, if it cannot.
fn skip_reason() -> Option<&'static str> {
    if link::run::current_uid() != 0 {
        return Some("not root: cannot act as a second uid");
    }
    let found = Command::new("setpriv")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    (!found).then_some("setpriv (util-linux) is missing")
}

/// Runs `script` with `sh -c` as uid/gid 65534 with no supplementary groups.
fn as_other_user(script: &str) -> Output {
    Command::new("setpriv")
        .args([
            "--reuid",
            &OTHER_UID.to_string(),
            "--regid",
            &OTHER_UID.to_string(),
            "--clear-groups",
            "sh",
            "-c",
            script,
        ])
        .output()
        .expect("setpriv starts")
}

/// `cogswarm run` of 4 robots for `steps` with run id `run_id`, its temporary directory `tmp`.
fn run(tmp: &Path, out: &Path, run_id: &str, steps: &str) -> Command {
    let mut command = cogswarm_run(
        out,
        &["--robots", "4", "--steps", steps, "--run-id", run_id],
    );
    command.env("TMPDIR", tmp).env_remove("XDG_RUNTIME_DIR");
    command
}

/// A directory writable by every user (sticky, 01777), removed when dropped.
struct Shared(std::path::PathBuf);
impl Shared {
    fn new(path: &str) -> Shared {
        let _ = std::fs::remove_dir_all(path);
        std::fs::create_dir(path).unwrap();
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o1777)).unwrap();
        Shared(path.into())
    }
}
impl Drop for Shared {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn another_user_can_neither_block_nor_read_nor_steer_a_run() {
    if let Some(reason) = skip_reason() {
        eprintln!("skipped: {reason}");
        return;
    }
    let dir = temp_dir();
    // A temporary directory shared by both users, like /tmp (short: iceoryx2's socket paths
    // under it must fit 107 bytes).
    let tmp = Shared::new(&format!("/tmp/csw-o-{}", std::process::id()));
    let tmp = tmp.0.as_path();
    let ours = tmp.join("cogswarm-0");

    // 1. The other user made our directory of runs first: refused, naming it and its owner.
    let planted = as_other_user(&format!("mkdir -m 700 {}", ours.display()));
    assert!(planted.status.success(), "{planted:?}");
    let run_id = format!("t-other-a-{}", std::process::id());
    let output = run(tmp, &dir.path().join("a"), &run_id, "50")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(
        stderr.contains(&ours.display().to_string())
            && stderr.contains(&format!("belongs to uid {OTHER_UID}")),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    std::fs::remove_dir(&ours).unwrap();

    // 2. It plants the doorbell under the names a run had before the uid was in them, and under
    // its own uid's: no collision, the run succeeds.
    let run_id = format!("t-other-b-{}", std::process::id());
    let key = link::run::run_key(&run_id);
    let decoys = [
        format!("/dev/shm/csw{key}_doorbell"),
        format!("/dev/shm/csw{OTHER_UID}-{key}_doorbell"),
    ];
    for decoy in &decoys {
        let planted = as_other_user(&format!("head -c 4096 /dev/zero > {decoy}"));
        assert!(planted.status.success(), "{planted:?}");
    }
    let output = run(tmp, &dir.path().join("b"), &run_id, "50")
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    for decoy in &decoys {
        std::fs::remove_file(decoy).unwrap();
    }

    // 3. It plants a file bearing our uid and the run's name: refused, naming it.
    let run_id = format!("t-other-c-{}", std::process::id());
    let ours_planted =
        Path::new("/dev/shm").join(format!("{}doorbell", link::run::shm_prefix(&run_id)));
    let planted = as_other_user(&format!(
        "head -c 4096 /dev/zero > {}",
        ours_planted.display()
    ));
    assert!(planted.status.success(), "{planted:?}");
    let output = run(tmp, &dir.path().join("c"), &run_id, "50")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(
        stderr.contains(&ours_planted.display().to_string())
            && stderr.contains(&format!("belongs to uid {OTHER_UID}"))
            && stderr.contains("planted"),
        "{stderr}"
    );
    std::fs::remove_file(&ours_planted).unwrap();

    // 4. A running run: the other user can list, read and write none of it.
    let run_id = format!("t-other-d-{}", std::process::id());
    let out = dir.path().join("d");
    let child = run(tmp, &out, &run_id, "3000").spawn().unwrap();
    let doorbell = link::doorbell::Doorbell::path(&run_id);
    let until = Instant::now() + Duration::from_secs(30);
    while !doorbell.exists() {
        assert!(Instant::now() < until, "the run never made its doorbell");
        std::thread::sleep(Duration::from_millis(10));
    }
    let root = ours.join(link::run::run_key(&run_id));
    let scratch = ours.join("runs").join(&run_id);
    let mut targets: Vec<String> = vec![
        format!("ls {}", ours.display()),
        format!("ls {}", root.display()),
        format!("ls {}", scratch.display()),
        format!("touch {}/x", ours.display()),
        format!("cat {} > /dev/null", doorbell.display()),
        format!("printf x >> {}", doorbell.display()),
    ];
    let prefix = link::run::shm_prefix(&run_id);
    for entry in std::fs::read_dir("/dev/shm").unwrap().flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with(&prefix) && !name.ends_with("doorbell") {
            targets.push(format!("cat /dev/shm/{name} > /dev/null"));
            targets.push(format!("printf x >> /dev/shm/{name}"));
        }
    }
    assert!(targets.len() > 8, "the run has shared memory");
    for script in &targets {
        let tried = as_other_user(script);
        assert!(
            !tried.status.success(),
            "the other user got through: {script}"
        );
    }
    let output = child.wait_with_output().unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(tests::read_json(&out.join("summary.json"))["complete"]
        .as_bool()
        .unwrap());
    assert!(link::run::run_leftovers(&run_id).is_empty());
}
