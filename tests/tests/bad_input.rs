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

    // A run id with a capital letter is refused with the flags, naming the flag and the rule,
    // before anything starts (no output directory).
    let out = dir.path().join("run-id");
    let output = cogswarm(&["run", "--run-id", "Demo", "--out", out.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("--run-id") && stderr.contains("\"Demo\"") && stderr.contains("a-z"),
        "{stderr}"
    );
    assert!(!out.exists(), "nothing was started");
}

/// `cogswarm bench` checks its `--set` overrides as `cogswarm run` does, before it measures
/// anything, and a floor follower with no leader says so and exits non-zero.
#[test]
fn bench_settings_and_a_lone_floor_follower_are_refused() {
    for (args, expect) in [
        (
            vec!["bench", "--set", "robots[0].kind=nonsense", "--robots", "3"],
            vec!["invalid bench settings", "robots[0].kind", "nonsense"],
        ),
        (
            vec!["bench", "--set", "body.speed=-1", "--robots", "3"],
            vec!["invalid bench settings", "body.speed"],
        ),
        (
            vec!["bench", "--floor", "--robots", "0"],
            vec!["--robots", "at least one robot"],
        ),
        (
            vec![
                "floor-agent",
                "--run-id",
                "no-such-floor-run",
                "--ticks",
                "5",
                "--connect-timeout-s",
                "0",
            ],
            vec!["floor-agent: error", "doorbell", "cannot open"],
        ),
    ] {
        let output = cogswarm(&args);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{args:?} was accepted");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
        for e in expect {
            assert!(stderr.contains(e), "{args:?}: no {e:?} in {stderr}");
        }
        assert!(output.stdout.is_empty(), "{args:?} measured something");
    }

    // A follower that ends before the floor does (here: an executable that is no cogswarm)
    // stops the bench at once, named, instead of leaving it to wait out its bound.
    let started = std::time::Instant::now();
    let output = std::process::Command::new(tests::binary("cogswarm"))
        .args(["bench", "--floor", "--robots", "3", "--steps", "10"])
        .env("COGSWARM_EXE", "/bin/false")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(
        stderr.contains("floor follower") && stderr.contains("exited") && stderr.contains("tick 0"),
        "{stderr}"
    );
    assert!(started.elapsed() < std::time::Duration::from_secs(30));
}

/// Runs `cogswarm run` with `args` on `engine`; returns (exit code, stderr) and checks that it
/// neither panicked nor aborted.
fn run_refused(engine: &str, args: &[&str], out: &Path) -> String {
    let mut all = vec![
        "run",
        "--engine",
        engine,
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ];
    all.extend(args);
    let output = cogswarm(&all);
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    assert_eq!(
        output.status.code(),
        Some(1),
        "{engine} {args:?}: a clear error, not a panic (101) or an abort (134): {stderr}"
    );
    assert!(!stderr.contains("panicked"), "{engine} {args:?}: {stderr}");
    stderr
}

#[test]
fn sizes_no_allocation_can_hold_are_refused_before_anything_is_spawned() {
    let dir = temp_dir();
    let d = dir.path();
    let big = i64::MAX;
    let cases = [
        (
            "ring.toml",
            GOOD.replace("count = 8, radius", "count = 4000000000000000000, radius"),
            "arena.landmark_ring.count",
        ),
        (
            "sum.toml",
            format!("{GOOD}\n[[robots]]\ncount = {big}\n[[robots]]\ncount = {big}\n[[robots]]\ncount = {big}\n"),
            "robots",
        ),
        (
            "steps.toml",
            GOOD.replace("steps = 50", &format!("steps = {big}")),
            "steps",
        ),
        (
            "hang.toml",
            format!("{GOOD}\n[faults]\nhang_ticks_to_crash = 4294967295\n"),
            "faults.hang_ticks_to_crash",
        ),
    ];
    for engine in ["inproc", "process"] {
        for (name, text, key) in &cases {
            let path = d.join(name);
            std::fs::write(&path, text).unwrap();
            let out = d.join(format!("{engine}-{name}.out"));
            let stderr = run_refused(engine, &[path.to_str().unwrap()], &out);
            assert!(
                stderr.contains(name) && stderr.contains(&format!("`{key}`")),
                "{engine} {name}: names the file and the key: {stderr}"
            );
            // Nothing was started: no process logs, no run directory.
            assert!(
                !out.exists(),
                "{engine} {name}: {} was created",
                out.display()
            );
        }
        let out = d.join(format!("{engine}-flag.out"));
        let stderr = run_refused(engine, &["--steps", "18446744073709551615"], &out);
        assert!(stderr.contains("steps"), "{stderr}");
        assert!(!out.exists());
    }
}

