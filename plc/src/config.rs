//! The station program's configuration: servo mechanics, acquisition, safety, feed model,
//! animal profiles and the roster. Typed, with units in field names, unknown fields rejected,
//! and a semantic check that reports every problem with the path of its field
//! ([`ProgramConfig::validate`], which the program applies), and the station file's check of
//! what would fault or refuse every feed: time-outs against the motions and each ration
//! against the program's own feed plan ([`ProgramConfig::check_operation`]).

use rates::stroke::MotionLimits;
use serde::{Deserialize, Serialize};

/// One step of a path into the configuration document.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PathSeg {
    Key(String),
    Index(usize),
}

/// A problem found in the configuration, with the field it concerns.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigIssue {
    pub path: Vec<PathSeg>,
    pub message: String,
}

impl ConfigIssue {
    /// A problem at a dotted path such as `servo.speed_mm_per_s` or `animal[2].profile`.
    pub fn at(path: &str, message: impl Into<String>) -> Self {
        let mut segs = Vec::new();
        for part in path.split('.') {
            match part.find('[') {
                Some(i) => {
                    segs.push(PathSeg::Key(part[..i].to_string()));
                    for idx in part[i..].split(['[', ']']).filter(|s| !s.is_empty()) {
                        segs.push(PathSeg::Index(idx.parse().unwrap_or(0)));
                    }
                }
                None => segs.push(PathSeg::Key(part.to_string())),
            }
        }
        ConfigIssue {
            path: segs,
            message: message.into(),
        }
    }

    /// The dotted form of the path.
    pub fn dotted(&self) -> String {
        let mut s = String::new();
        for seg in &self.path {
            match seg {
                PathSeg::Key(k) => {
                    if !s.is_empty() {
                        s.push('.');
                    }
                    s.push_str(k);
                }
                PathSeg::Index(i) => s.push_str(&format!("[{i}]")),
            }
        }
        s
    }
}

/// Servo mechanics and motion limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoConfig {
    /// Drive pulses per millimetre of baffle travel.
    pub pulses_per_mm: f64,
    /// Cruise speed of feed moves, mm/s.
    pub speed_mm_per_s: f64,
    /// Acceleration of feed moves, mm/s².
    pub accel_mm_per_s2: f64,
    /// Lowest commandable position (closed), mm. A profile's `baffle_mm` is the opening
    /// above it: `travel_min_mm + baffle_mm` must not exceed `travel_max_mm`. It must be 0,
    /// the home switch where the reference run ends and the closed baffle is confirmed
    /// (`ProgramConfig::validate` refuses another value).
    #[serde(default)]
    pub travel_min_mm: f64,
    /// Highest commandable position, mm (the baffle's mechanical travel is 0 to 40 mm).
    pub travel_max_mm: f64,
    /// Speed of the reference run, mm/s (the seed's ZRN ran at 1000 pulses/s, 10 mm/s at
    /// 100 pulses/mm). At most the feed speed and [`CRAWL_MAX_MM_PER_S`]
    /// ([`ProgramConfig::check_units`]).
    pub home_speed_mm_per_s: f64,
    /// Speed of manual jogging, mm/s. At most the feed speed and [`CRAWL_MAX_MM_PER_S`].
    pub jog_speed_mm_per_s: f64,
    /// A move that has not reached its target after this long is a fault, ms.
    pub move_timeout_ms: f64,
    /// A reference run that has not finished after this long is a fault, ms.
    pub homing_timeout_ms: f64,
    /// Position tolerance within which the baffle counts as closed, mm.
    pub closed_tolerance_mm: f64,
}

impl ServoConfig {
    /// The motion limits of feed moves for the feed model.
    pub fn limits(&self) -> MotionLimits {
        MotionLimits {
            speed_mm_per_s: self.speed_mm_per_s,
            accel_mm_per_s2: self.accel_mm_per_s2,
        }
    }
    /// Millimetres to drive pulses.
    pub fn pulses(&self, mm: f64) -> i32 {
        (mm * self.pulses_per_mm).round() as i32
    }
    /// Drive pulses to millimetres.
    pub fn mm(&self, pulses: i32) -> f64 {
        pulses as f64 / self.pulses_per_mm
    }
    /// A speed in mm/s as pulses/s.
    pub fn pps(&self, mm_per_s: f64) -> u32 {
        (mm_per_s * self.pulses_per_mm).round().max(1.0) as u32
    }
}

/// How tag frames are validated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TagCheck {
    /// The seed's rule: D3 == D0 XOR 0x55 (the driver reports it in `check_ok`).
    SeedXor,
    /// The reader validated the frame itself (FDX-B CRC in the reader); any non-zero id.
    Plain,
}

/// Tag acquisition.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AcquisitionConfig {
    pub tag_check: TagCheck,
    /// A tag is accepted once the same id has been read this many times in a row.
    pub debounce_reads: u32,
    /// A tag fed is ignored within this window from the end of its own latest feed, ms,
    /// whatever other tags were fed since; also across a restart (the ledger's feeds,
    /// read at the start).
    pub repeat_window_ms: f64,
    /// Only accept a tag while the entrance sensor sees an animal: one decision (fed,
    /// refused, unknown) per arrival. Without the sensor (`false`) one decision per visit,
    /// a visit being the run of a tag's frames none more than `tag_max_age_ms` apart.
    pub require_presence: bool,
    /// A tag frame older than this when the cycle would start is stale, ms.
    pub tag_max_age_ms: f64,
}

/// Safety limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// The baffle may never stay open longer than this, ms.
    pub max_open_ms: f64,
    /// How long a device's link may stay down before the program raises its link alarm,
    /// ms. It counts from the bus layer's own verdict, not from the last answer: a link goes
    /// down after `bus.link.lost_after_failures` failed requests of
    /// `timeout_ms × (retries + 1)` each (about 300 ms at the shipped values), and a device
    /// not reached since the start gets at least 2 s.
    pub comm_loss_ms: f64,
}

/// How the hold time is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DosingMode {
    /// hold = ration / rate: the seed's formula, stroke mass not excluded (baseline).
    Naive,
    /// Stroke mass excluded from the hold using the servo profile and the rate curve.
    Timed,
    /// Timed, and the rate of each profile learned from the trough's load cell.
    Learning,
    /// Closed loop on the load cell while the baffle is open, closing early by an adaptive
    /// preact (the mass still to come after the close command).
    Gravimetric,
}

/// Online rate learning (mode `learning`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearningConfig {
    /// How far the rate table may be off for a profile before anything is learned, % (1 SD):
    /// sets the first feeds' gains (plc/src/learning.rs).
    pub prior_sd_pct: f64,
    /// Feed-to-feed scatter of the dispensed mass at a fixed hold, % (1 SD; the seed's trials
    /// show about 0.3 %): how much one feed is trusted, and the scale of the fill detector.
    pub noise_sd_pct: f64,
    /// How much the true rate of a profile may drift per feed, % (1 SD): keeps the gain from
    /// falling to zero so that slow changes are followed.
    pub drift_sd_pct: f64,
    /// Learn the fall of the rate as the bin nears empty (shared by all profiles, reset at
    /// each refill seen by the bin level sensor).
    pub fill_term: bool,
    /// Largest change of the rate factor per feed, %.
    pub max_step_pct: f64,
    /// A feed whose measured/predicted ratio differs from the median of the recent ones by
    /// more than this is an outlier and does not teach, %. Also used by gravimetric mode. A
    /// key's first feeds in mode learning are compared with the plan instead, within up to
    /// `PRIOR_SCREEN_SD` × `prior_sd_pct` (`Learned::screen_rate`). At most
    /// [`OUTLIER_MAX_PCT`] (50 %): the band is |a − b| / b, so from 100 % on no feed that
    /// delivered anything is low enough to be refused.
    pub outlier_pct: f64,
}

impl Default for LearningConfig {
    fn default() -> Self {
        LearningConfig {
            prior_sd_pct: 5.0,
            noise_sd_pct: 0.3,
            drift_sd_pct: 0.02,
            fill_term: true,
            max_step_pct: 3.0,
            outlier_pct: 10.0,
        }
    }
}

/// Closed-loop dosing on the load cell (mode `gravimetric`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GravimetricConfig {
    /// Initial estimate of the fall time from gate to trough, s (seeds the preact).
    pub in_flight_s: f64,
    /// Initial estimate of the load cell's lag, s (seeds the preact).
    pub scale_lag_s: f64,
    /// Fraction of each feed's overshoot added to the preact once it has settled (the first
    /// feeds of a profile average their overshoots: gain 1/(n+1) while that is larger).
    pub preact_gain: f64,
    /// With the gate open, a reading that moves less than `stuck_band_g` for this long is a
    /// stuck load cell: alarm and close, ms. Counted from the hold's start after the first
    /// pellets' way to the cell (`in_flight_s` + `scale_lag_s`), so that sum must end before
    /// the open-time watchdog (`safety.max_open_ms`) closes the baffle, or the check never
    /// fires (`ProgramConfig::validate` refuses it).
    pub stuck_ms: f64,
    pub stuck_band_g: f64,
    /// The baffle closes at this multiple of the model's hold whatever the scale says.
    pub max_hold_factor: f64,
}

impl Default for GravimetricConfig {
    fn default() -> Self {
        GravimetricConfig {
            in_flight_s: 0.15,
            scale_lag_s: 0.05,
            preact_gain: 0.3,
            stuck_ms: 250.0,
            stuck_band_g: 1.0,
            max_hold_factor: 2.0,
        }
    }
}

fn default_settle_ms() -> f64 {
    3000.0
}

fn default_settle_min_ms() -> f64 {
    600.0
}

