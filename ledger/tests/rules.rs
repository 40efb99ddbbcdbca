//! Allowance, meal-window, carry-over and reset rules, with explicit local times
//! (Asia/Shanghai for the plain cases, Europe/Berlin for daylight-saving days).

mod common;

use common::{at, at_tz, config, config_with};
use ledger::rules::{Intake, day_status, decide_meal};
use ledger::{DailyAllowancePolicy, LedgerConfig, RosterEntry};
use plc::rations::{MealDecision, RationPolicy};

fn ewe(cfg: &LedgerConfig) -> RosterEntry {
    // On the roster since long before the test days.
    RosterEntry::from_config(&cfg.animals[0], 0)
}

fn fed(local: &str, g: f64) -> Intake {
    Intake {
        wall_ms: at(local),
        grams: g,
    }
}

fn grams(d: &MealDecision) -> f64 {
    match d {
        MealDecision::Feed { grams, .. } => *grams,
        MealDecision::Refuse { reason } => panic!("refused: {reason}"),
    }
}

/// Why a meal is less than the ration, if the policy trimmed it.
fn trimmed(d: &MealDecision) -> Option<&str> {
    match d {
        MealDecision::Feed { trimmed, .. } => trimmed.as_deref(),
        MealDecision::Refuse { reason } => panic!("refused: {reason}"),
    }
}

fn reason(d: &MealDecision) -> &str {
    match d {
        MealDecision::Refuse { reason } => reason,
        MealDecision::Feed { grams, .. } => panic!("fed {grams} g"),
    }
}

#[test]
fn meal_is_the_smallest_of_ration_window_and_day() {
    let cfg = config();
    let r = cfg.rules().unwrap();
    let a = ewe(&cfg);
    // Morning budget 40 % of 1000 g; the roster ration (300 g) is the limit.
    let d = decide_meal(&r, &a, &[], 300.0, at("2026-03-10T07:00"));
    assert_eq!(grams(&d), 300.0);
    // After 300 g the window has 100 g left.
    let i = [fed("2026-03-10T07:01", 300.0)];
    assert!((grams(&decide_meal(&r, &a, &i, 300.0, at("2026-03-10T07:05"))) - 100.0).abs() < 1e-9);
    // After 400 g it is used up; the reason names the window and the amounts.
    let i = [
        fed("2026-03-10T07:01", 300.0),
        fed("2026-03-10T07:06", 100.0),
    ];
    let d = decide_meal(&r, &a, &i, 300.0, at("2026-03-10T08:00"));
    let why = reason(&d);
    assert!(
        why.contains("meal 'morning' used") && why.contains("400 g of 400 g"),
        "{why}"
    );
    // The evening window starts fresh.
    assert_eq!(
        grams(&decide_meal(&r, &a, &i, 300.0, at("2026-03-10T17:00"))),
        300.0
    );
    // No roster ration (0): the window's remainder.
    assert!((grams(&decide_meal(&r, &a, &i, 0.0, at("2026-03-10T17:00"))) - 350.0).abs() < 1e-9);
}

/// A meal less than the ration says which limit left only that much, with its figures: the
/// window's share, or the day's allowance when less of it is left (before session 55 the
/// log could only say "the window's share or the day's, whichever is less"). The full
/// ration, and a meal with no roster ration to trim, say nothing.
#[test]
fn a_trimmed_meal_names_the_limit_that_trimmed_it() {
    let cfg = config();
    let r = cfg.rules().unwrap();
    let a = ewe(&cfg);
    assert_eq!(
        trimmed(&decide_meal(&r, &a, &[], 300.0, at("2026-03-10T07:00"))),
        None
    );
    // 300 g fed this morning: its 400 g share has 100 g left.
    let i = [fed("2026-03-10T07:01", 300.0)];
    let d = decide_meal(&r, &a, &i, 300.0, at("2026-03-10T07:05"));
    let why = trimmed(&d).expect("a 100 g meal of a 300 g ration is trimmed");
    assert!(
        why.contains("meal 'morning' (06:00-09:00) has 100 g left of its 400 g share")
            && why.contains("40 % of the day's 1000 g"),
        "{why}"
    );
    // 700 g fed this morning (a measured feed over its plan): the evening's 350 g share is
    // untouched but the day has 300 g left, below a 320 g ration.
    let i = [fed("2026-03-10T07:01", 700.0)];
    let d = decide_meal(&r, &a, &i, 320.0, at("2026-03-10T17:00"));
    assert!((grams(&d) - 300.0).abs() < 1e-9, "{d:?}");
    let why = trimmed(&d).expect("trimmed by the day");
    assert!(
        why.contains("the day's allowance has 300 g left of 1000 g"),
        "{why}"
    );
    // No roster ration: the meal is what is left, not a trim.
    assert_eq!(
        trimmed(&decide_meal(&r, &a, &i, 0.0, at("2026-03-10T17:00"))),
        None
    );
}

