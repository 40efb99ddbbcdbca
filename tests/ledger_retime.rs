//! `feedstation ledger future / retime / corrections` run as the operator runs them: the real
//! binary, a station file in a temporary directory whose `[ledger] path` names the ledger, a
//! ledger the daemon created and fed into, then two feeds recorded a year ahead (a clock that
//! had jumped forward). Checks what the commands print and what the ledger holds afterwards,
//! that `--apply` is refused while the daemon runs, and that a bad `--shift` is refused with
//! a message naming the value, what is wrong and the ledger, with nothing changed.

use ledger::SqliteStore;
use ledger::store::{FeedFilter, FeedRow};
use plc::events::FeedOutcome;
use plc::ledger::{FeedIntent, FeedResult, FeedStore};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

const YEAR_MS: i64 = 365 * 86_400_000;

/// `feedstation ARGS` with its state directory at `state`.
fn feedstation(state: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_feedstation"))
        .args(args)
        .env("FEEDSTATION_STATE_DIR", state)
        .output()
        .expect("running feedstation")
}

/// A daemon killed however the test ends.
struct Daemon(Child);

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn ok(out: &Output, what: &str) -> String {
    assert!(
        out.status.success(),
        "{what}: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout.clone()).unwrap()
}

fn rows(db: &Path) -> Vec<FeedRow> {
    SqliteStore::open_read_only(db)
        .unwrap()
        .feeds(&FeedFilter::default())
        .unwrap()
}

fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_millis() as i64
}

/// The simulated station (config/sim.toml) with its ledger at an absolute path in `dir`.
fn station(dir: &Path) -> (PathBuf, PathBuf) {
    let db = dir.join("var").join("ledger.db");
    let text = include_str!("../config/sim.toml");
    let line = "path = \"ledger.db\"          # relative: in the state directory";
    assert!(
        text.contains(line),
        "config/sim.toml's [ledger] path changed"
    );
    let text = text.replace(line, &format!("path = {:?}", db.to_str().unwrap()));
    let cfg = dir.join("station.toml");
    std::fs::write(&cfg, text).unwrap();
    (cfg, db)
}