/// The feed model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeedConfig {
    pub mode: DosingMode,
    /// Hopper floor slope, degrees from vertical (selects the rate table rows).
    pub slope_deg: f64,
    /// The rate table file, relative to the configuration file; absent = the paper's table.
    #[serde(default)]
    pub rates_file: Option<String>,
    /// With a load cell: after closing, wait at least this long for the last feed to land, ms.
    #[serde(default = "default_settle_min_ms")]
    pub settle_min_ms: f64,
    /// ... and at most this long for a stable reading before recording no measured mass, ms.
    #[serde(default = "default_settle_ms")]
    pub settle_max_ms: f64,
    #[serde(default)]
    pub learning: LearningConfig,
    #[serde(default)]
    pub gravimetric: GravimetricConfig,
}

/// An animal profile: which pellet class, how wide to open, how fast it flows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    pub name: String,
    pub pellet_class: String,
    pub baffle_mm: f64,
    /// Expected flow at `baffle_mm`, g/s; scales the rate curve. Absent = the table's value.
    #[serde(default)]
    pub rate_g_per_s: Option<f64>,
}

/// An animal on the roster.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RosterEntry {
    pub tag: u64,
    pub name: String,
    pub profile: String,
    pub ration_g: f64,
}

/// Everything the program needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProgramConfig {
    pub servo: ServoConfig,
    pub acquisition: AcquisitionConfig,
    pub safety: SafetyConfig,
    pub feed: FeedConfig,
    #[serde(rename = "profile")]
    pub profiles: Vec<Profile>,
    #[serde(rename = "animal")]
    pub roster: Vec<RosterEntry>,
    /// The station has a load cell: `[bus.scale]` on a field bus, the simulated plant's
    /// `load_cell`. Not a field of the station file: its loader sets it. A configured cell
    /// is expected to answer from the start, so one that never does raises
    /// [`Alarm::ScaleLost`](crate::events::Alarm::ScaleLost) as one lost while running does.
    /// Without it (the default, as in a trace of an earlier version) a cell counts as there
    /// only once it has given a reading.
    #[serde(default)]
    pub load_cell: bool,
}

fn positive(out: &mut Vec<ConfigIssue>, path: &str, v: f64) {
    if !(v.is_finite() && v > 0.0) {
        out.push(ConfigIssue::at(path, format!("must be positive, got {v}")));
    }
}

/// Why a profile's opening cannot be fed from its class's rate curve, if it cannot: the class
/// clogs there, or the opening lies outside the openings the table measured
/// ([`rates::RateCurve::range_mm`]), where the curve's rate is an extrapolation (above the
/// table a line continued, which for a table falling with the opening reaches no flow).
fn opening_problem(p: &Profile, c: &rates::RateCurve, slope_deg: f64) -> Option<String> {
    let h = p.baffle_mm;
    if c.covers(h) {
        return None;
    }
    let (lo, hi) = c.range_mm();
    let range = if lo == hi {
        format!("{lo} mm only")
    } else {
        format!("{lo} to {hi} mm")
    };
    match c.clogged_at_mm() {
        Some(cl) if h <= cl + 5e-4 => Some(format!(
            "profile {:?}: class {} does not flow at {h} mm: the rate table has it clogged at \
             {cl} mm, and flowing at {range}",
            p.name, p.pellet_class
        )),
        _ => Some(format!(
            "profile {:?}: {h} mm is outside the rate table's openings for class {} at \
             {slope_deg} deg ({range}): the rate there would be extrapolated, not measured",
            p.name, p.pellet_class
        )),
    }
}

/// The longest settling time-out, ms: ten minutes, far beyond any scale's settling (a few
/// seconds) and short enough that a cell that never settles is noticed the same day.
pub const SETTLE_MAX_MS: f64 = 600_000.0;
/// The longest pellet flight or scale lag, s: a feeder's pellets reach the trough in well
/// under a second and a load cell's filter lags by about as much.
pub const FLIGHT_MAX_S: f64 = 10.0;
/// The largest gravimetric hold limit, as a multiple of the planned hold.
pub const HOLD_FACTOR_MAX: f64 = 10.0;
/// The widest `servo.closed_tolerance_mm`. The baffle counts as closed within it (with the
/// home switch), and the maximum-open-time watchdog counts it open only beyond it
/// (`Program`'s safety scan), so the window must stay far below any opening: at 1 mm the
/// paper's classes flow nothing (their rate curves reach zero flow near 5 mm,
/// `RateCurve::zero_gap_mm`), while a value meant in pulses (30) or in tenths of a mm took
/// a baffle held at 28 mm by a drive alarm for closed and the watchdog never fired.
pub const CLOSED_TOLERANCE_MAX_MM: f64 = 1.0;
/// How far a commanded position may lie from the one asked for, mm. The drive is commanded
/// in whole pulses ([`ServoConfig::pulses`]) while the feed is planned on `baffle_mm`: at the
/// paper's 28 mm the rate changes by about 40 g/s per mm of 625 g/s (6.5 % per mm), so
/// 0.05 mm is 0.3 % of the flow, the seed's feed-to-feed scatter; 0.1 pulses/mm put the
/// 28 mm lamb opening at 30 mm, 29 % over.
pub const PULSE_ERROR_MAX_MM: f64 = 0.05;
/// The largest `feed.learning.prior_sd_pct` and `noise_sd_pct`: 100 % (1 SD) is a rate that
/// may be off by a factor e, beyond which a table or a scale says nothing. Unbounded, a
/// value whose square overflows (1e200) made the Kalman gain inf/inf = NaN at the first
/// measured feed and every later plan "not a time".
pub const LEARNING_SD_MAX_PCT: f64 = 100.0;
/// The largest `feed.learning.drift_sd_pct`: a true rate that moves 10 % (1 SD) from one feed
/// to the next is not a drift but another hopper; already at that the gain against the
/// seed's 0.3 % scatter is 0.999, every feed taken at face value, so more follows no faster.
pub const DRIFT_SD_MAX_PCT: f64 = 10.0;
/// The longest `safety.comm_loss_ms`. The I/O module carries the e-stop chain's input: a
/// station that cannot read it must stop within seconds, not after the minutes a value meant
/// in other units (600 000) allowed, feeding on meanwhile. The daemon waits
/// `comm_loss_ms` + 100 ms, at most 10 s, for the link alarms after the bus ends
/// (src/daemon.rs), so a longer one would not be seen there either; 5 s leaves that margin
/// and is twenty-five times the shipped 200 ms, above the bus's own loss rule (about 2.5 s
/// on a silent serial line, fieldbus).
pub const COMM_LOSS_MAX_MS: f64 = 5000.0;
/// The longest `safety.max_open_ms`: one minute. The watchdog closes a baffle that a fault
/// holds open. It must lie above the longest hold a station plans: the shipped rations take
/// about 1.2 s (700 g at 598 g/s), and a whole day's 3 kg at the slowest flowing rate of the
/// shipped tables (74 g/s, config/rates-dem.toml) takes 41 s. A minute is twelve times the
/// shipped 5 s. Unbounded, a value in the wrong unit (5e6, meant as 5000 s or in µs) turned
/// the watchdog off, and a baffle stuck open for one minute at the paper's 600 g/s already
/// pours out 36 kg.
pub const MAX_OPEN_MAX_MS: f64 = 60_000.0;
/// The longest `acquisition.repeat_window_ms`: one day. The window keeps an animal fed from
/// a second decision while it stays at or comes straight back to the station (shipped:
/// 60 s). The ledger's allowance starts again every day: a longer window would keep an
/// animal from the next day's meals (1e300 was accepted).
pub const REPEAT_WINDOW_MAX_MS: f64 = 86_400_000.0;
/// The largest `feed.learning.max_step_pct`: 100 %, the rate factor doubled or halved by one
/// feed (the step is bounded by ln(1 + max_step_pct / 100) either way). Nothing overflows
/// above it, but a bound that large bounds nothing: the prior itself is at most
/// [`LEARNING_SD_MAX_PCT`] (a factor e), and one disturbed feed (a stone in the trough)
/// could halve the next plan. 500 was accepted; the shipped value is 3 %.
pub const MAX_STEP_MAX_PCT: f64 = 100.0;
/// The largest `feed.learning.outlier_pct`: 50 %. The screen is two-sided, |a − b| / b over
/// the reference b, and a measured factor is never below 0: from 100 % on its lower side is
/// gone, and a feed of a hundredth of the plan (a bridged hopper, an animal eating from the
/// trough) taught. At 50 % a feed of half or one and a half times the reference still does
/// not teach; that is five times the shipped 10 %. 1e6 was accepted and screened nothing.
pub const OUTLIER_MAX_PCT: f64 = 50.0;
/// A motion's time-out must be at least this multiple of the motion's nominal duration ...
pub const TIMEOUT_MOTION_FACTOR: f64 = 1.5;
/// ... plus this, ms: the command's way to the drive and the in-position report's way back
/// (a few bus cycles, 10-30 ms each on RTU at 9600 baud) and the drive's settling.
pub const TIMEOUT_LATENCY_MS: f64 = 200.0;
/// The fastest `servo.jog_speed_mm_per_s` and `home_speed_mm_per_s`, besides the feed
/// speed itself. Both moves run in maintenance, where a technician's hand may be at the
/// hopper: the hold-to-run jog, and the reference run after a reset. 250 mm/s is the
/// "reduced speed" that ISO 10218-1 (industrial robots, clause "reduced speed control")
/// allows while a person teaches at the machine; it is an upper bound, not a choice: the
/// shipped 10 mm/s takes 4 s for the 40 mm travel, 250 mm/s takes 0.16 s.
pub const CRAWL_MAX_MM_PER_S: f64 = 250.0;
/// A jog or homing speed above this (and refused) that would be a crawl if read as drive
/// pulses per second gets the hint "a value in pulses/s?": station.toml quoted the seed's
/// ZRN as 1000 pulses/s (10 mm/s at 100 pulses/mm), and 1000 mm/s was accepted.
pub const PULSES_HINT_ABOVE_MM_PER_S: f64 = 100.0;
/// The fastest `servo.accel_mm_per_s2`: about 10 g, the top of what fast linear servo axes
/// carrying light loads reach; a steel baffle plate with its linkage, lifted against the
/// feed on it, is no lighter. The shipped 4000 mm/s² is 0.4 g. Written in drive pulses
/// (4000 mm/s² is 400 000 pulses/s² at 100 pulses/mm) it is 40 g, and was accepted.
pub const ACCEL_MAX_MM_PER_S2: f64 = 100_000.0;
/// A feed speed more than this many times the fastest any move of the travel reaches at
/// the configured acceleration (a triangular profile over the whole travel peaks at
/// `sqrt(accel × travel)`) is refused: no move ever runs at it, and a value off by an order
/// of magnitude is a unit mistake (20 000, the shipped 200 mm/s in pulses/s, was accepted),
/// not a cruise speed. A speed above the reachable one but within this factor (an "as fast
/// as it goes") is taken: the stroke model follows the profile the drive runs.
pub const SPEED_REACH_FACTOR: f64 = 10.0;
/// The shortest `feed.gravimetric.stuck_ms`, `feed.settle_min_ms` and
/// `safety.comm_loss_ms`, in scans of `station.scan_period_ms` ...
pub const TIME_FLOOR_SCANS: f64 = 10.0;
/// ... and at least this, ms. Each of them waits for a reading to change: the load cell's
/// or a device's over the bus, polled every 10 to 50 ms on the shipped bus, and refreshed
/// once a scan at best. A time shorter than ten scans or 10 ms sees at most one reading, so
/// no real value is below it; 0.25 or 0.2 written for 250 or 200 ms (seconds for ms) was
/// accepted.
pub const TIME_FLOOR_MS: f64 = 10.0;
/// The shortest `acquisition.tag_max_age_ms`. A frame is stale when the scan that would
/// start the feed sees it later than this after the bus master read it: the frame's way from
/// the reader to the scan is a bus exchange (10-30 ms on RTU at 9600 baud, see
/// [`TIMEOUT_LATENCY_MS`]) and a scan. Below 50 ms frames were stale on arrival: 2 (meant as
/// 2 s) fed nothing in 20 s, with no word in the log. On a field bus the station file also
/// asks for at least the reader's poll period (a debounce needs two frames within it).
pub const TAG_AGE_MIN_MS: f64 = 50.0;
/// The shortest `acquisition.repeat_window_ms` other than 0 (off). The window keeps an
/// animal that stays at the reader from being fed twice: a visit lasts seconds, so a window
/// under a second protects nothing and is a value meant in seconds (60 for 60 s).
pub const REPEAT_WINDOW_MIN_MS: f64 = 1000.0;

