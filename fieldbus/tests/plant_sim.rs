//! The simulators backed by the station plant (`plant::Plant`): the bus master sees the
//! plant's inputs and drives its servo over Modbus TCP.

mod common;

use common::*;
use fieldbus::sim::{self, SharedBackend, Simulator};
use plc::image::{
    DigitalInput as DI, DigitalOutput as DO, InputImage, OutputImage, ServoCommand,
    ServoCommandKind,
};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::watch;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plant_behind_the_simulator() {
    let sd = tokio_util::sync::CancellationToken::new();
    let plant = plant::Plant::new(&plant::PlantConfig::default()).expect("default plant");
    let expect_estop = plant.digital_input(DI::EstopOk);
    let backend: SharedBackend = Arc::new(Mutex::new(plant));
    let mut cfg = test_config(tcp_line("x:1"));
    let simu = Simulator::new(&cfg, backend.clone());
    let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    cfg.lines[0].transport = fieldbus::Transport::Tcp {
        address: l.local_addr().unwrap().to_string(),
    };
    tokio::spawn(sim::step_backend(backend.clone(), sd.clone()));
    tokio::spawn(sim::serve_tcp(l, simu.clone(), sd.clone()));
    let (itx, irx) = watch::channel(InputImage::default());
    let (otx, orx) = watch::channel(OutputImage::default());
    let (c2, sd2) = (cfg.clone(), sd.clone());
    tokio::spawn(async move { fieldbus::run_io(&c2, &c2.io_map, itx, orx, sd2).await });
    otx.send_modify(|o| {
        o.set(DO::ServoEnable, true);
        o.servo = ServoCommand {
            seq: 1,
            kind: ServoCommandKind::Home { speed_pps: 20_000 },
        };
    });
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    loop {
        let i = irx.borrow().clone();
        if i.servo.acked_seq == 1
            && i.servo.servo_on
            && i.get(DI::EstopOk) == expect_estop
            && simu.counters().answered > 10
        {
            break;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "plant over the bus: {i:?} {:?}",
            simu.counters()
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    sd.cancel();
}

/// `feedstation simulate` for a station whose reader speaks FDX-B (`[bus.reader] profile =
/// "fdx_b"`). Before, the simulated reader served the plant's tags in the seed's XOR frame
/// whatever the profile, so the master decoded every animal as another number (826
/// 000123456789 read as 143212283551595, its plausibility check passing by chance): no
/// animal of an FDX-B station could be fed in simulation. Now the reader serves the animal's
/// number in the profile's frame, and a damaged tag as a frame the check refuses.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_simulated_reader_speaks_the_configured_tag_profile() {
    for (number, bad_check) in [
        (826_000_123_456_789_u64, false),
        (826_000_000_000_042, true),
    ] {
        let sd = tokio_util::sync::CancellationToken::new();
        let pc = plant::PlantConfig {
            animals: vec![plant::Animal {
                tag: number,
                pellet_class: "A".into(),
                bad_check,
            }],
            first_arrival_s: Some(0.1),
            ..plant::PlantConfig::default()
        };
        let backend: SharedBackend = Arc::new(Mutex::new(plant::Plant::new(&pc).expect("plant")));
        let mut cfg = test_config(tcp_line("x:1"));
        cfg.reader.profile = fieldbus::regmap::TagProfile::FdxB;
        let simu = Simulator::new(&cfg, backend.clone());
        let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        cfg.lines[0].transport = fieldbus::Transport::Tcp {
            address: l.local_addr().unwrap().to_string(),
        };
        tokio::spawn(sim::step_backend(backend.clone(), sd.clone()));
        tokio::spawn(sim::serve_tcp(l, simu, sd.clone()));
        let (itx, irx) = watch::channel(InputImage::default());
        let (_otx, orx) = watch::channel(OutputImage::default());
        let (c2, sd2) = (cfg.clone(), sd.clone());
        tokio::spawn(async move { fieldbus::run_io(&c2, &c2.io_map, itx, orx, sd2).await });
        let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
        let tag = loop {
            let t = irx.borrow().tag;
            if t.seq > 0 {
                break t;
            }
            assert!(tokio::time::Instant::now() < deadline, "no tag read");
            tokio::time::sleep(Duration::from_millis(5)).await;
        };
        sd.cancel();
        if bad_check {
            assert!(!tag.check_ok, "a damaged tag read as good: {tag:?}");
        } else {
            assert!(
                tag.check_ok && tag.id == number,
                "animal {number} read as {} (check {}), words {:04x?}",
                tag.id,
                tag.check_ok,
                tag.words
            );
        }
    }
}
