//! The station program alone, against an ideal drive scripted scan by scan: the edge cases
//! of faults, resets, learning and the ledger that the plant-level tests in `tests/` cannot
//! stage (a drive that does not power up, an alarm that clears a few polls late, a load cell
//! that reads less after a feed, a late first scan, a ledger that never acknowledges).
use plc::config::{DosingMode, ProgramConfig};
use plc::events::{Alarm, EventKind, FeedOutcome};
use plc::image::{
    DigitalInput as DI, DigitalOutput as DQ, InputImage, OutputImage, ScaleInput, ServoCommandKind,
};
use plc::ledger::{LedgerAck, LedgerRequest};
use plc::program::{Command, Learned, Program, ScanIo, State, Tick};
use plc::rations::{FixedRation, MealDecision, RationPolicy};
use rates::RateTable;

mod common;
use common::CFG;

struct St {
    p: Program,
    inp: InputImage,
    out: OutputImage,
    t: f64,
    events: Vec<EventKind>,
    planned: Vec<f64>,
    results: Vec<plc::ledger::FeedResult>,
    pending_acks: Vec<LedgerAck>,
    last_seq: u32,
    /// The drive clears an alarm this many ms after ResetAlarm (None: never until told).
    alarm_clear_at: Option<f64>,
    alarm_latency_ms: f64,
    /// The drive refuses to power on.
    drive_dead: bool,
    /// The ledger acknowledges intents (else they are never durable).
    ack_intents: bool,
    /// Every intent made, and those acknowledged durable.
    intents: Vec<u64>,
    acked: std::collections::BTreeSet<u64>,
    /// Check the invariants after every scan (`St::check`), keeping the first violation.
    checking: bool,
    violation: Option<String>,
    max_open_seen_ms: f64,
    open_since: Option<f64>,
    dt: f64,
    /// Moves run at their commanded speed instead of finishing at once.
    slow: bool,
    /// A reference run never finds the home switch: the drive keeps searching.
    home_never_done: bool,
    /// A slow move under way: its target, speed (pulses per ms) and exact position.
    target: Option<i32>,
    speed_p_per_ms: f64,
    pos: f64,
    /// Added to the wall clock's reading, ms (a step or a slew of the wall clock).
    wall_extra_ms: f64,
    /// A command moved the drive off its closed position (the home switch, pulse 0) and it
    /// has not been back there since: the program must not take the baffle for closed
    /// (`Program::baffle_unconfirmed`). A poked position ends what the truth can say.
    cmd_open: bool,
    /// The servo link is down (with `inp.links.servo` false: [`St::servo_link`]): the image
    /// keeps the drive's last feedback and no command reaches the drive.
    servo_link_down: bool,
}

impl St {
    fn new(edit: impl FnOnce(&mut ProgramConfig)) -> St {
        St::with_policy(edit, Box::new(FixedRation))
    }
    fn with_policy(edit: impl FnOnce(&mut ProgramConfig), policy: Box<dyn RationPolicy>) -> St {
        let mut cfg: ProgramConfig = toml::from_str(CFG).unwrap();
        edit(&mut cfg);
        let p = Program::new(cfg, &RateTable::paper(), policy, 1).unwrap();
        let mut inp = common::healthy_inputs();
        inp.servo.servo_on = true;
        St {
            p,
            inp,
            out: OutputImage::default(),
            t: 0.0,
            events: vec![],
            planned: vec![],
            results: vec![],
            pending_acks: vec![],
            last_seq: 0,
            alarm_clear_at: None,
            alarm_latency_ms: 0.0,
            drive_dead: false,
            ack_intents: true,
            intents: vec![],
            acked: Default::default(),
            checking: false,
            violation: None,
            max_open_seen_ms: 0.0,
            open_since: None,
            dt: 1.0,
            slow: false,
            home_never_done: false,
            target: None,
            speed_p_per_ms: 0.0,
            pos: 0.0,
            wall_extra_ms: 0.0,
            cmd_open: false,
            servo_link_down: false,
        }
    }
    fn with_scale(mut self, g: f64) -> St {
        self.inp.links.scale = true;
        self.inp.scale = Some(ScaleInput {
            grams: g,
            stable: true,
        });
        self
    }
    fn step_cmds(&mut self, commands: Vec<Command>) {
        self.t += self.dt;
        let mut io = ScanIo {
            acks: std::mem::take(&mut self.pending_acks),
            commands,
            ..Default::default()
        };
        self.p.scan(
            Tick {
                mono_ms: self.t,
                wall_ms: 1_700_000_000_000 + (self.t + self.wall_extra_ms).floor() as i64,
            },
            &self.inp,
            &mut self.out,
            &mut io,
        );
        for r in io.requests {
            match r {
                LedgerRequest::Intent(i) => {
                    self.planned.push(i.hold_ms);
                    self.intents.push(i.feed_id);
                    if self.ack_intents {
                        self.acked.insert(i.feed_id);
                        self.pending_acks
                            .push(LedgerAck::IntentDurable { feed_id: i.feed_id });
                    }
                }
                LedgerRequest::Result(r) => self.results.push(r),
                _ => {}
            }
        }
        self.events.extend(io.events.into_iter().map(|e| e.kind));
        if self.checking && self.violation.is_none() {
            let estop = self.inp.links.dio && !self.inp.get(DI::EstopOk);
            if let Err(e) = self.check(estop) {
                self.violation = Some(format!("at {} ms: {e}", self.t));
            }
        }
        self.drive();
    }
    fn step(&mut self) {
        self.step_cmds(vec![]);
    }
    fn run(&mut self, ms: u32) {
        for _ in 0..ms {
            self.step();
        }
    }
    fn run_to(&mut self, state: &str, max_ms: u32) {
        for _ in 0..max_ms {
            if self.p.state().name() == state {
                return;
            }
            self.step();
        }
        panic!("never reached {state}; in {}", self.p.state().name());
    }
    /// A scripted drive: each new command is done at once (servo image for the next scan),
    /// or with `slow` a move runs at its commanded speed; a drive in alarm takes a command
    /// (acknowledges it) and does not move.
    fn drive(&mut self) {
        if self.servo_link_down {
            return;
        }
        let s = &mut self.inp.servo;
        let enable = self.out.get(plc::image::DigitalOutput::ServoEnable);
        s.servo_on = enable && !self.drive_dead;
        if let Some(at) = self.alarm_clear_at
            && self.t >= at
        {
            s.alarm_code = 0;
            self.alarm_clear_at = None;
        }
        let c = self.out.servo;
        let mut commanded_move = false;
        if c.seq != self.last_seq && s.servo_on {
            self.last_seq = c.seq;
            s.acked_seq = c.seq;
            match c.kind {
                ServoCommandKind::MoveAbs {
                    target_pulses,
                    speed_pps,
                    ..
                } if s.alarm_code == 0 => {
                    commanded_move = true;
                    if self.slow {
                        self.pos = f64::from(s.position_pulses);
                        self.target = Some(target_pulses);
                        self.speed_p_per_ms = f64::from(speed_pps) / 1000.0;
                        s.moving = true;
                        s.in_position = false;
                    } else {
                        s.position_pulses = target_pulses;
                        s.in_position = true;
                        s.moving = false;
                    }
                }
                ServoCommandKind::Home { .. } if s.alarm_code == 0 => {
                    self.target = None;
                    if self.home_never_done {
                        s.homed = false;
                        s.moving = true;
                        s.in_position = false;
                    } else {
                        s.position_pulses = 0;
                        s.homed = true;
                        s.in_position = true;
                        s.moving = false;
                    }
                }
                ServoCommandKind::Stop | ServoCommandKind::Halt => {
                    self.target = None;
                    s.moving = false;
                    s.in_position = true;
                }
                ServoCommandKind::ResetAlarm => {
                    self.alarm_clear_at = Some(self.t + self.alarm_latency_ms);
                }
                _ => {}
            }
        }
        if !s.servo_on || s.alarm_code != 0 {
            self.target = None;
            if self.slow || self.home_never_done {
                s.moving = false;
            }
        }
        if let Some(tg) = self.target {
            commanded_move = true;
            let d = f64::from(tg) - self.pos;
            self.pos += d.clamp(-self.speed_p_per_ms, self.speed_p_per_ms);
            s.position_pulses = self.pos.round() as i32;
            if (f64::from(tg) - self.pos).abs() < 0.5 {
                s.position_pulses = tg;
                s.moving = false;
                s.in_position = true;
                self.target = None;
            }
        }
        let pos = s.position_pulses;
        self.inp.set(DI::HomeSwitch, pos == 0);
        if pos == 0 {
            self.cmd_open = false;
        } else if commanded_move {
            self.cmd_open = true;
        }
        if pos > 20 {
            let since = *self.open_since.get_or_insert(self.t);
            self.max_open_seen_ms = self.max_open_seen_ms.max(self.t - since);
        } else {
            self.open_since = None;
        }
    }
    fn frame(&mut self, tag: u64, check_ok: bool) {
        self.inp.tag.seq += 1;
        self.inp.tag.id = tag;
        self.inp.tag.words = plc::tag::seed_words(tag);
        self.inp.tag.check_ok = check_ok;
    }
    fn arrive(&mut self, tag: u64) {
        self.inp.set(DI::AnimalAtEntrance, true);
        self.step();
        for _ in 0..2 {
            self.frame(tag, true);
            self.run(50);
        }
    }
    fn leave(&mut self) {
        self.inp.set(DI::AnimalAtEntrance, false);
        self.run(10);
    }
    /// Takes the servo link down or brings it back (with fresh data: nothing held).
    fn servo_link(&mut self, up: bool) {
        self.servo_link_down = !up;
        self.inp.links.servo = up;
        if up {
            self.inp.held.servo = None;
        }
    }
    /// A request to the drive failed, its link still up: the image holds the drive's last
    /// feedback, read `age_ms` before, as the bus does over its loss window
    /// (`InputImage::held`). [`St::servo_link`] takes it down or brings it back.
    fn servo_held(&mut self, age_ms: u32) {
        self.servo_link_down = true;
        self.inp.held.servo = Some(age_ms);
    }
    fn has_alarm(&self, a: Alarm) -> bool {
        self.p.alarms().contains(&a)
    }
    /// Runs a gravimetric feed that began its hold at `t0` until its result (the `n0`-th
    /// ends it) or 10 s: the cell reads 5 g plus `g_per_ms` per ms while holding (unstable),
    /// then stays where it stopped (stable).
    fn feed_on_a_cell(&mut self, t0: f64, n0: usize, g_per_ms: f64) {
        while self.results.len() == n0 && self.t - t0 < 10_000.0 {
            let holding = self.p.state().name() == "holding";
            let g = if holding {
                5.0 + g_per_ms * (self.t - t0)
            } else {
                self.inp.scale.unwrap().grams
            };
            self.inp.scale = Some(ScaleInput {
                grams: g,
                stable: !holding,
            });
            self.step();
        }
    }
    fn closing_flag(&self) -> Option<bool> {
        match self.p.state() {
            State::Fault { closing, .. } => Some(*closing),
            _ => None,
        }
    }
}

fn count(s: &St, f: impl Fn(&EventKind) -> bool) -> usize {
    s.events.iter().filter(|e| f(e)).count()
}

/// No alarm is left, and an animal that arrives gets a feed planned.
fn alarm_free_and_feeds(s: &mut St) {
    assert!(s.p.alarms().is_empty(), "{:?}", s.p.alarms());
    let planned = |s: &St| count(s, |e| matches!(e, EventKind::FeedPlanned { .. }));
    let before = planned(s);
    s.arrive(300);
    s.run(100);
    assert_eq!(planned(s), before + 1);
}

/// A drive that does not power up in time is a fault with an alarm, not the end of the
/// program (an `Off` program stops the scan thread and the daemon exits as if shut down).
#[test]
fn a_drive_that_does_not_power_up_is_a_fault_and_a_reset_recovers() {
    let mut s = St::new(|_| {});
    s.drive_dead = true;
    s.inp.servo.servo_on = false;
    s.run(10_100);
    assert!(!s.p.is_off());
    assert_eq!(s.p.state().name(), "fault");
    assert!(s.has_alarm(Alarm::HomingFailed));
    s.drive_dead = false;
    s.step_cmds(vec![Command::Reset]);
    s.run_to("idle", 1000);
    assert!(s.p.alarms().is_empty(), "{:?}", s.p.alarms());
}

/// After a reset, a drive that does not come back on is found out by the same time-out, and
/// the feed the emergency stop cut short is kept until the baffle is home, then recorded.
#[test]
fn a_drive_that_stays_off_after_a_reset_times_out_and_keeps_the_feed() {
    // The reference run's time-out shorter than the open time's: the baffle stays open where
    // the emergency stop halted it, and that would trip the watchdog first.
    let mut s = St::new(|c| c.servo.homing_timeout_ms = 3000.0);
    s.run_to("idle", 100);
    s.arrive(300);
    s.run_to("holding", 3000);
    s.inp.set(DI::EstopOk, false);
    s.run(10);
    assert_eq!(s.p.state().name(), "estop");
    s.inp.set(DI::EstopOk, true);
    s.drive_dead = true;
    s.step_cmds(vec![Command::Reset]);
    s.run(3100);
    assert!(s.has_alarm(Alarm::HomingFailed), "{:?}", s.p.alarms());
    assert_eq!(s.p.state().name(), "fault");
    assert!(s.results.is_empty(), "recorded before the baffle was home");
    s.drive_dead = false;
    s.step_cmds(vec![Command::Reset]);
    s.run_to("idle", 1000);
    assert_eq!(s.results.len(), 1);
    assert_eq!(s.results[0].outcome, FeedOutcome::Aborted);
}

/// The commands the program sent from `seq` on (the drive acknowledges each one scan later,
/// so every command of a scan is seen by its sequence number).
fn kinds_since(seen: &[(u32, ServoCommandKind)], seq: u32) -> Vec<ServoCommandKind> {
    seen.iter()
        .filter(|(q, _)| *q > seq)
        .map(|(_, k)| *k)
        .collect()
}

/// Runs `ms` scans, collecting each new servo command.
fn run_collecting(s: &mut St, ms: u32, seen: &mut Vec<(u32, ServoCommandKind)>) {
    for _ in 0..ms {
        s.step();
        if seen.last().map(|(q, _)| *q) != Some(s.out.servo.seq) {
            seen.push((s.out.servo.seq, s.out.servo.kind));
        }
    }
}

/// The first of `after` is the fast close: an absolute move to closed at the feed speed.
fn assert_fast_close_first(s: &St, after: &[ServoCommandKind]) {
    let speed = (s.p.config().servo.speed_mm_per_s * 100.0).round() as u32;
    assert!(
        matches!(
            after.first(),
            Some(ServoCommandKind::MoveAbs { target_pulses: 0, speed_pps, .. }) if *speed_pps == speed
        ),
        "{after:?}"
    );
}

/// A drive that lost its reference while the emergency stop was pressed (it restarted: no
/// `homed` flag) gets no absolute close at the reset, whose target would mean nothing to
/// it; nor does a reset with the selector in maintenance, where a technician may be at the
/// hopper. The reset's first command is then the reference run, as before the fast close.
#[test]
fn a_reset_with_the_drive_s_reference_lost_or_in_maintenance_homes_first() {
    for case in ["reference lost", "maintenance"] {
        reset_homes_first(case);
    }
}

fn reset_homes_first(case: &str) {
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    s.arrive(300);
    s.run_to("holding", 3000);
    s.inp.set(DI::EstopOk, false);
    s.run(10);
    if case == "maintenance" {
        s.inp.set(DI::AutoMode, false);
    } else {
        s.inp.servo.homed = false;
    }
    s.run(10);
    s.inp.set(DI::EstopOk, true);
    let seq = s.out.servo.seq;
    let mut seen = vec![];
    s.step_cmds(vec![Command::Reset]);
    run_collecting(&mut s, 500, &mut seen);
    let after = kinds_since(&seen, seq);
    assert!(
        matches!(after.first(), Some(ServoCommandKind::Home { .. })),
        "{case}: {after:?}"
    );
    assert!(
        !after
            .iter()
            .any(|k| matches!(k, ServoCommandKind::MoveAbs { .. })),
        "{case}: {after:?}"
    );
    let end = if case == "maintenance" {
        "manual"
    } else {
        "idle"
    };
    s.run_to(end, 1000);
    let said = if case == "maintenance" {
        "the selector is in maintenance"
    } else {
        "the drive has no reference"
    };
    assert!(
        s.events.iter().any(|e| matches!(
            e,
            EventKind::PowerUpClose { fast: false, why, .. } if why.contains(said)
        )),
        "{case}: not told why the close is slow"
    );
}

/// A controller restarted beside a drive that kept running (a crash, the drive on its own
/// supply) finds the baffle where the crash left it, the drive still referenced: the start
/// closes it at the feed speed first, then runs the reference run from closed. Before, the
/// reference run at the homing speed was the first command (2.8 s from 28 mm).
#[test]
fn a_start_beside_a_referenced_drive_with_the_baffle_open_closes_it_fast_first() {
    let mut s = St::new(|_| {});
    s.inp.servo.homed = true;
    s.inp.servo.position_pulses = 2800;
    s.inp.servo.in_position = true;
    s.inp.set(DI::HomeSwitch, false);
    let mut seen = vec![];
    run_collecting(&mut s, 1000, &mut seen);
    let after = kinds_since(&seen, 0);
    assert_fast_close_first(&s, &after);
    assert!(
        matches!(after.get(1), Some(ServoCommandKind::Home { .. })),
        "{after:?}"
    );
    assert_eq!(s.p.state().name(), "idle");
}

