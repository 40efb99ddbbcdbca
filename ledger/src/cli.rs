//! `feedstation report ...`: the ledger's report subcommands; `feedstation ledger ...`: its
//! maintenance tools (feeds dated after the clock and their correction, [`crate::retime`]).
//!
//! The binary embeds [`ReportArgs`] and calls [`run`] (and [`LedgerArgs`], [`run_ledger`])
//! with the database path from the station configuration ([`LedgerArgs::config`], the
//! `--config FILE` it came from, is repeated in the commands the tools suggest; a report
//! that reads no ledger, [`ReportArgs::reads_ledger`], needs no path). Dates are feeding days (local date of the day's start, in the
//! time zone and with the reset time the daemon saved in the ledger; UTC and 00:00 if it
//! never did), both ends inclusive.

use crate::LedgerError;
use crate::report::{self, GroupBy};
use crate::retime;
use crate::rules::Rules;
use crate::store::{FeedFilter, FeedRow, SqliteStore};
use plc::ledger::EstimateBasis;
use std::io::Write;
use std::path::{Path, PathBuf};

/// `report` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct ReportArgs {
    #[command(subcommand)]
    pub command: ReportCommand,
}

impl ReportArgs {
    /// Whether the report reads the ledger: all do but `accuracy --summary-csv`, which reads
    /// a published table (the binary then resolves no ledger and says nothing about one).
    pub fn reads_ledger(&self) -> bool {
        !matches!(
            self.command,
            ReportCommand::Accuracy {
                summary_csv: Some(_),
                ..
            }
        )
    }
}

/// Date range, tag and output format of the reports on feeds.
#[derive(Debug, Clone, clap::Args)]
pub struct Select {
    /// First feeding day, YYYY-MM-DD (default: the first feed). Without --to, a day after
    /// today is refused, as it is with --to today written out.
    #[arg(long)]
    pub from: Option<String>,
    /// Last feeding day, YYYY-MM-DD, inclusive (default: today; feeds dated after it are
    /// then left out, and counted in a note on stderr).
    #[arg(long)]
    pub to: Option<String>,
    #[command(flatten)]
    pub shown: TagFormat,
}

/// One tag, and the output format: shared by every report.
#[derive(Debug, Clone, clap::Args)]
pub struct TagFormat {
    /// Only this ear tag (refused if no animal of that tag is on the roster, removed ones
    /// included, or has a feed in the ledger).
    #[arg(long)]
    pub tag: Option<u64>,
    /// JSON output.
    #[arg(long, conflicts_with = "csv")]
    pub json: bool,
    /// CSV output.
    #[arg(long)]
    pub csv: bool,
}

/// The reports.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum ReportCommand {
    /// Every feed: intent, outcome, hold, estimated and measured mass.
    Feeds(Select),
    /// Intake per animal per feeding day against its allowance.
    Intake(Select),
    /// Feeding accuracy of completed feeds with a measured mass (n, mean ± SD, range,
    /// accuracy %, t-test against the target, ANOVA and Tukey's HSD across groups).
    Accuracy {
        #[command(flatten)]
        select: Select,
        /// Group by ear tag or by target mass.
        #[arg(long, value_enum, default_value_t = GroupBy::Tag)]
        by: GroupBy,
        /// Recompute a published summary table (shared/data/feeding_accuracy.csv form)
        /// instead of reading the ledger.
        #[arg(long, value_name = "CSV")]
        summary_csv: Option<PathBuf>,
    },
    /// The roster the ledger holds: each animal's class, stage, weight, profile, ration per
    /// feed, daily allowance (explicit, or from the dry-matter table) and since when it is
    /// on the roster; animals removed from the station file too, with when.
    Roster(TagFormat),
}

impl ReportCommand {
    /// The tag and output format the report was given.
    fn shown(&self) -> &TagFormat {
        match self {
            ReportCommand::Feeds(select)
            | ReportCommand::Intake(select)
            | ReportCommand::Accuracy { select, .. } => &select.shown,
            ReportCommand::Roster(shown) => shown,
        }
    }
}

/// Runs a report on the ledger at `db_path`, writing it to stdout and its notes (feeds the
/// default `--to` left out) to stderr, so a `--json` or `--csv` report stays clean.
pub fn run(args: ReportArgs, db_path: &Path) -> Result<(), LedgerError> {
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    run_to(args, db_path, &mut out, &mut std::io::stderr())
}

fn parse_day(s: &str, flag: &str) -> Result<jiff::civil::Date, LedgerError> {
    s.parse()
        .map_err(|e| LedgerError::Report(format!("{flag} {s:?}: expected YYYY-MM-DD ({e})")))
}

fn report_rules(store: &SqliteStore) -> Result<Rules, LedgerError> {
    use jiff::civil::Time;
    match store.saved_config()? {
        Some(cfg) => cfg.rules(),
        None => Ok(Rules {
            tz: jiff::tz::TimeZone::UTC,
            reset: Time::midnight(),
            windows: Vec::new(),
            min_meal_g: 0.0,
            carry_over_frac: 0.0,
            carry_over_max_g: None,
            dry_matter_frac: 0.927,
            pellet_share: 1.0,
        }),
    }
}

fn io(e: impl Into<std::io::Error>) -> LedgerError {
    LedgerError::Output(e.into())
}

/// Runs a report, writing it to `out` and its notes to `notes` (for tests and other front
/// ends): a report on feeding days whose `--to` was not given says there which feeds it
/// left out for being dated after today ([`write_left_out`]).
pub fn run_to(
    args: ReportArgs,
    db_path: &Path,
    out: &mut dyn Write,
    notes: &mut dyn Write,
) -> Result<(), LedgerError> {
    if let ReportCommand::Accuracy {
        summary_csv: Some(csv_path),
        select,
        ..
    } = &args.command
    {
        let r = report::accuracy_from_summary_csv(csv_path)?;
        return write_accuracy(&r, &select.shown, out);
    }
    let store = SqliteStore::open_read_only(db_path)?;
    let rules = report_rules(&store)?;
    if let Some(tag) = args.command.shown().tag {
        known_tag(&store, tag)?;
    }
    let today = rules.feeding_day(jiff::Timestamp::now().as_millisecond());
    let select = match &args.command {
        ReportCommand::Roster(shown) => return write_roster(&store, &rules, shown, out),
        ReportCommand::Feeds(select)
        | ReportCommand::Intake(select)
        | ReportCommand::Accuracy { select, .. } => select,
    };
    let days = selected_days(select, today)?;
    let tag = select.shown.tag;
    match &args.command {
        ReportCommand::Roster(_) => unreachable!("answered above"),
        ReportCommand::Feeds(_) => {
            let rows = feeds_of_days(&store, &rules, days.from, Some(days.to), tag)?;
            write_feeds(&rows, &rules, &select.shown, out)?;
        }
        ReportCommand::Accuracy { by, .. } => {
            let rows = feeds_of_days(&store, &rules, days.from, Some(days.to), tag)?;
            write_accuracy(&report::accuracy(&rows, *by), &select.shown, out)?;
        }
        ReportCommand::Intake(_) => {
            let rows = intake_rows(&store, &rules, days.from, Some(days.to), tag)?;
            write_rows(&rows, &select.shown, out, |r| {
                format!(
                    "{:<8} {:<14} {}  {:>3} feeds  {:>8.1} g of {:>8.1} g (carry {:>6.1} g)  {:>5.1} %{}",
                    r.tag,
                    r.name,
                    r.day,
                    r.feeds,
                    r.fed_g,
                    r.allowance_g,
                    r.carry_over_g,
                    r.pct_of_allowance,
                    r.includes().map(|w| format!("  ({w})")).unwrap_or_default()
                )
            })?;
        }
    }
    if !days.to_given {
        write_left_out(&store, &rules, days.to, tag, notes)?;
    }
    Ok(())
}

