//! `cogswarm bench`: the speed and memory of both engines on the same scenario, measured on real
//! trials (the criterion benches in `robot-agent` and `world-server` time the brain step and the
//! world tick alone).
//!
//! Steady ticks/s are taken between the first and the last tick, so the start-up of the swarm
//! (spawning and joining N agents) is reported apart. Memory is read from /proc twice while a
//! process trial runs (half-way and near the end, so that reading it does not slow the run down):
//! the peak RSS of one agent and of the world (`VmHWM`), and the swarm's PSS (shared pages counted
//! once, split between the processes that map them) and RSS (shared pages counted in every
//! process), and the mean RSS of one agent (`VmRSS`, the swarm's agents' sum over their count).
//!
//! The socket peer (`sockets`) is measured the same way; its world runs in this process, which is
//! counted as its world (with the recorder and this bench in it). With both `process` and
//! `sockets` measured, [`peer_rows`] sets them side by side at each size (medians over rounds).

use crate::engine::run_trial;
use crate::trial::{EngineKind, TrialError, TrialOptions};
use proto::Scenario;
use serde::Serialize;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How the arena follows the population in a benchmark.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Density {
    /// The scenario's arena at every population (more robots: more crowded).
    #[default]
    Arena,
    /// The scenario's own density (for `paper`: 60 robots per 100 m^2): the arena's width and
    /// height, the walls, the goals' centres, the listed landmarks and the landmark ring's radius
    /// scaled by sqrt(N / N0), N0 the scenario's population. Goal radii, body and sensing ranges
    /// stay as they are.
    Paper,
}

impl Density {
    pub fn name(self) -> &'static str {
        match self {
            Density::Arena => "arena",
            Density::Paper => "paper",
        }
    }
}

/// `scenario` with `robots` robots, its geometry scaled as `density` says.
pub fn scaled(scenario: &Scenario, robots: usize, density: Density) -> Scenario {
    let mut s = scenario.clone();
    let own = scenario.robot_count();
    s.set_robot_count(robots);
    if density == Density::Paper && own > 0 {
        let k = (robots as f64 / own as f64).sqrt();
        s.arena.width *= k;
        s.arena.height *= k;
        for w in &mut s.arena.walls {
            for v in w.iter_mut() {
                *v *= k;
            }
        }
        for l in &mut s.arena.landmarks {
            l[0] *= k;
            l[1] *= k;
        }
        if let Some(ring) = &mut s.arena.landmark_ring {
            ring.radius *= k;
        }
        for g in &mut s.goals {
            g.x *= k;
            g.y *= k;
        }
    }
    s
}

/// One measured configuration.
#[derive(Clone, Debug, Serialize)]
pub struct BenchRow {
    pub engine: String,
    pub robots: usize,
    pub steps: u64,
    /// How the arena followed the population (`arena`: the scenario's; `paper`: scaled).
    pub density: Density,
    /// The arena's width and height as measured (m).
    pub arena: [f64; 2],
    /// Threads of the in-process engine's pool (rayon), in-process only.
    pub threads: Option<usize>,
    /// The machine: `std::thread::available_parallelism` and the first `model name` of
    /// /proc/cpuinfo (None where there is none).
    pub cpus: usize,
    pub cpu_model: Option<String>,
    /// ticks_per_second * robots.
    pub robot_ticks_per_second: f64,
    /// Wall-clock nanoseconds per robot-tick in the steady ticks (1e9 / robot_ticks_per_second).
    pub ns_per_robot_tick: f64,
    /// From the start of the trial to its first tick (spawning and joining, for the process engine).
    pub startup_seconds: f64,
    /// Ticks per second between the first and the last tick.
    pub ticks_per_second: f64,
    pub wall_seconds: f64,
    /// Which round of the bench this row is (0-based; `--rounds`).
    pub round: usize,
    /// The live view was served, with one viewer taking its frames (`--view`).
    pub view: bool,
    /// Peak resident set of one robot-agent process (KiB), process engines only.
    pub agent_rss_kib: Option<u64>,
    /// Mean resident set of the agent processes while the run ticks (KiB; the largest of the
    /// samples), process engines only.
    pub agent_rss_mean_kib: Option<u64>,
    /// Peak resident set of the world-server process (KiB), process engine only.
    pub world_rss_kib: Option<u64>,
    /// Peak proportional set size of the whole swarm (KiB), process engine only.
    pub swarm_pss_kib: Option<u64>,
    /// Peak sum of resident sets of the whole swarm (KiB), process engine only.
    pub swarm_rss_kib: Option<u64>,
}

