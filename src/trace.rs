//! `--record` traces of the process image and their replay in virtual time.
//!
//! A trace is JSON lines: a header with the configuration text and everything the program was
//! built from (its configuration, the rate table's contents, the learned state it started
//! with), then one record per scan in which the image changed or the program received ledger
//! acknowledgements or commands. The times of the scans in between (same inputs, nothing
//! received) are kept in the next record's `quiet_ms`, or, for a long quiet run, in
//! `{"quiet_ms": [...]}` lines of at most [`QUIET_CHUNK`] times, so a replay runs the program
//! at exactly the live scan times and must reproduce the live servo commands and their times
//! exactly, without reading any file but the trace.
//!
//! The scan thread only hands each scan to a writer thread through a bounded queue (it never
//! waits and never serializes); the writer thread encodes, writes and flushes at least once a
//! second. Scans the queue had no room for are counted, logged and written in a last
//! `{"dropped": n}` line (such a trace does not replay exactly).

use crate::Error;
use plc::config::ProgramConfig;
use plc::image::{InputImage, OutputImage, ServoCommand};
use plc::ledger::LedgerAck;
use plc::program::{Command, Learned, Program, ScanIo, Tick};
use plc::rations::{MealDecision, RationPolicy};
use plc::scan::{TraceEntry, TraceSink};
use rates::RateTable;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The most quiet scan times one line holds (a quiet run longer than this is written as it
/// goes, in lines of this many).
pub const QUIET_CHUNK: usize = 1000;
/// The writer thread flushes the file at least this often.
pub const FLUSH_EVERY: Duration = Duration::from_secs(1);
/// Scans the queue to the writer thread holds (16 s of 1 ms scans).
pub const QUEUE_CAPACITY: usize = 16_384;
/// The current header version (2: `program`, `rates` and `learned` in the header).
pub const VERSION: u32 = 2;

/// First line of a trace.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Header {
    pub trace: String,
    pub version: u32,
    /// Where the configuration came from.
    pub origin: String,
    /// The configuration's full text, so a trace replays on its own.
    pub config_toml: String,
    /// The program's first feed id (it continues the ledger's numbering).
    pub first_feed_id: u64,
    /// The program's configuration as it was built (version 2; a version 1 trace is
    /// replayed from `config_toml`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub program: Option<ProgramConfig>,
    /// The rate table's contents (`feed.rates_file` or the embedded one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rates: Option<RateTable>,
    /// The learned state the program started with (`state_dir/learned.json`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub learned: Option<Learned>,
}

/// One recorded scan.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Record {
    pub t_ms: f64,
    pub wall_ms: i64,
    pub inputs: InputImage,
    pub outputs: OutputImage,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub acks: Vec<LedgerAck>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub commands: Vec<Command>,
    /// The ration policy's answers in this scan (replayed in order).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub decisions: Vec<Decision>,
    /// Times of the unchanged scans since the previous record, ms.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub quiet_ms: Vec<f64>,
}

/// One answer of the ration policy.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Decision {
    pub tag: u64,
    #[serde(flatten)]
    pub decision: MealDecision,
}

/// The decisions a [`RecordingPolicy`] made and the trace has not written yet.
pub type DecisionLog = Arc<Mutex<Vec<Decision>>>;

/// Wraps the station's ration policy and logs every answer for the trace: allowances depend
/// on the ledger's history, so a replay takes the recorded answers instead.
#[derive(Debug)]
pub struct RecordingPolicy {
    pub inner: Box<dyn RationPolicy>,
    pub log: DecisionLog,
}

impl RationPolicy for RecordingPolicy {
    fn decide(&mut self, tag: u64, roster_ration_g: f64, wall_ms: i64) -> MealDecision {
        let d = self.inner.decide(tag, roster_ration_g, wall_ms);
        if let Ok(mut log) = self.log.lock() {
            log.push(Decision {
                tag,
                decision: d.clone(),
            });
        }
        d
    }
    fn record_fed(&mut self, tag: u64, grams: f64, wall_ms: i64) {
        self.inner.record_fed(tag, grams, wall_ms);
    }
}

/// Answers with the recorded decisions, in order.
#[derive(Debug, Default)]
struct ReplayPolicy {
    queue: Arc<Mutex<VecDeque<Decision>>>,
}

