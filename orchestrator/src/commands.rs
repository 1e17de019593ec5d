//! The `sweep`, `report`, `replay`, `export` and `clean` subcommands of `cogswarm`: argument
//! parsing, progress display and messages around `orchestrator::sweep`,
//! `cogswarm_analysis::{report, replay}`, `orchestrator::export` and `link::clean`.

use anyhow::{bail, Context, Result};
use cogswarm_analysis::replay::write_replay;
use cogswarm_analysis::report::{fmt_p, pct, pct_ci, write_report, Replays, ReportOptions};
use cogswarm_analysis::sweep_dir::SweepPlan;
use orchestrator::sweep::{
    run_sweep, PlanOverrides, Shard, SweepEvent, SweepOptions, SweepPlanning,
};
use orchestrator::EngineKind;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

#[derive(clap::Args)]
pub struct SweepArgs {
    /// Sweep file (TOML); without it, the embedded paper sweep (sweeps/paper.toml).
    sweep: Option<PathBuf>,
    /// Trials per condition (replaces the sweep file's).
    #[arg(long)]
    trials: Option<u64>,
    /// Ticks per trial (replaces the sweep file's).
    #[arg(long)]
    steps: Option<u64>,
    /// Engine.
    #[arg(long, value_parser = crate::engine_parser(), default_value = "inproc")]
    engine: EngineKind,
    /// Trials run at once (default: the number of cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// Run only shard i of n (every n-th trial, from the i-th); merge with `cogswarm report`.
    /// Without it, a Slurm job array (`SLURM_ARRAY_TASK_ID`, `SLURM_ARRAY_TASK_COUNT`) or a
    /// Kubernetes Indexed Job (`JOB_COMPLETION_INDEX` with --shard-count) chooses the shard.
    #[arg(long, value_name = "i/n", value_parser = Shard::parse)]
    shard: Option<Shard>,
    /// How many shards a job array runs (a Kubernetes Indexed Job's completions; for Slurm it
    /// defaults to SLURM_ARRAY_TASK_COUNT).
    #[arg(long, value_name = "N", conflicts_with = "shard")]
    shard_count: Option<usize>,
    /// Sweep directory (default: runs/sweep-<name>); re-running on it resumes.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print nothing but errors.
    #[arg(long, short)]
    quiet: bool,
}

#[derive(clap::Args)]
pub struct ReportArgs {
    /// Sweep directory.
    dir: PathBuf,
    /// Which replay pages to write.
    #[arg(long, value_enum, default_value = "showcase")]
    replays: ReplaysArg,
    /// Print nothing but errors.
    #[arg(long, short)]
    quiet: bool,
}

/// `--replays`: the command line's face of [`Replays`] (clap stays in the binary).
#[derive(Clone, Copy, clap::ValueEnum)]
enum ReplaysArg {
    /// `DIR/replay.html`: the detailed trial of the largest baseline cell, with the contrast on.
    Showcase,
    /// Also `DIR/replays/<condition>.html` for the detailed trial of every condition.
    All,
    None,
}

impl From<ReplaysArg> for Replays {
    fn from(arg: ReplaysArg) -> Replays {
        match arg {
            ReplaysArg::Showcase => Replays::Showcase,
            ReplaysArg::All => Replays::All,
            ReplaysArg::None => Replays::None,
        }
    }
}

