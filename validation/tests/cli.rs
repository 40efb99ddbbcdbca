//! End-to-end tests of the `analyze` binary: JSON shape, bad-row reporting, refusal on too
//! few rows, SVG figures, and the derived paper fixtures matching their derivation.

mod common;

use common::{fixtures, run_analyze as analyze};
use std::path::PathBuf;
use validation::synth::{Hidden, generate};

#[test]
fn json_has_the_issue_shape_and_names_a_hidden_step() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("log.csv");
    std::fs::write(
        &path,
        generate(6, Hidden::Named(validation::effects::Effect::Step)).csv,
    )
    .unwrap();
    let (ok, out, err) = analyze(&[path.to_str().unwrap(), "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let keys: Vec<&str> = v.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    assert_eq!(
        keys,
        vec![
            "bad_rows",
            "baseline",
            "candidates",
            "cause",
            "heldout",
            "n",
            "warnings"
        ]
    );
    assert_eq!(v["n"], 120);
    assert_eq!(v["bad_rows"], serde_json::json!([]));
    assert_eq!(v["warnings"], serde_json::json!([]));
    assert!(v["baseline"]["rmse_g"].as_f64().unwrap() > 0.0);
    assert!(v["baseline"]["bias_g"].is_number());
    assert_eq!(v["cause"]["effect"], "step");
    assert_eq!(v["cause"]["column"], "trial");
    assert!(v["cause"]["p_value"].as_f64().unwrap() < 0.05);
    let at = &v["cause"]["params"]["at_trial"];
    assert!(at["estimate"].is_number() && at["ci95"].as_array().unwrap().len() == 2);
    let h = &v["heldout"];
    assert!(h["extended_rmse_g"].as_f64().unwrap() < h["baseline_rmse_g"].as_f64().unwrap());
    assert!(h["gain_pct"].as_f64().unwrap() > 0.0);
    // The headline is the nested estimate (session 44); the refit-only one is kept beside
    // it, with how often a fold's training part chose the step again, fold by fold.
    assert_eq!(h["estimate"], "nested", "{out}");
    assert!(h["refit_only_gain_pct"].as_f64().unwrap() > 0.0, "{out}");
    assert!(h["refit_only_extended_rmse_g"].is_number(), "{out}");
    assert_eq!(h["selection_stability"]["folds"], 6, "{out}");
    assert_eq!(h["selection_stability"]["same"], 6, "{out}");
    let folds = h["folds"].as_array().unwrap();
    assert_eq!(folds.len(), 6, "{out}");
    for f in folds {
        assert_eq!(f["chosen"]["effect"], "step", "{out}");
        assert_eq!(f["chosen"]["column"], "trial", "{out}");
        assert_eq!(f["same_as_whole"], true, "{out}");
        assert_eq!(f["rows"], 20, "{out}");
    }
    let c = &v["candidates"][0];
    assert!(c["effect"].is_string() && c["column"].is_string() && c["score"].is_number());
}

