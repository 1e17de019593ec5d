//! `cogswarm clean` on real leftovers: a world started by hand and killed (SIGKILL) leaves its
//! root (no owner file) and its shared memory and doorbell; `clean --dry-run` lists them and
//! removes nothing, `clean` removes them, and the files of a live world started beside it are
//! kept, saying why.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;
use tests::{binary, eventually, temp_dir};

fn start_world(scenario: &Path, run_id: &str) -> Child {
    Command::new(binary("cogswarm"))
        .args(["world", "--scenario"])
        .arg(scenario)
        .args(["--run-id", run_id])
        .env("COGSWARM_RUN_SECRET", "77")
        .env("COGSWARM_LOG", "off")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("the world starts")
}

fn doorbell(run_id: &str) -> std::path::PathBuf {
    Path::new("/dev/shm").join(format!("{}doorbell", link::run::shm_prefix(run_id)))
}

fn clean(args: &[&str]) -> String {
    let out = Command::new(binary("cogswarm"))
        .arg("clean")
        .args(args)
        .env("COGSWARM_LOG", "warn")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "cogswarm clean failed: {stderr}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn clean_removes_a_killed_hand_started_world_and_keeps_a_live_one() {
    let dir = temp_dir();
    let scenario = dir.path().join("s.toml");
    std::fs::write(
        &scenario,
        "name = \"clean\"\nsteps = 100\n[[robots]]\ncount = 2\n",
    )
    .unwrap();
    let dead_id = format!("t-clean-dead-{}", std::process::id());
    let live_id = format!("t-clean-live-{}", std::process::id());
    let mut dead = start_world(&scenario, &dead_id);
    let mut live = start_world(&scenario, &live_id);
    for id in [&dead_id, &live_id] {
        assert!(
            eventually(Duration::from_secs(20), || doorbell(id).exists()),
            "{id}: the world made its services and doorbell"
        );
    }
    dead.kill().unwrap();
    dead.wait().unwrap();
    let dead_root = link::run::run_root(&dead_id).unwrap();
    let live_root = link::run::run_root(&live_id).unwrap();
    let left = link::run::run_leftovers(&dead_id);
    assert!(
        left.contains(&dead_root) && left.contains(&doorbell(&dead_id)),
        "{left:?}"
    );
    assert!(!dead_root.join(link::run::OWNER_FILE).exists());

    let listed = clean(&["--dry-run"]);
    assert!(
        listed.contains(&format!(
            "would remove {}: no owner file",
            dead_root.display()
        )),
        "{listed}"
    );
    assert!(
        listed.contains(&format!("would remove {}", doorbell(&dead_id).display())),
        "{listed}"
    );
    assert_eq!(
        link::run::run_leftovers(&dead_id),
        left,
        "a dry run removes nothing"
    );

    let done = clean(&[]);
    assert!(
        done.contains(&format!("removed {}", dead_root.display())),
        "{done}"
    );
    assert!(
        done.contains(&format!(
            "kept {}: 1 of its iceoryx2 nodes are alive",
            live_root.display()
        )),
        "{done}"
    );
    assert_eq!(
        link::run::run_leftovers(&dead_id),
        Vec::<std::path::PathBuf>::new()
    );
    assert!(live_root.exists() && doorbell(&live_id).exists());
    assert!(
        matches!(live.try_wait(), Ok(None)),
        "the live world still runs"
    );

    // Once dead, the other is cleaned too.
    live.kill().unwrap();
    live.wait().unwrap();
    let done = clean(&[]);
    assert!(
        done.contains(&format!("removed {}", live_root.display())),
        "{done}"
    );
    assert_eq!(
        link::run::run_leftovers(&live_id),
        Vec::<std::path::PathBuf>::new()
    );
}
