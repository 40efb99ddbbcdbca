//! Pure allowance rules, with explicit times, so they are unit-testable.
//!
//! - A *feeding day* starts at the configured local reset time and lasts until the next one
//!   (23, 24 or 25 h across daylight-saving changes). It is named by the local date on
//!   which it starts.
//! - A *meal window* `[start, end)` in local time; `end < start` crosses midnight. A window
//!   never contains the reset time (checked by the configuration), so a meal belongs to one
//!   feeding day. A window whose start and end are both the reset time is the whole feeding
//!   day (the only window then).
//! - The day's allowance = the animal's daily allowance + carry-over; each window offers its
//!   share of it. A visit gets `min(roster ration, left in window, left in day)`, or is
//!   refused when that is below the minimum meal.
//! - Carry-over = `carry_over_pct` of yesterday's *base* allowance left unused (capped by
//!   `carry_over_max_g`); carry-over itself is never carried again.
//! - An intake counts [`intake_g`] of its recorded mass: never below 0.
//!
//! Local times are resolved with jiff; a local time that does not exist (spring-forward gap)
//! is taken as the instant after the gap, a repeated one (fall-back fold) as the first.

use crate::drymatter;
use crate::store::RosterEntry;
use jiff::Timestamp;
use jiff::civil::{Date, Time};
use jiff::tz::{AmbiguousOffset, TimeZone};
use plc::rations::MealDecision;

/// A meal window, resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct Window {
    pub name: String,
    pub start: Time,
    pub end: Time,
    /// Fraction of the day's allowance.
    pub share: f64,
}

/// The resolved allowance rules (from [`crate::LedgerConfig::rules`]).
#[derive(Debug, Clone)]
pub struct Rules {
    pub tz: TimeZone,
    pub reset: Time,
    pub windows: Vec<Window>,
    pub min_meal_g: f64,
    pub carry_over_frac: f64,
    pub carry_over_max_g: Option<f64>,
    pub dry_matter_frac: f64,
    pub pellet_share: f64,
}

/// One feed counted against an allowance: when it ended and how much it gave (counted as
/// [`intake_g`] of `grams`, so never below 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intake {
    pub wall_ms: i64,
    pub grams: f64,
}

/// An instance of a meal window on a given day.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowSpan {
    pub index: usize,
    pub start_ms: i64,
    pub end_ms: i64,
}

fn to_ts(ms: i64) -> Timestamp {
    // Out-of-range wall times (beyond year ±9999) are clamped rather than panicking.
    Timestamp::from_millisecond(ms).unwrap_or(if ms < 0 {
        Timestamp::MIN
    } else {
        Timestamp::MAX
    })
}

/// Epoch ms of local `date` at `time` in `tz`. A local time in a spring-forward gap is the
/// instant the gap ends (02:30 on a 02:00 → 03:00 day is 03:00, not jiff's compatible
/// 03:30 nor its earlier 01:30); a repeated one (fold) is its first instant.
pub fn local_ms(tz: &TimeZone, date: Date, time: Time) -> i64 {
    let dt = date.to_datetime(time);
    let amb = tz.to_ambiguous_timestamp(dt);
    let ts = match amb.offset() {
        // `earlier` in a gap is before the transition (the local time read with the offset
        // after it); the first transition following it is the gap's end.
        AmbiguousOffset::Gap { .. } => amb
            .earlier()
            .ok()
            .and_then(|e| tz.following(e).next().map(|t| t.timestamp())),
        AmbiguousOffset::Fold { .. } => amb.earlier().ok(),
        AmbiguousOffset::Unambiguous { .. } => amb.compatible().ok(),
    };
    match ts {
        Some(t) => t.as_millisecond(),
        // Only at the ends of jiff's range: fall back to UTC.
        None => dt
            .to_zoned_datetime(TimeZone::UTC)
            .map(|z| z.timestamp().as_millisecond())
            .unwrap_or(0),
    }
}

fn minute_of_day(t: Time) -> i32 {
    i32::from(t.hour()) * 60 + i32::from(t.minute())
}

impl Rules {
    /// The feeding day (named by its start date) that contains `wall_ms`.
    pub fn feeding_day(&self, wall_ms: i64) -> Date {
        let z = to_ts(wall_ms).to_zoned_datetime(self.tz.clone());
        let date = z.date();
        if wall_ms >= local_ms(&self.tz, date, self.reset) {
            date
        } else {
            date.yesterday().unwrap_or(date)
        }
    }

    /// Epoch ms at which feeding day `day` starts.
    pub fn day_start_ms(&self, day: Date) -> i64 {
        local_ms(&self.tz, day, self.reset)
    }

