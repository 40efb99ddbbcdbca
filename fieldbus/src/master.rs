//! The bus masters: one task per line, scheduling the requests of the devices on it by
//! priority (servo commands, servo feedback, digital I/O, RFID poll), mapping answers into
//! the input image and outputs onto the devices, and supervising each device's link (lost
//! after repeated failed polls, timeouts and exception answers alike, or after as many
//! unanswered write attempts, retried with exponential back-off, one attempt per probe). A
//! refused write is retried with a back-off of its own, after the polls, and a failed write
//! is logged with its unit and request; the drive's command sequence continues from what
//! the drive holds at every (re)connect; at a stop the job in flight is finished and the
//! final outputs are written once, within a bounded time.

use crate::client::{LineClient, Op, Reply};
use crate::config::{BusConfig, IoMap, LineConfig};
use crate::error::{BusError, TransactionError};
use crate::regmap::{self, RegisterKind, SERVO_COMMAND_SEQ_OFFSET, SERVO_FEEDBACK_FIELDS};
use crate::stats::BusStats;
use crate::tag;
use plc::image::{
    DigitalOutput, InputImage, OutputImage, ServoCommand, ServoCommandKind, TagInput,
};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::watch;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

/// Runs the bus masters until `shutdown` is cancelled (or the output image's sender is
/// dropped), then writes the last outputs once (drive enable, coils) before returning. Only
/// an invalid configuration is an error: an absent port or device is reported through
/// `links.*` and retried.
pub async fn run_io(
    cfg: &BusConfig,
    io_map: &IoMap,
    inputs: watch::Sender<InputImage>,
    outputs: watch::Receiver<OutputImage>,
    shutdown: CancellationToken,
) -> Result<(), BusError> {
    run_io_with_stats(cfg, io_map, inputs, outputs, shutdown, BusStats::new()).await
}

/// [`run_io`] reporting into a caller-held statistics handle.
pub async fn run_io_with_stats(
    cfg: &BusConfig,
    io_map: &IoMap,
    inputs: watch::Sender<InputImage>,
    outputs: watch::Receiver<OutputImage>,
    shutdown: CancellationToken,
    stats: BusStats,
) -> Result<(), BusError> {
    let mut cfg = cfg.clone();
    cfg.io_map = io_map.clone();
    let problems = cfg.validate();
    if !problems.is_empty() {
        return Err(BusError::Config(problems));
    }
    let cfg = Arc::new(cfg);
    let inputs = Arc::new(inputs);
    let mut set = tokio::task::JoinSet::new();
    for line in cfg.lines.clone() {
        let task = LineTask::new(
            line.clone(),
            cfg.clone(),
            inputs.clone(),
            outputs.clone(),
            stats.clone(),
        );
        let sd = shutdown.clone();
        set.spawn(async move { (line.name.clone(), task.run(sd).await) });
    }
    let mut result = Ok(());
    while let Some(j) = set.join_next().await {
        match j {
            Ok((_, Ok(()))) => {}
            Ok((_, Err(e))) => {
                shutdown.cancel();
                result = Err(e);
            }
            Err(e) => {
                shutdown.cancel();
                result = Err(BusError::Task {
                    line: "?".into(),
                    message: e.to_string(),
                });
            }
        }
    }
    result
}

/// Which device a job belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Dev {
    Reader,
    Servo,
    Dio,
    Scale,
}

impl Dev {
    fn name(self) -> &'static str {
        match self {
            Dev::Reader => "reader",
            Dev::Servo => "servo",
            Dev::Dio => "dio",
            Dev::Scale => "scale",
        }
    }

    /// This device's value in a per-device part of the image (its link, its held age).
    fn of<T>(self, d: &mut plc::image::PerDevice<T>) -> &mut T {
        match self {
            Dev::Reader => &mut d.reader,
            Dev::Servo => &mut d.servo,
            Dev::Dio => &mut d.dio,
            Dev::Scale => &mut d.scale,
        }
    }
}

/// Jobs in priority order (the derive order is the priority; a write being retried after
/// it failed goes after every other job, see [`LineTask::pick`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Job {
    /// Reads the drive's feedback and its command_seq register, at first contact and after
    /// a lost link, before any command is written (see [`LineTask::servo_sync`]); in the
    /// servo's poll slot, so a sync that fails does not take the line from the other devices.
    ServoSync,
    ServoEnable,
    ServoCommand,
    ServoFeedback,
    DioWrite,
    DioRead,
    ScalePoll,
    ReaderPoll,
}

impl Job {
    const ALL: [Job; 8] = [
        Job::ServoSync,
        Job::ServoEnable,
        Job::ServoCommand,
        Job::ServoFeedback,
        Job::DioWrite,
        Job::DioRead,
        Job::ScalePoll,
        Job::ReaderPoll,
    ];
}

/// Link supervision of one device.
#[derive(Debug)]
struct Link {
    /// The device stopped answering; `links.*` reads false until a read succeeds again.
    lost: bool,
    /// Consecutive failed transactions (a read that got no data, answered with exceptions
    /// or not at all, or a write that got no answer).
    failures: u32,
    /// The device's writes, per write function (see [`WriteHealth::slot`]).
    writes: [WriteHealth; 3],
    /// The last read that brought data (or when supervision started): a failure after the
    /// line's loss window without one takes the link down at once (see
    /// [`LineTask::on_failure`]).
    last_read: Instant,
    backoff: Duration,
    retry_at: Instant,
    next_poll: Instant,
    period: Duration,
}

/// How one kind of write to a device (one write function: the drive's enable, its command
/// block, the coils) has been going.
#[derive(Debug, Default, Clone, Copy)]
struct WriteHealth {
    /// Attempts in a row that got no answer (timed out, garbled, or the transport failed),
    /// whatever the reads between them brought: cleared only by a write of this kind the
    /// device answered (done or refused). A device that answers its polls and drops these
    /// writes (a broken output section, a gateway that drops function 15) is lost when this
    /// reaches [`LineTask::write_loss_attempts`], and comes back only once such a write gets
    /// through; until then its reads keep its link down.
    unanswered: u32,
    /// The last write of this kind failed (unanswered or refused): the next that gets
    /// through is logged, as the first failure was.
    failing: bool,
}

impl WriteHealth {
    /// The slot of `op`'s write function in [`Link::writes`] (None: a read).
    fn slot(op: &Op) -> Option<usize> {
        match op {
            Op::WriteRegister(..) => Some(0),
            Op::WriteRegisters(..) => Some(1),
            Op::WriteCoils(..) => Some(2),
            _ => None,
        }
    }
}

impl Link {
    /// The most attempts in a row any kind of write to the device went unanswered.
    fn unanswered_writes(&self) -> u32 {
        self.writes.iter().map(|w| w.unanswered).max().unwrap_or(0)
    }

    fn new(period_ms: u64) -> Self {
        let now = Instant::now();
        Link {
            lost: false,
            failures: 0,
            writes: Default::default(),
            last_read: now,
            backoff: Duration::ZERO,
            retry_at: now,
            next_poll: now,
            period: Duration::from_millis(period_ms),
        }
    }
    /// When the device may next be addressed: any time, or at its retry when lost.
    fn ready_at(&self) -> Option<Instant> {
        self.lost.then_some(self.retry_at)
    }
    /// A lost device's next try: the back-off doubled (up to `max`) from `now`.
    fn back_off(&mut self, now: Instant, max: Duration) {
        self.backoff = (self.backoff * 2).min(max);
        self.retry_at = now + self.backoff;
    }
    /// When this device next wants the line for a poll.
    fn wake(&self) -> Instant {
        if self.lost {
            self.retry_at.max(self.next_poll)
        } else {
            self.next_poll
        }
    }
}

/// How many of its device's poll periods a refused write waits at most before its next try.
const WRITE_RETRY_POLLS: u32 = 4;
/// The longest wait between two tries of a refused write, whatever the poll period.
///
/// A refused write is a command, an enable or the coils the program is waiting for: the
/// PLC gives a command `servo.move_timeout_ms` (1000 ms by default) to be acknowledged and
/// reads a link as lost after `safety.comm_loss_ms` (200 ms), so a device that was busy for
/// a moment must get the write well inside those, not after a link back-off of seconds
/// (`link.backoff_max_ms`, 2 s by default, is for devices that do not answer at all). The
/// back-off only has to keep a refusing device from being hammered: at most 4 polls (40 ms
/// at the default 10 ms) or 100 ms, so the drive is asked at most once per 4 of its polls
/// and the command is late by at most that much after the drive is ready. It never starves
/// the polls whatever its length: a retried write goes after every due poll (`pick`).
const WRITE_RETRY_MAX: Duration = Duration::from_millis(100);