#[test]
fn outside_every_window_is_refused_and_window_ends_are_exclusive() {
    let cfg = config();
    let r = cfg.rules().unwrap();
    let a = ewe(&cfg);
    let why = reason(&decide_meal(&r, &a, &[], 300.0, at("2026-03-10T10:00"))).to_string();
    assert!(
        why.contains("outside the meal windows") && why.contains("night 22:00-02:00"),
        "{why}"
    );
    assert!(matches!(
        decide_meal(&r, &a, &[], 300.0, at("2026-03-10T09:00")),
        MealDecision::Refuse { .. }
    ));
    assert!(matches!(
        decide_meal(&r, &a, &[], 300.0, at("2026-03-10T08:59")),
        MealDecision::Feed { .. }
    ));
    assert!(matches!(
        decide_meal(&r, &a, &[], 300.0, at("2026-03-10T06:00")),
        MealDecision::Feed { .. }
    ));
}

#[test]
fn a_meal_crossing_midnight_is_one_window_on_one_feeding_day() {
    let cfg = config();
    let r = cfg.rules().unwrap();
    let a = ewe(&cfg);
    // Night window 22:00-02:00: 250 g. 200 g before midnight, the rest after.
    let i = [fed("2026-03-10T23:00", 200.0)];
    let after = at("2026-03-11T01:00");
    let span = r.window_at(after).unwrap();
    assert_eq!(span.start_ms, at("2026-03-10T22:00"));
    assert_eq!(span.end_ms, at("2026-03-11T02:00"));
    assert!((grams(&decide_meal(&r, &a, &i, 300.0, after)) - 50.0).abs() < 1e-9);
    // 01:00 on the 11th is still the feeding day of the 10th (reset 04:00).
    assert_eq!(r.feeding_day(after).to_string(), "2026-03-10");
    let i = [
        fed("2026-03-10T23:00", 200.0),
        fed("2026-03-11T01:00", 50.0),
    ];
    let why = reason(&decide_meal(&r, &a, &i, 300.0, at("2026-03-11T01:30"))).to_string();
    assert!(why.contains("meal 'night' used"), "{why}");
    // The next night's window is a new instance with its full budget.
    assert!((grams(&decide_meal(&r, &a, &i, 300.0, at("2026-03-11T22:30"))) - 250.0).abs() < 1e-9);
}

#[test]
fn the_daily_allowance_caps_windows_and_resets_at_the_local_reset_time() {
    let cfg = config();
    let r = cfg.rules().unwrap();
    let a = ewe(&cfg);
    // An interrupted feed at 10:00 counted at its 900 g estimate leaves 100 g for the day.
    let i = [fed("2026-03-10T10:00", 900.0)];
    assert!((grams(&decide_meal(&r, &a, &i, 300.0, at("2026-03-10T17:30"))) - 100.0).abs() < 1e-9);
    let i = [
        fed("2026-03-10T10:00", 900.0),
        fed("2026-03-10T17:31", 100.0),
    ];
    let d = decide_meal(&r, &a, &i, 300.0, at("2026-03-10T22:30"));
    let why = reason(&d);
    assert!(
        why.contains("daily allowance used") && why.contains("2026-03-10 reset"),
        "{why}"
    );
    // Still refused in the small hours (same feeding day) ...
    assert!(matches!(
        decide_meal(&r, &a, &i, 300.0, at("2026-03-11T01:59")),
        MealDecision::Refuse { .. }
    ));
    // ... and the day flips exactly at 04:00 local.
    assert_eq!(
        r.feeding_day(at("2026-03-11T03:59")).to_string(),
        "2026-03-10"
    );
    assert_eq!(
        r.feeding_day(at("2026-03-11T04:00")).to_string(),
        "2026-03-11"
    );
    let st = day_status(&r, &a, &i, at("2026-03-11T04:00"));
    assert_eq!(st.fed_g, 0.0);
    assert_eq!(st.left_g(), 1000.0);
    assert_eq!(
        grams(&decide_meal(&r, &a, &i, 300.0, at("2026-03-11T06:30"))),
        300.0
    );
}