/// With the reference kept, the reset's first command is the close (an absolute move to the
/// closed position at the feed speed). A close that is not read closed (a jammed baffle: the
/// drive's counter stays at the opening) does not hold up the recovery: once twice the full
/// travel's stroke time and a second have passed, the reference run follows, as before.
#[test]
fn a_fast_close_not_read_closed_in_time_gives_way_to_the_reference_run() {
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    s.arrive(300);
    s.run_to("holding", 3000);
    let open = s.inp.servo.position_pulses;
    assert!(open > 2000, "{open}");
    s.inp.set(DI::EstopOk, false);
    s.run(10);
    s.inp.set(DI::EstopOk, true);
    let seq = s.out.servo.seq;
    let t_reset = s.t;
    s.step_cmds(vec![Command::Reset]);
    let mut seen = vec![];
    let mut homed_at = None;
    for _ in 0..5000 {
        run_collecting(&mut s, 1, &mut seen);
        if matches!(s.out.servo.kind, ServoCommandKind::Home { .. }) {
            homed_at = Some(s.t);
            break;
        }
        // Jammed: the baffle stays where the stop left it, the move never done.
        s.inp.servo.position_pulses = open;
        s.inp.servo.moving = true;
        s.inp.servo.in_position = false;
        s.inp.set(DI::HomeSwitch, false);
    }
    let after = kinds_since(&seen, seq);
    assert_fast_close_first(&s, &after);
    assert!(s.events.iter().any(|e| matches!(
        e,
        EventKind::PowerUpClose { fast: true, from_mm: Some(mm), .. }
            if (*mm - f64::from(open) / 100.0).abs() < 0.01
    )));
    assert!(s.events.iter().any(|e| matches!(
        e,
        EventKind::PowerUpClose { fast: false, why, .. } if why.contains("a jam?")
    )));
    let waited = homed_at.expect("no reference run after the jammed close") - t_reset;
    // 38 mm at 200 mm/s and 4000 mm/s²: 0.24 s a stroke, twice that plus the 1 s margin.
    assert!((1400.0..1700.0).contains(&waited), "{waited} ms");
    s.run_to("idle", 1000);
    assert_eq!(s.results.len(), 1);
}

/// Learning mode: a feed that leaves the load cell at or below its reading before (an animal
/// eating from the trough, a hopper that let nothing through) teaches nothing; the next feed
/// is planned as the first was.
#[test]
fn learning_ignores_a_measured_mass_of_zero_or_less() {
    for after_g in [99.5, 100.0] {
        let mut s = St::new(|c| c.feed.mode = plc::config::DosingMode::Learning).with_scale(100.0);
        s.run_to("idle", 100);
        s.arrive(300);
        s.run_to("settling", 3000);
        s.inp.scale = Some(ScaleInput {
            grams: after_g,
            stable: true,
        });
        s.run_to("idle", 5000);
        s.leave();
        let rf = s.p.learned().rate_factor.get("A@28.0mm").copied();
        assert!(rf.is_none_or(|f| f.is_finite()), "rate factor {rf:?}");
        assert_eq!(
            count(&s, |e| matches!(e, EventKind::LearnRejected { .. })),
            1
        );
        s.arrive(300);
        assert_eq!(s.planned.len(), 2);
        assert!(
            (s.planned[1] - s.planned[0]).abs() < 1e-9,
            "holds {:?} after {after_g} g",
            s.planned
        );
        s.run_to("idle", 5000);
        assert!(!s.has_alarm(Alarm::MaxOpenTime));
    }
}

/// A reset outside a fault leads to no reference run, so it does not restart the maximum
/// open time: a baffle standing open in idle (pushed up, a drive that drifted) trips the
/// watchdog however often the panel's reset is pressed.
#[test]
fn resets_outside_a_fault_do_not_restart_the_open_time_watchdog() {
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    s.inp.servo.position_pulses = 1000; // 10 mm open, no command
    for _ in 0..10 {
        s.run(699);
        if s.has_alarm(Alarm::MaxOpenTime) {
            break;
        }
        s.step_cmds(vec![Command::Reset]);
    }
    assert!(s.has_alarm(Alarm::MaxOpenTime), "{:?}", s.p.alarms());
    assert!(s.t < 5000.0 + 800.0, "tripped at {} ms", s.t);
}

/// Gravimetric mode: a hold that waits for a load cell that creeps far below target ends at
/// its limit, and the limit keeps the whole opening (strokes included) inside the maximum
/// open time, so the feed is recorded rather than stopped by the watchdog.
#[test]
fn a_gravimetric_hold_limit_stays_inside_the_maximum_open_time() {
    // The lamb's 300 g: a hold of about 360 ms and strokes of 2 × 190 ms to 28 mm, so the
    // feed fits 1000 ms, but twice the hold (the default hold limit) with the strokes does not.
    let mut s = St::new(|c| {
        c.feed.mode = plc::config::DosingMode::Gravimetric;
        c.safety.max_open_ms = 1000.0;
    })
    .with_scale(0.0);
    s.run_to("idle", 100);
    s.arrive(300);
    s.run_to("holding", 3000);
    let mut g = 0.0;
    for _ in 0..3000 {
        g += 0.02;
        s.inp.scale = Some(ScaleInput {
            grams: g,
            stable: false,
        });
        s.step();
        if s.p.state().name() != "holding" {
            break;
        }
    }
    s.inp.scale = Some(ScaleInput {
        grams: g,
        stable: true,
    });
    s.run_to("idle", 5000);
    assert!(!s.has_alarm(Alarm::MaxOpenTime), "{:?}", s.p.alarms());
    assert!(
        s.max_open_seen_ms <= 1000.0,
        "open {} ms",
        s.max_open_seen_ms
    );
    assert_eq!(s.results.len(), 1);
    // The cap acted: the hold ended well before twice its plan.
    let hold = s.results[0].actual_hold_ms;
    assert!(
        hold > s.planned[0] && hold < 2.0 * s.planned[0] - 100.0,
        "held {hold} ms, planned {:?}",
        s.planned
    );
}

/// A ration whose hold fits the maximum open time but not with the strokes is refused before
/// the baffle opens, not cut short by the watchdog.
#[test]
fn a_ration_whose_opening_with_strokes_exceeds_the_maximum_open_time_is_refused() {
    let mut probe = St::new(|_| {});
    probe.run_to("idle", 100);
    probe.arrive(477);
    let hold = probe.planned[0];
    let mut s = St::new(|c| c.safety.max_open_ms = hold + 50.0);
    s.run_to("idle", 100);
    s.arrive(477);
    assert!(s.planned.is_empty(), "planned {:?}", s.planned);
    assert_eq!(
        count(&s, |e| matches!(e, EventKind::RationNotFeasible { .. })),
        1
    );
    // With room for the strokes (2 × 200 ms to 30 mm) and the margin it feeds.
    let mut s = St::new(|c| c.safety.max_open_ms = hold + 600.0);
    s.run_to("idle", 100);
    s.arrive(477);
    assert_eq!(s.planned.len(), 1);
}

/// A drive whose alarm register reads back clear a few polls after the alarm reset: one
/// reset recovers.
#[test]
fn one_reset_clears_a_drive_alarm_that_reads_back_late() {
    for latency_ms in [0.0, 30.0, 200.0] {
        let mut s = St::new(|_| {});
        s.alarm_latency_ms = latency_ms;
        s.run_to("idle", 100);
        s.inp.servo.alarm_code = 21;
        s.run(10);
        assert_eq!(s.p.state().name(), "fault");
        s.step_cmds(vec![Command::Reset]);
        s.run_to("idle", 3000);
        assert!(s.p.alarms().is_empty(), "{:?}", s.p.alarms());
    }
}

/// An alarm the reset does not clear is raised again once the reset has had its time.
#[test]
fn a_drive_alarm_that_stays_faults_again_after_the_reset() {
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    s.inp.servo.alarm_code = 21;
    s.run(10);
    s.step_cmds(vec![Command::Reset]);
    s.alarm_clear_at = None;
    s.alarm_latency_ms = 1e9;
    s.run(500);
    assert!(
        !s.has_alarm(Alarm::ServoAlarm),
        "raised inside the reset's time"
    );
    s.run(1000);
    assert!(s.has_alarm(Alarm::ServoAlarm));
    assert_eq!(s.p.state().name(), "fault");
}

/// An animal that arrives while the last feed closes or settles is fed once it is idle.
#[test]
fn an_arrival_during_settling_is_fed() {
    let mut s = St::new(|_| {}).with_scale(0.0);
    s.run_to("idle", 100);
    s.arrive(300);
    s.run_to("settling", 3000);
    s.inp.set(DI::AnimalAtEntrance, false);
    s.run(20);
    s.inp.set(DI::AnimalAtEntrance, true);
    s.inp.scale = Some(ScaleInput {
        grams: 300.0,
        stable: true,
    });
    s.run_to("idle", 5000);
    for _ in 0..20 {
        s.frame(477, true);
        s.run(100);
    }
    assert_eq!(s.planned.len(), 2, "planned {:?}", s.planned);
}

/// A ledger that never makes the intent durable: the feed is refused with an alarm, and its
/// result is sent anyway, so an intent written late is closed, not left open.
#[test]
fn an_intent_that_is_never_durable_still_gets_its_result() {
    let mut s = St::new(|_| {});
    s.ack_intents = false;
    s.run_to("idle", 100);
    s.arrive(300);
    s.run(2500);
    assert!(s.has_alarm(Alarm::LedgerFailed));
    assert_eq!(s.p.state().name(), "idle");
    assert_eq!(s.results.len(), 1);
    assert_eq!(s.results[0].outcome, FeedOutcome::Aborted);
    assert_eq!(s.results[0].actual_hold_ms, 0.0);
    assert_eq!(s.max_open_seen_ms, 0.0);
}

fn grav_feed(s: &mut St, late_first_scan: bool) -> f64 {
    s.inp.scale = Some(ScaleInput {
        grams: 0.0,
        stable: true,
    });
    s.inp.set(DI::AnimalAtEntrance, true);
    s.step();
    s.frame(477, true);
    s.run(50);
    s.frame(477, true);
    s.run_to("holding", 3000);
    let t0 = s.t;
    let n0 = s.results.len();
    if late_first_scan {
        s.dt = 2.0;
        s.step();
        s.dt = 1.0;
    }
    s.feed_on_a_cell(t0, n0, 0.6);
    s.leave();
    s.run(100);
    s.results.last().unwrap().actual_hold_ms
}

/// Gravimetric: a late first scan of the hold that starts a profile's template (one late
/// scan, or a scan period of 2 ms) leaves no hole in it; the later feeds close as they do
/// without the late scan.
#[test]
fn a_late_first_scan_does_not_spoil_the_gravimetric_template() {
    let mut s = St::new(|c| c.feed.mode = plc::config::DosingMode::Gravimetric).with_scale(0.0);
    s.run_to("idle", 100);
    grav_feed(&mut s, true);
    let tpl = s.p.learned().templates.get("C@30.0mm").cloned().unwrap();
    assert!(tpl.iter().all(|m| m.is_finite()), "{:?}", &tpl[..4]);
    let h2 = grav_feed(&mut s, false);
    let mut c = St::new(|c| c.feed.mode = plc::config::DosingMode::Gravimetric).with_scale(0.0);
    c.run_to("idle", 100);
    grav_feed(&mut c, false);
    let k2 = grav_feed(&mut c, false);
    // The same load-cell curve: the second feed's hold differs by the first's scan at most.
    assert!((h2 - k2).abs() <= 0.05 * k2, "holds {h2} against {k2} ms");
}

/// A jog that was held (or a panel's jog still being renewed) when the selector left
/// automatic does not move the baffle: maintenance needs both jogs released first.
#[test]
fn a_jog_held_from_before_maintenance_does_not_move_the_baffle() {
    // The panel's jog, renewed every 100 ms from automatic into maintenance.
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    for i in 0..20 {
        if i == 5 {
            s.inp.set(DI::AutoMode, false);
        }
        s.step_cmds(vec![Command::JogUp { on: true }]);
        s.run(99);
    }
    assert_eq!(s.p.state().name(), "manual");
    assert_eq!(s.inp.servo.position_pulses, 0, "jogged on an old press");
    // Released, then pressed again in maintenance: it jogs.
    s.step_cmds(vec![Command::JogUp { on: false }]);
    s.run(10);
    s.step_cmds(vec![Command::JogUp { on: true }]);
    s.run(10);
    assert!(s.inp.servo.position_pulses > 0);
    // The same with the panel's hard-wired jog input held across the switch.
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    s.inp.set(DI::JogUp, true);
    s.run(10);
    s.inp.set(DI::AutoMode, false);
    s.run(100);
    assert_eq!(s.p.state().name(), "manual");
    assert_eq!(
        s.inp.servo.position_pulses, 0,
        "jogged on a press held from automatic"
    );
    s.inp.set(DI::JogUp, false);
    s.run(10);
    s.inp.set(DI::JogUp, true);
    s.run(10);
    assert!(
        s.inp.servo.position_pulses > 0,
        "a fresh press after release jogs"
    );
}

/// Until the I/O module has been read once, the e-stop and the limits are unknown: the drive
/// is not enabled and the reference run does not start; a module that never answers is lost
/// after the first contact's 2 s.
#[test]
fn nothing_moves_before_the_io_module_has_been_read() {
    let mut s = St::new(|_| {});
    s.inp.links.dio = false;
    s.run(1000);
    assert!(
        !s.out.get(plc::image::DigitalOutput::ServoEnable),
        "drive enabled blind"
    );
    assert!(!s.inp.servo.homed, "homed blind");
    // A first contact gets 2 s before the link counts as lost (a running one 200 ms).
    assert!(!s.has_alarm(Alarm::DioLost));
    s.run(1100);
    assert!(s.has_alarm(Alarm::DioLost));
    assert!(!s.inp.servo.homed, "homed blind");
    s.inp.links.dio = true;
    s.step_cmds(vec![Command::Reset]);
    s.run_to("idle", 1000);
    assert!(s.inp.servo.homed);
}

/// One disturbance of the station's world, between stretches of ordinary scans.
#[derive(Debug, Clone)]
enum Poke {
    /// Toggle a digital input.
    Flip(usize),
    /// Toggle a link (reader, servo, dio, scale).
    Link(u8),
    AlarmCode(u16),
    DriveDead(bool),
    Position(i32),
    Homed(bool),
    Tag(u64, bool),
    Scale(f64),
    Command(u8),
    /// The next scans' period, ms.
    Period(u8),
    /// The ledger stops (or starts again) acknowledging intents.
    Ledger(bool),
    /// A failure ack out of the blue.
    FailAck(Option<u64>),
    /// An animal arrives and its tag is read twice.
    Arrive(u64),
    /// The animal leaves.
    Leave,
}

fn poke() -> impl proptest::strategy::Strategy<Value = Poke> {
    use proptest::prelude::*;
    let disturbance = prop_oneof![
        (0u8..4).prop_map(Poke::Link),
        prop_oneof![Just(0u16), any::<u16>()].prop_map(Poke::AlarmCode),
        any::<bool>().prop_map(Poke::DriveDead),
        prop_oneof![Just(0), -5000i32..10_000, any::<i32>()].prop_map(Poke::Position),
        any::<bool>().prop_map(Poke::Homed),
        (
            prop_oneof![Just(300u64), Just(477), any::<u64>()],
            any::<bool>()
        )
            .prop_map(|(t, ok)| Poke::Tag(t, ok)),
        prop_oneof![
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(-1e12),
            -10.0..2000.0f64,
            any::<f64>()
        ]
        .prop_map(Poke::Scale),
        (0u8..8).prop_map(Poke::Command),
        (0u8..6).prop_map(Poke::Period),
        any::<bool>().prop_map(Poke::Ledger),
        prop_oneof![Just(None), (0u64..5).prop_map(Some)].prop_map(Poke::FailAck),
        (0..DI::ALL.len()).prop_map(Poke::Flip),
    ];
    prop_oneof![
        4 => prop_oneof![Just(300u64), Just(477)].prop_map(Poke::Arrive),
        2 => Just(Poke::Leave),
        2 => Just(Poke::Command(0)),
        6 => disturbance,
    ]
}

impl St {
    fn apply(&mut self, p: &Poke) -> Vec<Command> {
        match *p {
            Poke::Flip(i) => {
                let d = DI::ALL[i];
                let v = self.inp.get(d);
                self.inp.set(d, !v);
            }
            Poke::Link(0) => self.inp.links.reader ^= true,
            Poke::Link(1) => self.inp.links.servo ^= true,
            Poke::Link(2) => self.inp.links.dio ^= true,
            Poke::Link(_) => self.inp.links.scale ^= true,
            Poke::AlarmCode(c) => self.inp.servo.alarm_code = c,
            Poke::DriveDead(d) => self.drive_dead = d,
            Poke::Position(p) => {
                self.inp.servo.position_pulses = p;
                self.cmd_open = false;
            }
            Poke::Homed(h) => self.inp.servo.homed = h,
            Poke::Tag(t, ok) => {
                self.inp.tag.seq = self.inp.tag.seq.wrapping_add(1);
                self.inp.tag.id = t;
                self.inp.tag.words = plc::tag::seed_words(t);
                self.inp.tag.check_ok = ok;
            }
            Poke::Scale(g) => {
                self.inp.scale = Some(ScaleInput {
                    grams: g,
                    stable: g.is_finite(),
                })
            }
            Poke::Command(c) => {
                return vec![match c {
                    0 => Command::Reset,
                    1 => Command::JogUp { on: true },
                    2 => Command::JogUp { on: false },
                    3 => Command::JogDown { on: true },
                    4 => Command::JogDown { on: false },
                    5 => Command::Inhibit { on: true },
                    _ => Command::Inhibit { on: false },
                }];
            }
            Poke::Period(ms) => self.dt = f64::from(ms),
            Poke::Ledger(on) => self.ack_intents = on,
            Poke::FailAck(id) => self.pending_acks.push(LedgerAck::Failed {
                feed_id: id,
                reason: "disturbed".into(),
            }),
            Poke::Arrive(tag) => {
                self.inp.set(DI::AnimalAtEntrance, false);
                self.step();
                self.arrive(tag);
            }
            Poke::Leave => self.leave(),
        }
        vec![]
    }

