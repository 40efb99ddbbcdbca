//! The analysis: baseline → screening → fit of every applicable extension → selection by
//! AICc with a grouped cross-validation check → the named cause (or none) and its held-out
//! gain.
//!
//! Decision rule (all three must hold to name a cause):
//! 1. the extension's F-test, Bonferroni-corrected over every candidate fitted, is below
//!    `alpha` (0.01): against the baseline, and for what it explains beyond one overall
//!    factor (the larger p of the two; the overall level is the level test's);
//! 2. a screening test of a column the effect acts through is significant after Holm's
//!    correction (`gate_alpha`, 0.05) — this keeps grid-searched parameters (the step's trial,
//!    the head scale) from making their own F-test anti-conservative: the screening p-values
//!    are permutation-based (within sessions when there are sessions) or on session means,
//!    and valid when feeds of a session share an offset;
//! 3. its grouped cross-validated RMSE is below the baseline's.
//!
//! Among eligible candidates the named effect with the lowest AICc wins; a generic
//! (`unexplained`) dependence wins only when no named effect is eligible, or when its AICc is
//! lower by more than `generic_margin` (strong evidence that the named effect does not fit)
//! and its grouped cross-validated RMSE is lower too; with sessions also counted on them:
//! the sessions' held-out RMSE under the named effect over the generic one's must be above
//! 1 by a one-sided t-test on their logs (`generic_session_alpha`, 0.05; AICc counts feeds,
//! and a session's feeds share its offset: [`SessionComparison`]).
//! The reported p-value is the larger of (1) and (2): an intersection–union test at level α.
//!
//! A choice is still not named when its fit is not evidence: an estimate on its parameter's
//! bound (the data want more of the effect than it physically allows; its F-test and interval
//! are a constrained fit's) or a fit that leaves no spread at all (rows identical within the
//! effect's groups). The report then says so and names no cause. Before any of this the log
//! passes [`sanity::check`]: a column in the wrong unit or rows without spread are refused.
//! A cause named on a log with sessions whose screening evidence is on the session means
//! alone is kept, with a note of what else changes between sessions ([`BetweenSessions`]).

use crate::ValidationError;
use crate::baseline::{Baseline, Model, trial_order};
use crate::data::Dataset;
use crate::effects::{self, Candidate, Effect, Fit, Inputs};
use crate::sanity;
use crate::screen::{self, Derived, Sessions, Skipped, Test, Variable};
use statrs::distribution::{ContinuousCDF, FisherSnedecor};

/// Tunables of the analysis.
#[derive(Debug, Clone)]
pub struct AnalysisOptions {
    pub model: Model,
    pub alpha: f64,
    pub gate_alpha: f64,
    pub min_rows: usize,
    pub generic_margin: f64,
    /// With sessions, the level of the one-sided test across sessions that the generic
    /// dependence's held-out error is lower than the named effect's ([`SessionComparison`]);
    /// without sessions it is not used.
    pub generic_session_alpha: f64,
    /// Whether to estimate the held-out gain by nested cross-validation (the analysis rerun
    /// on each outer fold's training part, [`Nested`]). Off, the held-out figures are the
    /// refit-only ones (optimistic: the screening and the choice saw every row); only for
    /// callers that read the verdict alone (the seed sweeps of the null logs).
    pub nested: bool,
}

impl Default for AnalysisOptions {
    fn default() -> Self {
        AnalysisOptions {
            model: Model::paper(),
            alpha: 0.01,
            gate_alpha: 0.05,
            min_rows: 10,
            generic_margin: 10.0,
            generic_session_alpha: 0.05,
            nested: true,
        }
    }
}

/// One fitted candidate with its scores.
#[derive(Debug, Clone)]
pub struct Scored {
    pub cand: Candidate,
    pub fit: Fit,
    pub aicc: f64,
    /// Baseline AICc minus this one's: positive is better than the baseline.
    pub delta_aicc: f64,
    pub p_f: f64,
    pub p_f_adj: f64,
    /// Smallest Holm-adjusted screening p over the columns the effect acts through.
    pub gate_p: f64,
    pub cv_rmse_g: Option<f64>,
    pub eligible: bool,
    /// Why the fit is no evidence even if it passes the tests; such a candidate is never
    /// named.
    pub refusal: Option<Refusal>,
}

/// Why a fitted candidate is no evidence for its effect.
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    /// An estimate on its parameter's bound ([`effects::at_bound`]).
    AtBound {
        param: String,
        estimate: f64,
        bound: f64,
    },
    /// The fit leaves no spread: every row predicted exactly.
    ExactFit,
}

impl Refusal {
    /// A few words for the candidates table.
    pub fn short(&self) -> &'static str {
        match self {
            Refusal::AtBound { .. } => "on its bound",
            Refusal::ExactFit => "exact fit",
        }
    }
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Refusal::AtBound {
                param,
                estimate,
                bound,
            } => write!(
                f,
                "its fit hit the bound of its parameter ({param} = {estimate:.5}, bound \
                 {bound}): the data want more of the effect than it physically allows, so its \
                 F-test and interval are a constrained fit's (a unit mistake, a wrong class or \
                 rate table is likelier than the effect)"
            ),
            Refusal::ExactFit => write!(
                f,
                "it fits every row exactly: no spread is left to test it against (rows \
                 identical within its groups)"
            ),
        }
    }
}

