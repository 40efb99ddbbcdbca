//! The real-time station: the scan thread, the simulated plant (or field bus) on its own
//! thread, the ledger writer, the event log, the touch panel's HTTP endpoint, and an orderly
//! shutdown that finishes or aborts the feed and closes the baffle before exiting. An I/O
//! side that ends before it is told to (a field bus task, or the simulated plant's thread,
//! by a panic or otherwise) takes every link down in the image the program reads, so its
//! fail-safe trips as on a lost bus, and the station stops with an error (for the service
//! manager to restart it).

use crate::Error;
use crate::config::{IoKind, LedgerKind, Loaded};
use plc::events::{Event, EventKind, FeedOutcome};
use plc::ledger::{FeedResult, FeedStore, JsonlStore, LedgerWriter};
use plc::program::{Command, Learned, Program};
use plc::rations::{FixedRation, RationPolicy};
use plc::scan::{self, LoopSummary, Ports, Status, SystemClock, WatchExchange};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// The I/O side of a running station.
enum Io {
    /// The simulated plant's thread (its dispensed mass at the end); `None` once joined.
    Plant(Option<std::thread::JoinHandle<f64>>),
    Bus(tokio::task::JoinHandle<Result<(), fieldbus::error::BusError>>),
}

/// How the I/O side ended.
enum IoEnd {
    Bus(BusResult),
    Plant(std::thread::Result<f64>),
}

/// Waits until the I/O side has ended (never, for a plant already joined).
async fn io_end(io: &mut Io) -> IoEnd {
    match io {
        Io::Bus(task) => IoEnd::Bus(task.await),
        Io::Plant(slot) => loop {
            if let Some(t) = slot.take_if(|t| t.is_finished()) {
                return IoEnd::Plant(t.join());
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        },
    }
}

/// The simulated station as the plant thread drives it each millisecond: [`plant::Plant`]
/// (tests put a failing one in its place).
pub(crate) trait SimDevices: Send {
    fn apply_outputs(&mut self, out: &plc::image::OutputImage);
    fn step(&mut self, dt_s: f64);
    fn read_inputs(&self, img: &mut plc::image::InputImage);
    /// The mass the plant dispensed, g.
    fn dispensed_g(&self) -> f64;
}

impl SimDevices for plant::Plant {
    fn apply_outputs(&mut self, out: &plc::image::OutputImage) {
        plant::Plant::apply_outputs(self, out);
    }
    fn step(&mut self, dt_s: f64) {
        plant::Plant::step(self, dt_s);
    }
    fn read_inputs(&self, img: &mut plc::image::InputImage) {
        plant::Plant::read_inputs(self, img);
    }
    fn dispensed_g(&self) -> f64 {
        self.stats().dispensed_g
    }
}

/// What the plant thread drives, made from the station's plant (tests wrap it).
pub(crate) type PlantWrap = Box<dyn FnOnce(plant::Plant) -> Box<dyn SimDevices> + Send>;

/// Why the plant thread ended before it was told to.
fn plant_end_reason(r: &std::thread::Result<f64>) -> String {
    match r {
        Ok(_) => "the simulated plant thread ended on its own".into(),
        Err(panic) => {
            let msg = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "no message".into());
            format!("the simulated plant thread panicked: {msg}")
        }
    }
}

/// How old the simulated plant thread's inputs may be before it counts as stuck: it brings
/// them in every millisecond, so a second is a thousand missed steps (a machine starved
/// for CPU that long is not running the scan either).
const PLANT_STUCK_AFTER: Duration = Duration::from_secs(1);

/// Which devices' inputs are older than their limit (`fieldbus::heartbeat`): a bus master
/// or the plant's thread that is stuck, not ended, would otherwise leave them reading up
/// with stale data, the I/O module's emergency stop among them.
#[derive(Debug, Clone)]
struct StuckCheck {
    beats: Arc<fieldbus::heartbeat::Heartbeats>,
    /// By `fieldbus::heartbeat::DEVICES`; None: not checked (not on this bus).
    limits: [Option<Duration>; 4],
}

impl StuckCheck {
    /// Every device checked against `limit`.
    fn all(beats: Arc<fieldbus::heartbeat::Heartbeats>, limit: Duration) -> StuckCheck {
        StuckCheck {
            beats,
            limits: [Some(limit); 4],
        }
    }

    /// Each device against its line's limit ([`fieldbus::heartbeat::stuck_after`]).
    fn bus(beats: Arc<fieldbus::heartbeat::Heartbeats>, cfg: &fieldbus::BusConfig) -> StuckCheck {
        StuckCheck {
            beats,
            limits: fieldbus::heartbeat::DEVICES.map(|d| fieldbus::heartbeat::stuck_after(cfg, d)),
        }
    }

    /// The devices whose link reads up in `links` with inputs older than their limit, and
    /// how old.
    fn stuck(
        &self,
        mut links: plc::image::LinkStatus,
        now: Instant,
    ) -> Vec<(&'static str, Duration)> {
        let mut out = Vec::new();
        for (i, dev) in fieldbus::heartbeat::DEVICES.into_iter().enumerate() {
            let (Some(limit), Some(age)) = (self.limits[i], self.beats.age(dev, now)) else {
                continue;
            };
            if age > limit && links.get_mut(dev).is_some_and(|up| *up) {
                out.push((dev, age));
            }
        }
        out
    }
}

/// The scan's exchange, reading a device's link down while [`StuckCheck`] finds its inputs
/// stale. The program then raises the link's alarm after `safety.comm_loss_ms` and fails
/// safe, as for any lost device; fresh data brings the link back. Only atomics are read
/// here: the scan does not wait.
///
/// A device it reads down has its data's age published as held
/// ([`plc::image::HeldAges`]), unless the I/O side published one: the age when it was
/// first found stuck, the same on every scan it stays stuck, so the program dates the
/// data's last reading and the image does not change from scan to scan.
struct StuckGuard {
    inner: Box<dyn scan::Exchange>,
    check: StuckCheck,
    /// The age published for each device while stuck, ms.
    held: plc::image::HeldAges,
}

impl StuckGuard {
    fn new(inner: Box<dyn scan::Exchange>, check: StuckCheck) -> StuckGuard {
        StuckGuard {
            inner,
            check,
            held: plc::image::HeldAges::default(),
        }
    }
}

impl scan::Exchange for StuckGuard {
    fn read_inputs(&mut self, img: &mut plc::image::InputImage) {
        self.inner.read_inputs(img);
        let stuck = self.check.stuck(img.links, Instant::now());
        for dev in fieldbus::heartbeat::DEVICES {
            let Some(held) = self.held.get_mut(dev) else {
                continue;
            };
            let Some(&(_, age)) = stuck.iter().find(|(d, _)| *d == dev) else {
                *held = None;
                continue;
            };
            if let Some(up) = img.links.get_mut(dev) {
                *up = false;
            }
            let ms = *held.get_or_insert(u32::try_from(age.as_millis()).unwrap_or(u32::MAX));
            if let Some(h) = img.held.get_mut(dev) {
                h.get_or_insert(ms);
            }
        }
    }
    fn write_outputs(&mut self, out: &plc::image::OutputImage) {
        self.inner.write_outputs(out);
    }
}

/// Logs each device the scan reads down because its inputs stopped coming while its link
/// read up ([`StuckGuard`]), once when it starts and once when data comes again; `what`
/// names the I/O side. Ends with the I/O side's image.
/// How often the scan's lateness is looked at while it runs, and the share of missed
/// periods in that time above which it is logged as a warning. At 1 ms, 1 % is 600
/// periods a minute: a machine that busy shifts every hold by a period now and then.
pub const LATENESS_WINDOW: Duration = Duration::from_secs(60);
/// See [`LATENESS_WINDOW`].
pub const LATENESS_WARN_SHARE: f64 = 0.01;

/// The warning for a window of `elapsed` in which the scan ran `scans` times at `period`:
/// the missed periods and their share, if above [`LATENESS_WARN_SHARE`].
fn lateness_warning(scans: u64, elapsed: Duration, period: Duration) -> Option<(u64, f64)> {
    let due = (elapsed.as_secs_f64() / period.as_secs_f64()).floor();
    if due < 1.0 {
        return None;
    }
    let missed = (due - scans as f64).max(0.0);
    let share = missed / due;
    (share > LATENESS_WARN_SHARE).then_some((missed as u64, share))
}

/// Warns while the scan runs late: every [`LATENESS_WINDOW`], the periods the scan's count
/// fell behind the clock in that time (the scan skips missed periods, it does not replay
/// them), when above [`LATENESS_WARN_SHARE`]. At most one line a window; the exit summary
/// still gives the whole run's figures.
async fn log_scan_lateness(status: tokio::sync::watch::Receiver<Status>, period: Duration) {
    let mut since = Instant::now();
    let mut from = status.borrow().counters.scans;
    loop {
        tokio::time::sleep(LATENESS_WINDOW).await;
        if status.has_changed().is_err() {
            return;
        }
        let now = Instant::now();
        let scans = status.borrow().counters.scans;
        let elapsed = now - since;
        if let Some((missed, share)) = lateness_warning(scans - from.min(scans), elapsed, period) {
            tracing::warn!(
                missed,
                share_pct = format!("{:.1}", share * 100.0),
                period_ms = format!("{:.1}", period.as_secs_f64() * 1000.0),
                window_s = format!("{:.1}", elapsed.as_secs_f64()),
                "the scan ran late: periods missed in the last window (the machine is too \
                 busy for the scan period; holds are timed to the period)"
            );
        }
        since = now;
        from = scans;
    }
}

async fn log_stuck_devices(
    mut inputs: tokio::sync::watch::Receiver<plc::image::InputImage>,
    check: StuckCheck,
    what: &'static str,
) {
    let mut reported = std::collections::BTreeSet::new();
    loop {
        tokio::time::sleep(Duration::from_millis(250)).await;
        if inputs.has_changed().is_err() {
            return;
        }
        let links = inputs.borrow_and_update().links;
        let stuck = check.stuck(links, Instant::now());
        for (dev, age) in &stuck {
            if reported.insert(*dev) {
                tracing::error!(
                    device = dev,
                    "no data from the {dev} for {:.1} s while its link read up: {what} is \
                     stuck (not ended); the scan reads the link down until data comes again",
                    age.as_secs_f64()
                );
            }
        }
        reported.retain(|d| {
            let again = !stuck.iter().any(|(s, _)| s == d);
            if again {
                tracing::info!(device = d, "data from the {d} again");
            }
            !again
        });
    }
}

/// Waits until `finished` says so (a thread's `is_finished`), for at most `d`; whether it
/// has.
async fn finished_within(finished: impl Fn() -> bool, d: Duration) -> bool {
    let until = Instant::now() + d;
    while !finished() && Instant::now() < until {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    finished()
}

/// What the bus masters run as: `fieldbus::run_io_with_stats` (tests put a failing bus in
/// its place).
pub(crate) type BusFuture =
    std::pin::Pin<Box<dyn std::future::Future<Output = Result<(), fieldbus::BusError>> + Send>>;

/// Starts the bus masters on the image's channels.
pub(crate) type BusStarter = Box<
    dyn FnOnce(
            fieldbus::BusConfig,
            tokio::sync::watch::Sender<plc::image::InputImage>,
            tokio::sync::watch::Receiver<plc::image::OutputImage>,
            tokio_util::sync::CancellationToken,
            fieldbus::BusStats,
        ) -> BusFuture
        + Send,
>;

fn real_bus() -> BusStarter {
    Box::new(|bus, inputs, outputs, token, stats| {
        Box::pin(async move {
            let map = bus.io_map.clone();
            fieldbus::run_io_with_stats(&bus, &map, inputs, outputs, token, stats).await
        })
    })
}

/// How the bus task ended.
type BusResult = Result<Result<(), fieldbus::BusError>, tokio::task::JoinError>;

/// Why the bus task ended before it was told to.
fn bus_end_reason(r: &BusResult) -> String {
    match r {
        Ok(Ok(())) => "the field bus task ended on its own".into(),
        Ok(Err(e)) => format!("the field bus task failed: {e}"),
        Err(e) if e.is_panic() => format!("the field bus task panicked: {e}"),
        Err(e) => format!("the field bus task was cancelled: {e}"),
    }
}

/// Nothing updates the image any more: every link reads down, so the program fails safe
/// (its link alarms after `safety.comm_loss_ms`, no input taken as healthy).
fn links_down(inputs: &tokio::sync::watch::Sender<plc::image::InputImage>) {
    inputs.send_modify(|img| img.links = plc::image::LinkStatus::default());
}

/// Options of `feedstation run`.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Stop after this long.
    pub duration: Option<Duration>,
    /// Write a trace of the I/O image here.
    pub record: Option<PathBuf>,
    /// The configuration text (for the trace header).
    pub config_text: String,
    /// Serve the touch panel here (overrides `[hmi] listen`).
    pub hmi: Option<std::net::SocketAddr>,
}

/// What a run did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Summary {
    pub feeds_completed: u64,
    pub feeds_aborted: u64,
    pub feeds_interrupted: u64,
    /// Mass dispensed by ended feeds, as the program estimates it, g.
    pub dispensed_g: f64,
    /// Mass the program estimates left the hopper outside feeds (jogs, halts), g.
    pub outside_feeds_g: f64,
    /// Ended feeds whose estimate is not the model's best figure (basis `upper_bound` or
    /// `left_open`: `Counters::feeds_uncertain`), and their share of `dispensed_g`, g.
    pub feeds_uncertain: u64,
    pub uncertain_dispensed_g: f64,
    /// Ended feeds the load cell measured and their measured mass, g (what the ledger
    /// counts for them; `Counters::feeds_measured`, `measured_g`).
    pub feeds_measured: u64,
    pub measured_g: f64,
    /// The same as the simulated plant measured it, g (sim only).
    pub plant_dispensed_g: Option<f64>,
    pub alarms: u64,
    /// Visits not fed because the station could not start a feed (`Counters::visits_not_ready`).
    pub visits_not_ready: u64,
    /// Feeding was paused from the panel when the station stopped.
    pub paused: bool,
    pub recovered_interrupted: usize,
    pub scan: Option<LoopSummary>,
    pub final_state: String,
    pub ledger: PathBuf,
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "feedstation: {} feeds completed ({} aborted, {} interrupted), {:.1} g dispensed",
            self.feeds_completed, self.feeds_aborted, self.feeds_interrupted, self.dispensed_g
        )?;
        if self.feeds_uncertain > 0 {
            write!(
                f,
                " ({:.1} g of it estimated for {} feed(s) whose baffle's position went unread \
                 or that were recorded with it open: no best figures, `report feeds` says \
                 which)",
                self.uncertain_dispensed_g, self.feeds_uncertain
            )?;
        }
        if self.feeds_measured > 0 {
            write!(
                f,
                "; {} feed(s) measured by the load cell at {:.1} g (what the ledger counts for \
                 them)",
                self.feeds_measured, self.measured_g
            )?;
        }
        if self.outside_feeds_g > 0.0 {
            write!(
                f,
                ", {:.1} g outside feeds (jogs, a baffle halted open)",
                self.outside_feeds_g
            )?;
        }
        if let Some(p) = self.plant_dispensed_g {
            write!(f, " (plant measured {p:.1} g)")?;
        }
        write!(
            f,
            ", {} alarms, final state {}",
            self.alarms, self.final_state
        )?;
        if self.visits_not_ready > 0 {
            write!(
                f,
                ", {} visit(s) not fed while the station could not feed (the log's `not fed` \
                 lines say why)",
                self.visits_not_ready
            )?;
        }
        if self.paused {
            write!(f, ", feeding left paused from the panel")?;
        }
        if self.recovered_interrupted > 0 {
            write!(
                f,
                ", {} feed(s) a previous run left open recorded as interrupted at the start",
                self.recovered_interrupted
            )?;
        }
        if let Some(s) = &self.scan {
            write!(
                f,
                // `overruns` counts the periods skipped (a scan late by three periods skips
                // two or three), not the scans that ran late: it can exceed the scans.
                ", scan lateness p99 {} us, {} scans with {} periods missed",
                s.p99_us, s.cycles, s.overruns
            )?;
        }
        Ok(())
    }
}

