//! Seed sweeps over synthetic bench logs (`validation::synth`): the analysis must name the
//! hidden effect (effect and column) in at least 95 % of the seeds with a held-out gain, name
//! nothing on logs without an effect in at least 95 % of the seeds, and report a dependence
//! on a column the library has no name for as an unexplained dependence on that column.
//!
//! Sizes: 45 seeds with an effect (5 of each of the 9 named effects), 40 null seeds, 10
//! seeds with the unnamed numeric column and 5 with an unnamed text column: about 100
//! analyses of 120 feeds. 95 % of 45 seeds allows two misses. `cargo run --release -p
//! validation --bin sweep -- 0 400` measures the rates on ten times as many seeds.
//!
//! The held-out gain a test asserts is the nested one (session 44: the analysis rerun on
//! each fold's training part), which costs about three times the analysis itself. The null
//! sweeps (null logs, session noise) assert the verdict only, so they run without it
//! ([`AnalysisOptions::nested`] off); `tests/nested.rs` checks the nested gain of null
//! logs that name a spurious cause.

use validation::analysis::{AnalysisOptions, analyze};
use validation::baseline::Model;
use validation::effects::Effect;
use validation::synth::{Hidden, UNNAMED_COLUMN, effect_for_seed, generate};

fn run(seed: u64, hidden: Hidden) -> validation::Analysis {
    run_with(seed, hidden, true)
}

/// `run`, with or without the nested cross-validation.
fn run_with(seed: u64, hidden: Hidden, nested: bool) -> validation::Analysis {
    let log = generate(seed, hidden);
    let model = Model::paper();
    let ds =
        validation::read_csv_str(&log.csv, &format!("synth-{seed}"), &model.classes()).unwrap();
    assert!(ds.bad.is_empty(), "generator wrote bad rows: {:?}", ds.bad);
    let opts = AnalysisOptions {
        nested,
        ..AnalysisOptions::default()
    };
    analyze(ds, &opts).unwrap()
}

#[test]
fn hidden_named_effects_are_found_with_a_heldout_gain() {
    let seeds = 0..(5 * Effect::NAMED.len() as u64);
    let mut right = 0;
    let mut misses = Vec::new();
    let mut gains = Vec::new();
    let mut refit = Vec::new();
    let (mut same, mut folds) = (0, 0);
    for seed in seeds.clone() {
        let e = effect_for_seed(seed);
        let a = run(seed, Hidden::Named(e));
        let got = a.cause().map(|s| (s.cand.effect, s.cand.column.clone()));
        let n = a.nested.as_ref().expect("nested by default");
        same += n.same;
        folds += n.folds.len();
        // The gain asserted is the nested one (the headline).
        assert_eq!(a.gain_pct, n.gain_pct);
        if got == Some((e, e.column().to_string())) && a.gain_pct > 0.0 {
            right += 1;
            gains.push(a.gain_pct);
            refit.push(a.refit_only_gain_pct);
        } else {
            misses.push(format!(
                "seed {seed}: hidden {} got {got:?} gain {:.1} %",
                e.name(),
                a.gain_pct
            ));
        }
    }
    let n = seeds.count();
    gains.sort_by(f64::total_cmp);
    refit.sort_by(f64::total_cmp);
    eprintln!(
        "named effects: {right}/{n} right; nested held-out gain min {:.1} %, median {:.1} % \
         (refit-only min {:.1} %, median {:.1} %); {same} of {folds} folds chose the whole \
         log's cause again; misses: {misses:#?}",
        gains.first().copied().unwrap_or(0.0),
        gains.get(gains.len() / 2).copied().unwrap_or(0.0),
        refit.first().copied().unwrap_or(0.0),
        refit.get(refit.len() / 2).copied().unwrap_or(0.0)
    );
    assert!(right * 100 >= 95 * n, "only {right}/{n} right: {misses:#?}");
}

#[test]
fn null_logs_name_no_cause() {
    let seeds = 1000..1040u64;
    let mut named = Vec::new();
    for seed in seeds.clone() {
        let a = run_with(seed, Hidden::None, false);
        if let Some(s) = a.cause() {
            named.push(format!(
                "seed {seed}: {} on {} p = {}",
                s.cand.effect.name(),
                s.cand.column,
                a.cause_p
            ));
        } else {
            // Nothing named: the extended model is the baseline and there is no gain.
            assert_eq!(a.gain_pct, 0.0);
        }
    }
    let n = seeds.count();
    eprintln!(
        "null logs: {} of {n} named a cause: {named:#?}",
        named.len()
    );
    assert!(named.len() * 100 <= 5 * n, "{named:#?}");
}