    /// What must hold after every scan, whatever the world did.
    fn check(&self, estop_seen: bool) -> Result<(), String> {
        let state = self.p.state().name();
        if let ServoCommandKind::MoveAbs { target_pulses, .. } = self.out.servo.kind
            && !(0..=3800).contains(&target_pulses)
        {
            return Err(format!(
                "move to {target_pulses} pulses, outside the travel"
            ));
        }
        if matches!(state, "opening" | "holding") {
            let id = self.p.current_feed().map(|f| f.intent.feed_id);
            if !id.is_some_and(|id| self.acked.contains(&id)) {
                return Err(format!("{state} without a durable intent ({id:?})"));
            }
        }
        if state == "off" {
            return Err("off without a shutdown".into());
        }
        if estop_seen && state != "estop" {
            return Err(format!("e-stop read, state {state}"));
        }
        if state == "estop" && self.out.get(plc::image::DigitalOutput::ServoEnable) {
            return Err(format!("drive enabled in {state}"));
        }
        if let Some(h) = self.planned.iter().find(|h| !(h.is_finite() && **h >= 0.0)) {
            return Err(format!("planned hold {h}"));
        }
        if self.cmd_open && self.p.baffle_unconfirmed().is_none() {
            return Err(format!(
                "baffle moved off closed by a command (at {} pulses), taken for closed in {state}",
                self.inp.servo.position_pulses
            ));
        }
        Ok(())
    }
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(128))]
    /// Whatever the inputs, links, drive, tags, load cell, commands and ledger do: the scan
    /// does not panic, moves stay inside the travel, nothing opens without a durable intent,
    /// an e-stop read is an e-stop at once, no hold is planned that is not a time; and once
    /// the world is healthy again a shutdown ends the program with every feed recorded.
    #[test]
    fn no_disturbance_breaks_the_program_s_invariants(
        pokes in proptest::collection::vec((0u16..400, poke()), 0..80)
    ) {
        let mut s = St::new(|c| c.feed.mode = plc::config::DosingMode::Learning).with_scale(0.0);
        s.checking = true;
        for (gap, p) in &pokes {
            let cmds = s.apply(p);
            s.step_cmds(cmds);
            s.run(u32::from(*gap));
            proptest::prop_assert!(s.violation.is_none(), "{:?} (last poke {p:?})", s.violation);
        }
        // The stop below is the only way to `off`.
        s.checking = false;
        // A healthy world, a reset if it is needed, and a stop.
        s.dt = 1.0;
        s.drive_dead = false;
        s.ack_intents = true;
        s.inp.links.reader = true;
        s.inp.links.servo = true;
        s.inp.links.dio = true;
        s.inp.servo.alarm_code = 0;
        for d in [DI::UpperLimit, DI::ResetButton, DI::JogUp, DI::JogDown] {
            s.inp.set(d, false);
        }
        s.inp.set(DI::EstopOk, true);
        s.inp.scale = Some(ScaleInput { grams: 0.0, stable: true });
        s.run(1500);
        s.step_cmds(vec![Command::Reset]);
        s.run(100);
        s.step_cmds(vec![Command::Shutdown]);
        for _ in 0..30_000 {
            if s.p.is_off() {
                break;
            }
            s.step();
        }
        proptest::prop_assert!(s.p.is_off(), "not off after the stop: {}", s.p.state().name());
        if std::env::var("FUZZ_STATS").is_ok() {
            eprintln!("intents {} results {} events {}", s.intents.len(), s.results.len(), s.events.len());
        }
        let recorded: std::collections::BTreeSet<u64> =
            s.results.iter().map(|r| r.feed_id).collect();
        for id in &s.intents {
            proptest::prop_assert!(recorded.contains(id), "feed {id} has no result");
        }
    }
}

// How a fault closes the baffle (session 42, from a review of the safety paths; each of
// these failed on the code before its fix but `a_drive_in_alarm_gets_no_close_until_it_clears`,
// which guards the fix against commanding a drive in alarm).

/// A feed in its hold, 20 ms in, when the drive reads an alarm (code 21): one scan later.
fn alarm_in_the_hold() -> St {
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    s.arrive(300);
    s.run_to("holding", 3000);
    s.run(20);
    s.inp.servo.alarm_code = 21;
    s.step();
    s
}

/// A drive alarm read during a hold (one bad poll, or a drive alarm that clears by itself)
/// is a fault taken with "cannot move"; once the drive is free of alarms the fault closes
/// the baffle at once, long before the maximum open time (before the fix nothing closed
/// it: the watchdog tripped but does nothing in `fault`, and the baffle stayed open over
/// live feed until a reset).
#[test]
fn a_drive_alarm_that_clears_lets_the_fault_close_the_baffle() {
    let mut s = alarm_in_the_hold();
    assert_eq!(s.p.state().name(), "fault");
    assert_eq!(
        s.closing_flag(),
        Some(false),
        "the drive in alarm cannot move"
    );
    assert_ne!(s.inp.servo.position_pulses, 0);
    s.inp.servo.alarm_code = 0; // the drive is free of alarms and can move again
    s.step();
    assert_eq!(s.closing_flag(), Some(true));
    assert!(
        matches!(
            s.out.servo.kind,
            ServoCommandKind::MoveAbs {
                target_pulses: 0,
                ..
            }
        ),
        "{:?}",
        s.out.servo.kind
    );
    s.run(6000);
    assert_eq!(s.inp.servo.position_pulses, 0, "baffle left open");
    assert!(!s.has_alarm(Alarm::MaxOpenTime), "{:?}", s.p.alarms());
    // The feed cut short is recorded once the baffle is confirmed closed, as aborted.
    assert_eq!(s.results.len(), 1, "{:?}", s.results);
    assert_eq!(s.results[0].outcome, FeedOutcome::Aborted);
    assert_eq!(s.p.state().name(), "fault", "a reset is still needed");
}

/// A drive that stays in alarm is not commanded (it cannot move); the fault keeps waiting.
#[test]
fn a_drive_in_alarm_gets_no_close_until_it_clears() {
    let mut s = alarm_in_the_hold();
    let seq = s.out.servo.seq;
    s.run(1000);
    assert_eq!(s.closing_flag(), Some(false));
    assert_eq!(s.out.servo.seq, seq, "a command to a drive in alarm");
}

/// After a fault that could not move (a drive alarm during the hold), a servo link loss
/// re-enters `fault` to attempt a close (the command goes out when the link comes back).
/// Before the fix `fault()` took the remembered move, the opening, for a close already
/// sent: the state said `closing: true` and no close was ever commanded.
#[test]
fn a_link_loss_after_a_cannot_move_fault_commands_the_close_it_claims() {
    let mut s = alarm_in_the_hold();
    s.run(9);
    assert_eq!(s.closing_flag(), Some(false));
    // The servo link drops long enough to count as lost (the drive's alarm clears
    // meanwhile, unseen), then comes back.
    s.inp.links.servo = false;
    s.run(300);
    assert!(s.has_alarm(Alarm::ServoLinkLost), "{:?}", s.p.alarms());
    s.inp.servo.alarm_code = 0;
    s.inp.links.servo = true;
    // The close reached the drive while it was still in alarm (this scripted drive takes
    // commands over the lost link too) and was not carried out: the fault sends it again
    // after the move time-out (1 s), well inside the maximum open time.
    s.run(1500);
    assert!(!s.has_alarm(Alarm::MaxOpenTime), "{:?}", s.p.alarms());
    let closing = s.closing_flag();
    let cmd = s.out.servo.kind;
    assert!(
        closing != Some(true)
            || matches!(
                cmd,
                ServoCommandKind::MoveAbs {
                    target_pulses: 0,
                    ..
                }
            ),
        "fault says closing {closing:?} but the last servo command is {cmd:?}; baffle at {} mm",
        s.p.position_mm(&s.inp)
    );
    assert_eq!(s.inp.servo.position_pulses, 0, "baffle left open");
}

/// A reference run that does not finish in time is a fault, and the drive is told to stop
/// (before the fix the `Home` command stayed in force and the drive kept searching).
#[test]
fn a_homing_time_out_stops_the_reference_run() {
    let mut s = St::new(|c| c.servo.homing_timeout_ms = 2000.0);
    s.home_never_done = true;
    s.run(2200);
    assert!(s.has_alarm(Alarm::HomingFailed), "{:?}", s.p.alarms());
    assert_eq!(s.p.state().name(), "fault");
    assert!(s.out.get(DQ::ServoEnable), "drive enabled in fault");
    let cmd = s.out.servo.kind;
    assert!(
        matches!(cmd, ServoCommandKind::Stop | ServoCommandKind::Halt),
        "after HomingFailed the drive is still enabled with {cmd:?} in force (moving {})",
        s.inp.servo.moving
    );
}

/// The baffle jogged up 10 mm in maintenance (a slow drive), as a test's starting point.
fn jogged_up_in_maintenance() -> St {
    let mut s = St::new(|_| {});
    s.slow = true;
    s.run_to("idle", 100);
    s.inp.set(DI::AutoMode, false);
    s.run(10);
    assert_eq!(s.p.state().name(), "manual");
    s.inp.set(DI::JogUp, true);
    s.run(1000); // 10 mm/s for 1 s
    s.inp.set(DI::JogUp, false);
    s.run(10);
    assert!(
        s.inp.servo.position_pulses > 800,
        "jogged to {}",
        s.inp.servo.position_pulses
    );
    s
}

/// A shutdown while a fault's closing move is under way and no feed is attached waits for
/// the close (`off` is "baffle closed, drive disabled"; before the fix it stopped at once
/// with the baffle open). Here: the baffle left open by maintenance, the selector back to
/// automatic, the reference run still searching, the I/O module drops, the fault starts
/// the close, the daemon stops (SIGTERM).
#[test]
fn a_shutdown_during_a_faults_close_without_a_feed_waits_for_the_close() {
    let mut s = jogged_up_in_maintenance();
    s.home_never_done = true;
    s.inp.set(DI::AutoMode, true);
    s.run(10);
    assert_eq!(s.p.state().name(), "homing");
    s.inp.links.dio = false;
    s.run(210);
    assert_eq!(s.p.state().name(), "fault");
    assert_eq!(s.closing_flag(), Some(true));
    assert!(s.inp.servo.position_pulses > 0, "closed already");
    s.step_cmds(vec![Command::Shutdown]);
    for _ in 0..2000 {
        if s.p.is_off() {
            break;
        }
        s.step();
    }
    assert!(s.p.is_off());
    assert_eq!(
        s.inp.servo.position_pulses,
        0,
        "off with the baffle at {} mm and the drive disabled (enable {})",
        s.p.position_mm(&s.inp),
        s.out.get(DQ::ServoEnable)
    );
}

/// A fault in maintenance moves nothing by itself next to the technician, as at the upper
/// limit: a lost I/O module (the e-stop unreadable) halts the drive where it is, and a drive
/// alarm that clears does not let the fault close the baffle; the reset's reference run
/// does (before, the lost module commanded a close at feed speed, 200 mm/s).
#[test]
fn a_fault_in_maintenance_halts_and_leaves_the_close_to_the_reference_run() {
    let mut s = jogged_up_in_maintenance();
    let open = s.inp.servo.position_pulses;
    s.inp.set(DI::JogUp, true);
    s.run(100);
    s.inp.links.dio = false;
    s.run(210);
    assert_eq!(s.p.state().name(), "fault");
    assert!(s.has_alarm(Alarm::DioLost), "{:?}", s.p.alarms());
    assert!(
        matches!(s.out.servo.kind, ServoCommandKind::Halt),
        "{:?}",
        s.out.servo.kind
    );
    let halted = s.inp.servo.position_pulses;
    assert!(halted >= open, "moved down from {open} to {halted}");
    s.inp.links.dio = true;
    s.inp.set(DI::JogUp, false);
    // A drive alarm that comes and goes in the fault: still nothing moves.
    s.inp.servo.alarm_code = 21;
    s.run(10);
    s.inp.servo.alarm_code = 0;
    s.run(2000);
    assert_eq!(s.closing_flag(), Some(false));
    assert_eq!(
        s.inp.servo.position_pulses, halted,
        "moved by itself in maintenance"
    );
    // The technician resets (selector in automatic): the reference run closes the baffle.
    s.inp.set(DI::AutoMode, true);
    s.step_cmds(vec![Command::Reset]);
    s.run_to("idle", 5000);
    assert_eq!(s.inp.servo.position_pulses, 0);
}

// The normal feed sequence's records (session 42, from a review of it; each failed on
// the code before its fix).

/// Learning mode: the estimated mass of a feed (what the ledger's intake falls back on when
/// there is no measurement, and what the ration policy is told) must come from the model the
/// feed was planned with. With a learned rate factor of 0.8 the plan holds 25 % longer, so
/// the unscaled table curve (before the fix) overstated the mass by 25 %.
#[test]
fn learning_estimate_uses_the_learned_rate_factor() {
    let est = |factor: Option<f64>| {
        let mut s = St::new(|c| c.feed.mode = DosingMode::Learning);
        s.slow = true;
        let mut l = Learned::default();
        if let Some(f) = factor {
            l.rate_factor.insert("A@28.0mm".into(), f);
        }
        s.p.set_learned(l);
        s.run_to("idle", 100);
        s.arrive(300);
        s.run_to("idle", 10_000);
        assert_eq!(s.results.len(), 1);
        assert_eq!(s.results[0].outcome, FeedOutcome::Completed);
        assert_eq!(s.results[0].measured_g, None);
        (s.results[0].estimated_g, s.planned[0])
    };
    let (e1, h1) = est(None);
    let (e08, h08) = est(Some(0.8));
    assert!(h08 > 1.2 * h1, "holds {h1} and {h08} ms");
    assert!(
        (e08 - e1).abs() <= 0.03 * e1,
        "estimated {e08:.1} g with factor 0.8 against {e1:.1} g with none (target 300 g)"
    );
}

/// A shutdown while the baffle closes after a full hold: the feed goes straight from
/// `closing` to its result, with no settling; the reading taken at that instant (the last
/// pellets still in the air, the cell reporting unstable) must not be learned from.
#[test]
fn a_shutdown_while_closing_does_not_learn_from_an_unsettled_reading() {
    let mut s = St::new(|c| c.feed.mode = DosingMode::Learning).with_scale(100.0);
    s.slow = true;
    s.run_to("idle", 100);
    s.arrive(300);
    s.run_to("closing", 5000);
    s.inp.scale = Some(ScaleInput {
        grams: 180.0,
        stable: false,
    });
    s.step_cmds(vec![Command::Shutdown]);
    for _ in 0..2000 {
        if !s.results.is_empty() {
            break;
        }
        s.step();
    }
    assert_eq!(s.results.len(), 1);
    let r = &s.results[0];
    let learned = count(&s, |e| matches!(e, EventKind::Learned { .. }));
    assert_eq!(
        (learned, s.p.learned().rate_factor.get("A@28.0mm").copied()),
        (0, None),
        "outcome {:?}, measured {:?} g (unstable, unsettled)",
        r.outcome,
        r.measured_g
    );
}

/// The configuration says a tag frame older than `tag_max_age_ms` when the cycle would start
/// is stale. A frame that arrived while the last feed settled (an animal passing by) is seen
/// by the acquisition only once the station is idle again, 3 s later: it starts nothing
/// (before the fix its age was counted from then, and it started a feed).
#[test]
fn a_frame_older_than_the_tag_age_does_not_start_a_feed() {
    let mut s = St::new(|c| {
        c.acquisition.require_presence = false;
        c.acquisition.debounce_reads = 1;
    })
    .with_scale(0.0);
    s.run_to("idle", 100);
    s.frame(300, true);
    s.run_to("settling", 3000);
    // A passing animal read once, at the start of settling; then nothing more.
    s.frame(477, true);
    let t_frame = s.t;
    s.inp.scale = Some(ScaleInput {
        grams: 300.0,
        stable: false,
    });
    s.run_to("idle", 5000);
    s.inp.scale = Some(ScaleInput {
        grams: 300.0,
        stable: true,
    });
    s.run(5);
    assert_eq!(
        s.planned.len(),
        1,
        "a feed planned from a frame {:.0} ms old (tag_max_age_ms 2000)",
        s.t - t_frame
    );
}

/// Gravimetric: a feed that closes at the hold limit (a hopper that barely flows) did not
/// close on the preact, so its shortfall says nothing about the preact; it must not wipe
/// the preact out (the next normal feed would overshoot by the whole preact).
#[test]
fn a_gravimetric_feed_closed_at_the_hold_limit_does_not_wipe_the_preact() {
    let mut s = St::new(|c| c.feed.mode = DosingMode::Gravimetric).with_scale(0.0);
    s.run_to("idle", 100);
    s.inp.set(DI::AnimalAtEntrance, true);
    s.step();
    s.frame(477, true);
    s.run(50);
    s.frame(477, true);
    s.run_to("holding", 3000);
    let p0 = s.p.current_feed().unwrap().preact_g;
    let planned = s.planned[0];
    let t0 = s.t;
    // A partial clog: 100 g/s instead of about 600.
    s.feed_on_a_cell(t0, 0, 0.1);
    let r = s.results[0].clone();
    assert_eq!(r.outcome, FeedOutcome::Completed);
    assert!(
        r.actual_hold_ms > 1.5 * planned,
        "hold {} of {planned}",
        r.actual_hold_ms
    );
    let p1 = s.p.learned().preact_g.get("C@30.0mm").copied();
    assert!(
        p1.is_none_or(|p| p >= 0.9 * p0),
        "preact {p0:.1} g became {p1:?} after a feed closed at its hold limit ({:?} g of 700)",
        r.measured_g
    );
}

/// A feed whose intent became durable after the station stopped being ready (the panel's
/// pause pressed while the intent was written) ends aborted with nothing dispensed; the
/// animal was not fed, so its next visit is not "a repeat of the last fed tag".
#[test]
fn a_feed_aborted_before_the_baffle_opened_does_not_start_the_repeat_window() {
    let mut s = St::new(|c| c.acquisition.repeat_window_ms = 60_000.0);
    s.run_to("idle", 100);
    s.inp.set(DI::AnimalAtEntrance, true);
    s.step();
    s.frame(300, true);
    s.run(50);
    s.frame(300, true);
    s.run_to("await_intent", 100);
    s.step_cmds(vec![Command::Inhibit { on: true }]);
    assert_eq!(s.results.len(), 1);
    assert_eq!(s.results[0].outcome, FeedOutcome::Aborted);
    assert_eq!(s.results[0].actual_hold_ms, 0.0);
    assert_eq!(s.max_open_seen_ms, 0.0);
    s.step_cmds(vec![Command::Inhibit { on: false }]);
    s.leave();
    s.arrive(300);
    assert_eq!(
        s.planned.len(),
        2,
        "repeat ignored: {}",
        count(&s, |e| matches!(e, EventKind::TagRepeatIgnored { .. }))
    );
}

/// A feed that never opened (aborted in `await_intent`) dispensed nothing: its result must not
/// carry a load-cell difference as its measured mass (the ledger's intake takes measured_g
/// first), nor count it as mass that left the hopper.
#[test]
fn a_feed_that_never_opened_records_no_measured_mass() {
    let mut s = St::new(|c| c.feed.mode = DosingMode::Learning).with_scale(100.0);
    s.run_to("idle", 100);
    s.inp.set(DI::AnimalAtEntrance, true);
    s.step();
    s.frame(300, true);
    s.run(50);
    s.frame(300, true);
    s.run_to("await_intent", 100);
    // The animal's head on the trough while the intent is written.
    s.inp.scale = Some(ScaleInput {
        grams: 135.0,
        stable: true,
    });
    s.step_cmds(vec![Command::Inhibit { on: true }]);
    assert_eq!(s.results.len(), 1);
    assert_eq!(s.max_open_seen_ms, 0.0);
    let r = &s.results[0];
    assert_eq!(
        (r.outcome, r.measured_g.filter(|m| *m != 0.0)),
        (FeedOutcome::Aborted, None),
        "hopper dispensed {} g",
        s.p.learned().hopper.dispensed_g
    );
}

