//! The statistics of a sweep, from what [`crate::readers`] read: per trial (the censored
//! observations and the derived numbers of `trials.csv`), per arm (a condition, or several
//! pooled), arms compared within each cell of the design, and the sensitivity table.
//! [`Analysis`] is every number of the report (`report.json`); the methods themselves are
//! [`crate::stats`]'.
//!
//! The unit of analysis is the trial: robots of one trial share a world and follow one another,
//! so they are not independent. Survival is compared on per-trial survival rates (Mann-Whitney U,
//! Cliff's delta, Welch's interval for the difference); Fisher's exact test on the robots' pooled
//! counts is given as well, labelled as pooled (it treats robots as independent). The time to
//! discover all goal types is a censored outcome: a robot that died or reached the end without
//! finding every type is censored at its death or at the end (Kaplan-Meier); per trial it is
//! summarised by its restricted mean up to the trial's length, compared between trials.

use crate::readers::{SweepData, TrialData};
use crate::run_dir::RobotDetail;
use crate::stats::{
    fisher_exact, holm, mann_whitney, mean_ci, welch_difference, Difference, Fisher, KaplanMeier,
    MannWhitney, MeanCi, Observation,
};
use crate::sweep_dir::{override_label, Cell};
use serde::Serialize;

/// Version tag of `report.json`.
pub const REPORT_SCHEMA: &str = "cogswarm.report/1";
/// The paper's survival without and with imitation (section V.A, populations pooled), percent.
pub const PAPER_SURVIVAL: (f64, f64) = (45.66, 60.64);
/// The paper's time to discover all goals without and with imitation (section V.B, one example
/// robot each), ticks.
pub const PAPER_DISCOVERY: (f64, f64) = (1683.0, 505.0);
/// The paper's real-robot experiment (section VI.A): the reactive robot's accumulated time to find
/// both goals alone and beside the leaders, minutes (22 = 6 + 16, 5 = 2 + 3).
pub const PAPER_LEADERS_MINUTES: (f64, f64) = (22.0, 5.0);
/// Confidence level of every interval.
pub const LEVEL: f64 = 0.95;
/// Significance level of the verdicts.
pub const ALPHA: f64 = 0.05;

impl TrialData {
    /// Time to all goal types of each robot: an event at `all_goals_at`, else censored at the
    /// robot's death or at the end of the trial.
    pub fn all_goals_observations(&self) -> Vec<Observation> {
        let end = self.summary.steps as f64;
        self.summary
            .robots_detail
            .iter()
            .map(|r| match (r.all_goals_at, r.died_at) {
                (Some(t), _) => Observation {
                    time: t as f64,
                    event: true,
                },
                (None, Some(d)) => Observation {
                    time: d as f64,
                    event: false,
                },
                (None, None) => Observation {
                    time: end,
                    event: false,
                },
            })
            .collect()
    }

    /// Lifetime of each robot: an event when it starved, censored at the end for a survivor and
    /// at the crash for a crashed robot (a crash is not the model's death).
    pub fn lifetime_observations(&self) -> Vec<Observation> {
        let end = self.summary.steps as f64;
        self.summary
            .robots_detail
            .iter()
            .map(|r| Observation {
                time: r.died_at.map_or(end, |d| d as f64),
                event: r.fate == "starved",
            })
            .collect()
    }

    /// The per-trial numbers of `trials.csv`.
    pub fn metrics(&self) -> TrialMetrics {
        let s = &self.summary;
        let km = KaplanMeier::estimate(&self.all_goals_observations());
        let n = s.robots.max(1) as f64;
        let mean = |f: &dyn Fn(&RobotDetail) -> f64| s.robots_detail.iter().map(f).sum::<f64>() / n;
        TrialMetrics {
            survival_rate: s.survival_rate,
            all_goals_km_median: km.median(),
            all_goals_rmst: km.restricted_mean(s.steps as f64),
            mean_imitation_ticks: mean(&|r| r.imitation_ticks as f64),
            mean_place_cells: mean(&|r| f64::from(r.place_cells)),
            mean_transition_cells: mean(&|r| f64::from(r.transition_cells)),
            mean_collisions: mean(&|r| r.collisions as f64),
            mean_avoidance_turns: mean(&|r| r.avoidance_turns as f64),
            mean_alive_ticks: mean(&|r| self.alive_ticks(r) as f64),
        }
    }