/// The outcome of one analysis.
#[derive(Debug, Clone)]
pub struct Analysis {
    pub ds: Dataset,
    pub base: Baseline,
    pub inputs: Inputs,
    pub vars: Vec<Variable>,
    pub tests: Vec<Test>,
    /// Columns the screening could not test, or that it flagged but no extension can be
    /// fitted on, with the reason: a column left out is named, never dropped silently.
    pub skipped: Vec<Skipped>,
    /// The number of sessions the screening tested within and between (`None`: the log has
    /// no `session` column, and every row counts as exchangeable).
    pub sessions: Option<usize>,
    /// Most permutations drawn for one permutation p-value of the screening.
    pub permutations: usize,
    /// Whether that count let the smallest permutation p-value, after Holm's correction over
    /// every test, reach a fifth of the gate level ([`crate::stats::permutations_for`]).
    pub resolution_ok: bool,
    /// The smallest Holm-adjusted p-value a permutation test of the screening could reach.
    pub permutation_floor_holm: f64,
    /// Sorted by `delta_aicc`, best first.
    pub candidates: Vec<Scored>,
    /// Index into `candidates` of the named cause.
    pub cause: Option<usize>,
    /// Index into `candidates` of the choice that was not named because its fit is no
    /// evidence ([`Scored::refusal`]).
    pub refused: Option<usize>,
    /// The names of the analysis' own variable and test in this log.
    pub derived: Derived,
    pub cause_p: f64,
    /// Why no cause was named, or what was checked.
    pub note: String,
    /// Indices into `tests` of the screening tests significant at the gate level
    /// (Holm-adjusted): with no cause named, a discrepancy the data show that none of the
    /// candidate effects explains out of sample, which the report must not call "none".
    pub flagged: Vec<usize>,
    /// The gate level the screening was read at ([`AnalysisOptions::gate_alpha`]): `flagged`
    /// holds the tests below it, and the report stars the same ones.
    pub gate_alpha: f64,
    pub folds: usize,
    pub fold_by: String,
    /// The baseline's held-out RMSE, g: its RMSE (it has no fitted parameters).
    pub heldout_baseline_rmse_g: f64,
    /// The headline held-out RMSE, g, and its reduction against the baseline's, %: the
    /// nested estimate ([`Nested`]) when it was computed, else the refit-only one.
    pub heldout_extended_rmse_g: f64,
    pub gain_pct: f64,
    /// The refit-only estimate: the named cause's grouped cross-validated RMSE, its
    /// parameters refitted without each fold but the screening and the choice made on
    /// every row, so optimistic (the baseline's when nothing is named); the selection's own
    /// criterion. Kept beside the nested figure to show how much the selection leaked.
    pub refit_only_extended_rmse_g: f64,
    pub refit_only_gain_pct: f64,
    /// The nested cross-validation, fold by fold (`None` when [`AnalysisOptions::nested`]
    /// is off).
    pub nested: Option<Nested>,
    /// With sessions, the held-out comparison of the best eligible generic dependence with
    /// the best eligible named effect counted on sessions, which the generic one must pass
    /// to be chosen (`None`: no session column, or not both eligible).
    pub generic_vs_named: Option<SessionComparison>,
    /// With sessions, when the named cause's screening evidence is only on the session
    /// means: those tests and the other columns tested there ([`BetweenSessions`]).
    pub between_sessions: Option<BetweenSessions>,
}

impl Analysis {
    pub fn cause(&self) -> Option<&Scored> {
        self.cause.map(|i| &self.candidates[i])
    }

    /// Extended prediction of every row under the named cause (baseline when none).
    pub fn extended_prediction(&self) -> Vec<f64> {
        match self.cause() {
            Some(s) => (0..self.inputs.n())
                .map(|i| effects::predict(&s.cand, &self.inputs, &s.fit, i))
                .collect(),
            None => self.inputs.base.clone(),
        }
    }
}

/// AICc of a Gaussian least-squares fit with `k` parameters: K = k + 1 counts the noise
/// variance, which the likelihood estimates as well (the baseline, k = 0, has K = 1).
/// Before session 43 K was k, which made every extension's penalty too small by one
/// parameter, most at small n.
fn aicc(n: usize, rss: f64, k: usize) -> f64 {
    let k = k + 1;
    let n_f = n as f64;
    let k_f = k as f64;
    let pen = if n > k + 1 {
        2.0 * k_f * (k_f + 1.0) / (n_f - k_f - 1.0)
    } else {
        f64::INFINITY
    };
    n_f * (rss.max(1e-300) / n_f).ln() + 2.0 * k_f + pen
}

/// Fold labels for grouped cross-validation: by `session` when it has at least three
/// values, else contiguous blocks of the trial order `order` ([`trial_order`]; file order
/// without `trial`).
fn folds(ds: &Dataset, order: &[usize]) -> (Vec<usize>, usize, String) {
    let n = ds.rows.len();
    if let Some(c) = ds.col("session") {
        let (idx, levels) = ds.level_index(c);
        if levels >= 3 {
            let k = levels.min(10);
            let fold = idx.iter().map(|s| s % k).collect();
            return (fold, k, format!("session ({levels} sessions, {k} folds)"));
        }
    }
    let k = 5.min(n);
    let mut fold = vec![0; n];
    for (rank, &i) in order.iter().enumerate() {
        fold[i] = rank * k / n;
    }
    let by = if ds.col("trial").is_some() {
        "trial"
    } else {
        "file"
    };
    (
        fold,
        k,
        format!("contiguous blocks of the {by} order ({k} folds)"),
    )
}

/// Each row's squared held-out error under candidate `c` in the grouped cross-validation
/// (`fold`, `k` folds): every row is held out exactly once.
fn cv_sq_errors(c: &Candidate, inp: &Inputs, fold: &[usize], k: usize) -> Vec<f64> {
    let n = inp.n();
    let mut sq = vec![0.0; n];
    for f in 0..k {
        let train: Vec<usize> = (0..n).filter(|&i| fold[i] != f).collect();
        let test: Vec<usize> = (0..n).filter(|&i| fold[i] == f).collect();
        let fitted = effects::fit(c, inp, &train);
        for &i in &test {
            let pred = match &fitted {
                Some(ft) => effects::predict(c, inp, ft, i),
                None => inp.base[i],
            };
            sq[i] = (inp.measured[i] - pred).powi(2);
        }
    }
    sq
}

/// The grouped cross-validated RMSE of the squared held-out errors `sq`, g.
fn rmse_of(sq: &[f64]) -> f64 {
    (sq.iter().sum::<f64>() / sq.len() as f64).sqrt()
}

