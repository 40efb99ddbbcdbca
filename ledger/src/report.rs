//! The reports: feeds, intake against allowance, and feeding accuracy (the seed's Table 10
//! form), computed from ledger rows and rendered as text, JSON or CSV.
//!
//! The accuracy report uses completed feeds with a measured mass. Per group (animal or
//! target): n, mean ± SD and range of the measured mass, the error M − M0 in grams (mean ±
//! SD), the accuracy G = (M − M0) / M0 × 100 % (mean ± SD), each feed against its own
//! target M0, and a one-sample t-test of M − M0 against 0 (the t-test of M against the
//! target when the group has one target). An animal's feeds may have different targets (the
//! allowance trims a feed to what is left of the meal or the day): such a group has no one
//! target and no SD of the mass, which would be the spread between its targets, not the
//! station's scatter. Across groups: one-way ANOVA and Tukey's HSD on G, since groups with
//! different targets cannot be compared in grams.

use crate::LedgerError;
use crate::rules::Rules;
use crate::stats::{self, Anova, Summary, TTest, TukeyPair};
use crate::store::{FeedRow, RosterEntry};
use plc::ledger::EstimateBasis;
use serde::Serialize;
use std::collections::BTreeMap;

/// How accuracy groups are formed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
pub enum GroupBy {
    /// One group per ear tag.
    Tag,
    /// One group per target mass.
    Target,
}

/// One group of the accuracy report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AccuracyGroup {
    pub label: String,
    /// The group's target mass, g; None when its feeds had different targets (to the
    /// milligram, as `--by target` groups them): a tag whose feeds the allowance trimmed.
    /// Before, the mean of the targets, a target no feed had.
    pub target_g: Option<f64>,
    /// The lowest and highest of the feeds' targets, g (the target, when there is one).
    pub target_min_g: f64,
    pub target_max_g: f64,
    /// The measured masses. Their SD is not shown for a group of mixed targets
    /// ([`Self::mass_sd_defined`]).
    pub mass_g: Summary,
    /// M − M0, g, each feed against its own target: the station's error in grams, whose SD
    /// is the scatter of the dosing whatever the targets (for one target, the mass's SD).
    pub error_g: Summary,
    /// Accuracy G, %.
    pub error_pct: Summary,
    /// One-sample t-test of M − M0 against 0; None if n < 2 or SD = 0.
    pub t_test: Option<TTest>,
    /// What the source printed, when recomputing a published table.
    pub printed_t: Option<f64>,
    pub printed_p: Option<f64>,
}

impl AccuracyGroup {
    /// Whether its SDs are defined: two feeds or more (with one, n − 1 = 0, and
    /// [`crate::stats`] computes them as 0, which would read as "no variation"). The text
    /// shows `-`, JSON `null` and CSV an empty field where they are not.
    pub fn sd_defined(&self) -> bool {
        self.mass_g.n >= 2
    }

    /// Whether the SD of the measured masses says how the station scattered: two feeds or
    /// more with one target. With mixed targets it would be mostly the spread between the
    /// targets (the review's ram: ± 111.4 g over feeds of 700 and 539 g, each within 4 g of
    /// its target); [`Self::error_g`] is the spread then. Not shown where false, as
    /// [`Self::sd_defined`].
    pub fn mass_sd_defined(&self) -> bool {
        self.sd_defined() && self.target_g.is_some()
    }

    /// The target as the text shows it: `450.0`, or `539.0-700.0` for mixed targets.
    pub fn target_text(&self) -> String {
        match self.target_g {
            Some(t) => format!("{t:.1}"),
            None => format!("{:.1}-{:.1}", self.target_min_g, self.target_max_g),
        }
    }
}

/// A Tukey pair with group labels.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NamedPair {
    pub a: String,
    pub b: String,
    #[serde(flatten)]
    pub pair: TukeyPair,
}

/// The accuracy report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AccuracyReport {
    pub groups: Vec<AccuracyGroup>,
    /// ANOVA of G across groups (None when it cannot be computed: see `anova_unavailable`).
    pub anova: Option<Anova>,
    /// Why the ANOVA cannot be computed (`stats::AnovaUnavailable`'s text); absent in JSON
    /// when it was.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub anova_unavailable: Option<String>,
    pub tukey: Vec<NamedPair>,
}

fn finish(groups: Vec<AccuracyGroup>) -> AccuracyReport {
    let g: Vec<Summary> = groups.iter().map(|g| g.error_pct).collect();
    let (anova, anova_unavailable) = match stats::anova(&g) {
        Ok(a) => (Some(a), None),
        Err(why) => (None, Some(why.to_string())),
    };
    let tukey = stats::tukey_hsd(&g)
        .unwrap_or_default()
        .into_iter()
        .map(|pair| NamedPair {
            a: groups[pair.i].label.clone(),
            b: groups[pair.j].label.clone(),
            pair,
        })
        .collect();
    AccuracyReport {
        groups,
        anova,
        anova_unavailable,
        tukey,
    }
}

