//! Replays of recorded traces (`feedstation run --record`): the program, fed the recorded
//! inputs, acknowledgements and commands at the recorded scan times, must issue exactly the
//! recorded servo commands at exactly the recorded times.

use feedstation::trace::{Trace, replay, verify};
use plc::image::ServoCommandKind;
use std::path::Path;

fn check(path: &Path) -> usize {
    let trace = Trace::load(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    // Same commands, each in the same scan at the same floating-point time: the replay runs
    // at the recorded instants.
    let verdict = verify(&trace).unwrap();
    assert_eq!(
        verdict.first_difference,
        None,
        "{}: {verdict}",
        path.display()
    );
    verdict.recorded.len()
}

#[test]
fn recorded_traces_replay_exactly() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/traces");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let p = entry.unwrap().path();
        if p.extension().is_some_and(|e| e == "jsonl") {
            let commands = check(&p);
            assert!(commands >= 5, "{}: only {commands} commands", p.display());
            n += 1;
        }
    }
    assert!(n >= 1, "no traces in {}", dir.display());
}

#[test]
fn the_recorded_feed_opens_to_the_profile_and_holds_for_the_planned_time() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/traces/sim-two-feeds.jsonl");
    let trace = Trace::load(&p).unwrap();
    let cmds = trace.recorded_commands();
    // Home first, then open to 28 mm (2800 pulses) for the lamb.
    assert!(matches!(cmds[0].1.kind, ServoCommandKind::Home { .. }));
    let open = cmds
        .iter()
        .position(|c| {
            matches!(
                c.1.kind,
                ServoCommandKind::MoveAbs {
                    target_pulses: 2800,
                    ..
                }
            )
        })
        .expect("an opening move");
    let close = &cmds[open + 1];
    assert!(matches!(
        close.1.kind,
        ServoCommandKind::MoveAbs {
            target_pulses: 0,
            ..
        }
    ));
    // Close - open = opening stroke (0.19 s) + hold (358.8 ms for 300 g) + the scans that
    // notice in-position and hold end (a few ms on a loaded machine).
    let dt = close.0 - cmds[open].0;
    assert!(dt > 190.0 + 358.8 && dt < 190.0 + 358.8 + 30.0, "{dt}");
}

#[test]
fn a_tampered_trace_is_detected() {
    // The replay check can fail: shift one recorded input and the commands change.
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/traces/sim-two-feeds.jsonl");
    let mut trace = Trace::load(&p).unwrap();
    for r in trace.records.iter_mut() {
        // Pretend the drive never reports in-position: the hold never starts.
        r.inputs.servo.in_position = false;
    }
    let replayed = replay(&trace).unwrap();
    assert_ne!(replayed, trace.recorded_commands());
}

/// `feedstation replay FILE`'s output.
fn replay_of(file: &Path) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_feedstation"))
        .arg("replay")
        .arg(file)
        .output()
        .unwrap()
}

/// `feedstation replay FILE` (the README calls a recorded trace replayable; before, only
/// the library and these tests could replay one): the shipped trace replays, and a copy in
/// which the drive never reports in position is refused, naming the first difference (exit
/// status 1; a file that is no trace, 2).
#[test]
fn the_replay_command_checks_a_trace_and_names_the_first_difference() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/traces/sim-two-feeds.jsonl");
    let out = replay_of(&p);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("the replay issued the") && stdout.contains("recorded servo commands"),
        "{stdout}"
    );
    assert!(!stdout.contains("cut short"), "{stdout}");
    let dir = tempfile::tempdir().unwrap();
    // Cut in the middle of its last line (a kill between flushes): it replays, and says that
    // the line was left out (before session 52 it said nothing).
    let text = std::fs::read_to_string(&p).unwrap();
    let cut = text.trim_end().rfind('\n').unwrap() + 20;
    let cut_path = dir.path().join("cut.jsonl");
    std::fs::write(&cut_path, &text[..cut]).unwrap();
    let out = replay_of(&cut_path);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let last = text[..cut].lines().count();
    assert!(
        stdout.contains(&format!("cut.jsonl:{last}: the last line was cut short")),
        "{stdout}"
    );
    let tampered = dir.path().join("tampered.jsonl");
    let text = std::fs::read_to_string(&p).unwrap();
    std::fs::write(
        &tampered,
        text.replace("\"in_position\":true", "\"in_position\":false"),
    )
    .unwrap();
    let out = replay_of(&tampered);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("the replay differs at servo command"),
        "{stderr}"
    );
    // A file that is no trace: 2, not 1.
    let out = replay_of(&dir.path().join("missing.jsonl"));
    assert_eq!(out.status.code(), Some(2));
}

/// A trace with its header only (a station stopped within a second of `--record`, before
/// the writer's first flush) has nothing to replay: refused, where zero commands replayed
/// against zero recorded used to pass.
#[test]
fn a_trace_without_a_scan_is_refused_not_passed() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/traces/sim-two-feeds.jsonl");
    let dir = tempfile::tempdir().unwrap();
    let header = dir.path().join("header-only.jsonl");
    let text = std::fs::read_to_string(&p).unwrap();
    std::fs::write(&header, format!("{}\n", text.lines().next().unwrap())).unwrap();
    let trace = Trace::load(&header).unwrap();
    let e = verify(&trace).unwrap_err().to_string();
    assert!(e.contains("nothing to replay"), "{e}");
}
