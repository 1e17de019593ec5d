//! The report's figures, each drawn from the sweep's files and written as SVG and PNG with
//! plotters.
//!
//! Text needs a font to be measured (both backends) and rasterised (PNG). Plotters' `ttf`
//! feature asks the system for fonts through fontconfig and FreeType, which a bare machine lacks;
//! its `ab_glyph` feature takes a font the program registers instead, so cogswarm embeds Ubuntu
//! Light from the `epaint_default_fonts` crate (egui's default fonts, Ubuntu Font Licence) and
//! renders the same text everywhere with no system font at all.

use crate::readers::{ReadError, SweepData, TrialData};
use crate::run_dir::{write_file, TrajectoryPoint, WriteError};
use crate::stats::KaplanMeier;
use crate::sweep_dir::{show_value, Cell, IMITATION_KEY};
use crate::sweep_stats::{Analysis, ArmStats, CellStats, PAPER_SURVIVAL};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use proto::Scenario;
use robot_agent::propagation::{dijkstra, DijkstraScratch};
use robot_agent::transitions::{TransitionGraph, TransitionRates};
use robot_agent::CognitiveMapDump;
use std::error::Error;
use std::path::{Path, PathBuf};

/// A figure that cannot be drawn.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error("figure {name}: {reason}")]
    Draw { name: String, reason: String },
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// A figure written by the report.
#[derive(Clone, Debug, PartialEq)]
pub struct FigureFile {
    pub name: String,
    pub title: String,
    pub caption: String,
    pub svg: PathBuf,
    pub png: PathBuf,
}

type DrawResult = Result<(), Box<dyn Error>>;

/// Something drawable on any plotters backend.
trait Figure {
    fn size(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static;
}

const FONT: &str = "sans-serif";

fn ensure_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        if plotters::style::register_font(
            FONT,
            FontStyle::Normal,
            epaint_default_fonts::UBUNTU_LIGHT,
        )
        .is_err()
        {
            tracing::error!("the embedded font could not be registered; figures will lack text");
        }
    });
}

/// Draws `figure` as `dir/name.svg` and `dir/name.png`.
fn render(
    figure: &impl Figure,
    dir: &Path,
    name: &str,
    title: &str,
    caption: String,
) -> Result<FigureFile, FigureError> {
    ensure_font();
    let fail = |reason: String| FigureError::Draw {
        name: name.to_string(),
        reason,
    };
    let (w, h) = figure.size();
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        figure.draw(&root).map_err(|e| fail(e.to_string()))?;
        root.present().map_err(|e| fail(e.to_string()))?;
    }
    let mut rgb = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        figure.draw(&root).map_err(|e| fail(e.to_string()))?;
        root.present().map_err(|e| fail(e.to_string()))?;
    }
    let png = encode_png(&rgb, w, h).map_err(|e| fail(e.to_string()))?;
    let svg_path = dir.join(format!("{name}.svg"));
    let png_path = dir.join(format!("{name}.png"));
    for (path, bytes) in [(&svg_path, svg.as_bytes()), (&png_path, png.as_slice())] {
        write_file(path, bytes)?;
    }
    Ok(FigureFile {
        name: name.to_string(),
        title: title.to_string(),
        caption,
        svg: svg_path,
        png: png_path,
    })
}

fn encode_png(rgb: &[u8], w: u32, h: u32) -> Result<Vec<u8>, png::EncodingError> {
    let mut out = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut out, w, h);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header()?;
        writer.write_image_data(rgb)?;
    }
    Ok(out)
}

// Colours.
const CONTROL: RGBColor = RGBColor(96, 96, 96);
const TREATMENT: RGBColor = RGBColor(230, 110, 0);
const SERIES: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(214, 39, 40),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
    RGBColor(188, 189, 34),
];
const GOALS: [RGBColor; 6] = [
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(188, 189, 34),
    RGBColor(148, 103, 189),
    RGBColor(23, 190, 207),
];
const MODES: [RGBColor; 3] = [
    RGBColor(150, 150, 150),
    RGBColor(31, 119, 180),
    RGBColor(230, 110, 0),
];

fn arm_colour(index: usize, arms: usize) -> RGBColor {
    if arms <= 1 || index == 0 {
        if arms <= 1 {
            SERIES[0]
        } else {
            CONTROL
        }
    } else if arms == 2 {
        TREATMENT
    } else {
        SERIES[index % SERIES.len()]
    }
}

fn goal_colour(goal_type: u32) -> RGBColor {
    GOALS[(goal_type.max(1) as usize - 1) % GOALS.len()]
}

/// Draws every figure the data allows into `dir`.
pub fn draw_all(
    data: &SweepData,
    analysis: &Analysis,
    dir: &Path,
) -> Result<Vec<FigureFile>, FigureError> {
    let sweep = SweepFigures::new(data, analysis, dir);
    let mut out = Vec::new();
    if !sweep.baseline.is_empty() {
        out.push(sweep.draw_survival_figure()?);
        out.extend(sweep.draw_km_figures()?);
        out.extend(sweep.draw_imitation_figure()?);
    }
    out.extend(sweep.draw_reactive_leaders_figure()?);
    if let Some(cell) = data.showcase_cell() {
        out.extend(sweep.draw_showcase_figures(cell)?);
    }
    out.extend(sweep.draw_sensitivity_figure()?);
    Ok(out)
}

/// What the figures of one sweep share: its files, its analysis, its baseline cells and the
/// directory they are drawn into.
struct SweepFigures<'a> {
    data: &'a SweepData,
    analysis: &'a Analysis,
    dir: &'a Path,
    /// The cells without a one-at-a-time variant.
    baseline: Vec<&'a CellStats>,
    /// The keys of the crossed factors that tell the baseline cells apart.
    crossed_keys: Vec<String>,
    /// The key of the factor the arms contrast, if any.
    contrast: Option<String>,
}

