//! The `simulate` arguments parse, fault flags land in the configuration, and a TCP
//! simulator on port 0 runs and stops.

use clap::Parser;
use fieldbus::BusConfig;
use fieldbus::bench_plant::BenchPlant;
use fieldbus::cli::{SimulateArgs, apply_fault_flags, simulate};
use std::sync::{Arc, Mutex};

#[derive(Debug, Parser)]
struct W {
    #[command(flatten)]
    a: SimulateArgs,
}

#[test]
fn fault_flags_apply_to_the_chosen_device() {
    let w = W::parse_from([
        "x",
        "--tcp",
        "127.0.0.1:0",
        "--fault-device",
        "reader",
        "--drop-share",
        "0.3",
        "--offline",
        "5:2.5",
    ]);
    let mut c = BusConfig::default();
    apply_fault_flags(&w.a, &mut c).unwrap();
    assert_eq!(c.faults.reader.drop_share, 0.3);
    assert_eq!(c.faults.reader.offline.len(), 1);
    assert_eq!(c.faults.servo.drop_share, 0.0);
    // The load cell has faults of its own (before, `simulate` could not fault it at all).
    let w = W::parse_from([
        "x",
        "--tcp",
        "127.0.0.1:0",
        "--fault-device",
        "scale",
        "--offline",
        "1:2",
    ]);
    let mut c = BusConfig::default();
    apply_fault_flags(&w.a, &mut c).unwrap();
    assert_eq!(c.faults.scale.offline.len(), 1);
    assert!(c.faults.dio.offline.is_empty() && c.faults.reader.offline.is_empty());
    // A share outside 0..=1 is refused at its flag, once (it was refused by the
    // configuration's check, naming `bus.faults.DEVICE.drop_share` for each of the four
    // devices, keys the command line never wrote: review s57).
    for (flag, v) in [
        ("--drop-share", "1.5"),
        ("--delay-share", "-0.1"),
        ("--exception-share", "x"),
    ] {
        let e = W::try_parse_from(["x", "--tcp", "127.0.0.1:0", &format!("{flag}={v}")])
            .unwrap_err()
            .to_string();
        assert!(e.contains(flag) && !e.contains("bus.faults"), "{e}");
    }
    assert!(W::try_parse_from(["x", "--tcp", "a:1", "--rtu", "pty"]).is_err());
}

/// Before session 52, with neither --tcp nor --rtu clap said only "--tcp <ADDR>" was
/// required, and --corrupt-crc-share was taken with --tcp without a word (TCP has no CRC).
#[test]
fn simulate_needs_one_of_tcp_and_rtu_and_refuses_a_crc_fault_on_tcp() {
    let e = W::try_parse_from(["x", "--config", "s.toml"])
        .unwrap_err()
        .to_string();
    assert!(e.contains("--tcp <ADDR>|--rtu <PATH>"), "{e}");
    let e = W::try_parse_from(["x", "--tcp", "a:1", "--rtu", "pty"])
        .unwrap_err()
        .to_string();
    assert!(e.contains("cannot be used with"), "{e}");
    let e = W::try_parse_from(["x", "--tcp", "127.0.0.1:0", "--corrupt-crc-share", "0.5"])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("--corrupt-crc-share")
            && e.contains("cannot be used with")
            && e.contains("--tcp"),
        "{e}"
    );
    let w = W::try_parse_from(["x", "--rtu", "pty", "--corrupt-crc-share", "0.5"]).unwrap();
    assert_eq!(w.a.corrupt_crc_share, Some(0.5));
    assert!(W::try_parse_from(["x", "--rtu", "pty"]).is_ok());
    assert!(W::try_parse_from(["x", "--tcp", "127.0.0.1:0"]).is_ok());
}

#[tokio::test]
async fn simulate_runs_and_stops() {
    let w = W::parse_from(["x", "--tcp", "127.0.0.1:0", "--run-for-s", "0.2"]);
    let backend = Arc::new(Mutex::new(BenchPlant::new()));
    simulate(
        w.a,
        BusConfig::default(),
        backend,
        tokio_util::sync::CancellationToken::new(),
    )
    .await
    .unwrap();
    let w = W::parse_from(["x", "--rtu", "pty", "--run-for-s", "0.2"]);
    let backend = Arc::new(Mutex::new(BenchPlant::new()));
    simulate(
        w.a,
        BusConfig::default(),
        backend,
        tokio_util::sync::CancellationToken::new(),
    )
    .await
    .unwrap();
}

