//! `cogswarm`: run swarms of mortal robots that learn cognitive maps and imitate one another.

use anyhow::{anyhow, bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use orchestrator::trial::TrialError;
use orchestrator::{run_trial, EngineKind, TrialOptions};
use proto::overrides::{Override, OverrideError, ROBOTS_KEY};
use proto::Scenario;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

mod commands;
mod fault_flags;

#[derive(Parser)]
#[command(
    name = "cogswarm",
    version,
    about = "Simulate, run and measure swarms of robots that learn cognitive maps and imitate one another"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run one trial and write its run directory.
    Run(Box<RunArgs>),
    /// Measure ticks/s and memory of both engines on real trials.
    Bench(BenchArgs),
    /// Run a sweep of trials (default: the paper's experiment), then report on it.
    Sweep(commands::SweepArgs),
    /// Write a sweep's statistics, figures and replay from its directory.
    Report(commands::ReportArgs),
    /// Write replay.html for one run directory.
    Replay(commands::ReplayArgs),
    /// Write one run directory as an MCAP file (ROS 2 messages: Foxglove, ros2 bag).
    Export(commands::ExportArgs),
    /// Remove what dead runs of this user left behind (never a live run's files).
    Clean(commands::CleanArgs),
    /// Serve one world of a run over iceoryx2 (what the process engine starts; also by hand).
    World(WorldCommand),
    /// Drive one robot of a run with its brain (what the process engine starts; also by hand).
    Agent(robot_agent::agent::AgentArgs),
    /// Be this host's relay for a range of robots of a run whose world is on another host
    /// (`cogswarm run --remote`): start their agents here and relay every tick over Zenoh.
    Agents(RemoteAgentsArgs),
    /// One follower of `cogswarm bench --floor` (which starts it): answers the doorbell of a
    /// floor run, nothing else.
    #[command(hide = true)]
    FloorAgent(FloorAgentArgs),
}

#[derive(clap::Args)]
struct WorldCommand {
    #[command(flatten)]
    world: world_server::hub::WorldArgs,
    #[command(flatten)]
    view: orchestrator::live::WorldViewArgs,
}

#[derive(clap::Args)]
struct FloorAgentArgs {
    /// Run id of the floor run (default: `COGSWARM_RUN_ID`, which `cogswarm bench` sets).
    #[arg(long, env = link::process::RUN_ID_ENV, hide_env_values = true)]
    run_id: String,
    /// Answer the start line and this many ticks, then exit.
    #[arg(long)]
    ticks: u64,
    /// Give up opening the run's doorbell after this long (s).
    #[arg(long, default_value_t = 60)]
    connect_timeout_s: u64,
}

