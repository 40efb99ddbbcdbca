//! Shared helpers of the ledger integration tests: a test configuration, local times,
//! feed intents and results.
#![allow(dead_code)]

use ledger::{LedgerConfig, SqliteStore};
use plc::events::FeedOutcome;
use plc::ledger::{EstimateBasis, FeedIntent, FeedResult};

/// A station in Asia/Shanghai (UTC+8, no DST): reset 04:00, three windows, the night one
/// crossing midnight, a 50 g minimum meal, one ewe with an explicit 1000 g allowance and one
/// with a computed allowance.
pub const CONFIG: &str = r#"
path = "state/ledger.db"
time_zone = "Asia/Shanghai"
day_reset_local = "04:00"
min_meal_g = 50.0

[[meal]]
name = "morning"
start_local = "06:00"
end_local = "09:00"
share_pct = 40.0

[[meal]]
name = "evening"
start_local = "17:00"
end_local = "20:00"
share_pct = 35.0

[[meal]]
name = "night"
start_local = "22:00"
end_local = "02:00"
share_pct = 25.0

[[animal]]
tag = 236
name = "ewe-236"
class = "ewe"
stage = "maintenance"
body_weight_kg = 51.3
profile = "Ewe"
daily_allowance_g = 1000.0

[[animal]]
tag = 300
name = "lamb-300"
class = "lamb"
stage = "early_weaned_lamb"
body_weight_kg = 15.2
profile = "Lamb"
"#;

pub fn config() -> LedgerConfig {
    toml::from_str(CONFIG).expect("test config parses")
}

/// A new ledger file in a temporary directory with the test configuration saved and its
/// roster seeded as of `roster_since_ms`: the directory (keep it alive), the file, the store.
pub fn new_ledger(roster_since_ms: i64) -> (tempfile::TempDir, std::path::PathBuf, SqliteStore) {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("ledger.db");
    let cfg = config();
    let mut s = SqliteStore::open(&p).unwrap();
    s.save_config(&cfg).unwrap();
    s.seed_roster(&cfg.animals, roster_since_ms).unwrap();
    (dir, p, s)
}

pub fn config_with(extra_top: &str) -> LedgerConfig {
    toml::from_str(&format!("{extra_top}\n{CONFIG}")).expect("test config parses")
}

/// Epoch ms of a local time "YYYY-MM-DDTHH:MM" in `tz`.
pub fn at_tz(tz: &str, local: &str) -> i64 {
    let dt: jiff::civil::DateTime = local.parse().expect("local time");
    dt.to_zoned_datetime(jiff::tz::TimeZone::get(tz).unwrap())
        .unwrap()
        .timestamp()
        .as_millisecond()
}

/// Epoch ms of a local time in Asia/Shanghai.
pub fn at(local: &str) -> i64 {
    at_tz("Asia/Shanghai", local)
}

pub fn intent(id: u64, tag: u64, target: f64, wall_ms: i64) -> FeedIntent {
    FeedIntent {
        feed_id: id,
        tag,
        animal: format!("animal-{tag}"),
        profile: "Ewe".into(),
        pellet_class: "B".into(),
        baffle_mm: 28.0,
        target_g: target,
        predicted_g: target,
        hold_ms: target / 0.602,
        wall_ms,
    }
}

pub fn result(id: u64, grams: f64, measured: Option<f64>, wall_ms: i64) -> FeedResult {
    FeedResult {
        feed_id: id,
        outcome: FeedOutcome::Completed,
        actual_hold_ms: grams / 0.602,
        estimated_g: grams,
        measured_g: measured,
        closed_wall_ms: wall_ms,
        basis: Some(EstimateBasis::Positions),
        unread_ms: Some(0.0),
    }
}
