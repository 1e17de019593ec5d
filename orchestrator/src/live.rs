//! `cogswarm run --view`: the flags, and the glue between a run's engine and the `view` crate.
//!
//! Where the lockstep runs, the view runs: in this process for the in-process engine and the
//! socket peer, in the world process for the process engine (which gets `--view-addr`,
//! `--view-rate`, `--view-maps` and the token in `COGSWARM_VIEW_TOKEN`). A robot's map comes
//! from its brain where the engine holds it; a process run's agents write checkpoints for the
//! view (`--view-maps`, every `faults.checkpoint_every` ticks), which it reads on demand.

use anyhow::{bail, Context, Result};
use proto::events::TickEvents;
use proto::faults::FaultRecord;
use proto::PeerPose;
use proto::Scenario;
use robot_agent::{checkpoint, CognitiveMapDump};
use std::net::{SocketAddr, TcpListener};
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
pub use view::ViewPlan;
use view::{LiveView, Scene, Shared, ViewServer};
use world_server::lockstep::{Interrupt, MapSketch, Observer};
use world_server::World;

/// The environment variable that hands the view's token to a world process.
pub const VIEW_TOKEN_ENV: &str = "COGSWARM_VIEW_TOKEN";
/// Where the view listens unless `--view-addr` says otherwise.
pub const DEFAULT_VIEW_ADDR: &str = "127.0.0.1:7878";

/// The view's flags of `cogswarm run`.
#[derive(Clone, Debug, clap::Args)]
pub struct ViewArgs {
    /// Serve a live view of the run in the browser (the URL is printed, with its token).
    #[arg(long)]
    pub view: bool,
    /// Where the view listens (port 0: any free port). Every request needs the printed URL's
    /// token, on 127.0.0.1 as on any other address.
    #[arg(long, value_name = "ADDR", default_value = DEFAULT_VIEW_ADDR, requires = "view")]
    pub view_addr: SocketAddr,
    /// Most frames the view takes a second (1..=60).
    #[arg(long, value_name = "N", default_value_t = 20, requires = "view",
          value_parser = clap::value_parser!(u32).range(1..=60))]
    pub view_rate: u32,
    /// Also serve the run on Foxglove's WebSocket protocol (Foxglove: Open connection, Foxglove
    /// WebSocket, `ws://ADDR`), on loopback only: the protocol carries no token (default
    /// 127.0.0.1:8765; port 0: any free port).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = DEFAULT_FOXGLOVE_ADDR,
          requires = "view")]
    pub foxglove: Option<SocketAddr>,
}

/// Where `--foxglove` listens unless told otherwise (Foxglove's own default port).
pub const DEFAULT_FOXGLOVE_ADDR: &str = "127.0.0.1:8765";

/// `addr` bound and let go: a port that is taken is named now, before anything starts, and port
/// 0 becomes the port the system gives.
fn free_addr(addr: SocketAddr, flag: &str) -> Result<SocketAddr> {
    let probe =
        TcpListener::bind(addr).with_context(|| format!("{flag} {addr}: cannot listen there"))?;
    probe.local_addr().with_context(|| format!("{flag} {addr}"))
}

impl ViewArgs {
    /// The plan of the flags, its address checked now (port 0 is given a free port), or `None`
    /// without `--view`.
    pub fn plan(&self) -> Result<Option<ViewPlan>> {
        if !self.view {
            return Ok(None);
        }
        let addr = free_addr(self.view_addr, "--view-addr")?;
        if !addr.ip().is_loopback() {
            tracing::warn!(%addr, "the view listens beyond this host: only its token guards it");
        }
        let foxglove = match self.foxglove {
            Some(fox) if !fox.ip().is_loopback() => bail!(
                "--foxglove {fox}: Foxglove's WebSocket protocol carries no token, so it is \
                 served on loopback only (127.0.0.1); from another machine, tunnel to it \
                 (ssh -L 8765:127.0.0.1:8765 HOST)"
            ),
            Some(fox) => Some(free_addr(fox, "--foxglove")?),
            None => None,
        };
        Ok(Some(ViewPlan {
            addr,
            token: view::new_token(),
            rate: self.view_rate,
            foxglove,
        }))
    }
}

