//! The `feedstation` binary as a user runs it: the simulated default for a while, a SIGTERM
//! in the middle of a feed, a bad configuration file.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_feedstation"))
}

/// The feeds in the station's ledger, as `feedstation report feeds --json` prints them.
fn feeds(config: Option<&std::path::Path>, state: &std::path::Path) -> Vec<serde_json::Value> {
    let mut cmd = bin();
    cmd.args(["report", "feeds", "--json"]);
    if let Some(c) = config {
        cmd.args(["--config", c.to_str().unwrap()]);
    }
    let out = cmd.env("FEEDSTATION_STATE_DIR", state).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Runs `feedstation ARGS` to its end on state directory `state` (its working directory
/// too) with info logs; it must succeed. Its log (standard error).
fn run_ok(args: &[&str], state: &std::path::Path) -> String {
    let out = bin()
        .args(args)
        .env("FEEDSTATION_STATE_DIR", state)
        .env("RUST_LOG", "info")
        .current_dir(state)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{stderr}");
    stderr
}

/// Starts `feedstation ARGS` on state directory `state` with info logs: the child and its
/// log lines.
fn start(
    args: &[&str],
    state: impl AsRef<std::path::Path>,
) -> (
    std::process::Child,
    std::io::Lines<BufReader<std::process::ChildStderr>>,
) {
    let mut child = bin()
        .args(args)
        .env("FEEDSTATION_STATE_DIR", state.as_ref())
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let lines = BufReader::new(child.stderr.take().unwrap()).lines();
    (child, lines)
}

/// Reads log lines until one contains `what`.
fn wait_for(lines: &mut impl Iterator<Item = std::io::Result<String>>, what: &str) -> Vec<String> {
    let t0 = Instant::now();
    let mut seen = Vec::new();
    loop {
        let l = lines.next().expect("log ended").unwrap();
        let hit = l.contains(what);
        seen.push(l);
        if hit {
            return seen;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no {what:?} in {seen:#?}"
        );
    }
}

#[test]
fn the_simulated_default_feeds_and_prints_a_summary() {
    let dir = tempfile::tempdir().unwrap();
    let out = bin()
        .args(["run", "--duration", "6"])
        .env("FEEDSTATION_STATE_DIR", dir.path())
        .current_dir(dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    // The lamb arrives at 2 s and is fed by 3 s.
    assert!(stdout.contains("1 feeds completed"), "{stdout}");
    assert!(
        stderr.contains("tag read") && stderr.contains("feed start"),
        "{stderr}"
    );
    // Every event has a line of its own in words: the start's reference run too, which
    // was once a Rust debug dump (`event=Homed`).
    assert!(stderr.contains("reference run done"), "{stderr}");
    assert!(!stderr.contains(" event="), "{stderr}");
    let f = feeds(None, dir.path());
    assert_eq!(f.len(), 1, "{f:?}");
    assert_eq!(f[0]["outcome"], "completed");
    assert_eq!(f[0]["tag"], 300);
    assert!(dir.path().join("ledger.db").exists());
}

#[test]
fn sigterm_during_a_feed_closes_the_baffle_and_records_it() {
    stop_during_a_feed("TERM");
}

/// The other signals that end a process by default stop it in the same order: SIGHUP (the
/// terminal or SSH session it ran in went away) and SIGQUIT (Ctrl-\) killed it mid-feed,
/// leaving the drive enabled, the baffle open and the feed open in the ledger; SIGINT is
/// Ctrl-C.
#[test]
fn sighup_sigquit_and_sigint_during_a_feed_stop_it_in_order_too() {
    for sig in ["HUP", "QUIT", "INT"] {
        stop_during_a_feed(sig);
    }
}

fn stop_during_a_feed(sig: &str) {
    let dir = tempfile::tempdir().unwrap();
    let (child, mut lines) = start(&["run"], dir.path());
    wait_for(&mut lines, "feed hold started");
    let st = Command::new("kill")
        .args([&format!("-{sig}"), &child.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "SIG{sig}: {:?} {}",
        out.status,
        rest.join("\n")
    );
    assert!(
        rest.iter()
            .any(|l| l.contains(&format!("SIG{sig} received"))),
        "SIG{sig}: {rest:#?}"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("final state off"), "SIG{sig}: {stdout}");
    let f = feeds(None, dir.path());
    assert_eq!(f.len(), 1, "SIG{sig}: {f:?}");
    assert_eq!(f[0]["outcome"], "aborted", "SIG{sig}: {f:?}");
}

#[test]
fn a_bad_configuration_is_refused_with_file_line_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.toml");
    let text = include_str!("../config/sim.toml")
        .replace("max_open_ms = 5000.0", "max_open_ms = -1.0")
        .replace("baffle_mm = 30.0", "baffle_mm = 55.0");
    std::fs::write(&path, &text).unwrap();
    let out = bin()
        .args(["run", "--config", path.to_str().unwrap(), "--duration", "1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    let line = text
        .lines()
        .position(|l| l.starts_with("max_open_ms"))
        .unwrap()
        + 1;
    assert!(
        err.contains(&format!(
            "bad.toml:{line}:15: safety.max_open_ms: must be positive"
        )),
        "{err}"
    );
    assert!(err.contains("profile[2].baffle_mm"), "{err}");
    // Each problem once (`report` in src/main.rs leaves out a cause the message holds).
    assert_eq!(
        err.matches("max_open_ms: must be positive").count(),
        1,
        "{err}"
    );
    assert!(!dir.path().join("ledger.db").exists());
}

#[test]
fn sigkill_mid_feed_then_restart_closes_first_records_interrupted_and_feeds_no_meal_twice() {
    let dir = tempfile::tempdir().unwrap();
    // The simulated station with quick visits, each animal allowed one ration a day.
    let text = include_str!("../config/sim.toml")
        .replace("mean_interarrival_s = 5.0", "mean_interarrival_s = 0.5")
        .replace("dwell_s = 6.0", "dwell_s = 3.0")
        .replace(
            "body_weight_kg = 15.2",
            "body_weight_kg = 15.2\ndaily_allowance_g = 300.0",
        )
        .replace(
            "body_weight_kg = 51.3",
            "body_weight_kg = 51.3\ndaily_allowance_g = 450.0",
        );
    let cfg = dir.path().join("station.toml");
    std::fs::write(&cfg, text).unwrap();
    let state = dir.path().join("state");
    let start = || {
        bin()
            .args(["run", "--config", cfg.to_str().unwrap()])
            .env("FEEDSTATION_STATE_DIR", &state)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let mut child = start();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    wait_for(&mut lines, "feed end");
    // The ewe's feed: kill the daemon with the baffle open.
    wait_for(&mut lines, "feed hold started");
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let before = feeds(Some(&cfg), &state);
    assert_eq!(before.len(), 2);
    assert!(
        before[1]["outcome"].is_null(),
        "the killed feed is still open: {before:?}"
    );

    // Restart: recovery, then homing before anything else; the lamb comes back first.
    let mut child = start();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let seen = wait_for(&mut lines, "reference run done");
    assert!(
        seen.iter().any(|l| l.contains("recorded as interrupted")),
        "{seen:#?}"
    );
    assert!(
        !seen.iter().any(|l| l.contains("tag read")),
        "a tag before homing: {seen:#?}"
    );
    // The ledger, read beside the running station, says what kind of number each estimate
    // is: the lamb's from positions read throughout, the ewe's the plan's mass, recorded by
    // the recovery (how long her baffle stood open is not known).
    let recovered = feeds(Some(&cfg), &state);
    assert_eq!(recovered[0]["estimate_basis"], "positions", "{recovered:?}");
    assert_eq!(recovered[0]["unread_ms"], 0.0, "{recovered:?}");
    assert_eq!(recovered[1]["estimate_basis"], "planned", "{recovered:?}");
    assert!(recovered[1]["unread_ms"].is_null(), "{recovered:?}");
    // The lamb was fed before the crash; the ewe's meal was interrupted and counts at its
    // planned mass: both are refused when they come back, and neither is fed. Both feeds
    // hold their tags in the repeat window (per tag since session 54: before, only the
    // ewe's, the last, did, and the lamb was refused by its allowance). (In whatever
    // order: on a loaded machine the restart's reference run can outlast the lamb's first
    // visit, and the ram, with a day's allowance left, may be fed in between; the test
    // required the lamb first and no feed at all until both were refused, and failed so
    // once in about a dozen runs beside a long computation.) The ewe's feed, the last one,
    // holds her tag in the 60 s repeat window from the end of its planned hold: she is
    // ignored as a repeat before her allowance is asked (session 53; before, the window
    // started empty at every start).
    let mut refused = std::collections::BTreeMap::new();
    let mut seen_all = Vec::new();
    let t0 = Instant::now();
    while refused.len() < 2 {
        let l = lines.next().expect("log ended").unwrap();
        for tag in [300, 236] {
            for (how, says) in [
                ("NotFed", "not fed: "),
                ("TagRepeatIgnored", "within its repeat window: ignored"),
            ] {
                if l.contains(says) && l.ends_with(&format!(" tag={tag}")) {
                    refused.entry(tag).or_insert(how);
                }
            }
        }
        seen_all.push(l);
        assert!(
            seen_all.len() < 100_000 && t0.elapsed() < Duration::from_secs(50),
            "{seen_all:#?}"
        );
    }
    assert_eq!(refused[&236], "TagRepeatIgnored", "{seen_all:#?}");
    assert_eq!(refused[&300], "TagRepeatIgnored", "{seen_all:#?}");
    for tag in [300, 236] {
        assert!(
            !seen_all
                .iter()
                .any(|l| l.contains("feed start") && l.contains(&format!("tag={tag} "))),
            "tag {tag} fed twice: {seen_all:#?}"
        );
    }
    Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(child.wait().unwrap().success());

    let after = feeds(Some(&cfg), &state);
    assert_eq!(after.len(), 2, "{after:?}");
    assert_eq!(after[0]["outcome"], "completed");
    assert_eq!(after[0]["feed_id"], before[0]["feed_id"]);
    assert_eq!(after[1]["outcome"], "interrupted");
    assert_eq!(after[1]["tag"], 236);
    assert_eq!(after[1]["recovered"], true);
    assert_eq!(after[1]["estimated_g"], after[1]["predicted_g"]);
}

#[test]
fn a_corrupt_ledger_blocks_feeding_with_an_alarm_that_says_why() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("ledger.db"),
        b"this is not a SQLite database at all....",
    )
    .unwrap();
    let out = bin()
        .args(["run", "--duration", "5"])
        .env("FEEDSTATION_STATE_DIR", dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("alarm=LedgerFailed"), "{stderr}");
    assert!(stderr.contains("ledger unavailable"), "{stderr}");
    // The lamb arrives and is read, but no feed starts and nothing moves up.
    assert!(!stderr.contains("feed start"), "{stderr}");
    assert!(stdout.contains("0 feeds completed"), "{stdout}");
    // Nothing already recorded was touched.
    assert_eq!(
        std::fs::read(dir.path().join("ledger.db")).unwrap(),
        b"this is not a SQLite database at all...."
    );
}

#[test]
fn the_shipped_systemd_unit_verifies_and_its_commands_run() {
    // The unit as shipped, with this build's binary in place of the installed one, and
    // /etc/feedstation made in a temporary directory by the header's own `install` steps
    // (only what they install is there: the station file alone, as they once installed it,
    // failed its check on the rate table it names).
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let etc = dir.path().join("etc/feedstation");
    let text = include_str!("../config/feedstation.service");
    let mut installed = 0;
    for line in text.lines().filter_map(|l| l.strip_prefix("#   install ")) {
        let words: Vec<&str> = line
            .split('#')
            .next()
            .unwrap()
            .split_whitespace()
            .filter(|w| !w.starts_with('-') && w.parse::<u32>().is_err())
            .collect();
        let [src, dest] = words[..] else {
            panic!("an install step this test does not read: {line}")
        };
        let Some(rest) = dest.strip_prefix("/etc/feedstation/") else {
            continue; // the binary and the unit itself
        };
        let to = match rest {
            "" => etc.join(std::path::Path::new(src).file_name().unwrap()),
            name => etc.join(name),
        };
        std::fs::create_dir_all(&etc).unwrap();
        std::fs::copy(root.join(src), &to).unwrap();
        installed += 1;
    }
    assert!(
        installed >= 2,
        "the header installs the station file and its rate table"
    );
    let unit = text
        .replace(
            "/usr/local/bin/feedstation",
            env!("CARGO_BIN_EXE_feedstation"),
        )
        .replace("/etc/feedstation/", &format!("{}/", etc.display()));
    let path = dir.path().join("feedstation.service");
    std::fs::write(&path, &unit).unwrap();
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&path)
        .output()
        .expect("systemd-analyze (Debian package systemd; .ci/run installs it)");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && err.trim().is_empty(), "{err}");
    // systemd waits long enough for the longest orderly stop a station file may ask for
    // (the scan's close, the panel's second, the bus masters' 10 s backstop and the ledger
    // writer's 3 s) before it kills the process; it waited 15 s while 600 s were accepted.
    let stop_s: f64 = unit
        .lines()
        .find_map(|l| l.strip_prefix("TimeoutStopSec="))
        .unwrap()
        .parse()
        .unwrap();
    let worst_s = feedstation::config::SHUTDOWN_TIMEOUT_MS.end() / 1000.0 + 1.0 + 10.0 + 3.0;
    assert!(
        stop_s > worst_s,
        "TimeoutStopSec={stop_s} against {worst_s} s"
    );
    // Its check command passes on the shipped station file.
    let pre = unit
        .lines()
        .find_map(|l| l.strip_prefix("ExecStartPre="))
        .unwrap();
    let mut words = pre.split_whitespace();
    let st = Command::new(words.next().unwrap())
        .args(words)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
}

/// An I/O error is said once: the panel's port already taken, and a trace file that cannot
/// be made, each with what was done and the system's reason, not the reason twice
/// ("...: Address already in use (os error 98): Address already in use (os error 98)").
#[test]
fn an_io_error_names_what_failed_and_its_cause_once() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let state = tempfile::tempdir().unwrap();
    let runs: [(&[&str], &str); 2] = [
        (
            &["run", "--duration", "1", "--hmi", &addr],
            "Address already in use",
        ),
        (
            &[
                "run",
                "--duration",
                "1",
                "--record",
                "/nonexistent-dir-for-the-test/t.jsonl",
            ],
            "No such file or directory",
        ),
    ];
    for (args, cause) in runs {
        let out = bin()
            .args(args)
            .env("FEEDSTATION_STATE_DIR", state.path())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        let line = err
            .lines()
            .find(|l| l.starts_with("error: "))
            .unwrap_or_else(|| panic!("{args:?}: no error line in {err}"));
        assert!(!out.status.success(), "{args:?}");
        assert_eq!(line.matches(cause).count(), 1, "{args:?}: {line}");
    }
}

/// A trace file that cannot be created stops the start before the ledger is opened, as a
/// panel address that cannot be served does: before, the ledger was opened and its roster
/// written first (review 52).
#[test]
fn a_trace_file_that_cannot_be_created_stops_the_start_before_the_ledger() {
    let state = tempfile::tempdir().unwrap();
    let out = bin()
        .args([
            "run",
            "--duration",
            "5",
            "--record",
            "/nonexistent-dir-for-the-test/t.jsonl",
        ])
        .env("FEEDSTATION_STATE_DIR", state.path())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("creating trace /nonexistent-dir-for-the-test/t.jsonl"),
        "{err}"
    );
    assert!(!state.path().join("ledger.db").exists(), "{err}");
}

/// An existing `--record` path that cannot be written stops the start before the ledger is
/// opened, as a missing one that cannot be created does: before, only a missing path was
/// tried early, and an existing one failed in the trace writer, after the ledger was opened
/// (and feeds left open recovered). A directory fails for every user; a read-only file
/// (0444) only for one without the power to override permissions: as root (the tests'
/// container) that case is skipped, saying so. An existing FIFO is not opened early (its
/// reader would see the early writer's end); the test of a trace whose reader goes away
/// reads the header through one:
/// `a_trace_that_could_not_be_written_to_its_end_fails_the_run`.
#[test]
fn an_existing_trace_path_that_cannot_be_written_stops_the_start_before_the_ledger() {
    use std::os::unix::fs::PermissionsExt;
    let refused = |path: &std::path::Path| {
        let state = tempfile::tempdir().unwrap();
        let out = bin()
            .args(["run", "--duration", "5", "--record", path.to_str().unwrap()])
            .env("FEEDSTATION_STATE_DIR", state.path())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(!out.status.success(), "{err}");
        let want = format!("trace {} cannot be written: ", path.display());
        assert!(err.contains(&want), "{want}\n{err}");
        assert!(!state.path().join("ledger.db").exists(), "{err}");
        err
    };
    let dir = tempfile::tempdir().unwrap();
    let sub = dir.path().join("a-directory");
    std::fs::create_dir(&sub).unwrap();
    let err = refused(&sub);
    assert!(err.contains("Is a directory"), "{err}");
    let file = dir.path().join("read-only.jsonl");
    std::fs::write(&file, "kept\n").unwrap();
    std::fs::set_permissions(&file, std::fs::Permissions::from_mode(0o444)).unwrap();
    if nix::unistd::access(&file, nix::unistd::AccessFlags::W_OK).is_ok() {
        eprintln!(
            "skipped the read-only file: this user may write a 0444 file (root), so the \
             station could write the trace too"
        );
    } else {
        let err = refused(&file);
        assert!(err.contains("Permission denied"), "{err}");
        // Refused, not truncated.
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "kept\n");
    }
}

