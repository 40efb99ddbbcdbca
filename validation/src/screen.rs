//! Screening: every column (and a few derived ones: the baseline prediction, the approach
//! direction of the baffle) is tested for structure left in the relative residuals, plus a
//! test of the residuals' overall level (a one-sample t-test on the means of the
//! cross-validation folds: sessions, or contiguous blocks of the trial order), and the
//! family of p-values is Holm-corrected.
//!
//! Without a `session` column every feed counts as exchangeable: distance correlation with
//! permutations for numbers, Kruskal–Wallis for text, a CUSUM change-point test along
//! `trial`. With sessions ([`Sessions`]) a session's own offset must not pass for a
//! dependence on a column that changes with the session: a column is tested within sessions
//! (deviations from the session means, permuted only within sessions) when it varies within
//! them, and between sessions on the session means (parametric, like the level test) when it
//! is constant within them or mostly changes between them ([`BETWEEN_SHARE`]). The number of
//! permutations follows the number of tests ([`stats::permutations_for`]), so that Holm's
//! correction does not push every permutation p-value past the gate on a wide log.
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
    /// Without sessions `dcor`, `kruskal_wallis` or `cusum`; with sessions `dcor_within`,
    /// `kw_within`, `cusum_within` (within sessions, permuted within them), `t_sessions`,
    /// `f_sessions` or `step_sessions` (on session means); and `t_clusters`, the level test
    /// (on [`Derived::level`]).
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

/// The sessions of a log (its `session` column), each a block of rows: feeds of one
/// session share its hopper, pellets and set-up, so their residuals are not independent.
#[derive(Debug, Clone, PartialEq)]
pub struct Sessions {
    /// Session index of each row.
    pub of_row: Vec<usize>,
    /// The rows of each session; sessions ordered by their mean rank in the trial order.
    pub rows: Vec<Vec<usize>>,
}

impl Sessions {
    /// The sessions of `ds` from its `session` column, with `order` the trial order; `None`
    /// without the column or with fewer than two sessions.
    pub fn of_dataset(ds: &Dataset, order: &[usize]) -> Option<Sessions> {
        let (idx, levels) = ds.level_index(ds.col("session")?);
        if levels < 2 {
            return None;
        }
        let mut rank = vec![0usize; idx.len()];
        for (k, &i) in order.iter().enumerate() {
            rank[i] = k;
        }
        let mut mean_rank = vec![(0.0, 0usize); levels];
        for (i, &s) in idx.iter().enumerate() {
            mean_rank[s].0 += rank[i] as f64;
            mean_rank[s].1 += 1;
        }
        let mut by_order: Vec<usize> = (0..levels).collect();
        by_order.sort_by(|&a, &b| {
            let ma = mean_rank[a].0 / mean_rank[a].1 as f64;
            let mb = mean_rank[b].0 / mean_rank[b].1 as f64;
            ma.total_cmp(&mb)
        });
        let mut new_of_old = vec![0; levels];
        for (new, &old) in by_order.iter().enumerate() {
            new_of_old[old] = new;
        }
        let of_row: Vec<usize> = idx.iter().map(|&s| new_of_old[s]).collect();
        let mut rows = vec![Vec::new(); levels];
        for (i, &s) in of_row.iter().enumerate() {
            rows[s].push(i);
        }
        Some(Sessions { of_row, rows })
    }

