//! The 95 % intervals of a named cause on a log with sessions (review, session 50). Feeds of
//! one session share its hopper, pellets and set-up, and the screening treats them so
//! (session-mean tests, restricted permutations), but the Wald intervals took every feed as
//! independent: with each session's masses × (1 + N(0, 1 %)), the interval of `rate_level`
//! covered the hidden scale in 12 of the 34 logs of 40 that named it (`hide` below; a first
//! harness with other noise draws: `rate_level` 8/32, `moisture` 13/28, `drift` 7/18). The interval now takes
//! the wider of the independent-feed one and a cluster-robust one over the sessions.
//!
//! The choice between a named effect and the generic dependence on such a log (session
//! 51): counted on feeds the generic dependence through the session means won over
//! `moisture` in 11 of 40 logs; it must now predict held-out sessions better counted on
//! sessions (1 of 40).
//!
//! A cause the screening finds on the session means alone (session 52): under session noise
//! it is often a column that changes between sessions standing in for the hidden effect, and
//! the report says what it rests on (`BetweenSessions`).

mod common;

use common::{analyse_csv, column, rewrite_rows, scale_measured, session_offsets};
use rand::{Rng, SeedableRng};
use validation::effects::Effect;
use validation::synth::{Hidden, SESSIONS, generate};

/// A null log of seed `seed` with an effect of the library's exact form added to its
/// measured masses (so the interval's target is the parameter itself) and each session's
/// masses × (1 + N(0, `session_sd`)). Returns the log and the hidden parameter.
fn hide(seed: u64, e: Effect, session_sd: f64) -> (String, f64) {
    let log = generate(3_000_000 + seed, Hidden::None);
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0xc0ffee);
    let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    let truth = sign
        * match e {
            Effect::Moisture => rng.random_range(0.002..0.006),
            Effect::RateLevel => rng.random_range(0.02..0.06),
            _ => unreachable!("not used here"),
        };
    let offsets = session_offsets(&mut rng, SESSIONS, session_sd);
    let hum = column(&log.csv, "humidity_pct");
    let hm = hum.iter().sum::<f64>() / hum.len() as f64;
    let csv = rewrite_rows(&log.csv, |i, r, col| {
        let s: usize = r[col("session")].parse().unwrap();
        let effect = match e {
            Effect::Moisture => 1.0 + truth * (hum[i] - hm),
            _ => 1.0 + truth,
        };
        scale_measured(r, col("measured_g"), &[effect, 1.0 + offsets[s - 1]]);
        true
    });
    (csv, truth)
}

/// Under 1 % session noise a level's estimate is about as uncertain as the mean of six
/// session means: its 95 % half-width is about t(5) · 1 % / √6 = 1.05 %. The interval
/// taking every feed as independent was 0.09 % wide on each side (seed 0: 2.41 %, CI
/// −6.75 to −6.49 %, estimate −6.62 %, hidden −5.91 %). Checked on eight logs: the half-width is at least half
/// the session means' own.
#[test]
fn a_level_under_session_noise_gets_an_interval_as_wide_as_the_sessions_say() {
    for seed in 0..8 {
        let (csv, truth) = hide(seed, Effect::RateLevel, 0.01);
        let a = analyse_csv(&csv, "hidden");
        let Some(s) = a.cause() else { continue };
        assert_eq!(s.cand.effect, Effect::RateLevel, "seed {seed}");
        let (lo, hi) = s.fit.ci[0];
        let half = 0.5 * (hi - lo);
        assert!(
            half >= 0.5 * 2.571 * 0.01 / (SESSIONS as f64).sqrt(),
            "seed {seed}: hidden {truth:.4}, estimate {:.4}, CI [{lo:.4}, {hi:.4}]",
            s.fit.theta[0]
        );
    }
}

