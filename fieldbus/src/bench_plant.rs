//! A small stand-alone device backend (servo kinematics, a tag the test or operator presents,
//! settable inputs): used by the crate's tests, the latency bench, and the simulator when no
//! plant is given. The full station plant is `plant::Plant`.
//!
//! The servo is a plain axis, not the baffle of `plant::ServoModel`: any position in pulses
//! (negative ones too, which the word-order tests command), constant speed, no seat, no
//! end stop. It has the same following-error alarm: the axis can be blocked
//! ([`BenchPlant::block_at`]); while the command runs on past the limit
//! (`plant::config::FOLLOWING_ERROR_LIMIT_PULSES` unless set) the drive trips
//! [`DRIVE_ALARM_ERROR_EXCESSIVE`] (MR-J's AL.52), turns its servo off and drops the move,
//! and `reset_alarm` clears it, as `plant::ServoModel` does.

use crate::sim::DeviceBackend;
use plc::image::{
    DRIVE_ALARM_ERROR_EXCESSIVE, DigitalInput, DigitalOutput, ServoCommand, ServoCommandKind,
    ServoFeedback, TagInput,
};

/// Simple servo + reader + I/O backend.
#[derive(Debug, Clone)]
pub struct BenchPlant {
    /// Where the motor is, pulses.
    position: f64,
    /// The drive's position command, pulses: the position unless the axis is blocked.
    command: f64,
    /// The axis cannot pass this position, pulses, from the side it stood on when blocked
    /// (`true`: below it).
    block: Option<(f64, bool)>,
    /// The following error that trips the drive's alarm, pulses.
    following_error_limit_pulses: f64,
    target: f64,
    speed_pps: f64,
    moving: bool,
    homing: bool,
    homed: bool,
    in_position: bool,
    enabled: bool,
    alarm: u16,
    acked: u32,
    tag: TagInput,
    di: [bool; DigitalInput::COUNT],
    dq: [bool; DigitalOutput::COUNT],
    /// Commands received, in order.
    pub commands: Vec<ServoCommand>,
    /// The load cell, if the station has one.
    pub scale: Option<plc::image::ScaleInput>,
}

impl Default for BenchPlant {
    fn default() -> Self {
        BenchPlant {
            position: 0.0,
            command: 0.0,
            block: None,
            following_error_limit_pulses: f64::from(plant::config::FOLLOWING_ERROR_LIMIT_PULSES),
            target: 0.0,
            speed_pps: 0.0,
            moving: false,
            homing: false,
            homed: false,
            in_position: false,
            enabled: false,
            alarm: 0,
            acked: 0,
            tag: TagInput::default(),
            di: [false; DigitalInput::COUNT],
            dq: [false; DigitalOutput::COUNT],
            commands: Vec::new(),
            scale: None,
        }
    }
}

impl BenchPlant {
    pub fn new() -> Self {
        BenchPlant {
            in_position: true,
            ..Default::default()
        }
    }
    /// The drive's following-error limit, pulses (above it the drive trips AL.52).
    pub fn with_following_error_limit(mut self, pulses: u32) -> Self {
        self.following_error_limit_pulses = f64::from(pulses);
        self
    }
    /// Blocks the axis at `pulses` (a jam, a stop): the motor cannot pass it from the side
    /// it stands on, while the drive's command runs on. `None` frees it (the motor catches
    /// up with the command).
    pub fn block_at(&mut self, pulses: Option<f64>) {
        self.block = pulses.map(|b| (b, self.position <= b));
        self.follow();
    }
    /// The drive's following error: its command less the motor's position, pulses.
    pub fn following_error_pulses(&self) -> f64 {
        self.command - self.position
    }
    /// The motor follows the command unless the block is between them.
    fn follow(&mut self) {
        self.position = match self.block {
            Some((b, true)) => self.command.min(b),
            Some((b, false)) => self.command.max(b),
            None => self.command,
        };
    }
    /// A tag is read: new words and a new read counter.
    pub fn present_tag(&mut self, words: [u16; 4]) {
        self.tag.words = words;
        self.tag.seq = self.tag.seq.wrapping_add(1);
    }
    /// The tag leaves: the reader clears its words (no new read).
    pub fn clear_tag(&mut self) {
        self.tag.words = [0; 4];
    }
    pub fn set_input(&mut self, s: DigitalInput, v: bool) {
        self.di[s.index()] = v;
    }
    pub fn output(&self, s: DigitalOutput) -> bool {
        self.dq[s.index()]
    }
    /// Raises a drive alarm (stops any motion; the command follows the motor, so no
    /// following error is kept).
    pub fn raise_alarm(&mut self, code: u16) {
        self.alarm = code;
        self.moving = false;
        self.homing = false;
        self.command = self.position;
        self.target = self.position;
    }
}

impl DeviceBackend for BenchPlant {
    fn step(&mut self, dt_s: f64) {
        if !self.moving || !self.enabled {
            return;
        }
        let d = self.target - self.command;
        let stepv = self.speed_pps * dt_s;
        if d.abs() <= stepv {
            self.command = self.target;
            self.moving = false;
        } else {
            self.command += stepv * d.signum();
        }
        self.follow();
        // Checked on the step's end, as a drive checks its error counter every cycle.
        if self.following_error_pulses().abs() > self.following_error_limit_pulses {
            self.raise_alarm(DRIVE_ALARM_ERROR_EXCESSIVE);
            return;
        }
        if !self.moving {
            // In position only where the motor stands at the target.
            self.in_position = self.following_error_pulses().abs() < 0.5;
            if self.homing && self.in_position {
                self.homing = false;
                self.homed = true;
            }
        }
    }

