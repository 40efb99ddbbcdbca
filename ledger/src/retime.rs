//! Clock corrections: feeds recorded while the wall clock was ahead, moved back to when they
//! happened (`feedstation ledger future / retime / undo / corrections`).
//!
//! A clock that jumps forward (an RTC fault, a bad NTP server) dates the feeds made during
//! the jump in the future. Once the clock is corrected the ledger's newest feed lies ahead
//! of it, and the policy refuses every feed until the clock passes it (the guard against a
//! clock that is behind, [`crate::policy`]). Ignoring those feeds would feed the animals the
//! day's meals again: they really happened, near the real time. A correction moves them
//! back by the clock's error:
//!
//! - a correction moves time stamps, a feed's intent and end each on its own: the intent if
//!   it lies in `[--from, --to]`, the end if it is at or after `--from` and the intent at
//!   or before `--to`; the selected stamps are one run in ledger order (by feed id, intent
//!   then end) and all move by the same shift. Only stamps dated after the clock now are
//!   moved (a selected stamp that is not is refused), so a feed during which the clock
//!   stepped has only its stamp ahead moved;
//! - the shift must be negative, must not put a stamp before 1970, must not reorder the
//!   ledger (checked on the resulting times: no end before its intent, no stamp before a
//!   stamp of any feed recorded before it, where the move made it so) and must bring every moved
//!   stamp to or before the clock now (or the station would still refuse); each refusal
//!   names the feed, the times and the limit;
//! - `feeds.intent_wall_ms` / `closed_wall_ms` take the corrected times, so the policy, the
//!   clock guard (`SqliteStore::newest_feed_ms`), the intake of the day and the reports all
//!   count by them; `recorded_intent_wall_ms` / `recorded_closed_wall_ms` keep the times the
//!   station recorded (set by the first correction of a feed, never changed by later ones);
//! - `clock_corrections` records each correction (who, when by the clock of the moment, the
//!   shift, the window, the feeds, a reason), and `feed_retimes` every feed it moved from
//!   where to where; `undo` applies the inverse of one correction as a new correction, if
//!   its feeds are still where it put them and no feed recorded since would be reordered;
//! - the roster's dates (`animals.since_wall_ms`, when an animal was put on the roster: no
//!   carry-over for a day before it) that lie after the clock now were written by the clock
//!   that was ahead (a station first started with its clock ahead): the correction moves
//!   them by its shift too, to the clock at the latest ([`plan_roster`]), and records each in
//!   `roster_retimes`; `undo` puts them back if they are still where it put them;
//! - only events and alarms keep the clock's times: they are a log of what the station saw.
//!
//! Planning is pure ([`plan`], [`plan_undo_moves`], [`ahead`]); the store applies a plan in
//! one transaction on a connection that holds the ledger exclusively
//! ([`SqliteStore::open_exclusive`]), so it is refused while the daemon runs.

use crate::LedgerError;
use crate::store::{SqliteStore, classify};
use jiff::tz::TimeZone;
use rusqlite::params;
use serde::Serialize;
use std::collections::HashMap;

/// A feed's times as the ledger holds them now.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct FeedTimes {
    pub feed_id: u64,
    pub tag: u64,
    /// When it was decided (ms since the epoch): the time its meal counts at.
    pub intent_ms: i64,
    /// When it ended (None while open).
    pub closed_ms: Option<i64>,
}

impl FeedTimes {
    /// The feed's latest time: its end if it has one (and is later), else its intent.
    pub fn last_ms(&self) -> i64 {
        self.closed_ms
            .map_or(self.intent_ms, |c| c.max(self.intent_ms))
    }
}

/// How far a correction moves its feeds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShiftSpec {
    /// By this many ms (negative: back in time).
    By(i64),
    /// So that the first selected feed's intent lands at this time (ms since the epoch).
    FirstAt(i64),
}

/// Which feeds a correction moves: intent times in `[from_ms, to_ms]` (both inclusive, no
/// upper bound if `to_ms` is None).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Selection {
    pub from_ms: i64,
    pub to_ms: Option<i64>,
}

/// One feed moved: from its times now to new ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Move {
    pub feed: FeedTimes,
    pub intent_ms: i64,
    pub closed_ms: Option<i64>,
}

/// A checked correction, not yet applied.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Plan {
    /// The shift, ms (the same for every feed).
    pub shift_ms: i64,
    /// The feeds moved, by feed id.
    pub moves: Vec<Move>,
    /// The feed before the first moved one (not moved).
    pub before: Option<FeedTimes>,
    /// The feed after the last moved one (not moved).
    pub after: Option<FeedTimes>,
    /// The ledger's newest feed time once applied (what the clock guard will read).
    pub newest_after_ms: Option<i64>,
    /// The roster dates moved with the feeds, by tag ([`plan_roster`], [`plan_undo_roster`]).
    pub roster: Vec<RosterMove>,
}

impl Plan {
    /// A correction of roster dates alone (no feed is dated after the clock): `roster` moved
    /// by `shift_ms`, every feed (`all`) where it is.
    fn roster_only(shift_ms: i64, all: &[FeedTimes], roster: Vec<RosterMove>) -> Plan {
        Plan {
            shift_ms,
            moves: Vec::new(),
            before: None,
            after: None,
            newest_after_ms: all.iter().map(FeedTimes::last_ms).max(),
            roster,
        }
    }
}

/// An animal's roster date (`animals.since_wall_ms`) moved by a correction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct RosterMove {
    pub tag: u64,
    /// The date now (ms since the epoch).
    pub since_ms: i64,
    /// Where the correction puts it.
    pub to_ms: i64,
}

/// Why a correction was refused. Times are shown in the ledger's time zone.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RetimeError {
    /// A command-line value that cannot be read.
    #[error("{flag} {text:?}: {why}")]
    BadArgument {
        flag: String,
        text: String,
        why: String,
    },
    /// No feed has its intent in the window.
    #[error("no feed was decided from {from}{}{}", .to.as_ref().map(|t| format!(" to {t}")).unwrap_or_default(), .newest.as_ref().map(|n| format!(" (the newest feed is {n})")).unwrap_or_else(|| " (the ledger holds no feed)".into()))]
    NothingSelected {
        from: String,
        to: Option<String>,
        newest: Option<String>,
    },
    /// A feed between the selected ones (by id) lies outside the window.
    #[error(
        "feed {feed_id} ({at}) lies between the selected feeds {first} and {last} but outside --from/--to: a correction moves one run of consecutive feeds; change the window"
    )]
    NotConsecutive {
        feed_id: u64,
        at: String,
        first: u64,
        last: u64,
    },
    /// The shift does not move the feeds back.
    #[error(
        "shift {shift}: a correction moves feeds recorded by a clock that was ahead back in time, so the shift must be negative, e.g. -365d (a correction is undone with `feedstation ledger undo ID`)"
    )]
    NotBack { shift: String },
    /// A shifted time does not fit the time range.
    #[error("shift {shift}: feed {feed_id}'s time overflows")]
    Overflow { feed_id: u64, shift: String },
    /// A moved feed's intent (or end) would come before the end (or intent) of a feed
    /// recorded before it.
    #[error(
        "shift {shift} would put {stamp} of feed {feed_id} at {new_at}, before feed {neighbour_id} (recorded before it, which {neighbour_at}): feeds would be reordered; the largest shift back that keeps the order is {limit}"
    )]
    BeforeNeighbour {
        feed_id: u64,
        /// Which of the feed's stamps (shown as "the intent" or "the end").
        stamp: Stamp,
        shift: String,
        new_at: String,
        neighbour_id: u64,
        /// "ended at TIME" or "was decided at TIME".
        neighbour_at: String,
        limit: String,
    },
    /// A moved feed's end (or intent) would come after the intent (or end) of a feed
    /// recorded after it.
    #[error(
        "shift {shift} would put {stamp} of feed {feed_id} at {new_at}, after feed {neighbour_id} (recorded after it, which {neighbour_at}): feeds would be reordered"
    )]
    AfterNeighbour {
        feed_id: u64,
        /// "the end" or "the intent".
        stamp: String,
        shift: String,
        new_at: String,
        neighbour_id: u64,
        neighbour_at: String,
    },
    /// A moved feed would still be ahead of the clock.
    #[error(
        "shift {shift} would leave feed {feed_id} at {new_at}, still after the clock now ({now}): the station would go on refusing to feed; it needs a shift of {needed} or further back"
    )]
    StillAhead {
        feed_id: u64,
        shift: String,
        new_at: String,
        now: String,
        needed: String,
    },
    /// A selected time stamp is not ahead of the clock: a correction moves only those.
    #[error(
        "feed {feed_id} ({stamp} at {at}) is in the window but not after the clock now ({now}): a correction moves only times dated after the clock; start the window after it (`feedstation ledger future` suggests one)"
    )]
    NotAhead {
        feed_id: u64,
        stamp: String,
        at: String,
        now: String,
    },
    /// A moved time would fall before 1970 or outside the calendar.
    #[error(
        "shift {shift} would put {stamp} of feed {feed_id} before 1970 (at {new_at}): a correction brings feeds back by the clock's error; check the shift"
    )]
    OutOfRange {
        feed_id: u64,
        stamp: String,
        shift: String,
        new_at: String,
    },
    /// A move would put a feed's end before its intent.
    #[error(
        "shift {shift} would put the end of feed {feed_id} at {end_at}, before its intent at {intent_at}: feeds would be reordered"
    )]
    EndBeforeIntent {
        feed_id: u64,
        shift: String,
        intent_at: String,
        end_at: String,
    },
    /// `undo` of a correction that moved a feed then open, which has been closed since (the
    /// station's recovery at start-up, by the corrected clock).
    #[error(
        "feed {feed_id} was open when correction {id} moved it to {intent_at} and has been closed since (ended {end_at}, by the corrected clock): undoing would put its intent back at {back_at}, after its end, and there is no recorded end to put back; correction {id} cannot be undone (a new correction can move the other feeds: `feedstation ledger retime`)"
    )]
    ClosedSince {
        id: i64,
        feed_id: u64,
        intent_at: String,
        end_at: String,
        back_at: String,
    },
    /// `undo` of a correction the ledger does not hold.
    #[error("no correction {id} in the ledger (`feedstation ledger corrections` lists them)")]
    UnknownCorrection { id: i64 },
    /// `undo` of a correction already undone.
    #[error("correction {id} was already undone by correction {by}")]
    AlreadyUndone { id: i64, by: i64 },
    /// `undo` of an undo.
    #[error(
        "correction {id} is the undo of correction {undoes}; to move the feeds again make a new correction (`feedstation ledger retime`)"
    )]
    UndoOfUndo { id: i64, undoes: i64 },
    /// A feed is no longer where the correction (or the plan) found it.
    #[error(
        "feed {feed_id} is at {found}, not at {expected} where {what} left it: it was moved or closed since; undo later corrections first (`feedstation ledger corrections`)"
    )]
    MovedSince {
        feed_id: u64,
        what: String,
        expected: String,
        found: String,
    },
    #[error(
        "tag {tag} is on the roster since {found}, not since {expected} where correction {id} put it; correction {id} cannot be undone"
    )]
    RosterMovedSince {
        id: i64,
        tag: u64,
        expected: String,
        found: String,
    },
}

