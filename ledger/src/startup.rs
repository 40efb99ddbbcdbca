//! The daemon's start-up sequence over the ledger, in one call: open, save the
//! configuration, seed the roster, recover feeds left open, and build the ration policy.
//!
//! Call [`start`] after the baffle is confirmed closed and homed, and before the scan
//! starts feeding. If it fails, [`unavailable`] gives the stand-ins that keep the station
//! from feeding unrecorded.

use crate::policy::DailyAllowancePolicy;
use crate::store::{RecoveredFeed, RosterChange, RosterEntry, SqliteStore, UnavailableStore};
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
    /// How the configured roster differs from the ledger's, recorded now: log each once.
    pub roster_changes: Vec<RosterChange>,
    /// The time zone or daily reset differs from the one the ledger last saved: log it as
    /// a warning. Past feeds keep the feeding days they were recorded on.
    pub day_rule_change: Option<DayRuleChange>,
}

/// The feeding day's rule (zone and reset) changed since the ledger last saved it.
#[derive(Debug, Clone, PartialEq)]
pub struct DayRuleChange {
    pub old_time_zone: String,
    pub old_day_reset_local: String,
    pub new_time_zone: String,
    pub new_day_reset_local: String,
    /// Feeds recorded before the ledger kept their day, dated now under the old rule.
    pub feeds_dated: usize,
}

impl std::fmt::Display for DayRuleChange {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the feeding day changed: time zone {} with the reset at {} before, time zone {} with the reset at {} now; past feeds keep the feeding days they were fed on, new feeds count on days by the new rule",
            self.old_time_zone,
            self.old_day_reset_local,
            self.new_time_zone,
            self.new_day_reset_local
        )
    }
}

/// Opens the ledger at `cfg.path` and runs the start-up steps in order:
/// validate → open (WAL, migrations) → compare the zone and reset with the saved ones
/// (feeds without a recorded day are dated by the saved rule first) → save the
/// configuration → seed the roster → recover open feeds with `estimate` → next feed id →
/// each tag's last feed → load the policy.
pub fn start(
    cfg: &LedgerConfig,
    now_ms: i64,
    estimate: impl Fn(&FeedIntent) -> f64,
) -> Result<Startup, LedgerError> {
    let rules = cfg.rules()?;
    let mut store = SqliteStore::open(&cfg.path)?;
    let day_rule_change = match store.saved_config()? {
        Some(old)
            if old.time_zone != cfg.time_zone || old.day_reset_local != cfg.day_reset_local =>
        {
            // Feeds from before the ledger kept their day get it now, by the rule they were
            // fed under, before the new rule is saved.
            let feeds_dated = store.fill_feeding_days(&old.rules()?)?;
            Some(DayRuleChange {
                old_time_zone: old.time_zone,
                old_day_reset_local: old.day_reset_local,
                new_time_zone: cfg.time_zone.clone(),
                new_day_reset_local: cfg.day_reset_local.clone(),
                feeds_dated,
            })
        }
        _ => None,
    };
    store.save_config(cfg)?;
    store.set_day_rules(rules.clone());
    let roster_changes = store.seed_roster(&cfg.animals, now_ms)?;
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
        roster_changes,
        day_rule_change,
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
