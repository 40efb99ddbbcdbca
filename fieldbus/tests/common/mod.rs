//! Shared helpers of the fieldbus integration tests: simulators on pseudo-terminals and TCP
//! port 0, bus masters on watch channels, polling with a deadline, and a Modbus TCP proxy
//! that answers chosen requests with an exception or not at all (a gateway, a device
//! refusing writes, a drive that drops the reads of one register).
#![allow(dead_code)]

use fieldbus::bench_plant::BenchPlant;
use fieldbus::sim::{self, SharedBackend, Simulator};
use fieldbus::{BusConfig, BusStats, LineConfig, Parity, Transport};
use plc::image::{DigitalInput, InputImage, OutputImage};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;

pub struct Rig {
    pub plant: Arc<Mutex<BenchPlant>>,
    pub sim: Arc<Simulator>,
    pub inputs: watch::Receiver<InputImage>,
    pub outputs: watch::Sender<OutputImage>,
    pub stats: BusStats,
    pub shutdown: CancellationToken,
    pub master: tokio::task::JoinHandle<Result<(), fieldbus::BusError>>,
}

impl Drop for Rig {
    fn drop(&mut self) {
        self.shutdown.cancel();
    }
}

pub fn rtu_line(path: &str) -> LineConfig {
    LineConfig {
        name: "rs485".into(),
        transport: Transport::Rtu {
            path: path.into(),
            baud: 115_200,
            parity: Parity::None,
            stop_bits: 1,
            data_bits: 8,
            inter_frame_silence_us: 0,
        },
        timeout_ms: 100,
        retries: 2,
        late_guard_ms: 0,
        other_transport_keys: Vec::new(),
    }
}

pub fn tcp_line(addr: &str) -> LineConfig {
    LineConfig {
        name: "rs485".into(),
        transport: Transport::Tcp {
            address: addr.into(),
        },
        timeout_ms: 100,
        retries: 2,
        late_guard_ms: 0,
        other_transport_keys: Vec::new(),
    }
}

/// A configuration for tests: the default maps, a read counter on the reader, fast back-off.
pub fn test_config(line: LineConfig) -> BusConfig {
    let mut c = BusConfig {
        lines: vec![line],
        ..BusConfig::default()
    };
    c.reader.seq_register = Some(6);
    c.link.backoff_initial_ms = 50;
    c.link.backoff_max_ms = 200;
    c
}

/// Starts the simulator on a pseudo-terminal; returns it and the path the master opens.
pub fn sim_rtu(
    cfg: &BusConfig,
    sd: &CancellationToken,
) -> (Arc<Mutex<BenchPlant>>, Arc<Simulator>, String) {
    let plant = Arc::new(Mutex::new(BenchPlant::new()));
    let (sim, path) = serve_rtu(cfg, plant.clone(), sd);
    (plant, sim, path)
}

/// The simulator over `backend` on a pseudo-terminal, the backend stepped in real time;
/// returns the simulator and the path a master opens.
pub fn serve_rtu(
    cfg: &BusConfig,
    backend: SharedBackend,
    sd: &CancellationToken,
) -> (Arc<Simulator>, String) {
    let sim = Simulator::new(cfg, backend.clone());
    let (ours, path) = fieldbus::cli::open_pty().expect("pty pair");
    tokio::spawn(sim::step_backend(backend, sd.clone()));
    tokio::spawn(sim::serve_rtu(
        ours,
        sim.clone(),
        Duration::from_micros(1750),
        sd.clone(),
    ));
    (sim, path)
}

/// Starts the simulator on TCP port 0; returns it and its address.
pub async fn sim_tcp(
    cfg: &BusConfig,
    sd: &CancellationToken,
) -> (Arc<Mutex<BenchPlant>>, Arc<Simulator>, String) {
    let plant = Arc::new(Mutex::new(BenchPlant::new()));
    let backend: SharedBackend = plant.clone();
    let sim = Simulator::new(cfg, backend.clone());
    let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = l.local_addr().unwrap().to_string();
    tokio::spawn(sim::step_backend(backend, sd.clone()));
    tokio::spawn(sim::serve_tcp(l, sim.clone(), sd.clone()));
    (plant, sim, addr)
}