/// The note a report whose `--to` was not given writes when that default, today, left out
/// feeds dated after it: how many (of the `--tag` given), their feeding days, the `--to`
/// that shows them, and `feedstation ledger future`, since a feed dated after today was
/// recorded by a clock that was ahead (or the clock is behind now). Before, they were left
/// out without a word: the intake report of a station whose clock had run a year ahead
/// showed none of the feeds it recorded then, while the ledger held them. Nothing when
/// there are none, or when `--to` was given (the user chose the days).
fn write_left_out(
    store: &SqliteStore,
    rules: &Rules,
    today: jiff::civil::Date,
    tag: Option<u64>,
    notes: &mut dyn Write,
) -> Result<(), LedgerError> {
    let Ok(tomorrow) = today.tomorrow() else {
        return Ok(());
    };
    let ahead = feeds_of_days(store, rules, Some(tomorrow), None, tag)?;
    let days = ahead.iter().map(|r| r.day(rules));
    let (Some(first), Some(last)) = (days.clone().min(), days.max()) else {
        return Ok(());
    };
    writeln!(
        notes,
        "note: {}{} dated after today, {today} ({first} .. {last}), {} not in this report: \
         --to defaults to today (--to {last} includes {}); a feed dated after today was \
         recorded by a clock that was ahead, or the clock is behind now: see `feedstation \
         ledger future`",
        count(ahead.len(), "feed"),
        tag.map(|t| format!(" of tag {t}")).unwrap_or_default(),
        if ahead.len() == 1 { "is" } else { "are" },
        if ahead.len() == 1 { "it" } else { "them" },
    )
    .map_err(io)
}

/// `n` and `what`, plural but for one: `1 feed`, `3 roster dates`.
fn count(n: usize, what: &str) -> String {
    match n {
        1 => format!("1 {what}"),
        n => format!("{n} {what}s"),
    }
}

/// Refuses `--tag TAG` for a tag that no animal on the roster (removed ones included) has
/// and no feed in the ledger has: a mistyped tag printed an empty report, as if the animal
/// had not been fed. An animal removed from the station file stays on the ledger's roster,
/// so it still reports; a tag with feeds but not on the roster (a ledger from before the
/// roster was kept) too.
fn known_tag(store: &SqliteStore, tag: u64) -> Result<(), LedgerError> {
    if store.roster()?.iter().any(|a| a.tag == tag) {
        return Ok(());
    }
    let fed = store.feeds(&FeedFilter {
        from_ms: None,
        to_ms: None,
        tag: Some(tag),
    })?;
    if fed.is_empty() {
        return Err(LedgerError::Report(format!(
            "no animal with tag {tag} on the roster or in the ledger"
        )));
    }
    Ok(())
}

/// The feeding days a report selects: `--from` (None: from the first feed) to `to`, both
/// inclusive.
#[derive(Debug, Clone, Copy)]
struct Days {
    from: Option<jiff::civil::Date>,
    /// `--to`, or today when it was not given.
    to: jiff::civil::Date,
    /// Whether `--to` was given (else `to` is today's default, and the report says which
    /// feeds dated after it it left out).
    to_given: bool,
}

/// The feeding days `--from` and `--to` select, checked in order.
///
/// `--to` defaults to `today` (the feeding day now), for every report on feeding days:
/// before, `feeds` and `accuracy` without `--to` read to the last feed while their help
/// said today, and only `intake` stopped at today. A `--from` after today without `--to`
/// is refused as `--from X --to today` is, naming both days. Before, the intake report then
/// printed allowance rows for days that had not come while the request written out was
/// refused. An explicit `--to` after today is taken as given.
fn selected_days(select: &Select, today: jiff::civil::Date) -> Result<Days, LedgerError> {
    let from = select
        .from
        .as_deref()
        .map(|s| parse_day(s, "--from"))
        .transpose()?;
    let to = select
        .to
        .as_deref()
        .map(|s| parse_day(s, "--to"))
        .transpose()?;
    if let (Some(f), Some(t)) = (from, to)
        && f > t
    {
        return Err(LedgerError::Report(format!("--from {f} is after --to {t}")));
    }
    if let (Some(f), None) = (from, to)
        && f > today
    {
        return Err(LedgerError::Report(format!(
            "--from {f} is after --to {today}: --to defaults to today, the feeding day now \
             (give --to to select days after it)"
        )));
    }
    Ok(Days {
        from,
        to: to.unwrap_or(today),
        to_given: to.is_some(),
    })
}

/// How far a feed's recorded feeding day can lie from the day its intent time falls on
/// under today's rule: a zone change moves a day by at most 26 h (UTC-12 to UTC+14) and a
/// reset change by under 24 h, so two days each side hold every feed of `[from, to]`.
const RECORDED_DAY_SLACK_DAYS: i16 = 2;

/// The feeds whose feeding day ([`FeedRow::day`]: the recorded one, else computed under
/// `rules`) is in `[from, to]` (either end open), optionally of one tag, by feed id.
fn feeds_of_days(
    store: &SqliteStore,
    rules: &Rules,
    from: Option<jiff::civil::Date>,
    to: Option<jiff::civil::Date>,
    tag: Option<u64>,
) -> Result<Vec<FeedRow>, LedgerError> {
    let slack = jiff::Span::new().days(RECORDED_DAY_SLACK_DAYS);
    let filter = FeedFilter {
        from_ms: from.map(|d| rules.day_start_ms(d.checked_sub(slack).unwrap_or(d))),
        to_ms: to.map(|d| rules.day_end_ms(d.checked_add(slack).unwrap_or(d))),
        tag,
    };
    let mut rows = store.feeds(&filter)?;
    rows.retain(|r| {
        let d = r.day(rules);
        from.is_none_or(|f| d >= f) && to.is_none_or(|t| d <= t)
    });
    Ok(rows)
}

