//! Agents on other hosts, a host at a time: the world's [`HostGate`] (a [`Route`] of the
//! exchange) and each agent host's [`HostLink`], over one Zenoh session per host.
//!
//! On an agent host, `cogswarm agents` is the host's *relay*: its agents are ordinary
//! `cogswarm agent` processes on iceoryx2 and the host's own doorbell, admitted and exchanged
//! with by the relay's own [`crate::hub::WorldHub`] exactly as the world does on its host, so
//! that an agent cannot tell whether its world is local. The relay joins the world once for all
//! its robots ([`HostLink::join`]), forwards each of its agents' joins, and each tick takes one
//! frame from the world (the perceptions of its robots, the poses their peers published that
//! they need) and puts one frame back (their commands and published poses, and the agents its
//! own exchange gave up). The world asks it to kill, stop, resume or restart an agent of its host
//! ([`Route::act`]), as it asks its supervisor for a local one.
//!
//! Keys (`<run>` the run id, `<host>` the host's name):
//!
//! | key | from | what |
//! | --- | --- | --- |
//! | `cogswarm/<run>/host/<host>/up` | the relay | its join, its agents' joins, one answers frame per tick, fault replies |
//! | `cogswarm/<run>/host/<host>/down` | the world | the answers to the joins, one tick frame per tick, fault requests, the end |
//! | `cogswarm/<run>/host/<host>/alive/<node>` | the relay | liveliness token: the relay lives |
//! | `cogswarm/<run>/world` | the world | liveliness token: the world lives |
//!
//! Every frame is sealed with the run's key ([`LinkKey`], [`crate::remote`]) over the direction
//! and the host's name: a frame sealed for one host does not open as another's. Over TLS the
//! relay's join also proves it holds its host's certificate, and every frame after it is
//! encrypted with that host's keys ([`crate::hostauth`]). A
//! host is seen gone when its token is withdrawn (its relay exits, or the Zenoh lease expires
//! when its link is cut); all its robots are then lost at once.

use crate::exchange::{Arrival, JoinAnswer, Proof, Route};
use crate::hostauth::{
    ephemeral, transcript, FrameCipher, HostAuthority, HostCredential, JoinProof, Side,
};
use crate::hub::AgentId;
use crate::remote::{zerr, LinkKey, RemoteEndpoints, SEAL_LEN, TO_AGENT, TO_WORLD};
use crate::run::run_tag;
use crate::{JoinError, Joined, TransportError};
use proto::faults::{FaultAction, LostAgent};
use proto::frames::{begin, put, put_perception, seal, sized, take, take_perception};
use proto::wire::{codec, AgentMessage, DropCounts, FaultReply, WireHeader, KIND_JOIN};
use proto::{PeerPose, Perception, Scenario};
use std::collections::{HashMap, HashSet};
use std::time::{Duration, Instant};
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SampleKind};
use zenoh::Wait;

const HOST_JOIN: u8 = 20;
const HOST_JOINED: u8 = 21;
const HOST_REFUSED: u8 = 22;
const ROBOT_JOIN: u8 = 23;
const ROBOT_ANSWER: u8 = 24;
const HOST_TICK: u8 = 25;
const HOST_ANSWERS: u8 = 26;
const HOST_ACT: u8 = 27;
const HOST_DONE: u8 = 28;
const HOST_END: u8 = 29;

/// The longest host name (it is part of key expressions and file names).
pub const MAX_HOST_NAME: usize = 40;

/// Checks a host's name: 1 to 40 of `a-z`, `0-9` and `-` (it is part of key expressions, of
/// certificate names and of the relay's local run id).
pub fn check_host_name(name: &str) -> Result<(), String> {
    let ok = !name.is_empty()
        && name.len() <= MAX_HOST_NAME
        && name
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-');
    if ok {
        Ok(())
    } else {
        Err(format!(
            "host name {name:?}: 1 to {MAX_HOST_NAME} of a-z, 0-9 and '-'"
        ))
    }
}

/// This machine's name as a host name (lowercased, other characters as '-'), or `host`.
pub fn default_host_name() -> String {
    let raw = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
    let name: String = raw
        .trim()
        .chars()
        .map(|c| {
            let c = c.to_ascii_lowercase();
            if c.is_ascii_lowercase() || c.is_ascii_digit() {
                c
            } else {
                '-'
            }
        })
        .take(MAX_HOST_NAME)
        .collect();
    if check_host_name(&name).is_ok() {
        name
    } else {
        "host".into()
    }
}

/// A relay's local run id: the run's, with the host's name, so that the relay's iceoryx2
/// services never meet the world's (or another relay's) on a machine they share.
pub fn local_run_id(run_id: &str, host: &str) -> String {
    let mut id = format!("{run_id}-{host}");
    id.truncate(crate::run::MAX_RUN_ID_LEN);
    id
}

use proto::names::{host_key, world_key};

/// The subject a host's frames are sealed for.
fn subject(host: &str) -> Vec<u8> {
    let mut s = b"host:".to_vec();
    s.extend_from_slice(host.as_bytes());
    s
}

fn read_u32(bytes: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(bytes.get(at..at + 4)?.try_into().ok()?))
}

fn read_u64(bytes: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(bytes.get(at..at + 8)?.try_into().ok()?))
}

fn read_u128(bytes: &[u8], at: usize) -> Option<u128> {
    Some(u128::from_le_bytes(
        bytes.get(at..at + 16)?.try_into().ok()?,
    ))
}

/// A frame's kind and body (after its length and kind), if it is whole.
fn body(frame: &[u8]) -> Option<(u8, &[u8])> {
    let len = read_u32(frame, 0)? as usize;
    (frame.len() == len + 4 && len >= 1).then(|| (frame[4], &frame[5..]))
}

/// What the robots of a tick's frame need of their peers' published poses: those in sight and
/// each one's imitation target, once each.
fn needed_poses(perceptions: &[Perception], published: &[PeerPose], seen: &mut [bool]) -> Vec<u32> {
    let mut needed = Vec::new();
    let mut need = |robot: u32| {
        if let Some(s) = seen.get_mut(robot as usize) {
            if !*s {
                *s = true;
                needed.push(robot);
            }
        }
    };
    for p in perceptions {
        for r in p.robots() {
            need(r.id);
        }
        if let Some(target) = published
            .get(p.robot_id as usize)
            .and_then(|me| u32::try_from(me.imitation_target).ok())
        {
            need(target);
        }
    }
    for &k in &needed {
        seen[k as usize] = false;
    }
    needed
}

