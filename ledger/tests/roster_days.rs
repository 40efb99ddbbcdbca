//! Roster history and recorded feeding days across restarts (session 54's review, section
//! 6): a removed animal leaves the later days of `report intake` and the policy, one added
//! is not listed on days before it came, the start returns each roster change; a change of
//! time zone or reset keeps past feeds on the days they were fed on, with a warning; the
//! CSV export carries the local time with its offset and the feeding day; a schema-4 file
//! migrates and its rows keep their days.

mod common;

use clap::Parser;
use common::{CONFIG, at, intent, result};
use ledger::cli::{ReportArgs, run_to};
use ledger::store::RosterChange;
use ledger::{LedgerConfig, SqliteStore};
use plc::ledger::FeedStore;
use plc::rations::{MealDecision, RationPolicy};
use std::path::Path;

#[derive(Debug, Parser)]
struct Cli {
    #[command(flatten)]
    report: ReportArgs,
}

fn report(db: &Path, args: &[&str]) -> String {
    let mut argv = vec!["report"];
    argv.extend_from_slice(args);
    let cli = Cli::try_parse_from(argv).unwrap();
    let mut out = Vec::new();
    run_to(cli.report, db, &mut out, &mut Vec::new()).unwrap();
    String::from_utf8(out).unwrap()
}

/// `report intake --json` rows as (tag, day, feeds).
fn intake(db: &Path, from: &str, to: &str) -> Vec<(u64, String, u64)> {
    let out = report(db, &["intake", "--from", from, "--to", to, "--json"]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| {
            (
                r["tag"].as_u64().unwrap(),
                r["day"].as_str().unwrap().to_string(),
                r["feeds"].as_u64().unwrap(),
            )
        })
        .collect()
}

/// The test configuration with the ledger at `db`, `edit` applied to its TOML text.
fn cfg(db: &Path, edit: impl Fn(&str) -> String) -> LedgerConfig {
    let text = edit(CONFIG).replace(
        "path = \"state/ledger.db\"",
        &format!("path = {:?}", db.display().to_string()),
    );
    toml::from_str(&text).expect("edited test config parses")
}

const LAMB_302: &str = r#"
[[animal]]
tag = 302
name = "lamb-302"
class = "lamb"
stage = "early_weaned_lamb"
body_weight_kg = 14.0
profile = "Lamb"
"#;

/// The test configuration without ewe 236's `[[animal]]` block.
fn without_236(c: &str) -> String {
    let a = c.find("[[animal]]\ntag = 236").unwrap();
    let b = a + c[a..].find("daily_allowance_g = 1000.0\n").unwrap() + 26;
    format!("{}{}", &c[..a], &c[b..])
}

fn feed(s: &mut SqliteStore, id: u64, tag: u64, t: i64) {
    s.record_intent(&intent(id, tag, 300.0, t)).unwrap();
    s.record_result(&result(id, 300.0, Some(300.0), t + 1500))
        .unwrap();
}

