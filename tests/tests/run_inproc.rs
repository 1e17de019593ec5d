//! `cogswarm run --engine inproc` end to end: the run directory's contract, determinism, and
//! that robots really learn, imitate (or not) and die.

use std::path::Path;
use tests::{comparable, read_json, run_ok, temp_dir};

/// `cogswarm run --engine inproc` to success; its summary.
fn run(out: &Path, extra: &[&str]) -> serde_json::Value {
    run_ok(out, &[&["--engine", "inproc"], extra].concat())
}

#[test]
fn a_run_writes_the_whole_output_contract() {
    let dir = temp_dir();
    let out = dir.path().join("run");
    let s = run(
        &out,
        &[
            "--robots",
            "20",
            "--steps",
            "2000",
            "--seed",
            "3",
            "--dump-maps",
        ],
    );
    assert_eq!(s["schema"], "cogswarm.summary/1");
    assert_eq!(s["scenario"], "paper");
    assert_eq!(s["engine"], "inproc");
    assert_eq!(s["seed"], 3);
    assert_eq!(s["robots"], 20);
    assert_eq!(s["steps"], 2000);
    assert_eq!(s["imitation"], true);
    assert_eq!(s["goal_types"], 3);
    assert_eq!(s["complete"], true);
    let detail = s["robots_detail"].as_array().unwrap();
    assert_eq!(detail.len(), 20);
    let survivors = detail.iter().filter(|r| r["fate"] == "survived").count();
    assert_eq!(s["survivors"], survivors);
    assert_eq!(
        s["survivors"].as_u64().unwrap()
            + s["starved"].as_u64().unwrap()
            + s["crashed"].as_u64().unwrap(),
        20
    );
    for r in detail {
        assert_eq!(r["discovered_at"].as_array().unwrap().len(), 3);
        assert!(
            r["place_cells"].as_u64().unwrap() > 0,
            "every robot recruits place cells"
        );
        for key in [
            "id",
            "kind",
            "fate",
            "died_at",
            "all_goals_at",
            "transition_cells",
            "imitation_ticks",
            "collisions",
            "avoidance_turns",
        ] {
            assert!(r.get(key).is_some(), "robots_detail lacks {key}");
        }
    }
    assert!(s["timing"]["wall_seconds"].as_f64().unwrap() > 0.0);
    // Crowding is counted: 20 robots in a 10 m box with walls block and avoid one another.
    let total = |key: &str| detail.iter().map(|r| r[key].as_u64().unwrap()).sum::<u64>();
    assert!(total("collisions") > 0, "no move was ever refused");
    assert!(total("avoidance_turns") > total("collisions"));

    let modes = std::fs::read_to_string(out.join("modes.csv")).unwrap();
    let lines: Vec<&str> = modes.lines().collect();
    assert_eq!(
        lines[0],
        "tick,exploring,planning,imitating,starved,crashed"
    );
    assert_eq!(lines.len(), 2001);
    for (t, line) in lines[1..].iter().enumerate() {
        let v: Vec<u64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        assert_eq!(v[0], t as u64);
        // Every robot is counted once: alive in one mode, or dead. A robot dying on tick t is
        // counted in its mode of tick t and as dead from tick t on, hence the >=.
        assert!(v[1] + v[2] + v[3] + v[4] + v[5] >= 20, "tick {t}: {line}");
    }
    let robots = std::fs::read_to_string(out.join("robots.csv")).unwrap();
    assert_eq!(robots.lines().count(), 21);
    assert!(robots.starts_with(
        "id,kind,fate,died_at,discovered_at_1,discovered_at_2,discovered_at_3,all_goals_at,place_cells,transition_cells,imitation_ticks,restarts,collisions,avoidance_turns\n"
    ));
    for (id, robot) in detail.iter().enumerate() {
        let map = read_json(&out.join(format!("maps/robot-{id}.json")));
        assert_eq!(map["robot_id"], id);
        let cells = map["place_cells"].as_array().unwrap();
        assert_eq!(cells.len() as u64, robot["place_cells"].as_u64().unwrap());
        assert!(map["transitions"].as_array().is_some());
    }
    assert!(out.join("scenario.toml").exists());
}

#[test]
fn the_same_seed_gives_the_same_summary_and_another_seed_another() {
    let dir = temp_dir();
    let args = ["--robots", "30", "--steps", "3000", "--seed", "11"];
    let a = run(&dir.path().join("a"), &args);
    let b = run(&dir.path().join("b"), &args);
    assert_eq!(comparable(a.clone()), comparable(b));
    let c = run(
        &dir.path().join("c"),
        &["--robots", "30", "--steps", "3000", "--seed", "12"],
    );
    assert_ne!(comparable(a), comparable(c));
}

