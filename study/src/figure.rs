//! The paper's figures of a study, each as SVG and PNG: Figs. 4–6 (one FTM trial to each item:
//! each goal's probability and cumulative user cost over time), Fig. 7 (a change of mind
//! replayed under the paper's window and under full history), Fig. 8 (trial time per method)
//! and Fig. 9 (the Likert answers per item and method).
//!
//! Text is laid out and rasterised with a font compiled in (DejaVu Sans, under its own
//! licence beside it in `assets/fonts`), so a figure looks the same on every machine.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::OnceLock;

use atmas_cloud::intent::{GoalSet, PredictorKind, PredictorSettings, Replay};
use atmas_cloud::library::{self, LearnSettings};
use atmas_cloud::reach::ReachModel;
use atmas_proto::msg::{GoalId, Method, TimedPoint, TrialTrace};
use plotters::coord::Shift;
use plotters::coord::ranged1d::SegmentedCoord;
use plotters::coord::types::{RangedCoordf64, RangedCoordusize};
use plotters::prelude::*;

use crate::Error;
use crate::dir::{StudyDir, TrialRow};
use crate::report::{MethodSummary, Report};

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

/// One figure written as `<stem>.svg` and `<stem>.png`.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// The files' name without extension.
    pub stem: String,
    /// What it shows.
    pub caption: String,
}

type Drawn = Result<(), Box<dyn std::error::Error + Send + Sync>>;

/// A figure's drawing, the same on any backend, on a white page.
trait Plot {
    fn size(&self) -> (u32, u32);
    /// The heading above the drawing, if it has one.
    fn title(&self) -> Option<String>;
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Drawn
    where
        DB::ErrorType: 'static;
}

/// Draws every figure the study's data allows into `out`: Figs. 4–6 need FTM trials with
/// traces, Fig. 9 Likert answers; Figs. 7 and 8 are always drawn.
pub fn draw_all(
    study: &StudyDir,
    report: &Report,
    rows: &[TrialRow],
    out: &Path,
) -> Result<Vec<Figure>, Error> {
    let names: BTreeMap<GoalId, String> = rows.iter().map(|r| (r.target, r.item.clone())).collect();
    let mut figures = Vec::new();
    for (i, (&goal, item)) in names.iter().enumerate() {
        let Some((row, trace)) = ftm_trace(study, rows, goal)? else {
            continue;
        };
        let plot = Belief::of(&trace, &names, row, item);
        // The paper's Figs. 4–6 are one per item of three; a bigger shelf's further items get
        // figures of the same kind under names of their own.
        let (stem, label) = match i {
            0..=2 => (format!("fig{}", i + 4), format!("Fig. {}", i + 4)),
            _ => (format!("belief-goal{goal}"), "As Figs. 4–6".to_owned()),
        };
        figures.push(render(&plot, out, &stem, plot.caption(&label))?);
    }
    let switch = Switch::replay(names.keys().copied().collect(), &names)?;
    figures.push(render(&switch, out, "fig7", switch.caption())?);
    let times = Times {
        label: report.label.clone(),
        summaries: report.summaries.clone(),
    };
    figures.push(render(
        &times,
        out,
        "fig8",
        "Fig. 8: trial time per method, mean ± sd".into(),
    )?);
    if let Some(likert) = Likert::of(&report.label, &report.methods, rows) {
        figures.push(render(
            &likert,
            out,
            "fig9",
            "Fig. 9: Likert answers per item and method (box: quartiles; bar: range; dot: median)"
                .into(),
        )?);
    }
    Ok(figures)
}

/// The first FTM trial to `goal` that has a trace, and the trace; a trace file that is there
/// but unreadable is an error, not a figure quietly left out.
fn ftm_trace<'a>(
    study: &StudyDir,
    rows: &'a [TrialRow],
    goal: GoalId,
) -> Result<Option<(&'a TrialRow, TrialTrace)>, Error> {
    for row in rows
        .iter()
        .filter(|r| r.method == Method::Ftm && r.target == goal)
    {
        if let Some(trace) = study.trace(&row.participant, row.trial)? {
            return Ok(Some((row, trace)));
        }
    }
    Ok(None)
}