    /// Epoch ms at which feeding day `day` ends (the next day's start).
    pub fn day_end_ms(&self, day: Date) -> i64 {
        self.day_start_ms(day.tomorrow().unwrap_or(day))
    }

    /// The meal window instance containing `wall_ms`, if any: by the instants of each
    /// window's instance that starts on the local date of `wall_ms` or the day before, so
    /// around a DST change a window is as long as its instants say (after the autumn fall
    /// back, a 01:30-03:00 window runs from 01:30 summer time to 03:00 winter time, and
    /// 01:10 winter time lies inside it although 01:10 is before 01:30 on the clock).
    pub fn window_at(&self, wall_ms: i64) -> Option<WindowSpan> {
        let date = to_ts(wall_ms).to_zoned_datetime(self.tz.clone()).date();
        let dates = [date.yesterday().unwrap_or(date), date];
        self.windows.iter().enumerate().find_map(|(index, w)| {
            // End at or before the start: it ends the next day (equal: the whole day).
            let crosses = minute_of_day(w.end) <= minute_of_day(w.start);
            dates.iter().find_map(|&start_date| {
                let end_date = if crosses {
                    start_date.tomorrow().unwrap_or(start_date)
                } else {
                    start_date
                };
                let span = WindowSpan {
                    index,
                    start_ms: local_ms(&self.tz, start_date, w.start),
                    end_ms: local_ms(&self.tz, end_date, w.end),
                };
                (span.start_ms..span.end_ms)
                    .contains(&wall_ms)
                    .then_some(span)
            })
        })
    }

    /// Daily allowance (as fed, g) of an animal: explicit, or from the dry-matter table.
    pub fn daily_allowance_g(&self, animal: &RosterEntry) -> f64 {
        match animal.daily_allowance_g {
            Some(g) => g,
            None => drymatter::as_fed_g_per_day(
                animal.stage,
                animal.body_weight_kg,
                self.pellet_share,
                self.dry_matter_frac,
            ),
        }
    }

    /// Carry-over into today from yesterday's unused base allowance.
    pub fn carry_over_g(&self, base_daily_g: f64, fed_yesterday_g: f64) -> f64 {
        let unused = (base_daily_g - fed_yesterday_g).max(0.0);
        let c = unused * self.carry_over_frac;
        match self.carry_over_max_g {
            Some(m) => c.min(m),
            None => c,
        }
    }
}

/// The grams a feed counts as intake, from the mass it was recorded with: at least 0. A
/// measured mass can be negative (leftovers in the trough eaten while the scale settled:
/// the scale says −100 g); the ledger keeps that reading as a record, but the animal was
/// not given −100 g, and counting it so would hand the 100 g out again later that day. A
/// mass that is not finite counts 0 too. Every place that counts or reports an intake (the
/// store's [`crate::SqliteStore::intakes_since`], [`crate::FeedRow::counted_g`], the
/// policy's `record_fed`, [`day_status`] and the intake report) goes through this.
pub fn intake_g(grams: f64) -> f64 {
    if grams.is_finite() && grams > 0.0 {
        grams
    } else {
        0.0
    }
}

/// Grams of the intakes in `[from_ms, to_ms)`, each at least 0 ([`intake_g`]): 0.0, not the
/// -0.0 an f64 `sum` of nothing gives (an animal without feeds would show `-0.0 g` and
/// `"fed_g": -0.0`).
fn sum_in(intakes: &[Intake], from_ms: i64, to_ms: i64) -> f64 {
    intakes
        .iter()
        .filter(|i| (from_ms..to_ms).contains(&i.wall_ms))
        .fold(0.0, |s, i| s + intake_g(i.grams))
}

/// Where an animal stands at `wall_ms`: allowance, carry-over and intake of the day.
#[derive(Debug, Clone, PartialEq)]
pub struct DayStatus {
    pub day: Date,
    pub base_g: f64,
    pub carry_g: f64,
    pub fed_g: f64,
}

impl DayStatus {
    pub fn allowance_g(&self) -> f64 {
        self.base_g + self.carry_g
    }
    pub fn left_g(&self) -> f64 {
        (self.allowance_g() - self.fed_g).max(0.0)
    }
}

/// The day's status of `animal` at `wall_ms`, given its intakes (any range).
pub fn day_status(
    rules: &Rules,
    animal: &RosterEntry,
    intakes: &[Intake],
    wall_ms: i64,
) -> DayStatus {
    let day = rules.feeding_day(wall_ms);
    let start = rules.day_start_ms(day);
    let end = rules.day_end_ms(day);
    let base_g = rules.daily_allowance_g(animal);
    let carry_g = if rules.carry_over_frac > 0.0 {
        let yday = day.yesterday().unwrap_or(day);
        let ystart = rules.day_start_ms(yday);
        // No carry-over for a day the animal was not yet on the roster.
        if animal.since_wall_ms <= ystart {
            rules.carry_over_g(base_g, sum_in(intakes, ystart, start))
        } else {
            0.0
        }
    } else {
        0.0
    };
    DayStatus {
        day,
        base_g,
        carry_g,
        fed_g: sum_in(intakes, start, end),
    }
}

