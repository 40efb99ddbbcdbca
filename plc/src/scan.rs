//! The scan engine: runs the program every period on a dedicated thread with absolute
//! deadlines, exchanging the process image with the I/O side without waiting on it.
//!
//! Deadlines are `start + k * period`; the thread sleeps until each one, records how late it
//! woke (a histogram in microseconds), runs one scan, and if the scan ran past the next
//! deadline counts an overrun and skips to the first deadline still ahead, so late cycles are
//! never replayed in a burst. Time comes from an injected [`Clock`], never from counting
//! cycles.

use crate::events::Event;
use crate::image::{InputImage, OutputImage};
use crate::ledger::{LedgerPort, LedgerRequest};
use crate::program::{Command, Counters, Program, ScanIo, Tick};
use hdrhistogram::Histogram;
use serde::Serialize;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// The program's view of time.
pub trait Clock: Send {
    fn now(&self) -> Tick;
}

/// Real time: a monotonic clock from a start instant, and the system's wall clock.
#[derive(Debug, Clone, Copy)]
pub struct SystemClock {
    start: Instant,
}

impl SystemClock {
    pub fn new() -> Self {
        SystemClock {
            start: Instant::now(),
        }
    }
    /// The instant that monotonic time 0 refers to.
    pub fn start(&self) -> Instant {
        self.start
    }
}

impl Default for SystemClock {
    fn default() -> Self {
        Self::new()
    }
}

/// Wall-clock ms since the Unix epoch.
pub fn wall_ms_now() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

impl Clock for SystemClock {
    fn now(&self) -> Tick {
        Tick {
            mono_ms: self.start.elapsed().as_secs_f64() * 1000.0,
            wall_ms: wall_ms_now(),
        }
    }
}

/// How the scan thread exchanges the image with the I/O side. Both calls must return at once.
pub trait Exchange: Send {
    /// Copies the latest inputs into `img`.
    fn read_inputs(&mut self, img: &mut InputImage);
    /// Publishes the outputs.
    fn write_outputs(&mut self, out: &OutputImage);
}

/// The exchange over two watch channels (the I/O tasks hold the other ends).
#[derive(Debug)]
pub struct WatchExchange {
    pub inputs: tokio::sync::watch::Receiver<InputImage>,
    pub outputs: tokio::sync::watch::Sender<OutputImage>,
}

impl WatchExchange {
    /// A connected pair: the scan's end and the I/O side's ends.
    pub fn pair() -> (
        WatchExchange,
        tokio::sync::watch::Sender<InputImage>,
        tokio::sync::watch::Receiver<OutputImage>,
    ) {
        let (itx, irx) = tokio::sync::watch::channel(InputImage::default());
        let (otx, orx) = tokio::sync::watch::channel(OutputImage::default());
        (
            WatchExchange {
                inputs: irx,
                outputs: otx,
            },
            itx,
            orx,
        )
    }
}

impl Exchange for WatchExchange {
    /// The latest image; once every sender is gone (the I/O task ended), nothing will
    /// update it again, so its links read down whatever they last said.
    fn read_inputs(&mut self, img: &mut InputImage) {
        img.clone_from(&self.inputs.borrow());
        if self.inputs.has_changed().is_err() {
            img.links = crate::image::LinkStatus::default();
        }
    }
    fn write_outputs(&mut self, out: &OutputImage) {
        self.outputs.send_if_modified(|o| {
            if o != out {
                o.clone_from(out);
                true
            } else {
                false
            }
        });
    }
}

/// A scan thread that panics (a bug: the program never panics on input) leaves the
/// outputs in their safe state, as a hardware PLC does when its CPU stops: every digital
/// output off (the drive disabled, which stops it) and no new drive command. Without this
/// the I/O side kept the panicked scan's last outputs, with the drive enabled and the
/// baffle held open, and the bus masters wrote them as final.
impl Drop for WatchExchange {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.outputs.send_modify(|o| o.dq = Default::default());
        }
    }
}

/// What one scan saw and did, for the `--record` trace.
#[derive(Debug, Clone, Copy)]
pub struct TraceEntry<'a> {
    pub tick: Tick,
    pub inputs: &'a InputImage,
    pub outputs: &'a OutputImage,
    pub acks: &'a [crate::ledger::LedgerAck],
    pub commands: &'a [Command],
}