impl ProgramConfig {
    /// Every problem in the values, each with the path of its field. `table` is the rate table
    /// the program will use: every profile's class must have a flowing curve at the feed's
    /// slope, and its opening must lie within the openings the table measured for that class
    /// (an opening where the class clogs, or below or above the table, is refused).
    pub fn validate(&self, table: Option<&rates::RateTable>) -> Vec<ConfigIssue> {
        let mut out = Vec::new();
        let s = &self.servo;
        positive(&mut out, "servo.pulses_per_mm", s.pulses_per_mm);
        positive(&mut out, "servo.speed_mm_per_s", s.speed_mm_per_s);
        positive(&mut out, "servo.accel_mm_per_s2", s.accel_mm_per_s2);
        positive(&mut out, "servo.home_speed_mm_per_s", s.home_speed_mm_per_s);
        positive(&mut out, "servo.jog_speed_mm_per_s", s.jog_speed_mm_per_s);
        positive(&mut out, "servo.move_timeout_ms", s.move_timeout_ms);
        positive(&mut out, "servo.homing_timeout_ms", s.homing_timeout_ms);
        positive(&mut out, "servo.closed_tolerance_mm", s.closed_tolerance_mm);
        self.check_closed_tolerance(&mut out);
        self.check_pulse_resolution(&mut out);
        if !(s.travel_min_mm >= 0.0 && s.travel_max_mm > s.travel_min_mm && s.travel_max_mm <= 40.0)
        {
            out.push(ConfigIssue::at(
                "servo.travel_max_mm",
                format!(
                    "travel must satisfy 0 <= travel_min_mm < travel_max_mm <= 40 (the baffle's \
                     travel), got {} to {}",
                    s.travel_min_mm, s.travel_max_mm
                ),
            ));
        }
        // The reference run ends at the home switch, which the drive takes as 0 pulses, and
        // the closed position is checked there (`travel_min_mm` within the closed tolerance,
        // and the home switch made): a closed position above it could never be confirmed,
        // and the station would never finish homing. Every shipped station closes at 0.
        if s.travel_min_mm > 0.0 {
            out.push(ConfigIssue::at(
                "servo.travel_min_mm",
                format!(
                    "the closed position must be 0 mm, the home switch where the reference \
                     run ends (the baffle is confirmed closed there, on the switch), got {} mm",
                    s.travel_min_mm
                ),
            ));
        }
        let a = &self.acquisition;
        if a.debounce_reads == 0 {
            out.push(ConfigIssue::at(
                "acquisition.debounce_reads",
                "must be at least 1",
            ));
        }
        if !(a.repeat_window_ms >= 0.0 && a.repeat_window_ms <= REPEAT_WINDOW_MAX_MS) {
            out.push(ConfigIssue::at(
                "acquisition.repeat_window_ms",
                format!(
                    "must be within 0..={REPEAT_WINDOW_MAX_MS} ms (a day: the allowance starts \
                     again daily), got {}",
                    a.repeat_window_ms
                ),
            ));
        }
        positive(&mut out, "acquisition.tag_max_age_ms", a.tag_max_age_ms);
        if !(self.safety.max_open_ms > 0.0 && self.safety.max_open_ms <= MAX_OPEN_MAX_MS) {
            out.push(ConfigIssue::at(
                "safety.max_open_ms",
                format!(
                    "must be positive and at most {MAX_OPEN_MAX_MS} ms (the open-time watchdog; \
                     a value in seconds or µs?), got {}",
                    self.safety.max_open_ms
                ),
            ));
        }
        if !(self.safety.comm_loss_ms > 0.0 && self.safety.comm_loss_ms <= COMM_LOSS_MAX_MS) {
            out.push(ConfigIssue::at(
                "safety.comm_loss_ms",
                format!(
                    "must be positive and at most {COMM_LOSS_MAX_MS} ms (a lost I/O module is an \
                     e-stop that cannot be read), got {}",
                    self.safety.comm_loss_ms
                ),
            ));
        }
        let f = &self.feed;
        positive(&mut out, "feed.settle_min_ms", f.settle_min_ms);
        // Finite and bounded: the settling time-out is the only way out of `settling` when
        // the cell does not settle (an animal eating from the trough, a lost scale), so an
        // infinite one held the station there for good without an alarm.
        if !(f.settle_max_ms >= f.settle_min_ms && f.settle_max_ms <= SETTLE_MAX_MS) {
            out.push(ConfigIssue::at(
                "feed.settle_max_ms",
                format!(
                    "must be at least settle_min_ms ({}) and at most {SETTLE_MAX_MS}, got {}",
                    f.settle_min_ms, f.settle_max_ms
                ),
            ));
        }
        let l = &f.learning;
        for (field, v) in [
            ("feed.learning.prior_sd_pct", l.prior_sd_pct),
            ("feed.learning.noise_sd_pct", l.noise_sd_pct),
        ] {
            if !(v > 0.0 && v <= LEARNING_SD_MAX_PCT) {
                out.push(ConfigIssue::at(
                    field,
                    format!("must be positive and at most {LEARNING_SD_MAX_PCT} %, got {v}"),
                ));
            }
        }
        if !(l.drift_sd_pct >= 0.0 && l.drift_sd_pct <= DRIFT_SD_MAX_PCT) {
            out.push(ConfigIssue::at(
                "feed.learning.drift_sd_pct",
                format!(
                    "must be within 0..={DRIFT_SD_MAX_PCT} % per feed, got {}",
                    l.drift_sd_pct
                ),
            ));
        }
        if !(l.max_step_pct > 0.0 && l.max_step_pct <= MAX_STEP_MAX_PCT) {
            out.push(ConfigIssue::at(
                "feed.learning.max_step_pct",
                format!(
                    "must be positive and at most {MAX_STEP_MAX_PCT} % per feed (the rate \
                     doubled), got {}",
                    l.max_step_pct
                ),
            ));
        }
        if !(l.outlier_pct > 0.0 && l.outlier_pct <= OUTLIER_MAX_PCT) {
            out.push(ConfigIssue::at(
                "feed.learning.outlier_pct",
                format!(
                    "must be positive and at most {OUTLIER_MAX_PCT} % (from 100 % on no low \
                     feed is an outlier), got {}",
                    l.outlier_pct
                ),
            ));
        }
        let g = &f.gravimetric;
        // Seconds between the baffle and the scale: an infinite one made the preact infinite
        // (every gravimetric feed closed at once) and the stuck-cell check never begin.
        for (field, v) in [
            ("feed.gravimetric.in_flight_s", g.in_flight_s),
            ("feed.gravimetric.scale_lag_s", g.scale_lag_s),
        ] {
            if !(0.0..=FLIGHT_MAX_S).contains(&v) {
                out.push(ConfigIssue::at(
                    field,
                    format!("must be within 0..={FLIGHT_MAX_S} s, got {v}"),
                ));
            }
        }
        if !(g.preact_gain > 0.0 && g.preact_gain <= 1.0) {
            out.push(ConfigIssue::at(
                "feed.gravimetric.preact_gain",
                "must be within (0, 1]",
            ));
        }
        // The stuck-cell check counts from the hold's start plus the first pellets' way to
        // the cell; the watchdog counts from the opening, which is earlier. A stuck time that
        // does not end before the watchdog closes the baffle never fires: a stuck cell then
        // ended in the open-time alarm, not the one naming the cell. (Only against a flight,
        // lag and watchdog that are themselves accepted: those are said above.)
        let grace_ms = (g.in_flight_s + g.scale_lag_s) * 1000.0;
        let max_open = self.safety.max_open_ms;
        let comparable = [g.in_flight_s, g.scale_lag_s]
            .iter()
            .all(|v| (0.0..=FLIGHT_MAX_S).contains(v))
            && max_open > 0.0
            && max_open <= MAX_OPEN_MAX_MS;
        if !(g.stuck_ms > 0.0 && g.stuck_ms.is_finite()) {
            positive(&mut out, "feed.gravimetric.stuck_ms", g.stuck_ms);
        } else if comparable && max_open <= grace_ms {
            // No stuck time could fit ("below -195 ms" was asked of stuck_ms): the watchdog
            // is the key to change, and it is said at its own line.
            let hint = if max_open < 100.0 {
                " (a value in seconds? the value is in ms)"
            } else {
                ""
            };
            out.push(ConfigIssue::at(
                "safety.max_open_ms",
                format!(
                    "{max_open} ms leaves no time for the stuck-cell check: it begins after \
                     feed.gravimetric.in_flight_s + scale_lag_s ({grace_ms:.0} ms) and needs \
                     stuck_ms ({} ms) more, so max_open_ms must be above {:.0} ms{hint}",
                    g.stuck_ms,
                    grace_ms + g.stuck_ms
                ),
            ));
        } else if comparable && g.stuck_ms + grace_ms >= max_open {
            out.push(ConfigIssue::at(
                "feed.gravimetric.stuck_ms",
                format!(
                    "{} ms and the {grace_ms:.0} ms before it (in_flight_s + scale_lag_s) must end \
                     before safety.max_open_ms ({max_open} ms), or the open-time watchdog \
                     closes first and the stuck-cell check never fires: it must be below {:.0} ms",
                    g.stuck_ms,
                    max_open - grace_ms
                ),
            ));
        }
        positive(&mut out, "feed.gravimetric.stuck_band_g", g.stuck_band_g);
        if !(1.0..=HOLD_FACTOR_MAX).contains(&g.max_hold_factor) {
            out.push(ConfigIssue::at(
                "feed.gravimetric.max_hold_factor",
                format!(
                    "must be within 1..={HOLD_FACTOR_MAX}, got {}",
                    g.max_hold_factor
                ),
            ));
        }
        if !(self.feed.slope_deg > 0.0 && self.feed.slope_deg < 90.0) {
            out.push(ConfigIssue::at(
                "feed.slope_deg",
                format!("must be within 0..90 degrees, got {}", self.feed.slope_deg),
            ));
        }
        for (i, p) in self.profiles.iter().enumerate() {
            let base = format!("profile[{i}]");
            if self.profiles[..i].iter().any(|q| q.name == p.name) {
                out.push(ConfigIssue::at(
                    &format!("{base}.name"),
                    format!("duplicate profile name {:?}", p.name),
                ));
            }
            // The opening is a gap above the closed position: the move goes to
            // travel_min_mm + baffle_mm, which must be commandable (before, the opening was
            // checked as an absolute position: travel 2..29 mm passed a 28 mm profile, whose
            // move to 30 mm was clamped to 29, a 27 mm gap and about 6.5 % less feed).
            if !(p.baffle_mm > 0.0 && s.travel_min_mm + p.baffle_mm <= s.travel_max_mm) {
                out.push(ConfigIssue::at(
                    &format!("{base}.baffle_mm"),
                    format!(
                        "an opening of {} mm above the closed position {} mm must be positive \
                         and reach at most travel_max_mm ({} mm), got {} mm",
                        p.baffle_mm,
                        s.travel_min_mm,
                        s.travel_max_mm,
                        s.travel_min_mm + p.baffle_mm
                    ),
                ));
            }
            if let Some(r) = p.rate_g_per_s {
                positive(&mut out, &format!("{base}.rate_g_per_s"), r);
            }
            if let Some(t) = table {
                match t.curve(&p.pellet_class, self.feed.slope_deg) {
                    Err(e) => {
                        // Classes are case-sensitive: "c" for the table's "C" read as a class
                        // of its own, with no word of the likely slip.
                        let like = t.classes().into_iter().find(|c| {
                            *c != p.pellet_class && c.eq_ignore_ascii_case(&p.pellet_class)
                        });
                        let hint = like.map_or(String::new(), |c| {
                            format!(" (classes are case-sensitive: {c:?}?)")
                        });
                        out.push(ConfigIssue::at(
                            &format!("{base}.pellet_class"),
                            format!("{e}{hint}"),
                        ))
                    }
                    Ok(c) => {
                        if let Some(m) = opening_problem(p, &c, self.feed.slope_deg) {
                            out.push(ConfigIssue::at(&format!("{base}.baffle_mm"), m));
                        }
                    }
                }
            }
        }
        for (i, r) in self.roster.iter().enumerate() {
            let base = format!("animal[{i}]");
            if self.roster[..i].iter().any(|q| q.tag == r.tag) {
                out.push(ConfigIssue::at(
                    &format!("{base}.tag"),
                    format!("duplicate tag {}", r.tag),
                ));
            }
            if r.tag == 0 {
                out.push(ConfigIssue::at(
                    &format!("{base}.tag"),
                    "tag 0 is not a tag",
                ));
            }
            // The feeds are filed and reported by name: two animals of one name could not be
            // told apart in `report feeds`.
            if let Some(j) = self.roster[..i].iter().position(|q| q.name == r.name) {
                out.push(ConfigIssue::at(
                    &format!("{base}.name"),
                    format!(
                        "duplicate name {:?}: animal[{j}] (tag {}) has it too (tag {})",
                        r.name, self.roster[j].tag, r.tag
                    ),
                ));
            }
            if !self.profiles.iter().any(|p| p.name == r.profile) {
                out.push(ConfigIssue::at(
                    &format!("{base}.profile"),
                    format!("no profile named {:?}", r.profile),
                ));
            }
            positive(&mut out, &format!("{base}.ration_g"), r.ration_g);
        }
        out
    }