impl<'a> SweepFigures<'a> {
    /// Gathers what the figures share from the sweep's data and analysis.
    fn new(data: &'a SweepData, analysis: &'a Analysis, dir: &'a Path) -> SweepFigures<'a> {
        let baseline: Vec<&CellStats> = analysis
            .cells
            .iter()
            .filter(|c| c.variant.is_none())
            .collect();
        let plan = &data.plan;
        let crossed_keys: Vec<String> = plan
            .cells
            .iter()
            .find(|c| c.variant.is_none())
            .map(|c| c.crossed.iter().map(|(k, _)| k.clone()).collect())
            .unwrap_or_default();
        let contrast = plan.contrast.as_ref().map(|c| c.key.clone());
        SweepFigures {
            data,
            analysis,
            dir,
            baseline,
            crossed_keys,
            contrast,
        }
    }

    /// A cell's crossed values joined by commas (`all` without any), for legends and captions.
    fn category(&self, cell_id: &str) -> String {
        self.data
            .plan
            .cells
            .iter()
            .find(|c| c.id == cell_id)
            .map(|c| {
                if c.crossed.is_empty() {
                    "all".to_string()
                } else {
                    c.crossed
                        .iter()
                        .map(|(_, v)| show_value(v))
                        .collect::<Vec<_>>()
                        .join(", ")
                }
            })
            .unwrap_or_default()
    }

    /// Survival by cell and arm (`survival`).
    fn draw_survival_figure(&self) -> Result<FigureFile, FigureError> {
        let baseline = &self.baseline;
        let fig = SurvivalFigure {
            categories: baseline.iter().map(|c| self.category(&c.id)).collect(),
            x_label: if self.crossed_keys.is_empty() {
                "cell".into()
            } else {
                self.crossed_keys.join(", ")
            },
            arms: baseline.iter().map(|c| c.arms.clone()).collect(),
            arm_names: arm_names(baseline, self.contrast.as_deref()),
            paper: self.contrast.as_deref() == Some(IMITATION_KEY),
        };
        render(
            &fig,
            self.dir,
            "survival",
            "Survival by population and condition",
            format!(
                "Per-trial survival rate (small circles), its mean and 95 % t-interval (bars), by {} \
                 and arm; dashed lines: the paper's pooled survival without and with imitation.",
                fig.x_label
            ),
        )
    }

    /// One Kaplan-Meier curve per baseline cell and arm, of the estimate `pick` chooses.
    fn km_curves(&self, pick: &dyn Fn(&ArmStats) -> &KaplanMeier) -> Vec<KmCurve> {
        let baseline = &self.baseline;
        let arms_per_cell = baseline.iter().map(|c| c.arms.len()).max().unwrap_or(1);
        baseline
            .iter()
            .enumerate()
            .flat_map(|(i, cell)| {
                let names = arm_names(baseline, self.contrast.as_deref());
                let cat = self.category(&cell.id);
                cell.arms
                    .iter()
                    .enumerate()
                    .map(move |(a, arm)| KmCurve {
                        label: format!("{cat}, {}", names.get(a).cloned().unwrap_or_default()),
                        km: pick(arm).clone(),
                        colour: SERIES[i % SERIES.len()],
                        dashed: arms_per_cell > 1 && a == 0,
                    })
                    .collect::<Vec<_>>()
            })
            .collect()
    }

    /// The Kaplan-Meier curves of lifetime (`km-lifetime`) and of the time to discover all goal
    /// types (`km-all-goals`).
    fn draw_km_figures(&self) -> Result<[FigureFile; 2], FigureError> {
        let steps = self.data.plan.steps as f64;
        let lifetime = KmFigure {
            title: "Lifetime (Kaplan-Meier, robots pooled per condition)".into(),
            y_label: "robots still alive".into(),
            tau: steps,
            curves: self.km_curves(&|a| &a.lifetime_km),
        };
        let lifetime = render(
            &lifetime,
            self.dir,
            "km-lifetime",
            "Kaplan-Meier curves of lifetime",
            "Share of robots still alive against the tick (starvation is the event; survivors are \
             censored at the end). Colour: population; dashed: control arm, solid: treatment."
                .into(),
        )?;
        let all_goals = KmFigure {
            title: "Time to discover all goal types (Kaplan-Meier)".into(),
            y_label: "robots still missing a goal type".into(),
            tau: steps,
            curves: self.km_curves(&|a| &a.all_goals_km),
        };
        let all_goals = render(
            &all_goals,
            self.dir,
            "km-all-goals",
            "Kaplan-Meier curves of the time to discover all goal types",
            "Share of robots that have not yet discovered every goal type; a robot that died or \
             reached the end first is censored there. Colour: population; dashed: control arm."
                .into(),
        )?;
        Ok([lifetime, all_goals])
    }

    /// Robots in imitation over time (`imitation-over-time`, the paper's fig. 6), when some
    /// baseline cell's last arm imitated at all.
    fn draw_imitation_figure(&self) -> Result<Option<FigureFile>, FigureError> {
        let plan = &self.data.plan;
        let mut series = Vec::new();
        for (i, cell) in plan
            .cells
            .iter()
            .filter(|c| c.variant.is_none())
            .enumerate()
        {
            let Some(arm) = cell.arms.last() else {
                continue;
            };
            let trials: Vec<&TrialData> = self.data.trials_of(std::slice::from_ref(arm)).collect();
            if let Some(points) = mean_imitating(&trials)? {
                if points.iter().any(|p| p.1 > 0.0) {
                    series.push((self.category(&cell.id), SERIES[i % SERIES.len()], points));
                }
            }
        }
        if series.is_empty() {
            return Ok(None);
        }
        let fig = ImitationFigure {
            series,
            steps: plan.steps as f64,
        };
        render(
            &fig,
            self.dir,
            "imitation-over-time",
            "Robots in imitation over time (the paper's fig. 6)",
            format!(
                "Mean number of robots imitating at each tick (averaged over the trials and over \
                 bins of 10 ticks or more), by population, imitation on{}.",
                if plan.steps as f64 > EARLY_TICKS {
                    "; left: the first 2000 ticks, right: the whole trial"
                } else {
                    ""
                }
            ),
        )
        .map(Some)
    }

    /// Section VI: the reactive robot's time to both goals beside leaders, per arm
    /// (`km-reactive-leaders`), when the headline has reactive robots beside leaders.
    fn draw_reactive_leaders_figure(&self) -> Result<Option<FigureFile>, FigureError> {
        let Some(h) = &self.analysis.headline else {
            return Ok(None);
        };
        let curves: Vec<KmCurve> = h
            .arms
            .iter()
            .enumerate()
            .filter_map(|(i, arm)| {
                arm.reactive_beside_leaders.as_ref().map(|r| KmCurve {
                    label: format!("imitation {}", arm.label),
                    km: r.all_goals_km.clone(),
                    colour: SERIES[i % SERIES.len()],
                    dashed: i == 0 && h.arms.len() > 1,
                })
            })
            .collect();
        if curves.is_empty() {
            return Ok(None);
        }
        let fig = KmFigure {
            title: "Reactive robot beside leaders: time to find both goals".into(),
            y_label: "reactive robots still missing a goal".into(),
            tau: self.data.plan.steps as f64,
            curves,
        };
        render(
            &fig,
            self.dir,
            "km-reactive-leaders",
            "Section VI: the reactive robot's time to find every goal type",
            "Share of the reactive robots (one per trial) that have not yet found every goal \
             type, Kaplan-Meier; a robot that died or reached the end first is censored there. \
             Dashed: imitation off (the leaders are obstacles only); solid: imitation on."
                .into(),
        )
        .map(Some)
    }

    /// Cognitive maps, gradient and trajectories of the showcase cell, those its detailed
    /// trials allow.
    fn draw_showcase_figures(&self, cell: &Cell) -> Result<Vec<FigureFile>, FigureError> {
        let (maps, trails) = self.showcase_panels(cell)?;
        let population = self.category(&cell.id);
        let mut out = Vec::new();
        if !maps.is_empty() {
            out.extend(self.draw_map_figures(&maps, &population)?);
        }
        if !trails.is_empty() {
            out.push(self.draw_trajectories_figure(trails, &population)?);
        }
        Ok(out)
    }

    /// The map panels and trajectory panels of the showcase cell's detailed trials: the
    /// control's then the treatment's (the one arm's alone without a contrast).
    fn showcase_panels(
        &self,
        cell: &Cell,
    ) -> Result<(Vec<MapPanel>, Vec<TrajectoryPanel>), FigureError> {
        let data = self.data;
        let names: Vec<String> = cell.arms.iter().map(|a| data.arm_label(a)).collect();
        let label_of = |treated: bool| -> String {
            let name = if treated { names.last() } else { names.first() };
            match &self.contrast {
                Some(k) if k == IMITATION_KEY => {
                    format!("imitation {}", name.cloned().unwrap_or_default())
                }
                Some(k) => format!("{k} = {}", name.cloned().unwrap_or_default()),
                None => name.cloned().unwrap_or_default(),
            }
        };
        let arms: Vec<bool> = if cell.arms.len() > 1 {
            vec![false, true]
        } else {
            vec![true]
        };
        let mut maps = Vec::new();
        let mut trails = Vec::new();
        for &treated in &arms {
            let Some(trial) = data.showcase_trial(treated) else {
                continue;
            };
            let scenario = trial.run.scenario()?;
            let arena = ArenaGeometry::of(&scenario);
            let robot = pick_robot(trial);
            if let Some(map) = trial.run.map(robot)? {
                maps.push(MapPanel {
                    title: format!(
                        "{}: robot {robot}, {} place cells, {} transitions{}",
                        label_of(treated),
                        map.place_cells.len(),
                        map.transitions.len(),
                        trial.summary.robots_detail[robot as usize]
                            .all_goals_at
                            .map_or(", not all goals found".into(), |t| format!(
                                ", all goals at tick {t}"
                            ))
                    ),
                    arena: arena.clone(),
                    map,
                    rates: TransitionRates {
                        gamma: scenario.brain.gamma,
                        lambda1: scenario.brain.lambda1,
                        lambda2: scenario.brain.lambda2,
                        w_min: scenario.brain.w_min,
                    },
                    treated,
                });
            }
            if let Some(rows) = trial.run.trajectories()? {
                trails.push(TrajectoryPanel {
                    title: format!(
                        "{}, trial {}: ticks 0-{}",
                        label_of(treated),
                        trial.trial,
                        TRAJECTORY_TICKS.min(data.plan.steps)
                    ),
                    arena,
                    rows,
                });
            }
        }
        Ok((maps, trails))
    }

    /// One robot's cognitive map per arm (`cognitive-maps`, the paper's fig. 4), then the
    /// propagated gradient on the treated one's (`gradient`, fig. 5) when it has a goal cell.
    fn draw_map_figures(
        &self,
        maps: &[MapPanel],
        population: &str,
    ) -> Result<Vec<FigureFile>, FigureError> {
        let mut out = Vec::new();
        let fig = MapsFigure {
            panels: maps.to_vec(),
        };
        out.push(render(
            &fig,
            self.dir,
            "cognitive-maps",
            "One robot's cognitive map, without and with imitation (the paper's fig. 4)",
            format!(
                "Place cells (dots, at the position where each was recruited) and transitions \
                 (lines, darker = stronger) at the end of trial {} of the {population} cell, \
                 drawn over the arena (walls, landmarks as triangles, goal discs); cells tagged \
                 with a goal's motivation are coloured as that goal. The robot shown is the \
                 survivor with the median time to discover all goal types.",
                self.data.showcase_trial(true).map_or(0, |t| t.trial)
            ),
        )?);
        let panel = maps
            .iter()
            .find(|m| m.treated)
            .cloned()
            .unwrap_or_else(|| maps[0].clone());
        if let Some(fig) = GradientFigure::new(panel) {
            let caption = format!(
                "Motivation for goal type {} propagated through the robot's transitions \
                 (max-product fixed point, computed with robot-agent's Dijkstra on its dumped \
                 map): colour is log10 of each place cell's activity; the red line is the path \
                 planning follows from the cell of lowest activity, taking at each place the \
                 transition of largest W * a.",
                fig.goal_type
            );
            out.push(render(
                &fig,
                self.dir,
                "gradient",
                "The propagated motivation gradient on a map (the paper's fig. 5)",
                caption,
            )?);
        }
        Ok(out)
    }

    /// Every robot's path early in the showcase cell's detailed trials (`trajectories`).
    fn draw_trajectories_figure(
        &self,
        trails: Vec<TrajectoryPanel>,
        population: &str,
    ) -> Result<FigureFile, FigureError> {
        let fig = TrajectoriesFigure { panels: trails };
        render(
            &fig,
            self.dir,
            "trajectories",
            "Trajectories",
            format!(
                "Every robot's path during the first {} ticks of the detailed trial of the \
                 {population} cell, coloured by mode: grey exploring, blue planning, orange \
                 imitating.",
                TRAJECTORY_TICKS.min(self.data.plan.steps)
            ),
        )
    }

    /// The sensitivity forest plot (`sensitivity`), when some sensitivity row has a difference.
    fn draw_sensitivity_figure(&self) -> Result<Option<FigureFile>, FigureError> {
        let fig = ForestFigure {
            rows: self
                .analysis
                .sensitivity
                .iter()
                .filter_map(|r| {
                    r.diff
                        .map(|d| (r.label.clone(), d.diff, d.lo, d.hi, r.verdict.clone()))
                })
                .collect(),
        };
        if fig.rows.is_empty() {
            return Ok(None);
        }
        render(
            &fig,
            self.dir,
            "sensitivity",
            "Sensitivity: effect on survival by rule and value",
            "Difference in per-trial survival (treatment minus control, percentage points) with \
             Welch's 95 % interval, one row per cell; green: helps, red: hurts (Holm-adjusted \
             Mann-Whitney p < 0.05), grey: no detectable effect."
                .into(),
        )
        .map(Some)
    }
}

fn arm_names(cells: &[&CellStats], contrast: Option<&str>) -> Vec<String> {
    let n = cells.iter().map(|c| c.arms.len()).max().unwrap_or(0);
    (0..n)
        .map(|a| {
            let label = cells
                .iter()
                .find_map(|c| c.arms.get(a))
                .map(|x| x.label.clone())
                .unwrap_or_default();
            match contrast {
                Some(k) if k == IMITATION_KEY => format!("imitation {label}"),
                Some(k) => format!("{k} = {label}"),
                None => label,
            }
        })
        .collect()
}

/// The robot a figure shows: the survivor with the median time to all goals, else the robot
/// with the median time to all goals, else robot 0.
pub fn pick_robot(trial: &TrialData) -> u32 {
    let detail = &trial.summary.robots_detail;
    let median_of = |survivors_only: bool| {
        let mut found: Vec<(u64, u32)> = detail
            .iter()
            .filter(|r| !survivors_only || r.fate == "survived")
            .filter_map(|r| r.all_goals_at.map(|t| (t, r.id)))
            .collect();
        found.sort_unstable();
        found
            .get(found.len().saturating_sub(1) / 2)
            .map(|&(_, id)| id)
    };
    median_of(true).or_else(|| median_of(false)).unwrap_or(0)
}

/// Mean robots imitating per 10-tick bin over the trials, from their `modes.csv`.
fn mean_imitating(trials: &[&TrialData]) -> Result<Option<Vec<(f64, f64)>>, ReadError> {
    const BIN: usize = 10;
    let mut sums: Vec<f64> = Vec::new();
    let mut counts: Vec<f64> = Vec::new();
    for t in trials {
        for (row, m) in t.run.modes()?.iter().enumerate() {
            let value = f64::from(m.imitating);
            let bin = row / BIN;
            if sums.len() <= bin {
                sums.resize(bin + 1, 0.0);
                counts.resize(bin + 1, 0.0);
            }
            sums[bin] += value;
            counts[bin] += 1.0;
        }
    }
    if sums.is_empty() {
        return Ok(None);
    }
    Ok(Some(
        sums.iter()
            .zip(&counts)
            .enumerate()
            .map(|(b, (s, c))| (((b * BIN) as f64) + BIN as f64 / 2.0, s / c))
            .collect(),
    ))
}

/// Walls, landmarks and goals of a scenario, for drawing.
#[derive(Clone, Debug, PartialEq)]
pub struct ArenaGeometry {
    pub half_width: f64,
    pub half_height: f64,
    pub walls: Vec<[f64; 4]>,
    pub landmarks: Vec<[f64; 2]>,
    pub goals: Vec<(u32, f64, f64, f64)>,
}

impl ArenaGeometry {
    pub fn of(s: &Scenario) -> ArenaGeometry {
        ArenaGeometry {
            half_width: s.arena.width / 2.0,
            half_height: s.arena.height / 2.0,
            walls: s.arena.walls.clone(),
            landmarks: s.landmark_positions(),
            goals: s
                .goals
                .iter()
                .map(|g| (g.goal_type, g.x, g.y, g.radius))
                .collect(),
        }
    }

