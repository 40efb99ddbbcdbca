//! Screening: every column (and a few derived ones: the baseline prediction, the approach
//! direction of the baffle) is tested for structure left in the relative residuals —
//! distance correlation with permutations for numbers, Kruskal–Wallis for text, a CUSUM
//! change-point test along `trial` — plus a test of the residuals' overall level (a one-sample
//! t-test on the means of the cross-validation folds: sessions, or contiguous blocks of the
//! trial order), and the family of p-values is Holm-corrected.
//!
//! The analysis' own names (the approach direction, the level test) never share a name with
//! a column of the log ([`Derived`]): a log's `level` or `approach` column is screened as a
//! column of its own, and neither lends its p-value to the other.

use crate::baseline::Baseline;
use crate::data::{Dataset, Kind, Value};
use crate::stats;

/// Values of one screened variable, one per good row.
#[derive(Debug, Clone, PartialEq)]
pub enum Values {
    Num(Vec<f64>),
    Text(Vec<String>),
}

/// A variable the residuals are screened against.
#[derive(Debug, Clone, PartialEq)]
pub struct Variable {
    pub name: String,
    pub values: Values,
}

/// One screening test.
#[derive(Debug, Clone, PartialEq)]
pub struct Test {
    pub column: String,
    /// `dcor`, `kruskal_wallis`, `cusum` or `t_clusters` (on [`Derived::level`]).
    pub test: &'static str,
    pub statistic: f64,
    pub p_value: f64,
    /// Holm-adjusted over every test of the screening.
    pub p_adjusted: f64,
    /// For `cusum`: the trial after which the change is most likely.
    pub change_after: Option<f64>,
}

/// Largest sample the distance-correlation test runs on.
pub const DCOR_MAX_ROWS: usize = 800;

/// Name of the derived approach-direction variable (see [`Derived`]).
pub const APPROACH: &str = "approach";

/// Name under which the test of the residuals' overall level is listed (it belongs to no
/// column: a rate table off by one factor everywhere leaves nothing for a column to explain;
/// see [`Derived`]).
pub const LEVEL: &str = "level";

/// The names the analysis lists its own variable and test under in one log: [`APPROACH`]
/// and [`LEVEL`], unless the log has a column of that name; then the first of
/// `approach (derived)`, `approach (derived 2)`, ... that it has not. Every lookup by name
/// (a gate, a p-value, a plot) goes through these, so a column of the log never takes the
/// place of the analysis' own test.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Derived {
    pub approach: String,
    pub level: String,
}

impl Derived {
    pub fn for_dataset(ds: &Dataset) -> Self {
        let taken = |n: &str| ds.col(n).is_some() || crate::data::REQUIRED.contains(&n);
        let free = |base: &str| {
            let mut name = base.to_string();
            let mut k = 1;
            while taken(&name) {
                name = if k == 1 {
                    format!("{base} (derived)")
                } else {
                    format!("{base} (derived {k})")
                };
                k += 1;
            }
            name
        };
        Derived {
            approach: free(APPROACH),
            level: free(LEVEL),
        }
    }

    /// The listed name of a name in [`crate::effects::Effect::gate_columns`]: there
    /// [`APPROACH`] and [`LEVEL`] mean the analysis' own, every other name a column.
    pub fn resolve<'a>(&'a self, name: &'a str) -> &'a str {
        match name {
            APPROACH => &self.approach,
            LEVEL => &self.level,
            other => other,
        }
    }
}

/// Fewest clusters the level test runs on (it needs a spread between cluster means).
const MIN_CLUSTERS: usize = 3;