/// `ms` as a local time with its offset, e.g. `2027-12-24 06:02:11 +08:00`, with the
/// milliseconds when there are any (`2027-12-24 17:40:00.700 +08:00`): the form
/// [`parse_time`] reads back to the same ms, so a time copied from the output selects the
/// feed it was printed for.
pub fn fmt_time(ms: i64, tz: &TimeZone) -> String {
    match jiff::Timestamp::from_millisecond(ms) {
        Ok(t) => {
            let z = t.to_zoned_datetime(tz.clone());
            let frac = match ms.rem_euclid(1000) {
                0 => String::new(),
                n => format!(".{n:03}"),
            };
            format!(
                "{}{frac} {}",
                z.strftime("%Y-%m-%d %H:%M:%S"),
                z.strftime("%:z")
            )
        }
        Err(_) => format!("{ms} ms since 1970"),
    }
}

/// A shift in ms as days, hours, minutes, seconds and ms, e.g. `-365d 2h 30s` (the form
/// [`parse_shift`] reads back).
pub fn fmt_shift(ms: i64) -> String {
    if ms == 0 {
        return "0s".into();
    }
    let mut left = ms.unsigned_abs();
    let mut parts = Vec::new();
    for (unit, size) in [
        ("d", 86_400_000u64),
        ("h", 3_600_000),
        ("m", 60_000),
        ("s", 1_000),
        ("ms", 1),
    ] {
        let n = left / size;
        left %= size;
        if n > 0 {
            parts.push(format!("{n}{unit}"));
        }
    }
    format!("{}{}", if ms < 0 { "-" } else { "" }, parts.join(" "))
}

/// Reads a shift: an optional sign, then one or more `<whole number><unit>` with the units
/// `d`, `h`, `m`, `s` and `ms`, spaces allowed between them (`-365d`, `-8760h`,
/// `-1d 2h 30m`). Returns ms.
pub fn parse_shift(text: &str) -> Result<i64, RetimeError> {
    let bad = |why: &str| RetimeError::BadArgument {
        flag: "--shift".into(),
        text: text.into(),
        why: format!("{why}; expected e.g. -365d, -8760h or \"-1d 2h 30m\" (units d, h, m, s, ms)"),
    };
    let t = text.trim();
    let (sign, rest) = match t.strip_prefix('-') {
        Some(r) => (-1i64, r),
        None => (1, t.strip_prefix('+').unwrap_or(t)),
    };
    let mut chars = rest.trim_start().chars().peekable();
    let mut total: i64 = 0;
    let mut parts = 0;
    while chars.peek().is_some() {
        let mut digits = String::new();
        while let Some(c) = chars.peek().filter(|c| c.is_ascii_digit()) {
            digits.push(*c);
            chars.next();
        }
        let mut unit = String::new();
        while let Some(c) = chars.peek().filter(|c| c.is_ascii_alphabetic()) {
            unit.push(*c);
            chars.next();
        }
        if digits.is_empty() {
            return Err(bad("a number must come before each unit"));
        }
        let size: i64 = match unit.as_str() {
            "d" => 86_400_000,
            "h" => 3_600_000,
            "m" => 60_000,
            "s" => 1_000,
            "ms" => 1,
            "" => return Err(bad(&format!("{digits} has no unit"))),
            u => return Err(bad(&format!("unknown unit {u:?}"))),
        };
        let n: i64 = digits.parse().map_err(|_| bad("number too large"))?;
        total = n
            .checked_mul(size)
            .and_then(|v| total.checked_add(v))
            .ok_or_else(|| bad("too large"))?;
        parts += 1;
        while chars.peek().is_some_and(|c| c.is_whitespace()) {
            chars.next();
        }
    }
    if parts == 0 {
        return Err(bad("empty"));
    }
    Ok(sign * total)
}

/// Reads a time for `flag`: RFC 3339 with an offset (`2027-12-23T22:00:00Z`,
/// `2027-12-24T06:00+08:00`), the form [`fmt_time`] shows (`2027-12-24 06:00:00 +08:00`,
/// `2027-12-24 06:00:00.700 +08:00`; fractional seconds are read in every form),
/// or a local date and time in `tz` (`2027-12-24T06:00`, `2027-12-24 06:00:05`; a local
/// time that a DST change skips or repeats is refused: give the offset), or a date (its
/// local midnight). Returns ms since the epoch.
pub fn parse_time(flag: &str, text: &str, tz: &TimeZone) -> Result<i64, RetimeError> {
    let t = text.trim();
    let zone = tz.iana_name().unwrap_or("UTC").to_string();
    let bad = |why: String| RetimeError::BadArgument {
        flag: flag.into(),
        text: text.into(),
        why,
    };
    if let Ok(ts) = t.parse::<jiff::Timestamp>() {
        return Ok(ts.as_millisecond());
    }
    // A time with a zone name in brackets (RFC 9557, `2027-12-24T06:00[America/New_York]`):
    // read in that zone, not taken for a local time with the name dropped.
    if let Ok(z) = t.parse::<jiff::ZonedDateTime>() {
        return Ok(z.timestamp().as_millisecond());
    }
    // An offset as the tool prints it (`+08:00`) or without its colon (`+0800`), with or
    // without seconds.
    for pattern in [
        "%Y-%m-%d %H:%M:%S%.f %:z",
        "%Y-%m-%d %H:%M:%S%.f %z",
        "%Y-%m-%d %H:%M %:z",
        "%Y-%m-%d %H:%M %z",
    ] {
        if let Ok(ts) = jiff::fmt::strtime::parse(pattern, t).and_then(|b| b.to_timestamp()) {
            return Ok(ts.as_millisecond());
        }
    }
    let local = t.parse::<jiff::civil::DateTime>().ok().or_else(|| {
        t.parse::<jiff::civil::Date>()
            .ok()
            .map(|d| d.to_datetime(jiff::civil::Time::midnight()))
    });
    match local {
        Some(dt) => tz
            .to_ambiguous_timestamp(dt)
            .unambiguous()
            .map(|ts| ts.as_millisecond())
            .map_err(|_| {
                bad(format!(
                    "{dt} is skipped or repeated in {zone} (a DST change): give the offset, e.g. {}",
                    fmt_time(
                        tz.to_ambiguous_timestamp(dt)
                            .compatible()
                            .map(|ts| ts.as_millisecond())
                            .unwrap_or(0),
                        tz
                    )
                ))
            }),
        None => Err(bad(format!(
            "expected a time such as 2027-12-24T06:00 (local, {zone}), \"2027-12-24 06:00:00 +08:00\" or 2027-12-23T22:00:00Z"
        ))),
    }
}

