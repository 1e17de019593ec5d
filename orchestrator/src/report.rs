//! `cogswarm report DIR`: the statistics of a sweep, from its files alone.
//!
//! It reads `DIR/sweep.json` and every complete `DIR/trials/<condition>/trial-<k>/`, and writes
//! `DIR/trials.csv` (a row per trial), `DIR/robots.csv` (a row per robot per trial),
//! `DIR/report.json` (every number of the report), `DIR/report.md` (the paper's numbers and
//! ours side by side), `DIR/figures/*.svg|png` and `DIR/replay.html`.
//!
//! The unit of analysis is the trial: robots of one trial share a world and follow one another,
//! so they are not independent. Survival is compared on per-trial survival rates (Mann-Whitney U,
//! Cliff's delta, Welch's interval for the difference); Fisher's exact test on the robots' pooled
//! counts is given as well, labelled as pooled (it treats robots as independent). The time to
//! discover all goal types is a censored outcome: a robot that died or reached the end without
//! finding every type is censored at its death or at the end (Kaplan-Meier); per trial it is
//! summarised by its restricted mean up to the trial's length, compared between trials.
//!
//! Nothing here depends on the clock or on the order the trials ran in: the same trials give the
//! same files, byte for byte.

use cogswarm_analysis::readers::{read_plan, ReadError, RunDir};
use cogswarm_analysis::run_dir::{write_atomic, Summary};
use cogswarm_analysis::stats::{
    holm, mann_whitney, mean_ci, welch_difference, Difference, Fisher, KaplanMeier, MannWhitney,
    MeanCi, Observation,
};
use cogswarm_analysis::sweep_dir::{override_label, show_value, trial_dir, Cell, SweepPlan};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Version tag of `report.json`.
pub const REPORT_SCHEMA: &str = "cogswarm.report/1";
/// The paper's survival without and with imitation (section V.A, populations pooled), percent.
pub const PAPER_SURVIVAL: (f64, f64) = (45.66, 60.64);
/// The paper's time to discover all goals without and with imitation (section V.B, one example
/// robot each), ticks.
pub const PAPER_DISCOVERY: (f64, f64) = (1683.0, 505.0);
/// Confidence level of every interval.
pub const LEVEL: f64 = 0.95;
/// Significance level of the verdicts.
pub const ALPHA: f64 = 0.05;

/// A report that cannot be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    ReadDir(#[from] ReadError),
    #[error("{path}: {reason}")]
    Read { path: String, reason: String },
    #[error("{path}: cannot write: {source}")]
    Write {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{0}: no complete trial to report on")]
    Empty(String),
    #[error("figure {name}: {reason}")]
    Figure { name: String, reason: String },
}

/// One complete trial as read from its directory.
#[derive(Clone, Debug)]
pub struct TrialData {
    /// Index of its condition in the plan.
    pub condition: usize,
    pub trial: u64,
    pub dir: PathBuf,
    pub summary: Summary,
}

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
        let mean =
            |f: &dyn Fn(&crate::RobotDetail) -> f64| s.robots_detail.iter().map(f).sum::<f64>() / n;
        TrialMetrics {
            survival_rate: s.survival_rate,
            all_goals_km_median: km.median(),
            all_goals_rmst: km.restricted_mean(s.steps as f64),
            mean_imitation_ticks: mean(&|r| r.imitation_ticks as f64),
            mean_place_cells: mean(&|r| f64::from(r.place_cells)),
            mean_transition_cells: mean(&|r| f64::from(r.transition_cells)),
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
}

/// A sweep's plan and the trials found in its directory.
#[derive(Clone, Debug)]
pub struct SweepData {
    pub dir: PathBuf,
    pub plan: SweepPlan,
    /// In the plan's order: condition by condition, trial by trial.
    pub trials: Vec<TrialData>,
    /// Planned trials not (or not completely) there.
    pub missing: Vec<(String, u64)>,
}

