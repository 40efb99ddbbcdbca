//! The `--record` writer over a long idle stretch: the scan only queues, a quiet run is
//! written in bounded lines as it goes (not held until the next change), the file is flushed
//! within a second, and the replay is still exact.

mod common;

use feedstation::sim::Lockstep;
use feedstation::trace::{QUIET_CHUNK, Trace, replay};
use std::path::Path;

fn station(path: &Path, first_arrival_s: f64) -> Lockstep {
    common::recording_station(path, first_arrival_s, "<idle>")
}

#[test]
fn a_long_idle_stretch_is_written_in_bounded_lines_and_replays_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("idle.jsonl");
    let mut ls = station(&path, 40.0);
    // 40 s idle, then a feed.
    ls.run_for(45.0);
    let scans = (45.0 * 1000.0 / ls.period_ms).round() as usize;
    drop(ls.stop_recording());
    let live = ls.commands.clone();
    assert!(
        live.len() >= 3,
        "home, open and close expected: {}",
        live.len()
    );

    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<&str> = text.lines().skip(1).collect();
    let quiet_lines = lines
        .iter()
        .filter(|l| l.starts_with("{\"quiet_ns\""))
        .count();
    // The idle stretch went out as it ran, in lines of QUIET_CHUNK times at most.
    assert!(quiet_lines >= 35, "{quiet_lines} quiet lines");
    let longest = lines.iter().map(|l| l.len()).max().unwrap();
    assert!(
        longest <= QUIET_CHUNK * 24 + 4096,
        "a line of {longest} bytes"
    );

    let trace = Trace::load(&path).unwrap();
    assert_eq!(trace.dropped, 0);
    // Every scan is in the trace, once.
    assert_eq!(common::scan_times(&trace).len(), scans);
    let recorded = trace.recorded_commands();
    let at: Vec<_> = live.iter().map(|c| (c.t_ms, c.command)).collect();
    assert_eq!(recorded, at);
    assert_eq!(replay(&trace).unwrap(), recorded);
}

#[test]
fn the_file_is_flushed_within_a_second_while_the_writer_runs() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("flush.jsonl");
    let mut ls = station(&path, 40.0);
    ls.run_for(0.5);
    std::thread::sleep(std::time::Duration::from_millis(1500));
    // Still recording: what the scans queued is on disk, quiet times included.
    let trace = Trace::load(&path).unwrap();
    assert_eq!(common::scan_times(&trace).len(), 500);
    drop(ls.stop_recording());
}

/// By hand: `FEEDSTATION_TRACE=path cargo test --test trace_writer -- --ignored` replays a
/// recorded trace and checks it is exact.
#[test]
#[ignore = "a tool run by hand, not a check: needs FEEDSTATION_TRACE=<recorded trace>"]
fn a_trace_named_in_the_environment_replays_exactly() {
    let path = std::env::var_os("FEEDSTATION_TRACE").expect("FEEDSTATION_TRACE");
    let trace = Trace::load(Path::new(&path)).unwrap();
    assert_eq!(trace.dropped, 0);
    let recorded = trace.recorded_commands();
    assert_eq!(replay(&trace).unwrap(), recorded);
    println!(
        "{} records, {} commands: exact",
        trace.records.len(),
        recorded.len()
    );
}

#[test]
fn a_trace_cut_short_by_a_kill_loads_without_its_last_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cut.jsonl");
    let mut ls = station(&path, 3.0);
    ls.run_for(6.0);
    drop(ls.stop_recording());
    let full = Trace::load(&path).unwrap();
    assert_eq!(full.truncated, None);
    let text = std::fs::read_to_string(&path).unwrap();
    // Cut the file in the middle of its last line, as a SIGKILL between flushes does.
    let cut = text.trim_end().rfind('\n').unwrap() + 20;
    std::fs::write(&path, &text[..cut]).unwrap();
    let trace = Trace::load(&path).unwrap();
    assert_eq!(trace.truncated, Some(text[..cut].lines().count()));
    let n = |t: &Trace| t.records.len() + t.trailing_quiet_ms.len();
    assert!(n(&trace) < n(&full));
    assert_eq!(replay(&trace).unwrap(), trace.recorded_commands());
    // A bad line before the last is still an error, with its line number.
    let lines: Vec<&str> = text.lines().collect();
    let mut broken = lines.clone();
    broken[2] = "{\"t_ms\": oops";
    std::fs::write(&path, broken.join("\n") + "\n").unwrap();
    let e = Trace::load(&path).unwrap_err().to_string();
    assert!(e.contains(":3:"), "{e}");
}
