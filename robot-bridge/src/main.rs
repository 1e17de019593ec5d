//! `robot-bridge`: carries robot K's body in a cogswarm run with a real ROS 2 robot.
//!
//! It joins the run as K's body through `link::body::BodyLink` (the run's secret from
//! `COGSWARM_RUN_SECRET`), and talks to the robot over rmw_zenoh through [`RosRobot`]: each new
//! pose the robot reports (odometry, or a tracker's PoseStamped) goes to the world, each laser
//! scan too (as the world's proximity rays), and each tick's command from the world goes to the
//! robot's `cmd_vel` as a Twist (`units::command_to_twist`). The robot is stopped (a zero Twist)
//! whenever the world holds it, its pose has gone stale for `--stop-after-ticks` ticks, or the
//! world sends nothing for as long; and at the end of the run.

use anyhow::{Context, Result};
use clap::Parser;
use link::body::{BodyJoinOptions, BodyLink, BodyNext};
use proto::wire::{BodyCommand, BodyPose};
use robot_bridge::keys::{EndpointKind, RosDistro};
use robot_bridge::units::{command_to_twist, scan_to_rays, BodyLimits, CmdVel};
use robot_bridge::{PoseSource, RosConfig, RosRobot, ZenohMode};
use serde::Serialize;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Carries robot K's body in a cogswarm run with a ROS 2 robot over Zenoh (rmw_zenoh).
///
/// Start the run with `cogswarm run --bridged K --clock realtime` and the same
/// `COGSWARM_RUN_SECRET`; docs/bridge.md has the topics, frames, units and faults.
/// Logging: COGSWARM_LOG (default info).
#[derive(Debug, Parser)]
#[command(name = "robot-bridge", version)]
struct Args {
    /// Run id of the run (`cogswarm run --run-id`).
    #[arg(long)]
    run_id: String,
    /// The robot whose body this bridge carries (one of `bridge.robots`).
    #[arg(long)]
    robot: u32,
    /// The robot's ROS namespace (default: /robot<K>).
    #[arg(long)]
    namespace: Option<String>,
    /// Take the pose from nav_msgs/Odometry on this topic (relative to the namespace).
    #[arg(long, default_value = "odom", conflicts_with = "tracker_topic")]
    odom_topic: String,
    /// Take the pose from a tracker's geometry_msgs/PoseStamped on this topic instead.
    #[arg(long)]
    tracker_topic: Option<String>,
    /// Use sensor_msgs/LaserScan on this topic as the robot's proximity rays.
    #[arg(long)]
    scan_topic: Option<String>,
    /// Velocity commands (geometry_msgs/Twist) go to this topic.
    #[arg(long, default_value = "cmd_vel")]
    cmd_vel_topic: String,
    /// Do not check the poses' frame ids (`<ns>/odom`, `<ns>/base_link` by default).
    #[arg(long)]
    no_frame_check: bool,
    /// ROS_DOMAIN_ID.
    #[arg(long, default_value_t = 0)]
    domain_id: u32,
    /// The robot's ROS 2 distribution: `humble` (keys with `TypeHashNotSupported`), `jazzy`,
    /// `kilted` or `rolling` (`RIHS01_` type hashes), or `auto`: the hash the robot's own
    /// `cmd_vel` subscription declares in the ROS graph (Jazzy's while none is seen).
    #[arg(long, default_value = "auto", value_parser = RosDistro::parse)]
    ros_distro: RosDistro,
    /// Zenoh mode.
    #[arg(long, value_enum, default_value = "peer")]
    mode: Mode,
    /// Zenoh endpoint to connect to (repeatable), e.g. tcp/127.0.0.1:7447 (a router).
    #[arg(long)]
    connect: Vec<String>,
    /// Zenoh endpoint to listen on (repeatable), e.g. tcp/127.0.0.1:7448.
    #[arg(long)]
    listen: Vec<String>,
    /// Zenoh's multicast scouting (off by default; never in tests).
    #[arg(long)]
    multicast_scouting: bool,
    /// Stop the robot when no fresh pose came for this many ticks.
    #[arg(long, default_value_t = 2)]
    stop_after_ticks: u32,
    /// Give up joining the run after this long (s).
    #[arg(long, default_value_t = 60)]
    connect_timeout_s: u64,
    /// Write the bridge's counts here (JSON) when it ends.
    #[arg(long)]
    stats: Option<PathBuf>,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum Mode {
    Peer,
    Client,
}

/// What the bridge did, written with `--stats`.
#[derive(Debug, Default, Serialize)]
struct Stats {
    robot: u32,
    poses_forwarded: u64,
    scans_forwarded: u64,
    commands_received: u64,
    twists_sent: u64,
    /// Times the bridge stopped the robot because its pose went stale or the world fell silent.
    link_stops: u64,
    /// The longest time from the last fresh pose to that stop (ms).
    max_stop_latency_ms: f64,
    /// Ticks the world held the body (its `hold`).
    held_commands: u64,
    rejections: robot_bridge::RejectionCounts,
    ended_by_the_world: bool,
}

fn main() -> std::process::ExitCode {
    link::process::start_process("robot-bridge", "info");
    let args = Args::parse();
    match run(&args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            eprintln!("robot-bridge {}: error: {e:#}", args.robot);
            std::process::ExitCode::FAILURE
        }
    }
}