/// An empty `FEEDSTATION_STATE_DIR` is unset: the file's `state_dir` is used, not the
/// working directory (the path "").
#[test]
fn an_empty_state_dir_variable_is_unset() {
    let state = tempfile::tempdir().unwrap();
    let cwd = tempfile::tempdir().unwrap();
    let cfg = cwd.path().join("station.toml");
    let text = feedstation::config::SIM_TOML.replacen(
        "state_dir = \"feedstation-sim\"",
        &format!("state_dir = {:?}", state.path().display().to_string()),
        1,
    );
    assert!(text.contains(&state.path().display().to_string()));
    std::fs::write(&cfg, text).unwrap();
    let out = bin()
        .args(["run", "--duration", "0", "--config", cfg.to_str().unwrap()])
        .current_dir(cwd.path())
        .env("FEEDSTATION_STATE_DIR", "")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(state.path().join("ledger.db").exists(), "{err}");
    assert!(!cwd.path().join("ledger.db").exists(), "{err}");
    assert!(!cwd.path().join("feedstation.lock").exists(), "{err}");
}

/// A station that keeps its feeds as JSON lines has no SQLite ledger: `report` says so, as
/// `ledger` does, rather than "no [ledger] section" or a missing database file.
#[test]
fn a_report_on_a_json_lines_station_says_it_keeps_no_ledger() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("jsonl.toml");
    let text = common::on_jsonl(include_str!("../config/sim.toml"));
    std::fs::write(&path, &text).unwrap();
    for args in [["report", "feeds"], ["ledger", "future"]] {
        let out = bin()
            .args(args)
            .args(["--config", path.to_str().unwrap()])
            .env("FEEDSTATION_STATE_DIR", dir.path())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(
            err.contains("station.ledger = \"jsonl\""),
            "{args:?}: {err}"
        );
    }
}

