//! Reports of an analysis: the JSON object of the issue and a human-readable text.

use crate::analysis::{Analysis, Scored};
use crate::baseline::NoiseSource;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// A parameter estimate with its 95 % confidence interval (within the parameter's bounds).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ParamOut {
    pub estimate: f64,
    pub ci95: [f64; 2],
    /// The Wald interval reached past a bound and was clipped to it (the key is written
    /// only then).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub ci_clipped: bool,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct BaselineOut {
    pub rmse_g: f64,
    pub bias_g: f64,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CauseOut {
    pub effect: String,
    pub column: String,
    pub params: BTreeMap<String, ParamOut>,
    pub p_value: f64,
    /// The text report's "Between sessions only" note: `null` unless every screening test
    /// that lets this cause be named, and passes, is on the session means.
    pub between_sessions_only: Option<BetweenSessionsOut>,
}

/// A cause whose screening evidence is on the session means alone
/// ([`crate::analysis::BetweenSessions`]), as the text report's note says it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct BetweenSessionsOut {
    /// The column of the cause's strongest such test.
    pub column: String,
    /// The number of sessions: the points the evidence rests on.
    pub sessions: usize,
    /// Each passing test of the cause's columns, lowest Holm p first.
    pub tests: Vec<SessionTestOut>,
    /// The other columns tested on the session means, with the correlation of their
    /// session means with those of `column` (`null`: either is text).
    pub others: Vec<SessionColumnOut>,
    /// Why it matters, in the text report's words.
    pub reason: String,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SessionTestOut {
    pub column: String,
    pub test: &'static str,
    pub p_holm: f64,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SessionColumnOut {
    pub column: String,
    pub r: Option<f64>,
}

/// The held-out error. `extended_rmse_g` and `gain_pct` are the headline: the nested
/// estimate (`estimate` = `"nested"`: the analysis rerun on each fold's training part) when
/// it was computed, else the refit-only one (`"refit_only"`). Before session 44 they were
/// always the refit-only figures, which are now under `refit_only_*`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct HeldoutOut {
    pub baseline_rmse_g: f64,
    pub extended_rmse_g: f64,
    pub gain_pct: f64,
    pub estimate: &'static str,
    /// The whole log's choice refitted without each fold (screening and choice on every
    /// row: optimistic).
    pub refit_only_extended_rmse_g: f64,
    pub refit_only_gain_pct: f64,
    /// How many folds' training parts chose what the whole log did (nested only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub selection_stability: Option<StabilityOut>,
    /// Fold by fold (nested only).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub folds: Vec<FoldOut>,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct StabilityOut {
    pub same: usize,
    pub folds: usize,
    /// Folds whose training part was analysed: `same` counts among these.
    pub analysed: usize,
}

/// One fold of the nested cross-validation.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FoldOut {
    pub fold: usize,
    pub rows: usize,
    /// What its training part's analysis named; `null`: nothing (the baseline is scored).
    pub chosen: Option<ChosenOut>,
    pub same_as_whole: bool,
    /// Only when the training part could not be analysed (too few rows, refused).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub not_analysed: bool,
    pub training_rows: usize,
    /// Only when the training part's choice could not be fitted (the baseline is scored).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub not_scored: bool,
    pub baseline_rmse_g: f64,
    pub extended_rmse_g: f64,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ChosenOut {
    pub effect: String,
    pub column: String,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CandidateOut {
    pub effect: String,
    pub column: String,
    /// AICc improvement over the baseline (positive: better than the baseline); `null` when
    /// it is not a finite number (a fit with too few rows left for AICc's correction).
    pub score: Option<f64>,
}

/// The `--json` object.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct JsonReport {
    pub n: usize,
    /// The rows left out and why (`{"line", "problem"}`), as the text report lists them.
    pub bad_rows: Vec<crate::data::BadRow>,
    /// What was read as it stands but may be a mistake (`{"lines", "problem"}`: a trial id
    /// that repeats, a known column's name with its unit after it), as the text report lists
    /// them.
    pub warnings: Vec<crate::data::Warning>,
    pub baseline: BaselineOut,
    pub cause: Option<CauseOut>,
    pub heldout: HeldoutOut,
    pub candidates: Vec<CandidateOut>,
}

