//! [`DailyAllowancePolicy`]: the daily-allowance `RationPolicy`, in memory.
//!
//! Built at start-up from the database (roster and intake since the start of yesterday's
//! feeding day, interrupted feeds counted at their estimate and feeds still open at their
//! predicted mass), then kept current by `record_fed`. `decide` and `record_fed` do no I/O:
//! they call the pure functions of [`crate::rules`].
//!
//! The wall clock is not trusted to be later than what the ledger holds: the policy knows
//! the newest feed time of the ledger (read at start-up, then every feed recorded since), and
//! `decide` refuses at a wall time earlier than that (a clock not set after a reboot, e.g.
//! 1970, or an NTP step backwards), since by such a clock the day's feeds seem not to have
//! happened yet. Intakes kept in memory are pruned relative to that newest time, never to
//! the wall time of the moment. Feeds recorded while the clock was ahead (a forward jump,
//! corrected since) keep the station waiting until the clock reaches them; the refusal names
//! `feedstation ledger future` and `retime` ([`crate::retime`]), which move them back.

use crate::LedgerError;
use crate::rules::{self, Intake, Rules};
use crate::store::{RosterEntry, SqliteStore};
use plc::rations::{MealDecision, RationPolicy};
use std::collections::HashMap;

/// How long before the newest feed intakes are kept in memory. `decide` runs only at or after
/// the newest feed and needs the intake since the start of yesterday's feeding day (for
/// carry-over); two feeding days last at most 50 h, so 3 days is more than enough.
const KEEP_MS: i64 = 3 * 24 * 3600 * 1000;

/// Daily allowances split into meal windows, per animal of the roster.
#[derive(Debug)]
pub struct DailyAllowancePolicy {
    rules: Rules,
    /// The animals on the roster (removed ones are not).
    roster: HashMap<u64, RosterEntry>,
    /// Removed animals: tag → when, for the refusal's reason.
    removed: HashMap<u64, i64>,
    intakes: HashMap<u64, Vec<Intake>>,
    /// The newest feed time known (ms): the ledger's at load, and every feed recorded since.
    newest_ms: Option<i64>,
}

/// `ms` as a UTC date and time to the second, for messages.
fn utc(ms: i64) -> String {
    match jiff::Timestamp::from_millisecond(ms) {
        Ok(t) => t.strftime("%Y-%m-%d %H:%M:%S UTC").to_string(),
        Err(_) => format!("{ms} ms since 1970"),
    }
}

impl DailyAllowancePolicy {
    /// A policy over an explicit roster and intakes (for tests and tools). The newest of the
    /// intakes is the newest feed it knows of. Entries marked removed get nothing: their
    /// tags are refused as not on the roster.
    pub fn new(rules: Rules, roster: Vec<RosterEntry>, intakes: Vec<(u64, Intake)>) -> Self {
        let (on, off): (Vec<_>, Vec<_>) = roster
            .into_iter()
            .partition(|a| a.removed_wall_ms.is_none());
        let mut p = DailyAllowancePolicy {
            rules,
            roster: on.into_iter().map(|a| (a.tag, a)).collect(),
            removed: off
                .into_iter()
                .filter_map(|a| Some((a.tag, a.removed_wall_ms?)))
                .collect(),
            intakes: HashMap::new(),
            newest_ms: intakes.iter().map(|(_, i)| i.wall_ms).max(),
        };
        for (tag, i) in intakes {
            p.intakes.entry(tag).or_default().push(i);
        }
        p
    }

    /// Builds the policy from the database at start-up, `now_ms` being the wall time. Run
    /// [`SqliteStore::recover_open_feeds`] first so interrupted feeds carry their estimate.
    ///
    /// The days read are those `decide` can need once the wall clock is at or past both
    /// `now_ms` and the ledger's newest feed ([`SqliteStore::newest_feed_ms`], intents of
    /// feeds still open included): from the start of the feeding day before the later of
    /// the two, and every later feed (by a clock that is behind, the ledger's last feeds
    /// lie in its future).
    pub fn load(store: &mut SqliteStore, rules: Rules, now_ms: i64) -> Result<Self, LedgerError> {
        let newest = store.newest_feed_ms()?;
        let basis = newest.map_or(now_ms, |n| n.max(now_ms));
        let today = rules.feeding_day(basis);
        let from = rules.day_start_ms(today.yesterday().unwrap_or(today));
        let roster = store.roster()?;
        let intakes = store.intakes_since(from)?;
        let mut p = Self::new(rules, roster, intakes);
        p.newest_ms = p.newest_ms.max(newest);
        Ok(p)
    }

    /// The rules in force.
    pub fn rules(&self) -> &Rules {
        &self.rules
    }

    /// The newest feed time the policy knows of, ms (None before the first feed): `decide`
    /// refuses at an earlier wall time.
    pub fn newest_feed_ms(&self) -> Option<i64> {
        self.newest_ms
    }

    /// The day's status of `tag` at `wall_ms` (None if not on the roster).
    pub fn status(&self, tag: u64, wall_ms: i64) -> Option<rules::DayStatus> {
        let a = self.roster.get(&tag)?;
        let empty = Vec::new();
        let i = self.intakes.get(&tag).unwrap_or(&empty);
        Some(rules::day_status(&self.rules, a, i, wall_ms))
    }
}

impl RationPolicy for DailyAllowancePolicy {
    fn decide(&mut self, tag: u64, roster_ration_g: f64, wall_ms: i64) -> MealDecision {
        let Some(a) = self.roster.get(&tag) else {
            let why = match self.removed.get(&tag) {
                Some(ms) => format!(" (removed from it {})", utc(*ms)),
                None => String::new(),
            };
            return MealDecision::Refuse {
                reason: format!("tag {tag} is not on the ledger roster{why}"),
            };
        };
        if let Some(why) = self.wall_clock_problem(wall_ms) {
            return MealDecision::Refuse {
                reason: format!("tag {tag}: {why}"),
            };
        }
        let empty = Vec::new();
        let i = self.intakes.get(&tag).unwrap_or(&empty);
        rules::decide_meal(&self.rules, a, i, roster_ration_g, wall_ms)
    }

    fn wall_clock_problem(&self, wall_ms: i64) -> Option<String> {
        let newest = self.newest_ms.filter(|n| wall_ms < *n)?;
        Some(format!(
            "the wall clock ({}) is earlier than the ledger's newest feed ({}): clock not set or stepped back; no feed until it passes it (if the clock was ahead when that feed was recorded: `feedstation ledger future`, then `feedstation ledger retime`)",
            utc(wall_ms),
            utc(newest)
        ))
    }

    fn saw_feed_time(&mut self, wall_ms: i64) {
        self.newest_ms = Some(self.newest_ms.map_or(wall_ms, |n| n.max(wall_ms)));
    }

    fn record_fed(&mut self, tag: u64, grams: f64, wall_ms: i64) {
        self.saw_feed_time(wall_ms);
        let newest = self.newest_ms.unwrap_or(wall_ms);
        let v = self.intakes.entry(tag).or_default();
        v.push(Intake {
            wall_ms,
            grams: rules::intake_g(grams),
        });
        let keep_from = newest.saturating_sub(KEEP_MS);
        v.retain(|i| i.wall_ms >= keep_from);
    }
}