/// A write that failed: the same value is written again only after a back-off (one poll
/// period, doubling with each further failure up to `max`, see [`WRITE_RETRY_MAX`]); a
/// different value goes out at once.
#[derive(Debug, Clone, PartialEq)]
struct WriteRetry<T> {
    value: T,
    at: Instant,
    backoff: Duration,
}

impl<T: PartialEq> WriteRetry<T> {
    fn after_failure(
        prev: Option<&WriteRetry<T>>,
        value: T,
        now: Instant,
        period: Duration,
        max: Duration,
    ) -> Self {
        let backoff = match prev {
            Some(r) if r.value == value => r.backoff * 2,
            _ => period,
        }
        .min(max);
        WriteRetry {
            value,
            at: now + backoff,
            backoff,
        }
    }

    /// When `value` may be written again (None: it is not being held back).
    fn hold(r: &Option<WriteRetry<T>>, value: &T) -> Option<Instant> {
        r.as_ref().filter(|r| r.value == *value).map(|r| r.at)
    }
}

/// Consecutive syncs whose read of the drive's command_seq got no answer (timeouts, not an
/// exception) after which the sync continues from the drive's acked_seq alone, as for a
/// drive that refuses that read: a drive that never answers it is then still commanded
/// instead of being synced (and lost) again and again.
const SYNC_READ_TRIES: u32 = 3;

/// When an output write is due that may go at `t`: then, if what it writes differs from what
/// the device holds (`unchanged` false); else at its refresh, `refresh_ms` after the last
/// write that got through (`written_at`), or `t` if that is later.
fn refreshed(t: Instant, unchanged: bool, written_at: Instant, refresh_ms: u64) -> Instant {
    if unchanged {
        t.max(written_at + Duration::from_millis(refresh_ms))
    } else {
        t
    }
}

/// `t`, or `u` if that is later.
fn later(t: Instant, u: Option<Instant>) -> Instant {
    u.map_or(t, |u| t.max(u))
}

struct LineTask {
    cfg: Arc<BusConfig>,
    inputs: Arc<watch::Sender<InputImage>>,
    outputs: watch::Receiver<OutputImage>,
    stats: BusStats,
    client: LineClient,
    line: String,
    reader: Option<Link>,
    servo: Option<Link>,
    dio: Option<Link>,
    scale: Option<Link>,
    /// When the task started: "due at once" for [`LineTask::due`].
    epoch: Instant,
    /// How long the job in flight and the final writes may take once shut down.
    flush_budget: Duration,
    /// How long a device's own loss rule takes when it has the line to itself:
    /// `link.lost_after_failures` failed transactions of `timeout_ms × (retries + 1)` each.
    /// A device that fails after going this long without data is lost at its first failure
    /// (see [`LineTask::on_failure`]).
    loss_window: Duration,
    /// How many write attempts in a row may go unanswered before the device is lost: as
    /// many as the loss rule of its reads takes (`link.lost_after_failures` transactions of
    /// `retries + 1` attempts each). The first try of a write is a transaction with the
    /// line's retries; once one failed, each retry is a single attempt (as a lost device's
    /// probes are), so a device that drops writes holds the line for one timeout at a time
    /// and its inputs (the emergency stop) are still read between the tries.
    write_loss_attempts: u32,
    // Servo state. The program numbers its commands from 1 in every run, and a drive
    // executes a command only when its command_seq register changes: the master writes its
    // own sequence, continued from what the drive holds, so that the first command after
    // a (re)connect always differs from the drive's last and a leftover acknowledgement is
    // never taken for a new command.
    /// The drive's sequence registers have been read since the last (re)connect.
    servo_synced: bool,
    /// The last drive-side seq used (or, after a sync, the drive's command_seq).
    drive_seq: u16,
    /// The drive's command_seq and acked_seq as read at the sync (or, without command_seq,
    /// the acked_seq and the number after it): the next drive-side seq differs from both
    /// (cleared once a command is written).
    drive_seen: [Option<u16>; 2],
    /// Consecutive syncs whose command_seq read went unanswered (see [`SYNC_READ_TRIES`]).
    sync_failures: u32,
    /// The program's command being written and its drive-side seq, kept across retries
    /// of the write so that a repeated write is never executed twice.
    pending_cmd: Option<(u32, u16)>,
    /// The last command written: the program's seq and the drive-side one.
    written_cmd: Option<(u32, u16)>,
    enable_written: Option<bool>,
    /// When the enable was last written and answered: an unchanged enable is written again
    /// every `servo.enable_refresh_ms`, as the coils are.
    enable_written_at: Instant,
    enable_retry: Option<WriteRetry<bool>>,
    command_retry: Option<WriteRetry<u32>>,
    acked_seq: u32,
    // I/O module state.
    coils_written: Option<Vec<bool>>,
    coils_written_at: Instant,
    coils_retry: Option<WriteRetry<Vec<bool>>>,
    // Reader state.
    reader_baseline: Option<([u16; 4], Option<u16>)>,
    tag_seq: u32,
}

impl LineTask {
    fn new(
        line: LineConfig,
        cfg: Arc<BusConfig>,
        inputs: Arc<watch::Sender<InputImage>>,
        outputs: watch::Receiver<OutputImage>,
        stats: BusStats,
    ) -> Self {
        let on = |l: &str| l == line.name;
        let now = Instant::now();
        // The job in flight and three writes, each with its retries and a late guard;
        // bounded so that a dead line cannot hold the exit.
        let guard = if line.late_guard_ms > 0 {
            line.late_guard_ms
        } else {
            line.timeout_ms
        };
        let per_job = line
            .timeout_ms
            .saturating_mul(u64::from(line.retries) + 1)
            .saturating_add(guard);
        let flush_budget = Duration::from_millis(per_job.saturating_mul(4))
            .clamp(Duration::from_millis(500), Duration::from_secs(5));
        let loss_window = Duration::from_millis(
            line.timeout_ms
                .saturating_mul(u64::from(line.retries) + 1)
                .saturating_mul(u64::from(cfg.link.lost_after_failures)),
        );
        let write_loss_attempts = cfg
            .link
            .lost_after_failures
            .saturating_mul(line.retries.saturating_add(1))
            .max(1);
        LineTask {
            client: LineClient::new(&line, stats.clone()),
            line: line.name.clone(),
            reader: on(&cfg.reader.line).then(|| Link::new(cfg.reader.poll_period_ms)),
            servo: on(&cfg.servo.line).then(|| Link::new(cfg.servo.poll_period_ms)),
            dio: on(&cfg.dio.line).then(|| Link::new(cfg.dio.poll_period_ms)),
            scale: cfg
                .scale
                .as_ref()
                .filter(|s| on(&s.line))
                .map(|s| Link::new(s.poll_period_ms)),
            cfg,
            inputs,
            outputs,
            stats,
            epoch: now,
            flush_budget,
            loss_window,
            write_loss_attempts,
            servo_synced: false,
            drive_seq: 0,
            drive_seen: [None; 2],
            sync_failures: 0,
            pending_cmd: None,
            written_cmd: None,
            enable_written: None,
            enable_written_at: now,
            enable_retry: None,
            command_retry: None,
            acked_seq: 0,
            coils_written: None,
            coils_written_at: now,
            coils_retry: None,
            reader_baseline: None,
            tag_seq: 0,
        }
    }

    /// The Modbus unit (slave id) of `d`.
    fn unit(&self, d: Dev) -> u8 {
        match d {
            Dev::Reader => self.cfg.reader.unit,
            Dev::Servo => self.cfg.servo.unit,
            Dev::Dio => self.cfg.dio.unit,
            Dev::Scale => self.cfg.scale.as_ref().map_or(0, |s| s.unit),
        }
    }

    fn link(&self, d: Dev) -> Option<&Link> {
        match d {
            Dev::Reader => self.reader.as_ref(),
            Dev::Servo => self.servo.as_ref(),
            Dev::Dio => self.dio.as_ref(),
            Dev::Scale => self.scale.as_ref(),
        }
    }

    fn link_mut(&mut self, d: Dev) -> Option<&mut Link> {
        match d {
            Dev::Reader => self.reader.as_mut(),
            Dev::Servo => self.servo.as_mut(),
            Dev::Dio => self.dio.as_mut(),
            Dev::Scale => self.scale.as_mut(),
        }
    }

    fn period(&self, d: Dev) -> Duration {
        self.link(d).map_or(Duration::from_millis(10), |l| l.period)
    }

    /// The next poll of `d` is due at `t`.
    fn poll_at(&mut self, d: Dev, t: Instant) {
        if let Some(l) = self.link_mut(d) {
            l.next_poll = t;
        }
    }

    /// The longest back-off of a refused write to `d` (see [`WRITE_RETRY_MAX`]).
    fn write_retry_max(&self, d: Dev) -> Duration {
        (self.period(d) * WRITE_RETRY_POLLS).min(WRITE_RETRY_MAX)
    }