#[test]
fn bad_rows_are_reported_and_the_rest_is_analysed() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("log.csv");
    let mut text = generate(3, Hidden::None).csv;
    text.push_str("121,6,Z,28,500,800,500.0,3000,50.0,10.0,28,L3,1.00\n");
    text.push_str("122,6,A,28,500,abc,500.0,3000,50.0,10.0,28,L3,1.00\n");
    std::fs::write(&path, text).unwrap();
    let (ok, out, err) = analyze(&[path.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(out.contains("120 good rows, 2 bad rows"), "{out}");
    assert!(
        out.contains("skipped line 122: unknown class \"Z\""),
        "{out}"
    );
    assert!(
        out.contains("skipped line 123: `open_ms` = \"abc\" is not a number"),
        "{out}"
    );
    assert!(out.contains("No significant discrepancy found"), "{out}");
    // The JSON lists them too (it said only `"n": 120`, the rows left out unnamed).
    let (ok, out, err) = analyze(&[path.to_str().unwrap(), "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let bad = v["bad_rows"].as_array().expect("bad_rows");
    assert_eq!(bad.len(), 2, "{out}");
    assert_eq!(bad[0]["line"], 122);
    assert_eq!(bad[1]["problem"], "`open_ms` = \"abc\" is not a number");
}

#[test]
fn too_few_good_rows_is_a_clear_refusal() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("few.csv");
    std::fs::write(
        &path,
        "class,baffle_mm,open_ms,measured_g\nA,28,800,600\nA,28,800,601\nQ,28,800,600\nB,28,,600\n",
    )
    .unwrap();
    let (ok, _, err) = analyze(&[path.to_str().unwrap()]);
    assert!(!ok);
    assert!(
        err.contains("only 2 good rows of 4 (at least 10 are needed)"),
        "{err}"
    );
    assert!(err.contains("line 4: unknown class \"Q\""), "{err}");
    assert!(err.contains("line 5: missing value in `open_ms`"), "{err}");
    let (ok, _, err) = analyze(&["/nonexistent/log.csv"]);
    assert!(!ok && err.contains("/nonexistent/log.csv"), "{err}");
}

/// Before session 52 a log of a few good rows and no bad ones ended its refusal on a
/// dangling "bad rows:" and an empty line, and an empty file said "missing required column
/// `class`".
#[test]
fn too_few_rows_without_bad_ones_and_an_empty_file_say_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let few = dir.path().join("fewrows.csv");
    let mut text = "class,baffle_mm,open_ms,measured_g\n".to_string();
    for k in 0..5 {
        text.push_str(&format!("A,28,800,{}\n", 600 + k));
    }
    std::fs::write(&few, text).unwrap();
    let (ok, _, err) = analyze(&[few.to_str().unwrap()]);
    assert!(!ok);
    assert!(
        err.contains("only 5 good rows of 5 (at least 10 are needed); bad rows:\n  none"),
        "{err}"
    );
    assert!(!err.trim_end().ends_with("bad rows:"), "{err}");
    let empty = dir.path().join("empty.csv");
    std::fs::write(&empty, "").unwrap();
    let (ok, _, err) = analyze(&[empty.to_str().unwrap()]);
    assert!(!ok);
    assert!(
        err.contains("empty.csv: line 1: the file is empty"),
        "{err}"
    );
    assert!(!err.contains("missing required column"), "{err}");
}

#[test]
fn plots_are_written_as_svg() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("log.csv");
    std::fs::write(
        &path,
        generate(1, Hidden::Named(validation::effects::Effect::InFlight)).csv,
    )
    .unwrap();
    let plots = dir.path().join("fig");
    let (ok, out, err) = analyze(&[path.to_str().unwrap(), "--plots", plots.to_str().unwrap()]);
    assert!(ok, "{err}");
    for name in ["residuals_vs_predicted_g.svg", "predicted_vs_measured.svg"] {
        let svg = std::fs::read_to_string(plots.join(name)).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("<circle"), "{name}");
        assert!(out.contains(name));
    }
    let svg = std::fs::read_to_string(plots.join("residuals_vs_predicted_g.svg")).unwrap();
    assert!(svg.contains("before: baseline model") && svg.contains("after: extended model"));
}

#[test]
fn paper_fixtures_match_their_derivation() {
    let src = fixtures().join("paper-source");
    let read = |n: &str| std::fs::read_to_string(src.join(n)).unwrap();
    let signs = [("A", 1.0), ("B", -1.0), ("C", -1.0)];
    let d = validation::paper::discharge_log(
        &read("discharge_63deg.csv"),
        &read("sim_vs_bench.csv"),
        &signs,
    )
    .unwrap();
    assert_eq!(
        d,
        std::fs::read_to_string(fixtures().join("paper_discharge_63deg.csv")).unwrap()
    );
    let a = validation::paper::accuracy_log(
        &read("feeding_accuracy.csv"),
        &read("presets_seed.csv"),
        &validation::baseline::Model::paper(),
    )
    .unwrap();
    assert_eq!(
        a,
        std::fs::read_to_string(fixtures().join("paper_feeding_accuracy.csv")).unwrap()
    );
    // The reconstruction keeps the published summaries: 450 g group mean 451.38, SD 4.12.
    let ds = validation::read_csv_str(&a, "acc", &["A".into(), "B".into(), "C".into()]).unwrap();
    let b: Vec<f64> = ds
        .rows
        .iter()
        .filter(|r| r.class == "B")
        .map(|r| r.measured_g)
        .collect();
    assert_eq!(b.len(), 10);
    // Values are written to 0.01 g, so the mean and SD match to a few thousandths.
    assert!((validation::stats::mean(&b) - 451.38).abs() < 0.005);
    assert!((validation::stats::sd(&b) - 4.12).abs() < 0.005);
}

