//! `[ledger]` configuration: database path, allowance settings, meal windows, carry-over,
//! daily reset, time zone, feed dry matter and the roster seed.
//!
//! The roster seed is `[[ledger.animal]]`, or, in a station file without it, the program's
//! own `[[animal]]` tables carrying the ledger's keys (the binary's loader gives them with
//! [`LedgerConfig::seed_from_program_roster`]); [`SeedSource`] names the fields either way.
//!
//! Units are in the field names. [`LedgerConfig::validate`] lists every problem, naming the
//! field (`ledger.meal[1].start_local: ...`); [`LedgerConfig::rules`] turns a valid
//! configuration into the resolved [`crate::rules::Rules`].

use crate::LedgerError;
use crate::drymatter;
use crate::rules::{Rules, Window};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The `[ledger]` section of a station file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LedgerConfig {
    /// SQLite database file (created with its directory if missing).
    pub path: PathBuf,
    /// Capacity of the writer thread's queue, requests (1 to [`QUEUE_CAPACITY_MAX`]).
    #[serde(default = "default_queue_capacity")]
    pub queue_capacity: usize,
    /// IANA time zone of the station, e.g. "Asia/Shanghai".
    pub time_zone: String,
    /// Local time at which every animal's daily allowance starts again, "HH:MM".
    pub day_reset_local: String,
    /// Dry matter of the pellets as fed, % (the seed's pellets: moisture 7.3 % → 92.7 %).
    #[serde(default = "default_dry_matter_pct")]
    pub feed_dry_matter_pct: f64,
    /// Share of the computed daily dry-matter intake given as pellets at this station, %.
    #[serde(default = "default_hundred")]
    pub pellet_share_of_dm_pct: f64,
    /// Smallest meal worth opening the baffle for, g as fed.
    pub min_meal_g: f64,
    /// Share of yesterday's unused allowance added to today's, % (default 0: none).
    #[serde(default)]
    pub carry_over_pct: f64,
    /// Upper bound of the carry-over, g as fed (none if absent).
    #[serde(default)]
    pub carry_over_max_g: Option<f64>,
    /// Meal windows (`[[ledger.meal]]`).
    #[serde(default, rename = "meal")]
    pub meals: Vec<MealWindowConfig>,
    /// Roster seed (`[[ledger.animal]]`, or the station's `[[animal]]` tables:
    /// [`LedgerConfig::seed_from_program_roster`]): upserted into the database at start-up.
    #[serde(default, rename = "animal")]
    pub animals: Vec<AnimalConfig>,
    /// Where the station file wrote [`LedgerConfig::animals`] (not a key of the file).
    #[serde(skip)]
    seed_source: SeedSource,
}

/// Where a station file writes the ledger's roster seed, which decides the field names of
/// its problems.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum SeedSource {
    /// `[[ledger.animal]]`, a roster of its own beside the program's `[[animal]]`, which
    /// must agree with it ([`LedgerConfig::roster_mismatches`]).
    #[default]
    LedgerAnimal,
    /// The program's `[[animal]]` tables, which carry the ledger's keys (class, stage,
    /// body_weight_kg, daily_allowance_g): one roster. Seed entry `i` is `animal[i]`, whose
    /// tag, name and profile the program's own roster check covers.
    ProgramRoster,
}

impl SeedSource {
    /// The dotted field of `key` of seed entry `i`: `ledger.animal[i].key` or `animal[i].key`.
    pub fn field(self, i: usize, key: &str) -> String {
        match self {
            SeedSource::LedgerAnimal => format!("ledger.animal[{i}].{key}"),
            SeedSource::ProgramRoster => format!("animal[{i}].{key}"),
        }
    }
}

/// Largest `queue_capacity`. The queue is a `std::sync::mpsc::sync_channel`, which allocates
/// its whole buffer at start (a `LedgerRequest` is 128 bytes, so a huge capacity aborts the
/// process on allocation, with no word of which setting did it). What the queue has no room
/// for waits in the port's backlog, which itself holds up to `plc::ledger::BACKLOG_MAX`
/// (65 536) requests, so a longer queue buys nothing; at this bound the buffer is about 9 MB.
pub const QUEUE_CAPACITY_MAX: usize = 65_536;
const _: () = assert!(QUEUE_CAPACITY_MAX <= plc::ledger::BACKLOG_MAX);

