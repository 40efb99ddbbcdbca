//! The SQLite store: schema and migrations, durable intents and results, events and alarms,
//! start-up recovery, and the failure cases (corrupt file, read-only file or mount, disk
//! full) which must give a clear error or `Failed` ack, no panic, and lose nothing already
//! recorded.

mod common;

use common::{at, config, intent, result};
use ledger::store::{FeedFilter, SCHEMA_VERSION};
use ledger::{DailyAllowancePolicy, LedgerError, SqliteStore, UnavailableStore};
use plc::events::{Alarm, Event, EventKind, FeedOutcome};
use plc::ledger::{FeedStore, LedgerAck, LedgerPort, LedgerRequest, LedgerWriter};
use plc::rations::{MealDecision, RationPolicy};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn db(dir: &tempfile::TempDir) -> PathBuf {
    dir.path().join("state").join("ledger.db")
}

fn ev(wall_ms: i64, kind: EventKind) -> Event {
    Event {
        t_ms: 1.0,
        wall_ms,
        kind,
    }
}

/// Waits (bounded) for the next ack from the writer.
fn next_ack(port: &LedgerPort) -> LedgerAck {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        if let Some(a) = port.poll().into_iter().next() {
            return a;
        }
        assert!(
            Instant::now() < deadline,
            "no ack from the ledger writer within 20 s"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn creates_a_wal_ledger_at_the_current_schema_and_reopens_it() {
    let dir = tempfile::tempdir().unwrap();
    let p = db(&dir);
    let s = SqliteStore::open(&p).unwrap();
    assert_eq!(s.schema_version().unwrap(), SCHEMA_VERSION);
    drop(s);
    // WAL and the version are in the file, seen by a plain connection.
    let c = rusqlite::Connection::open(&p).unwrap();
    let mode: String = c
        .query_row("PRAGMA journal_mode", [], |r| r.get(0))
        .unwrap();
    assert_eq!(mode, "wal");
    let v: i64 = c
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .unwrap();
    assert_eq!(v, SCHEMA_VERSION);
    drop(c);
    // Reopening applies nothing and keeps the version.
    let s = SqliteStore::open(&p).unwrap();
    assert_eq!(s.schema_version().unwrap(), SCHEMA_VERSION);
}

#[test]
fn refuses_a_ledger_from_a_newer_program() {
    let dir = tempfile::tempdir().unwrap();
    let p = db(&dir);
    drop(SqliteStore::open(&p).unwrap());
    let c = rusqlite::Connection::open(&p).unwrap();
    c.pragma_update(None, "user_version", SCHEMA_VERSION + 1)
        .unwrap();
    drop(c);
    match SqliteStore::open(&p) {
        Err(e @ LedgerError::SchemaTooNew { .. }) => {
            assert!(e.to_string().contains("newer than this program"), "{e}")
        }
        other => panic!("expected SchemaTooNew, got {other:?}"),
    }
}

#[test]
fn intents_results_and_events_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = SqliteStore::open(&db(&dir)).unwrap();
    let t = at("2026-03-10T07:00");
    s.record_intent(&intent(1, 236, 300.0, t)).unwrap();
    s.record_result(&result(1, 298.0, Some(301.5), t + 1500))
        .unwrap();
    s.record_intent(&intent(2, 236, 100.0, t + 60_000)).unwrap();
    assert_eq!(s.max_feed_id().unwrap(), 2);
    let open = s.open_feeds().unwrap();
    assert_eq!(open, vec![intent(2, 236, 100.0, t + 60_000)]);
    // The same intent again is a retry whose commit went through (its answer lost): done.
    s.record_intent(&intent(1, 236, 300.0, t)).unwrap();
    s.record_result(&result(1, 298.0, Some(301.5), t + 1500))
        .unwrap();
    // Another intent or result under a used id, and orphans, are refused with a reason.
    let e = s.record_intent(&intent(1, 236, 250.0, t)).unwrap_err();
    assert!(e.0.contains("already in the ledger"), "{}", e.0);
    let e = s.record_result(&result(1, 1.0, None, t)).unwrap_err();
    assert!(e.0.contains("already has a result"), "{}", e.0);
    let e = s.record_result(&result(77, 1.0, None, t)).unwrap_err();
    assert!(e.0.contains("no intent with this feed id"), "{}", e.0);

    s.record_event(&ev(t, EventKind::UnknownTag { tag: 42 }))
        .unwrap();
    s.record_event(&ev(
        t + 1,
        EventKind::AlarmRaised {
            alarm: Alarm::EstopPressed,
            detail: "button".into(),
        },
    ))
    .unwrap();
    s.record_event(&ev(
        t + 2,
        EventKind::AlarmCleared {
            alarm: Alarm::EstopPressed,
        },
    ))
    .unwrap();
    let evs = s.events().unwrap();
    assert_eq!(evs.len(), 3);
    assert_eq!(evs[0].kind, "unknown_tag");
    assert_eq!(evs[0].body["tag"], 42);
    let alarms = s.alarms().unwrap();
    assert_eq!(alarms.len(), 2);
    assert_eq!(
        (alarms[0].alarm.as_str(), alarms[0].action.as_str()),
        ("estop_pressed", "raised")
    );
    assert_eq!(alarms[0].detail, "button");
    assert_eq!(alarms[1].action, "cleared");

    let rows = s.feeds(&FeedFilter::default()).unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0].outcome.as_deref(), Some("completed"));
    assert_eq!(rows[0].measured_g, Some(301.5));
    assert_eq!(rows[0].counted_g(), 301.5);
    assert_eq!(rows[1].outcome, None);
    assert_eq!(rows[1].counted_g(), 100.0);
    let only = s
        .feeds(&FeedFilter {
            tag: Some(300),
            ..Default::default()
        })
        .unwrap();
    assert!(only.is_empty());
}

