//! The `world-server` binary's command line: help, and a bad scenario refused with its key.

use std::process::Command;

#[test]
fn help_and_a_bad_scenario() {
    let help = Command::new(env!("CARGO_BIN_EXE_world-server"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(help.status.success());
    assert!(String::from_utf8_lossy(&help.stdout).contains("--run-id"));

    let dir = std::env::temp_dir().join(format!("world-server-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    std::fs::write(&path, "name = \"x\"\n[arena]\nwidth = -1.0\nheight = 2.0\n").unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_world-server"))
        .args(["--run-id", "cli-test", "--scenario"])
        .arg(&path)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(
        stderr.contains("bad.toml") && stderr.contains("arena.width"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"));
    std::fs::remove_dir_all(&dir).unwrap();
}