/// The intake rows of `[from, to]` (default: the first feeding day in the ledger, today).
fn intake_rows(
    store: &SqliteStore,
    rules: &Rules,
    from: Option<jiff::civil::Date>,
    to: Option<jiff::civil::Date>,
    tag: Option<u64>,
) -> Result<Vec<report::IntakeRow>, LedgerError> {
    let roster = store.roster()?;
    // Yesterday's intake is needed for carry-over into the first day.
    let rows = feeds_of_days(
        store,
        rules,
        from.map(|d| d.yesterday().unwrap_or(d)),
        to,
        tag,
    )?;
    let now_day = rules.feeding_day(jiff::Timestamp::now().as_millisecond());
    let first = rows.iter().map(|r| r.day(rules)).min().unwrap_or(now_day);
    let from = from.unwrap_or(first);
    let to = to.unwrap_or(now_day.max(from));
    let days = to.since(from).map(|s| s.get_days()).unwrap_or(0);
    if days > 3660 {
        return Err(LedgerError::Report(format!(
            "--from {from} --to {to}: more than 10 years of days"
        )));
    }
    Ok(report::intake(rules, &roster, &rows, from, to, tag))
}

/// Today's intake per animal against its allowance (the feeding day now, in the ledger's
/// time zone and reset time), read from the ledger at `db_path` without writing to it.
/// Animals not on the roster today (removed, or not yet added) are not listed unless
/// they have feeds today.
pub fn intake_today(db_path: &Path) -> Result<Vec<report::IntakeRow>, LedgerError> {
    let store = SqliteStore::open_read_only(db_path)?;
    let rules = report_rules(&store)?;
    let today = rules.feeding_day(jiff::Timestamp::now().as_millisecond());
    intake_rows(&store, &rules, Some(today), Some(today), None)
}

fn write_accuracy(
    r: &report::AccuracyReport,
    select: &TagFormat,
    out: &mut dyn Write,
) -> Result<(), LedgerError> {
    if select.json {
        let mut v = serde_json::to_value(r).map_err(io)?;
        // No SD with fewer than two feeds (n − 1 = 0): null, not the 0 it is computed as;
        // none of the mass for mixed targets (the spread between them).
        if let Some(groups) = v["groups"].as_array_mut() {
            for (g, src) in groups.iter_mut().zip(&r.groups) {
                if !src.sd_defined() {
                    g["error_g"]["sd"] = serde_json::Value::Null;
                    g["error_pct"]["sd"] = serde_json::Value::Null;
                }
                if !src.mass_sd_defined() {
                    g["mass_g"]["sd"] = serde_json::Value::Null;
                }
            }
        }
        serde_json::to_writer_pretty(&mut *out, &v).map_err(io)?;
        writeln!(out).map_err(io)
    } else if select.csv {
        let mut w = csv::Writer::from_writer(&mut *out);
        w.write_record([
            "group",
            "target_g",
            "n",
            "mean_g",
            "sd_g",
            "min_g",
            "max_g",
            "error_pct_mean",
            "error_pct_sd",
            "t",
            "df",
            "p",
            // Added in session 57, after the older columns: mixed targets, error in grams.
            "target_min_g",
            "target_max_g",
            "error_g_mean",
            "error_g_sd",
            "error_g_min",
            "error_g_max",
        ])
        .map_err(io)?;
        for g in &r.groups {
            let (t, df, p) = g
                .t_test
                .map(|t| (t.t.to_string(), t.df.to_string(), t.p.to_string()))
                .unwrap_or_default();
            let sd = |x: f64, defined: bool| {
                if !defined {
                    String::new()
                } else {
                    x.to_string()
                }
            };
            w.write_record([
                g.label.clone(),
                g.target_g.map(|t| t.to_string()).unwrap_or_default(),
                g.mass_g.n.to_string(),
                g.mass_g.mean.to_string(),
                sd(g.mass_g.sd, g.mass_sd_defined()),
                g.mass_g.min.to_string(),
                g.mass_g.max.to_string(),
                g.error_pct.mean.to_string(),
                sd(g.error_pct.sd, g.sd_defined()),
                t,
                df,
                p,
                g.target_min_g.to_string(),
                g.target_max_g.to_string(),
                g.error_g.mean.to_string(),
                sd(g.error_g.sd, g.sd_defined()),
                g.error_g.min.to_string(),
                g.error_g.max.to_string(),
            ])
            .map_err(io)?;
        }
        w.flush().map_err(io)
    } else {
        out.write_all(report::accuracy_text(r).as_bytes())
            .map_err(io)
    }
}

fn write_rows<T: serde::Serialize>(
    rows: &[T],
    select: &TagFormat,
    out: &mut dyn Write,
    text: impl Fn(&T) -> String,
) -> Result<(), LedgerError> {
    if select.json {
        serde_json::to_writer_pretty(&mut *out, rows).map_err(io)?;
        writeln!(out).map_err(io)
    } else if select.csv {
        let mut w = csv::Writer::from_writer(&mut *out);
        for r in rows {
            w.serialize(r).map_err(io)?;
        }
        w.flush().map_err(io)
    } else {
        for r in rows {
            writeln!(out, "{}", text(r)).map_err(io)?;
        }
        Ok(())
    }
}

/// The text report's estimate, with what kind of number it is: `est   300.0 g` from
/// positions read throughout, `est ≤ 3259.5 g` for an upper bound, `est ~  450.0 g` with
/// `(plan)` or `(left open)` for the plan's mass and a feed recorded with its baffle left
/// open, `est ? 300.0 g` for a basis not recorded (a feed of a ledger before schema version
/// 4), and the time the position went unread where it did.
fn estimate_text(r: &FeedRow) -> String {
    let Some(est) = r.estimated_g else {
        return format!("est   {:>7} g", "-");
    };
    let unread = r
        .unread_ms
        .filter(|ms| *ms > 0.0)
        .map(|ms| format!(", position unread {ms:.0} ms"))
        .unwrap_or_default();
    match r.estimate_basis {
        Some(EstimateBasis::Positions) => format!("est   {est:>7.1} g"),
        Some(EstimateBasis::UpperBound) => {
            format!("est ≤ {est:>7.1} g  (upper bound{unread})")
        }
        Some(EstimateBasis::LeftOpen) => format!("est ~ {est:>7.1} g  (left open{unread})"),
        Some(EstimateBasis::Planned) => format!("est ~ {est:>7.1} g  (plan)"),
        None => format!("est ? {est:>7.1} g"),
    }
}

/// `ms` in `tz` as RFC 3339 with its UTC offset and milliseconds
/// (`2026-12-25T17:43:38.456+08:00`); the number itself if it is out of range.
fn rfc3339_local(ms: i64, tz: &jiff::tz::TimeZone) -> String {
    jiff::Timestamp::from_millisecond(ms)
        .map(|t| {
            t.to_zoned_datetime(tz.clone())
                .strftime("%Y-%m-%dT%H:%M:%S%.3f%:z")
                .to_string()
        })
        .unwrap_or_else(|_| ms.to_string())
}

/// An animal as `report roster` writes it: the ledger's roster row, with its daily
/// allowance worked out and the local times of its roster dates.
#[derive(Debug, serde::Serialize)]
struct RosterRow {
    tag: u64,
    name: String,
    class: &'static str,
    stage: &'static str,
    body_weight_kg: f64,
    profile: String,
    /// Ration per feed as the latest start's station file gave it (None: not known, a
    /// ledger before schema version 6 not started since).
    ration_g: Option<f64>,
    daily_allowance_g: f64,
    /// `explicit` (the file's `daily_allowance_g`) or `dry_matter_table`.
    allowance_from: &'static str,
    since_local: String,
    removed_local: Option<String>,
}