/// Receives every scan; `changed` says whether its image changed or it received acks or
/// commands (a sink may keep only the time of the others).
pub trait TraceSink: Send {
    fn record(&mut self, entry: TraceEntry<'_>, changed: bool);
}

/// Hands one scan to a trace sink, marked changed when its image differs from the last
/// changed scan's or it took acks or commands (the scan engine and `Lockstep` alike, so a
/// virtual-time trace is cut as a real one).
pub fn record_scan(
    sink: &mut dyn TraceSink,
    last: &mut Option<(InputImage, OutputImage)>,
    entry: TraceEntry<'_>,
) {
    let same = matches!(last, Some((i, o)) if i == entry.inputs && o == entry.outputs);
    let changed = !same || !entry.acks.is_empty() || !entry.commands.is_empty();
    sink.record(entry, changed);
    if changed {
        *last = Some((entry.inputs.clone(), entry.outputs.clone()));
    }
}

/// Asks the kernel to wake this thread as close to its deadline as it can (1 ns timer slack
/// instead of the default 50 us). Best effort: failure leaves the default.
pub fn tighten_timer_slack() {
    #[cfg(target_os = "linux")]
    {
        if let Err(e) = nix::sys::prctl::set_timerslack(1) {
            tracing::debug!("timer slack unchanged: {e}");
        }
    }
}

/// Sleeps until `deadline` (absolute), returning how late it woke.
pub fn sleep_until(deadline: Instant) -> Duration {
    let now = Instant::now();
    if deadline > now {
        std::thread::sleep(deadline - now);
    }
    Instant::now().saturating_duration_since(deadline)
}

/// Lateness statistics of a periodic loop.
#[derive(Debug, Clone)]
pub struct LoopStats {
    /// Wake-up lateness, µs.
    pub lateness_us: Histogram<u64>,
    pub cycles: u64,
    pub overruns: u64,
    /// Longest scan execution, µs.
    pub max_exec_us: u64,
}

impl Default for LoopStats {
    fn default() -> Self {
        LoopStats {
            lateness_us: Histogram::new_with_bounds(1, 60_000_000, 3).expect("histogram bounds"),
            cycles: 0,
            overruns: 0,
            max_exec_us: 0,
        }
    }
}

/// A summary of [`LoopStats`] for reports and JSON.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LoopSummary {
    pub p50_us: u64,
    pub p99_us: u64,
    pub p999_us: u64,
    pub max_us: u64,
    /// Scans run.
    pub cycles: u64,
    /// Periods missed and skipped (not replayed): a scan late by several periods counts
    /// each, so this can exceed `cycles` on a starved machine.
    pub overruns: u64,
}

impl LoopStats {
    pub fn summary(&self) -> LoopSummary {
        let h = &self.lateness_us;
        LoopSummary {
            p50_us: h.value_at_quantile(0.5),
            p99_us: h.value_at_quantile(0.99),
            p999_us: h.value_at_quantile(0.999),
            max_us: h.max(),
            cycles: self.cycles,
            overruns: self.overruns,
        }
    }

    fn record_lateness(&mut self, late: Duration) {
        let us = (late.as_micros() as u64).clamp(1, 60_000_000);
        let _ = self.lateness_us.record(us);
    }
}

/// A periodic loop with absolute deadlines; calls `body` once per cycle until it returns
/// false. Used by the scan engine, the plant thread and the benchmark's bare baseline.
pub fn run_periodic(period: Duration, mut body: impl FnMut() -> bool) -> LoopStats {
    tighten_timer_slack();
    let mut stats = LoopStats::default();
    let start = Instant::now();
    let period_ns = period.as_nanos().max(1) as u64;
    // Deadline k in u64 nanoseconds: a 1 ms loop runs for centuries before it overflows
    // (a `Duration * u32` would wrap after 49 days of service).
    let at = |k: u64| start + Duration::from_nanos(period_ns.saturating_mul(k));
    let mut k: u64 = 1;
    loop {
        let deadline = at(k);
        let late = sleep_until(deadline);
        stats.record_lateness(late);
        stats.cycles += 1;
        let t0 = Instant::now();
        if !body() {
            break;
        }
        let done = Instant::now();
        stats.max_exec_us = stats.max_exec_us.max((done - t0).as_micros() as u64);
        // Next deadline; skip (not replay) the ones already missed.
        k += 1;
        if done > at(k) {
            let elapsed = ((done - start).as_nanos() / u128::from(period_ns)) as u64;
            let missed = (elapsed + 1).saturating_sub(k).max(1);
            stats.overruns += missed;
            k += missed;
        }
    }
    stats
}

