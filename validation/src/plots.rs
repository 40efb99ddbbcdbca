//! SVG figures of an analysis (plotters, SVG backend): residuals against the named column
//! before and after the extension, side by side on the same scale, and predicted against
//! measured mass for the baseline and the extended model.

use crate::ValidationError;
use crate::analysis::Analysis;
use crate::effects::Effect;
use crate::screen::Values;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

fn err(path: &Path, e: impl std::fmt::Display) -> ValidationError {
    ValidationError::Plot {
        path: path.display().to_string(),
        problem: e.to_string(),
    }
}

fn range(v: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for x in v.filter(|x| x.is_finite()) {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.06).max(1e-6 * hi.abs().max(1.0));
    (lo - pad, hi + pad)
}

/// The column plotted on the x axis and its values (numeric, or level index + names).
fn x_axis(a: &Analysis) -> (String, Vec<f64>, Option<Vec<String>>) {
    let name = match a.cause() {
        Some(s) if s.cand.effect == Effect::Backlash => a.derived.approach.clone(),
        Some(s) => s.cand.column.clone(),
        None => {
            let mut t = a.tests.clone();
            t.sort_by(|x, y| x.p_value.total_cmp(&y.p_value));
            t.first()
                .map(|t| t.column.clone())
                .unwrap_or_else(|| "open_ms".into())
        }
    };
    let var = a
        .vars
        .iter()
        .find(|v| v.name == name)
        .or_else(|| a.vars.iter().find(|v| v.name == "open_ms"));
    match var.map(|v| (&v.name, &v.values)) {
        Some((n, Values::Num(x))) => (n.clone(), x.clone(), None),
        Some((n, Values::Text(g))) => {
            let mut lv = g.clone();
            lv.sort();
            lv.dedup();
            // Deterministic jitter so points of one level do not hide each other.
            let x = g
                .iter()
                .enumerate()
                .map(|(i, s)| {
                    let j = ((i * 7919) % 101) as f64 / 100.0 - 0.5;
                    lv.iter().position(|l| l == s).unwrap_or(0) as f64 + 0.5 * j
                })
                .collect();
            (n.clone(), x, Some(lv))
        }
        None => (
            "row".into(),
            (0..a.inputs.n()).map(|i| i as f64).collect(),
            None,
        ),
    }
}

