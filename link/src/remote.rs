//! Agents on other hosts: the agent link over Zenoh, for robots whose brains run where the
//! world's shared memory is not (`cogswarm run --remote 30-59`, `cogswarm agent --connect`).
//!
//! The world listens on Zenoh endpoints ([`RemoteGate`], inside `WorldHub`); a remote agent
//! ([`RemoteAgent`]) connects to one as a Zenoh client (it talks to the world alone, never to the
//! other agents). Both send the frames of [`crate::frames`], the socket peer's bytes, on these
//! key expressions (`<run>` is the run id):
//!
//! | key | from | what |
//! | --- | --- | --- |
//! | `cogswarm/<run>/up/<K>` | agent of robot K | its join (sealed with the secret, which it does not carry), then one command and pose per tick |
//! | `cogswarm/<run>/down/<K>` | world | the join's answer (addressed to the agent's node id), each tick's frame, the end |
//! | `cogswarm/<run>/alive/<K>/<node>` | agent | liveliness token: the agent lives |
//! | `cogswarm/<run>/world` | world | liveliness token: the world lives |
//!
//! The same checks as on iceoryx2 hold: the run tag and protocol of every message, the secret
//! at the join, one agent per robot, and a command taken only from the node the robot's join
//! admitted. A remote agent is *dead* once its liveliness token is gone: at once when its process
//! dies (its session closes), within the Zenoh lease when its host drops off the network.
//!
//! Security: nothing crosses a network in clear. A `tcp/` endpoint is accepted on loopback
//! only; any other must be `tls/` with a CA, a certificate and a key ([`TlsFiles`]): the world
//! and every agent authenticate each other (mutual TLS). A certificate lets a party into the
//! Zenoh network, where it could read and put on any key: so the certificate is not what lets
//! it drive a robot. Every message, both ways, is *sealed*: it ends in a MAC ([`SEAL_LEN`]
//! bytes of HMAC-SHA-256) keyed by the run's id and secret, over the direction, the robot and
//! the bytes ([`LinkKey`]). The secret itself is never sent, not even inside TLS: a join proves
//! it by its seal. The world drops an unsealed message and counts it (`dropped.unsealed`); an
//! agent ignores an unsealed frame and takes tick frames in increasing tick order only, so a
//! frame replayed from earlier in the run is ignored too. A join is answered only once the
//! agent's liveliness token is seen, so a join replayed from a dead agent admits nobody. And the
//! world's session refuses, on arrival, what only the world may say (anything put on `down/`, a
//! `world` token), and passes an agent's `up/` messages to no one else ([`access_control`]).
//! Multicast scouting is always off: only the endpoints given are contacted.

use crate::frames::{
    agent_message, agent_message_bytes, begin, read_tick, seal, write_tick, FrameNext, SentPoses,
    FRAME_END, FRAME_JOINED, FRAME_REFUSED, FRAME_TICK,
};
use crate::run::run_tag;
use crate::{JoinError, Joined, TransportError};
use hmac::{Hmac, Mac};
use proto::wire::{join_id, split_id, AgentMessage, DropCounts, WireHeader, KIND_JOIN};
use proto::{Command, PeerPose, Perception, Scenario};
use sha2::{Digest, Sha256};
use std::collections::HashSet;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SampleKind};
use zenoh::Wait;

/// The Zenoh lease of a remote link by default (ms): a host that drops off the network is seen
/// gone within it.
pub const DEFAULT_LEASE_MS: u64 = 3000;

/// The certificates of a TLS endpoint: the CA that signed every party's certificate, and this
/// party's certificate and private key (PEM files).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TlsFiles {
    pub ca: PathBuf,
    pub certificate: PathBuf,
    pub key: PathBuf,
}

impl TlsFiles {
    /// The TLS files of the `--tls-ca`, `--tls-cert` and `--tls-key` flags: all three or none.
    pub fn from_flags(
        ca: Option<PathBuf>,
        certificate: Option<PathBuf>,
        key: Option<PathBuf>,
    ) -> Result<Option<TlsFiles>, TransportError> {
        match (ca, certificate, key) {
            (None, None, None) => Ok(None),
            (Some(ca), Some(certificate), Some(key)) => Ok(Some(TlsFiles {
                ca,
                certificate,
                key,
            })),
            _ => Err(TransportError::Protocol(
                "TLS needs all of --tls-ca, --tls-cert and --tls-key".into(),
            )),
        }
    }
}

/// Where and how a remote link talks: the endpoints (the world listens on them, an agent
/// connects to them), TLS, and the lease.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RemoteEndpoints {
    /// Zenoh locators, `tcp/HOST:PORT` (loopback only) or `tls/HOST:PORT`.
    pub endpoints: Vec<String>,
    pub tls: Option<TlsFiles>,
    /// The Zenoh lease (ms).
    pub lease_ms: u64,
}

