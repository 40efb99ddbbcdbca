//! How a fault closes the baffle: as soon as the drive can move (a drive alarm that clears),
//! with a close really commanded when the state says so, a reference run stopped when it
//! times out, and a shutdown that waits for the fault's close. Found by a review of the
//! safety paths (session 42); each test failed on the code before its fix.
use plc::config::ProgramConfig;
use plc::events::Alarm;
use plc::image::{
    DigitalInput as DI, DigitalOutput as DQ, InputImage, OutputImage, ServoCommandKind,
};
use plc::ledger::{LedgerAck, LedgerRequest};
use plc::program::{Command, Program, ScanIo, State, Tick};
use plc::rations::FixedRation;
use rates::RateTable;

const CFG: &str = r#"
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

[[animal]]
tag = 300
name = "lamb-300"
profile = "Lamb"
ration_g = 300.0
"#;

/// The program against a scripted drive (as in `program_edges.rs`), which either does each
/// command at once (ideal) or moves at the commanded speed (`slow`).
struct St {
    p: Program,
    inp: InputImage,
    out: OutputImage,
    t: f64,
    pending_acks: Vec<LedgerAck>,
    results: Vec<plc::ledger::FeedResult>,
    last_seq: u32,
    /// Moves run at their commanded speed instead of finishing at once.
    slow: bool,
    /// A reference run never finds the home switch: the drive keeps searching.
    home_never_done: bool,
    target: Option<i32>,
    speed_p_per_ms: f64,
    pos: f64,
}

impl St {
    fn new(edit: impl FnOnce(&mut ProgramConfig)) -> St {
        let mut cfg: ProgramConfig = toml::from_str(CFG).unwrap();
        edit(&mut cfg);
        let p = Program::new(cfg, &RateTable::paper(), Box::new(FixedRation), 1).unwrap();
        let mut inp = InputImage::default();
        inp.links.dio = true;
        inp.links.servo = true;
        inp.links.reader = true;
        inp.set(DI::EstopOk, true);
        inp.set(DI::AutoMode, true);
        inp.set(DI::BinHasFeed, true);
        inp.servo.servo_on = true;
        St {
            p,
            inp,
            out: OutputImage::default(),
            t: 0.0,
            pending_acks: vec![],
            results: vec![],
            last_seq: 0,
            slow: false,
            home_never_done: false,
            target: None,
            speed_p_per_ms: 0.0,
            pos: 0.0,
        }
    }
    fn step_cmds(&mut self, commands: Vec<Command>) {
        self.t += 1.0;
        let mut io = ScanIo {
            acks: std::mem::take(&mut self.pending_acks),
            commands,
            ..Default::default()
        };
        self.p.scan(
            Tick {
                mono_ms: self.t,
                wall_ms: 1_700_000_000_000 + self.t as i64,
            },
            &self.inp,
            &mut self.out,
            &mut io,
        );
        for r in io.requests {
            match r {
                LedgerRequest::Intent(i) => self
                    .pending_acks
                    .push(LedgerAck::IntentDurable { feed_id: i.feed_id }),
                LedgerRequest::Result(r) => self.results.push(r),
                _ => {}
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
    fn drive(&mut self) {
        let enable = self.out.get(DQ::ServoEnable);
        let s = &mut self.inp.servo;
        s.servo_on = enable;
        let c = self.out.servo;
        if c.seq != self.last_seq && s.servo_on {
            self.last_seq = c.seq;
            s.acked_seq = c.seq;
            match c.kind {
                ServoCommandKind::MoveAbs {
                    target_pulses,
                    speed_pps,
                    ..
                } if s.alarm_code == 0 => {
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
                _ => {}
            }
        }
        if !s.servo_on || s.alarm_code != 0 {
            self.target = None;
            s.moving = false;
        }
        if let Some(tg) = self.target {
            let d = f64::from(tg) - self.pos;
            let stepd = d.clamp(-self.speed_p_per_ms, self.speed_p_per_ms);
            self.pos += stepd;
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
    }
    fn frame(&mut self, tag: u64) {
        self.inp.tag.seq += 1;
        self.inp.tag.id = tag;
        self.inp.tag.words = plc::tag::seed_words(tag);
        self.inp.tag.check_ok = true;
    }
    fn arrive(&mut self, tag: u64) {
        self.inp.set(DI::AnimalAtEntrance, true);
        self.step();
        for _ in 0..2 {
            self.frame(tag);
            self.run(50);
        }
    }
    fn has_alarm(&self, a: Alarm) -> bool {
        self.p.alarms().contains(&a)
    }
    fn closing_flag(&self) -> Option<bool> {
        match self.p.state() {
            State::Fault { closing, .. } => Some(*closing),
            _ => None,
        }
    }
}

/// A drive alarm read during a hold (one bad poll, or a drive alarm that clears by itself)
/// is a fault taken with "cannot move"; once the drive is free of alarms the fault closes
/// the baffle at once, long before the maximum open time (before the fix nothing closed
/// it: the watchdog tripped but does nothing in `fault`, and the baffle stayed open over
/// live feed until a reset).
#[test]
fn a_drive_alarm_that_clears_lets_the_fault_close_the_baffle() {
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    s.arrive(300);
    s.run_to("holding", 3000);
    s.run(20);
    s.inp.servo.alarm_code = 21;
    s.step();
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
    assert_eq!(s.p.state().name(), "fault", "a reset is still needed");
}

/// A drive that stays in alarm is not commanded (it cannot move); the fault keeps waiting.
#[test]
fn a_drive_in_alarm_gets_no_close_until_it_clears() {
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    s.arrive(300);
    s.run_to("holding", 3000);
    s.run(20);
    s.inp.servo.alarm_code = 21;
    s.step();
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
    let mut s = St::new(|_| {});
    s.run_to("idle", 100);
    s.arrive(300);
    s.run_to("holding", 3000);
    s.run(20);
    s.inp.servo.alarm_code = 21;
    s.run(10);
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

/// A shutdown while a fault's closing move is under way and no feed is attached waits for
/// the close (`off` is "baffle closed, drive disabled"; before the fix it stopped at once
/// with the baffle open). Here: maintenance, jogged up 10 mm, the I/O module drops, the
/// fault starts the close, the daemon stops (SIGTERM).
#[test]
fn a_shutdown_during_a_faults_close_without_a_feed_waits_for_the_close() {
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
    let open = s.inp.servo.position_pulses;
    assert!(open > 800, "jogged to {open}");
    s.inp.links.dio = false;
    s.run(210);
    assert_eq!(s.p.state().name(), "fault");
    assert_eq!(s.closing_flag(), Some(true));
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
