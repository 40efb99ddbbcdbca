//! Plant physics checks: servo kinematics and homing, flow against the rate curve, mass
//! conservation, determinism, where a relative rate table file is found.

use super::*;
use plc::image::ServoCommandKind;

fn quiet() -> PlantConfig {
    PlantConfig {
        animals: vec![Animal {
            tag: 300,
            pellet_class: "A".into(),
            bad_check: false,
        }],
        first_arrival_s: Some(1e9),
        ..PlantConfig::default()
    }
}

fn run(p: &mut Plant, s: f64) {
    for _ in 0..(s * 1000.0).round() as usize {
        p.step(1e-3);
    }
}

fn cmd(seq: u32, kind: ServoCommandKind) -> ServoCommand {
    ServoCommand { seq, kind }
}

/// An absolute move at 20,000 pulses/s and 400,000 pulses/s².
fn mv(seq: u32, target_pulses: i32) -> ServoCommand {
    cmd(
        seq,
        ServoCommandKind::MoveAbs {
            target_pulses,
            speed_pps: 20_000,
            accel_pps2: 400_000,
        },
    )
}

fn enabled_plant(cfg: &PlantConfig) -> Plant {
    let mut p = Plant::new(cfg).unwrap();
    p.set_digital_output(DigitalOutput::ServoEnable, true);
    p
}

#[test]
fn counter_is_zero_at_power_up_and_homing_finds_the_true_origin() {
    let mut p = enabled_plant(&quiet());
    assert_eq!(p.servo_feedback().position_pulses, 0);
    assert!((p.gap_mm() - 2.0).abs() < 1e-12);
    assert!(!p.servo_feedback().homed);
    p.servo_command(&cmd(1, ServoCommandKind::Home { speed_pps: 1000 }));
    run(&mut p, 1.0);
    let fb = p.servo_feedback();
    assert!(fb.homed && fb.in_position && !fb.moving, "{fb:?}");
    assert_eq!(fb.position_pulses, 0);
    assert!(p.gap_mm().abs() < 1e-9);
    assert!(p.digital_input(DigitalInput::HomeSwitch));
}

#[test]
fn trapezoid_move_matches_the_analytic_duration() {
    let mut p = enabled_plant(&quiet());
    p.servo_command(&cmd(1, ServoCommandKind::Home { speed_pps: 2000 }));
    run(&mut p, 1.0);
    // 28 mm at 200 mm/s and 4000 mm/s^2: 0.19 s (see rates::stroke tests).
    p.servo_command(&mv(2, 2800));
    let mut t: f64 = 0.0;
    while !p.servo_feedback().in_position || t < 0.01 {
        p.step(1e-4);
        t += 1e-4;
        assert!(t < 1.0);
    }
    // Discrete stepping at 0.1 ms and the snap to target allow ~1 ms of difference.
    assert!((t - 0.19).abs() < 2e-3, "{t}");
    assert_eq!(p.servo_feedback().position_pulses, 2800);
}

#[test]
fn flow_at_a_held_opening_equals_the_rate_curve_and_mass_is_conserved() {
    let mut cfg = quiet();
    cfg.start_position_mm = 28.0;
    let mut p = enabled_plant(&cfg);
    let before = p.hopper_g();
    run(&mut p, 1.0);
    let curve = cfg.rate_table().unwrap().curve("A", 63.0).unwrap();
    // No animal: the plant flows at the first class's curve.
    let expected = curve.rate_g_per_s(28.0);
    assert!(
        (p.trough_g() - expected).abs() < 1e-6 * expected,
        "{}",
        p.trough_g()
    );
    assert!((before - p.hopper_g() - p.trough_g()).abs() < 1e-6);
    assert!((p.stats().dispensed_g - p.trough_g()).abs() < 1e-9);
}

#[test]
fn disabled_or_halted_servo_does_not_move() {
    let mut p = Plant::new(&quiet()).unwrap();
    p.servo_command(&cmd(
        1,
        ServoCommandKind::MoveAbs {
            target_pulses: 1000,
            speed_pps: 10_000,
            accel_pps2: 100_000,
        },
    ));
    run(&mut p, 0.5);
    assert_eq!(p.servo_feedback().position_pulses, 0);
    p.set_digital_output(DigitalOutput::ServoEnable, true);
    p.servo_command(&cmd(
        2,
        ServoCommandKind::MoveAbs {
            target_pulses: 3000,
            speed_pps: 10_000,
            accel_pps2: 100_000,
        },
    ));
    run(&mut p, 0.1);
    p.servo_command(&cmd(3, ServoCommandKind::Halt));
    let here = p.servo_feedback().position_pulses;
    run(&mut p, 0.2);
    assert_eq!(p.servo_feedback().position_pulses, here);
    assert!(here > 0 && here < 3000);
}

#[test]
fn animals_arrive_present_tags_and_eat_the_trough() {
    let mut cfg = quiet();
    cfg.first_arrival_s = Some(0.5);
    cfg.dwell_s = 2.0;
    let mut p = Plant::new(&cfg).unwrap();
    run(&mut p, 0.6);
    assert!(p.digital_input(DigitalInput::AnimalAtEntrance));
    run(&mut p, 0.5);
    let mut img = InputImage::default();
    p.read_inputs(&mut img);
    assert_eq!(img.tag.id, 300);
    assert!(img.tag.check_ok);
    assert!(img.tag.seq >= 1);
    run(&mut p, 2.0);
    assert!(!p.digital_input(DigitalInput::AnimalAtEntrance));
}

