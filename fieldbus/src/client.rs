//! One Modbus client per line (tokio-modbus over a serial port or TCP) with what the async
//! client lacks: a timeout and bounded retries on every request, the RTU inter-frame silence,
//! CRC/framing error detection, and protection against late answers (after a failed attempt
//! the line must stay quiet for a guard time, whatever arrived is discarded, and a fresh
//! client context is attached; on TCP the connection is replaced). Every answer is checked
//! against its request (unit, function, length, echo) before use.

use crate::config::{LineConfig, Parity, Transport};
use crate::error::{BusError, TransactionError};
use crate::frame::{has_valid_rtu_frame, rtu_response_len};
use crate::stats::{BusStats, LineStats};
use std::borrow::Cow;
use std::io;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context as TaskCx, Poll};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::TcpStream;
use tokio::time::Instant;
use tokio_modbus::client::{Client as _, Context};
use tokio_modbus::prelude::SlaveContext as _;
use tokio_modbus::{Request, Response, Slave};
use tokio_serial::{SerialPortBuilderExt as _, SerialStream};

/// One Modbus operation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Op {
    ReadCoils(u16, u16),
    ReadDiscreteInputs(u16, u16),
    ReadHolding(u16, u16),
    ReadInput(u16, u16),
    WriteRegister(u16, u16),
    WriteRegisters(u16, Vec<u16>),
    WriteCoils(u16, Vec<bool>),
}

impl Op {
    /// A read: repeating it changes nothing on the device.
    pub fn is_read(&self) -> bool {
        matches!(
            self,
            Op::ReadCoils(..)
                | Op::ReadDiscreteInputs(..)
                | Op::ReadHolding(..)
                | Op::ReadInput(..)
        )
    }
}

/// How a request is named in the log: the function, what it reads or writes, and where
/// ("function 16 write of 8 registers at 16 (0x0010)").
impl std::fmt::Display for Op {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (fc, what, a, n) = match self {
            Op::ReadCoils(a, n) => (1, "read of", *a, (*n, "coil")),
            Op::ReadDiscreteInputs(a, n) => (2, "read of", *a, (*n, "discrete input")),
            Op::ReadHolding(a, n) => (3, "read of", *a, (*n, "holding register")),
            Op::ReadInput(a, n) => (4, "read of", *a, (*n, "input register")),
            Op::WriteRegister(a, _) => (6, "write of", *a, (1, "register")),
            Op::WriteRegisters(a, v) => (16, "write of", *a, (v.len() as u16, "register")),
            Op::WriteCoils(a, v) => (15, "write of", *a, (v.len() as u16, "coil")),
        };
        let (n, unit) = n;
        let s = if n == 1 { "" } else { "s" };
        write!(f, "function {fc} {what} {n} {unit}{s} at {a} ({a:#06x})")
    }
}

/// The useful part of an answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Reply {
    Words(Vec<u16>),
    Bits(Vec<bool>),
    Done,
}

/// Shared state of a tapped transport.
#[derive(Debug, Default)]
struct TapState {
    /// Bytes received since the current attempt started.
    capture: Vec<u8>,
    /// When the last byte arrived.
    last_rx: Option<Instant>,
    /// Check RTU frames as they arrive (fail a read at once on a bad CRC instead of letting
    /// the client wait for its timeout).
    rtu_check: bool,
    /// A bad frame was reported for the current attempt.
    crc_flagged: bool,
}

/// A transport shared between successive tokio-modbus contexts, recording what it receives.
#[derive(Debug)]
struct Tap<T> {
    inner: Arc<Mutex<T>>,
    state: Arc<Mutex<TapState>>,
}

