//! The bridge's ROS half: one robot's topics over rmw_zenoh's Zenoh naming, from pure Rust.
//!
//! [`RosRobot::open`] opens a Zenoh session as [`RosConfig`] says (peer or client, explicit
//! endpoints, multicast scouting off unless asked), announces a ROS node with a publisher on
//! `cmd_vel` and subscriptions on the pose topic (and the scan topic) through rmw_zenoh's
//! liveliness tokens, and subscribes. Samples are handled in Zenoh's callbacks, never by the
//! caller: each goes through the rate limit and the [`PoseFilter`] / [`ScanFilter`], and only the
//! newest acceptable pose and scan are kept (one slot each, so a flood cannot grow memory). The
//! caller reads them with [`RosRobot::latest_pose`] and [`RosRobot::latest_scan`] whenever it
//! wants, and counts what was refused with [`RosRobot::rejections`].
//!
//! The session also follows the ROS graph (every liveliness token of the domain): the robot's
//! publishers and subscriptions on the bridge's topics are logged as they appear and go, with
//! their types and type hashes, and the commands go out on the key the robot's own `cmd_vel`
//! subscription declares (Humble's `TypeHashNotSupported` or a `RIHS01_` hash; with
//! [`RosDistro::Auto`]), or on the one `--ros-distro` names. While nobody subscribes to the
//! commands, a warning names the topic.

use std::collections::HashMap;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use thiserror::Error;
use zenoh::Wait;

use crate::filter::{
    PoseFilter, PoseKind, RateLimiter, RejectReason, Rejection, Rejections, Scan, ScanFilter,
    StampedPose,
};
use crate::keys::{
    self, Attachment, EndpointKind, HashMatch, MessageType, NameError, NodeIdentity, RosDistro,
};
use crate::msgs::{CdrMessage, Twist, Vector3};

/// How the Zenoh session joins the network.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ZenohMode {
    /// Talks directly to the peers it connects to or that connect to it (rmw_zenoh's default for
    /// nodes, with a router for discovery).
    Peer,
    /// Talks only through the router it connects to.
    Client,
}

/// Where the robot's pose comes from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PoseSource {
    /// `nav_msgs/Odometry` (the robot's own odometry), default topic `odom`.
    Odometry { topic: String },
    /// `geometry_msgs/PoseStamped` from a tracker (motion capture, overhead camera).
    Tracker { topic: String },
}