#[test]
fn paper_logs_run_end_to_end() {
    for name in ["paper_discharge_63deg.csv", "paper_feeding_accuracy.csv"] {
        let p = fixtures().join(name);
        let (ok, out, err) = analyze(&[p.to_str().unwrap(), "--json"]);
        assert!(ok, "{name}: {err}");
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        assert!(v["n"].as_u64().unwrap() >= 24, "{name}");
    }
}

/// The rows of `classes` of the paper's Table 3 (its 12 kg discharges) as a bench log
/// without `predicted_g`, so that the baseline comes from the rate table given to `--rates`.
fn table3_of_classes(dir: &std::path::Path, classes: &[&str]) -> PathBuf {
    let path = dir.join("table3.csv");
    let src = std::fs::read_to_string(fixtures().join("paper_discharge_63deg.csv")).unwrap();
    let header: Vec<&str> = src.lines().next().unwrap().split(',').collect();
    let drop = header.iter().position(|h| *h == "predicted_g").unwrap();
    let class = header.iter().position(|h| *h == "class").unwrap();
    let csv: String = src
        .lines()
        .enumerate()
        .filter(|(i, l)| *i == 0 || classes.contains(&l.split(',').nth(class).unwrap_or("")))
        .map(|(_, l)| {
            let f: Vec<&str> = l.split(',').collect();
            let kept: Vec<&str> = f
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != drop)
                .map(|(_, s)| *s)
                .collect();
            kept.join(",") + "\n"
        })
        .collect();
    std::fs::write(&path, csv).unwrap();
    path
}

/// `analyze` on Table 3 (`table3_of_classes`, every class) with `rates` as the model and `extra`
/// flags after it; asserts that it succeeded and returns its stdout.
fn table3_against(rates: &std::path::Path, extra: &[&str]) -> String {
    table3_of_classes_against(&["A", "B", "C"], rates, extra)
}

/// `table3_against` on the rows of `classes` only.
fn table3_of_classes_against(classes: &[&str], rates: &std::path::Path, extra: &[&str]) -> String {
    let dir = tempfile::tempdir().unwrap();
    let path = table3_of_classes(dir.path(), classes);
    let mut args = vec![path.to_str().unwrap(), "--rates", rates.to_str().unwrap()];
    args.extend_from_slice(extra);
    let (ok, out, err) = analyze(&args);
    assert!(ok, "{err}");
    out
}

/// `table3_against` with `--json`: the report parsed, and its text for assertion messages.
fn table3_json_against(rates: &std::path::Path) -> (serde_json::Value, String) {
    let json = table3_against(rates, &["--json"]);
    let v = serde_json::from_str(&json).unwrap_or_else(|e| panic!("{e}: {json}"));
    (v, json)
}

/// The mean relative residual (%, bench − table) of one class and baffle height in the
/// report's "bias by class and baffle height" table.
fn condition_bias_pct(report: &str, class: &str, mm: &str) -> f64 {
    let line = report
        .lines()
        .find(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            f.len() >= 5 && f[0] == class && f[1] == mm
        })
        .unwrap_or_else(|| panic!("no bias line for {class} {mm} in {report}"));
    line.split_whitespace().nth(4).unwrap().parse().unwrap()
}

