//! Device simulators speaking real Modbus frames (RTU over a serial line or pseudo-terminal,
//! and Modbus TCP): the RFID reader, the servo drive and the digital I/O module with the
//! register maps of [`crate::regmap`] (32-bit values in each map's `word_order`, so either
//! order can be simulated), backed by a [`DeviceBackend`] (the simulated plant), with fault
//! injection (dropped, late, CRC-corrupted and exception answers, devices off line).

use crate::config::{BusConfig, FaultSpec};
use crate::frame::{self, Request, Response};
use crate::regmap::{self, RegisterKind, SERVO_COMMAND_FIELDS, SERVO_FEEDBACK_FIELDS};
use plc::image::{DigitalInput, DigitalOutput, ServoCommand, ServoFeedback, TagInput};
use rand::{Rng as _, SeedableRng as _, rngs::StdRng};
use std::io;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncReadExt as _, AsyncWrite, AsyncWriteExt as _};
use tokio::net::TcpListener;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

/// What the simulated devices are connected to: the plant, as the devices see it.
pub trait DeviceBackend: Send {
    /// Advances the plant by `dt_s` seconds.
    fn step(&mut self, dt_s: f64);
    /// The drive received a new command.
    fn servo_command(&mut self, cmd: &ServoCommand);
    fn servo_feedback(&self) -> ServoFeedback;
    /// The reader's current frame (a new `seq` per read): `words` as the reader holds them,
    /// served as they are; a backend that knows the animal's number gives it in `id` (with
    /// `check_ok` false for a tag that reads with a failing check), and a reader of another
    /// profile than the seed's (`[bus.reader] profile`) serves that number in its own frame.
    fn tag_frame(&self) -> TagInput;
    /// Whether the reader is connected (an unplugged reader does not answer).
    fn reader_online(&self) -> bool {
        true
    }
    /// The load cell (`None`: the station has none, the unit does not answer).
    fn scale(&self) -> Option<plc::image::ScaleInput> {
        None
    }
    fn digital_input(&self, s: DigitalInput) -> bool;
    fn set_digital_output(&mut self, s: DigitalOutput, v: bool);
}

/// A backend shared by the servers and the stepping task.
pub type SharedBackend = Arc<Mutex<dyn DeviceBackend>>;

/// The three simulated devices.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SimDevice {
    Reader,
    Servo,
    Dio,
    Scale,
}

/// Counters of the simulator.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SimCounters {
    /// Requests addressed to one of the simulated units and decoded.
    pub requests: u64,
    pub answered: u64,
    pub dropped: u64,
    pub delayed: u64,
    pub corrupted: u64,
    pub exceptions_injected: u64,
    /// Requests ignored because the device was off line (forced, scheduled, or absent from
    /// the backend: a reader off line, no load cell).
    pub offline: u64,
    /// Incoming frames with a bad CRC or broken framing.
    pub bad_frames: u64,
    /// Servo commands executed (new command_seq).
    pub servo_commands: u64,
    /// RTU: shortest time between the end of an answer and the first byte of the next
    /// request, µs (the master's inter-frame silence as seen on the line).
    pub min_request_gap_us: Option<u64>,
}

#[derive(Debug)]
struct FaultState {
    reader: FaultSpec,
    servo: FaultSpec,
    dio: FaultSpec,
    scale: FaultSpec,
    forced_offline: [bool; 4],
    rng: StdRng,
}

#[derive(Debug)]
struct ServoRegs {
    command: [u16; 8],
    enable: u16,
    last_seq: Option<u16>,
}

/// The simulated devices behind one or more servers.
pub struct Simulator {
    cfg: BusConfig,
    backend: SharedBackend,
    start: Instant,
    faults: Mutex<FaultState>,
    servo: Mutex<ServoRegs>,
    coils: Mutex<Vec<bool>>,
    counters: Mutex<SimCounters>,
}

impl std::fmt::Debug for Simulator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Simulator").finish_non_exhaustive()
    }
}

/// What to do with an answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Action {
    Reply(Vec<u8>),
    Late(Duration, Vec<u8>),
    /// Reply with a corrupted CRC (RTU; sent intact over TCP, which has no CRC).
    Corrupt(Vec<u8>),
    Silent,
}

