//! The baffle marker: a file in the station's state directory that is there while the
//! baffle may stand open (a move commanded since it was last read closed and at rest, or a
//! reason the program has not confirmed it closed: [`plc::program::Program::baffle_unconfirmed`]).
//!
//! A run that dies (a crash, a kill, a power cut) with the baffle lifted leaves the file
//! behind, and the next start takes it as a previous run that left the baffle maybe open:
//! that run must read the baffle closed to end as a clean stop
//! ([`plc::program::Program::set_left_open_before`]). A feed left open says the same through
//! the ledger; the marker covers what the ledger does not record: a jog in maintenance, a
//! reference run, a feed's close that never ended. The daemon writes it as the scan's status
//! changes (within a few milliseconds of the move's command: a crash in between leaves the
//! baffle at most those milliseconds' travel off closed), and sets it to the run's final
//! state after the last scan.

use std::path::{Path, PathBuf};

/// The marker's file name in the state directory.
pub const FILE: &str = "baffle-unconfirmed";

/// The marker's path in `state_dir`.
pub fn path(state_dir: &Path) -> PathBuf {
    state_dir.join(FILE)
}

/// What a previous run's marker says (its one line), if it left one. A marker that is there
/// but cannot be read still counts as one: the baffle may stand open.
pub fn read(state_dir: &Path) -> Option<String> {
    let p = path(state_dir);
    match std::fs::read(&p) {
        Ok(bytes) => Some(String::from_utf8_lossy(&bytes).trim().to_string()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => Some(format!("{} cannot be read: {e}", p.display())),
    }
}

/// Leaves the marker: when (UTC), what moved the baffle, and which process wrote it.
pub fn write(state_dir: &Path, cause: &str) -> std::io::Result<()> {
    let line = format!(
        "since {}: {cause} (feedstation pid {})\n",
        jiff::Timestamp::now()
            .round(jiff::Unit::Second)
            .unwrap_or_else(|_| jiff::Timestamp::now()),
        std::process::id()
    );
    crate::durable::replace(&path(state_dir), line.as_bytes())
}

/// Takes the marker away: the baffle has been read closed.
pub fn clear(state_dir: &Path) -> std::io::Result<()> {
    crate::durable::remove(&path(state_dir))
}

/// Keeps the marker in step with the scan's status until the scan ends (its status sender
/// is dropped). `present` says whether the file is there at the start. Returns whether it is
/// there at the end. A write that fails is logged (the station goes on: the marker is a
/// warning for the next start, not a condition of this one).
pub async fn follow(
    state_dir: PathBuf,
    mut status: tokio::sync::watch::Receiver<plc::scan::Status>,
    mut present: bool,
) -> bool {
    while status.changed().await.is_ok() {
        let cause = status.borrow_and_update().baffle_unconfirmed;
        present = set(&state_dir, present, cause).await;
    }
    present
}

/// Writes or clears the marker for `cause` if `present` does not already match it; returns
/// whether it is there now.
pub async fn set(state_dir: &Path, present: bool, cause: Option<&'static str>) -> bool {
    if present == cause.is_some() {
        return present;
    }
    let dir = state_dir.to_path_buf();
    let done = tokio::task::spawn_blocking(move || match cause {
        Some(c) => write(&dir, c),
        None => clear(&dir),
    })
    .await
    .unwrap_or_else(|e| Err(std::io::Error::other(e)));
    match done {
        Ok(()) => cause.is_some(),
        Err(e) => {
            tracing::error!(
                file = %path(state_dir).display(),
                "could not {} the baffle marker: {e}",
                if cause.is_some() { "write" } else { "remove" }
            );
            present
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_marker_written_is_read_back_and_a_cleared_one_is_gone() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(read(dir.path()), None);
        write(dir.path(), "a jog in maintenance").unwrap();
        let line = read(dir.path()).unwrap();
        assert!(line.starts_with("since 20"), "{line}");
        assert!(
            line.contains(": a jog in maintenance (feedstation pid "),
            "{line}"
        );
        clear(dir.path()).unwrap();
        assert_eq!(read(dir.path()), None);
    }

    #[test]
    fn a_marker_that_cannot_be_read_still_counts() {
        let dir = tempfile::tempdir().unwrap();
        // A directory by the marker's name: there, but not readable as a file.
        std::fs::create_dir(path(dir.path())).unwrap();
        let why = read(dir.path()).unwrap();
        assert!(why.contains("cannot be read"), "{why}");
    }
}