    /// Half the side of a square view holding the box and every landmark.
    fn extent(&self) -> f64 {
        let lm = self
            .landmarks
            .iter()
            .map(|l| l[0].abs().max(l[1].abs()))
            .fold(0.0, f64::max);
        self.half_width.max(self.half_height).max(lm) * 1.05 + 0.2
    }
}

type MapChart<'a, DB> = ChartContext<
    'a,
    DB,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

fn arena_chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    title: &str,
    arena: &ArenaGeometry,
) -> Result<MapChart<'a, DB>, Box<dyn Error>>
where
    DB::ErrorType: 'static,
{
    let e = arena.extent();
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 15))
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(36)
        .build_cartesian_2d(-e..e, -e..e)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .label_style((FONT, 12))
        .x_desc("x (m)")
        .y_desc("y (m)")
        .axis_desc_style((FONT, 12))
        .draw()?;
    Ok(chart)
}

fn circle_points(x: f64, y: f64, r: f64) -> Vec<(f64, f64)> {
    (0..48)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / 48.0;
            (x + r * a.cos(), y + r * a.sin())
        })
        .collect()
}

fn draw_arena<DB: DrawingBackend>(chart: &mut MapChart<'_, DB>, arena: &ArenaGeometry) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let (w, h) = (arena.half_width, arena.half_height);
    for &(t, x, y, r) in &arena.goals {
        let c = goal_colour(t);
        chart.draw_series(std::iter::once(Polygon::new(
            circle_points(x, y, r),
            c.mix(0.25).filled(),
        )))?;
        chart.draw_series(std::iter::once(PathElement::new(
            {
                let mut p = circle_points(x, y, r);
                p.push(p[0]);
                p
            },
            c.stroke_width(2),
        )))?;
        chart.draw_series(std::iter::once(Text::new(
            format!("G{t}"),
            (x + r * 0.8, y + r * 0.8),
            (FONT, 13).into_font().color(&c),
        )))?;
    }
    let mut walls = vec![
        [-w, -h, w, -h],
        [w, -h, w, h],
        [w, h, -w, h],
        [-w, h, -w, -h],
    ];
    walls.extend(arena.walls.iter().copied());
    chart.draw_series(
        walls
            .iter()
            .map(|s| PathElement::new(vec![(s[0], s[1]), (s[2], s[3])], BLACK.stroke_width(3))),
    )?;
    chart.draw_series(
        arena
            .landmarks
            .iter()
            .map(|l| TriangleMarker::new((l[0], l[1]), 6, RGBColor(120, 60, 0).filled())),
    )?;
    Ok(())
}

