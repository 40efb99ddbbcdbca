//! Mode `learning`: what a feed's measured mass teaches, through the program (an ideal drive
//! that finishes every move at once, a trough load cell scripted feed by feed): a profile's
//! first feeds screened against the plan, and a feed whose animal left before the reading.
use plc::config::{DosingMode, ProgramConfig};
use plc::events::EventKind;
use plc::image::{DigitalInput as DI, InputImage, OutputImage, ScaleInput};
use plc::ledger::{LedgerAck, LedgerRequest};
use plc::program::{Program, ScanIo, Tick};
use plc::rations::FixedRation;
use rates::RateTable;

mod common;
use common::CFG;

const KEY: &str = "C@30.0mm";
const TAG: u64 = 477;

struct Station {
    p: Program,
    inp: InputImage,
    out: OutputImage,
    t: f64,
    last_seq: u32,
    events: Vec<EventKind>,
    /// The predicted mass of each feed planned, g.
    predicted: Vec<f64>,
    /// Each feed's measured mass as its result gives it to the ledger.
    measured: Vec<Option<f64>>,
    /// Each feed's hold as its result gives it, ms.
    holds: Vec<f64>,
    /// Planned holds, ms.
    planned_ms: Vec<f64>,
    /// While the gate is open, the trough's reading rises at this rate, g/s (0: the cell
    /// reads what the test sets).
    flow_g_per_s: f64,
    acks: Vec<LedgerAck>,
}

impl Station {
    fn new() -> Station {
        Station::in_mode(DosingMode::Learning)
    }

    fn in_mode(mode: DosingMode) -> Station {
        let mut cfg: ProgramConfig = toml::from_str(CFG).unwrap();
        cfg.feed.mode = mode;
        let p = Program::new(cfg, &RateTable::paper(), Box::new(FixedRation), 1).unwrap();
        let mut inp = common::healthy_inputs();
        inp.links.scale = true;
        inp.scale = Some(ScaleInput {
            grams: 100.0,
            stable: true,
        });
        inp.servo.servo_on = true;
        Station {
            p,
            inp,
            out: OutputImage::default(),
            t: 0.0,
            last_seq: 0,
            events: vec![],
            predicted: vec![],
            measured: vec![],
            holds: vec![],
            planned_ms: vec![],
            flow_g_per_s: 0.0,
            acks: vec![],
        }
    }