/// A refusal's reason without the "tag N: " it starts with (the line has the tag field).
fn own_reason(tag: u64, reason: &str) -> &str {
    reason
        .strip_prefix(&format!("tag {tag}: "))
        .unwrap_or(reason)
}

fn log_event(ev: &Event, rations: &std::collections::HashMap<u64, f64>) {
    match &ev.kind {
        EventKind::TagRead { tag } => tracing::info!(tag, "tag read"),
        EventKind::UnknownTag { tag } => tracing::warn!(tag, "unknown tag: no feed"),
        EventKind::TagInvalid { words } => tracing::warn!(?words, "tag frame failed its check"),
        EventKind::FeedPlanned {
            feed_id,
            tag,
            target_g,
            predicted_g,
            hold_ms,
            trimmed,
        } => match trimmed {
            // Less than the roster's ration: the ration policy (the ledger's allowance)
            // granted only what one of its limits leaves, and says which.
            Some(why) => tracing::info!(
                feed_id,
                tag,
                target_g = format!("{target_g:.1}"),
                ration_g = rations.get(tag).map(|r| format!("{r:.1}")),
                predicted_g = format!("{predicted_g:.1}"),
                hold_ms = format!("{hold_ms:.1}"),
                "feed start, trimmed below the ration by the allowance: {why}"
            ),
            None => tracing::info!(
                feed_id,
                tag,
                target_g = format!("{target_g:.1}"),
                predicted_g = format!("{predicted_g:.1}"),
                hold_ms = format!("{hold_ms:.1}"),
                "feed start"
            ),
        },
        // The measured mass where the cell gave one (none in the line otherwise): the ledger
        // counts it, not the estimate.
        EventKind::FeedEnded {
            feed_id,
            tag,
            outcome,
            target_g,
            estimated_g,
            basis,
            measured_g,
        } => tracing::info!(
            feed_id,
            tag,
            ?outcome,
            target_g = format!("{target_g:.1}"),
            measured_g = measured_g.map(|m| tracing::field::debug(format!("{m:.1}"))),
            estimated_g = format!("{estimated_g:.1}"),
            basis = basis.map_or("unknown", |b| b.as_str()),
            "feed end"
        ),
        EventKind::AlarmRaised { alarm, detail } => {
            tracing::warn!(?alarm, detail, remedy = alarm.remedy(), "alarm")
        }
        EventKind::Reset {
            accepted: false,
            refused,
        } => tracing::warn!(
            cause = refused.map_or("a cause is still present", |r| r.text()),
            "reset refused"
        ),
        EventKind::Reset { accepted: true, .. } => tracing::info!("reset accepted"),
        EventKind::RationCapped {
            tag,
            target_g,
            predicted_g,
            rate_factor,
            ..
        } => tracing::warn!(
            tag,
            target_g = format!("{target_g:.1}"),
            predicted_g = format!("{predicted_g:.1}"),
            rate_factor = format!("{rate_factor:.3}"),
            "ration fed short: the learned rate keeps the whole of it past the maximum open time"
        ),
        EventKind::AlarmCleared { alarm } => tracing::info!(?alarm, "alarm cleared"),
        EventKind::State { state } => tracing::debug!(state, "state"),
        // Without the learned state they carry (the whole screen, for the save).
        EventKind::Learned {
            key,
            rate_factor,
            preact_g: Some(preact_g),
            ..
        } => tracing::info!(
            key,
            rate_factor = format!("{rate_factor:.3}"),
            preact_g = format!("{preact_g:.1}"),
            "learned"
        ),
        EventKind::Learned {
            key,
            rate_factor,
            preact_g: None,
            ..
        } => tracing::info!(key, rate_factor = format!("{rate_factor:.3}"), "learned"),
        EventKind::LearnRejected { key, ratio, .. } => {
            tracing::info!(key, ratio, "learning rejected a feed's measurement")
        }
        EventKind::RefillSeen { dispensed_g, .. } => {
            tracing::info!(dispensed_g = format!("{dispensed_g:.1}"), "refill seen")
        }
        EventKind::PowerUpClose { fast, from_mm, why } => {
            let from_mm = from_mm.map(|mm| format!("{mm:.1}"));
            if *fast {
                tracing::info!(
                    from_mm,
                    why,
                    "closing the baffle at the feed speed before the reference run"
                )
            } else {
                tracing::info!(
                    from_mm,
                    why,
                    "the reference run closes the baffle at the homing speed"
                )
            }
        }
        EventKind::DischargedOutsideFeed {
            estimated_g, cause, ..
        } => tracing::info!(
            estimated_g = format!("{estimated_g:.1}"),
            cause,
            "feed left the hopper outside a feed (added to the fill term, no ledger row)"
        ),
        EventKind::WallClockStepped {
            by_ms,
            from_wall_ms,
        } => tracing::warn!(
            by_ms,
            from_wall_ms,
            "the wall clock stepped; if it was wrong since, `feedstation ledger future` lists the feeds dated by it"
        ),
        // The daemon logged the end as an error when it saw it.
        EventKind::IoEnded { reason } => {
            tracing::info!(reason, "the program failed safe on the I/O side's end")
        }
        EventKind::TagRepeatIgnored { tag } => {
            tracing::info!(tag, "tag read again within its repeat window: ignored")
        }
        EventKind::NoProfile { tag, profile } => tracing::warn!(
            tag,
            profile,
            "no feed: the animal's profile is not in the station file (or named twice)"
        ),
        EventKind::RationNotFeasible { tag, reason } => tracing::warn!(
            tag,
            "no feed, the ration cannot be dispensed: {}",
            own_reason(*tag, reason)
        ),
        EventKind::NotFed { tag, reason } => {
            tracing::info!(tag, "not fed: {}", own_reason(*tag, reason))
        }
        EventKind::FeedHoldStarted { feed_id } => {
            tracing::info!(feed_id, "feed hold started: the baffle is at the opening")
        }
        EventKind::AnimalLeft { feed_id, tag } => tracing::info!(
            feed_id,
            tag,
            "the animal left during its feed: the trough's reading is not its feed (no measurement, nothing learned)"
        ),
        EventKind::ResetReady { alarms } => tracing::warn!(
            ?alarms,
            "the cause is gone: press reset to clear the latched alarms and resume"
        ),
        EventKind::FeedingPaused { paused: true } => tracing::warn!(
            "feeding paused from the panel: animals that come are not fed until it is resumed"
        ),
        EventKind::FeedingPaused { paused: false } => {
            tracing::info!("feeding resumed from the panel")
        }
        EventKind::Homed => tracing::info!("reference run done: the baffle is closed at home"),
        EventKind::FillFall {
            knee_g,
            slope_pct_per_kg,
        } => tracing::info!(
            knee_g = format!("{knee_g:.0}"),
            slope_pct_per_kg = format!("{slope_pct_per_kg:.2}"),
            "learned: the rate falls as the bin empties (from knee_g dispensed since the refill)"
        ),
        EventKind::FillFallDropped => {
            tracing::info!(
                "learned: the rate no longer falls as the bin empties; fill term dropped"
            )
        }
        EventKind::LearnReseeded { key, median } => tracing::info!(
            key,
            median = format!("{median:.3}"),
            "learned: consecutive outliers agree, a lasting change; the key's history starts again from them"
        ),
    }
}

/// The opened ledger: the store for the writer, the ration policy for the program, and what
/// start-up recovery found.
struct OpenedLedger {
    store: Box<dyn FeedStore>,
    policy: Box<dyn RationPolicy>,
    next_feed_id: u64,
    recovered: usize,
    /// The latest feed that dispensed, recovered ones included (none without a ledger):
    /// the program's repeat windows run on from them ([`Program::set_fed_before`]): each
    /// tag's latest feed within the longest window.
    fed: Vec<plc::ledger::LastFed>,
    path: PathBuf,
    /// The ledger could not be opened: why (the program raises `LedgerFailed`).
    unavailable: Option<String>,
    queue_capacity: usize,
}

/// Opens the ledger store and closes out feeds a previous run left open: each becomes
/// `interrupted` with its planned mass as the best (cautious) estimate. The program's
/// reference run closes the baffle before any feed, whatever the ledger found.
fn open_store(loaded: &Loaded) -> Result<OpenedLedger, Error> {
    std::fs::create_dir_all(&loaded.state_dir).map_err(|source| Error::Io {
        context: format!("creating state directory {}", loaded.state_dir.display()),
        source,
    })?;
    let now = scan::wall_ms_now();
    match (loaded.config.station.ledger, &loaded.config.ledger) {
        (LedgerKind::Sqlite, Some(cfg)) => {
            let path = cfg.path.clone();
            match ledger::startup::start(cfg, now, |i| i.predicted_g) {
                Ok(st) => {
                    for c in &st.roster_changes {
                        tracing::info!(tag = c.tag(), "{c}");
                    }
                    if let Some(w) = &st.day_rule_change {
                        tracing::warn!(ledger = %path.display(), "{w}");
                    }
                    for r in &st.recovered {
                        tracing::warn!(
                            feed_id = r.intent.feed_id,
                            tag = r.intent.tag,
                            estimated_g = r.estimated_g,
                            "feed left open by a previous run recorded as interrupted"
                        );
                    }
                    Ok(OpenedLedger {
                        recovered: st.recovered.len(),
                        fed: st.fed,
                        store: Box::new(st.store),
                        policy: Box::new(st.policy),
                        next_feed_id: st.next_feed_id,
                        path,
                        unavailable: None,
                        queue_capacity: cfg.queue_capacity,
                    })
                }
                Err(e) => {
                    tracing::error!(ledger = %path.display(), "ledger unavailable: {e}");
                    let (store, policy) = ledger::startup::unavailable(cfg, &e, now)
                        .map_err(|e| Error::Other(e.to_string()))?;
                    Ok(OpenedLedger {
                        store: Box::new(store),
                        policy: Box::new(policy),
                        next_feed_id: 1,
                        recovered: 0,
                        fed: Vec::new(),
                        path,
                        unavailable: Some(e.to_string()),
                        queue_capacity: cfg.queue_capacity,
                    })
                }
            }
        }
        (LedgerKind::Sqlite, None) => Err(Error::Other(
            "station.ledger = \"sqlite\" needs a [ledger] section".into(),
        )),
        (LedgerKind::Jsonl, _) => {
            let path = loaded.state_dir.join("feeds.jsonl");
            let mut store = JsonlStore::open(&path)?;
            let open = store.open_feeds()?;
            for i in &open {
                // As the SQLite ledger records it: the hold not known, the end at the
                // planned hold's (before session 52: a hold of 0 ms, ended at the restart).
                store.record_result(&FeedResult {
                    feed_id: i.feed_id,
                    outcome: FeedOutcome::Interrupted,
                    actual_hold_ms: f64::NAN,
                    estimated_g: i.predicted_g,
                    measured_g: None,
                    closed_wall_ms: plc::ledger::recovered_closed_wall_ms(i, now),
                    basis: Some(plc::ledger::EstimateBasis::Planned),
                    unread_ms: None,
                })?;
                tracing::warn!(
                    feed_id = i.feed_id,
                    tag = i.tag,
                    "feed left open by a previous run recorded as interrupted"
                );
            }
            Ok(OpenedLedger {
                next_feed_id: store.max_feed_id()? + 1,
                recovered: open.len(),
                fed: store.fed_since(ledger::startup::fed_since(now))?,
                store: Box::new(store),
                policy: Box::new(FixedRation),
                path,
                unavailable: None,
                queue_capacity: 256,
            })
        }
    }
}

/// The lock file in the state directory that a running station holds (`flock`, released by
/// the kernel when the process ends, however it ends).
pub const LOCK_FILE: &str = "feedstation.lock";

/// The locks a running station holds, released when dropped: [`LOCK_FILE`] in its state
/// directory and its SQLite ledger's ([`ledger::lock::ledger_lock_path`]), either absent if
/// it could not be made (logged), the ledger's also when it is the state directory's one.
#[derive(Debug)]
struct StationLocks {
    _state: Option<ledger::lock::LockFile>,
    _ledger: Option<ledger::lock::LockFile>,
}

/// How often a station that waits for a ledger tool's lock tries it again.
const TOOL_LOCK_POLL: Duration = Duration::from_millis(250);

/// Takes the state directory and the ledger for this run: creates the directory and locks
/// [`LOCK_FILE`] in it, then the SQLite ledger's lock file beside the ledger (its path made
/// canonical, so a symbolic link or a relative path to it takes the same lock), each with
/// this process's id written in it. A second station started on the same directory (by hand
/// beside the service), or on another directory with the same ledger (a second station file
/// copied from the first), is refused here, before its start-up recovery closes the running
/// station's open feed as interrupted and it feeds from the same ledger (and drives the same
/// devices). A ledger tool writing the ledger (`feedstation ledger retime --apply`) ends by
/// itself: the station waits for it, holding the state directory's lock, and logs once that
/// it waits (refused, a service started meanwhile would fail its starts until systemd's start
/// limit gave up on it). `stop` resolving ends the wait: `None`, nothing started.
///
/// The locks are held as long as the returned value is. A lock file that cannot be made (a
/// read-only directory) is logged and the run goes on without it: the ledger's own failure
/// then blocks feeding with its alarm, as before. A file this user may not write (the
/// service's) is locked through a read-only descriptor ([`ledger::lock::LockFile`]).
async fn lock_station_waiting(
    loaded: &Loaded,
    mut stop: std::pin::Pin<&mut impl std::future::Future<Output = ()>>,
) -> Result<Option<StationLocks>, Error> {
    let state = lock_state(loaded)?;
    let mut waited = false;
    loop {
        match lock_ledger(loaded, state.is_some()) {
            Ok(ledger) => {
                if waited {
                    tracing::info!("the ledger tool has ended; starting");
                }
                return Ok(Some(StationLocks {
                    _state: state,
                    _ledger: ledger,
                }));
            }
            Err(LedgerLock::Refused(e)) => return Err(e),
            Err(LedgerLock::Tool(why)) => {
                if !waited {
                    tracing::warn!("{why}; waiting for it to end before the station starts");
                    waited = true;
                }
                tokio::select! {
                    _ = stop.as_mut() => {
                        tracing::info!("stop requested while waiting for the ledger tool");
                        return Ok(None);
                    }
                    _ = tokio::time::sleep(TOOL_LOCK_POLL) => {}
                }
            }
        }
    }
}

/// The ledger's lock file is found by the ledger's canonical path, which follows symbolic
/// links but not hard links: a station (or a tool) naming the file by another hard link
/// takes another lock file and is not refused. Said at the start, for the technician to
/// give each station a ledger file of its own.
fn warn_if_hard_linked(db: &std::path::Path) {
    use std::os::unix::fs::MetadataExt;
    if let Ok(m) = std::fs::metadata(db)
        && m.nlink() > 1
    {
        tracing::warn!(
            ledger = %db.display(),
            links = m.nlink(),
            "the ledger file has other hard links: a station or a ledger tool that names it \
             by another of them takes another lock file and is not refused; give each station \
             a ledger file of its own"
        );
    }
}

