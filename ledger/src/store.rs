//! [`SqliteStore`]: the SQLite ledger behind `plc::ledger::FeedStore`.
//!
//! - WAL journal, `synchronous = FULL` on the connection: in WAL mode that fsyncs the WAL on
//!   every commit, so an intent is on disk before `record_intent` returns (with `NORMAL` a
//!   commit survives a process crash but not a power cut, which is the case a feeding
//!   station in a barn must survive). The cost is one fsync per record, paid on the writer
//!   thread, never by the scan; a station makes a few feeds a minute.
//! - Migrations in [`MIGRATIONS`], the applied count kept in `PRAGMA user_version`; a file
//!   with a newer version is refused rather than misread.
//! - Events (all kinds, as JSON) and alarms (raised/cleared) tables; the roster; settings
//!   (the `[ledger]` configuration, so reports know the time zone and reset time).
//! - [`SqliteStore::recover_open_feeds`]: at start-up, marks feeds left open as interrupted
//!   with an estimate and records an event for each.
//! - [`SqliteStore::open_exclusive`]: the maintenance tools' connection (clock corrections,
//!   [`crate::retime`]), refused while the daemon or any other process has the file open.
//!
//! Errors name the file and the operation, with a hint for disk-full, read-only and corrupt
//! files. [`UnavailableStore`] stands in when the ledger cannot be opened: every write fails
//! with the reason, so the program raises `LedgerFailed` and starts no feed.

use crate::LedgerError;
use crate::config::{AnimalClass, AnimalConfig, LedgerConfig, Stage};
use crate::rules::{self, Intake};
use plc::events::{Event, EventKind, FeedOutcome};
use plc::ledger::{EstimateBasis, FeedIntent, FeedResult, FeedStore, StoreError};
use rusqlite::{Connection, ErrorCode, OpenFlags, OptionalExtension, params};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Schema migrations, applied in order; `user_version` = number applied.
pub const MIGRATIONS: &[&str] = &[
    // 1: feeds, events, alarms, roster, settings.
    "CREATE TABLE feeds (
        feed_id        INTEGER PRIMARY KEY,
        tag            INTEGER NOT NULL,
        animal         TEXT NOT NULL,
        profile        TEXT NOT NULL,
        pellet_class   TEXT NOT NULL,
        baffle_mm      REAL NOT NULL,
        target_g       REAL NOT NULL,
        predicted_g    REAL NOT NULL,
        hold_ms        REAL NOT NULL,
        intent_wall_ms INTEGER NOT NULL,
        outcome        TEXT CHECK (outcome IN ('completed', 'aborted', 'interrupted')),
        actual_hold_ms REAL,
        estimated_g    REAL,
        measured_g     REAL,
        closed_wall_ms INTEGER,
        recovered      INTEGER NOT NULL DEFAULT 0
     );
     CREATE INDEX feeds_by_tag_time ON feeds (tag, intent_wall_ms);
     CREATE INDEX feeds_open ON feeds (feed_id) WHERE outcome IS NULL;
     CREATE TABLE events (
        id      INTEGER PRIMARY KEY AUTOINCREMENT,
        wall_ms INTEGER NOT NULL,
        t_ms    REAL NOT NULL,
        kind    TEXT NOT NULL,
        body    TEXT NOT NULL
     );
     CREATE INDEX events_by_time ON events (wall_ms);
     CREATE TABLE alarms (
        id      INTEGER PRIMARY KEY AUTOINCREMENT,
        wall_ms INTEGER NOT NULL,
        alarm   TEXT NOT NULL,
        action  TEXT NOT NULL CHECK (action IN ('raised', 'cleared')),
        detail  TEXT NOT NULL
     );
     CREATE TABLE animals (
        tag               INTEGER PRIMARY KEY,
        name              TEXT NOT NULL,
        class             TEXT NOT NULL,
        stage             TEXT NOT NULL,
        body_weight_kg    REAL NOT NULL,
        profile           TEXT NOT NULL,
        daily_allowance_g REAL,
        since_wall_ms     INTEGER NOT NULL,
        updated_wall_ms   INTEGER NOT NULL
     );
     CREATE TABLE settings (
        key   TEXT PRIMARY KEY,
        value TEXT NOT NULL
     );",
    // 2: clock corrections (`feedstation ledger retime`). `intent_wall_ms` and
    // `closed_wall_ms` stay the times everything counts by (the corrected ones);
    // `recorded_*` keep the times the station recorded, set by the first correction of a
    // feed and never changed after (NULL: never moved). `clock_corrections` records each
    // correction (who, when, the shift, the feeds), `feed_retimes` every feed it moved.
    "ALTER TABLE feeds ADD COLUMN recorded_intent_wall_ms INTEGER;
     ALTER TABLE feeds ADD COLUMN recorded_closed_wall_ms INTEGER;
     CREATE TABLE clock_corrections (
        id              INTEGER PRIMARY KEY AUTOINCREMENT,
        applied_wall_ms INTEGER NOT NULL,
        operator        TEXT NOT NULL,
        reason          TEXT NOT NULL,
        shift_ms        INTEGER NOT NULL,
        from_ms         INTEGER,
        to_ms           INTEGER,
        first_feed_id   INTEGER NOT NULL,
        last_feed_id    INTEGER NOT NULL,
        feeds           INTEGER NOT NULL,
        undoes          INTEGER REFERENCES clock_corrections (id),
        undone_by       INTEGER REFERENCES clock_corrections (id)
     );
     CREATE TABLE feed_retimes (
        correction_id      INTEGER NOT NULL REFERENCES clock_corrections (id),
        feed_id            INTEGER NOT NULL REFERENCES feeds (feed_id),
        old_intent_wall_ms INTEGER NOT NULL,
        new_intent_wall_ms INTEGER NOT NULL,
        old_closed_wall_ms INTEGER,
        new_closed_wall_ms INTEGER,
        PRIMARY KEY (correction_id, feed_id)
     );",
    // 3: a correction also moves the roster dates written by the clock that was ahead
    // (`animals.since_wall_ms` after the clock); `roster_retimes` records each, for `undo`.
    "CREATE TABLE roster_retimes (
        correction_id     INTEGER NOT NULL REFERENCES clock_corrections (id),
        tag               INTEGER NOT NULL,
        old_since_wall_ms INTEGER NOT NULL,
        new_since_wall_ms INTEGER NOT NULL,
        PRIMARY KEY (correction_id, tag)
     );",
    // 4: how a feed's estimate was made (`plc::ledger::EstimateBasis`) and how long its
    // position went unread, ms. Rows written before stay NULL: not known, not guessed.
    "ALTER TABLE feeds ADD COLUMN estimate_basis TEXT
        CHECK (estimate_basis IN ('positions', 'upper_bound', 'left_open', 'planned'));
     ALTER TABLE feeds ADD COLUMN unread_ms REAL;",
    // 5: roster history and each feed's feeding day. `animals.removed_wall_ms`: when the
    // animal left the configured roster (NULL: on it). `feeds.feeding_day`: the feeding day
    // (`YYYY-MM-DD`, the local date it started on) the feed was charged to, under the zone
    // and reset in force when it was fed. Older rows stay NULL: their day is computed.
    "ALTER TABLE animals ADD COLUMN removed_wall_ms INTEGER;
     ALTER TABLE feeds ADD COLUMN feeding_day TEXT;",
    // 6: each animal's ration per feed as the station file gave it at the latest start
    // (`animals.ration_g`, g as fed), so a changed ration is named and kept. Rows written
    // before stay NULL until the next start seeds them: not known, not guessed.
    "ALTER TABLE animals ADD COLUMN ration_g REAL;",
];