/// Coverage of the named cause's 95 % interval under 1 % session noise, for a level and for
/// the moisture effect (humidity changes mostly between sessions), 40 logs each. Measured
/// before the fix: `rate_level` 12/34; after it 31/34 and `moisture` 24/29 (27/29 was
/// quoted; 24/29 is what this test gives on that code), 26/29 with the effective number of
/// sessions of the second review, 35/39 since session 51 names `moisture` in 39 logs (10
/// of them an `unexplained` dependence before, `moisture_keeps_its_name_...`). A 95 % interval covers at least
/// 80 % of n ≈ 30 named logs with probability above 0.998 (binomial), and the
/// cluster-robust interval on six sessions is a little conservative by its wider-of-two
/// rule, so the bound is loose against chance and tight against the old 25–46 %.
/// `cargo test --release -p validation --test session_intervals -- --ignored`: about 15 s
/// (both ignored tests about 35 s).
#[test]
#[ignore = "Monte Carlo, about 15 s in release: cargo test --release -p validation --test session_intervals -- --ignored"]
fn named_intervals_cover_at_their_level_under_session_noise() {
    for e in [Effect::RateLevel, Effect::Moisture] {
        let (mut named, mut covered) = (0, 0);
        for seed in 0..40 {
            let (csv, truth) = hide(seed, e, 0.01);
            let a = analyse_csv(&csv, "hidden");
            if let Some(s) = a.cause().filter(|s| s.cand.effect == e) {
                named += 1;
                let (lo, hi) = s.fit.ci[0];
                covered += usize::from(lo <= truth && truth <= hi);
            }
        }
        eprintln!("{}: covered {covered} of {named}", e.name());
        assert!(named >= 20, "{}: named {named}", e.name());
        assert!(
            covered as f64 >= 0.8 * named as f64,
            "{}: covered {covered} of {named}",
            e.name()
        );
    }
}

/// Under 1 % session noise a humidity effect of the library's exact form was often named an
/// `unexplained` dependence on `humidity_pct` instead (review, session 50). Humidity changes
/// mostly between sessions, so the generic dependence's five hinge coefficients run through
/// the six session means, session noise included; AICc counts 120 independent feeds and
/// credited it more than the 10 of `generic_margin`, and its pooled grouped
/// cross-validated error was lower too. The column was right, the effect's name lost:
/// 11 of the 40 logs of `hide` (29 named `moisture`). Since session 51 the generic
/// dependence must also predict held-out sessions better counted on sessions (a one-sided
/// t-test over the sessions' log ratios of held-out RMSE, `SessionComparison`): 39 named
/// `moisture`, 1 `unexplained` (seed 30: lower held-out in five sessions of six, p = 0.03).
/// About 15 s in release (40 analyses), about 50 s in debug: ignored.
#[test]
#[ignore = "Monte Carlo, about 15 s in release: cargo test --release -p validation --test session_intervals -- --ignored moisture_keeps"]
fn moisture_keeps_its_name_under_session_noise() {
    let mut generic = 0;
    let mut named = 0;
    for seed in 0..40 {
        let (csv, _) = hide(seed, Effect::Moisture, 0.01);
        let a = analyse_csv(&csv, "hidden");
        match a.cause().map(|s| s.cand.effect) {
            Some(Effect::Moisture) => named += 1,
            Some(Effect::Unexplained) => generic += 1,
            _ => {}
        }
    }
    eprintln!("moisture {named}, unexplained {generic} of 40");
    assert!(
        generic <= 4,
        "moisture {named}, unexplained {generic} of 40"
    );
}

/// The verdicts of `hide`'s logs under 1 % session noise, 40 each for `rate_level` and
/// `moisture`, in the classes of `review_mc.rs`'s `explore_session_noise` (marked when the
/// report notes the cause as found between sessions only); prints the tally and each log
/// that names something other than the right cause (session 52: `rate_level` right 34,
/// nothing 5, `drift` on `trial` 1, seed 26, marked; `moisture` right 39, `unexplained` on
/// `humidity_pct` 1, seed 30). About 5 s in release.
#[test]
#[ignore = "exploration, prints what it measures: cargo test --release -p validation --test session_intervals explore_verdicts -- --ignored --nocapture"]
fn explore_verdicts_under_session_noise() {
    for e in [Effect::RateLevel, Effect::Moisture] {
        let mut tally: std::collections::BTreeMap<String, usize> = Default::default();
        for seed in 0..40 {
            let (csv, _) = hide(seed, e, 0.01);
            let a = analyse_csv(&csv, "hidden");
            let mut class = common::verdict_class(&a, e);
            if a.between_sessions.is_some() {
                class += " [between sessions only]";
            }
            let plain = class.trim_end_matches(" [between sessions only]");
            if plain != "right" && plain != "nothing" {
                eprintln!("  {} seed {seed}: {class}", e.name());
            }
            *tally.entry(class).or_default() += 1;
        }
        eprintln!("{}: {tally:?}", e.name());
    }
}