#[test]
fn a_column_without_a_name_is_reported_as_unexplained() {
    let seeds = 2000..2010u64;
    let mut wrong = Vec::new();
    for seed in seeds.clone() {
        let a = run(seed, Hidden::Unnamed);
        let got = a.cause().map(|s| (s.cand.effect, s.cand.column.clone()));
        if got != Some((Effect::Unexplained, UNNAMED_COLUMN.to_string())) || a.gain_pct <= 0.0 {
            wrong.push(format!("seed {seed}: got {got:?}"));
        }
    }
    // 95 % of 10 seeds is all of them.
    assert!(wrong.is_empty(), "{wrong:#?}");
}

#[test]
fn a_text_column_without_a_name_is_reported_as_unexplained() {
    // A null log plus a text column `scoop` (which of four scoops weighed the feed), with a
    // per-scoop calibration error of up to 3 %: no named effect covers it.
    use rand::{Rng, SeedableRng};
    let mut wrong = Vec::new();
    for seed in 3000..3005u64 {
        let log = generate(seed, Hidden::None);
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let scale = rng.random_range(0.6..1.0);
        let offsets = [0.0, 0.03 * scale, -0.02 * scale, 0.015 * scale];
        let mut lines = log.csv.lines();
        let header = lines.next().unwrap();
        let m_col = header.split(',').position(|h| h == "measured_g").unwrap();
        let mut csv = format!("{header},scoop\n");
        for line in lines {
            let mut f: Vec<String> = line.split(',').map(String::from).collect();
            let k = rng.random_range(0..4);
            let m: f64 = f[m_col].parse().unwrap();
            f[m_col] = format!("{:.1}", m * (1.0 + offsets[k]));
            csv.push_str(&format!("{},S{}\n", f.join(","), k + 1));
        }
        let model = Model::paper();
        let ds = validation::read_csv_str(&csv, "scoop", &model.classes()).unwrap();
        let a = analyze(ds, &AnalysisOptions::default()).unwrap();
        let got = a.cause().map(|s| (s.cand.effect, s.cand.column.clone()));
        if got != Some((Effect::Unexplained, "scoop".to_string())) || a.gain_pct <= 0.0 {
            wrong.push(format!("seed {seed}: got {got:?}"));
        }
    }
    assert!(wrong.is_empty(), "{wrong:#?}");
}

/// A null log whose every session is off by its own factor: each session's measured masses
/// times (1 + N(0, 1 %)), the same factor for all its feeds (a hopper refilled from another
/// sack, a load cell re-zeroed), seeded per log.
fn session_noise_log(seed: u64) -> String {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let log = generate(seed, Hidden::None).csv;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0x5e55_1011);
    let normal = Normal::new(0.0, 0.01).unwrap();
    let offsets: Vec<f64> = (0..validation::synth::SESSIONS)
        .map(|_| normal.sample(&mut rng))
        .collect();
    let mut lines = log.lines();
    let header = lines.next().unwrap();
    let col = |n: &str| header.split(',').position(|h| h == n).unwrap();
    let (m, s) = (col("measured_g"), col("session"));
    let mut csv = format!("{header}\n");
    for line in lines {
        let mut f: Vec<String> = line.split(',').map(String::from).collect();
        let k: usize = f[s].parse().unwrap();
        let v: f64 = f[m].parse().unwrap();
        f[m] = format!("{:.1}", v * (1.0 + offsets[k - 1]));
        csv.push_str(&(f.join(",") + "\n"));
    }
    csv
}

/// Session-to-session noise is no cause. Before session 43 the screening permuted all 120
/// feeds freely, so a session's own offset counted once per feed: every column that changes
/// with the session (trial, session, humidity, temperature, lot) came out at the
/// permutation floor, and six of the eight seeds below named a cause at p = 0.015 (`drift`
/// on seeds 1, 4, 7 and 8, `step` on seed 5, an `unexplained` dependence on `temp_c` on
/// seed 6). Now columns are tested within sessions (permuted within them) and between them
/// on session means, and an extension's F-test must also pass beyond one overall factor.
#[test]
fn session_to_session_noise_names_no_cause() {
    let mut named = Vec::new();
    for seed in 1..=8u64 {
        let model = Model::paper();
        let ds = validation::read_csv_str(
            &session_noise_log(seed),
            &format!("sess-{seed}"),
            &model.classes(),
        )
        .unwrap();
        let opts = AnalysisOptions {
            nested: false,
            ..AnalysisOptions::default()
        };
        let a = analyze(ds, &opts).unwrap();
        assert_eq!(a.sessions, Some(validation::synth::SESSIONS));
        if let Some(s) = a.cause() {
            named.push(format!(
                "seed {seed}: {} on {} p = {}",
                s.cand.effect.name(),
                s.cand.column,
                a.cause_p
            ));
        }
    }
    assert!(named.is_empty(), "{named:#?}");
}
