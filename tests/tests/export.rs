//! `cogswarm export RUN_DIR --mcap FILE` end to end: a real run's directory exported, and the
//! MCAP read back by code nobody in this project wrote, from PyPI in a test venv (`pyenv/`, made
//! by the bridge's helper, robot-bridge/tests/pyenv/mod.rs): the MCAP project's Python reader
//! with `mcap_ros2`'s decoder, and `rosbags`, each decoding every message from the schema in the
//! file alone. Every pose is compared, message by message, with `trajectories.csv` (tick to
//! stamp at the scenario's `clock.tick_ms`, x, y, yaw from the quaternion), and so are the modes
//! and discovered counts; the scene and `/rosout` are checked for what the run did (its start,
//! its kill, its deaths, its end). A run without trajectories, or no run at all, is refused
//! naming the file.

#[path = "../../robot-bridge/tests/pyenv/mod.rs"]
mod pyenv;

use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use tests::{cogswarm, read_json, temp_dir};

/// A small world where robots starve within a few hundred ticks; a tick is 50 ms of the run's
/// clock (the lockstep still paces it), not the default 100, so that the time base is seen.
const SCENARIO: &str = r#"
name = "tiny"
seed = 7
steps = 300

[arena]
width = 5.0
height = 5.0
walls = [[-2.5, 0.5, -0.8, 0.5]]
landmark_ring = { count = 12, radius = 4.0 }

[[goal]]
type = 1
x = -1.6
y = -1.6

[[goal]]
type = 2
x = 1.6
y = -1.2

[[goal]]
type = 3
x = 0.5
y = 1.6

[[robots]]
count = 6

[body]
alpha = 0.01

[clock]
tick_ms = 50
"#;

const TICK_NS: u64 = 50_000_000;

fn run_ok(args: &[&str]) -> String {
    let out = cogswarm(args);
    assert!(
        out.status.success(),
        "cogswarm {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// One line of trajectories.csv, parsed here (not through the project's readers).
struct Row {
    tick: u64,
    id: u32,
    x: f64,
    y: f64,
    heading: f64,
    mode: String,
    discovered: u64,
}

fn rows(path: &Path) -> Vec<Row> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("tick,id,x,y,heading,mode,discovered"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Row {
                tick: f[0].parse().unwrap(),
                id: f[1].parse().unwrap(),
                x: f[2].parse().unwrap(),
                y: f[3].parse().unwrap(),
                heading: f[4].parse().unwrap(),
                mode: f[5].to_string(),
                discovered: f[6].parse().unwrap(),
            }
        })
        .collect()
}

/// The angle between two headings (rad), whatever turn each is written in.
fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    d.min(std::f64::consts::TAU - d)
}

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} of {v}: not a number"))
}

/// Messages of one topic, in the file's order.
fn on<'a>(messages: &'a [Value], topic: &str) -> Vec<&'a Value> {
    messages.iter().filter(|m| m["topic"] == topic).collect()
}

