//! `mock-robot`: a stand-in for a physical ROS 2 robot over Zenoh (rmw_zenoh's naming), through
//! `hiroz`. It subscribes `<ns>/cmd_vel` (`geometry_msgs/Twist`), integrates differential-drive
//! kinematics at a fixed rate with seeded noise, and publishes `<ns>/odom` (`nav_msgs/Odometry`),
//! optionally a tracker's `geometry_msgs/PoseStamped` and a `sensor_msgs/LaserScan` of a
//! rectangular arena, through a link with latency, drops, reordering and silences.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context, Result};
use clap::Parser;
use hiroz::context::ZContextBuilder;
use hiroz::Builder;
use hiroz_msgs::builtin_interfaces::Time;
use hiroz_msgs::geometry_msgs::{
    Point, Pose, PoseStamped, PoseWithCovariance, Quaternion, Twist, TwistWithCovariance, Vector3,
};
use hiroz_msgs::nav_msgs::Odometry;
use hiroz_msgs::sensor_msgs::LaserScan;
use hiroz_msgs::std_msgs::Header;
use mock_robot::{ray_to_walls, Base, BaseParams, LinkFaults, Outbox, Pose2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// A stand-in for a physical ROS 2 robot (differential drive) speaking rmw_zenoh's topics.
///
/// Topics (relative to --namespace): cmd_vel in (geometry_msgs/msg/Twist: linear.x m/s,
/// angular.z rad/s), odom out (nav_msgs/msg/Odometry, frame --odom-frame, child --base-frame);
/// with --tracker-topic a geometry_msgs/msg/PoseStamped as a motion-capture system would send;
/// with --scan a sensor_msgs/msg/LaserScan of the arena [0, W] x [0, H] on scan.
/// Stops on SIGINT or SIGTERM. Logging: RUST_LOG (default info).
#[derive(Debug, Parser)]
#[command(name = "mock-robot", version)]
struct Args {
    /// The robot's ROS namespace.
    #[arg(long, default_value = "/robot0")]
    namespace: String,
    /// ROS_DOMAIN_ID.
    #[arg(long, default_value_t = 0)]
    domain_id: usize,
    /// Zenoh mode: peer or client.
    #[arg(long, default_value = "peer")]
    mode: String,
    /// Zenoh endpoint to connect to (repeatable), e.g. tcp/127.0.0.1:7447.
    #[arg(long)]
    connect: Vec<String>,
    /// Zenoh endpoint to listen on (repeatable), e.g. tcp/127.0.0.1:7448.
    #[arg(long)]
    listen: Vec<String>,
    /// Turn Zenoh's UDP multicast scouting on (off by default).
    #[arg(long)]
    multicast_scouting: bool,
    /// Start pose x (m).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    x: f64,
    /// Start pose y (m).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    y: f64,
    /// Start heading (rad, counter-clockwise from +x).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    yaw: f64,
    /// Kinematics and odometry rate (Hz).
    #[arg(long, default_value_t = 50.0)]
    rate_hz: f64,
    /// Largest |linear.x| the base achieves (m/s).
    #[arg(long, default_value_t = 0.5)]
    max_linear: f64,
    /// Largest |angular.z| the base achieves (rad/s).
    #[arg(long, default_value_t = 3.0)]
    max_angular: f64,
    /// Standard deviation of the noise on the achieved linear speed while moving (m/s).
    #[arg(long, default_value_t = 0.0)]
    noise_linear: f64,
    /// Standard deviation of the noise on the achieved turn rate while moving (rad/s).
    #[arg(long, default_value_t = 0.0)]
    noise_angular: f64,
    /// Seed of the noise and of the link's faults.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Safety stop: no cmd_vel for this long (ms) and the base stops.
    #[arg(long, default_value_t = 500)]
    cmd_timeout_ms: u64,
    /// Every outgoing message is delivered this late (ms).
    #[arg(long, default_value_t = 0)]
    latency_ms: u64,
    /// Probability that an outgoing message is dropped.
    #[arg(long, default_value_t = 0.0)]
    drop_prob: f64,
    /// Probability that an outgoing message is held back (--reorder-hold-ms) so later ones overtake it.
    #[arg(long, default_value_t = 0.0)]
    reorder_prob: f64,
    /// How long a reordered message is held back (ms).
    #[arg(long, default_value_t = 60)]
    reorder_hold_ms: u64,
    /// Go silent (send nothing, hear no command) this long after start (ms).
    #[arg(long)]
    silent_after_ms: Option<u64>,
    /// How long the silence lasts (ms; default: until the end).
    #[arg(long)]
    silent_for_ms: Option<u64>,
    /// Odometry header.frame_id (default: <ns>/odom).
    #[arg(long)]
    odom_frame: Option<String>,
    /// Odometry child_frame_id (default: <ns>/base_link).
    #[arg(long)]
    base_frame: Option<String>,
    /// Also publish the pose as geometry_msgs/PoseStamped on this topic, as a tracker would.
    #[arg(long)]
    tracker_topic: Option<String>,
    /// header.frame_id of the tracker's poses.
    #[arg(long, default_value = "world")]
    tracker_frame: String,
    /// Publish a sensor_msgs/LaserScan of the arena on <ns>/scan.
    #[arg(long)]
    scan: bool,
    /// Arena width W (m) for the scan.
    #[arg(long, default_value_t = 4.0)]
    arena_width: f64,
    /// Arena height H (m) for the scan.
    #[arg(long, default_value_t = 4.0)]
    arena_height: f64,
    /// Rays of a scan, spread over a full turn.
    #[arg(long, default_value_t = 36)]
    scan_rays: u32,
    /// The scanner's range (m); farther walls read +inf.
    #[arg(long, default_value_t = 3.5)]
    scan_range_max: f64,
    /// Scans per second.
    #[arg(long, default_value_t = 10.0)]
    scan_rate_hz: f64,
}

enum Outgoing {
    Odom(Box<Odometry>),
    Tracker(PoseStamped),
    Scan(LaserScan),
}

fn check(args: &Args) -> Result<()> {
    let positive = [
        ("--rate-hz", args.rate_hz),
        ("--max-linear", args.max_linear),
        ("--max-angular", args.max_angular),
        ("--arena-width", args.arena_width),
        ("--arena-height", args.arena_height),
        ("--scan-range-max", args.scan_range_max),
        ("--scan-rate-hz", args.scan_rate_hz),
    ];
    for (name, v) in positive {
        if !(v.is_finite() && v > 0.0) {
            bail!("{name} must be a positive number, got {v}");
        }
    }
    for (name, v) in [
        ("--noise-linear", args.noise_linear),
        ("--noise-angular", args.noise_angular),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            bail!("{name} must be >= 0, got {v}");
        }
    }
    for (name, p) in [
        ("--drop-prob", args.drop_prob),
        ("--reorder-prob", args.reorder_prob),
    ] {
        if !(0.0..=1.0).contains(&p) {
            bail!("{name} must be in [0, 1], got {p}");
        }
    }
    for (name, v) in [("--x", args.x), ("--y", args.y), ("--yaw", args.yaw)] {
        if !v.is_finite() {
            bail!("{name} must be finite, got {v}");
        }
    }
    if args.mode != "peer" && args.mode != "client" {
        bail!("--mode must be peer or client, got {:?}", args.mode);
    }
    if args.scan_rays == 0 {
        bail!("--scan-rays must be at least 1");
    }
    Ok(())
}

