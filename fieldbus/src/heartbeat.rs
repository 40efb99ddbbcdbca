//! When each device's inputs were last brought in, so that a bus master (or the simulated
//! plant's thread) that is stuck, not ended, is noticed: its devices' links would otherwise
//! read up with stale data for good, the I/O module's emergency stop among them.
//!
//! A bus master beats a device at every read that brings its data in; the scan's side reads
//! a device's link down once its inputs are older than [`stuck_after`] (a live master has
//! read the device, or declared it lost, well before then). Lock-free: the scan thread only
//! loads atomics.

use crate::config::BusConfig;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// The devices, in the order of [`Heartbeats`]' slots: the process image's.
pub const DEVICES: [&str; 4] = plc::image::DEVICES;

/// The last time each device's inputs were brought in.
#[derive(Debug)]
pub struct Heartbeats {
    epoch: Instant,
    /// Milliseconds since `epoch`, plus one; 0: never.
    last: [AtomicU64; 4],
}

impl Default for Heartbeats {
    fn default() -> Self {
        Heartbeats {
            epoch: Instant::now(),
            last: Default::default(),
        }
    }
}

fn slot(device: &str) -> Option<usize> {
    DEVICES.iter().position(|d| *d == device)
}

impl Heartbeats {
    /// `device`'s inputs were brought in now. Unknown names are ignored.
    pub fn beat(&self, device: &str) {
        if let Some(i) = slot(device) {
            let ms = self.epoch.elapsed().as_millis() as u64 + 1;
            self.last[i].store(ms, Ordering::Relaxed);
        }
    }

    /// Every device's inputs were brought in now (the simulated plant's thread).
    pub fn beat_all(&self) {
        for d in DEVICES {
            self.beat(d);
        }
    }

    /// How long ago `device`'s inputs were last brought in, as of `now`; None if never.
    pub fn age(&self, device: &str, now: Instant) -> Option<Duration> {
        let ms = self.last[slot(device)?].load(Ordering::Relaxed);
        (ms > 0).then(|| now.saturating_duration_since(self.epoch + Duration::from_millis(ms - 1)))
    }
}

/// How old `device`'s inputs may be, on this bus, before its master counts as stuck: its
/// poll period, twice its line's loss window (the time a live master takes to declare a
/// silent device lost: `timeout_ms` × (`retries` + 1) × `link.lost_after_failures`; twice,
/// since the other devices' failing transactions take turns with its own on a shared line)
/// and two seconds for everything else a live master does between two reads (the other
/// devices' jobs, a reconnect). None for a device the bus does not have.
pub fn stuck_after(cfg: &BusConfig, device: &str) -> Option<Duration> {
    let (line, poll_ms) = match device {
        "reader" => (&cfg.reader.line, cfg.reader.poll_period_ms),
        "servo" => (&cfg.servo.line, cfg.servo.poll_period_ms),
        "dio" => (&cfg.dio.line, cfg.dio.poll_period_ms),
        "scale" => {
            let s = cfg.scale.as_ref()?;
            (&s.line, s.poll_period_ms)
        }
        _ => return None,
    };
    let line = cfg.line(line)?;
    let window = line
        .timeout_ms
        .saturating_mul(u64::from(line.retries) + 1)
        .saturating_mul(u64::from(cfg.link.lost_after_failures));
    Some(Duration::from_millis(
        poll_ms
            .saturating_add(window.saturating_mul(2))
            .saturating_add(2000),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_beat_is_aged_from_when_it_was_given() {
        let h = Heartbeats::default();
        let t0 = Instant::now();
        assert_eq!(h.age("servo", t0), None);
        h.beat("servo");
        h.beat("no-such-device");
        let later = Instant::now() + Duration::from_secs(3);
        let age = h.age("servo", later).unwrap();
        // Millisecond slots: the beat is stored rounded down to the millisecond.
        assert!(
            age >= Duration::from_secs(3) && age < Duration::from_millis(3100),
            "{age:?}"
        );
        assert_eq!(h.age("reader", later), None);
        h.beat_all();
        assert!(h.age("scale", Instant::now()).unwrap() < Duration::from_secs(1));
    }

    /// The limit lies beyond what a live master takes to read a device or declare it lost
    /// (its poll period plus its line's loss window), and grows with the line's time-out.
    #[test]
    fn a_device_is_stuck_only_after_its_master_would_have_declared_it_lost() {
        let mut cfg = BusConfig::default();
        let line = cfg.line(&cfg.servo.line).unwrap().clone();
        let window = line.timeout_ms
            * (u64::from(line.retries) + 1)
            * u64::from(cfg.link.lost_after_failures);
        let servo = stuck_after(&cfg, "servo").unwrap();
        assert!(
            servo > Duration::from_millis(cfg.servo.poll_period_ms + window),
            "{servo:?}"
        );
        let name = cfg.servo.line.clone();
        cfg.lines
            .iter_mut()
            .find(|l| l.name == name)
            .unwrap()
            .timeout_ms *= 10;
        assert!(stuck_after(&cfg, "servo").unwrap() > servo);
        assert_eq!(stuck_after(&cfg, "thermostat"), None);
        cfg.scale = None;
        assert_eq!(stuck_after(&cfg, "scale"), None);
    }
}
