//! Typed errors of the field bus crate: configuration problems, transport failures, and the
//! outcome of one Modbus transaction.

use thiserror::Error;

/// One problem found by [`crate::BusConfig::validate`], naming the offending field.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigProblem {
    /// Dotted path of the field inside the `[bus]` section, e.g. `line[0].baud`.
    pub field: String,
    /// What is wrong with it.
    pub message: String,
}

impl std::fmt::Display for ConfigProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "bus.{}: {}", self.field, self.message)
    }
}

/// Why a `[bus]` section could not be read ([`crate::BusConfig::from_toml_str`]): where in
/// the text and in which field, and what is wrong. A file's name is added by the caller
/// ([`BusError::ConfigFile`]).
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ConfigParseError {
    /// The text is not TOML, or a value does not fit its field (an unknown field, a wrong
    /// type, a value that is not one of the field's choices).
    #[error("line {line}, column {column}: {}{message}", field_prefix(.field))]
    Invalid {
        /// 1-based line of the offending text.
        line: usize,
        /// 1-based column (in characters) of the offending text.
        column: usize,
        /// Dotted path of the field as written in the file (`bus.servo.word_order`), best
        /// effort: the key on the offending line under its table; empty when unknown.
        field: String,
        /// What is wrong, without the location.
        message: String,
    },
    /// As [`ConfigParseError::Invalid`], where the parser could not say where.
    #[error("{message}")]
    Unlocated {
        /// What is wrong.
        message: String,
    },
}

fn field_prefix(field: &str) -> String {
    if field.is_empty() {
        String::new()
    } else {
        format!("{field}: ")
    }
}

/// Errors of the bus masters and the simulators.
#[derive(Debug, Error)]
pub enum BusError {
    /// The configuration did not validate.
    #[error("invalid bus configuration: {}", .0.iter().map(|p| p.to_string()).collect::<Vec<_>>().join("; "))]
    Config(Vec<ConfigProblem>),
    /// A configuration file could not be read or parsed.
    #[error("bus configuration {path}: {message}")]
    ConfigFile { path: String, message: String },
    /// A serial port could not be opened.
    #[error("serial line {line} ({path}): {source}")]
    Serial {
        line: String,
        path: String,
        #[source]
        source: tokio_serial::Error,
    },
    /// A socket or serial I/O error.
    #[error("{context}: {source}")]
    Io {
        context: String,
        #[source]
        source: std::io::Error,
    },
    /// A bus task ended abnormally.
    #[error("bus task for line {line} failed: {message}")]
    Task { line: String, message: String },
}

impl BusError {
    pub(crate) fn io(context: impl Into<String>, source: std::io::Error) -> Self {
        BusError::Io {
            context: context.into(),
            source,
        }
    }
}

/// Why one Modbus transaction (one attempt) failed.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum TransactionError {
    /// No (complete) answer within the timeout.
    #[error("timeout after {0} ms")]
    Timeout(u64),
    /// Bytes arrived but did not form a frame with a valid CRC (RTU), or were undecodable.
    #[error("CRC/framing error ({0} bytes received)")]
    CrcFraming(usize),
    /// The device answered with a Modbus exception.
    #[error("exception code {0:#04x}")]
    Exception(u8),
    /// An answer arrived that does not belong to this request (other unit, function,
    /// transaction, length or echo): it is discarded, never used.
    #[error("answer does not match the request: {0}")]
    Mismatch(String),
    /// The transport failed (port gone, connection refused or reset).
    #[error("transport: {0}")]
    Transport(String),
}