impl RemoteEndpoints {
    pub fn new(endpoints: Vec<String>, tls: Option<TlsFiles>) -> RemoteEndpoints {
        RemoteEndpoints {
            endpoints,
            tls,
            lease_ms: DEFAULT_LEASE_MS,
        }
    }

    /// Checks the endpoints: well formed, `tcp/` on loopback only, `tls/` with its certificates
    /// (readable files). The error names the endpoint or file and says what to do.
    pub fn check(&self) -> Result<(), TransportError> {
        let bad = |reason: String| TransportError::Protocol(reason);
        if self.endpoints.is_empty() {
            return Err(bad("no Zenoh endpoint given".into()));
        }
        if !(100..=600_000).contains(&self.lease_ms) {
            return Err(bad(format!(
                "a Zenoh lease of {} ms: it must lie in 100..=600000",
                self.lease_ms
            )));
        }
        for e in &self.endpoints {
            let Some((scheme, address)) = e.split_once('/') else {
                return Err(bad(format!(
                    "endpoint {e:?} is not of the form PROTO/HOST:PORT (tls/10.0.0.1:7447)"
                )));
            };
            let host = address.rsplit_once(':').map(|(h, _)| h).unwrap_or("");
            if host.is_empty() || e.contains(['"', '\\', '#', '?']) {
                return Err(bad(format!(
                    "endpoint {e:?} is not of the form PROTO/HOST:PORT (tls/10.0.0.1:7447)"
                )));
            }
            match scheme {
                "tcp" if is_loopback(host) => {}
                "tcp" => {
                    return Err(bad(format!(
                        "endpoint {e:?}: plain tcp/ is for loopback only (nothing crosses a \
                         network in clear): use tls/{address} with --tls-ca, --tls-cert and \
                         --tls-key"
                    )))
                }
                "tls" if self.tls.is_none() => {
                    return Err(bad(format!(
                        "endpoint {e:?} needs its certificates: --tls-ca, --tls-cert and --tls-key"
                    )))
                }
                "tls" => {}
                other => {
                    return Err(bad(format!(
                        "endpoint {e:?}: protocol {other:?} is not served (tcp/ on loopback, or \
                         tls/)"
                    )))
                }
            }
        }
        if let Some(tls) = &self.tls {
            for (what, path) in [
                ("--tls-ca", &tls.ca),
                ("--tls-cert", &tls.certificate),
                ("--tls-key", &tls.key),
            ] {
                std::fs::File::open(path)
                    .map_err(|e| bad(format!("{what} {}: cannot be read: {e}", path.display())))?;
            }
        }
        Ok(())
    }

    /// The Zenoh configuration: listening (the world) or connecting as a client (an agent,
    /// which gives up after `connect_timeout`), multicast scouting off, the lease, and mutual
    /// TLS when certificates are given.
    pub fn config(
        &self,
        listen: bool,
        connect_timeout: Duration,
    ) -> Result<zenoh::Config, TransportError> {
        self.check()?;
        let mut c = zenoh::Config::default();
        let set = |c: &mut zenoh::Config, key: &str, value: String| {
            c.insert_json5(key, &value)
                .map_err(|e| TransportError::Protocol(format!("zenoh config {key} = {value}: {e}")))
        };
        set(
            &mut c,
            "mode",
            if listen { "\"peer\"" } else { "\"client\"" }.into(),
        )?;
        set(&mut c, "scouting/multicast/enabled", "false".into())?;
        set(&mut c, "scouting/gossip/enabled", "false".into())?;
        let endpoints = format!("{:?}", self.endpoints);
        if listen {
            set(&mut c, "listen/endpoints", endpoints)?;
            set(&mut c, "connect/endpoints", "[]".into())?;
        } else {
            set(&mut c, "connect/endpoints", endpoints)?;
            set(&mut c, "listen/endpoints", "[]".into())?;
            // Retry until the connect timeout (the world may not listen yet), then fail: a
            // handshake that never succeeds (a certificate the world's CA did not sign) ends
            // in an error, not a wait without end.
            set(
                &mut c,
                "connect/timeout_ms",
                connect_timeout.as_millis().max(1).to_string(),
            )?;
            set(&mut c, "connect/exit_on_failure", "true".into())?;
        }
        set(&mut c, "transport/link/tx/lease", self.lease_ms.to_string())?;
        set(&mut c, "transport/link/tx/keep_alive", "4".into())?;
        if let Some(tls) = &self.tls {
            let path = |p: &PathBuf| format!("{:?}", p.display().to_string());
            set(
                &mut c,
                "transport/link/tls/root_ca_certificate",
                path(&tls.ca),
            )?;
            set(&mut c, "transport/link/tls/enable_mtls", "true".into())?;
            let (key, certificate) = if listen {
                ("listen_private_key", "listen_certificate")
            } else {
                ("connect_private_key", "connect_certificate")
            };
            set(&mut c, &format!("transport/link/tls/{key}"), path(&tls.key))?;
            set(
                &mut c,
                &format!("transport/link/tls/{certificate}"),
                path(&tls.certificate),
            )?;
        }
        Ok(c)
    }
}

