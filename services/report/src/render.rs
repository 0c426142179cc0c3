//! Drawing a [`Figure`] with plotters, once as SVG (inlined in the page) and once as PNG.
//! Text is laid out with the bundled DejaVu Sans (compiled in), so no system font is needed.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::figures::{Figure, Panel};

/// DejaVu Sans (Bitstream Vera licence, `assets/LICENSE-DejaVu.txt`).
static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
/// The family every text of the plots uses.
const FAMILY: &str = "sans-serif";

/// Width of a figure [px].
pub const WIDTH: u32 = 1000;
/// Height of one panel [px].
pub const PANEL_HEIGHT: u32 = 300;

const PALETTE: [RGBColor; 5] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(120, 120, 120),
    RGBColor(148, 103, 189),
];
const SHADES: [RGBColor; 4] = [
    RGBColor(235, 242, 250),
    RGBColor(250, 240, 228),
    RGBColor(234, 247, 234),
    RGBColor(243, 236, 248),
];

fn register_font() -> Result<(), String> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        result = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT)
            .map_err(|_| "the bundled font DejaVu Sans cannot be read".to_string());
    });
    result
}

/// The size of a figure [px].
pub fn size(f: &Figure) -> (u32, u32) {
    (WIDTH, PANEL_HEIGHT * f.panels.len().max(1) as u32)
}

/// The figure as an SVG document.
pub fn svg(f: &Figure) -> Result<String, String> {
    register_font()?;
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, size(f)).into_drawing_area();
        draw(&root, f).map_err(|e| format!("{}: {e:?}", f.name))?;
        root.present().map_err(|e| format!("{}: {e:?}", f.name))?;
    }
    Ok(out)
}

/// The figure as a PNG file.
pub fn png(f: &Figure, path: &Path) -> Result<(), String> {
    register_font()?;
    let root = BitMapBackend::new(path, size(f)).into_drawing_area();
    draw(&root, f).map_err(|e| format!("{}: {e:?}", path.display()))?;
    root.present()
        .map_err(|e| format!("{}: {e:?}", path.display()))
}

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, f: &Figure) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let areas = root.split_evenly((f.panels.len().max(1), 1));
    for (area, p) in areas.iter().zip(&f.panels) {
        draw_panel(area, p)?;
    }
    Ok(())
}

/// The x and y ranges of a panel's points, with a margin; a flat or empty one gets a unit
/// span so that it still draws.
fn ranges(p: &Panel) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let pts = p.series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let pts: Vec<&(f64, f64)> = pts.collect();
    for (x, y) in pts
        .into_iter()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
    {
        x0 = x0.min(*x);
        x1 = x1.max(*x);
        y0 = y0.min(*y);
        y1 = y1.max(*y);
    }
    let widen = |a: f64, b: f64| -> (f64, f64) {
        if a > b {
            (0.0, 1.0)
        } else if b - a < 1e-12 {
            (a - 0.5, b + 0.5)
        } else {
            (a, b)
        }
    };
    if !p.spans.is_empty() {
        // Phase-by-phase plots: the first samples of a coarse phase are far off; the range
        // follows the bulk of the lines and envelopes (2 % to 98 %), what lies beyond is
        // clamped to the border.
        let mut ys: Vec<f64> = p
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|q| q.1))
            .filter(|y| y.is_finite())
            .collect();
        ys.sort_by(f64::total_cmp);
        if ys.len() >= 20 {
            let at = |q: f64| ys[((ys.len() - 1) as f64 * q).round() as usize];
            let (lo, hi) = (at(0.02), at(0.98));
            let pad = (hi - lo).max(1e-9) * 0.15;
            (y0, y1) = (y0.max(lo - pad), y1.min(hi + pad));
        }
    }
    let (x0, x1) = widen(x0, x1);
    let (y0, y1) = widen(y0, y1);
    let (mut x0, mut x1, mut y0, mut y1) = (x0, x1, y0 - 0.05 * (y1 - y0), y1 + 0.05 * (y1 - y0));
    if p.equal_axes {
        // The same metres per pixel on both axes (the plot area is about 3:1).
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        let half = ((x1 - x0) / 2.0).max((y1 - y0) / 2.0 * 3.0);
        (x0, x1, y0, y1) = (cx - half, cx + half, cy - half / 3.0, cy + half / 3.0);
    }
    (x0..x1, y0..y1)
}

fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, p: &Panel) -> DrawResult<DB> {
    let (xr, yr) = ranges(p);
    let (y_lo, y_hi) = (yr.start, yr.end);
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, (FAMILY, 18))
        .margin(8)
        .x_label_area_size(36)
        .y_label_area_size(70)
        .build_cartesian_2d(xr, yr)?;
    chart
        .configure_mesh()
        .x_desc(p.x_label.as_str())
        .y_desc(p.y_label.as_str())
        .label_style((FAMILY, 13))
        .light_line_style(RGBColor(240, 240, 240))
        .draw()?;
    let mut phases: Vec<&str> = Vec::new();
    for s in &p.spans {
        let known = phases.iter().position(|n| *n == s.label);
        let k = known.unwrap_or(phases.len());
        if known.is_none() {
            phases.push(&s.label);
        }
        let shade = SHADES[k % SHADES.len()];
        let drawn = chart.draw_series(std::iter::once(Rectangle::new(
            [(s.from, y_lo), (s.to, y_hi)],
            shade.filled(),
        )))?;
        // One legend entry per phase name.
        if known.is_none() {
            drawn.label(s.label.as_str()).legend(move |(x, y)| {
                Rectangle::new([(x, y - 5), (x + 14, y + 5)], shade.filled())
            });
        }
    }
    for s in &p.series {
        let color = PALETTE[s.color % PALETTE.len()];
        let clamp = |(x, y): &(f64, f64)| (*x, y.clamp(y_lo, y_hi));
        let points: Vec<(f64, f64)> = s.points.iter().map(clamp).collect();
        let style = ShapeStyle::from(&color).stroke_width(if s.dashed { 1 } else { 2 });
        let drawn = if s.dashed {
            chart.draw_series(DashedLineSeries::new(points, 4, 3, style))?
        } else {
            chart.draw_series(LineSeries::new(points, style))?
        };
        drawn
            .label(s.name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(200, 200, 200))
        .label_font((FAMILY, 12))
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    Ok(())
}
