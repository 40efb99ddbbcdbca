//! `--record` traces of the process image and their replay in virtual time.
//!
//! A trace is JSON lines: a header with the configuration text and everything the program was
//! built from (its configuration, the rate table's contents, the learned state it started
//! with, the previous run's last feed that its repeat window starts from), then one record per scan in which the image changed, the program received ledger
//! acknowledgements or commands, or the ration policy answered (a decision, or a change of
//! its clock guard's answer: the policy reads the ledger, which a replay has not). The times of the scans in between (same inputs, nothing
//! received) are written before the record that ends their run, or, for a long quiet run, as
//! it goes, in `{"quiet_ns": ...}` lines of at most [`QUIET_CHUNK`] times, so a replay runs
//! the program at exactly the live scan times (bit for bit) and must reproduce the live servo
//! commands and their times exactly, without reading any file but the trace.
//!
//! Quiet times (version 3): the scan clock's times are a whole number of nanoseconds `n` as
//! milliseconds, `Duration::from_nanos(n).as_secs_f64() * 1000.0` ([`ms_of_ns`], the
//! formula of `plc::scan::SystemClock`). A `quiet_ns` line holds the first scan's `n`
//! (`first`), a `step` (the median difference) and each later scan's difference from the one
//! before less the step (`d`): integer arithmetic, so exact, about 5 bytes a 1 ms scan with
//! its jitter instead of about 14 for the decimal milliseconds of version 2. The writer keeps
//! `n` only for a time that [`ms_of_ns`] gives back bit for bit; any other time (virtual time,
//! say) is also written as it is (`ms`: index in the run and milliseconds). Versions 1 and 2
//! (times as `quiet_ms` lists of milliseconds) still load.
//!
//! The scan thread only hands each scan to a writer thread through a bounded queue (it never
//! waits and never serializes); the writer thread encodes, writes and flushes at least once a
//! second. Scans the queue had no room for are counted and logged, and written as
//! `{"dropped": n}` lines: where they were lost, as soon as the queue has room again, and the
//! rest in a last line. Such a trace does not replay exactly: [`Trace::load`] and [`replay`]
//! refuse it, naming the file and the count ([`Trace::load_incomplete`] reads it anyway).
//! A station killed after a loss but before its next scan leaves that loss unwritten, and
//! with it everything still queued; what the file holds is then scans that precede every
//! lost one, in order: a prefix of the run, which replays exactly as far as it goes, like
//! the trace of any station killed (the last second before a kill is never certain to be
//! written).

use crate::Error;
use plc::config::ProgramConfig;
use plc::image::{InputImage, OutputImage, ServoCommand};
use plc::ledger::{LastFed, LedgerAck};
use plc::program::{Command, Learned, Program, ScanIo, Tick};
use plc::rations::{MealDecision, RationPolicy};
use plc::scan::{TraceEntry, TraceSink};
use rates::RateTable;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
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
/// The current header version (2: `program`, `rates` and `learned` in the header; 3: quiet
/// scan times in `quiet_ns` lines; 4: the clock guard's answers in `clock`, so a build that
/// would replay without them refuses the trace; 5: `program.load_cell`, which a build
/// before it would refuse as an unknown field instead of saying the trace is newer; 6: the
/// daemon's `io_ended` command with its `reason` and its `stop_now` command, which a build
/// before it would refuse as an unknown variant at its line; 7: `last_fed`, the previous
/// run's last feed the repeat window starts from, which a build before it would ignore and
/// replay a feed the station did not make; 8: `fed_before`, each tag's latest feed of the
/// previous run, the repeat windows being per tag, which a build before it would ignore).
pub const VERSION: u32 = 8;
/// How far from `t × 10⁶` [`ns_of_ms`] looks for the nanosecond count behind a time `t`:
/// this many ns plus `10⁻¹⁵` of it (the two roundings of [`ms_of_ns`] and the product's are
/// within a few ε of it, ε = 2.2·10⁻¹⁶).
const NS_SEARCH: u64 = 16;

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
    /// The ledger's last feed before the run, given to the program at its start
    /// (`Program::set_fed_before`; version 7 only, none before). The program puts it on its
    /// monotonic clock at its first scan, which is always a record, so by the wall time the
    /// trace has.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_fed: Option<LastFed>,
    /// Each tag's latest feed of the previous run, given to the program at its start
    /// (`Program::set_fed_before`; version 8, which writes no `last_fed`), on the wall clock
    /// as `last_fed`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub fed_before: Vec<LastFed>,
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
    /// The policy's clock guard (`wall_clock_problem`) turned in this scan (behind the
    /// ledger or not, or answered for the first time): its answer, in force until the next
    /// record that has one (version 4; earlier traces replay with no problem).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clock: Option<ClockAnswer>,
    /// Times of the unchanged scans since the previous record, ms (read back from the
    /// `quiet_ns` lines before the record; versions 1 and 2 wrote them here).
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