// An agent reads a tick frame's tick from its first 8 bytes.
const _: () = assert!(std::mem::offset_of!(Perception, tick) == 0);

/// The length of a message's seal (bytes of HMAC-SHA-256).
pub const SEAL_LEN: usize = 16;
const TO_WORLD: u8 = b'u';
const TO_AGENT: u8 = b'd';

/// The key that seals the messages of one run's remote link: derived from the run id and the
/// run's secret (`COGSWARM_RUN_SECRET`), known to the world and to the remote agents, never
/// sent.
#[derive(Clone)]
pub struct LinkKey(Hmac<Sha256>);

impl LinkKey {
    pub fn new(run_id: &str, secret: u64) -> LinkKey {
        let mut derived = Sha256::new();
        derived.update(b"cogswarm remote link v1\0");
        derived.update(run_id.as_bytes());
        derived.update([0]);
        derived.update(secret.to_le_bytes());
        // HMAC takes a key of any length: this cannot fail.
        LinkKey(
            Hmac::new_from_slice(&derived.finalize()).expect("HMAC-SHA-256 takes a 32-byte key"),
        )
    }

    fn mac(&self, direction: u8, robot: u32, bytes: &[u8]) -> Hmac<Sha256> {
        let mut mac = self.0.clone();
        mac.update(&[direction]);
        mac.update(&robot.to_le_bytes());
        mac.update(bytes);
        mac
    }

    /// Appends the seal of `out` (sent towards `direction`, about `robot`) to it.
    fn seal(&self, direction: u8, robot: u32, out: &mut Vec<u8>) {
        let tag = self.mac(direction, robot, out).finalize().into_bytes();
        out.extend_from_slice(&tag[..SEAL_LEN]);
    }

    /// The bytes of a sealed message without their seal, if the seal verifies (compared in
    /// constant time).
    fn open<'a>(&self, direction: u8, robot: u32, sealed: &'a [u8]) -> Option<&'a [u8]> {
        let cut = sealed.len().checked_sub(SEAL_LEN)?;
        let (bytes, tag) = sealed.split_at(cut);
        self.mac(direction, robot, bytes)
            .verify_truncated_left(tag)
            .ok()
            .map(|()| bytes)
    }
}

fn is_loopback(host: &str) -> bool {
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host == "localhost"
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// The world's access control over what its session routes for the run `run_id`: whatever a
/// connected party puts on an agent's `down/` key, or a `world` token it declares, is refused on
/// arrival (only the world speaks to agents, and it does so from inside its own session); an
/// agent's message on `up/` goes to the world alone, never on to another party. Everything
/// else is allowed. The seals make a forgery useless; this keeps it from reaching anyone.
fn access_control(run_id: &str) -> String {
    format!(
        r#"{{
  enabled: true,
  default_permission: "allow",
  rules: [
    {{ id: "frames-from-the-world-only", permission: "deny", flows: ["ingress"],
       messages: ["put", "delete"], key_exprs: ["cogswarm/{run_id}/down/**"] }},
    {{ id: "the-world-token-is-the-worlds", permission: "deny", flows: ["ingress"],
       messages: ["liveliness_token"], key_exprs: ["cogswarm/{run_id}/world"] }},
    {{ id: "agents-speak-to-the-world-only", permission: "deny", flows: ["egress"],
       messages: ["put", "delete"], key_exprs: ["cogswarm/{run_id}/up/**"] }},
  ],
  subjects: [{{ id: "every-connected-party" }}],
  policies: [{{
    rules: ["frames-from-the-world-only", "the-world-token-is-the-worlds",
            "agents-speak-to-the-world-only"],
    subjects: ["every-connected-party"],
  }}],
}}"#
    )
}

fn zerr(what: &str) -> impl Fn(zenoh::Error) -> TransportError + '_ {
    move |e| TransportError::Protocol(format!("zenoh: {what}: {e}"))
}

fn up_prefix(run_id: &str) -> String {
    format!("cogswarm/{run_id}/up/")
}

fn up_key(run_id: &str, robot: u32) -> String {
    format!("{}{robot}", up_prefix(run_id))
}

fn down_key(run_id: &str, robot: u32) -> String {
    format!("cogswarm/{run_id}/down/{robot}")
}

fn alive_key(run_id: &str, robot: u32, node: u128) -> String {
    format!("cogswarm/{run_id}/alive/{robot}/{node:032x}")
}

fn world_key(run_id: &str) -> String {
    format!("cogswarm/{run_id}/world")
}

/// The node id at the end of an agent's liveliness key.
fn node_of_alive_key(key: &str) -> Option<u128> {
    u128::from_str_radix(key.rsplit('/').next()?, 16).ok()
}