/// The view's flags of a world process (`cogswarm world`), which the process engine passes.
#[derive(Clone, Debug, clap::Args)]
pub struct WorldViewArgs {
    /// Serve the live view here (the token is in `COGSWARM_VIEW_TOKEN`).
    #[arg(long, value_name = "ADDR")]
    pub view_addr: Option<SocketAddr>,
    /// Most frames the view takes a second.
    #[arg(long, value_name = "N", default_value_t = 20, requires = "view_addr",
          value_parser = clap::value_parser!(u32).range(1..=60))]
    pub view_rate: u32,
    /// Also serve the run on Foxglove's WebSocket protocol here (loopback).
    #[arg(long, value_name = "ADDR", requires = "view_addr")]
    pub foxglove_addr: Option<SocketAddr>,
    /// Where the agents write the checkpoints the view reads robots' maps from.
    #[arg(long, value_name = "DIR", requires = "view_addr")]
    pub view_maps: Option<PathBuf>,
}

/// A view being served: its server (stopped when dropped), the Foxglove feed if asked for, and
/// the lockstep's observer.
pub struct Watching {
    pub server: ViewServer,
    pub foxglove: Option<FoxgloveFeed>,
    pub observer: LiveView,
}

impl Watching {
    /// Starts the view of `plan` for a run of `scenario` by `engine`.
    pub fn start(plan: &ViewPlan, scenario: &Scenario, engine: &str) -> Result<Watching> {
        let shared = Shared::new(&Scene::of(scenario, engine));
        let server = ViewServer::start(plan.addr, plan.token.clone(), shared.clone())?;
        // The address only: the token is in no log (a world's log may be read by others).
        tracing::info!(addr = %server.addr(), "the live view is served");
        let foxglove = match plan.foxglove {
            Some(addr) => Some(FoxgloveFeed::start(addr, shared.clone(), scenario)?),
            None => None,
        };
        let observer = LiveView::new(shared, plan.rate, scenario.steps, scenario.goal_types());
        Ok(Watching {
            server,
            foxglove,
            observer,
        })
    }

    pub fn shared(&self) -> &Arc<Shared> {
        self.observer.shared()
    }
}

impl Drop for Watching {
    fn drop(&mut self) {
        self.observer.finish();
    }
}

/// The view of a run in this process (the in-process engine, the socket peer), if it has one.
pub fn watching(
    plan: Option<&ViewPlan>,
    scenario: &Scenario,
    engine: crate::trial::EngineKind,
) -> Result<Option<Watching>, crate::trial::TrialError> {
    plan.map(|plan| Watching::start(plan, scenario, engine.name()))
        .transpose()
        .map_err(|e| crate::trial::TrialError::Engine(format!("{e:#}")))
}

/// The observer maker of a world process started with `--view-addr`, or `None`.
pub fn world_observer(args: &WorldViewArgs) -> Result<Option<world_server::hub::MakeObserver>> {
    let Some(addr) = args.view_addr else {
        return Ok(None);
    };
    let token = match std::env::var(VIEW_TOKEN_ENV) {
        Ok(t) if !t.is_empty() => t,
        _ => bail!("--view-addr needs the view's token in {VIEW_TOKEN_ENV}"),
    };
    let plan = ViewPlan {
        addr,
        token,
        rate: args.view_rate,
        foxglove: args.foxglove_addr,
    };
    let maps = args.view_maps.clone();
    Ok(Some(Box::new(move |scenario: &Scenario, heartbeat| {
        let watching = Watching::start(&plan, scenario, "process")
            .map_err(|e| world_server::hub::ServeError::Refused(format!("{e:#}")))?;
        let key = link::secret::secret_from_env(link::secret::SECRET_ENV)
            .ok()
            .flatten()
            .map(checkpoint::CheckpointKey::from_secret);
        let every = scenario.faults.checkpoint_every;
        let mut watching = watching;
        watching.observer.set_heartbeat(heartbeat);
        if let (Some(dir), Some(key)) = (maps, key) {
            watching.observer.set_map_fallback(
                Box::new(move |robot| match checkpoint::read(&dir, robot, &key) {
                    Ok(Some((_, brain))) => Some(sketch(&brain.dump(), brain.current_place())),
                    Ok(None) => None,
                    Err(e) => {
                        tracing::debug!(robot, "the view cannot read the checkpoint: {e}");
                        None
                    }
                }),
                &format!(
                    "no checkpoint yet: this engine's agents write the map every {every} ticks"
                ),
            );
        }
        Ok(Box::new(watching) as Box<dyn Observer>)
    })))
}

