//! Fault injection: the `[faults]` section of a scenario, its expansion into a schedule, and the
//! fault state machine that both engines drive tick by tick, so that a faulty run is as
//! reproducible as a clean one and both engines give the same result.
//!
//! Semantics, in lockstep ticks (see `docs/faults.md`):
//! - **kill robot k at tick t**: at the start of tick t, before the perceptions of t, the agent of
//!   k is killed. Its body gets no command from tick t on. With `restart = "never"`, or once its
//!   `max_restarts` are used up, the body crashes at tick t (standing still, an obstacle). With
//!   `restart = "on-failure"` the body stays alive but idle for the down time of that restart
//!   (`backoff_ticks`, doubling with each restart of the robot); at the start of tick
//!   `t + down` a new agent starts from the robot's last checkpoint and drives the body again.
//! - **hang robot k at tick t for n ticks**: the agent is stopped (SIGSTOP) at the start of tick t.
//!   Every tick it does not answer is one missed deadline; the world does not wait for it. If the
//!   hang ends before `hang_ticks_to_crash` missed deadlines, the agent goes on (SIGCONT) at tick
//!   `t + n` with the brain it had; otherwise, at the start of tick `t + hang_ticks_to_crash`, it
//!   is declared hung, killed, and treated as a kill at that tick.
//! - **kill the world at tick t**: the world-server is killed at the start of tick t; the trial
//!   fails. A retry (attempt > 0) runs without this fault.
//! - **random kills** (`kill_rate = f`): `round(f * robots)` distinct robots, drawn from the
//!   `Stream::Faults` random stream, are each killed once at a tick uniform in `1..steps`.

use crate::seeds::{stream_seed, Stream};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// What happens to a robot whose agent died.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Its body crashes: it stands still for the rest of the run.
    #[default]
    Never,
    /// A new agent starts from the robot's last checkpoint after a back-off.
    OnFailure,
}

impl RestartPolicy {
    pub fn name(self) -> &'static str {
        match self {
            RestartPolicy::Never => "never",
            RestartPolicy::OnFailure => "on-failure",
        }
    }
}

/// Kill robot `robot`'s agent at the start of tick `tick`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KillAt {
    pub robot: u32,
    pub tick: u64,
}

/// Stop robot `robot`'s agent at the start of tick `tick` for `ticks` ticks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HangAt {
    pub robot: u32,
    pub tick: u64,
    pub ticks: u64,
}

impl KillAt {
    /// Parses `ROBOT@TICK`, e.g. `3@5000`.
    pub fn parse(text: &str) -> Result<KillAt, String> {
        let (robot, tick) = text
            .split_once('@')
            .ok_or_else(|| format!("expected ROBOT@TICK (e.g. 3@5000), got {text:?}"))?;
        Ok(KillAt {
            robot: parse_number(robot, "ROBOT", text)?,
            tick: parse_number(tick, "TICK", text)?,
        })
    }
}

impl HangAt {
    /// Parses `ROBOT@TICK:TICKS`, e.g. `3@5000:40`.
    pub fn parse(text: &str) -> Result<HangAt, String> {
        let bad = || format!("expected ROBOT@TICK:TICKS (e.g. 3@5000:40), got {text:?}");
        let (robot, rest) = text.split_once('@').ok_or_else(bad)?;
        let (tick, ticks) = rest.split_once(':').ok_or_else(bad)?;
        Ok(HangAt {
            robot: parse_number(robot, "ROBOT", text)?,
            tick: parse_number(tick, "TICK", text)?,
            ticks: parse_number(ticks, "TICKS", text)?,
        })
    }
}

fn parse_number<T: std::str::FromStr>(part: &str, what: &str, whole: &str) -> Result<T, String> {
    part.trim()
        .parse()
        .map_err(|_| format!("{what} must be a whole number, got {part:?} in {whole:?}"))
}

/// The `[faults]` section of a scenario. Empty by default: no fault, no restart.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FaultPlan {
    /// Scheduled kills (`[[faults.kill]]`, or `--kill ROBOT@TICK`).
    pub kill: Vec<KillAt>,
    /// Fraction of the robots killed once each at a random tick (0 to 1).
    pub kill_rate: f64,
    /// Scheduled hangs (`[[faults.hang]]`, or `--hang ROBOT@TICK:TICKS`).
    pub hang: Vec<HangAt>,
    /// Kill the world-server at the start of this tick: the trial fails.
    pub kill_world: Option<u64>,
    pub restart: RestartPolicy,
    /// Most restarts of one robot; past them its body crashes.
    pub max_restarts: u32,
    /// Down time of a robot's first restart (ticks); each further restart doubles it.
    pub backoff_ticks: u64,
    /// With restarts on, every agent checkpoints its brain every this many ticks.
    pub checkpoint_every: u64,
    /// An agent that misses this many command deadlines in a row is declared hung and killed.
    pub hang_ticks_to_crash: u32,
    /// Process engine: how long the world waits for a command before it checks the agent (ms).
    pub deadline_ms: u64,
    /// Process engine, the bound of admission: how long the world waits for every agent, the
    /// recorder and the supervisor before tick 0 (ms).
    #[serde(skip_serializing_if = "default_admission")]
    pub admission_timeout_ms: u64,
    /// Process engine: how long the world waits, its clock paused, for a restarted agent to
    /// join (ms); past it the restart fails and the body crashes.
    #[serde(skip_serializing_if = "default_rejoin")]
    pub rejoin_timeout_ms: u64,
    /// Process engine: how long the world waits for the supervisor (`cogswarm`) to answer a
    /// fault request (ms); past it the run fails.
    #[serde(skip_serializing_if = "default_supervisor")]
    pub supervisor_timeout_ms: u64,
    /// Process engine: how long a world that asked to be killed (`kill_world`) waits for it
    /// (ms); past it the run fails.
    #[serde(skip_serializing_if = "default_kill_world")]
    pub kill_world_timeout_ms: u64,
    /// Process engine, the recorder's back-pressure: how long the world waits for the recorder
    /// to make room for one more event (ms); past it the run fails.
    #[serde(skip_serializing_if = "default_recorder")]
    pub recorder_timeout_ms: u64,
    /// Process engine: how long the world stays, after the end, for the recorder to read
    /// everything (ms).
    #[serde(skip_serializing_if = "default_recorder_linger")]
    pub recorder_linger_ms: u64,
}

