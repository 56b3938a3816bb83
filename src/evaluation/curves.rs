//! Recall curves: the share of target instances whose error is under each threshold, for ADD(-S) against
//! the object diameter and in millimetres and for Proj2D in pixels; the 6D detection task's average precision
//! at each of its thresholds of MSSD, MSPD and MSSD in mm; and the figure that draws a kind's panels beside
//! each other (`recall.png` and `detection.png` of an evaluation, `stages.png` of a trained model's).

use super::{InstanceResult, Report};
use crate::draw::plot::{plot_error, register_font, PALETTE};
use crate::error::Result;
use crate::metrics::{fraction_thresholds, mspd_thresholds, mssd_mm_thresholds};
use plotters::prelude::*;
use std::path::Path;

/// Thresholds per curve: 0 and 100 equal steps up to the axis's end.
const STEPS: usize = 100;
/// The first legend entry's height below the title, and the spacing of entries, px.
const LEGEND_TOP: i32 = 40;
const LEGEND_LINE: i32 = 17;

/// The error a curve is drawn over, and its thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CurveAxis {
    /// ADD(-S) under k times the diameter, k from 0 to 0.2.
    Diameter,
    /// ADD(-S) under t mm, t from 0 to 100 (the area under it is the VOCap AUC up to 0.1 m).
    Millimetres,
    /// Proj2D under t px, t from 0 to 20.
    Pixels,
}

impl CurveAxis {
    /// The three axes, in the figure's order.
    pub const ALL: [CurveAxis; 3] = [CurveAxis::Diameter, CurveAxis::Millimetres, CurveAxis::Pixels];

    /// The threshold of step `i` of `STEPS` (exact where the report's tables take theirs: 0.02, 0.05 and
    /// 0.1 diameter, 2, 5 and 10 px).
    pub fn threshold(self, i: usize) -> f64 {
        let i = i as f64;
        match self {
            CurveAxis::Diameter => i / 500.0,
            CurveAxis::Millimetres => i,
            CurveAxis::Pixels => i / 5.0,
        }
    }

    /// Whether `inst` (of an object of diameter `diameter`) is under `threshold`, as the report counts it: an
    /// instance without an estimate never is.
    fn passes(self, inst: &InstanceResult, diameter: f64, threshold: f64) -> bool {
        match self {
            CurveAxis::Diameter => inst.ad.is_some_and(|ad| ad < threshold * diameter),
            CurveAxis::Millimetres => inst.ad.is_some_and(|ad| ad < threshold),
            CurveAxis::Pixels => inst.errors.is_some_and(|e| e.proj < threshold),
        }
    }

    fn title(self) -> &'static str {
        match self {
            CurveAxis::Diameter => "ADD(-S)",
            CurveAxis::Millimetres => "ADD(-S) in mm (area: the AUC)",
            CurveAxis::Pixels => "Proj2D",
        }
    }

    fn x_desc(self) -> &'static str {
        match self {
            CurveAxis::Diameter => "threshold (× diameter)",
            CurveAxis::Millimetres => "threshold (mm)",
            CurveAxis::Pixels => "threshold (px)",
        }
    }

    /// The thresholds the report's tables give, drawn as grey vertical lines.
    fn marks(self) -> &'static [f64] {
        match self {
            CurveAxis::Diameter => &[0.02, 0.05, 0.1],
            CurveAxis::Millimetres => &[],
            CurveAxis::Pixels => &[2.0, 5.0, 10.0],
        }
    }
}

/// The error a 6D detection curve is drawn over: the average precision (%) at each BOP'24 threshold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DetectionAxis {
    /// MSSD under 0.05 … 0.5 of the diameter (mAP_MSSD is the curve's mean).
    Mssd,
    /// MSPD under 5 … 50 px at 640 px wide.
    Mspd,
    /// MSSD under 2 … 20 mm.
    MssdMm,
}

impl DetectionAxis {
    /// The three axes, in the figure's order.
    pub const ALL: [DetectionAxis; 3] = [DetectionAxis::Mssd, DetectionAxis::Mspd, DetectionAxis::MssdMm];

    /// The thresholds, in the unit of the axis, as the scores take them.
    pub fn thresholds(self) -> [f64; 10] {
        match self {
            DetectionAxis::Mssd => fraction_thresholds(),
            DetectionAxis::Mspd => mspd_thresholds(),
            DetectionAxis::MssdMm => mssd_mm_thresholds(),
        }
    }