    /// `servo.closed_tolerance_mm` against what it decides: at least half a pulse (the drive
    /// reports whole pulses, so a narrower window may never hold the closed position), at most
    /// [`CLOSED_TOLERANCE_MAX_MM`], and below half the smallest opening, so that a baffle held
    /// half open counts as open for the maximum-open-time watchdog.
    fn check_closed_tolerance(&self, out: &mut Vec<ConfigIssue>) {
        let s = &self.servo;
        let tol = s.closed_tolerance_mm;
        if !(tol.is_finite() && tol > 0.0) {
            return; // said above
        }
        let field = "servo.closed_tolerance_mm";
        if s.pulses_per_mm.is_finite() && s.pulses_per_mm > 0.0 && tol < 0.5 / s.pulses_per_mm {
            out.push(ConfigIssue::at(
                field,
                format!(
                    "{tol} mm is less than half a drive pulse ({} mm at {} pulses/mm): the \
                     reported position, in whole pulses, might never lie within it",
                    0.5 / s.pulses_per_mm,
                    s.pulses_per_mm
                ),
            ));
        }
        if tol > CLOSED_TOLERANCE_MAX_MM {
            out.push(ConfigIssue::at(
                field,
                format!(
                    "{tol} mm is more than {CLOSED_TOLERANCE_MAX_MM} mm: a baffle that far open \
                     would count as closed, and the maximum-open-time watchdog counts it open \
                     only beyond this (a value in pulses?)"
                ),
            ));
        }
        let smallest = self
            .profiles
            .iter()
            .filter(|p| p.baffle_mm.is_finite() && p.baffle_mm > 0.0)
            .min_by(|a, b| a.baffle_mm.total_cmp(&b.baffle_mm));
        if let Some(p) = smallest
            && tol <= CLOSED_TOLERANCE_MAX_MM
            && tol >= p.baffle_mm / 2.0
        {
            out.push(ConfigIssue::at(
                field,
                format!(
                    "{tol} mm is not below half the smallest opening ({} mm, profile {:?}): a \
                     baffle held open there would escape the maximum-open-time watchdog",
                    p.baffle_mm, p.name
                ),
            ));
        }
    }