/// When memory is sampled, as fractions of the trial's ticks.
const MEMORY_SAMPLES_AT: [f64; 2] = [0.5, 0.9];

/// Peak memory of the processes started by this process, sampled from /proc.
#[derive(Default)]
struct MemoryPeaks {
    /// How many samples were taken (none when the run ended before the first).
    samples: u32,
    agent_rss: u64,
    agent_rss_mean: u64,
    world_rss: u64,
    swarm_pss: u64,
    swarm_rss: u64,
}

fn status_kib(pid: &str, file: &str, key: &str) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/{file}")).ok()?;
    let line = text.lines().find(|l| l.starts_with(key))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn sample_memory(peaks: &Mutex<MemoryPeaks>, world_here: bool) {
    let me = std::process::id().to_string();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return;
    };
    let (mut pss, mut rss) = (0, 0);
    let (mut agents, mut agents_rss) = (0u64, 0u64);
    let mut peaks = peaks.lock().expect("not poisoned");
    peaks.samples += 1;
    if world_here {
        // The socket peer's world is this process.
        rss += status_kib(&me, "status", "VmRSS:").unwrap_or(0);
        pss += status_kib(&me, "smaps_rollup", "Pss:").unwrap_or(0);
        let own = status_kib(&me, "status", "VmHWM:").unwrap_or(0);
        peaks.world_rss = peaks.world_rss.max(own);
    }
    for entry in entries.flatten() {
        let pid = entry.file_name().to_string_lossy().into_owned();
        if !pid.bytes().all(|b| b.is_ascii_digit()) {
            continue;
        }
        let Ok(stat) = std::fs::read_to_string(entry.path().join("stat")) else {
            continue;
        };
        // The parent pid is the 2nd field after the command name in parentheses.
        let parent = stat
            .rsplit(')')
            .next()
            .and_then(|rest| rest.split_whitespace().nth(1));
        if parent != Some(me.as_str()) {
            continue;
        }
        let comm = std::fs::read_to_string(entry.path().join("comm")).unwrap_or_default();
        let now_rss = status_kib(&pid, "status", "VmRSS:").unwrap_or(0);
        rss += now_rss;
        let process_rss = status_kib(&pid, "status", "VmHWM:").unwrap_or(0);
        pss += status_kib(&pid, "smaps_rollup", "Pss:").unwrap_or(0);
        match comm.trim() {
            "robot-agent" => {
                peaks.agent_rss = peaks.agent_rss.max(process_rss);
                agents += 1;
                agents_rss += now_rss;
            }
            "world-server" => peaks.world_rss = peaks.world_rss.max(process_rss),
            _ => {}
        }
    }
    if let Some(mean) = agents_rss.checked_div(agents) {
        peaks.agent_rss_mean = peaks.agent_rss_mean.max(mean);
    }
    peaks.swarm_pss = peaks.swarm_pss.max(pss);
    peaks.swarm_rss = peaks.swarm_rss.max(rss);
}