impl SweepData {
    /// Reads the plan and every complete trial of `dir`.
    pub fn load(dir: &Path) -> Result<SweepData, ReportError> {
        let plan = read_plan(dir)?;
        let mut trials = Vec::new();
        let mut missing = Vec::new();
        for (c, k) in plan.trials() {
            let id = &plan.conditions[c].id;
            let path = trial_dir(dir, id, k);
            match RunDir::new(&path).complete_summary()? {
                Some(summary) => trials.push(TrialData {
                    condition: c,
                    trial: k,
                    dir: path,
                    summary,
                }),
                None => missing.push((id.clone(), k)),
            }
        }
        if trials.is_empty() {
            return Err(ReportError::Empty(dir.display().to_string()));
        }
        Ok(SweepData {
            dir: dir.to_path_buf(),
            plan,
            trials,
            missing,
        })
    }

    /// The trials of the conditions named.
    pub fn trials_of<'a>(
        &'a self,
        conditions: &'a [String],
    ) -> impl Iterator<Item = &'a TrialData> {
        self.trials
            .iter()
            .filter(move |t| conditions.contains(&self.plan.conditions[t.condition].id))
    }

    /// A trial of a condition, if present.
    pub fn trial(&self, condition: &str, k: u64) -> Option<&TrialData> {
        self.trials
            .iter()
            .find(|t| self.plan.conditions[t.condition].id == condition && t.trial == k)
    }

    /// How an arm (a condition) is named in tables: the contrast's value (`off`/`on` for a
    /// boolean), or the condition id without a contrast.
    pub fn arm_label(&self, condition: &str) -> String {
        let Some(contrast) = &self.plan.contrast else {
            return condition.to_string();
        };
        let value = self
            .plan
            .condition(condition)
            .and_then(|c| c.overrides.iter().find(|(k, _)| k == &contrast.key))
            .map(|(_, v)| v.clone());
        match value {
            Some(toml::Value::Boolean(b)) => if b { "on" } else { "off" }.to_string(),
            Some(v) => show_value(&v),
            None => "base".into(),
        }
    }

    /// A readable label of a cell.
    pub fn cell_label(cell: &Cell) -> String {
        let mut all = cell.crossed.clone();
        all.extend(cell.variant.clone());
        override_label(&all)
    }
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
            survival_rates,
            trial_rmst,
            all_goals_km,
            lifetime_km,
        }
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
            survival_fisher_pooled: cogswarm_analysis::stats::fisher_exact(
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

/// What `cogswarm report` wrote.
#[derive(Clone, Debug)]
pub struct ReportOutcome {
    pub analysis: Analysis,
    pub files: Vec<PathBuf>,
}

/// Which replays the report writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum)]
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

/// Reads a sweep directory and writes every report file into it.
pub fn write_report(dir: &Path, options: &ReportOptions) -> Result<ReportOutcome, ReportError> {
    let data = SweepData::load(dir)?;
    let analysis = Analysis::of(&data);
    let mut files = Vec::new();
    let mut put = |name: &str, bytes: &[u8]| -> Result<(), ReportError> {
        let path = dir.join(name);
        write_atomic(&path, bytes).map_err(|source| ReportError::Write {
            path: path.display().to_string(),
            source,
        })?;
        files.push(path);
        Ok(())
    };
    put("trials.csv", trials_csv(&data).as_bytes())?;
    put("robots.csv", robots_csv(&data).as_bytes())?;
    let json = serde_json::to_vec_pretty(&analysis).expect("analyses serialise");
    put("report.json", &json)?;
    let figures = crate::figures::draw_all(&data, &analysis, &dir.join("figures"))?;
    put(
        "report.md",
        report_md(&data, &analysis, &figures).as_bytes(),
    )?;
    files.extend(figures.iter().flat_map(|f| [f.svg.clone(), f.png.clone()]));
    if options.replays != Replays::None {
        if let Some(trial) = showcase_trial(&data, true) {
            let path = dir.join("replay.html");
            crate::replay::write_replay(&trial.dir, &path)?;
            files.push(path);
        }
    }
    if options.replays == Replays::All {
        for c in &data.plan.conditions {
            let k = data.plan.detail_trials.first().copied().unwrap_or(0);
            if let Some(t) = data.trial(&c.id, k) {
                if t.dir.join("trajectories.csv").exists() {
                    let path = dir.join("replays").join(format!("{}.html", c.id));
                    crate::replay::write_replay(&t.dir, &path)?;
                    files.push(path);
                }
            }
        }
    }
    Ok(ReportOutcome { analysis, files })
}

/// The cell shown in the map and trajectory figures: the baseline cell with the most robots.
pub fn showcase_cell(data: &SweepData) -> Option<&Cell> {
    let plan = &data.plan;
    plan.cells
        .iter()
        .filter(|c| c.variant.is_none())
        .max_by_key(|c| {
            c.arms
                .iter()
                .filter_map(|id| plan.condition(id))
                .map(|c| c.robots)
                .max()
                .unwrap_or(0)
        })
        .or_else(|| plan.cells.first())
}

/// The detailed trial (maps and trajectories) of the showcase cell's treatment arm (`treated`)
/// or control arm.
pub fn showcase_trial(data: &SweepData, treated: bool) -> Option<&TrialData> {
    let cell = showcase_cell(data)?;
    let id = if treated {
        cell.arms.last()?
    } else {
        cell.arms.first()?
    };
    data.plan
        .detail_trials
        .iter()
        .filter_map(|&k| data.trial(id, k))
        .find(|t| t.dir.join("trajectories.csv").exists() || t.dir.join("maps").exists())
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
         mean_transition_cells\n",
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
            ",{},{},{},{},{},{},{},{},{},{},{},{}",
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
            m.mean_transition_cells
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
        ",all_goals_at,place_cells,transition_cells,imitation_ticks,lifetime,lifetime_event,\
         all_goals_time,all_goals_event\n",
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
                ",{},{},{},{},{},{},{},{}",
                opt(r.all_goals_at),
                r.place_cells,
                r.transition_cells,
                r.imitation_ticks,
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
                    cogswarm_analysis::stats::PMethod::Exact => "exact",
                    cogswarm_analysis::stats::PMethod::Normal => "normal approx.",
                }
            ),
            format!("{:+.3}", t.cliffs_delta),
        ),
        None => ("n/a".into(), "n/a".into(), "n/a".into()),
    }
}

