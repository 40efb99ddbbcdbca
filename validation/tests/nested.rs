//! The held-out gain is a nested estimate (session 44): in every outer fold the whole
//! analysis (screening, fits, gates, choice) reruns on the training part alone, and its
//! choice, fitted there, is scored on the held-out part. Before, the screening and the
//! choice saw every row and each fold only refitted the chosen extension's parameters, so a
//! cause picked up by chance on the whole log kept a positive held-out gain.

use validation::analysis::{AnalysisOptions, analyze};
use validation::baseline::Model;
use validation::effects::Effect;
use validation::synth::{Hidden, SESSIONS, generate};

fn run(seed: u64, hidden: Hidden) -> validation::Analysis {
    let log = generate(seed, hidden);
    let model = Model::paper();
    let ds =
        validation::read_csv_str(&log.csv, &format!("synth-{seed}"), &model.classes()).unwrap();
    analyze(ds, &AnalysisOptions::default()).unwrap()
}

/// Two null logs of the release sweep's 450 (`sweep 0 450`: null seeds 1 000 000 + s) on
/// which the whole-log analysis names a cause that is not there: an `unexplained`
/// dependence on `prev_baffle_mm` (seed 1 000 235) and on `lot` (seed 1 000 275). The
/// refit-only estimate, the only figure before session 44, credited them with a held-out
/// gain of 4.1 % and 9.7 % (the old `analyze --json` printed `gain_pct` 4.13 and 9.66): the
/// screening and the choice had seen the held-out sessions. Rerun on each training part,
/// the analysis names `prev_baffle_mm` in four folds of six, and the choice loses on the
/// held-out sessions (nested gain -1.9 %), and `lot` in none (nested gain 0: every fold
/// keeps the baseline).
#[test]
fn a_spurious_cause_of_the_whole_log_gains_nothing_held_out_when_selection_is_nested() {
    for (seed, column) in [(1_000_235u64, "prev_baffle_mm"), (1_000_275, "lot")] {
        let a = run(seed, Hidden::None);
        let cause = a.cause().map(|s| (s.cand.effect, s.cand.column.as_str()));
        assert_eq!(cause, Some((Effect::Unexplained, column)), "seed {seed}");
        // The refit-only figure: positive, as the old report had it.
        assert!(
            a.refit_only_gain_pct > 2.0,
            "seed {seed}: {}",
            a.refit_only_gain_pct
        );
        // The nested figure: nothing gained (or a loss), and it is the headline.
        let n = a.nested.as_ref().expect("nested by default");
        assert_eq!(a.gain_pct, n.gain_pct);
        assert!(
            a.gain_pct <= 0.5,
            "seed {seed}: nested gain {} %",
            a.gain_pct
        );
        assert!(a.gain_pct < a.refit_only_gain_pct - 2.0, "seed {seed}");
        assert_eq!(n.folds.len(), SESSIONS, "one fold per session");
        assert!(n.same < n.folds.len(), "seed {seed}: {:?}", n.folds);
        for f in &n.folds {
            assert_eq!(f.rows, 20);
            if f.chosen.is_none() {
                // A fold that names nothing scores the baseline's error.
                assert!(
                    (f.extended_rmse_g - f.baseline_rmse_g).abs() < 1e-12,
                    "{f:?}"
                );
            }
        }
        if column == "lot" {
            // No fold names the lot: the nested error is the baseline's.
            assert_eq!(n.same, 0, "{:?}", n.folds);
            assert!(n.folds.iter().all(|f| f.chosen.is_none()), "{:?}", n.folds);
            assert!(a.gain_pct.abs() < 1e-9, "{}", a.gain_pct);
        }
    }
}