fn write_roster(
    store: &SqliteStore,
    rules: &Rules,
    r: &TagFormat,
    out: &mut dyn Write,
) -> Result<(), LedgerError> {
    let rows: Vec<RosterRow> = store
        .roster()?
        .into_iter()
        .filter(|a| r.tag.is_none_or(|t| t == a.tag))
        .map(|a| RosterRow {
            daily_allowance_g: rules.daily_allowance_g(&a),
            allowance_from: if a.daily_allowance_g.is_some() {
                "explicit"
            } else {
                "dry_matter_table"
            },
            since_local: rfc3339_local(a.since_wall_ms, &rules.tz),
            removed_local: a.removed_wall_ms.map(|ms| rfc3339_local(ms, &rules.tz)),
            tag: a.tag,
            name: a.name,
            class: a.class.as_str(),
            stage: a.stage.as_str(),
            body_weight_kg: a.body_weight_kg,
            profile: a.profile,
            ration_g: a.ration_g,
        })
        .collect();
    write_rows(&rows, r, out, |a| {
        let ration = a
            .ration_g
            .map_or("ration ?".to_string(), |g| format!("ration {g:>6.1} g"));
        let left = a
            .removed_local
            .as_deref()
            .map(|t| format!("  removed {t}"))
            .unwrap_or_default();
        format!(
            "{:<8} {:<14} {:<5} {:<20} {:>6.1} kg  {:<8} {}  allowance {:>7.1} g/day ({})  since {}{}",
            a.tag,
            a.name,
            a.class,
            a.stage,
            a.body_weight_kg,
            a.profile,
            ration,
            a.daily_allowance_g,
            a.allowance_from.replace('_', " "),
            a.since_local,
            left
        )
    })
}

/// A feed as `report feeds --json / --csv` write it: the stored row's columns, with the
/// local times (RFC 3339, with the offset) and the feeding day beside the epoch ms.
#[derive(Debug, serde::Serialize)]
struct FeedExport<'a> {
    feed_id: u64,
    tag: u64,
    animal: &'a str,
    profile: &'a str,
    pellet_class: &'a str,
    baffle_mm: f64,
    target_g: f64,
    predicted_g: f64,
    hold_ms: f64,
    intent_wall_ms: i64,
    /// `intent_wall_ms` in the ledger's zone.
    intent_local: String,
    /// The feeding day it counts on: recorded with the feed, or computed for an older row.
    feeding_day: String,
    /// Whether `feeding_day` was recorded with the feed (false: computed now).
    feeding_day_recorded: bool,
    outcome: Option<&'a str>,
    actual_hold_ms: Option<f64>,
    estimated_g: Option<f64>,
    measured_g: Option<f64>,
    closed_wall_ms: Option<i64>,
    closed_local: Option<String>,
    recovered: bool,
    recorded_intent_wall_ms: Option<i64>,
    recorded_closed_wall_ms: Option<i64>,
    estimate_basis: Option<EstimateBasis>,
    unread_ms: Option<f64>,
}

impl<'a> FeedExport<'a> {
    fn new(r: &'a FeedRow, rules: &Rules) -> Self {
        FeedExport {
            feed_id: r.feed_id,
            tag: r.tag,
            animal: &r.animal,
            profile: &r.profile,
            pellet_class: &r.pellet_class,
            baffle_mm: r.baffle_mm,
            target_g: r.target_g,
            predicted_g: r.predicted_g,
            hold_ms: r.hold_ms,
            intent_wall_ms: r.intent_wall_ms,
            intent_local: rfc3339_local(r.intent_wall_ms, &rules.tz),
            feeding_day: r.day(rules).to_string(),
            feeding_day_recorded: r.feeding_day.is_some(),
            outcome: r.outcome.as_deref(),
            actual_hold_ms: r.actual_hold_ms,
            estimated_g: r.estimated_g,
            measured_g: r.measured_g,
            closed_wall_ms: r.closed_wall_ms,
            closed_local: r.closed_wall_ms.map(|ms| rfc3339_local(ms, &rules.tz)),
            recovered: r.recovered,
            recorded_intent_wall_ms: r.recorded_intent_wall_ms,
            recorded_closed_wall_ms: r.recorded_closed_wall_ms,
            estimate_basis: r.estimate_basis,
            unread_ms: r.unread_ms,
        }
    }
}

/// Feeds as text (local times in the station's zone, named in a heading line), JSON or
/// CSV (epoch ms, and the local times with their offset and the feeding day).
fn write_feeds(
    rows: &[FeedRow],
    rules: &Rules,
    select: &TagFormat,
    out: &mut dyn Write,
) -> Result<(), LedgerError> {
    if select.json || select.csv {
        let export: Vec<FeedExport<'_>> = rows.iter().map(|r| FeedExport::new(r, rules)).collect();
        return write_rows(&export, select, out, |_| String::new());
    }
    writeln!(
        out,
        "times in {}; feeding days from the {:02}:{:02} reset",
        rules.tz.iana_name().unwrap_or("UTC"),
        rules.reset.hour(),
        rules.reset.minute()
    )
    .map_err(io)?;
    write_rows(rows, select, out, |r| {
        let opt = |v: Option<f64>| v.map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into());
        format!(
            "#{:<6} {} tag {:<6} {:<10} target {:>7.1} g  predicted {:>7.1} g  {:<12} hold {:>7} ms  measured {:>7} g  {}{}{}",
            r.feed_id,
            jiff::Timestamp::from_millisecond(r.intent_wall_ms)
                // Milliseconds always, three digits: jiff's own display drops trailing
                // zeros (`13:43:00.98`, `13:43:00`), which broke the columns.
                .map(|t| t
                    .to_zoned_datetime(rules.tz.clone())
                    .strftime("%Y-%m-%dT%H:%M:%S%.3f")
                    .to_string())
                .unwrap_or_else(|_| r.intent_wall_ms.to_string()),
            r.tag,
            r.profile,
            r.target_g,
            r.predicted_g,
            r.outcome.as_deref().unwrap_or("OPEN"),
            opt(r.actual_hold_ms),
            opt(r.measured_g),
            estimate_text(r),
            if r.recovered {
                "  (recovered at start-up)"
            } else {
                ""
            },
            moved_text_of_feed(r, &rules.tz)
        )
    })
}

