//! The station program against the simulated plant in virtual time: every state transition
//! and safety rule, one scenario per test.

use feedstation::config::{self, Loaded};
use feedstation::sim::Lockstep;
use plant::{Animal, ScriptAction};
use plc::events::{Alarm, EventKind, FeedOutcome};
use plc::image::{DigitalInput as DI, DigitalOutput as DQ, ServoCommandKind};
use plc::program::Command;

fn loaded(edit: impl FnOnce(&mut Loaded)) -> Loaded {
    let mut l = config::embedded_sim().expect("embedded config");
    // A quiet world by default: animals only when a test calls them.
    l.config.plant.first_arrival_s = Some(1e9);
    edit(&mut l);
    l
}

fn station(edit: impl FnOnce(&mut Loaded)) -> Lockstep {
    Lockstep::new(&loaded(edit)).expect("station builds")
}

/// A station homed and idle, with the lamb (tag 300) about to arrive.
fn ready(edit: impl FnOnce(&mut Loaded)) -> Lockstep {
    let mut s = station(edit);
    assert!(
        s.run_until(5.0, |s| s.state() == "idle"),
        "never got idle: {}",
        s.state()
    );
    s
}

fn arrive(s: &mut Lockstep) {
    s.plant.apply(ScriptAction::ArriveNow);
}

fn count(s: &Lockstep, f: impl Fn(&EventKind) -> bool) -> usize {
    s.events.iter().filter(|e| f(&e.kind)).count()
}

fn alarm_raised(s: &Lockstep, a: Alarm) -> bool {
    count(
        s,
        |k| matches!(k, EventKind::AlarmRaised { alarm, .. } if *alarm == a),
    ) > 0
}

fn run_to_state(s: &mut Lockstep, state: &str, max_s: f64) {
    assert!(
        s.run_until(max_s, |s| s.state() == state),
        "never reached {state}; now {} with alarms {:?}",
        s.state(),
        s.program.alarms()
    );
}

fn moves_up_after(s: &Lockstep, t_ms: f64) -> usize {
    s.commands
        .iter()
        .filter(|c| c.t_ms > t_ms)
        .filter(|c| matches!(c.command.kind, ServoCommandKind::MoveAbs { target_pulses, .. } if target_pulses > 0))
        .count()
}

#[test]
fn power_up_homes_before_anything_else() {
    let mut s = station(|_| {});
    run_to_state(&mut s, "idle", 5.0);
    let first = &s.commands[0];
    assert!(matches!(
        first.command.kind,
        ServoCommandKind::Home { speed_pps: 1000 }
    ));
    assert!(s.plant.servo_feedback().homed);
    assert!(s.plant.gap_mm() < 1e-9, "baffle not closed after homing");
    assert!(s.plant.digital_output(DQ::ReadyLamp));
}

#[test]
fn a_full_feed_cycle_goes_through_every_state_and_records_the_feed() {
    let mut s = ready(|_| {});
    arrive(&mut s);
    let mut seen = vec![];
    s.run_until(10.0, |s| {
        if seen.last() != Some(&s.state()) {
            seen.push(s.state());
        }
        s.results.len() == 1
    });
    assert_eq!(
        seen,
        vec![
            "idle",
            "await_intent",
            "opening",
            "holding",
            "closing",
            "settling",
            "idle"
        ]
    );
    let r = &s.results[0];
    assert_eq!(r.outcome, FeedOutcome::Completed);
    // The program's own estimate (from measured positions) matches its plan within the
    // 1 ms scan quantisation of the hold: 1 ms at 604 g/s is 0.6 g.
    assert!((r.estimated_g - 300.0).abs() < 1.5, "{}", r.estimated_g);
    assert!(r.measured_g.is_some());
    assert_eq!(s.program.counters().feeds_completed, 1);
    assert!(s.plant.gap_mm() < 1e-9);
}

#[test]
fn hold_excludes_the_stroke_and_the_naive_formula_overfeeds() {
    // The plant flows exactly at the profile's rate: any error is the dosing rule's own.
    let exact = |l: &mut Loaded| {
        l.config.plant.rate_scale.insert("A".into(), 604.0 / 625.3);
    };
    let mut timed = ready(exact);
    arrive(&mut timed);
    timed.run_until(10.0, |s| !s.results.is_empty());
    let mut naive = ready(|l| {
        exact(l);
        l.config.feed.mode = plc::config::DosingMode::Naive;
    });
    arrive(&mut naive);
    naive.run_until(10.0, |s| !s.results.is_empty());
    let t = timed.results[0].measured_g.unwrap();
    let n = naive.results[0].measured_g.unwrap();
    // Timed: within the 1 ms hold quantisation (0.6 g) plus a margin for the rate curve's
    // interpolation of the flow during the stroke, both under 1 %.
    assert!((t - 300.0).abs() / 300.0 < 0.01, "timed {t}");
    // Naive overfeeds by the stroke's deficit: at 200 mm/s over 28 mm it is tens of grams.
    assert!(n - 300.0 > 30.0, "naive {n}");
}