/// What the ration policy's clock guard answered: the wall clock is behind the ledger's
/// newest feed (`behind`, why), or not (`null`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ClockAnswer {
    pub behind: Option<String>,
}

/// What a [`RecordingPolicy`] answered and the trace has not written yet.
#[derive(Debug, Default)]
pub struct PolicyLog {
    /// The decisions, in order.
    pub decisions: Vec<Decision>,
    /// The clock guard's answer, if it changed since the last one written.
    pub clock: Option<ClockAnswer>,
    /// The clock guard's last answer (kept across records: only a change is written).
    last_clock: Option<ClockAnswer>,
}

/// The answers a [`RecordingPolicy`] gave and the trace has not written yet.
pub type DecisionLog = Arc<Mutex<PolicyLog>>;

/// Wraps the station's ration policy and logs every answer for the trace: allowances and
/// the clock guard depend on the ledger's history, so a replay takes the recorded answers
/// instead. The guard is asked every scan; only a change of its answer is logged (and makes
/// that scan a record).
#[derive(Debug)]
pub struct RecordingPolicy {
    pub inner: Box<dyn RationPolicy>,
    pub log: DecisionLog,
}

impl RationPolicy for RecordingPolicy {
    fn decide(&mut self, tag: u64, roster_ration_g: f64, wall_ms: i64) -> MealDecision {
        let d = self.inner.decide(tag, roster_ration_g, wall_ms);
        if let Ok(mut log) = self.log.lock() {
            log.decisions.push(Decision {
                tag,
                decision: d.clone(),
            });
        }
        d
    }
    fn record_fed(&mut self, tag: u64, grams: f64, wall_ms: i64) {
        self.inner.record_fed(tag, grams, wall_ms);
    }
    fn saw_feed_time(&mut self, wall_ms: i64) {
        self.inner.saw_feed_time(wall_ms);
    }
    fn wall_clock_problem(&self, wall_ms: i64) -> Option<String> {
        let behind = self.inner.wall_clock_problem(wall_ms);
        // Logged when it turns (behind or not), with the reason of that scan: the program
        // reads the reason only when it raises the alarm, at the turn, so that is exact,
        // and a reason naming the time to the second does not make every second a record.
        if let Ok(mut log) = self.log.lock()
            && log
                .last_clock
                .as_ref()
                .is_none_or(|c| c.behind.is_some() != behind.is_some())
        {
            let answer = ClockAnswer {
                behind: behind.clone(),
            };
            log.last_clock = Some(answer.clone());
            log.clock = Some(answer);
        }
        behind
    }
}

/// Answers with the recorded decisions, in order, and the clock guard's recorded answer.
#[derive(Debug, Default)]
struct ReplayPolicy {
    queue: Arc<Mutex<VecDeque<Decision>>>,
    clock: Arc<Mutex<Option<String>>>,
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
    fn wall_clock_problem(&self, _wall_ms: i64) -> Option<String> {
        self.clock.lock().ok().and_then(|c| c.clone())
    }
}

/// A line that is not a scan: a quiet run written before the scan that ends it, or the
/// count of scans the writer had no room for.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
struct Extra {
    /// Versions 1 and 2: the times, ms.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    quiet_ms: Vec<f64>,
    /// Version 3: the times as nanosecond counts.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    quiet_ns: Option<QuietNs>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    dropped: Option<u64>,
}

/// The scan clock's time, ms, of a nanosecond count since its start: what
/// `plc::scan::SystemClock` computes from the `Duration` it measures.
pub fn ms_of_ns(n: u64) -> f64 {
    Duration::from_nanos(n).as_secs_f64() * 1000.0
}