#[test]
fn roster_is_seeded_from_config_and_upserted() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = SqliteStore::open(&db(&dir)).unwrap();
    let mut cfg = config();
    s.seed_roster(&cfg.animals, 1000).unwrap();
    cfg.animals[0].body_weight_kg = 55.0;
    s.seed_roster(&cfg.animals[..1], 2000).unwrap();
    let r = s.roster().unwrap();
    assert_eq!(r.len(), 2);
    assert_eq!(r[0].tag, 236);
    assert_eq!(r[0].body_weight_kg, 55.0);
    // Upserting keeps the date the animal joined.
    assert_eq!(r[0].since_wall_ms, 1000);
    assert_eq!(r[1].daily_allowance_g, None);
    s.save_config(&cfg).unwrap();
    assert_eq!(s.saved_config().unwrap().unwrap(), cfg);
}

/// The ledger keeps each animal's ration per feed as the station file gives it: a changed
/// ration is named at the start with the old and the new; a ration the ledger did not know
/// (an animal written before it kept them, or a seed without one) is recorded, not named.
#[test]
fn a_changed_ration_is_kept_and_named() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = SqliteStore::open(&db(&dir)).unwrap();
    let mut cfg = config();
    assert_eq!(
        cfg.animals[0].ration_g, None,
        "not a key of [[ledger.animal]]"
    );
    s.seed_roster(&cfg.animals, 1000).unwrap();
    assert_eq!(s.roster().unwrap()[0].ration_g, None);
    cfg.animals[0].ration_g = Some(450.0);
    let first = s.seed_roster(&cfg.animals, 2000).unwrap();
    assert_eq!(first, vec![], "a ration not known before is no change");
    assert_eq!(s.roster().unwrap()[0].ration_g, Some(450.0));
    cfg.animals[0].ration_g = Some(500.0);
    let changed = s.seed_roster(&cfg.animals, 3000).unwrap();
    assert_eq!(changed.len(), 1, "{changed:?}");
    assert_eq!(
        changed[0].to_string(),
        format!(
            "roster: tag {} ({}) changed: ration_g 450 g -> 500 g",
            cfg.animals[0].tag, cfg.animals[0].name
        )
    );
    let r = s.roster().unwrap();
    assert_eq!((r[0].ration_g, r[0].since_wall_ms), (Some(500.0), 1000));
    // The same again: nothing to say.
    assert_eq!(s.seed_roster(&cfg.animals, 4000).unwrap(), vec![]);
}

/// A crash leaves feeds open; recovery marks them interrupted with an estimate, records an
/// event each, and the policy rebuilt afterwards counts them, so the meal is not fed twice.
#[test]
fn recovery_closes_open_feeds_and_the_policy_does_not_feed_the_meal_twice() {
    let dir = tempfile::tempdir().unwrap();
    let p = db(&dir);
    let cfg = config();
    let t = at("2026-03-10T07:00");
    {
        let mut s = SqliteStore::open(&p).unwrap();
        s.seed_roster(&cfg.animals, 0).unwrap();
        s.record_intent(&intent(1, 236, 150.0, t)).unwrap();
        s.record_result(&result(1, 150.0, None, t + 1000)).unwrap();
        s.record_intent(&intent(2, 236, 250.0, t + 60_000)).unwrap();
        // Crash: no close, no checkpoint, the WAL is left as it is.
        std::mem::forget(s);
    }
    let mut s = SqliteStore::open(&p).unwrap();
    assert_eq!(s.open_feeds().unwrap().len(), 1);
    let now = t + 120_000;
    let rec = s.recover_open_feeds(|i| i.predicted_g, now).unwrap();
    assert_eq!(rec.len(), 1);
    assert_eq!(rec[0].intent.feed_id, 2);
    assert_eq!(rec[0].estimated_g, 250.0);
    assert!(s.open_feeds().unwrap().is_empty());
    // Idempotent: a second start-up finds nothing open.
    assert!(
        s.recover_open_feeds(|i| i.predicted_g, now)
            .unwrap()
            .is_empty()
    );
    let rows = s.feeds(&FeedFilter::default()).unwrap();
    assert_eq!(rows[1].outcome.as_deref(), Some("interrupted"));
    assert!(rows[1].recovered);
    // Closed at the latest end of its planned hold, so the meal counts on the day it was
    // given, not the day of the restart (the event keeps the recovery time).
    let planned_end = t + 60_000 + intent(2, 236, 250.0, t + 60_000).hold_ms as i64;
    assert_eq!(rows[1].closed_wall_ms, Some(planned_end));
    assert!(planned_end < now);
    // The completed feed is untouched.
    assert_eq!(rows[0].outcome.as_deref(), Some("completed"));
    let evs = s.events().unwrap();
    assert_eq!(evs.len(), 1);
    assert_eq!(evs[0].kind, "feed_ended");
    assert_eq!(evs[0].body["outcome"], "interrupted");
    assert_eq!(evs[0].body["feed_id"], 2);

    // Morning window: 400 g; 150 g completed + 250 g interrupted → nothing left.
    let mut pol = DailyAllowancePolicy::load(&mut s, cfg.rules().unwrap(), now).unwrap();
    match pol.decide(236, 300.0, now + 1000) {
        MealDecision::Refuse { reason } => {
            assert!(reason.contains("meal 'morning' used"), "{reason}")
        }
        d => panic!("fed again after a crash: {d:?}"),
    }
    // A policy loaded *before* recovery still counts an open feed at its predicted mass.
    let mut s2 = SqliteStore::open(&p).unwrap();
    s2.record_intent(&intent(3, 300, 200.0, now)).unwrap();
    let pol2 = DailyAllowancePolicy::load(&mut s2, cfg.rules().unwrap(), now).unwrap();
    assert_eq!(pol2.status(300, now + 1).unwrap().fed_g, 200.0);
}

