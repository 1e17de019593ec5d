//! Section VI as the paper ran it: one reactive robot, alone or beside leaders, in arenas of
//! several sizes. Made for any sweep whose every trial has exactly one reactive robot
//! (`sweeps/section-vi.toml`, `sweeps/section-vi-readings.toml`, `sweeps/leaders.toml`): per cell
//! of the design and arm of the contrast, the reactive robot's time to its first goal and to its
//! second (every goal type), and the ratio of the control arm's time (the first value of the
//! contrast: alone) to each other arm's, with its interval.
//!
//! The trial is the unit and holds one reactive robot. A robot that has not found a goal by the
//! end (or its death) is censored there: Kaplan-Meier medians with Brookmeyer-Crowley intervals.
//! The ratio is that of geometric means, `exp(mean(ln t_control) - mean(ln t_other))`, with the
//! exponentiated Welch interval of the difference of mean log times (a censored time enters at
//! its censoring tick, which pulls the ratio towards 1: the count of censored trials is given).
//!
//! What the leaders do comes from the trajectories of the detailed trials: how often a leader
//! goes from a goal of one type to a goal of another, and how long the reactive robot imitates
//! while the leader nearest its heading in sight range is on its way to a goal type the reactive
//! robot has not found (its next goal reached is of such a type). The target of an episode is not
//! recorded, so the leader nearest the heading stands for it.

use crate::readers::{ReadError, SweepData, TrialData};
use crate::run_dir::TrajectoryPoint;
use crate::stats::{mann_whitney, mean_ci, welch_difference, KaplanMeier, MeanCi, Observation};
use crate::sweep_stats::LEVEL;
use proto::Mode;
use serde::Serialize;
use std::collections::HashMap;

/// The paper's times (minutes, section VI.A, fig. 12): to the first goal and to the second,
/// alone and beside the leaders.
pub const PAPER_ALONE_MINUTES: (f64, f64) = (6.0, 22.0);
pub const PAPER_BESIDE_MINUTES: (f64, f64) = (2.0, 5.0);
/// The paper's ratio, alone / beside the leaders, of the time to both goals.
pub const PAPER_RATIO: f64 = 22.0 / 5.0;
/// Seconds per tick (MODEL.md: 1683 ticks ~ 5 min).
pub const SECONDS_PER_TICK: f64 = 300.0 / 1683.0;

/// A ratio of geometric means with its interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Ratio {
    pub ratio: f64,
    pub lo: f64,
    pub hi: f64,
    /// Mann-Whitney p on the per-trial times.
    pub p: Option<f64>,
}

/// One arm of a cell: the reactive robots of its trials.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ReactiveArm {
    pub label: String,
    pub trials: usize,
    pub leaders: usize,
    pub found_first: usize,
    pub found_both: usize,
    pub first_median: Option<f64>,
    pub first_median_ci: (Option<f64>, Option<f64>),
    pub both_median: Option<f64>,
    pub both_median_ci: (Option<f64>, Option<f64>),
    /// Among trials that found both: ticks from the first goal to the second, mean and interval.
    pub second_after_first: Option<MeanCi>,
    /// Geometric mean time to both goals (censored at the end), ticks.
    pub both_geometric_mean: Option<f64>,
    /// Mean ticks the reactive robot imitated.
    pub imitation_ticks: Option<MeanCi>,
    /// The ratio control / this arm of the time to both goals (`None` for the control).
    pub ratio_both: Option<Ratio>,
    /// The same for the time to the first goal.
    pub ratio_first: Option<Ratio>,
    /// What the leaders did, from this arm's detailed trials (`None` without leaders or
    /// trajectories).
    pub leaders_did: Option<LeadersDid>,
    #[serde(skip)]
    log_first: Vec<f64>,
    #[serde(skip)]
    log_both: Vec<f64>,
    #[serde(skip)]
    both: Vec<f64>,
    #[serde(skip)]
    first: Vec<f64>,
}

/// What the leaders did in the detailed trials of an arm, per trial.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LeadersDid {
    pub trials: usize,
    /// Trips per leader per trial: arrivals at a goal of a type other than the last one it
    /// touched.
    pub trips_per_leader: Option<MeanCi>,
    /// Ticks per trial the reactive robot imitated (sampled).
    pub imitating_ticks: Option<MeanCi>,
    /// Ticks per trial it imitated while the leader it most likely followed was on its way to a
    /// goal type the reactive robot had not found.
    pub useful_ticks: Option<MeanCi>,
    /// The sampling of the trajectories (ticks).
    pub every: u64,
}

