//! What the root package's tests share: the simulated station recording its trace, a
//! loaded trace's scan times, and the simulated station's file on the example field bus.
// Not every test file uses every helper.
#![allow(dead_code)]

use feedstation::config;
use feedstation::sim::Lockstep;
use feedstation::trace::{RecordingPolicy, Trace, TraceWriter};
use plc::ledger::NullStore;
use plc::program::Learned;
use plc::rations::FixedRation;
use std::path::Path;

/// The simulated station in virtual time, first animal after `first_arrival_s`, recording
/// into `path` (`origin` names the configuration in its errors).
pub fn recording_station(path: &Path, first_arrival_s: f64, origin: &str) -> Lockstep {
    let text = config::SIM_TOML.replace(
        "first_arrival_s = 2.0",
        &format!("first_arrival_s = {first_arrival_s:?}"),
    );
    assert_ne!(text, config::SIM_TOML);
    let loaded = config::parse(&text, origin, None).unwrap();
    let log = feedstation::trace::DecisionLog::default();
    let policy = RecordingPolicy {
        inner: Box::new(FixedRation),
        log: log.clone(),
    };
    let mut ls = Lockstep::with_policy(&loaded, Box::new(policy), Box::new(NullStore), 1).unwrap();
    let w = TraceWriter::create(path, &loaded, &text, 1, &Learned::default())
        .unwrap()
        .with_decisions(log)
        .lossless();
    ls.record_to(Box::new(w));
    ls
}

/// Every scan time of a loaded trace (records and the quiet scans between them), in order,
/// as the bits of its f64 milliseconds.
pub fn scan_times(t: &Trace) -> Vec<u64> {
    let mut out = Vec::new();
    for r in &t.records {
        out.extend(r.quiet_ms.iter().map(|q| q.to_bits()));
        out.push(r.t_ms.to_bits());
    }
    out.extend(t.trailing_quiet_ms.iter().map(|q| q.to_bits()));
    out
}

/// config/sim.toml with its devices on the example field bus of fieldbus/bus-example.toml
/// (an RTU line), the reader's read counter served (sim.toml debounces two reads, which
/// needs it: `acquisition.debounce_reads` is refused without it).
pub fn bus_station_text() -> String {
    on_the_example_bus(config::SIM_TOML)
}

/// config/sim.toml as shipped before session 56: the ledger's roster apart in
/// `[[ledger.animal]]` (the two-roster form, which still loads).
pub const TWO_ROSTERS: &str = include_str!("../configs/sim-two-rosters.toml");

/// A simulated station file (config/sim.toml, [`TWO_ROSTERS`]) on the example field bus, as
/// [`bus_station_text`].
pub fn on_the_example_bus(sim: &str) -> String {
    let bus = include_str!("../../fieldbus/bus-example.toml");
    sim.replace("io = \"sim\"", "io = \"bus\"")
        + &bus[bus.find("\n[bus]\n").unwrap()..].replace("# seq_register = 6", "seq_register = 6")
}

/// A one-roster station file (config/sim.toml) on the "jsonl" ledger: without the ledger's
/// keys on its `[[animal]]` tables (`config::LEDGER_KEYS`), which that ledger refuses.
pub fn on_jsonl(text: &str) -> String {
    assert!(text.contains("ledger = \"sqlite\""));
    text.replacen("ledger = \"sqlite\"", "ledger = \"jsonl\"", 1)
        .lines()
        .filter(|l| {
            !config::LEDGER_KEYS
                .iter()
                .any(|k| l.starts_with(&format!("{k} =")))
        })
        .map(|l| format!("{l}\n"))
        .collect()
}

/// A station file's first `[[bus.line]]`, the example's RTU line, as a TCP line to `address`.
pub fn tcp_line(t: String, address: &str) -> String {
    let line = t.find("[[bus.line]]").unwrap();
    let start = line + t[line..].find("transport = \"rtu\"").unwrap();
    let end = line + t[line..].find("\ntimeout_ms = 50").unwrap() + 1;
    format!(
        "{}transport = \"tcp\"\naddress = \"{address}\"\n{}",
        &t[..start],
        &t[end..]
    )
}
