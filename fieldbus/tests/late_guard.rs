//! The RTU late-answer guard and the inter-frame silence against bytes the master did not
//! ask for, on a pseudo-terminal with a hand-driven device: a late answer trickling in
//! while the guard runs keeps the line taken until it has been quiet for the guard, and
//! stray bytes discarded before a request count as line activity.

use fieldbus::client::{LineClient, Op, Reply};
use fieldbus::frame::push_crc;
use fieldbus::{BusStats, LineConfig, Parity, TransactionError, Transport};
use std::time::Duration;
use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
use tokio::sync::mpsc;
use tokio::time::Instant;

fn line(path: &str, baud: u32, timeout_ms: u64, silence_us: u64) -> LineConfig {
    LineConfig {
        name: "rs485".into(),
        transport: Transport::Rtu {
            path: path.into(),
            baud,
            parity: Parity::None,
            stop_bits: 1,
            data_bits: 8,
            inter_frame_silence_us: silence_us,
        },
        timeout_ms,
        retries: 0,
        late_guard_ms: 0,
        other_transport_keys: Vec::new(),
    }
}

/// The answer of unit 1 to a read of 5 holding registers, all `v`.
fn answer(v: u8) -> Vec<u8> {
    let mut a = vec![1u8, 3, 10];
    for _ in 0..5 {
        a.extend_from_slice(&[0, v]);
    }
    push_crc(&mut a);
    a
}

/// A pseudo-terminal pair: the master's client on one end (open from the start, so the
/// device never waits out a hang-up), and on the other a reader task that reports when each
/// chunk of the master's requests arrived, and the writing half.
fn device(
    cfg: impl FnOnce(&str) -> LineConfig,
    stats: &BusStats,
) -> (
    LineClient,
    mpsc::UnboundedReceiver<(Instant, usize)>,
    tokio::io::WriteHalf<tokio_serial::SerialStream>,
) {
    let (ours, theirs) = tokio_serial::SerialStream::pair().expect("pty pair");
    let path = tokio_serial::SerialPort::name(&theirs).unwrap_or_default();
    let client = LineClient::with_serial(&cfg(&path), theirs, stats.clone());
    let (mut rd, wr) = tokio::io::split(ours);
    let (tx, rx) = mpsc::unbounded_channel();
    tokio::spawn(async move {
        let mut b = [0u8; 256];
        loop {
            match rd.read(&mut b).await {
                Ok(0) | Err(_) => tokio::time::sleep(Duration::from_millis(1)).await,
                Ok(n) => {
                    if tx.send((Instant::now(), n)).is_err() {
                        return;
                    }
                }
            }
        }
    });
    (client, rx, wr)
}

/// The review's case: 9600 baud, timeout 50 ms (the guard too), the answer to the first
/// request trickling in from 90 ms, a byte every ~1-2 ms. The old guard slept 50 ms from the
/// time-out without reading the line (only a read through the client context stamped
/// bytes, and none ran), drained what was buffered and sent: the second request left
/// while the late answer was still arriving (review: at 103.2 ms, its last byte at
/// 130.6 ms). Now every byte restarts the guard: the second request leaves a full guard
/// after the late answer's last byte, and its own answer is taken.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_late_answer_arriving_during_the_guard_keeps_the_line_taken() {
    let stats = BusStats::new();
    let (mut c, mut rx, mut wr) = device(|p| line(p, 9600, 50, 0), &stats);
    let guard = Duration::from_millis(50);
    let op = Op::ReadHolding(0x30, 5);
    let dev = tokio::spawn(async move {
        let (t_req1, _) = rx.recv().await.unwrap();
        // 90 ms: the review's 95 ms less a margin for the scheduler (a late answer that
        // begins after the time-out and the guard cannot be told from a fresh one).
        tokio::time::sleep_until(t_req1 + Duration::from_millis(90)).await;
        let late = answer(1);
        let mut t_last = Instant::now();
        for (i, b) in late.iter().enumerate() {
            if i > 0 {
                tokio::time::sleep(Duration::from_micros(1040)).await;
            }
            wr.write_all(&[*b]).await.unwrap();
            wr.flush().await.unwrap();
            t_last = Instant::now();
        }
        // Whatever is left of the first request, then the second one.
        let (t_req2, _) = loop {
            let (t, n) = rx.recv().await.unwrap();
            if t > t_req1 + Duration::from_millis(1) {
                break (t, n);
            }
            let _ = n;
        };
        wr.write_all(&answer(9)).await.unwrap();
        wr.flush().await.unwrap();
        (t_req1, t_last, t_req2, late.len())
    });
    let r1 = c.attempt("servo", 1, &op).await;
    assert!(matches!(r1, Err(TransactionError::Timeout(50))), "{r1:?}");
    let r2 = c.attempt("servo", 1, &op).await;
    let (t_req1, t_last, t_req2, n) = dev.await.unwrap();
    let ms = |t: Instant| (t - t_req1).as_secs_f64() * 1e3;
    eprintln!(
        "late answer's last byte at {:.1} ms, second request at {:.1} ms",
        ms(t_last),
        ms(t_req2)
    );
    assert!(
        t_req2 >= t_last + guard,
        "the second request left at {:.1} ms, the late answer's last byte arrived at {:.1} ms: \
         not a guard ({guard:?}) of quiet after it",
        ms(t_req2),
        ms(t_last)
    );
    assert_eq!(r2, Ok(Reply::Words(vec![9; 5])));
    assert_eq!(
        stats.line_snapshot("rs485").stale_bytes_discarded,
        n as u64,
        "the late answer was not discarded whole"
    );
}

/// Stray bytes on the line between two transactions (a device answering twice, noise):
/// the master discards them before its next request, and they are line activity, so the
/// request keeps the inter-frame silence (20 ms here) after them. The old code drained
/// them and sent at once, the silence counted from the last answer only: the request
/// followed the stray bytes by ~15 ms.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stray_bytes_discarded_before_a_request_count_as_line_activity() {
    let silence = Duration::from_millis(20);
    let stats = BusStats::new();
    let (mut c, mut rx, mut wr) = device(
        |p| line(p, 115_200, 100, silence.as_micros() as u64),
        &stats,
    );
    let op = Op::ReadHolding(0x30, 5);
    let dev = tokio::spawn(async move {
        let _ = rx.recv().await.unwrap();
        wr.write_all(&answer(1)).await.unwrap();
        wr.flush().await.unwrap();
        // 5 ms after the answer, while the master waits out its silence: stray bytes.
        tokio::time::sleep(Duration::from_millis(5)).await;
        wr.write_all(&[0x55, 0xAA, 0x55]).await.unwrap();
        wr.flush().await.unwrap();
        let t_stray = Instant::now();
        let (t_req2, _) = rx.recv().await.unwrap();
        wr.write_all(&answer(2)).await.unwrap();
        wr.flush().await.unwrap();
        (t_stray, t_req2)
    });
    assert_eq!(
        c.attempt("servo", 1, &op).await,
        Ok(Reply::Words(vec![1; 5]))
    );
    let r2 = c.attempt("servo", 1, &op).await;
    let (t_stray, t_req2) = dev.await.unwrap();
    let gap = t_req2.saturating_duration_since(t_stray);
    assert!(
        t_req2 >= t_stray + silence,
        "the request followed the stray bytes by {gap:?}, less than the silence {silence:?}"
    );
    assert_eq!(r2, Ok(Reply::Words(vec![2; 5])));
    assert_eq!(stats.line_snapshot("rs485").stale_bytes_discarded, 3);
}