/// Writes the sealed tick frame of one host: the tick, its robots' perceptions, then each pose
/// they need after the index of the robot whose slot it is. The index, not the pose's
/// `robot_id`, names the slot: a robot that did not answer (dead, given up) has the default
/// pose in the world's table, whose `robot_id` is 0, and the host's table must hold the same.
fn write_tick_frame(
    frame: &mut Vec<u8>,
    tick: u64,
    perceptions: &[Perception],
    needed: &[u32],
    published: &[PeerPose],
) {
    begin(frame, HOST_TICK);
    frame.extend_from_slice(&tick.to_le_bytes());
    frame.extend_from_slice(&(perceptions.len() as u32).to_le_bytes());
    for p in perceptions {
        put_perception(frame, p);
    }
    frame.extend_from_slice(&(needed.len() as u32).to_le_bytes());
    for &k in needed {
        frame.extend_from_slice(&k.to_le_bytes());
        put(frame, &published[k as usize]);
    }
    seal(frame);
}

/// Reads the body of a tick frame (after its kind) into `into`: the perceptions of `robots`
/// (host `host`'s, in its order; `None` where the world sent none) and the poses it carries,
/// each into its robot's slot; the other slots keep what they held.
fn read_tick_frame(
    b: &[u8],
    robots: &[u32],
    host: &str,
    into: &mut TickFrame,
) -> Result<(), TransportError> {
    let bad = || TransportError::Protocol("zenoh: a short tick frame".into());
    let tick = read_u64(b, 0).ok_or_else(bad)?;
    let count = read_u32(b, 8).ok_or_else(bad)? as usize;
    let mut at = 12;
    into.tick = tick;
    into.perceptions.clear();
    into.perceptions.resize(robots.len(), None);
    for _ in 0..count {
        let (p, used) = take_perception(b.get(at..).ok_or_else(bad)?)
            .map_err(|e| TransportError::Protocol(format!("zenoh: a tick frame: {e}")))?;
        at += used;
        let Some(i) = robots.iter().position(|&k| k == p.robot_id) else {
            return Err(TransportError::Protocol(format!(
                "zenoh: the world sent robot {}'s perception to host {host:?}",
                p.robot_id
            )));
        };
        into.perceptions[i] = Some(p);
    }
    let poses = read_u32(b, at).ok_or_else(bad)? as usize;
    at += 4;
    let pose_len = sized::<PeerPose>();
    for _ in 0..poses {
        let robot = read_u32(b, at).ok_or_else(bad)? as usize;
        at += 4;
        let pose: PeerPose = b.get(at..at + pose_len).and_then(take).ok_or_else(bad)?;
        at += pose_len;
        let Some(slot) = into.published.get_mut(robot) else {
            return Err(TransportError::Protocol(format!(
                "zenoh: the world sent the pose of robot {robot} to host {host:?}, of a run of {}",
                into.published.len()
            )));
        };
        *slot = pose;
    }
    Ok(())
}

/// One agent host, as the world knows it once its relay joined.
struct Host {
    name: String,
    /// The relay's node (its Zenoh session's id, widened).
    node: u128,
    robots: Vec<u32>,
    down: Publisher<'static>,
    /// The agents of the host the world admitted and has not seen lost: node -> robot.
    agents: HashMap<u128, u32>,
    /// Over TLS: this host's frame keys, agreed in its relay's join.
    cipher: Option<FrameCipher>,
    /// The ephemeral key of the join that was answered, and the answer (sealed with the run's
    /// key), sent again when the relay asks again before it heard it.
    joined_with: Vec<u8>,
    answer: Vec<u8>,
}

/// How the world's gate to agent hosts is set up.
pub struct HostGateOptions {
    pub run_id: String,
    pub robots: usize,
    /// The robots whose agents run on other hosts, each with the one host it must run on
    /// (`--remote 30-59@hostb`; `None`: any host may serve it).
    pub remote: Vec<(u32, Option<String>)>,
    pub endpoints: RemoteEndpoints,
    /// The secret remote hosts join with (the user's `COGSWARM_RUN_SECRET`).
    pub secret: u64,
    pub scenario_toml: String,
}

/// The world's side of the agent hosts: one Zenoh session listening on the run's endpoints, one
/// relay per host.
pub struct HostGate {
    run_id: String,
    tag: u64,
    key: LinkKey,
    /// Over TLS: the run's CA, which every host's certificate must chain to and name it.
    authority: Option<HostAuthority>,
    scenario_toml: String,
    /// Per robot: whether it is remote, and the host it must run on.
    remote: Vec<bool>,
    assigned: Vec<Option<String>>,
    hosts: Vec<Host>,
    /// Per robot: the index of the host serving it.
    host_of: Vec<Option<usize>>,
    /// The relays' nodes whose tokens are up.
    alive: HashSet<u128>,
    /// Per robot: its perception of the tick was sent with the body dead (told once).
    told_dead: Vec<bool>,
    up: Subscriber<FifoChannelHandler<Sample>>,
    alive_in: Subscriber<FifoChannelHandler<Sample>>,
    /// Arrivals taken while waiting, handed out by the next receive.
    pending: Vec<Arrival>,
    /// Fault replies that came: (request id, reply).
    replies: Vec<(u64, FaultReply)>,
    request_id: u64,
    frame: Vec<u8>,
    perceptions: Vec<Perception>,
    seen: Vec<bool>,
    _world_token: LivelinessToken,
    session: zenoh::Session,
}

impl HostGate {
    /// Opens the world's Zenoh session on the endpoints for the remote robots.
    pub fn open(options: HostGateOptions) -> Result<HostGate, TransportError> {
        let n = options.robots;
        let mut remote = vec![false; n];
        let mut assigned = vec![None; n];
        for (k, host) in &options.remote {
            let Some(slot) = remote.get_mut(*k as usize) else {
                return Err(TransportError::Protocol(format!(
                    "remote robot {k}: no such robot (robots are 0..{n})"
                )));
            };
            if *slot {
                return Err(TransportError::Protocol(format!(
                    "remote robot {k} named twice"
                )));
            }
            if let Some(h) = host {
                check_host_name(h).map_err(TransportError::Protocol)?;
            }
            *slot = true;
            assigned[*k as usize] = host.clone();
        }
        let run_id = options.run_id.clone();
        let mut config = options.endpoints.config(true, Duration::ZERO)?;
        let authority = options
            .endpoints
            .tls
            .as_ref()
            .map(HostAuthority::load)
            .transpose()?;
        let acl = access_control(&run_id);
        config
            .insert_json5("access_control", &acl)
            .map_err(|e| TransportError::Protocol(format!("zenoh access control {acl}: {e}")))?;
        let session = zenoh::open(config)
            .wait()
            .map_err(zerr("open the world's session"))?;
        let capacity = 1024;
        let up = session
            .declare_subscriber(host_key(&run_id, "*", "up"))
            .with(FifoChannel::new(capacity))
            .wait()
            .map_err(zerr("subscribe to the hosts"))?;
        let alive_in = session
            .liveliness()
            .declare_subscriber(host_key(&run_id, "*", "alive/*"))
            .history(true)
            .with(FifoChannel::new(capacity))
            .wait()
            .map_err(zerr("subscribe to the hosts' liveliness"))?;
        let world_token = session
            .liveliness()
            .declare_token(world_key(&run_id))
            .wait()
            .map_err(zerr("declare the world's liveliness"))?;
        tracing::info!(run_id, endpoints = ?options.endpoints.endpoints,
            remote = options.remote.len(), "serving agent hosts over Zenoh");
        Ok(HostGate {
            tag: run_tag(&run_id),
            key: LinkKey::new(&run_id, options.secret),
            authority,
            scenario_toml: options.scenario_toml,
            remote,
            assigned,
            hosts: Vec::new(),
            host_of: vec![None; n],
            alive: HashSet::new(),
            told_dead: vec![false; n],
            up,
            alive_in,
            pending: Vec::new(),
            replies: Vec::new(),
            request_id: 0,
            frame: Vec::new(),
            perceptions: Vec::new(),
            seen: vec![false; n],
            _world_token: world_token,
            session,
            run_id,
        })
    }