#[test]
fn same_seed_same_run() {
    let mut cfg = quiet();
    cfg.flow_sd_rel = 0.01;
    cfg.first_arrival_s = None;
    cfg.random_order = true;
    let go = || {
        let mut p = enabled_plant(&cfg);
        p.servo_command(&mv(1, 2800));
        run(&mut p, 30.0);
        (p.trough_g(), p.stats().clone())
    };
    assert_eq!(go(), go());
}

#[test]
fn config_problems_name_their_field() {
    let cfg = PlantConfig {
        pulses_per_mm: 0.0,
        low_fill_rate_drop: 2.0,
        ..PlantConfig::default()
    };
    let p = cfg.validate();
    assert!(p.iter().any(|m| m.starts_with("plant.pulses_per_mm")));
    assert!(p.iter().any(|m| m.starts_with("plant.low_fill_rate_drop")));
}

#[test]
fn a_script_reads_from_toml_and_an_unknown_key_of_a_step_is_refused() {
    let cfg: PlantConfig = toml::from_str(
        "[[script]]\nat_s = 6.0\naction = \"press_estop\"\n\n\
         [[script]]\nat_s = 20.0\naction = \"auto_mode\"\non = false\n",
    )
    .expect("a script in TOML");
    assert_eq!(
        cfg.script,
        [
            crate::ScriptStep {
                at_s: 6.0,
                action: ScriptAction::PressEstop
            },
            crate::ScriptStep {
                at_s: 20.0,
                action: ScriptAction::AutoMode { on: false }
            },
        ]
    );
    let e = toml::from_str::<PlantConfig>(
        "[[script]]\nat_s = 1.0\naction = \"press_estop\"\nhow = 2\n",
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("unknown field `how`"), "{e}");
}