#[test]
fn estop_in_each_state_halts_latches_and_needs_release_and_reset() {
    for target in ["homing", "idle", "opening", "holding", "closing", "manual"] {
        let mut s = station(|_| {});
        if target != "homing" {
            run_to_state(&mut s, "idle", 5.0);
        }
        if target == "manual" {
            s.plant.apply(ScriptAction::AutoMode { on: false });
        } else if target != "homing" && target != "idle" {
            arrive(&mut s);
        }
        run_to_state(&mut s, target, 10.0);
        s.plant.apply(ScriptAction::PressEstop);
        s.step();
        assert_eq!(s.state(), "estop", "from {target}");
        let halt = s.commands.last().unwrap();
        assert!(
            matches!(halt.command.kind, ServoCommandKind::Halt),
            "from {target}"
        );
        assert!(alarm_raised(&s, Alarm::EstopPressed));
        let t_stop = s.t_ms;
        let pos = s.plant.gap_mm();
        s.run_for(1.0);
        assert!(
            !s.plant.digital_output(DQ::ServoEnable),
            "drive still enabled"
        );
        assert!(
            (s.plant.gap_mm() - pos).abs() < 1e-9,
            "baffle moved after e-stop"
        );
        // Reset while still pressed: refused.
        s.plant.apply(ScriptAction::PressReset);
        s.run_for(0.5);
        assert_eq!(s.state(), "estop");
        assert_eq!(
            count(&s, |k| matches!(
                k,
                EventKind::Reset {
                    accepted: false,
                    refused: Some(plc::events::ResetRefused::EstopPressed)
                }
            )),
            1,
            "from {target}: a refused reset names the pressed e-stop"
        );
        // Released but not reset: still latched.
        s.plant.apply(ScriptAction::ReleaseEstop);
        s.run_for(1.0);
        assert_eq!(s.state(), "estop");
        assert_eq!(moves_up_after(&s, t_stop), 0);
        // Reset: homing first, then idle.
        s.plant.apply(ScriptAction::PressReset);
        run_to_state(&mut s, "homing", 1.0);
        run_to_state(&mut s, "idle", 10.0);
        assert!(s.program.alarms().is_empty(), "{:?}", s.program.alarms());
        assert!(s.plant.gap_mm() < 1e-9);
        if ["opening", "holding", "closing"].contains(&target) {
            assert_eq!(s.results.len(), 1, "from {target}");
            assert_eq!(s.results[0].outcome, FeedOutcome::Aborted);
        }
    }
}

/// An emergency stop in the hold halts the baffle open (28 mm for the lamb), and feed flows
/// until the reset. The reset's reference run closed it at the homing speed (10 mm/s: 2.8 s
/// from 28 mm). The drive keeps its reference through the stop (its power stage off, its
/// encoder still read), so the reset now closes the baffle by an absolute move at the feed
/// speed first, then runs the reference run from closed. Before, the reference run was the
/// first command after the reset.
#[test]
fn a_reset_after_an_estop_in_the_hold_closes_at_the_feed_speed_then_homes() {
    let mut s = ready(|_| {});
    arrive(&mut s);
    run_to_state(&mut s, "holding", 5.0);
    s.plant.apply(ScriptAction::PressEstop);
    s.run_for(0.5);
    let open_mm = s.plant.gap_mm();
    assert!(open_mm > 20.0, "halted at {open_mm} mm");
    s.plant.apply(ScriptAction::ReleaseEstop);
    s.run_for(0.2);
    let t_reset = s.t_ms;
    s.plant.apply(ScriptAction::PressReset);
    assert!(
        s.run_until(5.0, |s| s.plant.gap_mm() < 1e-6),
        "never closed"
    );
    let took_ms = s.t_ms - t_reset;
    // The stroke at 200 mm/s and 4000 mm/s² over 28 mm is 0.19 s; the rest is the reset's
    // press and the drive's power stage coming back on. The reference run alone takes
    // 28 / 10 = 2.8 s, so 1 s tells the two apart with room for both.
    assert!(took_ms < 1000.0, "closed {took_ms} ms after the reset");
    let after: Vec<ServoCommandKind> = s
        .commands
        .iter()
        .filter(|c| c.t_ms >= t_reset)
        .map(|c| c.command.kind)
        .collect();
    let feed_speed = (200.0 * s.program.config().servo.pulses_per_mm).round() as u32;
    assert!(
        matches!(
            after.first(),
            Some(ServoCommandKind::MoveAbs { target_pulses: 0, speed_pps, .. })
                if *speed_pps == feed_speed
        ),
        "{after:?}"
    );
    run_to_state(&mut s, "idle", 5.0);
    assert!(
        s.commands
            .iter()
            .filter(|c| c.t_ms >= t_reset)
            .any(|c| matches!(c.command.kind, ServoCommandKind::Home { .. })),
        "no reference run after the close"
    );
    assert!(s.program.alarms().is_empty(), "{:?}", s.program.alarms());
    assert_eq!(s.results.len(), 1);
    assert_eq!(s.results[0].outcome, FeedOutcome::Aborted);
}

/// A jog in maintenance lifts the baffle over the hopper and feed flows (at 10 mm/s to 15 mm
/// and back, about 180 g). Before, that mass was told nowhere and the fill term's mass
/// dispensed since the refill missed it. Now the program sums what the bin's curve gives for
/// the openings it reads and, once the baffle is read closed, tells it and adds it to the
/// fill term.
#[test]
fn feed_a_jog_lets_out_is_estimated_told_and_added_to_the_fill_term() {
    // The plant flows exactly at the first profile's curve (class A, 604 g/s at 28 mm), the
    // bin's pellets before any feed: what is left is the program's integration.
    let mut s = ready(|l| {
        l.config.plant.rate_scale.insert("A".into(), 604.0 / 625.3);
    });
    s.plant.apply(ScriptAction::AutoMode { on: false });
    run_to_state(&mut s, "manual", 1.0);
    let hopper0 = s.plant.hopper_g();
    let fill0 = s.program.learned().hopper.dispensed_g;
    s.plant.apply(ScriptAction::JogUp { on: true });
    s.run_until(3.0, |s| s.plant.gap_mm() >= 15.0);
    s.plant.apply(ScriptAction::JogUp { on: false });
    s.run_for(0.3);
    assert!(
        count(&s, |k| matches!(k, EventKind::DischargedOutsideFeed { .. })) == 0,
        "told while the baffle is open"
    );
    s.plant.apply(ScriptAction::JogDown { on: true });
    assert!(
        s.run_until(5.0, |s| s.plant.gap_mm() < 1e-6),
        "never closed"
    );
    s.run_for(0.2);
    let told: Vec<(f64, String)> = s
        .events
        .iter()
        .filter_map(|e| match &e.kind {
            EventKind::DischargedOutsideFeed {
                estimated_g, cause, ..
            } => Some((*estimated_g, cause.clone())),
            _ => None,
        })
        .collect();
    assert_eq!(told.len(), 1, "{told:?}");
    let (grams, cause) = &told[0];
    assert_eq!(cause, "a jog in maintenance");
    let out_g = hopper0 - s.plant.hopper_g();
    assert!(out_g > 100.0, "the jog let out only {out_g} g");
    // Both integrate the same curve per 1 ms step; the program reads the position one scan
    // late, which the rise and the fall at the same speed cancel (measured: under 1e-5).
    // 1 % is the bound for a curve read at a position one scan old over a 3 s jog.
    assert!(
        (grams - out_g).abs() / out_g < 0.01,
        "told {grams} g, the hopper lost {out_g} g"
    );
    let fill = s.program.learned().hopper.dispensed_g - fill0;
    assert!((fill - grams).abs() < 1e-9, "fill term moved by {fill} g");
    assert!((s.program.counters().outside_feeds_g - grams).abs() < 1e-9);
    // No animal's feed: nothing for the ledger.
    assert!(s.results.is_empty());
}