/// A real effect is found again in every fold, and then the nested estimate is the
/// refit-only one (the same candidate fitted on the same training rows): the step of seed 6
/// (4.8 % at trial 28) and the dead time of seed 0.
#[test]
fn a_real_effect_is_chosen_in_every_fold_and_keeps_its_held_out_gain() {
    for (seed, e) in [(6u64, Effect::Step), (0, Effect::DeadTime)] {
        let a = run(seed, Hidden::Named(e));
        let cause = a.cause().map(|s| s.cand.effect);
        assert_eq!(cause, Some(e), "seed {seed}");
        let n = a.nested.as_ref().unwrap();
        assert_eq!(n.same, n.folds.len(), "seed {seed}: {:?}", n.folds);
        assert!(a.gain_pct > 30.0, "seed {seed}: {}", a.gain_pct);
        assert!(
            (a.gain_pct - a.refit_only_gain_pct).abs() < 1e-9,
            "seed {seed}: nested {} refit-only {}",
            a.gain_pct,
            a.refit_only_gain_pct
        );
    }
}

/// Steps next to a session's end, where a fold's training part has a gap of one session's
/// trials around the step (session 53). Seed 87 hides +3.4 % at trial 80, the last feed of
/// session 4; seed 375 hides −4.1 % at trial 95, in session 5. Before, a step fitted across
/// such a gap went to its first trial: the fold holding out session 4 of seed 87 gave all
/// of it the step (24.9 g against the baseline's 6.1 g), and inside the training parts
/// without session 5 or 6 the inner cross-validation did the same, or fitted a step on the
/// last two feeds before its held-out session, so those folds kept the baseline: nested
/// gains −27.2 % and 0 %, four folds of six choosing the step. Now the step goes halfway
/// across a gap and leaves three fitted feeds on each side: every fold chooses it.
#[test]
fn a_step_next_to_a_session_end_is_chosen_in_every_fold_and_gains_held_out() {
    for seed in [87u64, 375] {
        let a = run(seed, Hidden::Named(Effect::Step));
        assert_eq!(
            a.cause().map(|s| s.cand.effect),
            Some(Effect::Step),
            "seed {seed}"
        );
        let n = a.nested.as_ref().unwrap();
        assert_eq!(n.same, n.folds.len(), "seed {seed}: {:?}", n.folds);
        // The refit-only figures of these seeds are 44.0 % and 46.5 %; a fold that missed
        // the step, or stepped a whole session, takes 20 points or more off the nested one.
        assert!(
            a.gain_pct > 30.0,
            "seed {seed}: nested gain {} %",
            a.gain_pct
        );
    }
}

/// The synthetic null log of `seed`, its rows kept by `keep(trial, session)`, with a text
/// column `name` appended whose level is `level(trial, session)` and which moves each row's
/// measured mass by the relative `offset(level)`.
fn with_column(
    seed: u64,
    keep: impl Fn(usize, usize) -> bool,
    name: &str,
    level: impl Fn(usize, usize) -> String,
    offset: impl Fn(&str) -> f64,
) -> String {
    let log = generate(seed, Hidden::None);
    let mut lines = log.csv.lines();
    let header = lines.next().unwrap();
    let col = |c: &str| header.split(',').position(|h| h == c).unwrap();
    let (trial, session, measured) = (col("trial"), col("session"), col("measured_g"));
    let mut out = format!("{header},{name}\n");
    for line in lines {
        let mut f: Vec<String> = line.split(',').map(String::from).collect();
        let (t, s): (usize, usize) = (f[trial].parse().unwrap(), f[session].parse().unwrap());
        if !keep(t, s) {
            continue;
        }
        let l = level(t, s);
        let m: f64 = f[measured].parse().unwrap();
        f[measured] = format!("{:.1}", m * (1.0 + offset(&l)));
        out.push_str(&format!("{},{l}\n", f.join(",")));
    }
    out
}

fn analyse(csv: &str, name: &str) -> validation::Analysis {
    let model = Model::paper();
    let ds = validation::read_csv_str(csv, name, &model.classes()).unwrap();
    analyze(ds, &AnalysisOptions::default()).unwrap()
}

