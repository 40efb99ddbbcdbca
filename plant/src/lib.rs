//! The simulated station: a physical model of the hopper, baffle servo, trough load cell,
//! sheep with tags and the operator's buttons, used by `config/sim.toml`, by tests, by the
//! device simulators and by benchmarks.
//!
//! The plant is stepped in time (`step(dt)`), deterministic for a given seed, and exposes a
//! device-level API: what a servo drive, an RFID reader, a digital I/O module and a load cell
//! would report or accept. [`Plant::read_inputs`] / [`Plant::apply_outputs`] connect it
//! directly to a process image when no field bus is in between.
//!
//! Physics kept on purpose (and what it leaves out):
//! - the servo drive follows a velocity-limited, acceleration-limited trajectory to each
//!   commanded target, re-planning from its current speed; its position counter is zero at
//!   power-up wherever the baffle is, until a home run finds the home switch;
//! - the baffle stops on its seat, on a jammed pellet and at the mechanical end stop above
//!   the upper limit switch: the motor stalls there while the drive's command runs on, and
//!   the drive reports the motor's position, not in position (a following error);
//! - the hopper flows at its own rate curve (the rate table, optionally scaled per class) at
//!   the momentary gap, so feed flows during the stroke; fill level drops and the bin sensor
//!   reports empty below a threshold;
//! - the load cell reads the trough's mass; each animal eats its trough empty before it leaves.
//!   Its amplifier converts at a fixed rate (`load_cell_rate_hz`), each conversion the lagged
//!   signal at its instant plus one noise draw, and holds the reading between
//!   conversions, so the noise the program sees does not depend on the step. Its stable flag
//!   compares the time-weighted means of the two halves of a window given in seconds, so a
//!   signal reads stable at the same time whatever the step.
//!
//! Feed-to-feed variation, in-flight mass, backlash and load-cell noise are configured in
//! [`PlantConfig`] and default to off, so tests can switch one effect on at a time.

pub mod config;
mod rng;
mod servo;

pub use config::{Animal, PlantConfig, ScriptAction, ScriptStep, TableRead};
pub use servo::ServoModel;

use plc::image::{
    DigitalInput, DigitalOutput, InputImage, OutputImage, ScaleInput, ServoCommand, ServoFeedback,
    TagInput,
};
use rates::RateCurve;
use rng::{Rng, Stream};
use std::collections::BTreeMap;

/// Errors building a plant.
#[derive(Debug, thiserror::Error)]
pub enum PlantError {
    #[error("plant: {0}")]
    Config(String),
    /// The message carries the table's error, so it is not also the `source` (a caller
    /// printing the chain, as `main` does with `{:#}`, printed it twice).
    #[error("plant rate table: {0}")]
    Rates(rates::RateError),
}

impl From<rates::RateError> for PlantError {
    fn from(e: rates::RateError) -> Self {
        PlantError::Rates(e)
    }
}

/// An animal's visit in progress.
#[derive(Debug, Clone)]
struct Visit {
    animal: usize,
    leaves_at_s: f64,
    next_read_at_s: f64,
}

/// Running totals of what the plant did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PlantStats {
    /// Feed that left the hopper, g.
    pub dispensed_g: f64,
    /// Feed eaten by animals (trough emptied on leaving), g.
    pub eaten_g: f64,
    /// Visits started.
    pub visits: u64,
    /// Tag frames produced.
    pub tag_reads: u64,
    /// Hopper refills.
    pub refills: u64,
}