#[test]
fn example_bus_section_parses() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("bus-example.toml");
    let c = fieldbus::cli::load_bus_config(&path).unwrap();
    assert_eq!(c.validate(), vec![]);
    // Apart from the load cell, the example is the default configuration.
    assert_eq!(
        BusConfig {
            scale: None,
            ..c.clone()
        },
        BusConfig::default()
    );
    assert_eq!(c.scale, Some(fieldbus::regmap::ScaleMap::default()));
    // A typo is reported with its name.
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace("coil_refresh_ms", "coil_refresh_s");
    let e = BusConfig::from_toml_str(&text).unwrap_err().to_string();
    assert!(e.contains("coil_refresh_s"), "{e}");
}

/// `simulate --rtu PATH` on a line configured at 9600 baud, even parity, 2 stop bits: the
/// simulator opens PATH (a pseudo-terminal's far end here) with those settings, read back
/// from the near end (a pty master reports its slave's termios), and answers a Modbus
/// request. The old code opened every port at 115200 8N1 whatever the line said.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn simulate_rtu_opens_the_port_with_the_line_s_settings() {
    use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
    use tokio_serial::SerialPort as _;
    let (mut ours, theirs) = tokio_serial::SerialStream::pair().unwrap();
    let path = theirs.name().unwrap();
    drop(theirs);
    let mut cfg = BusConfig::default();
    cfg.lines[0].transport = fieldbus::Transport::Rtu {
        path: "/dev/ttyUSB0".into(),
        baud: 9600,
        parity: fieldbus::Parity::Even,
        stop_bits: 2,
        data_bits: 8,
        inter_frame_silence_us: 0,
    };
    let w = W::parse_from(["x", "--rtu", &path, "--run-for-s", "5"]);
    let sd = tokio_util::sync::CancellationToken::new();
    let backend = Arc::new(Mutex::new(BenchPlant::new()));
    let sim = tokio::spawn(simulate(w.a, cfg, backend, sd.clone()));
    // The simulator has the port once a request is answered.
    let mut req = vec![1u8, 3, 0, 0x30, 0, 5];
    fieldbus::frame::push_crc(&mut req);
    let t0 = std::time::Instant::now();
    let mut got = Vec::new();
    while got.len() < 15 {
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(3),
            "no answer from the simulator: {got:02X?}"
        );
        if got.is_empty() {
            ours.write_all(&req).await.unwrap();
        }
        let mut b = [0u8; 64];
        match tokio::time::timeout(std::time::Duration::from_millis(100), ours.read(&mut b)).await {
            Ok(Ok(n)) if n > 0 => got.extend_from_slice(&b[..n]),
            _ => tokio::time::sleep(std::time::Duration::from_millis(10)).await,
        }
    }
    assert_eq!(&got[..3], &[1, 3, 10]);
    assert!(fieldbus::frame::has_valid_rtu_frame(&got), "{got:02X?}");
    // A Linux pty keeps 8 data bits and no parity whatever it is set to (pty_set_termios):
    // the baud rate and the stop bits show what the simulator asked for.
    let settings = (ours.baud_rate().unwrap(), ours.stop_bits().unwrap());
    assert_eq!(
        settings,
        (9600, tokio_serial::StopBits::Two),
        "the simulator's port settings"
    );
    sd.cancel();
    sim.await.unwrap().unwrap();
}

/// The line `simulate --rtu PATH` takes its settings from: the RTU line the devices are
/// on, whole (parity included), with PATH for its port; the default 115200 8N1 only when
/// the configuration has no RTU line.
#[test]
fn the_simulated_port_has_the_devices_line() {
    use fieldbus::cli::simulated_rtu_line;
    use fieldbus::{Parity, Transport};
    let rtu = |baud, parity| Transport::Rtu {
        path: "/dev/ttyS0".into(),
        baud,
        parity,
        stop_bits: 1,
        data_bits: 8,
        inter_frame_silence_us: 0,
    };
    let mut c = BusConfig::default();
    let mut other = c.lines[0].clone();
    other.name = "other".into();
    other.transport = rtu(19_200, Parity::Odd);
    c.lines[0].transport = rtu(9600, Parity::Even);
    c.lines.insert(0, other);
    let l = simulated_rtu_line(&c, "/dev/ttyUSB7");
    assert_eq!(l.name, "rs485");
    assert_eq!(
        l.transport,
        Transport::Rtu {
            path: "/dev/ttyUSB7".into(),
            baud: 9600,
            parity: Parity::Even,
            stop_bits: 1,
            data_bits: 8,
            inter_frame_silence_us: 0,
        }
    );
    // The devices on a TCP line: the first RTU line.
    c.lines[1].transport = Transport::Tcp {
        address: "10.0.0.1:502".into(),
    };
    assert_eq!(simulated_rtu_line(&c, "pty").name, "other");
    c.lines.remove(0);
    let l = simulated_rtu_line(&c, "pty");
    assert_eq!(l.transport, {
        let mut t = BusConfig::default().lines[0].transport.clone();
        if let Transport::Rtu { path, .. } = &mut t {
            *path = "pty".into();
        }
        t
    });
}
