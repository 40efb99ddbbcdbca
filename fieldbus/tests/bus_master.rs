//! The bus master's supervision and scheduling against the simulators over real Modbus
//! frames: a device answering only with exceptions is lost, refused writes back off and
//! cannot starve the emergency-stop input, a lost module does not make the loop spin, the
//! final outputs reach the devices at a clean stop, a restarted master continues the drive's
//! command sequence, a reader block may end at register 65535, the command after a resync
//! with a pending write gets a number of its own, a drive that drops its command_seq read
//! does not starve the emergency-stop input, and a briefly busy drive gets its command soon.

mod common;

use common::*;
use fieldbus::sim::{DeviceBackend as _, SimDevice};
use fieldbus::{BusStats, FaultSpec};
use plc::image::{
    DigitalInput as DI, DigitalOutput as DO, InputImage, OutputImage, ServoCommand,
    ServoCommandKind,
};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::watch;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

async fn wait_until(what: &str, timeout: Duration, f: impl Fn() -> bool) {
    let deadline = Instant::now() + timeout;
    while !f() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// A TCP gateway whose RTU device was unplugged answers every request for it with exception
/// 0x0B: no data arrives, so the link must go down (within a few polls, well inside the
/// PLC's comm_loss_ms) and stay down; before the fix it stayed up with frozen inputs.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_device_answering_only_exceptions_is_lost() {
    let rig = rig_tcp(|_| {}).await;
    rig.plant.lock().unwrap().set_input(DI::EstopOk, true);
    wait_for(&rig, "dio link up", T, |i| {
        i.links.dio && i.get(DI::EstopOk)
    })
    .await;
    rig.sim.set_faults(
        SimDevice::Dio,
        FaultSpec {
            offline_exception: Some(0x0B),
            ..FaultSpec::default()
        },
    );
    rig.sim.set_offline(SimDevice::Dio, true);
    let t0 = Instant::now();
    // The input changes behind the gateway: it must never show as fresh data.
    rig.plant.lock().unwrap().set_input(DI::EstopOk, false);
    wait_for(&rig, "dio link lost", T, |i| !i.links.dio).await;
    let took = t0.elapsed();
    eprintln!("dio link lost {took:?} after the gateway started answering exceptions");
    // 2 failed polls (lost_after_failures) of 3 fast attempts, 10 ms apart; the PLC's
    // comm_loss_ms is 200 ms.
    assert!(
        took < Duration::from_millis(200),
        "link lost after {took:?}"
    );
    let img = rig.inputs.borrow().clone();
    assert!(img.get(DI::EstopOk), "an input changed while no data came");
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(
        !rig.inputs.borrow().links.dio,
        "link came back without data"
    );
    let s = rig.stats.device_snapshot("dio");
    assert_eq!(s.link_losses, 1, "{}", s.summary());
    // The other devices on the line are unaffected.
    let links = rig.inputs.borrow().links;
    assert!(links.servo && links.reader, "{links:?}");
    // The device comes back: the link with it, with fresh data.
    rig.sim.set_offline(SimDevice::Dio, false);
    wait_for(&rig, "dio back", T, |i| i.links.dio && !i.get(DI::EstopOk)).await;
}

