//! Dosing accuracy rules against the simulated plant, one plant effect at a time: stroke
//! exclusion, rate learning (convergence, bounded steps, outliers), in-flight mass and the
//! gravimetric preact, the load cell's noise, and a stuck load cell.

use feedstation::config::{self, Loaded};
use feedstation::sim::Lockstep;
use plant::{Animal, ScriptAction};
use plc::config::DosingMode;
use plc::events::{Alarm, EventKind};

/// The lamb alone (class A, 28 mm, 604 g/s expected, 300 g), visiting every few seconds, on a
/// plant whose only difference from the model is what `edit` switches on.
fn station(mode: DosingMode, edit: impl FnOnce(&mut Loaded)) -> Lockstep {
    let mut l = config::embedded_sim().unwrap();
    l.config.feed.mode = mode;
    // The plant flows exactly at the profile's rate (604 g/s at 28 mm) unless a test says.
    lamb_flows_at(&mut l, 1.0);
    let p = &mut l.config.plant;
    p.animals = vec![Animal {
        tag: 300,
        pellet_class: "A".into(),
        bad_check: false,
    }];
    p.first_arrival_s = Some(1.0);
    p.mean_interarrival_s = 0.5;
    p.dwell_s = 3.0;
    l.config.acquisition.repeat_window_ms = 0.0;
    edit(&mut l);
    Lockstep::new(&l).unwrap()
}

/// The plant's class A (the lamb's) flows at `k` times the lamb profile's 604 g/s at 28 mm
/// (the rate table gives 625.3 g/s there).
fn lamb_flows_at(l: &mut Loaded, k: f64) {
    l.config
        .plant
        .rate_scale
        .insert("A".into(), k * 604.0 / 625.3);
}

/// Runs until `n` feeds have ended; returns the plant's true mass of each.
fn feeds(s: &mut Lockstep, n: usize) -> Vec<f64> {
    let mut out = Vec::new();
    let mut seen = s.results.len();
    let t0 = s.t_ms;
    while out.len() < n {
        assert!(
            s.t_ms - t0 < 4000.0 * n as f64 + 10_000.0,
            "only {} feeds",
            out.len()
        );
        s.step();
        if s.results.len() > seen {
            seen = s.results.len();
            out.push(*s.plant.feeds_g().last().unwrap());
        }
    }
    out
}