impl<T> Clone for Tap<T> {
    fn clone(&self) -> Self {
        Tap {
            inner: self.inner.clone(),
            state: self.state.clone(),
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl<T: AsyncRead + Unpin> AsyncRead for Tap<T> {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut TaskCx<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        let r = Pin::new(&mut *lock(&self.inner)).poll_read(cx, buf);
        if let Poll::Ready(Ok(())) = r {
            let new = &buf.filled()[before..];
            if !new.is_empty() {
                let mut s = lock(&self.state);
                s.capture.extend_from_slice(new);
                s.last_rx = Some(Instant::now());
                if s.rtu_check
                    && !s.crc_flagged
                    && let Some(n) = rtu_response_len(&s.capture)
                    && s.capture.len() >= n
                    && !has_valid_rtu_frame(&s.capture[..n])
                {
                    s.crc_flagged = true;
                    return Poll::Ready(Err(io::Error::new(
                        io::ErrorKind::InvalidData,
                        "RTU frame with a bad CRC",
                    )));
                }
            }
        }
        r
    }
}

impl<T: AsyncWrite + Unpin> AsyncWrite for Tap<T> {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut TaskCx<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut *lock(&self.inner)).poll_write(cx, buf)
    }
    fn poll_flush(self: Pin<&mut Self>, cx: &mut TaskCx<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut *lock(&self.inner)).poll_flush(cx)
    }
    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut TaskCx<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut *lock(&self.inner)).poll_shutdown(cx)
    }
}

impl<T: AsyncRead + Unpin> Tap<T> {
    /// Reads and discards whatever is already buffered; returns the byte count. Bytes read
    /// are line activity: `last_rx` is stamped (now: they arrived at the latest now), so the
    /// next frame keeps the inter-frame silence after them.
    async fn drain(&self) -> io::Result<usize> {
        let r = self.drain_buffered().await;
        if let Ok(n) = r
            && n > 0
        {
            lock(&self.state).last_rx = Some(Instant::now());
        }
        r
    }

    /// Reads and discards what arrives until the line has been quiet for `quiet` since the
    /// later of `since` and its last byte (every byte restarts the wait), or until
    /// `deadline`; stamps `last_rx` at every byte. Returns the byte count.
    async fn discard_until_quiet(
        &self,
        quiet: Duration,
        since: Instant,
        deadline: Instant,
    ) -> io::Result<usize> {
        let mut total = 0;
        let mut b = [0u8; 256];
        loop {
            let last = lock(&self.state).last_rx.map_or(since, |l| l.max(since));
            let until = (last + quiet).min(deadline);
            if Instant::now() >= until {
                return Ok(total);
            }
            let read = std::future::poll_fn(|cx| {
                let mut rb = ReadBuf::new(&mut b);
                match Pin::new(&mut *lock(&self.inner)).poll_read(cx, &mut rb) {
                    Poll::Ready(Ok(())) => Poll::Ready(Ok(rb.filled().len())),
                    Poll::Ready(Err(e)) => Poll::Ready(Err(e)),
                    Poll::Pending => Poll::Pending,
                }
            });
            match tokio::time::timeout_at(until, read).await {
                // Quiet until the wait's end (checked again above).
                Err(_) => {}
                Ok(Ok(0)) => tokio::time::sleep_until(until).await,
                Ok(Ok(n)) => {
                    total += n;
                    lock(&self.state).last_rx = Some(Instant::now());
                }
                Ok(Err(e)) if e.kind() == io::ErrorKind::WouldBlock => {
                    tokio::time::sleep(Duration::from_millis(1).min(until - Instant::now())).await;
                }
                Ok(Err(e)) => return Err(e),
            }
        }
    }

    /// Reads and discards whatever is already buffered, without stamping it.
    async fn drain_buffered(&self) -> io::Result<usize> {
        std::future::poll_fn(|cx| {
            let mut total = 0;
            let mut b = [0u8; 256];
            loop {
                let mut rb = ReadBuf::new(&mut b);
                match Pin::new(&mut *lock(&self.inner)).poll_read(cx, &mut rb) {
                    Poll::Ready(Ok(())) if rb.filled().is_empty() => return Poll::Ready(Ok(total)),
                    Poll::Ready(Ok(())) => total += rb.filled().len(),
                    Poll::Ready(Err(e)) if e.kind() == io::ErrorKind::WouldBlock => {
                        return Poll::Ready(Ok(total));
                    }
                    Poll::Ready(Err(e)) => return Poll::Ready(Err(e)),
                    Poll::Pending => return Poll::Ready(Ok(total)),
                }
            }
        })
        .await
    }
}