#[test]
fn a_map_or_summary_read_back_is_checked_before_anything_is_sized_by_it() {
    let dir = temp_dir();
    let scenario = dir.path().join("good.toml");
    std::fs::write(&scenario, GOOD).unwrap();
    let run = dir.path().join("run");
    tests::run_ok(
        &run,
        &[
            scenario.to_str().unwrap(),
            "--engine",
            "inproc",
            "--trajectory-every",
            "10",
            "--dump-maps",
        ],
    );
    let replay = |what: &str| {
        let output = cogswarm(&["replay", run.to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
        assert_eq!(output.status.code(), Some(1), "{what}: {stderr}");
        assert!(!stderr.contains("panicked"), "{what}: {stderr}");
        stderr
    };
    assert!(cogswarm(&["replay", run.to_str().unwrap()])
        .status
        .success());

    // A place cell whose id would size a vector of four billion entries.
    let map_path = run.join("maps").join("robot-1.json");
    let good_map = std::fs::read_to_string(&map_path).unwrap();
    let mut map: serde_json::Value = serde_json::from_str(&good_map).unwrap();
    let cells = map["place_cells"].as_array_mut().unwrap();
    assert!(!cells.is_empty(), "robot 1 learned places");
    cells[0]["id"] = serde_json::json!(4_000_000_000u32);
    std::fs::write(&map_path, map.to_string()).unwrap();
    let stderr = replay("map id");
    assert!(
        stderr.contains("robot-1.json") && stderr.contains("place_cells[0].id"),
        "{stderr}"
    );
    // A transition to a place cell that does not exist.
    let mut map: serde_json::Value = serde_json::from_str(&good_map).unwrap();
    map["transitions"] = serde_json::json!([
        { "from": 0, "to": 99999, "weight": 0.5, "action_heading": 0.0, "traversals": 1 }
    ]);
    std::fs::write(&map_path, map.to_string()).unwrap();
    let stderr = replay("map edge");
    assert!(
        stderr.contains("robot-1.json") && stderr.contains("transitions[0]"),
        "{stderr}"
    );
    std::fs::write(&map_path, &good_map).unwrap();

    // A summary announcing a trillion robots.
    let summary_path = run.join("summary.json");
    let good_summary = std::fs::read_to_string(&summary_path).unwrap();
    let mut summary: serde_json::Value = serde_json::from_str(&good_summary).unwrap();
    summary["robots"] = serde_json::json!(1_000_000_000_000u64);
    std::fs::write(&summary_path, summary.to_string()).unwrap();
    let stderr = replay("summary robots");
    assert!(
        stderr.contains("summary.json") && stderr.contains("robots"),
        "{stderr}"
    );
    // Details that do not match the robots.
    let mut summary: serde_json::Value = serde_json::from_str(&good_summary).unwrap();
    summary["robots_detail"].as_array_mut().unwrap().pop();
    std::fs::write(&summary_path, summary.to_string()).unwrap();
    let stderr = replay("summary details");
    assert!(stderr.contains("robots_detail"), "{stderr}");
}