/// The schema version that added `animals.removed_wall_ms` and `feeds.feeding_day`.
const ROSTER_VERSION: i64 = 5;

/// The schema version that added `feeds.estimate_basis` and `feeds.unread_ms`.
const BASIS_VERSION: i64 = 4;

/// The schema version that added `animals.ration_g`.
const RATION_VERSION: i64 = 6;

/// How long [`SqliteStore::open_exclusive`] waits for other connections to close (a report
/// in progress) before it gives up with [`LedgerError::InUse`].
pub const EXCLUSIVE_WAIT: std::time::Duration = std::time::Duration::from_secs(2);

/// Schema version this program writes.
pub const SCHEMA_VERSION: i64 = MIGRATIONS.len() as i64;

/// An animal of the roster as stored.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RosterEntry {
    pub tag: u64,
    pub name: String,
    pub class: AnimalClass,
    pub stage: Stage,
    pub body_weight_kg: f64,
    pub profile: String,
    pub daily_allowance_g: Option<f64>,
    /// The ration per feed the station file gave at the latest start, g as fed (None: not
    /// known, a ledger written before schema version 6, or a seed without it).
    pub ration_g: Option<f64>,
    /// When the animal was put on the roster (no carry-over from before); for an animal
    /// that came back, when it came back.
    pub since_wall_ms: i64,
    /// When it left the configured roster (None: on it). Its feeds stay in the ledger.
    pub removed_wall_ms: Option<i64>,
}

impl RosterEntry {
    /// The entry a roster seed gives, on the roster since `since_wall_ms`.
    pub fn from_config(a: &AnimalConfig, since_wall_ms: i64) -> Self {
        RosterEntry {
            tag: a.tag,
            name: a.name.clone(),
            class: a.class,
            stage: a.stage,
            body_weight_kg: a.body_weight_kg,
            profile: a.profile.clone(),
            daily_allowance_g: a.daily_allowance_g,
            ration_g: a.ration_g,
            since_wall_ms,
            removed_wall_ms: None,
        }
    }

    /// Whether the animal counts as on the roster for the feeding day ending at `end_ms`:
    /// it came before the day ended (the day it came on counts: it could be fed from then)
    /// and was not removed before the day ended (the day it was removed on does not: from
    /// the removal it gets nothing, and a day it was fed on is listed anyway by its feeds).
    pub fn on_roster_for_day(&self, end_ms: i64) -> bool {
        self.since_wall_ms < end_ms && self.removed_wall_ms.is_none_or(|r| r >= end_ms)
    }
}

/// A difference between the configured roster and the ledger's, found and recorded at
/// start-up ([`SqliteStore::seed_roster`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum RosterChange {
    /// New to the ledger.
    Added { tag: u64, name: String },
    /// No longer in the configuration: marked removed, its feeds kept.
    Removed { tag: u64, name: String },
    /// Back in the configuration after it was removed (at `removed_wall_ms`).
    Back {
        tag: u64,
        name: String,
        removed_wall_ms: i64,
    },
    /// Still on the roster with other values: each `what` is `field old -> new`.
    Changed {
        tag: u64,
        name: String,
        what: Vec<String>,
    },
}

impl RosterChange {
    /// The animal's tag.
    pub fn tag(&self) -> u64 {
        match self {
            RosterChange::Added { tag, .. }
            | RosterChange::Removed { tag, .. }
            | RosterChange::Back { tag, .. }
            | RosterChange::Changed { tag, .. } => *tag,
        }
    }
}

impl std::fmt::Display for RosterChange {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RosterChange::Added { tag, name } => {
                write!(
                    f,
                    "roster: tag {tag} ({name}) added to the station's roster"
                )
            }
            RosterChange::Removed { tag, name } => write!(
                f,
                "roster: tag {tag} ({name}) is no longer in the station file: removed from the roster (no feeds from now on; its past feeds are kept)"
            ),
            RosterChange::Back {
                tag,
                name,
                removed_wall_ms,
            } => write!(
                f,
                "roster: tag {tag} ({name}) is back on the roster (removed since {})",
                jiff::Timestamp::from_millisecond(*removed_wall_ms)
                    .map(|t| t.strftime("%Y-%m-%d %H:%M:%S UTC").to_string())
                    .unwrap_or_else(|_| format!("{removed_wall_ms} ms"))
            ),
            RosterChange::Changed { tag, name, what } => {
                write!(f, "roster: tag {tag} ({name}) changed: {}", what.join(", "))
            }
        }
    }
}

/// One feed as stored: the intent and, once closed, the result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FeedRow {
    pub feed_id: u64,
    pub tag: u64,
    pub animal: String,
    pub profile: String,
    pub pellet_class: String,
    pub baffle_mm: f64,
    pub target_g: f64,
    pub predicted_g: f64,
    pub hold_ms: f64,
    pub intent_wall_ms: i64,
    /// None while the feed is open.
    pub outcome: Option<String>,
    pub actual_hold_ms: Option<f64>,
    pub estimated_g: Option<f64>,
    pub measured_g: Option<f64>,
    pub closed_wall_ms: Option<i64>,
    /// Closed by start-up recovery (the mass is an estimate).
    pub recovered: bool,
    /// The feeding day (`YYYY-MM-DD`) the feed was charged to when it was recorded, under
    /// the zone and reset then in force; None for a feed recorded before schema version 5
    /// (its day is computed: [`FeedRow::day`]).
    pub feeding_day: Option<String>,
    /// The intent time the station recorded, if a clock correction (`ledger retime`) has
    /// moved `intent_wall_ms` since; None if never moved.
    pub recorded_intent_wall_ms: Option<i64>,
    /// The end time the station recorded, if a clock correction moved `closed_wall_ms`.
    pub recorded_closed_wall_ms: Option<i64>,
    /// How `estimated_g` was made ([`EstimateBasis`]); None: not known (a feed recorded
    /// before the ledger kept it, schema version 3 and earlier) or still open.
    pub estimate_basis: Option<EstimateBasis>,
    /// How long the feed's position went unread, ms (`FeedResult::unread_ms`); None where
    /// not known.
    pub unread_ms: Option<f64>,
}

impl FeedRow {
    /// The intent the row was written from.
    pub fn intent(&self) -> FeedIntent {
        FeedIntent {
            feed_id: self.feed_id,
            tag: self.tag,
            animal: self.animal.clone(),
            profile: self.profile.clone(),
            pellet_class: self.pellet_class.clone(),
            baffle_mm: self.baffle_mm,
            target_g: self.target_g,
            predicted_g: self.predicted_g,
            hold_ms: self.hold_ms,
            wall_ms: self.intent_wall_ms,
        }
    }

    /// The result it was closed with (None while open).
    pub fn result(&self) -> Option<FeedResult> {
        let o = self.outcome.as_deref()?;
        Some(FeedResult {
            feed_id: self.feed_id,
            outcome: [
                FeedOutcome::Completed,
                FeedOutcome::Aborted,
                FeedOutcome::Interrupted,
            ]
            .into_iter()
            .find(|x| outcome_str(*x) == o)?,
            actual_hold_ms: self.actual_hold_ms?,
            estimated_g: self.estimated_g?,
            measured_g: self.measured_g,
            closed_wall_ms: self.closed_wall_ms?,
            basis: self.estimate_basis,
            unread_ms: self.unread_ms,
        })
    }

    /// The feeding day the feed counts on: the recorded one, else (a row from before the
    /// ledger kept it) the day of its intent time under `rules`.
    pub fn day(&self, rules: &rules::Rules) -> jiff::civil::Date {
        self.feeding_day
            .as_deref()
            .and_then(|d| d.parse().ok())
            .unwrap_or_else(|| rules.feeding_day(self.intent_wall_ms))
    }

