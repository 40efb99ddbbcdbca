//! End to end over the wire: `feedstation simulate` (reader, servo drive, I/O module and load
//! cell backed by the simulated plant) and `feedstation run` as two processes, talking Modbus
//! RTU over a pseudo-terminal or Modbus TCP on a port the simulator picked; faults include
//! a gateway answering only exceptions, and a clean stop is checked on the devices after.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The tests run one at a time: each is a simulator and a daemon with 1 ms loops, and on a
/// two-core machine several pairs at once starve each other's bus timing.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_feedstation"))
}

/// The simulated station of config/sim.toml on the field bus of fieldbus/bus-example.toml,
/// with `line` as the line's transport settings and `extra` appended.
fn station(dir: &Path, line: &str, lamb_ration_g: f64) -> PathBuf {
    let bus = include_str!("../fieldbus/bus-example.toml");
    let bus = &bus[bus.find("\n[bus]\n").unwrap() + 1..];
    let start = bus.find("[[bus.line]]").unwrap();
    let end = bus.find("[bus.reader]").unwrap();
    let bus = format!(
        "{}[[bus.line]]\nname = \"rs485\"\n{line}\n\n{}",
        &bus[..start],
        &bus[end..]
    )
    // Count re-reads of the same tag as new reads (the simulator serves the counter).
    .replace("# seq_register = 6", "seq_register = 6");
    let text = include_str!("../config/sim.toml")
        .replace("io = \"sim\"", "io = \"bus\"")
        .replacen(
            "ration_g = 300.0",
            &format!("ration_g = {lamb_ration_g:.1}"),
            1,
        );
    let path = dir.join("station.toml");
    std::fs::write(&path, format!("{text}\n{bus}")).unwrap();
    path
}

struct Sim {
    child: Child,
    endpoint: String,
}

impl Drop for Sim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts the simulator and returns it with the endpoint it printed.
fn simulate(cfg: &Path, transport: &[&str], faults: &[&str]) -> Sim {
    let mut child = bin()
        .arg("simulate")
        .args(transport)
        .args(["--config", cfg.to_str().unwrap()])
        .args(faults)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    let t0 = Instant::now();
    while !line.contains("listening on") {
        line.clear();
        out.read_line(&mut line).unwrap();
        assert!(t0.elapsed() < Duration::from_secs(10), "simulator silent");
    }
    // Keep draining its stdout so it never blocks on a full pipe.
    std::thread::spawn(move || for _ in out.lines() {});
    let endpoint = line.trim().rsplit(' ').next().unwrap().to_string();
    Sim { child, endpoint }
}

/// The daemon on `cfg` with its state in `state`, stopping itself after `seconds`.
fn daemon(cfg: &Path, state: &Path, seconds: f64) -> Command {
    let mut c = bin();
    c.args(["run", "--config", cfg.to_str().unwrap()])
        .args(["--duration", &seconds.to_string()])
        .env("FEEDSTATION_STATE_DIR", state)
        .env("RUST_LOG", "info");
    c
}

