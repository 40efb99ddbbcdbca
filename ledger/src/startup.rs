//! The daemon's start-up sequence over the ledger, in one call: open, save the
//! configuration, seed the roster, recover feeds left open, and build the ration policy.
//!
//! Call [`start`] after the baffle is confirmed closed and homed, and before the scan
//! starts feeding. If it fails, [`unavailable`] gives the stand-ins that keep the station
//! from feeding unrecorded.

use crate::policy::DailyAllowancePolicy;
use crate::store::{RecoveredFeed, RosterEntry, SqliteStore, UnavailableStore};
use crate::{LedgerConfig, LedgerError};
use plc::ledger::FeedIntent;

/// What start-up hands to the daemon.
#[derive(Debug)]
pub struct Startup {
    /// The open ledger: give it to `plc::ledger::LedgerWriter::spawn`.
    pub store: SqliteStore,
    /// The ration policy, with today's intake (interrupted feeds at their estimate).
    pub policy: DailyAllowancePolicy,
    /// Feeds found open and closed as interrupted; raise an event or alarm for each.
    pub recovered: Vec<RecoveredFeed>,
    /// The id the next feed must use.
    pub next_feed_id: u64,
    /// Each tag's latest feed that dispensed within the longest repeat window before now
    /// (a day; recovered ones included): give them to `Program::set_fed_before`, so the
    /// repeat windows run on across the restart.
    pub fed: Vec<plc::ledger::LastFed>,
}

/// Opens the ledger at `cfg.path` and runs the start-up steps in order:
/// validate → open (WAL, migrations) → save the configuration → seed the roster →
/// recover open feeds with `estimate` → next feed id → each tag's last feed → load the
/// policy.
pub fn start(
    cfg: &LedgerConfig,
    now_ms: i64,
    estimate: impl Fn(&FeedIntent) -> f64,
) -> Result<Startup, LedgerError> {
    let rules = cfg.rules()?;
    let mut store = SqliteStore::open(&cfg.path)?;
    store.save_config(cfg)?;
    store.seed_roster(&cfg.animals, now_ms)?;
    let recovered = store.recover_open_feeds(estimate, now_ms)?;
    let next_feed_id = store.max_id()? + 1;
    let fed = store.fed_since(fed_since(now_ms))?;
    let policy = DailyAllowancePolicy::load(&mut store, rules, now_ms)?;
    Ok(Startup {
        store,
        policy,
        recovered,
        next_feed_id,
        fed,
    })
}

/// Where a restart's repeat windows look back to: the longest window before `now_ms`, so
/// the program, which knows its own window, is given every tag one could still hold.
pub fn fed_since(now_ms: i64) -> i64 {
    now_ms.saturating_sub(plc::config::REPEAT_WINDOW_MAX_MS as i64)
}

/// Stand-ins when [`start`] failed with `err`: a store whose every write fails with the
/// reason (so the program raises `LedgerFailed` and starts no feed) and a policy from the
/// configured roster without history. Fails only if the configuration itself is invalid.
pub fn unavailable(
    cfg: &LedgerConfig,
    err: &LedgerError,
    now_ms: i64,
) -> Result<(UnavailableStore, DailyAllowancePolicy), LedgerError> {
    let rules = cfg.rules()?;
    let roster = cfg
        .animals
        .iter()
        .map(|a| RosterEntry::from_config(a, now_ms))
        .collect();
    Ok((
        UnavailableStore {
            reason: err.to_string(),
        },
        DailyAllowancePolicy::new(rules, roster, Vec::new()),
    ))
}