fn default_queue_capacity() -> usize {
    64
}
fn default_dry_matter_pct() -> f64 {
    92.7
}
fn default_hundred() -> f64 {
    100.0
}

/// One meal window. A window whose end is earlier than its start crosses midnight; one whose
/// start and end are both `day_reset_local` is the whole feeding day.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MealWindowConfig {
    pub name: String,
    /// Local start time, "HH:MM" (inclusive).
    pub start_local: String,
    /// Local end time, "HH:MM" (exclusive).
    pub end_local: String,
    /// Share of the day's allowance offered in this window, %.
    pub share_pct: f64,
}

/// Animal class, as in the seed's trials.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AnimalClass {
    Lamb,
    Ewe,
    Ram,
}

impl AnimalClass {
    pub fn as_str(self) -> &'static str {
        match self {
            AnimalClass::Lamb => "lamb",
            AnimalClass::Ewe => "ewe",
            AnimalClass::Ram => "ram",
        }
    }
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "lamb" => Some(AnimalClass::Lamb),
            "ewe" => Some(AnimalClass::Ewe),
            "ram" => Some(AnimalClass::Ram),
            _ => None,
        }
    }
}

/// Physiological stage: picks the row of the dry-matter table ([`crate::drymatter`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Mature ewe or ram, maintenance.
    Maintenance,
    /// Ewe, 2 weeks before and 3 weeks into breeding.
    Flushing,
    /// Ewe, first 15 weeks of gestation.
    EarlyGestation,
    /// Ewe, last 4 weeks of gestation (130-150 % lambing).
    LateGestation,
    /// Ewe, first 6-8 weeks of lactation suckling a single.
    EarlyLactationSingle,
    /// Ewe, first 6-8 weeks of lactation suckling twins.
    EarlyLactationTwins,
    /// Replacement ewe lamb.
    ReplacementEweLamb,
    /// Replacement ram lamb.
    ReplacementRamLamb,
    /// Lamb finishing at 4-7 months.
    FinishingLamb,
    /// Early-weaned lamb.
    EarlyWeanedLamb,
}

impl Stage {
    pub const ALL: [Stage; 10] = [
        Stage::Maintenance,
        Stage::Flushing,
        Stage::EarlyGestation,
        Stage::LateGestation,
        Stage::EarlyLactationSingle,
        Stage::EarlyLactationTwins,
        Stage::ReplacementEweLamb,
        Stage::ReplacementRamLamb,
        Stage::FinishingLamb,
        Stage::EarlyWeanedLamb,
    ];
    /// The snake_case name used in config and in the database.
    pub fn as_str(self) -> &'static str {
        match self {
            Stage::Maintenance => "maintenance",
            Stage::Flushing => "flushing",
            Stage::EarlyGestation => "early_gestation",
            Stage::LateGestation => "late_gestation",
            Stage::EarlyLactationSingle => "early_lactation_single",
            Stage::EarlyLactationTwins => "early_lactation_twins",
            Stage::ReplacementEweLamb => "replacement_ewe_lamb",
            Stage::ReplacementRamLamb => "replacement_ram_lamb",
            Stage::FinishingLamb => "finishing_lamb",
            Stage::EarlyWeanedLamb => "early_weaned_lamb",
        }
    }
    pub fn parse(s: &str) -> Option<Self> {
        Stage::ALL.into_iter().find(|st| st.as_str() == s)
    }
}