/// Without the entrance sensor a visit is the run of a tag's frames, none more than the tag
/// age apart: a tag is decided once per visit. An unknown tag standing at the reader (read
/// every 100 ms for 10 s) was taken for a new arrival at every debounced read (99 `TagRead`
/// and `UnknownTag` events, pushing the alarms out of the panel's event list); a fed
/// animal that stayed was fed again as soon as the station was idle (repeat window 0). A
/// tag that comes back after a gap longer than the tag age is a new visit.
#[test]
fn without_the_entrance_sensor_a_tag_is_decided_once_per_visit() {
    let mut s = St::new(|c| c.acquisition.require_presence = false);
    s.run_to("idle", 100);
    let read_for = |s: &mut St, tag: u64, ms: u32| {
        for _ in 0..ms / 100 {
            s.frame(tag, true);
            s.run(100);
        }
    };
    let unknown = |s: &St| count(s, |e| matches!(e, EventKind::UnknownTag { tag: 999 }));
    read_for(&mut s, 999, 10_000);
    assert_eq!(unknown(&s), 1, "an unknown tag standing at the reader");
    assert_eq!(s.p.counters().tags_accepted, 1);
    // It leaves (3 s without a read, more than the 2 s tag age) and comes back.
    s.run(3000);
    read_for(&mut s, 999, 1000);
    assert_eq!(unknown(&s), 2, "an unknown tag back after it left");
    // A known animal is fed and stays at the reader through its feed and after it.
    read_for(&mut s, 300, 15_000);
    assert_eq!(
        s.planned.len(),
        1,
        "fed again while it stayed at the reader"
    );
    // It leaves and comes back: a new visit, fed again (no repeat window here).
    s.run(3000);
    read_for(&mut s, 300, 15_000);
    assert_eq!(s.planned.len(), 2, "not fed on its next visit");
}

/// Paused from the panel, the station says so (`FeedingPaused`, once per change), and an
/// animal that comes while it is paused is said not fed, and why, once in its visit, however
/// often its tag is read; the visit is not decided: resumed while the animal stands there,
/// its next read feeds it. Without the entrance sensor, a visit after a gap longer than the
/// tag age is said again. Before (review s57), a paused station left no line for a visit.
#[test]
fn a_visit_while_feeding_is_paused_is_said_not_fed_and_fed_once_resumed() {
    let not_fed = |s: &St| -> Vec<String> {
        s.events
            .iter()
            .filter_map(|e| match e {
                EventKind::NotFed { tag: 300, reason } => Some(reason.clone()),
                _ => None,
            })
            .collect()
    };
    let paused = |s: &St| -> Vec<bool> {
        s.events
            .iter()
            .filter_map(|e| match e {
                EventKind::FeedingPaused { paused } => Some(*paused),
                _ => None,
            })
            .collect()
    };
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    s.step_cmds(vec![Command::Inhibit { on: true }]);
    s.step_cmds(vec![Command::Inhibit { on: true }]);
    s.arrive(300);
    for _ in 0..10 {
        s.frame(300, true);
        s.run(100);
    }
    assert_eq!(paused(&s), [true]);
    let said = not_fed(&s);
    assert_eq!(said.len(), 1, "{said:?}");
    assert!(said[0].contains("paused from the panel"), "{said:?}");
    assert!(s.planned.is_empty());
    assert_eq!(s.p.counters().visits_not_ready, 1);
    s.step_cmds(vec![Command::Inhibit { on: false }]);
    s.frame(300, true);
    s.run(100);
    assert_eq!(paused(&s), [true, false]);
    assert_eq!(s.planned.len(), 1, "not fed once resumed");

    let mut s = St::new(|c| c.acquisition.require_presence = false);
    s.run_to("idle", 100);
    s.step_cmds(vec![Command::Inhibit { on: true }]);
    let read_for = |s: &mut St, ms: u32| {
        for _ in 0..ms / 100 {
            s.frame(300, true);
            s.run(100);
        }
    };
    read_for(&mut s, 5000);
    assert_eq!(not_fed(&s).len(), 1, "{:?}", not_fed(&s));
    s.run(3000);
    read_for(&mut s, 1000);
    assert_eq!(not_fed(&s).len(), 2, "{:?}", not_fed(&s));
    assert!(s.planned.is_empty());
}

/// The roster's ration at every visit, and a log of what the program charged: (tag, grams,
/// wall time).
#[derive(Debug, Clone, Default)]
struct Charges(std::sync::Arc<std::sync::Mutex<Vec<(u64, f64, i64)>>>);

impl RationPolicy for Charges {
    fn decide(&mut self, _tag: u64, roster_ration_g: f64, _wall_ms: i64) -> MealDecision {
        MealDecision::Feed {
            grams: roster_ration_g,
            trimmed: None,
        }
    }
    fn record_fed(&mut self, tag: u64, grams: f64, wall_ms: i64) {
        self.0.lock().unwrap().push((tag, grams, wall_ms));
    }
}

/// The e-stop pressed for `held_ms`, released and reset; runs until the feed it stopped has
/// its result (within 20 s).
fn estop_then_reset(s: &mut St, held_ms: u32) {
    s.inp.set(DI::EstopOk, false);
    s.run(held_ms);
    s.inp.set(DI::EstopOk, true);
    s.run(100);
    s.step_cmds(vec![Command::Reset]);
    for _ in 0..20_000 {
        if !s.results.is_empty() {
            break;
        }
        s.step();
    }
    assert_eq!(s.results.len(), 1, "in {}", s.p.state().name());
}

/// A feed is charged to the ration policy at its decision (its intent's wall time), not when
/// its record closes: held through an e-stop of 20 s and closed after the reset, it still
/// counts in the window that granted it. The old code charged it at the closing scan's wall
/// time, 20 s and more later (in the field, hours: the reset's meal window).
#[test]
fn a_feed_is_charged_at_its_decision_not_when_its_record_closes() {
    let charges = Charges::default();
    let mut s = St::with_policy(|_| {}, Box::new(charges.clone()));
    s.run_to("idle", 100);
    s.arrive(477);
    s.run_to("holding", 3000);
    let decided = 1_700_000_000_000 + s.t as i64;
    estop_then_reset(&mut s, 20_000);
    let closed = s.results[0].closed_wall_ms;
    let charged = charges.0.lock().unwrap().clone();
    assert_eq!(charged.len(), 1, "{charged:?}");
    let (tag, _, at) = charged[0];
    assert_eq!(tag, 477);
    assert!(
        closed - decided > 20_000,
        "closed {closed}, decided about {decided}"
    );
    // The intent is written a few scans before the hold starts.
    assert!(
        (decided - 2000..=decided).contains(&at),
        "charged at {at}: {} ms after the hold began, the record closed at +{} ms",
        at - decided,
        closed - decided
    );
}

// Dosing and learning (from a review that ran the program against the simulated plant; each
// of these failed on the code before its fix, but the learned.json compatibility check).

/// One learning feed of `tag` from a hopper that flows `truth_g_per_s` at the profile's
/// opening on the profile's curve shape: the cell reads the planned mass scaled by the true
/// rate over the planned one. Returns the measured mass and the estimated mass less the true
/// mass of the hold (this drive's strokes take no time, so the estimate integrates the hold
/// alone), g.
fn learning_feed(s: &mut St, tag: u64, truth_g_per_s: f64) -> (f64, f64) {
    let n0 = s.results.len();
    s.arrive(tag);
    s.run_to("settling", 3000);
    let f = s.p.current_feed().unwrap().clone();
    let planned =
        s.p.curve(&f.intent.profile)
            .unwrap()
            .rate_g_per_s(f.intent.baffle_mm)
            * f.rate_factor;
    let m = f.intent.predicted_g * truth_g_per_s / planned;
    s.inp.scale = Some(ScaleInput {
        grams: f.scale_before_g.unwrap() + m,
        stable: true,
    });
    s.run_to("idle", 5000);
    s.leave();
    assert_eq!(s.results.len(), n0 + 1);
    let r = &s.results[n0];
    (m, r.estimated_g - truth_g_per_s * r.actual_hold_ms / 1000.0)
}

/// A lasting change of the hopper's flow is learned. The key learned the lamb's 604 g/s
/// (nine feeds), then the hopper runs 12 % faster: the old screen compared each ratio with
/// the median of the accepted ones only, so every feed was rejected (30 of 30) and each
/// dosed 336 g for 300, for good. Now four consistent rejections are taken for the change.
#[test]
fn a_lasting_change_of_the_flow_is_learned_not_rejected_for_good() {
    let mut s = St::new(|c| c.feed.mode = DosingMode::Learning).with_scale(0.0);
    s.run_to("idle", 100);
    for _ in 0..9 {
        learning_feed(&mut s, 300, 604.0);
    }
    let m: Vec<f64> = (0..16)
        .map(|_| learning_feed(&mut s, 300, 1.12 * 604.0).0)
        .collect();
    let rejected = count(&s, |e| matches!(e, EventKind::LearnRejected { .. }));
    for x in &m[12..] {
        assert!(
            (x - 300.0).abs() < 3.0,
            "{rejected} rejected; masses {m:.0?}"
        );
    }
    assert!(rejected <= 3, "{rejected} rejected; masses {m:.0?}");
    // The change is said once, as an event of its own.
    let reseeded = count(
        &s,
        |e| matches!(e, EventKind::LearnReseeded { key, .. } if key == "A@28.0mm"),
    );
    assert_eq!(reseeded, 1, "masses {m:.0?}");
}

/// The first feeds of a key cannot fix a bad median: a fresh key whose profile's rate is
/// 25 % below the hopper's. The old screen took the first three ratios unscreened while the
/// bounded steps were still climbing (1.25, 1.21, 1.18), rejected every feed that came
/// closer than 10 % to 1 below that median, and left the factor at 1.1255: +11 % for good.
#[test]
fn a_fresh_key_whose_profile_is_far_off_is_learned() {
    let mut s = St::new(|c| c.feed.mode = DosingMode::Learning).with_scale(0.0);
    s.run_to("idle", 100);
    let m: Vec<f64> = (0..20)
        .map(|_| learning_feed(&mut s, 300, 1.25 * 604.0).0)
        .collect();
    let f = s.p.learned().rate_factor["A@28.0mm"];
    for x in &m[16..] {
        assert!((x - 300.0).abs() < 3.0, "factor {f}; masses {m:.0?}");
    }
}

/// Two profiles of one pellet class and opening on one hopper share one physical flow:
/// Lamb (A 28 mm, 604 g/s, true) and a profile written at 680 g/s. The old key shared one
/// factor learned against each profile's own curve: the second's feeds stayed 11 % short
/// (its ratios rejected against the lamb's) and its estimated mass 34 g high.
#[test]
fn profiles_differing_only_in_rate_learn_one_flow() {
    let mut s = St::new(|c| {
        c.feed.mode = DosingMode::Learning;
        c.profiles[1].pellet_class = "A".into();
        c.profiles[1].baffle_mm = 28.0;
        c.profiles[1].rate_g_per_s = Some(680.0);
        c.roster[1].ration_g = 300.0;
    })
    .with_scale(0.0);
    s.run_to("idle", 100);
    let mut second = Vec::new();
    for _ in 0..8 {
        learning_feed(&mut s, 300, 604.0);
        second.push(learning_feed(&mut s, 477, 604.0));
    }
    for (m, est) in &second[4..] {
        assert!(
            (m - 300.0).abs() < 3.0 && est.abs() < 3.0,
            "second profile (measured, estimated - true of the hold): {second:.1?}"
        );
    }
}

/// Keys are exact: openings within 0.1 mm (28.0 and 28.04 mm) used to share `A@28.0mm`.
/// The one-decimal form of every earlier version stays, so stored keys are still found.
#[test]
fn learning_keys_are_exact_and_keep_the_stored_form() {
    use plc::program::learn_key;
    assert_eq!(learn_key("A", 28.0), "A@28.0mm");
    assert_eq!(learn_key("C", 30.5), "C@30.5mm");
    assert_ne!(learn_key("A", 28.04), learn_key("A", 28.0));
    assert_ne!(learn_key("A", 28.05), learn_key("A", 28.1));
}

/// A learned.json written by an earlier version (its `history` of ratios, its keys) still
/// loads, and its factor plans the feeds: a factor of 1.08 shortens the hold by 1/1.08.
#[test]
fn a_learned_file_of_the_old_format_still_loads_and_plans() {
    let old = r#"{
        "rate_factor": {"A@28.0mm": 1.08},
        "preact_g": {"C@30.0mm": 150.0},
        "flow_ratio": {"C@30.0mm": 0.97},
        "preact_feeds": {"C@30.0mm": 12},
        "history": {"A@28.0mm": [1.001, 0.999, 1.0, 1.002, 0.998, 1.0, 1.0, 1.001, 0.999]},
        "uncertainty": {"A@28.0mm": {"var_ln": 1e-6, "feeds": 40}},
        "hopper": {"dispensed_g": 1200.0, "cusum": 0.0, "active": null, "last_cycle": null}
    }"#;
    let learned: Learned = serde_json::from_str(old).unwrap();
    assert_eq!(learned.rate_factor["A@28.0mm"], 1.08);
    let hold = |l: Option<Learned>| {
        let mut s = St::new(|c| c.feed.mode = DosingMode::Learning);
        if let Some(l) = l {
            s.p.set_learned(l);
        }
        s.run_to("idle", 100);
        s.arrive(300);
        s.planned[0]
    };
    let (fresh, loaded) = (hold(None), hold(Some(learned)));
    // The strokes' mass scales too: the hold shortens by somewhat more than 1/1.08.
    assert!(loaded < fresh / 1.07, "holds {fresh} and {loaded} ms");
}

/// A gravimetric feed of `tag` on a cell that shows the flow (0.6 g/ms) 150 ms into the
/// hold; once it closes, the trough settles at what `measured` makes of the feed (its
/// preact and flow scale as planned and used), g.
fn grav_feed_settling_at(
    s: &mut St,
    tag: u64,
    mut measured: impl FnMut(&plc::program::Feed) -> f64,
) {
    let n0 = s.results.len();
    s.arrive(tag);
    // A short hold may have begun (and ended) while the tag was read.
    for _ in 0..3000 {
        if matches!(s.p.state().name(), "holding" | "closing" | "settling") {
            break;
        }
        s.step();
    }
    let f = s.p.current_feed().unwrap();
    let t0 = f.hold_started_ms.unwrap();
    let before = f.scale_before_g.unwrap();
    while s.p.state().name() == "holding" && s.t - t0 < 5000.0 {
        s.inp.scale = Some(ScaleInput {
            grams: before + (0.6 * (s.t - t0 - 150.0)).max(0.0),
            stable: false,
        });
        s.step();
    }
    let m = measured(s.p.current_feed().unwrap());
    s.inp.scale = Some(ScaleInput {
        grams: before + m,
        stable: true,
    });
    s.run_to("idle", 5000);
    s.leave();
    assert_eq!(s.results.len(), n0 + 1);
}

/// Gravimetric start-up: the first feeds of a key are screened against each other. Three
/// disturbed ones (ratios 0.90, 0.645, 1.077) and then a cell whose true preact differs
/// from the learned one: the old screen took the first three unscreened, fixed the median
/// at 0.90, and rejected every later feed (+22 % here), the preact frozen.
#[test]
fn gravimetric_start_up_feeds_cannot_fix_a_bad_median() {
    let mut s = St::new(|c| c.feed.mode = DosingMode::Gravimetric).with_scale(0.0);
    s.run_to("idle", 100);
    let mut p0 = 0.0;
    for r in [0.90, 0.645, 1.077] {
        grav_feed_settling_at(&mut s, 300, |f| {
            if p0 == 0.0 {
                p0 = f.preact_g;
            }
            300.0 * r
        });
    }
    // From here the after-close mass is p0 - 8 g at this feed's flow.
    let truth = p0 - 8.0;
    let mut m = Vec::new();
    for _ in 0..12 {
        grav_feed_settling_at(&mut s, 300, |f| {
            let x = 300.0 + f.preact_scale * (truth - f.preact_g);
            m.push(x);
            x
        });
    }
    let rejected = count(&s, |e| matches!(e, EventKind::LearnRejected { .. }));
    for x in &m[8..] {
        assert!(
            (x - 300.0).abs() < 3.0,
            "{rejected} rejected; masses {m:.0?}"
        );
    }
}

/// Gravimetric: a target within what the cell cannot see in time closes on its planned
/// hold, teaches no preact, and the shared preact is not clamped to it. A 300/120 g ration
/// mix on one key with a learned preact of 132 g: the old close condition (target less the
/// preact) held at the hold's first scan, so the 120 g feed closed at once with the stroke
/// mass (84 g), and the preact was clamped to 120 g, which the 300 g feeds then overshot.
#[test]
fn a_small_gravimetric_target_closes_on_its_plan_and_leaves_the_preact_alone() {
    let mut s = St::new(|c| {
        c.feed.mode = DosingMode::Gravimetric;
        c.roster[1].profile = "Lamb".into();
        c.roster[1].ration_g = 120.0;
    })
    .with_scale(0.0);
    let mut l = Learned::default();
    l.preact_g.insert("A@28.0mm".into(), 132.0);
    l.preact_feeds.insert("A@28.0mm".into(), 20);
    s.p.set_learned(l);
    s.run_to("idle", 100);
    // The mass the small feed gave: the plan's, less the flow of the hold it did not get.
    let small = |s: &mut St| {
        let n = s.results.len();
        let mut planned = (0.0, 0.0);
        grav_feed_settling_at(s, 477, |f| {
            planned = (f.intent.predicted_g, f.intent.hold_ms);
            f.intent.predicted_g
        });
        let r = &s.results[n];
        let m = planned.0 + 0.604 * (r.actual_hold_ms - planned.1);
        (m, r.actual_hold_ms, planned.1)
    };
    let preact = |s: &St| s.p.learned().preact_g["A@28.0mm"];
    let (m, hold, planned) = small(&mut s);
    assert!(
        hold >= planned - 1.0 && (m - 120.0).abs() < 2.0 && preact(&s) == 132.0,
        "120 g feed held {hold} of {planned} ms: {m:.1} g; the preact became {} g",
        preact(&s)
    );
    // The 300 g feed closes on the cell and teaches: its true preact is 140 g.
    grav_feed_settling_at(&mut s, 300, |f| {
        300.0 + f.preact_scale * (140.0 - f.preact_g)
    });
    let learned = preact(&s);
    assert!(learned > 132.5, "preact {learned}");
    let (m, hold, planned) = small(&mut s);
    assert!(
        hold >= planned - 1.0 && (m - 120.0).abs() < 2.0,
        "120 g feed held {hold} of {planned} ms: {m:.1} g"
    );
    assert_eq!(preact(&s), learned, "the 120 g feed moved the preact");
}

