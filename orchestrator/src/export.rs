//! `cogswarm export RUN_DIR --mcap FILE`: a run as ROS 2 messages that Foxglove and `ros2 bag`
//! open (docs/export.md lists the topics).
//!
//! This module owns two things:
//!
//! - [`RunChannels`]: the run's topics on a Foxglove SDK [`Context`] (the robots' poses, modes
//!   and discovered goal types, the arena as a scene, the run's events on `/rosout`), each a
//!   ROS 2 message in CDR written by `robot_bridge::msgs` (the project's one CDR codec) under a
//!   `ros2msg` schema from `robot_bridge::ros2msg`. Whatever sink the context has receives them:
//!   the MCAP writer here, and equally a Foxglove WebSocket server started on the same context
//!   (`cogswarm run --foxglove`, to come) for a live view;
//! - [`export_mcap`]: feeding them from a finished run directory, read only through
//!   `cogswarm_analysis::readers::RunDir`, into an MCAP file written atomically.
//!
//! Time is the run's own: tick t is at t x `clock.tick_ms` milliseconds after the epoch (100 ms
//! by default), in every message's log time and every header's stamp. A run directory records no
//! essential variables (energies), so none are exported.

use cogswarm_analysis::readers::{ReadError, RunDir};
use cogswarm_analysis::run_dir::{write_file, Summary, WriteError, TRAJECTORIES_FILE};
use foxglove::{Context, FoxgloveError, McapWriteOptions, PartialMetadata, RawChannel, Schema};
use proto::faults::FaultRecord;
use proto::{Mode, Scenario};
use robot_bridge::msgs::{
    CdrMessage, ColorRgba, Header, Log, Marker, MarkerArray, Pose, PoseStamped, Quaternion,
    StringMsg, Time, UInt32, Vector3,
};
use robot_bridge::ros2msg::RosType;
use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The frame every pose and marker is in: the arena's, x and y in metres, origin at its centre.
pub const FRAME_ID: &str = "arena";
/// The `name` of every `/rosout` message.
pub const LOG_NAME: &str = "cogswarm";
/// The topic of the arena (walls, goals, landmarks): one `MarkerArray` at time 0.
pub const ARENA_TOPIC: &str = "/arena";
/// The topic of every live robot at each sample, coloured by mode: one `MarkerArray` per sample.
pub const ROBOTS_TOPIC: &str = "/robots";
/// The topic of the run's events.
pub const ROSOUT_TOPIC: &str = "/rosout";

/// Robot `id`'s pose topic (`geometry_msgs/msg/PoseStamped`).
pub fn pose_topic(id: u32) -> String {
    format!("/robot_{id}/pose")
}

/// Robot `id`'s mode topic (`std_msgs/msg/String`: exploring, planning or imitating).
pub fn mode_topic(id: u32) -> String {
    format!("/robot_{id}/mode")
}

/// Robot `id`'s topic of discovered goal types (`std_msgs/msg/UInt32`).
pub fn discovered_topic(id: u32) -> String {
    format!("/robot_{id}/discovered")
}

/// Why a run could not be exported or a message not logged.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error(
        "{}: missing: the run kept no trajectories (run it with --trajectory-every N)",
        path.display()
    )]
    NoTrajectories { path: PathBuf },
    #[error("{}: {reason}", path.display())]
    BadTrajectories { path: PathBuf, reason: String },
    #[error("robot {id} is not one of the run's {robots} robots")]
    UnknownRobot { id: u32, robots: usize },
    #[error("tick {tick} of {tick_ms} ms is later than a ROS time can say (2^31 s)")]
    TimeOverflow { tick: u64, tick_ms: u64 },
    #[error("no ros2msg definition of {0}")]
    NoDefinition(&'static str),
    #[error("foxglove: {0}")]
    Foxglove(#[from] FoxgloveError),
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// One robot at one sample: what `trajectories.csv` keeps, and what a live run knows each tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RobotSample {
    pub id: u32,
    pub x: f64,
    pub y: f64,
    /// Radians, about z, from the x axis.
    pub heading: f64,
    pub mode: Mode,
    /// How many goal types the robot has discovered so far.
    pub discovered: u32,
}

/// How grave an event is (the `level` of its `rcl_interfaces/msg/Log`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EventLevel {
    Info,
    Warn,
    Error,
}

