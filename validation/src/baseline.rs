//! The baseline: the project's own prediction of every feed (the `predicted_g` column when
//! present, otherwise the rate table and the servo stroke model of the `rates` crate), its
//! residuals, their robust noise floor and the bias per class and baffle height.

use crate::ValidationError;
use crate::data::{BadRow, Dataset};
use crate::stats;
use rates::stroke::{MotionLimits, check_stroke, predicted_mass_g};
use rates::{RateCurve, RateTable};

/// Default hopper slope, degrees from vertical (the paper's optimum).
pub const DEFAULT_SLOPE_DEG: f64 = 63.0;
/// Servo limits the station's simulation config uses.
pub const DEFAULT_LIMITS: MotionLimits = MotionLimits {
    speed_mm_per_s: 200.0,
    accel_mm_per_s2: 4000.0,
};

/// What the baseline prediction is made from.
#[derive(Debug, Clone)]
pub struct Model {
    pub table: RateTable,
    pub limits: MotionLimits,
    pub slope_deg: f64,
    /// Baffle position when closed, mm.
    pub closed_mm: f64,
}

impl Model {
    /// The paper's table with the default servo limits.
    pub fn paper() -> Self {
        Model {
            table: RateTable::paper(),
            limits: DEFAULT_LIMITS,
            slope_deg: DEFAULT_SLOPE_DEG,
            closed_mm: 0.0,
        }
    }

    /// Classes accepted in a log: those of the table (A, B, C for the paper's).
    pub fn classes(&self) -> Vec<String> {
        let mut c = self.table.classes();
        for k in ["A", "B", "C"] {
            if !c.iter().any(|x| x == k) {
                c.push(k.to_string());
            }
        }
        c
    }
}

/// Per-row quantities the extensions need.
#[derive(Debug, Clone, PartialEq)]
pub struct RowCtx {
    /// Baseline prediction, g.
    pub base_g: f64,
    /// Rate at the commanded opening, g/s.
    pub rate_g_s: f64,
    /// Commanded hold, s.
    pub hold_s: f64,
    /// Index into [`Baseline::curves`] when the row's class and slope have a rate curve.
    pub curve: Option<usize>,
}

/// Mean residual of one class at one baffle height.
#[derive(Debug, Clone, PartialEq)]
pub struct BiasCell {
    pub class: String,
    pub baffle_mm: f64,
    pub n: usize,
    pub mean_g: f64,
    pub mean_rel_pct: f64,
    pub p_value: f64,
}

/// How the noise floor was estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NoiseSource {
    /// Spread within groups of identical settings.
    Replicates { groups: usize, rows: usize },
    /// Successive differences along the trial (or file) order.
    SuccessiveDifferences,
}

/// Baseline predictions and residual summaries.
#[derive(Debug, Clone)]
pub struct Baseline {
    pub ctx: Vec<RowCtx>,
    pub curves: Vec<RateCurve>,
    /// measured − predicted, g.
    pub resid_g: Vec<f64>,
    /// (measured − predicted) / predicted.
    pub resid_rel: Vec<f64>,
    pub rmse_g: f64,
    pub bias_g: f64,
    /// Robust SD of the relative noise.
    pub noise_rel: f64,
    pub noise_source: NoiseSource,
    pub bias_cells: Vec<BiasCell>,
    /// Whether the prediction came from the `predicted_g` column.
    pub from_column: bool,
}