/// A fresh random node id for a remote agent (its Zenoh session's id, widened).
fn fresh_node(session: &zenoh::Session) -> u128 {
    let zid = u128::from_le_bytes(session.zid().to_le_bytes());
    zid ^ (u128::from(crate::secret::fresh_secret()) << 64)
}

/// A remote agent's message, as the world's gate received it.
#[derive(Clone, Copy, Debug)]
pub struct RemoteMessage {
    pub message: AgentMessage,
    /// The agent's node (its join's id, carried on every message).
    pub node: u128,
    /// Whether its seal verified with the run's key. Only a join comes through unsealed (to be
    /// refused: its agent holds another secret); an unsealed command is dropped by the gate.
    pub sealed: bool,
}

/// The world's side of the remote agents: one Zenoh session listening on the run's endpoints.
pub struct RemoteGate {
    /// `cogswarm/<run>/up/`: what the key of every agent's message starts with, before its robot.
    up_prefix: String,
    key: LinkKey,
    robots: Vec<u32>,
    down: Vec<Option<Publisher<'static>>>,
    up: Subscriber<FifoChannelHandler<Sample>>,
    alive_in: Subscriber<FifoChannelHandler<Sample>>,
    alive: HashSet<u128>,
    /// Messages taken while waiting, handed out by the next [`RemoteGate::receive`].
    pending: Vec<RemoteMessage>,
    told_dead: Vec<bool>,
    frame: Vec<u8>,
    _world_token: LivelinessToken,
    _session: zenoh::Session,
}

impl RemoteGate {
    /// Opens the world's Zenoh session on `endpoints` for the robots `remote` of a run of
    /// `robots`, whose agents join with `secret`.
    pub fn open(
        run_id: &str,
        robots: usize,
        remote: &[u32],
        endpoints: &RemoteEndpoints,
        secret: u64,
    ) -> Result<RemoteGate, TransportError> {
        if let Some(&k) = remote.iter().find(|&&k| k as usize >= robots) {
            return Err(TransportError::Protocol(format!(
                "remote robot {k}: no such robot (robots are 0..{robots})"
            )));
        }
        let mut sorted = remote.to_vec();
        sorted.sort_unstable();
        if let Some(pair) = sorted.windows(2).find(|w| w[0] == w[1]) {
            return Err(TransportError::Protocol(format!(
                "remote robot {} named twice",
                pair[0]
            )));
        }
        let mut config = endpoints.config(true, Duration::ZERO)?;
        let acl = access_control(run_id);
        config
            .insert_json5("access_control", &acl)
            .map_err(|e| TransportError::Protocol(format!("zenoh access control {acl}: {e}")))?;
        let session = zenoh::open(config)
            .wait()
            .map_err(zerr("open the world's session"))?;
        let mut down: Vec<Option<Publisher<'static>>> = (0..robots).map(|_| None).collect();
        for &k in remote {
            down[k as usize] = Some(
                session
                    .declare_publisher(down_key(run_id, k))
                    .congestion_control(CongestionControl::Block)
                    .express(true)
                    .wait()
                    .map_err(zerr("declare a down publisher"))?,
            );
        }
        let capacity = 4 * remote.len().max(16);
        let up = session
            .declare_subscriber(format!("{}*", up_prefix(run_id)))
            .with(FifoChannel::new(capacity))
            .wait()
            .map_err(zerr("subscribe to the agents"))?;
        let alive_in = session
            .liveliness()
            .declare_subscriber(format!("cogswarm/{run_id}/alive/**"))
            .history(true)
            .with(FifoChannel::new(capacity))
            .wait()
            .map_err(zerr("subscribe to the agents' liveliness"))?;
        let world_token = session
            .liveliness()
            .declare_token(world_key(run_id))
            .wait()
            .map_err(zerr("declare the world's liveliness"))?;
        tracing::info!(run_id, endpoints = ?endpoints.endpoints, remote = remote.len(), "serving remote agents over Zenoh");
        Ok(RemoteGate {
            up_prefix: up_prefix(run_id),
            key: LinkKey::new(run_id, secret),
            robots: remote.to_vec(),
            told_dead: vec![false; robots],
            down,
            up,
            alive_in,
            alive: HashSet::new(),
            pending: Vec::new(),
            frame: Vec::new(),
            _world_token: world_token,
            _session: session,
        })
    }

    /// Whether `robot`'s agent is remote.
    pub fn is_remote(&self, robot: usize) -> bool {
        self.down.get(robot).is_some_and(Option::is_some)
    }

    /// The remote robots.
    pub fn robots(&self) -> &[u32] {
        &self.robots
    }

