//! Per-device statistics of the bus masters: requests, outcomes, retries, link losses and a
//! latency histogram (hdrhistogram, microseconds).

use hdrhistogram::Histogram;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

/// Counters and latency of one device.
#[derive(Debug, Clone)]
pub struct DeviceStats {
    /// Attempts sent (retries included).
    pub requests: u64,
    /// Attempts answered correctly.
    pub ok: u64,
    pub timeouts: u64,
    pub exceptions: u64,
    /// Answers with a bad CRC or undecodable framing.
    pub crc_errors: u64,
    /// Answers that did not belong to the request (discarded).
    pub mismatches: u64,
    /// Transport failures (port gone, connection refused).
    pub transport_errors: u64,
    /// Attempts that were retries.
    pub retries: u64,
    /// Times the device was declared lost.
    pub link_losses: u64,
    /// Request-to-response latency of successful attempts, µs.
    pub latency_us: Histogram<u64>,
}

impl Default for DeviceStats {
    fn default() -> Self {
        DeviceStats {
            requests: 0,
            ok: 0,
            timeouts: 0,
            exceptions: 0,
            crc_errors: 0,
            mismatches: 0,
            transport_errors: 0,
            retries: 0,
            link_losses: 0,
            // 1 µs .. 60 s, 3 significant digits.
            latency_us: Histogram::new_with_bounds(1, 60_000_000, 3)
                .expect("constant histogram bounds are valid"),
        }
    }
}

impl DeviceStats {
    /// One-line summary.
    pub fn summary(&self) -> String {
        format!(
            "requests {} ok {} timeouts {} exceptions {} crc {} mismatches {} transport {} retries {} losses {} p50 {} µs p99 {} µs",
            self.requests,
            self.ok,
            self.timeouts,
            self.exceptions,
            self.crc_errors,
            self.mismatches,
            self.transport_errors,
            self.retries,
            self.link_losses,
            self.latency_us.value_at_quantile(0.5),
            self.latency_us.value_at_quantile(0.99)
        )
    }
}

/// Line-level counters.
#[derive(Debug, Clone, Default)]
pub struct LineStats {
    /// Bytes found on the line before a request and discarded (late answers, noise).
    pub stale_bytes_discarded: u64,
    /// Times the transport was opened: the serial port, or a TCP connection made (not the
    /// fresh client context attached to an open port after a failed attempt).
    pub connects: u64,
    /// Openings after the first: a connection made again after one was lost or dropped
    /// (a clean run has 0). Before session 52 the first connection counted as one.
    pub reconnects: u64,
}

impl LineStats {
    /// Counts one opening of the transport: a reconnect when it was opened before.
    pub fn opened(&mut self) {
        if self.connects > 0 {
            self.reconnects += 1;
        }
        self.connects += 1;
    }
}

/// Shared statistics of all bus masters, keyed by device (`reader`, `servo`, `dio`) and line.
#[derive(Debug, Clone, Default)]
pub struct BusStats {
    inner: Arc<Mutex<StatsInner>>,
    beats: Arc<crate::heartbeat::Heartbeats>,
}

#[derive(Debug, Default)]
struct StatsInner {
    devices: BTreeMap<String, DeviceStats>,
    lines: BTreeMap<String, LineStats>,
}

impl BusStats {
    pub fn new() -> Self {
        Self::default()
    }

    /// When each device's inputs were last brought in (shared by every clone).
    pub fn heartbeats(&self) -> Arc<crate::heartbeat::Heartbeats> {
        self.beats.clone()
    }

    /// Applies `f` to a device's counters.
    pub fn device<R>(&self, name: &str, f: impl FnOnce(&mut DeviceStats) -> R) -> R {
        let mut g = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        f(g.devices.entry(name.to_string()).or_default())
    }

    /// Applies `f` to a line's counters.
    pub fn line<R>(&self, name: &str, f: impl FnOnce(&mut LineStats) -> R) -> R {
        let mut g = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        f(g.lines.entry(name.to_string()).or_default())
    }

    /// A copy of one device's counters.
    pub fn device_snapshot(&self, name: &str) -> DeviceStats {
        self.device(name, |d| d.clone())
    }

    /// A copy of one line's counters.
    pub fn line_snapshot(&self, name: &str) -> LineStats {
        self.line(name, |d| d.clone())
    }

    /// Multi-line report of every device and line.
    pub fn report(&self) -> String {
        let g = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        let mut s = String::new();
        for (n, d) in &g.devices {
            s.push_str(&format!("{n}: {}\n", d.summary()));
        }
        for (n, l) in &g.lines {
            s.push_str(&format!(
                "line {n}: stale bytes discarded {} connects {} reconnects {}\n",
                l.stale_bytes_discarded, l.connects, l.reconnects
            ));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_openings_after_the_first_are_reconnects() {
        let stats = BusStats::new();
        stats.line("rs485", LineStats::opened);
        let l = stats.line_snapshot("rs485");
        assert_eq!((l.connects, l.reconnects), (1, 0));
        stats.line("rs485", LineStats::opened);
        stats.line("rs485", LineStats::opened);
        let l = stats.line_snapshot("rs485");
        assert_eq!((l.connects, l.reconnects), (3, 2));
        assert!(
            stats
                .report()
                .contains("line rs485: stale bytes discarded 0 connects 3 reconnects 2"),
            "{}",
            stats.report()
        );
    }
}