/// One animal of the roster seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnimalConfig {
    /// Ear tag number as read by the RFID reader.
    pub tag: u64,
    pub name: String,
    pub class: AnimalClass,
    pub stage: Stage,
    pub body_weight_kg: f64,
    /// Feeding profile name (pellet class, baffle height, expected rate) in the PLC config.
    pub profile: String,
    /// Explicit daily allowance, g as fed; computed from the dry-matter table if absent.
    #[serde(default)]
    pub daily_allowance_g: Option<f64>,
    /// The program's ration per feed (`[[animal]] ration_g`), g as fed. Not a key of
    /// `[[ledger.animal]]`: the station file's parse takes it from the program's roster, so
    /// that the ledger keeps each animal's ration and the start names a changed one.
    #[serde(skip)]
    pub ration_g: Option<f64>,
}

/// Parses "HH:MM" (24 h) into hours and minutes.
pub fn parse_hhmm(s: &str) -> Option<(i8, i8)> {
    let (h, m) = s.split_once(':')?;
    // Two digits each: `i8` parsing alone takes a sign, so "+1:05" read as 01:05.
    let digits = |p: &str| p.len() == 2 && p.bytes().all(|b| b.is_ascii_digit());
    if !digits(h) || !digits(m) {
        return None;
    }
    let h: i8 = h.parse().ok()?;
    let m: i8 = m.parse().ok()?;
    ((0..24).contains(&h) && (0..60).contains(&m)).then_some((h, m))
}

fn minutes(hm: (i8, i8)) -> i32 {
    i32::from(hm.0) * 60 + i32::from(hm.1)
}

/// True if minute-of-day `t` lies in [start, end) of a window, which may cross midnight.
pub(crate) fn in_window_minutes(start: i32, end: i32, t: i32) -> bool {
    if start < end {
        (start..end).contains(&t)
    } else {
        t >= start || t < end
    }
}