    pub fn len(&self) -> usize {
        self.rows.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The mean of `v` over each session.
    pub fn means(&self, v: &[f64]) -> Vec<f64> {
        self.rows
            .iter()
            .map(|r| r.iter().map(|&i| v[i]).sum::<f64>() / r.len() as f64)
            .collect()
    }

    /// `v` less its session's mean.
    pub fn centred(&self, v: &[f64]) -> Vec<f64> {
        let m = self.means(v);
        v.iter().zip(&self.of_row).map(|(x, &s)| x - m[s]).collect()
    }

    /// Whether `v` takes more than one value in some session.
    fn varies_within(&self, v: &[f64]) -> bool {
        self.rows.iter().any(|r| r.iter().any(|&i| v[i] != v[r[0]]))
    }

    /// The share of `v`'s variance its session means carry (1 when it is constant within
    /// every session).
    fn between_share(&self, v: &[f64]) -> f64 {
        let m = stats::mean(v);
        let total: f64 = v.iter().map(|x| (x - m).powi(2)).sum();
        let between: f64 = self
            .means(v)
            .iter()
            .zip(&self.rows)
            .map(|(ms, r)| r.len() as f64 * (ms - m).powi(2))
            .sum();
        if total > 0.0 { between / total } else { 0.0 }
    }
}

/// Fewest sessions the session-level tests run on (a slope on session means needs two
/// degrees of freedom left).
pub const MIN_SESSIONS: usize = 4;

/// A column whose session means carry at least this share of its variance is also tested
/// between sessions (on session means): the dependence of a column that mostly changes from
/// session to session (humidity, temperature, the trial order) is mostly a dependence of
/// the session means, which the within-session test cannot see.
pub const BETWEEN_SHARE: f64 = 0.5;

/// A screened variable that got no test, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct Skipped {
    pub column: String,
    pub reason: String,
}

/// What [`screen`] needs besides the variables and residuals.
#[derive(Debug, Clone, Copy)]
pub struct Setup<'a> {
    /// The trial order ([`crate::baseline::trial_order`]).
    pub order: &'a [usize],
    /// Each row's cross-validation fold: the clusters of the level test.
    pub cluster: &'a [usize],
    /// The name the level test is listed under ([`Derived::level`]).
    pub level_name: &'a str,
    /// The log's sessions, when it has a `session` column.
    pub sessions: Option<&'a Sessions>,
    /// The level the screening is read at: the permutation count is set so that Holm's
    /// correction over every test can reach it ([`stats::permutations_for`]).
    pub alpha: f64,
    /// How far below `alpha` the smallest Holm-adjusted permutation p-value can reach:
    /// `alpha / resolution` ([`RESOLUTION`] on the whole log; the folds of the nested
    /// cross-validation, which only read pass or fail, use less,
    /// [`crate::analysis::FOLD_RESOLUTION`]).
    pub resolution: f64,
}

/// The whole log's permutation resolution: the smallest Holm-adjusted permutation p-value
/// can reach a fifth of the gate level ([`stats::permutations_for`]).
pub const RESOLUTION: f64 = 5.0;

/// The screening's tests and what it could not test.
#[derive(Debug, Clone, PartialEq)]
pub struct Screening {
    pub tests: Vec<Test>,
    pub skipped: Vec<Skipped>,
    /// Most permutations drawn for one permutation p-value.
    pub permutations: usize,
    /// Whether that count reaches [`stats::permutations_for`]'s target: the smallest
    /// permutation p-value times the number of tests is a fifth of `alpha` or less.
    pub resolution_ok: bool,
    /// How many of the tests take their p-value from permutations.
    pub permutation_tests: usize,
}

impl Screening {
    /// The smallest Holm-adjusted p-value a permutation test of this screening can reach:
    /// the number of tests over the permutations drawn plus one.
    pub fn permutation_floor_holm(&self) -> f64 {
        (self.tests.len() as f64 / (self.permutations + 1) as f64).min(1.0)
    }
}

/// One test to run (planned first, so the permutation count can follow the family size).
enum Job<'a> {
    /// Distance correlation, free permutations (no sessions).
    Dcor(&'a Variable, &'a [f64]),
    /// Distance correlation of within-session deviations, permuted within sessions.
    DcorWithin(&'a Variable, &'a [f64]),
    Cusum(&'a Variable, &'a [f64]),
    CusumWithin(&'a Variable, &'a [f64]),
    Kruskal(&'a Variable, &'a [String]),
    KruskalWithin(&'a Variable, &'a [String]),
    /// Slope of the session-mean residual on the session-mean value.
    SlopeSessions(&'a Variable, &'a [f64]),
    /// Step between consecutive sessions' mean residuals.
    StepSessions(&'a Variable, &'a [f64]),
    /// One-way ANOVA of session-mean residuals across a session-level text column.
    AnovaSessions(&'a Variable, &'a [String]),
}