    fn desired_coils(&self, out: &OutputImage) -> Vec<bool> {
        let n = self
            .cfg
            .io_map
            .outputs
            .values()
            .map(|&c| c + 1)
            .max()
            .unwrap_or(0);
        let mut v = vec![false; usize::from(n)];
        for (&s, &c) in &self.cfg.io_map.outputs {
            if let Some(b) = v.get_mut(usize::from(c)) {
                *b = out.get(s);
            }
        }
        v
    }

    /// When `job` is next due (`None`: not wanted). `pick` runs what is due by priority and
    /// the loop sleeps until the earliest due time, so the two cannot disagree: whenever
    /// nothing is picked, every due time lies in the future.
    fn due(&self, job: Job, out: &OutputImage) -> Option<Instant> {
        let ready = |l: &Option<Link>| l.as_ref().map(|l| later(self.epoch, l.ready_at()));
        match job {
            Job::ServoSync => {
                // Paced like the feedback poll it stands in for: a sync that failed is tried
                // again at the servo's next poll (or retry, when lost), not at once.
                let l = self.servo.as_ref()?;
                (!self.servo_synced).then(|| later(self.epoch, Some(l.wake())))
            }
            Job::ServoEnable => {
                let t = ready(&self.servo)?;
                let v = out.get(DigitalOutput::ServoEnable);
                if !self.cfg.servo.enable_from_output {
                    return None;
                }
                // Unchanged, written again every enable_refresh_ms (a drive that dropped its
                // enable by itself, a restart of its logic that the loss rule did not see,
                // gets it back).
                let t = refreshed(
                    t,
                    self.is_refresh(Job::ServoEnable, out),
                    self.enable_written_at,
                    self.cfg.servo.enable_refresh_ms,
                );
                Some(later(t, WriteRetry::hold(&self.enable_retry, &v)))
            }
            Job::ServoCommand => {
                let t = ready(&self.servo)?;
                let seq = out.servo.seq;
                if !self.servo_synced
                    || out.servo.kind == ServoCommandKind::None
                    || self.written_cmd.map(|w| w.0) == Some(seq)
                {
                    return None;
                }
                Some(later(t, WriteRetry::hold(&self.command_retry, &seq)))
            }
            Job::ServoFeedback => self.servo.as_ref().map(Link::wake),
            Job::DioWrite => {
                let t = ready(&self.dio)?;
                if self.cfg.io_map.outputs.is_empty() {
                    return None;
                }
                let coils = self.desired_coils(out);
                // Unchanged, rewritten every coil_refresh_ms.
                let t = refreshed(
                    t,
                    self.is_refresh(Job::DioWrite, out),
                    self.coils_written_at,
                    self.cfg.dio.coil_refresh_ms,
                );
                Some(later(t, WriteRetry::hold(&self.coils_retry, &coils)))
            }
            Job::DioRead => {
                let l = self.dio.as_ref()?;
                (!self.cfg.io_map.inputs.is_empty()).then(|| l.wake())
            }
            Job::ScalePoll => self.scale.as_ref().map(Link::wake),
            Job::ReaderPoll => self.reader.as_ref().map(Link::wake),
        }
    }

    /// A write whose last attempt at the same value failed.
    fn is_retry(&self, job: Job, out: &OutputImage) -> bool {
        match job {
            Job::ServoEnable => {
                WriteRetry::hold(&self.enable_retry, &out.get(DigitalOutput::ServoEnable)).is_some()
            }
            Job::ServoCommand => WriteRetry::hold(&self.command_retry, &out.servo.seq).is_some(),
            Job::DioWrite => {
                WriteRetry::hold(&self.coils_retry, &self.desired_coils(out)).is_some()
            }
            _ => false,
        }
    }

    /// A write of what the device already holds (the drive's enable, the coils): a refresh,
    /// which carries nothing new.
    fn is_refresh(&self, job: Job, out: &OutputImage) -> bool {
        match job {
            Job::ServoEnable => self.enable_written == Some(out.get(DigitalOutput::ServoEnable)),
            Job::DioWrite => self.coils_written.as_ref() == Some(&self.desired_coils(out)),
            _ => false,
        }
    }

    /// A refresh ([`LineTask::is_refresh`]) of a device whose last transaction failed: it
    /// goes after the other devices' due jobs, as its failing reads do. Ahead of the I/O
    /// module's poll by its priority, the enable's refresh to a silent drive held a serial
    /// line for its retries and late guards (600 ms), and a silent line's module read up for
    /// 1.72 s, past its 1.3 s loss rule (`lost_answers.rs`). A write of a new value keeps its
    /// place.
    fn is_failing_refresh(&self, job: Job, out: &OutputImage) -> bool {
        let dev = match job {
            Job::ServoEnable => Dev::Servo,
            Job::DioWrite => Dev::Dio,
            _ => return false,
        };
        self.is_refresh(job, out) && self.link(dev).is_some_and(|l| l.failures > 0)
    }

    /// A read of a device whose last transaction failed: it goes after the other devices'
    /// due jobs, so a device that stopped answering (each failed read holding the line for
    /// its retries) does not keep the line for its own loss rule while the I/O module's
    /// inputs (the emergency stop) go unread.
    fn is_failing_read(&self, job: Job) -> bool {
        let dev = match job {
            Job::ServoSync | Job::ServoFeedback => Dev::Servo,
            Job::DioRead => Dev::Dio,
            Job::ScalePoll => Dev::Scale,
            Job::ReaderPoll => Dev::Reader,
            Job::ServoEnable | Job::ServoCommand | Job::DioWrite => return false,
        };
        self.link(dev).is_some_and(|l| l.failures > 0)
    }

    /// The job to run now: the first due in priority order, except that a write being
    /// retried after a failure goes after every due poll, so a device that keeps refusing a
    /// write cannot keep the I/O module's inputs (the emergency stop) from being read, and
    /// a read or a refresh of a device that just failed goes after the others' (see
    /// [`LineTask::is_failing_read`], [`LineTask::is_failing_refresh`]).
    ///
    /// On a line too slow for its polls (each transaction longer than the poll periods: a
    /// drive polled every 10 ms at 9600 baud), the first due in priority order would be the
    /// drive's feedback every time, and the I/O module (the emergency stop) and the reader
    /// would never be read: a poll a whole period late is starved, and the starved polls go
    /// in the order they fell due (taking turns), after the drive's commands and before
    /// everything else.
    fn pick(&self, now: Instant, out: &OutputImage) -> Option<Job> {
        Job::ALL
            .into_iter()
            .filter_map(|j| Some((j, self.due(j, out).filter(|&t| t <= now)?)))
            .min_by_key(|&(j, due)| {
                let deferred = self.is_retry(j, out)
                    || self.is_failing_read(j)
                    || self.is_failing_refresh(j, out);
                let starved = self
                    .poll_device(j)
                    .is_some_and(|d| now.saturating_duration_since(due) >= self.period(d));
                let class = match j {
                    Job::ServoSync | Job::ServoEnable | Job::ServoCommand => 0,
                    _ if starved => 1,
                    _ => 2,
                };
                (
                    deferred,
                    class,
                    if class == 1 { Some(due) } else { None },
                    j,
                )
            })
            .map(|(j, _)| j)
    }

    /// The device a poll job reads; None for the writes and the drive's sync.
    fn poll_device(&self, job: Job) -> Option<Dev> {
        match job {
            Job::ServoFeedback => Some(Dev::Servo),
            Job::DioRead => Some(Dev::Dio),
            Job::ScalePoll => Some(Dev::Scale),
            Job::ReaderPoll => Some(Dev::Reader),
            Job::ServoSync | Job::ServoEnable | Job::ServoCommand | Job::DioWrite => None,
        }
    }

    /// When to look again: the earliest due time (in the future whenever `pick(now, out)`
    /// found nothing), at the latest in a second.
    fn next_wake(&self, now: Instant, out: &OutputImage) -> Instant {
        Job::ALL
            .into_iter()
            .filter_map(|j| self.due(j, out))
            .fold(now + Duration::from_secs(1), Instant::min)
    }