/// Writes the figures into `dir` (created if needed) and returns their paths.
pub fn write_plots(a: &Analysis, dir: &Path) -> Result<Vec<PathBuf>, ValidationError> {
    std::fs::create_dir_all(dir).map_err(|e| err(dir, e))?;
    let ext = a.extended_prediction();
    let m = &a.inputs.measured;
    let before: Vec<f64> = a.base.resid_g.clone();
    let after: Vec<f64> = m.iter().zip(&ext).map(|(y, p)| y - p).collect();
    let (col, x, levels) = x_axis(a);
    let effect = a.cause().map(|s| s.cand.effect);
    let label = match (effect, a.cause()) {
        (Some(Effect::Unexplained), _) => format!("unexplained dependence on {col}"),
        (Some(e), _) => e.name().to_string(),
        (None, _) => "none".to_string(),
    };

    let mut files = Vec::new();
    let path = dir.join(format!("residuals_vs_{col}.svg"));
    {
        let root = SVGBackend::new(&path, (1200, 560)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&path, e))?;
        let root = root
            .titled(
                &format!("Residual (measured - predicted) vs {col}; extension: {label}"),
                ("sans-serif", 24),
            )
            .map_err(|e| err(&path, e))?;
        let panels = if effect.is_some() {
            root.split_evenly((1, 2))
        } else {
            vec![root.clone()]
        };
        let (x0, x1) = match &levels {
            Some(l) => (-0.5, l.len() as f64 - 0.5),
            None => range(x.iter().cloned()),
        };
        let (y0, y1) = range(before.iter().chain(after.iter()).cloned().chain([0.0]));
        let series: Vec<(&str, &Vec<f64>, RGBColor)> = if effect.is_some() {
            vec![
                ("before: baseline model", &before, BLUE),
                ("after: extended model", &after, RED),
            ]
        } else {
            vec![("baseline model (no extension named)", &before, BLUE)]
        };
        for (panel, (title, ys, color)) in panels.iter().zip(series) {
            let mut chart = ChartBuilder::on(panel)
                .caption(title, ("sans-serif", 20))
                .margin(12)
                .x_label_area_size(48)
                .y_label_area_size(72)
                .build_cartesian_2d(x0..x1, y0..y1)
                .map_err(|e| err(&path, e))?;
            let lv = levels.clone();
            let fmt = move |v: &f64| match &lv {
                Some(l) => {
                    let i = v.round();
                    if (v - i).abs() < 0.01 && i >= 0.0 && (i as usize) < l.len() {
                        l[i as usize].clone()
                    } else {
                        String::new()
                    }
                }
                None => format!("{v}"),
            };
            let mut mesh = chart.configure_mesh();
            mesh.x_desc(col.as_str())
                .y_desc("residual, g")
                .label_style(("sans-serif", 16))
                .axis_desc_style(("sans-serif", 18))
                .x_label_formatter(&fmt);
            if let Some(l) = &levels {
                // Ticks every 0.05 so one lands on each level; no vertical grid lines.
                mesh.x_labels(l.len() * 20 + 1).disable_x_mesh();
            }
            mesh.draw().map_err(|e| err(&path, e))?;
            chart
                .draw_series(LineSeries::new(
                    vec![(x0, 0.0), (x1, 0.0)],
                    BLACK.stroke_width(1),
                ))
                .map_err(|e| err(&path, e))?;
            chart
                .draw_series(
                    x.iter()
                        .zip(ys.iter())
                        .map(|(&a, &b)| Circle::new((a, b), 4, color.mix(0.65).filled())),
                )
                .map_err(|e| err(&path, e))?;
        }
        root.present().map_err(|e| err(&path, e))?;
    }
    files.push(path);

    let path = dir.join("predicted_vs_measured.svg");
    {
        let root = SVGBackend::new(&path, (760, 700)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&path, e))?;
        let (lo, hi) = range(
            m.iter()
                .chain(a.inputs.base.iter())
                .chain(ext.iter())
                .cloned(),
        );
        let mut chart = ChartBuilder::on(&root)
            .caption("Predicted vs measured mass per feed", ("sans-serif", 24))
            .margin(14)
            .x_label_area_size(50)
            .y_label_area_size(72)
            .build_cartesian_2d(lo..hi, lo..hi)
            .map_err(|e| err(&path, e))?;
        chart
            .configure_mesh()
            .x_desc("predicted, g")
            .y_desc("measured, g")
            .label_style(("sans-serif", 16))
            .axis_desc_style(("sans-serif", 18))
            .draw()
            .map_err(|e| err(&path, e))?;
        chart
            .draw_series(LineSeries::new(
                vec![(lo, lo), (hi, hi)],
                BLACK.stroke_width(1),
            ))
            .map_err(|e| err(&path, e))?
            .label("measured = predicted")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
        chart
            .draw_series(
                a.inputs
                    .base
                    .iter()
                    .zip(m)
                    .map(|(&p, &y)| Circle::new((p, y), 4, BLUE.mix(0.6).filled())),
            )
            .map_err(|e| err(&path, e))?
            .label(format!("baseline (RMSE {:.2} g)", a.base.rmse_g))
            .legend(|(x, y)| Circle::new((x + 10, y), 4, BLUE.filled()));
        if effect.is_some() {
            let rmse = (after.iter().map(|e| e * e).sum::<f64>() / after.len() as f64).sqrt();
            chart
                .draw_series(
                    ext.iter()
                        .zip(m)
                        .map(|(&p, &y)| Cross::new((p, y), 5, RED.stroke_width(2))),
                )
                .map_err(|e| err(&path, e))?
                .label(format!("extended, {label} (RMSE {rmse:.2} g, in-sample)"))
                .legend(|(x, y)| Cross::new((x + 10, y), 5, RED.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .label_font(("sans-serif", 16))
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .draw()
            .map_err(|e| err(&path, e))?;
        root.present().map_err(|e| err(&path, e))?;
    }
    files.push(path);
    Ok(files)
}