/// A step of the wall clock the station saw while it ran (its `wall_clock_stepped` event,
/// `plc::program::WALL_CLOCK_STEP_MS` or more against the monotonic clock).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct ClockStep {
    /// The clock's reading just after the step (the event's time).
    pub wall_ms: i64,
    /// What it would have read without the step.
    pub from_wall_ms: i64,
    /// The step, ms; forward if positive.
    pub by_ms: i64,
}

/// Feeds dated after the clock, and the feed before the first of them.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Ahead {
    /// The feed before the first one ahead (by id), if any.
    pub before: Option<FeedTimes>,
    /// Feeds whose intent or end is later than the clock, by id (a feed during which the
    /// clock stepped forward has its intent before the clock and its end ahead).
    pub feeds: Vec<FeedTimes>,
    /// The earliest time stamp (intent or end) ahead of the clock: the `--from` that selects
    /// every stamp ahead and none that is not.
    pub from_ms: Option<i64>,
    /// The time stamp before the first one ahead, in ledger order (the intent of a feed
    /// whose end is ahead, else the end of the feed before): the last one the clock dated
    /// right, if any.
    pub last_right_ms: Option<i64>,
    /// The latest time stamp dated right that is recorded before a stamp ahead: the one the
    /// furthest shift back ([`Ahead::most_shift_ms`]) brings a stamp ahead to. It is
    /// [`Ahead::last_right_ms`] unless the ids were already out of time order.
    pub latest_right_ms: Option<i64>,
    /// The steps forward the station recorded between [`Ahead::last_right_ms`] and the first
    /// stamp ahead (with no stamp dated right, the latest steps that together bring the
    /// stamps ahead to the clock): the likely cause, and the shift that would undo it
    /// ([`Ahead::with_steps`]; empty from [`ahead`] alone).
    pub clock_steps: Vec<ClockStep>,
    /// The shift nearest zero that fits: every stamp ahead at or before the clock and before
    /// the stamps after it that stay (the least a correction needs).
    pub least_shift_ms: Option<i64>,
    /// The shift back that puts a stamp ahead at the latest stamp recorded before it
    /// ([`Ahead::latest_right_ms`]; the most a correction may move them back).
    pub most_shift_ms: Option<i64>,
}

/// Which of a feed's two time stamps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stamp {
    Intent,
    End,
}

/// The stamp as a noun ("the intent", "the end").
impl std::fmt::Display for Stamp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.noun())
    }
}

impl Stamp {
    fn name(self) -> &'static str {
        match self {
            Stamp::Intent => "decided",
            Stamp::End => "ended",
        }
    }

    /// What happened at the stamp, for messages ("feed 1, which ended at ...").
    fn past(self) -> &'static str {
        match self {
            Stamp::Intent => "was decided",
            Stamp::End => "ended",
        }
    }

    /// The stamp as a noun, for messages ("the intent of feed 2").
    fn noun(self) -> &'static str {
        match self {
            Stamp::Intent => "the intent",
            Stamp::End => "the end",
        }
    }
}

/// The time stamps of `all` in ledger order (by feed id, intent then end): the index of the
/// feed in `all`, which stamp, its time.
fn stamps(all: &[FeedTimes]) -> Vec<(usize, Stamp, i64)> {
    all.iter()
        .enumerate()
        .flat_map(|(i, f)| {
            std::iter::once((i, Stamp::Intent, f.intent_ms))
                .chain(f.closed_ms.map(|c| (i, Stamp::End, c)))
        })
        .collect()
}

/// The feeds of `all` (by id) that lie ahead of `now_ms`, with the range of shifts that
/// would bring all their stamps ahead back without reordering the ledger.
pub fn ahead(all: &[FeedTimes], now_ms: i64) -> Ahead {
    let st = stamps(all);
    let feeds: Vec<FeedTimes> = all
        .iter()
        .filter(|f| f.last_ms() > now_ms)
        .copied()
        .collect();
    let first_idx = feeds
        .first()
        .and_then(|f| all.iter().position(|a| a.feed_id == f.feed_id));
    let before = first_idx.and_then(|i| i.checked_sub(1)).map(|i| all[i]);
    let first_pos = st.iter().position(|s| s.2 > now_ms);
    let last_right_ms = first_pos.and_then(|p| p.checked_sub(1)).map(|p| st[p].2);
    let ahead_ms = st.iter().map(|s| s.2).filter(|&t| t > now_ms);
    // The shift nearest zero that fits: every stamp ahead at or before the clock, and at or
    // before every stamp after it in ledger order that stays (a feed's end recorded after
    // the clock stepped back during it, a feed recorded since). The furthest back: every
    // stamp ahead at or after every stamp before it that stays, the latest of which is
    // `latest_right_ms`. Each stamp is compared with the latest earlier one on the other
    // side (every pair, not only neighbours: see `check_order`).
    let to_clock = ahead_ms.clone().max().map(|l| now_ms.saturating_sub(l));
    let (mut ahead_max, mut right_max): (Option<i64>, Option<i64>) = (None, None);
    let (mut to_next, mut most, mut latest_right_ms): (Option<i64>, Option<i64>, Option<i64>) =
        (None, None, None);
    for &(_, _, t) in &st {
        if t > now_ms {
            if let Some(r) = right_max
                && most.is_none_or(|m| r.saturating_sub(t) > m)
            {
                most = Some(r.saturating_sub(t));
                latest_right_ms = Some(r);
            }
            ahead_max = ahead_max.max(Some(t));
        } else {
            if let Some(a) = ahead_max {
                let fit = t.saturating_sub(a);
                to_next = Some(to_next.map_or(fit, |n| n.min(fit)));
            }
            right_max = right_max.max(Some(t));
        }
    }
    let least = match (to_clock, to_next) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    };
    Ahead {
        before,
        feeds,
        from_ms: ahead_ms.min(),
        last_right_ms,
        latest_right_ms,
        clock_steps: Vec::new(),
        least_shift_ms: least,
        most_shift_ms: most,
    }
}

impl Ahead {
    /// Keeps the steps of `steps` that can have dated these feeds: forward, after the last
    /// stamp dated right ([`Ahead::last_right_ms`], by its recorded time) and no later than
    /// the first stamp ahead. A step's own time is on the new clock, so a step forward that
    /// dated the first stamp ahead lies between the two (also a step during a feed: after
    /// its intent, at or before its end).
    pub fn with_steps(mut self, steps: &[ClockStep]) -> Ahead {
        let Some(first) = self.from_ms else {
            return self;
        };
        let candidates = steps.iter().filter(|s| {
            s.by_ms > 0
                && s.wall_ms <= first
                && self.last_right_ms.is_none_or(|a| s.from_wall_ms >= a)
        });
        // With no stamp dated right before them, every step forward in the station's history
        // lies before the first stamp ahead, the right one that set a dead RTC's 1970 clock
        // at the first boot too (undoing that would date the feeds in 1971): only the latest
        // steps are named, going back until together they bring every stamp ahead to the
        // clock (the least shift that fits). Naming only the latest left two wrong steps
        // (a year, then a day) with a command that stays ahead and is refused.
        self.clock_steps = match self.last_right_ms {
            Some(_) => candidates.copied().collect(),
            None => {
                let need = self.least_shift_ms.map_or(0, i64::saturating_neg);
                let mut latest: Vec<ClockStep> = candidates.copied().collect();
                latest.sort_by_key(|s| std::cmp::Reverse(s.wall_ms));
                let (mut covered, mut named) = (0i64, Vec::new());
                for s in latest {
                    if covered >= need && !named.is_empty() {
                        break;
                    }
                    covered = covered.saturating_add(s.by_ms);
                    named.push(s);
                }
                named.reverse();
                named
            }
        };
        self
    }
}

/// `ms + by` for feed `feed_id`'s `stamp`: refused if it overflows or falls before 1970.
fn shifted(
    ms: i64,
    by: i64,
    feed_id: u64,
    stamp: Stamp,
    tz: &TimeZone,
) -> Result<i64, RetimeError> {
    let new = ms.checked_add(by).ok_or(RetimeError::Overflow {
        feed_id,
        shift: fmt_shift(by),
    })?;
    if new < 0 {
        return Err(RetimeError::OutOfRange {
            feed_id,
            stamp: stamp.noun().into(),
            shift: fmt_shift(by),
            new_at: if jiff::Timestamp::from_millisecond(new).is_ok() {
                fmt_time(new, tz)
            } else {
                "a time before the year -9999".into()
            },
        });
    }
    Ok(new)
}