    /// The drive's pulses against the positions and speeds commanded in them: every opening
    /// (and the closed position) within [`PULSE_ERROR_MAX_MM`] of a whole pulse, the travel
    /// within the position's `i32` and every speed and the acceleration within the command's
    /// `u32` (both saturated silently: [`ServoConfig::pulses`], [`ServoConfig::pps`]).
    fn check_pulse_resolution(&self, out: &mut Vec<ConfigIssue>) {
        let s = &self.servo;
        let ppm = s.pulses_per_mm;
        if !(ppm.is_finite() && ppm > 0.0) {
            return; // said above
        }
        let field = "servo.pulses_per_mm";
        if s.travel_max_mm.is_finite() && s.travel_max_mm * ppm > f64::from(i32::MAX) {
            out.push(ConfigIssue::at(
                field,
                format!(
                    "travel_max_mm {} mm at {ppm} pulses/mm is {:e} pulses, more than a drive \
                     position holds ({})",
                    s.travel_max_mm,
                    s.travel_max_mm * ppm,
                    i32::MAX
                ),
            ));
            return;
        }
        let closed = std::iter::once(("the closed position travel_min_mm".to_string(), 0.0));
        let openings = self.profiles.iter().map(|p| {
            (
                format!(
                    "the opening of profile {:?} ({} mm above it)",
                    p.name, p.baffle_mm
                ),
                p.baffle_mm,
            )
        });
        for (what, above) in closed.chain(openings) {
            let at = s.travel_min_mm + above;
            if !at.is_finite() {
                continue;
            }
            let pulses = s.pulses(at);
            let off = (s.mm(pulses) - at).abs();
            if off > PULSE_ERROR_MAX_MM {
                out.push(ConfigIssue::at(
                    field,
                    format!(
                        "at {ppm} pulses/mm {what}, {at} mm, is commanded as {pulses} pulses = \
                         {} mm, {off:.3} mm off (at most {PULSE_ERROR_MAX_MM} mm; a value in \
                         mm per pulse?)",
                        s.mm(pulses)
                    ),
                ));
            }
        }
        for (f, v) in [
            ("servo.speed_mm_per_s", s.speed_mm_per_s),
            ("servo.accel_mm_per_s2", s.accel_mm_per_s2),
            ("servo.home_speed_mm_per_s", s.home_speed_mm_per_s),
            ("servo.jog_speed_mm_per_s", s.jog_speed_mm_per_s),
        ] {
            if v.is_finite() && v * ppm > f64::from(u32::MAX) {
                out.push(ConfigIssue::at(
                    f,
                    format!(
                        "{v} at {ppm} pulses/mm is {:e} pulses, more than the drive command \
                         holds ({})",
                        v * ppm,
                        u32::MAX
                    ),
                ));
            }
        }
    }

    /// Values in the wrong unit, which the station file's check adds to
    /// [`ProgramConfig::validate`] and [`ProgramConfig::check_operation`]: a jog or homing
    /// speed that is no crawl (above the feed speed or [`CRAWL_MAX_MM_PER_S`]), and times in
    /// ms that no real setting is short enough for (seconds written for ms), each with a
    /// hint. `scan_period_ms` is the station's scan period.
    ///
    /// Not part of `validate`, which the program (and every replay of a trace) applies: the
    /// program's own tests run on short windows and ages on purpose.
    pub fn check_units(&self, scan_period_ms: f64) -> Vec<ConfigIssue> {
        let mut out = Vec::new();
        let s = &self.servo;
        let speed = s.speed_mm_per_s;
        let feed_ok = speed.is_finite() && speed > 0.0;
        let crawl_max = if feed_ok {
            speed.min(CRAWL_MAX_MM_PER_S)
        } else {
            CRAWL_MAX_MM_PER_S
        };
        // The hint for a value `v` that, read as drive pulses (per s, or per s²), gives a
        // plausible one in mm (`ok`): every speed and acceleration check says it alike.
        let ppm = s.pulses_per_mm;
        let in_pulses = |v: f64, ok: &dyn Fn(f64) -> bool, unit: &str, per: &str| {
            if ppm.is_finite() && ppm > 0.0 && ok(v / ppm) {
                format!(
                    " (a value in pulses/{per}? {v} pulses/{per} is {} {unit} at {ppm} pulses/mm)",
                    v / ppm
                )
            } else {
                String::new()
            }
        };
        for (field, v, what) in [
            (
                "servo.jog_speed_mm_per_s",
                s.jog_speed_mm_per_s,
                "the maintenance jog",
            ),
            (
                "servo.home_speed_mm_per_s",
                s.home_speed_mm_per_s,
                "the reference run after a reset",
            ),
        ] {
            if !(v.is_finite() && v > 0.0) || v <= crawl_max {
                continue; // a bad number is said by validate
            }
            let bound = if feed_ok && speed < CRAWL_MAX_MM_PER_S {
                format!("the feed speed servo.speed_mm_per_s ({speed} mm/s)")
            } else {
                format!("{CRAWL_MAX_MM_PER_S} mm/s (the reduced speed of ISO 10218-1)")
            };
            let hint = if v > PULSES_HINT_ABOVE_MM_PER_S {
                in_pulses(v, &|mm| mm <= crawl_max, "mm/s", "s")
            } else {
                String::new()
            };
            out.push(ConfigIssue::at(
                field,
                format!(
                    "{v} mm/s is above {bound}: {what} runs with a technician at the hopper \
                     and must be a crawl a hand can leave (shipped: 10 mm/s){hint}"
                ),
            ));
        }
        // The feed moves' speed and acceleration against what the travel allows, with the
        // pulses hint where the value read as drive pulses is a plausible one.
        let accel = s.accel_mm_per_s2;
        let accel_ok = accel.is_finite() && accel > 0.0;
        if accel_ok && accel > ACCEL_MAX_MM_PER_S2 {
            let hint = in_pulses(accel, &|a| a <= ACCEL_MAX_MM_PER_S2, "mm/s²", "s²");
            out.push(ConfigIssue::at(
                "servo.accel_mm_per_s2",
                format!(
                    "{accel} mm/s² is above {ACCEL_MAX_MM_PER_S2} mm/s² (about 10 g, the top of \
                     fast servo axes; shipped: 4000 mm/s²){hint}"
                ),
            ));
        }
        let travel = s.travel_max_mm - s.travel_min_mm;
        if feed_ok && accel_ok && accel <= ACCEL_MAX_MM_PER_S2 && travel.is_finite() && travel > 0.0
        {
            let reach = (accel * travel).sqrt();
            if speed > SPEED_REACH_FACTOR * reach {
                let hint = in_pulses(speed, &|v| v <= reach, "mm/s", "s");
                out.push(ConfigIssue::at(
                    "servo.speed_mm_per_s",
                    format!(
                        "{speed} mm/s is more than {SPEED_REACH_FACTOR} times the fastest a move \
                         reaches: at {accel} mm/s² over the {travel} mm travel a move peaks at \
                         {reach:.0} mm/s (shipped: 200 mm/s){hint}"
                    ),
                ));
            }
        }
        let scan = if scan_period_ms.is_finite() && scan_period_ms > 0.0 {
            scan_period_ms
        } else {
            0.0 // said by the station file's check
        };
        let floor = (TIME_FLOOR_SCANS * scan).max(TIME_FLOOR_MS);
        for (field, v) in [
            ("feed.gravimetric.stuck_ms", self.feed.gravimetric.stuck_ms),
            ("feed.settle_min_ms", self.feed.settle_min_ms),
            ("safety.comm_loss_ms", self.safety.comm_loss_ms),
        ] {
            if v > 0.0 && v < floor {
                out.push(ConfigIssue::at(
                    field,
                    format!(
                        "{v} ms is shorter than any reading takes to change: at least {floor} ms \
                         ({TIME_FLOOR_SCANS} scans of {scan} ms, and at least {TIME_FLOOR_MS} \
                         ms) (seconds? the value is in ms)"
                    ),
                ));
            }
        }
        let a = &self.acquisition;
        if a.tag_max_age_ms > 0.0 && a.tag_max_age_ms < TAG_AGE_MIN_MS {
            out.push(ConfigIssue::at(
                "acquisition.tag_max_age_ms",
                format!(
                    "{} ms is shorter than a frame's way from the reader to the scan: at least \
                     {TAG_AGE_MIN_MS} ms, or every frame is stale and no tag is ever taken \
                     (seconds? the value is in ms)",
                    a.tag_max_age_ms
                ),
            ));
        }
        if a.repeat_window_ms > 0.0 && a.repeat_window_ms < REPEAT_WINDOW_MIN_MS {
            out.push(ConfigIssue::at(
                "acquisition.repeat_window_ms",
                format!(
                    "{} ms ends before an animal leaves the reader: 0 (off) or at least \
                     {REPEAT_WINDOW_MIN_MS} ms (seconds? the value is in ms)",
                    a.repeat_window_ms
                ),
            ));
        }
        out
    }

