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
//! Blocking I/O, sequential: the world writes every perception, then reads every command in
//! robot-id order with the deadline as a read timeout. An agent whose stream closes is lost
//! (dead); one silent past the hang bound is lost (stalled). There is no supervisor: the engine
//! that hosts [`SocketHub`] owns the agent processes.

use crate::frames::{
    begin, put, read_tick, seal, sized, take, write_tick, FRAME_END, FRAME_JOINED, FRAME_REFUSED,
    FRAME_TICK, MAX_FRAME,
};
use crate::hub::{Admission, HubError};
use crate::run::run_tag;
use crate::TransportError;
use proto::faults::LostAgent;
use proto::wire::{AgentMessage, DropCounts, WireHeader, KIND_COMMAND, KIND_JOIN};
use proto::{Command, PeerPose, Perception, Scenario};
use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn io(what: &str, e: std::io::Error) -> TransportError {
    TransportError::Protocol(format!("unix socket: {what}: {e}"))
}

pub use crate::frames::{FrameNext as SocketNext, SentPoses};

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

/// How a socket hub is set up.
pub struct SocketHubOptions {
    /// The socket file (in a directory only this user may enter).
    pub path: PathBuf,
    pub run_id: String,
    pub robots: usize,
    /// The scenario each accepted agent builds its brain from.
    pub scenario_toml: String,
    pub secret: Option<u64>,
    /// How long to wait for a robot's command before looking again (and checking `stop`).
    pub deadline: Duration,
    /// A live agent silent for this long is declared hung.
    pub hang: Duration,
    /// How long to wait for every agent to join.
    pub connect_timeout: Duration,
    /// Set by a signal handler: every wait ends with [`HubError::Stopped`].
    pub stop: Arc<AtomicBool>,
}

/// The world's side of the socket peer.
pub struct SocketHub {
    options: SocketHubOptions,
    tag: u64,
    listener: UnixListener,
    streams: Vec<Option<UnixStream>>,
    admission: Admission,
    drops: DropCounts,
    frame: Vec<u8>,
    message: Vec<u8>,
}

/// How a read of one message ended.
enum Got {
    Message,
    Closed,
    Silent,
}

/// Reads one whole `buf` from `stream`, waiting past read timeouts once part of it came; `Silent`
/// when nothing came before the stream's read timeout.
fn read_message(stream: &mut UnixStream, buf: &mut [u8]) -> std::io::Result<Got> {
    let mut filled = 0;
    while filled < buf.len() {
        match stream.read(&mut buf[filled..]) {
            Ok(0) => return Ok(Got::Closed),
            Ok(k) => filled += k,
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                if filled == 0 {
                    return Ok(Got::Silent);
                }
            }
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) if e.kind() == ErrorKind::ConnectionReset => return Ok(Got::Closed),
            Err(e) => return Err(e),
        }
    }
    Ok(Got::Message)
}

impl SocketHub {
    /// Binds the listener at `options.path` (a file left there is replaced).
    pub fn bind(options: SocketHubOptions) -> Result<SocketHub, TransportError> {
        let _ = std::fs::remove_file(&options.path);
        let listener = UnixListener::bind(&options.path)
            .map_err(|e| io(&format!("bind {}", options.path.display()), e))?;
        listener
            .set_nonblocking(true)
            .map_err(|e| io("make the listener non-blocking", e))?;
        Ok(SocketHub {
            tag: run_tag(&options.run_id),
            streams: (0..options.robots).map(|_| None).collect(),
            admission: Admission::new(options.robots, options.secret, None, Vec::new()),
            drops: DropCounts::default(),
            frame: Vec::new(),
            message: vec![0; sized::<AgentMessage>()],
            listener,
            options,
        })
    }

    /// What the hub dropped so far.
    pub fn drops(&self) -> &DropCounts {
        &self.drops
    }

    fn stopped(&self) -> bool {
        self.options.stop.load(Ordering::SeqCst)
    }