    async fn run(mut self, shutdown: CancellationToken) -> Result<(), BusError> {
        let budget = self.flush_budget;
        let line = self.line.clone();
        let stopped_at: Option<Instant> = loop {
            if shutdown.is_cancelled() {
                break Some(Instant::now());
            }
            let out = self.outputs.borrow_and_update().clone();
            let now = Instant::now();
            self.expire_stale(now);
            match self.pick(now, &out) {
                Some(job) => {
                    let exec = self.execute(job, &out);
                    tokio::pin!(exec);
                    let cancelled = tokio::select! {
                        () = &mut exec => None,
                        () = shutdown.cancelled() => {
                            // The job in flight is finished (its answer may be on its way;
                            // it may be the write of the final outputs), within the budget.
                            let at = Instant::now();
                            if tokio::time::timeout_at(at + budget, &mut exec).await.is_err() {
                                tracing::warn!(%line, ?job, "job in flight abandoned at shutdown");
                            }
                            Some(at)
                        }
                    };
                    if cancelled.is_some() {
                        break cancelled;
                    }
                }
                None => {
                    let wake = self.next_wake(now, &out);
                    tokio::select! {
                        () = shutdown.cancelled() => break Some(Instant::now()),
                        () = tokio::time::sleep_until(wake) => {}
                        r = self.outputs.changed() => if r.is_err() {
                            // The scan is gone: its last outputs are final.
                            break None;
                        },
                    }
                }
            }
        };
        let deadline = stopped_at.unwrap_or_else(Instant::now) + budget;
        if tokio::time::timeout_at(deadline, self.flush())
            .await
            .is_err()
        {
            tracing::warn!(line = %self.line, "final outputs not confirmed written within {budget:?}");
        }
        Ok(())
    }

    /// Writes the final outputs once before the task ends: the drive's enable, the coils,
    /// and a command not yet written (a lost device gets one attempt each).
    async fn flush(&mut self) {
        let out = self.outputs.borrow().clone();
        if self.servo.is_some() && self.cfg.servo.enable_from_output {
            self.execute(Job::ServoEnable, &out).await;
        }
        if self.dio.is_some() && !self.cfg.io_map.outputs.is_empty() {
            self.execute(Job::DioWrite, &out).await;
        }
        if self.due(Job::ServoCommand, &out).is_some() {
            self.execute(Job::ServoCommand, &out).await;
        }
        tracing::debug!(line = %self.line, "final outputs written");
    }

    async fn transact(&mut self, dev: Dev, unit: u8, op: Op) -> Result<Reply, TransactionError> {
        let attempts = self.attempts(dev, &op);
        let r = self.send(dev, unit, &op).await;
        self.settle(dev, &op, &r);
        if let Some(slot) = WriteHealth::slot(&op) {
            self.settle_write(dev, unit, &op, slot, &r, attempts);
        }
        r
    }

    /// How many attempts a request to `dev` gets: one for a lost device (a probe, so it does
    /// not hold the line) and for a write after an unanswered one of its kind (see
    /// [`LineTask::write_loss_attempts`]); else the line's retries.
    fn attempts(&self, dev: Dev, op: &Op) -> u32 {
        let single = self.link(dev).is_some_and(|l| {
            l.lost || WriteHealth::slot(op).is_some_and(|k| l.writes[k].unanswered > 0)
        });
        if single {
            1
        } else {
            self.client.retries().saturating_add(1)
        }
    }

    /// One request to `dev`, without accounting it to the link (see [`LineTask::settle`]).
    async fn send(&mut self, dev: Dev, unit: u8, op: &Op) -> Result<Reply, TransactionError> {
        if self.attempts(dev, op) == 1 {
            self.client.attempt(dev.name(), unit, op).await
        } else {
            self.client.transact(dev.name(), unit, op).await
        }
    }

    /// Accounts the outcome of a write to `dev` (its kind's `slot` in [`Link::writes`])
    /// that took `attempts` attempts: its unanswered attempts, and a warning when writes of
    /// its kind start failing (the first failure of a run, refused or unanswered, with the
    /// unit, the request and the error) and an info when they get through again.
    fn settle_write(
        &mut self,
        dev: Dev,
        unit: u8,
        op: &Op,
        slot: usize,
        r: &Result<Reply, TransactionError>,
        attempts: u32,
    ) {
        let (limit, line) = (self.write_loss_attempts, self.line.clone());
        let now = Instant::now();
        let Some(l) = self.link_mut(dev) else {
            return;
        };
        let w = &mut l.writes[slot];
        let was_failing = std::mem::replace(&mut w.failing, r.is_err());
        match r {
            Ok(_) | Err(TransactionError::Exception(_)) => w.unanswered = 0,
            Err(_) => w.unanswered = w.unanswered.saturating_add(attempts),
        }
        let unanswered = w.unanswered;
        if r.is_ok() && l.lost {
            // Its reads may have kept answering: the next one may bring the link back now.
            l.retry_at = now;
        }
        let lost = l.lost;
        match r {
            Err(e) if !was_failing => tracing::warn!(
                device = dev.name(),
                unit,
                %line,
                "{op} failed: {e}"
            ),
            Ok(_) if was_failing => {
                tracing::info!(device = dev.name(), unit, %line, "{op} went through again");
            }
            _ => {}
        }
        if !lost && unanswered >= limit {
            let why = format!(
                "{unanswered} write attempts in a row unanswered (the last: {op}), while its \
                 reads may still be answered"
            );
            self.lose(dev, now, &why);
        }
    }

    /// Accounts the outcome of a request to `dev` to its link supervision.
    fn settle(&mut self, dev: Dev, op: &Op, r: &Result<Reply, TransactionError>) {
        let now = Instant::now();
        match r {
            // Only a read brings fresh data: it alone clears the failure count and brings a
            // lost link back.
            Ok(_) if op.is_read() => self.on_read_ok(dev),
            Ok(_) => {}
            // A refused write: the device is there and answering, not a link loss (the
            // caller paces its retries).
            Err(TransactionError::Exception(_)) if !op.is_read() => {}
            // A read answered only with exceptions (after the retries) delivered no data:
            // a failed poll like a timeout (a gateway answers 0x0B for an unplugged device).
            Err(e) => self.on_failure(dev, now, &format!("{op}: {e}")),
        }
    }

    /// Whether `dev`'s link is up (what a read that brought data publishes in `links.*`).
    fn up(&self, dev: Dev) -> bool {
        self.link(dev).is_some_and(|l| !l.lost)
    }

    fn set_link(&self, dev: Dev, up: bool) {
        self.inputs.send_modify(|img| *dev.of(&mut img.links) = up);
    }

    /// Publishes how old `dev`'s data in the image was when a transaction after it failed,
    /// or (`None`) that a read brought fresh data ([`plc::image::HeldAges`]).
    fn set_held(&self, dev: Dev, age: Option<Duration>) {
        let ms = age.map(|a| u32::try_from(a.as_millis()).unwrap_or(u32::MAX));
        self.inputs.send_modify(|img| *dev.of(&mut img.held) = ms);
    }

    fn on_read_ok(&mut self, dev: Dev) {
        let (limit, backoff_max) = (
            self.write_loss_attempts,
            Duration::from_millis(self.cfg.link.backoff_max_ms),
        );
        self.stats.heartbeats().beat(dev.name());
        let Some(l) = self.link_mut(dev) else {
            return;
        };
        let was_failing = std::mem::replace(&mut l.failures, 0) > 0;
        l.last_read = Instant::now();
        if was_failing {
            // The data the read brings is published next (see `execute`).
            self.set_held(dev, None);
        }
        let Some(l) = self.link_mut(dev) else {
            return;
        };
        if l.lost && l.unanswered_writes() >= limit {
            // Lost because its writes go unanswered: a read does not bring it back (its
            // outputs would still not reach it); the next write is tried after the back-off.
            l.back_off(l.last_read, backoff_max);
            return;
        }
        // The image reports the link up only together with the fresh data (see `execute`).
        if l.lost {
            l.lost = false;
            tracing::info!(device = dev.name(), "device link recovered");
            match dev {
                // A frame still in the reader from before the loss is not a new read.
                Dev::Reader => self.reader_baseline = None,
                // The drive may have been restarted: its enable is written again, and its
                // sequence registers are read again before the next command.
                Dev::Servo => {
                    self.enable_written = None;
                    self.servo_synced = false;
                }
                Dev::Dio => self.coils_written = None,
                Dev::Scale => {}
            }
        }
    }

    /// A failed transaction of `dev`: its link goes down after `link.lost_after_failures`
    /// of them in a row (or, checked before every job, when stale: [`LineTask::expire_stale`]); a lost device's
    /// retries back off.
    fn on_failure(&mut self, dev: Dev, now: Instant, why: &str) {
        let lc = self.cfg.link.clone();
        let Some(l) = self.link_mut(dev) else {
            return;
        };
        l.failures = l.failures.saturating_add(1);
        if !l.lost && l.failures == 1 {
            // The image holds the device's data from here on: its age, for the program.
            let age = now.saturating_duration_since(l.last_read);
            self.set_held(dev, Some(age));
        }
        let Some(l) = self.link_mut(dev) else {
            return;
        };
        if !l.lost && l.failures >= lc.lost_after_failures {
            self.lose(dev, now, why);
        } else if l.lost {
            l.back_off(now, Duration::from_millis(lc.backoff_max_ms));
        }
    }