/// The generic dependence against the best named effect on a log with sessions, counted on
/// sessions (see [`select`]): each session's held-out RMSE under either, and the one-sided
/// t-test, on G − 1 degrees of freedom, that the mean over sessions of the log of their
/// ratio (named over generic) is above zero.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionComparison {
    /// Index into the candidates of the named effect and of the generic dependence.
    pub named: usize,
    pub generic: usize,
    /// Each session's held-out RMSE under the named effect and under the generic
    /// dependence, g (sessions in trial order, [`Sessions`]).
    pub named_rmse_g: Vec<f64>,
    pub generic_rmse_g: Vec<f64>,
    /// Sessions whose held-out error is lower under the generic dependence.
    pub generic_better: usize,
    /// The geometric mean over sessions of the named effect's held-out RMSE over the
    /// generic one's (above 1: the generic dependence predicts held-out sessions better).
    pub ratio: f64,
    /// One-sided p-value (1 when there is no test: fewer than two sessions, log ratios not
    /// finite, or without spread and not all above zero; with the same ratio above 1 in every
    /// session the sign test's 2^−G).
    pub p: f64,
    /// The level `p` must be below for the generic dependence to replace the named effect
    /// ([`AnalysisOptions::generic_session_alpha`]).
    pub alpha: f64,
}

impl SessionComparison {
    /// Compares the held-out squared errors `named` and `generic` (row by row) over
    /// `sessions`; `a` and `g` are the candidates' indices.
    fn new(
        sessions: &Sessions,
        (a, g): (usize, usize),
        (named, generic): (&[f64], &[f64]),
        alpha: f64,
    ) -> Self {
        let rmse = |sq: &[f64]| -> Vec<f64> {
            sessions
                .rows
                .iter()
                .map(|r| (r.iter().map(|&i| sq[i]).sum::<f64>() / r.len() as f64).sqrt())
                .collect()
        };
        let (rn, rg) = (rmse(named), rmse(generic));
        // The log of the ratio of mean squares: scale-free, so a session of large rations
        // (or a large offset) does not outweigh the others as a difference of sums of
        // squares would.
        let log_ratio: Vec<f64> = rn
            .iter()
            .zip(&rg)
            .map(|(n, g)| 2.0 * (n / g).ln())
            .collect();
        let (t, p_two) = crate::stats::t_test_zero(&log_ratio);
        let g_count = log_ratio.len();
        // One-sided, that the mean log ratio is above zero, from the two-sided p.
        let p = if t.is_finite() {
            if t > 0.0 {
                p_two / 2.0
            } else {
                1.0 - p_two / 2.0
            }
        } else if g_count >= 2 && log_ratio.iter().all(|&l| l.is_finite() && l > 0.0) {
            // The same ratio in every session (no spread for a t-test): the sign test's p,
            // every session better.
            0.5f64.powi(g_count as i32)
        } else {
            1.0
        };
        SessionComparison {
            named: a,
            generic: g,
            generic_better: rn.iter().zip(&rg).filter(|(n, g)| g < n).count(),
            ratio: (0.5 * crate::stats::mean(&log_ratio)).exp(),
            named_rmse_g: rn,
            generic_rmse_g: rg,
            p,
            alpha,
        }
    }
}

/// The screening tests on session means ([`Test::test`]): a pattern across the sessions.
/// The level test (`t_clusters`) is not one: a level is common to every session.
pub const SESSION_MEAN_TESTS: [&str; 3] = ["t_sessions", "f_sessions", "step_sessions"];

/// A named cause whose screening evidence is on the session means alone (session 52): each
/// screening test of a column it acts through that passes the gate is a test on the session
/// means, none within sessions. Its evidence is then one point per session, and anything
/// else that changes from session to session fits the same points, the sessions' own
/// offsets included. Under 1 % session noise a hidden drift was named `moisture` where the
/// humidity's session means ran with the trial order (r = 0.96), and a null log named an
/// `unexplained` dependence on `temp_c` (`review_mc.rs`, `explore_session_noise`,
/// `explore_null`). The choice stays; the report says what it rests on.
#[derive(Debug, Clone, PartialEq)]
pub struct BetweenSessions {
    /// Sessions.
    pub sessions: usize,
    /// The cause's gate tests below the gate level, lowest Holm p first: column, test,
    /// Holm-adjusted p.
    pub tests: Vec<(String, &'static str, f64)>,
    /// The other columns tested on the session means, with the correlation over sessions
    /// of their session means with those of the first test's column (`None`: either is
    /// text); highest |r| first, text columns last.
    pub others: Vec<(String, Option<f64>)>,
}

/// The [`BetweenSessions`] of a cause acting through `columns` (the names as the screening
/// lists them), from the screening's `tests` read at `gate_alpha`; `None` when no test of
/// those columns passes, or one within sessions does.
pub fn between_sessions(
    columns: &[&str],
    tests: &[Test],
    gate_alpha: f64,
    vars: &[Variable],
    sessions: &Sessions,
) -> Option<BetweenSessions> {
    let mut gate: Vec<&Test> = tests
        .iter()
        .filter(|t| columns.contains(&t.column.as_str()) && t.p_adjusted < gate_alpha)
        .collect();
    if gate.is_empty() || !gate.iter().all(|t| SESSION_MEAN_TESTS.contains(&t.test)) {
        return None;
    }
    gate.sort_by(|a, b| a.p_adjusted.total_cmp(&b.p_adjusted));
    let means = |name: &str| -> Option<Vec<f64>> {
        match &vars.iter().find(|v| v.name == name)?.values {
            screen::Values::Num(x) => Some(sessions.means(x)),
            screen::Values::Text(_) => None,
        }
    };
    let reference = means(&gate[0].column);
    let mut others: Vec<(String, Option<f64>)> = Vec::new();
    for t in tests {
        if SESSION_MEAN_TESTS.contains(&t.test)
            && !columns.contains(&t.column.as_str())
            && !others.iter().any(|(c, _)| *c == t.column)
        {
            let r = match (&reference, means(&t.column)) {
                (Some(a), Some(b)) => crate::stats::pearson(a, &b),
                _ => None,
            };
            others.push((t.column.clone(), r));
        }
    }
    others.sort_by(|a, b| match (a.1, b.1) {
        (Some(x), Some(y)) => y.abs().total_cmp(&x.abs()),
        (Some(_), None) => std::cmp::Ordering::Less,
        (None, Some(_)) => std::cmp::Ordering::Greater,
        (None, None) => std::cmp::Ordering::Equal,
    });
    Some(BetweenSessions {
        sessions: sessions.len(),
        tests: gate
            .iter()
            .map(|t| (t.column.clone(), t.test, t.p_adjusted))
            .collect(),
        others,
    })
}

/// Which run of the selection this is: on the whole log (the reported analysis) or on the
/// training part of an outer fold of the nested cross-validation, where only the choice is
/// kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Pass {
    Whole,
    Fold,
}

