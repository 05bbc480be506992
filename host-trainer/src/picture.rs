//! What every PNG a command draws shares: the font of its title, axis labels and legend.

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
    plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, bytes).map_err(|_| NoFont)
}