/// The nanosecond count behind a scan time: an `n` (at most `i64::MAX`) whose [`ms_of_ns`]
/// is `t` bit for bit, if there is one near `t × 10⁶` ([`NS_SEARCH`]). [`ms_of_ns`] never
/// decreases with `n` (roundings of sums and products of non-negative numbers), so the
/// first `n` not below `t` is found by bisection.
pub fn ns_of_ms(t: f64) -> Option<u64> {
    let guess = (t * 1e6).round();
    // Also false for NaN.
    if !(0.0..=i64::MAX as f64).contains(&guess) {
        return None;
    }
    let g = guess as u64;
    let exact = |n: u64| ms_of_ns(n).to_bits() == t.to_bits();
    if g <= i64::MAX as u64 && exact(g) {
        return Some(g);
    }
    let w = (guess * 1e-15) as u64 + NS_SEARCH;
    let top = g.saturating_add(w).min(i64::MAX as u64);
    let (mut lo, mut hi) = (g.saturating_sub(w), top.saturating_add(1));
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if ms_of_ns(mid) < t {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    (lo <= top && exact(lo)).then_some(lo)
}

/// A run of quiet scan times (version 3): nanosecond counts `n₀ = first`,
/// `nᵢ = nᵢ₋₁ + step + d[i-1]` (integers, wrapping), each time [`ms_of_ns`]`(nᵢ)` unless
/// `ms` gives it.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
struct QuietNs {
    /// The first scan's count, ns.
    first: i64,
    /// What `d` is taken from: the median difference, ns.
    #[serde(default, skip_serializing_if = "is_zero")]
    step: i64,
    /// Each later scan's count less the one before, less `step`, ns.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    d: Vec<i64>,
    /// The times that are not a whole count (its `n` is only a place holder): index in the
    /// run, ms; in order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    ms: Vec<(usize, f64)>,
}

fn is_zero(v: &i64) -> bool {
    *v == 0
}

impl QuietNs {
    /// Encodes a run of times (not empty); [`QuietNs::times`] gives them back bit for bit.
    fn encode(times: &[f64]) -> QuietNs {
        let mut ms = Vec::new();
        let counts: Vec<i64> = times
            .iter()
            .enumerate()
            .map(|(i, &t)| match ns_of_ms(t) {
                // At most i64::MAX (ns_of_ms checks).
                Some(n) => n as i64,
                None => {
                    ms.push((i, t));
                    // The nearest count keeps the next difference small (saturating; NaN: 0).
                    (t * 1e6).round() as i64
                }
            })
            .collect();
        let diffs: Vec<i64> = counts.windows(2).map(|w| w[1].wrapping_sub(w[0])).collect();
        let step = if diffs.is_empty() {
            0
        } else {
            let mut sorted = diffs.clone();
            sorted.sort_unstable();
            sorted[sorted.len() / 2]
        };
        QuietNs {
            first: counts.first().copied().unwrap_or(0),
            step,
            d: diffs.iter().map(|x| x.wrapping_sub(step)).collect(),
            ms,
        }
    }

    /// The times, ms; an error says what is wrong with the line.
    fn times(&self) -> Result<Vec<f64>, String> {
        let len = self.d.len() + 1;
        if let Some(w) = self.ms.windows(2).find(|w| w[0].0 >= w[1].0) {
            return Err(format!(
                "quiet_ns: ms index {} after {}, not in order",
                w[1].0, w[0].0
            ));
        }
        if let Some(&(i, _)) = self.ms.last().filter(|(i, _)| *i >= len) {
            return Err(format!("quiet_ns: ms index {i} past the run's {len} times"));
        }
        let mut given = self.ms.iter().peekable();
        let mut n = self.first;
        let mut out = Vec::with_capacity(len);
        for i in 0..len {
            if i > 0 {
                n = n.wrapping_add(self.step).wrapping_add(self.d[i - 1]);
            }
            match given.next_if(|(j, _)| *j == i) {
                Some(&(_, t)) => out.push(t),
                None if n >= 0 => out.push(ms_of_ns(n as u64)),
                None => {
                    return Err(format!(
                        "quiet_ns: time {i} is {n} ns, before the clock's start"
                    ));
                }
            }
        }
        Ok(out)
    }
}

/// What the scan thread hands the writer thread.
#[derive(Debug)]
enum Msg {
    Quiet(f64),
    Record(Box<Record>),
    /// Scans lost here (the queue had no room for them), sent once it has room again.
    Dropped(u64),
    /// The last message: the scans lost since the last `Dropped`.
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
    /// Of `dropped`, those already sent to the writer thread as [`Msg::Dropped`].
    dropped_sent: u64,
    decisions: Option<DecisionLog>,
    /// Waits for room in the queue instead of dropping ([`TraceWriter::lossless`]).
    wait: bool,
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
    /// Each tag's latest feed of the previous run, the program's repeat windows' starts.
    pub fed_before: Vec<LastFed>,
}

impl TraceWriter {
    /// Creates the file, writes the header (everything the program is built from, so the
    /// trace replays on its own) and starts the writer thread. For a program given no
    /// previous run's feed; [`TraceWriter::create_with`] takes one.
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
                fed_before: Vec::new(),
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
            last_fed: None,
            fed_before: start.fed_before,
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
            dropped_sent: 0,
            decisions: None,
            wait: false,
        })
    }

    /// Waits for the writer thread when its queue is full instead of dropping the scan: for
    /// a run in virtual time (the lockstep simulation), which has no scan period to keep and
    /// outruns the writer (a debug build's lockstep on a loaded machine lost thousands of
    /// scans, and a trace that lost scans does not replay). Not for the real-time scan.
    pub fn lossless(mut self) -> Self {
        self.wait = true;
        self
    }

    /// Also records the decisions of a [`RecordingPolicy`] sharing `log`.
    pub fn with_decisions(mut self, log: DecisionLog) -> Self {
        self.decisions = Some(log);
        self
    }

    /// Set once writing the file failed (the trace then ends early, where it failed): the
    /// run reports it at its end, since a trace cut short so reads like one whose station
    /// was killed, and replays without complaint up to there.
    pub fn failed_flag(&self) -> Arc<AtomicBool> {
        self.failed.clone()
    }

    /// Scans dropped so far (the queue to the writer thread was full).
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Queues a scan without waiting; a full queue drops it (counted). Scans dropped before
    /// are first reported in the trace, where they were lost, once the queue has room.
    fn send(&mut self, m: Msg) {
        if self.dropped > self.dropped_sent {
            let lost = self.dropped - self.dropped_sent;
            if !self.try_send(Msg::Dropped(lost)) {
                return self.count_drop();
            }
            self.dropped_sent = self.dropped;
        }
        if !self.try_send(m) {
            self.count_drop();
        }
    }

    /// Queues a message without waiting (unless [`TraceWriter::lossless`]): false when the
    /// queue is full.
    fn try_send(&mut self, m: Msg) -> bool {
        let Some(tx) = &self.tx else { return true };
        if self.wait {
            // An error is a writer thread that has stopped (it reported why).
            if tx.send(m).is_err() {
                self.tx = None;
            }
            return true;
        }
        match tx.try_send(m) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => false,
            // The writer thread has stopped (it reported why).
            Err(TrySendError::Disconnected(_)) => {
                self.tx = None;
                true
            }
        }
    }

    fn count_drop(&mut self) {
        if self.dropped == 0 {
            tracing::error!(
                "trace writer behind: scans dropped, the trace will not replay exactly"
            );
        }
        self.dropped += 1;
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
        if quiet.is_empty() {
            return true;
        }
        let line = Extra {
            quiet_ns: Some(QuietNs::encode(quiet)),
            ..Extra::default()
        };
        quiet.clear();
        write_line(out, &line)
    };
    let lost = |n: u64| Extra {
        dropped: Some(n),
        ..Extra::default()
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
            Ok(Msg::Record(r)) => {
                ok = flush_quiet(&mut out, &mut quiet) && write_line(&mut out, &r);
            }
            Ok(Msg::Dropped(n)) => {
                ok = flush_quiet(&mut out, &mut quiet) && write_line(&mut out, &lost(n));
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
            && (dropped == 0 || write_line(&mut out, &lost(dropped)))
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
        let (decisions, clock) = self
            .decisions
            .as_ref()
            .and_then(|l| {
                l.lock()
                    .ok()
                    .map(|mut v| (std::mem::take(&mut v.decisions), v.clock.take()))
            })
            .unwrap_or_default();
        if !changed && decisions.is_empty() && clock.is_none() {
            self.send(Msg::Quiet(e.tick.mono_ms));
            return;
        }
        self.send(Msg::Record(Box::new(Record {
            decisions,
            clock,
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
            let _ = tx.send(Msg::End(self.dropped - self.dropped_sent));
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
    /// The file it was read from.
    pub path: PathBuf,
    pub header: Header,
    pub records: Vec<Record>,
    /// Quiet scans after the last record.
    pub trailing_quiet_ms: Vec<f64>,
    /// Scans the writer had no room for (0: the trace is complete); only
    /// [`Trace::load_incomplete`] reads a trace that lost any.
    pub dropped: u64,
    /// The lines (numbered from 1) that say so.
    pub dropped_lines: Vec<usize>,
    /// The last line, numbered from 1, if it was cut short (the station was killed) and
    /// left out.
    pub truncated: Option<usize>,
}

impl Trace {
    /// Reads a trace file; a bad line is an error naming its line number, and so is a trace
    /// that lost scans while it was recorded (it does not replay exactly).
    pub fn load(path: &Path) -> Result<Trace, Error> {
        let trace = Self::load_incomplete(path)?;
        trace.complete()?;
        Ok(trace)
    }

    /// [`Trace::load`], also of a trace that lost scans (`dropped`), to look at what it
    /// has; [`replay`] refuses it.
    pub fn load_incomplete(path: &Path) -> Result<Trace, Error> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            context: format!("reading trace {}", path.display()),
            source,
        })?;
        let bad = |n: usize, e: String| Error::Other(format!("{}:{n}: {e}", path.display()));
        let mut lines = text.lines();
        let first = lines.next().ok_or_else(|| bad(1, "empty trace".into()))?;
        let header: Header = serde_json::from_str(first).map_err(|e| bad(1, e.to_string()))?;
        if header.version > VERSION {
            return Err(bad(
                1,
                format!(
                    "trace version {} is newer than this build reads ({VERSION})",
                    header.version
                ),
            ));
        }
        // A station killed while recording leaves its last line cut short (the writer flushes
        // every second, not at every line): that line is left out, any other bad line is an
        // error.
        let last = text.lines().count();
        let cut_short = !text.ends_with('\n');
        let mut records = Vec::new();
        let mut quiet: Vec<f64> = Vec::new();
        let mut dropped = 0;
        let mut dropped_lines = Vec::new();
        let mut truncated = None;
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
                        if let Some(q) = x.quiet_ns {
                            quiet.extend(q.times().map_err(|e| bad(i + 2, e))?);
                        }
                        if let Some(n) = x.dropped {
                            dropped += n;
                            dropped_lines.push(i + 2);
                        }
                    }
                    Err(_) if cut_short && i + 2 == last => truncated = Some(i + 2),
                    Err(_) => return Err(bad(i + 2, e.to_string())),
                },
            }
        }
        Ok(Trace {
            path: path.to_path_buf(),
            header,
            records,
            trailing_quiet_ms: quiet,
            dropped,
            dropped_lines,
            truncated,
        })
    }

    /// An error if the trace lost scans while it was recorded.
    fn complete(&self) -> Result<(), Error> {
        if self.dropped == 0 {
            return Ok(());
        }
        let lines: Vec<String> = self.dropped_lines.iter().map(|l| l.to_string()).collect();
        let s = if lines.len() == 1 { "" } else { "s" };
        Err(Error::Other(format!(
            "{}:{}: the trace lost {} scans while recording (the trace writer fell behind; \
             \"dropped\" on line{s} {}), so it does not replay exactly",
            self.path.display(),
            self.dropped_lines.first().copied().unwrap_or(0),
            self.dropped,
            lines.join(", ")
        )))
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

/// What [`verify`] found: the servo commands recorded and replayed, and the first place
/// they differ (by index), if any.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    pub recorded: Vec<(f64, ServoCommand)>,
    pub replayed: Vec<(f64, ServoCommand)>,
    /// The index of the first command that differs (in kind or in its scan's time), or the
    /// length of the shorter list when one ends early.
    pub first_difference: Option<usize>,
}