#[derive(clap::Args)]
pub struct ReplayArgs {
    /// Run directory with trajectories.csv (e.g. `cogswarm run --trajectory-every 10 --dump-maps`,
    /// or a sweep's DIR/trials/<condition>/trial-0).
    run: PathBuf,
    /// Output file (default: RUN/replay.html).
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct ExportArgs {
    /// Run directory with trajectories.csv (e.g. `cogswarm run --trajectory-every 10`, or a
    /// sweep's DIR/trials/<condition>/trial-0).
    run: PathBuf,
    /// The MCAP file to write (ROS 2 messages in CDR: Foxglove, `ros2 bag info/play`).
    #[arg(long, value_name = "FILE")]
    mcap: PathBuf,
}

pub fn sweep(args: SweepArgs) -> Result<()> {
    let cli = PlanOverrides {
        trials: args.trials,
        steps: args.steps,
    };
    let plan = match &args.sweep {
        Some(path) => SweepPlan::from_file(path, &cli)?,
        None => SweepPlan::paper(&cli)?,
    };
    let dir = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("sweep-{}", plan.name)));
    let shard = match args.shard {
        Some(shard) => shard,
        None => match Shard::from_env(|var| std::env::var(var).ok(), args.shard_count)
            .map_err(|e| anyhow::anyhow!("--shard from the environment: {e}"))?
        {
            Some((shard, source)) => {
                tracing::info!(
                    index = shard.index,
                    count = shard.count,
                    source,
                    "shard chosen by the job array"
                );
                shard
            }
            None if args.shard_count.is_some() => {
                bail!("--shard-count needs a job array's index (SLURM_ARRAY_TASK_ID or JOB_COMPLETION_INDEX)")
            }
            None => Shard::ALL,
        },
    };
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if jobs == 0 {
        bail!("--jobs must be at least 1");
    }
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("cannot install the Ctrl-C handler")?;
    }
    let terminal = !args.quiet && std::io::stderr().is_terminal();
    let bar = terminal.then(|| {
        let bar = indicatif::ProgressBar::new(1);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{elapsed_precise} [{bar:40}] {msg} (eta {eta})",
            )
            .expect("a valid template")
            .progress_chars("=> "),
        );
        bar
    });
    let started = Instant::now();
    let work_total = Arc::new(AtomicU64::new(0));
    let work_done = Arc::new(AtomicU64::new(0));
    let trials_total = Arc::new(Mutex::new(0usize));
    let progress: orchestrator::sweep::SweepProgress = {
        let bar = bar.clone();
        let (work_total, work_done, trials_total) =
            (work_total.clone(), work_done.clone(), trials_total.clone());
        Arc::new(move |event: &SweepEvent| match event {
            SweepEvent::Planned {
                to_run,
                already_complete,
                other_shards,
                work,
            } => {
                work_total.store(*work, Ordering::SeqCst);
                *trials_total.lock().expect("lock") = *to_run;
                if let Some(bar) = &bar {
                    bar.set_length((*work).max(1));
                    bar.set_message(format!("0/{to_run} trials"));
                }
                tracing::info!(to_run, already_complete, other_shards, "sweep planned");
            }
            SweepEvent::Work(w) => {
                work_done.fetch_add(*w, Ordering::Relaxed);
                if let Some(bar) = &bar {
                    bar.inc(*w);
                }
            }
            SweepEvent::TrialFailed(failure) => {
                if let Some(bar) = &bar {
                    bar.println(format!("trial failed: {failure}"));
                }
            }
            SweepEvent::TrialDone {
                condition,
                trial,
                survival_rate,
                wall_seconds,
                done,
                of,
            } => {
                if let Some(bar) = &bar {
                    bar.set_message(format!("{done}/{of} trials"));
                }
                let (w, total) = (
                    work_done.load(Ordering::Relaxed) as f64,
                    work_total.load(Ordering::Relaxed) as f64,
                );
                let elapsed = started.elapsed().as_secs_f64();
                let eta = if w > 0.0 {
                    elapsed * (total - w).max(0.0) / w
                } else {
                    0.0
                };
                tracing::info!(
                    "trial {done}/{of} done: {condition}/trial-{trial}, survival {:.1} %, \
                     {wall_seconds:.1} s; eta {eta:.0} s",
                    100.0 * survival_rate
                );
            }
        })
    };
    let options = SweepOptions {
        engine: args.engine,
        jobs,
        shard,
        stop: stop.clone(),
        progress: Some(progress),
    };
    let outcome = run_sweep(&plan, &dir, &options)?;
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    let mut out = std::io::stdout().lock();
    if !args.quiet {
        writeln!(
            out,
            "sweep {}: {} trials run, {} failed, {} already complete, {} left to other shards; \
             {:.1} s ({:.1} s of trials, {} at once); results in {}",
            plan.name,
            outcome.ran,
            outcome.failed.len(),
            outcome.already_complete,
            outcome.other_shards,
            outcome.wall_seconds,
            outcome.trial_seconds,
            jobs.min(outcome.ran.max(1)),
            dir.display()
        )?;
    }
    if !outcome.failed.is_empty() {
        // The trials that could be written are kept and reported on; the sweep still fails, and
        // says which trials did and where their reasons are.
        drop(out);
        if shard == Shard::ALL && !outcome.interrupted {
            if let Err(e) = report_dir(&dir, Replays::Showcase, args.quiet) {
                tracing::warn!("the report of the trials that were written failed too: {e:#}");
            }
        }
        let tried = outcome.ran + outcome.failed.len();
        let names: Vec<String> = outcome.failed.iter().map(|f| f.to_string()).collect();
        bail!(
            "{} of {} trials failed (their results could not be written); the other trials' \
             results are in {}, the failures listed in {}; the same command runs the failed \
             trials again:\n  {}",
            outcome.failed.len(),
            tried,
            dir.display(),
            outcome.failures_file.display(),
            names.join("\n  ")
        );
    }
    if outcome.interrupted {
        bail!(
            "the sweep was interrupted; {} trials are complete in {} and the same command resumes it",
            outcome.ran + outcome.already_complete,
            dir.display()
        );
    }
    if shard != Shard::ALL {
        if !args.quiet {
            writeln!(
                out,
                "shard {}/{} done; once every shard is in {}, run `cogswarm report {}`",
                shard.index,
                shard.count,
                dir.display(),
                dir.display()
            )?;
        }
        return Ok(());
    }
    drop(out);
    report_dir(&dir, Replays::Showcase, args.quiet)
}

