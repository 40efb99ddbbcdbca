//! The repeat window, per tag and across a restart (review s53, finding 4): each tag fed,
//! in this run or the previous one (`Program::set_fed_before`, from the ledger), is held for
//! what is left of `acquisition.repeat_window_ms` from its own latest feed, on the program's
//! monotonic clock, through an ideal drive that finishes every move at once.
use plc::events::EventKind;
use plc::image::{DigitalInput as DI, InputImage, OutputImage};
use plc::ledger::{LastFed, LedgerAck, LedgerRequest};
use plc::program::{Program, ScanIo, Tick};
use plc::rations::FixedRation;
use rates::RateTable;

mod common;
use common::CFG;

/// The wall clock at the program's monotonic 0, ms since the epoch.
const WALL0: i64 = 1_700_000_000_000;
/// The scan period, ms.
const DT: f64 = 1.0;
const LAMB: u64 = 300;
const RAM: u64 = 477;

struct Station {
    p: Program,
    inp: InputImage,
    out: OutputImage,
    t: f64,
    last_seq: u32,
    events: Vec<EventKind>,
    acks: Vec<LedgerAck>,
}

impl Station {
    /// A station with a window of `window_ms`, told that the previous run fed `before`.
    fn new(window_ms: f64, before: Option<LastFed>) -> Station {
        let mut cfg: plc::config::ProgramConfig = toml::from_str(CFG).unwrap();
        cfg.acquisition.repeat_window_ms = window_ms;
        let mut p = Program::new(cfg, &RateTable::paper(), Box::new(FixedRation), 1).unwrap();
        p.set_fed_before(before.into_iter().collect());
        let inp = common::healthy_inputs();
        let mut s = Station {
            p,
            inp,
            out: OutputImage::default(),
            t: 0.0,
            last_seq: 0,
            events: vec![],
            acks: vec![],
        };
        s.run_until(500.0);
        assert_eq!(s.p.state().name(), "idle");
        s
    }

    fn step(&mut self) {
        self.t += DT;
        let mut io = ScanIo {
            acks: std::mem::take(&mut self.acks),
            ..Default::default()
        };
        self.p.scan(
            Tick {
                mono_ms: self.t,
                wall_ms: WALL0 + self.t as i64,
            },
            &self.inp,
            &mut self.out,
            &mut io,
        );
        for r in io.requests {
            if let LedgerRequest::Intent(i) = r {
                self.acks
                    .push(LedgerAck::IntentDurable { feed_id: i.feed_id });
            }
        }
        self.events.extend(io.events.into_iter().map(|e| e.kind));
        // An ideal drive: every command done by the next scan.
        common::ideal_drive(&mut self.inp, &self.out, &mut self.last_seq);
    }

    fn run_until(&mut self, t_ms: f64) {
        while self.t < t_ms {
            self.step();
        }
    }

    /// An animal comes to the entrance at `t_ms`, is read twice (the debounce) and, after
    /// 2 s, leaves: what the program decided of it.
    fn visit(&mut self, tag: u64, t_ms: f64) -> Decided {
        self.run_until(t_ms);
        let from = self.events.len();
        self.inp.set(DI::AnimalAtEntrance, true);
        self.step();
        for _ in 0..2 {
            self.inp.tag.seq += 1;
            self.inp.tag.id = tag;
            self.inp.tag.words = plc::tag::seed_words(tag);
            self.inp.tag.check_ok = true;
            self.run_until(self.t + 50.0);
        }
        self.run_until(t_ms + 2000.0);
        self.inp.set(DI::AnimalAtEntrance, false);
        self.run_until(self.t + 100.0);
        let seen = &self.events[from..];
        let fed = seen
            .iter()
            .any(|e| matches!(e, EventKind::FeedPlanned { tag: t, .. } if *t == tag));
        let ignored = seen
            .iter()
            .any(|e| matches!(e, EventKind::TagRepeatIgnored { tag: t } if *t == tag));
        match (fed, ignored) {
            (true, false) => Decided::Fed,
            (false, true) => Decided::Ignored,
            _ => panic!("tag {tag} at {t_ms} ms: neither fed nor ignored, or both: {seen:?}"),
        }
    }
}

#[derive(Debug, PartialEq)]
enum Decided {
    Fed,
    Ignored,
}