impl std::fmt::Display for Verdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let at = |v: &[(f64, ServoCommand)], i: usize| match v.get(i) {
            Some((t, c)) => format!("{:?} (seq {}) at {t} ms", c.kind, c.seq),
            None => "nothing".into(),
        };
        match self.first_difference {
            None => write!(
                f,
                "the replay issued the {} recorded servo commands, each at its recorded scan time",
                self.recorded.len()
            ),
            Some(i) => write!(
                f,
                "the replay differs at servo command {} of {} recorded ({} replayed): recorded \
                 {}, replayed {}",
                i + 1,
                self.recorded.len(),
                self.replayed.len(),
                at(&self.recorded, i),
                at(&self.replayed, i)
            ),
        }
    }
}

/// Replays `trace` ([`replay`]) and compares the servo commands with those it recorded, bit
/// for bit in their scan times (`feedstation replay FILE`).
pub fn verify(trace: &Trace) -> Result<Verdict, Error> {
    // Zero commands replayed as zero recorded proves nothing: refused.
    if trace.records.is_empty() {
        return Err(Error::Other(format!(
            "{}: nothing to replay: the trace holds no scan (its header only: a station \
             stopped within a second of starting to record, before the first write)",
            trace.path.display()
        )));
    }
    let recorded = trace.recorded_commands();
    let replayed = replay(trace)?;
    let first_difference = recorded
        .iter()
        .zip(&replayed)
        .position(|(r, p)| r.1 != p.1 || r.0.to_bits() != p.0.to_bits())
        .or((recorded.len() != replayed.len()).then(|| recorded.len().min(replayed.len())));
    Ok(Verdict {
        recorded,
        replayed,
        first_difference,
    })
}