enum Conn {
    Rtu(Tap<SerialStream>),
    Tcp,
}

/// The Modbus client of one line.
pub struct LineClient {
    cfg: LineConfig,
    stats: BusStats,
    conn: Option<Conn>,
    ctx: Option<Context>,
    state: Arc<Mutex<TapState>>,
    /// Whether the serial port can be reopened by path (false for a handed-in stream).
    reopen_rtu: bool,
    next_send_at: Instant,
    /// A failed attempt needs a resync before the next one (`Some(true)`: after a timeout,
    /// with the full late-answer guard; `Some(false)`: an answer came but was bad).
    resync: Option<bool>,
}

impl std::fmt::Debug for LineClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LineClient")
            .field("line", &self.cfg.name)
            .finish_non_exhaustive()
    }
}

/// Opens a serial port with a line's settings.
pub fn open_serial(cfg: &LineConfig) -> Result<SerialStream, BusError> {
    let Transport::Rtu {
        path,
        baud,
        parity,
        stop_bits,
        ..
    } = &cfg.transport
    else {
        return Err(BusError::Task {
            line: cfg.name.clone(),
            message: "not an RTU line".into(),
        });
    };
    let b = tokio_serial::new(path, *baud)
        .data_bits(tokio_serial::DataBits::Eight)
        .parity(match parity {
            Parity::None => tokio_serial::Parity::None,
            Parity::Even => tokio_serial::Parity::Even,
            Parity::Odd => tokio_serial::Parity::Odd,
        })
        .stop_bits(if *stop_bits == 2 {
            tokio_serial::StopBits::Two
        } else {
            tokio_serial::StopBits::One
        })
        .flow_control(tokio_serial::FlowControl::None);
    b.open_native_async().map_err(|source| BusError::Serial {
        line: cfg.name.clone(),
        path: path.clone(),
        source,
    })
}

impl LineClient {
    /// A client for a line; the transport is opened on first use (and reopened after losses).
    pub fn new(cfg: &LineConfig, stats: BusStats) -> Self {
        LineClient {
            cfg: cfg.clone(),
            stats,
            conn: None,
            ctx: None,
            state: Arc::new(Mutex::new(TapState {
                rtu_check: matches!(cfg.transport, Transport::Rtu { .. }),
                ..TapState::default()
            })),
            reopen_rtu: true,
            next_send_at: Instant::now(),
            resync: None,
        }
    }

    /// A client on an already open serial stream (e.g. one end of a pseudo-terminal pair).
    pub fn with_serial(cfg: &LineConfig, serial: SerialStream, stats: BusStats) -> Self {
        let mut c = LineClient::new(cfg, stats);
        let tap = Tap {
            inner: Arc::new(Mutex::new(serial)),
            state: c.state.clone(),
        };
        c.ctx = Some(tokio_modbus::client::rtu::attach(tap.clone()));
        c.conn = Some(Conn::Rtu(tap));
        c.reopen_rtu = false;
        c
    }

    /// The line's name.
    pub fn name(&self) -> &str {
        &self.cfg.name
    }

    /// Retries of a transaction after its first attempt (`retries` of the line).
    pub fn retries(&self) -> u32 {
        self.cfg.retries
    }

    fn is_rtu(&self) -> bool {
        matches!(self.cfg.transport, Transport::Rtu { .. })
    }

    fn silence(&self) -> Duration {
        Duration::from_micros(self.cfg.transport.silence_us())
    }

    fn guard(&self) -> Duration {
        Duration::from_millis(if self.cfg.late_guard_ms > 0 {
            self.cfg.late_guard_ms
        } else {
            self.cfg.timeout_ms
        })
    }