/// The last feed of a previous run, ended `ago_ms` before the program's first scan (at
/// monotonic 1 ms; negative: after it, on a wall clock stepped back since).
fn fed_before(tag: u64, ago_ms: i64) -> Option<LastFed> {
    Some(LastFed {
        tag,
        closed_wall_ms: WALL0 + 1 - ago_ms,
    })
}

/// The review's case: the lamb fed 27 s before the restart, a 60 s window. It is ignored
/// for the 33 s left of the window (the window ends at 33.0 s of this run, a visit
/// decides about 50 ms after it begins) and fed after. Before, it was fed at once.
#[test]
fn a_tag_fed_before_the_restart_is_ignored_for_the_rest_of_its_window() {
    let mut s = Station::new(60_000.0, fed_before(LAMB, 27_000));
    assert_eq!(s.visit(LAMB, 1_000.0), Decided::Ignored);
    assert_eq!(s.visit(LAMB, 32_800.0), Decided::Ignored);
    assert_eq!(s.visit(LAMB, 33_100.0), Decided::Fed);
}

/// A feed that ended "after" the start by the wall clock (the clock stepped back an hour
/// since it was recorded) holds its tag for one window from the start, not for the hour on
/// top of it.
#[test]
fn a_feed_dated_after_the_start_holds_its_tag_for_one_window_at_most() {
    let mut s = Station::new(60_000.0, fed_before(LAMB, -3_600_000));
    assert_eq!(s.visit(LAMB, 1_000.0), Decided::Ignored);
    assert_eq!(s.visit(LAMB, 59_900.0), Decided::Ignored);
    assert_eq!(s.visit(LAMB, 60_100.0), Decided::Fed);
}

/// What the window does not hold: a feed older than the window, another tag, a window of
/// 0.
#[test]
fn the_window_holds_only_the_tags_fed_and_only_within_it() {
    let mut s = Station::new(60_000.0, fed_before(LAMB, 60_001));
    assert_eq!(s.visit(LAMB, 1_000.0), Decided::Fed);

    let mut s = Station::new(0.0, fed_before(LAMB, 0));
    assert_eq!(s.visit(LAMB, 1_000.0), Decided::Fed);

    let mut s = Station::new(60_000.0, fed_before(LAMB, 10_000));
    assert_eq!(s.visit(RAM, 1_000.0), Decided::Fed);
    assert_eq!(s.visit(RAM, 4_000.0), Decided::Ignored);
}

/// Each tag has its own window (review s53: "the repeat window holds only the last tag").
/// Two animals that push each other off the station in turn: the lamb fed, the ram fed,
/// the lamb back 6 s after its feed. Before, the ram's feed ended the lamb's window and
/// the lamb was fed again at once; now it is ignored until its own window ends, in one
/// run and across a restart (a previous run's lamb and ram both held).
#[test]
fn each_tag_fed_keeps_its_own_window_when_another_is_fed_between() {
    let mut s = Station::new(60_000.0, None);
    assert_eq!(s.visit(LAMB, 1_000.0), Decided::Fed);
    assert_eq!(s.visit(RAM, 4_000.0), Decided::Fed);
    assert_eq!(s.visit(LAMB, 7_000.0), Decided::Ignored);
    assert_eq!(s.visit(RAM, 10_000.0), Decided::Ignored);
    // The lamb's feed ended after its tag was read (1.1 s in) and before its visit ended
    // (3.1 s): its window ends between 61.1 and 63.1 s.
    assert_eq!(s.visit(LAMB, 60_900.0), Decided::Ignored);
    assert_eq!(s.visit(LAMB, 65_000.0), Decided::Fed);

    let mut s = Station::new(60_000.0, fed_before(LAMB, 10_000));
    s.p.set_fed_before(vec![
        fed_before(LAMB, 10_000).unwrap(),
        fed_before(RAM, 30_000).unwrap(),
    ]);
    // Given before the next scan: carried at it.
    assert_eq!(s.visit(RAM, 1_000.0), Decided::Ignored);
    assert_eq!(s.visit(LAMB, 4_000.0), Decided::Ignored);
    assert_eq!(s.visit(RAM, 31_000.0), Decided::Fed);
    assert_eq!(s.visit(LAMB, 34_000.0), Decided::Ignored);
}