/// Each tag's last feed that dispensed, which the program's repeat windows run on from
/// after a restart: a later feed that never opened (aborted, 0 g, unmeasured) does not
/// count, nor does one still open; once recovery closes that one (interrupted, at its
/// planned mass) it counts, ended at its planned hold's end. A tag whose last such feed
/// ended before `since` is left out; one fed twice counts by its later feed.
#[test]
fn fed_since_is_each_tag_s_latest_feed_that_dispensed_recovered_ones_included() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = SqliteStore::open(&db(&dir)).unwrap();
    assert_eq!(s.fed_since(0).unwrap(), vec![]);
    let t = at("2026-03-10T07:00");
    s.record_intent(&intent(1, 236, 150.0, t)).unwrap();
    s.record_result(&result(1, 150.0, None, t + 1000)).unwrap();
    s.record_intent(&intent(2, 300, 300.0, t + 5000)).unwrap();
    s.record_result(&plc::ledger::FeedResult {
        outcome: FeedOutcome::Aborted,
        actual_hold_ms: 0.0,
        ..result(2, 0.0, None, t + 6000)
    })
    .unwrap();
    s.record_intent(&intent(3, 477, 700.0, t + 9000)).unwrap();
    let fed = |tag, closed_wall_ms| plc::ledger::LastFed {
        tag,
        closed_wall_ms,
    };
    assert_eq!(s.fed_since(0).unwrap(), vec![fed(236, t + 1000)]);
    s.recover_open_feeds(|i| i.predicted_g, t + 60_000).unwrap();
    let planned_end = t + 9000 + intent(3, 477, 700.0, t).hold_ms as i64;
    assert_eq!(
        s.fed_since(0).unwrap(),
        vec![fed(236, t + 1000), fed(477, planned_end)]
    );
    assert_eq!(s.fed_since(t + 1001).unwrap(), vec![fed(477, planned_end)]);
    s.record_intent(&intent(4, 236, 150.0, t + 70_000)).unwrap();
    s.record_result(&result(4, 150.0, None, t + 71_000))
        .unwrap();
    assert_eq!(
        s.fed_since(t + 1001).unwrap(),
        vec![fed(477, planned_end), fed(236, t + 71_000)]
    );
}

#[test]
fn writer_thread_over_sqlite_acks_durable_intents() {
    let dir = tempfile::tempdir().unwrap();
    let p = db(&dir);
    let s = SqliteStore::open(&p).unwrap();
    let (mut port, writer) = LedgerWriter::spawn(Box::new(s), 16);
    let t = at("2026-03-10T07:00");
    port.submit(LedgerRequest::Intent(intent(1, 236, 300.0, t)));
    assert_eq!(next_ack(&port), LedgerAck::IntentDurable { feed_id: 1 });
    port.submit(LedgerRequest::Result(result(1, 300.0, None, t + 1)));
    assert_eq!(next_ack(&port), LedgerAck::ResultDurable { feed_id: 1 });
    drop(port);
    writer.join();
    let s = SqliteStore::open(&p).unwrap();
    assert_eq!(s.feeds(&FeedFilter::default()).unwrap().len(), 1);
}

fn write_garbage(p: &Path, at_offset: u64, len: usize) {
    use std::io::{Seek, SeekFrom, Write};
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(false)
        .open(p)
        .unwrap();
    f.seek(SeekFrom::Start(at_offset)).unwrap();
    let junk: Vec<u8> = (0..len).map(|i| (i * 131 % 251) as u8 ^ 0x5a).collect();
    f.write_all(&junk).unwrap();
}