/// Runs one trial of `scenario` with `robots` robots for `steps` ticks and measures it.
pub fn measure(
    scenario: &Scenario,
    engine: EngineKind,
    robots: usize,
    steps: u64,
    density: Density,
    round: usize,
    view: bool,
) -> Result<BenchRow, TrialError> {
    let mut scenario = scaled(scenario, robots, density);
    scenario.steps = steps;
    let ticks: Arc<Mutex<(Option<Instant>, Option<Instant>)>> = Arc::new(Mutex::new((None, None)));
    let done = Arc::new(AtomicU64::new(0));
    let progress = {
        let ticks = ticks.clone();
        let done = done.clone();
        Box::new(move |ticks_done: u64| {
            let mut t = ticks.lock().expect("not poisoned");
            let now = Instant::now();
            if ticks_done == 1 {
                t.0 = Some(now);
            }
            t.1 = Some(now);
            done.store(ticks_done, Ordering::Relaxed);
        })
    };
    let plan = view
        .then(|| {
            let args = crate::live::ViewArgs {
                view: true,
                view_addr: "127.0.0.1:0".parse().expect("a valid address"),
                view_rate: 20,
                foxglove: None,
            };
            args.plan()
        })
        .transpose()
        .map_err(|e| TrialError::Engine(format!("the bench's view: {e:#}")))?
        .flatten();
    let options = TrialOptions {
        progress: Some(progress),
        view: plan.clone(),
        ..TrialOptions::default()
    };
    let viewing = Arc::new(AtomicBool::new(true));
    let viewer = plan.map(|plan| {
        let viewing = viewing.clone();
        std::thread::spawn(move || crate::live::follow(&plan, &viewing))
    });
    let peaks = Arc::new(Mutex::new(MemoryPeaks::default()));
    let process = engine != EngineKind::Inproc;
    let world_here = engine == EngineKind::Sockets;
    let sampling = Arc::new(AtomicBool::new(process));
    let sampler = {
        let peaks = peaks.clone();
        let sampling = sampling.clone();
        std::thread::spawn(move || {
            // Reading smaps_rollup walks the page tables of every process of the swarm: done
            // all along, it would slow down the run it measures. Memory is flat once the swarm
            // runs, so it is sampled twice, half-way and near the end of the ticks.
            // At least one tick done: the swarm is up.
            let mut at = MEMORY_SAMPLES_AT
                .iter()
                .map(|f| ((f * steps as f64) as u64).max(1));
            let mut next = at.next();
            while let Some(tick) = next {
                if !sampling.load(Ordering::Relaxed) {
                    break;
                }
                if done.load(Ordering::Relaxed) >= tick {
                    sample_memory(&peaks, world_here);
                    next = at.next();
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        })
    };
    let started = Instant::now();
    let output = run_trial(&scenario, engine, &options);
    let wall = started.elapsed().as_secs_f64();
    sampling.store(false, Ordering::Relaxed);
    viewing.store(false, Ordering::Relaxed);
    let _ = sampler.join();
    let frames = viewer.map(|v| v.join().unwrap_or(0));
    if let Some(frames) = frames {
        tracing::info!(frames, "the bench's viewer took frames");
        if frames == 0 {
            return Err(TrialError::Engine(
                "the bench's viewer took no frame of the live view".into(),
            ));
        }
    }
    output?;
    let (first, last) = *ticks.lock().expect("not poisoned");
    let startup = first.map_or(wall, |f| (f - started).as_secs_f64());
    let ticks_per_second = match (first, last) {
        (Some(f), Some(l)) if l > f => (steps - 1) as f64 / (l - f).as_secs_f64(),
        _ => steps as f64 / wall,
    };
    let peaks = peaks.lock().expect("not poisoned");
    // A run too short for the sampler to see it has no memory figures (rather than zeros).
    let memory = process && peaks.samples > 0;
    let robot_ticks_per_second = ticks_per_second * robots as f64;
    Ok(BenchRow {
        engine: engine.name().to_string(),
        robots,
        steps,
        density,
        arena: [scenario.arena.width, scenario.arena.height],
        threads: (!process).then(rayon::current_num_threads),
        cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
        cpu_model: cpu_model(),
        robot_ticks_per_second,
        ns_per_robot_tick: 1e9 / robot_ticks_per_second,
        startup_seconds: startup,
        ticks_per_second,
        wall_seconds: wall,
        round,
        view,
        // A sample that saw no agent (a run shorter than the sampler) measured none.
        agent_rss_kib: (memory && peaks.agent_rss > 0).then_some(peaks.agent_rss),
        agent_rss_mean_kib: (memory && peaks.agent_rss > 0).then_some(peaks.agent_rss_mean),
        world_rss_kib: memory.then_some(peaks.world_rss),
        swarm_pss_kib: memory.then_some(peaks.swarm_pss),
        swarm_rss_kib: memory.then_some(peaks.swarm_rss),
    })
}

/// The first `model name` of /proc/cpuinfo.
fn cpu_model() -> Option<String> {
    let info = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    info.lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split_once(':'))
        .map(|(_, v)| v.trim().to_string())
}

/// The rows as a Markdown table.
pub fn markdown(rows: &[BenchRow]) -> String {
    let mib = |k: Option<u64>| k.map_or("-".to_string(), |k| format!("{:.1}", k as f64 / 1024.0));
    let mut out = String::from(
        "| engine | robots | density | arena (m) | ticks | start-up (s) | ticks/s | robot-ticks/s | ns/robot-tick | agent RSS peak (MiB) | agent RSS mean (MiB) | world RSS (MiB) | swarm PSS (MiB) | swarm RSS (MiB) |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        out.push_str(&format!(
            "| {} | {} | {} | {:.1} x {:.1} | {} | {} | {:.0} | {:.0} | {:.0} | {} | {} | {} | {} | {} |\n",
            r.engine,
            r.robots,
            r.density.name(),
            r.arena[0],
            r.arena[1],
            r.steps,
            // In-process, there is nothing to start.
            if r.engine == EngineKind::Inproc.name() {
                "-".to_string()
            } else {
                format!("{:.2}", r.startup_seconds)
            },
            r.ticks_per_second,
            r.robot_ticks_per_second,
            r.ns_per_robot_tick,
            mib(r.agent_rss_kib),
            mib(r.agent_rss_mean_kib),
            mib(r.world_rss_kib),
            mib(r.swarm_pss_kib),
            mib(r.swarm_rss_kib),
        ));
    }
    out
}