/// `analyze` on `csv` without the nested cross-validation, with the session comparison's
/// level `alpha` (`AnalysisOptions::generic_session_alpha`).
fn analyse_at(csv: &str, alpha: f64) -> validation::Analysis {
    use validation::analysis::{AnalysisOptions, analyze};
    let model = validation::baseline::Model::paper();
    let ds = validation::read_csv_str(csv, "hidden", &model.classes()).unwrap();
    let opts = AnalysisOptions {
        nested: false,
        generic_session_alpha: alpha,
        ..AnalysisOptions::default()
    };
    analyze(ds, &opts).unwrap()
}

/// One of the 11 logs of `moisture_keeps_its_name_under_session_noise` that the rule before
/// session 51 named an `unexplained` dependence on `humidity_pct` (seed 25: its AICc 50 lower
/// than moisture's, its pooled held-out RMSE 9.90 g against 10.14 g). Counted on sessions
/// the dependence is no better: lower held-out in two sessions of six, p = 0.83. With the
/// session comparison's level at 1 (any p passes: the rule before) the same log is named the
/// dependence, so this fails without the comparison.
#[test]
fn a_humidity_effect_is_not_renamed_for_a_fit_through_the_session_means() {
    let (csv, truth) = hide(25, Effect::Moisture, 0.01);
    let before = analyse_at(&csv, 1.0);
    assert_eq!(
        before.cause().map(|s| s.cand.effect),
        Some(Effect::Unexplained),
        "the rule without the session comparison"
    );
    let a = analyse_at(&csv, 0.05);
    let s = a.cause().expect("a cause");
    assert_eq!(
        (s.cand.effect, s.cand.column.as_str()),
        (Effect::Moisture, "humidity_pct")
    );
    let (lo, hi) = s.fit.ci[0];
    assert!(lo <= truth && truth <= hi, "{truth} not in [{lo}, {hi}]");
    let c = a.generic_vs_named.as_ref().expect("both eligible");
    let (named, generic) = (&a.candidates[c.named], &a.candidates[c.generic]);
    assert_eq!(generic.cand.effect, Effect::Unexplained);
    assert_eq!(generic.cand.column, "humidity_pct");
    // Counted on feeds the generic dependence wins both comparisons...
    assert!(generic.aicc < named.aicc - 10.0);
    assert!(generic.cv_rmse_g < named.cv_rmse_g);
    // ... counted on the six sessions it does not.
    assert_eq!(c.named_rmse_g.len(), SESSIONS);
    assert!(c.p >= 0.05, "{c:?}");
}

/// The comparison on sessions does not hold back a dependence the named effect misses
/// within sessions: a dead time hidden with a smooth dependence on `vibration_mm_s` (a new
/// value every feed), measured × (1 + 0.03 tanh((v − 5) / 1.5)). Seed 0 names the dependence
/// against an eligible `dead_time`, its held-out RMSE lower in all six sessions (p = 0.001);
/// of 40 such logs 11 named the dependence against an eligible named effect before session
/// 51, and the same 11 after.
#[test]
fn a_dependence_within_sessions_still_replaces_a_named_effect() {
    let log = generate(6_000_000, Hidden::Named(Effect::DeadTime));
    let csv = rewrite_rows(&log.csv, |_, r, col| {
        let v: f64 = r[col("vibration_mm_s")].parse().unwrap();
        scale_measured(
            r,
            col("measured_g"),
            &[1.0 + 0.03 * ((v - 5.0) / 1.5).tanh()],
        );
        true
    });
    let a = analyse_at(&csv, 0.05);
    let s = a.cause().expect("a cause");
    assert_eq!(
        (s.cand.effect, s.cand.column.as_str()),
        (Effect::Unexplained, "vibration_mm_s")
    );
    let c = a.generic_vs_named.as_ref().expect("both eligible");
    assert_eq!(a.candidates[c.named].cand.effect, Effect::DeadTime);
    assert_eq!(c.generic_better, SESSIONS);
    assert!(c.p < 0.01, "{c:?}");
}

/// Seed `seed` of `review_mc.rs`'s `explore_session_noise` for `e` (the `k`-th named
/// effect): `generate` hiding `e`, each session's masses × (1 + N(0, 1 %)).
fn noisy_session_log(seed: u64, e: Effect) -> String {
    let k = Effect::NAMED.iter().position(|&x| x == e).unwrap() as u64;
    let log = generate(7_000_000 + seed, Hidden::Named(e));
    let mut rng = rand::rngs::StdRng::seed_from_u64((16 * seed + k) ^ 0x5e55_1011);
    let off = session_offsets(&mut rng, SESSIONS, 0.01);
    rewrite_rows(&log.csv, |_, r, col| {
        let s: usize = r[col("session")].parse().unwrap();
        scale_measured(r, col("measured_g"), &[1.0 + off[s - 1]]);
        true
    })
}

