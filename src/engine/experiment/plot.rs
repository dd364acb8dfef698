//! Figures drawn with plotters: mean lines, a band of one standard deviation,
//! the optimal line where the paper has one, legend and axis titles. The font
//! ships in the repository, so no system font library is needed.

use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::prelude::*;

use super::{Figure, FigureData};
use crate::engine::run::{Point, Series};

const FONT: &str = "sans-serif";
const SIZE: (u32, u32) = (1000, 620);
/// More points than this are averaged in windows so that the lines stay legible.
const MAX_PLOTTED_POINTS: usize = 500;

type DrawError = Box<dyn std::error::Error + Send + Sync>;

fn register_font() -> Result<(), DrawError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        let bytes = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");
        plotters::style::register_font(FONT, FontStyle::Normal, bytes).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err("the shipped font could not be loaded".into())
    }
}

/// Draws a figure to `path`: SVG or PNG by the file's extension.
pub fn draw(data: &FigureData, path: &Path) -> Result<(), DrawError> {
    let p = data.protocol;
    let title = match data.figure {
        Figure::Fig2 => format!(
            "Figure 2: fixed factory, {}-component tasks, {} runs, prior from {} tasks",
            p.task_size, p.runs, p.prior_tasks
        ),
        Figure::Fig3 | Figure::Fig4 => format!(
            "Figure {}: accumulating state priors, {}-component tasks, {} runs",
            if data.figure == Figure::Fig3 { 3 } else { 4 },
            p.task_size,
            p.runs
        ),
        Figure::Fig6 => format!(
            "Figure 6: modified factory, {}-component tasks, {} runs, priors from {} tasks",
            p.task_size, p.runs, p.prior_tasks
        ),
        Figure::Features => format!(
            "Features chosen by prior entropy: modified factory, {}-component tasks, {} runs, priors from {} tasks",
            p.task_size, p.runs, p.prior_tasks
        ),
        Figure::Demos => format!(
            "Priors from {} demonstrations or policies: fixed factory, {}-component tasks, {} runs",
            p.prior_tasks, p.task_size, p.runs
        ),
    };
    let x_label = if data.figure.x_is_episode() {
        "episode"
    } else {
        "prior tasks"
    };
    draw_curves(
        &title,
        x_label,
        data.figure.x_is_episode(),
        &data.series,
        path,
    )
}

/// Draws curves (a figure's, or one run's) to `path`: SVG or PNG by extension.
pub fn draw_curves(
    title: &str,
    x_label: &str,
    log_x: bool,
    series: &[Series],
    path: &Path,
) -> Result<(), DrawError> {
    register_font()?;
    let curves = Curves {
        title,
        x_label,
        series,
        log_x,
    };
    match path.extension().and_then(|e| e.to_str()) {
        Some("svg") => curves.draw(SVGBackend::new(path, SIZE).into_drawing_area()),
        Some("png") => curves.draw(BitMapBackend::new(path, SIZE).into_drawing_area()),
        _ => Err(format!("{}: plots are .svg or .png", path.display()).into()),
    }
}

struct Curves<'a> {
    title: &'a str,
    x_label: &'a str,
    series: &'a [Series],
    log_x: bool,
}

impl Curves<'_> {
    fn draw<DB: DrawingBackend>(&self, area: DrawingArea<DB, Shift>) -> Result<(), DrawError>
    where
        DB::ErrorType: 'static,
    {
        area.fill(&WHITE)?;
        let (x_min, x_max) = self
            .series
            .iter()
            .flat_map(|s| &s.points)
            .fold((usize::MAX, 0), |(lo, hi), p| (lo.min(p.x), hi.max(p.x)));
        if x_min > x_max {
            return Err("nothing to plot".into());
        }
        let x_range = x_min as f64..x_max.max(x_min + 1) as f64;
        // Episode curves change fastest early on: a log axis shows that phase.
        if self.log_x && x_min >= 1 {
            self.draw_with_x(&area, x_range.log_scale())
        } else {
            self.draw_with_x(&area, x_range)
        }
    }

    fn draw_with_x<DB, X>(&self, area: &DrawingArea<DB, Shift>, x_range: X) -> Result<(), DrawError>
    where
        DB: DrawingBackend,
        DB::ErrorType: 'static,
        X: AsRangedCoord<Value = f64>,
        X::CoordDescType: ValueFormatter<f64>,
    {
        let plotted: Vec<(&str, Vec<Point>)> = self
            .series
            .iter()
            .map(|s| (s.method.as_str(), thin(&s.points, self.log_x)))
            .collect();
        let (y_min, y_max) = plotted
            .iter()
            .flat_map(|(_, points)| points)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p.mean - p.std), hi.max(p.mean + p.std))
            });
        let margin = ((y_max - y_min) * 0.05).max(1.0);
        let mut chart = ChartBuilder::on(area)
            .caption(self.title, (FONT, 20))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(90)
            .build_cartesian_2d(x_range, (y_min - margin)..(y_max + margin))?;
        chart
            .configure_mesh()
            .x_desc(self.x_label)
            .y_desc("reward per episode")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&|y| format!("{y:.0}"))
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 16))
            .draw()?;
        for (i, (method, points)) in plotted.iter().enumerate() {
            let color = if *method == "optimal" {
                BLACK.to_rgba()
            } else {
                Palette99::pick(i).to_rgba()
            };
            let band: Vec<(f64, f64)> = points
                .iter()
                .map(|p| (p.x as f64, p.mean + p.std))
                .chain(points.iter().rev().map(|p| (p.x as f64, p.mean - p.std)))
                .collect();
            chart.draw_series(std::iter::once(Polygon::new(
                band,
                color.mix(0.15).filled(),
            )))?;
            let line = points.iter().map(|p| (p.x as f64, p.mean));
            chart
                .draw_series(LineSeries::new(line, color.stroke_width(2)))?
                .label(*method)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(3))
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FONT, 15))
            .draw()?;
        area.present()?;
        Ok(())
    }
}

/// Averages neighbouring points down to about [`MAX_PLOTTED_POINTS`] bins,
/// equal in x or in log x; each bin is drawn at its last x.
fn thin(points: &[Point], log_x: bool) -> Vec<Point> {
    let x_max = points.iter().map(|p| p.x).max().unwrap_or(1).max(2) as f64;
    let bin = |p: &Point| -> usize {
        let fraction = if log_x {
            (p.x.max(1) as f64).ln() / x_max.ln()
        } else {
            p.x as f64 / x_max
        };
        (fraction * MAX_PLOTTED_POINTS as f64) as usize
    };
    points
        .chunk_by(|a, b| bin(a) == bin(b))
        .map(|chunk| {
            let n = chunk.len() as f64;
            Point {
                x: chunk[chunk.len() - 1].x,
                mean: chunk.iter().map(|p| p.mean).sum::<f64>() / n,
                std: chunk.iter().map(|p| p.std).sum::<f64>() / n,
                runs: chunk[0].runs,
            }
        })
        .collect()
}
