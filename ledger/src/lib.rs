//! The feed ledger and the daily-allowance ration policy of a feeding station.
//!
//! - [`store`]: [`SqliteStore`], the SQLite implementation of `plc::ledger::FeedStore`
//!   (WAL, versioned migrations, durable intents, events and alarms, roster, start-up
//!   recovery of feeds left open by a crash), and [`UnavailableStore`] for a ledger that
//!   could not be opened (every write fails with the reason, so no feed starts).
//! - [`config`]: [`LedgerConfig`], the `[ledger]` section of a station file, and its checks.
//! - [`drymatter`]: the dry-matter intake table (NRC 1985) behind computed allowances.
//! - [`rules`]: pure functions for feeding days, meal windows, allowances and carry-over.
//! - [`policy`]: [`DailyAllowancePolicy`], the in-memory `plc::rations::RationPolicy`.
//! - [`stats`]: descriptive statistics, one-sample t-test, one-way ANOVA, Tukey's HSD.
//! - [`report`], [`cli`]: the `feeds`, `intake` and `accuracy` reports.
//! - [`startup`]: the daemon's start-up sequence over the ledger, in one call.
//! - [`retime`]: corrections of feeds recorded by a clock that was ahead (`feedstation
//!   ledger future / retime / undo / corrections`): the recorded times kept, every
//!   correction recorded, feeds never reordered, refused while the daemon has the ledger.
//! - [`lock`]: the ledger's lock file (`<ledger>.lock`, a kernel `flock`): one station, or
//!   one writing tool, per ledger file, whatever path names it.
//!
//! See `docs/ledger.md` for the schema, the allowance rules and where the accuracy report
//! differs from the seed paper.

pub mod cli;
pub mod config;
pub mod drymatter;
pub mod lock;
pub mod policy;
pub mod report;
pub mod retime;
pub mod rules;
pub mod startup;
pub mod stats;
pub mod store;

pub use config::{AnimalClass, AnimalConfig, LedgerConfig, MealWindowConfig, SeedSource, Stage};
pub use policy::DailyAllowancePolicy;
pub use store::{FeedRow, RecoveredFeed, RosterEntry, SqliteStore, UnavailableStore};

use std::path::PathBuf;

/// Everything that can go wrong in the ledger crate. Messages name the file, the operation
/// and, for configuration, the field.
#[derive(Debug, thiserror::Error)]
pub enum LedgerError {
    /// A SQLite call failed; `hint` says what it usually means for the operator.
    ///
    /// The SQLite error is part of the message and not also the error's `source()`: the
    /// binary prints an error with its chain (`{e:#}`), which repeated it.
    #[error("ledger {}: {during}: {error}{hint}", path.display())]
    Sqlite {
        path: PathBuf,
        during: String,
        hint: String,
        error: Box<rusqlite::Error>,
    },
    /// The file is not a usable SQLite database.
    #[error("ledger {}: corrupt or not a SQLite database ({detail}); move it aside to start a new ledger", path.display())]
    Corrupt { path: PathBuf, detail: String },
    /// The database could only be opened read-only.
    #[error("ledger {}: database is read-only (file or directory permissions, or a read-only mount); feeds cannot be recorded", path.display())]
    ReadOnly { path: PathBuf },
    /// The file was written by a newer program.
    #[error("ledger {}: schema version {found} is newer than this program's {known}", path.display())]
    SchemaTooNew {
        path: PathBuf,
        found: i64,
        known: i64,
    },
    /// A file-system operation failed.
    /// (The I/O error is in the message only, as for [`LedgerError::Sqlite`].)
    #[error("ledger {}: {during}: {error}", path.display())]
    Io {
        path: PathBuf,
        during: String,
        error: std::io::Error,
    },
    /// The configuration is invalid; each entry names the field.
    #[error("invalid [ledger] configuration: {}", .0.join("; "))]
    Config(Vec<String>),
    /// A stored record cannot be decoded.
    #[error("ledger {}: bad record: {detail}", path.display())]
    BadRecord { path: PathBuf, detail: String },
    /// Another process has the ledger open (the station daemon, a report): a maintenance
    /// tool that writes refuses to run beside it.
    #[error("ledger {}: in use by another process (the station daemon, or a report still running); stop the station first (`systemctl stop feedstation`) and run the command again; nothing was changed", path.display())]
    InUse { path: PathBuf },
    /// Another process holds the ledger's lock file ([`lock::ledger_lock_path`]): a station
    /// running on it, or another tool writing it.
    #[error("ledger {}: in use by another process, feedstation{} holding {}; {}; nothing was changed", path.display(), holder.describe(), lock.display(), holder.advice())]
    Locked {
        path: PathBuf,
        lock: PathBuf,
        holder: lock::Holder,
    },
    /// A clock correction was refused (`feedstation ledger retime` / `undo`); nothing was
    /// changed.
    /// `refused` is boxed (the error would be large), and the message carries it whole, so
    /// it is not also given as the error's source (a `{:#}` chain would print it twice).
    #[error("ledger {}: {refused}; nothing was changed", path.display())]
    Retime {
        path: PathBuf,
        refused: Box<retime::RetimeError>,
    },
    /// A report argument is invalid (dates, tags).
    #[error("report: {0}")]
    Report(String),
    /// Writing a report failed (the I/O error kept as the source: `main` tells a reader that
    /// went away, `BrokenPipe`, from a full disk).
    #[error("report output: {0}")]
    Output(#[source] std::io::Error),
}

impl LedgerError {
    /// A refused clock correction of the ledger at `path` ([`LedgerError::Retime`]).
    pub fn retime(path: &std::path::Path, source: retime::RetimeError) -> Self {
        LedgerError::Retime {
            path: path.to_path_buf(),
            refused: Box::new(source),
        }
    }
}

impl From<LedgerError> for plc::ledger::StoreError {
    fn from(e: LedgerError) -> Self {
        plc::ledger::StoreError(e.to_string())
    }
}