    fn decode(&self, sample: &Sample, drops: &mut DropCounts) -> Option<RemoteMessage> {
        let bytes = sample.payload().to_bytes();
        // The key names the robot: a message for another robot on it is not this robot's.
        let key_robot = sample
            .key_expr()
            .as_str()
            .strip_prefix(self.up_prefix.as_str())
            .and_then(|k| k.parse::<u32>().ok());
        let Some(robot) = key_robot else {
            drops.wrong_robot += 1;
            return None;
        };
        let opened = self.key.open(TO_WORLD, robot, &bytes);
        let plain = bytes.len().checked_sub(SEAL_LEN).map(|cut| &bytes[..cut]);
        let Some(message) = opened.or(plain).and_then(agent_message) else {
            drops.malformed += 1;
            return None;
        };
        if robot != message.header.robot_id {
            drops.wrong_robot += 1;
            return None;
        }
        let sealed = opened.is_some();
        if !sealed && message.header.kind != KIND_JOIN {
            drops.unsealed += 1;
            return None;
        }
        Some(RemoteMessage {
            message,
            node: join_id(message.node_id),
            sealed,
        })
    }

    /// Every message received since the last call (the oldest first).
    pub fn receive(&mut self, out: &mut Vec<RemoteMessage>, drops: &mut DropCounts) {
        out.append(&mut self.pending);
        while let Ok(Some(sample)) = self.up.try_recv() {
            if let Some(m) = self.decode(&sample, drops) {
                out.push(m);
            }
        }
    }

    /// Waits up to `timeout` for a message (kept for the next [`RemoteGate::receive`]).
    pub fn wait(&mut self, timeout: Duration, drops: &mut DropCounts) {
        if let Ok(Some(sample)) = self.up.recv_timeout(timeout) {
            if let Some(m) = self.decode(&sample, drops) {
                self.pending.push(m);
            }
        }
    }

    /// Whether the agent whose node is `node` still holds its liveliness token.
    pub fn alive(&mut self, node: u128) -> bool {
        while let Ok(Some(sample)) = self.alive_in.try_recv() {
            let Some(id) = node_of_alive_key(sample.key_expr().as_str()) else {
                continue;
            };
            match sample.kind() {
                SampleKind::Put => self.alive.insert(id),
                SampleKind::Delete => self.alive.remove(&id),
            };
        }
        self.alive.contains(&node)
    }

    /// Sends `frame` to `robot`'s agent, sealed.
    fn send_down(&self, robot: u32, frame: &[u8]) -> Result<(), TransportError> {
        match self.down.get(robot as usize).and_then(Option::as_ref) {
            Some(publisher) => {
                let mut sealed = Vec::with_capacity(frame.len() + SEAL_LEN);
                sealed.extend_from_slice(frame);
                self.key.seal(TO_AGENT, robot, &mut sealed);
                publisher
                    .put(sealed)
                    .wait()
                    .map_err(zerr("send to a remote agent"))
            }
            None => Err(TransportError::Protocol(format!(
                "robot {robot} is not remote"
            ))),
        }
    }

    /// Answers the join of the agent `node` for `robot`: accepted from `tick` with the
    /// scenario, or refused with the reason.
    pub fn answer_join(
        &mut self,
        robot: u32,
        node: u128,
        answer: Result<(u64, &str), &str>,
    ) -> Result<(), TransportError> {
        let mut frame = std::mem::take(&mut self.frame);
        match answer {
            Ok((tick, scenario_toml)) => {
                begin(&mut frame, FRAME_JOINED);
                frame.extend_from_slice(&node.to_le_bytes());
                frame.extend_from_slice(&tick.to_le_bytes());
                frame.extend_from_slice(scenario_toml.as_bytes());
                self.told_dead[robot as usize] = false;
            }
            Err(reason) => {
                begin(&mut frame, FRAME_REFUSED);
                frame.extend_from_slice(&node.to_le_bytes());
                frame.extend_from_slice(reason.as_bytes());
            }
        }
        seal(&mut frame);
        let sent = self.send_down(robot, &frame);
        self.frame = frame;
        sent
    }

    /// Sends `robot` its tick frame: its perception and the peers' poses it needs. A perception
    /// of a dead body is sent once.
    pub fn send_tick(
        &mut self,
        perception: &Perception,
        published: &[PeerPose],
    ) -> Result<(), TransportError> {
        let robot = perception.robot_id;
        if perception.alive == 0 {
            if self.told_dead[robot as usize] {
                return Ok(());
            }
            self.told_dead[robot as usize] = true;
        }
        let mut frame = std::mem::take(&mut self.frame);
        write_tick(&mut frame, perception, published);
        let sent = self.send_down(robot, &frame);
        self.frame = frame;
        sent
    }

    /// Tells every remote agent the run is over after `ticks` ticks.
    pub fn send_end(&mut self, ticks: u64) -> Result<(), TransportError> {
        let mut frame = std::mem::take(&mut self.frame);
        begin(&mut frame, FRAME_END);
        frame.extend_from_slice(&ticks.to_le_bytes());
        seal(&mut frame);
        let mut result = Ok(());
        for &k in &self.robots {
            if let Err(e) = self.send_down(k, &frame) {
                result = Err(e);
            }
        }
        self.frame = frame;
        result
    }
}