// A bound at its default is left out of `scenario.toml` and `faults.json` (unchanged files).
fn default_admission(ms: &u64) -> bool {
    WaitBound::ADMISSION.is_default(ms)
}

fn default_rejoin(ms: &u64) -> bool {
    WaitBound::REJOIN.is_default(ms)
}

fn default_supervisor(ms: &u64) -> bool {
    WaitBound::SUPERVISOR.is_default(ms)
}

fn default_kill_world(ms: &u64) -> bool {
    WaitBound::KILL_WORLD.is_default(ms)
}

fn default_recorder(ms: &u64) -> bool {
    WaitBound::RECORDER.is_default(ms)
}

fn default_recorder_linger(ms: &u64) -> bool {
    WaitBound::RECORDER_LINGER.is_default(ms)
}

/// One of the bounded waits of a process-engine run: its `[faults]` key, default and allowed
/// range (ms). Every wait the world makes is one of these (or `deadline_ms` times
/// `hang_ticks_to_crash`), and an expired one names its key and value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WaitBound {
    /// Its key in `[faults]`.
    pub key: &'static str,
    pub default_ms: u64,
    pub min_ms: u64,
    pub max_ms: u64,
}

impl WaitBound {
    pub const ADMISSION: WaitBound = WaitBound::new("admission_timeout_ms", 60_000, 3_600_000);
    pub const REJOIN: WaitBound = WaitBound::new("rejoin_timeout_ms", 60_000, 3_600_000);
    pub const SUPERVISOR: WaitBound = WaitBound::new("supervisor_timeout_ms", 30_000, 3_600_000);
    pub const KILL_WORLD: WaitBound = WaitBound::new("kill_world_timeout_ms", 10_000, 600_000);
    pub const RECORDER: WaitBound = WaitBound::new("recorder_timeout_ms", 60_000, 3_600_000);
    pub const RECORDER_LINGER: WaitBound = WaitBound {
        key: "recorder_linger_ms",
        default_ms: 3_000,
        min_ms: 0,
        max_ms: 600_000,
    };
    /// Every bound, in the order the world meets them.
    pub const ALL: [WaitBound; 6] = [
        WaitBound::ADMISSION,
        WaitBound::REJOIN,
        WaitBound::SUPERVISOR,
        WaitBound::KILL_WORLD,
        WaitBound::RECORDER,
        WaitBound::RECORDER_LINGER,
    ];

    const fn new(key: &'static str, default_ms: u64, max_ms: u64) -> WaitBound {
        WaitBound {
            key,
            default_ms,
            min_ms: 100,
            max_ms,
        }
    }

    /// Whether `ms` is this bound's default (then left out of `scenario.toml`).
    pub fn is_default(&self, ms: &u64) -> bool {
        *ms == self.default_ms
    }

    /// This bound's value in `plan`.
    pub fn of(&self, plan: &FaultPlan) -> u64 {
        match self.key {
            "admission_timeout_ms" => plan.admission_timeout_ms,
            "rejoin_timeout_ms" => plan.rejoin_timeout_ms,
            "supervisor_timeout_ms" => plan.supervisor_timeout_ms,
            "kill_world_timeout_ms" => plan.kill_world_timeout_ms,
            "recorder_timeout_ms" => plan.recorder_timeout_ms,
            _ => plan.recorder_linger_ms,
        }
    }

    /// This bound's value in `plan`, as a duration.
    pub fn duration(&self, plan: &FaultPlan) -> std::time::Duration {
        std::time::Duration::from_millis(self.of(plan))
    }

    /// How an expiry names the bound: `` `faults.supervisor_timeout_ms` = 30000 ``.
    pub fn describe(&self, ms: u64) -> String {
        format!("`faults.{}` = {ms}", self.key)
    }
}

impl Default for FaultPlan {
    fn default() -> Self {
        FaultPlan {
            kill: Vec::new(),
            kill_rate: 0.0,
            hang: Vec::new(),
            kill_world: None,
            restart: RestartPolicy::Never,
            max_restarts: 3,
            backoff_ticks: 50,
            checkpoint_every: 500,
            hang_ticks_to_crash: 3,
            deadline_ms: 2000,
            admission_timeout_ms: WaitBound::ADMISSION.default_ms,
            rejoin_timeout_ms: WaitBound::REJOIN.default_ms,
            supervisor_timeout_ms: WaitBound::SUPERVISOR.default_ms,
            kill_world_timeout_ms: WaitBound::KILL_WORLD.default_ms,
            recorder_timeout_ms: WaitBound::RECORDER.default_ms,
            recorder_linger_ms: WaitBound::RECORDER_LINGER.default_ms,
        }
    }
}

