//! Request-to-response latency of the bus master (timeout, retries, silence bookkeeping,
//! frame checks, statistics) against a simulator that answers at once, with a raw
//! tokio-modbus client (no scheduler, no checks) as the baseline in the same run, over TCP on
//! the loopback and over RTU on a pseudo-terminal pair. Requests alternate between the two
//! clients, 2 ms apart (so the RTU inter-frame silence has always elapsed), and the figures
//! are medians and 99th percentiles with the ratio driver/baseline.
//!
//! A second part measures the servo command latency through `run_io` (output image changed →
//! the drive executes the command), with the line busy with the normal polls of servo, I/O
//! and reader, against a raw write of the same command block on an idle line: the bus's
//! contribution to the feed cycle's timing error.
//!
//! Run: `cargo bench -p fieldbus --bench bus_latency` (N requests per client: env
//! `BUS_LATENCY_N`, default 1000; commands: N / 5).

use fieldbus::bench_plant::BenchPlant;
use fieldbus::client::{LineClient, Op};
use fieldbus::sim::{self, SharedBackend, Simulator};
use fieldbus::{BusConfig, BusStats, LineConfig, Parity, Transport};
use hdrhistogram::Histogram;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio_modbus::client::Client as _;
use tokio_modbus::{Request, Slave};
use tokio_util::sync::CancellationToken;

fn hist() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 10_000_000, 3).expect("constant bounds")
}

fn line(transport: Transport) -> LineConfig {
    LineConfig {
        name: "bench".into(),
        transport,
        timeout_ms: 500,
        retries: 0,
        late_guard_ms: 0,
        other_transport_keys: Vec::new(),
    }
}

fn report(name: &str, raw: &Histogram<u64>, drv: &Histogram<u64>) {
    let q = |h: &Histogram<u64>, p: f64| h.value_at_quantile(p);
    println!(
        "{name}: raw tokio-modbus p50 {} µs p99 {} µs | driver p50 {} µs p99 {} µs | ratio p50 {:.2} p99 {:.2} (n = {})",
        q(raw, 0.5),
        q(raw, 0.99),
        q(drv, 0.5),
        q(drv, 0.99),
        q(drv, 0.5) as f64 / q(raw, 0.5).max(1) as f64,
        q(drv, 0.99) as f64 / q(raw, 0.99).max(1) as f64,
        drv.len()
    );
}

fn simulator(cfg: &BusConfig, sd: &CancellationToken) -> Arc<Simulator> {
    let backend: SharedBackend = Arc::new(Mutex::new(BenchPlant::new()));
    tokio::spawn(sim::step_backend(backend.clone(), sd.clone()));
    Simulator::new(cfg, backend)
}

#[tokio::main(flavor = "current_thread")]
async fn main() {
    let n: usize = std::env::var("BUS_LATENCY_N")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1000);
    let sd = CancellationToken::new();
    let cfg = BusConfig::default();
    let (addr, n_regs) = (cfg.servo.feedback_block, 5u16);
    let op = Op::ReadHolding(addr, n_regs);
    let unit = cfg.servo.unit;

    // TCP.
    let sim_tcp = simulator(&cfg, &sd);
    let l = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .expect("bind");
    let a = l.local_addr().expect("addr");
    tokio::spawn(sim::serve_tcp(l, sim_tcp, sd.clone()));
    let mut raw = tokio_modbus::client::tcp::connect_slave(a, Slave(unit))
        .await
        .expect("connect");
    let mut drv = LineClient::new(
        &line(Transport::Tcp {
            address: a.to_string(),
        }),
        BusStats::new(),
    );
    let (mut hr, mut hd) = (hist(), hist());
    for _ in 0..n {
        tokio::time::sleep(Duration::from_millis(2)).await;
        let t = Instant::now();
        raw.call(Request::ReadHoldingRegisters(addr, n_regs))
            .await
            .expect("raw")
            .expect("raw exc");
        hr.record(t.elapsed().as_micros() as u64).ok();
        tokio::time::sleep(Duration::from_millis(2)).await;
        let t = Instant::now();
        drv.transact("servo", unit, &op).await.expect("driver");
        hd.record(t.elapsed().as_micros() as u64).ok();
    }
    report("tcp loopback", &hr, &hd);

    // RTU over two pseudo-terminal pairs (one per client, each with its own simulator).
    let rtu = |path: String| Transport::Rtu {
        path,
        baud: 115_200,
        parity: Parity::None,
        stop_bits: 1,
        data_bits: 8,
        inter_frame_silence_us: 0,
    };
    let (s1, p1) = fieldbus::cli::open_pty().expect("pty");
    let (s2, p2) = fieldbus::cli::open_pty().expect("pty");
    tokio::spawn(sim::serve_rtu(
        s1,
        simulator(&cfg, &sd),
        Duration::from_micros(1750),
        sd.clone(),
    ));
    tokio::spawn(sim::serve_rtu(
        s2,
        simulator(&cfg, &sd),
        Duration::from_micros(1750),
        sd.clone(),
    ));
    let port = fieldbus::client::open_serial(&line(rtu(p1))).expect("open pty");
    let mut raw = tokio_modbus::client::rtu::attach_slave(port, Slave(unit));
    let mut drv = LineClient::new(&line(rtu(p2)), BusStats::new());
    let (mut hr, mut hd) = (hist(), hist());
    for _ in 0..n {
        tokio::time::sleep(Duration::from_millis(2)).await;
        let t = Instant::now();
        raw.call(Request::ReadHoldingRegisters(addr, n_regs))
            .await
            .expect("raw")
            .expect("raw exc");
        hr.record(t.elapsed().as_micros() as u64).ok();
        tokio::time::sleep(Duration::from_millis(2)).await;
        let t = Instant::now();
        drv.transact("servo", unit, &op).await.expect("driver");
        hd.record(t.elapsed().as_micros() as u64).ok();
    }
    report("rtu pty", &hr, &hd);

    command_latency(&cfg, (n / 5).max(20), &sd).await;
    sd.cancel();
}

