//! The station configuration file: one TOML document with a section per part of the station,
//! parsed into typed sections, checked, and every problem reported with file, line, column
//! and field.
//!
//! `config/sim.toml` (the simulated default) is embedded in the binary so that
//! `feedstation run` works from any directory.

use plc::config::{
    AcquisitionConfig, ConfigIssue, FeedConfig, PathSeg, Profile, ProgramConfig, RosterEntry,
    SafetyConfig, ServoConfig,
};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};

/// The embedded simulated station.
pub const SIM_TOML: &str = include_str!("../config/sim.toml");

/// Where the station's devices are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IoKind {
    /// The simulated plant, connected directly to the image.
    Sim,
    /// Real devices (or `feedstation simulate`) over Modbus RTU/TCP, as `[bus]` describes.
    Bus,
}

/// Which ledger backend records the feeds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LedgerKind {
    /// Append-only JSON lines (`feeds.jsonl` in the state directory); fixed rations.
    Jsonl,
    /// The SQLite ledger of `[ledger]` with daily allowances.
    Sqlite,
}

/// The `[station]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StationSection {
    pub name: String,
    pub io: IoKind,
    /// Scan period, ms (1 ms is the design value).
    pub scan_period_ms: f64,
    /// Directory for the ledger and learned state; relative to the configuration file. The
    /// environment variable `FEEDSTATION_STATE_DIR` overrides it.
    pub state_dir: String,
    pub ledger: LedgerKind,
    /// How long a shutdown may take to close the baffle before the daemon gives up, ms.
    #[serde(default = "default_shutdown_ms")]
    pub shutdown_timeout_ms: f64,
}

/// The panel's address, `[hmi] listen` or `--hmi`: an IP address and a port, with a message
/// that says so (std's own says only "invalid socket address syntax" for `localhost:8080`
/// or a port above 65535).
pub fn parse_listen(text: &str) -> Result<std::net::SocketAddr, String> {
    if let Ok(a) = text.parse() {
        return Ok(a);
    }
    let examples = "e.g. 127.0.0.1:8080 (this machine only), 0.0.0.0:8080 (every IPv4 \
                    interface) or [::]:8080; port 0: any free port";
    if let Some((host, port)) = text.rsplit_once(':')
        && !port.is_empty()
        && port.bytes().all(|b| b.is_ascii_digit())
        && port.parse::<u16>().is_err()
    {
        let host_ok = host.parse::<std::net::IpAddr>().is_ok()
            || host
                .strip_prefix('[')
                .and_then(|h| h.strip_suffix(']'))
                .is_some_and(|h| h.parse::<std::net::Ipv6Addr>().is_ok());
        if host_ok {
            return Err(format!(
                "{text:?}: port {port} is out of range (0 to 65535)"
            ));
        }
    }
    Err(format!(
        "{text:?} is not an IP address and port: an IP:PORT is needed ({examples}); a host \
         name such as localhost is not looked up"
    ))
}

fn listen_addr<'de, D: serde::Deserializer<'de>>(d: D) -> Result<std::net::SocketAddr, D::Error> {
    let text = String::deserialize(d)?;
    parse_listen(&text).map_err(serde::de::Error::custom)
}

fn default_shutdown_ms() -> f64 {
    5000.0
}

/// The accepted `station.shutdown_timeout_ms` (see the check in [`parse`]).
pub const SHUTDOWN_TIMEOUT_MS: std::ops::RangeInclusive<f64> = 500.0..=30_000.0;

/// The `[hmi]` section: the touch panel's HTTP endpoint (hmi-api).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HmiSection {
    /// Address and port to serve the panel on, e.g. "0.0.0.0:8080" (port 0: any free port,
    /// printed at start). An IP address, not a host name ([`parse_listen`]).
    #[serde(deserialize_with = "listen_addr")]
    pub listen: std::net::SocketAddr,
    /// A file holding the access token that the panel's commands must carry (relative to
    /// the station file; at least 16 characters, surrounding whitespace ignored). Without
    /// it anyone who reaches the port can reset, pause and jog.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub token_file: Option<PathBuf>,
    /// Host names the panel's commands are also taken under, besides IP addresses,
    /// `localhost` and this machine's name (a DNS alias of the station, the name a proxy
    /// passes on); a command under any other `Host` is refused (DNS rebinding).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub hosts: Vec<String>,
}

/// The shortest access token accepted (a token is meant to be generated, e.g. with
/// `openssl rand -hex 16`, not typed).
pub const MIN_TOKEN_LEN: usize = 16;

/// The panel's access token from `hmi.token_file`.
fn read_token(path: &Path) -> Result<String, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let t = text.trim();
    if t.len() < MIN_TOKEN_LEN {
        return Err(format!(
            "{} holds a token of {} characters; at least {MIN_TOKEN_LEN} are needed",
            path.display(),
            t.len()
        ));
    }
    // Printable ASCII only: the panel sends it in an HTTP header, where a browser refuses
    // (or sends as Latin-1, not UTF-8) anything past ASCII, and the server reads the header
    // as ASCII; a token with a "ü" checked out and every command was then refused as having
    // no token.
    if let Some(c) = t.chars().find(|c| !c.is_ascii_graphic()) {
        return Err(format!(
            "{}: the token contains {c:?}; it must be one word of printable ASCII characters \
             (! to ~)",
            path.display()
        ));
    }
    Ok(t.to_string())
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StationConfig {
    pub station: StationSection,
    pub servo: ServoConfig,
    pub acquisition: AcquisitionConfig,
    pub safety: SafetyConfig,
    pub feed: FeedConfig,
    #[serde(rename = "profile")]
    pub profiles: Vec<Profile>,
    #[serde(rename = "animal")]
    pub roster: Vec<AnimalSection>,
    #[serde(default)]
    pub plant: plant::PlantConfig,
    /// The SQLite ledger, allowances and meal windows (with `station.ledger = "sqlite"`).
    #[serde(default)]
    pub ledger: Option<ledger::LedgerConfig>,
    /// The field bus (with `station.io = "bus"`; also read by `feedstation simulate`).
    #[serde(default)]
    pub bus: Option<fieldbus::BusConfig>,
    /// The touch panel (none: no HTTP endpoint; `feedstation run --hmi ADDR` adds one).
    #[serde(default)]
    pub hmi: Option<HmiSection>,
}

/// One `[[animal]]`: the program's roster entry and, for the SQLite ledger, the ledger's keys
/// of the animal. With `station.ledger = "sqlite"` and no `[[ledger.animal]]` the tables are
/// the ledger's roster seed as well ([`SEED_KEYS`] then required in each, [`roster_seed`]);
/// beside `[[ledger.animal]]`, or with the "jsonl" ledger, the ledger's keys are refused.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnimalSection {
    /// Ear tag number as the reader reports it.
    pub tag: u64,
    pub name: String,
    /// The feeding profile (a `[[profile]]` name).
    pub profile: String,
    /// Ration per feed, g as fed (the daily allowance can make a meal smaller or refuse it).
    pub ration_g: f64,
    /// The ledger's animal class.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub class: Option<ledger::AnimalClass>,
    /// Physiological stage: the row of the dry-matter table.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stage: Option<ledger::Stage>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub body_weight_kg: Option<f64>,
    /// Explicit daily allowance, g as fed; from the dry-matter table if absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub daily_allowance_g: Option<f64>,
}

impl AnimalSection {
    /// The program's roster entry.
    pub fn roster_entry(&self) -> RosterEntry {
        RosterEntry {
            tag: self.tag,
            name: self.name.clone(),
            profile: self.profile.clone(),
            ration_g: self.ration_g,
        }
    }

    /// The ledger's keys this table has, in the order of [`LEDGER_KEYS`].
    pub fn ledger_keys(&self) -> Vec<&'static str> {
        let has = [
            self.class.is_some(),
            self.stage.is_some(),
            self.body_weight_kg.is_some(),
            self.daily_allowance_g.is_some(),
        ];
        LEDGER_KEYS
            .iter()
            .zip(has)
            .filter_map(|(k, has)| has.then_some(*k))
            .collect()
    }

    /// The [`SEED_KEYS`] this table lacks.
    fn missing_seed_keys(&self) -> impl Iterator<Item = &'static str> {
        let has = self.ledger_keys();
        SEED_KEYS.iter().copied().filter(move |k| !has.contains(k))
    }

    /// The ledger's roster seed entry of this animal, if the table has every [`SEED_KEYS`].
    pub fn seed_entry(&self) -> Option<ledger::AnimalConfig> {
        Some(ledger::AnimalConfig {
            tag: self.tag,
            name: self.name.clone(),
            class: self.class?,
            stage: self.stage?,
            body_weight_kg: self.body_weight_kg?,
            profile: self.profile.clone(),
            daily_allowance_g: self.daily_allowance_g,
            ration_g: Some(self.ration_g),
        })
    }
}

/// The keys of the ledger's roster seed that an `[[animal]]` may carry (and the order
/// [`AnimalSection::ledger_keys`] names them in).
pub const LEDGER_KEYS: &[&str] = &["class", "stage", "body_weight_kg", "daily_allowance_g"];

impl StationConfig {
    /// The station has a load cell: `[bus.scale]` on a field bus (`station.io = "bus"`), the
    /// simulated plant's `load_cell` otherwise.
    pub fn load_cell(&self) -> bool {
        match self.station.io {
            IoKind::Sim => self.plant.load_cell,
            IoKind::Bus => self.bus.as_ref().is_some_and(|b| b.scale.is_some()),
        }
    }
}

/// One problem in a configuration file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    pub file: String,
    pub line: usize,
    pub column: usize,
    pub field: String,
    pub message: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}:{}: ", self.file, self.line, self.column)?;
        // A problem of the whole file (a missing top-level table) has no field to name: it
        // read `empty.toml:1:1: : missing field ...`.
        if !self.field.is_empty() {
            write!(f, "{}: ", self.field)?;
        }
        f.write_str(&self.message)
    }
}

/// A configuration that cannot be used, with every problem found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigError {
    pub problems: Vec<Problem>,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, p) in self.problems.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{p}")?;
        }
        Ok(())
    }
}

impl std::error::Error for ConfigError {}

