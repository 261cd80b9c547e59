//! The report's figures as PNG, in pure Rust: plotters draws SVG, resvg rasterises it with an
//! embedded font (DejaVu Sans, `DejaVuSans.LICENSE`), so no system font or C library is needed.

use std::path::Path;

use plotters::prelude::*;

use crate::error::{Error, Result};

const FONT: &[u8] = include_bytes!("DejaVuSans.ttf");
const SIZE: (u32, u32) = (1000, 560);
/// Series colours (Tableau 10), cycled.
const COLOURS: [RGBColor; 10] = [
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

fn colour(i: usize) -> RGBColor {
    COLOURS[i % COLOURS.len()]
}

fn drawing(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::invalid(
        path.display().to_string(),
        format!("drawing the figure: {e}"),
    )
}

/// Rasterises `svg` into the PNG file `path`.
fn write_png(svg: &str, path: &Path) -> Result<()> {
    let mut opt = resvg::usvg::Options::default();
    let db = opt.fontdb_mut();
    db.load_font_data(FONT.to_vec());
    db.set_sans_serif_family("DejaVu Sans");
    opt.font_family = "DejaVu Sans".into();
    let tree = resvg::usvg::Tree::from_str(svg, &opt).map_err(|e| drawing(path, e))?;
    let size = tree.size().to_int_size();
    let mut pixmap = resvg::tiny_skia::Pixmap::new(size.width(), size.height())
        .ok_or_else(|| drawing(path, "empty canvas"))?;
    pixmap.fill(resvg::tiny_skia::Color::WHITE);
    resvg::render(
        &tree,
        resvg::tiny_skia::Transform::default(),
        &mut pixmap.as_mut(),
    );
    pixmap.save_png(path).map_err(|e| drawing(path, e))
}

/// Where a figure's legend box goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Legend {
    UpperRight,
    LowerLeft,
    LowerRight,
}

/// Draws the legend box and finishes the canvas.
fn legend_and_present<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    root: &DrawingArea<DB, plotters::coord::Shift>,
    legend: Legend,
    path: &Path,
) -> Result<()> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .position(match legend {
            Legend::UpperRight => SeriesLabelPosition::UpperRight,
            Legend::LowerLeft => SeriesLabelPosition::LowerLeft,
            Legend::LowerRight => SeriesLabelPosition::LowerRight,
        })
        .draw()
        .map_err(|e| drawing(path, e))?;
    root.present().map_err(|e| drawing(path, e))
}

/// Grouped bars: one group per entry of `groups` (x), one bar per series within each group.
pub fn grouped_bars(
    path: &Path,
    title: &str,
    y_label: &str,
    groups: &[String],
    series: &[(String, Vec<f64>)],
) -> Result<()> {
    let values = series.iter().flat_map(|(_, v)| v.iter().copied());
    let (lo, hi) = values.fold((0.0f64, 0.0f64), |(a, b), v| (a.min(v), b.max(v)));
    let pad = 0.08 * (hi - lo).max(1.0);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(|e| drawing(path, e))?;
        let n = groups.len();
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 24))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(-0.5f64..n as f64 - 0.5, (lo - pad)..(hi + pad))
            .map_err(|e| drawing(path, e))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n)
            .x_label_formatter(&|x| {
                let i = x.round();
                if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < n {
                    groups[i as usize].clone()
                } else {
                    String::new()
                }
            })
            .y_desc(y_label)
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(|e| drawing(path, e))?;
        let width = 0.8 / series.len().max(1) as f64;
        for (k, (name, v)) in series.iter().enumerate() {
            let c = colour(k);
            chart
                .draw_series(
                    v.iter()
                        .enumerate()
                        .filter(|(_, y)| **y != 0.0)
                        .map(|(g, &y)| {
                            let x0 = g as f64 - 0.4 + k as f64 * width;
                            // Top-left corner first: SVG has no negative heights.
                            Rectangle::new(
                                [(x0, y.max(0.0)), (x0 + width * 0.9, y.min(0.0))],
                                c.filled(),
                            )
                        }),
                )
                .map_err(|e| drawing(path, e))?
                .label(name.as_str())
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], c.filled()));
        }
        legend_and_present(&mut chart, &root, Legend::UpperRight, path)?;
    }
    write_png(&svg, path)
}

/// Lines of (x, y) points, plus dashed horizontal reference lines (label, y).
pub fn lines(
    path: &Path,
    title: &str,
    (x_label, y_label): (&str, &str),
    series: &[(String, Vec<(f64, f64)>)],
    references: &[(String, f64)],
    legend: Legend,
) -> Result<()> {
    let pts = || series.iter().flat_map(|(_, v)| v.iter().copied());
    let (x0, x1) = pts().fold((f64::MAX, f64::MIN), |(a, b), (x, _)| (a.min(x), b.max(x)));
    let ys = pts().map(|p| p.1).chain(references.iter().map(|r| r.1));
    let (y0, y1) = ys.fold((0.0f64, f64::MIN), |(a, b), y| (a.min(y), b.max(y)));
    if !(x0.is_finite() && x1 > x0 && y1.is_finite()) {
        return Err(drawing(path, "no data to plot"));
    }
    let pad = 0.06 * (y1 - y0).max(1e-9);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(|e| drawing(path, e))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 24))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, y0..(y1 + pad))
            .map_err(|e| drawing(path, e))?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(|e| drawing(path, e))?;
        for (k, (name, v)) in series.iter().enumerate() {
            let c = colour(k);
            chart
                .draw_series(LineSeries::new(v.iter().copied(), c.stroke_width(2)))
                .map_err(|e| drawing(path, e))?
                .label(name.as_str())
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], c.stroke_width(2)));
        }
        for (k, (name, y)) in references.iter().enumerate() {
            let c = colour(series.len() + k);
            chart
                .draw_series(DashedLineSeries::new(
                    [(x0, *y), (x1, *y)],
                    8,
                    5,
                    c.stroke_width(2),
                ))
                .map_err(|e| drawing(path, e))?
                .label(name.as_str())
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], c.stroke_width(2)));
        }
        legend_and_present(&mut chart, &root, legend, path)?;
    }
    write_png(&svg, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figures_are_png_files_with_drawn_content() {
        let dir = tempfile::tempdir().unwrap();
        let bars = dir.path().join("bars.png");
        grouped_bars(
            &bars,
            "returns",
            "return",
            &["σ=0".into(), "σ=0.1".into()],
            &[
                ("a".into(), vec![500.0, 200.0]),
                ("b".into(), vec![300.0, -50.0]),
            ],
        )
        .unwrap();
        let line = dir.path().join("lines.png");
        lines(
            &line,
            "width",
            ("step", "U − L"),
            &[("w".into(), vec![(0.0, 1.0), (1.0, 3.0), (2.0, 2.0)])],
            &[("AIS".into(), 2.5)],
            Legend::LowerLeft,
        )
        .unwrap();
        for p in [&bars, &line] {
            let bytes = std::fs::read(p).unwrap();
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
            let img = resvg::tiny_skia::Pixmap::load_png(p).unwrap();
            assert_eq!((img.width(), img.height()), SIZE);
            // Not blank: many pixels are not white.
            let inked = img.pixels().iter().filter(|px| px.red() < 200).count();
            assert!(inked > 5_000, "{}: {inked} inked pixels", p.display());
        }
        let e = lines(&line, "t", ("x", "y"), &[], &[], Legend::UpperRight)
            .unwrap_err()
            .to_string();
        assert!(e.contains("no data"), "{e}");
    }
}