/// Runs `args` with its standard output's reader gone before the command prints (closed
/// at once); returns the exit status and standard error.
fn with_reader_gone(args: &[&str], state: &std::path::Path) -> (Option<i32>, String) {
    let mut child = bin()
        .args(args)
        .env("RUST_BACKTRACE", "1")
        .env("FEEDSTATION_STATE_DIR", state)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    (out.status.code(), err)
}

/// `feedstation ... | head`: the reader goes away before the command prints. Before, the
/// first `println!` panicked ("failed printing to stdout: Broken pipe", with a backtrace
/// under RUST_BACKTRACE), `report` failed with status 2 ("report output: Broken pipe") and
/// `analyze` ended with 0; now each ends as SIGPIPE ends a C tool, quietly with 141. A
/// station that stopped in order is no failure for want of a reader of its summary: 0.
#[test]
fn a_reader_that_goes_away_ends_a_command_quietly() {
    let state = tempfile::tempdir().unwrap();
    // The simulated default feeds the lamb from about 3 s.
    let (code, err) = with_reader_gone(&["run", "--duration", "8"], state.path());
    assert_eq!(code, Some(0), "{err}");
    assert!(err.contains("feed end"), "{err}");
    let analyze = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/validation/fixtures/paper_feeding_accuracy.csv"
    );
    for args in [
        &["bench", "accuracy", "--mode", "timed", "--feeds", "2"][..],
        &["report", "feeds"],
        &["report", "feeds", "--json"],
        &["analyze", analyze],
    ] {
        let (code, err) = with_reader_gone(args, state.path());
        assert!(
            !err.contains("panicked") && !err.contains("error"),
            "{args:?}: {err}"
        );
        assert_eq!(code, Some(141), "{args:?}: {err}");
    }
}

