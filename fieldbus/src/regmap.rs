//! Register maps of the devices, the encoding of every register both the bus masters and
//! the simulators use (32-bit values in each device's configured [`WordOrder`]), and the
//! generator of `docs/registers.md` from them, so the document, the driver and the
//! simulator cannot drift apart.

use crate::error::ConfigProblem;
use plc::image::{ServoCommand, ServoCommandKind, ServoFeedback};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// The Modbus read function the reader's map uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RegisterKind {
    /// Function 3 (read holding registers), the seed's choice.
    Holding,
    /// Function 4 (read input registers).
    Input,
}

impl RegisterKind {
    /// The Modbus function code.
    pub fn function_code(self) -> u8 {
        match self {
            RegisterKind::Holding => 3,
            RegisterKind::Input => 4,
        }
    }
}

/// How the reader's four data words are decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TagProfile {
    /// The seed's: D0..D2 carry the tag, valid when (D0 XOR 0x55) == D3.
    SeedXor,
    /// ISO 11784 FDX-B: the 64-bit code in four registers, most significant word first.
    FdxB,
}

/// The order of the two registers of a 32-bit value (`word_order` of `[bus.servo]` and
/// `[bus.scale]`). Modbus fixes only the byte order inside a register (high byte first);
/// which register of a pair carries the high word differs between devices.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WordOrder {
    /// The high word at the lower address (`"high_first"`, the seed's choice and the
    /// default).
    #[default]
    HighFirst,
    /// The low word at the lower address (`"low_first"`, as many servo drives and weighing
    /// modules have it).
    LowFirst,
}

impl WordOrder {
    /// The name in the configuration file.
    pub fn name(self) -> &'static str {
        match self {
            WordOrder::HighFirst => "high_first",
            WordOrder::LowFirst => "low_first",
        }
    }

    /// The two registers of `v`, lower address first.
    pub fn split_u32(self, v: u32) -> [u16; 2] {
        let (hi, lo) = ((v >> 16) as u16, v as u16);
        match self {
            WordOrder::HighFirst => [hi, lo],
            WordOrder::LowFirst => [lo, hi],
        }
    }

    /// The value of two registers, lower address first.
    pub fn join_u32(self, r: [u16; 2]) -> u32 {
        let (hi, lo) = match self {
            WordOrder::HighFirst => (r[0], r[1]),
            WordOrder::LowFirst => (r[1], r[0]),
        };
        (u32::from(hi) << 16) | u32::from(lo)
    }

    /// The two registers of a signed value (two's complement), lower address first.
    pub fn split_i32(self, v: i32) -> [u16; 2] {
        self.split_u32(v as u32)
    }

    /// The signed value (two's complement) of two registers, lower address first.
    pub fn join_i32(self, r: [u16; 2]) -> i32 {
        self.join_u32(r) as i32
    }

    /// Where a block's register at `offset` (in the default order) is in this order: the
    /// two registers of each 32-bit value of `pairs` (the high word's offset, the low
    /// word's one after it) change places for `LowFirst`; other registers stay.
    fn offset_in(self, pairs: &[u16], offset: u16) -> u16 {
        if self == WordOrder::HighFirst {
            offset
        } else if pairs.contains(&offset) {
            offset + 1
        } else if offset > 0 && pairs.contains(&(offset - 1)) {
            offset - 1
        } else {
            offset
        }
    }
}

/// Register map of the RFID reader.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReaderMap {
    /// Line the reader is on.
    pub line: String,
    /// Modbus unit id (the seed's H0E = 14).
    pub unit: u8,
    /// Register kind of the data block (the seed reads with function 3).
    pub registers: RegisterKind,
    /// First data register (the seed's K2).
    pub start: u16,
    /// Number of data registers (4: D0..D3).
    pub count: u16,
    /// Register holding a read counter that changes with every new read, if the reader has
    /// one; without it a change of the data words marks a new read.
    #[serde(default)]
    pub seq_register: Option<u16>,
    /// Decoding of the data words.
    pub profile: TagProfile,
    /// Poll period, ms.
    pub poll_period_ms: u64,
}

impl Default for ReaderMap {
    fn default() -> Self {
        ReaderMap {
            line: "rs485".into(),
            unit: 14,
            registers: RegisterKind::Holding,
            start: 2,
            count: 4,
            seq_register: None,
            profile: TagProfile::SeedXor,
            poll_period_ms: 50,
        }
    }
}

impl ReaderMap {
    /// The register block one poll reads: (first, count), covering the data and the
    /// sequence register. Exact for every map [`ReaderMap::problems`] accepts (a block may
    /// end at register 65535 inclusive, as Modbus allows); an invalid map's count saturates.
    pub fn poll_block(&self) -> (u16, u16) {
        let (lo, hi) = self.poll_span();
        let n = u16::try_from(hi - lo).unwrap_or(u16::MAX);
        // `lo` is the data block's start or the sequence register, both u16.
        (u16::try_from(lo).unwrap_or(u16::MAX), n)
    }

    /// The poll block as [first, end) in u32, so that an end of 65536 (the block includes
    /// register 65535) is represented, not saturated away.
    fn poll_span(&self) -> (u32, u32) {
        let lo = u32::from(self.start);
        let hi = lo + u32::from(self.count);
        match self.seq_register {
            Some(s) => (lo.min(u32::from(s)), hi.max(u32::from(s) + 1)),
            None => (lo, hi),
        }
    }

