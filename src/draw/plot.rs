//! What every chart shares: the embedded font (DejaVu Sans in data/fonts/, Bitstream Vera licence, so no
//! system font is needed), the line colours and the error of a chart that cannot be drawn.

use crate::error::{Error, Result};
use plotters::style::{FontStyle, RGBColor};
use std::sync::OnceLock;

const FONT: &[u8] = include_bytes!("../../data/fonts/DejaVuSans.ttf");

/// The line colours, in the order series take them.
pub const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(188, 189, 34),
    RGBColor(127, 127, 127),
];

/// Registers the embedded font as plotters' "sans-serif" (once per process).
pub fn register_font() -> Result<()> {
    static DONE: OnceLock<bool> = OnceLock::new();
    let ok =
        *DONE.get_or_init(|| plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_ok());
    if ok {
        Ok(())
    } else {
        Err(plot_error("the embedded font does not load"))
    }
}

/// The error of a chart that plotters could not draw.
pub fn plot_error(cause: impl std::fmt::Display) -> Error {
    Error::argument("plot", cause.to_string())
}