/// A backend that timestamps each servo command it receives.
struct Timed {
    inner: BenchPlant,
    last: Arc<Mutex<Option<(u32, Instant)>>>,
}

impl fieldbus::sim::DeviceBackend for Timed {
    fn step(&mut self, dt_s: f64) {
        self.inner.step(dt_s)
    }
    fn servo_command(&mut self, cmd: &plc::image::ServoCommand) {
        *self.last.lock().unwrap() = Some((cmd.seq, Instant::now()));
        self.inner.servo_command(cmd)
    }
    fn servo_feedback(&self) -> plc::image::ServoFeedback {
        self.inner.servo_feedback()
    }
    fn tag_frame(&self) -> plc::image::TagInput {
        self.inner.tag_frame()
    }
    fn digital_input(&self, s: plc::image::DigitalInput) -> bool {
        self.inner.digital_input(s)
    }
    fn set_digital_output(&mut self, s: plc::image::DigitalOutput, v: bool) {
        self.inner.set_digital_output(s, v)
    }
}

async fn command_latency(cfg: &BusConfig, n: usize, sd: &CancellationToken) {
    use plc::image::{InputImage, OutputImage, ServoCommand, ServoCommandKind};
    let rtu = |path: String| Transport::Rtu {
        path,
        baud: 115_200,
        parity: Parity::None,
        stop_bits: 1,
        data_bits: 8,
        inter_frame_silence_us: 0,
    };
    let cmd = |seq: u32| ServoCommand {
        seq,
        kind: ServoCommandKind::MoveAbs {
            target_pulses: seq as i32,
            speed_pps: 1_000_000,
            accel_pps2: 1_000_000,
        },
    };
    let start_sim = || {
        let (ours, path) = fieldbus::cli::open_pty().expect("pty");
        let last = Arc::new(Mutex::new(None));
        let backend: SharedBackend = Arc::new(Mutex::new(Timed {
            inner: BenchPlant::new(),
            last: last.clone(),
        }));
        tokio::spawn(sim::step_backend(backend.clone(), sd.clone()));
        tokio::spawn(sim::serve_rtu(
            ours,
            Simulator::new(cfg, backend),
            Duration::from_micros(1750),
            sd.clone(),
        ));
        (path, last)
    };
    let mut h_bus = hist();
    let mut h_raw = hist();
    // Through run_io with the normal polls.
    let (path, last) = start_sim();
    let mut c = cfg.clone();
    let mut l = line(rtu(path));
    l.name = cfg.servo.line.clone();
    l.timeout_ms = 50;
    c.lines = vec![l];
    let (itx, _irx) = tokio::sync::watch::channel(InputImage::default());
    let (otx, orx) = tokio::sync::watch::channel(OutputImage::default());
    let sd2 = sd.child_token();
    let c2 = c.clone();
    let master =
        tokio::spawn(async move { fieldbus::run_io(&c2, &c2.io_map, itx, orx, sd2).await });
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(!master.is_finished(), "run_io ended: {:?}", master.await);
    for k in 1..=n as u32 {
        // Spread the command instants over the poll cycle.
        tokio::time::sleep(Duration::from_micros(
            20_000 + u64::from(k * 3_331 % 10_000),
        ))
        .await;
        let t0 = Instant::now();
        otx.send_modify(|o| o.servo = cmd(k));
        tokio::time::sleep(Duration::from_millis(30)).await;
        match *last.lock().unwrap() {
            Some((s, t)) if s == k => {
                h_bus.record(t.duration_since(t0).as_micros() as u64).ok();
            }
            other => eprintln!("command {k} not executed within 30 ms ({other:?})"),
        }
    }
    master.abort();
    // Raw write of the same block on an idle line.
    let (path, last) = start_sim();
    let port = fieldbus::client::open_serial(&line(rtu(path))).expect("open pty");
    let mut raw = tokio_modbus::client::rtu::attach_slave(port, Slave(cfg.servo.unit));
    for k in 1..=n as u32 {
        tokio::time::sleep(Duration::from_millis(5)).await;
        let words = fieldbus::regmap::encode_servo_command(&cmd(k), cfg.servo.word_order).to_vec();
        let t0 = Instant::now();
        raw.call(Request::WriteMultipleRegisters(
            cfg.servo.command_block,
            words.into(),
        ))
        .await
        .expect("raw")
        .expect("raw exc");
        if let Some((s, t)) = *last.lock().unwrap()
            && s == k as u16 as u32
        {
            h_raw.record(t.duration_since(t0).as_micros() as u64).ok();
        }
    }
    let q = |h: &Histogram<u64>, p: f64| h.value_at_quantile(p);
    println!(
        "servo command latency (output image → drive executes), rtu pty: raw write on an idle line p50 {} µs p99 {} µs (n = {}) | run_io with polls p50 {} µs p99 {} µs max {} µs (n = {}) | ratio p50 {:.2}",
        q(&h_raw, 0.5),
        q(&h_raw, 0.99),
        h_raw.len(),
        q(&h_bus, 0.5),
        q(&h_bus, 0.99),
        h_bus.max(),
        h_bus.len(),
        q(&h_bus, 0.5) as f64 / q(&h_raw, 0.5).max(1) as f64
    );
}