/// The observer of a watched run is its view's; the server lives as long as it does.
impl Observer for Watching {
    fn hold(
        &mut self,
        tick: u64,
        world: &World,
        published: &[PeerPose],
        stop: &AtomicBool,
        maps: &mut dyn FnMut(u32) -> Option<MapSketch>,
    ) -> Result<bool, Interrupt> {
        self.observer.hold(tick, world, published, stop, maps)
    }

    fn watch(
        &mut self,
        tick: u64,
        world: &World,
        poses: &[PeerPose],
        events: &TickEvents,
        maps: &mut dyn FnMut(u32) -> Option<MapSketch>,
    ) {
        self.observer.watch(tick, world, poses, events, maps);
    }

    fn fault(&mut self, record: &FaultRecord) {
        self.observer.fault(record);
    }
}

/// A brain's map as the view draws it.
pub fn sketch(dump: &CognitiveMapDump, current: Option<u32>) -> MapSketch {
    let strongest = dump
        .transitions
        .iter()
        .map(|t| t.weight)
        .fold(0.0, f64::max)
        .max(1e-12);
    MapSketch {
        tick: dump.tick,
        cells: dump
            .place_cells
            .iter()
            .map(|c| {
                let mask = c
                    .motivations
                    .iter()
                    .filter(|&&k| (1..=32).contains(&k))
                    .fold(0u32, |m, &k| m | 1 << (k - 1));
                (c.id, c.recruited_at[0], c.recruited_at[1], mask)
            })
            .collect(),
        edges: dump
            .transitions
            .iter()
            .map(|t| (t.from, t.to, t.weight / strongest))
            .collect(),
        current,
    }
}

/// A viewer as a browser is one: takes the view's frames as fast as they come until `going` is
/// unset or the run is over; returns how many frames it took (`cogswarm bench --view`). It runs
/// on idle cores only (`SCHED_IDLE`), as the view's server does: what the bench then measures
/// is the view's cost to the run, not the viewer's own work (a browser on another machine).
pub fn follow(plan: &ViewPlan, going: &std::sync::atomic::AtomicBool) -> u64 {
    use std::sync::atomic::Ordering;
    view::idle_priority();
    let agent = ureq::AgentBuilder::new()
        .timeout(std::time::Duration::from_secs(5))
        .build();
    let (mut after, mut frames) = (0u64, 0u64);
    while going.load(Ordering::Relaxed) {
        let url = format!(
            "http://{}/api/frame?after={after}&token={}",
            plan.addr, plan.token
        );
        let body = agent
            .get(&url)
            .call()
            .ok()
            .and_then(|r| r.into_string().ok())
            .and_then(|b| serde_json::from_str::<serde_json::Value>(&b).ok());
        let Some(frame) = body else {
            // Not served yet, or gone: look again soon.
            std::thread::sleep(std::time::Duration::from_millis(50));
            continue;
        };
        if let Some(seq) = frame["seq"].as_u64() {
            if seq != after {
                frames += 1;
                after = seq;
            }
        }
        if frame["over"].as_bool() == Some(true) {
            break;
        }
    }
    frames
}

/// `--foxglove`: the live run on Foxglove's WebSocket protocol, through the Foxglove SDK's server,
/// fed from the view's frames by a thread of its own (under `SCHED_IDLE`, as the page's server:
/// never on the tick's path) with the same channels as `cogswarm export` (`crate::export`):
/// every robot's pose, mode and discovered goal types, the arena (again every few seconds, for
/// a client that connects late) and the deaths and faults on `/rosout`.
pub struct FoxgloveFeed {
    going: Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    pub port: u16,
}

/// How often the arena is sent again, for Foxglove clients that connected after the start.
const SCENE_EVERY: std::time::Duration = std::time::Duration::from_millis(500);