#[test]
fn a_corrupt_file_is_a_clear_error_and_the_writer_acks_failed() {
    let dir = tempfile::tempdir().unwrap();
    // Not a database at all.
    let p = dir.path().join("garbage.db");
    write_garbage(&p, 0, 8192);
    let e = SqliteStore::open(&p).unwrap_err();
    assert!(matches!(e, LedgerError::Corrupt { .. }), "{e:?}");
    let msg = e.to_string();
    assert!(
        msg.contains("garbage.db") && msg.contains("corrupt"),
        "{msg}"
    );

    // A real ledger whose table pages were overwritten.
    let p = dir.path().join("damaged.db");
    {
        let mut s = SqliteStore::open(&p).unwrap();
        for i in 1..=200 {
            s.record_intent(&intent(i, 236, 300.0, i as i64)).unwrap();
        }
    }
    // Checkpointed on close; the WAL is gone. Damage pages 2.. (page 1 holds the header).
    write_garbage(&p, 4096, 4096 * 4);
    // The maintenance tools' open checks every page.
    let e = SqliteStore::open_exclusive(&p).unwrap_err();
    assert!(matches!(e, LedgerError::Corrupt { .. }), "{e:?}");
    // The daemon's open does not (it runs while a baffle a crash left open still stands
    // open, and the check reads every page: seconds for a ledger of a year, session 49's
    // review); its writer thread checks before its first record, and every record fails.
    let store = SqliteStore::open(&p).unwrap();
    every_record_fails(
        Box::new(store),
        &["ledger unavailable", "damaged.db", "corrupt"],
    );

    // A ledger that cannot be opened at all: the daemon gives the writer an unavailable
    // store, whose writes fail with the reason.
    let e = SqliteStore::open(&dir.path().join("garbage.db")).unwrap_err();
    let unavailable = UnavailableStore {
        reason: e.to_string(),
    };
    every_record_fails(
        Box::new(unavailable),
        &["ledger unavailable", "garbage.db", "corrupt"],
    );
}

/// A writer over `store` fails an intent with a reason that has every one of `words`, and,
/// the store known down from then on, the event after it at once too (nothing retried:
/// `next_ack` waits 20 s; a retried intent would hold the event for 60 s).
fn every_record_fails(store: Box<dyn FeedStore>, words: &[&str]) {
    let (mut port, writer) = LedgerWriter::spawn(store, 4);
    port.submit(LedgerRequest::Intent(intent(1, 236, 300.0, 0)));
    match next_ack(&port) {
        LedgerAck::Failed {
            feed_id: Some(1),
            reason,
        } => assert!(words.iter().all(|w| reason.contains(w)), "{reason}"),
        a => panic!("{a:?}"),
    }
    port.submit(LedgerRequest::Event(ev(0, EventKind::Homed)));
    assert!(
        matches!(next_ack(&port), LedgerAck::Failed { feed_id: None, .. }),
        "the event after the intent"
    );
    drop(port);
    writer.join();
}

