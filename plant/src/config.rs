//! The `[plant]` section: every physical effect of the simulated station and its size.

use rates::RateCurve;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// An animal of the simulated world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Animal {
    /// The ear tag number its reader frame carries.
    pub tag: u64,
    /// The pellet class the hopper holds when this animal feeds.
    pub pellet_class: String,
    /// Its tag reads with a failing check (a damaged tag).
    #[serde(default)]
    pub bad_check: bool,
}

/// Something the operator does or a fault that happens at a given time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "action", rename_all = "snake_case", deny_unknown_fields)]
pub enum ScriptAction {
    PressEstop,
    ReleaseEstop,
    /// A 200 ms press of the reset button.
    PressReset,
    AutoMode {
        on: bool,
    },
    JogUp {
        on: bool,
    },
    JogDown {
        on: bool,
    },
    /// The drive raises an alarm code.
    ServoAlarm {
        code: u16,
    },
    /// The reader stops answering for a while.
    ReaderOffline {
        for_s: f64,
    },
    /// The next animal arrives now.
    ArriveNow,
    /// The animal at the station leaves now (one that walks off mid-feed).
    LeaveNow,
    /// The hopper runs empty.
    EmptyHopper,
    /// A pellet jams under the baffle: it cannot close below `at_mm`.
    JamBaffle {
        at_mm: f64,
    },
    /// The jam clears.
    ClearJam,
    /// The load cell freezes at its current reading (a broken cable, a mechanical stop).
    StickLoadCell,
    /// Something else lands in the trough (a handful of feed from the farmer, a stone).
    AddToTrough {
        grams: f64,
    },
}

/// A scripted action.
///
/// Read through [`ScriptStep::try_from`] rather than serde's `deny_unknown_fields`, which
/// does not work with `flatten`: on the step it refused every key of the action (`action`
/// itself included), and on the action it lets unit actions take any key.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "BTreeMap<String, toml::Value>")]
pub struct ScriptStep {
    pub at_s: f64,
    #[serde(flatten)]
    pub action: ScriptAction,
}

impl TryFrom<BTreeMap<String, toml::Value>> for ScriptStep {
    type Error = String;

    /// `at_s`, then the action from the other keys; a key the action does not have is an
    /// error (the action written back must hold every key that was read).
    fn try_from(mut keys: BTreeMap<String, toml::Value>) -> Result<Self, String> {
        let at_s = match keys.remove("at_s") {
            Some(toml::Value::Float(f)) => f,
            Some(toml::Value::Integer(i)) => i as f64,
            Some(v) => return Err(format!("at_s: expected seconds, got {v}")),
            None => return Err("missing field `at_s`".into()),
        };
        let table: toml::Table = keys.into_iter().collect();
        let action: ScriptAction = toml::Value::Table(table.clone())
            .try_into()
            .map_err(|e: toml::de::Error| e.message().trim().to_string())?;
        let known = toml::Value::try_from(&action).map_err(|e| e.to_string())?;
        if let Some(k) = table
            .keys()
            .find(|k| known.as_table().is_none_or(|t| !t.contains_key(*k)))
        {
            let name = known.get("action").and_then(|a| a.as_str()).unwrap_or("?");
            return Err(format!("unknown field `{k}` for action `{name}`"));
        }
        Ok(ScriptStep { at_s, action })
    }
}

