//! The process image: every signal the station program reads or writes, by meaning.
//!
//! The I/O tasks (field bus drivers or the simulated plant) fill [`InputImage`] before each
//! scan and act on [`OutputImage`] after it; the program only ever sees this plain data.
//! Signals are named by what they mean (`estop_ok`, `animal_at_entrance`), never by the
//! seed PLC's device numbers; those appear only as documented aliases
//! ([`DigitalInput::seed_alias`]).
//!
//! The seed's X0 conflict (X0 is both a condition of the automatic cycle and an
//! emergency-stop input) is resolved by giving each meaning its own signal: `auto_mode` (the
//! seed's cycle condition X0) is the mode selector, and the emergency stop is `estop_ok` alone,
//! wired normally closed (true = healthy) so that a broken wire stops the station. The seed's
//! X3 is our `estop_ok`; nothing else can trigger the stop path.

use serde::{Deserialize, Serialize};

macro_rules! signal_enum {
    ($(#[$m:meta])* $name:ident { $($(#[$vm:meta])* $var:ident = $s:literal, $alias:literal;)* }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
        #[serde(rename_all = "snake_case")]
        pub enum $name { $($(#[$vm])* $var,)* }

        impl $name {
            /// Every signal, in image order.
            pub const ALL: &'static [$name] = &[$($name::$var,)*];
            /// Number of signals.
            pub const COUNT: usize = [$($name::$var,)*].len();
            /// The signal's configuration and trace name.
            pub fn name(self) -> &'static str { match self { $($name::$var => $s,)* } }
            /// The seed PLC's device name for this meaning ("" when it had none).
            pub fn seed_alias(self) -> &'static str { match self { $($name::$var => $alias,)* } }
            /// Looks a signal up by name or by seed alias.
            pub fn from_name(s: &str) -> Option<$name> {
                $name::ALL.iter().copied().find(|v| v.name() == s || (!v.seed_alias().is_empty() && v.seed_alias() == s))
            }
            /// Index into the image arrays.
            pub fn index(self) -> usize { self as usize }
        }
    };
}

signal_enum! {
    /// Digital inputs of the station.
    DigitalInput {
        /// Emergency-stop chain healthy (normally closed; false = stop).
        EstopOk = "estop_ok", "X3";
        /// Station selector in automatic (the seed's cycle condition X0).
        AutoMode = "auto_mode", "X0";
        /// An animal stands at the entrance (light barrier); the cycle starts on its rising edge.
        AnimalAtEntrance = "animal_at_entrance", "X1";
        /// Feed present in the bin (level sensor).
        BinHasFeed = "bin_has_feed", "X6";
        /// Baffle at its upper travel limit (normally open switch, true = at limit).
        UpperLimit = "upper_limit", "X4";
        /// Baffle at its closed/home reference.
        HomeSwitch = "home_switch", "X2";
        /// Manual reset push button (the seed's M10 from the panel).
        ResetButton = "reset_button", "M10";
        /// Manual jog up push button (maintenance; the seed's M6).
        JogUp = "jog_up", "M6";
        /// Manual jog down push button (maintenance; the seed's M7).
        JogDown = "jog_down", "M7";
    }
}

signal_enum! {
    /// Digital outputs of the station.
    DigitalOutput {
        /// Station ready for an animal.
        ReadyLamp = "ready_lamp", "Y2";
        /// Feed in progress.
        FeedingLamp = "feeding_lamp", "Y3";
        /// Fault or emergency stop latched.
        FaultLamp = "fault_lamp", "Y4";
        /// Servo drive enable (power stage).
        ServoEnable = "servo_enable", "Y5";
    }
}

/// The latest frame of the RFID reader.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TagInput {
    /// Increments each time the reader delivers a frame (a new read, even of the same tag).
    pub seq: u32,
    /// The reader's four data words (the seed's D0..D3), as read.
    pub words: [u16; 4],
    /// The reader's decoded identity (the driver fills it; 0 = none): for the seed's profile,
    /// the three words D0..D2 as one number; for FDX-B, the 15-digit number.
    pub id: u64,
    /// The driver decoded the frame and its check passed.
    pub check_ok: bool,
}

/// Feedback from the servo drive (internal position mode).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ServoFeedback {
    /// Actual position in pulses (0 = closed, positive = up).
    pub position_pulses: i32,
    /// Power stage on.
    pub servo_on: bool,
    /// The last commanded move has finished within the in-position window.
    pub in_position: bool,
    /// A reference (home) run has completed since power-up.
    pub homed: bool,
    /// A move or homing is in progress.
    pub moving: bool,
    /// Drive alarm code (0 = none).
    pub alarm_code: u16,
    /// Sequence number of the last command the drive accepted.
    pub acked_seq: u32,
}

/// The simulated drive's alarm code for a following error over its limit: the Mitsubishi
/// MR-J drives' AL.52 "error excessive", its number's digits as hex (0x52), so a hex view of
/// the register reads 52.
pub const DRIVE_ALARM_ERROR_EXCESSIVE: u16 = 0x52;

/// The drive alarm codes the program names in its alarm (the simulated drive's). A real
/// drive's other codes are shown by number.
pub const DRIVE_ALARM_CODES: &[(u16, &str)] = &[(
    DRIVE_ALARM_ERROR_EXCESSIVE,
    "AL.52 error excessive: the following error (command less motor position) passed the \
     drive's limit, servo off",
)];

/// What a drive alarm code means, if it is one of [`DRIVE_ALARM_CODES`].
pub fn drive_alarm_meaning(code: u16) -> Option<&'static str> {
    DRIVE_ALARM_CODES
        .iter()
        .find(|(c, _)| *c == code)
        .map(|(_, m)| *m)
}

/// The alarm's text for a drive alarm code: the number, and its meaning when known.
pub fn drive_alarm_detail(code: u16) -> String {
    match drive_alarm_meaning(code) {
        Some(m) => format!("servo drive alarm code {code} (0x{code:04X}): {m}"),
        None => format!("servo drive alarm code {code}"),
    }
}

/// The trough's load cell.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ScaleInput {
    /// Net mass in the trough, g.
    pub grams: f64,
    /// Reading settled.
    pub stable: bool,
}

