//! The experiment's figures: lines with shaded bands (a group's curve and its 95% interval,
//! several groups in one plot), and box plots of evaluation returns, as SVG or PNG
//! ([`crate::figure`]).

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::figure::{self, draw_legend, split_legend, Figure, Key, FAMILY};
use crate::stats::quantile;

/// One line: a name for the legend and its points `(x, value, lo, hi)`.
pub(crate) struct Band {
    pub name: String,
    pub points: Vec<(f64, f64, f64, f64)>,
}

/// The axes: labels, caption, and how x values are written.
pub(crate) struct Axes<'a> {
    pub x: &'a str,
    pub y: &'a str,
    pub caption: &'a str,
    pub x_format: fn(f64) -> String,
}

/// Bands on axes, as a figure: each band's line over its shaded interval, in the palette's
/// order.
pub(crate) struct Bands<'a> {
    pub bands: &'a [Band],
    pub axes: &'a Axes<'a>,
}

impl Figure for Bands<'_> {
    fn size(&self) -> (u32, u32) {
        (900, 520 + figure::legend_height(self.bands.len()))
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
        root.fill(&WHITE).map_err(err)?;
        let (plot, legend) = split_legend(root, self.bands.len());
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for &(x, v, lo, hi) in self.bands.iter().flat_map(|b| b.points.iter()) {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(lo.min(v));
            y1 = y1.max(hi.max(v));
        }
        if !x0.is_finite() {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        let pad = ((y1 - y0) * 0.05).max(1e-3);
        let mut chart = ChartBuilder::on(&plot)
            .caption(self.axes.caption, (FAMILY, figure::CAPTION))
            .margin(15)
            .x_label_area_size(56)
            .y_label_area_size(80)
            .build_cartesian_2d(x0..x1.max(x0 + 1e-9), (y0 - pad)..(y1 + pad))
            .map_err(err)?;
        let fmt = self.axes.x_format;
        // Whole numbers for returns; two decimals for fractions.
        let decimals = if y1 - y0 > 10.0 { 0 } else { 2 };
        chart
            .configure_mesh()
            .label_style((FAMILY, figure::TICKS))
            .axis_desc_style((FAMILY, figure::DESC))
            .x_label_formatter(&|x| fmt(*x))
            .y_label_formatter(&|y| format!("{y:.decimals$}"))
            .x_desc(self.axes.x)
            .y_desc(self.axes.y)
            .draw()
            .map_err(err)?;
        let mut entries = Vec::new();
        for (i, b) in self.bands.iter().enumerate() {
            let color = crate::figure::series_color(i);
            let outline: Vec<(f64, f64)> = b
                .points
                .iter()
                .map(|p| (p.0, p.3))
                .chain(b.points.iter().rev().map(|p| (p.0, p.2)))
                .collect();
            chart
                .draw_series(std::iter::once(Polygon::new(
                    outline,
                    color.mix(0.2).filled(),
                )))
                .map_err(err)?;
            chart
                .draw_series(LineSeries::new(
                    b.points.iter().map(|p| (p.0, p.1)),
                    color.stroke_width(2),
                ))
                .map_err(err)?;
            entries.push((b.name.clone(), Key::Line(color)));
        }
        draw_legend(&legend, &entries)
    }
}

/// The colour of the box plot's boxes and whiskers.
pub(crate) const BOX: RGBColor = RGBColor(40, 90, 170);

/// One box: its label on the x axis, the returns it summarises, and their mean.
pub(crate) struct BoxData {
    pub label: String,
    pub returns: Vec<f64>,
    pub mean: f64,
}

/// The seed paper's Figure 4: per checkpoint, a box (quartiles, median) with whiskers to the
/// extremes and the mean marked; a legend says which is which.
pub(crate) struct Boxes<'a> {
    pub boxes: &'a [BoxData],
    pub caption: &'a str,
    pub x: &'a str,
}