#[test]
fn upper_limit_while_jogging_stops_the_jog_and_latches() {
    let mut s = ready(|l| l.config.plant.upper_limit_mm = 20.0);
    s.plant.apply(ScriptAction::AutoMode { on: false });
    run_to_state(&mut s, "manual", 1.0);
    s.plant.apply(ScriptAction::JogUp { on: true });
    s.run_until(5.0, |s| s.plant.digital_input(DI::UpperLimit));
    s.step();
    assert!(alarm_raised(&s, Alarm::UpperLimitHit));
    assert!(matches!(
        s.commands.last().unwrap().command.kind,
        ServoCommandKind::Halt
    ));
    let here = s.plant.gap_mm();
    s.run_for(1.0);
    assert!(
        (s.plant.gap_mm() - here).abs() < 1e-9,
        "moved on after the limit"
    );
    assert!(here < 20.5);
    // Latched, but still in maintenance: the technician can get the baffle off the switch.
    assert_eq!(s.state(), "manual");
    // Jogging up stays refused while the switch is on.
    s.plant.apply(ScriptAction::JogUp { on: false });
    s.plant.apply(ScriptAction::JogUp { on: true });
    s.run_for(0.5);
    assert!(
        (s.plant.gap_mm() - here).abs() < 1e-9,
        "jogged up on the limit"
    );
    s.plant.apply(ScriptAction::JogUp { on: false });
    // A reset is refused while the switch is on.
    s.plant.apply(ScriptAction::PressReset);
    s.run_for(0.2);
    assert_eq!(
        count(&s, |k| matches!(
            k,
            EventKind::Reset {
                accepted: false,
                refused: Some(plc::events::ResetRefused::UpperLimit)
            }
        )),
        1,
        "a refused reset names the upper limit switch"
    );
    // Jogging down leaves the switch; the alarm stays latched until a reset.
    s.plant.apply(ScriptAction::JogDown { on: true });
    assert!(s.run_until(5.0, |s| !s.plant.digital_input(DI::UpperLimit)));
    s.run_for(0.5);
    s.plant.apply(ScriptAction::JogDown { on: false });
    assert!(s.plant.gap_mm() < here - 1.0, "jog down did not move");
    assert!(s.program.alarms().contains(&Alarm::UpperLimitHit));
    s.plant.apply(ScriptAction::PressReset);
    s.run_for(0.2);
    assert!(!s.program.alarms().contains(&Alarm::UpperLimitHit));
    // Back to automatic: the reference run closes the baffle and the station feeds again.
    s.plant.apply(ScriptAction::AutoMode { on: true });
    run_to_state(&mut s, "idle", 10.0);
    assert!(s.plant.gap_mm() < 0.2);
}

#[test]
fn jog_moves_only_while_pressed_and_leaving_manual_homes() {
    let mut s = ready(|_| {});
    s.plant.apply(ScriptAction::AutoMode { on: false });
    run_to_state(&mut s, "manual", 1.0);
    s.plant.apply(ScriptAction::JogUp { on: true });
    s.run_for(0.5);
    s.plant.apply(ScriptAction::JogUp { on: false });
    s.run_for(0.2);
    let up = s.plant.gap_mm();
    assert!(up > 3.0 && up < 6.0, "jogged to {up} mm at 10 mm/s");
    s.run_for(0.5);
    assert!((s.plant.gap_mm() - up).abs() < 1e-9);
    s.plant.apply(ScriptAction::AutoMode { on: true });
    run_to_state(&mut s, "homing", 1.0);
    run_to_state(&mut s, "idle", 10.0);
    assert!(s.plant.gap_mm() < 1e-9);
}

#[test]
fn a_commanded_jog_stops_when_its_lease_is_not_renewed() {
    use plc::program::COMMAND_JOG_LEASE_MS;
    let mut s = ready(|_| {});
    s.plant.apply(ScriptAction::AutoMode { on: false });
    run_to_state(&mut s, "manual", 1.0);
    // Renewed every 150 ms for 1 s, as the panel does while the button is held: it moves on.
    for _ in 0..7 {
        s.command(Command::JogUp { on: true });
        s.run_for(0.15);
    }
    let renewed = s.plant.gap_mm();
    assert!(renewed > 8.0, "a renewed jog reached only {renewed} mm");
    // Then the panel goes silent without an `off`: the jog stops one lease later.
    s.run_for(COMMAND_JOG_LEASE_MS / 1000.0 + 0.1);
    let stopped = s.plant.gap_mm();
    s.run_for(1.0);
    assert!(
        (s.plant.gap_mm() - stopped).abs() < 1e-9,
        "still moving {} s after the last jog command",
        COMMAND_JOG_LEASE_MS / 1000.0 + 1.1
    );
    // 10 mm/s for at most 1.05 s of commands plus one lease.
    assert!(
        stopped < 10.0 * (1.05 + COMMAND_JOG_LEASE_MS / 1000.0) + 0.5,
        "{stopped}"
    );
    // An explicit `off` stops it at once.
    s.command(Command::JogDown { on: true });
    s.run_for(0.2);
    s.command(Command::JogDown { on: false });
    s.run_for(0.05);
    let here = s.plant.gap_mm();
    s.run_for(0.3);
    assert!((s.plant.gap_mm() - here).abs() < 1e-9);
    assert!(
        here < stopped - 1.0,
        "jog down did not move: {here} vs {stopped}"
    );
}