    /// The basis of the mass this feed counts at ([`FeedRow::counted_g`]) when that is its
    /// estimate: None when it was measured, still open, or the basis is not known.
    pub fn counted_basis(&self) -> Option<EstimateBasis> {
        match (self.measured_g, self.estimated_g) {
            (None, Some(_)) => self.estimate_basis,
            _ => None,
        }
    }

    /// The mass counted against the allowance: measured, else estimated, else predicted,
    /// and at least 0 ([`crate::rules::intake_g`]; `measured_g` itself stays as the scale
    /// read it).
    pub fn counted_g(&self) -> f64 {
        rules::intake_g(
            self.measured_g
                .or(self.estimated_g)
                .unwrap_or(self.predicted_g),
        )
    }
}

/// A feed closed by [`SqliteStore::recover_open_feeds`].
#[derive(Debug, Clone, PartialEq)]
pub struct RecoveredFeed {
    pub intent: FeedIntent,
    pub estimated_g: f64,
}

/// Which feeds a query returns (intent time in `[from_ms, to_ms)`, optionally one tag).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FeedFilter {
    pub from_ms: Option<i64>,
    pub to_ms: Option<i64>,
    pub tag: Option<u64>,
}

/// A stored event.
#[derive(Debug, Clone, PartialEq)]
pub struct EventRow {
    pub wall_ms: i64,
    pub kind: String,
    pub body: serde_json::Value,
}

/// A stored alarm transition.
#[derive(Debug, Clone, PartialEq)]
pub struct AlarmRow {
    pub wall_ms: i64,
    pub alarm: String,
    pub action: String,
    pub detail: String,
}

fn outcome_str(o: FeedOutcome) -> &'static str {
    match o {
        FeedOutcome::Completed => "completed",
        FeedOutcome::Aborted => "aborted",
        FeedOutcome::Interrupted => "interrupted",
    }
}

/// What differs between the stored animal `o` and its configuration `a`, as
/// `field old -> new` (the fields the allowance and the reports use).
fn roster_differences(o: &RosterEntry, a: &AnimalConfig) -> Vec<String> {
    let mut what = Vec::new();
    let mut diff = |field: &str, old: String, new: String| {
        if old != new {
            what.push(format!("{field} {old} -> {new}"));
        }
    };
    diff("name", o.name.clone(), a.name.clone());
    diff("class", o.class.as_str().into(), a.class.as_str().into());
    diff("stage", o.stage.as_str().into(), a.stage.as_str().into());
    diff(
        "body_weight_kg",
        format!("{}", o.body_weight_kg),
        format!("{}", a.body_weight_kg),
    );
    diff("profile", o.profile.clone(), a.profile.clone());
    let g = |v: Option<f64>| v.map_or("computed".to_string(), |g| format!("{g} g"));
    diff(
        "daily_allowance_g",
        g(o.daily_allowance_g),
        g(a.daily_allowance_g),
    );
    // A ration the ledger did not know (written before it kept one) is recorded, not named
    // as a change.
    if let (Some(old), Some(new)) = (o.ration_g, a.ration_g) {
        diff("ration_g", format!("{old} g"), format!("{new} g"));
    }
    what
}

fn tag_sql(tag: u64) -> i64 {
    // Tags are RFID numbers far below 2^63; larger ones saturate rather than wrap.
    i64::try_from(tag).unwrap_or(i64::MAX)
}

/// The SQLite ledger.
#[derive(Debug)]
pub struct SqliteStore {
    path: PathBuf,
    pub(crate) conn: Connection,
    /// The rules that date each new feed's `feeding_day` (None: not recorded, computed
    /// when read). Set by [`crate::startup::start`].
    day_rules: Option<rules::Rules>,
}

fn hint(e: &rusqlite::Error) -> &'static str {
    match e.sqlite_error_code() {
        Some(ErrorCode::DiskFull) => {
            " (disk full or the ledger's size limit reached; what was already recorded is kept)"
        }
        Some(ErrorCode::ReadOnly) => " (database is read-only: permissions or a read-only mount)",
        Some(ErrorCode::NotADatabase) | Some(ErrorCode::DatabaseCorrupt) => {
            " (file is corrupt or not a SQLite database: move it aside to start a new ledger)"
        }
        Some(ErrorCode::CannotOpen) => {
            " (cannot open the file: is the path a directory, or the directory missing?)"
        }
        Some(ErrorCode::SystemIoFailure) => " (I/O error from the disk)",
        Some(ErrorCode::DatabaseBusy) | Some(ErrorCode::DatabaseLocked) => {
            " (another process holds the database: a clock correction being applied, \
             `feedstation ledger retime --apply` or `undo --apply`, holds it until it ends)"
        }
        _ => "",
    }
}