/// iceoryx2 (the process engine) and the socket peer at one size: medians over the rounds.
#[derive(Clone, Debug, Serialize)]
pub struct PeerRow {
    pub robots: usize,
    pub rounds: usize,
    pub iceoryx2_ticks_per_second: f64,
    pub sockets_ticks_per_second: f64,
    /// iceoryx2's steady ticks/s over the sockets' (> 1: iceoryx2 is faster).
    pub ratio: f64,
    pub iceoryx2_startup_seconds: f64,
    pub sockets_startup_seconds: f64,
    /// Mean RSS of one agent (KiB).
    pub iceoryx2_agent_rss_kib: Option<u64>,
    pub sockets_agent_rss_kib: Option<u64>,
    /// The swarm's RSS and PSS (KiB): world and agents.
    pub iceoryx2_swarm_rss_kib: Option<u64>,
    pub sockets_swarm_rss_kib: Option<u64>,
    pub iceoryx2_swarm_pss_kib: Option<u64>,
    pub sockets_swarm_pss_kib: Option<u64>,
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => values[n / 2],
        _ => (values[n / 2 - 1] + values[n / 2]) / 2.0,
    }
}

/// The process engine beside the socket peer at every size both were measured at.
pub fn peer_rows(rows: &[BenchRow]) -> Vec<PeerRow> {
    let mut sizes: Vec<usize> = rows.iter().map(|r| r.robots).collect();
    sizes.dedup();
    sizes
        .into_iter()
        .filter_map(|robots| {
            let of = |engine: EngineKind| -> Vec<&BenchRow> {
                rows.iter()
                    .filter(|r| r.robots == robots && r.engine == engine.name() && !r.view)
                    .collect()
            };
            let (ice, sock) = (of(EngineKind::Process), of(EngineKind::Sockets));
            if ice.is_empty() || sock.is_empty() {
                return None;
            }
            let med = |rs: &[&BenchRow], f: &dyn Fn(&BenchRow) -> f64| {
                median(rs.iter().map(|r| f(r)).collect())
            };
            let kib = |rs: &[&BenchRow], f: &dyn Fn(&BenchRow) -> Option<u64>| {
                let v: Vec<f64> = rs.iter().filter_map(|r| f(r)).map(|k| k as f64).collect();
                (!v.is_empty()).then(|| median(v) as u64)
            };
            let tps = |r: &BenchRow| r.ticks_per_second;
            let up = |r: &BenchRow| r.startup_seconds;
            let ice_tps = med(&ice, &tps);
            let sock_tps = med(&sock, &tps);
            Some(PeerRow {
                robots,
                rounds: ice.len().min(sock.len()),
                iceoryx2_ticks_per_second: ice_tps,
                sockets_ticks_per_second: sock_tps,
                ratio: ice_tps / sock_tps,
                iceoryx2_startup_seconds: med(&ice, &up),
                sockets_startup_seconds: med(&sock, &up),
                iceoryx2_agent_rss_kib: kib(&ice, &|r| r.agent_rss_mean_kib),
                sockets_agent_rss_kib: kib(&sock, &|r| r.agent_rss_mean_kib),
                iceoryx2_swarm_rss_kib: kib(&ice, &|r| r.swarm_rss_kib),
                sockets_swarm_rss_kib: kib(&sock, &|r| r.swarm_rss_kib),
                iceoryx2_swarm_pss_kib: kib(&ice, &|r| r.swarm_pss_kib),
                sockets_swarm_pss_kib: kib(&sock, &|r| r.swarm_pss_kib),
            })
        })
        .collect()
}

