//! The station program: pure logic over the process image and an injected clock.
//!
//! One call of [`Program::scan`] is one PLC cycle. It reads the [`InputImage`], the ledger
//! acknowledgements and the HMI commands that arrived, and writes the [`OutputImage`], ledger
//! requests and events. It never waits and never panics on input: faults become states and
//! alarms.
//!
//! The seed's four modules map onto it like this (evaluated in this order each scan):
//! 1. **safety** (highest priority): emergency stop, limit switch, servo alarm, maximum open
//!    time, lost links, move and homing time-outs; latching alarms and the manual reset, which
//!    forces a reference run before automatic feeding resumes;
//! 2. **acquisition**: new tag frames while no feed runs, validated (seed XOR rule or plain),
//!    debounced, a repeat of a tag fed inside the window ignored (each tag's window runs
//!    from the end of its own latest feed, a previous run's too: [`Program::set_fed_before`]),
//!    fresh tags only, one feed per arrival at the entrance;
//! 3. **parameters**: roster and profile lookup, ration from the [`RationPolicy`], hold time
//!    from the feed model with the stroke mass excluded ([`plan_hold`], which the
//!    configuration check also runs on every roster ration);
//! 4. **servo**: reference run at power-up, absolute moves (the seed's DRVA) to the opening
//!    and back, timed hold measured on the monotonic clock, closed-position check; manual jog
//!    in maintenance mode that respects the upper limit switch.

use crate::config::{DosingMode, ProgramConfig, TagCheck};
use crate::conversions::ConversionClock;
use crate::events::{Alarm, Event, EventKind, FeedOutcome};
use crate::image::{
    DigitalInput as DI, DigitalOutput as DQ, InputImage, OutputImage, ServoCommandKind, TagInput,
};
use crate::ledger::{EstimateBasis, FeedIntent, FeedResult, LastFed, LedgerAck, LedgerRequest};
use crate::rations::{MealDecision, RationPolicy};
use rates::stroke::{TrapezoidMove, plan_feed, predicted_mass_g};
use rates::{RateCurve, RateTable};
use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;

/// One reading of the injected clock, taken once per scan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    /// Monotonic time since the program started, ms.
    pub mono_ms: f64,
    /// Wall-clock time, ms since the Unix epoch (for records and meal windows only).
    pub wall_ms: i64,
}

/// Commands from the HMI or the daemon, delivered through the PLC's command queue.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "command", rename_all = "snake_case")]
pub enum Command {
    /// Acknowledge alarms (same as the reset button).
    Reset,
    /// Jog up while `on` (maintenance mode only). A commanded jog is a lease: it stops
    /// [`COMMAND_JOG_LEASE_MS`] after the last `on`, so the sender repeats it while its
    /// button is held, and a panel, browser or network that goes away stops the baffle.
    JogUp { on: bool },
    /// Jog down while `on` (maintenance mode only; a lease like [`Command::JogUp`]).
    JogDown { on: bool },
    /// Block new feeds (the HMI's pause), or allow them again.
    Inhibit { on: bool },
    /// Finish or abort the feed safely, close the baffle and stop.
    Shutdown,
    /// From the daemon: the I/O side has ended for good (the field bus task, or the
    /// simulated plant's thread), so no link that is down will come back. A stop then does
    /// not wait for a close no link can confirm: a feed a fault left unconfirmed is recorded
    /// as interrupted at once and the program goes off. (Without it a lost servo link with a
    /// feed open held the stop until the daemon's shutdown time-out, and the scan ended with
    /// the feed unrecorded and the drive still enabled in its outputs.) Refused from the
    /// panel, as `Shutdown` is. `reason` says how the I/O side ended (with a panic's
    /// message); the program reports it once as [`EventKind::IoEnded`], so it reaches the
    /// ledger's events, the log and the panel like the program's own events, and a replayed
    /// trace gives it again. Empty in a version-5 trace, which recorded no reason.
    IoEnded {
        #[serde(default)]
        reason: String,
    },
    /// From the daemon: its shutdown time-out has passed and the scan stops now. A feed still
    /// open (waiting for a close no link confirms, a close that does not arrive) is recorded
    /// as interrupted, with its estimate, and the program goes off in this scan (drive
    /// disabled). Without it the scan was stopped with the feed unrecorded, left for the
    /// next start to recover. Refused from the panel.
    StopNow,
}

/// The least change of the wall clock against the monotonic clock between two scans that is
/// reported as a step (see `Program::watch_wall_clock`), ms.
pub const WALL_CLOCK_STEP_MS: f64 = 1000.0;

/// How long the entrance must be clear, with a feed open or settling, before the animal
/// counts as gone ([`Feed::animal_left`]), ms: a sheep shifting in the beam or wool across
/// it clears the sensor for a few scans, not for this long.
pub const ANIMAL_LEFT_MS: f64 = 300.0;

/// How long one `on` of a commanded jog keeps the servo moving, ms. The touch panel repeats
/// the command every 150 ms while a jog button is held; the physical jog inputs (`M6`, `M7`)
/// need no lease.
pub const COMMAND_JOG_LEASE_MS: f64 = 500.0;

/// What one scan exchanges besides the image.
#[derive(Debug, Default)]
pub struct ScanIo {
    /// In: ledger acknowledgements that arrived since the last scan.
    pub acks: Vec<LedgerAck>,
    /// In: commands that arrived since the last scan.
    pub commands: Vec<Command>,
    /// Out: ledger requests (intents and results).
    pub requests: Vec<LedgerRequest>,
    /// Out: events.
    pub events: Vec<Event>,
}

/// A feed in progress.
#[derive(Debug, Clone, PartialEq)]
pub struct Feed {
    pub intent: FeedIntent,
    /// Hold start time, once the opening is reached.
    pub hold_started_ms: Option<f64>,
    /// Hold end time.
    pub hold_ended_ms: Option<f64>,
    /// When the opening move was commanded (program clock, ms); `None` before. A feed that
    /// ends before (waiting for its intent) dispensed nothing: it has no measured mass and
    /// starts no repeat window.
    pub opened_ms: Option<f64>,
    /// Gravimetric: the hold limit closed the gate, not the load cell's reading (a partial
    /// clog, a cell that lags): the feed never closed on its preact and teaches it nothing.
    pub limit_closed: bool,
    /// Gravimetric: the feed closes on its planned hold, as a timed one, because the load
    /// cell cannot decide it: the hold is no longer than the pellets' flight and the cell's
    /// lag (`in_flight_s + scale_lag_s`), or the target is within the preact, so the close
    /// condition would hold before the flow shows on the cell; or the hold reached its plan
    /// with no reading to decide on (the cell's link dropped, the animal left). It teaches
    /// no preact.
    pub planned_close: bool,
    /// Gravimetric: the largest preact this feed may teach its key, g: twice the model's
    /// (the closing stroke and the flow during flight and lag at the table's rate).
    pub preact_max_g: f64,
    /// Mass estimated from the measured servo position, integrated over scans
    /// ([`Program`]'s `integrate_feed_mass`).
    pub estimated_g: f64,
    /// What the integration knew of the baffle's position: the time it went unread and the
    /// last opening read. They decide the result's [`EstimateBasis`].
    pub track: PositionTrack,
    /// Load cell reading when the feed was planned.
    pub scale_before_g: Option<f64>,
    /// The feed lost track (link lost while open): it ends as interrupted.
    pub interrupted: bool,
    /// The feed was stopped early: it ends as aborted.
    pub aborted: bool,
    /// The learning key (pellet class and opening) and the corrections used to plan it.
    pub key: String,
    pub rate_factor: f64,
    pub preact_g: f64,
    /// Mode `learning`: the class and fill factors the plan used (their product is
    /// `rate_factor`, on the profile's curve) and the mass dispensed since the refill when it
    /// was planned, g.
    pub factors: (f64, f64),
    /// The profile's rate at its opening over the key's reference rate (see
    /// [`Program::key_reference_g_per_s`]): the class factor on the key's reference curve is
    /// `factors.0 * profile_over_key`.
    pub profile_over_key: f64,
    pub dispensed_before_g: f64,
    /// Gravimetric stuck-cell tracking: last distinct reading and when it changed.
    pub cell_last: Option<(f64, f64)>,
    /// Settling ended without a stable reading: no trustworthy measurement.
    pub unsettled: bool,
    /// The animal left the entrance (with `require_presence`) after the gate opened and
    /// before the cell's reading was taken: it may have eaten from the trough, so the reading
    /// is no measurement of the feed.
    pub animal_left: bool,
    /// The entrance read clear (with `require_presence`) after the close began, for however
    /// short a time: an animal on its way out takes from the trough as it goes, and within
    /// the [`ANIMAL_LEFT_MS`] before it counts as gone the settle reading was taken of an
    /// emptied trough (0.5 g of a 600 g feed, kept as its mass, and the animal fed again in
    /// its meal window: review s54). The reading is then no measurement of the feed.
    pub trough_disturbed: bool,
    /// The load cell readings of the last 100 ms of settling (averaged for the measurement).
    pub settle_samples: std::collections::VecDeque<f64>,
    /// The feed went through settling to its end (a stable reading, its longest wait, or a
    /// shutdown during it): only such a feed is measured. One recorded after a fault or an
    /// emergency stop is charged its estimate.
    pub settled: bool,
    /// When the drive first reported the closing move done.
    pub close_done_ms: Option<f64>,
    /// Gravimetric: (time, net reading) of each conversion during the steady part of the
    /// hold, the model's rate at the opening, and the flow scale applied to the preact at
    /// the close.
    pub flow_samples: Vec<(f64, f64)>,
    /// Gravimetric: the hold's latest conversions as (time, net reading): those of the last
    /// [`CELL_WINDOW_MS`], at least [`CELL_MIN_CONVERSIONS`].
    pub cell_window: std::collections::VecDeque<(f64, f64)>,
    pub model_rate_g_per_s: f64,
    pub preact_scale: f64,
    /// Gravimetric: the latest slope of the load cell over the model's rate.
    pub flow_ratio: Option<f64>,
    /// Gravimetric, a feed the plan closes (no reading to decide on: the animal left, the
    /// cell's link dropped, a hold too short for the cell): the flow it is taken to run at
    /// over the profile's curve ([`Program::fallback_ratio`]), set at the first scan of the
    /// hold without a reading, cleared (the estimate back at the table's flow) when a
    /// reading returns before the plan closed the feed. The hold and the feed's estimate
    /// follow it.
    pub fallback_ratio: Option<f64>,
    /// Gravimetric: (ms since the hold began, net reading) of the hold's first reading and
    /// of every new conversion after it (a reading that differs from the one before: a
    /// reading held between two conversions says nothing new, and its time is not the
    /// time it was taken).
    pub curve: Vec<(f64, f64)>,
    /// Gravimetric: the matched filter's running sums over this hold.
    pub matched: MatchSums,
}

/// What a feed's mass integration knew of the baffle's position ([`Feed::track`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PositionTrack {
    /// Time from the opening command on during which the position was not read, ms (summed
    /// over the scans that did not read it, each for the time since the scan before, and,
    /// when the servo's link read down, the time before it since the servo's data was last
    /// read: [`crate::image::HeldAges`]).
    pub unread_ms: f64,
    /// The latest scan read the position (a live link, the drive referenced).
    pub read: bool,
    /// The last opening read in this feed, mm above closed (0 before the opening).
    pub last_read_gap_mm: f64,
    /// The opening the latest scan integrated over, read or assumed, mm above closed.
    pub gap_mm: f64,
}

/// Running sums of the matched filter's normal equations (y reading, m template, d its time
/// derivative) over the samples of one hold.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MatchSums {
    pub n: usize,
    pub smm: f64,
    pub smd: f64,
    pub sdd: f64,
    pub sym: f64,
    pub syd: f64,
    pub syy: f64,
}

pub use crate::learning::{
    LEARN_HISTORY, Learned, RESEED_AFTER, RateUpdate, Screened, Spread, learn_key,
};

/// Template readings below this are noise and do not count in the matched filter, g.
const MATCH_MIN_G: f64 = 2.0;
/// Half-width of the template's central difference, samples.
const MATCH_DIFF: usize = 5;
/// Longest template kept (ms of hold at a 1 ms scan).
const MATCH_MAX_SAMPLES: usize = 5000;
/// Share of each feed's readings taken into its profile's template.
const TEMPLATE_GAIN: f64 = 0.2;

/// Share of each feed's load-cell slope ratio taken into its profile's typical one.
const FLOW_RATIO_GAIN: f64 = 0.2;

/// The largest flow scale a gravimetric preact is taken at (the estimators' bound).
const FLOW_SCALE_MAX: f64 = 1.1;

/// Bounds of the learned flow a gravimetric feed is planned at, over its profile's table: a
/// hopper a quarter or four times its table's flow has not that table (the configuration
/// check's business); within, the load cell closes the feed whatever the plan.
const PLANNED_FLOW_MIN: f64 = 0.25;
const PLANNED_FLOW_MAX: f64 = 4.0;
/// Delivered flows a key's median needs before its plan may leave [`FLOW_UNCONFIRMED`] of
/// the table: three, so that one disturbed feed is outvoted.
const PLANNED_FLOW_WIDE_AFTER: usize = 3;
/// The band, over the table, that a flow of too few feeds may move a plan within: the
/// delivered flow's median before [`PLANNED_FLOW_WIDE_AFTER`] feeds, and the load cell's
/// slope a plan-closed feed falls back on.
const FLOW_UNCONFIRMED: (f64, f64) = (0.8, 1.25);

/// A flow `ratio` over the key's reference curve as a factor on the profile's curve (the
/// profile is `profile_over_key` of the key's reference), within `band`; 1 without a
/// positive ratio.
fn profile_factor(ratio: Option<f64>, profile_over_key: f64, (lo, hi): (f64, f64)) -> f64 {
    ratio
        .filter(|r| r.is_finite() && *r > 0.0)
        .map_or(1.0, |r| r / profile_over_key.max(1e-9))
        .clamp(lo, hi)
}

/// A gravimetric preact is at most this multiple of the model's (closing stroke, flight and
/// lag at the planned rate): room for a flight and lag twice the configured guesses.
const PREACT_BOUND_FACTOR: f64 = 2.0;

/// The short straight-line fit of a gravimetric reading is over the conversions of the
/// last 20 ms (20 at a 1 ms scan and a 1 kHz cell: the end value of the fit has about half
/// the noise of one sample, and the flow's curvature over 20 ms is negligible) ...
const CELL_WINDOW_MS: f64 = 20.0;
/// ... and at least three conversions, however slow the cell (an 80 Hz cell has one or two
/// in 20 ms; three span 25 ms, over which the curvature is still small). The fit is used
/// once its conversions span [`CELL_SPAN_MS`] (as the twenty samples of a 1 ms scan did).
const CELL_MIN_CONVERSIONS: usize = 3;
const CELL_SPAN_MS: f64 = 19.0;

/// A gravimetric reading is the trough's predicted at the scan from the latest conversions
/// (a slow cell's reading is up to a conversion interval old: at 80 Hz and 600 g/s up to
/// 7.5 g behind, and by how much depends on where the close falls between conversions),
/// but never further than this many learned conversion intervals past the last
/// conversion: a reading that has stopped changing is not taken forward (the stuck-cell
/// check sees it as it is).
const EXTRAPOLATE_INTERVALS: f64 = 2.0;

/// The least-squares line through `samples` (time ms, value): (mean time, mean value,
/// slope per ms); the slope is None when all samples share one time.
fn fit_line(samples: &[(f64, f64)]) -> (f64, f64, Option<f64>) {
    let n = samples.len().max(1) as f64;
    let (st, sm) = samples
        .iter()
        .fold((0.0, 0.0), |(a, b), &(x, y)| (a + x, b + y));
    let (mt, mm) = (st / n, sm / n);
    let (num, den) = samples.iter().fold((0.0, 0.0), |(a, b), &(x, y)| {
        (a + (x - mt) * (y - mm), b + (x - mt) * (x - mt))
    });
    (mt, mm, (den > 0.0).then(|| num / den))
}

/// The least-squares line through `samples` evaluated at `t`; None with fewer than
/// [`CELL_MIN_CONVERSIONS`] samples or spanning less than [`CELL_SPAN_MS`].
fn line_at(samples: &[(f64, f64)], t: f64) -> Option<f64> {
    let span = match (samples.first(), samples.last()) {
        (Some(a), Some(b)) => b.0 - a.0,
        _ => 0.0,
    };
    if samples.len() < CELL_MIN_CONVERSIONS || span < CELL_SPAN_MS {
        return None;
    }
    let (mt, mm, slope) = fit_line(samples);
    Some(mm + slope.unwrap_or(0.0) * (t - mt))
}

/// Program states.
#[derive(Debug, Clone, PartialEq)]
pub enum State {
    /// Enabling the drive before the reference run; after a reset, with the feed the fault or
    /// emergency stop cut short (recorded once the baffle is home). A drive that kept its
    /// reference (an emergency stop, a drive alarm, a controller restarted beside a running
    /// drive) is first closed by an absolute move at the feed speed, then referenced: the
    /// reference run at the homing speed took 2.8 s from 28 mm, with feed flowing.
    PowerUp {
        since_ms: f64,
        feed: Option<Box<Feed>>,
        /// When that close was commanded (`None`: not commanded, or not possible).
        closing_since_ms: Option<f64>,
    },
    /// Reference run (the seed's ZRN); a feed cut short is finished when the baffle is home.
    Homing {
        since_ms: f64,
        feed: Option<Box<Feed>>,
    },
    /// Ready: waiting for an animal and its tag.
    Idle,
    /// Maintenance: the selector is not in automatic; jogging allowed.
    Manual,
    /// The feed's intent is on its way to the ledger; the baffle opens when it is durable.
    AwaitIntent { since_ms: f64, feed: Box<Feed> },
    /// Absolute move to the opening.
    Opening { since_ms: f64, feed: Box<Feed> },
    /// Timed hold at the opening.
    Holding { feed: Box<Feed> },
    /// Absolute move back to closed.
    Closing { since_ms: f64, feed: Box<Feed> },
    /// Closed; waiting for the last feed to land and the load cell to settle.
    Settling { since_ms: f64, feed: Box<Feed> },
    /// Emergency stop latched; the drive is halted and disabled.
    EStop { feed: Option<Box<Feed>> },
    /// A latched fault: the baffle is being closed (if it can be) and a reset is needed.
    /// `closing`: a close has been commanded. `manual`: the fault came in maintenance, where
    /// nothing moves by itself next to a technician: the drive is halted where it is, and
    /// the reset's reference run closes the baffle.
    Fault {
        closing: bool,
        feed: Option<Box<Feed>>,
        manual: bool,
    },
    /// Shut down: baffle closed, drive disabled.
    Off,
}