impl EventLevel {
    fn ros(self) -> u8 {
        match self {
            EventLevel::Info => Log::INFO,
            EventLevel::Warn => Log::WARN,
            EventLevel::Error => Log::ERROR,
        }
    }
}

/// The run's clock: tick t is t x `tick_ms` ms.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct TimeBase {
    tick_ms: u64,
}

impl TimeBase {
    /// Nanoseconds since the epoch of `tick`, and the same as a ROS stamp.
    fn at(self, tick: u64) -> Result<(u64, Time), ExportError> {
        let overflow = ExportError::TimeOverflow {
            tick,
            tick_ms: self.tick_ms,
        };
        let nanos = tick
            .checked_mul(self.tick_ms)
            .and_then(|ms| ms.checked_mul(1_000_000));
        match nanos {
            Some(n) if n / 1_000_000_000 <= i32::MAX as u64 => Ok((n, Time::from_nanos(n))),
            _ => Err(overflow),
        }
    }
}

fn channel<T: RosType>(ctx: &Arc<Context>, topic: &str) -> Result<Arc<RawChannel>, ExportError> {
    let definition = T::definition().ok_or(ExportError::NoDefinition(T::TYPE_NAME))?;
    let schema = Schema::new(T::TYPE_NAME, "ros2msg", definition.into_bytes());
    Ok(ctx
        .channel_builder(topic)
        .message_encoding("cdr")
        .schema(schema)
        .build_raw()?)
}

struct RobotChannels {
    pose: Arc<RawChannel>,
    mode: Arc<RawChannel>,
    discovered: Arc<RawChannel>,
}

/// The run's channels on a Foxglove context, and the one encoding of what goes on them.
///
/// Every `log_*` call stamps its messages with the tick's time and hands them to every sink of
/// the context (an MCAP writer, a WebSocket server's clients). A sink added later does not get
/// what was logged before it: a live server should log the scene again when a client subscribes.
pub struct RunChannels {
    time: TimeBase,
    robot_radius: f64,
    arena: Arc<RawChannel>,
    robots_markers: Arc<RawChannel>,
    rosout: Arc<RawChannel>,
    robots: Vec<RobotChannels>,
}

/// Colours of the replay page (orchestrator/analysis/assets/replay.html): modes, goal types.
const MODE_RGB: [u32; 3] = [0x969696, 0x1f77b4, 0xe66e00];
const GOAL_RGB: [u32; 6] = [0x2ca02c, 0xd62728, 0x1f77b4, 0xbcbd22, 0x9467bd, 0x17becf];
const LANDMARK_RGB: u32 = 0x783c00;
const WALL_RGB: u32 = 0x333333;

fn rgb(hex: u32, a: f32) -> ColorRgba {
    let c = |shift: u32| ((hex >> shift) & 0xff) as f32 / 255.0;
    ColorRgba {
        r: c(16),
        g: c(8),
        b: c(0),
        a,
    }
}

fn point(x: f64, y: f64, z: f64) -> Vector3 {
    Vector3 { x, y, z }
}

fn at_point(x: f64, y: f64, z: f64) -> Pose {
    Pose {
        position: point(x, y, z),
        orientation: Quaternion::from_yaw(0.0),
    }
}

