//! The simulated servo drive in internal position mode, and the baffle it lifts.
//!
//! The drive follows each commanded target with a velocity- and acceleration-limited
//! profile (a trapezoid from rest, re-planned from the current speed when a command arrives
//! mid-move). Its position counter reads zero at power-up wherever the baffle really is; a
//! home run drives down to the home switch, adopts the true origin and settles at zero.
//!
//! The profile is the drive's position *command*; the motor follows it exactly unless the
//! baffle is blocked: by its seat (0 mm), by a pellet jammed under it, or by the mechanical
//! end stop above the upper limit switch (`end_stop_mm`). A blocked baffle stalls the motor
//! (the coupling is rigid apart from the gear's backlash) while the command runs on to its
//! target: the difference is the drive's following error. The position counter is the
//! motor's encoder, so the drive reports where the motor really stands, and it is not in
//! position while the following error exceeds the in-position window.
//!
//! When the following error passes `following_error_limit_pulses` the drive trips, as a
//! Mitsubishi MR-J trips AL.52 "error excessive": it reports
//! [`DRIVE_ALARM_ERROR_EXCESSIVE`] in its alarm code, turns the servo off (reports it off,
//! the brake holds the motor where it stands) and drops its move. With the servo off the
//! command follows the encoder, as a real drive's does, so the error is gone at once and
//! `reset_alarm` clears the alarm as a real drive's reset does; a baffle still blocked trips
//! again as soon as the next move's error passes the limit. So a close onto a jam ends in
//! the drive's alarm (the program's `ServoAlarm`), not in the program's move time-out, and
//! so does a move past the end stop; a block within the limit (a close commanded less than
//! the limit below the seat, a jam lower than it) still leaves the drive short of position.
//! A drive in alarm (this one or a scripted code) reports its servo off.

use crate::PlantConfig;
use plc::image::{DRIVE_ALARM_ERROR_EXCESSIVE, ServoCommand, ServoCommandKind, ServoFeedback};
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
    /// The following error that trips the drive's alarm, pulses.
    following_error_limit_pulses: f64,
    backlash_mm: f64,
    /// Highest the baffle can rise: the mechanical end stop, true mm.
    end_stop_mm: f64,
    /// The drive's position command (the profile's position), true mm (0 = closed).
    command_mm: f64,
    /// Where the motor really is, true mm: the command, unless the baffle is blocked.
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
    /// A jam holds the baffle, and so the motor, at or above this height once the baffle
    /// has been there.
    jam_mm: Option<f64>,
}

