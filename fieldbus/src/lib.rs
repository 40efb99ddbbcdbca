//! fieldbus: Modbus RTU and Modbus TCP bus masters for the station's RFID reader, servo drive
//! and digital I/O module, feeding the PLC's process image; and device simulators that speak
//! real Modbus frames, backed by the simulated plant, with fault injection.
//!
//! Entry points: [`run_io`] (the I/O side of the scan), [`BusConfig`] (the `[bus]` section),
//! [`sim`] (simulators), [`cli`] (the `simulate` subcommand), [`regmap::registers_markdown`]
//! (generates `docs/registers.md`).

pub mod bench_plant;
pub mod cli;
pub mod client;
pub mod config;
pub mod error;
pub mod frame;
pub mod heartbeat;
pub mod master;
pub mod plant_backend;
pub mod regmap;
pub mod sim;
pub mod stats;
pub mod tag;

pub use config::{
    BusConfig, FaultConfig, FaultSpec, IoMap, LineConfig, LinkConfig, Parity, Transport,
};
pub use error::{BusError, ConfigParseError, ConfigProblem, TransactionError};
pub use master::{run_io, run_io_with_stats};
pub use stats::{BusStats, DeviceStats};