impl SqliteStore {
    /// Opens (creating file and directory if needed) and migrates the ledger at `path`.
    /// The pages are not all checked here (see [`SqliteStore::quick_check`]).
    pub fn open(path: &Path) -> Result<Self, LedgerError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|error| LedgerError::Io {
                path: dir.to_path_buf(),
                during: "creating the ledger directory".into(),
                error,
            })?;
        }
        let p = path.to_path_buf();
        let flags = OpenFlags::SQLITE_OPEN_READ_WRITE
            | OpenFlags::SQLITE_OPEN_CREATE
            | OpenFlags::SQLITE_OPEN_NO_MUTEX;
        // A directory the station cannot write (a new ledger in it) is "unable to open" to
        // SQLite, with no cause: probed as after a failed init.
        let conn = Connection::open_with_flags(path, flags)
            .map_err(|e| diagnose_read_only(path).unwrap_or_else(|| classify(&p, "opening", e)))?;
        let mut store = SqliteStore {
            path: p,
            conn,
            day_rules: None,
        };
        match store.init() {
            Ok(()) => Ok(store),
            Err(e) => Err(diagnose_read_only(path).unwrap_or(e)),
        }
    }

    /// Opens an existing ledger for a maintenance tool (`feedstation ledger retime`, `undo`)
    /// and holds it exclusively until dropped. An older schema is not migrated here: the
    /// correction migrates it in its own transaction ([`SqliteStore::apply_correction`]),
    /// so a refused correction leaves the file as it was.
    ///
    /// The station daemon keeps its connection open for as long as it runs, and a SQLite
    /// connection in WAL mode holds a shared lock on the database file while it is open:
    /// `locking_mode = EXCLUSIVE` and `BEGIN EXCLUSIVE` here get the file's exclusive lock
    /// only if no other connection (daemon, report, crash-test writer) has it open, waiting
    /// up to [`EXCLUSIVE_WAIT`] for a report to finish, and keep it until the store is
    /// dropped. A live writer gives [`LedgerError::InUse`] and nothing is changed; a daemon
    /// started meanwhile cannot open the ledger (it starts with `LedgerFailed` and feeds
    /// nothing). The lock is the operating system's: a killed daemon leaves none behind.
    /// No file is created; every page is checked ([`SqliteStore::quick_check`]).
    pub fn open_exclusive(path: &Path) -> Result<Self, LedgerError> {
        let p = path.to_path_buf();
        if !path.is_file() {
            return Err(LedgerError::Io {
                path: p,
                during: "opening the ledger for a correction".into(),
                error: std::io::Error::new(std::io::ErrorKind::NotFound, "no such ledger file"),
            });
        }
        let flags = OpenFlags::SQLITE_OPEN_READ_WRITE | OpenFlags::SQLITE_OPEN_NO_MUTEX;
        let conn = Connection::open_with_flags(path, flags)
            .map_err(|e| classify(&p, "opening for a correction", e))?;
        let locking = "taking the ledger's exclusive lock";
        // Set before the first access: in WAL mode the connection then takes the file's
        // EXCLUSIVE lock as it opens the WAL (and keeps the WAL index in its own memory),
        // which fails while any other connection holds its SHARED lock (a WAL connection
        // holds one for as long as it is open). In rollback mode the first write
        // transaction takes it; in either mode it is kept until the connection closes.
        let mode: String = conn
            .pragma_update_and_check(None, "locking_mode", "EXCLUSIVE", |r| r.get(0))
            .map_err(|e| classify(&p, locking, e))?;
        if !mode.eq_ignore_ascii_case("exclusive") {
            return Err(LedgerError::Sqlite {
                path: p,
                during: locking.into(),
                hint: format!(" (locking mode stayed {mode:?})"),
                error: Box::new(rusqlite::Error::InvalidQuery),
            });
        }
        conn.busy_timeout(EXCLUSIVE_WAIT)
            .map_err(|e| classify(&p, locking, e))?;
        if let Err(e) = conn.execute_batch("BEGIN EXCLUSIVE; COMMIT;") {
            return Err(match e.sqlite_error_code() {
                Some(ErrorCode::DatabaseBusy) | Some(ErrorCode::DatabaseLocked) => {
                    LedgerError::InUse { path: p }
                }
                _ => diagnose_read_only(path).unwrap_or_else(|| classify(&p, locking, e)),
            });
        }
        let mut store = SqliteStore {
            path: p,
            conn,
            day_rules: None,
        };
        match store.init_checks().and_then(|()| store.quick_check()) {
            Ok(()) => Ok(store),
            Err(e) => Err(diagnose_read_only(path).unwrap_or(e)),
        }
    }

    /// SQLite's `quick_check` of the whole file: corrupt pages are an error naming the file.
    /// It reads every page, so it takes a time that grows with the ledger (seconds for a
    /// ledger of a year or more): the maintenance tools run it when they open the file
    /// ([`SqliteStore::open_exclusive`]); the daemon runs it on its writer thread after the
    /// scan has started ([`FeedStore::verify`]), not in [`SqliteStore::open`], which runs
    /// while a baffle left open by a crash still stands open.
    pub fn quick_check(&self) -> Result<(), LedgerError> {
        let check: String = self
            .conn
            .pragma_query_value(None, "quick_check", |r| r.get(0))
            .map_err(|e| classify(&self.path, "checking integrity", e))?;
        if check != "ok" {
            return Err(LedgerError::Corrupt {
                path: self.path.clone(),
                detail: format!("quick_check: {check}"),
            });
        }
        Ok(())
    }

    /// Opens an existing ledger read-only (reports, `feedstation ledger future`,
    /// `corrections`, dry runs): no file is created, nothing migrated. A file of schema
    /// version 1 (before the clock corrections) is read as it is: no correction, and no
    /// feed ever moved.
    pub fn open_read_only(path: &Path) -> Result<Self, LedgerError> {
        let p = path.to_path_buf();
        if !path.is_file() {
            return Err(LedgerError::Io {
                path: p,
                during: "opening the ledger to read it".into(),
                error: std::io::Error::new(std::io::ErrorKind::NotFound, "no such ledger file"),
            });
        }
        let conn = Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(|e| classify(&p, "opening read-only", e))?;
        let store = SqliteStore {
            path: p,
            conn,
            day_rules: None,
        };
        let v = store.schema_version()?;
        if v > SCHEMA_VERSION {
            return Err(LedgerError::SchemaTooNew {
                path: store.path.clone(),
                found: v,
                known: SCHEMA_VERSION,
            });
        }
        if v < 1 {
            return Err(LedgerError::BadRecord {
                path: store.path.clone(),
                detail: format!(
                    "schema version {v}, expected {SCHEMA_VERSION}: not a feedstation ledger, or not yet migrated (start the daemon once)"
                ),
            });
        }
        Ok(store)
    }

    fn init(&mut self) -> Result<(), LedgerError> {
        self.init_checks()?;
        self.migrate()
    }

    /// [`SqliteStore::init`] without the migration.
    fn init_checks(&mut self) -> Result<(), LedgerError> {
        let path = self.path.clone();
        let err = |during: &'static str| {
            let path = path.clone();
            move |e| classify(&path, during, e)
        };
        // The first statement reads the header: a non-database file fails here.
        let _: i64 = self
            .conn
            .pragma_query_value(None, "schema_version", |r| r.get(0))
            .map_err(err("reading the schema"))?;
        if self
            .conn
            .is_readonly(rusqlite::MAIN_DB)
            .map_err(err("checking write access"))?
        {
            return Err(LedgerError::ReadOnly {
                path: self.path.clone(),
            });
        }
        self.conn
            .busy_timeout(std::time::Duration::from_secs(5))
            .map_err(err("setting the busy timeout"))?;
        let mode: String = self
            .conn
            .pragma_update_and_check(None, "journal_mode", "WAL", |r| r.get(0))
            .map_err(err("switching to WAL"))?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(LedgerError::Sqlite {
                path: self.path.clone(),
                during: "switching to WAL".into(),
                hint: format!(
                    " (journal mode stayed {mode:?}: the file system may not support WAL)"
                ),
                error: Box::new(rusqlite::Error::InvalidQuery),
            });
        }
        self.conn
            .pragma_update(None, "synchronous", "FULL")
            .map_err(err("setting synchronous = FULL"))?;
        Ok(())
    }

    /// Whether the file has the clock corrections' tables and columns (schema version 2 and
    /// later); a version-1 file opened read-only has neither.
    pub fn has_corrections(&self) -> Result<bool, LedgerError> {
        Ok(self.schema_version()? >= 2)
    }

    /// Applies the migrations the file lacks inside `tx` (a clock correction's transaction:
    /// a refused or failed correction rolls them back with it).
    pub(crate) fn migrate_in(
        tx: &rusqlite::Transaction<'_>,
        path: &Path,
    ) -> Result<(), LedgerError> {
        let version: i64 = tx
            .pragma_query_value(None, "user_version", |r| r.get(0))
            .map_err(|e| classify(path, "reading user_version", e))?;
        if version > SCHEMA_VERSION {
            return Err(LedgerError::SchemaTooNew {
                path: path.to_path_buf(),
                found: version,
                known: SCHEMA_VERSION,
            });
        }
        for (i, sql) in MIGRATIONS.iter().enumerate().skip(version.max(0) as usize) {
            let to = i as i64 + 1;
            let during = format!("migrating the schema to version {to}");
            tx.execute_batch(sql)
                .map_err(|e| classify(path, &during, e))?;
            tx.pragma_update(None, "user_version", to)
                .map_err(|e| classify(path, &during, e))?;
        }
        Ok(())
    }

    fn migrate(&mut self) -> Result<(), LedgerError> {
        let path = self.path.clone();
        let e = |e| classify(&path, "migrating the schema", e);
        let tx = self.conn.transaction().map_err(e)?;
        SqliteStore::migrate_in(&tx, &path)?;
        tx.commit().map_err(e)
    }

    /// The file this store writes.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Schema version of the open file.
    pub fn schema_version(&self) -> Result<i64, LedgerError> {
        self.conn
            .pragma_query_value(None, "user_version", |r| r.get(0))
            .map_err(|e| classify(&self.path, "reading user_version", e))
    }

    /// Limits the database to `pages` pages (`PRAGMA max_page_count`): a size-limited ledger,
    /// used to test the disk-full path where no small file system can be mounted.
    pub fn set_max_page_count(&self, pages: u32) -> Result<u32, LedgerError> {
        self.conn
            .pragma_update_and_check(None, "max_page_count", pages, |r| r.get(0))
            .map_err(|e| classify(&self.path, "setting max_page_count", e))
    }

    fn err<'a>(&'a self, during: &'a str) -> impl Fn(rusqlite::Error) -> LedgerError + 'a {
        move |e| classify(&self.path, during, e)
    }

    /// Stores the `[ledger]` configuration (reports read the time zone and reset from it).
    pub fn save_config(&mut self, cfg: &LedgerConfig) -> Result<(), LedgerError> {
        let json = serde_json::to_string(cfg).map_err(|e| LedgerError::BadRecord {
            path: self.path.clone(),
            detail: format!("serialising the configuration: {e}"),
        })?;
        self.conn
            .execute(
                "INSERT INTO settings (key, value) VALUES ('ledger_config', ?1)
                 ON CONFLICT (key) DO UPDATE SET value = excluded.value",
                params![json],
            )
            .map_err(self.err("saving the configuration"))?;
        Ok(())
    }

    /// The configuration last saved by the daemon, if any.
    pub fn saved_config(&self) -> Result<Option<LedgerConfig>, LedgerError> {
        let v: Option<String> = self
            .conn
            .query_row(
                "SELECT value FROM settings WHERE key = 'ledger_config'",
                [],
                |r| r.get(0),
            )
            .optional()
            .map_err(self.err("reading the configuration"))?;
        v.map(|s| {
            serde_json::from_str(&s).map_err(|e| LedgerError::BadRecord {
                path: self.path.clone(),
                detail: format!("settings.ledger_config: {e}"),
            })
        })
        .transpose()
    }

    /// The rules that date each feed recorded from now on (`feeds.feeding_day`).
    pub fn set_day_rules(&mut self, rules: rules::Rules) {
        self.day_rules = Some(rules);
    }

    /// Records the feeding day under `rules` of every feed that has none (rows from before
    /// schema version 5). Run at start-up with the rules last saved, before a changed zone
    /// or reset is saved, so those feeds keep the days they were fed on. Returns how many.
    pub fn fill_feeding_days(&mut self, rules: &rules::Rules) -> Result<usize, LedgerError> {
        let path = self.path.clone();
        let during = "recording the feeding days of older feeds";
        let e = |e| classify(&path, during, e);
        let tx = self.conn.transaction().map_err(e)?;
        let rows: Vec<(i64, i64)> = {
            let mut st = tx
                .prepare("SELECT feed_id, intent_wall_ms FROM feeds WHERE feeding_day IS NULL")
                .map_err(e)?;
            st.query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
                .map_err(e)?
                .collect::<Result<_, _>>()
                .map_err(e)?
        };
        {
            let mut up = tx
                .prepare("UPDATE feeds SET feeding_day = ?2 WHERE feed_id = ?1")
                .map_err(e)?;
            for (id, intent) in &rows {
                up.execute(params![id, rules.feeding_day(*intent).to_string()])
                    .map_err(e)?;
            }
        }
        tx.commit().map_err(e)?;
        Ok(rows.len())
    }

    /// Upserts the roster seed from the configuration and returns what changed. An animal
    /// in the ledger but not in the seed is marked removed at `wall_ms` (kept, with its
    /// feeds); one that comes back is on the roster again from `wall_ms` (its
    /// `since_wall_ms`). A new animal is on the roster from `wall_ms`.
    pub fn seed_roster(
        &mut self,
        animals: &[AnimalConfig],
        wall_ms: i64,
    ) -> Result<Vec<RosterChange>, LedgerError> {
        let before: std::collections::HashMap<u64, RosterEntry> =
            self.roster()?.into_iter().map(|a| (a.tag, a)).collect();
        let mut changes = Vec::new();
        let path = self.path.clone();
        let during = "seeding the roster";
        let tx = self
            .conn
            .transaction()
            .map_err(|e| classify(&path, during, e))?;
        for a in animals {
            let old = before.get(&a.tag);
            let back = old.and_then(|o| o.removed_wall_ms);
            tx.execute(
                "INSERT INTO animals (tag, name, class, stage, body_weight_kg, profile,
                                      daily_allowance_g, since_wall_ms, updated_wall_ms,
                                      ration_g)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?8, ?9)
                 ON CONFLICT (tag) DO UPDATE SET
                    name = excluded.name, class = excluded.class, stage = excluded.stage,
                    body_weight_kg = excluded.body_weight_kg, profile = excluded.profile,
                    daily_allowance_g = excluded.daily_allowance_g,
                    ration_g = excluded.ration_g,
                    updated_wall_ms = excluded.updated_wall_ms,
                    since_wall_ms = CASE WHEN removed_wall_ms IS NULL THEN since_wall_ms
                                         ELSE excluded.since_wall_ms END,
                    removed_wall_ms = NULL",
                params![
                    tag_sql(a.tag),
                    a.name,
                    a.class.as_str(),
                    a.stage.as_str(),
                    a.body_weight_kg,
                    a.profile,
                    a.daily_allowance_g,
                    wall_ms,
                    a.ration_g
                ],
            )
            .map_err(|e| classify(&path, during, e))?;
            let name = a.name.clone();
            match (old, back) {
                (None, _) => changes.push(RosterChange::Added { tag: a.tag, name }),
                (Some(_), Some(removed_wall_ms)) => changes.push(RosterChange::Back {
                    tag: a.tag,
                    name,
                    removed_wall_ms,
                }),
                (Some(o), None) => {
                    let what = roster_differences(o, a);
                    if !what.is_empty() {
                        changes.push(RosterChange::Changed {
                            tag: a.tag,
                            name,
                            what,
                        });
                    }
                }
            }
        }
        let mut gone: Vec<&RosterEntry> = before
            .values()
            .filter(|o| o.removed_wall_ms.is_none() && !animals.iter().any(|a| a.tag == o.tag))
            .collect();
        gone.sort_by_key(|o| o.tag);
        for o in gone {
            tx.execute(
                "UPDATE animals SET removed_wall_ms = ?2, updated_wall_ms = ?2 WHERE tag = ?1",
                params![tag_sql(o.tag), wall_ms],
            )
            .map_err(|e| classify(&path, during, e))?;
            changes.push(RosterChange::Removed {
                tag: o.tag,
                name: o.name.clone(),
            });
        }
        tx.commit().map_err(|e| classify(&path, during, e))?;
        Ok(changes)
    }

    /// The roster, by tag, removed animals included (`removed_wall_ms` set).
    pub fn roster(&self) -> Result<Vec<RosterEntry>, LedgerError> {
        let during = "reading the roster";
        let version = self.schema_version()?;
        let removed = if version < ROSTER_VERSION {
            "NULL"
        } else {
            "removed_wall_ms"
        };
        let ration = if version < RATION_VERSION {
            "NULL"
        } else {
            "ration_g"
        };
        let mut st = self
            .conn
            .prepare(&format!(
                "SELECT tag, name, class, stage, body_weight_kg, profile, daily_allowance_g,
                        since_wall_ms, {removed}, {ration} FROM animals ORDER BY tag"
            ))
            .map_err(self.err(during))?;
        let rows = st
            .query_map([], |r| {
                Ok((
                    (
                        r.get::<_, i64>(0)?,
                        r.get::<_, String>(1)?,
                        r.get::<_, String>(2)?,
                        r.get::<_, String>(3)?,
                    ),
                    r.get::<_, f64>(4)?,
                    r.get::<_, String>(5)?,
                    r.get::<_, Option<f64>>(6)?,
                    r.get::<_, i64>(7)?,
                    r.get::<_, Option<i64>>(8)?,
                    r.get::<_, Option<f64>>(9)?,
                ))
            })
            .map_err(self.err(during))?;
        let mut out = Vec::new();
        for row in rows {
            let ((tag, name, class, stage), bw, profile, allowance, since, removed, ration) =
                row.map_err(self.err(during))?;
            let bad = |what: &str, v: &str| LedgerError::BadRecord {
                path: self.path.clone(),
                detail: format!("animals tag {tag}: unknown {what} {v:?}"),
            };
            out.push(RosterEntry {
                tag: tag as u64,
                class: AnimalClass::parse(&class).ok_or_else(|| bad("class", &class))?,
                stage: Stage::parse(&stage).ok_or_else(|| bad("stage", &stage))?,
                name,
                body_weight_kg: bw,
                profile,
                daily_allowance_g: allowance,
                ration_g: ration,
                since_wall_ms: since,
                removed_wall_ms: removed,
            });
        }
        Ok(out)
    }

    /// Mass counted against allowances for every feed decided (its intent's wall time, the
    /// time a meal counts at) at or after `from_ms`, with no upper bound (feeds in the "future" of a clock
    /// that is behind are read too): measured, else estimated, else predicted, at least 0
    /// ([`rules::intake_g`], as [`FeedRow::counted_g`] and the policy's `record_fed` count
    /// it).
    pub fn intakes_since(&self, from_ms: i64) -> Result<Vec<(u64, Intake)>, LedgerError> {
        let during = "reading the intake";
        let mut st = self
            .conn
            .prepare(
                "SELECT tag, intent_wall_ms,
                        COALESCE(measured_g, estimated_g, predicted_g)
                 FROM feeds WHERE intent_wall_ms >= ?1
                 ORDER BY feed_id",
            )
            .map_err(self.err(during))?;
        let rows = st
            .query_map(params![from_ms], |r| {
                Ok((
                    r.get::<_, i64>(0)? as u64,
                    Intake {
                        wall_ms: r.get(1)?,
                        grams: rules::intake_g(r.get(2)?),
                    },
                ))
            })
            .map_err(self.err(during))?;
        rows.collect::<Result<_, _>>().map_err(self.err(during))
    }

    /// The newest time of any feed in the ledger, in ms (None if it holds none): the latest
    /// intent or end time, whatever today's clock says. A wall clock earlier than this was
    /// not set after a reboot, or was stepped back (the policy refuses to feed until it
    /// passes it). Scans `feeds` once; run at start-up.
    pub fn newest_feed_ms(&self) -> Result<Option<i64>, LedgerError> {
        let (intent, closed): (Option<i64>, Option<i64>) = self
            .conn
            .query_row(
                "SELECT MAX(intent_wall_ms), MAX(closed_wall_ms) FROM feeds",
                [],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .map_err(self.err("reading the newest feed time"))?;
        Ok(intent.max(closed))
    }

    /// For each tag, its latest feed that dispensed (by feed id): measured, or estimated
    /// above 0 g, as [`plc::ledger::FeedResult::dispensed`] says; its tag and
    /// `closed_wall_ms` (a clock correction's, where one moved it), where that is at
    /// `since_wall_ms` or later (a feed dated ahead of the clock counts). Read at start-up,
    /// after [`SqliteStore::recover_open_feeds`], so a feed a crash cut short counts; the
    /// program's repeat windows run on from them. By feed id.
    pub fn fed_since(&self, since_wall_ms: i64) -> Result<Vec<plc::ledger::LastFed>, LedgerError> {
        let during = "reading each tag's last feed";
        let mut st = self
            .conn
            .prepare(
                "SELECT f.tag, f.closed_wall_ms FROM feeds f
                 JOIN (SELECT MAX(feed_id) AS id FROM feeds
                       WHERE closed_wall_ms IS NOT NULL
                         AND (measured_g IS NOT NULL OR estimated_g > 0)
                       GROUP BY tag) latest ON f.feed_id = latest.id
                 WHERE f.closed_wall_ms >= ?1
                 ORDER BY f.feed_id",
            )
            .map_err(self.err(during))?;
        let rows = st
            .query_map([since_wall_ms], |r| {
                Ok(plc::ledger::LastFed {
                    tag: r.get::<_, i64>(0)? as u64,
                    closed_wall_ms: r.get(1)?,
                })
            })
            .map_err(self.err(during))?;
        rows.collect::<Result<Vec<_>, _>>()
            .map_err(self.err(during))
    }

    /// Feeds matching `filter`, by feed id.
    pub fn feeds(&self, filter: &FeedFilter) -> Result<Vec<FeedRow>, LedgerError> {
        let during = "reading feeds";
        let columns = self.feed_columns()?;
        let mut st = self
            .conn
            .prepare(&format!(
                "SELECT {columns} FROM feeds
                 WHERE (?1 IS NULL OR intent_wall_ms >= ?1)
                   AND (?2 IS NULL OR intent_wall_ms < ?2)
                   AND (?3 IS NULL OR tag = ?3)
                 ORDER BY feed_id"
            ))
            .map_err(self.err(during))?;
        let rows = st
            .query_map(
                params![filter.from_ms, filter.to_ms, filter.tag.map(tag_sql)],
                feed_row,
            )
            .map_err(self.err(during))?;
        rows.collect::<Result<_, _>>().map_err(self.err(during))
    }

    /// [`FEED_COLUMNS`] for this file's schema: a file opened read-only keeps its version,
    /// and a column it lacks reads NULL. A version-1 file has no `recorded_*` columns (never
    /// moved); one before version 4 no `estimate_basis` or `unread_ms` (not known).
    fn feed_columns(&self) -> Result<String, LedgerError> {
        let v = self.schema_version()?;
        let mut columns = FEED_COLUMNS.to_string();
        if v < 2 {
            columns = columns.replace(
                "recorded_intent_wall_ms, recorded_closed_wall_ms",
                "NULL AS recorded_intent_wall_ms, NULL AS recorded_closed_wall_ms",
            );
        }
        if v < BASIS_VERSION {
            columns = columns.replace(
                "estimate_basis, unread_ms",
                "NULL AS estimate_basis, NULL AS unread_ms",
            );
        }
        if v < ROSTER_VERSION {
            columns = columns.replace("feeding_day", "NULL AS feeding_day");
        }
        Ok(columns)
    }

    /// Stored events, oldest first.
    pub fn events(&self) -> Result<Vec<EventRow>, LedgerError> {
        self.events_where(None)
    }

    /// Stored events of one kind (`wall_clock_stepped`), oldest first.
    pub fn events_of(&self, kind: &str) -> Result<Vec<EventRow>, LedgerError> {
        self.events_where(Some(kind))
    }

    fn events_where(&self, kind: Option<&str>) -> Result<Vec<EventRow>, LedgerError> {
        let during = "reading events";
        let mut st = self
            .conn
            .prepare(
                "SELECT wall_ms, kind, body FROM events WHERE ?1 IS NULL OR kind = ?1 ORDER BY id",
            )
            .map_err(self.err(during))?;
        let rows = st
            .query_map(params![kind], |r| {
                Ok((
                    r.get::<_, i64>(0)?,
                    r.get::<_, String>(1)?,
                    r.get::<_, String>(2)?,
                ))
            })
            .map_err(self.err(during))?;
        let mut out = Vec::new();
        for row in rows {
            let (wall_ms, kind, body) = row.map_err(self.err(during))?;
            let body = serde_json::from_str(&body).map_err(|e| LedgerError::BadRecord {
                path: self.path.clone(),
                detail: format!("events body: {e}"),
            })?;
            out.push(EventRow {
                wall_ms,
                kind,
                body,
            });
        }
        Ok(out)
    }

    /// Stored alarm transitions, oldest first.
    pub fn alarms(&self) -> Result<Vec<AlarmRow>, LedgerError> {
        let during = "reading alarms";
        let mut st = self
            .conn
            .prepare("SELECT wall_ms, alarm, action, detail FROM alarms ORDER BY id")
            .map_err(self.err(during))?;
        let rows = st
            .query_map([], |r| {
                Ok(AlarmRow {
                    wall_ms: r.get(0)?,
                    alarm: r.get(1)?,
                    action: r.get(2)?,
                    detail: r.get(3)?,
                })
            })
            .map_err(self.err(during))?;
        rows.collect::<Result<_, _>>().map_err(self.err(during))
    }

    fn insert_event(tx: &rusqlite::Transaction<'_>, ev: &Event) -> Result<(), rusqlite::Error> {
        let body = serde_json::to_value(ev)
            .map_err(|e| rusqlite::Error::ToSqlConversionFailure(Box::new(e)))?;
        let kind = body
            .get("kind")
            .and_then(|k| k.as_str())
            .unwrap_or("unknown")
            .to_string();
        tx.execute(
            "INSERT INTO events (wall_ms, t_ms, kind, body) VALUES (?1, ?2, ?3, ?4)",
            params![ev.wall_ms, ev.t_ms, kind, body.to_string()],
        )?;
        let alarm_row = match &ev.kind {
            EventKind::AlarmRaised { alarm, detail } => Some((*alarm, "raised", detail.clone())),
            EventKind::AlarmCleared { alarm } => Some((*alarm, "cleared", String::new())),
            _ => None,
        };
        if let Some((alarm, action, detail)) = alarm_row {
            let name = serde_json::to_value(alarm)
                .ok()
                .and_then(|v| v.as_str().map(str::to_string))
                .unwrap_or_else(|| format!("{alarm:?}"));
            tx.execute(
                "INSERT INTO alarms (wall_ms, alarm, action, detail) VALUES (?1, ?2, ?3, ?4)",
                params![ev.wall_ms, name, action, detail],
            )?;
        }
        Ok(())
    }

    /// Start-up recovery: every feed with an intent and no result is closed as
    /// `interrupted` with `estimate(intent)` grams, at `wall_ms`, and a `feed_ended` event
    /// (outcome interrupted) is recorded for it, all in one transaction. Returns the feeds
    /// so closed, oldest first. Call at start-up, before the ration policy is loaded (the
    /// daemon does so before its scan starts, whose first act is to home the baffle; the
    /// records do not depend on where the baffle is).
    pub fn recover_open_feeds(
        &mut self,
        estimate: impl Fn(&FeedIntent) -> f64,
        wall_ms: i64,
    ) -> Result<Vec<RecoveredFeed>, LedgerError> {
        let open = self.open_intents()?;
        if open.is_empty() {
            return Ok(Vec::new());
        }
        let path = self.path.clone();
        let during = "recovering open feeds";
        let e = |e| classify(&path, during, e);
        let tx = self.conn.transaction().map_err(e)?;
        let mut out = Vec::new();
        for intent in open {
            let est = estimate(&intent);
            let est = if est.is_finite() {
                est.max(0.0)
            } else {
                intent.predicted_g
            };
            // The meal counts on the day it was given (the event keeps the restart's time).
            let closed = plc::ledger::recovered_closed_wall_ms(&intent, wall_ms);
            // The basis is the plan's whatever the closure estimated from (it is given the
            // intent alone): how long the baffle stood open is not known.
            tx.execute(
                "UPDATE feeds SET outcome = 'interrupted', estimated_g = ?2,
                        closed_wall_ms = ?3, recovered = 1, estimate_basis = ?4
                 WHERE feed_id = ?1 AND outcome IS NULL",
                params![
                    intent.feed_id as i64,
                    est,
                    closed,
                    EstimateBasis::Planned.as_str()
                ],
            )
            .map_err(e)?;
            let ev = Event {
                t_ms: 0.0,
                wall_ms,
                kind: EventKind::FeedEnded {
                    feed_id: intent.feed_id,
                    tag: intent.tag,
                    outcome: FeedOutcome::Interrupted,
                    target_g: intent.target_g,
                    estimated_g: est,
                    basis: Some(EstimateBasis::Planned),
                    measured_g: None,
                },
            };
            Self::insert_event(&tx, &ev).map_err(e)?;
            out.push(RecoveredFeed {
                intent,
                estimated_g: est,
            });
        }
        tx.commit().map_err(e)?;
        Ok(out)
    }

    fn open_intents(&self) -> Result<Vec<FeedIntent>, LedgerError> {
        let during = "reading open feeds";
        let mut st = self
            .conn
            .prepare(&format!(
                "SELECT {FEED_COLUMNS} FROM feeds WHERE outcome IS NULL ORDER BY feed_id"
            ))
            .map_err(self.err(during))?;
        let rows = st
            .query_map([], |r| feed_row(r).map(|f| f.intent()))
            .map_err(self.err(during))?;
        rows.collect::<Result<_, _>>().map_err(self.err(during))
    }

    /// The feed stored under `feed_id`, if any.
    fn stored_row(&self, feed_id: u64, during: &str) -> Result<Option<FeedRow>, LedgerError> {
        self.conn
            .query_row(
                &format!("SELECT {FEED_COLUMNS} FROM feeds WHERE feed_id = ?1"),
                params![feed_id as i64],
                feed_row,
            )
            .optional()
            .map_err(|e| classify(&self.path, during, e))
    }

    fn write_intent(&mut self, i: &FeedIntent) -> Result<(), LedgerError> {
        let during = format!("recording the intent of feed {}", i.feed_id);
        for (name, v) in [
            ("baffle_mm", i.baffle_mm),
            ("target_g", i.target_g),
            ("predicted_g", i.predicted_g),
            ("hold_ms", i.hold_ms),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(LedgerError::BadRecord {
                    path: self.path.clone(),
                    detail: format!("{during}: {name} = {v} is not a finite mass or time ≥ 0"),
                });
            }
        }
        // The day it is charged to, under the rules in force now (the policy's).
        let day = self
            .day_rules
            .as_ref()
            .map(|r| r.feeding_day(i.wall_ms).to_string());
        let n = self
            .conn
            .execute(
                "INSERT INTO feeds (feed_id, tag, animal, profile, pellet_class, baffle_mm,
                                    target_g, predicted_g, hold_ms, intent_wall_ms, feeding_day)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)
                 ON CONFLICT (feed_id) DO NOTHING",
                params![
                    i.feed_id as i64,
                    tag_sql(i.tag),
                    i.animal,
                    i.profile,
                    i.pellet_class,
                    i.baffle_mm,
                    i.target_g,
                    i.predicted_g,
                    i.hold_ms,
                    i.wall_ms,
                    day
                ],
            )
            .map_err(|e| classify(&self.path, &during, e))?;
        // The same intent already stored is a retry whose commit went through but whose
        // answer was lost: done. Another intent under the same id is refused.
        if n == 0
            && self
                .stored_row(i.feed_id, &during)?
                .map(|f| f.intent())
                .as_ref()
                != Some(i)
        {
            return Err(LedgerError::BadRecord {
                path: self.path.clone(),
                detail: format!("{during}: feed id {} is already in the ledger", i.feed_id),
            });
        }
        Ok(())
    }

    fn write_result(&mut self, r: &FeedResult) -> Result<(), LedgerError> {
        let during = format!("recording the result of feed {}", r.feed_id);
        for (name, v) in [
            ("actual_hold_ms", Some(r.actual_hold_ms)),
            ("estimated_g", Some(r.estimated_g)),
            ("measured_g", r.measured_g),
            ("unread_ms", r.unread_ms),
        ] {
            // A negative mass is kept as the scale read it (leftovers eaten while it
            // settled): it is a record, and counts 0 as intake (`rules::intake_g`).
            if let Some(v) = v.filter(|v| !v.is_finite()) {
                // SQLite would store NaN as NULL (counted at the prediction) and an infinite
                // mass as it is (an animal refused for the day after a restart).
                return Err(LedgerError::BadRecord {
                    path: self.path.clone(),
                    detail: format!("{during}: {name} = {v} is not finite"),
                });
            }
        }
        let n = self
            .conn
            .execute(
                "UPDATE feeds SET outcome = ?2, actual_hold_ms = ?3, estimated_g = ?4,
                        measured_g = ?5, closed_wall_ms = ?6, estimate_basis = ?7,
                        unread_ms = ?8
                 WHERE feed_id = ?1 AND outcome IS NULL",
                params![
                    r.feed_id as i64,
                    outcome_str(r.outcome),
                    r.actual_hold_ms,
                    r.estimated_g,
                    r.measured_g,
                    r.closed_wall_ms,
                    r.basis.map(EstimateBasis::as_str),
                    r.unread_ms
                ],
            )
            .map_err(|e| classify(&self.path, &during, e))?;
        if n == 0 {
            let exists: bool = self
                .conn
                .query_row(
                    "SELECT EXISTS (SELECT 1 FROM feeds WHERE feed_id = ?1)",
                    params![r.feed_id as i64],
                    |row| row.get(0),
                )
                .map_err(|e| classify(&self.path, &during, e))?;
            // The same result already stored is a retry whose commit went through but
            // whose answer was lost: done.
            if exists
                && self
                    .stored_row(r.feed_id, &during)?
                    .and_then(|f| f.result())
                    .as_ref()
                    == Some(r)
            {
                return Ok(());
            }
            let why = if exists {
                "the feed already has a result"
            } else {
                "no intent with this feed id"
            };
            return Err(LedgerError::BadRecord {
                path: self.path.clone(),
                detail: format!("{during}: {why}"),
            });
        }
        Ok(())
    }

    fn write_event(&mut self, ev: &Event) -> Result<(), LedgerError> {
        let path = self.path.clone();
        let during = "recording an event";
        let tx = self
            .conn
            .transaction()
            .map_err(|e| classify(&path, during, e))?;
        Self::insert_event(&tx, ev).map_err(|e| classify(&path, during, e))?;
        tx.commit().map_err(|e| classify(&path, during, e))
    }

    /// The largest feed id recorded (0 if none).
    pub fn max_id(&self) -> Result<u64, LedgerError> {
        let v: Option<i64> = self
            .conn
            .query_row("SELECT MAX(feed_id) FROM feeds", [], |r| r.get(0))
            .map_err(self.err("reading the last feed id"))?;
        Ok(v.unwrap_or(0).max(0) as u64)
    }
}