fn lock<T: ?Sized>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Simulator {
    /// Simulated devices with the configuration's maps and fault settings.
    pub fn new(cfg: &BusConfig, backend: SharedBackend) -> Arc<Simulator> {
        Arc::new(Simulator {
            backend,
            start: Instant::now(),
            faults: Mutex::new(FaultState {
                reader: cfg.faults.reader.clone(),
                servo: cfg.faults.servo.clone(),
                dio: cfg.faults.dio.clone(),
                scale: cfg.faults.scale.clone(),
                forced_offline: [false; 4],
                rng: StdRng::seed_from_u64(cfg.faults.seed),
            }),
            servo: Mutex::new(ServoRegs {
                command: [0; 8],
                enable: 0,
                last_seq: None,
            }),
            coils: Mutex::new(vec![false; usize::from(cfg.dio.coil_count)]),
            counters: Mutex::new(SimCounters::default()),
            cfg: cfg.clone(),
        })
    }

    /// The backend.
    pub fn backend(&self) -> &SharedBackend {
        &self.backend
    }

    /// Takes a device off line (true) or back (false), like pulling its plug.
    pub fn set_offline(&self, d: SimDevice, off: bool) {
        lock(&self.faults).forced_offline[d as usize] = off;
    }

    /// Replaces a device's fault settings.
    pub fn set_faults(&self, d: SimDevice, spec: FaultSpec) {
        let mut f = lock(&self.faults);
        match d {
            SimDevice::Reader => f.reader = spec,
            SimDevice::Servo => f.servo = spec,
            SimDevice::Dio => f.dio = spec,
            SimDevice::Scale => f.scale = spec,
        }
    }

    /// A copy of the counters.
    pub fn counters(&self) -> SimCounters {
        lock(&self.counters).clone()
    }

    /// The coils as last written by the master.
    pub fn coils(&self) -> Vec<bool> {
        lock(&self.coils).clone()
    }

    fn device_of(&self, unit: u8) -> Option<SimDevice> {
        if unit == self.cfg.reader.unit {
            Some(SimDevice::Reader)
        } else if unit == self.cfg.servo.unit {
            Some(SimDevice::Servo)
        } else if unit == self.cfg.dio.unit {
            Some(SimDevice::Dio)
        } else if self.cfg.scale.as_ref().is_some_and(|s| s.unit == unit) {
            Some(SimDevice::Scale)
        } else {
            None
        }
    }

    /// Handles one request PDU addressed to `unit`; `None` when no simulated device has it.
    pub fn handle(&self, unit: u8, pdu: &[u8]) -> Option<Action> {
        let dev = self.device_of(unit)?;
        let fc = *pdu.first()?;
        // A device the plant does not have now (a reader unplugged by the plant's script, a
        // station without a load cell) is off line: silent, as a real absent device is (it
        // used to answer: the reader its last frame, the load cell zeros).
        let absent = match dev {
            SimDevice::Reader => !lock(&self.backend).reader_online(),
            SimDevice::Scale => lock(&self.backend).scale().is_none(),
            SimDevice::Servo | SimDevice::Dio => false,
        };
        let mut counters = lock(&self.counters);
        counters.requests += 1;
        let (drop, exc, delay, corrupt) = {
            let mut f = lock(&self.faults);
            let t = self.start.elapsed().as_secs_f64();
            let forced = f.forced_offline[dev as usize];
            let spec = match dev {
                SimDevice::Reader => f.reader.clone(),
                SimDevice::Servo => f.servo.clone(),
                SimDevice::Dio => f.dio.clone(),
                SimDevice::Scale => f.scale.clone(),
            };
            if absent
                || forced
                || spec
                    .offline
                    .iter()
                    .any(|o| t >= o.start_s && t < o.start_s + o.duration_s)
            {
                counters.offline += 1;
                return Some(match spec.offline_exception {
                    // A gateway in front of the unplugged device answers for it.
                    Some(code) => {
                        counters.exceptions_injected += 1;
                        counters.answered += 1;
                        Action::Reply(frame::encode_response(fc, &Err(code)))
                    }
                    None => Action::Silent,
                });
            }
            let mut dice = |p: f64| p > 0.0 && f.rng.random::<f64>() < p;
            let drop = dice(spec.drop_share);
            let exc = dice(spec.exception_share).then_some(spec.exception_code);
            let delay = dice(spec.delay_share).then(|| Duration::from_millis(spec.delay_ms));
            let corrupt = dice(spec.corrupt_crc_share);
            (drop, exc, delay, corrupt)
        };
        if drop {
            counters.dropped += 1;
            return Some(Action::Silent);
        }
        let result = match exc {
            Some(code) => {
                counters.exceptions_injected += 1;
                Err(code)
            }
            None => frame::decode_request(pdu).and_then(|req| self.serve(dev, req, &mut counters)),
        };
        let out = frame::encode_response(fc, &result);
        counters.answered += 1;
        Some(if let Some(d) = delay {
            counters.delayed += 1;
            Action::Late(d, out)
        } else if corrupt {
            counters.corrupted += 1;
            Action::Corrupt(out)
        } else {
            Action::Reply(out)
        })
    }

    fn serve(
        &self,
        dev: SimDevice,
        req: Request,
        counters: &mut SimCounters,
    ) -> Result<Response, u8> {
        const ILLEGAL_FUNCTION: u8 = 1;
        const ILLEGAL_ADDRESS: u8 = 2;
        const ILLEGAL_VALUE: u8 = 3;
        let range = |a: u16, n: usize, lo: u16, len: usize| -> Option<usize> {
            let (a, lo) = (usize::from(a), usize::from(lo));
            (a >= lo && a + n <= lo + len).then(|| a - lo)
        };
        match dev {
            SimDevice::Reader => {
                let m = &self.cfg.reader;
                let (a, n) = match (req, m.registers) {
                    (Request::ReadHoldingRegisters(a, n), RegisterKind::Holding)
                    | (Request::ReadInputRegisters(a, n), RegisterKind::Input) => (a, n),
                    _ => return Err(ILLEGAL_FUNCTION),
                };
                let t = lock(&self.backend).tag_frame();
                let data = reader_words(m.profile, &t);
                let seq_reg = m.sim_seq_register();
                let mut words = Vec::with_capacity(usize::from(n));
                // In u32: a block may end at register 65535 inclusive.
                let (start, end) = (u32::from(m.start), u32::from(m.start) + u32::from(m.count));
                for r in u32::from(a)..u32::from(a) + u32::from(n) {
                    if r >= start && r < end {
                        words.push(data.get((r - start) as usize).copied().unwrap_or(0));
                    } else if r == u32::from(seq_reg) {
                        words.push(t.seq as u16);
                    } else {
                        return Err(ILLEGAL_ADDRESS);
                    }
                }
                Ok(Response::Words(words))
            }
            SimDevice::Servo => {
                let m = &self.cfg.servo;
                let ncmd = SERVO_COMMAND_FIELDS.len();
                let nfb = SERVO_FEEDBACK_FIELDS.len();
                match req {
                    Request::ReadHoldingRegisters(a, n) => {
                        let n = usize::from(n);
                        if let Some(off) = range(a, n, m.feedback_block, nfb) {
                            let fb = regmap::encode_servo_feedback(
                                &lock(&self.backend).servo_feedback(),
                                m.word_order,
                            );
                            Ok(Response::Words(fb[off..off + n].to_vec()))
                        } else if let Some(off) = range(a, n, m.command_block, ncmd) {
                            Ok(Response::Words(
                                lock(&self.servo).command[off..off + n].to_vec(),
                            ))
                        } else if range(a, n, m.enable_register, 1).is_some() {
                            Ok(Response::Words(vec![lock(&self.servo).enable]))
                        } else {
                            Err(ILLEGAL_ADDRESS)
                        }
                    }
                    Request::WriteSingleRegister(a, v) if a == m.enable_register => {
                        if v > 1 {
                            return Err(ILLEGAL_VALUE);
                        }
                        lock(&self.servo).enable = v;
                        lock(&self.backend).set_digital_output(DigitalOutput::ServoEnable, v == 1);
                        Ok(Response::Echo(a, v))
                    }
                    Request::WriteSingleRegister(a, v) => self
                        .write_servo(a, &[v], counters)
                        .map(|()| Response::Echo(a, v)),
                    Request::WriteMultipleRegisters(a, v) => {
                        let n = v.len() as u16;
                        self.write_servo(a, &v, counters)
                            .map(|()| Response::Echo(a, n))
                    }
                    _ => Err(ILLEGAL_FUNCTION),
                }
            }
            SimDevice::Scale => {
                let Some(m) = &self.cfg.scale else {
                    return Err(ILLEGAL_FUNCTION);
                };
                let Request::ReadHoldingRegisters(a, n) = req else {
                    return Err(ILLEGAL_FUNCTION);
                };
                let n = usize::from(n);
                let off =
                    range(a, n, m.block, regmap::SCALE_FIELDS.len()).ok_or(ILLEGAL_ADDRESS)?;
                let r = lock(&self.backend).scale().unwrap_or_default();
                Ok(Response::Words(
                    regmap::encode_scale(&r, m.word_order)[off..off + n].to_vec(),
                ))
            }
            SimDevice::Dio => {
                let m = &self.cfg.dio;
                match req {
                    Request::ReadDiscreteInputs(a, n) => {
                        let off = range(
                            a,
                            usize::from(n),
                            m.discrete_inputs_start,
                            usize::from(m.discrete_input_count),
                        )
                        .ok_or(ILLEGAL_ADDRESS)?;
                        let b = lock(&self.backend);
                        let bits = (off..off + usize::from(n))
                            .map(|i| {
                                self.cfg
                                    .io_map
                                    .inputs
                                    .iter()
                                    .find(|(_, c)| usize::from(**c) == i)
                                    .is_some_and(|(s, _)| b.digital_input(*s))
                            })
                            .collect();
                        Ok(Response::Bits(bits))
                    }
                    Request::ReadCoils(a, n) => {
                        let off =
                            range(a, usize::from(n), m.coils_start, usize::from(m.coil_count))
                                .ok_or(ILLEGAL_ADDRESS)?;
                        Ok(Response::Bits(
                            lock(&self.coils)[off..off + usize::from(n)].to_vec(),
                        ))
                    }
                    Request::WriteSingleCoil(a, v) => {
                        self.write_coils(a, &[v])?;
                        Ok(Response::Echo(a, if v { 0xFF00 } else { 0 }))
                    }
                    Request::WriteMultipleCoils(a, v) => {
                        self.write_coils(a, &v)?;
                        Ok(Response::Echo(a, v.len() as u16))
                    }
                    _ => Err(ILLEGAL_FUNCTION),
                }
            }
        }
    }

    fn write_coils(&self, a: u16, v: &[bool]) -> Result<(), u8> {
        let m = &self.cfg.dio;
        let (a, lo) = (usize::from(a), usize::from(m.coils_start));
        if a < lo || a + v.len() > lo + usize::from(m.coil_count) {
            return Err(2);
        }
        let mut coils = lock(&self.coils);
        coils[a - lo..a - lo + v.len()].copy_from_slice(v);
        let mut b = lock(&self.backend);
        for (&s, &c) in &self.cfg.io_map.outputs {
            b.set_digital_output(s, coils[usize::from(c)]);
        }
        Ok(())
    }

    fn write_servo(&self, a: u16, v: &[u16], counters: &mut SimCounters) -> Result<(), u8> {
        let m = &self.cfg.servo;
        let (a, lo) = (usize::from(a), usize::from(m.command_block));
        if a < lo || a + v.len() > lo + SERVO_COMMAND_FIELDS.len() {
            return Err(2);
        }
        let mut regs = lock(&self.servo);
        let mut next = regs.command;
        next[a - lo..a - lo + v.len()].copy_from_slice(v);
        let seq_written = (a - lo..a - lo + v.len()).contains(&7);
        let cmd = regmap::decode_servo_command(&next, m.word_order).map_err(|_| 3u8)?;
        regs.command = next;
        if seq_written && regs.last_seq != Some(next[7]) {
            regs.last_seq = Some(next[7]);
            counters.servo_commands += 1;
            lock(&self.backend).servo_command(&cmd);
        }
        Ok(())
    }
}

