//! Events and alarms the program raises: what happened, when, on which animal.
//!
//! The program emits them as plain data; the scan engine forwards them to the log, the
//! ledger and the HMI. Alarms are also states in the program (see `program::Safety`).

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::learning::Learned;

/// A condition that stops feeding until it clears (and, for latched ones, until reset).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Alarm {
    /// Emergency stop pressed (latched until released and reset).
    EstopPressed,
    /// Upper travel limit switch reached (latched).
    UpperLimitHit,
    /// The servo drive reports an alarm code (latched).
    ServoAlarm,
    /// The baffle stayed open longer than the configured maximum (latched).
    MaxOpenTime,
    /// The servo did not reach its target in time (latched).
    MoveTimeout,
    /// Homing did not complete in time (latched).
    HomingFailed,
    /// After closing, position or home switch do not confirm the baffle is closed (latched).
    CloseNotVerified,
    /// RFID reader not answering.
    ReaderLost,
    /// Servo drive not answering (latched if it happens while open).
    ServoLinkLost,
    /// Digital I/O module not answering (latched: it always faults the station, and the
    /// fault keeps its cause until the reset).
    DioLost,
    /// Load cell not answering.
    ScaleLost,
    /// The ledger cannot record: no new feed starts.
    LedgerFailed,
    /// The bin level sensor reports no feed.
    BinEmpty,
    /// The load cell did not change while the gate was open (gravimetric mode).
    StuckLoadCell,
    /// The wall clock is behind the newest feed the ration policy knows of (not set after a
    /// reboot, or stepped back): no feed starts until it passes it.
    ClockBehindLedger,
    /// The drive dropped its reference outside a reference run (a drive that restarted): its
    /// position is unknown, nothing moves by an absolute move and no feed starts until the
    /// reset's reference run (latched).
    ReferenceLost,
}

impl Alarm {
    /// Alarms that stay raised after their cause clears until a manual reset.
    pub fn latched(self) -> bool {
        !matches!(
            self,
            Alarm::ReaderLost | Alarm::ScaleLost | Alarm::BinEmpty | Alarm::ClockBehindLedger
        )
    }

    /// What the technician does about the alarm, in a short sentence: the one table the
    /// panel's status and the log's `alarm` line both use. A latched alarm's remedy ends
    /// with the reset it needs.
    pub fn remedy(self) -> &'static str {
        match self {
            Alarm::EstopPressed => "release the emergency stop, then press reset",
            Alarm::UpperLimitHit => {
                "check why the baffle went past its top (drive, coupling), then press reset"
            }
            Alarm::ServoAlarm => {
                "look the drive's alarm code up in its manual, clear the cause, then press reset"
            }
            Alarm::MaxOpenTime => "check the baffle and the drive for a jam, then press reset",
            Alarm::MoveTimeout => {
                "check the baffle for a jam and the drive's power, then press reset"
            }
            Alarm::HomingFailed => {
                "check the home switch and its cable and the baffle for a jam, then press reset"
            }
            Alarm::CloseNotVerified => {
                "check that the baffle is closed and the home switch works, then press reset"
            }
            Alarm::ReaderLost => "check the RFID reader's cable and power; it clears by itself",
            Alarm::ServoLinkLost => "check the drive's bus cable and power, then press reset",
            Alarm::DioLost => "check the I/O module's bus cable and power, then press reset",
            Alarm::ScaleLost => "check the load cell's cable and power; it clears by itself",
            Alarm::LedgerFailed => {
                "check the ledger's disk (space, permissions) in the log, then press reset"
            }
            Alarm::BinEmpty => "refill the hopper; feeding waits until the level sensor sees feed",
            Alarm::StuckLoadCell => {
                "check the load cell and the trough for a jam or a loose cable, then press reset"
            }
            Alarm::ClockBehindLedger => {
                "check the station's clock (timedatectl): if it is wrong, set it and this clears \
                 by itself; if it is right, the ledger's newest feeds are dated ahead: \
                 `feedstation ledger future` lists them and `feedstation ledger retime` moves them \
                 back"
            }
            Alarm::ReferenceLost => "press reset: the reference run homes the drive",
        }
    }
}

