//! The ledger port: how the feed sequence makes feeds durable without the scan waiting.
//!
//! The program sends a [`LedgerRequest`] (intent before the baffle opens, result after it
//! closes, events) and, for intents, waits *in its state machine* (never in the scan) for a
//! [`LedgerAck`]. A [`LedgerWriter`] thread owns a [`FeedStore`] and works through a bounded
//! queue. What the queue has no room for waits in the port's backlog, in order, and goes out
//! on the next scans (and, at the latest, when the port is dropped at shutdown), so a slow
//! store delays records but does not lose them. A failing store, a writer that stopped or a
//! backlog past [`BACKLOG_MAX`] comes back as a failure ack, which the program turns into the
//! `LedgerFailed` alarm (no new feed starts).
//!
//! [`JsonlStore`] is the append-only JSON-lines store used until the SQLite ledger lands; the
//! `ledger` crate provides the SQLite one behind the same trait.

use crate::events::{Event, FeedOutcome};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc;

/// What the program intends to feed; durable before the baffle opens.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeedIntent {
    pub feed_id: u64,
    pub tag: u64,
    pub animal: String,
    pub profile: String,
    pub pellet_class: String,
    pub baffle_mm: f64,
    pub target_g: f64,
    pub predicted_g: f64,
    pub hold_ms: f64,
    /// Wall-clock time the intent was made, ms since the Unix epoch.
    pub wall_ms: i64,
}

/// How a feed's estimate (`FeedResult::estimated_g`) was made: what kind of number it is.
/// The program integrates the rate curve the feed was planned on over the baffle's opening
/// at every scan (`Program`'s `integrate_feed_mass`); what it knew of that opening decides
/// the basis. A measured mass, where there is one, is what counts, whatever the basis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EstimateBasis {
    /// The baffle's position was read at every scan of the feed, over a live servo link from
    /// a referenced drive (through an emergency stop or a fault too, and through the reset's
    /// reference run of a drive that kept its reference): the estimate is the model's best
    /// figure.
    Positions,
    /// For part of the feed (`FeedResult::unread_ms`) the position was not read: the servo
    /// link was lost, or the drive was not referenced (it lost its reference, and the reset's
    /// reference run until it found the home switch). Over that time the estimate assumed
    /// the last opening read held (or the feed's opening, while the opening move may still
    /// have been under way). The baffle cannot open further by itself, so the estimate is not
    /// below what flowed, up to the rate model's own error.
    UpperBound,
    /// The feed was recorded with its baffle not read closed (a stop over a lost servo link,
    /// or after the I/O side ended): the estimate runs to the record with the last opening
    /// read held; what flowed after it is not in it. It bounds nothing.
    LeftOpen,
    /// A feed a crash left open, recorded by the next start: the plan's mass
    /// (`FeedIntent::predicted_g`). How long the baffle stood open is not known.
    Planned,
}

impl EstimateBasis {
    /// The name stored in the ledger and the journal (`upper_bound`).
    pub fn as_str(self) -> &'static str {
        match self {
            EstimateBasis::Positions => "positions",
            EstimateBasis::UpperBound => "upper_bound",
            EstimateBasis::LeftOpen => "left_open",
            EstimateBasis::Planned => "planned",
        }
    }

    /// The basis named `s` ([`EstimateBasis::as_str`]), None for any other text.
    pub fn parse(s: &str) -> Option<Self> {
        [
            EstimateBasis::Positions,
            EstimateBasis::UpperBound,
            EstimateBasis::LeftOpen,
            EstimateBasis::Planned,
        ]
        .into_iter()
        .find(|b| b.as_str() == s)
    }
}

/// How a feed ended; recorded after the baffle is closed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeedResult {
    pub feed_id: u64,
    pub outcome: FeedOutcome,
    /// Time the baffle was actually held at the opening, ms. NaN, written as `null`, if not
    /// known: a feed a crash left open, recorded by the next start in the JSON-lines journal
    /// (the SQLite ledger leaves its column empty).
    #[serde(deserialize_with = "nan_if_null")]
    pub actual_hold_ms: f64,
    /// Estimate of the dispensed mass from the feed model, g; what kind of number it is,
    /// `basis` says. Without a measurement it is what is charged to the day's allowance,
    /// whatever the basis (an upper bound is the cautious figure to charge a ruminant).
    pub estimated_g: f64,
    /// Mass measured by the trough's load cell, where there is one.
    pub measured_g: Option<f64>,
    /// Wall-clock time the baffle was confirmed closed (or the feed given up), ms.
    pub closed_wall_ms: i64,
    /// How `estimated_g` was made. None: not recorded (a journal line written before it
    /// was), read as not known, never guessed from the outcome.
    #[serde(default)]
    pub basis: Option<EstimateBasis>,
    /// How long, from the opening command to the record, the baffle's position was not read,
    /// ms: the time over which the estimate assumed an opening (0 for basis `positions`).
    /// This, not the time the baffle may have stood open, since it is the figure the program
    /// measured and the one the estimate's doubt comes from: where the position was read, the
    /// time open is in the estimate already. None where it is not known: a feed a crash left
    /// open (the plan's mass), a record written before it was kept.
    #[serde(default)]
    pub unread_ms: Option<f64>,
}

impl FeedResult {
    /// The feed dispensed: it was measured, or its estimate is above 0 g. A feed that ended
    /// before its opening was commanded records neither (estimate 0 g, no measurement), and
    /// only a feed whose baffle opened starts the program's repeat window; [`LastFed`] reads
    /// the ledger by this rule. An opened feed cut short before the baffle moved (an
    /// emergency stop in the scan that commanded the opening) also records 0 g: it
    /// dispensed nothing and is not counted.
    pub fn dispensed(&self) -> bool {
        self.measured_g.is_some() || self.estimated_g > 0.0
    }
}

/// A tag's latest feed in a ledger that dispensed ([`FeedResult::dispensed`]; the latest
/// by feed id): the tag and when the feed ended, on the wall clock. The daemon hands each
/// tag's to the program at start-up (`Program::set_fed_before`), so that the repeat windows
/// (`acquisition.repeat_window_ms`) run on across a restart; they are in the trace's header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct LastFed {
    pub tag: u64,
    /// The feed's `closed_wall_ms`, ms since the Unix epoch: when its baffle was confirmed
    /// closed, or, for a feed a crash left open, the end of its planned hold
    /// ([`recovered_closed_wall_ms`]).
    pub closed_wall_ms: i64,
}

