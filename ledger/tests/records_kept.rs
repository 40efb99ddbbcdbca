//! What the ledger keeps when things go wrong: a retry of an intent or result whose commit
//! went through but whose answer was lost is done, not refused; a result with a mass that is
//! not finite is refused; a feed recovered after a crash counts on the day it was given.
//! From a review of the ledger (session 42); each test failed before its fix. A later review
//! added: a restart with a clock behind the ledger (unset, or stepped back) feeds nothing
//! until the clock passes the ledger's newest feed, and a negative measured mass is kept as
//! recorded but counts 0 g of intake in the store, the policy and the report alike; a feed
//! counts in the meal window that granted it, however late its record closes (session 43).

mod common;

use common::{at, config, intent, result};
use ledger::store::FeedFilter;
use ledger::{DailyAllowancePolicy, SqliteStore};
use plc::events::Event;
use plc::ledger::{
    FeedIntent, FeedResult, FeedStore, LedgerAck, LedgerRequest, LedgerWriter, Retry, StoreError,
};
use plc::rations::{MealDecision, RationPolicy};
use std::time::{Duration, Instant};

/// A feed interrupted by a crash on the 10th, the daemon restarted a day later: the meal was
/// given on the 10th and must not be counted against the 11th's allowance.
#[test]
fn recovered_feed_counts_on_the_day_it_was_given_not_the_restart_day() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config();
    cfg.path = dir.path().join("ledger.db");
    let given = at("2026-03-10T07:00");
    {
        let mut s = SqliteStore::open(&cfg.path).unwrap();
        s.record_intent(&intent(1, 236, 300.0, given)).unwrap();
        // crash: no result
    }
    let restart = at("2026-03-11T07:00");
    let st = ledger::startup::start(&cfg, restart, |i| i.predicted_g).unwrap();
    assert_eq!(st.recovered.len(), 1);
    let today = st.policy.status(236, restart).unwrap();
    let yesterday = st.policy.status(236, given + 60_000).unwrap();
    assert_eq!(
        (yesterday.fed_g, today.fed_g),
        (300.0, 0.0),
        "interrupted meal of the 10th counted on the restart day (fed_g 10th, 11th)"
    );
}

/// A meal counts where it was granted: the ewe (1000 g a day: evening 350 g, night 250 g)
/// is fed 300 g at 19:55 in the evening window; an e-stop holds the feed and its record
/// closes only after the reset, at 22:05, in the night window. From the store after a
/// restart the 300 g are the evening's and the night's 250 g are still to give. The old code counted the feed at its closing time: the night meal read
/// as used (300 g of 250 g) and the ewe was refused her night meal.
#[test]
fn a_feed_counts_in_the_window_that_granted_it_however_late_it_closes() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config();
    cfg.path = dir.path().join("ledger.db");
    {
        let mut s = SqliteStore::open(&cfg.path).unwrap();
        s.record_intent(&intent(1, 236, 300.0, at("2026-03-10T19:55")))
            .unwrap();
        s.record_result(&result(1, 300.0, Some(300.0), at("2026-03-10T22:05")))
            .unwrap();
    }
    let restart = at("2026-03-10T22:10");
    let mut st = ledger::startup::start(&cfg, restart, |i| i.predicted_g).unwrap();
    let night = st.policy.decide(236, 300.0, restart);
    assert!(
        matches!(night, MealDecision::Feed { grams, .. } if grams == 250.0),
        "the night meal after an evening feed that closed at 22:05: {night:?}"
    );
}

/// A restart whose clock is behind the ledger: not set after a reboot (1970), or stepped
/// back a day. The ledger holds the morning's 300 g and a 100 g feed the crash left open
/// (recovered at its estimate, its intent the newest feed). The old code loaded the policy
/// by the wrong clock, found nothing fed that day and fed the ewe 300 g at both clocks (to be
/// recorded on the wrong day). Now `decide` refuses naming both times, and once the clock is
/// right again the real morning is used up.
#[test]
fn a_restart_with_a_clock_behind_the_ledger_feeds_nothing_until_it_passes_it() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config();
    cfg.path = dir.path().join("ledger.db");
    {
        let mut s = SqliteStore::open(&cfg.path).unwrap();
        s.record_intent(&intent(1, 236, 300.0, at("2026-03-10T06:30")))
            .unwrap();
        s.record_result(&result(1, 300.0, Some(300.0), at("2026-03-10T06:31")))
            .unwrap();
        s.record_intent(&intent(2, 236, 100.0, at("2026-03-10T07:00")))
            .unwrap();
        // crash: feed 2 has no result
    }
    for (clock, shown) in [
        (at("1970-01-01T07:00"), "1969-12-31 23:00:00 UTC"),
        (at("2026-03-09T07:10"), "2026-03-08 23:10:00 UTC"),
    ] {
        let mut st = ledger::startup::start(&cfg, clock, |i| i.predicted_g).unwrap();
        // The program raises its alarm from this, without waiting for a visit.
        assert!(st.policy.wall_clock_problem(clock).is_some(), "{shown}");
        assert_eq!(st.policy.wall_clock_problem(at("2026-03-10T07:05")), None);
        let at_wrong_clock = st.policy.decide(236, 300.0, clock);
        let why = match &at_wrong_clock {
            MealDecision::Refuse { reason } => reason.clone(),
            MealDecision::Feed { grams, .. } => {
                panic!("restarted with the clock at {shown}: fed {grams} g")
            }
        };
        assert!(
            why.contains(&format!(
                "the wall clock ({shown}) is earlier than the ledger's newest feed (2026-03-09 23:00:00 UTC)"
            )),
            "{why}"
        );
        // The clock set right: 300 g + the interrupted 100 g use the 400 g morning window.
        match st.policy.decide(236, 300.0, at("2026-03-10T07:05")) {
            MealDecision::Refuse { reason } => {
                assert!(
                    reason.contains("meal 'morning' used: fed 400 g"),
                    "{reason}"
                )
            }
            d => panic!("clock right again: {d:?}"),
        }
        assert_eq!(
            st.policy.decide(236, 300.0, at("2026-03-10T17:00")),
            MealDecision::Feed {
                grams: 300.0,
                trimmed: None
            }
        );
    }
}