/// A policy whose clock check fails while `behind` is set (as the ledger's does while the
/// wall clock is earlier than its newest feed), feeding the roster's ration otherwise.
#[derive(Debug, Clone, Default)]
struct ClockCheck(std::sync::Arc<std::sync::atomic::AtomicBool>);

impl RationPolicy for ClockCheck {
    fn decide(&mut self, _tag: u64, roster_ration_g: f64, _wall_ms: i64) -> MealDecision {
        MealDecision::Feed {
            grams: roster_ration_g,
            trimmed: None,
        }
    }
    fn record_fed(&mut self, _tag: u64, _grams: f64, _wall_ms: i64) {}
    fn wall_clock_problem(&self, _wall_ms: i64) -> Option<String> {
        self.0
            .load(std::sync::atomic::Ordering::SeqCst)
            .then(|| "the wall clock is earlier than the ledger's newest feed".into())
    }
}

/// A wall clock behind the ledger raises `ClockBehindLedger` at once, without waiting for a
/// visit, and nothing is fed while it stands; it clears by itself once the clock is right,
/// and the next visit is fed. Before, only each visit's `NotFed` reason said why the
/// station fed nothing, possibly for days after a bogus forward jump was corrected.
#[test]
fn a_clock_behind_the_ledger_is_an_alarm_that_clears_by_itself() {
    let check = ClockCheck::default();
    check.0.store(true, std::sync::atomic::Ordering::SeqCst);
    let mut s = St::with_policy(|_| {}, Box::new(check.clone()));
    s.run_to("idle", 100);
    assert!(s.has_alarm(Alarm::ClockBehindLedger));
    s.arrive(477);
    s.run(500);
    assert!(s.planned.is_empty(), "fed with the clock behind the ledger");
    s.leave();
    check.0.store(false, std::sync::atomic::Ordering::SeqCst);
    s.run(5);
    assert!(!s.has_alarm(Alarm::ClockBehindLedger));
    s.arrive(477);
    s.run(500);
    assert_eq!(s.planned.len(), 1, "not fed once the clock was right");
}

// The learned state across a reordering of the profiles and across a crash (each failed on
// the code before its fix).

/// The station with the lamb's profile (A 28 mm, 604 g/s) and a second of the same class and
/// opening written at 680 g/s (the ram's, 300 g), in learning mode; `swapped`: the second
/// profile first in the configuration.
fn shared_key(swapped: bool) -> impl FnOnce(&mut ProgramConfig) {
    move |c| {
        c.feed.mode = DosingMode::Learning;
        c.profiles[1].pellet_class = "A".into();
        c.profiles[1].baffle_mm = 28.0;
        c.profiles[1].rate_g_per_s = Some(680.0);
        c.roster[1].ration_g = 300.0;
        if swapped {
            c.profiles.swap(0, 1);
        }
    }
}

/// The hold planned for `tag`'s next feed by a station configured by `edit` that loaded the
/// learned state `json` (a `learned.json`), and what it would save of it.
fn plan_after_loading(
    edit: impl FnOnce(&mut ProgramConfig),
    json: &str,
    tag: u64,
) -> (f64, String) {
    let mut s = St::new(edit).with_scale(0.0);
    s.p.set_learned(serde_json::from_str(json).unwrap());
    s.run_to("idle", 100);
    s.arrive(tag);
    assert_eq!(s.planned.len(), 1, "no feed planned for {tag}");
    (s.planned[0], serde_json::to_string(s.p.learned()).unwrap())
}

/// A factor learned with the lamb's profile first, saved, and loaded with the profiles the
/// other way round plans both profiles' feeds as before, and so after one more save and
/// load in the first order (a restart). Before, the factor multiplied the curve of whichever
/// profile came first: loaded behind the 680 g/s profile, the learned 630 g/s became 709,
/// every feed of the key 11 % short.
#[test]
fn a_saved_factor_plans_the_same_feeds_after_the_profiles_are_reordered() {
    let mut s = St::new(shared_key(false)).with_scale(0.0);
    s.run_to("idle", 100);
    for _ in 0..6 {
        learning_feed(&mut s, 300, 630.0);
    }
    let f = s.p.learned().rate_factor["A@28.0mm"];
    assert!((f * 604.0 / 630.0 - 1.0).abs() < 0.01, "factor {f}");
    let saved = serde_json::to_string(s.p.learned()).unwrap();
    for tag in [300, 477] {
        let (first, _) = plan_after_loading(shared_key(false), &saved, tag);
        let (swapped, resaved) = plan_after_loading(shared_key(true), &saved, tag);
        let (back, _) = plan_after_loading(shared_key(false), &resaved, tag);
        assert!(
            (swapped - first).abs() < 1e-6 * first && (back - first).abs() < 1e-6 * first,
            "tag {tag}: holds {first} ms (saved order), {swapped} ms (reordered), {back} ms \
             (reordered, saved and loaded in the first order again)"
        );
    }
}

/// A `learned.json` of an earlier version (no `reference_g_per_s`) still loads and plans as
/// it did: its factors count as relative to the current first profile of their key, the
/// rule those versions used (documented in `plc::learning`). From then on the reference is
/// saved with it, so a later reordering of the profiles keeps its meaning. Before, the file
/// loaded too, but once reordered its factor meant another flow.
#[test]
fn an_old_learned_file_without_references_loads_and_then_keeps_its_meaning() {
    let old = r#"{
        "rate_factor": {"A@28.0mm": 1.08},
        "preact_g": {},
        "observed": {"A@28.0mm": [1.079, 1.081, 1.08]},
        "uncertainty": {"A@28.0mm": {"var_ln": 1e-6, "feeds": 40}},
        "hopper": {"dispensed_g": 1200.0, "cusum": 0.0, "active": null, "last_cycle": null}
    }"#;
    let learned: Learned = serde_json::from_str(old).unwrap();
    assert!(learned.reference_g_per_s.is_empty());
    // With the lamb alone on the key the file's meaning is plain: 1.08 × 604 g/s.
    let (alone, _) = plan_after_loading(|c| c.feed.mode = DosingMode::Learning, old, 300);
    let (first, resaved) = plan_after_loading(shared_key(false), old, 300);
    assert!(
        (first - alone).abs() < 1e-6 * alone,
        "{first} ms against {alone} ms"
    );
    let resaved_state: Learned = serde_json::from_str(&resaved).unwrap();
    assert_eq!(resaved_state.reference_g_per_s["A@28.0mm"], 604.0);
    assert_eq!(resaved_state.rate_factor["A@28.0mm"], 1.08);
    let (swapped, _) = plan_after_loading(shared_key(true), &resaved, 300);
    assert!(
        (swapped - alone).abs() < 1e-6 * alone,
        "reordered after loading the old file: {swapped} ms against {alone} ms"
    );
}

/// The learned state the latest event carries (what the daemon saved last).
fn last_saved_state(s: &St) -> Learned {
    let state = s.events.iter().rev().find_map(|e| match e {
        EventKind::Learned { state, .. } | EventKind::LearnRejected { state, .. } => state.clone(),
        _ => None,
    });
    let json = serde_json::to_string(&*state.expect("no event carried the learned state")).unwrap();
    serde_json::from_str(&json).unwrap()
}

/// A crash keeps the outlier screen: the state the latest learning event carried (all the
/// daemon saves before an orderly stop) restores a program whose screen decides as the
/// crashed one's would have. Nine feeds at 604 g/s, then the hopper runs 12 % faster:
/// - crashed after three of the faster feeds, the restarted program takes the fourth for the
///   lasting change, as the running one does (the crash-time save had only the factors and
///   preacts: the rejections were lost and the window started again);
/// - crashed after the change was learned (median of the window 1.12, the factor one bounded
///   step from 1), a single feed at the old flow less 2 % is rejected by both (the restarted
///   screen, with only the factor to go by, took it: 5 % from 1.03).
#[test]
fn the_learned_state_in_the_events_restores_the_outlier_screen_after_a_crash() {
    let learning = |c: &mut ProgramConfig| c.feed.mode = DosingMode::Learning;
    let restart = |saved: Learned| {
        let mut r = St::new(learning).with_scale(0.0);
        r.p.set_learned(saved);
        r.run_to("idle", 100);
        r
    };
    let reseeded = |s: &St| count(s, |e| matches!(e, EventKind::LearnReseeded { .. }));
    let rejected = |s: &St| count(s, |e| matches!(e, EventKind::LearnRejected { .. }));
    let mut s = St::new(learning).with_scale(0.0);
    s.run_to("idle", 100);
    for _ in 0..9 {
        learning_feed(&mut s, 300, 604.0);
    }
    for _ in 0..3 {
        learning_feed(&mut s, 300, 1.12 * 604.0);
    }
    assert_eq!((rejected(&s), reseeded(&s)), (3, 0));
    let saved = last_saved_state(&s);
    assert_eq!(
        saved,
        s.p.learned().persisted(),
        "the event's state is not the program's"
    );
    let mut r = restart(saved);
    assert_eq!(r.p.learned().persisted(), s.p.learned().persisted());
    learning_feed(&mut s, 300, 1.12 * 604.0);
    learning_feed(&mut r, 300, 1.12 * 604.0);
    assert_eq!(
        reseeded(&s),
        1,
        "the running program did not take the change"
    );
    assert_eq!(
        reseeded(&r),
        1,
        "the restarted program did not take the change"
    );

    let saved = last_saved_state(&s);
    let f = saved.rate_factor["A@28.0mm"];
    assert!(
        f < 1.05,
        "factor {f}: the test needs it far from the window's median"
    );
    let mut r = restart(saved);
    let (n, m) = (rejected(&s), rejected(&r));
    learning_feed(&mut s, 300, 0.98 * 604.0);
    learning_feed(&mut r, 300, 0.98 * 604.0);
    assert_eq!(rejected(&s), n + 1, "the running program took the outlier");
    assert_eq!(
        rejected(&r),
        m + 1,
        "the restarted program took the outlier"
    );
}

/// A step of the wall clock against the monotonic one is reported once, with its size and
/// the reading it replaced; a slew (83 ms/s, chrony's fastest) and a long stalled scan are
/// not steps. Before, nothing in the station noticed a step: the feeds recorded after a
/// bogus step forward were only found once the clock was right again and the guard
/// refused to feed.
#[test]
fn a_wall_clock_step_is_reported_once_and_a_slew_or_a_stalled_scan_is_not() {
    let steps = |s: &St| -> Vec<(i64, i64)> {
        s.events
            .iter()
            .filter_map(|e| match e {
                EventKind::WallClockStepped {
                    by_ms,
                    from_wall_ms,
                } => Some((*by_ms, *from_wall_ms)),
                _ => None,
            })
            .collect()
    };
    let mut s = St::new(|_| {});
    s.run(2000);
    assert_eq!(steps(&s), vec![]);
    // Slewed 83 ms per second for 5 s: 415 ms in all, never a second between two scans.
    for _ in 0..5000 {
        s.wall_extra_ms += 0.083;
        s.step();
    }
    assert_eq!(steps(&s), vec![]);
    // A scan stalled for 10 s: both clocks moved on alike.
    s.dt = 10_000.0;
    s.step();
    s.dt = 1.0;
    s.run(10);
    assert_eq!(steps(&s), vec![]);
    // A year forward, then 5 s back.
    const YEAR_MS: f64 = 365.0 * 86_400_000.0;
    let wall = |s: &St| 1_700_000_000_000 + (s.t + s.wall_extra_ms).floor() as i64;
    let before = wall(&s) + 1;
    s.wall_extra_ms += YEAR_MS;
    s.run(100);
    let got = steps(&s);
    assert_eq!(got.len(), 1, "{got:?}");
    assert!((got[0].0 - YEAR_MS as i64).abs() <= 1, "{got:?}");
    assert!((got[0].1 - before).abs() <= 1, "{got:?} against {before}");
    s.wall_extra_ms -= 5000.0;
    s.run(100);
    let got = steps(&s);
    assert_eq!(got.len(), 2, "{got:?}");
    assert!((got[1].0 + 5000).abs() <= 1, "{got:?}");
    // Just under the threshold: not a step.
    s.wall_extra_ms += plc::program::WALL_CLOCK_STEP_MS - 2.0;
    s.run(10);
    assert_eq!(steps(&s).len(), 2);
}

/// The screen's observations keep in step with the factor through a mode without learning.
/// A state learned in mode `learning` with the lamb's profile (604 g/s) first, loaded in
/// mode `timed` with the 680 g/s profile first and saved again, then loaded in `learning`
/// with that order: the feeds at the true 604 g/s are accepted. Before, `timed` scaled the
/// factor to the new reference but not the screen's factors (they were taken for preacts
/// outside mode `learning`), and the first three feeds were rejected against a factor that
/// was right. A state loaded in a mode that screens other observations (`gravimetric`:
/// preacts) starts its screen again.
#[test]
fn the_screen_follows_the_factor_through_a_timed_restart_and_restarts_in_another_mode() {
    let roundtrip = |l: &Learned| -> Learned {
        serde_json::from_str(&serde_json::to_string(&l.persisted()).unwrap()).unwrap()
    };
    let rejected = |s: &St| count(s, |e| matches!(e, EventKind::LearnRejected { .. }));
    let mut s = St::new(shared_key(false)).with_scale(0.0);
    s.run_to("idle", 100);
    for _ in 0..6 {
        learning_feed(&mut s, 300, 604.0);
    }
    assert_eq!(rejected(&s), 0);
    let saved = roundtrip(s.p.learned());
    assert_eq!(saved.observed_mode, Some(DosingMode::Learning));
    assert!(saved.observed["A@28.0mm"].len() >= 5);

    let timed = |c: &mut ProgramConfig| {
        shared_key(true)(c);
        c.feed.mode = DosingMode::Timed;
    };
    let mut t = St::new(timed).with_scale(0.0);
    t.p.set_learned(saved.clone());
    let resaved = roundtrip(t.p.learned());
    let (f, w) = (
        &resaved.rate_factor["A@28.0mm"],
        &resaved.observed["A@28.0mm"],
    );
    for v in w {
        assert!(
            (v / f - 1.0).abs() < 0.05,
            "window {w:?} against factor {f}"
        );
    }

    let mut u = St::new(shared_key(true)).with_scale(0.0);
    u.p.set_learned(resaved);
    u.run_to("idle", 100);
    for _ in 0..3 {
        learning_feed(&mut u, 300, 604.0);
    }
    assert_eq!(rejected(&u), 0, "feeds at the learned flow were rejected");

    let gravimetric = |c: &mut ProgramConfig| {
        shared_key(false)(c);
        c.feed.mode = DosingMode::Gravimetric;
    };
    let mut g = St::new(gravimetric).with_scale(0.0);
    g.p.set_learned(saved);
    assert!(g.p.learned().observed.is_empty(), "factors kept as preacts");
    assert_eq!(g.p.learned().observed_mode, None);
}

/// A guard as the ledger's policy keeps it: the newest feed time it has been told of, from
/// `record_fed` (intents) and `saw_feed_time` (every stamp the ledger gets).
#[derive(Debug, Clone, Default)]
struct NewestGuard(std::sync::Arc<std::sync::Mutex<Option<i64>>>);

impl NewestGuard {
    fn see(&self, wall_ms: i64) {
        let mut n = self.0.lock().unwrap();
        *n = Some(n.map_or(wall_ms, |v| v.max(wall_ms)));
    }
}

impl RationPolicy for NewestGuard {
    fn decide(&mut self, _tag: u64, roster_ration_g: f64, _wall_ms: i64) -> MealDecision {
        MealDecision::Feed {
            grams: roster_ration_g,
            trimmed: None,
        }
    }
    fn record_fed(&mut self, _tag: u64, _grams: f64, wall_ms: i64) {
        self.see(wall_ms);
    }
    fn saw_feed_time(&mut self, wall_ms: i64) {
        self.see(wall_ms);
    }
    fn wall_clock_problem(&self, wall_ms: i64) -> Option<String> {
        self.0
            .lock()
            .unwrap()
            .filter(|n| wall_ms < *n)
            .map(|n| format!("clock {wall_ms} behind {n}"))
    }
}

/// The clock steps a year forward while a feed holds, so the feed ends a year ahead, and
/// then back (a time server putting it right): the running station's guard knows of the
/// end, as the ledger (and so a restarted station) does, and raises `ClockBehindLedger`.
/// The program told the policy only of the intent (`record_fed`), so the running station
/// fed on while a restart would refuse (found by review). A feed that never opened tells
/// the guard of its intent and end too.
#[test]
fn the_running_guard_knows_every_stamp_the_ledger_gets() {
    const YEAR_MS: f64 = 365.0 * 86_400_000.0;
    let guard = NewestGuard::default();
    let mut s = St::with_policy(|_| {}, Box::new(guard.clone()));
    s.run_to("idle", 100);
    s.arrive(477);
    s.run_to("holding", 3000);
    s.wall_extra_ms += YEAR_MS;
    for _ in 0..20_000 {
        if !s.results.is_empty() {
            break;
        }
        s.step();
    }
    assert_eq!(s.results.len(), 1, "in {}", s.p.state().name());
    let closed = s.results[0].closed_wall_ms;
    assert_eq!(*guard.0.lock().unwrap(), Some(closed));
    s.leave();
    s.wall_extra_ms -= YEAR_MS;
    s.run(10);
    assert!(s.has_alarm(Alarm::ClockBehindLedger));
    s.arrive(477);
    s.run(500);
    assert_eq!(s.planned.len(), 1, "fed with the clock behind the ledger");

    // A feed decided and stopped by an e-stop before the baffle opened.
    let guard = NewestGuard::default();
    let mut s = St::with_policy(|_| {}, Box::new(guard.clone()));
    s.run_to("idle", 100);
    s.arrive(477);
    for _ in 0..3000 {
        if !s.planned.is_empty() {
            break;
        }
        s.step();
    }
    assert_eq!(s.planned.len(), 1);
    let decided = *guard.0.lock().unwrap();
    assert!(decided.is_some(), "the intent's time was not seen");
    estop_then_reset(&mut s, 100);
    assert_ne!(s.results[0].outcome, FeedOutcome::Completed);
    assert_eq!(*guard.0.lock().unwrap(), Some(s.results[0].closed_wall_ms));
}

