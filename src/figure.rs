//! Figures as SVG or PNG: one drawing, two plotters backends, the format chosen by the output
//! file's extension.
//!
//! Text is laid out and drawn with DejaVu Sans, compiled in from `assets/` (Bitstream Vera
//! licence, `assets/DejaVuSans-LICENSE`), so a PNG has its labels on a machine without fonts and
//! an SVG's label areas are sized by the real glyphs. Legends sit in a strip below the plot,
//! never over a curve (issue 27 #19).

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

/// DejaVu Sans, from Debian's fonts-dejavu-core.
const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// The family every figure names; [`encode`] registers [`FONT`] under it.
pub(crate) const FAMILY: &str = "sans-serif";
/// Text sizes as plotters takes them (it draws DejaVu at about 0.8 of the number, in pixels): the
/// caption, axis descriptions, tick labels and legend entries (issue 27 #19: labels were ~9 px).
pub(crate) const CAPTION: u32 = 28;
pub(crate) const DESC: u32 = 21;
pub(crate) const TICKS: u32 = 19;
pub(crate) const LEGEND: u32 = 19;
/// The height of one legend row.
const ROW: u32 = 26;

/// Series colours: Okabe and Ito's colour-blind-safe set without its yellow, which is hard to
/// read as a thin line on white (plotters' `Palette99` puts yellow third).
const SERIES: [RGBColor; 7] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(86, 180, 233),
    RGBColor(230, 159, 0),
    RGBColor(0, 0, 0),
];

/// The colour of series `i`, the same in every walker figure (cycling after seven).
pub(crate) fn series_color(i: usize) -> RGBAColor {
    SERIES[i % SERIES.len()].to_rgba()
}

/// A picture file format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Format {
    Svg,
    Png,
}

impl Format {
    /// The format of `path`, by its extension (`.svg` or `.png`, in any case).
    pub(crate) fn of(path: &Path) -> Result<Format, String> {
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase());
        match ext.as_deref() {
            Some("svg") => Ok(Format::Svg),
            Some("png") => Ok(Format::Png),
            _ => Err(format!(
                "{}: a plot is written as .svg or .png; name the file e.g. curves.svg or curves.png",
                path.display()
            )),
        }
    }
}

/// Something drawn: its size and how to draw it on any backend.
pub(crate) trait Figure {
    /// Width and height in pixels.
    fn size(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String>;
}

/// The figure as the bytes of a `format` file.
pub(crate) fn encode(figure: &impl Figure, format: Format) -> Result<Vec<u8>, String> {
    static FONTS: std::sync::Once = std::sync::Once::new();
    FONTS.call_once(|| {
        plotters::style::register_font(FAMILY, FontStyle::Normal, FONT)
            .unwrap_or_else(|_| panic!("the compiled-in font is a valid TrueType file"))
    });
    let (w, h) = figure.size();
    match format {
        Format::Svg => {
            let mut svg = String::new();
            {
                let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
                figure.draw(&root)?;
                root.present().map_err(|e| e.to_string())?;
            }
            Ok(svg.into_bytes())
        }
        Format::Png => {
            let mut rgb = vec![0u8; w as usize * h as usize * 3];
            {
                let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
                figure.draw(&root)?;
                root.present().map_err(|e| e.to_string())?;
            }
            let mut out = Vec::new();
            let mut encoder = png::Encoder::new(&mut out, w, h);
            encoder.set_color(png::ColorType::Rgb);
            encoder.set_depth(png::BitDepth::Eight);
            let mut writer = encoder.write_header().map_err(|e| e.to_string())?;
            writer.write_image_data(&rgb).map_err(|e| e.to_string())?;
            writer.finish().map_err(|e| e.to_string())?;
            Ok(out)
        }
    }
}

/// Writes the figure to `path` in the format its extension names.
pub(crate) fn write(figure: &impl Figure, path: &Path) -> anyhow::Result<()> {
    let format = Format::of(path).map_err(crate::error::UsageError)?;
    let bytes = encode(figure, format).map_err(anyhow::Error::msg)?;
    crate::checkpoint::write_atomic(path, &bytes)
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))
}

