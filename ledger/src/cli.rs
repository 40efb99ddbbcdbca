//! `feedstation report ...`: the ledger's report subcommands.
//!
//! The binary embeds [`ReportArgs`] and calls [`run`] with the database path from the
//! station configuration. Dates are feeding days (local date of the day's start, in the
//! time zone and with the reset time the daemon saved in the ledger; UTC and 00:00 if it
//! never did), both ends inclusive.

use crate::LedgerError;
use crate::report::{self, GroupBy};
use crate::rules::Rules;
use crate::store::{FeedFilter, FeedRow, SqliteStore};
use std::io::Write;
use std::path::{Path, PathBuf};

/// `report` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct ReportArgs {
    #[command(subcommand)]
    pub command: ReportCommand,
}

/// Date range, tag and output format shared by the reports.
#[derive(Debug, Clone, clap::Args)]
pub struct Select {
    /// First feeding day, YYYY-MM-DD (default: the first feed).
    #[arg(long)]
    pub from: Option<String>,
    /// Last feeding day, YYYY-MM-DD, inclusive (default: today).
    #[arg(long)]
    pub to: Option<String>,
    /// Only this ear tag.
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
}

/// Runs a report on the ledger at `db_path`, writing to stdout.
pub fn run(args: ReportArgs, db_path: &Path) -> Result<(), LedgerError> {
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    run_to(args, db_path, &mut out)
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

fn io(e: std::io::Error) -> LedgerError {
    LedgerError::Output(e.to_string())
}

/// Runs a report, writing to `out` (for tests and other front ends).
pub fn run_to(args: ReportArgs, db_path: &Path, out: &mut dyn Write) -> Result<(), LedgerError> {
    if let ReportCommand::Accuracy {
        summary_csv: Some(csv_path),
        select,
        ..
    } = &args.command
    {
        let r = report::accuracy_from_summary_csv(csv_path)?;
        return write_accuracy(&r, select, out);
    }
    let store = SqliteStore::open_read_only(db_path)?;
    let rules = report_rules(&store)?;
    let (ReportCommand::Feeds(select)
    | ReportCommand::Intake(select)
    | ReportCommand::Accuracy { select, .. }) = &args.command;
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
    let filter = FeedFilter {
        from_ms: from.map(|d| rules.day_start_ms(d)),
        to_ms: to.map(|d| rules.day_end_ms(d)),
        tag: select.tag,
    };
    match &args.command {
        ReportCommand::Feeds(select) => {
            let rows = store.feeds(&filter)?;
            write_feeds(&rows, &rules, select, out)
        }
        ReportCommand::Accuracy { select, by, .. } => {
            let rows = store.feeds(&filter)?;
            write_accuracy(&report::accuracy(&rows, *by), select, out)
        }
        ReportCommand::Intake(select) => {
            let rows = intake_rows(&store, &rules, &filter, from, to)?;
            write_rows(&rows, select, out, |r| {
                format!(
                    "{:<8} {:<14} {}  {:>3} feeds  {:>8.1} g of {:>8.1} g (carry {:>6.1} g)  {:>5.1} %",
                    r.tag,
                    r.name,
                    r.day,
                    r.feeds,
                    r.fed_g,
                    r.allowance_g,
                    r.carry_over_g,
                    r.pct_of_allowance
                )
            })
        }
    }
}

/// The intake rows of `[from, to]` (default: the first feeding day in the ledger, today).
fn intake_rows(
    store: &SqliteStore,
    rules: &Rules,
    filter: &FeedFilter,
    from: Option<jiff::civil::Date>,
    to: Option<jiff::civil::Date>,
) -> Result<Vec<report::IntakeRow>, LedgerError> {
    let roster = store.roster()?;
    // Yesterday's intake is needed for carry-over into the first day.
    let mut wide = filter.clone();
    wide.from_ms = from.map(|d| rules.day_start_ms(d.yesterday().unwrap_or(d)));
    let rows = store.feeds(&wide)?;
    let now_day = rules.feeding_day(jiff::Timestamp::now().as_millisecond());
    let first = rows
        .iter()
        .map(|r| rules.feeding_day(r.intent_wall_ms))
        .min()
        .unwrap_or(now_day);
    let from = from.unwrap_or(first);
    let to = to.unwrap_or(now_day.max(from));
    let days = to.since(from).map(|s| s.get_days()).unwrap_or(0);
    if days > 3660 {
        return Err(LedgerError::Report(format!(
            "--from {from} --to {to}: more than 10 years of days"
        )));
    }
    Ok(report::intake(rules, &roster, &rows, from, to, filter.tag))
}

/// Today's intake per animal against its allowance (the feeding day now, in the ledger's
/// time zone and reset time), read from the ledger at `db_path` without writing to it.
pub fn intake_today(db_path: &Path) -> Result<Vec<report::IntakeRow>, LedgerError> {
    let store = SqliteStore::open_read_only(db_path)?;
    let rules = report_rules(&store)?;
    let today = rules.feeding_day(jiff::Timestamp::now().as_millisecond());
    let filter = FeedFilter {
        from_ms: Some(rules.day_start_ms(today)),
        to_ms: Some(rules.day_end_ms(today)),
        tag: None,
    };
    intake_rows(&store, &rules, &filter, Some(today), Some(today))
}

fn write_accuracy(
    r: &report::AccuracyReport,
    select: &Select,
    out: &mut dyn Write,
) -> Result<(), LedgerError> {
    if select.json {
        serde_json::to_writer_pretty(&mut *out, r)
            .map_err(|e| LedgerError::Output(e.to_string()))?;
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
        ])
        .map_err(|e| LedgerError::Output(e.to_string()))?;
        for g in &r.groups {
            let (t, df, p) = g
                .t_test
                .map(|t| (t.t.to_string(), t.df.to_string(), t.p.to_string()))
                .unwrap_or_default();
            w.write_record([
                g.label.clone(),
                g.target_g.to_string(),
                g.mass_g.n.to_string(),
                g.mass_g.mean.to_string(),
                g.mass_g.sd.to_string(),
                g.mass_g.min.to_string(),
                g.mass_g.max.to_string(),
                g.error_pct.mean.to_string(),
                g.error_pct.sd.to_string(),
                t,
                df,
                p,
            ])
            .map_err(|e| LedgerError::Output(e.to_string()))?;
        }
        w.flush().map_err(io)
    } else {
        out.write_all(report::accuracy_text(r).as_bytes())
            .map_err(io)
    }
}