/// The markdown report.
pub fn report_md(data: &SweepData, a: &Analysis, figures: &[crate::figures::FigureFile]) -> String {
    let mut md = String::new();
    let plan = &data.plan;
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

    if let Some(h) = &a.headline {
        let _ = writeln!(md, "## The paper and this reproduction\n");
        let _ = writeln!(md, "Populations {}.\n", h.label);
        let (off, on) = (h.arms.first(), h.arms.last());
        let surv = |arm: Option<&ArmStats>| {
            arm.and_then(|x| {
                x.survival
                    .map(|m| format!("{} {}", pct(m.mean), pct_ci(&m)))
            })
            .unwrap_or_else(|| "n/a".into())
        };
        let disc = |arm: Option<&ArmStats>| {
            arm.map(|x| {
                format!(
                    "KM median {} ticks (robots pooled); restricted mean {:.0} ticks (mean of trials)",
                    fmt_ticks(x.all_goals_median),
                    x.all_goals_trial_rmst.map_or(x.all_goals_rmst, |m| m.mean)
                )
            })
            .unwrap_or_else(|| "n/a".into())
        };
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
            surv(off),
            surv(on)
        );
        let pooled = |arm: Option<&ArmStats>| {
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
        };
        let _ = writeln!(
            md,
            "| survival (robots pooled) | | | {} | {} |",
            pooled(off),
            pooled(on)
        );
        let _ = writeln!(
            md,
            "| time to discover all goal types | {:.0} ticks (one robot) | {:.0} ticks (one robot) | {} | {} |",
            PAPER_DISCOVERY.0,
            PAPER_DISCOVERY.1,
            disc(off),
            disc(on)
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
        if let Some(c) = h.comparisons.first() {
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
    }

    if plan.contrast.is_some() {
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

    if !a.sensitivity.is_empty() {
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

    if !figures.is_empty() {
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
    let _ = writeln!(
        md,
        "Files: `trials.csv` (a row per trial), `robots.csv` (a row per robot per trial, with the \
         censored durations), `report.json` (every number above), `replay.html` (one trial to \
         watch in a browser)."
    );
    md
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

#[cfg(test)]
mod tests {
    use super::*;
    use cogswarm_analysis::run_dir::{RobotDetail, Timing, SUMMARY_SCHEMA};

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
            restarts: 0,
        }
    }

    fn trial(robots: Vec<RobotDetail>) -> TrialData {
        let survivors = robots.iter().filter(|r| r.fate == "survived").count();
        TrialData {
            condition: 0,
            trial: 0,
            dir: PathBuf::new(),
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
}