/// `cogswarm floor-agent`: one follower of a floor run ([`link::floor::follow`]).
fn floor_agent(args: &FloorAgentArgs) -> std::process::ExitCode {
    link::process::start_process("floor-agent", "warn");
    let timeout = std::time::Duration::from_secs(args.connect_timeout_s);
    match link::floor::follow(&args.run_id, args.ticks, timeout) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("floor-agent: error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

#[derive(clap::Args)]
struct RemoteAgentsArgs {
    /// Run id of the world to join (printed by `cogswarm run --run-id`).
    #[arg(long)]
    run_id: String,
    /// The robots to drive here: ids and ranges (`30-59`, `0,4,7-9`).
    #[arg(long, value_parser = robot_list)]
    robots: RobotList,
    /// The world's Zenoh endpoint (repeatable): `tls/HOST:PORT`, or `tcp/127.0.0.1:PORT` on
    /// loopback. The agents show the secret in `COGSWARM_RUN_SECRET`.
    #[arg(long, value_name = "ENDPOINT", required = true)]
    connect: Vec<String>,
    #[command(flatten)]
    zenoh: world_server::hub::ZenohArgs,
    /// Each agent's log: DIR/robot-<K>.log (default: ./agents-<run id>/).
    #[arg(long, value_name = "DIR")]
    log_dir: Option<PathBuf>,
    /// Checkpoints of the agents' brains (a restarted agent resumes from its own).
    #[arg(long, value_name = "DIR")]
    checkpoint_dir: Option<PathBuf>,
    /// This host's name: the world admits it for the robots given to this name
    /// (`--remote 30-59@NAME`) and its certificate names it (default: the machine's name).
    #[arg(long, value_name = "NAME", value_parser = host_name)]
    host: Option<String>,
    /// Restart an agent of this host at most this many times when the world asks (the run's
    /// `faults.restart = "on-failure"` decides when; 0: never).
    #[arg(long, default_value_t = 3)]
    max_restarts: u32,
    /// How long the relay tries to join the world (s).
    #[arg(long, default_value_t = 60, value_parser = clap::value_parser!(u64).range(1..=3600))]
    connect_timeout_s: u64,
}

fn host_name(text: &str) -> Result<String, String> {
    link::hosts::check_host_name(text).map(|()| text.to_string())
}

/// Robots given to other hosts, as one `--remote` value: ids and ranges, and after an `@` the
/// one host that may serve them (`30-59@hostb`).
#[derive(Clone, Debug)]
struct RemoteRobots {
    robots: Vec<u32>,
    host: Option<String>,
}

fn parse_remote_robots(text: &str) -> Result<RemoteRobots, String> {
    let (list, host) = match text.split_once('@') {
        Some((list, host)) => (list, Some(host_name(host)?)),
        None => (text, None),
    };
    Ok(RemoteRobots {
        robots: orchestrator::relay::parse_robot_list(list)?,
        host,
    })
}

/// Robot ids and ranges, as one flag's value (`30-59`, `0,4,7-9`).
#[derive(Clone, Debug)]
struct RobotList(Vec<u32>);

/// `--run-id`, checked with the other flags (not only when the trial starts).
fn run_id_flag(text: &str) -> Result<String, String> {
    link::run::check_run_id(text)
        .map(|()| text.to_owned())
        .map_err(|e| e.to_string())
}

fn robot_list(text: &str) -> Result<RobotList, String> {
    orchestrator::relay::parse_robot_list(text).map(RobotList)
}

/// Robot ids written back as ranges (`3-5,9`).
fn robot_ranges(robots: &[u32]) -> String {
    let mut parts: Vec<String> = Vec::new();
    let mut i = 0;
    while i < robots.len() {
        let mut j = i;
        while j + 1 < robots.len() && robots[j + 1] == robots[j] + 1 {
            j += 1;
        }
        parts.push(if i == j {
            robots[i].to_string()
        } else {
            format!("{}-{}", robots[i], robots[j])
        });
        i = j + 1;
    }
    parts.join(",")
}

fn agents(args: &RemoteAgentsArgs) -> Result<()> {
    link::run::check_run_id(&args.run_id).context("--run-id")?;
    let secret = link::secret::secret_from_env(link::secret::SECRET_ENV)?.ok_or_else(|| {
        anyhow!(
            "{} is unset: remote agents show the run's secret to join (the value given to \
             `cogswarm run`)",
            link::secret::SECRET_ENV
        )
    })?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("cannot install the signal handler")?;
    }
    let options = orchestrator::relay::RelayOptions {
        run_id: args.run_id.clone(),
        host: args
            .host
            .clone()
            .unwrap_or_else(link::hosts::default_host_name),
        robots: args.robots.0.clone(),
        endpoints: args.zenoh.endpoints(&args.connect, "--connect")?,
        secret,
        log_dir: args
            .log_dir
            .clone()
            .unwrap_or_else(|| PathBuf::from(format!("agents-{}", args.run_id))),
        checkpoint_dir: args.checkpoint_dir.clone(),
        max_restarts: args.max_restarts,
        connect_timeout: std::time::Duration::from_secs(args.connect_timeout_s),
        stop,
    };
    let outcomes = orchestrator::relay::serve(&options)?;
    let failed: Vec<_> = outcomes.iter().filter(|o| o.failure.is_some()).collect();
    let restarts: u32 = outcomes.iter().map(|o| o.restarts).sum();
    let killed = outcomes.iter().filter(|o| o.killed_by_plan).count();
    println!(
        "cogswarm agents: host {}, {} robots, {} ended ({killed} killed by the fault plan), {} \
         failed, {restarts} restarts; logs in {}",
        options.host,
        outcomes.len(),
        outcomes.len() - failed.len(),
        failed.len(),
        options.log_dir.display()
    );
    if failed.is_empty() {
        return Ok(());
    }
    for o in &failed {
        eprintln!(
            "  robot {}: {}",
            o.robot,
            o.failure.as_deref().unwrap_or_default()
        );
    }
    bail!(
        "{} of {} remote agents failed",
        failed.len(),
        outcomes.len()
    )
}

/// The `--engine` values: `process` (a world process and one agent process per robot, over
/// iceoryx2), `inproc` (world and brains in one process) and `sockets` (the socket peer: the
/// world here, one agent process per robot, over Unix domain sockets).
fn engine_parser() -> impl clap::builder::TypedValueParser<Value = EngineKind> {
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(EngineKind::ALL.map(EngineKind::name))
        .map(|name: String| EngineKind::from_name(&name).expect("one of the possible values"))
}

#[derive(Clone, Copy, ValueEnum)]
enum OnOff {
    On,
    Off,
}

#[derive(Clone, Copy, ValueEnum)]
enum ClockFlag {
    Lockstep,
    Realtime,
}

#[derive(clap::Args)]
struct RunArgs {
    /// Scenario file (TOML); without it, the embedded `paper` scenario.
    scenario: Option<PathBuf>,
    /// Number of robots (replaces the scenario's population).
    #[arg(long)]
    robots: Option<usize>,
    /// Number of ticks.
    #[arg(long)]
    steps: Option<u64>,
    /// Imitation on or off.
    #[arg(long, value_enum)]
    imitation: Option<OnOff>,
    /// Scenario seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Trial number (a second coordinate of every random stream).
    #[arg(long)]
    trial: Option<u64>,
    /// Engine.
    #[arg(long, value_parser = engine_parser(), default_value = "process")]
    engine: EngineKind,
    /// Write every robot's cognitive map to DIR/maps/robot-<id>.json.
    #[arg(long)]
    dump_maps: bool,
    /// Write every robot's learned map to DIR/robot-<id>.map (versioned binary, checksummed) at
    /// the end of the run, or at its death: the files a `leader` robot starts from.
    #[arg(long, value_name = "DIR")]
    save_maps: Option<PathBuf>,
    /// Keep every robot's pose every N ticks in DIR/trajectories.csv (0: none).
    #[arg(long, default_value_t = 0, value_name = "N")]
    trajectory_every: u64,
    /// Run id of the process engine (a-z, 0-9, '-'; default: a fresh one): lets other processes
    /// (a bridge, a viewer) find the run's services.
    #[arg(long, value_parser = run_id_flag)]
    run_id: Option<String>,
    /// Robot ids whose agent cogswarm does not start (process engine): a bridge or a
    /// `robot-agent --run-id ID --id K` started by hand drives them. Repeatable.
    #[arg(long, value_name = "K")]
    external: Vec<u32>,
    /// Robots whose agents run on other hosts (ids and ranges, `30-59`, repeatable; process
    /// engine), `30-59@hostb` for the one host named `hostb`: the world serves them over Zenoh on
    /// --listen, and `cogswarm agents` on each host is its relay. Hosts join with the secret in
    /// `COGSWARM_RUN_SECRET`, which must be set.
    #[arg(long, value_name = "ROBOTS[@HOST]", value_parser = parse_remote_robots, requires_all = ["listen", "run_id"])]
    remote: Vec<RemoteRobots>,
    /// Where the world listens for remote agents (repeatable): `tls/ADDRESS:PORT` with the
    /// certificates, or `tcp/127.0.0.1:PORT` on loopback.
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
    #[command(flatten)]
    zenoh: world_server::hub::ZenohArgs,
    /// Robot ids whose body is external (`bridge.robots`, process engine, real-time clock): a
    /// `robot-bridge` started by hand reports its measured pose and carries its commands out
    /// (docs/bridge.md). Repeatable.
    #[arg(long, value_name = "K")]
    bridged: Vec<u32>,
    /// The world's clock (`clock.mode`): `lockstep` waits for every command; `realtime` starts a
    /// tick every `--tick-ms`, a late command keeping the previous one (process engine).
    #[arg(long, value_enum)]
    clock: Option<ClockFlag>,
    /// Period of a real-time tick (`clock.tick_ms`, ms).
    #[arg(long, value_name = "MS")]
    tick_ms: Option<u64>,
    /// Output directory (default: runs/<scenario>-<seed>-<timestamp>/).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print nothing but errors.
    #[arg(long, short)]
    quiet: bool,
    #[command(flatten)]
    view: orchestrator::live::ViewArgs,
    /// Process engine: end the run (failure.json) when the world sends nothing for this many
    /// seconds (default: longer than any wait the world makes; see docs/faults.md).
    #[arg(long, value_name = "SECONDS", value_parser = clap::value_parser!(u64).range(1..=604_800))]
    watchdog: Option<u64>,
    #[command(flatten)]
    faults: fault_flags::FaultArgs,
    /// Set any scenario key, as a sweep file does: `KEY=VALUE` (e.g. `imitation.eta=0.02`,
    /// `goal[0].x=-3.0`) or `KEY+=VALUE` to append to a list (e.g.
    /// `faults.kill+={robot=3,tick=50}`). Repeatable; applied in order, after the other flags.
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = Override::parse)]
    set: Vec<Override>,
}