/// Steps the backend every millisecond (with the measured interval) until cancelled.
pub async fn step_backend(backend: SharedBackend, shutdown: CancellationToken) {
    let mut iv = tokio::time::interval(Duration::from_millis(1));
    iv.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut last = Instant::now();
    loop {
        tokio::select! {
            () = shutdown.cancelled() => return,
            _ = iv.tick() => {
                let now = Instant::now();
                let dt = (now - last).as_secs_f64();
                last = now;
                lock(&backend).step(dt);
            }
        }
    }
}

/// Serves Modbus RTU on a byte stream (a serial port or one end of a pseudo-terminal pair).
/// A frame ends at its length (from the function code) or at `silence` without bytes (a
/// function the simulators do not serve, answered with exception 1 when its CRC checks);
/// a bad CRC or a broken frame is discarded (counted in `bad_frames`) without an answer.
pub async fn serve_rtu<T>(
    mut io: T,
    sim: Arc<Simulator>,
    silence: Duration,
    shutdown: CancellationToken,
) -> io::Result<()>
where
    T: AsyncRead + AsyncWrite + Unpin,
{
    let mut buf: Vec<u8> = Vec::with_capacity(512);
    let mut chunk = [0u8; 512];
    let mut last_reply_at: Option<Instant> = None;
    loop {
        let read = tokio::select! {
            () = shutdown.cancelled() => return Ok(()),
            r = tokio::time::timeout(silence.max(Duration::from_micros(500)), io.read(&mut chunk)) => r,
        };
        match read {
            Err(_) => {
                // Silence: the frame of a function whose length cannot be told from its
                // bytes ends here, and is answered (exception 1, illegal function) when its
                // CRC checks; it used to be dropped without an answer. Anything else
                // buffered is an incomplete frame.
                if !buf.is_empty() {
                    let n = buf.len();
                    if n >= 4
                        && frame::request_pdu_len(&buf[1..]).is_err()
                        && frame::crc16(&buf[..n - 2])
                            == u16::from_le_bytes([buf[n - 2], buf[n - 1]])
                    {
                        let f = std::mem::take(&mut buf);
                        answer_rtu(&mut io, &sim, f[0], &f[1..n - 2], &mut last_reply_at).await?;
                    } else {
                        lock(&sim.counters).bad_frames += 1;
                    }
                    buf.clear();
                }
                continue;
            }
            Ok(Ok(0)) => {
                // Pseudo-terminal without a reader on the other side: wait and retry.
                tokio::time::sleep(Duration::from_millis(20)).await;
                continue;
            }
            Ok(Ok(n)) => {
                if buf.is_empty()
                    && let Some(t) = last_reply_at.take()
                {
                    let gap = t.elapsed().as_micros() as u64;
                    let mut c = lock(&sim.counters);
                    c.min_request_gap_us = Some(c.min_request_gap_us.map_or(gap, |g| g.min(gap)));
                }
                buf.extend_from_slice(&chunk[..n]);
            }
            Ok(Err(e)) if e.raw_os_error() == Some(5) => {
                // EIO: the other end of a pseudo-terminal is closed for now.
                tokio::time::sleep(Duration::from_millis(20)).await;
                continue;
            }
            Ok(Err(e)) => return Err(e),
        }
        // Take every complete frame out of the buffer.
        while buf.len() >= 2 {
            let len = match frame::request_pdu_len(&buf[1..]) {
                Ok(Some(l)) => l,
                Ok(None) => break,
                Err(_) => {
                    // Unknown function: its length cannot be told; it ends at the silence.
                    break;
                }
            };
            let total = 1 + len + 2;
            if buf.len() < total {
                break;
            }
            let f: Vec<u8> = buf.drain(..total).collect();
            let crc = u16::from_le_bytes([f[total - 2], f[total - 1]]);
            if frame::crc16(&f[..total - 2]) != crc {
                lock(&sim.counters).bad_frames += 1;
                buf.clear();
                break;
            }
            answer_rtu(&mut io, &sim, f[0], &f[1..total - 2], &mut last_reply_at).await?;
        }
    }
}