/// `report feeds`' note on a feed a clock correction moved: the stamps that moved, each
/// with the time the station recorded (`start recorded at ...`, `end recorded at ...`, or
/// both); empty for a feed never moved. A feed during which the clock stepped has only the
/// stamp ahead moved (its end for a step forward, its start for one back), so the note
/// names that one: before, it named the recorded start whatever had moved, and for a feed
/// whose end alone moved gave the time shown beside it.
fn moved_text_of_feed(r: &FeedRow, tz: &jiff::tz::TimeZone) -> String {
    // A correction copies both recorded stamps when it first moves the feed.
    let Some(recorded_intent) = r.recorded_intent_wall_ms else {
        return String::new();
    };
    let mut moved = Vec::new();
    if recorded_intent != r.intent_wall_ms {
        moved.push(format!(
            "start recorded at {}",
            retime::fmt_time(recorded_intent, tz)
        ));
    }
    if let Some(end) = r.recorded_closed_wall_ms
        && Some(end) != r.closed_wall_ms
    {
        moved.push(format!("end recorded at {}", retime::fmt_time(end, tz)));
    }
    if moved.is_empty() {
        // Not left by the tools (an undo that puts both back clears the copy), but say
        // nothing false if a file holds it.
        return String::new();
    }
    format!("  (moved by a clock correction; {})", moved.join(", "))
}

/// `ledger` arguments: the ledger's maintenance tools.
#[derive(Debug, Clone, clap::Args)]
pub struct LedgerArgs {
    /// Station configuration file whose ledger to use (default: the simulated station).
    /// The binary reads the ledger's path from it; the tools repeat it in the commands they
    /// suggest.
    #[arg(long, global = true, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(subcommand)]
    pub command: LedgerCommand,
}

/// The ledger's maintenance tools: feeds recorded while the wall clock was ahead, and their
/// correction ([`crate::retime`]).
#[derive(Debug, Clone, clap::Subcommand)]
pub enum LedgerCommand {
    /// Feeds dated after the clock now (recorded while it was ahead: the station refuses to
    /// feed until the clock passes them), and the shifts that would bring them back. Only
    /// reads; safe while the station runs.
    Future {
        /// JSON output.
        #[arg(long)]
        json: bool,
    },
    /// Moves feeds recorded by a clock that was ahead back by the clock's error, keeping
    /// the recorded times and recording the correction. Shows what it would do unless
    /// `--apply`; with `--apply` the station must be stopped.
    Retime(RetimeArgs),
    /// Undoes a correction: its feeds go back to where it found them (as a new correction).
    /// Shows what it would do unless `--apply`; with `--apply` the station must be stopped.
    Undo {
        /// The correction's number (`feedstation ledger corrections`).
        id: i64,
        #[command(flatten)]
        who: Who,
        /// Write it (default: show what would be done and change nothing). Needs --reason.
        #[arg(long, requires = "reason")]
        apply: bool,
    },
    /// The clock corrections recorded in the ledger.
    Corrections {
        /// JSON output.
        #[arg(long)]
        json: bool,
    },
}

/// Who makes a correction, and why: recorded with it.
#[derive(Debug, Clone, clap::Args)]
pub struct Who {
    /// Who makes it (default: $SUDO_USER, else $USER, else $LOGNAME, else "unknown").
    #[arg(long, value_name = "NAME")]
    pub by: Option<String>,
    /// Why, in a few words (e.g. "RTC fault, NTP stepped the clock back 365 days"). Needed
    /// with --apply: the audit record must say why.
    #[arg(long, value_name = "TEXT", value_parser = reason_text)]
    pub reason: Option<String>,
}

/// A `--reason`: not blank.
fn reason_text(text: &str) -> Result<String, String> {
    if text.trim().is_empty() {
        Err("the reason must say why, in a few words (it is recorded with the correction)".into())
    } else {
        Ok(text.to_string())
    }
}

impl Who {
    /// The reason, refused before anything is locked or written when an `--apply` has none
    /// (it was recorded as "").
    fn reason_for(&self, db_path: &Path, apply: bool) -> Result<String, LedgerError> {
        match &self.reason {
            Some(r) if !r.trim().is_empty() => Ok(r.clone()),
            _ if !apply => Ok(String::new()),
            r => Err(LedgerError::retime(
                db_path,
                crate::retime::RetimeError::BadArgument {
                    flag: "--reason".into(),
                    text: r.clone().unwrap_or_default(),
                    why: "--apply needs --reason TEXT: why the correction is made, recorded \
                          with it (e.g. --reason \"RTC fault, NTP stepped the clock back\")"
                        .into(),
                },
            )),
        }
    }
}

/// `ledger retime` arguments. Times are local times in the ledger's time zone
/// (`2027-12-24T06:00`, `2027-12-24 06:00:05`) or carry an offset (`2027-12-23T22:00:00Z`,
/// `2027-12-24 06:00:00 +08:00`, the form the commands print).
#[derive(Debug, Clone, clap::Args)]
#[command(group(clap::ArgGroup::new("how").required(true).args(["shift", "first_at"])))]
pub struct RetimeArgs {
    /// The first feed to move: feeds decided (intent time, as recorded) at or after this.
    #[arg(long, value_name = "TIME")]
    pub from: String,
    /// The last feed to move: decided at or before this (default: every later feed).
    #[arg(long, value_name = "TIME")]
    pub to: Option<String>,
    /// How far back to move them, negative: the clock's error, e.g. -365d, -8760h,
    /// "-1d 2h 30m" (units d, h, m, s, ms).
    #[arg(long, value_name = "DURATION", allow_hyphen_values = true)]
    pub shift: Option<String>,
    /// Or: when the first selected time stamp really was (the first feed's intent, or the
    /// end of a feed the clock stepped during); the shift follows from it.
    #[arg(long, value_name = "TIME")]
    pub first_at: Option<String>,
    #[command(flatten)]
    pub who: Who,
    /// Write it (default: show what would be done and change nothing). Needs --reason.
    #[arg(long, requires = "reason")]
    pub apply: bool,
}

/// Runs a `ledger` tool on the ledger at `db_path` by the system clock, writing to stdout.
pub fn run_ledger(args: LedgerArgs, db_path: &Path) -> Result<(), LedgerError> {
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    run_ledger_to(
        args,
        db_path,
        jiff::Timestamp::now().as_millisecond(),
        &mut out,
    )
}

/// Takes the lock file of the ledger at `db_path` ([`crate::lock::ledger_lock_path`]) for a
/// tool that writes it, `what` saying which (for the refusal of a station started
/// meanwhile): [`LedgerError::Locked`] while a station runs on the ledger, whatever path its
/// station file names it by, or another tool writes it. A ledger that does not exist gets no
/// lock file (the tool refuses it next); a lock that cannot be made (a directory this user
/// may not write, where SQLite cannot write the ledger either) is logged, and SQLite's
/// exclusive lock is what refuses a writer beside the tool.
pub fn lock_for_writing(
    db_path: &Path,
    what: &str,
) -> Result<Option<crate::lock::LockFile>, LedgerError> {
    use crate::lock::{LockError, LockFile, ledger_lock_path};
    if !db_path.is_file() {
        return Ok(None);
    }
    let lock = ledger_lock_path(db_path).map_err(|error| LedgerError::Io {
        path: db_path.to_path_buf(),
        during: "finding the ledger's lock file".into(),
        error,
    })?;
    match LockFile::acquire(&lock, what) {
        Ok(held) => Ok(Some(held)),
        Err(LockError::Held { lock, holder }) => Err(LedgerError::Locked {
            path: db_path.to_path_buf(),
            lock,
            holder,
        }),
        Err(e @ LockError::Io { .. }) => {
            tracing::warn!("{e}; going on without the ledger's lock file");
            Ok(None)
        }
    }
}