/// A target to the milligram: 300.0 and 300.0004 g are one target (the policy hands out
/// fractional ones).
fn target_mg(target_g: f64) -> u64 {
    (target_g * 1000.0).round() as u64
}

/// Accuracy report from ledger rows (completed feeds with a measured mass only).
pub fn accuracy(rows: &[FeedRow], by: GroupBy) -> AccuracyReport {
    let mut buckets: BTreeMap<(u64, String), Vec<&FeedRow>> = BTreeMap::new();
    for r in rows {
        if r.outcome.as_deref() != Some("completed")
            || r.measured_g.is_none()
            || r.target_g.is_nan()
            || r.target_g <= 0.0
        {
            continue;
        }
        let key = match by {
            GroupBy::Tag => (r.tag, format!("tag {}", r.tag)),
            // Targets to the milligram, so 300.0 and 300.0004 group together; the label is
            // that rounded target (the key and what is shown must agree).
            GroupBy::Target => {
                let mg = target_mg(r.target_g);
                (mg, format!("{} g", mg as f64 / 1000.0))
            }
        };
        buckets.entry(key).or_default().push(r);
    }
    let mut groups = Vec::new();
    for ((_, label), rs) in buckets {
        let mass: Vec<f64> = rs.iter().filter_map(|r| r.measured_g).collect();
        let diff: Vec<f64> = rs
            .iter()
            .map(|r| r.measured_g.unwrap_or(f64::NAN) - r.target_g)
            .collect();
        let err: Vec<f64> = rs
            .iter()
            .map(|r| (r.measured_g.unwrap_or(f64::NAN) - r.target_g) / r.target_g * 100.0)
            .collect();
        let (Some(mass_g), Some(error_pct), Some(d)) = (
            stats::summarize(&mass),
            stats::summarize(&err),
            stats::summarize(&diff),
        ) else {
            continue;
        };
        let targets = rs.iter().map(|r| r.target_g);
        let target_min_g = targets.clone().fold(f64::INFINITY, f64::min);
        let target_max_g = targets.clone().fold(f64::NEG_INFINITY, f64::max);
        // One target when they agree to the milligram, the `--by target` grouping's rule.
        let target_g = (target_mg(target_min_g) == target_mg(target_max_g))
            .then(|| targets.sum::<f64>() / rs.len() as f64);
        groups.push(AccuracyGroup {
            label,
            target_g,
            target_min_g,
            target_max_g,
            mass_g,
            error_g: d,
            error_pct,
            t_test: stats::one_sample_t(&d, 0.0),
            printed_t: None,
            printed_p: None,
        });
    }
    finish(groups)
}