/// A number that may be `null` (NaN: not known), as serde_json writes a NaN.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// When a feed a crash left open is taken to have ended, recovered at `now_ms`: at the latest
/// when its planned hold did, so the meal counts on the day it was given (the restart may
/// be days later); at the latest now (a restart within the hold, `RestartSec=2`, dated the
/// end in the future, and the clock guard, which reads the ledger's newest time, raised
/// `ClockBehindLedger` until the clock passed it); never before the intent (with the clock
/// behind it, the end is the intent).
pub fn recovered_closed_wall_ms(intent: &FeedIntent, now_ms: i64) -> i64 {
    let planned = intent
        .wall_ms
        .saturating_add(intent.hold_ms.max(0.0) as i64);
    planned.min(now_ms.max(intent.wall_ms))
}

/// A request to the ledger writer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum LedgerRequest {
    Intent(FeedIntent),
    Result(FeedResult),
    Event(Event),
}

impl LedgerRequest {
    /// The feed a request concerns (none for events).
    pub fn feed_id(&self) -> Option<u64> {
        match self {
            LedgerRequest::Intent(i) => Some(i.feed_id),
            LedgerRequest::Result(r) => Some(r.feed_id),
            LedgerRequest::Event(_) => None,
        }
    }
}

/// Writes one request to a store and returns the ack the program gets (none for an event
/// that was recorded). The writer thread and the virtual-time station both use it.
pub fn apply(store: &mut dyn FeedStore, req: &LedgerRequest) -> Option<LedgerAck> {
    let done = match req {
        LedgerRequest::Intent(i) => store.record_intent(i),
        LedgerRequest::Result(r) => store.record_result(r),
        LedgerRequest::Event(e) => store.record_event(e),
    };
    match (req, done) {
        (_, Err(e)) => Some(LedgerAck::Failed {
            feed_id: req.feed_id(),
            reason: e.0,
        }),
        (LedgerRequest::Intent(i), Ok(())) => Some(LedgerAck::IntentDurable { feed_id: i.feed_id }),
        (LedgerRequest::Result(r), Ok(())) => Some(LedgerAck::ResultDurable { feed_id: r.feed_id }),
        (LedgerRequest::Event(_), Ok(())) => None,
    }
}

/// A store that keeps nothing and never fails (virtual-time runs that need no ledger).
#[derive(Debug, Default, Clone, Copy)]
pub struct NullStore;

impl FeedStore for NullStore {
    fn record_intent(&mut self, _: &FeedIntent) -> Result<(), StoreError> {
        Ok(())
    }
    fn record_result(&mut self, _: &FeedResult) -> Result<(), StoreError> {
        Ok(())
    }
    fn record_event(&mut self, _: &Event) -> Result<(), StoreError> {
        Ok(())
    }
    fn open_feeds(&mut self) -> Result<Vec<FeedIntent>, StoreError> {
        Ok(Vec::new())
    }
    fn max_feed_id(&mut self) -> Result<u64, StoreError> {
        Ok(0)
    }
}

/// The writer's answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "ack", rename_all = "snake_case")]
pub enum LedgerAck {
    /// The intent of this feed is durable: the baffle may open.
    IntentDurable { feed_id: u64 },
    /// The result of this feed is durable.
    ResultDurable { feed_id: u64 },
    /// A write failed (or the queue was full); `feed_id` if it concerned a feed.
    Failed {
        feed_id: Option<u64>,
        reason: String,
    },
}

/// A store error, with the backend's own message (path, statement, errno).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct StoreError(pub String);

/// A durable store of feeds and events. Implementations block; only the writer thread calls
/// them.
pub trait FeedStore: Send + std::fmt::Debug {
    /// Makes a feed's intent durable (fsync or equivalent before returning).
    fn record_intent(&mut self, intent: &FeedIntent) -> Result<(), StoreError>;
    /// Records a feed's result.
    fn record_result(&mut self, result: &FeedResult) -> Result<(), StoreError>;
    /// Records an event or alarm.
    fn record_event(&mut self, event: &Event) -> Result<(), StoreError>;
    /// Intents with no result yet (left open by a crash), oldest first.
    fn open_feeds(&mut self) -> Result<Vec<FeedIntent>, StoreError>;
    /// The largest feed id ever recorded (0 if none).
    fn max_feed_id(&mut self) -> Result<u64, StoreError>;
    /// A store that cannot write at all (a ledger that could not be opened): the writer
    /// counts it as down from the start, one attempt per record and no retries.
    fn unavailable(&self) -> bool {
        false
    }
    /// A check of the whole store that may take long (SQLite's integrity check reads every
    /// page of the file): the writer thread runs it once, before its first record, so that
    /// it does not delay the start of the scan (whose first act closes and homes a baffle a
    /// crash may have left open). A store that fails it fails every record with the reason.
    fn verify(&mut self) -> Result<(), StoreError> {
        Ok(())
    }
}

/// A store that cannot record (a ledger that could not be opened, or one that failed its
/// [`FeedStore::verify`]): every call fails with the reason, so the writer acks `Failed`
/// (once per record: it is [`FeedStore::unavailable`], so nothing is retried) and the
/// program raises `LedgerFailed` instead of feeding unrecorded.
#[derive(Debug, Clone)]
pub struct UnavailableStore {
    pub reason: String,
}

impl UnavailableStore {
    fn fail<T>(&self) -> Result<T, StoreError> {
        Err(StoreError(format!("ledger unavailable: {}", self.reason)))
    }
}

impl FeedStore for UnavailableStore {
    fn record_intent(&mut self, _: &FeedIntent) -> Result<(), StoreError> {
        self.fail()
    }
    fn record_result(&mut self, _: &FeedResult) -> Result<(), StoreError> {
        self.fail()
    }
    fn record_event(&mut self, _: &Event) -> Result<(), StoreError> {
        self.fail()
    }
    fn open_feeds(&mut self) -> Result<Vec<FeedIntent>, StoreError> {
        self.fail()
    }
    fn max_feed_id(&mut self) -> Result<u64, StoreError> {
        self.fail()
    }
    fn unavailable(&self) -> bool {
        true
    }
}

