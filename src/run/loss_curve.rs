//! The loss-curve PNG of a run: each stage's GM and GD over the training steps (log-scale y), and beside
//! them each stage's validation ADD(-S)@0.1d and Proj2D@5px with the step of the best checkpoint.

use crate::draw::plot::{plot_error, register_font, PALETTE};
use crate::error::Result;
use crate::run::run_dir::{is_new_best, MetricsRecord};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// One curve of the plot.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// 0-based cascade stage.
    pub stage: usize,
    /// Legend text, e.g. "stage 1 GM".
    pub name: String,
    /// The first of its stage's pair (GM, or ADD(-S)@0.1d), drawn bold; the second is drawn light.
    pub primary: bool,
    /// (step, value) points.
    pub points: Vec<(f64, f64)>,
}

/// Two series a stage, named "stage N KIND" after `kinds`, from the (step, per-stage value pairs) that
/// `pick` reads of a record; values `keep` refuses are left out and curves with no point dropped.
fn pair_series(
    records: &[MetricsRecord],
    kinds: [&str; 2],
    pick: impl Fn(&MetricsRecord) -> Option<(u64, Vec<[f64; 2]>)>,
    keep: impl Fn(f64) -> bool,
) -> Vec<Series> {
    let mut series: Vec<Series> = Vec::new();
    for (step, stages) in records.iter().filter_map(pick) {
        for (i, pair) in stages.into_iter().enumerate() {
            while series.len() < 2 * (i + 1) {
                let n = series.len();
                let name = format!("stage {} {}", n / 2 + 1, kinds[n % 2]);
                series.push(Series { stage: n / 2, name, primary: n.is_multiple_of(2), points: Vec::new() });
            }
            for (k, v) in pair.into_iter().enumerate() {
                if keep(v) {
                    series[2 * i + k].points.push((step as f64, v));
                }
            }
        }
    }
    series.retain(|s| !s.points.is_empty());
    series
}

/// The GM and GD curves of every stage from the training records (non-positive values are left out, the
/// axis being logarithmic; curves with no point are dropped).
pub fn loss_series(records: &[MetricsRecord]) -> Vec<Series> {
    let pick = |r: &MetricsRecord| match r {
        MetricsRecord::Train { step, stages, .. } => {
            Some((*step, stages.iter().map(|s| [s.gm, s.gd]).collect()))
        }
        MetricsRecord::Validation { .. } => None,
    };
    pair_series(records, ["GM", "GD"], pick, |v| v > 0.0 && v.is_finite())
}

/// The validation scores of every stage from the validation records: ADD(-S)@0.1d and Proj2D@5px in %.
pub fn validation_series(records: &[MetricsRecord]) -> Vec<Series> {
    let pick = |r: &MetricsRecord| match r {
        MetricsRecord::Validation { step, stages, .. } => {
            Some((*step, stages.iter().map(|s| [100.0 * s.add_01d, 100.0 * s.proj2d_5px]).collect()))
        }
        MetricsRecord::Train { .. } => None,
    };
    pair_series(records, ["ADD(-S)@0.1d", "Proj2D@5px"], pick, f64::is_finite)
}

/// The ticks of a log axis over [lo, hi]: 1, 2 and 5 times the powers of ten inside it, or every
/// whole multiple of them where those give fewer than three.
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let ticks = |multiples: &[f64]| -> Vec<f64> {
        let (first, last) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
        (first..=last)
            .flat_map(|e| multiples.iter().map(move |m| m * 10f64.powi(e)))
            .filter(|v| (lo..=hi).contains(v))
            .collect()
    };
    let coarse = ticks(&[1.0, 2.0, 5.0]);
    if coarse.len() >= 3 {
        coarse
    } else {
        ticks(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0])
    }
}

/// The step of the best validation (the highest score, the earliest of equals), if any.
fn best_step(records: &[MetricsRecord]) -> Option<u64> {
    let mut best: Option<(f64, u64)> = None;
    for r in records {
        if let MetricsRecord::Validation { step, score, .. } = r {
            if is_new_best(best.map(|(b, _)| b), *score) {
                best = Some((*score, *step));
            }
        }
    }
    best.map(|(_, step)| step)
}

/// The step range of `series` (0..1 for none; widened to one step for one point).
fn step_range(series: &[Series]) -> (f64, f64) {
    let steps = series.iter().flat_map(|s| s.points.iter().map(|p| p.0));
    let (x0, x1) = steps.fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(x), b.max(x)));
    if x0 > x1 {
        (0.0, 1.0)
    } else if x1 <= x0 {
        (x0, x0 + 1.0)
    } else {
        (x0, x1)
    }
}

