//! Plausibility of a bench log before it is analysed: a column in the wrong unit, or rows
//! with no spread, would otherwise come out of the analysis as a confident physical cause
//! (a `measured_g` written in kilograms fitted as `rate_level` pressed against its bound,
//! holds written in seconds as a half-second `dead_time`, twenty identical rows as a level
//! with p = 0). Each check refuses the log with the column and the likely mistake.
//!
//! - `open_ms`: every hold below [`MIN_HOLD_MS`], or the median hold below a quarter of the
//!   time the servo takes to open ([`HOLD_STROKE_FRACTION`]): holds written in seconds.
//! - `measured_g` against the prediction: the median ratio outside [`RATIO_MIN`] ..
//!   [`RATIO_MAX`]: a mass in another unit (kilograms, milligrams, pounds), or a log of
//!   another machine.
//! - The relative residuals all equal: identical rows (or a log computed from the model),
//!   no spread for any test to measure against.

use crate::ValidationError;
use crate::baseline::{Baseline, Model};
use crate::data::Dataset;
use crate::stats;
use rates::stroke::TrapezoidMove;

/// A hold below this is no feed: the PLC's scan and the servo's settling alone take longer,
/// and a log whose every hold is shorter has its holds in seconds.
pub const MIN_HOLD_MS: f64 = 20.0;

/// The median hold of a feeding log is at least this fraction of the servo's opening time.
/// A hold of a quarter of the stroke time (47 ms at 28 mm with the default limits)
/// dispenses about a third of the stroke's own mass; the synthetic logs' median is 4.5 times
/// the stroke time and the paper's accuracy trials' 3.2 times, while holds in seconds lie
/// a thousand times lower (the paper's Table 3, 15-23 s discharges, would read 15-23 ms
/// against a 190 ms stroke).
pub const HOLD_STROKE_FRACTION: f64 = 0.25;

/// Bounds of the median measured / predicted mass a log of this station can have. The
/// model's own scatter sets them: the DEM's and the paper's run-to-run scatter is 3-11 % per
/// entry, and the farthest any table recorded in docs/validation.md lies from a bench is the
/// engine's shipped table against the paper's Table 3 (the bench passes 0.655 of it) and the
/// cohesive walled trough's B 26 (+75 %, 1.75): every log seen lies within 0.5 to 2 of its
/// model. 0.2 and 5 leave a factor 2.5 beyond that (and match `rate_level`'s own range, a
/// tenth to five times the table), while a unit mistake lies a factor 28 (ounces) to 1000
/// (kilograms, milligrams) away.
pub const RATIO_MIN: f64 = 0.2;
/// See [`RATIO_MIN`].
pub const RATIO_MAX: f64 = 5.0;

fn refuse(ds: &Dataset, column: &str, problem: String) -> ValidationError {
    ValidationError::Implausible {
        origin: ds.origin.clone(),
        column: column.into(),
        problem,
    }
}

/// What a ratio of measured to predicted mass `r` looks like, for the message.
fn unit_hint(r: f64, from_column: bool) -> String {
    let near = |f: f64| r > 0.0 && (r / f).ln().abs() < 0.25;
    let other = if from_column {
        "or `predicted_g` in another unit"
    } else {
        "or `open_ms` in another unit, or the wrong rate table"
    };
    if r == 0.0 {
        "`measured_g` is 0 in most rows (nothing dispensed, or the column not filled)".into()
    } else if near(1e-3) {
        format!("`measured_g` looks like kilograms, grams are expected ({other})")
    } else if near(1.0 / 453.592) {
        format!("`measured_g` looks like pounds, grams are expected ({other})")
    } else if near(1.0 / 28.3495) {
        format!("`measured_g` looks like ounces, grams are expected ({other})")
    } else if near(1e3) && from_column {
        "`measured_g` looks like milligrams or `predicted_g` like kilograms, grams are expected"
            .into()
    } else if near(1e3) {
        format!("`measured_g` looks like milligrams, grams are expected ({other})")
    } else {
        format!("a unit mistake in `measured_g` ({other})")
    }
}