/// A drive that answers its feedback but refuses every write (exception 6, busy): before
/// the fix the enable and command writes were re-sent back to back (thousands per second)
/// and, ranking above the I/O module's poll, kept the emergency stop from being read.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refused_servo_writes_back_off_and_the_estop_is_still_read() {
    let cfg = test_config(tcp_line("x:1"));
    let servo_unit = cfg.servo.unit;
    let refuse: Arc<ProxyRule> =
        Arc::new(move |unit, fc| (unit == servo_unit && matches!(fc, 6 | 16)).then_some(6));
    let (rig, proxy) = rig_behind_proxy(cfg, by_function(refuse)).await;
    rig.outputs.send_modify(|o| {
        o.set(DO::ServoEnable, true);
        o.servo = move_to(1, 500);
    });
    wait_for(&rig, "servo feedback", T, |i| i.links.servo).await;
    let w0 = proxy.count(servo_unit, &[6, 16]);
    let t0 = Instant::now();
    tokio::time::sleep(Duration::from_millis(300)).await;
    // The emergency stop is pressed while the drive keeps refusing: it is read at once.
    rig.plant.lock().unwrap().set_input(DI::EstopOk, false);
    let pressed = Instant::now();
    wait_for(&rig, "estop seen", Duration::from_secs(2), |i| {
        i.links.dio && !i.get(DI::EstopOk)
    })
    .await;
    let seen = pressed.elapsed();
    eprintln!("estop seen after {seen:?} while the drive refuses every write");
    // Read every 10 ms (poll_period_ms); before the fix it was never read at all.
    assert!(
        seen < Duration::from_millis(250),
        "estop seen after {seen:?}"
    );
    tokio::time::sleep(Duration::from_millis(1000).saturating_sub(t0.elapsed())).await;
    let writes = proxy.count(servo_unit, &[6, 16]) - w0;
    // Back-off from the 10 ms poll period doubling to 40 ms (4 polls, the write retry
    // cap): about 25 tries a second for each of the two writes (thousands before the fix).
    assert!(writes <= 60, "{writes} refused writes in 1 s");
    assert!(
        writes >= 4,
        "{writes} writes: the refused writes are not retried"
    );
    // The drive's link stays up: it answers (its feedback reads), it only refuses.
    let img = rig.inputs.borrow().clone();
    assert!(img.links.servo && img.links.dio, "{:?}", img.links);
    assert!(rig.plant.lock().unwrap().commands.is_empty());
}

/// With the I/O module lost and backing off, the loop used to wake at the (overdue) coil
/// refresh time, find nothing to do, and wake again at once: a busy loop for the whole
/// back-off. The master runs on a thread of its own here, whose CPU time is measured.
#[test]
fn a_lost_module_does_not_make_the_loop_spin() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let sd = CancellationToken::new();
    let mut cfg = test_config(tcp_line("x:1"));
    // Longer back-off: the module is retried at 0.2, 0.6, 1.4 s.
    cfg.link.backoff_initial_ms = 200;
    cfg.link.backoff_max_ms = 800;
    cfg.lines[0].timeout_ms = 20;
    let (_plant, sim, addr) = rt.block_on(sim_tcp(&cfg, &sd));
    sim.set_offline(SimDevice::Dio, true);
    cfg.lines[0].transport = fieldbus::Transport::Tcp { address: addr };
    let master = std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let (itx, irx) = watch::channel(InputImage::default());
        let (_otx, orx) = watch::channel(OutputImage::default());
        let stop = CancellationToken::new();
        let (c, s2) = (cfg.clone(), stop.clone());
        rt.block_on(async move {
            let m = tokio::spawn(async move {
                fieldbus::run_io_with_stats(&c, &c.io_map, itx, orx, s2, BusStats::new()).await
            });
            let t0 = Instant::now();
            while irx.borrow().links.servo == irx.borrow().links.dio {
                assert!(
                    t0.elapsed() < T,
                    "links never settled: {:?}",
                    irx.borrow().links
                );
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            let cpu0 = thread_cpu_ms();
            tokio::time::sleep(Duration::from_millis(1500)).await;
            let cpu = thread_cpu_ms() - cpu0;
            stop.cancel();
            let _ = m.await;
            cpu
        })
    });
    let cpu_ms = master.join().unwrap();
    sd.cancel();
    // A spinning loop burns most of the 1.5 s; polling 3 devices takes a few ms.
    assert!(
        cpu_ms < 300,
        "master thread used {cpu_ms} ms of CPU in 1.5 s"
    );
}

