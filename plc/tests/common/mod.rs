//! The station configuration the program-level tests share: the seed's drive, a lamb
//! (class A, 28 mm) and a ram (class C, 30 mm), each test setting the mode it needs; and an
//! ideal drive for the tests that need no drive of their own.

use plc::image::{DigitalInput as DI, InputImage, OutputImage, ServoCommandKind};

/// The inputs of a healthy station at rest: the reader, the drive and the I/O module
/// answering, the emergency stop released, the selector in automatic, feed in the bin.
pub fn healthy_inputs() -> InputImage {
    let mut inp = InputImage::default();
    inp.links.dio = true;
    inp.links.servo = true;
    inp.links.reader = true;
    inp.set(DI::EstopOk, true);
    inp.set(DI::AutoMode, true);
    inp.set(DI::BinHasFeed, true);
    inp
}

/// An ideal drive, after a scan: it is on when enabled, and a new command (`last_seq` the
/// one seen last) is done by the next scan; the home switch reads made at pulse 0.
#[allow(dead_code)] // not every test file that shares `CFG` drives the baffle this way
pub fn ideal_drive(inp: &mut InputImage, out: &OutputImage, last_seq: &mut u32) {
    let s = &mut inp.servo;
    s.servo_on = out.get(plc::image::DigitalOutput::ServoEnable);
    let c = out.servo;
    if c.seq != *last_seq && s.servo_on {
        *last_seq = c.seq;
        s.acked_seq = c.seq;
        match c.kind {
            ServoCommandKind::MoveAbs { target_pulses, .. } => {
                s.position_pulses = target_pulses;
                s.in_position = true;
                s.moving = false;
            }
            ServoCommandKind::Home { .. } => {
                s.position_pulses = 0;
                s.homed = true;
                s.in_position = true;
                s.moving = false;
            }
            _ => {}
        }
    }
    let closed = inp.servo.position_pulses == 0;
    inp.set(DI::HomeSwitch, closed);
}

/// A station of two animals in mode `timed`.
pub const CFG: &str = r#"
[servo]
pulses_per_mm = 100.0
speed_mm_per_s = 200.0
accel_mm_per_s2 = 4000.0
travel_min_mm = 0.0
travel_max_mm = 38.0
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
rate_g_per_s = 604.0

[[profile]]
name = "Ram"
pellet_class = "C"
baffle_mm = 30.0
rate_g_per_s = 598.0

[[animal]]
tag = 300
name = "lamb-300"
profile = "Lamb"
ration_g = 300.0

[[animal]]
tag = 477
name = "ram-477"
profile = "Ram"
ration_g = 700.0
"#;