#[test]
fn minimum_meal_refuses_small_remainders_and_small_rations() {
    let cfg = config();
    let r = cfg.rules().unwrap();
    let a = ewe(&cfg);
    let i = [fed("2026-03-10T06:10", 360.0)];
    // 40 g left in the morning window, minimum meal 50 g.
    let why = reason(&decide_meal(&r, &a, &i, 300.0, at("2026-03-10T07:00"))).to_string();
    assert!(why.contains("40 g left, minimum meal 50 g"), "{why}");
    // Exactly the minimum is fed.
    let i = [fed("2026-03-10T06:10", 350.0)];
    assert!((grams(&decide_meal(&r, &a, &i, 300.0, at("2026-03-10T07:00"))) - 50.0).abs() < 1e-9);
    let why = reason(&decide_meal(&r, &a, &[], 30.0, at("2026-03-10T07:00"))).to_string();
    assert!(
        why.contains("roster ration 30 g is below the minimum meal 50 g"),
        "{why}"
    );
    // An allowance below the minimum says so, not "daily allowance used" with 0 g fed.
    let mut small = a.clone();
    small.daily_allowance_g = Some(40.0);
    let why = reason(&decide_meal(&r, &small, &[], 300.0, at("2026-03-10T07:00"))).to_string();
    assert!(
        why.contains(
            "the daily allowance 40 g (incl. 0 g carried over) is below the minimum meal 50 g"
        ),
        "{why}"
    );
    // So does a window whose share of it is: 25 % of 150 g at night.
    small.daily_allowance_g = Some(150.0);
    let why = reason(&decide_meal(&r, &small, &[], 300.0, at("2026-03-10T23:00"))).to_string();
    assert!(
        why.contains(
            "meal 'night' gets 25 % of the daily allowance 150 g, 38 g, below the minimum meal 50 g"
        ),
        "{why}"
    );
    // The morning's 40 % (60 g) is fed.
    assert!(
        (grams(&decide_meal(&r, &small, &[], 300.0, at("2026-03-10T07:00"))) - 60.0).abs() < 1e-9
    );
}

#[test]
fn carry_over_is_off_by_default_and_capped_when_on() {
    let cfg = config();
    let r = cfg.rules().unwrap();
    let a = ewe(&cfg);
    // Yesterday (the 9th) only 400 g of 1000 g.
    let y = [fed("2026-03-09T07:00", 400.0)];
    let st = day_status(&r, &a, &y, at("2026-03-10T07:00"));
    assert_eq!(st.carry_g, 0.0);
    assert_eq!(st.allowance_g(), 1000.0);

    // 50 % of the unused 600 g = 300 g, capped at 200 g.
    let cfg = config_with("carry_over_pct = 50.0\ncarry_over_max_g = 200.0");
    let r = cfg.rules().unwrap();
    let st = day_status(&r, &a, &y, at("2026-03-10T07:00"));
    assert_eq!(st.carry_g, 200.0);
    assert_eq!(st.allowance_g(), 1200.0);
    // The morning window offers its 40 % of the larger day: 480 g.
    assert!((grams(&decide_meal(&r, &a, &y, 0.0, at("2026-03-10T07:00"))) - 480.0).abs() < 1e-9);
    // Uncapped: 300 g.
    let cfg = config_with("carry_over_pct = 50.0");
    let r = cfg.rules().unwrap();
    assert_eq!(
        day_status(&r, &a, &y, at("2026-03-10T07:00")).carry_g,
        300.0
    );
    // Carry-over is not compounded: the day after, only the 10th's base counts (nothing
    // fed on the 10th → 50 % of 1000 g).
    assert_eq!(
        day_status(&r, &a, &y, at("2026-03-11T07:00")).carry_g,
        500.0
    );
    // Overfed yesterday → nothing carried, nothing taken away.
    let y2 = [fed("2026-03-09T07:00", 1500.0)];
    assert_eq!(day_status(&r, &a, &y2, at("2026-03-10T07:00")).carry_g, 0.0);
    // An animal put on the roster today carries nothing over.
    let new = RosterEntry::from_config(&cfg.animals[0], at("2026-03-10T05:00"));
    assert_eq!(
        day_status(&r, &new, &[], at("2026-03-10T07:00")).carry_g,
        0.0
    );
}