#[test]
fn a_script_step_with_a_wrong_key_of_a_struct_action_is_refused_too() {
    let e = toml::from_str::<PlantConfig>(
        "[[script]]\nat_s = 1.0\naction = \"reader_offline\"\nfor_s = 2.0\nfor_ms = 5\n",
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("unknown field `for_ms`"), "{e}");
    let e = toml::from_str::<PlantConfig>("[[script]]\naction = \"press_estop\"\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("at_s"), "{e}");
}

#[test]
fn a_relative_rates_file_is_found_in_the_base_directory_not_the_current_one() {
    let dir = std::env::temp_dir().join(format!("plant-rates-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let name = "plant-rates-relative-test.toml";
    let paper = rates::RateTable::paper();
    let mut table = paper.clone();
    for e in &mut table.entries {
        e.rate_g_per_s *= 0.5;
    }
    std::fs::write(dir.join(name), toml::to_string(&table).unwrap()).unwrap();
    let mut cfg = PlantConfig {
        rates_file: Some(name.into()),
        base_dir: Some(dir.clone()),
        ..PlantConfig::default()
    };
    assert_eq!(cfg.rates_path(), Some(dir.join(name)));
    let read = cfg.rate_table().unwrap();
    assert_eq!(read.entries.len(), table.entries.len());
    assert_ne!(read, paper);
    // An absolute path stays as it is.
    cfg.rates_file = Some(dir.join(name).display().to_string());
    cfg.base_dir = Some("/nonexistent".into());
    assert!(cfg.rate_table().is_ok());
    // Without a base the current directory (the package's, which has no such file).
    cfg.rates_file = Some(name.into());
    cfg.base_dir = None;
    assert!(cfg.rate_table().is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A rate table the plant cannot read is said once: the error is not also its own source.
/// The old `#[from]` made it the source, and `main`'s `{:#}` printed "plant rate table:
/// X: cannot read: ...: X: cannot read: ...".
#[test]
fn a_rate_table_error_is_said_once() {
    let cfg = PlantConfig {
        rates_file: Some("/nonexistent/plant-rates.toml".into()),
        ..PlantConfig::default()
    };
    let e = Plant::new(&cfg).unwrap_err();
    assert!(std::error::Error::source(&e).is_none(), "{e:?}");
    let said = e.to_string();
    assert!(
        said.starts_with("plant rate table: /nonexistent/plant-rates.toml: cannot read: "),
        "{said}"
    );
}

/// The pellets of a feed are the class of the animal the gate opened for: the ram (class C)
/// leaves while the gate is still open at 30 mm, and the flow stays C's. Before, the plant
/// went over to the table's first class (A) once no animal was present: 16 to 34 % more
/// on the accuracy bench's late ram feeds, which looked like the controller's overfeeding.
#[test]
fn an_animal_that_leaves_mid_feed_does_not_change_the_class_flowing() {
    let mut cfg = quiet();
    cfg.animals[0].pellet_class = "C".into();
    cfg.first_arrival_s = Some(1.0);
    cfg.dwell_s = 2.0;
    let mut p = enabled_plant(&cfg);
    p.servo_command(&cmd(1, ServoCommandKind::Home { speed_pps: 2000 }));
    run(&mut p, 1.2);
    assert!(p.animal_present().is_some());
    p.servo_command(&mv(2, 3000));
    run(&mut p, 0.5);
    let rate_over = |p: &mut Plant, s: f64| {
        let before = p.hopper_g();
        run(p, s);
        (before - p.hopper_g()) / s
    };
    let present = rate_over(&mut p, 1.0);
    run(&mut p, 0.4);
    assert!(p.animal_present().is_none(), "the ram should have left");
    let gone = rate_over(&mut p, 1.0);
    let table = cfg.rate_table().unwrap();
    let c = table.curve("C", 63.0).unwrap().rate_g_per_s(30.0);
    let a = table.curve("A", 63.0).unwrap().rate_g_per_s(30.0);
    assert!((a - c).abs() > 0.05 * c, "A {a} and C {c} should differ");
    // Steady flow at a held opening: the curve to rounding (no flow variation configured).
    assert!((present - c).abs() < 1e-6 * c, "{present} g/s, C {c}");
    assert!(
        (gone - c).abs() < 1e-6 * c,
        "{gone} g/s after the ram left, C {c}, A {a}"
    );
}

/// When the animals arrive (`first_arrival_s` drawn, exponential gaps, random order) is the
/// world's, not the instruments': the same seed gives the same arrivals whether the load
/// cell is noisy or not and whether the gate opens. Before, one stream served the cell's
/// noise (a draw per step), the feeds' flow variation and the arrivals, so switching the
/// noise on, or one more opening, moved every later arrival.
#[test]
fn arrivals_do_not_depend_on_cell_noise_or_on_the_feeds() {
    let arrivals = |noise_g: f64, open: bool| {
        let mut cfg = quiet();
        cfg.animals.push(Animal {
            tag: 236,
            pellet_class: "B".into(),
            bad_check: false,
        });
        cfg.first_arrival_s = None;
        cfg.random_order = true;
        cfg.mean_interarrival_s = 3.0;
        cfg.dwell_s = 1.0;
        cfg.load_cell_noise_g = noise_g;
        cfg.flow_sd_rel = 0.01;
        let mut p = enabled_plant(&cfg);
        let mut seen = Vec::new();
        let mut was = false;
        for ms in 0..60_000u32 {
            if open && ms % 5000 == 0 {
                let target_pulses = if ms % 10_000 == 0 { 2800 } else { 0 };
                p.servo_command(&cmd(
                    ms + 1,
                    ServoCommandKind::MoveAbs {
                        target_pulses,
                        speed_pps: 20_000,
                        accel_pps2: 400_000,
                    },
                ));
            }
            p.step(1e-3);
            let now = p.animal_present().map(|a| a.tag);
            if now.is_some() && !was {
                seen.push((ms, now));
            }
            was = now.is_some();
        }
        seen
    };
    let quiet_world = arrivals(0.0, false);
    assert!(quiet_world.len() > 5, "{quiet_world:?}");
    assert_eq!(
        arrivals(0.3, false),
        quiet_world,
        "load cell noise moved the arrivals"
    );
    assert_eq!(
        arrivals(0.0, true),
        quiet_world,
        "the feeds moved the arrivals"
    );
}

/// A feed's flow variation is drawn per feed, not per step: with a noisy load cell the same
/// seed gives the same feed stepped at 1 ms or at 0.5 ms. Before, the cell's per-step noise
/// draws came from the same stream, so the feed's flow factor depended on the step count
/// (here 5 % flow SD: the two feeds differed by several percent).
#[test]
fn the_flow_variation_of_a_feed_does_not_depend_on_the_step_size() {
    let mut cfg = quiet();
    cfg.start_position_mm = 0.0;
    cfg.flow_sd_rel = 0.05;
    cfg.load_cell_noise_g = 0.3;
    let feed = |dt: f64| {
        let mut p = enabled_plant(&cfg);
        let steps = |s: f64| (s / dt).round() as usize;
        for _ in 0..steps(1.0) {
            p.step(dt);
        }
        p.servo_command(&mv(1, 2800));
        for _ in 0..steps(0.7) {
            p.step(dt);
        }
        p.servo_command(&mv(2, 0));
        for _ in 0..steps(1.0) {
            p.step(dt);
        }
        assert_eq!(p.feeds_g().len(), 1);
        p.feeds_g()[0]
    };
    let (a, b) = (feed(1e-3), feed(5e-4));
    // The stepping itself moves a 400 g feed by well under a gram.
    assert!((a - b).abs() < 1.0, "{a} g at 1 ms, {b} g at 0.5 ms");
}

/// Values that describe no station are refused, each naming its field: a home switch at or
/// above the upper limit (both switches made at once), an end stop at or below it, a bin
/// sensor that reads empty when the hopper is full (the station never feeds and a refill is
/// called every `refill_after_s`), a refill delay, first arrival or script time that is not
/// a number (no refill, no animal, a step run at once: all silently). Before, all were
/// accepted.
#[test]
fn values_that_describe_no_station_are_refused_naming_their_field() {
    let refused = |field: &str, change: &dyn Fn(&mut PlantConfig)| {
        let mut cfg = quiet();
        change(&mut cfg);
        let problems = cfg.validate();
        assert!(
            problems
                .iter()
                .any(|p| p.starts_with(&format!("{field}: "))),
            "{field} accepted: {problems:?}"
        );
    };
    refused("plant.home_switch_mm", &|c| c.home_switch_mm = 40.0);
    // A cell that never converts, or converts at no number of times a second.
    refused("plant.load_cell_rate_hz", &|c| c.load_cell_rate_hz = 0.0);
    refused("plant.load_cell_rate_hz", &|c| {
        c.load_cell_rate_hz = f64::NAN
    });
    // The end stop at or below the upper limit switch: the switch could never trip.
    refused("plant.end_stop_mm", &|c| c.end_stop_mm = Some(40.0));
    refused("plant.end_stop_mm", &|c| c.end_stop_mm = Some(f64::NAN));
    // Unset, it follows the limit switch: a file written before the end stop loads.
    let mut high = PlantConfig {
        upper_limit_mm: 60.0,
        ..PlantConfig::default()
    };
    assert!(high.validate().is_empty(), "{:?}", high.validate());
    assert_eq!(high.end_stop_mm(), 62.0);
    high.end_stop_mm = Some(61.0);
    assert_eq!(high.end_stop_mm(), 61.0);
    refused("plant.bin_empty_below_g", &|c| {
        c.bin_empty_below_g = 30_000.0
    });
    refused("plant.refill_after_s", &|c| c.refill_after_s = f64::NAN);
    refused("plant.first_arrival_s", &|c| {
        c.first_arrival_s = Some(f64::NAN)
    });
    refused("plant.first_arrival_s", &|c| c.first_arrival_s = Some(-1.0));
    refused("plant.script[0].at_s", &|c| {
        c.script = vec![ScriptStep {
            at_s: f64::NAN,
            action: ScriptAction::PressEstop,
        }]
    });
    // The shipped defaults and "never refill" still check out.
    let mut cfg = quiet();
    cfg.refill_after_s = -1.0;
    assert_eq!(cfg.validate(), Vec::<String>::new());
}

/// A move commanded at zero speed does not jump: the drive crawls at no speed, as it does at
/// zero acceleration, and the move's time-out is the controller's. Before, a zero speed made
/// the exact trapezoid an instantaneous move: the gate stood 28 mm open after one 1 ms step
/// and the drive reported in position.
#[test]
fn a_move_at_zero_speed_does_not_jump() {
    let mut cfg = quiet();
    cfg.start_position_mm = 0.0;
    let mut p = enabled_plant(&cfg);
    p.servo_command(&cmd(
        1,
        ServoCommandKind::MoveAbs {
            target_pulses: 2800,
            speed_pps: 0,
            accel_pps2: 400_000,
        },
    ));
    run(&mut p, 0.1);
    assert!(p.gap_mm() < 1e-3, "the gate jumped to {} mm", p.gap_mm());
    assert!(!p.servo_feedback().in_position);
    assert_eq!(p.stats().dispensed_g, 0.0);
}

/// A jam holds a closing gate up; it does not lift a closed one. A jam scripted while the
/// gate is shut takes effect the next time the gate closes onto it. Before, the gate jumped
/// from its seat to the jam's height with the motor standing still, and the hopper flowed
/// through a gate the drive and the controller had closed (about 70 g in a second at 10 mm).
#[test]
fn a_jam_does_not_lift_a_closed_gate() {
    let mut cfg = quiet();
    cfg.start_position_mm = 0.0;
    let mut p = enabled_plant(&cfg);
    p.apply(ScriptAction::JamBaffle { at_mm: 10.0 });
    run(&mut p, 1.0);
    assert_eq!(p.gap_mm(), 0.0, "the jam lifted the closed gate");
    assert_eq!(p.stats().dispensed_g, 0.0);
    p.servo_command(&mv(1, 2800));
    run(&mut p, 0.5);
    p.servo_command(&mv(2, 0));
    run(&mut p, 0.5);
    assert!((p.gap_mm() - 10.0).abs() < 1e-9, "{} mm", p.gap_mm());
    assert!(!p.digital_input(DigitalInput::HomeSwitch));
    // The close onto it tripped the drive's following-error alarm: the brake holds the gate
    // on the jam after it clears, until the reset and a new close.
    assert_eq!(
        p.servo_feedback().alarm_code,
        plc::image::DRIVE_ALARM_ERROR_EXCESSIVE
    );
    p.apply(ScriptAction::ClearJam);
    assert!((p.gap_mm() - 10.0).abs() < 1e-9, "{} mm", p.gap_mm());
    p.servo_command(&cmd(3, ServoCommandKind::ResetAlarm));
    p.servo_command(&mv(4, 0));
    run(&mut p, 0.5);
    assert_eq!(p.gap_mm(), 0.0);
}

/// A move re-targeted while the drive is moving (the drive re-plans from its speed) stops at
/// its target, at any step size: a position-mode drive brakes onto its target, it does not
/// overshoot and come back. Before, the braking curve `sqrt(2 a d)` was followed one step
/// late: the gate overshot 28 mm by 0.1 mm at 1 ms steps (twice the in-position window)
/// and by 0.6 mm at 10 ms.
#[test]
fn a_re_targeted_move_does_not_overshoot_its_target() {
    for dt in [1e-3, 5e-3, 1e-2] {
        let mut cfg = quiet();
        cfg.start_position_mm = 0.0;
        let mut p = enabled_plant(&cfg);
        let steps = |s: f64| (s / dt).round() as usize;
        p.servo_command(&mv(1, 1000));
        for _ in 0..steps(0.05) {
            p.step(dt);
        }
        assert!(p.servo.velocity_mm_s() > 50.0, "still moving");
        p.servo_command(&mv(2, 2800));
        let mut highest: f64 = 0.0;
        for _ in 0..steps(0.5) {
            p.step(dt);
            highest = highest.max(p.gap_mm());
        }
        assert!(
            highest <= 28.0 + 1e-9,
            "overshot to {highest} mm at {dt} s steps"
        );
        assert!(p.servo_feedback().in_position && (p.gap_mm() - 28.0).abs() < 1e-9);
    }
}

/// A move commanded past the mechanical end stop (a drive told 1000 mm) stops the baffle at
/// the stop: the motor stalls there while the drive's command runs on, and as soon as the
/// following error passes the drive's limit the drive trips AL.52 (error excessive): servo
/// off, the move dropped, the encoder at the motor. A move is refused until the reset; after
/// it the drive moves the baffle down into position. Before the alarm, the drive reported
/// the stalled motor, not in position, for as long as its command ran on (5 s here); before
/// the end stop, the baffle travelled to 1000 mm.
#[test]
fn a_move_past_the_end_stop_stops_at_the_stop_and_trips_the_following_error_alarm() {
    let mut cfg = quiet();
    cfg.start_position_mm = 0.0;
    cfg.backlash_mm = 0.1;
    let mut p = enabled_plant(&cfg);
    p.servo_command(&mv(1, 100_000));
    let limit_mm = f64::from(cfg.following_error_limit_pulses) / cfg.pulses_per_mm;
    let dt = 1e-4;
    // The largest following error the drive had without tripping, mm.
    let mut before = 0.0_f64;
    for _ in 0..10_000 {
        p.step(dt);
        if p.servo_feedback().alarm_code != 0 {
            break;
        }
        before = before.max(p.following_error_mm().abs());
    }
    let stop = cfg.end_stop_mm();
    assert!(stop > cfg.upper_limit_mm);
    let fb = p.servo_feedback();
    assert_eq!(
        fb.alarm_code,
        plc::image::DRIVE_ALARM_ERROR_EXCESSIVE,
        "{fb:?}"
    );
    // At the limit, not before: the last step before the trip was within a step's travel
    // (200 mm/s for 0.1 ms: 0.02 mm) of it.
    assert!(
        before <= limit_mm && before > limit_mm - 0.02 - 1e-9,
        "the largest error before the trip was {before} mm, the limit {limit_mm} mm"
    );
    assert!(
        (p.gap_mm() - stop).abs() < 1e-9,
        "the baffle went to {} mm, the end stop is at {stop} mm",
        p.gap_mm()
    );
    assert!(p.digital_input(DigitalInput::UpperLimit));
    // The encoder is the motor's: at the stop plus the gear's slack taken up lifting.
    let at = ((stop + cfg.backlash_mm) * cfg.pulses_per_mm).round() as i32;
    assert_eq!(fb.position_pulses, at, "{fb:?}");
    assert!(!fb.servo_on && !fb.moving, "{fb:?}");
    assert_eq!(p.following_error_mm(), 0.0);
    // In alarm a move is refused: the baffle stays at the stop.
    p.servo_command(&mv(2, 1000));
    run(&mut p, 1.0);
    assert!((p.gap_mm() - stop).abs() < 1e-9);
    assert_eq!(
        p.servo_feedback().alarm_code,
        plc::image::DRIVE_ALARM_ERROR_EXCESSIVE
    );
    // The reset clears it (the servo off, the command followed the encoder: no error is
    // left); back down, the baffle leaves the stop and the drive comes into position.
    p.servo_command(&cmd(3, ServoCommandKind::ResetAlarm));
    let fb = p.servo_feedback();
    assert!(fb.alarm_code == 0 && fb.servo_on, "{fb:?}");
    p.servo_command(&mv(4, 1000));
    run(&mut p, 1.0);
    let fb = p.servo_feedback();
    assert!(fb.in_position && fb.position_pulses == 1000, "{fb:?}");
    assert_eq!(fb.alarm_code, 0);
    assert!((p.gap_mm() - 10.0).abs() < 1e-9);
}

/// A close commanded below the seat stalls the motor on it: the drive reads 0 (the seat),
/// not the command, and is not in position. Before, the motor went on below the seat
/// (compliant coupling) and the drive reported the command's position, in position. Within
/// the following-error limit (0.5 mm below the seat, the limit 1 mm) the drive stays on;
/// commanded 5 mm below, the seat stalls the motor past the limit and the drive trips.
#[test]
fn a_close_below_the_seat_stalls_the_motor_on_the_seat() {
    for (below, trips) in [(50, false), (500, true)] {
        let mut cfg = quiet();
        cfg.start_position_mm = 0.0;
        let mut p = enabled_plant(&cfg);
        p.servo_command(&cmd(1, ServoCommandKind::Home { speed_pps: 1000 }));
        run(&mut p, 1.0);
        assert!(p.servo_feedback().homed && p.servo_feedback().in_position);
        p.servo_command(&mv(2, -below));
        run(&mut p, 0.5);
        let fb = p.servo_feedback();
        assert_eq!(fb.position_pulses, 0, "{fb:?}");
        assert!(!fb.moving, "{fb:?}");
        assert_eq!(p.gap_mm(), 0.0);
        assert!(p.digital_input(DigitalInput::HomeSwitch));
        if trips {
            assert_eq!(
                fb.alarm_code,
                plc::image::DRIVE_ALARM_ERROR_EXCESSIVE,
                "{fb:?}"
            );
            assert!(!fb.servo_on);
        } else {
            assert!(
                fb.alarm_code == 0 && fb.servo_on && !fb.in_position,
                "{fb:?}"
            );
            let want = -f64::from(below) / cfg.pulses_per_mm;
            assert!((p.following_error_mm() - want).abs() < 1e-9);
        }
    }
}

/// A homed plant whose baffle, lifted to 28 mm, was closed onto a pellet jammed at 10 mm
/// (the drive still commanding the seat), its drive's following-error limit
/// `limit_pulses`.
fn closed_onto_a_jam(limit_pulses: u32) -> Plant {
    let mut cfg = quiet();
    cfg.start_position_mm = 0.0;
    cfg.following_error_limit_pulses = limit_pulses;
    let mut p = enabled_plant(&cfg);
    p.servo_command(&cmd(1, ServoCommandKind::Home { speed_pps: 1000 }));
    run(&mut p, 1.0);
    p.servo_command(&mv(2, 2800));
    run(&mut p, 0.5);
    p.apply(ScriptAction::JamBaffle { at_mm: 10.0 });
    p.servo_command(&mv(3, 0));
    run(&mut p, 0.5);
    p
}

/// A following-error limit above the 10 mm jam of [`closed_onto_a_jam`] (20 mm), so the
/// stall itself is what a test sees, not the alarm it trips at the default limit.
const ABOVE_THE_JAM: u32 = 2000;

/// A pellet jammed under a closing baffle stalls the motor at the jam: the drive reports
/// the jam's height and is not in position, so the controller sees the baffle open and
/// the close not done. Before, the motor reached the seat through a compliant coupling and
/// the drive reported 0, in position (only the home switch told of the jam). The drive's
/// limit is above the jam here; at the default limit the stall trips the alarm (the next
/// test).
#[test]
fn a_jam_stalls_the_closing_motor_and_the_drive_reports_where_it_stands() {
    let mut p = closed_onto_a_jam(ABOVE_THE_JAM);
    let fb = p.servo_feedback();
    assert_eq!(fb.position_pulses, 1000, "{fb:?}");
    assert!(!fb.in_position && fb.alarm_code == 0, "{fb:?}");
    assert!((p.servo.following_error_mm() + 10.0).abs() < 1e-9);
    assert!((p.gap_mm() - 10.0).abs() < 1e-9);
    assert!(!p.digital_input(DigitalInput::HomeSwitch));
    // The jam clears: the motor catches up with the command and the drive is in position.
    p.apply(ScriptAction::ClearJam);
    p.step(1e-3);
    let fb = p.servo_feedback();
    assert!(fb.in_position && fb.position_pulses == 0, "{fb:?}");
    assert_eq!(p.gap_mm(), 0.0);
}

/// At the default limit (1 mm) a close onto a pellet jammed at 10 mm trips the drive's
/// AL.52 as its command passes 1 mm below the jam, not before: servo off, the baffle held
/// at the jam by the brake, the encoder there. The reset clears the alarm (a real drive's
/// error counter was cleared at the servo off); the jam still there, the next close trips
/// it again; the jam cleared, the reset and the close go through.
#[test]
fn a_close_onto_a_jam_trips_the_following_error_alarm_at_the_limit_and_reset_clears_it() {
    let cfg = quiet();
    let limit_mm = f64::from(cfg.following_error_limit_pulses) / cfg.pulses_per_mm;
    let mut p = closed_onto_a_jam(cfg.following_error_limit_pulses);
    let fb = p.servo_feedback();
    assert_eq!(
        fb.alarm_code,
        plc::image::DRIVE_ALARM_ERROR_EXCESSIVE,
        "{fb:?}"
    );
    assert!(!fb.servo_on && !fb.moving, "{fb:?}");
    assert_eq!(fb.position_pulses, 1000, "{fb:?}");
    assert!((p.gap_mm() - 10.0).abs() < 1e-9);
    // The reset: cleared, the servo back on, the baffle still on the jam.
    p.servo_command(&cmd(4, ServoCommandKind::ResetAlarm));
    p.step(1e-3);
    let fb = p.servo_feedback();
    assert!(fb.alarm_code == 0 && fb.servo_on, "{fb:?}");
    assert!((p.gap_mm() - 10.0).abs() < 1e-9);
    // Close again onto the jam: trips at the limit, as the first close did.
    p.servo_command(&mv(5, 0));
    let dt = 1e-4;
    let mut before = 0.0_f64;
    for _ in 0..5000 {
        p.step(dt);
        if p.servo_feedback().alarm_code != 0 {
            break;
        }
        before = before.max(p.following_error_mm().abs());
    }
    assert_eq!(
        p.servo_feedback().alarm_code,
        plc::image::DRIVE_ALARM_ERROR_EXCESSIVE
    );
    // The close from rest moves at most 0.2 mm/step at 200 mm/s, 0.02 mm a 0.1 ms step.
    assert!(
        before <= limit_mm && before > limit_mm - 0.02 - 1e-9,
        "the largest error before the trip was {before} mm, the limit {limit_mm} mm"
    );
    // Cleared jam, reset, close: on the seat, in position, no alarm.
    p.apply(ScriptAction::ClearJam);
    assert!(
        (p.gap_mm() - 10.0).abs() < 1e-9,
        "the brake holds the baffle"
    );
    p.servo_command(&cmd(6, ServoCommandKind::ResetAlarm));
    p.servo_command(&mv(7, 0));
    run(&mut p, 0.5);
    let fb = p.servo_feedback();
    assert!(
        fb.in_position && fb.position_pulses == 0 && fb.alarm_code == 0,
        "{fb:?}"
    );
    assert_eq!(p.gap_mm(), 0.0);
}

/// The load cell's stable flag is a property of the signal, not of the step: 300 g landing
/// on a cell with a 0.5 s lag reads unstable and stable again at the same times stepped at
/// 0.25 ms, 1 ms and 5 ms (to the 5 ms the flags are sampled at). Before, the stability
/// means were over readings counted in whole steps, their halves' centres 50.1, 50.5 and
/// 52.5 ms apart, and the coarse step turned stable about 20 ms later.
#[test]
fn the_load_cell_stable_flag_does_not_depend_on_the_step_size() {
    let mut cfg = quiet();
    cfg.start_position_mm = 0.0;
    cfg.load_cell_tau_s = 0.5;
    cfg.load_cell_stable_band_g = 0.3;
    // When the flag is unstable: the first and the last 5 ms sample, s.
    let unstable = |dt: f64| {
        let mut p = Plant::new(&cfg).unwrap();
        let per = (5e-3 / dt).round() as usize;
        let land = (0.5 / dt).round() as usize;
        let (mut first, mut last) = (None, None);
        for k in 0..(4.0 / dt).round() as usize {
            if k == land {
                p.apply(ScriptAction::AddToTrough { grams: 300.0 });
            }
            p.step(dt);
            if (k + 1) % per == 0 && !p.scale().unwrap().stable {
                let t = (k + 1) as f64 * dt;
                first.get_or_insert(t);
                last = Some(t);
            }
        }
        (first.unwrap(), last.unwrap())
    };
    let at_1ms = unstable(1e-3);
    // Settling to 0.3 g of difference over 50 ms at a 0.5 s lag takes about 2.3 s.
    assert!(at_1ms.0 < 0.55 && at_1ms.1 > 2.0, "{at_1ms:?}");
    for dt in [2.5e-4, 5e-3] {
        let at = unstable(dt);
        assert!(
            (at.0 - at_1ms.0).abs() <= 5e-3 + 1e-9 && (at.1 - at_1ms.1).abs() <= 5e-3 + 1e-9,
            "unstable {at:?} at {dt} s steps, {at_1ms:?} at 1 ms"
        );
    }
}

/// The load cell's noise is the cell's, not the plant step's: over 10 s of a quiet trough
/// (300 g, the bench's 0.3 g noise, no resolution step so every draw is its own value), an
/// 80 Hz cell of the same seed stepped at 0.25, 1 and 5 ms shows the same number of distinct readings a second
/// (one per conversion: 80) and the same SD of the 100 ms means the program's settling
/// averages. Both are computed from the readings at every step, each weighted by its step.
///
/// The tolerance: the conversions are the same draws at every step, so only when a
/// conversion is seen differs (at the end of the step it falls in: up to 2.5 ms late at 5 ms
/// steps, against its 12.5 ms hold), which moves at most a fifth of a reading's weight
/// into the next reading within a 100 ms mean; 5 % on the SD covers that with room to
/// spare. The old draw per step fails both by far: it showed 4000, 1000 and 200 distinct
/// readings a second, and the SD of the 100 ms means was 0.3 g over the root of 400, 100
/// or 20 (0.015, 0.030, 0.067 g).
#[test]
fn the_load_cell_noise_does_not_depend_on_the_step_size() {
    let mut cfg = quiet();
    cfg.start_position_mm = 0.0;
    cfg.load_cell_noise_g = 0.3;
    // An 80 Hz amplifier: a conversion (12.5 ms) longer than the coarsest step, so every
    // conversion is seen at every step size.
    cfg.load_cell_rate_hz = 80.0;
    let stats = |dt: f64| {
        let mut p = Plant::new(&cfg).unwrap();
        p.apply(ScriptAction::AddToTrough { grams: 300.0 });
        // Settle into the first conversions, then 10 s of 100 ms means.
        for _ in 0..(0.1 / dt).round() as usize {
            p.step(dt);
        }
        let per_window = (0.1 / dt).round() as usize;
        let mut distinct = std::collections::BTreeSet::new();
        let mut means = Vec::new();
        for _ in 0..100 {
            let mut sum = 0.0;
            for _ in 0..per_window {
                p.step(dt);
                let g = p.scale().unwrap().grams;
                distinct.insert(g.to_bits());
                sum += g * dt;
            }
            means.push(sum / 0.1);
        }
        let n = means.len() as f64;
        let mean = means.iter().sum::<f64>() / n;
        let sd = (means.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        ((distinct.len() as f64 / 10.0), sd, mean)
    };
    let (per_s, sd, mean) = stats(1e-3);
    // Eight conversions in 100 ms: 0.3 / sqrt(8) = 0.106 g, known to about 7 % from 100
    // means (1 / sqrt(2 * 99)); 25 % either way is far from the per-step 0.030 g.
    assert!(
        (sd - 0.3 / 8f64.sqrt()).abs() < 0.25 * 0.3 / 8f64.sqrt(),
        "SD of the 100 ms means {sd} g at 1 ms steps"
    );
    assert!((mean - 300.0).abs() < 0.1, "{mean} g");
    for dt in [2.5e-4, 5e-3] {
        let (per_s_at, sd_at, _) = stats(dt);
        // One distinct value a conversion; the count may differ by the one reading the
        // last step sees or not.
        assert!(
            (per_s_at - per_s).abs() <= 0.1 + 1e-9,
            "{per_s_at} distinct readings a second at {dt} s steps, {per_s} at 1 ms"
        );
        assert!(
            (sd_at - sd).abs() <= 0.05 * sd,
            "SD of the 100 ms means {sd_at} g at {dt} s steps, {sd} g at 1 ms"
        );
    }
}

/// A closing baffle stalled on a jam (the drive's command at the seat, the motor at the
/// jam), then the power stage switched off: the brake holds the motor, so a jam that clears
/// before the next step does not drop the baffle onto its seat. Before, the following error
/// was released at once when the jam cleared, whatever the drive's state: the baffle fell
/// 10 mm with the drive off (and likewise with the emergency stop just pressed).
#[test]
fn a_jam_cleared_while_the_drive_is_off_does_not_move_the_baffle() {
    for estop in [false, true] {
        let mut p = closed_onto_a_jam(ABOVE_THE_JAM);
        assert!((p.servo.following_error_mm() + 10.0).abs() < 1e-9);
        if estop {
            p.apply(ScriptAction::PressEstop);
        } else {
            p.set_digital_output(DigitalOutput::ServoEnable, false);
        }
        p.apply(ScriptAction::ClearJam);
        assert!(
            (p.gap_mm() - 10.0).abs() < 1e-9,
            "estop {estop}: the baffle fell to {} mm with the drive off",
            p.gap_mm()
        );
        run(&mut p, 0.5);
        assert!((p.gap_mm() - 10.0).abs() < 1e-9, "{} mm", p.gap_mm());
        assert_eq!(p.servo_feedback().position_pulses, 1000);
    }
}

/// A reference run that a jam above the home switch holds up for 30 s, the jam then cleared:
/// the baffle drops onto the switch, and the drive is homed and settled at zero within a
/// moment, as after an unhindered run. Before, the drive's command had run on 300 mm below
/// the stalled motor during the search, and settling at zero drove it back up at the homing
/// speed: the drive reported moving, not in position, for 30 s more (a controller's homing
/// time-out long past). The drive's limit is above the search's 300 mm here; at the default
/// limit the blocked search trips the alarm (the next test).
#[test]
fn a_reference_run_held_up_by_a_jam_settles_at_once_when_it_clears() {
    let mut cfg = quiet();
    cfg.following_error_limit_pulses = 100_000;
    let mut p = enabled_plant(&cfg);
    p.apply(ScriptAction::JamBaffle { at_mm: 1.0 });
    p.servo_command(&cmd(1, ServoCommandKind::Home { speed_pps: 1000 }));
    run(&mut p, 30.0);
    assert!(!p.servo_feedback().homed);
    assert!((p.gap_mm() - 1.0).abs() < 1e-9);
    p.apply(ScriptAction::ClearJam);
    run(&mut p, 1.0);
    let fb = p.servo_feedback();
    assert!(fb.homed && fb.in_position && !fb.moving, "{fb:?}");
    assert_eq!(fb.position_pulses, 0);
    assert!(p.gap_mm().abs() < 1e-9);
}

/// At the default limit a reference run held up by a jam trips AL.52 once the search's
/// command is 1 mm below the stalled motor (0.1 s at 10 mm/s), as a real drive's homing
/// against an obstacle does; the baffle stays on the jam after it clears (servo off, brake
/// on), and after the reset a new reference run homes.
#[test]
fn a_reference_run_held_up_by_a_jam_trips_the_alarm_and_homes_after_the_reset() {
    let mut p = enabled_plant(&quiet());
    p.apply(ScriptAction::JamBaffle { at_mm: 1.0 });
    p.servo_command(&cmd(1, ServoCommandKind::Home { speed_pps: 1000 }));
    run(&mut p, 30.0);
    let fb = p.servo_feedback();
    assert_eq!(
        fb.alarm_code,
        plc::image::DRIVE_ALARM_ERROR_EXCESSIVE,
        "{fb:?}"
    );
    assert!(!fb.homed && !fb.servo_on && !fb.moving, "{fb:?}");
    p.apply(ScriptAction::ClearJam);
    run(&mut p, 1.0);
    assert!((p.gap_mm() - 1.0).abs() < 1e-9, "{} mm", p.gap_mm());
    p.servo_command(&cmd(2, ServoCommandKind::ResetAlarm));
    p.servo_command(&cmd(3, ServoCommandKind::Home { speed_pps: 1000 }));
    run(&mut p, 1.0);
    let fb = p.servo_feedback();
    assert!(fb.homed && fb.in_position && fb.alarm_code == 0, "{fb:?}");
    assert!(p.gap_mm().abs() < 1e-9);
}