    fn servo_command(&mut self, cmd: &ServoCommand) {
        self.commands.push(*cmd);
        self.acked = cmd.seq;
        match cmd.kind {
            ServoCommandKind::None => {}
            ServoCommandKind::MoveAbs {
                target_pulses,
                speed_pps,
                ..
            } if self.alarm == 0 => {
                self.target = f64::from(target_pulses);
                self.speed_pps = f64::from(speed_pps.max(1));
                self.moving = true;
                self.in_position = false;
            }
            ServoCommandKind::Home { speed_pps } if self.alarm == 0 => {
                self.target = 0.0;
                self.speed_pps = f64::from(speed_pps.max(1));
                self.moving = true;
                self.homing = true;
                self.in_position = false;
            }
            ServoCommandKind::MoveAbs { .. } | ServoCommandKind::Home { .. } => {}
            ServoCommandKind::Stop | ServoCommandKind::Halt => {
                self.moving = false;
                self.homing = false;
                self.target = self.command;
            }
            ServoCommandKind::ResetAlarm => self.alarm = 0,
        }
    }

    fn servo_feedback(&self) -> ServoFeedback {
        ServoFeedback {
            position_pulses: self.position.round() as i32,
            // A drive in alarm has its power stage off.
            servo_on: self.enabled && self.alarm == 0,
            in_position: self.in_position,
            homed: self.homed,
            moving: self.moving,
            alarm_code: self.alarm,
            acked_seq: self.acked,
        }
    }

    fn tag_frame(&self) -> TagInput {
        self.tag
    }

    fn scale(&self) -> Option<plc::image::ScaleInput> {
        self.scale
    }

    fn digital_input(&self, s: DigitalInput) -> bool {
        self.di[s.index()]
    }

    fn set_digital_output(&mut self, s: DigitalOutput, v: bool) {
        self.dq[s.index()] = v;
        if s == DigitalOutput::ServoEnable {
            self.enabled = v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn move_to(p: &mut BenchPlant, seq: u32, target_pulses: i32) {
        p.servo_command(&ServoCommand {
            seq,
            kind: ServoCommandKind::MoveAbs {
                target_pulses,
                speed_pps: 20_000,
                accel_pps2: 400_000,
            },
        });
    }

    /// Steps of 1 ms until the drive stops moving (at most 10 s).
    fn run(p: &mut BenchPlant) {
        for _ in 0..10_000 {
            p.step(0.001);
            if !p.servo_feedback().moving {
                return;
            }
        }
        panic!("still moving: {:?}", p.servo_feedback());
    }

    /// A blocked axis: the command runs on, and once the following error passes the limit
    /// the drive trips AL.52 (0x52, `plc::image::DRIVE_ALARM_CODES`), reports its servo off
    /// and drops the move, standing at the block; `reset_alarm` clears it and a move away
    /// works. Within the limit it stays short of position without an alarm. Before, the
    /// bench drive had no following error: a blocked axis could not be modelled at all.
    #[test]
    fn a_blocked_axis_trips_the_following_error_alarm_past_its_limit() {
        let mut p = BenchPlant::new();
        p.set_digital_output(DigitalOutput::ServoEnable, true);
        p.block_at(Some(500.0));
        move_to(&mut p, 1, 2000);
        run(&mut p);
        let f = p.servo_feedback();
        assert_eq!(f.alarm_code, DRIVE_ALARM_ERROR_EXCESSIVE, "{f:?}");
        assert!(
            plc::image::DRIVE_ALARM_CODES
                .iter()
                .any(|(c, _)| *c == f.alarm_code)
        );
        assert!(!f.servo_on && !f.moving && !f.in_position, "{f:?}");
        assert_eq!(f.position_pulses, 500);
        assert_eq!(p.following_error_pulses(), 0.0);
        // A move while in alarm is not taken; reset, then a move away from the block works.
        move_to(&mut p, 2, 0);
        run(&mut p);
        assert_eq!(p.servo_feedback().position_pulses, 500);
        p.servo_command(&ServoCommand {
            seq: 3,
            kind: ServoCommandKind::ResetAlarm,
        });
        assert!(p.servo_feedback().servo_on);
        move_to(&mut p, 4, 0);
        run(&mut p);
        let f = p.servo_feedback();
        assert_eq!((f.alarm_code, f.position_pulses), (0, 0), "{f:?}");
        assert!(f.in_position && f.servo_on);
        // A move that ends within the limit past the block: short of position, no alarm.
        let mut p = BenchPlant::new().with_following_error_limit(100);
        p.set_digital_output(DigitalOutput::ServoEnable, true);
        p.block_at(Some(500.0));
        move_to(&mut p, 1, 580);
        run(&mut p);
        let f = p.servo_feedback();
        assert_eq!(f.alarm_code, 0, "{f:?}");
        assert!(
            !f.in_position && f.servo_on && f.position_pulses == 500,
            "{f:?}"
        );
        assert_eq!(p.following_error_pulses(), 80.0);
        // Freed, the motor catches up with its command.
        p.block_at(None);
        assert_eq!(p.servo_feedback().position_pulses, 580);
        // Past the limit trips, from above a block too.
        move_to(&mut p, 2, 1000);
        run(&mut p);
        p.block_at(Some(900.0));
        move_to(&mut p, 3, 0);
        run(&mut p);
        let f = p.servo_feedback();
        assert_eq!(f.alarm_code, DRIVE_ALARM_ERROR_EXCESSIVE, "{f:?}");
        assert_eq!(f.position_pulses, 900);
    }
}