/// What one run of the screening, the fits, the gates and the choice saw and chose.
struct Selection {
    screening: screen::Screening,
    skipped: Vec<Skipped>,
    derived: Derived,
    vars: Vec<Variable>,
    sessions: Option<usize>,
    candidates: Vec<Scored>,
    cause: Option<usize>,
    refused: Option<usize>,
    cause_p: f64,
    note: String,
    fold: Vec<usize>,
    k: usize,
    fold_by: String,
    session_check: Option<SessionComparison>,
}

/// Screening, fit of every applicable extension, gates and choice on one log (the whole log,
/// or the training part of an outer fold: `pass`). Inside a fold the permutation tests draw
/// fewer permutations ([`FOLD_RESOLUTION`]) and only the candidates the choice compares get
/// a cross-validated error: the same choice, at a fraction of the cost.
fn select(
    ds: &Dataset,
    base: &Baseline,
    inputs: &Inputs,
    opts: &AnalysisOptions,
    pass: Pass,
) -> Selection {
    let n = inputs.n();
    let derived = Derived::for_dataset(ds);
    let vars = screen::variables(ds, base);
    let order = trial_order(ds);
    let (fold, k, fold_by) = folds(ds, &order);
    let sessions = Sessions::of_dataset(ds, &order);
    let screening = screen::screen(
        &vars,
        &base.resid_rel,
        &screen::Setup {
            order: &order,
            cluster: &fold,
            level_name: &derived.level,
            sessions: sessions.as_ref(),
            alpha: opts.gate_alpha,
            resolution: match pass {
                Pass::Whole => screen::RESOLUTION,
                Pass::Fold => FOLD_RESOLUTION,
            },
        },
    );
    let tests = &screening.tests;
    let mut skipped = screening.skipped.clone();

    let mut cands = effects::named_candidates(inputs);
    for v in &vars {
        if v.name == "class" {
            continue; // a generic dependence on class is exactly `class_scale`
        }
        if screen::column_p(tests, &v.name) < opts.gate_alpha {
            match effects::unexplained_candidate(v) {
                Some(c) => cands.push(c),
                None => skipped.push(Skipped {
                    column: v.name.clone(),
                    reason: effects::no_candidate_reason(v),
                }),
            }
        }
    }
    let all: Vec<usize> = (0..n).collect();
    let rss0: f64 = base.resid_rel.iter().map(|e| e * e).sum();
    let aicc0 = aicc(n, rss0, 0);
    let n_cands = cands.len().max(1) as f64;
    let rss_level = cands
        .iter()
        .find(|c| c.effect == Effect::RateLevel)
        .and_then(|c| effects::fit(c, inputs, &all))
        .map(|f| f.rss);
    let mut scored: Vec<Scored> = Vec::new();
    for c in cands {
        let Some(fit) = effects::fit(&c, inputs, &all) else {
            continue;
        };
        let k = c.k();
        let a = aicc(n, fit.rss, k);
        // The F-test has two parts, and both must pass (the larger p is the test's): the
        // extension against the baseline, and what it explains beyond one overall factor
        // (the one-factor fit, `rate_level`): an extension that carries a level of its own
        // (one scale per class, the generic dependence's level) against that fit with one
        // parameter fewer, any other with an overall level beside it against the same fit.
        // The overall level itself is the level test's, over sessions (or blocks of the
        // trial order): on single feeds a session-to-session noise's mean level counted for
        // every extension (session 43: a null log with 1 % session noise named `backlash`,
        // 0.08 mm, and an `unexplained` dependence on `approach`, its three levels all about
        // -1 %). `rate_level` itself is tested against the baseline only.
        let f_test = |r0: f64, r1: f64, df1: usize, df2: usize| {
            if r1 < r0 && df1 > 0 && df2 > 0 {
                let f = ((r0 - r1) / df1 as f64) / (r1.max(1e-300) / df2 as f64);
                FisherSnedecor::new(df1 as f64, df2 as f64)
                    .map(|d| d.sf(f))
                    .unwrap_or(1.0)
            } else {
                1.0
            }
        };
        let p_baseline = f_test(rss0, fit.rss, k, n.saturating_sub(k));
        let p_beyond_level = match rss_level {
            _ if c.effect == Effect::RateLevel => None,
            Some(r) if c.effect.carries_level() => {
                (k > 1).then(|| f_test(r, fit.rss, k - 1, n.saturating_sub(k)))
            }
            Some(r) => c
                .with_level()
                .and_then(|cl| effects::fit(&cl, inputs, &all))
                .map(|fl| f_test(r, fl.rss.min(fit.rss), k, n.saturating_sub(k + 1))),
            None => None,
        };
        let p_f = p_baseline.max(p_beyond_level.unwrap_or(0.0));
        let gate_p = if c.effect == Effect::Unexplained {
            screen::column_p(tests, &c.column)
        } else {
            c.effect
                .gate_columns()
                .iter()
                .map(|g| screen::column_p(tests, derived.resolve(g)))
                .fold(1.0, f64::min)
        };
        let p_f_adj = (p_f * n_cands).min(1.0);
        let eligible = p_f_adj < opts.alpha && gate_p < opts.gate_alpha && a < aicc0;
        let refusal = if let Some((param, estimate, bound)) = effects::at_bound(&c, &fit) {
            Some(Refusal::AtBound {
                param,
                estimate,
                bound,
            })
        } else if rss0 > 0.0 && fit.rss <= 1e-20 * rss0 {
            Some(Refusal::ExactFit)
        } else {
            None
        };
        scored.push(Scored {
            cand: c,
            fit,
            aicc: a,
            delta_aicc: aicc0 - a,
            p_f,
            p_f_adj,
            gate_p,
            cv_rmse_g: None,
            eligible,
            refusal,
        });
    }
    scored.sort_by(|a, b| b.delta_aicc.total_cmp(&a.delta_aicc));

    let mut best_named = scored
        .iter()
        .position(|s| s.eligible && s.cand.effect != Effect::Unexplained);
    // `drift` and `moisture` carry a level of their own, so they nest `rate_level` and beat
    // its AICc whenever their slope passes the F-test, which counts feeds, not sessions.
    let level = scored
        .iter()
        .position(|s| s.eligible && s.cand.effect == Effect::RateLevel);
    let best_generic = scored
        .iter()
        .position(|s| s.eligible && s.cand.effect == Effect::Unexplained);
    // Held-out error (grouped cross-validation within this log): on the whole log of the
    // best few candidates and of every eligible one, for the report; inside a fold only of
    // the two the choice compares (the best eligible named and generic candidates), which is
    // all the choice reads.
    let mut held_out_sq: Vec<Option<Vec<f64>>> = vec![None; scored.len()];
    for (rank, s) in scored.iter_mut().enumerate() {
        let wanted = match pass {
            Pass::Whole => rank < 5 || s.eligible,
            Pass::Fold => {
                Some(rank) == best_named || Some(rank) == best_generic || Some(rank) == level
            }
        };
        if wanted {
            let sq = cv_sq_errors(&s.cand, inputs, &fold, k);
            s.cv_rmse_g = Some(rmse_of(&sq));
            held_out_sq[rank] = Some(sq);
        }
    }
    let base_cv = base.rmse_g;
    // The generic dependence has four or more parameters more than a named effect: beside
    // the AICc margin it must also predict held-out sessions better, or the named effect
    // stays (a drift fitted by hinges gains in-sample what it loses held-out).
    let held_out = |i: usize| scored[i].cv_rmse_g.unwrap_or(f64::INFINITY);
    // Like the generic dependence against a named effect, a drift or moisture effect must
    // also predict held-out sessions better than the one factor it nests, or the factor
    // stays (second review, session 50: under 1 % session noise a hidden level of 2–6 % was
    // named a dependence on `humidity_pct` or `trial` in 2 of 100 logs, 0 before their
    // level, through a moisture or drift fit that lost held-out to `rate_level`).
    if let (Some(a), Some(r)) = (best_named, level)
        && matches!(scored[a].cand.effect, Effect::Drift | Effect::Moisture)
        && held_out(r) <= held_out(a)
    {
        best_named = Some(r);
    }
    // With sessions, the AICc margin and the pooled held-out error above count feeds as
    // independent, and feeds of one session are not (they share its offset). A generic
    // dependence on a column that changes mostly between sessions (humidity) runs its
    // hinges through the six session means, offsets included, and both credit it once per
    // feed for what is one draw per session (session 51: under 1 % session noise a
    // humidity effect of the library's form was named an `unexplained` dependence on
    // `humidity_pct` in 11 of 40 logs, AICc 16–80 lower and the pooled held-out RMSE lower
    // too). So the held-out comparison is also counted on sessions, the independent units:
    // the grouped cross-validation predicts each session without its rows (its offset
    // included), each session gives one held-out RMSE under either candidate, and the
    // generic dependence replaces the named effect only when the mean over sessions of the
    // log of the named one's over the generic one's is above zero by a one-sided t-test on
    // G − 1 degrees of freedom, at `generic_session_alpha` ([`SessionComparison`]). The
    // log ratio is scale-free: a difference of sums of squares let one session of large
    // rations or a large offset decide: a dependence on `temp_c`, which changes mostly
    // between sessions, was named in 39 of 40 logs before (`review_mc.rs`, `explore_misc`,
    // `MC_MODE=temp`), 26 of 40 with a t-test on the differences (some lower held-out in
    // six sessions of six), 39 of 40 on the log ratios. Not an AICc with an effective
    // sample size: the design effect depends on how much of the column varies within
    // sessions and on the intra-session correlation of the right model's residuals, which
    // the baseline's residuals (holding the effect itself) overstate and the generic fit's
    // (through the session means) understate; the held-out errors carry the session noise
    // as it is. Without sessions nothing changes.
    let session_check = match (best_named, best_generic, sessions.as_ref()) {
        (Some(a), Some(g), Some(ss)) => match (&held_out_sq[a], &held_out_sq[g]) {
            (Some(ea), Some(eg)) => Some(SessionComparison::new(
                ss,
                (a, g),
                (ea, eg),
                opts.generic_session_alpha,
            )),
            _ => None,
        },
        _ => None,
    };
    let choice = match (best_named, best_generic) {
        (Some(a), Some(g))
            if scored[g].aicc < scored[a].aicc - opts.generic_margin
                && held_out(g) < held_out(a)
                && session_check.as_ref().is_none_or(|c| c.p < c.alpha) =>
        {
            Some(g)
        }
        (Some(a), _) => Some(a),
        (None, g) => g,
    };
    let mut note = String::new();
    let mut cause = None;
    let mut refused = None;
    let mut cause_p = 1.0;
    if let Some(i) = choice {
        let s = &scored[i];
        let cv = s.cv_rmse_g.unwrap_or(f64::INFINITY);
        if let Some(why) = &s.refusal {
            refused = Some(i);
            note = format!(
                "the best candidate ({} on {}) passes the tests, but {why}: no cause is named",
                s.cand.effect.name(),
                s.cand.column
            );
        } else if cv < base_cv {
            cause = Some(i);
            cause_p = s.p_f_adj.max(s.gate_p);
        } else {
            note = format!(
                "the best candidate ({} on {}) is significant in-sample but does not lower the held-out error ({cv:.2} g vs {base_cv:.2} g)",
                s.cand.effect.name(),
                s.cand.column
            );
        }
    } else if let Some(s) = scored.first() {
        note = format!(
            "no extension passes the tests (best: {} on {}, F-test p = {:.3} after Bonferroni over {} candidates, screening p = {:.3})",
            s.cand.effect.name(),
            s.cand.column,
            s.p_f_adj,
            n_cands,
            s.gate_p
        );
    }
    Selection {
        skipped,
        derived,
        vars,
        sessions: sessions.as_ref().map(Sessions::len),
        screening,
        candidates: scored,
        cause,
        refused,
        cause_p,
        note,
        fold,
        k,
        fold_by,
        session_check,
    }
}