impl LedgerConfig {
    /// Every problem of the configuration, each naming its field. Empty when valid.
    pub fn validate(&self) -> Vec<String> {
        let mut errs = Vec::new();
        let mut bad = |field: &str, msg: String| errs.push(format!("ledger.{field}: {msg}"));
        if self.path.as_os_str().is_empty() {
            bad("path", "must name the database file".into());
        }
        if !(1..=QUEUE_CAPACITY_MAX).contains(&self.queue_capacity) {
            bad(
                "queue_capacity",
                format!(
                    "{} must be in 1..={QUEUE_CAPACITY_MAX} (requests; the queue is allocated at start)",
                    self.queue_capacity
                ),
            );
        }
        if jiff::tz::TimeZone::get(&self.time_zone).is_err() {
            bad(
                "time_zone",
                format!("{:?} is not an IANA time zone name", self.time_zone),
            );
        }
        let reset = parse_hhmm(&self.day_reset_local);
        if reset.is_none() {
            bad(
                "day_reset_local",
                format!("{:?} is not a 24 h \"HH:MM\" time", self.day_reset_local),
            );
        }
        if !(self.feed_dry_matter_pct > 0.0 && self.feed_dry_matter_pct <= 100.0) {
            bad(
                "feed_dry_matter_pct",
                format!("{} must be in (0, 100]", self.feed_dry_matter_pct),
            );
        }
        if !(self.pellet_share_of_dm_pct > 0.0 && self.pellet_share_of_dm_pct <= 100.0) {
            bad(
                "pellet_share_of_dm_pct",
                format!("{} must be in (0, 100]", self.pellet_share_of_dm_pct),
            );
        }
        if !(self.min_meal_g.is_finite() && self.min_meal_g >= 0.0) {
            bad("min_meal_g", format!("{} must be >= 0", self.min_meal_g));
        }
        if !(0.0..=100.0).contains(&self.carry_over_pct) {
            bad(
                "carry_over_pct",
                format!("{} must be in [0, 100]", self.carry_over_pct),
            );
        }
        if let Some(m) = self.carry_over_max_g
            && !(m.is_finite() && m >= 0.0)
        {
            bad("carry_over_max_g", format!("{m} must be >= 0"));
        }
        if self.meals.is_empty() {
            bad(
                "meal",
                "at least one [[ledger.meal]] window is needed".into(),
            );
        }
        let mut spans: Vec<(usize, i32, i32)> = Vec::new();
        let mut share_sum = 0.0;
        for (i, m) in self.meals.iter().enumerate() {
            let f = |x: &str| format!("meal[{i}].{x}");
            if m.name.trim().is_empty() {
                bad(&f("name"), "must not be empty".into());
            }
            let s = parse_hhmm(&m.start_local);
            let e = parse_hhmm(&m.end_local);
            if s.is_none() {
                bad(
                    &f("start_local"),
                    format!("{:?} is not a 24 h \"HH:MM\" time", m.start_local),
                );
            }
            if e.is_none() {
                bad(
                    &f("end_local"),
                    format!("{:?} is not a 24 h \"HH:MM\" time", m.end_local),
                );
            }
            if !(m.share_pct > 0.0 && m.share_pct <= 100.0) {
                bad(
                    &f("share_pct"),
                    format!("{} must be in (0, 100]", m.share_pct),
                );
            }
            share_sum += m.share_pct;
            if let (Some(s), Some(e)) = (s, e) {
                let (s, e) = (minutes(s), minutes(e));
                if s == e {
                    // The whole feeding day, from the reset to the next: only from the reset
                    // (elsewhere it would contain it) and only as the one window.
                    let whole_day = reset.is_some_and(|r| minutes(r) == s) && self.meals.len() == 1;
                    if !whole_day {
                        bad(
                            &f("end_local"),
                            format!(
                                "a window must not be empty (start = end); start and end both at \
                                 the daily reset {} make the one window of the whole day",
                                self.day_reset_local
                            ),
                        );
                        continue;
                    }
                }
                if let Some(r) = reset {
                    let r = minutes(r);
                    if r != s && in_window_minutes(s, e, r) {
                        bad(
                            &f("start_local"),
                            format!(
                                "window {}-{} contains the daily reset {}; a meal must lie within one feeding day",
                                m.start_local, m.end_local, self.day_reset_local
                            ),
                        );
                    }
                }
                for &(j, s2, e2) in &spans {
                    if in_window_minutes(s, e, s2) || in_window_minutes(s2, e2, s) {
                        bad(
                            &f("start_local"),
                            format!("window overlaps meal[{j}] ({})", self.meals[j].name),
                        );
                    }
                }
                spans.push((i, s, e));
            }
        }
        if !self.meals.is_empty() && (share_sum - 100.0).abs() > 1e-6 {
            bad(
                "meal",
                format!("share_pct of the windows adds up to {share_sum}, not 100"),
            );
        }
        errs.extend(self.seed_problems());
        errs
    }

    /// The roster seed as the station file wrote it: `[[ledger.animal]]` unless
    /// [`LedgerConfig::seed_from_program_roster`] gave it the program's `[[animal]]`.
    pub fn seed_source(&self) -> SeedSource {
        self.seed_source
    }

    /// Takes the program's roster as the roster seed: entry `i` is the station file's
    /// `animal[i]`, and every problem of it is named so (`animal[1].body_weight_kg`).
    pub fn seed_from_program_roster(&mut self, animals: Vec<AnimalConfig>) {
        self.animals = animals;
        self.seed_source = SeedSource::ProgramRoster;
    }