/// A loaded, checked configuration with everything it refers to.
#[derive(Debug, Clone)]
pub struct Loaded {
    pub config: StationConfig,
    /// Where it came from ("<embedded sim.toml>" for the default).
    pub origin: String,
    /// The rate table the program uses.
    pub rates: rates::RateTable,
    /// The resolved state directory.
    pub state_dir: PathBuf,
    /// The panel's access token, read from `hmi.token_file`.
    pub hmi_token: Option<String>,
    /// What the file asks for that works, but not as its words promise (mode `learning`
    /// without a load cell): [`parse`] logs each as a warning (`check` prints it, `run` logs
    /// it at the start).
    pub warnings: Vec<Problem>,
    /// What is wrong with `[plant]` for a station that does not run the plant (`io =
    /// "bus"`): a pellet class the plant's rate table lacks. Refused by [`parse`] for `io =
    /// "sim"`; [`Loaded::check_plant`] refuses it where a bus station's plant is built
    /// (`feedstation simulate`).
    pub plant_problems: Vec<Problem>,
}

impl Loaded {
    /// The program's part of the configuration.
    pub fn program(&self) -> ProgramConfig {
        let c = &self.config;
        ProgramConfig {
            servo: c.servo.clone(),
            acquisition: c.acquisition.clone(),
            safety: c.safety.clone(),
            feed: c.feed.clone(),
            profiles: c.profiles.clone(),
            roster: c.roster.iter().map(AnimalSection::roster_entry).collect(),
            load_cell: c.load_cell(),
        }
    }

    /// Whether the simulated plant of this file can be built as configured: for `io =
    /// "bus"` its problems are not refused by [`parse`] (a real station does not run it),
    /// but a command that serves or runs the plant must refuse them, each problem located
    /// as `parse` does.
    pub fn check_plant(&self) -> Result<(), ConfigError> {
        if self.plant_problems.is_empty() {
            Ok(())
        } else {
            Err(ConfigError {
                problems: self.plant_problems.clone(),
            })
        }
    }

    /// The simulated plant of this file, for a command that runs or serves it: refused with
    /// [`Loaded::check_plant`]'s problems first.
    pub fn build_plant(&self) -> Result<plant::Plant, crate::Error> {
        self.check_plant()?;
        Ok(plant::Plant::new(&self.plant())?)
    }

    /// The plant's configuration, with the servo scaling taken from `[servo]` and the animals
    /// from the roster when `[plant]` lists none.
    pub fn plant(&self) -> plant::PlantConfig {
        let c = &self.config;
        let mut p = c.plant.clone();
        p.pulses_per_mm = c.servo.pulses_per_mm;
        if p.animals.is_empty() {
            p.animals = c
                .roster
                .iter()
                .filter_map(|r| {
                    let profile = c.profiles.iter().find(|p| p.name == r.profile)?;
                    Some(plant::Animal {
                        tag: r.tag,
                        pellet_class: profile.pellet_class.clone(),
                        bad_check: false,
                    })
                })
                .collect();
        }
        p
    }
}

/// Finds the byte span of a field in the document: the value if it exists, else the nearest
/// enclosing table or array element.
fn locate(doc: &toml_edit::Document<&str>, path: &[PathSeg]) -> usize {
    let mut item: &toml_edit::Item = doc.as_item();
    let mut best = 0;
    for seg in path {
        let next = match seg {
            PathSeg::Key(k) => {
                if let Some(t) = item.as_table_like()
                    && let Some(key) = t.get_key_value(k).map(|(key, _)| key)
                    && let Some(s) = key.span()
                {
                    best = s.start;
                }
                item.get(k.as_str())
            }
            PathSeg::Index(i) => item.get(*i),
        };
        match next {
            Some(n) => {
                if let Some(s) = n.span() {
                    best = s.start;
                } else if let Some(t) = n.as_table()
                    && let Some(s) = t.span()
                {
                    best = s.start;
                }
                item = n;
            }
            None => break,
        }
    }
    best
}

fn issues_to_problems(text: &str, origin: &str, issues: &[ConfigIssue]) -> Vec<Problem> {
    let doc = toml_edit::Document::parse(text).ok();
    issues
        .iter()
        .map(|i| {
            let (line, column) = doc
                .as_ref()
                .map(|d| fieldbus::config::toml_line_column(text, locate(d, &i.path)))
                .unwrap_or((1, 1));
            Problem {
                file: origin.to_string(),
                line,
                column,
                field: i.dotted(),
                message: i.message.clone(),
            }
        })
        .collect()
}

/// The roster tags the station's reader frame cannot deliver. The in-process plant (`io =
/// "sim"`) sends the seed's frame, whose three data words carry 48 bits; on a field bus it is
/// `bus.reader.profile`: the seed's frame again, or ISO 11784 FDX-B, whose 15-digit number is
/// a country code 1..=999 (tag / 10^12) and a national id below 2^38 and not 0 (tag %
/// 10^12). Such a tag read as another number (or a failed check), and the animal was never
/// fed.
fn tag_issues(config: &StationConfig) -> Vec<ConfigIssue> {
    use fieldbus::regmap::TagProfile;
    let profile = match (&config.station.io, &config.bus) {
        (IoKind::Sim, _) => TagProfile::SeedXor,
        (IoKind::Bus, Some(b)) => b.reader.profile,
        (IoKind::Bus, None) => return Vec::new(), // said: "bus" needs [bus]
    };
    let mut out = Vec::new();
    for (i, r) in config.roster.iter().enumerate() {
        let tag = r.tag;
        if tag == 0 {
            continue; // said by the program's check
        }
        let problem = match profile {
            TagProfile::SeedXor => {
                let (id, _) = plc::tag::decode_seed(&plc::tag::seed_words(tag));
                (id != tag).then(|| {
                    format!(
                        "{tag} does not fit the seed reader frame's 48 bits (at most {}): it \
                         would read as {id}",
                        (1u64 << 48) - 1
                    )
                })
            }
            TagProfile::FdxB => {
                const NATIONAL: u64 = 1_000_000_000_000;
                let (country, national) = (tag / NATIONAL, tag % NATIONAL);
                if !(1..=999).contains(&country) {
                    Some(format!(
                        "{tag} is not an FDX-B number (bus.reader.profile): its country code \
                         {country} (the first of 15 digits, tag / 10^12) must be within 1..=999"
                    ))
                } else if !(1..1u64 << 38).contains(&national) {
                    Some(format!(
                        "{tag} is not an FDX-B number (bus.reader.profile): its national id \
                         {national} (tag % 10^12) must be within 1..2^38 ({})",
                        1u64 << 38
                    ))
                } else {
                    None
                }
            }
        };
        if let Some(m) = problem {
            out.push(ConfigIssue::at(&format!("animal[{i}].tag"), m));
        }
    }
    out
}

/// The lowest `ledger.feed_dry_matter_pct` taken for a pellet: pelleted feed is dried to
/// about 88-92 % dry matter to keep (the shipped 92.7 %), and below 50 % a feed is wet
/// (silage range), not a pellet. 0.927, a fraction for the percentage, made every
/// allowance a hundred times too large.
pub const PELLET_DRY_MATTER_MIN_PCT: f64 = 50.0;
/// The smallest `ledger.min_meal_g` other than 0 (no minimum): no feeder doses below a
/// gram, so 0.15 is kilograms written for grams.
pub const MIN_MEAL_MIN_G: f64 = 1.0;
/// The longest `bus.line[].timeout_ms`. A device reads lost after
/// `bus.link.lost_after_failures` failed requests of `timeout_ms × (retries + 1)` each: at
/// the shipped 2 and 2, six time-outs, a minute at 10 s, with the e-stop's input module
/// unread all that time. Modbus devices answer within tens of ms (shipped: 50 ms), so a
/// longer time-out is a value in another unit (50000 for 50 ms in µs).
pub const LINE_TIMEOUT_MAX_MS: u64 = 10_000;
/// The longest `poll_period_ms` of a bus device: 5 s, the longest `safety.comm_loss_ms`. A
/// device polled more rarely is not watched: its inputs (the e-stop chain, the drive's
/// alarm) would be seconds old when the program acts on them.
pub const POLL_PERIOD_MAX_MS: u64 = 5_000;

/// The ledger's values in the wrong unit (the ledger's own check takes any percentage in
/// (0, 100] and any minimum meal from 0).
fn ledger_unit_issues(l: &ledger::LedgerConfig) -> Vec<ConfigIssue> {
    let mut out = Vec::new();
    let dm = l.feed_dry_matter_pct;
    if dm > 0.0 && dm < PELLET_DRY_MATTER_MIN_PCT {
        let hint = if dm <= 1.0 {
            format!(" (a fraction? write {})", dm * 100.0)
        } else {
            String::new()
        };
        out.push(ConfigIssue::at(
            "ledger.feed_dry_matter_pct",
            format!(
                "{dm} % is no pellet's dry matter (at least {PELLET_DRY_MATTER_MIN_PCT} %; pellets \
                 are about 88 to 92 %): the allowances as fed would be {:.0} times too large{hint}",
                92.7 / dm
            ),
        ));
    }
    let m = l.min_meal_g;
    if m > 0.0 && m < MIN_MEAL_MIN_G {
        out.push(ConfigIssue::at(
            "ledger.min_meal_g",
            format!(
                "{m} g is below a gram, less than any feed doses: 0 (no minimum) or at least \
                 {MIN_MEAL_MIN_G} g (kilograms? write {})",
                m * 1000.0
            ),
        ));
    }
    out
}

/// The bus's values in the wrong unit, and the tag age against the reader's poll period
/// (the fieldbus check takes time-outs up to a minute and any poll period).
fn bus_unit_issues(b: &fieldbus::config::BusConfig, a: &AcquisitionConfig) -> Vec<ConfigIssue> {
    let mut out = Vec::new();
    for (i, l) in b.lines.iter().enumerate() {
        if l.timeout_ms > LINE_TIMEOUT_MAX_MS && l.timeout_ms <= 60_000 {
            out.push(ConfigIssue::at(
                &format!("bus.line[{i}].timeout_ms"),
                format!(
                    "{} ms is more than {LINE_TIMEOUT_MAX_MS} ms: a device would read lost only \
                     after lost_after_failures x (retries + 1) such time-outs; Modbus devices \
                     answer within tens of ms (µs? the value is in ms)",
                    l.timeout_ms
                ),
            ));
        }
    }
    let mut polls = vec![
        ("bus.reader.poll_period_ms", b.reader.poll_period_ms),
        ("bus.servo.poll_period_ms", b.servo.poll_period_ms),
        ("bus.dio.poll_period_ms", b.dio.poll_period_ms),
    ];
    if let Some(s) = &b.scale {
        polls.push(("bus.scale.poll_period_ms", s.poll_period_ms));
    }
    for (field, v) in polls {
        if v > POLL_PERIOD_MAX_MS {
            out.push(ConfigIssue::at(
                field,
                format!(
                    "{v} ms is more than {POLL_PERIOD_MAX_MS} ms (the longest \
                     safety.comm_loss_ms): a device read this rarely is not watched (µs? the \
                     value is in ms)"
                ),
            ));
        }
    }
    // Reader frames come a poll period apart: a tag age below it restarts every debounce
    // and can take a frame for stale on arrival.
    let poll = b.reader.poll_period_ms as f64;
    if a.tag_max_age_ms >= plc::config::TAG_AGE_MIN_MS
        && a.tag_max_age_ms < poll
        && b.reader.poll_period_ms <= POLL_PERIOD_MAX_MS
    {
        let hint = if a.tag_max_age_ms * 1000.0 >= poll {
            " (seconds? the value is in ms)"
        } else {
            ""
        };
        out.push(ConfigIssue::at(
            "acquisition.tag_max_age_ms",
            format!(
                "{} ms is shorter than the reader's poll period (bus.reader.poll_period_ms, \
                 {poll} ms): consecutive frames would never count as fresh{hint}",
                a.tag_max_age_ms
            ),
        ));
    }
    out
}