/// The simulated station.
#[derive(Debug)]
pub struct Plant {
    cfg: PlantConfig,
    curves: BTreeMap<String, RateCurve>,
    /// Arrivals and the order of the animals.
    rng: Rng,
    /// Each feed's flow variation.
    flow_rng: Rng,
    /// The load cell's noise (a draw per conversion).
    cell_rng: Rng,
    t_s: f64,
    servo: ServoModel,
    hopper_g: f64,
    refill_at_s: Option<f64>,
    trough_g: f64,
    /// Feed in the air between gate and trough: (arrival time, grams).
    in_flight: std::collections::VecDeque<(f64, f64)>,
    /// Flow multiplier of the current feed (feed-to-feed variation).
    flow_factor: f64,
    /// The pellet class flowing: the animal's present when the gate opened, else the one
    /// before (none: the first class of the table), kept until the gate opens again.
    flow_class: Option<String>,
    was_open: bool,
    visit: Option<Visit>,
    next_arrival_s: f64,
    next_animal: usize,
    tag: TagInput,
    reader_online: bool,
    reader_offline_until_s: f64,
    estop_pressed: bool,
    reset_pressed_until_s: f64,
    auto_mode: bool,
    jog_up: bool,
    jog_down: bool,
    outputs: [bool; DigitalOutput::COUNT],
    script_pos: usize,
    stats: PlantStats,
    /// The load cell's filtered signal, its last reading and stability tracking: the
    /// conversions covering the last `load_cell_stable_window_s`, each as (its time, its
    /// reading), since a reading holds until the next conversion.
    cell_filtered_g: f64,
    cell_reading_g: f64,
    cell_window: std::collections::VecDeque<(f64, f64)>,
    /// Conversions done (the next is at `(cell_conversions + 1) / load_cell_rate_hz`) and
    /// the cell's clock, the plant's time in whole nanoseconds.
    cell_conversions: u64,
    cell_clock_ns: u64,
    cell_stuck: bool,
    /// Feed dispensed by the current opening (true mass, for accuracy benchmarks).
    feed_g: f64,
    /// True masses of completed openings, in order.
    feeds_g: Vec<f64>,
}

impl Plant {
    /// Builds a plant from its configuration.
    pub fn new(cfg: &PlantConfig) -> Result<Self, PlantError> {
        let problems = cfg.validate();
        if !problems.is_empty() {
            return Err(PlantError::Config(problems.join("; ")));
        }
        // The table `PlantConfig::load_rates` kept, if the station's configuration read it.
        let curves = cfg.curves(&cfg.rate_table()?)?;
        let mut rng = Rng::new(cfg.seed, Stream::Animals);
        let first = cfg
            .first_arrival_s
            .unwrap_or_else(|| rng.exp(cfg.mean_interarrival_s));
        let servo = ServoModel::new(cfg);
        Ok(Plant {
            curves,
            rng,
            flow_rng: Rng::new(cfg.seed, Stream::Flow),
            cell_rng: Rng::new(cfg.seed, Stream::LoadCell),
            t_s: 0.0,
            servo,
            hopper_g: cfg.hopper_fill_g,
            refill_at_s: None,
            trough_g: 0.0,
            in_flight: Default::default(),
            flow_class: None,
            flow_factor: 1.0,
            was_open: false,
            visit: None,
            next_arrival_s: first,
            next_animal: 0,
            tag: TagInput::default(),
            reader_online: true,
            reader_offline_until_s: 0.0,
            estop_pressed: false,
            reset_pressed_until_s: -1.0,
            auto_mode: cfg.auto_mode,
            jog_up: false,
            jog_down: false,
            outputs: [false; DigitalOutput::COUNT],
            script_pos: 0,
            stats: PlantStats::default(),
            cell_filtered_g: 0.0,
            cell_reading_g: 0.0,
            cell_window: Default::default(),
            cell_conversions: 0,
            cell_clock_ns: 0,
            cell_stuck: false,
            feed_g: 0.0,
            feeds_g: Vec::new(),
            cfg: cfg.clone(),
        })
    }

    /// Simulated time, s.
    pub fn time_s(&self) -> f64 {
        self.t_s
    }

    /// Totals so far.
    pub fn stats(&self) -> &PlantStats {
        &self.stats
    }

    /// The servo drive's following error: its position command less the motor's position,
    /// mm (non-zero only while the baffle is blocked).
    pub fn following_error_mm(&self) -> f64 {
        self.servo.following_error_mm()
    }