    /// The register the simulator serves its read counter at (the configured one, else the
    /// register after the data words).
    pub fn sim_seq_register(&self) -> u16 {
        self.seq_register
            .unwrap_or(self.start.saturating_add(self.count))
    }

    pub(crate) fn problems(&self) -> Vec<ConfigProblem> {
        let mut p = Vec::new();
        if self.count != 4 {
            p.push(problem(
                "reader.count",
                format!("{} registers; the profiles need 4", self.count),
            ));
        }
        if u32::from(self.start) + u32::from(self.count) > 0x1_0000 {
            p.push(problem(
                "reader.start",
                "data block runs past register 65535".into(),
            ));
        }
        if let Some(s) = self.seq_register
            && s >= self.start
            && s < self.start.saturating_add(self.count)
        {
            p.push(problem(
                "reader.seq_register",
                format!("{s} lies inside the data block"),
            ));
        }
        // The block one poll reads, in u32: it passes register 65535 only when the data
        // block does (reported above; the sequence register's end is at most 65536).
        let (lo, hi) = self.poll_span();
        if hi <= 0x1_0000 && hi - lo > 125 {
            p.push(problem(
                "reader.seq_register",
                "data and sequence registers are more than 125 registers apart".into(),
            ));
        }
        if self.poll_period_ms == 0 {
            p.push(problem("reader.poll_period_ms", "must be > 0".into()));
        }
        p
    }
}

fn problem(field: &str, message: String) -> ConfigProblem {
    ConfigProblem {
        field: field.into(),
        message,
    }
}

/// Register map of the servo drive in internal position mode (all holding registers).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoMap {
    pub line: String,
    pub unit: u8,
    /// First register of the command block ([`SERVO_COMMAND_FIELDS`]), written with one
    /// function-16 request.
    pub command_block: u16,
    /// Power-stage enable register (0/1), written with function 6.
    pub enable_register: u16,
    /// First register of the feedback block ([`SERVO_FEEDBACK_FIELDS`]), read with function 3.
    pub feedback_block: u16,
    /// Write the enable register from the `servo_enable` output (false when the enable is
    /// hard-wired through the I/O module only).
    pub enable_from_output: bool,
    /// Feedback poll period, ms.
    pub poll_period_ms: u64,
    /// The enable register is written again at least this often even when unchanged (a
    /// drive that dropped its enable by itself, or whose logic restarted within the link's
    /// loss rule, gets it back), ms; 500 when absent, as the coils' `dio.coil_refresh_ms`.
    #[serde(default = "default_enable_refresh_ms")]
    pub enable_refresh_ms: u64,
    /// Order of the two registers of the target, speed, acceleration and actual position
    /// (`"high_first"` when absent).
    #[serde(default)]
    pub word_order: WordOrder,
}

impl Default for ServoMap {
    fn default() -> Self {
        ServoMap {
            line: "rs485".into(),
            unit: 1,
            command_block: 0x0010,
            enable_register: 0x0020,
            feedback_block: 0x0030,
            enable_from_output: true,
            poll_period_ms: 10,
            enable_refresh_ms: default_enable_refresh_ms(),
            word_order: WordOrder::HighFirst,
        }
    }
}

fn default_enable_refresh_ms() -> u64 {
    500
}

/// One register of a block: offset, name, content.
#[derive(Debug, Clone, Copy)]
pub struct Field {
    pub offset: u16,
    pub name: &'static str,
    pub meaning: &'static str,
}

/// The servo command block, in the default word order (with `low_first` the two registers
/// of each 32-bit value, [`SERVO_COMMAND_PAIRS`], change places).
pub const SERVO_COMMAND_FIELDS: &[Field] = &[
    Field {
        offset: 0,
        name: "target_hi",
        meaning: "target position, pulses, i32 high word",
    },
    Field {
        offset: 1,
        name: "target_lo",
        meaning: "target position, pulses, i32 low word",
    },
    Field {
        offset: 2,
        name: "speed_hi",
        meaning: "speed, pulses/s, u32 high word",
    },
    Field {
        offset: 3,
        name: "speed_lo",
        meaning: "speed, pulses/s, u32 low word",
    },
    Field {
        offset: 4,
        name: "accel_hi",
        meaning: "acceleration, pulses/s², u32 high word",
    },
    Field {
        offset: 5,
        name: "accel_lo",
        meaning: "acceleration, pulses/s², u32 low word",
    },
    Field {
        offset: 6,
        name: "command",
        meaning: "command code (table below)",
    },
    Field {
        offset: SERVO_COMMAND_SEQ_OFFSET,
        name: "command_seq",
        meaning: "the master's drive-side sequence number of the command; the drive executes a command when this changes",
    },
];

/// Offsets of the 32-bit values in the command block (target, speed, acceleration): the
/// high word's in the default order, the low word's one after it.
pub const SERVO_COMMAND_PAIRS: &[u16] = &[0, 2, 4];

/// Offset of `command_seq` in the command block (read back at (re)connect, see
/// `master.rs`).
pub const SERVO_COMMAND_SEQ_OFFSET: u16 = 7;

/// Offsets of the 32-bit values in the feedback block (the actual position).
pub const SERVO_FEEDBACK_PAIRS: &[u16] = &[0];