pub fn report(args: ReportArgs) -> Result<()> {
    report_dir(&args.dir, args.replays.into(), args.quiet)
}

fn report_dir(dir: &Path, replays: Replays, quiet: bool) -> Result<()> {
    let a = &write_report(dir, &ReportOptions { replays })
        .with_context(|| format!("cannot report on {}", dir.display()))?;
    if quiet {
        return Ok(());
    }
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "report of sweep {}: {} of {} trials; {}",
        a.sweep,
        a.trials_found,
        a.trials_expected,
        dir.join("report.md").display()
    )?;
    if let Some(h) = &a.headline {
        for arm in &h.arms {
            if let Some(m) = arm.survival {
                writeln!(
                    out,
                    "  {}: survival {} {} over {} trials",
                    arm.label,
                    pct(m.mean),
                    pct_ci(&m),
                    arm.trials
                )?;
            }
        }
        for c in &h.comparisons {
            if let (Some(d), Some(t)) = (c.survival_diff, c.survival_test) {
                writeln!(
                    out,
                    "  {} vs {}: {:+.2} points [{:+.2}, {:+.2}], Mann-Whitney p = {}, Cliff's delta {:+.3}",
                    c.treatment,
                    c.control,
                    100.0 * d.diff,
                    100.0 * d.lo,
                    100.0 * d.hi,
                    fmt_p(t.p),
                    t.cliffs_delta
                )?;
            }
        }
    }
    if !a.missing.is_empty() {
        writeln!(
            out,
            "  incomplete: {} planned trials are missing (see report.md)",
            a.missing.len()
        )?;
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct CleanArgs {
    /// Only list what would be removed and what is kept.
    #[arg(long)]
    dry_run: bool,
    /// Keep a run root or a file with no owner and no live node while younger than this (s):
    /// a run may be starting.
    #[arg(long, value_name = "SECONDS", default_value_t = 60)]
    min_age: u64,
}

pub fn clean(args: CleanArgs) -> Result<()> {
    let verdicts = link::clean::clean_dead_runs(link::clean::CleanOptions {
        min_age: std::time::Duration::from_secs(args.min_age),
        dry_run: args.dry_run,
    })?;
    let mut out = std::io::stdout().lock();
    let (mut removed, mut kept) = (0, 0);
    for v in &verdicts {
        let verb = match (v.removed, args.dry_run) {
            (true, false) => "removed",
            (true, true) => "would remove",
            (false, _) => "kept",
        };
        if v.removed {
            removed += 1;
        } else {
            kept += 1;
        }
        writeln!(out, "{verb} {}: {}", v.path.display(), v.why)?;
    }
    writeln!(
        out,
        "{removed} leftovers of dead runs {}, {kept} kept",
        if args.dry_run {
            "would be removed"
        } else {
            "removed"
        }
    )?;
    Ok(())
}

pub fn replay(args: ReplayArgs) -> Result<()> {
    let out = args.out.unwrap_or_else(|| args.run.join("replay.html"));
    write_replay(&args.run, &out)?;
    writeln!(std::io::stdout().lock(), "{}", out.display())?;
    Ok(())
}

pub fn export(args: ExportArgs) -> Result<()> {
    orchestrator::export::export_mcap(&args.run, &args.mcap)?;
    writeln!(std::io::stdout().lock(), "{}", args.mcap.display())?;
    Ok(())
}