    /// Takes down the link of every device whose last transaction failed and which has
    /// gone a loss window without data. On a shared line whose devices all fell silent,
    /// each device's failed transactions take turns with the others' (each holding the line
    /// for its retries), and counting failures alone would report the I/O module's stale
    /// inputs (the e-stop) as live for several windows. A device whose last transaction
    /// succeeded is never taken down this way, however long a dead neighbour held the line.
    fn expire_stale(&mut self, now: Instant) {
        let window = self.loss_window;
        for dev in [Dev::Servo, Dev::Dio, Dev::Scale, Dev::Reader] {
            if self.link(dev).is_some_and(|l| {
                !l.lost && l.failures > 0 && now.saturating_duration_since(l.last_read) >= window
            }) {
                self.lose(
                    dev,
                    now,
                    "no data for the loss window after a failed transaction",
                );
            }
        }
    }

    fn lose(&mut self, dev: Dev, now: Instant, why: &str) {
        let initial = Duration::from_millis(self.cfg.link.backoff_initial_ms);
        let Some(l) = self.link_mut(dev) else {
            return;
        };
        l.lost = true;
        l.backoff = initial;
        l.retry_at = now + initial;
        let unit = self.unit(dev);
        tracing::warn!(device = dev.name(), unit, line = %self.line, error = %why, "device link lost");
        self.stats.device(dev.name(), |d| d.link_losses += 1);
        self.set_link(dev, false);
    }

    /// The next drive-side command seq: after the last one, never 0 (a drive's power-up
    /// value), never what the drive held at the last sync, and never the number of the
    /// command being written or of the last one written (a sync may have set the sequence
    /// back to the drive's command_seq below the number saved for a pending command: given
    /// to the next command too, the drive would see no change and do nothing, and its
    /// acknowledgement of the number would be taken for that command).
    fn next_drive_seq(&mut self) -> u16 {
        let taken = [
            self.drive_seen[0],
            self.drive_seen[1],
            self.pending_cmd.map(|(_, d)| d),
            self.written_cmd.map(|(_, d)| d),
        ];
        let mut d = self.drive_seq;
        // At most 5 numbers are excluded: the loop ends within 6 steps.
        loop {
            d = d.wrapping_add(1);
            if d != 0 && !taken.contains(&Some(d)) {
                break;
            }
        }
        self.drive_seq = d;
        d
    }

    /// Continues the drive-side sequence from the drive's registers as read at a sync. With
    /// its command_seq unknown (the drive does not answer that read), the drive may still
    /// hold command_seq = acked_seq + 1 (a command written and never acknowledged): a first
    /// command numbered so would be ignored, so the number after the ack is skipped too.
    fn continue_from_drive(&mut self, ack: u16, cmd: Option<u16>) {
        match cmd {
            Some(c) => {
                self.drive_seq = c;
                self.drive_seen = [Some(ack), Some(c)];
            }
            None => {
                self.drive_seq = ack;
                self.drive_seen = [Some(ack), Some(ack.wrapping_add(1))];
            }
        }
    }

    /// Publishes a feedback block, mapping the drive's acknowledgement back to the
    /// program's seq of the command written.
    fn publish_feedback(&mut self, block: &[u16; 5]) {
        let mut fb = regmap::decode_servo_feedback(block, self.cfg.servo.word_order);
        if let Some((prog, drive)) = self.written_cmd
            && fb.acked_seq as u16 == drive
        {
            self.acked_seq = prog;
        }
        fb.acked_seq = self.acked_seq;
        let up = self.up(Dev::Servo);
        self.inputs.send_modify(|img| {
            img.servo = fb;
            img.links.servo = up;
        });
    }

    /// Reads the drive's feedback (with its acked_seq) and its command_seq register, and
    /// continues the drive-side sequence from them. The two reads are one poll of the
    /// servo: it succeeded only if both were answered (the feedback read alone does not
    /// clear the failure count), so a drive that drops the second read goes down by the
    /// usual rule. A drive that does not let its command block be read back answers that
    /// read with an exception, and one that has not answered it [`SYNC_READ_TRIES`] times
    /// running is taken to be such a drive: its acknowledgement alone then stands for it.
    async fn servo_sync(&mut self) {
        let now = Instant::now();
        let (unit, fb_block, cmd_block) = (
            self.cfg.servo.unit,
            self.cfg.servo.feedback_block,
            self.cfg.servo.command_block,
        );
        let n = SERVO_FEEDBACK_FIELDS.len() as u16;
        let fb_op = Op::ReadHolding(fb_block, n);
        let r = self.send(Dev::Servo, unit, &fb_op).await;
        self.poll_at(Dev::Servo, now + self.period(Dev::Servo));
        let block = match &r {
            Ok(Reply::Words(w)) => <[u16; 5]>::try_from(w.as_slice()).ok(),
            _ => None,
        };
        let Some(block) = block else {
            self.settle(Dev::Servo, &fb_op, &r);
            return;
        };
        let ack = block[4];
        let op = Op::ReadHolding(cmd_block.saturating_add(SERVO_COMMAND_SEQ_OFFSET), 1);
        let cmd = match self.send(Dev::Servo, unit, &op).await {
            Ok(Reply::Words(w)) => {
                self.sync_failures = 0;
                w.first().copied()
            }
            Ok(_) => None,
            Err(TransactionError::Exception(code)) => {
                tracing::debug!(code, "servo command_seq not readable; using acked_seq");
                None
            }
            Err(e) => {
                self.sync_failures = self.sync_failures.saturating_add(1);
                if self.sync_failures < SYNC_READ_TRIES {
                    tracing::debug!(error = %e, tries = self.sync_failures, "servo command_seq read failed");
                    self.on_failure(Dev::Servo, Instant::now(), &format!("{op}: {e}"));
                    return;
                }
                tracing::warn!(error = %e, "servo command_seq read unanswered {SYNC_READ_TRIES} times; using acked_seq");
                None
            }
        };
        self.settle(Dev::Servo, &fb_op, &r);
        self.continue_from_drive(ack, cmd);
        self.servo_synced = true;
        tracing::debug!(acked_seq = ack, command_seq = ?cmd, "servo drive sequence read");
        self.publish_feedback(&block);
    }