impl State {
    /// Short name for logs and the HMI.
    pub fn name(&self) -> &'static str {
        match self {
            State::PowerUp { .. } => "power_up",
            State::Homing { .. } => "homing",
            State::Idle => "idle",
            State::Manual => "manual",
            State::AwaitIntent { .. } => "await_intent",
            State::Opening { .. } => "opening",
            State::Holding { .. } => "holding",
            State::Closing { .. } => "closing",
            State::Settling { .. } => "settling",
            State::EStop { .. } => "estop",
            State::Fault { .. } => "fault",
            State::Off => "off",
        }
    }

    fn feed(&self) -> Option<&Feed> {
        match self {
            State::AwaitIntent { feed, .. }
            | State::Opening { feed, .. }
            | State::Holding { feed }
            | State::Closing { feed, .. }
            | State::Settling { feed, .. } => Some(feed),
            State::PowerUp { feed, .. }
            | State::Homing { feed, .. }
            | State::EStop { feed }
            | State::Fault { feed, .. } => feed.as_deref(),
            _ => None,
        }
    }

    fn feed_mut(&mut self) -> Option<&mut Feed> {
        match self {
            State::AwaitIntent { feed, .. }
            | State::Opening { feed, .. }
            | State::Holding { feed }
            | State::Closing { feed, .. }
            | State::Settling { feed, .. } => Some(feed),
            State::PowerUp { feed, .. }
            | State::Homing { feed, .. }
            | State::EStop { feed }
            | State::Fault { feed, .. } => feed.as_deref_mut(),
            _ => None,
        }
    }

    fn take_feed(&mut self) -> Option<Box<Feed>> {
        match std::mem::replace(self, State::Off) {
            State::AwaitIntent { feed, .. }
            | State::Opening { feed, .. }
            | State::Holding { feed }
            | State::Closing { feed, .. }
            | State::Settling { feed, .. } => Some(feed),
            State::PowerUp { feed, .. }
            | State::Homing { feed, .. }
            | State::EStop { feed }
            | State::Fault { feed, .. } => feed,
            _ => None,
        }
    }
}

/// Counters (the seed's D1000 and friends).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Counters {
    pub scans: u64,
    pub tags_accepted: u64,
    pub feeds_started: u64,
    pub feeds_completed: u64,
    pub feeds_aborted: u64,
    pub feeds_interrupted: u64,
    /// Sum of the estimated mass of all ended feeds, g.
    pub estimated_g: f64,
    /// Sum of the mass estimated to have left the hopper outside feeds (jogs, reference
    /// runs and halts from an opening; [`EventKind::DischargedOutsideFeed`]), g.
    pub outside_feeds_g: f64,
    /// Ended feeds whose estimate is not the model's best figure: the position went unread
    /// for part of the feed (basis `upper_bound`), or the feed was recorded with its baffle
    /// open (`left_open`); and their share of `estimated_g`, g.
    pub feeds_uncertain: u64,
    pub uncertain_estimated_g: f64,
    pub alarms_raised: u64,
    /// Visits not fed because the station could not start a feed (paused from the panel, an
    /// alarm standing, ...), each said once in a `NotFed` event with the cause.
    pub visits_not_ready: u64,
    /// Ended feeds the load cell measured, and the sum of their measured masses, g (what
    /// the ledger counts for them, where `estimated_g` has the model's figure).
    pub feeds_measured: u64,
    pub measured_g: f64,
}

/// Errors building the program.
#[derive(Debug, thiserror::Error)]
pub enum ProgramError {
    #[error("configuration: {0}")]
    Config(String),
    #[error(transparent)]
    Rates(#[from] rates::RateError),
}

/// Why the station cannot start a feed ([`Program::not_ready`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum NotReady {
    Stopping,
    DioLink,
    ServoLink,
    ScaleNotSeen,
    Alarms,
    Paused,
    NotAutomatic,
    BinEmpty,
    NotReferenced,
}

#[derive(Debug, Clone, Default)]
struct Acquisition {
    last_seq: u32,
    last_frame_ms: f64,
    /// The reader's latest frame (its seq) and when a scan first saw it, in every state:
    /// a frame that came during a feed is as old as that when the station is idle again.
    seen_seq: u32,
    seen_ms: f64,
    candidate: u64,
    count: u32,
    /// Armed by the rising edge of the entrance sensor: one feed per arrival.
    armed: bool,
    /// Each tag fed and when its latest feed ended (monotonic ms): its repeat window's
    /// start. Pruned of windows that have run out whenever a feed ends.
    fed: BTreeMap<u64, f64>,
    /// The latest feed of each tag in a previous run ([`Program::set_fed_before`]), on the
    /// wall clock until the next scan puts them on the monotonic one.
    fed_before: Vec<LastFed>,
    /// Tags already reported as ignored or refused in this visit (no event flood).
    reported: BTreeSet<u64>,
    /// The last visit said not fed because the station was not ready: its tag, the cause
    /// and the time of its latest frame. Said again for another tag or cause, or once the
    /// tag went unread for the tag age (a new visit).
    not_ready_said: Option<(u64, NotReady, f64)>,
    /// Without the entrance sensor: the tags decided (fed, refused, unknown, ignored as a
    /// repeat) in their current visit, each with its last frame's time. A visit is a run of
    /// a tag's frames none more than the tag age apart; a tag is neither decided nor
    /// reported again before its visit ends (at every debounced read it was counted as a
    /// new arrival, and an unknown tag at the reader flooded the event log).
    visits: BTreeMap<u64, f64>,
}

/// What the scans saw of the baffle ([`Program::left_open`]).
#[derive(Debug, Clone, Copy, Default)]
struct BaffleSeen {
    /// Seen open (above the closed tolerance) at least once in this run.
    ever_open: bool,
    /// Read closed (position and home switch) at the last scan with both links up.
    closed: bool,
    /// The opening (mm above the closed position) and home switch of that scan.
    last: Option<(f64, bool)>,
    /// What lifted the baffle since it was last read closed and at rest (a move above the
    /// closed position or a reference run commanded, whether or not the drive has been read
    /// moving yet): [`Program::baffle_unconfirmed`], [`Program::left_open`].
    moved: Option<&'static str>,
    /// Such a command went out in the last scan; `moved` takes its cause in the next.
    lift_pending: bool,
}

