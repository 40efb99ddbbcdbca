//! Clock corrections end to end on real SQLite files (`feedstation ledger future / retime /
//! undo / corrections`): a ledger whose last feeds were recorded a year ahead (a clock that
//! jumped forward and was corrected) feeds nothing; moved back, the station feeds again and
//! the moved feeds still count in the day's intake; the recorded times and the correction
//! are kept; a shift that would reorder feeds is refused; a file of schema version 1
//! migrates; nothing is written while another process (the daemon) has the ledger open.

mod common;

use clap::Parser;
use common::{at, config, intent, new_ledger, result};
use ledger::cli::{LedgerArgs, ReportArgs, run_ledger_to, run_to};
use ledger::retime::RetimeError;
use ledger::store::FeedFilter;
use ledger::{LedgerError, SqliteStore};
use plc::ledger::FeedStore;
use plc::rations::{MealDecision, RationPolicy};
use std::path::{Path, PathBuf};

/// Held while this binary spawns a process, and by a test that drops a lock and takes it
/// again: a `flock` belongs to the open file, and a child shares every descriptor from its
/// fork until its exec closes them (`O_CLOEXEC`), so a lock dropped in that window stays
/// held by the child for a moment and the next take is refused (CI, stop 53: the retime
/// test's tool refused by its own dropped lock while the writer test was spawning).
/// `Command::spawn` returns after the exec, so outside this lock no child shares a lock.
static FORKS: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn no_forks() -> std::sync::MutexGuard<'static, ()> {
    FORKS
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[derive(Debug, Parser)]
struct Tool {
    #[command(flatten)]
    ledger: LedgerArgs,
}

#[derive(Debug, Parser)]
struct Report {
    #[command(flatten)]
    report: ReportArgs,
}

/// `feedstation ledger ARGS` with the clock at `now`.
fn tool(db: &Path, now: i64, args: &[&str]) -> Result<String, LedgerError> {
    let mut argv = vec!["ledger"];
    argv.extend_from_slice(args);
    let cli = Tool::try_parse_from(argv).map_err(|e| LedgerError::Report(e.to_string()))?;
    let mut out = Vec::new();
    run_ledger_to(cli.ledger, db, now, &mut out)?;
    Ok(String::from_utf8(out).unwrap())
}

/// `feedstation ledger retime --from FROM --shift SHIFT --apply` with the clock at `now`.
fn retime_apply(db: &Path, now: i64, from: &str, shift: &str) -> Result<String, LedgerError> {
    tool(
        db,
        now,
        &[
            "retime", "--from", from, "--shift", shift, "--apply", "--reason", "test",
        ],
    )
}

const YEAR_MS: i64 = 365 * 86_400_000;

/// The real day is 2026-12-24 (Asia/Shanghai). Ewe 236 (1000 g a day: morning 400 g,
/// evening 350 g, night 250 g) was fed 300 g at 06:30. At 07:00 the clock jumped a year
/// ahead: her 350 g evening meal at 17:30 and the lamb's 200 g at 17:40 were recorded on
/// 2027-12-24. NTP corrected the clock at 18:00.
fn jumped_ledger() -> (tempfile::TempDir, PathBuf) {
    let (dir, p, mut s) = new_ledger(at("2026-12-01T00:00"));
    let feeds = [
        (1, 236, at("2026-12-24T06:30"), 300.0),
        (2, 236, at("2027-12-24T17:30"), 350.0),
        (3, 300, at("2027-12-24T17:40"), 200.0),
    ];
    for (id, tag, t, g) in feeds {
        s.record_intent(&intent(id, tag, g, t)).unwrap();
        s.record_result(&result(id, g, Some(g), t + 1500)).unwrap();
    }
    (dir, p)
}

fn rows(p: &Path) -> Vec<ledger::FeedRow> {
    SqliteStore::open_read_only(p)
        .unwrap()
        .feeds(&FeedFilter::default())
        .unwrap()
}

/// Records the station's `wall_clock_stepped` event: the clock read `wall_ms` just after a
/// step of `by_ms`.
fn record_step(s: &mut SqliteStore, wall_ms: i64, by_ms: i64) {
    s.record_event(&plc::events::Event {
        t_ms: 0.0,
        wall_ms,
        kind: plc::events::EventKind::WallClockStepped {
            by_ms,
            from_wall_ms: wall_ms - by_ms,
        },
    })
    .unwrap();
}

fn retime_error(e: LedgerError) -> RetimeError {
    match e {
        LedgerError::Retime { refused, .. } => *refused,
        other => panic!("expected a refused correction, got {other}"),
    }
}

/// The scenario of the brief: before the correction the restarted station refuses every
/// feed (the refusal names the tool); `future` lists the two feeds; the dry run changes
/// nothing; after `retime --apply` the newest feed is in the past, the policy feeds again,
/// and the day's intake still counts the moved evening meal (the evening is used, the night
/// meal is given, no double meal).
#[test]
fn a_forward_jump_moved_back_feeds_again_and_still_counts_the_moved_feeds() {
    let (_d, p) = jumped_ledger();
    let mut cfg = config();
    cfg.path = p.clone();
    let now = at("2026-12-24T18:05");

    let mut st = ledger::startup::start(&cfg, now, |i| i.predicted_g).unwrap();
    let why = st
        .policy
        .wall_clock_problem(now)
        .expect("clock behind the ledger");
    assert!(why.contains("`feedstation ledger future`"), "{why}");
    assert!(matches!(
        st.policy.decide(236, 300.0, now),
        MealDecision::Refuse { .. }
    ));
    drop(st);

    let future = tool(&p, now, &["future"]).unwrap();
    assert!(
        future.contains("2 feeds are dated after the clock")
            && future.contains("#2 ")
            && future.contains("#3 ")
            && future.contains("(the last feed before them)")
            && future.contains("--from \"2027-12-24 17:30:00 +08:00\""),
        "{future}"
    );

    let args = [
        "retime",
        "--from",
        "2027-12-24T17:00",
        "--shift",
        "-365d",
        "--by",
        "tech-anna",
        "--reason",
        "RTC fault, NTP stepped back a year",
    ];
    let dry = tool(&p, now, &args).unwrap();
    assert!(
        dry.contains("correction: feeds 2 to 3 (2), moved by -365d")
            && dry.contains("2027-12-24 17:30:00 +08:00 -> 2026-12-24 17:30:00 +08:00")
            && dry.contains("dry run: nothing was changed"),
        "{dry}"
    );
    assert_eq!(
        rows(&p)[1].intent_wall_ms,
        at("2027-12-24T17:30"),
        "dry run wrote"
    );

    let applied = tool(&p, now, &[&args[..], &["--apply"]].concat()).unwrap();
    assert!(
        applied.contains("recorded as correction 1 by tech-anna: 2 feeds moved by -365d"),
        "{applied}"
    );

    let store = SqliteStore::open_read_only(&p).unwrap();
    assert_eq!(
        store.newest_feed_ms().unwrap(),
        Some(at("2026-12-24T17:40") + 1500)
    );
    drop(store);
    let mut st = ledger::startup::start(&cfg, now, |i| i.predicted_g).unwrap();
    assert_eq!(st.policy.wall_clock_problem(now), None);
    match st.policy.decide(236, 300.0, at("2026-12-24T18:10")) {
        MealDecision::Refuse { reason } => {
            assert!(
                reason.contains("meal 'evening' used: fed 350 g"),
                "{reason}"
            )
        }
        d => panic!("the evening meal was fed twice: {d:?}"),
    }
    let night = st.policy.decide(236, 300.0, at("2026-12-24T22:10"));
    assert!(
        matches!(night, MealDecision::Feed { grams, .. } if grams == 250.0),
        "{night:?}"
    );
    drop(st);

    // The intake report counts the moved feeds on the real day.
    let cli = Report::try_parse_from([
        "report",
        "intake",
        "--from",
        "2026-12-24",
        "--to",
        "2026-12-24",
        "--tag",
        "236",
        "--json",
    ])
    .unwrap();
    let mut out = Vec::new();
    run_to(cli.report, &p, &mut out, &mut Vec::new()).unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert_eq!(v[0]["fed_g"], 650.0, "{v}");
}