/// The keys a station file must have, by table: `""` is the file itself, `[]` each table of
/// an array of tables. A table not listed, and a key not listed in a table that is, has a
/// default (`[plant]`, `[bus.link]` and `[bus.faults]` entirely). A bus line needs its
/// transport's keys as well ([`RTU_KEYS`], [`TCP_KEYS`]), and an `[[animal]]` that is the
/// ledger's roster seed the seed's ([`SEED_KEYS`]). The typed sections decide; a test
/// checks this list against them key by key.
const REQUIRED: &[(&str, &[&str])] = &[
    (
        "",
        &[
            "station",
            "servo",
            "acquisition",
            "safety",
            "feed",
            "profile",
            "animal",
        ],
    ),
    (
        "station",
        &["name", "io", "scan_period_ms", "state_dir", "ledger"],
    ),
    (
        "servo",
        &[
            "pulses_per_mm",
            "speed_mm_per_s",
            "accel_mm_per_s2",
            "travel_max_mm",
            "home_speed_mm_per_s",
            "jog_speed_mm_per_s",
            "move_timeout_ms",
            "homing_timeout_ms",
            "closed_tolerance_mm",
        ],
    ),
    (
        "acquisition",
        &[
            "tag_check",
            "debounce_reads",
            "repeat_window_ms",
            "require_presence",
            "tag_max_age_ms",
        ],
    ),
    ("safety", &["max_open_ms", "comm_loss_ms"]),
    ("feed", &["mode", "slope_deg"]),
    ("profile[]", &["name", "pellet_class", "baffle_mm"]),
    ("animal[]", &["tag", "name", "profile", "ration_g"]),
    ("hmi", &["listen"]),
    (
        "ledger",
        &["path", "time_zone", "day_reset_local", "min_meal_g"],
    ),
    (
        "ledger.meal[]",
        &["name", "start_local", "end_local", "share_pct"],
    ),
    (
        "ledger.animal[]",
        &["tag", "name", "class", "stage", "body_weight_kg", "profile"],
    ),
    ("bus", &["line", "reader", "servo", "dio"]),
    (
        "bus.line[]",
        &["name", "transport", "timeout_ms", "retries"],
    ),
    (
        "bus.reader",
        &[
            "line",
            "unit",
            "registers",
            "start",
            "count",
            "profile",
            "poll_period_ms",
        ],
    ),
    (
        "bus.servo",
        &[
            "line",
            "unit",
            "command_block",
            "enable_register",
            "feedback_block",
            "enable_from_output",
            "poll_period_ms",
        ],
    ),
    (
        "bus.dio",
        &[
            "line",
            "unit",
            "discrete_inputs_start",
            "discrete_input_count",
            "coils_start",
            "coil_count",
            "poll_period_ms",
            "coil_refresh_ms",
        ],
    ),
    ("bus.scale", &["line", "unit", "block", "poll_period_ms"]),
    ("bus.io_map", &["inputs", "outputs"]),
    // The simulation's own tables (a step of the script needs its action's keys too,
    // [`SCRIPT_ACTION_KEYS`]).
    ("plant.animals[]", &["tag", "pellet_class"]),
    ("plant.script[]", &["at_s", "action"]),
    ("bus.faults.reader.offline[]", OFFLINE_KEYS),
    ("bus.faults.servo.offline[]", OFFLINE_KEYS),
    ("bus.faults.dio.offline[]", OFFLINE_KEYS),
    ("bus.faults.scale.offline[]", OFFLINE_KEYS),
];
/// The keys of a simulated device's off-line period (`[[bus.faults.DEVICE.offline]]`).
const OFFLINE_KEYS: &[&str] = &["start_s", "duration_s"];
/// The keys a `[[plant.script]]` step needs besides `at_s` and `action`, by action (the
/// actions not listed have none; `plant::config::ScriptAction`).
const SCRIPT_ACTION_KEYS: &[(&str, &[&str])] = &[
    ("auto_mode", &["on"]),
    ("jog_up", &["on"]),
    ("jog_down", &["on"]),
    ("servo_alarm", &["code"]),
    ("reader_offline", &["for_s"]),
    ("jam_baffle", &["at_mm"]),
    ("add_to_trough", &["grams"]),
];
/// The keys a `transport = "rtu"` line needs besides the common ones.
const RTU_KEYS: &[&str] = &["path", "baud", "parity", "stop_bits"];
/// The keys a `transport = "tcp"` line needs besides the common ones.
const TCP_KEYS: &[&str] = &["address"];
/// The keys each `[[animal]]` needs besides the common ones when the tables are the ledger's
/// roster seed: `station.ledger = "sqlite"` and no `[[ledger.animal]]` ([`roster_seed`]).
/// Optional for the typed parse, which cannot see the other tables: [`roster_seed`] names
/// them on the typed file, [`missing_keys`] when the typed parse fails.
const SEED_KEYS: &[&str] = &["class", "stage", "body_weight_kg"];
/// What requires the [`SEED_KEYS`], in their missing key's message.
const SEED_KEYS_WHY: &str = " with station.ledger = \"sqlite\" and no [[ledger.animal]]";

/// The keys a `[[bus.line]]` table needs for its `transport` ([`RTU_KEYS`], [`TCP_KEYS`]).
fn transport_keys(line: &toml::Table) -> &'static [&'static str] {
    match line.get("transport").and_then(toml::Value::as_str) {
        Some("rtu") => RTU_KEYS,
        Some("tcp") => TCP_KEYS,
        _ => &[],
    }
}

/// The keys a `[[plant.script]]` step needs for its `action` ([`SCRIPT_ACTION_KEYS`]).
fn action_keys(step: &toml::Table) -> &'static [&'static str] {
    let action = step.get("action").and_then(toml::Value::as_str);
    SCRIPT_ACTION_KEYS
        .iter()
        .find(|(a, _)| Some(*a) == action)
        .map_or(&[], |(_, keys)| *keys)
}

/// The tables at a [`REQUIRED`] path in `root`, each with its dotted path.
fn tables_at<'a>(root: &'a toml::Table, section: &str) -> Vec<(String, &'a toml::Table)> {
    let mut at = vec![(String::new(), root)];
    if section.is_empty() {
        return at;
    }
    for seg in section.split('.') {
        let (name, array) = match seg.strip_suffix("[]") {
            Some(n) => (n, true),
            None => (seg, false),
        };
        let mut next = Vec::new();
        for (path, t) in at {
            let p = if path.is_empty() {
                name.to_string()
            } else {
                format!("{path}.{name}")
            };
            match (t.get(name), array) {
                (Some(toml::Value::Table(c)), false) => next.push((p, c)),
                (Some(toml::Value::Array(a)), true) => {
                    for (i, v) in a.iter().enumerate() {
                        if let toml::Value::Table(c) = v {
                            next.push((format!("{p}[{i}]"), c));
                        }
                    }
                }
                _ => {} // absent (said by its parent if required) or of another type
            }
        }
        at = next;
    }
    at
}

/// The problem of a required `key` missing in the table at `path` (of [`REQUIRED`]'s
/// `section`), `why` saying what requires it beyond the table (`""` for the table itself).
fn missing(section: &str, path: &str, key: &str, why: &str) -> ConfigIssue {
    // A table the file lacks is a problem of the whole file: no field to name.
    let within = match section.strip_suffix("[]") {
        _ if section.is_empty() => "the file".to_string(),
        Some(array) => format!("each [[{array}]]"),
        None => format!("[{section}]"),
    };
    let field = if path.is_empty() {
        String::new()
    } else {
        format!("{path}.{key}")
    };
    ConfigIssue::at(
        &field,
        format!("missing field `{key}` (required in {within}{why})"),
    )
}

/// Every required key the file lacks, each at its table: serde names only the first one
/// it meets, so a file written from scratch took one `check` round per missing key. A
/// section that a choice needs (`io = "bus"`: `[bus]`; `ledger = "sqlite"`: `[ledger]`) is
/// named too, and so are the [`SEED_KEYS`] of a roster that is the ledger's seed
/// ([`seed_keys_missing`]). Empty when the text is not TOML (the parser's error says that).
fn missing_keys(text: &str) -> Vec<ConfigIssue> {
    let Ok(root) = toml::from_str::<toml::Table>(text) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    let mut lacks = |section: &str, path: &str, table: &toml::Table, key: &str, why: &str| {
        if !table.contains_key(key) {
            out.push(missing(section, path, key, why));
        }
    };
    for (section, keys) in REQUIRED {
        for (path, table) in tables_at(&root, section) {
            for key in *keys {
                lacks(section, &path, table, key, "");
            }
            let (own, why): (&[&str], _) = match *section {
                "bus.line[]" => (transport_keys(table), " for its transport"),
                "plant.script[]" => (action_keys(table), " for its action"),
                _ => (&[], ""),
            };
            for key in own {
                lacks(section, &path, table, key, why);
            }
        }
    }
    if let Some(toml::Value::Table(st)) = root.get("station") {
        let is = |k: &str, v: &str| st.get(k).and_then(toml::Value::as_str) == Some(v);
        if is("io", "bus") {
            lacks("", "", &root, "bus", " with station.io = \"bus\"");
        }
        if is("ledger", "sqlite") {
            lacks("", "", &root, "ledger", " with station.ledger = \"sqlite\"");
        }
    }
    out.extend(seed_keys_missing(&root));
    out
}