impl RunChannels {
    /// Creates the channels of a run of `scenario` on `ctx`: the scene, `/rosout`, `/robots`,
    /// and each robot's pose, mode and discovered topics.
    pub fn new(ctx: &Arc<Context>, scenario: &Scenario) -> Result<RunChannels, ExportError> {
        let robots = (0..scenario.robot_count() as u32)
            .map(|id| {
                Ok(RobotChannels {
                    pose: channel::<PoseStamped>(ctx, &pose_topic(id))?,
                    mode: channel::<StringMsg>(ctx, &mode_topic(id))?,
                    discovered: channel::<UInt32>(ctx, &discovered_topic(id))?,
                })
            })
            .collect::<Result<Vec<_>, ExportError>>()?;
        Ok(RunChannels {
            time: TimeBase {
                tick_ms: scenario.clock.tick_ms,
            },
            robot_radius: scenario.body.radius,
            arena: channel::<MarkerArray>(ctx, ARENA_TOPIC)?,
            robots_markers: channel::<MarkerArray>(ctx, ROBOTS_TOPIC)?,
            rosout: channel::<Log>(ctx, ROSOUT_TOPIC)?,
            robots,
        })
    }

    fn header(stamp: Time) -> Header {
        Header {
            stamp,
            frame_id: FRAME_ID.to_string(),
        }
    }

    fn log(channel: &RawChannel, nanos: u64, msg: &impl CdrMessage) {
        channel.log_with_meta(&msg.to_cdr(), PartialMetadata::with_log_time(nanos));
    }

    /// The arena at time 0 on `/arena`: the outer box and inner walls as one `LINE_LIST`, each
    /// goal as a `CYLINDER` of its radius in its type's colour with a text label, each landmark
    /// as a `SPHERE`.
    pub fn log_scene(&self, scenario: &Scenario) -> Result<(), ExportError> {
        let (nanos, stamp) = self.time.at(0)?;
        Self::log(&self.arena, nanos, &scene(scenario, stamp));
        Ok(())
    }

    /// The robots sampled at `tick`: each one's pose, mode and discovered count on its own
    /// topics, and all of them, coloured by mode, on `/robots`.
    pub fn log_robots(&self, tick: u64, samples: &[RobotSample]) -> Result<(), ExportError> {
        let (nanos, stamp) = self.time.at(tick)?;
        let mut points = Vec::with_capacity(samples.len());
        let mut colors = Vec::with_capacity(samples.len());
        for s in samples {
            let Some(ch) = self.robots.get(s.id as usize) else {
                return Err(ExportError::UnknownRobot {
                    id: s.id,
                    robots: self.robots.len(),
                });
            };
            let pose = PoseStamped {
                header: Self::header(stamp),
                pose: Pose {
                    position: point(s.x, s.y, 0.0),
                    orientation: Quaternion::from_yaw(s.heading),
                },
            };
            Self::log(&ch.pose, nanos, &pose);
            let mode = StringMsg {
                data: s.mode.name().to_string(),
            };
            Self::log(&ch.mode, nanos, &mode);
            Self::log(&ch.discovered, nanos, &UInt32 { data: s.discovered });
            points.push(point(s.x, s.y, self.robot_radius));
            colors.push(rgb(MODE_RGB[s.mode.to_byte().min(2) as usize], 1.0));
        }
        let d = 2.0 * self.robot_radius;
        let marker = Marker {
            header: Self::header(stamp),
            ns: "robots".into(),
            kind: Marker::SPHERE_LIST,
            action: Marker::ADD,
            pose: at_point(0.0, 0.0, 0.0),
            scale: point(d, d, d),
            color: rgb(MODE_RGB[0], 1.0),
            points,
            colors,
            ..Marker::default()
        };
        Self::log(
            &self.robots_markers,
            nanos,
            &MarkerArray {
                markers: vec![marker],
            },
        );
        Ok(())
    }

    /// An event of the run at `tick` on `/rosout`.
    pub fn log_event(&self, tick: u64, level: EventLevel, text: &str) -> Result<(), ExportError> {
        let (nanos, stamp) = self.time.at(tick)?;
        let log = Log {
            stamp,
            level: level.ros(),
            name: LOG_NAME.into(),
            msg: text.into(),
            ..Log::default()
        };
        Self::log(&self.rosout, nanos, &log);
        Ok(())
    }
}