/// The peer rows as a Markdown table.
pub fn peer_markdown(rows: &[PeerRow]) -> String {
    let mib = |k: Option<u64>| k.map_or("-".to_string(), |k| format!("{:.1}", k as f64 / 1024.0));
    let mut out = String::from(
        "| robots | rounds | iceoryx2 ticks/s | sockets ticks/s | iceoryx2 : sockets | start-up iceoryx2 (s) | start-up sockets (s) | agent RSS iceoryx2 / sockets (MiB) | swarm RSS iceoryx2 / sockets (MiB) | swarm PSS iceoryx2 / sockets (MiB) |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        out.push_str(&format!(
            "| {} | {} | {:.0} | {:.0} | {:.2} | {:.2} | {:.2} | {} / {} | {} / {} | {} / {} |\n",
            r.robots,
            r.rounds,
            r.iceoryx2_ticks_per_second,
            r.sockets_ticks_per_second,
            r.ratio,
            r.iceoryx2_startup_seconds,
            r.sockets_startup_seconds,
            mib(r.iceoryx2_agent_rss_kib),
            mib(r.sockets_agent_rss_kib),
            mib(r.iceoryx2_swarm_rss_kib),
            mib(r.sockets_swarm_rss_kib),
            mib(r.iceoryx2_swarm_pss_kib),
            mib(r.sockets_swarm_pss_kib),
        ));
    }
    out
}

/// One engine at one size with the live view off and on (one viewer): medians over rounds.
#[derive(Clone, Debug, Serialize)]
pub struct ViewRow {
    pub engine: String,
    pub robots: usize,
    pub rounds: usize,
    pub off_ticks_per_second: f64,
    pub on_ticks_per_second: f64,
    /// on : off (1: the view costs nothing).
    pub ratio: f64,
}

/// Every engine and size measured both with the view and without, side by side.
pub fn view_rows(rows: &[BenchRow]) -> Vec<ViewRow> {
    let mut keys: Vec<(String, usize)> =
        rows.iter().map(|r| (r.engine.clone(), r.robots)).collect();
    keys.dedup();
    keys.sort();
    keys.dedup();
    keys.into_iter()
        .filter_map(|(engine, robots)| {
            let tps = |view: bool| -> Vec<f64> {
                rows.iter()
                    .filter(|r| r.engine == engine && r.robots == robots && r.view == view)
                    .map(|r| r.ticks_per_second)
                    .collect()
            };
            let (off, on) = (tps(false), tps(true));
            if off.is_empty() || on.is_empty() {
                return None;
            }
            let rounds = off.len().min(on.len());
            let (off, on) = (median(off), median(on));
            Some(ViewRow {
                engine,
                robots,
                rounds,
                off_ticks_per_second: off,
                on_ticks_per_second: on,
                ratio: on / off,
            })
        })
        .collect()
}

/// The view rows as a Markdown table.
pub fn view_markdown(rows: &[ViewRow]) -> String {
    let mut out = String::from(
        "| engine | robots | rounds | view off ticks/s | view on ticks/s | on : off |\n|---|---|---|---|---|---|\n",
    );
    for r in rows {
        out.push_str(&format!(
            "| {} | {} | {} | {:.0} | {:.0} | {:.3} |\n",
            r.engine, r.robots, r.rounds, r.off_ticks_per_second, r.on_ticks_per_second, r.ratio
        ));
    }
    out
}

/// How long the floor's leader waits for its followers: to answer the start line (all of them
/// spawned and their doorbell opened) and then each tick.
const FLOOR_WITHIN: Duration = Duration::from_secs(60);

/// One measurement of the lockstep's floor (`cogswarm bench --floor`, [`link::floor`]): `robots`
/// processes that only answer the doorbell, `steps` ticks after the start line.
#[derive(Clone, Debug, Serialize)]
pub struct FloorRow {
    pub robots: usize,
    pub steps: u64,
    pub round: usize,
    pub cpus: usize,
    pub cpu_model: Option<String>,
    /// From the leader's creating the doorbell to every follower's answering the start line.
    pub startup_seconds: f64,
    pub ticks_per_second: f64,
    /// Wall-clock nanoseconds per process and tick (1e9 / (ticks_per_second * robots)), to be
    /// read beside the engines' `ns_per_robot_tick`.
    pub ns_per_robot_tick: f64,
}