    /// Admission: one stream per robot, each with a join showing the secret. `check` is called
    /// while waiting (the engine fails admission when one of its agents died).
    pub fn admit(
        &mut self,
        mut check: impl FnMut() -> Result<(), TransportError>,
    ) -> Result<(), HubError> {
        let n = self.options.robots;
        let started = Instant::now();
        let mut connections = 0u128;
        while self.admission.joined() < n {
            if self.stopped() {
                return Err(HubError::Stopped);
            }
            let mut stream = match self.listener.accept() {
                Ok((stream, _)) => stream,
                Err(e) if e.kind() == ErrorKind::WouldBlock => {
                    if started.elapsed() > self.options.connect_timeout {
                        return Err(TransportError::Protocol(format!(
                            "after {} s only {} of {n} agents joined over the unix socket",
                            self.options.connect_timeout.as_secs(),
                            self.admission.joined()
                        ))
                        .into());
                    }
                    check()?;
                    std::thread::sleep(Duration::from_millis(1));
                    continue;
                }
                Err(e) => return Err(io("accept an agent", e).into()),
            };
            connections += 1;
            stream
                .set_nonblocking(false)
                .and_then(|()| stream.set_read_timeout(Some(self.options.deadline)))
                .map_err(|e| io("set up an agent's stream", e))?;
            let got = read_message(&mut stream, &mut self.message);
            let Ok(Got::Message) = got else {
                tracing::warn!("a connection sent no join: dropped");
                self.drops.malformed += 1;
                continue;
            };
            let join: AgentMessage = take(&self.message).expect("sized");
            if !self.drops.admit(&join.header, self.tag, KIND_JOIN) {
                continue;
            }
            let robot = join.header.robot_id;
            match self
                .admission
                .decide(robot, join.secret, connections, connections)
            {
                Ok(()) => {
                    begin(&mut self.frame, FRAME_JOINED);
                    self.frame.extend_from_slice(&0u64.to_le_bytes());
                    self.frame
                        .extend_from_slice(self.options.scenario_toml.as_bytes());
                    seal(&mut self.frame);
                    stream
                        .write_all(&self.frame)
                        .map_err(|e| io("answer a join", e))?;
                    self.streams[robot as usize] = Some(stream);
                }
                Err(reason) => {
                    tracing::warn!(robot, %reason, "join refused");
                    begin(&mut self.frame, FRAME_REFUSED);
                    self.frame.extend_from_slice(reason.as_bytes());
                    seal(&mut self.frame);
                    let _ = stream.write_all(&self.frame);
                }
            }
        }
        tracing::info!(
            robots = n,
            seconds = started.elapsed().as_secs_f64(),
            "every agent joined over the unix socket"
        );
        Ok(())
    }

    /// One tick's exchange, as `WorldHub::exchange`: every live stream gets its robot's
    /// perception (filled by `perceive`) with the poses it needs from `published`; then the
    /// command and pose of every `expected` robot are read into `commands` and `poses`. A robot
    /// whose body died gets its last perception (alive 0) and its stream is closed.
    #[allow(clippy::too_many_arguments)]
    pub fn exchange(
        &mut self,
        tick: u64,
        expected: &mut [bool],
        mut perceive: impl FnMut(usize, &mut Perception),
        goal_types: u32,
        published: &[PeerPose],
        commands: &mut [Option<Command>],
        poses: &mut [PeerPose],
        lost: &mut Vec<LostAgent>,
    ) -> Result<(), HubError> {
        let n = self.options.robots;
        let started = Instant::now();
        for i in 0..n {
            commands[i] = None;
            poses[i] = PeerPose::default();
            if self.streams[i].is_none() {
                expected[i] = false;
                continue;
            }
            let mut perception = Perception::empty(i as u32, goal_types);
            perceive(i, &mut perception);
            if !expected[i] && perception.alive != 0 {
                continue;
            }
            write_tick(&mut self.frame, &perception, published);
            let sent = self.streams[i]
                .as_mut()
                .expect("checked")
                .write_all(&self.frame);
            if perception.alive == 0 {
                // Told its body died: nothing more to say to it.
                self.streams[i] = None;
                continue;
            }
            if sent.is_err() {
                self.lose(i, false, started, expected, lost);
            }
        }
        for i in 0..n {
            if !expected[i] {
                continue;
            }
            let stream = self.streams[i]
                .as_mut()
                .expect("expected robots have a stream");
            loop {
                match read_message(stream, &mut self.message) {
                    Ok(Got::Message) => {}
                    Ok(Got::Silent) => {
                        if self.options.stop.load(Ordering::SeqCst) {
                            return Err(HubError::Stopped);
                        }
                        if started.elapsed() >= self.options.hang {
                            self.lose(i, true, started, expected, lost);
                            break;
                        }
                        continue;
                    }
                    Ok(Got::Closed) | Err(_) => {
                        self.lose(i, false, started, expected, lost);
                        break;
                    }
                }
                let message: AgentMessage = take(&self.message).expect("sized");
                if !self.drops.admit(&message.header, self.tag, KIND_COMMAND) {
                    continue;
                }
                if message.header.tick != tick || message.command.tick != tick {
                    self.drops.wrong_tick += 1;
                    continue;
                }
                if message.header.robot_id as usize != i
                    || message.command.robot_id as usize != i
                    || message.pose.robot_id as usize != i
                {
                    self.drops.wrong_robot += 1;
                    continue;
                }
                commands[i] = Some(message.command);
                poses[i] = message.pose;
                break;
            }
        }
        Ok(())
    }

    fn lose(
        &mut self,
        robot: usize,
        stalled: bool,
        started: Instant,
        expected: &mut [bool],
        lost: &mut Vec<LostAgent>,
    ) {
        tracing::warn!(robot, stalled, "agent lost over the unix socket");
        self.streams[robot] = None;
        self.admission.forget(robot);
        expected[robot] = false;
        lost.push(LostAgent {
            robot: robot as u32,
            stalled,
            detection_ms: started.elapsed().as_secs_f64() * 1e3,
        });
    }

    /// Tells every agent still connected that the run is over after `ticks` ticks.
    pub fn end(&mut self, ticks: u64) {
        begin(&mut self.frame, FRAME_END);
        self.frame.extend_from_slice(&ticks.to_le_bytes());
        seal(&mut self.frame);
        for stream in self.streams.iter_mut().flatten() {
            let _ = stream.write_all(&self.frame);
        }
    }
}

impl Drop for SocketHub {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.options.path);
    }
}
