//! The `[bus]` configuration: serial lines and TCP connections, the devices on them with their
//! register maps, the mapping of named signals to the I/O module, back-off and the simulator's
//! fault injection. Every field carries its unit in its name; `validate()` names the field of
//! every problem it finds.

use crate::error::ConfigProblem;
use crate::regmap::{DioMap, ReaderMap, ScaleMap, ServoMap};
use plc::image::{DigitalInput, DigitalOutput};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// The whole field-bus section of the station configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusConfig {
    /// Serial lines and TCP connections; each gets its own bus master.
    #[serde(rename = "line")]
    pub lines: Vec<LineConfig>,
    /// The RFID reader.
    pub reader: ReaderMap,
    /// The servo drive (internal position mode).
    pub servo: ServoMap,
    /// The digital I/O module.
    pub dio: DioMap,
    /// The trough's load cell, when the station has one on the bus.
    #[serde(default)]
    pub scale: Option<ScaleMap>,
    /// Which I/O module input or coil carries each named signal.
    #[serde(default)]
    pub io_map: IoMap,
    /// When a device counts as lost and how often a lost device is retried.
    #[serde(default)]
    pub link: LinkConfig,
    /// Fault injection of the simulator (ignored by the bus masters).
    #[serde(default)]
    pub faults: FaultConfig,
}

/// One serial line or TCP connection. In TOML it is one flat table whose `transport` key
/// (`"rtu"` or `"tcp"`) selects the transport's fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "LineSpec", into = "LineSpec")]
pub struct LineConfig {
    /// Name the devices refer to.
    pub name: String,
    /// The transport.
    pub transport: Transport,
    /// Time allowed for the answer to one request, ms.
    pub timeout_ms: u64,
    /// Further attempts after a failed one (timeouts, CRC errors, mismatches; not exceptions).
    pub retries: u32,
    /// Quiet time required on the line after a failed attempt before the next request, so a
    /// late answer is discarded instead of being taken for the next request's, ms. 0 = the
    /// timeout.
    #[serde(default)]
    pub late_guard_ms: u64,
}

/// Parity of a serial line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Parity {
    None,
    Even,
    Odd,
}

/// The flat TOML form of a line (serde cannot combine a flattened enum with
/// `deny_unknown_fields`, so each transport lists the common fields itself).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "transport", rename_all = "snake_case", deny_unknown_fields)]
enum LineSpec {
    Rtu {
        name: String,
        path: String,
        baud: u32,
        parity: Parity,
        stop_bits: u8,
        #[serde(default = "default_data_bits")]
        data_bits: u8,
        #[serde(default)]
        inter_frame_silence_us: u64,
        timeout_ms: u64,
        retries: u32,
        #[serde(default)]
        late_guard_ms: u64,
    },
    Tcp {
        name: String,
        address: String,
        timeout_ms: u64,
        retries: u32,
        #[serde(default)]
        late_guard_ms: u64,
    },
}

impl From<LineSpec> for LineConfig {
    fn from(s: LineSpec) -> Self {
        match s {
            LineSpec::Rtu {
                name,
                path,
                baud,
                parity,
                stop_bits,
                data_bits,
                inter_frame_silence_us,
                timeout_ms,
                retries,
                late_guard_ms,
            } => LineConfig {
                name,
                transport: Transport::Rtu {
                    path,
                    baud,
                    parity,
                    stop_bits,
                    data_bits,
                    inter_frame_silence_us,
                },
                timeout_ms,
                retries,
                late_guard_ms,
            },
            LineSpec::Tcp {
                name,
                address,
                timeout_ms,
                retries,
                late_guard_ms,
            } => LineConfig {
                name,
                transport: Transport::Tcp { address },
                timeout_ms,
                retries,
                late_guard_ms,
            },
        }
    }
}

impl From<LineConfig> for LineSpec {
    fn from(l: LineConfig) -> Self {
        let LineConfig {
            name,
            transport,
            timeout_ms,
            retries,
            late_guard_ms,
        } = l;
        match transport {
            Transport::Rtu {
                path,
                baud,
                parity,
                stop_bits,
                data_bits,
                inter_frame_silence_us,
            } => LineSpec::Rtu {
                name,
                path,
                baud,
                parity,
                stop_bits,
                data_bits,
                inter_frame_silence_us,
                timeout_ms,
                retries,
                late_guard_ms,
            },
            Transport::Tcp { address } => LineSpec::Tcp {
                name,
                address,
                timeout_ms,
                retries,
                late_guard_ms,
            },
        }
    }
}