    /// Ticks robot `r` lived in this trial (to its death, else to the end).
    pub fn alive_ticks(&self, r: &RobotDetail) -> u64 {
        r.died_at
            .map_or(self.summary.steps, |d| d.min(self.summary.steps))
    }
}

/// The paper's two example robots' times to all goal types (ticks, section V.B): the report gives
/// the share of robots that had found every goal type by each.
pub const DISCOVERY_MARKS: [u64; 2] = [505, 1683];
/// The quantiles of the discovery times the report gives.
pub const DISCOVERY_QUANTILES: [f64; 3] = [0.10, 0.25, 0.50];

/// A quantile of a time to discovery, `None` if fewer than that share of robots found it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct QuantileTicks {
    pub q: f64,
    pub ticks: Option<f64>,
}

/// How many robots had found every goal type by a tick.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ShareBy {
    pub tick: u64,
    pub found: usize,
    /// `found` over the robots of the population (0 for an empty population).
    pub share: f64,
}

/// The first discovery of one goal type.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GoalTypeDiscovery {
    /// 1-based, as in the scenario.
    pub goal_type: usize,
    /// Robots that found it.
    pub found: usize,
    pub quantiles: Vec<QuantileTicks>,
}

/// The discovery figures of one population of robots.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DiscoveryFigures {
    pub robots: usize,
    /// Quantiles of the time to all goal types (Kaplan-Meier: a robot that never found every
    /// type is censored at its death or at the end of its trial).
    pub all_goals: Vec<QuantileTicks>,
    /// Robots that had found every goal type by each of [`DISCOVERY_MARKS`]; a robot that died
    /// first counts as not found (a share of the robots started, not a Kaplan-Meier estimate).
    pub found_all_by: Vec<ShareBy>,
    /// Time to the first discovery of each goal type (Kaplan-Meier, censored as above).
    pub first_discovery: Vec<GoalTypeDiscovery>,
}

impl DiscoveryFigures {
    /// The figures of `robots`, each with its trial's length.
    fn of(robots: &[(&RobotDetail, u64)], goal_types: usize) -> DiscoveryFigures {
        let observation = |found: Option<u64>, r: &RobotDetail, end: u64| match found {
            Some(t) => Observation {
                time: t as f64,
                event: true,
            },
            None => Observation {
                time: r.died_at.unwrap_or(end) as f64,
                event: false,
            },
        };
        let quantiles = |obs: &[Observation]| {
            let km = KaplanMeier::estimate(obs);
            DISCOVERY_QUANTILES
                .iter()
                .map(|&q| QuantileTicks {
                    q,
                    ticks: km.quantile_time(q),
                })
                .collect::<Vec<_>>()
        };
        let all: Vec<Observation> = robots
            .iter()
            .map(|&(r, end)| observation(r.all_goals_at, r, end))
            .collect();
        let n = robots.len();
        let found_all_by = DISCOVERY_MARKS
            .iter()
            .map(|&tick| {
                let found = robots
                    .iter()
                    .filter(|(r, _)| r.all_goals_at.is_some_and(|t| t <= tick))
                    .count();
                ShareBy {
                    tick,
                    found,
                    share: if n == 0 { 0.0 } else { found as f64 / n as f64 },
                }
            })
            .collect();
        let first_discovery = (0..goal_types)
            .map(|g| {
                let at = |r: &RobotDetail| r.discovered_at.get(g).copied().flatten();
                let obs: Vec<Observation> = robots
                    .iter()
                    .map(|&(r, end)| observation(at(r), r, end))
                    .collect();
                GoalTypeDiscovery {
                    goal_type: g + 1,
                    found: robots.iter().filter(|(r, _)| at(r).is_some()).count(),
                    quantiles: quantiles(&obs),
                }
            })
            .collect();
        DiscoveryFigures {
            robots: n,
            all_goals: quantiles(&all),
            found_all_by,
            first_discovery,
        }
    }
}

/// The discovery figures of an arm: over every robot, and over the robots that found every goal
/// type (for these nothing is censored: the quantiles are plain order statistics, the smallest
/// time by which at least that share had found it).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Discovery {
    pub all_robots: DiscoveryFigures,
    pub found_all: DiscoveryFigures,
}

