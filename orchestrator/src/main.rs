//! `cogswarm`: run swarms of mortal robots that learn cognitive maps and imitate one another.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use orchestrator::{run_trial, EngineKind, TrialOptions};
use proto::Scenario;
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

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
    Run(RunArgs),
}

#[derive(Clone, Copy, ValueEnum)]
enum OnOff {
    On,
    Off,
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
    #[arg(long, value_enum, default_value = "process")]
    engine: EngineKind,
    /// Write every robot's cognitive map to DIR/maps/robot-<id>.json.
    #[arg(long)]
    dump_maps: bool,
    /// Keep every robot's pose every N ticks in DIR/trajectories.csv (0: none).
    #[arg(long, default_value_t = 0, value_name = "N")]
    trajectory_every: u64,
    /// Run id of the process engine (a-z, 0-9, '-'; default: a fresh one): lets other processes
    /// (a bridge, a viewer) find the run's services.
    #[arg(long)]
    run_id: Option<String>,
    /// Output directory (default: runs/<scenario>-<seed>-<timestamp>/).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print nothing but errors.
    #[arg(long, short)]
    quiet: bool,
}

fn main() -> std::process::ExitCode {
    init_logging();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(args) => run(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("cogswarm: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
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

/// The scenario named on the command line, with the flags applied and checked again.
fn load_scenario(args: &RunArgs) -> Result<Scenario> {
    let (mut scenario, source) = match &args.scenario {
        Some(path) => (Scenario::from_file(path)?, path.display().to_string()),
        None => (Scenario::paper(), "<embedded paper scenario>".to_string()),
    };
    if let Some(n) = args.robots {
        scenario.set_robot_count(n);
    }
    if let Some(steps) = args.steps {
        scenario.steps = steps;
    }
    if let Some(seed) = args.seed {
        scenario.seed = seed;
    }
    if let Some(trial) = args.trial {
        scenario.trial = trial;
    }
    if let Some(flag) = args.imitation {
        scenario.imitation.enabled = matches!(flag, OnOff::On);
    }
    scenario
        .validate(&format!("{source} (with command-line flags)"))
        .context("invalid run settings")?;
    Ok(scenario)
}

fn run(args: RunArgs) -> Result<()> {
    let scenario = load_scenario(&args)?;
    let out = args.out.clone().unwrap_or_else(|| {
        let stamp = chrono::Utc::now().format("%Y%m%dT%H%M%SZ");
        PathBuf::from("runs").join(format!("{}-{}-{stamp}", scenario.name, scenario.seed))
    });
    if out.join("summary.json").exists() {
        bail!(
            "{}: already holds a run (summary.json); choose another --out",
            out.display()
        );
    }
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("cannot install the Ctrl-C handler")?;
    }
    let steps = scenario.steps;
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
    let options = TrialOptions {
        dump_maps: args.dump_maps,
        trajectory_every: args.trajectory_every,
        log_dir: (args.engine == EngineKind::Process).then(|| out.join("logs")),
        run_id: args.run_id.clone(),
        stop: stop.clone(),
        progress,
    };
    let output = run_trial(&scenario, args.engine, &options)?;
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    output.write(&scenario, &out)?;
    if !args.quiet {
        print_summary(&output.summary, &out)?;
    }
    if !output.summary.complete {
        bail!(
            "the run was interrupted at tick {}; what was gathered is in {} (marked incomplete)",
            output.modes.len(),
            out.display()
        );
    }
    Ok(())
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