    /// Every problem of the roster seed, each at its field ([`SeedSource::field`]). Of a
    /// seed taken from the program's roster, the tag, name and profile are the program's
    /// and checked with its roster (duplicates, an unknown profile), not again here.
    fn seed_problems(&self) -> Vec<String> {
        let mut errs = Vec::new();
        let own = self.seed_source == SeedSource::LedgerAnimal;
        let mut seen = std::collections::HashSet::new();
        for (i, a) in self.animals.iter().enumerate() {
            let field = |x: &str| self.seed_source.field(i, x);
            let mut bad = |field: String, msg: String| errs.push(format!("{field}: {msg}"));
            if own && !seen.insert(a.tag) {
                bad(field("tag"), format!("tag {} appears twice", a.tag));
            }
            if a.tag > i64::MAX as u64 {
                bad(
                    field("tag"),
                    format!("{} does not fit the ledger (max 2^63-1)", a.tag),
                );
            }
            if own {
                if a.name.trim().is_empty() {
                    bad(field("name"), "must not be empty".into());
                } else if let Some(j) = self.animals[..i].iter().position(|b| b.name == a.name) {
                    bad(
                        field("name"),
                        format!(
                            "duplicate name {:?}: animal[{j}] (tag {}) has it too (tag {})",
                            a.name, self.animals[j].tag, a.tag
                        ),
                    );
                }
                if a.profile.trim().is_empty() {
                    bad(field("profile"), "must not be empty".into());
                }
            }
            if !(a.body_weight_kg.is_finite() && a.body_weight_kg > 0.0 && a.body_weight_kg < 300.0)
            {
                bad(
                    field("body_weight_kg"),
                    format!("{} must be in (0, 300)", a.body_weight_kg),
                );
            }
            if let Some(g) = a.daily_allowance_g
                && !(g.is_finite() && g >= 0.0)
            {
                bad(field("daily_allowance_g"), format!("{g} must be >= 0"));
            }
        }
        errs
    }