impl Discovery {
    /// The figures of the robots of `trials`, pooled.
    pub fn of<'a>(trials: impl IntoIterator<Item = &'a TrialData>) -> Discovery {
        let mut goal_types = 0;
        let mut robots: Vec<(&RobotDetail, u64)> = Vec::new();
        for t in trials {
            goal_types = goal_types.max(t.summary.goal_types as usize);
            robots.extend(t.summary.robots_detail.iter().map(|r| (r, t.summary.steps)));
        }
        let found: Vec<(&RobotDetail, u64)> = robots
            .iter()
            .copied()
            .filter(|(r, _)| r.all_goals_at.is_some())
            .collect();
        Discovery {
            all_robots: DiscoveryFigures::of(&robots, goal_types),
            found_all: DiscoveryFigures::of(&found, goal_types),
        }
    }
}

/// Derived numbers of one trial.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TrialMetrics {
    pub survival_rate: f64,
    pub all_goals_km_median: Option<f64>,
    pub all_goals_rmst: f64,
    pub mean_imitation_ticks: f64,
    pub mean_place_cells: f64,
    pub mean_transition_cells: f64,
    /// Crowding: refused moves and avoidance turns per robot, and the ticks a robot lived.
    pub mean_collisions: f64,
    pub mean_avoidance_turns: f64,
    pub mean_alive_ticks: f64,
}

/// The summary of one arm: a condition, or several pooled.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ArmStats {
    pub label: String,
    pub conditions: Vec<String>,
    pub trials: usize,
    /// Per-trial survival rate: mean and 95 % CI (fractions).
    pub survival: Option<MeanCi>,
    pub survivors: usize,
    pub robots: usize,
    /// Robots that discovered every goal type (pooled).
    pub all_goals_found: usize,
    /// Kaplan-Meier median of the time to all goal types, robots pooled (None: not reached).
    pub all_goals_median: Option<f64>,
    /// Kaplan-Meier restricted mean of the time to all goal types up to the trial length,
    /// robots pooled.
    pub all_goals_rmst: f64,
    /// Per-trial restricted mean: mean and 95 % CI across trials.
    pub all_goals_trial_rmst: Option<MeanCi>,
    /// Kaplan-Meier median lifetime, robots pooled (None: more than half survive).
    pub lifetime_median: Option<f64>,
    pub mean_imitation_ticks: f64,
    pub mean_place_cells: f64,
    pub mean_transition_cells: f64,
    /// Crowding, per robot: moves the world refused and avoidance turns, over the whole trial.
    pub mean_collisions: f64,
    pub mean_avoidance_turns: f64,
    /// Crowding per 1000 ticks lived (robots pooled): a longer life is not counted as crowding.
    pub collisions_per_kilotick: f64,
    pub avoidance_turns_per_kilotick: f64,
    /// Quantiles and shares of the discovery times, over every robot and over those that found
    /// every goal type.
    pub discovery: Discovery,
    /// Section VI: the reactive robots of trials that have leaders (`None` without any).
    pub reactive_beside_leaders: Option<ReactiveDiscovery>,
    #[serde(skip)]
    pub survival_rates: Vec<f64>,
    #[serde(skip)]
    pub trial_rmst: Vec<f64>,
    #[serde(skip)]
    pub all_goals_km: KaplanMeier,
    #[serde(skip)]
    pub lifetime_km: KaplanMeier,
}

impl ArmStats {
    fn of<'a>(
        label: String,
        conditions: Vec<String>,
        trials: impl Iterator<Item = &'a TrialData>,
    ) -> ArmStats {
        let trials: Vec<&TrialData> = trials.collect();
        let metrics: Vec<TrialMetrics> = trials.iter().map(|t| t.metrics()).collect();
        let survival_rates: Vec<f64> = metrics.iter().map(|m| m.survival_rate).collect();
        let trial_rmst: Vec<f64> = metrics.iter().map(|m| m.all_goals_rmst).collect();
        let all_goals: Vec<Observation> = trials
            .iter()
            .flat_map(|t| t.all_goals_observations())
            .collect();
        let lifetimes: Vec<Observation> = trials
            .iter()
            .flat_map(|t| t.lifetime_observations())
            .collect();
        let all_goals_km = KaplanMeier::estimate(&all_goals);
        let lifetime_km = KaplanMeier::estimate(&lifetimes);
        let tau = trials.iter().map(|t| t.summary.steps).max().unwrap_or(0) as f64;
        let robots: usize = trials.iter().map(|t| t.summary.robots).sum();
        let per_robot = |f: &dyn Fn(&TrialMetrics) -> f64| {
            if robots == 0 {
                return 0.0;
            }
            trials
                .iter()
                .zip(&metrics)
                .map(|(t, m)| f(m) * t.summary.robots as f64)
                .sum::<f64>()
                / robots as f64
        };
        ArmStats {
            label,
            conditions,
            trials: trials.len(),
            survival: mean_ci(&survival_rates, LEVEL),
            survivors: trials.iter().map(|t| t.summary.survivors).sum(),
            robots,
            all_goals_found: trials.iter().map(|t| t.summary.all_goals_discovered).sum(),
            all_goals_median: all_goals_km.median(),
            all_goals_rmst: all_goals_km.restricted_mean(tau),
            all_goals_trial_rmst: mean_ci(&trial_rmst, LEVEL),
            lifetime_median: lifetime_km.median(),
            mean_imitation_ticks: per_robot(&|m| m.mean_imitation_ticks),
            mean_place_cells: per_robot(&|m| m.mean_place_cells),
            mean_transition_cells: per_robot(&|m| m.mean_transition_cells),
            mean_collisions: per_robot(&|m| m.mean_collisions),
            mean_avoidance_turns: per_robot(&|m| m.mean_avoidance_turns),
            collisions_per_kilotick: per_kilotick(&trials, &|r| r.collisions),
            avoidance_turns_per_kilotick: per_kilotick(&trials, &|r| r.avoidance_turns),
            discovery: Discovery::of(trials.iter().copied()),
            reactive_beside_leaders: ReactiveDiscovery::of(&trials),
            survival_rates,
            trial_rmst,
            all_goals_km,
            lifetime_km,
        }
    }
}

