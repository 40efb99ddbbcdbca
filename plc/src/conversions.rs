//! The load cell's conversion interval, learned from its readings.
//!
//! A weighing amplifier converts at its own rate (10 or 80 Hz for the common sigma-delta
//! ones, up to 1 kHz for fast transmitters), and a bus may poll it at yet another. Between
//! two conversions the program reads the same value, so a reading can be a whole interval
//! older than the scan. The image carries no conversion counter and no "new reading" flag
//! (the scale block is the net mass and a stable bit: docs/registers.md), so a new
//! conversion is a reading that differs from the last one. With the gate open the flow
//! changes every conversion by far more than the resolution (600 g/s over 12.5 ms is 7.5 g),
//! so the times between changes during a hold are the interval the program actually sees,
//! the cell's and the bus's together. A reading can still repeat (a quiet trough, a flow
//! that has not landed yet): a repeat joins two intervals into one, so the estimate is a low
//! quantile of the recent intervals, not their mean.

use std::collections::VecDeque;

/// Intervals kept for the estimate.
const KEPT: usize = 32;
/// Intervals needed before there is an estimate.
const NEEDED: usize = 8;
/// The estimate is this quantile of the kept intervals. A repeated reading doubles an
/// interval, so the quarter-quantile is the single interval while fewer than three
/// conversions in four repeat; the scan's own step (an interval of 12.5 ms seen as 12 or
/// 13 scans of 1 ms) moves it by a scan at most.
const QUANTILE: f64 = 0.25;

/// The times between changes of the load cell's reading, and the interval they show.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ConversionClock {
    /// The reading seen last in the current run, and when it last changed (None until it
    /// has changed once in the run: the run's first reading is held from an unknown time).
    last: Option<(f64, Option<f64>)>,
    intervals: VecDeque<f64>,
    interval_ms: Option<f64>,
}

impl ConversionClock {
    /// Starts a new run of readings (a hold): the time from the previous run's last change
    /// is no interval.
    pub fn restart(&mut self) {
        self.last = None;
    }

    /// The reading `value` seen at `now_ms`: true if it is a new conversion (the run's first
    /// reading, or one that differs from the last).
    pub fn observe(&mut self, now_ms: f64, value: f64) -> bool {
        match self.last {
            None => {
                self.last = Some((value, None));
                true
            }
            Some((v, _)) if v == value => false,
            Some((_, changed)) => {
                if let Some(t) = changed
                    && now_ms > t
                {
                    self.intervals.push_back(now_ms - t);
                    if self.intervals.len() > KEPT {
                        self.intervals.pop_front();
                    }
                    self.interval_ms = self.estimate();
                }
                self.last = Some((value, Some(now_ms)));
                true
            }
        }
    }

    /// Whether the cell converts at least once per scan of `period_ms` (its interval is
    /// under one and a half scans): then every reading is a new conversion, also one that
    /// repeats the last value.
    pub fn every_scan(&self, period_ms: f64) -> bool {
        self.interval_ms.is_some_and(|t| t < 1.5 * period_ms)
    }

    /// The conversion interval the readings show, ms; None before [`NEEDED`] intervals.
    pub fn interval_ms(&self) -> Option<f64> {
        self.interval_ms
    }

    fn estimate(&self) -> Option<f64> {
        if self.intervals.len() < NEEDED {
            return None;
        }
        let mut v: Vec<f64> = self.intervals.iter().copied().collect();
        v.sort_by(f64::total_cmp);
        let i = ((v.len() - 1) as f64 * QUANTILE).round() as usize;
        v.get(i).copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Readings of a cell converting every `every_ms` with the reading `f(k)` at conversion
    /// `k`, seen by a 1 ms scan for `ms` ms.
    fn run(c: &mut ConversionClock, every_ms: f64, ms: usize, f: impl Fn(usize) -> f64) {
        c.restart();
        for t in 0..ms {
            let k = (t as f64 / every_ms).floor() as usize;
            c.observe(t as f64, f(k));
        }
    }

    #[test]
    fn a_rising_reading_shows_its_conversion_interval() {
        let mut c = ConversionClock::default();
        run(&mut c, 12.5, 300, |k| k as f64 * 7.5);
        // 12.5 ms seen by a 1 ms scan: intervals of 12 and 13.
        let t = c.interval_ms().unwrap();
        assert!((12.0..=13.0).contains(&t), "{t}");
        assert!(!c.every_scan(1.0));
        let mut fast = ConversionClock::default();
        run(&mut fast, 1.0, 300, |k| k as f64 * 0.6);
        assert_eq!(fast.interval_ms(), Some(1.0));
        assert!(fast.every_scan(1.0));
        // Half as fast as the scan: a repeated reading is no conversion.
        let mut half = ConversionClock::default();
        run(&mut half, 2.0, 300, |k| k as f64 * 1.2);
        assert_eq!(half.interval_ms(), Some(2.0));
        assert!(!half.every_scan(1.0));
    }

    #[test]
    fn repeated_readings_do_not_lengthen_the_interval() {
        // A third of the conversions repeat their predecessor's value (a quiet trough): a
        // third of the intervals are 25 ms or more, the quantile still finds 12.5.
        let mut c = ConversionClock::default();
        run(&mut c, 12.5, 1000, |k| (k / 2 + k / 3) as f64);
        let t = c.interval_ms().unwrap();
        assert!((12.0..=13.0).contains(&t), "{t}");
        // A reading that never changes shows nothing.
        let mut quiet = ConversionClock::default();
        run(&mut quiet, 12.5, 1000, |_| 3.0);
        assert_eq!(quiet.interval_ms(), None);
    }

    #[test]
    fn the_gap_between_two_runs_is_no_interval() {
        let mut c = ConversionClock::default();
        // Each run long enough for a few changes only: without the restart the 10 s gaps
        // between runs would count (and the first reading of a run, held from before it,
        // would count from the run's start).
        for run_no in 0..10 {
            c.restart();
            let t0 = run_no as f64 * 10_000.0;
            for t in 0..40 {
                let k = (t as f64 / 12.5).floor();
                c.observe(t0 + t as f64 + 3.0, k + run_no as f64 * 100.0);
            }
        }
        let t = c.interval_ms().unwrap();
        assert!((12.0..=13.0).contains(&t), "{t}");
        assert!(c.intervals.iter().all(|&i| i <= 13.0), "{:?}", c.intervals);
    }
}
