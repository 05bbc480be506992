//! What every PNG a command draws shares: the font of its title, axis labels and legend, and
//! the legend's look.

use plotters::coord::CoordTranslate;
use plotters::prelude::*;

/// Fonts tried for the pictures' labels (Debian: fonts-dejavu-core).
const FONT_PATHS: [&str; 2] = ["/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf", "/usr/share/fonts/dejavu/DejaVuSans.ttf"];

#[derive(Debug, Clone, thiserror::Error)]
#[error("no font for the picture labels: install fonts-dejavu-core (looked for {FONT_PATHS:?})")]
pub struct NoFont;

/// Registers the labels' font as plotters' "sans-serif" (once per process is enough; again is harmless).
pub fn register_font() -> Result<(), NoFont> {
    let bytes = FONT_PATHS.iter().find_map(|p| std::fs::read(p).ok()).ok_or(NoFont)?;
    // plotters keeps registered fonts for the whole process.
    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
    plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).map_err(|_| NoFont)
}

/// The series' legend, boxed on a white ground at `position`.
pub fn draw_legend<'a, 'b: 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'b>, CT>,
    position: SeriesLabelPosition,
) -> Result<(), DrawingAreaErrorKind<<BitMapBackend<'b> as DrawingBackend>::ErrorType>> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(150, 150, 150))
        .label_font(("sans-serif", 14))
        .draw()
}