#[test]
fn a_scenario_file_holding_only_its_name_runs_as_the_embedded_paper_scenario() {
    // The embedded paper scenario is the one source of defaults: a file that leaves out every
    // key but the name (no [arena] either) gives the very summary of the embedded default.
    let dir = temp_dir();
    let file = dir.path().join("only-name.toml");
    std::fs::write(&file, "name = \"paper\"\n").unwrap();
    let args = ["--steps", "2500"];
    let embedded = run(&dir.path().join("embedded"), &args);
    let from_file = run(
        &dir.path().join("from-file"),
        &[&[file.to_str().unwrap()][..], &args].concat(),
    );
    assert_eq!(embedded["robots"], 60);
    assert_eq!(comparable(embedded), comparable(from_file));
}

#[test]
fn the_thread_count_does_not_change_the_result() {
    let dir = temp_dir();
    let out1 = dir.path().join("one-thread");
    let output = std::process::Command::new(tests::binary("cogswarm"))
        .args([
            "run", "--engine", "inproc", "--quiet", "--robots", "20", "--steps", "1500", "--seed",
            "5", "--out",
        ])
        .arg(&out1)
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .unwrap();
    assert!(output.status.success());
    let many = run(
        &dir.path().join("many"),
        &["--robots", "20", "--steps", "1500", "--seed", "5"],
    );
    assert_eq!(
        comparable(read_json(&out1.join("summary.json"))),
        comparable(many)
    );
}

#[test]
fn robots_learn_discover_die_and_imitation_changes_the_outcome() {
    let dir = temp_dir();
    let on = run(&dir.path().join("on"), &["--seed", "2"]);
    let off = run(
        &dir.path().join("off"),
        &["--seed", "2", "--imitation", "off"],
    );
    for s in [&on, &off] {
        assert_eq!(s["robots"], 60);
        assert_eq!(s["steps"], 20000);
        let detail = s["robots_detail"].as_array().unwrap();
        let mean_cells = detail
            .iter()
            .map(|r| r["place_cells"].as_f64().unwrap())
            .sum::<f64>()
            / 60.0;
        assert!(
            mean_cells > 20.0,
            "maps grow with exploration: {mean_cells} cells per robot"
        );
        let found_any = detail
            .iter()
            .filter(|r| {
                r["discovered_at"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .any(|d| !d.is_null())
            })
            .count();
        assert!(
            found_any > 30,
            "most robots discover a goal, got {found_any}"
        );
        assert!(s["starved"].as_u64().unwrap() > 0, "some robots starve");
        assert!(s["survivors"].as_u64().unwrap() > 0, "some robots survive");
    }
    let imitated: u64 = on["robots_detail"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["imitation_ticks"].as_u64().unwrap())
        .sum();
    assert!(imitated > 0, "with imitation on, robots imitate");
    assert!(off["robots_detail"]
        .as_array()
        .unwrap()
        .iter()
        .all(|r| r["imitation_ticks"] == 0));
    let modes = std::fs::read_to_string(dir.path().join("off/modes.csv")).unwrap();
    assert!(
        modes
            .lines()
            .skip(1)
            .all(|l| l.split(',').nth(3) == Some("0")),
        "nobody imitates with imitation off"
    );
    assert_ne!(
        comparable(on.clone())["robots_detail"],
        comparable(off.clone())["robots_detail"]
    );
}

/// A results file that cannot be written (a file-size limit, as a full disk would) does not stop
/// the others: every file that fits is written, `failure.json` lists each one that did not and
/// why, no temporary file is left, and the run exits non-zero.
#[test]
fn a_file_that_cannot_be_written_is_reported_and_the_others_are_written() {
    let dir = temp_dir();
    let out = dir.path().join("run");
    // 2 KiB: scenario.toml (~1.2 KB) and robots.csv fit; modes.csv (300 ticks) and the summary
    // of 12 robots do not. (The process engine's shared memory is a file too: under such a
    // limit it cannot start, hence the in-process engine.)
    let script = format!(
        "ulimit -f 2; exec {} run --quiet --engine inproc --robots 12 --steps 300 --out {}",
        tests::binary("cogswarm").display(),
        out.display()
    );
    let output = std::process::Command::new("bash")
        .args(["-c", &script])
        .env("COGSWARM_LOG", "off")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("could not be written"), "{stderr}");
    assert!(out.join("scenario.toml").exists());
    assert!(out.join("robots.csv").exists());
    assert!(!out.join("summary.json").exists());
    let failure = read_json(&out.join("failure.json"));
    assert_eq!(failure["complete"], false, "{failure}");
    let unwritten: Vec<&str> = failure["unwritten"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["path"].as_str().unwrap())
        .collect();
    assert!(
        unwritten.iter().any(|p| p.ends_with("modes.csv"))
            && unwritten.iter().any(|p| p.ends_with("summary.json")),
        "{failure}"
    );
    for f in failure["unwritten"].as_array().unwrap() {
        assert!(
            f["reason"].as_str().unwrap().contains("File too large"),
            "{failure}"
        );
    }
    assert!(failure["reason"]
        .as_str()
        .unwrap()
        .contains("could not be written"));
    assert_eq!(
        tests::temporary_files(&out),
        Vec::<std::path::PathBuf>::new()
    );
}
