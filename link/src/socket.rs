//! The lockstep over Unix domain sockets: what a user would write instead of shared memory, kept
//! as the peer iceoryx2 is measured against (`cogswarm bench --engines process,sockets`).
//!
//! One listener (a socket file in the run's private scratch directory) and one stream per agent.
//! The messages are the contract's own fixed-size `#[repr(C)]` types sent as their bytes, as
//! iceoryx2 copies them into shared memory:
//! - agent -> world: [`AgentMessage`] (the join with the secret, then one command and pose per
//!   tick);
//! - world -> agent: a frame `[u32 length][u8 kind][body]`: the join's answer (the first tick and
//!   the scenario, to this agent alone), a tick (its [`Perception`] and the published poses of the
//!   peers it needs: those in sight and its imitation target, as they published them for the
//!   previous tick), or the end.
//!
//! The world's side is a [`Route`] of [`crate::exchange`], [`SocketRoute`]: it writes every
//! perception (blocking writes), then the exchange gathers the commands as for any route, the
//! route reading without blocking (`MSG_DONTWAIT`) and waiting in `poll(2)` on the streams still
//! awaited. An agent whose stream closes is lost (dead); one silent past the hang bound is lost
//! (stalled). There is no supervisor: the engine that hosts the route owns the agent processes.

use crate::exchange::{Arrival, JoinAnswer, Proof, Route};
use crate::hub::AgentId;
use crate::run::run_tag;
use crate::TransportError;
use proto::frames::{
    begin, put, read_tick, seal, sized, take, write_tick, FRAME_END, FRAME_JOINED, FRAME_REFUSED,
    FRAME_TICK, MAX_FRAME,
};
use proto::wire::{AgentMessage, DropCounts, WireHeader, KIND_COMMAND, KIND_JOIN};
use proto::{Command, PeerPose, Perception, Scenario};
use std::io::{ErrorKind, Read, Write};
use std::os::fd::AsRawFd;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn io(what: &str, e: std::io::Error) -> TransportError {
    TransportError::Protocol(format!("unix socket: {what}: {e}"))
}

pub use proto::frames::{FrameNext as SocketNext, SentPoses};

/// One robot's agent over a Unix socket: joined, then stepping in lockstep.
pub struct SocketAgent {
    stream: UnixStream,
    robot: u32,
    tag: u64,
    frame: Vec<u8>,
    perception: Perception,
    peers: SentPoses,
}

/// Reads one frame into `frame` (its kind first); `None` when the world closed the stream.
fn read_frame(stream: &mut UnixStream, frame: &mut Vec<u8>) -> Result<Option<u8>, TransportError> {
    let mut len = [0u8; 4];
    match stream.read_exact(&mut len) {
        Ok(()) => {}
        Err(e) if e.kind() == ErrorKind::UnexpectedEof => return Ok(None),
        Err(e) => return Err(io("read a frame", e)),
    }
    let len = u32::from_le_bytes(len) as usize;
    if len == 0 || len > MAX_FRAME {
        return Err(TransportError::Protocol(format!(
            "unix socket: a frame of {len} bytes (at most {MAX_FRAME})"
        )));
    }
    frame.resize(len, 0);
    stream
        .read_exact(frame)
        .map_err(|e| io("read a frame", e))?;
    Ok(Some(frame[0]))
}