/// A scratch tmpfs mounted for one test (root only), unmounted on drop.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, size: &str) -> Result<Tmpfs, String> {
        let out = Command::new("mount")
            .args([
                "-t",
                "tmpfs",
                "-o",
                &format!("size={size},mode=0755"),
                "tmpfs",
            ])
            .arg(dir)
            .output()
            .map_err(|e| format!("mount: {e}"))?;
        if out.status.success() {
            Ok(Tmpfs(dir.to_path_buf()))
        } else {
            Err(String::from_utf8_lossy(&out.stderr).trim().to_string())
        }
    }
    fn remount_ro(&self) -> Result<(), String> {
        let out = Command::new("mount")
            .args(["-o", "remount,ro"])
            .arg(&self.0)
            .output()
            .map_err(|e| format!("mount: {e}"))?;
        if out.status.success() {
            Ok(())
        } else {
            Err(String::from_utf8_lossy(&out.stderr).trim().to_string())
        }
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// Fills the ledger through the writer until it fails; returns the ids acked durable and
/// the failure reason.
fn fill_until_failure(store: SqliteStore) -> (Vec<u64>, String) {
    let (mut port, writer) = LedgerWriter::spawn(Box::new(store), 4);
    let mut durable = Vec::new();
    let mut reason = None;
    for id in 1..=100_000u64 {
        port.submit(LedgerRequest::Intent(intent(id, 236, 300.0, id as i64)));
        match next_ack(&port) {
            LedgerAck::IntentDurable { feed_id } => durable.push(feed_id),
            LedgerAck::Failed { feed_id, reason: r } => {
                assert_eq!(feed_id, Some(id));
                reason = Some(r);
                break;
            }
            a => panic!("{a:?}"),
        }
    }
    // The writer keeps going after a failure: events still get a (failed) answer.
    port.submit(LedgerRequest::Event(ev(0, EventKind::Homed)));
    drop(port);
    writer.join();
    let reason = reason.expect("the ledger never filled up");
    eprintln!("{} feeds durable, then: {reason}", durable.len());
    (durable, reason)
}

fn assert_all_there(p: &Path, durable: &[u64]) {
    let s = SqliteStore::open_read_only(p).unwrap();
    let ids: Vec<u64> = s
        .feeds(&FeedFilter::default())
        .unwrap()
        .iter()
        .map(|r| r.feed_id)
        .collect();
    assert_eq!(
        ids, durable,
        "feeds acked durable are missing after the failure"
    );
}

#[test]
fn disk_full_by_size_limit_acks_failed_and_keeps_every_recorded_feed() {
    let dir = tempfile::tempdir().unwrap();
    let p = db(&dir);
    let s = SqliteStore::open(&p).unwrap();
    // A size-limited file: max_page_count pages of 4 KiB (the fresh schema uses ~12).
    s.set_max_page_count(24).unwrap();
    let (durable, reason) = fill_until_failure(s);
    assert!(durable.len() > 10, "only {} feeds fit", durable.len());
    assert!(
        reason.contains("disk full") && reason.contains("ledger.db"),
        "{reason}"
    );
    assert!(
        reason.contains(&format!("feed {}", durable.len() + 1)),
        "{reason}"
    );
    assert_all_there(&p, &durable);
}

fn running_as_root() -> bool {
    // Permission bits do not stop root: probe instead of asking for the uid.
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("probe");
    std::fs::write(&f, b"x").unwrap();
    let mut perm = std::fs::metadata(&f).unwrap().permissions();
    perm.set_readonly(true);
    std::fs::set_permissions(&f, perm).unwrap();
    std::fs::OpenOptions::new().append(true).open(&f).is_ok()
}

#[test]
fn disk_full_on_a_small_tmpfs_acks_failed_and_keeps_every_recorded_feed() {
    let dir = tempfile::tempdir().unwrap();
    let mnt = dir.path().join("mnt");
    std::fs::create_dir(&mnt).unwrap();
    let _fs = match Tmpfs::mount(&mnt, "192k") {
        Ok(m) => m,
        Err(e) => {
            // Without mount rights the size-limited file test above covers the path; say so.
            eprintln!(
                "NOTE: cannot mount a tmpfs ({e}); disk full is tested by max_page_count only"
            );
            return;
        }
    };
    let p = mnt.join("ledger.db");
    let s = SqliteStore::open(&p).unwrap();
    let (durable, reason) = fill_until_failure(s);
    assert!(!durable.is_empty());
    assert!(reason.contains("disk full"), "{reason}");
    assert_all_there(&p, &durable);
}

fn chattr(flag: &str, p: &Path) -> bool {
    Command::new("chattr")
        .arg(flag)
        .arg(p)
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
}

/// Checks the error of opening a read-only ledger and that its content is intact.
fn assert_read_only_refused(p: &Path) {
    let e = SqliteStore::open(p).unwrap_err();
    assert!(matches!(e, LedgerError::ReadOnly { .. }), "{e:?}");
    let msg = e.to_string();
    assert!(
        msg.contains("ledger.db") && msg.contains("read-only"),
        "{msg}"
    );
    // What the daemon does with it: writes fail with the reason, so no feed starts.
    let mut u = UnavailableStore { reason: msg };
    let e = u.record_intent(&intent(2, 236, 300.0, 2)).unwrap_err();
    assert!(e.0.contains("read-only"), "{}", e.0);
    // Nothing was lost: feed 1 is in the file (read with SQLite's immutable mode, which
    // needs no WAL index where nothing can be written).
    let uri = format!("file:{}?immutable=1", p.display());
    let c = rusqlite::Connection::open_with_flags(
        &uri,
        rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY | rusqlite::OpenFlags::SQLITE_OPEN_URI,
    )
    .unwrap();
    let n: i64 = c
        .query_row("SELECT COUNT(*) FROM feeds", [], |r| r.get(0))
        .unwrap();
    assert_eq!(n, 1);
}

fn ledger_with_one_feed(p: &Path) {
    let mut s = SqliteStore::open(p).unwrap();
    s.record_intent(&intent(1, 236, 300.0, 1)).unwrap();
}

#[test]
fn a_read_only_ledger_is_refused_at_open_with_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    if !running_as_root() {
        let p = dir.path().join("ledger.db");
        ledger_with_one_feed(&p);
        let mut perm = std::fs::metadata(&p).unwrap().permissions();
        perm.set_readonly(true);
        std::fs::set_permissions(&p, perm).unwrap();
        eprintln!("read-only by permission bits");
        assert_read_only_refused(&p);
        return;
    }
    // Permission bits do not bind root: a tmpfs remounted read-only, else an immutable file.
    let mnt = dir.path().join("mnt");
    std::fs::create_dir(&mnt).unwrap();
    match Tmpfs::mount(&mnt, "4m") {
        Ok(fs) => {
            let p = mnt.join("ledger.db");
            ledger_with_one_feed(&p);
            // A mount with files open for writing cannot be remounted read-only, so the
            // ledger is closed first (the daemon meets this case at start-up).
            fs.remount_ro().expect("remount read-only");
            eprintln!("read-only by a read-only tmpfs mount");
            assert_read_only_refused(&p);
        }
        Err(e) => {
            let p = dir.path().join("ledger.db");
            ledger_with_one_feed(&p);
            assert!(
                chattr("+i", &p),
                "root, but neither mount ({e}) nor chattr +i works"
            );
            eprintln!("read-only by chattr +i (cannot mount: {e})");
            let r = std::panic::catch_unwind(|| assert_read_only_refused(&p));
            chattr("-i", &p);
            if let Err(panic) = r {
                std::panic::resume_unwind(panic);
            }
        }
    }
}