/// One cell of the design.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ReactiveCell {
    pub label: String,
    /// The arena's width (m) and whether it has inner walls, from the trials' scenario.
    pub arena_width: f64,
    pub inner_walls: usize,
    /// The cell's other factors (not the arena's), `base` for none.
    pub other_factors: String,
    pub arms: Vec<ReactiveArm>,
}

/// The whole section.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SectionSix {
    pub cells: Vec<ReactiveCell>,
}

fn reactive_of(t: &TrialData) -> Option<&crate::run_dir::RobotDetail> {
    let mut reactive = t
        .summary
        .robots_detail
        .iter()
        .filter(|r| r.kind == "reactive");
    let one = reactive.next()?;
    reactive.next().is_none().then_some(one)
}

fn ratio(control: &[f64], other: &[f64], raw_control: &[f64], raw_other: &[f64]) -> Option<Ratio> {
    // welch_difference(x, y) is mean(y) - mean(x): the control's log time minus the other's.
    let d = welch_difference(other, control, LEVEL)?;
    Some(Ratio {
        ratio: d.diff.exp(),
        lo: d.lo.exp(),
        hi: d.hi.exp(),
        p: mann_whitney(raw_other, raw_control).map(|t| t.p),
    })
}

impl ReactiveArm {
    fn of(label: String, trials: &[&TrialData]) -> ReactiveArm {
        let (mut first_obs, mut both_obs) = (Vec::new(), Vec::new());
        let (mut first, mut both, mut gaps, mut imitation) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut leaders = 0;
        for t in trials {
            let Some(r) = reactive_of(t) else { continue };
            leaders = leaders.max(
                t.summary
                    .robots_detail
                    .iter()
                    .filter(|r| r.kind == "leader")
                    .count(),
            );
            let censor = r.died_at.unwrap_or(t.summary.steps).max(1) as f64;
            let at = |time: Option<u64>| match time {
                Some(x) => Observation {
                    time: (x as f64).max(1.0),
                    event: true,
                },
                None => Observation {
                    time: censor,
                    event: false,
                },
            };
            let f = r.discovered_at.iter().flatten().min().copied();
            first_obs.push(at(f));
            both_obs.push(at(r.all_goals_at));
            first.push(at(f).time);
            both.push(at(r.all_goals_at).time);
            if let (Some(f), Some(b)) = (f, r.all_goals_at) {
                gaps.push((b - f) as f64);
            }
            imitation.push(r.imitation_ticks as f64);
        }
        let first_km = KaplanMeier::estimate(&first_obs);
        let both_km = KaplanMeier::estimate(&both_obs);
        let ln = |v: &[f64]| v.iter().map(|x| x.ln()).collect::<Vec<f64>>();
        let log_both = ln(&both);
        ReactiveArm {
            label,
            trials: both_obs.len(),
            leaders,
            found_first: first_obs.iter().filter(|o| o.event).count(),
            found_both: both_obs.iter().filter(|o| o.event).count(),
            first_median: first_km.median(),
            first_median_ci: first_km.median_ci(LEVEL),
            both_median: both_km.median(),
            both_median_ci: both_km.median_ci(LEVEL),
            second_after_first: mean_ci(&gaps, LEVEL),
            both_geometric_mean: mean_ci(&log_both, LEVEL).map(|m| m.mean.exp()),
            imitation_ticks: mean_ci(&imitation, LEVEL),
            ratio_both: None,
            ratio_first: None,
            leaders_did: None,
            log_first: ln(&first),
            log_both,
            both,
            first,
        }
    }
}

/// The goal disc a point touches (a body of `radius` at `(x, y)`), by type.
fn touching(goals: &[(u32, f64, f64, f64)], x: f64, y: f64, radius: f64) -> Option<u32> {
    goals
        .iter()
        .find(|g| (g.1 - x).hypot(g.2 - y) <= g.3 + radius)
        .map(|g| g.0)
}

/// A leader at a tick: where it is, and the type of the next goal it touches from then on.
type LeaderSample = (f64, f64, Option<u32>);