/// The [`SEED_KEYS`] each `[[animal]]` lacks when the tables are the ledger's roster seed:
/// `station.ledger = "sqlite"` and no `[[ledger.animal]]` (the rule [`roster_seed`] follows
/// on the typed file). Called by [`missing_keys`] when the typed parse fails, so that these
/// are named with the parser's problems.
fn seed_keys_missing(root: &toml::Table) -> Vec<ConfigIssue> {
    let sqlite = root
        .get("station")
        .and_then(|s| s.get("ledger"))
        .and_then(toml::Value::as_str)
        == Some("sqlite");
    let ledger_roster = root
        .get("ledger")
        .and_then(|l| l.get("animal"))
        .and_then(toml::Value::as_array)
        .is_some_and(|a| !a.is_empty());
    if !sqlite || ledger_roster {
        return Vec::new();
    }
    let mut out = Vec::new();
    for (path, table) in tables_at(root, "animal[]") {
        for key in SEED_KEYS {
            if !table.contains_key(*key) {
                out.push(missing("animal[]", &path, key, SEED_KEYS_WHY));
            }
        }
    }
    out
}

/// The ledger's roster seed from the program's roster, and what is wrong with the ledger's
/// keys on `[[animal]]`. With `station.ledger = "sqlite"`, a `[ledger]` section and no
/// `[[ledger.animal]]`, the `[[animal]]` tables are the seed (entry `i` is `animal[i]`),
/// given to the ledger when each has the [`SEED_KEYS`] (else each missing one is the
/// problem, as [`seed_keys_missing`] names it on the raw file); then the ledger's checks of
/// the seed name `animal[i].KEY`. Beside
/// `[[ledger.animal]]` (the two-roster form, checked against `[[animal]]` by
/// [`ledger::LedgerConfig::roster_mismatches`]) or with the "jsonl" ledger, which reads none
/// of them, each of the ledger's keys on an `[[animal]]` is refused.
fn roster_seed(config: &mut StationConfig) -> Vec<ConfigIssue> {
    let sqlite = config.station.ledger == LedgerKind::Sqlite;
    let ledger_roster = config
        .ledger
        .as_ref()
        .is_some_and(|l| !l.animals.is_empty());
    if sqlite && !ledger_roster {
        let lacking: Vec<ConfigIssue> = config
            .roster
            .iter()
            .enumerate()
            .flat_map(|(i, a)| {
                let path = format!("animal[{i}]");
                a.missing_seed_keys()
                    .map(move |key| missing("animal[]", &path, key, SEED_KEYS_WHY))
            })
            .collect();
        if let Some(l) = config.ledger.as_mut()
            && let Some(seed) = config
                .roster
                .iter()
                .map(AnimalSection::seed_entry)
                .collect()
        {
            l.seed_from_program_roster(seed);
        }
        return lacking;
    }
    // The two-roster form: the ledger keeps the program's ration of each tag too.
    if let Some(l) = config.ledger.as_mut() {
        for a in &mut l.animals {
            a.ration_g = config
                .roster
                .iter()
                .find(|r| r.tag == a.tag)
                .map(|r| r.ration_g);
        }
    }
    let mut out = Vec::new();
    for (i, a) in config.roster.iter().enumerate() {
        for key in a.ledger_keys() {
            let message = if sqlite {
                format!(
                    "this file lists the ledger's roster as [[ledger.animal]] too: use one of \
                     the two, the ledger's keys ({}) on every [[animal]] and no \
                     [[ledger.animal]], or [[ledger.animal]] alone and none of these keys on \
                     [[animal]]",
                    LEDGER_KEYS.join(", ")
                )
            } else {
                "only the sqlite ledger (station.ledger = \"sqlite\") reads this key; this \
                 station's ledger is \"jsonl\" (fixed rations, no allowances): remove it"
                    .to_string()
            };
            out.push(ConfigIssue::at(&format!("animal[{i}].{key}"), message));
        }
    }
    out
}

/// The last key of a dotted field (`bus.line[0].path`: `path`).
fn last_key(field: &str) -> &str {
    field.rsplit('.').next().unwrap_or(field)
}