/// A new ledger in a directory the station cannot write is refused as read-only, naming
/// the ledger, not as SQLite's bare "unable to open database file" with a guess at a
/// missing directory (what a state directory owned by another user gave before).
#[test]
fn a_new_ledger_in_a_directory_it_cannot_write_is_refused_as_read_only() {
    let dir = tempfile::tempdir().unwrap();
    let sub = dir.path().join("state");
    std::fs::create_dir(&sub).unwrap();
    let check = |p: &Path| {
        let e = SqliteStore::open(p).unwrap_err();
        assert!(matches!(e, LedgerError::ReadOnly { .. }), "{e:?}");
        assert!(e.to_string().contains("state/ledger.db"), "{e}");
        assert!(!p.exists(), "nothing was made");
    };
    if !running_as_root() {
        let mut perm = std::fs::metadata(&sub).unwrap().permissions();
        perm.set_readonly(true);
        std::fs::set_permissions(&sub, perm).unwrap();
        eprintln!("read-only by permission bits");
        check(&sub.join("ledger.db"));
        return;
    }
    // Permission bits do not bind root: a read-only tmpfs, else an immutable directory.
    match Tmpfs::mount(&sub, "4m") {
        Ok(fs) => {
            fs.remount_ro().expect("remount read-only");
            eprintln!("read-only by a read-only tmpfs mount");
            check(&sub.join("ledger.db"));
        }
        Err(e) => {
            assert!(
                chattr("+i", &sub),
                "root, but neither mount ({e}) nor chattr +i works"
            );
            eprintln!("read-only by chattr +i (cannot mount: {e})");
            let r = std::panic::catch_unwind(|| check(&sub.join("ledger.db")));
            chattr("-i", &sub);
            if let Err(panic) = r {
                std::panic::resume_unwind(panic);
            }
        }
    }
}

#[test]
fn a_missing_directory_is_created_and_an_unusable_path_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("a/b/c/ledger.db");
    SqliteStore::open(&p).unwrap();
    assert!(p.exists());
    // A directory where the file should be.
    let e = SqliteStore::open(dir.path()).unwrap_err();
    assert!(
        e.to_string().contains(&dir.path().display().to_string()),
        "{e}"
    );
    // A file where the directory should be.
    let f = dir.path().join("plain");
    std::fs::write(&f, b"x").unwrap();
    let e = SqliteStore::open(&f.join("ledger.db")).unwrap_err();
    assert!(matches!(e, LedgerError::Io { .. }), "{e:?}");
}

#[test]
fn outcomes_are_stored_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = SqliteStore::open(&db(&dir)).unwrap();
    for (id, o) in [
        (1, FeedOutcome::Completed),
        (2, FeedOutcome::Aborted),
        (3, FeedOutcome::Interrupted),
    ] {
        s.record_intent(&intent(id, 236, 100.0, 0)).unwrap();
        let mut r = result(id, 50.0, None, 1);
        r.outcome = o;
        s.record_result(&r).unwrap();
    }
    let o: Vec<_> = s
        .feeds(&FeedFilter::default())
        .unwrap()
        .into_iter()
        .map(|r| r.outcome.unwrap())
        .collect();
    assert_eq!(o, ["completed", "aborted", "interrupted"]);
}

#[test]
fn startup_runs_the_sequence_and_unavailable_gives_failing_stand_ins() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config();
    cfg.path = db(&dir);
    let t = at("2026-03-10T07:00");
    {
        let mut s = SqliteStore::open(&cfg.path).unwrap();
        s.record_intent(&intent(5, 236, 380.0, t)).unwrap();
    }
    let st = ledger::startup::start(&cfg, t + 10_000, |i| i.predicted_g * 0.5).unwrap();
    assert_eq!(st.recovered.len(), 1);
    assert_eq!(st.recovered[0].estimated_g, 190.0);
    assert_eq!(st.next_feed_id, 6);
    assert_eq!(st.policy.status(236, t + 10_000).unwrap().fed_g, 190.0);
    assert_eq!(st.store.roster().unwrap().len(), 2);
    assert_eq!(st.store.saved_config().unwrap().unwrap(), cfg);
    drop(st);

    let garbage = dir.path().join("garbage.db");
    write_garbage(&garbage, 0, 4096);
    cfg.path = garbage;
    let e = ledger::startup::start(&cfg, t, |i| i.predicted_g).unwrap_err();
    let (mut store, mut policy) = ledger::startup::unavailable(&cfg, &e, t).unwrap();
    let err = store.record_intent(&intent(1, 236, 300.0, t)).unwrap_err();
    assert!(
        err.0.contains("garbage.db") && err.0.contains("corrupt"),
        "{}",
        err.0
    );
    // The policy still answers (the program will not feed: the intent cannot be recorded).
    assert!(matches!(
        policy.decide(236, 300.0, t),
        MealDecision::Feed { .. }
    ));
}

