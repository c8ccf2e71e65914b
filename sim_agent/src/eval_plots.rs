//! PNG plots of the planner ablation: each metric against the number of views, one curve per
//! planner (a point per α, mean over objects), drawn with plotters into an RGB buffer and
//! encoded with the dataset PNG encoder. Axis text needs a TrueType font: `OSVP_FONT`, else
//! DejaVu Sans from the usual system paths (`scripts/setup.sh` installs it).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;

use crate::evaluation::EvalRow;

/// Why a plot could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// No usable font.
    #[error("no TrueType font for the plots (set OSVP_FONT or install fonts-dejavu-core)")]
    NoFont,
    /// Drawing failed.
    #[error("plotting: {0}")]
    Draw(String),
    /// Writing failed.
    #[error("{path}: {reason}")]
    Io {
        /// Path.
        path: PathBuf,
        /// Cause.
        reason: std::io::Error,
    },
}

const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

/// Registers the font once per process (plotters keeps `'static` font bytes).
fn ensure_font() -> Result<(), PlotError> {
    static FONT: OnceLock<bool> = OnceLock::new();
    let ok = *FONT.get_or_init(|| {
        let candidates = std::env::var("OSVP_FONT")
            .ok()
            .into_iter()
            .chain(FONT_PATHS.iter().map(|s| s.to_string()));
        for path in candidates {
            if let Ok(bytes) = std::fs::read(&path) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    });
    if ok {
        Ok(())
    } else {
        Err(PlotError::NoFont)
    }
}

/// One metric of a row.
struct Metric {
    file: &'static str,
    label: &'static str,
    value: fn(&EvalRow) -> f64,
}

const METRICS: [Metric; 5] = [
    Metric {
        file: "coverage_at_1",
        label: "coverage@1",
        value: |r| r.metrics.coverage_at_1,
    },
    Metric {
        file: "coverage_at_3",
        label: "coverage@3",
        value: |r| r.metrics.coverage_at_3,
    },
    Metric {
        file: "triangulated",
        label: "fraction with >= 30 deg spread",
        value: |r| r.metrics.triangulated,
    },
    Metric {
        file: "views_per_point",
        label: "mean views per point",
        value: |r| r.metrics.mean_views_per_point,
    },
    Metric {
        file: "movement",
        label: "movement cost (object radii)",
        value: |r| r.movement_radii,
    },
];

/// Per planner, the (mean views, mean metric) points over α, ascending in views.
fn curves(rows: &[EvalRow], value: fn(&EvalRow) -> f64) -> Vec<(String, Vec<(f64, f64)>)> {
    let mut planners: Vec<String> = Vec::new();
    for r in rows {
        if !planners.contains(&r.planner) {
            planners.push(r.planner.clone());
        }
    }
    let mut alphas: Vec<f64> = rows.iter().map(|r| r.alpha).collect();
    alphas.sort_by(f64::total_cmp);
    alphas.dedup();
    planners
        .into_iter()
        .map(|p| {
            let mut points: Vec<(f64, f64)> = alphas
                .iter()
                .filter_map(|&a| {
                    let rs: Vec<&EvalRow> = rows
                        .iter()
                        .filter(|r| r.planner == p && r.alpha == a)
                        .collect();
                    if rs.is_empty() {
                        return None;
                    }
                    let n = rs.len() as f64;
                    Some((
                        rs.iter().map(|r| r.views as f64).sum::<f64>() / n,
                        rs.iter().map(|r| value(r)).sum::<f64>() / n,
                    ))
                })
                .collect();
            points.sort_by(|a, b| a.0.total_cmp(&b.0));
            (p, points)
        })
        .collect()
}

/// Writes `{dir}/{metric}.png` for every metric; returns the files written.
pub fn write_plots(rows: &[EvalRow], dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
    ensure_font()?;
    std::fs::create_dir_all(dir).map_err(|reason| PlotError::Io {
        path: dir.to_path_buf(),
        reason,
    })?;
    let mut written = Vec::new();
    for metric in &METRICS {
        let path = dir.join(format!("{}.png", metric.file));
        let png = plot(rows, metric)?;
        std::fs::write(&path, png).map_err(|reason| PlotError::Io {
            path: path.clone(),
            reason,
        })?;
        written.push(path);
    }
    Ok(written)
}

fn plot(rows: &[EvalRow], metric: &Metric) -> Result<Vec<u8>, PlotError> {
    let (w, h) = (900u32, 600u32);
    let mut buffer = vec![0u8; (w * h * 3) as usize];
    let series = curves(rows, metric.value);
    let all: Vec<(f64, f64)> = series.iter().flat_map(|(_, p)| p.iter().copied()).collect();
    let x_max = all.iter().map(|p| p.0).fold(1.0, f64::max) * 1.05;
    let y_max = all.iter().map(|p| p.1).fold(0.0, f64::max);
    let y_max = if y_max <= 1.0 { 1.02 } else { y_max * 1.05 };
    let draw = |e: &dyn std::fmt::Display| PlotError::Draw(e.to_string());
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw(&e))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!("{} against the number of views", metric.label),
                ("sans-serif", 22),
            )
            .margin(16)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..x_max, 0.0..y_max)
            .map_err(|e| draw(&e))?;
        chart
            .configure_mesh()
            .x_desc("views")
            .y_desc(metric.label)
            .draw()
            .map_err(|e| draw(&e))?;
        for (i, (planner, points)) in series.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            chart
                .draw_series(LineSeries::new(
                    points.iter().copied(),
                    color.stroke_width(2),
                ))
                .map_err(|e| draw(&e))?
                .label(planner.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
            chart
                .draw_series(points.iter().map(|&p| Circle::new(p, 4, color.filled())))
                .map_err(|e| draw(&e))?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerRight)
            .draw()
            .map_err(|e| draw(&e))?;
        root.present().map_err(|e| draw(&e))?;
    }
    let image = protocol::RgbImage {
        width: w,
        height: h,
        data: buffer,
    };
    protocol::dataset::encode_png(&image).map_err(|e| draw(&e))
}
