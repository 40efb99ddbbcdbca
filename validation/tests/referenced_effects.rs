//! A drift or a humidity dependence referenced to anything but the log's own mean (review,
//! session 50). The library's `drift` and `moisture` were centred on the log's mid trial
//! and mean humidity, with no level of their own, and the generator hid them centred the
//! same way. A real drift starts from the rate table (zero at the first trial) and a real
//! humidity effect is zero at the humidity the table was measured at: both add an overall
//! level, which the named forms could not carry, so the free hinge dependence won. On 40
//! null logs (seeds 5 000 000 + s) with measured × (1 + 0.04 (trial − 1) / 119): 40/40
//! named an `unexplained` dependence on `trial`; with × (1 + 0.004 (RH − 50)): 39/40 an
//! `unexplained` dependence on `humidity_pct`, and with RH − 62.5 (about the generator's
//! mean humidity, but not each log's) still 35/40. Both effects now carry a level of their
//! own (`level_at_mid_trial`, `level_at_mean_rh`), as `class_scale` does: 40/40, 40/40 and
//! 40/40 named right.

mod common;

use common::{analyse_csv, rewrite_rows, scale_measured};
use validation::effects::Effect;
use validation::synth::{Hidden, generate};

/// A null log with its measured masses × `factor(trial, humidity)`.
fn with_effect(seed: u64, factor: impl Fn(f64, f64) -> f64) -> String {
    let log = generate(5_000_000 + seed, Hidden::None);
    rewrite_rows(&log.csv, |_, r, col| {
        let k = factor(
            r[col("trial")].parse().unwrap(),
            r[col("humidity_pct")].parse().unwrap(),
        );
        scale_measured(r, col("measured_g"), &[k]);
        true
    })
}

fn cause(csv: &str) -> Option<(Effect, String, Vec<f64>)> {
    analyse_csv(csv, "referenced")
        .cause()
        .map(|s| (s.cand.effect, s.cand.column.clone(), s.fit.theta.clone()))
}

#[test]
fn a_drift_from_the_first_trial_is_named_drift() {
    for seed in 0..4 {
        let got = cause(&with_effect(seed, |t, _| 1.0 + 0.04 * (t - 1.0) / 119.0));
        let (e, column, theta) = got.unwrap_or_else(|| panic!("seed {seed}: nothing named"));
        assert_eq!(
            (e, column.as_str()),
            (Effect::Drift, "trial"),
            "seed {seed}"
        );
        // 4 % over the log, 2 % of it as the level at the mid trial; 0.5 % noise.
        assert!((theta[0] - 0.04).abs() < 0.005, "seed {seed}: {theta:?}");
        assert!((theta[1] - 0.02).abs() < 0.003, "seed {seed}: {theta:?}");
    }
}

#[test]
fn a_humidity_effect_zero_at_50_pct_is_named_moisture() {
    for seed in 0..4 {
        let got = cause(&with_effect(seed, |_, h| 1.0 + 0.004 * (h - 50.0)));
        let (e, column, theta) = got.unwrap_or_else(|| panic!("seed {seed}: nothing named"));
        assert_eq!(
            (e, column.as_str()),
            (Effect::Moisture, "humidity_pct"),
            "seed {seed}"
        );
        assert!((theta[0] - 0.004).abs() < 0.0005, "seed {seed}: {theta:?}");
    }
}