impl RunArgs {
    /// The flags as overrides of the one grammar (`proto::overrides`), in the order they apply:
    /// `--robots N` is `robots=N`, `--steps N` `steps=N`, `--seed S` `seed=S`, `--trial K`
    /// `trial=K`, `--imitation on|off` `imitation.enabled=true|false`, then the fault flags,
    /// then every `--set` in order.
    fn overrides(&self) -> Result<Vec<Override>, OverrideError> {
        let mut out = Vec::new();
        if let Some(n) = self.robots {
            out.push(Override::set_whole(ROBOTS_KEY, n as u64)?);
        }
        for (key, value) in [
            ("steps", self.steps),
            ("seed", self.seed),
            ("trial", self.trial),
        ] {
            if let Some(v) = value {
                out.push(Override::set_whole(key, v)?);
            }
        }
        if let Some(flag) = self.imitation {
            out.push(Override::set(
                "imitation.enabled",
                matches!(flag, OnOff::On),
            ));
        }
        if let Some(clock) = self.clock {
            out.push(Override::set(
                "clock.mode",
                match clock {
                    ClockFlag::Lockstep => "lockstep",
                    ClockFlag::Realtime => "realtime",
                },
            ));
        }
        if let Some(ms) = self.tick_ms {
            out.push(Override::set_whole("clock.tick_ms", ms)?);
        }
        for &k in &self.bridged {
            out.push(Override::append("bridge.robots", i64::from(k)));
        }
        out.extend(self.faults.overrides()?);
        out.extend(self.set.iter().cloned());
        Ok(out)
    }
}