/// Hands one RTU request to the simulator and writes its answer, if any.
async fn answer_rtu<T>(
    io: &mut T,
    sim: &Simulator,
    unit: u8,
    pdu: &[u8],
    last_reply_at: &mut Option<Instant>,
) -> io::Result<()>
where
    T: AsyncWrite + Unpin,
{
    let Some(action) = sim.handle(unit, pdu) else {
        return Ok(());
    };
    let (delay, pdu, corrupt) = match action {
        Action::Silent => return Ok(()),
        Action::Reply(p) => (None, p, false),
        Action::Late(d, p) => (Some(d), p, false),
        Action::Corrupt(p) => (None, p, true),
    };
    if let Some(d) = delay {
        tokio::time::sleep(d).await;
    }
    let mut out = Vec::with_capacity(pdu.len() + 3);
    out.push(unit);
    out.extend_from_slice(&pdu);
    frame::push_crc(&mut out);
    if corrupt {
        let last = out.len() - 1;
        out[last] ^= 0xA5;
    }
    io.write_all(&out).await?;
    // The answer is on the line once written: stamped before the flush, whose await may
    // hand the thread to other work and date the end later than the master saw it (a
    // clean-clone CI run measured a 3630 µs gap against 3646 µs that way).
    *last_reply_at = Some(Instant::now());
    io.flush().await
}

