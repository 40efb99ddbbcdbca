//! The `--record` writer's drop path, on the real writer: its file is a FIFO that nobody
//! reads yet, so the writer thread stalls once the pipe is full and the bounded queue to it
//! fills. The scans it has no room for are counted and written as `dropped` lines (where they
//! were lost, once the queue has room again, and the rest in a last line), and a trace that
//! lost scans is refused by the loader and the replay, naming the file and the count.

use feedstation::config;
use feedstation::trace::{QUEUE_CAPACITY, Trace, TraceWriter, ms_of_ns, replay};
use plc::image::{InputImage, OutputImage};
use plc::program::{Learned, Tick};
use plc::scan::{TraceEntry, TraceSink};
use std::io::Read;
use std::path::Path;
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// A trace writer on a FIFO whose reader waits for `release` before reading anything.
struct Stalled {
    /// Dropped first (a failing test): the reader reads, so the writer can finish.
    release: mpsc::Sender<()>,
    writer: TraceWriter,
    reader: JoinHandle<Vec<u8>>,
    /// Scans handed to the writer so far.
    sent: u64,
}

impl Stalled {
    fn start(dir: &Path) -> Stalled {
        Self::start_with(dir, false)
    }

    /// As [`Stalled::start`], the writer [`TraceWriter::lossless`] if `lossless`.
    fn start_with(dir: &Path, lossless: bool) -> Stalled {
        let fifo = dir.join("trace.fifo");
        let made = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap();
        assert!(made.success(), "mkfifo {}", fifo.display());
        let (release, wait) = mpsc::channel::<()>();
        let at = fifo.clone();
        let reader = std::thread::spawn(move || {
            // Opening blocks until the writer opens the other end.
            let mut f = std::fs::File::open(&at).unwrap();
            // Released, or the test gave up.
            let _ = wait.recv();
            let mut bytes = Vec::new();
            f.read_to_end(&mut bytes).unwrap();
            bytes
        });
        let loaded = config::parse(config::SIM_TOML, "<drops>", None).unwrap();
        let writer =
            TraceWriter::create(&fifo, &loaded, config::SIM_TOML, 1, &Learned::default()).unwrap();
        let writer = if lossless { writer.lossless() } else { writer };
        Stalled {
            writer,
            release,
            reader,
            sent: 0,
        }
    }

    /// One scan, 1 ms after the last: every other one a change (the drive's position).
    fn scan(&mut self) {
        let k = self.sent;
        let mut inputs = InputImage::default();
        inputs.servo.position_pulses = (k / 2) as i32;
        let outputs = OutputImage::default();
        let entry = TraceEntry {
            tick: Tick {
                mono_ms: ms_of_ns(1_000_000 * (k + 1) + (k * 7919) % 30_000),
                wall_ms: 1_765_584_000_000 + k as i64,
            },
            inputs: &inputs,
            outputs: &outputs,
            acks: &[],
            commands: &[],
        };
        self.writer.record(entry, k.is_multiple_of(2));
        self.sent += 1;
    }

    /// Stalls the writer on the full pipe, scans until the queue is full, then `more`
    /// scans, all of them dropped.
    fn flood(&mut self, more: u64) {
        // Far more than the pipe holds (~1 MB), far less than the queue: the writer blocks
        // on the pipe with scans still queued, and takes no more from the queue.
        for _ in 0..QUEUE_CAPACITY / 4 {
            self.scan();
        }
        assert_eq!(self.writer.dropped(), 0);
        std::thread::sleep(Duration::from_millis(500));
        while self.writer.dropped() == 0 {
            self.scan();
            assert!(
                self.sent < 20 * QUEUE_CAPACITY as u64,
                "{} scans and none dropped: the writer never stalled",
                self.sent
            );
        }
        assert!(self.sent > QUEUE_CAPACITY as u64, "{} scans", self.sent);
        for _ in 0..more {
            self.scan();
        }
        assert_eq!(self.writer.dropped(), more + 1, "the writer is not stalled");
    }

    /// Lets the reader read, finishes the trace and writes what it read to `path`.
    fn finish(self, path: &Path) -> (u64, u64) {
        let (dropped, sent) = (self.writer.dropped(), self.sent);
        // (Already sent if the reader was let go before.)
        let _ = self.release.send(());
        drop(self.writer);
        std::fs::write(path, self.reader.join().unwrap()).unwrap();
        (dropped, sent)
    }
}

/// Every scan a trace holds.
fn scans(t: &Trace) -> u64 {
    (t.records.len()
        + t.records.iter().map(|r| r.quiet_ms.len()).sum::<usize>()
        + t.trailing_quiet_ms.len()) as u64
}