impl Baseline {
    /// Predicts every row. Rows the model cannot predict (no flow at that opening, an opening
    /// outside the rate table's for the class, a `predicted_g` that is no mass) move to the
    /// dataset's bad rows; servo limits under which a stroke would take more than a minute
    /// ([`rates::stroke::check_stroke`]) refuse the run.
    pub fn compute(ds: &mut Dataset, model: &Model) -> Result<Self, ValidationError> {
        let pred_col = ds.col("predicted_g");
        let slope_col = ds.col("slope_deg");
        let mut curves: Vec<RateCurve> = Vec::new();
        let mut keys: Vec<(String, i64)> = Vec::new();
        let mut ctx = Vec::new();
        let mut keep = Vec::new();
        let mut moved = Vec::new();
        for row in ds.rows.drain(..) {
            let slope = slope_col
                .and_then(|c| match &row.values[c] {
                    crate::data::Value::Num(x) => Some(*x),
                    _ => None,
                })
                .unwrap_or(model.slope_deg);
            let key = (row.class.clone(), (slope * 1000.0).round() as i64);
            let curve = match keys.iter().position(|k| *k == key) {
                Some(i) => Some(i),
                None => match model.table.curve(&row.class, slope) {
                    Ok(c) => {
                        curves.push(c);
                        keys.push(key);
                        Some(curves.len() - 1)
                    }
                    Err(_) => None,
                },
            };
            let hold_s = row.open_ms / 1000.0;
            let given = pred_col.and_then(|c| match &row.values[c] {
                crate::data::Value::Num(x) => Some(*x),
                _ => None,
            });
            // The log's own prediction must be a mass (the model's no-flow rows are below).
            if let Some(p) = given
                && (p.is_nan() || p <= 0.0)
            {
                moved.push(BadRow {
                    line: row.line,
                    problem: format!(
                        "`predicted_g` = {p} is not a positive mass: the log's prediction, not \
                         the model, gives no feed here"
                    ),
                });
                continue;
            }
            // A row outside the openings the table measured for its class has no rate but an
            // extrapolated one (rates::RateCurve::rate_g_per_s): refused, as a no-flow row is.
            // A row where the class clogs, or below its zero-flow gap, is the model's no-flow
            // row when the model predicts it.
            if let Some(ci) = curve {
                let c = &curves[ci];
                let h = row.baffle_mm;
                let no_flow = given.is_none() && h <= c.range_mm().0 && c.rate_g_per_s(h) <= 0.0;
                if !no_flow && !c.covers(h) {
                    let (lo, hi) = c.range_mm();
                    let range = if lo == hi {
                        format!("{lo} mm only")
                    } else {
                        format!("{lo} to {hi} mm")
                    };
                    moved.push(BadRow {
                        line: row.line,
                        problem: format!(
                            "`baffle_mm` = {h} is outside the rate table's openings for class {} \
                             at {slope} deg ({range}): the model's rate there would be \
                             extrapolated, not measured",
                            row.class
                        ),
                    });
                    continue;
                }
            }
            let (base_g, rate) = match (given, curve) {
                (Some(p), Some(ci)) => (p, curves[ci].rate_g_per_s(row.baffle_mm)),
                (Some(p), None) => (p, if hold_s > 0.0 { p / hold_s } else { 0.0 }),
                (None, Some(ci)) => {
                    let c = &curves[ci];
                    check_stroke(model.limits, model.closed_mm, row.baffle_mm)
                        .map_err(ValidationError::Limits)?;
                    (
                        predicted_mass_g(c, model.limits, model.closed_mm, row.baffle_mm, hold_s),
                        c.rate_g_per_s(row.baffle_mm),
                    )
                }
                (None, None) => {
                    moved.push(BadRow {
                        line: row.line,
                        problem: format!(
                            "no `predicted_g` and the rate table has no flowing entry for class {} at slope {slope} deg",
                            row.class
                        ),
                    });
                    continue;
                }
            };
            if base_g.is_nan() || base_g <= 0.0 {
                moved.push(BadRow {
                    line: row.line,
                    problem: format!(
                        "the model predicts no flow for class {} at {} mm (below the zero-flow gap or clogged)",
                        row.class, row.baffle_mm
                    ),
                });
                continue;
            }
            ctx.push(RowCtx {
                base_g,
                rate_g_s: rate,
                hold_s,
                curve,
            });
            keep.push(row);
        }
        ds.rows = keep;
        ds.bad.extend(moved);
        ds.bad.sort_by_key(|b| b.line);

        let resid_g: Vec<f64> = ds
            .rows
            .iter()
            .zip(&ctx)
            .map(|(r, c)| r.measured_g - c.base_g)
            .collect();
        let resid_rel: Vec<f64> = resid_g
            .iter()
            .zip(&ctx)
            .map(|(e, c)| e / c.base_g)
            .collect();
        let rmse_g =
            (resid_g.iter().map(|e| e * e).sum::<f64>() / resid_g.len().max(1) as f64).sqrt();
        let bias_g = stats::mean(&resid_g);
        let (noise_rel, noise_source) = noise_floor(ds, &resid_rel);
        let bias_cells = bias_cells(ds, &resid_g, &resid_rel);
        Ok(Baseline {
            ctx,
            curves,
            resid_g,
            resid_rel,
            rmse_g,
            bias_g,
            noise_rel,
            noise_source,
            bias_cells,
            from_column: pred_col.is_some(),
        })
    }
}

/// Robust relative noise: from groups of identical settings when at least three groups have
/// replicates, else from successive differences along `trial` (file order without it).
fn noise_floor(ds: &Dataset, rel: &[f64]) -> (f64, NoiseSource) {
    let target = ds.col("target_g");
    let slope = ds.col("slope_deg");
    let key = |i: usize| {
        let r = &ds.rows[i];
        format!(
            "{}|{}|{}|{}|{}",
            r.class,
            r.baffle_mm,
            r.open_ms,
            target.map(|c| ds.text(r, c)).unwrap_or_default(),
            slope.map(|c| ds.text(r, c)).unwrap_or_default()
        )
    };
    let mut groups: std::collections::BTreeMap<String, Vec<f64>> = Default::default();
    for (i, e) in rel.iter().enumerate() {
        groups.entry(key(i)).or_default().push(*e);
    }
    let reps: Vec<&Vec<f64>> = groups.values().filter(|g| g.len() >= 2).collect();
    if reps.len() >= 3 {
        // Deviations from each group's mean, scaled by sqrt(k/(k-1)) to undo the shrinkage
        // towards a sample centre; deviations beyond 4 robust SDs (MAD) are dropped before
        // the pooled RMS, so one wild replicate does not set the floor.
        let mut dev = Vec::new();
        let mut rows = 0;
        for g in &reps {
            let m = stats::mean(g);
            let k = g.len() as f64;
            rows += g.len();
            dev.extend(g.iter().map(|v| (v - m) * (k / (k - 1.0)).sqrt()));
        }
        let mad = stats::mad_sd(&dev);
        let kept: Vec<f64> = dev
            .iter()
            .cloned()
            .filter(|d| mad.is_nan() || mad <= 0.0 || d.abs() <= 4.0 * mad)
            .collect();
        let s = (kept.iter().map(|d| d * d).sum::<f64>() / kept.len().max(1) as f64).sqrt();
        return (
            s,
            NoiseSource::Replicates {
                groups: reps.len(),
                rows,
            },
        );
    }
    let order = trial_order(ds);
    let d: Vec<f64> = order
        .windows(2)
        .map(|w| (rel[w[1]] - rel[w[0]]) / std::f64::consts::SQRT_2)
        .collect();
    let s = if d.is_empty() {
        f64::NAN
    } else {
        1.4826 * stats::median(&d.iter().map(|v| v.abs()).collect::<Vec<_>>())
    };
    (s, NoiseSource::SuccessiveDifferences)
}

