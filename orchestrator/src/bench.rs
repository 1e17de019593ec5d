//! `cogswarm bench`: the speed and memory of both engines on the same scenario, measured on real
//! trials (the criterion benches in `robot-agent` and `world-server` time the brain step and the
//! world tick alone).
//!
//! Steady ticks/s are taken between the first and the last tick, so the start-up of the swarm
//! (spawning and joining N agents) is reported apart. Memory is read from /proc twice while a
//! process trial runs (half-way and near the end, so that reading it does not slow the run down):
//! the peak RSS of one agent and of the world (`VmHWM`), and the swarm's PSS (shared pages counted
//! once, split between the processes that map them) and RSS (shared pages counted in every
//! process).

use crate::trial::{run_trial, EngineKind, TrialError, TrialOptions};
use proto::Scenario;
use serde::Serialize;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// One measured configuration.
#[derive(Clone, Debug, Serialize)]
pub struct BenchRow {
    pub engine: String,
    pub robots: usize,
    pub steps: u64,
    /// From the start of the trial to its first tick (spawning and joining, for the process engine).
    pub startup_seconds: f64,
    /// Ticks per second between the first and the last tick.
    pub ticks_per_second: f64,
    pub wall_seconds: f64,
    /// Peak resident set of one robot-agent process (KiB), process engine only.
    pub agent_rss_kib: Option<u64>,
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
    agent_rss: u64,
    world_rss: u64,
    swarm_pss: u64,
    swarm_rss: u64,
}

fn status_kib(pid: &str, file: &str, key: &str) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/{file}")).ok()?;
    let line = text.lines().find(|l| l.starts_with(key))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn sample_memory(peaks: &Mutex<MemoryPeaks>) {
    let me = std::process::id().to_string();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return;
    };
    let (mut pss, mut rss) = (0, 0);
    let mut peaks = peaks.lock().expect("not poisoned");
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
        rss += status_kib(&pid, "status", "VmRSS:").unwrap_or(0);
        let process_rss = status_kib(&pid, "status", "VmHWM:").unwrap_or(0);
        pss += status_kib(&pid, "smaps_rollup", "Pss:").unwrap_or(0);
        match comm.trim() {
            "robot-agent" => peaks.agent_rss = peaks.agent_rss.max(process_rss),
            "world-server" => peaks.world_rss = peaks.world_rss.max(process_rss),
            _ => {}
        }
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
) -> Result<BenchRow, TrialError> {
    let mut scenario = scenario.clone();
    scenario.set_robot_count(robots);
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
    let options = TrialOptions {
        progress: Some(progress),
        ..TrialOptions::default()
    };
    let peaks = Arc::new(Mutex::new(MemoryPeaks::default()));
    let sampling = Arc::new(AtomicBool::new(engine == EngineKind::Process));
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
                    sample_memory(&peaks);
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
    let _ = sampler.join();
    output?;
    let (first, last) = *ticks.lock().expect("not poisoned");
    let startup = first.map_or(wall, |f| (f - started).as_secs_f64());
    let ticks_per_second = match (first, last) {
        (Some(f), Some(l)) if l > f => (steps - 1) as f64 / (l - f).as_secs_f64(),
        _ => steps as f64 / wall,
    };
    let peaks = peaks.lock().expect("not poisoned");
    let process = engine == EngineKind::Process;
    Ok(BenchRow {
        engine: engine.name().to_string(),
        robots,
        steps,
        startup_seconds: startup,
        ticks_per_second,
        wall_seconds: wall,
        agent_rss_kib: process.then_some(peaks.agent_rss),
        world_rss_kib: process.then_some(peaks.world_rss),
        swarm_pss_kib: process.then_some(peaks.swarm_pss),
        swarm_rss_kib: process.then_some(peaks.swarm_rss),
    })
}

/// The rows as a Markdown table.
pub fn markdown(rows: &[BenchRow]) -> String {
    let mib = |k: Option<u64>| k.map_or("-".to_string(), |k| format!("{:.1}", k as f64 / 1024.0));
    let mut out = String::from(
        "| engine | robots | ticks | start-up (s) | ticks/s | agent RSS (MiB) | world RSS (MiB) | swarm PSS (MiB) | swarm RSS (MiB) |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        out.push_str(&format!(
            "| {} | {} | {} | {} | {:.0} | {} | {} | {} | {} |\n",
            r.engine,
            r.robots,
            r.steps,
            // In-process, there is nothing to start.
            if r.engine == EngineKind::Inproc.name() {
                "-".to_string()
            } else {
                format!("{:.2}", r.startup_seconds)
            },
            r.ticks_per_second,
            mib(r.agent_rss_kib),
            mib(r.world_rss_kib),
            mib(r.swarm_pss_kib),
            mib(r.swarm_rss_kib),
        ));
    }
    out
}
