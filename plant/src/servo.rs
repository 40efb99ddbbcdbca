//! The simulated servo drive in internal position mode, and the baffle it lifts.
//!
//! The drive follows each commanded target with a velocity- and acceleration-limited
//! profile (a trapezoid from rest, re-planned from the current speed when a command arrives
//! mid-move). Its position counter reads zero at power-up wherever the baffle really is; a
//! home run drives down to the home switch, adopts the true origin and settles at zero.

use crate::PlantConfig;
use plc::image::{ServoCommand, ServoCommandKind, ServoFeedback};
use rates::stroke::{MotionLimits, TrapezoidMove};

#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    Idle,
    Move,
    /// Searching for the home switch downwards.
    HomeSearch,
}

/// The drive and the baffle.
#[derive(Debug, Clone)]
pub struct ServoModel {
    pulses_per_mm: f64,
    home_switch_mm: f64,
    window_pulses: f64,
    backlash_mm: f64,
    /// Motor-side position in true millimetres (0 = closed).
    motor_mm: f64,
    /// Baffle position: lags the motor by up to the backlash on reversal.
    baffle_mm: f64,
    /// Drive counter = (motor_mm - origin_mm) * pulses_per_mm.
    origin_mm: f64,
    v_mm_s: f64,
    target_mm: f64,
    speed_mm_s: f64,
    accel_mm_s2: f64,
    mode: Mode,
    /// A move started from rest follows the exact trapezoid: (profile, time into it).
    profile: Option<(TrapezoidMove, f64)>,
    homed: bool,
    enabled: bool,
    alarm: u16,
    last_seq: u32,
    /// A jam holds the baffle at or above this height once it has been there (compliant
    /// coupling: the motor still reaches its target).
    jam_mm: Option<f64>,
}

impl ServoModel {
    pub fn new(cfg: &PlantConfig) -> Self {
        ServoModel {
            pulses_per_mm: cfg.pulses_per_mm,
            home_switch_mm: cfg.home_switch_mm,
            window_pulses: cfg.in_position_window_pulses as f64,
            backlash_mm: cfg.backlash_mm,
            motor_mm: cfg.start_position_mm,
            baffle_mm: cfg.start_position_mm,
            origin_mm: cfg.start_position_mm,
            v_mm_s: 0.0,
            target_mm: cfg.start_position_mm,
            speed_mm_s: 0.0,
            accel_mm_s2: 1.0,
            mode: Mode::Idle,
            profile: None,
            homed: false,
            enabled: false,
            alarm: 0,
            last_seq: 0,
            jam_mm: None,
        }
    }

    /// Where the baffle really is, mm above closed.
    pub fn true_position_mm(&self) -> f64 {
        self.baffle_mm
    }

    /// Current speed, mm/s.
    pub fn velocity_mm_s(&self) -> f64 {
        self.v_mm_s
    }

    pub(crate) fn jam(&mut self, at_mm: Option<f64>) {
        self.jam_mm = at_mm;
        self.follow_baffle();
    }

    pub(crate) fn raise_alarm(&mut self, code: u16) {
        self.alarm = code;
        self.v_mm_s = 0.0;
        self.mode = Mode::Idle;
        self.target_mm = self.motor_mm;
    }

    pub(crate) fn command(&mut self, cmd: &ServoCommand) {
        if cmd.seq == self.last_seq {
            return;
        }
        self.last_seq = cmd.seq;
        let ppmm = self.pulses_per_mm;
        match cmd.kind {
            ServoCommandKind::None => {}
            ServoCommandKind::MoveAbs {
                target_pulses,
                speed_pps,
                accel_pps2,
            } => {
                if self.alarm == 0 && self.enabled {
                    self.target_mm = self.origin_mm + target_pulses as f64 / ppmm;
                    // A zero speed crawls, as a zero acceleration does: the exact
                    // trapezoid makes a move without limits an instantaneous one.
                    self.speed_mm_s = (speed_pps as f64 / ppmm).max(1e-6);
                    self.accel_mm_s2 = (accel_pps2 as f64 / ppmm).max(1e-6);
                    self.mode = Mode::Move;
                    self.profile = (self.v_mm_s == 0.0).then(|| {
                        let limits = MotionLimits {
                            speed_mm_per_s: self.speed_mm_s,
                            accel_mm_per_s2: self.accel_mm_s2,
                        };
                        (
                            TrapezoidMove::new(self.motor_mm, self.target_mm, limits),
                            0.0,
                        )
                    });
                }
            }
            ServoCommandKind::Stop => {
                self.profile = None;
                let stop = self.v_mm_s * self.v_mm_s / (2.0 * self.accel_mm_s2);
                self.target_mm = self.motor_mm + stop * self.v_mm_s.signum();
                if self.mode != Mode::Idle {
                    self.mode = Mode::Move;
                }
            }
            ServoCommandKind::Halt => {
                self.profile = None;
                self.v_mm_s = 0.0;
                self.target_mm = self.motor_mm;
                self.mode = Mode::Idle;
            }
            ServoCommandKind::Home { speed_pps } => {
                if self.alarm == 0 && self.enabled {
                    self.profile = None;
                    self.speed_mm_s = speed_pps as f64 / ppmm;
                    self.accel_mm_s2 = self.accel_mm_s2.max(self.speed_mm_s * 20.0);
                    self.homed = false;
                    self.mode = Mode::HomeSearch;
                }
            }
            ServoCommandKind::ResetAlarm => self.alarm = 0,
        }
    }

