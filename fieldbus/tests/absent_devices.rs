//! Devices the simulated plant does not have answer nothing over the bus, as a real absent
//! device does: the reader while the plant's script has it off line, the load cell of a
//! plant without one.

mod common;

use common::*;
use fieldbus::client::{LineClient, Op, Reply};
use fieldbus::sim::Simulator;
use fieldbus::{BusConfig, BusStats, TransactionError, Transport};
use plant::{Plant, PlantConfig, ScriptAction};
use plc::image::{InputImage, OutputImage};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::watch;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

/// The station plant behind the simulator on a pseudo-terminal; returns the plant, the
/// simulator and the path a master opens.
fn plant_rtu(
    cfg: &BusConfig,
    plant_cfg: &PlantConfig,
    sd: &CancellationToken,
) -> (Arc<Mutex<Plant>>, Arc<Simulator>, String) {
    let plant = Arc::new(Mutex::new(Plant::new(plant_cfg).expect("plant")));
    let (sim, path) = serve_rtu(cfg, plant.clone(), sd);
    (plant, sim, path)
}

async fn wait_image(
    rx: &watch::Receiver<InputImage>,
    what: &str,
    f: impl Fn(&InputImage) -> bool,
) -> Duration {
    let t0 = Instant::now();
    loop {
        if f(&rx.borrow()) {
            return t0.elapsed();
        }
        assert!(
            t0.elapsed() < T,
            "timed out waiting for {what}: links {:?}",
            rx.borrow().links
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// The plant's script takes the reader off line for 1.5 s (`ReaderOffline`): over the bus
/// (RTU on a pty) the reader's link goes down, as it does in lockstep, and comes back
/// after. The old simulator kept answering for the unplugged reader (with its last frame),
/// so the link stayed up throughout.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reader_the_plant_has_off_line_is_silent_and_its_link_goes_down() {
    let sd = CancellationToken::new();
    let mut cfg = test_config(rtu_line("x"));
    let (plant, sim, path) = plant_rtu(&cfg, &PlantConfig::default(), &sd);
    if let Transport::Rtu { path: p, .. } = &mut cfg.lines[0].transport {
        *p = path;
    }
    let (itx, irx) = watch::channel(InputImage::default());
    let (_otx, orx) = watch::channel(OutputImage::default());
    let sd2 = sd.clone();
    tokio::spawn(async move { fieldbus::run_io(&cfg, &cfg.io_map, itx, orx, sd2).await });
    wait_image(&irx, "reader link up", |i| i.links.reader && i.links.dio).await;
    plant
        .lock()
        .unwrap()
        .apply(ScriptAction::ReaderOffline { for_s: 1.5 });
    let off = sim.counters().offline;
    let took = wait_image(&irx, "reader link down", |i| !i.links.reader).await;
    assert!(irx.borrow().links.dio, "the I/O module went down with it");
    assert!(sim.counters().offline > off);
    eprintln!("reader link down {took:?} after the plant took it off line");
    wait_image(&irx, "reader link back", |i| i.links.reader).await;
    sd.cancel();
}

/// A station whose `[bus.scale]` is configured but whose plant has no load cell: the unit
/// does not answer (a request over RTU times out). The old simulator answered zeros for the missing cell: a net mass of 0 g,
/// stable, read as a working load cell.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_load_cell_the_plant_does_not_have_is_silent() {
    let sd = CancellationToken::new();
    let mut cfg = test_config(rtu_line("x"));
    cfg.scale = Some(Default::default());
    let no_cell = PlantConfig {
        load_cell: false,
        ..PlantConfig::default()
    };
    let (_plant, _sim, path) = plant_rtu(&cfg, &no_cell, &sd);
    let mut line = rtu_line(&path);
    line.retries = 0;
    let mut c = LineClient::new(&line, BusStats::new());
    let unit = cfg.scale.as_ref().unwrap().unit;
    let block = cfg.scale.as_ref().unwrap().block;
    // The drive answers: the line works.
    let r = c
        .transact("servo", cfg.servo.unit, &Op::ReadHolding(0x30, 5))
        .await;
    assert!(matches!(r, Ok(Reply::Words(_))), "{r:?}");
    let r = c.transact("scale", unit, &Op::ReadHolding(block, 3)).await;
    assert_eq!(
        r,
        Err(TransactionError::Timeout(100)),
        "the missing cell answered"
    );

    // With a cell, the same request is answered.
    let (_plant, _sim, path) = plant_rtu(&cfg, &PlantConfig::default(), &sd);
    let mut c = LineClient::new(&rtu_line(&path), BusStats::new());
    let r = c.transact("scale", unit, &Op::ReadHolding(block, 3)).await;
    assert!(matches!(r, Ok(Reply::Words(_))), "{r:?}");
    sd.cancel();
}