/// Asserts that loading and replaying `path` are refused, naming it and `n` lost scans.
fn assert_refused(path: &Path, n: u64) -> Trace {
    let lost = format!("lost {n} scans");
    let e = match Trace::load(path) {
        Ok(_) => panic!("{} loaded though it lost {n} scans", path.display()),
        Err(e) => e.to_string(),
    };
    assert!(e.starts_with(&format!("{}:", path.display())), "{e}");
    assert!(e.contains(&lost), "{e}");
    let t = Trace::load_incomplete(path).unwrap();
    assert_eq!(t.dropped, n);
    let e = match replay(&t) {
        Ok(_) => panic!("{} replayed though it lost {n} scans", path.display()),
        Err(e) => e.to_string(),
    };
    assert!(
        e.contains(&path.display().to_string()) && e.contains(&lost),
        "{e}"
    );
    t
}

/// A lossless writer (the lockstep simulation's) waits for a stalled writer thread instead
/// of dropping: three queues' worth of scans while the reader is held back for half a
/// second, none lost, and the trace loads and holds every one. The same flood on the
/// default writer drops (the tests above).
#[test]
fn a_lossless_writer_waits_for_a_stalled_reader_and_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = Stalled::start_with(dir.path(), true);
    let release = w.release.clone();
    let t0 = Instant::now();
    let timer = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(500));
        let _ = release.send(());
    });
    for _ in 0..3 * QUEUE_CAPACITY {
        w.scan();
    }
    // It waited for the reader: the queue and the pipe hold less than three queues.
    assert!(
        t0.elapsed() >= Duration::from_millis(400),
        "{:?}",
        t0.elapsed()
    );
    timer.join().unwrap();
    assert_eq!(w.writer.dropped(), 0);
    let path = dir.path().join("whole.jsonl");
    let (dropped, sent) = w.finish(&path);
    assert_eq!(dropped, 0);
    let t = Trace::load(&path).unwrap();
    assert_eq!(scans(&t), sent);
}

#[test]
fn scans_the_stalled_writer_has_no_room_for_are_counted_and_written_last() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = Stalled::start(dir.path());
    w.flood(500);
    let path = dir.path().join("lost.jsonl");
    let (dropped, sent) = w.finish(&path);
    assert_eq!(dropped, 501);

    let text = std::fs::read_to_string(&path).unwrap();
    let last = text.lines().last().unwrap();
    assert_eq!(last, format!("{{\"dropped\":{dropped}}}"));
    assert_eq!(text.matches("\"dropped\"").count(), 1);
    let t = assert_refused(&path, dropped);
    assert_eq!(t.dropped_lines, [text.lines().count()]);
    // Every scan is either in the trace or counted.
    assert_eq!(scans(&t) + dropped, sent);
}

#[test]
fn a_loss_is_written_where_it_happened_once_the_queue_has_room() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = Stalled::start(dir.path());
    w.flood(100);
    let lost = w.writer.dropped();
    w.release.send(()).unwrap();
    // The reader drains the pipe, the writer the queue: a scan finds room again, and the
    // loss goes ahead of it.
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        let before = w.writer.dropped();
        w.scan();
        if w.writer.dropped() == before {
            break;
        }
        assert!(Instant::now() < until, "the queue never had room again");
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(Duration::from_millis(300));
    for _ in 0..20 {
        w.scan();
    }
    let path = dir.path().join("lost.jsonl");
    let (dropped, sent) = w.finish(&path);

    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let at = lines
        .iter()
        .position(|l| l.starts_with("{\"dropped\""))
        .expect("a dropped line");
    let first: serde_json::Value = serde_json::from_str(lines[at]).unwrap();
    let first = first["dropped"].as_u64().unwrap();
    // All lost while it was stalled, and maybe some while the queue drained.
    assert!(first >= lost, "{first} reported, {lost} lost while stalled");
    // In place: scans recorded after the loss follow it.
    assert!(
        lines[at + 1..].iter().any(|l| l.starts_with("{\"t_ms\"")),
        "the loss was written last"
    );
    let t = assert_refused(&path, dropped);
    assert_eq!(t.dropped_lines[0], at + 1);
    assert_eq!(scans(&t) + dropped, sent);

    // A station killed before the last line still left a trace that says it lost scans.
    let cut = lines[..=at + 1].join("\n") + "\n";
    let killed = dir.path().join("killed.jsonl");
    std::fs::write(&killed, cut).unwrap();
    assert_refused(&killed, first);
}
