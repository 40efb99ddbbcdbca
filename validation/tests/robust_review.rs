//! Second review of session 50's cluster-robust intervals (`effects::fit`). The sandwich's
//! meat is the sum over sessions of each session's score Jᵀr; at an interior optimum the
//! scores of a parameter sum to zero over the rows it acts on, so a parameter that acts on
//! the rows of one session only (a class fed in one session) has a session score of exactly
//! zero and a cluster-robust variance of zero. The wider-of-two rule then kept the
//! independent-feed Wald interval, which does not see the session's own offset at all.

mod common;

use common::{analyse_csv, rewrite_rows, scale_measured, session_offsets};
use rand::SeedableRng;
use validation::baseline::{Baseline, Model};
use validation::effects::{Effect, Inputs, fit, named_candidates};
use validation::synth::{Hidden, SESSIONS, generate};

/// The 95 % intervals of the library's `effect` fitted directly on every row of `csv`, with
/// the log's classes (the candidate's parameter order for `class_scale`).
fn fitted_ci(model: &Model, csv: &str, effect: Effect) -> (Vec<String>, Vec<(f64, f64)>) {
    let mut ds = validation::read_csv_str(csv, "robust", &model.classes()).unwrap();
    let base = Baseline::compute(&mut ds, model).unwrap();
    let inp = Inputs::new(&ds, &base);
    let c = named_candidates(&inp)
        .into_iter()
        .find(|c| c.effect == effect)
        .unwrap();
    let rows: Vec<usize> = (0..inp.n()).collect();
    (inp.classes.clone(), fit(&c, &inp, &rows).unwrap().ci)
}

/// A null log (seed 7 000 000 + `seed`) whose class C is fed in session 6 only, each
/// session's masses × (1 + N(0, 1 %)). The model is right for every class: the hidden
/// class scale is 0 for each.
fn one_session_class(seed: u64) -> String {
    let log = generate(7_000_000 + seed, Hidden::None);
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0xbad5eed);
    let offsets = session_offsets(&mut rng, SESSIONS, 0.01);
    rewrite_rows(&log.csv, |_, r, col| {
        let s: usize = r[col("session")].parse().unwrap();
        if r[col("class")] == "C" && s != SESSIONS {
            return false;
        }
        scale_measured(r, col("measured_g"), &[1.0 + offsets[s - 1]]);
        true
    })
}

/// Coverage of class C's `class_scale` interval (hidden value 0) on 40 such logs, the
/// candidate fitted directly on every row. The estimate is about session 6's offset
/// (sd 1 %) plus the mean of C's few feeds' 0.5 % noise, while the Wald half-width is about
/// t · 1.1 % / √(C's feeds), the pooled noise with the session offsets: it covered 0 in 26 of 40 logs (measured on the code before
/// this review's fix). The honest interval cannot be narrower than the session's own
/// noise, which one session cannot measure: it must be the whole range. A 95 % interval
/// covers at least 32 of 40 with probability 0.9998 (binomial), so the bound has room for
/// chance and none for the old 65 %. Debug build: about 2 s.
#[test]
fn a_class_fed_in_one_session_gets_no_interval_narrower_than_the_session_noise() {
    let model = Model::paper();
    let mut covered = 0;
    for seed in 0..40 {
        let (classes, ci) = fitted_ci(&model, &one_session_class(seed), Effect::ClassScale);
        let ic = classes.iter().position(|c| c == "C").unwrap();
        let (lo, hi) = ci[ic];
        covered += usize::from(lo <= 0.0 && 0.0 <= hi);
    }
    eprintln!("class C's interval covered 0 in {covered} of 40");
    assert!(
        covered >= 32,
        "class C's interval covered 0 in {covered} of 40"
    );
}

/// A null log (seed 7 100 000 + `seed`) cut to its first `sessions` sessions, with a
/// level `truth` hidden and each session's masses × (1 + N(0, 1 %)).
fn few_sessions(seed: u64, sessions: usize, truth: f64) -> String {
    let log = generate(7_100_000 + seed, Hidden::None);
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0xfee5);
    let offsets = session_offsets(&mut rng, SESSIONS, 0.01);
    rewrite_rows(&log.csv, |_, r, col| {
        let s: usize = r[col("session")].parse().unwrap();
        if s > sessions {
            return false;
        }
        scale_measured(r, col("measured_g"), &[1.0 + truth, 1.0 + offsets[s - 1]]);
        true
    })
}

