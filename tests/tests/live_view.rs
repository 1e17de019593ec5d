//! `cogswarm run --view` end to end: a real run serving its live view, a client of the view's
//! protocol that pauses, steps and resumes it, the page in headless Chromium, and the same bits
//! with the view on and off (paused and stepped included).

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{RwLock, RwLockReadGuard, RwLockWriteGuard};
use std::time::{Duration, Instant};
use tests::{binary, comparable, read_json, run_ok, temp_dir, wait_exit};

/// The tests of this file run side by side, except the one that times the real-time clock:
/// it has the machine's two cores to itself (a CI run saw its 6 agents miss 18 ms windows while
/// Chromium and another run shared the cores).
static MACHINE: RwLock<()> = RwLock::new(());

fn share_the_machine() -> RwLockReadGuard<'static, ()> {
    MACHINE
        .read()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn have_the_machine() -> RwLockWriteGuard<'static, ()> {
    MACHINE
        .write()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

#[path = "../../robot-bridge/tests/pyenv/mod.rs"]
mod pyenv;

/// A run with `--view` on a free port, and the URL it printed.
struct Watched {
    child: Child,
    base: String,
    token: String,
    /// `ws://...` with `--foxglove`.
    foxglove: Option<String>,
}

impl Watched {
    fn start(out: &Path, extra: &[&str]) -> Watched {
        let mut child = Command::new(binary("cogswarm"))
            .args([
                "run",
                "--quiet",
                "--view",
                "--view-addr",
                "127.0.0.1:0",
                "--out",
            ])
            .arg(out)
            .args(extra)
            .env("COGSWARM_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("cogswarm starts");
        let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
        let url = loop {
            let line = lines
                .next()
                .expect("cogswarm printed the view's URL")
                .unwrap();
            if let Some(url) = line.strip_prefix("cogswarm: watch the run at ") {
                break url.to_string();
            }
        };
        let foxglove = extra.contains(&"--foxglove").then(|| {
            let line = lines
                .next()
                .expect("cogswarm printed the Foxglove URL")
                .unwrap();
            line.rsplit_once(' ')
                .map(|(_, ws)| ws.to_string())
                .filter(|ws| ws.starts_with("ws://127.0.0.1:"))
                .unwrap_or_else(|| panic!("not a Foxglove URL: {line}"))
        });
        // The rest of stderr is drained, so that the run never blocks on it.
        std::thread::spawn(move || for _ in lines {});
        let (base, token) = url.split_once("/?token=").expect("a URL with its token");
        assert!(base.starts_with("http://127.0.0.1:"), "{url}");
        Watched {
            child,
            base: base.to_string(),
            token: token.to_string(),
            foxglove,
        }
    }

    fn url(&self, path: &str) -> String {
        let sep = if path.contains('?') { '&' } else { '?' };
        format!("{}{path}{sep}token={}", self.base, self.token)
    }

    /// GET or POST `path` with the token; the status and the JSON body.
    fn call(&self, method: &str, path: &str) -> (u16, serde_json::Value) {
        call(method, &self.url(path))
    }

    /// The newest frame, waiting for the view to serve (the run's admission comes first).
    fn frame(&self, after: u64) -> serde_json::Value {
        let until = Instant::now() + Duration::from_secs(60);
        loop {
            let (status, body) = self.call("GET", &format!("/api/frame?after={after}"));
            if status == 200 {
                return body;
            }
            assert!(
                Instant::now() < until,
                "no frame within 60 s: {status} {body}"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Frames until `check` holds (within `within`).
    fn frame_until(
        &self,
        within: Duration,
        check: impl Fn(&serde_json::Value) -> bool,
    ) -> serde_json::Value {
        let until = Instant::now() + within;
        let mut after = 0;
        loop {
            let f = self.frame(after);
            if check(&f) {
                return f;
            }
            assert!(Instant::now() < until, "not seen within {within:?}: {f}");
            after = f["seq"].as_u64().unwrap_or(0);
        }
    }
}

/// A test that fails midway leaves no run behind (a paused one would wait forever).
impl Drop for Watched {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// One HTTP request with curl (an HTTP client nobody here wrote): the status and JSON body.
fn call(method: &str, url: &str) -> (u16, serde_json::Value) {
    let out = Command::new("curl")
        .args(["-s", "-m", "10", "-X", method, "-w", "\n%{http_code}", url])
        .output()
        .expect("curl runs");
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let (body, status) = text.rsplit_once('\n').unwrap_or(("", "0"));
    let status = status.trim().parse().unwrap_or(0);
    let body = serde_json::from_str(body).unwrap_or(serde_json::Value::Null);
    (status, body)
}

fn tick_of(frame: &serde_json::Value) -> u64 {
    frame["tick"].as_u64().expect("a frame has a tick")
}

fn same_files(a: &Path, b: &Path) {
    assert_eq!(
        comparable(read_json(&a.join("summary.json"))),
        comparable(read_json(&b.join("summary.json"))),
        "summary.json differs with the view"
    );
    for file in ["robots.csv", "modes.csv", "trajectories.csv"] {
        let (x, y) = (std::fs::read(a.join(file)), std::fs::read(b.join(file)));
        assert!(x.unwrap() == y.unwrap(), "{file} differs with the view");
    }
}

/// A client of the protocol pauses the run, sees the clock held, steps it by 7 ticks, checks a
/// robot's detail and map, is refused without the token and on bad requests, resumes; the run's
/// results are those of the same run without a view.
fn pause_step_resume(engine: &str) {
    let _machine = share_the_machine();
    let dir = temp_dir();
    let args = [
        "--engine",
        engine,
        "--robots",
        "12",
        "--steps",
        "30000",
        "--seed",
        "5",
        "--trajectory-every",
        "50",
    ];
    let watched_dir = dir.path().join("watched");
    let mut run = Watched::start(&watched_dir, &args);
    let first = run.frame_until(Duration::from_secs(60), |f| tick_of(f) > 0);
    assert_eq!(first["robots"], 12);
    assert_eq!(first["x"].as_array().unwrap().len(), 12);
    // Held at once: an in-process run of 12 robots is over in a second.
    let (status, body) = run.call("POST", "/api/control?do=pause");
    assert_eq!(status, 200, "{body}");
    assert_eq!(body["paused"], true);

    // Refused: no token, another token, a bad control, an unknown path, a wrong method.
    let bare = format!("{}/api/frame", run.base);
    assert_eq!(call("GET", &bare).0, 403);
    assert_eq!(
        call("POST", &format!("{bare}?token=00{}", &run.token[2..])).0,
        403
    );
    assert_eq!(
        call("POST", &format!("{}/api/control?do=pause", run.base)).0,
        403
    );
    let (status, body) = run.call("POST", "/api/control?do=jump");
    assert_eq!(status, 400, "{body}");
    assert!(body["error"].as_str().unwrap().contains("jump"), "{body}");
    assert_eq!(run.call("POST", "/api/control?do=step&ticks=0").0, 400);
    assert_eq!(run.call("GET", "/api/nothing").0, 404);
    assert_eq!(run.call("GET", "/api/control?do=pause").0, 405);
    assert_eq!(run.call("GET", "/api/robot?id=99").0, 404);
    assert_eq!(run.call("GET", "/api/robot?id=x").0, 400);

    let held = run.frame_until(Duration::from_secs(10), |f| f["paused"] == true);
    let at = tick_of(&held);
    assert!(at < 30000, "paused before the end: {held}");
    std::thread::sleep(Duration::from_millis(1500));
    let still = run.frame(0);
    assert_eq!(tick_of(&still), at, "a held clock does not tick");

    let (status, robot) = run.call("GET", "/api/robot?id=3");
    assert_eq!(status, 200, "{robot}");
    assert_eq!(robot["id"], 3);
    let (_, scene) = run.call("GET", "/api/scene");
    let k = scene["goal_types"]
        .as_u64()
        .expect("the scene names its goal types");
    assert_eq!(
        robot["essential"].as_array().unwrap().len() as u64,
        k,
        "{robot}"
    );
    assert!(robot["map"].is_object(), "a map or why not: {robot}");
    if engine == "inproc" {
        let cells = robot["map"]["cells"].as_array().expect("the brain's map");
        assert_eq!(
            cells.len() as u64,
            robot["place_cells"].as_u64().unwrap(),
            "{robot}"
        );
    }

    let (status, body) = run.call("POST", "/api/control?do=step&ticks=7");
    assert_eq!(status, 200, "{body}");
    let stepped = run.frame_until(Duration::from_secs(10), |f| tick_of(f) == at + 7);
    assert_eq!(stepped["paused"], true);
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(tick_of(&run.frame(0)), at + 7, "held again after the step");

    let (status, body) = run.call("POST", "/api/control?do=resume");
    assert_eq!(status, 200, "{body}");
    assert_eq!(body["paused"], false);
    run.frame_until(Duration::from_secs(60), |f| {
        f["over"] == true || tick_of(f) > at + 200
    });
    let status = wait_exit(&mut run.child, Duration::from_secs(120));
    assert!(status.success(), "the watched run ends well: {status}");

    let plain = dir.path().join("plain");
    run_ok(&plain, &args);
    same_files(&watched_dir, &plain);
}

#[test]
fn a_viewer_pauses_steps_and_resumes_an_in_process_run_and_changes_no_result() {
    pause_step_resume("inproc");
}

#[test]
fn a_viewer_pauses_steps_and_resumes_a_process_run_and_changes_no_result() {
    pause_step_resume("process");
}

/// Headless Chromium's screenshot of `url` after the page took `frames` frames.
fn screenshot(url: &str, frames: u32, png: &Path) -> Vec<u8> {
    let chromium = Path::new("/usr/bin/chromium");
    assert!(
        chromium.exists(),
        "/usr/bin/chromium is missing: run the tests with scripts/test, which installs it"
    );
    let profile = temp_dir();
    let out = Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--no-first-run",
            "--hide-scrollbars",
            "--window-size=1240,820",
            &format!("--user-data-dir={}", profile.path().display()),
            "--virtual-time-budget=5000",
            &format!("--screenshot={}", png.display()),
            &format!("{url}#select=0&frames={frames}"),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .output()
        .expect("chromium starts");
    assert!(
        out.status.success(),
        "chromium failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(png).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut pixels = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut pixels).unwrap();
    pixels.truncate(info.buffer_size());
    pixels
}

#[test]
fn the_page_draws_the_moving_swarm_in_headless_chromium() {
    let _machine = share_the_machine();
    let dir = temp_dir();
    let mut run = Watched::start(
        &dir.path().join("run"),
        &[
            "--engine", "process", "--robots", "20", "--steps", "200000", "--seed", "2",
        ],
    );
    run.frame_until(Duration::from_secs(60), |f| tick_of(f) > 100);
    let page = run.url("/");
    let shots = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let before = screenshot(&page, 3, &shots.join("live-view-1.png"));
    let t0 = tick_of(&run.frame(0));
    // Some ticks later.
    run.frame_until(Duration::from_secs(60), |f| tick_of(f) > t0 + 300);
    let after = screenshot(&page, 3, &shots.join("live-view.png"));
    assert_eq!(before.len(), after.len());
    let inked = after.chunks(4).filter(|p| p[0] < 200 || p[1] < 200).count();
    assert!(
        inked > 5_000,
        "the page drew the arena and the robots: {inked} pixels"
    );
    let moved = before
        .chunks(4)
        .zip(after.chunks(4))
        .filter(|(a, b)| a != b)
        .count();
    assert!(
        moved > 200,
        "the robots moved between the screenshots: {moved} pixels"
    );
    // The page's own account, from its DOM.
    let profile = temp_dir();
    let dom = Command::new("/usr/bin/chromium")
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            &format!("--user-data-dir={}", profile.path().display()),
            "--virtual-time-budget=5000",
            "--dump-dom",
            &format!("{page}#select=0&frames=3"),
        ])
        .output()
        .expect("chromium starts");
    let dom = String::from_utf8_lossy(&dom.stdout);
    assert!(dom.contains("data-state=\"still\""), "{dom}");
    assert!(
        dom.contains("robot 0 at tick"),
        "the picked robot is described: {dom}"
    );
    // Without the token, the page is refused.
    let (status, body) = call("GET", &format!("{}/", run.base));
    assert_eq!(status, 403, "{body}");
    let _ = Command::new("kill")
        .args(["-INT", &run.child.id().to_string()])
        .status();
    let status = wait_exit(&mut run.child, Duration::from_secs(60));
    assert!(status.code().is_some(), "the run ends on Ctrl-C: {status}");
}

/// Under the real-time clock a pause and a step restart the schedule: no tick is counted late
/// for them.
#[test]
fn a_pause_under_the_real_time_clock_counts_no_overrun() {
    let _machine = have_the_machine();
    let dir = temp_dir();
    let out = dir.path().join("run");
    let mut run = Watched::start(
        &out,
        &[
            "--robots",
            "6",
            "--steps",
            "150",
            "--clock",
            "realtime",
            "--tick-ms",
            "40",
        ],
    );
    run.frame_until(Duration::from_secs(60), |f| tick_of(f) > 20);
    assert_eq!(run.call("POST", "/api/control?do=pause").0, 200);
    let held = run.frame_until(Duration::from_secs(10), |f| f["paused"] == true);
    std::thread::sleep(Duration::from_millis(1200));
    assert_eq!(run.call("POST", "/api/control?do=step&ticks=3").0, 200);
    run.frame_until(Duration::from_secs(10), |f| {
        tick_of(f) == tick_of(&held) + 3
    });
    std::thread::sleep(Duration::from_millis(600));
    assert_eq!(run.call("POST", "/api/control?do=resume").0, 200);
    let status = wait_exit(&mut run.child, Duration::from_secs(60));
    assert!(status.success(), "{status}");
    let clock = &read_json(&out.join("transport.json"))["clock"];
    assert_eq!(clock["mode"], "realtime");
    // The pause (1.2 s) and the step's wait (0.6 s) are not overruns; a busy machine may still
    // start a tick a few ms late (a CI run saw one of 2.8 ms), never by a pause's length. With
    // the machine to itself and a 36 ms window, no command is late.
    let max_overrun_ms = clock["max_overrun_ms"].as_f64().unwrap();
    assert!(
        max_overrun_ms < 200.0,
        "a pause counted as an overrun: {clock}"
    );
    assert_eq!(clock["late_commands"], 0, "{clock}");
}

/// `--foxglove`: an independent client of Foxglove's WebSocket protocol (Python `websockets`,
/// rosbags decoding from the advertised schemas) subscribes to a robot's pose, the arena and
/// `/rosout` of a live process run, and gets the poses as the run goes; the run's results are
/// those of the same run without the view and the server.
#[test]
fn a_foxglove_client_follows_a_live_run_and_the_results_do_not_change() {
    let _machine = share_the_machine();
    let dir = temp_dir();
    let args = [
        "--robots",
        "12",
        "--steps",
        "6000",
        "--seed",
        "7",
        "--trajectory-every",
        "100",
    ];
    let watched_dir = dir.path().join("watched");
    let mut run = Watched::start(
        &watched_dir,
        &[&args[..], &["--foxglove", "127.0.0.1:0"]].concat(),
    );
    let ws = run.foxglove.clone().expect("a ws:// URL");
    let out = Command::new(pyenv::python())
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/pyenv/foxglove_live.py"))
        .args([ws.as_str(), "3", "15"])
        .output()
        .expect("python starts");
    assert!(
        out.status.success(),
        "the Foxglove client failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let seen: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(seen["server"], "cogswarm");
    let poses = seen["poses"].as_array().unwrap();
    assert!(poses.len() >= 15, "the poses came as the run went: {seen}");
    let stamps: Vec<u64> = poses
        .iter()
        .map(|p| p["stamp_ns"].as_u64().unwrap())
        .collect();
    assert!(
        stamps.windows(2).all(|w| w[0] < w[1]),
        "later and later: {stamps:?}"
    );
    for p in poses {
        assert_eq!(p["frame_id"], "arena");
        assert_eq!(p["log_time"], p["stamp_ns"], "{p}");
        let (x, y) = (p["x"].as_f64().unwrap(), p["y"].as_f64().unwrap());
        assert!(
            x.abs() <= 5.0 && y.abs() <= 5.0,
            "inside the paper's arena: {p}"
        );
    }
    assert!(
        seen["arena"].as_u64().unwrap() >= 1,
        "the arena came: {seen}"
    );
    assert!(
        seen["walls"].as_u64().unwrap() >= 4,
        "with its walls: {seen}"
    );
    let status = wait_exit(&mut run.child, Duration::from_secs(120));
    assert!(status.success(), "the watched run ends well: {status}");
    let plain = dir.path().join("plain");
    run_ok(&plain, &args);
    same_files(&watched_dir, &plain);
}