/// Parses and checks a configuration. `base` resolves relative paths (the file's directory).
pub fn parse(text: &str, origin: &str, base: Option<&Path>) -> Result<Loaded, ConfigError> {
    let mut config: StationConfig = match toml::from_str(text) {
        Ok(c) => c,
        Err(e) => {
            let at = e
                .span()
                .map(|s| fieldbus::config::toml_error_location(text, s.start));
            // toml's message repeats the location and a source excerpt; keep its first line.
            let message = e
                .message()
                .lines()
                .next()
                .unwrap_or("invalid TOML")
                .to_string();
            let (line, column, field) =
                at.map_or((1, 1, String::new()), |a| (a.line, a.column, a.field));
            // Every missing key at once, and the parser's own error when it is another one
            // (serde stops at the first problem of either kind).
            let mut problems = issues_to_problems(text, origin, &missing_keys(text));
            problems.sort_by_key(|p| (p.line, p.column));
            // The parser's own word for a key it names too is kept (a bus line's says which
            // keys its transport has).
            let same = problems.iter_mut().find(|p| {
                p.line == line
                    && message.starts_with(&format!("missing field `{}`", last_key(&p.field)))
            });
            let said = same.is_some();
            if let Some(p) = same
                && message.len() > p.message.find(" (").unwrap_or(p.message.len())
            {
                p.message = message.clone();
            }
            if !said {
                problems.push(Problem {
                    file: origin.to_string(),
                    line,
                    column,
                    field,
                    message,
                });
            }
            return Err(ConfigError { problems });
        }
    };
    // The roster seed, with its keys the typed parse takes as optional (whether they are
    // required depends on other tables).
    let mut issues = roster_seed(&mut config);
    let rates = match &config.feed.rates_file {
        Some(f) => {
            let path = base.map(|b| b.join(f)).unwrap_or_else(|| PathBuf::from(f));
            rates::RateTable::load(&path)
        }
        None => Ok(rates::RateTable::paper()),
    };
    let rates = match rates {
        Ok(t) => Some(t),
        // Every bad entry is a problem of its own (one line each).
        Err(rates::RateError::BadEntries(all)) => {
            for e in all {
                issues.push(ConfigIssue::at("feed.rates_file", e.to_string()));
            }
            None
        }
        Err(e) => {
            issues.push(ConfigIssue::at("feed.rates_file", e.to_string()));
            None
        }
    };
    let s = &config.station;
    if !(s.scan_period_ms >= 0.1 && s.scan_period_ms <= 100.0) {
        issues.push(ConfigIssue::at(
            "station.scan_period_ms",
            format!("must be within 0.1..=100 ms, got {}", s.scan_period_ms),
        ));
    }
    // The orderly stop waits this long for the program to close the baffle. Below half a
    // second not even a close from full travel with its confirmation fits (0 would leave
    // the baffle where it is); 30 s is many closes from full travel, and the whole stop
    // (this, the panel's second, the bus masters' final writes and the ledger writer's
    // last retries) must end inside the service's TimeoutStopSec, or systemd kills the
    // process before the drive is disabled (config/feedstation.service, 60 s; up to 600 s
    // was accepted against its 15 s). NaN, infinities and negatives are refused
    // (`Duration` cannot hold them).
    if !(SHUTDOWN_TIMEOUT_MS.contains(&s.shutdown_timeout_ms)) {
        issues.push(ConfigIssue::at(
            "station.shutdown_timeout_ms",
            format!(
                "must be within {}..={} ms, got {}",
                SHUTDOWN_TIMEOUT_MS.start(),
                SHUTDOWN_TIMEOUT_MS.end(),
                s.shutdown_timeout_ms
            ),
        ));
    }
    if s.state_dir.trim().is_empty() {
        issues.push(ConfigIssue::at("station.state_dir", "must not be empty"));
    }
    // A host name as a `Host` header carries it: no scheme, port, path or spaces.
    for (i, h) in config.hmi.iter().flat_map(|h| h.hosts.iter()).enumerate() {
        let name = h.trim().trim_end_matches('.');
        let plain = !name.is_empty()
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '.');
        if !plain {
            issues.push(ConfigIssue::at(
                &format!("hmi.hosts[{i}]"),
                format!(
                    "{h:?} is not a host name (letters, digits, '-' and '.', without a scheme \
                     or port: e.g. \"station-3.farm.lan\")"
                ),
            ));
        }
    }
    let hmi_token = match config.hmi.as_ref().and_then(|h| h.token_file.as_ref()) {
        Some(f) => {
            let path = base.map(|b| b.join(f)).unwrap_or_else(|| f.clone());
            match read_token(&path) {
                Ok(t) => Some(t),
                Err(e) => {
                    issues.push(ConfigIssue::at("hmi.token_file", e));
                    None
                }
            }
        }
        None => None,
    };
    let draft = Loaded {
        config: config.clone(),
        origin: origin.to_string(),
        rates: rates.clone().unwrap_or_default(),
        state_dir: PathBuf::new(),
        hmi_token: None,
        warnings: Vec::new(),
        plant_problems: Vec::new(),
    };
    let program = draft.program();
    issues.extend(program.validate(rates.as_ref()));
    // Time-outs shorter than the motions and rations the program's own plan refuses: the
    // station would start and fault or refuse every feed.
    issues.extend(program.check_operation(rates.as_ref()));
    // Values in the wrong unit: a jog that is no crawl, times in seconds for ms (against a
    // scan period that is itself accepted; a refused one is said above).
    let scan = config.station.scan_period_ms;
    let scan = if (0.1..=100.0).contains(&scan) {
        scan
    } else {
        0.0
    };
    issues.extend(program.check_units(scan));
    issues.extend(tag_issues(&config));
    // The modes that read the load cell, on a station without one. Gravimetric closes on the
    // cell: without it every feed closed on its plan, as in mode "timed", and the run said
    // nothing. Learning still plans on what it has learned (state_dir/learned.json; the
    // table's rates before anything is), so it works, but learns nothing: a warning.
    let mut warnings = Vec::new();
    if !config.load_cell() {
        let (none, add) = match config.station.io {
            IoKind::Bus => (
                "no [bus.scale] section",
                "configure the load cell in [bus.scale]",
            ),
            IoKind::Sim => ("plant.load_cell = false", "set plant.load_cell = true"),
        };
        match config.feed.mode {
            plc::config::DosingMode::Gravimetric => issues.push(ConfigIssue::at(
                "feed.mode",
                format!(
                    "\"gravimetric\" closes the baffle on the load cell, but this station has \
                     none ({none}): every feed would close on its plan unmeasured; {add}, or use \
                     mode \"timed\" (or \"learning\", which needs the load cell to learn)"
                ),
            )),
            plc::config::DosingMode::Learning => warnings.push(ConfigIssue::at(
                "feed.mode",
                format!(
                    "\"learning\" learns the rates from the load cell, but this station has none \
                     ({none}): nothing will be learned, feeds are planned on the rates learned \
                     so far (the table's before any); {add}, or use mode \"timed\""
                ),
            )),
            _ => {}
        }
    }
    // The plant's and the ledger's messages start with their dotted field.
    let located = |p: &str, section: &str| {
        let (field, msg) = p.split_once(": ").unwrap_or((section, p));
        ConfigIssue::at(field, msg)
    };
    for p in config.plant.validate() {
        issues.push(located(&p, "plant"));
    }
    // The plant's own rate table, read here as `feed.rates_file` is (a relative path is next
    // to the station file) and kept for `Plant::new`: a missing file or a slope it has no
    // rows for is a problem of this file, not an error when `run`, `simulate` or `bench`
    // builds the plant.
    config.plant.base_dir = base.map(Path::to_path_buf);
    let mut plant_issues = Vec::new();
    if let Err(p) = config.plant.load_rates() {
        // One problem per line (a table with several bad entries).
        for p in p.lines() {
            issues.push(located(p, "plant"));
        }
    } else if let Ok(table) = config.plant.rate_table() {
        // The simulated hopper flows at the rate of the class its animal eats: a class its
        // table lacks flowed silently at another class's rate (the first class's). Where the
        // plant is not used (io = "bus") the station's own rate table decides its classes
        // (checked with the profiles): these are kept for `feedstation simulate`
        // (`Loaded::check_plant`), not refused for a plant a real station does not run.
        let classes = table.classes();
        let table_name = config
            .plant
            .rates_file
            .as_ref()
            .map_or("the paper's table".into(), |f| {
                format!("plant.rates_file {f}")
            });
        for (i, p) in config.profiles.iter().enumerate() {
            if !classes.contains(&p.pellet_class) {
                plant_issues.push(ConfigIssue::at(
                    &format!("profile[{i}].pellet_class"),
                    format!(
                        "class {} (profile {:?}) is not in the plant's rate table ({table_name}; \
                         it has {})",
                        p.pellet_class,
                        p.name,
                        classes.join(", ")
                    ),
                ));
            }
        }
        for (i, a) in config.plant.animals.iter().enumerate() {
            if !classes.contains(&a.pellet_class) {
                plant_issues.push(ConfigIssue::at(
                    &format!("plant.animals[{i}].pellet_class"),
                    format!(
                        "class {} (tag {}) is not in the plant's rate table ({table_name}; it \
                         has {}): the simulated hopper would flow at class {}'s rate",
                        a.pellet_class,
                        a.tag,
                        classes.join(", "),
                        classes.first().map_or("?", String::as_str)
                    ),
                ));
            }
        }
        // A rate scale for a class the table lacks scales nothing: a typo ("b" for "B").
        for class in config.plant.rate_scale.keys() {
            if !classes.contains(class) {
                issues.push(ConfigIssue::at(
                    &format!("plant.rate_scale.{class}"),
                    format!(
                        "class {class} is not in the plant's rate table (it has {}): this scale \
                         would change nothing",
                        classes.join(", ")
                    ),
                ));
            }
        }
    }
    match (&config.station.ledger, &config.ledger) {
        (LedgerKind::Sqlite, None) => issues.push(ConfigIssue::at(
            "station.ledger",
            "\"sqlite\" needs a [ledger] section",
        )),
        (kind, Some(l)) => {
            for p in l.validate() {
                issues.push(located(&p, "ledger"));
            }
            issues.extend(ledger_unit_issues(l));
            // Two rosters must agree. Without `[[ledger.animal]]` there is one: the program's
            // is the seed ([`roster_seed`]), or its missing keys are said, or with "jsonl"
            // nothing reads a seed. A seed taken from the program's roster agrees with it by
            // construction, and is not compared: with a tag written twice, the comparison
            // found the first animal of that tag for the second's seed entry and named a
            // `ledger.animal` table the file does not have (review s57), beside the
            // duplicate the program's check names.
            if !l.animals.is_empty() && l.seed_source() == ledger::SeedSource::LedgerAnimal {
                let program = config
                    .roster
                    .iter()
                    .map(|r| (r.tag, r.name.as_str(), r.profile.as_str()));
                for p in l.roster_mismatches(program) {
                    issues.push(located(&p, "ledger"));
                }
            }
            // The allowance policy refuses a roster ration below the minimum meal at every
            // visit (ledger::rules::decide_meal); the "jsonl" ledger feeds fixed rations and
            // has no minimum. A ration that is not positive is the program's problem above.
            if *kind == LedgerKind::Sqlite {
                // An allowance (or a window's share of it) below the minimum likewise.
                for p in l.allowance_problems() {
                    issues.push(located(&p, "ledger"));
                }
                for (i, r) in config.roster.iter().enumerate() {
                    if r.ration_g > 0.0 && r.ration_g < l.min_meal_g {
                        issues.push(ConfigIssue::at(
                            &format!("animal[{i}].ration_g"),
                            format!(
                                "{} g is below ledger.min_meal_g ({} g): the animal would be \
                                 refused at every visit",
                                r.ration_g, l.min_meal_g
                            ),
                        ));
                    }
                }
            }
        }
        (LedgerKind::Jsonl, None) => {}
    }
    match (&config.station.io, &config.bus) {
        (IoKind::Bus, None) => issues.push(ConfigIssue::at(
            "station.io",
            "\"bus\" needs a [bus] section",
        )),
        (_, Some(b)) => {
            for p in b.validate() {
                issues.push(ConfigIssue::at(&format!("bus.{}", p.field), p.message));
            }
            issues.extend(bus_unit_issues(b, &config.acquisition));
            // Without the reader's read counter a new read is a change of its words, so a
            // tag the reader holds is one read however long it stays: a debounce of more
            // than one read never completes and nothing is ever fed (the example station
            // fed 0 times in 30 s over the bus; with the counter, 3).
            if b.reader.seq_register.is_none() && config.acquisition.debounce_reads > 1 {
                issues.push(ConfigIssue::at(
                    "acquisition.debounce_reads",
                    format!(
                        "{} reads need the reader's read counter (bus.reader.seq_register): \
                         without it a tag the reader holds counts as one read; set \
                         debounce_reads = 1 or configure the counter",
                        config.acquisition.debounce_reads
                    ),
                ));
            }
            // The entrance sensor may be left unwired only where tags are taken without it.
            if config.acquisition.require_presence
                && b.io_map
                    .unwired
                    .contains(&plc::image::DigitalInput::AnimalAtEntrance)
            {
                issues.push(ConfigIssue::at(
                    "bus.io_map.unwired",
                    "animal_at_entrance is unwired but acquisition.require_presence = true: \
                     no tag would ever be accepted; wire the sensor or set require_presence = \
                     false",
                ));
            }
            // "plain" trusts any non-zero id: right for a reader that checks its frames
            // itself, but with the seed's XOR profile it would throw that check away.
            if config.acquisition.tag_check == plc::config::TagCheck::Plain
                && b.reader.profile == fieldbus::regmap::TagProfile::SeedXor
            {
                issues.push(ConfigIssue::at(
                    "acquisition.tag_check",
                    "\"plain\" ignores the check word of the reader's \"seed_xor\" frames \
                     (bus.reader.profile); use \"seed_xor\"",
                ));
            }
        }
        (IoKind::Sim, None) => {}
    }
    let plant_problems = match config.station.io {
        IoKind::Sim => {
            issues.append(&mut plant_issues);
            Vec::new()
        }
        IoKind::Bus => issues_to_problems(text, origin, &plant_issues),
    };
    if !issues.is_empty() {
        return Err(ConfigError {
            problems: issues_to_problems(text, origin, &issues),
        });
    }
    // An empty value (`Environment=FEEDSTATION_STATE_DIR=`) is unset, not the path "" (the
    // ledger and the locks in the working directory).
    let from_file = {
        let d = PathBuf::from(&config.station.state_dir);
        match base {
            Some(b) if d.is_relative() => b.join(d),
            None if d.is_relative() => std::env::temp_dir().join(d),
            _ => d,
        }
    };
    let state_dir = match std::env::var_os("FEEDSTATION_STATE_DIR").filter(|d| !d.is_empty()) {
        Some(d) => {
            let d = PathBuf::from(d);
            // A station file's own directory set aside is said, where its line is: a
            // technician who tried the simulation with the variable set and then reported
            // on (or corrected) the installed station's ledger got the other one, unsaid.
            // The embedded default (no file) is what the variable is documented for.
            if base.is_some() && d != from_file {
                warnings.push(ConfigIssue::at(
                    "station.state_dir",
                    format!(
                        "set aside: the environment's FEEDSTATION_STATE_DIR={} is the state \
                         directory (ledger, learned state, locks), not {}; unset it to use \
                         this file's",
                        d.display(),
                        from_file.display()
                    ),
                ));
            }
            d
        }
        None => from_file,
    };
    let warnings = issues_to_problems(text, origin, &warnings);
    for w in &warnings {
        tracing::warn!("{w}");
    }
    if let Some(l) = config.ledger.as_mut()
        && l.path.is_relative()
    {
        // A relative ledger path lives in the state directory.
        l.path = state_dir.join(&l.path);
    }
    Ok(Loaded {
        config,
        origin: origin.to_string(),
        rates: rates.unwrap_or_default(),
        state_dir,
        hmi_token,
        warnings,
        plant_problems,
    })
}

/// Loads a configuration file.
pub fn load(path: &Path) -> Result<Loaded, ConfigError> {
    let origin = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
        problems: vec![Problem {
            file: origin.clone(),
            line: 0,
            column: 0,
            field: String::new(),
            message: format!("cannot read: {e}"),
        }],
    })?;
    parse(&text, &origin, path.parent())
}