#[test]
fn the_walled_layered_table_against_table_3_is_wrong_but_not_one_factor() {
    // The engine's B and C entries in the paper's own trough, the 500 mm between steel end
    // walls, with the layered fill (fixture, session 34): B 26 stalls and runs 19 % below
    // the paper where the other four run 41-52 % above it (docs/dem.md). So the bench passes
    // more than the table predicts at B 26 and less everywhere else: no one factor fits,
    // and the report must say that the table is wrong (the screening flags the predicted
    // mass) without naming a cause, not that it found nothing.
    let table = fixtures().join("rates-dem-walled-layered.toml");
    let out = table3_against(&table, &[]);
    let bias = |class: &str, mm: &str| condition_bias_pct(&out, class, mm);
    assert!(bias("B", "26.0") > 10.0, "{out}");
    for (c, mm) in [("B", "28.0"), ("B", "30.0"), ("C", "30.0"), ("C", "32.0")] {
        assert!(bias(c, mm) < -20.0, "{c} {mm}: {out}");
    }
    assert!(out.contains("Flagged but not explained"), "{out}");
    assert!(!out.contains("No significant discrepancy"), "{out}");
    // Every column is one value per condition (the log's `session`), so the predicted mass
    // is tested on the five conditions' means (t = -25, Holm p = 0.0008). Before session 43
    // its distance correlation ran on the 15 rows, each condition's three reconstructed
    // runs counted as independent feeds (Holm p = 0.006), and flagged `baffle_mm`,
    // `open_ms` and `session` beside it (Holm p 0.010-0.012), which five means do not bear
    // out (0.38-0.52).
    let verdict = &out[out.find("Verdict").unwrap()..];
    assert!(verdict.contains("`predicted_g` (t_sessions"), "{verdict}");
    assert!(!verdict.contains("`open_ms`"), "{verdict}");
    let (v, json) = table3_json_against(&table);
    assert!(v["cause"].is_null(), "{json}");
}

#[test]
fn the_cohesive_wall_table_against_table_3_has_the_level_but_not_the_shape() {
    // The representative case with a pellet-steel surface energy of 0.04 J/m2 (fixture,
    // session 36): B 26 clogs in two seeds of three, so its three bench rows are skipped
    // (the model predicts no flow: a miss the analysis cannot score), and the other four
    // entries lie 7-17 % about the paper in both directions, B 28 and C 30 below it, B 30
    // and C 32 above (docs/dem.md). So no one factor is named, the screening flags the
    // dependence on the opening time and the predicted mass (a rise with the opening
    // steeper than the bench's), and the baseline's error is far below the shipped
    // table's 6311 g per 12 kg.
    let table = fixtures().join("rates-dem-wall-cohesion-0.04.toml");
    let out = table3_against(&table, &[]);
    assert_eq!(
        out.matches("the model predicts no flow for class B at 26 mm")
            .count(),
        3,
        "{out}"
    );
    let bias = |class: &str, mm: &str| condition_bias_pct(&out, class, mm);
    for (c, mm) in [("B", "28.0"), ("C", "30.0")] {
        assert!(bias(c, mm) > 10.0, "{c} {mm}: {out}");
    }
    assert!(bias("B", "30.0") < -10.0, "{out}");
    assert!(bias("C", "32.0") < 0.0, "{out}");
    assert!(out.contains("Flagged but not explained"), "{out}");
    // Four conditions, tested on their means (session 43): the predicted mass (t = -13.1,
    // Holm p = 0.035); the opening time's slope (raw p = 0.031) does not pass Holm over four
    // means. Before, distance correlation on the 12 rows flagged both at Holm p = 0.006.
    let verdict = &out[out.find("Verdict").unwrap()..];
    assert!(verdict.contains("`predicted_g` (t_sessions"), "{verdict}");
    let (v, json) = table3_json_against(&table);
    assert_eq!(v["n"], 12, "{json}");
    assert!(v["cause"].is_null(), "{json}");
    let rmse = v["baseline"]["rmse_g"].as_f64().unwrap();
    assert!(rmse < 2000.0, "{rmse}");
}