/// Row indices sorted by `trial` (file order when absent or not numeric).
pub fn trial_order(ds: &Dataset) -> Vec<usize> {
    let mut order: Vec<usize> = (0..ds.rows.len()).collect();
    if let Some(c) = ds.col("trial") {
        order.sort_by(|&a, &b| {
            let x = ds.num(&ds.rows[a], c).unwrap_or(a as f64);
            let y = ds.num(&ds.rows[b], c).unwrap_or(b as f64);
            x.total_cmp(&y)
        });
    }
    order
}

fn bias_cells(ds: &Dataset, g: &[f64], rel: &[f64]) -> Vec<BiasCell> {
    let mut keys: Vec<(String, f64)> = ds
        .rows
        .iter()
        .map(|r| (r.class.clone(), r.baffle_mm))
        .collect();
    keys.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
    keys.dedup();
    keys.into_iter()
        .map(|(class, h)| {
            let idx: Vec<usize> = (0..ds.rows.len())
                .filter(|&i| ds.rows[i].class == class && ds.rows[i].baffle_mm == h)
                .collect();
            let eg: Vec<f64> = idx.iter().map(|&i| g[i]).collect();
            let er: Vec<f64> = idx.iter().map(|&i| rel[i]).collect();
            let (_, p) = stats::t_test_zero(&er);
            BiasCell {
                class,
                baffle_mm: h,
                n: idx.len(),
                mean_g: stats::mean(&eg),
                mean_rel_pct: 100.0 * stats::mean(&er),
                p_value: p,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const ABC: [&str; 3] = ["A", "B", "C"];

    fn classes() -> Vec<String> {
        ABC.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn model_prediction_is_the_rates_crate_stroke_model() {
        let text = "class,baffle_mm,open_ms,measured_g\nA,28,500,400\nC,28,500,10\nC,30,800,560\n";
        let mut ds = crate::read_csv_str(text, "t", &classes()).unwrap();
        let m = Model::paper();
        let b = Baseline::compute(&mut ds, &m).unwrap();
        // Class C clogs at 28 mm: the row moves to the bad rows with its line number.
        assert_eq!(ds.rows.len(), 2);
        assert_eq!(ds.bad.len(), 1);
        assert_eq!(ds.bad[0].line, 3);
        assert!(
            ds.bad[0].problem.contains("no flow"),
            "{}",
            ds.bad[0].problem
        );
        let curve = m.table.curve("A", 63.0).unwrap();
        let want = predicted_mass_g(&curve, DEFAULT_LIMITS, 0.0, 28.0, 0.5);
        assert!((b.ctx[0].base_g - want).abs() < 1e-12);
        assert!((b.resid_g[0] - (400.0 - want)).abs() < 1e-12);
        assert!((b.ctx[0].rate_g_s - 625.3).abs() < 1e-9);
    }

    #[test]
    fn predicted_column_wins_and_replicates_set_the_noise_floor() {
        // Three groups of two replicates, relative deviations ±1 %: the pooled SD of a pair
        // (x ± d) is d·√2 per group member after the √(k/(k−1)) rescaling, i.e. 1.414 %.
        let mut text = String::from("class,baffle_mm,open_ms,measured_g,predicted_g\n");
        for (h, p) in [(26.0, 500.0), (28.0, 600.0), (30.0, 700.0)] {
            text.push_str(&format!("A,{h},800,{},{p}\n", p * 1.01));
            text.push_str(&format!("A,{h},800,{},{p}\n", p * 0.99));
        }
        let mut ds = crate::read_csv_str(&text, "t", &classes()).unwrap();
        let b = Baseline::compute(&mut ds, &Model::paper()).unwrap();
        assert!(b.from_column);
        assert_eq!(b.ctx[0].base_g, 500.0);
        assert!(matches!(
            b.noise_source,
            NoiseSource::Replicates { groups: 3, rows: 6 }
        ));
        assert!(
            (b.noise_rel - 0.01 * 2f64.sqrt()).abs() < 1e-9,
            "{}",
            b.noise_rel
        );
        assert!(b.bias_g.abs() < 1e-9);
    }
}