/// The feeds of `all` once `moves` are applied, in the same order.
fn applied(all: &[FeedTimes], moves: &[Move]) -> Vec<FeedTimes> {
    let moved: HashMap<u64, &Move> = moves.iter().map(|m| (m.feed.feed_id, m)).collect();
    all.iter()
        .map(|f| match moved.get(&f.feed_id) {
            Some(m) => FeedTimes {
                intent_ms: m.intent_ms,
                closed_ms: m.closed_ms,
                ..*f
            },
            None => *f,
        })
        .collect()
}

/// The newest time of `all` once `moves` are applied.
fn newest_after(all: &[FeedTimes], moves: &[Move]) -> Option<i64> {
    applied(all, moves).iter().map(FeedTimes::last_ms).max()
}

/// Checks the order of the ledger once `moves` are applied: no stamp before a stamp that
/// precedes it in ledger order (by feed id, intent then end: a feed's end before its
/// intent, a feed's intent or end before the intent or end of any feed recorded before it),
/// where the move made that so. A pair the move does not touch keeps an inversion the
/// record had; one it touches must come out in order (a move that only narrowed a feed's
/// end-before-intent, taking its intent back to 40 min after its end and past the next
/// feed, was let through). Every pair is checked, not only
/// neighbours: a ledger whose ids were already out of time order (an RTC that was reset
/// backwards and then stepped ahead) could otherwise take a moved feed before an older one
/// that is not its neighbour. A pair's gap changes only when exactly one of its stamps
/// moves (every moved stamp moves by the same shift), so each stamp is compared with the
/// latest earlier stamp on the other side of the move, a pair whose gap the move changed:
/// out of order if the later stamp now comes first. O(n) with two running maxima.
/// Returns the feeds before the first and after the last moved one.
///
/// `restoring`: an undo, which puts the correction's feeds back where the station recorded
/// them; a pair of stamps of those feeds alone gets back the gap it had then, inverted or
/// not (a feed during which the clock stepped back ended before its recorded intent), so
/// only pairs with a feed outside them (one recorded or corrected since) are checked.
fn check_order(
    all: &[FeedTimes],
    moves: &[Move],
    shift_ms: i64,
    restoring: bool,
    tz: &TimeZone,
) -> Result<(Option<FeedTimes>, Option<FeedTimes>), RetimeError> {
    let moved_feeds: std::collections::HashSet<u64> =
        moves.iter().map(|m| m.feed.feed_id).collect();
    let restored = |i: usize| restoring && moved_feeds.contains(&all[i].feed_id);
    let (old_st, new_st) = (stamps(all), stamps(&applied(all, moves)));
    // The latest earlier stamp that moved (its new time) and the latest that stays
    // (leaving out, in an undo, the restored feeds' own), each with its place in the stamps.
    let mut moved_max: Option<(i64, usize)> = None;
    let mut kept_max: Option<(i64, usize)> = None;
    let later = |m: Option<(i64, usize)>, t: i64, k: usize| match m {
        Some((mt, _)) if mt >= t => m,
        _ => Some((t, k)),
    };
    // The first pair out of order (the earlier stamp's place, the later one's), and the
    // most a shift may move the stamps back: each moved one at or after the latest earlier
    // one that stays (the refusal's hint).
    let mut first_err: Option<(usize, usize)> = None;
    let mut limit: Option<i64> = None;
    for (k, (&(i, _, old), &(_, _, now))) in old_st.iter().zip(&new_st).enumerate() {
        let moved = old != now;
        let against = if moved {
            if let Some((t, _)) = kept_max {
                limit = limit.max(Some(t.saturating_sub(old)));
            }
            kept_max
        } else if restored(i) {
            None
        } else {
            moved_max
        };
        if first_err.is_none()
            && let Some((t, j)) = against
            && now < t
        {
            first_err = Some((j, k));
        }
        if moved {
            moved_max = later(moved_max, now, k);
        } else if !restored(i) {
            kept_max = later(kept_max, old, k);
        }
    }
    if let Some((j, k)) = first_err {
        let ((fi, stamp, old), (gi, g_stamp, _)) = (old_st[k], old_st[j]);
        let (now, g_now) = (new_st[k].2, new_st[j].2);
        let (f, g) = (all[fi].feed_id, all[gi].feed_id);
        let at = |stamp: Stamp, t: i64| format!("{} at {}", stamp.past(), fmt_time(t, tz));
        return Err(if f == g {
            RetimeError::EndBeforeIntent {
                feed_id: f,
                shift: fmt_shift(shift_ms),
                intent_at: fmt_time(g_now, tz),
                end_at: fmt_time(now, tz),
            }
        } else if now != old {
            RetimeError::BeforeNeighbour {
                feed_id: f,
                stamp,
                shift: fmt_shift(shift_ms),
                new_at: fmt_time(now, tz),
                neighbour_id: g,
                neighbour_at: at(g_stamp, g_now),
                limit: fmt_shift(limit.unwrap_or(g_now.saturating_sub(old))),
            }
        } else {
            RetimeError::AfterNeighbour {
                feed_id: g,
                stamp: g_stamp.noun().into(),
                shift: fmt_shift(shift_ms),
                new_at: fmt_time(g_now, tz),
                neighbour_id: f,
                neighbour_at: at(stamp, old),
            }
        });
    }
    let idx =
        |m: Option<&Move>| m.and_then(|m| all.iter().position(|f| f.feed_id == m.feed.feed_id));
    let before = idx(moves.first())
        .and_then(|i| i.checked_sub(1))
        .map(|i| all[i]);
    let after = idx(moves.last()).and_then(|i| all.get(i + 1).copied());
    Ok((before, after))
}

/// Plans a correction of the feeds `all` (every feed of the ledger, by id) at clock
/// `now_ms`: the time stamps `sel` selects, moved by `shift`. A feed's intent is selected if
/// it lies in `[from, to]`, its end if it is at or after `from` and the intent at or before
/// `to` (so a feed whose intent is before the window and end in it, one during which the
/// clock stepped forward, has only its end moved). Refuses (naming the feed and the times,
/// in `tz`) a selection that is empty or not one run of consecutive stamps, one with a
/// stamp not ahead of `now_ms` (only those are moved), a shift that is not back in time,
/// one that would put a stamp before 1970, one that would reorder the ledger, and one that
/// would leave a moved stamp after `now_ms`.
pub fn plan(
    all: &[FeedTimes],
    sel: Selection,
    shift: ShiftSpec,
    now_ms: i64,
    tz: &TimeZone,
) -> Result<Plan, RetimeError> {
    let st = stamps(all);
    let inside = |&(i, _, ms): &(usize, Stamp, i64)| {
        ms >= sel.from_ms && sel.to_ms.is_none_or(|t| all[i].intent_ms <= t)
    };
    let (Some(first), Some(last)) = (st.iter().position(inside), st.iter().rposition(inside))
    else {
        return Err(RetimeError::NothingSelected {
            from: fmt_time(sel.from_ms, tz),
            to: sel.to_ms.map(|t| fmt_time(t, tz)),
            newest: all
                .iter()
                .max_by_key(|f| f.last_ms())
                .map(|f| format!("feed {} at {}", f.feed_id, fmt_time(f.last_ms(), tz))),
        });
    };
    if let Some(&(i, stamp, ms)) = st[first..=last].iter().find(|s| !inside(s)) {
        return Err(RetimeError::NotConsecutive {
            feed_id: all[i].feed_id,
            at: format!("{} at {}", stamp.name(), fmt_time(ms, tz)),
            first: all[st[first].0].feed_id,
            last: all[st[last].0].feed_id,
        });
    }
    if let Some(&(i, stamp, ms)) = st[first..=last].iter().find(|s| s.2 <= now_ms) {
        return Err(RetimeError::NotAhead {
            feed_id: all[i].feed_id,
            stamp: stamp.name().into(),
            at: fmt_time(ms, tz),
            now: fmt_time(now_ms, tz),
        });
    }
    let shift_ms = match shift {
        ShiftSpec::By(ms) => ms,
        ShiftSpec::FirstAt(t) => t.saturating_sub(st[first].2),
    };
    if shift_ms >= 0 {
        return Err(RetimeError::NotBack {
            shift: fmt_shift(shift_ms),
        });
    }
    let mut moves: Vec<Move> = Vec::new();
    for &(i, stamp, ms) in &st[first..=last] {
        let f = all[i];
        let new = shifted(ms, shift_ms, f.feed_id, stamp, tz)?;
        if moves.last().is_none_or(|m| m.feed.feed_id != f.feed_id) {
            moves.push(Move {
                feed: f,
                intent_ms: f.intent_ms,
                closed_ms: f.closed_ms,
            });
        }
        let m = moves.last_mut().expect("pushed");
        match stamp {
            Stamp::Intent => m.intent_ms = new,
            Stamp::End => m.closed_ms = Some(new),
        }
    }
    let (before, after) = check_order(all, &moves, shift_ms, false, tz)?;
    // Every moved stamp (the feed, its new time, its time now), the latest first.
    if let Some((m, new, old)) = moves
        .iter()
        .flat_map(|m| {
            [
                Some((m.intent_ms, m.feed.intent_ms)),
                m.closed_ms.zip(m.feed.closed_ms),
            ]
            .into_iter()
            .flatten()
            .filter(|(new, old)| new != old)
            .map(move |(new, old)| (m, new, old))
        })
        .max_by_key(|(_, new, _)| *new)
        .filter(|(_, new, _)| *new > now_ms)
    {
        return Err(RetimeError::StillAhead {
            feed_id: m.feed.feed_id,
            shift: fmt_shift(shift_ms),
            new_at: fmt_time(new, tz),
            now: fmt_time(now_ms, tz),
            needed: fmt_shift(now_ms.saturating_sub(old)),
        });
    }
    Ok(Plan {
        shift_ms,
        newest_after_ms: newest_after(all, &moves),
        moves,
        before,
        after,
        roster: Vec::new(),
    })
}

