//! The report's sections on the paper, closer still (issue 24): the maps' shape (section V's
//! claim) and section VI as the paper ran it. Each writes nothing when the sweep has no data for
//! it.

use crate::map_shape::{CellMapShape, MapShapeAnalysis, Robots, MIN_DISTANCE};
use crate::report::fmt_p;
use crate::section_six::{
    LeadersDid, Ratio, ReactiveArm, ReactiveCell, SectionSix, PAPER_ALONE_MINUTES,
    PAPER_BESIDE_MINUTES, PAPER_RATIO, SECONDS_PER_TICK,
};
use crate::stats::MeanCi;
use std::fmt::Write as _;

/// `mean [lo, hi]` with `digits` decimals, `n/a` without a value.
pub fn fmt_mean_ci(m: &Option<MeanCi>, digits: usize) -> String {
    match m {
        Some(m) => match (m.lo, m.hi) {
            (Some(lo), Some(hi)) => format!("{:.digits$} [{lo:.digits$}, {hi:.digits$}]", m.mean),
            _ => format!("{:.digits$}", m.mean),
        },
        None => "n/a".into(),
    }
}

fn shape_rows(md: &mut String, cell: &CellMapShape, first_column: &str) {
    for (i, (name, _)) in cell
        .arms
        .first()
        .map_or(&[][..], |a| &a.measures[..])
        .iter()
        .enumerate()
    {
        let arm = |a: usize| {
            cell.arms
                .get(a)
                .map_or("n/a".into(), |x| fmt_mean_ci(&x.measures[i].1, 2))
        };
        let (diff, p, delta) = match cell.comparisons.get(i) {
            Some(c) => (
                c.diff.map_or("n/a".into(), |d| {
                    format!("{:+.2} [{:+.2}, {:+.2}]", d.diff, d.lo, d.hi)
                }),
                c.test.map_or("n/a".into(), |t| fmt_p(t.p)),
                c.test
                    .map_or("n/a".into(), |t| format!("{:+.2}", t.cliffs_delta)),
            ),
            None => ("n/a".into(), "n/a".into(), "n/a".into()),
        };
        let _ = writeln!(
            md,
            "| {first_column} | {name} | {} | {} | {diff} | {p} | {delta} |",
            arm(0),
            arm(cell.arms.len().saturating_sub(1)),
        );
    }
}

/// What the comparison of one measure says: lower, higher or no detectable difference.
fn direction(cell: &CellMapShape, measure: &str) -> Option<&'static str> {
    let c = cell.comparisons.iter().find(|c| c.measure == measure)?;
    let (d, t) = (c.diff?, c.test?);
    Some(if t.p >= 0.05 {
        "no detectable difference"
    } else if d.diff < 0.0 {
        "lower"
    } else {
        "higher"
    })
}

/// `## The maps' shape`.
pub fn map_shape_md(md: &mut String, m: &MapShapeAnalysis) {
    let _ = writeln!(md, "## The maps' shape (the paper's section V)\n");
    let _ = writeln!(
        md,
        "The paper (fig. 7): with imitation \"the shape of the cognitive map is more simple than \
         without imitation which allows the robot to better optimize its planning time\". \
         Measured on every map the sweep's trials dumped ({} trials; `maps/robot-<id>.json`, a \
         dead robot's map as it was at its death): per robot, its place cells, its transitions, \
         transitions per cell (mean out-degree), and the plan from each of its places to each \
         goal type it has tagged, as the robot's own rule makes it (the max-product fixed point, \
         then at each place the out-edge of largest W * a; a place whose activity is below \
         `brain.min_activity` has no plan), counted in transitions, against the straight-line \
         distance from where the place was recruited to the goal (transitions per metre over the \
         places at least {MIN_DISTANCE} m from it). Per trial: the mean over its robots; the \
         trial is the unit (t-intervals of the mean of trials, Welch's interval of the \
         difference, Mann-Whitney on per-trial values, Cliff's delta > 0 when the second arm is \
         higher).\n",
        m.trials_with_maps
    );
    for cell in &m.pooled {
        let (Some(a), Some(b)) = (cell.arms.first(), cell.arms.last()) else {
            continue;
        };
        let _ = writeln!(
            md,
            "**{}**, {} pooled ({} trials / {} maps against {} / {}):\n",
            match cell.robots {
                Robots::Survivors => "Survivors (maps at the end of the trial)",
                Robots::Every => "Every robot",
            },
            cell.label,
            a.trials,
            a.maps,
            b.trials,
            b.maps
        );
        let _ = writeln!(
            md,
            "| robots | measure | {} | {} | difference (95 % CI) | Mann-Whitney p | Cliff's delta |",
            a.label, b.label
        );
        let _ = writeln!(md, "| --- | --- | --- | --- | --- | --- | --- |");
        shape_rows(md, cell, cell.robots.name());
        md.push('\n');
    }
    if m.cells.len() > 1 {
        let _ = writeln!(md, "By cell, survivors:\n");
        let (a, b) = m
            .cells
            .first()
            .map(|c| {
                (
                    c.arms.first().map_or(String::new(), |x| x.label.clone()),
                    c.arms.last().map_or(String::new(), |x| x.label.clone()),
                )
            })
            .unwrap_or_default();
        let _ = writeln!(
            md,
            "| cell | measure | {a} | {b} | difference (95 % CI) | Mann-Whitney p | Cliff's delta |"
        );
        let _ = writeln!(md, "| --- | --- | --- | --- | --- | --- | --- |");
        for cell in &m.cells {
            shape_rows(md, cell, &cell.label);
        }
        md.push('\n');
    }
    if let Some(cell) = m.pooled.iter().find(|c| c.robots == Robots::Survivors) {
        let said: Vec<String> = [
            "place cells",
            "transitions",
            "transitions per cell",
            "planned path, transitions",
            "planned transitions per metre",
        ]
        .iter()
        .filter_map(|name| direction(cell, name).map(|d| format!("{name}: {d}")))
        .collect();
        if !said.is_empty() {
            let _ = writeln!(
                md,
                "Survivors, second arm against the first (Mann-Whitney p < 0.05): {}.\n",
                said.join("; ")
            );
        }
    }
}