/// A snapshot for the daemon and the HMI, published when it changes.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Status {
    pub state: String,
    pub alarms: Vec<crate::events::Alarm>,
    /// New feeds are blocked ([`Command::Inhibit`], the panel's pause).
    pub inhibited: bool,
    /// Baffle position the drive reports, mm above closed; None while the drive is not
    /// answering or not referenced (before and during a reference run, after a restart of
    /// the drive: its counter is then no height of the baffle). Kept current every scan but
    /// not a reason to notify watchers on its own (it changes on every scan of a move).
    pub baffle_mm: Option<f64>,
    pub counters: Counters,
    pub feed_id: Option<u64>,
    /// The feed in progress's estimate so far, g (with `feed_id`): what flowed while, say,
    /// an e-stop holds it open. Kept current but no reason to notify watchers on its own.
    pub feed_estimated_g: Option<f64>,
    /// The baffle may stand open, and what moved it ([`Program::baffle_unconfirmed`]):
    /// a move commanded since it was last read closed and at rest, or a reason the program
    /// has not confirmed it closed. None once it is read closed.
    pub baffle_unconfirmed: Option<&'static str>,
    /// Latched alarms stand and nothing blocks a reset any more (the e-stop released, the
    /// device answering): a reset now clears them ([`Program::reset_ready`]).
    pub reset_ready: bool,
}

/// What the engine talks to besides the image.
pub struct Ports {
    /// HMI and daemon commands (the PLC's command queue).
    pub commands: mpsc::Receiver<Command>,
    /// The ledger; events are forwarded there too.
    pub ledger: Option<LedgerPort>,
    /// Every event, for the log.
    pub events: mpsc::Sender<Event>,
    /// Status snapshots.
    pub status: Option<tokio::sync::watch::Sender<Status>>,
    /// The `--record` trace.
    pub trace: Option<Box<dyn TraceSink>>,
}

impl std::fmt::Debug for Ports {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ports").finish_non_exhaustive()
    }
}

/// One scan with its exchanges: shared by the real-time engine and virtual-time harnesses.
#[derive(Debug, Default)]
pub struct Cycle {
    pub inputs: InputImage,
    pub outputs: OutputImage,
    io: ScanIo,
    last_traced: Option<(InputImage, OutputImage)>,
}

impl Cycle {
    /// Runs one scan: inputs already in `self.inputs`; outputs left in `self.outputs`.
    pub fn run(&mut self, program: &mut Program, tick: Tick, ports: &mut Ports) {
        self.io.commands.extend(ports.commands.try_iter());
        if let Some(l) = &mut ports.ledger {
            l.flush();
            self.io.acks.extend(l.poll());
        }
        let traced_in = ports
            .trace
            .as_ref()
            .map(|_| (self.io.acks.clone(), self.io.commands.clone()));
        program.scan(tick, &self.inputs, &mut self.outputs, &mut self.io);
        for req in self.io.requests.drain(..) {
            match &mut ports.ledger {
                Some(l) => l.submit(req),
                None => {
                    // No ledger configured: acknowledge intents at once (tests only).
                    if let LedgerRequest::Intent(i) = &req {
                        self.io
                            .acks
                            .push(crate::ledger::LedgerAck::IntentDurable { feed_id: i.feed_id });
                    }
                }
            }
        }
        for ev in self.io.events.drain(..) {
            if let Some(l) = &mut ports.ledger {
                l.submit(LedgerRequest::Event(ev.clone()));
            }
            let _ = ports.events.send(ev);
        }
        if let Some(tx) = &ports.status {
            let snapshot = Status {
                state: program.state().name().to_string(),
                alarms: program.alarms().iter().copied().collect(),
                inhibited: program.inhibited(),
                baffle_mm: (self.inputs.links.servo && self.inputs.servo.homed)
                    .then(|| program.position_mm(&self.inputs)),
                counters: program.counters().clone(),
                feed_id: program.current_feed().map(|f| f.intent.feed_id),
                feed_estimated_g: program.current_feed().map(|f| f.estimated_g),
                baffle_unconfirmed: program.baffle_unconfirmed(),
                reset_ready: program.reset_ready(),
            };
            tx.send_if_modified(|s| {
                // Scan counts change every cycle; publish on anything else.
                let changed = s.state != snapshot.state
                    || s.alarms != snapshot.alarms
                    || s.inhibited != snapshot.inhibited
                    || s.feed_id != snapshot.feed_id
                    || s.baffle_unconfirmed != snapshot.baffle_unconfirmed
                    || s.reset_ready != snapshot.reset_ready
                    || s.counters.feeds_started != snapshot.counters.feeds_started
                    || s.counters.feeds_completed != snapshot.counters.feeds_completed;
                *s = snapshot;
                changed
            });
        }
        if let (Some(sink), Some((acks, commands))) = (ports.trace.as_mut(), traced_in) {
            record_scan(
                sink.as_mut(),
                &mut self.last_traced,
                TraceEntry {
                    tick,
                    inputs: &self.inputs,
                    outputs: &self.outputs,
                    acks: &acks,
                    commands: &commands,
                },
            );
        }
    }
}