/// A station configured with a load cell (`load_cell`) in mode gravimetric.
fn with_cell(c: &mut ProgramConfig) {
    c.feed.mode = DosingMode::Gravimetric;
    c.load_cell = true;
}

/// Every alarm raised, with its detail, in order.
fn raised_alarms(s: &St) -> Vec<(Alarm, String)> {
    s.events
        .iter()
        .filter_map(|e| match e {
            EventKind::AlarmRaised { alarm, detail } => Some((*alarm, detail.clone())),
            _ => None,
        })
        .collect()
}

fn scale_lost_raised(s: &St) -> Vec<String> {
    raised_alarms(s)
        .into_iter()
        .filter(|(a, _)| *a == Alarm::ScaleLost)
        .map(|(_, detail)| detail)
        .collect()
}

/// A configured load cell that never answers from the start (a wrong unit id, unplugged):
/// no feed starts while it has not answered, its first contact's grace (2 s, as every
/// device's) later `ScaleLost` is raised, as for a cell lost while running, and it clears
/// once the cell answers, after which a feed closes on the cell. Before, the alarm watched
/// the cell only after a first good reading: no alarm, and the gravimetric feeds closed on
/// their plan, unmeasured.
#[test]
fn a_configured_load_cell_dead_from_the_start_raises_scale_lost_and_nothing_is_fed() {
    let mut s = St::new(with_cell);
    s.run_to("idle", 100);
    s.arrive(477);
    s.run(1000);
    // Within the grace: no alarm yet, and no feed on a cell not yet heard from.
    assert!(s.t < 2000.0);
    assert!(scale_lost_raised(&s).is_empty());
    assert!(s.planned.is_empty(), "fed before the cell answered");
    s.run(1000);
    assert!(s.has_alarm(Alarm::ScaleLost), "{:?}", s.p.alarms());
    assert_eq!(
        scale_lost_raised(&s),
        ["load cell not answering since the start"]
    );
    assert!(s.out.get(DQ::FaultLamp) && !s.out.get(DQ::ReadyLamp));
    s.leave();
    s.arrive(477);
    s.run(500);
    assert!(s.planned.is_empty(), "fed with the load cell lost");
    s.leave();
    // The cell answers: the alarm clears by itself, and the next feed closes on its reading.
    s = s.with_scale(0.0);
    s.run(10);
    assert!(s.p.alarms().is_empty(), "{:?}", s.p.alarms());
    grav_feed(&mut s, false);
    assert_eq!(s.results.len(), 1);
    let r = &s.results[0];
    assert_eq!(r.outcome, FeedOutcome::Completed);
    assert!(
        r.actual_hold_ms < s.planned[0] - 50.0,
        "held {} ms of {} planned: not closed on the cell",
        r.actual_hold_ms,
        s.planned[0]
    );
    assert_eq!(scale_lost_raised(&s).len(), 1);
}

/// No false alarm at the start: a configured cell that answers from the first scan (the
/// simulated plant), or only within the first contact's grace (the first poll of a bus
/// line), raises nothing; one lost later gets the running link's `comm_loss_ms`, as before.
#[test]
fn a_configured_load_cell_answering_within_the_grace_raises_nothing() {
    let mut s = St::new(with_cell).with_scale(0.0);
    s.run_to("idle", 100);
    grav_feed(&mut s, false);
    assert_eq!(s.results.len(), 1);
    assert_eq!(s.results[0].outcome, FeedOutcome::Completed);
    assert!(s.p.alarms().is_empty(), "{:?}", s.p.alarms());
    assert_eq!(count(&s, |e| matches!(e, EventKind::AlarmRaised { .. })), 0);

    let mut late = St::new(with_cell);
    late.run(1900);
    assert!(late.p.alarms().is_empty(), "{:?}", late.p.alarms());
    late = late.with_scale(0.0);
    late.run(3000);
    assert!(late.p.alarms().is_empty(), "{:?}", late.p.alarms());
    // Lost once it has answered: the alarm after comm_loss_ms (200 ms).
    late.inp.links.scale = false;
    late.run(150);
    assert!(!late.has_alarm(Alarm::ScaleLost));
    late.run(100);
    assert_eq!(scale_lost_raised(&late), ["load cell not answering"]);
}

/// Without a configured cell (and none seen), nothing watches it: a timed station without
/// a load cell raises no alarm and feeds.
#[test]
fn no_load_cell_configured_raises_no_scale_alarm() {
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    s.run(3000);
    s.arrive(300);
    s.run_to("idle", 5000);
    s.run(100);
    assert!(s.p.alarms().is_empty(), "{:?}", s.p.alarms());
    assert_eq!(s.planned.len(), 1);
}

/// Maintenance: the upper limit switch halts a jog up and latches `UpperLimitHit`. Before, a
/// switch that chattered (or a cam the baffle overtravels, so the switch opens again) let the
/// still-held jog drive on up past it: the jog up was refused only while the switch read
/// made. Now a jog up stays refused while the alarm is latched; a reset, once off the switch,
/// allows it again.
#[test]
fn a_latched_upper_limit_refuses_a_held_jog_up_when_the_switch_chatters() {
    let mut s = St::new(|_| {});
    s.slow = true;
    s.run_to("idle", 100);
    s.inp.set(DI::AutoMode, false);
    s.run(10);
    assert_eq!(s.p.state().name(), "manual");
    // Jog up, held on the hard-wired input.
    s.inp.set(DI::JogUp, true);
    s.run(500);
    assert!(s.inp.servo.position_pulses > 0);
    // The limit switch makes: halted, alarm latched.
    s.inp.set(DI::UpperLimit, true);
    s.step();
    assert!(matches!(s.out.servo.kind, ServoCommandKind::Halt));
    assert!(s.has_alarm(Alarm::UpperLimitHit));
    s.run(50);
    let at_switch = s.inp.servo.position_pulses;
    // The contact bounces open for 5 ms (the jog is still held), then is made again.
    let mut ups = 0;
    for i in 0..50 {
        s.inp.set(DI::UpperLimit, !(0..5).contains(&i));
        let seq = s.out.servo.seq;
        s.step();
        if s.out.servo.seq != seq
            && matches!(s.out.servo.kind, ServoCommandKind::MoveAbs { target_pulses, .. } if target_pulses > at_switch)
        {
            ups += 1;
        }
    }
    let now = s.inp.servo.position_pulses;
    assert!(
        ups == 0 && now <= at_switch,
        "{ups} jog-up move(s) commanded with UpperLimitHit latched: {at_switch} -> {now} pulses"
    );
    // Off the switch and reset (in maintenance): jogging up works again.
    s.inp.set(DI::JogUp, false);
    s.inp.set(DI::JogDown, true);
    s.run(200);
    s.inp.set(DI::UpperLimit, false);
    s.inp.set(DI::JogDown, false);
    s.run(10);
    s.step_cmds(vec![Command::Reset]);
    assert!(!s.has_alarm(Alarm::UpperLimitHit), "{:?}", s.p.alarms());
    let before = s.inp.servo.position_pulses;
    s.inp.set(DI::JogUp, true);
    s.run(100);
    assert!(s.inp.servo.position_pulses > before);
}

/// A gravimetric station on a scripted drive that runs at its speed, holding the first feed
/// of tag 477 (the scale tared at 0 g).
fn gravimetric_holding() -> St {
    let mut s = St::new(|c| c.feed.mode = DosingMode::Gravimetric).with_scale(0.0);
    s.slow = true;
    s.run_to("idle", 100);
    s.inp.set(DI::AnimalAtEntrance, true);
    s.step();
    s.frame(477, true);
    s.run(50);
    s.frame(477, true);
    s.run_to("holding", 3000);
    s
}

/// Gravimetric: a feed whose load cell link drops at the end of its hold closes on its
/// planned hold (the right fail-safe), at the flow the cell had shown. Before, it then taught
/// the preact as if the cell had closed it (only a feed closed at its hold limit was
/// excluded); now it is marked closed on its plan (`planned_close`) and, like a feed that
/// closed at its hold limit, teaches none. Its settled mass over its hold is still the flow
/// it delivered, which its key learns for the next plan (session 51).
#[test]
fn a_gravimetric_feed_closed_on_its_plan_after_a_cell_dropout_teaches_no_preact() {
    let mut s = gravimetric_holding();
    let p0 = s.p.current_feed().unwrap().preact_g;
    let planned = s.planned[0];
    let t0 = s.t;
    // The flow is 20 % below the plan: the cell would hold the gate open longer than the plan.
    while s.t - t0 < planned - 50.0 {
        s.inp.scale = Some(ScaleInput {
            grams: 0.48 * (s.t - t0),
            stable: false,
        });
        s.step();
    }
    // The cell's link drops (for less than comm_loss_ms): the hold ends on its plan, at the
    // flow the cell showed (20 % below the table: the plan's hold / 0.8), not the table's
    // (which would have closed 20 % short; session 50).
    s.inp.links.scale = false;
    let t_drop = s.t;
    s.run_to("closing", (0.3 * planned) as u32 + 50);
    let hold = s.t - t0;
    assert!(
        (hold - planned / 0.8).abs() < 0.03 * planned,
        "closed after {hold:.0} ms of hold; planned {planned:.0} ms at the table's flow"
    );
    assert!(s.t - t_drop < 400.0, "the dropout ran {} ms", s.t - t_drop);
    assert!(s.p.current_feed().unwrap().planned_close);
    s.inp.links.scale = true;
    let g = 0.48 * planned;
    s.inp.scale = Some(ScaleInput {
        grams: g,
        stable: true,
    });
    for _ in 0..5000 {
        if !s.results.is_empty() {
            break;
        }
        s.step();
    }
    let r = s.results[0].clone();
    assert_eq!(r.outcome, FeedOutcome::Completed);
    assert!(r.measured_g.is_some());
    let p1 = s.p.learned().preact_g.get("C@30.0mm").copied();
    assert!(
        p1.is_none_or(|p| (p - p0).abs() < 1e-9),
        "a feed closed on its time plan (cell link lost) taught the preact: {p0:.1} -> {p1:?} g"
    );
    // It still delivered its flow, which its key learns (and the one event reports, with
    // the learned preact as it was: none, if the key has learned none).
    assert_eq!(
        count(
            &s,
            |e| matches!(e, EventKind::Learned { preact_g, .. } if *preact_g == p1)
        ),
        1
    );
    assert_eq!(count(&s, |e| matches!(e, EventKind::Learned { .. })), 1);
    // The settled reading here is the cell's at the planned hold (0.48 g/ms, 0.8 of the
    // table's flow), after a hold of the planned / 0.8: 0.64 of the table, less with the
    // strokes the table adds (0.628 measured).
    let delivered = s.p.learned().delivered_flow("C@30.0mm").unwrap();
    assert!(
        (0.6..0.64).contains(&delivered),
        "delivered flow {delivered}"
    );
}

/// A feed cut short by an e-stop in its hold is recorded once the reset's reference run has
/// closed the baffle, maybe minutes later. By then the animal, still at the trough, has eaten
/// from it. Before, the cell's reading then was recorded as the feed's measured mass (5 g of
/// about 150) and charged to the animal, whose allowance got back what it ate. Now a feed that
/// did not go through settling has no measured mass and is charged its estimate, as one whose
/// animal left.
#[test]
fn a_feed_recorded_after_an_estop_is_charged_its_estimate_not_the_eaten_trough() {
    let charges = Charges::default();
    let mut s = St::with_policy(|_| {}, Box::new(charges.clone())).with_scale(0.0);
    s.run_to("idle", 100);
    s.arrive(300);
    s.run_to("holding", 3000);
    // 250 ms of flow at about 600 g/s lands in the trough.
    s.run(250);
    s.inp.scale = Some(ScaleInput {
        grams: 150.0,
        stable: true,
    });
    s.inp.set(DI::EstopOk, false);
    s.run(100);
    // The baffle stands halted open through a 60 s stop; what flows, the animal eats,
    // and it is still at the trough when the stop is released.
    s.inp.scale = Some(ScaleInput {
        grams: 5.0,
        stable: true,
    });
    s.run(60_000);
    s.inp.set(DI::EstopOk, true);
    s.run(100);
    s.step_cmds(vec![Command::Reset]);
    for _ in 0..20_000 {
        if !s.results.is_empty() {
            break;
        }
        s.step();
    }
    let r = s.results[0].clone();
    assert_eq!(r.outcome, FeedOutcome::Aborted);
    assert_eq!(
        r.measured_g, None,
        "measured from the trough after the animal ate"
    );
    let charged = charges.0.lock().unwrap().clone();
    assert_eq!(charged.len(), 1, "{charged:?}");
    assert!(
        (charged[0].1 - r.estimated_g).abs() < 1e-9 && r.estimated_g > 100.0,
        "charged {charged:?}, estimated {:.0} g",
        r.estimated_g
    );
}

/// `servo.travel_min_mm` above 0 passed the configuration check (0 <= min < max), but the
/// reference run ends at the home switch, 0 pulses, and is done only when the position is
/// within `closed_tolerance_mm` of `travel_min_mm` with the home switch made: such a station
/// never left homing. Now the program refuses to be built with it, saying why.
#[test]
fn a_closed_position_above_the_home_switch_is_refused() {
    let mut cfg: ProgramConfig = toml::from_str(CFG).unwrap();
    cfg.servo.travel_min_mm = 2.0;
    let err = Program::new(cfg, &RateTable::paper(), Box::new(FixedRation), 1)
        .expect_err("a closed position of 2 mm was accepted");
    let msg = err.to_string();
    assert!(
        msg.contains("servo.travel_min_mm") && msg.contains("home switch"),
        "{msg}"
    );
}

/// The I/O module's link lost is a latched fault (a reset is needed). Before, its alarm was
/// not latched: once the link was back, the program sat in `fault` with no alarm at all,
/// the fault lamp and the ready lamp off, so nothing told the technician why the station did
/// not feed or that it needed a reset. Now `DioLost` latches like `ServoLinkLost`, and the
/// reset clears it.
#[test]
fn a_fault_from_a_lost_io_module_keeps_its_alarm_until_reset() {
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    s.inp.links.dio = false;
    s.run(300);
    assert_eq!(s.p.state().name(), "fault");
    s.inp.links.dio = true;
    s.run(10);
    assert_eq!(s.p.state().name(), "fault");
    assert!(
        s.has_alarm(Alarm::DioLost) && s.out.get(DQ::FaultLamp),
        "in fault with alarms {:?}, fault lamp {}",
        s.p.alarms(),
        s.out.get(DQ::FaultLamp)
    );
    s.step_cmds(vec![Command::Reset]);
    s.run_to("idle", 1000);
    assert!(s.p.alarms().is_empty(), "{:?}", s.p.alarms());
}

/// The drive reports it has lost its reference while the station is idle (a drive that
/// restarted within the link's loss window: its counter and `homed` gone, no alarm code).
/// Before, `ready_for_feed` refused every feed and nothing said why: the station sat in
/// `idle` with its ready lamp lit, read tags and fed nobody. Now it faults with
/// `ReferenceLost` (nothing moves: an absolute move means nothing to it), the ready lamp
/// goes off, and the reset's reference run recovers.
#[test]
fn a_drive_that_loses_its_reference_in_idle_faults_with_an_alarm() {
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    let seq = s.out.servo.seq;
    s.inp.servo.homed = false;
    s.run(100);
    assert_eq!(s.p.state().name(), "fault");
    assert!(s.has_alarm(Alarm::ReferenceLost), "{:?}", s.p.alarms());
    assert_eq!(s.closing_flag(), Some(false));
    assert_eq!(
        s.out.servo.seq, seq,
        "a command went to an unreferenced drive"
    );
    assert!(!s.out.get(DQ::ReadyLamp) && s.out.get(DQ::FaultLamp));
    s.arrive(300);
    s.run(1000);
    assert_eq!(count(&s, |e| matches!(e, EventKind::FeedPlanned { .. })), 0);
    s.leave();
    s.step_cmds(vec![Command::Reset]);
    s.run_to("idle", 1000);
    alarm_free_and_feeds(&mut s);
}

/// Power comes back with the baffle on its upper limit switch (maintenance jogged it up to
/// the switch, then the controller restarted or the power was cut). Before, the power-up
/// reference run was stopped at its first scan and the fault's "close" was an absolute move
/// to 0 pulses, where the unreferenced drive already was: nothing moved; the reset was
/// refused while the switch was made, and a fault allows no jog, so the baffle stayed fully
/// open over the hopper for good. Now the alarm latches but the reference run, which drives
/// down, goes on; a reset out of a fault is accepted on the switch, since a reference run
/// follows. Here the drive never finds home and never leaves the switch: the run times out,
/// and each reset starts another one instead of being refused.
#[test]
fn powering_up_on_the_upper_limit_switch_homes_off_it() {
    let mut s = St::new(|_| {});
    s.home_never_done = true; // the drive searches (slowly) for the home switch
    let pin = |s: &mut St| {
        // The gate is physically at the top until something really drives it down.
        s.inp.set(DI::UpperLimit, true);
        s.inp.set(DI::HomeSwitch, false);
    };
    pin(&mut s);
    let mut homes = 0;
    for i in 0..20_000 {
        let seq = s.out.servo.seq;
        let cmds = if i % 2000 == 1999 {
            vec![Command::Reset]
        } else {
            vec![]
        };
        s.step_cmds(cmds);
        if s.out.servo.seq != seq && matches!(s.out.servo.kind, ServoCommandKind::Home { .. }) {
            homes += 1;
        }
        pin(&mut s);
        if i == 100 {
            assert_eq!(s.p.state().name(), "homing", "alarms {:?}", s.p.alarms());
            assert!(s.has_alarm(Alarm::UpperLimitHit));
        }
    }
    // The first run timed out (10 s) into a fault; the next reset was accepted on the switch
    // and started another run (resets during a run are refused, as before).
    let accepted = count(&s, |e| matches!(e, EventKind::Reset { accepted: true, .. }));
    assert!(
        homes >= 2 && accepted >= 1,
        "{homes} reference runs, {accepted} resets accepted"
    );
    assert_eq!(s.p.state().name(), "homing", "alarms {:?}", s.p.alarms());
}

