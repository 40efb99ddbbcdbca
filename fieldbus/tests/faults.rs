//! Faults on the wire: a reader unplugged and plugged back (link alarm, back-off, recovery, no
//! read from a stale frame), CRC errors and exceptions counted and survived, and late answers
//! never taken for the next request's (RTU guard, TCP reconnect).

mod common;

use common::*;
use fieldbus::client::{LineClient, Op, Reply};
use fieldbus::sim::SimDevice;
use fieldbus::{BusStats, FaultSpec, TransactionError};
use plc::image::DigitalOutput as DO;
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reader_unplugged_and_back() {
    let rig = rig_rtu(|_| {}).await;
    rig.outputs.send_modify(|o| o.set(DO::ServoEnable, true));
    wait_for(&rig, "all links up", T, |i| {
        i.servo.servo_on && rig.stats.device_snapshot("reader").ok > 0
    })
    .await;

    rig.sim.set_offline(SimDevice::Reader, true);
    let before = rig.stats.device_snapshot("reader").requests;
    let t0 = tokio::time::Instant::now();
    wait_for(&rig, "reader link lost", T, |i| !i.links.reader).await;
    // The other devices on the line keep working while the reader is gone.
    rig.outputs.send_modify(|o| o.servo = move_to(1, 500));
    wait_for(&rig, "move while the reader is lost", T, |i| {
        i.servo.acked_seq == 1 && i.servo.position_pulses == 500
    })
    .await;
    let img = rig.inputs.borrow().clone();
    assert!(img.links.servo && img.links.dio);
    // A tag read while the reader is unreachable is stale by the time it comes back.
    rig.plant.lock().unwrap().present_tag([7, 8, 9, 7 ^ 0x55]);
    tokio::time::sleep(Duration::from_millis(1000).saturating_sub(t0.elapsed())).await;
    let during = rig.stats.device_snapshot("reader").requests - before;
    // Without back-off: 1 s / 50 ms polls × 3 attempts = 60 requests. With 50..200 ms
    // back-off and one attempt per probe, about 2×3 + 6.
    assert!(during <= 20, "{during} requests to a lost reader in 1 s");

    rig.sim.set_offline(SimDevice::Reader, false);
    wait_for(&rig, "reader link back", T, |i| i.links.reader).await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(
        rig.inputs.borrow().tag.seq,
        0,
        "the frame from before the loss was taken as a new read"
    );
    rig.plant.lock().unwrap().present_tag([1, 2, 3, 1 ^ 0x55]);
    let img = wait_for(&rig, "fresh tag", T, |i| i.tag.seq == 1).await;
    assert_eq!(img.tag.words, [1, 2, 3, 1 ^ 0x55]);
    let s = rig.stats.device_snapshot("reader");
    assert!(s.link_losses == 1 && s.timeouts > 0, "{}", s.summary());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn crc_errors_and_exceptions_counted_and_survived() {
    let faulty = FaultSpec {
        corrupt_crc_share: 0.25,
        exception_share: 0.15,
        exception_code: 4,
        ..FaultSpec::default()
    };
    let rig = rig_rtu(|c| {
        c.faults.reader = faulty.clone();
        c.faults.servo = FaultSpec {
            corrupt_crc_share: 0.2,
            ..FaultSpec::default()
        };
        c.faults.dio = faulty.clone();
        c.faults.seed = 7;
        c.reader.poll_period_ms = 10;
    })
    .await;
    rig.outputs.send_modify(|o| o.set(DO::ServoEnable, true));
    // The first frame after start is the reader's baseline, not a read.
    wait_for(&rig, "first reader poll", T, |_| {
        rig.stats.device_snapshot("reader").ok > 0
    })
    .await;
    for k in 1..=5u32 {
        rig.outputs
            .send_modify(|o| o.servo = move_to(k, 100 * k as i32));
        wait_for(&rig, "move acked", T, |i| {
            i.servo.acked_seq == k && i.servo.position_pulses == 100 * k as i32
        })
        .await;
        rig.plant
            .lock()
            .unwrap()
            .present_tag([k as u16, 0, 0, k as u16 ^ 0x55]);
        wait_for(&rig, "tag", T, |i| i.tag.seq == k && i.tag.check_ok).await;
    }
    // Enough traffic that "no fault was ever drawn" is negligible (0.85^60 < 1e-4).
    wait_for(&rig, "traffic", T, |_| {
        ["reader", "servo", "dio"]
            .iter()
            .all(|d| rig.stats.device_snapshot(d).requests >= 60)
    })
    .await;
    let img = rig.inputs.borrow().clone();
    assert!(
        img.links.reader && img.links.servo && img.links.dio,
        "links: {:?}\n{}",
        img.links,
        rig.stats.report()
    );
    assert_eq!(
        rig.plant.lock().unwrap().commands.len(),
        5,
        "a command was executed twice or lost"
    );
    rig.shutdown.cancel();
    tokio::time::sleep(Duration::from_millis(50)).await;
    let sim = rig.sim.counters();
    let (r, s, d) = (
        rig.stats.device_snapshot("reader"),
        rig.stats.device_snapshot("servo"),
        rig.stats.device_snapshot("dio"),
    );
    let crc = r.crc_errors + s.crc_errors + d.crc_errors;
    let exc = r.exceptions + s.exceptions + d.exceptions;
    // Every corrupted answer is seen as exactly one CRC error (one may be in flight at stop).
    assert!(
        crc > 0 && crc <= sim.corrupted && crc + 1 >= sim.corrupted,
        "crc {crc} vs sim {sim:?}\n{}",
        rig.stats.report()
    );
    // Exceptions: all injected ones except those whose frame was also corrupted.
    assert!(
        exc > 0 && exc <= sim.exceptions_injected,
        "exceptions {exc} vs sim {sim:?}"
    );
    assert!(r.exceptions > 0 && d.exceptions > 0 && s.crc_errors > 0);
    assert_eq!(r.mismatches + s.mismatches + d.mismatches, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dropped_answers_over_tcp_are_retried() {
    let rig = rig_tcp(|c| {
        c.faults.servo = FaultSpec {
            drop_share: 0.2,
            ..FaultSpec::default()
        };
        c.faults.reader = FaultSpec {
            exception_share: 0.2,
            exception_code: 6,
            ..FaultSpec::default()
        };
        c.lines[0].timeout_ms = 50;
        c.reader.poll_period_ms = 10;
    })
    .await;
    rig.outputs.send_modify(|o| o.set(DO::ServoEnable, true));
    for k in 1..=8u32 {
        rig.outputs
            .send_modify(|o| o.servo = move_to(k, 10 * k as i32));
        wait_for(&rig, "move acked", T, |i| {
            i.servo.acked_seq == k && i.servo.position_pulses == 10 * k as i32
        })
        .await;
    }
    // Enough traffic that "no fault was ever drawn" is negligible (0.8^60 < 1e-5).
    wait_for(&rig, "traffic", T, |_| {
        rig.stats.device_snapshot("reader").requests >= 60
            && rig.stats.device_snapshot("servo").requests >= 60
    })
    .await;
    let s = rig.stats.device_snapshot("servo");
    assert!(s.timeouts > 0 && s.retries > 0, "{}", s.summary());
    assert!(rig.stats.device_snapshot("reader").exceptions > 0);
    assert_eq!(rig.plant.lock().unwrap().commands.len(), 8);
}

/// Reads the reader's block with `client`; the sim answers the first read 200 ms late
/// (timeout 100 ms) while the tag is T1, then the tag becomes T2 and the next read's answer
/// must be T2's. Returns the second read's words.
async fn late_answer_scenario(
    client: &mut LineClient,
    rig_plant: &std::sync::Mutex<fieldbus::bench_plant::BenchPlant>,
    sim: &fieldbus::sim::Simulator,
) -> Vec<u16> {
    let t1 = [0x1111, 0x1111, 0x1111, 0x1111 ^ 0x55];
    let t2 = [0x2222, 0x2222, 0x2222, 0x2222 ^ 0x55];
    rig_plant.lock().unwrap().present_tag(t1);
    let op = Op::ReadHolding(2, 5);
    match client.transact("reader", 14, &op).await {
        Ok(Reply::Words(w)) => assert_eq!(&w[..4], &t1),
        other => panic!("sanity read: {other:?}"),
    }
    sim.set_faults(
        SimDevice::Reader,
        FaultSpec {
            delay_share: 1.0,
            // Past the 100 ms time-out, and well inside the next request's window (about
            // 101-201 ms after this one with a 1 ms guard): at 200 ms the control case raced
            // that window's end and failed about one run in twenty.
            delay_ms: 150,
            ..FaultSpec::default()
        },
    );
    let r = client.transact("reader", 14, &op).await;
    assert!(matches!(r, Err(TransactionError::Timeout(100))), "{r:?}");
    sim.set_faults(SimDevice::Reader, FaultSpec::default());
    rig_plant.lock().unwrap().present_tag(t2);
    match client.transact("reader", 14, &op).await {
        Ok(Reply::Words(w)) => w[..4].to_vec(),
        other => panic!("read after the late answer: {other:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn late_answer_not_misattributed_rtu() {
    let sd = tokio_util::sync::CancellationToken::new();
    let t2 = vec![0x2222, 0x2222, 0x2222, 0x2222 ^ 0x55];
    for (guard_ms, expect_fresh) in [(300, true), (1, false)] {
        let cfg = test_config(rtu_line("x"));
        let (plant, sim, path) = sim_rtu(&cfg, &sd);
        let mut line = rtu_line(&path);
        line.retries = 0;
        line.late_guard_ms = guard_ms;
        let stats = BusStats::new();
        let mut client = LineClient::new(&line, stats.clone());
        let got = late_answer_scenario(&mut client, &plant, &sim).await;
        // The port was opened once: after the time-out a fresh context is attached to it,
        // which is no reconnect (each one was counted as one before), and neither is the
        // first opening (counted as one before session 52).
        let l = stats.line_snapshot("rs485");
        assert_eq!((l.connects, l.reconnects), (1, 0));
        if expect_fresh {
            assert_eq!(got, t2, "the late answer was taken for the next request's");
            assert!(
                stats.line_snapshot("rs485").stale_bytes_discarded > 0,
                "the late answer was not seen and discarded"
            );
        } else {
            // Control: a guard shorter than the device's lateness cannot protect a repeated
            // identical request, which shows the scenario does produce a late answer.
            assert_ne!(
                got, t2,
                "control: with a 1 ms guard the late answer should have been taken"
            );
        }
    }
    sd.cancel();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn late_answer_not_misattributed_tcp() {
    let sd = tokio_util::sync::CancellationToken::new();
    let cfg = test_config(tcp_line("x:1"));
    let (plant, sim, addr) = sim_tcp(&cfg, &sd).await;
    let mut line = tcp_line(&addr);
    line.retries = 0;
    let stats = BusStats::new();
    let mut client = LineClient::new(&line, stats.clone());
    let got = late_answer_scenario(&mut client, &plant, &sim).await;
    assert_eq!(got, vec![0x2222, 0x2222, 0x2222, 0x2222 ^ 0x55]);
    // The timed-out connection was replaced: connected again at least once after the first.
    let l = stats.line_snapshot("rs485");
    assert!(
        l.reconnects >= 1 && l.connects == l.reconnects + 1,
        "{}",
        stats.report()
    );
    sd.cancel();
}

/// A clean TCP run connects once and reconnects never. Before session 52 the bus statistics
/// printed `reconnects 1` for it: the first connection counted as a reconnect.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_clean_tcp_run_connects_once_and_reconnects_never() {
    let sd = tokio_util::sync::CancellationToken::new();
    let cfg = test_config(tcp_line("x:1"));
    let (_plant, _sim, addr) = sim_tcp(&cfg, &sd).await;
    let line = tcp_line(&addr);
    let stats = BusStats::new();
    let mut client = LineClient::new(&line, stats.clone());
    for _ in 0..5 {
        let r = client.transact("reader", 14, &Op::ReadHolding(2, 5)).await;
        assert!(matches!(r, Ok(Reply::Words(_))), "{r:?}");
    }
    let l = stats.line_snapshot("rs485");
    assert_eq!((l.connects, l.reconnects), (1, 0), "{}", stats.report());
    assert!(
        stats
            .report()
            .contains("line rs485: stale bytes discarded 0 connects 1 reconnects 0"),
        "{}",
        stats.report()
    );
    sd.cancel();
}
