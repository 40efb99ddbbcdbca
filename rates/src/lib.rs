//! The feed-rate table: how fast each pellet class flows out of the hopper at each baffle
//! height, as written by `feedstation dem rates` (or transcribed from the paper) and read by
//! the PLC.
//!
//! The file is TOML:
//!
//! ```toml
//! [provenance]
//! source = "dem"            # "dem" (computed by the engine) or "paper" (transcribed)
//! command = "feedstation dem rates ..."
//! version = "0.1.0"
//! inputs_sha256 = "..."
//! seed = 1
//! case = "free text: case sizes, stiffness, time step"
//!
//! [[entry]]
//! class = "A"
//! slope_deg = 63.0
//! baffle_mm = 28.0
//! rate_g_per_s = 625.3
//! sd_g_per_s = 32.0
//! replicates = 3
//! clogged = false
//! ```
//!
//! [`RateCurve`] turns the entries of one class and slope into a rate-versus-opening function
//! that the controller integrates over the servo stroke: linear between table points, and
//! below the lowest flowing point a Beverloo-type `(h - h0)^1.5` fall to zero at a gap `h0`
//! fitted through the two lowest flowing points.
//!
//! Outside its points the curve is a model, not a measurement (see [`RateCurve::rate_g_per_s`]):
//! below the lowest flowing point it is the Beverloo fall, which the stroke integral needs
//! (the baffle passes every gap from closed to the opening); above the highest it continues
//! the line through the two highest points (with one point, the `1.5` power), and never below
//! zero. A feed's opening should lie inside the table: [`RateCurve::range_mm`] is the range a
//! configuration check or an analysis compares it with.
//!
//! A table is checked when read ([`RateTable::from_toml_str`]): a syntax or type error is one
//! line, `file:line:column: field: message`; every bad entry is reported (one line each),
//! naming the file, the line of the entry's `[[entry]]` header and its 1-based entry number.
//! Two entries of one class and slope whose openings round to the same micrometre are
//! duplicates: the curve keys its points by the micrometre, so the later one would silently
//! win. A clogged entry above a flowing opening of its class and slope is a contradiction the
//! curve cannot hold (it keeps only the openings above the highest clog), and is refused.

pub mod stroke;
pub mod toml_place;

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The paper's 63° table (config/rates-paper.toml), embedded: the default of the controller,
/// the plant and the validation baseline.
pub const PAPER_TOML: &str = include_str!("../../config/rates-paper.toml");

/// Errors reading or using a rate table.
///
/// The messages carry their cause's text, so none of them is also an error `source`: a
/// caller that prints the chain (`anyhow`'s `{:#}`) prints each message once.
#[derive(Debug, thiserror::Error)]
pub enum RateError {
    #[error("{path}: cannot read: {error}")]
    Io { path: String, error: std::io::Error },
    /// A syntax or type error: where (1-based line, column in characters), the field it is
    /// in (`entry[2].rate_g_per_s`, `entry[2]` 0-based as the station file's paths; empty
    /// when none) and the parser's message, on one line (toml's own text adds the location
    /// again and a source excerpt on further lines).
    #[error("{path}:{line}:{column}: {}{message}", field_prefix(.field))]
    Parse {
        path: String,
        line: usize,
        column: usize,
        field: String,
        message: String,
    },
    /// An entry with a value the table may not hold. `entry` is 1-based (the n-th
    /// `[[entry]]`); `origin` and `line` (1-based, the entry's header) are known when the
    /// table was read from text.
    #[error(
        "{}rate table entry {entry} (class {class}, baffle {baffle_mm} mm): {problem}",
        location(.origin, .line)
    )]
    BadEntry {
        origin: Option<String>,
        line: Option<usize>,
        entry: usize,
        class: String,
        baffle_mm: f64,
        problem: String,
    },
    /// Every bad entry of a table ([`RateError::BadEntry`] each), one line each.
    #[error("{}", lines(.0))]
    BadEntries(Vec<RateError>),
    #[error("rate table has no flowing entry for class {class} at slope {slope_deg} deg")]
    NoFlow { class: String, slope_deg: f64 },
    /// The class flows only below a clogged opening: the curve keeps only the openings above
    /// the highest clog (a table that was not validated, such as one built in code).
    #[error(
        "rate table has class {class} at slope {slope_deg} deg clogged at {clogged_mm} mm, above \
         all its flowing openings ({flowing}): a class that flows at an opening does not clog \
         at a larger one"
    )]
    ClogAboveFlow {
        class: String,
        slope_deg: f64,
        clogged_mm: f64,
        flowing: String,
    },
}