/// A `[faults]` value out of range: the key (below `faults.`) and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FaultPlanError {
    pub key: String,
    pub reason: String,
}

/// Largest `max_restarts`.
pub const MAX_RESTARTS: u32 = 1000;

/// Largest `hang_ticks_to_crash` (with the largest `deadline_ms`, 600 s, a hung agent is found
/// within about a week; below this bound a wait on it always ends).
pub const MAX_HANG_TICKS_TO_CRASH: u32 = 1000;

impl FaultPlan {
    /// Whether this is the default plan (it is then left out of `scenario.toml`).
    pub fn is_default(&self) -> bool {
        *self == FaultPlan::default()
    }

    /// Whether any fault is planned (restart settings alone plan none).
    pub fn injects_faults(&self) -> bool {
        !self.kill.is_empty()
            || self.kill_rate > 0.0
            || !self.hang.is_empty()
            || self.kill_world.is_some()
    }

    /// Whether agents checkpoint their brain (only useful when they may be restarted).
    pub fn checkpoints(&self) -> bool {
        self.restart == RestartPolicy::OnFailure
    }

    /// Down time of restart number `restart` (1-based) of a robot: `backoff_ticks * 2^(restart-1)`.
    pub fn down_ticks(&self, restart: u32) -> u64 {
        let doublings = restart.saturating_sub(1).min(40);
        self.backoff_ticks.saturating_mul(1u64 << doublings)
    }

    /// Checks every value against the population and the run length.
    pub fn validate(&self, robots: usize, steps: u64) -> Result<(), FaultPlanError> {
        let bad = |key: String, reason: String| Err(FaultPlanError { key, reason });
        for (i, k) in self.kill.iter().enumerate() {
            if k.robot as usize >= robots {
                return bad(
                    format!("kill[{i}].robot"),
                    format!("no robot {}: the robots are 0..{}", k.robot, robots),
                );
            }
            if k.tick >= steps {
                return bad(
                    format!("kill[{i}].tick"),
                    format!("tick {} is past the run's last tick {}", k.tick, steps - 1),
                );
            }
        }
        if !(0.0..=1.0).contains(&self.kill_rate) {
            return bad(
                "kill_rate".into(),
                format!("must lie in [0, 1], got {}", self.kill_rate),
            );
        }
        for (i, h) in self.hang.iter().enumerate() {
            if h.robot as usize >= robots {
                return bad(
                    format!("hang[{i}].robot"),
                    format!("no robot {}: the robots are 0..{}", h.robot, robots),
                );
            }
            if h.tick >= steps {
                return bad(
                    format!("hang[{i}].tick"),
                    format!("tick {} is past the run's last tick {}", h.tick, steps - 1),
                );
            }
            if h.ticks == 0 || h.ticks > steps {
                return bad(
                    format!("hang[{i}].ticks"),
                    format!("must lie in 1..={steps} (the run's steps), got {}", h.ticks),
                );
            }
        }
        if let Some(t) = self.kill_world {
            if t >= steps {
                return bad(
                    "kill_world".into(),
                    format!("tick {t} is past the run's last tick {}", steps - 1),
                );
            }
        }
        if self.max_restarts > MAX_RESTARTS {
            return bad(
                "max_restarts".into(),
                format!("at most {MAX_RESTARTS}, got {}", self.max_restarts),
            );
        }
        if self.backoff_ticks == 0 {
            return bad("backoff_ticks".into(), "must be at least 1".into());
        }
        if self.checkpoint_every == 0 {
            return bad("checkpoint_every".into(), "must be at least 1".into());
        }
        if !(1..=MAX_HANG_TICKS_TO_CRASH).contains(&self.hang_ticks_to_crash) {
            return bad(
                "hang_ticks_to_crash".into(),
                format!(
                    "must lie in 1..={MAX_HANG_TICKS_TO_CRASH}, got {}",
                    self.hang_ticks_to_crash
                ),
            );
        }
        if !(10..=600_000).contains(&self.deadline_ms) {
            return bad(
                "deadline_ms".into(),
                format!("must lie in 10..=600000, got {}", self.deadline_ms),
            );
        }
        for bound in WaitBound::ALL {
            let ms = bound.of(self);
            if !(bound.min_ms..=bound.max_ms).contains(&ms) {
                return bad(
                    bound.key.into(),
                    format!(
                        "a wait bound in milliseconds: must lie in {}..={}, got {ms}",
                        bound.min_ms, bound.max_ms
                    ),
                );
            }
        }
        Ok(())
    }

    /// The longest the world may stay silent on `events` between two events of a sound run: a
    /// restart's supervisor answer and rejoin, a hang's missed deadlines and the kill's answer,
    /// the wait to be killed, admission. The progress watchdog's default is derived from it.
    pub fn longest_silence(&self) -> std::time::Duration {
        let ms = |v: u64| std::time::Duration::from_millis(v);
        let deadlines = ms(self.deadline_ms) * (self.hang_ticks_to_crash + 1);
        let supervisor = ms(self.supervisor_timeout_ms);
        [
            ms(self.admission_timeout_ms),
            supervisor + ms(self.rejoin_timeout_ms),
            deadlines + supervisor + ms(self.deadline_ms),
            ms(self.kill_world_timeout_ms),
        ]
        .into_iter()
        .max()
        .unwrap_or_default()
    }