/// Append-only JSON-lines store: one [`LedgerRequest`] per line, fsynced after each intent.
///
/// The start-up's questions (feeds left open, the largest feed id, each tag's latest feed)
/// are answered from an [`Index`] read from the file once, at the first of them, and kept
/// up to date by every append after it: a long journal is read once, not once a question.
/// The store must be the file's only writer (the station's lock sees to that).
#[derive(Debug)]
pub struct JsonlStore {
    path: PathBuf,
    file: std::fs::File,
    index: Option<Index>,
}

/// What [`JsonlStore`]'s queries need of the journal, record by record.
#[derive(Debug, Default)]
struct Index {
    /// The tag of each feed id, from its intent.
    tags: std::collections::HashMap<u64, u64>,
    /// Feed ids with a result.
    done: std::collections::HashSet<u64>,
    /// Intents without a result (as yet), in journal order.
    open: Vec<FeedIntent>,
    max_feed_id: u64,
    /// For each tag, its latest (by feed id) feed that dispensed: (feed id, end).
    latest: std::collections::BTreeMap<u64, (u64, i64)>,
}

impl Index {
    fn add(&mut self, r: &LedgerRequest) {
        if let Some(id) = r.feed_id() {
            self.max_feed_id = self.max_feed_id.max(id);
        }
        match r {
            LedgerRequest::Intent(i) => {
                self.tags.insert(i.feed_id, i.tag);
                if !self.done.contains(&i.feed_id) {
                    self.open.push(i.clone());
                }
            }
            LedgerRequest::Result(r) => {
                if self.done.insert(r.feed_id) {
                    self.open.retain(|i| i.feed_id != r.feed_id);
                }
                // A result without its intent (before it) names no tag: left out.
                if let Some(&tag) = self.tags.get(&r.feed_id).filter(|_| r.dispensed()) {
                    let e = self
                        .latest
                        .entry(tag)
                        .or_insert((r.feed_id, r.closed_wall_ms));
                    if r.feed_id >= e.0 {
                        *e = (r.feed_id, r.closed_wall_ms);
                    }
                }
            }
            LedgerRequest::Event(_) => {}
        }
    }
}

impl JsonlStore {
    /// Opens (creating if needed) the file at `path`.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .map_err(|e| StoreError(format!("{}: {e}", dir.display())))?;
        }
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| StoreError(format!("{}: {e}", path.display())))?;
        Ok(JsonlStore {
            path: path.to_path_buf(),
            file,
            index: None,
        })
    }

    /// The index, read from the file at the first call.
    fn index(&mut self) -> Result<&Index, StoreError> {
        Ok(match &mut self.index {
            Some(ix) => ix,
            unread => {
                let mut ix = Index::default();
                for r in Self::read_all(&self.path)? {
                    ix.add(&r);
                }
                unread.insert(ix)
            }
        })
    }

    fn append(&mut self, req: &LedgerRequest, sync: bool) -> Result<(), StoreError> {
        let mut line = serde_json::to_string(req).map_err(|e| StoreError(e.to_string()))?;
        line.push('\n');
        let err = |e: std::io::Error| StoreError(format!("{}: {e}", self.path.display()));
        self.file.write_all(line.as_bytes()).map_err(err)?;
        // In the file from here (synced or not: a later read sees it), so in the index.
        if let Some(ix) = &mut self.index {
            ix.add(req);
        }
        if sync {
            self.file.sync_data().map_err(err)?;
        }
        Ok(())
    }

    /// Reads every record back; a torn last line (crash mid-write) is skipped, any other bad
    /// line is an error naming its line number.
    pub fn read_all(path: &Path) -> Result<Vec<LedgerRequest>, StoreError> {
        let f = match std::fs::File::open(path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(StoreError(format!("{}: {e}", path.display()))),
        };
        let lines: Vec<String> = std::io::BufReader::new(f)
            .lines()
            .collect::<Result<_, _>>()
            .map_err(|e| StoreError(format!("{}: {e}", path.display())))?;
        let mut out = Vec::new();
        for (i, line) in lines.iter().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            match serde_json::from_str(line) {
                Ok(r) => out.push(r),
                Err(_) if i + 1 == lines.len() => {} // torn tail
                Err(e) => {
                    return Err(StoreError(format!(
                        "{}:{}: bad record: {e}",
                        path.display(),
                        i + 1
                    )));
                }
            }
        }
        Ok(out)
    }
}

impl JsonlStore {
    /// For each tag, its latest feed in the file that dispensed ([`LastFed`]; the latest by
    /// feed id), where that feed ended at `since_wall_ms` or later (one dated ahead of the
    /// clock counts). Read after the start-up's results for the feeds left open are
    /// written, so that a feed a crash cut short counts too. By feed id.
    pub fn fed_since(&mut self, since_wall_ms: i64) -> Result<Vec<LastFed>, StoreError> {
        let mut fed: Vec<(u64, LastFed)> = self
            .index()?
            .latest
            .iter()
            .filter(|(_, (_, closed))| *closed >= since_wall_ms)
            .map(|(&tag, &(id, closed_wall_ms))| {
                (
                    id,
                    LastFed {
                        tag,
                        closed_wall_ms,
                    },
                )
            })
            .collect();
        fed.sort_by_key(|(id, _)| *id);
        Ok(fed.into_iter().map(|(_, f)| f).collect())
    }
}

impl FeedStore for JsonlStore {
    fn record_intent(&mut self, intent: &FeedIntent) -> Result<(), StoreError> {
        self.append(&LedgerRequest::Intent(intent.clone()), true)
    }
    fn record_result(&mut self, result: &FeedResult) -> Result<(), StoreError> {
        self.append(&LedgerRequest::Result(result.clone()), true)
    }
    fn record_event(&mut self, event: &Event) -> Result<(), StoreError> {
        self.append(&LedgerRequest::Event(event.clone()), false)
    }
    fn open_feeds(&mut self) -> Result<Vec<FeedIntent>, StoreError> {
        Ok(self.index()?.open.clone())
    }
    fn max_feed_id(&mut self) -> Result<u64, StoreError> {
        Ok(self.index()?.max_feed_id)
    }
}

/// Requests the port keeps while the writer's queue is full. A store that stays behind by
/// this many (minutes of events at the scan's rates) is stuck; past it the oldest event is
/// dropped, and a failure is reported. Intents and results are never dropped for room.
pub const BACKLOG_MAX: usize = 65_536;