/// One feed a recorded correction moved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Retimed {
    pub feed_id: u64,
    pub old_intent_ms: i64,
    pub new_intent_ms: i64,
    pub old_closed_ms: Option<i64>,
    pub new_closed_ms: Option<i64>,
}

/// Plans the undo of correction `id` (`shift_ms` its shift, `rows` the feeds it moved) over
/// `all` (every feed, by id): every feed must still be where the correction put it, and
/// moving them back must not reorder them with feeds recorded since.
pub fn plan_undo_moves(
    id: i64,
    shift_ms: i64,
    rows: &[Retimed],
    all: &[FeedTimes],
    tz: &TimeZone,
) -> Result<Plan, RetimeError> {
    let index: HashMap<u64, usize> = all
        .iter()
        .enumerate()
        .map(|(i, f)| (f.feed_id, i))
        .collect();
    let what = format!("correction {id}");
    let show = |intent: i64, closed: Option<i64>| match closed {
        Some(c) => format!("{} (ended {})", fmt_time(intent, tz), fmt_time(c, tz)),
        None => format!("{} (open)", fmt_time(intent, tz)),
    };
    let mut moves = Vec::new();
    for r in rows {
        let now = index.get(&r.feed_id).map(|&i| all[i]);
        match now {
            Some(f) if f.intent_ms == r.new_intent_ms && f.closed_ms == r.new_closed_ms => {
                moves.push(Move {
                    feed: f,
                    intent_ms: r.old_intent_ms,
                    closed_ms: r.old_closed_ms,
                });
            }
            Some(f)
                if f.intent_ms == r.new_intent_ms
                    && r.new_closed_ms.is_none()
                    && r.old_closed_ms.is_none() =>
            {
                return Err(RetimeError::ClosedSince {
                    id,
                    feed_id: f.feed_id,
                    intent_at: fmt_time(f.intent_ms, tz),
                    end_at: f.closed_ms.map(|c| fmt_time(c, tz)).unwrap_or_default(),
                    back_at: fmt_time(r.old_intent_ms, tz),
                });
            }
            other => {
                return Err(RetimeError::MovedSince {
                    feed_id: r.feed_id,
                    what,
                    expected: show(r.new_intent_ms, r.new_closed_ms),
                    found: other.map_or("missing".into(), |f| show(f.intent_ms, f.closed_ms)),
                });
            }
        }
    }
    if moves.is_empty() {
        return Err(RetimeError::UnknownCorrection { id });
    }
    moves.sort_by_key(|m| m.feed.feed_id);
    let undo_shift = shift_ms.saturating_neg();
    let (before, after) = check_order(all, &moves, undo_shift, true, tz)?;
    Ok(Plan {
        shift_ms: undo_shift,
        newest_after_ms: newest_after(all, &moves),
        moves,
        before,
        after,
        roster: Vec::new(),
    })
}

/// The roster dates (`since`: tag and date, by tag) a correction by `shift_ms` moves with
/// its feeds: every date after the clock (`now_ms`), which only a clock that was ahead can
/// have written, by the shift and to the clock at the latest (a date the shift leaves ahead
/// would still deny the animal its carry-over until the clock reaches it), and not before
/// 1970. A date at or before the clock stays: it may be late too, but costs at most the
/// carry-over of the day it was written, and nothing says by how much.
pub fn plan_roster(since: &[(u64, i64)], shift_ms: i64, now_ms: i64) -> Vec<RosterMove> {
    since
        .iter()
        .filter(|&&(_, t)| t > now_ms)
        .map(|&(tag, t)| RosterMove {
            tag,
            since_ms: t,
            to_ms: t.saturating_add(shift_ms).min(now_ms).max(0),
        })
        .collect()
}

/// The undo of correction `id`'s roster moves (`rows`, as recorded) over the roster now
/// (`since`): every date must still be where the correction put it.
pub fn plan_undo_roster(
    id: i64,
    rows: &[RosterMove],
    since: &[(u64, i64)],
    tz: &TimeZone,
) -> Result<Vec<RosterMove>, RetimeError> {
    let now: HashMap<u64, i64> = since.iter().copied().collect();
    rows.iter()
        .map(|r| match now.get(&r.tag) {
            Some(&t) if t == r.to_ms => Ok(RosterMove {
                tag: r.tag,
                since_ms: t,
                to_ms: r.since_ms,
            }),
            other => Err(RetimeError::RosterMovedSince {
                id,
                tag: r.tag,
                expected: fmt_time(r.to_ms, tz),
                found: other.map_or("not on the roster".into(), |&t| fmt_time(t, tz)),
            }),
        })
        .collect()
}

/// A recorded correction.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Correction {
    pub id: i64,
    /// When it was applied, by the clock of that moment (ms since the epoch).
    pub applied_wall_ms: i64,
    /// Who applied it (`--by`, else the login name).
    pub operator: String,
    pub reason: String,
    pub shift_ms: i64,
    /// The window it was asked for (None for an undo).
    pub from_ms: Option<i64>,
    pub to_ms: Option<i64>,
    pub first_feed_id: u64,
    pub last_feed_id: u64,
    pub feeds: u64,
    /// How many roster dates (`animals.since_wall_ms`) it moved: its rows in
    /// `roster_retimes` (0 in a file older than version 3, whose corrections moved none).
    /// A correction of feeds moves the roster dates after the clock with them, so `feeds`
    /// alone does not say all it did.
    pub roster_dates: u64,
    /// The correction this one undoes.
    pub undoes: Option<i64>,
    /// The correction that undid this one.
    pub undone_by: Option<i64>,
}

/// Who, when and why, for [`SqliteStore::apply_correction`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CorrectionInfo {
    pub applied_wall_ms: i64,
    pub operator: String,
    pub reason: String,
    pub from_ms: Option<i64>,
    pub to_ms: Option<i64>,
    /// Set for an undo: the correction it undoes.
    pub undoes: Option<i64>,
}

impl SqliteStore {
    pub(crate) fn retime_err(&self, source: RetimeError) -> LedgerError {
        LedgerError::retime(self.path(), source)
    }

    /// Every feed's times, by feed id.
    pub fn feed_times(&self) -> Result<Vec<FeedTimes>, LedgerError> {
        let during = "reading the feeds' times";
        let e = |e| classify(self.path(), during, e);
        let mut st = self
            .conn
            .prepare(
                "SELECT feed_id, tag, intent_wall_ms, closed_wall_ms FROM feeds ORDER BY feed_id",
            )
            .map_err(e)?;
        let rows = st
            .query_map([], |r| {
                Ok(FeedTimes {
                    feed_id: r.get::<_, i64>(0)? as u64,
                    tag: r.get::<_, i64>(1)? as u64,
                    intent_ms: r.get(2)?,
                    closed_ms: r.get(3)?,
                })
            })
            .map_err(e)?;
        rows.collect::<Result<_, _>>().map_err(e)
    }