#[test]
fn a_removed_animal_leaves_the_later_days_and_a_new_one_the_earlier_days() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("ledger.db");
    // Day 1 (2026-12-24): ewe 236 and lamb 300.
    let c1 = cfg(&db, str::to_string);
    let mut st = ledger::startup::start(&c1, at("2026-12-24T05:00"), |i| i.predicted_g).unwrap();
    let added: Vec<u64> = st.roster_changes.iter().map(RosterChange::tag).collect();
    assert_eq!(added, [236, 300], "{:?}", st.roster_changes);
    feed(&mut st.store, 1, 236, at("2026-12-24T07:00"));
    feed(&mut st.store, 2, 300, at("2026-12-24T07:10"));
    drop(st);

    // Day 2: 236 removed, 302 added, 300 with another body weight.
    let c2 = cfg(&db, |c| {
        without_236(c).replace("body_weight_kg = 15.2", "body_weight_kg = 16.0") + LAMB_302
    });
    let mut st = ledger::startup::start(&c2, at("2026-12-25T05:00"), |i| i.predicted_g).unwrap();
    assert_eq!(
        st.roster_changes,
        [
            RosterChange::Changed {
                tag: 300,
                name: "lamb-300".into(),
                what: vec!["body_weight_kg 15.2 -> 16".into()],
            },
            RosterChange::Added {
                tag: 302,
                name: "lamb-302".into()
            },
            RosterChange::Removed {
                tag: 236,
                name: "ewe-236".into()
            },
        ]
    );
    assert!(
        st.roster_changes[2]
            .to_string()
            .contains("no longer in the station file"),
        "{}",
        st.roster_changes[2]
    );
    // The policy gives the removed tag nothing, as any tag not on the roster.
    match st.policy.decide(236, 300.0, at("2026-12-25T07:00")) {
        MealDecision::Refuse { reason } => {
            assert!(reason.contains("not on the ledger roster"), "{reason}")
        }
        d => panic!("removed tag fed: {d:?}"),
    }
    assert!(matches!(
        st.policy.decide(302, 300.0, at("2026-12-25T07:00")),
        MealDecision::Feed { .. }
    ));
    feed(&mut st.store, 3, 300, at("2026-12-25T07:05"));
    feed(&mut st.store, 4, 302, at("2026-12-25T07:10"));
    drop(st);

    let rows = intake(&db, "2026-12-24", "2026-12-25");
    assert_eq!(
        rows,
        [
            (236, "2026-12-24".to_string(), 1),
            (300, "2026-12-24".to_string(), 1),
            (300, "2026-12-25".to_string(), 1),
            (302, "2026-12-25".to_string(), 1),
        ]
    );
    // The removed ewe's feeds are still listed.
    let feeds = report(&db, &["feeds", "--tag", "236", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&feeds).unwrap();
    assert_eq!(v.as_array().unwrap().len(), 1, "{feeds}");
    let animals = SqliteStore::open_read_only(&db).unwrap().roster().unwrap();
    let ewe = animals.iter().find(|a| a.tag == 236).unwrap();
    assert_eq!(ewe.removed_wall_ms, Some(at("2026-12-25T05:00")));

    // Day 3: 236 comes back; it is on the roster again from then.
    let st = ledger::startup::start(&c1, at("2026-12-26T05:00"), |i| i.predicted_g).unwrap();
    assert!(
        st.roster_changes.iter().any(|c| matches!(
            c,
            RosterChange::Back { tag: 236, removed_wall_ms, .. } if *removed_wall_ms == at("2026-12-25T05:00")
        )),
        "{:?}",
        st.roster_changes
    );
    drop(st);
    let rows = intake(&db, "2026-12-24", "2026-12-26");
    let ewe_days: Vec<&str> = rows
        .iter()
        .filter(|r| r.0 == 236)
        .map(|r| r.1.as_str())
        .collect();
    assert_eq!(ewe_days, ["2026-12-24", "2026-12-26"]);
}

/// Two feeds of ewe 236 one feeding day apart in Asia/Shanghai (reset 04:00) that the rule
/// of Pacific/Kiritimati (UTC+14) with a 00:00 reset puts on one day: 20:30 on the 24th is
/// 02:30 on the 25th there, 08:00 on the 25th is 14:00 on the 25th.
fn zone_change_is_kept(db: &Path, fed: impl Fn(&Path)) {
    fed(db);
    let kiritimati = cfg(db, |c| {
        c.replace("Asia/Shanghai", "Pacific/Kiritimati")
            .replace("day_reset_local = \"04:00\"", "day_reset_local = \"00:00\"")
            .replace("start_local = \"22:00\"", "start_local = \"21:00\"")
            .replace("end_local = \"02:00\"", "end_local = \"23:00\"")
    });
    let st =
        ledger::startup::start(&kiritimati, at("2026-12-26T05:00"), |i| i.predicted_g).unwrap();
    let w = st.day_rule_change.clone().expect("a warning");
    let text = w.to_string();
    for part in [
        "Asia/Shanghai",
        "04:00",
        "Pacific/Kiritimati",
        "00:00",
        "past feeds keep",
    ] {
        assert!(text.contains(part), "{part}: {text}");
    }
    drop(st);
    let rows: Vec<_> = intake(db, "2026-12-24", "2026-12-25")
        .into_iter()
        .filter(|r| r.0 == 236)
        .collect();
    assert_eq!(
        rows,
        [
            (236, "2026-12-24".to_string(), 1),
            (236, "2026-12-25".to_string(), 1)
        ]
    );
    // And a second start under the new rule warns no more.
    let again = cfg(db, |c| {
        c.replace("Asia/Shanghai", "Pacific/Kiritimati")
            .replace("day_reset_local = \"04:00\"", "day_reset_local = \"00:00\"")
            .replace("start_local = \"22:00\"", "start_local = \"21:00\"")
            .replace("end_local = \"02:00\"", "end_local = \"23:00\"")
    });
    let st = ledger::startup::start(&again, at("2026-12-26T06:00"), |i| i.predicted_g).unwrap();
    assert_eq!(st.day_rule_change, None);
}

#[test]
fn a_zone_change_keeps_the_first_runs_feeds_on_their_days_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("ledger.db");
    zone_change_is_kept(&db, |db| {
        let c = cfg(db, str::to_string);
        let mut st = ledger::startup::start(&c, at("2026-12-24T05:00"), |i| i.predicted_g).unwrap();
        assert_eq!(st.day_rule_change, None);
        feed(&mut st.store, 1, 236, at("2026-12-24T20:30"));
        feed(&mut st.store, 2, 236, at("2026-12-25T08:00"));
    });
}