/// Section VI in simulation: the reactive robots' times to find their first goal and every goal
/// type, in trials with leaders. A robot that died or reached the end first is censored there
/// (Kaplan-Meier, robots pooled: one reactive robot per trial in `scenarios/leaders.toml`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ReactiveDiscovery {
    pub robots: usize,
    pub found_all: usize,
    /// Kaplan-Meier median time to every goal type, and its 95 % interval (Brookmeyer-Crowley).
    pub all_goals_median: Option<f64>,
    pub all_goals_median_ci: (Option<f64>, Option<f64>),
    /// Kaplan-Meier quartiles (25 %, 75 %) of the time to every goal type.
    pub all_goals_quartiles: (Option<f64>, Option<f64>),
    /// Kaplan-Meier median time to the first goal found (any type).
    pub first_goal_median: Option<f64>,
    /// Mean time to every goal type over the robots that found them all (uncensored, selected
    /// by the outcome), with its t-interval.
    pub found_all_mean: Option<MeanCi>,
    #[serde(skip)]
    pub all_goals_km: KaplanMeier,
}

impl ReactiveDiscovery {
    fn of(trials: &[&TrialData]) -> Option<ReactiveDiscovery> {
        let has_leaders =
            |t: &TrialData| t.summary.robots_detail.iter().any(|r| r.kind == "leader");
        let mut all = Vec::new();
        let mut first = Vec::new();
        let mut found = Vec::new();
        for t in trials.iter().filter(|t| has_leaders(t)) {
            let end = t.summary.steps;
            for r in t
                .summary
                .robots_detail
                .iter()
                .filter(|r| r.kind == "reactive")
            {
                let censor = r.died_at.unwrap_or(end) as f64;
                let at = |time: Option<u64>| match time {
                    Some(t) => Observation {
                        time: t as f64,
                        event: true,
                    },
                    None => Observation {
                        time: censor,
                        event: false,
                    },
                };
                all.push(at(r.all_goals_at));
                first.push(at(r.discovered_at.iter().flatten().min().copied()));
                found.extend(r.all_goals_at.map(|t| t as f64));
            }
        }
        if all.is_empty() {
            return None;
        }
        let all_goals_km = KaplanMeier::estimate(&all);
        Some(ReactiveDiscovery {
            robots: all.len(),
            found_all: found.len(),
            all_goals_median: all_goals_km.median(),
            all_goals_median_ci: all_goals_km.median_ci(LEVEL),
            all_goals_quartiles: (
                all_goals_km.quantile_time(0.25),
                all_goals_km.quantile_time(0.75),
            ),
            first_goal_median: KaplanMeier::estimate(&first).median(),
            found_all_mean: mean_ci(&found, LEVEL),
            all_goals_km,
        })
    }
}

/// A per-robot count summed over `trials`, per 1000 ticks lived by their robots (0 if none lived).
fn per_kilotick(trials: &[&TrialData], count: &dyn Fn(&RobotDetail) -> u64) -> f64 {
    let (mut total, mut lived) = (0u64, 0u64);
    for t in trials {
        for r in &t.summary.robots_detail {
            total += count(r);
            lived += t.alive_ticks(r);
        }
    }
    if lived == 0 {
        0.0
    } else {
        1000.0 * total as f64 / lived as f64
    }
}