fn err_pct(m: f64) -> f64 {
    (m - 300.0) / 300.0 * 100.0
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn timed_mode_excludes_the_stroke_exactly_when_the_plant_matches_the_model() {
    let mut s = station(DosingMode::Timed, |_| {});
    let m = feeds(&mut s, 3);
    // The only residual is the 1 ms scan quantisation of the hold (at most 0.6 g) and of the
    // in-position detection: within 0.5 %.
    for x in &m {
        assert!(err_pct(*x).abs() < 0.5, "{m:?}");
    }
}

#[test]
fn a_rate_error_biases_timed_mode_and_learning_removes_it() {
    let faster = |l: &mut Loaded| {
        lamb_flows_at(l, 1.05);
    };
    let mut t = station(DosingMode::Timed, faster);
    let timed = feeds(&mut t, 3);
    assert!((err_pct(mean(&timed)) - 5.0).abs() < 0.5, "{timed:?}");
    let mut l = station(DosingMode::Learning, faster);
    let learned = feeds(&mut l, 20);
    // Bounded steps of at most 3 % with gain 0.3: within 10 feeds the error is below 1 %,
    // and the last five average within 0.3 %.
    assert!(err_pct(learned[10]).abs() < 1.0, "{learned:?}");
    assert!(err_pct(mean(&learned[15..])).abs() < 0.3, "{learned:?}");
    let f = l.program.learned().rate_factor["A@28.0mm"];
    assert!((f - 1.05).abs() < 0.01, "learned factor {f}");
    // No step larger than the bound.
    let mut last = 1.0;
    for e in &l.events {
        if let EventKind::Learned { rate_factor, .. } = e.kind {
            assert!((rate_factor / last - 1.0).abs() <= 0.03 + 1e-12);
            last = rate_factor;
        }
    }
}

#[test]
fn backlash_shortens_the_opening_and_learning_compensates() {
    let lash = |l: &mut Loaded| l.config.plant.backlash_mm = 1.0;
    let mut t = station(DosingMode::Timed, lash);
    let timed = feeds(&mut t, 3);
    // The gate stops 1 mm short of 28 mm after the upward stroke: less flow in the hold.
    assert!(err_pct(mean(&timed)) < -1.0, "{timed:?}");
    let mut l = station(DosingMode::Learning, lash);
    let learned = feeds(&mut l, 20);
    assert!(err_pct(mean(&learned[15..])).abs() < 0.3, "{learned:?}");
}

#[test]
fn learning_rejects_outliers_and_stays_bounded() {
    let mut l = station(DosingMode::Learning, |_| {});
    feeds(&mut l, 6);
    let before = l.program.learned().rate_factor["A@28.0mm"];
    // A stone in the trough during each of the next feeds' settling: +25 %.
    for _ in 0..3 {
        l.run_until(10.0, |s| s.state() == "settling");
        l.plant.apply(ScriptAction::AddToTrough { grams: 75.0 });
        feeds(&mut l, 1);
    }
    let rejected = l
        .events
        .iter()
        .filter(|e| matches!(e.kind, EventKind::LearnRejected { .. }))
        .count();
    assert_eq!(rejected, 3);
    let after = l.program.learned().rate_factor["A@28.0mm"];
    assert!((after - before).abs() < 1e-12, "{before} -> {after}");
    let m = feeds(&mut l, 3);
    assert!(err_pct(mean(&m)).abs() < 0.5, "{m:?}");
}

#[test]
fn in_flight_mass_does_not_change_a_timed_feed_and_the_preact_absorbs_it() {
    let flight = |l: &mut Loaded| l.config.plant.in_flight_delay_s = 0.3;
    let mut t = station(DosingMode::Timed, flight);
    let timed = feeds(&mut t, 2);
    assert!(err_pct(mean(&timed)).abs() < 0.5, "{timed:?}");
    // Gravimetric: the scale sees the flow 0.3 s late, twice the preact's initial guess;
    // the adaptive preact converges.
    let mut g = station(DosingMode::Gravimetric, flight);
    let grav = feeds(&mut g, 15);
    assert!(
        err_pct(grav[0]) > 5.0,
        "first feed should overshoot: {grav:?}"
    );
    assert!(err_pct(mean(&grav[10..])).abs() < 0.2, "{grav:?}");
}

/// Gravimetric feeds of the lamb with a noisy lagging load cell (0.3 g noise, 0.1 g steps,
/// 80 ms), a 0.15 s fall and `flow_sd` feed-to-feed scatter: the mean absolute error % of the
/// feeds after the first ten, and those feeds.
fn gravimetric_after_ten(flow_sd: f64, n: usize, seed: u64) -> (f64, Vec<f64>) {
    let mut g = station(DosingMode::Gravimetric, |l| {
        let p = &mut l.config.plant;
        p.seed = seed;
        p.load_cell_noise_g = 0.3;
        p.load_cell_resolution_g = 0.1;
        p.load_cell_tau_s = 0.08;
        p.in_flight_delay_s = 0.15;
        p.flow_sd_rel = flow_sd;
    });
    let late = feeds(&mut g, n)[10..].to_vec();
    let mae = late.iter().map(|m| err_pct(*m).abs()).sum::<f64>() / late.len() as f64;
    (mae, late)
}

/// Gravimetric lamb feeds as [`gravimetric_after_ten`]'s (80 ms lag, 0.15 s fall, 0.1 g
/// steps) with a load cell converting at `hz`, without noise and without flow scatter: the
/// mean absolute error % of the feeds after the first ten, and those feeds.
fn slow_cell_after_ten(hz: f64, n: usize, seed: u64) -> (f64, Vec<f64>) {
    let mut g = station(DosingMode::Gravimetric, |l| {
        let p = &mut l.config.plant;
        p.seed = seed;
        p.load_cell_rate_hz = hz;
        p.load_cell_resolution_g = 0.1;
        p.load_cell_tau_s = 0.08;
        p.in_flight_delay_s = 0.15;
    });
    let late = feeds(&mut g, n)[10..].to_vec();
    let mae = late.iter().map(|m| err_pct(*m).abs()).sum::<f64>() / late.len() as f64;
    (mae, late)
}

/// A load cell converting at 80 Hz (a common weighing amplifier's rate) holds each reading
/// for 12.5 ms: at the lamb's 600 g/s the trough is up to 7.5 g ahead of it, by how much
/// depending on where the close falls between two conversions. The program takes only the
/// conversions as samples and reads its fits at the scan; before, it fitted every scan's held
/// reading, and the same feeds came out 0.15-0.26 % off (median of seeds 1-5: 0.19 %),
/// where a 1 kHz cell gives 0.056 % (the 1 ms scan: 0.54 g per scan of hold). Now
/// 0.064-0.104 % (median 0.078 %). The cell has no noise and the flow no scatter here, so
/// what is left is the timing alone; the bound, 0.12 %, lies between the old median and
/// the new one with room on both sides.
/// A median of five seeds: the seed moves the arrivals, and with them where the closes fall
/// between conversions.
#[test]
fn a_load_cell_converting_at_80_hz_closes_near_where_a_1_khz_one_does() {
    let mut maes: Vec<f64> = (1..=5)
        .map(|seed| slow_cell_after_ten(80.0, 25, seed).0)
        .collect();
    maes.sort_by(f64::total_cmp);
    eprintln!("80 Hz cell: mean abs error after ten feeds, seeds 1-5: {maes:.3?}");
    assert!(maes[2] < 0.12, "median {:.3} % of {maes:.3?}", maes[2]);
}

#[test]
fn gravimetric_mode_beats_flow_scatter_with_a_noisy_lagging_load_cell() {
    let (mae, late) = gravimetric_after_ten(0.003, 25, 7);
    // 0.3 % flow scatter would give 0.24 % mean absolute error on a timed feed; the closed
    // loop must do better.
    assert!(mae < 0.2, "mean abs error {mae} %: {late:?}");
}

#[test]
fn a_stuck_load_cell_stops_a_gravimetric_feed_with_an_alarm() {
    let mut g = station(DosingMode::Gravimetric, |_| {});
    feeds(&mut g, 2);
    g.plant.apply(ScriptAction::StickLoadCell);
    let hopper = g.plant.hopper_g();
    g.run_for(10.0);
    assert!(
        g.events.iter().any(|e| matches!(
            e.kind,
            EventKind::AlarmRaised {
                alarm: Alarm::StuckLoadCell,
                ..
            }
        )),
        "no alarm"
    );
    assert_eq!(g.state(), "fault");
    assert!(g.plant.gap_mm() < 0.5, "baffle left open");
    // It closed instead of emptying the hopper: less than one ration more went out.
    assert!(
        hopper - g.plant.hopper_g() < 450.0,
        "{} g out",
        hopper - g.plant.hopper_g()
    );
}

/// Runs `n` feeds; returns (true mass, hopper content before the feed) of each.
fn feeds_with_hopper(s: &mut Lockstep, n: usize) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    for _ in 0..n {
        let before = s.plant.hopper_g();
        let m = feeds(s, 1)[0];
        out.push((m, before));
    }
    out
}