/// Per trial from its trajectories: (trips per leader, imitating ticks, useful imitating ticks).
#[allow(clippy::too_many_arguments)]
pub fn leaders_in_trial(
    rows: &[TrajectoryPoint],
    reactive: u32,
    leaders: &[u32],
    reactive_found_at: &[Option<u64>],
    goals: &[(u32, f64, f64, f64)],
    body_radius: f64,
    sight: f64,
    every: u64,
) -> (f64, f64, f64) {
    // Per leader, by tick: where it is and the type of the next goal it touches (from then on).
    let mut trips = 0usize;
    let mut by_tick: Vec<HashMap<u64, LeaderSample>> = Vec::new();
    for &l in leaders {
        let samples: Vec<&TrajectoryPoint> = rows.iter().filter(|p| p.id == l).collect();
        let mut last: Option<u32> = None;
        for p in &samples {
            if let Some(k) = touching(goals, p.x, p.y, body_radius) {
                if last.is_some_and(|prev| prev != k) {
                    trips += 1;
                }
                last = Some(k);
            }
        }
        let mut next = HashMap::with_capacity(samples.len());
        let mut upcoming: Option<u32> = None;
        for p in samples.iter().rev() {
            if let Some(k) = touching(goals, p.x, p.y, body_radius) {
                upcoming = Some(k);
            }
            next.insert(p.tick, (p.x, p.y, upcoming));
        }
        by_tick.push(next);
    }
    let (mut imitating, mut useful) = (0u64, 0u64);
    for p in rows.iter().filter(|p| p.id == reactive) {
        if p.mode != Mode::Imitating.to_byte() {
            continue;
        }
        imitating += every;
        // The leader in sight range nearest the reactive robot's heading.
        let followed = by_tick
            .iter()
            .filter_map(|leader| {
                let &(x, y, next) = leader.get(&p.tick)?;
                let (dx, dy) = (x - p.x, y - p.y);
                if dx.hypot(dy) > sight {
                    return None;
                }
                let off = proto::math::wrap_angle(dy.atan2(dx) - p.heading).abs();
                Some((off, next))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0));
        let Some((_, Some(k))) = followed else {
            continue;
        };
        let found = (k as usize)
            .checked_sub(1)
            .and_then(|i| reactive_found_at.get(i))
            .copied()
            .flatten()
            .is_some_and(|at| at <= p.tick);
        if !found {
            useful += every;
        }
    }
    let per_leader = if leaders.is_empty() {
        0.0
    } else {
        trips as f64 / leaders.len() as f64
    };
    (per_leader, imitating as f64, useful as f64)
}

impl SectionSix {
    /// `None` unless every trial found has exactly one reactive robot.
    pub fn of(data: &SweepData) -> Result<Option<SectionSix>, ReadError> {
        if data.trials.is_empty() || data.trials.iter().any(|t| reactive_of(t).is_none()) {
            return Ok(None);
        }
        let plan = &data.plan;
        let mut cells = Vec::new();
        for cell in plan.cells.iter() {
            let mut arms = Vec::new();
            let mut width = 0.0;
            let mut inner_walls = 0;
            for id in &cell.arms {
                let trials: Vec<&TrialData> = data.trials_of(std::slice::from_ref(id)).collect();
                let Some(t0) = trials.first() else { continue };
                let scenario = t0.run.scenario()?;
                width = scenario.arena.width;
                inner_walls = scenario.arena.walls.len();
                let mut arm = ReactiveArm::of(data.arm_label(id), &trials);
                arm.leaders_did = leaders_did(&trials, &scenario, plan.trajectory_every)?;
                arms.push(arm);
            }
            if let Some((control, rest)) = arms.split_first_mut() {
                for arm in rest {
                    arm.ratio_both =
                        ratio(&control.log_both, &arm.log_both, &control.both, &arm.both);
                    arm.ratio_first = ratio(
                        &control.log_first,
                        &arm.log_first,
                        &control.first,
                        &arm.first,
                    );
                }
            }
            if !arms.is_empty() {
                let mut others: Vec<crate::sweep_dir::Override> = cell
                    .crossed
                    .iter()
                    .filter(|(k, _)| !k.starts_with("arena."))
                    .cloned()
                    .collect();
                others.extend(cell.variant.clone());
                let other_factors = crate::sweep_dir::override_label(&others);
                let arena = format!("{width} m, {inner_walls} inner walls");
                cells.push(ReactiveCell {
                    label: if others.is_empty() {
                        arena
                    } else {
                        format!("{arena}; {other_factors}")
                    },
                    other_factors,
                    arena_width: width,
                    inner_walls,
                    arms,
                });
            }
        }
        Ok((!cells.is_empty()).then_some(SectionSix { cells }))
    }
}

