//! What `analyze` refuses to name a cause on: logs with a column in the wrong unit, rows
//! without spread, fits pressed against their parameter's bound, a log column that shares a
//! name with the analysis' own test, rows outside the rate table, a `predicted_g` that is no
//! mass, rate tables with values they may not hold, and servo limits under which a stroke
//! would take minutes. The logs are the reviewer's probes (review-research/csv, cfg, lv),
//! generated here from the synthetic generator and the paper fixtures.

mod common;

use common::{fixtures, run_analyze as bin, write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use validation::analysis::{AnalysisOptions, analyze};
use validation::baseline::Model;
use validation::effects::Effect;
use validation::synth::{Hidden, generate};

/// `csv` with the column `name` rewritten cell by cell.
fn map_column(csv: &str, name: &str, f: impl Fn(&str) -> String) -> String {
    let mut lines = csv.lines();
    let header = lines.next().unwrap();
    let k = header.split(',').position(|h| h == name).unwrap();
    let mut out = format!("{header}\n");
    for l in lines {
        let mut cells: Vec<String> = l.split(',').map(str::to_string).collect();
        cells[k] = f(&cells[k]);
        out.push_str(&cells.join(","));
        out.push('\n');
    }
    out
}

fn scaled(x: &str, k: f64) -> String {
    format!("{}", x.parse::<f64>().unwrap() * k)
}

#[test]
fn measured_g_in_kilograms_is_a_unit_mistake_not_a_rate_level() {
    // review-research/csv/kg.csv: a null log with measured_g / 1000. Before: "Cause:
    // rate_level, p = 2.4e-30, scale = -0.90000 (CI -0.91797 .. -0.88203)", past its bound.
    let dir = tempfile::tempdir().unwrap();
    let kg = map_column(&generate(3, Hidden::None).csv, "measured_g", |x| {
        scaled(x, 1e-3)
    });
    let (ok, out, err) = bin(&[&write(dir.path(), "kg.csv", &kg)]);
    assert!(!ok, "{out}");
    assert!(
        err.contains("`measured_g`") && err.contains("looks like kilograms"),
        "{err}"
    );
    assert!(err.contains("0.00100 times"), "{err}");
    // All zero (review-research/csv/zeros.csv).
    let zeros = map_column(&generate(3, Hidden::None).csv, "measured_g", |_| "0".into());
    let (ok, _, err) = bin(&[&write(dir.path(), "zeros.csv", &zeros)]);
    assert!(!ok && err.contains("`measured_g` is 0"), "{err}");
}

#[test]
fn open_ms_in_seconds_is_a_unit_mistake_not_a_dead_time() {
    // review-research/csv/seconds.csv: before, "dead_time, tau_s = 0.50000 (CI 0.38443 ..
    // 0.61557)", on its bound with the interval past it.
    let dir = tempfile::tempdir().unwrap();
    let s = map_column(&generate(3, Hidden::None).csv, "open_ms", |x| {
        scaled(x, 1e-3)
    });
    let (ok, out, err) = bin(&[&write(dir.path(), "s.csv", &s)]);
    assert!(!ok, "{out}");
    assert!(
        err.contains("`open_ms`") && err.contains("every hold is below 20 ms"),
        "{err}"
    );
    assert!(err.contains("looks like seconds"), "{err}");
    // The paper's Table 3 in seconds: 15.3-22.8 "ms", not all below 20 ms, but the median
    // is a tenth of the 190 ms stroke.
    let t3 = std::fs::read_to_string(fixtures().join("paper_discharge_63deg.csv")).unwrap();
    let t3 = map_column(&t3, "open_ms", |x| scaled(x, 1e-3));
    let (ok, out, err) = bin(&[&write(dir.path(), "t3.csv", &t3)]);
    assert!(!ok, "{out}");
    assert!(
        err.contains("the median hold") && err.contains("looks like seconds"),
        "{err}"
    );
}

#[test]
fn a_best_fit_on_its_parameter_bound_names_no_cause() {
    // A null log whose every feed ran 0.8 s longer than its hold: measured/predicted about
    // 1.6, so it passes the unit screen, but the fits want more than their bounds allow
    // (dead_time's 0.5 s, the generic dependence's slopes). Before: "Cause: an unexplained
    // dependence on `open_ms`" with its slope at -1, its bound.
    let table = rates::RateTable::paper();
    let log = generate(4, Hidden::None).csv;
    let mut lines = log.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let (c, h, m) = (col("class"), col("baffle_mm"), col("measured_g"));
    let mut text = header.join(",") + "\n";
    for l in lines {
        let mut f: Vec<String> = l.split(',').map(str::to_string).collect();
        let rate = table
            .curve(&f[c], 63.0)
            .unwrap()
            .rate_g_per_s(f[h].parse().unwrap());
        f[m] = format!("{:.1}", f[m].parse::<f64>().unwrap() + rate * 0.8);
        text.push_str(&(f.join(",") + "\n"));
    }
    let model = Model::paper();
    let ds = validation::read_csv_str(&text, "late", &model.classes()).unwrap();
    let a = analyze(ds, &AnalysisOptions::default()).unwrap();
    assert!(
        a.cause().is_none(),
        "{}",
        validation::report::text_report(&a)
    );
    let refused = &a.candidates[a.refused.expect("a refused choice")];
    assert!(
        matches!(
            refused.refusal,
            Some(validation::analysis::Refusal::AtBound { .. })
        ),
        "{refused:?}"
    );
    let text = validation::report::text_report(&a);
    assert!(
        text.contains("No cause named") && text.contains("hit the bound of its parameter"),
        "{text}"
    );
    // Every interval of every candidate lies within its parameter's bounds.
    for s in &a.candidates {
        for (p, (lo, hi)) in s.cand.params.iter().zip(&s.fit.ci) {
            assert!(
                *lo >= p.lo && *hi <= p.hi,
                "{} {}: [{lo}, {hi}]",
                s.cand.effect.name(),
                p.name
            );
        }
    }
}

#[test]
fn identical_rows_are_refused_for_want_of_spread() {
    // review-research/csv/ident_min.csv and identical.csv: before, "t inf p 0" and a named
    // rate_level with an interval of zero width.
    let dir = tempfile::tempdir().unwrap();
    let min = "class,baffle_mm,open_ms,measured_g\n".to_string() + &"A,28,800,600\n".repeat(20);
    let full_row = generate(3, Hidden::None)
        .csv
        .lines()
        .nth(1)
        .unwrap()
        .to_string()
        + "\n";
    let header = generate(3, Hidden::None)
        .csv
        .lines()
        .next()
        .unwrap()
        .to_string()
        + "\n";
    let full = header + &full_row.repeat(20);
    for (name, text) in [("min.csv", min), ("full.csv", full)] {
        let (ok, out, err) = bin(&[&write(dir.path(), name, &text)]);
        assert!(!ok, "{name}: {out}");
        assert!(
            err.contains("no spread in measured/predicted: identical rows"),
            "{name}: {err}"
        );
        assert!(!out.contains("Cause"), "{out}");
    }
}

#[test]
fn a_log_column_named_level_or_approach_keeps_its_own_p_value() {
    // review-research/lv/f1.csv: a hidden fill-head effect whose fill column is named
    // `level`. Before, the level test and the column shared one name, so rate_level's gate
    // took the column's distance-correlation p-value (0.016) for the level test's (0.156),
    // and the column's generic dependence the level test's when that was smaller.
    let csv = generate(1, Hidden::Named(Effect::FillHead))
        .csv
        .replacen("fill_g", "level", 1);
    let model = Model::paper();
    let ds = validation::read_csv_str(&csv, "f1", &model.classes()).unwrap();
    let a = analyze(ds, &AnalysisOptions::default()).unwrap();
    assert_eq!(a.derived.level, "level (derived)");
    let level_test = a.tests.iter().find(|t| t.test == "t_clusters").unwrap();
    assert_eq!(level_test.column, "level (derived)");
    let column_p = a
        .tests
        .iter()
        .filter(|t| t.column == "level")
        .map(|t| t.p_adjusted)
        .fold(1.0, f64::min);
    // The two differ, so a mix-up would show.
    assert!(
        column_p < level_test.p_adjusted,
        "{column_p} vs {level_test:?}"
    );
    let gate = |e: Effect, col: &str| {
        a.candidates
            .iter()
            .find(|s| s.cand.effect == e && s.cand.column == col)
            .map(|s| s.gate_p)
            .unwrap()
    };
    assert_eq!(
        gate(Effect::RateLevel, "predicted_g"),
        level_test.p_adjusted
    );
    assert_eq!(gate(Effect::Unexplained, "level"), column_p);
    // A text column `approach` beside `prev_baffle_mm`: two variables, two names.
    let csv = generate(2, Hidden::None).csv;
    let mut lines = csv.lines();
    let mut text = lines.next().unwrap().to_string() + ",approach\n";
    for (i, l) in lines.enumerate() {
        text.push_str(&format!("{l},{}\n", ["left", "right"][i % 2]));
    }
    let ds = validation::read_csv_str(&text, "ap", &model.classes()).unwrap();
    let a = analyze(ds, &AnalysisOptions::default()).unwrap();
    let names: Vec<&str> = a.vars.iter().map(|v| v.name.as_str()).collect();
    assert!(
        names.contains(&"approach") && names.contains(&"approach (derived)"),
        "{names:?}"
    );
    assert_eq!(a.derived.approach, "approach (derived)");
    let backlash = a
        .candidates
        .iter()
        .find(|s| s.cand.effect == Effect::Backlash)
        .unwrap();
    let derived_p = a
        .tests
        .iter()
        .filter(|t| t.column == "approach (derived)" || t.column == "prev_baffle_mm")
        .map(|t| t.p_adjusted)
        .fold(1.0, f64::min);
    assert_eq!(backlash.gate_p, derived_p);
}

#[test]
fn rows_outside_the_tables_openings_are_skipped_with_their_line() {
    // review-research/csv/bigbaffle.csv: A at 60 mm and C at 120 mm on the paper's table
    // (A 26-30, C 30-32 mm), where the rate would be the last two points' line continued.
    let dir = tempfile::tempdir().unwrap();
    let mut text = generate(3, Hidden::None).csv;
    let n = text.lines().count();
    text.push_str("121,6,A,38,500,800,900.0,3000,50.0,10.0,28,L3,1.00\n");
    let (ok, out, err) = bin(&[&write(dir.path(), "big.csv", &text)]);
    assert!(ok, "{err}");
    assert!(
        out.contains(&format!(
            "skipped line {}: `baffle_mm` = 38 is outside the rate table's openings for class A \
             at 63 deg (26 to 30 mm)",
            n + 1
        )),
        "{out}"
    );
}

#[test]
fn a_predicted_g_of_zero_is_the_columns_fault_with_its_line() {
    // review-research/csv/pred0.csv: before, "the model predicts no flow for class A at
    // 28 mm (below the zero-flow gap or clogged)".
    let dir = tempfile::tempdir().unwrap();
    let mut text = String::from("class,baffle_mm,open_ms,measured_g,predicted_g\n");
    for i in 0..12 {
        text.push_str(&format!("A,28,800,{},{}\n", 600 + i % 3, 600 + i));
    }
    text.push_str("A,28,800,600,0\nA,28,800,600,-5\n");
    let (ok, out, err) = bin(&[&write(dir.path(), "p0.csv", &text)]);
    assert!(ok, "{err}");
    for (line, p) in [(14, "0"), (15, "-5")] {
        assert!(
            out.contains(&format!(
                "skipped line {line}: `predicted_g` = {p} is not a positive mass"
            )),
            "{out}"
        );
    }
    assert!(!out.contains("the model predicts no flow"), "{out}");
}

/// The message of an error with its chain, as `anyhow`'s `{:#}` prints it.
fn chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cur = e.source();
    while let Some(c) = cur {
        s.push_str(": ");
        s.push_str(&c.to_string());
        cur = c.source();
    }
    s
}