/// The login name a correction is recorded under when `--by` is not given: the first of
/// `$SUDO_USER`, `$USER` and `$LOGNAME` that is set and not empty, else `unknown` (a
/// service or container environment may set none; the correction is still recorded).
fn operator(who: &Who) -> String {
    who.by
        .clone()
        .or_else(|| {
            ["SUDO_USER", "USER", "LOGNAME"]
                .into_iter()
                .find_map(|v| std::env::var(v).ok().filter(|s| !s.is_empty()))
        })
        .unwrap_or_else(|| "unknown".into())
}

/// Runs a `ledger` tool with the clock at `now_ms`, writing to `out` (for tests and other
/// front ends). `future`, `corrections` and the dry runs open the ledger read-only; an
/// `--apply` first takes the ledger's lock file ([`lock_for_writing`]: refused at once,
/// naming the holder's pid, while a station runs on the ledger or another tool writes it),
/// then holds the file exclusively ([`SqliteStore::open_exclusive`]: refused while any
/// process has it open, a report too) and migrates an older schema with the correction, in
/// its transaction (a refused one leaves the file as it was).
pub fn run_ledger_to(
    args: LedgerArgs,
    db_path: &Path,
    now_ms: i64,
    out: &mut dyn Write,
) -> Result<(), LedgerError> {
    let writes = match &args.command {
        LedgerCommand::Retime(r) if r.apply => Some("retime"),
        LedgerCommand::Undo { apply: true, .. } => Some("undo"),
        _ => None,
    };
    // The reason first: an --apply without one is refused before the lock is taken.
    let reason = match &args.command {
        LedgerCommand::Retime(r) => r.who.reason_for(db_path, r.apply)?,
        LedgerCommand::Undo { who, apply, .. } => who.reason_for(db_path, *apply)?,
        _ => String::new(),
    };
    // Held until the tool is done.
    let _lock = match writes {
        Some(tool) => lock_for_writing(db_path, &crate::lock::tool_holder(tool))?,
        None => None,
    };
    let mut store = if writes.is_some() {
        SqliteStore::open_exclusive(db_path)?
    } else {
        SqliteStore::open_read_only(db_path)?
    };
    let tz = report_rules(&store)?.tz;
    let zone = tz.iana_name().unwrap_or("UTC").to_string();
    // With --json, standard output is the JSON alone: no header line before it.
    let json = match &args.command {
        LedgerCommand::Future { json } | LedgerCommand::Corrections { json } => *json,
        _ => false,
    };
    if !json {
        writeln!(
            out,
            "ledger {} (times in {zone}); clock now {}",
            db_path.display(),
            retime::fmt_time(now_ms, &tz)
        )
        .map_err(io)?;
    }
    let cmd = Suggest {
        config: args.config.as_deref(),
    };
    match args.command {
        LedgerCommand::Future { json } => {
            let a = retime::ahead(&store.feed_times()?, now_ms).with_steps(&store.clock_steps()?);
            let roster: Vec<RosterDate> = store
                .roster_since()?
                .into_iter()
                .filter(|&(_, since_ms)| since_ms > now_ms)
                .map(|(tag, since_ms)| RosterDate { tag, since_ms })
                .collect();
            if json {
                /// `future --json`: the clock it compared with and the ledger's zone, with
                /// what it found.
                #[derive(serde::Serialize)]
                struct FutureJson<'a> {
                    now_ms: i64,
                    time_zone: &'a str,
                    #[serde(flatten)]
                    ahead: &'a retime::Ahead,
                    /// The animals on the roster since a time after the clock.
                    roster_after_clock: &'a [RosterDate],
                }
                let v = FutureJson {
                    now_ms,
                    time_zone: &zone,
                    ahead: &a,
                    roster_after_clock: &roster,
                };
                serde_json::to_writer_pretty(&mut *out, &v).map_err(io)?;
                return writeln!(out).map_err(io);
            }
            write_ahead(&a, &tz, now_ms, &cmd, out)?;
            write_roster_ahead(&roster, !a.feeds.is_empty(), &tz, &cmd, out)
        }
        LedgerCommand::Corrections { json } => {
            let cs = store.corrections()?;
            if json {
                serde_json::to_writer_pretty(&mut *out, &cs).map_err(io)?;
                return writeln!(out).map_err(io);
            }
            if cs.is_empty() {
                writeln!(out, "no clock correction recorded").map_err(io)?;
            }
            for c in &cs {
                writeln!(
                    out,
                    "correction {} at {} by {}: {} moved by {}{}{}{}",
                    c.id,
                    retime::fmt_time(c.applied_wall_ms, &tz),
                    c.operator,
                    moved_text(c),
                    retime::fmt_shift(c.shift_ms),
                    c.undoes
                        .map(|u| format!(", undoing correction {u}"))
                        .unwrap_or_default(),
                    c.undone_by
                        .map(|u| format!(", undone by correction {u}"))
                        .unwrap_or_default(),
                    if c.reason.is_empty() {
                        String::new()
                    } else {
                        format!(": {}", c.reason)
                    }
                )
                .map_err(io)?;
            }
            Ok(())
        }
        LedgerCommand::Retime(r) => {
            let from =
                retime::parse_time("--from", &r.from, &tz).map_err(|e| store.retime_err(e))?;
            let to =
                r.to.as_deref()
                    .map(|t| retime::parse_time("--to", t, &tz))
                    .transpose()
                    .map_err(|e| store.retime_err(e))?;
            let shift = match (&r.shift, &r.first_at) {
                (Some(s), _) => {
                    retime::ShiftSpec::By(retime::parse_shift(s).map_err(|e| store.retime_err(e))?)
                }
                (None, Some(t)) => retime::ShiftSpec::FirstAt(
                    retime::parse_time("--first-at", t, &tz).map_err(|e| store.retime_err(e))?,
                ),
                (None, None) => {
                    return Err(store.retime_err(retime::RetimeError::BadArgument {
                        flag: "--shift".into(),
                        text: String::new(),
                        why: "give --shift or --first-at".into(),
                    }));
                }
            };
            let sel = retime::Selection {
                from_ms: from,
                to_ms: to,
            };
            let plan = store.plan_retime(sel, shift, now_ms, &tz)?;
            write_plan(&plan, &tz, now_ms, "correction", false, out)?;
            let info = retime::CorrectionInfo {
                applied_wall_ms: now_ms,
                operator: operator(&r.who),
                reason: reason.clone(),
                from_ms: Some(from),
                to_ms: to,
                undoes: None,
            };
            finish(&mut store, &plan, &info, writes.is_some(), &cmd, out)
        }
        LedgerCommand::Undo { id, who, .. } => {
            let (c, plan) = store.plan_undo(id, &tz)?;
            write_plan(
                &plan,
                &tz,
                now_ms,
                &format!("undo of correction {id} (by {})", c.operator),
                true,
                out,
            )?;
            let info = retime::CorrectionInfo {
                applied_wall_ms: now_ms,
                operator: operator(&who),
                reason,
                from_ms: None,
                to_ms: None,
                undoes: Some(id),
            };
            finish(&mut store, &plan, &info, writes.is_some(), &cmd, out)
        }
    }
}