/// A second `feedstation run` on the state directory of a running station (a technician
/// starting it by hand beside the service) is refused before it touches anything. Before,
/// its start-up recovery closed the running station's open feed as interrupted (its result
/// then refused, "the feed already has a result", with LedgerFailed on the running
/// station), and it went on to feed from the same ledger and drive the same devices.
#[test]
fn a_second_run_on_the_state_directory_of_a_running_station_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (mut first, mut lines) = start(&["run"], dir.path());
    wait_for(&mut lines, "feed hold started");
    let (err, rest) = refused_beside(
        &mut first,
        lines,
        bin()
            .args(["run", "--duration", "2"])
            .env("FEEDSTATION_STATE_DIR", dir.path()),
    );
    assert!(
        err.contains("another feedstation")
            && err.contains(&format!("pid {}", first.id()))
            && err.contains(&dir.path().display().to_string()),
        "{err}"
    );
    assert!(!err.contains("recorded as interrupted"), "{err}");
    assert!(
        !rest.iter().any(|l| l.contains("LedgerFailed")),
        "{rest:#?}"
    );
    let f = feeds(None, dir.path());
    assert_eq!(f.len(), 1, "{f:?}");
    assert_ne!(f[0]["outcome"], "interrupted", "{f:?}");
    // Once the first has stopped, the directory is free again.
    let third = bin()
        .args(["run", "--duration", "0.5"])
        .env("FEEDSTATION_STATE_DIR", dir.path())
        .output()
        .unwrap();
    assert!(
        third.status.success(),
        "{}",
        String::from_utf8_lossy(&third.stderr)
    );
}