    fn take_liveliness(&mut self) {
        while let Ok(Some(sample)) = self.alive_in.try_recv() {
            let Some(node) = sample
                .key_expr()
                .as_str()
                .rsplit('/')
                .next()
                .and_then(|n| u128::from_str_radix(n, 16).ok())
            else {
                continue;
            };
            match sample.kind() {
                SampleKind::Put => {
                    self.alive.insert(node);
                }
                SampleKind::Delete => {
                    if self.alive.remove(&node) {
                        if let Some(h) = self.hosts.iter().find(|h| h.node == node) {
                            tracing::warn!(host = %h.name, robots = h.robots.len(),
                                "an agent host is gone (its relay's token was withdrawn)");
                        }
                    }
                }
            }
        }
    }

    /// Sends `frame` down to `host`, sealed for it (over TLS, encrypted with its keys).
    fn send_down(&mut self, host: usize, frame: &[u8]) -> Result<(), TransportError> {
        let h = &mut self.hosts[host];
        let mut sealed =
            Vec::with_capacity(frame.len() + crate::hostauth::CIPHER_OVERHEAD.max(SEAL_LEN));
        sealed.extend_from_slice(frame);
        match &mut h.cipher {
            Some(cipher) => cipher.seal(&mut sealed)?,
            // Over TLS a host's frames go out encrypted or not at all.
            None if self.authority.is_some() => {
                tracing::warn!(host = %h.name, "no frame keys agreed with this host: frame not sent");
                return Ok(());
            }
            None => self.key.seal_for(TO_AGENT, &subject(&h.name), &mut sealed),
        }
        h.down
            .put(sealed)
            .wait()
            .map_err(zerr("send to an agent host"))
    }

    /// Decodes one frame a relay sent; joins and answers become arrivals.
    fn decode(&mut self, sample: &Sample, out: &mut Vec<Arrival>, drops: &mut DropCounts) {
        let key = sample.key_expr().as_str();
        let prefix = proto::names::hosts_prefix(&self.run_id);
        let Some(name) = key
            .strip_prefix(prefix.as_str())
            .and_then(|rest| rest.strip_suffix("/up"))
            .map(str::to_string)
        else {
            drops.wrong_robot += 1;
            return;
        };
        let bytes = sample.payload().to_bytes();
        // Over TLS a joined host's frames open with its keys alone.
        let deciphered = self
            .hosts
            .iter()
            .position(|h| h.name == name)
            .and_then(|i| Some((i, self.hosts[i].cipher.as_mut()?.open(&bytes)?)));
        if let Some((host, plain)) = deciphered {
            match body(&plain) {
                Some((kind, b)) if kind != HOST_JOIN && read_u128(b, 0).is_some() => {
                    if read_u128(b, 0) == Some(self.hosts[host].node) {
                        self.host_frame(host, kind, &b[16..], out, drops);
                    } else {
                        tracing::debug!(host = %name, kind, "a host's frame of another relay dropped");
                        drops.wrong_robot += 1;
                    }
                }
                _ => {
                    tracing::debug!(host = %name, "a host's malformed frame dropped");
                    drops.malformed += 1;
                }
            }
            return;
        }
        let opened = self.key.open_for(TO_WORLD, &subject(&name), &bytes);
        let plain = bytes
            .len()
            .checked_sub(crate::remote::SEAL_LEN)
            .map(|cut| &bytes[..cut]);
        let Some((kind, b)) = opened.or(plain).and_then(body) else {
            tracing::debug!(host = %name, "a host's frame that opens with no key dropped");
            drops.malformed += 1;
            return;
        };
        let sealed = opened.is_some();
        if kind != HOST_JOIN && (!sealed || self.authority.is_some()) {
            // Not sealed, or (over TLS) not encrypted with a joined host's keys.
            tracing::debug!(host = %name, kind, sealed, "a host's frame without its keys dropped");
            drops.unsealed += 1;
            return;
        }
        let Some(node) = read_u128(b, 0) else {
            drops.malformed += 1;
            return;
        };
        match kind {
            HOST_JOIN => self.host_join(&name, node, &b[16..], sealed, out, drops),
            _ => {
                let Some(host) = self
                    .hosts
                    .iter()
                    .position(|h| h.name == name && h.node == node)
                else {
                    // A relay that has not joined (or an earlier one of this host).
                    drops.wrong_robot += 1;
                    return;
                };
                self.host_frame(host, kind, &b[16..], out, drops);
            }
        }
    }

