//! The accuracy statistics against independent references: scipy on a synthetic trial and
//! on the seed's Table 10 summaries (ledger/fixtures/reference.py → reference.json), and
//! printed upper 5 % points of the studentized range.

use ledger::FeedRow;
use ledger::report::{self, GroupBy};
use ledger::stats::studentized_range_cdf;
use serde_json::Value;
use std::path::PathBuf;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

fn reference() -> Value {
    let s = std::fs::read_to_string(fixtures().join("reference.json")).unwrap();
    serde_json::from_str(&s).unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// |a − b| ≤ tol · max(1, |b|).
fn close(a: f64, b: f64, tol: f64, what: &str) {
    assert!(
        (a - b).abs() <= tol * b.abs().max(1.0),
        "{what}: {a} vs scipy {b}"
    );
}

fn raw_rows() -> Vec<FeedRow> {
    let mut rdr = csv::Reader::from_path(fixtures().join("accuracy_raw.csv")).unwrap();
    rdr.records()
        .enumerate()
        .map(|(i, r)| {
            let r = r.unwrap();
            let target: f64 = r[1].parse().unwrap();
            FeedRow {
                feed_id: i as u64 + 1,
                tag: r[0].parse().unwrap(),
                animal: String::new(),
                profile: String::new(),
                pellet_class: String::new(),
                baffle_mm: 28.0,
                target_g: target,
                predicted_g: target,
                hold_ms: 0.0,
                intent_wall_ms: 0,
                outcome: Some("completed".into()),
                actual_hold_ms: Some(0.0),
                estimated_g: Some(target),
                measured_g: Some(r[2].parse().unwrap()),
                closed_wall_ms: Some(0),
                recovered: false,
                recorded_intent_wall_ms: None,
                recorded_closed_wall_ms: None,
                estimate_basis: None,
                unread_ms: None,
                feeding_day: None,
            }
        })
        .collect()
}

// Tolerances: t, F and the summaries are closed-form, so they agree to rounding (1e-9
// relative). t and F p-values come from different incomplete-beta implementations (statrs,
// scipy/cephes), both good to ~1e-12; 1e-9 leaves margin. The studentized range is a double
// integral evaluated by quadrature in both libraries (solow-stats: Gauss-Legendre; scipy:
// adaptive); 1e-6 absolute is far below what a p-value report shows (4 decimals).
const CLOSED: f64 = 1e-9;
const SRANGE: f64 = 1e-6;

#[test]
fn raw_trial_matches_scipy() {
    let refj = reference();
    let raw = &refj["raw"];
    let mut rows = raw_rows();
    // Feeds that are not completed or have no measurement are left out of the report.
    let mut extra = rows[0].clone();
    extra.feed_id = 999;
    extra.outcome = Some("aborted".into());
    extra.measured_g = Some(1.0);
    rows.push(extra);
    let mut unmeasured = rows[0].clone();
    unmeasured.feed_id = 1000;
    unmeasured.measured_g = None;
    rows.push(unmeasured);
    let r = report::accuracy(&rows, GroupBy::Tag);
    let groups = raw["groups"].as_array().unwrap();
    assert_eq!(r.groups.len(), groups.len());
    for (g, want) in r.groups.iter().zip(groups) {
        assert_eq!(g.label, want["label"].as_str().unwrap());
        assert_eq!(g.mass_g.n as u64, want["n"].as_u64().unwrap());
        close(g.mass_g.mean, f(&want["mean_g"]), CLOSED, "mean");
        close(g.mass_g.sd, f(&want["sd_g"]), CLOSED, "sd");
        close(
            g.error_pct.mean,
            f(&want["error_pct_mean"]),
            CLOSED,
            "G mean",
        );
        close(g.error_pct.sd, f(&want["error_pct_sd"]), CLOSED, "G sd");
        let t = g.t_test.unwrap();
        close(t.t, f(&want["t"]), CLOSED, "t");
        close(t.p, f(&want["p"]), CLOSED, "p(t)");
    }
    let a = r.anova.unwrap();
    close(a.f, f(&raw["anova"]["f"]), CLOSED, "F");
    close(a.p, f(&raw["anova"]["p"]), CLOSED, "p(F)");
    let pairs = raw["tukey"].as_array().unwrap();
    assert_eq!(r.tukey.len(), pairs.len());
    for (t, want) in r.tukey.iter().zip(pairs) {
        assert_eq!(t.pair.i as u64, want["i"].as_u64().unwrap());
        assert_eq!(t.pair.j as u64, want["j"].as_u64().unwrap());
        close(t.pair.diff, f(&want["diff"]), CLOSED, "Tukey diff");
        assert!(
            (t.pair.p - f(&want["p"])).abs() < SRANGE,
            "Tukey p {} vs {}",
            t.pair.p,
            want["p"]
        );
    }
    // Grouping by target gives the same three groups here (one target per tag).
    let by_target = report::accuracy(&rows, GroupBy::Target);
    assert_eq!(by_target.groups.len(), 3);
    assert_eq!(by_target.groups[0].label, "300 g");
}

#[test]
fn table10_recomputed_matches_scipy_and_not_the_printed_t() {
    let refj = reference();
    let t10 = &refj["table10"];
    let fixture = fixtures().join("feeding_accuracy.csv");
    // The fixture is a copy of the shared data file; keep them identical where both exist.
    let shared =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/feeding_accuracy.csv");
    if let Ok(s) = std::fs::read(&shared) {
        assert_eq!(
            s,
            std::fs::read(&fixture).unwrap(),
            "fixture copy differs from {}",
            shared.display()
        );
    }
    let r = report::accuracy_from_summary_csv(&fixture).unwrap();
    let groups = t10["groups"].as_array().unwrap();
    for (g, want) in r.groups.iter().zip(groups) {
        let t = g.t_test.unwrap();
        close(t.t, f(&want["t"]), CLOSED, "t");
        close(t.p, f(&want["p"]), CLOSED, "p");
        // The paper's t does not follow from its own mean and SD (READING.md).
        assert!(
            (t.t - g.printed_t.unwrap()).abs() > 0.2,
            "{}: t {} vs printed {:?}",
            g.label,
            t.t,
            g.printed_t
        );
    }
    // READING.md's recomputed values.
    let ts: Vec<f64> = r
        .groups
        .iter()
        .map(|g| (g.t_test.unwrap().t * 100.0).round() / 100.0)
        .collect();
    assert_eq!(ts, [2.94, 1.06, 0.76]);
    let a = r.anova.unwrap();
    close(a.f, f(&t10["anova"]["f"]), CLOSED, "F");
    close(a.p, f(&t10["anova"]["p"]), CLOSED, "p(F)");
    assert_eq!((a.df_between, a.df_within), (2.0, 27.0));
    for (t, want) in r.tukey.iter().zip(t10["tukey"].as_array().unwrap()) {
        close(t.pair.q, f(&want["q"]), CLOSED, "q");
        assert!(
            (t.pair.p - f(&want["p"])).abs() < SRANGE,
            "Tukey p {} vs {}",
            t.pair.p,
            want["p"]
        );
    }
}

#[test]
fn studentized_range_matches_scipy_on_a_grid() {
    let mut worst = 0.0f64;
    for row in reference()["studentized_range"].as_array().unwrap() {
        let (q, k, df) = (f(&row["q"]), f(&row["k"]), f(&row["df"]));
        let c = studentized_range_cdf(q, k, df);
        assert!(
            (c - f(&row["cdf"])).abs() < SRANGE,
            "q={q} k={k} df={df}: {c} vs {}",
            row["cdf"]
        );
        worst = worst.max((c - f(&row["cdf"])).abs());
    }
    eprintln!("studentized range: largest |CDF - scipy| on the grid = {worst:.2e}");
}

#[test]
fn studentized_range_reproduces_printed_upper_5_percent_points() {
    // Upper 5 % points q(0.05; k, df) as printed in the standard tables (Pearson & Hartley,
    // Biometrika Tables for Statisticians, vol. 1, table 29), to 3 decimals. Rounding q by
    // 5e-4 moves the CDF by at most 5e-4 × density (< 0.3 here), hence 2e-4.
    for (q, k, df) in [
        (3.151, 2.0, 10.0),
        (3.877, 3.0, 10.0),
        (3.958, 4.0, 20.0),
        (3.486, 3.0, 30.0),
        (2.772, 2.0, f64::INFINITY),
        (3.314, 3.0, f64::INFINITY),
        (3.858, 5.0, f64::INFINITY),
    ] {
        let c = studentized_range_cdf(q, k, df);
        assert!((c - 0.95).abs() < 2e-4, "q={q} k={k} df={df}: cdf {c}");
    }
}