/// One robot's ROS side. Topic names are ROS names: a relative one (`odom`) goes under
/// `namespace`, an absolute one (`/tracker/robot3/pose`) is used as it is.
#[derive(Clone, Debug, PartialEq)]
pub struct RosConfig {
    /// The robot's namespace, e.g. `/robot3`.
    pub namespace: String,
    /// The bridge's node name in the ROS graph.
    pub node_name: String,
    /// `ROS_DOMAIN_ID`.
    pub domain_id: u32,
    /// Where velocity commands go (`geometry_msgs/Twist`); default `cmd_vel`.
    pub cmd_vel_topic: String,
    pub pose_source: PoseSource,
    /// `sensor_msgs/LaserScan` topic, if the robot's scan is used; e.g. `scan`.
    pub scan_topic: Option<String>,
    /// Expected `header.frame_id` of the pose messages (`None`: not checked). Default
    /// `<ns>/odom` for odometry, none for a tracker.
    pub pose_frame_id: Option<String>,
    /// Expected `child_frame_id` of odometry (`None`: not checked). Default `<ns>/base_link`.
    pub base_frame_id: Option<String>,
    /// Expected `header.frame_id` of scans (`None`: not checked).
    pub scan_frame_id: Option<String>,
    pub mode: ZenohMode,
    /// Endpoints to connect to, e.g. `tcp/127.0.0.1:7447` (a router, or a peer).
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:0`.
    pub listen: Vec<String>,
    /// Zenoh's UDP multicast scouting (off by default, as in rmw_zenoh's own configuration).
    pub multicast_scouting: bool,
    /// How subscriptions match the type hash of the publisher's key.
    pub hash_match: HashMatch,
    /// Which distribution's type-hash chunk the commands go out with.
    pub ros_distro: RosDistro,
    /// Largest payload decoded; longer ones are counted as oversized.
    pub max_message_bytes: usize,
    /// Most messages a second taken per subscribed topic; the excess is counted as flood.
    pub max_rate_hz: f64,
}

impl RosConfig {
    /// The ROS defaults for a robot in `namespace`: `cmd_vel` out, Odometry on `odom` in, frames
    /// `<ns>/odom` and `<ns>/base_link`, domain 0, peer mode, no endpoints yet, scouting off,
    /// 64 KiB and 200 messages/s per topic at most.
    pub fn new(namespace: &str) -> RosConfig {
        let prefix = namespace.trim_matches('/');
        let frame = |f: &str| {
            if prefix.is_empty() {
                f.to_owned()
            } else {
                format!("{prefix}/{f}")
            }
        };
        RosConfig {
            namespace: namespace.to_owned(),
            node_name: "cogswarm_bridge".to_owned(),
            domain_id: 0,
            cmd_vel_topic: "cmd_vel".to_owned(),
            pose_source: PoseSource::Odometry {
                topic: "odom".to_owned(),
            },
            scan_topic: None,
            pose_frame_id: Some(frame("odom")),
            base_frame_id: Some(frame("base_link")),
            scan_frame_id: None,
            mode: ZenohMode::Peer,
            connect: Vec::new(),
            listen: Vec::new(),
            multicast_scouting: false,
            hash_match: HashMatch::Any,
            ros_distro: RosDistro::Auto,
            max_message_bytes: 64 * 1024,
            max_rate_hz: 200.0,
        }
    }

    /// The Zenoh configuration this asks for.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, BridgeError> {
        zenoh_config(
            self.mode,
            &self.connect,
            &self.listen,
            self.multicast_scouting,
        )
    }
}

/// A Zenoh configuration with explicit endpoints: `mode`, `connect` and `listen` endpoints,
/// multicast scouting on or off, and a connect that never gives up (an endpoint that is down at
/// start, or later, is retried in the background).
pub fn zenoh_config(
    mode: ZenohMode,
    connect: &[String],
    listen: &[String],
    multicast_scouting: bool,
) -> Result<zenoh::Config, BridgeError> {
    for e in connect.iter().chain(listen) {
        if e.is_empty() || e.contains(['"', '\\']) || !e.contains('/') {
            return Err(BridgeError::Config(format!(
                "endpoint {e:?} is not of the form proto/address, e.g. tcp/127.0.0.1:7447"
            )));
        }
    }
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, key: &str, value: String| {
        c.insert_json5(key, &value)
            .map_err(|e| BridgeError::Config(format!("zenoh config {key} = {value}: {e}")))
    };
    let mode = match mode {
        ZenohMode::Peer => "\"peer\"",
        ZenohMode::Client => "\"client\"",
    };
    set(&mut c, "mode", mode.to_owned())?;
    set(
        &mut c,
        "scouting/multicast/enabled",
        multicast_scouting.to_string(),
    )?;
    set(&mut c, "connect/endpoints", format!("{connect:?}"))?;
    set(&mut c, "listen/endpoints", format!("{listen:?}"))?;
    // -1 and no exit: connect in the background and keep retrying (zenoh's peer default).
    set(&mut c, "connect/timeout_ms", "-1".to_owned())?;
    set(&mut c, "connect/exit_on_failure", "false".to_owned())?;
    // No shared memory with the robot: the bridge and the robot's computer share none, and with
    // the feature compiled in (a workspace build turns it on) Zenoh's segments stayed in
    // /dev/shm after the bridge exited.
    set(
        &mut c,
        "transport/shared_memory/enabled",
        "false".to_owned(),
    )?;
    Ok(c)
}

#[derive(Debug, Error)]
pub enum BridgeError {
    #[error("ROS name: {0}")]
    Name(#[from] NameError),
    #[error("configuration: {0}")]
    Config(String),
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("velocity command is not finite: linear.x {linear_x}, angular.z {angular_z}")]
    NonFiniteCommand { linear_x: f64, angular_z: f64 },
}

fn zerr(e: zenoh::Error) -> BridgeError {
    BridgeError::Zenoh(e.to_string())
}

fn now_ns() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// What the callbacks share with the caller.
#[derive(Default)]
struct Inbox {
    rejections: Rejections,
    pose: Mutex<Option<StampedPose>>,
    scan: Mutex<Option<Scan>>,
    poses_accepted: AtomicU64,
}

/// One robot, seen and driven over ROS 2 (module doc).
pub struct RosRobot {
    session: zenoh::Session,
    /// The command publishers by the hash chunk of their key, each with its liveliness token
    /// and GID (declared as the graph asks for them).
    cmd_vel: HashMap<HashMatch, CmdPublisher>,
    node: NodeIdentity,
    domain_id: u32,
    distro: RosDistro,
    graph: Arc<Mutex<Graph>>,
    /// When the bridge last warned that nobody subscribes to its commands.
    warned_unheard: Option<Instant>,
    inbox: Arc<Inbox>,
    sequence: AtomicI64,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    _graph_subscriber: zenoh::pubsub::Subscriber<()>,
    _tokens: Vec<zenoh::liveliness::LivelinessToken>,
    /// Fully qualified names: cmd_vel, pose, scan.
    topics: (String, String, Option<String>),
}

struct CmdPublisher {
    publisher: zenoh::pubsub::Publisher<'static>,
    gid: [u8; 16],
    _token: zenoh::liveliness::LivelinessToken,
}

/// A publisher or subscription of another node, from its liveliness token.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GraphEndpoint {
    pub kind: EndpointKind,
    /// The node's fully qualified name.
    pub node: String,
    /// The fully qualified topic.
    pub topic: String,
    /// `pkg::msg::dds_::Name_`.
    pub dds_type: String,
    /// `RIHS01_...` or `TypeHashNotSupported`.
    pub type_hash: String,
}

impl GraphEndpoint {
    /// Reads an endpoint token (`MP` or `MS`) as rmw_zenoh writes it (liveliness_utils.cpp: 13
    /// chunks, `/` in names written `%`); a node token or anything else is `None`.
    pub fn from_token(key: &str) -> Option<(String, GraphEndpoint)> {
        let parts: Vec<&str> = key.split('/').collect();
        if parts.len() != 13 || parts[0] != keys::ADMIN_SPACE {
            return None;
        }
        let kind = match parts[5] {
            "MP" => EndpointKind::Publisher,
            "MS" => EndpointKind::Subscription,
            _ => return None,
        };
        let demangle = |s: &str| s.replace('%', "/");
        let ns = demangle(parts[7]);
        let node = if ns == "/" {
            format!("/{}", parts[8])
        } else {
            format!("{ns}/{}", parts[8])
        };
        Some((
            parts[2].to_owned(),
            GraphEndpoint {
                kind,
                node,
                topic: demangle(parts[9]),
                dds_type: parts[10].to_owned(),
                type_hash: parts[11].to_owned(),
            },
        ))
    }
}

/// The other nodes' endpoints on the bridge's topics, by token.
#[derive(Default)]
struct Graph {
    endpoints: HashMap<String, GraphEndpoint>,
}

/// Locks, recovering from a poisoned lock (a panicking callback must not wedge the bridge).
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl RosRobot {
    /// Opens the session, announces the node and its endpoints, and subscribes (module doc). It
    /// does not wait for any peer: an endpoint that is not up yet is retried in the background.
    pub fn open(cfg: &RosConfig) -> Result<RosRobot, BridgeError> {
        let namespace = keys::normalize_namespace(&cfg.namespace)?;
        keys::validate_node_name(&cfg.node_name)?;
        let fq = |topic: &str| keys::fully_qualified(&namespace, &cfg.node_name, topic);
        let cmd_topic = fq(&cfg.cmd_vel_topic)?;
        let (pose_topic, pose_type, kind) = match &cfg.pose_source {
            PoseSource::Odometry { topic } => (fq(topic)?, keys::ODOMETRY, PoseKind::Odometry),
            PoseSource::Tracker { topic } => {
                (fq(topic)?, keys::POSE_STAMPED, PoseKind::PoseStamped)
            }
        };
        let scan_topic = match &cfg.scan_topic {
            Some(t) => Some(fq(t)?),
            None => None,
        };

        let session = zenoh::open(cfg.zenoh_config()?).wait().map_err(zerr)?;
        let zid = session.zid();
        let node = NodeIdentity {
            domain_id: cfg.domain_id,
            session_id: zid.to_string(),
            node_id: 0,
            namespace,
            name: cfg.node_name.clone(),
        };
        let qos = keys::qos_chunk(true, 10);
        let own = zid.to_string();
        let graph = Arc::new(Mutex::new(Graph::default()));
        let graph_subscriber = {
            let graph = Arc::clone(&graph);
            let ours = [
                Some(cmd_topic.clone()),
                Some(pose_topic.clone()),
                scan_topic.clone(),
            ];
            session
                .liveliness()
                .declare_subscriber(format!("{}/{}/**", keys::ADMIN_SPACE, cfg.domain_id))
                .history(true)
                .callback(move |sample| {
                    let key = sample.key_expr().as_str();
                    let Some((zid, endpoint)) = GraphEndpoint::from_token(key) else {
                        return;
                    };
                    if zid == own || !ours.iter().flatten().any(|t| *t == endpoint.topic) {
                        return;
                    }
                    let verb = match endpoint.kind {
                        EndpointKind::Publisher => "publishes",
                        EndpointKind::Subscription => "subscribes to",
                    };
                    let mut graph = lock(&graph);
                    if sample.kind() == zenoh::sample::SampleKind::Delete {
                        if graph.endpoints.remove(key).is_some() {
                            tracing::info!(
                                node = %endpoint.node,
                                topic = %endpoint.topic,
                                "ROS graph: the node no longer {verb} the topic"
                            );
                        }
                    } else if graph
                        .endpoints
                        .insert(key.to_owned(), endpoint.clone())
                        .is_none()
                    {
                        tracing::info!(
                            node = %endpoint.node,
                            topic = %endpoint.topic,
                            r#type = %endpoint.dds_type,
                            hash = %endpoint.type_hash,
                            "ROS graph: the node {verb} the topic"
                        );
                    }
                })
                .wait()
                .map_err(zerr)?
        };
        let mut tokens = Vec::new();
        let mut token = |key: String| -> Result<(), BridgeError> {
            tracing::debug!(%key, "liveliness token");
            tokens.push(
                session
                    .liveliness()
                    .declare_token(key)
                    .wait()
                    .map_err(zerr)?,
            );
            Ok(())
        };
        // A subscription with `*` announces the hash of the distribution asked for (Jazzy's when
        // it is found from the graph).
        let announced = cfg.ros_distro.default_hash();
        token(keys::node_token(&node))?;
        token(keys::endpoint_token(
            &node,
            2,
            EndpointKind::Subscription,
            &pose_topic,
            &pose_type,
            announced,
            &qos,
        ))?;
        if let Some(t) = &scan_topic {
            token(keys::endpoint_token(
                &node,
                3,
                EndpointKind::Subscription,
                t,
                &keys::LASER_SCAN,
                announced,
                &qos,
            ))?;
        }
        let inbox = Arc::new(Inbox::default());

        let mut subscribers = Vec::new();
        let pose_filter = PoseFilter::new(
            kind,
            cfg.pose_frame_id.clone(),
            cfg.base_frame_id.clone(),
            cfg.max_message_bytes,
        );
        subscribers.push(subscribe(
            &session,
            cfg,
            &pose_topic,
            &pose_type,
            Arc::clone(&inbox),
            pose_filter,
            PoseFilter::accept,
            |inbox, pose| {
                *lock(&inbox.pose) = Some(pose);
                inbox.poses_accepted.fetch_add(1, Ordering::Relaxed);
            },
        )?);
        if let Some(t) = &scan_topic {
            let scan_filter = ScanFilter::new(cfg.scan_frame_id.clone(), cfg.max_message_bytes);
            subscribers.push(subscribe(
                &session,
                cfg,
                t,
                &keys::LASER_SCAN,
                Arc::clone(&inbox),
                scan_filter,
                ScanFilter::accept,
                |inbox, scan| *lock(&inbox.scan) = Some(scan),
            )?);
        }
        tracing::info!(
            cmd_vel = %cmd_topic,
            pose = %pose_topic,
            scan = ?scan_topic,
            zid = %zid,
            distro = ?cfg.ros_distro,
            "ROS side open"
        );
        let mut robot = RosRobot {
            session,
            cmd_vel: HashMap::new(),
            node,
            domain_id: cfg.domain_id,
            distro: cfg.ros_distro,
            graph,
            warned_unheard: None,
            inbox,
            sequence: AtomicI64::new(0),
            _subscribers: subscribers,
            _graph_subscriber: graph_subscriber,
            _tokens: tokens,
            topics: (cmd_topic, pose_topic, scan_topic),
        };
        robot.cmd_publisher(announced)?;
        Ok(robot)
    }

    /// The command publisher of hash chunk `hash`, declared (with its liveliness token) on first
    /// use.
    fn cmd_publisher(&mut self, hash: HashMatch) -> Result<&CmdPublisher, BridgeError> {
        if !self.cmd_vel.contains_key(&hash) {
            let entity = match hash {
                HashMatch::NotSupported => 4,
                _ => 1,
            };
            let key = keys::topic_key(self.domain_id, &self.topics.0, &keys::TWIST, hash);
            let token = keys::endpoint_token(
                &self.node,
                entity,
                EndpointKind::Publisher,
                &self.topics.0,
                &keys::TWIST,
                hash,
                &keys::qos_chunk(true, 10),
            );
            tracing::info!(%key, "commands go out on this key");
            let publisher = self.session.declare_publisher(key).wait().map_err(zerr)?;
            let token = self
                .session
                .liveliness()
                .declare_token(token)
                .wait()
                .map_err(zerr)?;
            let mut gid = self.session.zid().to_le_bytes();
            gid[15] ^= entity as u8;
            self.cmd_vel.insert(
                hash,
                CmdPublisher {
                    publisher,
                    gid,
                    _token: token,
                },
            );
        }
        Ok(&self.cmd_vel[&hash])
    }

    /// Every other node's publisher or subscription on the bridge's topics, as the graph
    /// shows them now.
    pub fn graph(&self) -> Vec<GraphEndpoint> {
        let mut v: Vec<_> = lock(&self.graph).endpoints.values().cloned().collect();
        v.sort_by(|a, b| (&a.topic, &a.node).cmp(&(&b.topic, &b.node)));
        v
    }

    /// The subscriptions of the command topic in the graph.
    pub fn cmd_subscribers(&self) -> Vec<GraphEndpoint> {
        self.graph()
            .into_iter()
            .filter(|e| e.kind == EndpointKind::Subscription && e.topic == self.topics.0)
            .collect()
    }

    /// The hash chunks the commands go out with now: those of the robot's `cmd_vel`
    /// subscriptions of type Twist (with [`RosDistro::Auto`]; the Jazzy hash while none is
    /// seen), or the one of the distribution asked for.
    pub fn cmd_hashes(&self) -> Vec<HashMatch> {
        if self.distro != RosDistro::Auto {
            return vec![self.distro.default_hash()];
        }
        let mut hashes = Vec::new();
        for e in self.cmd_subscribers() {
            let hash = if e.dds_type != keys::TWIST.dds_name {
                None
            } else if e.type_hash == keys::TYPE_HASH_NOT_SUPPORTED {
                Some(HashMatch::NotSupported)
            } else if e.type_hash == keys::TWIST.type_hash {
                Some(HashMatch::Exact)
            } else {
                None
            };
            if let Some(h) = hash.filter(|h| !hashes.contains(h)) {
                hashes.push(h);
            }
        }
        if hashes.is_empty() {
            hashes.push(HashMatch::Exact);
        }
        hashes
    }

    /// The newest acceptable pose received so far (it stays the same, `received` included, while
    /// nothing newer arrives: the caller judges staleness from `received` or `stamp_ns`).
    pub fn latest_pose(&mut self) -> Option<StampedPose> {
        *lock(&self.inbox.pose)
    }

    /// The newest acceptable scan received so far.
    pub fn latest_scan(&mut self) -> Option<Scan> {
        lock(&self.inbox.scan).clone()
    }

    /// Publishes a `geometry_msgs/Twist` (`linear.x` m/s, `angular.z` rad/s, the rest 0) on the
    /// command topic, with rmw_zenoh's attachment.
    pub fn send_cmd_vel(&mut self, linear_x: f64, angular_z: f64) -> Result<(), BridgeError> {
        if !(linear_x.is_finite() && angular_z.is_finite()) {
            return Err(BridgeError::NonFiniteCommand {
                linear_x,
                angular_z,
            });
        }
        let twist = Twist {
            linear: Vector3 {
                x: linear_x,
                y: 0.0,
                z: 0.0,
            },
            angular: Vector3 {
                x: 0.0,
                y: 0.0,
                z: angular_z,
            },
        };
        self.warn_if_unheard();
        let sequence_number = self.sequence.fetch_add(1, Ordering::Relaxed) + 1;
        let payload = twist.to_cdr();
        for hash in self.cmd_hashes() {
            let p = self.cmd_publisher(hash)?;
            let attachment = Attachment {
                sequence_number,
                source_timestamp_ns: now_ns(),
                source_gid: p.gid,
            };
            p.publisher
                .put(payload.clone())
                .attachment(attachment.to_bytes().to_vec())
                .wait()
                .map_err(zerr)?;
        }
        Ok(())
    }

    /// Warns, at most every 5 s, while no subscription of the command topic that the bridge
    /// can reach (of type Twist, a hash it speaks) is in the graph.
    fn warn_if_unheard(&mut self) {
        let subscribers = self.cmd_subscribers();
        let reached = subscribers.iter().any(|e| {
            e.dds_type == keys::TWIST.dds_name
                && match self.distro {
                    RosDistro::Humble => e.type_hash == keys::TYPE_HASH_NOT_SUPPORTED,
                    RosDistro::Hashed => e.type_hash == keys::TWIST.type_hash,
                    RosDistro::Auto => {
                        e.type_hash == keys::TYPE_HASH_NOT_SUPPORTED
                            || e.type_hash == keys::TWIST.type_hash
                    }
                }
        });
        if reached {
            if self.warned_unheard.take().is_some() {
                tracing::info!(topic = %self.topics.0, "the commands have a subscriber again");
            }
            return;
        }
        if self
            .warned_unheard
            .is_some_and(|at| at.elapsed() < std::time::Duration::from_secs(5))
        {
            return;
        }
        self.warned_unheard = Some(Instant::now());
        if subscribers.is_empty() {
            tracing::warn!(
                topic = %self.topics.0,
                "nobody in the ROS graph subscribes to the commands the bridge sends"
            );
        } else {
            tracing::warn!(
                topic = %self.topics.0,
                found = ?subscribers,
                distro = ?self.distro,
                "the command topic's subscribers expect another type or type hash"
            );
        }
    }

    /// How many poses were accepted so far (each replaced the one before).
    pub fn poses_accepted(&self) -> u64 {
        self.inbox.poses_accepted.load(Ordering::Relaxed)
    }

    /// What was refused so far, by reason.
    pub fn rejections(&self) -> &Rejections {
        &self.inbox.rejections
    }

    /// The fully qualified command, pose and scan topics.
    pub fn topics(&self) -> (&str, &str, Option<&str>) {
        (&self.topics.0, &self.topics.1, self.topics.2.as_deref())
    }

    /// The Zenoh session id (hex), as it appears in the liveliness tokens.
    pub fn session_id(&self) -> String {
        self.session.zid().to_string()
    }
}

/// Declares the subscriber of one topic: rate limit, then `filter`, then `store`; every refusal
/// counted and logged.
#[allow(clippy::too_many_arguments)]
fn subscribe<F, T>(
    session: &zenoh::Session,
    cfg: &RosConfig,
    fq_topic: &str,
    ty: &MessageType,
    inbox: Arc<Inbox>,
    filter: F,
    accept: fn(&mut F, &[u8], Instant) -> Result<T, Rejection>,
    store: fn(&Inbox, T),
) -> Result<zenoh::pubsub::Subscriber<()>, BridgeError>
where
    F: Send + 'static,
    T: 'static,
{
    let key = keys::topic_key(cfg.domain_id, fq_topic, ty, cfg.hash_match);
    let topic = fq_topic.to_owned();
    let state = Mutex::new((RateLimiter::new(cfg.max_rate_hz), filter));
    let max_bytes = cfg.max_message_bytes;
    session
        .declare_subscriber(key)
        .callback(move |sample| {
            let now = Instant::now();
            let mut st = lock(&state);
            let (rate, filter) = &mut *st;
            let len = sample.payload().len();
            let result = if !rate.allow(now) {
                Err(Rejection {
                    reason: RejectReason::Flood,
                    detail: "over the configured rate".to_owned(),
                })
            } else if len > max_bytes {
                Err(Rejection {
                    reason: RejectReason::Oversized,
                    detail: format!("{len} bytes, at most {max_bytes} accepted"),
                })
            } else {
                accept(filter, &sample.payload().to_bytes(), now)
            };
            match result {
                Ok(v) => store(&inbox, v),
                Err(r) => inbox.rejections.record(&topic, &r),
            }
        })
        .wait()
        .map_err(zerr)
}