#[test]
fn feeds_recorded_a_year_ahead_are_listed_moved_back_and_the_correction_listed() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state");
    let (cfg, db) = station(dir.path());
    let cfg = cfg.to_str().unwrap();

    // The daemon creates the ledger and feeds the lamb (it arrives at 2 s).
    ok(
        &feedstation(&state, &["run", "--config", cfg, "--duration", "4"]),
        "run",
    );
    let before = rows(&db);
    assert!(!before.is_empty(), "the daemon fed nothing");
    let last = before.last().unwrap();
    let last_ms = last.closed_wall_ms.unwrap_or(last.intent_wall_ms);

    // Then the clock jumped a year ahead: two feeds recorded in the future.
    let first_id = last.feed_id + 1;
    let jumped = [
        (first_id, last_ms + YEAR_MS + 500),
        (first_id + 1, last_ms + YEAR_MS + 800),
    ];
    {
        let mut s = SqliteStore::open(&db).unwrap();
        for (id, t) in jumped {
            s.record_intent(&FeedIntent {
                feed_id: id,
                tag: 236,
                animal: "ewe-236".into(),
                profile: "Ewe".into(),
                pellet_class: "B".into(),
                baffle_mm: 28.0,
                target_g: 300.0,
                predicted_g: 300.0,
                hold_ms: 498.0,
                wall_ms: t,
            })
            .unwrap();
            s.record_result(&FeedResult {
                feed_id: id,
                outcome: FeedOutcome::Completed,
                actual_hold_ms: 498.0,
                estimated_g: 300.0,
                measured_g: Some(301.0),
                closed_wall_ms: t + 300,
                basis: Some(plc::ledger::EstimateBasis::Positions),
                unread_ms: Some(0.0),
            })
            .unwrap();
        }
    }
    let jumped_rows = rows(&db);
    // Moved back by a year the last of them ends 1.1 s after the daemon's feed: wait until
    // the clock is past that, or the tool would rightly refuse (still ahead of the clock).
    while now_ms() <= last_ms + 1_100 {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }

    let future = ok(
        &feedstation(&state, &["ledger", "future", "--config", cfg]),
        "ledger future",
    );
    assert!(
        future.contains("2 feeds are dated after the clock")
            && future.contains(&format!("#{:<6} ", first_id))
            && future.contains(&format!("#{:<6} ", first_id + 1))
            && future.contains("(the last feed before them)")
            && future.contains(&format!("#{:<6} ", last.feed_id)),
        "{future}"
    );
    // The command it suggests, with the first future feed's time.
    let from = future
        .split("ledger retime --from \"")
        .nth(1)
        .and_then(|s| s.split('"').next())
        .unwrap_or_else(|| panic!("no suggested --from in {future}"))
        .to_string();

    // A bad shift: refused, naming the value, what is wrong and the ledger; nothing written.
    let bad = feedstation(
        &state,
        &[
            "ledger", "retime", "--config", cfg, "--from", &from, "--shift", "-365y", "--apply",
            "--reason", "test",
        ],
    );
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success(), "a bad shift was accepted: {err}");
    assert!(
        err.contains("--shift \"-365y\": unknown unit \"y\"")
            && err.contains(&db.display().to_string())
            && err.contains("nothing was changed"),
        "{err}"
    );
    assert_eq!(rows(&db), jumped_rows, "a refused correction wrote");

    // With the daemon running (it keeps the ledger open), `--apply` is refused and writes
    // nothing; `future` still reads beside it. The daemon is then killed: the lock was the
    // kernel's, so none is left behind for the correction below.
    {
        let mut daemon = Daemon(
            Command::new(env!("CARGO_BIN_EXE_feedstation"))
                .args(["run", "--config", cfg, "--duration", "60"])
                .env("FEEDSTATION_STATE_DIR", &state)
                .stderr(Stdio::piped())
                .spawn()
                .unwrap(),
        );
        let log = BufReader::new(daemon.0.stderr.take().unwrap());
        let mut seen = Vec::new();
        for l in log.lines() {
            let l = l.unwrap();
            let up = l.contains("station running");
            seen.push(l);
            if up {
                break;
            }
        }
        assert!(
            seen.last().is_some_and(|l| l.contains("station running")),
            "the daemon did not start: {seen:#?}"
        );
        let beside = feedstation(
            &state,
            &[
                "ledger", "retime", "--config", cfg, "--from", &from, "--shift", "-365d",
                "--apply", "--reason", "test",
            ],
        );
        let err = String::from_utf8_lossy(&beside.stderr);
        assert!(
            !beside.status.success()
                && err.contains("in use by another process")
                && err.contains(&format!("pid {}", daemon.0.id()))
                && err.contains("nothing was changed"),
            "{}: {err}",
            beside.status
        );
        let future = ok(
            &feedstation(&state, &["ledger", "future", "--config", cfg]),
            "ledger future beside the daemon",
        );
        assert!(
            future.contains("2 feeds are dated after the clock"),
            "{future}"
        );
    }
    assert_eq!(rows(&db), jumped_rows, "written beside the daemon");

    // The dry run shows the plan and writes nothing.
    let args = [
        "ledger",
        "retime",
        "--config",
        cfg,
        "--from",
        &from,
        "--shift",
        "-365d",
        "--by",
        "tech-e2e",
        "--reason",
        "RTC jumped a year",
    ];
    let dry = ok(&feedstation(&state, &args), "retime dry run");
    assert!(
        dry.contains(&format!(
            "correction: feeds {} to {} (2), moved by -365d",
            first_id,
            first_id + 1
        )) && dry.contains("dry run: nothing was changed"),
        "{dry}"
    );
    assert_eq!(rows(&db), jumped_rows, "the dry run wrote");

    let applied = ok(
        &feedstation(&state, &[&args[..], &["--apply"]].concat()),
        "retime --apply",
    );
    assert!(
        applied.contains("recorded as correction 1 by tech-e2e: 2 feeds moved by -365d"),
        "{applied}"
    );
    let after = rows(&db);
    assert_eq!(after.len(), before.len() + 2);
    assert_eq!(
        &after[..before.len()],
        &before[..],
        "the daemon's feeds moved"
    );
    for (row, (id, t)) in after[before.len()..].iter().zip(jumped) {
        assert_eq!(row.feed_id, id);
        assert_eq!(
            (row.intent_wall_ms, row.closed_wall_ms),
            (t - YEAR_MS, Some(t - YEAR_MS + 300))
        );
        assert_eq!(
            (row.recorded_intent_wall_ms, row.recorded_closed_wall_ms),
            (Some(t), Some(t + 300))
        );
    }
    let store = SqliteStore::open_read_only(&db).unwrap();
    assert_eq!(
        store.newest_feed_ms().unwrap(),
        Some(jumped[1].1 - YEAR_MS + 300)
    );
    let cs = store.corrections().unwrap();
    assert_eq!(cs.len(), 1, "{cs:?}");
    assert_eq!(
        (
            cs[0].operator.as_str(),
            cs[0].reason.as_str(),
            cs[0].shift_ms,
            cs[0].first_feed_id,
            cs[0].last_feed_id,
            cs[0].feeds
        ),
        (
            "tech-e2e",
            "RTC jumped a year",
            -YEAR_MS,
            first_id,
            first_id + 1,
            2
        )
    );
    assert_eq!(store.retimed_by(cs[0].id).unwrap().len(), 2);
    drop(store);

    let listed = ok(
        &feedstation(&state, &["ledger", "corrections", "--config", cfg]),
        "ledger corrections",
    );
    // Applied at the clock of the moment, shown in the ledger's zone (UTC in sim.toml).
    let applied_at = listed
        .split("correction 1 at ")
        .nth(1)
        .and_then(|s| s.split(" by ").next())
        .unwrap_or_else(|| panic!("no correction 1 in {listed}"));
    assert!(applied_at.ends_with(" +00:00"), "{listed}");
    assert!(
        listed.contains(&format!(
            " by tech-e2e: feeds {} to {} (2) moved by -365d: RTC jumped a year",
            first_id,
            first_id + 1
        )),
        "{listed}"
    );
    let future = ok(
        &feedstation(&state, &["ledger", "future", "--config", cfg]),
        "ledger future after",
    );
    assert!(
        future.contains("no feed is dated after the clock"),
        "{future}"
    );
}