    /// A relay's join for the robots it lists: accepted when it lives, its frame is sealed, and
    /// every robot is remote, meant for this host (or for any) and served by no other live host.
    fn host_join(
        &mut self,
        name: &str,
        node: u128,
        b: &[u8],
        sealed: bool,
        out: &mut Vec<Arrival>,
        drops: &mut DropCounts,
    ) {
        self.take_liveliness();
        if !self.alive.contains(&node) {
            // Asked again every 200 ms, by when its token has come.
            return;
        }
        let Some(count) = read_u32(b, 0) else {
            drops.malformed += 1;
            return;
        };
        let robots: Option<Vec<u32>> = (0..count as usize)
            .map(|i| read_u32(b, 4 + 4 * i))
            .collect();
        let Some(robots) = robots else {
            drops.malformed += 1;
            return;
        };
        let rest = &b[4 + 4 * count as usize..];
        if !sealed {
            // Its relay holds another secret: each robot it asked for is refused for it, so
            // that admission fails at once when nobody else can serve them.
            for &k in robots.iter().filter(|&&k| self.is_remote(k as usize)) {
                out.push(Arrival::Join {
                    message: join_message(self.tag, k),
                    node: 0,
                    origin: node,
                    proof: Proof::Unsealed,
                });
            }
            let _ = self.refuse_host(
                name,
                node,
                "the run's secret does not match (the join's seal)",
            );
            return;
        }
        // Over TLS: the relay holds the certificate of the host it calls itself.
        let mut bound = None;
        if let Some(authority) = &self.authority {
            let checked = JoinProof::read(rest)
                .ok_or_else(|| {
                    format!(
                        "host {name:?} joined without its certificate's proof (over TLS a relay \
                         signs its join with its host's --tls-cert and --tls-key)"
                    )
                })
                .and_then(|proof| {
                    let t = transcript(&self.run_id, name, node, &robots, proof.ephemeral);
                    authority.check(name, &proof, &t)?;
                    Ok((proof.ephemeral.to_vec(), t))
                });
            match checked {
                Ok(b) => bound = Some(b),
                Err(reason) => {
                    tracing::warn!(host = name, %reason, "agent host refused");
                    let _ = self.refuse_host(name, node, &reason);
                    return;
                }
            }
        }
        let verdict = robots.iter().try_for_each(|&k| {
            let i = k as usize;
            if !self.is_remote(i) {
                return Err(format!("robot {k} is not a remote robot of this run"));
            }
            if let Some(h) = &self.assigned[i] {
                if h != name {
                    return Err(format!(
                        "robot {k} is given to host {h:?}, not to host {name:?} (`--remote`)"
                    ));
                }
            }
            if let Some(other) = self.host_of[i] {
                let other = &self.hosts[other];
                // Another live relay serves it: refused whether it is another node or another
                // host's join claiming that relay's node.
                let same_relay = other.name == name && other.node == node;
                if !same_relay && self.alive.contains(&other.node) {
                    return Err(format!(
                        "robot {k} is served by host {:?} already",
                        other.name
                    ));
                }
            }
            Ok(())
        });
        if let Err(reason) = verdict {
            tracing::warn!(host = name, %reason, "agent host refused");
            let _ = self.refuse_host(name, node, &reason);
            return;
        }
        let relay_key = bound.as_ref().map_or(&[][..], |(k, _)| k.as_slice());
        if let Some(h) = self
            .hosts
            .iter()
            .find(|h| h.name == name && h.node == node && h.joined_with == relay_key)
        {
            // Asked again before it heard the answer: the same answer (the same keys).
            if !h.answer.is_empty() {
                if let Err(e) = h.down.put(h.answer.clone()).wait() {
                    tracing::warn!(host = name, %e, "cannot answer a host's join");
                }
            }
            return;
        }
        let host = match self.hosts.iter().position(|h| h.name == name) {
            Some(i) => {
                self.hosts[i].node = node;
                self.hosts[i].robots = robots.clone();
                self.hosts[i].cipher = None;
                i
            }
            None => {
                let down = match self
                    .session
                    .declare_publisher(host_key(&self.run_id, name, "down"))
                    .congestion_control(CongestionControl::Block)
                    .express(true)
                    .wait()
                {
                    Ok(p) => p,
                    Err(e) => {
                        tracing::warn!(host = name, %e, "cannot declare a host's publisher");
                        return;
                    }
                };
                self.hosts.push(Host {
                    name: name.to_string(),
                    node,
                    robots: robots.clone(),
                    down,
                    agents: HashMap::new(),
                    cipher: None,
                    joined_with: Vec::new(),
                    answer: Vec::new(),
                });
                self.hosts.len() - 1
            }
        };
        for &k in &robots {
            self.host_of[k as usize] = Some(host);
        }
        tracing::info!(host = name, robots = robots.len(), "agent host joined");
        let mut answer = Vec::new();
        begin(&mut answer, HOST_JOINED);
        answer.extend_from_slice(&node.to_le_bytes());
        if let Some((relay_key, t)) = &bound {
            // The world's half of the key agreement; from here on this host's frames are
            // encrypted with the keys both sides derive.
            let agreed = ephemeral().and_then(|(private, public)| {
                let cipher = FrameCipher::agree(
                    Side::World,
                    private,
                    relay_key,
                    &public,
                    &self.key,
                    &subject(name),
                    t,
                )?;
                Ok((cipher, public))
            });
            match agreed {
                Ok((cipher, public)) => {
                    answer.extend_from_slice(&public);
                    self.hosts[host].cipher = Some(cipher);
                }
                Err(e) => {
                    tracing::warn!(host = name, %e, "cannot agree on a host's keys");
                    let _ = self.refuse_host(name, node, &e.to_string());
                    return;
                }
            }
        }
        answer.extend_from_slice(self.scenario_toml.as_bytes());
        seal(&mut answer);
        self.key.seal_for(TO_AGENT, &subject(name), &mut answer);
        let h = &mut self.hosts[host];
        h.joined_with = relay_key.to_vec();
        if let Err(e) = h.down.put(answer.clone()).wait() {
            tracing::warn!(host = name, %e, "cannot answer a host's join");
        }
        h.answer = answer;
    }

    /// Refuses the join of the relay `node` of host `name` (over a publisher declared for it).
    fn refuse_host(&mut self, name: &str, node: u128, reason: &str) -> Result<(), TransportError> {
        let down = self
            .session
            .declare_publisher(host_key(&self.run_id, name, "down"))
            .wait()
            .map_err(zerr("declare a host's publisher"))?;
        begin(&mut self.frame, HOST_REFUSED);
        self.frame.extend_from_slice(&node.to_le_bytes());
        self.frame.extend_from_slice(reason.as_bytes());
        seal(&mut self.frame);
        let mut sealed = self.frame.clone();
        self.key.seal_for(TO_AGENT, &subject(name), &mut sealed);
        down.put(sealed).wait().map_err(zerr("refuse a host"))
    }

