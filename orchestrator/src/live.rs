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
}

impl ViewArgs {
    /// The plan of the flags, its address checked now (port 0 is given a free port), or `None`
    /// without `--view`.
    pub fn plan(&self) -> Result<Option<ViewPlan>> {
        if !self.view {
            return Ok(None);
        }
        // Bound and let go: a port that is taken is named now, before anything starts, and
        // port 0 becomes the port the system gives.
        let probe = TcpListener::bind(self.view_addr)
            .with_context(|| format!("--view-addr {}: cannot listen there", self.view_addr))?;
        let addr = probe
            .local_addr()
            .with_context(|| format!("--view-addr {}", self.view_addr))?;
        drop(probe);
        if !addr.ip().is_loopback() {
            tracing::warn!(%addr, "the view listens beyond this host: only its token guards it");
        }
        Ok(Some(ViewPlan {
            addr,
            token: view::new_token(),
            rate: self.view_rate,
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
    /// Where the agents write the checkpoints the view reads robots' maps from.
    #[arg(long, value_name = "DIR", requires = "view_addr")]
    pub view_maps: Option<PathBuf>,
}

/// A view being served: its server (stopped when dropped) and the lockstep's observer.
pub struct Watching {
    pub server: ViewServer,
    pub observer: LiveView,
}

impl Watching {
    /// Starts the view of `plan` for a run of `scenario` by `engine`.
    pub fn start(plan: &ViewPlan, scenario: &Scenario, engine: &str) -> Result<Watching> {
        let shared = Shared::new(&Scene::of(scenario, engine));
        let server = ViewServer::start(plan.addr, plan.token.clone(), shared.clone())?;
        tracing::info!(url = %server.url(), "the live view is served");
        let observer = LiveView::new(shared, plan.rate, scenario.steps, scenario.goal_types());
        Ok(Watching { server, observer })
    }

    pub fn shared(&self) -> &Arc<Shared> {
        self.observer.shared()
    }
}

impl Drop for Watching {
    fn drop(&mut self) {
        self.observer.shared().finish();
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