/// The simulated station's parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantConfig {
    /// Seed of every random draw.
    pub seed: u64,
    /// The plant's own rate table file; `None` = the paper's table. A relative path is in
    /// `base_dir`.
    pub rates_file: Option<String>,
    /// Where a relative `rates_file` is: the station file's directory, as for
    /// `feed.rates_file` (set by the station's configuration, not a `[plant]` key); `None`:
    /// the current directory.
    #[serde(skip)]
    pub base_dir: Option<std::path::PathBuf>,
    /// The rate table as [`PlantConfig::load_rates`] read and checked it (not a `[plant]`
    /// key), so that [`crate::Plant::new`] does not read the file a second time.
    #[serde(skip)]
    pub table_read: TableRead,
    /// Slope of the hopper floor, degrees (selects the table rows).
    pub slope_deg: f64,
    /// Multiplies the plant's rates per class (the real hopper differs from the model).
    pub rate_scale: BTreeMap<String, f64>,
    /// Relative SD of the flow rate from feed to feed.
    pub flow_sd_rel: f64,
    /// Below this hopper content the rate falls off (head dependence), g; 0 = never.
    pub low_fill_g: f64,
    /// Relative rate loss as the hopper empties below `low_fill_g`.
    pub low_fill_rate_drop: f64,
    /// Time feed falls from the gate to the trough, s.
    pub in_flight_delay_s: f64,
    /// Servo gear backlash (dead band on reversal), mm.
    pub backlash_mm: f64,
    /// Servo scaling.
    pub pulses_per_mm: f64,
    /// In-position window of the drive, pulses.
    pub in_position_window_pulses: u32,
    /// The drive's following-error limit, pulses: when its position command and the motor
    /// differ by more (the baffle blocked by a jam, the seat or the end stop), the drive
    /// raises [`plc::image::DRIVE_ALARM_ERROR_EXCESSIVE`] (MR-J's AL.52) and turns the
    /// servo off. Must be above `in_position_window_pulses`. Default
    /// [`FOLLOWING_ERROR_LIMIT_PULSES`].
    pub following_error_limit_pulses: u32,
    /// Height at which the upper limit switch trips, mm.
    pub upper_limit_mm: f64,
    /// The mechanical end stop, a little above the upper limit switch, mm: the baffle stops
    /// there whatever the drive is commanded (the motor stalls, the drive's command runs on
    /// and it does not come into position). Must be above `upper_limit_mm`; unset,
    /// [`END_STOP_ABOVE_LIMIT_MM`] above it ([`PlantConfig::end_stop_mm`]), so a plant file
    /// written before the end stop existed loads whatever its limit.
    pub end_stop_mm: Option<f64>,
    /// The home switch is made below this height, mm.
    pub home_switch_mm: f64,
    /// Where the baffle is at power-up, mm.
    pub start_position_mm: f64,
    /// Hopper content at start and after a refill, g.
    pub hopper_fill_g: f64,
    /// The bin level sensor reports empty below this, g.
    pub bin_empty_below_g: f64,
    /// A technician refills an empty hopper after this long, s; negative = never.
    pub refill_after_s: f64,
    /// The trough has a load cell.
    pub load_cell: bool,
    /// Load cell noise, SD in g (white, one draw per conversion).
    pub load_cell_noise_g: f64,
    /// The load cell's conversion rate, Hz: the amplifier converts at this rate and holds
    /// its reading in between, whatever the plant's step. Default [`LOAD_CELL_RATE_HZ`].
    pub load_cell_rate_hz: f64,
    /// Load cell resolution (display step), g; 0 = continuous.
    pub load_cell_resolution_g: f64,
    /// Load cell settling: first-order time constant, s; 0 = instant.
    pub load_cell_tau_s: f64,
    /// The reading counts as stable once the means over the two halves of
    /// `load_cell_stable_window_s` differ by less than this, g.
    pub load_cell_stable_band_g: f64,
    /// The load cell's stability window, s: its two halves' means (over time, whatever the
    /// step) are compared against `load_cell_stable_band_g`.
    pub load_cell_stable_window_s: f64,
    /// No flow below this gap, mm, whatever the rate curve says (0 = the curve's own).
    pub min_gap_mm: f64,
    /// The animals that visit (the daemon fills it from the roster when empty).
    pub animals: Vec<Animal>,
    /// Visit in random order (else round robin).
    pub random_order: bool,
    /// Mean time between visits, s (exponential).
    pub mean_interarrival_s: f64,
    /// First arrival time, s (else drawn).
    pub first_arrival_s: Option<f64>,
    /// How long an animal stays at the entrance, s.
    pub dwell_s: f64,
    /// Delay from arrival to the first tag frame, s.
    pub read_delay_s: f64,
    /// The reader repeats the frame this often while the animal stays, s.
    pub read_interval_s: f64,
    /// The selector starts in automatic.
    pub auto_mode: bool,
    /// Scripted operator actions and faults, by time.
    pub script: Vec<ScriptStep>,
}