#[test]
fn computed_allowance_follows_the_dry_matter_table() {
    let cfg = config_with("feed_dry_matter_pct = 92.7");
    let r = cfg.rules().unwrap();
    // Lamb 300: 15.2 kg, early-weaned lamb (NRC 1985: 5.0 % of body weight as DM):
    // 760 g DM / 0.927 = 819.8 g as fed.
    let lamb = RosterEntry::from_config(&cfg.animals[1], 0);
    let g = r.daily_allowance_g(&lamb);
    assert!((g - 15.2 * 0.05 * 1000.0 / 0.927).abs() < 1e-9, "{g}");
    // The explicit allowance wins over the table.
    assert_eq!(r.daily_allowance_g(&ewe(&cfg)), 1000.0);
    // Half of the dry matter from pellets halves it.
    let r2 = config_with("pellet_share_of_dm_pct = 50.0")
        .rules()
        .unwrap();
    assert!((r2.daily_allowance_g(&lamb) * 2.0 - g).abs() < 1e-9);
}

#[test]
fn feeding_days_are_23_and_25_hours_long_across_dst_changes() {
    let mut cfg = config();
    cfg.time_zone = "Europe/Berlin".into();
    let r = cfg.rules().unwrap();
    // Spring forward on 2026-03-29 (02:00 → 03:00), autumn back on 2026-10-25.
    let h = |d: &str| {
        let day: jiff::civil::Date = d.parse().unwrap();
        (r.day_end_ms(day) - r.day_start_ms(day)) as f64 / 3_600_000.0
    };
    assert_eq!(h("2026-03-28"), 23.0);
    assert_eq!(h("2026-03-29"), 24.0);
    assert_eq!(h("2026-10-24"), 25.0);
    // The reset is at 04:00 local on both sides of the change.
    assert_eq!(
        r.day_start_ms("2026-03-30".parse().unwrap()),
        at_tz("Europe/Berlin", "2026-03-30T04:00")
    );
    // The night window on the short night still ends at 02:00 local.
    let span = r
        .window_at(at_tz("Europe/Berlin", "2026-03-29T01:30"))
        .unwrap();
    assert_eq!(span.end_ms, at_tz("Europe/Berlin", "2026-03-29T02:00"));
}

/// New York falls back on 2027-11-07 (02:00 EDT → 01:00 EST). A 01:30-03:00 window that
/// day runs, by the rules' instants (a repeated time is its first instant), from 01:30 EDT
/// to 03:00 EST, 2.5 h. Before, `window_at` tested the minute of day first: a visit at 01:10
/// EST, 40 minutes after the window opened, was refused as outside every meal window (found
/// by review, session 49). Now the instants alone decide.
#[test]
fn a_window_across_the_fall_back_is_as_long_as_its_instants() {
    let mut cfg = config();
    cfg.time_zone = "America/New_York".into();
    cfg.day_reset_local = "04:00".into();
    cfg.meals[2].start_local = "01:30".into();
    cfg.meals[2].end_local = "03:00".into();
    assert_eq!(cfg.validate(), Vec::<String>::new());
    let r = cfg.rules().unwrap();
    let utc = |s: &str| at_tz("UTC", s);
    // 01:30 EDT is 05:30 UTC, 03:00 EST is 08:00 UTC.
    let (open, close) = (utc("2027-11-07T05:30"), utc("2027-11-07T08:00"));
    for (t, inside) in [
        (utc("2027-11-07T05:29"), false),
        (open, true),
        (utc("2027-11-07T05:59"), true), // 01:59 EDT
        (utc("2027-11-07T06:10"), true), // 01:10 EST, the second 01:10 of the night
        (utc("2027-11-07T07:59"), true), // 02:59 EST
        (close, false),
    ] {
        let w = r.window_at(t);
        assert_eq!(w.is_some(), inside, "{t}: {w:?}");
        if let Some(w) = w {
            assert_eq!((w.index, w.start_ms, w.end_ms), (2, open, close));
        }
    }
}