impl RationPolicy for ReplayPolicy {
    fn decide(&mut self, tag: u64, _roster_ration_g: f64, _wall_ms: i64) -> MealDecision {
        let next = self.queue.lock().ok().and_then(|mut q| q.pop_front());
        match next {
            Some(d) if d.tag == tag => d.decision,
            Some(d) => MealDecision::Refuse {
                reason: format!("replay diverged: recorded a decision for tag {}", d.tag),
            },
            None => MealDecision::Refuse {
                reason: "replay diverged: no recorded decision".into(),
            },
        }
    }
    fn record_fed(&mut self, _tag: u64, _grams: f64, _wall_ms: i64) {}
}

/// A line that is not a scan: a quiet run written before the scan that ends it, or the
/// count of scans the writer had no room for.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
struct Extra {
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    quiet_ms: Vec<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    dropped: Option<u64>,
}

/// What the scan thread hands the writer thread.
#[derive(Debug)]
enum Msg {
    Quiet(f64),
    Record(Box<Record>),
    /// The last message: the scans dropped.
    End(u64),
}

/// Writes a trace file as the scan runs: the scan side only queues, a writer thread encodes
/// and writes (flushed at least every [`FLUSH_EVERY`], and when dropped).
#[derive(Debug)]
pub struct TraceWriter {
    tx: Option<SyncSender<Msg>>,
    thread: Option<std::thread::JoinHandle<()>>,
    failed: Arc<AtomicBool>,
    dropped: u64,
    decisions: Option<DecisionLog>,
}

/// What the trace's header records of the program it traces.
#[derive(Debug, Clone)]
pub struct TraceStart<'a> {
    /// Where the configuration came from.
    pub origin: &'a str,
    /// The configuration's text.
    pub config_toml: &'a str,
    /// The program's first feed id.
    pub first_feed_id: u64,
    /// The program's configuration.
    pub program: &'a ProgramConfig,
    /// The rate table the program was built from.
    pub rates: &'a RateTable,
    /// The learned state the program starts with.
    pub learned: &'a Learned,
}

impl TraceWriter {
    /// Creates the file, writes the header (everything the program is built from, so the
    /// trace replays on its own) and starts the writer thread.
    pub fn create(
        path: &Path,
        loaded: &crate::config::Loaded,
        config_toml: &str,
        first_feed_id: u64,
        learned: &Learned,
    ) -> Result<Self, Error> {
        Self::create_with(
            path,
            TraceStart {
                origin: &loaded.origin,
                config_toml,
                first_feed_id,
                program: &loaded.program(),
                rates: &loaded.rates,
                learned,
            },
        )
    }

    /// [`TraceWriter::create`] from the parts.
    pub fn create_with(path: &Path, start: TraceStart<'_>) -> Result<Self, Error> {
        let f = std::fs::File::create(path).map_err(|source| Error::Io {
            context: format!("creating trace {}", path.display()),
            source,
        })?;
        let mut out = BufWriter::new(f);
        let header = Header {
            trace: "feedstation".into(),
            version: VERSION,
            origin: start.origin.into(),
            config_toml: start.config_toml.into(),
            first_feed_id: start.first_feed_id,
            program: Some(start.program.clone()),
            rates: Some(start.rates.clone()),
            learned: Some(start.learned.clone()),
        };
        let line = serde_json::to_string(&header).map_err(|e| Error::Other(e.to_string()))?;
        // A value JSON cannot hold (an infinity becomes null) would make a trace that does
        // not replay: refuse to record rather than find out at the replay.
        if serde_json::from_str::<Header>(&line).ok().as_ref() != Some(&header) {
            return Err(Error::Other(format!(
                "trace {}: the configuration or learned state does not round-trip through \
                 JSON (a non-finite value?)",
                path.display()
            )));
        }
        let io = |source| Error::Io {
            context: format!("writing trace {}", path.display()),
            source,
        };
        writeln!(out, "{line}").map_err(io)?;
        out.flush().map_err(io)?;
        let (tx, rx) = std::sync::mpsc::sync_channel(QUEUE_CAPACITY);
        let failed = Arc::new(AtomicBool::new(false));
        let thread_failed = failed.clone();
        let thread = std::thread::Builder::new()
            .name("trace-writer".into())
            .spawn(move || write_loop(out, rx, &thread_failed))
            .map_err(|source| Error::Io {
                context: "starting the trace writer thread".into(),
                source,
            })?;
        Ok(TraceWriter {
            tx: Some(tx),
            thread: Some(thread),
            failed,
            dropped: 0,
            decisions: None,
        })
    }

    /// Also records the decisions of a [`RecordingPolicy`] sharing `log`.
    pub fn with_decisions(mut self, log: DecisionLog) -> Self {
        self.decisions = Some(log);
        self
    }