fn main() -> std::process::ExitCode {
    // A file-size limit (`ulimit -f`) makes a write that passes it fail (EFBIG) instead of
    // killing the process (SIGXFSZ), so that a run writes what it can and says what it could not.
    // SAFETY: setting a signal's disposition to "ignore" at start, before any thread.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
    let cli = Cli::parse();
    // The run's own processes log as such (and die with the cogswarm that started them).
    match &cli.command {
        Command::World(args) => {
            return world_server::hub::main_observed(&args.world, || {
                orchestrator::live::world_observer(&args.view).map_err(|e| format!("{e:#}"))
            })
        }
        Command::Agent(args) => return robot_agent::agent::main_with(args),
        Command::FloorAgent(args) => return floor_agent(args),
        _ => init_logging(),
    }
    let result = match cli.command {
        Command::Run(args) => run(*args),
        Command::Bench(args) => bench(args),
        Command::Sweep(args) => commands::sweep(args),
        Command::Report(args) => commands::report(args),
        Command::Replay(args) => commands::replay(args),
        Command::Export(args) => commands::export(args),
        Command::Agents(args) => agents(&args),
        Command::Clean(args) => commands::clean(args),
        Command::World(_) | Command::Agent(_) | Command::FloorAgent(_) => {
            unreachable!("handled above")
        }
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("cogswarm: error: {e:#}");
            // A relay the world refused ends as a refused agent does.
            let refused = e
                .downcast_ref::<orchestrator::relay::RelayError>()
                .is_some_and(|e| {
                    matches!(
                        e,
                        orchestrator::relay::RelayError::Join(link::JoinError::Refused { .. })
                    )
                });
            if refused {
                std::process::ExitCode::from(robot_agent::agent::EXIT_REFUSED)
            } else {
                std::process::ExitCode::FAILURE
            }
        }
    }
}