    /// A frame of the joined relay of `host`.
    fn host_frame(
        &mut self,
        host: usize,
        kind: u8,
        b: &[u8],
        out: &mut Vec<Arrival>,
        drops: &mut DropCounts,
    ) {
        let origin = self.hosts[host].node;
        match kind {
            ROBOT_JOIN => {
                let (Some(robot), Some(agent)) = (read_u32(b, 0), read_u128(b, 4)) else {
                    drops.malformed += 1;
                    return;
                };
                if !self.hosts[host].robots.contains(&robot) {
                    tracing::debug!(host = %self.hosts[host].name, robot, "a join for a robot the host did not ask for dropped");
                    drops.wrong_robot += 1;
                    return;
                }
                tracing::debug!(host = %self.hosts[host].name, robot, "a host's agent joins");
                out.push(Arrival::Join {
                    message: join_message(self.tag, robot),
                    node: agent,
                    origin,
                    proof: Proof::Sealed,
                });
            }
            HOST_ANSWERS => {
                let Some(count) = read_u32(b, 8) else {
                    drops.malformed += 1;
                    return;
                };
                let message_len = sized::<AgentMessage>();
                let mut at = 12;
                for _ in 0..count {
                    let Some(message) = b.get(at..at + message_len).and_then(take::<AgentMessage>)
                    else {
                        drops.malformed += 1;
                        return;
                    };
                    at += message_len;
                    if !self.hosts[host].robots.contains(&message.header.robot_id) {
                        drops.wrong_robot += 1;
                        continue;
                    }
                    out.push(Arrival::Command { message, origin });
                }
                let Some(lost) = read_u32(b, at) else {
                    drops.malformed += 1;
                    return;
                };
                at += 4;
                for _ in 0..lost {
                    let (Some(robot), Some(stalled), Some(ms)) =
                        (read_u32(b, at), read_u32(b, at + 4), read_u64(b, at + 8))
                    else {
                        drops.malformed += 1;
                        return;
                    };
                    at += 16;
                    if !self.hosts[host].robots.contains(&robot) {
                        drops.wrong_robot += 1;
                        continue;
                    }
                    out.push(Arrival::Lost {
                        robot,
                        origin,
                        lost: LostAgent {
                            robot,
                            stalled: stalled != 0,
                            detection_ms: f64::from_bits(ms),
                        },
                    });
                }
            }
            HOST_DONE => {
                let Some(id) = read_u64(b, 0) else {
                    drops.malformed += 1;
                    return;
                };
                match codec::decode::<FaultReply>(&b[8..]) {
                    Ok(reply) => self.replies.push((id, reply)),
                    Err(_) => drops.malformed += 1,
                }
            }
            _ => drops.malformed += 1,
        }
    }

    fn is_remote(&self, robot: usize) -> bool {
        self.remote.get(robot).copied().unwrap_or(false)
    }

    fn receive_into(&mut self, out: &mut Vec<Arrival>, drops: &mut DropCounts, wait: Duration) {
        let first = if wait.is_zero() {
            self.up.try_recv().ok().flatten()
        } else {
            self.up.recv_timeout(wait).ok().flatten()
        };
        let Some(first) = first else {
            return;
        };
        self.decode(&first, out, drops);
        while let Ok(Some(sample)) = self.up.try_recv() {
            self.decode(&sample, out, drops);
        }
    }
}

/// The join message the exchange decides on for `robot` of a host.
fn join_message(tag: u64, robot: u32) -> AgentMessage {
    AgentMessage {
        header: WireHeader::new(KIND_JOIN, tag, 0, robot),
        ..AgentMessage::default()
    }
}

impl Route for HostGate {
    fn name(&self) -> &'static str {
        "zenoh"
    }

    fn hang_slack(&self, deadline: Duration) -> Duration {
        // The relay finds its own agents hung (the same bounds, from when its frame came) and
        // reports them: the world steps in only when the relay itself is silent.
        deadline * 2
    }

    fn send_tick(
        &mut self,
        tick: u64,
        _mine: &[bool],
        expected: &[bool],
        _awaited: usize,
        perceive: &mut dyn FnMut(usize, &mut Perception),
        goal_types: u32,
        published: &[PeerPose],
    ) -> Result<(), TransportError> {
        let mut result = Ok(());
        for host in 0..self.hosts.len() {
            if !self.alive.contains(&self.hosts[host].node) {
                continue;
            }
            self.perceptions.clear();
            for i in 0..self.hosts[host].robots.len() {
                let robot = self.hosts[host].robots[i];
                let k = robot as usize;
                let mut perception = Perception::empty(robot, goal_types);
                perceive(k, &mut perception);
                if !expected[k] {
                    if perception.alive != 0 || self.told_dead[k] {
                        continue;
                    }
                    self.told_dead[k] = true;
                }
                self.perceptions.push(perception);
            }
            let needed = needed_poses(&self.perceptions, published, &mut self.seen);
            write_tick_frame(&mut self.frame, tick, &self.perceptions, &needed, published);
            let frame = std::mem::take(&mut self.frame);
            if let Err(e) = self.send_down(host, &frame) {
                result = Err(e);
            }
            self.frame = frame;
        }
        result
    }

    fn receive(
        &mut self,
        out: &mut Vec<Arrival>,
        drops: &mut DropCounts,
    ) -> Result<(), TransportError> {
        out.append(&mut self.pending);
        self.receive_into(out, drops, Duration::ZERO);
        Ok(())
    }

    fn wait(&mut self, _tick: u64, timeout: Duration, drops: &mut DropCounts) -> bool {
        let mut pending = std::mem::take(&mut self.pending);
        self.receive_into(&mut pending, drops, timeout);
        self.pending = pending;
        true
    }

    fn wait_joins(&mut self, timeout: Duration) {
        std::thread::sleep(timeout);
    }

    fn refresh_liveness(&mut self) {
        self.take_liveliness();
    }

    fn alive(&self, agent: AgentId) -> Option<bool> {
        let host = self
            .hosts
            .iter()
            .find(|h| h.node == agent.command_publisher);
        Some(
            host.is_some_and(|h| {
                self.alive.contains(&h.node) && h.agents.contains_key(&agent.node)
            }),
        )
    }

    /// The robot's agent is gone (given up): a restarted one joins as a new node.
    fn gave_up(&mut self, robot: usize, _tick: u64) {
        if let Some(host) = self.host_of[robot] {
            self.hosts[host].agents.retain(|_, r| *r as usize != robot);
        }
    }

    fn answer_join(
        &mut self,
        message: &AgentMessage,
        node: u128,
        answer: JoinAnswer<'_>,
    ) -> Result<(), TransportError> {
        let robot = message.header.robot_id;
        let Some(host) = self.host_of.get(robot as usize).copied().flatten() else {
            return Ok(());
        };
        begin(&mut self.frame, ROBOT_ANSWER);
        self.frame.extend_from_slice(&robot.to_le_bytes());
        match answer {
            JoinAnswer::Accepted { tick, .. } => {
                let agents = &mut self.hosts[host].agents;
                agents.retain(|_, r| *r != robot);
                agents.insert(node, robot);
                self.told_dead[robot as usize] = false;
                self.frame.push(1);
                self.frame.extend_from_slice(&tick.to_le_bytes());
            }
            JoinAnswer::Refused(reason) => {
                self.frame.push(0);
                self.frame.extend_from_slice(&0u64.to_le_bytes());
                self.frame.extend_from_slice(reason.as_bytes());
            }
        }
        seal(&mut self.frame);
        let frame = std::mem::take(&mut self.frame);
        let sent = self.send_down(host, &frame);
        self.frame = frame;
        sent
    }

    fn act(
        &mut self,
        action: FaultAction,
        within: Duration,
        drops: &mut DropCounts,
    ) -> Option<Result<FaultReply, TransportError>> {
        let robot = match action {
            FaultAction::KillAgent { robot }
            | FaultAction::StopAgent { robot }
            | FaultAction::ResumeAgent { robot }
            | FaultAction::RestartAgent { robot, .. } => robot,
            FaultAction::CrashBody { .. } | FaultAction::KillWorld => return None,
        };
        if !self.is_remote(robot as usize) {
            return None;
        }
        self.request_id += 1;
        let id = self.request_id;
        let failed = |error: String| {
            Some(Ok(FaultReply {
                id,
                error: Some(error),
                checkpoint: None,
                checkpoint_error: None,
            }))
        };
        self.take_liveliness();
        let Some(host) = self.host_of[robot as usize] else {
            return failed(format!("no agent host serves robot {robot}"));
        };
        if !self.alive.contains(&self.hosts[host].node) {
            return failed(format!(
                "the agent host {:?} is gone",
                self.hosts[host].name
            ));
        }
        begin(&mut self.frame, HOST_ACT);
        self.frame.extend_from_slice(&id.to_le_bytes());
        self.frame.extend_from_slice(&codec::encode(&action));
        seal(&mut self.frame);
        let frame = std::mem::take(&mut self.frame);
        let sent = self.send_down(host, &frame);
        self.frame = frame;
        if let Err(e) = sent {
            return Some(Err(e));
        }
        let until = Instant::now() + within;
        loop {
            if let Some(at) = self.replies.iter().position(|(i, _)| *i == id) {
                let (_, mut reply) = self.replies.swap_remove(at);
                reply.id = id;
                if matches!(action, FaultAction::KillAgent { .. }) && reply.error.is_none() {
                    // Killed: no agent of this robot lives on the host any more.
                    self.hosts[host].agents.retain(|_, r| *r != robot);
                }
                return Some(Ok(reply));
            }
            // A host that goes (or never answers) cannot act: said in the reply, and the world
            // goes on as when a supervisor cannot do what it asks.
            self.take_liveliness();
            if !self.alive.contains(&self.hosts[host].node) {
                return failed(format!(
                    "the agent host {:?} is gone",
                    self.hosts[host].name
                ));
            }
            let now = Instant::now();
            if now >= until {
                return failed(format!(
                    "the agent host {:?} did not answer the request {action:?} within {} ms",
                    self.hosts[host].name,
                    within.as_millis()
                ));
            }
            let mut pending = std::mem::take(&mut self.pending);
            self.receive_into(
                &mut pending,
                drops,
                (until - now).min(Duration::from_millis(20)),
            );
            self.pending = pending;
        }
    }

    fn end(&mut self, ticks: u64, _goal_types: u32) -> Result<(), TransportError> {
        begin(&mut self.frame, HOST_END);
        self.frame.extend_from_slice(&ticks.to_le_bytes());
        seal(&mut self.frame);
        let frame = std::mem::take(&mut self.frame);
        let mut result = Ok(());
        for host in 0..self.hosts.len() {
            if let Err(e) = self.send_down(host, &frame) {
                result = Err(e);
            }
        }
        self.frame = frame;
        result
    }
}

