//! The one plot set-up of the bench: a picture goes to a file through [`plotters`], SVG or PNG
//! by the file's extension, on a white background with a title band, in the same fonts and
//! colours everywhere (the jitter histograms of [`crate::jitter::plot`] and the command line's
//! figures of a recording).
//!
//! A picture is a [`Figure`]: it draws itself on any plotters backend, and [`write_figure`]
//! picks the backend. Text needs the system's fonts (fontconfig and a TrueType font such as
//! DejaVu).

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

/// The font family of every text.
pub const FONT: &str = "sans-serif";
/// Title size (px).
pub const TITLE_PX: u32 = 22;
/// Subtitle size (px).
pub const SUBTITLE_PX: u32 = 16;
/// Legend and label size (px).
pub const LABEL_PX: u32 = 15;
/// Height of the title band above the body (px).
pub const TITLE_BAND_PX: u32 = 60;

/// The series colours, in order (the "tab10" palette).
pub const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// A picture file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// Portable Network Graphics (a bitmap).
    Png,
    /// Scalable Vector Graphics.
    Svg,
}

impl Format {
    /// The format a file name asks for by its extension (`.png`, `.svg`, any case).
    pub fn of_path(path: &Path) -> Option<Format> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "png" => Some(Format::Png),
            "svg" => Some(Format::Svg),
            _ => None,
        }
    }

    /// The file extension, without the dot.
    pub const fn extension(self) -> &'static str {
        match self {
            Format::Png => "png",
            Format::Svg => "svg",
        }
    }
}

impl std::str::FromStr for Format {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        match text.trim().to_ascii_lowercase().as_str() {
            "png" => Ok(Format::Png),
            "svg" => Ok(Format::Svg),
            other => Err(format!("`{other}`: expected png or svg")),
        }
    }
}

impl std::fmt::Display for Format {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.extension())
    }
}

/// A picture that can draw itself on any plotters backend.
pub trait Figure {
    /// Draws on `root`, already filled white; errors are said as text.
    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String>;
}

/// Draws `figure` to `path` at `size` pixels: SVG when the name ends in `.svg`, PNG when it
/// ends in `.png`. The error says what went wrong (a wrong extension included).
pub fn write_figure(figure: &impl Figure, path: &Path, size: (u32, u32)) -> Result<(), String> {
    match Format::of_path(path) {
        Some(Format::Svg) => render(figure, SVGBackend::new(path, size).into_drawing_area()),
        Some(Format::Png) => render(figure, BitMapBackend::new(path, size).into_drawing_area()),
        None => Err("the picture's file name must end in .svg or .png".to_string()),
    }
}

fn render<DB: DrawingBackend>(
    figure: &impl Figure,
    root: DrawingArea<DB, Shift>,
) -> Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    figure.draw(root.clone())?;
    root.present().map_err(|e| e.to_string())
}

/// Draws the title band (a title and a subtitle) at the top of `root` and returns the area
/// below it.
pub fn title_band<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    subtitle: &str,
) -> Result<DrawingArea<DB, Shift>, String> {
    let e = |err: DrawingAreaErrorKind<DB::ErrorType>| err.to_string();
    let (top, body) = root.split_vertically(TITLE_BAND_PX);
    top.draw(&Text::new(title.to_string(), (20, 8), (FONT, TITLE_PX)))
        .map_err(e)?;
    top.draw(&Text::new(
        subtitle.to_string(),
        (20, 36),
        (FONT, SUBTITLE_PX),
    ))
    .map_err(e)?;
    Ok(body)
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Square;

    impl Figure for Square {
        fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String> {
            let body = title_band(&root, "a square", "and its subtitle")?;
            body.draw(&Rectangle::new([(10, 10), (50, 50)], PALETTE[0].filled()))
                .map_err(|e| e.to_string())
        }
    }

    #[test]
    fn a_figure_goes_to_svg_or_png_by_the_file_name() {
        let dir = std::env::temp_dir().join(format!("hilbench-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let svg = dir.join("f.SVG");
        write_figure(&Square, &svg, (200, 150)).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(
            text.starts_with("<svg") && text.contains("a square"),
            "{text}"
        );
        let png = dir.join("f.png");
        write_figure(&Square, &png, (200, 150)).unwrap();
        assert_eq!(&std::fs::read(&png).unwrap()[..4], b"\x89PNG");
        let e = write_figure(&Square, &dir.join("f.pdf"), (200, 150)).unwrap_err();
        assert!(e.contains(".svg or .png"), "{e}");
        assert_eq!("SVG".parse::<Format>(), Ok(Format::Svg));
        assert!("gif".parse::<Format>().unwrap_err().contains("png or svg"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