/// How a remote agent joins.
#[derive(Clone, Debug)]
pub struct RemoteJoin {
    pub run_id: String,
    pub robot: u32,
    /// The secret the run admits remote agents with (the user's `COGSWARM_RUN_SECRET`).
    pub secret: u64,
    pub endpoints: RemoteEndpoints,
    /// Give up joining after this long.
    pub connect_timeout: Duration,
    /// Look whether the world lives after this long without a frame.
    pub world_timeout: Duration,
    /// A refused join is asked again for this long (a restarted agent whose world has not yet
    /// seen its predecessor's crash); zero: a refusal is final.
    pub rejoin_for: Duration,
}

/// One robot's agent on another host, over Zenoh: joined, then stepping in lockstep.
pub struct RemoteAgent {
    robot: u32,
    tag: u64,
    key: LinkKey,
    node: u128,
    /// The last tick whose frame was taken: a frame of an earlier tick is a replay.
    last_tick: Option<u64>,
    /// Frames ignored: unsealed (or sealed with another key), and replayed.
    unsealed_frames: u64,
    replayed_frames: u64,
    world_timeout: Duration,
    up: Publisher<'static>,
    down: Subscriber<FifoChannelHandler<Sample>>,
    world_alive: Subscriber<FifoChannelHandler<Sample>>,
    world_seen: bool,
    perception: Perception,
    peers: SentPoses,
    _token: LivelinessToken,
    _session: zenoh::Session,
}

impl RemoteAgent {
    /// Connects to the world's endpoints, shows its liveliness, asks for the body of the robot
    /// with the secret (again every 200 ms until the world answers), and returns the scenario.
    pub fn join(options: &RemoteJoin) -> Result<(RemoteAgent, Joined), JoinError> {
        let RemoteJoin { run_id, robot, .. } = options;
        let robot = *robot;
        let session = zenoh::open(options.endpoints.config(false, options.connect_timeout)?)
            .wait()
            .map_err(|e| {
                TransportError::Protocol(format!(
                    "zenoh: cannot reach the world at {:?} within {} s (is it listening, and do \
                     both sides trust each other's certificates?): {e}",
                    options.endpoints.endpoints,
                    options.connect_timeout.as_secs()
                ))
            })?;
        let node = fresh_node(&session);
        let down = session
            .declare_subscriber(down_key(run_id, robot))
            .with(FifoChannel::new(64))
            .wait()
            .map_err(zerr("subscribe to the world"))?;
        let world_alive = session
            .liveliness()
            .declare_subscriber(world_key(run_id))
            .history(true)
            .with(FifoChannel::new(16))
            .wait()
            .map_err(zerr("subscribe to the world's liveliness"))?;
        let up = session
            .declare_publisher(up_key(run_id, robot))
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(zerr("declare the command publisher"))?;
        let token = session
            .liveliness()
            .declare_token(alive_key(run_id, robot, node))
            .wait()
            .map_err(zerr("declare the agent's liveliness"))?;
        let tag = run_tag(run_id);
        let mut agent = RemoteAgent {
            robot,
            tag,
            key: LinkKey::new(run_id, options.secret),
            node,
            last_tick: None,
            unsealed_frames: 0,
            replayed_frames: 0,
            world_timeout: options.world_timeout,
            up,
            down,
            world_alive,
            world_seen: false,
            perception: Perception::empty(robot, 0),
            peers: SentPoses::default(),
            _token: token,
            _session: session,
        };
        // The secret is not sent: the join's seal proves it.
        let join = AgentMessage {
            header: WireHeader::new(KIND_JOIN, tag, 0, robot),
            node_id: split_id(node),
            ..AgentMessage::default()
        };
        let started = Instant::now();
        let until = started + options.connect_timeout;
        let mut next_join = Instant::now();
        let joined = loop {
            let now = Instant::now();
            if now > until {
                return Err(TransportError::Protocol(format!(
                    "zenoh: no answer to the join of robot {robot} from the world at {:?} \
                     within {} s",
                    options.endpoints.endpoints,
                    options.connect_timeout.as_secs()
                ))
                .into());
            }
            if now >= next_join {
                agent.put(&join)?;
                next_join = now + Duration::from_millis(200);
            }
            let Ok(Some(sample)) = agent.down.recv_timeout(next_join - Instant::now()) else {
                continue;
            };
            let sealed = sample.payload().to_bytes();
            let opened = agent.key.open(TO_AGENT, robot, &sealed);
            let plain = sealed.len().checked_sub(SEAL_LEN).map(|cut| &sealed[..cut]);
            let Some((kind, body)) = opened.or(plain).and_then(frame_body) else {
                continue;
            };
            let addressed = body.len() >= 16
                && u128::from_le_bytes(body[..16].try_into().expect("16 bytes")) == node;
            if opened.is_none() {
                // The world seals with the run's secret: an answer to this agent that does not
                // verify comes from a world with another secret (or from a party without one).
                if addressed && kind == FRAME_REFUSED && started.elapsed() >= options.rejoin_for {
                    return Err(JoinError::Refused {
                        robot,
                        reason: "the world's answer is not sealed with this agent's secret: the \
                                 run's secret does not match (COGSWARM_RUN_SECRET)"
                            .into(),
                    });
                }
                tracing::debug!(robot, kind, "an unsealed frame ignored");
                continue;
            }
            match kind {
                FRAME_JOINED if addressed && body.len() >= 24 => {
                    let tick = u64::from_le_bytes(body[16..24].try_into().expect("8 bytes"));
                    let toml = std::str::from_utf8(&body[24..]).map_err(|_| {
                        TransportError::Protocol("zenoh: the scenario is not UTF-8".into())
                    })?;
                    break Joined {
                        scenario: Scenario::from_toml_str(toml, "the world's scenario")?,
                        first_tick: tick,
                    };
                }
                FRAME_REFUSED if addressed && started.elapsed() < options.rejoin_for => {
                    tracing::debug!(
                        robot,
                        reason = %String::from_utf8_lossy(&body[16..]),
                        "join refused: asking again"
                    );
                }
                FRAME_REFUSED if addressed => {
                    return Err(JoinError::Refused {
                        robot,
                        reason: String::from_utf8_lossy(&body[16..]).into_owned(),
                    })
                }
                // Another agent's answer, or a tick frame before ours came: not for us.
                _ => {}
            }
        };
        agent.perception = Perception::empty(robot, joined.scenario.goal_types());
        tracing::info!(robot, run_id, "joined over Zenoh");
        Ok((agent, joined))
    }