/// The permutation resolution inside the folds of the nested cross-validation: the
/// smallest permutation p-value times the number of tests is at most `gate_alpha /
/// FOLD_RESOLUTION` (the whole log's screening: a fifth, [`screen::RESOLUTION`]). A fold
/// reads its screening only against the gate (pass or not); the p-values themselves are not
/// reported. With 1/2 a test at the permutation floor still passes Holm's first step at
/// half the gate, so a dependence the whole log's screening finds at its floor is not
/// lost to the count; the count still rises with the number of tests, as on the whole log
/// ([`crate::stats::permutations_for`]), never below 999.
pub const FOLD_RESOLUTION: f64 = 2.0;

/// What the analysis of one outer fold's training part chose, and how that choice did on
/// the fold's held-out rows.
#[derive(Debug, Clone, PartialEq)]
pub struct FoldOutcome {
    /// The fold (its index in the grouped cross-validation).
    pub fold: usize,
    /// Held-out rows.
    pub rows: usize,
    /// The cause the training part's analysis named (effect and column); `None`: nothing
    /// (it keeps the baseline, and the fold scores the baseline's error).
    pub chosen: Option<(Effect, String)>,
    /// Whether that is the whole log's verdict (the same cause, or nothing for nothing); never
    /// for a fold that was not analysed (it chose nothing because it could not choose).
    pub same_as_whole: bool,
    /// The training part had fewer rows than the analysis needs ([`AnalysisOptions::min_rows`])
    /// or would be refused ([`sanity::check`]): nothing was selected.
    pub not_analysed: bool,
    /// Rows of the training part.
    pub training_rows: usize,
    /// The training part named a cause, but it could not be fitted on the training rows
    /// over the whole log's columns: the fold scores the baseline's error, and says so.
    pub not_scored: bool,
    /// RMSE on the held-out rows of the baseline and of the training part's choice, g.
    pub baseline_rmse_g: f64,
    pub extended_rmse_g: f64,
}