impl FoxgloveFeed {
    /// Starts the server on `addr` and its feed from `shared`'s frames.
    pub fn start(
        addr: SocketAddr,
        shared: Arc<Shared>,
        scenario: &Scenario,
    ) -> Result<FoxgloveFeed> {
        if !addr.ip().is_loopback() {
            bail!(
                "--foxglove {addr}: Foxglove's WebSocket protocol carries no token, so it is \
                 served on loopback only"
            );
        }
        let going = Arc::new(std::sync::atomic::AtomicBool::new(true));
        let (started, answer) = std::sync::mpsc::channel();
        let scenario = scenario.clone();
        let feeding = going.clone();
        let thread = std::thread::Builder::new()
            .name("foxglove".into())
            .spawn(move || {
                // The SDK's runtime threads start from here and inherit the policy.
                view::idle_priority();
                let ctx = foxglove::Context::new();
                let server = match ctx
                    .websocket_server()
                    .name("cogswarm")
                    .bind(addr.ip().to_string(), addr.port())
                    .start_blocking()
                {
                    Ok(server) => server,
                    Err(e) => {
                        let _ = started.send(Err(format!("--foxglove {addr}: {e}")));
                        return;
                    }
                };
                let channels = match crate::export::RunChannels::new(&ctx, &scenario) {
                    Ok(c) => c,
                    Err(e) => {
                        let _ = started.send(Err(format!("--foxglove: {e}")));
                        return;
                    }
                };
                let _ = started.send(Ok(server.port()));
                feed(&channels, &shared, &scenario, &feeding);
                server.stop().wait_blocking();
            })
            .context("cannot start the Foxglove server's thread")?;
        let port = match answer.recv() {
            Ok(Ok(port)) => port,
            Ok(Err(why)) => bail!("{why}"),
            Err(_) => bail!("the Foxglove server's thread ended before it listened"),
        };
        tracing::info!(port, "the run is served on Foxglove's WebSocket protocol");
        Ok(FoxgloveFeed {
            going,
            thread: Some(thread),
            port,
        })
    }
}

impl Drop for FoxgloveFeed {
    fn drop(&mut self) {
        self.going.store(false, std::sync::atomic::Ordering::SeqCst);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// Logs every new frame of `shared` on `channels` until the run is over or `going` is unset.
fn feed(
    channels: &crate::export::RunChannels,
    shared: &Shared,
    scenario: &Scenario,
    going: &std::sync::atomic::AtomicBool,
) {
    use crate::export::{EventLevel, RobotSample};
    let (mut seq, mut event_seq) = (0u64, 0u64);
    let mut scene_at: Option<std::time::Instant> = None;
    let mut samples = Vec::new();
    while going.load(std::sync::atomic::Ordering::SeqCst) {
        if scene_at.is_none_or(|t| t.elapsed() >= SCENE_EVERY) {
            scene_at = Some(std::time::Instant::now());
            if let Err(e) = channels.log_scene(scenario) {
                tracing::warn!("Foxglove: cannot send the arena: {e}");
            }
        }
        let Some(frame) = shared.frame_after(seq, std::time::Duration::from_millis(500)) else {
            continue;
        };
        if frame.seq == seq {
            continue;
        }
        seq = frame.seq;
        samples.clear();
        samples.extend(
            frame
                .robots
                .iter()
                .enumerate()
                .filter(|(_, r)| r.alive)
                .map(|(id, r)| RobotSample {
                    id: id as u32,
                    x: f64::from(r.x),
                    y: f64::from(r.y),
                    heading: f64::from(r.heading),
                    mode: proto::Mode::from_byte(r.mode).unwrap_or_default(),
                    discovered: r.discovered,
                }),
        );
        if let Err(e) = channels.log_robots(frame.tick, &samples) {
            tracing::warn!("Foxglove: cannot send the robots: {e}");
        }
        let seen = event_seq;
        for event in frame.events.iter().filter(|e| e.seq > seen) {
            event_seq = event.seq;
            let level = if event.kind == "death" {
                EventLevel::Warn
            } else {
                EventLevel::Info
            };
            if let Err(e) = channels.log_event(event.tick, level, &event.text) {
                tracing::warn!("Foxglove: cannot send an event: {e}");
            }
        }
        if frame.over {
            break;
        }
    }
}