/// CPU time of the calling thread, ms (Linux: utime + stime of /proc/thread-self/stat).
fn thread_cpu_ms() -> u64 {
    let s = std::fs::read_to_string("/proc/thread-self/stat").expect("Linux /proc");
    let rest = &s[s.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: u64 = f[11].parse::<u64>().unwrap() + f[12].parse::<u64>().unwrap();
    // USER_HZ is 100 on every Linux the project runs on.
    ticks * 10
}

/// The program's last scan clears the drive's enable and the lamps; the stop must not drop
/// them on the floor. Over RTU at 9600 baud the line is busy polling when the stop comes:
/// before the fix the job in flight was dropped and the coils stayed on (0b1001).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_clean_stop_writes_the_final_outputs() {
    let sim_sd = CancellationToken::new();
    let mut cfg = test_config(rtu_line("placeholder"));
    if let fieldbus::Transport::Rtu { baud, .. } = &mut cfg.lines[0].transport {
        *baud = 9600;
    }
    let (plant, sim, path) = sim_rtu(&cfg, &sim_sd);
    if let fieldbus::Transport::Rtu { path: p, .. } = &mut cfg.lines[0].transport {
        *p = path.clone();
    }
    let line = cfg.lines[0].clone();
    let servo = cfg.servo.clone();
    let mut rig = start_master(cfg, plant, sim, CancellationToken::new());
    rig.outputs.send_modify(|o| {
        o.set(DO::ReadyLamp, true);
        o.set(DO::ServoEnable, true);
    });
    wait_for(&rig, "servo on", T, |i| i.servo.servo_on).await;
    wait_until("ready lamp coil", T, || {
        rig.sim.coils()[0] && rig.sim.coils()[3]
    })
    .await;
    // Let the polls take the line, then the last scan and the stop at the same instant.
    tokio::time::sleep(Duration::from_millis(50)).await;
    rig.outputs.send_modify(|o| {
        o.set(DO::ReadyLamp, false);
        o.set(DO::ServoEnable, false);
    });
    rig.shutdown.cancel();
    let t0 = Instant::now();
    tokio::time::timeout(T, &mut rig.master)
        .await
        .expect("master did not stop")
        .unwrap()
        .unwrap();
    assert!(
        t0.elapsed() < Duration::from_secs(2),
        "stop took {:?}",
        t0.elapsed()
    );
    assert_eq!(rig.sim.coils(), vec![false; 8], "coils after the stop");
    assert!(!rig.plant.lock().unwrap().output(DO::ServoEnable));
    // The drive's own enable register, read back over the line as a technician would.
    let mut client = fieldbus::client::LineClient::new(&line, BusStats::new());
    let r = client
        .transact(
            "check",
            servo.unit,
            &fieldbus::client::Op::ReadHolding(servo.enable_register, 1),
        )
        .await;
    assert_eq!(
        r,
        Ok(fieldbus::client::Reply::Words(vec![0])),
        "enable register"
    );
    sim_sd.cancel();
}

/// A daemon restart without a power cycle of the drive: the drive still holds command_seq =
/// acked_seq = 1 from the previous run, and the new program numbers its first command 1
/// again. Before the fix the drive ignored it (its command_seq did not change) and the
/// master took the leftover acknowledgement for it: the move was reported done, never made.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_master_continues_the_drives_sequence() {
    let sim_sd = CancellationToken::new();
    let mut cfg = test_config(tcp_line("x:1"));
    let (plant, sim, addr) = sim_tcp(&cfg, &sim_sd).await;
    cfg.lines[0].transport = fieldbus::Transport::Tcp { address: addr };
    // The first run: enable, home (seq 1), stop.
    let mut first = start_master(
        cfg.clone(),
        plant.clone(),
        sim.clone(),
        CancellationToken::new(),
    );
    first.outputs.send_modify(|o| {
        o.set(DO::ServoEnable, true);
        o.servo = ServoCommand {
            seq: 1,
            kind: ServoCommandKind::Home { speed_pps: 100_000 },
        };
    });
    wait_for(&first, "homed", T, |i| {
        i.servo.acked_seq == 1 && i.servo.homed
    })
    .await;
    first.shutdown.cancel();
    (&mut first.master).await.unwrap().unwrap();
    assert_eq!(plant.lock().unwrap().servo_feedback().acked_seq, 1);
    // The second run: its first command is seq 1 again.
    let second = start_master(cfg, plant.clone(), sim, CancellationToken::new());
    second.outputs.send_modify(|o| {
        o.set(DO::ServoEnable, true);
        o.servo = move_to(1, 700);
    });
    wait_for(&second, "move executed", T, |i| {
        i.servo.acked_seq == 1 && i.servo.position_pulses == 700 && !i.servo.moving
    })
    .await;
    let cmds = plant.lock().unwrap().commands.clone();
    assert_eq!(cmds.len(), 2, "{cmds:?}");
    assert_ne!(cmds[0].seq, cmds[1].seq, "{cmds:?}");
    // The next command of the run goes out once and is acknowledged with its own seq.
    second.outputs.send_modify(|o| o.servo = move_to(2, 100));
    wait_for(&second, "second move", T, |i| {
        i.servo.acked_seq == 2 && i.servo.position_pulses == 100
    })
    .await;
    assert_eq!(plant.lock().unwrap().commands.len(), 3);
    sim_sd.cancel();
}

