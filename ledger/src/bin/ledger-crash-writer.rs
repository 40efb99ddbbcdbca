//! Test helper for `tests/crash.rs`: writes feeds to a ledger as fast as it can and prints
//! what each call confirmed, until it is killed. Not part of the station.
//!
//! Usage: `ledger-crash-writer DB_PATH` — prints `intent N` once the intent of feed N is
//! durable and `result N` once its result is, one line each, flushed.

use ledger::SqliteStore;
use plc::events::FeedOutcome;
use plc::ledger::{EstimateBasis, FeedIntent, FeedResult, FeedStore};
use std::io::Write;

fn main() {
    let Some(path) = std::env::args_os().nth(1) else {
        eprintln!("usage: ledger-crash-writer DB_PATH");
        std::process::exit(2);
    };
    let mut store = match SqliteStore::open(std::path::Path::new(&path)) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    let out = std::io::stdout();
    let mut out = out.lock();
    for id in 1u64.. {
        let intent = FeedIntent {
            feed_id: id,
            tag: 236,
            animal: "ewe-236".into(),
            profile: "Ewe".into(),
            pellet_class: "B".into(),
            baffle_mm: 28.0,
            target_g: 300.0,
            predicted_g: 300.0,
            hold_ms: 498.0,
            wall_ms: id as i64,
        };
        if let Err(e) = store.record_intent(&intent) {
            eprintln!("{e}");
            std::process::exit(1);
        }
        let _ = writeln!(out, "intent {id}");
        let _ = out.flush();
        let result = FeedResult {
            feed_id: id,
            outcome: FeedOutcome::Completed,
            actual_hold_ms: 498.0,
            estimated_g: 300.0,
            measured_g: None,
            closed_wall_ms: id as i64 + 1,
            basis: Some(EstimateBasis::Positions),
            unread_ms: Some(0.0),
        };
        if let Err(e) = store.record_result(&result) {
            eprintln!("{e}");
            std::process::exit(1);
        }
        let _ = writeln!(out, "result {id}");
        let _ = out.flush();
    }
}