/// The engine's result when its thread ends.
#[derive(Debug)]
pub struct ScanReport {
    pub stats: LoopStats,
    pub program: Program,
}

/// Handle on a running scan thread.
#[derive(Debug)]
pub struct ScanHandle {
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<ScanReport>,
}

impl ScanHandle {
    /// Asks the thread to stop at once (after the current scan), whatever the program's
    /// state. Prefer sending `Command::Shutdown` and waiting for the program to be off.
    pub fn stop_now(&self) {
        self.stop.store(true, Ordering::SeqCst);
    }

    /// True once the thread has finished.
    pub fn is_finished(&self) -> bool {
        self.thread.is_finished()
    }

    /// Waits for the thread and returns its report.
    pub fn join(self) -> std::thread::Result<ScanReport> {
        self.thread.join()
    }
}

/// Starts the scan thread. It ends when the program is off after a shutdown, or on
/// [`ScanHandle::stop_now`].
pub fn spawn(
    mut program: Program,
    mut exchange: Box<dyn Exchange>,
    mut ports: Ports,
    clock: Box<dyn Clock>,
    period: Duration,
) -> std::io::Result<ScanHandle> {
    let stop = Arc::new(AtomicBool::new(false));
    let stop_t = stop.clone();
    let thread = std::thread::Builder::new()
        .name("plc-scan".into())
        .spawn(move || {
            let mut cycle = Cycle::default();
            let stats = run_periodic(period, || {
                exchange.read_inputs(&mut cycle.inputs);
                cycle.run(&mut program, clock.now(), &mut ports);
                exchange.write_outputs(&cycle.outputs);
                !(stop_t.load(Ordering::SeqCst) || program.is_off())
            });
            ScanReport { stats, program }
        })?;
    Ok(ScanHandle { stop, thread })
}

#[cfg(test)]
mod tests {
    /// The scan thread panics with the drive enabled and a move commanded: the I/O side
    /// then sees every output off (and the same drive command, so nothing new moves); an
    /// exchange dropped in an orderly way leaves the last outputs as they were (the
    /// program's own final image).
    #[test]
    fn a_scan_that_panics_leaves_the_outputs_off() {
        use super::Exchange;
        use crate::image::{DigitalOutput as DQ, OutputImage, ServoCommandKind};
        let mut out = OutputImage::default();
        out.set(DQ::ServoEnable, true);
        out.set(DQ::FeedingLamp, true);
        out.servo.seq = 7;
        out.servo.kind = ServoCommandKind::MoveAbs {
            target_pulses: 2800,
            speed_pps: 20_000,
            accel_pps2: 400_000,
        };
        let (mut ex, _itx, orx) = super::WatchExchange::pair();
        ex.write_outputs(&out);
        let scan = std::thread::spawn(move || {
            let _ex = ex;
            panic!("injected scan failure");
        });
        assert!(scan.join().is_err());
        let last = orx.borrow().clone();
        assert_eq!(last.dq, OutputImage::default().dq, "{last:?}");
        assert_eq!(last.servo, out.servo);
        // An orderly end keeps the final image.
        let (mut ex, _itx, orx) = super::WatchExchange::pair();
        ex.write_outputs(&out);
        drop(ex);
        assert_eq!(*orx.borrow(), out);
    }

    #[test]
    fn an_image_whose_sender_is_gone_reads_its_links_down() {
        use super::Exchange;
        let (mut ex, itx, _orx) = super::WatchExchange::pair();
        itx.send_modify(|i| {
            i.links.dio = true;
            i.links.servo = true;
            i.links.reader = true;
        });
        let mut img = crate::image::InputImage::default();
        ex.read_inputs(&mut img);
        assert!(img.links.dio && img.links.servo && img.links.reader);
        drop(itx);
        ex.read_inputs(&mut img);
        assert_eq!(img.links, crate::image::LinkStatus::default());
    }

    use super::*;

    #[test]
    fn periodic_loop_skips_missed_deadlines_instead_of_bursting() {
        let mut n = 0;
        let t0 = Instant::now();
        let stats = run_periodic(Duration::from_millis(1), || {
            n += 1;
            if n == 3 {
                // One slow cycle: 10 ms of work.
                std::thread::sleep(Duration::from_millis(10));
            }
            n < 20
        });
        let elapsed = t0.elapsed();
        assert_eq!(stats.cycles, 20);
        assert!(stats.overruns >= 9, "{}", stats.overruns);
        // No burst: 20 cycles including a 10 ms stall take at least 10 + 17 ms.
        assert!(elapsed >= Duration::from_millis(27), "{elapsed:?}");
    }
}