impl SocketAgent {
    /// Connects to the world's socket at `path` (retrying until `connect_timeout`), asks for the
    /// body of `robot` with `secret`, and returns the scenario the world answers with.
    pub fn join(
        path: &Path,
        run_id: &str,
        robot: u32,
        secret: u64,
        connect_timeout: Duration,
    ) -> Result<(SocketAgent, crate::Joined), crate::JoinError> {
        let until = Instant::now() + connect_timeout;
        let mut stream = loop {
            match UnixStream::connect(path) {
                Ok(s) => break s,
                Err(e) if Instant::now() > until => {
                    return Err(io(&format!("connect to {}", path.display()), e).into())
                }
                Err(_) => std::thread::sleep(Duration::from_millis(10)),
            }
        };
        let tag = run_tag(run_id);
        let join = AgentMessage {
            header: WireHeader::new(KIND_JOIN, tag, 0, robot),
            secret,
            ..AgentMessage::default()
        };
        let mut out = Vec::with_capacity(sized::<AgentMessage>());
        put(&mut out, &join);
        stream.write_all(&out).map_err(|e| io("send the join", e))?;
        let mut frame = Vec::new();
        let joined = match read_frame(&mut stream, &mut frame)? {
            Some(FRAME_JOINED) if frame.len() >= 9 => {
                let tick = u64::from_le_bytes(frame[1..9].try_into().expect("8 bytes"));
                let toml = std::str::from_utf8(&frame[9..]).map_err(|_| {
                    TransportError::Protocol("unix socket: the scenario is not UTF-8".into())
                })?;
                crate::Joined {
                    scenario: Scenario::from_toml_str(toml, "the world's scenario")?,
                    first_tick: tick,
                }
            }
            Some(FRAME_REFUSED) => {
                return Err(crate::JoinError::Refused {
                    robot,
                    reason: String::from_utf8_lossy(&frame[1..]).into_owned(),
                })
            }
            Some(kind) => {
                return Err(TransportError::Protocol(format!(
                    "unix socket: a frame of kind {kind} where the join's answer was due"
                ))
                .into())
            }
            None => {
                return Err(TransportError::Protocol(
                    "unix socket: the world closed the stream before answering the join".into(),
                )
                .into())
            }
        };
        tracing::info!(robot, run_id, "joined over a unix socket");
        let goal_types = joined.scenario.goal_types();
        Ok((
            SocketAgent {
                stream,
                robot,
                tag,
                frame,
                perception: Perception::empty(robot, goal_types),
                peers: SentPoses::default(),
            },
            joined,
        ))
    }

    /// Waits for the next frame of the world.
    pub fn next_tick(&mut self) -> Result<SocketNext, TransportError> {
        let kind = read_frame(&mut self.stream, &mut self.frame)?.ok_or_else(|| {
            TransportError::Protocol("unix socket: the world is gone (stream closed)".into())
        })?;
        match kind {
            FRAME_TICK => {
                read_tick(
                    &self.frame[1..],
                    self.robot,
                    &mut self.perception,
                    &mut self.peers,
                )
                .map_err(|e| TransportError::Protocol(format!("unix socket: {e}")))?;
                let perception = &self.perception;
                if perception.alive == 0 {
                    return Ok(SocketNext::BodyDead {
                        tick: perception.tick,
                    });
                }
                Ok(SocketNext::Tick(perception.tick))
            }
            FRAME_END => Ok(SocketNext::End),
            kind => Err(TransportError::Protocol(format!(
                "unix socket: a frame of kind {kind} during the run"
            ))),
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
        let message = AgentMessage::command(self.tag, tick, self.robot, command, pose);
        self.frame.clear();
        put(&mut self.frame, &message);
        self.stream
            .write_all(&self.frame)
            .map_err(|e| io("send the command", e))
    }
}

/// One agent's stream, as the world holds it: reads never block (`MSG_DONTWAIT`), writes do.
struct Conn {
    stream: UnixStream,
    /// The connection's number: the agent's identity (node and origin) for the exchange.
    id: u128,
    /// A message read in part.
    partial: Vec<u8>,
    /// Its agent closed the stream (or it broke): the agent is dead.
    closed: bool,
}

/// How one non-blocking read of a stream ended.
enum Got {
    Message,
    Nothing,
    Closed,
}

impl Conn {
    fn new(stream: UnixStream, id: u128) -> Conn {
        Conn {
            stream,
            id,
            partial: Vec::with_capacity(sized::<AgentMessage>()),
            closed: false,
        }
    }

