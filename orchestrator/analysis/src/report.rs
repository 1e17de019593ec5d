//! `cogswarm report DIR`: the statistics of a sweep, from its files alone.
//!
//! It reads `DIR/sweep.json` and every complete `DIR/trials/<condition>/trial-<k>/` (through
//! [`crate::readers`]), computes the [`Analysis`] ([`crate::sweep_stats`]), and writes
//! `DIR/trials.csv` (a row per trial), `DIR/robots.csv` (a row per robot per trial),
//! `DIR/report.json` (every number of the report), `DIR/report.md` (the paper's numbers and
//! ours side by side), `DIR/figures/*.svg|png` ([`crate::figures`]) and `DIR/replay.html`
//! ([`crate::replay`]).
//!
//! Nothing here depends on the clock or on the order the trials ran in: the same trials give the
//! same files, byte for byte.

use crate::extras_md::{map_shape_md, section_six_md};
use crate::figures::{draw_all, draw_lines, FigureError, FigureFile, IntervalSeries, LinesFigure};
use crate::map_shape::{MapShapeAnalysis, Robots, DISTANCE_BIN};
use crate::readers::{ReadError, SweepData};
use crate::replay::{write_replay, ReplayError};
use crate::run_dir::{write_file, WriteError};
use crate::section_six::{SectionSix, PAPER_RATIO};
use crate::stats::{Difference, MannWhitney, MeanCi, PMethod};
use crate::sweep_dir::show_value;
use crate::sweep_stats::{
    Analysis, ArmStats, CellStats, Comparison, DiscoveryFigures, QuantileTicks, ReactiveDiscovery,
    ALPHA, LEVEL, PAPER_DISCOVERY, PAPER_LEADERS_MINUTES, PAPER_SURVIVAL,
};
use std::fmt::Write as _;
use std::path::Path;