/// Serves Modbus TCP on a listener until cancelled; each connection gets its own task.
pub async fn serve_tcp(
    listener: TcpListener,
    sim: Arc<Simulator>,
    shutdown: CancellationToken,
) -> io::Result<()> {
    loop {
        let (sock, _) = tokio::select! {
            () = shutdown.cancelled() => return Ok(()),
            r = listener.accept() => r?,
        };
        let _ = sock.set_nodelay(true);
        let sim = sim.clone();
        let sd = shutdown.clone();
        tokio::spawn(async move {
            tokio::select! {
                () = sd.cancelled() => {}
                r = tcp_connection(sock, sim) => {
                    if let Err(e) = r {
                        tracing::debug!(error = %e, "simulator connection closed");
                    }
                }
            }
        });
    }
}

async fn tcp_connection(mut sock: tokio::net::TcpStream, sim: Arc<Simulator>) -> io::Result<()> {
    let mut hdr = [0u8; 7];
    loop {
        sock.read_exact(&mut hdr).await?;
        let len = usize::from(u16::from_be_bytes([hdr[4], hdr[5]]));
        if !(2..=254).contains(&len) || hdr[2..4] != [0, 0] {
            lock(&sim.counters).bad_frames += 1;
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                "bad MBAP header",
            ));
        }
        let mut pdu = vec![0u8; len - 1];
        sock.read_exact(&mut pdu).await?;
        let unit = hdr[6];
        let action = sim.handle(unit, &pdu).unwrap_or_else(|| {
            // Modbus TCP gateway convention: exception 0x0B for an absent unit.
            Action::Reply(vec![pdu[0] | 0x80, 0x0B])
        });
        let (delay, out) = match action {
            Action::Silent => continue,
            Action::Reply(p) | Action::Corrupt(p) => (None, p),
            Action::Late(d, p) => (Some(d), p),
        };
        if let Some(d) = delay {
            tokio::time::sleep(d).await;
        }
        let mut msg = Vec::with_capacity(out.len() + 7);
        msg.extend_from_slice(&hdr[0..4]);
        msg.extend_from_slice(&((out.len() + 1) as u16).to_be_bytes());
        msg.push(unit);
        msg.extend_from_slice(&out);
        sock.write_all(&msg).await?;
    }
}

