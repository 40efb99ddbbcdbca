//! The `simulate` subcommand: serves the simulated reader, servo drive and I/O module over
//! Modbus TCP or RTU (a serial port, or a fresh pseudo-terminal with `--rtu pty`), prints
//! where it listens, and applies fault-injection flags on top of the configuration.

use crate::config::{BusConfig, FaultSpec, LineConfig, OfflinePeriod, Transport};
use crate::error::BusError;
use crate::sim::{self, SharedBackend, Simulator};
use std::io::Write as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// Which simulated device the fault flags apply to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FaultTarget {
    Reader,
    Servo,
    Dio,
    Scale,
    All,
}

/// Arguments of `feedstation simulate`: exactly one of `--tcp` and `--rtu`.
#[derive(Debug, Clone, clap::Args)]
#[command(group(
    clap::ArgGroup::new("listen")
        .args(["tcp", "rtu"])
        .required(true)
        .multiple(false)
))]
pub struct SimulateArgs {
    /// Serve Modbus TCP on ADDR (e.g. 127.0.0.1:1502; port 0 picks a free port) and print
    /// the address it listens on. The file's `[[bus.line]] address` is not used: the
    /// station's file must name the printed address (port) for the station to reach it.
    #[arg(long, value_name = "ADDR")]
    pub tcp: Option<String>,
    /// Serve Modbus RTU on the serial port PATH; `pty` creates a pseudo-terminal and prints
    /// its path (/dev/pts/N): the station's `[[bus.line]] path` must name that path.
    #[arg(long, value_name = "PATH")]
    pub rtu: Option<String>,
    /// Station configuration file whose `[bus]` section gives the register maps and faults.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Device the fault flags below apply to.
    #[arg(long, value_enum, default_value = "all")]
    pub fault_device: FaultTarget,
    /// Share of requests left unanswered (0..1).
    #[arg(long, value_parser = share)]
    pub drop_share: Option<f64>,
    /// Share of answers sent late (0..1).
    #[arg(long, value_parser = share)]
    pub delay_share: Option<f64>,
    /// Delay of a late answer, ms.
    #[arg(long)]
    pub delay_ms: Option<u64>,
    /// Share of answers with a corrupted CRC (RTU only, 0..1: Modbus TCP frames have no
    /// CRC, so it is refused with --tcp).
    #[arg(long, conflicts_with = "tcp", value_parser = share)]
    pub corrupt_crc_share: Option<f64>,
    /// Share of requests answered with an exception (0..1).
    #[arg(long, value_parser = share)]
    pub exception_share: Option<f64>,
    /// Exception code to answer with.
    #[arg(long)]
    pub exception_code: Option<u8>,
    /// Off-line period START_S:DURATION_S (seconds since start); repeatable.
    #[arg(long, value_name = "START_S:DURATION_S")]
    pub offline: Vec<String>,
    /// While off line, answer with this exception code instead of staying silent, as a
    /// Modbus TCP gateway does for an unplugged device (11 = gateway target failed to
    /// respond).
    #[arg(long, value_name = "CODE")]
    pub offline_exception: Option<u8>,
    /// Seed of the fault dice.
    #[arg(long)]
    pub fault_seed: Option<u64>,
    /// Stop after this many seconds (default: run until interrupted).
    #[arg(long, value_parser = seconds)]
    pub run_for_s: Option<Duration>,
}

/// A number of seconds on the command line: finite, not negative and at most what a
/// `Duration` holds (`u64::MAX` s, about 1.8e19; `inf`, -1 or 1e300 panicked where the
/// duration was made). Each refusal says which.
pub fn seconds(text: &str) -> Result<Duration, String> {
    duration_in(text, "seconds", 1.0).map(|(_, d)| d)
}