#[test]
fn servo_link_lost_while_open_faults_attempts_to_close_and_records_interrupted() {
    let mut s = ready(|_| {});
    arrive(&mut s);
    run_to_state(&mut s, "holding", 5.0);
    s.down.servo = true;
    s.run_for(0.3);
    assert!(alarm_raised(&s, Alarm::ServoLinkLost));
    assert_eq!(s.state(), "fault");
    // The closing command is waiting for the link.
    assert!(matches!(
        s.commands.last().unwrap().command.kind,
        ServoCommandKind::MoveAbs {
            target_pulses: 0,
            ..
        }
    ));
    s.down.servo = false;
    s.run_for(1.0);
    assert!(
        s.plant.gap_mm() < 1e-9,
        "closing attempt did not reach the drive"
    );
    assert_eq!(s.results.len(), 1);
    assert_eq!(s.results[0].outcome, FeedOutcome::Interrupted);
    // No further feeds until reset.
    s.run_for(1.0);
    arrive(&mut s);
    s.run_for(5.0);
    assert_eq!(s.results.len(), 1);
    s.plant.apply(ScriptAction::PressReset);
    run_to_state(&mut s, "idle", 10.0);
}

#[test]
fn reader_lost_raises_an_alarm_and_a_stale_tag_never_feeds() {
    let mut s = ready(|l| {
        l.config.plant.dwell_s = 3.0;
        // Only the animals this test calls: after the lamb leaves, the plant draws the next
        // arrival (5 s mean), and a draw under 4 s brought the ewe, read and fed, before the
        // reader went down (the old test passed on its draw's luck).
        l.config.plant.mean_interarrival_s = 1e9;
    });
    arrive(&mut s);
    s.run_until(5.0, |s| s.results.len() == 1);
    s.run_for(4.0); // the lamb leaves
    s.down.reader = true;
    arrive(&mut s); // the ewe arrives while the reader is down
    s.run_for(2.0);
    assert!(alarm_raised(&s, Alarm::ReaderLost));
    assert_eq!(s.results.len(), 1, "fed from a stale frame");
    s.down.reader = false;
    s.run_until(3.0, |s| s.results.len() == 2);
    assert_eq!(s.results.len(), 2);
    assert!(!s.program.alarms().contains(&Alarm::ReaderLost));
}

#[test]
fn dio_lost_faults_and_closes() {
    let mut s = ready(|_| {});
    arrive(&mut s);
    run_to_state(&mut s, "holding", 5.0);
    s.down.dio = true;
    s.run_for(0.5);
    assert!(alarm_raised(&s, Alarm::DioLost));
    assert_eq!(s.state(), "fault");
    assert!(s.plant.gap_mm() < 1e-9);
}

#[test]
fn servo_alarm_during_hold_leaves_it_to_max_open_time_and_reset_recovers() {
    let mut s = ready(|l| l.config.safety.max_open_ms = 1500.0);
    arrive(&mut s);
    run_to_state(&mut s, "holding", 5.0);
    s.plant.apply(ScriptAction::ServoAlarm { code: 21 });
    s.run_for(0.1);
    assert!(alarm_raised(&s, Alarm::ServoAlarm));
    assert_eq!(s.state(), "fault");
    s.run_for(2.0);
    assert!(alarm_raised(&s, Alarm::MaxOpenTime));
    s.plant.apply(ScriptAction::PressReset);
    run_to_state(&mut s, "idle", 10.0);
    assert_eq!(s.plant.servo_feedback().alarm_code, 0);
    assert!(s.plant.gap_mm() < 1e-9);
    assert_eq!(s.results[0].outcome, FeedOutcome::Aborted);
}

#[test]
fn a_move_that_does_not_finish_in_time_faults_and_closes() {
    let mut s = ready(|l| l.config.servo.move_timeout_ms = 50.0);
    arrive(&mut s);
    s.run_for(3.0);
    assert!(alarm_raised(&s, Alarm::MoveTimeout));
    assert_eq!(s.state(), "fault");
    assert!(s.plant.gap_mm() < 1e-9);
}

#[test]
fn homing_that_does_not_finish_in_time_faults() {
    let mut s = station(|l| l.config.servo.homing_timeout_ms = 50.0);
    s.run_for(1.0);
    assert!(alarm_raised(&s, Alarm::HomingFailed));
    assert_eq!(s.state(), "fault");
}

/// The detail of the first `ServoAlarm` raised.
fn servo_alarm_detail(s: &Lockstep) -> Option<String> {
    s.events.iter().find_map(|e| match &e.kind {
        EventKind::AlarmRaised {
            alarm: Alarm::ServoAlarm,
            detail,
        } => Some(detail.clone()),
        _ => None,
    })
}