    /// Power stage on or off (the servo-enable output, cut by the emergency stop).
    pub(crate) fn set_enabled(&mut self, on: bool) {
        self.enabled = on;
    }

    pub(crate) fn step(&mut self, dt: f64, enabled: bool) {
        self.enabled = enabled;
        if !enabled || self.alarm != 0 {
            // Power stage off or faulted: the brake holds the baffle where it is.
            self.v_mm_s = 0.0;
            if self.mode != Mode::Idle {
                self.mode = Mode::Idle;
                self.profile = None;
                self.target_mm = self.motor_mm;
            }
            return;
        }
        match self.mode {
            Mode::Idle => {}
            Mode::HomeSearch => {
                let v_des = -self.speed_mm_s;
                self.approach_velocity(v_des, dt);
                self.advance(dt);
                if self.baffle_mm <= self.home_switch_mm {
                    // Switch found: adopt the true origin and settle at zero.
                    self.origin_mm = 0.0;
                    self.homed = true;
                    self.target_mm = 0.0;
                    self.mode = Mode::Move;
                    self.profile = None;
                }
            }
            Mode::Move if self.profile.is_some() => {
                let (m, t) = self.profile.as_mut().expect("checked");
                *t += dt;
                let (pos, done) = (m.position_mm(*t), *t >= m.duration_s());
                let prev = self.motor_mm;
                self.motor_mm = pos;
                self.v_mm_s = (pos - prev) / dt;
                if done {
                    self.motor_mm = self.target_mm;
                    self.v_mm_s = 0.0;
                    self.mode = Mode::Idle;
                    self.profile = None;
                }
                self.follow_baffle();
            }
            Mode::Move => {
                let err = self.target_mm - self.motor_mm;
                if err.abs() <= self.v_mm_s.abs() * dt
                    && self.v_mm_s.abs() <= self.accel_mm_s2 * dt * 2.0
                    || err.abs() < 1e-9
                {
                    self.motor_mm = self.target_mm;
                    self.v_mm_s = 0.0;
                    self.mode = Mode::Idle;
                    self.follow_baffle();
                    return;
                }
                // The braking curve of the stepped motion: braking by `a dt` a step from `v`
                // covers v^2 / 2a + v dt / 2, so that is what must fit in `err` (the
                // continuous curve sqrt(2 a err), followed a step late, overshot the target).
                let half = 0.5 * self.accel_mm_s2 * dt;
                let v_cap = ((half * half + 2.0 * self.accel_mm_s2 * err.abs()).sqrt() - half)
                    .min(self.speed_mm_s);
                self.approach_velocity(err.signum() * v_cap, dt);
                self.advance(dt);
            }
        }
    }

    fn approach_velocity(&mut self, v_des: f64, dt: f64) {
        let dv = (v_des - self.v_mm_s).clamp(-self.accel_mm_s2 * dt, self.accel_mm_s2 * dt);
        self.v_mm_s += dv;
    }

    fn advance(&mut self, dt: f64) {
        self.motor_mm += self.v_mm_s * dt;
        self.follow_baffle();
    }

    /// The baffle follows the motor. Lifting, the motor first takes up the gear's slack, so
    /// the gate lags by the backlash; lowering, gravity keeps the gate on the pinion and it
    /// follows at once. After an upward move the gate therefore stands `backlash_mm` lower
    /// than the drive's position (the hysteresis the seed blames for small strokes), and a
    /// closed gate sits on its seat.
    fn follow_baffle(&mut self) {
        let b = self.backlash_mm;
        let was = self.baffle_mm;
        if self.motor_mm > self.baffle_mm + b {
            self.baffle_mm = self.motor_mm - b;
        } else if self.motor_mm < self.baffle_mm {
            self.baffle_mm = self.motor_mm;
        }
        // The gate cannot sit below its seat, nor close below a jam; a jam does not lift a
        // gate that was already below it (the pellet lodges when the gate closes onto it).
        let jam = self.jam_mm.filter(|&j| was >= j).unwrap_or(0.0);
        self.baffle_mm = self.baffle_mm.max(jam).max(0.0);
    }

    pub(crate) fn feedback(&self) -> ServoFeedback {
        let counter = ((self.motor_mm - self.origin_mm) * self.pulses_per_mm).round() as i32;
        let target = ((self.target_mm - self.origin_mm) * self.pulses_per_mm).round() as i32;
        ServoFeedback {
            position_pulses: counter,
            servo_on: self.enabled,
            in_position: self.mode == Mode::Idle
                && ((counter - target).abs() as f64) <= self.window_pulses,
            homed: self.homed,
            moving: self.mode != Mode::Idle,
            alarm_code: self.alarm,
            acked_seq: self.last_seq,
        }
    }
}