    /// The wall clock's steps the station recorded (`wall_clock_stepped` events), oldest
    /// first. A body that is not such an event is a [`LedgerError::BadRecord`].
    pub fn clock_steps(&self) -> Result<Vec<ClockStep>, LedgerError> {
        use plc::events::{Event, EventKind};
        self.events_of("wall_clock_stepped")?
            .into_iter()
            .map(
                |row| match <Event as serde::Deserialize>::deserialize(&row.body) {
                    Ok(Event {
                        kind:
                            EventKind::WallClockStepped {
                                by_ms,
                                from_wall_ms,
                            },
                        ..
                    }) => Ok(ClockStep {
                        wall_ms: row.wall_ms,
                        from_wall_ms,
                        by_ms,
                    }),
                    other => Err(LedgerError::BadRecord {
                        path: self.path().to_path_buf(),
                        detail: format!(
                            "wall_clock_stepped event at {} ms: {}",
                            row.wall_ms,
                            match other {
                                Err(e) => e.to_string(),
                                Ok(ev) => format!("holds {:?}", ev.kind),
                            }
                        ),
                    }),
                },
            )
            .collect()
    }

    /// The recorded corrections, oldest first (none in a version-1 file).
    pub fn corrections(&self) -> Result<Vec<Correction>, LedgerError> {
        if !self.has_corrections()? {
            return Ok(Vec::new());
        }
        let during = "reading the clock corrections";
        let e = |e| classify(self.path(), during, e);
        // `roster_retimes` came with version 3: an older file's corrections moved no date.
        let roster_dates = if self.schema_version()? >= 3 {
            "(SELECT COUNT(*) FROM roster_retimes r WHERE r.correction_id = c.id)"
        } else {
            "0"
        };
        let mut st = self
            .conn
            .prepare(&format!(
                "SELECT id, applied_wall_ms, operator, reason, shift_ms, from_ms, to_ms,
                        first_feed_id, last_feed_id, feeds, undoes, undone_by, {roster_dates}
                 FROM clock_corrections c ORDER BY id"
            ))
            .map_err(e)?;
        let rows = st
            .query_map([], |r| {
                Ok(Correction {
                    id: r.get(0)?,
                    applied_wall_ms: r.get(1)?,
                    operator: r.get(2)?,
                    reason: r.get(3)?,
                    shift_ms: r.get(4)?,
                    from_ms: r.get(5)?,
                    to_ms: r.get(6)?,
                    first_feed_id: r.get::<_, i64>(7)? as u64,
                    last_feed_id: r.get::<_, i64>(8)? as u64,
                    feeds: r.get::<_, i64>(9)? as u64,
                    undoes: r.get(10)?,
                    undone_by: r.get(11)?,
                    roster_dates: r.get::<_, i64>(12)? as u64,
                })
            })
            .map_err(e)?;
        rows.collect::<Result<_, _>>().map_err(e)
    }

    /// The feeds correction `id` moved, by feed id.
    pub fn retimed_by(&self, id: i64) -> Result<Vec<Retimed>, LedgerError> {
        if !self.has_corrections()? {
            return Ok(Vec::new());
        }
        let during = "reading a correction's feeds";
        let e = |e| classify(self.path(), during, e);
        let mut st = self
            .conn
            .prepare(
                "SELECT feed_id, old_intent_wall_ms, new_intent_wall_ms, old_closed_wall_ms,
                        new_closed_wall_ms
                 FROM feed_retimes WHERE correction_id = ?1 ORDER BY feed_id",
            )
            .map_err(e)?;
        let rows = st
            .query_map(params![id], |r| {
                Ok(Retimed {
                    feed_id: r.get::<_, i64>(0)? as u64,
                    old_intent_ms: r.get(1)?,
                    new_intent_ms: r.get(2)?,
                    old_closed_ms: r.get(3)?,
                    new_closed_ms: r.get(4)?,
                })
            })
            .map_err(e)?;
        rows.collect::<Result<_, _>>().map_err(e)
    }

    /// Every animal's roster date (`since_wall_ms`), by tag.
    pub fn roster_since(&self) -> Result<Vec<(u64, i64)>, LedgerError> {
        let during = "reading the roster's dates";
        let e = |e| classify(self.path(), during, e);
        let mut st = self
            .conn
            .prepare("SELECT tag, since_wall_ms FROM animals ORDER BY tag")
            .map_err(e)?;
        let rows = st
            .query_map([], |r| Ok((r.get::<_, i64>(0)? as u64, r.get(1)?)))
            .map_err(e)?;
        rows.collect::<Result<_, _>>().map_err(e)
    }

    /// The roster dates correction `id` moved, by tag (none in a file older than version 3,
    /// whose corrections moved none).
    pub fn roster_retimed_by(&self, id: i64) -> Result<Vec<RosterMove>, LedgerError> {
        if self.schema_version()? < 3 {
            return Ok(Vec::new());
        }
        let during = "reading a correction's roster dates";
        let e = |e| classify(self.path(), during, e);
        let mut st = self
            .conn
            .prepare(
                "SELECT tag, old_since_wall_ms, new_since_wall_ms
                 FROM roster_retimes WHERE correction_id = ?1 ORDER BY tag",
            )
            .map_err(e)?;
        let rows = st
            .query_map(params![id], |r| {
                Ok(RosterMove {
                    tag: r.get::<_, i64>(0)? as u64,
                    since_ms: r.get(1)?,
                    to_ms: r.get(2)?,
                })
            })
            .map_err(e)?;
        rows.collect::<Result<_, _>>().map_err(e)
    }

    /// Plans a correction over the ledger's feeds ([`plan`]) and roster ([`plan_roster`]).
    pub fn plan_retime(
        &self,
        sel: Selection,
        shift: ShiftSpec,
        now_ms: i64,
        tz: &TimeZone,
    ) -> Result<Plan, LedgerError> {
        let all = self.feed_times()?;
        let since = self.roster_since()?;
        match plan(&all, sel, shift, now_ms, tz) {
            Ok(mut p) => {
                p.roster = plan_roster(&since, p.shift_ms, now_ms);
                Ok(p)
            }
            // No feed is dated after the clock but roster dates are (a station first started
            // with its clock ahead, corrected before it fed): they are corrected alone.
            Err(RetimeError::NothingSelected { .. })
                if ahead(&all, now_ms).feeds.is_empty() && since.iter().any(|s| s.1 > now_ms) =>
            {
                let shift_ms = match shift {
                    ShiftSpec::By(ms) => ms,
                    ShiftSpec::FirstAt(t) => {
                        return Err(self.retime_err(RetimeError::BadArgument {
                            flag: "--first-at".into(),
                            text: fmt_time(t, tz),
                            why: "no feed is dated after the clock, only roster dates: give the \
                              clock's error with --shift"
                                .into(),
                        }));
                    }
                };
                if shift_ms >= 0 {
                    return Err(self.retime_err(RetimeError::NotBack {
                        shift: fmt_shift(shift_ms),
                    }));
                }
                Ok(Plan::roster_only(
                    shift_ms,
                    &all,
                    plan_roster(&since, shift_ms, now_ms),
                ))
            }
            Err(e) => Err(self.retime_err(e)),
        }
    }

    /// Plans the undo of correction `id` ([`plan_undo_moves`]).
    pub fn plan_undo(&self, id: i64, tz: &TimeZone) -> Result<(Correction, Plan), LedgerError> {
        let corr = self
            .corrections()?
            .into_iter()
            .find(|c| c.id == id)
            .ok_or_else(|| self.retime_err(RetimeError::UnknownCorrection { id }))?;
        if let Some(by) = corr.undone_by {
            return Err(self.retime_err(RetimeError::AlreadyUndone { id, by }));
        }
        if let Some(undoes) = corr.undoes {
            return Err(self.retime_err(RetimeError::UndoOfUndo { id, undoes }));
        }
        let rows = self.retimed_by(id)?;
        let all = self.feed_times()?;
        let roster = plan_undo_roster(id, &self.roster_retimed_by(id)?, &self.roster_since()?, tz)
            .map_err(|e| self.retime_err(e))?;
        if rows.is_empty() && !roster.is_empty() {
            let p = Plan::roster_only(corr.shift_ms.saturating_neg(), &all, roster);
            return Ok((corr, p));
        }
        let mut p =
            plan_undo_moves(id, corr.shift_ms, &rows, &all, tz).map_err(|e| self.retime_err(e))?;
        p.roster = roster;
        Ok((corr, p))
    }

