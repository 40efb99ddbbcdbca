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
