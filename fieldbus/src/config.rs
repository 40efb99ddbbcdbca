//! The `[bus]` configuration: serial lines and TCP connections, the devices on them with their
//! register maps, the mapping of named signals to the I/O module, back-off and the simulator's
//! fault injection. Every field carries its unit in its name; a parse error names its line,
//! column and field, and `validate()` names the field of every problem it finds.

use crate::error::{ConfigParseError, ConfigProblem};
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
/// (`"rtu"` or `"tcp"`) selects the transport's fields. It is read key by key
/// ([`LineVisitor`]), so that every error keeps its place in the text: serde's internally
/// tagged enums buffer the table and lose toml's spans, and every error inside any line was
/// put at the first `[[bus.line]]` header. A key of the other transport (a `baud` on a tcp
/// line) is kept by name in `other_transport_keys` and refused by [`BusConfig::validate`],
/// which names the key's path, so the station file's check places it at the key.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(into = "LineSpec")]
pub struct LineConfig {
    /// Name the devices refer to.
    pub name: String,
    /// The transport.
    pub transport: Transport,
    /// Time allowed for the answer to one request, ms. On a serial line at least the
    /// longest exchange's time on the wire (request, silence and answer; `validate()`
    /// refuses less).
    pub timeout_ms: u64,
    /// Further attempts after a failed one (timeouts, CRC errors, mismatches; not exceptions).
    pub retries: u32,
    /// Quiet time required on the line after a failed attempt before the next request, so a
    /// late answer is discarded instead of being taken for the next request's, ms. 0 = the
    /// timeout.
    #[serde(default)]
    pub late_guard_ms: u64,
    /// Keys of the other transport the line was written with (`baud` on a tcp line, in the
    /// order read), their values unused: [`BusConfig::validate`] refuses each. Not written
    /// back (a line's TOML form has its own transport's keys only).
    pub other_transport_keys: Vec<String>,
}

/// Parity of a serial line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Parity {
    None,
    Even,
    Odd,
}

/// The flat TOML form of a line, as written (read by [`LineVisitor`]).
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "transport", rename_all = "snake_case")]
enum LineSpec {
    Rtu {
        name: String,
        path: String,
        baud: u32,
        parity: Parity,
        stop_bits: u8,
        data_bits: u8,
        inter_frame_silence_us: u64,
        timeout_ms: u64,
        retries: u32,
        late_guard_ms: u64,
    },
    Tcp {
        name: String,
        address: String,
        timeout_ms: u64,
        retries: u32,
        late_guard_ms: u64,
    },
}

/// The `transport` of a line, read as a plain value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
enum TransportKind {
    Rtu,
    Tcp,
}

impl TransportKind {
    /// "an rtu", "a tcp".
    fn article(self) -> &'static str {
        match self {
            TransportKind::Rtu => "an rtu",
            TransportKind::Tcp => "a tcp",
        }
    }

    /// The keys only this transport has.
    fn keys(self) -> &'static [&'static str] {
        match self {
            TransportKind::Rtu => RTU_KEYS,
            TransportKind::Tcp => TCP_KEYS,
        }
    }

    /// The transport whose key `key` is, if it is one's own.
    fn of_key(key: &str) -> Option<TransportKind> {
        if RTU_KEYS.contains(&key) {
            Some(TransportKind::Rtu)
        } else if TCP_KEYS.contains(&key) {
            Some(TransportKind::Tcp)
        } else {
            None
        }
    }
}

/// The keys every line has.
const LINE_KEYS: &[&str] = &[
    "name",
    "transport",
    "timeout_ms",
    "retries",
    "late_guard_ms",
];
/// The keys of a `transport = "rtu"` line only (the station file's check uses them too).
pub const RTU_KEYS: &[&str] = &[
    "path",
    "baud",
    "parity",
    "stop_bits",
    "data_bits",
    "inter_frame_silence_us",
];
const TCP_KEYS: &[&str] = &["address"];

/// A seed that refuses the value it is given with `message`: toml puts the error at that
/// value (its line, column and key), as it does a value of the wrong type.
struct Refuse(String);

impl<'de> serde::de::DeserializeSeed<'de> for Refuse {
    type Value = ();
    fn deserialize<D: serde::Deserializer<'de>>(self, _: D) -> Result<(), D::Error> {
        Err(serde::de::Error::custom(self.0))
    }
}

/// Reads a line's table key by key: each value with its own type (an error is placed at the
/// value), a missing key at the line's header. A key of the other transport is kept by name
/// for [`BusConfig::validate`], which refuses it at the key: toml hands the keys over
/// sorted, so `transport` comes after every transport's own key, and an error raised here
/// once the transport is known could only be placed at `transport`'s value (a visitor
/// cannot give an error a span of its own).
struct LineVisitor;