    /// Scans dropped so far (the queue to the writer thread was full).
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Queues a message without waiting; a full queue drops it (counted).
    fn send(&mut self, m: Msg) {
        let Some(tx) = &self.tx else { return };
        match tx.try_send(m) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => {
                if self.dropped == 0 {
                    tracing::error!(
                        "trace writer behind: scans dropped, the trace will not replay exactly"
                    );
                }
                self.dropped += 1;
            }
            // The writer thread has stopped (it reported why).
            Err(TrySendError::Disconnected(_)) => self.tx = None,
        }
    }
}

/// Writes one JSON line.
fn write_line(out: &mut impl Write, v: &impl Serialize) -> bool {
    serde_json::to_string(v)
        .ok()
        .is_some_and(|l| writeln!(out, "{l}").is_ok())
}

/// The writer thread: encodes and writes what the scan queued, a quiet run in lines of at
/// most [`QUIET_CHUNK`] times, and flushes at least every [`FLUSH_EVERY`].
fn write_loop(mut out: BufWriter<std::fs::File>, rx: Receiver<Msg>, failed: &AtomicBool) {
    let mut quiet: Vec<f64> = Vec::with_capacity(QUIET_CHUNK);
    let mut last_flush = Instant::now();
    let mut ok = true;
    let mut dropped = 0;
    let flush_quiet = |out: &mut BufWriter<std::fs::File>, quiet: &mut Vec<f64>| {
        quiet.is_empty()
            || write_line(
                out,
                &Extra {
                    quiet_ms: std::mem::take(quiet),
                    dropped: None,
                },
            )
    };
    while ok {
        let wait = FLUSH_EVERY.saturating_sub(last_flush.elapsed());
        match rx.recv_timeout(wait) {
            Ok(Msg::Quiet(t)) => {
                quiet.push(t);
                if quiet.len() >= QUIET_CHUNK {
                    ok = flush_quiet(&mut out, &mut quiet);
                }
            }
            Ok(Msg::Record(mut r)) => {
                r.quiet_ms = std::mem::take(&mut quiet);
                ok = write_line(&mut out, &r);
            }
            Ok(Msg::End(n)) => {
                dropped = n;
                break;
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if ok && last_flush.elapsed() >= FLUSH_EVERY {
            // A crash loses at most the last second: the quiet run so far goes out too.
            ok = flush_quiet(&mut out, &mut quiet) && out.flush().is_ok();
            last_flush = Instant::now();
        }
    }
    if ok {
        ok = flush_quiet(&mut out, &mut quiet)
            && (dropped == 0
                || write_line(
                    &mut out,
                    &Extra {
                        quiet_ms: Vec::new(),
                        dropped: Some(dropped),
                    },
                ))
            && out.flush().is_ok();
    }
    if !ok {
        // A failing trace must not disturb the scan: stop tracing and say so once.
        failed.store(true, Ordering::SeqCst);
        tracing::error!("trace write failed; tracing stopped");
    }
}

impl TraceSink for TraceWriter {
    fn record(&mut self, e: TraceEntry<'_>, changed: bool) {
        if self.tx.is_none() || self.failed.load(Ordering::Relaxed) {
            return;
        }
        let decisions: Vec<Decision> = self
            .decisions
            .as_ref()
            .and_then(|l| l.lock().ok().map(|mut v| std::mem::take(&mut *v)))
            .unwrap_or_default();
        if !changed && decisions.is_empty() {
            self.send(Msg::Quiet(e.tick.mono_ms));
            return;
        }
        self.send(Msg::Record(Box::new(Record {
            decisions,
            quiet_ms: Vec::new(),
            t_ms: e.tick.mono_ms,
            wall_ms: e.tick.wall_ms,
            inputs: e.inputs.clone(),
            outputs: e.outputs.clone(),
            acks: e.acks.to_vec(),
            commands: e.commands.to_vec(),
        })));
    }
}

impl Drop for TraceWriter {
    fn drop(&mut self) {
        // The rest of the queue is written, then the file is flushed.
        if let Some(tx) = self.tx.take() {
            let _ = tx.send(Msg::End(self.dropped));
        }
        if self.dropped > 0 {
            tracing::error!(dropped = self.dropped, "trace: scans dropped");
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A trace read back.
#[derive(Debug, Clone)]
pub struct Trace {
    pub header: Header,
    pub records: Vec<Record>,
    /// Quiet scans after the last record.
    pub trailing_quiet_ms: Vec<f64>,
    /// Scans the writer had no room for (0: the trace is complete).
    pub dropped: u64,
    /// The last line was cut short (the station was killed) and left out.
    pub truncated: bool,
}

impl Trace {
    /// Reads a trace file; a bad line is an error naming its line number.
    pub fn load(path: &Path) -> Result<Trace, Error> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            context: format!("reading trace {}", path.display()),
            source,
        })?;
        let bad = |n: usize, e: String| Error::Other(format!("{}:{n}: {e}", path.display()));
        let mut lines = text.lines();
        let first = lines.next().ok_or_else(|| bad(1, "empty trace".into()))?;
        let header: Header = serde_json::from_str(first).map_err(|e| bad(1, e.to_string()))?;
        // A station killed while recording leaves its last line cut short (the writer flushes
        // every second, not at every line): that line is left out, any other bad line is an
        // error.
        let last = text.lines().count();
        let cut_short = !text.ends_with('\n');
        let mut records = Vec::new();
        let mut quiet: Vec<f64> = Vec::new();
        let mut dropped = 0;
        let mut truncated = false;
        for (i, line) in lines.enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            match serde_json::from_str::<Record>(line) {
                Ok(mut r) => {
                    // A quiet run written in lines before its record comes first.
                    if !quiet.is_empty() {
                        quiet.append(&mut r.quiet_ms);
                        r.quiet_ms = std::mem::take(&mut quiet);
                    }
                    records.push(r);
                }
                Err(e) => match serde_json::from_str::<Extra>(line) {
                    Ok(x) => {
                        quiet.extend(x.quiet_ms);
                        dropped += x.dropped.unwrap_or(0);
                    }
                    Err(_) if cut_short && i + 2 == last => truncated = true,
                    Err(_) => return Err(bad(i + 2, e.to_string())),
                },
            }
        }
        Ok(Trace {
            header,
            records,
            trailing_quiet_ms: quiet,
            dropped,
            truncated,
        })
    }

    /// The servo commands the live program issued, with their scan times.
    pub fn recorded_commands(&self) -> Vec<(f64, ServoCommand)> {
        let mut last = 0;
        let mut out = Vec::new();
        for r in &self.records {
            if r.outputs.servo.seq != last {
                last = r.outputs.servo.seq;
                out.push((r.t_ms, r.outputs.servo));
            }
        }
        out
    }
}

/// Replays a trace against a fresh program built from the header alone (its configuration,
/// rate table and learned state; a version 1 trace from its configuration text); returns the
/// servo commands it issued.
pub fn replay(trace: &Trace) -> Result<Vec<(f64, ServoCommand)>, Error> {
    let h = &trace.header;
    let (cfg, table) = match (&h.program, &h.rates) {
        (Some(p), Some(r)) => (p.clone(), r.clone()),
        _ => {
            let loaded = crate::config::parse(&h.config_toml, &h.origin, None)?;
            (loaded.program(), loaded.rates)
        }
    };
    let queue: VecDeque<Decision> = trace
        .records
        .iter()
        .flat_map(|r| r.decisions.iter().cloned())
        .collect();
    let policy = ReplayPolicy {
        queue: Arc::new(Mutex::new(queue)),
    };
    let mut program = Program::new(cfg, &table, Box::new(policy), h.first_feed_id)?;
    if let Some(l) = &h.learned {
        program.set_learned(l.clone());
    }
    let mut io = ScanIo::default();
    let mut out = OutputImage::default();
    let mut commands = Vec::new();
    let mut inputs = InputImage::default();
    let (mut t, mut wall) = match trace.records.first() {
        Some(r) => (r.t_ms, r.wall_ms),
        None => return Ok(Vec::new()),
    };
    let mut scan = |t: f64, wall: i64, inputs: &InputImage, io: &mut ScanIo| {
        let seq = out.servo.seq;
        program.scan(
            Tick {
                mono_ms: t,
                wall_ms: wall,
            },
            inputs,
            &mut out,
            io,
        );
        io.requests.clear();
        io.events.clear();
        if out.servo.seq != seq {
            commands.push((t, out.servo));
        }
    };
    for r in &trace.records {
        // The scans between records saw the previous inputs and received nothing.
        for &q in &r.quiet_ms {
            wall += (q - t) as i64;
            t = q;
            scan(t, wall, &inputs, &mut io);
        }
        t = r.t_ms;
        wall = r.wall_ms;
        inputs.clone_from(&r.inputs);
        io.acks.extend(r.acks.iter().cloned());
        io.commands.extend(r.commands.iter().cloned());
        scan(t, wall, &inputs, &mut io);
    }
    for &q in &trace.trailing_quiet_ms {
        wall += (q - t) as i64;
        t = q;
        scan(t, wall, &inputs, &mut io);
    }
    Ok(commands)
}
