//! The station program's configuration: servo mechanics, acquisition, safety, feed model,
//! animal profiles and the roster. Typed, with units in field names, unknown fields rejected,
//! and a semantic check that reports every problem with the path of its field.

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
    /// above it: `travel_min_mm + baffle_mm` must not exceed `travel_max_mm`.
    #[serde(default)]
    pub travel_min_mm: f64,
    /// Highest commandable position, mm (the baffle's mechanical travel is 0 to 40 mm).
    pub travel_max_mm: f64,
    /// Speed of the reference run (the seed's ZRN at 1000 pulses/s), mm/s.
    pub home_speed_mm_per_s: f64,
    /// Speed of manual jogging, mm/s.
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
    /// A repeat of the last fed tag within this window is ignored, ms.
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
    /// How long a device link may be down before it counts as lost, ms.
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
    /// `PRIOR_SCREEN_SD` × `prior_sd_pct` (`Learned::screen_rate`).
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
    /// stuck load cell: alarm and close, ms.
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
        let a = &self.acquisition;
        if a.debounce_reads == 0 {
            out.push(ConfigIssue::at(
                "acquisition.debounce_reads",
                "must be at least 1",
            ));
        }
        if !(a.repeat_window_ms.is_finite() && a.repeat_window_ms >= 0.0) {
            out.push(ConfigIssue::at(
                "acquisition.repeat_window_ms",
                "must be >= 0",
            ));
        }
        positive(&mut out, "acquisition.tag_max_age_ms", a.tag_max_age_ms);
        positive(&mut out, "safety.max_open_ms", self.safety.max_open_ms);
        positive(&mut out, "safety.comm_loss_ms", self.safety.comm_loss_ms);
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
        positive(&mut out, "feed.learning.prior_sd_pct", l.prior_sd_pct);
        positive(&mut out, "feed.learning.noise_sd_pct", l.noise_sd_pct);
        if !(l.drift_sd_pct.is_finite() && l.drift_sd_pct >= 0.0) {
            out.push(ConfigIssue::at(
                "feed.learning.drift_sd_pct",
                format!("must be >= 0, got {}", l.drift_sd_pct),
            ));
        }
        positive(&mut out, "feed.learning.max_step_pct", l.max_step_pct);
        positive(&mut out, "feed.learning.outlier_pct", l.outlier_pct);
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
        positive(&mut out, "feed.gravimetric.stuck_ms", g.stuck_ms);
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
                    Err(e) => out.push(ConfigIssue::at(
                        &format!("{base}.pellet_class"),
                        e.to_string(),
                    )),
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
    /// move to 30 mm was clamped to 29: a 27 mm gap).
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
            ["profile[0].baffle_mm"],
            "{issues:?}"
        );
        assert!(issues[0].message.contains("30 mm"), "{}", issues[0].message);
        assert!(with(2.0, 30.0).is_empty());
        assert!(with(0.0, 28.0).is_empty());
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