    /// Sends `message` to the world, sealed.
    fn put(&self, message: &AgentMessage) -> Result<(), TransportError> {
        let mut bytes = Vec::new();
        agent_message_bytes(&mut bytes, message);
        self.key.seal(TO_WORLD, self.robot, &mut bytes);
        self.up.put(bytes).wait().map_err(zerr("send to the world"))
    }

    /// Whether the world's liveliness token is gone (it was seen, then withdrawn).
    fn world_gone(&mut self) -> bool {
        let mut gone = false;
        while let Ok(Some(sample)) = self.world_alive.try_recv() {
            match sample.kind() {
                SampleKind::Put => {
                    self.world_seen = true;
                    gone = false;
                }
                SampleKind::Delete => gone = true,
            }
        }
        gone
    }

    /// Waits for the world's next frame.
    pub fn next_tick(&mut self) -> Result<FrameNext, TransportError> {
        loop {
            let sample = match self.down.recv_timeout(self.world_timeout) {
                Ok(Some(sample)) => sample,
                Ok(None) => {
                    if self.world_gone() {
                        return Err(TransportError::WorldGone(
                            "its Zenoh liveliness token was withdrawn".into(),
                        ));
                    }
                    continue;
                }
                Err(e) => return Err(TransportError::Protocol(format!("zenoh: {e}"))),
            };
            let sealed = sample.payload().to_bytes();
            let Some((kind, body)) = self
                .key
                .open(TO_AGENT, self.robot, &sealed)
                .and_then(frame_body)
            else {
                self.unsealed_frames += 1;
                if self.unsealed_frames == 1 {
                    tracing::warn!(
                        robot = self.robot,
                        "a frame not sealed with the run's secret ignored: a party without the \
                         secret writes on this robot's key"
                    );
                }
                continue;
            };
            match kind {
                FRAME_TICK => {
                    // The perception's first field is its tick (`#[repr(C)]`).
                    let tick = body
                        .get(..8)
                        .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")));
                    if tick.is_some() && tick <= self.last_tick {
                        self.replayed_frames += 1;
                        if self.replayed_frames == 1 {
                            tracing::warn!(
                                robot = self.robot,
                                ?tick,
                                "a tick frame of an earlier tick ignored (a replay)"
                            );
                        }
                        continue;
                    }
                    read_tick(body, self.robot, &mut self.perception, &mut self.peers)
                        .map_err(|e| TransportError::Protocol(format!("zenoh: {e}")))?;
                    self.last_tick = Some(self.perception.tick);
                    if self.perception.alive == 0 {
                        return Ok(FrameNext::BodyDead {
                            tick: self.perception.tick,
                        });
                    }
                    return Ok(FrameNext::Tick(self.perception.tick));
                }
                FRAME_END => {
                    if self.unsealed_frames + self.replayed_frames > 0 {
                        tracing::warn!(
                            robot = self.robot,
                            unsealed = self.unsealed_frames,
                            replayed = self.replayed_frames,
                            "frames ignored in this run"
                        );
                    }
                    return Ok(FrameNext::End);
                }
                // A join answer meant for another agent of this robot: not ours.
                _ => continue,
            }
        }
    }

    /// This tick's perception.
    pub fn perception(&self) -> &Perception {
        &self.perception
    }