    async fn execute(&mut self, job: Job, out: &OutputImage) {
        let now = Instant::now();
        match job {
            Job::ServoSync => self.servo_sync().await,
            Job::ServoEnable => {
                let v = out.get(DigitalOutput::ServoEnable);
                let op = Op::WriteRegister(self.cfg.servo.enable_register, u16::from(v));
                let r = self.transact(Dev::Servo, self.cfg.servo.unit, op).await;
                if r.is_ok() {
                    self.enable_written = Some(v);
                    self.enable_written_at = Instant::now();
                    self.enable_retry = None;
                } else {
                    if outcome_unknown(&r) {
                        // The drive may have applied it: what it holds is unknown, so the
                        // wanted value is written again whatever it is, even the old one.
                        self.enable_written = None;
                    }
                    self.enable_retry = Some(WriteRetry::after_failure(
                        self.enable_retry.as_ref(),
                        v,
                        Instant::now(),
                        self.period(Dev::Servo),
                        self.write_retry_max(Dev::Servo),
                    ));
                }
            }
            Job::ServoCommand => {
                let cmd = out.servo;
                let drive_seq = match self.pending_cmd {
                    // The number saved for this command is the last one used again (a sync
                    // may have set the sequence back below it).
                    Some((p, d)) if p == cmd.seq => {
                        self.drive_seq = d;
                        d
                    }
                    _ => self.next_drive_seq(),
                };
                self.pending_cmd = Some((cmd.seq, drive_seq));
                let wire = ServoCommand {
                    seq: u32::from(drive_seq),
                    ..cmd
                };
                let op = Op::WriteRegisters(
                    self.cfg.servo.command_block,
                    regmap::encode_servo_command(&wire, self.cfg.servo.word_order).to_vec(),
                );
                if self
                    .transact(Dev::Servo, self.cfg.servo.unit, op)
                    .await
                    .is_ok()
                {
                    self.written_cmd = Some((cmd.seq, drive_seq));
                    self.drive_seen = [None; 2];
                    self.command_retry = None;
                    // Read the acknowledgement at once.
                    self.poll_at(Dev::Servo, Instant::now());
                } else {
                    self.command_retry = Some(WriteRetry::after_failure(
                        self.command_retry.as_ref(),
                        cmd.seq,
                        Instant::now(),
                        self.period(Dev::Servo),
                        self.write_retry_max(Dev::Servo),
                    ));
                }
            }
            Job::ServoFeedback => {
                let n = SERVO_FEEDBACK_FIELDS.len() as u16;
                let op = Op::ReadHolding(self.cfg.servo.feedback_block, n);
                let r = self.transact(Dev::Servo, self.cfg.servo.unit, op).await;
                self.poll_at(Dev::Servo, now + self.period(Dev::Servo));
                if let Ok(Reply::Words(w)) = r
                    && let Ok(block) = <[u16; 5]>::try_from(w.as_slice())
                {
                    self.publish_feedback(&block);
                }
            }
            Job::DioWrite => {
                let coils = self.desired_coils(out);
                let op = Op::WriteCoils(self.cfg.dio.coils_start, coils.clone());
                let r = self.transact(Dev::Dio, self.cfg.dio.unit, op).await;
                if r.is_ok() {
                    self.coils_written = Some(coils);
                    self.coils_written_at = Instant::now();
                    self.coils_retry = None;
                } else {
                    if outcome_unknown(&r) {
                        // The module may hold the coils sent: the wanted ones go out again
                        // at once, even if they are the last confirmed ones.
                        self.coils_written = None;
                    }
                    // Do not hammer a failing module: the same coils again after a back-off.
                    self.coils_retry = Some(WriteRetry::after_failure(
                        self.coils_retry.as_ref(),
                        coils,
                        Instant::now(),
                        self.period(Dev::Dio),
                        self.write_retry_max(Dev::Dio),
                    ));
                }
            }
            Job::DioRead => {
                let n = self
                    .cfg
                    .io_map
                    .inputs
                    .values()
                    .map(|&c| c + 1)
                    .max()
                    .unwrap_or(1);
                let op = Op::ReadDiscreteInputs(self.cfg.dio.discrete_inputs_start, n);
                let r = self.transact(Dev::Dio, self.cfg.dio.unit, op).await;
                self.poll_at(Dev::Dio, now + self.period(Dev::Dio));
                if let Ok(Reply::Bits(b)) = r
                    && b.len() >= usize::from(n)
                {
                    let map = self.cfg.io_map.inputs.clone();
                    let up = self.up(Dev::Dio);
                    self.inputs.send_modify(|img| {
                        for (&s, &c) in &map {
                            img.set(s, b.get(usize::from(c)).copied().unwrap_or(false));
                        }
                        img.links.dio = up;
                    });
                }
            }
            Job::ScalePoll => {
                let Some(m) = self.cfg.scale.clone() else {
                    return;
                };
                let op = Op::ReadHolding(m.block, regmap::SCALE_FIELDS.len() as u16);
                let r = self.transact(Dev::Scale, m.unit, op).await;
                self.poll_at(Dev::Scale, now + self.period(Dev::Scale));
                if let Ok(Reply::Words(w)) = r
                    && let Ok(block) = <[u16; 3]>::try_from(w.as_slice())
                {
                    let v = regmap::decode_scale(&block, m.word_order);
                    let up = self.up(Dev::Scale);
                    self.inputs.send_modify(|img| {
                        img.scale = Some(v);
                        img.links.scale = up;
                    });
                }
            }
            Job::ReaderPoll => {
                let m = &self.cfg.reader;
                let (lo, n) = m.poll_block();
                let op = match m.registers {
                    RegisterKind::Holding => Op::ReadHolding(lo, n),
                    RegisterKind::Input => Op::ReadInput(lo, n),
                };
                let r = self.transact(Dev::Reader, self.cfg.reader.unit, op).await;
                self.poll_at(Dev::Reader, now + self.period(Dev::Reader));
                if let Ok(Reply::Words(w)) = r
                    && self.reader_frame(lo, &w)
                {
                    let up = self.up(Dev::Reader);
                    self.inputs
                        .send_if_modified(|img| std::mem::replace(&mut img.links.reader, up) != up);
                }
            }
        }
    }

    /// Takes a reader block read from `lo`; false when it does not cover the data and the
    /// read counter (never indexed out of range, whatever the map and the answer).
    fn reader_frame(&mut self, lo: u16, w: &[u16]) -> bool {
        let m = &self.cfg.reader;
        let Some(off) = m.start.checked_sub(lo).map(usize::from) else {
            return false;
        };
        let Some(words) = w
            .get(off..off + 4)
            .and_then(|s| <[u16; 4]>::try_from(s).ok())
        else {
            tracing::debug!(len = w.len(), "reader block without its data words");
            return false;
        };
        let seq = match m.seq_register {
            Some(s) => match s.checked_sub(lo).and_then(|i| w.get(usize::from(i))) {
                Some(&v) => Some(v),
                None => {
                    tracing::debug!(len = w.len(), "reader block without its read counter");
                    return false;
                }
            },
            None => None,
        };
        let new_read = match (&self.reader_baseline, seq) {
            // First frame after start or recovery: the baseline, not a read.
            (None, _) => false,
            (Some((_, old)), Some(s)) => *old != Some(s),
            (Some((old, _)), None) => *old != words && words != [0; 4],
        };
        self.reader_baseline = Some((words, seq));
        if new_read {
            self.tag_seq = self.tag_seq.wrapping_add(1);
            let d = tag::decode(m.profile, &words);
            let t = TagInput {
                seq: self.tag_seq,
                words,
                id: d.id,
                check_ok: d.check_ok,
            };
            tracing::debug!(seq = t.seq, id = t.id, ok = t.check_ok, "tag read");
            self.inputs.send_modify(|img| img.tag = t);
        }
        true
    }
}

