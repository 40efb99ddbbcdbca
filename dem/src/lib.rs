//! `dem`: an embedded discrete element engine for pelleted feed discharging from the
//! feeding-trough hopper.
//!
//! The engine ([`world::World`]) holds plain data sets (bodies, spheres, contacts, walls) and a
//! step is a pipeline of named stages ([`pipeline`]) with per-stage counters. Rayon is used only
//! in [`exec`]. Scenarios ([`scenario`]) build the hopper discharge, the angle-of-repose heap,
//! a Beverloo slot and the LIGGGHTS wedge benchmark; [`cli`] exposes the `rates` and `bench`
//! subcommands.

pub mod cli;
pub mod clump;
pub mod contact;
pub mod dump;
pub mod exec;
pub mod material;
pub mod mesh;
pub mod pipeline;
pub mod rate_run;
pub mod scenario;
pub mod snapshot;
pub mod world;

pub use world::World;

/// Three-vector of f64 used throughout the engine.
pub type V3 = nalgebra::Vector3<f64>;

/// Lower-case hex of `bytes` (the digests of cache keys, STL files and bench states).
pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Every error the engine reports.
#[derive(Debug, thiserror::Error)]
pub enum DemError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: cannot write: {source}")]
    Write {
        path: String,
        source: std::io::Error,
    },
    #[error("{table} line {line}, field `{field}`: {problem}")]
    Table {
        table: String,
        line: usize,
        field: String,
        problem: String,
    },
    #[error("STL {path}: {problem}")]
    Stl { path: String, problem: String },
    /// A settled bed that cannot be read or does not fit the case (`line` of the file when
    /// one line is at fault).
    #[error("settled bed {path}{}: {problem}", line.map(|l| format!(" line {l}")).unwrap_or_default())]
    Bed {
        path: String,
        line: Option<usize>,
        problem: String,
    },
    #[error("invalid configuration: {0}")]
    Config(String),
    /// No directory for the result caches: neither `XDG_CACHE_HOME` nor `HOME` is an
    /// absolute path (a service without a user's home) and no `--cache-dir` was given
    /// (`rate_run::cache_dir_from`). Not a fault of the configuration, which it used to be
    /// reported as.
    #[error(
        "no cache directory for the DEM's results: neither XDG_CACHE_HOME nor HOME is set to \
         an absolute path; set one of them (the cache is then $XDG_CACHE_HOME/feedstation-dem \
         or $HOME/.cache/feedstation-dem), or give --cache-dir DIR (rates, discharge and drum \
         also run without a cache with --no-cache)"
    )]
    NoCacheDir,
    /// A heap test whose column still stands after its walls were lifted (too cohesive for
    /// the test to measure an angle).
    #[error("heap did not form: {0}")]
    HeapStands(String),
    #[error("unknown pellet class `{0}` (known: A, B, C)")]
    UnknownClass(String),
    #[error("simulation became unstable at step {step}: {problem}")]
    Unstable { step: u64, problem: String },
    /// A rate-table entry that can hold neither a rate nor a clog: its cases passed no feed
    /// (a zero steady rate) without clogging by the clog rule (`rate_run::aggregate`).
    #[error("rate table entry class {class} at {baffle_mm} mm: {problem}")]
    NoRate {
        class: String,
        baffle_mm: f64,
        problem: String,
    },
    /// Entries of a rate table whose flowing replicates drained before the steady-rate window
    /// (`rate_run::aggregate`): each entry's cases, and what to change.
    #[error("no steady rate for {entries}: {problem}")]
    NoSteadyRate { entries: String, problem: String },
    #[error("snapshot {path}: {problem}")]
    Snapshot { path: String, problem: String },
    #[error(transparent)]
    Rates(#[from] rates::RateError),
}