    /// The peers' poses sent with it.
    pub fn peers(&self) -> &SentPoses {
        &self.peers
    }

    /// Sends this robot's command and published pose for `tick`.
    pub fn send(
        &mut self,
        tick: u64,
        command: Command,
        pose: PeerPose,
    ) -> Result<(), TransportError> {
        let message = AgentMessage {
            node_id: split_id(self.node),
            ..AgentMessage::command(self.tag, tick, self.robot, command, pose)
        };
        self.put(&message)
    }
}

/// A frame's kind and body (after its length and kind), if it is whole.
fn frame_body(frame: &[u8]) -> Option<(u8, &[u8])> {
    if frame.len() < 5 {
        return None;
    }
    let len = u32::from_le_bytes(frame[..4].try_into().ok()?) as usize;
    (len + 4 == frame.len()).then(|| (frame[4], &frame[5..]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn endpoints(list: &[&str], tls: bool) -> RemoteEndpoints {
        RemoteEndpoints::new(
            list.iter().map(|s| s.to_string()).collect(),
            tls.then(|| TlsFiles {
                ca: "/nonexistent/ca.pem".into(),
                certificate: "/nonexistent/cert.pem".into(),
                key: "/nonexistent/key.pem".into(),
            }),
        )
    }

    #[test]
    fn plain_tcp_is_for_loopback_and_tls_needs_readable_certificates() {
        assert!(endpoints(&["tcp/127.0.0.1:7447"], false).check().is_ok());
        assert!(endpoints(&["tcp/[::1]:7447"], false).check().is_ok());
        assert!(endpoints(&["tcp/localhost:7447"], false).check().is_ok());
        let clear = endpoints(&["tcp/10.0.0.1:7447"], false)
            .check()
            .unwrap_err();
        assert!(clear.to_string().contains("loopback only"), "{clear}");
        let naked = endpoints(&["tls/10.0.0.1:7447"], false)
            .check()
            .unwrap_err();
        assert!(naked.to_string().contains("--tls-ca"), "{naked}");
        let unread = endpoints(&["tls/10.0.0.1:7447"], true).check().unwrap_err();
        assert!(
            unread.to_string().contains("/nonexistent/ca.pem"),
            "{unread}"
        );
        let form = endpoints(&["10.0.0.1:7447"], false).check().unwrap_err();
        assert!(form.to_string().contains("PROTO/HOST:PORT"), "{form}");
        let udp = endpoints(&["udp/127.0.0.1:7447"], false)
            .check()
            .unwrap_err();
        assert!(udp.to_string().contains("not served"), "{udp}");
        assert!(endpoints(&[], false).check().is_err());
    }

    #[test]
    fn a_seal_opens_only_with_the_runs_key_for_the_same_direction_robot_and_bytes() {
        let key = LinkKey::new("run-a", 42);
        let mut sealed = b"a frame".to_vec();
        key.seal(TO_AGENT, 7, &mut sealed);
        assert_eq!(sealed.len(), 7 + SEAL_LEN);
        assert_eq!(key.open(TO_AGENT, 7, &sealed), Some(&b"a frame"[..]));
        // Another secret, another run, the other direction, another robot: refused.
        assert_eq!(LinkKey::new("run-a", 43).open(TO_AGENT, 7, &sealed), None);
        assert_eq!(LinkKey::new("run-b", 42).open(TO_AGENT, 7, &sealed), None);
        assert_eq!(key.open(TO_WORLD, 7, &sealed), None);
        assert_eq!(key.open(TO_AGENT, 8, &sealed), None);
        // One bit changed anywhere, or a seal cut short: refused.
        for i in 0..sealed.len() {
            let mut altered = sealed.clone();
            altered[i] ^= 1;
            assert_eq!(key.open(TO_AGENT, 7, &altered), None, "byte {i}");
        }
        assert_eq!(key.open(TO_AGENT, 7, &sealed[..sealed.len() - 1]), None);
        assert_eq!(key.open(TO_AGENT, 7, &sealed[..3]), None);
    }

    #[test]
    fn the_worlds_access_control_is_a_valid_zenoh_configuration() {
        let mut config = zenoh::Config::default();
        config
            .insert_json5("access_control", &access_control("t-1"))
            .expect("zenoh takes it");
    }

    #[test]
    fn a_frame_reads_back_whole_or_not_at_all() {
        let mut frame = Vec::new();
        begin(&mut frame, FRAME_END);
        frame.extend_from_slice(&7u64.to_le_bytes());
        seal(&mut frame);
        assert_eq!(
            frame_body(&frame),
            Some((FRAME_END, &7u64.to_le_bytes()[..]))
        );
        assert_eq!(frame_body(&frame[..frame.len() - 1]), None);
        assert_eq!(
            node_of_alive_key("cogswarm/r/alive/3/000000000000000000000000000000ff"),
            Some(255)
        );
    }
}
