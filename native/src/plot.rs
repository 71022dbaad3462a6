//! Line charts as PNG files (plotters, bitmap backend), for learning curves in run folders.
//! Text needs a TrueType font: the file named by `MACAW_PLOT_FONT`, else the first of a few
//! standard system paths (Debian's `fonts-dejavu-core`), else Noto Sans Regular, which is
//! compiled into the binary (crate `ttf-noto-sans`), so charts are drawn on any machine.
//! A chart that cannot be drawn is a warning, never an error that stops a run.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;

use anyhow::{anyhow, Result};
use plotters::prelude::*;

/// One curve: a name and (x, y) points.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Legend label.
    pub name: String,
    /// Points in x order.
    pub points: Vec<(f64, f64)>,
}

/// One curve with a shaded band around it: (x, y, half-width) points, the band spanning
/// y - half-width .. y + half-width (a standard error over seeds, say).
#[derive(Clone, Debug, PartialEq)]
pub struct Band {
    /// Legend label.
    pub name: String,
    /// Points in x order.
    pub points: Vec<(f64, f64, f64)>,
}

const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

fn register_font() -> Result<()> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        let register = |bytes: &'static [u8]| {
            plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok()
        };
        if let Ok(path) = std::env::var("MACAW_PLOT_FONT") {
            match std::fs::read(&path).map(|b| register(Box::leak(b.into_boxed_slice()))) {
                Ok(true) => return Ok(()),
                Ok(false) => eprintln!(
                    "warning: MACAW_PLOT_FONT={path} is not a usable TrueType font; plots use \
                     another font"
                ),
                Err(e) => eprintln!(
                    "warning: MACAW_PLOT_FONT={path} cannot be read ({e}); plots use another font"
                ),
            }
        }
        for path in FONT_PATHS {
            if let Ok(bytes) = std::fs::read(path) {
                if register(Box::leak(bytes.into_boxed_slice())) {
                    return Ok(());
                }
            }
        }
        if register(ttf_noto_sans::REGULAR) {
            Ok(())
        } else {
            Err(format!(
                "no TrueType font for plot labels: install one (apt-get install fonts-dejavu-core) or set MACAW_PLOT_FONT; looked in {FONT_PATHS:?}"
            ))
        }
    })
    .clone()
    .map_err(|e| anyhow!(e))
}

/// Draws the series into a PNG of 900 x 500 pixels. Plots never stop a run: when the chart
/// cannot be drawn (no usable font, nothing to plot, a write error) this prints one warning
/// on stderr, the first time only, and returns `Ok`; [`try_line_chart`] returns the error.
pub fn line_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<()> {
    if let Err(e) = try_line_chart(path, title, x_label, y_label, series) {
        static WARNED: AtomicBool = AtomicBool::new(false);
        if !WARNED.swap(true, Ordering::Relaxed) {
            eprintln!(
                "warning: no plot {}: {e:#} (the run goes on; later plot failures are not reported)",
                path.display()
            );
        }
    }
    Ok(())
}

/// [`line_chart`] that returns the error instead of warning.
pub fn try_line_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<()> {
    let bands: Vec<Band> = series
        .iter()
        .map(|s| Band {
            name: s.name.clone(),
            points: s.points.iter().map(|&(x, y)| (x, y, 0.0)).collect(),
        })
        .collect();
    try_band_chart(path, title, x_label, y_label, &bands)
}

/// [`line_chart`] with a shaded band around each curve (drawn where a half-width is
/// non-zero); returns the error instead of warning.
pub fn try_band_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Band],
) -> Result<()> {
    register_font()?;
    let all: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|s| {
            s.points
                .iter()
                .flat_map(|&(x, y, w)| [(x, y - w.abs()), (x, y + w.abs())])
        })
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect();
    if all.is_empty() {
        return Err(anyhow!("nothing to plot for {}", path.display()));
    }
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in &all {
        (x0, x1, y0, y1) = (x0.min(*x), x1.max(*x), y0.min(*y), y1.max(*y));
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0) * 0.05).max(1e-6);
    let (y0, y1) = (y0 - pad, y1 + pad);
    let root = BitMapBackend::new(path, (900, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e:?}"))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| anyhow!("{e:?}"))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .draw()
        .map_err(|e| anyhow!("{e:?}"))?;
    for (i, s) in series.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        if s.points.iter().any(|p| p.2 != 0.0) {
            let upper = s.points.iter().map(|&(x, y, w)| (x, y + w.abs()));
            let lower = s.points.iter().rev().map(|&(x, y, w)| (x, y - w.abs()));
            chart
                .draw_series(std::iter::once(Polygon::new(
                    upper.chain(lower).collect::<Vec<_>>(),
                    color.mix(0.2).filled(),
                )))
                .map_err(|e| anyhow!("{e:?}"))?;
        }
        chart
            .draw_series(LineSeries::new(
                s.points.iter().map(|&(x, y, _)| (x, y)),
                color.stroke_width(2),
            ))
            .map_err(|e| anyhow!("{e:?}"))?
            .label(s.name.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow!("{e:?}"))?;
    root.present()
        .map_err(|e| anyhow!("writing {}: {e:?}", path.display()))?;
    Ok(())
}

/// [`try_band_chart`] that warns instead of failing, as [`line_chart`].
pub fn band_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Band],
) -> Result<()> {
    if let Err(e) = try_band_chart(path, title, x_label, y_label, series) {
        eprintln!("warning: no plot {}: {e:#}", path.display());
    }
    Ok(())
}