/// A pellet jams under the baffle while it holds open: the close stalls the motor on the
/// jam, and as the drive's command passes 1 mm below it (`plant.following_error_limit_pulses`)
/// the drive trips its following-error alarm (AL.52): servo off, the brake holding the
/// baffle 2 mm up. The program faults on the drive's alarm, naming it, well before its own
/// move time-out, and does not take the baffle for closed. Cleared, the jam releases
/// nothing (the brake holds); the reset clears the drive's alarm and the reference run closes
/// the baffle. Before the drive had its alarm, the stalled close ran into the program's
/// `MoveTimeout` (1 s), and the fault's close retries stalled on the jam too; before the
/// stall, the motor went on to the seat through a compliant coupling and the drive reported
/// 0 mm in position: only the home switch told of the jam.
#[test]
fn a_jammed_baffle_is_not_taken_for_closed() {
    let mut s = ready(|_| {});
    arrive(&mut s);
    run_to_state(&mut s, "holding", 5.0);
    s.plant.apply(ScriptAction::JamBaffle { at_mm: 2.0 });
    run_to_state(&mut s, "closing", 5.0);
    let closing_at = s.t_ms;
    run_to_state(&mut s, "fault", 2.0);
    // The drive's alarm, before the closing move's time-out (`servo.move_timeout_ms`).
    let timeout = s.program.config().servo.move_timeout_ms;
    assert!(s.t_ms - closing_at < timeout, "{} ms", s.t_ms - closing_at);
    assert!(
        alarm_raised(&s, Alarm::ServoAlarm),
        "{:?}",
        s.program.alarms()
    );
    let detail = servo_alarm_detail(&s).unwrap();
    assert!(
        detail.contains("AL.52 error excessive") && detail.contains("following error"),
        "{detail}"
    );
    assert_eq!(
        s.plant.servo_feedback().alarm_code,
        plc::image::DRIVE_ALARM_ERROR_EXCESSIVE
    );
    assert!((s.plant.gap_mm() - 2.0).abs() < 1e-9);
    assert!(
        (s.program.position_mm(&s.inputs) - 2.0).abs() < 0.02,
        "the drive reads {} mm",
        s.program.position_mm(&s.inputs)
    );
    // Past the time-out: no MoveTimeout (the drive's alarm ended the move), no close verified.
    s.run_for(3.0);
    assert!(!alarm_raised(&s, Alarm::MoveTimeout));
    assert!(!alarm_raised(&s, Alarm::CloseNotVerified));
    assert_eq!(s.state(), "fault");
    assert!((s.plant.gap_mm() - 2.0).abs() < 1e-9);
    let why = s
        .program
        .left_open()
        .expect("the jammed baffle taken for closed");
    assert!(
        why.contains("2.00 mm") && why.contains("home switch open"),
        "{why}"
    );
    // The jam clears: the brake holds the baffle; the reset and its reference run close it.
    s.plant.apply(ScriptAction::ClearJam);
    s.run_for(1.0);
    assert!((s.plant.gap_mm() - 2.0).abs() < 1e-9);
    s.plant.apply(ScriptAction::PressReset);
    run_to_state(&mut s, "idle", 10.0);
    assert_eq!(s.plant.servo_feedback().alarm_code, 0);
    assert!(s.plant.gap_mm() < 1e-9);
    assert_eq!(s.program.left_open(), None);
}

/// A pellet jammed lower than the drive's following-error limit (0.5 mm, the limit 1 mm: a
/// pellet crushed flat) stalls the close within the limit: no drive alarm, and the close
/// runs into the program's move time-out, as every jam did before the drive had its alarm.
#[test]
fn a_jam_within_the_following_error_limit_times_the_close_out() {
    let mut s = ready(|_| {});
    arrive(&mut s);
    run_to_state(&mut s, "holding", 5.0);
    s.plant.apply(ScriptAction::JamBaffle { at_mm: 0.5 });
    run_to_state(&mut s, "closing", 5.0);
    let closing_at = s.t_ms;
    run_to_state(&mut s, "fault", 2.0);
    let timeout = s.program.config().servo.move_timeout_ms;
    assert!(s.t_ms - closing_at >= timeout, "{} ms", s.t_ms - closing_at);
    assert!(alarm_raised(&s, Alarm::MoveTimeout));
    assert!(!alarm_raised(&s, Alarm::ServoAlarm));
    assert!((s.plant.gap_mm() - 0.5).abs() < 1e-9);
}

/// A normal feed never trips the drive's following-error alarm at the default limit: over
/// a whole feed cycle (reference run, opening, hold, close, settling) with the benchmark's
/// gear backlash, the following error stays at 0 (the model's motor follows its command
/// unless the baffle is blocked) and the drive raises nothing.
#[test]
fn a_full_feed_cycle_never_nears_the_following_error_limit() {
    let mut s = station(|l| l.config.plant.backlash_mm = 0.1);
    let limit_mm = f64::from(plant::PlantConfig::default().following_error_limit_pulses)
        / plant::PlantConfig::default().pulses_per_mm;
    let mut worst: f64 = 0.0;
    let mut track = |s: &mut Lockstep, secs: f64, until: &dyn Fn(&Lockstep) -> bool| {
        s.run_until(secs, |s| {
            worst = worst.max(s.plant.following_error_mm().abs());
            until(s)
        })
    };
    assert!(track(&mut s, 5.0, &|s| s.state() == "idle"));
    arrive(&mut s);
    assert!(track(&mut s, 10.0, &|s| !s.results.is_empty()));
    assert_eq!(s.results[0].outcome, FeedOutcome::Completed);
    assert!(!alarm_raised(&s, Alarm::ServoAlarm));
    assert_eq!(s.plant.servo_feedback().alarm_code, 0);
    assert!(worst < 0.01 * limit_mm, "following error up to {worst} mm");
}