/// The times the station recorded are kept beside the corrected ones, the correction is
/// recorded (who, when, shift, feeds), `report feeds` marks the moved feeds, and `undo`
/// puts them back (as a second correction) and cannot be repeated.
#[test]
fn the_recorded_times_and_the_correction_are_kept_and_can_be_undone() {
    let (_d, p) = jumped_ledger();
    let now = at("2026-12-24T18:05");
    let applied = tool(
        &p,
        now,
        &[
            "retime",
            "--from",
            "2027-12-24 17:30:00 +08:00",
            "--first-at",
            "2026-12-24T17:30",
            "--by",
            "tech-anna",
            "--apply",
            "--reason",
            "test",
        ],
    )
    .unwrap();
    assert!(
        applied.contains("undo: `feedstation ledger undo 1 --apply --reason <WHY>`"),
        "{applied}"
    );
    let r = rows(&p);
    assert_eq!(
        (r[0].intent_wall_ms, r[0].recorded_intent_wall_ms),
        (at("2026-12-24T06:30"), None)
    );
    for (row, t) in r[1..].iter().zip(["17:30", "17:40"]) {
        let recorded = at(&format!("2027-12-24T{t}"));
        assert_eq!(row.intent_wall_ms, recorded - YEAR_MS);
        assert_eq!(row.recorded_intent_wall_ms, Some(recorded));
        assert_eq!(row.closed_wall_ms, Some(recorded - YEAR_MS + 1500));
        assert_eq!(row.recorded_closed_wall_ms, Some(recorded + 1500));
    }
    let store = SqliteStore::open_read_only(&p).unwrap();
    let cs = store.corrections().unwrap();
    assert_eq!(cs.len(), 1);
    let c = &cs[0];
    assert_eq!(
        (
            c.operator.as_str(),
            c.applied_wall_ms,
            c.shift_ms,
            c.first_feed_id,
            c.last_feed_id,
            c.feeds
        ),
        ("tech-anna", now, -YEAR_MS, 2, 3, 2)
    );
    assert_eq!(store.retimed_by(1).unwrap().len(), 2);
    drop(store);
    let cli = Report::try_parse_from(["report", "feeds"]).unwrap();
    let mut out = Vec::new();
    run_to(cli.report, &p, &mut out, &mut Vec::new()).unwrap();
    let text = String::from_utf8(out).unwrap();
    assert!(
        text.contains(
            "(moved by a clock correction; start recorded at 2027-12-24 17:30:00 +08:00, \
             end recorded at 2027-12-24 17:30:01.500 +08:00)"
        ),
        "{text}"
    );

    let listed = tool(&p, now, &["corrections"]).unwrap();
    assert!(
        listed.contains("correction 1 at 2026-12-24 18:05:00 +08:00 by tech-anna: feeds 2 to 3 (2) moved by -365d"),
        "{listed}"
    );
    let undone = tool(
        &p,
        now,
        &[
            "undo", "1", "--by", "tech-ben", "--apply", "--reason", "test",
        ],
    )
    .unwrap();
    assert!(undone.contains("recorded as correction 2"), "{undone}");
    // An undo cannot be undone: no command to undo it is offered.
    assert!(!undone.contains("ledger undo 2"), "{undone}");
    let r = rows(&p);
    assert_eq!(r[1].intent_wall_ms, at("2027-12-24T17:30"));
    assert_eq!(r[1].recorded_intent_wall_ms, None);
    let cs = SqliteStore::open_read_only(&p)
        .unwrap()
        .corrections()
        .unwrap();
    assert_eq!((cs[0].undone_by, cs[1].undoes), (Some(2), Some(1)));
    let e = retime_error(tool(&p, now, &["undo", "1", "--apply", "--reason", "test"]).unwrap_err());
    assert_eq!(e, RetimeError::AlreadyUndone { id: 1, by: 2 });
    // With --json, standard output is the JSON alone.
    let v: serde_json::Value =
        serde_json::from_str(&tool(&p, now, &["corrections", "--json"]).unwrap()).unwrap();
    assert_eq!(v.as_array().map(Vec::len), Some(2), "{v}");
    assert_eq!(v[1]["undoes"], 1, "{v}");
}

/// Refused, with nothing written: a shift that would put the moved feeds before the feed
/// before them (the message names both feeds, the times and the largest shift that keeps
/// the order), one too small to bring them behind the clock, a forward one, and an undo that
/// would put old feeds after one recorded since.
#[test]
fn a_shift_that_would_reorder_feeds_is_refused_with_the_feeds_and_times() {
    let (_d, p) = jumped_ledger();
    let now = at("2026-12-24T18:05");
    let run = |shift: &str| retime_apply(&p, now, "2027-12-24T00:00", shift);
    let e = run("-365d 11h").unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains(&format!("ledger {}: shift -365d 11h would put the intent of feed 2 at 2026-12-24 06:30:00 +08:00, before feed 1 (recorded before it, which ended at 2026-12-24 06:30:01.500 +08:00): feeds would be reordered; the largest shift back that keeps the order is -365d 10h 59m 58s 500ms; nothing was changed", p.display())),
        "{text}"
    );
    let e = retime_error(run("-364d").unwrap_err());
    assert!(
        matches!(e, RetimeError::StillAhead { feed_id: 3, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("or further back"), "{e}");
    let e = retime_error(run("+1d").unwrap_err());
    assert!(matches!(e, RetimeError::NotBack { .. }), "{e}");
    assert!(
        rows(&p).iter().all(|r| r.recorded_intent_wall_ms.is_none())
            && rows(&p)[1].intent_wall_ms == at("2027-12-24T17:30"),
        "a refused correction wrote"
    );

    // Corrected, then the station fed again at 18:10: undoing the correction would put the
    // year-ahead feeds before feed 4 by id but after it in time.
    run("-365d").unwrap();
    {
        let mut s = SqliteStore::open(&p).unwrap();
        s.record_intent(&intent(4, 236, 250.0, at("2026-12-24T22:10")))
            .unwrap();
    }
    let e = retime_error(tool(&p, now, &["undo", "1", "--apply", "--reason", "test"]).unwrap_err());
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
    assert!(e.to_string().contains("feeds would be reordered"), "{e}");
}

/// The schema as the previous program wrote it (version 1), frozen here so this test keeps
/// checking the migration from what stations have on disk.
const SCHEMA_V1: &str = "CREATE TABLE feeds (
    feed_id INTEGER PRIMARY KEY, tag INTEGER NOT NULL, animal TEXT NOT NULL,
    profile TEXT NOT NULL, pellet_class TEXT NOT NULL, baffle_mm REAL NOT NULL,
    target_g REAL NOT NULL, predicted_g REAL NOT NULL, hold_ms REAL NOT NULL,
    intent_wall_ms INTEGER NOT NULL,
    outcome TEXT CHECK (outcome IN ('completed', 'aborted', 'interrupted')),
    actual_hold_ms REAL, estimated_g REAL, measured_g REAL, closed_wall_ms INTEGER,
    recovered INTEGER NOT NULL DEFAULT 0);
 CREATE INDEX feeds_by_tag_time ON feeds (tag, intent_wall_ms);
 CREATE INDEX feeds_open ON feeds (feed_id) WHERE outcome IS NULL;
 CREATE TABLE events (id INTEGER PRIMARY KEY AUTOINCREMENT, wall_ms INTEGER NOT NULL,
    t_ms REAL NOT NULL, kind TEXT NOT NULL, body TEXT NOT NULL);
 CREATE INDEX events_by_time ON events (wall_ms);
 CREATE TABLE alarms (id INTEGER PRIMARY KEY AUTOINCREMENT, wall_ms INTEGER NOT NULL,
    alarm TEXT NOT NULL, action TEXT NOT NULL CHECK (action IN ('raised', 'cleared')),
    detail TEXT NOT NULL);
 CREATE TABLE animals (tag INTEGER PRIMARY KEY, name TEXT NOT NULL, class TEXT NOT NULL,
    stage TEXT NOT NULL, body_weight_kg REAL NOT NULL, profile TEXT NOT NULL,
    daily_allowance_g REAL, since_wall_ms INTEGER NOT NULL, updated_wall_ms INTEGER NOT NULL);
 CREATE TABLE settings (key TEXT PRIMARY KEY, value TEXT NOT NULL);
 PRAGMA user_version = 1;";

fn v1_ledger(p: &Path) {
    let c = rusqlite::Connection::open(p).unwrap();
    c.pragma_update(None, "journal_mode", "WAL").unwrap();
    c.execute_batch(SCHEMA_V1).unwrap();
    for (id, t) in [(1, "2026-12-24T06:30"), (2, "2027-12-24T17:30")] {
        c.execute(
            "INSERT INTO feeds (feed_id, tag, animal, profile, pellet_class, baffle_mm,
                target_g, predicted_g, hold_ms, intent_wall_ms, outcome, actual_hold_ms,
                estimated_g, measured_g, closed_wall_ms)
             VALUES (?1, 236, 'ewe-236', 'Ewe', 'B', 28, 300, 300, 498, ?2, 'completed', 498,
                300, 301, ?3)",
            rusqlite::params![id, at(t), at(t) + 1500],
        )
        .unwrap();
    }
}