fn ros_config(args: &Args) -> RosConfig {
    let namespace = args
        .namespace
        .clone()
        .unwrap_or_else(|| format!("/robot{}", args.robot));
    let mut cfg = RosConfig::new(&namespace);
    cfg.domain_id = args.domain_id;
    cfg.ros_distro = args.ros_distro;
    cfg.cmd_vel_topic = args.cmd_vel_topic.clone();
    cfg.pose_source = match &args.tracker_topic {
        Some(topic) => PoseSource::Tracker {
            topic: topic.clone(),
        },
        None => PoseSource::Odometry {
            topic: args.odom_topic.clone(),
        },
    };
    if args.tracker_topic.is_some() {
        cfg.pose_frame_id = None;
        cfg.base_frame_id = None;
    }
    if args.no_frame_check {
        cfg.pose_frame_id = None;
        cfg.base_frame_id = None;
        cfg.scan_frame_id = None;
    }
    cfg.scan_topic = args.scan_topic.clone();
    cfg.mode = match args.mode {
        Mode::Peer => ZenohMode::Peer,
        Mode::Client => ZenohMode::Client,
    };
    cfg.connect = args.connect.clone();
    cfg.listen = args.listen.clone();
    cfg.multicast_scouting = args.multicast_scouting;
    cfg
}

/// Logs what the ROS graph shows of the robot once the bridge has joined the run: who publishes
/// the pose (and scan) topic and who subscribes to the commands, with types and hashes.
fn log_graph(ros: &RosRobot) {
    let (cmd, pose, scan) = ros.topics();
    let graph = ros.graph();
    let find = |topic: &str, kind| -> Vec<String> {
        graph
            .iter()
            .filter(|e| e.topic == topic && e.kind == kind)
            .map(|e| format!("{} ({} {})", e.node, e.dds_type, e.type_hash))
            .collect()
    };
    let pose_publishers = find(pose, EndpointKind::Publisher);
    let cmd_subscribers = find(cmd, EndpointKind::Subscription);
    let scan_publishers = scan.map(|t| find(t, EndpointKind::Publisher));
    tracing::info!(
        %pose,
        ?pose_publishers,
        %cmd,
        ?cmd_subscribers,
        ?scan_publishers,
        hashes = ?ros.cmd_hashes(),
        "the robot in the ROS graph at start"
    );
    if pose_publishers.is_empty() {
        tracing::warn!(topic = %pose, "nobody in the ROS graph publishes the robot's pose yet");
    }
    if cmd_subscribers.is_empty() {
        tracing::warn!(topic = %cmd, "nobody in the ROS graph subscribes to the commands yet");
    }
}