    /// The plan expanded into faults in the order they happen: by tick, then scheduled kills (in
    /// the plan's order), random kills (by robot id), hangs, and the world's kill last. Attempt
    /// `attempt > 0` (a retry) leaves out the world's kill.
    pub fn schedule(
        &self,
        seed: u64,
        trial: u64,
        robots: usize,
        steps: u64,
        attempt: u32,
    ) -> Vec<Fault> {
        let mut out: Vec<(u64, u8, u32, Fault)> = Vec::new();
        for k in &self.kill {
            out.push((
                k.tick,
                0,
                0,
                Fault::Kill {
                    robot: k.robot,
                    tick: k.tick,
                },
            ));
        }
        let victims = (self.kill_rate * robots as f64).round() as usize;
        if victims > 0 {
            let mut rng = ChaCha8Rng::from_seed(stream_seed(seed, trial, Stream::Faults));
            let mut ids: Vec<u32> = (0..robots as u32).collect();
            let mut chosen = Vec::with_capacity(victims);
            for i in 0..victims.min(robots) {
                let j = rng.random_range(i..robots);
                ids.swap(i, j);
                let tick = if steps > 1 {
                    rng.random_range(1..steps)
                } else {
                    0
                };
                chosen.push((ids[i], tick));
            }
            chosen.sort_unstable();
            for (robot, tick) in chosen {
                out.push((tick, 1, robot, Fault::Kill { robot, tick }));
            }
        }
        for h in &self.hang {
            out.push((
                h.tick,
                2,
                0,
                Fault::Hang {
                    robot: h.robot,
                    tick: h.tick,
                    ticks: h.ticks,
                },
            ));
        }
        if let (Some(tick), 0) = (self.kill_world, attempt) {
            out.push((tick, 3, 0, Fault::KillWorld { tick }));
        }
        // Stable: equal keys keep the plan's order.
        out.sort_by_key(|&(tick, class, robot, _)| (tick, class, robot));
        out.into_iter().map(|(_, _, _, f)| f).collect()
    }
}

/// One fault of the expanded schedule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Fault {
    Kill { robot: u32, tick: u64 },
    Hang { robot: u32, tick: u64, ticks: u64 },
    KillWorld { tick: u64 },
}

impl Fault {
    pub fn tick(&self) -> u64 {
        match *self {
            Fault::Kill { tick, .. } | Fault::Hang { tick, .. } | Fault::KillWorld { tick } => tick,
        }
    }
}

/// What an engine must do, at the start of a tick or when it lost an agent, in this order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum FaultAction {
    /// Kill the agent of `robot` (SIGKILL; it may be stopped) and make sure it is gone.
    KillAgent { robot: u32 },
    /// Stop the agent of `robot` (SIGSTOP).
    StopAgent { robot: u32 },
    /// Let the stopped agent of `robot` go on (SIGCONT).
    ResumeAgent { robot: u32 },
    /// The body of `robot` crashes now (`World::crash`).
    CrashBody { robot: u32 },
    /// Start a new agent for `robot` from its last checkpoint; the clock waits for its join.
    /// `record` indexes the [`FaultRecord`] of the restart, for the engine to complete.
    RestartAgent {
        robot: u32,
        restart: u32,
        record: usize,
    },
    /// Kill the world-server: the trial fails.
    KillWorld,
}

/// What kind of fault a record is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultKind {
    /// A scheduled or random kill.
    Kill,
    /// A scheduled hang.
    Hang,
    /// An agent that died on its own (found dead after a missed deadline).
    Crash,
    /// An agent that stopped answering on its own and was declared hung.
    Stall,
    /// A new agent took over a robot's body.
    Restart,
    /// The world-server was killed.
    KillWorld,
}

/// How a fault ended for its robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultOutcome {
    /// The body crashed for good.
    Crashed,
    /// The body is idle until `restart_at`, when a new agent takes it over.
    Down,
    /// A hang ended before it was detected: the agent went on.
    Resumed,
    /// The fault found its robot not running (already dead, down or hung): nothing was done.
    Skipped,
    /// A new agent drives the body again.
    Restarted,
    /// The restart was due but the body had starved meanwhile.
    RestartCancelled,
    /// The restarted agent never joined: the body crashed.
    RestartFailed,
    /// The world-server was killed: the trial failed.
    WorldKilled,
    /// The run ended while the agent was still stopped.
    Unresolved,
}

/// The checkpoint a restarted agent started from.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct CheckpointRecord {
    /// The tick the checkpointed brain was about to step.
    pub tick: u64,
    pub place_cells: u32,
    pub transition_cells: u32,
}

/// Wall-clock figures of a fault (process engine only; never compared between runs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FaultWallClock {
    /// From the fault (the kill, or the start of the wait for the command) until the world had
    /// confirmed it (agent's node seen gone, or hang declared) (ms).
    pub detection_ms: Option<f64>,
    /// For a restart: from the request until the new agent joined (ms).
    pub rejoin_ms: Option<f64>,
}