/// A station whose baffle has less travel than its controller's configuration allows (the
/// plant's upper limit switch at 25 mm, its end stop at 26 mm, the lamb's profile at 28 mm):
/// the opening move trips the limit switch, the program stops the drive and faults, and the
/// baffle stops at the mechanical stop, it does not overrun it while the drive brakes (it
/// passes the switch at about 155 mm/s, which takes 3 mm to brake at 4000 mm/s²). Without
/// an end stop (the plant had none) the baffle went on to about 28 mm. The drive's command
/// brakes on past the stop, so its following error passes the limit (1 mm) and the drive
/// trips AL.52: servo off, the baffle held at the stop. Before the drive had its alarm, the
/// fault's close brought the baffle down at once; now the reset does, by its reference run
/// (a reset out of a fault is allowed on the limit switch for that run).
#[test]
fn an_opening_past_the_baffle_travel_stops_at_the_end_stop_and_faults() {
    let mut s = ready(|l| {
        l.config.plant.upper_limit_mm = 25.0;
        l.config.plant.end_stop_mm = Some(26.0);
    });
    arrive(&mut s);
    run_to_state(&mut s, "opening", 5.0);
    // The highest the baffle goes, through the fault.
    let mut highest: f64 = 0.0;
    s.run_until(3.0, |s| {
        highest = highest.max(s.plant.gap_mm());
        false
    });
    assert!(
        alarm_raised(&s, Alarm::UpperLimitHit),
        "{:?}",
        s.program.alarms()
    );
    assert!(
        alarm_raised(&s, Alarm::ServoAlarm),
        "{:?}",
        s.program.alarms()
    );
    let detail = servo_alarm_detail(&s).unwrap();
    assert!(detail.contains("AL.52"), "{detail}");
    assert_eq!(s.state(), "fault");
    assert!(highest > 25.0 && highest <= 26.0 + 1e-9, "{highest} mm");
    assert!(
        (s.plant.gap_mm() - 26.0).abs() < 1e-9,
        "{} mm",
        s.plant.gap_mm()
    );
    // The reset: the drive's alarm cleared, the reference run brings the baffle down; the
    // feed was recorded as aborted.
    s.plant.apply(ScriptAction::PressReset);
    run_to_state(&mut s, "idle", 10.0);
    assert!(s.plant.gap_mm() < 1e-9, "{} mm", s.plant.gap_mm());
    assert_eq!(s.plant.servo_feedback().alarm_code, 0);
    assert_eq!(s.results.len(), 1);
    assert_eq!(s.results[0].outcome, FeedOutcome::Aborted);
}

#[test]
fn unknown_and_invalid_tags_do_not_feed() {
    let mut s = ready(|l| {
        l.config.plant.animals = vec![
            Animal {
                tag: 999,
                pellet_class: "A".into(),
                bad_check: false,
            },
            Animal {
                tag: 300,
                pellet_class: "A".into(),
                bad_check: true,
            },
        ];
        l.config.plant.dwell_s = 3.0;
    });
    arrive(&mut s);
    s.run_for(4.0);
    arrive(&mut s);
    s.run_for(4.0);
    assert_eq!(
        count(&s, |k| matches!(k, EventKind::UnknownTag { tag: 999 })),
        1
    );
    assert!(count(&s, |k| matches!(k, EventKind::TagInvalid { .. })) >= 2);
    assert!(s.results.is_empty());
    assert_eq!(moves_up_after(&s, 0.0), 0);
}

#[test]
fn debounce_needs_consecutive_reads() {
    let mut s = ready(|l| l.config.acquisition.debounce_reads = 3);
    let t0 = s.t_ms;
    arrive(&mut s);
    s.run_until(5.0, |s| {
        s.state() == "await_intent" || s.state() == "opening"
    });
    // First frame 0.3 s after arrival, then every 0.5 s: the third is at 1.3 s.
    let dt = s.t_ms - t0;
    assert!((1300.0..1310.0).contains(&dt), "{dt}");
}

#[test]
fn the_same_tag_within_the_repeat_window_is_ignored() {
    let mut s = ready(|l| {
        l.config.plant.dwell_s = 2.0;
        l.config.acquisition.repeat_window_ms = 10_000.0;
        l.config.plant.animals = vec![Animal {
            tag: 300,
            pellet_class: "A".into(),
            bad_check: false,
        }];
    });
    s.plant.apply(ScriptAction::ArriveNow);
    s.run_for(3.0);
    arrive(&mut s);
    s.run_for(3.0);
    assert_eq!(s.results.len(), 1);
    assert_eq!(
        count(&s, |k| matches!(
            k,
            EventKind::TagRepeatIgnored { tag: 300 }
        )),
        1
    );
    s.run_for(6.0);
    arrive(&mut s);
    s.run_for(3.0);
    assert_eq!(s.results.len(), 2, "not fed after the window");
}

#[test]
fn one_feed_per_arrival_even_if_the_animal_stays() {
    let mut s = ready(|l| {
        l.config.plant.dwell_s = 30.0;
        l.config.acquisition.repeat_window_ms = 0.0;
    });
    arrive(&mut s);
    s.run_for(25.0);
    assert_eq!(s.results.len(), 1);
}

#[test]
fn empty_bin_blocks_feeding_until_refilled() {
    let mut s = ready(|l| l.config.plant.refill_after_s = 5.0);
    s.plant.apply(ScriptAction::EmptyHopper);
    s.step();
    s.step();
    assert!(alarm_raised(&s, Alarm::BinEmpty));
    arrive(&mut s);
    s.run_for(3.0);
    assert!(s.results.is_empty());
    s.run_for(3.0); // refilled
    assert!(!s.program.alarms().contains(&Alarm::BinEmpty));
    arrive(&mut s);
    s.run_until(10.0, |s| !s.results.is_empty());
    assert_eq!(s.results.len(), 1);
}

