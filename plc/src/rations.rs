//! The ration port: how much an animal may eat at this visit.
//!
//! The program asks a [`RationPolicy`] synchronously during the scan, so implementations
//! keep their state in memory (loaded at start-up, updated after each feed) and never do I/O
//! in these calls. [`FixedRation`] feeds the roster's ration at every visit; the `ledger`
//! crate's daily-allowance policy implements the same trait.

/// The policy's answer for one visit.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "decision", rename_all = "snake_case")]
pub enum MealDecision {
    /// Feed this many grams now.
    Feed {
        grams: f64,
        /// Why `grams` is less than the roster's ration, when the policy trimmed it: which
        /// of its limits left only that much (a meal window's share, the day's allowance).
        /// The feed's start names it in the log and on the panel.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        trimmed: Option<String>,
    },
    /// Do not feed; the reason goes to the event log.
    Refuse { reason: String },
}

/// Decides meal sizes. Called from the scan: must not block.
pub trait RationPolicy: Send + std::fmt::Debug {
    /// The meal for `tag` at wall time `wall_ms` (ms since the Unix epoch, UTC);
    /// `roster_ration_g` is the ration per feed the roster gives.
    fn decide(&mut self, tag: u64, roster_ration_g: f64, wall_ms: i64) -> MealDecision;
    /// A feed of `grams` (estimated or measured) for `tag` has ended, whatever its outcome;
    /// `wall_ms` is when it was decided (its intent's wall time): a meal counts in the
    /// window and on the day that granted it, however late its record closes.
    fn record_fed(&mut self, tag: u64, grams: f64, wall_ms: i64);
    /// A time stamp the ledger now holds (a feed's intent when it is decided, its end when
    /// it closes, whatever the outcome and whether or not it opened): the clock guard's
    /// newest feed is the latest of these, as the ledger's newest feed is at start-up, so a
    /// running station and a restarted one agree on whether the clock is behind.
    fn saw_feed_time(&mut self, _wall_ms: i64) {}
    /// Why the wall clock `wall_ms` cannot be trusted for feeding (it is behind the newest
    /// feed the policy knows of), if it cannot; the program raises an alarm while it is so.
    fn wall_clock_problem(&self, _wall_ms: i64) -> Option<String> {
        None
    }
}

/// Feeds the roster's ration at every visit.
#[derive(Debug, Default, Clone)]
pub struct FixedRation;

impl RationPolicy for FixedRation {
    fn decide(&mut self, _tag: u64, roster_ration_g: f64, _wall_ms: i64) -> MealDecision {
        MealDecision::Feed {
            grams: roster_ration_g,
            trimmed: None,
        }
    }
    fn record_fed(&mut self, _tag: u64, _grams: f64, _wall_ms: i64) {}
}