    async fn connect(&mut self) -> Result<(), TransactionError> {
        if self.ctx.is_some() {
            return Ok(());
        }
        match &self.cfg.transport {
            Transport::Rtu { .. } => {
                if let Some(Conn::Rtu(tap)) = &self.conn {
                    // Same port, fresh client context (no stale codec buffers).
                    self.ctx = Some(tokio_modbus::client::rtu::attach(tap.clone()));
                    return Ok(());
                }
                if !self.reopen_rtu {
                    return Err(TransactionError::Transport("serial stream closed".into()));
                }
                let s = open_serial(&self.cfg)
                    .map_err(|e| TransactionError::Transport(e.to_string()))?;
                let tap = Tap {
                    inner: Arc::new(Mutex::new(s)),
                    state: self.state.clone(),
                };
                self.ctx = Some(tokio_modbus::client::rtu::attach(tap.clone()));
                self.conn = Some(Conn::Rtu(tap));
                self.stats.line(&self.cfg.name, LineStats::opened);
                Ok(())
            }
            Transport::Tcp { address } => {
                let to = Duration::from_millis(self.cfg.timeout_ms.max(100));
                let s = match tokio::time::timeout(to, TcpStream::connect(address.as_str())).await {
                    Ok(Ok(s)) => s,
                    Ok(Err(e)) => {
                        return Err(TransactionError::Transport(format!(
                            "connect {address}: {e}"
                        )));
                    }
                    Err(_) => {
                        return Err(TransactionError::Transport(format!(
                            "connect {address}: timeout"
                        )));
                    }
                };
                let _ = s.set_nodelay(true);
                let tap = Tap {
                    inner: Arc::new(Mutex::new(s)),
                    state: self.state.clone(),
                };
                self.ctx = Some(tokio_modbus::client::tcp::attach(tap));
                self.conn = Some(Conn::Tcp);
                self.stats.line(&self.cfg.name, LineStats::opened);
                Ok(())
            }
        }
    }

    /// After a failed attempt: RTU waits until the line has been quiet for the guard time
    /// (bounded), discards what arrived and attaches a fresh context; TCP drops the
    /// connection so a late answer can never be read.
    async fn resync_line(&mut self, after_timeout: bool) {
        self.resync = None;
        if !self.is_rtu() {
            self.ctx = None;
            self.conn = None;
            return;
        }
        // After a bad answer only the inter-frame silence; after a timeout the full guard.
        let guard = if after_timeout {
            self.guard()
        } else {
            self.silence().max(Duration::from_millis(2))
        };
        // The line is read (and each byte stamped) while the guard runs, and every byte
        // restarts it: a late answer still arriving keeps the line taken. (The guard used
        // to be a sleep that only a byte read by someone else could extend, and nothing
        // read the line meanwhile: the next request went out over the late answer.)
        let start = Instant::now();
        let deadline = start + guard * 10;
        if let Some(Conn::Rtu(tap)) = &self.conn {
            let mut discarded = 0;
            let mut r = tap.discard_until_quiet(guard, start, deadline).await;
            if let Ok(n) = r {
                discarded += n;
                r = tap.drain().await;
            }
            match r {
                Ok(n) => discarded += n,
                Err(_) => self.conn = None,
            }
            if discarded > 0 {
                self.stats.line(&self.cfg.name, |l| {
                    l.stale_bytes_discarded += discarded as u64
                });
            }
            if let Some(l) = lock(&self.state).last_rx {
                self.next_send_at = self.next_send_at.max(l + self.silence());
            }
        }
        self.ctx = None;
    }

    /// Runs one operation with the line's timeout and retries; statistics go to `device`.
    /// A read answered with an exception is retried too (a gateway whose device did not
    /// answer, a busy device: the next attempt may get the data), with a budget of its own
    /// of `retries`, so that sporadic exceptions do not use up the retries of sporadic
    /// transport errors; a write answered with one is not retried (the device refused it;
    /// the bus master paces its retries).
    pub async fn transact(
        &mut self,
        device: &str,
        unit: u8,
        op: &Op,
    ) -> Result<Reply, TransactionError> {
        let mut transport_left = self.cfg.retries;
        let mut exceptions_left = if op.is_read() { self.cfg.retries } else { 0 };
        let mut first = true;
        loop {
            if !first {
                self.stats.device(device, |d| d.retries += 1);
            }
            first = false;
            match self.attempt(device, unit, op).await {
                Ok(r) => return Ok(r),
                Err(e @ TransactionError::Exception(_)) => {
                    if exceptions_left == 0 {
                        return Err(e);
                    }
                    exceptions_left -= 1;
                }
                Err(e) => {
                    if transport_left == 0 {
                        return Err(e);
                    }
                    transport_left -= 1;
                }
            }
        }
    }