#[test]
fn ledger_failure_blocks_the_feed_before_the_baffle_opens() {
    let mut s = ready(|_| {});
    s.ledger_fails = true;
    arrive(&mut s);
    s.run_for(3.0);
    assert!(alarm_raised(&s, Alarm::LedgerFailed));
    assert_eq!(
        moves_up_after(&s, 0.0),
        0,
        "opened without a durable intent"
    );
    assert_eq!(s.state(), "idle");
    assert!(!s.plant.digital_output(DQ::ReadyLamp));
    // Fixed store and a reset: feeding resumes.
    s.ledger_fails = false;
    s.plant.apply(ScriptAction::PressReset);
    s.run_for(0.5);
    s.run_for(8.0);
    arrive(&mut s);
    s.run_until(10.0, |s| s.results.len() > 1);
    // The refused feed's result went out too (aborted, never opened), so the ledger has it
    // closed should its intent have been written after all; then the fed one.
    assert_eq!(s.results.len(), 2);
    assert_eq!(s.results[0].outcome, FeedOutcome::Aborted);
    assert_eq!(s.results[0].actual_hold_ms, 0.0);
    assert_eq!(s.results[1].outcome, FeedOutcome::Completed);
}

#[test]
fn shutdown_during_hold_closes_and_records_aborted() {
    let mut s = ready(|_| {});
    arrive(&mut s);
    run_to_state(&mut s, "holding", 5.0);
    s.command(Command::Shutdown);
    run_to_state(&mut s, "off", 2.0);
    assert!(s.plant.gap_mm() < 1e-9);
    assert_eq!(s.results[0].outcome, FeedOutcome::Aborted);
    assert!(s.program.is_off());
}

/// Paused, the simulated station feeds no animal that comes, and says so for its visit
/// (review s57: the visit left no event).
#[test]
fn inhibit_blocks_new_feeds() {
    let mut s = ready(|_| {});
    s.command(Command::Inhibit { on: true });
    arrive(&mut s);
    s.run_for(5.0);
    assert!(s.results.is_empty());
    assert_eq!(
        count(&s, |k| matches!(
            k,
            EventKind::FeedingPaused { paused: true }
        )),
        1
    );
    assert_eq!(
        count(&s, |k| matches!(
            k,
            EventKind::NotFed { tag: 300, reason } if reason.contains("paused")
        )),
        1
    );
}

#[test]
fn ration_below_the_stroke_mass_is_refused() {
    let mut s = ready(|l| l.config.roster[0].ration_g = 50.0);
    arrive(&mut s);
    s.run_for(3.0);
    assert!(s.results.is_empty());
    assert_eq!(
        count(&s, |k| matches!(
            k,
            EventKind::RationNotFeasible { tag: 300, .. }
        )),
        1
    );
}

#[test]
fn a_day_of_feeding_is_deterministic() {
    let go = || {
        let mut s = station(|l| {
            l.config.plant.first_arrival_s = Some(2.0);
            l.config.plant.random_order = true;
            l.config.plant.flow_sd_rel = 0.003;
        });
        s.run_for(120.0);
        (
            s.commands.clone(),
            s.results
                .iter()
                .map(|r| (r.feed_id, r.measured_g))
                .collect::<Vec<_>>(),
        )
    };
    let (a, b) = (go(), go());
    assert!(a.1.len() >= 5, "{} feeds", a.1.len());
    assert_eq!(a, b);
}

#[test]
fn an_image_nobody_filled_is_not_taken_for_a_pressed_estop_or_a_healthy_station() {
    use plc::image::{InputImage, OutputImage};
    use plc::program::{Program, ScanIo, Tick};
    let l = loaded(|_| {});
    let mut p = Program::new(
        l.program(),
        &l.rates,
        Box::new(plc::rations::FixedRation),
        1,
    )
    .unwrap();
    let (inp, mut out, mut io) = (
        InputImage::default(),
        OutputImage::default(),
        ScanIo::default(),
    );
    for k in 0..2100 {
        let tick = Tick {
            mono_ms: k as f64,
            wall_ms: 0,
        };
        p.scan(tick, &inp, &mut out, &mut io);
    }
    assert!(!p.alarms().contains(&Alarm::EstopPressed));
    // After the first contact's grace (2 s) the silence is an alarm; the only move is a
    // closing attempt.
    assert!(p.alarms().contains(&Alarm::DioLost));
    assert_eq!(p.state().name(), "fault");
    assert!(
        !matches!(out.servo.kind, ServoCommandKind::MoveAbs { target_pulses, .. } if target_pulses > 0)
    );
}

/// After a power cut with the baffle left open, the drive's counter reads 0 wherever the
/// baffle is. Before, a fault during the power-up reference run (here the I/O module's link
/// lost for longer than `comm_loss_ms`) commanded its absolute "close" to 0 pulses: for an
/// unreferenced drive that is the power-up position, so the baffle went back *up* and stayed
/// open over the live hopper. Now a fault closes by an absolute move only on a drive
/// referenced since the start; here it stops the reference run, and the reset's run closes.
#[test]
fn a_lost_io_module_during_the_power_up_reference_run_lifts_nothing() {
    let mut s = station(|l| l.config.plant.start_position_mm = 20.0);
    // The reference run starts and drives down at 10 mm/s.
    run_to_state(&mut s, "homing", 5.0);
    s.run_for(0.8);
    let gap_at_fault = s.plant.gap_mm();
    assert!(gap_at_fault < 15.0 && gap_at_fault > 5.0, "{gap_at_fault}");
    // The I/O module stops answering (the drive's link is fine).
    s.down.dio = true;
    s.run_for(0.4);
    assert_eq!(s.state(), "fault");
    s.run_for(3.0);
    let gap = s.plant.gap_mm();
    assert!(
        gap <= gap_at_fault + 0.1,
        "the fault lifted the baffle from {gap_at_fault:.2} to {gap:.2} mm"
    );
    assert!(
        !s.commands
            .iter()
            .any(|c| matches!(c.command.kind, ServoCommandKind::MoveAbs { .. })),
        "an absolute move went to the unreferenced drive"
    );
    // The link back and a reset: the reference run closes the baffle.
    s.down.dio = false;
    s.run_for(0.5);
    s.command(Command::Reset);
    run_to_state(&mut s, "idle", 5.0);
    assert!(s.plant.gap_mm().abs() < 0.2, "{}", s.plant.gap_mm());
}