/// The nested cross-validation: in each outer fold the whole analysis (screening, fits,
/// gates, choice, its own inner grouped cross-validation) reruns on the training part, the
/// chosen extension (or the baseline) is fitted there and scored on the held-out part.
#[derive(Debug, Clone, PartialEq)]
pub struct Nested {
    pub folds: Vec<FoldOutcome>,
    /// Pooled RMSE over every held-out row, g.
    pub extended_rmse_g: f64,
    pub gain_pct: f64,
    /// Folds whose training part chose what the whole log did.
    pub same: usize,
    /// Folds whose training part was analysed (the others cannot choose).
    pub analysed: usize,
}

/// The candidate `effect` on `column` built on the whole log's rows, for fitting on a
/// fold's training rows and predicting its held-out ones.
fn candidate_on(
    inputs: &Inputs,
    vars: &[Variable],
    effect: Effect,
    column: &str,
    train: &[usize],
) -> Option<Candidate> {
    if effect == Effect::Unexplained {
        vars.iter()
            .find(|v| v.name == column)
            .and_then(|v| effects::unexplained_candidate_on(v, Some(train)))
    } else {
        effects::named_candidates(inputs)
            .into_iter()
            .find(|c| c.effect == effect)
    }
}

/// The log of `rows` only, with their baseline: a training part, analysed as if it were
/// the whole log.
fn part(
    ds: &Dataset,
    rows: &[usize],
    model: &Model,
) -> Result<(Dataset, Baseline), ValidationError> {
    let mut sub = Dataset {
        origin: ds.origin.clone(),
        columns: ds.columns.clone(),
        rows: rows.iter().map(|&i| ds.rows[i].clone()).collect(),
        bad: Vec::new(),
        warnings: Vec::new(),
    };
    let base = Baseline::compute(&mut sub, model)?;
    Ok((sub, base))
}