/// A text column with 13 levels on the whole log (one more than the generic dependence
/// fits one level each for, `effects::MAX_LEVELS`) and 12 in every training part without
/// session 6. That training part chooses an `unexplained` dependence on it; its fold must
/// score that choice. The candidate was rebuilt from the whole log's column, whose 13
/// levels give none, and the fold silently scored the baseline's error while it reported
/// the choice (nested gain 0 % where the choice gains about 8 %; found by review).
#[test]
fn a_fold_scores_its_choice_on_a_column_with_levels_it_has_not_seen() {
    let csv = with_column(
        11,
        |_, _| true,
        "batch",
        |t, s| {
            if s == 6 && t % 4 == 0 {
                "B13".to_string()
            } else {
                format!("B{:02}", t % 12 + 1)
            }
        },
        |b| 0.03 * (b[1..].parse::<f64>().unwrap() * 1.7).sin(),
    );
    let a = analyse(&csv, "batch13");
    let n = a.nested.as_ref().unwrap();
    let f6 = &n.folds[5];
    assert_eq!(
        f6.chosen,
        Some((Effect::Unexplained, "batch".to_string())),
        "{f6:?}"
    );
    assert!(!f6.not_scored, "{f6:?}");
    // The choice's error, well under the baseline's (14.8 g; 3.4 g when it was checked).
    assert!(
        f6.extended_rmse_g < 0.5 * f6.baseline_rmse_g,
        "fold 6 reports {:?} but scores {f6:?}",
        f6.chosen
    );
    assert!(a.gain_pct > 2.0, "nested gain {}", a.gain_pct);
}

/// Sessions of 20, 2 and 2 rows: without session 1 the training part has 4 rows, too few
/// to analyse. That fold chose nothing because it could not choose, so it does not count
/// as agreeing with a whole log that names nothing (it was "3 of 3 folds chose what the
/// whole log did"), and the report says how many rows its training part had (it showed
/// the held-out part's 20, which read as if 20 rows were too few).
#[test]
fn a_fold_that_was_not_analysed_does_not_count_as_choosing_the_same() {
    let csv = with_column(
        3,
        |t, s| s == 1 || (s <= 3 && (t - 1) % 20 < 2),
        "note",
        |_, _| "x".into(),
        |_| 0.0,
    );
    let a = analyse(&csv, "uneven");
    let n = a.nested.as_ref().unwrap();
    let skipped: Vec<_> = n.folds.iter().filter(|f| f.not_analysed).collect();
    assert_eq!(skipped.len(), 1, "{:?}", n.folds);
    assert_eq!((skipped[0].rows, skipped[0].training_rows), (20, 4));
    assert!(n.folds.iter().all(|f| !(f.not_analysed && f.same_as_whole)));
    assert_eq!((n.analysed, n.same), (2, 2), "{:?}", n.folds);
    let text = validation::report::text_report(&a);
    assert!(
        text.contains("2 of 2 analysed folds chose what the whole log did (nothing); 1 of 3 folds not analysed"),
        "{text}"
    );
    assert!(
        text.contains("not analysed (a training part of 4 rows: too few, or refused)"),
        "{text}"
    );
    let j = serde_json::to_value(validation::report::json_report(&a)).unwrap();
    let st = &j["heldout"]["selection_stability"];
    assert_eq!(
        (st["same"].as_u64(), st["analysed"].as_u64()),
        (Some(2), Some(2))
    );
    assert_eq!(j["heldout"]["folds"][0]["training_rows"], 4);
}

/// The reasons a column is not tested are whole sentences: four of them were string
/// literals broken over two source lines without a continuation, and printed a run of
/// about thirty spaces ("too few to                              test it").
#[test]
fn the_reasons_for_skipped_columns_have_no_runs_of_spaces() {
    let csv = with_column(
        3,
        |_, s| s <= 3,
        "ear_tag",
        |t, _| format!("tag{t}"),
        |_| 0.0,
    );
    let text = validation::report::text_report(&analyse(&csv, "skipped"));
    let lines: Vec<&str> = text
        .lines()
        .skip_while(|l| !l.contains("Columns not tested or not fitted"))
        .skip(1)
        .take_while(|l| l.starts_with("    `"))
        .collect();
    assert!(
        lines.iter().any(|l| l.contains(
            "`ear_tag`: text with 60 distinct values in 60 rows (more than half of the rows: an identifier, not a grouping)"
        )),
        "{text}"
    );
    assert!(
        lines.iter().any(|l| l.contains("sessions are too few")),
        "{text}"
    );
    for l in &lines {
        assert!(!l.trim_start().contains("  "), "{l}");
    }
}
