//! A `--record` trace replays on its own: the learned state the daemon loaded from
//! `learned.json` and the rate table of a relative `feed.rates_file` are in the header, and
//! the replay reads no file but the trace (run from another working directory, with the
//! files gone).

use feedstation::trace::{Trace, replay};
use plc::program::Learned;
use std::path::Path;
use std::process::Command;

/// Runs the binary for `seconds` with `config` and the state directory `state`, recording
/// into `trace`; the working directory is `cwd`.
fn run_recorded(config: &Path, state: &Path, trace: &Path, cwd: &Path, seconds: u32) {
    let out = Command::new(env!("CARGO_BIN_EXE_feedstation"))
        .args(["run", "--config"])
        .arg(config)
        .arg("--record")
        .arg(trace)
        .args(["--duration", &seconds.to_string()])
        .env("FEEDSTATION_STATE_DIR", state)
        .current_dir(cwd)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The embedded simulated station with `edit` applied to its text.
fn sim_config(edit: impl Fn(String) -> String) -> String {
    let text = edit(feedstation::config::SIM_TOML.to_string());
    assert_ne!(
        text,
        feedstation::config::SIM_TOML,
        "the edit changed nothing"
    );
    text
}

/// Asserts the replay issues exactly the recorded commands, at exactly the recorded times,
/// and that the run fed (home, open, close at least).
fn assert_exact(trace: &Trace) {
    let recorded = trace.recorded_commands();
    assert!(recorded.len() >= 3, "only {} commands", recorded.len());
    assert_eq!(replay(trace).unwrap(), recorded);
}

#[test]
fn a_learning_run_replays_with_the_learned_state_it_started_with() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state");
    std::fs::create_dir(&state).unwrap();
    // A class factor far from 1: the hold differs from the table's by ~7 %.
    let mut learned = Learned::default();
    learned.rate_factor.insert("A@28.0mm".into(), 1.08);
    std::fs::write(
        state.join("learned.json"),
        serde_json::to_vec(&learned).unwrap(),
    )
    .unwrap();
    let config = dir.path().join("learn.toml");
    std::fs::write(
        &config,
        sim_config(|t| t.replace("mode = \"timed\"", "mode = \"learning\"")),
    )
    .unwrap();
    let trace_path = dir.path().join("learn.jsonl");
    run_recorded(&config, &state, &trace_path, dir.path(), 5);
    // The replay must not find the file: the header has the state.
    std::fs::remove_dir_all(&state).unwrap();

    let trace = Trace::load(&trace_path).unwrap();
    assert_eq!(trace.header.version, feedstation::trace::VERSION);
    assert_eq!(
        trace.header.learned.as_ref().unwrap().rate_factor["A@28.0mm"],
        1.08
    );
    assert_exact(&trace);
    // What a replay with the default state did before: the hold, so the close, differs.
    let mut fresh = trace.clone();
    fresh.header.learned = None;
    assert_ne!(replay(&fresh).unwrap(), trace.recorded_commands());
}

#[test]
fn a_relative_rates_file_is_in_the_trace_and_replays_from_another_directory() {
    let dir = tempfile::tempdir().unwrap();
    let cfg_dir = dir.path().join("cfg");
    std::fs::create_dir(&cfg_dir).unwrap();
    let name = "rates-trace-selfcontained.toml";
    let paper = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/rates-paper.toml");
    std::fs::copy(&paper, cfg_dir.join(name)).unwrap();
    let config = cfg_dir.join("station.toml");
    std::fs::write(
        &config,
        sim_config(|t| {
            t.replace(
                "slope_deg = 63.0\n",
                &format!("slope_deg = 63.0\nrates_file = \"{name}\"\n"),
            )
        }),
    )
    .unwrap();
    let state = dir.path().join("state");
    let trace_path = dir.path().join("rates.jsonl");
    // Run from the state's parent, not the configuration's directory.
    run_recorded(&config, &state, &trace_path, dir.path(), 4);
    let table = rates::RateTable::load(&cfg_dir.join(name)).unwrap();
    // Gone from disk, and the test's working directory (the package) has no such file.
    std::fs::remove_dir_all(&cfg_dir).unwrap();
    assert!(!Path::new(name).exists());

    let trace = Trace::load(&trace_path).unwrap();
    assert_eq!(trace.header.rates.as_ref(), Some(&table));
    assert_exact(&trace);
    // A trace without the table (version 1) still looks the file up, and fails here.
    let mut v1 = trace.clone();
    v1.header.program = None;
    v1.header.rates = None;
    let e = replay(&v1).unwrap_err().to_string();
    assert!(e.contains("rates_file"), "{e}");
}