/// One fault and how it ended, as written to `faults.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FaultRecord {
    pub kind: FaultKind,
    pub robot: Option<u32>,
    /// The tick the fault hit: the kill, the start of the hang, the first missed command.
    pub tick: u64,
    /// The tick the world declared it (for hangs and crashes: after the missed deadlines).
    pub detected_at: Option<u64>,
    pub outcome: FaultOutcome,
    /// For `down`: the tick the new agent takes over.
    pub restart_at: Option<u64>,
    /// For `down` and `restarted`: which restart of this robot (1-based).
    pub restart: Option<u32>,
    /// For `restarted`: the checkpoint it started from (`None`: no checkpoint, an empty map).
    pub checkpoint: Option<CheckpointRecord>,
    /// For `restarted`: why a checkpoint present was refused (the agent then starts empty).
    pub checkpoint_error: Option<String>,
    /// For `restarted`: the place cells of the brain after its first tick back.
    pub place_cells_after: Option<u32>,
    /// Process engine only.
    pub wall: Option<FaultWallClock>,
}

impl FaultRecord {
    fn new(kind: FaultKind, robot: Option<u32>, tick: u64, outcome: FaultOutcome) -> FaultRecord {
        FaultRecord {
            kind,
            robot,
            tick,
            detected_at: None,
            outcome,
            restart_at: None,
            restart: None,
            checkpoint: None,
            checkpoint_error: None,
            place_cells_after: None,
            wall: None,
        }
    }
}

/// Where a robot's agent stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AgentStatus {
    /// Steps every tick.
    Running,
    /// Stopped at `since`, to go on at `until` unless declared hung first.
    Hung { since: u64, until: u64 },
    /// No agent; a new one takes the body over at `restart_at`.
    Down { restart_at: u64 },
    /// No agent and none to come.
    Gone,
}

/// The faults due at the start of one tick: actions to apply in order, and records of what was
/// decided (an action's `record` points into them).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TickFaults {
    pub actions: Vec<FaultAction>,
    pub records: Vec<FaultRecord>,
}

/// The fault state of a run: the schedule still ahead and every robot's agent status.
#[derive(Clone, Debug)]
pub struct FaultState {
    plan: FaultPlan,
    schedule: Vec<Fault>,
    next: usize,
    status: Vec<AgentStatus>,
    restarts: Vec<u32>,
    /// The earliest tick at which `begin_tick` has something to do.
    next_due: u64,
}

impl FaultState {
    /// The fault state of attempt `attempt` of a trial of `robots` robots for `steps` ticks.
    pub fn new(
        plan: &FaultPlan,
        seed: u64,
        trial: u64,
        robots: usize,
        steps: u64,
        attempt: u32,
    ) -> FaultState {
        let schedule = plan.schedule(seed, trial, robots, steps, attempt);
        let mut state = FaultState {
            plan: plan.clone(),
            schedule,
            next: 0,
            status: vec![AgentStatus::Running; robots],
            restarts: vec![0; robots],
            next_due: 0,
        };
        state.update_due();
        state
    }

    /// The expanded schedule.
    pub fn schedule(&self) -> &[Fault] {
        &self.schedule
    }

    pub fn plan(&self) -> &FaultPlan {
        &self.plan
    }

    /// Whether the world expects a command from `robot` this tick (its agent runs).
    #[inline]
    pub fn expects(&self, robot: usize) -> bool {
        matches!(self.status[robot], AgentStatus::Running)
    }

    pub fn status(&self, robot: usize) -> AgentStatus {
        self.status[robot]
    }

    /// Restarts of `robot` so far.
    pub fn restarts(&self, robot: usize) -> u32 {
        self.restarts[robot]
    }

    /// Whether `begin_tick(tick)` has anything to do (cheap: call it every tick).
    #[inline]
    pub fn due(&self, tick: u64) -> bool {
        tick >= self.next_due
    }

    /// Whether the run may need a supervisor that kills and starts agents.
    pub fn needs_supervisor(&self) -> bool {
        !self.schedule.is_empty() || self.plan.restart == RestartPolicy::OnFailure
    }

    fn update_due(&mut self) {
        let h = u64::from(self.plan.hang_ticks_to_crash);
        let mut due = self.schedule.get(self.next).map_or(u64::MAX, Fault::tick);
        for s in &self.status {
            match *s {
                AgentStatus::Down { restart_at } => due = due.min(restart_at),
                AgentStatus::Hung { since, until } => due = due.min(until.min(since + h)),
                AgentStatus::Running | AgentStatus::Gone => {}
            }
        }
        self.next_due = due;
    }

    /// The agent of `robot` is gone at `tick`: down until its restart, or gone with its body
    /// crashed. Pushes the actions and completes `record`.
    fn lose(&mut self, robot: u32, tick: u64, record: &mut FaultRecord, out: &mut TickFaults) {
        let r = robot as usize;
        if self.plan.restart == RestartPolicy::OnFailure
            && self.restarts[r] < self.plan.max_restarts
        {
            self.restarts[r] += 1;
            let restart_at = tick.saturating_add(self.plan.down_ticks(self.restarts[r]));
            self.status[r] = AgentStatus::Down { restart_at };
            record.outcome = FaultOutcome::Down;
            record.restart_at = Some(restart_at);
            record.restart = Some(self.restarts[r]);
        } else {
            self.status[r] = AgentStatus::Gone;
            record.outcome = FaultOutcome::Crashed;
            out.actions.push(FaultAction::CrashBody { robot });
        }
    }

