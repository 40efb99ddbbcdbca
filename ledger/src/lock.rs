//! Lock files: one writer per ledger (and per state directory) at a time.
//!
//! [`LockFile::acquire`] takes an exclusive `flock` on a file, which the kernel releases when
//! the process ends, however it ends, and writes the holder's process id and what it is into
//! it, for the refusal of the next one. A file this user may not write (the service's, under
//! another user) is locked through a read-only descriptor, so such a run is still refused
//! while the holder runs.
//!
//! A ledger's lock is [`ledger_lock_path`]: `<ledger>.lock` beside the file, after its path
//! is made canonical (symbolic links, relative paths), so two station files that name one
//! ledger by different paths take the same lock. The station daemon holds it for as long as
//! it runs (`feedstation run`), and the ledger tools that write (`ledger retime --apply`,
//! `ledger undo --apply`) while they write. SQLite's own locks let two writers share a file;
//! this lock does not (two stations on one ledger: the second's start-up recovery would close
//! the first's open feed as interrupted).

use std::io::{Read as _, Seek as _, Write as _};
use std::path::{Path, PathBuf};

/// What a station daemon writes into its locks: `run on state directory <dir>`.
pub fn station_holder(state_dir: &Path) -> String {
    format!("{STATION_PREFIX}{}", state_dir.display())
}

/// What a ledger tool that writes writes into the ledger's lock: `ledger <tool> --apply`.
pub fn tool_holder(tool: &str) -> String {
    format!("{TOOL_PREFIX}{tool} --apply")
}

const STATION_PREFIX: &str = "run on state directory ";
const TOOL_PREFIX: &str = "ledger ";

/// Who holds a lock, as far as its line tells.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HolderKind {
    /// A station daemon ([`station_holder`]).
    Station,
    /// A ledger tool writing the ledger ([`tool_holder`]): it ends by itself.
    Tool,
    /// The line says neither (an older build's pid alone, no line, a holder that could not
    /// write its own).
    Unknown,
}

/// A held lock: released when dropped (or when the process ends).
#[derive(Debug)]
pub struct LockFile {
    path: PathBuf,
    /// Holds the `flock`; never read after the lock is taken.
    _file: std::fs::File,
}

/// The process that holds a lock, as it wrote itself into the lock file.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Holder {
    /// Its process id (the file's first line), if it wrote one.
    pub pid: Option<u32>,
    /// What it is (the second line: `run on state directory /var/lib/feedstation`),
    /// empty if it wrote none (a lock file of an older build holds the pid alone).
    pub what: String,
    /// The process the file names no longer runs: the holder took the lock through a
    /// read-only descriptor and could not write its own line, so the line is an earlier
    /// holder's and the holder is unknown.
    pub gone: bool,
}

impl Holder {
    /// ` (pid 1234, run on state directory ...)`, ` (pid 1234)` or nothing.
    pub fn describe(&self) -> String {
        if let (Some(p), true) = (self.pid, self.gone) {
            return format!(
                " (unknown: the file names pid {p}, which no longer runs, so the holder could \
                 not write its own line; `fuser -v` on the file names it; the lock is not \
                 stale, do not delete the file)"
            );
        }
        match (self.pid, self.what.is_empty()) {
            (Some(p), true) => format!(" (pid {p})"),
            (Some(p), false) => format!(" (pid {p}, {})", self.what),
            (None, false) => format!(" ({})", self.what),
            (None, true) => String::new(),
        }
    }

    /// Who it is, from its line.
    pub fn kind(&self) -> HolderKind {
        if self.gone {
            HolderKind::Unknown
        } else if self.what.starts_with(STATION_PREFIX) {
            HolderKind::Station
        } else if self.what.starts_with(TOOL_PREFIX) {
            HolderKind::Tool
        } else {
            HolderKind::Unknown
        }
    }