/// A treatment arm against the control arm.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Comparison {
    pub control: String,
    pub treatment: String,
    /// Treatment minus control, per-trial survival rates (fractions), Welch's 95 % CI.
    pub survival_diff: Option<Difference>,
    /// Mann-Whitney U on per-trial survival rates (U of the treatment).
    pub survival_test: Option<MannWhitney>,
    /// Fisher's exact test on the pooled robot counts (survived / died, control vs treatment).
    pub survival_fisher_pooled: Fisher,
    /// Treatment minus control, per-trial restricted mean time to all goals (ticks).
    pub all_goals_rmst_diff: Option<Difference>,
    pub all_goals_rmst_test: Option<MannWhitney>,
}

impl Comparison {
    fn of(control: &ArmStats, treatment: &ArmStats) -> Comparison {
        let died = |a: &ArmStats| (a.robots - a.survivors) as u64;
        Comparison {
            control: control.label.clone(),
            treatment: treatment.label.clone(),
            survival_diff: welch_difference(
                &control.survival_rates,
                &treatment.survival_rates,
                LEVEL,
            ),
            survival_test: mann_whitney(&control.survival_rates, &treatment.survival_rates),
            survival_fisher_pooled: fisher_exact(
                treatment.survivors as u64,
                died(treatment),
                control.survivors as u64,
                died(control),
            ),
            all_goals_rmst_diff: welch_difference(
                &control.trial_rmst,
                &treatment.trial_rmst,
                LEVEL,
            ),
            all_goals_rmst_test: mann_whitney(&control.trial_rmst, &treatment.trial_rmst),
        }
    }
}

/// One cell of the design: its arms and their comparisons with the first (control) arm.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CellStats {
    pub id: String,
    pub label: String,
    /// The one-at-a-time factor this cell varies, `None` for the baseline.
    pub variant: Option<String>,
    pub arms: Vec<ArmStats>,
    pub comparisons: Vec<Comparison>,
}

/// A line of the sensitivity table: one cell's treatment against its control.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SensitivityRow {
    pub cell: String,
    pub label: String,
    pub control_survival: Option<f64>,
    pub treatment_survival: Option<f64>,
    pub diff: Option<Difference>,
    pub p: Option<f64>,
    /// Holm-adjusted over the rows of the table.
    pub p_holm: Option<f64>,
    pub cliffs_delta: Option<f64>,
    pub rmst_diff: Option<f64>,
    pub rmst_p: Option<f64>,
    /// `helps`, `hurts` or `no detectable effect` (Holm-adjusted p < 0.05).
    pub verdict: String,
}

/// Everything the report says.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Analysis {
    pub schema: String,
    pub sweep: String,
    pub source: String,
    pub base: String,
    pub steps: u64,
    pub trials_per_condition: u64,
    pub trials_expected: usize,
    pub trials_found: usize,
    pub missing: Vec<String>,
    pub engines: Vec<String>,
    pub contrast: Option<String>,
    /// The baseline cells pooled (the paper pools its populations).
    pub headline: Option<CellStats>,
    pub cells: Vec<CellStats>,
    /// Every condition alone.
    pub conditions: Vec<ArmStats>,
    pub sensitivity: Vec<SensitivityRow>,
}