impl Default for PlantConfig {
    fn default() -> Self {
        PlantConfig {
            seed: 1,
            rates_file: None,
            base_dir: None,
            table_read: TableRead::default(),
            slope_deg: 63.0,
            rate_scale: BTreeMap::new(),
            flow_sd_rel: 0.0,
            low_fill_g: 0.0,
            low_fill_rate_drop: 0.0,
            in_flight_delay_s: 0.0,
            backlash_mm: 0.0,
            pulses_per_mm: 100.0,
            in_position_window_pulses: 5,
            following_error_limit_pulses: FOLLOWING_ERROR_LIMIT_PULSES,
            upper_limit_mm: 40.0,
            end_stop_mm: None,
            home_switch_mm: 0.3,
            start_position_mm: 2.0,
            hopper_fill_g: 26000.0,
            bin_empty_below_g: 300.0,
            refill_after_s: 30.0,
            load_cell: true,
            load_cell_noise_g: 0.0,
            load_cell_rate_hz: LOAD_CELL_RATE_HZ,
            load_cell_resolution_g: 0.0,
            load_cell_tau_s: 0.0,
            load_cell_stable_band_g: 0.5,
            load_cell_stable_window_s: 0.1,
            min_gap_mm: 0.0,
            animals: Vec::new(),
            random_order: false,
            mean_interarrival_s: 20.0,
            first_arrival_s: Some(5.0),
            dwell_s: 8.0,
            read_delay_s: 0.3,
            read_interval_s: 0.5,
            auto_mode: true,
            script: Vec::new(),
        }
    }
}

/// The load cell's conversion rate when a plant file does not say, Hz. 1 kHz: the rate of the
/// fast weighing transmitters that dosing and filling controllers use, and one conversion per
/// 1 ms scan, the rate the program's gravimetric close (its preact and matched filter), its
/// tests and the accuracy benchmark were made for: at 1 ms steps a conversion falls on
/// every step's end, so the plant reads as it did with a draw per step (the benchmark's
/// figures are unchanged). A slower amplifier (10 or 80 Hz, the common sigma-delta rates)
/// shows the trough up to a conversion late: with `load_cell_rate_hz = 80` the gravimetric
/// benchmark's error after ten feeds goes from 0.096 % to 0.600 % on its seed and from
/// 0.077 % to 0.164 % on the median of seeds 1-3, at 200 Hz to 0.105 % and 0.098 %
/// (session 52; since session 53 the program samples only new conversions: 0.126 % and
/// 0.117 % at 80 Hz, 0.092 % and 0.096 % at 200 Hz, README.md). A plant stepped coarser than a conversion shows only each step's last
/// conversion, so at this default the noise the program sees is the cell's for steps up
/// to 1 ms; a plant file that steps coarser sets a slower cell.
pub const LOAD_CELL_RATE_HZ: f64 = 1000.0;

/// The drive's following-error limit when a plant file does not say, pulses (1 mm at the
/// default 100 pulses/mm). The model's motor follows its command exactly unless the baffle
/// is blocked, so a move that nothing blocks has no following error at all, whatever its
/// speed (a real drive lags by its speed over its position loop gain, which its limit must
/// clear; this one has no lag to clear). The limit is 20 times the in-position window (5
/// pulses), so a drive standing in position is far from it, and below a pellet's diameter
/// (several mm), so a pellet jammed under the closing gate trips it: at the 200 mm/s close
/// the error grows past 1 mm within 5 ms of the stall, long before the program's move
/// time-out (1 s). A jam lower than 1 mm (a pellet crushed flat) still ends in the time-out.
pub const FOLLOWING_ERROR_LIMIT_PULSES: u32 = 100;

/// How far above the upper limit switch the mechanical end stop is when a plant file does
/// not say, mm.
pub const END_STOP_ABOVE_LIMIT_MM: f64 = 2.0;

impl PlantConfig {
    /// The mechanical end stop, mm: `end_stop_mm`, else [`END_STOP_ABOVE_LIMIT_MM`] above the
    /// upper limit switch.
    pub fn end_stop_mm(&self) -> f64 {
        self.end_stop_mm
            .unwrap_or(self.upper_limit_mm + END_STOP_ABOVE_LIMIT_MM)
    }

