//! The `cogswarm` command line itself: help, version, and the subcommands it offers.
//! (End-to-end runs live in the workspace's `tests/` crate.)

use std::process::Command;

#[test]
fn help_lists_the_subcommands_and_version_prints() {
    let help = Command::new(env!("CARGO_BIN_EXE_cogswarm"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(help.status.success());
    let text = String::from_utf8_lossy(&help.stdout);
    assert!(text.contains("run"), "{text}");
    let run_help = Command::new(env!("CARGO_BIN_EXE_cogswarm"))
        .args(["run", "--help"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&run_help.stdout);
    for flag in [
        "--robots",
        "--steps",
        "--imitation",
        "--seed",
        "--engine",
        "--dump-maps",
        "--out",
    ] {
        assert!(text.contains(flag), "run --help lacks {flag}: {text}");
    }
    let version = Command::new(env!("CARGO_BIN_EXE_cogswarm"))
        .arg("--version")
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&version.stdout).starts_with("cogswarm "));
}