/// The servo feedback block, in the default word order (with `low_first` the position's two
/// registers, [`SERVO_FEEDBACK_PAIRS`], change places).
pub const SERVO_FEEDBACK_FIELDS: &[Field] = &[
    Field {
        offset: 0,
        name: "position_hi",
        meaning: "actual position, pulses, i32 high word",
    },
    Field {
        offset: 1,
        name: "position_lo",
        meaning: "actual position, pulses, i32 low word",
    },
    Field {
        offset: 2,
        name: "status",
        meaning: "status bits (table below)",
    },
    Field {
        offset: 3,
        name: "alarm_code",
        meaning: "drive alarm code, 0 = none (codes below)",
    },
    Field {
        offset: 4,
        name: "acked_seq",
        meaning: "command_seq of the last command accepted",
    },
];

/// Servo command codes (register `command`).
pub const SERVO_COMMAND_CODES: &[(u16, &str, &str)] = &[
    (0, "none", "no command"),
    (
        1,
        "move_abs",
        "absolute move to target at speed and acceleration (the seed's DRVA)",
    ),
    (2, "stop", "decelerate to a stop"),
    (3, "halt", "immediate halt (emergency stop)"),
    (4, "home", "reference run at `speed` (the seed's ZRN)"),
    (5, "reset_alarm", "clear the drive alarm"),
];

/// Servo status bits (register `status`).
pub const SERVO_STATUS_BITS: &[(u16, &str)] = &[
    (0, "servo_on"),
    (1, "in_position"),
    (2, "homed"),
    (3, "moving"),
    (4, "alarm (alarm_code != 0)"),
];

/// Servo alarm codes (register `alarm_code`, 0 = none): the simulated drive's, which the
/// program names in its `servo_alarm` (its table is `plc::image::DRIVE_ALARM_CODES`). 0x52 is
/// MR-J's AL.52 "error excessive": the following error past the plant's
/// `following_error_limit_pulses`.
pub const SERVO_ALARM_CODES: &[(u16, &str)] = plc::image::DRIVE_ALARM_CODES;

/// Encodes a servo command as the command block, its 32-bit values in `order`.
pub fn encode_servo_command(cmd: &ServoCommand, order: WordOrder) -> [u16; 8] {
    let (code, target, speed, accel) = match cmd.kind {
        ServoCommandKind::None => (0, 0, 0, 0),
        ServoCommandKind::MoveAbs {
            target_pulses,
            speed_pps,
            accel_pps2,
        } => (1, target_pulses, speed_pps, accel_pps2),
        ServoCommandKind::Stop => (2, 0, 0, 0),
        ServoCommandKind::Halt => (3, 0, 0, 0),
        ServoCommandKind::Home { speed_pps } => (4, 0, speed_pps, 0),
        ServoCommandKind::ResetAlarm => (5, 0, 0, 0),
    };
    let t = order.split_i32(target);
    let s = order.split_u32(speed);
    let a = order.split_u32(accel);
    [t[0], t[1], s[0], s[1], a[0], a[1], code, cmd.seq as u16]
}

/// Decodes a command block whose 32-bit values are in `order`; `Err` names the bad command
/// code.
pub fn decode_servo_command(r: &[u16; 8], order: WordOrder) -> Result<ServoCommand, u16> {
    let target = order.join_i32([r[0], r[1]]);
    let speed = order.join_u32([r[2], r[3]]);
    let accel = order.join_u32([r[4], r[5]]);
    let kind = match r[6] {
        0 => ServoCommandKind::None,
        1 => ServoCommandKind::MoveAbs {
            target_pulses: target,
            speed_pps: speed,
            accel_pps2: accel,
        },
        2 => ServoCommandKind::Stop,
        3 => ServoCommandKind::Halt,
        4 => ServoCommandKind::Home { speed_pps: speed },
        5 => ServoCommandKind::ResetAlarm,
        c => return Err(c),
    };
    Ok(ServoCommand {
        seq: u32::from(r[7]),
        kind,
    })
}

/// Encodes servo feedback as the feedback block, the position in `order` (`acked_seq`
/// truncated to 16 bits).
pub fn encode_servo_feedback(f: &ServoFeedback, order: WordOrder) -> [u16; 5] {
    let p = order.split_i32(f.position_pulses);
    let status = u16::from(f.servo_on)
        | (u16::from(f.in_position) << 1)
        | (u16::from(f.homed) << 2)
        | (u16::from(f.moving) << 3)
        | (u16::from(f.alarm_code != 0) << 4);
    [p[0], p[1], status, f.alarm_code, f.acked_seq as u16]
}

/// Decodes the feedback block, the position in `order`; `acked_seq` holds the drive's
/// 16-bit value.
pub fn decode_servo_feedback(r: &[u16; 5], order: WordOrder) -> ServoFeedback {
    ServoFeedback {
        position_pulses: order.join_i32([r[0], r[1]]),
        servo_on: r[2] & 1 != 0,
        in_position: r[2] & 2 != 0,
        homed: r[2] & 4 != 0,
        moving: r[2] & 8 != 0,
        alarm_code: r[3],
        acked_seq: u32::from(r[4]),
    }
}