    /// Problems with the values, each naming its field.
    pub fn validate(&self) -> Vec<String> {
        let mut p = Vec::new();
        let mut pos = |name: &str, v: f64| {
            if !(v.is_finite() && v > 0.0) {
                p.push(format!("plant.{name}: must be a positive number, got {v}"));
            }
        };
        pos("pulses_per_mm", self.pulses_per_mm);
        pos("upper_limit_mm", self.upper_limit_mm);
        if let Some(e) = self.end_stop_mm {
            pos("end_stop_mm", e);
        }
        pos("home_switch_mm", self.home_switch_mm);
        pos("dwell_s", self.dwell_s);
        pos("read_interval_s", self.read_interval_s);
        pos("mean_interarrival_s", self.mean_interarrival_s);
        pos("load_cell_stable_window_s", self.load_cell_stable_window_s);
        pos("load_cell_rate_hz", self.load_cell_rate_hz);
        let mut nonneg = |name: &str, v: f64| {
            if !(v.is_finite() && v >= 0.0) {
                p.push(format!("plant.{name}: must be >= 0, got {v}"));
            }
        };
        nonneg("flow_sd_rel", self.flow_sd_rel);
        nonneg("low_fill_g", self.low_fill_g);
        nonneg("in_flight_delay_s", self.in_flight_delay_s);
        nonneg("backlash_mm", self.backlash_mm);
        nonneg("start_position_mm", self.start_position_mm);
        nonneg("hopper_fill_g", self.hopper_fill_g);
        nonneg("bin_empty_below_g", self.bin_empty_below_g);
        nonneg("read_delay_s", self.read_delay_s);
        nonneg("load_cell_noise_g", self.load_cell_noise_g);
        nonneg("load_cell_resolution_g", self.load_cell_resolution_g);
        nonneg("load_cell_tau_s", self.load_cell_tau_s);
        nonneg("load_cell_stable_band_g", self.load_cell_stable_band_g);
        nonneg("min_gap_mm", self.min_gap_mm);
        if !(0.0..=1.0).contains(&self.low_fill_rate_drop) {
            p.push(format!(
                "plant.low_fill_rate_drop: must be within 0..=1, got {}",
                self.low_fill_rate_drop
            ));
        }
        for (k, v) in &self.rate_scale {
            if !(v.is_finite() && *v > 0.0) {
                p.push(format!("plant.rate_scale.{k}: must be positive, got {v}"));
            }
        }
        if self.following_error_limit_pulses <= self.in_position_window_pulses {
            p.push(format!(
                "plant.following_error_limit_pulses: must be above in_position_window_pulses \
                 ({}): a drive in position would be in alarm, got {}",
                self.in_position_window_pulses, self.following_error_limit_pulses
            ));
        }
        if self.start_position_mm >= self.upper_limit_mm {
            p.push("plant.start_position_mm: must be below upper_limit_mm".into());
        }
        if let Some(e) = self.end_stop_mm.filter(|e| e.is_finite())
            && e <= self.upper_limit_mm
        {
            p.push(format!(
                "plant.end_stop_mm: must be above upper_limit_mm ({}): the mechanical end stop \
                 is beyond the upper limit switch, got {e}",
                self.upper_limit_mm
            ));
        }
        if self.home_switch_mm >= self.upper_limit_mm {
            p.push(format!(
                "plant.home_switch_mm: must be below upper_limit_mm ({}), got {}",
                self.upper_limit_mm, self.home_switch_mm
            ));
        }
        if self.bin_empty_below_g > self.hopper_fill_g {
            p.push(format!(
                "plant.bin_empty_below_g: must be at most hopper_fill_g ({}): a full hopper \
                 would read empty, got {}",
                self.hopper_fill_g, self.bin_empty_below_g
            ));
        }
        if self.refill_after_s.is_nan() {
            p.push("plant.refill_after_s: must be a number (negative: never), got NaN".into());
        }
        if let Some(t) = self.first_arrival_s
            && !(t.is_finite() && t >= 0.0)
        {
            p.push(format!("plant.first_arrival_s: must be >= 0, got {t}"));
        }
        for (i, s) in self.script.iter().enumerate() {
            if !s.at_s.is_finite() {
                p.push(format!(
                    "plant.script[{i}].at_s: must be a number of seconds, got {}",
                    s.at_s
                ));
            }
        }
        for w in self.script.windows(2) {
            if w[1].at_s < w[0].at_s {
                p.push(format!(
                    "plant.script: steps must be in time order ({} s after {} s)",
                    w[1].at_s, w[0].at_s
                ));
            }
        }
        p
    }

    /// Where `rates_file` is: a relative path is taken in `base_dir`.
    pub fn rates_path(&self) -> Option<std::path::PathBuf> {
        let f = std::path::Path::new(self.rates_file.as_ref()?);
        Some(match &self.base_dir {
            Some(b) if f.is_relative() => b.join(f),
            _ => f.to_path_buf(),
        })
    }

