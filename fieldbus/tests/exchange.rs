//! Full exchange between the bus master and the simulated devices, over Modbus RTU on a
//! pseudo-terminal pair and over Modbus TCP on port 0: inputs, coils, servo enable, moves,
//! homing, 32-bit command seqs, tag reads with both profiles.

mod common;

use common::*;
use fieldbus::regmap::TagProfile;
use fieldbus::tag::FdxB;
use plc::image::{DigitalInput as DI, DigitalOutput as DO, ServoCommand, ServoCommandKind};
use std::time::Duration;

async fn full_exchange(mut rig: Rig) {
    // The load cell.
    rig.plant.lock().unwrap().scale = Some(plc::image::ScaleInput {
        grams: 604.5,
        stable: true,
    });
    let img = wait_for(&rig, "scale", T, |i| i.links.scale && i.scale.is_some()).await;
    assert_eq!(
        img.scale,
        Some(plc::image::ScaleInput {
            grams: 604.5,
            stable: true
        })
    );

    // Inputs travel from the plant through the I/O module to the image.
    {
        let mut p = rig.plant.lock().unwrap();
        p.set_input(DI::EstopOk, true);
        p.set_input(DI::BinHasFeed, true);
    }
    wait_for(&rig, "inputs", T, |i| {
        i.get(DI::EstopOk) && i.get(DI::BinHasFeed) && !i.get(DI::AutoMode)
    })
    .await;
    rig.plant.lock().unwrap().set_input(DI::EstopOk, false);
    wait_for(&rig, "estop input cleared", T, |i| !i.get(DI::EstopOk)).await;

    // Outputs travel to the coils; servo_enable also to the drive's enable register.
    rig.outputs.send_modify(|o| {
        o.set(DO::ReadyLamp, true);
        o.set(DO::ServoEnable, true);
    });
    wait_for(&rig, "servo on", T, |i| i.servo.servo_on).await;
    let deadline = tokio::time::Instant::now() + T;
    while !(rig.plant.lock().unwrap().output(DO::ReadyLamp)) {
        assert!(
            tokio::time::Instant::now() < deadline,
            "ready lamp coil never set"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    assert!(!rig.plant.lock().unwrap().output(DO::FaultLamp));

    // An absolute move is executed once and acknowledged.
    rig.outputs.send_modify(|o| {
        o.servo = ServoCommand {
            seq: 1,
            kind: ServoCommandKind::MoveAbs {
                target_pulses: 2_000,
                speed_pps: 40_000,
                accel_pps2: 400_000,
            },
        }
    });
    let img = wait_for(&rig, "move done", T, |i| {
        i.servo.acked_seq == 1
            && i.servo.position_pulses == 2_000
            && i.servo.in_position
            && !i.servo.moving
    })
    .await;
    assert_eq!(img.servo.alarm_code, 0);

    // Homing, with a seq beyond 16 bits: acked with its full value.
    rig.outputs.send_modify(|o| {
        o.servo = ServoCommand {
            seq: 0x1_0002,
            kind: ServoCommandKind::Home { speed_pps: 50_000 },
        }
    });
    wait_for(&rig, "homed", T, |i| {
        i.servo.acked_seq == 0x1_0002 && i.servo.homed && i.servo.position_pulses == 0
    })
    .await;
    let cmds = rig.plant.lock().unwrap().commands.clone();
    assert_eq!(
        cmds.len(),
        2,
        "each command executed exactly once: {cmds:?}"
    );

    // A tag read (seed profile): id and check.
    rig.plant
        .lock()
        .unwrap()
        .present_tag([0x0001, 0x0203, 0x0405, 0x0001 ^ 0x55]);
    let img = wait_for(&rig, "tag", T, |i| i.tag.seq == 1).await;
    assert_eq!(img.tag.id, 0x0001_0203_0405);
    assert!(img.tag.check_ok);
    // The same tag read again is a new read (the reader's counter changed).
    rig.plant
        .lock()
        .unwrap()
        .present_tag([0x0001, 0x0203, 0x0405, 0x0001 ^ 0x55]);
    wait_for(&rig, "second read", T, |i| i.tag.seq == 2).await;
    // A frame failing the XOR check is delivered with check_ok = false.
    rig.plant
        .lock()
        .unwrap()
        .present_tag([0x0001, 0x0203, 0x0405, 0x0000]);
    let img = wait_for(&rig, "bad tag", T, |i| i.tag.seq == 3).await;
    assert!(!img.tag.check_ok);

    let s = rig.stats.device_snapshot("reader");
    assert!(
        s.requests > 0 && s.ok == s.requests,
        "reader: {}",
        s.summary()
    );
    for d in ["servo", "dio"] {
        let s = rig.stats.device_snapshot(d);
        assert!(
            s.ok > 0 && s.timeouts == 0 && s.crc_errors == 0 && s.mismatches == 0,
            "{d}: {}",
            s.summary()
        );
    }
    let links = rig.inputs.borrow().links;
    assert!(
        links.reader && links.servo && links.dio,
        "{links:?}\n{}",
        rig.stats.report()
    );
    rig.shutdown.cancel();
    (&mut rig.master).await.unwrap().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn full_exchange_over_rtu_pty() {
    full_exchange(rig_rtu(|c| c.scale = Some(Default::default())).await).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn full_exchange_over_tcp() {
    full_exchange(rig_tcp(|c| c.scale = Some(Default::default())).await).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fdx_b_tag_over_rtu_without_read_counter() {
    let rig = rig_rtu(|c| {
        c.reader.profile = TagProfile::FdxB;
        c.reader.seq_register = None;
    })
    .await;
    // Let the master take its baseline (empty reader) first.
    wait_for(&rig, "first poll", T, |_| {
        rig.stats.device_snapshot("reader").ok > 0
    })
    .await;
    let f = FdxB {
        animal: true,
        data_block: false,
        country: 250,
        national_id: 269_801_234_567,
    };
    rig.plant.lock().unwrap().present_tag(f.to_words());
    let img = wait_for(&rig, "fdx-b tag", T, |i| i.tag.seq == 1).await;
    assert_eq!(format!("{:015}", img.tag.id), "250269801234567");
    assert!(img.tag.check_ok);
    // Without a read counter, the same words again are not a new read ...
    rig.plant.lock().unwrap().present_tag(f.to_words());
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(rig.inputs.borrow().tag.seq, 1);
    // ... but after the reader cleared its words, they are.
    rig.plant.lock().unwrap().clear_tag();
    tokio::time::sleep(Duration::from_millis(200)).await;
    rig.plant.lock().unwrap().present_tag(f.to_words());
    wait_for(&rig, "fdx-b tag again", T, |i| i.tag.seq == 2).await;
}

/// Modbus TCP devices addressed by their IP answer unit 255 (the Modbus TCP guide's
/// recommendation) or 0: with the drive on unit 0 and the I/O module on 255 the links come
/// up, the module's inputs are read and a move is made. The old `validate()` refused both
/// units on every line, so the master did not start.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_devices_on_units_0_and_255() {
    let rig = rig_tcp(|c| {
        c.servo.unit = 0;
        c.dio.unit = 255;
    })
    .await;
    rig.plant.lock().unwrap().set_input(DI::EstopOk, true);
    rig.outputs.send_modify(|o| {
        o.set(DO::ServoEnable, true);
        o.servo = move_to(1, 700);
    });
    let img = wait_for(&rig, "links up, inputs read, move done", T, |i| {
        i.links.servo
            && i.links.dio
            && i.links.reader
            && i.get(DI::EstopOk)
            && i.servo.acked_seq == 1
    })
    .await;
    assert!(!rig.master.is_finished(), "the master ended");
    assert!(img.servo.servo_on);
    wait_for(&rig, "at the target", T, |i| i.servo.position_pulses == 700).await;
}