/// The same with the drive's own link lost for 300 ms during the power-up reference run.
/// Before, the fault queued the absolute close, and when the link was back it reached a
/// drive still searching for its home switch, which went back up to its power-up position.
/// Now the fault queues a stop of the run instead.
#[test]
fn a_lost_servo_link_during_the_power_up_reference_run_lifts_nothing() {
    let mut s = station(|l| l.config.plant.start_position_mm = 20.0);
    run_to_state(&mut s, "homing", 5.0);
    s.run_for(0.5);
    s.down.servo = true;
    s.run_for(0.3);
    assert_eq!(s.state(), "fault");
    let gap_at_fault = s.plant.gap_mm();
    s.down.servo = false;
    s.run_for(3.0);
    let gap = s.plant.gap_mm();
    assert!(
        gap <= gap_at_fault + 0.1,
        "the fault lifted the baffle from {gap_at_fault:.2} to {gap:.2} mm"
    );
}

/// The plant flows exactly at the program's rate curve (the lamb's class A at its profile's
/// 604 g/s), so that any difference between the estimate and the plant's mass is the
/// integration's, not the rate model's.
fn exact_flow(l: &mut Loaded) {
    l.config.plant.rate_scale.insert("A".into(), 604.0 / 625.3);
}

/// A servo link lost while the opening move runs: the drive carries the move out to the
/// lamb's 28 mm, while the image keeps the position it last read, part of the way up. The
/// position is unread until the link is back and the fault's close is read; over that time
/// the estimate takes the feed's opening, since the move may have been carried out: an
/// upper bound of what flowed (`upper_bound`). Before, it took the last position read
/// (7 mm) for the whole outage, and the record said far less than the plant gave.
#[test]
fn a_servo_link_lost_in_the_opening_move_is_estimated_as_an_upper_bound() {
    let mut s = ready(exact_flow);
    let before = s.plant.stats().dispensed_g;
    arrive(&mut s);
    run_to_state(&mut s, "opening", 5.0);
    s.run_for(0.06);
    let read_mm = s.program.position_mm(&s.inputs);
    s.down.servo = true;
    s.run_for(1.0);
    assert!(alarm_raised(&s, Alarm::ServoLinkLost));
    assert!(
        s.plant.gap_mm() > 27.9,
        "the drive stopped at {}",
        s.plant.gap_mm()
    );
    s.down.servo = false;
    assert!(s.run_until(3.0, |s| s.results.len() == 1), "{}", s.state());
    s.run_for(1.0); // the last grains land
    let r = &s.results[0];
    let truth = s.plant.stats().dispensed_g - before;
    assert_eq!(r.outcome, FeedOutcome::Interrupted);
    assert_eq!(
        r.basis,
        Some(plc::ledger::EstimateBasis::UpperBound),
        "{r:?}"
    );
    // Unread from the scan the link read down to the scan before it read up again.
    assert_eq!(r.unread_ms, Some(1000.0), "{r:?}");
    // Not below what flowed; above it by at most the rest of the opening stroke taken at
    // 28 mm (under 0.2 s at 604 g/s: 121 g). Measured: 646.0 g against 609.4 g, the last
    // read 7.0 mm; the old code's 7 mm held gave about a third of it.
    assert!(
        r.estimated_g >= truth && r.estimated_g <= truth + 121.0,
        "estimate {:.1} g of {truth:.1} g, last read at {read_mm:.1} mm",
        r.estimated_g
    );
}

/// An emergency stop in the hold with the selector then turned to maintenance: the reset's
/// reference run, at the homing speed, is what closes the baffle (2.8 s from 28 mm). The
/// drive kept its reference through the stop, so its counter is still a height of the
/// baffle in that run (it clears its `homed` flag, not its counter, until the switch): the
/// position is read throughout, the estimate is the model's best figure (`positions`) and
/// matches the plant's mass. Before, the integration took no flow while the flag was clear,
/// and the record left out the reference run's flow.
#[test]
fn an_estop_closed_by_the_reference_run_is_estimated_from_positions() {
    let mut s = ready(exact_flow);
    let before = s.plant.stats().dispensed_g;
    arrive(&mut s);
    run_to_state(&mut s, "holding", 5.0);
    s.plant.apply(ScriptAction::PressEstop);
    s.run_for(0.5);
    s.plant.apply(ScriptAction::AutoMode { on: false });
    s.plant.apply(ScriptAction::ReleaseEstop);
    s.run_for(0.2);
    s.plant.apply(ScriptAction::PressReset);
    assert!(s.run_until(10.0, |s| s.results.len() == 1), "{}", s.state());
    s.run_for(1.0); // the last grains land
    let r = &s.results[0];
    let truth = s.plant.stats().dispensed_g - before;
    assert_eq!(r.outcome, FeedOutcome::Aborted);
    assert_eq!(
        r.basis,
        Some(plc::ledger::EstimateBasis::Positions),
        "{r:?}"
    );
    assert_eq!(r.unread_ms, Some(0.0));
    // The plant flows on the program's curve; what is left is the integration's rectangle
    // per 1 ms scan over the strokes' ramps (a scan of a 0.2 s stroke is 0.5 % of it, and
    // the ramps are a small part of the 1 g feed): 1 %. Measured: 1013.3 g against 1013.2 g.
    assert!(
        (r.estimated_g - truth).abs() < 0.01 * truth,
        "estimate {:.1} g of {truth:.1} g",
        r.estimated_g
    );
}
