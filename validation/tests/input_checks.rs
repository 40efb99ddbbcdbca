//! Input checks of `analyze` found by the session-48 acceptance walk-through, on the binary: a
//! `target_g` that is no ration is a bad row, a repeated trial id is a warning (text and JSON),
//! a unit after a required column's name is named as the reason it is missing, and a
//! `--plots` directory that cannot be written is refused before the analysis runs.

mod common;

use common::{fixtures, run_analyze as analyze, write};
use std::path::Path;
use validation::synth::{Hidden, generate};

/// `csv` with cell `name` of data row `row` (0 = the first after the header, line 2) set.
fn set_cell(csv: &str, row: usize, name: &str, value: &str) -> String {
    let mut lines: Vec<String> = csv.lines().map(str::to_string).collect();
    let k = lines[0].split(',').position(|h| h == name).unwrap();
    let mut cells: Vec<String> = lines[row + 1].split(',').map(str::to_string).collect();
    cells[k] = value.to_string();
    lines[row + 1] = cells.join(",");
    lines.join("\n") + "\n"
}

/// Before: a negative, zero or infinite `target_g` was read as it stood (the non-finite one
/// already as "not a number"); now each makes its row a bad row, skipped and listed with its
/// line and the column, as a `baffle_mm` <= 0 does.
#[test]
fn a_target_that_is_no_ration_is_a_bad_row() {
    let dir = tempfile::tempdir().unwrap();
    let mut csv = generate(3, Hidden::None).csv;
    csv = set_cell(&csv, 4, "target_g", "-250");
    csv = set_cell(&csv, 5, "target_g", "0");
    csv = set_cell(&csv, 6, "target_g", "inf");
    let path = write(dir.path(), "target.csv", &csv);
    let (ok, out, err) = analyze(&[&path]);
    assert!(ok, "{err}");
    assert!(out.contains(&path), "{out}");
    assert!(out.contains("117 good rows, 3 bad rows"), "{out}");
    assert!(
        out.contains("skipped line 6: `target_g` = -250 must be > 0"),
        "{out}"
    );
    assert!(
        out.contains("skipped line 7: `target_g` = 0 must be > 0"),
        "{out}"
    );
    assert!(
        out.contains("skipped line 8: `target_g` = \"inf\" is not a number"),
        "{out}"
    );
    let (ok, out, err) = analyze(&[&path, "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let bad = v["bad_rows"].as_array().unwrap();
    let lines: Vec<u64> = bad.iter().map(|b| b["line"].as_u64().unwrap()).collect();
    assert_eq!(lines, vec![6, 7, 8], "{out}");
    assert!(
        bad[0]["problem"].as_str().unwrap().contains("`target_g`"),
        "{out}"
    );
    // The paper's accuracy trials, every target a ration, lose no row to the check.
    let classes = validation::baseline::Model::paper().classes();
    let d = validation::read_csv(&fixtures().join("paper_feeding_accuracy.csv"), &classes).unwrap();
    assert_eq!(d.rows.len(), 30, "{:?}", d.bad);
    assert!(d.bad.is_empty() && d.warnings.is_empty(), "{d:?}");
}

/// Before: a trial id on two lines was read without a word. Now a warning names the id and
/// its lines, in the text report and the JSON's `warnings`; the rows are still analysed.
#[test]
fn a_repeated_trial_id_is_a_warning_not_a_refusal() {
    let dir = tempfile::tempdir().unwrap();
    let csv = generate(3, Hidden::None).csv;
    // Lines 4 and 5 are trials 3 and 4; line 9 is trial 8.
    let csv = set_cell(&csv, 3, "trial", "3");
    let csv = set_cell(&csv, 7, "trial", "3.0");
    let path = write(dir.path(), "repeat.csv", &csv);
    let (ok, out, err) = analyze(&[&path]);
    assert!(ok, "{err}");
    assert!(out.contains("120 good rows, 0 bad rows"), "{out}");
    assert!(
        out.contains("warning: trial 3 repeats: lines 4, 5, 9"),
        "{out}"
    );
    let (ok, out, err) = analyze(&[&path, "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let w = v["warnings"].as_array().unwrap();
    assert_eq!(w.len(), 1, "{out}");
    assert_eq!(w[0]["lines"], serde_json::json!([4, 5, 9]), "{out}");
    assert!(
        w[0]["problem"].as_str().unwrap().contains("trial 3"),
        "{out}"
    );
    // A log without repeats has none.
    let path = write(dir.path(), "plain.csv", &generate(3, Hidden::None).csv);
    let (ok, out, _) = analyze(&[&path, "--json"]);
    assert!(ok);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["warnings"], serde_json::json!([]), "{out}");
}

/// Before: "missing required column `measured_g`" for a header cell `measured_g (g)`, the
/// column being there under a name with its unit.
#[test]
fn a_unit_after_a_required_column_name_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let csv = generate(3, Hidden::None).csv;
    let with = |from: &str, to: &str| csv.replacen(from, to, 1);
    // The log with header cell `from` renamed `to`, written as `name`: its path, and the
    // refusal the analysis must give it.
    let refused = |name: &str, from: &str, to: &str| {
        let path = write(dir.path(), name, &with(from, to));
        let (ok, _, err) = analyze(&[&path]);
        assert!(!ok, "{name} was analysed");
        (path, err)
    };
    let (path, err) = refused("unit.csv", ",measured_g,", ",measured_g (g),");
    assert!(
        err.contains(&format!(
            "{path}: line 1: missing required column `measured_g`: header column 7 is \
             `measured_g (g)`; write the name without its unit"
        )),
        "{err}"
    );
    // The stem with its unit in brackets.
    let (_, err) = refused("stem.csv", ",baffle_mm,", ",baffle [mm],");
    assert!(
        err.contains("missing required column `baffle_mm`: header column 4 is `baffle [mm]`"),
        "{err}"
    );
    // A name that is not a required one with a unit is still only missing.
    let (_, err) = refused("mass.csv", ",measured_g,", ",mass (g),");
    assert!(
        err.contains("missing required column `measured_g` (required:"),
        "{err}"
    );
    // A known optional column with its unit is read as an extra column, with a warning.
    let path = write(
        dir.path(),
        "target.csv",
        &with(",target_g,", ",target_g [g],"),
    );
    let (ok, out, err) = analyze(&[&path]);
    assert!(ok, "{err}");
    assert!(
        out.contains("warning: header column 5 is `target_g [g]`")
            && out.contains("not as `target_g`"),
        "{out}"
    );
}

/// Before: `--plots` into a directory that cannot be made or written failed only after the
/// whole analysis (and a log the analysis refuses never got that far). Now the directory is
/// made and probed first: the error names it and the system's reason.
#[test]
fn a_plots_directory_that_cannot_be_written_is_refused_before_the_analysis() {
    let dir = tempfile::tempdir().unwrap();
    // Too few rows: the analysis would refuse it, so an error about the directory shows the
    // check came first.
    let few = write(
        dir.path(),
        "few.csv",
        "class,baffle_mm,open_ms,measured_g\nA,28,800,600\n",
    );
    let file = write(dir.path(), "plain-file", "");
    let under_file = format!("{file}/fig");
    let (ok, out, err) = analyze(&[&few, "--plots", &under_file]);
    assert!(!ok, "{out}");
    assert!(
        err.contains(&format!(
            "plots: cannot write {under_file}: the directory cannot be made"
        )) && err.contains("Not a directory"),
        "{err}"
    );
    assert!(!err.contains("good rows"), "{err}");
    // A directory that exists but takes no file (also for root).
    if Path::new("/proc/self").exists() {
        let (ok, _, err) = analyze(&[&few, "--plots", "/proc"]);
        assert!(!ok);
        assert!(
            err.contains("plots: cannot write /proc: no file can be written in it")
                && err.contains("os error"),
            "{err}"
        );
    }
    // A writable one is made, and keeps no probe file.
    let log = write(dir.path(), "log.csv", &generate(3, Hidden::None).csv);
    let fig = dir.path().join("a/b");
    let (ok, _, err) = analyze(&[&log, "--plots", fig.to_str().unwrap()]);
    assert!(ok, "{err}");
    let names: Vec<String> = std::fs::read_dir(&fig)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| n.ends_with(".svg")), "{names:?}");
    // A run that then fails on its log (too few rows, a mistyped name) leaves no directory
    // the probe made behind (before, an empty `new/fig`).
    let new = dir.path().join("new");
    let fig = new.join("fig");
    for log in [few.as_str(), "no-such-log.csv"] {
        let (ok, _, err) = analyze(&[log, "--plots", fig.to_str().unwrap()]);
        assert!(!ok && !err.contains("plots:"), "{err}");
        assert!(!new.exists(), "{log}: {new:?} left behind");
    }
}