/// The nested estimate of the held-out gain (see [`Nested`]). Covariate-only set-up (the
/// generic dependence's hinge knots at the column's quartiles, the step's grid of trials,
/// the mean humidity) is taken from every row, as the refit-only estimate does; no measured
/// mass of a held-out row enters the training part's screening, choice or fit.
fn nested(
    ds: &Dataset,
    inputs: &Inputs,
    whole: &Selection,
    opts: &AnalysisOptions,
) -> Result<Nested, ValidationError> {
    let n = inputs.n();
    let whole_choice = whole.cause.map(|i| {
        let c = &whole.candidates[i].cand;
        (c.effect, c.column.clone())
    });
    let mut outcomes = Vec::with_capacity(whole.k);
    let mut sse = 0.0;
    for f in 0..whole.k {
        let train: Vec<usize> = (0..n).filter(|&i| whole.fold[i] != f).collect();
        let test: Vec<usize> = (0..n).filter(|&i| whole.fold[i] == f).collect();
        if test.is_empty() {
            continue;
        }
        let (sub, sub_base) = part(ds, &train, &opts.model)?;
        let analysable = sub.rows.len() == train.len()
            && train.len() >= opts.min_rows
            && sanity::check(&sub, &sub_base, &opts.model).is_ok();
        let chosen = if analysable {
            let sub_inputs = Inputs::new(&sub, &sub_base);
            let sel = select(&sub, &sub_base, &sub_inputs, opts, Pass::Fold);
            sel.cause.map(|i| {
                let c = &sel.candidates[i].cand;
                (c.effect, c.column.clone())
            })
        } else {
            None
        };
        let fitted = chosen.as_ref().and_then(|(e, col)| {
            let c = candidate_on(inputs, &whole.vars, *e, col, &train)?;
            let fit = effects::fit(&c, inputs, &train)?;
            Some((c, fit))
        });
        let (mut sse_b, mut sse_e) = (0.0, 0.0);
        for &i in &test {
            let pred = match &fitted {
                Some((c, ft)) => effects::predict(c, inputs, ft, i),
                None => inputs.base[i],
            };
            sse_e += (inputs.measured[i] - pred).powi(2);
            sse_b += (inputs.measured[i] - inputs.base[i]).powi(2);
        }
        sse += sse_e;
        let m = test.len() as f64;
        outcomes.push(FoldOutcome {
            fold: f,
            rows: test.len(),
            same_as_whole: analysable && chosen == whole_choice,
            not_scored: chosen.is_some() && fitted.is_none(),
            chosen,
            not_analysed: !analysable,
            training_rows: train.len(),
            baseline_rmse_g: (sse_b / m).sqrt(),
            extended_rmse_g: (sse_e / m).sqrt(),
        });
    }
    let rmse = (sse / n as f64).sqrt();
    let base = inputs
        .base
        .iter()
        .zip(&inputs.measured)
        .map(|(b, m)| (m - b).powi(2))
        .sum::<f64>();
    let base_rmse = (base / n as f64).sqrt();
    Ok(Nested {
        same: outcomes.iter().filter(|o| o.same_as_whole).count(),
        analysed: outcomes.iter().filter(|o| !o.not_analysed).count(),
        folds: outcomes,
        extended_rmse_g: rmse,
        gain_pct: gain(base_rmse, rmse),
    })
}

/// Reduction of `ext` against `base`, %; 0 without a baseline error.
fn gain(base: f64, ext: f64) -> f64 {
    if base > 0.0 {
        100.0 * (1.0 - ext / base)
    } else {
        0.0
    }
}