/// A second station on a state directory of its own but with the running station's ledger
/// (a station file copied from the first, naming its ledger through a symbolic link to the
/// directory) is refused before it touches the ledger, naming the ledger, its lock file and
/// the running one's pid. Before, only the state directory was locked: the second ran, its
/// start-up recovery closed the first's open feed as interrupted (the first's result was then
/// refused, with `LedgerFailed`), and both fed into one ledger.
#[test]
fn a_second_run_on_another_state_directory_with_the_same_ledger_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().canonicalize().unwrap();
    let var = root.join("var");
    std::fs::create_dir_all(&var).unwrap();
    std::os::unix::fs::symlink(&var, root.join("link")).unwrap();
    let line = "path = \"ledger.db\"          # relative: in the state directory";
    let text = include_str!("../config/sim.toml");
    assert!(
        text.contains(line),
        "config/sim.toml's [ledger] path changed"
    );
    let station = |name: &str, db: &std::path::Path| {
        let cfg = root.join(name);
        let t = text.replace(line, &format!("path = {:?}", db.to_str().unwrap()));
        std::fs::write(&cfg, t).unwrap();
        cfg
    };
    let first_cfg = station("first.toml", &var.join("ledger.db"));
    let second_cfg = station("second.toml", &root.join("link/ledger.db"));
    let (mut first, mut lines) = start(
        &["run", "--config", first_cfg.to_str().unwrap()],
        root.join("a"),
    );
    wait_for(&mut lines, "feed hold started");
    let (err, rest) = refused_beside(
        &mut first,
        lines,
        bin()
            .args(["run", "--duration", "2", "--config"])
            .arg(&second_cfg)
            .env("FEEDSTATION_STATE_DIR", root.join("b")),
    );
    for part in [
        format!("pid {}", first.id()),
        root.join("link/ledger.db").display().to_string(),
        var.join("ledger.db.lock").display().to_string(),
    ] {
        assert!(err.contains(&part), "no {part:?} in {err}");
    }
    assert!(!err.contains("recorded as interrupted"), "{err}");
    assert!(
        !rest.iter().any(|l| l.contains("LedgerFailed")),
        "{rest:#?}"
    );
    let f = feeds(Some(&first_cfg), &root.join("a"));
    assert_eq!(f.len(), 1, "{f:?}");
    assert_ne!(f[0]["outcome"], "interrupted", "{f:?}");
    // Once the first has stopped, the ledger is free again.
    let third = bin()
        .args(["run", "--duration", "0.5", "--config"])
        .arg(&second_cfg)
        .env("FEEDSTATION_STATE_DIR", root.join("b"))
        .output()
        .unwrap();
    assert!(
        third.status.success(),
        "{}",
        String::from_utf8_lossy(&third.stderr)
    );
}

/// The state letter of a process in /proc (`T`: stopped).
fn proc_state(pid: u32) -> char {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    // "pid (comm) S ...": the state follows the command's closing parenthesis.
    stat[stat.rfind(')').unwrap() + 1..]
        .trim_start()
        .chars()
        .next()
        .unwrap()
}

/// Ctrl-Z (SIGTSTP) in the terminal a station was started from does not suspend it: a
/// stopped controller leaves the drive where its last command put it, the baffle open and
/// the pellets flowing, until someone types `fg`. Before, the process stopped mid-feed.
#[test]
fn sigtstp_during_a_feed_does_not_suspend_the_station() {
    let dir = tempfile::tempdir().unwrap();
    let (mut child, mut lines) = start(&["run"], dir.path());
    let pid = child.id();
    wait_for(&mut lines, "feed hold started");
    let kill = |sig: &str| {
        assert!(
            Command::new("kill")
                .args([sig, &pid.to_string()])
                .status()
                .unwrap()
                .success()
        )
    };
    kill("-TSTP");
    std::thread::sleep(Duration::from_millis(1000));
    let state = proc_state(pid);
    kill("-CONT");
    kill("-TERM");
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    assert!(child.wait().unwrap().success(), "{rest:#?}");
    assert_ne!(state, 'T', "the station was suspended mid-feed");
    assert!(rest.iter().any(|l| l.contains("SIGTSTP")), "{rest:#?}");
    let f = feeds(None, dir.path());
    assert_eq!(f.len(), 1, "{f:?}");
    assert_eq!(f[0]["outcome"], "completed", "{f:?}");
}

/// A `--record` trace whose writing fails during the run (here its reader goes away; a
/// full disk does the same) ends the run with an error naming the trace. Before, the run
/// ended with success and the trace, cut short like a killed station's, replayed without
/// complaint up to where it failed: a researcher took a third of the run for all of it.
#[test]
fn a_trace_that_could_not_be_written_to_its_end_fails_the_run() {
    use std::io::Read;
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("trace.fifo");
    assert!(
        Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    let at = fifo.clone();
    let reader = std::thread::spawn(move || {
        // The header, then the reader goes away: the writer's next write fails.
        let mut f = std::fs::File::open(&at).unwrap();
        let mut first = [0u8; 256];
        f.read_exact(&mut first).unwrap();
    });
    let out = bin()
        .args(["run", "--duration", "3", "--record", fifo.to_str().unwrap()])
        .env("FEEDSTATION_STATE_DIR", dir.path())
        .output()
        .unwrap();
    reader.join().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("trace write failed"), "{err}");
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&format!("error: trace {}", fifo.display())),
        "{err}"
    );
}

