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

/// What to check when a serial port does not open, for the causes a technician meets:
/// the adapter not plugged in (or another name), the station's user outside the port's
/// group, another program holding the port.
fn serial_hint(e: &tokio_serial::Error) -> &'static str {
    use std::io::ErrorKind as Io;
    use tokio_serial::ErrorKind;
    match e.kind {
        ErrorKind::Io(Io::NotFound) => {
            " (no such port: is the RS-485 adapter plugged in? `ls /dev/serial/by-id/` names \
             the ports there are)"
        }
        ErrorKind::Io(Io::PermissionDenied) => {
            " (no permission: the station's user needs the port's group, usually `dialout`)"
        }
        ErrorKind::NoDevice => {
            " (the port is busy: another program holds it; `fuser PATH` names it)"
        }
        _ => "",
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
    /// A serial port could not be opened (with what to check, for the common causes).
    #[error("serial line {line} ({path}): {source}{}", serial_hint(source))]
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A port that is not there says to check the adapter, one without permission names
    /// the group, a busy one the holder; other causes get no guess.
    #[tokio::test]
    async fn a_serial_port_that_does_not_open_says_what_to_check() {
        let mut line = crate::config::BusConfig::default().lines.remove(0);
        if let crate::config::Transport::Rtu { path, .. } = &mut line.transport {
            *path = "/dev/feedstation-no-such-port".into();
        }
        let e = crate::client::open_serial(&line).unwrap_err().to_string();
        assert!(
            e.starts_with("serial line rs485 (/dev/feedstation-no-such-port): ")
                && e.contains("is the RS-485 adapter plugged in?"),
            "{e}"
        );
        let hint = |kind| serial_hint(&tokio_serial::Error::new(kind, "x"));
        let io = tokio_serial::ErrorKind::Io;
        assert!(hint(io(std::io::ErrorKind::PermissionDenied)).contains("dialout"));
        assert!(hint(tokio_serial::ErrorKind::NoDevice).contains("busy"));
        assert_eq!(hint(tokio_serial::ErrorKind::InvalidInput), "");
    }
}