/// The program's end of the ledger: a bounded queue to the writer thread, the backlog of what
/// it had no room for, and the writer's acks.
#[derive(Debug)]
pub struct LedgerPort {
    tx: mpsc::SyncSender<LedgerRequest>,
    acks: mpsc::Receiver<LedgerAck>,
    ack_tx: mpsc::Sender<LedgerAck>,
    backlog: VecDeque<LedgerRequest>,
    /// A full backlog has been reported (once until it drains).
    overflow_reported: bool,
    /// Set when the port is dropped: the writer's retries shorten to [`Retry::after_close`].
    closing: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl LedgerPort {
    /// Queues a request without blocking: behind any backlog, so the store sees requests in
    /// the order they were made. A writer that stopped, or a backlog past [`BACKLOG_MAX`], is
    /// reported as a `Failed` ack on the next [`LedgerPort::poll`].
    pub fn submit(&mut self, req: LedgerRequest) {
        self.backlog.push_back(req);
        self.flush();
        if self.backlog.len() > BACKLOG_MAX {
            let oldest_event = self
                .backlog
                .iter()
                .position(|r| matches!(r, LedgerRequest::Event(_)));
            let dropped = match oldest_event {
                Some(i) => self.backlog.remove(i),
                // Nothing but intents and results: the newest is refused, not an older one.
                None => self.backlog.pop_back(),
            };
            let critical = !matches!(dropped, Some(LedgerRequest::Event(_)));
            if critical || !self.overflow_reported {
                self.overflow_reported = true;
                let _ = self.ack_tx.send(LedgerAck::Failed {
                    feed_id: dropped.as_ref().and_then(LedgerRequest::feed_id),
                    reason: format!(
                        "ledger backlog of {BACKLOG_MAX} requests full (store too slow or \
                         stuck); dropped {}",
                        match dropped {
                            Some(LedgerRequest::Event(_)) => "the oldest event",
                            _ => "this request",
                        }
                    ),
                });
            }
        }
    }

    /// Moves what the writer's queue has room for from the backlog into it, oldest first.
    pub fn flush(&mut self) {
        while let Some(req) = self.backlog.pop_front() {
            match self.tx.try_send(req) {
                Ok(()) => {}
                Err(mpsc::TrySendError::Full(req)) => {
                    self.backlog.push_front(req);
                    return;
                }
                Err(mpsc::TrySendError::Disconnected(req)) => {
                    for r in std::iter::once(req).chain(self.backlog.drain(..)) {
                        let _ = self.ack_tx.send(LedgerAck::Failed {
                            feed_id: r.feed_id(),
                            reason: "ledger writer stopped".to_string(),
                        });
                    }
                    return;
                }
            }
        }
        self.overflow_reported = false;
    }

    /// Requests waiting for room in the writer's queue.
    pub fn backlog(&self) -> usize {
        self.backlog.len()
    }

    /// Reports a ledger failure found outside a write (e.g. the database could not be opened
    /// at start-up): the program raises `LedgerFailed` on its next scan.
    pub fn report_failure(&self, reason: String) {
        let _ = self.ack_tx.send(LedgerAck::Failed {
            feed_id: None,
            reason,
        });
    }

    /// Takes the acks that have arrived, without blocking.
    pub fn poll(&self) -> Vec<LedgerAck> {
        self.acks.try_iter().collect()
    }
}

impl Drop for LedgerPort {
    /// Hands the backlog to the writer, waiting for room (the scan has ended by then): a
    /// record made before a shutdown is not lost to a slow store.
    fn drop(&mut self) {
        self.closing
            .store(true, std::sync::atomic::Ordering::Relaxed);
        for req in self.backlog.drain(..) {
            if self.tx.send(req).is_err() {
                break;
            }
        }
    }
}

/// How long the writer retries a record that the store refused (a database locked by a
/// backup or a report, a brief I/O error): with back-off from 50 ms to 2 s, for `running`
/// while the station runs, and once the port is dropped at shutdown for `after_close` in all
/// (not per record; the service's stop time-out is 15 s). Intents, results and events alike:
/// the writer keeps the store's order, so what follows a refused record waits behind it. The
/// first failure is reported at once, so the program raises `LedgerFailed` and starts no
/// feed meanwhile; a write that succeeds on a retry sends its durable ack then. A record that
/// still fails is reported again and given up (an intent without a result is left to the
/// start-up recovery, which records it as interrupted), and the store counts as down: each
/// later record gets one attempt, without retries, until a write succeeds, so a store that
/// is gone for good neither grows the backlog nor holds a shutdown for a retry per record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Retry {
    pub running: std::time::Duration,
    pub after_close: std::time::Duration,
}

impl Default for Retry {
    fn default() -> Self {
        Retry {
            running: std::time::Duration::from_secs(60),
            after_close: std::time::Duration::from_secs(3),
        }
    }
}

/// What the writer thread knows of its store across records.
#[derive(Debug)]
struct WriterState {
    retry: Retry,
    /// A record was given up and nothing has been written since: one attempt per record.
    store_down: bool,
    /// When the writer first saw the port closed: `after_close` counts from here.
    closed_at: Option<std::time::Instant>,
}

impl WriterState {
    /// How much longer a record first tried at `start` may be retried (zero: give up).
    fn time_left(
        &mut self,
        start: std::time::Instant,
        closing: &std::sync::atomic::AtomicBool,
    ) -> std::time::Duration {
        let now = std::time::Instant::now();
        if closing.load(std::sync::atomic::Ordering::Relaxed) {
            self.closed_at.get_or_insert(now);
        }
        let running = self.retry.running.saturating_sub(now - start);
        match self.closed_at {
            Some(c) => running.min(self.retry.after_close.saturating_sub(now - c)),
            None => running,
        }
    }
}

fn write_with_retry(
    store: &mut dyn FeedStore,
    req: &LedgerRequest,
    state: &mut WriterState,
    closing: &std::sync::atomic::AtomicBool,
    acks: &mpsc::Sender<LedgerAck>,
) {
    let failed = |a: &Option<LedgerAck>| matches!(a, Some(LedgerAck::Failed { .. }));
    let start = std::time::Instant::now();
    let mut ack = apply(store, req);
    if failed(&ack) && !state.store_down {
        if let Some(a) = ack.take() {
            let _ = acks.send(a);
        }
        let mut wait = std::time::Duration::from_millis(50);
        loop {
            let left = state.time_left(start, closing);
            if left.is_zero() {
                state.store_down = true;
                if let Some(LedgerAck::Failed { feed_id, reason }) = ack.take() {
                    let _ = acks.send(LedgerAck::Failed {
                        feed_id,
                        reason: format!(
                            "{reason} (gave up after {:.1} s of retries)",
                            start.elapsed().as_secs_f64()
                        ),
                    });
                }
                return;
            }
            // The last wait ends with the time left, so a give-up is not late by a step.
            std::thread::sleep(wait.min(left));
            wait = (wait * 2).min(std::time::Duration::from_secs(2));
            ack = apply(store, req);
            if !failed(&ack) {
                break;
            }
        }
    }
    if !failed(&ack) {
        state.store_down = false;
    }
    if let Some(a) = ack {
        let _ = acks.send(a);
    }
}