#[test]
fn a_reset_in_the_spring_forward_gap_starts_the_day_at_the_end_of_the_gap() {
    // New York springs forward on 2027-03-14: 02:00 EST → 03:00 EDT. A 02:30 reset does
    // not exist that day; the day starts at the instant after the gap, 03:00 EDT (jiff's
    // compatible choice would be 03:30, leaving a 03:10 feed on the day before).
    let mut cfg = config();
    cfg.time_zone = "America/New_York".into();
    cfg.day_reset_local = "02:30".into();
    assert_eq!(cfg.validate(), Vec::<String>::new());
    let r = cfg.rules().unwrap();
    let ny = |local: &str| at_tz("America/New_York", local);
    let d14: jiff::civil::Date = "2027-03-14".parse().unwrap();
    assert_eq!(r.day_start_ms(d14), ny("2027-03-14T03:00"));
    assert_eq!(r.feeding_day(ny("2027-03-14T03:10")), d14);
    assert_eq!(
        r.feeding_day(ny("2027-03-14T01:59")),
        d14.yesterday().unwrap()
    );
    // The days either side: 02:30 EST → 03:00 EDT and 03:00 EDT → 02:30 EDT, 23.5 h each.
    let h = |d: jiff::civil::Date| (r.day_end_ms(d) - r.day_start_ms(d)) as f64 / 3_600_000.0;
    assert_eq!(h(d14.yesterday().unwrap()), 23.5);
    assert_eq!(h(d14), 23.5);
    // A feed at 03:10 counts on the 14th.
    let ewe = ewe(&cfg);
    let fed = [Intake {
        wall_ms: ny("2027-03-14T03:10"),
        grams: 300.0,
    }];
    let st = day_status(&r, &ewe, &fed, ny("2027-03-14T12:00"));
    assert_eq!((st.day, st.fed_g), (d14, 300.0));
    let st = day_status(&r, &ewe, &fed, ny("2027-03-13T12:00"));
    assert_eq!(st.fed_g, 0.0);
    // A repeated local time is taken at its first instant: 01:30 on 2027-11-07 is EDT (-4).
    assert_eq!(
        ledger::rules::local_ms(
            &r.tz,
            "2027-11-07".parse().unwrap(),
            "01:30".parse().unwrap()
        ),
        at_tz("UTC", "2027-11-07T05:30")
    );
}

#[test]
fn policy_refuses_unknown_tags_and_counts_what_it_is_told() {
    let cfg = config();
    let r = cfg.rules().unwrap();
    let mut p = DailyAllowancePolicy::new(r, vec![ewe(&cfg)], vec![]);
    match p.decide(999, 300.0, at("2026-03-10T07:00")) {
        MealDecision::Refuse { reason } => assert!(reason.contains("not on the ledger roster")),
        d => panic!("{d:?}"),
    }
    let t = at("2026-03-10T07:00");
    assert_eq!(grams(&p.decide(236, 300.0, t)), 300.0);
    p.record_fed(236, 300.0, t + 2000);
    assert!((grams(&p.decide(236, 300.0, t + 60_000)) - 100.0).abs() < 1e-9);
    p.record_fed(236, 100.0, t + 62_000);
    assert!(matches!(
        p.decide(236, 300.0, t + 120_000),
        MealDecision::Refuse { .. }
    ));
    assert_eq!(p.status(236, t + 120_000).unwrap().fed_g, 400.0);
}