impl Job<'_> {
    fn uses_permutations(&self) -> bool {
        matches!(
            self,
            Job::Dcor(..)
                | Job::DcorWithin(..)
                | Job::Cusum(..)
                | Job::CusumWithin(..)
                | Job::KruskalWithin(..)
        )
    }
}

/// Runs every test on the relative residuals `resid` (see the module header and
/// docs/validation.md, "Screening").
///
/// Without sessions every row is exchangeable: distance correlation (numbers) and
/// Kruskal–Wallis (text) on all rows, a CUSUM along `trial`. With sessions, a session's own
/// offset (its hopper, pellets, set-up) must not pass for a dependence on a column that
/// changes with the session: each column is tested within sessions (deviations from the
/// session means, permuted only within sessions) when it varies within them, and between
/// sessions (on session means, parametric, like the level test) when it is constant within
/// them or its session means carry most of its variance ([`BETWEEN_SHARE`]); `trial` gets
/// a CUSUM within sessions and a step test between them.
pub fn screen(vars: &[Variable], resid: &[f64], setup: &Setup) -> Screening {
    let n = resid.len();
    let sessions = setup.sessions;
    let mut skipped = Vec::new();
    let mut skip = |name: &str, reason: String| {
        skipped.push(Skipped {
            column: name.to_string(),
            reason,
        })
    };
    let mut jobs = Vec::new();
    for var in vars {
        match &var.values {
            Values::Num(x) => {
                let mut distinct = x.clone();
                distinct.sort_by(f64::total_cmp);
                distinct.dedup();
                if x.iter().any(|v| !v.is_finite()) {
                    skip(&var.name, "values that are not finite numbers".into());
                    continue;
                }
                if distinct.len() < 2 {
                    skip(
                        &var.name,
                        format!("one value ({}) in every row", distinct[0]),
                    );
                    continue;
                }
                let Some(ss) = sessions else {
                    jobs.push(Job::Dcor(var, x));
                    if var.name == "trial" {
                        jobs.push(Job::Cusum(var, x));
                    }
                    continue;
                };
                let within = ss.varies_within(x);
                let between = !within || ss.between_share(x) >= BETWEEN_SHARE;
                if within {
                    jobs.push(Job::DcorWithin(var, x));
                    if var.name == "trial" {
                        jobs.push(Job::CusumWithin(var, x));
                    }
                }
                if between && ss.len() >= MIN_SESSIONS {
                    jobs.push(Job::SlopeSessions(var, x));
                    if var.name == "trial" {
                        jobs.push(Job::StepSessions(var, x));
                    }
                } else if !within {
                    skip(
                        &var.name,
                        format!(
                            "constant within each session, and {} sessions are too few to \
                             test it on their means ({MIN_SESSIONS} needed)",
                            ss.len()
                        ),
                    );
                }
            }
            Values::Text(g) => {
                let mut levels = g.clone();
                levels.sort();
                levels.dedup();
                if levels.len() < 2 {
                    skip(
                        &var.name,
                        format!("one value ({:?}) in every row", levels[0]),
                    );
                    continue;
                }
                let constant_within = sessions
                    .is_some_and(|ss| ss.rows.iter().all(|r| r.iter().all(|&i| g[i] == g[r[0]])));
                if let (Some(ss), true) = (sessions, constant_within) {
                    if levels.len() >= ss.len() {
                        skip(
                            &var.name,
                            format!(
                                "one value per session ({} values, {} sessions): sessions \
                                 differ by the session-level noise as well, which it cannot \
                                 be told apart from",
                                levels.len(),
                                ss.len()
                            ),
                        );
                    } else if ss.len() < MIN_SESSIONS {
                        skip(
                            &var.name,
                            format!(
                                "constant within each session, and {} sessions are too few \
                                 to test it on their means ({MIN_SESSIONS} needed)",
                                ss.len()
                            ),
                        );
                    } else {
                        jobs.push(Job::AnovaSessions(var, g));
                    }
                    continue;
                }
                if levels.len() * 2 > n {
                    skip(
                        &var.name,
                        format!(
                            "text with {} distinct values in {n} rows (more than half of the \
                             rows: an identifier, not a grouping)",
                            levels.len()
                        ),
                    );
                    continue;
                }
                if sessions.is_some() {
                    jobs.push(Job::KruskalWithin(var, g));
                } else {
                    jobs.push(Job::Kruskal(var, g));
                }
            }
        }
    }
    let level = level_test(resid, setup.cluster);
    let m = jobs.len() + usize::from(level.is_some());
    let n_eff = n.min(DCOR_MAX_ROWS);
    let (max, resolution_ok) = stats::permutations_at(m, setup.alpha, n_eff, setup.resolution);
    let free = stats::Permutations { max, blocks: None };
    let within = sessions.map(|ss| stats::Permutations {
        max,
        blocks: Some(ss.rows.clone()),
    });
    let resid_c = sessions.map(|ss| ss.centred(resid));
    let resid_means = sessions.map(|ss| ss.means(resid));
    // Distance correlation is O(n²) in time and memory per permutation: above
    // DCOR_MAX_ROWS rows it runs on an evenly spaced subsample of that size.
    let sub: Option<Vec<usize>> =
        (n > DCOR_MAX_ROWS).then(|| (0..DCOR_MAX_ROWS).map(|k| k * n / DCOR_MAX_ROWS).collect());
    let dcor = |x: &[f64], y: &[f64], seed: u64, scheme: &stats::Permutations| match &sub {
        Some(idx) => {
            let xs: Vec<f64> = idx.iter().map(|&i| x[i]).collect();
            let ys: Vec<f64> = idx.iter().map(|&i| y[i]).collect();
            stats::dcor_test_with(&xs, &ys, seed, &scheme.on_subsample(idx))
        }
        None => stats::dcor_test_with(x, y, seed, scheme),
    };
    let test = |column: &str, test: &'static str, statistic: f64, p_value: f64| Test {
        column: column.to_string(),
        test,
        statistic,
        p_value,
        p_adjusted: 1.0,
        change_after: None,
    };
    let mut tests = Vec::new();
    let mut permutation_tests = 0;
    for job in &jobs {
        permutation_tests += usize::from(job.uses_permutations());
        let t = match *job {
            Job::Dcor(var, x) => {
                let t = dcor(x, resid, seed_of(&var.name, 1), &free);
                Some(test(&var.name, "dcor", t.statistic, t.p_value))
            }
            Job::DcorWithin(var, x) => {
                let (ss, scheme) = (
                    sessions.expect("sessions"),
                    within.as_ref().expect("sessions"),
                );
                let xc = ss.centred(x);
                let t = dcor(
                    &xc,
                    resid_c.as_ref().expect("sessions"),
                    seed_of(&var.name, 1),
                    scheme,
                );
                Some(test(&var.name, "dcor_within", t.statistic, t.p_value))
            }
            Job::Cusum(var, x) => {
                let y: Vec<f64> = setup.order.iter().map(|&i| resid[i]).collect();
                let (t, at) = stats::cusum_test_with(&y, seed_of(&var.name, 2), &free);
                let mut r = test(&var.name, "cusum", t.statistic, t.p_value);
                r.change_after = Some(x[setup.order[at]]);
                Some(r)
            }
            Job::CusumWithin(var, x) => {
                let ss = sessions.expect("sessions");
                let rc = resid_c.as_ref().expect("sessions");
                let y: Vec<f64> = setup.order.iter().map(|&i| rc[i]).collect();
                // The blocks as positions in the trial order.
                let mut blocks = vec![Vec::new(); ss.len()];
                for (k, &i) in setup.order.iter().enumerate() {
                    blocks[ss.of_row[i]].push(k);
                }
                let scheme = stats::Permutations {
                    max,
                    blocks: Some(blocks),
                };
                let (t, at) = stats::cusum_test_with(&y, seed_of(&var.name, 2), &scheme);
                let mut r = test(&var.name, "cusum_within", t.statistic, t.p_value);
                r.change_after = Some(x[setup.order[at]]);
                Some(r)
            }
            Job::Kruskal(var, g) => stats::kruskal_wallis(resid, g)
                .map(|(h, p, _)| test(&var.name, "kruskal_wallis", h, p)),
            Job::KruskalWithin(var, g) => stats::kruskal_wallis_perm(
                resid_c.as_ref().expect("sessions"),
                g,
                seed_of(&var.name, 3),
                within.as_ref().expect("sessions"),
            )
            .map(|t| test(&var.name, "kw_within", t.statistic, t.p_value)),
            Job::SlopeSessions(var, x) => {
                let ss = sessions.expect("sessions");
                stats::slope_test(&ss.means(x), resid_means.as_ref().expect("sessions"))
                    .map(|t| test(&var.name, "t_sessions", t.statistic, t.p_value))
            }
            Job::StepSessions(var, x) => {
                let ss = sessions.expect("sessions");
                stats::split_test(resid_means.as_ref().expect("sessions")).map(|(t, j)| {
                    let mut r = test(&var.name, "step_sessions", t.statistic, t.p_value);
                    // After the last trial of the sessions before the split.
                    r.change_after = ss.rows[..j]
                        .iter()
                        .flatten()
                        .map(|&i| x[i])
                        .max_by(f64::total_cmp);
                    r
                })
            }
            Job::AnovaSessions(var, g) => {
                let ss = sessions.expect("sessions");
                let sg: Vec<String> = ss.rows.iter().map(|r| g[r[0]].clone()).collect();
                stats::anova_test(resid_means.as_ref().expect("sessions"), &sg)
                    .map(|t| test(&var.name, "f_sessions", t.statistic, t.p_value))
            }
        };
        match t {
            Some(t) => tests.push(t),
            None => {
                let name = match job {
                    Job::Dcor(v, _)
                    | Job::DcorWithin(v, _)
                    | Job::Cusum(v, _)
                    | Job::CusumWithin(v, _)
                    | Job::SlopeSessions(v, _)
                    | Job::StepSessions(v, _) => &v.name,
                    Job::Kruskal(v, _) | Job::KruskalWithin(v, _) | Job::AnovaSessions(v, _) => {
                        &v.name
                    }
                };
                // Only when the column got no test at all (see below).
                skipped.push(Skipped {
                    column: name.clone(),
                    reason: "no spread left to weigh it against (the residuals are \
                             identical within its groups or on a line in its session means)"
                        .into(),
                });
            }
        }
    }
    // A column listed as skipped for one of its tests but tested by another is screened.
    skipped.retain(|s| !tests.iter().any(|t| t.column == s.column));
    skipped.dedup();
    if let Some(mut t) = level {
        t.column = setup.level_name.into();
        tests.push(t);
    }
    let adj = stats::holm(&tests.iter().map(|t| t.p_value).collect::<Vec<_>>());
    for (t, a) in tests.iter_mut().zip(adj) {
        t.p_adjusted = a;
    }
    Screening {
        tests,
        skipped,
        permutations: max,
        resolution_ok,
        permutation_tests,
    }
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

    fn sessions_of(k: usize, per: usize) -> Sessions {
        let of_row = sessions(k, per);
        let rows = (0..k).map(|s| (s * per..(s + 1) * per).collect()).collect();
        Sessions { of_row, rows }
    }

    /// Session offsets, and columns that change with the session: a humidity per session
    /// plus a little within it, the trial order, a lot per two sessions. The residuals carry
    /// nothing but each session's own offset (about 1 %) and the alternating noise. Before
    /// session 43 every feed was permuted freely, and the offsets made each of these
    /// columns a dependence (distance correlation at the 0.001 floor, Kruskal–Wallis on
    /// `lot` far below it).
    #[test]
    fn a_session_offset_is_no_dependence_of_a_column_that_changes_with_the_session() {
        let (k, per) = (6, 20);
        let n = k * per;
        let offsets = [0.012, -0.004, -0.015, 0.009, 0.002, -0.007];
        let humid = [48.0, 71.0, 55.0, 80.0, 62.0, 43.0];
        let resid: Vec<f64> = noise(n)
            .iter()
            .enumerate()
            .map(|(i, e)| e + offsets[i / per])
            .collect();
        let vars = vec![
            Variable {
                name: "humidity_pct".into(),
                values: Values::Num(
                    (0..n)
                        .map(|i| humid[i / per] + ((i * 7) % 5) as f64 * 0.3)
                        .collect(),
                ),
            },
            Variable {
                name: "trial".into(),
                values: Values::Num((0..n).map(|i| (i + 1) as f64).collect()),
            },
            Variable {
                name: "lot".into(),
                values: Values::Text((0..n).map(|i| format!("L{}", i / (2 * per))).collect()),
            },
        ];
        let order: Vec<usize> = (0..n).collect();
        let cluster = sessions(k, per);
        let ss = sessions_of(k, per);
        let run = |sessions: Option<&Sessions>| {
            screen(
                &vars,
                &resid,
                &Setup {
                    order: &order,
                    cluster: &cluster,
                    level_name: LEVEL,
                    sessions,
                    alpha: 0.05,
                    resolution: RESOLUTION,
                },
            )
        };
        let with = run(Some(&ss));
        for t in &with.tests {
            assert!(t.p_adjusted > 0.05, "{t:?}");
        }
        let tested: Vec<(&str, &str)> = with
            .tests
            .iter()
            .map(|t| (t.column.as_str(), t.test))
            .collect();
        for want in [
            ("humidity_pct", "dcor_within"),
            ("humidity_pct", "t_sessions"),
            ("trial", "cusum_within"),
            ("trial", "step_sessions"),
            ("lot", "f_sessions"),
        ] {
            assert!(tested.contains(&want), "{want:?} in {tested:?}");
        }
        // Every feed exchangeable (the old screening): the offsets pass for dependences.
        let free = run(None);
        let p = |col: &str| column_p(&free.tests, col);
        assert!(
            p("humidity_pct") < 0.05 && p("lot") < 0.05,
            "{:?}",
            free.tests
        );
    }

    /// A dependence within sessions is still found with sessions, and a step between them.
    #[test]
    fn a_dependence_within_sessions_and_a_step_between_them_are_found() {
        let (k, per) = (6, 20);
        let n = k * per;
        let x: Vec<f64> = (0..n).map(|i| ((i * 13) % 17) as f64).collect();
        let resid: Vec<f64> = noise(n)
            .iter()
            .enumerate()
            .map(|(i, e)| e + 0.002 * (x[i] - 8.0) + if i >= 2 * per { 0.02 } else { 0.0 })
            .collect();
        let vars = vec![
            Variable {
                name: "vibration".into(),
                values: Values::Num(x),
            },
            Variable {
                name: "trial".into(),
                values: Values::Num((0..n).map(|i| (i + 1) as f64).collect()),
            },
        ];
        let order: Vec<usize> = (0..n).collect();
        let cluster = sessions(k, per);
        let ss = sessions_of(k, per);
        let out = screen(
            &vars,
            &resid,
            &Setup {
                order: &order,
                cluster: &cluster,
                level_name: LEVEL,
                sessions: Some(&ss),
                alpha: 0.05,
                resolution: RESOLUTION,
            },
        );
        let get = |c: &str, t: &str| {
            out.tests
                .iter()
                .find(|x| x.column == c && x.test == t)
                .unwrap_or_else(|| panic!("{c} {t}: {:?}", out.tests))
                .clone()
        };
        assert!(get("vibration", "dcor_within").p_adjusted < 0.05);
        let step = get("trial", "step_sessions");
        assert!(step.p_adjusted < 0.05, "{step:?}");
        assert_eq!(step.change_after, Some(40.0));
        // 6 tests: the permutation count makes the floor a fifth of 0.05 at most.
        assert!(out.resolution_ok && out.permutation_floor_holm() <= 0.01);
    }
}