impl Analysis {
    /// Computes the whole analysis of a sweep's data.
    pub fn of(data: &SweepData) -> Analysis {
        let plan = &data.plan;
        let cells: Vec<CellStats> = plan
            .cells
            .iter()
            .map(|cell| {
                let arms: Vec<ArmStats> = cell
                    .arms
                    .iter()
                    .map(|id| {
                        let ids = vec![id.clone()];
                        ArmStats::of(data.arm_label(id), ids.clone(), data.trials_of(&ids))
                    })
                    .collect();
                let comparisons = compare_arms(&arms);
                CellStats {
                    id: cell.id.clone(),
                    label: SweepData::cell_label(cell),
                    variant: cell
                        .variant
                        .as_ref()
                        .map(|v| override_label(std::slice::from_ref(v))),
                    arms,
                    comparisons,
                }
            })
            .collect();
        let baseline: Vec<&Cell> = plan.cells.iter().filter(|c| c.variant.is_none()).collect();
        let headline = (plan.contrast.is_some() && !baseline.is_empty()).then(|| {
            let n_arms = baseline.iter().map(|c| c.arms.len()).max().unwrap_or(0);
            let arms: Vec<ArmStats> = (0..n_arms)
                .map(|a| {
                    let ids: Vec<String> = baseline
                        .iter()
                        .filter_map(|c| c.arms.get(a).cloned())
                        .collect();
                    let label = ids.first().map(|id| data.arm_label(id)).unwrap_or_default();
                    ArmStats::of(label, ids.clone(), data.trials_of(&ids))
                })
                .collect();
            let pooled: Vec<String> = baseline.iter().map(|c| SweepData::cell_label(c)).collect();
            CellStats {
                id: "pooled".into(),
                label: format!("pooled over {}", pooled.join("; ")),
                variant: None,
                comparisons: compare_arms(&arms),
                arms,
            }
        });
        let conditions: Vec<ArmStats> = plan
            .conditions
            .iter()
            .map(|c| {
                let ids = vec![c.id.clone()];
                ArmStats::of(c.id.clone(), ids.clone(), data.trials_of(&ids))
            })
            .collect();
        let sensitivity = if plan.cells.iter().any(|c| c.variant.is_some()) {
            sensitivity_rows(&cells)
        } else {
            Vec::new()
        };
        let mut engines: Vec<String> = data
            .trials
            .iter()
            .map(|t| t.summary.engine.clone())
            .collect();
        engines.sort();
        engines.dedup();
        Analysis {
            schema: REPORT_SCHEMA.into(),
            sweep: plan.name.clone(),
            source: plan.source.clone(),
            base: plan.base.clone(),
            steps: plan.steps,
            trials_per_condition: plan.trials,
            trials_expected: plan.trials().len(),
            trials_found: data.trials.len(),
            missing: data
                .missing
                .iter()
                .map(|(c, k)| format!("{c}/trial-{k}"))
                .collect(),
            engines,
            contrast: plan.contrast.as_ref().map(|c| c.key.clone()),
            headline,
            cells,
            conditions,
            sensitivity,
        }
    }
}

fn compare_arms(arms: &[ArmStats]) -> Vec<Comparison> {
    match arms.split_first() {
        Some((control, rest)) if control.trials > 0 => rest
            .iter()
            .filter(|t| t.trials > 0)
            .map(|t| Comparison::of(control, t))
            .collect(),
        _ => Vec::new(),
    }
}