/// The plant's rate falls 5 % over the last 4 kg (the sensor reports empty at 2 kg) and the
/// hopper holds 9 kg, so 60 feeds of 300 g span three refills.
fn falling_bin(l: &mut Loaded) {
    let p = &mut l.config.plant;
    p.hopper_fill_g = 9000.0;
    p.low_fill_g = 4000.0;
    p.low_fill_rate_drop = 0.05;
    p.bin_empty_below_g = 2000.0;
    p.refill_after_s = 5.0;
}

#[test]
fn learning_finds_the_fall_near_empty_and_keeps_the_full_bin_factor_across_refills() {
    let mut with = station(DosingMode::Learning, falling_bin);
    let got = feeds_with_hopper(&mut with, 60);
    let falls: Vec<&EventKind> = with
        .events
        .iter()
        .map(|e| &e.kind)
        .filter(|k| matches!(k, EventKind::FillFall { .. }))
        .collect();
    assert!(!falls.is_empty(), "no fall detected");
    let refills = with
        .events
        .iter()
        .filter(|e| matches!(e.kind, EventKind::RefillSeen { .. }))
        .count();
    assert!(refills >= 2, "{refills} refills");
    // Each refill carries the learned state for the crash-time save, its fill term restarted
    // (before, a crash after a refill restored the fill term of the bin that ran empty).
    for e in &with.events {
        if let EventKind::RefillSeen { dispensed_g, state } = &e.kind {
            let state = state.as_ref().expect("a refill carries the learned state");
            assert!(*dispensed_g > 1000.0, "{dispensed_g} g before the refill");
            assert_eq!(state.hopper.dispensed_g, 0.0);
            assert!(state.hopper.active.is_none());
        }
    }
    let mut off = station(DosingMode::Learning, |l| {
        falling_bin(l);
        l.config.feed.learning.fill_term = false;
    });
    let without = feeds_with_hopper(&mut off, 60);
    // The first feed after each refill (hopper content jumped up): with the fill term the
    // class factor is a full bin's, without it the factor learned on the fall overfeeds.
    let after_refill = |v: &[(f64, f64)]| -> Vec<f64> {
        v.windows(2)
            .filter(|w| w[1].1 > w[0].1 + 1000.0)
            .map(|w| err_pct(w[1].0))
            .collect()
    };
    let (a_with, a_without) = (after_refill(&got), after_refill(&without));
    assert!(!a_with.is_empty() && a_with.len() == a_without.len());
    eprintln!("after refill: {a_with:?} with, {a_without:?} without");
    for (w, wo) in a_with.iter().zip(&a_without) {
        assert!(
            *wo > 0.4 && w.abs() < 0.5 * wo,
            "after refill: {a_with:?} with, {a_without:?} without"
        );
    }
    // Feeds on the fall (hopper below 3.7 kg at the start: at least 0.4 % slower), skipping the
    // first cycle: the learned fall of the previous cycle predicts them, so they are better
    // than without the term.
    let on_fall = |v: &[(f64, f64)]| -> f64 {
        let first_refill = v.windows(2).position(|w| w[1].1 > w[0].1 + 1000.0).unwrap();
        let e: Vec<f64> = v[first_refill + 1..]
            .iter()
            .filter(|(_, h)| *h < 3700.0)
            .map(|(m, _)| err_pct(*m).abs())
            .collect();
        mean(&e)
    };
    let (f_with, f_without) = (on_fall(&got), on_fall(&without));
    eprintln!("on the fall: {f_with:.3} % with, {f_without:.3} % without");
    assert!(
        f_with < 0.6 * f_without,
        "mean |error| on the fall: {f_with:.3} % with the term, {f_without:.3} % without"
    );
}