    /// The true baffle gap, mm (0 = closed).
    pub fn gap_mm(&self) -> f64 {
        self.servo.true_position_mm().max(0.0)
    }

    /// Feed in the hopper, g.
    pub fn hopper_g(&self) -> f64 {
        self.hopper_g
    }

    /// Feed in the trough, g (what a perfect scale would read).
    pub fn trough_g(&self) -> f64 {
        self.trough_g
    }

    /// The tag of the animal at the entrance, if any.
    pub fn animal_present(&self) -> Option<&Animal> {
        self.visit.as_ref().map(|v| &self.cfg.animals[v.animal])
    }

    /// Advances the plant by `dt_s` seconds.
    pub fn step(&mut self, dt_s: f64) {
        if !(dt_s > 0.0 && dt_s.is_finite()) {
            return;
        }
        self.t_s += dt_s;
        self.run_script();
        self.step_animals();
        self.step_reader();
        let enabled = self.outputs[DigitalOutput::ServoEnable.index()] && !self.estop_pressed;
        self.servo.step(dt_s, enabled);
        self.step_flow(dt_s);
        self.step_load_cell(dt_s);
        self.step_hopper_refill();
    }

    /// The load cell's amplifier converts at `load_cell_rate_hz`, at fixed times whatever the
    /// plant's step, and holds each reading until the next. A conversion reads the filtered
    /// signal at its own instant, plus one noise draw, rounded to the resolution. The instant,
    /// not an average over the conversion: the first-order lag (`load_cell_tau_s`) already
    /// stands for the cell's and its amplifier's filter, and averaging on top would filter
    /// twice. The lag is advanced exactly to each conversion inside a step (the trough's mass
    /// is constant within a step), so the reading does not depend on where the steps fall.
    /// The cell keeps its own clock in whole nanoseconds: on the plant's clock, a sum of
    /// steps in floating point, a conversion due at a step's end (1 kHz at 1 ms steps) fell
    /// a rounding error after it and was seen a step late. Before, the reading was redrawn
    /// every step: the noise in the program's 100 ms average was the configured SD over the
    /// root of 400, 100 or 20 draws at 0.25, 1 and 5 ms steps.
    fn step_load_cell(&mut self, dt_s: f64) {
        if !self.cfg.load_cell || self.cell_stuck {
            return;
        }
        let ns_per_conversion = 1e9 / self.cfg.load_cell_rate_hz;
        let mut from_ns = self.cell_clock_ns as f64;
        self.cell_clock_ns += (dt_s * 1e9).round() as u64;
        let now_ns = self.cell_clock_ns as f64;
        loop {
            let due_ns = (self.cell_conversions + 1) as f64 * ns_per_conversion;
            if due_ns > now_ns {
                self.filter_over((now_ns - from_ns) * 1e-9);
                break;
            }
            self.filter_over((due_ns - from_ns) * 1e-9);
            from_ns = due_ns;
            self.cell_conversions += 1;
            let mut r = self.cell_filtered_g;
            if self.cfg.load_cell_noise_g > 0.0 {
                r += self.cfg.load_cell_noise_g * self.cell_rng.normal();
            }
            let q = self.cfg.load_cell_resolution_g;
            if q > 0.0 {
                r = (r / q).round() * q;
            }
            self.cell_reading_g = r;
            // On the plant's clock, for the stability window.
            let at_s = self.t_s - (now_ns - due_ns) * 1e-9;
            self.cell_window.push_back((at_s, r));
        }
        // Keep the conversion whose reading held at the window's start.
        let start = self.t_s - self.cfg.load_cell_stable_window_s;
        while self.cell_window.len() > 1 && self.cell_window[1].0 <= start {
            self.cell_window.pop_front();
        }
    }

    /// Advances the cell's first-order lag by `h_s` towards the trough's mass (exact for a
    /// constant mass).
    fn filter_over(&mut self, h_s: f64) {
        let tau = self.cfg.load_cell_tau_s;
        let a = if tau > 0.0 {
            1.0 - (-h_s / tau).exp()
        } else {
            1.0
        };
        self.cell_filtered_g += a * (self.trough_g - self.cell_filtered_g);
    }