/// Recomputes a published summary table in the form of `shared/data/feeding_accuracy.csv`
/// (columns ear_tag, target_g, trials, actual_g_mean, actual_g_sd, actual_g_min,
/// actual_g_max, t_vs_target, p_value). G's mean and SD are derived from the mass summary
/// (G = (M − M0)/M0 · 100 is linear in M), not taken from the printed error columns.
pub fn accuracy_from_summary_csv(path: &std::path::Path) -> Result<AccuracyReport, LedgerError> {
    let bad =
        |line: usize, msg: String| LedgerError::Report(format!("{}:{line}: {msg}", path.display()));
    let mut rdr = csv::Reader::from_path(path)
        .map_err(|e| LedgerError::Report(format!("{}: {e}", path.display())))?;
    let headers = rdr.headers().map_err(|e| bad(1, e.to_string()))?.clone();
    let col = |name: &str| {
        headers
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| bad(1, format!("missing column {name:?}")))
    };
    let (c_tag, c_target, c_n, c_mean, c_sd, c_min, c_max) = (
        col("ear_tag")?,
        col("target_g")?,
        col("trials")?,
        col("actual_g_mean")?,
        col("actual_g_sd")?,
        col("actual_g_min")?,
        col("actual_g_max")?,
    );
    let c_t = headers.iter().position(|h| h == "t_vs_target");
    let c_p = headers.iter().position(|h| h == "p_value");
    let mut groups = Vec::new();
    for (i, rec) in rdr.records().enumerate() {
        let line = i + 2;
        let rec = rec.map_err(|e| bad(line, e.to_string()))?;
        let num = |c: usize, name: &str| -> Result<f64, LedgerError> {
            rec.get(c)
                .unwrap_or("")
                .trim()
                .parse::<f64>()
                .map_err(|e| bad(line, format!("{name}: {e}")))
        };
        let target = num(c_target, "target_g")?;
        if target.is_nan() || target <= 0.0 {
            return Err(bad(line, format!("target_g: {target} must be > 0")));
        }
        let n = num(c_n, "trials")?;
        if !(n >= 1.0 && n.fract() == 0.0) {
            return Err(bad(
                line,
                format!("trials: {n} is not a positive whole number"),
            ));
        }
        let mass = Summary {
            n: n as usize,
            mean: num(c_mean, "actual_g_mean")?,
            sd: num(c_sd, "actual_g_sd")?,
            min: num(c_min, "actual_g_min")?,
            max: num(c_max, "actual_g_max")?,
        };
        let g = |x: f64| (x - target) / target * 100.0;
        let error_g = Summary {
            n: mass.n,
            mean: mass.mean - target,
            sd: mass.sd,
            min: mass.min - target,
            max: mass.max - target,
        };
        let error_pct = Summary {
            n: mass.n,
            mean: g(mass.mean),
            sd: mass.sd / target * 100.0,
            min: g(mass.min),
            max: g(mass.max),
        };
        let opt = |c: Option<usize>| {
            c.and_then(|c| rec.get(c))
                .and_then(|s| s.trim().parse().ok())
        };
        groups.push(AccuracyGroup {
            label: format!("tag {}", rec.get(c_tag).unwrap_or("?").trim()),
            target_g: Some(target),
            target_min_g: target,
            target_max_g: target,
            t_test: stats::one_sample_t(&mass, target),
            mass_g: mass,
            error_g,
            error_pct,
            printed_t: opt(c_t),
            printed_p: opt(c_p),
        });
    }
    Ok(finish(groups))
}

/// Text rendering of the accuracy report.
pub fn accuracy_text(r: &AccuracyReport) -> String {
    let mut s = String::new();
    s.push_str("group        target_g        n   mean ± SD (g)        range (g)          M − M0 (g, mean ± SD)  accuracy G % (mean ± SD)   t        df   p\n");
    for g in &r.groups {
        let (t, df, p) = match g.t_test {
            Some(t) => (
                format!("{:.3}", t.t),
                format!("{:.0}", t.df),
                format!("{:.4}", t.p),
            ),
            None => ("-".into(), "-".into(), "-".into()),
        };
        // `-` for an SD that is not defined (one feed), not the 0 it is computed as.
        let sd = |x: f64, defined: bool| match defined {
            true => format!("{x:.3}"),
            false => "-".into(),
        };
        s.push_str(&format!(
            "{:<12} {:>13} {:>3}   {:>8.2} ± {:<8}  {:>8.2}-{:<8.2}  {:>+8.2} ± {:<8}       {:>+8.3} ± {:<8}           {:<8} {:<4} {}",
            g.label, g.target_text(), g.mass_g.n, g.mass_g.mean, sd(g.mass_g.sd, g.mass_sd_defined()),
            g.mass_g.min, g.mass_g.max,
            g.error_g.mean, sd(g.error_g.sd, g.sd_defined()),
            g.error_pct.mean, sd(g.error_pct.sd, g.sd_defined()), t, df, p
        ));
        if let (Some(pt), Some(pp)) = (g.printed_t, g.printed_p) {
            s.push_str(&format!("   (printed: t = {pt}, p = {pp})"));
        }
        s.push('\n');
    }
    let mixed: Vec<&AccuracyGroup> = r.groups.iter().filter(|g| g.target_g.is_none()).collect();
    for g in &mixed {
        s.push_str(&format!(
            "{}: targets from {:.1} to {:.1} g\n",
            g.label, g.target_min_g, g.target_max_g
        ));
    }
    if !mixed.is_empty() {
        s.push_str(
            "a group with a range of targets (feeds the allowance trimmed to what was left of \
             the meal or the day, or a changed ration) has no one target, and no SD of the \
             mass (it would be the spread between the targets); M − M0 and G are each feed's \
             against its own target\n",
        );
    }
    match &r.anova {
        Some(a) => s.push_str(&format!(
            "one-way ANOVA on G: F({:.0}, {:.0}) = {:.3}, p = {:.4}, eta² = {:.3}\n",
            a.df_between, a.df_within, a.f, a.p, a.eta_sq
        )),
        None => s.push_str(&format!(
            "one-way ANOVA on G: not computable: {}\n",
            r.anova_unavailable
                .as_deref()
                .unwrap_or("no reason recorded")
        )),
    }
    for t in &r.tukey {
        s.push_str(&format!(
            "Tukey HSD {} vs {}: diff G = {:+.4} %, q = {:.3}, p = {:.4}\n",
            t.a, t.b, t.pair.diff, t.pair.q, t.pair.p
        ));
    }
    s
}