/// The line of a series: its name, its points and its stage's colour, bold for the first of the stage's
/// pair and light for the second.
fn line(s: &Series) -> Line {
    let color = PALETTE[s.stage % PALETTE.len()];
    let style = if s.primary { color.stroke_width(2) } else { color.mix(0.5).stroke_width(1) };
    (s.name.clone(), s.points.clone(), style)
}

fn draw_loss_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    series: &[Series],
    (x0, x1): (f64, f64),
) -> Result<()> {
    let values = series.iter().flat_map(|s| s.points.iter().map(|p| p.1));
    let (y0, y1) = values.fold((f64::MAX, f64::MIN), |(a, b), y| (a.min(y), b.max(y)));
    let (y0, y1) = if y0 > y1 { (0.1, 1.0) } else { (y0, y1) };
    let (y0, y1) = if y1 / y0 < 10.0 { (y0 / 2.0, y1 * 2.0) } else { (y0 * 0.9, y1 * 1.1) };
    let mut chart = ChartBuilder::on(area)
        .caption("training loss per stage", ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(64)
        .build_cartesian_2d(x0..x1, (y0..y1).log_scale().with_key_points(log_ticks(y0, y1)))
        .map_err(plot_error)?;
    chart
        .configure_mesh()
        .x_desc("step")
        .y_desc("loss (radius units)")
        .light_line_style(RGBColor(244, 244, 244))
        .label_style(("sans-serif", 14))
        .y_label_formatter(&|v| format!("{}", (v * 1e6).round() / 1e6))
        .x_label_formatter(&|v| format!("{v:.0}"))
        .draw()
        .map_err(plot_error)?;
    draw_lines(&mut chart, series.iter().map(line).collect())
}

fn draw_validation_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    series: &[Series],
    best: Option<u64>,
    (x0, x1): (f64, f64),
) -> Result<()> {
    let mut chart = ChartBuilder::on(area)
        .caption("validation per stage", ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(48)
        .build_cartesian_2d(x0..x1, 0.0..100.0)
        .map_err(plot_error)?;
    chart
        .configure_mesh()
        .x_desc("step")
        .y_desc("recall (%)")
        .light_line_style(RGBColor(244, 244, 244))
        .label_style(("sans-serif", 14))
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| format!("{v:.0}"))
        .draw()
        .map_err(plot_error)?;
    let best = best.map(|step| {
        let x = step as f64;
        (format!("best (step {step})"), vec![(x, 0.0), (x, 100.0)], RGBColor(120, 120, 120).stroke_width(1))
    });
    draw_lines(&mut chart, best.into_iter().chain(series.iter().map(line)).collect())
}

/// A line of a panel: its legend, its points and its style.
type Line = (String, Vec<(f64, f64)>, ShapeStyle);