#[test]
fn the_cohesive_walled_trough_against_table_3_rises_too_steeply_with_the_opening() {
    // The same 0.04 J/m2 pellet-steel surface energy in the paper's whole 500 mm trough
    // between steel end walls (fixture, sessions 37-38): every B and C entry flows, so all 15
    // bench rows are scored. B 30 is within 1 % of the paper and B 28 and C 32 within 12 %,
    // but B 26 runs 45 % and C 30 27 % below it (docs/dem.md): the table rises more steeply
    // with the opening than the bench. So the analysis names no one factor; its verdict is a
    // dependence on the opening time that no physical effect of the library explains. Its
    // baseline error lies between the periodic case's (1640 g) and the shipped table's (6311 g).
    //
    // Session 43: the five conditions are five units, not fifteen feeds. On their means the
    // opening time's dependence does not pass Holm (t = 3.43, raw p = 0.042, Holm 0.21), so
    // the generic dependence on `open_ms` that was named before (from distance correlation
    // on the 15 rows, the three reconstructed runs of a condition counted as independent)
    // is no longer a candidate. The predicted mass's is (t = -9.1, Holm p = 0.017): the
    // relative excess falls as the predicted mass grows, which the library's nearest form is
    // a fixed extra mass per discharge, `in_flight`, 2.7 kg per 12 kg. Its refit-only
    // held-out gain is 0.5 %: the same finding, that the table rises too steeply, in a form
    // that hardly predicts a condition it was not fitted on; no one factor either way.
    //
    // Session 44: rerun on the rows of four conditions, the analysis names nothing in any of
    // the five folds (the predicted mass's slope over four means does not pass Holm), so
    // the nested held-out gain, the headline since, is 0: the verdict of the whole log is
    // not one its parts reproduce, and the report says so (selection stability 0 of 5).
    let table = fixtures().join("rates-dem-walled-wall-cohesion-0.04.toml");
    let out = table3_against(&table, &[]);
    assert!(
        !out.contains("the model predicts no flow for class B"),
        "{out}"
    );
    let bias = |class: &str, mm: &str| condition_bias_pct(&out, class, mm);
    // Bench above the table by more than the 6 % noise floor at the small openings ...
    assert!(bias("B", "26.0") > 50.0, "{out}");
    assert!(bias("C", "30.0") > 20.0, "{out}");
    // ... and within it at B's largest.
    assert!(bias("B", "30.0").abs() < 6.0, "{out}");
    let (v, json) = table3_json_against(&table);
    assert_eq!(v["n"], 15, "{json}");
    assert_eq!(v["cause"]["effect"], "in_flight", "{json}");
    assert_eq!(v["cause"]["column"], "predicted_g", "{json}");
    let refit = v["heldout"]["refit_only_gain_pct"].as_f64().unwrap();
    assert!(refit > 0.0 && refit < 5.0, "{json}");
    let gain = v["heldout"]["gain_pct"].as_f64().unwrap();
    assert!(gain.abs() < 1e-9, "{json}");
    assert_eq!(v["heldout"]["selection_stability"]["same"], 0, "{json}");
    assert_eq!(v["heldout"]["selection_stability"]["folds"], 5, "{json}");
    let rmse = v["baseline"]["rmse_g"].as_f64().unwrap();
    assert!((2000.0..3500.0).contains(&rmse), "{rmse}");
}

#[test]
fn the_walled_trough_at_0_03_fits_the_middle_entries_but_not_the_ends() {
    // The whole walled 500 mm trough with 0.03 J/m2 on the pellet-steel contacts (fixture,
    // sessions 38-39): B 28, B 30 and C 30 land within 7 % of the paper, but B 26 runs 32 %
    // below it and C 32 20 % above (docs/dem.md). A table right in the middle and wrong at
    // both ends in opposite directions is neither a level nor one of the library's effects:
    // the analysis must score all 15 rows, flag the dependence on the opening without
    // naming a cause, and its baseline error must lie below the same trough's at 0.04
    // (2666 g per 12 kg) but far above the noise floor (5 % of 12 kg is 600 g).
    let table = fixtures().join("rates-dem-walled-wall-cohesion-0.03.toml");
    let out = table3_against(&table, &[]);
    let bias = |class: &str, mm: &str| condition_bias_pct(&out, class, mm);
    // Within the 10 % the issue asks per entry (the bias is bench - table over Table 3's
    // runs, relative to the table's mass, so a table below the paper reads positive) ...
    for (c, mm) in [("B", "28.0"), ("B", "30.0"), ("C", "30.0")] {
        assert!(bias(c, mm).abs() < 10.0, "{c} {mm}: {out}");
    }
    // ... and outside it at both ends, in opposite directions.
    assert!(bias("B", "26.0") > 20.0, "{out}");
    assert!(bias("C", "32.0") < -10.0, "{out}");
    assert!(out.contains("Flagged but not explained"), "{out}");
    let (v, json) = table3_json_against(&table);
    assert_eq!(v["n"], 15, "{json}");
    assert!(v["cause"].is_null(), "{json}");
    let rmse = v["baseline"]["rmse_g"].as_f64().unwrap();
    assert!((1200.0..2666.0).contains(&rmse), "{rmse}");
}