/// A write that failed other than by the device's refusal (an exception): no answer, a
/// garbled one or a broken transport, so the device may or may not have applied it.
fn outcome_unknown(r: &Result<Reply, TransactionError>) -> bool {
    matches!(r, Err(e) if !matches!(e, TransactionError::Exception(_)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use plc::image::{ServoCommand, ServoCommandKind};

    fn task(mut cfg: BusConfig) -> LineTask {
        // An unchanged enable is not rewritten within these tests' horizon (its refresh has
        // a test of its own below, and one over the wire in tests/bus_master.rs).
        cfg.servo.enable_refresh_ms = 3_600_000;
        let cfg = Arc::new(cfg);
        let (tx, _rx) = watch::channel(InputImage::default());
        let (_otx, orx) = watch::channel(OutputImage::default());
        LineTask::new(
            cfg.lines[0].clone(),
            cfg.clone(),
            Arc::new(tx),
            orx,
            BusStats::new(),
        )
    }

    fn move_cmd(seq: u32) -> ServoCommand {
        ServoCommand {
            seq,
            kind: ServoCommandKind::MoveAbs {
                target_pulses: 5,
                speed_pps: 1,
                accel_pps2: 1,
            },
        }
    }

    #[test]
    fn an_unchanged_enable_is_written_again_every_refresh_period() {
        let mut t = task(BusConfig::default());
        let refresh = Duration::from_millis(500);
        Arc::make_mut(&mut t.cfg).servo.enable_refresh_ms = 500;
        let mut out = OutputImage::default();
        out.set(DigitalOutput::ServoEnable, true);
        let now = Instant::now();
        t.enable_written = Some(true);
        t.enable_written_at = now;
        assert_eq!(t.due(Job::ServoEnable, &out), Some(now + refresh));
        // A changed value is due at once.
        out.set(DigitalOutput::ServoEnable, false);
        assert_eq!(t.due(Job::ServoEnable, &out), Some(t.epoch));
    }

    #[test]
    fn jobs_are_picked_by_priority() {
        let mut t = task(BusConfig::default());
        let mut out = OutputImage {
            servo: move_cmd(1),
            ..OutputImage::default()
        };
        let now = Instant::now();
        let later = now + Duration::from_secs(10);
        // Everything is due: the drive's sequence first, the reader last.
        assert_eq!(t.pick(now, &out), Some(Job::ServoSync));
        t.servo_synced = true;
        assert_eq!(t.pick(now, &out), Some(Job::ServoEnable));
        t.enable_written = Some(false);
        assert_eq!(t.pick(now, &out), Some(Job::ServoCommand));
        t.written_cmd = Some((1, 1));
        assert_eq!(t.pick(now, &out), Some(Job::ServoFeedback));
        t.servo.as_mut().unwrap().next_poll = later;
        assert_eq!(t.pick(now, &out), Some(Job::DioWrite));
        t.coils_written = Some(t.desired_coils(&out));
        t.coils_written_at = now;
        assert_eq!(t.pick(now, &out), Some(Job::DioRead));
        t.dio.as_mut().unwrap().next_poll = later;
        assert_eq!(t.pick(now, &out), Some(Job::ReaderPoll));
        t.reader.as_mut().unwrap().next_poll = later;
        assert_eq!(t.pick(now, &out), None);
        // A new command jumps the queue; a changed output is written before the polls.
        out.servo.seq = 2;
        out.set(DigitalOutput::FaultLamp, true);
        t.reader.as_mut().unwrap().next_poll = now;
        assert_eq!(t.pick(now, &out), Some(Job::ServoCommand));
        t.written_cmd = Some((2, 2));
        assert_eq!(t.pick(now, &out), Some(Job::DioWrite));
        // A lost device waits for its back-off.
        let r = t.reader.as_mut().unwrap();
        r.lost = true;
        r.retry_at = later;
        t.coils_written = Some(t.desired_coils(&out));
        assert_eq!(t.pick(now, &out), None);
        let after = later + Duration::from_secs(1);
        t.servo.as_mut().unwrap().next_poll = after;
        t.dio.as_mut().unwrap().next_poll = after;
        t.coils_written_at = later;
        assert_eq!(t.pick(later, &out), Some(Job::ReaderPoll));
    }

    /// A line too slow for its polls: the drive's feedback, a whole period late at every
    /// pick, no longer keeps the I/O module and the reader from being read; the starved
    /// polls take turns in the order they fell due. Before, the drive's feedback (first in
    /// priority) was picked every time: over RTU at 9600 baud the I/O module was read twice
    /// in 2.5 s, its emergency stop stale all the while.
    #[test]
    fn on_a_saturated_line_the_polls_take_turns() {
        let mut t = task(BusConfig::default());
        let out = OutputImage::default();
        let t0 = Instant::now() + Duration::from_secs(5);
        t.servo_synced = true;
        t.enable_written = Some(false);
        t.coils_written = Some(t.desired_coils(&out));
        t.coils_written_at = t0 + Duration::from_secs(100);
        for l in [&mut t.reader, &mut t.servo, &mut t.dio]
            .into_iter()
            .flatten()
        {
            l.next_poll = t0;
        }
        // Each transaction takes 45 ms; each poll is due again one period after it ran.
        let mut now = t0;
        let mut order = Vec::new();
        for _ in 0..9 {
            let j = t.pick(now, &out).expect("nothing due on a saturated line");
            order.push(j);
            let dev = t.poll_device(j).unwrap();
            now += Duration::from_millis(45);
            let next = now + t.period(dev);
            t.poll_at(dev, next);
        }
        for j in [Job::ServoFeedback, Job::DioRead, Job::ReaderPoll] {
            let n = order.iter().filter(|&&o| o == j).count();
            assert!(n >= 2, "{j:?} polled {n} times in {order:?}");
        }
        // The drive's commands keep their place ahead of the starved polls.
        let moving = OutputImage {
            servo: move_cmd(1),
            ..OutputImage::default()
        };
        assert_eq!(t.pick(now, &moving), Some(Job::ServoCommand));
    }

    /// Whenever `pick` finds nothing, the loop sleeps until `next_wake`: it must lie in the
    /// future, or the loop spins. Before the fix the coil refresh time counted even when no
    /// coil write could be picked (module lost and backing off, or no outputs mapped).
    #[test]
    fn nothing_picked_means_a_wake_up_in_the_future() {
        let check = |t: &LineTask, now: Instant, out: &OutputImage, what: &str| {
            if t.pick(now, out).is_none() {
                assert!(
                    t.next_wake(now, out) > now,
                    "{what}: nothing to do, but the loop would wake at once"
                );
            }
        };
        let out = OutputImage::default();
        let mut t = task(BusConfig::default());
        let now = Instant::now() + Duration::from_secs(5);
        let later = now + Duration::from_secs(1);
        t.servo_synced = true;
        t.enable_written = Some(false);
        for l in [&mut t.reader, &mut t.servo, &mut t.dio]
            .into_iter()
            .flatten()
        {
            l.next_poll = later;
        }
        // The I/O module is lost and backing off; its coil refresh is long overdue.
        let d = t.dio.as_mut().unwrap();
        d.lost = true;
        d.retry_at = later;
        t.coils_written = Some(t.desired_coils(&out));
        t.coils_written_at = now - Duration::from_secs(4);
        assert_eq!(t.pick(now, &out), None);
        check(&t, now, &out, "dio lost, refresh due");
        assert_eq!(t.next_wake(now, &out), later);
        // A failed coil write waits for its back-off even when the refresh is due.
        t.dio.as_mut().unwrap().lost = false;
        t.coils_retry = Some(WriteRetry {
            value: t.desired_coils(&out),
            at: now + Duration::from_millis(20),
            backoff: Duration::from_millis(20),
        });
        assert_eq!(t.pick(now, &out), None);
        check(&t, now, &out, "coil write backing off");
        assert_eq!(t.next_wake(now, &out), now + Duration::from_millis(20));
        // No outputs (and no inputs) mapped: no coil write and no input read ever.
        let mut cfg = BusConfig::default();
        cfg.io_map.outputs.clear();
        cfg.io_map.inputs.clear();
        let mut t = task(cfg);
        t.servo_synced = true;
        t.enable_written = Some(false);
        for l in [&mut t.reader, &mut t.servo].into_iter().flatten() {
            l.next_poll = later;
        }
        // Its poll time long past: never picked, so never a reason to wake.
        t.dio.as_mut().unwrap().next_poll = now - Duration::from_secs(1);
        t.coils_written_at = now - Duration::from_secs(4);
        assert_eq!(t.pick(now, &out), None);
        check(&t, now, &out, "no outputs mapped");
        assert_eq!(t.next_wake(now, &out), later);
    }

    /// A device whose last transaction failed does not keep the line: its reads go after
    /// the other devices' due jobs.
    #[test]
    fn a_device_that_just_failed_is_read_after_the_others() {
        let mut t = task(BusConfig::default());
        let out = OutputImage::default();
        let now = Instant::now() + Duration::from_secs(5);
        t.servo_synced = true;
        t.enable_written = Some(false);
        t.coils_written = Some(t.desired_coils(&out));
        t.coils_written_at = now;
        for l in [&mut t.reader, &mut t.servo, &mut t.dio]
            .into_iter()
            .flatten()
        {
            l.next_poll = now;
        }
        assert_eq!(t.pick(now, &out), Some(Job::ServoFeedback));
        // The drive's poll failed (held the line for its retries): the I/O module and the
        // reader are read before it is tried again, whatever its priority.
        t.servo.as_mut().unwrap().failures = 1;
        assert_eq!(t.pick(now, &out), Some(Job::DioRead));
        t.dio.as_mut().unwrap().next_poll = now + Duration::from_secs(1);
        assert_eq!(t.pick(now, &out), Some(Job::ReaderPoll));
        t.reader.as_mut().unwrap().next_poll = now + Duration::from_secs(1);
        assert_eq!(t.pick(now, &out), Some(Job::ServoFeedback));
        // Its writes keep their place (a refused one is paced by its own retry).
        let moving = OutputImage {
            servo: move_cmd(1),
            ..OutputImage::default()
        };
        t.dio.as_mut().unwrap().next_poll = now;
        assert_eq!(t.pick(now, &moving), Some(Job::ServoCommand));
    }

    /// The age rule: only a device whose own transaction failed is taken down for going its
    /// loss window without data.
    #[test]
    fn a_failed_device_stale_for_its_loss_window_is_lost_and_one_that_answers_is_not() {
        let mut cfg = BusConfig::default();
        cfg.lines[0].timeout_ms = 100;
        cfg.lines[0].retries = 2;
        cfg.link.lost_after_failures = 2;
        let mut t = task(cfg);
        assert_eq!(t.loss_window, Duration::from_millis(600));
        let t0 = Instant::now();
        for l in [&mut t.reader, &mut t.servo, &mut t.dio]
            .into_iter()
            .flatten()
        {
            l.last_read = t0;
        }
        // The I/O module failed once; the reader never did (its data is as old, because
        // a neighbour held the line).
        t.dio.as_mut().unwrap().failures = 1;
        t.expire_stale(t0 + Duration::from_millis(599));
        assert!(!t.dio.as_ref().unwrap().lost);
        t.expire_stale(t0 + Duration::from_millis(600));
        assert!(t.dio.as_ref().unwrap().lost);
        assert!(!t.reader.as_ref().unwrap().lost);
        assert!(!t.servo.as_ref().unwrap().lost);
    }

    /// The image says from a device's first failed transaction on that it holds the
    /// device's data, and how old the data was then; the second failure (the loss) does not
    /// change it, and the read that brings fresh data clears it. Another device's entry is
    /// untouched.
    #[test]
    fn a_failure_publishes_the_held_data_s_age_and_a_read_clears_it() {
        let mut cfg = BusConfig::default();
        cfg.link.lost_after_failures = 2;
        let mut t = task(cfg);
        let t0 = Instant::now();
        t.servo.as_mut().unwrap().last_read = t0;
        let held = |t: &LineTask| t.inputs.borrow().held;
        t.on_failure(Dev::Servo, t0 + Duration::from_millis(170), "timed out");
        assert_eq!(held(&t).servo, Some(170));
        t.on_failure(Dev::Servo, t0 + Duration::from_millis(340), "timed out");
        assert!(t.servo.as_ref().unwrap().lost);
        assert_eq!(held(&t).servo, Some(170));
        assert!(!t.inputs.borrow().links.servo);
        assert_eq!(held(&t).dio, None);
        t.on_read_ok(Dev::Servo);
        assert!(held(&t).is_none(), "{:?}", held(&t));
    }

    /// A read that brings a device's data in beats its heartbeat (what the daemon's check
    /// for a stuck master reads); a failed one does not.
    #[test]
    fn a_read_beats_the_device_s_heartbeat() {
        let mut t = task(BusConfig::default());
        let beats = t.stats.heartbeats();
        t.on_failure(Dev::Servo, Instant::now(), "timed out");
        assert_eq!(beats.age("servo", std::time::Instant::now()), None);
        t.on_read_ok(Dev::Servo);
        let age = beats
            .age("servo", std::time::Instant::now())
            .expect("no beat");
        assert!(age < Duration::from_secs(1), "{age:?}");
        assert_eq!(beats.age("dio", std::time::Instant::now()), None);
    }

    /// A write refused again and again is retried with a growing back-off and goes after
    /// the polls, so the I/O module's inputs keep being read.
    #[test]
    fn a_failing_write_backs_off_and_yields_to_the_polls() {
        let mut t = task(BusConfig::default());
        let out = OutputImage {
            servo: move_cmd(1),
            ..OutputImage::default()
        };
        let now = Instant::now() + Duration::from_secs(5);
        t.servo_synced = true;
        t.enable_written = Some(false);
        t.coils_written = Some(t.desired_coils(&out));
        t.coils_written_at = now;
        for l in [&mut t.reader, &mut t.servo].into_iter().flatten() {
            l.next_poll = now + Duration::from_secs(1);
        }
        t.dio.as_mut().unwrap().next_poll = now;
        assert_eq!(t.pick(now, &out), Some(Job::ServoCommand));
        // The command was refused: the I/O module's inputs first, then the retry.
        let p = t.period(Dev::Servo);
        t.command_retry = Some(WriteRetry::after_failure(
            None,
            1,
            now,
            p,
            t.write_retry_max(Dev::Servo),
        ));
        assert_eq!(t.pick(now, &out), Some(Job::DioRead));
        assert_eq!(t.pick(now + p, &out), Some(Job::DioRead));
        t.dio.as_mut().unwrap().next_poll = now + Duration::from_secs(1);
        assert_eq!(t.pick(now, &out), None);
        assert_eq!(t.pick(now + p, &out), Some(Job::ServoCommand));
        // Each further refusal doubles the wait, up to 4 polls of the drive (40 ms), far
        // inside the PLC's move_timeout_ms (1000) and comm_loss_ms (200): before the fix it
        // went up to link.backoff_max_ms (2000 ms), and a drive busy for 700 ms got its
        // command after 1283 ms.
        let waits = |period: Duration, max: Duration| {
            let mut r = None;
            let mut waits = Vec::new();
            for _ in 0..10 {
                let n = WriteRetry::after_failure(r.as_ref(), 1, now, period, max);
                waits.push(n.backoff.as_millis());
                r = Some(n);
            }
            waits
        };
        assert_eq!(
            waits(p, t.write_retry_max(Dev::Servo)),
            [10, 20, 40, 40, 40, 40, 40, 40, 40, 40]
        );
        // A slow poll is capped at 100 ms.
        let mut cfg = BusConfig::default();
        cfg.servo.poll_period_ms = 60;
        let slow = task(cfg);
        let max = slow.write_retry_max(Dev::Servo);
        assert_eq!(max, Duration::from_millis(100));
        assert_eq!(waits(slow.period(Dev::Servo), max)[..3], [60, 100, 100]);
        // A new command is not held back by the old one's back-off.
        let newer = OutputImage {
            servo: move_cmd(2),
            ..out
        };
        assert_eq!(t.pick(now, &newer), Some(Job::ServoCommand));
    }

    #[test]
    fn drive_seqs_continue_from_the_drive_and_skip_what_it_holds() {
        let mut t = task(BusConfig::default());
        // A drive left at command_seq = acked_seq = 1 by a previous run.
        t.drive_seq = 1;
        t.drive_seen = [Some(1), Some(1)];
        assert_eq!(t.next_drive_seq(), 2);
        // A drive whose registers disagree: both are skipped.
        t.drive_seq = 6;
        t.drive_seen = [Some(7), Some(6)];
        assert_eq!(t.next_drive_seq(), 8);
        // Wrapping skips 0.
        t.drive_seq = u16::MAX;
        t.drive_seen = [None; 2];
        assert_eq!(t.next_drive_seq(), 1);
    }

    /// A drive whose command_seq cannot be read: the ack alone stands for it, and the drive
    /// may hold command_seq = ack + 1 (written, never acknowledged). Before the fix the
    /// first command was numbered ack + 1, which such a drive ignores.
    #[test]
    fn an_ack_only_sync_skips_the_ack_and_the_number_after_it() {
        let mut t = task(BusConfig::default());
        t.drive_seq = 40;
        t.continue_from_drive(5, None);
        assert_eq!(t.next_drive_seq(), 7);
        assert_eq!(t.next_drive_seq(), 8);
        // Around the wrap: neither the ack, the number after it, nor 0.
        t.continue_from_drive(u16::MAX - 1, None);
        assert_eq!(t.next_drive_seq(), 1);
        t.continue_from_drive(u16::MAX, None);
        assert_eq!(t.next_drive_seq(), 1);
        // With command_seq read, numbering continues right after it.
        t.continue_from_drive(5, Some(6));
        assert_eq!(t.next_drive_seq(), 7);
    }

    /// Command 3 got drive number 8, its write failed and the link was lost; the drive came
    /// back holding command_seq = acked_seq = 7, so the sync continues from 7. Command 3 is
    /// retried under its 8; the next command must not get 8 too (before the fix it did: the
    /// drive ignored it and its ack of 8 was reported as that command's).
    #[test]
    fn a_number_saved_for_a_pending_command_is_never_given_to_another() {
        let mut t = task(BusConfig::default());
        t.drive_seq = 8;
        t.written_cmd = Some((2, 7));
        t.pending_cmd = Some((3, 8));
        t.continue_from_drive(7, Some(7));
        // The program moved on before the retry: command 4 skips the saved 8.
        assert_eq!(t.next_drive_seq(), 9);
        // Command 3 written under 8 after the sync, then command 4.
        t.drive_seq = 7;
        t.pending_cmd = Some((3, 8));
        t.written_cmd = Some((3, 8));
        t.drive_seen = [None; 2];
        assert_eq!(t.next_drive_seq(), 9);
        // The drive's ack of 8 maps to command 3, and only 9's to command 4.
        t.pending_cmd = Some((4, 9));
        t.written_cmd = Some((4, 9));
        t.acked_seq = 3;
        t.publish_feedback(&[0, 0, 0, 0, 8]);
        assert_eq!(t.acked_seq, 3);
        t.publish_feedback(&[0, 0, 0, 0, 9]);
        assert_eq!(t.acked_seq, 4);
    }

    /// A sync that failed is not due again before the servo's next poll (or its retry, when
    /// lost): before the fix it was due at once, with top priority, for ever.
    #[test]
    fn a_failed_sync_waits_for_the_servos_next_poll() {
        let mut t = task(BusConfig::default());
        let out = OutputImage::default();
        let now = Instant::now() + Duration::from_secs(5);
        t.enable_written = Some(false);
        assert_eq!(t.pick(now, &out), Some(Job::ServoSync));
        let p = t.period(Dev::Servo);
        t.servo.as_mut().unwrap().next_poll = now + p;
        t.dio.as_mut().unwrap().next_poll = now;
        // The reader not due yet either (5 s overdue, it would be starved and go first).
        t.reader.as_mut().unwrap().next_poll = now + p;
        assert_eq!(t.pick(now, &out), Some(Job::DioWrite));
        t.coils_written = Some(t.desired_coils(&out));
        t.coils_written_at = now;
        assert_eq!(t.pick(now, &out), Some(Job::DioRead));
        assert_eq!(t.pick(now + p, &out), Some(Job::ServoSync));
        let l = t.servo.as_mut().unwrap();
        l.lost = true;
        l.retry_at = now + p * 5;
        assert_eq!(t.due(Job::ServoSync, &out), Some(now + p * 5));
    }

    #[test]
    fn a_short_reader_block_is_ignored_not_indexed() {
        let mut cfg = BusConfig::default();
        cfg.reader.start = 65530;
        cfg.reader.seq_register = Some(65535);
        let mut t = task(cfg);
        let (lo, n) = t.cfg.reader.poll_block();
        assert_eq!((lo, n), (65530, 6));
        assert!(!t.reader_frame(lo, &[1, 2, 3, 4, 5]));
        assert!(!t.reader_frame(lo, &[1, 2]));
        assert!(!t.reader_frame(65535, &[1, 2, 3, 4, 5, 6]));
        assert!(t.reader_frame(lo, &[1, 2, 3, 4, 0, 9]));
        assert_eq!(t.reader_baseline, Some(([1, 2, 3, 4], Some(9))));
    }
}
