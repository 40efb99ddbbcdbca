//! The soft PLC of the feeding station.
//!
//! - [`image`]: the process image (named signals) the program reads and writes.
//! - [`config`]: the program's typed, validated configuration.
//! - [`program`]: the station program, pure logic over the image and an injected clock.
//! - [`learning`]: what mode `learning` learns from the load cell (class factors, fill term).
//! - [`conversions`]: the load cell's conversion interval, learned from its readings.
//! - [`scan`]: the 1 ms scan engine on its own thread, and the exchange with the I/O tasks.
//! - [`ledger`], [`rations`]: the ports through which the program records feeds and asks for
//!   meal sizes without waiting on storage.
//! - [`events`]: what the program reports.

pub mod config;
pub mod conversions;
pub mod events;
pub mod image;
pub mod learning;
pub mod ledger;
pub mod program;
pub mod rations;
pub mod scan;
pub mod tag;