/// Draws `plot` into `out/<stem>.svg` and `out/<stem>.png`.
fn render(plot: &impl Plot, out: &Path, stem: &str, caption: String) -> Result<Figure, Error> {
    let failed = |reason: String| Error::Figure {
        figure: stem.to_owned(),
        reason,
    };
    font().map_err(failed)?;
    std::fs::create_dir_all(out).map_err(|source| Error::Io {
        path: out.to_owned(),
        source,
    })?;
    let (width, height) = plot.size();
    let mut svg = String::new();
    paint(
        plot,
        SVGBackend::with_string(&mut svg, (width, height)).into_drawing_area(),
    )
    .map_err(|e| failed(e.to_string()))?;
    let mut rgb = vec![0; 3 * width as usize * height as usize];
    paint(
        plot,
        BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area(),
    )
    .map_err(|e| failed(e.to_string()))?;
    let png = atmas_operator::Image { width, height, rgb }
        .encode_png()
        .map_err(|e| failed(e.to_string()))?;
    for (ext, bytes) in [("svg", svg.as_bytes()), ("png", png.as_slice())] {
        let path = out.join(format!("{stem}.{ext}"));
        std::fs::write(&path, bytes).map_err(|source| Error::Io { path, source })?;
    }
    Ok(Figure {
        stem: stem.to_owned(),
        caption,
    })
}

/// Draws `plot` on a white page under its title, and finishes the page.
fn paint<DB: DrawingBackend>(plot: &impl Plot, root: DrawingArea<DB, Shift>) -> Drawn
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let page = match plot.title() {
        Some(title) => root.titled(&title, (FAMILY, 22))?,
        None => root.clone(),
    };
    plot.draw(&page)?;
    root.present()?;
    Ok(())
}

/// The compiled-in font, registered once for every figure.
fn font() -> Result<(), String> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            plotters::style::register_font(FAMILY, FontStyle::Normal, FONT)
                .map_err(|_| "the compiled-in font is not a font".to_owned())
        })
        .clone()
}

/// A goal's colour, the same in every figure.
fn goal_color(i: usize) -> RGBColor {
    const COLORS: [RGBColor; 6] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
    ];
    COLORS[i % COLORS.len()]
}

/// A method's colour.
fn method_color(m: Method) -> RGBColor {
    match m {
        Method::Ftw => RGBColor(120, 120, 120),
        Method::Ftm => RGBColor(31, 119, 180),
        Method::Va => RGBColor(44, 160, 44),
    }
}

fn method_name(m: Method) -> &'static str {
    match m {
        Method::Ftw => "FTW",
        Method::Ftm => "FTM",
        Method::Va => "VA",
    }
}

/// Named series over a shared time axis.
#[derive(Debug, Clone)]
struct Series {
    t: Vec<f64>,
    lines: Vec<(String, Vec<f64>)>,
}

impl Series {
    /// One line per goal of `goals`, named as the study names its item, goal `i`'s value at
    /// each time the `i`-th of `values(row)`.
    fn per_goal<R>(
        t: Vec<f64>,
        goals: &[GoalId],
        names: &BTreeMap<GoalId, String>,
        rows: &[R],
        values: impl Fn(&R) -> &[f64],
    ) -> Self {
        let lines = goals
            .iter()
            .enumerate()
            .map(|(i, g)| {
                let name = names.get(g).cloned().unwrap_or_else(|| format!("goal {g}"));
                let line = rows
                    .iter()
                    .map(|r| values(r).get(i).copied().unwrap_or(f64::NAN))
                    .collect();
                (name, line)
            })
            .collect();
        Self { t, lines }
    }
}