/// The embedded simulated default.
pub fn embedded_sim() -> Result<Loaded, ConfigError> {
    parse(SIM_TOML, "<embedded config/sim.toml>", None)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A token the panel cannot send is refused when read: a letter past ASCII checked out
    /// before (session 49's review), and every command then got "needs its access token",
    /// since a browser cannot send it in a header as it is in the file.
    #[test]
    fn a_token_is_one_word_of_printable_ascii() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("token");
        let read = |t: &str| {
            std::fs::write(&path, t).unwrap();
            read_token(&path)
        };
        assert_eq!(
            read("  0123456789abcdef~!\n").unwrap(),
            "0123456789abcdef~!"
        );
        for bad in [
            "schlüssel-0123456789",
            "0123456789 abcdef",
            "0123456789\tabcdef",
        ] {
            let e = read(bad).unwrap_err();
            assert!(e.contains("printable ASCII characters"), "{bad:?}: {e}");
        }
        assert!(read("short").unwrap_err().contains("at least 16"));
    }

    /// A key of an rtu line only.
    fn fieldbus_rtu_key(k: &str) -> bool {
        fieldbus::config::RTU_KEYS.contains(&k)
    }

    /// [`REQUIRED`] is what the typed sections require: in the shipped station files (the
    /// bus station with an rtu line and as a tcp line, the simulated one), every key of a
    /// listed table that the list names is refused as missing by the typed parse when it
    /// is taken out, and every key it does not name is not.
    #[test]
    fn the_required_keys_are_those_the_sections_require() {
        let station = shipped_station();
        let mut tcp: toml::Table = toml::from_str(&station).unwrap();
        let line = tcp["bus"]["line"][0].as_table().unwrap().clone();
        let mut line: toml::Table = line
            .into_iter()
            .filter(|(k, _)| !fieldbus_rtu_key(k))
            .collect();
        line.insert("transport".into(), "tcp".into());
        line.insert("address".into(), "127.0.0.1:502".into());
        tcp["bus"].as_table_mut().unwrap()["line"] = vec![toml::Value::Table(line)].into();
        let tcp = toml::to_string(&tcp).unwrap();
        let mut checked = 0;
        // The two-roster form for the keys of `[[ledger.animal]]`; the simulation's own
        // tables, none of which the shipped files have, on the simulated station: the
        // plant's animals, a step of every action, an off-line period of every device.
        let mut sim =
            SIM_TOML.to_string() + "\n[[plant.animals]]\ntag = 300\npellet_class = \"A\"\n";
        for (i, step) in [
            "action = \"press_estop\"",
            "action = \"release_estop\"",
            "action = \"press_reset\"",
            "action = \"auto_mode\"\non = true",
            "action = \"jog_up\"\non = true",
            "action = \"jog_down\"\non = false",
            "action = \"servo_alarm\"\ncode = 52",
            "action = \"reader_offline\"\nfor_s = 1.0",
            "action = \"arrive_now\"",
            "action = \"leave_now\"",
            "action = \"empty_hopper\"",
            "action = \"jam_baffle\"\nat_mm = 5.0",
            "action = \"clear_jam\"",
            "action = \"stick_load_cell\"",
            "action = \"add_to_trough\"\ngrams = 20.0",
        ]
        .iter()
        .enumerate()
        {
            sim += &format!("\n[[plant.script]]\nat_s = {i}.0\n{step}\n");
        }
        let mut bus: toml::Table = toml::from_str(&tcp).unwrap();
        let mut faults = toml::Table::new();
        for device in ["reader", "servo", "dio", "scale"] {
            let period: toml::Table = toml::from_str("start_s = 1.0\nduration_s = 2.0").unwrap();
            let mut spec = toml::Table::new();
            spec.insert("offline".into(), vec![toml::Value::Table(period)].into());
            faults.insert(device.into(), spec.into());
        }
        bus["bus"]
            .as_table_mut()
            .unwrap()
            .insert("faults".into(), faults.into());
        let bus = toml::to_string(&bus).unwrap();
        for text in [station, tcp, bus, sim, TWO_ROSTERS.to_string()] {
            let root: toml::Table = toml::from_str(&text).unwrap();
            let _: StationConfig = toml::Value::Table(root.clone()).try_into().unwrap();
            for (section, keys) in REQUIRED {
                for (path, table) in tables_at(&root, section) {
                    let own = match *section {
                        "bus.line[]" => transport_keys(table),
                        "plant.script[]" => action_keys(table),
                        _ => &[],
                    };
                    for key in table.keys() {
                        let listed = keys.contains(&key.as_str()) || own.contains(&key.as_str());
                        let mut doc = toml::Value::Table(root.clone());
                        let mut t = &mut doc;
                        for seg in path.split('.').filter(|s| !s.is_empty()) {
                            let (name, idx) = match seg.split_once('[') {
                                Some((n, i)) => (n, i.trim_end_matches(']').parse::<usize>().ok()),
                                None => (seg, None),
                            };
                            t = t.get_mut(name).unwrap();
                            if let Some(i) = idx {
                                t = t.get_mut(i).unwrap();
                            }
                        }
                        t.as_table_mut().unwrap().remove(key);
                        let typed = doc.try_into::<StationConfig>();
                        let missing = typed.as_ref().err().is_some_and(|e| {
                            e.to_string().contains(&format!("missing field `{key}`"))
                        });
                        assert_eq!(missing, listed, "{path}.{key}: {:?}", typed.err());
                        checked += 1;
                    }
                }
            }
        }
        assert!(checked > 150, "{checked}");
    }

    /// The simulation's own tables have their missing keys named at once too: a script
    /// step without its time and its action's key, an off-line period without its length,
    /// a plant animal without its pellet class.
    #[test]
    fn the_simulation_s_missing_keys_are_named_at_once() {
        let text = SIM_TOML.to_string()
            + "\n[[plant.animals]]\ntag = 300\n\n[[plant.script]]\naction = \"jog_up\"\n";
        let e = parse(&text, "sim.toml", None).unwrap_err();
        let got: Vec<_> = e.problems.iter().map(|p| p.field.as_str()).collect();
        assert_eq!(
            got,
            [
                "plant.animals[0].pellet_class",
                "plant.script[0].at_s",
                "plant.script[0].on"
            ],
            "{e}"
        );
        assert!(
            e.problems[2].message.contains("for its action"),
            "{}",
            e.problems[2].message
        );
        let script = text.lines().count() - 1;
        assert_eq!(e.problems[2].line, script, "{e}");
    }

    /// A file missing keys in several tables has every one named in one run, each at its
    /// table's line with the table and the key; a wrong type elsewhere is said as well.
    #[test]
    fn every_missing_key_is_named_at_once() {
        let text = shipped_station()
            .replacen("scan_period_ms = 1.0", "", 1)
            .replacen("jog_speed_mm_per_s = 10.0", "", 1)
            .replacen("comm_loss_ms = 200.0", "", 1)
            .replacen("min_meal_g = 150.0", "", 1)
            .replacen("poll_period_ms = 50", "", 1)
            .replacen("baffle_mm = 30.0", "", 1);
        let e = parse(&text, "scratch.toml", Some(&shipped())).unwrap_err();
        let got: Vec<_> = e.problems.iter().map(|p| p.field.as_str()).collect();
        assert_eq!(
            got,
            [
                "station.scan_period_ms",
                "servo.jog_speed_mm_per_s",
                "safety.comm_loss_ms",
                "profile[2].baffle_mm",
                "ledger.min_meal_g",
                "bus.reader.poll_period_ms",
            ],
            "{e}"
        );
        let header = |h: &str| text.lines().position(|l| l.starts_with(h)).unwrap() + 1;
        assert_eq!(e.problems[0].line, header("[station]"), "{e}");
        let third_profile = text
            .lines()
            .enumerate()
            .filter(|(_, l)| *l == "[[profile]]")
            .nth(2)
            .unwrap()
            .0;
        assert_eq!(e.problems[3].line, third_profile + 1, "{e}");
        assert_eq!(e.problems[5].line, header("[bus.reader]"), "{e}");
        assert!(
            e.problems[1]
                .message
                .contains("missing field `jog_speed_mm_per_s` (required in [servo])"),
            "{e}"
        );
        assert!(
            e.problems[3]
                .message
                .contains("missing field `baffle_mm` (required in each [[profile]])"),
            "{e}"
        );
        // A wrong type is said too when the parser meets it first.
        let typed = shipped_station()
            .replacen("jog_speed_mm_per_s = 10.0", "", 1)
            .replacen("debounce_reads = 1", "debounce_reads = \"one\"", 1);
        let e = parse(&typed, "t.toml", Some(&shipped())).unwrap_err();
        let got: Vec<_> = e.problems.iter().map(|p| p.field.as_str()).collect();
        assert_eq!(
            got,
            ["servo.jog_speed_mm_per_s", "acquisition.debounce_reads"],
            "{e}"
        );
    }

    #[test]
    fn embedded_sim_is_valid() {
        let l = embedded_sim().unwrap();
        assert_eq!(l.config.station.io, IoKind::Sim);
        assert_eq!(l.plant().animals.len(), l.config.roster.len());
    }

    /// A problem of the whole file names no field, and says so without an empty one (it
    /// read `empty.toml:1:1: : missing field ...`).
    #[test]
    fn a_problem_of_the_whole_file_names_no_empty_field() {
        let e = parse("", "empty.toml", None).unwrap_err();
        let text = e.to_string();
        assert!(
            text.starts_with("empty.toml:1:1: missing field `station`"),
            "{text}"
        );
    }

    /// config/sim.toml as shipped before session 56, with the ledger's roster apart in
    /// `[[ledger.animal]]` (the two-roster form, which still loads).
    const TWO_ROSTERS: &str = include_str!("../tests/configs/sim-two-rosters.toml");

    #[test]
    fn every_semantic_problem_is_reported_with_line_and_field() {
        // One roster: the speed and the roster's profile. Two rosters: and the ledger's
        // roster, which now disagrees with the program's.
        for (file, problems) in [(SIM_TOML, 2), (TWO_ROSTERS, 3)] {
            let text = file
                .replace("speed_mm_per_s = 200.0", "speed_mm_per_s = -1.0")
                .replacen("profile = \"Lamb\"", "profile = \"Lam\"", 1);
            let e = parse(&text, "bad.toml", None).unwrap_err();
            assert_eq!(e.problems.len(), problems, "{e}");
            if problems == 3 {
                assert!(e.problems[2].field.starts_with("ledger.animal["), "{e}");
            }
            let speed = &e.problems[0];
            assert_eq!(speed.field, "servo.speed_mm_per_s");
            let want = text
                .lines()
                .position(|l| l.starts_with("speed_mm_per_s"))
                .unwrap()
                + 1;
            assert_eq!(speed.line, want);
            assert_eq!(speed.column, 18);
            let prof = &e.problems[1];
            assert!(prof.field.starts_with("animal[") && prof.field.ends_with("].profile"));
            assert!(prof.message.contains("Lam"));
            assert!(e.to_string().starts_with("bad.toml:"));
        }
    }

    /// `text` with the line that starts with `start` (the first one) taken out.
    fn without_line(text: &str, start: &str) -> String {
        let at = text.find(&format!("\n{start}")).unwrap() + 1;
        let end = at + text[at..].find('\n').unwrap() + 1;
        format!("{}{}", &text[..at], &text[end..])
    }

    /// The line (1-based) of the `n`th (0-based) `[[animal]]` header of `text`.
    fn animal_header(text: &str, n: usize) -> usize {
        text.lines()
            .enumerate()
            .filter(|(_, l)| *l == "[[animal]]")
            .nth(n)
            .unwrap()
            .0
            + 1
    }

    /// One roster: with the sqlite ledger and no `[[ledger.animal]]`, the `[[animal]]`
    /// tables are the ledger's roster seed (class, stage and weight from them), the seed
    /// the two-roster form gives; the SQLite ledger's roster has them after the start.
    #[test]
    fn the_animal_tables_seed_the_ledger_without_ledger_animal() {
        let one = parse(SIM_TOML, "sim.toml", None).unwrap();
        let two = parse(TWO_ROSTERS, "old.toml", None).unwrap();
        let (lo, lt) = (
            one.config.ledger.as_ref().unwrap(),
            two.config.ledger.as_ref().unwrap(),
        );
        assert_eq!(lo.seed_source(), ledger::SeedSource::ProgramRoster);
        assert_eq!(lt.seed_source(), ledger::SeedSource::LedgerAnimal);
        assert_eq!(lo.animals.len(), 3);
        assert_eq!(lo.animals, lt.animals);
        let ram = &lo.animals[2];
        assert_eq!(
            (ram.tag, ram.class, ram.stage, ram.body_weight_kg),
            (
                477,
                ledger::AnimalClass::Ram,
                ledger::Stage::Maintenance,
                65.7
            )
        );
        // The program's roster is the same either way.
        assert_eq!(one.program().roster, two.program().roster);

        let dir = tempfile::tempdir().unwrap();
        let mut cfg = lo.clone();
        cfg.path = dir.path().join("ledger.db");
        let now = 1_780_000_000_000;
        let st = ledger::startup::start(&cfg, now, |_| 0.0).unwrap();
        assert_eq!(st.roster_changes.len(), 3, "{:?}", st.roster_changes);
        let roster = st.store.roster().unwrap();
        let lamb = roster.iter().find(|a| a.tag == 300).unwrap();
        assert_eq!(
            (
                lamb.name.as_str(),
                lamb.class,
                lamb.stage,
                lamb.body_weight_kg,
                lamb.profile.as_str()
            ),
            (
                "lamb-300",
                ledger::AnimalClass::Lamb,
                ledger::Stage::EarlyWeanedLamb,
                15.2,
                "Lamb"
            )
        );
        assert_eq!(roster.len(), 3);
    }

    /// One roster: every `[[animal]]` lacking class, stage or body_weight_kg is named at
    /// once, each key at its table, as a missing required key is; with other keys missing
    /// (the typed parse fails) too.
    #[test]
    fn the_seed_keys_missing_from_the_animal_tables_are_named_at_once() {
        let text = without_line(SIM_TOML, "class = \"lamb\"");
        let text = without_line(&text, "stage = \"maintenance\"");
        let text = without_line(&text, "body_weight_kg = 65.7");
        let why = "(required in each [[animal]] with station.ledger = \"sqlite\" and no \
                   [[ledger.animal]])";
        let e = parse(&text, "one.toml", None).unwrap_err();
        let got: Vec<_> = e
            .problems
            .iter()
            .map(|p| (p.field.as_str(), p.line, p.column))
            .collect();
        assert_eq!(
            got,
            [
                ("animal[0].class", animal_header(&text, 0), 1),
                ("animal[1].stage", animal_header(&text, 1), 1),
                ("animal[2].body_weight_kg", animal_header(&text, 2), 1),
            ],
            "{e}"
        );
        assert_eq!(
            e.problems[0].to_string(),
            format!(
                "one.toml:{}:1: animal[0].class: missing field `class` {why}",
                animal_header(&text, 0)
            )
        );
        // Beside a key the typed sections require: all of them in the one run.
        let scratch = without_line(&text, "jog_speed_mm_per_s");
        let e = parse(&scratch, "one.toml", None).unwrap_err();
        let got: Vec<_> = e.problems.iter().map(|p| p.field.as_str()).collect();
        assert_eq!(
            got,
            [
                "servo.jog_speed_mm_per_s",
                "animal[0].class",
                "animal[1].stage",
                "animal[2].body_weight_kg"
            ],
            "{e}"
        );
        assert!(e.problems[3].message.ends_with(why), "{e}");
        // With [[ledger.animal]] the program's roster needs none of them.
        let old = without_line(TWO_ROSTERS, "jog_speed_mm_per_s");
        let e = parse(&old, "old.toml", None).unwrap_err();
        assert_eq!(e.problems.len(), 1, "{e}");
    }

    /// One roster: a bad value of the ledger's is refused as `[[ledger.animal]]`'s is, at
    /// the `[[animal]]` key; the program's tag, name and profile once, by the program.
    #[test]
    fn the_ledger_checks_the_animal_tables_at_their_keys() {
        let text = SIM_TOML.replacen("body_weight_kg = 51.3", "body_weight_kg = -1.0", 1);
        let e = parse(&text, "one.toml", None).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!(
                "one.toml:{}:18: animal[1].body_weight_kg: -1 must be in (0, 300)",
                line_of(&text, "body_weight_kg = -1.0")
            )
        );
        let text = SIM_TOML.replacen(
            "body_weight_kg = 15.2",
            "body_weight_kg = 15.2\ndaily_allowance_g = 100.0",
            1,
        );
        let e = parse(&text, "one.toml", None).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!(
                "one.toml:{}:21: animal[0].daily_allowance_g: 100 g is below \
                 ledger.min_meal_g (150 g): \"lamb-300\" (tag 300) would be refused at every \
                 visit",
                line_of(&text, "daily_allowance_g = 100.0")
            )
        );
        // An unknown class: the parser's word, at the key.
        let text = SIM_TOML.replacen("class = \"ewe\"", "class = \"ewes\"", 1);
        let e = parse(&text, "one.toml", None).unwrap_err();
        assert_eq!(e.problems.len(), 1, "{e}");
        let p = &e.problems[0];
        assert_eq!(
            (p.field.as_str(), p.line),
            ("animal[1].class", line_of(&text, "class = \"ewes\"")),
            "{e}"
        );
        assert!(p.message.contains("unknown variant `ewes`"), "{e}");
        // A duplicate name, said by the program's check alone.
        let text = SIM_TOML.replacen("name = \"ewe-236\"", "name = \"lamb-300\"", 1);
        let e = parse(&text, "one.toml", None).unwrap_err();
        assert_eq!(e.problems.len(), 1, "{e}");
        assert_eq!(e.problems[0].field, "animal[1].name", "{e}");
    }

    /// The ledger's keys on `[[animal]]` beside `[[ledger.animal]]` are refused at each
    /// key, saying to use one of the two forms.
    #[test]
    fn one_roster_and_two_at_once_are_refused() {
        let text = TWO_ROSTERS.replacen(
            "ration_g = 450.0",
            "ration_g = 450.0\nclass = \"ewe\"\ndaily_allowance_g = 800.0",
            1,
        );
        let e = parse(&text, "mixed.toml", None).unwrap_err();
        let got: Vec<_> = e
            .problems
            .iter()
            .map(|p| (p.field.as_str(), p.line))
            .collect();
        assert_eq!(
            got,
            [
                ("animal[1].class", line_of(&text, "ration_g = 450.0") + 1),
                (
                    "animal[1].daily_allowance_g",
                    line_of(&text, "daily_allowance_g")
                ),
            ],
            "{e}"
        );
        for p in &e.problems {
            assert!(
                p.message
                    .contains("[[ledger.animal]] too: use one of the two"),
                "{e}"
            );
        }
    }

    /// Without the sqlite ledger the ledger's keys on `[[animal]]` are refused at each key:
    /// the "jsonl" ledger feeds fixed rations and reads none of them.
    #[test]
    fn the_ledger_keys_are_refused_without_the_sqlite_ledger() {
        let text = SIM_TOML.replacen("ledger = \"sqlite\"", "ledger = \"jsonl\"", 1);
        let e = parse(&text, "j.toml", None).unwrap_err();
        assert_eq!(e.problems.len(), 9, "{e}");
        let p = &e.problems[6];
        assert_eq!(
            p.to_string(),
            format!(
                "j.toml:{}:9: animal[2].class: only the sqlite ledger (station.ledger = \
                 \"sqlite\") reads this key; this station's ledger is \"jsonl\" (fixed \
                 rations, no allowances): remove it",
                line_of(&text, "class = \"ram\"")
            )
        );
        // Without them it loads, [ledger] and all.
        parse(&jsonl(SIM_TOML), "j.toml", None).unwrap();
    }

    /// `text` (a one-roster file) on the "jsonl" ledger, without the ledger's keys on its
    /// `[[animal]]` tables, which that ledger refuses.
    fn jsonl(text: &str) -> String {
        text.replacen("ledger = \"sqlite\"", "ledger = \"jsonl\"", 1)
            .lines()
            .filter(|l| !LEDGER_KEYS.iter().any(|k| l.starts_with(&format!("{k} ="))))
            .map(|l| format!("{l}\n"))
            .collect()
    }

    #[test]
    fn every_shipped_station_file_checks() {
        for f in ["station.toml", "sim.toml", "bench-accuracy.toml"] {
            let l = load(&shipped().join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
            assert!(l.warnings.is_empty(), "{f}: {:?}", l.warnings);
            assert!(l.program().load_cell, "{f}");
            if f == "station.toml" {
                assert_eq!(l.config.station.io, IoKind::Bus);
                assert!(l.config.bus.is_some() && l.config.ledger.is_some());
            }
        }
    }

    /// The shipped stations' directory (their rate tables are next to them).
    fn shipped() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config")
    }

    /// The text of the shipped station file, config/station.toml.
    fn shipped_station() -> String {
        std::fs::read_to_string(shipped().join("station.toml")).unwrap()
    }

    /// The shipped station without its `[bus.scale]` section (up to the next section).
    fn station_without_scale() -> String {
        let text = shipped_station();
        let from = text.find("\n[bus.scale]").unwrap();
        let to = from + 1 + text[from + 1..].find("\n[").unwrap();
        format!("{}{}", &text[..from], &text[to..])
    }

    /// The line (1-based) of the first line of `text` that starts with `start`.
    fn line_of(text: &str, start: &str) -> usize {
        text.lines().position(|l| l.starts_with(start)).unwrap() + 1
    }

    /// Mode "gravimetric" closes on the load cell: a station without one is refused at
    /// `feed.mode`, saying what to do, on a field bus (no `[bus.scale]`) and in the simulation
    /// (`plant.load_cell = false`). Before, both passed and every feed closed on its plan,
    /// unmeasured, with no alarm.
    #[test]
    fn gravimetric_without_a_load_cell_is_refused_at_the_mode() {
        let bus =
            station_without_scale().replacen("mode = \"learning\"", "mode = \"gravimetric\"", 1);
        let e = parse(&bus, "st.toml", Some(&shipped())).unwrap_err();
        assert_eq!(e.problems.len(), 1, "{e}");
        let p = &e.problems[0];
        assert_eq!(
            (p.file.as_str(), p.line, p.column, p.field.as_str()),
            ("st.toml", line_of(&bus, "mode = "), 8, "feed.mode"),
            "{e}"
        );
        for want in ["no [bus.scale] section", "[bus.scale]", "\"timed\""] {
            assert!(p.message.contains(want), "{want}: {e}");
        }
        let sim = SIM_TOML
            .replacen("mode = \"timed\"", "mode = \"gravimetric\"", 1)
            .replacen("load_cell = true", "load_cell = false", 1);
        let e = parse(&sim, "sim.toml", None).unwrap_err();
        assert_eq!(e.problems.len(), 1, "{e}");
        let p = &e.problems[0];
        assert_eq!(
            (p.line, p.field.as_str()),
            (line_of(&sim, "mode = "), "feed.mode")
        );
        assert!(p.message.contains("plant.load_cell = false"), "{e}");
        assert!(e.to_string().starts_with("sim.toml:"), "{e}");
        // With the cell, both are fine, and the program is told it has one.
        for ok in [
            SIM_TOML.replacen("mode = \"timed\"", "mode = \"gravimetric\"", 1),
            shipped_station().replacen("mode = \"learning\"", "mode = \"gravimetric\"", 1),
        ] {
            let l = parse(&ok, "ok.toml", Some(&shipped())).unwrap();
            assert!(l.program().load_cell && l.warnings.is_empty());
        }
    }

    /// Mode "learning" without a load cell works (it plans on what it learned before), but
    /// learns nothing: a warning at `feed.mode`, not a refusal; the program knows it has no
    /// cell. Before, nothing was said.
    #[test]
    fn learning_without_a_load_cell_is_a_warning_at_the_mode() {
        let bus = station_without_scale();
        let l = parse(&bus, "st.toml", Some(&shipped())).unwrap();
        assert!(!l.program().load_cell);
        assert_eq!(l.warnings.len(), 1, "{:?}", l.warnings);
        let w = &l.warnings[0];
        assert_eq!(
            (w.line, w.field.as_str()),
            (line_of(&bus, "mode = "), "feed.mode")
        );
        assert!(w.message.contains("nothing will be learned"), "{w}");
        assert!(w.message.contains("[bus.scale]"), "{w}");
        let timed = bus.replacen("mode = \"learning\"", "mode = \"timed\"", 1);
        assert!(
            parse(&timed, "st.toml", Some(&shipped()))
                .unwrap()
                .warnings
                .is_empty()
        );
        let sim = SIM_TOML
            .replacen("mode = \"timed\"", "mode = \"learning\"", 1)
            .replacen("load_cell = true", "load_cell = false", 1);
        let l = parse(&sim, "sim.toml", None).unwrap();
        assert_eq!(l.warnings.len(), 1, "{:?}", l.warnings);
        assert!(l.warnings[0].to_string().starts_with("sim.toml:"));
    }

    #[test]
    fn unknown_field_is_rejected_with_its_location() {
        let text = SIM_TOML.replace("[servo]\n", "[servo]\nspeed_mm_per_sec = 3.0\n");
        let e = parse(&text, "typo.toml", None).unwrap_err();
        let p = &e.problems[0];
        assert!(p.message.contains("speed_mm_per_sec"), "{p}");
        assert_eq!(p.field, "servo.speed_mm_per_sec");
        let want = text
            .lines()
            .position(|l| l.starts_with("speed_mm_per_sec"))
            .unwrap()
            + 1;
        assert_eq!(p.line, want);
    }

    /// A header with a comment after it, and a character of more than one byte before the
    /// error on its line. Before, the field took the comment into the table's name
    /// (`feed.learning]  # mode "learning": ...outlier_pct`) and the column counted bytes.
    #[test]
    fn a_parse_error_under_a_commented_header_names_the_field_and_counts_characters() {
        let text = shipped_station();
        let header = text
            .lines()
            .find(|l| l.starts_with("[feed.learning]"))
            .unwrap();
        assert!(
            header.contains('#'),
            "the test wants a commented header: {header}"
        );
        let line = text
            .lines()
            .position(|l| l.starts_with("outlier_pct ="))
            .unwrap();
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        lines[line] = "outlier_pct = { \"é\" = 1, x = }".into();
        let bad = lines.join("\n");
        let e = parse(&bad, "s.toml", None).unwrap_err();
        let p = &e.problems[0];
        assert_eq!(p.field, "feed.learning.outlier_pct", "{e}");
        assert_eq!(p.line, line + 1, "{e}");
        // `outlier_pct = { "é" = 1, x = }`: the missing value after `x =` is at character 30
        // (byte 31).
        assert_eq!(p.column, 30, "{e}");
    }

    #[test]
    fn a_bad_script_step_names_its_table_and_line() {
        let text = format!(
            "{SIM_TOML}\n[[plant.script]]\nat_s = 1.0\naction = \"press_estop\"\nhow = 2\n"
        );
        let e = parse(&text, "s.toml", None).unwrap_err();
        let p = &e.problems[0];
        assert_eq!(p.field, "plant.script", "{e}");
        assert!(p.message.contains("unknown field `how`"), "{e}");
        let want = text.lines().position(|l| l == "[[plant.script]]").unwrap() + 1;
        assert_eq!(p.line, want, "{e}");
    }

    #[test]
    fn a_script_in_the_file_reaches_the_plant() {
        let text = format!(
            "{SIM_TOML}\n[[plant.script]]\nat_s = 6.0\naction = \"auto_mode\"\non = false\n"
        );
        let l = parse(&text, "s.toml", None).unwrap();
        assert_eq!(
            l.config.plant.script,
            [plant::ScriptStep {
                at_s: 6.0,
                action: plant::ScriptAction::AutoMode { on: false }
            }]
        );
    }

    #[test]
    fn shutdown_timeout_is_bounded_and_finite() {
        for bad in ["-1.0", "nan", "0.0", "inf", "499.0", "30001.0", "600000.0"] {
            let text = SIM_TOML.replace(
                "shutdown_timeout_ms = 5000.0",
                &format!("shutdown_timeout_ms = {bad}"),
            );
            assert_ne!(text, SIM_TOML);
            let e = parse(&text, "st.toml", None).unwrap_err();
            let line = text
                .lines()
                .position(|l| l.starts_with("shutdown_timeout_ms"))
                .unwrap()
                + 1;
            assert_eq!(e.problems.len(), 1, "{bad}: {e}");
            let want = format!(
                "st.toml:{line}:23: station.shutdown_timeout_ms: must be within 500..=30000 ms"
            );
            assert!(e.to_string().starts_with(&want), "{bad}: {e}");
        }
        for ok in ["500.0", "30000.0", "1500.0"] {
            let text = SIM_TOML.replace(
                "shutdown_timeout_ms = 5000.0",
                &format!("shutdown_timeout_ms = {ok}"),
            );
            parse(&text, "st.toml", None).unwrap_or_else(|e| panic!("{ok}: {e}"));
        }
    }

    #[test]
    fn wrong_type_names_the_field() {
        let text = SIM_TOML.replace("max_open_ms = 5000.0", "max_open_ms = \"long\"");
        let e = parse(&text, "t.toml", None).unwrap_err();
        assert_eq!(e.problems[0].field, "safety.max_open_ms", "{e}");
    }

    /// The plant's table named by `[plant] rates_file` is read by `parse` and kept: the
    /// plant builds from it after the file is gone, and a `rates_file` changed after the
    /// load is read afresh (a missing one then fails). The old code read the file only in
    /// `Plant::new`, so the plant could not be built once the file was gone.
    #[test]
    fn the_plant_rate_table_is_read_once_by_the_load_and_kept() {
        let dir = tempfile::tempdir().unwrap();
        let table = dir.path().join("plant-rates.toml");
        std::fs::write(&table, rates::PAPER_TOML).unwrap();
        let text = SIM_TOML.replacen(
            "\n[plant]\n",
            "\n[plant]\nrates_file = \"plant-rates.toml\"\n",
            1,
        );
        let mut l = parse(&text, "p.toml", Some(dir.path())).unwrap();
        std::fs::remove_file(&table).unwrap();
        plant::Plant::new(&l.plant()).unwrap();
        // Another seed or scale uses the same table; another file is read afresh.
        l.config.plant.seed = 99;
        l.config.plant.rate_scale.insert("A".into(), 0.9);
        plant::Plant::new(&l.plant()).unwrap();
        l.config.plant.rates_file = Some("other.toml".into());
        let e = plant::Plant::new(&l.plant()).unwrap_err().to_string();
        assert!(e.contains("other.toml"), "{e}");
    }

    /// A roster ration below `ledger.min_meal_g` is refused at the animal's `ration_g` with
    /// the "sqlite" ledger, whose allowance policy would refuse the animal at every visit;
    /// with "jsonl" (fixed rations, no minimum meal) the same roster is fine. The old code
    /// accepted it with either.
    #[test]
    fn a_ration_below_the_minimum_meal_is_refused_only_with_the_allowance_ledger() {
        let text = SIM_TOML.replacen("ration_g = 700.0", "ration_g = 149.5", 1);
        let e = parse(&text, "m.toml", None).unwrap_err();
        assert_eq!(e.problems.len(), 1, "{e}");
        let line = text.lines().position(|l| l == "ration_g = 149.5").unwrap() + 1;
        assert_eq!(
            e.to_string(),
            format!(
                "m.toml:{line}:12: animal[2].ration_g: 149.5 g is below ledger.min_meal_g \
                 (150 g): the animal would be refused at every visit"
            )
        );
        // At the minimum is a meal.
        parse(
            &SIM_TOML.replacen("ration_g = 700.0", "ration_g = 150.0", 1),
            "m.toml",
            None,
        )
        .unwrap();
        parse(&jsonl(&text), "m.toml", None).unwrap();
    }
}