#[test]
fn gravimetric_matched_filter_sees_this_feeds_flow_before_a_short_feed_closes() {
    // 2 % flow scatter: a 300 g feed closes with about 180 g still to come (in the air, in the
    // cell's lag, in the closing stroke), so a preact that ignored this feed's flow would
    // scatter by about 2 % x 180 g = 3.6 g (1.2 %, mean abs ~1 %). The slope of the last
    // ~100 ms alone brings that to 0.40 % (measured with the matched filter disabled, on one
    // draw); the matched filter, which uses the whole hold so far, to 0.27 %. The bound sits
    // between. One draw of 20 feeds is not a figure: over plant seeds 1-12 the matched filter
    // spans 0.14-0.38 % (median 0.27 %) with the plant's random streams of session 49 and
    // 0.20-0.41 % (median 0.27 %) with its separate streams (session 50), whose seed 7 (the
    // simulated default's, the old test's only draw) gives 0.41 %. So the median of five seeds.
    let mut maes: Vec<(f64, Vec<f64>)> = (1..=5)
        .map(|seed| gravimetric_after_ten(0.02, 30, seed))
        .collect();
    maes.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (mae, late) = &maes[2];
    eprintln!("matched filter: median of five seeds' mean abs error {mae:.3} % after ten feeds");
    assert!(*mae < 0.33, "median mean abs error {mae} %: {late:?}");
}

/// Gravimetric lamb feeds on a hopper 10 % slower than the profile's table, with `cell` set
/// up: twelve feeds for the station to learn the hopper, `stones` more with a stone (75 g)
/// landing in the trough as each settles, then one whose animal walks off just after the
/// hold began. Its true mass.
fn animal_leaves_after_twelve(cell: impl FnOnce(&mut plant::PlantConfig), stones: usize) -> f64 {
    animal_leaves_after_twelve_at(cell, stones, 0.0)
}

