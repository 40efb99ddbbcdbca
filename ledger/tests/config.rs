//! `[ledger]` configuration: parsing with unknown fields refused, and validation messages
//! that name the field (`queue_capacity` bounded at both ends, since its queue is allocated
//! at start).

mod common;

use common::{CONFIG, config};
use ledger::{LedgerConfig, LedgerError};

#[test]
fn the_test_config_is_valid_and_has_documented_defaults() {
    let c = config();
    assert!(c.validate().is_empty(), "{:?}", c.validate());
    assert_eq!(c.feed_dry_matter_pct, 92.7);
    assert_eq!(c.carry_over_pct, 0.0);
    assert_eq!(c.queue_capacity, 64);
    assert_eq!(c.meals.len(), 3);
}

#[test]
fn unknown_fields_are_refused_with_their_name() {
    let e = toml::from_str::<LedgerConfig>(&format!("carry_over = 5\n{CONFIG}")).unwrap_err();
    assert!(e.to_string().contains("carry_over"), "{e}");
    let bad_meal = CONFIG.replace("share_pct = 40.0", "share_pct = 40.0\nshare = 1");
    let e = toml::from_str::<LedgerConfig>(&bad_meal).unwrap_err();
    assert!(e.to_string().contains("share"), "{e}");
    let bad_stage = CONFIG.replace("stage = \"maintenance\"", "stage = \"pregnant\"");
    let e = toml::from_str::<LedgerConfig>(&bad_stage).unwrap_err();
    assert!(e.to_string().contains("pregnant"), "{e}");
}

fn errors(edit: impl Fn(&mut LedgerConfig)) -> Vec<String> {
    let mut c = config();
    edit(&mut c);
    c.validate()
}

fn has(errs: &[String], field: &str, text: &str) {
    assert!(
        errs.iter()
            .any(|e| e.starts_with(field) && e.contains(text)),
        "{field} / {text}: {errs:?}"
    );
}