    /// One attempt, no retry.
    pub async fn attempt(
        &mut self,
        device: &str,
        unit: u8,
        op: &Op,
    ) -> Result<Reply, TransactionError> {
        if let Some(after_timeout) = self.resync {
            self.resync_line(after_timeout).await;
        }
        if let Err(e) = self.connect().await {
            self.stats.device(device, |d| {
                d.requests += 1;
                d.transport_errors += 1;
            });
            self.conn = if self.is_rtu() && !self.reopen_rtu {
                self.conn.take()
            } else {
                None
            };
            return Err(e);
        }
        // Discard anything that arrived unasked since the last answer; bytes discarded are
        // line activity, so the request waits the inter-frame silence after them too (at
        // most the line's timeout: a line that never falls quiet is talked over).
        let quiet_by = Instant::now() + Duration::from_millis(self.cfg.timeout_ms);
        loop {
            wait_until(self.next_send_at).await;
            let Some(Conn::Rtu(tap)) = &self.conn else {
                break;
            };
            match tap.drain().await {
                Ok(n) if n > 0 => {
                    self.stats
                        .line(&self.cfg.name, |l| l.stale_bytes_discarded += n as u64);
                    self.next_send_at = Instant::now() + self.silence();
                    if self.next_send_at > quiet_by {
                        wait_until(self.next_send_at).await;
                        break;
                    }
                }
                _ => break,
            }
        }
        {
            let mut s = lock(&self.state);
            s.capture.clear();
            s.crc_flagged = false;
        }
        let ctx = self.ctx.as_mut().expect("connected above");
        ctx.set_slave(Slave(unit));
        let req = match op {
            Op::ReadCoils(a, n) => Request::ReadCoils(*a, *n),
            Op::ReadDiscreteInputs(a, n) => Request::ReadDiscreteInputs(*a, *n),
            Op::ReadHolding(a, n) => Request::ReadHoldingRegisters(*a, *n),
            Op::ReadInput(a, n) => Request::ReadInputRegisters(*a, *n),
            Op::WriteRegister(a, v) => Request::WriteSingleRegister(*a, *v),
            Op::WriteRegisters(a, v) => Request::WriteMultipleRegisters(*a, Cow::Borrowed(v)),
            Op::WriteCoils(a, v) => Request::WriteMultipleCoils(*a, Cow::Borrowed(v)),
        };
        let timeout = Duration::from_millis(self.cfg.timeout_ms);
        let t0 = Instant::now();
        let r = tokio::time::timeout(timeout, ctx.call(req)).await;
        let elapsed = t0.elapsed();
        let captured = {
            let s = lock(&self.state);
            (
                s.capture.len(),
                self.is_rtu() && !s.capture.is_empty() && !has_valid_rtu_frame(&s.capture),
                s.last_rx,
            )
        };
        let outcome = match r {
            Err(_) if captured.1 => Err(TransactionError::CrcFraming(captured.0)),
            Err(_) => Err(TransactionError::Timeout(self.cfg.timeout_ms)),
            Ok(Ok(Ok(resp))) => check(op, resp),
            Ok(Ok(Err(exc))) => Err(TransactionError::Exception(u8::from(exc))),
            Ok(Err(tokio_modbus::Error::Protocol(p))) => {
                Err(TransactionError::Mismatch(p.to_string()))
            }
            Ok(Err(tokio_modbus::Error::Transport(e))) => {
                if e.kind() == io::ErrorKind::InvalidData {
                    if captured.1 || !self.is_rtu() {
                        Err(TransactionError::CrcFraming(captured.0))
                    } else {
                        Err(TransactionError::Mismatch(e.to_string()))
                    }
                } else {
                    Err(TransactionError::Transport(e.to_string()))
                }
            }
        };
        let now = Instant::now();
        let last_activity = captured.2.map_or(now, |l| l.max(now));
        self.next_send_at = last_activity + self.silence();
        self.stats.device(device, |d| {
            d.requests += 1;
            match &outcome {
                Ok(_) => {
                    d.ok += 1;
                    let _ = d.latency_us.record((elapsed.as_micros() as u64).max(1));
                }
                Err(TransactionError::Timeout(_)) => d.timeouts += 1,
                Err(TransactionError::CrcFraming(_)) => d.crc_errors += 1,
                Err(TransactionError::Exception(_)) => d.exceptions += 1,
                Err(TransactionError::Mismatch(_)) => d.mismatches += 1,
                Err(TransactionError::Transport(_)) => d.transport_errors += 1,
            }
        });
        match &outcome {
            Ok(_) | Err(TransactionError::Exception(_)) => {}
            Err(TransactionError::Transport(_)) => {
                self.ctx = None;
                if self.reopen_rtu || !self.is_rtu() {
                    self.conn = None;
                }
            }
            Err(TransactionError::Timeout(_)) => self.resync = Some(true),
            Err(_) => self.resync = Some(false),
        }
        outcome
    }
}