/// The data words the simulated reader serves for the backend's frame `t`: its words, or
/// for an FDX-B reader with the animal's number known, the FDX-B code of that number. A tag
/// that reads with a failing check, or a number no FDX-B code carries, is served with
/// country 0, which the master's plausibility check refuses (a real reader checks the
/// code's CRC on the air and delivers no such frame; here the station sees a bad read).
fn reader_words(profile: regmap::TagProfile, t: &TagInput) -> [u16; 4] {
    match profile {
        regmap::TagProfile::FdxB if t.id != 0 => {
            let f = crate::tag::FdxB::from_number(t.id).filter(|_| t.check_ok);
            f.unwrap_or(crate::tag::FdxB {
                animal: true,
                data_block: false,
                country: 0,
                national_id: (t.id % 1_000_000_000_000) & ((1 << 38) - 1),
            })
            .to_words()
        }
        _ => t.words,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench_plant::BenchPlant;
    use crate::config::OfflinePeriod;

    #[tokio::test]
    async fn configured_offline_period_silences_the_device() {
        let mut cfg = BusConfig::default();
        cfg.faults.servo.offline = vec![OfflinePeriod {
            start_s: 0.0,
            duration_s: 0.15,
        }];
        let sim = Simulator::new(&cfg, Arc::new(Mutex::new(BenchPlant::new())));
        let read_fb = [3u8, 0, 0x30, 0, 5];
        assert_eq!(sim.handle(cfg.servo.unit, &read_fb), Some(Action::Silent));
        // Other devices answer meanwhile; unknown units are not ours.
        assert!(matches!(
            sim.handle(cfg.reader.unit, &[3, 0, 2, 0, 4]),
            Some(Action::Reply(_))
        ));
        assert_eq!(sim.handle(99, &read_fb), None);
        tokio::time::sleep(Duration::from_millis(200)).await;
        match sim.handle(cfg.servo.unit, &read_fb) {
            Some(Action::Reply(pdu)) => assert_eq!(&pdu[..2], &[3, 10]),
            other => panic!("{other:?}"),
        }
        // Reading outside the map is an exception, not a crash.
        assert_eq!(
            sim.handle(cfg.servo.unit, &[3, 0x12, 0x34, 0, 2]),
            Some(Action::Reply(vec![0x83, 2]))
        );
        assert_eq!(sim.counters().offline, 1);
    }
}