/// Why a reset was refused: a cause that is still present. The first one found, in the
/// order the program checks them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ResetRefused {
    /// The emergency stop is still pressed.
    EstopPressed,
    /// The upper limit switch is on (outside a fault or an e-stop).
    UpperLimit,
    /// The servo drive is not answering.
    ServoLink,
    /// The digital I/O module is not answering.
    DioLink,
}

impl Alarm {
    /// Every alarm, in declaration order.
    pub const ALL: [Alarm; 16] = [
        Alarm::EstopPressed,
        Alarm::UpperLimitHit,
        Alarm::ServoAlarm,
        Alarm::MaxOpenTime,
        Alarm::MoveTimeout,
        Alarm::HomingFailed,
        Alarm::CloseNotVerified,
        Alarm::ReaderLost,
        Alarm::ServoLinkLost,
        Alarm::DioLost,
        Alarm::ScaleLost,
        Alarm::LedgerFailed,
        Alarm::BinEmpty,
        Alarm::StuckLoadCell,
        Alarm::ClockBehindLedger,
        Alarm::ReferenceLost,
    ];

    /// The alarm's name in words: the panel's (its page's `ALARM_TEXT`, which
    /// tests/hmi.rs holds to this table) and the program's own texts.
    pub fn title(self) -> &'static str {
        match self {
            Alarm::EstopPressed => "Emergency stop pressed",
            Alarm::UpperLimitHit => "Upper limit switch reached",
            Alarm::ServoAlarm => "Servo drive alarm",
            Alarm::MaxOpenTime => "Baffle open too long",
            Alarm::MoveTimeout => "Servo did not reach its target",
            Alarm::HomingFailed => "Homing failed",
            Alarm::CloseNotVerified => "Baffle not confirmed closed",
            Alarm::ReaderLost => "RFID reader not answering",
            Alarm::ServoLinkLost => "Servo drive not answering",
            Alarm::DioLost => "I/O module not answering",
            Alarm::ScaleLost => "Load cell not answering",
            Alarm::LedgerFailed => "Ledger cannot record",
            Alarm::BinEmpty => "Bin empty",
            Alarm::StuckLoadCell => "Load cell did not change",
            Alarm::ClockBehindLedger => "Clock behind the ledger",
            Alarm::ReferenceLost => "Servo drive lost its reference: reset to home it",
        }
    }
}

impl ResetRefused {
    /// The cause in words, with what to do.
    pub fn text(self) -> &'static str {
        match self {
            ResetRefused::EstopPressed => {
                "the emergency stop is still pressed: release it, then reset"
            }
            ResetRefused::UpperLimit => {
                "the upper limit switch is on: move the baffle off it, then reset"
            }
            ResetRefused::ServoLink => {
                "the drive is not answering: check its bus cable and power, then reset"
            }
            ResetRefused::DioLink => {
                "the I/O module is not answering: check its bus cable and power, then reset"
            }
        }
    }
}

/// How a feed ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeedOutcome {
    /// Held for the planned time and closed normally.
    Completed,
    /// Stopped early by the program (e-stop, fault, shutdown) with the baffle closed under
    /// control.
    Aborted,
    /// Lost: the controller could not follow the feed to its end (comms lost while open,
    /// crash); the mass is an estimate.
    Interrupted,
}