    /// What the station file's check adds to [`ProgramConfig::validate`]: settings the
    /// program runs with safely but that fault or refuse every feed, so a station that
    /// checks out could not feed. Time-outs shorter than the motions they bound (every move
    /// or reference run a fault), and a roster ration the program's own planning
    /// ([`crate::program::plan_hold`], on the profile's curve from `table`) refuses: below
    /// the stroke mass, a hold beyond `max_open_ms`, a profile rate or servo speed in the
    /// wrong unit. The plan is checked as configured: in mode `learning` a learned rate
    /// factor moves it at run time (the program still refuses a plan that does not fit),
    /// and the allowance ledger may grant less than `ration_g`.
    ///
    /// Not part of `validate`, which [`crate::program::Program::new`] (and so every replay)
    /// applies: the program's own refusals and time-outs are tested on such settings.
    pub fn check_operation(&self, table: Option<&rates::RateTable>) -> Vec<ConfigIssue> {
        let mut out = Vec::new();
        let s = &self.servo;
        let motion_ok = [s.speed_mm_per_s, s.accel_mm_per_s2]
            .iter()
            .all(|v| v.is_finite() && *v > 0.0)
            && s.travel_min_mm.is_finite()
            && s.travel_max_mm.is_finite()
            && s.travel_max_mm > s.travel_min_mm;
        if motion_ok && s.move_timeout_ms.is_finite() && s.move_timeout_ms > 0.0 {
            let longest =
                rates::stroke::TrapezoidMove::new(s.travel_min_mm, s.travel_max_mm, s.limits())
                    .duration_s()
                    * 1000.0;
            let least = TIMEOUT_MOTION_FACTOR * longest + TIMEOUT_LATENCY_MS;
            if s.move_timeout_ms < least {
                out.push(ConfigIssue::at(
                    "servo.move_timeout_ms",
                    format!(
                        "{} ms is too short for the longest move, {longest:.0} ms from \
                         travel_min_mm to travel_max_mm at {} mm/s and {} mm/s²: at least \
                         {least:.0} ms ({TIMEOUT_MOTION_FACTOR} x the move + \
                         {TIMEOUT_LATENCY_MS} ms for the bus and the drive's settling), or \
                         every move would fault",
                        s.move_timeout_ms, s.speed_mm_per_s, s.accel_mm_per_s2
                    ),
                ));
            }
        }
        let v = s.home_speed_mm_per_s;
        if v.is_finite()
            && v > 0.0
            && s.travel_max_mm.is_finite()
            && s.homing_timeout_ms.is_finite()
            && s.homing_timeout_ms > 0.0
        {
            let run = s.travel_max_mm / v * 1000.0;
            let least = TIMEOUT_MOTION_FACTOR * run + TIMEOUT_LATENCY_MS;
            if s.homing_timeout_ms < least {
                out.push(ConfigIssue::at(
                    "servo.homing_timeout_ms",
                    format!(
                        "{} ms is too short for a reference run from travel_max_mm ({} mm at \
                         {v} mm/s, {run:.0} ms): at least {least:.0} ms \
                         ({TIMEOUT_MOTION_FACTOR} x the run + {TIMEOUT_LATENCY_MS} ms), or a \
                         start from the top would fault",
                        s.homing_timeout_ms, s.travel_max_mm
                    ),
                ));
            }
        }
        let Some(table) = table else {
            return out;
        };
        let plannable =
            motion_ok && self.safety.max_open_ms.is_finite() && self.safety.max_open_ms > 0.0;
        for (i, r) in self.roster.iter().enumerate() {
            let Some(p) = self.profile(&r.profile) else {
                continue; // said by validate
            };
            let usable = plannable
                && r.ration_g.is_finite()
                && r.ration_g > 0.0
                && p.rate_g_per_s.is_none_or(|v| v.is_finite() && v > 0.0)
                && p.baffle_mm > 0.0;
            let curve = match crate::program::profile_curve(table, p, self.feed.slope_deg) {
                Ok(c) if usable && c.covers(p.baffle_mm) => c,
                _ => continue, // said by validate
            };
            if let Err(reason) = crate::program::plan_hold(self, &curve, p.baffle_mm, r.ration_g) {
                out.push(ConfigIssue::at(
                    &format!("animal[{i}].ration_g"),
                    format!(
                        "{} g for {:?} (profile {:?}: class {} at {} mm, {:.1} g/s; servo {} \
                         mm/s, {} mm/s²; max_open_ms {}): {reason}; the program would refuse it \
                         at every visit (checked on the rates as configured)",
                        r.ration_g,
                        r.name,
                        p.name,
                        p.pellet_class,
                        p.baffle_mm,
                        curve.rate_g_per_s(p.baffle_mm),
                        s.speed_mm_per_s,
                        s.accel_mm_per_s2,
                        self.safety.max_open_ms
                    ),
                ));
            }
        }
        out
    }

    /// The profile of a roster entry.
    pub fn profile(&self, name: &str) -> Option<&Profile> {
        self.profiles.iter().find(|p| p.name == name)
    }