/// The worst class under 1 % session noise (session 52): a wrong column that changes
/// between sessions. Seed 6 hides a drift of −4.4 % over the log; the humidity's session
/// means happen to rise with the trial order (r = 0.96), and `moisture` on `humidity_pct`
/// (gated by its slope on the six session means, Holm p = 0.026) beats `drift` (gated
/// within sessions too) on AICc. The choice stays (the six points cannot tell them apart),
/// but the report now says the cause rests on the session means alone and lists `trial`
/// first among the columns whose session means run with the humidity's. Before, the report
/// named `moisture` with nothing of this.
#[test]
fn a_cause_found_only_on_session_means_says_so_and_lists_what_runs_with_it() {
    let csv = noisy_session_log(6, Effect::Drift);
    let a = analyse_csv(&csv, "hidden");
    let s = a.cause().expect("a cause");
    assert_eq!(
        (s.cand.effect, s.cand.column.as_str()),
        (Effect::Moisture, "humidity_pct")
    );
    let b = a
        .between_sessions
        .as_ref()
        .expect("gated on session means only");
    assert_eq!(b.sessions, SESSIONS);
    assert_eq!(b.tests.len(), 1);
    assert_eq!(
        (b.tests[0].0.as_str(), b.tests[0].1),
        ("humidity_pct", "t_sessions")
    );
    // `trial` and `session` run with the humidity over the six sessions (the same session
    // means: the trial order's rise by 20 feeds a session).
    let (first, r) = &b.others[0];
    assert!(first == "trial" || first == "session", "{:?}", b.others);
    assert!(r.unwrap() > 0.9, "{:?}", b.others);
    let text = validation::report::text_report(&a);
    assert!(text.contains("Between sessions only"), "{text}");
    assert!(text.contains("`trial` (r = 0.96)"), "{text}");
    // The JSON carries the same note as a field of the cause (session 53; before, only the
    // text report had it, and a script reading the JSON saw a plain `moisture`).
    let v = serde_json::to_value(validation::report::json_report(&a)).unwrap();
    let j = &v["cause"]["between_sessions_only"];
    assert!(j.is_object(), "{v}");
    assert_eq!(j["column"], "humidity_pct", "{v}");
    assert_eq!(j["sessions"], SESSIONS, "{v}");
    assert_eq!(j["tests"][0]["test"], "t_sessions", "{v}");
    assert_eq!(j["tests"][0]["column"], "humidity_pct", "{v}");
    assert_eq!(j["tests"][0]["p_holm"], b.tests[0].2, "{v}");
    assert_eq!(j["others"][0]["column"], first.as_str(), "{v}");
    assert_eq!(j["others"][0]["r"], r.unwrap(), "{v}");
    let reason = j["reason"].as_str().unwrap_or_default();
    assert!(
        reason.contains(&format!("the same {SESSIONS} points")),
        "{v}"
    );
}

/// A cause found within sessions gets no such note: a dead time on the same kind of log
/// (its gate, `open_ms`, passes within sessions), and the drift of seed 6 without the
/// session noise (the drift named, its trial gate passing within sessions).
#[test]
fn a_cause_found_within_sessions_has_no_between_sessions_note() {
    let a = analyse_csv(&noisy_session_log(0, Effect::DeadTime), "hidden");
    assert_eq!(a.cause().map(|s| s.cand.effect), Some(Effect::DeadTime));
    assert!(a.between_sessions.is_none(), "{:?}", a.between_sessions);
    let a = analyse_csv(
        &generate(7_000_006, Hidden::Named(Effect::Drift)).csv,
        "hidden",
    );
    assert_eq!(a.cause().map(|s| s.cand.effect), Some(Effect::Drift));
    assert!(a.between_sessions.is_none(), "{:?}", a.between_sessions);
    assert!(!validation::report::text_report(&a).contains("Between sessions only"));
    // In the JSON the cause's field is there and null.
    let v = serde_json::to_value(validation::report::json_report(&a)).unwrap();
    let cause = v["cause"].as_object().expect("a cause");
    assert!(
        cause.get("between_sessions_only") == Some(&serde_json::Value::Null),
        "{v}"
    );
}