#[test]
fn roster_mismatches_name_both_sides() {
    let cfg = config();
    assert!(
        cfg.roster_mismatches([(236, "ewe-236", "Ewe"), (300, "lamb-300", "Lamb")])
            .is_empty()
    );
    let m = cfg.roster_mismatches([(236, "ewe-236", "Ram"), (477, "ram-477", "Ram")]);
    assert_eq!(m.len(), 3, "{m:?}");
    assert!(m[0].contains("ledger.animal[0].profile"));
    assert!(m[1].contains("300 is not on the program's roster"));
    assert!(m[2].contains("tag 477"));
    // The same tag under another name: both entries named.
    let m = cfg.roster_mismatches([(236, "lamb-300", "Ewe"), (300, "lamb-300", "Lamb")]);
    assert_eq!(m.len(), 1, "{m:?}");
    assert!(
        m[0].starts_with("ledger.animal[0].name: \"ewe-236\" for tag 236, but animal[0]")
            && m[0].contains("names it \"lamb-300\""),
        "{m:?}"
    );
}

/// The running policy and one loaded from the ledger agree on the clock guard when a feed
/// ended a year ahead (the clock stepped forward while it held) and the clock was then put
/// right: the program tells the running policy of every stamp (`saw_feed_time`), and the
/// loaded one reads the newest intent or end. The running one knew only the intent and fed
/// on, where a restart refused (found by review).
#[test]
fn the_running_guard_agrees_with_the_loaded_one_after_a_step_during_a_feed() {
    const YEAR_MS: i64 = 365 * 86_400_000;
    let dir = tempfile::tempdir().unwrap();
    let cfg = config();
    let rules = cfg.rules().unwrap();
    let mut s = SqliteStore::open(&dir.path().join("ledger.db")).unwrap();
    s.seed_roster(&cfg.animals, 0).unwrap();
    let mut live = DailyAllowancePolicy::new(rules.clone(), s.roster().unwrap(), vec![]);
    let t = at("2026-12-24T07:00");
    let end = t + 1500 + YEAR_MS;
    // What the program does: the intent's time when it is decided, the end's when it closes,
    // and the meal charged at the intent.
    s.record_intent(&intent(1, 236, 300.0, t)).unwrap();
    live.saw_feed_time(t);
    s.record_result(&result(1, 300.0, Some(300.0), end))
        .unwrap();
    live.saw_feed_time(end);
    live.record_fed(236, 300.0, t);
    let now = t + 60_000;
    let loaded = DailyAllowancePolicy::load(&mut s, rules, now).unwrap();
    let refused = |p: &DailyAllowancePolicy| p.wall_clock_problem(now);
    assert!(refused(&loaded).is_some());
    assert_eq!(refused(&live), refused(&loaded));
    assert!(matches!(
        live.decide(236, 300.0, now),
        MealDecision::Refuse { .. }
    ));
    // Once the clock passes the end, both feed.
    assert_eq!(live.wall_clock_problem(end), None);
}

/// A restart within the feed's planned hold (a crash, then the service's 2 s restart)
/// closes the interrupted feed at the restart, not at the planned end still ahead: the
/// ledger's newest time would otherwise be ahead of the clock, and the policy loaded from
/// it raised `ClockBehindLedger` until the clock passed it. A clock behind the intent keeps
/// the end at the intent at the earliest.
#[test]
fn a_feed_recovered_within_its_hold_ends_at_the_restart() {
    let dir = tempfile::tempdir().unwrap();
    let p = db(&dir);
    let cfg = config();
    let rules = cfg.rules().unwrap();
    let t = at("2026-03-10T07:00");
    let mut s = SqliteStore::open(&p).unwrap();
    s.seed_roster(&cfg.animals, 0).unwrap();
    let mut long = intent(1, 236, 250.0, t);
    long.hold_ms = 10_000.0;
    s.record_intent(&long).unwrap();
    let now = t + 2_500;
    s.recover_open_feeds(|i| i.predicted_g, now).unwrap();
    let rows = s.feeds(&FeedFilter::default()).unwrap();
    assert_eq!(rows[0].closed_wall_ms, Some(now));
    let policy = DailyAllowancePolicy::load(&mut s, rules, now).unwrap();
    assert_eq!(policy.wall_clock_problem(now), None);
    // The clock behind the intent at the restart: the end is not put before it.
    long.feed_id = 2;
    long.wall_ms = t + 60_000;
    s.record_intent(&long).unwrap();
    s.recover_open_feeds(|i| i.predicted_g, t + 30_000).unwrap();
    let rows = s.feeds(&FeedFilter::default()).unwrap();
    assert_eq!(rows[1].closed_wall_ms, Some(t + 60_000));
}

