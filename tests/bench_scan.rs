//! `feedstation bench scan` measures the scan on the simulated plant, whatever the station
//! file's `station.io` says: given a field-bus station's file it must not open the file's
//! lines and command the real reader, drive and I/O module; and a run longer than the
//! monotonic clock can count is refused, not a panic. Also `bench accuracy --json --seeds`,
//! which must print one JSON document.

mod common;

use std::process::Command;

/// A bus station's file: the benchmark runs the simulated plant and nothing connects to the
/// file's Modbus line. Before, it ran the daemon on the file's bus: on a station PC it would
/// have enabled the real drive and homed and fed over the station's own RS-485 line.
#[test]
fn bench_scan_on_a_bus_station_file_runs_the_simulated_plant_not_the_bus() {
    let dir = tempfile::tempdir().unwrap();
    let devices = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    devices.set_nonblocking(true).unwrap();
    let addr = devices.local_addr().unwrap().to_string();
    let path = dir.path().join("station.toml");
    std::fs::write(&path, common::tcp_line(common::bus_station_text(), &addr)).unwrap();
    let check = Command::new(env!("CARGO_BIN_EXE_feedstation"))
        .args(["check", "--config", path.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );
    let out = Command::new(env!("CARGO_BIN_EXE_feedstation"))
        .args(["bench", "scan", "--seconds", "1", "--json"])
        .args(["--config", path.to_str().unwrap()])
        .env("TMPDIR", dir.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    match devices.accept() {
        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
        Ok((_, peer)) => panic!("the benchmark connected to the station's bus ({peer}): {stderr}"),
        Err(e) => panic!("{e}"),
    }
    assert!(!stderr.contains("fieldbus"), "{stderr}");
}

/// A run longer than the monotonic clock can count is refused with a message, not a panic
/// ("baseline loop: task 3 panicked with message \"overflow when adding duration to
/// instant\"" and a backtrace before).
#[test]
fn bench_scan_refuses_a_run_the_clock_cannot_count() {
    let out = Command::new(env!("CARGO_BIN_EXE_feedstation"))
        .args(["bench", "scan", "--seconds", "1e19"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(stderr.contains("--seconds"), "{stderr}");
}

/// `bench accuracy --json --seeds` prints one JSON document, the seeds' figures in it.
/// Before, the seeds' table followed the JSON as text, so the output did not parse.
#[test]
fn bench_accuracy_json_with_seeds_is_one_json_document() {
    let out = Command::new(env!("CARGO_BIN_EXE_feedstation"))
        .args(["bench", "accuracy", "--mode", "timed", "--feeds", "11"])
        .args(["--json", "--seeds", "1,2"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)));
    assert_eq!(v["modes"][0]["mode"], "timed", "{v}");
    let seeds = &v["seeds"];
    assert_eq!(seeds["plant_seeds"], serde_json::json!([1, 2]), "{v}");
    let timed = &seeds["modes"][0];
    assert_eq!(timed["mode"], "timed", "{v}");
    let per_seed = timed["after_first_ten_pct"].as_array().unwrap();
    assert_eq!(per_seed.len(), 2, "{v}");
    assert!(per_seed.iter().all(|p| p.as_f64().is_some()), "{v}");
    assert!(timed["median_pct"].as_f64().is_some(), "{v}");
}