#[test]
fn validation_names_each_bad_field() {
    has(
        &errors(|c| c.time_zone = "Mars/Olympus".into()),
        "ledger.time_zone",
        "IANA",
    );
    has(
        &errors(|c| c.day_reset_local = "4am".into()),
        "ledger.day_reset_local",
        "HH:MM",
    );
    has(
        &errors(|c| c.day_reset_local = "24:00".into()),
        "ledger.day_reset_local",
        "HH:MM",
    );
    // A sign is not a digit (it read as 01:05 before).
    for signed in ["+1:05", "-0:30", "04:+5"] {
        has(
            &errors(|c| c.day_reset_local = signed.into()),
            "ledger.day_reset_local",
            "HH:MM",
        );
    }
    has(
        &errors(|c| c.feed_dry_matter_pct = 0.0),
        "ledger.feed_dry_matter_pct",
        "(0, 100]",
    );
    has(
        &errors(|c| c.min_meal_g = -1.0),
        "ledger.min_meal_g",
        ">= 0",
    );
    has(
        &errors(|c| c.carry_over_pct = 150.0),
        "ledger.carry_over_pct",
        "[0, 100]",
    );
    has(
        &errors(|c| c.meals[1].end_local = "25:00".into()),
        "ledger.meal[1].end_local",
        "HH:MM",
    );
    has(
        &errors(|c| c.meals[0].share_pct = 50.0),
        "ledger.meal",
        "adds up to 110",
    );
    has(
        &errors(|c| c.meals[1].start_local = "08:00".into()),
        "ledger.meal[1].start_local",
        "overlaps meal[0]",
    );
    has(
        &errors(|c| c.meals[0].end_local = "06:00".into()),
        "ledger.meal[0].end_local",
        "empty",
    );
    has(&errors(|c| c.meals.clear()), "ledger.meal", "at least one");
    has(
        &errors(|c| c.animals[1].tag = 236),
        "ledger.animal[1].tag",
        "twice",
    );
    has(
        &errors(|c| c.animals[0].body_weight_kg = 0.0),
        "ledger.animal[0].body_weight_kg",
        "(0, 300)",
    );
    has(
        &errors(|c| c.animals[0].daily_allowance_g = Some(f64::NAN)),
        "ledger.animal[0].daily_allowance_g",
        ">= 0",
    );
    // rules() refuses an invalid configuration with every message.
    let mut c = config();
    c.min_meal_g = -1.0;
    c.time_zone = "Nowhere".into();
    match c.rules() {
        Err(LedgerError::Config(v)) => assert_eq!(v.len(), 2, "{v:?}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_window_may_cross_midnight_but_not_the_daily_reset() {
    // The night window 22:00-02:00 is fine with a 04:00 reset ...
    assert!(config().validate().is_empty());
    // ... but not with a midnight reset: a meal must lie within one feeding day.
    has(
        &errors(|c| c.day_reset_local = "00:00".into()),
        "ledger.meal[2].start_local",
        "contains the daily reset",
    );
    // A window that starts exactly at the reset is fine.
    assert!(errors(|c| c.day_reset_local = "22:00".into()).is_empty());
}

/// `queue_capacity` is bounded above as well as below, with the field named: the writer's
/// queue is a `sync_channel` that allocates its whole buffer at start, so a huge value
/// aborted the daemon on allocation with no file or line. The old code accepted
/// `usize::MAX` and 10^12 (no error at all) and said only "must be at least 1" for 0.
#[test]
fn queue_capacity_is_bounded_above_and_the_error_names_the_field() {
    for bad in [usize::MAX, 1_000_000_000_000, 65_537, 0] {
        has(
            &errors(|c| c.queue_capacity = bad),
            "ledger.queue_capacity",
            &format!("{bad} must be in 1..=65536"),
        );
    }
    for good in [1, 64, 65_536] {
        assert_eq!(
            errors(|c| c.queue_capacity = good),
            Vec::<String>::new(),
            "{good}"
        );
    }
    // From a station file too.
    let c: LedgerConfig =
        toml::from_str(&format!("queue_capacity = 1000000000000\n{CONFIG}")).unwrap();
    has(&c.validate(), "ledger.queue_capacity", "1..=65536");
}

/// One window from the daily reset to the next is the whole feeding day (the simulated
/// default's round-the-clock window): start = end = the reset, and only as the one window.
/// Elsewhere start = end is still an empty window, refused with the way to the whole day.
#[test]
fn a_single_window_from_the_reset_to_the_reset_is_the_whole_day() {
    let whole = |c: &mut LedgerConfig| {
        c.meals.truncate(1);
        c.meals[0].start_local = "04:00".into();
        c.meals[0].end_local = "04:00".into();
        c.meals[0].share_pct = 100.0;
    };
    assert!(errors(whole).is_empty(), "{:?}", errors(whole));
    has(
        &errors(|c| {
            whole(c);
            c.meals[0].start_local = "05:00".into();
            c.meals[0].end_local = "05:00".into();
        }),
        "ledger.meal[0].end_local",
        "start and end both at the daily reset 04:00 make the one window of the whole day",
    );
    has(
        &errors(|c| {
            c.meals[0].start_local = "04:00".into();
            c.meals[0].end_local = "04:00".into();
        }),
        "ledger.meal[0].end_local",
        "must not be empty",
    );
}

/// Two roster entries of one name are refused, naming both (the intake report could not tell
/// them apart).
#[test]
fn a_duplicate_animal_name_is_refused_naming_both() {
    let errs = errors(|c| c.animals[1].name = "ewe-236".into());
    has(&errs, "ledger.animal[1].name", "animal[0] (tag 236)");
    assert_eq!(errs.len(), 1, "{errs:?}");
}

/// An allowance below the minimum meal, or a window's share of it, is refused as a ration
/// below it is: the animal would be refused at every visit. The most carry-over it can get
/// counts; an allowance of 0 (not to be fed) is not a problem.
#[test]
fn an_allowance_or_its_share_below_the_minimum_meal_is_refused() {
    let base = common::config();
    assert!(base.allowance_problems().is_empty());
    let with = |edit: &dyn Fn(&mut LedgerConfig)| {
        let mut c = common::config();
        edit(&mut c);
        assert!(c.validate().is_empty(), "{:?}", c.validate());
        c.allowance_problems()
    };
    // 40 g a day, minimum meal 50 g.
    let p = with(&|c| c.animals[0].daily_allowance_g = Some(40.0));
    assert_eq!(p.len(), 1, "{p:?}");
    assert!(
        p[0].starts_with(
            "ledger.animal[0].daily_allowance_g: 40 g is below ledger.min_meal_g (50 g)"
        ) && p[0].contains("\"ewe-236\" (tag 236) would be refused at every visit"),
        "{p:?}"
    );
    // 150 g a day: the night window's 25 % is 37.5 g, the evening's 35 % 52.5 g.
    let p = with(&|c| c.animals[0].daily_allowance_g = Some(150.0));
    assert_eq!(p.len(), 1, "{p:?}");
    assert!(
        p[0].starts_with("ledger.meal[2].share_pct: 25% of 150 g of \"ewe-236\"")
            && p[0].contains("is 38 g, below ledger.min_meal_g (50 g)")
            && p[0].contains("meal \"night\""),
        "{p:?}"
    );
    // A carry-over of 50 % (no cap) lifts 40 g to 60 g on a day after an unfed one.
    let p = with(&|c| {
        c.animals[0].daily_allowance_g = Some(40.0);
        c.carry_over_pct = 50.0;
        c.meals.truncate(1);
        c.meals[0].share_pct = 100.0;
    });
    assert!(p.is_empty(), "{p:?}");
    // A computed allowance: a minimum meal above the lamb's computed day names its weight.
    let p = with(&|c| c.min_meal_g = 5000.0);
    assert!(
        p.iter().any(|m| m.starts_with(
            "ledger.animal[1].body_weight_kg: the allowance from the dry-matter table"
        )),
        "{p:?}"
    );
    // 0 g: an animal not to be fed.
    assert!(with(&|c| c.animals[0].daily_allowance_g = Some(0.0)).is_empty());
}

/// An explicit allowance above what the animal can eat (twice the dry-matter table's highest
/// intake, 5 % of body weight, as fed) is refused at its field, naming the figure it was
/// compared with and the table's own; before, 80000 g a day for the 15.2 kg lamb passed, and
/// the allowance then limited nothing. An allowance above the table's figure but below the
/// bound passes, and so does the table's figure itself (no explicit allowance).
#[test]
fn an_allowance_above_what_the_animal_can_eat_is_refused() {
    let with = |g: f64| {
        let mut c = common::config();
        c.animals[1].daily_allowance_g = Some(g);
        assert!(c.validate().is_empty(), "{:?}", c.validate());
        c.allowance_problems()
    };
    let p = with(80000.0);
    assert_eq!(p.len(), 1, "{p:?}");
    assert!(
        p[0].starts_with(
            "ledger.animal[1].daily_allowance_g: 80000 g is more than 1640 g, the most a \
             sheep of 15.2 kg is taken to eat in a day (2 times the dry-matter table's highest \
             intake, 5 % of body weight, as fed at 92.7 % dry matter; the table gives 820 g \
             for early_weaned_lamb)"
        ),
        "{p:?}"
    );
    // The lamb's table figure written with a digit too many.
    assert_eq!(with(8200.0).len(), 1);
    // Above the table's 820 g, on purpose: accepted.
    assert!(with(1500.0).is_empty(), "{:?}", with(1500.0));
    assert!(common::config().allowance_problems().is_empty());
}

/// A roster seed taken from the station's `[[animal]]` tables is checked as
/// `[[ledger.animal]]` is, its problems named at `animal[i]`; the tag, name and profile
/// are the program's roster's, whose own check covers them (not said twice).
#[test]
fn a_seed_from_the_program_roster_names_its_problems_at_the_animal_tables() {
    let mut c = common::config();
    assert_eq!(c.seed_source(), ledger::SeedSource::LedgerAnimal);
    let mut seed = c.animals.clone();
    seed[1].body_weight_kg = -2.0;
    seed[1].name = seed[0].name.clone();
    seed[0].daily_allowance_g = Some(40.0);
    c.seed_from_program_roster(seed.clone());
    assert_eq!(c.seed_source(), ledger::SeedSource::ProgramRoster);
    assert_eq!(c.animals, seed);
    assert_eq!(
        c.validate(),
        ["animal[1].body_weight_kg: -2 must be in (0, 300)"]
    );
    c.animals[1].body_weight_kg = 15.2;
    let p = c.allowance_problems();
    assert_eq!(p.len(), 1, "{p:?}");
    assert!(
        p[0].starts_with("animal[0].daily_allowance_g: 40 g is below ledger.min_meal_g (50 g)"),
        "{p:?}"
    );
    // The same seed as [[ledger.animal]]: the duplicate name is the ledger's to say.
    let mut own = common::config();
    own.animals = c.animals.clone();
    has(&own.validate(), "ledger.animal[1].name", "duplicate name");
}