fn field_prefix(field: &str) -> String {
    if field.is_empty() {
        String::new()
    } else {
        format!("{field}: ")
    }
}

fn lines(errors: &[RateError]) -> String {
    errors
        .iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join("\n")
}

/// Openings as a list for a message: "26, 28 mm".
fn mm_list(openings: &[f64]) -> String {
    let v: Vec<String> = openings.iter().map(|h| h.to_string()).collect();
    format!("{} mm", v.join(", "))
}

/// The parse error of `text` as one line: its line and column (in characters), the field
/// at that place ([`toml_place::toml_location`]) and the parser's message without its
/// excerpt.
fn parse_error(text: &str, origin: &str, e: &toml::de::Error) -> RateError {
    let at = toml_place::toml_location(text, e.span().map_or(0, |s| s.start));
    RateError::Parse {
        path: origin.to_string(),
        line: at.line,
        column: at.column,
        field: at.field,
        message: e
            .message()
            .lines()
            .next()
            .unwrap_or("invalid TOML")
            .to_string(),
    }
}

fn location(origin: &Option<String>, line: &Option<usize>) -> String {
    match (origin, line) {
        (Some(o), Some(l)) => format!("{o}:{l}: "),
        (Some(o), None) => format!("{o}: "),
        (None, _) => String::new(),
    }
}

/// The curve's key of an opening: micrometres, so that its points sort by height (and two
/// openings with one key are one point).
fn height_key(baffle_mm: f64) -> i64 {
    (baffle_mm * 1000.0).round() as i64
}

/// Two slopes the curve takes as one (it selects entries within this of the asked slope).
const SLOPE_TOLERANCE_DEG: f64 = 1e-9;

/// The line (1-based) of each `[[entry]]` table's header, in order.
fn entry_lines(text: &str) -> Vec<usize> {
    #[derive(Deserialize)]
    struct Spans {
        #[serde(default)]
        entry: Vec<toml::Spanned<serde::de::IgnoredAny>>,
    }
    let Ok(spans) = toml::from_str::<Spans>(text) else {
        return Vec::new();
    };
    spans
        .entry
        .iter()
        .map(|s| {
            // The span is the table's; its header is the last `[[entry]]` line at or before
            // the span's start, however it is spelt (`[[ entry ]]`, `[["entry"]]`); an inline
            // `entry = [{ .. }]` has none: the span's own line.
            let mut start = s.span().start.min(text.len());
            while !text.is_char_boundary(start) {
                start -= 1;
            }
            let own = text[..start].matches('\n').count();
            let line_end = text[start..].find('\n').map_or(text.len(), |i| start + i);
            let lines: Vec<&str> = text[..line_end].lines().collect();
            lines
                .iter()
                .rposition(|l| is_entry_header(l))
                .unwrap_or(own)
                + 1
        })
        .collect()
}

/// Whether `line` is an `[[entry]]` header, in any of TOML's spellings of it.
fn is_entry_header(line: &str) -> bool {
    toml_place::header_name(line).is_some_and(|(name, array)| array && name == "entry")
}

/// Where a table came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// `"dem"` when computed by the engine, `"paper"` when transcribed from the seed.
    pub source: String,
    /// The command line that produced the file.
    #[serde(default)]
    pub command: String,
    /// Version of the producing program.
    #[serde(default)]
    pub version: String,
    /// Hash of every input that determines the result (cache key).
    #[serde(default)]
    pub inputs_sha256: String,
    /// Random seed of the first replicate.
    #[serde(default)]
    pub seed: u64,
    /// Free text: case sizes, stiffness and time-step choices.
    #[serde(default)]
    pub case: String,
}

/// One measured or simulated rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RateEntry {
    /// Pellet class name (`A`, `B`, `C`).
    pub class: String,
    /// Hopper floor slope, degrees from vertical (the paper's θ).
    pub slope_deg: f64,
    /// Baffle opening height.
    pub baffle_mm: f64,
    /// Mean steady discharge rate; 0 when clogged.
    pub rate_g_per_s: f64,
    /// Standard deviation over replicates.
    #[serde(default)]
    pub sd_g_per_s: f64,
    /// Number of replicates behind the mean.
    #[serde(default = "one")]
    pub replicates: u32,
    /// Flow stopped with mass left above the gate (arching).
    #[serde(default)]
    pub clogged: bool,
}

fn one() -> u32 {
    1
}

/// A whole rate table file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RateTable {
    pub provenance: Provenance,
    #[serde(default, rename = "entry")]
    pub entries: Vec<RateEntry>,
}