    /// An object's average precisions (%) at the thresholds of this axis.
    fn precisions(self, ap: &super::Bop24Curves) -> &[f64] {
        match self {
            DetectionAxis::Mssd => &ap.mssd,
            DetectionAxis::Mspd => &ap.mspd,
            DetectionAxis::MssdMm => &ap.mssd_mm,
        }
    }
}

/// What a panel draws: recall over one of the targets' errors, or the 6D detection AP over one of its.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PanelAxis {
    /// Recall (%), `STEPS + 1` points from threshold 0.
    Recall(CurveAxis),
    /// Average precision (%) at the task's ten thresholds.
    Precision(DetectionAxis),
}

impl PanelAxis {
    fn title(self) -> &'static str {
        match self {
            PanelAxis::Recall(a) => a.title(),
            PanelAxis::Precision(DetectionAxis::Mssd) => "MSSD (their mean: mAP_MSSD)",
            PanelAxis::Precision(DetectionAxis::Mspd) => "MSPD (their mean: mAP_MSPD)",
            PanelAxis::Precision(DetectionAxis::MssdMm) => "MSSD in mm (their mean: mAP_MSSD mm)",
        }
    }

    fn x_desc(self) -> &'static str {
        match self {
            PanelAxis::Recall(a) => a.x_desc(),
            PanelAxis::Precision(DetectionAxis::Mssd) => "threshold (× diameter)",
            PanelAxis::Precision(DetectionAxis::Mspd) => "threshold (px at 640 px wide)",
            PanelAxis::Precision(DetectionAxis::MssdMm) => "threshold (mm)",
        }
    }

    fn y_desc(self) -> &'static str {
        match self {
            PanelAxis::Recall(_) => "recall (%)",
            PanelAxis::Precision(_) => "average precision (%)",
        }
    }

    /// The thresholds its curves' points are at.
    fn thresholds(self) -> Vec<f64> {
        match self {
            PanelAxis::Recall(a) => (0..=STEPS).map(|i| a.threshold(i)).collect(),
            PanelAxis::Precision(a) => a.thresholds().to_vec(),
        }
    }

    /// The largest threshold drawn.
    fn x_max(self) -> f64 {
        match self {
            PanelAxis::Recall(a) => a.threshold(STEPS),
            PanelAxis::Precision(a) => a.thresholds()[9],
        }
    }

    fn marks(self) -> &'static [f64] {
        match self {
            PanelAxis::Recall(a) => a.marks(),
            PanelAxis::Precision(_) => &[],
        }
    }

    /// A tick label: two decimals for fractions of the diameter, none otherwise.
    fn tick(self, v: f64) -> String {
        match self {
            PanelAxis::Recall(CurveAxis::Diameter) | PanelAxis::Precision(DetectionAxis::Mssd) => {
                format!("{v:.2}")
            }
            _ => format!("{v:.0}"),
        }
    }
}

/// One curve: its legend and the recall (%) at each threshold of its axis, `STEPS + 1` points, or the
/// average precision (%) at each of the 6D detection task's.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    /// Legend text.
    pub label: String,
    /// (threshold, recall or average precision in %), the thresholds rising.
    pub points: Vec<(f64, f64)>,
    /// Drawn thick and black (the mean over objects).
    pub emphasis: bool,
}

/// The curves of one axis.
#[derive(Debug, Clone, PartialEq)]
pub struct CurvePanel {
    /// The error and thresholds.
    pub axis: PanelAxis,
    /// Its curves, in legend order.
    pub curves: Vec<Curve>,
}

/// Recall (%) at every threshold of `axis` over `items` (instances with their object's diameter).
fn recall_points(axis: CurveAxis, items: &[(&InstanceResult, f64)]) -> Vec<(f64, f64)> {
    (0..=STEPS)
        .map(|i| {
            let t = axis.threshold(i);
            let hits = items.iter().filter(|(inst, d)| axis.passes(inst, *d, t)).count();
            let pct = if items.is_empty() { 0.0 } else { 100.0 * hits as f64 / items.len() as f64 };
            (t, pct)
        })
        .collect()
}