/// Why the baffle is not confirmed closed ([`Program::left_open`]).
#[derive(Debug, Clone, Copy)]
enum NotClosed<'a> {
    /// [`Command::StopNow`] ended the run with this reason.
    Stopped(&'a str),
    /// A previous run left it maybe open, and this run never read it closed.
    Before(&'a str),
    Homing,
    HomingFailed,
    /// Seen open and not read closed since: the last opening and home switch read.
    Seen(Option<(f64, bool)>),
    /// Lifted by a command (its cause) and not read closed and at rest since, though never
    /// seen open: the drive stopped answering, or was not referenced (a reference run cut
    /// short by a lost link, a drive restarted).
    Moved(&'static str),
}

/// Ledger acknowledgement time-out: an intent not durable after this is a ledger failure.
const INTENT_TIMEOUT_MS: f64 = 2000.0;
/// Beyond twice the stroke's time, what the close before a reference run gets to be read
/// closed (the drive's acknowledgement over a slow line, the home switch's confirmation).
const FAST_CLOSE_MARGIN_MS: f64 = 1000.0;
/// Shortest time a closing move gets before it can count as timed out.
const MIN_CLOSE_MS: f64 = 100.0;
/// After the drive reports the closed position, the home switch has this long to confirm.
const CLOSE_VERIFY_MS: f64 = 300.0;
/// How long a device may take to answer for the first time after the start before its link
/// counts as lost (a running link gets `safety.comm_loss_ms`).
const FIRST_CONTACT_MS: f64 = 2000.0;
/// What a planned feed leaves between its open time (hold and strokes) and the maximum open
/// time: the close command's way to the drive (a bus cycle, 10-30 ms on RTU at 9600 baud)
/// and scan jitter, with room to spare, so a feed that runs to plan never trips the watchdog.
const OPEN_MARGIN_MS: f64 = 100.0;
/// After a reset sent the drive an alarm reset, its alarm code is not acted on for this long:
/// the code read back may be a poll older than the reset, and a drive may clear its alarm a
/// few ms after taking the command (together a few bus cycles, 10-100 ms on RTU). A drive that has
/// not cleared its alarm in a second has not cleared it. The drive is in alarm meanwhile,
/// so it does not move, and the program waits in power-up for the alarm to clear.
const ALARM_RESET_MS: f64 = 1000.0;
/// How far up a drive may move with the upper limit switch made while a reference run that
/// began on it leaves it, mm (backlash and the counter's last pulse; a run going up is
/// stopped past it, within 50 ms at the seed's homing speed of 10 mm/s).
const LIMIT_UP_WINDOW_MM: f64 = 0.5;

/// The opening and the closing stroke to `baffle_mm` together under `cfg`'s limits, ms.
fn strokes_ms(cfg: &ProgramConfig, baffle_mm: f64) -> f64 {
    let stroke = TrapezoidMove::new(0.0, baffle_mm, cfg.servo.limits());
    2.0 * stroke.duration_s() * 1000.0
}

/// The rate curve a profile's feeds are planned on: its class's curve at the feed's slope,
/// scaled to the profile's `rate_g_per_s` where it gives one.
pub fn profile_curve(
    table: &RateTable,
    profile: &crate::config::Profile,
    slope_deg: f64,
) -> Result<RateCurve, rates::RateError> {
    let c = table.curve(&profile.pellet_class, slope_deg)?;
    Ok(match profile.rate_g_per_s {
        Some(r) => c.scaled_to(profile.baffle_mm, r),
        None => c,
    })
}

/// The hold of a feed of `grams` at the opening `baffle_mm` on `curve` under `cfg`'s mode,
/// servo limits and maximum open time, and the mass it predicts: `(hold_ms, predicted_g)`,
/// or why the program refuses the feed (its `RationNotFeasible` reason). The program plans
/// every feed with it, on the profile's curve times what it has learned; the configuration
/// check ([`ProgramConfig::check_operation`]) runs it on the curve as configured, so a
/// ration refused at every visit is refused when the file is read.
pub fn plan_hold(
    cfg: &ProgramConfig,
    curve: &RateCurve,
    baffle_mm: f64,
    grams: f64,
) -> Result<(f64, f64), String> {
    let limits = cfg.servo.limits();
    let closed = 0.0;
    let (hold_s, predicted) = match cfg.feed.mode {
        DosingMode::Timed | DosingMode::Learning | DosingMode::Gravimetric => {
            let p =
                plan_feed(curve, limits, closed, baffle_mm, grams).map_err(|e| e.to_string())?;
            (p.hold_s, p.predicted_g)
        }
        DosingMode::Naive => {
            let rate = curve.rate_g_per_s(baffle_mm);
            if rate <= 0.0 {
                return Err("no flow at the profile's opening".into());
            }
            let hold = grams / rate;
            (
                hold,
                predicted_mass_g(curve, limits, closed, baffle_mm, hold),
            )
        }
    };
    let hold_ms = hold_s * 1000.0;
    if !(hold_ms.is_finite() && hold_ms >= 0.0) {
        // Nothing learned or configured may open the baffle for a time that is not one.
        return Err(format!("hold of {hold_ms} ms is not a time"));
    }
    let open_ms = hold_ms + strokes_ms(cfg, baffle_mm);
    if open_ms + OPEN_MARGIN_MS > cfg.safety.max_open_ms {
        return Err(format!(
            "hold of {hold_ms:.0} ms with the strokes keeps the baffle open {open_ms:.0} ms, more \
             than the maximum open time {} ms less {OPEN_MARGIN_MS} ms",
            cfg.safety.max_open_ms
        ));
    }
    Ok((hold_ms, predicted))
}

/// The station program.
#[derive(Debug)]
pub struct Program {
    cfg: ProgramConfig,
    /// Rate curve per profile name (scaled to the profile's expected rate).
    curves: BTreeMap<String, RateCurve>,
    rations: Box<dyn RationPolicy>,
    state: State,
    alarms: BTreeSet<Alarm>,
    prev: InputImage,
    first_scan: bool,
    /// When the servo's data in the image was last read by the I/O side, while the image
    /// holds it after a failed transaction (`InputImage::held`, dated on the scan it came):
    /// `None` while its transactions succeed.
    servo_held_since_ms: Option<f64>,
    /// A reset was refused-worthy (a cause still present, [`Program::reset_refusal`]) while
    /// latched alarms waited for one: when the cause goes, [`EventKind::ResetReady`] says so.
    reset_blocked: bool,
    last_ms: f64,
    acq: Acquisition,
    next_feed_id: u64,
    servo_seq: u32,
    /// The seq of the last move we commanded, and its target.
    move_target: Option<(u32, i32)>,
    /// In a fault that closes: when its close was last seen outstanding (the first scan in
    /// `fault` after the command, or its last retry), for [`Program::sequence`]'s retry of a
    /// close the drive took but did not carry out.
    fault_close_ms: Option<f64>,
    link_down_since: [Option<f64>; 4],
    /// Each link has been up since the start (see [`FIRST_CONTACT_MS`]).
    link_seen: [bool; 4],
    opened_since_ms: Option<f64>,
    /// What the last scans saw of the baffle, for [`Program::left_open`].
    baffle_seen: BaffleSeen,
    /// Mass estimated to have left the hopper outside a feed since the baffle was last read
    /// closed, g, and what opened it ([`EventKind::DischargedOutsideFeed`]).
    outside_feed: (f64, Option<&'static str>),
    /// The profile of the latest feed planned: its curve stands for the bin's pellets in
    /// [`Program::integrate_outside_feed`] (the first profile before any feed).
    bin_profile: Option<String>,
    inhibit: bool,
    /// Since when the entrance sensor has read clear over a live I/O link (none: occupied).
    entrance_clear_since: Option<f64>,
    /// Until when the commanded jog up / down holds (monotonic ms): see
    /// [`COMMAND_JOG_LEASE_MS`].
    jog_until: (Option<f64>, Option<f64>),
    jogging: i8,
    /// When a reset sent the drive an alarm reset (monotonic ms); see [`ALARM_RESET_MS`].
    alarm_reset: Option<f64>,
    /// Both jogs have been seen released since maintenance began: only then does a jog move.
    jog_released: bool,
    shutdown: bool,
    /// [`Command::IoEnded`] was given: links that are down stay down.
    io_ended: bool,
    /// Why the baffle was not confirmed closed when [`Command::StopNow`] ended the run.
    stopped_left_open: Option<String>,
    /// A previous run left feeds open (a crash, a power cut): the baffle may stand open
    /// until this run reads it closed ([`Program::set_left_open_before`]).
    open_before: Option<String>,
    counters: Counters,
    learned: Learned,
    /// The latest scan interval, ms (sizes time windows kept as samples).
    last_period_ms: f64,
    /// The wall clock less the monotonic one at the last scan, ms: a change of at least
    /// [`WALL_CLOCK_STEP_MS`] between two scans is a step of the wall clock.
    wall_offset_ms: Option<f64>,
    /// Each learning key's reference rate at its opening, g/s: see
    /// [`Program::key_reference_g_per_s`].
    key_ref: BTreeMap<String, f64>,
    /// The load cell's conversion interval as the gravimetric holds' readings show it.
    conversions: ConversionClock,
    /// The drive has reported itself referenced since the start, and has not dropped its
    /// flag since other than in a reference run (which clears the drive's flag, not its
    /// counter): only then is its counter the baffle's position, and an absolute move to
    /// `travel_min_mm` a close. After power-up the counter reads 0 wherever the baffle is,
    /// so a "close" before the first reference run is a move back to where it started.
    referenced: bool,
    /// The upper limit switch was made when the current reference run was commanded (the
    /// station powered up, or left maintenance, on the switch).
    home_on_limit: bool,
    /// The drive's counter when the upper limit switch was first seen made in this power-up
    /// or reference run: the run may leave the switch, never move up from it.
    limit_from: Option<i32>,
}

impl Program {
    /// Builds the program; `first_feed_id` continues the ledger's numbering.
    pub fn new(
        cfg: ProgramConfig,
        table: &RateTable,
        rations: Box<dyn RationPolicy>,
        first_feed_id: u64,
    ) -> Result<Self, ProgramError> {
        let issues = cfg.validate(Some(table));
        if !issues.is_empty() {
            let msg: Vec<String> = issues
                .iter()
                .map(|i| format!("{}: {}", i.dotted(), i.message))
                .collect();
            return Err(ProgramError::Config(msg.join("; ")));
        }
        let mut curves = BTreeMap::new();
        let mut key_ref = BTreeMap::new();
        for p in &cfg.profiles {
            let c = profile_curve(table, p, cfg.feed.slope_deg)?;
            key_ref
                .entry(learn_key(&p.pellet_class, p.baffle_mm))
                .or_insert(c.rate_g_per_s(p.baffle_mm));
            curves.insert(p.name.clone(), c);
        }
        Ok(Program {
            cfg,
            curves,
            rations,
            state: State::PowerUp {
                since_ms: 0.0,
                feed: None,
                closing_since_ms: None,
            },
            alarms: BTreeSet::new(),
            prev: InputImage::default(),
            first_scan: true,
            servo_held_since_ms: None,
            reset_blocked: false,
            last_ms: 0.0,
            acq: Acquisition::default(),
            next_feed_id: first_feed_id.max(1),
            servo_seq: 0,
            move_target: None,
            fault_close_ms: None,
            link_down_since: [None; 4],
            link_seen: [false; 4],
            opened_since_ms: None,
            baffle_seen: BaffleSeen::default(),
            outside_feed: (0.0, None),
            bin_profile: None,
            inhibit: false,
            entrance_clear_since: None,
            jog_until: (None, None),
            jogging: 0,
            alarm_reset: None,
            jog_released: false,
            shutdown: false,
            io_ended: false,
            stopped_left_open: None,
            open_before: None,
            counters: Counters::default(),
            // The references are kept with what is learned, so that a saved state says what
            // its factors are relative to (see `Learned::anchor`).
            learned: Learned {
                reference_g_per_s: key_ref.clone(),
                ..Learned::default()
            },
            last_period_ms: 1.0,
            wall_offset_ms: None,
            key_ref,
            conversions: ConversionClock::default(),
            referenced: false,
            home_on_limit: false,
            limit_from: None,
        })
    }

    /// The rate at the opening that a learning key's class factor multiplies, g/s: the one
    /// of the first profile (in the configuration's order) with the key's pellet class and
    /// opening. One hopper has one flow per pellet class and opening, so every profile of a
    /// key plans on this curve times the learned factor once the key has learned one (before,
    /// each planned on its own curve times a factor learned from all of them: Lamb at
    /// 604 g/s and a profile of the same class and opening at 680 g/s, on a hopper flowing
    /// 604, left the second's feeds 11 % short for good). A profile's own `rate_g_per_s`
    /// plans its feeds until its key has learned something. With one profile per key (or
    /// profiles of one rate) this is that profile's curve, as in every earlier version.
    /// Since the reference depends on the configuration's order, it is saved with the
    /// learned state ([`Learned::reference_g_per_s`]) and a restored state is re-anchored to
    /// this one ([`Program::set_learned`]): a saved factor keeps the flow it stood for across
    /// a reordering of the profiles and a restart.
    pub fn key_reference_g_per_s(&self, key: &str) -> Option<f64> {
        self.key_ref.get(key).copied()
    }

    /// The current state.
    pub fn state(&self) -> &State {
        &self.state
    }

    /// Active alarms.
    pub fn alarms(&self) -> &BTreeSet<Alarm> {
        &self.alarms
    }

    /// Counters.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The configuration in force.
    pub fn config(&self) -> &ProgramConfig {
        &self.cfg
    }

    /// The feed in progress, if any.
    pub fn current_feed(&self) -> Option<&Feed> {
        self.state.feed()
    }

    /// True once a shutdown has completed: baffle closed (or the drive halted by an
    /// emergency stop) and no feed left to record.
    pub fn is_off(&self) -> bool {
        matches!(self.state, State::Off)
    }

    /// Why the baffle cannot be taken for closed at the end of a run in which it was seen
    /// open (over a live servo link with the drive referenced): the last position and home
    /// switch read while both links were up were not a closed baffle (a jam, an emergency
    /// stop held, a drive that stopped answering with the baffle open), or it was never
    /// read closed since. None if it was read closed last, or never seen open in this run
    /// (a station stopped before it moved says nothing of a baffle it did not open). A stop
    /// cut short in a reference run (the daemon's shutdown time-out) left the baffle where
    /// the run had driven it, its position unknown: not confirmed closed either; so did a
    /// reference run that failed with none done since. After a previous run that left a feed
    /// open ([`Program::set_left_open_before`]), a run that never read the baffle closed has
    /// not confirmed it closed either, whether or not it saw it open: it never reached the
    /// drive, or stopped before its reference run ended. [`Command::StopNow`] keeps the
    /// reason the state gave when it stopped the program.
    pub fn left_open(&self) -> Option<String> {
        self.not_closed().map(|n| match n {
            NotClosed::Stopped(why) => why.to_string(),
            NotClosed::Before(before) => {
                format!("{before}, and this run never read the baffle closed")
            }
            NotClosed::Homing => "the reference run had not ended: its position is unknown".into(),
            NotClosed::HomingFailed => "the reference run failed: its position is unknown".into(),
            NotClosed::Seen(Some((mm, home))) => format!(
                "last read at {mm:.2} mm with the home switch {}",
                if home { "made" } else { "open" }
            ),
            NotClosed::Seen(None) => "not read since it opened".into(),
            NotClosed::Moved(cause) => format!(
                "{cause} moved it, and it was not read closed since (the drive not \
                 answering, or not referenced)"
            ),
        })
    }

    /// [`Program::left_open`]'s cases, before they are put in words.
    fn not_closed(&self) -> Option<NotClosed<'_>> {
        if let Some(why) = &self.stopped_left_open {
            return Some(NotClosed::Stopped(why));
        }
        if let Some(before) = &self.open_before
            && !self.baffle_seen.closed
            && !self.baffle_seen.ever_open
        {
            return Some(NotClosed::Before(before));
        }
        if matches!(self.state, State::Homing { .. }) {
            return Some(NotClosed::Homing);
        }
        // A reference run that failed (timed out, the drive never came on) and none since:
        // where the baffle stands is not known, whatever this run saw of it.
        if !self.referenced && self.alarms.contains(&Alarm::HomingFailed) {
            return Some(NotClosed::HomingFailed);
        }
        let b = &self.baffle_seen;
        if b.ever_open && !b.closed {
            return Some(NotClosed::Seen(b.last));
        }
        b.moved.map(NotClosed::Moved)
    }

    /// Whether the baffle may stand open now, and what moved it: a move commanded since it
    /// was last read closed and at rest (in this very scan too, before the drive has
    /// answered), or any of [`Program::left_open`]'s cases. The daemon keeps this in the
    /// state directory, so that the next start knows the baffle may stand open if this run
    /// dies before it is read closed again (a crash in a jog, in a reference run).
    /// Stricter than [`Program::left_open`]: a move under way counts before it is seen.
    pub fn baffle_unconfirmed(&self) -> Option<&'static str> {
        if let Some(what) = self.baffle_seen.moved {
            return Some(what);
        }
        if self.baffle_seen.lift_pending {
            return Some(self.move_cause());
        }
        self.not_closed().map(|n| match n {
            NotClosed::Stopped(_) => "a stop before the baffle was read closed",
            NotClosed::Before(_) => "a previous run",
            NotClosed::Homing => "a reference run",
            NotClosed::HomingFailed => "a failed reference run",
            NotClosed::Seen(_) => "the baffle read open",
            NotClosed::Moved(cause) => cause,
        })
    }

    /// What the state the program is in moves the baffle for.
    fn move_cause(&self) -> &'static str {
        match &self.state {
            State::PowerUp { .. } | State::Homing { .. } => "a reference run",
            State::Manual => "a jog in maintenance",
            s if s.feed().is_some() => "a feed",
            _ => "a move of the baffle",
        }
    }

    /// Tells the program, before its first scan, that a previous run left feeds open (`why`
    /// says which): its baffle may stand open, so a run that never reads it closed does not
    /// end as one that closed it ([`Program::left_open`]).
    pub fn set_left_open_before(&mut self, why: Option<String>) {
        self.open_before = why;
    }

    /// Tells the program, before its first scan, the latest feed of each tag a previous run
    /// dispensed (the ledger's [`LastFed`]s: tag and end, on the wall clock), so that the
    /// repeat window runs on across a restart: the next scan puts each end on the monotonic
    /// clock by the wall time it reads, and a tag fed 27 s before a 60 s window's restart is
    /// ignored for the first 33 s. A feed of the tag this run ends first counts instead.
    pub fn set_fed_before(&mut self, fed: Vec<LastFed>) {
        self.acq.fed_before = fed;
    }

    /// The previous run's feeds ([`Program::set_fed_before`]) as their tags' repeat
    /// windows' starts, at the first scan after they were given.
    fn carry_repeat_window(&mut self, tick: Tick) {
        for f in std::mem::take(&mut self.acq.fed_before) {
            // An end after the wall clock now (the clock stepped back since, or the ledger's
            // clock was ahead) counts as now: the window then holds the tag for one window
            // at most, not for the clock's error on top of it.
            let age_ms = tick.wall_ms.saturating_sub(f.closed_wall_ms).max(0) as f64;
            if age_ms < self.cfg.acquisition.repeat_window_ms {
                let end = tick.mono_ms - age_ms;
                let at = self.acq.fed.entry(f.tag).or_insert(end);
                *at = at.max(end);
            }
        }
    }

    /// New feeds are blocked by [`Command::Inhibit`] (the panel's pause).
    pub fn inhibited(&self) -> bool {
        self.inhibit
    }

    /// The rate curve the program uses for a profile.
    pub fn curve(&self, profile: &str) -> Option<&RateCurve> {
        self.curves.get(profile)
    }

    /// One PLC cycle.
    pub fn scan(&mut self, tick: Tick, inp: &InputImage, out: &mut OutputImage, io: &mut ScanIo) {
        let now = tick.mono_ms;
        if self.first_scan {
            self.prev = inp.clone();
            self.last_ms = now;
            self.first_scan = false;
            self.state = State::PowerUp {
                since_ms: now,
                feed: None,
                closing_since_ms: None,
            };
            self.emit(
                io,
                tick,
                EventKind::State {
                    state: "power_up".into(),
                },
            );
        }
        self.watch_wall_clock(tick, io);
        self.carry_repeat_window(tick);
        let dt_s = ((now - self.last_ms) / 1000.0).max(0.0);
        if dt_s > 0.0 {
            self.last_period_ms = dt_s * 1000.0;
        }
        self.last_ms = now;
        self.counters.scans += 1;
        let before = self.state.name();

        // An animal that leaves while its feed runs or settles may take feed with it (the
        // simulated plant's eats the trough as it goes): the feed goes on and ends as it
        // would, but with no measured mass (a gravimetric one closes on its planned hold).
        // (A feed that began late in the visit, after a refill's wait, read 0.5 g of 698 in
        // the accuracy bench; the ledger kept 0.5 g and the hopper's count lost 698 g.) Gone
        // means clear for ANIMAL_LEFT_MS over a live I/O link, not a flicker of the beam.
        let clear = inp.links.dio && !inp.get(DI::AnimalAtEntrance);
        self.entrance_clear_since = match (clear, self.entrance_clear_since) {
            (false, _) => None,
            (true, since) => Some(since.unwrap_or(now)),
        };
        if self.cfg.acquisition.require_presence
            && self
                .entrance_clear_since
                .is_some_and(|t| now - t >= ANIMAL_LEFT_MS)
            && let Some(f) = self.state.feed_mut()
            && f.opened_ms.is_some()
            && !f.animal_left
        {
            f.animal_left = true;
            let (feed_id, tag) = (f.intent.feed_id, f.intent.tag);
            self.emit(io, tick, EventKind::AnimalLeft { feed_id, tag });
        }
        if self.cfg.acquisition.require_presence
            && self.entrance_clear_since.is_some()
            && matches!(self.state, State::Closing { .. } | State::Settling { .. })
            && let Some(f) = self.state.feed_mut()
            && f.opened_ms.is_some()
        {
            f.trough_disturbed = true;
        }
        let mut reset = inp.get(DI::ResetButton) && !self.prev.get(DI::ResetButton);
        let mut stop_now = false;
        for c in std::mem::take(&mut io.commands) {
            match c {
                Command::Reset => reset = true,
                Command::JogUp { on } => {
                    self.jog_until.0 = on.then_some(now + COMMAND_JOG_LEASE_MS)
                }
                Command::JogDown { on } => {
                    self.jog_until.1 = on.then_some(now + COMMAND_JOG_LEASE_MS)
                }
                Command::Inhibit { on } => {
                    if std::mem::replace(&mut self.inhibit, on) != on {
                        self.emit(io, tick, EventKind::FeedingPaused { paused: on });
                    }
                }
                Command::Shutdown => self.shutdown = true,
                Command::IoEnded { reason } => {
                    if !self.io_ended {
                        self.io_ended = true;
                        self.emit(io, tick, EventKind::IoEnded { reason });
                    }
                }
                Command::StopNow => stop_now = true,
            }
        }
        self.handle_acks(tick, io);
        // Dates the servo's held data on the scan its age first shows (or changes).
        match inp.held.servo {
            None => self.servo_held_since_ms = None,
            Some(age)
                if self.servo_held_since_ms.is_none() || self.prev.held.servo != Some(age) =>
            {
                self.servo_held_since_ms = Some(now - f64::from(age));
            }
            Some(_) => {}
        }
        self.integrate_feed_mass(inp, now, dt_s);
        self.integrate_outside_feed(tick, inp, dt_s, io);
        self.track_reference(tick, inp, out, io);
        self.safety(tick, inp, out, io);
        self.track_entrance(inp);
        if inp.tag.seq != self.acq.seen_seq {
            self.acq.seen_seq = inp.tag.seq;
            self.acq.seen_ms = tick.mono_ms;
            self.continue_visit(inp, tick.mono_ms);
        }
        if reset {
            self.reset(tick, inp, out, io);
        }
        self.sequence(tick, inp, out, io);
        // Last, so that nothing in this scan leaves `off` again (an e-stop, a fault).
        if stop_now {
            self.stop_now(tick, inp, io);
        }
        // Every ack has been seen by now, whichever way `sequence` returned.
        io.acks.clear();
        self.watch_reset_ready(tick, inp, io);
        self.lamps(out);
        if self.state.name() != before {
            self.emit(
                io,
                tick,
                EventKind::State {
                    state: self.state.name().into(),
                },
            );
        }
        self.prev = inp.clone();
    }

    /// Reports a step of the wall clock against the monotonic one ([`EventKind::WallClockStepped`]).
    /// Between two scans both clocks advance alike, however long the scan took; a time
    /// service slewing the clock changes their difference by at most 83 ms per second
    /// (chrony's default `maxslewrate`; the kernel's frequency limit alone is 0.5 ms/s),
    /// under 0.1 ms over a 1 ms scan and under a second over a scan stalled for ten, so a
    /// change of a second or more is a step (a time service's step or a clock set by hand).
    /// The program cannot tell which of the two times is right, so it feeds on (no alarm):
    /// a step back is caught by the ration policy's guard at the next decision, and the
    /// event, recorded in the ledger, dates a step forward for `feedstation ledger future`.
    fn watch_wall_clock(&mut self, tick: Tick, io: &mut ScanIo) {
        let offset = tick.wall_ms as f64 - tick.mono_ms;
        if let Some(prev) = self.wall_offset_ms.replace(offset) {
            let by = offset - prev;
            if by.abs() >= WALL_CLOCK_STEP_MS {
                let by_ms = by.round() as i64;
                self.emit(
                    io,
                    tick,
                    EventKind::WallClockStepped {
                        by_ms,
                        from_wall_ms: tick.wall_ms.saturating_sub(by_ms),
                    },
                );
            }
        }
    }

    fn emit(&mut self, io: &mut ScanIo, tick: Tick, kind: EventKind) {
        io.events.push(Event {
            t_ms: tick.mono_ms,
            wall_ms: tick.wall_ms,
            kind,
        });
    }

    /// Raises `alarm` unless it stands; `detail` is called only then, so a condition that
    /// persists (an e-stop held, an empty bin, a link down) formats nothing on the scans
    /// after the first.
    fn raise(
        &mut self,
        io: &mut ScanIo,
        tick: Tick,
        alarm: Alarm,
        detail: impl FnOnce() -> String,
    ) {
        if self.alarms.insert(alarm) {
            self.counters.alarms_raised += 1;
            let detail = detail();
            self.emit(io, tick, EventKind::AlarmRaised { alarm, detail });
        }
    }

    fn clear(&mut self, io: &mut ScanIo, tick: Tick, alarm: Alarm) {
        if self.alarms.remove(&alarm) {
            self.emit(io, tick, EventKind::AlarmCleared { alarm });
        }
    }

    fn command(&mut self, out: &mut OutputImage, kind: ServoCommandKind) -> u32 {
        self.servo_seq = self.servo_seq.wrapping_add(1).max(1);
        out.servo.seq = self.servo_seq;
        out.servo.kind = kind;
        self.move_target = match kind {
            ServoCommandKind::MoveAbs { target_pulses, .. } => {
                Some((self.servo_seq, target_pulses))
            }
            ServoCommandKind::Home { .. } => Some((self.servo_seq, 0)),
            _ => None,
        };
        // A move above the closed position, or a reference run (which starts wherever the
        // baffle stands), may leave the baffle open; a close cannot open a closed one.
        let s = &self.cfg.servo;
        self.baffle_seen.lift_pending |= match kind {
            ServoCommandKind::MoveAbs { target_pulses, .. } => {
                target_pulses > s.pulses(s.travel_min_mm + s.closed_tolerance_mm)
            }
            ServoCommandKind::Home { .. } => true,
            _ => false,
        };
        self.servo_seq
    }

    fn move_to(&mut self, out: &mut OutputImage, mm: f64, speed_mm_s: f64) -> u32 {
        let s = &self.cfg.servo;
        let mm = mm.clamp(s.travel_min_mm, s.travel_max_mm);
        let kind = ServoCommandKind::MoveAbs {
            target_pulses: s.pulses(mm),
            speed_pps: s.pps(speed_mm_s),
            accel_pps2: s.pps(s.accel_mm_per_s2),
        };
        self.command(out, kind)
    }

    fn close(&mut self, out: &mut OutputImage) {
        let (min, speed) = (self.cfg.servo.travel_min_mm, self.cfg.servo.speed_mm_per_s);
        self.move_to(out, min, speed);
    }

    /// In power-up, with the drive on and free of alarms: the fast close that comes before
    /// the reference run, while it runs (the time it was commanded), or `None` once the
    /// reference run is next. The close is an absolute move to `travel_min_mm` at the feed
    /// speed, commanded only to a drive that has kept its reference (`referenced`, and its
    /// `homed` flag still set over a live link), in automatic, with the baffle off closed;
    /// given twice the
    /// full travel's stroke time plus [`FAST_CLOSE_MARGIN_MS`] to be read closed. Whatever stops it (a
    /// jam, the reference dropped, the time used up) leaves the reference run, at the homing
    /// speed, to close the baffle as before; the run follows in every case, so the station
    /// is referenced again after every reset.
    fn close_before_homing(
        &mut self,
        tick: Tick,
        inp: &InputImage,
        out: &mut OutputImage,
        io: &mut ScanIo,
        commanded: Option<f64>,
    ) -> Option<f64> {
        let known = self.referenced && inp.links.servo && inp.servo.homed;
        // Only with the selector in automatic, where feeds move the baffle at this speed
        // anyway: in maintenance a technician may be at the hopper, and the reference run's
        // crawl is the only move a reset makes there (a fault in maintenance, a stop pressed
        // while jogging).
        let automatic = inp.get(DI::AutoMode);
        let opening = self.position_mm(inp) - self.cfg.servo.travel_min_mm;
        let mut tell = |p: &mut Program, fast: bool, why: &str| {
            let from_mm = known.then_some(opening);
            let why = why.to_owned();
            p.emit(io, tick, EventKind::PowerUpClose { fast, from_mm, why });
        };
        match commanded {
            None => {
                if known && opening <= self.cfg.servo.closed_tolerance_mm {
                    return None;
                }
                if !known {
                    tell(
                        self,
                        false,
                        "the drive has no reference: the baffle's position is unknown",
                    );
                    return None;
                }
                if !automatic {
                    tell(self, false, "the selector is in maintenance");
                    return None;
                }
                tell(self, true, "the drive kept its reference");
                self.close(out);
                Some(tick.mono_ms)
            }
            Some(since) => {
                let closed = self.move_done(inp) && self.is_closed(inp);
                let limit = self.strokes_ms(self.cfg.servo.travel_max_mm) + FAST_CLOSE_MARGIN_MS;
                let gave_way = if closed {
                    return None;
                } else if !known {
                    "the drive lost its reference during the close"
                } else if !automatic {
                    "the selector went to maintenance during the close"
                } else if tick.mono_ms - since > limit {
                    "the close was not read closed in time (a jam?)"
                } else {
                    return Some(since);
                };
                tell(self, false, gave_way);
                None
            }
        }
    }

    fn home(&mut self, out: &mut OutputImage) {
        let speed = self.cfg.servo.pps(self.cfg.servo.home_speed_mm_per_s);
        self.command(out, ServoCommandKind::Home { speed_pps: speed });
    }

    /// The commanded move has been accepted and finished at its target.
    fn move_done(&self, inp: &InputImage) -> bool {
        match self.move_target {
            Some((seq, target)) => {
                let window = (self.cfg.servo.pulses_per_mm * 0.1).max(1.0) as i64;
                inp.servo.acked_seq == seq
                    && inp.servo.in_position
                    && !inp.servo.moving
                    && (inp.servo.position_pulses as i64 - target as i64).abs() <= window
            }
            None => false,
        }
    }

    /// The baffle's position the drive reports, mm above closed.
    pub fn position_mm(&self, inp: &InputImage) -> f64 {
        self.cfg.servo.mm(inp.servo.position_pulses)
    }

    fn is_closed(&self, inp: &InputImage) -> bool {
        (self.position_mm(inp) - self.cfg.servo.travel_min_mm).abs()
            <= self.cfg.servo.closed_tolerance_mm
            && inp.get(DI::HomeSwitch)
    }

    /// Adds this scan's flow to the feed's estimate: the rate curve the feed was planned on
    /// (the profile's, scaled by the learned rate factor, 1 outside mode `learning`, and a
    /// gravimetric feed's fallback flow) at the baffle's opening, over the time since the last
    /// scan. The opening is the position read when the drive's counter is a height of the
    /// baffle: over a live servo link from a drive that is referenced, and in a reference run
    /// of a drive that was (the run clears the drive's flag, not its counter, until the home
    /// switch; the reset's run after an emergency stop or a fault closes a baffle that may
    /// stand open, 2.8 s at the homing speed from 28 mm, and that flow was left out before).
    /// So an emergency stop in the hold, the baffle held open by the brake, and a fault that
    /// cannot move are read throughout.
    ///
    /// Otherwise the position is not read, and the time is counted in
    /// [`PositionTrack::unread_ms`] once the opening was commanded (and, on the scan the
    /// servo's link reads down, the scans before it since its data was last read, which
    /// integrated the reading the image held: [`crate::image::HeldAges`]):
    /// - a lost servo link: the image keeps the last feedback, and the integration went on
    ///   at the last position read (an outage of 18 s in a hold was charged 3259.5 g);
    /// - a drive not referenced (it dropped its reference, `ReferenceLost`, and the reset's
    ///   reference run until it finds the switch): its counter then reads from wherever it
    ///   restarted, and the integration took no flow at all (`homed` false).
    ///
    /// Over unread time the opening is taken as the last one read, or the feed's opening
    /// while the opening move may still be under way (no hold started: the drive may carry
    /// out the move it was given). The baffle cannot open further by itself, so the estimate
    /// is then an upper bound ([`EstimateBasis::UpperBound`]).
    fn integrate_feed_mass(&mut self, inp: &InputImage, now: f64, dt_s: f64) {
        let read = self.position_is_height(inp);
        let read_gap = (self.position_mm(inp) - self.cfg.servo.travel_min_mm).max(0.0);
        let held_since = self.servo_held_since_ms;
        let curves = &self.curves;
        let Some(f) = self.state.feed_mut() else {
            return;
        };
        let was_read = std::mem::replace(&mut f.track.read, read);
        let gap = if read {
            f.track.last_read_gap_mm = read_gap;
            read_gap
        } else if let Some(opened) = f.opened_ms {
            if was_read && let Some(since) = held_since {
                // From the servo's last reading (or the opening command, if later) to the
                // scan before this one: those scans took the reading the image held.
                let before = now - dt_s * 1000.0;
                f.track.unread_ms += (before - since.max(opened)).max(0.0);
            }
            f.track.unread_ms += dt_s * 1000.0;
            let opening = if f.hold_started_ms.is_none() {
                f.intent.baffle_mm
            } else {
                0.0
            };
            f.track.last_read_gap_mm.max(opening)
        } else {
            0.0
        };
        f.track.gap_mm = gap;
        let factor = f.rate_factor * f.fallback_ratio.unwrap_or(1.0);
        // The curve the feed was planned on, so a planned hold estimates its target.
        let rate = match curves.get(&f.intent.profile) {
            Some(c) if gap > 0.0 => c.rate_g_per_s(gap) * factor,
            _ => 0.0,
        };
        f.estimated_g += rate * dt_s;
    }

    /// The baffle open with no feed in the state (a jog, a reference run or a fault's halt
    /// from an opening, a start after a crash): the mass the bin's curve gives for the
    /// openings read (a live servo link, the drive referenced) is summed, and when the
    /// baffle is read closed again it is added to the fill term's mass dispensed and told
    /// ([`EventKind::DischargedOutsideFeed`]). Openings not read (a lost link, a drive not
    /// referenced) add nothing: the sum is what was seen, a lower bound. The curve is the
    /// profile's as configured, not learned: a technician's jog is not planned on anything.
    /// The drive's counter is a height of the baffle: over a live servo link, from a drive
    /// that is referenced, or in a reference run of a drive that was (the run clears the
    /// drive's flag, not its counter, until the home switch). The one rule of both mass
    /// integrations, a feed's and [`Program::integrate_outside_feed`].
    fn position_is_height(&self, inp: &InputImage) -> bool {
        let homing = matches!(self.state, State::Homing { .. });
        inp.links.servo && (inp.servo.homed || (homing && self.referenced))
    }

    fn integrate_outside_feed(&mut self, tick: Tick, inp: &InputImage, dt_s: f64, io: &mut ScanIo) {
        if self.state.feed().is_some() || !self.position_is_height(inp) {
            return;
        }
        let gap = self.position_mm(inp) - self.cfg.servo.travel_min_mm;
        if gap > self.cfg.servo.closed_tolerance_mm {
            let profile =
                self.bin_profile
                    .as_deref()
                    .or(self.cfg.profiles.first().map(|p| p.name.as_str()));
            if let Some(c) = profile.and_then(|p| self.curves.get(p)) {
                let rate = c.rate_g_per_s(gap);
                if rate.is_finite() && rate > 0.0 {
                    self.outside_feed.0 += rate * dt_s;
                }
            }
            if self.outside_feed.1.is_none() {
                // Opened by a command of this run, or found open (a crash's, a halt's).
                let cause = self.baffle_seen.moved.unwrap_or(match self.state {
                    State::PowerUp { .. } | State::Homing { .. } => {
                        "the baffle found open before a reference run"
                    }
                    _ => self.move_cause(),
                });
                self.outside_feed.1 = Some(cause);
            }
        } else if self.outside_feed.0 > 0.0 {
            self.tell_outside_feed(tick, io);
        } else {
            self.outside_feed.1 = None;
        }
    }

    /// Ends the sum of [`Program::integrate_outside_feed`]: into the fill term, and told.
    fn tell_outside_feed(&mut self, tick: Tick, io: &mut ScanIo) {
        let (grams, cause) = std::mem::replace(&mut self.outside_feed, (0.0, None));
        if grams <= 0.0 {
            return;
        }
        self.learned.dispensed(grams);
        self.counters.outside_feeds_g += grams;
        let state = Some(Arc::new(self.learned.persisted()));
        self.emit(
            io,
            tick,
            EventKind::DischargedOutsideFeed {
                estimated_g: grams,
                cause: cause.unwrap_or("a move of the baffle").into(),
                state,
            },
        );
    }

    /// Raises `LedgerFailed` for every failure ack; the acks stay in `io.acks` for
    /// `sequence` (an intent made durable) and are cleared at the end of the scan.
    fn handle_acks(&mut self, tick: Tick, io: &mut ScanIo) {
        let failures: Vec<String> = io
            .acks
            .iter()
            .filter_map(|ack| match ack {
                LedgerAck::Failed {
                    feed_id: Some(id),
                    reason,
                } => Some(format!("feed {id}: {reason}")),
                LedgerAck::Failed {
                    feed_id: None,
                    reason,
                } => Some(reason.clone()),
                _ => None,
            })
            .collect();
        for detail in failures {
            self.raise(io, tick, Alarm::LedgerFailed, || detail);
        }
    }

    /// A lost link's alarm detail, for [`Program::raise`]: `device` (link `i`) not
    /// answering, "since the start" for one never reached in this run (a wrong address, a
    /// cable never plugged), as against one that went silent.
    fn not_answering(&self, i: usize, device: &'static str) -> impl FnOnce() -> String + use<> {
        let seen = self.link_seen[i];
        move || {
            if seen {
                format!("{device} not answering")
            } else {
                format!("{device} not answering since the start")
            }
        }
    }

    fn link_lost(&mut self, i: usize, up: bool, now: f64) -> bool {
        if up {
            self.link_down_since[i] = None;
            self.link_seen[i] = true;
            return false;
        }
        let since = *self.link_down_since[i].get_or_insert(now);
        // A device not yet reached since the start gets longer: nothing moves before the
        // I/O module has been read, and a first contact on a busy line (a serial port
        // opened, a TCP connect) may take longer than a running link may be silent.
        let allowed = if self.link_seen[i] {
            self.cfg.safety.comm_loss_ms
        } else {
            self.cfg.safety.comm_loss_ms.max(FIRST_CONTACT_MS)
        };
        now - since >= allowed
    }

    /// Follows the drive's reference ([`Program::referenced`]) over a live servo link. A
    /// drive that drops its `homed` flag other than in a reference run has lost its
    /// reference (a drive that restarted within the link's loss window: its counter and its
    /// flag are gone, with no alarm code), and its position is unknown. Where the program
    /// relies on it (idle, a feed, maintenance's absolute jogs) that is a latched fault,
    /// `ReferenceLost`, moving nothing (no absolute move means anything now), and the
    /// reset's reference run recovers; before, every feed was silently refused and the
    /// station sat idle with its ready lamp lit. A reference run started by itself would
    /// move the baffle next to the animal with no one told why.
    fn track_reference(
        &mut self,
        tick: Tick,
        inp: &InputImage,
        out: &mut OutputImage,
        io: &mut ScanIo,
    ) {
        if !inp.links.servo {
            return;
        }
        if inp.servo.homed {
            self.referenced = true;
            return;
        }
        // A reference run clears the drive's flag, not its counter.
        if !self.referenced || matches!(self.state, State::Homing { .. }) {
            return;
        }
        self.referenced = false;
        let relied_on = matches!(
            self.state,
            State::Idle
                | State::Manual
                | State::AwaitIntent { .. }
                | State::Opening { .. }
                | State::Holding { .. }
                | State::Closing { .. }
                | State::Settling { .. }
        );
        if relied_on {
            self.raise(io, tick, Alarm::ReferenceLost, || {
                "servo drive lost its reference (position unknown)".into()
            });
            // A feed whose baffle opened has lost track of it: it ends as interrupted (one
            // still waiting for its intent, as aborted: nothing was dispensed).
            let lost_track = self.state.feed().is_some_and(|f| f.opened_ms.is_some());
            self.fault(out, false, lost_track);
        }
    }

    /// Moves the program into the fault state, closing the baffle if the drive can move; in
    /// maintenance, halting it instead.
    fn fault(&mut self, out: &mut OutputImage, can_move: bool, interrupted: bool) {
        if matches!(self.state, State::EStop { .. } | State::Off) {
            return;
        }
        if matches!(
            self.state,
            State::Manual | State::Fault { manual: true, .. }
        ) {
            // Maintenance: as at the upper limit, stop where it is; no automatic move next
            // to a technician (a lost I/O module leaves the e-stop unreadable, too).
            if matches!(self.state, State::Manual) {
                self.command(out, ServoCommandKind::Halt);
                self.jogging = 0;
            }
            self.state = State::Fault {
                closing: false,
                feed: None,
                manual: true,
            };
            return;
        }
        // A close is outstanding only in a fault that commanded one: the move remembered
        // otherwise may be the opening (a fault that could not move left it in place).
        let already_closing = matches!(self.state, State::Fault { closing: true, .. });
        // The close is an absolute move to `travel_min_mm`: a close only for a drive that has
        // been referenced (see `referenced`). After power-up the counter reads 0 wherever the
        // baffle is, so a fault during the first reference run "closed" by driving the baffle
        // back up to where it started. Such a fault stops the reference run instead and the
        // reset's reference run closes the baffle. Not a reference run of its own (`Home`):
        // in a fault nothing supervises one (its completion and time-out are `homing`'s),
        // the I/O module with the home switch, the limit and the e-stop may be what was
        // lost, and a command queued over a lost servo link would reach the drive later,
        // unsupervised; a stopped baffle over the hopper is the state every fault that
        // cannot move (a drive alarm) already leaves.
        let can_close = can_move && self.referenced;
        if !self.referenced && matches!(self.state, State::Homing { .. }) {
            self.command(out, ServoCommandKind::Stop);
        }
        let mut feed = self.state.take_feed();
        if let Some(f) = feed.as_deref_mut() {
            f.aborted = true;
            f.interrupted |= interrupted;
        }
        self.fault_close_ms = None;
        let closing = if can_close && !already_closing {
            self.close(out);
            true
        } else {
            already_closing && can_move
        };
        self.state = State::Fault {
            closing,
            feed,
            manual: false,
        };
    }

    fn safety(&mut self, tick: Tick, inp: &InputImage, out: &mut OutputImage, io: &mut ScanIo) {
        let now = tick.mono_ms;
        // Links first: without the I/O module, no input can be trusted.
        let dio_lost = self.link_lost(2, inp.links.dio, now);
        let servo_lost = self.link_lost(1, inp.links.servo, now);
        let reader_lost = self.link_lost(0, inp.links.reader, now);
        // A configured load cell is watched from the start, with the first contact's grace
        // of every device (`link_lost`): the image has a reading only after a first good
        // one, so a cell dead from power-up (a wrong unit id, unplugged) went unnoticed and
        // every gravimetric feed closed on its plan. A reading seen means a cell is there,
        // whatever the configuration says (a program built without `load_cell`).
        let scale_expected = self.cfg.load_cell || inp.scale.is_some();
        let scale_lost = scale_expected && self.link_lost(3, inp.links.scale, now);
        if reader_lost {
            let detail = self.not_answering(0, "RFID reader");
            self.raise(io, tick, Alarm::ReaderLost, detail);
        } else if inp.links.reader {
            self.clear(io, tick, Alarm::ReaderLost);
        }
        if scale_lost {
            let detail = self.not_answering(3, "load cell");
            self.raise(io, tick, Alarm::ScaleLost, detail);
        } else if inp.links.scale {
            self.clear(io, tick, Alarm::ScaleLost);
        }
        // Latched: a lost I/O module always faults (the e-stop unreadable), and the fault
        // needs a reset; cleared with the link back, the fault stood with no alarm at all.
        if dio_lost {
            let detail = self.not_answering(2, "digital I/O module");
            self.raise(io, tick, Alarm::DioLost, detail);
        }

        // What the baffle is seen doing, whatever follows (an e-stop returns early): its
        // opening over a live link from a referenced drive.
        let seen_gap = (inp.links.servo && inp.servo.homed)
            .then(|| self.position_mm(inp) - self.cfg.servo.travel_min_mm);
        if let Some(gap) = seen_gap {
            self.baffle_seen.ever_open |= gap > self.cfg.servo.closed_tolerance_mm;
            if inp.links.dio {
                self.baffle_seen.closed = self.is_closed(inp);
                self.baffle_seen.last = Some((gap, inp.get(DI::HomeSwitch)));
            }
        }
        // A lift commanded in the last scan: what moved the baffle, until it is read closed
        // with the drive at rest and done with its last command.
        if std::mem::take(&mut self.baffle_seen.lift_pending) && self.baffle_seen.moved.is_none() {
            self.baffle_seen.moved = Some(self.move_cause());
        }
        if inp.links.servo
            && inp.servo.homed
            && inp.links.dio
            && self.is_closed(inp)
            && !inp.servo.moving
            && (self.move_target.is_none() || self.move_done(inp))
        {
            self.baffle_seen.moved = None;
        }
        // Emergency stop: halts the drive at once and latches. Digital inputs count only while
        // the I/O module's link is up (a lost link is handled below).
        if inp.links.dio && !inp.get(DI::EstopOk) {
            // The halt stops the baffle where it is, and an open one lets the hopper flow
            // until the reset closes it (review s57: 8.7 kg of a 450 g ration, the panel
            // saying nothing of it): said in the alarm where the baffle is read open.
            let open = seen_gap.filter(|&gap| gap > self.cfg.servo.closed_tolerance_mm);
            self.raise(io, tick, Alarm::EstopPressed, || match open {
                Some(mm) => format!(
                    "emergency stop pressed with the baffle open {mm:.1} mm: the hopper flows \
                     until the reset closes it"
                ),
                None => "emergency stop pressed".into(),
            });
            if !matches!(self.state, State::EStop { .. }) {
                self.command(out, ServoCommandKind::Halt);
                let mut feed = self.state.take_feed();
                if let Some(f) = feed.as_deref_mut() {
                    f.aborted = true;
                }
                self.state = State::EStop { feed };
            }
            return;
        }
        if matches!(self.state, State::EStop { .. }) {
            return;
        }
        if servo_lost {
            let open = self.opened_since_ms.is_some() || self.state.feed().is_some();
            let detail = self.not_answering(1, "servo drive");
            let detail = move || match open {
                true => detail() + " with the baffle open",
                false => detail(),
            };
            self.raise(io, tick, Alarm::ServoLinkLost, detail);
            // The open-time watchdog starts again from the baffle read open once the link is
            // back: the outage is this alarm's ("with the baffle open"), and the fault closes.
            // Counted on, it raised MaxOpenTime ("check for a jam") on the scan the link came
            // back, for a time nobody could see the baffle (review s57).
            self.opened_since_ms = None;
            let feeding = self.state.feed().is_some();
            if !matches!(self.state, State::Fault { .. }) || feeding {
                // A closing attempt: the command goes out if the link comes back.
                self.fault(out, true, feeding);
            }
            return;
        }
        if dio_lost {
            if !matches!(self.state, State::Fault { .. } | State::Off) {
                self.fault(out, true, false);
            }
            return;
        }
        if !inp.get(DI::UpperLimit)
            || !matches!(self.state, State::PowerUp { .. } | State::Homing { .. })
        {
            self.limit_from = None;
        }
        if inp.get(DI::UpperLimit) {
            let first = !self.alarms.contains(&Alarm::UpperLimitHit);
            self.raise(io, tick, Alarm::UpperLimitHit, || {
                "upper limit switch reached".into()
            });
            if matches!(self.state, State::Manual) {
                // Maintenance: stop where it is, no automatic move next to a technician. The
                // alarm latches (no automatic feed until a reset), but the program stays in
                // maintenance so that the technician can jog down off the switch: a reset is
                // refused while the switch is on, and a fault would allow no jog, so the
                // baffle would stay open on the switch. Jogging up stays refused (`manual`).
                if first || self.jogging > 0 {
                    self.command(out, ServoCommandKind::Halt);
                    self.jogging = 0;
                }
            } else if self.leaving_upper_limit(inp) {
                // Powered up (or left maintenance) on the switch: the reference run, which
                // drives down, is the way off it. The alarm latches (a reset once the station
                // is home), but the run goes on: stopped, an unreferenced drive cannot close
                // (see `fault`), a reset is refused while the switch is made and a fault
                // allows no jog, so the baffle stayed fully open over the hopper for good.
            } else if !matches!(self.state, State::Fault { .. }) {
                self.command(out, ServoCommandKind::Stop);
                self.fault(out, true, false);
            }
        }
        if inp.servo.alarm_code == 0 {
            self.alarm_reset = None;
        } else if !self.alarm_resetting(now) {
            self.alarm_reset = None;
            self.raise(io, tick, Alarm::ServoAlarm, || {
                crate::image::drive_alarm_detail(inp.servo.alarm_code)
            });
            if !matches!(self.state, State::Fault { .. }) {
                self.fault(out, false, false);
            }
        }
        // Maximum open time, whatever the state.
        let gap = self.position_mm(inp) - self.cfg.servo.travel_min_mm;
        let open = inp.servo.homed && gap > self.cfg.servo.closed_tolerance_mm;
        match (open, self.opened_since_ms) {
            (true, None) => self.opened_since_ms = Some(now),
            (false, _) => self.opened_since_ms = None,
            _ => {}
        }
        // Manual jogging and the reference run (which has its own time-out) are exempt.
        if let Some(since) = self.opened_since_ms
            && now - since > self.cfg.safety.max_open_ms
            && !matches!(self.state, State::Manual | State::Homing { .. })
        {
            let max_ms = self.cfg.safety.max_open_ms;
            self.raise(io, tick, Alarm::MaxOpenTime, || {
                format!("baffle open for more than {max_ms} ms")
            });
            if !matches!(self.state, State::Fault { .. }) {
                self.fault(out, inp.servo.alarm_code == 0, false);
            }
        }
    }

    /// The upper limit switch is made in power-up or in a reference run that began on it, and
    /// the drive has not moved up since the switch was first seen made (by more than
    /// `LIMIT_UP_WINDOW_MM`): the run is leaving the switch, or has not started yet. A switch
    /// made by a run that began off it, or a counter moving up on it (a reference run going
    /// the wrong way), stops the drive and faults as in every automatic state; so does a
    /// switch still made once the run has reached home (stuck), in `idle`, with the baffle
    /// closed.
    fn leaving_upper_limit(&mut self, inp: &InputImage) -> bool {
        let on_limit_from_start = match self.state {
            State::PowerUp { .. } => true,
            State::Homing { .. } => self.home_on_limit,
            _ => false,
        };
        if !on_limit_from_start {
            return false;
        }
        let pos = inp.servo.position_pulses;
        let from = *self.limit_from.get_or_insert(pos);
        let window = (self.cfg.servo.pulses_per_mm * LIMIT_UP_WINDOW_MM).max(1.0);
        (f64::from(pos) - f64::from(from)) <= window
    }

    /// The I/O module's link has been up (its inputs read) since the start: until then the
    /// drive is not enabled and no reference run starts (the e-stop is unknown).
    fn dio_seen(&self) -> bool {
        self.link_seen[2]
    }

    /// The opening and the closing stroke to `baffle_mm` together, ms.
    fn strokes_ms(&self, baffle_mm: f64) -> f64 {
        strokes_ms(&self.cfg, baffle_mm)
    }

    /// How long a gravimetric hold may wait for the load cell: the configured factor on the
    /// planned hold, but never so long that the baffle would trip the maximum open time
    /// (a feed that closes at its limit is recorded, one the watchdog stops is a fault).
    fn gravimetric_hold_limit_ms(&self, intent: &FeedIntent) -> f64 {
        let by_factor = intent.hold_ms * self.cfg.feed.gravimetric.max_hold_factor;
        let by_watchdog =
            self.cfg.safety.max_open_ms - OPEN_MARGIN_MS - self.strokes_ms(intent.baffle_mm);
        by_factor.min(by_watchdog).max(intent.hold_ms)
    }

    /// A drive alarm reset is on its way: sent less than [`ALARM_RESET_MS`] ago.
    fn alarm_resetting(&self, now: f64) -> bool {
        self.alarm_reset
            .is_some_and(|since| now - since <= ALARM_RESET_MS)
    }

    /// Why a reset now would be refused: a cause still present. None: it would be accepted.
    /// Refused while any cause is present, except the upper limit switch out of a fault or
    /// an emergency stop: what follows is a reference run, which drives down off the switch
    /// (see `leaving_upper_limit`); refused, a baffle stopped on the switch with an
    /// unreferenced drive could never be closed.
    fn reset_refusal(&self, inp: &InputImage) -> Option<crate::events::ResetRefused> {
        let reference_run_follows = matches!(self.state, State::EStop { .. } | State::Fault { .. });
        use crate::events::ResetRefused;
        if !inp.get(DI::EstopOk) {
            Some(ResetRefused::EstopPressed)
        } else if inp.get(DI::UpperLimit) && !reference_run_follows {
            Some(ResetRefused::UpperLimit)
        } else if !inp.links.servo {
            Some(ResetRefused::ServoLink)
        } else if !inp.links.dio {
            Some(ResetRefused::DioLink)
        } else {
            None
        }
    }

    /// Says once ([`EventKind::ResetReady`]) when latched alarms that waited for a reset
    /// can now be cleared by one, because the cause that would have refused it went (a link
    /// answering again, the e-stop released). Before, a station whose devices all answered
    /// again stayed in its fault with nothing in the log after "device link recovered" and
    /// the self-clearing alarms' "alarm cleared" (review s56): it looked stuck.
    /// The raised alarms that wait for a reset ([`Alarm::latched`]).
    fn latched_alarms(&self) -> Vec<Alarm> {
        self.alarms
            .iter()
            .copied()
            .filter(|a| a.latched())
            .collect()
    }

    /// Latched alarms stand and, as of the last scan, nothing blocks a reset: the state
    /// [`EventKind::ResetReady`] announces, for the panel's status.
    pub fn reset_ready(&self) -> bool {
        !self.reset_blocked && self.alarms.iter().any(|a| a.latched())
    }

    fn watch_reset_ready(&mut self, tick: Tick, inp: &InputImage, io: &mut ScanIo) {
        // Every scan: the list is made only for the announcement.
        let latched = self.alarms.iter().any(|a| a.latched());
        let blocked = latched && self.reset_refusal(inp).is_some();
        if self.reset_blocked && !blocked && latched {
            let alarms = self.latched_alarms();
            self.emit(io, tick, EventKind::ResetReady { alarms });
        }
        self.reset_blocked = blocked;
    }

    fn reset(&mut self, tick: Tick, inp: &InputImage, out: &mut OutputImage, io: &mut ScanIo) {
        let refused = self.reset_refusal(inp);
        if refused.is_some() {
            let accepted = false;
            self.emit(io, tick, EventKind::Reset { accepted, refused });
            return;
        }
        let accepted = true;
        self.emit(io, tick, EventKind::Reset { accepted, refused });
        if inp.servo.alarm_code != 0 {
            self.command(out, ServoCommandKind::ResetAlarm);
            self.alarm_reset = Some(tick.mono_ms);
        }
        let latched = self.latched_alarms();
        for a in latched {
            self.clear(io, tick, a);
        }
        if matches!(self.state, State::EStop { .. } | State::Fault { .. }) {
            // The open-time watchdog restarts: the reference run gets its own chance to close.
            // Only here: a reset outside a fault or an emergency stop leads to no reference
            // run, so it must not extend an open baffle's time.
            self.opened_since_ms = None;
            // A feed cut short is kept until the baffle is home, then recorded.
            let feed = self.state.take_feed();
            self.state = State::PowerUp {
                since_ms: tick.mono_ms,
                feed,
                closing_since_ms: None,
            };
        }
    }

    /// [`Command::StopNow`]: a feed still open is recorded as interrupted, and the program is
    /// off (its outputs: drive disabled, lamps off), keeping why the baffle is not confirmed
    /// closed for [`Program::left_open`].
    fn stop_now(&mut self, tick: Tick, inp: &InputImage, io: &mut ScanIo) {
        if self.is_off() {
            return;
        }
        self.shutdown = true;
        self.stopped_left_open = self.left_open();
        // What was seen flow outside a feed until now is told, the baffle still open.
        self.tell_outside_feed(tick, io);
        if let Some(mut f) = self.state.take_feed() {
            f.interrupted = true;
            self.end_feed(tick, inp, &f, io);
        }
        self.state = State::Off;
    }

    fn end_feed(&mut self, tick: Tick, inp: &InputImage, feed: &Feed, io: &mut ScanIo) {
        let outcome = if feed.interrupted {
            FeedOutcome::Interrupted
        } else if feed.aborted {
            FeedOutcome::Aborted
        } else {
            FeedOutcome::Completed
        };
        let settled = (!feed.settle_samples.is_empty())
            .then(|| feed.settle_samples.iter().sum::<f64>() / feed.settle_samples.len() as f64);
        // Only a feed that went through settling is measured: one recorded after a fault or
        // an emergency stop (at the fault's close, or after the reset's reference run, maybe
        // minutes later with the animal at the trough) is charged its estimate, as one whose
        // animal left: the reading then is no measurement of the feed.
        let measured = match (feed.scale_before_g, inp.scale) {
            (Some(b), Some(s))
                if feed.opened_ms.is_some()
                    && feed.settled
                    && inp.links.scale
                    && !feed.unsettled
                    && !feed.animal_left
                    && !feed.trough_disturbed =>
            {
                Some(settled.unwrap_or(s.grams) - b)
            }
            _ => None,
        };
        // Counted before learning, so that the state a learning event carries (the daemon's
        // crash-time save) includes this feed's mass.
        if feed.opened_ms.is_some() {
            self.learned.dispensed(measured.unwrap_or(feed.estimated_g));
        }
        if let Some(m) = measured {
            self.counters.feeds_measured += 1;
            self.counters.measured_g += m;
        }
        if outcome == FeedOutcome::Completed
            && let Some(m) = measured
        {
            self.learn(tick, feed, m, io);
        }
        let hold = match (feed.hold_started_ms, feed.hold_ended_ms) {
            (Some(a), Some(b)) => b - a,
            (Some(a), None) => tick.mono_ms - a,
            _ => 0.0,
        };
        // What kind of number the estimate is (see `integrate_feed_mass`). A feed recorded
        // with its baffle read open or, unread, taken to be open (a stop over a lost link, a
        // stop before the drive came on after a reset) leaves out what flows after the
        // record: it bounds nothing.
        let t = &feed.track;
        let basis = if feed.opened_ms.is_some() && t.gap_mm > self.cfg.servo.closed_tolerance_mm {
            EstimateBasis::LeftOpen
        } else if t.unread_ms > 0.0 {
            EstimateBasis::UpperBound
        } else {
            EstimateBasis::Positions
        };
        let result = FeedResult {
            feed_id: feed.intent.feed_id,
            outcome,
            actual_hold_ms: hold,
            estimated_g: feed.estimated_g,
            measured_g: measured,
            closed_wall_ms: tick.wall_ms,
            basis: Some(basis),
            unread_ms: Some(t.unread_ms),
        };
        self.rations.saw_feed_time(tick.wall_ms);
        match outcome {
            FeedOutcome::Completed => self.counters.feeds_completed += 1,
            FeedOutcome::Aborted => self.counters.feeds_aborted += 1,
            FeedOutcome::Interrupted => self.counters.feeds_interrupted += 1,
        }
        self.counters.estimated_g += feed.estimated_g;
        if basis != EstimateBasis::Positions {
            self.counters.feeds_uncertain += 1;
            self.counters.uncertain_estimated_g += feed.estimated_g;
        }
        if feed.opened_ms.is_some() {
            // Unmeasured, the estimate is charged whatever its basis: an upper bound is the
            // cautious figure for a ruminant (an animal over-charged misses part of a meal;
            // one under-charged may be fed into acidosis).
            let grams = measured.unwrap_or(feed.estimated_g);
            // Charged at the decision (the intent's wall time), in the meal window and on
            // the day that granted it: a feed held through an e-stop and closed after the
            // reset was charged to the window of the reset, whose own meal it then used up.
            self.rations
                .record_fed(feed.intent.tag, grams, feed.intent.wall_ms);
            let window = self.cfg.acquisition.repeat_window_ms;
            self.acq.fed.retain(|_, at| tick.mono_ms - *at < window);
            self.acq.fed.insert(feed.intent.tag, tick.mono_ms);
        }
        io.requests.push(LedgerRequest::Result(result));
        self.emit(
            io,
            tick,
            EventKind::FeedEnded {
                feed_id: feed.intent.feed_id,
                tag: feed.intent.tag,
                outcome,
                target_g: feed.intent.target_g,
                estimated_g: feed.estimated_g,
                basis: Some(basis),
                measured_g: measured,
            },
        );
    }

    fn ready_for_feed(&self, inp: &InputImage) -> bool {
        self.not_ready(inp).is_none()
    }

    /// Why the station cannot start a feed now (None: it can), the first cause in the order
    /// a technician would look.
    fn not_ready(&self, inp: &InputImage) -> Option<NotReady> {
        Some(if self.shutdown {
            NotReady::Stopping
        } else if !inp.links.dio {
            NotReady::DioLink
        } else if !inp.links.servo {
            NotReady::ServoLink
        } else if self.cfg.load_cell && !self.link_seen[3] {
            // A configured load cell not yet reached since the start: no feed before it
            // answers (a gravimetric one would close on its plan unseen) or, after the
            // first contact's grace, its alarm stops them.
            NotReady::ScaleNotSeen
        } else if !self.alarms.is_empty() {
            NotReady::Alarms
        } else if self.inhibit {
            NotReady::Paused
        } else if !inp.get(DI::AutoMode) {
            NotReady::NotAutomatic
        } else if !inp.get(DI::BinHasFeed) {
            NotReady::BinEmpty
        } else if !inp.servo.homed {
            NotReady::NotReferenced
        } else {
            return None;
        })
    }

    /// A [`NotReady`] cause as a visit's reason not to feed.
    fn not_ready_text(&self, why: NotReady) -> String {
        match why {
            NotReady::Stopping => "the station is stopping".into(),
            NotReady::DioLink => "the digital I/O module is not answering".into(),
            NotReady::ServoLink => "the servo drive is not answering".into(),
            NotReady::ScaleNotSeen => "the load cell has not answered since the start".into(),
            // In the panel's words, as its alarm list shows them.
            NotReady::Alarms => match self.alarms.iter().collect::<Vec<_>>()[..] {
                [a] => format!("alarm standing: {} ({})", a.title(), a.remedy()),
                ref all => {
                    let titles: Vec<&str> = all.iter().map(|a| a.title()).collect();
                    format!("alarms standing: {}", titles.join(", "))
                }
            },
            NotReady::Paused => "feeding is paused from the panel (resume it there)".into(),
            NotReady::NotAutomatic => "the selector is not in automatic".into(),
            NotReady::BinEmpty => "the bin level sensor reports no feed".into(),
            NotReady::NotReferenced => "the drive has no reference (a reference run is due)".into(),
        }
    }

    fn sequence(&mut self, tick: Tick, inp: &InputImage, out: &mut OutputImage, io: &mut ScanIo) {
        let now = tick.mono_ms;
        // A wall clock behind the ledger (not set after a reboot, stepped back): the policy
        // refuses every meal until it passes the newest feed; the alarm says why on the
        // panel, and clears by itself once the clock is right.
        match self.rations.wall_clock_problem(tick.wall_ms) {
            Some(why) => self.raise(io, tick, Alarm::ClockBehindLedger, || why),
            None => self.clear(io, tick, Alarm::ClockBehindLedger),
        }
        // Bin level: a plain (non-latched) condition.
        if !inp.get(DI::BinHasFeed) && inp.links.dio {
            self.raise(io, tick, Alarm::BinEmpty, || {
                "bin level sensor reports no feed".into()
            });
        } else if inp.get(DI::BinHasFeed) {
            // Fed again after the sensor reported empty: a refill (the fill term restarts).
            if self.alarms.contains(&Alarm::BinEmpty) {
                let dispensed_g = self.learned.hopper.dispensed_g;
                self.learned
                    .refill_seen(self.cfg.feed.learning.noise_sd_pct);
                // Saved too: a crash after a refill would otherwise restore the fill term
                // of the bin that ran empty.
                let state = Some(Arc::new(self.learned.persisted()));
                self.emit(io, tick, EventKind::RefillSeen { dispensed_g, state });
            }
            self.clear(io, tick, Alarm::BinEmpty);
        }
        let servo = self.cfg.servo.clone();
        let state = std::mem::replace(&mut self.state, State::Off);
        self.state = match state {
            State::PowerUp {
                since_ms,
                feed,
                closing_since_ms,
            } => {
                if self.shutdown {
                    // Stopping before the drive came on: a feed cut short ends here, its
                    // baffle's position unconfirmed.
                    if let Some(mut f) = feed {
                        f.interrupted = true;
                        self.end_feed(tick, inp, &f, io);
                    }
                    State::Off
                } else if self.dio_seen() && inp.servo.servo_on && inp.servo.alarm_code == 0 {
                    match self.close_before_homing(tick, inp, out, io, closing_since_ms) {
                        Some(closing) => State::PowerUp {
                            since_ms,
                            feed,
                            closing_since_ms: Some(closing),
                        },
                        None => {
                            self.home_on_limit = inp.get(DI::UpperLimit);
                            self.home(out);
                            State::Homing {
                                since_ms: now,
                                feed,
                            }
                        }
                    }
                } else {
                    if now - since_ms > servo.homing_timeout_ms {
                        self.raise(io, tick, Alarm::HomingFailed, || {
                            format!(
                                "drive not on and free of alarms after {} ms",
                                servo.homing_timeout_ms
                            )
                        });
                        // Back into the state first: `fault` takes the feed from it (and
                        // ignores a program that is off).
                        self.state = State::PowerUp {
                            since_ms,
                            feed,
                            closing_since_ms,
                        };
                        self.fault(out, false, false);
                        return;
                    }
                    State::PowerUp {
                        since_ms,
                        feed,
                        closing_since_ms,
                    }
                }
            }
            State::Homing { since_ms, feed } => {
                if inp.servo.homed && self.move_done(inp) && self.is_closed(inp) {
                    if let Some(f) = feed {
                        self.end_feed(tick, inp, &f, io);
                    }
                    self.emit(io, tick, EventKind::Homed);
                    self.acq.armed = false;
                    if self.shutdown {
                        State::Off
                    } else {
                        State::Idle
                    }
                } else if now - since_ms > servo.homing_timeout_ms {
                    self.raise(io, tick, Alarm::HomingFailed, || {
                        format!(
                            "reference run not done after {} ms",
                            servo.homing_timeout_ms
                        )
                    });
                    // The drive is told to stop searching: a reference run left in force
                    // would go on moving (into the end stop, with a broken home switch).
                    self.command(out, ServoCommandKind::Stop);
                    self.state = State::Homing { since_ms, feed };
                    self.fault(out, false, false);
                    return;
                } else {
                    State::Homing { since_ms, feed }
                }
            }
            State::Idle => {
                if self.shutdown {
                    State::Off
                } else if !inp.get(DI::AutoMode) {
                    // A jog held (or a panel's jog still renewed) from before does not move
                    // the baffle: both jogs must be seen released in maintenance first.
                    self.jog_released = self.jogs(tick, inp) == (false, false);
                    State::Manual
                } else {
                    self.acquire(tick, inp, io).unwrap_or(State::Idle)
                }
            }
            State::Manual => self.manual(tick, inp, out, io),
            State::AwaitIntent { since_ms, feed } => {
                let durable = io.acks.iter().any(|a| {
                    matches!(a, LedgerAck::IntentDurable { feed_id } if *feed_id == feed.intent.feed_id)
                });
                if self.alarms.contains(&Alarm::LedgerFailed) {
                    // Nothing opened. The result goes out anyway: should the intent become
                    // durable late, the ledger has the feed closed (aborted, nothing
                    // dispensed), not left open for the next start to call interrupted.
                    let mut f = feed;
                    f.aborted = true;
                    self.end_feed(tick, inp, &f, io);
                    State::Idle
                } else if durable {
                    if !self.ready_for_feed(inp) {
                        // Conditions changed while waiting: record it as aborted, closed.
                        let mut f = feed;
                        f.aborted = true;
                        self.end_feed(tick, inp, &f, io);
                        State::Idle
                    } else {
                        let mm = servo.travel_min_mm + feed.intent.baffle_mm;
                        self.move_to(out, mm, servo.speed_mm_per_s);
                        let mut feed = feed;
                        feed.opened_ms = Some(now);
                        State::Opening {
                            since_ms: now,
                            feed,
                        }
                    }
                } else if now - since_ms > INTENT_TIMEOUT_MS {
                    self.raise(io, tick, Alarm::LedgerFailed, || {
                        format!(
                            "feed {}: intent not durable after {INTENT_TIMEOUT_MS} ms",
                            feed.intent.feed_id
                        )
                    });
                    // As above: the ledger gets the feed closed, whenever it writes.
                    let mut f = feed;
                    f.aborted = true;
                    self.end_feed(tick, inp, &f, io);
                    State::Idle
                } else {
                    State::AwaitIntent { since_ms, feed }
                }
            }
            State::Opening { since_ms, mut feed } => {
                if self.move_done(inp) {
                    feed.hold_started_ms = Some(now);
                    self.conversions.restart();
                    self.emit(
                        io,
                        tick,
                        EventKind::FeedHoldStarted {
                            feed_id: feed.intent.feed_id,
                        },
                    );
                    State::Holding { feed }
                } else if now - since_ms > servo.move_timeout_ms {
                    self.raise(io, tick, Alarm::MoveTimeout, || {
                        "opening move timed out".into()
                    });
                    self.state = State::Opening { since_ms, feed };
                    self.fault(out, true, false);
                    return;
                } else if self.shutdown {
                    feed.aborted = true;
                    self.close(out);
                    State::Closing {
                        since_ms: now,
                        feed,
                    }
                } else {
                    State::Opening { since_ms, feed }
                }
            }
            State::Holding { mut feed } => {
                let start = feed.hold_started_ms.unwrap_or(now);
                // The cell decides nothing once the animal has left (it may have eaten from
                // the trough): the planned hold closes the feed, as a timed one. Nor while
                // the entrance is clear before it counts as gone: a leaving animal takes
                // from the trough as it goes (the simulated one empties it), and in the
                // ANIMAL_LEFT_MS until it counted as gone the cell read a trough that had
                // lost what the hold had put in it and held the gate open to make it up (a
                // 450 g feed of the accuracy bench came out 568 g). A beam cleared for a
                // moment only suspends the cell, as a dropout of its link does.
                let entrance_clear =
                    self.cfg.acquisition.require_presence && self.entrance_clear_since.is_some();
                let reading = self
                    .gravimetric_reading(inp, &feed)
                    .filter(|_| !feed.planned_close && !feed.animal_left && !entrance_clear);
                let done = match reading {
                    // Closed loop: close when the trough has the target less the preact, or
                    // at the hold limit whatever the scale says.
                    Some(net) => {
                        // A dropout that ended before the plan closed the feed: the cell
                        // decides again, so this is no fallback feed, and its estimate is at
                        // the table's flow as the same feed's without the dropout (the
                        // ratio is at least 0.8).
                        if let Some(r) = feed.fallback_ratio.take() {
                            feed.estimated_g /= r;
                        }
                        if self.load_cell_stuck(now, start, net, &mut feed) {
                            let stuck_ms = self.cfg.feed.gravimetric.stuck_ms;
                            self.raise(io, tick, Alarm::StuckLoadCell, || {
                                format!(
                                    "load cell reading unchanged for {stuck_ms} ms with the gate \
                                     open"
                                )
                            });
                            self.state = State::Holding { feed };
                            self.fault(out, true, false);
                            return;
                        }
                        // Only a new conversion is a sample of the trough, taken now (a
                        // reading held since an earlier scan is that scan's sample); a cell
                        // that converts every scan gives one every scan, repeats included.
                        let changed = self.conversions.observe(now, net);
                        let fresh = changed || self.conversions.every_scan(self.last_period_ms);
                        let sample = fresh.then_some((now, net));
                        if let Some(c) = sample {
                            feed.cell_window.push_back(c);
                        }
                        while feed.cell_window.len() > CELL_MIN_CONVERSIONS
                            && feed
                                .cell_window
                                .front()
                                .is_some_and(|f| f.0 <= now - CELL_WINDOW_MS)
                        {
                            feed.cell_window.pop_front();
                        }
                        // Where the fits are read: now, or as far past the last conversion
                        // as the learned interval allows.
                        let at = self.reading_time(now, &feed);
                        // The preact scales with the flow the load cell sees in this feed
                        // (it is mostly mass in the air and in the closing stroke).
                        let (slope_scale, fitted) = self.flow_scale(start, sample, at, &mut feed);
                        let since_start = sample.map(|(t, y)| (t - start, y));
                        if let Some(c) = since_start {
                            feed.curve.push(c);
                        }
                        let scale = self
                            .matched_scale(&mut feed, since_start)
                            .unwrap_or(slope_scale);
                        // Whatever the estimators made of this feed, the close condition
                        // only ever compares numbers.
                        let scale = if scale.is_finite() { scale } else { 1.0 };
                        feed.preact_scale = scale;
                        // A straight-line fit is a less noisy reading of the trough than one
                        // sample: over the steady flow once there is one, else over the last
                        // few conversions (short feeds close before the flow is steady).
                        let reading = fitted
                            .or_else(|| line_at(feed.cell_window.make_contiguous(), at))
                            .filter(|r| r.is_finite())
                            .unwrap_or(net);
                        let reached = reading >= feed.intent.target_g - feed.preact_g * scale;
                        let limit = now - start >= self.gravimetric_hold_limit_ms(&feed.intent);
                        feed.limit_closed = limit && !reached;
                        reached || limit
                    }
                    None => {
                        let gravimetric = self.cfg.feed.mode == DosingMode::Gravimetric;
                        // Gravimetric with no reading to decide on: the plan closes the feed,
                        // at the flow the cell has shown for the key rather than the table's
                        // (on the table's, a ram feed whose animal left early came out 11 %
                        // short where the hopper ran 11 % slower than its table), within the
                        // hold limit (which the maximum open time bounds). What was
                        // integrated at the table's flow so far is taken at that flow too.
                        if gravimetric && feed.fallback_ratio.is_none() {
                            let r = self.fallback_ratio(&feed);
                            feed.estimated_g *= r;
                            feed.fallback_ratio = Some(r);
                        }
                        let hold = match feed.fallback_ratio {
                            Some(r) => (feed.intent.hold_ms / r)
                                .min(self.gravimetric_hold_limit_ms(&feed.intent)),
                            None => feed.intent.hold_ms,
                        };
                        let done = now - start >= hold;
                        // The plan closed it, not the cell, so it teaches no preact (a
                        // dropout's feed was learned as if the cell had closed it).
                        if done && gravimetric {
                            feed.planned_close = true;
                        }
                        done
                    }
                };
                if done || self.shutdown {
                    if !done {
                        feed.aborted = true;
                    }
                    feed.hold_ended_ms = Some(now);
                    self.close(out);
                    State::Closing {
                        since_ms: now,
                        feed,
                    }
                } else {
                    State::Holding { feed }
                }
            }
            State::Closing { since_ms, mut feed } => {
                if self.move_done(inp) {
                    if self.is_closed(inp) {
                        if inp.scale.is_some() && inp.links.scale && !self.shutdown {
                            State::Settling {
                                since_ms: now,
                                feed,
                            }
                        } else {
                            // A shutdown skips settling: the reading now is no measurement
                            // of the feed (and nothing is learned from it).
                            feed.unsettled |= self.shutdown;
                            self.end_feed(tick, inp, &feed, io);
                            if self.shutdown {
                                State::Off
                            } else {
                                State::Idle
                            }
                        }
                    } else if now - *feed.close_done_ms.get_or_insert(now) < CLOSE_VERIFY_MS {
                        // The drive reports the target; the home switch comes over another
                        // device and may arrive a few polls later.
                        State::Closing { since_ms, feed }
                    } else {
                        let (mm, home) = (self.position_mm(inp), inp.get(DI::HomeSwitch));
                        self.raise(io, tick, Alarm::CloseNotVerified, || {
                            format!("closing move done but position {mm:.2} mm, home switch {home}")
                        });
                        self.state = State::Closing { since_ms, feed };
                        self.fault(out, false, false);
                        return;
                    }
                } else if now - since_ms > servo.move_timeout_ms.max(MIN_CLOSE_MS) {
                    self.raise(io, tick, Alarm::MoveTimeout, || {
                        "closing move timed out".into()
                    });
                    self.state = State::Closing { since_ms, feed };
                    self.fault(out, true, false);
                    return;
                } else {
                    State::Closing { since_ms, feed }
                }
            }
            State::Settling { since_ms, mut feed } => {
                let waited = now - since_ms;
                let stable = inp.links.scale && inp.scale.is_some_and(|s| s.stable);
                if let Some(s) = inp.scale.filter(|_| inp.links.scale) {
                    feed.settle_samples.push_back(s.grams);
                    let keep = (100.0 / self.last_period_ms.max(0.1)).ceil() as usize;
                    while feed.settle_samples.len() > keep.max(1) {
                        feed.settle_samples.pop_front();
                    }
                }
                if (waited >= self.cfg.feed.settle_min_ms && stable)
                    || waited >= self.cfg.feed.settle_max_ms
                    || self.shutdown
                {
                    feed.unsettled = !stable;
                    feed.settled = true;
                    self.end_feed(tick, inp, &feed, io);
                    if self.shutdown {
                        State::Off
                    } else {
                        State::Idle
                    }
                } else {
                    State::Settling { since_ms, feed }
                }
            }
            State::EStop { feed } => {
                if self.shutdown {
                    // The drive is halted and off; the feed ends where it stopped.
                    if let Some(f) = feed {
                        self.end_feed(tick, inp, &f, io);
                    }
                    State::Off
                } else {
                    State::EStop { feed }
                }
            }
            State::Fault {
                mut closing,
                feed,
                manual,
            } => {
                // A fault closes the baffle as soon as the drive can move: one taken while it
                // could not (a drive alarm, the open-time watchdog with the alarm on) closes
                // once the alarm has cleared, over a live link, with the drive referenced
                // (an absolute move means nothing to a drive that lost its reference).
                // A close the drive took and did not carry out (it was in alarm when the
                // command reached it, say) is sent again after the move time-out.
                let can_move = inp.links.servo
                    && inp.servo.servo_on
                    && inp.servo.alarm_code == 0
                    && inp.servo.homed;
                let now = tick.mono_ms;
                if closing && self.fault_close_ms.is_none() {
                    self.fault_close_ms = Some(now);
                }
                let stalled = closing
                    && !inp.servo.moving
                    && !self.move_done(inp)
                    && self
                        .fault_close_ms
                        .is_some_and(|t| now - t >= self.cfg.servo.move_timeout_ms);
                if !manual && can_move && (!closing || stalled) && !self.is_closed(inp) {
                    self.close(out);
                    closing = true;
                    self.fault_close_ms = Some(now);
                }
                // The feed is recorded once the baffle is confirmed closed: by the close the
                // fault commanded, or already (a fault while the feed settled, its close
                // done: before, it never commanded one, so the feed stayed unrecorded until a
                // reset, and a stop recorded it as interrupted).
                if (!closing || self.move_done(inp)) && self.is_closed(inp) && feed.is_some() {
                    if let Some(f) = feed {
                        self.end_feed(tick, inp, &f, io);
                    }
                    State::Fault {
                        closing: false,
                        feed: None,
                        manual,
                    }
                } else if self.shutdown
                    && (!closing
                        || self.move_done(inp)
                        || ((feed.is_none() || self.io_ended) && !inp.links.servo))
                {
                    // Stopping waits for a close under way, feed or no feed (`off` is a
                    // closed baffle; the daemon's shutdown time-out bounds the wait), but
                    // without a feed to record not over a lost servo link, where no close
                    // can be confirmed, nor over one that cannot come back (the I/O side
                    // ended: `Command::IoEnded`). A feed the fault left unconfirmed is
                    // recorded as interrupted now rather than left open.
                    if let Some(mut f) = feed {
                        f.interrupted = true;
                        self.end_feed(tick, inp, &f, io);
                    }
                    State::Off
                } else {
                    State::Fault {
                        closing,
                        feed,
                        manual,
                    }
                }
            }
            State::Off => State::Off,
        };
    }

    /// The entrance sensor, in every state: an animal that arrives while the last feed closes
    /// or settles is armed for when the station is idle again (a reference run disarms).
    fn track_entrance(&mut self, inp: &InputImage) {
        let present = inp.get(DI::AnimalAtEntrance);
        if present && !self.prev.get(DI::AnimalAtEntrance) {
            self.acq.armed = true;
            self.acq.count = 0;
            self.acq.reported.clear();
        }
        if !present && self.cfg.acquisition.require_presence {
            self.acq.armed = false;
        }
    }

    fn tag_valid(&self, t: &TagInput) -> bool {
        match self.cfg.acquisition.tag_check {
            TagCheck::SeedXor => t.check_ok,
            TagCheck::Plain => t.id != 0,
        }
    }

    /// A new reader frame at `now`, in any state: without the entrance sensor, the visits
    /// of tags that were decided end once their tag has not been read for the tag age, and
    /// go on while it is (a feed or a fault in between does not end them: the animal that
    /// was fed and stays at the reader is not a new arrival).
    fn continue_visit(&mut self, inp: &InputImage, now: f64) {
        if self.cfg.acquisition.require_presence {
            return;
        }
        let age = self.cfg.acquisition.tag_max_age_ms;
        self.acq.visits.retain(|_, last| now - *last <= age);
        if inp.links.reader
            && self.tag_valid(&inp.tag)
            && let Some(last) = self.acq.visits.get_mut(&inp.tag.id)
        {
            *last = now;
        }
    }

    /// Acquisition and parameter setting; returns the next state when a feed starts.
    fn acquire(&mut self, tick: Tick, inp: &InputImage, io: &mut ScanIo) -> Option<State> {
        let now = tick.mono_ms;
        if !self.cfg.acquisition.require_presence && !self.acq.armed {
            self.acq.armed = true;
        }
        let t = inp.tag;
        if t.seq == self.acq.last_seq {
            return None;
        }
        self.acq.last_seq = t.seq;
        let frame_ms = self.acq.seen_ms;
        let prev_frame_ms = std::mem::replace(&mut self.acq.last_frame_ms, frame_ms);
        if !inp.links.reader {
            return None;
        }
        // A frame older than the tag age (read while a feed ran, say) is stale: it starts
        // nothing and restarts the debounce.
        if now - frame_ms > self.cfg.acquisition.tag_max_age_ms {
            self.acq.count = 0;
            return None;
        }
        if !self.tag_valid(&t) {
            self.acq.count = 0;
            self.emit(io, tick, EventKind::TagInvalid { words: t.words });
            return None;
        }
        if self.acq.visits.contains_key(&t.id) {
            // Still the visit it was decided in (see `continue_visit`).
            return None;
        }
        // Debounce on consecutive, fresh frames: a gap longer than the tag age restarts it.
        let fresh = frame_ms - prev_frame_ms <= self.cfg.acquisition.tag_max_age_ms;
        if t.id == self.acq.candidate && fresh {
            self.acq.count = self.acq.count.saturating_add(1);
        } else {
            self.acq.candidate = t.id;
            self.acq.count = 1;
        }
        if self.acq.count < self.cfg.acquisition.debounce_reads || !self.acq.armed {
            return None;
        }
        let tag = t.id;
        if let Some(&at) = self.acq.fed.get(&tag)
            && now - at < self.cfg.acquisition.repeat_window_ms
        {
            if !self.cfg.acquisition.require_presence {
                self.acq.visits.insert(tag, frame_ms);
                self.emit(io, tick, EventKind::TagRepeatIgnored { tag });
            } else if self.acq.reported.insert(tag) {
                self.emit(io, tick, EventKind::TagRepeatIgnored { tag });
            }
            return None;
        }
        if let Some(why) = self.not_ready(inp) {
            // Said once a visit and cause: an animal that came while the station could not
            // feed it leaves a line (review s57: paused from the panel, a visit left none).
            // The visit is not decided: once the cause goes, its next read may feed it.
            let same_visit = self.acq.not_ready_said.is_some_and(|(t, w, last)| {
                t == tag && w == why && frame_ms - last <= self.cfg.acquisition.tag_max_age_ms
            });
            self.acq.not_ready_said = Some((tag, why, frame_ms));
            if !same_visit {
                self.counters.visits_not_ready += 1;
                let reason = self.not_ready_text(why);
                self.emit(io, tick, EventKind::NotFed { tag, reason });
            }
            return None;
        }
        self.acq.not_ready_said = None;
        self.counters.tags_accepted += 1;
        self.emit(io, tick, EventKind::TagRead { tag });
        // One decision per arrival (per visit, without the entrance sensor) from here on.
        self.acq.armed = !self.cfg.acquisition.require_presence;
        if !self.cfg.acquisition.require_presence {
            self.acq.visits.insert(tag, frame_ms);
        }
        let Some(animal) = self.cfg.animal(tag).cloned() else {
            self.emit(io, tick, EventKind::UnknownTag { tag });
            return None;
        };
        let (Some(profile), Some(curve)) = (
            self.cfg.profile(&animal.profile).cloned(),
            self.curves.get(&animal.profile).cloned(),
        ) else {
            self.emit(
                io,
                tick,
                EventKind::NoProfile {
                    tag,
                    profile: animal.profile.clone(),
                },
            );
            return None;
        };
        let (grams, trimmed) = match self.rations.decide(tag, animal.ration_g, tick.wall_ms) {
            MealDecision::Feed { grams, trimmed } if grams > 0.0 && grams.is_finite() => {
                (grams, trimmed)
            }
            MealDecision::Feed { grams, .. } => {
                self.emit(
                    io,
                    tick,
                    EventKind::NotFed {
                        tag,
                        reason: format!("meal of {grams} g"),
                    },
                );
                return None;
            }
            MealDecision::Refuse { reason } => {
                self.emit(io, tick, EventKind::NotFed { tag, reason });
                return None;
            }
        };
        let key = learn_key(&profile.pellet_class, profile.baffle_mm);
        let own_rate = curve.rate_g_per_s(profile.baffle_mm);
        let profile_over_key = match self.key_ref.get(&key) {
            Some(&r) if r > 0.0 && own_rate > 0.0 => own_rate / r,
            _ => 1.0,
        };
        let factors = match self.cfg.feed.mode {
            DosingMode::Learning => {
                let (class, fill) =
                    self.learned
                        .planning_factors(&self.cfg.feed.learning, &key, grams);
                // A learned factor is on the key's reference curve; before one, the
                // profile's own curve.
                let class = if self.learned.rate_factor.contains_key(&key) {
                    class / profile_over_key
                } else {
                    1.0
                };
                (class, fill)
            }
            // Gravimetric: planned on the flow the key's measured feeds delivered, so the
            // hold, its limit, a plan-closed feed and the predicted mass follow the hopper,
            // not the table (on the table's, a hopper slower than its table by more than the
            // hold limit's factor was closed short by the limit on every feed, for good: a
            // limit-closed feed taught nothing). The preact's model stays on the table.
            DosingMode::Gravimetric => (self.planned_flow_factor(&key, profile_over_key), 1.0),
            _ => (1.0, 1.0),
        };
        let rate_factor = factors.0 * factors.1;
        let dispensed_before_g = self.learned.hopper.dispensed_g;
        let configured = curve.clone();
        let curve = curve.scaled_to(profile.baffle_mm, own_rate * rate_factor);
        // On the profile's curve as configured, not the learned flow: scaled by the load
        // cell's slope (this session's first version), which reads low when the flight is
        // longer than its guess (the fit starts before the flow lands), the preact's bound
        // came down with it and capped the preact such a flight needs (feeds drifted to 5 %
        // over). Not tried again with the delivered flow.
        let model_preact = self.initial_preact(&configured, profile.baffle_mm);
        let preact_g = match self.learned.preact_g.get(&key) {
            Some(&p) => p,
            None => model_preact,
        };
        let preact_max_g = Some(PREACT_BOUND_FACTOR * model_preact)
            .filter(|p| p.is_finite() && *p >= 0.0)
            .unwrap_or(0.0);
        let (hold_ms, predicted) = match plan_hold(&self.cfg, &curve, profile.baffle_mm, grams) {
            Ok(p) => p,
            Err(reason) => match self.capped_plan(&configured, &curve, profile.baffle_mm, grams) {
                Some((hold_ms, predicted_g)) => {
                    self.emit(
                        io,
                        tick,
                        EventKind::RationCapped {
                            tag,
                            target_g: grams,
                            predicted_g,
                            hold_ms,
                            rate_factor,
                            reason,
                        },
                    );
                    (hold_ms, predicted_g)
                }
                None => {
                    self.emit(io, tick, EventKind::RationNotFeasible { tag, reason });
                    return None;
                }
            },
        };
        // Gravimetric: a hold no longer than the flight and the cell's lag ends before the
        // cell shows the flow it would close on, and a target within the preact meets the
        // close condition before anything has landed: such a feed closes on its plan (a
        // 130 g feed with a 132 g preact closed after 1 ms, at 84 g, the stroke mass).
        let g = &self.cfg.feed.gravimetric;
        let planned_close = self.cfg.feed.mode == DosingMode::Gravimetric
            && (hold_ms <= (g.in_flight_s + g.scale_lag_s) * 1000.0
                || grams <= preact_g * FLOW_SCALE_MAX);
        let feed_id = self.next_feed_id;
        self.next_feed_id += 1;
        let intent = FeedIntent {
            feed_id,
            tag,
            animal: animal.name.clone(),
            profile: profile.name.clone(),
            pellet_class: profile.pellet_class.clone(),
            baffle_mm: profile.baffle_mm,
            target_g: grams,
            predicted_g: predicted,
            hold_ms,
            wall_ms: tick.wall_ms,
        };
        self.counters.feeds_started += 1;
        self.bin_profile = Some(profile.name.clone());
        self.rations.saw_feed_time(tick.wall_ms);
        io.requests.push(LedgerRequest::Intent(intent.clone()));
        self.emit(
            io,
            tick,
            EventKind::FeedPlanned {
                feed_id,
                tag,
                target_g: grams,
                predicted_g: predicted,
                hold_ms,
                trimmed,
            },
        );
        Some(State::AwaitIntent {
            since_ms: now,
            feed: Box::new(Feed {
                intent,
                hold_started_ms: None,
                hold_ended_ms: None,
                opened_ms: None,
                limit_closed: false,
                planned_close,
                preact_max_g,
                estimated_g: 0.0,
                track: PositionTrack::default(),
                scale_before_g: inp.scale.filter(|_| inp.links.scale).map(|s| s.grams),
                interrupted: false,
                aborted: false,
                key,
                rate_factor,
                preact_g,
                factors,
                profile_over_key,
                dispensed_before_g,
                cell_last: None,
                unsettled: false,
                settle_samples: Default::default(),
                settled: false,
                animal_left: false,
                trough_disturbed: false,
                close_done_ms: None,
                flow_samples: Vec::new(),
                cell_window: Default::default(),
                // On the key's reference curve, unscaled: the load cell's typical slope over
                // it (the flow ratio) is one per key, whichever profile's feed it came from,
                // and stays relative to the table when the plan is on the learned flow.
                model_rate_g_per_s: own_rate / profile_over_key,
                preact_scale: 1.0,
                flow_ratio: None,
                fallback_ratio: None,
                curve: Vec::new(),
                matched: MatchSums::default(),
            }),
        })
    }

    /// Modes `learning` and `gravimetric`: the plan of a ration that only what was learned
    /// makes infeasible (the profile's curve as configured plans it, the learned curve, or
    /// the learned flow, needs a hold beyond the maximum open time): the longest hold the
    /// open time allows and the mass it predicts on the learned curve, less than the ration.
    /// Refused, such a visit taught nothing, so a lasting slow hopper (a bridge) that drove
    /// the factor down far enough locked the animal out for good, even once the hopper
    /// flowed again (and across restarts: the factor is saved). Fed short, the feed is
    /// measured and teaches the factor, which follows the hopper back; under-feeding is the
    /// safe side, and the allowance keeps what was not given (gravimetric: the cell still
    /// closes it if the hopper delivers the ration within the hold). None (the visit refused
    /// as before) for a ration the configuration itself cannot plan, or one the longest hold
    /// would not fall short of (a learned fast curve that puts a ration below the stroke
    /// mass is not fed more than it asked).
    fn capped_plan(
        &self,
        configured: &RateCurve,
        learned: &RateCurve,
        baffle_mm: f64,
        grams: f64,
    ) -> Option<(f64, f64)> {
        if !matches!(
            self.cfg.feed.mode,
            DosingMode::Learning | DosingMode::Gravimetric
        ) || plan_hold(&self.cfg, configured, baffle_mm, grams).is_err()
        {
            return None;
        }
        let hold_ms = self.cfg.safety.max_open_ms - OPEN_MARGIN_MS - self.strokes_ms(baffle_mm);
        if !(hold_ms.is_finite() && hold_ms > 0.0) {
            return None;
        }
        let limits = self.cfg.servo.limits();
        let predicted = predicted_mass_g(learned, limits, 0.0, baffle_mm, hold_ms / 1000.0);
        (predicted.is_finite() && predicted > 0.0 && predicted < grams)
            .then_some((hold_ms, predicted))
    }

    /// The gravimetric preact before anything is learned: the mass of the closing stroke plus
    /// the flow still in the air and not yet seen by the load cell.
    fn initial_preact(&self, curve: &RateCurve, baffle_mm: f64) -> f64 {
        let g = &self.cfg.feed.gravimetric;
        let close = TrapezoidMove::new(baffle_mm, 0.0, self.cfg.servo.limits());
        close.mass_g(curve) + curve.rate_g_per_s(baffle_mm) * (g.in_flight_s + g.scale_lag_s)
    }

    /// Net load cell reading of a gravimetric feed, if it is one and the cell is there.
    fn gravimetric_reading(&self, inp: &InputImage, feed: &Feed) -> Option<f64> {
        if self.cfg.feed.mode != DosingMode::Gravimetric || !inp.links.scale {
            return None;
        }
        Some(inp.scale?.grams - feed.scale_before_g?)
    }

    /// Where a gravimetric hold's fits are read at scan time `now`: now, but no further
    /// than [`EXTRAPOLATE_INTERVALS`] learned conversion intervals past the hold's last
    /// conversion, and at that conversion while no interval is learned yet.
    fn reading_time(&self, now: f64, feed: &Feed) -> f64 {
        let Some(&(last, _)) = feed.cell_window.back() else {
            return now;
        };
        let reach = self
            .conversions
            .interval_ms()
            .map_or(0.0, |t| EXTRAPOLATE_INTERVALS * t);
        now.min(last + reach)
    }

    /// This feed's flow relative to the usual one of its profile, from a least-squares slope
    /// of the load cell's conversions over the hold once the flow reaching the scale is
    /// steady (1 until they span 50 ms; bounded to ±10 % so a disturbed reading cannot swing
    /// the preact), and the fitted line's reading at `at` (see [`Program::reading_time`]).
    /// `sample` is this scan's new conversion, if any.
    fn flow_scale(
        &self,
        hold_start: f64,
        sample: Option<(f64, f64)>,
        at: f64,
        feed: &mut Feed,
    ) -> (f64, Option<f64>) {
        let g = &self.cfg.feed.gravimetric;
        let steady_from = hold_start + (g.in_flight_s + 2.0 * g.scale_lag_s) * 1000.0;
        if let Some(c) = sample.filter(|c| c.0 >= steady_from) {
            feed.flow_samples.push(c);
        }
        let (Some(first), Some(last)) = (feed.flow_samples.first(), feed.flow_samples.last())
        else {
            return (1.0, None);
        };
        let window_ms = last.0 - first.0;
        if feed.flow_samples.len() < 2 || window_ms < 50.0 || feed.model_rate_g_per_s <= 0.0 {
            return (1.0, None);
        }
        let (mt, mm, slope) = fit_line(&feed.flow_samples);
        let Some(slope) = slope else {
            return (1.0, None);
        };
        // A short window gives a noisy slope: shrink towards the model in proportion
        // (50 ms of samples count half).
        let w = window_ms / (window_ms + 50.0);
        let raw = slope * 1000.0 / feed.model_rate_g_per_s;
        let fitted = Some(mm + slope * (at - mt));
        feed.flow_ratio = Some(raw);
        // Relative to what the load cell usually shows for this profile at this point of a
        // feed (the table's rate may be off, and the lagging cell shows less than the flow
        // early on); the first feed of a profile only teaches that.
        match self.learned.flow_ratio.get(&feed.key) {
            Some(&typical) if typical > 0.0 => {
                let r = (raw / typical).clamp(0.9, 1.1);
                (1.0 + (r - 1.0) * w, fitted)
            }
            _ => (1.0, fitted),
        }
    }

    /// This feed's flow relative to its profile's usual one, by a matched filter: the hold's
    /// readings so far against the profile's template (the mean reading of its earlier feeds at
    /// the same time since the hold began). The flow scatters as a factor on the whole curve,
    /// so the least-squares factor uses every sample, the early curved ones included, not a
    /// short slope. The estimate is shrunk towards 1 by its standard error against the
    /// feed-to-feed scatter and bounded to ±10 %. None without a template yet. `sample` is
    /// this scan's new conversion (ms since the hold began, net reading), if any: only
    /// conversions are samples (a held reading repeated over the scans until the next
    /// conversion would weigh each conversion by how long it held, and its residuals, all of
    /// one sign within a hold, would pass for independent noise).
    fn matched_scale(&self, feed: &mut Feed, sample: Option<(f64, f64)>) -> Option<f64> {
        let template = self.learned.templates.get(&feed.key)?;
        // Regressors: the template and its time derivative (a shift of the curve by a scan
        // or two, from where the hold's start fell within a scan, is not a flow change).
        // The template does not change during a feed, so the normal equations are kept as
        // running sums: one lookup per conversion, not a pass over the whole hold.
        let point = sample.and_then(|(t, y)| {
            let i = t.round() as usize;
            let d = i.checked_sub(MATCH_DIFF).and_then(|a| {
                Some((template.get(i + MATCH_DIFF)? - template.get(a)?) / (2 * MATCH_DIFF) as f64)
            })?;
            Some((*template.get(i)?, d, y))
        });
        let q = &mut feed.matched;
        if let Some((m, d, y)) = point
            && m > MATCH_MIN_G
        {
            q.n += 1;
            q.smm += m * m;
            q.smd += m * d;
            q.sdd += d * d;
            q.sym += y * m;
            q.syd += y * d;
            q.syy += y * y;
        }
        let q = &feed.matched;
        let det = q.smm * q.sdd - q.smd * q.smd;
        if q.n < 10 || det <= 1e-9 * q.smm * q.sdd {
            return None;
        }
        let f = (q.sym * q.sdd - q.syd * q.smd) / det;
        let c = (q.syd * q.smm - q.sym * q.smd) / det;
        // Residual sum of squares from the same sums.
        let rss = q.syy - 2.0 * f * q.sym - 2.0 * c * q.syd
            + f * f * q.smm
            + 2.0 * f * c * q.smd
            + c * c * q.sdd;
        let resid2 = rss.max(0.0) / (q.n - 2) as f64;
        // Variance of f: resid² times the (1,1) element of the inverse normal matrix.
        let se2 = resid2 * q.sdd / det;
        let prior = (self.cfg.feed.learning.noise_sd_pct / 100.0).powi(2);
        let w = prior / (prior + se2);
        // `clamp` passes a NaN through: a scale that is not a number is no estimate.
        Some((1.0 + (f - 1.0) * w).clamp(0.9, 1.1)).filter(|s| s.is_finite())
    }

    /// Folds a completed gravimetric feed's readings into its profile's template: its
    /// conversions taken onto the template's 1 ms steps, linearly between two conversions
    /// (the trough's mass went on between them; the reading held there did not), the first
    /// reading's value before it, up to the hold's last conversion.
    fn learn_template(&mut self, feed: &Feed) {
        let template = self.learned.templates.entry(feed.key.clone()).or_default();
        let first = template.is_empty();
        let Some(&(end, _)) = feed.curve.last() else {
            return;
        };
        let end = (end.round().max(0.0) as usize).min(MATCH_MAX_SAMPLES - 1);
        if template.len() <= end {
            template.resize(end + 1, f64::NAN);
        }
        let mut k = 0;
        for (i, m) in template.iter_mut().enumerate().take(end + 1) {
            let t = i as f64;
            while k + 1 < feed.curve.len() && feed.curve[k + 1].0 <= t {
                k += 1;
            }
            let (t0, y0) = feed.curve[k];
            let y = match feed.curve.get(k + 1) {
                Some(&(t1, y1)) if t >= t0 && t1 > t0 => y0 + (y1 - y0) * (t - t0) / (t1 - t0),
                _ => y0,
            };
            *m = if first || m.is_nan() {
                y
            } else {
                *m + TEMPLATE_GAIN * (y - *m)
            };
        }
    }

    /// Gravimetric: the flow a key's feeds are planned at, over its profile's curve: the
    /// flow its measured feeds delivered ([`Learned::delivered_flow`], over the key's
    /// reference curve), within [`PLANNED_FLOW_MIN`, `PLANNED_FLOW_MAX`] once the median
    /// is of [`PLANNED_FLOW_WIDE_AFTER`] feeds, within [`FLOW_UNCONFIRMED`] before (one or
    /// two feeds are their own median: a disturbed first feed of a key, or the first after
    /// an upgrade, would set the plan alone); 1 (the table) before one was measured.
    fn planned_flow_factor(&self, key: &str, profile_over_key: f64) -> f64 {
        let feeds = self.learned.delivered.get(key).map_or(0, Vec::len);
        let band = if feeds >= PLANNED_FLOW_WIDE_AFTER {
            (PLANNED_FLOW_MIN, PLANNED_FLOW_MAX)
        } else {
            FLOW_UNCONFIRMED
        };
        profile_factor(self.learned.delivered_flow(key), profile_over_key, band)
    }

    /// Gravimetric, a feed the plan closes: 1 if it was planned on the flow its key's feeds
    /// delivered ([`Program::planned_flow_factor`]); before one was measured, the flow that
    /// the load cell has shown for the feed's key (the learned flow ratio, else this feed's
    /// own slope so far; both are over the key's reference curve, and read low on a cell
    /// that lags more than configured) over the table's, within [`FLOW_UNCONFIRMED`]; 1
    /// with neither.
    fn fallback_ratio(&self, feed: &Feed) -> f64 {
        // Without a delivered flow the plan was on the table (`rate_factor` 1).
        if self.learned.delivered_flow(&feed.key).is_some() {
            return 1.0;
        }
        let shown = self.learned.flow_ratio.get(&feed.key).copied();
        profile_factor(
            shown.or(feed.flow_ratio),
            feed.profile_over_key,
            FLOW_UNCONFIRMED,
        )
    }

    /// A reading that does not move while the gate is open, after the first feed should have
    /// landed, is a stuck load cell.
    fn load_cell_stuck(&self, now: f64, hold_start: f64, net: f64, feed: &mut Feed) -> bool {
        let g = &self.cfg.feed.gravimetric;
        let (last, since) = *feed.cell_last.get_or_insert((net, hold_start));
        if (net - last).abs() > g.stuck_band_g {
            feed.cell_last = Some((net, now));
            return false;
        }
        let grace = (g.in_flight_s + g.scale_lag_s) * 1000.0;
        now - since > g.stuck_ms + grace
    }

    /// Updates the learned rate factor (mode `learning`) or preact (mode `gravimetric`) from a
    /// completed feed's measured mass. What the feed shows (the class factor over the key's
    /// reference curve, or the preact it implies) is screened against the key's recent
    /// accepted observations, or the plan's assumption before there are any
    /// ([`Learned::screen`]): an outlier teaches nothing, and [`RESEED_AFTER`] consistent
    /// ones in a row are a lasting change, learned from then on. Before, each feed's
    /// measured/predicted ratio was screened against the median of the accepted ratios and
    /// the first three were not screened: a lasting change of more than `outlier_pct` was
    /// rejected for good (a hopper 12 % faster than the key had learned: 30 of 30 feeds
    /// rejected), and the start-up ratios could fix a median nothing later matched.
    fn learn(&mut self, tick: Tick, feed: &Feed, measured_g: f64, io: &mut ScanIo) {
        let key = feed.key.clone();
        let mode = self.cfg.feed.mode;
        let ratio = match mode {
            DosingMode::Learning => measured_g / feed.intent.predicted_g.max(1e-9),
            DosingMode::Gravimetric => measured_g / feed.intent.target_g.max(1e-9),
            DosingMode::Naive | DosingMode::Timed => return,
        };
        // Gravimetric: whatever closed the feed (the cell, its limit, its plan), its settled
        // mass over its hold is a reading of the flow the plan should assume; but not of a
        // feed the cell closed whose measurement the screen below rejects (a stone in the
        // trough): it is learned there, once the screen has taken it.
        let unscreened = feed.planned_close || feed.limit_closed;
        let delivered = mode == DosingMode::Gravimetric
            && unscreened
            && self.learn_delivered_flow(feed, measured_g);
        if mode == DosingMode::Gravimetric && feed.planned_close {
            // Closed on the planned hold: the load cell decided nothing, so the feed says
            // nothing of the preact (nor is its short curve a template).
            if delivered {
                self.emit_learned(io, tick, key);
            }
            return;
        }
        // Closed at the hold limit, not on the preact: its overshoot (or shortfall) is no
        // reading of the preact, its curve no template of a normal feed. A mass of zero or
        // less (an animal eating from the trough, a hopper that let nothing through) is no
        // reading of the rate: its logarithm would poison the factor. Neither reaches the
        // screen, so neither changes the learned state.
        let at_limit = mode == DosingMode::Gravimetric && feed.limit_closed;
        if at_limit || !ratio.is_finite() || ratio <= 0.0 {
            // A feed closed at its limit still delivered its flow: the state that learned it
            // is saved with the rejection.
            let state = delivered.then(|| Arc::new(self.learned.persisted()));
            self.emit(io, tick, EventKind::LearnRejected { key, ratio, state });
            return;
        }
        let lc = self.cfg.feed.learning.clone();
        let band = lc.outlier_pct / 100.0;
        // The preact used was preact_g * scale; normalised back to the model's flow.
        let scale = if feed.preact_scale.is_finite() && feed.preact_scale > 0.0 {
            feed.preact_scale
        } else {
            1.0
        };
        // The class factor the plan used, on the key's reference curve.
        let class_used = feed.factors.0 * feed.profile_over_key;
        let over = measured_g - feed.intent.target_g;
        let (obs, prior, spread) = match mode {
            DosingMode::Learning => (ratio * class_used, Some(class_used), Spread::Relative),
            _ => (
                feed.preact_g + over / scale,
                // The model's first preact may be far off (its flight and lag are guesses):
                // a key's first feed is taken as it comes, as before.
                self.learned
                    .preact_feeds
                    .get(&key)
                    .is_some_and(|n| *n > 0)
                    .then_some(feed.preact_g),
                Spread::Per(feed.intent.target_g),
            ),
        };
        self.learned.observed_mode = Some(mode);
        // Mode learning: a key's first observations are screened against the plan, whose
        // factor is itself uncertain ([`Learned::screen_rate`]).
        let screened = match (mode, prior) {
            (DosingMode::Learning, Some(plan)) => self.learned.screen_rate(&lc, &key, obs, plan),
            _ => self.learned.screen(&key, obs, prior, band, spread),
        };
        match screened {
            Screened::Accepted => {}
            Screened::Rejected => {
                // The screen kept the rejection (a lasting change counts them): saved too.
                let state = Some(Arc::new(self.learned.persisted()));
                self.emit(io, tick, EventKind::LearnRejected { key, ratio, state });
                return;
            }
            Screened::Reseeded { median } => {
                self.emit(
                    io,
                    tick,
                    EventKind::LearnReseeded {
                        key: key.clone(),
                        median,
                    },
                );
                match mode {
                    DosingMode::Learning => self.learned.forget_class_confidence(&lc, &key),
                    _ => {
                        self.learned.preact_feeds.insert(key.clone(), 0);
                    }
                }
            }
        }
        // Accepted: its delivered flow is learned, also in mode learning, so that a station
        // switched to mode gravimetric plans on what the hopper does now, not on a window of
        // an earlier gravimetric spell (review, session 51).
        self.learn_delivered_flow(feed, measured_g);
        match mode {
            DosingMode::Learning => {
                let update = self.learned.observe_rate(
                    &lc,
                    &key,
                    ratio,
                    (class_used, feed.factors.1),
                    feed.dispensed_before_g,
                    feed.intent.target_g,
                );
                match update {
                    RateUpdate::Class { .. } => {}
                    RateUpdate::Fill {
                        detected,
                        knee_g,
                        slope_per_kg,
                    } => {
                        if detected {
                            self.emit(
                                io,
                                tick,
                                EventKind::FillFall {
                                    knee_g,
                                    slope_pct_per_kg: slope_per_kg * 100.0,
                                },
                            );
                        }
                    }
                    RateUpdate::FillDropped => self.emit(io, tick, EventKind::FillFallDropped),
                }
            }
            _ => {
                let g = &self.cfg.feed.gravimetric;
                // The first overshoots are averaged (gain 1/(n+1)): the initial preact is a
                // model estimate and may be far off; then the gain settles at preact_gain.
                let n = self.learned.preact_feeds.entry(key.clone()).or_insert(0);
                let gain = (1.0 / (f64::from(*n) + 1.0)).max(g.preact_gain);
                *n += 1;
                // The key's preact serves every target of the key: bounded by what can
                // physically come after the close, not by this feed's target (clamped to
                // it, a 120 g feed capped a 132 g preact that 300 g feeds of the key needed).
                let p = (feed.preact_g + gain * over / scale).clamp(0.0, feed.preact_max_g);
                self.learned.preact_g.insert(key.clone(), p);
                self.learn_template(feed);
                if let Some(raw) = feed.flow_ratio.filter(|r| r.is_finite() && *r > 0.0) {
                    let typical = self.learned.flow_ratio.entry(key.clone()).or_insert(raw);
                    *typical += FLOW_RATIO_GAIN * (raw - *typical);
                }
            }
        }
        self.emit_learned(io, tick, key);
    }

    /// Reports `key`'s learned values (no preact where it has learned none), with the state
    /// for the daemon's crash-time save.
    fn emit_learned(&mut self, io: &mut ScanIo, tick: Tick, key: String) {
        let rate_factor = self.learned.rate_factor.get(&key).copied().unwrap_or(1.0);
        let preact_g = self.learned.preact_g.get(&key).copied();
        self.emit(
            io,
            tick,
            EventKind::Learned {
                key,
                rate_factor,
                preact_g,
                state: Some(Arc::new(self.learned.persisted())),
            },
        );
    }

    /// Gravimetric: adds a measured feed's delivered flow to its key's window
    /// ([`Learned::delivered`]): its settled mass over what the profile's table gives
    /// for its strokes and its actual hold, on the key's reference curve. False (nothing
    /// learned) without a hold that began and ended, or a table mass or reading that is no
    /// positive number.
    fn learn_delivered_flow(&mut self, feed: &Feed, measured_g: f64) -> bool {
        let (Some(start), Some(end)) = (feed.hold_started_ms, feed.hold_ended_ms) else {
            return false;
        };
        let Some(curve) = self.curves.get(&feed.intent.profile) else {
            return false;
        };
        let limits = self.cfg.servo.limits();
        let table_g = predicted_mass_g(
            curve,
            limits,
            0.0,
            feed.intent.baffle_mm,
            (end - start) / 1000.0,
        );
        let obs = measured_g / table_g * feed.profile_over_key;
        if !(obs.is_finite() && obs > 0.0 && table_g > 0.0) {
            return false;
        }
        self.learned.deliver(&feed.key, obs);
        true
    }

    /// What has been learned so far.
    pub fn learned(&self) -> &Learned {
        &self.learned
    }

    /// Restores what an earlier run learned. A profile whose opening the earlier versions'
    /// key rounded to 0.1 mm takes over what that key holds if its exact key has nothing
    /// ([`Learned::adopt_legacy_key`]). Then every key of this configuration is re-anchored
    /// to its reference here ([`Program::key_reference_g_per_s`], [`Learned::anchor`]): a
    /// factor saved against another reference (the profiles reordered since) keeps the flow
    /// it stood for, and one saved without a reference (an earlier version's file) is taken
    /// as relative to this one. Keys no profile has any more are kept as they are, with
    /// their saved reference.
    pub fn set_learned(&mut self, learned: Learned) {
        self.learned = learned;
        for p in &self.cfg.profiles {
            let exact = learn_key(&p.pellet_class, p.baffle_mm);
            let legacy = crate::learning::legacy_learn_key(&p.pellet_class, p.baffle_mm);
            self.learned.adopt_legacy_key(&legacy, &exact);
        }
        // The screen's observations are class factors if they were taken in mode
        // `learning`, whatever the mode now: a state saved in `learning`, loaded under
        // another reference in `timed` and saved again keeps them in step with the factor.
        let mode = self.cfg.feed.mode;
        let factors = self.learned.observed_mode.unwrap_or(mode) == DosingMode::Learning;
        for (key, &r) in &self.key_ref {
            self.learned.anchor(key, r, factors);
        }
        // A mode that screens other observations (factors against preacts) starts its
        // screen again from the key's factor or preact, as for a key without history.
        let screens = matches!(mode, DosingMode::Learning | DosingMode::Gravimetric);
        if screens && self.learned.observed_mode.is_some_and(|m| m != mode) {
            self.learned.observed.clear();
            self.learned.rejected.clear();
            self.learned.observed_mode = None;
        }
    }

    /// Jog up and jog down held: the panel's hard-wired inputs or a commanded jog's lease.
    fn jogs(&self, tick: Tick, inp: &InputImage) -> (bool, bool) {
        let held = |until: Option<f64>| until.is_some_and(|t| tick.mono_ms < t);
        (
            inp.get(DI::JogUp) || held(self.jog_until.0),
            inp.get(DI::JogDown) || held(self.jog_until.1),
        )
    }

    fn manual(
        &mut self,
        tick: Tick,
        inp: &InputImage,
        out: &mut OutputImage,
        io: &mut ScanIo,
    ) -> State {
        let (up, down) = self.jogs(tick, inp);
        if !up && !down {
            self.jog_released = true;
        }
        let servo = self.cfg.servo.clone();
        let want: i8 = match (up, down) {
            _ if !self.jog_released => 0,
            // Not while the limit's alarm is latched either: a switch that chatters, or a cam
            // the baffle overtravels so the switch opens again, let a held jog drive on up
            // past it. A reset (in maintenance, once off the switch) allows it again.
            (true, false)
                if !inp.get(DI::UpperLimit) && !self.alarms.contains(&Alarm::UpperLimitHit) =>
            {
                1
            }
            (false, true) => -1,
            _ => 0,
        };
        if want != self.jogging {
            match want {
                1 => {
                    self.move_to(out, servo.travel_max_mm, servo.jog_speed_mm_per_s);
                }
                -1 => {
                    self.move_to(out, servo.travel_min_mm, servo.jog_speed_mm_per_s);
                }
                _ => {
                    self.command(out, ServoCommandKind::Stop);
                }
            }
            self.jogging = want;
        }
        if self.shutdown || inp.get(DI::AutoMode) {
            // Leaving maintenance: the position is unknown to the feed sequence; home first.
            if self.jogging != 0 {
                self.command(out, ServoCommandKind::Stop);
                self.jogging = 0;
            }
            self.emit(
                io,
                tick,
                EventKind::State {
                    state: "leaving_manual".into(),
                },
            );
            self.home_on_limit = inp.get(DI::UpperLimit);
            self.home(out);
            return State::Homing {
                since_ms: tick.mono_ms,
                feed: None,
            };
        }
        State::Manual
    }

    fn lamps(&mut self, out: &mut OutputImage) {
        let feeding = self.state.feed().is_some();
        out.set(DQ::FeedingLamp, feeding);
        out.set(DQ::FaultLamp, !self.alarms.is_empty());
        out.set(
            DQ::ReadyLamp,
            matches!(self.state, State::Idle) && self.alarms.is_empty() && !self.inhibit,
        );
        // Not before the I/O module has been read once: the e-stop and the limits are unknown.
        out.set(
            DQ::ServoEnable,
            self.dio_seen() && !matches!(self.state, State::EStop { .. } | State::Off),
        );
    }
}