/// Handle on the writer thread; dropping the port ends it after the queue drains.
#[derive(Debug)]
pub struct LedgerWriter {
    handle: Option<std::thread::JoinHandle<()>>,
}

impl LedgerWriter {
    /// Starts the writer thread over `store` with a queue of `capacity` requests.
    pub fn spawn(store: Box<dyn FeedStore>, capacity: usize) -> (LedgerPort, LedgerWriter) {
        Self::spawn_with(store, capacity, Retry::default())
    }

    /// [`LedgerWriter::spawn`] with its own retry limits (tests).
    pub fn spawn_with(
        mut store: Box<dyn FeedStore>,
        capacity: usize,
        retry: Retry,
    ) -> (LedgerPort, LedgerWriter) {
        let (tx, rx) = mpsc::sync_channel::<LedgerRequest>(capacity);
        let (ack_tx, acks) = mpsc::channel();
        let thread_acks = ack_tx.clone();
        let closing = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let thread_closing = closing.clone();
        let handle = std::thread::Builder::new()
            .name("ledger-writer".into())
            .spawn(move || {
                if !store.unavailable()
                    && let Err(e) = store.verify()
                {
                    store = Box::new(UnavailableStore { reason: e.0 });
                }
                let mut state = WriterState {
                    retry,
                    store_down: store.unavailable(),
                    closed_at: None,
                };
                for req in rx {
                    write_with_retry(
                        store.as_mut(),
                        &req,
                        &mut state,
                        &thread_closing,
                        &thread_acks,
                    );
                }
            })
            .expect("spawn ledger writer thread");
        (
            LedgerPort {
                tx,
                acks,
                ack_tx,
                backlog: VecDeque::new(),
                overflow_reported: false,
                closing,
            },
            LedgerWriter {
                handle: Some(handle),
            },
        )
    }