/// Applies migrations 1 to 4 (the schema before this change) to a new file.
fn schema_4(db: &Path) -> rusqlite::Connection {
    let conn = rusqlite::Connection::open(db).unwrap();
    for (i, sql) in ledger::store::MIGRATIONS[..4].iter().enumerate() {
        conn.execute_batch(sql).unwrap();
        conn.pragma_update(None, "user_version", i as i64 + 1)
            .unwrap();
    }
    conn
}

#[test]
fn a_schema_4_ledger_migrates_its_rows_readable_and_on_their_days() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("ledger.db");
    zone_change_is_kept(&db, |db| {
        let conn = schema_4(db);
        let c = cfg(db, str::to_string);
        conn.execute(
            "INSERT INTO settings (key, value) VALUES ('ledger_config', ?1)",
            [serde_json::to_string(&c).unwrap()],
        )
        .unwrap();
        conn.execute(
            "INSERT INTO animals VALUES (236, 'ewe-236', 'ewe', 'maintenance', 51.3, 'Ewe',
                                         1000.0, ?1, ?1)",
            [at("2026-12-01T00:00")],
        )
        .unwrap();
        for (id, t) in [(1, at("2026-12-24T20:30")), (2, at("2026-12-25T08:00"))] {
            conn.execute(
                "INSERT INTO feeds (feed_id, tag, animal, profile, pellet_class, baffle_mm,
                        target_g, predicted_g, hold_ms, intent_wall_ms, outcome,
                        actual_hold_ms, estimated_g, measured_g, closed_wall_ms,
                        estimate_basis, unread_ms)
                 VALUES (?1, 236, 'ewe-236', 'Ewe', 'B', 28.0, 300.0, 300.0, 500.0, ?2,
                         'completed', 500.0, 300.0, 301.0, ?3, 'positions', 0.0)",
                rusqlite::params![id, t, t + 1500],
            )
            .unwrap();
        }
        drop(conn);
        // Read as it is (read-only, still version 4): the day is computed.
        let s = SqliteStore::open_read_only(db).unwrap();
        assert_eq!(s.schema_version().unwrap(), 4);
        let rows = s.feeds(&Default::default()).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].feeding_day, None);
        assert_eq!(rows[0].measured_g, Some(301.0));
        assert_eq!(s.roster().unwrap()[0].removed_wall_ms, None);
    });
    let s = SqliteStore::open_read_only(&db).unwrap();
    assert_eq!(s.schema_version().unwrap(), ledger::store::SCHEMA_VERSION);
    let days: Vec<Option<String>> = s
        .feeds(&Default::default())
        .unwrap()
        .into_iter()
        .map(|r| r.feeding_day)
        .collect();
    assert_eq!(
        days,
        [
            Some("2026-12-24".to_string()),
            Some("2026-12-25".to_string())
        ]
    );
}

#[test]
fn the_csv_has_the_local_time_with_its_offset_and_the_feeding_day() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("ledger.db");
    let c = cfg(&db, str::to_string);
    let mut st = ledger::startup::start(&c, at("2026-12-24T05:00"), |i| i.predicted_g).unwrap();
    // 01:00 on the 25th, before the 04:00 reset: the 24th's feeding day.
    let t = at("2026-12-25T01:00") + 456;
    feed(&mut st.store, 1, 236, t);
    drop(st);
    let out = report(&db, &["feeds", "--csv"]);
    let mut rdr = csv::Reader::from_reader(out.as_bytes());
    let h = rdr.headers().unwrap().clone();
    let col = |name: &str| {
        h.iter()
            .position(|x| x == name)
            .unwrap_or_else(|| panic!("{name}: {h:?}"))
    };
    let rec = rdr.records().next().unwrap().unwrap();
    assert_eq!(rec[col("intent_wall_ms")].parse::<i64>().unwrap(), t);
    let local: jiff::Timestamp = rec[col("intent_local")].parse().unwrap();
    assert_eq!(local.as_millisecond(), t);
    assert_eq!(&rec[col("intent_local")], "2026-12-25T01:00:00.456+08:00");
    let closed: jiff::Timestamp = rec[col("closed_local")].parse().unwrap();
    assert_eq!(closed.as_millisecond(), t + 1500);
    let day: jiff::civil::Date = rec[col("feeding_day")].parse().unwrap();
    assert_eq!(day, jiff::civil::date(2026, 12, 24));
    assert_eq!(&rec[col("feeding_day_recorded")], "true");
    // JSON too, and the text names the zone.
    let json: serde_json::Value = serde_json::from_str(&report(&db, &["feeds", "--json"])).unwrap();
    assert_eq!(json[0]["feeding_day"], "2026-12-24");
    assert_eq!(json[0]["intent_local"], "2026-12-25T01:00:00.456+08:00");
    let text = report(&db, &["feeds"]);
    assert!(text.starts_with("times in Asia/Shanghai"), "{text}");
}