    /// True masses of the openings so far (each from opening to the last grain landing).
    pub fn feeds_g(&self) -> &[f64] {
        &self.feeds_g
    }

    fn run_script(&mut self) {
        while let Some(step) = self.cfg.script.get(self.script_pos) {
            if step.at_s > self.t_s {
                break;
            }
            let action = step.action.clone();
            self.script_pos += 1;
            self.apply(action);
        }
    }

    /// Applies an operator or fault action now (also used by the script).
    pub fn apply(&mut self, action: ScriptAction) {
        match action {
            // The e-stop cuts the power stage at once, not at the next step (a jam cleared
            // in the same instant must find the drive off).
            ScriptAction::PressEstop => {
                self.estop_pressed = true;
                self.servo.set_enabled(false);
            }
            ScriptAction::ReleaseEstop => {
                self.estop_pressed = false;
                let on = self.outputs[DigitalOutput::ServoEnable.index()];
                self.servo.set_enabled(on);
            }
            ScriptAction::PressReset => self.reset_pressed_until_s = self.t_s + 0.2,
            ScriptAction::AutoMode { on } => self.auto_mode = on,
            ScriptAction::JogUp { on } => self.jog_up = on,
            ScriptAction::JogDown { on } => self.jog_down = on,
            ScriptAction::ServoAlarm { code } => self.servo.raise_alarm(code),
            ScriptAction::ReaderOffline { for_s } => {
                self.reader_online = false;
                self.reader_offline_until_s = self.t_s + for_s;
            }
            ScriptAction::ArriveNow => self.next_arrival_s = self.t_s,
            ScriptAction::LeaveNow => {
                if let Some(v) = self.visit.as_mut() {
                    v.leaves_at_s = v.leaves_at_s.min(self.t_s);
                }
            }
            ScriptAction::EmptyHopper => self.hopper_g = 0.0,
            ScriptAction::JamBaffle { at_mm } => self.servo.jam(Some(at_mm)),
            ScriptAction::ClearJam => self.servo.jam(None),
            ScriptAction::StickLoadCell => self.cell_stuck = true,
            ScriptAction::AddToTrough { grams } => self.trough_g += grams.max(0.0),
        }
    }

    fn step_animals(&mut self) {
        if let Some(v) = &self.visit
            && self.t_s >= v.leaves_at_s
        {
            // The animal ate what was in the trough (the load cell sees it go).
            self.stats.eaten_g += self.trough_g;
            self.trough_g = 0.0;
            if self.cfg.load_cell_tau_s == 0.0 {
                self.cell_filtered_g = 0.0;
            }
            self.visit = None;
            self.next_arrival_s = self.t_s + self.rng.exp(self.cfg.mean_interarrival_s);
        }
        if self.visit.is_none() && self.t_s >= self.next_arrival_s && !self.cfg.animals.is_empty() {
            let animal = if self.cfg.random_order {
                self.rng.below(self.cfg.animals.len())
            } else {
                let a = self.next_animal % self.cfg.animals.len();
                self.next_animal += 1;
                a
            };
            self.visit = Some(Visit {
                animal,
                leaves_at_s: self.t_s + self.cfg.dwell_s,
                next_read_at_s: self.t_s + self.cfg.read_delay_s,
            });
            self.stats.visits += 1;
        }
    }