/// What happened.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EventKind {
    /// A validated tag was read.
    TagRead { tag: u64 },
    /// A frame failed its check.
    TagInvalid { words: [u16; 4] },
    /// The same tag again within the repeat window: ignored.
    TagRepeatIgnored { tag: u64 },
    /// A validated tag that is not on the roster: no feed.
    UnknownTag { tag: u64 },
    /// The animal's profile is missing or ambiguous: feed inhibited.
    NoProfile { tag: u64, profile: String },
    /// The ration cannot be dispensed with this profile (below the stroke mass, no flow).
    RationNotFeasible { tag: u64, reason: String },
    /// Mode `learning`: the ration needs a hold beyond the maximum open time on the learned
    /// curve only (the configured curve plans it): the feed is planned with the longest hold
    /// the open time allows, `predicted_g` of `target_g` (under-fed, measured, and the factor
    /// learned from it follows the hopper back). `reason` is why the full ration was refused.
    RationCapped {
        tag: u64,
        target_g: f64,
        predicted_g: f64,
        hold_ms: f64,
        rate_factor: f64,
        reason: String,
    },
    /// The allowance policy refused the visit (no allowance left, outside a meal window).
    NotFed { tag: u64, reason: String },
    /// A feed was planned and its intent sent to the ledger.
    FeedPlanned {
        feed_id: u64,
        tag: u64,
        target_g: f64,
        predicted_g: f64,
        hold_ms: f64,
        /// Why the target is less than the roster's ration (the ration policy's limit:
        /// [`crate::rations::MealDecision::Feed`]'s `trimmed`); none for the full ration.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        trimmed: Option<String>,
    },
    /// The baffle reached the opening; the timed hold started.
    FeedHoldStarted { feed_id: u64 },
    /// The animal left the entrance (clear for [`crate::program::ANIMAL_LEFT_MS`]) while its
    /// feed ran or settled: the trough's reading is no measurement of the feed (the feed
    /// ends with none, teaches nothing, and a gravimetric one closes on its planned hold).
    AnimalLeft { feed_id: u64, tag: u64 },
    /// The feed ended.
    FeedEnded {
        feed_id: u64,
        tag: u64,
        outcome: FeedOutcome,
        target_g: f64,
        estimated_g: f64,
        /// What kind of number `estimated_g` is ([`crate::ledger::FeedResult::basis`]; None
        /// in an event recorded before it was kept).
        #[serde(default)]
        basis: Option<crate::ledger::EstimateBasis>,
        /// The load cell's settled reading of the feed, g: the mass the ledger counts for it
        /// (the result's `measured_g`); None for a feed not measured (no cell, no settled
        /// reading, the animal left), which is charged its estimate. Absent in an event from
        /// before session 57.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        measured_g: Option<f64>,
    },
    /// An alarm was raised.
    AlarmRaised { alarm: Alarm, detail: String },
    /// An alarm cleared (its cause is gone and, if latched, a reset was given).
    AlarmCleared { alarm: Alarm },
    /// A reset was given; `accepted` is false if a cause was still present, `refused`
    /// saying which (None when accepted, and in a trace recorded before it was kept).
    Reset {
        accepted: bool,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        refused: Option<ResetRefused>,
    },
    /// The cause that kept a reset from being accepted went (a link answering again, the
    /// e-stop released), and these latched alarms wait for one: a reset now clears them.
    ResetReady { alarms: Vec<Alarm> },
    /// Feeding was paused (`paused`) or resumed from the panel ([`crate::program::Command::Inhibit`]):
    /// said when it changes, so a station left paused is seen to be.
    FeedingPaused { paused: bool },
    /// The reference run finished.
    Homed,
    /// Power-up (a start, a reset) with the baffle off closed or where it is not known: it
    /// is closed at the feed speed before the reference run (`fast`, the drive kept its
    /// reference), or by the reference run at the homing speed; `why` says which and why,
    /// `from_mm` is the opening read, where the drive is referenced.
    PowerUpClose {
        fast: bool,
        from_mm: Option<f64>,
        why: String,
    },
    /// The learned correction of a pellet class and opening changed.
    Learned {
        key: String,
        rate_factor: f64,
        /// The key's learned preact, g (gravimetric mode); None where it has learned none
        /// (mode `learning` learns no preact: the figure shown before was the model's seed,
        /// not a learned one; review s57). An event recorded before it could be None holds
        /// the figure it had.
        preact_g: Option<f64>,
        /// What the daemon saves (see [`LearnedState`]).
        #[serde(skip)]
        state: LearnedState,
    },
    /// Mode `learning` found the rate falling with the mass dispensed since the refill (the
    /// bin nearing empty), from `knee_g`, by `slope_pct_per_kg`.
    FillFall { knee_g: f64, slope_pct_per_kg: f64 },
    /// The fill term's fit no longer shows a fall: dropped.
    FillFallDropped,
    /// The bin level sensor reports feed again after empty: a refill. `state` is the learned
    /// state with the fill term restarted (see [`LearnedState`]).
    RefillSeen {
        dispensed_g: f64,
        #[serde(skip)]
        state: LearnedState,
    },
    /// The baffle stood open outside a feed (a jog in maintenance, a reference run from an
    /// opening, a fault's halt) and was read closed again: `estimated_g` is what the rate
    /// curve gives for the openings read while it stood open, on the curve of the latest
    /// feed's profile (the bin's pellets). It is added to the fill term's mass dispensed
    /// since the refill; `state` is the learned state with it (see [`LearnedState`]). An
    /// estimate of what left the hopper, not an animal's feed: no ledger row.
    DischargedOutsideFeed {
        estimated_g: f64,
        cause: String,
        #[serde(skip)]
        state: LearnedState,
    },
    /// A feed's measurement was rejected as an outlier and taught nothing. `state` is there
    /// when the outlier screen kept the rejection (see [`LearnedState`]); a measurement that
    /// never reached the screen (no reading of the rate) changed nothing and has none, but
    /// for a gravimetric feed closed at its hold limit, which taught its key the flow it
    /// delivered (not the preact).
    LearnRejected {
        key: String,
        ratio: f64,
        #[serde(skip)]
        state: LearnedState,
    },
    /// The wall clock stepped by `by_ms` (forward if positive) against the monotonic clock
    /// between two scans: a time service's step or a clock set by hand. The event's
    /// `wall_ms` is the new reading; `from_wall_ms` what the clock would have read without
    /// the step. Feeds recorded after a bogus forward step are dated ahead and can be moved
    /// back by that step (`feedstation ledger future` lists it, `retime` moves them).
    WallClockStepped { by_ms: i64, from_wall_ms: i64 },
    /// Consecutive outliers of a key agreed with each other: a lasting change, not noise.
    /// The key's history starts again from them (`median`: their median observation, a
    /// class factor or a preact in g) and this feed is learned from.
    LearnReseeded { key: String, median: f64 },
    /// The program entered a new state.
    State { state: String },
    /// The I/O side (the field bus task, or the simulated plant's thread) ended before it
    /// was told to, `reason` saying how (with a panic's message); every link now reads
    /// down. The program reports it as it takes the daemon's [`crate::program::Command::IoEnded`].
    IoEnded { reason: String },
}