// ---- survival -------------------------------------------------------------------------------

struct SurvivalFigure {
    categories: Vec<String>,
    x_label: String,
    /// Per category, its arms' statistics.
    arms: Vec<Vec<ArmStats>>,
    arm_names: Vec<String>,
    paper: bool,
}

impl Figure for SurvivalFigure {
    fn size(&self) -> (u32, u32) {
        (820, 520)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let n = self.categories.len();
        let mut chart = ChartBuilder::on(root)
            .caption("Survival at the end of the trial", (FONT, 18))
            .margin(12)
            .x_label_area_size(48)
            .y_label_area_size(52)
            .build_cartesian_2d(-0.5..n as f64 - 0.5, 0.0..100.0)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .y_label_formatter(&|y| format!("{y:.0} %"))
            .light_line_style(WHITE.mix(0.0))
            .x_desc(self.x_label.as_str())
            .y_desc("survival (per trial)")
            .label_style((FONT, 13))
            .axis_desc_style((FONT, 13))
            .draw()?;
        // Category names under the axis, at the categories' positions.
        let below = TextStyle::from((FONT, 13).into_font()).pos(Pos::new(HPos::Center, VPos::Top));
        for (i, label) in self.categories.iter().enumerate() {
            let (x, y) = chart.backend_coord(&(i as f64, 0.0));
            root.draw(&Text::new(label.clone(), (x, y + 6), below.clone()))?;
        }
        let n_arms = self.arm_names.len().max(1);
        if self.paper {
            for (value, colour, label) in [
                (PAPER_SURVIVAL.0, CONTROL, "paper, imitation off"),
                (PAPER_SURVIVAL.1, TREATMENT, "paper, imitation on"),
            ] {
                chart
                    .draw_series(DashedLineSeries::new(
                        vec![(-0.5, value), (n as f64 - 0.5, value)],
                        6,
                        4,
                        colour.mix(0.7).stroke_width(1),
                    ))?
                    .label(format!("{label} ({value:.2} %)"))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], colour.mix(0.7).stroke_width(1))
                    });
            }
        }
        for a in 0..n_arms {
            let colour = arm_colour(a, n_arms);
            let offset = (a as f64 - (n_arms as f64 - 1.0) / 2.0) * 0.22;
            let mut points = Vec::new();
            let mut bars = Vec::new();
            let mut means = Vec::new();
            for (i, arms) in self.arms.iter().enumerate() {
                let Some(arm) = arms.get(a) else { continue };
                let x = i as f64 + offset;
                for (j, r) in arm.survival_rates.iter().enumerate() {
                    // A small fixed spread so equal values stay visible.
                    let jitter = ((j % 5) as f64 - 2.0) * 0.015;
                    points.push((x + jitter, 100.0 * r));
                }
                if let Some(m) = arm.survival {
                    means.push((x, 100.0 * m.mean));
                    if let (Some(lo), Some(hi)) = (m.lo, m.hi) {
                        bars.push((x, 100.0 * lo.max(0.0), 100.0 * hi.min(1.0)));
                    }
                }
            }
            chart.draw_series(
                points
                    .iter()
                    .map(|&p| Circle::new(p, 3, colour.mix(0.55).stroke_width(1))),
            )?;
            for &(x, lo, hi) in &bars {
                chart.draw_series(std::iter::once(PathElement::new(
                    vec![(x, lo), (x, hi)],
                    colour.stroke_width(2),
                )))?;
                for y in [lo, hi] {
                    chart.draw_series(std::iter::once(PathElement::new(
                        vec![(x - 0.05, y), (x + 0.05, y)],
                        colour.stroke_width(2),
                    )))?;
                }
            }
            chart
                .draw_series(means.iter().map(|&p| Circle::new(p, 6, colour.filled())))?
                .label(format!(
                    "{}: mean and 95 % CI",
                    self.arm_names.get(a).cloned().unwrap_or_default()
                ))
                .legend(move |(x, y)| Circle::new((x + 9, y), 5, colour.filled()));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .label_font((FONT, 12))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.3))
            .draw()?;
        Ok(())
    }
}