    fn step(&mut self) {
        self.t += 1.0;
        let mut io = ScanIo {
            acks: std::mem::take(&mut self.acks),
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
                LedgerRequest::Intent(i) => {
                    self.predicted.push(i.predicted_g);
                    self.planned_ms.push(i.hold_ms);
                    self.acks
                        .push(LedgerAck::IntentDurable { feed_id: i.feed_id });
                }
                LedgerRequest::Result(r) => {
                    self.measured.push(r.measured_g);
                    self.holds.push(r.actual_hold_ms);
                }
                LedgerRequest::Event(_) => {}
            }
        }
        self.events.extend(io.events.into_iter().map(|e| e.kind));
        // An ideal drive: every command done by the next scan.
        common::ideal_drive(&mut self.inp, &self.out, &mut self.last_seq);
        let closed = self.inp.servo.position_pulses == 0;
        if !closed
            && self.flow_g_per_s > 0.0
            && let Some(c) = self.inp.scale.as_mut()
        {
            c.grams += self.flow_g_per_s * 1e-3;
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

    /// One feed of the ram whose settled mass is `ratio` times the plan's prediction.
    fn feed(&mut self, ratio: f64) {
        self.feed_and(ratio, false);
    }

    /// One feed as [`Station::feed`]; with `leaves`, the ram leaves as the cell starts to
    /// settle and eats the trough as it goes (the reading falls to the tare).
    fn feed_and(&mut self, ratio: f64, leaves: bool) {
        self.feed_with(ratio, leaves, |_| {});
    }

    /// One feed as [`Station::feed_and`], `at_hold` called once as the hold starts.
    fn feed_with(&mut self, ratio: f64, leaves: bool, at_hold: impl FnOnce(&mut Station)) {
        self.run_to("idle", 100);
        let before = self.inp.scale.map_or(0.0, |s| s.grams);
        self.inp.set(DI::AnimalAtEntrance, true);
        self.step();
        for _ in 0..2 {
            self.inp.tag.seq += 1;
            self.inp.tag.id = TAG;
            self.inp.tag.words = plc::tag::seed_words(TAG);
            self.inp.tag.check_ok = true;
            for _ in 0..50 {
                self.step();
            }
        }
        self.run_to("holding", 5000);
        at_hold(self);
        self.run_to("settling", 5000);
        let predicted = *self.predicted.last().expect("a feed was planned");
        self.inp.scale = Some(ScaleInput {
            grams: before + ratio * predicted,
            stable: true,
        });
        if leaves {
            self.inp.set(DI::AnimalAtEntrance, false);
            self.step();
            self.inp.scale = Some(ScaleInput {
                grams: before + 0.5,
                stable: true,
            });
        }
        self.run_to("idle", 5000);
        self.inp.set(DI::AnimalAtEntrance, false);
        for _ in 0..10 {
            self.step();
        }
    }

    fn left_events(&self) -> usize {
        self.events
            .iter()
            .filter(|e| matches!(e, EventKind::AnimalLeft { .. }))
            .count()
    }

    fn rejections(&self) -> usize {
        self.events
            .iter()
            .filter(|e| matches!(e, EventKind::LearnRejected { .. }))
            .count()
    }
}

/// A profile whose hopper flows 11 % under the table (the bench's ram: class C at 30 mm) is
/// within three prior SDs (5 % each) of the plan: its first feed teaches the class factor,
/// a bounded step of 3 %, and the next feed is planned on it. Before, the first feeds were
/// screened against the plan with `outlier_pct` (10 %) alone: three were rejected, and only
/// the fourth (re-seeding the screen) began the learning.
#[test]
fn a_first_feed_eleven_percent_under_the_plan_teaches_the_class_factor() {
    let mut s = Station::new();
    s.feed(0.887);
    assert_eq!(s.rejections(), 0, "events {:?}", s.events);
    let f = s.p.learned().rate_factor.get(KEY).copied();
    let bounded = 1.0 / 1.03;
    assert!(
        f.is_some_and(|f| (f - bounded).abs() < 1e-3),
        "rate factor {f:?} after a first feed at 0.887 of the plan"
    );
    // What it reports is the factor; mode `learning` learns no preact, so the event names
    // none (it showed the model's seed as if learned: review s57).
    let learned: Vec<_> = s
        .events
        .iter()
        .filter_map(|e| match e {
            EventKind::Learned { preact_g, .. } => Some(*preact_g),
            _ => None,
        })
        .collect();
    assert_eq!(learned, [None], "events {:?}", s.events);
    assert!(s.p.learned().preact_g.is_empty());
    // The feed's end says the mass the cell measured, the one its result gives the ledger
    // (the log and the panel showed the estimate alone: review s57).
    let ended: Vec<Option<f64>> = s
        .events
        .iter()
        .filter_map(|e| match e {
            EventKind::FeedEnded { measured_g, .. } => Some(*measured_g),
            _ => None,
        })
        .collect();
    assert_eq!(ended, s.measured, "events {:?}", s.events);
    assert!(ended[0].is_some());
    let c = s.p.counters();
    assert_eq!(c.feeds_measured, 1);
    assert_eq!(Some(c.measured_g), ended[0]);
    // The next feed holds longer by the step.
    s.feed(0.887 * 1.03);
    assert_eq!(s.rejections(), 0);
    assert!(s.predicted.len() == 2);
    // The key's own observations are now the reference, with the usual band: a feed 15 %
    // under them is an outlier.
    s.feed(0.85 * 0.887 * 1.03 * 1.03);
    assert_eq!(s.rejections(), 1, "events {:?}", s.events);
}

/// The wider band of the first feeds is still a screen: a first feed at 65 % of the plan (a
/// stone in the trough, a hopper that bridged) teaches nothing.
#[test]
fn a_first_feed_far_outside_the_prior_is_still_rejected() {
    let mut s = Station::new();
    s.feed(0.645);
    assert_eq!(s.rejections(), 1, "events {:?}", s.events);
    assert!(!s.p.learned().rate_factor.contains_key(KEY));
}

/// The ram leaves while the cell settles and eats the trough as it goes: the reading falls
/// to the tare. Before, the feed's measured mass was that reading, 0.5 g (the accuracy bench:
/// a 698 g feed begun late in the visit, after a refill's wait), the ledger kept it and the
/// hopper's count since the refill lost the feed; the screen rejected it only as an outlier.
/// Now the feed has no measured mass and teaches nothing, rejected or not.
#[test]
fn a_feed_whose_animal_left_before_the_reading_has_no_measured_mass() {
    let mut s = Station::new();
    s.feed(0.887);
    let factor = s.p.learned().rate_factor.get(KEY).copied();
    assert!(factor.is_some());
    s.feed_and(1.0, true);
    assert_eq!(s.measured.len(), 2, "{:?}", s.measured);
    assert!(s.measured[0].is_some());
    assert_eq!(s.measured[1], None, "{:?}", s.measured);
    assert_eq!(s.rejections(), 0, "events {:?}", s.events);
    assert_eq!(s.p.learned().rate_factor.get(KEY).copied(), factor);
    // The animal that stays to the reading is measured again.
    s.feed(0.887);
    assert!(s.measured[2].is_some_and(|m| m > 500.0), "{:?}", s.measured);
}

/// A first feed 13 % high (a stone in the trough) is taken within the first feeds' band and
/// moves the factor by one bounded step; the plan, not that feed, is what the next feeds are
/// screened against, so the good feeds after it teach and bring the factor back. Before
/// (the screen's reference the median of the key's one accepted observation), the next three
/// were rejected and each missed by 3 %.
#[test]
fn a_disturbed_first_feed_does_not_hold_back_the_good_ones_after_it() {
    let mut s = Station::new();
    s.feed(1.13);
    let f = s.p.learned().rate_factor[KEY];
    assert!((f - 1.03).abs() < 1e-3, "{f}");
    for _ in 0..3 {
        // The hopper flows at the table's rate: the plan's factor is what it is off by.
        let f = s.p.learned().rate_factor[KEY];
        s.feed(1.0 / f);
    }
    assert_eq!(s.rejections(), 0, "events {:?}", s.events);
    let f = s.p.learned().rate_factor[KEY];
    assert!((f - 1.0).abs() < 0.01, "factor {f} after three good feeds");
}

/// The entrance beam cleared for a few scans (a sheep shifting, wool across it) is no
/// animal leaving: the feed keeps its measurement. One clear for [`ANIMAL_LEFT_MS`] is, and
/// says so.
#[test]
fn a_flicker_of_the_entrance_beam_keeps_the_measurement() {
    let mut s = Station::new();
    s.feed_with(1.0, false, |s| {
        s.inp.set(DI::AnimalAtEntrance, false);
        for _ in 0..20 {
            s.step();
        }
        s.inp.set(DI::AnimalAtEntrance, true);
    });
    assert!(s.measured[0].is_some(), "{:?}", s.measured);
    assert_eq!(s.left_events(), 0);
    s.feed_and(1.0, true);
    assert_eq!(s.measured[1], None);
    assert_eq!(s.left_events(), 1, "events {:?}", s.events);
}

/// Gravimetric: the ram leaves 100 ms into the hold and eats the trough (the reading falls to
/// the tare and rises again). The cell no longer measures the feed, so the planned hold
/// closes it, as a timed feed. Before, the program went on closing on the cell: it re-filled
/// what the animal had eaten, for nobody, up to the hold limit (2 × the plan).
#[test]
fn a_gravimetric_feed_whose_animal_left_closes_on_its_planned_hold() {
    use plc::program::ANIMAL_LEFT_MS;
    let mut s = Station::in_mode(DosingMode::Gravimetric);
    s.flow_g_per_s = 598.0;
    s.feed(1.0);
    // Closed on the cell: before the plan, which allows for the stroke and the flight.
    let (closed_on_cell, plan) = (s.holds[0], s.planned_ms[0]);
    assert!(
        closed_on_cell < plan - 50.0,
        "hold {closed_on_cell} ms, plan {plan} ms"
    );
    assert!(s.measured[0].is_some());
    s.feed_with(1.0, false, |s| {
        for _ in 0..100 {
            s.step();
        }
        s.inp.set(DI::AnimalAtEntrance, false);
        if let Some(c) = s.inp.scale.as_mut() {
            c.grams = 100.0;
        }
    });
    assert_eq!(s.left_events(), 1, "events {:?}", s.events);
    let (hold, plan) = (s.holds[1], s.planned_ms[1]);
    assert!(plan > 100.0 + ANIMAL_LEFT_MS);
    assert!((hold - plan).abs() <= 2.0, "hold {hold} ms, plan {plan} ms");
    assert_eq!(s.measured[1], None);
}