/// Simulator plus bus master over RTU on a pseudo-terminal; `tweak` edits the master's
/// configuration (and the simulator's, which shares the maps).
pub async fn rig_rtu(tweak: impl FnOnce(&mut BusConfig)) -> Rig {
    let sd = CancellationToken::new();
    let mut cfg = test_config(rtu_line("placeholder"));
    tweak(&mut cfg);
    let (plant, sim, path) = sim_rtu(&cfg, &sd);
    if let Transport::Rtu { path: p, .. } = &mut cfg.lines[0].transport {
        *p = path;
    }
    start_master(cfg, plant, sim, sd)
}

/// Simulator plus bus master over TCP.
pub async fn rig_tcp(tweak: impl FnOnce(&mut BusConfig)) -> Rig {
    let sd = CancellationToken::new();
    let mut cfg = test_config(tcp_line("placeholder:1"));
    tweak(&mut cfg);
    let (plant, sim, addr) = sim_tcp(&cfg, &sd).await;
    cfg.lines[0].transport = Transport::Tcp { address: addr };
    start_master(cfg, plant, sim, sd)
}

pub fn start_master(
    cfg: BusConfig,
    plant: Arc<Mutex<BenchPlant>>,
    sim: Arc<Simulator>,
    sd: CancellationToken,
) -> Rig {
    let (itx, irx) = watch::channel(InputImage::default());
    let (otx, orx) = watch::channel(OutputImage::default());
    let stats = BusStats::new();
    let (s2, sd2) = (stats.clone(), sd.clone());
    let master = tokio::spawn(async move {
        let io_map = cfg.io_map.clone();
        fieldbus::run_io_with_stats(&cfg, &io_map, itx, orx, sd2, s2).await
    });
    Rig {
        plant,
        sim,
        inputs: irx,
        outputs: otx,
        stats,
        shutdown: sd,
        master,
    }
}

/// How long the tests wait for what should happen within a few polls.
pub const T: Duration = Duration::from_secs(5);

/// An absolute move to `target` pulses at the tests' speed and acceleration.
pub fn move_to(seq: u32, target: i32) -> plc::image::ServoCommand {
    plc::image::ServoCommand {
        seq,
        kind: plc::image::ServoCommandKind::MoveAbs {
            target_pulses: target,
            speed_pps: 100_000,
            accel_pps2: 1_000_000,
        },
    }
}