/// A reader whose read counter is register 65535: the poll block ends there inclusive. It
/// used to saturate one short, leaving the counter out (a device answering the short block
/// made the master index past it and panic; the simulator refused the short block).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reader_block_may_end_at_register_65535() {
    // Data words 65531..=65534, the counter right after them (the simulator refuses a
    // block with a gap, as many devices do).
    let rig = rig_tcp(|c| {
        c.reader.start = 65531;
        c.reader.seq_register = Some(65535);
    })
    .await;
    wait_for(&rig, "reader link", T, |i| i.links.reader).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    rig.plant.lock().unwrap().present_tag([5, 6, 7, 5 ^ 0x55]);
    let img = wait_for(&rig, "tag", T, |i| i.tag.seq == 1).await;
    assert_eq!(img.tag.words, [5, 6, 7, 5 ^ 0x55]);
    assert!(!rig.master.is_finished());
}

/// A command whose write fails because the drive dropped off the line (link lost), the
/// drive back before the program gives up: the sync reads the drive's old command_seq and
/// the master retries the pending command under the number it had saved for it. Before the
/// fix the next command was given that same number again: the drive saw no change and did
/// nothing, and its acknowledgement of the number was taken for the new command (reported
/// done in a few ms, never made; the review's probe, 6 rounds out of 6).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_command_after_a_resync_with_a_pending_write_is_executed() {
    let rig = rig_tcp(|_| {}).await;
    rig.plant.lock().unwrap().set_input(DI::EstopOk, true);
    rig.outputs.send_modify(|o| o.set(DO::ServoEnable, true));
    wait_for(&rig, "servo on", T, |i| i.servo.servo_on && i.links.servo).await;
    let mut seq = 1u32;
    rig.outputs.send_modify(|o| o.servo = move_to(seq, 500));
    wait_for(&rig, "first move", T, |i| {
        i.servo.acked_seq == 1 && i.servo.position_pulses == 500
    })
    .await;
    for round in 0..3u8 {
        seq += 1;
        let target = 900 + i32::from(round) * 10;
        // The command goes out while the drive is silent: its write fails, the link is lost.
        rig.sim.set_offline(SimDevice::Servo, true);
        rig.outputs.send_modify(|o| o.servo = move_to(seq, target));
        wait_for(&rig, "servo lost", T, |i| !i.links.servo).await;
        tokio::time::sleep(Duration::from_millis(150 + 37 * u64::from(round))).await;
        rig.sim.set_offline(SimDevice::Servo, false);
        let s = seq;
        wait_for(&rig, "pending move executed", T, |i| {
            i.links.servo
                && i.servo.acked_seq == s
                && i.servo.position_pulses == target
                && !i.servo.moving
        })
        .await;
        // The next command: executed, and acknowledged only once the drive has it.
        let before = rig.plant.lock().unwrap().commands.len();
        seq += 1;
        let s = seq;
        rig.outputs.send_modify(|o| o.servo = move_to(s, 100));
        let t0 = Instant::now();
        loop {
            let img = rig.inputs.borrow().clone();
            let executed = rig.plant.lock().unwrap().commands.len() > before;
            assert!(
                img.servo.acked_seq != s || executed,
                "round {round}: command {s} reported acked, never executed by the drive \
                 (drive seqs {:?})",
                rig.plant
                    .lock()
                    .unwrap()
                    .commands
                    .iter()
                    .map(|c| c.seq)
                    .collect::<Vec<_>>()
            );
            if img.servo.acked_seq == s && img.servo.position_pulses == 100 {
                break;
            }
            assert!(
                t0.elapsed() < Duration::from_millis(1500),
                "round {round}: command {s} not executed: {:?}",
                img.servo
            );
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    }
    // Every command the drive executed came with a number of its own.
    let seqs: Vec<u32> = rig
        .plant
        .lock()
        .unwrap()
        .commands
        .iter()
        .map(|c| c.seq)
        .collect();
    let mut distinct = seqs.clone();
    distinct.sort_unstable();
    distinct.dedup();
    assert_eq!(distinct.len(), seqs.len(), "drive seqs reused: {seqs:?}");
    assert_eq!(seqs.len(), 7, "{seqs:?}");
}