impl ServoMap {
    pub(crate) fn problems(&self) -> Vec<ConfigProblem> {
        let mut p = Vec::new();
        let cmd = self.command_block
            ..self
                .command_block
                .saturating_add(SERVO_COMMAND_FIELDS.len() as u16);
        let fb = self.feedback_block
            ..self
                .feedback_block
                .saturating_add(SERVO_FEEDBACK_FIELDS.len() as u16);
        if u32::from(self.command_block) + SERVO_COMMAND_FIELDS.len() as u32 > 0x1_0000 {
            p.push(problem(
                "servo.command_block",
                "block runs past register 65535".into(),
            ));
        }
        if u32::from(self.feedback_block) + SERVO_FEEDBACK_FIELDS.len() as u32 > 0x1_0000 {
            p.push(problem(
                "servo.feedback_block",
                "block runs past register 65535".into(),
            ));
        }
        if cmd.start < fb.end && fb.start < cmd.end {
            p.push(problem(
                "servo.feedback_block",
                "overlaps the command block".into(),
            ));
        }
        if cmd.contains(&self.enable_register) || fb.contains(&self.enable_register) {
            p.push(problem(
                "servo.enable_register",
                "lies inside the command or feedback block".into(),
            ));
        }
        if self.poll_period_ms == 0 {
            p.push(problem("servo.poll_period_ms", "must be > 0".into()));
        }
        if self.enable_refresh_ms == 0 {
            p.push(problem("servo.enable_refresh_ms", "must be > 0".into()));
        }
        p
    }
}

/// Register map of the digital I/O module.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DioMap {
    pub line: String,
    pub unit: u8,
    /// Address of discrete input 0 (function 2).
    pub discrete_inputs_start: u16,
    /// Number of discrete inputs of the module.
    pub discrete_input_count: u16,
    /// Address of coil 0 (functions 1, 5, 15).
    pub coils_start: u16,
    /// Number of coils of the module.
    pub coil_count: u16,
    /// Input poll period, ms.
    pub poll_period_ms: u64,
    /// Coils are rewritten at least this often even when unchanged (a module that restarted
    /// gets its outputs back), ms.
    pub coil_refresh_ms: u64,
}

impl Default for DioMap {
    fn default() -> Self {
        DioMap {
            line: "rs485".into(),
            unit: 2,
            discrete_inputs_start: 0,
            discrete_input_count: 16,
            coils_start: 0,
            coil_count: 8,
            poll_period_ms: 10,
            coil_refresh_ms: 500,
        }
    }
}

impl DioMap {
    pub(crate) fn problems(&self) -> Vec<ConfigProblem> {
        let mut p = Vec::new();
        if self.discrete_input_count == 0 || self.discrete_input_count > 2000 {
            p.push(problem(
                "dio.discrete_input_count",
                format!("{} is outside 1..=2000", self.discrete_input_count),
            ));
        }
        if self.coil_count == 0 || self.coil_count > 1968 {
            p.push(problem(
                "dio.coil_count",
                format!("{} is outside 1..=1968", self.coil_count),
            ));
        }
        if u32::from(self.discrete_inputs_start) + u32::from(self.discrete_input_count) > 0x1_0000 {
            p.push(problem(
                "dio.discrete_inputs_start",
                "inputs run past address 65535".into(),
            ));
        }
        if u32::from(self.coils_start) + u32::from(self.coil_count) > 0x1_0000 {
            p.push(problem(
                "dio.coils_start",
                "coils run past address 65535".into(),
            ));
        }
        if self.poll_period_ms == 0 {
            p.push(problem("dio.poll_period_ms", "must be > 0".into()));
        }
        if self.coil_refresh_ms == 0 {
            p.push(problem("dio.coil_refresh_ms", "must be > 0".into()));
        }
        p
    }
}

/// Register map of the trough's load cell (holding registers, function 3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScaleMap {
    pub line: String,
    pub unit: u8,
    /// First register of the block ([`SCALE_FIELDS`]).
    pub block: u16,
    /// Poll period, ms.
    pub poll_period_ms: u64,
    /// Order of the net mass's two registers (`"high_first"` when absent).
    #[serde(default)]
    pub word_order: WordOrder,
}

impl Default for ScaleMap {
    fn default() -> Self {
        ScaleMap {
            line: "rs485".into(),
            unit: 3,
            block: 0x0040,
            poll_period_ms: 20,
            word_order: WordOrder::HighFirst,
        }
    }
}

impl ScaleMap {
    pub(crate) fn problems(&self) -> Vec<ConfigProblem> {
        let mut p = Vec::new();
        if u32::from(self.block) + SCALE_FIELDS.len() as u32 > 0x1_0000 {
            p.push(problem(
                "scale.block",
                "block runs past register 65535".into(),
            ));
        }
        if self.poll_period_ms == 0 {
            p.push(problem("scale.poll_period_ms", "must be > 0".into()));
        }
        p
    }
}

/// Offsets of the 32-bit values in the load cell block (the net mass).
pub const SCALE_PAIRS: &[u16] = &[0];

/// The load cell block, in the default word order (with `low_first` the net mass's two
/// registers, [`SCALE_PAIRS`], change places).
pub const SCALE_FIELDS: &[Field] = &[
    Field {
        offset: 0,
        name: "net_hi",
        meaning: "net mass, 0.1 g, i32 high word",
    },
    Field {
        offset: 1,
        name: "net_lo",
        meaning: "net mass, 0.1 g, i32 low word",
    },
    Field {
        offset: 2,
        name: "status",
        meaning: "bit 0: reading stable",
    },
];