    /// The faults due at the start of `tick`. `alive(robot)` tells whether a body still lives.
    /// Restarts first, then hangs that end or are declared, then the faults scheduled at `tick`.
    pub fn begin_tick(&mut self, tick: u64, alive: impl Fn(u32) -> bool) -> TickFaults {
        let mut out = TickFaults::default();
        if !self.due(tick) {
            return out;
        }
        let h = u64::from(self.plan.hang_ticks_to_crash);
        for robot in 0..self.status.len() as u32 {
            let r = robot as usize;
            match self.status[r] {
                AgentStatus::Down { restart_at } if restart_at <= tick => {
                    if alive(robot) {
                        self.status[r] = AgentStatus::Running;
                        let mut record = FaultRecord::new(
                            FaultKind::Restart,
                            Some(robot),
                            tick,
                            FaultOutcome::Restarted,
                        );
                        record.restart = Some(self.restarts[r]);
                        out.actions.push(FaultAction::RestartAgent {
                            robot,
                            restart: self.restarts[r],
                            record: out.records.len(),
                        });
                        out.records.push(record);
                    } else {
                        self.status[r] = AgentStatus::Gone;
                        let mut record = FaultRecord::new(
                            FaultKind::Restart,
                            Some(robot),
                            tick,
                            FaultOutcome::RestartCancelled,
                        );
                        record.restart = Some(self.restarts[r]);
                        out.records.push(record);
                    }
                }
                AgentStatus::Hung { since, until } if since + h <= tick || until <= tick => {
                    let mut record = FaultRecord::new(
                        FaultKind::Hang,
                        Some(robot),
                        since,
                        FaultOutcome::Resumed,
                    );
                    if !alive(robot) {
                        // It starved while stopped: nothing left to drive.
                        out.actions.push(FaultAction::KillAgent { robot });
                        self.status[r] = AgentStatus::Gone;
                        record.outcome = FaultOutcome::Skipped;
                    } else if since + h <= tick {
                        // Missed `hang_ticks_to_crash` deadlines: hung, killed.
                        record.detected_at = Some(tick);
                        out.actions.push(FaultAction::KillAgent { robot });
                        self.lose(robot, tick, &mut record, &mut out);
                    } else {
                        out.actions.push(FaultAction::ResumeAgent { robot });
                        self.status[r] = AgentStatus::Running;
                    }
                    out.records.push(record);
                }
                _ => {}
            }
        }
        while let Some(&fault) = self.schedule.get(self.next) {
            if fault.tick() > tick {
                break;
            }
            self.next += 1;
            match fault {
                Fault::Kill { robot, .. } => {
                    let r = robot as usize;
                    let mut record =
                        FaultRecord::new(FaultKind::Kill, Some(robot), tick, FaultOutcome::Skipped);
                    let running = matches!(
                        self.status[r],
                        AgentStatus::Running | AgentStatus::Hung { .. }
                    );
                    if running && alive(robot) {
                        record.detected_at = Some(tick);
                        out.actions.push(FaultAction::KillAgent { robot });
                        self.lose(robot, tick, &mut record, &mut out);
                    }
                    out.records.push(record);
                }
                Fault::Hang { robot, ticks, .. } => {
                    let r = robot as usize;
                    if self.status[r] == AgentStatus::Running && alive(robot) {
                        out.actions.push(FaultAction::StopAgent { robot });
                        self.status[r] = AgentStatus::Hung {
                            since: tick,
                            until: tick.saturating_add(ticks),
                        };
                    } else {
                        out.records.push(FaultRecord::new(
                            FaultKind::Hang,
                            Some(robot),
                            tick,
                            FaultOutcome::Skipped,
                        ));
                    }
                }
                Fault::KillWorld { .. } => {
                    let mut record = FaultRecord::new(
                        FaultKind::KillWorld,
                        None,
                        tick,
                        FaultOutcome::WorldKilled,
                    );
                    record.detected_at = Some(tick);
                    out.records.push(record);
                    out.actions.push(FaultAction::KillWorld);
                }
            }
        }
        self.update_due();
        out
    }

    /// The process engine found the agent of `robot` dead (`stalled`: declared hung) while
    /// waiting for its command of `tick`; the body got no command this tick. The caller kills a
    /// stalled agent itself before applying the returned actions.
    pub fn lost(&mut self, robot: u32, tick: u64, stalled: bool) -> TickFaults {
        let mut out = TickFaults::default();
        let kind = if stalled {
            FaultKind::Stall
        } else {
            FaultKind::Crash
        };
        let mut record = FaultRecord::new(kind, Some(robot), tick, FaultOutcome::Crashed);
        record.detected_at = Some(tick);
        self.lose(robot, tick, &mut record, &mut out);
        out.records.push(record);
        self.update_due();
        out
    }

    /// The records of faults still open when the run ends (hangs not yet over).
    pub fn finish(&mut self) -> Vec<FaultRecord> {
        let mut out = Vec::new();
        for (robot, status) in self.status.iter().enumerate() {
            if let AgentStatus::Hung { since, .. } = *status {
                out.push(FaultRecord::new(
                    FaultKind::Hang,
                    Some(robot as u32),
                    since,
                    FaultOutcome::Unresolved,
                ));
            }
        }
        out
    }

    /// A restarted agent never joined: its body crashes at `tick`.
    pub fn restart_failed(&mut self, robot: u32, record: &mut FaultRecord) -> FaultAction {
        self.status[robot as usize] = AgentStatus::Gone;
        record.outcome = FaultOutcome::RestartFailed;
        self.update_due();
        FaultAction::CrashBody { robot }
    }
}