/// How an agent host's relay joins a run.
#[derive(Clone, Debug)]
pub struct HostJoin {
    pub run_id: String,
    /// This host's name (its keys, its certificate's name).
    pub host: String,
    /// The robots whose agents run here.
    pub robots: Vec<u32>,
    /// The secret the run admits remote hosts with (the user's `COGSWARM_RUN_SECRET`).
    pub secret: u64,
    pub endpoints: RemoteEndpoints,
    /// Give up joining after this long.
    pub connect_timeout: Duration,
}

/// What the world's next frame says to a relay.
#[derive(Clone, Debug, PartialEq)]
pub enum HostNext {
    /// A tick to step: [`HostLink::tick_frame`] holds its perceptions and poses.
    Tick(u64),
    /// The world's answer to the join of `robot`'s agent: the tick it starts at, or why not.
    RobotAnswer {
        robot: u32,
        answer: Result<u64, String>,
    },
    /// A fault action on an agent of this host; answer it with [`HostLink::send_done`].
    Act { id: u64, action: FaultAction },
    /// The run is over after this many ticks.
    End(u64),
    /// Nothing came within the wait.
    Idle,
}

/// A tick's frame as the relay took it: per robot of this host, its perception (`None`: not
/// sent, not expected), and every published pose the world sent (by robot id).
#[derive(Clone, Debug, Default)]
pub struct TickFrame {
    pub tick: u64,
    pub perceptions: Vec<Option<Perception>>,
    pub published: Vec<PeerPose>,
}

/// An agent host's link to the world: one Zenoh session for all the host's robots.
pub struct HostLink {
    host: String,
    subject: Vec<u8>,
    key: LinkKey,
    node: u128,
    up: Publisher<'static>,
    down: Subscriber<FifoChannelHandler<Sample>>,
    world_alive: Subscriber<FifoChannelHandler<Sample>>,
    world_seen: bool,
    last_tick: Option<u64>,
    ignored: u64,
    frame: Vec<u8>,
    tick: TickFrame,
    /// Over TLS: this host's frame keys, agreed in the join.
    cipher: Option<FrameCipher>,
    _token: LivelinessToken,
    _session: zenoh::Session,
}