/// What a legend entry shows beside its name.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Key {
    Line(RGBAColor),
    Area(RGBAColor),
    Triangle(RGBAColor),
}

/// The height of a legend strip of `n` entries.
pub(crate) fn legend_height(n: usize) -> u32 {
    if n == 0 {
        0
    } else {
        n as u32 * ROW + 12
    }
}

/// Splits `root` into the plot above and a legend strip of `n` entries below.
pub(crate) fn split_legend<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    n: usize,
) -> (DrawingArea<DB, Shift>, DrawingArea<DB, Shift>) {
    let h = root.dim_in_pixel().1;
    root.split_vertically(h.saturating_sub(legend_height(n)))
}

/// Draws the legend entries, one per row, in `area` (from [`split_legend`]).
pub(crate) fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[(String, Key)],
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let x = 70;
    for (i, (name, key)) in entries.iter().enumerate() {
        let y = 6 + i as i32 * ROW as i32 + ROW as i32 / 2;
        match *key {
            Key::Line(c) => area
                .draw(&PathElement::new(
                    vec![(x, y), (x + 28, y)],
                    c.stroke_width(3),
                ))
                .map_err(err)?,
            Key::Area(c) => area
                .draw(&Rectangle::new(
                    [(x, y - 7), (x + 28, y + 7)],
                    c.mix(0.25).filled(),
                ))
                .map_err(err)?,
            Key::Triangle(c) => area
                .draw(&TriangleMarker::new((x + 14, y), 7, c.filled()))
                .map_err(err)?,
        }
        area.draw(&Text::new(
            name.as_str(),
            (x + 38, y - LEGEND as i32 / 2 - 1),
            (FAMILY, LEGEND).into_font(),
        ))
        .map_err(err)?;
    }
    Ok(())
}

/// Named lines of (x, y) points against env steps (or any x `x_format` writes).
pub(crate) struct Lines<'a> {
    pub series: &'a [(&'a str, &'a [(f64, f64)])],
    pub x: &'a str,
    pub y: &'a str,
    pub caption: &'a str,
    pub x_format: fn(f64) -> String,
}