#[test]
fn an_exported_run_reads_back_message_by_message_in_independent_readers() {
    let tmp = temp_dir();
    let scenario = tmp.path().join("tiny.toml");
    std::fs::write(&scenario, SCENARIO).unwrap();
    let run = tmp.path().join("run");
    run_ok(&[
        "run",
        scenario.to_str().unwrap(),
        "--engine",
        "inproc",
        "--quiet",
        "--trajectory-every",
        "10",
        "--kill",
        "2@150",
        "--out",
        run.to_str().unwrap(),
    ]);
    let out_dir = tmp.path().join("exports");
    std::fs::create_dir(&out_dir).unwrap();
    let mcap = out_dir.join("tiny.mcap");
    let printed = run_ok(&[
        "export",
        run.to_str().unwrap(),
        "--mcap",
        mcap.to_str().unwrap(),
    ]);
    assert_eq!(printed.trim_end(), mcap.to_str().unwrap());
    // Written atomically: nothing but the file is left beside it.
    let left: Vec<_> = std::fs::read_dir(&out_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left, [std::ffi::OsString::from("tiny.mcap")]);

    let read = Command::new(pyenv::python())
        .arg(pyenv::dir().join("mcap_read.py"))
        .arg(&mcap)
        .output()
        .expect("mcap_read.py starts");
    assert!(
        read.status.success(),
        "mcap_read.py: {}",
        String::from_utf8_lossy(&read.stderr)
    );
    let file: Value = serde_json::from_slice(&read.stdout).unwrap();
    let messages = file["messages"].as_array().unwrap();
    assert_eq!(file["profile"], "ros2");
    assert_eq!(file["rosbags_agreed"].as_u64(), Some(messages.len() as u64));
    for (topic, ch) in file["channels"].as_object().unwrap() {
        assert_eq!(ch["schema_encoding"], "ros2msg", "{topic}");
        assert_eq!(ch["message_encoding"], "cdr", "{topic}");
    }
    assert_eq!(file["metadata"]["cogswarm.run"]["tick_ms"], "50");
    assert_eq!(file["metadata"]["cogswarm.run"]["scenario"], "tiny");

    // Poses, modes and discovered counts: one of each per row, in the csv's order per robot.
    let rows = rows(&run.join("trajectories.csv"));
    assert!(rows.len() > 100, "{} rows", rows.len());
    let mut by_robot: BTreeMap<u32, Vec<&Row>> = BTreeMap::new();
    for r in &rows {
        by_robot.entry(r.id).or_default().push(r);
    }
    assert_eq!(by_robot.len(), 6);
    let mut compared = 0;
    for (id, mine) in &by_robot {
        let poses = on(messages, &format!("/robot_{id}/pose"));
        let modes = on(messages, &format!("/robot_{id}/mode"));
        let found = on(messages, &format!("/robot_{id}/discovered"));
        assert_eq!(poses.len(), mine.len(), "robot {id}: poses");
        assert_eq!(modes.len(), mine.len(), "robot {id}: modes");
        assert_eq!(found.len(), mine.len(), "robot {id}: discovered");
        for (k, r) in mine.iter().enumerate() {
            let at = r.tick * TICK_NS;
            let (p, m, d) = (&poses[k], &modes[k], &found[k]);
            for msg in [p, m, d] {
                assert_eq!(
                    msg["log_time"].as_u64(),
                    Some(at),
                    "robot {id} tick {}",
                    r.tick
                );
                assert_eq!(msg["publish_time"].as_u64(), Some(at));
            }
            let pf = &p["fields"];
            assert_eq!(pf["frame_id"], "arena");
            let stamp = pf["stamp"]["sec"].as_u64().unwrap() * 1_000_000_000
                + pf["stamp"]["nanosec"].as_u64().unwrap();
            assert_eq!(stamp, at, "robot {id} tick {}: header stamp", r.tick);
            assert!(
                (f(pf, "x") - r.x).abs() < 1e-9,
                "robot {id} tick {}: x",
                r.tick
            );
            assert!(
                (f(pf, "y") - r.y).abs() < 1e-9,
                "robot {id} tick {}: y",
                r.tick
            );
            assert_eq!(f(pf, "z"), 0.0);
            let (qx, qy, qz, qw) = (f(pf, "qx"), f(pf, "qy"), f(pf, "qz"), f(pf, "qw"));
            assert!((qx * qx + qy * qy + qz * qz + qw * qw - 1.0).abs() < 1e-12);
            let yaw = (2.0 * (qw * qz + qx * qy)).atan2(1.0 - 2.0 * (qy * qy + qz * qz));
            assert!(
                angle_diff(yaw, r.heading) < 1e-9,
                "robot {id} tick {}: yaw {yaw} for heading {}",
                r.tick,
                r.heading
            );
            assert_eq!(m["fields"]["data"], r.mode.as_str());
            assert_eq!(d["fields"]["data"].as_u64(), Some(r.discovered));
            compared += 1;
        }
    }
    assert_eq!(compared, rows.len());

    // `/robots`: one marker per sampled tick, a point per live robot.
    let robots = on(messages, "/robots");
    let ticks: std::collections::BTreeSet<u64> = rows.iter().map(|r| r.tick).collect();
    assert_eq!(robots.len(), ticks.len());
    for (m, tick) in robots.iter().zip(&ticks) {
        assert_eq!(m["log_time"].as_u64(), Some(tick * TICK_NS));
        let marker = &m["fields"]["markers"][0];
        let live = rows.iter().filter(|r| r.tick == *tick).count();
        assert_eq!(marker["type"], 7, "SPHERE_LIST");
        assert_eq!(marker["points"].as_array().unwrap().len(), live);
        assert_eq!(marker["colors"].as_u64(), Some(live as u64));
    }

    // The scene: one message at time 0, the box and the inner wall, three goals, 12 landmarks.
    let arena = on(messages, "/arena");
    assert_eq!(arena.len(), 1);
    assert_eq!(arena[0]["log_time"].as_u64(), Some(0));
    let markers = arena[0]["fields"]["markers"].as_array().unwrap();
    let of = |ns: &str| markers.iter().filter(|m| m["ns"] == ns).collect::<Vec<_>>();
    let walls = of("walls");
    assert_eq!(walls.len(), 1);
    assert_eq!(walls[0]["type"], 5, "LINE_LIST");
    assert_eq!(walls[0]["frame_id"], "arena");
    let points = walls[0]["points"].as_array().unwrap();
    assert_eq!(points.len(), 2 * 5);
    assert!(
        points.contains(&serde_json::json!([2.5, 2.5, 0.0])),
        "a corner"
    );
    assert!(
        points.contains(&serde_json::json!([-0.8, 0.5, 0.0])),
        "the inner wall"
    );
    let goals = of("goals");
    assert_eq!(goals.len(), 3);
    for g in &goals {
        assert_eq!(g["type"], 3, "CYLINDER");
        assert_eq!(g["scale"][0], 1.0, "a goal's diameter (radius 0.5)");
    }
    assert_eq!((f(goals[1], "x"), f(goals[1], "y")), (1.6, -1.2));
    assert_ne!(goals[0]["color"], goals[1]["color"], "one colour per type");
    assert_eq!(of("goal_labels")[2]["text"], "goal type 3");
    let landmarks = of("landmarks");
    assert_eq!(landmarks.len(), 12);
    for l in &landmarks {
        let r = f(l, "x").hypot(f(l, "y"));
        assert!((r - 4.0).abs() < 1e-9, "on the ring: {r}");
    }

    // `/rosout`: the start, the kill, every death at its tick, the end at the last tick.
    let summary = read_json(&run.join("summary.json"));
    let logs = on(messages, "/rosout");
    let texts: Vec<(u64, u64, String)> = logs
        .iter()
        .map(|m| {
            let l = &m["fields"];
            assert_eq!(l["name"], "cogswarm");
            let stamp = l["stamp"]["sec"].as_u64().unwrap() * 1_000_000_000
                + l["stamp"]["nanosec"].as_u64().unwrap();
            assert_eq!(m["log_time"].as_u64(), Some(stamp));
            (
                stamp / TICK_NS,
                l["level"].as_u64().unwrap(),
                l["msg"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    let has = |tick: u64, level: u64, text: &str| {
        texts
            .iter()
            .any(|(t, l, m)| *t == tick && *l == level && m.contains(text))
    };
    assert!(has(0, 20, "run start: scenario tiny"), "{texts:?}");
    assert!(
        has(150, 30, "fault: kill of robot 2 at tick 150"),
        "{texts:?}"
    );
    assert!(
        has(150, 40, "robot 2 (cognitive) crashed at tick 150"),
        "{texts:?}"
    );
    assert!(has(300, 20, "run end at tick 300"), "{texts:?}");
    let mut deaths = 0;
    for r in summary["robots_detail"].as_array().unwrap() {
        if let Some(t) = r["died_at"].as_u64() {
            let text = format!(
                "robot {} ({}) {}",
                r["id"],
                r["kind"].as_str().unwrap(),
                r["fate"].as_str().unwrap()
            );
            assert!(
                texts.iter().any(|(at, _, m)| *at == t && m.contains(&text)),
                "{text}: {texts:?}"
            );
            deaths += 1;
        }
    }
    assert!(
        deaths >= 2,
        "the kill and at least one starvation: {texts:?}"
    );
    assert_eq!(texts.len(), 3 + deaths);
    let times: Vec<u64> = messages
        .iter()
        .map(|m| m["log_time"].as_u64().unwrap())
        .collect();
    assert!(
        times.windows(2).all(|w| w[0] <= w[1]),
        "written in time order"
    );
}

#[test]
fn a_run_without_trajectories_or_no_run_is_refused_naming_the_file() {
    let tmp = temp_dir();
    let bare = tmp.path().join("bare");
    run_ok(&[
        "run",
        "--engine",
        "inproc",
        "--quiet",
        "--robots",
        "3",
        "--steps",
        "50",
        "--out",
        bare.to_str().unwrap(),
    ]);
    let mcap = tmp.path().join("bare.mcap");
    let failed = cogswarm(&[
        "export",
        bare.to_str().unwrap(),
        "--mcap",
        mcap.to_str().unwrap(),
    ]);
    assert!(!failed.status.success());
    let err = String::from_utf8_lossy(&failed.stderr);
    assert!(
        err.contains("trajectories.csv") && err.contains("--trajectory-every N"),
        "{err}"
    );
    assert!(!mcap.exists());

    let nothing = tmp.path().join("nothing");
    let failed = cogswarm(&[
        "export",
        nothing.to_str().unwrap(),
        "--mcap",
        mcap.to_str().unwrap(),
    ]);
    assert!(!failed.status.success());
    let err = String::from_utf8_lossy(&failed.stderr);
    assert!(err.contains("summary.json"), "{err}");
    assert!(!mcap.exists());
}