    /// The plant's rate table: the one [`PlantConfig::load_rates`] kept, if it was read from
    /// the file `rates_file` names now, else read afresh.
    pub fn rate_table(&self) -> Result<rates::RateTable, rates::RateError> {
        let path = self.rates_path();
        if let Some((from, table)) = &self.table_read.0
            && *from == path
        {
            return Ok(table.clone());
        }
        match path {
            Some(path) => rates::RateTable::load(&path),
            None => Ok(rates::RateTable::paper()),
        }
    }

    /// The plant's rate curve of every class of `table`: its rows at `slope_deg`, scaled by
    /// the class's `rate_scale`.
    pub fn curves(
        &self,
        table: &rates::RateTable,
    ) -> Result<BTreeMap<String, RateCurve>, rates::RateError> {
        let mut curves = BTreeMap::new();
        for class in table.classes() {
            let curve = table.curve(&class, self.slope_deg)?;
            let scale = self.rate_scale.get(&class).copied().unwrap_or(1.0);
            let h = curve.points()[0].0;
            let r = curve.rate_g_per_s(h) * scale;
            curves.insert(class, curve.scaled_to(h, r));
        }
        Ok(curves)
    }

    /// Reads the rate table and checks that it has a curve for every class at `slope_deg`;
    /// keeps it for [`crate::Plant::new`]. A problem names its field (`plant.rates_file`,
    /// `plant.slope_deg`), as those of [`PlantConfig::validate`] do; a table with several
    /// bad entries gives one line per entry, each with the field.
    pub fn load_rates(&mut self) -> Result<(), String> {
        self.table_read = TableRead::default();
        let table = self.rate_table().map_err(|e| match e {
            rates::RateError::BadEntries(all) => all
                .iter()
                .map(|e| format!("plant.rates_file: {e}"))
                .collect::<Vec<_>>()
                .join("\n"),
            e => format!("plant.rates_file: {e}"),
        })?;
        if let Err(e) = self.curves(&table) {
            let which = match self.rates_path() {
                Some(p) => p.display().to_string(),
                None => "the paper's table (no plant.rates_file)".to_string(),
            };
            return Err(format!("plant.slope_deg: {e} in {which}"));
        }
        self.table_read = TableRead(Some((self.rates_path(), table)));
        Ok(())
    }
}

/// A rate table read by [`PlantConfig::load_rates`], with the path it was read from (`None`:
/// the embedded paper table). A cache, not configuration: it compares equal to any other,
/// so that a configuration equals itself written out and read back.
#[derive(Debug, Clone, Default)]
pub struct TableRead(Option<(Option<std::path::PathBuf>, rates::RateTable)>);

impl PartialEq for TableRead {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `load_rates` names the field of each problem: the file (`plant.rates_file`) or a
    /// slope with no rows in the table (`plant.slope_deg`, naming the table). The old code
    /// had no such check: both surfaced only as `Plant::new`'s `plant rate table: ...`.
    #[test]
    fn load_rates_names_the_field_of_each_problem() {
        let mut cfg = PlantConfig {
            rates_file: Some("/nonexistent/plant-rates.toml".into()),
            ..PlantConfig::default()
        };
        let e = cfg.load_rates().unwrap_err();
        assert!(
            e.starts_with("plant.rates_file: /nonexistent/plant-rates.toml: cannot read: "),
            "{e}"
        );
        cfg.rates_file = None;
        cfg.slope_deg = 30.0;
        assert_eq!(
            cfg.load_rates().unwrap_err(),
            "plant.slope_deg: rate table has no flowing entry for class A at slope 30 deg in \
             the paper's table (no plant.rates_file)"
        );
        cfg.slope_deg = 63.0;
        cfg.load_rates().unwrap();
        assert_eq!(cfg.rate_table().unwrap(), rates::RateTable::paper());
        // Two bad entries: a line each, each with the field.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("two-bad.toml");
        let bad = rates::PAPER_TOML
            .replacen("rate_g_per_s = 625.3", "rate_g_per_s = -1.0", 1)
            .replacen("replicates = 3", "replicates = 0", 1);
        std::fs::write(&path, bad).unwrap();
        cfg.rates_file = Some(path.display().to_string());
        let e = cfg.load_rates().unwrap_err();
        let lines: Vec<&str> = e.lines().collect();
        assert_eq!(lines.len(), 2, "{e}");
        assert!(
            lines.iter().all(|l| l.starts_with("plant.rates_file: ")),
            "{e}"
        );
    }
}