    /// Reads what is there, without waiting; a whole message lands in `message`.
    fn read(&mut self, message: &mut [u8]) -> Got {
        let want = message.len();
        while self.partial.len() < want {
            let mut buf = [0u8; 512];
            let room = (want - self.partial.len()).min(buf.len());
            // SAFETY: the buffer is valid for `room` bytes; the descriptor is the stream's.
            let got = unsafe {
                libc::recv(
                    self.stream.as_raw_fd(),
                    buf.as_mut_ptr().cast(),
                    room,
                    libc::MSG_DONTWAIT,
                )
            };
            match got {
                0 => {
                    self.closed = true;
                    return Got::Closed;
                }
                k if k > 0 => self.partial.extend_from_slice(&buf[..k as usize]),
                _ => match std::io::Error::last_os_error().kind() {
                    ErrorKind::WouldBlock => return Got::Nothing,
                    ErrorKind::Interrupted => {}
                    _ => {
                        self.closed = true;
                        return Got::Closed;
                    }
                },
            }
        }
        message.copy_from_slice(&self.partial);
        self.partial.clear();
        Got::Message
    }
}

/// The world's side of the socket peer, a [`Route`]: one listener, one stream per agent.
pub struct SocketRoute {
    path: PathBuf,
    listener: UnixListener,
    /// Each robot's agent's stream, once its join was accepted.
    streams: Vec<Option<Conn>>,
    /// Connections whose join has not been answered yet.
    joining: Vec<Conn>,
    /// Robots whose command of the current tick is still to be read.
    awaiting: Vec<bool>,
    /// The current tick.
    tick: u64,
    connections: u128,
    frame: Vec<u8>,
    message: Vec<u8>,
    polled: Vec<libc::pollfd>,
}

impl SocketRoute {
    /// Binds the listener at `path` (a file left there is replaced), for a run of `robots`.
    pub fn bind(path: &Path, robots: usize) -> Result<SocketRoute, TransportError> {
        let _ = std::fs::remove_file(path);
        let listener =
            UnixListener::bind(path).map_err(|e| io(&format!("bind {}", path.display()), e))?;
        listener
            .set_nonblocking(true)
            .map_err(|e| io("make the listener non-blocking", e))?;
        Ok(SocketRoute {
            path: path.to_path_buf(),
            listener,
            streams: (0..robots).map(|_| None).collect(),
            joining: Vec::new(),
            awaiting: vec![false; robots],
            tick: 0,
            connections: 0,
            frame: Vec::new(),
            message: vec![0; sized::<AgentMessage>()],
            polled: Vec::new(),
        })
    }

    /// Waits up to `timeout` until one of the awaited streams (or, with `listener`, the
    /// listener or a joining stream) has something to read.
    fn poll(&mut self, timeout: Duration, listener: bool) {
        self.polled.clear();
        let event = |fd| libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        for (robot, conn) in self.streams.iter().enumerate() {
            if let Some(conn) = conn.as_ref().filter(|c| self.awaiting[robot] && !c.closed) {
                self.polled.push(event(conn.stream.as_raw_fd()));
            }
        }
        if listener {
            self.polled.push(event(self.listener.as_raw_fd()));
            for conn in &self.joining {
                self.polled.push(event(conn.stream.as_raw_fd()));
            }
        }
        if self.polled.is_empty() {
            std::thread::sleep(timeout);
            return;
        }
        let ms = timeout.as_micros().div_ceil(1000).min(i32::MAX as u128) as i32;
        // SAFETY: `polled` is a valid array of `len` pollfd structures.
        unsafe {
            libc::poll(
                self.polled.as_mut_ptr(),
                self.polled.len() as libc::nfds_t,
                ms,
            );
        }
    }
}

impl Route for SocketRoute {
    fn name(&self) -> &'static str {
        "socket"
    }