/// A negative measured mass: leftovers in the trough, the animal eats while the scale
/// settles, the scale says −100 g. The ledger keeps that reading, but the feed counts 0 g of
/// intake in memory, from the store after a restart and in the intake report alike. The old
/// code counted 0 g in memory but −100 g from the store (the restarted policy saw 200 g fed
/// of the morning's 400 g and offered 200 g, not 100 g) and in the intake report (200 g).
#[test]
fn a_negative_measured_mass_is_kept_as_read_but_counts_zero_everywhere() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config();
    let rules = cfg.rules().unwrap();
    let mut s = SqliteStore::open(&dir.path().join("ledger.db")).unwrap();
    s.seed_roster(&cfg.animals, 0).unwrap();
    s.record_intent(&intent(1, 236, 300.0, at("2026-03-10T06:30")))
        .unwrap();
    s.record_result(&result(1, 300.0, Some(300.0), at("2026-03-10T06:31")))
        .unwrap();
    s.record_intent(&intent(2, 236, 100.0, at("2026-03-10T06:40")))
        .unwrap();
    s.record_result(&result(2, 100.0, Some(-100.0), at("2026-03-10T06:41")))
        .unwrap();
    // What the program told the running policy: the measured masses.
    let mut live = DailyAllowancePolicy::new(rules.clone(), s.roster().unwrap(), vec![]);
    live.record_fed(236, 300.0, at("2026-03-10T06:31"));
    live.record_fed(236, -100.0, at("2026-03-10T06:41"));
    let now = at("2026-03-10T07:00");
    let mut restarted = DailyAllowancePolicy::load(&mut s, rules.clone(), now).unwrap();
    let rows = s.feeds(&FeedFilter::default()).unwrap();
    let day = rules.feeding_day(now);
    let report = ledger::report::intake(&rules, &s.roster().unwrap(), &rows, day, day, Some(236));
    let stored: Vec<f64> = s
        .intakes_since(0)
        .unwrap()
        .iter()
        .map(|(_, i)| i.grams)
        .collect();
    assert_eq!(rows[1].measured_g, Some(-100.0), "the reading is kept");
    assert_eq!(
        (
            live.status(236, now).unwrap().fed_g,
            restarted.status(236, now).unwrap().fed_g,
            stored,
            rows[1].counted_g(),
            report[0].fed_g,
        ),
        (300.0, 300.0, vec![300.0, 0.0], 0.0, 300.0),
        "(live fed, restarted fed, store intakes, counted, report fed)"
    );
    // The same meal, trimmed for the same reason.
    let (l, r) = (
        live.decide(236, 300.0, now),
        restarted.decide(236, 300.0, now),
    );
    assert_eq!(l, r);
    assert!(
        matches!(l, MealDecision::Feed { grams, .. } if grams == 100.0),
        "{l:?}"
    );
}