// ---- Kaplan-Meier ---------------------------------------------------------------------------

struct KmCurve {
    label: String,
    km: KaplanMeier,
    colour: RGBColor,
    dashed: bool,
}

struct KmFigure {
    title: String,
    y_label: String,
    tau: f64,
    curves: Vec<KmCurve>,
}

fn km_steps(km: &KaplanMeier, tau: f64) -> Vec<(f64, f64)> {
    let mut points = vec![(0.0, 1.0)];
    let mut s = 1.0;
    for step in &km.steps {
        if step.events == 0 {
            continue;
        }
        points.push((step.time, s));
        s = step.survival;
        points.push((step.time, s));
    }
    points.push((tau, s));
    points
}

impl Figure for KmFigure {
    fn size(&self) -> (u32, u32) {
        (820, 520)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(root)
            .caption(self.title.as_str(), (FONT, 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(52)
            .build_cartesian_2d(0.0..self.tau.max(1.0), 0.0..1.02)?;
        chart
            .configure_mesh()
            .x_desc("tick")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_desc(self.y_label.as_str())
            .y_label_formatter(&|y| format!("{:.0} %", 100.0 * y))
            .label_style((FONT, 13))
            .axis_desc_style((FONT, 13))
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        for c in &self.curves {
            let points = km_steps(&c.km, self.tau);
            let colour = c.colour;
            let style = colour.stroke_width(2);
            let series = if c.dashed {
                chart.draw_series(DashedLineSeries::new(points, 7, 4, style))?
            } else {
                chart.draw_series(LineSeries::new(points, style))?
            };
            let dashed = c.dashed;
            series.label(c.label.as_str()).legend(move |(x, y)| {
                // Two pieces: apart for a dashed curve, joined for a solid one.
                let (gap, width) = if dashed { (4, 2) } else { (0, 3) };
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (7, 0)], colour.stroke_width(width))
                    + PathElement::new(vec![(7 + gap, 0), (18, 0)], colour.stroke_width(width))
            });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font((FONT, 11))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.3))
            .draw()?;
        Ok(())
    }
}

// ---- imitation over time --------------------------------------------------------------------