/// The verdict's note on a cause the screening finds only on the session means
/// ([`crate::analysis::BetweenSessions`]).
fn between_sessions_text(b: &crate::analysis::BetweenSessions) -> String {
    let tests: Vec<String> = b
        .tests
        .iter()
        .map(|(c, t, p)| format!("{t} on `{c}`, Holm p = {}", pfmt(*p)))
        .collect();
    let mut text = format!(
        "  Between sessions only: the screening finds this cause in the {} session means \
         alone ({}), not within sessions. {}",
        b.sessions,
        tests.join("; "),
        between_sessions_reason(b.sessions)
    );
    if !b.others.is_empty() {
        let others: Vec<String> = b
            .others
            .iter()
            .map(|(c, r)| match r {
                Some(r) => format!("`{c}` (r = {r:.2})"),
                None => format!("`{c}`"),
            })
            .collect();
        let _ = write!(
            text,
            " Other columns tested on the session means (r: their session means against \
             `{}`'s): {}.",
            b.tests[0].0,
            others.join(", ")
        );
    }
    text
}

/// Why a cause found on the session means alone is weak evidence (the text report's note
/// and the JSON's `reason`).
fn between_sessions_reason(sessions: usize) -> String {
    format!(
        "Anything else that changes from session to session fits the same {sessions} points, \
         and so do the sessions' own offsets."
    )
}

/// The JSON form of [`crate::analysis::BetweenSessions`].
fn between_sessions_out(b: &crate::analysis::BetweenSessions) -> BetweenSessionsOut {
    BetweenSessionsOut {
        column: b.tests.first().map(|t| t.0.clone()).unwrap_or_default(),
        sessions: b.sessions,
        tests: b
            .tests
            .iter()
            .map(|(c, t, p)| SessionTestOut {
                column: c.clone(),
                test: t,
                p_holm: *p,
            })
            .collect(),
        others: b
            .others
            .iter()
            .map(|(c, r)| SessionColumnOut {
                column: c.clone(),
                r: r.and_then(fin),
            })
            .collect(),
        reason: format!(
            "The screening finds this cause in the {} session means alone, not within \
             sessions. {}",
            b.sessions,
            between_sessions_reason(b.sessions)
        ),
    }
}