/// Non-finite masses in a result are bad input: a clear error, not a silent NULL (NaN) or
/// an infinite intake.
#[test]
fn non_finite_masses_and_times_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = SqliteStore::open(&dir.path().join("ledger.db")).unwrap();
    let t = at("2026-03-10T07:00");
    s.record_intent(&intent(1, 236, 300.0, t)).unwrap();
    s.record_intent(&intent(2, 236, 300.0, t + 60_000)).unwrap();
    let nan = s.record_result(&result(1, f64::NAN, Some(f64::NAN), t + 1000));
    let inf = s.record_result(&result(2, 300.0, Some(f64::INFINITY), t + 61_000));
    let rows = s.feeds(&FeedFilter::default()).unwrap();
    assert!(
        nan.is_err() && inf.is_err(),
        "accepted: NaN -> {nan:?} stored as estimated {:?} measured {:?} (counted {}), \
         inf -> {inf:?} counted {}",
        rows[0].estimated_g,
        rows[0].measured_g,
        rows[0].counted_g(),
        rows[1].counted_g()
    );
    let e = nan.unwrap_err().0;
    assert!(
        e.contains("= NaN is not finite") && e.contains("result of feed 1"),
        "{e}"
    );
    // An intent's numbers too, named (a NaN used to fail only on a raw NOT NULL constraint).
    let mut bad = intent(3, 236, 300.0, t + 120_000);
    bad.hold_ms = f64::NAN;
    let e = s.record_intent(&bad).unwrap_err();
    assert!(
        e.0.contains("hold_ms = NaN") && e.0.contains("feed 3"),
        "{}",
        e.0
    );
    bad.hold_ms = 400.0;
    bad.target_g = -1.0;
    let e = s.record_intent(&bad).unwrap_err();
    assert!(e.0.contains("target_g = -1"), "{}", e.0);
    assert_eq!(s.max_feed_id().unwrap(), 2, "nothing stored");
}

/// A store whose first write of each kind commits but whose answer is lost (reported as an
/// error), as a commit whose reply fails after the data reached the disk.
#[derive(Debug)]
struct LostAnswer {
    inner: SqliteStore,
    lose_next: bool,
}

impl LostAnswer {
    fn once<T>(&mut self, r: Result<T, StoreError>) -> Result<T, StoreError> {
        let r = r?;
        if std::mem::take(&mut self.lose_next) {
            return Err(StoreError("I/O error: answer lost after commit".into()));
        }
        Ok(r)
    }
}

impl FeedStore for LostAnswer {
    fn record_intent(&mut self, i: &FeedIntent) -> Result<(), StoreError> {
        let r = self.inner.record_intent(i);
        self.once(r)
    }
    fn record_result(&mut self, r: &FeedResult) -> Result<(), StoreError> {
        let x = self.inner.record_result(r);
        self.once(x)
    }
    fn record_event(&mut self, e: &Event) -> Result<(), StoreError> {
        self.inner.record_event(e)
    }
    fn open_feeds(&mut self) -> Result<Vec<FeedIntent>, StoreError> {
        self.inner.open_feeds()
    }
    fn max_feed_id(&mut self) -> Result<u64, StoreError> {
        self.inner.max_feed_id()
    }
}

fn acks_until_quiet(port: &plc::ledger::LedgerPort, quiet: Duration) -> Vec<LedgerAck> {
    let mut out = Vec::new();
    let mut last = Instant::now();
    while last.elapsed() < quiet {
        let a = port.poll();
        if !a.is_empty() {
            last = Instant::now();
            out.extend(a);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    out
}

/// The writer retries an intent whose commit succeeded but whose answer was lost: the retry
/// of the same intent must be recognised as already durable, not refused as a duplicate.
#[test]
fn retry_of_an_intent_whose_commit_answer_was_lost_acks_durable() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("ledger.db");
    let store = LostAnswer {
        inner: SqliteStore::open(&p).unwrap(),
        lose_next: true,
    };
    let retry = Retry {
        running: Duration::from_millis(400),
        after_close: Duration::from_millis(400),
    };
    let (mut port, writer) = LedgerWriter::spawn_with(Box::new(store), 4, retry);
    let t = at("2026-03-10T07:00");
    port.submit(LedgerRequest::Intent(intent(1, 236, 300.0, t)));
    let acks = acks_until_quiet(&port, Duration::from_millis(1500));
    drop(port);
    writer.join();
    assert!(
        acks.contains(&LedgerAck::IntentDurable { feed_id: 1 }),
        "intent 1 is in the ledger but the writer never acked it durable: {acks:#?}"
    );
}

/// Same for a result: the committed result must not end as a `Failed` ack (LedgerFailed).
#[test]
fn retry_of_a_result_whose_commit_answer_was_lost_acks_durable() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("ledger.db");
    let t = at("2026-03-10T07:00");
    let mut inner = SqliteStore::open(&p).unwrap();
    inner.record_intent(&intent(1, 236, 300.0, t)).unwrap();
    let store = LostAnswer {
        inner,
        lose_next: true,
    };
    let retry = Retry {
        running: Duration::from_millis(400),
        after_close: Duration::from_millis(400),
    };
    let (mut port, writer) = LedgerWriter::spawn_with(Box::new(store), 4, retry);
    port.submit(LedgerRequest::Result(result(
        1,
        298.0,
        Some(301.0),
        t + 1500,
    )));
    let acks = acks_until_quiet(&port, Duration::from_millis(1500));
    drop(port);
    writer.join();
    assert!(
        acks.contains(&LedgerAck::ResultDurable { feed_id: 1 }),
        "result 1 is in the ledger but the writer never acked it durable: {acks:#?}"
    );
}
