//! Model validation for the feed model: reads bench logs (one row per timed feed), computes the
//! residuals of the project's prediction, screens every column for structure left in them,
//! fits a library of physically named extensions, selects one by information criterion and
//! grouped cross-validation, and reports the cause (or that there is none) with its held-out
//! gain. [`synth`] generates bench logs from a plant with one hidden effect for the tests.
//!
//! Pipeline: [`data::read_csv`] → [`baseline::Baseline::compute`] → [`sanity::check`] (unit
//! mistakes, no spread) → [`screen::screen`] → [`effects`] (fit) → [`analysis::analyze`] →
//! [`report`] (text / JSON) and [`plots`].

pub mod analysis;
pub mod baseline;
pub mod cli;
pub mod data;
pub mod effects;
pub mod paper;
pub mod plots;
pub mod report;
pub mod sanity;
pub mod screen;
pub mod stats;
pub mod synth;

pub use analysis::{Analysis, AnalysisOptions, analyze};
pub use data::{Dataset, read_csv, read_csv_str};

/// Everything that can go wrong in a validation run.
///
/// Each message carries its cause's text, so none of them is also an error `source`: a
/// caller that prints the chain (`feedstation`'s `{:#}`) prints each message once.
#[derive(Debug, thiserror::Error)]
pub enum ValidationError {
    #[error("{path}: cannot read: {error}")]
    Io { path: String, error: std::io::Error },
    /// The report could not be written to standard output (the I/O error kept as the
    /// source: `main` tells a reader that went away, `BrokenPipe`, from a full disk).
    #[error("standard output: cannot write the report: {0}")]
    Output(#[source] std::io::Error),
    #[error("{origin}: line {line}: {problem}")]
    Csv {
        origin: String,
        line: u64,
        problem: String,
    },
    #[error(
        "{origin}: missing required column `{column}` (required: class, baffle_mm, open_ms, measured_g)"
    )]
    MissingColumn { origin: String, column: String },
    /// A required column missing while a header cell is its name with a unit after it
    /// (`measured_g (g)`, `baffle (mm)`): `index` is the cell's column, from 1.
    #[error(
        "{origin}: line 1: missing required column `{column}`: header column {index} is `{header}`; write the name without its unit (`{column}`)"
    )]
    MissingColumnUnit {
        origin: String,
        column: String,
        index: usize,
        header: String,
    },
    #[error(
        "{origin}: only {good} good rows of {total} (at least {min} are needed); bad rows:\n{details}"
    )]
    TooFewRows {
        origin: String,
        good: usize,
        total: usize,
        min: usize,
        details: String,
    },
    /// A log no feed could have produced: a column in the wrong unit, or rows that carry no
    /// spread to test anything on ([`sanity`]).
    #[error("{origin}: `{column}`: {problem}; the log is not analysed")]
    Implausible {
        origin: String,
        column: String,
        problem: String,
    },
    #[error("rate table: {0}")]
    Rates(rates::RateError),
    /// Servo limits the stroke model cannot work with (the message names them).
    #[error("{0}")]
    Limits(rates::stroke::PlanError),
    #[error("plots: cannot write {path}: {problem}")]
    Plot { path: String, problem: String },
    #[error("invalid option: {0}")]
    Option(String),
}

impl From<rates::RateError> for ValidationError {
    fn from(e: rates::RateError) -> Self {
        ValidationError::Rates(e)
    }
}