/// The transport of a line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "transport", rename_all = "snake_case", deny_unknown_fields)]
pub enum Transport {
    /// Modbus RTU on a serial port.
    Rtu {
        /// Device path, e.g. `/dev/ttyUSB0` (or a pseudo-terminal).
        path: String,
        baud: u32,
        parity: Parity,
        stop_bits: u8,
        #[serde(default = "default_data_bits")]
        data_bits: u8,
        /// Silence between frames, µs. 0 = 3.5 character times (1750 µs above 19200 baud).
        #[serde(default)]
        inter_frame_silence_us: u64,
    },
    /// Modbus TCP.
    Tcp {
        /// `host:port`.
        address: String,
    },
}

fn default_data_bits() -> u8 {
    8
}

impl Transport {
    /// The RTU inter-frame silence in µs (0 for TCP).
    pub fn silence_us(&self) -> u64 {
        match self {
            Transport::Rtu {
                baud,
                parity,
                stop_bits,
                data_bits,
                inter_frame_silence_us,
                ..
            } => {
                if *inter_frame_silence_us > 0 {
                    return *inter_frame_silence_us;
                }
                if *baud > 19_200 || *baud == 0 {
                    // Modbus over serial line, 2.5.1.1: fixed 1.75 ms above 19200 baud.
                    return 1750;
                }
                let bits = 1
                    + u64::from(*data_bits)
                    + u64::from(*stop_bits)
                    + u64::from(*parity != Parity::None);
                // 3.5 characters, rounded up.
                (35 * bits * 1_000_000).div_ceil(10 * u64::from(*baud))
            }
            Transport::Tcp { .. } => 0,
        }
    }
}

/// Signal-to-module mapping: input name → discrete input number, output name → coil number
/// (both relative to the module's `discrete_inputs_start` / `coils_start`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IoMap {
    pub inputs: BTreeMap<DigitalInput, u16>,
    pub outputs: BTreeMap<DigitalOutput, u16>,
}

impl Default for IoMap {
    /// Inputs in the image's order on inputs 0.., outputs in the image's order on coils 0...
    fn default() -> Self {
        IoMap {
            inputs: DigitalInput::ALL
                .iter()
                .enumerate()
                .map(|(i, &s)| (s, i as u16))
                .collect(),
            outputs: DigitalOutput::ALL
                .iter()
                .enumerate()
                .map(|(i, &s)| (s, i as u16))
                .collect(),
        }
    }
}

/// Link supervision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkConfig {
    /// Consecutive failed requests (each after its retries) before a device is reported lost.
    /// A device whose request failed after it went this many requests' time
    /// (`timeout_ms × (retries + 1)` each) without data is reported lost at once: on a
    /// shared line the others' failures take turns with its own.
    pub lost_after_failures: u32,
    /// First retry interval of a lost device, ms; doubled after each failed retry.
    pub backoff_initial_ms: u64,
    /// Upper bound of the retry interval, ms.
    pub backoff_max_ms: u64,
}

impl Default for LinkConfig {
    fn default() -> Self {
        LinkConfig {
            lost_after_failures: 2,
            backoff_initial_ms: 100,
            backoff_max_ms: 2000,
        }
    }
}

/// Fault injection of one simulated device.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FaultSpec {
    /// Share of requests left unanswered, 0..1.
    pub drop_share: f64,
    /// Share of answers sent late, 0..1.
    pub delay_share: f64,
    /// Delay of a late answer, ms.
    pub delay_ms: u64,
    /// Share of answers sent with a corrupted CRC (RTU only), 0..1.
    pub corrupt_crc_share: f64,
    /// Share of requests answered with a Modbus exception, 0..1.
    pub exception_share: f64,
    /// Exception code sent (1..=255; 4 = server device failure).
    pub exception_code: u8,
    /// Periods during which the device does not answer at all.
    pub offline: Vec<OfflinePeriod>,
    /// While off line, answer every request with this exception code instead of staying
    /// silent, as a Modbus TCP gateway does for an unplugged device behind it (0x0B, gateway
    /// target device failed to respond). Absent: silent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub offline_exception: Option<u8>,
}

impl Default for FaultSpec {
    /// No faults; exceptions, when enabled, are code 4 (server device failure).
    fn default() -> Self {
        FaultSpec {
            drop_share: 0.0,
            delay_share: 0.0,
            delay_ms: 0,
            corrupt_crc_share: 0.0,
            exception_share: 0.0,
            exception_code: 4,
            offline: Vec::new(),
            offline_exception: None,
        }
    }
}

