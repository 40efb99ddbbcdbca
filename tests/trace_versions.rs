//! Trace versions: a version 3 trace keeps its quiet scans as nanosecond counts
//! (`quiet_ns` lines) and replays exactly; version 2 traces (quiet times as `quiet_ms`
//! lists of milliseconds, in the next record or in lines of their own), written here by the
//! version 2 encoder and by hand, still load and replay; a newer version or a bad
//! `quiet_ns` line is refused with its file and line; version 5's `io_ended` command without
//! its reason still loads.

mod common;

use feedstation::config;
use feedstation::trace::{Header, QUIET_CHUNK, Trace, VERSION, replay};
use plc::program::{Command, Learned};
use std::path::Path;

/// Records the simulated station (first animal at 3 s) for `seconds` of virtual time into
/// `path`; returns the live servo commands with their times.
fn record(path: &Path, seconds: f64) -> Vec<(f64, plc::image::ServoCommand)> {
    let mut ls = common::recording_station(path, 3.0, "<versions>");
    ls.run_for(seconds);
    drop(ls.stop_recording());
    ls.commands.iter().map(|c| (c.t_ms, c.command)).collect()
}

/// The version 2 encoder: the header marked version 2, each quiet run in `quiet_ms` lines
/// of [`QUIET_CHUNK`] times as it fills and the rest in its record's `quiet_ms`.
fn write_v2(t: &Trace, path: &Path) {
    let mut header = t.header.clone();
    header.version = 2;
    let mut lines = vec![serde_json::to_string(&header).unwrap()];
    let chunks = |q: &[f64], lines: &mut Vec<String>| {
        for c in q.chunks(QUIET_CHUNK) {
            lines.push(serde_json::json!({ "quiet_ms": c }).to_string());
        }
    };
    for r in &t.records {
        let full = r.quiet_ms.len() / QUIET_CHUNK * QUIET_CHUNK;
        chunks(&r.quiet_ms[..full], &mut lines);
        let mut r = r.clone();
        r.quiet_ms.drain(..full);
        lines.push(serde_json::to_string(&r).unwrap());
    }
    chunks(&t.trailing_quiet_ms, &mut lines);
    std::fs::write(path, lines.join("\n") + "\n").unwrap();
}

#[test]
fn a_version_3_trace_keeps_quiet_scans_as_nanosecond_lines_and_replays_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v3.jsonl");
    let live = record(&path, 8.0);
    assert!(live.len() >= 3, "home, open and close expected: {live:?}");

    let text = std::fs::read_to_string(&path).unwrap();
    let body: Vec<&str> = text.lines().skip(1).collect();
    assert!(
        body.iter().all(|l| !l.contains("\"quiet_ms\"")),
        "a v2 list"
    );
    let quiet_lines = body
        .iter()
        .filter(|l| l.starts_with("{\"quiet_ns\""))
        .count();
    assert!(quiet_lines >= 8, "{quiet_lines} quiet lines");

    let trace = Trace::load(&path).unwrap();
    assert_eq!(VERSION, 8); // versions 4 to 8 keep version 3's quiet lines
    assert_eq!(trace.header.version, VERSION);
    assert_eq!(common::scan_times(&trace).len(), 8000);
    assert_eq!(trace.recorded_commands(), live);
    assert_eq!(replay(&trace).unwrap(), live);
}

#[test]
fn a_version_2_trace_from_the_version_2_encoder_loads_and_replays_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let v3 = dir.path().join("v3.jsonl");
    // Past a QUIET_CHUNK of quiet scans before the first animal.
    let live = record(&v3, 8.0);
    let t3 = Trace::load(&v3).unwrap();
    assert!(
        t3.records.iter().any(|r| r.quiet_ms.len() > QUIET_CHUNK),
        "no quiet run longer than a line"
    );
    let v2 = dir.path().join("v2.jsonl");
    write_v2(&t3, &v2);
    let text = std::fs::read_to_string(&v2).unwrap();
    assert!(text.lines().any(|l| l.starts_with("{\"quiet_ms\":[")));
    assert!(!text.contains("quiet_ns"));

    let t2 = Trace::load(&v2).unwrap();
    assert_eq!(t2.header.version, 2);
    assert_eq!(common::scan_times(&t2), common::scan_times(&t3));
    assert_eq!(t2.records, t3.records);
    assert_eq!(t2.recorded_commands(), live);
    assert_eq!(replay(&t2).unwrap(), live);
}