/// The meal for `animal` at `wall_ms` given its intakes and the roster's ration per feed.
pub fn decide_meal(
    rules: &Rules,
    animal: &RosterEntry,
    intakes: &[Intake],
    roster_ration_g: f64,
    wall_ms: i64,
) -> MealDecision {
    let refuse = |reason: String| MealDecision::Refuse { reason };
    let Some(span) = rules.window_at(wall_ms) else {
        let names: Vec<String> = rules
            .windows
            .iter()
            .map(|w| format!("{} {}-{}", w.name, hhmm(w.start), hhmm(w.end)))
            .collect();
        return refuse(format!(
            "tag {}: outside the meal windows ({})",
            animal.tag,
            names.join(", ")
        ));
    };
    let w = &rules.windows[span.index];
    let st = day_status(rules, animal, intakes, wall_ms);
    let window_budget = st.allowance_g() * w.share;
    let fed_window = sum_in(intakes, span.start_ms, span.end_ms);
    let left_window = (window_budget - fed_window).max(0.0);
    let left_day = st.left_g();
    let min = rules.min_meal_g;
    // An allowance (or its share in this window) below the minimum meal is refused for
    // that, not as "used": nothing may have been fed (the check refuses such a setting).
    if st.allowance_g() > 0.0 && st.allowance_g() < min {
        return refuse(format!(
            "tag {}: the daily allowance {:.0} g (incl. {:.0} g carried over) is below the minimum meal {:.0} g",
            animal.tag,
            st.allowance_g(),
            st.carry_g,
            min
        ));
    }
    if window_budget > 0.0 && window_budget < min {
        return refuse(format!(
            "tag {}: meal '{}' gets {:.0} % of the daily allowance {:.0} g, {:.0} g, below the minimum meal {:.0} g",
            animal.tag,
            w.name,
            w.share * 100.0,
            st.allowance_g(),
            window_budget,
            min
        ));
    }
    if left_day < min || left_day <= 0.0 {
        return refuse(format!(
            "tag {}: daily allowance used: fed {:.0} g of {:.0} g (incl. {:.0} g carried over) since the {} reset; {:.0} g left, minimum meal {:.0} g",
            animal.tag,
            st.fed_g,
            st.allowance_g(),
            st.carry_g,
            st.day,
            left_day,
            min
        ));
    }
    if left_window < min || left_window <= 0.0 {
        return refuse(format!(
            "tag {}: meal '{}' used: fed {:.0} g of {:.0} g in window {}-{}; {:.0} g left, minimum meal {:.0} g",
            animal.tag,
            w.name,
            fed_window,
            window_budget,
            hhmm(w.start),
            hhmm(w.end),
            left_window,
            min
        ));
    }
    let grams = left_window.min(left_day);
    if !(roster_ration_g.is_finite() && roster_ration_g > 0.0) {
        // No ration per feed: the meal is what is left, nothing was trimmed.
        return MealDecision::Feed {
            grams,
            trimmed: None,
        };
    }
    if roster_ration_g < min {
        return refuse(format!(
            "tag {}: roster ration {:.0} g is below the minimum meal {:.0} g",
            animal.tag, roster_ration_g, min
        ));
    }
    if roster_ration_g <= grams {
        return MealDecision::Feed {
            grams: roster_ration_g,
            trimmed: None,
        };
    }
    // Trimmed: name the limit that left less than the ration (the window's share when both
    // leave the same), with its figures, so a farmer can tell a meal's share from the day.
    let trimmed = if left_window <= left_day {
        format!(
            "meal '{}' ({}-{}) has {:.0} g left of its {:.0} g share ({:.0} % of the day's {:.0} g)",
            w.name,
            hhmm(w.start),
            hhmm(w.end),
            left_window,
            window_budget,
            w.share * 100.0,
            st.allowance_g()
        )
    } else {
        format!(
            "the day's allowance has {:.0} g left of {:.0} g (incl. {:.0} g carried over) since the {} reset",
            left_day,
            st.allowance_g(),
            st.carry_g,
            st.day
        )
    };
    MealDecision::Feed {
        grams,
        trimmed: Some(trimmed),
    }
}

fn hhmm(t: Time) -> String {
    format!("{:02}:{:02}", t.hour(), t.minute())
}
