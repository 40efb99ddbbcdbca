//! The 95 % intervals of a named cause on a log with sessions (review, session 50). Feeds of
//! one session share its hopper, pellets and set-up, and the screening treats them so
//! (session-mean tests, restricted permutations), but the Wald intervals took every feed as
//! independent: with each session's masses × (1 + N(0, 1 %)), the interval of `rate_level`
//! covered the hidden scale in 12 of the 34 logs of 40 that named it (`hide` below; a first
//! harness with other noise draws: `rate_level` 8/32, `moisture` 13/28, `drift` 7/18). The interval now takes
//! the wider of the independent-feed one and a cluster-robust one over the sessions.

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
/// sessions of the second review. A 95 % interval covers at least
/// 80 % of n ≈ 30 named logs with probability above 0.998 (binomial), and the
/// cluster-robust interval on six sessions is a little conservative by its wider-of-two
/// rule, so the bound is loose against chance and tight against the old 25–46 %.
/// `cargo test --release -p validation --test session_intervals -- --ignored`: about 15 s.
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

/// Not fixed (review, session 50): under 1 % session noise a humidity effect of the
/// library's exact form is often named an `unexplained` dependence on `humidity_pct`
/// instead. Humidity changes mostly between sessions, so the generic dependence's five
/// hinge coefficients run through the six session means, session noise included; AICc
/// counts 120 independent feeds and credits it more than the 10 of `generic_margin`, and
/// its grouped cross-validated error is lower too. The column is right, the effect's name
/// is lost. Measured: 11 of the 40 logs of `hide` (moisture; 29 named `moisture`), with
/// the interval and the level fixes of this session; a first harness with other draws had 13
/// of 40 before them. A fix needs a criterion counted on sessions, not feeds. Fails now.
/// `cargo test --release -p validation --test session_intervals -- --ignored moisture_keeps`
#[test]
#[ignore = "fails on purpose: a known limitation, described in docs/validation.md with the intervals (AICc counts feeds, not sessions); Monte Carlo, run in release"]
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