/// With two or three sessions the interval was the independent-feed Wald one without a
/// word (the cluster-robust one needed four): `rate_level` fitted on three sessions of 20
/// feeds under 1 % session noise covered the hidden level in 13 of 40 logs (two sessions:
/// 13 of 40; measured before this review's fix). With G sessions of equal size the CR1
/// interval of one overall level on t(G − 1) is the t interval of the session means,
/// exact under normal session offsets, so a 95 % interval covers at least 32 of 40
/// (probability 0.9998). Debug build: about 2 s.
#[test]
fn a_level_on_two_or_three_sessions_gets_the_sessions_interval() {
    let model = Model::paper();
    for sessions in [2, 3] {
        let mut covered = 0;
        for seed in 0..40 {
            let truth = 0.03;
            let csv = few_sessions(seed, sessions, truth);
            let (lo, hi) = fitted_ci(&model, &csv, Effect::RateLevel).1[0];
            covered += usize::from(lo <= truth && truth <= hi);
        }
        eprintln!("{sessions} sessions: covered {covered} of 40");
        assert!(
            covered >= 32,
            "{sessions} sessions: covered {covered} of 40"
        );
    }
}

/// A null log (seed 7 200 000 + `seed`) relabelled into sessions of `sizes` feeds in trial
/// order, a level `truth` hidden and each session's masses × (1 + N(0, 1 %)).
fn unequal_sessions(seed: u64, sizes: &[usize], truth: f64) -> String {
    let log = generate(7_200_000 + seed, Hidden::None);
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0x5123);
    let offsets = session_offsets(&mut rng, sizes.len(), 0.01);
    let label: Vec<usize> = sizes
        .iter()
        .enumerate()
        .flat_map(|(s, &n)| std::iter::repeat_n(s, n))
        .collect();
    rewrite_rows(&log.csv, |i, r, col| {
        let s = label[i];
        scale_measured(r, col("measured_g"), &[1.0 + truth, 1.0 + offsets[s]]);
        r[col("session")] = (s + 1).to_string();
        true
    })
}

/// Coverage of `rate_level` fitted on six sessions of very unequal size (95, 5, 5, 5, 5, 5
/// feeds) under 1 % session noise, 40 logs: 13 of 40 covered with t on G − 1 = 5 degrees
/// of freedom (measured before this review's fix); the estimate is about the large
/// session's mean, whose offset the sandwich hardly sees. 32 of 40 as above. Debug: 3 s.
#[test]
fn a_level_on_very_unequal_sessions_covers_at_its_level() {
    let model = Model::paper();
    let mut covered = 0;
    for seed in 0..40 {
        let truth = 0.03;
        let csv = unequal_sessions(seed, &[95, 5, 5, 5, 5, 5], truth);
        let (lo, hi) = fitted_ci(&model, &csv, Effect::RateLevel).1[0];
        covered += usize::from(lo <= truth && truth <= hi);
    }
    eprintln!("unequal sessions: covered {covered} of 40");
    assert!(covered >= 32, "covered {covered} of 40");
}

/// A hidden level with session noise must stay `rate_level` when a drift or moisture fit,
/// which now nests it, wins in-sample by a chance slope but loses held out. The log: a
/// null log (`synth 3000018 none`) × (1 + level) × (1 + session offset), level and offsets
/// drawn by Python's `random.Random(3000018)` in the review's harness (written out below
/// as numbers). Before the fix: moisture (CV RMSE 8.80 g) beat `rate_level` (7.79 g) by
/// AICc, and an `unexplained` dependence on `humidity_pct` (8.32 g) then replaced it;
/// with the code before drift and moisture had a level, `rate_level`. Release build of the
/// harness: 2 of 100 such logs flipped (3000018 and 3000099), 0 of 100 before.
#[test]
fn a_level_with_session_noise_is_not_named_a_humidity_dependence() {
    let log = generate(3_000_018, Hidden::None);
    let (level, offsets) = level_and_offsets_3000018();
    let csv = rewrite_rows(&log.csv, |_, r, col| {
        let s: usize = r[col("session")].parse().unwrap();
        scale_measured(r, col("measured_g"), &[1.0 + level, 1.0 + offsets[s - 1]]);
        true
    });
    let a = analyse_csv(&csv, "level");
    let named = a.cause().map(|s| (s.cand.effect, s.cand.column.clone()));
    assert_eq!(
        named.as_ref().map(|n| n.0),
        Some(Effect::RateLevel),
        "{named:?}"
    );
}
fn level_and_offsets_3000018() -> (f64, [f64; 6]) {
    (
        -0.04974348098548066,
        [
            -0.0027017887430969174,
            -0.010236124597420872,
            0.007232251783291315,
            0.014309014343582376,
            0.0008597178949069618,
            0.005956264411217743,
        ],
    )
}