impl Figure for Lines<'_> {
    fn size(&self) -> (u32, u32) {
        (900, 520 + legend_height(self.series.len()))
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
        root.fill(&WHITE).map_err(err)?;
        let (plot, legend) = split_legend(root, self.series.len());
        let pts = self.series.iter().flat_map(|s| s.1.iter());
        let (mut x0, mut x1, mut y0, mut y1) = (0.0f64, 1.0f64, f64::INFINITY, f64::NEG_INFINITY);
        for &(x, y) in pts {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if !y0.is_finite() {
            (y0, y1) = (0.0, 1.0);
        }
        let pad = ((y1 - y0) * 0.05).max(1e-3);
        // Whole numbers for returns; two decimals for speeds, losses and fractions.
        let decimals = if y1 - y0 > 10.0 { 0 } else { 2 };
        let mut chart = ChartBuilder::on(&plot)
            .caption(self.caption, (FAMILY, CAPTION))
            .margin(15)
            .x_label_area_size(56)
            .y_label_area_size(80)
            .build_cartesian_2d(x0..x1.max(x0 + 1.0), (y0 - pad)..(y1 + pad))
            .map_err(err)?;
        let fmt = self.x_format;
        chart
            .configure_mesh()
            .label_style((FAMILY, TICKS))
            .axis_desc_style((FAMILY, DESC))
            .x_label_formatter(&|x| fmt(*x))
            .y_label_formatter(&|y| format!("{y:.decimals$}"))
            .x_desc(self.x)
            .y_desc(self.y)
            .draw()
            .map_err(err)?;
        let mut entries = Vec::new();
        for (i, (name, pts)) in self.series.iter().enumerate() {
            let color = series_color(i);
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))
                .map_err(err)?;
            entries.push((name.to_string(), Key::Line(color)));
        }
        draw_legend(&legend, &entries)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every series colour reads on white (relative luminance well below white's and
    /// yellow's, about 0.75), and the first seven differ.
    #[test]
    fn series_colors_read_on_white() {
        let lin = |c: u8| {
            let c = c as f64 / 255.0;
            if c <= 0.04045 {
                c / 12.92
            } else {
                ((c + 0.055) / 1.055).powf(2.4)
            }
        };
        let mut seen = Vec::new();
        for i in 0..SERIES.len() {
            let RGBAColor(r, g, b, _) = series_color(i);
            let y = 0.2126 * lin(r) + 0.7152 * lin(g) + 0.0722 * lin(b);
            assert!(y < 0.5, "series {i}: ({r}, {g}, {b}) has luminance {y:.2}");
            assert!(!seen.contains(&(r, g, b)), "series {i} repeats a colour");
            seen.push((r, g, b));
        }
        assert_eq!(series_color(SERIES.len()), series_color(0));
    }

    fn lines() -> Lines<'static> {
        const A: &[(f64, f64)] = &[(0.0, 1.0), (5e4, 30.0), (1e5, 80.0)];
        const B: &[(f64, f64)] = &[(0.0, 2.0), (5e4, 90.0), (1e5, 60.0)];
        const SERIES: &[(&str, &[(f64, f64)])] = &[("walker-ppo", A), ("walker-nac", B)];
        Lines {
            series: SERIES,
            x: "env steps",
            y: "return",
            caption: "training return",
            x_format: crate::metrics::steps_label,
        }
    }

    /// A PNG is a real picture with text in it: the header, the size, and dark pixels in the
    /// legend strip, where only the entries' names and keys are drawn.
    #[test]
    fn png_has_the_figures_size_and_text() {
        let bytes = encode(&lines(), Format::Png).unwrap();
        let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), lines().size());
        let row = |y: u32| &buf[(y * info.width * 3) as usize..((y + 1) * info.width * 3) as usize];
        // The first legend row's text, right of its key.
        let y = 520 + 6 + ROW / 2;
        let dark = (y - 6..y + 6)
            .flat_map(|y| {
                row(y)[3 * 110..3 * 400]
                    .chunks(3)
                    .map(|p| p[0] as u32)
                    .collect::<Vec<_>>()
            })
            .filter(|&v| v < 100)
            .count();
        assert!(dark > 20, "no text in the legend: {dark} dark pixels");
    }

    /// Issue 27 #19: the legend is below the plot, not over the curves, and readable.
    #[test]
    fn issue_27_19_legend_below_the_plot_in_readable_type() {
        let svg = String::from_utf8(encode(&lines(), Format::Svg).unwrap()).unwrap();
        let name = svg
            .lines()
            .find(|l| l.contains(">walker-nac<") || l.ends_with("walker-nac"))
            .map(str::to_string)
            .unwrap_or_default();
        let at = svg.find("walker-nac").expect("legend entry");
        let tag = &svg[svg[..at].rfind("<text").unwrap()..at];
        let y: f64 = tag
            .split("y=\"")
            .nth(1)
            .unwrap()
            .split('"')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!(y > 520.0, "legend at y = {y}: {name}");
        let size = |tag: &str| -> f64 {
            let v = tag
                .split("font-size=\"")
                .nth(1)
                .unwrap()
                .split('"')
                .next()
                .unwrap();
            v.parse().unwrap()
        };
        assert!(size(tag) >= 14.0, "{tag}");
        // Every text, tick labels included, is at least 14 px.
        for t in svg.split("<text").skip(1) {
            assert!(size(t) >= 14.0, "<text{}", &t[..t.len().min(200)]);
        }
    }

    #[test]
    fn format_follows_the_extension() {
        assert_eq!(Format::of(Path::new("a/x.PNG")), Ok(Format::Png));
        assert_eq!(Format::of(Path::new("x.svg")), Ok(Format::Svg));
        assert!(Format::of(Path::new("x.jpg"))
            .unwrap_err()
            .contains(".svg or .png"));
        assert!(Format::of(Path::new("x")).is_err());
    }
}