impl ServoModel {
    pub fn new(cfg: &PlantConfig) -> Self {
        ServoModel {
            pulses_per_mm: cfg.pulses_per_mm,
            home_switch_mm: cfg.home_switch_mm,
            window_pulses: cfg.in_position_window_pulses as f64,
            following_error_limit_pulses: f64::from(cfg.following_error_limit_pulses),
            backlash_mm: cfg.backlash_mm,
            end_stop_mm: cfg.end_stop_mm(),
            command_mm: cfg.start_position_mm,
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

    /// Current speed of the drive's position command, mm/s.
    pub fn velocity_mm_s(&self) -> f64 {
        self.v_mm_s
    }

    /// The drive's following error: its position command less the motor's position, mm
    /// (non-zero only while the baffle is blocked).
    pub fn following_error_mm(&self) -> f64 {
        self.command_mm - self.motor_mm
    }

    pub(crate) fn jam(&mut self, at_mm: Option<f64>) {
        self.jam_mm = at_mm;
        if !self.enabled || self.alarm != 0 {
            // Power stage off or faulted: the brake holds the motor, and a jam that clears
            // releases no following error (the command follows the encoder, as in `step`).
            self.hold_where_the_motor_is();
        }
        self.follow();
    }

    pub(crate) fn raise_alarm(&mut self, code: u16) {
        self.alarm = code;
        self.v_mm_s = 0.0;
        self.mode = Mode::Idle;
        self.profile = None;
        self.hold_where_the_motor_is();
    }

    /// The command is set to where the motor is (the power stage off or faulted: a drive's
    /// position command follows the encoder then, so no following error is kept or released
    /// when it comes back on).
    fn hold_where_the_motor_is(&mut self) {
        self.command_mm = self.motor_mm;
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
                            TrapezoidMove::new(self.command_mm, self.target_mm, limits),
                            0.0,
                        )
                    });
                }
            }
            ServoCommandKind::Stop => {
                self.profile = None;
                let stop = self.v_mm_s * self.v_mm_s / (2.0 * self.accel_mm_s2);
                self.target_mm = self.command_mm + stop * self.v_mm_s.signum();
                if self.mode != Mode::Idle {
                    self.mode = Mode::Move;
                }
            }
            ServoCommandKind::Halt => {
                self.profile = None;
                self.v_mm_s = 0.0;
                self.target_mm = self.command_mm;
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
        self.motion(dt, enabled);
        // Checked on the step's end, as a drive checks its error counter every cycle.
        if self.enabled
            && self.alarm == 0
            && self.following_error_mm().abs() * self.pulses_per_mm
                > self.following_error_limit_pulses
        {
            self.raise_alarm(DRIVE_ALARM_ERROR_EXCESSIVE);
        }
    }

    /// One step of the drive's motion: its command, the motor and the baffle.
    fn motion(&mut self, dt: f64, enabled: bool) {
        self.enabled = enabled;
        if !enabled || self.alarm != 0 {
            // Power stage off or faulted: the brake holds the baffle where it is.
            self.v_mm_s = 0.0;
            self.mode = Mode::Idle;
            self.profile = None;
            self.hold_where_the_motor_is();
            return;
        }
        match self.mode {
            Mode::Idle => {}
            Mode::HomeSearch => {
                let v_des = -self.speed_mm_s;
                self.approach_velocity(v_des, dt);
                self.advance(dt);
                if self.baffle_mm <= self.home_switch_mm {
                    // Switch found: adopt the true origin and settle at zero. The drive
                    // re-references its command to the encoder, so a search that a block
                    // held up (its command running on below the stalled motor) keeps no
                    // following error to drive back through.
                    self.origin_mm = 0.0;
                    self.command_mm = self.motor_mm;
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
                let prev = self.command_mm;
                self.command_mm = pos;
                self.v_mm_s = (pos - prev) / dt;
                if done {
                    self.command_mm = self.target_mm;
                    self.v_mm_s = 0.0;
                    self.mode = Mode::Idle;
                    self.profile = None;
                }
                self.follow();
            }
            Mode::Move => {
                let err = self.target_mm - self.command_mm;
                if err.abs() <= self.v_mm_s.abs() * dt
                    && self.v_mm_s.abs() <= self.accel_mm_s2 * dt * 2.0
                    || err.abs() < 1e-9
                {
                    self.command_mm = self.target_mm;
                    self.v_mm_s = 0.0;
                    self.mode = Mode::Idle;
                    self.follow();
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
        self.command_mm += self.v_mm_s * dt;
        self.follow();
    }

    /// The motor follows the command and the baffle follows the motor. Lifting, the motor
    /// first takes up the gear's slack, so the gate lags by the backlash; lowering, gravity
    /// keeps the gate on the pinion and it follows at once. After an upward move the gate
    /// therefore stands `backlash_mm` lower than the drive's position (the hysteresis the
    /// seed blames for small strokes), and a closed gate sits on its seat.
    ///
    /// The gate cannot go below its seat, nor close below a jam (a jam does not lift a gate
    /// that was already below it: the pellet lodges when the gate closes onto it), nor rise
    /// past the end stop; a blocked gate blocks the motor, lowering where the gate rests on
    /// the pinion and lifting once the slack is taken up, so the motor stands between the
    /// floor and the end stop plus the backlash whatever the command. When the block goes
    /// (the jam clears) the motor catches up with the command at once.
    fn follow(&mut self) {
        let b = self.backlash_mm;
        let jam = self.jam_mm.filter(|&j| self.baffle_mm >= j).unwrap_or(0.0);
        let floor = jam.max(0.0);
        // Not `clamp`, which panics on bounds that cross (they cannot here: a jam lodges only
        // at or below the gate, which is at or below the end stop).
        self.motor_mm = self.command_mm.min(self.end_stop_mm + b).max(floor);
        if self.motor_mm > self.baffle_mm + b {
            self.baffle_mm = self.motor_mm - b;
        } else if self.motor_mm < self.baffle_mm {
            self.baffle_mm = self.motor_mm;
        }
        self.baffle_mm = self.baffle_mm.min(self.end_stop_mm).max(floor);
    }

    pub(crate) fn feedback(&self) -> ServoFeedback {
        // The counter is the motor's encoder: a stalled motor reads where it stands.
        let counter = ((self.motor_mm - self.origin_mm) * self.pulses_per_mm).round() as i32;
        let target = ((self.target_mm - self.origin_mm) * self.pulses_per_mm).round() as i32;
        ServoFeedback {
            position_pulses: counter,
            // A drive in alarm has its power stage off.
            servo_on: self.enabled && self.alarm == 0,
            in_position: self.mode == Mode::Idle
                && ((counter - target).abs() as f64) <= self.window_pulses,
            homed: self.homed,
            moving: self.mode != Mode::Idle,
            alarm_code: self.alarm,
            acked_seq: self.last_seq,
        }
    }
}