/// The same power-up on the upper limit switch with a drive that finds home: the reference
/// run leaves the switch and closes the baffle; the latched alarm says what happened and one
/// reset (the switch released) lets the station feed.
#[test]
fn powering_up_on_the_upper_limit_switch_closes_and_feeds_after_a_reset() {
    let mut s = St::new(|_| {});
    s.inp.set(DI::UpperLimit, true);
    s.inp.set(DI::HomeSwitch, false);
    // The reference run is commanded; the (instant) drive is home, off the switch.
    s.step();
    assert_eq!(s.p.state().name(), "homing");
    s.inp.set(DI::UpperLimit, false);
    s.run_to("idle", 1000);
    assert!(s.has_alarm(Alarm::UpperLimitHit), "{:?}", s.p.alarms());
    assert_eq!(s.inp.servo.position_pulses, 0);
    s.step_cmds(vec![Command::Reset]);
    s.run(10);
    alarm_free_and_feeds(&mut s);
}

/// The upper limit's protection of upward motion is kept in a reference run that began on
/// the switch: a drive whose counter climbs on the switch (a reference run going the wrong
/// way) is stopped and the program faults.
#[test]
fn a_reference_run_that_climbs_on_the_upper_limit_switch_is_stopped() {
    let mut s = St::new(|_| {});
    s.home_never_done = true;
    s.inp.set(DI::UpperLimit, true);
    s.run(50);
    assert_eq!(s.p.state().name(), "homing");
    // The drive moves up, 10 pulses per ms, with the switch made.
    let mut stopped = false;
    for _ in 0..20 {
        s.inp.servo.position_pulses += 10;
        s.step();
        if matches!(s.out.servo.kind, ServoCommandKind::Stop) {
            stopped = true;
            break;
        }
    }
    assert!(
        stopped,
        "a climbing reference run on the switch was not stopped"
    );
    assert!(
        s.inp.servo.position_pulses <= 70,
        "{}",
        s.inp.servo.position_pulses
    );
    s.step();
    assert_eq!(s.p.state().name(), "fault");
}

/// A drive alarm while the feed settles (its hold done, the baffle verified closed): the
/// fault takes the feed with `closing: false`. Before, since the baffle was already closed it
/// never commanded a close, so the "close confirmed" that records a fault's feed never came:
/// the feed, fully dispensed, stayed unrecorded while the station waited in `fault`, and a
/// stop then recorded it as interrupted, measured from the trough much later. Now a fault's
/// feed is recorded as soon as the baffle is confirmed closed, with or without a close of
/// its own.
#[test]
fn a_drive_alarm_while_settling_records_the_feed_at_once() {
    let mut s = St::new(|_| {}).with_scale(0.0);
    s.run_to("idle", 100);
    s.arrive(300);
    s.run_to("closing", 3000);
    s.inp.scale = Some(ScaleInput {
        grams: 300.0,
        stable: false,
    });
    s.run_to("settling", 3000);
    s.inp.servo.alarm_code = 21;
    s.run(10);
    assert_eq!(s.p.state().name(), "fault");
    assert_eq!(s.results.len(), 1, "the settling feed was not recorded");
    s.run(10_000);
    s.inp.scale = Some(ScaleInput {
        grams: 40.0,
        stable: true,
    }); // eaten meanwhile
    s.step_cmds(vec![Command::Shutdown]);
    s.run(100);
    assert_eq!(s.results.len(), 1);
    let r = &s.results[0];
    assert_eq!(r.outcome, FeedOutcome::Aborted);
    // Not settled: charged its estimate, not measured.
    assert_eq!(r.measured_g, None);
}

/// Mode learning follows a slow hopper (a partial bridge: half the flow) by bounded steps.
/// Before, once the learned factor made the ram's hold longer than the maximum open time
/// allows, every visit was refused (`RationNotFeasible`), and a refused visit teaches
/// nothing, so after the bridge was cleared the factor could never come back: the ram was
/// never fed again, across restarts too (the factor is saved). Now such a ration, which only
/// the learned factor makes infeasible, is fed with the longest hold the open time allows
/// (`RationCapped`: under-fed, measured, and learned from), and the factor follows the
/// hopper back.
#[test]
fn a_learned_slow_hopper_is_fed_short_not_locked_out() {
    let mut s = St::new(|c| {
        c.feed.mode = DosingMode::Learning;
        c.roster.iter_mut().find(|a| a.tag == 477).unwrap().ration_g = 2000.0;
    })
    .with_scale(0.0);
    s.run_to("idle", 100);
    let visit = |s: &mut St, truth: f64| -> bool {
        let planned0 = count(s, |e| matches!(e, EventKind::FeedPlanned { .. }));
        s.arrive(477);
        if count(s, |e| matches!(e, EventKind::FeedPlanned { .. })) == planned0 {
            s.leave();
            return false;
        }
        learning_feed_rest(s, truth);
        true
    };
    let mut fed_slow = 0;
    for _ in 0..40 {
        if visit(&mut s, 0.5 * 598.0) {
            fed_slow += 1;
        }
    }
    let factor = s.p.learned().rate_factor.get("C@30.0mm").copied();
    let capped = count(&s, |e| matches!(e, EventKind::RationCapped { .. }));
    assert_eq!(fed_slow, 40, "factor {factor:?}");
    assert!(
        capped > 0,
        "the slow hopper never made the ration infeasible"
    );
    assert!(
        factor.is_some_and(|f| f < 0.6),
        "the capped feeds taught nothing: {factor:?}"
    );
    // Every capped feed fits the maximum open time and is short of the ration.
    for e in &s.events {
        if let EventKind::RationCapped {
            target_g,
            predicted_g,
            hold_ms,
            ..
        } = e
        {
            assert!(*predicted_g < *target_g && *hold_ms < 5000.0, "{e:?}");
        }
    }
    // The bridge is cleared: the hopper flows as the profile says again.
    let mut fed_after = 0;
    for _ in 0..20 {
        if visit(&mut s, 598.0) {
            fed_after += 1;
        }
    }
    let refused = count(&s, |e| matches!(e, EventKind::RationNotFeasible { .. }));
    let back = s.p.learned().rate_factor.get("C@30.0mm").copied();
    assert_eq!(fed_after, 20, "{refused} visits refused, factor {back:?}");
    assert_eq!(refused, 0);
    assert!(
        back.zip(factor).is_some_and(|(b, f)| b > 1.5 * f),
        "the factor did not follow the hopper back: {factor:?} -> {back:?}"
    );
    // Back to full feeds: the last visit was not capped.
    assert!(!matches!(
        s.events.iter().rev().find(|e| matches!(
            e,
            EventKind::RationCapped { .. } | EventKind::FeedPlanned { .. }
        )),
        Some(EventKind::RationCapped { .. })
    ));
}

/// The rest of a learning feed once it is planned: the cell reads what a hopper flowing at
/// `truth_g_per_s` gave for the planned feed, and the feed runs to its result.
fn learning_feed_rest(s: &mut St, truth_g_per_s: f64) {
    let n0 = s.results.len();
    s.run_to("settling", 8000);
    let f = s.p.current_feed().unwrap().clone();
    let planned =
        s.p.curve(&f.intent.profile)
            .unwrap()
            .rate_g_per_s(f.intent.baffle_mm)
            * f.rate_factor;
    let m = f.intent.predicted_g * truth_g_per_s / planned;
    s.inp.scale = Some(ScaleInput {
        grams: f.scale_before_g.unwrap() + m,
        stable: true,
    });
    s.run_to("idle", 5000);
    s.leave();
    assert_eq!(s.results.len(), n0 + 1);
}

/// A gravimetric feed the load cell closes, at a flow 20 % below the table; with `blip`, the
/// cell's link drops for one scan in the middle of the hold. Its estimate when it closes.
fn cell_closed_estimate(blip: bool) -> f64 {
    let mut s = gravimetric_holding();
    let planned = s.planned[0];
    let t0 = s.t;
    while s.p.state().name() == "holding" {
        assert!(s.t - t0 < 3.0 * planned, "never closed");
        s.inp.scale = Some(ScaleInput {
            grams: 0.48 * (s.t - t0),
            stable: false,
        });
        s.inp.links.scale = !(blip && (s.t - t0 - 0.5 * planned).abs() < 0.5);
        s.step();
    }
    assert!(!s.p.current_feed().unwrap().planned_close);
    s.p.current_feed().unwrap().estimated_g
}

/// The cell's link lost for one scan (well inside comm_loss_ms) in the middle of a feed the
/// cell then closes as usual: the feed is no fallback feed, and its estimate is the one the
/// same feed gets without the dropout. Before, the first scan without a reading set the
/// feed's fallback ratio for good: its estimate so far was scaled by it and the rest
/// integrated at it, 20 % under the same feed's without the dropout.
#[test]
fn a_one_scan_cell_dropout_in_a_feed_the_cell_closes_leaves_its_estimate_alone() {
    let (plain, blipped) = (cell_closed_estimate(false), cell_closed_estimate(true));
    assert!(
        (blipped - plain).abs() < 0.01 * plain,
        "estimate {blipped:.1} g with a one-scan dropout, {plain:.1} g without"
    );
}

/// A stop during the start-up reference run waits for it; cut short there (the daemon's
/// shutdown time-out), the baffle is where the run had driven it, not confirmed closed.
/// Before, `left_open` said nothing (the baffle was never read with the drive referenced)
/// and the run ended with success. A stop in a run that then ends is no alarm.
#[test]
fn a_stop_cut_short_in_the_reference_run_is_not_a_closed_baffle() {
    let mut s = St::new(|c| c.servo.homing_timeout_ms = 10_000.0);
    s.home_never_done = true;
    s.run(10);
    s.step_cmds(vec![Command::Shutdown]);
    s.run(500);
    assert_eq!(s.p.state().name(), "homing");
    let why =
        s.p.left_open()
            .expect("a reference run cut short counted as closed");
    assert!(why.contains("reference run"), "{why}");
    let mut s = St::new(|_| {});
    s.run(10);
    s.step_cmds(vec![Command::Shutdown]);
    s.run(50);
    assert_eq!(s.p.state().name(), "off");
    assert_eq!(s.p.left_open(), None);
    // A reference run that timed out (HomingFailed) leaves the position unknown too, and
    // the stop that follows says so.
    let mut s = St::new(|c| c.servo.homing_timeout_ms = 300.0);
    s.home_never_done = true;
    s.run(1000);
    assert!(s.has_alarm(Alarm::HomingFailed), "{:?}", s.p.alarms());
    s.step_cmds(vec![Command::Shutdown]);
    s.run(500);
    assert_eq!(s.p.state().name(), "off");
    let why =
        s.p.left_open()
            .expect("a failed reference run counted as closed");
    assert!(why.contains("reference run failed"), "{why}");
}

/// A feed in its hold when the I/O side ends for good (every link down, and the daemon's
/// `Command::IoEnded`, reported once as an event): the stop records the feed as interrupted and goes off at once, the
/// drive disabled and the feeding lamp off. Without the command the stop keeps waiting for a
/// close that no link can confirm (a link that may come back), as before; on a dead plant
/// thread or bus task the daemon's shutdown time-out then ended the scan with the feed
/// unrecorded and the drive enabled in its last outputs.
#[test]
fn a_stop_after_the_io_side_ended_records_the_feed_as_interrupted_at_once() {
    for io_ended in [false, true] {
        let mut s = St::new(|_| {});
        s.run_to("idle", 100);
        s.arrive(300);
        s.run_to("holding", 3000);
        s.run(20);
        // Nothing reaches the drive any more, and nothing new is read of it.
        s.inp.links = Default::default();
        s.drive_dead = true;
        s.run(300);
        assert_eq!(s.p.state().name(), "fault");
        assert!(s.has_alarm(Alarm::ServoLinkLost), "{:?}", s.p.alarms());
        assert!(s.results.is_empty(), "{:?}", s.results);
        let mut cmds = vec![Command::Shutdown];
        let ended = || Command::IoEnded {
            reason: "the field bus task ended".into(),
        };
        if io_ended {
            // Given twice (a daemon that saw the end twice): reported once.
            cmds.splice(0..0, [ended(), ended()]);
        }
        s.step_cmds(cmds);
        s.run(2000);
        // The program reports the end with the daemon's reason, so the ledger records it.
        let reported: Vec<&EventKind> = s
            .events
            .iter()
            .filter(|k| matches!(k, EventKind::IoEnded { .. }))
            .collect();
        if io_ended {
            assert_eq!(
                reported,
                [&EventKind::IoEnded {
                    reason: "the field bus task ended".into()
                }]
            );
            assert!(s.p.is_off(), "{}", s.p.state().name());
            assert!(
                !s.out.get(DQ::ServoEnable) && !s.out.get(DQ::FeedingLamp),
                "{:?}",
                s.out
            );
            assert_eq!(s.results.len(), 1, "{:?}", s.results);
            assert_eq!(s.results[0].outcome, FeedOutcome::Interrupted);
        } else {
            assert!(reported.is_empty(), "{reported:?}");
            assert!(!s.p.is_off(), "stopped without the close confirmed");
            assert!(s.results.is_empty(), "{:?}", s.results);
        }
    }
}

/// The daemon's `Command::StopNow` at its shutdown time-out, with a feed whose close no
/// link confirms (the drive lost in the hold, links that may come back): the feed is
/// recorded as interrupted with its estimate and the program is off in that scan, drive
/// disabled; the baffle counts as left open, for the reason the fault gave. Before session
/// 52 the daemon stopped the scan with the feed unrecorded. In a reference run cut short,
/// the reason stays the reference run's; before the first scan's end nothing is recorded.
#[test]
fn stop_now_records_the_open_feed_and_keeps_why_the_baffle_is_not_closed() {
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    s.arrive(300);
    s.run_to("holding", 3000);
    s.run(20);
    s.inp.links.servo = false;
    s.drive_dead = true;
    s.run(300);
    assert_eq!(s.p.state().name(), "fault");
    s.step_cmds(vec![Command::Shutdown]);
    s.run(2000);
    assert!(!s.p.is_off() && s.results.is_empty(), "{:?}", s.results);
    s.step_cmds(vec![Command::StopNow]);
    assert!(s.p.is_off(), "{}", s.p.state().name());
    assert!(!s.out.get(DQ::ServoEnable) && !s.out.get(DQ::FeedingLamp));
    assert_eq!(s.results.len(), 1, "{:?}", s.results);
    assert_eq!(s.results[0].outcome, FeedOutcome::Interrupted);
    assert!(s.results[0].estimated_g > 0.0, "{:?}", s.results);
    let why =
        s.p.left_open()
            .expect("a baffle last read open counted as closed");
    assert!(why.contains("mm"), "{why}");
    // Once off, another StopNow changes nothing.
    s.step_cmds(vec![Command::StopNow]);
    assert_eq!(s.results.len(), 1);

    // Stopped in its reference run: its position unknown, as before.
    let mut s = St::new(|_| {});
    s.home_never_done = true;
    s.run(200);
    assert_eq!(s.p.state().name(), "homing");
    s.step_cmds(vec![Command::StopNow]);
    assert!(s.p.is_off());
    let why =
        s.p.left_open()
            .expect("a reference run cut short counted as closed");
    assert!(why.contains("reference run"), "{why}");
    assert!(s.results.is_empty());
}

/// A previous run left a feed open (`Program::set_left_open_before`): a run that never reads
/// the baffle closed (the drive never answers) has not confirmed it closed; one whose
/// reference run closed it has.
#[test]
fn a_feed_left_open_before_needs_the_baffle_read_closed() {
    for drive in [false, true] {
        let mut s = St::new(|_| {});
        s.p.set_left_open_before(Some("a previous run left 1 feed(s) open".into()));
        if !drive {
            s.inp.links.servo = false;
            s.drive_dead = true;
        }
        s.run(3000);
        s.step_cmds(vec![Command::Shutdown]);
        s.run(500);
        assert!(s.p.is_off(), "{}", s.p.state().name());
        match (drive, s.p.left_open()) {
            (true, None) => {}
            (false, Some(why)) => assert!(why.contains("never read the baffle closed"), "{why}"),
            (_, other) => panic!("drive {drive}: {other:?}"),
        }
    }
}

/// What the daemon keeps as the baffle marker (`Program::baffle_unconfirmed`): from the scan
/// that commands a move (before the drive has answered) until the baffle is read closed and
/// at rest, naming what moved it; a previous run's marker until this run reads it closed.
#[test]
fn the_baffle_is_unconfirmed_from_the_move_s_command_until_it_is_read_closed() {
    // The reference run at the start.
    let mut s = St::new(|_| {});
    s.step();
    assert_eq!(s.p.state().name(), "homing");
    assert_eq!(s.p.baffle_unconfirmed(), Some("a reference run"));
    s.run_to("idle", 100);
    s.step();
    assert_eq!(s.p.baffle_unconfirmed(), None);

    // A jog in maintenance: unconfirmed in the scan of the command, while up, and after
    // the jog stops with the baffle up; confirmed once jogged back down onto the switch.
    let mut s = St::new(|_| {});
    s.slow = true;
    s.run_to("idle", 100);
    s.run(5);
    s.inp.set(DI::AutoMode, false);
    s.run(10);
    assert_eq!(s.p.state().name(), "manual");
    assert_eq!(s.p.baffle_unconfirmed(), None);
    s.inp.set(DI::JogUp, true);
    // The scan that commands the jog says so already (the drive moves after it).
    s.step();
    assert_eq!(s.p.baffle_unconfirmed(), Some("a jog in maintenance"));
    s.run(500);
    s.inp.set(DI::JogUp, false);
    s.run(20);
    assert!(s.inp.servo.position_pulses > 100);
    assert_eq!(s.p.baffle_unconfirmed(), Some("a jog in maintenance"));
    s.inp.set(DI::JogDown, true);
    s.run(1000);
    s.inp.set(DI::JogDown, false);
    s.run(20);
    assert_eq!(s.inp.servo.position_pulses, 0);
    assert_eq!(s.p.baffle_unconfirmed(), None);

    // A feed: from its opening move's scan until its close is read.
    let mut s = St::new(|_| {});
    s.slow = true;
    s.run_to("idle", 100);
    s.arrive(300);
    s.run_to("opening", 3000);
    assert_eq!(s.p.baffle_unconfirmed(), Some("a feed"));
    s.run_to("closing", 30_000);
    assert_eq!(s.p.baffle_unconfirmed(), Some("a feed"));
    s.run_to("idle", 30_000);
    assert_eq!(s.p.baffle_unconfirmed(), None);

    // A previous run's marker: until this run reads the baffle closed.
    let mut s = St::new(|_| {});
    s.inp.links.servo = false;
    s.drive_dead = true;
    s.inp.servo.servo_on = false;
    s.p.set_left_open_before(Some("a previous run ended with it lifted".into()));
    s.run(50);
    assert_eq!(s.p.baffle_unconfirmed(), Some("a previous run"));
    s.inp.links.servo = true;
    s.drive_dead = false;
    s.run_to("idle", 3000);
    s.step();
    assert_eq!(s.p.baffle_unconfirmed(), None);
}