/// Draws `series` into `area` with `y` as its value axis; `marks` are times drawn as
/// vertical lines.
fn lines<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    caption: &str,
    y_desc: &str,
    series: &Series,
    y: std::ops::Range<f64>,
    marks: &[f64],
) -> Drawn
where
    DB::ErrorType: 'static,
{
    let t_end = series.t.last().copied().unwrap_or(0.0).max(1e-3);
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FAMILY, 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_end, y.clone())?;
    chart
        .configure_mesh()
        .x_desc("time, s")
        .y_desc(y_desc)
        .label_style((FAMILY, 14))
        .draw()?;
    for (i, (name, values)) in series.lines.iter().enumerate() {
        let style = goal_color(i).stroke_width(2);
        let points = series.t.iter().copied().zip(values.iter().copied());
        chart
            .draw_series(LineSeries::new(points, style))?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
    }
    for &at in marks {
        let style = BLACK.stroke_width(1);
        chart
            .draw_series(DashedLineSeries::new(
                [(at, y.start), (at, y.end)],
                6,
                4,
                style,
            ))?
            .label("the turn")
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
    }
    chart
        .configure_series_labels()
        .label_font((FAMILY, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    Ok(())
}

/// Figs. 4–6: one trial's belief, probability above cumulative user cost.
#[derive(Debug, Clone)]
struct Belief {
    title: String,
    probability: Series,
    cost: Series,
}

impl Belief {
    fn of(
        trace: &TrialTrace,
        names: &BTreeMap<GoalId, String>,
        row: &TrialRow,
        item: &str,
    ) -> Self {
        let t0 = trace.steps.first().map_or(0.0, |s| s.t_s);
        let t: Vec<f64> = trace.steps.iter().map(|s| s.t_s - t0).collect();
        Self {
            title: format!(
                "reach to the {item}: {} trial {} (FTM)",
                row.participant, row.trial
            ),
            probability: Series::per_goal(t.clone(), &trace.goals, names, &trace.steps, |s| {
                &s.probability
            }),
            cost: Series::per_goal(t, &trace.goals, names, &trace.steps, |s| &s.cumulative_cost),
        }
    }

    fn caption(&self, label: &str) -> String {
        format!(
            "{label}: each goal's probability and cumulative user cost over a {} \
             (the whole trial: the reach, the grasp and the carry to the bin)",
            self.title
        )
    }
}

impl Plot for Belief {
    fn size(&self) -> (u32, u32) {
        (900, 760)
    }

    fn title(&self) -> Option<String> {
        Some(self.title.clone())
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Drawn
    where
        DB::ErrorType: 'static,
    {
        let (top, bottom) = root.split_vertically(370);
        lines(
            &top,
            "probability",
            "P(goal)",
            &self.probability,
            0.0..1.0,
            &[],
        )?;
        let most = self
            .cost
            .lines
            .iter()
            .flat_map(|(_, v)| v.iter().copied())
            .filter(|v| v.is_finite())
            .fold(0.0, f64::max);
        let top_of = if most > 0.0 { most * 1.05 } else { 1.0 };
        lines(
            &bottom,
            "cumulative user cost",
            "cost",
            &self.cost,
            0.0..top_of,
            &[],
        )
    }
}

/// Fig. 7: one reach that turns from one item to another half-way, replayed by the paper's
/// window and by full history.
#[derive(Debug, Clone)]
struct Switch {
    from: String,
    to: String,
    turn_s: f64,
    window: Series,
    full: Series,
}

impl Switch {
    /// The turn from the first goal to the last, on a library learned from seeded reaches.
    fn replay(goal_ids: Vec<GoalId>, names: &BTreeMap<GoalId, String>) -> Result<Self, Error> {
        let shelf = atmas_proto::layout::shelf_goals();
        let goals: Vec<_> = shelf
            .iter()
            .filter(|g| goal_ids.is_empty() || goal_ids.contains(&g.id))
            .cloned()
            .collect();
        let (Some(from), Some(to)) = (goals.first(), goals.last()) else {
            return Err(Error::Figure {
                figure: "fig7".into(),
                reason: "the shelf has no goals".into(),
            });
        };
        let failed = |e: atmas_cloud::Error| Error::Figure {
            figure: "fig7".into(),
            reason: e.to_string(),
        };
        let demos = ReachModel::new(1).demonstrations(&shelf, 10);
        let lib =
            library::learn("pick", 1, 0, &demos, &LearnSettings::default()).map_err(failed)?;
        let set = GoalSet::from_library(&lib).map_err(failed)?;
        let mut people = ReachModel::new(7);
        let start = people.start();
        let first = people.reach(start, from.pose.position);
        let turn = first[first.len() / 2];
        let mut path: Vec<TimedPoint> = first[..=first.len() / 2].to_vec();
        path.extend(
            people
                .reach(turn.p, to.pose.position)
                .into_iter()
                .skip(1)
                .map(|s| TimedPoint {
                    t: s.t + turn.t,
                    p: s.p,
                }),
        );
        let replay = |kind| {
            let settings = PredictorSettings {
                kind,
                ..PredictorSettings::default()
            };
            series_of(&Replay::run(&set, &path, &settings), names)
        };
        let name = |g: &atmas_proto::msg::Goal| names.get(&g.id).cloned().unwrap_or(g.name.clone());
        Ok(Self {
            from: name(from),
            to: name(to),
            turn_s: turn.t,
            window: replay(PredictorKind::Paper),
            full: replay(PredictorKind::FullHistory),
        })
    }

    fn caption(&self) -> String {
        format!(
            "Fig. 7: a reach for the {} that turns to the {} at {:.2} s: the paper's window \
             beside full history on the same trajectory",
            self.from, self.to, self.turn_s
        )
    }
}

/// A replay's posterior, one line per goal.
fn series_of(replay: &Replay, names: &BTreeMap<GoalId, String>) -> Series {
    let t = replay.rows.iter().map(|r| r.t).collect();
    Series::per_goal(t, &replay.goals, names, &replay.rows, |r| &r.posterior)
}

impl Plot for Switch {
    fn size(&self) -> (u32, u32) {
        (1200, 480)
    }

    fn title(&self) -> Option<String> {
        Some(format!("a change of mind, {} → {}", self.from, self.to))
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Drawn
    where
        DB::ErrorType: 'static,
    {
        let (left, right) = root.split_horizontally(600);
        let marks = [self.turn_s];
        lines(
            &left,
            "the paper's window (K samples, reset)",
            "P(goal)",
            &self.window,
            0.0..1.0,
            &marks,
        )?;
        lines(
            &right,
            "full history",
            "P(goal)",
            &self.full,
            0.0..1.0,
            &marks,
        )
    }
}

/// Methods along x, one slot each; a value along y.
type MethodAxes = Cartesian2d<SegmentedCoord<RangedCoordusize>, RangedCoordf64>;

/// A chart with one slot per method along x.
fn per_method<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    caption: &str,
    methods: &'a [Method],
    y_desc: &str,
    y: std::ops::Range<f64>,
) -> Result<ChartContext<'a, DB, MethodAxes>, Box<dyn std::error::Error + Send + Sync>>
where
    DB::ErrorType: 'static,
{
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FAMILY, 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        // A segmented range has a slot per value, its end included.
        .build_cartesian_2d((0..methods.len().saturating_sub(1)).into_segmented(), y)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .light_line_style(WHITE)
        .y_desc(y_desc)
        .label_style((FAMILY, 14))
        .x_label_formatter(&|v| match v {
            SegmentValue::CenterOf(i) => methods.get(*i).map_or("", |&m| method_name(m)).into(),
            _ => String::new(),
        })
        .draw()?;
    Ok(chart)
}

/// Fig. 8: trial time per method.
#[derive(Debug, Clone)]
struct Times {
    label: String,
    summaries: Vec<MethodSummary>,
}

impl Plot for Times {
    fn size(&self) -> (u32, u32) {
        (700, 520)
    }

    fn title(&self) -> Option<String> {
        None
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Drawn
    where
        DB::ErrorType: 'static,
    {
        let methods: Vec<Method> = self.summaries.iter().map(|s| s.method).collect();
        let sd = |s: &MethodSummary| {
            if s.time_sd.is_finite() {
                s.time_sd
            } else {
                0.0
            }
        };
        let top = self
            .summaries
            .iter()
            .map(|s| s.time_mean + sd(s))
            .filter(|v| v.is_finite())
            .fold(1.0, f64::max);
        let caption = format!("trial time per method, mean ± sd ({})", self.label);
        let mut chart = per_method(root, &caption, &methods, "trial time, s", 0.0..top * 1.15)?;
        chart.draw_series(self.summaries.iter().enumerate().map(|(i, s)| {
            let mut bar = Rectangle::new(
                [
                    (SegmentValue::Exact(i), 0.0),
                    (SegmentValue::Exact(i + 1), s.time_mean),
                ],
                method_color(s.method).mix(0.75).filled(),
            );
            bar.set_margin(0, 0, 30, 30);
            bar
        }))?;
        chart.draw_series(self.summaries.iter().enumerate().map(|(i, s)| {
            ErrorBar::new_vertical(
                SegmentValue::CenterOf(i),
                s.time_mean - sd(s),
                s.time_mean,
                s.time_mean + sd(s),
                BLACK.filled().stroke_width(2),
                12,
            )
        }))?;
        Ok(())
    }
}

/// One box of Fig. 9: the answers' range, quartiles and median.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Spread {
    min: f64,
    lower: f64,
    median: f64,
    upper: f64,
    max: f64,
}

impl Spread {
    fn of(mut values: Vec<f64>) -> Option<Self> {
        values.sort_by(f64::total_cmp);
        let q = |p| atmas_proto::stats::percentile(&values, p);
        Some(Self {
            min: *values.first()?,
            lower: q(0.25)?,
            median: q(0.5)?,
            upper: q(0.75)?,
            max: *values.last()?,
        })
    }
}

/// Fig. 9: the Likert answers per item and method.
#[derive(Debug, Clone)]
struct Likert {
    label: String,
    methods: Vec<Method>,
    /// Per item (q1, q2, q3), per method.
    spreads: [Vec<Option<Spread>>; 3],
}

const ITEMS: [&str; 3] = ["q1 usability", "q2 feeling of control", "q3 responsiveness"];

impl Likert {
    /// `None` when nobody answered.
    fn of(label: &str, methods: &[Method], rows: &[TrialRow]) -> Option<Self> {
        let spreads: [Vec<Option<Spread>>; 3] = std::array::from_fn(|item| {
            methods
                .iter()
                .map(|&m| {
                    let answers = rows
                        .iter()
                        .filter(|r| r.method == m)
                        .filter_map(|r| r.answers())
                        .map(|a| f64::from(a[item]))
                        .collect();
                    Spread::of(answers)
                })
                .collect()
        });
        spreads.iter().flatten().any(Option::is_some).then(|| Self {
            label: label.to_owned(),
            methods: methods.to_vec(),
            spreads,
        })
    }
}

impl Plot for Likert {
    fn size(&self) -> (u32, u32) {
        (1200, 480)
    }

    fn title(&self) -> Option<String> {
        Some(format!(
            "Likert answers, 1 strongly disagree … 7 strongly agree ({})",
            self.label
        ))
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Drawn
    where
        DB::ErrorType: 'static,
    {
        for (area, (item, spreads)) in root
            .split_evenly((1, 3))
            .iter()
            .zip(ITEMS.iter().zip(&self.spreads))
        {
            let mut chart = per_method(area, item, &self.methods, "answer", 0.5..7.5)?;
            for (i, (spread, &m)) in spreads.iter().zip(&self.methods).enumerate() {
                let Some(s) = spread else { continue };
                let mut quartiles = Rectangle::new(
                    [
                        (SegmentValue::Exact(i), s.lower - 0.05),
                        (SegmentValue::Exact(i + 1), s.upper + 0.05),
                    ],
                    method_color(m).mix(0.6).filled(),
                );
                quartiles.set_margin(0, 0, 25, 25);
                chart.draw_series([quartiles])?;
                chart.draw_series([ErrorBar::new_vertical(
                    SegmentValue::CenterOf(i),
                    s.min,
                    s.median,
                    s.max,
                    BLACK.filled().stroke_width(2),
                    12,
                )])?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dir::{ParticipantInfo, StudyInfo, StudyKind};
    use atmas_proto::msg::TraceStep;

    fn row(participant: &str, trial: u32, method: Method, target: GoalId, answers: u8) -> TrialRow {
        TrialRow {
            participant: participant.into(),
            trial,
            method,
            item: ["box", "bottle", "can"][target as usize - 1].into(),
            target,
            time_s: 30.0 + f64::from(trial),
            collisions: u64::from(trial % 2),
            success: true,
            q1: Some(answers),
            q2: Some(answers.saturating_sub(1).max(1)),
            q3: Some(7),
            predicted_at_half: None,
            changed_mind: false,
            autonomous: false,
        }
    }

    /// A belief that moves from even towards `target` over 50 steps.
    fn trace(participant: &str, trial: u32, target: GoalId) -> TrialTrace {
        let steps = (0..50)
            .map(|i| {
                let k = f64::from(i) / 49.0;
                let probability: Vec<f64> = (1..=3)
                    .map(|g| {
                        if g == target {
                            (1.0 + 2.0 * k) / 3.0
                        } else {
                            (1.0 - k) / 3.0
                        }
                    })
                    .collect();
                let cumulative_cost = (1..=3)
                    .map(|g| f64::from(i) * if g == target { 0.1 } else { 0.3 })
                    .collect();
                TraceStep {
                    t_s: 0.5 + 0.1 * f64::from(i),
                    probability,
                    cumulative_cost,
                }
            })
            .collect();
        TrialTrace {
            robot: "r1".into(),
            operator: participant.into(),
            trial,
            library_version: 1,
            goals: vec![1, 2, 3],
            steps,
            dropped: 0,
        }
    }

    fn png_size(bytes: &[u8]) -> (u32, u32, usize) {
        let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut reader = decoder.read_info().expect("a PNG");
        let mut pixels = vec![0; reader.output_buffer_size().expect("a size")];
        let info = reader.next_frame(&mut pixels).expect("a frame");
        let colours: std::collections::HashSet<&[u8]> = pixels[..info.buffer_size()]
            .chunks(info.color_type.samples())
            .collect();
        (info.width, info.height, colours.len())
    }

    #[test]
    fn every_figure_is_drawn_from_a_study_with_traces_and_answers() {
        let tmp = tempfile::tempdir().expect("a temporary directory");
        let info = StudyInfo {
            kind: StudyKind::People,
            seed: 1,
            trials_per_method: 3,
            methods: Method::ALL.to_vec(),
            participants: vec![
                ParticipantInfo {
                    id: "P01".into(),
                    seed: 1,
                    model: None,
                },
                ParticipantInfo {
                    id: "P02".into(),
                    seed: 2,
                    model: None,
                },
            ],
        };
        let study = StudyDir::create(&tmp.path().join("study"), &info).expect("created");
        let mut rows = Vec::new();
        for p in ["P01", "P02"] {
            for (i, method) in Method::ALL.into_iter().enumerate() {
                for target in 1..=3 {
                    let trial = (i * 3) as u32 + target;
                    let r = row(p, trial, method, target, 3 + i as u8);
                    study.append(&r).expect("appended");
                    study
                        .write_trace(p, &trace(p, trial, target))
                        .expect("kept");
                    rows.push(r);
                }
            }
        }
        let report = Report::new(&info, &rows).expect("a report");
        let out = tmp.path().join("report");
        let figures = draw_all(&study, &report, &rows, &out).expect("drawn");
        let stems: Vec<&str> = figures.iter().map(|f| f.stem.as_str()).collect();
        assert_eq!(stems, ["fig4", "fig5", "fig6", "fig7", "fig8", "fig9"]);
        for (figure, size, words) in [
            (
                "fig4",
                (900, 760),
                &["reach to the box", "P01 trial 4", "cumulative user cost"][..],
            ),
            ("fig6", (900, 760), &["reach to the can", "probability"]),
            (
                "fig7",
                (1200, 480),
                &["full history", "window (K samples, reset)", "box", "can"],
            ),
            (
                "fig8",
                (700, 520),
                &["FTW", "FTM", "VA", "trial time, s", "2 participants"],
            ),
            (
                "fig9",
                (1200, 480),
                &["q1 usability", "q3 responsiveness", "answer"],
            ),
        ] {
            let svg = std::fs::read_to_string(out.join(format!("{figure}.svg"))).expect("an SVG");
            for word in words {
                assert!(svg.contains(word), "{figure}.svg says {word:?}");
            }
            let png = std::fs::read(out.join(format!("{figure}.png"))).expect("a PNG");
            let (w, h, colours) = png_size(&png);
            assert_eq!((w, h), size, "{figure}.png");
            // Text, axes and coloured series, not a blank page.
            assert!(colours > 20, "{figure}.png has {colours} colours");
        }
        let md = report.markdown(&figures);
        assert!(md.contains("![fig8](fig8.png)"), "{md}");
        assert!(md.contains("Fig. 9: Likert answers"), "{md}");
    }

    /// A study of one participant `id` with one trial of each method.
    fn one_trial_each(kind: StudyKind, id: &str) -> StudyInfo {
        StudyInfo {
            kind,
            seed: 1,
            trials_per_method: 1,
            methods: Method::ALL.to_vec(),
            participants: vec![ParticipantInfo {
                id: id.into(),
                seed: 1,
                model: None,
            }],
        }
    }

    #[test]
    fn a_trace_file_that_is_not_a_trace_stops_the_figures_with_its_name() {
        let tmp = tempfile::tempdir().expect("a temporary directory");
        let info = one_trial_each(StudyKind::People, "P01");
        let study = StudyDir::create(&tmp.path().join("study"), &info).expect("created");
        let rows: Vec<TrialRow> = Method::ALL
            .into_iter()
            .zip(1..)
            .map(|(m, trial)| row("P01", trial, m, 2, 4))
            .collect();
        let ftm = rows
            .iter()
            .find(|r| r.method == Method::Ftm)
            .expect("an FTM trial");
        let mut bad = trace("P01", ftm.trial, 2);
        bad.steps[0].probability.pop();
        study.write_trace("P01", &bad).expect("written as it is");
        let report = Report::new(&info, &rows).expect("a report");
        let drawn = draw_all(&study, &report, &rows, &tmp.path().join("report"));
        match drawn {
            Err(Error::Format { path, .. }) => {
                assert!(
                    path.ends_with(format!("P01-{:03}.json", ftm.trial)),
                    "{}",
                    path.display()
                )
            }
            other => panic!("expected the trace's format error, got {other:?}"),
        }
    }

    #[test]
    fn without_answers_or_ftm_traces_only_the_replay_and_the_times_are_drawn() {
        let tmp = tempfile::tempdir().expect("a temporary directory");
        let info = one_trial_each(StudyKind::Simulated, "S01");
        let study = StudyDir::create(&tmp.path().join("study"), &info).expect("created");
        let rows: Vec<TrialRow> = Method::ALL
            .into_iter()
            .zip(1..)
            .map(|(m, trial)| TrialRow {
                q1: None,
                q2: None,
                q3: None,
                ..row("S01", trial, m, 2, 1)
            })
            .collect();
        let report = Report::new(&info, &rows).expect("a report");
        let figures = draw_all(&study, &report, &rows, tmp.path()).expect("drawn");
        let stems: Vec<&str> = figures.iter().map(|f| f.stem.as_str()).collect();
        assert_eq!(stems, ["fig7", "fig8"]);
    }
}