/// A ledger that does not exist is named once, with what the tool was doing. The binary
/// prints an error with its chain (`{e:#}`); the ledger's I/O and SQLite errors carried
/// their cause both in their message and as their source, so it read "no such ledger file:
/// no such ledger file".
#[test]
fn a_missing_ledger_is_reported_once() {
    let dir = tempfile::tempdir().unwrap();
    let (config, db) = station(dir.path());
    assert!(!db.exists());
    let out = feedstation(
        dir.path(),
        &["ledger", "future", "--config", config.to_str().unwrap()],
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&db.display().to_string()), "{err}");
    assert_eq!(err.matches("no such ledger file").count(), 1, "{err}");
    assert!(!db.exists(), "a read-only tool created the ledger");
}

/// Without `--config` the tools read the simulated station's ledger, and say so on standard
/// error with the file's path (a technician on the station PC wants the installed file).
/// Before, only the header line on standard output named the path.
#[test]
fn without_a_config_the_tools_say_whose_ledger_they_read() {
    let dir = tempfile::tempdir().unwrap();
    let out = feedstation(dir.path(), &["ledger", "corrections"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no --config given") && err.contains("--config /etc/feedstation/station.toml"),
        "{err}"
    );
    assert!(err.contains(&dir.path().display().to_string()), "{err}");
    let out = feedstation(
        dir.path(),
        &["ledger", "corrections", "--config", "config/sim.toml"],
    );
    assert!(!String::from_utf8_lossy(&out.stderr).contains("no --config given"));
}