/// SQLite reports a read-only file or mount as "unable to open" (it cannot create the WAL
/// index) or silently opens read-only; probe the file and its directory to say which.
fn diagnose_read_only(path: &Path) -> Option<LedgerError> {
    use std::io::ErrorKind::{PermissionDenied, ReadOnlyFilesystem};
    let ro = |e: &std::io::Error| matches!(e.kind(), PermissionDenied | ReadOnlyFilesystem);
    if path.is_file()
        && let Err(e) = std::fs::OpenOptions::new().append(true).open(path)
        && ro(&e)
    {
        return Some(LedgerError::ReadOnly {
            path: path.to_path_buf(),
        });
    }
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty())?;
    let probe = dir.join(format!(".ledger-write-probe-{}", std::process::id()));
    match std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&probe)
    {
        Ok(_) => {
            let _ = std::fs::remove_file(&probe);
            None
        }
        Err(e) if ro(&e) => Some(LedgerError::ReadOnly {
            path: path.to_path_buf(),
        }),
        Err(_) => None,
    }
}

/// Turns a SQLite error into a [`LedgerError`] naming the file and the operation.
pub(crate) fn classify(path: &Path, during: &str, e: rusqlite::Error) -> LedgerError {
    match e.sqlite_error_code() {
        Some(ErrorCode::NotADatabase) | Some(ErrorCode::DatabaseCorrupt) => LedgerError::Corrupt {
            path: path.to_path_buf(),
            detail: format!("{during}: {e}"),
        },
        _ => LedgerError::Sqlite {
            path: path.to_path_buf(),
            during: during.to_string(),
            hint: hint(&e).to_string(),
            error: Box::new(e),
        },
    }
}