    fn step_reader(&mut self) {
        if !self.reader_online && self.t_s >= self.reader_offline_until_s {
            self.reader_online = true;
        }
        let Some(v) = self.visit.as_mut() else {
            return;
        };
        if self.t_s >= v.next_read_at_s {
            v.next_read_at_s = self.t_s + self.cfg.read_interval_s;
            if !self.reader_online {
                return;
            }
            let a = &self.cfg.animals[v.animal];
            self.tag.seq = self.tag.seq.wrapping_add(1);
            // The number itself too: a simulated reader of another profile serves it in
            // its own frame (fieldbus::sim::DeviceBackend::tag_frame).
            self.tag.id = a.tag;
            self.tag.check_ok = !a.bad_check;
            self.tag.words = if a.bad_check {
                let mut w = plc::tag::seed_words(a.tag);
                w[3] ^= 0x0100;
                w
            } else {
                plc::tag::seed_words(a.tag)
            };
            self.stats.tag_reads += 1;
        }
    }

    /// The rate curve of the class flowing (`flow_class`'s; the table's first
    /// without one).
    fn current_curve(&self) -> Option<&RateCurve> {
        self.flow_class
            .as_ref()
            .and_then(|c| self.curves.get(c))
            .or_else(|| self.curves.values().next())
    }

    fn step_flow(&mut self, dt_s: f64) {
        let gap = self.gap_mm();
        // Closed means on the home switch: with backlash, friction can hold the gate a
        // fraction of a millimetre above its seat, far below any flowing gap.
        let open = gap > self.cfg.home_switch_mm;
        if open && !self.was_open {
            // A new feed: draw this feed's flow variation, and its pellets are the class of
            // the animal at the station (an animal that leaves mid-feed does not change
            // what is in the hopper: before, the flow went over to class A's curve, 37 %
            // more than C's at the ram's 30 mm).
            self.flow_factor = 1.0 + self.cfg.flow_sd_rel * self.flow_rng.normal();
            self.feed_g = 0.0;
            if let Some(a) = self.animal_present() {
                self.flow_class = Some(a.pellet_class.clone());
            }
        }
        if !open && self.was_open {
            self.feeds_g.push(self.feed_g);
        }
        self.was_open = open;
        let gap = if gap < self.cfg.min_gap_mm { 0.0 } else { gap };
        if open && self.hopper_g > 0.0 {
            // Without an animal the plant still flows, at the class of the feed's or the
            // last animal (the first class without one).
            let rate = self
                .current_curve()
                .map(|c| c.rate_g_per_s(gap))
                .unwrap_or(0.0);
            let head = if self.hopper_g < self.cfg.low_fill_g && self.cfg.low_fill_g > 0.0 {
                1.0 - self.cfg.low_fill_rate_drop * (1.0 - self.hopper_g / self.cfg.low_fill_g)
            } else {
                1.0
            };
            let m = (rate * self.flow_factor * head * dt_s).clamp(0.0, self.hopper_g);
            self.hopper_g -= m;
            self.stats.dispensed_g += m;
            self.feed_g += m;
            self.in_flight
                .push_back((self.t_s + self.cfg.in_flight_delay_s, m));
        }
        while let Some(&(at, m)) = self.in_flight.front() {
            if at > self.t_s {
                break;
            }
            self.trough_g += m;
            self.in_flight.pop_front();
        }
    }

    fn step_hopper_refill(&mut self) {
        if self.hopper_g < self.cfg.bin_empty_below_g {
            match self.refill_at_s {
                None if self.cfg.refill_after_s >= 0.0 => {
                    self.refill_at_s = Some(self.t_s + self.cfg.refill_after_s)
                }
                Some(at) if self.t_s >= at => {
                    self.hopper_g = self.cfg.hopper_fill_g;
                    self.refill_at_s = None;
                    self.stats.refills += 1;
                }
                _ => {}
            }
        }
    }

    /// Accepts a servo command (executed once per new `seq`).
    pub fn servo_command(&mut self, cmd: &ServoCommand) {
        self.servo.command(cmd);
    }

    /// What the servo drive reports.
    pub fn servo_feedback(&self) -> ServoFeedback {
        self.servo.feedback()
    }

    /// The RFID reader's latest frame: the seed's words and the sequence, with the animal's
    /// number and whether its tag reads whole (the station's driver decodes the words).
    pub fn tag_frame(&self) -> TagInput {
        self.tag
    }