    /// Applies `plan` as a new correction in one transaction and returns its id: moves the
    /// feeds (keeping the recorded times in `recorded_*` on a feed's first move, and clearing
    /// them once it is back where it was recorded) and the roster dates, records the
    /// correction and every feed and roster date it moved, and for an undo marks the undone correction; a file of an older schema is
    /// migrated in the same transaction. A feed that is not where the plan found it rolls
    /// everything back. Use on a store from [`SqliteStore::open_exclusive`].
    pub fn apply_correction(
        &mut self,
        plan: &Plan,
        info: &CorrectionInfo,
    ) -> Result<i64, LedgerError> {
        let path = self.path().to_path_buf();
        let during = "recording the clock correction";
        let e = |e| classify(&path, during, e);
        if plan.moves.is_empty() && plan.roster.is_empty() {
            return Err(LedgerError::retime(
                &path,
                RetimeError::NothingSelected {
                    from: "-".into(),
                    to: None,
                    newest: None,
                },
            ));
        }
        // A correction of roster dates alone records feeds 0 to 0.
        let first_id = plan.moves.first().map_or(0, |m| m.feed.feed_id as i64);
        let last_id = plan.moves.last().map_or(0, |m| m.feed.feed_id as i64);
        // A moved feed's recorded feeding day follows its corrected intent: the day was
        // wrong because the clock was. Dated by the rule the ledger saved last (none saved:
        // left to be computed when read).
        let day_rules = self.saved_config()?.map(|c| c.rules()).transpose()?;
        let tx = self.conn.transaction().map_err(e)?;
        // An older file is migrated here, with the correction: a refused correction never
        // reaches this, and a failed one rolls the migration back with it.
        SqliteStore::migrate_in(&tx, &path)?;
        tx.execute(
            "INSERT INTO clock_corrections (applied_wall_ms, operator, reason, shift_ms, from_ms,
                    to_ms, first_feed_id, last_feed_id, feeds, undoes)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
            params![
                info.applied_wall_ms,
                info.operator,
                info.reason,
                plan.shift_ms,
                info.from_ms,
                info.to_ms,
                first_id,
                last_id,
                plan.moves.len() as i64,
                info.undoes
            ],
        )
        .map_err(e)?;
        let id = tx.last_insert_rowid();
        for m in &plan.moves {
            let f = m.feed;
            let n = tx
                .execute(
                    "UPDATE feeds SET intent_wall_ms = ?2, closed_wall_ms = ?3,
                        recorded_intent_wall_ms = COALESCE(recorded_intent_wall_ms, intent_wall_ms),
                        recorded_closed_wall_ms = CASE WHEN recorded_intent_wall_ms IS NULL
                            THEN closed_wall_ms ELSE recorded_closed_wall_ms END
                     WHERE feed_id = ?1 AND intent_wall_ms = ?4 AND closed_wall_ms IS ?5",
                    params![
                        f.feed_id as i64,
                        m.intent_ms,
                        m.closed_ms,
                        f.intent_ms,
                        f.closed_ms
                    ],
                )
                .map_err(e)?;
            if n != 1 {
                return Err(LedgerError::retime(
                    &path,
                    RetimeError::MovedSince {
                        feed_id: f.feed_id,
                        what: "the plan".into(),
                        expected: fmt_time(f.intent_ms, &TimeZone::UTC),
                        found: "another time".into(),
                    },
                ));
            }
            tx.execute(
                "UPDATE feeds SET feeding_day = ?2 WHERE feed_id = ?1",
                params![
                    f.feed_id as i64,
                    day_rules
                        .as_ref()
                        .map(|r| r.feeding_day(m.intent_ms).to_string())
                ],
            )
            .map_err(e)?;
            // Back where it was recorded (an undo): nothing to keep.
            tx.execute(
                "UPDATE feeds SET recorded_intent_wall_ms = NULL, recorded_closed_wall_ms = NULL
                 WHERE feed_id = ?1 AND recorded_intent_wall_ms = intent_wall_ms
                   AND recorded_closed_wall_ms IS closed_wall_ms",
                params![f.feed_id as i64],
            )
            .map_err(e)?;
            tx.execute(
                "INSERT INTO feed_retimes (correction_id, feed_id, old_intent_wall_ms,
                        new_intent_wall_ms, old_closed_wall_ms, new_closed_wall_ms)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                params![
                    id,
                    f.feed_id as i64,
                    f.intent_ms,
                    m.intent_ms,
                    f.closed_ms,
                    m.closed_ms
                ],
            )
            .map_err(e)?;
        }
        for r in &plan.roster {
            let n = tx
                .execute(
                    "UPDATE animals SET since_wall_ms = ?2 WHERE tag = ?1 AND since_wall_ms = ?3",
                    params![r.tag as i64, r.to_ms, r.since_ms],
                )
                .map_err(e)?;
            if n != 1 {
                return Err(LedgerError::retime(
                    &path,
                    RetimeError::RosterMovedSince {
                        id,
                        tag: r.tag,
                        expected: fmt_time(r.since_ms, &TimeZone::UTC),
                        found: "another date".into(),
                    },
                ));
            }
            tx.execute(
                "INSERT INTO roster_retimes (correction_id, tag, old_since_wall_ms,
                        new_since_wall_ms)
                 VALUES (?1, ?2, ?3, ?4)",
                params![id, r.tag as i64, r.since_ms, r.to_ms],
            )
            .map_err(e)?;
        }
        if let Some(undone) = info.undoes {
            tx.execute(
                "UPDATE clock_corrections SET undone_by = ?1 WHERE id = ?2 AND undone_by IS NULL",
                params![id, undone],
            )
            .map_err(e)?;
        }
        tx.commit().map_err(e)?;
        Ok(id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(id: u64, intent: i64, closed: Option<i64>) -> FeedTimes {
        FeedTimes {
            feed_id: id,
            tag: 236,
            intent_ms: intent,
            closed_ms: closed,
        }
    }

    const DAY: i64 = 86_400_000;

    #[test]
    fn shifts_read_and_print_back() {
        assert_eq!(parse_shift("-365d"), Ok(-365 * DAY));
        assert_eq!(parse_shift("-1d 2h 30m"), Ok(-(DAY + 9_000_000)));
        assert_eq!(parse_shift("-1d2h30m5s7ms"), Ok(-(DAY + 9_005_007)));
        assert_eq!(parse_shift("+2h"), Ok(7_200_000));
        for bad in [
            "",
            "-",
            "365",
            "-365y",
            "-d",
            "- 3x",
            "-99999999999999999999d",
        ] {
            let e = parse_shift(bad).unwrap_err();
            assert!(
                e.to_string().starts_with(&format!("--shift {bad:?}")),
                "{e}"
            );
        }
        for ms in [-365 * DAY, -(DAY + 9_005_007), 1, 0] {
            assert_eq!(parse_shift(&fmt_shift(ms)), Ok(ms), "{}", fmt_shift(ms));
        }
    }

    #[test]
    fn times_read_in_the_ledgers_zone_or_with_an_offset() {
        let tz = TimeZone::get("Asia/Shanghai").unwrap();
        let utc = parse_time("--from", "2027-12-23T22:00:00Z", &tz).unwrap();
        assert_eq!(parse_time("--from", "2027-12-24T06:00", &tz), Ok(utc));
        assert_eq!(parse_time("--from", "2027-12-24 06:00:00", &tz), Ok(utc));
        assert_eq!(parse_time("--from", "2027-12-24T06:00+08:00", &tz), Ok(utc));
        assert_eq!(parse_time("--from", &fmt_time(utc, &tz), &tz), Ok(utc));
        assert_eq!(
            parse_time("--from", "2027-12-24", &tz),
            Ok(utc - 6 * 3_600_000)
        );
        let e = parse_time("--to", "yesterday", &tz)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("--to \"yesterday\": expected a time"), "{e}");
        let ny = TimeZone::get("America/New_York").unwrap();
        let e = parse_time("--from", "2027-03-14T02:30", &ny)
            .unwrap_err()
            .to_string();
        assert!(e.contains("skipped or repeated in America/New_York"), "{e}");
    }

    /// A ledger whose ids are already out of time order (an RTC reset backwards: feed 2 dated
    /// ten days before feed 1) and then a clock ahead (feed 3): a shift that puts feed 3
    /// after its neighbour, feed 2, but before feed 1 reorders the ledger and is refused,
    /// with the hint of the shift that keeps it after feed 1. Only neighbours were compared
    /// before, and this shift went through.
    #[test]
    fn a_moved_feed_is_kept_after_every_older_feed_not_only_its_neighbour() {
        let tz = TimeZone::UTC;
        let all = [
            f(1, 30 * DAY, Some(30 * DAY + 500)),
            f(2, 20 * DAY, Some(20 * DAY + 500)),
            f(3, 400 * DAY, Some(400 * DAY + 500)),
        ];
        let sel = Selection {
            from_ms: 300 * DAY,
            to_ms: None,
        };
        let e = plan(&all, sel, ShiftSpec::By(-375 * DAY), 36 * DAY, &tz).unwrap_err();
        assert!(
            matches!(
                e,
                RetimeError::BeforeNeighbour {
                    feed_id: 3,
                    neighbour_id: 1,
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("is -369d 23h 59m 59s 500ms"), "{e}");
        // The hint's shift fits, and so does a year.
        let hint = -(369 * DAY + 23 * 3_600_000 + 59 * 60_000 + 59_500);
        assert!(plan(&all, sel, ShiftSpec::By(hint), 36 * DAY, &tz).is_ok());
        assert!(plan(&all, sel, ShiftSpec::By(hint - 1), 36 * DAY, &tz).is_err());
        let p = plan(&all, sel, ShiftSpec::By(-365 * DAY), 36 * DAY, &tz).unwrap();
        assert_eq!(p.moves[0].intent_ms, 35 * DAY);
        // `future`'s range says the same: at most back to feed 1's end, not feed 2's.
        let a = ahead(&all, 36 * DAY);
        assert_eq!(a.most_shift_ms, Some(hint));
        assert_eq!(a.latest_right_ms, Some(30 * DAY + 500));
        assert_eq!(a.last_right_ms, Some(20 * DAY + 500));
        // Undone after feed 4 was recorded: feed 3 would go back after feed 4 in time, which
        // is no neighbour of feed 1; refused naming feed 3 and feed 4.
        let mut later = all.to_vec();
        later[2] = f(3, 35 * DAY, Some(35 * DAY + 500));
        later.push(f(4, 36 * DAY, None));
        let rows = [Retimed {
            feed_id: 3,
            old_intent_ms: 400 * DAY,
            new_intent_ms: 35 * DAY,
            old_closed_ms: Some(400 * DAY + 500),
            new_closed_ms: Some(35 * DAY + 500),
        }];
        let e = plan_undo_moves(1, -365 * DAY, &rows, &later, &tz).unwrap_err();
        assert!(
            matches!(
                e,
                RetimeError::AfterNeighbour {
                    feed_id: 3,
                    neighbour_id: 4,
                    ..
                }
            ),
            "{e}"
        );
        assert!(plan_undo_moves(1, -365 * DAY, &rows, &later[..3], &tz).is_ok());
    }

    /// No stamp dated right before the feeds ahead, and two wrong steps forward (a year,
    /// then a day) after the first boot's right one (a 1970 RTC set right): the two wrong
    /// ones are named, their undoing together fits, and the boot's is left out. Naming only
    /// the latest (the day) gave a command that left the feeds ahead and was refused.
    #[test]
    fn with_no_stamp_dated_right_the_latest_steps_that_bring_the_feeds_back_are_named() {
        let tz = TimeZone::UTC;
        let now = 36 * DAY;
        let all = [f(1, 401 * DAY, Some(401 * DAY + 1500))];
        let step = |wall_ms: i64, by_ms: i64| ClockStep {
            wall_ms,
            from_wall_ms: wall_ms - by_ms,
            by_ms,
        };
        let steps = [
            step(DAY, DAY - 30_000),
            step(395 * DAY, 365 * DAY),
            step(397 * DAY, DAY),
        ];
        let a = ahead(&all, now).with_steps(&steps);
        assert_eq!(a.last_right_ms, None);
        let named: Vec<i64> = a.clock_steps.iter().map(|s| s.by_ms).collect();
        assert_eq!(named, [365 * DAY, DAY]);
        let sel = Selection {
            from_ms: a.from_ms.unwrap(),
            to_ms: None,
        };
        assert!(plan(&all, sel, ShiftSpec::By(-366 * DAY), now, &tz).is_ok());
        // One wrong step that brings them back alone: only it.
        let a = ahead(&[f(1, 400 * DAY, Some(400 * DAY + 1500))], now).with_steps(&steps[..2]);
        let named: Vec<i64> = a.clock_steps.iter().map(|s| s.by_ms).collect();
        assert_eq!(named, [365 * DAY]);
    }

    #[test]
    fn a_plan_moves_one_run_and_keeps_the_order() {
        let tz = TimeZone::UTC;
        let all = [
            f(1, 10 * DAY, Some(10 * DAY + 500)),
            f(2, 400 * DAY, Some(400 * DAY + 500)),
            f(3, 400 * DAY + 60_000, None),
        ];
        let sel = Selection {
            from_ms: 300 * DAY,
            to_ms: None,
        };
        let p = plan(&all, sel, ShiftSpec::By(-365 * DAY), 36 * DAY, &tz).unwrap();
        assert_eq!(p.moves.len(), 2);
        assert_eq!(p.moves[0].intent_ms, 35 * DAY);
        assert_eq!(p.moves[1].closed_ms, None);
        assert_eq!(p.newest_after_ms, Some(35 * DAY + 60_000));
        assert_eq!(p.before.map(|b| b.feed_id), Some(1));
        let p2 = plan(&all, sel, ShiftSpec::FirstAt(35 * DAY), 36 * DAY, &tz).unwrap();
        assert_eq!(p2, p);
        // Too far back: before feed 1's end.
        let e = plan(&all, sel, ShiftSpec::By(-395 * DAY), 36 * DAY, &tz).unwrap_err();
        assert!(
            matches!(
                e,
                RetimeError::BeforeNeighbour {
                    feed_id: 2,
                    neighbour_id: 1,
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("-389d 23h 59m 59s 500ms"), "{e}");
        // Not far enough: still ahead of the clock.
        let e = plan(&all, sel, ShiftSpec::By(-300 * DAY), 36 * DAY, &tz).unwrap_err();
        assert!(
            matches!(e, RetimeError::StillAhead { feed_id: 3, .. }),
            "{e}"
        );
        // Forward, or nothing.
        assert!(matches!(
            plan(&all, sel, ShiftSpec::By(DAY), 36 * DAY, &tz),
            Err(RetimeError::NotBack { .. })
        ));
        // A window that skips a feed in the middle of the run.
        let all2 = [f(1, 10, None), f(2, 20, None), f(3, 30, None)];
        let e = plan(
            &[all2[0], f(2, 5, None), all2[2]],
            Selection {
                from_ms: 10,
                to_ms: None,
            },
            ShiftSpec::By(-1),
            100,
            &tz,
        )
        .unwrap_err();
        assert!(
            matches!(e, RetimeError::NotConsecutive { feed_id: 2, .. }),
            "{e}"
        );
        let e = plan(
            &all2,
            Selection {
                from_ms: 40,
                to_ms: None,
            },
            ShiftSpec::By(-1),
            100,
            &tz,
        )
        .unwrap_err();
        assert!(e.to_string().contains("the newest feed is feed 3"), "{e}");
    }

    #[test]
    fn ahead_gives_the_range_of_shifts() {
        let all = [
            f(1, 10 * DAY, Some(10 * DAY + 500)),
            f(2, 400 * DAY, Some(400 * DAY + 500)),
        ];
        let a = ahead(&all, 36 * DAY);
        assert_eq!(a.feeds.len(), 1);
        assert_eq!(a.least_shift_ms, Some(36 * DAY - 400 * DAY - 500));
        assert_eq!(a.most_shift_ms, Some(10 * DAY + 500 - 400 * DAY));
        assert!(ahead(&all, 401 * DAY).feeds.is_empty());
    }

    /// Only roster dates after the clock move; one the shift leaves ahead goes to the clock,
    /// none before 1970; the undo needs each date where the correction put it.
    #[test]
    fn roster_dates_after_the_clock_move_by_the_shift_to_the_clock_at_most() {
        let now = 400 * DAY;
        let since = [
            (1, now - DAY),
            (2, now),
            (3, now + 5 * DAY),
            (4, now + 30 * DAY),
            (5, now + DAY),
        ];
        let moved = plan_roster(&since, -10 * DAY, now);
        let to: Vec<(u64, i64)> = moved.iter().map(|m| (m.tag, m.to_ms)).collect();
        assert_eq!(to, [(3, now - 5 * DAY), (4, now), (5, now - 9 * DAY)]);
        assert_eq!(plan_roster(&[(7, now + 1)], -1000 * DAY, now)[0].to_ms, 0);
        let after: Vec<(u64, i64)> = since
            .iter()
            .map(|&(t, s)| (t, moved.iter().find(|m| m.tag == t).map_or(s, |m| m.to_ms)))
            .collect();
        let back = plan_undo_roster(1, &moved, &after, &TimeZone::UTC).unwrap();
        assert_eq!(
            back.iter().map(|m| m.to_ms).collect::<Vec<_>>(),
            [now + 5 * DAY, now + 30 * DAY, now + DAY]
        );
        let mut changed = after.clone();
        changed[3].1 -= 1;
        let e = plan_undo_roster(1, &moved, &changed, &TimeZone::UTC).unwrap_err();
        assert!(
            matches!(e, RetimeError::RosterMovedSince { id: 1, tag: 4, .. }),
            "{e}"
        );
        assert!(
            e.to_string().contains("correction 1 cannot be undone"),
            "{e}"
        );
    }
}