fn sensitivity_rows(cells: &[CellStats]) -> Vec<SensitivityRow> {
    let mut rows: Vec<SensitivityRow> = cells
        .iter()
        .flat_map(|cell| {
            cell.comparisons.iter().map(move |c| {
                let arm = |label: &str| cell.arms.iter().find(|a| a.label == label);
                SensitivityRow {
                    cell: cell.id.clone(),
                    label: cell.label.clone(),
                    control_survival: arm(&c.control).and_then(|a| a.survival).map(|m| m.mean),
                    treatment_survival: arm(&c.treatment).and_then(|a| a.survival).map(|m| m.mean),
                    diff: c.survival_diff,
                    p: c.survival_test.map(|t| t.p),
                    p_holm: None,
                    cliffs_delta: c.survival_test.map(|t| t.cliffs_delta),
                    rmst_diff: c.all_goals_rmst_diff.map(|d| d.diff),
                    rmst_p: c.all_goals_rmst_test.map(|t| t.p),
                    verdict: String::new(),
                }
            })
        })
        .collect();
    let ps: Vec<f64> = rows.iter().map(|r| r.p.unwrap_or(1.0)).collect();
    for (row, adj) in rows.iter_mut().zip(holm(&ps)) {
        row.p_holm = row.p.map(|_| adj);
        let diff = row.diff.map_or(0.0, |d| d.diff);
        row.verdict = match row.p_holm {
            Some(p) if p < ALPHA && diff > 0.0 => "helps",
            Some(p) if p < ALPHA && diff < 0.0 => "hurts",
            _ => "no detectable effect",
        }
        .to_string();
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::readers::RunDir;
    use crate::run_dir::{Summary, Timing, SUMMARY_SCHEMA};

    fn robot(id: u32, fate: &str, died_at: Option<u64>, all_goals_at: Option<u64>) -> RobotDetail {
        RobotDetail {
            id,
            kind: "cognitive".into(),
            fate: fate.into(),
            died_at,
            discovered_at: vec![all_goals_at; 2],
            all_goals_at,
            place_cells: 10 * (id + 1),
            transition_cells: 20,
            imitation_ticks: u64::from(id) * 100,
            imitated_ticks: 0,
            collisions: u64::from(id),
            avoidance_turns: 2 * u64::from(id),
            restarts: 0,
        }
    }

    fn trial(robots: Vec<RobotDetail>) -> TrialData {
        let survivors = robots.iter().filter(|r| r.fate == "survived").count();
        TrialData {
            condition: 0,
            trial: 0,
            run: RunDir::new(""),
            summary: Summary {
                schema: SUMMARY_SCHEMA.into(),
                scenario: "t".into(),
                engine: "inproc".into(),
                seed: 1,
                trial: 0,
                robots: robots.len(),
                steps: 1000,
                imitation: true,
                goal_types: 2,
                complete: true,
                survivors,
                starved: robots.iter().filter(|r| r.fate == "starved").count(),
                crashed: robots.iter().filter(|r| r.fate == "crashed").count(),
                survival_rate: survivors as f64 / robots.len() as f64,
                all_goals_discovered: robots.iter().filter(|r| r.all_goals_at.is_some()).count(),
                mean_all_goals_at: None,
                median_all_goals_at: None,
                robots_detail: robots,
                faults: Default::default(),
                timing: Timing {
                    wall_seconds: 0.0,
                    ticks_per_second: 0.0,
                    startup_seconds: 0.0,
                    steady_ticks_per_second: 0.0,
                },
            },
        }
    }

    #[test]
    fn robots_are_censored_at_death_or_end_not_dropped() {
        let t = trial(vec![
            robot(0, "survived", None, Some(300)),
            robot(1, "starved", Some(600), None),
            robot(2, "survived", None, None),
            robot(3, "crashed", Some(200), None),
            robot(4, "starved", Some(800), Some(500)),
        ]);
        let goals = t.all_goals_observations();
        let at = |time: f64, event: bool| Observation { time, event };
        assert_eq!(
            goals,
            vec![
                at(300.0, true),
                at(600.0, false),
                at(1000.0, false),
                at(200.0, false),
                at(500.0, true)
            ]
        );
        let life = t.lifetime_observations();
        assert_eq!(
            life,
            vec![
                at(1000.0, false),
                at(600.0, true),
                at(1000.0, false),
                at(200.0, false),
                at(800.0, true)
            ]
        );
        // By hand: at risk 5; censored at 200 -> 4; event at 300 -> S = 3/4; event at 500 ->
        // S = 3/4 * 2/3 = 1/2 (median 500); censored at 600 and 1000.
        // Restricted mean to 1000: 300 + 0.75 * 200 + 0.5 * 500 = 700.
        let m = t.metrics();
        assert_eq!(m.all_goals_km_median, Some(500.0));
        assert!((m.all_goals_rmst - 700.0).abs() < 1e-9);
        assert!((m.survival_rate - 0.4).abs() < 1e-12);
        assert!((m.mean_imitation_ticks - 200.0).abs() < 1e-12);
        // Crowding: robot i has i collisions and 2i avoidance turns; the five lived
        // 1000 + 600 + 1000 + 200 + 800 = 3600 ticks.
        assert!((m.mean_collisions - 2.0).abs() < 1e-12);
        assert!((m.mean_alive_ticks - 720.0).abs() < 1e-12);
        let arm = ArmStats::of("one".into(), vec![], std::iter::once(&t));
        assert!((arm.collisions_per_kilotick - 10_000.0 / 3600.0).abs() < 1e-9);
        assert!((arm.avoidance_turns_per_kilotick - 20_000.0 / 3600.0).abs() < 1e-9);
    }

    #[test]
    fn comparisons_count_pooled_robots_and_trials() {
        let a = ArmStats::of(
            "off".into(),
            vec![],
            [
                trial(vec![
                    robot(0, "starved", Some(9), None),
                    robot(1, "survived", None, None),
                ]),
                trial(vec![
                    robot(0, "starved", Some(9), None),
                    robot(1, "starved", Some(9), None),
                ]),
            ]
            .iter(),
        );
        let b = ArmStats::of(
            "on".into(),
            vec![],
            [
                trial(vec![
                    robot(0, "survived", None, None),
                    robot(1, "survived", None, None),
                ]),
                trial(vec![
                    robot(0, "survived", None, None),
                    robot(1, "starved", Some(9), None),
                ]),
            ]
            .iter(),
        );
        assert_eq!((a.trials, a.survivors, a.robots), (2, 1, 4));
        assert_eq!(a.survival_rates, vec![0.5, 0.0]);
        let c = Comparison::of(&a, &b);
        assert!((c.survival_diff.unwrap().diff - 0.5).abs() < 1e-12);
        let t = c.survival_test.unwrap();
        // Trials on {1, 0.5} against off {0.5, 0}: U = 3.5 of 4.
        assert_eq!(t.u, 3.5);
        // Fisher on [[3, 1], [1, 3]]: the tea-tasting table.
        assert!((c.survival_fisher_pooled.p - 34.0 / 70.0).abs() < 1e-12);
    }

    #[test]
    fn discovery_quantiles_and_shares_by_the_papers_ticks() {
        let r = |id: u32, fate: &str, died_at: Option<u64>, found: [Option<u64>; 2]| {
            let mut d = robot(id, fate, died_at, None);
            d.discovered_at = found.to_vec();
            d.all_goals_at = match found {
                [Some(a), Some(b)] => Some(a.max(b)),
                _ => None,
            };
            d
        };
        let mut t = trial(vec![
            r(0, "survived", None, [Some(100), Some(400)]),
            r(1, "starved", Some(600), [Some(200), None]),
            r(2, "survived", None, [Some(300), Some(1500)]),
            r(3, "crashed", Some(50), [None, None]),
            r(4, "survived", None, [Some(700), Some(600)]),
            r(5, "survived", None, [None, Some(1000)]),
        ]);
        t.summary.steps = 2000;
        let d = Discovery::of([&t]);
        let ticks = |f: &[QuantileTicks]| f.iter().map(|q| q.ticks).collect::<Vec<_>>();
        let shares = |f: &DiscoveryFigures| {
            f.found_all_by
                .iter()
                .map(|s| (s.tick, s.found, s.share))
                .collect::<Vec<_>>()
        };
        // All goals, by hand: censored 50 (at risk 6 -> 5); event 400: S = 4/5; censored 600;
        // event 700 (at risk 3): S = 8/15; event 1500 (at risk 2): S = 4/15; censored 2000.
        // 10 %: first S <= 0.9 -> 400; 25 %: S <= 0.75 -> 700; 50 %: S <= 0.5 -> 1500.
        let a = &d.all_robots;
        assert_eq!(a.robots, 6);
        assert_eq!(
            ticks(&a.all_goals),
            vec![Some(400.0), Some(700.0), Some(1500.0)]
        );
        // By 505 only robot 0 (400); by 1683 robots 0, 2 and 4; the dead count as not found.
        assert_eq!(shares(a), vec![(505, 1, 1.0 / 6.0), (1683, 3, 0.5)]);
        // Type 1: censored 50; events 100, 200, 300, 700: S = 0.8, 0.6, 0.4, 0.2.
        assert_eq!(a.first_discovery[0].goal_type, 1);
        assert_eq!(a.first_discovery[0].found, 4);
        assert_eq!(
            ticks(&a.first_discovery[0].quantiles),
            vec![Some(100.0), Some(200.0), Some(300.0)]
        );
        // Type 2: censored 50; event 400 (5 at risk): 0.8; at 600 an event and a censoring
        // (event first, 4 at risk): 0.6; event 1000 (2 at risk): 0.3; event 1500: 0.
        assert_eq!(a.first_discovery[1].found, 4);
        assert_eq!(
            ticks(&a.first_discovery[1].quantiles),
            vec![Some(400.0), Some(600.0), Some(1000.0)]
        );
        // Among the three that found both (400, 700, 1500): nothing censored.
        let f = &d.found_all;
        assert_eq!(f.robots, 3);
        assert_eq!(
            ticks(&f.all_goals),
            vec![Some(400.0), Some(400.0), Some(700.0)]
        );
        assert_eq!(shares(f), vec![(505, 1, 1.0 / 3.0), (1683, 3, 1.0)]);
        assert_eq!(
            ticks(&f.first_discovery[0].quantiles),
            vec![Some(100.0), Some(100.0), Some(300.0)]
        );
        assert_eq!(
            ticks(&f.first_discovery[1].quantiles),
            vec![Some(400.0), Some(400.0), Some(600.0)]
        );
        // A quantile no robot reaches is None, not a number.
        let none = Discovery::of([&trial(vec![robot(0, "starved", Some(9), None)])]);
        assert_eq!(ticks(&none.all_robots.all_goals), vec![None, None, None]);
        assert_eq!(none.found_all.robots, 0);
        assert_eq!(shares(&none.found_all), vec![(505, 0, 0.0), (1683, 0, 0.0)]);
    }
}