    /// Whether the reader answers.
    pub fn reader_online(&self) -> bool {
        self.reader_online
    }

    /// A digital input as the I/O module would read it.
    pub fn digital_input(&self, s: DigitalInput) -> bool {
        match s {
            DigitalInput::EstopOk => !self.estop_pressed,
            DigitalInput::AutoMode => self.auto_mode,
            DigitalInput::AnimalAtEntrance => self.visit.is_some(),
            DigitalInput::BinHasFeed => self.hopper_g >= self.cfg.bin_empty_below_g,
            DigitalInput::UpperLimit => self.servo.true_position_mm() >= self.cfg.upper_limit_mm,
            DigitalInput::HomeSwitch => self.servo.true_position_mm() <= self.cfg.home_switch_mm,
            DigitalInput::ResetButton => self.t_s < self.reset_pressed_until_s,
            DigitalInput::JogUp => self.jog_up,
            DigitalInput::JogDown => self.jog_down,
        }
    }

    /// Drives a digital output.
    pub fn set_digital_output(&mut self, s: DigitalOutput, v: bool) {
        self.outputs[s.index()] = v;
        if s == DigitalOutput::ServoEnable {
            self.servo.set_enabled(v && !self.estop_pressed);
        }
    }

    /// A digital output's state.
    pub fn digital_output(&self, s: DigitalOutput) -> bool {
        self.outputs[s.index()]
    }

    /// The trough's load cell, if the station has one.
    pub fn scale(&self) -> Option<ScaleInput> {
        // Stable when the means over the last half of `load_cell_stable_window_s` and over
        // the half before agree within the band: means, so that white noise alone does not
        // read as movement, and over time, each reading weighted by how long it held (from
        // its conversion to the next, or to now), so that the same signal gives the same
        // flag at any step size. Before, the means were over the readings, one a step, with
        // the window's ends counted in whole steps: the halves' centres stood 50.1 ms apart
        // at 0.25 ms steps, 50.5 ms at 1 ms and 52.5 ms at 5 ms, so a settling reading turned
        // stable later the coarser the step (20 ms at a 0.5 s lag).
        let now = self.t_s;
        let mid = now - 0.5 * self.cfg.load_cell_stable_window_s;
        let start = now - self.cfg.load_cell_stable_window_s;
        let (mut a, mut wa, mut b, mut wb) = (0.0, 0.0, 0.0, 0.0);
        let mut held = self.cell_window.iter().peekable();
        while let Some(&(begin, r)) = held.next() {
            let end = held.peek().map_or(now, |&&(t, _)| t);
            let newer = (end.min(now) - begin.max(mid)).max(0.0);
            let older = (end.min(mid) - begin.max(start)).max(0.0);
            a += newer * r;
            wa += newer;
            b += older * r;
            wb += older;
        }
        let stable =
            wa <= 0.0 || wb <= 0.0 || (a / wa - b / wb).abs() <= self.cfg.load_cell_stable_band_g;
        self.cfg.load_cell.then_some(ScaleInput {
            grams: self.cell_reading_g,
            stable,
        })
    }

    /// Fills a process image directly from the plant (no field bus).
    pub fn read_inputs(&self, img: &mut InputImage) {
        for &s in DigitalInput::ALL {
            img.set(s, self.digital_input(s));
        }
        let mut tag = self.tag;
        let (id, ok) = plc::tag::decode_seed(&tag.words);
        tag.id = id;
        tag.check_ok = ok;
        img.tag = tag;
        img.servo = self.servo_feedback();
        img.scale = self.scale();
        img.links.reader = self.reader_online;
        img.links.servo = true;
        img.links.dio = true;
        img.links.scale = self.cfg.load_cell;
    }

    /// Applies a process image's outputs directly to the plant (no field bus).
    pub fn apply_outputs(&mut self, out: &OutputImage) {
        for &s in DigitalOutput::ALL {
            self.set_digital_output(s, out.get(s));
        }
        self.servo_command(&out.servo);
    }
}

#[cfg(test)]
mod tests;