    /// What a ledger tool refused by this holder should do: stop the station, or wait for
    /// the other tool to end.
    pub fn advice(&self) -> &'static str {
        match self.kind() {
            HolderKind::Station => {
                "stop the station first (`systemctl stop feedstation`) and run the command again"
            }
            HolderKind::Tool => {
                "another ledger tool is writing it: wait for it to end and run the command again"
            }
            HolderKind::Unknown => {
                "stop the station (`systemctl stop feedstation`) or wait for the ledger tool \
                 that writes it to end, and run the command again"
            }
        }
    }

    fn parse(text: &str) -> Holder {
        let mut lines = text.lines();
        Holder {
            pid: lines.next().and_then(|l| l.trim().parse().ok()),
            what: lines.next().unwrap_or("").trim().to_string(),
            gone: false,
        }
    }

    /// [`Holder::parse`] of the file of a lock that is held: `gone` if the pid it names no
    /// longer runs (told by `/proc`, where there is one).
    fn of_held(text: &str) -> Holder {
        let mut h = Holder::parse(text);
        let proc = Path::new("/proc");
        h.gone = h
            .pid
            .is_some_and(|p| proc.join("self").exists() && !proc.join(p.to_string()).exists());
        h
    }
}

/// Why a lock was not taken.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another process holds it.
    #[error("{} is held by another process{}", lock.display(), holder.describe())]
    Held { lock: PathBuf, holder: Holder },
    /// The lock file could not be opened or locked (a read-only directory, a file system
    /// without `flock`): the caller decides whether to go on without it.
    #[error("{}: {during}: {error}", lock.display())]
    Io {
        lock: PathBuf,
        during: &'static str,
        error: std::io::Error,
    },
}

impl LockFile {
    /// Takes the exclusive lock on `path` (created if missing, never truncated before it is
    /// held) without waiting, and writes this process's id and `what` into it. Opened
    /// read-only if this user may not write it: the lock is taken all the same, only the
    /// holder's line is not written.
    pub fn acquire(path: &Path, what: &str) -> Result<LockFile, LockError> {
        let io = |during, error| LockError::Io {
            lock: path.to_path_buf(),
            during,
            error,
        };
        let mut file = match std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)
        {
            Ok(f) => f,
            // Not this user's to write (a run by hand, under another user, beside the service
            // that owns the directory): locked through a read-only descriptor, so a running
            // holder still refuses this one.
            Err(e) => std::fs::File::open(path).map_err(|_| io("opening the lock file", e))?,
        };
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut text = String::new();
                let _ = file.read_to_string(&mut text);
                return Err(LockError::Held {
                    lock: path.to_path_buf(),
                    holder: Holder::of_held(&text),
                });
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(io("locking the lock file", e)),
        }
        // Who holds it, for the refusal's message; the lock is what counts (a read-only
        // descriptor cannot write it, and the previous holder's line stays).
        let _ = file
            .set_len(0)
            .and_then(|()| file.rewind())
            .and_then(|()| writeln!(file, "{}\n{what}", std::process::id()));
        Ok(LockFile {
            path: path.to_path_buf(),
            _file: file,
        })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// The lock file of the ledger at `ledger`: `<canonical path>.lock`, beside the file. The path
/// is made canonical whether or not the file exists yet: a symbolic link is followed (also
/// one to a file not yet created), a relative path is taken from the working directory, and
/// `..` and links among the directories are resolved, so every name of one file gives one
/// lock. The directory must exist.
pub fn ledger_lock_path(ledger: &Path) -> std::io::Result<PathBuf> {
    let mut canonical = canonical_file(ledger)?.into_os_string();
    canonical.push(".lock");
    Ok(canonical.into())
}