/// A number of `unit`s (`per_second` of them in a second) on the command line, as the
/// number and as a `Duration`: finite, not negative and at most what a `Duration` holds;
/// each refusal says which.
pub fn duration_in(text: &str, unit: &str, per_second: f64) -> Result<(f64, Duration), String> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("{text:?} is not a number of {unit}"))?;
    let d = Duration::try_from_secs_f64(v / per_second).map_err(|_| {
        if !v.is_finite() {
            format!("{text:?} {unit}: need a finite number of {unit}, 0 or more")
        } else if v < 0.0 {
            format!("{text:?} {unit}: need 0 or more {unit}")
        } else {
            format!(
                "{text:?} {unit} is too long: at most {:e} {unit} (what a duration holds)",
                u64::MAX as f64 * per_second
            )
        }
    })?;
    Ok((v, d))
}

pub fn load_bus_config(path: &std::path::Path) -> Result<BusConfig, BusError> {
    let text = std::fs::read_to_string(path).map_err(|e| BusError::ConfigFile {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    BusConfig::from_toml_str(&text).map_err(|e| BusError::ConfigFile {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// A `--*-share` flag's value: a share from 0 to 1, refused at the flag (the configuration's
/// check named `bus.faults.DEVICE.*` keys the command line never wrote, once per device).
fn share(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        Ok(v) => Err(format!("{v} is outside 0..=1 (a share: 0.05 is 5 %)")),
        Err(e) => Err(format!("{text:?} is no number: {e}")),
    }
}

/// Applies the fault flags to a configuration.
pub fn apply_fault_flags(args: &SimulateArgs, cfg: &mut BusConfig) -> Result<(), BusError> {
    let mut offline = Vec::new();
    for o in &args.offline {
        let bad = || BusError::ConfigFile {
            path: "--offline".into(),
            message: format!("{o:?} is not START_S:DURATION_S"),
        };
        let (a, b) = o.split_once(':').ok_or_else(bad)?;
        offline.push(OfflinePeriod {
            start_s: a.trim().parse().map_err(|_| bad())?,
            duration_s: b.trim().parse().map_err(|_| bad())?,
        });
    }
    let apply = |f: &mut FaultSpec| {
        if let Some(v) = args.drop_share {
            f.drop_share = v;
        }
        if let Some(v) = args.delay_share {
            f.delay_share = v;
        }
        if let Some(v) = args.delay_ms {
            f.delay_ms = v;
        }
        if let Some(v) = args.corrupt_crc_share {
            f.corrupt_crc_share = v;
        }
        if let Some(v) = args.exception_share {
            f.exception_share = v;
        }
        if let Some(v) = args.exception_code {
            f.exception_code = v;
        } else if f.exception_share > 0.0 && f.exception_code == 0 {
            f.exception_code = 4;
        }
        f.offline.extend(offline.iter().cloned());
        if let Some(c) = args.offline_exception {
            f.offline_exception = Some(c);
        }
    };
    let t = args.fault_device;
    if matches!(t, FaultTarget::Reader | FaultTarget::All) {
        apply(&mut cfg.faults.reader);
    }
    if matches!(t, FaultTarget::Servo | FaultTarget::All) {
        apply(&mut cfg.faults.servo);
    }
    if matches!(t, FaultTarget::Dio | FaultTarget::All) {
        apply(&mut cfg.faults.dio);
    }
    if matches!(t, FaultTarget::Scale | FaultTarget::All) {
        apply(&mut cfg.faults.scale);
    }
    if let Some(s) = args.fault_seed {
        cfg.faults.seed = s;
    }
    let problems = cfg.validate();
    if problems.is_empty() {
        Ok(())
    } else {
        Err(BusError::Config(problems))
    }
}

fn say(line: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

/// Runs the simulators until `shutdown` is cancelled (or `--run-for-s` elapses). Prints
/// `fieldbus simulator listening on tcp HOST:PORT` or `... on rtu PATH` once it serves.
/// `cfg` is the `[bus]` section (the lead reads `--config`, e.g. with [`load_bus_config`]);
/// the fault flags are applied on top of it.
pub async fn simulate(
    args: SimulateArgs,
    mut cfg: BusConfig,
    backend: SharedBackend,
    shutdown: CancellationToken,
) -> Result<(), BusError> {
    apply_fault_flags(&args, &mut cfg)?;
    let sim = Simulator::new(&cfg, backend.clone());
    let stepper = tokio::spawn(sim::step_backend(backend, shutdown.clone()));
    if let Some(t) = args.run_for_s {
        let sd = shutdown.clone();
        tokio::spawn(async move {
            tokio::time::sleep(t).await;
            sd.cancel();
        });
    }
    let r = if let Some(addr) = &args.tcp {
        let l = tokio::net::TcpListener::bind(addr.as_str())
            .await
            .map_err(|e| BusError::io(format!("bind {addr}"), e))?;
        let local = l
            .local_addr()
            .map_err(|e| BusError::io("local address", e))?;
        say(&format!("fieldbus simulator listening on tcp {local}"));
        sim::serve_tcp(l, sim.clone(), shutdown.clone())
            .await
            .map_err(|e| BusError::io("tcp simulator", e))
    } else if let Some(path) = &args.rtu {
        let line = simulated_rtu_line(&cfg, path);
        let silence = Duration::from_micros(line.transport.silence_us());
        serve_rtu_path(&line, sim.clone(), silence, shutdown.clone()).await
    } else {
        Err(BusError::ConfigFile {
            path: "simulate".into(),
            message: "give --tcp ADDR or --rtu PATH".into(),
        })
    };
    shutdown.cancel();
    let _ = stepper.await;
    r
}

/// The serial line `simulate --rtu PATH` serves: the RTU line the simulated devices are on
/// (the I/O module's, else the drive's, the reader's or the load cell's; else the first RTU
/// line; else the default 115200 8N1), with `path` for its port. Its baud rate, parity and
/// stop bits are the port's: the port used to be opened at 115200 8N1 whatever the line's
/// settings, so a master at 9600 8E1 saw only garbage.
pub fn simulated_rtu_line(cfg: &BusConfig, path: &str) -> LineConfig {
    let mut names = vec![&cfg.dio.line, &cfg.servo.line, &cfg.reader.line];
    if let Some(s) = &cfg.scale {
        names.push(&s.line);
    }
    let default = BusConfig::default().lines.remove(0);
    let mut line = names
        .into_iter()
        .filter_map(|n| cfg.line(n))
        .chain(&cfg.lines)
        .find(|l| matches!(l.transport, Transport::Rtu { .. }))
        .cloned()
        .unwrap_or(default);
    if let Transport::Rtu { path: p, .. } = &mut line.transport {
        *p = path.into();
    }
    line
}

async fn serve_rtu_path(
    line: &LineConfig,
    sim: Arc<Simulator>,
    silence: Duration,
    shutdown: CancellationToken,
) -> Result<(), BusError> {
    let Transport::Rtu { path, .. } = &line.transport else {
        unreachable!("simulated_rtu_line gives an RTU line");
    };
    if path == "pty" {
        let (ours, name) = open_pty()?;
        say(&format!("fieldbus simulator listening on rtu {name}"));
        sim::serve_rtu(ours, sim, silence, shutdown)
            .await
            .map_err(|e| BusError::io("rtu simulator", e))
    } else {
        let port = crate::client::open_serial(line)?;
        say(&format!("fieldbus simulator listening on rtu {path}"));
        sim::serve_rtu(port, sim, silence, shutdown)
            .await
            .map_err(|e| BusError::io("rtu simulator", e))
    }
}

/// A pseudo-terminal for the simulator: its end of the pair and the path of the other end,
/// which the master opens (exclusively, like a real port). The other end is closed here; the
/// simulator rides out the hang-up until the master opens it.
pub fn open_pty() -> Result<(tokio_serial::SerialStream, String), BusError> {
    let err = |source| BusError::Serial {
        line: "pty".into(),
        path: "pty".into(),
        source,
    };
    let (ours, theirs) = tokio_serial::SerialStream::pair().map_err(err)?;
    let name = tokio_serial::SerialPort::name(&theirs).ok_or_else(|| {
        err(tokio_serial::Error::new(
            tokio_serial::ErrorKind::Unknown,
            "pseudo-terminal without a name",
        ))
    })?;
    drop(theirs);
    Ok((ours, name))
}