/// As [`animal_leaves_after_twelve`], the animal leaving once the trough holds `leave_at_g`
/// of the feed (the plant's animal eats the trough empty as it leaves).
fn animal_leaves_after_twelve_at(
    cell: impl FnOnce(&mut plant::PlantConfig),
    stones: usize,
    leave_at_g: f64,
) -> f64 {
    let mut g = station(DosingMode::Gravimetric, |l| {
        lamb_flows_at(l, 0.9);
        cell(&mut l.config.plant);
    });
    let learned = feeds(&mut g, 12);
    assert!(
        learned[2..].iter().all(|m| err_pct(*m).abs() < 1.0),
        "the closed loop itself: {learned:?}"
    );
    for _ in 0..stones {
        g.run_until(10.0, |s| s.state() == "settling");
        g.plant.apply(ScriptAction::AddToTrough { grams: 75.0 });
        feeds(&mut g, 1);
    }
    let count = |g: &feedstation::sim::Lockstep, f: fn(&EventKind) -> bool| {
        g.events.iter().filter(|e| f(&e.kind)).count()
    };
    let holds = |k: &EventKind| matches!(k, EventKind::FeedHoldStarted { .. });
    let left = |k: &EventKind| matches!(k, EventKind::AnimalLeft { .. });
    // The next animal may come back before the station sees the trough clear for 300 ms
    // (arrivals 0.5 s apart on average): that feed ends as any, and the next one is tried.
    let mut tries = 0;
    let m = loop {
        tries += 1;
        assert!(tries <= 6, "the animal never left mid-feed");
        let (before, gone) = (count(&g, holds), count(&g, left));
        let t0 = g.t_ms;
        while count(&g, holds) == before || g.plant.trough_g() < leave_at_g {
            assert!(g.t_ms - t0 < 30_000.0, "no feed began");
            g.step();
        }
        g.plant.apply(ScriptAction::LeaveNow);
        let m = feeds(&mut g, 1)[0];
        if count(&g, left) > gone {
            break m;
        }
    };
    eprintln!("left mid-feed: {m} g of 300");
    m
}

/// A gravimetric feed whose animal walks off just after the hold began closes on its plan:
/// the cell decides nothing once the trough is no longer the animal's. After twelve feeds
/// the station has measured the hopper's flow, and the planned close runs at it. Before
/// session 50, it closed on the table's flow and came out 10 % short (270 g of 300); in
/// session 50, on the load cell's slope, 294.0 g (the slope reads the flow 1 % low, and
/// its hold was the table's over that ratio, the strokes' share included). Now it is
/// planned on the flow the settled feeds delivered: 300.0 g. The bound, 0.5 %: a scan of
/// hold is 0.54 g (0.18 %) and the plant's flow does not scatter here.
#[test]
fn a_gravimetric_feed_whose_animal_left_closes_at_the_flow_the_cell_has_shown() {
    let m = animal_leaves_after_twelve(|_| {}, 0);
    assert!(err_pct(m).abs() < 0.5, "{m} g of 300");
}

/// The animal leaves in the middle of the hold, with 80 g of the feed in the trough, and
/// eats it as it goes. Before, the cell went on deciding until the entrance had been clear
/// for `ANIMAL_LEFT_MS` (300 ms), on a trough 80 g short of what the hold had put in, and
/// held the gate open to make that up: 363.1 g of 300 (in the accuracy bench at 80 Hz, one
/// 450 g feed came out 568 g so). Now the cell decides nothing while the entrance is clear
/// and the plan closes the feed at the flow the key has delivered: as the feed whose animal
/// left at once above, bound as above.
#[test]
fn an_animal_leaving_mid_hold_with_the_trough_does_not_hold_the_gate_open() {
    let m = animal_leaves_after_twelve_at(|_| {}, 0, 80.0);
    assert!(err_pct(m).abs() < 0.5, "{m} g of 300");
}