/// Replays a trace against a fresh program built from the header alone (its configuration,
/// rate table, learned state and the previous run's last feed; a version 1 trace from its
/// configuration text); returns the
/// servo commands it issued. A trace that lost scans is refused.
pub fn replay(trace: &Trace) -> Result<Vec<(f64, ServoCommand)>, Error> {
    trace.complete()?;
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
    let clock = Arc::new(Mutex::new(None));
    let policy = ReplayPolicy {
        queue: Arc::new(Mutex::new(queue)),
        clock: clock.clone(),
    };
    let mut program = Program::new(cfg, &table, Box::new(policy), h.first_feed_id)?;
    if let Some(l) = &h.learned {
        program.set_learned(l.clone());
    }
    // A version 7 trace has the last feed alone, a version 8 one every tag's.
    program.set_fed_before(
        h.last_fed
            .into_iter()
            .chain(h.fed_before.iter().copied())
            .collect(),
    );
    let mut io = ScanIo::default();
    let mut out = OutputImage::default();
    let mut commands = Vec::new();
    let mut inputs = InputImage::default();
    // The wall clock of a quiet scan is not recorded: it is the last record's, advanced by
    // the monotonic time since that record (not summed scan by scan, which would lose the
    // fraction of a millisecond at every step and fall behind over an idle stretch).
    let (mut base_t, mut base_wall) = match trace.records.first() {
        Some(r) => (r.t_ms, r.wall_ms),
        None => return Ok(Vec::new()),
    };
    let wall_at = |base_t: f64, base_wall: i64, q: f64| base_wall + (q - base_t).floor() as i64;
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
            scan(q, wall_at(base_t, base_wall, q), &inputs, &mut io);
        }
        (base_t, base_wall) = (r.t_ms, r.wall_ms);
        inputs.clone_from(&r.inputs);
        io.acks.extend(r.acks.iter().cloned());
        io.commands.extend(r.commands.iter().cloned());
        if let (Some(c), Ok(mut now)) = (&r.clock, clock.lock()) {
            now.clone_from(&c.behind);
        }
        scan(r.t_ms, r.wall_ms, &inputs, &mut io);
    }
    for &q in &trace.trailing_quiet_ms {
        scan(q, wall_at(base_t, base_wall, q), &inputs, &mut io);
    }
    Ok(commands)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The times a `quiet_ns` line gives back after a trip through its JSON text.
    fn round_trip(times: &[f64]) -> (Vec<f64>, usize) {
        let line = serde_json::to_string(&Extra {
            quiet_ns: Some(QuietNs::encode(times)),
            ..Extra::default()
        })
        .unwrap();
        let back: Extra = serde_json::from_str(&line).unwrap();
        (back.quiet_ns.unwrap().times().unwrap(), line.len())
    }

    fn assert_bit_exact(times: &[f64]) -> usize {
        let (back, len) = round_trip(times);
        let bits = |v: &[f64]| v.iter().map(|t| t.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back), bits(times), "{times:?}");
        len
    }

    /// A seeded generator of jitter (no dependency for one test).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> u64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            self.0 >> 33
        }
    }

    #[test]
    fn the_scan_clock_times_are_whole_nanoseconds_to_the_encoder() {
        // The real clock, sampled back to back and across sleeps: every time is found as a
        // count (none written as milliseconds), and comes back bit for bit.
        use plc::scan::Clock;
        let clock = plc::scan::SystemClock::new();
        let mut times = Vec::new();
        for i in 0..3000 {
            if i % 100 == 0 {
                std::thread::sleep(Duration::from_micros(700));
            }
            times.push(clock.now().mono_ms);
        }
        let q = QuietNs::encode(&times);
        assert!(
            q.ms.is_empty(),
            "times not whole ns: {:?}",
            &q.ms[..q.ms.len().min(5)]
        );
        assert_bit_exact(&times);
    }

    #[test]
    fn a_count_is_found_for_clock_times_over_centuries_of_uptime() {
        let mut rng = Lcg(7);
        // Up to 2^62 ns (146 years) since the clock's start.
        for shift in 0..62 {
            for _ in 0..200 {
                let n = (1u64 << shift) + rng.next() % (1u64 << shift).max(1);
                let t = ms_of_ns(n);
                let m = ns_of_ms(t).unwrap_or_else(|| panic!("no count for {n} ns ({t} ms)"));
                assert_eq!(ms_of_ns(m).to_bits(), t.to_bits());
            }
        }
    }

    #[test]
    fn any_run_of_times_comes_back_bit_for_bit() {
        // Jittered 1 ms scans with overruns, virtual time (f64 sums, not whole ns), and times
        // no clock gives.
        let mut rng = Lcg(1);
        let mut n: u64 = 3_600_000_000_000;
        let real: Vec<f64> = (0..1000)
            .map(|i| {
                n += 1_000_000 - 40_000
                    + rng.next() % 80_000
                    + if i % 97 == 0 { 5_000_000 } else { 0 };
                ms_of_ns(n)
            })
            .collect();
        assert_bit_exact(&real);
        for step in [1.0, 0.1, 0.25, 2.5, 1.0 / 3.0] {
            let mut t = 0.0;
            let virt: Vec<f64> = (0..1000)
                .map(|_| {
                    t += step;
                    t
                })
                .collect();
            assert_bit_exact(&virt);
        }
        let odd = [
            0.0,
            -0.0,
            -1.5,
            f64::MIN_POSITIVE,
            5e-324,
            1e-7,
            1e300,
            -1e300,
            f64::MAX,
            123.456_789_012_345_67,
            9.3e15,
            0.0,
        ];
        assert_bit_exact(&odd);
        for t in odd {
            assert_bit_exact(&[t]);
        }
    }

    #[test]
    fn a_jittered_1_ms_scan_takes_well_under_half_the_bytes_of_version_2() {
        // An hour in, ±20 µs of uniform jitter: ~6 bytes a scan, against ~16 as decimal ms.
        let mut rng = Lcg(3);
        let mut n: u64 = 3_600_000_000_000;
        let times: Vec<f64> = (0..QUIET_CHUNK)
            .map(|_| {
                n += 1_000_000 - 20_000 + rng.next() % 40_000;
                ms_of_ns(n)
            })
            .collect();
        let v3 = assert_bit_exact(&times) as f64 / times.len() as f64;
        let v2 = serde_json::to_string(&Extra {
            quiet_ms: times.clone(),
            ..Extra::default()
        })
        .unwrap()
        .len() as f64
            / times.len() as f64;
        assert!(
            v3 < 6.5 && v3 * 2.5 < v2,
            "{v3:.2} bytes a scan (version 2: {v2:.2})"
        );
        // Virtual time's constant step costs two bytes a scan.
        let virt: Vec<f64> = (1..=QUIET_CHUNK).map(|k| k as f64).collect();
        let v = assert_bit_exact(&virt) as f64 / virt.len() as f64;
        assert!(v < 3.0, "{v:.2}");
    }

    #[test]
    fn a_bad_quiet_ns_line_says_what_is_wrong() {
        let q = |ms: Vec<(usize, f64)>| QuietNs {
            first: 1_000_000,
            step: 1_000_000,
            d: vec![0, 0],
            ms,
        };
        assert!(
            q(vec![(2, 1.0), (1, 2.0)])
                .times()
                .unwrap_err()
                .contains("not in order")
        );
        assert!(q(vec![(3, 1.0)]).times().unwrap_err().contains("past"));
        let before = QuietNs {
            first: -5,
            ..QuietNs::default()
        };
        assert!(
            before
                .times()
                .unwrap_err()
                .contains("before the clock's start")
        );
        assert_eq!(q(vec![(1, 7.5)]).times().unwrap(), vec![1.0, 7.5, 3.0]);
    }
}