/// A recorded scan in the format of versions 1 to 3, at `t_ms`, with `quiet` before it.
fn v2_record(t_ms: f64, quiet: &str) -> String {
    format!(
        r#"{{"t_ms":{t_ms:?},"wall_ms":1797142659686,"inputs":{{"di":[true,true,false,true,false,false,false,false,false],"tag":{{"seq":0,"words":[0,0,0,0],"id":0,"check_ok":false}},"servo":{{"position_pulses":0,"servo_on":false,"in_position":true,"homed":false,"moving":false,"alarm_code":0,"acked_seq":0}},"scale":{{"grams":0.0,"stable":true}},"links":{{"reader":true,"servo":true,"dio":true,"scale":true}}}},"outputs":{{"dq":[false,false,false,true],"servo":{{"seq":0,"kind":{{"kind":"none"}}}}}}{quiet}}}"#
    )
}

/// A header of `version` for the embedded simulated station.
fn header(version: u32) -> String {
    let loaded = config::parse(config::SIM_TOML, "<hand>", None).unwrap();
    serde_json::to_string(&Header {
        trace: "feedstation".into(),
        version,
        origin: "<hand>".into(),
        config_toml: config::SIM_TOML.into(),
        first_feed_id: 1,
        program: Some(loaded.program()),
        rates: Some(loaded.rates.clone()),
        learned: Some(Learned::default()),
        last_fed: None,
        fed_before: Vec::new(),
    })
    .unwrap()
}

#[test]
fn a_hand_written_version_2_trace_loads_and_replays() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("hand-v2.jsonl");
    let lines = [
        header(2),
        v2_record(0.5, ""),
        r#"{"quiet_ms":[1.5,2.500001]}"#.into(),
        v2_record(4.25, r#","quiet_ms":[3.2500000000000004]"#),
        r#"{"quiet_ms":[5.5,6.5]}"#.into(),
    ];
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    let t = Trace::load(&path).unwrap();
    assert_eq!(t.header.version, 2);
    assert_eq!(t.records.len(), 2);
    assert!(t.records[0].quiet_ms.is_empty());
    assert_eq!(t.records[1].quiet_ms, [1.5, 2.500001, 3.2500000000000004]);
    assert_eq!(t.records[1].t_ms, 4.25);
    assert_eq!(t.trailing_quiet_ms, [5.5, 6.5]);
    assert_eq!(t.dropped, 0);
    // Seven scans, nothing commanded yet (the drive is off).
    assert_eq!(replay(&t).unwrap(), []);
}

/// Version 5 recorded the daemon's `io_ended` command without its reason: such a trace
/// loads, with the reason empty, and replays (version 6 added `reason`, so that the program
/// reports it and the ledger records it).
#[test]
fn a_version_5_io_ended_command_without_a_reason_loads_and_replays() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v5.jsonl");
    let with_commands = |t_ms: f64, commands: &str| {
        let r = v2_record(t_ms, "");
        format!("{},\"commands\":{commands}}}", &r[..r.len() - 1])
    };
    let lines = [
        header(5),
        v2_record(0.5, ""),
        with_commands(1.5, r#"[{"command":"io_ended"},{"command":"shutdown"}]"#),
        v2_record(2.5, ""),
    ];
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    let t = Trace::load(&path).unwrap();
    assert_eq!(t.header.version, 5);
    assert_eq!(
        t.records[1].commands,
        [
            Command::IoEnded {
                reason: String::new()
            },
            Command::Shutdown
        ]
    );
    assert_eq!(t.recorded_commands(), replay(&t).unwrap());
    let verdict = feedstation::trace::verify(&t).unwrap();
    assert_eq!(verdict.first_difference, None, "{verdict:?}");
}

/// The error loading `path` (a panic if it loads).
fn refused(path: &Path) -> String {
    match Trace::load(path) {
        Ok(_) => panic!("{} loaded", path.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn a_newer_version_or_a_bad_quiet_ns_line_is_refused_with_its_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.jsonl");
    std::fs::write(&path, header(VERSION + 1) + "\n").unwrap();
    let e = refused(&path);
    assert!(e.contains(&format!("{}:1:", path.display())), "{e}");
    assert!(e.contains("newer"), "{e}");

    let lines = [
        header(VERSION),
        v2_record(0.5, ""),
        r#"{"quiet_ns":{"first":1500000,"step":1000000,"d":[0,3]}}"#.into(),
        r#"{"quiet_ns":{"first":-7}}"#.into(),
        v2_record(9.5, ""),
    ];
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    let e = refused(&path);
    assert!(e.contains(&format!("{}:4:", path.display())), "{e}");
    assert!(e.contains("quiet_ns"), "{e}");
    // Without the bad line: 1.5, 2.5 and 3.500003 ms, before the record.
    let good = [&lines[..3], &lines[4..]].concat();
    std::fs::write(&path, good.join("\n") + "\n").unwrap();
    let t = Trace::load(&path).unwrap();
    assert_eq!(t.records[1].quiet_ms, [1.5, 2.5, 3.500003]);
}