impl FeedStore for SqliteStore {
    fn verify(&mut self) -> Result<(), StoreError> {
        self.quick_check().map_err(Into::into)
    }
    fn record_intent(&mut self, intent: &FeedIntent) -> Result<(), StoreError> {
        self.write_intent(intent).map_err(Into::into)
    }
    fn record_result(&mut self, result: &FeedResult) -> Result<(), StoreError> {
        self.write_result(result).map_err(Into::into)
    }
    fn record_event(&mut self, event: &Event) -> Result<(), StoreError> {
        self.write_event(event).map_err(Into::into)
    }
    fn open_feeds(&mut self) -> Result<Vec<FeedIntent>, StoreError> {
        self.open_intents().map_err(Into::into)
    }
    fn max_feed_id(&mut self) -> Result<u64, StoreError> {
        self.max_id().map_err(Into::into)
    }
}

/// A ledger that could not be opened stands in as [`plc::ledger::UnavailableStore`].
pub use plc::ledger::UnavailableStore;

/// The columns [`feed_row`] reads, in its order.
const FEED_COLUMNS: &str = "feed_id, tag, animal, profile, pellet_class, baffle_mm, target_g,
    predicted_g, hold_ms, intent_wall_ms, outcome, actual_hold_ms, estimated_g, measured_g,
    closed_wall_ms, recovered, recorded_intent_wall_ms, recorded_closed_wall_ms,
    estimate_basis, unread_ms, feeding_day";