fn stamp_now() -> Time {
    let ns = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    Time {
        sec: (ns / 1_000_000_000) as i32,
        nanosec: (ns % 1_000_000_000) as u32,
    }
}

fn quaternion(yaw: f64) -> Quaternion {
    let (s, c) = (yaw / 2.0).sin_cos();
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: s,
        w: c,
    }
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    check(&args)?;
    let prefix = args.namespace.trim_matches('/').to_owned();
    let frame = |f: &str| {
        if prefix.is_empty() {
            f.to_owned()
        } else {
            format!("{prefix}/{f}")
        }
    };
    let odom_frame = args.odom_frame.clone().unwrap_or_else(|| frame("odom"));
    let base_frame = args
        .base_frame
        .clone()
        .unwrap_or_else(|| frame("base_link"));
    let laser_frame = frame("base_scan");

    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = Arc::clone(&stop);
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("installing the SIGINT/SIGTERM handler")?;
    }

    let ctx = ZContextBuilder::default()
        .with_domain_id(args.domain_id)
        .with_mode(args.mode.clone())
        .with_connect_endpoints(args.connect.clone())
        .with_listen_endpoints(args.listen.clone())
        .with_json("scouting/multicast/enabled", args.multicast_scouting)
        .with_json("connect/timeout_ms", -1)
        .with_json("connect/exit_on_failure", false)
        .build()
        .map_err(|e| anyhow::anyhow!("opening the Zenoh session: {e}"))?;
    let node = ctx
        .create_node("mock_robot")
        .with_namespace(&args.namespace)
        .build()
        .map_err(|e| anyhow::anyhow!("creating the node: {e}"))?;

    let started = Instant::now();
    let faults = LinkFaults {
        latency: Duration::from_millis(args.latency_ms),
        drop_prob: args.drop_prob,
        reorder_prob: args.reorder_prob,
        reorder_hold: Duration::from_millis(args.reorder_hold_ms),
        silent_after: args.silent_after_ms.map(Duration::from_millis),
        silent_for: args.silent_for_ms.map(Duration::from_millis),
    };
    let last_cmd: Arc<Mutex<Option<(f64, f64)>>> = Arc::new(Mutex::new(None));
    let _cmd_sub = {
        let last_cmd = Arc::clone(&last_cmd);
        node.create_sub::<Twist>("cmd_vel")
            .build_with_callback(move |t: Twist| {
                if faults.silent_at(started.elapsed()) {
                    return;
                }
                *last_cmd.lock().unwrap_or_else(|p| p.into_inner()) =
                    Some((t.linear.x, t.angular.z));
            })
            .map_err(|e| anyhow::anyhow!("subscribing cmd_vel: {e}"))?
    };
    let odom_pub = node
        .create_pub::<Odometry>("odom")
        .build()
        .map_err(|e| anyhow::anyhow!("publishing odom: {e}"))?;
    let tracker_pub = match &args.tracker_topic {
        Some(t) => Some(
            node.create_pub::<PoseStamped>(t)
                .build()
                .map_err(|e| anyhow::anyhow!("publishing {t}: {e}"))?,
        ),
        None => None,
    };
    let scan_pub = if args.scan {
        Some(
            node.create_pub::<LaserScan>("scan")
                .build()
                .map_err(|e| anyhow::anyhow!("publishing scan: {e}"))?,
        )
    } else {
        None
    };

    let params = BaseParams {
        max_linear: args.max_linear,
        max_angular: args.max_angular,
        noise_linear: args.noise_linear,
        noise_angular: args.noise_angular,
        cmd_timeout: Duration::from_millis(args.cmd_timeout_ms),
    };
    let start = Pose2 {
        x: args.x,
        y: args.y,
        yaw: args.yaw,
    };
    let mut base = Base::new(start, params, ChaCha8Rng::seed_from_u64(args.seed));
    let mut outbox = Outbox::new(faults, ChaCha8Rng::seed_from_u64(args.seed ^ 0x6d6f_636b));
    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    let scan_period = Duration::from_secs_f64(1.0 / args.scan_rate_hz);
    let mut next_scan = Duration::ZERO;
    let mut next = started;
    let mut was_stopped = true;
    tracing::info!(namespace = %args.namespace, connect = ?args.connect, listen = ?args.listen,
        "mock robot up at ({}, {}, {})", start.x, start.y, start.yaw);

    while !stop.load(Ordering::SeqCst) {
        next += period;
        if let Some((v, w)) = last_cmd.lock().unwrap_or_else(|p| p.into_inner()).take() {
            base.command(v, w);
        }
        base.step(period);
        if base.stopped_by_watchdog() != was_stopped {
            was_stopped = base.stopped_by_watchdog();
            tracing::info!(
                stopped = was_stopped,
                "safety stop (no cmd_vel for {} ms)",
                args.cmd_timeout_ms
            );
        }
        let t = started.elapsed();
        let stamp = stamp_now();
        let p = base.pose;
        let pose = Pose {
            position: Point {
                x: p.x,
                y: p.y,
                z: 0.0,
            },
            orientation: quaternion(p.yaw),
        };
        let odom = Odometry {
            header: Header {
                stamp,
                frame_id: odom_frame.clone(),
            },
            child_frame_id: base_frame.clone(),
            pose: PoseWithCovariance {
                pose: pose.clone(),
                covariance: [0.0; 36],
            },
            twist: TwistWithCovariance {
                twist: Twist {
                    linear: Vector3 {
                        x: base.velocity.0,
                        y: 0.0,
                        z: 0.0,
                    },
                    angular: Vector3 {
                        x: 0.0,
                        y: 0.0,
                        z: base.velocity.1,
                    },
                },
                covariance: [0.0; 36],
            },
        };
        outbox.push(t, Outgoing::Odom(Box::new(odom)));
        if tracker_pub.is_some() {
            outbox.push(
                t,
                Outgoing::Tracker(PoseStamped {
                    header: Header {
                        stamp,
                        frame_id: args.tracker_frame.clone(),
                    },
                    pose,
                }),
            );
        }
        if scan_pub.is_some() && t >= next_scan {
            next_scan = t + scan_period;
            outbox.push(t, Outgoing::Scan(scan(&args, &p, stamp, &laser_frame)));
        }
        for msg in outbox.due(t) {
            let sent = match (&msg, &tracker_pub, &scan_pub) {
                (Outgoing::Odom(m), _, _) => odom_pub.publish(m),
                (Outgoing::Tracker(m), Some(tp), _) => tp.publish(m),
                (Outgoing::Scan(m), _, Some(sp)) => sp.publish(m),
                _ => Ok(()),
            };
            if let Err(e) = sent {
                tracing::warn!("publishing failed: {e}");
            }
        }
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
    tracing::info!(
        x = base.pose.x,
        y = base.pose.y,
        yaw = base.pose.yaw,
        dropped = outbox.dropped,
        reordered = outbox.reordered,
        "mock robot stopping"
    );
    drop(ctx);
    Ok(())
}

fn scan(args: &Args, p: &Pose2, stamp: Time, frame: &str) -> LaserScan {
    let n = args.scan_rays;
    let inc = std::f64::consts::TAU / f64::from(n);
    let angle_min = -std::f64::consts::PI;
    let ranges = (0..n)
        .map(|i| {
            let a = p.yaw + angle_min + f64::from(i) * inc;
            match ray_to_walls(p.x, p.y, a, args.arena_width, args.arena_height) {
                Some(r) if r <= args.scan_range_max => r as f32,
                _ => f32::INFINITY,
            }
        })
        .collect();
    LaserScan {
        header: Header {
            stamp,
            frame_id: frame.to_owned(),
        },
        angle_min: angle_min as f32,
        angle_max: (angle_min + inc * f64::from(n - 1)) as f32,
        angle_increment: inc as f32,
        time_increment: 0.0,
        scan_time: (1.0 / args.scan_rate_hz) as f32,
        range_min: 0.05,
        range_max: args.scan_range_max as f32,
        ranges,
        intensities: Vec::new(),
    }
}