/// A drive that answers its feedback but never a read of its command_seq register (after a
/// link loss, here): before the fix the sync returned after the unanswered read, the
/// feedback read just before it had cleared the failure count, and the sync was due again
/// at once with top priority: the I/O module was never read again (the e-stop not seen)
/// while every link read up. The sync now waits for the servo's next poll, counts as a
/// failed poll, and after a few tries continues from the drive's acknowledgement alone.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_drive_that_drops_command_seq_reads_does_not_starve_the_estop() {
    use std::sync::atomic::{AtomicBool, Ordering};
    let cfg = test_config(tcp_line("x:1"));
    let drop = Arc::new(AtomicBool::new(false));
    let seq_addr = cfg.servo.command_block + 7;
    let (servo_unit, dio_unit) = (cfg.servo.unit, cfg.dio.unit);
    let d2 = drop.clone();
    let rule: Arc<PduRule> = Arc::new(move |unit, pdu| {
        let reads_seq =
            pdu.len() >= 3 && pdu[0] == 3 && u16::from_be_bytes([pdu[1], pdu[2]]) == seq_addr;
        if unit == servo_unit && reads_seq && d2.load(Ordering::SeqCst) {
            Verdict::Silent
        } else {
            Verdict::Forward
        }
    });
    let (rig, proxy) = rig_behind_proxy(cfg, rule).await;
    rig.outputs.send_modify(|o| o.set(DO::ServoEnable, true));
    wait_for(&rig, "all up", T, |i| {
        i.links.servo && i.links.dio && i.servo.servo_on && i.get(DI::EstopOk)
    })
    .await;
    drop.store(true, Ordering::SeqCst);
    rig.sim.set_offline(SimDevice::Servo, true);
    wait_for(&rig, "servo lost", T, |i| !i.links.servo).await;
    rig.sim.set_offline(SimDevice::Servo, false);
    tokio::time::sleep(Duration::from_millis(400)).await;
    let r0 = proxy.count(dio_unit, &[2]);
    rig.plant.lock().unwrap().set_input(DI::EstopOk, false);
    let pressed = Instant::now();
    wait_for(&rig, "estop seen", Duration::from_secs(2), |i| {
        i.links.dio && !i.get(DI::EstopOk)
    })
    .await;
    let seen = pressed.elapsed();
    tokio::time::sleep(Duration::from_millis(1500).saturating_sub(seen)).await;
    let reads = proxy.count(dio_unit, &[2]) - r0;
    eprintln!("estop seen after {seen:?}; {reads} I/O module reads in 1.5 s");
    // An unanswered read holds the line for its 3 attempts of 100 ms; the module is read
    // between two of them (before the fix: never again).
    assert!(
        seen < Duration::from_millis(400),
        "estop seen after {seen:?}"
    );
    assert!(reads >= 20, "{reads} I/O module reads in 1.5 s");
    // The sync fell back on the drive's acknowledgement: the link is up, and a command is
    // executed under a number that is neither the drive's ack nor the one after it.
    let img = wait_for(&rig, "servo back", T, |i| i.links.servo).await;
    let ack = rig.plant.lock().unwrap().servo_feedback().acked_seq;
    assert_eq!(img.servo.acked_seq, 0, "{:?}", img.servo);
    rig.outputs.send_modify(|o| o.servo = move_to(1, 300));
    wait_for(&rig, "move after the fallback", T, |i| {
        i.servo.acked_seq == 1 && i.servo.position_pulses == 300
    })
    .await;
    let cmds = rig.plant.lock().unwrap().commands.clone();
    assert_eq!(cmds.len(), 1, "{cmds:?}");
    assert_eq!(cmds[0].seq, ack + 2, "{cmds:?}");
}