#[derive(clap::Args)]
struct BenchArgs {
    /// Scenario file (TOML); without it, the embedded `paper` scenario.
    scenario: Option<PathBuf>,
    /// Populations to measure.
    #[arg(long, value_delimiter = ',', default_value = "20,60,100")]
    robots: Vec<usize>,
    /// Ticks per trial.
    #[arg(long, default_value_t = 3000)]
    steps: u64,
    /// Engines to measure [default: process,inproc; none with --floor].
    #[arg(long, value_parser = engine_parser(), value_delimiter = ',')]
    engines: Option<Vec<EngineKind>>,
    /// Also write the rows as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// `arena`: the scenario's arena at every population; `paper`: the scenario's own density
    /// (60 robots per 100 m^2 for `paper`), arena, walls, goals and landmarks scaled by
    /// sqrt(N / the scenario's population).
    #[arg(long, default_value = "arena", value_parser = density_parser())]
    density: orchestrator::bench::Density,
    /// Measure every size this many times, the engines alternating (medians in the peer table).
    #[arg(long, default_value_t = 1)]
    rounds: usize,
    /// Set iceoryx2 beside the socket peer: the same as `--engines process,sockets`.
    #[arg(long, conflicts_with = "engines")]
    peer: bool,
    /// Also measure the lockstep's floor at each size: as many processes as robots that only
    /// wake on the doorbell and answer it (no iceoryx2, no world, no brain), the fastest any
    /// process-engine tick can be on this machine.
    #[arg(long)]
    floor: bool,
    /// Change the scenario before it is scaled: KEY=VALUE or KEY+=VALUE (repeatable), as for
    /// `cogswarm run --set`; e.g. `robots[0].kind=reactive` measures robots without a map. The
    /// population and the ticks are --robots' and --steps' (the floor uses no scenario).
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = Override::parse)]
    set: Vec<Override>,
    /// Also measure every engine with the live view served and one viewer taking its frames
    /// (20 a second), alternating with the view off; prints on : off.
    #[arg(long)]
    view: bool,
}

fn density_parser() -> impl clap::builder::TypedValueParser<Value = orchestrator::bench::Density> {
    use clap::builder::TypedValueParser;
    use orchestrator::bench::Density;
    clap::builder::PossibleValuesParser::new(["arena", "paper"]).map(|name: String| {
        if name == "paper" {
            Density::Paper
        } else {
            Density::Arena
        }
    })
}

fn bench(args: BenchArgs) -> Result<()> {
    let (scenario, source) = file_or_paper(args.scenario.as_deref())?;
    let label = format!("{source} (with --set)");
    let scenario = with_settings(scenario, &label, &args.set, "invalid bench settings")?;
    if args.steps < 2 {
        bail!("--steps: a benchmark needs at least 2 ticks");
    }
    if args.rounds == 0 {
        bail!("--rounds: at least one round");
    }
    let engines = match (&args.engines, args.peer, args.floor) {
        (_, true, _) => vec![EngineKind::Process, EngineKind::Sockets],
        (Some(engines), false, _) => engines.clone(),
        (None, false, true) => Vec::new(),
        (None, false, false) => vec![EngineKind::Process, EngineKind::Inproc],
    };
    if engines.contains(&EngineKind::Sockets) {
        if let Some(reason) = orchestrator::engine::engine(EngineKind::Sockets)
            .refusal(&scenario, &orchestrator::TrialOptions::default())
        {
            bail!("--engines sockets: {reason}");
        }
    }
    let mut rows = Vec::new();
    let mut floor = Vec::new();
    for &robots in &args.robots {
        if robots == 0 {
            bail!("--robots: a population needs at least one robot");
        }
        for round in 0..args.rounds {
            if args.floor {
                tracing::info!(robots, round, "measuring the floor");
                floor.push(
                    orchestrator::bench::measure_floor(robots, args.steps, round)
                        .with_context(|| format!("the floor at {robots} robots"))?,
                );
            }
            for &engine in &engines {
                // With --view, off and on alternate, the order turning every round.
                let order: &[bool] = match (args.view, round % 2) {
                    (false, _) => &[false],
                    (true, 0) => &[false, true],
                    (true, _) => &[true, false],
                };
                for &view in order {
                    tracing::info!(robots, round, engine = engine.name(), view, "measuring");
                    rows.push(orchestrator::bench::measure(
                        &scenario,
                        engine,
                        robots,
                        args.steps,
                        args.density,
                        round,
                        view,
                    )?);
                }
            }
        }
    }
    if !rows.is_empty() {
        print!("{}", orchestrator::bench::markdown(&rows));
    }
    let views = orchestrator::bench::view_rows(&rows);
    if !views.is_empty() {
        println!();
        print!("{}", orchestrator::bench::view_markdown(&views));
    }
    let peer = orchestrator::bench::peer_rows(&rows);
    if !peer.is_empty() {
        println!();
        print!("{}", orchestrator::bench::peer_markdown(&peer));
    }
    if !floor.is_empty() {
        if !rows.is_empty() {
            println!();
        }
        print!("{}", orchestrator::bench::floor_markdown(&floor, &rows));
    }
    if let Some(path) = &args.json {
        let json = serde_json::to_vec_pretty(
            &serde_json::json!({ "rows": rows, "peer": peer, "floor": floor, "view": views }),
        )?;
        cogswarm_analysis::run_dir::write_atomic(path, &json)
            .with_context(|| format!("{}: cannot write", path.display()))?;
    }
    Ok(())
}

fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_env("COGSWARM_LOG")
        .or_else(|_| tracing_subscriber::EnvFilter::try_from_default_env())
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
}

/// The scenario in the file at `path`, or the embedded paper scenario without one, with the
/// name of where it came from for error messages.
fn file_or_paper(path: Option<&Path>) -> Result<(Scenario, String)> {
    Ok(match path {
        Some(path) => (Scenario::from_file(path)?, path.display().to_string()),
        None => (Scenario::paper(), "<embedded paper scenario>".to_string()),
    })
}

/// The scenario named on the command line, with the flags applied and checked again.
fn load_scenario(args: &RunArgs) -> Result<Scenario> {
    let (scenario, source) = file_or_paper(args.scenario.as_deref())?;
    let label = format!("{source} (with command-line flags)");
    let overrides = args
        .overrides()
        .map_err(|e| anyhow!("{label}: {e}"))
        .context("invalid run settings")?;
    with_settings(scenario, &label, &overrides, "invalid run settings")
}

/// `scenario` with `overrides` applied, checked as a whole (ranges, the maps named, their
/// content), every error under `label` and `context`.
fn with_settings(
    mut scenario: Scenario,
    label: &str,
    overrides: &[Override],
    context: &'static str,
) -> Result<Scenario> {
    if !overrides.is_empty() {
        scenario = proto::overrides::apply(&scenario, overrides)
            .map_err(|e| anyhow!("{label}: {e}"))
            .context(context)?;
    }
    scenario.validate(label).context(context)?;
    // A map named by `--set` is relative to the working directory; the file's were resolved.
    scenario
        .resolve_maps(Path::new("."), label)
        .context(context)?;
    robot_agent::maps::check_scenario(&scenario).context("a leader's map cannot be used")?;
    Ok(scenario)
}

fn run(args: RunArgs) -> Result<()> {
    let scenario = load_scenario(&args)?;
    let out = args.out.clone().unwrap_or_else(|| {
        let stamp = chrono::Utc::now().format("%Y%m%dT%H%M%SZ");
        PathBuf::from("runs").join(format!("{}-{}-{stamp}", scenario.name, scenario.seed))
    });
    let remote = remote_options(&args, &scenario)?;
    if let Some(why) =
        orchestrator::engine::engine(args.engine).refusal(&scenario, &TrialOptions::default())
    {
        bail!("{why}");
    }
    if out.join("summary.json").exists() {
        bail!(
            "{}: already holds a run (summary.json); choose another --out",
            out.display()
        );
    }
    let view = args.view.plan()?;
    if let Some(plan) = &view {
        // Printed whatever --quiet says: it is the one way in.
        eprintln!("cogswarm: watch the run at {}", plan.url());
        if let Some(fox) = plan.foxglove {
            eprintln!("cogswarm: Foxglove: open connection, Foxglove WebSocket, ws://{fox}");
        }
    }
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("cannot install the Ctrl-C handler")?;
    }
    let (bar, progress) = progress_of(&args, scenario.steps);
    let save_maps = match &args.save_maps {
        Some(dir) => Some(
            std::path::absolute(dir).with_context(|| format!("--save-maps {}", dir.display()))?,
        ),
        None => None,
    };
    let options = TrialOptions {
        dump_maps: args.dump_maps,
        save_maps,
        trajectory_every: args.trajectory_every,
        log_dir: (args.engine != EngineKind::Inproc).then(|| out.join("logs")),
        run_id: args.run_id.clone(),
        external_agents: args.external.clone(),
        remote,
        stop: stop.clone(),
        progress,
        watchdog: args.watchdog.map(std::time::Duration::from_secs),
        view: view.clone(),
    };
    // Nothing gathered is lost: what the trial gathered is written whatever ended it (a failure
    // that kept it, a signal), as far as the disk allows, and `failure.json` names the cause and
    // every file that could not be written.
    let (output, cause) = match run_trial(&scenario, args.engine, &options) {
        Ok(output) => (Some(output), None),
        Err(mut e) => (e.take_gathered(), Some(e)),
    };
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    finish_run(&args, &scenario, &out, output, cause)
}

