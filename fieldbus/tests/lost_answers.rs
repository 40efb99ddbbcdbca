//! Writes whose answer was lost (the device may have applied them, the master cannot know):
//! the wanted value goes out again even when it is the last confirmed one. And how long a
//! silent line keeps its links up. From a review of the bus in
//! session 42; the two write tests failed before the fix.

mod common;

use common::*;
use fieldbus::sim::{DeviceBackend as _, SimDevice};
use plc::image::{DigitalInput as DI, DigitalOutput as DO};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

/// Decides per request (unit, PDU) whether the device's answer is dropped after the request
/// was forwarded: the device carries the request out, the master never hears of it.
type DropReply = dyn Fn(u8, &[u8]) -> bool + Send + Sync;

/// A Modbus TCP proxy that forwards every request and drops the answers `drop` selects.
async fn lossy_proxy(upstream: &str, drop: Arc<DropReply>, sd: &CancellationToken) -> String {
    let rule: Arc<PduRule> = Arc::new(move |unit, pdu| {
        if drop(unit, pdu) {
            Verdict::DropReply
        } else {
            Verdict::Forward
        }
    });
    proxy_tcp_pdu(upstream, rule, sd).await.addr
}

/// The program enables the drive; the drive takes the enable write but its answer is lost
/// (every attempt), so the master keeps retrying it. The program then disables the drive
/// (e.g. an e-stop, a fault): the drive must be disabled. The master still holds the last
/// *confirmed* enable (false) and takes the wanted `false` for already written: it never
/// writes it, and the drive stays enabled for good.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_disable_after_an_enable_whose_answer_was_lost_is_written() {
    let sd = CancellationToken::new();
    let mut cfg = test_config(tcp_line("x:1"));
    // The enable goes through the drive's register only (not also wired to a coil).
    cfg.io_map.outputs.remove(&DO::ServoEnable);
    let (plant, sim, addr) = sim_tcp(&cfg, &sd).await;
    let unit = cfg.servo.unit;
    let [ah, al] = cfg.servo.enable_register.to_be_bytes();
    let lossy = Arc::new(AtomicBool::new(false));
    let l2 = lossy.clone();
    let drop: Arc<DropReply> =
        Arc::new(move |u, pdu| l2.load(Ordering::SeqCst) && u == unit && pdu == [6, ah, al, 0, 1]);
    let paddr = lossy_proxy(&addr, drop, &sd).await;
    cfg.lines[0].transport = fieldbus::Transport::Tcp { address: paddr };
    let rig = start_master(cfg, plant, sim, sd);
    // Disabled and confirmed.
    wait_for(&rig, "servo link up, drive disabled", T, |i| {
        i.links.servo && !i.servo.servo_on
    })
    .await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    lossy.store(true, Ordering::SeqCst);
    rig.outputs.send_modify(|o| o.set(DO::ServoEnable, true));
    let p = rig.plant.clone();
    let t0 = Instant::now();
    while !p.lock().unwrap().servo_feedback().servo_on {
        assert!(t0.elapsed() < T, "the enable never reached the drive");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    // Let the first transaction time out (3 attempts of 100 ms) and a retry or two go.
    tokio::time::sleep(Duration::from_millis(600)).await;
    // The program disables the drive.
    rig.outputs.send_modify(|o| o.set(DO::ServoEnable, false));
    let t1 = Instant::now();
    while p.lock().unwrap().servo_feedback().servo_on {
        assert!(
            t1.elapsed() < Duration::from_secs(2),
            "drive still enabled {:?} after the program disabled it (links {:?}, image servo_on {})",
            t1.elapsed(),
            rig.inputs.borrow().links,
            rig.inputs.borrow().servo.servo_on,
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// The same for the coils: a coil write the module carried out but whose answer was lost,
/// then the program sets the coils back to what was last confirmed: the module must follow
/// at once (here the drive's enable is wired through the module only), not at the next
/// coil refresh (3 s here).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn coils_set_back_after_a_write_whose_answer_was_lost_are_written() {
    let sd = CancellationToken::new();
    let mut cfg = test_config(tcp_line("x:1"));
    cfg.servo.enable_from_output = false;
    cfg.dio.coil_refresh_ms = 3000;
    let (plant, sim, addr) = sim_tcp(&cfg, &sd).await;
    let unit = cfg.dio.unit;
    let lossy = Arc::new(AtomicBool::new(false));
    let l2 = lossy.clone();
    // Drop the answers of coil writes (function 15) while lossy.
    let drop: Arc<DropReply> =
        Arc::new(move |u, pdu| l2.load(Ordering::SeqCst) && u == unit && pdu.first() == Some(&15));
    let paddr = lossy_proxy(&addr, drop, &sd).await;
    cfg.lines[0].transport = fieldbus::Transport::Tcp { address: paddr };
    let rig = start_master(cfg, plant, sim.clone(), sd);
    wait_for(&rig, "dio link up", T, |i| i.links.dio).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    lossy.store(true, Ordering::SeqCst);
    rig.outputs.send_modify(|o| o.set(DO::ServoEnable, true));
    let p = rig.plant.clone();
    let t0 = Instant::now();
    while !p.lock().unwrap().output(DO::ServoEnable) {
        assert!(t0.elapsed() < T, "the coil write never reached the module");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    tokio::time::sleep(Duration::from_millis(400)).await;
    // The program clears the enable (the module still takes every write, its answers are
    // still lost: a master that writes the coils again gets them applied).
    rig.outputs.send_modify(|o| o.set(DO::ServoEnable, false));
    let t1 = Instant::now();
    while p.lock().unwrap().output(DO::ServoEnable) {
        assert!(
            t1.elapsed() < Duration::from_secs(1),
            "servo_enable coil still on {:?} after the program cleared it (coils {:?})",
            t1.elapsed(),
            sim.coils(),
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// The whole line goes silent (a cable cut): no device answers. The I/O module's picture
/// (the e-stop among it) is stale from the first unanswered poll; its link must read down
/// within its own loss rule: lost_after_failures (2) failed polls, each of 3 tries of
/// timeout_ms (100). Over TCP a failed poll holds the line for 300 ms, so 600 ms, and the
/// bound is 800 ms for the poll in flight and the scheduler. Over a serial line every
/// timed-out try is followed by the late-answer guard (timeout_ms again) before the next
/// frame, so a failed poll holds the line for 600 ms and the rule takes 1.2 s; bound
/// 1.3 s. The master takes turns over the three silent devices; counting each device's
/// own failures alone, the module's second failure came only after the others' and its
/// link read up (with the e-stop released) for 1.33 s over TCP and 2.53 s over the serial
/// line (session 42; 0.92 s over TCP with the age rule but a failing servo keeping its
/// priority).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_line_takes_the_io_module_down_within_its_loss_rule() {
    silent_line(rig_tcp(|_| {}).await, Duration::from_millis(800)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_serial_line_takes_the_io_module_down_within_its_loss_rule() {
    silent_line(rig_rtu(|_| {}).await, Duration::from_millis(1300)).await;
}

async fn silent_line(rig: Rig, bound: Duration) {
    rig.plant.lock().unwrap().set_input(DI::EstopOk, true);
    wait_for(&rig, "all links up", T, |i| {
        i.links.dio && i.links.servo && i.links.reader && i.get(DI::EstopOk)
    })
    .await;
    for d in [SimDevice::Servo, SimDevice::Dio, SimDevice::Reader] {
        rig.sim.set_offline(d, true);
    }
    let t0 = Instant::now();
    rig.plant.lock().unwrap().set_input(DI::EstopOk, false);
    let img = wait_for(&rig, "dio link lost", T, |i| !i.links.dio).await;
    let took = t0.elapsed();
    eprintln!(
        "dio link read up {took:?} after the line went silent; links {:?}",
        img.links
    );
    assert!(
        took < bound,
        "the I/O module's link read up (e-stop released) for {took:?} after the line went silent"
    );
}

/// The same cut, in the order worst for the I/O module: its poll is the first to fail (it
/// fell silent 150 ms before the rest), so one failure of its own is all it has when the
/// others' failures hold the line. Its link must still read down within about its loss
/// window (600 ms from its last answer, here < 800 ms from its going silent); counting
/// failures alone, its second failure came after the servo's and the reader's, at 1.2 s.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_io_module_whose_poll_failed_first_is_down_within_its_loss_window() {
    let rig = rig_tcp(|_| {}).await;
    rig.plant.lock().unwrap().set_input(DI::EstopOk, true);
    wait_for(&rig, "all links up", T, |i| {
        i.links.dio && i.links.servo && i.links.reader && i.get(DI::EstopOk)
    })
    .await;
    rig.sim.set_offline(SimDevice::Dio, true);
    let t0 = Instant::now();
    rig.plant.lock().unwrap().set_input(DI::EstopOk, false);
    tokio::time::sleep(Duration::from_millis(150)).await;
    for d in [SimDevice::Servo, SimDevice::Reader] {
        rig.sim.set_offline(d, true);
    }
    let img = wait_for(&rig, "dio link lost", T, |i| !i.links.dio).await;
    let took = t0.elapsed();
    eprintln!(
        "dio link read up {took:?} after it went silent; links {:?}",
        img.links
    );
    assert!(
        took < Duration::from_millis(800),
        "the I/O module's link read up (e-stop released) for {took:?} after it went silent"
    );
}

/// The other side of that rule: a dead drive holds the line with its failed polls (and,
/// once lost, its probes), but the I/O module and the reader keep answering. Their links
/// must stay up however old their data grew while the drive held the line: only a device
/// whose own transaction failed is ever taken down for its age.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dead_drive_does_not_take_down_the_devices_that_answer() {
    let rig = rig_tcp(|_| {}).await;
    rig.plant.lock().unwrap().set_input(DI::EstopOk, true);
    wait_for(&rig, "all links up", T, |i| {
        i.links.dio && i.links.servo && i.links.reader && i.get(DI::EstopOk)
    })
    .await;
    rig.sim.set_offline(SimDevice::Servo, true);
    let t0 = Instant::now();
    let mut servo_lost = None;
    while t0.elapsed() < Duration::from_millis(2500) {
        let i = rig.inputs.borrow().clone();
        assert!(
            i.links.dio && i.links.reader,
            "a device that answers read down {:?} after the drive fell silent: {:?}",
            t0.elapsed(),
            i.links
        );
        if !i.links.servo && servo_lost.is_none() {
            servo_lost = Some(t0.elapsed());
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    assert!(
        servo_lost.is_some(),
        "the silent drive's link never read down"
    );
}