impl HostLink {
    /// Connects to the world, shows the relay's liveliness, asks to serve `robots` (again
    /// every 200 ms until the world answers), and returns the scenario.
    pub fn join(options: &HostJoin) -> Result<(HostLink, Joined), JoinError> {
        check_host_name(&options.host).map_err(TransportError::Protocol)?;
        let run_id = &options.run_id;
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
        let node = u128::from_le_bytes(session.zid().to_le_bytes());
        let down = session
            .declare_subscriber(host_key(run_id, &options.host, "down"))
            .with(FifoChannel::new(256))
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
            .declare_publisher(host_key(run_id, &options.host, "up"))
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(zerr("declare the host's publisher"))?;
        let token = session
            .liveliness()
            .declare_token(host_key(
                run_id,
                &options.host,
                &format!("alive/{node:032x}"),
            ))
            .wait()
            .map_err(zerr("declare the host's liveliness"))?;
        let mut link = HostLink {
            subject: subject(&options.host),
            host: options.host.clone(),
            key: LinkKey::new(run_id, options.secret),
            node,
            up,
            down,
            world_alive,
            world_seen: false,
            last_tick: None,
            ignored: 0,
            frame: Vec::new(),
            tick: TickFrame::default(),
            cipher: None,
            _token: token,
            _session: session,
        };
        let mut join = Vec::new();
        join.extend_from_slice(&(options.robots.len() as u32).to_le_bytes());
        for k in &options.robots {
            join.extend_from_slice(&k.to_le_bytes());
        }
        // Over TLS the join proves that this relay holds its host's certificate, and carries
        // the relay's half of the key agreement.
        let mut agreement = None;
        if let Some(tls) = &options.endpoints.tls {
            let credential = HostCredential::load(tls)?;
            let (private, public) = ephemeral()?;
            let t = transcript(run_id, &options.host, node, &options.robots, &public);
            join.extend_from_slice(&credential.prove(&t, &public)?);
            agreement = Some((private, t));
        }
        let started = Instant::now();
        let until = started + options.connect_timeout;
        let mut next_join = started;
        loop {
            let now = Instant::now();
            if now > until {
                return Err(TransportError::Protocol(format!(
                    "zenoh: no answer to the join of host {:?} from the world at {:?} within {} s",
                    options.host,
                    options.endpoints.endpoints,
                    options.connect_timeout.as_secs()
                ))
                .into());
            }
            if now >= next_join {
                link.put(HOST_JOIN, &join)?;
                next_join = now + Duration::from_millis(200);
            }
            let Ok(Some(sample)) = link.down.recv_timeout(next_join - Instant::now()) else {
                continue;
            };
            let sealed = sample.payload().to_bytes();
            let opened = link.key.open_for(TO_AGENT, &link.subject, &sealed);
            let plain = sealed
                .len()
                .checked_sub(crate::remote::SEAL_LEN)
                .map(|cut| &sealed[..cut]);
            let Some((kind, b)) = opened.or(plain).and_then(body) else {
                continue;
            };
            let addressed = read_u128(b, 0) == Some(node);
            if !addressed {
                continue;
            }
            if opened.is_none() {
                if kind == HOST_REFUSED {
                    return Err(JoinError::Refused {
                        robot: options.robots.first().copied().unwrap_or(0),
                        reason: "the world's answer is not sealed with this host's secret: the \
                                 run's secret does not match (COGSWARM_RUN_SECRET)"
                            .into(),
                    });
                }
                continue;
            }
            match kind {
                HOST_JOINED => {
                    let mut toml = &b[16..];
                    if let Some((private, t)) = agreement.take() {
                        let world_key = toml.get(..32).ok_or_else(|| {
                            TransportError::Protocol("zenoh: a short join answer".into())
                        })?;
                        link.cipher = Some(FrameCipher::agree(
                            Side::Relay,
                            private,
                            world_key,
                            world_key,
                            &link.key,
                            &link.subject,
                            &t,
                        )?);
                        toml = &toml[32..];
                    }
                    let toml = std::str::from_utf8(toml).map_err(|_| {
                        TransportError::Protocol("zenoh: the scenario is not UTF-8".into())
                    })?;
                    let scenario = Scenario::from_toml_str(toml, "the world's scenario")?;
                    link.tick.published = vec![PeerPose::default(); scenario.robot_count()];
                    tracing::info!(host = %options.host, robots = options.robots.len(), run_id,
                        "host joined the run");
                    return Ok((
                        link,
                        Joined {
                            scenario,
                            first_tick: 0,
                        },
                    ));
                }
                HOST_REFUSED => {
                    return Err(JoinError::Refused {
                        robot: options.robots.first().copied().unwrap_or(0),
                        reason: String::from_utf8_lossy(&b[16..]).into_owned(),
                    })
                }
                _ => {}
            }
        }
    }

    /// Sends a frame of `kind` with `payload` (after the relay's node), sealed.
    fn put(&mut self, kind: u8, payload: &[u8]) -> Result<(), TransportError> {
        begin(&mut self.frame, kind);
        self.frame.extend_from_slice(&self.node.to_le_bytes());
        self.frame.extend_from_slice(payload);
        seal(&mut self.frame);
        let mut sealed = std::mem::take(&mut self.frame);
        match &mut self.cipher {
            Some(cipher) => cipher.seal(&mut sealed)?,
            None => self.key.seal_for(TO_WORLD, &self.subject, &mut sealed),
        }
        let sent = self
            .up
            .put(sealed.clone())
            .wait()
            .map_err(zerr("send to the world"));
        self.frame = sealed;
        sent
    }

    /// Tells the world that the agent `node` of `robot` joined here.
    pub fn robot_joined(&mut self, robot: u32, node: u128) -> Result<(), TransportError> {
        let mut payload = robot.to_le_bytes().to_vec();
        payload.extend_from_slice(&node.to_le_bytes());
        self.put(ROBOT_JOIN, &payload)
    }

    /// Sends the answers of `tick`: the commands (as their agents sent them) and the agents
    /// this host's exchange gave up.
    pub fn send_answers(
        &mut self,
        tick: u64,
        commands: &[AgentMessage],
        lost: &[LostAgent],
    ) -> Result<(), TransportError> {
        let mut payload = Vec::with_capacity(16 + commands.len() * sized::<AgentMessage>());
        payload.extend_from_slice(&tick.to_le_bytes());
        payload.extend_from_slice(&(commands.len() as u32).to_le_bytes());
        for m in commands {
            put(&mut payload, m);
        }
        payload.extend_from_slice(&(lost.len() as u32).to_le_bytes());
        for l in lost {
            payload.extend_from_slice(&l.robot.to_le_bytes());
            payload.extend_from_slice(&u32::from(l.stalled).to_le_bytes());
            payload.extend_from_slice(&l.detection_ms.to_bits().to_le_bytes());
        }
        self.put(HOST_ANSWERS, &payload)
    }

    /// Answers the fault request `id`.
    pub fn send_done(&mut self, id: u64, reply: &FaultReply) -> Result<(), TransportError> {
        let mut payload = id.to_le_bytes().to_vec();
        payload.extend_from_slice(&codec::encode(reply));
        self.put(HOST_DONE, &payload)
    }