/// The agent hosts of `--remote`, checked against the scenario and the other flags.
fn remote_options(
    args: &RunArgs,
    scenario: &proto::Scenario,
) -> Result<Option<link::hub::RemoteHubOptions>> {
    if let Some(&k) = args
        .external
        .iter()
        .find(|&&k| k as usize >= scenario.robot_count())
    {
        bail!(
            "--external {k}: no robot {k} in a population of {}",
            scenario.robot_count()
        );
    }
    if !args.external.is_empty() && args.engine != EngineKind::Process {
        bail!("--external needs the process engine (--engine process)");
    }
    let mut assigned: Vec<(u32, Option<String>)> = args
        .remote
        .iter()
        .flat_map(|r| r.robots.iter().map(|&k| (k, r.host.clone())))
        .collect();
    assigned.sort_unstable();
    let remote_robots: Vec<u32> = assigned.iter().map(|(k, _)| *k).collect();
    if let Some(pair) = remote_robots.windows(2).find(|w| w[0] == w[1]) {
        bail!("--remote names robot {} twice", pair[0]);
    }
    let remote = if remote_robots.is_empty() {
        None
    } else {
        if args.engine != EngineKind::Process {
            bail!("--remote needs the process engine (--engine process)");
        }
        if let Some(&k) = remote_robots
            .iter()
            .find(|&&k| k as usize >= scenario.robot_count())
        {
            bail!(
                "--remote: no robot {k} in a population of {}",
                scenario.robot_count()
            );
        }
        if let Some(k) = remote_robots.iter().find(|k| args.external.contains(k)) {
            bail!("robot {k} is given to both --remote and --external");
        }
        if scenario.faults.kill_world.is_some() {
            bail!(
                "`faults.kill_world` retries the trial under a new run id, which the remote \
                 agents do not know: use it without --remote"
            );
        }
        if std::env::var_os(link::secret::SECRET_ENV).is_none() {
            bail!(
                "--remote needs {} set: the remote agents show that secret to join (give the \
                 same value to `cogswarm agents` on their hosts)",
                link::secret::SECRET_ENV
            );
        }
        let endpoints = args.zenoh.endpoints(&args.listen, "--listen")?;
        if !args.quiet {
            eprintln!(
                "cogswarm: waiting for the agent hosts of robots {}; on each host: \
                 COGSWARM_RUN_SECRET=... cogswarm agents --run-id {} --robots {} --connect {}",
                robot_ranges(&remote_robots),
                args.run_id.as_deref().unwrap_or_default(),
                robot_ranges(&remote_robots),
                endpoints.endpoints.join(" --connect ")
            );
        }
        Some(link::hub::RemoteHubOptions {
            hosts: assigned.iter().map(|(_, h)| h.clone()).collect(),
            robots: remote_robots,
            endpoints,
        })
    };
    Ok(remote)
}

/// The progress bar on a terminal (log lines otherwise), and the trial's progress callback.
fn progress_of(
    args: &RunArgs,
    steps: u64,
) -> (
    Option<indicatif::ProgressBar>,
    Option<orchestrator::trial::Progress>,
) {
    let bar = (!args.quiet && std::io::stderr().is_terminal()).then(|| {
        let bar = indicatif::ProgressBar::new(steps);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{elapsed_precise} [{bar:40}] {pos}/{len} ticks ({per_sec}, eta {eta})",
            )
            .expect("a valid template")
            .progress_chars("=> "),
        );
        bar
    });
    let progress: Option<orchestrator::trial::Progress> = match &bar {
        Some(bar) => {
            let bar = bar.clone();
            Some(Box::new(move |done| {
                if done % 100 == 0 || done == steps {
                    bar.set_position(done);
                }
            }))
        }
        None => Some(Box::new(move |done| {
            if done % (steps / 10).max(1) == 0 {
                tracing::info!(ticks = done, of = steps, "progress");
            }
        })),
    };
    (bar, progress)
}