/// Draws each line and, when there is one, the legend box.
fn draw_lines<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<
        'a,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, impl Ranged<ValueType = f64>>,
    >,
    lines: Vec<Line>,
) -> Result<()> {
    for (name, points, style) in &lines {
        let style = *style;
        chart
            .draw_series(LineSeries::new(points.iter().copied(), style))
            .map_err(plot_error)?
            .label(name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
    }
    if !lines.is_empty() {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(plot_error)?;
    }
    Ok(())
}

/// Draws the loss curves of `records` into a `width`×`height` RGB buffer, with the validation scores in a
/// panel on the right (its right 40 %, over the same steps) when there are any.
pub fn render_loss_curve(records: &[MetricsRecord], width: u32, height: u32) -> Result<image::RgbImage> {
    register_font()?;
    let losses = loss_series(records);
    let validation = validation_series(records);
    let mut buf = vec![255u8; (width * height * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_error)?;
        let steps = step_range(&[losses.as_slice(), validation.as_slice()].concat());
        if validation.is_empty() {
            draw_loss_panel(&root, &losses, steps)?;
        } else {
            let (left, right) = root.split_horizontally(width * 3 / 5);
            draw_loss_panel(&left, &losses, steps)?;
            draw_validation_panel(&right, &validation, best_step(records), steps)?;
        }
        root.present().map_err(plot_error)?;
    }
    image::RgbImage::from_raw(width, height, buf).ok_or_else(|| plot_error("buffer size"))
}

/// Writes the loss-curve PNG of `records` to `path` atomically (800×500, or 1300×500 with validation
/// scores).
pub fn write_loss_curve(records: &[MetricsRecord], path: &Path) -> Result<()> {
    let validated = records.iter().any(|r| matches!(r, MetricsRecord::Validation { .. }));
    let width = if validated { 1300 } else { 800 };
    crate::util::fs::write_png(path, &render_loss_curve(records, width, 500)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::loss::StageLoss;
    use crate::run::run_dir::StageScore;

    fn record(step: u64, gm: f64, gd: f64) -> MetricsRecord {
        MetricsRecord::Train {
            epoch: 0,
            step,
            lr: 1e-4,
            loss: 0.0,
            stages: vec![StageLoss { gm, gd, re_deg: 0.0 }, StageLoss { gm: gm / 2.0, gd: 0.0, re_deg: 0.0 }],
            samples_per_s: 1.0,
            data_wait: 0.0,
        }
    }

    #[test]
    fn series_per_stage_skip_non_positive() {
        let recs: Vec<_> = (1..=5).map(|s| record(s, 1.0 / s as f64, 0.1)).collect();
        let series = loss_series(&recs);
        let names: Vec<&str> = series.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["stage 1 GM", "stage 1 GD", "stage 2 GM"]);
        assert_eq!(series[2].stage, 1);
        assert_eq!(series[2].points[1], (2.0, 0.25));
    }

    #[test]
    fn log_axis_ticks_are_round_and_at_least_three() {
        let round = |v: &[f64]| v.iter().map(|x| (x * 1e6).round() / 1e6).collect::<Vec<f64>>();
        assert_eq!(round(&log_ticks(0.15, 2.5)), [0.2, 0.5, 1.0, 2.0]);
        assert_eq!(
            round(&log_ticks(0.003, 40.0)),
            [0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0]
        );
        assert_eq!(round(&log_ticks(0.22, 0.48)), [0.3, 0.4]);
        assert_eq!(round(&log_ticks(0.11, 0.58)), [0.2, 0.3, 0.4, 0.5]);
    }

    fn validation(step: u64, add: [f64; 2], score: f64) -> MetricsRecord {
        let stage = |a: f64| StageScore { add_01d: a, proj2d_5px: a / 2.0, re_deg: 1.0, te_mm: 1.0 };
        MetricsRecord::Validation {
            epoch: 0,
            step,
            initial: stage(0.0),
            stages: vec![stage(add[0]), stage(add[1])],
            score,
        }
    }

    #[test]
    fn validation_series_per_stage_in_percent_and_the_best_step() {
        let recs = [
            record(5, 1.0, 0.1),
            validation(10, [0.2, 0.4], 0.6),
            validation(20, [0.5, 0.3], 0.45),
            validation(30, [0.1, 0.4], 0.6),
        ];
        let series = validation_series(&recs);
        let names: Vec<&str> = series.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(
            names,
            ["stage 1 ADD(-S)@0.1d", "stage 1 Proj2D@5px", "stage 2 ADD(-S)@0.1d", "stage 2 Proj2D@5px"]
        );
        assert_eq!(series[0].points, [(10.0, 20.0), (20.0, 50.0), (30.0, 10.0)]);
        assert_eq!(series[3].points[1], (20.0, 15.0));
        assert_eq!(best_step(&recs), Some(10), "the earliest of equal scores");
        assert_eq!(best_step(&recs[..1]), None);
    }

    #[test]
    fn renders_lines_and_text() {
        let recs: Vec<_> = (1..=50).map(|s| record(s, 1.0 / s as f64, 0.05)).collect();
        let img = render_loss_curve(&recs, 400, 300).expect("plot");
        let blue = img.pixels().filter(|p| p.0 == [31, 119, 180]).count();
        let dark = img.pixels().filter(|p| p.0.iter().all(|&c| c < 80)).count();
        assert!(blue > 100, "stage-1 GM line drawn ({blue} px)");
        assert!(dark > 200, "axes and labels drawn ({dark} px)");
        // With validation records the right 40 % shows them: stage 2's red ADD(-S) line is drawn there.
        let mut recs = recs;
        recs.extend((1..=5).map(|k| validation(10 * k, [0.1 * k as f64, 0.15 * k as f64], 0.0)));
        let img = render_loss_curve(&recs, 1000, 400).expect("plot");
        let red_right = img.enumerate_pixels().filter(|(x, _, p)| *x > 600 && p.0 == [214, 39, 40]).count();
        assert!(red_right > 100, "validation lines drawn in the right panel ({red_right} px)");
        let dir = tempfile::tempdir().expect("tmp");
        let size = |recs: &[MetricsRecord]| {
            write_loss_curve(recs, &dir.path().join("loss.png")).expect("write");
            image::image_dimensions(dir.path().join("loss.png")).expect("png")
        };
        assert_eq!((size(&recs[..50]), size(&recs)), ((800, 500), (1300, 500)));
    }
}