    /// The last tick frame taken.
    pub fn tick_frame(&self) -> &TickFrame {
        &self.tick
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

    /// Waits up to `timeout` for the world's next frame.
    pub fn next(&mut self, timeout: Duration, robots: &[u32]) -> Result<HostNext, TransportError> {
        let sample = match self.down.recv_timeout(timeout) {
            Ok(Some(sample)) => sample,
            Ok(None) => {
                if self.world_gone() {
                    return Err(TransportError::WorldGone(
                        "its Zenoh liveliness token was withdrawn".into(),
                    ));
                }
                return Ok(HostNext::Idle);
            }
            Err(e) => return Err(TransportError::Protocol(format!("zenoh: {e}"))),
        };
        let sealed = sample.payload().to_bytes();
        let opened = match &mut self.cipher {
            Some(cipher) => cipher.open(&sealed),
            None => self
                .key
                .open_for(TO_AGENT, &self.subject, &sealed)
                .map(<[u8]>::to_vec),
        };
        let Some((kind, b)) = opened.as_deref().and_then(body) else {
            if self.cipher.is_some()
                && self
                    .key
                    .open_for(TO_AGENT, &self.subject, &sealed)
                    .is_some()
            {
                // A join answer sealed with the run's key: another relay's of this host.
                return Ok(HostNext::Idle);
            }
            self.ignored += 1;
            if self.ignored == 1 {
                tracing::warn!(
                    host = %self.host,
                    "a frame not sealed with the run's secret ignored: a party without the \
                     secret writes on this host's key"
                );
            }
            return Ok(HostNext::Idle);
        };
        let bad = |what: &str| TransportError::Protocol(format!("zenoh: a short {what} frame"));
        match kind {
            HOST_TICK => {
                let tick = read_u64(b, 0).ok_or_else(|| bad("tick"))?;
                if Some(tick) <= self.last_tick {
                    // A replay of an earlier frame.
                    self.ignored += 1;
                    return Ok(HostNext::Idle);
                }
                read_tick_frame(b, robots, &self.host, &mut self.tick)?;
                self.last_tick = Some(tick);
                Ok(HostNext::Tick(tick))
            }
            ROBOT_ANSWER => {
                let robot = read_u32(b, 0).ok_or_else(|| bad("join answer"))?;
                let accepted = *b.get(4).ok_or_else(|| bad("join answer"))? == 1;
                let tick = read_u64(b, 5).ok_or_else(|| bad("join answer"))?;
                let answer = if accepted {
                    Ok(tick)
                } else {
                    Err(String::from_utf8_lossy(&b[13..]).into_owned())
                };
                Ok(HostNext::RobotAnswer { robot, answer })
            }
            HOST_ACT => {
                let id = read_u64(b, 0).ok_or_else(|| bad("fault request"))?;
                let action = codec::decode::<FaultAction>(&b[8..]).map_err(|e| {
                    TransportError::Protocol(format!("zenoh: a fault request: {e}"))
                })?;
                Ok(HostNext::Act { id, action })
            }
            HOST_END => Ok(HostNext::End(read_u64(b, 0).ok_or_else(|| bad("end"))?)),
            // A join answer of an earlier relay of this host, or another's.
            _ => Ok(HostNext::Idle),
        }
    }
}

/// The world's access control for a run served by agent hosts: whatever a connected party puts
/// on a host's `down` key, or a `world` token it declares, is refused on arrival (only the world
/// speaks to hosts); a host's `up` messages go to the world alone. The seals make a forgery
/// useless; this keeps it from reaching anyone.
fn access_control(run_id: &str) -> String {
    format!(
        r#"{{
  enabled: true,
  default_permission: "allow",
  rules: [
    {{ id: "frames-from-the-world-only", permission: "deny", flows: ["ingress"],
       messages: ["put", "delete"], key_exprs: ["cogswarm/{run_id}/host/*/down"] }},
    {{ id: "the-world-token-is-the-worlds", permission: "deny", flows: ["ingress"],
       messages: ["liveliness_token"], key_exprs: ["cogswarm/{run_id}/world"] }},
    {{ id: "hosts-speak-to-the-world-only", permission: "deny", flows: ["egress"],
       messages: ["put", "delete"], key_exprs: ["cogswarm/{run_id}/host/*/up"] }},
  ],
  subjects: [{{ id: "every-connected-party" }}],
  policies: [{{
    rules: ["frames-from-the-world-only", "the-world-token-is-the-worlds",
            "hosts-speak-to-the-world-only"],
    subjects: ["every-connected-party"],
  }}],
}}"#
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn host_names_are_checked() {
        assert!(check_host_name("hostb").is_ok());
        assert!(check_host_name("node-07").is_ok());
        assert!(check_host_name("").is_err());
        assert!(check_host_name("Host").is_err());
        assert!(check_host_name("a/b").is_err());
        assert!(check_host_name(&"x".repeat(41)).is_err());
        assert!(check_host_name(&default_host_name()).is_ok());
    }

    #[test]
    fn a_frame_needs_the_poses_of_the_robots_in_sight_and_of_the_targets_once() {
        let mut a = Perception::empty(0, 1);
        a.robot_count = 2;
        a.robots[0].id = 3;
        a.robots[1].id = 5;
        let mut b = Perception::empty(1, 1);
        b.robot_count = 1;
        b.robots[0].id = 3;
        let mut published = vec![PeerPose::default(); 6];
        published[1].imitation_target = 4;
        published[0].imitation_target = -1;
        let mut seen = vec![false; 6];
        let needed = needed_poses(&[a, b], &published, &mut seen);
        assert_eq!(needed, vec![3, 5, 4]);
        assert!(
            seen.iter().all(|s| !s),
            "the marks are cleared for the next frame"
        );
    }

    fn pose(robot: u32, tick: u64, x: f64) -> PeerPose {
        PeerPose {
            tick,
            robot_id: robot,
            alive: 1,
            x,
            ..PeerPose::default()
        }
    }

    /// A dead robot's slot in the world's table holds the default pose (`robot_id` 0): the
    /// host's table gets it in that robot's slot, and robot 0's pose stays robot 0's.
    #[test]
    fn a_tick_frame_files_each_pose_in_its_robots_slot_a_dead_robots_too() {
        let mut world = vec![PeerPose::default(); 6];
        world[0] = pose(0, 7, 1.5);
        world[2] = pose(2, 7, 2.5);
        let mut frame = Vec::new();
        let perceptions = [Perception::empty(2, 1), Perception::empty(3, 1)];
        write_tick_frame(&mut frame, 8, &perceptions, &[0, 5, 2], &world);
        let mut host = TickFrame {
            tick: 0,
            perceptions: Vec::new(),
            published: vec![PeerPose::default(); 6],
        };
        // What the host held from tick 6, when robot 5 was alive.
        host.published[5] = pose(5, 6, 9.0);
        let (kind, b) = body(&frame).expect("a whole frame");
        assert_eq!(kind, HOST_TICK);
        read_tick_frame(b, &[2, 3, 4], "h", &mut host).unwrap();
        assert_eq!(host.tick, 8);
        let ids: Vec<_> = host
            .perceptions
            .iter()
            .map(|p| p.map(|p| p.robot_id))
            .collect();
        assert_eq!(ids, vec![Some(2), Some(3), None]);
        for k in [0, 5, 2] {
            assert_eq!(host.published[k], world[k], "slot {k}");
        }
        // A frame naming a slot the run does not have, or cut short, is refused.
        write_tick_frame(&mut frame, 9, &perceptions, &[0], &world);
        let at = frame.len() - sized::<PeerPose>() - 4;
        frame[at..at + 4].copy_from_slice(&6u32.to_le_bytes());
        let err = read_tick_frame(body(&frame).unwrap().1, &[2, 3], "h", &mut host).unwrap_err();
        assert!(err.to_string().contains("robot 6"), "{err}");
        let (_, b) = body(&frame).unwrap();
        let err = read_tick_frame(&b[..b.len() - 1], &[2, 3], "h", &mut host).unwrap_err();
        assert!(err.to_string().contains("short tick frame"), "{err}");
    }

    #[test]
    fn the_worlds_access_control_is_a_valid_zenoh_configuration() {
        let mut config = zenoh::Config::default();
        config
            .insert_json5("access_control", &access_control("t-1"))
            .expect("zenoh takes it");
    }
}