/// A ledger of schema version 3 (before the estimate's basis was kept) with one closed
/// feed: 300 g estimated, written as that version's program wrote it.
fn version_3_ledger(p: &Path) {
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    let c = rusqlite::Connection::open(p).unwrap();
    c.pragma_update(None, "journal_mode", "WAL").unwrap();
    for (i, sql) in ledger::store::MIGRATIONS[..3].iter().enumerate() {
        c.execute_batch(sql).unwrap();
        c.pragma_update(None, "user_version", i as i64 + 1).unwrap();
    }
    c.execute(
        "INSERT INTO feeds (feed_id, tag, animal, profile, pellet_class, baffle_mm, target_g,
            predicted_g, hold_ms, intent_wall_ms, outcome, actual_hold_ms, estimated_g,
            measured_g, closed_wall_ms)
         VALUES (1, 236, 'ewe-236', 'Ewe', 'B', 28, 300, 300, 498, 1000, 'interrupted',
            18570.9, 3259.5, NULL, 20000)",
        [],
    )
    .unwrap();
}

/// Schema version 4 adds each feed's estimate basis and unread time. A version-3 file is
/// read as it is by a report (no migration: the columns read NULL) and migrated by the
/// daemon's `open`; either way its old rows have no basis, not one guessed from their
/// outcome, and a feed recorded after the migration keeps its own.
#[test]
fn a_version_3_ledger_migrates_and_its_old_feeds_have_no_basis() {
    use plc::ledger::EstimateBasis;
    let dir = tempfile::tempdir().unwrap();
    let p = db(&dir);
    version_3_ledger(&p);
    let ro = SqliteStore::open_read_only(&p).unwrap();
    assert_eq!(ro.schema_version().unwrap(), 3);
    let rows = ro.feeds(&FeedFilter::default()).unwrap();
    assert_eq!(rows.len(), 1);
    assert_eq!((rows[0].estimate_basis, rows[0].unread_ms), (None, None));
    drop(ro);

    let mut s = SqliteStore::open(&p).unwrap();
    assert_eq!(s.schema_version().unwrap(), SCHEMA_VERSION);
    assert_eq!(SCHEMA_VERSION, 6);
    let t = 100_000;
    s.record_intent(&intent(2, 236, 300.0, t)).unwrap();
    s.record_result(&plc::ledger::FeedResult {
        outcome: FeedOutcome::Interrupted,
        basis: Some(EstimateBasis::UpperBound),
        unread_ms: Some(18_415.0),
        ..result(2, 3259.5, None, t + 20_000)
    })
    .unwrap();
    let rows = s.feeds(&FeedFilter::default()).unwrap();
    assert_eq!((rows[0].estimate_basis, rows[0].unread_ms), (None, None));
    assert_eq!(rows[0].estimated_g, Some(3259.5));
    assert_eq!(rows[1].estimate_basis, Some(EstimateBasis::UpperBound));
    assert_eq!(rows[1].unread_ms, Some(18_415.0));
    // Its result reads back whole: a retry of the same record is done, another refused.
    let back = rows[1].result().unwrap();
    s.record_result(&back).unwrap();
    let e = s
        .record_result(&plc::ledger::FeedResult {
            basis: Some(EstimateBasis::Positions),
            ..back
        })
        .unwrap_err();
    assert!(e.0.contains("already has a result"), "{}", e.0);
    // The column takes only the basis names.
    let c = rusqlite::Connection::open(&p).unwrap();
    let bad = c.execute(
        "UPDATE feeds SET estimate_basis = 'guessed' WHERE feed_id = 1",
        [],
    );
    assert!(bad.is_err(), "{bad:?}");
}

/// A feed a crash left open is recorded by the next start at the plan's mass: its basis is
/// `planned`, its unread time not known, and its `feed_ended` event says so too.
#[test]
fn a_recovered_feed_is_estimated_from_the_plan() {
    use plc::ledger::EstimateBasis;
    let dir = tempfile::tempdir().unwrap();
    let mut s = SqliteStore::open(&db(&dir)).unwrap();
    let t = at("2026-03-10T07:00");
    s.record_intent(&intent(1, 236, 450.0, t)).unwrap();
    s.recover_open_feeds(|i| i.predicted_g, t + 60_000).unwrap();
    let rows = s.feeds(&FeedFilter::default()).unwrap();
    assert_eq!(rows[0].estimate_basis, Some(EstimateBasis::Planned));
    assert_eq!(rows[0].unread_ms, None);
    assert_eq!(rows[0].counted_basis(), Some(EstimateBasis::Planned));
    let evs = s.events().unwrap();
    assert_eq!(evs[0].body["basis"], "planned", "{:?}", evs[0].body);
}
