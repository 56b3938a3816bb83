//! The loss-curve PNG of a run: each stage's GM and GD over the training steps, log-scale y, labelled axes.

use crate::draw::plot::{plot_error, register_font, PALETTE};
use crate::error::Result;
use crate::run::run_dir::MetricsRecord;
use plotters::prelude::*;
use std::path::Path;

/// One curve of the plot.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// 0-based cascade stage.
    pub stage: usize,
    /// Legend text, e.g. "stage 1 GM".
    pub name: String,
    /// (step, value) points.
    pub points: Vec<(f64, f64)>,
}

/// The GM and GD curves of every stage from the training records (non-positive values are left out, the
/// axis being logarithmic; curves with no point are dropped).
pub fn loss_series(records: &[MetricsRecord]) -> Vec<Series> {
    let mut series: Vec<Series> = Vec::new();
    for r in records {
        if let MetricsRecord::Train { step, stages, .. } = r {
            for (i, s) in stages.iter().enumerate() {
                while series.len() < 2 * (i + 1) {
                    let n = series.len();
                    let name = format!("stage {} {}", n / 2 + 1, ["GM", "GD"][n % 2]);
                    series.push(Series { stage: n / 2, name, points: Vec::new() });
                }
                for (k, v) in [s.gm, s.gd].into_iter().enumerate() {
                    if v > 0.0 && v.is_finite() {
                        series[2 * i + k].points.push((*step as f64, v));
                    }
                }
            }
        }
    }
    series.retain(|s| !s.points.is_empty());
    series
}

/// Draws the loss curves of `records` into a `width`×`height` RGB buffer.
pub fn render_loss_curve(records: &[MetricsRecord], width: u32, height: u32) -> Result<image::RgbImage> {
    register_font()?;
    let series = loss_series(records);
    let mut buf = vec![255u8; (width * height * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_error)?;
        let pts = series.iter().flat_map(|s| s.points.iter());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(x, y) in pts {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if x0 > x1 {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.1, 1.0);
        }
        if x1 <= x0 {
            x1 = x0 + 1.0;
        }
        let (y0, y1) = if y1 / y0 < 10.0 { (y0 / 2.0, y1 * 2.0) } else { (y0 * 0.9, y1 * 1.1) };
        let mut chart = ChartBuilder::on(&root)
            .caption("training loss per stage", ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(64)
            .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
            .map_err(plot_error)?;
        chart
            .configure_mesh()
            .x_desc("step")
            .y_desc("loss (radius units)")
            .label_style(("sans-serif", 14))
            .y_labels(6)
            .y_label_formatter(&|v| {
                if *v >= 10.0 {
                    format!("{v:.0}")
                } else if *v >= 1.0 {
                    format!("{v:.1}")
                } else {
                    format!("{v:.3}")
                }
            })
            .x_label_formatter(&|v| format!("{v:.0}"))
            .draw()
            .map_err(plot_error)?;
        for s in &series {
            let color = PALETTE[s.stage % PALETTE.len()];
            let style =
                if s.name.ends_with("GM") { color.stroke_width(2) } else { color.mix(0.5).stroke_width(1) };
            chart
                .draw_series(LineSeries::new(s.points.iter().copied(), style))
                .map_err(plot_error)?
                .label(s.name.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        }
        if !series.is_empty() {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 14))
                .draw()
                .map_err(plot_error)?;
        }
        root.present().map_err(plot_error)?;
    }
    image::RgbImage::from_raw(width, height, buf).ok_or_else(|| plot_error("buffer size"))
}

/// Writes the loss-curve PNG of `records` to `path` atomically (800×500).
pub fn write_loss_curve(records: &[MetricsRecord], path: &Path) -> Result<()> {
    crate::util::fs::write_png(path, &render_loss_curve(records, 800, 500)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::loss::StageLoss;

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
    fn renders_lines_and_text() {
        let recs: Vec<_> = (1..=50).map(|s| record(s, 1.0 / s as f64, 0.05)).collect();
        let img = render_loss_curve(&recs, 400, 300).expect("plot");
        let blue = img.pixels().filter(|p| p.0 == [31, 119, 180]).count();
        let dark = img.pixels().filter(|p| p.0.iter().all(|&c| c < 80)).count();
        assert!(blue > 100, "stage-1 GM line drawn ({blue} px)");
        assert!(dark > 200, "axes and labels drawn ({dark} px)");
    }
}