/// Runs the whole analysis on a parsed dataset.
pub fn analyze(mut ds: Dataset, opts: &AnalysisOptions) -> Result<Analysis, ValidationError> {
    let total = ds.rows.len() + ds.bad.len();
    let base = Baseline::compute(&mut ds, &opts.model)?;
    if ds.rows.len() < opts.min_rows {
        return Err(ValidationError::TooFewRows {
            origin: ds.origin.clone(),
            good: ds.rows.len(),
            total,
            min: opts.min_rows,
            details: ds.bad_summary(),
        });
    }
    sanity::check(&ds, &base, &opts.model)?;
    let inputs = Inputs::new(&ds, &base);
    let whole = select(&ds, &base, &inputs, opts, Pass::Whole);
    let nested = if opts.nested {
        Some(nested(&ds, &inputs, &whole, opts)?)
    } else {
        None
    };
    let tests = whole.screening.tests.clone();
    let flagged: Vec<usize> = (0..tests.len())
        .filter(|&i| tests[i].p_adjusted < opts.gate_alpha)
        .collect();
    let base_cv = base.rmse_g;
    let refit_cv = whole
        .cause
        .and_then(|i| whole.candidates[i].cv_rmse_g)
        .unwrap_or(base_cv);
    let between = match (whole.cause, Sessions::of_dataset(&ds, &trial_order(&ds))) {
        (Some(i), Some(ss)) => {
            let c = &whole.candidates[i].cand;
            let columns: Vec<&str> = if c.effect == Effect::Unexplained {
                vec![c.column.as_str()]
            } else {
                c.effect
                    .gate_columns()
                    .iter()
                    .map(|g| whole.derived.resolve(g))
                    .collect()
            };
            between_sessions(&columns, &tests, opts.gate_alpha, &whole.vars, &ss)
        }
        _ => None,
    };
    Ok(Analysis {
        ds,
        base,
        inputs,
        vars: whole.vars,
        tests,
        skipped: whole.skipped,
        sessions: whole.sessions,
        permutations: whole.screening.permutations,
        resolution_ok: whole.screening.resolution_ok,
        permutation_floor_holm: whole.screening.permutation_floor_holm(),
        candidates: whole.candidates,
        cause: whole.cause,
        refused: whole.refused,
        derived: whole.derived,
        cause_p: whole.cause_p,
        note: whole.note,
        flagged,
        gate_alpha: opts.gate_alpha,
        folds: whole.k,
        fold_by: whole.fold_by,
        heldout_baseline_rmse_g: base_cv,
        heldout_extended_rmse_g: nested.as_ref().map_or(refit_cv, |n| n.extended_rmse_g),
        gain_pct: nested
            .as_ref()
            .map_or(gain(base_cv, refit_cv), |n| n.gain_pct),
        refit_only_extended_rmse_g: refit_cv,
        refit_only_gain_pct: gain(base_cv, refit_cv),
        nested,
        generic_vs_named: whole.session_check,
        between_sessions: between,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Gaussian least squares estimates the noise variance too: K = k + 1. Before session 43
    /// `aicc(n, rss, k)` used K = k (the baseline K = 0), an extension's penalty one
    /// parameter short: at n = 15 a one-parameter extension paid 2.31 against the baseline
    /// where it pays 2.69, a five-parameter one 16.7 where it pays 20.2.
    #[test]
    fn aicc_counts_the_noise_variance() {
        let (n, rss) = (15usize, 0.3);
        let base = n as f64 * (rss / n as f64).ln();
        for k in 0..=5usize {
            let kk = (k + 1) as f64;
            let want = base + 2.0 * kk + 2.0 * kk * (kk + 1.0) / (n as f64 - kk - 1.0);
            assert!((aicc(n, rss, k) - want).abs() < 1e-12, "k = {k}");
        }
        let pen = |k| aicc(n, rss, k) - aicc(n, rss, 0);
        assert!((pen(1) - (5.0 - 2.0 - 4.0 / 13.0)).abs() < 1e-12);
        assert!((pen(5) - (12.0 + 84.0 / 8.0 - 2.0 - 4.0 / 13.0)).abs() < 1e-12);
        // Too few rows for the correction: infinite, never chosen.
        assert!(aicc(6, rss, 4).is_infinite());
    }

    fn screening_test(column: &str, test: &'static str, p_adjusted: f64) -> Test {
        Test {
            column: column.into(),
            test,
            statistic: 0.0,
            p_value: p_adjusted,
            p_adjusted,
            change_after: None,
        }
    }

    /// A cause is noted as found between sessions only when every gate test of its columns
    /// that passes is on the session means (session 52): the humidity's slope on them alone
    /// is; with its within-session test passing too, or with only the level test (common to
    /// every session), it is not. The other columns tested on the session means come with
    /// the correlation of their session means with the humidity's, text columns last.
    #[test]
    fn a_cause_gated_on_session_means_alone_is_noted_with_what_else_changes_between_them() {
        let rows: Vec<Vec<usize>> = (0..6).map(|s| (5 * s..5 * s + 5).collect()).collect();
        let sessions = Sessions {
            of_row: (0..30).map(|i| i / 5).collect(),
            rows,
        };
        let hum = [50.0, 52.0, 55.0, 60.0, 70.0, 80.0];
        let temp = [20.0, 10.0, 20.0, 10.0, 20.0, 10.0];
        let vars = vec![
            Variable {
                name: "humidity_pct".into(),
                values: screen::Values::Num((0..30).map(|i| hum[i / 5]).collect()),
            },
            Variable {
                name: "trial".into(),
                values: screen::Values::Num((1..=30).map(f64::from).collect()),
            },
            Variable {
                name: "temp_c".into(),
                values: screen::Values::Num((0..30).map(|i| temp[i / 5]).collect()),
            },
            Variable {
                name: "lot".into(),
                values: screen::Values::Text((0..30).map(|i| format!("L{}", i / 10)).collect()),
            },
        ];
        let mut tests = vec![
            screening_test("lot", "f_sessions", 0.5),
            screening_test("temp_c", "t_sessions", 0.9),
            screening_test("trial", "dcor_within", 0.3),
            screening_test("trial", "t_sessions", 0.4),
            screening_test("trial", "step_sessions", 0.4),
            screening_test("humidity_pct", "t_sessions", 0.02),
            screening_test("level", "t_clusters", 0.001),
        ];
        let b = between_sessions(&["humidity_pct"], &tests, 0.05, &vars, &sessions)
            .expect("gated on the session means alone");
        assert_eq!(b.sessions, 6);
        assert_eq!(
            b.tests,
            vec![("humidity_pct".to_string(), "t_sessions", 0.02)]
        );
        let names: Vec<&str> = b.others.iter().map(|(c, _)| c.as_str()).collect();
        assert_eq!(names, ["trial", "temp_c", "lot"]);
        // The trial's session means 3, 8, ..., 28 against the humidity's.
        let r = crate::stats::pearson(&hum, &[3.0, 8.0, 13.0, 18.0, 23.0, 28.0]).unwrap();
        assert!(r > 0.9 && (b.others[0].1.unwrap() - r).abs() < 1e-12);
        assert!(b.others[1].1.unwrap().abs() < b.others[0].1.unwrap().abs());
        assert_eq!(b.others[2].1, None);
        // A column the cause acts through that passes nothing: no note.
        assert!(between_sessions(&["temp_c"], &tests, 0.05, &vars, &sessions).is_none());
        // The level test is not a pattern across sessions: no note for `rate_level`.
        assert!(between_sessions(&["level"], &tests, 0.05, &vars, &sessions).is_none());
        // Found within sessions as well: no note.
        tests.push(screening_test("humidity_pct", "dcor_within", 0.01));
        assert!(between_sessions(&["humidity_pct"], &tests, 0.05, &vars, &sessions).is_none());
    }

    /// Six sessions of five feeds; `named` and `generic` give each session's squared
    /// held-out error per feed.
    fn compare(named: [f64; 6], generic: [f64; 6]) -> SessionComparison {
        let rows: Vec<Vec<usize>> = (0..6).map(|s| (5 * s..5 * s + 5).collect()).collect();
        let of_row = (0..30).map(|i| i / 5).collect();
        let sessions = Sessions { of_row, rows };
        let per_row = |v: [f64; 6]| -> Vec<f64> { (0..30).map(|i| v[i / 5]).collect() };
        SessionComparison::new(
            &sessions,
            (0, 1),
            (&per_row(named), &per_row(generic)),
            0.05,
        )
    }

    /// The comparison counted on sessions (session 51) reads each session once, on the log
    /// of the ratio of its held-out errors: a dependence lower in every session by about the
    /// same factor passes; one that wins a single session of large errors and loses the other
    /// five by 10 % does not (p = 0.28), though its pooled held-out error (what the
    /// feed-counted rule reads) is less than 40 % of the named effect's.
    #[test]
    fn the_session_comparison_counts_sessions_not_feeds() {
        let c = compare(
            [4.0, 9.0, 100.0, 16.0, 2.0, 25.0],
            [2.0, 4.0, 55.0, 9.0, 1.2, 12.0],
        );
        assert_eq!(c.generic_better, 6);
        assert!(c.ratio > 1.3 && c.p < 0.001, "{c:?}");
        let (named, generic) = (
            [4.0, 9.0, 400.0, 16.0, 2.0, 25.0],
            [4.4, 9.9, 100.0, 17.6, 2.2, 27.5],
        );
        assert!(generic.iter().sum::<f64>() < 0.4 * named.iter().sum::<f64>());
        let c = compare(named, generic);
        assert_eq!(c.generic_better, 1);
        assert!(c.p >= c.alpha, "{c:?}");
        // The same ratio in every session: no spread for the t-test, the sign test's 2^-6.
        let c = compare([2.0; 6], [1.0; 6]);
        assert_eq!(c.p, 0.5f64.powi(6));
        let c = compare([1.0; 6], [2.0; 6]);
        assert_eq!(c.p, 1.0);
    }
}