/// A version-1 file opened by the daemon's `open` or by `retime --apply` is migrated to
/// the current version: its feeds are all there, never moved, and can be corrected.
#[test]
fn a_file_of_the_old_schema_migrates_and_can_be_corrected() {
    let dir = tempfile::tempdir().unwrap();
    for by_tool in [false, true] {
        let p = dir.path().join(format!("v1-{by_tool}.db"));
        v1_ledger(&p);
        let now = at("2026-12-24T18:05");
        if by_tool {
            retime_apply(&p, now, "2027-12-24T00:00", "-365d").unwrap();
        } else {
            let s = SqliteStore::open(&p).unwrap();
            assert_eq!(s.schema_version().unwrap(), ledger::store::SCHEMA_VERSION);
            assert_eq!(ledger::store::SCHEMA_VERSION, 6);
        }
        let r = rows(&p);
        assert_eq!(r.len(), 2);
        assert_eq!(r[0].measured_g, Some(301.0));
        assert_eq!(r[0].recorded_intent_wall_ms, None);
        if by_tool {
            assert_eq!(r[1].intent_wall_ms, at("2026-12-24T17:30"));
            assert_eq!(r[1].recorded_intent_wall_ms, Some(at("2027-12-24T17:30")));
        } else {
            assert_eq!(r[1].intent_wall_ms, at("2027-12-24T17:30"));
            assert!(
                SqliteStore::open_read_only(&p)
                    .unwrap()
                    .corrections()
                    .unwrap()
                    .is_empty()
            );
        }
    }
}

/// While the daemon holds the ledger (its writer's connection stays open as long as it
/// runs) `--apply` is refused and nothing is written; the dry run and `future` read beside
/// it. While the tool holds the ledger, a daemon starting cannot open it (it would start
/// with the ledger unavailable and feed nothing) instead of writing beside the correction.
#[test]
fn apply_is_refused_while_the_daemon_holds_the_ledger() {
    let (_d, p) = jumped_ledger();
    let now = at("2026-12-24T18:05");
    let args = ["retime", "--from", "2027-12-24T00:00", "--shift", "-365d"];
    let daemon = SqliteStore::open(&p).unwrap();
    let e = tool(
        &p,
        now,
        &[&args[..], &["--apply", "--reason", "test"]].concat(),
    )
    .unwrap_err();
    assert!(matches!(e, LedgerError::InUse { .. }), "{e}");
    assert!(
        e.to_string().contains("in use by another process")
            && e.to_string().contains("nothing was changed"),
        "{e}"
    );
    let dry = tool(&p, now, &args).unwrap();
    assert!(dry.contains("dry run"), "{dry}");
    assert!(tool(&p, now, &["future"]).unwrap().contains("2 feeds"));
    drop(daemon);
    assert_eq!(
        rows(&p)[1].recorded_intent_wall_ms,
        None,
        "written beside the daemon"
    );

    let held = SqliteStore::open_exclusive(&p).unwrap();
    let mut cfg = config();
    cfg.path = p.clone();
    assert!(ledger::startup::start(&cfg, now, |i| i.predicted_g).is_err());
    assert!(
        SqliteStore::open_read_only(&p)
            .and_then(|s| s.feed_times())
            .is_err()
    );
    drop(held);
    tool(
        &p,
        now,
        &[&args[..], &["--apply", "--reason", "test"]].concat(),
    )
    .unwrap();
}