/// The arena of `scenario` as markers (see [`RunChannels::log_scene`]).
fn scene(scenario: &Scenario, stamp: Time) -> MarkerArray {
    let header = RunChannels::header(stamp);
    let (hw, hh) = (scenario.arena.width / 2.0, scenario.arena.height / 2.0);
    let mut segments = vec![
        [-hw, -hh, hw, -hh],
        [hw, -hh, hw, hh],
        [hw, hh, -hw, hh],
        [-hw, hh, -hw, -hh],
    ];
    segments.extend(scenario.arena.walls.iter().copied());
    let mut markers = vec![Marker {
        header: header.clone(),
        ns: "walls".into(),
        id: 0,
        kind: Marker::LINE_LIST,
        action: Marker::ADD,
        pose: at_point(0.0, 0.0, 0.0),
        scale: point(0.05, 0.0, 0.0),
        color: rgb(WALL_RGB, 1.0),
        points: segments
            .iter()
            .flat_map(|[x1, y1, x2, y2]| [point(*x1, *y1, 0.0), point(*x2, *y2, 0.0)])
            .collect(),
        ..Marker::default()
    }];
    for (i, g) in scenario.goals.iter().enumerate() {
        let colour = GOAL_RGB[(g.goal_type.saturating_sub(1) as usize) % GOAL_RGB.len()];
        markers.push(Marker {
            header: header.clone(),
            ns: "goals".into(),
            id: i as i32,
            kind: Marker::CYLINDER,
            action: Marker::ADD,
            pose: at_point(g.x, g.y, 0.01),
            scale: point(2.0 * g.radius, 2.0 * g.radius, 0.02),
            color: rgb(colour, 0.6),
            ..Marker::default()
        });
        markers.push(Marker {
            header: header.clone(),
            ns: "goal_labels".into(),
            id: i as i32,
            kind: Marker::TEXT_VIEW_FACING,
            action: Marker::ADD,
            pose: at_point(g.x, g.y, 0.3),
            scale: point(0.0, 0.0, 0.3),
            color: rgb(colour, 1.0),
            text: format!("goal type {}", g.goal_type),
            ..Marker::default()
        });
    }
    for (i, [x, y]) in scenario.landmark_positions().into_iter().enumerate() {
        markers.push(Marker {
            header: header.clone(),
            ns: "landmarks".into(),
            id: i as i32,
            kind: Marker::SPHERE,
            action: Marker::ADD,
            pose: at_point(x, y, 0.1),
            scale: point(0.2, 0.2, 0.2),
            color: rgb(LANDMARK_RGB, 1.0),
            ..Marker::default()
        });
    }
    MarkerArray { markers }
}

/// A serde enum's name as written in the run's files (`kill`, `restart-failed`, ...).
fn serde_name(v: &impl serde::Serialize) -> String {
    match serde_json::to_value(v) {
        Ok(serde_json::Value::String(s)) => s,
        _ => "?".into(),
    }
}

fn fault_text(f: &FaultRecord) -> String {
    let mut text = format!("fault: {}", serde_name(&f.kind));
    if let Some(r) = f.robot {
        text.push_str(&format!(" of robot {r}"));
    }
    text.push_str(&format!(" at tick {}: {}", f.tick, serde_name(&f.outcome)));
    if let Some(t) = f.detected_at {
        text.push_str(&format!(", detected at tick {t}"));
    }
    if let Some(t) = f.restart_at {
        text.push_str(&format!(", restart at tick {t}"));
    }
    text
}