/// One animal-day of the intake report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IntakeRow {
    pub tag: u64,
    pub name: String,
    /// Feeding day (local date of its start).
    pub day: String,
    pub feeds: usize,
    pub fed_g: f64,
    pub allowance_g: f64,
    pub carry_over_g: f64,
    pub pct_of_allowance: f64,
    /// Feeds of the day counted at an estimate that is not the model's best figure
    /// ([`FeedRow::counted_basis`]): an upper bound (the position went unread), one recorded
    /// with the baffle left open (bounds nothing), the plan's mass (a feed a crash left
    /// open). `fed_g` includes them: a day far over its allowance may be one such feed.
    pub upper_bound_feeds: usize,
    pub left_open_feeds: usize,
    pub planned_feeds: usize,
}

impl IntakeRow {
    /// What `fed_g` includes besides measured masses and estimates from positions read
    /// throughout, in words (`includes estimates: 1 upper bound, 1 planned`); None if
    /// nothing.
    pub fn includes(&self) -> Option<String> {
        let parts: Vec<String> = [
            (self.upper_bound_feeds, "upper bound"),
            (self.left_open_feeds, "left open"),
            (self.planned_feeds, "planned"),
        ]
        .into_iter()
        .filter(|(n, _)| *n > 0)
        .map(|(n, what)| format!("{n} {what}"))
        .collect();
        (!parts.is_empty()).then(|| format!("includes estimates: {}", parts.join(", ")))
    }
}

/// Intake per animal per feeding day against the allowance, for days in `[from, to]`.
///
/// Each feed counts on its recorded feeding day ([`FeedRow::day`]: a later change of the
/// zone or reset does not move it), or, for a row from before the ledger kept it, on the
/// day of its intent under `rules`. An animal is listed on every day it has feeds, and on
/// the days without feeds from the one it came on (`since_wall_ms`: on the roster for part
/// of it) to the one before it was removed (`removed_wall_ms`): the day of its removal
/// and later ones are not listed unless it was fed on them, nor days before it came. The allowance is the roster's now (the ledger keeps no history of allowances).
pub fn intake(
    rules: &Rules,
    roster: &[RosterEntry],
    rows: &[FeedRow],
    from: jiff::civil::Date,
    to: jiff::civil::Date,
    tag: Option<u64>,
) -> Vec<IntakeRow> {
    let mut out = Vec::new();
    for a in roster.iter().filter(|a| tag.is_none_or(|t| t == a.tag)) {
        let mine: Vec<(jiff::civil::Date, &FeedRow)> = rows
            .iter()
            .filter(|r| r.tag == a.tag)
            .map(|r| (r.day(rules), r))
            .collect();
        let of_day =
            |d: jiff::civil::Date| mine.iter().filter(move |(x, _)| *x == d).map(|(_, r)| *r);
        // 0.0 for no feeds, not the -0.0 of an f64 sum of nothing.
        let fed_on = |d| of_day(d).fold(0.0, |s, r| s + r.counted_g());
        let base_g = rules.daily_allowance_g(a);
        let mut day = from;
        while day <= to {
            let end = rules.day_end_ms(day);
            let feeds = of_day(day).count();
            if feeds > 0 || a.on_roster_for_day(end) {
                let yday = day.yesterday().unwrap_or(day);
                // As `rules::day_status`: no carry-over into a day the animal was not on
                // the roster for all of yesterday.
                let carry_g =
                    if rules.carry_over_frac > 0.0 && a.since_wall_ms <= rules.day_start_ms(yday) {
                        rules.carry_over_g(base_g, fed_on(yday))
                    } else {
                        0.0
                    };
                let fed_g = fed_on(day);
                let allowance = base_g + carry_g;
                let of_basis =
                    |b: EstimateBasis| of_day(day).filter(|r| r.counted_basis() == Some(b)).count();
                out.push(IntakeRow {
                    tag: a.tag,
                    name: a.name.clone(),
                    day: day.to_string(),
                    feeds,
                    fed_g,
                    allowance_g: allowance,
                    carry_over_g: carry_g,
                    pct_of_allowance: if allowance > 0.0 {
                        fed_g / allowance * 100.0
                    } else {
                        0.0
                    },
                    upper_bound_feeds: of_basis(EstimateBasis::UpperBound),
                    left_open_feeds: of_basis(EstimateBasis::LeftOpen),
                    planned_feeds: of_basis(EstimateBasis::Planned),
                });
            }
            match day.tomorrow() {
                Ok(d) => day = d,
                Err(_) => break,
            }
        }
    }
    out
}