/// Waits until `t`. Tokio's timer has a 1 ms granularity, which would stretch the 1.75 ms
/// inter-frame silence to up to 3 ms; short waits sleep on the blocking pool instead, which
/// honours the requested duration (to the kernel's timer slack) without blocking a worker.
async fn wait_until(t: Instant) {
    let now = Instant::now();
    if t <= now {
        return;
    }
    let d = t - now;
    if d < Duration::from_millis(4)
        && tokio::task::spawn_blocking(move || std::thread::sleep(d))
            .await
            .is_ok()
    {
        return;
    }
    tokio::time::sleep_until(t).await;
}

/// Checks an answer against its request.
fn check(op: &Op, resp: Response) -> Result<Reply, TransactionError> {
    let mismatch = |what: String| Err(TransactionError::Mismatch(what));
    match (op, resp) {
        (Op::ReadCoils(_, n), Response::ReadCoils(mut b))
        | (Op::ReadDiscreteInputs(_, n), Response::ReadDiscreteInputs(mut b)) => {
            // Bits come padded to whole bytes.
            if b.len() < usize::from(*n) || b.len() >= usize::from(*n) + 8 {
                return mismatch(format!("{} bits for a request of {n}", b.len()));
            }
            b.truncate(usize::from(*n));
            Ok(Reply::Bits(b))
        }
        (Op::ReadHolding(_, n), Response::ReadHoldingRegisters(w))
        | (Op::ReadInput(_, n), Response::ReadInputRegisters(w)) => {
            if w.len() != usize::from(*n) {
                return mismatch(format!("{} registers for a request of {n}", w.len()));
            }
            Ok(Reply::Words(w))
        }
        (Op::WriteRegister(a, v), Response::WriteSingleRegister(ra, rv)) => {
            if (ra, rv) != (*a, *v) {
                return mismatch(format!("echo {ra}={rv} for a write of {a}={v}"));
            }
            Ok(Reply::Done)
        }
        (Op::WriteRegisters(a, v), Response::WriteMultipleRegisters(ra, rn)) => {
            if (ra, usize::from(rn)) != (*a, v.len()) {
                return mismatch(format!("echo {ra}+{rn} for a write of {a}+{}", v.len()));
            }
            Ok(Reply::Done)
        }
        (Op::WriteCoils(a, v), Response::WriteMultipleCoils(ra, rn)) => {
            if (ra, usize::from(rn)) != (*a, v.len()) {
                return mismatch(format!("echo {ra}+{rn} for a write of {a}+{}", v.len()));
            }
            Ok(Reply::Done)
        }
        (op, r) => mismatch(format!("answer {r:?} to {op:?}")),
    }
}