/// A station that holds the ledger's lock file (`<ledger>.lock`, taken by `feedstation run`
/// before it opens the ledger) refuses `--apply` at once, naming its pid and the lock, even
/// where it has no SQLite connection open (between its lock and its open, or by another name
/// of the file: a symbolic link), and nothing is written; the dry run still reads. Before, the
/// tool saw only SQLite's locks: with no connection open it wrote the correction under the
/// station's feet. While a tool holds the lock, a second tool is refused the same way.
#[test]
fn apply_is_refused_while_a_station_holds_the_ledgers_lock_file() {
    use ledger::lock::{LockFile, ledger_lock_path};
    let _no_forks = no_forks();
    let (d, p) = jumped_ledger();
    let now = at("2026-12-24T18:05");
    let args = ["retime", "--from", "2027-12-24T00:00", "--shift", "-365d"];
    let link = d.path().join("link.db");
    std::os::unix::fs::symlink(&p, &link).unwrap();
    let station = LockFile::acquire(
        &ledger_lock_path(&link).unwrap(),
        "run on state directory /var/lib/feedstation",
    )
    .unwrap();
    let t0 = std::time::Instant::now();
    let e = tool(
        &p,
        now,
        &[&args[..], &["--apply", "--reason", "test"]].concat(),
    )
    .unwrap_err();
    assert!(
        t0.elapsed() < ledger::store::EXCLUSIVE_WAIT,
        "{:?}",
        t0.elapsed()
    );
    let msg = e.to_string();
    assert!(matches!(e, LedgerError::Locked { .. }), "{msg}");
    assert!(
        msg.contains("in use by another process")
            && msg.contains(&format!("pid {}", std::process::id()))
            && msg.contains("run on state directory /var/lib/feedstation")
            && msg.contains(&station.path().display().to_string())
            && msg.contains("stop the station first")
            && msg.contains("nothing was changed"),
        "{msg}"
    );
    assert!(tool(&p, now, &args).unwrap().contains("dry run"));
    assert_eq!(rows(&p)[1].recorded_intent_wall_ms, None, "written");
    drop(station);
    // The tool's own lock refuses a second tool (and a station: src/daemon.rs's tests).
    let tool_lock = ledger::cli::lock_for_writing(&p, "ledger retime --apply")
        .unwrap()
        .expect("no lock taken");
    let e = tool(
        &link,
        now,
        &[&args[..], &["--apply", "--reason", "test"]].concat(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("ledger retime --apply"), "{e}");
    // A tool is told to wait for the other tool, not to stop a station that is not running.
    assert!(
        e.to_string().contains("wait for it to end") && !e.to_string().contains("systemctl stop"),
        "{e}"
    );
    drop(tool_lock);
    tool(
        &p,
        now,
        &[&args[..], &["--apply", "--reason", "test"]].concat(),
    )
    .unwrap();
    assert!(rows(&p)[1].recorded_intent_wall_ms.is_some());
}

/// The same against a live writer in another process (the crash test's writer, which keeps
/// recording feeds): refused while it runs; once it is killed (the operating system drops
/// its lock, no stale lock file) the ledger can be held.
#[test]
fn apply_is_refused_while_another_process_writes_the_ledger() {
    use std::io::BufRead;
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("ledger.db");
    /// Kills the writer however the test ends (a failed assertion must not leave it
    /// writing forever).
    struct Writer(std::process::Child);
    impl Drop for Writer {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let spawned = {
        let _no_forks = no_forks();
        std::process::Command::new(env!("CARGO_BIN_EXE_ledger-crash-writer"))
            .arg(&p)
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    let mut child = Writer(spawned);
    let mut lines = std::io::BufReader::new(child.0.stdout.take().unwrap()).lines();
    assert_eq!(lines.next().unwrap().unwrap(), "intent 1");
    // Still writing: the tool is refused beside a live writer, not one that stopped.
    assert!(lines.nth(20).is_some(), "the writer stopped");
    let e = tool(
        &p,
        at("2026-12-24T18:05"),
        &[
            "retime",
            "--from",
            "1970-01-01T00:00:00Z",
            "--shift",
            "-1ms",
            "--apply",
            "--reason",
            "test",
        ],
    )
    .unwrap_err();
    assert!(matches!(e, LedgerError::InUse { .. }), "{e}");
    drop(child);
    let held = SqliteStore::open_exclusive(&p).unwrap();
    assert!(held.max_id().unwrap() >= 1);
}

/// The step the station recorded (its `wall_clock_stepped` event) is named by `future` with
/// the command that undoes it, and that command, run as printed, brings the feeds back. Steps
/// that cannot have dated the feeds ahead are not named: one before the last good feed, and
/// one back. (New in session 45: before, the station recorded no step and `future` could only
/// give the range of shifts that fit.)
#[test]
fn future_names_the_recorded_step_and_its_undoing_command() {
    let (_dir, p) = jumped_ledger();
    {
        let mut s = SqliteStore::open(&p).unwrap();
        record_step(&mut s, at("2026-12-24T05:00"), 4_000); // before feed 1: not this one
        record_step(&mut s, at("2027-12-24T07:00"), YEAR_MS); // the jump
        record_step(&mut s, at("2026-12-24T18:00"), -YEAR_MS); // NTP's correction, back
        assert_eq!(s.clock_steps().unwrap().len(), 3);
    }
    let now = at("2026-12-24T18:05");
    let out = tool(&p, now, &["future"]).unwrap();
    assert_eq!(
        out.matches("The station saw its clock step forward")
            .count(),
        1,
        "{out}"
    );
    assert!(
        out.contains("step forward by 365d at 2027-12-24 07:00:00"),
        "{out}"
    );
    assert!(out.contains("(it read 2026-12-24 07:00:00"), "{out}");
    // Standard output is the JSON alone (a header line before it made it unparsable).
    let v: serde_json::Value =
        serde_json::from_str(&tool(&p, now, &["future", "--json"]).unwrap()).unwrap();
    assert_eq!(
        (&v["now_ms"], &v["time_zone"]),
        (&now.into(), &"Asia/Shanghai".into()),
        "{v}"
    );
    assert_eq!(v["clock_steps"].as_array().unwrap().len(), 1, "{v}");
    assert_eq!(v["clock_steps"][0]["by_ms"], YEAR_MS, "{v}");
    // The printed command, run as printed.
    let line = out
        .lines()
        .find(|l| {
            l.trim_start().starts_with("feedstation ledger retime") && l.contains("--shift \"")
        })
        .unwrap_or_else(|| panic!("no command in {out}"));
    let quoted: Vec<&str> = line.split('"').collect();
    let (from, shift) = (quoted[1], quoted[3]);
    assert_eq!(shift, "-365d", "{line}");
    tool(
        &p,
        now,
        &[
            "retime", "--from", from, "--shift", shift, "--apply", "--reason", "test", "--by",
            "test",
        ],
    )
    .unwrap();
    let r = rows(&p);
    assert_eq!(r[1].intent_wall_ms, at("2026-12-24T17:30"));
    assert_eq!(r[2].intent_wall_ms, at("2026-12-24T17:40"));
    let out = tool(&p, now, &["future"]).unwrap();
    assert!(out.contains("no feed is dated after the clock"), "{out}");
}

/// Feed `id` decided at the local time `t` and ended 1.5 s later, for [`ledger_of`].
fn done(id: u64, t: &str) -> (u64, i64, Option<i64>) {
    (id, at(t), Some(at(t) + 1500))
}

/// A ledger of ewe 236's feeds `(id, intent, end)` (300 g each).
fn ledger_of(feeds: &[(u64, i64, Option<i64>)]) -> (tempfile::TempDir, PathBuf) {
    let (dir, p, mut s) = new_ledger(at("2026-12-01T00:00"));
    for &(id, t, closed) in feeds {
        s.record_intent(&intent(id, 236, 300.0, t)).unwrap();
        if let Some(c) = closed {
            s.record_result(&result(id, 300.0, Some(300.0), c)).unwrap();
        }
    }
    (dir, p)
}

/// The `feedstation ledger retime --from "..." --shift <DURATION>` line `future` prints, as
/// the `--from` value it suggests.
fn suggested_from(out: &str) -> String {
    let line = out
        .lines()
        .find(|l| l.contains("feedstation ledger retime --from") && l.contains("<DURATION>"))
        .unwrap_or_else(|| panic!("no suggested command in {out}"));
    line.split('"').nth(1).unwrap().to_string()
}

/// Times with milliseconds are printed with them, and read back: a `--to` copied from the
/// time `future` prints for the last feed selects it (before, `17:40:00 +08:00` was printed
/// for 17:40:00.700 and the window left the feed out).
#[test]
fn a_to_copied_from_the_printed_times_includes_the_last_feed() {
    let (_d, p) = ledger_of(&[
        done(1, "2026-12-24T06:30"),
        (
            2,
            at("2027-12-24T17:30") + 700,
            Some(at("2027-12-24T17:30") + 2200),
        ),
        (
            3,
            at("2027-12-24T17:40") + 700,
            Some(at("2027-12-24T17:40") + 2200),
        ),
    ]);
    let now = at("2026-12-24T18:05");
    let out = tool(&p, now, &["future"]).unwrap();
    assert!(
        out.contains("decided 2027-12-24 17:40:00.700 +08:00"),
        "{out}"
    );
    assert!(
        out.contains("ended 2026-12-24 06:30:01.500 +08:00"),
        "{out}"
    );
    let printed = |id: &str| {
        let l = out
            .lines()
            .find(|l| l.trim_start().starts_with(id))
            .unwrap_or_else(|| panic!("no {id} in {out}"));
        l.split("decided ")
            .nth(1)
            .unwrap()
            .split("  ")
            .next()
            .unwrap()
            .to_string()
    };
    let (from, to) = (printed("#2 "), printed("#3 "));
    let dry = tool(
        &p,
        now,
        &["retime", "--from", &from, "--to", &to, "--shift", "-365d"],
    )
    .unwrap();
    assert!(
        dry.contains("correction: feeds 2 to 3 (2), moved by -365d"),
        "{dry}"
    );
    let tz = jiff::tz::TimeZone::get("Asia/Shanghai").unwrap();
    assert_eq!(
        ledger::retime::parse_time("--to", "2027-12-24 17:40:00.7 +08:00", &tz),
        Ok(at("2027-12-24T17:40") + 700)
    );
    assert_eq!(
        ledger::retime::parse_time("--to", "2027-12-24T17:40:00.700", &tz),
        Ok(at("2027-12-24T17:40") + 700)
    );
    assert_eq!(
        ledger::retime::fmt_time(at("2027-12-24T17:40"), &tz),
        "2027-12-24 17:40:00 +08:00"
    );
}

/// The ways an operator writes a time with its zone: an offset without its colon or
/// without seconds, and a zone name in brackets, which was read as a local time of the
/// ledger's zone with the name dropped (13 h off for New York against Shanghai); the
/// first two were refused.
#[test]
fn times_with_an_offset_or_a_zone_name_are_read_in_that_zone() {
    let tz = jiff::tz::TimeZone::get("Asia/Shanghai").unwrap();
    let want = at("2027-12-24T17:40");
    for text in [
        "2027-12-24 17:40:00 +08:00",
        "2027-12-24 17:40:00 +0800",
        "2027-12-24 17:40 +08:00",
        "2027-12-24 17:40 +0800",
        "2027-12-24T09:40:00Z",
        "2027-12-24T04:40[America/New_York]",
    ] {
        assert_eq!(
            ledger::retime::parse_time("--from", text, &tz),
            Ok(want),
            "{text}"
        );
    }
    assert!(ledger::retime::parse_time("--from", "2027-12-24 17:40 +8", &tz).is_err());
}

/// Only time stamps dated after the clock are moved. A `--from` a year too early (which
/// selected the right feed 1 and moved it back a year, so the day's intake missed it) is
/// refused naming feed 1, its time and the clock; a shift that would put a feed before 1970
/// (or out of the calendar) is refused instead of writing year -7966.
#[test]
fn a_feed_not_ahead_of_the_clock_or_a_result_before_1970_is_refused() {
    let (_d, p) = ledger_of(&[done(1, "2026-12-24T06:30"), done(2, "2027-12-24T17:30")]);
    let now = at("2026-12-24T18:05");
    let e = retime_apply(&p, now, "2026-12-24", "-365d").unwrap_err();
    let text = e.to_string();
    let e = retime_error(e);
    assert!(matches!(e, RetimeError::NotAhead { feed_id: 1, .. }), "{e}");
    assert!(
        text.contains("feed 1")
            && text.contains("decided at 2026-12-24 06:30:00 +08:00")
            && text.contains("not after the clock now (2026-12-24 18:05:00 +08:00)")
            && text.contains("nothing was changed"),
        "{text}"
    );
    assert_eq!(
        rows(&p)[0].intent_wall_ms,
        at("2026-12-24T06:30"),
        "refused, but wrote"
    );

    let (_d, p) = ledger_of(&[done(1, "2027-12-24T17:30")]);
    for shift in ["-3650000d", "-36500000d", "-21200d"] {
        let text = retime_apply(&p, now, "2027-12-24", shift)
            .unwrap_err()
            .to_string();
        assert!(
            text.contains("feed 1")
                && text.contains("before 1970")
                && !text.contains("ms since 1970"),
            "{shift}: {text}"
        );
    }
    assert_eq!(
        rows(&p)[0].intent_wall_ms,
        at("2027-12-24T17:30"),
        "refused, but wrote"
    );
}

/// A feed during which the clock stepped. (A) Forward: decided at 07:00 by the right clock,
/// ended a year ahead; every selection was refused and the station was stuck for a year.
/// (B) Back (NTP): decided a year ahead, ended by the right clock; `--shift -365d` moved the
/// right end a year back, before its intent. Each stamp moves only if it is ahead of the
/// clock: `future`'s suggested command, run as printed, now works in both; the result is
/// checked for order (an end before its intent is refused, naming the feed); the step
/// recorded during feed 2 is named; the partial move is undone.
#[test]
fn a_feed_that_straddles_the_clock_step_moves_only_its_stamps_ahead() {
    let now = at("2026-12-24T18:05");
    // (A)
    let (_d, p) = ledger_of(&[
        done(1, "2026-12-24T06:30"),
        (
            2,
            at("2026-12-24T07:00"),
            Some(at("2026-12-24T07:00") + 1500 + YEAR_MS),
        ),
        done(3, "2027-12-24T17:30"),
    ]);
    {
        let mut s = SqliteStore::open(&p).unwrap();
        record_step(&mut s, at("2026-12-24T07:00") + 500 + YEAR_MS, YEAR_MS);
    }
    let out = tool(&p, now, &["future"]).unwrap();
    assert!(
        out.contains("2 feeds are dated after the clock") && out.contains("#2 "),
        "{out}"
    );
    assert!(
        out.contains("step forward by 365d"),
        "the step during feed 2 not named: {out}"
    );
    let from = suggested_from(&out);
    assert_eq!(from, "2027-12-24 07:00:01.500 +08:00", "{out}");
    let e = retime_error(
        tool(&p, now, &["retime", "--from", &from, "--shift", "-365d 1h"]).unwrap_err(),
    );
    assert!(
        matches!(e, RetimeError::EndBeforeIntent { feed_id: 2, .. }),
        "{e}"
    );
    assert!(
        e.to_string().contains("feed 2") && e.to_string().contains("2026-12-24 07:00:00 +08:00"),
        "{e}"
    );
    retime_apply(&p, now, &from, "-365d").unwrap();
    let r = rows(&p);
    assert_eq!(
        (
            r[1].intent_wall_ms,
            r[1].closed_wall_ms,
            r[1].recorded_closed_wall_ms
        ),
        (
            at("2026-12-24T07:00"),
            Some(at("2026-12-24T07:00") + 1500),
            Some(at("2026-12-24T07:00") + 1500 + YEAR_MS)
        )
    );
    assert_eq!(r[2].intent_wall_ms, at("2026-12-24T17:30"));
    assert!(
        tool(&p, now, &["future"])
            .unwrap()
            .contains("no feed is dated after the clock")
    );
    tool(&p, now, &["undo", "1", "--apply", "--reason", "test"]).unwrap();
    let r = rows(&p);
    assert_eq!(
        (
            r[1].intent_wall_ms,
            r[1].closed_wall_ms,
            r[1].recorded_intent_wall_ms
        ),
        (
            at("2026-12-24T07:00"),
            Some(at("2026-12-24T07:00") + 1500 + YEAR_MS),
            None
        )
    );

    // (B)
    let (_d, p) = ledger_of(&[
        done(1, "2026-12-24T06:30"),
        (2, at("2027-12-24T17:59"), Some(at("2026-12-24T18:00"))),
    ]);
    let out = tool(&p, now, &["future"]).unwrap();
    let from = suggested_from(&out);
    assert_eq!(from, "2027-12-24 17:59:00 +08:00", "{out}");
    retime_apply(&p, now, &from, "-365d").unwrap();
    let r = rows(&p);
    assert_eq!(
        (r[1].intent_wall_ms, r[1].closed_wall_ms),
        (at("2026-12-24T17:59"), Some(at("2026-12-24T18:00"))),
        "the right end was moved"
    );
}

/// A version-1 ledger (before the corrections' migration) can be read: `future`, a dry run,
/// `corrections` and `report feeds` work on it; a refused `--apply` leaves it at version 1
/// ("nothing was changed" is true); an accepted one migrates it with the correction.
#[test]
fn a_version_1_ledger_is_read_as_is_and_a_refused_apply_does_not_migrate_it() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("v1.db");
    v1_ledger(&p);
    let version = |p: &Path| -> i64 {
        rusqlite::Connection::open(p)
            .unwrap()
            .pragma_query_value(None, "user_version", |r| r.get(0))
            .unwrap()
    };
    let now = at("2026-12-24T18:05");
    let out = tool(&p, now, &["future"]).unwrap();
    assert!(out.contains("1 feed is dated after the clock"), "{out}");
    let dry = tool(
        &p,
        now,
        &["retime", "--from", "2027-12-24", "--shift", "-365d"],
    )
    .unwrap();
    assert!(dry.contains("dry run: nothing was changed"), "{dry}");
    let listed = tool(&p, now, &["corrections"]).unwrap();
    assert!(listed.contains("no clock correction recorded"), "{listed}");
    let cli = Report::try_parse_from(["report", "feeds"]).unwrap();
    run_to(cli.report, &p, &mut Vec::new(), &mut Vec::new()).unwrap();
    assert_eq!(rows(&p)[1].recorded_intent_wall_ms, None);
    let e = retime_apply(&p, now, "2027-12-24", "-1d").unwrap_err();
    assert!(e.to_string().contains("nothing was changed"), "{e}");
    assert_eq!(version(&p), 1, "a refused --apply migrated the file");
    retime_apply(&p, now, "2027-12-24", "-365d").unwrap();
    assert_eq!(version(&p), ledger::store::SCHEMA_VERSION);
    assert_eq!(rows(&p)[1].intent_wall_ms, at("2026-12-24T17:30"));
}

/// After `--apply` the operator is told to start the station again (the tool runs with the
/// station stopped; since session 52 a daemon started while the tool held the ledger waits
/// for it and starts by itself, so `restart` would home it a second time); a shift too
/// small says plainly how far back it must go.
#[test]
fn the_messages_say_start_again_and_how_far_back() {
    let (_d, p) = jumped_ledger();
    let now = at("2026-12-24T18:05");
    let e = tool(
        &p,
        now,
        &["retime", "--from", "2027-12-24", "--shift", "-364d"],
    )
    .unwrap_err();
    let text = e.to_string();
    assert!(
        !text.contains("at least -")
            && text.contains("it needs a shift of -364d 23h 35m 1s 500ms or further back"),
        "{text}"
    );
    let out = retime_apply(&p, now, "2027-12-24", "-365d").unwrap();
    assert!(
        out.contains("systemctl start feedstation")
            && out.contains("waited for it")
            && !out.contains("systemctl restart"),
        "{out}"
    );
}

/// A correction that moved a feed then open, which the station's recovery closed since (by
/// the corrected clock), cannot be undone: putting the intent back a year ahead would put it
/// after its end. The refusal says so, naming the feed and both times, and writes nothing.
#[test]
fn an_undo_of_a_feed_closed_since_by_recovery_says_why_it_is_refused() {
    let (_d, p) = ledger_of(&[
        done(1, "2026-12-24T06:30"),
        done(2, "2027-12-24T17:30"),
        (3, at("2027-12-24T17:40"), None),
    ]);
    let now = at("2026-12-24T18:05");
    retime_apply(&p, now, "2027-12-24", "-365d").unwrap();
    let mut cfg = config();
    cfg.path = p.clone();
    drop(ledger::startup::start(&cfg, now, |i| i.predicted_g).unwrap());
    let closed = rows(&p)[2].closed_wall_ms.expect("recovery closed feed 3");
    let e = tool(&p, now, &["undo", "1", "--apply", "--reason", "test"]).unwrap_err();
    let text = e.to_string();
    assert!(
        matches!(
            retime_error(e),
            RetimeError::ClosedSince {
                id: 1,
                feed_id: 3,
                ..
            }
        ),
        "{text}"
    );
    assert!(
        text.contains("feed 3 was open when correction 1 moved it")
            && text.contains("has been closed since")
            && text.contains("back at 2027-12-24 17:40:00 +08:00, after its end")
            && text.contains("nothing was changed"),
        "{text}"
    );
    let r = rows(&p);
    assert_eq!(
        (r[2].intent_wall_ms, r[2].closed_wall_ms),
        (at("2026-12-24T17:40"), Some(closed))
    );
}

/// The clock stepped back (NTP's correction) during a feed: its intent was recorded a year
/// ahead, its end right. Three things the order check got wrong (session 45's review):
/// - such a correction could not be undone (the undo put back the feed's own recorded
///   end-before-intent, which the check took for a reordering);
/// - a shift that only narrowed that inversion was let through: `--first-at 06:45` put the
///   intent 40 min after its own end (06:05) and after the next feed (06:30);
/// - `future`'s nearest shift ignored the end that stays: -364d 23h put the intent at 07:00,
///   after the end; the nearest that fits is -364d 23h 55m, the intent at the end.
#[test]
fn a_feed_during_which_the_clock_stepped_back_is_corrected_in_order_and_undone() {
    // Corrected, then undone.
    let (_d, p) = ledger_of(&[
        done(1, "2026-12-24T06:30"),
        (2, at("2027-12-24T17:59"), Some(at("2026-12-24T18:00"))),
    ]);
    let now = at("2026-12-24T18:05");
    retime_apply(&p, now, "2027-12-24T17:59", "-365d").unwrap();
    let r = rows(&p);
    assert_eq!(r[1].intent_wall_ms, at("2026-12-24T17:59"));
    assert_eq!(r[1].closed_wall_ms, Some(at("2026-12-24T18:00")));
    // The undo's plan says why the end stays (it was not after the clock once, but that is
    // not why an undo leaves it).
    let dry = tool(&p, now, &["undo", "1"]).unwrap();
    assert!(
        dry.contains("not moved: the correction did not move it")
            && !dry.contains("not after the clock"),
        "{dry}"
    );
    tool(&p, now, &["undo", "1", "--apply", "--reason", "test"])
        .unwrap_or_else(|e| panic!("undo refused: {e}"));
    let r = rows(&p);
    assert_eq!(r[1].intent_wall_ms, at("2027-12-24T17:59"));
    assert_eq!(r[1].closed_wall_ms, Some(at("2026-12-24T18:00")));

    // A shift that leaves the intent after its end and after the next feed: refused.
    let (_d, p) = ledger_of(&[
        done(1, "2026-12-24T05:00"),
        (2, at("2027-12-24T06:00"), Some(at("2026-12-24T06:05"))),
        done(3, "2026-12-24T06:30"),
    ]);
    let now = at("2026-12-24T07:00");
    let before = rows(&p);
    let e = tool(
        &p,
        now,
        &[
            "retime",
            "--from",
            "2027-12-24T06:00",
            "--first-at",
            "2026-12-24T06:45",
            "--apply",
            "--reason",
            "test",
        ],
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("feed 2"), "{e}");
    assert_eq!(rows(&p), before, "a refused correction changed the ledger");

    // The nearest shift `future` offers fits, run as printed.
    let out = tool(&p, now, &["future"]).unwrap();
    let line = out
        .lines()
        .find(|l| l.starts_with("A shift from "))
        .unwrap_or_else(|| panic!("no range in {out}"));
    let least = line
        .strip_prefix("A shift from ")
        .unwrap()
        .split(" (")
        .next()
        .unwrap();
    assert_eq!(least, "-364d 23h 55m", "{out}");
    retime_apply(&p, now, "2027-12-24T06:00", least)
        .unwrap_or_else(|e| panic!("the offered shift {least} was refused: {e}"));
    let r = rows(&p);
    assert_eq!(r[1].intent_wall_ms, at("2026-12-24T06:05"));
    assert!(r[1].intent_wall_ms <= r[2].intent_wall_ms);
}

/// A ledger whose every feed is ahead (the clock jumped before the station's first feed):
/// no stamp is dated right before them, so every step forward of the station's history
/// could have dated them, the first boot's too, when a time server set a dead RTC's 1970
/// clock right. `future` names the latest step, which alone brings the feeds back; it named
/// both, and the boot's undoing command would have dated the feeds in 1971 (found by
/// review; two wrong steps: `retime`'s unit test
/// `with_no_stamp_dated_right_the_latest_steps_that_bring_the_feeds_back_are_named`).
#[test]
fn with_no_feed_dated_right_future_names_the_latest_step_forward_not_the_boots() {
    let (_dir, p, mut s) = new_ledger(0);
    let boot = at("2026-12-01T08:00");
    record_step(&mut s, boot, boot - 30_000); // the RTC read 1970; the time server set it right
    record_step(&mut s, at("2027-12-24T07:00"), YEAR_MS); // the wrong step
    for (id, t) in [(1, at("2027-12-24T17:30")), (2, at("2027-12-24T17:40"))] {
        s.record_intent(&intent(id, 236, 300.0, t)).unwrap();
        s.record_result(&result(id, 300.0, Some(300.0), t + 1500))
            .unwrap();
    }
    record_step(&mut s, at("2026-12-24T18:00"), -YEAR_MS);
    drop(s);
    let out = tool(&p, at("2026-12-24T18:05"), &["future"]).unwrap();
    assert_eq!(
        out.matches("The station saw its clock step forward")
            .count(),
        1,
        "{out}"
    );
    assert!(
        out.contains("step forward by 365d at 2027-12-24 07:00:00"),
        "{out}"
    );
}

/// Every command the tools suggest repeats the `--config FILE` the user gave (quoted for the
/// shell when it needs it), so one copied on a station works on that station's ledger, not
/// on the simulated default's; without `--config` none is added. Before, `future`'s retime
/// commands and the undo command after an `--apply` left it out.
#[test]
fn the_suggested_commands_repeat_the_given_config() {
    let (_dir, p) = jumped_ledger();
    {
        let mut s = SqliteStore::open(&p).unwrap();
        record_step(&mut s, at("2027-12-24T07:00"), YEAR_MS);
    }
    let now = at("2026-12-24T18:05");
    let cfg = "/etc/feed station/it's.toml";
    let quoted = r#"--config='/etc/feed station/it'\''s.toml'"#;
    let out = tool(&p, now, &["future", "--config", cfg]).unwrap();
    let commands: Vec<&str> = out
        .lines()
        .map(str::trim_start)
        .filter(|l| l.starts_with("feedstation "))
        .collect();
    assert_eq!(commands.len(), 3, "{out}");
    for c in &commands {
        assert!(
            c.starts_with("feedstation ledger retime --from \"")
                && c.ends_with(&format!(" {quoted} --apply --reason <WHY>")),
            "{c}"
        );
    }
    // A path the shell takes as it is stays as it is.
    let out = tool(
        &p,
        now,
        &["future", "--config", "/etc/feedstation/station.toml"],
    )
    .unwrap();
    assert!(
        out.contains(
            " --shift <DURATION> --config=/etc/feedstation/station.toml --apply --reason <WHY>"
        ),
        "{out}"
    );
    // A path starting with `-` is given as `--config=PATH`, and so suggested: as `--config
    // -st.toml` the parser took it for an option.
    let out = tool(&p, now, &["future", "--config=-st.toml"]).unwrap();
    assert!(
        out.contains(" --config=-st.toml --apply --reason <WHY>"),
        "{out}"
    );
    assert!(Tool::try_parse_from(["ledger", "corrections", "--config=-st.toml"]).is_ok());
    // Without --config, none.
    let out = tool(&p, now, &["future"]).unwrap();
    assert!(!out.contains("--config"), "{out}");

    let from = "2027-12-24 17:30:00 +08:00";
    let retime = [
        "retime", "--config", cfg, "--from", from, "--shift", "-365d",
    ];
    let dry = tool(&p, now, &retime).unwrap();
    assert!(dry.contains("dry run: nothing was changed"), "{dry}");
    let applied = tool(
        &p,
        now,
        &[&retime[..], &["--apply", "--reason", "test"]].concat(),
    )
    .unwrap();
    assert!(
        applied.contains(&format!("`feedstation ledger corrections {quoted}`"))
            && applied.contains(&format!(
                "undo: `feedstation ledger undo 1 {quoted} --apply --reason <WHY>`"
            )),
        "{applied}"
    );
    // The undo, with the config given: its own message offers no undo of it.
    let undone = tool(
        &p,
        now,
        &["undo", "1", "--config", cfg, "--apply", "--reason", "test"],
    )
    .unwrap();
    assert!(
        undone.contains(&format!("`feedstation ledger corrections {quoted}`"))
            && !undone.contains("ledger undo 2"),
        "{undone}"
    );
}

/// A station first started at 2027-12-22 08:00 by a clock a year ahead (its roster dated
/// then), with 50 % carry-over, and ewe 236's two feeds of 350 and 400 g at `times`: the
/// directory (keep it alive), the file, the configuration pointing at it.
fn started_ahead(times: [&str; 2]) -> (tempfile::TempDir, PathBuf, ledger::LedgerConfig) {
    let mut cfg = common::config_with("carry_over_pct = 50.0");
    let (d, p, mut s) = new_ledger(at("2027-12-22T08:00"));
    s.save_config(&cfg).unwrap();
    for ((id, t), g) in (1..).zip(times).zip([350.0, 400.0]) {
        s.record_intent(&intent(id, 236, g, at(t))).unwrap();
        s.record_result(&result(id, g, Some(g), at(t) + 1500))
            .unwrap();
    }
    cfg.path = p.clone();
    (d, p, cfg)
}

/// A station first started while its clock was a year ahead put its animals on the roster
/// a year ahead too. The correction that moves the feeds back moves those roster dates by
/// the same shift: the day after a short day carries over as it should (before, the animal
/// counted as not yet on the roster until the clock reached the recorded date, and lost
/// every carry-over until then). The plan shows the dates; `undo` puts them back.
#[test]
fn a_roster_put_on_by_a_clock_ahead_moves_back_with_the_feeds_and_carries_over() {
    // Ewe 236 ate 400 g of her 1000 g on 2027-12-23 (really 2026-12-23).
    let (_d, p, cfg) = started_ahead(["2027-12-22T17:30", "2027-12-23T06:30"]);
    let now = at("2026-12-24T06:00");
    let dry = tool(
        &p,
        now,
        &["retime", "--from", "2027-12-22T00:00", "--shift", "-365d"],
    )
    .unwrap();
    assert!(
        dry.contains(
            "tag 236 on the roster since 2027-12-22 08:00:00 +08:00 -> 2026-12-22 08:00:00 +08:00"
        ),
        "{dry}"
    );
    retime_apply(&p, now, "2027-12-22T00:00", "-365d").unwrap();
    let roster = SqliteStore::open_read_only(&p).unwrap().roster().unwrap();
    assert!(
        roster
            .iter()
            .all(|a| a.since_wall_ms == at("2026-12-22T08:00")),
        "{roster:?}"
    );
    let st = ledger::startup::start(&cfg, now, |i| i.predicted_g).unwrap();
    let day = st.policy.status(236, at("2026-12-24T06:30")).unwrap();
    // 600 g left yesterday, half of it carried over.
    assert!((day.carry_g - 300.0).abs() < 1e-9, "{day:?}");
    drop(st);
    let undone = tool(&p, now, &["undo", "1", "--apply", "--reason", "test"]).unwrap();
    assert!(
        undone.contains(
            "tag 300 on the roster since 2026-12-22 08:00:00 +08:00 -> 2027-12-22 08:00:00 +08:00"
        ),
        "{undone}"
    );
    let roster = SqliteStore::open_read_only(&p).unwrap().roster().unwrap();
    assert!(
        roster
            .iter()
            .all(|a| a.since_wall_ms == at("2027-12-22T08:00")),
        "{roster:?}"
    );
}

/// The same station corrected by its time service minutes after the first start, before it
/// fed: no feed is dated after the clock, only the roster's dates. `future` names them and
/// the command; `retime` corrects them alone (with `--shift`: there is no feed to put at a
/// `--first-at`), `corrections` lists it, and `undo` puts them back.
#[test]
fn roster_dates_after_the_clock_with_no_feed_ahead_are_corrected_alone() {
    let (_d, p, cfg) = started_ahead(["2026-12-22T17:30", "2026-12-23T06:30"]);
    let now = at("2026-12-24T06:00");
    let future = tool(&p, now, &["future"]).unwrap();
    assert!(
        future.contains("no feed is dated after the clock"),
        "{future}"
    );
    assert!(
        future.contains("2 animals are on the roster since a time after the clock")
            && future.contains("tag 300 on the roster since 2027-12-22 08:00:00 +08:00")
            && future.contains(
                "feedstation ledger retime --from \"2027-12-22 08:00:00 +08:00\" --shift <DURATION> --apply"
            ),
        "{future}"
    );
    let js: serde_json::Value =
        serde_json::from_str(&tool(&p, now, &["future", "--json"]).unwrap()).unwrap();
    assert_eq!(js["roster_after_clock"][0]["tag"], 236, "{js}");
    let from = "2027-12-22 08:00:00 +08:00";
    let e = retime_error(
        tool(
            &p,
            now,
            &["retime", "--from", from, "--first-at", "2026-12-22T08:00"],
        )
        .unwrap_err(),
    );
    assert!(
        e.to_string()
            .contains("give the clock's error with --shift"),
        "{e}"
    );
    let applied = retime_apply(&p, now, from, "-365d").unwrap();
    assert!(
        applied.contains("correction: no feed; the roster dates after the clock, moved by -365d")
            && applied.contains("recorded as correction 1")
            && applied.contains("2 roster dates moved by -365d"),
        "{applied}"
    );
    let st = ledger::startup::start(&cfg, now, |i| i.predicted_g).unwrap();
    let day = st.policy.status(236, at("2026-12-24T06:30")).unwrap();
    assert!((day.carry_g - 300.0).abs() < 1e-9, "{day:?}");
    drop(st);
    // The feeds were not touched.
    assert_eq!(rows(&p)[1].intent_wall_ms, at("2026-12-23T06:30"));
    let listed = tool(&p, now, &["corrections"]).unwrap();
    assert!(
        listed.contains("correction 1 at 2026-12-24 06:00:00 +08:00 by")
            && listed.contains(": roster dates alone (2) moved by -365d"),
        "{listed}"
    );
    assert!(
        tool(&p, now, &["future"])
            .unwrap()
            .ends_with("no feed is dated after the clock\n")
    );
    tool(&p, now, &["undo", "1", "--apply", "--reason", "test"]).unwrap();
    let roster = SqliteStore::open_read_only(&p).unwrap().roster().unwrap();
    assert!(
        roster
            .iter()
            .all(|a| a.since_wall_ms == at("2027-12-22T08:00")),
        "{roster:?}"
    );
    // With neither feeds nor roster dates ahead, nothing is selected, as before.
    tool(&p, now, &["undo", "1", "--apply", "--reason", "test"]).unwrap_err();
    let e = retime_error(retime_apply(&p, at("2028-01-01T00:00"), from, "-365d").unwrap_err());
    assert!(matches!(e, RetimeError::NothingSelected { .. }), "{e}");
}

/// `--apply` needs a `--reason`: without one (or with a blank one) the correction was
/// recorded with an empty reason. Refused by the command line, and by the tool before the
/// ledger's lock is taken or anything is written; `--by` stays optional.
#[test]
fn apply_without_a_reason_is_refused_before_anything_is_written() {
    let (_dir, p) = jumped_ledger();
    let now = at("2026-12-24T18:05");
    let from = "2027-12-24 17:30:00 +08:00";
    let before = rows(&p);
    for args in [
        vec!["retime", "--from", from, "--shift", "-365d", "--apply"],
        vec![
            "retime", "--from", from, "--shift", "-365d", "--apply", "--by", "ben",
        ],
        vec!["undo", "1", "--apply"],
    ] {
        let e = tool(&p, now, &args).unwrap_err().to_string();
        assert!(e.contains("--reason"), "{args:?}: {e}");
    }
    for blank in ["", "  "] {
        let e = tool(
            &p,
            now,
            &[
                "retime", "--from", from, "--shift", "-365d", "--apply", "--reason", blank,
            ],
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("the reason must say why"), "{blank:?}: {e}");
    }
    // Built without the command line (another front end): refused before the lock.
    let Tool { ledger: mut args } =
        Tool::try_parse_from(["ledger", "retime", "--from", from, "--shift", "-365d"]).unwrap();
    if let ledger::cli::LedgerCommand::Retime(r) = &mut args.command {
        r.apply = true;
    }
    let e = run_ledger_to(args, &p, now, &mut Vec::new()).unwrap_err();
    assert!(
        e.to_string().contains("--apply needs --reason TEXT")
            && e.to_string().contains("nothing was changed"),
        "{e}"
    );
    assert!(
        !ledger::lock::ledger_lock_path(&p).unwrap().exists(),
        "the lock was taken"
    );
    assert_eq!(rows(&p), before, "written without a reason");
    // With a reason and no --by: applied, the reason recorded.
    tool(
        &p,
        now,
        &[
            "retime",
            "--from",
            from,
            "--shift",
            "-365d",
            "--apply",
            "--reason",
            "RTC fault",
        ],
    )
    .unwrap();
    let c = SqliteStore::open_read_only(&p)
        .unwrap()
        .corrections()
        .unwrap();
    assert_eq!(c.len(), 1);
    assert_eq!(c[0].reason, "RTC fault");
}

#[test]
fn a_correction_moves_the_recorded_feeding_day_with_the_feed_and_undo_moves_it_back() {
    // The jumped ledger, its feeds dated by the rule as the daemon records them.
    let (_d, p, mut s) = new_ledger(at("2026-12-01T00:00"));
    s.set_day_rules(config().rules().unwrap());
    for (id, t) in [(1, at("2026-12-24T06:30")), (2, at("2027-12-24T17:30"))] {
        s.record_intent(&intent(id, 236, 300.0, t)).unwrap();
        s.record_result(&result(id, 300.0, Some(300.0), t + 1500))
            .unwrap();
    }
    drop(s);
    let days =
        |p: &Path| -> Vec<Option<String>> { rows(p).into_iter().map(|r| r.feeding_day).collect() };
    let day = |d: &str| Some(d.to_string());
    assert_eq!(days(&p), [day("2026-12-24"), day("2027-12-24")]);
    let now = at("2026-12-24T18:05");
    retime_apply(&p, now, "2027-12-24T00:00", "-365d").unwrap();
    // The day was wrong because the clock was: it follows the corrected time.
    assert_eq!(days(&p), [day("2026-12-24"), day("2026-12-24")]);
    tool(&p, now, &["undo", "1", "--apply", "--reason", "test"]).unwrap();
    assert_eq!(days(&p), [day("2026-12-24"), day("2027-12-24")]);
}

/// `report feeds` as text, with every feed (`--to` far ahead).
fn feeds_text(p: &Path) -> String {
    let cli = Report::try_parse_from(["report", "feeds", "--to", "2099-01-01"]).unwrap();
    let mut out = Vec::new();
    run_to(cli.report, p, &mut out, &mut Vec::new()).unwrap();
    String::from_utf8(out).unwrap()
}

/// The line of feed `id` in [`feeds_text`].
fn feed_line_of(text: &str, id: u64) -> String {
    text.lines()
        .find(|l| l.starts_with(&format!("#{id} ")))
        .unwrap_or_else(|| panic!("no feed {id} in {text}"))
        .to_string()
}

/// `report feeds` names the stamps a correction moved, with the times recorded: the end
/// alone for a feed during which the clock stepped forward, the start alone for one during
/// which it stepped back, both for a feed recorded ahead throughout. Before, it named the
/// recorded start whatever had moved: for a feed whose end alone moved, the very time shown
/// beside it (the review's t4).
#[test]
fn report_feeds_names_the_stamps_a_correction_moved() {
    let now = at("2026-12-24T18:05");
    // Forward during feed 2: its end alone is ahead; feed 3 is ahead throughout.
    let (_d, p) = ledger_of(&[
        done(1, "2026-12-24T06:30"),
        (
            2,
            at("2026-12-24T07:00"),
            Some(at("2026-12-24T07:00") + 1500 + YEAR_MS),
        ),
        done(3, "2027-12-24T17:30"),
    ]);
    retime_apply(&p, now, "2027-12-24 07:00:01.500 +08:00", "-365d").unwrap();
    let text = feeds_text(&p);
    let two = feed_line_of(&text, 2);
    assert!(
        two.ends_with(
            "(moved by a clock correction; end recorded at 2027-12-24 07:00:01.500 +08:00)"
        ),
        "{text}"
    );
    assert!(
        feed_line_of(&text, 3).ends_with(
            "(moved by a clock correction; start recorded at 2027-12-24 17:30:00 +08:00, \
             end recorded at 2027-12-24 17:30:01.500 +08:00)"
        ),
        "{text}"
    );
    assert!(!feed_line_of(&text, 1).contains("moved"), "{text}");
    // Undone: nothing moved, nothing said.
    tool(&p, now, &["undo", "1", "--apply", "--reason", "test"]).unwrap();
    assert!(!feeds_text(&p).contains("moved by a clock correction"));

    // Back during feed 2: its start alone is ahead.
    let (_d, p) = ledger_of(&[
        done(1, "2026-12-24T06:30"),
        (2, at("2027-12-24T17:59"), Some(at("2026-12-24T18:00"))),
    ]);
    retime_apply(&p, now, "2027-12-24T17:59", "-365d").unwrap();
    let text = feeds_text(&p);
    assert!(
        feed_line_of(&text, 2).ends_with(
            "(moved by a clock correction; start recorded at 2027-12-24 17:59:00 +08:00)"
        ),
        "{text}"
    );
}

/// `ledger corrections` counts the roster dates a correction moved with its feeds (text:
/// `feeds 1 to 2 (2) and 2 roster dates`; JSON: `roster_dates`), and so for its undo; a
/// correction of roster dates alone says how many. Before, a mixed correction listed its
/// feeds alone (the review's t7: `feeds 1 to 2 (2)` for 2 feeds and 3 roster dates).
#[test]
fn corrections_count_the_roster_dates_a_correction_moved() {
    let (_d, p, _cfg) = started_ahead(["2027-12-22T17:30", "2027-12-23T06:30"]);
    let now = at("2026-12-24T06:00");
    let applied = retime_apply(&p, now, "2027-12-22T00:00", "-365d").unwrap();
    assert!(
        applied.contains("2 feeds and 2 roster dates moved by -365d"),
        "{applied}"
    );
    tool(&p, now, &["undo", "1", "--apply", "--reason", "test"]).unwrap();
    let listed = tool(&p, now, &["corrections"]).unwrap();
    let line = |id: u64| {
        listed
            .lines()
            .find(|l| l.starts_with(&format!("correction {id} ")))
            .unwrap_or_else(|| panic!("no correction {id} in {listed}"))
    };
    assert!(
        line(1).contains(": feeds 1 to 2 (2) and 2 roster dates moved by -365d"),
        "{listed}"
    );
    assert!(
        line(2).contains(": feeds 1 to 2 (2) and 2 roster dates moved by")
            && line(2).contains("undoing correction 1"),
        "{listed}"
    );
    let js: serde_json::Value =
        serde_json::from_str(&tool(&p, now, &["corrections", "--json"]).unwrap()).unwrap();
    for c in js.as_array().unwrap() {
        assert_eq!(
            (&c["feeds"], &c["roster_dates"]),
            (&2.into(), &2.into()),
            "{js}"
        );
    }
    // No roster date moved: none counted.
    let (_d, p) = jumped_ledger();
    retime_apply(&p, at("2026-12-24T18:05"), "2027-12-24T17:30", "-365d").unwrap();
    let js: serde_json::Value = serde_json::from_str(
        &tool(&p, at("2026-12-24T18:05"), &["corrections", "--json"]).unwrap(),
    )
    .unwrap();
    assert_eq!(js[0]["roster_dates"], 0, "{js}");
    let listed = tool(&p, at("2026-12-24T18:05"), &["corrections"]).unwrap();
    assert!(
        listed.contains(": feeds 2 to 3 (2) moved by -365d"),
        "{listed}"
    );
}

/// A dry run's last line says every argument its `--apply` needs: `add --apply --reason
/// TEXT`; the dry run's arguments with those added (TEXT filled in) apply, for `retime`
/// and `undo` alike. Before, it said `add --apply`, which the command line refuses
/// without `--reason`.
#[test]
fn a_dry_run_says_every_argument_its_apply_needs() {
    let (_d, p) = jumped_ledger();
    let now = at("2026-12-24T18:05");
    let hinted = |out: &str| -> Vec<String> {
        let hint = out
            .split("add ")
            .nth(1)
            .and_then(|h| h.split(" to write it").next())
            .unwrap_or_else(|| panic!("no hint in {out}"));
        hint.split(' ')
            .map(|w| if w == "TEXT" { "test" } else { w }.to_string())
            .collect()
    };
    let dry = ["retime", "--from", "2027-12-24T17:30", "--shift", "-365d"];
    let out = tool(&p, now, &dry).unwrap();
    assert!(
        out.contains("dry run: nothing was changed; add --apply --reason TEXT to write it"),
        "{out}"
    );
    let extra = hinted(&out);
    let mut args: Vec<&str> = dry.to_vec();
    args.extend(extra.iter().map(String::as_str));
    let applied = tool(&p, now, &args).unwrap_or_else(|e| panic!("{args:?}: {e}"));
    assert!(applied.contains("recorded as correction 1"), "{applied}");
    let out = tool(&p, now, &["undo", "1"]).unwrap();
    let mut args = vec!["undo", "1"];
    let extra = hinted(&out);
    args.extend(extra.iter().map(String::as_str));
    let undone = tool(&p, now, &args).unwrap_or_else(|e| panic!("{args:?}: {e}"));
    assert!(undone.contains("recorded as correction 2"), "{undone}");
}
