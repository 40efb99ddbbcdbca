//! A trace replays a station whose wall clock stepped back behind the ledger as it ran: the
//! ration policy's clock guard (`wall_clock_problem`) is recorded like its decisions. Its
//! answers were not: the replay's policy always said the clock was fine, so the
//! `ClockBehindLedger` alarm never stood in the replay, tags read while it stood live were
//! fed, took the recorded decisions of later visits and the replay went off track (3 servo
//! commands replayed against 20 live; found by review).

use feedstation::config;
use feedstation::sim::Lockstep;
use feedstation::trace::{RecordingPolicy, Trace, TraceWriter, replay};
use plc::events::{Alarm, EventKind};
use plc::ledger::NullStore;
use plc::program::Learned;
use plc::rations::{MealDecision, RationPolicy};

/// Feeds the roster ration; refuses while the wall clock is behind the newest feed, as the
/// ledger's daily-allowance policy does (its guard reads the ledger, which a replay has not).
#[derive(Debug, Default)]
struct Guarded {
    newest: Option<i64>,
}

impl RationPolicy for Guarded {
    fn decide(&mut self, _tag: u64, roster_ration_g: f64, wall_ms: i64) -> MealDecision {
        match self.wall_clock_problem(wall_ms) {
            Some(reason) => MealDecision::Refuse { reason },
            None => MealDecision::Feed {
                grams: roster_ration_g,
                trimmed: None,
            },
        }
    }
    fn record_fed(&mut self, _tag: u64, _grams: f64, wall_ms: i64) {
        self.newest = Some(self.newest.map_or(wall_ms, |n| n.max(wall_ms)));
    }
    fn wall_clock_problem(&self, wall_ms: i64) -> Option<String> {
        self.newest
            .filter(|n| wall_ms < *n)
            // The time in the reason, as the ledger's policy words it: a new text every ms.
            .map(|n| format!("clock {wall_ms} behind {n}"))
    }
}

/// Runs the simulated station for 90 s after its first feed, the wall clock stepped back by
/// `step_back_ms` then, recording; returns how often the alarm was raised live.
fn record_and_replay(step_back_ms: i64) -> usize {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("step.jsonl");
    let text = config::SIM_TOML.to_string();
    let loaded = config::parse(&text, "<test>", None).unwrap();
    let log = feedstation::trace::DecisionLog::default();
    let policy = RecordingPolicy {
        inner: Box::new(Guarded::default()),
        log: log.clone(),
    };
    let mut ls = Lockstep::with_policy(&loaded, Box::new(policy), Box::new(NullStore), 1).unwrap();
    // Lossless: the lockstep outruns the trace writer's queue (paced by sleeps, it still
    // lost scans on a loaded machine), and a trace that lost scans does not replay.
    let w = TraceWriter::create(&path, &loaded, &text, 1, &Learned::default())
        .unwrap()
        .with_decisions(log)
        .lossless();
    ls.record_to(Box::new(w));
    let mut n = 0;
    while ls.results.is_empty() {
        ls.run_for(0.1);
        n += 1;
        assert!(n < 600, "no feed in 60 s");
    }
    ls.wall0_ms -= step_back_ms;
    ls.run_for(90.0);
    drop(ls.stop_recording());
    let raised = ls
        .events
        .iter()
        .filter(|e| {
            matches!(
                e.kind,
                EventKind::AlarmRaised {
                    alarm: Alarm::ClockBehindLedger,
                    ..
                }
            )
        })
        .count();
    let live: Vec<_> = ls.commands.iter().map(|c| (c.t_ms, c.command)).collect();
    let trace = Trace::load(&path).unwrap();
    assert_eq!(trace.recorded_commands(), live);
    // The guard's answer is written when it turns, not every scan (or every second of a
    // reason that names the time): the first answer, and behind and back once per step.
    let answers = trace.records.iter().filter(|r| r.clock.is_some()).count();
    assert!(
        answers <= 1 + 2 * raised,
        "{answers} clock answers for {raised} alarms"
    );
    let replayed = replay(&trace).unwrap();
    assert_eq!(
        replayed.len(),
        live.len(),
        "replayed {} commands, live {}",
        replayed.len(),
        live.len()
    );
    assert_eq!(replayed, live);
    raised
}

#[test]
fn a_step_back_behind_the_ledger_replays_like_the_live_run() {
    assert!(record_and_replay(20_000) >= 1, "the alarm never stood live");
}

/// The same run without the step: no alarm, and it replays exactly too.
#[test]
fn without_a_step_the_run_replays_exactly() {
    assert_eq!(record_and_replay(0), 0);
}