/// Waits until `f` holds for the input image, or panics with `what` after `timeout`.
pub async fn wait_for(
    rig: &Rig,
    what: &str,
    timeout: Duration,
    f: impl Fn(&InputImage) -> bool,
) -> InputImage {
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        let img = rig.inputs.borrow().clone();
        if f(&img) {
            return img;
        }
        if tokio::time::Instant::now() > deadline {
            panic!(
                "timed out waiting for {what}; image {img:?}\nstats:\n{}",
                rig.stats.report()
            );
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// What the proxy does with one request: forward it, or answer it with this exception.
pub type ProxyRule = dyn Fn(u8, u8) -> Option<u8> + Send + Sync;

/// A Modbus TCP proxy in front of `upstream` (like a TCP gateway in front of RTU devices):
/// `rule(unit, function)` decides per request; every request is counted by (unit, function).
pub struct Proxy {
    pub addr: String,
    pub counts: Arc<Mutex<std::collections::BTreeMap<(u8, u8), u64>>>,
}

impl Proxy {
    pub fn count(&self, unit: u8, functions: &[u8]) -> u64 {
        let c = self.counts.lock().unwrap();
        functions
            .iter()
            .map(|f| c.get(&(unit, *f)).copied().unwrap_or(0))
            .sum()
    }
}

pub async fn proxy_tcp(upstream: &str, rule: Arc<ProxyRule>, sd: &CancellationToken) -> Proxy {
    proxy_tcp_pdu(upstream, by_function(rule), sd).await
}

/// A [`ProxyRule`] over (unit, function) as a rule over the whole PDU.
pub fn by_function(rule: Arc<ProxyRule>) -> Arc<PduRule> {
    Arc::new(
        move |unit, pdu| match rule(unit, pdu.first().copied().unwrap_or(0)) {
            Some(code) => Verdict::Exception(code),
            None => Verdict::Forward,
        },
    )
}

/// Simulator plus bus master over TCP with a proxy between them whose `rule` decides per
/// request, the emergency stop released: the rig and the proxy.
pub async fn rig_behind_proxy(mut cfg: BusConfig, rule: Arc<PduRule>) -> (Rig, Proxy) {
    let sd = CancellationToken::new();
    let (plant, sim, addr) = sim_tcp(&cfg, &sd).await;
    let proxy = proxy_tcp_pdu(&addr, rule, &sd).await;
    cfg.lines[0].transport = Transport::Tcp {
        address: proxy.addr.clone(),
    };
    plant.lock().unwrap().set_input(DigitalInput::EstopOk, true);
    (start_master(cfg, plant, sim, sd), proxy)
}

/// What the proxy does with one request.
pub enum Verdict {
    Forward,
    /// Answered by the proxy with this exception code.
    Exception(u8),
    /// Never answered (the request is swallowed).
    Silent,
    /// Forwarded, and the device's answer swallowed: the device carries the request out,
    /// the master never hears of it.
    DropReply,
}

/// A rule over the request's unit and whole PDU (function code first).
pub type PduRule = dyn Fn(u8, &[u8]) -> Verdict + Send + Sync;

/// [`proxy_tcp`] with a rule that sees the whole request PDU.
pub async fn proxy_tcp_pdu(upstream: &str, rule: Arc<PduRule>, sd: &CancellationToken) -> Proxy {
    use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
    let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = l.local_addr().unwrap().to_string();
    let counts: Arc<Mutex<std::collections::BTreeMap<(u8, u8), u64>>> = Arc::default();
    let (up, c2, sd2) = (upstream.to_string(), counts.clone(), sd.clone());
    tokio::spawn(async move {
        loop {
            let (mut down, _) = tokio::select! {
                () = sd2.cancelled() => return,
                r = l.accept() => match r { Ok(c) => c, Err(_) => return },
            };
            let _ = down.set_nodelay(true);
            let (up, counts, rule, sd3) = (up.clone(), c2.clone(), rule.clone(), sd2.clone());
            tokio::spawn(async move {
                let Ok(mut upc) = tokio::net::TcpStream::connect(up.as_str()).await else {
                    return;
                };
                let _ = upc.set_nodelay(true);
                let relay = async {
                    loop {
                        let mut h = [0u8; 7];
                        down.read_exact(&mut h).await?;
                        let n = usize::from(u16::from_be_bytes([h[4], h[5]])).saturating_sub(1);
                        let mut pdu = vec![0u8; n];
                        down.read_exact(&mut pdu).await?;
                        let (unit, fc) = (h[6], pdu.first().copied().unwrap_or(0));
                        *counts.lock().unwrap().entry((unit, fc)).or_default() += 1;
                        let verdict = rule(unit, &pdu);
                        match verdict {
                            Verdict::Forward | Verdict::DropReply => {}
                            Verdict::Exception(code) => {
                                let mut m = h[..4].to_vec();
                                m.extend_from_slice(&3u16.to_be_bytes());
                                m.extend_from_slice(&[unit, fc | 0x80, code]);
                                down.write_all(&m).await?;
                                continue;
                            }
                            Verdict::Silent => continue,
                        }
                        upc.write_all(&h).await?;
                        upc.write_all(&pdu).await?;
                        let mut rh = [0u8; 7];
                        upc.read_exact(&mut rh).await?;
                        let rn = usize::from(u16::from_be_bytes([rh[4], rh[5]])).saturating_sub(1);
                        let mut rp = vec![0u8; rn];
                        upc.read_exact(&mut rp).await?;
                        if matches!(verdict, Verdict::DropReply) {
                            continue;
                        }
                        down.write_all(&rh).await?;
                        down.write_all(&rp).await?;
                    }
                    #[allow(unreachable_code)]
                    Ok::<(), std::io::Error>(())
                };
                tokio::select! {
                    () = sd3.cancelled() => {}
                    _ = relay => {}
                }
            });
        }
    });
    Proxy { addr, counts }
}