/// A labelled, coloured curve.
type Series = (String, RGBColor, Vec<(f64, f64)>);

struct ImitationFigure {
    series: Vec<Series>,
    steps: f64,
}

const EARLY_TICKS: f64 = 2000.0;

impl Figure for ImitationFigure {
    fn size(&self) -> (u32, u32) {
        (1100, 460)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let ends: Vec<f64> = if self.steps > EARLY_TICKS {
            vec![EARLY_TICKS, self.steps]
        } else {
            vec![self.steps]
        };
        let panels = root.split_evenly((1, ends.len()));
        let top = self
            .series
            .iter()
            .flat_map(|s| s.2.iter().map(|p| p.1))
            .fold(0.0, f64::max)
            .max(0.5)
            * 1.1;
        for (panel, &end) in panels.iter().zip(&ends) {
            let mut chart = ChartBuilder::on(panel)
                .caption(format!("robots imitating, ticks 0-{end:.0}"), (FONT, 16))
                .margin(10)
                .x_label_area_size(36)
                .y_label_area_size(44)
                .build_cartesian_2d(0.0..end.max(1.0), 0.0..top)?;
            chart
                .configure_mesh()
                .x_desc("tick")
                .x_label_formatter(&|x| format!("{x:.0}"))
                .y_label_formatter(&|y| format!("{y:.1}"))
                .y_desc("robots imitating (mean of trials)")
                .label_style((FONT, 12))
                .axis_desc_style((FONT, 12))
                .light_line_style(WHITE.mix(0.0))
                .draw()?;
            for (label, colour, points) in &self.series {
                let colour = *colour;
                // About 200 points per panel: coarser bins for the whole trial.
                let kept: Vec<(f64, f64)> = points.iter().copied().filter(|p| p.0 <= end).collect();
                let group = (kept.len() / 200).max(1);
                let binned: Vec<(f64, f64)> = kept
                    .chunks(group)
                    .map(|c| {
                        let n = c.len() as f64;
                        (
                            c.iter().map(|p| p.0).sum::<f64>() / n,
                            c.iter().map(|p| p.1).sum::<f64>() / n,
                        )
                    })
                    .collect();
                chart
                    .draw_series(LineSeries::new(binned, colour.stroke_width(2)))?
                    .label(format!("{label} robots"))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(3))
                    });
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .label_font((FONT, 12))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK.mix(0.3))
                .draw()?;
        }
        Ok(())
    }
}

// ---- cognitive maps -------------------------------------------------------------------------

#[derive(Clone)]
struct MapPanel {
    title: String,
    arena: ArenaGeometry,
    map: CognitiveMapDump,
    rates: TransitionRates,
    treated: bool,
}

struct MapsFigure {
    panels: Vec<MapPanel>,
}

fn draw_map<DB: DrawingBackend>(
    chart: &mut MapChart<'_, DB>,
    map: &CognitiveMapDump,
    activity: Option<&[f64]>,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let pos = |id: u32| {
        map.place_cells
            .get(id as usize)
            .filter(|c| c.id == id)
            .or_else(|| map.place_cells.iter().find(|c| c.id == id))
            .map(|c| (c.recruited_at[0], c.recruited_at[1]))
    };
    let max_w = map
        .transitions
        .iter()
        .map(|t| t.weight)
        .fold(0.0, f64::max)
        .max(1e-9);
    chart.draw_series(map.transitions.iter().filter_map(|t| {
        let (a, b) = (pos(t.from)?, pos(t.to)?);
        let shade = (0.15 + 0.6 * (t.weight / max_w)).min(0.9);
        Some(PathElement::new(
            vec![a, b],
            RGBColor(40, 40, 90).mix(shade).stroke_width(1),
        ))
    }))?;
    match activity {
        None => {
            chart.draw_series(map.place_cells.iter().map(|c| {
                let colour = c
                    .motivations
                    .first()
                    .map_or(RGBColor(30, 30, 30), |&t| goal_colour(t));
                let size = if c.motivations.is_empty() { 2 } else { 5 };
                Circle::new(
                    (c.recruited_at[0], c.recruited_at[1]),
                    size,
                    colour.filled(),
                )
            }))?;
        }
        Some(activity) => {
            let logs: Vec<f64> = activity
                .iter()
                .filter(|a| **a > 0.0)
                .map(|a| a.log10())
                .collect();
            let lo = logs.iter().copied().fold(0.0, f64::min).min(-1e-9);
            chart.draw_series(map.place_cells.iter().map(|c| {
                let a = activity.get(c.id as usize).copied().unwrap_or(0.0);
                let colour = if a > 0.0 {
                    ramp(1.0 - a.log10() / lo)
                } else {
                    RGBColor(200, 200, 200)
                };
                Circle::new((c.recruited_at[0], c.recruited_at[1]), 4, colour.filled())
            }))?;
        }
    }
    Ok(())
}

/// A perceptually ordered colour ramp (viridis' anchors), for t in [0, 1].
fn ramp(t: f64) -> RGBColor {
    const ANCHORS: [(f64, f64, f64); 5] = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let t = t.clamp(0.0, 1.0) * (ANCHORS.len() - 1) as f64;
    let i = (t.floor() as usize).min(ANCHORS.len() - 2);
    let f = t - i as f64;
    let (a, b) = (ANCHORS[i], ANCHORS[i + 1]);
    let mix = |x: f64, y: f64| (x + (y - x) * f).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

impl Figure for MapsFigure {
    fn size(&self) -> (u32, u32) {
        (560 * self.panels.len() as u32, 600)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let areas = root.split_evenly((1, self.panels.len()));
        for (area, panel) in areas.iter().zip(&self.panels) {
            let mut chart = arena_chart(area, &panel.title, &panel.arena)?;
            draw_arena(&mut chart, &panel.arena)?;
            draw_map(&mut chart, &panel.map, None)?;
        }
        Ok(())
    }
}

struct GradientFigure {
    panel: MapPanel,
    goal_type: u32,
    activity: Vec<f64>,
    path: Vec<u32>,
}

impl GradientFigure {
    /// The gradient of the first goal type the robot has tagged; `None` if it tagged none.
    fn new(panel: MapPanel) -> Option<GradientFigure> {
        let map = &panel.map;
        let goal_type = (1..=map.goal_types)
            .find(|k| map.place_cells.iter().any(|c| c.motivations.contains(k)))?;
        let n = map.place_cells.len();
        let mut graph = TransitionGraph::from_records(panel.rates, &map.transitions, map.tick);
        graph.ensure_nodes(n);
        let sources: Vec<bool> = map
            .place_cells
            .iter()
            .map(|c| c.motivations.contains(&goal_type))
            .collect();
        let mut activity = Vec::new();
        dijkstra(
            &graph,
            &sources,
            map.tick,
            &mut activity,
            &mut DijkstraScratch::default(),
        );
        // The path from the cell of lowest positive activity, greedy on W * a.
        let start = activity
            .iter()
            .enumerate()
            .filter(|(_, a)| **a > 0.0)
            .min_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, _)| i as u32);
        let mut path = Vec::new();
        if let Some(mut at) = start {
            path.push(at);
            for _ in 0..n {
                if sources.get(at as usize) == Some(&true) {
                    break;
                }
                let next = graph
                    .out_edges(at)
                    .iter()
                    .map(|e| {
                        (
                            e.to,
                            graph.edge_weight(e, map.tick) * activity[e.to as usize],
                        )
                    })
                    .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)));
                match next {
                    Some((to, v)) if v > 0.0 && !path.contains(&to) => {
                        path.push(to);
                        at = to;
                    }
                    _ => break,
                }
            }
        }
        Some(GradientFigure {
            panel,
            goal_type,
            activity,
            path,
        })
    }
}

