//! The `feedstation` binary's library: wiring of the crates into a station.
//!
//! - [`config`]: the station TOML file (typed sections, located errors, embedded default).
//! - [`sim`]: the program and the simulated plant in virtual time (tests, replays, benches).
//! - [`daemon`]: the real-time station: scan thread, plant or field bus, ledger, logs, signals.
//! - [`trace`]: `--record` traces of the I/O image and their replay.
//! - [`bench`]: `feedstation bench ...`.
//! - [`baffle_marker`]: the state directory's note that the baffle may stand open.
//! - [`durable`]: small state files replaced whole.

pub mod baffle_marker;
pub mod bench;
pub mod config;
pub mod daemon;
pub mod durable;
pub mod sim;
pub mod trace;

/// Errors of the station wiring.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{0}")]
    Config(#[from] config::ConfigError),
    #[error(transparent)]
    Program(#[from] plc::program::ProgramError),
    #[error(transparent)]
    Plant(#[from] plant::PlantError),
    #[error(transparent)]
    Store(#[from] plc::ledger::StoreError),
    #[error("{context}: {source}")]
    Io {
        context: String,
        source: std::io::Error,
    },
    #[error("{0}")]
    Other(String),
}