/// Encodes a load-cell reading (0.1 g resolution, saturating), the net mass in `order`.
pub fn encode_scale(s: &plc::image::ScaleInput, order: WordOrder) -> [u16; 3] {
    let d = (s.grams * 10.0)
        .round()
        .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32;
    let w = order.split_i32(d);
    [w[0], w[1], u16::from(s.stable)]
}

/// Decodes a load-cell block whose net mass is in `order`.
pub fn decode_scale(r: &[u16; 3], order: WordOrder) -> plc::image::ScaleInput {
    plc::image::ScaleInput {
        grams: f64::from(order.join_i32([r[0], r[1]])) / 10.0,
        stable: r[2] & 1 == 1,
    }
}

/// Generates `docs/registers.md` from a configuration's maps (the repository's copy is the
/// default configuration's).
pub fn registers_markdown(cfg: &crate::BusConfig) -> String {
    let mut s = String::new();
    let r = &cfg.reader;
    let sv = &cfg.servo;
    let d = &cfg.dio;
    let _ = writeln!(s, "# Field-bus register maps\n");
    let _ = writeln!(
        s,
        "Generated from the default `[bus]` configuration by `fieldbus::regmap::registers_markdown`;\n\
         the test `registers_doc` fails when this file and the code disagree (regenerate with\n\
         `UPDATE_REGISTERS_DOC=1 cargo test -p fieldbus --test registers_doc`). Every address is\n\
         configurable in `[bus.reader]`, `[bus.servo]`, `[bus.dio]` and `[bus.io_map]`.\n\
         Addresses are zero-based protocol addresses (decimal, hex in brackets). A 32-bit value\n\
         is two registers; which of them comes first is the device's `word_order` (`[bus.servo]`,\n\
         `[bus.scale]`): `\"high_first\"`, the high word at the lower address (the default), or\n\
         `\"low_first\"`, the low word there. The tables show each device's configured order.\n"
    );
    let _ = writeln!(s, "## RFID reader (unit {})\n", r.unit);
    let _ = writeln!(
        s,
        "Polled every {} ms with function {} ({} registers) over the block {} of {} registers.\n",
        r.poll_period_ms,
        r.registers.function_code(),
        match r.registers {
            RegisterKind::Holding => "holding",
            RegisterKind::Input => "input",
        },
        addr(r.poll_block().0),
        r.poll_block().1
    );
    let _ = writeln!(s, "| register | name | content |\n| --- | --- | --- |");
    for i in 0..r.count {
        let meaning = match (r.profile, i) {
            (TagProfile::SeedXor, 0..=2) => "tag word; the id is D0..D2 as one 48-bit number",
            (TagProfile::SeedXor, _) => "check word: valid when (D0 XOR 0x55) == D3",
            (TagProfile::FdxB, 0) => {
                "FDX-B code bits 63..48 (animal flag, reserved, data-block flag)"
            }
            (TagProfile::FdxB, 1) => "FDX-B code bits 47..32 (country code bits 9..0 in 47..38)",
            (TagProfile::FdxB, 2) => "FDX-B code bits 31..16 (national id)",
            (TagProfile::FdxB, _) => "FDX-B code bits 15..0 (national id)",
        };
        let _ = writeln!(s, "| {} | D{i} | {meaning} |", addr(r.start + i));
    }
    match r.seq_register {
        Some(q) => {
            let _ = writeln!(
                s,
                "| {} | read_seq | read counter, changes with every new read |",
                addr(q)
            );
        }
        None => {
            let _ = writeln!(
                s,
                "\nThe map has no read counter: a change of the data words (to a non-zero frame) is a\n\
                 new read. The simulator also serves a read counter at {}.",
                addr(r.sim_seq_register())
            );
        }
    }
    let _ = writeln!(
        s,
        "\nProfile `{}`. The FDX-B profile decodes the 64-bit ISO 11784 code: bit 63 animal flag, bit 48\n\
         data-block flag, bits 47..38 country code, bits 37..0 national id; the id is shown as the\n\
         15-digit number country × 10^12 + national id, valid when the country code is 1..=999\n\
         and the national id is not 0.\n",
        match r.profile {
            TagProfile::SeedXor => "seed_xor",
            TagProfile::FdxB => "fdx_b",
        }
    );
    let _ = writeln!(
        s,
        "## Servo drive (unit {}), internal position mode\n",
        sv.unit
    );
    let _ = writeln!(
        s,
        "{}\n",
        word_order_note(
            "The target, speed, acceleration and actual position are 32-bit values, two \
             registers each",
            sv.word_order
        )
    );
    let _ = writeln!(
        s,
        "Command block, written at once with function 16 ({} registers from {}):\n",
        SERVO_COMMAND_FIELDS.len(),
        addr(sv.command_block)
    );
    block(
        &mut s,
        sv.command_block,
        SERVO_COMMAND_FIELDS,
        SERVO_COMMAND_PAIRS,
        sv.word_order,
    );
    let _ = writeln!(s, "\n| command | name | action |\n| --- | --- | --- |");
    for (c, n, m) in SERVO_COMMAND_CODES {
        let _ = writeln!(s, "| {c} | {n} | {m} |");
    }
    let _ = writeln!(
        s,
        "\nEnable register (function 6){}:\n\n| register | name | content |\n| --- | --- | --- |\n| {} | enable | 0 = power stage off, 1 = on |\n",
        if sv.enable_from_output {
            format!(
                ", written from the `servo_enable` output on change and every {} ms",
                sv.enable_refresh_ms
            )
        } else {
            ", not written (enable wired through the I/O module)".into()
        },
        addr(sv.enable_register)
    );
    let _ = writeln!(
        s,
        "Feedback block, read every {} ms with function 3 ({} registers from {}):\n",
        sv.poll_period_ms,
        SERVO_FEEDBACK_FIELDS.len(),
        addr(sv.feedback_block)
    );
    block(
        &mut s,
        sv.feedback_block,
        SERVO_FEEDBACK_FIELDS,
        SERVO_FEEDBACK_PAIRS,
        sv.word_order,
    );
    let _ = writeln!(s, "\n| status bit | meaning |\n| --- | --- |");
    for (b, n) in SERVO_STATUS_BITS {
        let _ = writeln!(s, "| {b} | {n} |");
    }
    let _ = writeln!(
        s,
        "\nAlarm codes of the simulated drive (`alarm_code`; `plc::image::DRIVE_ALARM_CODES`, which\n\
         the program's `servo_alarm` names; a real drive's other codes are shown by number):\n\n\
         | alarm_code | meaning |\n| --- | --- |"
    );
    for (c, m) in SERVO_ALARM_CODES {
        let _ = writeln!(s, "| {c} (0x{c:04X}) | {m} |");
    }
    let _ = writeln!(
        s,
        "\nThe simulated drive trips 0x52 when its following error passes the plant's\n\
         `following_error_limit_pulses`: it turns the servo off and drops its move; `reset_alarm`\n\
         clears it (the error was cleared with the servo off), and a baffle still blocked trips it\n\
         again on the next move."
    );
    let _ = writeln!(
        s,
        "\nThe master numbers the commands it writes in the drive's own sequence: at first\n\
         contact and after every link recovery it reads the drive's `command_seq` and\n\
         `acked_seq` and continues from them, never writing 0 or the value the drive holds\n\
         (so a restarted controller's first command is never taken for one already done). It\n\
         reports the program's 32-bit seq as `acked_seq` once the drive's `acked_seq`\n\
         register equals the number it wrote for that command.\n"
    );
    let sc = cfg.scale.clone().unwrap_or_default();
    let _ = writeln!(
        s,
        "## Load cell (unit {}, {})\n\n{}\n\n\
         Read every {} ms with function 3 ({} registers from {}):\n",
        sc.unit,
        if cfg.scale.is_some() {
            "configured"
        } else {
            "optional: `[bus.scale]`, absent by default"
        },
        word_order_note(
            "The net mass is a 32-bit value of two registers",
            sc.word_order
        ),
        sc.poll_period_ms,
        SCALE_FIELDS.len(),
        addr(sc.block)
    );
    block(&mut s, sc.block, SCALE_FIELDS, SCALE_PAIRS, sc.word_order);
    let _ = writeln!(s);
    let _ = writeln!(s, "## Digital I/O module (unit {})\n", d.unit);
    let _ = writeln!(
        s,
        "{} discrete inputs from {} (function 2, read every {} ms); {} coils from {} (written\n\
         with function 15 on change and every {} ms; the simulator also answers function 1).\n",
        d.discrete_input_count,
        addr(d.discrete_inputs_start),
        d.poll_period_ms,
        d.coil_count,
        addr(d.coils_start),
        d.coil_refresh_ms
    );
    let _ = writeln!(
        s,
        "| discrete input | signal | seed alias |\n| --- | --- | --- |"
    );
    let mut ins: Vec<_> = cfg.io_map.inputs.iter().collect();
    ins.sort_by_key(|(_, n)| **n);
    for (sig, n) in ins {
        let _ = writeln!(
            s,
            "| {} | {} | {} |",
            addr(d.discrete_inputs_start + n),
            sig.name(),
            sig.seed_alias()
        );
    }
    for sig in &cfg.io_map.unwired {
        let _ = writeln!(s, "| (unwired) | {} | {} |", sig.name(), sig.seed_alias());
    }
    let optional: Vec<String> = plc::image::DigitalInput::ALL
        .iter()
        .filter(|&&i| crate::config::input_may_be_unwired(i))
        .map(|i| format!("`{}`", i.name()))
        .collect();
    let _ = writeln!(
        s,
        "\nEvery input must be mapped: an input the master does not read reads false for ever\n\
         (`feedstation check` refuses a map without `upper_limit`, whose halt would never\n\
         fire). Only {}\n\
         may be listed in `[bus.io_map] unwired` instead, for a station without them (reset and\n\
         jog from the touch panel; tags taken without the entrance sensor,\n\
         `acquisition.require_presence = false`). A station without a bin level sensor wires\n\
         `bin_has_feed` closed. The lamps may be left out, and so may\n\
         `servo_enable` while the drive's enable register carries it (`servo.enable_from_output`).",
        optional.join(", ")
    );
    let _ = writeln!(s, "\n| coil | signal | seed alias |\n| --- | --- | --- |");
    let mut outs: Vec<_> = cfg.io_map.outputs.iter().collect();
    outs.sort_by_key(|(_, n)| **n);
    for (sig, n) in outs {
        let _ = writeln!(
            s,
            "| {} | {} | {} |",
            addr(d.coils_start + n),
            sig.name(),
            sig.seed_alias()
        );
    }
    s
}