/// The program's whole persisted learned state after the change an event reports
/// ([`Learned::persisted`]: factors, preacts, the outlier screen's windows, the fill term),
/// for the daemon to save as `learned.json` as it logs the event, so that a crash keeps what
/// the orderly stop would have saved. In-process only: never serialized (the ledger, the
/// panel and the logs see the key and the values), `None` when an event is read back.
pub type LearnedState = Option<Arc<Learned>>;

/// An event with its time stamps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// Monotonic time since the program started, ms.
    pub t_ms: f64,
    /// Wall-clock time, ms since the Unix epoch.
    pub wall_ms: i64,
    #[serde(flatten)]
    pub kind: EventKind,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A reset event recorded before the cause was kept still reads (no cause), and one
    /// with a cause keeps it through JSON.
    #[test]
    fn a_reset_event_reads_with_and_without_its_cause() {
        let old: EventKind = serde_json::from_str(r#"{"kind":"reset","accepted":false}"#).unwrap();
        assert_eq!(
            old,
            EventKind::Reset {
                accepted: false,
                refused: None
            }
        );
        let new = EventKind::Reset {
            accepted: false,
            refused: Some(ResetRefused::EstopPressed),
        };
        let json = serde_json::to_string(&new).unwrap();
        assert!(json.contains(r#""refused":"estop_pressed""#), "{json}");
        assert_eq!(serde_json::from_str::<EventKind>(&json).unwrap(), new);
        assert!(
            ResetRefused::EstopPressed
                .text()
                .starts_with("the emergency stop is still pressed")
        );
    }

    /// Every latched alarm's remedy ends with the reset it needs; the others say they
    /// clear by themselves or what clears them.
    #[test]
    fn remedies_say_whether_a_reset_is_needed() {
        use Alarm::*;
        let all = [
            EstopPressed,
            UpperLimitHit,
            ServoAlarm,
            MaxOpenTime,
            MoveTimeout,
            HomingFailed,
            CloseNotVerified,
            ReaderLost,
            ServoLinkLost,
            DioLost,
            ScaleLost,
            LedgerFailed,
            BinEmpty,
            StuckLoadCell,
            ClockBehindLedger,
            ReferenceLost,
        ];
        for a in all {
            let r = a.remedy();
            assert!(!r.is_empty(), "{a:?}");
            assert_eq!(a.latched(), r.contains("reset"), "{a:?}: {r}");
        }
        assert!(BinEmpty.remedy().starts_with("refill the hopper"));
    }
}