/// The field devices by name, in [`PerDevice`]'s field order.
pub const DEVICES: [&str; 4] = ["reader", "servo", "dio", "scale"];

/// One value for each field device ([`DEVICES`]): the links' health ([`LinkStatus`]) and
/// the age of data held ([`HeldAges`]) are kept alike, and looked up by name alike.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct PerDevice<T> {
    pub reader: T,
    pub servo: T,
    pub dio: T,
    pub scale: T,
}

impl<T> PerDevice<T> {
    /// `device`'s value (a name of [`DEVICES`]; None for any other).
    pub fn get_mut(&mut self, device: &str) -> Option<&mut T> {
        match device {
            "reader" => Some(&mut self.reader),
            "servo" => Some(&mut self.servo),
            "dio" => Some(&mut self.dio),
            "scale" => Some(&mut self.scale),
            _ => None,
        }
    }
}

/// Health of each device link, as judged by the I/O task. All false until the I/O side has
/// delivered data: an image nobody has filled is never taken for a healthy station.
pub type LinkStatus = PerDevice<bool>;

/// Per device: the image holds the device's last data because a transaction after it failed
/// (a request timed out or was answered with an error), and this is how old that data was
/// when the failure came, ms; `None` while the device's transactions succeed.
///
/// The bus reports a device lost only after a loss window of such failures (the bus's
/// `link.lost_after_failures` in a row, or a request's time without data after one), and
/// its link reads up over that window with data that is no longer read; the daemon's stuck
/// check reads down a link whose I/O task stopped delivering, after its own window. The I/O side sets the age at
/// the first failure and clears it with the next data read, so the program can date the
/// data's last reading back over the window when the loss comes: a feed's unread time then
/// starts at the servo's last reading, not at the scan the link read down
/// ([`crate::program::PositionTrack::unread_ms`]). It changes only when a transaction
/// fails or recovers, not with every read, so a trace records no more scans for it.
pub type HeldAges = PerDevice<Option<u32>>;