/// `path` made canonical, also for a file that does not exist (yet): its directory made
/// canonical, joined with its name, following a dangling symbolic link to where it points.
fn canonical_file(path: &Path) -> std::io::Result<PathBuf> {
    let mut path = path.to_path_buf();
    // As the kernel's limit on links followed in one lookup (ELOOP).
    for _ in 0..40 {
        match path.canonicalize() {
            Ok(p) => return Ok(p),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
        let name = path.file_name().map(|n| n.to_os_string()).ok_or_else(|| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("{} names no file", path.display()),
            )
        })?;
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        match std::fs::read_link(&path) {
            // A link to a file not created yet: where it points, from the link's directory.
            Ok(target) => path = dir.join(target),
            Err(_) => return Ok(dir.canonicalize()?.join(name)),
        }
    }
    Err(std::io::Error::other(format!(
        "{}: too many levels of symbolic links",
        path.display()
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_of_one_ledger_gives_one_lock() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().canonicalize().unwrap();
        std::fs::create_dir_all(root.join("var/state")).unwrap();
        std::os::unix::fs::symlink(root.join("var"), root.join("link")).unwrap();
        let want = root.join("var/ledger.db.lock");
        // Before the file exists, and after.
        for create in [false, true] {
            if create {
                std::fs::write(root.join("var/ledger.db"), b"").unwrap();
            }
            for name in [
                root.join("var/ledger.db"),
                root.join("link/ledger.db"),
                root.join("var/state/../ledger.db"),
                root.join("link/state/../ledger.db"),
            ] {
                assert_eq!(ledger_lock_path(&name).unwrap(), want, "{}", name.display());
            }
        }
        // A link to the file itself, and a dangling one to where it will be.
        std::os::unix::fs::symlink(root.join("var/ledger.db"), root.join("ln.db")).unwrap();
        assert_eq!(ledger_lock_path(&root.join("ln.db")).unwrap(), want);
        std::os::unix::fs::symlink("var/new.db", root.join("to-new.db")).unwrap();
        assert_eq!(
            ledger_lock_path(&root.join("to-new.db")).unwrap(),
            root.join("var/new.db.lock")
        );
        // A directory that does not exist is an error, not a lock somewhere else.
        assert!(ledger_lock_path(&root.join("nowhere/ledger.db")).is_err());
    }

    #[test]
    fn a_held_lock_refuses_the_next_with_its_holder_until_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.lock");
        let held = LockFile::acquire(&path, "run on state directory /a").unwrap();
        assert_eq!(held.path(), path);
        match LockFile::acquire(&path, "second") {
            Err(LockError::Held { lock, holder }) => {
                assert_eq!(lock, path);
                assert_eq!(holder.pid, Some(std::process::id()));
                assert_eq!(holder.what, "run on state directory /a");
            }
            other => panic!("not refused: {other:?}"),
        }
        drop(held);
        let again = LockFile::acquire(&path, "third").unwrap();
        assert_eq!(
            std::fs::read_to_string(again.path()).unwrap(),
            format!("{}\nthird\n", std::process::id())
        );
        // The pid alone (an older build's file) and nothing at all still describe.
        assert_eq!(Holder::parse("42\n").describe(), " (pid 42)");
        assert_eq!(Holder::parse("").describe(), "");
    }

    #[test]
    fn a_holder_is_told_apart_by_its_line() {
        let kind = |what: &str| Holder::parse(&format!("42\n{what}\n")).kind();
        assert_eq!(
            kind(&station_holder(Path::new("/var/lib/feedstation"))),
            HolderKind::Station
        );
        assert_eq!(kind(&tool_holder("retime")), HolderKind::Tool);
        assert_eq!(kind(""), HolderKind::Unknown);
        assert_eq!(kind("something else"), HolderKind::Unknown);
        assert!(
            Holder::parse("42\nledger undo --apply\n")
                .advice()
                .contains("wait")
        );
        assert!(
            !Holder::parse("42\nrun on state directory /s\n")
                .advice()
                .contains("wait")
        );
        // A line left by an earlier holder says nothing of the one that holds the lock.
        let gone = Holder {
            gone: true,
            ..Holder::parse("42\nledger undo --apply\n")
        };
        assert_eq!(gone.kind(), HolderKind::Unknown);
    }

    /// A holder that took the lock through a read-only descriptor (a user who may not write
    /// the file) leaves the previous holder's line in it. The refusal must not name that
    /// process as the holder when it no longer runs: an operator looking for it finds
    /// nothing, takes the lock for stale and deletes the file, and the next station then
    /// locks a new file beside the running one.
    #[test]
    fn a_holder_line_of_a_process_that_no_longer_runs_is_not_named_as_the_holder() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.lock");
        // pid_max itself is never a process's id (and no child is spawned here: a fork
        // would share the other tests' locks until its exec).
        let dead: u32 = std::fs::read_to_string("/proc/sys/kernel/pid_max")
            .unwrap()
            .trim()
            .parse()
            .unwrap();
        std::fs::write(&path, format!("{dead}\nrun on state directory /old\n")).unwrap();
        // The holder that could not write its line: a read-only descriptor's lock.
        let reader = std::fs::File::open(&path).unwrap();
        reader.try_lock().unwrap();
        match LockFile::acquire(&path, "second") {
            Err(LockError::Held { holder, .. }) => {
                let said = holder.describe();
                assert!(
                    !said.starts_with(&format!(" (pid {dead}")) && said.contains("no longer runs"),
                    "{said}"
                );
            }
            other => panic!("not refused: {other:?}"),
        }
    }
}