/// The variables of a dataset: required columns except `measured_g`, every extra column, the
/// baseline prediction (as `predicted_g` when the file has no such column) and the approach
/// direction when `prev_baffle_mm` is present (as [`Derived::approach`]).
pub fn variables(ds: &Dataset, base: &Baseline) -> Vec<Variable> {
    let derived = Derived::for_dataset(ds);
    let mut v = vec![
        Variable {
            name: "class".into(),
            values: Values::Text(ds.rows.iter().map(|r| r.class.clone()).collect()),
        },
        Variable {
            name: "baffle_mm".into(),
            values: Values::Num(ds.rows.iter().map(|r| r.baffle_mm).collect()),
        },
        Variable {
            name: "open_ms".into(),
            values: Values::Num(ds.rows.iter().map(|r| r.open_ms).collect()),
        },
    ];
    for (c, col) in ds.columns.iter().enumerate() {
        let values = match col.kind {
            Kind::Numeric => Values::Num(
                ds.rows
                    .iter()
                    .map(|r| match &r.values[c] {
                        Value::Num(x) => *x,
                        Value::Text(_) => f64::NAN,
                    })
                    .collect(),
            ),
            Kind::Text => Values::Text(ds.rows.iter().map(|r| ds.text(r, c)).collect()),
        };
        v.push(Variable {
            name: col.name.clone(),
            values,
        });
    }
    if ds.col("predicted_g").is_none() {
        v.push(Variable {
            name: "predicted_g".into(),
            values: Values::Num(base.ctx.iter().map(|c| c.base_g).collect()),
        });
    }
    if let Some(p) = ds.col("prev_baffle_mm") {
        v.push(Variable {
            name: derived.approach.clone(),
            values: Values::Text(
                ds.rows
                    .iter()
                    .map(|r| approach(ds.num(r, p).unwrap_or(r.baffle_mm), r.baffle_mm).to_string())
                    .collect(),
            ),
        });
    }
    v
}

/// Approach direction of the baffle: from a larger previous opening, the same, or a smaller.
pub fn approach(prev_mm: f64, now_mm: f64) -> &'static str {
    if prev_mm > now_mm + 1e-9 {
        "from_above"
    } else if prev_mm < now_mm - 1e-9 {
        "from_below"
    } else {
        "same"
    }
}

fn seed_of(name: &str, salt: u64) -> u64 {
    // FNV-1a: a fixed seed per column keeps the permutation p-values reproducible.
    let mut h: u64 = 0xcbf29ce484222325 ^ salt;
    for b in name.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x100000001b3);
    }
    h
}

/// Runs every test on the relative residuals `resid`; `order` is the trial order and
/// `cluster` each row's cross-validation fold, the clusters of the level test, which is
/// listed as `level_name` ([`Derived::level`]).
pub fn screen(
    vars: &[Variable],
    resid: &[f64],
    order: &[usize],
    cluster: &[usize],
    level_name: &str,
) -> Vec<Test> {
    let n = resid.len();
    let mut tests = Vec::new();
    for var in vars {
        match &var.values {
            Values::Num(x) => {
                let mut distinct = x.clone();
                distinct.sort_by(f64::total_cmp);
                distinct.dedup();
                if distinct.len() < 2 || x.iter().any(|v| !v.is_finite()) {
                    continue;
                }
                // Distance correlation is O(n²) in time and memory per permutation: above
                // DCOR_MAX_ROWS rows it runs on an evenly spaced subsample of that size.
                let t = if n > DCOR_MAX_ROWS {
                    let idx: Vec<usize> =
                        (0..DCOR_MAX_ROWS).map(|k| k * n / DCOR_MAX_ROWS).collect();
                    let xs: Vec<f64> = idx.iter().map(|&i| x[i]).collect();
                    let ys: Vec<f64> = idx.iter().map(|&i| resid[i]).collect();
                    stats::dcor_test(&xs, &ys, seed_of(&var.name, 1))
                } else {
                    stats::dcor_test(x, resid, seed_of(&var.name, 1))
                };
                tests.push(Test {
                    column: var.name.clone(),
                    test: "dcor",
                    statistic: t.statistic,
                    p_value: t.p_value,
                    p_adjusted: 1.0,
                    change_after: None,
                });
                if var.name == "trial" {
                    let y: Vec<f64> = order.iter().map(|&i| resid[i]).collect();
                    let (t, at) = stats::cusum_test(&y, seed_of(&var.name, 2));
                    tests.push(Test {
                        column: var.name.clone(),
                        test: "cusum",
                        statistic: t.statistic,
                        p_value: t.p_value,
                        p_adjusted: 1.0,
                        change_after: Some(x[order[at]]),
                    });
                }
            }
            Values::Text(g) => {
                let mut levels = g.clone();
                levels.sort();
                levels.dedup();
                if levels.len() < 2 || levels.len() * 2 > n {
                    continue;
                }
                if let Some((h, p, _)) = stats::kruskal_wallis(resid, g) {
                    tests.push(Test {
                        column: var.name.clone(),
                        test: "kruskal_wallis",
                        statistic: h,
                        p_value: p,
                        p_adjusted: 1.0,
                        change_after: None,
                    });
                }
            }
        }
    }
    if let Some(mut t) = level_test(resid, cluster) {
        t.column = level_name.into();
        tests.push(t);
    }
    let adj = stats::holm(&tests.iter().map(|t| t.p_value).collect::<Vec<_>>());
    for (t, a) in tests.iter_mut().zip(adj) {
        t.p_adjusted = a;
    }
    tests
}