/// The box plot's legend.
fn box_legend() -> Vec<(String, Key)> {
    vec![
        (
            "box: middle half of the episodes' returns (quartiles), line: median".into(),
            Key::Area(BOX.to_rgba()),
        ),
        (
            "whiskers: lowest and highest return".into(),
            Key::Line(BOX.to_rgba()),
        ),
        ("mean return".into(), Key::Triangle(RED.to_rgba())),
    ]
}

impl Figure for Boxes<'_> {
    fn size(&self) -> (u32, u32) {
        let w = (900).max(120 * self.boxes.len() as u32 + 150);
        (w, 520 + figure::legend_height(box_legend().len()))
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
        root.fill(&WHITE).map_err(err)?;
        let legend_entries = box_legend();
        let (plot, legend) = split_legend(root, legend_entries.len());
        let all = || self.boxes.iter().flat_map(|b| b.returns.iter().copied());
        let lo = all().fold(f64::INFINITY, f64::min);
        let hi = all().fold(f64::NEG_INFINITY, f64::max);
        let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 1.0) };
        let pad = ((hi - lo) * 0.08).max(1.0);
        let n = self.boxes.len();
        let mut chart = ChartBuilder::on(&plot)
            .caption(self.caption, (FAMILY, figure::CAPTION))
            .margin(15)
            .x_label_area_size(56)
            .y_label_area_size(80)
            .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), (lo - pad)..(hi + pad))
            .map_err(err)?;
        let labels: Vec<&str> = self.boxes.iter().map(|b| b.label.as_str()).collect();
        chart
            .configure_mesh()
            .label_style((FAMILY, figure::TICKS))
            .axis_desc_style((FAMILY, figure::DESC))
            .x_labels(n.max(2))
            .disable_x_mesh()
            .x_label_formatter(&|x| {
                let i = x.round();
                if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < labels.len() {
                    labels[i as usize].to_string()
                } else {
                    String::new()
                }
            })
            .y_label_formatter(&|y| format!("{y:.0}"))
            .x_desc(self.x)
            .y_desc("episode return")
            .draw()
            .map_err(err)?;
        for (i, b) in self.boxes.iter().enumerate() {
            let mut s = b.returns.clone();
            s.sort_by(f64::total_cmp);
            if s.is_empty() {
                continue;
            }
            let (q1, med, q3) = (quantile(&s, 0.25), quantile(&s, 0.5), quantile(&s, 0.75));
            let x = i as f64;
            let w = 0.3;
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x - w, q1), (x + w, q3)],
                    BOX.mix(0.25).filled(),
                )))
                .map_err(err)?;
            let (first, last) = (s[0], s[s.len() - 1]);
            let lines = [
                vec![
                    (x - w, q1),
                    (x + w, q1),
                    (x + w, q3),
                    (x - w, q3),
                    (x - w, q1),
                ],
                vec![(x - w, med), (x + w, med)],
                vec![(x, q3), (x, last)],
                vec![(x, q1), (x, first)],
                vec![(x - w / 2.0, first), (x + w / 2.0, first)],
                vec![(x - w / 2.0, last), (x + w / 2.0, last)],
            ];
            for l in lines {
                chart
                    .draw_series(std::iter::once(PathElement::new(l, BOX.stroke_width(2))))
                    .map_err(err)?;
            }
            chart
                .draw_series(std::iter::once(TriangleMarker::new(
                    (x, b.mean),
                    7,
                    RED.filled(),
                )))
                .map_err(err)?;
        }
        draw_legend(&legend, &legend_entries)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figure::Format;

    /// One shaded polygon and one line per band, each named in the legend.
    #[test]
    fn each_band_draws_a_polygon_a_line_and_a_legend_entry() {
        let band = |name: &str, k: f64| Band {
            name: name.into(),
            points: (0..5)
                .map(|i| {
                    let x = i as f64;
                    (x, k * x, k * x - 1.0, k * x + 1.0)
                })
                .collect(),
        };
        let axes = Axes {
            x: "x",
            y: "y",
            caption: "c",
            x_format: |x| format!("{x}"),
        };
        let bands = [band("alpha", 1.0), band("beta", 2.0)];
        let figure = Bands {
            bands: &bands,
            axes: &axes,
        };
        let svg = String::from_utf8(figure::encode(&figure, Format::Svg).unwrap()).unwrap();
        assert_eq!(svg.matches("<polygon").count(), 2, "{svg}");
        let lines = svg
            .lines()
            .filter(|l| l.starts_with("<polyline") && l.contains("stroke-width=\"2\""));
        assert_eq!(lines.count(), 2, "{svg}");
        assert!(svg.contains("alpha") && svg.contains("beta"));
    }

    fn boxed(label: &str, returns: Vec<f64>) -> BoxData {
        let mean = returns.iter().sum::<f64>() / returns.len() as f64;
        BoxData {
            label: label.into(),
            returns,
            mean,
        }
    }

    /// The `<rect>`s of a colour in an SVG, as (x, y, width, height).
    fn rects(svg: &str, color: RGBColor) -> Vec<[f64; 4]> {
        let fill = format!("fill=\"#{:02X}{:02X}{:02X}\"", color.0, color.1, color.2);
        svg.lines()
            .filter(|l| l.starts_with("<rect") && l.contains(&fill))
            .map(|l| {
                let attr = |name: &str| -> f64 {
                    let start = l.find(&format!(" {name}=\"")).unwrap() + name.len() + 3;
                    let len = l[start..].find('"').unwrap();
                    l[start..start + len].parse().unwrap()
                };
                [attr("x"), attr("y"), attr("width"), attr("height")]
            })
            .collect()
    }

    fn svg(boxes: &[BoxData]) -> String {
        let b = Boxes {
            boxes,
            caption: "evaluation return",
            x: "checkpoint",
        };
        String::from_utf8(figure::encode(&b, Format::Svg).unwrap()).unwrap()
    }

    /// One box per checkpoint, left to right in the order given, each with its mean marked and
    /// its label on the axis; the wider spread draws the taller box. Issue 27 #1: boxes are
    /// labelled by run and checkpoint, and a legend says what the box, whiskers and triangle
    /// mean (one legend key box besides the plot's own).
    #[test]
    fn issue_27_1_box_plot_draws_labelled_boxes_and_a_legend() {
        let boxes = [
            boxed("walker-ars · final (55k)", vec![1.0, 5.0, 3.0]),
            boxed("walker-nac · final (66k)", vec![10.0, 20.0, 12.0, 14.0]),
            boxed("walker-ppo · final (51k)", vec![-4.0, 30.0, 8.0, 2.0, 6.0]),
        ];
        for n in 1..=boxes.len() {
            let svg = svg(&boxes[..n]);
            let drawn = rects(&svg, BOX);
            // The legend's key for the box is the last.
            assert_eq!(drawn.len(), n + 1, "{svg}");
            let drawn = &drawn[..n];
            assert!(drawn.windows(2).all(|w| w[0][0] < w[1][0]), "{drawn:?}");
            let means = svg.matches("fill=\"#FF0000\"").count();
            assert_eq!(means, n + 1);
            for b in &boxes[..n] {
                assert!(svg.contains(&b.label), "{svg}");
            }
            assert!(svg.contains("mean return") && svg.contains("quartiles"));
        }
        // Interquartile ranges 4 - 2 = 2 and 15.5 - 11.5 = 4 (the quartiles interpolate between
        // samples): the second box is twice as tall, up to a pixel.
        let b = rects(&svg(&boxes[..2]), BOX);
        let ratio = b[1][3] / b[0][3];
        assert!((ratio - 2.0).abs() < 0.1, "{b:?}");
    }
}