/// The tick whose checkpoint the brain of a robot writes after stepping `tick`, if any: a brain
/// checkpoints after stepping tick `t` when `t + 1` is a multiple of `every`, labelled `t + 1`.
#[inline]
pub fn checkpoint_after(tick: u64, every: u64) -> Option<u64> {
    let next = tick + 1;
    (every > 0 && next.is_multiple_of(every)).then_some(next)
}

/// A robot whose agent was given up during a tick's exchange (by the world process's hub or an
/// engine's exchange), for the fault state to decide what it means.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LostAgent {
    pub robot: u32,
    /// Alive but silent past the hang bound (then already killed); otherwise its agent died.
    pub stalled: bool,
    /// When, after the tick's perceptions went out, it was given up (ms of wall-clock time).
    pub detection_ms: f64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn plan() -> FaultPlan {
        FaultPlan::default()
    }

    #[test]
    fn flags_parse_and_bad_ones_say_what_is_expected() {
        assert_eq!(
            KillAt::parse("3@5000"),
            Ok(KillAt {
                robot: 3,
                tick: 5000
            })
        );
        assert_eq!(
            HangAt::parse("2@10:40"),
            Ok(HangAt {
                robot: 2,
                tick: 10,
                ticks: 40
            })
        );
        for bad in ["", "3", "3@", "@4", "x@1", "3@-1", "3@1.5"] {
            assert!(KillAt::parse(bad).is_err(), "{bad:?}");
        }
        assert!(HangAt::parse("2@10")
            .unwrap_err()
            .contains("ROBOT@TICK:TICKS"));
    }

    #[test]
    fn values_are_checked_naming_the_key() {
        let mut p = plan();
        p.kill.push(KillAt { robot: 9, tick: 1 });
        assert_eq!(p.validate(5, 100).unwrap_err().key, "kill[0].robot");
        p.kill[0] = KillAt {
            robot: 1,
            tick: 100,
        };
        assert_eq!(p.validate(5, 100).unwrap_err().key, "kill[0].tick");
        let mut p = plan();
        p.kill_rate = 1.5;
        assert_eq!(p.validate(5, 100).unwrap_err().key, "kill_rate");
        let mut p = plan();
        p.hang.push(HangAt {
            robot: 0,
            tick: 1,
            ticks: 0,
        });
        assert_eq!(p.validate(5, 100).unwrap_err().key, "hang[0].ticks");
        let mut p = plan();
        p.kill_world = Some(100);
        assert_eq!(p.validate(5, 100).unwrap_err().key, "kill_world");
        assert!(plan().validate(5, 100).is_ok());
    }

    #[test]
    fn every_wait_bound_is_validated_naming_its_key_and_range() {
        for bound in WaitBound::ALL {
            assert_eq!(bound.of(&plan()), bound.default_ms, "{}", bound.key);
            let below = bound.min_ms.checked_sub(1);
            for bad in below.into_iter().chain([bound.max_ms + 1]) {
                let p: FaultPlan =
                    toml::from_str(&format!("{} = {bad}\n", bound.key)).expect("a plan");
                assert_eq!(bound.of(&p), bad);
                let e = p.validate(5, 100).unwrap_err();
                assert_eq!(e.key, bound.key);
                let range = format!("{}..={}", bound.min_ms, bound.max_ms);
                assert!(
                    e.reason.contains(&range) && e.reason.contains(&format!("got {bad}")),
                    "{}: {}",
                    e.key,
                    e.reason
                );
            }
        }
        // Defaults are left out of the plan as written; a bound set is kept.
        let written = toml::to_string(&plan()).unwrap();
        assert!(!written.contains("timeout_ms"), "{written}");
        let mut p = plan();
        p.supervisor_timeout_ms = 500;
        let written = toml::to_string(&p).unwrap();
        assert!(written.contains("supervisor_timeout_ms = 500"), "{written}");
        let back: FaultPlan = toml::from_str(&written).unwrap();
        assert_eq!(back, p);
        assert_eq!(
            WaitBound::SUPERVISOR.describe(500),
            "`faults.supervisor_timeout_ms` = 500"
        );
    }

    #[test]
    fn the_longest_silence_covers_every_wait_between_two_events() {
        let p = plan();
        // Defaults: a supervisor's answer (30 s) and a restarted agent's join (60 s).
        assert_eq!(p.longest_silence(), std::time::Duration::from_secs(90));
        let mut p = plan();
        p.deadline_ms = 100_000;
        p.hang_ticks_to_crash = 2;
        // Three deadlines, the kill's answer, the wait to see the agent gone.
        assert_eq!(
            p.longest_silence(),
            std::time::Duration::from_secs(300 + 30 + 100)
        );
    }

    #[test]
    fn random_kills_are_seeded_distinct_and_in_range() {
        let mut p = plan();
        p.kill_rate = 0.1;
        let a = p.schedule(7, 0, 60, 1000, 0);
        assert_eq!(a, p.schedule(7, 0, 60, 1000, 0));
        assert_ne!(a, p.schedule(8, 0, 60, 1000, 0));
        assert_eq!(a.len(), 6);
        let mut robots: Vec<u32> = a
            .iter()
            .map(|f| match *f {
                Fault::Kill { robot, tick } => {
                    assert!((1..1000).contains(&tick));
                    robot
                }
                _ => panic!("only kills"),
            })
            .collect();
        assert!(a.windows(2).all(|w| w[0].tick() <= w[1].tick()));
        robots.sort_unstable();
        robots.dedup();
        assert_eq!(robots.len(), 6);
    }

    #[test]
    fn the_world_kill_is_left_out_of_a_retry() {
        let mut p = plan();
        p.kill_world = Some(5);
        assert_eq!(
            p.schedule(1, 0, 3, 10, 0),
            vec![Fault::KillWorld { tick: 5 }]
        );
        assert!(p.schedule(1, 0, 3, 10, 1).is_empty());
    }

    #[test]
    fn a_kill_without_restarts_crashes_the_body_at_its_tick() {
        let mut p = plan();
        p.kill.push(KillAt { robot: 1, tick: 4 });
        let mut s = FaultState::new(&p, 1, 0, 3, 10, 0);
        for t in 0..4 {
            assert!(s.begin_tick(t, |_| true).actions.is_empty());
        }
        let f = s.begin_tick(4, |_| true);
        assert_eq!(
            f.actions,
            vec![
                FaultAction::KillAgent { robot: 1 },
                FaultAction::CrashBody { robot: 1 }
            ]
        );
        assert_eq!(f.records[0].outcome, FaultOutcome::Crashed);
        assert!(!s.expects(1) && s.expects(0));
        assert!(!s.due(5));
    }

    #[test]
    fn restarts_back_off_and_run_out() {
        let mut p = plan();
        p.restart = RestartPolicy::OnFailure;
        p.max_restarts = 2;
        p.backoff_ticks = 10;
        p.kill = vec![
            KillAt { robot: 0, tick: 1 },
            KillAt { robot: 0, tick: 20 },
            KillAt { robot: 0, tick: 60 },
        ];
        let mut s = FaultState::new(&p, 1, 0, 1, 100, 0);
        let mut log = Vec::new();
        for t in 0..100 {
            let f = s.begin_tick(t, |_| true);
            for a in f.actions {
                log.push((t, a));
            }
        }
        assert_eq!(
            log,
            vec![
                (1, FaultAction::KillAgent { robot: 0 }),
                (
                    11,
                    FaultAction::RestartAgent {
                        robot: 0,
                        restart: 1,
                        record: 0
                    }
                ),
                (20, FaultAction::KillAgent { robot: 0 }),
                (
                    40,
                    FaultAction::RestartAgent {
                        robot: 0,
                        restart: 2,
                        record: 0
                    }
                ),
                (60, FaultAction::KillAgent { robot: 0 }),
                (60, FaultAction::CrashBody { robot: 0 }),
            ]
        );
        assert_eq!(s.restarts(0), 2);
    }

    #[test]
    fn a_short_hang_resumes_and_a_long_one_is_declared_and_killed() {
        let mut p = plan();
        p.hang_ticks_to_crash = 3;
        p.hang = vec![
            HangAt {
                robot: 0,
                tick: 5,
                ticks: 2,
            },
            HangAt {
                robot: 1,
                tick: 5,
                ticks: 50,
            },
        ];
        let mut s = FaultState::new(&p, 1, 0, 2, 100, 0);
        let mut log = Vec::new();
        for t in 0..20 {
            let f = s.begin_tick(t, |_| true);
            for a in f.actions {
                log.push((t, a));
            }
            if (5..7).contains(&t) {
                assert!(!s.expects(0));
            }
        }
        assert_eq!(
            log,
            vec![
                (5, FaultAction::StopAgent { robot: 0 }),
                (5, FaultAction::StopAgent { robot: 1 }),
                (7, FaultAction::ResumeAgent { robot: 0 }),
                (8, FaultAction::KillAgent { robot: 1 }),
                (8, FaultAction::CrashBody { robot: 1 }),
            ]
        );
    }

    #[test]
    fn checkpoints_fall_on_multiples() {
        assert_eq!(checkpoint_after(99, 100), Some(100));
        assert_eq!(checkpoint_after(100, 100), None);
        assert_eq!(checkpoint_after(0, 1), Some(1));
    }

    proptest! {
        /// No flag text makes a parser panic.
        #[test]
        fn parsing_any_flag_never_panics(text in ".{0,40}") {
            let _ = KillAt::parse(&text);
            let _ = HangAt::parse(&text);
        }

        /// Whatever the plan, the state machine keeps its invariants: a robot is expected only
        /// while its agent runs, restarts never exceed the cap.
        #[test]
        fn random_plans_keep_the_invariants(
            kills in proptest::collection::vec((0u32..4, 0u64..200), 0..8),
            hangs in proptest::collection::vec((0u32..4, 0u64..200, 1u64..20), 0..4),
            restart in any::<bool>(),
            max_restarts in 0u32..4,
        ) {
            let mut p = plan();
            p.kill = kills.into_iter().map(|(robot, tick)| KillAt { robot, tick }).collect();
            p.hang = hangs.into_iter().map(|(robot, tick, ticks)| HangAt { robot, tick, ticks }).collect();
            p.restart = if restart { RestartPolicy::OnFailure } else { RestartPolicy::Never };
            p.max_restarts = max_restarts;
            p.backoff_ticks = 5;
            let mut s = FaultState::new(&p, 3, 0, 4, 200, 0);
            for t in 0..200 {
                let _ = s.begin_tick(t, |_| true);
                for r in 0..4 {
                    prop_assert!(s.restarts(r) <= max_restarts);
                    prop_assert_eq!(s.expects(r), s.status(r) == AgentStatus::Running);
                }
            }
        }
    }
}