/// A period during which a simulated device is off line, in seconds since the simulator start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OfflinePeriod {
    pub start_s: f64,
    pub duration_s: f64,
}

/// Fault injection of the simulator, per device.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FaultConfig {
    /// Seed of the fault dice, so a run is reproducible.
    pub seed: u64,
    pub reader: FaultSpec,
    pub servo: FaultSpec,
    pub dio: FaultSpec,
}

impl Default for FaultConfig {
    fn default() -> Self {
        FaultConfig {
            seed: 1,
            reader: FaultSpec::default(),
            servo: FaultSpec::default(),
            dio: FaultSpec::default(),
        }
    }
}

impl Default for BusConfig {
    /// One RS-485 line at 115200 8N1 on `/dev/ttyUSB0` carrying all three devices with their
    /// default register maps (see `docs/registers.md`).
    fn default() -> Self {
        BusConfig {
            lines: vec![LineConfig {
                name: "rs485".into(),
                transport: Transport::Rtu {
                    path: "/dev/ttyUSB0".into(),
                    baud: 115_200,
                    parity: Parity::None,
                    stop_bits: 1,
                    data_bits: 8,
                    inter_frame_silence_us: 0,
                },
                timeout_ms: 50,
                retries: 2,
                late_guard_ms: 0,
            }],
            reader: ReaderMap::default(),
            servo: ServoMap::default(),
            dio: DioMap::default(),
            scale: None,
            io_map: IoMap::default(),
            link: LinkConfig::default(),
            faults: FaultConfig::default(),
        }
    }
}

impl BusConfig {
    /// Parses a `[bus]` table given as TOML text (the table's contents, or a whole station
    /// file: if the text has a top-level `bus` table, that table is used).
    pub fn from_toml_str(text: &str) -> Result<BusConfig, String> {
        let value: toml::Table = toml::from_str(text).map_err(|e| e.to_string())?;
        let table = match value.get("bus") {
            Some(toml::Value::Table(t)) => t.clone(),
            Some(_) => return Err("`bus` is not a table".into()),
            None => value,
        };
        BusConfig::deserialize(toml::Value::Table(table)).map_err(|e| e.to_string())
    }

    /// The line a device refers to.
    pub fn line(&self, name: &str) -> Option<&LineConfig> {
        self.lines.iter().find(|l| l.name == name)
    }