    /// Every live stream gets its robot's perception with the poses it needs from `published`;
    /// a robot whose body died gets its last perception (alive 0) and its stream is closed.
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
        self.tick = tick;
        for (i, &expect) in expected.iter().enumerate().take(self.streams.len()) {
            self.awaiting[i] = false;
            let Some(conn) = self.streams[i].as_mut() else {
                continue;
            };
            let mut perception = Perception::empty(i as u32, goal_types);
            perceive(i, &mut perception);
            if !expect && perception.alive != 0 {
                continue;
            }
            write_tick(&mut self.frame, &perception, published);
            if conn.stream.write_all(&self.frame).is_err() {
                conn.closed = true;
            }
            if perception.alive == 0 {
                // Told its body died: nothing more to say to it.
                self.streams[i] = None;
                continue;
            }
            self.awaiting[i] = expect;
        }
        Ok(())
    }

    fn receive(
        &mut self,
        out: &mut Vec<Arrival>,
        drops: &mut DropCounts,
    ) -> Result<(), TransportError> {
        loop {
            match self.listener.accept() {
                Ok((stream, _)) => {
                    stream
                        .set_nonblocking(false)
                        .map_err(|e| io("set up an agent's stream", e))?;
                    self.connections += 1;
                    self.joining.push(Conn::new(stream, self.connections));
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) => return Err(io("accept an agent", e)),
            }
        }
        let mut i = 0;
        while i < self.joining.len() {
            match self.joining[i].read(&mut self.message) {
                Got::Nothing => i += 1,
                Got::Closed => {
                    tracing::warn!("a connection sent no join: dropped");
                    drops.malformed += 1;
                    self.joining.swap_remove(i);
                }
                Got::Message => {
                    let message: AgentMessage = take(&self.message).expect("sized");
                    let id = self.joining[i].id;
                    out.push(Arrival::Join {
                        message,
                        node: id,
                        origin: id,
                        proof: Proof::Secret(message.secret),
                    });
                    i += 1;
                }
            }
        }
        for robot in 0..self.streams.len() {
            if !self.awaiting[robot] {
                continue;
            }
            let Some(conn) = self.streams[robot].as_mut() else {
                continue;
            };
            while let Got::Message = conn.read(&mut self.message) {
                let message: AgentMessage = take(&self.message).expect("sized");
                out.push(Arrival::Command {
                    message,
                    origin: conn.id,
                });
                // A late answer to an earlier tick is dropped by the exchange; this tick's ends
                // the wait on this stream.
                if message.header.kind == KIND_COMMAND && message.header.tick == self.tick {
                    self.awaiting[robot] = false;
                    break;
                }
            }
        }
        Ok(())
    }

    fn wait(&mut self, _tick: u64, timeout: Duration, _drops: &mut DropCounts) -> bool {
        self.poll(timeout, false);
        true
    }

    fn wait_joins(&mut self, timeout: Duration) {
        self.poll(timeout, true);
    }

    /// Nothing to look at: a stream whose agent died reads as closed in `receive`.
    fn refresh_liveness(&mut self) {}

    fn alive(&self, agent: AgentId) -> Option<bool> {
        Some(
            self.streams
                .iter()
                .flatten()
                .any(|c| c.id == agent.node && !c.closed),
        )
    }

    fn gave_up(&mut self, robot: usize, _tick: u64) {
        self.streams[robot] = None;
        self.awaiting[robot] = false;
    }

    fn answer_join(
        &mut self,
        message: &AgentMessage,
        node: u128,
        answer: JoinAnswer<'_>,
    ) -> Result<(), TransportError> {
        let Some(at) = self.joining.iter().position(|c| c.id == node) else {
            return Ok(());
        };
        let mut conn = self.joining.swap_remove(at);
        match answer {
            JoinAnswer::Accepted {
                tick,
                scenario_toml,
            } => {
                begin(&mut self.frame, FRAME_JOINED);
                self.frame.extend_from_slice(&tick.to_le_bytes());
                self.frame.extend_from_slice(scenario_toml.as_bytes());
                seal(&mut self.frame);
                conn.stream
                    .write_all(&self.frame)
                    .map_err(|e| io("answer a join", e))?;
                let robot = message.header.robot_id as usize;
                self.streams[robot] = Some(conn);
            }
            JoinAnswer::Refused(reason) => {
                begin(&mut self.frame, FRAME_REFUSED);
                self.frame.extend_from_slice(reason.as_bytes());
                seal(&mut self.frame);
                let _ = conn.stream.write_all(&self.frame);
            }
        }
        Ok(())
    }

    /// Tells every agent still connected that the run is over after `ticks` ticks.
    fn end(&mut self, ticks: u64, _goal_types: u32) -> Result<(), TransportError> {
        begin(&mut self.frame, FRAME_END);
        self.frame.extend_from_slice(&ticks.to_le_bytes());
        seal(&mut self.frame);
        for conn in self.streams.iter_mut().flatten() {
            let _ = conn.stream.write_all(&self.frame);
        }
        Ok(())
    }
}

impl Drop for SocketRoute {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}