/// [`lock_station_waiting`] without the wait: a ledger tool's lock refuses the run.
#[cfg(test)]
fn lock_station(loaded: &Loaded) -> Result<StationLocks, Error> {
    let state = lock_state(loaded)?;
    match lock_ledger(loaded, state.is_some()) {
        Ok(ledger) => Ok(StationLocks {
            _state: state,
            _ledger: ledger,
        }),
        Err(LedgerLock::Refused(e)) => Err(e),
        Err(LedgerLock::Tool(why)) => Err(Error::Other(why)),
    }
}

/// [`lock_station_waiting`]'s first lock: [`LOCK_FILE`] in the state directory (made if
/// missing); None if it cannot be made (logged).
fn lock_state(loaded: &Loaded) -> Result<Option<ledger::lock::LockFile>, Error> {
    use ledger::lock::{LockError, LockFile};
    let dir = &loaded.state_dir;
    std::fs::create_dir_all(dir).map_err(|source| Error::Io {
        context: format!("creating state directory {}", dir.display()),
        source,
    })?;
    let state_lock = dir.join(LOCK_FILE);
    match LockFile::acquire(&state_lock, &ledger::lock::station_holder(dir)) {
        Ok(l) => Ok(Some(l)),
        Err(LockError::Held { lock, holder }) => Err(Error::Other(format!(
            "another feedstation{} is running on state directory {} (it holds {}): \
                 stop it first (systemctl stop feedstation), or give this run a state \
                 directory of its own (FEEDSTATION_STATE_DIR)",
            holder.describe(),
            dir.display(),
            lock.display()
        ))),
        Err(e) => {
            unlocked("the state directory's lock file", &e, "directory");
            Ok(None)
        }
    }
}

/// Logs that the lock file `which` could not be taken (`e`) and the run goes on without it.
fn unlocked(which: &str, e: &dyn std::fmt::Display, without: &str) {
    tracing::warn!(
        "{which}: {e}; running without it (a second station on this {without} would not be \
         refused)"
    );
}

/// Why [`lock_ledger`] did not take the ledger's lock.
enum LedgerLock {
    /// Another station, or a holder that cannot be told apart from one: the run is refused.
    Refused(Error),
    /// A ledger tool writes the ledger (what it is, for the log): it ends by itself.
    Tool(String),
}

/// [`lock_station_waiting`]'s second lock: the SQLite ledger's lock file; None for a ledger
/// that has none (the JSON-lines journal, under the state directory's lock), one whose lock
/// is the state directory's, held (`state_held`), or a lock that cannot be made (logged).
fn lock_ledger(
    loaded: &Loaded,
    state_held: bool,
) -> Result<Option<ledger::lock::LockFile>, LedgerLock> {
    use ledger::lock::{HolderKind, LockError, LockFile};
    let dir = &loaded.state_dir;
    let db = match (loaded.config.station.ledger, &loaded.config.ledger) {
        (LedgerKind::Sqlite, Some(cfg)) => &cfg.path,
        // The JSON-lines journal is in the state directory, under its lock.
        _ => return Ok(None),
    };
    // The ledger's directory as its store would make it, for its path to be canonical.
    if let Some(parent) = db.parent().filter(|p| !p.as_os_str().is_empty()) {
        let _ = std::fs::create_dir_all(parent);
    }
    let ledger_lock = match ledger::lock::ledger_lock_path(db) {
        Ok(p) => p,
        Err(e) => {
            let e = format!("{}: finding its lock file: {e}", db.display());
            unlocked("the ledger's lock file", &e, "ledger");
            return Ok(None);
        }
    };
    // A ledger named so that its lock is the state directory's (`<state>/feedstation`) is
    // under that lock already: a second flock on it from this process would refuse itself.
    let canonical_state_lock = dir.canonicalize().map(|d| d.join(LOCK_FILE)).ok();
    if state_held && canonical_state_lock.as_ref() == Some(&ledger_lock) {
        return Ok(None);
    }
    match LockFile::acquire(&ledger_lock, &ledger::lock::station_holder(dir)) {
        Ok(l) => {
            warn_if_hard_linked(db);
            Ok(Some(l))
        }
        Err(LockError::Held { lock, holder }) if holder.kind() == HolderKind::Tool => {
            Err(LedgerLock::Tool(format!(
                "ledger {}: a ledger tool{} is writing it (it holds {})",
                db.display(),
                holder.describe(),
                lock.display()
            )))
        }
        Err(LockError::Held { lock, holder }) => Err(LedgerLock::Refused(Error::Other(format!(
            "another feedstation{} is using ledger {} (it holds {}): this run's state \
                 directory is {}, but two stations must not share a ledger (the second's \
                 start-up would close the first's open feed as interrupted); stop the other \
                 first, or give this station a ledger of its own ([ledger] path)",
            holder.describe(),
            db.display(),
            lock.display(),
            dir.display()
        )))),
        Err(e) => {
            unlocked("the ledger's lock file", &e, "ledger");
            Ok(None)
        }
    }
}

/// The panel's ledger reports: read from the SQLite file with a read-only connection of
/// their own (WAL lets it read beside the writer thread).
#[derive(Debug)]
struct LedgerReports {
    path: PathBuf,
}

impl hmi_api::Reports for LedgerReports {
    fn intake_today(&self) -> Result<serde_json::Value, String> {
        let rows = ledger::cli::intake_today(&self.path).map_err(|e| e.to_string())?;
        serde_json::to_value(rows).map_err(|e| e.to_string())
    }
}

/// Where the learned rate factors and preacts are kept between runs.
fn learned_path(loaded: &Loaded) -> PathBuf {
    loaded.state_dir.join("learned.json")
}

/// The learned state kept in `state_dir`, or a fresh one. A file that cannot be read or
/// parsed is logged with its path and the error and moved aside (see [`set_aside`]) before
/// starting fresh, so the first save does not replace what was learned.
fn load_learned(loaded: &Loaded) -> Learned {
    let path = learned_path(loaded);
    let why = match std::fs::read(&path) {
        Ok(bytes) => match serde_json::from_slice(&bytes) {
            Ok(learned) => return learned,
            Err(e) => format!("cannot be parsed: {e}"),
        },
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            tracing::info!(file = %path.display(), "no learned state yet, starting fresh");
            return Learned::default();
        }
        Err(e) => format!("cannot be read: {e}"),
    };
    match set_aside(&path, unix_now_s()) {
        Ok(moved) => tracing::error!(
            file = %path.display(),
            moved_to = %moved.display(),
            "learned state {why}; moved it to {} and starting fresh",
            moved.display()
        ),
        Err(e) => tracing::error!(
            file = %path.display(),
            "learned state {why}; COULD NOT MOVE IT ASIDE ({e}): starting fresh, and the first \
             save of the learned state will replace it (copy it elsewhere now to keep it)"
        ),
    }
    Learned::default()
}

/// Seconds since the Unix epoch (0 for a clock before it).
fn unix_now_s() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

/// Moves a bad learned state file to `<name>.bad-<unix_s>` beside it (`.bad-<unix_s>-<n>`
/// if that exists already: an earlier bad file is never overwritten); returns where it went.
fn set_aside(path: &std::path::Path, unix_s: u64) -> std::io::Result<PathBuf> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "learned.json".into());
    for n in 0..1000u32 {
        let aside = match n {
            0 => path.with_file_name(format!("{name}.bad-{unix_s}")),
            n => path.with_file_name(format!("{name}.bad-{unix_s}-{n}")),
        };
        // `rename` replaces an existing file: only a name nothing has is used.
        match std::fs::symlink_metadata(&aside) {
            Ok(_) => continue,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
        std::fs::rename(path, &aside)?;
        return Ok(aside);
    }
    Err(std::io::Error::other(format!(
        "{name}.bad-{unix_s} and 999 more names beside it are taken"
    )))
}

/// Writes the learned state atomically (temporary file, synced, then renamed over the old
/// one): a crash or power loss leaves either the previous file or this one. A state that
/// would not read back is not written, and the previous file stays: JSON has no NaN or
/// infinity, so serde_json writes a non-finite number as `null`, which the next start
/// cannot parse (it would set the whole file aside and start fresh). The error names the
/// line of the refused state, e.g. `"A@28.0mm": null`.
fn save_learned(path: &std::path::Path, learned: &Learned) {
    let saved = serde_json::to_vec_pretty(learned)
        .map_err(|e| format!("cannot serialize it: {e}"))
        .and_then(|b| match serde_json::from_slice::<Learned>(&b) {
            Ok(back) if back == learned.persisted() => Ok(b),
            // A NaN in an optional value (a fill term's prior slope) reads back as absent:
            // refused too, rather than saved as a different state.
            Ok(_) => Err(
                "it would not read back as it is: a value that is not a finite number (JSON \
                 has none, and writes it as null); the previous file is kept"
                    .to_string(),
            ),
            Err(e) => {
                let line = String::from_utf8_lossy(&b)
                    .lines()
                    .nth(e.line().saturating_sub(1))
                    .map(|l| format!(" (`{}`)", l.trim()))
                    .unwrap_or_default();
                Err(format!(
                    "it would not read back: {e}{line}, most likely a value that is not a \
                     finite number; the previous file is kept"
                ))
            }
        })
        .and_then(|b| {
            crate::durable::replace(path, &b).map_err(|e| format!("cannot replace it: {e}"))
        });
    if let Err(e) = saved {
        tracing::error!(file = %path.display(), "could not save the learned state: {e}");
    }
}

/// What the start says of a previous run's feed the repeat window holds
/// ([`repeat_window_notes`]).
#[derive(Debug, Clone, PartialEq)]
enum RepeatNote {
    /// Dated `ahead_s` after the clock (the clock behind the ledger, or feeds dated ahead):
    /// the program holds the tag for one window from the start (`Program::set_fed_before`).
    Ahead { tag: u64, ahead_s: f64 },
    /// Fed `age_s` ago: the tag is ignored for `left_s` more.
    Within { tag: u64, age_s: f64, left_s: f64 },
}

/// The notes for `fed` by the wall clock `now_ms`: the feeds the repeat window still holds.
/// One dated after the clock is said as such: "fed 0.0 s ago" blamed the repeat window for
/// what the clock did (review s57).
fn repeat_window_notes(
    fed: &[plc::ledger::LastFed],
    window_ms: f64,
    now_ms: i64,
) -> Vec<RepeatNote> {
    fed.iter()
        .filter_map(|f| {
            if f.closed_wall_ms > now_ms {
                let ahead_s = (f.closed_wall_ms - now_ms) as f64 / 1000.0;
                return Some(RepeatNote::Ahead {
                    tag: f.tag,
                    ahead_s,
                });
            }
            let age_s = (now_ms - f.closed_wall_ms) as f64 / 1000.0;
            let left_s = window_ms / 1000.0 - age_s;
            (left_s > 0.0).then_some(RepeatNote::Within {
                tag: f.tag,
                age_s,
                left_s,
            })
        })
        .collect()
}

/// Logs each previous run's feed that the repeat window still holds (by the wall clock now;
/// the program puts them on its own clock at its first scan, [`Program::set_fed_before`]).
fn log_repeat_window(fed: &[plc::ledger::LastFed], window_ms: f64) {
    for note in repeat_window_notes(fed, window_ms, scan::wall_ms_now()) {
        match note {
            RepeatNote::Ahead { tag, ahead_s } => tracing::warn!(
                tag,
                ahead_s = format!("{ahead_s:.1}"),
                "a feed of a previous run is dated after the clock (is the clock behind, or \
                 were feeds dated ahead? `feedstation ledger future` says): the tag is ignored \
                 for one repeat window, {:.1} s, from the start",
                window_ms / 1000.0
            ),
            RepeatNote::Within { tag, age_s, left_s } => tracing::info!(
                tag,
                fed_s_ago = format!("{age_s:.1}"),
                "a feed of a previous run is within the repeat window: the tag is ignored \
                 for another {left_s:.1} s"
            ),
        }
    }
}

/// Why the baffle may stand open at the start ([`Program::set_left_open_before`]): feeds a
/// previous run left open (`recovered`), its baffle marker ([`crate::baffle_marker`]), both
/// or neither.
fn left_open_before(recovered: usize, marker: Option<&str>) -> Option<String> {
    let feeds = (recovered > 0).then(|| format!("a previous run left {recovered} feed(s) open"));
    let marker =
        marker.map(|m| format!("a previous run ended with the baffle not confirmed closed ({m})"));
    let why = match (feeds, marker) {
        (Some(f), Some(m)) => format!("{f}; {m}"),
        (Some(w), None) | (None, Some(w)) => w,
        (None, None) => return None,
    };
    Some(format!("{why}, so the baffle may stand open"))
}

/// What the event-log thread does with each event: logs it, hands it to the panel and, if it
/// carries the program's learned state (a factor, a preact, the outlier screen or the fill term changed:
/// [`plc::events::LearnedState`]), saves that to `learned_file`, so that a crash keeps the
/// whole state an orderly stop would have saved, the screen's windows included. The state is
/// taken out of the event first: the panel's ring keeps the event, not a copy of the state.
fn keep_event(
    mut ev: Event,
    panel: &hmi_api::EventLog,
    learned_file: &std::path::Path,
    rations: &std::collections::HashMap<u64, f64>,
) {
    let state = match &mut ev.kind {
        EventKind::Learned { state, .. }
        | EventKind::LearnRejected { state, .. }
        | EventKind::RefillSeen { state, .. }
        | EventKind::DischargedOutsideFeed { state, .. } => state.take(),
        _ => None,
    };
    log_event(&ev, rations);
    panel.push(ev);
    if let Some(state) = state {
        save_learned(learned_file, &state);
    }
}

/// Runs the station until `shutdown` resolves or the duration passes. A field bus that
/// stops before it is told to is an error (after the orderly stop), so that the service
/// manager restarts the station.
pub async fn run(
    loaded: Loaded,
    opts: RunOptions,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<Summary, Error> {
    finish(run_with_bus(loaded, opts, shutdown, real_bus()).await)
}

/// A run that ended after its I/O side failed is an error, once stopped in order.
fn finish(run: Result<(Summary, Option<String>), Error>) -> Result<Summary, Error> {
    let (summary, io_failure) = run?;
    match io_failure {
        None => Ok(summary),
        Some(reason) => {
            tracing::error!("stopped after an I/O failure: {summary}");
            Err(Error::Other(format!(
                "{reason}; the station was stopped with every link reported down"
            )))
        }
    }
}

/// [`run`] with the bus masters given by `bus`; also returns why the I/O side (the bus,
/// or the plant thread) ended early, if it did.
pub(crate) async fn run_with_bus(
    loaded: Loaded,
    opts: RunOptions,
    shutdown: impl std::future::Future<Output = ()>,
    bus: BusStarter,
) -> Result<(Summary, Option<String>), Error> {
    let hooks = Hooks {
        bus,
        ..Hooks::default()
    };
    run_with_hooks(loaded, opts, shutdown, hooks).await
}

/// What the scan thread exchanges the image through, made from the watch pair (tests wrap
/// it, e.g. to make the scan thread fail).
pub(crate) type ExchangeWrap = Box<dyn FnOnce(WatchExchange) -> Box<dyn scan::Exchange> + Send>;

/// What tests put in place of the station's parts.
pub(crate) struct Hooks {
    /// The bus masters.
    pub bus: BusStarter,
    /// The scan's exchange.
    pub exchange: ExchangeWrap,
    /// The simulated plant.
    pub plant: PlantWrap,
    /// The panel's event ring (which the event-log thread and the daemon fill).
    pub events: hmi_api::EventLog,
}

impl Default for Hooks {
    fn default() -> Self {
        Hooks {
            bus: real_bus(),
            exchange: Box::new(|e| Box::new(e)),
            plant: Box::new(|p| Box::new(p)),
            events: hmi_api::EventLog::default(),
        }
    }
}

/// Whether `--record PATH` can be written, checked before the ledger is opened (the trace
/// writer opens it for good later, after the ledger and the feeds it recovers). A missing
/// file is created. An existing regular file (or a directory, which fails) is opened for
/// writing, not truncated: what fails then is what would fail later. Anything else (a FIFO
/// a reader waits on, which must be opened once, by the trace writer: its reader takes the
/// first writer's end for the whole trace) is only asked for write permission with
/// access(2), without opening it.
fn check_trace_path(p: &Path) -> Result<(), Error> {
    let cannot = |source| Error::Io {
        context: format!("trace {} cannot be written", p.display()),
        source,
    };
    match std::fs::metadata(p) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            std::fs::File::create(p).map_err(|source| Error::Io {
                context: format!("creating trace {}", p.display()),
                source,
            })?;
        }
        Err(e) => return Err(cannot(e)),
        Ok(m) if m.is_file() || m.is_dir() => {
            std::fs::OpenOptions::new()
                .write(true)
                .open(p)
                .map_err(cannot)?;
        }
        Ok(_) => nix::unistd::access(p, nix::unistd::AccessFlags::W_OK)
            .map_err(|e| cannot(std::io::Error::from(e)))?,
    }
    Ok(())
}