/// The per-object curves of `report` on `axis`, in object order, each labelled as the report's table does.
fn object_curves(report: &Report, axis: CurveAxis) -> Vec<Curve> {
    report
        .objects
        .iter()
        .map(|(&id, obj)| {
            let items: Vec<(&InstanceResult, f64)> =
                report.instances.iter().filter(|i| i.obj_id == id).map(|i| (i, obj.diameter)).collect();
            let star = if obj.symmetric { "*" } else { "" };
            Curve { label: format!("obj {id}{star}"), points: recall_points(axis, &items), emphasis: false }
        })
        .collect()
}

/// The pointwise mean of `curves`, at the thresholds `xs` (the report's "mean" row is the mean over objects
/// too; 0 for none).
fn mean_curve(xs: &[f64], curves: &[Curve], label: &str) -> Curve {
    let n = curves.len().max(1) as f64;
    let points = xs
        .iter()
        .enumerate()
        .map(|(i, &x)| (x, curves.iter().fold(0.0, |sum, c| sum + c.points[i].1) / n))
        .collect();
    Curve { label: label.to_string(), points, emphasis: true }
}

/// The curves of `report` on `axis`, one per object, in object order.
fn object_panel_curves(report: &Report, axis: PanelAxis) -> Vec<Curve> {
    match axis {
        PanelAxis::Recall(a) => object_curves(report, a),
        PanelAxis::Precision(a) => object_precisions(report, a),
    }
}

/// A panel per axis of `report`'s curves: every object's and, with more than one object, their mean.
fn per_object(report: &Report, axes: impl IntoIterator<Item = PanelAxis>) -> Vec<CurvePanel> {
    axes.into_iter()
        .map(|axis| {
            let mut curves = object_panel_curves(report, axis);
            if curves.len() > 1 {
                let mean = mean_curve(&axis.thresholds(), &curves, "mean");
                curves.push(mean);
            }
            CurvePanel { axis, curves }
        })
        .collect()
}

/// A panel per axis with one curve per report (a cascade stage's poses, say), each the mean over objects,
/// labelled as given.
fn per_report(reports: &[(String, &Report)], axes: impl IntoIterator<Item = PanelAxis>) -> Vec<CurvePanel> {
    axes.into_iter()
        .map(|axis| {
            let curves = reports
                .iter()
                .map(|(label, report)| Curve {
                    emphasis: false,
                    ..mean_curve(&axis.thresholds(), &object_panel_curves(report, axis), label)
                })
                .collect();
            CurvePanel { axis, curves }
        })
        .collect()
}

/// The recall curves of an evaluation: every object's and, with more than one object, their mean.
pub fn report_curves(report: &Report) -> Vec<CurvePanel> {
    per_object(report, CurveAxis::ALL.map(PanelAxis::Recall))
}

/// One recall curve per report (a cascade stage's poses, say), each the mean over objects, labelled as given.
pub fn mean_curves(reports: &[(String, &Report)]) -> Vec<CurvePanel> {
    per_report(reports, CurveAxis::ALL.map(PanelAxis::Recall))
}

/// The 6D detection AP curves of `report` on `axis`, one per object with an instance to find, labelled as
/// its recall curves are.
fn object_precisions(report: &Report, axis: DetectionAxis) -> Vec<Curve> {
    let Some(detection) = &report.bop24 else { return Vec::new() };
    detection
        .objects
        .iter()
        .map(|(id, obj)| {
            let star = if report.objects.get(id).is_some_and(|o| o.symmetric) { "*" } else { "" };
            let points =
                axis.thresholds().into_iter().zip(axis.precisions(&obj.ap).iter().copied()).collect();
            Curve { label: format!("obj {id}{star}"), points, emphasis: false }
        })
        .collect()
}

/// The 6D detection AP curves of an evaluation: every object's and, with more than one object, their mean
/// (whose own mean over the thresholds is the report's mean mAP of that error); none without those scores.
pub fn detection_curves(report: &Report) -> Vec<CurvePanel> {
    if report.bop24.is_none() {
        return Vec::new();
    }
    per_object(report, DetectionAxis::ALL.map(PanelAxis::Precision))
}

/// One 6D detection AP curve per report, each the mean over objects, labelled as given.
pub fn mean_detection_curves(reports: &[(String, &Report)]) -> Vec<CurvePanel> {
    per_report(reports, DetectionAxis::ALL.map(PanelAxis::Precision))
}