/// Refuses a log no feed could have produced; see the module header.
pub fn check(ds: &Dataset, base: &Baseline, model: &Model) -> Result<(), ValidationError> {
    let n = ds.rows.len();
    if n == 0 {
        return Ok(());
    }
    // Holds.
    let holds: Vec<f64> = ds.rows.iter().map(|r| r.open_ms).collect();
    let longest = holds.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    if longest < MIN_HOLD_MS {
        return Err(refuse(
            ds,
            "open_ms",
            format!(
                "every hold is below {MIN_HOLD_MS} ms (the longest is {longest} ms); a feed holds \
                 the baffle open for hundreds of milliseconds or more: `open_ms` looks like \
                 seconds, milliseconds are expected"
            ),
        ));
    }
    let strokes: Vec<f64> = ds
        .rows
        .iter()
        .map(|r| {
            1000.0 * TrapezoidMove::new(model.closed_mm, r.baffle_mm, model.limits).duration_s()
        })
        .collect();
    let (hold, stroke) = (stats::median(&holds), stats::median(&strokes));
    if hold < HOLD_STROKE_FRACTION * stroke {
        return Err(refuse(
            ds,
            "open_ms",
            format!(
                "the median hold, {hold} ms, is below a quarter of the {stroke:.0} ms the servo \
                 takes to open (median over the rows): `open_ms` looks like seconds, \
                 milliseconds are expected"
            ),
        ));
    }
    // Masses.
    let ratio: Vec<f64> = ds
        .rows
        .iter()
        .zip(&base.ctx)
        .map(|(r, c)| r.measured_g / c.base_g)
        .collect();
    let r = stats::median(&ratio);
    if !(RATIO_MIN..=RATIO_MAX).contains(&r) {
        let against = if base.from_column {
            "the log's `predicted_g`"
        } else {
            "the model's prediction"
        };
        return Err(refuse(
            ds,
            "measured_g",
            format!(
                "the median measured mass is {r:.5} times {against}, outside the \
                 {RATIO_MIN} to {RATIO_MAX} a feed model of this station has been off by: {}",
                unit_hint(r, base.from_column)
            ),
        ));
    }
    // Spread.
    let lo = base.resid_rel.iter().cloned().fold(f64::INFINITY, f64::min);
    let hi = base
        .resid_rel
        .iter()
        .cloned()
        .fold(f64::NEG_INFINITY, f64::max);
    if n >= 2 && hi - lo <= 1e-12 * (1.0 + lo.abs().max(hi.abs())) {
        let first = &ds.rows[0];
        let identical = ds.rows.iter().all(|r| {
            r.class == first.class
                && r.baffle_mm == first.baffle_mm
                && r.open_ms == first.open_ms
                && r.measured_g == first.measured_g
                && r.values == first.values
        });
        let problem = if identical {
            format!(
                "no spread in measured/predicted: identical rows (all {n} rows are the same \
                 feed, line {} repeated), one measurement and no noise to test it against",
                first.line
            )
        } else {
            format!(
                "no spread in measured/predicted: every one of the {n} rows measures {:.6} \
                 times its prediction (a log computed from the model?), no noise to test \
                 anything against",
                1.0 + lo
            )
        };
        return Err(refuse(ds, "measured_g", problem));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn classes() -> Vec<String> {
        ["A", "B", "C"].iter().map(|s| s.to_string()).collect()
    }

    fn run(text: &str) -> Result<(), ValidationError> {
        let model = Model::paper();
        let mut ds = crate::read_csv_str(text, "t.csv", &classes()).unwrap();
        let base = Baseline::compute(&mut ds, &model).unwrap();
        check(&ds, &base, &model)
    }

    #[test]
    fn a_plausible_log_passes_and_the_unit_hints_name_the_unit() {
        let log = crate::synth::generate(3, crate::synth::Hidden::None);
        run(&log.csv).unwrap();
        assert!(unit_hint(0.001, false).contains("kilograms"));
        assert!(unit_hint(0.0022, false).contains("pounds"));
        assert!(unit_hint(0.035, true).contains("ounces"));
        assert!(unit_hint(1000.0, true).contains("`predicted_g` like kilograms"));
        assert!(unit_hint(0.0, false).contains("is 0"));
    }

    #[test]
    fn rows_with_the_same_ratio_but_different_feeds_have_no_spread_either() {
        // measured = 1.02 x the log's prediction in every row, at different holds.
        let mut text = String::from("class,baffle_mm,open_ms,measured_g,predicted_g\n");
        for i in 0..12 {
            let p = 300.0 + 50.0 * i as f64;
            text.push_str(&format!("A,28,{},{},{p}\n", 300 + 80 * i, p * 1.02));
        }
        let e = run(&text).unwrap_err().to_string();
        assert!(
            e.contains("no spread") && e.contains("1.020000 times"),
            "{e}"
        );
    }
}