/// A `feeds` row selected as [`FEED_COLUMNS`].
fn feed_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<FeedRow> {
    Ok(FeedRow {
        feed_id: r.get::<_, i64>(0)? as u64,
        tag: r.get::<_, i64>(1)? as u64,
        animal: r.get(2)?,
        profile: r.get(3)?,
        pellet_class: r.get(4)?,
        baffle_mm: r.get(5)?,
        target_g: r.get(6)?,
        predicted_g: r.get(7)?,
        hold_ms: r.get(8)?,
        intent_wall_ms: r.get(9)?,
        outcome: r.get(10)?,
        actual_hold_ms: r.get(11)?,
        estimated_g: r.get(12)?,
        measured_g: r.get(13)?,
        closed_wall_ms: r.get(14)?,
        recovered: r.get::<_, i64>(15)? != 0,
        recorded_intent_wall_ms: r.get(16)?,
        recorded_closed_wall_ms: r.get(17)?,
        estimate_basis: match r.get::<_, Option<String>>(18)? {
            None => None,
            // The column's CHECK admits only the names; another (a newer program's) is an
            // error naming the column, not a basis guessed.
            Some(b) => Some(EstimateBasis::parse(&b).ok_or_else(|| {
                rusqlite::Error::FromSqlConversionFailure(
                    18,
                    rusqlite::types::Type::Text,
                    format!("feeds.estimate_basis: unknown basis {b:?}").into(),
                )
            })?),
        },
        unread_ms: r.get(19)?,
        feeding_day: r.get(20)?,
    })
}