impl Figure for GradientFigure {
    fn size(&self) -> (u32, u32) {
        (680, 640)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let (main, bar) = root.split_horizontally(600);
        let title = format!(
            "motivation G{} propagated: {}",
            self.goal_type,
            self.panel.title.split(':').next().unwrap_or_default()
        );
        let mut chart = arena_chart(&main, &title, &self.panel.arena)?;
        draw_arena(&mut chart, &self.panel.arena)?;
        draw_map(&mut chart, &self.panel.map, Some(&self.activity))?;
        let pos = |id: &u32| {
            self.panel
                .map
                .place_cells
                .iter()
                .find(|c| c.id == *id)
                .map(|c| (c.recruited_at[0], c.recruited_at[1]))
        };
        let points: Vec<(f64, f64)> = self.path.iter().filter_map(pos).collect();
        if points.len() > 1 {
            chart.draw_series(std::iter::once(PathElement::new(
                points.clone(),
                RGBColor(220, 20, 20).stroke_width(3),
            )))?;
            chart.draw_series(std::iter::once(Circle::new(
                points[0],
                6,
                RGBColor(220, 20, 20).filled(),
            )))?;
        }
        // Colour bar: log10 activity from its minimum to 0.
        let lo = self
            .activity
            .iter()
            .filter(|a| **a > 0.0)
            .map(|a| a.log10())
            .fold(0.0, f64::min)
            .min(-1e-9);
        let mut cb = ChartBuilder::on(&bar)
            .margin_top(40)
            .margin_bottom(40)
            .margin_right(6)
            .y_label_area_size(40)
            .build_cartesian_2d(0.0..1.0, lo..0.0)?;
        cb.configure_mesh()
            .disable_mesh()
            .disable_x_axis()
            .y_desc("log10 activity")
            .label_style((FONT, 11))
            .axis_desc_style((FONT, 11))
            .draw()?;
        let steps = 60;
        cb.draw_series((0..steps).map(|i| {
            let y0 = lo * (1.0 - i as f64 / steps as f64);
            let y1 = lo * (1.0 - (i + 1) as f64 / steps as f64);
            Rectangle::new([(0.0, y0), (1.0, y1)], ramp(1.0 - y0 / lo).filled())
        }))?;
        Ok(())
    }
}

// ---- trajectories ---------------------------------------------------------------------------

/// Ticks of trajectory drawn.
const TRAJECTORY_TICKS: u64 = 2000;

struct TrajectoryPanel {
    title: String,
    arena: ArenaGeometry,
    rows: Vec<TrajectoryPoint>,
}

struct TrajectoriesFigure {
    panels: Vec<TrajectoryPanel>,
}

impl Figure for TrajectoriesFigure {
    fn size(&self) -> (u32, u32) {
        (560 * self.panels.len() as u32, 600)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let areas = root.split_evenly((1, self.panels.len()));
        for (area, panel) in areas.iter().zip(&self.panels) {
            let mut chart = arena_chart(area, &panel.title, &panel.arena)?;
            draw_arena(&mut chart, &panel.arena)?;
            let mut rows: Vec<&TrajectoryPoint> = panel
                .rows
                .iter()
                .filter(|r| r.tick <= TRAJECTORY_TICKS)
                .collect();
            rows.sort_by_key(|r| (r.id, r.tick));
            let every = panel
                .rows
                .iter()
                .map(|r| r.tick)
                .filter(|&t| t > 0)
                .min()
                .unwrap_or(1);
            let segments = rows.windows(2).filter_map(|w| {
                let (a, b) = (w[0], w[1]);
                (a.id == b.id && b.tick - a.tick <= every).then(|| {
                    let colour = MODES[(a.mode as usize).min(2)];
                    PathElement::new(
                        vec![(a.x, a.y), (b.x, b.y)],
                        colour.mix(0.7).stroke_width(1),
                    )
                })
            });
            chart.draw_series(segments)?;
        }
        Ok(())
    }
}

// ---- sensitivity ----------------------------------------------------------------------------

struct ForestFigure {
    /// (label, diff, lo, hi, verdict), fractions.
    rows: Vec<(String, f64, f64, f64, String)>,
}