impl<'de> serde::de::Visitor<'de> for LineVisitor {
    type Value = LineConfig;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a [[bus.line]] table")
    }

    fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<LineConfig, A::Error> {
        use serde::de::Error;
        let mut transport: Option<TransportKind> = None;
        // Every transport's own keys, with their transport, as read.
        let mut own_keys: Vec<(TransportKind, String)> = Vec::new();
        let (mut name, mut timeout_ms, mut retries, mut late_guard_ms) = (None, None, None, None);
        let (mut path, mut baud, mut parity, mut stop_bits) = (None, None, None, None);
        let (mut data_bits, mut silence, mut address) = (None, None, None);
        while let Some(key) = map.next_key::<String>()? {
            if let Some(k) = TransportKind::of_key(&key) {
                own_keys.push((k, key.clone()));
            }
            match key.as_str() {
                "transport" => transport = Some(map.next_value::<TransportKind>()?),
                "name" => name = Some(map.next_value::<String>()?),
                "timeout_ms" => timeout_ms = Some(map.next_value::<u64>()?),
                "retries" => retries = Some(map.next_value::<u32>()?),
                "late_guard_ms" => late_guard_ms = Some(map.next_value::<u64>()?),
                "path" => path = Some(map.next_value::<String>()?),
                "baud" => baud = Some(map.next_value::<u32>()?),
                "parity" => parity = Some(map.next_value::<Parity>()?),
                "stop_bits" => stop_bits = Some(map.next_value::<u8>()?),
                "data_bits" => data_bits = Some(map.next_value::<u8>()?),
                "inter_frame_silence_us" => silence = Some(map.next_value::<u64>()?),
                "address" => address = Some(map.next_value::<String>()?),
                _ => {
                    let expected = match transport {
                        Some(t) => fields_of(t),
                        None => format!(
                            "{}, and for an rtu line {}, for a tcp line {}",
                            quoted(LINE_KEYS),
                            quoted(RTU_KEYS),
                            quoted(TCP_KEYS)
                        ),
                    };
                    map.next_value_seed(Refuse(format!(
                        "unknown field `{key}`, expected {expected}"
                    )))?;
                }
            }
        }
        // Errors from here on are put at the line's header: the key is missing.
        let Some(t) = transport else {
            return Err(A::Error::custom(
                "missing field `transport` (\"rtu\" for a serial line, \"tcp\" for Modbus TCP)",
            ));
        };
        let missing = |key: &str| {
            A::Error::custom(format!(
                "missing field `{key}` ({} line has {})",
                t.article(),
                fields_of(t)
            ))
        };
        let name = name.ok_or_else(|| missing("name"))?;
        let timeout_ms = timeout_ms.ok_or_else(|| missing("timeout_ms"))?;
        let retries = retries.ok_or_else(|| missing("retries"))?;
        let transport = match t {
            TransportKind::Rtu => Transport::Rtu {
                path: path.ok_or_else(|| missing("path"))?,
                baud: baud.ok_or_else(|| missing("baud"))?,
                parity: parity.ok_or_else(|| missing("parity"))?,
                stop_bits: stop_bits.ok_or_else(|| missing("stop_bits"))?,
                data_bits: data_bits.unwrap_or_else(default_data_bits),
                inter_frame_silence_us: silence.unwrap_or(0),
            },
            TransportKind::Tcp => Transport::Tcp {
                address: address.ok_or_else(|| missing("address"))?,
            },
        };
        Ok(LineConfig {
            name,
            transport,
            timeout_ms,
            retries,
            late_guard_ms: late_guard_ms.unwrap_or(0),
            other_transport_keys: own_keys
                .into_iter()
                .filter(|(k, _)| *k != t)
                .map(|(_, key)| key)
                .collect(),
        })
    }
}

/// `a`, `b` and `c`.
fn quoted(keys: &[&str]) -> String {
    let q: Vec<String> = keys.iter().map(|k| format!("`{k}`")).collect();
    match q.split_last() {
        Some((last, rest)) if !rest.is_empty() => format!("{} and {last}", rest.join(", ")),
        _ => q.concat(),
    }
}

/// The keys of a line of transport `t`, for a message.
fn fields_of(t: TransportKind) -> String {
    let all: Vec<&str> = LINE_KEYS.iter().chain(t.keys()).copied().collect();
    quoted(&all)
}

impl<'de> Deserialize<'de> for LineConfig {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_map(LineVisitor)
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
            other_transport_keys: _,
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
    /// Bits of one character on an RTU line (start, data, parity, stop); 0 for TCP.
    pub fn char_bits(&self) -> u32 {
        match self {
            Transport::Rtu {
                parity,
                stop_bits,
                data_bits,
                ..
            } => {
                1 + u32::from(*data_bits)
                    + u32::from(*stop_bits)
                    + u32::from(*parity != Parity::None)
            }
            Transport::Tcp { .. } => 0,
        }
    }

    /// The RTU inter-frame silence in µs (0 for TCP).
    pub fn silence_us(&self) -> u64 {
        match self {
            Transport::Rtu {
                baud,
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
                let bits = u64::from(self.char_bits());
                // 3.5 characters, rounded up.
                (35 * bits * 1_000_000).div_ceil(10 * u64::from(*baud))
            }
            Transport::Tcp { .. } => 0,
        }
    }
}

/// Signal-to-module mapping: input name → discrete input number, output name → coil number
/// (both relative to the module's `discrete_inputs_start` / `coils_start`).
///
/// Every input must be mapped or listed in `unwired`: an input the master does not read
/// reads false for ever, so a forgotten `upper_limit` would silently disable the
/// over-travel halt. Only the inputs a real station may lack can be unwired
/// ([`input_may_be_unwired`]); the lamps may be left out, and `servo_enable` too when the
/// drive's enable register carries it (`servo.enable_from_output`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IoMap {
    pub inputs: BTreeMap<DigitalInput, u16>,
    pub outputs: BTreeMap<DigitalOutput, u16>,
    /// Inputs the station has no wire for, left out of `inputs` on purpose (they read false).
    #[serde(default, skip_serializing_if = "BTreeSet::is_empty")]
    pub unwired: BTreeSet<DigitalInput>,
}

/// What an input is for (as a missing one is reported), and why a station may have none of
/// it (`None`: every station must wire it).
pub fn input_role(s: DigitalInput) -> (&'static str, Option<&'static str>) {
    match s {
        DigitalInput::EstopOk => (
            "the emergency-stop chain (normally closed: unread, the station stays stopped)",
            None,
        ),
        DigitalInput::AutoMode => (
            "the mode selector (unread, the station never runs in automatic)",
            None,
        ),
        DigitalInput::AnimalAtEntrance => (
            "the entrance sensor whose rising edge starts a feed",
            Some("a station that takes tags without it (acquisition.require_presence = false)"),
        ),
        DigitalInput::BinHasFeed => (
            "the bin level sensor (unread, the bin reads empty and no feed starts; a station \
             without one wires the input closed)",
            None,
        ),
        DigitalInput::UpperLimit => (
            "the baffle's upper travel limit (unread, the over-travel halt never fires)",
            None,
        ),
        DigitalInput::HomeSwitch => (
            "the baffle's home switch (the reference run and the check that the baffle closed)",
            None,
        ),
        DigitalInput::ResetButton => (
            "the manual reset push button",
            Some("a station reset from the touch panel only"),
        ),
        DigitalInput::JogUp => (
            "the maintenance jog-up push button",
            Some("a station jogged from the touch panel only"),
        ),
        DigitalInput::JogDown => (
            "the maintenance jog-down push button",
            Some("a station jogged from the touch panel only"),
        ),
    }
}