/// The run's events in tick order: its start, every fault, every death, its end.
fn run_events(
    summary: &Summary,
    scenario: &Scenario,
    faults: &[FaultRecord],
    last_tick: u64,
) -> Vec<(u64, EventLevel, String)> {
    let mut events = vec![(
        0,
        EventLevel::Info,
        format!(
            "run start: scenario {}, seed {}, trial {}, {} robots, {} ticks of {} ms, imitation {}, engine {}",
            summary.scenario,
            summary.seed,
            summary.trial,
            summary.robots,
            summary.steps,
            scenario.clock.tick_ms,
            if summary.imitation { "on" } else { "off" },
            summary.engine
        ),
    )];
    for f in faults {
        events.push((f.tick, EventLevel::Warn, fault_text(f)));
    }
    for r in &summary.robots_detail {
        if let Some(t) = r.died_at {
            let level = if r.fate == "crashed" {
                EventLevel::Error
            } else {
                EventLevel::Warn
            };
            events.push((
                t,
                level,
                format!("robot {} ({}) {} at tick {t}", r.id, r.kind, r.fate),
            ));
        }
    }
    let outcome = format!(
        "{} of {} survived ({} starved, {} crashed), {} discovered every goal type",
        summary.survivors,
        summary.robots,
        summary.starved,
        summary.crashed,
        summary.all_goals_discovered
    );
    events.push(if summary.complete {
        (
            summary.steps,
            EventLevel::Info,
            format!("run end at tick {}: {outcome}", summary.steps),
        )
    } else {
        (
            last_tick,
            EventLevel::Warn,
            format!("run end: incomplete (interrupted; see failure.json): {outcome}"),
        )
    });
    // Stable: at one tick, the order above (start, faults, deaths, end).
    events.sort_by_key(|e| e.0);
    events
}

/// What an export wrote.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ExportStats {
    /// Samples of `trajectories.csv` (one pose, mode and discovered message each).
    pub samples: usize,
    /// Ticks sampled (one `/robots` message each).
    pub ticks: usize,
    /// `/rosout` messages.
    pub events: usize,
}

