//! The word order of 32-bit values (`word_order` of `[bus.servo]` and `[bus.scale]`) over
//! real Modbus frames: a master configured `low_first` against low-first simulated devices
//! (RTU on a pseudo-terminal and TCP on port 0) moves the drive to a target above 65535 and
//! to a negative one, reads the actual position back and the load cell's net mass; and a
//! master left at `high_first` against a low-first drive reads a position that is wrong,
//! and sends a target the drive takes for another, which is why the setting exists. The
//! registers on the wire are checked too, through a Modbus TCP proxy and a direct request
//! to the simulator, so the test does not rest on master and simulator agreeing.

mod common;

use common::*;
use fieldbus::regmap::{ScaleMap, WordOrder};
use fieldbus::sim::{Action, DeviceBackend as _};
use fieldbus::{BusConfig, Transport};
use plc::image::{DigitalOutput as DO, ScaleInput, ServoCommand, ServoCommandKind};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// Both the drive and the load cell low word first.
fn low_first(c: &mut BusConfig) {
    c.servo.word_order = WordOrder::LowFirst;
    c.scale = Some(ScaleMap {
        word_order: WordOrder::LowFirst,
        ..ScaleMap::default()
    });
}

/// A move with 32-bit target, speed and acceleration (speed and acceleration above 65535).
fn far_move(seq: u32, target: i32) -> ServoCommand {
    ServoCommand {
        seq,
        kind: ServoCommandKind::MoveAbs {
            target_pulses: target,
            speed_pps: 400_000,
            accel_pps2: 2_000_000,
        },
    }
}