/// The same with a load cell that lags more than the configuration says (80 ms against the
/// configured 50 ms), with 0.3 g noise. The cell's slope over the hold then reads the flow
/// 5 % low (0.853 for a hopper at 0.9 of its table; its fit starts before the lag has
/// caught up), and session 50's planned close on that slope gave 303.8 g. Planned on the
/// flow the measured feeds delivered (their settled mass over the table's for their hold;
/// it learned 0.8997), which no lag biases: 300.5 g. Bound as above.
#[test]
fn a_planned_close_is_not_misled_by_a_cell_that_lags_more_than_configured() {
    let m = animal_leaves_after_twelve(
        |p| {
            p.load_cell_tau_s = 0.08;
            p.load_cell_noise_g = 0.3;
            p.load_cell_resolution_g = 0.1;
        },
        0,
    );
    assert!(err_pct(m).abs() < 0.5, "{m} g of 300");
}

/// Two feeds in a row disturbed by a stone in the trough (+75 g on 300, each a delivered
/// flow 25 % high) before the animal leaves mid-feed: the plan's flow is the median of the
/// key's last five measured feeds, which the two do not move past the undisturbed three.
/// Smoothed instead (a gain of 0.2 per feed, this session's first version), they moved it
/// 7 % up and the planned close came out that much short: 279.9 g. Bound as above.
#[test]
fn two_stones_in_the_trough_do_not_move_the_flow_a_planned_close_runs_at() {
    let m = animal_leaves_after_twelve(|_| {}, 2);
    assert!(err_pct(m).abs() < 0.5, "{m} g of 300");
}

/// A hopper slower than its table by more than the hold limit allows (flowing at 75 % of it,
/// with the hold limit at 1.25 times the plan): the first gravimetric feed closes at its
/// limit, short, and its settled mass teaches the key the flow; every later feed is
/// planned at that flow, so its hold limit leaves the cell room to close it on target.
/// Before, the plan stayed on the table's flow and the limit closed every feed short, for
/// good, since a feed closed at its limit taught nothing: 266 g of 300 from the second feed
/// on (11 % under; the stroke, the flight and the cell's lag run at the slow flow too). The
/// bound: 1 % is the closed loop's (see the tests above) with room for the first preact's
/// convergence; the limit's shortfall misses it by ten.
#[test]
fn a_gravimetric_hopper_slower_than_its_hold_limit_allows_is_planned_at_its_own_flow() {
    let mut g = station(DosingMode::Gravimetric, |l| {
        l.config.feed.gravimetric.max_hold_factor = 1.25;
        lamb_flows_at(l, 0.75);
    });
    let m = feeds(&mut g, 8);
    eprintln!("slow hopper, gravimetric feeds: {m:?}");
    assert!(err_pct(m[0]) < -2.0, "the first feed is not short: {m:?}");
    assert!(
        m[2..].iter().all(|x| err_pct(*x).abs() < 1.0),
        "later feeds off target: {m:?}"
    );
    let limited = g
        .events
        .iter()
        .filter(|e| matches!(e.kind, EventKind::LearnRejected { .. }))
        .count();
    assert!(limited <= 2, "{limited} feeds closed at their limit: {m:?}");
    let flow = g.program.learned().delivered_flow("A@28.0mm").unwrap();
    assert!((flow - 0.75).abs() < 0.05, "learned delivered flow {flow}");
}

/// A hopper so slow (30 % of its table) that the ration needs a hold past the maximum open
/// time at the flow it delivers: the gravimetric plan is then the longest hold that fits
/// (`RationCapped`), fed and measured, as in mode `learning`. Refused (`RationNotFeasible`,
/// which planning on the delivered flow alone would give), the animal would be locked out
/// for good: a refused visit measures nothing, so the delivered flow could not follow the
/// hopper back.
#[test]
fn a_gravimetric_ration_the_delivered_flow_puts_past_the_open_time_is_capped_not_refused() {
    let mut g = station(DosingMode::Gravimetric, |l| {
        l.config.safety.max_open_ms = 1500.0;
        lamb_flows_at(l, 0.3);
    });
    // The first three feeds are planned within 0.8 of the table (a median of fewer feeds
    // may not take the plan further), and feasible; from the fourth, at the delivered flow.
    let m = feeds(&mut g, 6);
    let count = |f: fn(&EventKind) -> bool| g.events.iter().filter(|e| f(&e.kind)).count();
    assert_eq!(
        count(|k| matches!(k, EventKind::RationNotFeasible { .. })),
        0
    );
    assert!(
        count(|k| matches!(k, EventKind::RationCapped { .. })) >= 3,
        "{m:?}"
    );
    // Short of the ration (the open time does not allow it), but fed.
    assert!(m.iter().all(|x| *x > 100.0 && *x < 300.0), "{m:?}");
}

