//! The analysis: baseline → screening → fit of every applicable extension → selection by
//! AICc with a grouped cross-validation check → the named cause (or none) and its held-out
//! gain.
//!
//! Decision rule (all three must hold to name a cause):
//! 1. the extension's F-test against the baseline, Bonferroni-corrected over every candidate
//!    fitted, is below `alpha` (0.01);
//! 2. a screening test of a column the effect acts through is significant after Holm's
//!    correction (`gate_alpha`, 0.05) — this keeps grid-searched parameters (the step's trial,
//!    the head scale) from making their own F-test anti-conservative: the screening p-values
//!    are permutation-based and valid;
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
use crate::screen::{self, Derived, Test, Variable};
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

fn aicc(n: usize, rss: f64, k: usize) -> f64 {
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
    let tests = screen::screen(&vars, &base.resid_rel, &order, &fold, &derived.level);

    let mut cands = effects::named_candidates(&inputs);
    for v in &vars {
        if v.name == "class" {
            continue; // a generic dependence on class is exactly `class_scale`
        }
        if screen::column_p(&tests, &v.name) < opts.gate_alpha
            && let Some(c) = effects::unexplained_candidate(v)
        {
            cands.push(c);
        }
    }
    let all: Vec<usize> = (0..n).collect();
    let rss0: f64 = base.resid_rel.iter().map(|e| e * e).sum();
    let aicc0 = aicc(n, rss0, 0);
    let n_cands = cands.len().max(1) as f64;
    let mut scored: Vec<Scored> = Vec::new();
    for c in cands {
        let Some(fit) = effects::fit(&c, &inputs, &all) else {
            continue;
        };
        let k = c.k();
        let a = aicc(n, fit.rss, k);
        let p_f = if fit.rss < rss0 && n > k {
            let f = ((rss0 - fit.rss) / k as f64) / (fit.rss.max(1e-300) / (n - k) as f64);
            FisherSnedecor::new(k as f64, (n - k) as f64)
                .map(|d| d.sf(f))
                .unwrap_or(1.0)
        } else {
            1.0
        };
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