    /// The roster entry of a tag.
    pub fn animal(&self, tag: u64) -> Option<&RosterEntry> {
        self.roster.iter().find(|r| r.tag == tag)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CFG: &str = r#"
[servo]
pulses_per_mm = 100.0
speed_mm_per_s = 200.0
accel_mm_per_s2 = 4000.0
travel_max_mm = 40.0
home_speed_mm_per_s = 10.0
jog_speed_mm_per_s = 10.0
move_timeout_ms = 1000.0
homing_timeout_ms = 10000.0
closed_tolerance_mm = 0.2

[acquisition]
tag_check = "seed_xor"
debounce_reads = 2
repeat_window_ms = 0.0
require_presence = true
tag_max_age_ms = 2000.0

[safety]
max_open_ms = 5000.0
comm_loss_ms = 200.0

[feed]
mode = "timed"
slope_deg = 63.0

[[profile]]
name = "Lamb"
pellet_class = "A"
baffle_mm = 28.0

[[animal]]
tag = 300
name = "lamb-300"
profile = "Lamb"
ration_g = 300.0
"#;

    /// The issues of the config with its one profile at `mm` against `table`.
    fn issues_at(mm: f64, class: &str, table: &rates::RateTable) -> Vec<ConfigIssue> {
        let mut cfg: ProgramConfig = toml::from_str(CFG).unwrap();
        cfg.profiles[0].baffle_mm = mm;
        cfg.profiles[0].pellet_class = class.into();
        cfg.validate(Some(table))
    }

    #[test]
    fn a_profile_outside_its_class_table_is_refused_with_the_range() {
        let paper = rates::RateTable::paper();
        // Class A is tabulated at 26, 28 and 30 mm: every opening in that range is fed.
        for mm in [26.0, 27.0, 28.0, 30.0] {
            assert!(issues_at(mm, "A", &paper).is_empty(), "{mm}");
        }
        // 38 mm is within the servo's travel but 8 mm above the table (the reviewer's
        // s-beyond38.toml), 25 mm below it.
        for mm in [38.0, 25.0] {
            let issues = issues_at(mm, "A", &paper);
            assert_eq!(issues.len(), 1, "{issues:?}");
            assert_eq!(issues[0].dotted(), "profile[0].baffle_mm");
            let m = &issues[0].message;
            assert!(
                m.contains("profile \"Lamb\"")
                    && m.contains(&format!("{mm} mm is outside"))
                    && m.contains("class A at 63 deg (26 to 30 mm)"),
                "{m}"
            );
        }
        // Class C clogs at 28 mm: said so, with the clogging height, not an `Option`.
        let issues = issues_at(28.0, "C", &paper);
        assert_eq!(issues.len(), 1, "{issues:?}");
        let m = &issues[0].message;
        assert!(
            m.contains("does not flow at 28 mm") && m.contains("clogged at 28 mm"),
            "{m}"
        );
        assert!(!m.contains("None") && !m.contains("Some"), "{m}");
        // A table whose rate falls with the opening (r-nonmono.toml: A 800, 625, 400 g/s at
        // 26, 28, 30 mm): 33 mm (62.5 g/s by the line continued) and 36 mm (no flow) are
        // outside the table, not "does not flow ... clogs at None".
        let falling = paper
            .to_toml_string()
            .replace("rate_g_per_s = 544.3", "rate_g_per_s = 800.0")
            .replace("rate_g_per_s = 785.1", "rate_g_per_s = 400.0");
        let falling = rates::RateTable::from_toml_str(&falling, "falling").unwrap();
        for mm in [33.0, 36.0] {
            let issues = issues_at(mm, "A", &falling);
            assert_eq!(issues.len(), 1, "{issues:?}");
            let m = &issues[0].message;
            assert!(m.contains("outside") && m.contains("26 to 30 mm"), "{m}");
        }
    }

    /// Infinite (or absurdly long) settling, flight and scale lag times are refused with
    /// their field: `settle_max_ms = inf` held the station in `settling` for good when the
    /// cell did not settle, and `in_flight_s = inf` made the preact infinite; both passed.
    #[test]
    fn infinite_feed_times_are_refused_with_their_field() {
        let paper = rates::RateTable::paper();
        let with = |edit: &dyn Fn(&mut ProgramConfig)| {
            let mut cfg: ProgramConfig = toml::from_str(CFG).unwrap();
            edit(&mut cfg);
            cfg.validate(Some(&paper))
                .iter()
                .map(ConfigIssue::dotted)
                .collect::<Vec<_>>()
        };
        assert!(with(&|_| {}).is_empty());
        for v in [f64::INFINITY, f64::NAN, 1e12] {
            assert_eq!(
                with(&|c| c.feed.settle_max_ms = v),
                ["feed.settle_max_ms"],
                "{v}"
            );
            assert_eq!(
                with(&|c| c.feed.gravimetric.in_flight_s = v),
                ["feed.gravimetric.in_flight_s"],
                "{v}"
            );
            assert_eq!(
                with(&|c| c.feed.gravimetric.scale_lag_s = v),
                ["feed.gravimetric.scale_lag_s"],
                "{v}"
            );
            assert_eq!(
                with(&|c| c.feed.gravimetric.max_hold_factor = v),
                ["feed.gravimetric.max_hold_factor"],
                "{v}"
            );
        }
    }

    /// The open-time watchdog, the repeat window and the learning step have upper bounds:
    /// 1e300 (a value in the wrong unit) was accepted for each and turned the watchdog off.
    /// The error names the field and the limit; the limit itself is accepted.
    #[test]
    fn watchdog_repeat_window_and_learning_step_are_bounded() {
        let check = |edit: &dyn Fn(&mut ProgramConfig)| {
            let mut cfg: ProgramConfig = toml::from_str(CFG).unwrap();
            edit(&mut cfg);
            cfg.validate(None)
        };
        assert!(check(&|c| c.safety.max_open_ms = MAX_OPEN_MAX_MS).is_empty());
        assert!(check(&|c| c.acquisition.repeat_window_ms = REPEAT_WINDOW_MAX_MS).is_empty());
        assert!(check(&|c| c.feed.learning.max_step_pct = MAX_STEP_MAX_PCT).is_empty());
        type Set = fn(&mut ProgramConfig, f64);
        let cases: [(&str, Set, f64, &str); 3] = [
            (
                "safety.max_open_ms",
                |c, v| c.safety.max_open_ms = v,
                MAX_OPEN_MAX_MS,
                "at most 60000 ms",
            ),
            (
                "acquisition.repeat_window_ms",
                |c, v| c.acquisition.repeat_window_ms = v,
                REPEAT_WINDOW_MAX_MS,
                "0..=86400000 ms",
            ),
            (
                "feed.learning.max_step_pct",
                |c, v| c.feed.learning.max_step_pct = v,
                MAX_STEP_MAX_PCT,
                "at most 100 %",
            ),
        ];
        for (field, set, limit, says) in cases {
            for v in [limit * 1.01, 1e300, f64::INFINITY, f64::NAN] {
                let issues = check(&|c| set(c, v));
                assert_eq!(issues.len(), 1, "{field} = {v}: {issues:?}");
                assert_eq!(issues[0].dotted(), field, "{v}");
                assert!(issues[0].message.contains(says), "{}", issues[0].message);
            }
        }
    }

    /// The outlier screen has an upper bound: from 100 % on no low feed is refused (1e6 was
    /// accepted and screened nothing). The limit itself is accepted.
    #[test]
    fn the_outlier_band_is_bounded() {
        let check = |v: f64| {
            let mut cfg: ProgramConfig = toml::from_str(CFG).unwrap();
            cfg.feed.learning.outlier_pct = v;
            cfg.validate(None)
        };
        assert!(check(OUTLIER_MAX_PCT).is_empty());
        for v in [
            OUTLIER_MAX_PCT * 1.01,
            100.0,
            1e6,
            f64::INFINITY,
            f64::NAN,
            0.0,
        ] {
            let issues = check(v);
            assert_eq!(issues.len(), 1, "{v}: {issues:?}");
            assert_eq!(issues[0].dotted(), "feed.learning.outlier_pct", "{v}");
            assert!(
                issues[0].message.contains("at most 50 %"),
                "{}",
                issues[0].message
            );
        }
    }

    /// A stuck-cell time that ends after the open-time watchdog never fires: refused, with
    /// the largest that works; one just below it is accepted. The grace before it (flight and
    /// lag) counts. Before, only a positive value was asked for (1e6 ms was accepted).
    #[test]
    fn the_stuck_cell_time_must_end_before_the_watchdog() {
        let check = |stuck_ms: f64, max_open_ms: f64| {
            let mut cfg: ProgramConfig = toml::from_str(CFG).unwrap();
            cfg.feed.gravimetric.stuck_ms = stuck_ms;
            cfg.feed.gravimetric.in_flight_s = 0.15;
            cfg.feed.gravimetric.scale_lag_s = 0.05;
            cfg.safety.max_open_ms = max_open_ms;
            cfg.validate(None)
        };
        // 200 ms of grace: at a 5 s watchdog the stuck time must be below 4800 ms.
        assert!(check(4799.0, 5000.0).is_empty());
        for (stuck, max_open) in [(4800.0, 5000.0), (1e6, 5000.0), (250.0, 400.0)] {
            let issues = check(stuck, max_open);
            assert_eq!(issues.len(), 1, "{stuck} {max_open}: {issues:?}");
            assert_eq!(issues[0].dotted(), "feed.gravimetric.stuck_ms");
            let m = &issues[0].message;
            let below = format!("below {} ms", max_open - 200.0);
            assert!(
                m.contains("safety.max_open_ms") && m.contains(&below),
                "{m}"
            );
        }
        for bad in [0.0, -1.0, f64::INFINITY, f64::NAN] {
            let issues = check(bad, 5000.0);
            assert_eq!(issues.len(), 1, "{bad}: {issues:?}");
            assert!(issues[0].message.contains("must be positive"), "{issues:?}");
        }
    }

    /// Two animals of one name are refused, naming both entries.
    #[test]
    fn a_duplicate_animal_name_is_refused_naming_both() {
        let mut cfg: ProgramConfig = toml::from_str(CFG).unwrap();
        let mut second = cfg.roster[0].clone();
        second.tag = 236;
        cfg.roster.push(second.clone());
        let issues = cfg.validate(None);
        assert_eq!(issues.len(), 1, "{issues:?}");
        assert_eq!(issues[0].dotted(), "animal[1].name");
        let m = &issues[0].message;
        assert!(
            m.contains("\"lamb-300\"") && m.contains("animal[0] (tag 300)") && m.contains("236"),
            "{m}"
        );
        cfg.roster[1].name = "ewe-236".into();
        assert!(cfg.validate(None).is_empty());
    }

    #[test]
    fn the_shipped_configurations_profiles_lie_inside_their_tables() {
        // config/station.toml reads config/rates-paper.toml, sim.toml and
        // bench-accuracy.toml the embedded paper table: every profile is at A 28, B 28 or
        // C 30 mm, inside A 26-30, B 26-30 and C 30-32.
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        for file in ["station.toml", "sim.toml", "bench-accuracy.toml"] {
            let doc: toml::Table =
                toml::from_str(&std::fs::read_to_string(root.join(file)).unwrap()).unwrap();
            let table = match doc["feed"].get("rates_file") {
                Some(f) => rates::RateTable::load(&root.join(f.as_str().unwrap())).unwrap(),
                None => rates::RateTable::paper(),
            };
            let slope = doc["feed"]["slope_deg"].as_float().unwrap();
            let profiles = doc["profile"].as_array().unwrap();
            assert!(!profiles.is_empty(), "{file}");
            for p in profiles {
                let p: Profile = p.clone().try_into().unwrap();
                let c = table.curve(&p.pellet_class, slope).unwrap();
                assert_eq!(opening_problem(&p, &c, slope), None, "{file}: {p:?}");
            }
        }
    }

    /// The opening is commanded above the closed position, so it is checked there:
    /// `travel_min_mm = 2`, `travel_max_mm = 29` and a 28 mm profile is refused at the
    /// profile's `baffle_mm` (the old check, `baffle_mm <= travel_max_mm`, passed it, and the
    /// move to 30 mm was clamped to 29: a 27 mm gap). A closed position above 0 is refused
    /// itself, too (see `a_closed_position_above_the_home_switch_is_refused`).
    #[test]
    fn an_opening_is_checked_above_the_closed_position() {
        let paper = rates::RateTable::paper();
        let with = |min: f64, max: f64| {
            let mut cfg: ProgramConfig = toml::from_str(CFG).unwrap();
            cfg.servo.travel_min_mm = min;
            cfg.servo.travel_max_mm = max;
            cfg.validate(Some(&paper))
        };
        let issues = with(2.0, 29.0);
        assert_eq!(
            issues.iter().map(ConfigIssue::dotted).collect::<Vec<_>>(),
            ["servo.travel_min_mm", "profile[0].baffle_mm"],
            "{issues:?}"
        );
        assert!(issues[1].message.contains("30 mm"), "{}", issues[1].message);
        let dotted = |i: Vec<ConfigIssue>| i.iter().map(ConfigIssue::dotted).collect::<Vec<_>>();
        assert_eq!(dotted(with(2.0, 30.0)), ["servo.travel_min_mm"]);
        assert!(with(0.0, 28.0).is_empty());
        assert_eq!(dotted(with(0.0, 27.0)), ["profile[0].baffle_mm"]);
    }

    /// `servo.travel_min_mm` above 0 passed the check (0 <= min < max), but the reference run
    /// ends at the home switch, 0 pulses, and the closed baffle is confirmed within the
    /// closed tolerance of `travel_min_mm` with the home switch made: such a station never
    /// finished homing. It is refused now, saying why.
    #[test]
    fn a_closed_position_above_the_home_switch_is_refused() {
        let mut cfg: ProgramConfig = toml::from_str(CFG).unwrap();
        cfg.servo.travel_min_mm = 2.0;
        let issues = cfg.validate(None);
        assert_eq!(issues.len(), 1, "{issues:?}");
        assert_eq!(issues[0].dotted(), "servo.travel_min_mm");
        assert!(
            issues[0].message.contains("must be 0 mm, the home switch"),
            "{}",
            issues[0].message
        );
        cfg.servo.travel_min_mm = 0.0;
        assert!(cfg.validate(None).is_empty());
    }

    /// The closed tolerance must be below half the smallest opening (the watchdog counts the
    /// baffle open only beyond it): 0.9 mm against a 1.6 mm opening is refused (the station
    /// file's tests check the upper bound and half a pulse).
    #[test]
    fn a_closed_tolerance_of_half_the_smallest_opening_is_refused() {
        let mut cfg: ProgramConfig = toml::from_str(CFG).unwrap();
        cfg.profiles[0].baffle_mm = 1.6;
        cfg.servo.closed_tolerance_mm = 0.9;
        let issues = cfg.validate(None);
        assert_eq!(issues.len(), 1, "{issues:?}");
        assert_eq!(issues[0].dotted(), "servo.closed_tolerance_mm");
        assert!(
            issues[0]
                .message
                .contains("not below half the smallest opening (1.6 mm, profile \"Lamb\")"),
            "{}",
            issues[0].message
        );
        cfg.servo.closed_tolerance_mm = 0.79;
        assert!(cfg.validate(None).is_empty());
    }

    /// The operation check runs the program's plan (`program::plan_hold`) for each roster
    /// entry on the configuration as written, in every mode: a naive feed's hold is the
    /// ration over the rate, and 3100 g at 604 g/s with the strokes exceeds 5 s.
    #[test]
    fn the_operation_check_plans_each_ration_with_the_program() {
        let paper = rates::RateTable::paper();
        let mut cfg: ProgramConfig = toml::from_str(CFG).unwrap();
        assert!(cfg.check_operation(Some(&paper)).is_empty());
        for mode in [
            DosingMode::Naive,
            DosingMode::Timed,
            DosingMode::Gravimetric,
        ] {
            cfg.feed.mode = mode;
            cfg.roster[0].ration_g = 3100.0;
            let issues = cfg.check_operation(Some(&paper));
            assert_eq!(issues.len(), 1, "{mode:?}: {issues:?}");
            assert_eq!(issues[0].dotted(), "animal[0].ration_g");
            assert!(
                issues[0].message.contains("maximum open time"),
                "{}",
                issues[0].message
            );
            // Without a table nothing is planned; the time-outs are still checked.
            assert!(cfg.check_operation(None).is_empty());
        }
    }

    /// A jog or homing speed above the feed speed (or above 250 mm/s) is refused at its
    /// field; 1000, the seed's ZRN in pulses/s, gets the pulses hint. The old check took any
    /// positive speed (review s54, 1).
    #[test]
    fn a_jog_or_homing_speed_above_the_feed_speed_is_refused() {
        let check = |edit: &dyn Fn(&mut ProgramConfig)| {
            let mut cfg: ProgramConfig = toml::from_str(CFG).unwrap();
            edit(&mut cfg);
            cfg.check_units(1.0)
        };
        assert!(check(&|_| {}).is_empty());
        // At the feed speed is accepted.
        assert!(check(&|c| c.servo.jog_speed_mm_per_s = 200.0).is_empty());
        type Set = fn(&mut ProgramConfig, f64);
        let cases: [(&str, Set); 2] = [
            ("servo.jog_speed_mm_per_s", |c, v| {
                c.servo.jog_speed_mm_per_s = v
            }),
            ("servo.home_speed_mm_per_s", |c, v| {
                c.servo.home_speed_mm_per_s = v
            }),
        ];
        for (field, set) in cases {
            let issues = check(&|c| set(c, 1000.0));
            assert_eq!(issues.len(), 1, "{field}: {issues:?}");
            assert_eq!(issues[0].dotted(), field);
            let m = &issues[0].message;
            assert!(
                m.contains("servo.speed_mm_per_s (200 mm/s)")
                    && m.contains("(a value in pulses/s? 1000 pulses/s is 10 mm/s"),
                "{m}"
            );
            // Above a slower feed speed but not above 100 mm/s: refused, with no pulses hint.
            let m = &check(&|c| {
                c.servo.speed_mm_per_s = 80.0;
                set(c, 90.0)
            })[0]
                .message;
            assert!(
                m.contains("above the feed speed") && !m.contains("pulses/s?"),
                "{m}"
            );
            // A fast feed speed does not lift the crawl's bound above 250 mm/s.
            let issues = check(&|c| {
                c.servo.speed_mm_per_s = 400.0;
                set(c, 300.0)
            });
            assert_eq!(issues.len(), 1, "{issues:?}");
            assert!(issues[0].message.contains("250 mm/s"), "{issues:?}");
        }
    }

    /// A feed speed or acceleration written in drive pulses is refused at its field with the
    /// pulses hint (review s57: 20 000 and 400 000, the shipped values at 100 pulses/mm, were
    /// accepted); a speed above what the travel lets a move reach, but within ten times
    /// it, is taken.
    #[test]
    fn a_feed_speed_or_acceleration_in_pulses_is_refused() {
        let check = |edit: &dyn Fn(&mut ProgramConfig)| {
            let mut cfg: ProgramConfig = toml::from_str(CFG).unwrap();
            edit(&mut cfg);
            cfg.check_units(1.0)
        };
        let issues = check(&|c| c.servo.speed_mm_per_s = 20_000.0);
        assert_eq!(issues.len(), 1, "{issues:?}");
        assert_eq!(issues[0].dotted(), "servo.speed_mm_per_s");
        let m = &issues[0].message;
        assert!(
            m.contains("peaks at")
                && m.contains("(a value in pulses/s? 20000 pulses/s is 200 mm/s at 100 pulses/mm)"),
            "{m}"
        );
        let issues = check(&|c| c.servo.accel_mm_per_s2 = 400_000.0);
        assert_eq!(issues.len(), 1, "{issues:?}");
        assert_eq!(issues[0].dotted(), "servo.accel_mm_per_s2");
        assert!(
            issues[0]
                .message
                .contains("(a value in pulses/s²? 400000 pulses/s² is 4000 mm/s² at 100"),
            "{issues:?}"
        );
        // Faster than the travel lets a move reach (about 390 mm/s), within ten times it.
        assert!(check(&|c| c.servo.speed_mm_per_s = 1000.0).is_empty());
        // Far above it but no plausible speed in pulses: refused without the hint.
        let issues = check(&|c| c.servo.speed_mm_per_s = 90_000.0);
        assert_eq!(issues.len(), 1, "{issues:?}");
        assert!(!issues[0].message.contains("pulses/s?"), "{issues:?}");
    }

    /// Times in ms written in seconds are refused, each at its field with "(seconds?": the
    /// stuck-cell time, the settling minimum and the link-loss time below ten scans (and
    /// 10 ms), the tag age below 50 ms, the repeat window between 0 (off) and 1 s. The old
    /// check took every positive value (review s54, 5).
    #[test]
    fn times_in_seconds_are_refused_with_a_hint() {
        let check = |edit: &dyn Fn(&mut ProgramConfig), scan: f64| {
            let mut cfg: ProgramConfig = toml::from_str(CFG).unwrap();
            edit(&mut cfg);
            cfg.check_units(scan)
        };
        type Set = fn(&mut ProgramConfig, f64);
        let cases: [(&str, Set, f64, f64); 5] = [
            (
                "feed.gravimetric.stuck_ms",
                |c, v| c.feed.gravimetric.stuck_ms = v,
                0.25,
                10.0,
            ),
            (
                "feed.settle_min_ms",
                |c, v| c.feed.settle_min_ms = v,
                0.3,
                10.0,
            ),
            (
                "safety.comm_loss_ms",
                |c, v| c.safety.comm_loss_ms = v,
                0.2,
                10.0,
            ),
            (
                "acquisition.tag_max_age_ms",
                |c, v| c.acquisition.tag_max_age_ms = v,
                2.0,
                50.0,
            ),
            (
                "acquisition.repeat_window_ms",
                |c, v| c.acquisition.repeat_window_ms = v,
                60.0,
                1000.0,
            ),
        ];
        for (field, set, slip, least) in cases {
            let issues = check(&|c| set(c, slip), 1.0);
            assert_eq!(issues.len(), 1, "{field}: {issues:?}");
            assert_eq!(issues[0].dotted(), field);
            assert!(issues[0].message.contains("(seconds?"), "{issues:?}");
            assert!(
                check(&|c| set(c, least), 1.0).is_empty(),
                "{field} = {least}"
            );
        }
        // The floor follows the scan: ten scans of 5 ms are 50 ms.
        let issues = check(&|c| c.safety.comm_loss_ms = 40.0, 5.0);
        assert_eq!(issues.len(), 1, "{issues:?}");
        assert!(issues[0].message.contains("at least 50 ms"), "{issues:?}");
        // A repeat window of 0 is off, and allowed.
        assert!(check(&|c| c.acquisition.repeat_window_ms = 0.0, 1.0).is_empty());
    }

    /// A watchdog shorter than the stuck-cell check's grace is said at safety.max_open_ms,
    /// the key to change: it was said only at feed.gravimetric.stuck_ms as "must be below
    /// -195 ms" (review s54, 11).
    #[test]
    fn an_unmeetable_stuck_time_names_the_watchdog() {
        let mut cfg: ProgramConfig = toml::from_str(CFG).unwrap();
        cfg.safety.max_open_ms = 5.0;
        let issues = cfg.validate(None);
        assert_eq!(issues.len(), 1, "{issues:?}");
        assert_eq!(issues[0].dotted(), "safety.max_open_ms");
        let m = &issues[0].message;
        assert!(
            m.contains("must be above 450 ms") && m.contains("(a value in seconds?"),
            "{m}"
        );
        assert!(!m.contains("below -"), "{m}");
    }

    /// A pellet class that differs from the table's only in case gets a hint: "c" read as
    /// "no flowing entry for class c" with no word that the table has "C".
    #[test]
    fn a_pellet_class_in_the_wrong_case_gets_a_hint() {
        let paper = rates::RateTable::paper();
        let mut cfg: ProgramConfig = toml::from_str(CFG).unwrap();
        cfg.profiles[0].pellet_class = "a".into();
        let issues = cfg.validate(Some(&paper));
        assert_eq!(issues.len(), 1, "{issues:?}");
        assert_eq!(issues[0].dotted(), "profile[0].pellet_class");
        assert!(
            issues[0]
                .message
                .contains("(classes are case-sensitive: \"A\"?)"),
            "{issues:?}"
        );
        cfg.profiles[0].pellet_class = "D".into();
        let issues = cfg.validate(Some(&paper));
        assert!(!issues[0].message.contains("case-sensitive"), "{issues:?}");
    }

    #[test]
    fn paths_parse_and_print() {
        let i = ConfigIssue::at("animal[2].profile", "x");
        assert_eq!(
            i.path,
            vec![
                PathSeg::Key("animal".into()),
                PathSeg::Index(2),
                PathSeg::Key("profile".into())
            ]
        );
        assert_eq!(i.dotted(), "animal[2].profile");
    }
}