impl RateTable {
    /// Parses a table from TOML text; `origin` names the source in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, RateError> {
        let table: RateTable = toml::from_str(text).map_err(|e| parse_error(text, origin, &e))?;
        let located = |e: RateError| match e {
            RateError::BadEntry {
                entry,
                class,
                baffle_mm,
                problem,
                ..
            } => RateError::BadEntry {
                origin: Some(origin.to_string()),
                line: entry_lines(text).get(entry - 1).copied(),
                entry,
                class,
                baffle_mm,
                problem,
            },
            other => other,
        };
        table.validate().map_err(|e| match e {
            RateError::BadEntries(all) => {
                RateError::BadEntries(all.into_iter().map(located).collect())
            }
            other => located(other),
        })?;
        Ok(table)
    }

    /// The embedded paper table.
    pub fn paper() -> Self {
        Self::from_toml_str(PAPER_TOML, "embedded config/rates-paper.toml")
            .expect("the embedded paper table is valid (tested)")
    }

    /// Reads and validates a table file.
    pub fn load(path: &Path) -> Result<Self, RateError> {
        let text = std::fs::read_to_string(path).map_err(|error| RateError::Io {
            path: path.display().to_string(),
            error,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Serialises to TOML.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("rate table serialises")
    }

    /// Checks every entry for physically meaningful values: a class, a slope within 0..90°
    /// (from vertical), a positive opening, a finite rate and SD, at least one replicate, a
    /// rate of 0 exactly when clogged, no two entries the curve would take for one point
    /// (same class, slope within [`SLOPE_TOLERANCE_DEG`], opening in the same micrometre), and
    /// no clogged entry above a flowing opening of its class and slope. Every bad entry is
    /// reported ([`RateError::BadEntries`], each entry's first problem, numbered from 1):
    /// a table from the DEM or a transcription has its mistakes fixed in one pass.
    pub fn validate(&self) -> Result<(), RateError> {
        let bad: Vec<RateError> = self
            .entries
            .iter()
            .enumerate()
            .filter_map(|(index, e)| {
                self.entry_problem(index)
                    .map(|problem| RateError::BadEntry {
                        origin: None,
                        line: None,
                        entry: index + 1,
                        class: e.class.clone(),
                        baffle_mm: e.baffle_mm,
                        problem,
                    })
            })
            .collect();
        if bad.is_empty() {
            Ok(())
        } else {
            Err(RateError::BadEntries(bad))
        }
    }

    /// The first problem of entry `index` (0-based), if it has one.
    fn entry_problem(&self, index: usize) -> Option<String> {
        let e = &self.entries[index];
        if e.class.trim().is_empty() {
            return Some("empty class".into());
        }
        if !(e.slope_deg.is_finite() && e.slope_deg > 0.0 && e.slope_deg < 90.0) {
            return Some(format!(
                "slope_deg must be within 0..90 degrees from vertical, got {}",
                e.slope_deg
            ));
        }
        if !(e.baffle_mm.is_finite() && e.baffle_mm > 0.0) {
            return Some(format!("baffle_mm must be positive, got {}", e.baffle_mm));
        }
        if !(e.rate_g_per_s.is_finite() && e.rate_g_per_s >= 0.0) {
            return Some(format!(
                "rate_g_per_s must be finite and >= 0, got {}",
                e.rate_g_per_s
            ));
        }
        if !(e.sd_g_per_s.is_finite() && e.sd_g_per_s >= 0.0) {
            return Some(format!(
                "sd_g_per_s must be finite and >= 0, got {}",
                e.sd_g_per_s
            ));
        }
        if e.replicates == 0 {
            return Some("replicates must be at least 1".into());
        }
        if !e.clogged && e.rate_g_per_s == 0.0 {
            return Some("zero rate on an entry not marked clogged".into());
        }
        if e.clogged && e.rate_g_per_s != 0.0 {
            return Some(format!(
                "a clogged entry has rate_g_per_s = 0, got {} (mark it clogged = false, or give \
                 the rate 0)",
                e.rate_g_per_s
            ));
        }
        let same_curve = |o: &RateEntry| {
            o.class == e.class && (o.slope_deg - e.slope_deg).abs() < SLOPE_TOLERANCE_DEG
        };
        let dup = self.entries[..index]
            .iter()
            .position(|o| same_curve(o) && height_key(o.baffle_mm) == height_key(e.baffle_mm));
        if let Some(first) = dup {
            return Some(format!(
                "duplicate of entry {} (baffle {} mm): openings in the same micrometre are one \
                 point of the rate curve",
                first + 1,
                self.entries[first].baffle_mm
            ));
        }
        // The curve keeps only the openings above the highest clog: flowing points below one
        // were dropped, and a class flowing only below it read "no flowing entry", which the
        // table visibly has.
        if e.clogged {
            let mut below: Vec<f64> = self
                .entries
                .iter()
                .filter(|o| same_curve(o) && !o.clogged && o.baffle_mm < e.baffle_mm)
                .map(|o| o.baffle_mm)
                .collect();
            if !below.is_empty() {
                below.sort_by(f64::total_cmp);
                return Some(format!(
                    "clogged at {} mm, above flowing openings of class {} at {} deg ({}): a \
                     class that flows at an opening does not clog at a larger one (the curve \
                     would drop every flowing point below the clog); check the entry",
                    e.baffle_mm,
                    e.class,
                    e.slope_deg,
                    mm_list(&below)
                ));
            }
        }
        None
    }

    /// The classes present, sorted.
    pub fn classes(&self) -> Vec<String> {
        let mut v: Vec<String> = self.entries.iter().map(|e| e.class.clone()).collect();
        v.sort();
        v.dedup();
        v
    }

    /// The exact entry for a class, slope and baffle height, if tabulated.
    pub fn entry(&self, class: &str, slope_deg: f64, baffle_mm: f64) -> Option<&RateEntry> {
        self.entries.iter().find(|e| {
            e.class == class
                && (e.slope_deg - slope_deg).abs() < 1e-9
                && (e.baffle_mm - baffle_mm).abs() < 1e-9
        })
    }

    /// The rate-versus-opening curve of one class at one slope.
    pub fn curve(&self, class: &str, slope_deg: f64) -> Result<RateCurve, RateError> {
        let mut pts: BTreeMap<i64, (f64, f64, bool)> = BTreeMap::new();
        for e in self
            .entries
            .iter()
            .filter(|e| e.class == class && (e.slope_deg - slope_deg).abs() < SLOPE_TOLERANCE_DEG)
        {
            // Key in micrometres so the map sorts by height ([`validate`] refuses two
            // entries with one key).
            pts.insert(
                height_key(e.baffle_mm),
                (e.baffle_mm, e.rate_g_per_s, e.clogged),
            );
        }
        let clogged_below = pts
            .values()
            .filter(|p| p.2)
            .map(|p| p.0)
            .fold(f64::NEG_INFINITY, f64::max);
        let flowing: Vec<(f64, f64)> = pts
            .values()
            .filter(|p| !p.2 && p.0 > clogged_below)
            .map(|p| (p.0, p.1))
            .collect();
        RateCurve::new(flowing, clogged_below.is_finite().then_some(clogged_below)).ok_or_else(
            || {
                let below: Vec<f64> = pts
                    .values()
                    .filter(|p| !p.2 && p.1 > 0.0)
                    .map(|p| p.0)
                    .collect();
                if below.is_empty() {
                    RateError::NoFlow {
                        class: class.to_string(),
                        slope_deg,
                    }
                } else {
                    RateError::ClogAboveFlow {
                        class: class.to_string(),
                        slope_deg,
                        clogged_mm: clogged_below,
                        flowing: mm_list(&below),
                    }
                }
            },
        )
    }
}

/// Discharge rate as a function of baffle opening for one class.
#[derive(Debug, Clone, PartialEq)]
pub struct RateCurve {
    /// Flowing points, sorted by height: (baffle_mm, g/s).
    points: Vec<(f64, f64)>,
    /// Gap at which the Beverloo-type extrapolation reaches zero.
    zero_gap_mm: f64,
    /// Highest tabulated height at which the class clogs, if any.
    clogged_at_mm: Option<f64>,
}

impl RateCurve {
    /// Builds a curve from flowing points (height mm, rate g/s); `None` if there are none.
    pub fn new(mut points: Vec<(f64, f64)>, clogged_at_mm: Option<f64>) -> Option<Self> {
        points.retain(|p| p.1 > 0.0);
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (h1, w1) = *points.first()?;
        let zero_gap_mm = match points.get(1) {
            // Beverloo: W = c (h - h0)^1.5 through the two lowest points.
            Some(&(h2, w2)) if w2 > w1 => {
                let q = (w2 / w1).powf(2.0 / 3.0);
                ((q * h1 - h2) / (q - 1.0)).clamp(0.0, h1 * 0.95)
            }
            // One point, or a non-increasing pair: the gap closes at half the first height.
            _ => h1 * 0.5,
        };
        // Nothing flows at or below a tabulated clogging height, however close it lies to
        // the lowest flowing point (capped at 0.95 of that point, a table clogged at 28 and
        // flowing at 28.5 mm flowed at 28 mm at 314 g/s). A clogging height at or above the
        // lowest flowing point contradicts the points and keeps the cap.
        let zero_gap_mm = match clogged_at_mm {
            Some(c) if c < h1 => zero_gap_mm.max(c),
            Some(_) => zero_gap_mm.max(h1 * 0.95),
            None => zero_gap_mm,
        };
        Some(RateCurve {
            points,
            zero_gap_mm,
            clogged_at_mm,
        })
    }

    /// Builds a single-point curve with an explicit zero-flow gap.
    pub fn with_zero_gap(points: Vec<(f64, f64)>, zero_gap_mm: f64) -> Option<Self> {
        let mut c = Self::new(points, None)?;
        c.zero_gap_mm = zero_gap_mm.clamp(0.0, c.points[0].0 * 0.95);
        Some(c)
    }

    /// The gap below which nothing flows.
    pub fn zero_gap_mm(&self) -> f64 {
        self.zero_gap_mm
    }

    /// The highest tabulated clogging height, if any.
    pub fn clogged_at_mm(&self) -> Option<f64> {
        self.clogged_at_mm
    }

    /// Tabulated flowing points.
    pub fn points(&self) -> &[(f64, f64)] {
        &self.points
    }

    /// The openings the curve was measured over: its lowest and highest flowing points, mm.
    /// Outside them [`RateCurve::rate_g_per_s`] is an extrapolation.
    pub fn range_mm(&self) -> (f64, f64) {
        (self.points[0].0, self.points[self.points.len() - 1].0)
    }

    /// Whether `h_mm` lies within [`RateCurve::range_mm`] (to a micrometre's rounding).
    pub fn covers(&self, h_mm: f64) -> bool {
        let (lo, hi) = self.range_mm();
        h_mm >= lo - 5e-4 && h_mm <= hi + 5e-4
    }

    /// Rate in g/s at an opening of `h_mm`.
    ///
    /// - at or below the zero-flow gap: 0;
    /// - between the gap and the lowest flowing point: the Beverloo fall
    ///   `w1 · ((h − h0) / (h1 − h0))^1.5`;
    /// - between points: linear;
    /// - above the highest point: the line through the two highest points continued, not
    ///   below 0 (a table whose rate falls with the opening reaches 0 there); with a single
    ///   point the Beverloo `1.5` power. Neither is measured: configurations and analyses
    ///   keep feeds inside [`RateCurve::range_mm`].
    pub fn rate_g_per_s(&self, h_mm: f64) -> f64 {
        let (h1, w1) = self.points[0];
        if h_mm <= self.zero_gap_mm {
            return 0.0;
        }
        if h_mm < h1 {
            let x = (h_mm - self.zero_gap_mm) / (h1 - self.zero_gap_mm);
            return w1 * x.powf(1.5);
        }
        for w in self.points.windows(2) {
            let ((ha, wa), (hb, wb)) = (w[0], w[1]);
            if h_mm <= hb {
                return wa + (wb - wa) * (h_mm - ha) / (hb - ha);
            }
        }
        let n = self.points.len();
        if n == 1 {
            // Beverloo scaling above the single point.
            let x = (h_mm - self.zero_gap_mm) / (h1 - self.zero_gap_mm);
            return w1 * x.powf(1.5);
        }
        let ((ha, wa), (hb, wb)) = (self.points[n - 2], self.points[n - 1]);
        (wb + (wb - wa) * (h_mm - hb) / (hb - ha)).max(0.0)
    }

    /// The same curve scaled so that its rate at `h_mm` equals `rate_g_per_s`.
    pub fn scaled_to(&self, h_mm: f64, rate_g_per_s: f64) -> RateCurve {
        let here = self.rate_g_per_s(h_mm);
        let k = if here > 0.0 { rate_g_per_s / here } else { 1.0 };
        RateCurve {
            points: self.points.iter().map(|&(h, w)| (h, w * k)).collect(),
            zero_gap_mm: self.zero_gap_mm,
            clogged_at_mm: self.clogged_at_mm,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> RateTable {
        RateTable::from_toml_str(PAPER_TOML, "rates-paper.toml").unwrap()
    }

    #[test]
    fn paper_table_parses_and_round_trips() {
        let t = paper();
        assert_eq!(t.classes(), vec!["A", "B", "C"]);
        assert_eq!(t.entries.len(), 9);
        let again = RateTable::from_toml_str(&t.to_toml_string(), "again").unwrap();
        assert_eq!(again, t);
    }

    #[test]
    fn curve_hits_table_points_and_interpolates() {
        let c = paper().curve("A", 63.0).unwrap();
        assert!((c.rate_g_per_s(28.0) - 625.3).abs() < 1e-9);
        let mid = c.rate_g_per_s(27.0);
        assert!(mid > 544.3 && mid < 625.3);
        assert_eq!(c.rate_g_per_s(0.0), 0.0);
        // Monotone from zero to the top of the table.
        let mut last = 0.0;
        for i in 0..=400 {
            let r = c.rate_g_per_s(i as f64 * 0.1);
            assert!(r >= last - 1e-9, "not monotone at {} mm", i as f64 * 0.1);
            last = r;
        }
    }

    #[test]
    fn beverloo_extrapolation_passes_both_low_points() {
        let c = paper().curve("A", 63.0).unwrap();
        // The fitted h0 makes (h - h0)^1.5 through (26, 544.3) reproduce (28, 625.3).
        let h0 = c.zero_gap_mm();
        let pred = 544.3 * ((28.0 - h0) / (26.0 - h0)).powf(1.5);
        assert!((pred - 625.3).abs() < 1e-6, "{pred}");
    }

    #[test]
    fn clogged_class_does_not_flow_at_clogging_height() {
        let c = paper().curve("C", 63.0).unwrap();
        assert_eq!(c.clogged_at_mm(), Some(28.0));
        assert_eq!(c.rate_g_per_s(28.0), 0.0);
        assert!(c.rate_g_per_s(30.0) > 500.0);
    }

    /// A clogging height just below the lowest flowing point (clogged at 28, flowing at 28.5
    /// and 30 mm): nothing flows at 28 mm or below, and the rate rises monotonically to the
    /// first point. The zero-flow gap was capped at 0.95 × 28.5 = 27.075 mm, so the curve
    /// gave 314 g/s at 28 mm, where the table says it clogs.
    #[test]
    fn a_clogging_height_just_below_the_first_point_flows_nothing() {
        let c = RateCurve::new(vec![(28.5, 600.0), (30.0, 700.0)], Some(28.0)).unwrap();
        assert_eq!(c.rate_g_per_s(28.0), 0.0);
        assert_eq!(c.rate_g_per_s(27.5), 0.0);
        let mut last = 0.0;
        for i in 0..=50 {
            let h = 28.0 + i as f64 * 0.01;
            let r = c.rate_g_per_s(h);
            assert!(r >= last && r <= 600.0, "{h} mm: {r}");
            last = r;
        }
        assert_eq!(c.rate_g_per_s(28.5), 600.0);
    }

    #[test]
    fn bad_entries_are_rejected_with_their_index() {
        let text = r#"
[provenance]
source = "paper"
[[entry]]
class = "A"
slope_deg = 63.0
baffle_mm = 28.0
rate_g_per_s = 0.0
"#;
        let e = RateTable::from_toml_str(text, "x").unwrap_err().to_string();
        // Numbered from 1, located at the entry's header (line 4 of the text).
        assert!(
            e.starts_with("x:4: rate table entry 1 ") && e.contains("not marked clogged"),
            "{e}"
        );
        let unknown = "[provenance]\nsource = \"paper\"\nbogus = 1\n";
        let e = RateTable::from_toml_str(unknown, "f.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("f.toml") && e.contains("bogus"), "{e}");
    }

    /// The paper's table with `extra` appended, and the 1-based line of the appended text's
    /// first `[[entry]]` header.
    fn paper_plus(extra: &str) -> (String, usize) {
        let text = format!("{PAPER_TOML}\n{extra}");
        let at = text[PAPER_TOML.len()..].find("[[entry]]").unwrap() + PAPER_TOML.len();
        let line = text[..at].matches('\n').count() + 1;
        (text, line)
    }

    fn entry(class: &str, slope: &str, mm: &str, rate: &str, more: &str) -> String {
        format!(
            "[[entry]]\nclass = \"{class}\"\nslope_deg = {slope}\nbaffle_mm = {mm}\n\
             rate_g_per_s = {rate}\n{more}\n"
        )
    }

    #[test]
    fn bad_values_name_the_file_the_line_and_the_1_based_entry_once() {
        // The reviewer's probes (review-research/cfg/r-*.toml): the paper's nine entries and
        // a tenth that the table may not hold.
        let cases = [
            (
                entry("D", "63.0", "28", "nan", "clogged = false"),
                "rate_g_per_s must be finite",
            ),
            (
                entry("D", "nan", "28", "500", ""),
                "slope_deg must be within 0..90",
            ),
            (
                entry("D", "-63.0", "28", "500", ""),
                "slope_deg must be within 0..90",
            ),
            (
                entry("D", "63.0", "28", "500", "replicates = 0"),
                "replicates must be at least 1",
            ),
            (
                entry("D", "63.0", "28", "500", "clogged = true"),
                "a clogged entry has rate_g_per_s = 0",
            ),
            (
                entry("D", "63.0", "28", "-5", ""),
                "rate_g_per_s must be finite and >= 0",
            ),
            // 28.0000001 mm is the curve's point 28000 µm, as the paper's 28.0 is: the later
            // entry would silently replace the first.
            (
                entry("A", "63.0", "28.0000001", "900", ""),
                "duplicate of entry 2",
            ),
            (
                entry("A", "63.0", "28.0", "600", ""),
                "duplicate of entry 2",
            ),
        ];
        for (extra, want) in cases {
            let (text, line) = paper_plus(&extra);
            // And with the header spelt as TOML also allows (it was located at the previous
            // entry's `[[entry]]`, 9 lines up).
            for header in ["[[ entry ]]", "[[\"entry\"]]"] {
                let text = text.replacen(
                    "[[entry]]\nclass = \"D\"",
                    &format!("{header}\nclass = \"D\""),
                    1,
                );
                let text = if extra.contains("class = \"D\"") {
                    text
                } else {
                    let at = text.rfind("[[entry]]").unwrap();
                    format!("{}{header}{}", &text[..at], &text[at + "[[entry]]".len()..])
                };
                let msg = RateTable::from_toml_str(&text, "r.toml")
                    .unwrap_err()
                    .to_string();
                assert!(
                    msg.starts_with(&format!("r.toml:{line}: rate table entry 10 ")),
                    "{header}: {msg}"
                );
            }
            let e = RateTable::from_toml_str(&text, "r.toml").unwrap_err();
            let msg = e.to_string();
            assert!(
                msg.starts_with(&format!("r.toml:{line}: rate table entry 10 ")),
                "{msg}"
            );
            assert!(msg.contains(want), "{want}: {msg}");
            // The message is the whole error: no source to print it a second time.
            assert!(std::error::Error::source(&e).is_none(), "{msg}");
        }
        // A problem in the first entry points at its header, line 13 of the paper's file.
        let text = PAPER_TOML.replacen("slope_deg = 63.0", "slope_deg = nan", 1);
        let e = RateTable::from_toml_str(&text, "p.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("p.toml:13: rate table entry 1 (class A, baffle 26 mm): slope_deg"),
            "{e}"
        );
        // Openings a micrometre apart are two points.
        let (text, _) = paper_plus(&entry("A", "63.0", "28.001", "630", ""));
        assert_eq!(
            RateTable::from_toml_str(&text, "r")
                .unwrap()
                .curve("A", 63.0)
                .unwrap()
                .points()
                .len(),
            4
        );
    }

    /// The 1-based line and column (in characters) of the first `needle` in `text`, at
    /// `value`'s start within it.
    fn at(text: &str, needle: &str, value: &str) -> (usize, usize) {
        let off = text.find(needle).unwrap() + needle.find(value).unwrap();
        let line_start = text[..off].rfind('\n').map_or(0, |i| i + 1);
        (
            text[..off].matches('\n').count() + 1,
            text[line_start..off].chars().count() + 1,
        )
    }

    /// A type or syntax error is one line, `file:line:column: field: message` (the review's
    /// F6: toml's message repeated the location and added a source excerpt on four more
    /// lines, without the field).
    #[test]
    fn a_parse_error_is_one_line_with_its_place_and_field() {
        let bad = PAPER_TOML.replacen("rate_g_per_s = 625.3", "rate_g_per_s = \"625.3\"", 1);
        let e = RateTable::from_toml_str(&bad, "r.toml")
            .unwrap_err()
            .to_string();
        let (line, col) = at(&bad, "rate_g_per_s = \"625.3\"", "\"");
        assert_eq!(e.lines().count(), 1, "{e}");
        // 625.3 is class A at 28 mm, the second entry (0-based index 1).
        assert!(
            e.starts_with(&format!("r.toml:{line}:{col}: entry[1].rate_g_per_s: ")),
            "{e}"
        );
        assert!(e.contains("string") && !e.contains("-->"), "{e}");
        // A syntax error in [provenance], and a header spelt with spaces.
        let bad = PAPER_TOML.replacen("[provenance]", "[ provenance ]\nsource_x = = 1", 1);
        let e = RateTable::from_toml_str(&bad, "s.toml")
            .unwrap_err()
            .to_string();
        let (line, _) = at(&bad, "source_x", "source_x");
        assert_eq!(e.lines().count(), 1, "{e}");
        assert!(
            e.starts_with(&format!("s.toml:{line}:")) && e.contains(": provenance.source_x: "),
            "{e}"
        );
    }

    /// Every bad entry is reported, each on its line with its own location (the first alone
    /// was, so a table with three mistakes took three runs to fix).
    #[test]
    fn every_bad_entry_is_reported() {
        let (text, line) = paper_plus(&format!(
            "{}\n{}",
            entry("D", "63.0", "28", "-5", ""),
            entry("D", "nan", "30", "500", "")
        ));
        let e = RateTable::from_toml_str(&text, "r.toml")
            .unwrap_err()
            .to_string();
        let lines: Vec<&str> = e.lines().collect();
        assert_eq!(lines.len(), 2, "{e}");
        assert!(
            lines[0].starts_with(&format!(
                "r.toml:{line}: rate table entry 10 (class D, baffle 28 mm): rate_g_per_s"
            )),
            "{e}"
        );
        assert!(
            lines[1].starts_with(&format!(
                "r.toml:{}: rate table entry 11 (class D, baffle 30 mm): slope_deg",
                line + 7
            )),
            "{e}"
        );
    }

    /// A clogged entry above flowing openings of its class is refused at that entry, saying
    /// what contradicts it (it read "no flowing entry for class A", naming neither); a table
    /// built in code without the check gets the same explanation from `curve`.
    #[test]
    fn a_clog_above_flowing_openings_is_refused_at_its_entry() {
        let (text, line) = paper_plus(&entry("A", "63.0", "32.0", "0.0", "clogged = true"));
        let e = RateTable::from_toml_str(&text, "r.toml")
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            format!(
                "r.toml:{line}: rate table entry 10 (class A, baffle 32 mm): clogged at 32 mm, \
                 above flowing openings of class A at 63 deg (26, 28, 30 mm): a class that \
                 flows at an opening does not clog at a larger one (the curve would drop every \
                 flowing point below the clog); check the entry"
            )
        );
        // A clog between flowing points drops the lower ones: refused as well.
        let (text, _) = paper_plus(&entry("A", "63.0", "27.0", "0.0", "clogged = true"));
        let e = RateTable::from_toml_str(&text, "r.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("clogged at 27 mm, above flowing openings of class A at 63 deg (26 mm)"),
            "{e}"
        );
        // The paper's class C, clogged at 28 and flowing above, is fine (tested above).
        let mut t = paper();
        t.entries.push(RateEntry {
            class: "A".into(),
            slope_deg: 63.0,
            baffle_mm: 32.0,
            rate_g_per_s: 0.0,
            sd_g_per_s: 0.0,
            replicates: 1,
            clogged: true,
        });
        let e = t.curve("A", 63.0).unwrap_err().to_string();
        assert!(
            e.contains("clogged at 32 mm, above all its flowing openings (26, 28, 30 mm)"),
            "{e}"
        );
    }

    #[test]
    fn the_curve_is_linear_above_the_table_never_negative_and_reports_its_range() {
        let c = paper().curve("A", 63.0).unwrap();
        assert_eq!(c.range_mm(), (26.0, 30.0));
        assert!(c.covers(26.0) && c.covers(30.0) && !c.covers(30.01) && !c.covers(25.9));
        // Above 30 mm the 28-30 line continues: 785.1 + 79.9 / mm.
        assert!((c.rate_g_per_s(32.0) - (785.1 + 2.0 * 79.9)).abs() < 1e-9);
        // C: clogged at 28, flowing 30..32.
        assert_eq!(paper().curve("C", 63.0).unwrap().range_mm(), (30.0, 32.0));
        // A falling table (review-research/cfg/r-nonmono.toml: 800, 625, 400 g/s at 26, 28,
        // 30 mm) continues its fall above 30 mm and stops at 0.
        let falling =
            RateCurve::new(vec![(26.0, 800.0), (28.0, 625.0), (30.0, 400.0)], None).unwrap();
        assert!((falling.rate_g_per_s(33.0) - 62.5).abs() < 1e-9);
        assert_eq!(falling.rate_g_per_s(36.0), 0.0);
        assert_eq!(falling.rate_g_per_s(40.0), 0.0);
    }

    #[test]
    fn scaling_moves_level_not_shape() {
        let c = paper().curve("B", 63.0).unwrap();
        let s = c.scaled_to(28.0, 602.0);
        assert!((s.rate_g_per_s(28.0) - 602.0).abs() < 1e-9);
        let r = s.rate_g_per_s(30.0) / c.rate_g_per_s(30.0);
        assert!((r - 602.0 / 619.1).abs() < 1e-9);
    }
}