/// Runs the daemon for `seconds`; returns (stdout, stderr).
fn run(cfg: &Path, state: &Path, seconds: f64) -> (String, String) {
    let out = daemon(cfg, state, seconds).output().unwrap();
    let (o, e) = (
        String::from_utf8_lossy(&out.stdout).to_string(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    );
    assert!(out.status.success(), "{e}");
    (o, e)
}

/// Runs the daemon until `n` feeds have ended (its `feed end` log lines), then stops it with
/// SIGTERM as systemd does; `max_s` is its `--duration`, the deadline if they never end.
/// Returns (stdout, stderr). A test that needs a completed feed waits for the feed, not for
/// a fixed time, so a loaded machine that is slow to home and feed does not fail it by
/// slowness alone; the bus timing and the faults it checks are the same.
fn run_until_fed(cfg: &Path, state: &Path, n: usize, max_s: f64) -> (String, String) {
    run_until_fed_with(cfg, state, n, max_s, &[])
}

/// [`run_until_fed`] with more arguments to `run`.
fn run_until_fed_with(
    cfg: &Path,
    state: &Path,
    n: usize,
    max_s: f64,
    args: &[&str],
) -> (String, String) {
    let mut ended = 0;
    let (out, err) = run_until(cfg, state, max_s, args, |line| {
        ended += usize::from(line.contains("feed end"));
        ended == n && line.contains("feed end")
    });
    assert!(out.status.success(), "{err}");
    (String::from_utf8_lossy(&out.stdout).to_string(), err)
}

/// Runs the daemon (`--duration max_s`) until a line of its log makes `stop` true, then
/// stops it with SIGTERM as systemd does (once); returns its output and its whole log.
fn run_until(
    cfg: &Path,
    state: &Path,
    max_s: f64,
    args: &[&str],
    mut stop: impl FnMut(&str) -> bool,
) -> (std::process::Output, String) {
    let mut child = daemon(cfg, state, max_s)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = String::new();
    let mut stopped = false;
    for line in BufReader::new(child.stderr.take().unwrap()).lines() {
        let line = line.unwrap();
        if !stopped && stop(&line) {
            stopped = true;
            let st = Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status()
                .unwrap();
            assert!(st.success(), "kill -TERM failed");
        }
        err.push_str(&line);
        err.push('\n');
    }
    (child.wait_with_output().unwrap(), err)
}

fn feeds(cfg: &Path, state: &Path) -> Vec<serde_json::Value> {
    let out = bin()
        .args([
            "report",
            "feeds",
            "--json",
            "--config",
            cfg.to_str().unwrap(),
        ])
        .env("FEEDSTATION_STATE_DIR", state)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The number after `key` in the bus statistics line of `device`.
fn stat(stderr: &str, device: &str, key: &str) -> u64 {
    let line = stderr
        .lines()
        .find(|l| l.trim_start().starts_with(&format!("{device}: requests")))
        .unwrap_or_else(|| panic!("no statistics for {device} in {stderr}"));
    let mut words = line.split_whitespace();
    while let Some(w) = words.next() {
        if w == key {
            return words.next().unwrap().parse().unwrap();
        }
    }
    panic!("no {key} in {line}")
}

fn rtu_line(path: &str) -> String {
    format!(
        "transport = \"rtu\"\npath = \"{path}\"\nbaud = 115200\nparity = \"none\"\n\
         stop_bits = 1\ndata_bits = 8\ninter_frame_silence_us = 0\ntimeout_ms = 50\n\
         retries = 2\nlate_guard_ms = 0"
    )
}

fn assert_one_good_feed(f: &[serde_json::Value]) {
    assert_eq!(f.len(), 1, "{f:?}");
    assert_eq!(f[0]["outcome"], "completed", "{f:?}");
    assert_eq!(f[0]["tag"], 300);
    // The load cell is read over the bus: the plant flows 3.5 % above the lamb profile's
    // 604 g/s (the paper's table vs its Table 6), so about 310 g land for a 300 g ration.
    // The simulator runs in real time, so a loaded machine delays the close command and
    // the feed grows by 6 g per 10 ms (368 g was seen at load average 5); the bound allows
    // 180 ms. Dosing accuracy itself is tested in virtual time (tests/dosing.rs); here a
    // wrong register map or a lost load cell gives 0 g or an unclosed gate.
    let m = f[0]["measured_g"].as_f64().expect("a measured mass");
    assert!((295.0..420.0).contains(&m), "measured {m} g");
}

#[test]
fn a_full_feed_cycle_over_rtu_on_a_pseudo_terminal() {
    let _one = serial();
    let dir = tempfile::tempdir().unwrap();
    let cfg = station(dir.path(), &rtu_line("/dev/null"), 300.0);
    let sim = simulate(&cfg, &["--rtu", "pty"], &[]);
    assert!(sim.endpoint.starts_with("/dev/"), "{}", sim.endpoint);
    let cfg = station(dir.path(), &rtu_line(&sim.endpoint), 300.0);
    let (out, err) = run_until_fed(&cfg, dir.path(), 1, 30.0);
    assert!(out.contains("1 feeds completed"), "{out}\n{err}");
    assert_one_good_feed(&feeds(&cfg, dir.path()));
    assert!(stat(&err, "servo", "ok") > 100, "{err}");
}

#[test]
fn a_full_feed_cycle_over_tcp() {
    let _one = serial();
    let dir = tempfile::tempdir().unwrap();
    let tcp = |addr: &str| {
        format!("transport = \"tcp\"\naddress = \"{addr}\"\ntimeout_ms = 50\nretries = 2")
    };
    let cfg = station(dir.path(), &tcp("127.0.0.1:1"), 300.0);
    let sim = simulate(&cfg, &["--tcp", "127.0.0.1:0"], &[]);
    let cfg = station(dir.path(), &tcp(&sim.endpoint), 300.0);
    let (out, err) = run_until_fed(&cfg, dir.path(), 1, 30.0);
    assert!(out.contains("1 feeds completed"), "{out}\n{err}");
    assert_one_good_feed(&feeds(&cfg, dir.path()));
    // The first connection is no reconnect (before session 52 a clean run printed
    // `reconnects 1`). A TCP connection is dropped and made again only after a failed
    // attempt, which a loaded machine can cause: at most one reconnect per failure.
    let line = err
        .lines()
        .find(|l| l.trim_start().starts_with("line ") && l.contains("stale bytes discarded"))
        .unwrap_or_else(|| panic!("no line statistics in {err}"));
    let after = |key: &str| -> u64 {
        let mut w = line.split_whitespace();
        w.find(|&x| x == key);
        w.next()
            .unwrap_or_else(|| panic!("no {key} in {line}"))
            .parse()
            .unwrap()
    };
    let (connects, reconnects) = (after("connects"), after("reconnects"));
    let failures: u64 = ["reader", "servo", "dio", "scale"]
        .iter()
        .filter(|d| err.contains(&format!("{d}: requests")))
        .map(|d| {
            stat(&err, d, "timeouts") + stat(&err, d, "mismatches") + stat(&err, d, "transport")
        })
        .sum();
    assert_eq!(connects, reconnects + 1, "{line}");
    assert!(reconnects <= failures, "{line}\n{err}");
}

#[test]
fn reader_unplugged_and_back_raises_an_alarm_then_feeds_on_a_fresh_tag() {
    let _one = serial();
    let dir = tempfile::tempdir().unwrap();
    // The lamb stays 12 s, not the station's 6: its tag is read only after the reader is
    // back, at 4.5 s, and on a loaded machine the feed's settling outlasted a lamb that left
    // at 8 s (a feed whose animal left is charged its estimate, not measured).
    let staying = |line: &str| {
        let cfg = station(dir.path(), line, 300.0);
        let text = std::fs::read_to_string(&cfg).unwrap();
        assert!(text.contains("dwell_s = 6.0"));
        std::fs::write(&cfg, text.replace("dwell_s = 6.0", "dwell_s = 12.0")).unwrap();
        cfg
    };
    let cfg = staying(&rtu_line("/dev/null"));
    // The reader is off line from 1 s to 4.5 s; the lamb arrives at 2 s.
    let sim = simulate(
        &cfg,
        &["--rtu", "pty"],
        &["--fault-device", "reader", "--offline", "1:3.5"],
    );
    let cfg = staying(&rtu_line(&sim.endpoint));
    // Until the feed has ended, not for a fixed 8 s: on a loaded machine the run ended
    // before the feed had settled, and the feed had no measured mass (seen in sessions 51
    // and 52).
    let (out, err) = run_until_fed(&cfg, dir.path(), 1, 30.0);
    assert!(err.contains("alarm=ReaderLost"), "{err}");
    assert!(err.contains("alarm cleared alarm=ReaderLost"), "{err}");
    let lost = err.find("alarm=ReaderLost").unwrap();
    let back = err.find("alarm cleared alarm=ReaderLost").unwrap();
    let tag = err.find("tag read").expect("no tag read");
    assert!(
        tag > back && back > lost,
        "the tag was taken before the reader came back"
    );
    assert!(out.contains("1 feeds completed"), "{out}");
    assert_one_good_feed(&feeds(&cfg, dir.path()));
}

#[test]
fn servo_link_lost_with_the_baffle_open_faults_closes_and_records_interrupted() {
    let _one = serial();
    let dir = tempfile::tempdir().unwrap();
    // A 1500 g ration holds about 2.3 s from about 3 s; the servo drops out at 3.8 s for
    // 1.5 s, in the middle of the hold.
    let cfg = station(dir.path(), &rtu_line("/dev/null"), 1500.0);
    let sim = simulate(
        &cfg,
        &["--rtu", "pty"],
        &["--fault-device", "servo", "--offline", "3.8:1.5"],
    );
    let cfg = station(dir.path(), &rtu_line(&sim.endpoint), 1500.0);
    // Until the interrupted feed is recorded (once the drive is back and the baffle closed),
    // not for a fixed 10 s, which a loaded machine's slow start could use up.
    let trace = dir.path().join("trace.jsonl");
    let record = ["--record", trace.to_str().unwrap()];
    let (out, err) = run_until_fed_with(&cfg, dir.path(), 1, 30.0, &record);
    assert!(err.contains("alarm=ServoLinkLost"), "{err}");
    assert!(out.contains("1 interrupted"), "{out}");
    let f = feeds(&cfg, dir.path());
    assert_eq!(f.len(), 1, "no further feeds until reset: {f:?}");
    assert_eq!(f[0]["outcome"], "interrupted");
    // The closing attempt reached the drive once it was back: the baffle closed, and the
    // feed was recorded then, charged its estimate over the whole time it stood open (more
    // than planned: the outage kept it open). It was not measured: only a feed that went
    // through settling is (session 49; before, the reading at the fault's close was taken,
    // with pellets still in the air, or minutes later after an e-stop, from a trough the
    // animal had eaten from).
    assert!(f[0]["measured_g"].is_null(), "{f:?}");
    let (estimated, predicted) = (
        f[0]["estimated_g"].as_f64().unwrap(),
        f[0]["predicted_g"].as_f64().unwrap(),
    );
    assert!(estimated > predicted, "{f:?}");
    // And the ledger says what kind of number that is: an upper bound, the baffle's position
    // unread from the servo's last reading until it read up again. The image held that
    // reading over the bus's loss window (2 failed requests of 3 × 50 ms attempts) before
    // the link read down: the master published its age at the first failure
    // (`inputs.held.servo`), and the unread time reaches back over the window (before
    // session 57 it counted from the scan the link read down).
    assert_eq!(f[0]["estimate_basis"], "upper_bound", "{f:?}");
    let unread = f[0]["unread_ms"].as_f64().unwrap();
    let servo = servo_outage(&trace);
    // The unread scans run from the last reading to the scan before the first one that read
    // the position again: 1 ms of scan, and 1 ms for the scan that dated the held data.
    let expected = servo.read_again_ms - servo.last_read_ms;
    assert!(
        (unread - expected).abs() <= 3.0,
        "unread {unread} ms, the trace's last reading to the next {expected} ms: {servo:?}"
    );
    // Two requests of 150 ms each failed before the loss: 300 ms at least, less the scan's
    // and the poll's few ms. The time from the scan the link read down is that much less.
    let window = servo.down_ms - servo.last_read_ms;
    assert!(window >= 250.0, "loss window {window} ms: {servo:?}");
    assert!(
        unread >= servo.read_again_ms - servo.down_ms + 250.0,
        "{servo:?}"
    );
}

/// The servo's first outage in a `--record` trace, program clock ms.
#[derive(Debug)]
struct ServoOutage {
    /// When its data was last read: the first scan whose image held it (over a live link),
    /// less the age the master published.
    last_read_ms: f64,
    /// The first scan that read its link down.
    down_ms: f64,
    /// The first scan after that which read the position (link up, drive referenced).
    read_again_ms: f64,
}

fn servo_outage(trace: &Path) -> ServoOutage {
    let text = std::fs::read_to_string(trace).unwrap();
    let records = text
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|r| r.get("inputs").is_some());
    let (mut last_read, mut down) = (None::<f64>, None);
    for r in records {
        let (t, i) = (r["t_ms"].as_f64().unwrap(), &r["inputs"]);
        let up = i["links"]["servo"].as_bool().unwrap();
        match down {
            // Over a live link: dated on the first scan that shows the data held, cleared
            // when a read brings fresh data (a failure the next request made good).
            None if up => {
                last_read = i["held"]["servo"]
                    .as_f64()
                    .map(|age| last_read.unwrap_or(t - age))
            }
            None => down = last_read.map(|_| t),
            Some(d) if up && i["servo"]["homed"].as_bool().unwrap() => {
                return ServoOutage {
                    last_read_ms: last_read.unwrap(),
                    down_ms: d,
                    read_again_ms: t,
                };
            }
            Some(_) => {}
        }
    }
    panic!("no servo outage with held data in {}", trace.display());
}

#[test]
fn crc_errors_exceptions_and_late_answers_are_counted_and_survived() {
    let _one = serial();
    let dir = tempfile::tempdir().unwrap();
    let cfg = station(dir.path(), &rtu_line("/dev/null"), 300.0);
    let faults = [
        "--corrupt-crc-share",
        "0.03",
        "--exception-share",
        "0.02",
        "--delay-share",
        "0.02",
        "--delay-ms",
        "120",
        "--fault-seed",
        "5",
    ];
    let sim = simulate(&cfg, &["--rtu", "pty"], &faults);
    let cfg = station(dir.path(), &rtu_line(&sim.endpoint), 300.0);
    let (out, err) = run_until_fed(&cfg, dir.path(), 1, 30.0);
    assert!(out.contains("1 feeds completed"), "{out}\n{err}");
    let f = feeds(&cfg, dir.path());
    assert_eq!(f.len(), 1, "{f:?}");
    assert_eq!(f[0]["outcome"], "completed", "{f:?}");
    // A late answer on the shared line can hold the close command back by up to a timeout
    // plus the late guard and a retry (about 150 ms here): the feed may be heavier, never
    // lighter, and never lost or repeated. README, "Field bus", has the measured figures.
    let m = f[0]["measured_g"].as_f64().expect("a measured mass");
    eprintln!("measured under faults: {m:.1} g");
    assert!((295.0..420.0).contains(&m), "measured {m} g");
    let crc: u64 = ["reader", "servo", "dio"]
        .iter()
        .map(|d| stat(&err, d, "crc"))
        .sum();
    let exc: u64 = ["reader", "servo", "dio"]
        .iter()
        .map(|d| stat(&err, d, "exceptions"))
        .sum();
    let late: u64 = ["reader", "servo", "dio"]
        .iter()
        .map(|d| stat(&err, d, "timeouts"))
        .sum();
    eprintln!("crc errors {crc}, exceptions {exc}, timeouts {late}");
    assert!(
        crc > 0 && exc > 0 && late > 0,
        "crc {crc} exceptions {exc} timeouts {late}"
    );
    assert!(!err.contains("alarm=ServoLinkLost"), "{err}");
}

/// The timestamp of a log line, seconds since midnight UTC.
fn log_time_s(line: &str) -> f64 {
    let t = line
        .split('T')
        .nth(1)
        .unwrap_or_else(|| panic!("no time in {line}"));
    let hms: Vec<f64> = t[..15].split(':').map(|x| x.parse().unwrap()).collect();
    hms[0] * 3600.0 + hms[1] * 60.0 + hms[2]
}

#[test]
fn an_io_module_behind_a_gateway_answering_only_exceptions_raises_the_lost_alarm() {
    let _one = serial();
    let dir = tempfile::tempdir().unwrap();
    let tcp = |addr: &str| {
        format!("transport = \"tcp\"\naddress = \"{addr}\"\ntimeout_ms = 50\nretries = 2")
    };
    let cfg = station(dir.path(), &tcp("127.0.0.1:1"), 300.0);
    // From 2.5 s on the gateway answers every request for the I/O module with exception
    // 0x0B (gateway target device failed to respond), as for an unplugged RTU device.
    let sim = simulate(
        &cfg,
        &["--tcp", "127.0.0.1:0"],
        &[
            "--fault-device",
            "dio",
            "--offline",
            "2.5:60",
            "--offline-exception",
            "11",
        ],
    );
    let cfg = station(dir.path(), &tcp(&sim.endpoint), 300.0);
    let (out, err) = run(&cfg, dir.path(), 5.0);
    let lost = err
        .lines()
        .find(|l| l.contains("device link lost") && l.contains("dio"))
        .unwrap_or_else(|| panic!("the dio link never went down:\n{err}"));
    let alarm = err
        .lines()
        .find(|l| l.contains("alarm=DioLost"))
        .unwrap_or_else(|| panic!("no DioLost alarm:\n{err}"));
    let started = err.lines().find(|l| l.contains("station running")).unwrap();
    // The simulator started before the daemon, so its 2.5 s is at most 2.5 s into the run;
    // the link goes down within a few polls and the alarm comm_loss_ms (200 ms) later.
    let t0 = log_time_s(started);
    let (t_lost, t_alarm) = (log_time_s(lost) - t0, log_time_s(alarm) - t0);
    assert!(
        t_lost < 2.5 + 0.3,
        "link lost {t_lost:.3} s into the run\n{err}"
    );
    assert!(
        t_alarm >= t_lost + 0.19 && t_alarm < t_lost + 1.0,
        "lost at {t_lost:.3} s, alarm at {t_alarm:.3} s\n{err}"
    );
    assert!(!out.contains(" 0 alarms"), "{out}");
}

#[test]
fn a_clean_stop_over_rtu_at_9600_baud_leaves_the_coils_and_the_drive_off() {
    let _one = serial();
    let dir = tempfile::tempdir().unwrap();
    let slow = |path: &str| rtu_line(path).replace("baud = 115200", "baud = 9600");
    let cfg = station(dir.path(), &slow("/dev/null"), 300.0);
    let sim = simulate(&cfg, &["--rtu", "pty"], &[]);
    let cfg = station(dir.path(), &slow(&sim.endpoint), 300.0);
    // Homed and idle (ready lamp and drive enable on) when the duration ends.
    let (out, err) = run(&cfg, dir.path(), 2.5);
    assert!(err.contains("reference run done"), "{err}");
    assert!(out.contains("final state off"), "{out}");
    // Read the I/O module's coils and the drive's enable register back over the line.
    let bus = fieldbus::BusConfig::from_toml_str(&std::fs::read_to_string(&cfg).unwrap()).unwrap();
    let line = bus.lines[0].clone();
    let rt = tokio::runtime::Runtime::new().unwrap();
    let (coils, enable) = rt.block_on(async {
        let mut c = fieldbus::client::LineClient::new(&line, fieldbus::BusStats::new());
        let coils = c
            .transact(
                "check",
                bus.dio.unit,
                &fieldbus::client::Op::ReadCoils(bus.dio.coils_start, bus.dio.coil_count),
            )
            .await;
        let enable = c
            .transact(
                "check",
                bus.servo.unit,
                &fieldbus::client::Op::ReadHolding(bus.servo.enable_register, 1),
            )
            .await;
        (coils, enable)
    });
    let n = usize::from(bus.dio.coil_count);
    assert_eq!(
        coils,
        Ok(fieldbus::client::Reply::Bits(vec![false; n])),
        "coils after a clean stop\n{err}"
    );
    assert_eq!(
        enable,
        Ok(fieldbus::client::Reply::Words(vec![0])),
        "drive enable after a clean stop\n{err}"
    );
}

/// A pellet jams under the baffle during the first feed (the simulator's plant script): the
/// close stalls on it and the simulated drive trips its following-error alarm, which the
/// station reads over the bus in the drive's `alarm_code` register (0x52) and faults on,
/// the alarm's detail naming the drive's AL.52 and the following error. The station then
/// stops with the baffle held open on the jam (exit 2, as `tests/daemon.rs` checks without
/// the bus).
#[test]
fn a_jam_over_the_bus_faults_the_station_on_the_drives_following_error_alarm() {
    let _one = serial();
    let dir = tempfile::tempdir().unwrap();
    let jam = "\n[[plant.script]]\nat_s = 0.5\naction = \"jam_baffle\"\nat_mm = 10.0\n";
    let with_jam = |line: &str| {
        let cfg = station(dir.path(), line, 300.0);
        let text = std::fs::read_to_string(&cfg).unwrap() + jam;
        std::fs::write(&cfg, text).unwrap();
        cfg
    };
    let cfg = with_jam(&rtu_line("/dev/null"));
    let sim = simulate(&cfg, &["--rtu", "pty"], &[]);
    let cfg = with_jam(&rtu_line(&sim.endpoint));
    let (out, err) = run_until(&cfg, dir.path(), 30.0, &[], |line| {
        line.contains("alarm=ServoAlarm")
    });
    let alarm = err.lines().find(|l| l.contains("alarm=ServoAlarm"));
    let alarm = alarm.unwrap_or_else(|| panic!("no ServoAlarm:\n{err}"));
    assert!(
        alarm.contains("servo drive alarm code 82 (0x0052): AL.52 error excessive")
            && alarm.contains("following error"),
        "{alarm}"
    );
    // Before the drive had its alarm the close ran into the program's move time-out.
    assert!(!err.contains("alarm=MoveTimeout"), "{err}");
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("last read at 10.00 mm with the home switch open"),
        "{err}"
    );
}