/// Draws `panels` side by side under `title`, with one legend on the right, into a `width`×`height` image.
pub fn render_curves(title: &str, panels: &[CurvePanel], width: u32, height: u32) -> Result<image::RgbImage> {
    register_font()?;
    let mut buf = vec![255u8; (width * height * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_error)?;
        let root = root.titled(title, ("sans-serif", 22)).map_err(plot_error)?;
        let longest =
            panels.iter().flat_map(|p| &p.curves).map(|c| c.label.chars().count()).max().unwrap_or(0);
        let legend_width = (44 + 8 * longest as u32).clamp(130, width / 3);
        let (plots, legend) = root.split_horizontally(width.saturating_sub(legend_width));
        let areas = plots.split_evenly((1, panels.len().max(1)));
        for (panel, area) in panels.iter().zip(&areas) {
            draw_panel(panel, area)?;
        }
        if let Some(first) = panels.first() {
            draw_legend(&first.curves, &legend)?;
        }
        root.present().map_err(plot_error)?;
    }
    image::RgbImage::from_raw(width, height, buf).ok_or_else(|| plot_error("buffer size"))
}

/// The colour and width of curve `i` of a panel.
fn style(curve: &Curve, i: usize) -> ShapeStyle {
    if curve.emphasis {
        BLACK.stroke_width(3)
    } else {
        PALETTE[i % PALETTE.len()].stroke_width(2)
    }
}

fn draw_panel<DB: DrawingBackend>(
    panel: &CurvePanel,
    area: &DrawingArea<DB, plotters::coord::Shift>,
) -> Result<()> {
    let axis = panel.axis;
    let mut chart = ChartBuilder::on(area)
        .caption(axis.title(), ("sans-serif", 16))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(48)
        .build_cartesian_2d(0.0..axis.x_max(), 0.0..100.0)
        .map_err(plot_error)?;
    chart
        .configure_mesh()
        .x_desc(axis.x_desc())
        .y_desc(axis.y_desc())
        .bold_line_style(RGBColor(215, 215, 215))
        .light_line_style(RGBColor(244, 244, 244))
        .label_style(("sans-serif", 13))
        .x_labels(5)
        .y_labels(6)
        .x_label_formatter(&|v| axis.tick(*v))
        .y_label_formatter(&|v| format!("{v:.0}"))
        .draw()
        .map_err(plot_error)?;
    for &m in axis.marks() {
        chart
            .draw_series(LineSeries::new([(m, 0.0), (m, 100.0)], RGBColor(120, 120, 120).stroke_width(1)))
            .map_err(plot_error)?;
    }
    for (i, curve) in panel.curves.iter().enumerate() {
        let line = style(curve, i);
        chart.draw_series(LineSeries::new(curve.points.iter().copied(), line)).map_err(plot_error)?;
        if let PanelAxis::Precision(_) = axis {
            // Ten thresholds: each is marked, so that the line between two reads as what it is.
            let dots = curve.points.iter().map(|&p| Circle::new(p, 3, line.filled()));
            chart.draw_series(dots).map_err(plot_error)?;
        }
    }
    Ok(())
}

fn draw_legend<DB: DrawingBackend>(
    curves: &[Curve],
    area: &DrawingArea<DB, plotters::coord::Shift>,
) -> Result<()> {
    for (i, curve) in curves.iter().enumerate() {
        let y = LEGEND_TOP + LEGEND_LINE * i as i32;
        area.draw(&PathElement::new(vec![(4, y), (28, y)], style(curve, i))).map_err(plot_error)?;
        area.draw(&Text::new(curve.label.clone(), (34, y - 7), ("sans-serif", 13))).map_err(plot_error)?;
    }
    Ok(())
}

/// Draws `panels` (1300 px wide, 440 high or more for a long legend) and writes the PNG to `path` atomically.
pub fn write_curves(path: &Path, title: &str, panels: &[CurvePanel]) -> Result<()> {
    let entries = panels.first().map_or(0, |p| p.curves.len()) as u32;
    let height = 440.max(LEGEND_TOP as u32 + 40 + LEGEND_LINE as u32 * entries);
    crate::util::fs::write_png(path, &render_curves(title, panels, 1300, height)?)
}