    /// Waits for the writer to drain its queue (call after dropping the port).
    pub fn join(mut self) {
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::events::EventKind;

    fn intent(id: u64) -> FeedIntent {
        FeedIntent {
            feed_id: id,
            tag: 300,
            animal: "lamb-300".into(),
            profile: "Lamb".into(),
            pellet_class: "A".into(),
            baffle_mm: 28.0,
            target_g: 300.0,
            predicted_g: 300.0,
            hold_ms: 350.0,
            wall_ms: 0,
        }
    }

    #[test]
    fn jsonl_store_finds_open_feeds_and_survives_a_torn_tail() {
        let dir = std::env::temp_dir().join(format!("plc-ledger-{}", std::process::id()));
        let path = dir.join("feeds.jsonl");
        let _ = std::fs::remove_file(&path);
        let mut s = JsonlStore::open(&path).unwrap();
        s.record_intent(&intent(1)).unwrap();
        s.record_result(&FeedResult {
            feed_id: 1,
            outcome: FeedOutcome::Completed,
            actual_hold_ms: 350.0,
            estimated_g: 300.0,
            measured_g: None,
            closed_wall_ms: 1,
            basis: Some(EstimateBasis::Positions),
            unread_ms: Some(0.0),
        })
        .unwrap();
        s.record_intent(&intent(2)).unwrap();
        s.record_event(&Event {
            t_ms: 0.0,
            wall_ms: 0,
            kind: EventKind::Homed,
        })
        .unwrap();
        drop(s);
        // A crash mid-write leaves half a line.
        std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .unwrap()
            .write_all(b"{\"type\":\"intent\",\"feed_")
            .unwrap();
        let mut s = JsonlStore::open(&path).unwrap();
        let open = s.open_feeds().unwrap();
        assert_eq!(open.len(), 1);
        assert_eq!(open[0].feed_id, 2);
        assert_eq!(s.max_feed_id().unwrap(), 2);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A journal line written before the estimate's basis was kept reads with no basis and
    /// no unread time: not known, not guessed from its outcome.
    #[test]
    fn an_old_journal_result_has_no_basis() {
        let line = r#"{"type":"result","feed_id":6,"outcome":"interrupted","actual_hold_ms":18570.9,"estimated_g":3259.5,"measured_g":null,"closed_wall_ms":1}"#;
        let LedgerRequest::Result(r) = serde_json::from_str(line).unwrap() else {
            panic!("not a result");
        };
        assert_eq!((r.basis, r.unread_ms), (None, None));
        assert_eq!(r.estimated_g, 3259.5);
        // A new one writes both, by name.
        let new = serde_json::to_string(&LedgerRequest::Result(FeedResult {
            basis: Some(EstimateBasis::UpperBound),
            unread_ms: Some(18_415.0),
            ..r
        }))
        .unwrap();
        assert!(
            new.contains(r#""basis":"upper_bound","unread_ms":18415.0"#),
            "{new}"
        );
    }

    /// Each tag's latest feed in the journal that dispensed: a later feed that never opened
    /// (0 g, unmeasured) and one still open do not count; a measured feed does, whatever its
    /// estimate; a tag whose latest such feed ended before `since` is left out.
    #[test]
    fn jsonl_fed_since_is_each_tag_s_latest_feed_that_dispensed() {
        let dir = std::env::temp_dir().join(format!("plc-last-fed-{}", std::process::id()));
        let path = dir.join("feeds.jsonl");
        let _ = std::fs::remove_file(&path);
        let mut s = JsonlStore::open(&path).unwrap();
        assert_eq!(s.fed_since(0).unwrap(), vec![]);
        let fed = |s: &mut JsonlStore, id: u64, tag: u64, est: f64, measured: Option<f64>| {
            s.record_intent(&FeedIntent { tag, ..intent(id) }).unwrap();
            s.record_result(&FeedResult {
                feed_id: id,
                outcome: FeedOutcome::Completed,
                actual_hold_ms: 350.0,
                estimated_g: est,
                measured_g: measured,
                closed_wall_ms: 1000 * id as i64,
                basis: Some(EstimateBasis::Positions),
                unread_ms: Some(0.0),
            })
            .unwrap();
        };
        fed(&mut s, 1, 300, 300.0, None);
        fed(&mut s, 2, 477, 0.0, Some(-0.5));
        fed(&mut s, 3, 236, 0.0, None);
        fed(&mut s, 4, 300, 300.0, None);
        fed(&mut s, 5, 300, 0.0, None);
        s.record_intent(&FeedIntent {
            tag: 236,
            ..intent(6)
        })
        .unwrap();
        let at = |tag, ms| LastFed {
            tag,
            closed_wall_ms: ms,
        };
        assert_eq!(s.fed_since(0).unwrap(), vec![at(477, 2000), at(300, 4000)]);
        assert_eq!(s.fed_since(2001).unwrap(), vec![at(300, 4000)]);
        assert_eq!(s.fed_since(4001).unwrap(), vec![]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The index a store answers from once it has read the file, kept by its appends, gives
    /// what a fresh read of the file gives, after every record: intents, results that
    /// dispensed or not, a result for a feed without an intent, events.
    #[test]
    fn jsonl_index_kept_by_appends_answers_as_a_fresh_read() {
        let dir = std::env::temp_dir().join(format!("plc-index-{}", std::process::id()));
        let path = dir.join("feeds.jsonl");
        let _ = std::fs::remove_file(&path);
        let mut live = JsonlStore::open(&path).unwrap();
        let answers = |s: &mut JsonlStore| {
            (
                s.open_feeds().unwrap(),
                s.max_feed_id().unwrap(),
                s.fed_since(0).unwrap(),
                s.fed_since(3500).unwrap(),
            )
        };
        // Read (and indexed) before the first record.
        assert_eq!(answers(&mut live), (vec![], 0, vec![], vec![]));
        let result = |id: u64, est: f64| FeedResult {
            feed_id: id,
            outcome: FeedOutcome::Completed,
            actual_hold_ms: 350.0,
            estimated_g: est,
            measured_g: None,
            closed_wall_ms: 1000 * id as i64,
            basis: Some(EstimateBasis::Positions),
            unread_ms: Some(0.0),
        };
        let tagged = |id: u64, tag: u64| FeedIntent { tag, ..intent(id) };
        let homed = Event {
            t_ms: 0.0,
            wall_ms: 0,
            kind: EventKind::Homed,
        };
        let steps: Vec<LedgerRequest> = vec![
            LedgerRequest::Intent(tagged(1, 300)),
            LedgerRequest::Intent(tagged(2, 236)),
            LedgerRequest::Result(result(2, 450.0)),
            LedgerRequest::Event(homed.clone()),
            LedgerRequest::Result(result(9, 100.0)),
            LedgerRequest::Result(result(1, 0.0)),
            LedgerRequest::Intent(tagged(4, 300)),
            LedgerRequest::Result(result(4, 300.0)),
            LedgerRequest::Intent(tagged(5, 477)),
            LedgerRequest::Intent(tagged(6, 236)),
            LedgerRequest::Result(result(6, 450.0)),
        ];
        let mut seen = Vec::new();
        for r in steps {
            match &r {
                LedgerRequest::Intent(i) => live.record_intent(i),
                LedgerRequest::Result(x) => live.record_result(x),
                LedgerRequest::Event(e) => live.record_event(e),
            }
            .unwrap();
            let got = answers(&mut live);
            let fresh = answers(&mut JsonlStore::open(&path).unwrap());
            assert_eq!(got, fresh, "after {r:?}");
            seen.push(got);
        }
        // The sequence reached the cases it is for: feed 5 open, 9 the largest id, the
        // ewe's latest feed the 6th, the lamb's the 4th (its 1st dispensed nothing).
        let at = |tag, ms| LastFed {
            tag,
            closed_wall_ms: ms,
        };
        let last = seen.last().unwrap();
        assert_eq!(last.0.iter().map(|i| i.feed_id).collect::<Vec<_>>(), [5]);
        assert_eq!(last.1, 9);
        assert_eq!(last.2, vec![at(300, 4000), at(236, 6000)]);
        assert_eq!(last.3, vec![at(300, 4000), at(236, 6000)]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[derive(Debug)]
    struct Failing;
    impl FeedStore for Failing {
        fn record_intent(&mut self, _: &FeedIntent) -> Result<(), StoreError> {
            Err(StoreError("disk full".into()))
        }
        fn record_result(&mut self, _: &FeedResult) -> Result<(), StoreError> {
            Ok(())
        }
        fn record_event(&mut self, _: &Event) -> Result<(), StoreError> {
            Ok(())
        }
        fn open_feeds(&mut self) -> Result<Vec<FeedIntent>, StoreError> {
            Ok(vec![])
        }
        fn max_feed_id(&mut self) -> Result<u64, StoreError> {
            Ok(0)
        }
    }

    #[test]
    fn writer_reports_store_failures_as_acks() {
        let quick = Retry {
            running: std::time::Duration::from_millis(200),
            after_close: std::time::Duration::from_millis(200),
        };
        let (mut port, writer) = LedgerWriter::spawn_with(Box::new(Failing), 4, quick);
        port.submit(LedgerRequest::Intent(intent(7)));
        let ack = loop {
            if let Some(a) = port.poll().pop() {
                break a;
            }
            std::thread::yield_now();
        };
        assert_eq!(
            ack,
            LedgerAck::Failed {
                feed_id: Some(7),
                reason: "disk full".into()
            }
        );
        drop(port);
        writer.join();
    }

    /// A store whose first `fails` writes of a result or an event fail (a database locked
    /// for a while), or every write while `down` is set; it keeps the results' feed ids
    /// (events as 0) and counts every attempt.
    #[derive(Debug, Default)]
    struct LockedForAWhile {
        fails: u32,
        down: std::sync::Arc<std::sync::atomic::AtomicBool>,
        results: std::sync::Arc<std::sync::Mutex<Vec<u64>>>,
        attempts: std::sync::Arc<std::sync::atomic::AtomicUsize>,
    }
    impl LockedForAWhile {
        fn write(&mut self, id: u64) -> Result<(), StoreError> {
            self.attempts
                .fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            if self.down.load(std::sync::atomic::Ordering::SeqCst) {
                return Err(StoreError("disk I/O error".into()));
            }
            if self.fails > 0 {
                self.fails -= 1;
                return Err(StoreError("database is locked".into()));
            }
            self.results.lock().unwrap().push(id);
            Ok(())
        }
    }
    impl FeedStore for LockedForAWhile {
        fn record_intent(&mut self, _: &FeedIntent) -> Result<(), StoreError> {
            Ok(())
        }
        fn record_result(&mut self, r: &FeedResult) -> Result<(), StoreError> {
            self.write(r.feed_id)
        }
        fn record_event(&mut self, _: &Event) -> Result<(), StoreError> {
            self.write(0)
        }
        fn open_feeds(&mut self) -> Result<Vec<FeedIntent>, StoreError> {
            Ok(vec![])
        }
        fn max_feed_id(&mut self) -> Result<u64, StoreError> {
            Ok(0)
        }
    }

    fn result(id: u64) -> FeedResult {
        FeedResult {
            feed_id: id,
            outcome: FeedOutcome::Completed,
            actual_hold_ms: 350.0,
            estimated_g: 300.0,
            measured_g: Some(311.0),
            closed_wall_ms: 1,
            basis: Some(EstimateBasis::Positions),
            unread_ms: Some(0.0),
        }
    }

    #[test]
    fn a_result_the_store_refuses_for_a_while_is_retried_until_it_is_written() {
        let results = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let store = LockedForAWhile {
            fails: 3,
            results: results.clone(),
            ..Default::default()
        };
        let (mut port, writer) = LedgerWriter::spawn(Box::new(store), 4);
        port.submit(LedgerRequest::Result(result(5)));
        let acks = acks_until(&port, |a| {
            a.iter()
                .any(|a| matches!(a, LedgerAck::ResultDurable { .. }))
        });
        // The first failure is reported at once (the alarm), then the retry's success.
        assert!(
            matches!(&acks[0], LedgerAck::Failed { feed_id: Some(5), reason } if reason == "database is locked")
        );
        assert_eq!(acks.last(), Some(&LedgerAck::ResultDurable { feed_id: 5 }));
        drop(port);
        writer.join();
        assert_eq!(*results.lock().unwrap(), vec![5]);
    }

    #[test]
    fn a_result_that_keeps_failing_is_given_up_soon_after_shutdown() {
        let results = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let store = LockedForAWhile {
            fails: u32::MAX,
            results: results.clone(),
            ..Default::default()
        };
        let retry = Retry {
            running: std::time::Duration::from_secs(600),
            after_close: std::time::Duration::from_millis(300),
        };
        let (mut port, writer) = LedgerWriter::spawn_with(Box::new(store), 4, retry);
        port.submit(LedgerRequest::Result(result(6)));
        std::thread::sleep(std::time::Duration::from_millis(100));
        let t0 = std::time::Instant::now();
        drop(port);
        writer.join();
        // Bounded by after_close and the last back-off step, far inside the 600 s.
        assert!(t0.elapsed().as_secs_f64() < 5.0, "{:?}", t0.elapsed());
        assert!(results.lock().unwrap().is_empty());
    }

    fn homed(t_ms: f64) -> LedgerRequest {
        LedgerRequest::Event(Event {
            t_ms,
            wall_ms: 0,
            kind: EventKind::Homed,
        })
    }

    /// Polls until `done` holds for the acks so far (10 s at most), and returns them.
    fn acks_until(port: &LedgerPort, done: impl Fn(&[LedgerAck]) -> bool) -> Vec<LedgerAck> {
        let mut acks = Vec::new();
        let t0 = std::time::Instant::now();
        while !done(&acks) {
            assert!(t0.elapsed().as_secs() < 10, "waited 10 s: {acks:?}");
            acks.extend(port.poll());
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
        acks
    }

    #[test]
    fn an_event_the_store_refuses_for_a_while_is_retried_in_order_before_what_follows() {
        let results = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let store = LockedForAWhile {
            fails: 3,
            results: results.clone(),
            ..Default::default()
        };
        let (mut port, writer) = LedgerWriter::spawn(Box::new(store), 4);
        port.submit(homed(1.0));
        port.submit(LedgerRequest::Result(result(8)));
        let acks = acks_until(&port, |a| {
            a.contains(&LedgerAck::ResultDurable { feed_id: 8 })
        });
        // The refusal is reported at once (the alarm); the event was written, then the result.
        assert!(
            matches!(&acks[0], LedgerAck::Failed { feed_id: None, reason } if reason == "database is locked"),
            "{acks:?}"
        );
        drop(port);
        writer.join();
        // Before, an event had one attempt: the log lost it and only the result was kept.
        assert_eq!(*results.lock().unwrap(), vec![0, 8]);
    }

    #[test]
    fn with_the_store_gone_a_shutdown_retries_for_after_close_in_all_not_per_record() {
        let store = LockedForAWhile {
            fails: u32::MAX,
            ..Default::default()
        };
        let attempts = store.attempts.clone();
        let retry = Retry {
            running: std::time::Duration::from_secs(600),
            after_close: std::time::Duration::from_millis(200),
        };
        let (mut port, writer) = LedgerWriter::spawn_with(Box::new(store), 16, retry);
        port.submit(LedgerRequest::Result(result(1)));
        for id in 2..=6 {
            port.submit(LedgerRequest::Result(result(id)));
            port.submit(homed(id as f64));
        }
        // The first result is being retried; the other ten wait behind it.
        acks_until(&port, |a| !a.is_empty());
        drop(port);
        writer.join();
        // The first record's retries end 200 ms after the close (steps of 50, 100 and the
        // last 50 ms: 4 attempts, more only if this thread was slow to close the port, 8 if
        // it took 600 ms); the store is then down, and each of the ten records behind it is
        // tried once. Before, every result had 200 ms of retries of its own (29 attempts).
        let n = attempts.load(std::sync::atomic::Ordering::SeqCst);
        assert!((11..=10 + 8).contains(&n), "{n} attempts");
    }

    #[test]
    fn a_store_given_up_gets_one_attempt_per_record_until_a_write_succeeds() {
        let store = LockedForAWhile::default();
        let down = store.down.clone();
        let attempts = store.attempts.clone();
        let results = store.results.clone();
        let tries = || attempts.load(std::sync::atomic::Ordering::SeqCst);
        let retry = Retry {
            running: std::time::Duration::from_millis(120),
            after_close: std::time::Duration::from_secs(5),
        };
        let (mut port, writer) = LedgerWriter::spawn_with(Box::new(store), 4, retry);
        down.store(true, std::sync::atomic::Ordering::SeqCst);
        port.submit(LedgerRequest::Result(result(1)));
        let gave_up = |a: &[LedgerAck]| {
            a.iter().any(
                |a| matches!(a, LedgerAck::Failed { reason, .. } if reason.contains("gave up")),
            )
        };
        acks_until(&port, gave_up);
        // Down: the next record is tried once and reported, with no retries behind it.
        let before = tries();
        port.submit(LedgerRequest::Result(result(2)));
        let acks = acks_until(&port, |a| !a.is_empty());
        assert!(
            matches!(
                &acks[..],
                [LedgerAck::Failed {
                    feed_id: Some(2),
                    ..
                }]
            ),
            "{acks:?}"
        );
        std::thread::sleep(std::time::Duration::from_millis(200));
        assert_eq!(
            tries() - before,
            1,
            "a record of a store given up is retried"
        );
        // The store is back: a write that succeeds ends it, and a later refusal is retried.
        down.store(false, std::sync::atomic::Ordering::SeqCst);
        port.submit(LedgerRequest::Result(result(3)));
        acks_until(&port, |a| {
            a.contains(&LedgerAck::ResultDurable { feed_id: 3 })
        });
        down.store(true, std::sync::atomic::Ordering::SeqCst);
        port.submit(LedgerRequest::Result(result(4)));
        acks_until(&port, |a| !a.is_empty());
        down.store(false, std::sync::atomic::Ordering::SeqCst);
        acks_until(&port, |a| {
            a.contains(&LedgerAck::ResultDurable { feed_id: 4 })
        });
        drop(port);
        writer.join();
        assert_eq!(*results.lock().unwrap(), vec![3, 4]);
    }

    /// A store that holds every write until the test opens its gate, and keeps what it got.
    #[derive(Debug)]
    struct Gated {
        gate: std::sync::Arc<(std::sync::Mutex<bool>, std::sync::Condvar)>,
        seen: std::sync::Arc<std::sync::Mutex<Vec<Option<u64>>>>,
    }
    impl Gated {
        fn wait(&self) {
            let (open, cv) = &*self.gate;
            let mut g = open.lock().unwrap();
            while !*g {
                g = cv.wait(g).unwrap();
            }
        }
        fn keep(&self, id: Option<u64>) -> Result<(), StoreError> {
            self.wait();
            self.seen.lock().unwrap().push(id);
            Ok(())
        }
    }
    impl FeedStore for Gated {
        fn record_intent(&mut self, i: &FeedIntent) -> Result<(), StoreError> {
            self.keep(Some(i.feed_id))
        }
        fn record_result(&mut self, r: &FeedResult) -> Result<(), StoreError> {
            self.keep(Some(r.feed_id + 1000))
        }
        fn record_event(&mut self, _: &Event) -> Result<(), StoreError> {
            self.keep(None)
        }
        fn open_feeds(&mut self) -> Result<Vec<FeedIntent>, StoreError> {
            Ok(vec![])
        }
        fn max_feed_id(&mut self) -> Result<u64, StoreError> {
            Ok(0)
        }
    }

    #[test]
    fn a_stuck_store_delays_records_in_order_and_loses_none() {
        let gate = std::sync::Arc::new((std::sync::Mutex::new(false), std::sync::Condvar::new()));
        let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let store = Gated {
            gate: gate.clone(),
            seen: seen.clone(),
        };
        // A queue of 2: the third request onwards cannot go in while the store is stuck.
        let (mut port, writer) = LedgerWriter::spawn(Box::new(store), 2);
        let mut want = Vec::new();
        for id in 1..=20u64 {
            port.submit(LedgerRequest::Intent(intent(id)));
            port.submit(LedgerRequest::Event(Event {
                t_ms: id as f64,
                wall_ms: 0,
                kind: EventKind::Homed,
            }));
            port.submit(LedgerRequest::Result(FeedResult {
                feed_id: id,
                outcome: FeedOutcome::Completed,
                actual_hold_ms: 350.0,
                estimated_g: 300.0,
                measured_g: None,
                closed_wall_ms: 1,
                basis: Some(EstimateBasis::Positions),
                unread_ms: Some(0.0),
            }));
            want.extend([Some(id), None, Some(id + 1000)]);
        }
        // Before: a full queue was a failure, and the request was gone.
        assert!(port.backlog() >= 50, "backlog {}", port.backlog());
        port.flush();
        assert!(port.poll().is_empty(), "a slow store is not a failure");
        // The store comes back; the last requests go out when the port is dropped.
        let (open, cv) = &*gate;
        *open.lock().unwrap() = true;
        cv.notify_all();
        drop(port);
        writer.join();
        assert_eq!(*seen.lock().unwrap(), want);
    }

    #[test]
    fn past_the_backlog_limit_events_go_first_and_it_is_reported() {
        let gate = std::sync::Arc::new((std::sync::Mutex::new(false), std::sync::Condvar::new()));
        let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let store = Gated {
            gate: gate.clone(),
            seen: seen.clone(),
        };
        let (mut port, writer) = LedgerWriter::spawn(Box::new(store), 1);
        port.submit(LedgerRequest::Intent(intent(1)));
        for i in 0..BACKLOG_MAX + 10 {
            port.submit(LedgerRequest::Event(Event {
                t_ms: i as f64,
                wall_ms: 0,
                kind: EventKind::Homed,
            }));
        }
        port.submit(LedgerRequest::Intent(intent(2)));
        assert!(port.backlog() <= BACKLOG_MAX);
        let acks = port.poll();
        assert_eq!(acks.len(), 1, "{acks:?}");
        assert!(
            matches!(&acks[0], LedgerAck::Failed { feed_id: None, reason } if reason.contains("backlog"))
        );
        let (open, cv) = &*gate;
        *open.lock().unwrap() = true;
        cv.notify_all();
        drop(port);
        writer.join();
        let seen = seen.lock().unwrap();
        // Both intents are kept; only events made room.
        assert_eq!(seen.iter().filter(|s| s.is_some()).count(), 2);
        assert_eq!(seen.last(), Some(&Some(2)));
    }
}