/// The test of the residuals' overall level: is their mean zero? Feeds of one session share
/// its hopper, pellets and set-up, so their residuals are not independent, and a test on
/// single feeds would take a session's own offset for a level: the t-test runs on the
/// cluster means, `cluster[i]` being row i's cross-validation fold (a session, or a
/// contiguous block of the trial order; see `analysis`). Its degrees of freedom are the
/// clusters' less one, so it is conservative whenever the sessions differ for any other
/// reason.
fn level_test(resid: &[f64], cluster: &[usize]) -> Option<Test> {
    let k = cluster.iter().max().map_or(0, |m| m + 1);
    let mut sum = vec![0.0; k];
    let mut count = vec![0usize; k];
    for (&e, &c) in resid.iter().zip(cluster) {
        sum[c] += e;
        count[c] += 1;
    }
    let means: Vec<f64> = sum
        .iter()
        .zip(&count)
        .filter(|(_, c)| **c > 0)
        .map(|(s, c)| s / *c as f64)
        .collect();
    if means.len() < MIN_CLUSTERS {
        return None;
    }
    let (t, p) = stats::t_test_zero(&means);
    (!t.is_nan()).then_some(Test {
        column: LEVEL.into(),
        test: "t_clusters",
        statistic: t,
        p_value: p,
        p_adjusted: 1.0,
        change_after: None,
    })
}

/// Smallest adjusted p-value of the tests on a column (1 when it was not screened).
pub fn column_p(tests: &[Test], column: &str) -> f64 {
    tests
        .iter()
        .filter(|t| t.column == column)
        .map(|t| t.p_adjusted)
        .fold(1.0, f64::min)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sessions(k: usize, per: usize) -> Vec<usize> {
        (0..k * per).map(|i| i / per).collect()
    }

    /// ±0.5 % alternating noise: zero mean within every session.
    fn noise(n: usize) -> Vec<f64> {
        (0..n)
            .map(|i| if i % 2 == 0 { 0.005 } else { -0.005 })
            .collect()
    }

    #[test]
    fn the_level_test_sees_a_shift_of_every_session_and_not_one_odd_session() {
        let (k, per) = (6, 20);
        let n = k * per;
        let cluster = sessions(k, per);
        // 2 % everywhere, with a little spread between sessions: a level.
        let level: Vec<f64> = noise(n)
            .iter()
            .enumerate()
            .map(|(i, e)| e + 0.02 + 0.001 * (i / per) as f64)
            .collect();
        let t = level_test(&level, &cluster).unwrap();
        assert_eq!((t.column.as_str(), t.test), (LEVEL, "t_clusters"));
        assert!(t.p_value < 1e-4, "{t:?}");
        // One session 5 % off, the others not: 120 single feeds would call the mean of
        // 0.83 % a level (t ≈ 4.5); the six session means do not (t ≈ 1).
        let odd: Vec<f64> = noise(n)
            .iter()
            .enumerate()
            .map(|(i, e)| e + if i / per == 2 { 0.05 } else { 0.0 })
            .collect();
        let t = level_test(&odd, &cluster).unwrap();
        assert!(t.p_value > 0.2, "{t:?}");
        let (_, p_rows) = stats::t_test_zero(&odd);
        assert!(p_rows < 1e-3, "single feeds: p = {p_rows}");
        // Fewer than three clusters: no test.
        assert!(level_test(&level, &vec![0; n]).is_none());
    }
}
