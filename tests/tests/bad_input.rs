//! Bad input exits non-zero with a message naming the file, the key and the reason; never a panic.

use std::path::Path;
use tests::{cogswarm, temp_dir};

const GOOD: &str = r#"
name = "tiny"
steps = 50
[arena]
width = 6.0
height = 6.0
landmark_ring = { count = 8, radius = 5.0 }
[[goal]]
type = 1
x = 1.0
y = 1.0
[[robots]]
count = 3
"#;

/// Runs `cogswarm run FILE` on `text` and returns (exit success, stderr).
fn run_scenario(dir: &Path, name: &str, text: &str) -> (bool, String) {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    let out = dir.join(format!("{name}.out"));
    let output = cogswarm(&[
        "run",
        "--engine",
        "inproc",
        "--quiet",
        path.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    assert!(
        !stderr.contains("panicked"),
        "{name}: cogswarm panicked: {stderr}"
    );
    (output.status.success(), stderr)
}

fn assert_refused(dir: &Path, name: &str, text: &str, expect: &[&str]) {
    let (ok, stderr) = run_scenario(dir, name, text);
    assert!(!ok, "{name}: accepted a bad scenario");
    assert!(
        stderr.contains(name),
        "{name}: the message names the file: {stderr}"
    );
    for e in expect {
        assert!(
            stderr.contains(e),
            "{name}: the message should mention {e:?}: {stderr}"
        );
    }
}

#[test]
fn a_good_small_scenario_runs() {
    let dir = temp_dir();
    let (ok, stderr) = run_scenario(dir.path(), "good.toml", GOOD);
    assert!(ok, "{stderr}");
}

#[test]
fn every_kind_of_bad_scenario_is_refused_with_its_key() {
    let dir = temp_dir();
    let d = dir.path();
    assert_refused(
        d,
        "malformed.toml",
        "name = \"x\"\n[arena\nwidth = 1",
        &["invalid TOML"],
    );
    assert_refused(
        d,
        "unknown.toml",
        &format!("{GOOD}\n[brain]\nvigilence = 0.9\n"),
        &["vigilence"],
    );
    assert_refused(
        d,
        "vigilance.toml",
        &format!("{GOOD}\n[brain]\nvigilance = 1.5\n"),
        &["brain.vigilance", "(0, 1]"],
    );
    assert_refused(
        d,
        "vigilance0.toml",
        &format!("{GOOD}\n[brain]\nvigilance = 0.0\n"),
        &["brain.vigilance"],
    );
    assert_refused(
        d,
        "zero.toml",
        &GOOD.replace("count = 3", "count = 0"),
        &["robots", "at least one robot"],
    );
    assert_refused(
        d,
        "negative.toml",
        &format!("{GOOD}\n[body]\nalpha = -0.1\n"),
        &["body.alpha"],
    );
    assert_refused(
        d,
        "outside.toml",
        &GOOD.replace("x = 1.0", "x = 9.0"),
        &["goal[0]", "outside the arena"],
    );
    assert_refused(
        d,
        "wrongtype.toml",
        &GOOD.replace("steps = 50", "steps = \"many\""),
        &["steps"],
    );
    assert_refused(
        d,
        "gamma.toml",
        &format!("{GOOD}\n[brain]\ngamma = 1.0\n"),
        &["brain.gamma"],
    );
    assert_refused(
        d,
        "rho.toml",
        &format!("{GOOD}\n[imitation]\nrho = -1.0\n"),
        &["imitation.rho"],
    );
    assert_refused(
        d,
        "goaltypes.toml",
        &GOOD.replace("type = 1", "type = 2"),
        &["goal", "type 1 has no goal"],
    );
}

#[test]
fn a_missing_file_and_bad_flags_are_refused() {
    let dir = temp_dir();
    let missing = dir.path().join("nope.toml");
    let output = cogswarm(&["run", missing.to_str().unwrap()]);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("nope.toml") && stderr.contains("cannot read"),
        "{stderr}"
    );

    let out = dir.path().join("flags");
    for args in [
        vec!["run", "--robots", "0"],
        vec!["run", "--steps", "0"],
        vec!["run", "--imitation", "maybe"],
        vec!["run", "--robots", "-3"],
        vec!["run", "--engine", "warp"],
    ] {
        let mut args = args.clone();
        args.extend(["--out", out.to_str().unwrap()]);
        let output = cogswarm(&args);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{args:?} was accepted");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
        assert!(!stderr.trim().is_empty(), "{args:?}: no message");
    }
}