/// Finite or null: JSON has no NaN. (Before session 43 this wrote 0.0, which read as a
/// candidate exactly as good as the baseline.)
fn fin(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// Parameters of a fitted candidate by name.
pub fn params_of(s: &Scored) -> BTreeMap<String, ParamOut> {
    let mut m = BTreeMap::new();
    for (i, (p, (t, ci))) in s
        .cand
        .params
        .iter()
        .zip(s.fit.theta.iter().zip(&s.fit.ci))
        .enumerate()
    {
        m.insert(
            p.name.clone(),
            ParamOut {
                estimate: *t,
                // Clipped to the parameter's bounds, so always finite.
                ci95: [ci.0, ci.1],
                ci_clipped: s.fit.ci_clipped.get(i).copied().unwrap_or(false),
            },
        );
    }
    if let (Some((name, _)), Some(g), Some(ci)) = (&s.cand.grid, s.fit.grid, s.fit.grid_ci) {
        m.insert(
            name.clone(),
            ParamOut {
                estimate: g,
                ci95: [ci.0, ci.1],
                ci_clipped: false,
            },
        );
    }
    m
}

pub fn json_report(a: &Analysis) -> JsonReport {
    JsonReport {
        n: a.inputs.n(),
        bad_rows: a.ds.bad.clone(),
        warnings: a.ds.warnings.clone(),
        baseline: BaselineOut {
            rmse_g: a.base.rmse_g,
            bias_g: a.base.bias_g,
        },
        cause: a.cause().map(|s| CauseOut {
            effect: s.cand.effect.name().into(),
            column: s.cand.column.clone(),
            params: params_of(s),
            p_value: a.cause_p,
            between_sessions_only: a.between_sessions.as_ref().map(between_sessions_out),
        }),
        heldout: HeldoutOut {
            baseline_rmse_g: a.heldout_baseline_rmse_g,
            extended_rmse_g: a.heldout_extended_rmse_g,
            gain_pct: a.gain_pct,
            estimate: if a.nested.is_some() {
                "nested"
            } else {
                "refit_only"
            },
            refit_only_extended_rmse_g: a.refit_only_extended_rmse_g,
            refit_only_gain_pct: a.refit_only_gain_pct,
            selection_stability: a.nested.as_ref().map(|n| StabilityOut {
                same: n.same,
                folds: n.folds.len(),
                analysed: n.analysed,
            }),
            folds: a
                .nested
                .iter()
                .flat_map(|n| &n.folds)
                .map(|f| FoldOut {
                    fold: f.fold + 1,
                    rows: f.rows,
                    chosen: f.chosen.as_ref().map(|(e, c)| ChosenOut {
                        effect: e.name().into(),
                        column: c.clone(),
                    }),
                    same_as_whole: f.same_as_whole,
                    not_analysed: f.not_analysed,
                    training_rows: f.training_rows,
                    not_scored: f.not_scored,
                    baseline_rmse_g: f.baseline_rmse_g,
                    extended_rmse_g: f.extended_rmse_g,
                })
                .collect(),
        },
        candidates: a
            .candidates
            .iter()
            .map(|s| CandidateOut {
                effect: s.cand.effect.name().into(),
                column: s.cand.column.clone(),
                score: fin(s.delta_aicc),
            })
            .collect(),
    }
}

fn pfmt(p: f64) -> String {
    if p.is_nan() {
        // A test on values without spread (stats::t_test_zero) is no test.
        "no spread".into()
    } else if p < 1e-4 {
        format!("{p:.1e}")
    } else {
        format!("{p:.4}")
    }
}

/// The human report.
pub fn text_report(a: &Analysis) -> String {
    let mut o = String::new();
    let b = &a.base;
    let _ = writeln!(o, "Validation of the feed model on {}", a.ds.origin);
    let _ = writeln!(
        o,
        "  {} good rows, {} bad rows; baseline from {}",
        a.inputs.n(),
        a.ds.bad.len(),
        if b.from_column {
            "the predicted_g column"
        } else {
            "the rate table and servo stroke model"
        }
    );
    for bad in &a.ds.bad {
        let _ = writeln!(o, "    skipped line {}: {}", bad.line, bad.problem);
    }
    for w in &a.ds.warnings {
        let _ = writeln!(o, "    warning: {}", w.problem);
    }
    let _ = writeln!(o, "\nBaseline residuals (measured - predicted)");
    let _ = writeln!(o, "  RMSE {:.2} g, mean bias {:+.2} g", b.rmse_g, b.bias_g);
    let src = match b.noise_source {
        NoiseSource::Replicates { groups, rows } => {
            format!("replicates: {groups} groups, {rows} rows")
        }
        NoiseSource::SuccessiveDifferences => "successive differences along the trial order".into(),
    };
    let _ = writeln!(
        o,
        "  noise floor (robust SD) {:.2} % of the mass, from {src}",
        100.0 * b.noise_rel
    );
    let _ = writeln!(o, "  bias by class and baffle height:");
    let _ = writeln!(o, "    class  baffle_mm   n   mean_g   mean_%   p(t)");
    for c in &b.bias_cells {
        let _ = writeln!(
            o,
            "    {:<5}  {:>9.1} {:>3} {:>+8.2} {:>+8.3}   {}",
            c.class,
            c.baffle_mm,
            c.n,
            c.mean_g,
            c.mean_rel_pct,
            pfmt(c.p_value)
        );
    }
    let _ = writeln!(
        o,
        "\nScreening of the relative residuals (Holm-corrected over {} tests; * p_holm < {})",
        a.tests.len(),
        a.gate_alpha
    );
    let _ = writeln!(
        o,
        "    column               test            statistic   p        p_holm"
    );
    let mut tests = a.tests.clone();
    tests.sort_by(|x, y| {
        x.p_adjusted
            .total_cmp(&y.p_adjusted)
            .then(x.p_value.total_cmp(&y.p_value))
    });
    for t in &tests {
        let extra = t
            .change_after
            .map(|c| format!("  (change after trial {c})"))
            .unwrap_or_default();
        let _ = writeln!(
            o,
            "    {:<20} {:<15} {:>9.4}   {:<8} {}{}{}",
            t.column,
            t.test,
            t.statistic,
            pfmt(t.p_value),
            pfmt(t.p_adjusted),
            if t.p_adjusted < a.gate_alpha {
                " *"
            } else {
                ""
            },
            extra
        );
    }
    let _ = writeln!(o);
    match a.sessions {
        Some(k) => {
            let _ = writeln!(
                o,
                "  {k} sessions: columns that vary within sessions are tested there (the \
                 `_within` tests: deviations from the session means, permuted within \
                 sessions), columns that change mostly from session to session on the session \
                 means (the `_sessions` tests), so that a session's own offset does not count \
                 as a dependence"
            );
        }
        None => {
            let _ = writeln!(
                o,
                "  no `session` column: every feed counts as exchangeable with every other"
            );
        }
    }
    let _ = writeln!(
        o,
        "  permutation p-values: up to {} permutations (stopped early after 12 exceedances), \
         the smallest reachable Holm p {}",
        a.permutations,
        pfmt(a.permutation_floor_holm)
    );
    if a.permutation_floor_holm >= a.gate_alpha {
        let _ = writeln!(
            o,
            "  RESOLUTION LIMIT: with {} tests no permutation p-value can pass the gate \
             (p_holm < {}); a cause gated only on a permutation test is vetoed by the \
             permutation count, not by the data",
            a.tests.len(),
            a.gate_alpha
        );
    } else if !a.resolution_ok {
        let _ = writeln!(
            o,
            "  (the permutation count is capped on this many rows: a permutation-gated cause's \
             p-value cannot fall below {})",
            pfmt(a.permutation_floor_holm)
        );
    }
    if !a.skipped.is_empty() {
        let _ = writeln!(o, "  Columns not tested or not fitted:");
        for sk in &a.skipped {
            let _ = writeln!(o, "    `{}`: {}", sk.column, sk.reason);
        }
    }
    let _ = writeln!(
        o,
        "\nCandidate extensions (dAICc > 0 is better than the baseline)"
    );
    let _ = writeln!(
        o,
        "    effect        column           k    dAICc   p(F,Bonf)  p(screen)  CV RMSE g"
    );
    for s in &a.candidates {
        let _ = writeln!(
            o,
            "    {:<13} {:<16} {:>2} {:>8.1}   {:<9}  {:<9}  {}{}{}",
            s.cand.effect.name(),
            s.cand.column,
            s.cand.k(),
            s.delta_aicc,
            pfmt(s.p_f_adj),
            pfmt(s.gate_p),
            s.cv_rmse_g
                .map(|v| format!("{v:.2}"))
                .unwrap_or_else(|| "-".into()),
            if s.eligible { "  eligible" } else { "" },
            s.refusal
                .as_ref()
                .map(|r| format!("  ({}: not evidence)", r.short()))
                .unwrap_or_default()
        );
    }
    if let Some(c) = &a.generic_vs_named {
        let (n, g) = (&a.candidates[c.named], &a.candidates[c.generic]);
        let _ = writeln!(
            o,
            "  Counted on sessions: the held-out RMSE of {} on `{}` over that of the \
             unexplained dependence on `{}` is {:.3} (geometric mean over {} sessions, the \
             dependence lower in {}), one-sided p = {} (t on {} df); the dependence replaces \
             the named effect only with p < {} beside its AICc margin.",
            n.cand.effect.name(),
            n.cand.column,
            g.cand.column,
            c.ratio,
            c.named_rmse_g.len(),
            c.generic_better,
            pfmt(c.p),
            c.named_rmse_g.len().saturating_sub(1),
            c.alpha
        );
    }
    let _ = writeln!(o, "\nVerdict");
    match a.cause() {
        Some(s) => {
            let named = if s.cand.effect == crate::effects::Effect::Unexplained {
                format!("an unexplained dependence on `{}`", s.cand.column)
            } else {
                format!("{} (column `{}`)", s.cand.effect.name(), s.cand.column)
            };
            let _ = writeln!(o, "  Cause: {named}, p = {}", pfmt(a.cause_p));
            let _ = writeln!(o, "  Meaning: {}", s.cand.effect.meaning());
            for (name, p) in params_of(s) {
                let _ = writeln!(
                    o,
                    "    {name} = {:.5}  (95 % CI {:.5} .. {:.5}{})",
                    p.estimate,
                    p.ci95[0],
                    p.ci95[1],
                    if p.ci_clipped {
                        ", clipped to the parameter's bounds"
                    } else {
                        ""
                    }
                );
            }
            if let Some(b) = &a.between_sessions {
                let _ = writeln!(o, "{}", between_sessions_text(b));
            }
        }
        None if a.refused.is_some() => {
            let s = &a.candidates[a.refused.unwrap_or(0)];
            let why = s
                .refusal
                .as_ref()
                .map(|r| r.to_string())
                .unwrap_or_default();
            let _ = writeln!(
                o,
                "  No cause named: the best candidate, {} on `{}`, passes the tests, but {why}.",
                s.cand.effect.name(),
                s.cand.column
            );
            let _ = writeln!(o, "  The baseline model is kept.");
        }
        None => {
            if a.flagged.is_empty() {
                let _ = writeln!(
                    o,
                    "  No significant discrepancy found: the baseline model is kept."
                );
            } else {
                let flags: Vec<String> = a
                    .flagged
                    .iter()
                    .map(|&i| {
                        let t = &a.tests[i];
                        format!(
                            "`{}` ({}, Holm p = {})",
                            t.column,
                            t.test,
                            pfmt(t.p_adjusted)
                        )
                    })
                    .collect();
                let _ = writeln!(
                    o,
                    "  Flagged but not explained: the screening finds the residuals depend on {}, \
                     but no cause passes the tests, so none is named and the \
                     baseline model is kept.",
                    flags.join(", ")
                );
            }
            if !a.note.is_empty() {
                let _ = writeln!(o, "  ({})", a.note);
            }
        }
    }
    let _ = writeln!(
        o,
        "\nHeld-out error, grouped cross-validation by {}",
        a.fold_by
    );
    let named = |e: crate::effects::Effect, c: &str| {
        if e == crate::effects::Effect::Unexplained {
            format!("an unexplained dependence on `{c}`")
        } else {
            format!("{} on `{c}`", e.name())
        }
    };
    let whole = a
        .cause()
        .map(|s| named(s.cand.effect, &s.cand.column))
        .unwrap_or_else(|| "nothing".into());
    match &a.nested {
        Some(n) => {
            let _ = writeln!(
                o,
                "  nested: baseline {:.2} g, extended {:.2} g, reduction {:.1} %",
                a.heldout_baseline_rmse_g, a.heldout_extended_rmse_g, a.gain_pct
            );
            let _ = writeln!(
                o,
                "  (in each fold the whole analysis, screening, choice and fit, reran on the \
                 other folds' rows alone and its choice was scored on the fold's rows; a fold \
                 whose training part named nothing scores the baseline's error)"
            );
            let not_analysed = n.folds.len() - n.analysed;
            let _ = writeln!(
                o,
                "  selection stability: {} of {} analysed folds chose what the whole log did \
                 ({whole}){}",
                n.same,
                n.analysed,
                match not_analysed {
                    0 => String::new(),
                    k => format!("; {k} of {} folds not analysed", n.folds.len()),
                }
            );
            for f in &n.folds {
                let chose = match &f.chosen {
                    Some((e, c)) if f.not_scored => format!(
                        "{}, which could not be fitted on the training part's {} rows (the \
                         baseline is scored)",
                        named(*e, c),
                        f.training_rows
                    ),
                    Some((e, c)) => named(*e, c),
                    None if f.not_analysed => format!(
                        "not analysed (a training part of {} rows: too few, or refused)",
                        f.training_rows
                    ),
                    None => "nothing".into(),
                };
                let _ = writeln!(
                    o,
                    "    fold {:>2} ({:>3} rows): {chose}; {:.2} g against the baseline's {:.2} g",
                    f.fold + 1,
                    f.rows,
                    f.extended_rmse_g,
                    f.baseline_rmse_g
                );
            }
            if a.cause.is_none() && n.folds.iter().any(|f| f.chosen.is_some()) {
                let _ = writeln!(
                    o,
                    "  (the whole log names nothing and keeps the baseline; the nested figure is \
                     what the analysis would have gained on rows it had not seen, where some \
                     training parts named a cause)"
                );
            }
            if a.cause.is_some() {
                let _ = writeln!(
                    o,
                    "  refit-only: extended {:.2} g, reduction {:.1} % (the whole log's choice \
                     refitted without each fold; its screening and choice saw every row, so \
                     this figure is optimistic: the selection's own criterion, not an estimate)",
                    a.refit_only_extended_rmse_g, a.refit_only_gain_pct
                );
            }
        }
        None => {
            let _ = writeln!(
                o,
                "  refit-only: baseline {:.2} g, extended {:.2} g, reduction {:.1} %",
                a.heldout_baseline_rmse_g, a.refit_only_extended_rmse_g, a.refit_only_gain_pct
            );
            let _ = writeln!(
                o,
                "  (the nested estimate was not computed: each fold refits the extension's \
                 parameters without its held-out rows, but the screening and the choice saw \
                 every row, so the reduction is optimistic)"
            );
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::{AnalysisOptions, analyze};
    use crate::baseline::Model;
    use crate::synth::{Hidden, generate};

    /// The screening lines of a text report that carry the significance star.
    fn starred(text: &str) -> usize {
        text.lines()
            .skip_while(|l| !l.starts_with("Screening of the relative residuals"))
            .skip(2)
            .take_while(|l| !l.is_empty())
            .filter(|l| l.contains(" *"))
            .count()
    }

    #[test]
    fn the_screening_stars_the_tests_below_the_gate_level_the_analysis_used() {
        // A log with a hidden dependence on an unnamed column: some screening tests are
        // significant at 0.05 (the cause is named from them).
        let log = generate(2000, Hidden::Unnamed);
        let model = Model::paper();
        let ds = crate::read_csv_str(&log.csv, "synth-2000", &model.classes()).unwrap();
        let mut counts = Vec::new();
        for gate in [0.05, 1e-12] {
            let opts = AnalysisOptions {
                gate_alpha: gate,
                ..AnalysisOptions::default()
            };
            let a = analyze(ds.clone(), &opts).unwrap();
            let text = text_report(&a);
            let below = a.tests.iter().filter(|t| t.p_adjusted < gate).count();
            assert_eq!(starred(&text), below, "gate {gate}:\n{text}");
            assert!(text.contains(&format!("* p_holm < {gate}")), "{text}");
            counts.push(below);
        }
        // The test sees the gate: the strict level stars fewer tests than the default.
        assert!(counts[0] > counts[1], "{counts:?}");
    }

    /// A score JSON cannot hold is `null`. Before session 43 `fin` wrote 0.0 (read: "exactly
    /// as good as the baseline"); with AICc's K = k + 1 a fit with n = k + 2 rows has no
    /// finite AICc: here one scale per class on five feeds of three classes.
    #[test]
    fn a_score_that_is_not_finite_is_null_in_the_json() {
        assert_eq!(fin(f64::NAN), None);
        assert_eq!(fin(f64::NEG_INFINITY), None);
        assert_eq!(fin(-2.5), Some(-2.5));
        let text = "class,baffle_mm,open_ms,measured_g,predicted_g\n\
                    A,28,800,610,600\nA,28,800,594,600\nB,28,800,640,620\n\
                    B,28,800,611,620\nC,30,800,505,500\n";
        let model = Model::paper();
        let ds = crate::read_csv_str(text, "five", &model.classes()).unwrap();
        let opts = AnalysisOptions {
            min_rows: 5,
            ..AnalysisOptions::default()
        };
        let a = analyze(ds, &opts).unwrap();
        let json = serde_json::to_value(json_report(&a)).unwrap();
        let class = json["candidates"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["effect"] == "class_scale")
            .expect("class_scale scored");
        assert!(class["score"].is_null(), "{json}");
        assert!(json["candidates"][0]["score"].is_number(), "{json}");
    }
}