#[test]
fn the_dem_table_against_the_papers_table_3_is_one_rate_level_too_fast_on_b_and_c() {
    // The paper's Table 3 as the bench (its 12 kg discharges, each over the window the rate
    // implies) and the engine's shipped table, config/rates-dem.toml (engine revision 2,
    // sessions 42-43), as the model: the prediction of the feed that the DEM table would
    // make. docs/dem.md records B and C's five flowing entries at +28 to +58 % of the paper,
    // class A clogged at 26 and 28 mm and trickling at 30 mm (74 g/s, one seed of three
    // clogged, against the paper's 785). On the whole table no one factor fits (A 30 is an
    // order of magnitude slow where B and C are fast): the report must say the table is
    // wrong, by its predicted mass, without naming a cause.
    let table = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config/rates-dem.toml");
    let out = table3_against(&table, &[]);
    let bias = |class: &str, mm: &str| condition_bias_pct(&out, class, mm);
    assert!(bias("A", "30.0") > 500.0, "{out}");
    for (c, mm) in [
        ("B", "26.0"),
        ("B", "28.0"),
        ("B", "30.0"),
        ("C", "30.0"),
        ("C", "32.0"),
    ] {
        // +28 to +58 % fast is a bench 22 to 37 % below the table (the analysis's window
        // includes the strokes); 3 % noise around that.
        assert!((-45.0..-15.0).contains(&bias(c, mm)), "{c} {mm}: {out}");
    }
    let (v, json) = table3_json_against(&table);
    assert_eq!(
        v["n"], 18,
        "A 30 and B and C's five, three runs each: {json}"
    );
    assert!(v["cause"].is_null(), "{json}");
    // On B and C alone the fault is of the table's level, not of its shape: one factor for
    // every entry, well below 1, rather than a dependence on a column.
    let bc = table3_of_classes_against(&["B", "C"], &table, &["--json"]);
    let v: serde_json::Value = serde_json::from_str(&bc).unwrap();
    assert_eq!(
        v["n"], 15,
        "B and C's five flowing entries, three runs each"
    );
    assert_eq!(v["cause"]["effect"], "rate_level", "{bc}");
    let s = &v["cause"]["params"]["scale"];
    let (est, hi) = (
        s["estimate"].as_f64().unwrap(),
        s["ci95"][1].as_f64().unwrap(),
    );
    // +28 % at the least on every entry is a scale of 1/1.28 − 1 = −0.22 or lower; the
    // entries' mean, about +41 %, is −0.29.
    assert!(est < -0.25 && hi < -0.2, "scale {est}, CI upper {hi}");
    assert!(v["heldout"]["gain_pct"].as_f64().unwrap() > 50.0, "{bc}");
    // Every fold's training part (four conditions) names the one factor again.
    assert_eq!(v["heldout"]["selection_stability"]["same"], 5, "{bc}");
}