/// A log without `trial` pasted twice (review, session 50): before, no word; each copy
/// counted as a replicate with no deviation (noise floor 0.55 % of the mass from 3 groups of
/// the null log, 0.11 % from 116 groups doubled) and as a feed of its own in the screening
/// (`fill_g` flagged, Holm p = 0.02). Now each repeated row is a warning with its lines.
#[test]
fn a_row_repeated_cell_for_cell_is_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let csv = generate(6, Hidden::None).csv;
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let keep: Vec<usize> = (0..header.len())
        .filter(|&i| header[i] != "trial" && header[i] != "session")
        .collect();
    let rows: Vec<String> = csv
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            keep.iter().map(|&i| f[i]).collect::<Vec<_>>().join(",")
        })
        .collect();
    let doubled = format!(
        "{}\n{}\n{}\n",
        rows[0],
        rows[1..].join("\n"),
        rows[1..].join("\n")
    );
    let path = write(dir.path(), "doubled.csv", &doubled);
    let (ok, out, err) = analyze(&[&path]);
    assert!(ok, "{err}");
    assert!(
        out.contains(
            "lines 2, 122 are the same row, cell for cell (a feed copied twice?); each copy is \
             read as a feed of its own"
        ),
        "{out}"
    );
    let (ok, json, err) = analyze(&[&path, "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let w = v["warnings"].as_array().unwrap();
    assert_eq!(w.len(), 120, "{w:?}");
    assert_eq!(w[0]["lines"], serde_json::json!([2, 122]));
    // One space between words (second review, session 50: the message held a run of 22
    // spaces from a string literal broken over two lines without its `\`).
    let problem = w[0]["problem"].as_str().unwrap();
    assert!(!problem.contains("  "), "{problem:?}");
    // The log once: no such warning.
    let single = write(dir.path(), "single.csv", &(rows.join("\n") + "\n"));
    let (ok, out, _) = analyze(&[&single]);
    assert!(ok && !out.contains("same row"), "{out}");
}