    /// Differences between the ledger's roster seed and the program's roster, given as
    /// (tag, name, profile) in the program's order (`animal[j]`): tags on one and not the
    /// other, and names or profiles that disagree. A feed is recorded under the program's
    /// name and reported under the ledger's, so the two must agree. A seed taken from the
    /// program's roster ([`SeedSource::ProgramRoster`]) agrees with it by construction.
    pub fn roster_mismatches<'a>(
        &self,
        program: impl IntoIterator<Item = (u64, &'a str, &'a str)>,
    ) -> Vec<String> {
        let program: Vec<(u64, &str, &str)> = program.into_iter().collect();
        let mut out = Vec::new();
        for (i, a) in self.animals.iter().enumerate() {
            let Some((j, &(_, name, profile))) =
                program.iter().enumerate().find(|(_, p)| p.0 == a.tag)
            else {
                out.push(format!(
                    "ledger.animal[{i}].tag: {} is not on the program's roster",
                    a.tag
                ));
                continue;
            };
            if name != a.name {
                out.push(format!(
                    "ledger.animal[{i}].name: {:?} for tag {}, but animal[{j}] of the program's \
                     roster names it {name:?} (its feeds would be recorded under one name and \
                     reported under the other)",
                    a.name, a.tag
                ));
            }
            if profile != a.profile {
                out.push(format!(
                    "ledger.animal[{i}].profile: {:?}, but the program's roster says {profile:?}",
                    a.profile
                ));
            }
        }
        for (t, _, _) in &program {
            if !self.animals.iter().any(|a| a.tag == *t) {
                out.push(format!(
                    "ledger.animal: tag {t} of the program's roster has no ledger entry (its visits will be refused)"
                ));
            }
        }
        out
    }

    /// Animals whose allowance, or its share in a meal window, is below `min_meal_g` even
    /// with the most carry-over it can get: the ledger would refuse them at every visit
    /// (or in that window), as it refuses a roster ration below the minimum. An allowance
    /// of 0 (an animal not to be fed) is not a problem. And explicit allowances above what
    /// the animal can eat ([`drymatter::most_eaten_g_per_day`]: twice the dry-matter
    /// table's highest intake for its body weight): a typo (80000 g for a 15.2 kg lamb
    /// passed before session 57), with which the allowance limits nothing. Empty when the
    /// configuration has problems of its own ([`LedgerConfig::validate`]).
    ///
    /// The station file's check only: [`LedgerConfig::validate`] also runs on the
    /// configuration an existing ledger saved (the reports read their rules from it), which
    /// a bound added later must not make unreadable.
    pub fn allowance_problems(&self) -> Vec<String> {
        let Ok(rules) = self.rules() else {
            return Vec::new();
        };
        let min = self.min_meal_g;
        let mut out = Vec::new();
        for (i, a) in self.animals.iter().enumerate() {
            if let Some(g) = a.daily_allowance_g {
                let most = drymatter::most_eaten_g_per_day(a.body_weight_kg, rules.dry_matter_frac);
                if g > most {
                    let table = drymatter::as_fed_g_per_day(
                        a.stage,
                        a.body_weight_kg,
                        rules.pellet_share,
                        rules.dry_matter_frac,
                    );
                    out.push(format!(
                        "{}: {g} g is more than {most:.0} g, the most a sheep of {} kg is taken \
                         to eat in a day ({} times the dry-matter table's highest intake, {} % \
                         of body weight, as fed at {} % dry matter; the table gives {table:.0} g \
                         for {}): a value in the wrong unit, or a digit too many?",
                        self.seed_source.field(i, "daily_allowance_g"),
                        a.body_weight_kg,
                        drymatter::MOST_EATEN_FACTOR,
                        drymatter::highest_dm_pct(),
                        self.feed_dry_matter_pct,
                        a.stage.as_str(),
                    ));
                    continue;
                }
            }
            // As the policy computes it: explicit, or from the dry-matter table.
            let base = rules.daily_allowance_g(&crate::store::RosterEntry::from_config(a, 0));
            if base <= 0.0 {
                continue;
            }
            // A day it was not fed carries over at most this much into the next.
            let most = base + rules.carry_over_g(base, 0.0);
            let (field, what) = match a.daily_allowance_g {
                Some(_) => ("daily_allowance_g", format!("{base} g")),
                None => (
                    "body_weight_kg",
                    format!(
                        "the allowance from the dry-matter table ({base:.0} g for {} at {} kg)",
                        a.stage.as_str(),
                        a.body_weight_kg
                    ),
                ),
            };
            if most < min {
                out.push(format!(
                    "{}: {what} is below ledger.min_meal_g ({min} g): {:?} (tag {}) would be \
                     refused at every visit",
                    self.seed_source.field(i, field),
                    a.name,
                    a.tag
                ));
                continue;
            }
            for (j, m) in self.meals.iter().enumerate() {
                let share = most * m.share_pct / 100.0;
                if share < min {
                    out.push(format!(
                        "ledger.meal[{j}].share_pct: {}% of {what} of {:?} (tag {}) is {share:.0} \
                         g, below ledger.min_meal_g ({min} g): the animal would be refused in \
                         meal {:?} at every visit",
                        m.share_pct, a.name, a.tag, m.name
                    ));
                }
            }
        }
        out
    }

    /// The resolved rules, or every validation error.
    pub fn rules(&self) -> Result<Rules, LedgerError> {
        let errs = self.validate();
        if !errs.is_empty() {
            return Err(LedgerError::Config(errs));
        }
        let tz = jiff::tz::TimeZone::get(&self.time_zone)
            .map_err(|e| LedgerError::Config(vec![format!("ledger.time_zone: {e}")]))?;
        let time = |s: &str, field: String| {
            let (h, m) = parse_hhmm(s)
                .ok_or_else(|| LedgerError::Config(vec![format!("{field}: bad time {s:?}")]))?;
            jiff::civil::Time::new(h, m, 0, 0)
                .map_err(|e| LedgerError::Config(vec![format!("{field}: {e}")]))
        };
        let reset = time(&self.day_reset_local, "ledger.day_reset_local".into())?;
        let mut windows = Vec::new();
        for (i, m) in self.meals.iter().enumerate() {
            windows.push(Window {
                name: m.name.clone(),
                start: time(&m.start_local, format!("ledger.meal[{i}].start_local"))?,
                end: time(&m.end_local, format!("ledger.meal[{i}].end_local"))?,
                share: m.share_pct / 100.0,
            });
        }
        Ok(Rules {
            tz,
            reset,
            windows,
            min_meal_g: self.min_meal_g,
            carry_over_frac: self.carry_over_pct / 100.0,
            carry_over_max_g: self.carry_over_max_g,
            dry_matter_frac: self.feed_dry_matter_pct / 100.0,
            pellet_share: self.pellet_share_of_dm_pct / 100.0,
        })
    }
}