/// A wall clock behind the newest feed the policy holds (a reboot without a set clock:
/// 1970; an NTP step back of a day) refuses every visit, naming both times, rather than
/// finding that day empty; once the clock has passed the newest feed the real day's budget
/// holds. The old code fed 300 g at both wrong clocks, though the morning's 400 g had been
/// given (and those feeds would have been recorded on the wrong days).
#[test]
fn a_clock_behind_the_newest_feed_refuses_and_names_both_times() {
    let cfg = config();
    let r = cfg.rules().unwrap();
    let morning = vec![
        (236, fed("2026-03-10T07:00", 300.0)),
        (236, fed("2026-03-10T07:30", 100.0)),
    ];
    let mut p = DailyAllowancePolicy::new(r, vec![ewe(&cfg)], morning);
    let unset = at("1970-01-01T07:00");
    let stepped_back = at("2026-03-09T07:30");
    for (clock, shown) in [
        (unset, "(1969-12-31 23:00:00 UTC)"),
        (stepped_back, "(2026-03-08 23:30:00 UTC)"),
    ] {
        let why = match p.decide(236, 300.0, clock) {
            MealDecision::Refuse { reason } => reason,
            MealDecision::Feed { grams, .. } => panic!("clock {shown}: fed {grams} g"),
        };
        assert!(
            why.contains(&format!("the wall clock {shown} is earlier than the ledger's newest feed (2026-03-09 23:30:00 UTC)"))
                && why.contains("clock not set or stepped back; no feed until it passes it"),
            "{why}"
        );
    }
    // A feed that ended by the stepped-back clock (decided before the step) does not make
    // that clock the reference: still refused.
    p.record_fed(236, 50.0, stepped_back);
    assert!(
        reason(&p.decide(236, 300.0, stepped_back + 60_000))
            .contains("earlier than the ledger's newest feed (2026-03-09 23:30:00 UTC)")
    );
    // At the newest feed and after, the rules decide: the morning is used up ...
    let why = reason(&p.decide(236, 300.0, at("2026-03-10T07:30"))).to_string();
    assert!(why.contains("meal 'morning' used"), "{why}");
    // ... and the evening window offers its share.
    assert_eq!(grams(&p.decide(236, 300.0, at("2026-03-10T17:00"))), 300.0);
}

/// A bogus forward jump of more than 3 days during which a feed ended, then the correction
/// back to the real time: the feed at the bogus time must not let the real day be fed again.
/// The old code pruned the intakes relative to the bogus wall time (dropping the real
/// morning's 400 g) and, back at the real time, fed the morning window again (300 g). Now
/// the station refuses until the clock passes the bogus feed, and intakes are pruned
/// relative to the newest feed, not the wall time of the moment.
#[test]
fn a_forward_clock_jump_then_its_correction_does_not_feed_the_real_day_again() {
    let cfg = config();
    let r = cfg.rules().unwrap();
    let morning = vec![
        (236, fed("2026-03-10T07:00", 300.0)),
        (236, fed("2026-03-10T07:30", 100.0)),
    ];
    let mut p = DailyAllowancePolicy::new(r, vec![ewe(&cfg)], morning);
    let bogus = at("2026-03-14T07:05");
    assert_eq!(grams(&p.decide(236, 300.0, bogus)), 300.0);
    p.record_fed(236, 300.0, bogus + 1000);
    let corrected = at("2026-03-10T08:00");
    let why = match p.decide(236, 300.0, corrected) {
        MealDecision::Refuse { reason } => reason,
        MealDecision::Feed { grams, .. } => panic!("fed the real morning again: {grams} g"),
    };
    assert!(
        why.contains("earlier than the ledger's newest feed (2026-03-13 23:05:01 UTC)"),
        "{why}"
    );
}

/// Intakes are pruned relative to the newest feed, never the wall time passed in: a feed
/// recorded by a clock stepped back 5 days keeps the real days' intakes, and the newest
/// feed's day still counts them. (The old code pruned relative to the passed wall time,
/// which kept more, not less; this pins the new rule rather than an old failure.)
#[test]
fn intakes_are_kept_relative_to_the_newest_feed() {
    let cfg = config();
    let r = cfg.rules().unwrap();
    let mut p = DailyAllowancePolicy::new(r, vec![ewe(&cfg)], vec![]);
    p.record_fed(236, 300.0, at("2026-03-10T07:00"));
    p.record_fed(236, 60.0, at("2026-03-05T07:00"));
    assert_eq!(p.status(236, at("2026-03-10T08:00")).unwrap().fed_g, 300.0);
    // Four days later the 10th is past the 3 days kept, and pruned.
    p.record_fed(236, 200.0, at("2026-03-14T07:00"));
    assert_eq!(p.status(236, at("2026-03-10T08:00")).unwrap().fed_g, 0.0);
    assert_eq!(p.status(236, at("2026-03-14T08:00")).unwrap().fed_g, 200.0);
}