    /// Every problem of the configuration; empty when it is usable.
    pub fn validate(&self) -> Vec<ConfigProblem> {
        let mut p = Vec::new();
        let mut bad = |field: String, message: String| p.push(ConfigProblem { field, message });
        if self.lines.is_empty() {
            bad("line".into(), "at least one line is needed".into());
        }
        let mut names = BTreeSet::new();
        for (i, l) in self.lines.iter().enumerate() {
            let f = |n: &str| format!("line[{i}].{n}");
            if l.name.trim().is_empty() {
                bad(f("name"), "must not be empty".into());
            } else if !names.insert(l.name.as_str()) {
                bad(f("name"), format!("duplicate line name {:?}", l.name));
            }
            if l.timeout_ms == 0 || l.timeout_ms > 60_000 {
                bad(
                    f("timeout_ms"),
                    format!("{} is outside 1..=60000", l.timeout_ms),
                );
            }
            if l.retries > 10 {
                bad(f("retries"), format!("{} is more than 10", l.retries));
            }
            // After a failed attempt the line stays quiet for the guard: longer than a
            // minute (the timeout's bound) would stall every device on it.
            if l.late_guard_ms > 60_000 {
                bad(
                    f("late_guard_ms"),
                    format!("{} is outside 0..=60000 (0 = timeout_ms)", l.late_guard_ms),
                );
            }
            match &l.transport {
                Transport::Rtu {
                    path,
                    baud,
                    stop_bits,
                    data_bits,
                    ..
                } => {
                    if path.trim().is_empty() {
                        bad(f("path"), "must not be empty".into());
                    }
                    if !(300..=4_000_000).contains(baud) {
                        bad(f("baud"), format!("{baud} is outside 300..=4000000"));
                    }
                    if !matches!(stop_bits, 1 | 2) {
                        bad(f("stop_bits"), format!("{stop_bits} is not 1 or 2"));
                    }
                    if !matches!(data_bits, 7 | 8) {
                        bad(
                            f("data_bits"),
                            format!("{data_bits} is not 7 or 8 (RTU needs 8)"),
                        );
                    } else if *data_bits != 8 {
                        bad(f("data_bits"), "Modbus RTU needs 8 data bits".into());
                    }
                }
                Transport::Tcp { address } => {
                    if let Err(e) = check_host_port(address) {
                        bad(f("address"), e);
                    }
                }
            }
            // Two masters on one port or connection would interleave their frames.
            let endpoint = |t: &Transport| match t {
                Transport::Rtu { path, .. } => ("path", path.trim().to_string()),
                Transport::Tcp { address } => ("address", address.trim().to_ascii_lowercase()),
            };
            let (key, here) = endpoint(&l.transport);
            if let Some((j, o)) = self.lines[..i]
                .iter()
                .enumerate()
                .find(|(_, o)| endpoint(&o.transport) == (key, here.clone()))
            {
                bad(
                    f(key),
                    format!("{here:?} is also used by line[{j}] ({:?})", o.name),
                );
            }
        }
        let mut devices: Vec<(&str, &str, u8)> = vec![
            ("reader", &self.reader.line, self.reader.unit),
            ("servo", &self.servo.line, self.servo.unit),
            ("dio", &self.dio.line, self.dio.unit),
        ];
        if let Some(sc) = &self.scale {
            devices.push(("scale", &sc.line, sc.unit));
        }
        for (i, (dev, line, unit)) in devices.iter().enumerate() {
            if self.line(line).is_none() {
                bad(format!("{dev}.line"), format!("no line named {line:?}"));
            }
            if *unit == 0 || *unit > 247 {
                bad(format!("{dev}.unit"), format!("{unit} is outside 1..=247"));
            }
            for (odev, oline, ounit) in &devices[..i] {
                if oline == line && ounit == unit {
                    bad(
                        format!("{dev}.unit"),
                        format!("unit {unit} is also used by {odev} on line {line:?}"),
                    );
                }
            }
        }
        for pr in self
            .scale
            .iter()
            .flat_map(|s| s.problems())
            .chain(self.reader.problems())
            .chain(self.servo.problems())
            .chain(self.dio.problems())
        {
            p.push(pr);
        }
        map_problems(
            &mut p,
            self.io_map.inputs.iter().map(|(s, &n)| (s.name(), n)),
            "io_map.inputs",
            ("input", "discrete inputs"),
            self.dio.discrete_input_count,
        );
        map_problems(
            &mut p,
            self.io_map.outputs.iter().map(|(s, &n)| (s.name(), n)),
            "io_map.outputs",
            ("coil", "coils"),
            self.dio.coil_count,
        );
        let l = &self.link;
        if l.lost_after_failures == 0 {
            p.push(ConfigProblem {
                field: "link.lost_after_failures".into(),
                message: "must be at least 1".into(),
            });
        }
        if l.backoff_initial_ms == 0 || l.backoff_max_ms < l.backoff_initial_ms {
            p.push(ConfigProblem {
                field: "link.backoff_max_ms".into(),
                message: format!(
                    "need 0 < backoff_initial_ms ({}) <= backoff_max_ms ({})",
                    l.backoff_initial_ms, l.backoff_max_ms
                ),
            });
        }
        for (dev, fs) in [
            ("reader", &self.faults.reader),
            ("servo", &self.faults.servo),
            ("dio", &self.faults.dio),
        ] {
            for (name, v) in [
                ("drop_share", fs.drop_share),
                ("delay_share", fs.delay_share),
                ("corrupt_crc_share", fs.corrupt_crc_share),
                ("exception_share", fs.exception_share),
            ] {
                if !(0.0..=1.0).contains(&v) {
                    p.push(ConfigProblem {
                        field: format!("faults.{dev}.{name}"),
                        message: format!("{v} is outside 0..=1"),
                    });
                }
            }
            if fs.exception_share > 0.0 && fs.exception_code == 0 {
                p.push(ConfigProblem {
                    field: format!("faults.{dev}.exception_code"),
                    message: "0 is not an exception code".into(),
                });
            }
            if fs.offline_exception == Some(0) {
                p.push(ConfigProblem {
                    field: format!("faults.{dev}.offline_exception"),
                    message: "0 is not an exception code".into(),
                });
            }
            for (k, o) in fs.offline.iter().enumerate() {
                if !(o.start_s >= 0.0 && o.duration_s > 0.0) {
                    p.push(ConfigProblem {
                        field: format!("faults.{dev}.offline[{k}]"),
                        message: "need start_s >= 0 and duration_s > 0".into(),
                    });
                }
            }
        }
        p
    }
}