impl HeldAges {
    /// No device's data is held.
    pub fn is_none(&self) -> bool {
        *self == HeldAges::default()
    }
}

/// Everything the program reads.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct InputImage {
    pub di: [bool; DigitalInput::COUNT],
    pub tag: TagInput,
    pub servo: ServoFeedback,
    /// `None` when the station has no load cell.
    pub scale: Option<ScaleInput>,
    pub links: LinkStatus,
    /// Left out of a trace record while no device's data is held; absent in a trace recorded
    /// before session 57, so read as none held (nothing to date).
    #[serde(default, skip_serializing_if = "HeldAges::is_none")]
    pub held: HeldAges,
}

impl InputImage {
    pub fn get(&self, s: DigitalInput) -> bool {
        self.di[s.index()]
    }
    pub fn set(&mut self, s: DigitalInput, v: bool) {
        self.di[s.index()] = v;
    }
}

/// A command to the servo drive. A new command is one with a new `seq`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ServoCommandKind {
    /// Nothing commanded yet.
    #[default]
    None,
    /// Absolute move (the seed's DRVA).
    MoveAbs {
        target_pulses: i32,
        speed_pps: u32,
        accel_pps2: u32,
    },
    /// Decelerate to a stop where the baffle is.
    Stop,
    /// Immediate halt of the pulse train (emergency stop).
    Halt,
    /// Reference run to the home switch (the seed's ZRN).
    Home { speed_pps: u32 },
    /// Clear a drive alarm.
    ResetAlarm,
}

/// The servo command slot of the output image.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ServoCommand {
    pub seq: u32,
    pub kind: ServoCommandKind,
}

/// Everything the program writes.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct OutputImage {
    pub dq: [bool; DigitalOutput::COUNT],
    pub servo: ServoCommand,
}

impl OutputImage {
    pub fn get(&self, s: DigitalOutput) -> bool {
        self.dq[s.index()]
    }
    pub fn set(&mut self, s: DigitalOutput, v: bool) {
        self.dq[s.index()] = v;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A known drive alarm code is named with its meaning; an unknown one by its number.
    #[test]
    fn a_drive_alarm_is_named_when_its_code_is_known() {
        let d = drive_alarm_detail(DRIVE_ALARM_ERROR_EXCESSIVE);
        assert!(
            d.starts_with("servo drive alarm code 82 (0x0052): AL.52 error excessive")
                && d.contains("following error"),
            "{d}"
        );
        assert_eq!(drive_alarm_detail(21), "servo drive alarm code 21");
        // Every code of the table is one code, none is 0 (no alarm).
        let mut codes: Vec<u16> = DRIVE_ALARM_CODES.iter().map(|(c, _)| *c).collect();
        codes.sort();
        codes.dedup();
        assert_eq!(codes.len(), DRIVE_ALARM_CODES.len());
        assert!(!codes.contains(&0));
    }

    #[test]
    fn names_and_aliases_resolve() {
        for &s in DigitalInput::ALL {
            assert_eq!(DigitalInput::from_name(s.name()), Some(s));
            assert_eq!(DigitalInput::from_name(s.seed_alias()), Some(s));
        }
        assert_eq!(DigitalInput::from_name("X3"), Some(DigitalInput::EstopOk));
        assert_eq!(DigitalInput::from_name("X0"), Some(DigitalInput::AutoMode));
        assert_eq!(DigitalInput::from_name("nope"), None);
        // The X0 conflict is resolved: only one meaning per alias.
        let mut aliases: Vec<_> = DigitalInput::ALL.iter().map(|s| s.seed_alias()).collect();
        aliases.sort();
        aliases.dedup();
        assert_eq!(aliases.len(), DigitalInput::COUNT);
    }
}