/// Writes the run directory `run` as the MCAP file `out`: the scene, every sample of
/// `trajectories.csv` and the run's events through [`RunChannels`]. The file is built in memory
/// and written atomically (a temporary file beside `out`, renamed onto it): `out` is the whole
/// export or is left as it was.
pub fn export_mcap(run: &Path, out: &Path) -> Result<ExportStats, ExportError> {
    let dir = RunDir::new(run);
    let summary = dir.summary()?;
    let scenario = dir.scenario()?;
    let csv = dir.path().join(TRAJECTORIES_FILE);
    let rows = dir
        .trajectories()?
        .ok_or_else(|| ExportError::NoTrajectories { path: csv.clone() })?;
    let faults = dir.faults()?.unwrap_or_default();
    let bad = |reason: String| ExportError::BadTrajectories {
        path: csv.clone(),
        reason,
    };
    for (i, pair) in rows.windows(2).enumerate() {
        if pair[1].tick < pair[0].tick {
            return Err(bad(format!(
                "line {}: tick {} after tick {}: rows must be in tick order",
                i + 3,
                pair[1].tick,
                pair[0].tick
            )));
        }
    }
    let robots = scenario.robot_count();
    if let Some((i, r)) = rows
        .iter()
        .enumerate()
        .find(|(_, r)| r.id as usize >= robots)
    {
        return Err(bad(format!(
            "line {}: robot {} is not one of the scenario's {robots} robots",
            i + 2,
            r.id
        )));
    }
    let last_tick = rows.last().map_or(0, |r| r.tick);

    let ctx = Context::new();
    let options = McapWriteOptions::default().profile("ros2");
    let mcap = ctx
        .mcap_writer_with_options(options)
        .create(Cursor::new(Vec::new()))?;
    let channels = RunChannels::new(&ctx, &scenario)?;
    channels.log_scene(&scenario)?;
    let events = run_events(&summary, &scenario, &faults, last_tick);
    let mut next_event = events.iter().peekable();
    let mut stats = ExportStats {
        samples: rows.len(),
        ticks: 0,
        events: events.len(),
    };
    for group in rows.chunk_by(|a, b| a.tick == b.tick) {
        let tick = group[0].tick;
        while let Some((t, level, text)) = next_event.next_if(|e| e.0 <= tick) {
            channels.log_event(*t, *level, text)?;
        }
        let samples: Vec<RobotSample> = group
            .iter()
            .map(|r| RobotSample {
                id: r.id,
                x: r.x,
                y: r.y,
                heading: r.heading,
                mode: Mode::from_byte(r.mode).unwrap_or_default(),
                discovered: r.discovered,
            })
            .collect();
        channels.log_robots(tick, &samples)?;
        stats.ticks += 1;
    }
    for (t, level, text) in next_event {
        channels.log_event(*t, *level, text)?;
    }
    let info = BTreeMap::from([
        ("scenario".to_string(), summary.scenario.clone()),
        ("seed".to_string(), summary.seed.to_string()),
        ("trial".to_string(), summary.trial.to_string()),
        ("robots".to_string(), summary.robots.to_string()),
        ("steps".to_string(), summary.steps.to_string()),
        ("tick_ms".to_string(), scenario.clock.tick_ms.to_string()),
        ("engine".to_string(), summary.engine.clone()),
        ("complete".to_string(), summary.complete.to_string()),
    ]);
    mcap.write_metadata("cogswarm.run", info)?;
    let bytes = mcap.close()?.into_inner();
    write_file(out, &bytes)?;
    tracing::info!(
        "{}: {} samples over {} ticks, {} events",
        out.display(),
        stats.samples,
        stats.ticks,
        stats.events
    );
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("cogswarm-export-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_directory_that_is_no_run_names_its_summary() {
        let dir = temp("empty");
        let err = export_mcap(&dir, &dir.join("out.mcap")).unwrap_err();
        let text = err.to_string();
        assert!(text.contains("summary.json"), "{text}");
        assert!(!dir.join("out.mcap").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn ticks_become_the_clocks_time_and_overflow_is_an_error() {
        let time = TimeBase { tick_ms: 100 };
        let (nanos, stamp) = time.at(25).unwrap();
        assert_eq!(nanos, 2_500_000_000);
        assert_eq!(
            stamp,
            Time {
                sec: 2,
                nanosec: 500_000_000
            }
        );
        let slow = TimeBase { tick_ms: 60_000 };
        assert!(slow.at(proto::MAX_STEPS).is_err());
        assert!(matches!(
            TimeBase { tick_ms: u64::MAX }.at(2),
            Err(ExportError::TimeOverflow { .. })
        ));
    }

    #[test]
    fn the_scene_has_the_box_the_goals_and_the_landmarks() {
        let scenario = Scenario::paper();
        let scene = scene(&scenario, Time::default());
        let walls = &scene.markers[0];
        assert_eq!(walls.kind, Marker::LINE_LIST);
        assert_eq!(walls.points.len(), 2 * (4 + scenario.arena.walls.len()));
        let goals = scene.markers.iter().filter(|m| m.ns == "goals").count();
        assert_eq!(goals, scenario.goals.len());
        let landmarks = scene.markers.iter().filter(|m| m.ns == "landmarks").count();
        assert_eq!(landmarks, scenario.landmark_positions().len());
        let bytes = scene.to_cdr();
        assert_eq!(MarkerArray::from_cdr(&bytes).unwrap(), scene);
    }

    #[test]
    fn a_live_context_rejects_a_robot_it_has_no_channels_for() {
        let ctx = Context::new();
        let scenario = Scenario::paper();
        let channels = RunChannels::new(&ctx, &scenario).unwrap();
        let sample = RobotSample {
            id: scenario.robot_count() as u32,
            x: 0.0,
            y: 0.0,
            heading: 0.0,
            mode: Mode::Exploring,
            discovered: 0,
        };
        assert!(matches!(
            channels.log_robots(1, &[sample]),
            Err(ExportError::UnknownRobot { .. })
        ));
        channels
            .log_event(0, EventLevel::Info, "no sink: dropped")
            .unwrap();
    }
}