impl Figure for ForestFigure {
    fn size(&self) -> (u32, u32) {
        (900, 120 + 30 * self.rows.len() as u32)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let n = self.rows.len();
        let lo = self.rows.iter().map(|r| r.2).fold(0.0, f64::min) * 100.0;
        let hi = self.rows.iter().map(|r| r.3).fold(0.0, f64::max) * 100.0;
        let pad = ((hi - lo) * 0.08).max(1.0);
        let mut chart = ChartBuilder::on(root)
            .caption("Effect on survival (treatment minus control)", (FONT, 17))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(310)
            .build_cartesian_2d(lo - pad..hi + pad, -0.5..n as f64 - 0.5)?;
        chart
            .configure_mesh()
            .disable_y_mesh()
            .y_labels(0)
            .light_line_style(WHITE.mix(0.0))
            .x_desc("difference in survival, percentage points (95 % CI)")
            .label_style((FONT, 12))
            .axis_desc_style((FONT, 12))
            .draw()?;
        // Row names left of the axis.
        let left = TextStyle::from((FONT, 12).into_font()).pos(Pos::new(HPos::Right, VPos::Center));
        for (i, row) in self.rows.iter().enumerate() {
            let y = (n - 1 - i) as f64;
            let (px, py) = chart.backend_coord(&(lo - pad, y));
            root.draw(&Text::new(row.0.clone(), (px - 8, py), left.clone()))?;
        }
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(0.0, -0.5), (0.0, n as f64 - 0.5)],
            BLACK.mix(0.5).stroke_width(1),
        )))?;
        for (i, (_, d, l, h, verdict)) in self.rows.iter().enumerate() {
            let y = (n - 1 - i) as f64;
            let colour = match verdict.as_str() {
                "helps" => RGBColor(44, 160, 44),
                "hurts" => RGBColor(214, 39, 40),
                _ => RGBColor(110, 110, 110),
            };
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(100.0 * l, y), (100.0 * h, y)],
                colour.stroke_width(2),
            )))?;
            chart.draw_series(std::iter::once(Circle::new(
                (100.0 * d, y),
                5,
                colour.filled(),
            )))?;
        }
        Ok(())
    }
}

// ---- lines with intervals -------------------------------------------------------------------

/// A point of an [`IntervalSeries`]: `(x, mean, interval)`.
pub type IntervalPoint = (f64, f64, Option<(f64, f64)>);

/// One series of a [`LinesFigure`]: points `(x, mean, interval)`.
#[derive(Clone, Debug, PartialEq)]
pub struct IntervalSeries {
    pub label: String,
    pub points: Vec<IntervalPoint>,
}

/// Series of means with their intervals against x, and optional horizontal reference lines.
#[derive(Clone, Debug, PartialEq)]
pub struct LinesFigure {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<IntervalSeries>,
    /// `(y, label)`: dashed horizontal lines (a value of the paper's).
    pub references: Vec<(f64, String)>,
    /// Draw y on a log scale (every value must then be positive).
    pub log_y: bool,
}

impl LinesFigure {
    fn ranges(&self) -> ((f64, f64), (f64, f64)) {
        let xs = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.0));
        let ys = self
            .series
            .iter()
            .flat_map(|s| {
                s.points.iter().flat_map(|p| {
                    let (lo, hi) = p.2.unwrap_or((p.1, p.1));
                    [p.1, lo, hi]
                })
            })
            .chain(self.references.iter().map(|r| r.0))
            .filter(|y| y.is_finite() && (!self.log_y || *y > 0.0));
        let (x0, x1) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
        let (y0, y1) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
            (a.min(y), b.max(y))
        });
        let (x0, x1) = if x0.is_finite() { (x0, x1) } else { (0.0, 1.0) };
        let (y0, y1) = if y0.is_finite() { (y0, y1) } else { (0.1, 1.0) };
        let pad = (x1 - x0).max(1e-9) * 0.05;
        let (y0, y1) = if self.log_y {
            (y0 / 1.3, y1 * 1.3)
        } else {
            (y0.min(0.0), y1 * 1.1 + 1e-9)
        };
        ((x0 - pad, x1 + pad), (y0, y1))
    }
}

impl Figure for LinesFigure {
    fn size(&self) -> (u32, u32) {
        (820, 520)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let ((x0, x1), (y0, y1)) = self.ranges();
        let colour = |i: usize| arm_colour(i, self.series.len());
        macro_rules! body {
            ($chart:expr, $clip:expr) => {{
                let chart = &mut $chart;
                chart
                    .configure_mesh()
                    .x_desc(self.x_label.as_str())
                    .y_desc(self.y_label.as_str())
                    .label_style((FONT, 13))
                    .axis_desc_style((FONT, 13))
                    .light_line_style(WHITE.mix(0.0))
                    .draw()?;
                for (value, label) in &self.references {
                    let v = *value;
                    chart
                        .draw_series(DashedLineSeries::new(
                            vec![(x0, v), (x1, v)],
                            6,
                            4,
                            BLACK.mix(0.6).stroke_width(1),
                        ))?
                        .label(label.clone())
                        .legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 18, y)], BLACK.mix(0.6))
                        });
                }
                for (i, s) in self.series.iter().enumerate() {
                    let c = colour(i);
                    let clip = $clip;
                    let points: Vec<(f64, f64)> = s
                        .points
                        .iter()
                        .filter(|p| clip(p.1))
                        .map(|p| (p.0, p.1))
                        .collect();
                    chart.draw_series(LineSeries::new(points.clone(), c.stroke_width(2)))?;
                    chart
                        .draw_series(points.iter().map(|&p| Circle::new(p, 4, c.filled())))?
                        .label(s.label.clone())
                        .legend(move |(x, y)| Circle::new((x + 9, y), 4, c.filled()));
                    for p in &s.points {
                        if let Some((lo, hi)) = p.2 {
                            let (lo, hi) = (lo.max(y0), hi.min(y1));
                            if clip(lo) && clip(hi) {
                                chart.draw_series(std::iter::once(PathElement::new(
                                    vec![(p.0, lo), (p.0, hi)],
                                    c.mix(0.7).stroke_width(1),
                                )))?;
                            }
                        }
                    }
                }
                chart
                    .configure_series_labels()
                    .position(SeriesLabelPosition::UpperLeft)
                    .label_font((FONT, 12))
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK.mix(0.3))
                    .draw()?;
            }};
        }
        let mut builder = ChartBuilder::on(root);
        builder
            .caption(self.title.as_str(), (FONT, 18))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(56);
        if self.log_y {
            let mut chart = builder.build_cartesian_2d(x0..x1, (y0..y1).log_scale())?;
            body!(chart, |y: f64| y > 0.0 && y.is_finite());
        } else {
            let mut chart = builder.build_cartesian_2d(x0..x1, y0..y1)?;
            body!(chart, |y: f64| y.is_finite());
        }
        Ok(())
    }
}

/// Draws a [`LinesFigure`] as `dir/name.svg|png`.
pub fn draw_lines(
    figure: &LinesFigure,
    dir: &Path,
    name: &str,
    title: &str,
    caption: String,
) -> Result<FigureFile, FigureError> {
    render(figure, dir, name, title, caption)
}