mod prop {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, .. ProptestConfig::default() })]
        /// Whatever the visits, a policy that is told what it fed never exceeds the day's
        /// allowance or any window's share (to rounding).
        #[test]
        fn never_exceeds_day_or_window(visits in proptest::collection::vec((0i64..(3 * 24 * 60), 0.0f64..600.0), 1..80)) {
            let cfg = config();
            let rules = cfg.rules().unwrap();
            let mut p = DailyAllowancePolicy::new(rules.clone(), vec![ewe(&cfg)], vec![]);
            let t0 = at("2026-03-10T00:00");
            let mut mins: Vec<(i64, f64)> = visits;
            mins.sort_by_key(|v| v.0);
            let mut fed: Vec<Intake> = Vec::new();
            for (m, ration) in mins {
                let t = t0 + m * 60_000;
                if let MealDecision::Feed { grams, .. } = p.decide(236, ration, t) {
                    prop_assert!(grams >= 50.0 - 1e-9);
                    p.record_fed(236, grams, t);
                    fed.push(Intake { wall_ms: t, grams });
                }
            }
            for f in &fed {
                let day = rules.feeding_day(f.wall_ms);
                let (s, e) = (rules.day_start_ms(day), rules.day_end_ms(day));
                let total: f64 = fed.iter().filter(|i| (s..e).contains(&i.wall_ms)).map(|i| i.grams).sum();
                prop_assert!(total <= 1000.0 + 1e-6, "day {day}: {total}");
                let w = rules.window_at(f.wall_ms).expect("fed inside a window");
                let share = rules.windows[w.index].share;
                let in_w: f64 = fed.iter().filter(|i| (w.start_ms..w.end_ms).contains(&i.wall_ms)).map(|i| i.grams).sum();
                prop_assert!(in_w <= 1000.0 * share + 1e-6, "window {}: {in_w}", w.index);
            }
        }
    }
}

/// The whole-day window (start = end = the reset) runs from one reset to the next, 24 h, or
/// 23 h on the day the clocks go forward: a visit a minute before the reset is in the day's
/// window, one at the reset in the next day's (before, the simulated default ran 04:00 to
/// 03:59 and refused every visit in the last minute).
#[test]
fn the_whole_day_window_runs_from_reset_to_reset() {
    let mut cfg = config();
    cfg.meals.truncate(1);
    cfg.meals[0].start_local = "04:00".into();
    cfg.meals[0].end_local = "04:00".into();
    cfg.meals[0].share_pct = 100.0;
    let r = cfg.rules().unwrap();
    let before = r.window_at(at("2026-03-11T03:59") + 30_000).unwrap();
    assert_eq!(
        (before.start_ms, before.end_ms),
        (at("2026-03-10T04:00"), at("2026-03-11T04:00"))
    );
    let at_reset = r.window_at(at("2026-03-11T04:00")).unwrap();
    assert_eq!(
        (at_reset.start_ms, at_reset.end_ms),
        (at("2026-03-11T04:00"), at("2026-03-12T04:00"))
    );
    let a = ewe(&cfg);
    assert!((grams(&decide_meal(&r, &a, &[], 300.0, at("2026-03-11T03:59"))) - 300.0).abs() < 1e-9);
    cfg.time_zone = "Europe/Berlin".into();
    let r = cfg.rules().unwrap();
    // Clocks go forward on 2026-03-29 at 02:00 local: in the feeding day of the 28th.
    let s = r
        .window_at(at_tz("Europe/Berlin", "2026-03-29T01:00"))
        .unwrap();
    assert_eq!(s.end_ms - s.start_ms, 23 * 3_600_000);
}