fn leaders_did(
    trials: &[&TrialData],
    scenario: &proto::Scenario,
    every: u64,
) -> Result<Option<LeadersDid>, ReadError> {
    let goals: Vec<(u32, f64, f64, f64)> = scenario
        .goals
        .iter()
        .map(|g| (g.goal_type, g.x, g.y, g.radius))
        .collect();
    let (mut trips, mut imitating, mut useful) = (Vec::new(), Vec::new(), Vec::new());
    for t in trials {
        let leaders: Vec<u32> = t
            .summary
            .robots_detail
            .iter()
            .filter(|r| r.kind == "leader")
            .map(|r| r.id)
            .collect();
        let Some(reactive) = reactive_of(t) else {
            continue;
        };
        if leaders.is_empty() || !t.run.has_trajectories() {
            continue;
        }
        let Some(rows) = t.run.trajectories()? else {
            continue;
        };
        let (a, b, c) = leaders_in_trial(
            &rows,
            reactive.id,
            &leaders,
            &reactive.discovered_at,
            &goals,
            scenario.body.radius,
            scenario.perception.robot_sight_range,
            every.max(1),
        );
        trips.push(a);
        imitating.push(b);
        useful.push(c);
    }
    if trips.is_empty() {
        return Ok(None);
    }
    Ok(Some(LeadersDid {
        trials: trips.len(),
        trips_per_leader: mean_ci(&trips, LEVEL),
        imitating_ticks: mean_ci(&imitating, LEVEL),
        useful_ticks: mean_ci(&useful, LEVEL),
        every,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(tick: u64, id: u32, x: f64, y: f64, heading: f64, mode: Mode) -> TrajectoryPoint {
        TrajectoryPoint {
            tick,
            id,
            x,
            y,
            heading,
            mode: mode.to_byte(),
            discovered: 0,
        }
    }

    #[test]
    fn trips_and_following_a_leader_to_an_unfound_goal_are_counted() {
        // Goal 1 at (-2, 0), goal 2 at (2, 0). Leader 1 goes 1 -> 2 -> 1 (two trips); the
        // reactive robot 0 follows it (behind it, heading +x) on its way to goal 2 at ticks 10
        // and 20, which it has not found, then at tick 30 while the leader heads back to goal 1,
        // which the reactive robot found at tick 5.
        let goals = [(1, -2.0, 0.0, 0.5), (2, 2.0, 0.0, 0.5)];
        let rows = vec![
            point(0, 0, -2.5, 1.0, 0.0, Mode::Exploring),
            point(0, 1, -2.0, 0.0, 0.0, Mode::Planning),
            point(10, 0, -1.5, 0.0, 0.0, Mode::Imitating),
            point(10, 1, -1.0, 0.0, 0.0, Mode::Planning),
            point(20, 0, 0.5, 0.0, 0.0, Mode::Imitating),
            point(20, 1, 1.0, 0.0, 0.0, Mode::Planning),
            point(30, 0, 2.5, 0.9, std::f64::consts::PI, Mode::Imitating),
            point(30, 1, 2.0, 0.0, std::f64::consts::PI, Mode::Planning),
            point(40, 0, -0.5, 0.5, std::f64::consts::PI, Mode::Imitating),
            point(40, 1, -2.0, 0.0, std::f64::consts::PI, Mode::Planning),
        ];
        let (trips, imitating, useful) =
            leaders_in_trial(&rows, 0, &[1], &[Some(5), None], &goals, 0.1, 2.0, 10);
        assert_eq!(trips, 2.0);
        // Imitating at ticks 10, 20, 30, 40 (10 ticks each); useful at 10 and 20 (next goal 2,
        // not found), and at 30 the leader touches goal 2 itself (still useful: goal 2 is the
        // goal it is at); at 40 it heads to goal 1, found.
        assert_eq!(imitating, 40.0);
        assert_eq!(useful, 30.0);
        // Out of sight range, nothing is followed.
        let (_, _, none) = leaders_in_trial(&rows, 0, &[1], &[Some(5), None], &goals, 0.1, 0.1, 10);
        assert_eq!(none, 0.0);
    }

    #[test]
    fn the_ratio_is_of_geometric_means() {
        let control = [400.0, 1600.0, 900.0, 2500.0];
        let other = [100.0, 400.0, 225.0, 625.0];
        let ln = |v: &[f64]| v.iter().map(|x| x.ln()).collect::<Vec<_>>();
        let r = ratio(&ln(&control), &ln(&other), &control, &other).unwrap();
        assert!((r.ratio - 4.0).abs() < 1e-9, "{r:?}");
        // Both samples have the same spread of log times: Welch's interval is then
        // ln 4 -+ t(6) * sd * sqrt(2 / 4), exponentiated.
        let logs = ln(&other);
        let mean = logs.iter().sum::<f64>() / 4.0;
        let sd = (logs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 3.0).sqrt();
        let half = crate::stats::t_quantile(0.95, 6.0) * sd * 0.5f64.sqrt();
        assert!((r.lo - 4.0 * (-half).exp()).abs() < 1e-9, "{r:?}");
        assert!((r.hi - 4.0 * half.exp()).abs() < 1e-9, "{r:?}");
        assert!(r.p.unwrap() < 0.2);
    }
}