/// [`run_with_bus`] with every part [`Hooks`] names given.
pub(crate) async fn run_with_hooks(
    loaded: Loaded,
    opts: RunOptions,
    shutdown: impl std::future::Future<Output = ()>,
    hooks: Hooks,
) -> Result<(Summary, Option<String>), Error> {
    let Hooks {
        bus,
        exchange: wrap,
        plant: plant_wrap,
        events: panel_events,
    } = hooks;
    let mut shutdown = std::pin::pin!(shutdown);
    // The state directory and the ledger first: a second station on either is refused
    // before it opens anything (held until the end of the run); a ledger tool writing the
    // ledger is waited for.
    let Some(_locks) = lock_station_waiting(&loaded, shutdown.as_mut()).await? else {
        return Ok((
            Summary {
                final_state: "not started".into(),
                ..Summary::default()
            },
            None,
        ));
    };
    // The panel's socket next: an address that cannot be served stops the start-up before
    // anything moves.
    let hmi_listener = match opts.hmi.or(loaded.config.hmi.as_ref().map(|h| h.listen)) {
        Some(addr) => Some(
            tokio::net::TcpListener::bind(addr)
                .await
                .map_err(|source| Error::Io {
                    context: format!("hmi: listening on {addr}"),
                    source,
                })?,
        ),
        None => None,
    };
    // And the trace file: a path that cannot be written stops the start before the ledger.
    if let Some(p) = &opts.record {
        check_trace_path(p)?;
    }
    let opened = open_store(&loaded)?;
    let (first_id, recovered, fed_before, ledger_path) = (
        opened.next_feed_id,
        opened.recovered,
        opened.fed,
        opened.path.clone(),
    );
    let (ledger, writer) = LedgerWriter::spawn(opened.store, opened.queue_capacity);
    if let Some(reason) = opened.unavailable {
        ledger.report_failure(format!("ledger unavailable: {reason}"));
    }
    // With --record, the ration policy's answers go into the trace (a replay cannot
    // recompute allowances without the ledger's history).
    let decisions: Option<crate::trace::DecisionLog> =
        opts.record.as_ref().map(|_| Default::default());
    let policy: Box<dyn RationPolicy> = match &decisions {
        Some(log) => Box::new(crate::trace::RecordingPolicy {
            inner: opened.policy,
            log: log.clone(),
        }),
        None => opened.policy,
    };
    let mut program = Program::new(loaded.program(), &loaded.rates, policy, first_id)?;
    // A feed left open, or the baffle marker a run that died with its baffle lifted left,
    // means the baffle may stand open: this run must read it closed to end as a clean stop,
    // even if it never reaches the drive.
    let marker = crate::baffle_marker::read(&loaded.state_dir);
    if let Some(m) = &marker {
        tracing::warn!(
            file = %crate::baffle_marker::path(&loaded.state_dir).display(),
            "a previous run ended with the baffle not confirmed closed ({m}); it must be read \
             closed in this run"
        );
    }
    program.set_left_open_before(left_open_before(recovered, marker.as_deref()));
    // The repeat windows run on across the restart (a crash, `Restart=on-failure`): the
    // animals fed last may still be at the trough.
    log_repeat_window(&fed_before, loaded.config.acquisition.repeat_window_ms);
    program.set_fed_before(fed_before.clone());
    let learned = load_learned(&loaded);
    program.set_learned(learned.clone());
    let learned_file = learned_path(&loaded);
    let log_learned_file = learned_file.clone();
    let (exchange, inputs_tx, outputs_rx) = WatchExchange::pair();

    // The devices: the simulated plant on its own 1 ms thread, or the field bus masters.
    let plant_stop = Arc::new(AtomicBool::new(false));
    let bus_token = tokio_util::sync::CancellationToken::new();
    let bus_stats = fieldbus::stats::BusStats::new();
    // The daemon's own handle on the inputs: if the bus task or the plant thread ends, it
    // reports the links down itself (the last image would otherwise stay, links up, for the
    // scan to read).
    let bus_inputs = inputs_tx.clone();
    // And on the scan's outputs: once the scan has let go of them (its last scan is done),
    // the bus masters write them a last time and end, as they should.
    let scan_outputs = outputs_rx.clone();
    let mut io = match (loaded.config.station.io, loaded.config.bus.clone()) {
        (IoKind::Sim, _) => {
            let mut plant = plant_wrap(loaded.build_plant()?);
            let stop = plant_stop.clone();
            let beats = bus_stats.heartbeats();
            let t = std::thread::Builder::new()
                .name("sim-plant".into())
                .spawn(move || {
                    let mut last = Instant::now();
                    let mut img = plc::image::InputImage::default();
                    scan::run_periodic(Duration::from_millis(1), || {
                        let now = Instant::now();
                        plant.apply_outputs(&outputs_rx.borrow());
                        plant.step((now - last).as_secs_f64());
                        last = now;
                        plant.read_inputs(&mut img);
                        inputs_tx.send_replace(img.clone());
                        beats.beat_all();
                        !stop.load(Ordering::SeqCst)
                    });
                    plant.dispensed_g()
                })
                .map_err(|source| Error::Io {
                    context: "starting the plant thread".into(),
                    source,
                })?;
            Io::Plant(Some(t))
        }
        (IoKind::Bus, Some(cfg)) => {
            let (token, stats) = (bus_token.clone(), bus_stats.clone());
            Io::Bus(tokio::spawn(bus(cfg, inputs_tx, outputs_rx, token, stats)))
        }
        (IoKind::Bus, None) => {
            return Err(Error::Other(
                "station.io = \"bus\" needs a [bus] section".into(),
            ));
        }
    };

    // A stuck (not ended) I/O side: its devices' links read down in the scan, and the log
    // says why.
    let (stuck_check, stuck_what) = match (&io, &loaded.config.bus) {
        (Io::Bus(_), Some(cfg)) => (
            StuckCheck::bus(bus_stats.heartbeats(), cfg),
            "its field bus master",
        ),
        _ => (
            StuckCheck::all(bus_stats.heartbeats(), PLANT_STUCK_AFTER),
            "the simulated plant's thread",
        ),
    };
    let stuck_log = tokio::spawn(log_stuck_devices(
        bus_inputs.subscribe(),
        stuck_check.clone(),
        stuck_what,
    ));

    let (cmd_tx, cmd_rx) = mpsc::channel::<Command>();
    let (ev_tx, ev_rx) = mpsc::channel::<Event>();
    let (status_tx, status_rx) = tokio::sync::watch::channel(Status::default());
    let lateness_log = tokio::spawn(log_scan_lateness(
        status_rx.clone(),
        Duration::from_secs_f64(loaded.config.station.scan_period_ms / 1000.0),
    ));
    let hmi_token = tokio_util::sync::CancellationToken::new();
    let hmi_task = match hmi_listener {
        Some(listener) => {
            let url = listener
                .local_addr()
                .map(|a| format!("http://{a}/"))
                .unwrap_or_default();
            let hmi = hmi_api::Hmi {
                station: loaded.config.station.name.clone(),
                status: status_rx.clone(),
                commands: cmd_tx.clone(),
                events: panel_events.clone(),
                reports: matches!(loaded.config.station.ledger, LedgerKind::Sqlite).then(|| {
                    Arc::new(LedgerReports {
                        path: ledger_path.clone(),
                    }) as Arc<dyn hmi_api::Reports>
                }),
                token: loaded.hmi_token.clone(),
                hosts: loaded
                    .config
                    .hmi
                    .as_ref()
                    .map(|h| h.hosts.clone())
                    .unwrap_or_default(),
                time_zone: loaded.config.ledger.as_ref().map(|l| l.time_zone.clone()),
            };
            let token = hmi_token.clone();
            tracing::info!(url = %url, "hmi listening");
            Some(tokio::spawn(hmi_api::serve(listener, hmi, async move {
                token.cancelled().await
            })))
        }
        None => None,
    };
    let mut trace_failed: Option<(PathBuf, Arc<AtomicBool>)> = None;
    let trace: Option<Box<dyn scan::TraceSink>> = match &opts.record {
        Some(p) => {
            let w = crate::trace::TraceWriter::create_with(
                p,
                crate::trace::TraceStart {
                    origin: &loaded.origin,
                    config_toml: &opts.config_text,
                    first_feed_id: first_id,
                    program: &loaded.program(),
                    rates: &loaded.rates,
                    learned: &learned,
                    fed_before: fed_before.clone(),
                },
            )?;
            trace_failed = Some((p.clone(), w.failed_flag()));
            Some(Box::new(match &decisions {
                Some(log) => w.with_decisions(log.clone()),
                None => w,
            }))
        }
        None => None,
    };
    // The baffle marker follows the scan's status from its first scan to its last.
    let marker_task = tokio::spawn(crate::baffle_marker::follow(
        loaded.state_dir.clone(),
        status_rx,
        marker.is_some(),
    ));
    let ports = Ports {
        commands: cmd_rx,
        ledger: Some(ledger),
        events: ev_tx,
        status: Some(status_tx),
        trace,
    };
    let period = Duration::from_secs_f64(loaded.config.station.scan_period_ms / 1000.0);
    let handle = scan::spawn(
        program,
        Box::new(StuckGuard::new(wrap(exchange), stuck_check)),
        ports,
        Box::new(SystemClock::new()),
        period,
    )
    .map_err(|source| Error::Io {
        context: "starting the scan thread".into(),
        source,
    })?;
    tracing::info!(
        station = loaded.config.station.name,
        config = loaded.origin,
        ledger = %ledger_path.display(),
        "station running"
    );

    // Log events as they come, until the scan ends. The roster's rations, for the feed
    // start's line to say when the allowance trimmed one.
    let rations: std::collections::HashMap<u64, f64> = loaded
        .config
        .roster
        .iter()
        .map(|r| (r.tag, r.ration_g))
        .collect();
    let logger = std::thread::Builder::new()
        .name("event-log".into())
        .spawn(move || {
            // The learned state is saved as each feed changes it (with the outlier screen's
            // windows), so a crash keeps it; the orderly stop saves it once more.
            for ev in ev_rx {
                keep_event(ev, &panel_events, &log_learned_file, &rations);
            }
        })
        .map_err(|source| Error::Io {
            context: "starting the log thread".into(),
            source,
        })?;

    let duration = opts.duration;
    // How the I/O side ended, once it has; and why, if it ended before it was told to.
    let mut io_result: Option<IoEnd> = None;
    let mut io_failure: Option<String> = None;
    let io_ended = |r: &IoEnd| {
        let reason = match r {
            // Ending after the scan dropped its outputs is the masters' normal end.
            IoEnd::Bus(Ok(Ok(()))) if scan_outputs.has_changed().is_err() => return None,
            IoEnd::Bus(r) => bus_end_reason(r),
            // The plant thread ends only when told to, or by a panic (a bug in the plant).
            IoEnd::Plant(Ok(_)) if plant_stop.load(Ordering::SeqCst) => return None,
            IoEnd::Plant(r) => plant_end_reason(r),
        };
        // As a bus whose every link is lost: the program's link alarms come after its
        // comm_loss_ms, and it fails safe (its feed interrupted, the drive halted, no new
        // feed); the panel shows why.
        tracing::error!("{reason}: every link reported down; stopping");
        links_down(&bus_inputs);
        // No link comes back: the stop records the feed a fault left unconfirmed as
        // interrupted, rather than waiting for a close until the shutdown time-out. The
        // program reports the end as an event: the ledger, the log and the panel get it.
        let _ = cmd_tx.send(Command::IoEnded {
            reason: reason.clone(),
        });
        Some(reason)
    };
    tokio::select! {
        _ = &mut shutdown => tracing::info!("shutdown requested"),
        _ = async {
            match duration {
                Some(d) => tokio::time::sleep(d).await,
                None => std::future::pending::<()>().await,
            }
        } => tracing::info!("duration reached"),
        _ = async {
            while !handle.is_finished() {
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        } => tracing::warn!("scan thread ended on its own"),
        r = io_end(&mut io) => {
            io_failure = io_ended(&r);
            io_result = Some(r);
            // The program sees the links down for its comm_loss_ms first: it raises its
            // link alarms and fails safe (a feed in progress is recorded as interrupted)
            // before the orderly stop.
            let grace = Duration::from_secs_f64(
                (loaded.config.safety.comm_loss_ms.max(0.0) + 100.0).min(10_000.0) / 1e3,
            );
            if io_failure.is_some() {
                finished_within(|| handle.is_finished(), grace).await;
            }
        }
    }
    // Orderly stop: the program finishes or aborts the feed and closes the baffle.
    let _ = cmd_tx.send(Command::Shutdown);
    // Checked at load: finite and within `config::SHUTDOWN_TIMEOUT_MS`.
    let timeout = Duration::try_from_secs_f64(loaded.config.station.shutdown_timeout_ms / 1e3)
        .unwrap_or(Duration::from_secs(5));
    let deadline = Instant::now() + timeout;
    while !handle.is_finished() && Instant::now() < deadline {
        let ended = match &io {
            Io::Bus(task) => task.is_finished(),
            Io::Plant(t) => t.as_ref().is_some_and(|t| t.is_finished()),
        };
        if io_result.is_none() && ended {
            let r = io_end(&mut io).await;
            io_failure = io_ended(&r);
            io_result = Some(r);
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    if !handle.is_finished() {
        tracing::error!("baffle not confirmed closed before the shutdown timeout; stopping");
        // The program records a feed still open as interrupted and goes off in its next
        // scan; the scan thread is stopped regardless after a few scans' grace.
        let _ = cmd_tx.send(Command::StopNow);
        finished_within(|| handle.is_finished(), Duration::from_millis(500)).await;
        handle.stop_now();
    }
    // A scan thread that panicked (a bug) left the outputs off (`WatchExchange`'s drop);
    // the rest stops as after an orderly end, so that the bus masters write those outputs
    // and what the ledger writer holds (the dying scan's backlog among it) is written.
    let joined = handle.join();
    // The scan's status sender is gone with its thread: the marker's follower ends.
    let marker_present = tokio::time::timeout(Duration::from_secs(2), marker_task)
        .await
        .ok()
        .and_then(Result::ok)
        .unwrap_or(true);
    // The panel finishes the requests in flight, for at most a second: a client that holds
    // its connection open must not keep the process alive.
    hmi_token.cancel();
    if let Some(mut task) = hmi_task {
        match tokio::time::timeout(Duration::from_secs(1), &mut task).await {
            Ok(Ok(Ok(()))) => {}
            Ok(Ok(Err(e))) => tracing::error!("{e}"),
            Ok(Err(e)) => tracing::error!("hmi task: {e}"),
            Err(_) => {
                tracing::warn!("hmi: connections still open after 1 s; closed");
                task.abort();
            }
        }
    }
    // The devices stop last, so that the closing command reached the drive; the bus
    // masters write the final outputs (drive disabled, lamps off) before they end, within
    // a budget of their own (at most a few seconds); the bound here is a backstop.
    plant_stop.store(true, Ordering::SeqCst);
    bus_token.cancel();
    stuck_log.abort();
    lateness_log.abort();
    let plant_dispensed = match io {
        Io::Plant(t) => match (io_result, t) {
            (Some(IoEnd::Plant(r)), _) => r.ok(),
            // A stuck thread is not waited for (it may never end): the run fails naming it.
            (_, Some(t)) if !finished_within(|| t.is_finished(), PLANT_STUCK_AFTER).await => {
                let reason = format!(
                    "the simulated plant thread did not end within {} s of the stop: it is \
                     stuck",
                    PLANT_STUCK_AFTER.as_secs_f64()
                );
                tracing::error!("{reason}");
                io_failure.get_or_insert(reason);
                None
            }
            // A panic after the scan ended (its final outputs written): nothing is left to
            // fail safe, but the run must not end as a clean stop.
            (_, Some(t)) => match t.join() {
                Ok(g) => Some(g),
                r @ Err(_) => {
                    let reason = format!("{} after the scan ended", plant_end_reason(&r));
                    tracing::error!("{reason}");
                    io_failure.get_or_insert(reason);
                    None
                }
            },
            (_, None) => None,
        },
        Io::Bus(mut task) => {
            let r = match io_result {
                Some(IoEnd::Bus(r)) => Some(r),
                Some(IoEnd::Plant(_)) | None => {
                    match tokio::time::timeout(Duration::from_secs(10), &mut task).await {
                        Ok(r) => Some(r),
                        Err(_) => {
                            tracing::error!("field bus still running 10 s after the stop; aborted");
                            task.abort();
                            None
                        }
                    }
                }
            };
            // A failure before the stop was logged when it happened.
            if io_failure.is_none() {
                match r {
                    Some(Ok(Err(e))) => tracing::error!("field bus: {e}"),
                    Some(Err(e)) => tracing::error!("field bus task: {e}"),
                    Some(Ok(Ok(()))) | None => {}
                }
            }
            tracing::info!("field bus statistics:\n{}", bus_stats.report());
            None
        }
    };
    writer.join();
    let _ = logger.join();
    let Ok(report) = joined else {
        return Err(Error::Other(
            "scan thread panicked; outputs set off, devices and ledger stopped".into(),
        ));
    };
    // The marker as the last scan left the baffle: there if it may stand open.
    crate::baffle_marker::set(
        &loaded.state_dir,
        marker_present,
        report.program.baffle_unconfirmed(),
    )
    .await;
    if matches!(
        loaded.config.feed.mode,
        plc::config::DosingMode::Learning | plc::config::DosingMode::Gravimetric
    ) {
        save_learned(&learned_file, report.program.learned());
    }
    let c = report.program.counters();
    let summary = Summary {
        feeds_completed: c.feeds_completed,
        feeds_aborted: c.feeds_aborted,
        feeds_interrupted: c.feeds_interrupted,
        dispensed_g: c.estimated_g,
        outside_feeds_g: c.outside_feeds_g,
        feeds_uncertain: c.feeds_uncertain,
        uncertain_dispensed_g: c.uncertain_estimated_g,
        feeds_measured: c.feeds_measured,
        measured_g: c.measured_g,
        plant_dispensed_g: plant_dispensed,
        alarms: c.alarms_raised,
        visits_not_ready: c.visits_not_ready,
        paused: report.program.inhibited(),
        recovered_interrupted: recovered,
        scan: Some(report.stats.summary()),
        final_state: report.program.state().name().into(),
        ledger: ledger_path,
    };
    // A station that stops with its baffle not confirmed closed must not end as a clean stop
    // (systemd would record success): somebody has to look at the hopper before leaving it.
    if let Some(why) = report.program.left_open() {
        tracing::error!("stopped with the baffle not confirmed closed: {summary}");
        return Err(Error::Other(format!(
            "the baffle was not confirmed closed when the station stopped ({why}){}: check the \
             baffle and the trough before leaving the station",
            io_failure
                .map(|b| format!("; before that: {b}"))
                .unwrap_or_default()
        )));
    }
    // A trace cut short by a failed write reads like one whose station was killed and
    // replays up to there without complaint: the run said so only in a log line and ended
    // with success.
    if let Some((path, failed)) = trace_failed
        && failed.load(Ordering::SeqCst)
    {
        tracing::error!("stopped in order, but the trace is incomplete: {summary}");
        return Err(Error::Other(format!(
            "trace {}: writing it failed during the run (see the log), so it ends early and \
             replays only up to there",
            path.display()
        )));
    }
    Ok((summary, io_failure))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A refusal's line names the tag once: the reason's own "tag N: " goes, another
    /// tag's number at its start (a prefix of the digits) stays.
    #[test]
    fn a_refusal_s_reason_loses_the_tag_it_starts_with() {
        assert_eq!(own_reason(236, "tag 236: outside"), "outside");
        assert_eq!(own_reason(236, "tag 2360: outside"), "tag 2360: outside");
        assert_eq!(own_reason(236, "no tag"), "no tag");
    }

    /// A minute of 1 ms scans with 3 % of its periods missed is warned about with the
    /// figure; one with 0.5 % missed, or a full one, is not.
    #[test]
    fn scan_lateness_is_warned_above_its_share() {
        let ms = Duration::from_millis(1);
        let minute = Duration::from_secs(60);
        assert_eq!(lateness_warning(58_200, minute, ms), Some((1800, 0.03)));
        assert_eq!(lateness_warning(59_700, minute, ms), None);
        assert_eq!(lateness_warning(60_000, minute, ms), None);
        // More scans than periods (the window's ends fall between scans): nothing missed.
        assert_eq!(lateness_warning(60_001, minute, ms), None);
        assert_eq!(lateness_warning(0, Duration::ZERO, ms), None);
    }

    /// The simulated station's file with its devices on the example field bus, loaded with
    /// its state in `dir`.
    fn bus_station(dir: &std::path::Path) -> Loaded {
        let bus = include_str!("../fieldbus/bus-example.toml");
        // With the reader's read counter, which sim.toml's two-read debounce needs.
        let text = crate::config::SIM_TOML.replace("io = \"sim\"", "io = \"bus\"")
            + &bus[bus.find("\n[bus]\n").unwrap()..]
                .replace("# seq_register = 6", "seq_register = 6");
        let mut l = crate::config::parse(&text, "bus.toml", Some(dir)).unwrap();
        l.state_dir = dir.to_path_buf();
        if let Some(ledger) = l.config.ledger.as_mut() {
            ledger.path = dir.join("ledger.db");
        }
        l
    }

    /// `bus_station` with its state in `state` and its SQLite ledger at `ledger`.
    fn station_on(state: &std::path::Path, ledger: &std::path::Path) -> Loaded {
        let mut l = bus_station(state);
        l.config.ledger.as_mut().unwrap().path = ledger.to_path_buf();
        l
    }

    /// Two stations with state directories of their own and one ledger, named by the same
    /// path, through a symbolic link to its directory or with `..` in it: the second is
    /// refused, naming the ledger, the lock file, this run's state directory and the
    /// holder's pid and state directory; once the first is gone it runs. Before, only the
    /// state directory was locked and both ran (the second's start-up recovery closed the
    /// first's open feed as interrupted).
    #[test]
    fn a_second_station_with_the_same_ledger_is_refused_whatever_names_it() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().canonicalize().unwrap();
        let shared = root.join("shared");
        std::fs::create_dir_all(&shared).unwrap();
        std::os::unix::fs::symlink(&shared, root.join("link")).unwrap();
        let db = shared.join("ledger.db");
        let first = lock_station(&station_on(&root.join("a"), &db)).unwrap();
        for (state, name) in [
            (root.join("b"), db.clone()),
            (root.join("c"), root.join("link/ledger.db")),
            (root.join("d"), root.join("d/../shared/ledger.db")),
        ] {
            let err = lock_station(&station_on(&state, &name))
                .expect_err("a second station on the ledger ran")
                .to_string();
            for part in [
                format!("pid {}", std::process::id()),
                format!("run on state directory {}", root.join("a").display()),
                format!("ledger {}", name.display()),
                shared.join("ledger.db.lock").display().to_string(),
                format!("state directory is {}", state.display()),
            ] {
                assert!(err.contains(&part), "no {part:?} in {err}");
            }
        }
        drop(first);
        let _free = lock_station(&station_on(&root.join("b"), &root.join("link/ledger.db")))
            .expect("the ledger stayed locked after its station stopped");
    }

    /// A ledger in the state directory (the default) takes both locks, and a second station
    /// on the directory is refused by the first; a ledger whose lock file is the state
    /// directory's own (`<state>/feedstation`) is under that one lock, with no second flock
    /// that would refuse the station itself; a station on another directory is refused that
    /// ledger all the same.
    #[test]
    fn a_ledger_in_the_state_directory_is_locked_without_locking_out_the_station() {
        let dir = tempfile::tempdir().unwrap();
        let state = dir.path().join("s");
        let held = lock_station(&station_on(&state, &state.join("ledger.db"))).unwrap();
        assert!(held._state.is_some() && held._ledger.is_some(), "{held:?}");
        assert!(state.join("ledger.db.lock").is_file());
        let err = lock_station(&station_on(&state, &state.join("ledger.db")))
            .unwrap_err()
            .to_string();
        assert!(err.contains("is running on state directory"), "{err}");
        drop(held);

        let odd = state.join("feedstation");
        let held = lock_station(&station_on(&state, &odd)).expect("the station refused itself");
        assert!(held._state.is_some() && held._ledger.is_none(), "{held:?}");
        let err = lock_station(&station_on(&dir.path().join("t"), &odd))
            .unwrap_err()
            .to_string();
        assert!(err.contains("is using ledger"), "{err}");
    }

    /// [`lock_station_waiting`] for `station` on a task of its own: the sender stops its wait,
    /// the task says whether it took the locks.
    fn wait_for_locks(
        station: Loaded,
    ) -> (
        tokio::sync::oneshot::Sender<()>,
        tokio::task::JoinHandle<Result<bool, Error>>,
    ) {
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let waiting = tokio::spawn(async move {
            let stop = std::pin::pin!(async {
                let _ = stop_rx.await;
            });
            lock_station_waiting(&station, stop)
                .await
                .map(|l| l.is_some())
        });
        (stop_tx, waiting)
    }

    /// While `feedstation ledger retime --apply` holds the ledger's lock, a station starting
    /// on it waits, holding its state directory (a second station there is refused
    /// meanwhile), and takes the ledger once the tool ends; a stop while it waits ends the
    /// wait with nothing started. Before session 52 it was refused: under systemd,
    /// `Restart=on-failure` with `RestartSec=2` reached the start limit during a long
    /// correction and left the service failed.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_station_waits_while_a_ledger_tool_writes_its_ledger() {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("ledger.db");
        std::fs::write(&db, b"").unwrap();
        let state = dir.path().join("s");
        let station = station_on(&state, &db);
        let tool = ledger::cli::lock_for_writing(&db, &ledger::lock::tool_holder("retime"))
            .unwrap()
            .unwrap();
        // Without the wait: refused, naming the tool.
        let err = lock_station(&station).unwrap_err().to_string();
        assert!(
            err.contains("ledger retime --apply")
                && err.contains(&format!("pid {}", std::process::id())),
            "{err}"
        );

        // Waiting: the tool ends after a second.
        let (stop_tx, waiting) = wait_for_locks(station);
        tokio::time::sleep(Duration::from_secs(1)).await;
        assert!(!waiting.is_finished(), "did not wait for the tool");
        let err = lock_station(&station_on(&state, &dir.path().join("other.db")))
            .unwrap_err()
            .to_string();
        assert!(err.contains("is running on state directory"), "{err}");
        drop(tool);
        let started = tokio::time::timeout(Duration::from_secs(5), waiting)
            .await
            .expect("still waiting after the tool ended")
            .unwrap()
            .unwrap();
        assert!(started);
        drop(stop_tx);

        // A stop while it waits: nothing started, the state directory free again.
        let _tool = ledger::cli::lock_for_writing(&db, &ledger::lock::tool_holder("undo"))
            .unwrap()
            .unwrap();
        let station = station_on(&state, &db);
        let (stop_tx, waiting) = wait_for_locks(station);
        tokio::time::sleep(Duration::from_millis(600)).await;
        stop_tx.send(()).unwrap();
        let started = tokio::time::timeout(Duration::from_secs(5), waiting)
            .await
            .expect("a stop did not end the wait")
            .unwrap()
            .unwrap();
        assert!(!started);
        drop(lock_state(&station_on(&state, &db)).unwrap());
    }

    /// A bus that delivers a healthy image, then panics (as a bug in a bus task would):
    /// before the fix the daemon did not notice, the scan kept reading the last image with
    /// every link up, and the run went on to its duration with no alarm.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_bus_task_that_dies_takes_the_links_down_and_stops_the_station() {
        let dir = tempfile::tempdir().unwrap();
        let loaded = bus_station(dir.path());
        let (probe_tx, probe_rx) = std::sync::mpsc::channel();
        let bus: BusStarter = Box::new(move |_cfg, inputs, _outputs, _token, _stats| {
            Box::pin(async move {
                let _ = probe_tx.send(inputs.subscribe());
                inputs.send_modify(|img| {
                    img.links = plc::image::LinkStatus {
                        reader: true,
                        servo: true,
                        dio: true,
                        scale: true,
                    };
                    img.set(plc::image::DigitalInput::EstopOk, true);
                    img.set(plc::image::DigitalInput::AutoMode, true);
                });
                tokio::time::sleep(Duration::from_millis(300)).await;
                panic!("injected bus failure");
            })
        });
        let opts = RunOptions {
            duration: Some(Duration::from_secs(8)),
            ..RunOptions::default()
        };
        let t0 = Instant::now();
        let (summary, failure) = run_with_bus(loaded, opts, std::future::pending(), bus)
            .await
            .unwrap();
        let took = t0.elapsed();
        let failure = failure.expect("the bus failure was not noticed");
        assert!(failure.contains("panicked"), "{failure}");
        // Stopped soon after the failure (the program's grace to fail safe, then the
        // orderly stop), not at the end of the duration.
        assert!(took < Duration::from_secs(3), "ran for {took:?}");
        let img = probe_rx.recv().unwrap().borrow().clone();
        assert_eq!(img.links, plc::image::LinkStatus::default(), "{img:?}");
        // The program saw the links down and raised its link alarms before it stopped.
        assert!(summary.alarms >= 2, "{summary}");
        assert_eq!(summary.final_state, "off", "{summary}");
    }

    /// The scan thread's exchange, failing (panicking) at its `fail_at`-th read: a bug in the scan.
    struct FailingExchange {
        inner: WatchExchange,
        reads: u32,
        fail_at: u32,
    }

    impl scan::Exchange for FailingExchange {
        fn read_inputs(&mut self, img: &mut plc::image::InputImage) {
            self.reads += 1;
            assert!(self.reads < self.fail_at, "injected scan failure");
            self.inner.read_inputs(img);
        }
        fn write_outputs(&mut self, out: &plc::image::OutputImage) {
            self.inner.write_outputs(out);
        }
    }

    /// A scan thread that panics with the drive enabled: the run ends with an error, and
    /// on the way the outputs go off (the drive disabled) and the bus is stopped and
    /// awaited, so its masters write them. Before the fix the daemon returned at once: the
    /// bus was never told to stop (the process exit killed it mid-write) and the ledger
    /// writer and event logger were left running, with whatever they still held.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_scan_that_panics_stops_the_devices_with_the_outputs_off() {
        use plc::image::DigitalOutput as DQ;
        let dir = tempfile::tempdir().unwrap();
        let loaded = bus_station(dir.path());
        let (seen_tx, seen_rx) = std::sync::mpsc::channel();
        let bus: BusStarter = Box::new(move |_cfg, inputs, mut outputs, token, _stats| {
            Box::pin(async move {
                inputs.send_modify(|img| {
                    img.links = plc::image::LinkStatus {
                        reader: true,
                        servo: true,
                        dio: true,
                        scale: true,
                    };
                    img.set(plc::image::DigitalInput::EstopOk, true);
                    img.set(plc::image::DigitalInput::AutoMode, true);
                });
                let mut enabled = false;
                loop {
                    tokio::select! {
                        () = token.cancelled() => break,
                        r = outputs.changed() => if r.is_err() { break },
                    }
                    enabled |= outputs.borrow().get(DQ::ServoEnable);
                }
                // What the masters would write as final, once told to stop.
                token.cancelled().await;
                let _ = seen_tx.send((enabled, outputs.borrow().clone()));
                Ok(())
            })
        });
        let wrap: ExchangeWrap = Box::new(|inner| {
            Box::new(FailingExchange {
                inner,
                reads: 0,
                fail_at: 500,
            })
        });
        let opts = RunOptions {
            duration: Some(Duration::from_secs(8)),
            ..RunOptions::default()
        };
        let t0 = Instant::now();
        let hooks = Hooks {
            bus,
            exchange: wrap,
            ..Hooks::default()
        };
        let r = run_with_hooks(loaded, opts, std::future::pending(), hooks).await;
        let err = r.expect_err("a panicked scan is an error").to_string();
        assert!(err.contains("panicked"), "{err}");
        assert!(t0.elapsed() < Duration::from_secs(4), "{:?}", t0.elapsed());
        let (enabled, last) = seen_rx
            .try_recv()
            .expect("the bus was not stopped and awaited before the run returned");
        assert!(enabled, "the drive was never enabled before the failure");
        assert!(!last.get(DQ::ServoEnable), "drive left enabled: {last:?}");
    }

    /// The simulated plant, panicking (a bug in the plant) at its first step with the baffle
    /// open in the `fail_in`-th feed (counted by the feeding lamp it is given).
    struct FailingPlant {
        inner: plant::Plant,
        feeds: u32,
        feeding: bool,
        fail_in: u32,
    }

    impl SimDevices for FailingPlant {
        fn apply_outputs(&mut self, out: &plc::image::OutputImage) {
            let feeding = out.get(plc::image::DigitalOutput::FeedingLamp);
            self.feeds += u32::from(feeding && !self.feeding);
            self.feeding = feeding;
            self.inner.apply_outputs(out);
        }
        fn step(&mut self, dt_s: f64) {
            let open = self.inner.gap_mm() > 5.0;
            assert!(
                !(self.feeds >= self.fail_in && open),
                "injected plant failure"
            );
            self.inner.step(dt_s);
        }
        fn read_inputs(&self, img: &mut plc::image::InputImage) {
            self.inner.read_inputs(img);
        }
        fn dispensed_g(&self) -> f64 {
            self.inner.dispensed_g()
        }
    }

    /// The intent of a 300 g feed of the simulated station's lamb, `id`, made at `wall_ms`,
    /// as a crash in its hold leaves it (no result).
    fn lamb_intent(id: u64, wall_ms: i64) -> plc::ledger::FeedIntent {
        plc::ledger::FeedIntent {
            feed_id: id,
            tag: 300,
            animal: "lamb-300".into(),
            profile: "lamb".into(),
            pellet_class: "A".into(),
            baffle_mm: 28.0,
            target_g: 300.0,
            predicted_g: 300.0,
            hold_ms: 500.0,
            wall_ms,
        }
    }

    /// A previous run's feed dated after the clock is said to be so, not "fed 0.0 s ago";
    /// one within the window says its age and what is left; one past it nothing.
    #[test]
    fn a_feed_dated_after_the_clock_is_said_so_at_the_start() {
        let fed = |tag, closed_wall_ms| plc::ledger::LastFed {
            tag,
            closed_wall_ms,
        };
        let now = 1_798_000_000_000;
        let notes = repeat_window_notes(
            &[
                fed(300, now + 365 * 86_400_000),
                fed(236, now - 20_000),
                fed(477, now - 90_000),
            ],
            60_000.0,
            now,
        );
        assert_eq!(
            notes,
            [
                RepeatNote::Ahead {
                    tag: 300,
                    ahead_s: 365.0 * 86_400.0
                },
                RepeatNote::Within {
                    tag: 236,
                    age_s: 20.0,
                    left_s: 40.0
                },
            ]
        );
    }

    /// The summary says how many visits were not fed because the station could not feed,
    /// and that feeding was left paused (review s57: a station left paused by mistake ended
    /// with "0 feeds completed" and nothing more).
    #[test]
    fn the_summary_says_visits_not_fed_and_a_pause_left_on() {
        let s = Summary {
            visits_not_ready: 3,
            paused: true,
            final_state: "off".into(),
            ..Summary::default()
        };
        let text = s.to_string();
        assert!(
            text.contains(", 3 visit(s) not fed while the station could not feed"),
            "{text}"
        );
        assert!(
            text.contains(", feeding left paused from the panel"),
            "{text}"
        );
        let quiet = Summary::default().to_string();
        assert!(
            !quiet.contains("not fed") && !quiet.contains("paused"),
            "{quiet}"
        );
        assert!(!quiet.contains("measured by the load cell"), "{quiet}");
        // The measured feeds' mass, beside the estimates' total (review s57).
        let measured = Summary {
            feeds_completed: 2,
            dispensed_g: 1028.1,
            feeds_measured: 2,
            measured_g: 996.3,
            ..Summary::default()
        }
        .to_string();
        assert!(
            measured.contains(
                "1028.1 g dispensed; 2 feed(s) measured by the load cell at 996.3 g (what the \
                 ledger counts for them)"
            ),
            "{measured}"
        );
    }

    /// The run's summary says how much of the mass it reports dispensed was estimated for
    /// feeds whose position went unread (a lost servo link) or that were recorded with the
    /// baffle open: no best figures. Before, a 3259.5 g interrupted feed read as dispensed
    /// like any other.
    #[test]
    fn the_summary_names_the_mass_that_is_no_best_figure() {
        let s = Summary {
            feeds_completed: 1,
            feeds_interrupted: 1,
            dispensed_g: 3559.5,
            feeds_uncertain: 1,
            uncertain_dispensed_g: 3259.5,
            final_state: "off".into(),
            ..Summary::default()
        };
        let text = s.to_string();
        assert!(
            text.contains(
                "3559.5 g dispensed (3259.5 g of it estimated for 1 feed(s) whose baffle's \
                 position went unread or that were recorded with it open: no best figures"
            ),
            "{text}"
        );
        let read = Summary {
            feeds_uncertain: 0,
            uncertain_dispensed_g: 0.0,
            ..s
        };
        assert!(!read.to_string().contains("best figures"), "{read}");
    }

    /// A feed a crash left open in the JSON-lines journal is closed by the next start as the
    /// SQLite ledger closes it: interrupted, its hold not known (`null`, before session 52
    /// `0.0`, which read as never opened beside its 300 g), ended when its planned hold did
    /// (before, at the restart, a day later here), estimated from the plan (basis
    /// `planned`, no unread time).
    #[test]
    fn the_journal_records_a_recovered_feed_as_the_sqlite_ledger_does() {
        let dir = tempfile::tempdir().unwrap();
        let mut loaded =
            crate::config::parse(crate::config::SIM_TOML, "sim.toml", Some(dir.path())).unwrap();
        loaded.state_dir = dir.path().to_path_buf();
        loaded.config.station.ledger = LedgerKind::Jsonl;
        let path = dir.path().join("feeds.jsonl");
        let intent = lamb_intent(7, scan::wall_ms_now() - 86_400_000);
        JsonlStore::open(&path)
            .unwrap()
            .record_intent(&intent)
            .unwrap();
        let opened = open_store(&loaded).unwrap();
        assert_eq!((opened.recovered, opened.next_feed_id), (1, 8));
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("\"actual_hold_ms\":null"), "{text}");
        let results: Vec<FeedResult> = JsonlStore::read_all(&path)
            .unwrap()
            .into_iter()
            .filter_map(|r| match r {
                plc::ledger::LedgerRequest::Result(r) => Some(r),
                _ => None,
            })
            .collect();
        assert_eq!(results.len(), 1, "{results:?}");
        let r = &results[0];
        assert_eq!(r.outcome, FeedOutcome::Interrupted);
        assert!(r.actual_hold_ms.is_nan(), "{r:?}");
        assert_eq!(r.closed_wall_ms, intent.wall_ms + 500);
        assert_eq!(r.estimated_g, 300.0);
        // The plan's mass, the time open not known.
        assert_eq!(r.basis, Some(plc::ledger::EstimateBasis::Planned));
        assert_eq!(r.unread_ms, None);
    }

    /// The review's finding 4 (session 53): a restart fed the lamb again 27 s after its feed
    /// with a 60 s repeat window. Here the ledger's last feed, the lamb's, ended 2 s before
    /// the start, with a 5 s window: the lamb, back about every second, is ignored until the
    /// window ends and fed after, with either ledger, though the ewe was fed after it (the
    /// windows are per tag: before session 54 only the last feed's tag was held). The
    /// trace's header carries both feeds: the run replays exactly, also as a version 7
    /// trace with the lamb's feed alone, and a replay without them feeds the lamb earlier.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_restart_keeps_the_repeat_window_of_each_tag_fed() {
        for kind in [LedgerKind::Sqlite, LedgerKind::Jsonl] {
            restart_in_the_repeat_window(kind).await;
        }
    }

    async fn restart_in_the_repeat_window(kind: LedgerKind) {
        const WINDOW_MS: i64 = 5000;
        const AGO_MS: i64 = 2000;
        // The window's end as the events' wall times show it: the program puts it on its
        // monotonic clock at the first scan, and the wall clock read with each scan keeps
        // to it within a few ms over the run (both read in whole ms; a slewing time service
        // moves the wall clock 0.5 ms/s at most against it, 5 ms over 9 s).
        const SLACK_MS: i64 = 20;
        // The run: the window ends 3 s in, which leaves 6 s, over three of the lamb's visits
        // (about every 1.8 s), for a loaded machine's slow start.
        const RUN_S: u64 = 9;
        let dir = tempfile::tempdir().unwrap();
        let mut loaded =
            crate::config::parse(crate::config::SIM_TOML, "sim.toml", Some(dir.path())).unwrap();
        loaded.state_dir = dir.path().to_path_buf();
        loaded.config.ledger.as_mut().unwrap().path = dir.path().join("ledger.db");
        loaded.config.station.ledger = kind;
        loaded.config.acquisition.repeat_window_ms = WINDOW_MS as f64;
        // Only the lamb visits, often.
        let p = &mut loaded.config.plant;
        p.animals = vec![plant::config::Animal {
            tag: 300,
            pellet_class: "A".into(),
            bad_check: false,
        }];
        // Visits of 1.5 s, read every 0.2 s (two reads decide), about 0.3 s apart.
        p.first_arrival_s = Some(0.3);
        p.dwell_s = 1.5;
        p.read_interval_s = 0.2;
        p.mean_interarrival_s = 0.3;
        // The previous run's feed of the lamb, ended AGO_MS before this start.
        let closed = scan::wall_ms_now() - AGO_MS;
        let mut store: Box<dyn FeedStore> = match kind {
            LedgerKind::Sqlite => {
                Box::new(ledger::SqliteStore::open(&dir.path().join("ledger.db")).unwrap())
            }
            LedgerKind::Jsonl => {
                Box::new(JsonlStore::open(&dir.path().join("feeds.jsonl")).unwrap())
            }
        };
        store.record_intent(&lamb_intent(1, closed - 600)).unwrap();
        store
            .record_result(&FeedResult {
                feed_id: 1,
                outcome: FeedOutcome::Completed,
                actual_hold_ms: 500.0,
                estimated_g: 300.0,
                measured_g: Some(301.0),
                closed_wall_ms: closed,
                basis: Some(plc::ledger::EstimateBasis::Positions),
                unread_ms: Some(0.0),
            })
            .unwrap();
        // The ewe fed after it, a second before the start.
        store
            .record_intent(&plc::ledger::FeedIntent {
                tag: 236,
                animal: "ewe-236".into(),
                ..lamb_intent(2, closed + 400)
            })
            .unwrap();
        store
            .record_result(&FeedResult {
                feed_id: 2,
                outcome: FeedOutcome::Completed,
                actual_hold_ms: 500.0,
                estimated_g: 300.0,
                measured_g: None,
                closed_wall_ms: closed + 1000,
                basis: Some(plc::ledger::EstimateBasis::Positions),
                unread_ms: Some(0.0),
            })
            .unwrap();
        drop(store);
        let events = hmi_api::EventLog::default();
        let trace = dir.path().join("trace.jsonl");
        let opts = RunOptions {
            duration: Some(Duration::from_secs(RUN_S)),
            record: Some(trace.clone()),
            ..RunOptions::default()
        };
        let hooks = Hooks {
            events: events.clone(),
            ..Hooks::default()
        };
        finish(run_with_hooks(loaded, opts, std::future::pending(), hooks).await)
            .unwrap_or_else(|e| panic!("{kind:?}: {e}"));
        let (seen, _) = events.since(0);
        let walls = |f: &dyn Fn(&EventKind) -> bool| -> Vec<i64> {
            seen.iter()
                .filter(|n| f(&n.event.kind))
                .map(|n| n.event.wall_ms - closed)
                .collect()
        };
        // In ms after the previous feed's end; this run's own feed starts a window of its
        // own, which may ignore the lamb again.
        let ignored = walls(&|k| matches!(k, EventKind::TagRepeatIgnored { tag: 300 }));
        let fed = walls(&|k| matches!(k, EventKind::FeedPlanned { tag: 300, .. }));
        let first_fed = fed.first().copied().unwrap_or(i64::MAX);
        let before: Vec<i64> = ignored.iter().copied().filter(|&t| t < first_fed).collect();
        let what =
            format!("{kind:?}: ignored at {ignored:?}, fed at {fed:?} ms after the last feed");
        assert!(
            !before.is_empty() && before.iter().all(|&t| t < WINDOW_MS + SLACK_MS),
            "{what}"
        );
        // Fed once the window ended, within the run.
        assert!(
            (WINDOW_MS - SLACK_MS..RUN_S as i64 * 1000 + AGO_MS).contains(&first_fed),
            "{what}"
        );

        let t = crate::trace::Trace::load(&trace).unwrap();
        let lamb = plc::ledger::LastFed {
            tag: 300,
            closed_wall_ms: closed,
        };
        let ewe = plc::ledger::LastFed {
            tag: 236,
            closed_wall_ms: closed + 1000,
        };
        assert_eq!(t.header.fed_before, vec![lamb, ewe]);
        assert_eq!(t.header.last_fed, None);
        let live = t.recorded_commands();
        assert_eq!(crate::trace::replay(&t).unwrap(), live, "{kind:?}");
        let mut v7 = t.clone();
        v7.header.version = 7;
        v7.header.fed_before.clear();
        v7.header.last_fed = Some(lamb);
        assert_eq!(crate::trace::replay(&v7).unwrap(), live, "{kind:?}");
        let mut without = t.clone();
        without.header.fed_before.clear();
        // Without the windows the lamb is fed at its first visit the station is ready for:
        // a machine starved long enough for a link alarm over the whole window (the plant
        // thread's stuck limit is 1 s) leaves no such visit, so the alarms are printed.
        let alarms = walls(&|k| matches!(k, EventKind::AlarmRaised { .. }));
        assert_ne!(
            crate::trace::replay(&without).unwrap(),
            live,
            "{kind:?}: {what}; alarms raised at {alarms:?} ms after the last feed"
        );
    }

    /// The simulated plant with the servo drive unreachable: from the start, or once the
    /// baffle has opened (`after_open`).
    struct ServoUnreachable {
        inner: plant::Plant,
        after_open: bool,
        gone: bool,
    }

    impl SimDevices for ServoUnreachable {
        fn apply_outputs(&mut self, out: &plc::image::OutputImage) {
            if !self.gone {
                self.inner.apply_outputs(out);
            }
        }
        fn step(&mut self, dt_s: f64) {
            self.inner.step(dt_s);
            self.gone |= !self.after_open || self.inner.gap_mm() > 5.0;
        }
        fn read_inputs(&self, img: &mut plc::image::InputImage) {
            self.inner.read_inputs(img);
            img.links.servo &= !self.gone;
        }
        fn dispensed_g(&self) -> f64 {
            self.inner.dispensed_g()
        }
    }

    /// The simulated station in `dir` with the servo drive unreachable (see
    /// [`ServoUnreachable`]), its first animal at 0.5 s, run for `secs`.
    async fn run_without_the_drive(
        dir: &std::path::Path,
        after_open: bool,
        secs: u64,
    ) -> Result<Summary, Error> {
        let mut loaded =
            crate::config::parse(crate::config::SIM_TOML, "sim.toml", Some(dir)).unwrap();
        loaded.state_dir = dir.to_path_buf();
        loaded.config.ledger.as_mut().unwrap().path = dir.join("ledger.db");
        loaded.config.station.shutdown_timeout_ms = 1000.0;
        loaded.config.plant.first_arrival_s = Some(0.5);
        let hooks = Hooks {
            plant: Box::new(move |inner| {
                Box::new(ServoUnreachable {
                    inner,
                    after_open,
                    gone: false,
                })
            }),
            ..Hooks::default()
        };
        let opts = RunOptions {
            duration: Some(Duration::from_secs(secs)),
            ..RunOptions::default()
        };
        finish(run_with_hooks(loaded, opts, std::future::pending(), hooks).await)
    }

    /// A restart after a crash that left a feed open, with the drive unreachable: the run
    /// never homes the baffle, which may stand open, so it does not end as a clean stop
    /// (review, session 52: it ended with success, and systemd took it for one). Without a
    /// feed left open, a run that never reached the drive still ends cleanly: it moved
    /// nothing.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_restart_after_a_feed_left_open_must_read_the_baffle_closed() {
        let dir = tempfile::tempdir().unwrap();
        let summary = run_without_the_drive(dir.path(), false, 2)
            .await
            .expect("a run that moved nothing failed");
        assert_eq!(summary.recovered_interrupted, 0);
        // What a crash in a feed leaves: its intent, no result.
        let mut store = ledger::SqliteStore::open(&dir.path().join("ledger.db")).unwrap();
        let id = FeedStore::max_feed_id(&mut store).unwrap() + 1;
        FeedStore::record_intent(&mut store, &lamb_intent(id, scan::wall_ms_now() - 60_000))
            .unwrap();
        drop(store);
        let err = run_without_the_drive(dir.path(), false, 2)
            .await
            .expect_err("never homed after a feed left open, and ended as a clean stop")
            .to_string();
        assert!(
            err.contains("a previous run left 1 feed(s) open")
                && err.contains("never read the baffle closed"),
            "{err}"
        );
    }

    /// The baffle marker a run that died with its baffle lifted left behind (a kill in a jog,
    /// `tests/daemon.rs`), with the drive unreachable at the restart: the run never reads
    /// the baffle closed, so it does not end as a clean stop, and the marker stays for the
    /// next one; a run that homes it takes the marker away.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_marker_left_by_a_previous_run_needs_the_baffle_read_closed() {
        let dir = tempfile::tempdir().unwrap();
        crate::baffle_marker::write(dir.path(), "a jog in maintenance").unwrap();
        let err = run_without_the_drive(dir.path(), false, 2)
            .await
            .expect_err("never homed after a run left the baffle lifted, and ended clean")
            .to_string();
        assert!(
            err.contains("a previous run ended with the baffle not confirmed closed (since ")
                && err.contains("a jog in maintenance")
                && err.contains("never read the baffle closed"),
            "{err}"
        );
        let kept = crate::baffle_marker::read(dir.path()).expect("the marker was taken away");
        assert!(kept.contains("a jog in maintenance"), "{kept}");

        // The drive back: the reference run reads the baffle closed, and the marker goes.
        let mut loaded =
            crate::config::parse(crate::config::SIM_TOML, "sim.toml", Some(dir.path())).unwrap();
        loaded.state_dir = dir.path().to_path_buf();
        loaded.config.ledger.as_mut().unwrap().path = dir.path().join("ledger.db");
        loaded.config.plant.first_arrival_s = Some(1e9);
        let opts = RunOptions {
            duration: Some(Duration::from_secs(2)),
            ..RunOptions::default()
        };
        finish(run_with_hooks(loaded, opts, std::future::pending(), Hooks::default()).await)
            .expect("a run that homed the baffle failed");
        assert_eq!(crate::baffle_marker::read(dir.path()), None);
    }

    /// `left_open_before`'s words for feeds left open, a marker, both.
    #[test]
    fn left_open_before_names_feeds_and_the_marker() {
        assert_eq!(left_open_before(0, None), None);
        let both = left_open_before(2, Some("since T: a feed (feedstation pid 7)")).unwrap();
        assert_eq!(
            both,
            "a previous run left 2 feed(s) open; a previous run ended with the baffle not \
             confirmed closed (since T: a feed (feedstation pid 7)), so the baffle may stand open"
        );
    }

    /// The drive lost with the baffle open in a feed: the stop waits for a close no link
    /// confirms until the shutdown time-out, then the daemon's `stop_now` records the feed as
    /// interrupted before the scan ends, and the run fails naming the baffle. Before (review,
    /// session 52), the scan was stopped with the feed unrecorded: the ledger had it open,
    /// and the summary said 0 interrupted.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_feed_open_at_the_shutdown_time_out_is_recorded_as_interrupted() {
        let dir = tempfile::tempdir().unwrap();
        let err = run_without_the_drive(dir.path(), true, 6)
            .await
            .expect_err("the baffle was left open, and the run ended as a clean stop")
            .to_string();
        assert!(err.contains("not confirmed closed"), "{err}");
        let store = ledger::SqliteStore::open_read_only(&dir.path().join("ledger.db")).unwrap();
        let rows = store.feeds(&ledger::store::FeedFilter::default()).unwrap();
        let outcomes: Vec<Option<&str>> = rows.iter().map(|r| r.outcome.as_deref()).collect();
        assert_eq!(outcomes, [Some("interrupted")], "{rows:#?}");
        assert!(rows[0].estimated_g.is_some_and(|g| g > 0.0), "{rows:#?}");
    }

    /// The simulated plant, stuck (not ended) in a step once the baffle stands 5 mm open,
    /// until `release` is set.
    struct StuckOpen {
        inner: plant::Plant,
        release: Arc<AtomicBool>,
    }

    impl SimDevices for StuckOpen {
        fn apply_outputs(&mut self, out: &plc::image::OutputImage) {
            self.inner.apply_outputs(out);
        }
        fn step(&mut self, dt_s: f64) {
            while self.inner.gap_mm() > 5.0 && !self.release.load(Ordering::SeqCst) {
                std::thread::sleep(Duration::from_millis(5));
            }
            self.inner.step(dt_s);
        }
        fn read_inputs(&self, img: &mut plc::image::InputImage) {
            self.inner.read_inputs(img);
        }
        fn dispensed_g(&self) -> f64 {
            self.inner.dispensed_g()
        }
    }

    /// A plant thread stuck (not ended) in the lamb's feed, with its last image reading
    /// every link up: the scan reads the links down once the inputs are a second old, the
    /// program raises its link alarms and records the feed as interrupted, and the run,
    /// which cannot wait for the thread to end, fails naming the baffle (last read open)
    /// and the thread. Before, the scan went on
    /// reading the stuck image as live (the e-stop included) and the stop waited for the
    /// thread for ever.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_stuck_plant_thread_reads_as_lost_links_and_fails_the_run() {
        let dir = tempfile::tempdir().unwrap();
        let mut loaded =
            crate::config::parse(crate::config::SIM_TOML, "sim.toml", Some(dir.path())).unwrap();
        loaded.state_dir = dir.path().to_path_buf();
        loaded.config.ledger.as_mut().unwrap().path = dir.path().join("ledger.db");
        loaded.config.plant.first_arrival_s = Some(0.5);
        loaded.config.station.shutdown_timeout_ms = 1000.0;
        let release = Arc::new(AtomicBool::new(false));
        let held = release.clone();
        let hooks = Hooks {
            plant: Box::new(move |inner| {
                Box::new(StuckOpen {
                    inner,
                    release: held,
                })
            }),
            ..Hooks::default()
        };
        let opts = RunOptions {
            duration: Some(Duration::from_secs(4)),
            ..RunOptions::default()
        };
        let run = run_with_hooks(loaded, opts, std::future::pending(), hooks);
        let r = tokio::time::timeout(Duration::from_secs(30), run)
            .await
            .expect("the stop waited for the stuck plant thread");
        release.store(true, Ordering::SeqCst);
        // Stuck with the baffle open: not confirmed closed, and the thread named.
        let err = r
            .expect_err("a stuck plant thread ended as a clean stop")
            .to_string();
        assert!(
            err.contains("not confirmed closed")
                && err.contains("the simulated plant thread did not end within 1 s of the stop"),
            "{err}"
        );
        let store = ledger::SqliteStore::open_read_only(&dir.path().join("ledger.db")).unwrap();
        let rows = store.feeds(&ledger::store::FeedFilter::default()).unwrap();
        let outcomes: Vec<Option<&str>> = rows.iter().map(|r| r.outcome.as_deref()).collect();
        assert_eq!(outcomes, [Some("interrupted")], "{rows:#?}");
        // The link alarms came while the station ran, not from the stop.
        let raised: Vec<String> = store
            .alarms()
            .unwrap()
            .into_iter()
            .filter(|a| a.action == "raised")
            .map(|a| a.alarm)
            .collect();
        for a in ["servo_link_lost", "dio_lost", "reader_lost"] {
            assert!(raised.iter().any(|r| r == a), "{a} not raised: {raised:?}");
        }
    }

    /// An I/O side whose image reads every link up (its data as it last came).
    struct AllUp;

    impl scan::Exchange for AllUp {
        fn read_inputs(&mut self, img: &mut plc::image::InputImage) {
            *img = plc::image::InputImage::default();
            img.links = plc::image::LinkStatus {
                reader: true,
                servo: true,
                dio: true,
                scale: true,
            };
        }
        fn write_outputs(&mut self, _: &plc::image::OutputImage) {}
    }

    /// A device the stuck check reads down has its data's age as held in the image (the
    /// program dates the last reading by it), the age when it was first found stuck on
    /// every scan it stays stuck (so the image does not change from scan to scan), and
    /// neither once its data comes again; a device still beating is untouched.
    #[test]
    fn a_stuck_device_s_data_is_held_with_its_age_when_first_found_stuck() {
        let beats = Arc::new(fieldbus::heartbeat::Heartbeats::default());
        beats.beat_all();
        let mut guard = StuckGuard::new(
            Box::new(AllUp),
            StuckCheck::all(beats.clone(), Duration::from_millis(50)),
        );
        let mut img = plc::image::InputImage::default();
        std::thread::sleep(Duration::from_millis(80));
        beats.beat("dio");
        scan::Exchange::read_inputs(&mut guard, &mut img);
        assert!(
            !img.links.servo && !img.links.reader && img.links.dio,
            "{:?}",
            img.links
        );
        let age = img.held.servo.expect("no age held");
        assert!(age >= 80, "{age} ms");
        assert_eq!(img.held.dio, None);
        std::thread::sleep(Duration::from_millis(20));
        scan::Exchange::read_inputs(&mut guard, &mut img);
        assert_eq!(img.held.servo, Some(age));
        beats.beat_all();
        scan::Exchange::read_inputs(&mut guard, &mut img);
        assert!(img.links.servo && img.held.is_none(), "{img:?}");
    }

    /// The simulated plant, panicking as its thread ends, after the scan has ended.
    struct PanicsAtEnd(plant::Plant);

    impl SimDevices for PanicsAtEnd {
        fn apply_outputs(&mut self, out: &plc::image::OutputImage) {
            self.0.apply_outputs(out);
        }
        fn step(&mut self, dt_s: f64) {
            self.0.step(dt_s);
        }
        fn read_inputs(&self, img: &mut plc::image::InputImage) {
            self.0.read_inputs(img);
        }
        fn dispensed_g(&self) -> f64 {
            panic!("injected failure at the end")
        }
    }

    /// A plant thread that panics after the scan has ended (its final outputs written) fails
    /// the run with the panic's message. Before, the final join dropped it: the run ended
    /// with success and no line in the log.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_plant_thread_that_panics_after_the_scan_fails_the_run() {
        let dir = tempfile::tempdir().unwrap();
        let mut loaded =
            crate::config::parse(crate::config::SIM_TOML, "sim.toml", Some(dir.path())).unwrap();
        loaded.state_dir = dir.path().to_path_buf();
        loaded.config.ledger.as_mut().unwrap().path = dir.path().join("ledger.db");
        let hooks = Hooks {
            plant: Box::new(|inner| Box::new(PanicsAtEnd(inner))),
            ..Hooks::default()
        };
        let opts = RunOptions {
            duration: Some(Duration::from_secs(2)),
            ..RunOptions::default()
        };
        let r = finish(run_with_hooks(loaded, opts, std::future::pending(), hooks).await);
        let err = r
            .expect_err("a plant panic after the scan ended as a clean stop")
            .to_string();
        assert!(
            err.contains(
                "the simulated plant thread panicked: injected failure at the end after the \
                 scan ended"
            ),
            "{err}"
        );
    }

    /// The simulated plant's thread panics with the baffle open in the second feed: treated
    /// as every link lost. The program's fail-safe trips (its link alarms, the feed
    /// interrupted), the outputs end off (drive disabled, feeding lamp off), the panel's
    /// events say the plant thread ended and why, and after the orderly stop the run ends
    /// with an error that says so; the ledger holds the first feed as completed and the
    /// second as interrupted, nothing left open. Before, nothing watched the plant thread:
    /// the scan went on reading its last image, links up and the baffle open, until the
    /// duration ended, and the run ended with success.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_plant_thread_that_dies_fails_safe_and_fails_the_run() {
        use plc::image::DigitalOutput as DQ;
        let dir = tempfile::tempdir().unwrap();
        let mut loaded =
            crate::config::parse(crate::config::SIM_TOML, "sim.toml", Some(dir.path())).unwrap();
        loaded.state_dir = dir.path().to_path_buf();
        let db = dir.path().join("ledger.db");
        loaded.config.ledger.as_mut().unwrap().path = db.clone();
        loaded.config.acquisition.repeat_window_ms = 0.0;
        let p = &mut loaded.config.plant;
        p.first_arrival_s = Some(0.5);
        p.mean_interarrival_s = 0.5;
        p.dwell_s = 2.0;
        let trace = dir.path().join("trace.jsonl");
        let events = hmi_api::EventLog::default();
        let hooks = Hooks {
            plant: Box::new(|inner| {
                Box::new(FailingPlant {
                    inner,
                    feeds: 0,
                    feeding: false,
                    fail_in: 2,
                })
            }),
            events: events.clone(),
            ..Hooks::default()
        };
        let opts = RunOptions {
            duration: Some(Duration::from_secs(40)),
            record: Some(trace.clone()),
            ..RunOptions::default()
        };
        let t0 = Instant::now();
        let r = finish(run_with_hooks(loaded, opts, std::future::pending(), hooks).await);
        let took = t0.elapsed();
        let err = r
            .expect_err("a dead plant thread ended the run with success")
            .to_string();
        assert!(
            err.contains("the simulated plant thread panicked: injected plant failure"),
            "{err}"
        );
        assert!(took < Duration::from_secs(30), "ran for {took:?}: {err}");

        // The panel's events say why the devices were lost, then the program's link alarms.
        let (seen, _) = events.since(0);
        let kinds: Vec<&EventKind> = seen.iter().map(|n| &n.event.kind).collect();
        let ended = kinds
            .iter()
            .position(|k| matches!(k, EventKind::IoEnded { reason } if reason.contains("injected plant failure")))
            .unwrap_or_else(|| panic!("no io_ended event: {kinds:#?}"));
        assert!(
            kinds[ended..].iter().any(|k| matches!(
                k,
                EventKind::AlarmRaised {
                    alarm: plc::events::Alarm::ServoLinkLost,
                    ..
                }
            )),
            "{kinds:#?}"
        );

        // The outputs end off: the last scan's, as the trace recorded them.
        let t = crate::trace::Trace::load_incomplete(&trace).unwrap();
        let last = &t.records.last().unwrap().outputs;
        assert!(
            !last.get(DQ::ServoEnable) && !last.get(DQ::FeedingLamp),
            "{last:?}"
        );
        // The trace holds the daemon's io_ended command and replays exactly.
        assert!(
            t.records
                .iter()
                .any(|r| r.commands.iter().any(|c| matches!(c, Command::IoEnded { reason } if reason.contains("injected plant failure")))),
            "no io_ended command recorded"
        );
        let verdict = crate::trace::verify(&t).unwrap();
        assert_eq!(verdict.first_difference, None, "{verdict:?}");

        // The ledger: the first feed as it was recorded, the one the plant died in closed
        // as interrupted, none left open; the link alarms recorded.
        let store = ledger::SqliteStore::open_read_only(&db).unwrap();
        let rows = store.feeds(&ledger::store::FeedFilter::default()).unwrap();
        let outcomes: Vec<Option<&str>> = rows.iter().map(|r| r.outcome.as_deref()).collect();
        assert_eq!(
            outcomes,
            [Some("completed"), Some("interrupted")],
            "{rows:#?}"
        );
        // Its animal (a 2 s visit) leaves while the feed settles: no measured mass since
        // session 54 (the reading was of a trough the animal emptied), its estimate kept.
        assert!(
            rows[0]
                .estimated_g
                .is_some_and(|g| (g - 300.0).abs() < 15.0),
            "{rows:#?}"
        );
        let alarms = store.alarms().unwrap();
        assert!(
            alarms
                .iter()
                .any(|a| a.alarm == "servo_link_lost" && a.action == "raised"),
            "{alarms:#?}"
        );
        // And why the links were lost, once (before session 52 the panel alone had it).
        let ended = store.events_of("io_ended").unwrap();
        assert_eq!(ended.len(), 1, "{ended:#?}");
        let reason = ended[0].body["reason"].as_str().unwrap_or_default();
        assert!(reason.contains("injected plant failure"), "{ended:#?}");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_bus_that_fails_at_once_is_reported() {
        let dir = tempfile::tempdir().unwrap();
        let loaded = bus_station(dir.path());
        let bus: BusStarter = Box::new(|_cfg, _inputs, _outputs, _token, _stats| {
            Box::pin(async {
                Err(fieldbus::BusError::Task {
                    line: "rs485".into(),
                    message: "injected".into(),
                })
            })
        });
        let opts = RunOptions {
            duration: Some(Duration::from_secs(8)),
            ..RunOptions::default()
        };
        let (_, failure) = run_with_bus(loaded, opts, std::future::pending(), bus)
            .await
            .unwrap();
        let failure = failure.expect("not noticed");
        assert!(failure.contains("injected"), "{failure}");
    }

    /// The `learned.json.bad-*` files beside `dir/learned.json` and their contents, by name.
    fn set_aside_files(dir: &std::path::Path) -> Vec<(String, Vec<u8>)> {
        let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| {
                p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with("learned.json.bad-"))
            })
            .map(|p| {
                let bytes = if p.is_dir() {
                    Vec::new()
                } else {
                    std::fs::read(&p).unwrap()
                };
                (p.file_name().unwrap().to_string_lossy().into_owned(), bytes)
            })
            .collect();
        v.sort();
        v
    }

    /// A `learned.json` that does not parse is moved to `learned.json.bad-<unix-seconds>` (a
    /// second one beside it, not over it) and the next save writes a fresh file. The old code
    /// logged the parse error, left the file where it was and let the first `Learned` event's
    /// save replace it: no `.bad-` copy, the learned state lost.
    #[test]
    fn a_learned_file_that_does_not_parse_is_moved_aside_not_overwritten() {
        let dir = tempfile::tempdir().unwrap();
        let loaded = bus_station(dir.path());
        let path = learned_path(&loaded);
        std::fs::write(&path, b"{\"rate_factor\": {\"A@28\": 1.07,").unwrap();
        assert_eq!(load_learned(&loaded), Learned::default());
        assert!(
            !path.exists(),
            "the bad file was left where the next save writes"
        );
        let aside = set_aside_files(dir.path());
        assert_eq!(aside.len(), 1, "{aside:?}");
        assert_eq!(aside[0].1, b"{\"rate_factor\": {\"A@28\": 1.07,");
        // The next save writes a fresh file and leaves the bad one alone; it loads back.
        let mut learned = Learned::default();
        learned.rate_factor.insert("A@28".into(), 1.03);
        save_learned(&path, &learned);
        assert_eq!(load_learned(&loaded), learned);
        assert_eq!(set_aside_files(dir.path()), aside);
        // A second bad file (in the same second, likely) goes beside the first.
        std::fs::write(&path, b"garbage").unwrap();
        assert_eq!(load_learned(&loaded), Learned::default());
        let both = set_aside_files(dir.path());
        assert_eq!(both.len(), 2, "{both:?}");
        assert!(
            both.contains(&aside[0]),
            "the first bad file was overwritten: {both:?}"
        );
        assert!(both.iter().any(|(_, b)| b == b"garbage"), "{both:?}");
    }

    /// A state that would not read back (a NaN factor: serde_json writes it as `null`) is
    /// not saved, and the file saved before it stays as it was. The old code wrote it, and
    /// the next start set the whole file aside and learned from scratch.
    #[test]
    fn a_learned_state_that_would_not_read_back_is_not_saved_over_the_last_good_one() {
        let dir = tempfile::tempdir().unwrap();
        let loaded = bus_station(dir.path());
        let path = learned_path(&loaded);
        let mut good = Learned::default();
        good.rate_factor.insert("A@28.0mm".into(), 1.04);
        save_learned(&path, &good);
        let before = std::fs::read(&path).unwrap();
        let mut bad = good.clone();
        bad.rate_factor.insert("B@30.0mm".into(), f64::NAN);
        save_learned(&path, &bad);
        assert_eq!(std::fs::read(&path).unwrap(), before);
        assert_eq!(load_learned(&loaded), good);
        assert!(set_aside_files(dir.path()).is_empty());
        // A NaN in an optional value reads back as absent, not as an error: refused too.
        let mut odd = good.clone();
        odd.hopper.last_cycle = Some(plc::learning::Hinge {
            knee_g: 500.0,
            slope_per_kg: -0.1,
            prior_slope_per_kg: Some(f64::NAN),
            points: Vec::new(),
            knee_latest_g: None,
        });
        save_learned(&path, &odd);
        assert_eq!(std::fs::read(&path).unwrap(), before);
        // Once the value is finite again the state is saved.
        bad.rate_factor.insert("B@30.0mm".into(), 0.98);
        save_learned(&path, &bad);
        assert_eq!(load_learned(&loaded), bad);
    }

    /// A `learned.json` that cannot be read as text (bytes that are not UTF-8) or not at all
    /// (a directory: an I/O error other than not-found) is moved aside as a bad one is. The
    /// old code took either read error for "no file": a fresh state with no word in the log;
    /// the first save then replaced the non-UTF-8 file, and over the directory every save
    /// failed.
    #[test]
    fn an_unreadable_learned_file_is_moved_aside_too() {
        let dir = tempfile::tempdir().unwrap();
        let loaded = bus_station(dir.path());
        let path = learned_path(&loaded);
        std::fs::write(&path, b"{\"rate_factor\": {\"A@28\": 1.0\xff}}").unwrap();
        assert_eq!(load_learned(&loaded), Learned::default());
        let aside = set_aside_files(dir.path());
        assert_eq!(aside.len(), 1, "{aside:?}");
        assert_eq!(aside[0].1, b"{\"rate_factor\": {\"A@28\": 1.0\xff}}");

        std::fs::create_dir(&path).unwrap();
        std::fs::write(path.join("inside"), b"kept").unwrap();
        assert_eq!(load_learned(&loaded), Learned::default());
        assert!(!path.exists(), "the directory was left in the way");
        let aside = set_aside_files(dir.path());
        assert_eq!(aside.len(), 2, "{aside:?}");
        let moved = aside.iter().find(|(_, b)| b.is_empty()).unwrap();
        assert_eq!(
            std::fs::read(dir.path().join(&moved.0).join("inside")).unwrap(),
            b"kept"
        );
        let mut learned = Learned::default();
        learned.preact_g.insert("Lamb".into(), 4.0);
        save_learned(&path, &learned);
        assert_eq!(load_learned(&loaded), learned);
    }

    /// The crash-time save keeps the outlier screen. A gravimetric station on the simulated
    /// plant learns its lamb's preact over six feeds, every event going through the
    /// event-log thread's [`keep_event`]; then the daemon dies (no orderly-stop save) and
    /// restarts from the file those saves left. A stone in the trough (+75 g on a 300 g feed)
    /// is rejected by the restarted screen as by the one that was running. The old save kept
    /// only the factors and preacts: the restarted screen had no window and no feed count, so
    /// it took the stone as a key's first feed and learned a preact from it.
    #[test]
    fn the_state_saved_as_events_come_keeps_the_outlier_screen_over_a_crash() {
        use plant::{Animal, ScriptAction};
        let dir = tempfile::tempdir().unwrap();
        let mut loaded = crate::config::embedded_sim().unwrap();
        loaded.state_dir = dir.path().to_path_buf();
        loaded.config.feed.mode = plc::config::DosingMode::Gravimetric;
        loaded.config.acquisition.repeat_window_ms = 0.0;
        let p = &mut loaded.config.plant;
        p.rate_scale.insert("A".into(), 604.0 / 625.3);
        p.animals = vec![Animal {
            tag: 300,
            pellet_class: "A".into(),
            bad_check: false,
        }];
        p.first_arrival_s = Some(1.0);
        p.mean_interarrival_s = 0.5;
        p.dwell_s = 3.0;
        let file = learned_path(&loaded);
        let panel = hmi_api::EventLog::default();
        // Runs `s` until `n` more feeds have ended, `stone` g landing in the trough while
        // each settles; every event goes to the event-log thread's handling if `log`.
        let run = |s: &mut crate::sim::Lockstep, n: usize, stone: f64, log: bool| {
            let (r0, mut seen) = (s.results.len(), s.events.len());
            let t0 = s.t_ms;
            let mut dropped = false;
            while s.results.len() < r0 + n {
                assert!(s.t_ms - t0 < 10_000.0 * n as f64, "feeds did not end");
                s.step();
                if stone > 0.0 && s.state() == "settling" && !dropped {
                    s.plant.apply(ScriptAction::AddToTrough { grams: stone });
                    dropped = true;
                }
                if s.state() != "settling" {
                    dropped = false;
                }
                if log {
                    for ev in &s.events[seen..] {
                        keep_event(ev.clone(), &panel, &file, &Default::default());
                    }
                }
                seen = s.events.len();
            }
        };
        let rejected = |s: &crate::sim::Lockstep| {
            s.events
                .iter()
                .filter(|e| matches!(e.kind, EventKind::LearnRejected { .. }))
                .count()
        };
        let mut running = crate::sim::Lockstep::new(&loaded).unwrap();
        run(&mut running, 6, 0.0, true);
        assert_eq!(rejected(&running), 0);
        // The crash: what the file holds is all that is left.
        let saved = load_learned(&loaded);
        assert_eq!(saved, running.program.learned().persisted());
        let mut restarted = crate::sim::Lockstep::new(&loaded).unwrap();
        restarted.program.set_learned(saved);
        let key = "A@28.0mm";
        let preact = restarted.program.learned().preact_g[key];
        run(&mut running, 1, 75.0, false);
        run(&mut restarted, 1, 75.0, false);
        assert_eq!(rejected(&running), 1, "the running screen took the stone");
        assert_eq!(
            (
                rejected(&restarted),
                restarted.program.learned().preact_g[key]
            ),
            (1, preact),
            "the restarted screen took the stone"
        );
    }

    /// `set_aside` takes the first free name and never replaces an earlier bad file. (New:
    /// the old code kept no bad file at all.)
    #[test]
    fn set_aside_takes_a_free_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("learned.json");
        for (i, want) in [
            "learned.json.bad-5",
            "learned.json.bad-5-1",
            "learned.json.bad-5-2",
        ]
        .iter()
        .enumerate()
        {
            std::fs::write(&path, format!("bad {i}")).unwrap();
            let got = set_aside(&path, 5).unwrap();
            assert_eq!(got, dir.path().join(want));
        }
        for (i, name) in [
            "learned.json.bad-5",
            "learned.json.bad-5-1",
            "learned.json.bad-5-2",
        ]
        .iter()
        .enumerate()
        {
            assert_eq!(
                std::fs::read_to_string(dir.path().join(name)).unwrap(),
                format!("bad {i}")
            );
        }
        // Nothing to move: an error, not a panic.
        assert!(set_aside(&path, 6).is_err());
    }
}