/// A pellet jams under the baffle during the first feed (the plant's script): the station
/// stops on SIGTERM with the baffle held open above its seat. The run ended with success
/// ("final state off"), which systemd records as a clean stop; it now fails (exit 2) and
/// says what it last read of the baffle, after the summary.
#[test]
fn a_stop_with_the_baffle_not_confirmed_closed_fails_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim.toml"))
        .unwrap()
        + "\n[[plant.script]]\nat_s = 0.5\naction = \"jam_baffle\"\nat_mm = 10.0\n";
    let cfg = dir.path().join("station.toml");
    std::fs::write(&cfg, text).unwrap();
    let (child, mut lines) = start(
        &["run", "--config", cfg.to_str().unwrap()],
        dir.path().join("state"),
    );
    // The close stalls on the jam and the drive trips its following-error alarm (AL.52)
    // once its command is 1 mm below the jam, before the program's move time-out (before
    // the drive had the alarm, the closing move timed out: `MoveTimeout`).
    wait_for(&mut lines, "AL.52 error excessive");
    let st = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", rest.join("\n"));
    let last = rest.last().map(String::as_str).unwrap_or_default();
    assert!(
        last.contains("the baffle was not confirmed closed when the station stopped")
            && last.contains("last read at 10.00 mm with the home switch open"),
        "{rest:#?}"
    );
    assert!(
        rest.iter().any(|l| l.contains("feeds completed")),
        "the summary is logged: {rest:#?}"
    );
}

/// A station stopped during its start-up reference run, with the baffle left well open (a
/// crash mid-feed, the drive's reference lost with it): the reference run drives it down
/// at the home speed for longer than the stop may take, so the stop times out with the
/// baffle still above its seat. Before, the run ended with success (the baffle was never
/// read while the drive was referenced, so it counted as "not opened in this run") although
/// the daemon had logged "baffle not confirmed closed before the shutdown timeout".
#[test]
fn a_stop_that_times_out_in_the_reference_run_fails_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim.toml"))
        .unwrap()
        .replace(
            "shutdown_timeout_ms = 5000.0",
            "shutdown_timeout_ms = 500.0",
        )
        .replace("\n[plant]\n", "\n[plant]\nstart_position_mm = 35.0\n");
    let cfg = dir.path().join("station.toml");
    std::fs::write(&cfg, text).unwrap();
    let out = bin()
        .args([
            "run",
            "--config",
            cfg.to_str().unwrap(),
            "--duration",
            "0.3",
        ])
        .env("FEEDSTATION_STATE_DIR", dir.path().join("state"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("baffle not confirmed closed before the shutdown timeout"),
        "{err}"
    );
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("the baffle was not confirmed closed when the station stopped"),
        "{err}"
    );
}

/// Runs `second` beside the running station `first` (its log `lines`), then stops `first`,
/// which must end well, and checks that `second` was refused (exit 2). `second`'s standard
/// error and what `first` logged after it.
fn refused_beside(
    first: &mut std::process::Child,
    lines: std::io::Lines<BufReader<std::process::ChildStderr>>,
    second: &mut Command,
) -> (String, Vec<String>) {
    let out = second.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    Command::new("kill")
        .args(["-TERM", &first.id().to_string()])
        .status()
        .unwrap();
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    assert!(first.wait().unwrap().success(), "{rest:#?}");
    assert_eq!(out.status.code(), Some(2), "{err}");
    (err, rest)
}

/// The binary, run as another user (nobody, with `setpriv` from util-linux, which Debian
/// always has) if this process is root; else as this user. Root would write any file, so
/// the "may not write the lock file" tests need another user; missing `setpriv` as root is
/// a failure, not a skip.
fn as_another_user(root: bool) -> Command {
    if !root {
        return bin();
    }
    assert!(
        Command::new("setpriv").arg("--help").output().is_ok(),
        "running as root: these tests need setpriv (util-linux) to run as another user"
    );
    let mut c = Command::new("setpriv");
    c.args(["--reuid=65534", "--regid=65534", "--clear-groups"])
        .arg(env!("CARGO_BIN_EXE_feedstation"));
    c
}

/// The same second run by a user who may read the state directory but not write it (a
/// technician beside the service, whose user owns the directory and its lock file) is
/// refused too. Before, the lock file could not be opened for writing, so the run went on
/// without the lock ("running without it"), homed and ran beside the station (on a bus
/// station, driving the same devices). As root the second run is made another user's with
/// `setpriv`; otherwise the lock file is made read-only.
#[test]
fn a_second_run_by_a_user_who_cannot_write_the_lock_file_is_refused() {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let dir = tempfile::tempdir().unwrap();
    // Made by this process: root's if it runs as root.
    let root = dir.path().metadata().unwrap().uid() == 0;
    std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
    let (mut first, mut lines) = start(&["run"], dir.path());
    wait_for(&mut lines, "station running");
    let lock = dir.path().join("feedstation.lock");
    std::fs::set_permissions(&lock, std::fs::Permissions::from_mode(0o444)).unwrap();
    let mut second = as_another_user(root);
    let (err, _) = refused_beside(
        &mut first,
        lines,
        second
            .args(["run", "--duration", "1"])
            .env("FEEDSTATION_STATE_DIR", dir.path()),
    );
    assert!(
        err.contains("another feedstation") && err.contains(&format!("pid {}", first.id())),
        "{err}"
    );
}

/// A second station by a user who may not write the ledger's lock file (a technician's
/// station file naming the service's ledger, run with a state directory of the
/// technician's own) is refused too: the ledger's lock is taken through a read-only
/// descriptor, as the state directory's is. As root the second run is made another user's
/// with `setpriv`; otherwise the lock file is made read-only.
#[test]
fn a_second_station_by_a_user_who_cannot_write_the_ledgers_lock_file_is_refused() {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().metadata().unwrap().uid() == 0;
    std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
    let service = dir.path().join("service");
    let own = dir.path().join("own");
    std::fs::create_dir_all(&own).unwrap();
    std::fs::set_permissions(&own, std::fs::Permissions::from_mode(0o777)).unwrap();
    let line = "path = \"ledger.db\"          # relative: in the state directory";
    let db = service.join("ledger.db");
    let text = include_str!("../config/sim.toml")
        .replace(line, &format!("path = {:?}", db.to_str().unwrap()));
    let cfg = dir.path().join("station.toml");
    std::fs::write(&cfg, text).unwrap();
    std::fs::set_permissions(&cfg, std::fs::Permissions::from_mode(0o644)).unwrap();
    let (mut first, mut lines) = start(&["run", "--config", cfg.to_str().unwrap()], &service);
    wait_for(&mut lines, "station running");
    let lock = service.join("ledger.db.lock");
    std::fs::set_permissions(&lock, std::fs::Permissions::from_mode(0o444)).unwrap();
    let mut second = as_another_user(root);
    let (err, _) = refused_beside(
        &mut first,
        lines,
        second
            .args(["run", "--duration", "1", "--config"])
            .arg(&cfg)
            .env("FEEDSTATION_STATE_DIR", &own),
    );
    assert!(
        err.contains("is using ledger") && err.contains(&format!("pid {}", first.id())),
        "{err}"
    );
}