#[test]
fn a_bad_rate_table_is_named_with_its_file_line_and_entry_once() {
    // review-research/cfg/r-nan.toml: the paper's table and a tenth entry with a NaN rate.
    // Before: the message printed twice by `feedstation analyze` (once as the error, once as
    // its source), and "entry 9", 0-based, without file or line.
    let dir = tempfile::tempdir().unwrap();
    let text = format!(
        "{}\n[[entry]]\nclass = \"D\"\nslope_deg = 63.0\nbaffle_mm = 28\nrate_g_per_s = nan\n",
        rates::PAPER_TOML
    );
    let header_line = text.lines().position(|l| l == "class = \"D\"").unwrap();
    let table = write(dir.path(), "r-nan.toml", &text);
    let log = write(dir.path(), "log.csv", &generate(3, Hidden::None).csv);
    let (ok, _, err) = bin(&[&log, "--rates", &table]);
    assert!(!ok);
    let want = format!("{table}:{header_line}: rate table entry 10 (class D, baffle 28 mm)");
    assert!(err.contains(&want), "{want}\n{err}");
    assert_eq!(
        err.matches("rate_g_per_s must be finite").count(),
        1,
        "{err}"
    );
    let e = validation::cli::model_of(&validation::cli::AnalyzeArgs {
        file: PathBuf::from("x"),
        json: false,
        plots: None,
        rates: Some(PathBuf::from(&table)),
        servo_speed_mm_s: 200.0,
        servo_accel_mm_s2: 4000.0,
        slope_deg: 63.0,
    })
    .unwrap_err();
    let full = chain(&e);
    assert_eq!(
        full.matches("rate_g_per_s must be finite").count(),
        1,
        "{full}"
    );
    // A file that cannot be read: its reason once.
    let e = validation::read_csv(Path::new("/nonexistent/log.csv"), &[]).unwrap_err();
    let full = chain(&e);
    assert_eq!(full.matches("No such file").count(), 1, "{full}");
}

#[test]
fn servo_limits_that_take_minutes_to_open_are_refused_at_once() {
    // review-research: `--servo-speed-mm-s 0.2`, `0.01` and `--servo-accel-mm-s2 0.01` hung
    // (each stroke integrated on 0.1 ms panels: 28 million rate evaluations per move at
    // 0.01 mm/s).
    let dir = tempfile::tempdir().unwrap();
    let log = write(dir.path(), "log.csv", &generate(3, Hidden::None).csv);
    for flags in [
        ["--servo-speed-mm-s", "0.2"],
        ["--servo-speed-mm-s", "0.01"],
        ["--servo-accel-mm-s2", "0.01"],
    ] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_analyze"))
            .arg(&log)
            .args(flags)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let start = Instant::now();
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            if start.elapsed() > Duration::from_secs(60) {
                child.kill().unwrap();
                panic!("{flags:?}: still running after 60 s");
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!status.success(), "{flags:?}");
        assert!(err.contains("more than the 60 s"), "{flags:?}: {err}");
    }
}