/// With the old code (one word order, high first) the low-first drive would take the
/// target 100 000 (0x0001_86A0) for 0x86A0_0001 and the master would read its position
/// with the halves swapped: neither the move nor the read-back below could succeed.
async fn low_first_master_and_devices(mut rig: Rig) {
    rig.plant.lock().unwrap().scale = Some(ScaleInput {
        grams: 7000.3,
        stable: true,
    });
    let img = wait_for(&rig, "scale", T, |i| i.links.scale && i.scale.is_some()).await;
    assert_eq!(
        img.scale,
        Some(ScaleInput {
            grams: 7000.3,
            stable: true
        }),
        "70 003 tenths of a gram, above 65535"
    );
    rig.plant.lock().unwrap().scale = Some(ScaleInput {
        grams: -12.5,
        stable: false,
    });
    wait_for(&rig, "negative net mass", T, |i| {
        i.scale
            == Some(ScaleInput {
                grams: -12.5,
                stable: false,
            })
    })
    .await;

    rig.outputs.send_modify(|o| {
        o.set(DO::ServoEnable, true);
        o.servo = far_move(1, 100_000);
    });
    let img = wait_for(&rig, "at 100 000 pulses", T, |i| {
        i.servo.acked_seq == 1 && i.servo.in_position && !i.servo.moving
    })
    .await;
    assert_eq!(img.servo.position_pulses, 100_000);
    assert_eq!(
        rig.plant.lock().unwrap().servo_feedback().position_pulses,
        100_000,
        "the drive itself is there"
    );
    rig.outputs.send_modify(|o| o.servo = far_move(2, -70_000));
    let img = wait_for(&rig, "at -70 000 pulses", T, |i| {
        i.servo.acked_seq == 2 && i.servo.in_position && !i.servo.moving
    })
    .await;
    assert_eq!(img.servo.position_pulses, -70_000);
    assert_eq!(
        rig.plant.lock().unwrap().servo_feedback().position_pulses,
        -70_000
    );
    // The drive received exactly the commands sent, 32-bit fields intact.
    let cmds = rig.plant.lock().unwrap().commands.clone();
    let kinds: Vec<ServoCommandKind> = cmds.iter().map(|c| c.kind).collect();
    assert_eq!(
        kinds,
        vec![far_move(1, 100_000).kind, far_move(2, -70_000).kind]
    );
    rig.shutdown.cancel();
    (&mut rig.master).await.unwrap().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn low_first_master_positions_a_low_first_drive_over_rtu() {
    low_first_master_and_devices(rig_rtu(low_first).await).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn low_first_master_positions_a_low_first_drive_over_tcp() {
    low_first_master_and_devices(rig_tcp(low_first).await).await;
}

/// The same low-first drive and load cell, first with a master configured to match, which
/// parks the drive at 100 000 pulses; then with a master left at the default `high_first`.
/// That master reads the drive standing at 100 000 (0x0001_86A0, sent as [0x86A0, 0x0001])
/// as 0x86A0_0001 = -2 036 334 591 pulses and 7000.3 g as 29 274 931.3 g, and a move it
/// commands to 50 000 pulses reaches the drive as a move to another target. This test
/// asserts that the values are wrong, not that anything works.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_high_first_master_misreads_a_low_first_drive() {
    let sim_sd = CancellationToken::new();
    let mut device_cfg = test_config(tcp_line("placeholder:1"));
    low_first(&mut device_cfg);
    let (plant, sim, addr) = sim_tcp(&device_cfg, &sim_sd).await;
    plant.lock().unwrap().scale = Some(ScaleInput {
        grams: 7000.3,
        stable: true,
    });
    let mut matched = device_cfg.clone();
    matched.lines[0].transport = Transport::Tcp { address: addr };

    // Matched: the drive is moved to 100 000 pulses and read there.
    let mut rig = start_master(
        matched.clone(),
        plant.clone(),
        sim.clone(),
        CancellationToken::new(),
    );
    rig.outputs.send_modify(|o| {
        o.set(DO::ServoEnable, true);
        o.servo = far_move(1, 100_000);
    });
    wait_for(&rig, "parked at 100 000", T, |i| {
        i.servo.acked_seq == 1 && i.servo.in_position && i.servo.position_pulses == 100_000
    })
    .await;
    rig.shutdown.cancel();
    (&mut rig.master).await.unwrap().unwrap();
    drop(rig);
    let parked = plant.lock().unwrap().servo_feedback().position_pulses;
    assert_eq!(parked, 100_000);

    // Mismatched: the master reads with the high word first.
    let mut wrong = matched;
    wrong.servo.word_order = WordOrder::HighFirst;
    if let Some(s) = &mut wrong.scale {
        s.word_order = WordOrder::HighFirst;
    }
    let rig = start_master(wrong, plant.clone(), sim.clone(), CancellationToken::new());
    let img = wait_for(&rig, "servo and scale read", T, |i| {
        i.links.servo && i.links.scale && i.scale.is_some()
    })
    .await;
    let swapped = |v: i32| ((v as u32).rotate_left(16)) as i32;
    assert_ne!(
        img.servo.position_pulses, parked,
        "a high-first master read a low-first drive's position right"
    );
    assert_eq!(img.servo.position_pulses, swapped(100_000));
    assert_eq!(img.servo.position_pulses, -2_036_334_591);
    let grams = img.scale.unwrap().grams;
    assert!(
        (grams - 7000.3).abs() > 1.0,
        "a high-first master read a low-first load cell right: {grams} g"
    );
    assert!((grams - 29_274_931.3).abs() < 1e-6, "{grams} g");
    // A move to 50 000 pulses (0x0000_C350) arrives as a move to 0xC350_0000 (the power
    // stage stays off: this master never enables it, so the drive does not run off).
    rig.outputs.send_modify(|o| o.servo = far_move(2, 50_000));
    let deadline = tokio::time::Instant::now() + T;
    let got = loop {
        let second = plant.lock().unwrap().commands[1..]
            .iter()
            .find(|c| matches!(c.kind, ServoCommandKind::MoveAbs { .. }))
            .copied();
        if let Some(c) = second {
            break c;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "the drive never took the second command"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    };
    let ServoCommandKind::MoveAbs {
        target_pulses,
        speed_pps,
        accel_pps2,
    } = got.kind
    else {
        panic!("{got:?}");
    };
    assert_ne!(target_pulses, 50_000, "the drive took the right target");
    assert_eq!(target_pulses, swapped(50_000));
    assert_eq!(
        (speed_pps, accel_pps2),
        (400_000u32.rotate_left(16), 2_000_000u32.rotate_left(16))
    );
    assert!(!plant.lock().unwrap().servo_feedback().servo_on);
    drop(rig);
    sim_sd.cancel();
}

/// The registers themselves, low word first: the command write the master sends (seen by a
/// proxy between master and drive) and the feedback the simulated drive serves (asked
/// directly). The old master wrote 100 000 as [0x0001, 0x86A0].
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn low_first_registers_on_the_wire() {
    let sd = CancellationToken::new();
    let mut cfg = test_config(tcp_line("placeholder:1"));
    low_first(&mut cfg);
    let (plant, sim, addr) = sim_tcp(&cfg, &sd).await;
    let (unit, block) = (cfg.servo.unit, cfg.servo.command_block);
    let writes: Arc<Mutex<Vec<Vec<u8>>>> = Arc::default();
    let w2 = writes.clone();
    let rule: Arc<PduRule> = Arc::new(move |u, pdu: &[u8]| {
        if u == unit && pdu.first() == Some(&16) {
            w2.lock().unwrap().push(pdu.to_vec());
        }
        Verdict::Forward
    });
    let proxy = proxy_tcp_pdu(&addr, rule, &sd).await;
    cfg.lines[0].transport = Transport::Tcp {
        address: proxy.addr.clone(),
    };
    let rig = start_master(cfg.clone(), plant.clone(), sim.clone(), sd.clone());
    rig.outputs.send_modify(|o| {
        o.set(DO::ServoEnable, true);
        o.servo = far_move(1, 100_000);
    });
    wait_for(&rig, "at 100 000 pulses", T, |i| {
        i.servo.acked_seq == 1 && i.servo.in_position && i.servo.position_pulses == 100_000
    })
    .await;
    // Function 16 at the command block, 8 registers, 16 bytes (the move: command word 1):
    // target, speed and acceleration each low word first, then command 1 and the drive's
    // seq.
    let w = writes.lock().unwrap().clone();
    let move_write = w
        .iter()
        .find(|p| p.len() == 22 && p[18..20] == [0, 1])
        .unwrap_or_else(|| panic!("no move among the command writes {w:02X?}"));
    let [hi, lo] = block.to_be_bytes();
    assert_eq!(&move_write[..6], &[16, hi, lo, 0, 8, 16]);
    let words: Vec<u16> = move_write[6..]
        .chunks(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .collect();
    assert_eq!(
        &words[..7],
        &[0x86A0, 0x0001, 0x1A80, 0x0006, 0x8480, 0x001E, 1],
        "{words:04X?}"
    );
    // The drive's feedback block read straight from the simulator: position low word first.
    let [fh, fl] = cfg.servo.feedback_block.to_be_bytes();
    match sim.handle(unit, &[3, fh, fl, 0, 5]) {
        Some(Action::Reply(pdu)) => assert_eq!(&pdu[..6], &[3, 10, 0x86, 0xA0, 0x00, 0x01]),
        other => panic!("{other:?}"),
    }
    // And the load cell's block: 7000.3 g = 70 003 tenths = 0x0001_1173, low word first.
    plant.lock().unwrap().scale = Some(ScaleInput {
        grams: 7000.3,
        stable: true,
    });
    let sc = cfg.scale.clone().unwrap();
    let [bh, bl] = sc.block.to_be_bytes();
    match sim.handle(sc.unit, &[3, bh, bl, 0, 3]) {
        Some(Action::Reply(pdu)) => {
            assert_eq!(pdu, vec![3, 6, 0x11, 0x73, 0x00, 0x01, 0x00, 0x01])
        }
        other => panic!("{other:?}"),
    }
    drop(rig);
}