/// A kill in maintenance with the baffle jogged up (no feed open, so the ledger has nothing
/// to recover): the run leaves its baffle marker in the state directory, naming the jog, and
/// the next start says so, homes, and takes the marker away. Before session 53 nothing told
/// the next run the baffle might stand open: with the drive unreachable it ended as a clean
/// stop (`daemon::tests::a_marker_left_by_a_previous_run_needs_the_baffle_read_closed`).
/// A jog up and back down in maintenance: the station logs the feed the jog let out of the
/// hopper, the summary counts it apart from the feeds, and the learned state saved at once
/// (a crash keeps it) has it in the fill term's mass dispensed. No ledger row.
#[test]
fn a_jog_s_discharge_is_logged_summed_and_saved_in_the_fill_term() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("jog.toml");
    std::fs::write(
        &cfg,
        include_str!("../config/sim.toml")
            .replace("first_arrival_s = 2.0", "first_arrival_s = 1e9")
            + "\n[[plant.script]]\nat_s = 1.0\naction = \"auto_mode\"\non = false\n\
               \n[[plant.script]]\nat_s = 1.5\naction = \"jog_up\"\non = true\n\
               \n[[plant.script]]\nat_s = 2.7\naction = \"jog_up\"\non = false\n\
               \n[[plant.script]]\nat_s = 3.0\naction = \"jog_down\"\non = true\n",
    )
    .unwrap();
    let out = bin()
        .args(["run", "--duration", "7", "--config", cfg.to_str().unwrap()])
        .env("FEEDSTATION_STATE_DIR", dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let line = stderr
        .lines()
        .find(|l| l.contains("outside a feed"))
        .unwrap_or_else(|| panic!("no discharge logged: {stderr}"));
    assert!(line.contains("cause=\"a jog in maintenance\""), "{line}");
    let logged: f64 = line
        .split("estimated_g=\"")
        .nth(1)
        .and_then(|r| r.split('"').next())
        .and_then(|g| g.parse().ok())
        .unwrap_or_else(|| panic!("{line}"));
    assert!(logged > 10.0, "{line}");
    assert!(
        stdout.contains(&format!("{logged:.1} g outside feeds"))
            && stdout.contains("0 feeds completed"),
        "{stdout}"
    );
    let learned: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("learned.json")).unwrap())
            .unwrap();
    let fill = learned["hopper"]["dispensed_g"].as_f64().unwrap();
    assert!((fill - logged).abs() < 0.1, "{fill} vs {logged}: {learned}");
    assert!(feeds(Some(&cfg), dir.path()).is_empty());
}