fn ticks_ci(median: Option<f64>, ci: (Option<f64>, Option<f64>)) -> String {
    let t = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.0}"));
    match median {
        Some(m) => format!("{m:.0} [{}, {}]", t(ci.0), t(ci.1)),
        None => "not reached".into(),
    }
}

fn fmt_ratio(r: &Option<Ratio>) -> String {
    r.map_or("".into(), |r| {
        format!(
            "{:.2} [{:.2}, {:.2}]{}",
            r.ratio,
            r.lo,
            r.hi,
            r.p.map_or(String::new(), |p| format!(", p = {}", fmt_p(p)))
        )
    })
}

/// `## Section VI as the paper ran it`.
pub fn section_six_md(md: &mut String, s: &SectionSix) {
    let _ = writeln!(
        md,
        "## Section VI: the reactive robot, alone and beside leaders\n"
    );
    let _ = writeln!(
        md,
        "The paper (section VI.A, fig. 12): a single reactive robot alone found G1 after about \
         {:.0} min and both goals after {:.0} min ({:.0} + {:.0}); beside a leader that knew \
         them, after {:.0} and {:.0} min ({:.0} + {:.0}): a ratio of {PAPER_RATIO:.1}. At the \
         paper's {SECONDS_PER_TICK:.3} s a tick, 22 min is {:.0} ticks and 5 min {:.0}. Here, per \
         cell and arm, the reactive robot of each trial (one per trial, the trial is the unit): \
         Kaplan-Meier medians of the time to its first goal and to both goals (censored at death \
         or at the end; Brookmeyer-Crowley 95 % intervals), the mean time from the first goal to \
         the second among the trials that found both, and the ratio of the first arm's time to \
         each other arm's: geometric means, with the exponentiated Welch 95 % interval of the \
         difference of mean log times (a censored time enters at the end, which pulls the ratio \
         towards 1) and Mann-Whitney's p on the times.\n",
        PAPER_ALONE_MINUTES.0,
        PAPER_ALONE_MINUTES.1,
        PAPER_ALONE_MINUTES.0,
        PAPER_ALONE_MINUTES.1 - PAPER_ALONE_MINUTES.0,
        PAPER_BESIDE_MINUTES.0,
        PAPER_BESIDE_MINUTES.1,
        PAPER_BESIDE_MINUTES.0,
        PAPER_BESIDE_MINUTES.1 - PAPER_BESIDE_MINUTES.0,
        22.0 * 60.0 / SECONDS_PER_TICK,
        5.0 * 60.0 / SECONDS_PER_TICK,
    );
    let _ = writeln!(
        md,
        "| cell | arm | leaders | trials | found first / both | first goal, ticks | both goals, ticks | second after first (mean, 95 % CI) | both, geometric mean | ratio first arm / this, both goals | ratio, first goal | imitating ticks (mean) |"
    );
    let _ = writeln!(
        md,
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    for c in &s.cells {
        for a in &c.arms {
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} / {} | {} | {} | {} | {} | {} | {} | {} |",
                c.label,
                a.label,
                a.leaders,
                a.trials,
                a.found_first,
                a.found_both,
                ticks_ci(a.first_median, a.first_median_ci),
                ticks_ci(a.both_median, a.both_median_ci),
                fmt_mean_ci(&a.second_after_first, 0),
                a.both_geometric_mean
                    .map_or("n/a".into(), |g| format!("{g:.0}")),
                fmt_ratio(&a.ratio_both),
                fmt_ratio(&a.ratio_first),
                a.imitation_ticks
                    .map_or("n/a".into(), |m| format!("{:.0}", m.mean)),
            );
        }
    }
    md.push('\n');
    let did: Vec<(&ReactiveCell, &ReactiveArm, &LeadersDid)> = s
        .cells
        .iter()
        .flat_map(|c| {
            c.arms
                .iter()
                .filter_map(move |a| a.leaders_did.as_ref().map(|d| (c, a, d)))
        })
        .collect();
    if !did.is_empty() {
        let _ = writeln!(md, "### What the leaders do\n");
        let _ = writeln!(
            md,
            "From the trajectories of the detailed trials (sampled every {} ticks): a leader's \
             trips (arrivals at a goal of another type than the last it touched), the reactive \
             robot's ticks imitating, and of those the ticks during which the leader nearest its \
             heading within sight range (the episode's target is not recorded; this leader \
             stands for it) was on its way to a goal type the reactive robot had not yet found \
             (the next goal the leader touched). Per trial, mean and 95 % interval.\n",
            did[0].2.every
        );
        let _ = writeln!(
            md,
            "| cell | arm | detailed trials | trips per leader | ticks imitating | of which behind a leader going to a goal not yet found |"
        );
        let _ = writeln!(md, "| --- | --- | --- | --- | --- | --- |");
        for (c, a, d) in did {
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} | {} |",
                c.label,
                a.label,
                d.trials,
                fmt_mean_ci(&d.trips_per_leader, 1),
                fmt_mean_ci(&d.imitating_ticks, 0),
                fmt_mean_ci(&d.useful_ticks, 0)
            );
        }
        md.push('\n');
    }
}