/// Whether an input may be listed in `[bus.io_map] unwired`.
pub fn input_may_be_unwired(s: DigitalInput) -> bool {
    input_role(s).1.is_some()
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
            unwired: BTreeSet::new(),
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
    /// Share of answers sent with a corrupted CRC (RTU only: `validate()` refuses it for a
    /// device on a TCP line), 0..1.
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
    /// The load cell (`[bus.scale]`; ignored without one).
    pub scale: FaultSpec,
}

impl Default for FaultConfig {
    fn default() -> Self {
        FaultConfig {
            seed: 1,
            reader: FaultSpec::default(),
            servo: FaultSpec::default(),
            dio: FaultSpec::default(),
            scale: FaultSpec::default(),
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
                other_transport_keys: Vec::new(),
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
    /// file: if the text has a top-level `bus` key, its table is used and the rest of the
    /// file is not looked at). A problem is reported with its line, column and field
    /// (`line 41, column 14: bus.servo.word_order: unknown variant ...`); the values are
    /// checked by [`BusConfig::validate`].
    pub fn from_toml_str(text: &str) -> Result<BusConfig, ConfigParseError> {
        /// A station file: only its `bus` table is read.
        #[derive(Deserialize)]
        struct Station {
            bus: BusConfig,
        }
        let located = |e: toml::de::Error| located_parse_error(text, &e);
        // Deserialized from the text itself, not from a parsed table, so that every error
        // keeps its place in the text.
        let value: toml::Table = toml::from_str(text).map_err(located)?;
        if value.contains_key("bus") {
            toml::from_str::<Station>(text)
                .map(|s| s.bus)
                .map_err(located)
        } else {
            toml::from_str::<BusConfig>(text).map_err(located)
        }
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
            // A key of the other transport (a `baud` on a tcp line) configures nothing.
            let t = match l.transport {
                Transport::Rtu { .. } => TransportKind::Rtu,
                Transport::Tcp { .. } => TransportKind::Tcp,
            };
            for key in &l.other_transport_keys {
                let of = TransportKind::of_key(key).map_or("another", TransportKind::article);
                bad(
                    f(key),
                    format!(
                        "`{key}` is a field of {of} line; this is {} line, which has {}",
                        t.article(),
                        fields_of(t)
                    ),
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
                    } else if l.timeout_ms > 0
                        && let Some(x) = self.longest_exchange(&l.name)
                    {
                        // A time-out shorter than the longest exchange's time on the wire
                        // fails that exchange every time, however healthy the device.
                        let char_us = 1e6 * l.transport.char_bits() as f64 / f64::from(*baud);
                        let silence_us = l.transport.silence_us() as f64;
                        let wire_us = (x.request + x.answer) as f64 * char_us + silence_us;
                        if (l.timeout_ms as f64) * 1000.0 < wire_us {
                            bad(
                                f("timeout_ms"),
                                format!(
                                    "{} ms is shorter than the {}'s {} on the wire at {baud} \
                                     baud: {} + {} bytes of {} bits and the {:.1} ms silence \
                                     between them take {:.1} ms",
                                    l.timeout_ms,
                                    x.device,
                                    x.what,
                                    x.request,
                                    x.answer,
                                    l.transport.char_bits(),
                                    silence_us / 1000.0,
                                    wire_us / 1000.0
                                ),
                            );
                        }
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
            let on = self.line(line);
            if on.is_none() {
                bad(format!("{dev}.line"), format!("no line named {line:?}"));
            }
            // On a serial line 0 is the broadcast address (no device answers it) and
            // 248..=255 are reserved. A Modbus TCP device addressed by its IP takes 255 (the
            // Modbus TCP guide's recommendation) or 0; 248..=254 stay reserved.
            match on.map(|l| &l.transport) {
                Some(Transport::Tcp { .. }) => {
                    if matches!(unit, 248..=254) {
                        bad(
                            format!("{dev}.unit"),
                            format!("{unit} is outside 0..=247 and 255 (Modbus TCP)"),
                        );
                    }
                }
                _ => {
                    if *unit == 0 || *unit > 247 {
                        bad(
                            format!("{dev}.unit"),
                            format!(
                                "{unit} is outside 1..=247 (a serial line{})",
                                if *unit == 0 { ": 0 is broadcast" } else { "" }
                            ),
                        );
                    }
                }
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
        self.wiring_problems(&mut p);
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
        // The line each simulated device's faults apply to: a TCP line's frames have no CRC
        // to corrupt (the simulator answered such a fault intact and counted it corrupted),
        // as `simulate --corrupt-crc-share` with `--tcp` is refused. The scale's faults are
        // ignored without a scale.
        let tcp_line = |line: &str| {
            self.line(line)
                .filter(|l| matches!(l.transport, Transport::Tcp { .. }))
                .map(|l| l.name.clone())
        };
        let on_tcp = [
            tcp_line(&self.reader.line),
            tcp_line(&self.servo.line),
            tcp_line(&self.dio.line),
            self.scale.as_ref().and_then(|s| tcp_line(&s.line)),
        ];
        for ((dev, fs), tcp) in [
            ("reader", &self.faults.reader),
            ("servo", &self.faults.servo),
            ("dio", &self.faults.dio),
            ("scale", &self.faults.scale),
        ]
        .into_iter()
        .zip(on_tcp)
        {
            if let Some(line) = tcp
                && fs.corrupt_crc_share != 0.0
            {
                p.push(ConfigProblem {
                    field: format!("faults.{dev}.corrupt_crc_share"),
                    message: format!(
                        "{}, but the {dev} is on line {line:?}, a Modbus TCP line: TCP frames \
                         carry no CRC to corrupt (an rtu line's only, as `simulate \
                         --corrupt-crc-share` is refused with --tcp); remove it or set it to 0",
                        fs.corrupt_crc_share
                    ),
                });
            }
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

/// One exchange of the bus masters: request and answer lengths in RTU bytes (address, PDU
/// and CRC).
#[derive(Debug, Clone, PartialEq, Eq)]
struct Exchange {
    device: &'static str,
    what: &'static str,
    request: usize,
    answer: usize,
}

impl BusConfig {
    /// The longest exchange (request and answer together) the masters make on a line.
    fn longest_exchange(&self, line: &str) -> Option<Exchange> {
        let read_words = |device, what, n: usize| Exchange {
            device,
            what,
            request: 8,
            answer: 5 + 2 * n,
        };
        let mut x = Vec::new();
        if self.reader.line == line {
            let n = usize::from(self.reader.poll_block().1);
            x.push(read_words("reader", "block read", n));
        }
        if self.servo.line == line {
            let n = crate::regmap::SERVO_COMMAND_FIELDS.len();
            x.push(Exchange {
                device: "servo",
                what: "command write (function 16)",
                request: 9 + 2 * n,
                answer: 8,
            });
            let n = crate::regmap::SERVO_FEEDBACK_FIELDS.len();
            x.push(read_words("servo", "feedback read", n));
        }
        if self.dio.line == line {
            let bytes = |n: Option<u16>| usize::from(n.map_or(1, |c| c + 1)).div_ceil(8);
            x.push(Exchange {
                device: "dio",
                what: "input read (function 2)",
                request: 8,
                answer: 5 + bytes(self.io_map.inputs.values().copied().max()),
            });
            x.push(Exchange {
                device: "dio",
                what: "coil write (function 15)",
                request: 9 + bytes(self.io_map.outputs.values().copied().max()),
                answer: 8,
            });
        }
        if self.scale.as_ref().is_some_and(|s| s.line == line) {
            let n = crate::regmap::SCALE_FIELDS.len();
            x.push(read_words("scale", "read", n));
        }
        x.into_iter().max_by_key(|e| e.request + e.answer)
    }

    /// Signals the station needs but the map leaves out: every input must be mapped or,
    /// when a station may lack it, listed in `io_map.unwired`; `servo_enable` must be on a
    /// coil when the drive's enable register does not carry it.
    fn wiring_problems(&self, p: &mut Vec<ConfigProblem>) {
        let m = &self.io_map;
        for &s in DigitalInput::ALL {
            let (role, optional) = input_role(s);
            let mapped = m.inputs.get(&s);
            if m.unwired.contains(&s) {
                let message = match (mapped, optional) {
                    (Some(n), _) => {
                        format!("{} is listed as unwired but mapped to input {n}", s.name())
                    }
                    (None, None) => format!(
                        "{} cannot be unwired: it is {role}; map it to a discrete input",
                        s.name()
                    ),
                    (None, Some(_)) => continue,
                };
                p.push(ConfigProblem {
                    field: "io_map.unwired".into(),
                    message,
                });
            } else if mapped.is_none() {
                let message = match optional {
                    None => format!(
                        "{} is not mapped: it is {role}; map it to a discrete input",
                        s.name()
                    ),
                    Some(when) => format!(
                        "{} is not mapped: it is {role}; map it to a discrete input, or list it \
                         in io_map.unwired for {when}",
                        s.name()
                    ),
                };
                p.push(ConfigProblem {
                    field: "io_map.inputs".into(),
                    message,
                });
            }
        }
        if !self.servo.enable_from_output && !m.outputs.contains_key(&DigitalOutput::ServoEnable) {
            p.push(ConfigProblem {
                field: "io_map.outputs".into(),
                message: "servo_enable is not mapped and servo.enable_from_output is false: \
                          nothing would switch the drive's power stage (not even off at an \
                          emergency stop); map it to a coil or set enable_from_output = true"
                    .into(),
            });
        }
    }
}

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

/// A TOML error with its line, column and field.
fn located_parse_error(text: &str, e: &toml::de::Error) -> ConfigParseError {
    // toml's message carries no location (its `Display` adds one, and a source excerpt).
    let message = e.message().trim().to_string();
    let Some(span) = e.span() else {
        return ConfigParseError::Unlocated { message };
    };
    let at = toml_error_location(text, span.start);
    ConfigParseError::Invalid {
        line: at.line,
        column: at.column,
        field: at.field,
        message,
    }
}

// Where a byte offset of a TOML text is: shared with the rate table's reader, in the
// lowest crate both link.
pub use rates::toml_place::{TomlLocation, toml_line_column, toml_location};

/// Where a TOML error at byte `at` is: as [`toml_location`], but at the header of an array
/// of tables' element the element is named (`bus.line[1]`), not the array. toml spans each
/// element at its own header, and the array at its first: an error there may be the
/// array's (a buffered table, e.g. an internally tagged `[[plant.script]]`, is reported at
/// the array), so the first header keeps the array's name, except for `[[bus.line]]`,
/// which is read key by key ([`LineVisitor`]) and puts only a key it lacks there.
pub fn toml_error_location(text: &str, at: usize) -> TomlLocation {
    let mut loc = toml_location(text, at);
    let at = at.min(text.len());
    let line_start = text.as_bytes()[..at]
        .iter()
        .rposition(|&b| b == b'\n')
        .map_or(0, |i| i + 1);
    if text[line_start..].trim_start().starts_with("[[") {
        let element = rates::toml_place::field_at(text, line_start);
        let line = matches!(loc.field.as_str(), "bus.line" | "line");
        if line || !element.ends_with("[0]") {
            loc.field = element;
        }
    }
    loc
}

/// Checks a Modbus TCP address: an IP socket address, or `host:port` with a host name and
/// a port in 1..=65535 (IPv6 literals in brackets, `[::1]:502`).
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

    /// The old `validate()` checked only the points' range and duplicates: an input left out
    /// of `io_map.inputs` was accepted (it reads false for ever: without `upper_limit` the
    /// over-travel halt never fires), and so was a `servo_enable` on no coil with the
    /// drive's register not carrying it. Now each is refused, naming the signal and its
    /// use; an input a station may lack is accepted only when listed in `unwired`.
    #[test]
    fn every_input_must_be_mapped_or_explicitly_unwired() {
        let problems = |c: &BusConfig| -> Vec<(String, String)> {
            c.validate()
                .into_iter()
                .map(|p| (p.field, p.message))
                .collect()
        };
        for &s in DigitalInput::ALL {
            let mut c = BusConfig::default();
            c.io_map.inputs.remove(&s);
            let got = problems(&c);
            assert_eq!(got.len(), 1, "{s:?}: {got:?}");
            let (field, message) = &got[0];
            assert_eq!(field, "io_map.inputs", "{s:?}");
            assert!(
                message.starts_with(&format!("{} is not mapped: it is ", s.name()))
                    && message.contains(input_role(s).0),
                "{s:?}: {message}"
            );
            c.io_map.unwired.insert(s);
            let got = problems(&c);
            if input_may_be_unwired(s) {
                assert_eq!(got, vec![], "{s:?}");
            } else {
                assert_eq!(
                    got,
                    vec![(
                        "io_map.unwired".to_string(),
                        format!(
                            "{} cannot be unwired: it is {}; map it to a discrete input",
                            s.name(),
                            input_role(s).0
                        )
                    )],
                    "{s:?}"
                );
            }
        }
        let mut c = BusConfig::default();
        c.io_map.inputs.remove(&DigitalInput::UpperLimit);
        assert_eq!(
            problems(&c),
            vec![(
                "io_map.inputs".to_string(),
                "upper_limit is not mapped: it is the baffle's upper travel limit (unread, the \
                 over-travel halt never fires); map it to a discrete input"
                    .to_string()
            )]
        );
        // The station's optional inputs, and a contradiction.
        let unwired = [
            DigitalInput::AnimalAtEntrance,
            DigitalInput::ResetButton,
            DigitalInput::JogUp,
            DigitalInput::JogDown,
        ];
        assert_eq!(
            DigitalInput::ALL
                .iter()
                .copied()
                .filter(|&s| input_may_be_unwired(s))
                .collect::<Vec<_>>(),
            unwired
        );
        let mut c = BusConfig::default();
        c.io_map.unwired.insert(DigitalInput::JogUp);
        assert_eq!(
            problems(&c),
            vec![(
                "io_map.unwired".to_string(),
                "jog_up is listed as unwired but mapped to input 7".to_string()
            )]
        );
        // The unwired list round-trips through TOML.
        c.io_map.inputs.remove(&DigitalInput::JogUp);
        let back = BusConfig::from_toml_str(&toml::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
        // The drive's enable: on a coil, through its register, or both; never on neither.
        let mut c = BusConfig::default();
        c.io_map.outputs.remove(&DigitalOutput::ServoEnable);
        assert_eq!(problems(&c), vec![]);
        c.servo.enable_from_output = false;
        let got = problems(&c);
        assert!(
            got.len() == 1
                && got[0].0 == "io_map.outputs"
                && got[0].1.starts_with("servo_enable is not mapped"),
            "{got:?}"
        );
        c.io_map.outputs.insert(DigitalOutput::ServoEnable, 3);
        assert_eq!(problems(&c), vec![]);
        // The lamps are indications only.
        let mut c = BusConfig::default();
        c.io_map.outputs.remove(&DigitalOutput::FaultLamp);
        assert_eq!(problems(&c), vec![]);
    }

    /// A CRC-corruption share for a device on a Modbus TCP line is refused at that device's
    /// share, naming the line; on an rtu line, and for the scale's faults without a scale, it
    /// is accepted. With two lines only the devices on the TCP one are refused. The old
    /// check accepted it on TCP, where the simulator answered intact.
    #[test]
    fn a_crc_corruption_share_on_a_tcp_line_is_refused() {
        let crc = |c: &BusConfig| -> Vec<(String, String)> {
            c.validate()
                .into_iter()
                .filter(|p| p.field.ends_with("corrupt_crc_share"))
                .map(|p| (p.field, p.message))
                .collect()
        };
        let mut c = BusConfig::default();
        c.faults.servo.corrupt_crc_share = 0.2;
        c.faults.scale.corrupt_crc_share = 0.5;
        assert_eq!(crc(&c), vec![]);
        c.lines[0].transport = Transport::Tcp {
            address: "10.0.0.5:502".into(),
        };
        let got = crc(&c);
        assert_eq!(got.len(), 1, "{got:?}");
        assert_eq!(got[0].0, "faults.servo.corrupt_crc_share");
        assert!(
            got[0]
                .1
                .starts_with("0.2, but the servo is on line \"rs485\", a Modbus TCP line")
                && got[0].1.contains("no CRC"),
            "{}",
            got[0].1
        );
        // The reader and the dio on an rtu line of their own, the servo and scale on TCP.
        let mut rtu = BusConfig::default().lines[0].clone();
        rtu.name = "serial".into();
        c.lines.push(rtu);
        c.reader.line = "serial".into();
        c.dio.line = "serial".into();
        c.faults.reader.corrupt_crc_share = 0.1;
        c.faults.dio.corrupt_crc_share = 0.1;
        c.scale = Some(crate::regmap::ScaleMap::default());
        c.scale.as_mut().unwrap().line = "rs485".into();
        let fields: Vec<String> = crc(&c).into_iter().map(|(f, _)| f).collect();
        assert_eq!(
            fields,
            [
                "faults.servo.corrupt_crc_share",
                "faults.scale.corrupt_crc_share"
            ]
        );
        c.faults.servo.corrupt_crc_share = 0.0;
        c.faults.scale.corrupt_crc_share = 0.0;
        assert_eq!(crc(&c), vec![]);
    }

    /// The old check refused unit 0 and 248..=255 on every line, though a Modbus TCP device
    /// addressed by its IP takes 255 (the Modbus TCP guide's recommendation) or 0. They are
    /// accepted on TCP lines; a serial line keeps 1..=247 (0 is its broadcast address).
    #[test]
    fn tcp_lines_take_unit_0_and_255() {
        let mut c = BusConfig::default();
        let unit_problems = |c: &BusConfig| -> Vec<(String, String)> {
            c.validate()
                .into_iter()
                .filter(|p| p.field.ends_with(".unit"))
                .map(|p| (p.field, p.message))
                .collect()
        };
        c.servo.unit = 0;
        c.dio.unit = 255;
        assert_eq!(
            unit_problems(&c),
            vec![
                (
                    "servo.unit".to_string(),
                    "0 is outside 1..=247 (a serial line: 0 is broadcast)".to_string()
                ),
                (
                    "dio.unit".to_string(),
                    "255 is outside 1..=247 (a serial line)".to_string()
                ),
            ]
        );
        c.lines[0].transport = Transport::Tcp {
            address: "10.0.0.5:502".into(),
        };
        assert_eq!(unit_problems(&c), vec![]);
        c.reader.unit = 250;
        assert_eq!(
            unit_problems(&c),
            vec![(
                "reader.unit".to_string(),
                "250 is outside 0..=247 and 255 (Modbus TCP)".to_string()
            )]
        );
        // Two devices on one TCP connection still need units of their own.
        c.reader.unit = 255;
        assert_eq!(
            unit_problems(&c),
            vec![(
                "dio.unit".to_string(),
                "unit 255 is also used by reader on line \"rs485\"".to_string()
            )]
        );
    }

    /// The old `validate()` took any `timeout_ms` from 1 ms: at 1200 baud a 250 ms time-out
    /// fails the drive's command write every time (25 + 8 bytes of 10 bits are 275 ms on
    /// the wire, 304 ms with the silence between request and answer). Such a time-out is
    /// refused with the numbers; the longest exchange decides, on each line its own devices.
    #[test]
    fn a_timeout_shorter_than_the_longest_exchange_on_the_wire_is_refused() {
        let mut c = BusConfig::default();
        let set = |c: &mut BusConfig, b: u32, parity: Parity, stop: u8| {
            if let Transport::Rtu {
                baud,
                parity: p,
                stop_bits,
                ..
            } = &mut c.lines[0].transport
            {
                *baud = b;
                *p = parity;
                *stop_bits = stop;
            }
        };
        let timeout_problems = |c: &BusConfig| -> Vec<String> {
            c.validate()
                .into_iter()
                .filter(|p| p.field == "line[0].timeout_ms")
                .map(|p| p.message)
                .collect()
        };
        set(&mut c, 1200, Parity::None, 1);
        c.lines[0].timeout_ms = 250;
        assert_eq!(
            timeout_problems(&c),
            vec![
                "250 ms is shorter than the servo's command write (function 16) on the wire at \
                 1200 baud: 25 + 8 bytes of 10 bits and the 29.2 ms silence between them take \
                 304.2 ms"
                    .to_string()
            ]
        );
        c.lines[0].timeout_ms = 305;
        assert_eq!(timeout_problems(&c), Vec::<String>::new());
        // 8E2: 12 bits a character.
        set(&mut c, 1200, Parity::Even, 2);
        let p = timeout_problems(&c);
        assert!(
            p.len() == 1 && p[0].contains("of 12 bits") && p[0].ends_with("take 365.0 ms"),
            "{p:?}"
        );
        // The default line (115200 baud, 50 ms) is far from it; 1 ms is not.
        let mut c = BusConfig::default();
        assert_eq!(timeout_problems(&c), Vec::<String>::new());
        c.lines[0].timeout_ms = 1;
        let p = timeout_problems(&c);
        assert!(
            p.len() == 1 && p[0].contains("servo's command write"),
            "{p:?}"
        );
        // Without the drive on the line, its command write does not count: the reader's
        // block read (8 + 13 bytes) is the longest.
        let mut c = BusConfig::default();
        set(&mut c, 1200, Parity::None, 1);
        c.lines[0].timeout_ms = 250;
        let mut tcp = c.lines[0].clone();
        tcp.name = "gw".into();
        tcp.transport = Transport::Tcp {
            address: "10.0.0.9:502".into(),
        };
        c.lines.push(tcp);
        c.servo.line = "gw".into();
        c.dio.line = "gw".into();
        assert_eq!(timeout_problems(&c), Vec::<String>::new());
        c.lines[0].timeout_ms = 200;
        assert_eq!(
            timeout_problems(&c),
            vec![
                "200 ms is shorter than the reader's block read on the wire at 1200 baud: \
                 8 + 13 bytes of 10 bits and the 29.2 ms silence between them take 204.2 ms"
                    .to_string()
            ]
        );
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
            other_transport_keys: Vec::new(),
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

    /// `word_order` of the drive and the load cell. The old maps had no such field
    /// (`word_order = "low_first"` was refused as an unknown field, and a parse error named
    /// no line: the section was deserialized from a parsed table, which keeps no places).
    /// Now it is `high_first` when absent, `low_first` is taken, and a bad value is refused
    /// with its line, column and field.
    #[test]
    fn word_order_defaults_to_high_first_takes_low_first_and_refuses_others() {
        use crate::regmap::WordOrder;
        let example =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/bus-example.toml"))
                .unwrap();
        // Absent: high word first, for the drive and the load cell.
        let without: String = example
            .lines()
            .filter(|l| !l.starts_with("word_order"))
            .map(|l| format!("{l}\n"))
            .collect();
        assert!(!without.contains("\nword_order"));
        let c = BusConfig::from_toml_str(&without).unwrap();
        assert_eq!(c.servo.word_order, WordOrder::HighFirst);
        assert_eq!(c.scale.as_ref().unwrap().word_order, WordOrder::HighFirst);
        assert_eq!(c.servo, ServoMap::default());
        // Each device its own.
        let with = |servo: &str, scale: &str| {
            without
                .replace(
                    "[bus.servo]\n",
                    &format!("[bus.servo]\nword_order = {servo}\n"),
                )
                .replace(
                    "[bus.scale]\n",
                    &format!("[bus.scale]\nword_order = {scale}\n"),
                )
        };
        let c = BusConfig::from_toml_str(&with("\"low_first\"", "\"high_first\"")).unwrap();
        assert_eq!(c.servo.word_order, WordOrder::LowFirst);
        assert_eq!(c.scale.as_ref().unwrap().word_order, WordOrder::HighFirst);
        assert_eq!(c.validate(), vec![]);
        let c = BusConfig::from_toml_str(&with("\"high_first\"", "\"low_first\"")).unwrap();
        assert_eq!(c.servo.word_order, WordOrder::HighFirst);
        assert_eq!(c.scale.as_ref().unwrap().word_order, WordOrder::LowFirst);
        // It round-trips.
        let back = BusConfig::from_toml_str(&toml::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
        // A bad value: its line, column and field, and the choices.
        let text = with("\"low-first\"", "\"high_first\"");
        let line = text
            .lines()
            .position(|l| l == "word_order = \"low-first\"")
            .unwrap()
            + 1;
        let e = BusConfig::from_toml_str(&text).unwrap_err();
        match &e {
            ConfigParseError::Invalid {
                line: l,
                column,
                field,
                message,
            } => {
                assert_eq!((*l, *column), (line, 14), "{e}");
                assert_eq!(field, "bus.servo.word_order", "{e}");
                assert!(
                    message.contains("low-first")
                        && message.contains("high_first")
                        && message.contains("low_first"),
                    "{e}"
                );
            }
            other => panic!("{other:?}"),
        }
        assert!(
            e.to_string()
                .starts_with(&format!("line {line}, column 14: bus.servo.word_order: ")),
            "{e}"
        );
        // The load cell's, and a value of the wrong type.
        let text = with("\"low_first\"", "2");
        let line = text.lines().position(|l| l == "word_order = 2").unwrap() + 1;
        match BusConfig::from_toml_str(&text).unwrap_err() {
            ConfigParseError::Invalid { line: l, field, .. } => {
                assert_eq!((l, field.as_str()), (line, "bus.scale.word_order"))
            }
            other => panic!("{other:?}"),
        }
        // Through the file: its name too.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bus.toml");
        std::fs::write(&path, with("\"middle\"", "\"low_first\"")).unwrap();
        let e = crate::cli::load_bus_config(&path).unwrap_err().to_string();
        let line = with("\"middle\"", "\"low_first\"")
            .lines()
            .position(|l| l == "word_order = \"middle\"")
            .unwrap()
            + 1;
        assert!(
            e.starts_with(&format!(
                "bus configuration {}: line {line}, column 14: bus.servo.word_order: unknown \
                 variant `middle`",
                path.display()
            )),
            "{e}"
        );
        // A device without 32-bit values has no word order.
        let text = without.replace("[bus.dio]\n", "[bus.dio]\nword_order = \"low_first\"\n");
        let e = BusConfig::from_toml_str(&text).unwrap_err().to_string();
        assert!(
            e.contains("bus.dio.word_order") && e.contains("unknown field"),
            "{e}"
        );
    }

    /// A parse error inside a `[[bus.line]]` names its line, column and field, in the line
    /// it is in: before, every one was put at the first `[[bus.line]]` header as field
    /// `bus.line` (the internally tagged `transport` buffered the table; review 52,
    /// finding 3). In a `[bus]`-only text (no `bus` table around it) the field is named as
    /// written.
    #[test]
    fn parse_errors_in_the_lines_name_the_line_and_field() {
        let mut c = BusConfig::default();
        let mut second = c.lines[0].clone();
        second.name = "other".into();
        c.lines.push(second);
        let text = toml::to_string(&c).unwrap();
        let at = text.rfind("parity = \"none\"").unwrap();
        let bad = format!("{}parity = \"nine\"{}", &text[..at], &text[at + 15..]);
        let line = bad[..at].matches('\n').count() + 1;
        match BusConfig::from_toml_str(&bad).unwrap_err() {
            ConfigParseError::Invalid {
                field,
                message,
                line: l,
                column,
            } => {
                assert_eq!((l, column, field.as_str()), (line, 10, "line[1].parity"));
                assert!(
                    message.contains("nine") && message.contains("none"),
                    "{message}"
                );
            }
            other => panic!("{other:?}"),
        }
        // Where the span is one element's, the element is named.
        let text = "[[bus.line]]\nname = \"a\"\n\n[[bus.line]]\nname = \"b\"\nbaud = 9600\n\
                    [bus.servo]\nunit = 1\n";
        let at = |needle: &str| {
            let i = text.find(needle).unwrap();
            rates::toml_place::field_at(text, text[..i].rfind('\n').map_or(0, |j| j + 1))
        };
        assert_eq!(at("baud"), "bus.line[1].baud");
        assert_eq!(at("name = \"a\""), "bus.line[0].name");
        assert_eq!(at("[[bus.line]]\nname = \"b\""), "bus.line[1]");
        assert_eq!(at("unit"), "bus.servo.unit");
    }

    /// Each kind of error in the second of two lines, at its place: (line, column, field,
    /// what the message says). A missing key is put at its line's header.
    #[test]
    fn every_kind_of_line_error_is_placed_in_its_line() {
        let two = "[[bus.line]]   # the RS-485 line\nname = \"a\"\ntransport = \"rtu\"\n\
                   path = \"/dev/ttyUSB0\"\nbaud = 9600\nparity = \"none\"\nstop_bits = 1\n\
                   timeout_ms = 50\nretries = 2\n\n[[bus.line]]\nname = \"b\"\n\
                   transport = \"tcp\"\naddress = \"127.0.0.1:502\"\ntimeout_ms = 50\n\
                   retries = 2\n";
        // The second line starts at line 11.
        /// (line, column, field) of an error.
        type Place = (usize, usize, &'static str);
        let cases: [(&str, &str, Place, &str); 6] = [
            (
                "retries = 2\n",
                "retires = 2\n",
                (16, 11, "bus.line[1].retires"),
                "unknown field `retires`, expected `name`, `transport`",
            ),
            (
                "timeout_ms = 50\nretries = 2\n",
                "timeout_ms = \"fast\"\nretries = 2\n",
                (15, 14, "bus.line[1].timeout_ms"),
                "invalid type: string \"fast\", expected u64",
            ),
            (
                "transport = \"tcp\"",
                "transport = \"udp\"",
                (13, 13, "bus.line[1].transport"),
                "unknown variant `udp`, expected `rtu` or `tcp`",
            ),
            (
                "address = \"127.0.0.1:502\"\n",
                "",
                (11, 1, "bus.line[1]"),
                "missing field `address` (a tcp line has",
            ),
            (
                "transport = \"tcp\"\n",
                "",
                (11, 1, "bus.line[1]"),
                "missing field `transport`",
            ),
            (
                "name = \"b\"\n",
                "name = 5\n",
                (12, 8, "bus.line[1].name"),
                "invalid type: integer `5`, expected a string",
            ),
        ];
        for (from, to, (line, column, field), says) in cases {
            // In the second line only.
            let at = two.rfind(from).unwrap();
            let text = format!("{}{to}{}", &two[..at], &two[at + from.len()..]);
            match BusConfig::from_toml_str(&text).unwrap_err() {
                ConfigParseError::Invalid {
                    line: l,
                    column: c,
                    field: f,
                    message,
                } => {
                    assert_eq!(
                        (l, c, f.as_str()),
                        (line, column, field),
                        "{to:?}: {message}"
                    );
                    assert!(message.contains(says), "{to:?}: {message}");
                }
                other => panic!("{to:?}: {other:?}"),
            }
        }
        // A key of the other transport, before or after `transport` in the text (toml hands
        // them over sorted, `baud` first): read, and refused by `validate` at the key's own
        // path, which the station file's check places at the key (before, the parse refused
        // it at `transport`'s value, wherever the key was).
        #[derive(Serialize)]
        struct Station<'a> {
            bus: &'a BusConfig,
        }
        let mut c = BusConfig::default();
        c.lines.push(LineConfig {
            name: "b".into(),
            transport: Transport::Tcp {
                address: "127.0.0.1:502".into(),
            },
            ..c.lines[0].clone()
        });
        let station = toml::to_string(&Station { bus: &c }).unwrap();
        let b = station.find("name = \"b\"\n").unwrap();
        let stray = "baud = 9600\npath = \"/dev/x\"\n";
        let end = b + station[b..].find("late_guard_ms = 0\n").unwrap() + 18;
        for at in [b, end] {
            let text = format!("{}{stray}{}", &station[..at], &station[at..]);
            let c = BusConfig::from_toml_str(&text).unwrap_or_else(|e| panic!("{text}: {e}"));
            assert_eq!(c.lines[1].other_transport_keys, ["baud", "path"]);
            assert!(c.lines[0].other_transport_keys.is_empty());
            let got: Vec<(String, String)> = c
                .validate()
                .into_iter()
                .map(|p| (p.field, p.message))
                .collect();
            assert_eq!(got.len(), 2, "{got:?}");
            assert_eq!(got[0].0, "line[1].baud");
            assert_eq!(got[1].0, "line[1].path");
            assert!(
                got[0].1.starts_with(
                    "`baud` is a field of an rtu line; this is a tcp line, which has `name`, \
                     `transport`, `timeout_ms`, `retries`, `late_guard_ms` and `address`"
                ),
                "{}",
                got[0].1
            );
            // Written back, the line has its own transport's keys only.
            let back = BusConfig::from_toml_str(&toml::to_string(&c).unwrap()).unwrap();
            assert!(back.lines[1].other_transport_keys.is_empty());
            assert!(back.validate().is_empty(), "{:?}", back.validate());
        }
        // The first line's own errors: a bad parity, a missing path.
        let text = two.replacen("parity = \"none\"", "parity = \"mark\"", 1);
        let e = BusConfig::from_toml_str(&text).unwrap_err().to_string();
        assert!(
            e.starts_with("line 6, column 10: bus.line[0].parity: unknown variant `mark`"),
            "{e}"
        );
        let text = two.replacen("path = \"/dev/ttyUSB0\"\n", "", 1);
        let e = BusConfig::from_toml_str(&text).unwrap_err().to_string();
        assert!(
            e.starts_with("line 1, column 1: bus.line[0]: missing field `path` (an rtu line has"),
            "{e}"
        );
        // And the two lines as written are read, defaults and all.
        #[derive(Deserialize)]
        struct Lines {
            bus: LinesOnly,
        }
        #[derive(Deserialize)]
        struct LinesOnly {
            line: Vec<LineConfig>,
        }
        let lines = toml::from_str::<Lines>(two).unwrap().bus.line;
        assert_eq!(lines.len(), 2);
        assert_eq!(lines[0].transport.char_bits(), 10);
        assert_eq!(lines[0].transport.silence_us(), 3646);
        assert_eq!(
            lines[1].transport,
            Transport::Tcp {
                address: "127.0.0.1:502".into()
            }
        );
    }

    #[test]
    fn unknown_fields_are_rejected() {
        let mut text = toml::to_string(&BusConfig::default()).unwrap();
        text = text.replacen("timeout_ms", "timeout_s = 1\ntimeout_ms", 1);
        let e = BusConfig::from_toml_str(&text).unwrap_err().to_string();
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