/// One `n/a` in `vibration_mm_s` of a log whose residuals depend on it, and an identifier
/// column. Before session 43 the `n/a` made the column text, the screening dropped it as
/// a text column with about as many values as rows, and the report said "No significant
/// discrepancy found" without naming it; the identifier was dropped without a word too.
#[test]
fn one_bad_cell_is_a_bad_row_and_every_column_left_out_is_named() {
    let log = generate(2000, Hidden::Unnamed).csv;
    let mut lines = log.lines();
    let header = lines.next().unwrap();
    let v = header
        .split(',')
        .position(|h| h == "vibration_mm_s")
        .unwrap();
    let mut text = format!("{header},ear_tag\n");
    for (i, l) in lines.enumerate() {
        let mut f: Vec<String> = l.split(',').map(String::from).collect();
        if i == 48 {
            f[v] = "n/a".into();
        }
        text.push_str(&format!("{},tag{i:03}\n", f.join(",")));
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("un_na.csv");
    std::fs::write(&path, text).unwrap();
    let (ok, out, err) = analyze(&[path.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(out.contains("119 good rows, 1 bad rows"), "{out}");
    assert!(
        out.contains("skipped line 50: `vibration_mm_s` = \"n/a\" is not a number"),
        "{out}"
    );
    assert!(
        out.contains("Cause: an unexplained dependence on `vibration_mm_s`"),
        "{out}"
    );
    assert!(out.contains("Columns not tested or not fitted:"), "{out}");
    assert!(
        out.contains("`ear_tag`: text with 119 distinct values in 119 rows"),
        "{out}"
    );
    // The held-out gain says what it is: the nested estimate first, with how often the
    // folds chose the same cause, and the refit-only one labelled as optimistic.
    let held = &out[out.find("Held-out error").unwrap()..];
    assert!(held.contains("\n  nested: baseline"), "{held}");
    assert!(
        held.contains(
            "folds chose what the whole log did (an unexplained dependence on `vibration_mm_s`)"
        ),
        "{held}"
    );
    assert!(held.contains("so this figure is optimistic"), "{held}");
}

/// `log` with `k` columns of uniform noise appended (and without `session` when `drop` is
/// set).
fn with_noise_columns(log: &str, k: usize, drop_session: bool) -> String {
    use rand::{Rng, SeedableRng};
    let mut rng = rand::rngs::StdRng::seed_from_u64(44);
    let mut lines = log.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let s = header.iter().position(|h| *h == "session").unwrap();
    let keep = |f: &[&str]| -> Vec<String> {
        f.iter()
            .enumerate()
            .filter(|(i, _)| !(drop_session && *i == s))
            .map(|(_, x)| x.to_string())
            .collect()
    };
    let mut h = keep(&header);
    h.extend((0..k).map(|j| format!("x{j}")));
    let mut out = h.join(",") + "\n";
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        let mut row = keep(&f);
        row.extend((0..k).map(|_| format!("{:.4}", rng.random_range(0.0..1.0))));
        out.push_str(&(row.join(",") + "\n"));
    }
    out
}

/// A step of 4.8 % at trial 28 among 40 columns of noise. Before session 43 every
/// permutation test drew at most 999 permutations, so its p-value was at least 0.001, and
/// Holm over the 55-56 tests put the step's trial tests at 0.054-0.055, above the gate: the
/// verdict named an `unexplained` dependence on `lot` (its lots split the sessions before
/// and after the step) with or without the `session` column. The permutation count now
/// follows the number of tests.
#[test]
fn a_step_among_forty_noise_columns_is_still_found() {
    let log = generate(6, Hidden::Named(validation::effects::Effect::Step)).csv;
    let dir = tempfile::tempdir().unwrap();
    for drop_session in [false, true] {
        let path = dir.path().join(format!("wide_{drop_session}.csv"));
        std::fs::write(&path, with_noise_columns(&log, 40, drop_session)).unwrap();
        let (ok, out, err) = analyze(&[path.to_str().unwrap()]);
        assert!(ok, "{err}");
        let m: usize = out
            .split("Holm-corrected over ")
            .nth(1)
            .and_then(|r| r.split_whitespace().next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("{out}"));
        assert!(m >= 55, "{m} tests");
        assert!(
            out.contains("Cause: step (column `trial`)"),
            "session dropped: {drop_session}\n{out}"
        );
        assert!(!out.contains("RESOLUTION LIMIT"), "{out}");
        let perms: usize = out
            .split("up to ")
            .nth(1)
            .and_then(|r| r.split_whitespace().next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("{out}"));
        assert!(perms >= 5000, "{perms}");
    }
}