fn addr(a: u16) -> String {
    format!("{a} (0x{a:04X})")
}

/// The paragraph on a device's word order: `what` are its 32-bit values ("The net mass is
/// a 32-bit value of two registers"), wrapped as the rest of the document.
fn word_order_note(what: &str, order: WordOrder) -> String {
    let how = match order {
        WordOrder::HighFirst => {
            ", high word first (`word_order = \"high_first\"`, the default; with \
             `\"low_first\"` the low word comes first and the table lists it first)."
        }
        WordOrder::LowFirst => {
            ", low word first (`word_order = \"low_first\"`; the default is \
             `\"high_first\"`)."
        }
    };
    let mut out = String::new();
    let mut line = String::new();
    for word in format!("{what}{how}").split_whitespace() {
        if !line.is_empty() && line.len() + 1 + word.len() > 90 {
            out.push_str(&line);
            out.push('\n');
            line.clear();
        }
        if !line.is_empty() {
            line.push(' ');
        }
        line.push_str(word);
    }
    out.push_str(&line);
    out
}

/// A block's table, its rows in address order: the registers of the 32-bit values of
/// `pairs` where `order` puts them.
fn block(s: &mut String, start: u16, fields: &[Field], pairs: &[u16], order: WordOrder) {
    let _ = writeln!(s, "| register | name | content |\n| --- | --- | --- |");
    let mut rows: Vec<(u16, &Field)> = fields
        .iter()
        .map(|f| (order.offset_in(pairs, f.offset), f))
        .collect();
    rows.sort_by_key(|(o, _)| *o);
    for (offset, f) in rows {
        let _ = writeln!(
            s,
            "| {} | {} | {} |",
            addr(start + offset),
            f.name,
            f.meaning
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn servo_command_round_trips() {
        for kind in [
            ServoCommandKind::None,
            ServoCommandKind::MoveAbs {
                target_pulses: -123_456,
                speed_pps: 70_000,
                accel_pps2: 400_000,
            },
            ServoCommandKind::Stop,
            ServoCommandKind::Halt,
            ServoCommandKind::Home { speed_pps: 1000 },
            ServoCommandKind::ResetAlarm,
        ] {
            let c = ServoCommand {
                seq: 0x1_0005,
                kind,
            };
            for order in [WordOrder::HighFirst, WordOrder::LowFirst] {
                let back = decode_servo_command(&encode_servo_command(&c, order), order).unwrap();
                assert_eq!(back, ServoCommand { seq: 5, kind }, "{order:?}");
            }
        }
        let mut bad = encode_servo_command(&ServoCommand::default(), WordOrder::HighFirst);
        bad[6] = 9;
        assert_eq!(decode_servo_command(&bad, WordOrder::HighFirst), Err(9));
    }

    #[test]
    fn servo_feedback_round_trips() {
        let f = ServoFeedback {
            position_pulses: -7,
            servo_on: true,
            in_position: false,
            homed: true,
            moving: true,
            alarm_code: 0x21,
            acked_seq: 77,
        };
        for order in [WordOrder::HighFirst, WordOrder::LowFirst] {
            assert_eq!(
                decode_servo_feedback(&encode_servo_feedback(&f, order), order),
                f
            );
        }
    }

    #[test]
    fn scale_round_trips_to_a_tenth_of_a_gram() {
        let s = plc::image::ScaleInput {
            grams: -12.34,
            stable: true,
        };
        for order in [WordOrder::HighFirst, WordOrder::LowFirst] {
            let back = decode_scale(&encode_scale(&s, order), order);
            assert!(
                (back.grams - -12.3).abs() < 1e-9 && back.stable,
                "{order:?}"
            );
        }
    }

    /// 32-bit values in both word orders: the registers on the wire, and back. The old code
    /// had one order only (high word first), so a low-first device's registers were read
    /// with their halves swapped: 100 000 pulses, 0x0001_86A0, sent as [0x86A0, 0x0001],
    /// read as 0x86A0_0001 (-2 036 334 591).
    #[test]
    fn thirty_two_bit_values_round_trip_in_both_word_orders() {
        use WordOrder::{HighFirst, LowFirst};
        // Unsigned, above 65535: registers lower address first.
        assert_eq!(HighFirst.split_u32(0x0001_86A0), [0x0001, 0x86A0]);
        assert_eq!(LowFirst.split_u32(0x0001_86A0), [0x86A0, 0x0001]);
        assert_eq!(LowFirst.join_u32([0x86A0, 0x0001]), 100_000);
        assert_eq!(HighFirst.join_u32([0x86A0, 0x0001]), 0x86A0_0001);
        // Signed, two's complement across both registers.
        assert_eq!(HighFirst.split_i32(-2), [0xFFFF, 0xFFFE]);
        assert_eq!(LowFirst.split_i32(-2), [0xFFFE, 0xFFFF]);
        assert_eq!(LowFirst.split_i32(-70_000), [0xEE90, 0xFFFE]);
        assert_eq!(LowFirst.join_i32([0xEE90, 0xFFFE]), -70_000);
        for order in [HighFirst, LowFirst] {
            for v in [
                0,
                1,
                -1,
                65_535,
                65_536,
                -65_536,
                -65_537,
                100_000,
                -123_456,
                i32::MAX,
                i32::MIN,
            ] {
                assert_eq!(order.join_i32(order.split_i32(v)), v, "{order:?} {v}");
            }
            for v in [0, 65_535, 65_536, 400_000, 0xDEAD_BEEF, u32::MAX] {
                assert_eq!(order.join_u32(order.split_u32(v)), v, "{order:?} {v}");
            }
        }
        // The blocks: each 32-bit value where the order puts it, everything else unmoved.
        let cmd = ServoCommand {
            seq: 7,
            kind: ServoCommandKind::MoveAbs {
                target_pulses: -70_000,
                speed_pps: 400_000,
                accel_pps2: 2_000_000,
            },
        };
        assert_eq!(
            encode_servo_command(&cmd, HighFirst),
            [0xFFFE, 0xEE90, 0x0006, 0x1A80, 0x001E, 0x8480, 1, 7]
        );
        assert_eq!(
            encode_servo_command(&cmd, LowFirst),
            [0xEE90, 0xFFFE, 0x1A80, 0x0006, 0x8480, 0x001E, 1, 7]
        );
        for order in [HighFirst, LowFirst] {
            assert_eq!(
                decode_servo_command(&encode_servo_command(&cmd, order), order),
                Ok(cmd)
            );
        }
        // A low-first block read as high-first is not the command sent.
        assert_ne!(
            decode_servo_command(&encode_servo_command(&cmd, LowFirst), HighFirst),
            Ok(cmd)
        );
        let fb = ServoFeedback {
            position_pulses: 100_000,
            in_position: true,
            acked_seq: 7,
            ..ServoFeedback::default()
        };
        assert_eq!(
            encode_servo_feedback(&fb, LowFirst),
            [0x86A0, 0x0001, 2, 0, 7]
        );
        assert_eq!(
            decode_servo_feedback(&[0x86A0, 0x0001, 2, 0, 7], LowFirst),
            fb
        );
        assert_eq!(
            decode_servo_feedback(&[0x86A0, 0x0001, 2, 0, 7], HighFirst).position_pulses,
            -2_036_334_591
        );
        // The load cell: 7000.3 g is 70 003 tenths (0x0001_1173), -12.5 g is -125.
        let heavy = plc::image::ScaleInput {
            grams: 7000.3,
            stable: true,
        };
        assert_eq!(encode_scale(&heavy, HighFirst), [0x0001, 0x1173, 1]);
        assert_eq!(encode_scale(&heavy, LowFirst), [0x1173, 0x0001, 1]);
        for grams in [7000.3, -12.5, -7000.3, 0.0] {
            for order in [HighFirst, LowFirst] {
                let s = plc::image::ScaleInput {
                    grams,
                    stable: false,
                };
                let back = decode_scale(&encode_scale(&s, order), order);
                assert!((back.grams - grams).abs() < 1e-9, "{order:?} {grams}");
            }
        }
    }

    /// The register tables follow the configured order: for a low-first drive and load
    /// cell each pair's low word is listed at the lower address.
    #[test]
    fn the_register_document_shows_the_configured_word_order() {
        let mut c = crate::BusConfig::default();
        let default = registers_markdown(&c);
        assert!(default.contains("| 16 (0x0010) | target_hi |"), "{default}");
        assert!(
            default.contains("`word_order = \"high_first\"`, the default"),
            "{default}"
        );
        c.servo.word_order = WordOrder::LowFirst;
        c.scale = Some(ScaleMap {
            word_order: WordOrder::LowFirst,
            ..ScaleMap::default()
        });
        let low = registers_markdown(&c);
        for row in [
            "| 16 (0x0010) | target_lo |",
            "| 17 (0x0011) | target_hi |",
            "| 18 (0x0012) | speed_lo |",
            "| 21 (0x0015) | accel_hi |",
            "| 22 (0x0016) | command |",
            "| 48 (0x0030) | position_lo |",
            "| 49 (0x0031) | position_hi |",
            "| 50 (0x0032) | status |",
            "| 64 (0x0040) | net_lo |",
            "| 65 (0x0041) | net_hi |",
        ] {
            assert!(low.contains(row), "{row} missing:\n{low}");
        }
        assert!(low.contains("low word first"), "{low}");
    }

    #[test]
    fn reader_poll_block_covers_the_counter() {
        let mut m = ReaderMap::default();
        assert_eq!(m.poll_block(), (2, 4));
        m.seq_register = Some(6);
        assert_eq!(m.poll_block(), (2, 5));
        m.seq_register = Some(0);
        assert_eq!(m.poll_block(), (0, 6));
        // At the top of the address space: the block ends at register 65535 inclusive
        // (start + count = 65536, which Modbus allows), the counter included.
        m.start = 65530;
        m.seq_register = Some(65535);
        assert_eq!(m.poll_block(), (65530, 6));
        assert!(m.problems().is_empty(), "{:?}", m.problems());
        // Counter and data too far apart for one read: refused, not read as 0 registers.
        m.start = 0;
        assert!(
            m.problems()
                .iter()
                .any(|p| p.field == "reader.seq_register" && p.message.contains("125")),
            "{:?}",
            m.problems()
        );
        // A data block past the end is refused once, for the data block.
        m.start = 65533;
        m.seq_register = None;
        let p = m.problems();
        assert_eq!(p.len(), 1, "{p:?}");
        assert_eq!(p[0].field, "reader.start");
    }
}