/// A reference run cut short by a lost link, the drive back unreferenced (restarted: its
/// counter and its flag gone): the baffle was never read closed after the run began, so a
/// stop does not take it for closed (review, session 53: the run ended with exit 0, no
/// word of the baffle). Before, only a program still in `homing` at the stop, or a failed
/// reference run, counted.
#[test]
fn a_reference_run_cut_short_by_a_lost_link_leaves_the_baffle_unconfirmed() {
    let mut s = St::new(|_| {});
    s.home_never_done = true;
    s.run(100);
    assert_eq!(s.p.state().name(), "homing");
    s.inp.links.servo = false;
    s.inp.links.dio = false;
    s.run(500);
    assert_eq!(s.p.state().name(), "fault");
    // Back, restarted: not referenced, at rest, its counter 0 wherever the baffle stands
    // (the scripted drive reads the home switch made at 0; unreferenced, that is no close).
    s.inp.links.servo = true;
    s.inp.links.dio = true;
    s.drive_dead = false;
    s.inp.servo.homed = false;
    s.inp.servo.moving = false;
    s.inp.servo.in_position = true;
    s.run(200);
    s.step_cmds(vec![Command::Shutdown]);
    s.run(500);
    assert!(s.p.is_off(), "{}", s.p.state().name());
    let why =
        s.p.left_open()
            .expect("a reference run cut short counted as a closed baffle");
    assert!(why.starts_with("a reference run moved it"), "{why}");
    assert_eq!(s.p.baffle_unconfirmed(), Some("a reference run"));
}

/// A device never reached in this run is said to be so in its alarm (a wrong address, a
/// cable never plugged), as the load cell's was already; one that went silent is not.
#[test]
fn a_device_never_reached_since_the_start_is_said_so() {
    let mut s = St::new(|_| {});
    s.inp.links.reader = false;
    s.inp.links.servo = false;
    s.inp.links.dio = false;
    s.drive_dead = true;
    s.run(5000);
    let mut got = raised_alarms(&s);
    got.sort_by_key(|(a, _)| format!("{a:?}"));
    assert_eq!(
        got,
        [
            (
                Alarm::DioLost,
                "digital I/O module not answering since the start".to_string()
            ),
            (
                Alarm::ReaderLost,
                "RFID reader not answering since the start".to_string()
            ),
            (
                Alarm::ServoLinkLost,
                "servo drive not answering since the start".to_string()
            ),
        ]
    );
    let mut s = St::new(|_| {});
    s.run_to("idle", 3000);
    s.inp.links.reader = false;
    s.run(1000);
    assert_eq!(
        raised_alarms(&s),
        [(Alarm::ReaderLost, "RFID reader not answering".to_string())]
    );
}

/// Latched alarms that wait for a reset are announced as clearable once the cause that
/// would refuse it is gone: the e-stop released, the drive's link back. Once per such
/// change, not every scan, and not for a fault a reset could clear all along.
#[test]
fn a_reset_that_would_now_be_accepted_is_announced_once() {
    let ready = |s: &St| -> Vec<Vec<Alarm>> {
        s.events
            .iter()
            .filter_map(|e| match e {
                EventKind::ResetReady { alarms } => Some(alarms.clone()),
                _ => None,
            })
            .collect()
    };
    let mut s = St::new(|_| {});
    s.run_to("idle", 3000);
    s.inp.set(DI::EstopOk, false);
    s.run(200);
    assert_eq!(s.p.state().name(), "estop");
    assert!(ready(&s).is_empty(), "said while the e-stop is pressed");
    // Pressed with the baffle closed: no word of a flow.
    assert!(s.events.iter().any(|e| matches!(e,
        EventKind::AlarmRaised { alarm: Alarm::EstopPressed, detail }
            if detail == "emergency stop pressed")));
    assert!(
        !s.p.reset_ready(),
        "the panel's status says a reset is refused"
    );
    s.inp.set(DI::EstopOk, true);
    s.run(200);
    assert_eq!(ready(&s), vec![vec![Alarm::EstopPressed]]);
    assert_eq!(s.p.state().name(), "estop", "announced, not acted on");
    assert!(
        s.p.reset_ready(),
        "the panel's status holds it until the reset"
    );
    s.step_cmds(vec![Command::Reset]);
    s.run_to("idle", 5000);
    assert!(!s.p.reset_ready(), "no latched alarm left");

    // The drive's link lost in idle: a latched fault, refused while the link is down.
    s.inp.links.servo = false;
    s.drive_dead = true;
    s.run(1000);
    assert!(s.has_alarm(Alarm::ServoLinkLost), "{:?}", s.p.alarms());
    assert_eq!(ready(&s).len(), 1);
    s.inp.links.servo = true;
    s.drive_dead = false;
    s.run(500);
    let said = ready(&s);
    assert_eq!(said.len(), 2, "{said:?}");
    assert!(said[1].contains(&Alarm::ServoLinkLost), "{said:?}");
    s.step_cmds(vec![Command::Reset]);
    s.run_to("idle", 5000);
    assert_eq!(ready(&s).len(), 2, "nothing more to say after the reset");
}

/// One gravimetric feed of the ram (700 g): the cell reads 0.6 g/ms through the hold and
/// closes it, and it settles at its target plus `extra_g` (a stone landing in the trough).
fn ram_feed_the_cell_closes(s: &mut St, extra_g: f64) {
    let n0 = s.results.len();
    s.arrive(477);
    s.run_to("holding", 3000);
    let base = s.inp.scale.unwrap().grams;
    let t0 = s.t;
    while s.p.state().name() == "holding" {
        assert!(s.t - t0 < 5000.0, "never closed");
        s.inp.scale = Some(ScaleInput {
            grams: base + 0.6 * (s.t - t0),
            stable: false,
        });
        s.step();
    }
    assert!(!s.p.current_feed().unwrap().limit_closed);
    s.run_to("settling", 3000);
    s.inp.scale = Some(ScaleInput {
        grams: base + 700.0 + extra_g,
        stable: true,
    });
    s.run_to("idle", 5000);
    s.leave();
    assert_eq!(s.results.len(), n0 + 1);
    assert_eq!(s.results[n0].outcome, FeedOutcome::Completed);
}

/// A gravimetric feed whose measured mass the preact's outlier screen rejects (a stone in
/// the trough: 75 g over a 700 g ration, far outside its band) teaches its key no delivered
/// flow either: the program has itself judged the measurement disturbed. Before, its flow
/// (11 % above the first feed's) went into the key's window all the same, and with one
/// undisturbed feed before it the median, the mean of the two, moved 5.4 % up (1.186 to
/// 1.249 here): the next feed the plan closes (an animal that leaves) came out about that
/// much short.
#[test]
fn a_gravimetric_feed_the_screen_rejects_teaches_no_delivered_flow() {
    let mut s = St::new(|c| c.feed.mode = DosingMode::Gravimetric).with_scale(0.0);
    s.slow = true;
    s.run_to("idle", 100);
    ram_feed_the_cell_closes(&mut s, 0.0);
    let key = "C@30.0mm";
    let before = s.p.learned().delivered_flow(key).unwrap();
    let rejected = count(&s, |e| matches!(e, EventKind::LearnRejected { .. }));
    ram_feed_the_cell_closes(&mut s, 75.0);
    assert_eq!(
        count(&s, |e| matches!(e, EventKind::LearnRejected { .. })),
        rejected + 1,
        "the stone's feed was not rejected by the screen"
    );
    let after = s.p.learned().delivered_flow(key).unwrap();
    assert!(
        (after - before).abs() < 1e-9,
        "delivered flow {before:.4} -> {after:.4} from a rejected feed"
    );
}

/// Runs until `n` feeds have their result (at most `max_ms`), and returns the last.
fn result_after(s: &mut St, n: usize, max_ms: u32) -> plc::ledger::FeedResult {
    for _ in 0..max_ms {
        if s.results.len() >= n {
            break;
        }
        s.step();
    }
    assert_eq!(s.results.len(), n, "in {}", s.p.state().name());
    s.results[n - 1].clone()
}

/// Every result says what kind of number its estimate is (a user read `est 3259.5 g` of a
/// feed cut short by a lost link as if it were known). A feed read throughout is
/// `positions`, with no unread time; one whose servo link was lost in the hold and came
/// back is `upper_bound`, with the outage as its unread time: the link's 400 ms, to a scan
/// (1 ms: the integration counts each scan that did not read the position for the time since
/// the one before). The estimate went on at the opening last read meanwhile (the drive got
/// no close), and stopped once the close was read.
#[test]
fn a_feed_over_a_lost_servo_link_is_an_upper_bound_with_its_unread_time() {
    use plc::ledger::EstimateBasis;
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    s.arrive(300);
    let done = result_after(&mut s, 1, 5000);
    assert_eq!(done.outcome, FeedOutcome::Completed);
    assert_eq!(done.basis, Some(EstimateBasis::Positions));
    assert_eq!(done.unread_ms, Some(0.0));
    s.leave();
    s.run(100);

    s.arrive(477);
    s.run_to("holding", 3000);
    let hold_start = s.p.current_feed().unwrap().hold_started_ms.unwrap();
    s.run(100);
    s.servo_link(false);
    s.run(400);
    s.servo_link(true);
    let r = result_after(&mut s, 2, 5000);
    assert!(s.has_alarm(Alarm::ServoLinkLost), "{:?}", s.p.alarms());
    assert_eq!(r.outcome, FeedOutcome::Interrupted);
    assert_eq!(r.basis, Some(EstimateBasis::UpperBound), "{r:?}");
    let unread = r.unread_ms.unwrap();
    assert!((unread - 400.0).abs() <= 1.0, "unread {unread} ms");
    // Open from the hold's start until the close was read, a scan or two after the link
    // came back: at the ram's 30 mm the whole time (this drive moves at once), give or take
    // two 1 ms scans (the opening's and the close's, each integrated at the scan's position).
    let rate = s.p.curve("Ram").unwrap().rate_g_per_s(30.0);
    let open_s = (s.t - hold_start) / 1000.0;
    assert!(
        (r.estimated_g - rate * open_s).abs() <= rate * 0.002,
        "estimate {:.1} g, {rate:.0} g/s over {open_s:.3} s",
        r.estimated_g
    );
    let ended = s.events.iter().rev().find_map(|e| match e {
        EventKind::FeedEnded { basis, .. } => Some(*basis),
        _ => None,
    });
    assert_eq!(ended, Some(Some(EstimateBasis::UpperBound)));
    let c = s.p.counters();
    assert_eq!(c.feeds_uncertain, 1);
    assert!((c.uncertain_estimated_g - r.estimated_g).abs() < 1e-9);
}

/// The bus reports a link lost only after its loss window, the image holding the drive's
/// last feedback meanwhile (session 56 left that window out of a feed's unread time). Here
/// the data was read 40 ms before the first failure and held 260 ms more before the link
/// read down for 400 ms: the position went unread for 700 ms, to a scan. A failure the next
/// request made good (data held 120 ms, then fresh) loses no reading: that feed is read
/// throughout, `positions`.
#[test]
fn a_feed_s_unread_time_reaches_back_over_the_bus_s_loss_window() {
    use plc::ledger::EstimateBasis;
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    s.arrive(300);
    s.run_to("holding", 3000);
    s.servo_held(40);
    s.run(120);
    s.servo_link(true);
    let done = result_after(&mut s, 1, 5000);
    assert_eq!(done.outcome, FeedOutcome::Completed);
    assert_eq!(done.basis, Some(EstimateBasis::Positions), "{done:?}");
    assert_eq!(done.unread_ms, Some(0.0));
    s.leave();
    s.run(100);

    s.arrive(477);
    s.run_to("holding", 3000);
    s.run(100);
    s.servo_held(40);
    s.run(260);
    s.servo_link(false);
    s.run(400);
    s.servo_link(true);
    let r = result_after(&mut s, 2, 5000);
    assert_eq!(r.outcome, FeedOutcome::Interrupted);
    assert_eq!(r.basis, Some(EstimateBasis::UpperBound), "{r:?}");
    let unread = r.unread_ms.unwrap();
    assert!((unread - 700.0).abs() <= 1.0, "unread {unread} ms");
}

/// A servo link down in the hold for longer than the open-time limit: the outage is the
/// link's alarm (with the baffle open), and the watchdog, which cannot see the baffle
/// meanwhile, raises nothing when the link comes back and the fault closes it. Before
/// (review s57), MaxOpenTime ("check for a jam") came on the scan the link came back.
#[test]
fn a_lost_servo_link_longer_than_the_open_limit_is_no_open_time_alarm() {
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    s.arrive(477);
    s.run_to("holding", 3000);
    s.run(100);
    s.servo_link(false);
    s.run(6000);
    assert!(s.has_alarm(Alarm::ServoLinkLost), "{:?}", s.p.alarms());
    s.servo_link(true);
    s.run(1000);
    assert!(!s.has_alarm(Alarm::MaxOpenTime), "{:?}", s.p.alarms());
    assert_eq!(s.results.len(), 1, "{:?}", s.p.state().name());
    assert!(
        s.open_since.is_none(),
        "the baffle stays open after the link came back"
    );
}

/// An emergency stop in the hold: the drive is disabled, the brake holds the baffle open,
/// and the position is still read over the live link; the reset closes the baffle and runs
/// the reference run of a drive that kept its reference. Read throughout: `positions`, no
/// unread time, though the feed is aborted and recorded seconds later.
#[test]
fn an_estop_in_the_hold_read_throughout_is_estimated_from_positions() {
    use plc::ledger::EstimateBasis;
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    s.arrive(300);
    s.run_to("holding", 3000);
    s.run(100);
    estop_then_reset(&mut s, 2000);
    // The alarm says the baffle stands open and the hopper flows (review s57).
    let said = s.events.iter().find_map(|e| match e {
        EventKind::AlarmRaised {
            alarm: Alarm::EstopPressed,
            detail,
        } => Some(detail.clone()),
        _ => None,
    });
    assert_eq!(
        said.as_deref(),
        Some(
            "emergency stop pressed with the baffle open 28.0 mm: the hopper flows until the \
             reset closes it"
        )
    );
    let r = s.results[0].clone();
    assert_eq!(r.outcome, FeedOutcome::Aborted);
    assert_eq!(r.basis, Some(EstimateBasis::Positions), "{r:?}");
    assert_eq!(r.unread_ms, Some(0.0));
    assert_eq!(s.p.counters().feeds_uncertain, 0);
    // Open through the 2 s stop and the 100 ms before its release and the reset.
    let rate = s.p.curve("Lamb").unwrap().rate_g_per_s(28.0);
    assert!(r.estimated_g > rate * 2.1, "{r:?}");
}

/// A drive that loses its reference in the hold (it restarted: its `homed` flag gone, its
/// counter no height of the baffle) faults with `ReferenceLost` and moves nothing; the
/// reset's reference run closes the baffle. The position is not read from the loss until
/// the run finds the switch: the estimate goes on at the opening last read, an upper bound.
/// Before, it took no flow at all from the loss on (the integration wanted `homed`), so the
/// 1.5 s the baffle stood open before the reset were missing from the record.
#[test]
fn a_drive_that_loses_its_reference_in_the_hold_is_an_upper_bound() {
    use plc::ledger::EstimateBasis;
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    s.arrive(300);
    s.run_to("holding", 3000);
    let hold_start = s.p.current_feed().unwrap().hold_started_ms.unwrap();
    s.run(100);
    s.inp.servo.homed = false;
    s.run(1500);
    assert!(s.has_alarm(Alarm::ReferenceLost), "{:?}", s.p.alarms());
    assert_eq!(s.p.state().name(), "fault");
    s.step_cmds(vec![Command::Reset]);
    let r = result_after(&mut s, 1, 5000);
    assert_eq!(r.outcome, FeedOutcome::Interrupted);
    assert_eq!(r.basis, Some(EstimateBasis::UpperBound), "{r:?}");
    let unread = r.unread_ms.unwrap();
    let open_s = (s.t - hold_start) / 1000.0;
    assert!(
        (1500.0..=open_s * 1000.0).contains(&unread),
        "unread {unread} ms of {open_s} s"
    );
    // Open at 28 mm from the hold's start until the reference run's close was read, give
    // or take two 1 ms scans as above; the old code stopped 100 ms into the hold (60 g).
    let rate = s.p.curve("Lamb").unwrap().rate_g_per_s(28.0);
    assert!(
        (r.estimated_g - rate * open_s).abs() <= rate * 0.002,
        "estimate {:.1} g, {rate:.0} g/s over {open_s:.3} s",
        r.estimated_g
    );
}

/// A stop that cannot wait any longer (`Command::StopNow`, the daemon's shutdown time-out)
/// with the servo link lost in the hold records the feed with its baffle taken to stand
/// open: the estimate runs to the record and leaves out what flows after it, so it is no
/// upper bound (`left_open`).
#[test]
fn a_feed_recorded_with_its_baffle_unread_and_open_is_left_open() {
    use plc::ledger::EstimateBasis;
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    s.arrive(300);
    s.run_to("holding", 3000);
    s.run(50);
    s.servo_link(false);
    s.run(300);
    s.step_cmds(vec![Command::StopNow]);
    let r = result_after(&mut s, 1, 10);
    assert_eq!(r.outcome, FeedOutcome::Interrupted);
    assert_eq!(r.basis, Some(EstimateBasis::LeftOpen), "{r:?}");
    assert!((r.unread_ms.unwrap() - 301.0).abs() <= 1.0, "{r:?}");
    assert_eq!(s.p.counters().feeds_uncertain, 1);
}