/// A drive busy for 700 ms refuses the command write (exception 6) meanwhile: the write is
/// retried often enough to be executed soon after, well inside the PLC's move_timeout_ms
/// (1000 ms). Before the fix the retry backed off up to link.backoff_max_ms (2 s): executed
/// after 1283 ms (the review's measurement).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_briefly_busy_drive_gets_the_command_soon_after() {
    let mut cfg = test_config(tcp_line("x:1"));
    cfg.link.backoff_max_ms = 2000;
    let servo_unit = cfg.servo.unit;
    let busy_until: Arc<std::sync::Mutex<Option<std::time::Instant>>> = Arc::default();
    let b2 = busy_until.clone();
    let rule: Arc<ProxyRule> = Arc::new(move |unit, fc| {
        let until = *b2.lock().unwrap();
        let busy = until.is_some_and(|u| std::time::Instant::now() < u);
        (unit == servo_unit && fc == 16 && busy).then_some(6)
    });
    let (rig, _) = rig_behind_proxy(cfg, by_function(rule)).await;
    rig.outputs.send_modify(|o| o.set(DO::ServoEnable, true));
    wait_for(&rig, "servo on", T, |i| i.servo.servo_on && i.links.servo).await;
    for (i, busy_ms) in [300u64, 700].into_iter().enumerate() {
        let seq = i as u32 + 1;
        let t0 = std::time::Instant::now();
        *busy_until.lock().unwrap() = Some(t0 + Duration::from_millis(busy_ms));
        rig.outputs
            .send_modify(|o| o.servo = move_to(seq, 100 * seq as i32));
        wait_until("command executed", T, || {
            rig.plant.lock().unwrap().commands.len() == i + 1
        })
        .await;
        let took = t0.elapsed();
        eprintln!("drive busy {busy_ms} ms: command executed after {took:?}");
        // Retried at least every 40 ms (4 servo polls) once refused.
        assert!(
            took < Duration::from_millis(busy_ms + 100),
            "busy {busy_ms} ms: executed after {took:?}"
        );
        wait_for(&rig, "acked", T, |i| i.servo.acked_seq == seq).await;
    }
}

/// Every log event at INFO or above, as "LEVEL field=value ... message=...": the master's
/// warnings, captured on a current-thread runtime (every task logs into the thread's
/// subscriber).
#[derive(Clone, Default)]
struct Logs(Arc<std::sync::Mutex<Vec<String>>>);

impl Logs {
    fn lines(&self) -> Vec<String> {
        self.0.lock().unwrap().clone()
    }
}

struct Fields(String);

impl tracing::field::Visit for Fields {
    fn record_debug(&mut self, f: &tracing::field::Field, v: &dyn std::fmt::Debug) {
        use std::fmt::Write as _;
        let _ = write!(self.0, " {}={v:?}", f.name());
    }
}