/// The floor could not be measured.
#[derive(Debug, thiserror::Error)]
pub enum FloorMeasureError {
    #[error(transparent)]
    Floor(#[from] link::floor::FloorError),
    #[error(transparent)]
    Executable(#[from] crate::trial::ProcessError),
    #[error("cannot start floor follower {index}: {source}")]
    Spawn {
        index: usize,
        source: std::io::Error,
    },
    #[error("floor follower {index} failed ({status})")]
    Follower {
        index: usize,
        status: std::process::ExitStatus,
    },
    #[error("cannot wait for floor follower {index}: {source}")]
    Wait {
        index: usize,
        source: std::io::Error,
    },
}

/// The floor's follower processes, killed and reaped when dropped (both harmless on one that
/// ended and was reaped already).
struct Followers(Vec<std::process::Child>);

impl Followers {
    /// The first follower that ended, with its exit status, if one did.
    fn first_gone(&mut self) -> Option<String> {
        self.0
            .iter_mut()
            .enumerate()
            .find_map(|(index, child)| match child.try_wait() {
                Ok(Some(status)) => Some(format!("floor follower {index} exited ({status})")),
                Ok(None) => None,
                Err(e) => Some(format!("floor follower {index}: {e}")),
            })
    }
}

impl Drop for Followers {
    fn drop(&mut self) {
        for child in &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Measures the lockstep's floor at `robots` processes over `steps` ticks: spawns `robots`
/// followers (`cogswarm floor-agent`), waits for their answers to the start line, and times the
/// ticks after it. The followers share this process's group (a terminal's Ctrl-C reaches them)
/// and die with it; a floor run killed before its end leaves its doorbell in /dev/shm, which
/// `cogswarm clean` removes.
pub fn measure_floor(
    robots: usize,
    steps: u64,
    round: usize,
) -> Result<FloorRow, FloorMeasureError> {
    use link::process::{PARENT_ENV, RUN_ID_ENV};
    let exe = crate::children::executable()?;
    let run_id = crate::children::new_run_id();
    let leader = link::floor::FloorLeader::create(&run_id, robots)?;
    let mut followers = Followers(Vec::with_capacity(robots));
    for index in 0..robots {
        let child = std::process::Command::new(&exe)
            .arg("floor-agent")
            .arg("--ticks")
            .arg(steps.to_string())
            .env(RUN_ID_ENV, &run_id)
            .env(PARENT_ENV, std::process::id().to_string())
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .spawn()
            .map_err(|source| FloorMeasureError::Spawn { index, source })?;
        followers.0.push(child);
    }
    let times = leader.run(steps, FLOOR_WITHIN, || followers.first_gone())?;
    // Each answered the last tick and leaves: a failure now is its own (the guard reaps the rest).
    for (index, child) in followers.0.iter_mut().enumerate() {
        let status = child
            .wait()
            .map_err(|source| FloorMeasureError::Wait { index, source })?;
        if !status.success() {
            return Err(FloorMeasureError::Follower { index, status });
        }
    }
    let ticks_per_second = steps as f64 / times.ticks.as_secs_f64();
    Ok(FloorRow {
        robots,
        steps,
        round,
        cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
        cpu_model: cpu_model(),
        startup_seconds: times.start_line.as_secs_f64(),
        ticks_per_second,
        ns_per_robot_tick: 1e9 / (ticks_per_second * robots as f64),
    })
}

/// The floor's rows as a Markdown table, each beside the process engine's median ticks/s at its
/// size when `rows` measured it.
pub fn floor_markdown(floor: &[FloorRow], rows: &[BenchRow]) -> String {
    let mut out = String::from(
        "| robots | round | floor ticks/s | floor ns/robot-tick | start-up (s) | process engine ticks/s (median) | process : floor |\n|---|---|---|---|---|---|---|\n",
    );
    for f in floor {
        let process: Vec<f64> = rows
            .iter()
            .filter(|r| r.engine == EngineKind::Process.name() && r.robots == f.robots)
            .map(|r| r.ticks_per_second)
            .collect();
        let (process, ratio) = if process.is_empty() {
            ("-".to_string(), "-".to_string())
        } else {
            let p = median(process);
            (format!("{p:.0}"), format!("{:.2}", p / f.ticks_per_second))
        };
        out.push_str(&format!(
            "| {} | {} | {:.0} | {:.0} | {:.2} | {process} | {ratio} |\n",
            f.robots, f.round, f.ticks_per_second, f.ns_per_robot_tick, f.startup_seconds
        ));
    }
    out
}