fn write_rows<T: serde::Serialize>(
    rows: &[T],
    select: &Select,
    out: &mut dyn Write,
    text: impl Fn(&T) -> String,
) -> Result<(), LedgerError> {
    if select.json {
        serde_json::to_writer_pretty(&mut *out, rows)
            .map_err(|e| LedgerError::Output(e.to_string()))?;
        writeln!(out).map_err(io)
    } else if select.csv {
        let mut w = csv::Writer::from_writer(&mut *out);
        for r in rows {
            w.serialize(r)
                .map_err(|e| LedgerError::Output(e.to_string()))?;
        }
        w.flush().map_err(io)
    } else {
        for r in rows {
            writeln!(out, "{}", text(r)).map_err(io)?;
        }
        Ok(())
    }
}

/// Feeds as text (local times in the station's zone), JSON or CSV (epoch ms).
fn write_feeds(
    rows: &[FeedRow],
    rules: &Rules,
    select: &Select,
    out: &mut dyn Write,
) -> Result<(), LedgerError> {
    write_rows(rows, select, out, |r| {
        let opt = |v: Option<f64>| v.map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into());
        format!(
            "#{:<6} {} tag {:<6} {:<10} target {:>7.1} g  predicted {:>7.1} g  {:<12} hold {:>7} ms  est {:>7} g  measured {:>7} g{}",
            r.feed_id,
            jiff::Timestamp::from_millisecond(r.intent_wall_ms)
                .map(|t| t.to_zoned_datetime(rules.tz.clone()).datetime().to_string())
                .unwrap_or_else(|_| r.intent_wall_ms.to_string()),
            r.tag,
            r.profile,
            r.target_g,
            r.predicted_g,
            r.outcome.as_deref().unwrap_or("OPEN"),
            opt(r.actual_hold_ms),
            opt(r.estimated_g),
            opt(r.measured_g),
            if r.recovered {
                "  (recovered at start-up)"
            } else {
                ""
            }
        )
    })
}