/// The `feedstation ledger ...` commands the tools suggest, with the `--config FILE` the
/// user gave (a command copied on a station must work on that station's ledger, not the
/// simulated default's).
struct Suggest<'a> {
    config: Option<&'a Path>,
}

impl Suggest<'_> {
    /// `feedstation ledger ARGS [--config FILE]`. The `--config` goes after the arguments
    /// (before an `--apply` the caller adds), so the `retime --from "..."` a script or
    /// technician looks for reads as it did without one.
    fn ledger(&self, args: &str) -> String {
        match self.config {
            // `--config=PATH`, one word: a path starting with `-` given as `--config -x`
            // is taken by the parser for an option.
            Some(c) => format!("feedstation ledger {args} --config={}", shell_word(c)),
            None => format!("feedstation ledger {args}"),
        }
    }

    /// `feedstation ledger retime --from "FROM" HOW [--config FILE]`, FROM in `tz`.
    fn retime(&self, from_ms: i64, tz: &jiff::tz::TimeZone, how: &str) -> String {
        self.ledger(&format!(
            "retime --from \"{}\" {how}",
            retime::fmt_time(from_ms, tz)
        ))
    }
}

/// `path` as one word for a POSIX shell: as it is when it holds only characters no shell
/// treats specially, else in single quotes (`'` as `'\''`), or as `$'...'` with `\xHH`
/// escapes when it holds control characters or is not UTF-8 (bash, zsh, ksh).
fn shell_word(path: &Path) -> String {
    let bytes = path.as_os_str().as_encoded_bytes();
    let plain = |b: &u8| b.is_ascii_alphanumeric() || b"_-./,:@%+".contains(b);
    if !bytes.is_empty() && bytes.iter().all(plain) {
        return String::from_utf8_lossy(bytes).into_owned();
    }
    match std::str::from_utf8(bytes) {
        Ok(s) if !s.chars().any(char::is_control) => format!("'{}'", s.replace('\'', r"'\''")),
        _ => {
            let mut w = String::from("$'");
            for &b in bytes {
                match b {
                    b'\'' | b'\\' => {
                        w.push('\\');
                        w.push(b as char);
                    }
                    0x20..=0x7e => w.push(b as char),
                    _ => w.push_str(&format!("\\x{b:02x}")),
                }
            }
            w.push('\'');
            w
        }
    }
}

/// What a recorded correction moved, for `ledger corrections`: `feeds 1 to 2 (2)`, with
/// `and 3 roster dates` when it moved roster dates too (a correction of feeds moves the
/// roster dates after the clock with them; before, only its feeds were listed), or
/// `roster dates alone (2)`.
fn moved_text(c: &retime::Correction) -> String {
    match (c.feeds, c.roster_dates) {
        (0, r) => format!("roster dates alone ({r})"),
        (n, 0) => format!("feeds {} to {} ({n})", c.first_feed_id, c.last_feed_id),
        (n, r) => format!(
            "feeds {} to {} ({n}) and {}",
            c.first_feed_id,
            c.last_feed_id,
            count(r as usize, "roster date")
        ),
    }
}

/// Applies a shown plan, or says that nothing was changed.
fn finish(
    store: &mut SqliteStore,
    plan: &retime::Plan,
    info: &retime::CorrectionInfo,
    apply: bool,
    cmd: &Suggest<'_>,
    out: &mut dyn Write,
) -> Result<(), LedgerError> {
    if !apply {
        return writeln!(
            out,
            "dry run: nothing was changed; add --apply --reason TEXT to write it (TEXT: why, recorded with it; stop the station first: systemctl stop feedstation)"
        )
        .map_err(io);
    }
    let id = store.apply_correction(plan, info)?;
    // An undo cannot itself be undone (`RetimeError::UndoOfUndo`): no command for it.
    let undo = match info.undoes {
        Some(_) => String::new(),
        None => format!(
            "; undo: `{} --apply --reason <WHY>`",
            cmd.ledger(&format!("undo {id}"))
        ),
    };
    writeln!(
        out,
        "recorded as correction {id} by {}: {} moved by {}, their recorded times kept (`{}`{undo}); now start the station again (systemctl start feedstation; one started while the tool wrote has waited for it and starts by itself)",
        info.operator,
        match (plan.moves.len(), plan.roster.len()) {
            (n, 0) => count(n, "feed"),
            (0, r) => count(r, "roster date"),
            (n, r) => format!("{} and {}", count(n, "feed"), count(r, "roster date")),
        },
        retime::fmt_shift(plan.shift_ms),
        cmd.ledger("corrections")
    )
    .map_err(io)
}

fn feed_line(f: &retime::FeedTimes, tz: &jiff::tz::TimeZone) -> String {
    format!(
        "#{:<6} tag {:<6} decided {}  {}",
        f.feed_id,
        f.tag,
        retime::fmt_time(f.intent_ms, tz),
        f.closed_ms
            .map(|c| format!("ended {}", retime::fmt_time(c, tz)))
            .unwrap_or_else(|| "open".into())
    )
}

/// Shows a plan under the heading `what`; `undo`: the plan of an undo, whose unmoved stamps
/// are those the undone correction did not move (a correction's are not after the clock).
fn write_plan(
    plan: &retime::Plan,
    tz: &jiff::tz::TimeZone,
    now_ms: i64,
    what: &str,
    undo: bool,
    out: &mut dyn Write,
) -> Result<(), LedgerError> {
    match (plan.moves.first(), plan.moves.last()) {
        (Some(first), Some(last)) => writeln!(
            out,
            "{what}: feeds {} to {} ({}), moved by {}",
            first.feed.feed_id,
            last.feed.feed_id,
            plan.moves.len(),
            retime::fmt_shift(plan.shift_ms)
        ),
        _ if !plan.roster.is_empty() => writeln!(
            out,
            "{what}: no feed; the roster dates after the clock, moved by {}",
            retime::fmt_shift(plan.shift_ms)
        ),
        _ => return Ok(()),
    }
    .map_err(io)?;
    if let Some(b) = &plan.before {
        writeln!(out, "  {}  (the feed before; not moved)", feed_line(b, tz)).map_err(io)?;
    }
    let unmoved = if undo {
        "not moved: the correction did not move it"
    } else {
        "not moved: not after the clock"
    };
    let change = |a: i64, b: i64| {
        if a == b {
            format!("{} ({unmoved})", retime::fmt_time(a, tz))
        } else {
            format!("{} -> {}", retime::fmt_time(a, tz), retime::fmt_time(b, tz))
        }
    };
    for m in &plan.moves {
        writeln!(
            out,
            "  #{:<6} tag {:<6} decided {}{}",
            m.feed.feed_id,
            m.feed.tag,
            change(m.feed.intent_ms, m.intent_ms),
            match (m.feed.closed_ms, m.closed_ms) {
                (Some(a), Some(b)) => format!(", ended {}", change(a, b)),
                _ => ", open".into(),
            }
        )
        .map_err(io)?;
    }
    if let Some(a) = &plan.after {
        writeln!(out, "  {}  (the feed after; not moved)", feed_line(a, tz)).map_err(io)?;
    }
    for r in &plan.roster {
        writeln!(
            out,
            "  tag {} on the roster since {} -> {}",
            r.tag,
            retime::fmt_time(r.since_ms, tz),
            retime::fmt_time(r.to_ms, tz)
        )
        .map_err(io)?;
    }
    if let Some(n) = plan.newest_after_ms {
        writeln!(
            out,
            "the ledger's newest feed would then be at {}: {}",
            retime::fmt_time(n, tz),
            if n <= now_ms {
                "not after the clock, so the station feeds again"
            } else {
                "after the clock, so the station goes on refusing to feed until the clock passes it"
            }
        )
        .map_err(io)?;
    }
    Ok(())
}

