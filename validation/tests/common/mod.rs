//! What the validation crate's test files share: running the `analyze` binary, where the
//! fixtures are, writing a log for it, and rewriting a synthetic log's rows and analysing
//! it in-process (the Monte Carlo checks).
// Not every test file uses every helper.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// Runs the `analyze` binary: whether it succeeded, its stdout and its stderr.
pub fn run_analyze(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_analyze"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The crate's fixtures directory.
pub fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

/// Writes `text` to `dir/name`; returns the path as a string, for the binary's arguments.
pub fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.to_str().unwrap().to_string()
}

/// `csv` (a header line, then rows) with each row rewritten by `f(index, cells, col)`:
/// `col(name)` is a column's index; `f` edits the row's cells and returns whether it is
/// kept. The header stays as it is.
pub fn rewrite_rows(
    csv: &str,
    mut f: impl FnMut(usize, &mut Vec<String>, &dyn Fn(&str) -> usize) -> bool,
) -> String {
    let mut lines = csv.lines();
    let header = lines.next().unwrap();
    let col = |n: &str| header.split(',').position(|h| h == n).unwrap();
    let mut out = format!("{header}\n");
    for (i, line) in lines.enumerate() {
        let mut r: Vec<String> = line.split(',').map(String::from).collect();
        if f(i, &mut r, &col) {
            out.push_str(&(r.join(",") + "\n"));
        }
    }
    out
}

/// The row's `measured_g` (column `cm`) times each of `factors` in turn, to one decimal as
/// the generator writes it.
pub fn scale_measured(r: &mut [String], cm: usize, factors: &[f64]) {
    let v: f64 = r[cm].parse().unwrap();
    r[cm] = format!("{:.1}", factors.iter().fold(v, |m, k| m * k));
}

/// The numbers of column `name` of `csv`, row by row.
pub fn column(csv: &str, name: &str) -> Vec<f64> {
    let mut lines = csv.lines();
    let c = lines
        .next()
        .unwrap()
        .split(',')
        .position(|h| h == name)
        .unwrap();
    lines
        .map(|l| l.split(',').nth(c).unwrap().parse().unwrap())
        .collect()
}

/// `n` session offsets drawn from N(0, `sd`) with `rng`.
pub fn session_offsets(rng: &mut impl rand::Rng, n: usize, sd: f64) -> Vec<f64> {
    use rand_distr::{Distribution, Normal};
    let normal = Normal::new(0.0, sd).unwrap();
    (0..n).map(|_| normal.sample(rng)).collect()
}

/// `analyze` in-process on `csv` (named `name` in messages), without the nested
/// cross-validation: the Monte Carlo checks run it hundreds of times.
pub fn analyse_csv(csv: &str, name: &str) -> validation::Analysis {
    use validation::analysis::{AnalysisOptions, analyze};
    let model = validation::baseline::Model::paper();
    let ds = validation::read_csv_str(csv, name, &model.classes()).unwrap();
    let opts = AnalysisOptions {
        nested: false,
        ..AnalysisOptions::default()
    };
    analyze(ds, &opts).unwrap()
}

/// What a log hiding `e` was named: `right` (the effect on its column), `unexplained on
/// the right column`, `right column, <effect> named`, `wrong column: <effect> on
/// <column>`, or `nothing` (the session-noise tallies of session 52).
pub fn verdict_class(a: &validation::Analysis, e: validation::effects::Effect) -> String {
    use validation::effects::Effect;
    match a.cause() {
        None => "nothing".into(),
        Some(s) if s.cand.effect == e && s.cand.column == e.column() => "right".into(),
        Some(s) if s.cand.effect == Effect::Unexplained && s.cand.column == e.column() => {
            "unexplained on the right column".into()
        }
        Some(s) if s.cand.column == e.column() => {
            format!("right column, {} named", s.cand.effect.name())
        }
        Some(s) => format!(
            "wrong column: {} on {}",
            s.cand.effect.name(),
            s.cand.column
        ),
    }
}