/// Checks a Modbus TCP address: an IP socket address, or `host:port` with a host name and
/// a port in 1..=65535 (IPv6 literals in brackets, `[::1]:502`).
/// The problems of one I/O map: a signal on a point beyond the module's `count` points, or on
/// a point another signal of the map also has. `what` names a point and the points
/// ("input", "discrete inputs").
fn map_problems<'a>(
    p: &mut Vec<ConfigProblem>,
    map: impl Iterator<Item = (&'a str, u16)> + Clone,
    field: &str,
    what: (&str, &str),
    count: u16,
) {
    for (s, n) in map.clone().filter(|&(_, n)| n >= count) {
        p.push(ConfigProblem {
            field: format!("{field}.{s}"),
            message: format!("{} {n} is beyond the module's {count} {}", what.0, what.1),
        });
    }
    let mut seen = BTreeMap::new();
    for (s, n) in map {
        if let Some(o) = seen.insert(n, s) {
            p.push(ConfigProblem {
                field: format!("{field}.{s}"),
                message: format!("{} {n} is also mapped to {o}", what.0),
            });
        }
    }
}

fn check_host_port(address: &str) -> Result<(), String> {
    if let Ok(a) = address.parse::<std::net::SocketAddr>() {
        return if a.port() == 0 {
            Err(format!("{address:?}: port 0 cannot be connected to"))
        } else {
            Ok(())
        };
    }
    let Some((host, port)) = address.rsplit_once(':') else {
        return Err(format!("{address:?} is not host:port"));
    };
    let host_ok = !host.is_empty()
        && host.len() <= 253
        && host.split('.').all(|label| {
            !label.is_empty()
                && label.len() <= 63
                && !label.starts_with('-')
                && !label.ends_with('-')
                && label.chars().all(|c| c.is_ascii_alphanumeric() || c == '-')
        });
    if !host_ok {
        return Err(format!(
            "{address:?}: {host:?} is not a host name or IP address"
        ));
    }
    match port.parse::<u16>() {
        Ok(0) => Err(format!("{address:?}: port 0 cannot be connected to")),
        Ok(_) => Ok(()),
        Err(_) => Err(format!(
            "{address:?}: port {port:?} is not a number in 1..=65535"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_validates_and_round_trips() {
        let c = BusConfig::default();
        assert_eq!(c.validate(), vec![]);
        let text = toml::to_string(&c).unwrap();
        let back = BusConfig::from_toml_str(&text).unwrap();
        assert_eq!(back, c);
        let mut t = toml::Table::new();
        t.insert("other".into(), toml::Value::Integer(1));
        t.insert("bus".into(), toml::Value::try_from(&c).unwrap());
        let station = toml::to_string(&t).unwrap();
        let back = BusConfig::from_toml_str(&station).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn problems_name_the_field() {
        let mut c = BusConfig::default();
        c.lines[0].timeout_ms = 0;
        c.servo.unit = 14; // collides with the reader
        c.dio.line = "nope".into();
        c.io_map.inputs.insert(DigitalInput::EstopOk, 999);
        c.faults.reader.drop_share = 2.0;
        let fields: Vec<String> = c.validate().into_iter().map(|p| p.field).collect();
        for f in [
            "line[0].timeout_ms",
            "servo.unit",
            "dio.line",
            "io_map.inputs.estop_ok",
            "faults.reader.drop_share",
        ] {
            assert!(fields.iter().any(|x| x == f), "{f} missing from {fields:?}");
        }
    }

    #[test]
    fn io_map_points_beyond_the_module_or_shared_are_named() {
        let mut c = BusConfig::default();
        let (inputs, coils) = (c.dio.discrete_input_count, c.dio.coil_count);
        c.io_map.inputs.insert(DigitalInput::EstopOk, inputs);
        let taken = *c
            .io_map
            .inputs
            .keys()
            .find(|&&k| k != DigitalInput::EstopOk && k != DigitalInput::AutoMode)
            .unwrap();
        let point = c.io_map.inputs[&taken];
        c.io_map.inputs.insert(DigitalInput::AutoMode, point);
        let first = *c.io_map.outputs.keys().next().unwrap();
        c.io_map.outputs.insert(first, coils + 3);
        let last = *c.io_map.outputs.keys().last().unwrap();
        let shared = c.io_map.outputs[&last];
        let other = *c.io_map.outputs.keys().nth(1).unwrap();
        c.io_map.outputs.insert(other, shared);
        let got: Vec<(String, String)> = c
            .validate()
            .into_iter()
            .map(|p| (p.field, p.message))
            .collect();
        let want = [
            (
                "io_map.inputs.estop_ok".to_string(),
                format!("input {inputs} is beyond the module's {inputs} discrete inputs"),
            ),
            (
                format!("io_map.outputs.{}", first.name()),
                format!("coil {} is beyond the module's {coils} coils", coils + 3),
            ),
            (
                format!("io_map.outputs.{}", last.name()),
                format!("coil {shared} is also mapped to {}", other.name()),
            ),
        ];
        for w in &want {
            assert!(got.contains(w), "{w:?} missing from {got:?}");
        }
        // Auto mode on another signal's input: the later of the two in the map's order
        // is named, with the earlier.
        let (a, b) = (DigitalInput::AutoMode, taken);
        let (later, earlier) = if a > b {
            (a.name(), b.name())
        } else {
            (b.name(), a.name())
        };
        let clash = (
            format!("io_map.inputs.{later}"),
            format!("input {point} is also mapped to {earlier}"),
        );
        assert!(got.contains(&clash), "{clash:?} missing from {got:?}");
    }

    #[test]
    fn tcp_addresses_are_parsed() {
        for ok in [
            "127.0.0.1:502",
            "[::1]:1502",
            "plc-gw.local:502",
            "gateway:1",
        ] {
            assert_eq!(check_host_port(ok), Ok(()), "{ok}");
        }
        for bad in [
            "localhost:99999",
            "localhost",
            ":502",
            "host:",
            "host:port",
            "127.0.0.1:0",
            "a b:502",
            "::1:502",
            "host:-1",
        ] {
            assert!(check_host_port(bad).is_err(), "{bad} accepted");
        }
    }

    #[test]
    fn shared_inputs_ports_and_long_guards_are_refused() {
        let mut c = BusConfig::default();
        c.io_map.inputs.insert(DigitalInput::AutoMode, 0);
        c.lines[0].late_guard_ms = 9_000_000_000_000_000;
        let mut second = c.lines[0].clone();
        second.name = "other".into();
        c.lines.push(second);
        let tcp = |name: &str, address: &str| LineConfig {
            name: name.into(),
            transport: Transport::Tcp {
                address: address.into(),
            },
            timeout_ms: 50,
            retries: 1,
            late_guard_ms: 0,
        };
        c.lines.push(tcp("gw1", "10.0.0.5:502"));
        c.lines.push(tcp("gw2", "10.0.0.5:502"));
        c.lines.push(tcp("gw3", "10.0.0.5:503"));
        let p = c.validate();
        let find = |f: &str| p.iter().find(|x| x.field == f).map(|x| x.message.clone());
        // The later signal in the map's order is the one reported.
        assert_eq!(
            find("io_map.inputs.auto_mode").as_deref(),
            Some("input 0 is also mapped to estop_ok"),
            "{p:?}"
        );
        assert!(find("line[0].late_guard_ms").is_some(), "{p:?}");
        assert_eq!(
            find("line[1].path").as_deref(),
            Some("\"/dev/ttyUSB0\" is also used by line[0] (\"rs485\")"),
            "{p:?}"
        );
        assert!(find("line[3].address").is_some(), "{p:?}");
        assert!(find("line[4].address").is_none(), "{p:?}");
        assert!(find("line[2].address").is_none(), "{p:?}");
    }

    #[test]
    fn unknown_fields_are_rejected() {
        let mut text = toml::to_string(&BusConfig::default()).unwrap();
        text = text.replacen("timeout_ms", "timeout_s = 1\ntimeout_ms", 1);
        let e = BusConfig::from_toml_str(&text).unwrap_err();
        assert!(e.contains("timeout_s"), "{e}");
    }

    #[test]
    fn silence_follows_the_baud_rate() {
        let mut t = BusConfig::default().lines[0].transport.clone();
        assert_eq!(t.silence_us(), 1750);
        if let Transport::Rtu { baud, .. } = &mut t {
            *baud = 9600;
        }
        // 3.5 chars × 10 bits / 9600 baud = 3.646 ms.
        assert_eq!(t.silence_us(), 3646);
    }
}