/// One or two measured feeds are their own median: until a key has three, its plan stays
/// within [0.8, 1.25] of the table, so that one disturbed feed (or the first after an
/// upgrade) cannot set it alone; from the third on the plan follows the delivered flow. A
/// hopper at half its table: the second and third feeds' holds are the table's at 0.8 of
/// its flow, the fourth's at a half. (Without the narrow bound the second feed was already
/// planned at the half; review, session 51.)
#[test]
fn a_key_plans_within_a_fifth_of_its_table_until_three_feeds_are_measured() {
    let mut g = station(DosingMode::Gravimetric, |l| {
        lamb_flows_at(l, 0.5);
    });
    feeds(&mut g, 4);
    let holds: Vec<f64> = g
        .events
        .iter()
        .filter_map(|e| match e.kind {
            EventKind::FeedPlanned { hold_ms, .. } => Some(hold_ms),
            _ => None,
        })
        .collect();
    // The stroke's share makes a hold at flow f longer than the table's by more than 1 / f
    // (measured: 1.346 at 0.8, 2.384 at a half).
    let ratio: Vec<f64> = holds.iter().map(|h| h / holds[0]).collect();
    assert!((ratio[1] - ratio[2]).abs() < 1e-9, "{ratio:?}");
    assert!(ratio[1] > 1.25 && ratio[1] < 1.45, "{ratio:?}");
    assert!(ratio[3] > 2.0 && ratio[3] < 2.6, "{ratio:?}");
}

/// Mode `learning` keeps the delivered flow of its accepted feeds too: a station switched to
/// mode gravimetric plans on what the hopper does now, not on the window of an earlier
/// gravimetric spell, which nothing else would have renewed. A hopper at 80 % of its table,
/// six feeds in mode learning: the screen rejects the first three (20 % off the plan), the
/// fourth re-seeds it, and the three taken are in the window, whose median is 0.8 within
/// 0.5 % (measured 0.799997).
#[test]
fn mode_learning_keeps_the_delivered_flow_for_a_later_gravimetric_plan() {
    let mut l = station(DosingMode::Learning, |l| {
        lamb_flows_at(l, 0.8);
    });
    feeds(&mut l, 6);
    let learned = l.program.learned();
    assert_eq!(learned.delivered["A@28.0mm"].len(), 3, "{learned:?}");
    let flow = learned.delivered_flow("A@28.0mm").unwrap();
    assert!((flow - 0.8).abs() < 0.004, "delivered flow {flow}");
}

/// The animal walks off near the end of settling, taking the trough with it, and the settle
/// reading is taken before the entrance has been clear for `ANIMAL_LEFT_MS`: before, that
/// reading (about 0 g) was kept as the feed's measured mass, charged to the animal's meal
/// window as 0.5 g of a 600 g feed (so it was fed again at once), and put into the accuracy
/// report (review s54, finding 4). Now a feed whose entrance read clear after its close
/// began has no measured mass: it is charged its estimate.
#[test]
fn a_settle_reading_taken_as_the_animal_leaves_is_no_measurement() {
    let mut s = station(DosingMode::Timed, |_| {});
    // A first feed settles with the animal there: measured.
    feeds(&mut s, 1);
    let first = s.results[0].measured_g.expect("the first feed is measured");
    assert!((first - 300.0).abs() < 15.0, "{first}");
    s.run_until(10.0, |s| s.state() == "settling");
    // 450 ms into the 600 ms settle: the reading is taken within 300 ms of the leave.
    s.run_for(0.45);
    assert_eq!(s.state(), "settling");
    s.plant.apply(ScriptAction::LeaveNow);
    let n = s.results.len();
    assert!(
        s.run_until(5.0, |s| s.results.len() > n),
        "the feed never ended"
    );
    let r = s.results.last().unwrap();
    assert!(
        !s.events.iter().any(|e| matches!(
            e.kind,
            EventKind::AnimalLeft { feed_id, .. } if feed_id == r.feed_id
        )),
        "the leave was counted as such: this test needs one under 300 ms"
    );
    assert_eq!(r.measured_g, None, "{r:?}");
    assert!((r.estimated_g - 300.0).abs() < 15.0, "{r:?}");
}