fn write_ahead(
    a: &retime::Ahead,
    tz: &jiff::tz::TimeZone,
    now_ms: i64,
    cmd: &Suggest<'_>,
    out: &mut dyn Write,
) -> Result<(), LedgerError> {
    let (Some(from), Some(newest)) = (a.from_ms, a.feeds.iter().map(|f| f.last_ms()).max()) else {
        return writeln!(out, "no feed is dated after the clock").map_err(io);
    };
    writeln!(
        out,
        "{} dated after the clock: recorded while it was ahead, or the clock is behind now (check it: timedatectl). The station refuses to feed until the clock passes {} (in {}).",
        match a.feeds.len() {
            1 => "1 feed is".to_string(),
            n => format!("{n} feeds are"),
        },
        retime::fmt_time(newest, tz),
        retime::fmt_shift(newest.saturating_sub(now_ms))
    )
    .map_err(io)?;
    if let Some(b) = &a.before {
        writeln!(out, "  {}  (the last feed before them)", feed_line(b, tz)).map_err(io)?;
    }
    for f in &a.feeds {
        writeln!(out, "  {}", feed_line(f, tz)).map_err(io)?;
    }
    writeln!(
        out,
        "If the clock was ahead when they were recorded, stop the station and move them back by the clock's error (the step in the time service's log: journalctl -u systemd-timesyncd, or chronyd's), or to when the first of them really happened:\n  {} --apply --reason <WHY>\n  {} --apply --reason <WHY>",
        cmd.retime(from, tz, "--shift <DURATION>"),
        cmd.retime(from, tz, "--first-at <TIME>"),
    )
    .map_err(io)?;
    for step in &a.clock_steps {
        writeln!(
            out,
            "The station saw its clock step forward by {} at {} (it read {} before): if that step was wrong, undoing it is\n  {} --apply --reason <WHY>",
            retime::fmt_shift(step.by_ms),
            retime::fmt_time(step.wall_ms, tz),
            retime::fmt_time(step.from_wall_ms, tz),
            cmd.retime(
                from,
                tz,
                &format!("--shift \"{}\"", retime::fmt_shift(-step.by_ms))
            ),
        )
        .map_err(io)?;
    }
    match (a.least_shift_ms, a.most_shift_ms) {
        (Some(least), Some(most)) if most <= least => writeln!(
            out,
            "A shift from {} (every time ahead at the clock now, and before the times recorded after it) to {} (the first of them at {}, the latest time recorded before it) keeps the feeds in order.",
            retime::fmt_shift(least),
            retime::fmt_shift(most),
            a.latest_right_ms.map(|t| retime::fmt_time(t, tz)).unwrap_or_default()
        ),
        (Some(least), Some(most)) => writeln!(
            out,
            "No single shift fits: bringing every time ahead to the clock and before the times recorded after it ({}) would put the first before {}, the latest time recorded before it ({} at most): check the clock, or correct them in parts with --to.",
            retime::fmt_shift(least),
            a.latest_right_ms.map(|t| retime::fmt_time(t, tz)).unwrap_or_default(),
            retime::fmt_shift(most)
        ),
        (Some(least), None) => writeln!(
            out,
            "A shift of {} or further back brings every time ahead to the clock now, and before the times recorded after it.",
            retime::fmt_shift(least)
        ),
        _ => Ok(()),
    }
    .map_err(io)?;
    writeln!(
        out,
        "Without --apply, retime shows what it would do and changes nothing."
    )
    .map_err(io)
}

/// An animal's roster date (`animals.since_wall_ms`), for `ledger future`.
#[derive(Debug, Clone, Copy, serde::Serialize)]
struct RosterDate {
    tag: u64,
    since_ms: i64,
}

/// `ledger future`'s part on the roster dates after the clock: they deny their animals
/// carry-over until the clock passes them; a correction moves them with the feeds ahead, or
/// alone when no feed is ahead.
fn write_roster_ahead(
    roster: &[RosterDate],
    feeds_ahead: bool,
    tz: &jiff::tz::TimeZone,
    cmd: &Suggest<'_>,
    out: &mut dyn Write,
) -> Result<(), LedgerError> {
    let Some(first) = roster.iter().map(|r| r.since_ms).min() else {
        return Ok(());
    };
    writeln!(
        out,
        "{} on the roster since a time after the clock (put on while it was ahead, or the clock is behind now): no carry-over is given before it.",
        match roster.len() {
            1 => "1 animal is".to_string(),
            n => format!("{n} animals are"),
        }
    )
    .map_err(io)?;
    for r in roster {
        writeln!(
            out,
            "  tag {} on the roster since {}",
            r.tag,
            retime::fmt_time(r.since_ms, tz)
        )
        .map_err(io)?;
    }
    if feeds_ahead {
        writeln!(
            out,
            "A correction of the feeds above moves these dates by its shift too (to the clock at the latest)."
        )
    } else {
        writeln!(
            out,
            "If the clock was ahead when they were put on, stop the station and move them back by the clock's error (to the clock at the latest):\n  {} --apply --reason <WHY>",
            cmd.retime(first, tz, "--shift <DURATION>")
        )
    }
    .map_err(io)
}

#[cfg(test)]
mod tests {
    use super::shell_word;
    use std::path::Path;

    #[test]
    fn paths_are_quoted_for_the_shell_only_when_they_need_it() {
        let w = |p: &str| shell_word(Path::new(p));
        assert_eq!(
            w("/etc/feedstation/station.toml"),
            "/etc/feedstation/station.toml"
        );
        assert_eq!(w("config/sim.toml"), "config/sim.toml");
        assert_eq!(w("/srv/my station.toml"), "'/srv/my station.toml'");
        assert_eq!(w("/srv/it's $HOME.toml"), r"'/srv/it'\''s $HOME.toml'");
        assert_eq!(w(""), "''");
        assert_eq!(w("/srv/a\nb.toml"), r"$'/srv/a\x0ab.toml'");
        #[cfg(unix)]
        {
            use std::os::unix::ffi::OsStrExt;
            let p = std::ffi::OsStr::from_bytes(b"/srv/\xff'.toml");
            assert_eq!(shell_word(Path::new(p)), r"$'/srv/\xff\'.toml'");
        }
    }
}