impl tracing::Subscriber for Logs {
    fn enabled(&self, m: &tracing::Metadata<'_>) -> bool {
        *m.level() <= tracing::Level::INFO
    }
    fn new_span(&self, _: &tracing::span::Attributes<'_>) -> tracing::span::Id {
        tracing::span::Id::from_u64(1)
    }
    fn record(&self, _: &tracing::span::Id, _: &tracing::span::Record<'_>) {}
    fn record_follows_from(&self, _: &tracing::span::Id, _: &tracing::span::Id) {}
    fn event(&self, e: &tracing::Event<'_>) {
        let mut f = Fields(e.metadata().level().to_string());
        e.record(&mut f);
        self.0.lock().unwrap().push(f.0);
    }
    fn enter(&self, _: &tracing::span::Id) {}
    fn exit(&self, _: &tracing::span::Id) {}
}

/// An I/O module that answers its input reads and never its coil writes (a broken output
/// section, a gateway that drops function 15). Before, every failed write was a whole
/// transaction (3 attempts of 100 ms here, with the e-stop unread meanwhile), each input
/// read in between cleared the failure count, so the module's link never went down and
/// nothing was logged: nothing told the program that no output reached the module. Now the
/// retries of a write that got no answer are single attempts with the inputs read between
/// them, the module is lost after as many unanswered attempts as its reads' loss rule
/// takes (2 transactions × 3 attempts), its answered reads do not bring it back, and it
/// comes back once a write gets through; the first failure, the loss and the recovery are
/// logged with the unit and the request.
#[tokio::test]
async fn coil_writes_that_never_get_through_take_the_module_down_until_one_does() {
    use std::sync::atomic::{AtomicBool, Ordering};
    let logs = Logs::default();
    let _guard = tracing::subscriber::set_default(logs.clone());
    let cfg = test_config(tcp_line("x:1"));
    let dio_unit = cfg.dio.unit;
    let silence = Arc::new(AtomicBool::new(false));
    // The module's requests in order: (function, swallowed).
    let seen: Arc<std::sync::Mutex<Vec<(u8, bool)>>> = Arc::default();
    let (s2, seen2) = (silence.clone(), seen.clone());
    let rule: Arc<PduRule> = Arc::new(move |unit, pdu: &[u8]| {
        let fc = pdu.first().copied().unwrap_or(0);
        if unit != dio_unit {
            return Verdict::Forward;
        }
        let swallow = fc == 15 && s2.load(Ordering::SeqCst);
        seen2.lock().unwrap().push((fc, swallow));
        if swallow {
            Verdict::Silent
        } else {
            Verdict::Forward
        }
    });
    let (rig, _) = rig_behind_proxy(cfg, rule).await;
    rig.outputs.send_modify(|o| o.set(DO::ReadyLamp, true));
    wait_for(&rig, "dio up", T, |i| i.links.dio).await;
    wait_until("lamp on", T, || {
        rig.plant.lock().unwrap().output(DO::ReadyLamp)
    })
    .await;
    silence.store(true, Ordering::SeqCst);
    rig.outputs.send_modify(|o| o.set(DO::ReadyLamp, false));
    wait_for(&rig, "dio lost", T, |i| !i.links.dio).await;
    let at_loss = seen.lock().unwrap().clone();
    let swallowed: Vec<usize> = (at_loss.iter().enumerate())
        .filter(|(_, r)| r.1)
        .map(|(k, _)| k)
        .collect();
    // 2 × (retries + 1) attempts; one more may have raced the image's update.
    assert!(
        (6..=7).contains(&swallowed.len()),
        "{} unanswered writes before the loss: {at_loss:?}",
        swallowed.len()
    );
    // The first try is a transaction (3 attempts back to back); every retry after it is
    // one attempt, and the inputs are read before the next.
    for w in swallowed[2..6].windows(2) {
        let reads = at_loss[w[0]..w[1]].iter().filter(|r| r.0 == 2).count();
        assert!(reads >= 1, "no input read between two retries: {at_loss:?}");
    }
    // It stays down (an answered read does not bring it back), probed with its writes.
    tokio::time::sleep(Duration::from_millis(600)).await;
    assert!(
        !rig.inputs.borrow().links.dio,
        "back up while its writes go unanswered"
    );
    let probes = seen.lock().unwrap()[at_loss.len()..]
        .iter()
        .filter(|r| r.1)
        .count();
    assert!(
        probes >= 2,
        "{probes} writes tried in 600 ms after the loss"
    );
    assert!(rig.plant.lock().unwrap().output(DO::ReadyLamp));
    // The writes get through again: the module is back and has its coils.
    silence.store(false, Ordering::SeqCst);
    wait_for(&rig, "dio back", T, |i| i.links.dio).await;
    wait_until("lamp off", T, || {
        !rig.plant.lock().unwrap().output(DO::ReadyLamp)
    })
    .await;
    let logged = logs.lines();
    let has = |words: &[&str]| logged.iter().any(|l| words.iter().all(|w| l.contains(w)));
    assert!(
        has(&[
            "WARN",
            "device=\"dio\"",
            "unit=2",
            "function 15 write of 4 coils at 0 (0x0000) failed: timeout"
        ]),
        "{logged:#?}"
    );
    assert!(
        has(&[
            "device link lost",
            "device=\"dio\"",
            "unit=2",
            "6 write attempts in a row unanswered"
        ]),
        "{logged:#?}"
    );
    assert!(
        has(&["INFO", "device=\"dio\"", "went through again"]),
        "{logged:#?}"
    );
}

/// A drive whose command block is not where `[bus.servo] command_block` says (a technician
/// copied the wrong address): every command write is refused with exception 2. Before, the
/// only sign was the program's move time-out: nothing in the log said that the servo
/// (unit 1) refused the write of 8 registers at 16. Now the first refusal is logged with
/// the unit, the request and the exception, once for the run of refusals (not once per
/// retry), and the drive's link stays up (it answers).
#[tokio::test]
async fn a_refused_command_write_is_logged_once_with_its_unit_and_register() {
    let logs = Logs::default();
    let _guard = tracing::subscriber::set_default(logs.clone());
    let cfg = test_config(tcp_line("x:1"));
    let servo_unit = cfg.servo.unit;
    let refuse: Arc<ProxyRule> =
        Arc::new(move |unit, fc| (unit == servo_unit && fc == 16).then_some(2));
    let (rig, proxy) = rig_behind_proxy(cfg, by_function(refuse)).await;
    rig.outputs.send_modify(|o| o.servo = move_to(1, 500));
    wait_for(&rig, "servo link", T, |i| i.links.servo).await;
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let refused = proxy.count(servo_unit, &[16]);
    assert!(refused >= 5, "{refused} writes");
    assert!(rig.inputs.borrow().links.servo);
    let logged = logs.lines();
    let refusals: Vec<&String> = logged
        .iter()
        .filter(|l| {
            l.contains("WARN")
                && l.contains("device=\"servo\"")
                && l.contains("unit=1")
                && l.contains(
                    "function 16 write of 8 registers at 16 (0x0010) failed: exception code 0x02",
                )
        })
        .collect();
    assert_eq!(refusals.len(), 1, "{refused} refused writes: {logged:#?}");
}

/// The drive's power stage goes off by itself (an alarm that clears its enable, a restart
/// of its logic shorter than the loss rule) while the program keeps `servo_enable` on, with
/// the enable carried by the drive's register alone (`servo_enable` left out of the coils,
/// as docs/registers.md allows). The coils are rewritten every coil_refresh_ms for this
/// case; before, the enable register was written only on a change or after a link loss, so
/// the drive stayed off for good (and a fault could never close the baffle: moving needs
/// `servo_on`). Now it is rewritten every `servo.enable_refresh_ms` too.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_drive_that_dropped_its_enable_gets_it_back() {
    let rig = rig_tcp(|c| {
        c.io_map.outputs.remove(&DO::ServoEnable);
    })
    .await;
    rig.plant.lock().unwrap().set_input(DI::EstopOk, true);
    rig.outputs.send_modify(|o| {
        o.set(DO::ServoEnable, true);
        o.set(DO::ReadyLamp, true);
    });
    wait_for(&rig, "servo on", T, |i| i.links.servo && i.servo.servo_on).await;
    {
        let mut p = rig.plant.lock().unwrap();
        p.set_digital_output(DO::ReadyLamp, false);
        p.set_digital_output(DO::ServoEnable, false);
    }
    wait_for(&rig, "servo off", T, |i| !i.servo.servo_on).await;
    // Both come back within their refresh period (500 ms) and a few polls.
    wait_for(&rig, "servo on again", Duration::from_millis(1500), |i| {
        i.links.servo && i.servo.servo_on
    })
    .await;
    assert!(
        rig.plant.lock().unwrap().output(DO::ReadyLamp),
        "the coil was not refreshed"
    );
}