#[test]
fn sigkill_in_a_jog_leaves_the_baffle_marker_for_the_next_start() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state");
    let no_animals = include_str!("../config/sim.toml")
        .replace("first_arrival_s = 2.0", "first_arrival_s = 1e9");
    let jog = dir.path().join("jog.toml");
    std::fs::write(
        &jog,
        no_animals.clone()
            + "\n[[plant.script]]\nat_s = 1.0\naction = \"auto_mode\"\non = false\n\
               \n[[plant.script]]\nat_s = 1.5\naction = \"jog_up\"\non = true\n",
    )
    .unwrap();
    let plain = dir.path().join("plain.toml");
    std::fs::write(&plain, &no_animals).unwrap();
    let marker = state.join("baffle-unconfirmed");

    let (mut child, _lines) = start(&["run", "--config", jog.to_str().unwrap()], &state);
    let t0 = Instant::now();
    let text = loop {
        let text = std::fs::read_to_string(&marker).unwrap_or_default();
        if text.contains("a jog in maintenance") {
            break text;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no jog in the marker: {text:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(
        text.starts_with("since ") && text.contains(&format!("pid {}", child.id())),
        "{text}"
    );
    // Let the jog lift the baffle a little, then kill the station.
    std::thread::sleep(Duration::from_millis(300));
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    assert!(marker.exists(), "the kill took the marker away");
    assert!(
        feeds(Some(&plain), &state).is_empty(),
        "a feed in a run without animals"
    );

    let (mut child, mut lines) = start(&["run", "--config", plain.to_str().unwrap()], &state);
    let seen = wait_for(&mut lines, "reference run done");
    assert!(
        seen.iter().any(|l| l
            .contains("a previous run ended with the baffle not confirmed closed (since ")
            && l.contains("a jog in maintenance")),
        "{seen:#?}"
    );
    // Read closed by the reference run: the marker goes within a few scans.
    let t0 = Instant::now();
    while marker.exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "marker still there after the reference run"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(child.wait().unwrap().success());
    assert!(!marker.exists());
}

/// The start logs each roster change once: the first run on a new ledger adds every animal
/// of the station file's roster (config/sim.toml's `[[animal]]`, the ledger's roster seed as
/// well); a second run on the same ledger has none; a ration changed in the file is named
/// with the old and the new, once.
#[test]
fn the_start_logs_the_roster_changes_once() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("station.toml");
    std::fs::write(&cfg, include_str!("../config/sim.toml")).unwrap();
    let run = || {
        run_ok(
            &["run", "--duration", "1", "--config", cfg.to_str().unwrap()],
            dir.path(),
        )
    };
    let first = run();
    assert!(
        first.contains("roster: tag 300 (") && first.contains("added to the station's roster"),
        "{first}"
    );
    let second = run();
    assert!(!second.contains("roster: tag"), "{second}");
    let file = include_str!("../config/sim.toml");
    assert_eq!(
        file.matches("ration_g = 300.0").count(),
        1,
        "the lamb's ration"
    );
    std::fs::write(&cfg, file.replace("ration_g = 300.0", "ration_g = 350.0")).unwrap();
    let third = run();
    assert!(
        third.contains("roster: tag 300 (lamb-300) changed: ration_g 300 g -> 350 g"),
        "{third}"
    );
    assert_eq!(third.matches("roster: tag").count(), 1, "{third}");
    assert!(!run().contains("roster: tag"));
}

/// A ledger file with another hard link is said at the start: the lock beside its
/// canonical path does not see a station that names it by the other link.
#[test]
fn a_hard_linked_ledger_is_warned_about() {
    let dir = tempfile::tempdir().unwrap();
    let run = || run_ok(&["run", "--duration", "1"], dir.path());
    assert!(!run().contains("hard links"));
    let db = dir.path().join("ledger.db");
    assert!(db.exists(), "the simulated default's ledger");
    std::fs::hard_link(&db, dir.path().join("other.db")).unwrap();
    let second = run();
    assert!(
        second.contains("the ledger file has other hard links") && second.contains("links=2"),
        "{second}"
    );
}

/// The log as a technician reads it: the e-stop's alarm line says what to do, a reset
/// pressed while it is held is a warning that says why it was refused, a feed that the
/// meal window's share trims below the roster's ration says so and names the window, with
/// its figures at 0.1 g. Before, the alarm had no remedy, the refusal was `event=Reset { accepted: false
/// }` and the trimmed feed logged `target_g=` with every digit and no word of the trim.
#[test]
fn the_log_says_what_to_do_why_a_reset_was_refused_and_that_a_feed_was_trimmed() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("station.toml");
    // The lamb with a roster ration above her daily allowance: the allowance trims it.
    let file = include_str!("../config/sim.toml")
        .replace("ration_g = 300.0", &format!("ration_g = {BIG_RATION_G:.1}"))
        + "\n[[plant.script]]\nat_s = 4.0\naction = \"press_estop\"\n\
           \n[[plant.script]]\nat_s = 5.0\naction = \"press_reset\"\n\
           \n[[plant.script]]\nat_s = 6.0\naction = \"release_estop\"\n";
    std::fs::write(&cfg, file).unwrap();
    let out = bin()
        .args(["run", "--duration", "8", "--config", cfg.to_str().unwrap()])
        .env("FEEDSTATION_STATE_DIR", dir.path())
        .env("RUST_LOG", "info")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    let line = |what: &str| {
        stderr
            .lines()
            .find(|l| l.contains(what))
            .unwrap_or_else(|| panic!("no {what:?} in {stderr}"))
            .to_string()
    };
    let alarm = line("EstopPressed");
    assert!(
        alarm.contains("remedy=\"release the emergency stop, then press reset\""),
        "{alarm}"
    );
    let refused = line("reset refused");
    assert!(
        refused.contains("WARN")
            && refused.contains("cause=\"the emergency stop is still pressed: release it"),
        "{refused}"
    );
    // Released at 6 s: the log says a reset now clears it (before, nothing did).
    let ready = line("the cause is gone: press reset");
    assert!(ready.contains("EstopPressed"), "{ready}");
    let start = line("feed start");
    assert!(
        start.contains("trimmed below the ration") && start.contains("ration_g=\"2000.0\""),
        "{start}"
    );
    // Which of the allowance's limits trimmed it, with its figures (before session 55 the
    // line said "the window's share or the day's allowance, whichever is less").
    assert!(
        start.contains("by the allowance: meal '") && start.contains("g left of its"),
        "{start}"
    );
    let target = start
        .split("target_g=")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .unwrap()
        .trim_matches('"');
    assert!(
        target.split_once('.').is_some_and(|(_, d)| d.len() == 1),
        "target_g not at 0.1 g: {start}"
    );
    assert!(target.parse::<f64>().unwrap() < BIG_RATION_G, "{start}");
}

/// A lamb's ration above her daily allowance (about 820 g in sim.toml).
const BIG_RATION_G: f64 = 2000.0;

/// A scan starved for 10 s of a 60 s window (the process stopped) is warned about at the
/// window's end, with the periods missed; before, lateness showed only in the exit summary.
#[test]
fn a_scan_that_runs_late_is_warned_about_while_it_runs() {
    let dir = tempfile::tempdir().unwrap();
    let (mut child, mut lines) = start(&["run", "--duration", "75"], dir.path());
    wait_for(&mut lines, "station running");
    std::thread::sleep(Duration::from_secs(3));
    let pid = child.id().to_string();
    assert!(
        Command::new("kill")
            .args(["-STOP", &pid])
            .status()
            .unwrap()
            .success()
    );
    std::thread::sleep(Duration::from_secs(10));
    assert!(
        Command::new("kill")
            .args(["-CONT", &pid])
            .status()
            .unwrap()
            .success()
    );
    let t0 = Instant::now();
    let mut seen = Vec::new();
    let warned = loop {
        let l = lines.next().expect("log ended").unwrap();
        if l.contains("the scan ran late") {
            break l;
        }
        seen.push(l);
        assert!(t0.elapsed() < Duration::from_secs(70), "{seen:#?}");
    };
    assert!(warned.contains("WARN"), "{warned}");
    // About 10 000 of 60 000 periods: at least 8 000 (the stop's own ends are not exact).
    let missed: u64 = warned
        .split("missed=")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{warned}"));
    assert!(missed >= 8_000, "{warned}");
    let _ = child.kill();
    let _ = child.wait();
}