/// A report that cannot be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error(transparent)]
    Write(#[from] WriteError),
    #[error("{0}: no complete trial to report on")]
    Empty(String),
    #[error(transparent)]
    Figure(#[from] FigureError),
    #[error(transparent)]
    Replay(#[from] ReplayError),
}

/// The report's sections that read more than the summaries (the dumped maps).
#[derive(Clone, Debug, Default)]
pub struct Extras {
    /// The maps' shape, when some trial dumped its maps.
    pub map_shape: Option<MapShapeAnalysis>,
    /// Section VI, when every trial has one reactive robot.
    pub section_six: Option<SectionSix>,
}

impl Extras {
    /// Reads what the extra sections need from the sweep's files.
    pub fn of(data: &SweepData) -> Result<Extras, ReadError> {
        Ok(Extras {
            map_shape: MapShapeAnalysis::of(data)?,
            section_six: SectionSix::of(data)?,
        })
    }
}

/// The extra sections' figures.
fn draw_extras(extras: &Extras, dir: &Path) -> Result<Vec<FigureFile>, FigureError> {
    let mut out = Vec::new();
    if let Some(m) = &extras.map_shape {
        if let Some(cell) = m.pooled.iter().find(|c| c.robots == Robots::Survivors) {
            let series: Vec<IntervalSeries> = cell
                .arms
                .iter()
                .map(|arm| IntervalSeries {
                    label: format!("{} (mean of trials, 95 % CI)", arm.label),
                    points: arm
                        .by_distance
                        .iter()
                        .enumerate()
                        .filter_map(|(b, m)| {
                            let m = (*m)?;
                            Some(((b as f64 + 0.5) * DISTANCE_BIN, m.mean, m.lo.zip(m.hi)))
                        })
                        .collect(),
                })
                .filter(|s| !s.points.is_empty())
                .collect();
            if !series.is_empty() {
                let fig = LinesFigure {
                    title: "Planned path against straight-line distance (survivors' maps)".into(),
                    x_label: "straight-line distance from the place to the goal (m)".into(),
                    y_label: "transitions of the planned path".into(),
                    series,
                    references: Vec::new(),
                    log_y: false,
                };
                out.push(draw_lines(
                    &fig,
                    dir,
                    "map-shape",
                    "The maps' shape: planned path length against distance (section V)",
                    format!(
                        "For every place of every surviving robot's map and every goal type it \
                         tagged: the transitions of the plan the robot's rule makes from that \
                         place, against the straight-line distance from where the place was \
                         recruited to the goal, in bins of {DISTANCE_BIN} m; per trial the mean \
                         over its plans in the bin, then the mean of trials and its 95 % \
                         t-interval, by arm."
                    ),
                )?);
            }
        }
    }
    if let Some(s) = &extras.section_six {
        // Per inner-wall setting and arm other than the first: the ratio against the width.
        let mut series: Vec<IntervalSeries> = Vec::new();
        for cell in &s.cells {
            for arm in cell.arms.iter().skip(1) {
                let Some(r) = arm.ratio_both else { continue };
                let label = if cell.arms[0].leaders == 0 && arm.leaders > 0 {
                    format!(
                        "{} inner walls: alone / beside {} leaders",
                        cell.inner_walls, arm.leaders
                    )
                } else {
                    format!(
                        "{} inner walls: {} / {}",
                        cell.inner_walls, cell.arms[0].label, arm.label
                    )
                };
                let rest = &cell.other_factors;
                let label = if rest == "base" {
                    label
                } else {
                    format!("{label} ({rest})")
                };
                let point = (cell.arena_width, r.ratio, Some((r.lo, r.hi)));
                match series.iter_mut().find(|x| x.label == label) {
                    Some(x) => x.points.push(point),
                    None => series.push(IntervalSeries {
                        label,
                        points: vec![point],
                    }),
                }
            }
        }
        for x in &mut series {
            x.points.sort_by(|a, b| a.0.total_cmp(&b.0));
        }
        if series.iter().any(|x| x.points.len() >= 2) {
            let fig = LinesFigure {
                title: "Section VI: time to both goals, ratio against arena size".into(),
                x_label: "arena width (m)".into(),
                y_label: "ratio of times to both goals (log scale)".into(),
                series,
                references: vec![
                    (PAPER_RATIO, format!("the paper: {PAPER_RATIO:.1}")),
                    (1.0, "no effect: 1".into()),
                ],
                log_y: true,
            };
            out.push(draw_lines(
                &fig,
                dir,
                "section-vi-ratio",
                "Section VI: the ratio alone / beside the leaders against the arena's size",
                "Ratio of the reactive robot's geometric mean time to find both goals in the \
                 first arm (alone) to the other arm's, with the exponentiated Welch 95 % interval \
                 of the difference of mean log times, against the arena's width; dashed: the \
                 paper's 4.4 and no effect."
                    .into(),
            )?);
        }
    }
    Ok(out)
}

/// Which replays the report writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Replays {
    /// `DIR/replay.html`: the detailed trial of the largest baseline cell, with the contrast on.
    #[default]
    Showcase,
    /// Also `DIR/replays/<condition>.html` for the detailed trial of every condition.
    All,
    None,
}

/// How to report.
#[derive(Clone, Debug, Default)]
pub struct ReportOptions {
    pub replays: Replays,
}

/// Reads a sweep directory and writes every report file into it; returns what the report says.
pub fn write_report(dir: &Path, options: &ReportOptions) -> Result<Analysis, ReportError> {
    let data = SweepData::load(dir)?;
    if data.trials.is_empty() {
        return Err(ReportError::Empty(dir.display().to_string()));
    }
    let analysis = Analysis::of(&data);
    let put = |name: &str, bytes: &[u8]| write_file(&dir.join(name), bytes);
    put("trials.csv", trials_csv(&data).as_bytes())?;
    put("robots.csv", robots_csv(&data).as_bytes())?;
    let json = serde_json::to_vec_pretty(&analysis).expect("analyses serialise");
    put("report.json", &json)?;
    let mut figures = draw_all(&data, &analysis, &dir.join("figures"))?;
    let extras = Extras::of(&data)?;
    if let Some(m) = &extras.map_shape {
        let json = serde_json::to_vec_pretty(m).expect("analyses serialise");
        put("map-shape.json", &json)?;
    }
    if let Some(s) = &extras.section_six {
        let json = serde_json::to_vec_pretty(s).expect("analyses serialise");
        put("section-vi.json", &json)?;
    }
    figures.extend(draw_extras(&extras, &dir.join("figures"))?);
    put(
        "report.md",
        report_md(&data, &analysis, &extras, &figures).as_bytes(),
    )?;
    if options.replays != Replays::None {
        if let Some(trial) = data.showcase_trial(true) {
            let path = dir.join("replay.html");
            write_replay(trial.run.path(), &path)?;
        }
    }
    if options.replays == Replays::All {
        for c in &data.plan.conditions {
            let k = data.plan.detail_trials.first().copied().unwrap_or(0);
            if let Some(t) = data.trial(&c.id, k) {
                if t.run.has_trajectories() {
                    let path = dir.join("replays").join(format!("{}.html", c.id));
                    write_replay(t.run.path(), &path)?;
                }
            }
        }
    }
    Ok(analysis)
}

fn opt<T: ToString>(v: Option<T>) -> String {
    v.map(|v| v.to_string()).unwrap_or_default()
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// `trials.csv`: a row per trial.
pub fn trials_csv(data: &SweepData) -> String {
    let plan = &data.plan;
    let mut out = String::from("condition,arm,trial,seed,engine,steps");
    for f in &plan.factors {
        let _ = write!(out, ",{}", csv_field(&format!("factor:{}", f.key)));
    }
    out.push_str(
        ",robots,survivors,starved,crashed,survival_rate,all_goals_found,mean_all_goals_at,\
         all_goals_km_median,all_goals_rmst,mean_imitation_ticks,mean_place_cells,\
         mean_transition_cells,mean_collisions,mean_avoidance_turns,mean_alive_ticks\n",
    );
    for t in &data.trials {
        let c = &plan.conditions[t.condition];
        let s = &t.summary;
        let m = t.metrics();
        let _ = write!(
            out,
            "{},{},{},{},{},{}",
            csv_field(&c.id),
            csv_field(&data.arm_label(&c.id)),
            t.trial,
            s.seed,
            s.engine,
            s.steps
        );
        for f in &plan.factors {
            let v = c
                .overrides
                .iter()
                .find(|(k, _)| k == &f.key)
                .map(|(_, v)| show_value(v))
                .unwrap_or_default();
            let _ = write!(out, ",{}", csv_field(&v));
        }
        let _ = writeln!(
            out,
            ",{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            s.robots,
            s.survivors,
            s.starved,
            s.crashed,
            s.survival_rate,
            s.all_goals_discovered,
            opt(s.mean_all_goals_at),
            opt(m.all_goals_km_median),
            m.all_goals_rmst,
            m.mean_imitation_ticks,
            m.mean_place_cells,
            m.mean_transition_cells,
            m.mean_collisions,
            m.mean_avoidance_turns,
            m.mean_alive_ticks
        );
    }
    out
}

/// `robots.csv`: a row per robot per trial, with the censored durations of the Kaplan-Meier
/// analyses (`lifetime`/`lifetime_event`, `all_goals_time`/`all_goals_event`).
pub fn robots_csv(data: &SweepData) -> String {
    let k = data
        .trials
        .iter()
        .map(|t| t.summary.goal_types)
        .max()
        .unwrap_or(0);
    let mut out = String::from("condition,arm,trial,id,kind,fate,died_at");
    for g in 1..=k {
        let _ = write!(out, ",discovered_at_{g}");
    }
    out.push_str(
        ",all_goals_at,place_cells,transition_cells,imitation_ticks,collisions,avoidance_turns,\
         lifetime,lifetime_event,all_goals_time,all_goals_event\n",
    );
    for t in &data.trials {
        let id = &data.plan.conditions[t.condition].id;
        let arm = data.arm_label(id);
        let lifetimes = t.lifetime_observations();
        let all_goals = t.all_goals_observations();
        for ((r, life), goals) in t
            .summary
            .robots_detail
            .iter()
            .zip(&lifetimes)
            .zip(&all_goals)
        {
            let _ = write!(
                out,
                "{},{},{},{},{},{},{}",
                csv_field(id),
                csv_field(&arm),
                t.trial,
                r.id,
                r.kind,
                r.fate,
                opt(r.died_at)
            );
            for g in 0..k as usize {
                let _ = write!(out, ",{}", opt(r.discovered_at.get(g).copied().flatten()));
            }
            let _ = writeln!(
                out,
                ",{},{},{},{},{},{},{},{},{},{}",
                opt(r.all_goals_at),
                r.place_cells,
                r.transition_cells,
                r.imitation_ticks,
                r.collisions,
                r.avoidance_turns,
                life.time,
                u8::from(life.event),
                goals.time,
                u8::from(goals.event)
            );
        }
    }
    out
}

/// A percentage with two decimals, e.g. `45.66 %`.
pub fn pct(x: f64) -> String {
    format!("{:.2} %", 100.0 * x)
}

/// A confidence interval in percent, e.g. `[40.12, 51.20]`.
pub fn pct_ci(m: &MeanCi) -> String {
    match (m.lo, m.hi) {
        (Some(lo), Some(hi)) => format!("[{:.2}, {:.2}]", 100.0 * lo, 100.0 * hi),
        _ => "n/a".into(),
    }
}

/// A p-value: four decimals, or scientific notation below 0.0001.
pub fn fmt_p(p: f64) -> String {
    if p >= 1e-4 {
        format!("{p:.4}")
    } else {
        format!("{p:.2e}")
    }
}

fn fmt_ticks(t: Option<f64>) -> String {
    t.map_or("not reached".into(), |t| format!("{t:.0}"))
}

fn fmt_diff_points(d: &Option<Difference>) -> (String, String) {
    match d {
        Some(d) => (
            format!("{:+.2}", 100.0 * d.diff),
            format!("[{:+.2}, {:+.2}]", 100.0 * d.lo, 100.0 * d.hi),
        ),
        None => ("n/a".into(), "n/a".into()),
    }
}

fn fmt_diff_ticks(d: &Option<Difference>) -> (String, String) {
    match d {
        Some(d) => (
            format!("{:+.0}", d.diff),
            format!("[{:+.0}, {:+.0}]", d.lo, d.hi),
        ),
        None => ("n/a".into(), "n/a".into()),
    }
}

fn fmt_test(t: &Option<MannWhitney>) -> (String, String, String) {
    match t {
        Some(t) => (
            format!("{}", t.u),
            format!(
                "{} ({})",
                fmt_p(t.p),
                match t.method {
                    PMethod::Exact => "exact",
                    PMethod::Normal => "normal approx.",
                }
            ),
            format!("{:+.3}", t.cliffs_delta),
        ),
        None => ("n/a".into(), "n/a".into(), "n/a".into()),
    }
}

fn fmt_quantiles(qs: &[QuantileTicks]) -> String {
    qs.iter()
        .map(|q| fmt_ticks(q.ticks))
        .collect::<Vec<_>>()
        .join(" / ")
}

/// The pooled arms of the headline, then every condition, each with its row label.
fn labelled_arms(a: &Analysis) -> Vec<(String, &ArmStats)> {
    let mut arms: Vec<(String, &ArmStats)> = Vec::new();
    if let Some(h) = &a.headline {
        arms.extend(
            h.arms
                .iter()
                .map(|x| (format!("pooled, imitation {}", x.label), x)),
        );
    }
    arms.extend(a.conditions.iter().map(|c| (c.label.clone(), c)));
    arms
}

/// The discovery figures that do not restate survival: quantiles, shares by the paper's two
/// example ticks, first discovery of each goal type; over every robot and over the robots that
/// found every type; for the pooled arms and every condition.
fn discovery_md(md: &mut String, a: &Analysis) {
    let arms = labelled_arms(a);
    let types = arms
        .iter()
        .map(|(_, x)| x.discovery.all_robots.first_discovery.len())
        .max()
        .unwrap_or(0);
    if arms.is_empty() {
        return;
    }
    let _ = writeln!(md, "## Discovery, robot by robot\n");
    let _ = writeln!(
        md,
        "Quantiles (10 % / 25 % / 50 %) of the time to all goal types and of the time to the first \
         discovery of each goal type, in ticks. Over *all robots* they are Kaplan-Meier \
         quantiles: a robot that never found it is censored at its death or at the end of its \
         trial, so they estimate the time of a robot that does not die; `not reached` when fewer \
         than that share found it. Over the robots that *found all* goal types nothing is \
         censored (plain order statistics), but that population is selected by its outcome. \
         The shares by tick {} and {} (the paper's one example robot with imitation and \
         without) are shares of the robots started: a robot that died before finding every \
         type counts as not found.\n",
        crate::sweep_stats::DISCOVERY_MARKS[0],
        crate::sweep_stats::DISCOVERY_MARKS[1]
    );
    let mut head = String::from(
        "| arm | robots | all goal types, 10/25/50 % | found all by 505 | found all by 1683 |",
    );
    let mut rule = String::from("| --- | --- | --- | --- | --- |");
    for g in 1..=types {
        let _ = write!(head, " first goal type {g}, 10/25/50 % (found) |");
        rule.push_str(" --- |");
    }
    let row = |md: &mut String, label: &str, f: &DiscoveryFigures| {
        let by = |i: usize| {
            f.found_all_by.get(i).map_or("n/a".into(), |s| {
                format!("{} ({} / {})", pct(s.share), s.found, f.robots)
            })
        };
        let _ = write!(
            md,
            "| {label} | {} | {} | {} | {} |",
            f.robots,
            fmt_quantiles(&f.all_goals),
            by(0),
            by(1)
        );
        for g in 0..types {
            let _ = write!(
                md,
                " {} |",
                f.first_discovery.get(g).map_or("n/a".into(), |d| format!(
                    "{} ({})",
                    fmt_quantiles(&d.quantiles),
                    d.found
                ))
            );
        }
        md.push('\n');
    };
    for (title, population) in [
        ("All robots", false),
        ("Robots that found all goal types", true),
    ] {
        let _ = writeln!(md, "{title}:\n\n{head}\n{rule}");
        for (label, x) in &arms {
            let f = if population {
                &x.discovery.found_all
            } else {
                &x.discovery.all_robots
            };
            row(md, label, f);
        }
        md.push('\n');
    }
}

/// Section VI in simulation: the reactive robot's time to find every goal type beside leaders,
/// per arm, and the ratio of the two arms against the paper's.
fn leaders_md(md: &mut String, a: &Analysis) {
    let Some(h) = &a.headline else { return };
    let arms: Vec<(&ArmStats, &ReactiveDiscovery)> = h
        .arms
        .iter()
        .filter_map(|x| x.reactive_beside_leaders.as_ref().map(|r| (x, r)))
        .collect();
    if arms.is_empty() {
        return;
    }
    let _ = writeln!(md, "## Section VI: a reactive robot beside leaders\n");
    let _ = writeln!(
        md,
        "The paper's real-robot experiment: a reactive robot (no map) found both goals in about \
         {:.0} minutes alone and about {:.0} minutes beside two leaders that knew them (ratio \
         {:.1}). Here: the reactive robots of trials with leaders; their time to find every goal \
         type is censored at death or at the end (Kaplan-Meier, robots pooled; 95 % interval of \
         the median by Brookmeyer-Crowley with Greenwood's standard error). With imitation off \
         the leaders still move in the arena, as obstacles only.\n",
        PAPER_LEADERS_MINUTES.0,
        PAPER_LEADERS_MINUTES.1,
        PAPER_LEADERS_MINUTES.0 / PAPER_LEADERS_MINUTES.1
    );
    let _ = writeln!(
        md,
        "| arm | reactive robots | found both | KM median to all goals, ticks (95 % CI) | quartiles 25 / 75 % | KM median to the first goal | mean among those that found all (95 % CI) |"
    );
    let _ = writeln!(md, "| --- | --- | --- | --- | --- | --- | --- |");
    let end = |t: Option<f64>| fmt_ticks(t);
    for (x, r) in &arms {
        let _ = writeln!(
            md,
            "| imitation {} | {} | {} | {} [{}, {}] | {} / {} | {} | {} |",
            x.label,
            r.robots,
            r.found_all,
            end(r.all_goals_median),
            end(r.all_goals_median_ci.0),
            end(r.all_goals_median_ci.1),
            end(r.all_goals_quartiles.0),
            end(r.all_goals_quartiles.1),
            end(r.first_goal_median),
            r.found_all_mean
                .map_or("n/a".into(), |m| match (m.lo, m.hi) {
                    (Some(lo), Some(hi)) => format!("{:.0} [{lo:.0}, {hi:.0}]", m.mean),
                    _ => format!("{:.0}", m.mean),
                })
        );
    }
    md.push('\n');
    if let (Some((off, roff)), Some((on, ron))) = (arms.first(), arms.last()) {
        if arms.len() >= 2 {
            let _ = writeln!(
                md,
                "{}\n",
                leaders_sentence(&off.label, roff, &on.label, ron)
            );
        }
    }
}

/// The ratio of the two arms' median times to all goals, against the paper's.
fn leaders_sentence(
    off: &str,
    roff: &ReactiveDiscovery,
    on: &str,
    ron: &ReactiveDiscovery,
) -> String {
    let paper = PAPER_LEADERS_MINUTES.0 / PAPER_LEADERS_MINUTES.1;
    match (roff.all_goals_median, ron.all_goals_median) {
        (Some(a), Some(b)) if b > 0.0 => format!(
            "Median time to both goals: {a:.0} ticks with imitation {off}, {b:.0} with imitation \
             {on}: a ratio of {:.2} (the paper's {paper:.1}).",
            a / b
        ),
        (None, Some(b)) => format!(
            "With imitation {off} fewer than half the reactive robots found both goals (the \
             median is not reached); with imitation {on} the median is {b:.0} ticks: the ratio is \
             above {:.2}, against the paper's {paper:.1}.",
            roff.all_goals_km.steps.last().map_or(0.0, |s| s.time) / b
        ),
        _ => format!(
            "The median time to both goals is not reached with imitation {on}: no ratio (the \
             paper's {paper:.1})."
        ),
    }
}

/// Crowding per arm: moves the world refused (a wall or a body in the way) and avoidance turns,
/// per robot and per 1000 ticks lived, and whether imitation's arm was the less crowded one.
fn crowding_md(md: &mut String, a: &Analysis) {
    let arms = labelled_arms(a);
    if arms.is_empty() {
        return;
    }
    let _ = writeln!(
        md,
        "## Crowding
"
    );
    let _ = writeln!(
        md,
        "Blocked moves per robot: *collisions* are moves the world refused because a wall or \
         another body was in the way; *avoidance turns* are ticks the brain turned its heading \
         away from a proximity ray shorter than `brain.avoid_distance`. Per 1000 ticks lived \
         (robots pooled), so that a longer life is not read as more crowding.\n"
    );
    let _ = writeln!(
        md,
        "| arm | robots | collisions per robot | per 1000 ticks lived | avoidance turns per robot | per 1000 ticks lived |"
    );
    let _ = writeln!(md, "| --- | --- | --- | --- | --- | --- |");
    for (label, x) in &arms {
        let _ = writeln!(
            md,
            "| {label} | {} | {:.1} | {:.2} | {:.1} | {:.2} |",
            x.robots,
            x.mean_collisions,
            x.collisions_per_kilotick,
            x.mean_avoidance_turns,
            x.avoidance_turns_per_kilotick
        );
    }
    md.push('\n');
    if let Some(sentence) = a.headline.as_ref().and_then(|h| crowding_sentence(&h.arms)) {
        let _ = writeln!(md, "{sentence}\n");
    }
}

/// Does imitation's gain come partly from less crowding? The first arm is the control, the last
/// the treatment; `None` without two arms.
fn crowding_sentence(arms: &[ArmStats]) -> Option<String> {
    let (off, on) = (arms.first()?, arms.last()?);
    if arms.len() < 2 || off.robots == 0 || on.robots == 0 {
        return None;
    }
    let change = |a: f64, b: f64| if a > 0.0 { 100.0 * (b - a) / a } else { 0.0 };
    let dc = change(off.collisions_per_kilotick, on.collisions_per_kilotick);
    let da = change(
        off.avoidance_turns_per_kilotick,
        on.avoidance_turns_per_kilotick,
    );
    let numbers = format!(
        "per 1000 ticks lived, imitation {} had {:.2} collisions and {:.2} avoidance turns, \
         imitation {} {:.2} and {:.2} ({dc:+.0} % and {da:+.0} %)",
        off.label,
        off.collisions_per_kilotick,
        off.avoidance_turns_per_kilotick,
        on.label,
        on.collisions_per_kilotick,
        on.avoidance_turns_per_kilotick
    );
    Some(if dc < 0.0 && da < 0.0 {
        format!(
            "Imitation's arm was the less crowded: {numbers}. Part of imitation's gain may come \
             from less crowding (robots that follow one another block one another less often); \
             these are pooled counts, not a test."
        )
    } else if dc > 0.0 && da > 0.0 {
        format!(
            "Imitation's arm was the more crowded: {numbers}. Its gain does not come from less \
             crowding."
        )
    } else {
        format!("Crowding does not move one way: {numbers}. It does not explain imitation's gain.")
    })
}

/// The markdown report.
pub fn report_md(
    data: &SweepData,
    a: &Analysis,
    extras: &Extras,
    figures: &[FigureFile],
) -> String {
    let mut md = String::new();
    header_md(&mut md, a);
    method_md(&mut md);
    if let Some(h) = &a.headline {
        headline_md(&mut md, h);
    }
    leaders_md(&mut md, a);
    if let Some(s) = &extras.section_six {
        section_six_md(&mut md, s);
    }
    if let Some(m) = &extras.map_shape {
        map_shape_md(&mut md, m);
    }
    discovery_md(&mut md, a);
    crowding_md(&mut md, a);
    if data.plan.contrast.is_some() {
        comparisons_md(&mut md, a);
    }
    if !a.sensitivity.is_empty() {
        sensitivity_md(&mut md, a);
    }
    conditions_md(&mut md, a);
    if !figures.is_empty() {
        figures_md(&mut md, data, figures);
    }
    files_md(&mut md);
    md
}

/// The title, what was swept and run, and the trials missing from an incomplete sweep.
fn header_md(md: &mut String, a: &Analysis) {
    let _ = writeln!(
        md,
        "# Sweep `{}`: does imitation raise survival and cut discovery time?\n",
        a.sweep
    );
    let _ = writeln!(
        md,
        "Sweep file: `{}`; base scenario: `{}`; {} ticks per trial; {} trials per condition; \
         {} of {} trials found; engine: {}.\n",
        a.source,
        a.base,
        a.steps,
        a.trials_per_condition,
        a.trials_found,
        a.trials_expected,
        a.engines.join(", ")
    );
    if !a.missing.is_empty() {
        let _ = writeln!(
            md,
            "**Incomplete sweep**: {} planned trials are missing (run the sweep again, or every \
             shard, to complete it): {}.\n",
            a.missing.len(),
            a.missing.join(", ")
        );
    }
}

/// How the numbers are computed: the unit of analysis, the intervals and the tests.
fn method_md(md: &mut String) {
    let _ = writeln!(
        md,
        "The unit of analysis is the trial (robots of one trial share a world and follow one \
         another, so they are not independent). Intervals are {:.0} % intervals: t-based for a \
         mean over trials, Welch's for a difference. Survival is compared with the Mann-Whitney U \
         test on per-trial survival rates (two-sided; exact permutation p-value, ties included) \
         and Cliff's delta (= rank-biserial correlation; > 0 favours the second arm). Fisher's \
         exact test on the robots' pooled counts is shown too and labelled *pooled*: it treats \
         robots as independent and so overstates the evidence. The time to discover all goal \
         types is censored at a robot's death or at the end of the trial (Kaplan-Meier); its \
         median is over robots pooled, its restricted mean (RMST, the area under the curve up to \
         the trial's length) is computed per trial and compared between trials. t-intervals of \
         survival are not clipped to [0, 100] %. The paper gives its survival pooled over \
         populations and its discovery times for one example robot each.\n",
        100.0 * LEVEL
    );
}

/// The paper and this reproduction: the headline's measures beside the paper's, then its test.
fn headline_md(md: &mut String, h: &CellStats) {
    let _ = writeln!(md, "## The paper and this reproduction\n");
    let _ = writeln!(md, "Populations {}.\n", h.label);
    headline_table_md(md, h.arms.first(), h.arms.last());
    if let Some(c) = h.comparisons.first() {
        headline_tests_md(md, c);
    }
}

/// The table of measures: the paper's without and with imitation, ours for the control arm
/// `off` and the treatment arm `on`.
fn headline_table_md(md: &mut String, off: Option<&ArmStats>, on: Option<&ArmStats>) {
    let _ = writeln!(
        md,
        "| measure | paper, imitation off | paper, imitation on | ours, {} | ours, {} |",
        off.map_or("control".into(), |x| format!("imitation {}", x.label)),
        on.map_or("treatment".into(), |x| format!("imitation {}", x.label))
    );
    let _ = writeln!(md, "| --- | --- | --- | --- | --- |");
    let _ = writeln!(
        md,
        "| survival (mean of trials, 95 % CI) | {:.2} % | {:.2} % | {} | {} |",
        PAPER_SURVIVAL.0,
        PAPER_SURVIVAL.1,
        survival_mean_cell(off),
        survival_mean_cell(on)
    );
    let _ = writeln!(
        md,
        "| survival (robots pooled) | | | {} | {} |",
        survival_pooled_cell(off),
        survival_pooled_cell(on)
    );
    let _ = writeln!(
        md,
        "| time to discover all goal types, over robots | not given | not given | {} | {} |",
        discovery_time_cell(off),
        discovery_time_cell(on)
    );
    let _ = writeln!(
        md,
        "| the paper's one example robot found all goal types at (ticks); ours: share of robots that had by then | {:.0} | {:.0} | {} by {:.0} | {} by {:.0} |",
        PAPER_DISCOVERY.0,
        PAPER_DISCOVERY.1,
        found_all_by_cell(off, PAPER_DISCOVERY.0),
        PAPER_DISCOVERY.0,
        found_all_by_cell(on, PAPER_DISCOVERY.1),
        PAPER_DISCOVERY.1
    );
    let _ = writeln!(
        md,
        "| robots that found every goal type (pooled) | | | {} | {} |\n",
        off.map_or("n/a".into(), |x| format!(
            "{} / {}",
            x.all_goals_found, x.robots
        )),
        on.map_or("n/a".into(), |x| format!(
            "{} / {}",
            x.all_goals_found, x.robots
        ))
    );
}

/// An arm's mean survival over trials with its interval, or `n/a`.
fn survival_mean_cell(arm: Option<&ArmStats>) -> String {
    arm.and_then(|x| {
        x.survival
            .map(|m| format!("{} {}", pct(m.mean), pct_ci(&m)))
    })
    .unwrap_or_else(|| "n/a".into())
}

/// An arm's survival over its robots pooled (survivors / robots), or `n/a`.
fn survival_pooled_cell(arm: Option<&ArmStats>) -> String {
    arm.filter(|x| x.robots > 0)
        .map(|x| {
            format!(
                "{} ({} / {})",
                pct(x.survivors as f64 / x.robots as f64),
                x.survivors,
                x.robots
            )
        })
        .unwrap_or_else(|| "n/a".into())
}

/// An arm's Kaplan-Meier median and restricted mean time to all goal types, or `n/a`.
fn discovery_time_cell(arm: Option<&ArmStats>) -> String {
    arm.map(|x| {
        format!(
            "KM median {} ticks (robots pooled); restricted mean {:.0} ticks (mean of trials)",
            fmt_ticks(x.all_goals_median),
            x.all_goals_trial_rmst.map_or(x.all_goals_rmst, |m| m.mean)
        )
    })
    .unwrap_or_else(|| "n/a".into())
}

/// The share of an arm's robots that had found every goal type by `tick`, or `n/a`.
fn found_all_by_cell(arm: Option<&ArmStats>, tick: f64) -> String {
    arm.and_then(|x| {
        let f = &x.discovery.all_robots;
        f.found_all_by
            .iter()
            .find(|s| s.tick as f64 == tick)
            .map(|s| format!("{} ({} / {})", pct(s.share), s.found, f.robots))
    })
    .unwrap_or_else(|| "n/a".into())
}

/// The headline's tests of survival and of the time to all goals, and the verdict sentence.
fn headline_tests_md(md: &mut String, c: &Comparison) {
    let (d, dci) = fmt_diff_points(&c.survival_diff);
    let (u, p, delta) = fmt_test(&c.survival_test);
    let (rd, rdci) = fmt_diff_ticks(&c.all_goals_rmst_diff);
    let (_, rp, rdelta) = fmt_test(&c.all_goals_rmst_test);
    let _ = writeln!(
        md,
        "| test (imitation {} vs {}) | difference (95 % CI) | Mann-Whitney U | p | Cliff's δ | Fisher p (pooled robots) |",
        c.treatment, c.control
    );
    let _ = writeln!(md, "| --- | --- | --- | --- | --- | --- |");
    let _ = writeln!(
        md,
        "| survival, percentage points | {d} {dci} | {u} | {p} | {delta} | {} |",
        fmt_p(c.survival_fisher_pooled.p)
    );
    let _ = writeln!(
        md,
        "| time to all goals, RMST ticks | {rd} {rdci} | {} | {rp} | {rdelta} | |\n",
        c.all_goals_rmst_test
            .map_or("n/a".into(), |t| t.u.to_string())
    );
    let _ = writeln!(md, "{}\n", verdict_sentence(c));
}

/// Comparisons by cell: every cell's treatment arm against its control.
fn comparisons_md(md: &mut String, a: &Analysis) {
    let _ = writeln!(md, "## Comparisons by cell\n");
    let _ = writeln!(
        md,
        "| cell | arms | Δ survival, points | 95 % CI (Welch) | U | p (Mann-Whitney) | Cliff's δ | Fisher p (pooled robots) | Δ RMST all goals, ticks | p (RMST) |"
    );
    let _ = writeln!(
        md,
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    for cell in &a.cells {
        for c in &cell.comparisons {
            let (d, dci) = fmt_diff_points(&c.survival_diff);
            let (u, p, delta) = fmt_test(&c.survival_test);
            let (rd, _) = fmt_diff_ticks(&c.all_goals_rmst_diff);
            let (_, rp, _) = fmt_test(&c.all_goals_rmst_test);
            let _ = writeln!(
                md,
                "| {} | {} vs {} | {d} | {dci} | {u} | {p} | {delta} | {} | {rd} | {rp} |",
                cell.label,
                c.treatment,
                c.control,
                fmt_p(c.survival_fisher_pooled.p)
            );
        }
    }
    md.push('\n');
}

/// Sensitivity: a row per one-at-a-time cell, with its Holm-adjusted verdict.
fn sensitivity_md(md: &mut String, a: &Analysis) {
    let _ = writeln!(
        md,
        "## Sensitivity: which rules and values make imitation help\n"
    );
    let _ = writeln!(
        md,
        "Each row compares the treatment arm with its control in one cell; p-values are \
         Mann-Whitney on per-trial survival, Holm-adjusted over the {} rows for the verdict.\n",
        a.sensitivity.len()
    );
    let _ = writeln!(
        md,
        "| cell | survival control | survival treatment | Δ, points | 95 % CI | p | p (Holm) | Cliff's δ | Δ RMST, ticks | p (RMST) | verdict |"
    );
    let _ = writeln!(
        md,
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    for r in &a.sensitivity {
        let (d, dci) = fmt_diff_points(&r.diff);
        let _ = writeln!(
            md,
            "| {} | {} | {} | {d} | {dci} | {} | {} | {} | {} | {} | {} |",
            r.label,
            r.control_survival.map_or("n/a".into(), pct),
            r.treatment_survival.map_or("n/a".into(), pct),
            r.p.map_or("n/a".into(), fmt_p),
            r.p_holm.map_or("n/a".into(), fmt_p),
            r.cliffs_delta.map_or("n/a".into(), |x| format!("{x:+.3}")),
            r.rmst_diff.map_or("n/a".into(), |x| format!("{x:+.0}")),
            r.rmst_p.map_or("n/a".into(), fmt_p),
            r.verdict
        );
    }
    md.push('\n');
}

/// Conditions: a row per condition of the plan, every trial of it pooled.
fn conditions_md(md: &mut String, a: &Analysis) {
    let _ = writeln!(md, "## Conditions\n");
    let _ = writeln!(
        md,
        "| condition | trials | survival (mean of trials) | 95 % CI | survivors / robots (pooled) | found all goals (pooled) | KM median all goals, ticks | RMST all goals, ticks (mean of trials) | KM median lifetime, ticks | imitation ticks per robot | place cells | transitions |"
    );
    let _ = writeln!(
        md,
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    for c in &a.conditions {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} / {} | {} | {} | {} | {} | {:.1} | {:.1} | {:.1} |",
            c.label,
            c.trials,
            c.survival.map_or("n/a".into(), |m| pct(m.mean)),
            c.survival.as_ref().map_or("n/a".into(), pct_ci),
            c.survivors,
            c.robots,
            c.all_goals_found,
            fmt_ticks(c.all_goals_median),
            c.all_goals_trial_rmst
                .map_or("n/a".into(), |m| format!("{:.0}", m.mean)),
            fmt_ticks(c.lifetime_median),
            c.mean_imitation_ticks,
            c.mean_place_cells,
            c.mean_transition_cells
        );
    }
    md.push('\n');
}

/// Figures: each figure's title, caption, SVG and a link to its PNG, relative to the sweep.
fn figures_md(md: &mut String, data: &SweepData, figures: &[FigureFile]) {
    let _ = writeln!(md, "## Figures\n");
    for f in figures {
        let svg = f
            .svg
            .strip_prefix(&data.dir)
            .unwrap_or(&f.svg)
            .display()
            .to_string();
        let png = f
            .png
            .strip_prefix(&data.dir)
            .unwrap_or(&f.png)
            .display()
            .to_string();
        let _ = writeln!(
            md,
            "### {}\n\n{}\n\n![{}]({svg}) ([PNG]({png}))\n",
            f.title, f.caption, f.title
        );
    }
}

/// The closing line: the other files the report wrote.
fn files_md(md: &mut String) {
    let _ = writeln!(
        md,
        "Files: `trials.csv` (a row per trial), `robots.csv` (a row per robot per trial, with the \
         censored durations), `report.json` (every number above), `replay.html` (one trial to \
         watch in a browser)."
    );
}

/// One sentence on what the headline comparison shows.
fn verdict_sentence(c: &Comparison) -> String {
    let survival = match (&c.survival_diff, &c.survival_test) {
        (Some(d), Some(t)) if t.p < ALPHA => format!(
            "Imitation {} survival by {:.2} points (95 % CI {:.2} to {:.2}; Mann-Whitney p = {}).",
            if d.diff > 0.0 { "raised" } else { "lowered" },
            100.0 * d.diff.abs(),
            100.0 * d.lo,
            100.0 * d.hi,
            fmt_p(t.p)
        ),
        (Some(d), Some(t)) => format!(
            "No detectable effect of imitation on survival at the 5 % level: difference {:+.2} \
             points (95 % CI {:.2} to {:.2}; Mann-Whitney p = {}).",
            100.0 * d.diff,
            100.0 * d.lo,
            100.0 * d.hi,
            fmt_p(t.p)
        ),
        _ => "Too few trials to compare survival.".into(),
    };
    let discovery = match (&c.all_goals_rmst_diff, &c.all_goals_rmst_test) {
        (Some(d), Some(t)) if t.p < ALPHA => format!(
            "Imitation {} the restricted mean time to discover all goal types by {:.0} ticks \
             (95 % CI {:.0} to {:.0}; p = {}).",
            if d.diff < 0.0 { "cut" } else { "lengthened" },
            d.diff.abs(),
            d.lo,
            d.hi,
            fmt_p(t.p)
        ),
        (Some(d), Some(t)) => format!(
            "No detectable effect on the time to discover all goal types: RMST difference {:+.0} \
             ticks (95 % CI {:.0} to {:.0}; p = {}).",
            d.diff,
            d.lo,
            d.hi,
            fmt_p(t.p)
        ),
        _ => String::new(),
    };
    format!("{survival} {discovery}").trim_end().to_string()
}