fn run(args: &Args) -> Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("cannot install the signal handler")?;
    }
    let cfg = ros_config(args);
    let mut ros = RosRobot::open(&cfg).context("cannot open the robot's ROS side")?;
    let mut options = BodyJoinOptions::new(&args.run_id, args.robot);
    options.connect_timeout = Duration::from_secs(args.connect_timeout_s);
    let (mut link, joined) = BodyLink::join(options).context("cannot join the run")?;
    log_graph(&ros);
    let scenario = joined.scenario;
    let tick = Duration::from_millis(scenario.clock.tick_ms);
    let dt_s = tick.as_secs_f64();
    let limits = BodyLimits {
        speed_m_per_tick: scenario.body.speed,
        max_turn_rad_per_tick: scenario.body.max_turn,
    };
    let stale_after = tick * args.stop_after_ticks.max(1);
    tracing::info!(
        robot = args.robot,
        run_id = %args.run_id,
        tick_ms = scenario.clock.tick_ms,
        "bridge running"
    );

    let mut stats = Stats {
        robot: args.robot,
        ..Stats::default()
    };
    let mut last_stamp = None::<u64>;
    let mut last_scan_stamp = None::<u64>;
    let mut yaw = None::<f64>;
    let mut pose_at = None::<Instant>;
    let mut command: Option<(BodyCommand, Instant)> = None;
    let mut sent: Option<(CmdVel, Instant)> = None;
    let mut stopped_for_link = false;
    while !stop.load(Ordering::SeqCst) {
        if let Some(pose) = ros.latest_pose() {
            if last_stamp != Some(pose.stamp_ns) {
                last_stamp = Some(pose.stamp_ns);
                link.report_pose(BodyPose {
                    stamp_ns: pose.stamp_ns,
                    x: pose.x,
                    y: pose.y,
                    heading: pose.yaw,
                })?;
                stats.poses_forwarded += 1;
                yaw = Some(pose.yaw);
                pose_at = Some(pose.received);
            }
        }
        if let Some(scan) = ros.latest_scan() {
            if last_scan_stamp != Some(scan.stamp_ns) {
                last_scan_stamp = Some(scan.stamp_ns);
                let rays = scan_to_rays(
                    scan.angle_min,
                    scan.angle_increment,
                    &scan.ranges,
                    scenario.perception.n_proximity,
                    scenario.body.radius,
                    scenario.perception.proximity_range,
                );
                link.report_scan(scan.stamp_ns, &rays)?;
                stats.scans_forwarded += 1;
            }
        }
        match link.next_command(Duration::from_millis(2))? {
            BodyNext::Command(c) => {
                stats.commands_received += 1;
                if c.hold != 0 {
                    stats.held_commands += 1;
                }
                command = Some((c, Instant::now()));
            }
            BodyNext::Idle => {}
            BodyNext::End => {
                stats.ended_by_the_world = true;
                break;
            }
        }
        let now = Instant::now();
        let pose_fresh = pose_at.is_some_and(|at| now.duration_since(at) <= stale_after);
        let world_fresh = command.is_some_and(|(_, at)| now.duration_since(at) <= stale_after);
        let twist = match (command, yaw) {
            (Some((c, _)), Some(yaw)) if pose_fresh && world_fresh && c.hold == 0 => {
                command_to_twist(c.command.heading, c.command.speed, yaw, &limits, dt_s)
            }
            _ => CmdVel::STOP,
        };
        let link_stop = command.is_some() && (!pose_fresh || !world_fresh);
        if link_stop && !stopped_for_link {
            stats.link_stops += 1;
            let since = pose_at.map_or(0.0, |at| now.duration_since(at).as_secs_f64() * 1e3);
            stats.max_stop_latency_ms = stats.max_stop_latency_ms.max(since);
            tracing::warn!(
                robot = args.robot,
                pose_fresh,
                world_fresh,
                since_pose_ms = since,
                "link fault: the robot is stopped"
            );
        } else if !link_stop && stopped_for_link {
            tracing::info!(robot = args.robot, "link restored: the robot moves again");
        }
        stopped_for_link = link_stop;
        // A new Twist goes out at once; the same one again once a tick, as bases expect.
        let due = match sent {
            Some((last, at)) => last != twist || now.duration_since(at) >= tick,
            None => true,
        };
        if due {
            ros.send_cmd_vel(twist.linear_x, twist.angular_z)?;
            stats.twists_sent += 1;
            sent = Some((twist, now));
        }
    }
    ros.send_cmd_vel(0.0, 0.0)?;
    stats.rejections = ros.rejections().snapshot();
    if stats.rejections.total() > 0 {
        tracing::warn!(robot = args.robot, rejections = ?stats.rejections, "messages refused");
    }
    tracing::info!(robot = args.robot, ?stats, "bridge done");
    if let Some(path) = &args.stats {
        let json = serde_json::to_vec_pretty(&stats).context("the counts serialise")?;
        proto::files::write_atomic(path, &json)
            .with_context(|| format!("{}: cannot write the counts", path.display()))?;
    }
    Ok(())
}
