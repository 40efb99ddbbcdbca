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
//! and its grouped cross-validated RMSE is lower too.
//! The reported p-value is the larger of (1) and (2): an intersection–union test at level α.
//!
//! A choice is still not named when its fit is not evidence: an estimate on its parameter's
//! bound (the data want more of the effect than it physically allows; its F-test and interval
//! are a constrained fit's) or a fit that leaves no spread at all (rows identical within the
//! effect's groups). The report then says so and names no cause. Before any of this the log
//! passes [`sanity::check`]: a column in the wrong unit or rows without spread are refused.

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
}

impl Default for AnalysisOptions {
    fn default() -> Self {
        AnalysisOptions {
            model: Model::paper(),
            alpha: 0.01,
            gate_alpha: 0.05,
            min_rows: 10,
            generic_margin: 10.0,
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
    pub heldout_baseline_rmse_g: f64,
    pub heldout_extended_rmse_g: f64,
    pub gain_pct: f64,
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
        let labels: Vec<String> = ds.rows.iter().map(|r| ds.text(r, c)).collect();
        let mut lv = labels.clone();
        lv.sort();
        lv.dedup();
        if lv.len() >= 3 {
            let k = lv.len().min(10);
            let fold = labels
                .iter()
                .map(|l| lv.iter().position(|x| x == l).unwrap_or(0) % k)
                .collect();
            return (
                fold,
                k,
                format!("session ({} sessions, {k} folds)", lv.len()),
            );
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

fn cv_rmse(c: &Candidate, inp: &Inputs, fold: &[usize], k: usize) -> f64 {
    let n = inp.n();
    let mut sse = 0.0;
    for f in 0..k {
        let train: Vec<usize> = (0..n).filter(|&i| fold[i] != f).collect();
        let test: Vec<usize> = (0..n).filter(|&i| fold[i] == f).collect();
        let fitted = effects::fit(c, inp, &train);
        for &i in &test {
            let pred = match &fitted {
                Some(ft) => effects::predict(c, inp, ft, i),
                None => inp.base[i],
            };
            sse += (inp.measured[i] - pred).powi(2);
        }
    }
    (sse / n as f64).sqrt()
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
    let n = inputs.n();
    let derived = Derived::for_dataset(&ds);
    let vars = screen::variables(&ds, &base);
    let order = trial_order(&ds);
    let (fold, k, fold_by) = folds(&ds, &order);
    let sessions = Sessions::of_dataset(&ds, &order);
    let screening = screen::screen(
        &vars,
        &base.resid_rel,
        &screen::Setup {
            order: &order,
            cluster: &fold,
            level_name: &derived.level,
            sessions: sessions.as_ref(),
            alpha: opts.gate_alpha,
        },
    );
    let tests = screening.tests.clone();
    let mut skipped = screening.skipped.clone();

    let mut cands = effects::named_candidates(&inputs);
    for v in &vars {
        if v.name == "class" {
            continue; // a generic dependence on class is exactly `class_scale`
        }
        if screen::column_p(&tests, &v.name) < opts.gate_alpha {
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
        .and_then(|c| effects::fit(c, &inputs, &all))
        .map(|f| f.rss);
    let mut scored: Vec<Scored> = Vec::new();
    for c in cands {
        let Some(fit) = effects::fit(&c, &inputs, &all) else {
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
                .and_then(|cl| effects::fit(&cl, &inputs, &all))
                .map(|fl| f_test(r, fl.rss.min(fit.rss), k, n.saturating_sub(k + 1))),
            None => None,
        };
        let p_f = p_baseline.max(p_beyond_level.unwrap_or(0.0));
        let gate_p = if c.effect == Effect::Unexplained {
            screen::column_p(&tests, &c.column)
        } else {
            c.effect
                .gate_columns()
                .iter()
                .map(|g| screen::column_p(&tests, derived.resolve(g)))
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

    // Held-out error of the best few candidates (and of every eligible one).
    for (rank, s) in scored.iter_mut().enumerate() {
        if rank < 5 || s.eligible {
            s.cv_rmse_g = Some(cv_rmse(&s.cand, &inputs, &fold, k));
        }
    }
    let base_cv = base.rmse_g;

    let best_named = scored
        .iter()
        .position(|s| s.eligible && s.cand.effect != Effect::Unexplained);
    let best_generic = scored
        .iter()
        .position(|s| s.eligible && s.cand.effect == Effect::Unexplained);
    // The generic dependence has four or more parameters more than a named effect: beside
    // the AICc margin it must also predict held-out sessions better, or the named effect
    // stays (a drift fitted by hinges gains in-sample what it loses held-out).
    let held_out = |i: usize| scored[i].cv_rmse_g.unwrap_or(f64::INFINITY);
    let choice = match (best_named, best_generic) {
        (Some(a), Some(g))
            if scored[g].aicc < scored[a].aicc - opts.generic_margin
                && held_out(g) < held_out(a) =>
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
    let flagged: Vec<usize> = (0..tests.len())
        .filter(|&i| tests[i].p_adjusted < opts.gate_alpha)
        .collect();
    let ext_cv = cause.and_then(|i| scored[i].cv_rmse_g).unwrap_or(base_cv);
    let gain_pct = if base_cv > 0.0 {
        100.0 * (1.0 - ext_cv / base_cv)
    } else {
        0.0
    };
    Ok(Analysis {
        ds,
        base,
        inputs,
        vars,
        tests,
        skipped,
        sessions: sessions.as_ref().map(Sessions::len),
        permutations: screening.permutations,
        resolution_ok: screening.resolution_ok,
        permutation_floor_holm: screening.permutation_floor_holm(),
        candidates: scored,
        cause,
        refused,
        derived,
        cause_p,
        note,
        flagged,
        gate_alpha: opts.gate_alpha,
        folds: k,
        fold_by,
        heldout_baseline_rmse_g: base_cv,
        heldout_extended_rmse_g: ext_cv,
        gain_pct,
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
}