/// Writes what the trial gathered (whatever ended it) and, on a failure, `failure.json`; prints
/// the summary; the error names the cause.
fn finish_run(
    args: &RunArgs,
    scenario: &proto::Scenario,
    out: &std::path::Path,
    output: Option<orchestrator::TrialOutput>,
    mut cause: Option<TrialError>,
) -> Result<()> {
    let mut unwritten = None;
    if let Some(output) = &output {
        if cause.is_none() && !output.summary.complete {
            cause = Some(TrialError::Interrupted {
                tick: output.modes.len() as u64,
            });
        }
        if let Err(e) = output.write(scenario, out) {
            unwritten = Some(e);
        }
    }
    let failure = match (&cause, &unwritten) {
        (Some(cause), unwritten) => {
            let mut failure = cause.failure_json(scenario, args.engine);
            if let Some(TrialError::Write { failed, .. }) = unwritten {
                failure["unwritten"] = serde_json::to_value(failed).expect("paths serialise");
            }
            Some(failure)
        }
        (None, Some(unwritten)) => Some(unwritten.failure_json(scenario, args.engine)),
        (None, None) => None,
    };
    if let Some(output) = &output {
        let lost = output.summary.faults.unplanned_losses;
        if lost > 0 {
            tracing::warn!(
                "{lost} robots' agents were lost outside the fault plan (found dead or silent; \
                 see faults.json): summary.json counts them in faults.unplanned_losses"
            );
        }
    }
    let Some(failure) = failure else {
        let output = output.expect("a trial without a failure has an output");
        if !args.quiet {
            print_summary(&output.summary, out)?;
        }
        return Ok(());
    };
    let file = out.join("failure.json");
    let json = serde_json::to_vec_pretty(&failure).expect("a failure serialises");
    let written = cogswarm_analysis::run_dir::write_atomic(&file, &json);
    if let Err(w) = &written {
        tracing::error!("{}: cannot write: {w}", file.display());
    }
    if let (Some(output), false) = (&output, args.quiet) {
        if unwritten.is_none() {
            print_summary(&output.summary, out)?;
        }
    }
    let see = match written {
        Ok(()) => format!("see {}", file.display()),
        Err(_) => format!("{} could not be written either", file.display()),
    };
    match (cause, unwritten) {
        (Some(cause), None) => Err(cause).with_context(|| format!("the trial failed ({see})")),
        (Some(cause), Some(unwritten)) => Err(anyhow!("{unwritten}"))
            .with_context(|| format!("the trial failed: {cause} ({see})")),
        (None, Some(unwritten)) => {
            Err(unwritten).with_context(|| format!("the run's results are incomplete ({see})"))
        }
        (None, None) => unreachable!("a failure has a cause"),
    }
}

fn print_summary(s: &orchestrator::Summary, out: &std::path::Path) -> Result<()> {
    let mut w = std::io::stdout().lock();
    writeln!(
        w,
        "cogswarm {}: seed {}, trial {}, {} robots, {} ticks, imitation {}, engine {}",
        s.scenario,
        s.seed,
        s.trial,
        s.robots,
        s.steps,
        if s.imitation { "on" } else { "off" },
        s.engine
    )?;
    writeln!(
        w,
        "  survived {}/{} ({:.1} %), starved {}, crashed {}",
        s.survivors,
        s.robots,
        100.0 * s.survival_rate,
        s.starved,
        s.crashed
    )?;
    match (s.mean_all_goals_at, s.median_all_goals_at) {
        (Some(mean), Some(median)) => writeln!(
            w,
            "  {} robots discovered all {} goal types: mean tick {:.0}, median {:.0}",
            s.all_goals_discovered, s.goal_types, mean, median
        )?,
        _ => writeln!(w, "  no robot discovered all {} goal types", s.goal_types)?,
    }
    let imitating = s
        .robots_detail
        .iter()
        .filter(|r| r.imitation_ticks > 0)
        .count();
    let cells: f64 = s
        .robots_detail
        .iter()
        .map(|r| f64::from(r.place_cells))
        .sum::<f64>()
        / s.robots.max(1) as f64;
    let edges: f64 = s
        .robots_detail
        .iter()
        .map(|r| f64::from(r.transition_cells))
        .sum::<f64>()
        / s.robots.max(1) as f64;
    writeln!(
        w,
        "  {imitating} robots imitated at least once; maps: {cells:.0} place cells, {edges:.0} transitions per robot"
    )?;
    writeln!(
        w,
        "  {:.2} s ({:.0} ticks/s); results in {}",
        s.timing.wall_seconds,
        s.timing.ticks_per_second,
        out.display()
    )?;
    Ok(())
}
