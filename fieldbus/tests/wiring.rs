//! Every input of the station is read from the I/O module, or left out on purpose: a map
//! that forgets one is refused, since over the bus the forgotten input reads false for ever.

mod common;

use common::*;
use fieldbus::config::input_may_be_unwired;
use plc::image::DigitalInput as DI;
use std::time::Duration;

/// A map without `upper_limit`, over Modbus TCP, the I/O module reporting the baffle at its
/// upper limit. The old `validate()` accepted that map (`feedstation check` printed ok):
/// the master ran, read every other input, and the image's `upper_limit` stayed false for
/// ever (the program's over-travel halt would never fire). The map is now refused at
/// `io_map.inputs`, naming the signal and what it is for, and the master does not start.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_input_left_out_of_the_map_is_refused() {
    let mut rig = rig_tcp(|c| {
        c.io_map.inputs.remove(&DI::UpperLimit);
    })
    .await;
    {
        let mut p = rig.plant.lock().unwrap();
        p.set_input(DI::EstopOk, true);
        p.set_input(DI::UpperLimit, true);
    }
    let ended = tokio::time::timeout(Duration::from_secs(2), &mut rig.master).await;
    let Ok(ended) = ended else {
        let img = rig.inputs.borrow().clone();
        panic!(
            "the master runs without upper_limit: links {:?}, estop_ok {}, upper_limit {} \
             (the module reports it set)",
            img.links,
            img.get(DI::EstopOk),
            img.get(DI::UpperLimit)
        );
    };
    match ended.unwrap() {
        Err(fieldbus::BusError::Config(p)) => assert!(
            p.len() == 1
                && p[0].field == "io_map.inputs"
                && p[0].message.starts_with("upper_limit is not mapped")
                && p[0].message.contains("over-travel halt"),
            "{p:?}"
        ),
        other => panic!("{other:?}"),
    }

    let mut cfg = test_config(tcp_line("127.0.0.1:502"));
    cfg.io_map.inputs.remove(&DI::UpperLimit);
    // Listing it as unwired does not help: every station has the limit switch.
    cfg.io_map.unwired.insert(DI::UpperLimit);
    let p = cfg.validate();
    assert!(
        p.len() == 1
            && p[0].field == "io_map.unwired"
            && p[0].message.starts_with("upper_limit cannot be unwired"),
        "{p:?}"
    );
    cfg.io_map.unwired.clear();
    cfg.io_map.inputs.insert(DI::UpperLimit, 4);
    assert_eq!(cfg.validate(), vec![]);
}

/// A station without jog buttons, reset button or entrance sensor lists them as unwired:
/// the map validates and the inputs that are wired are read as usual over RTU.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn optional_inputs_may_be_listed_as_unwired() {
    let unwired: Vec<DI> = DI::ALL
        .iter()
        .copied()
        .filter(|&s| input_may_be_unwired(s))
        .collect();
    let u2 = unwired.clone();
    let rig = rig_rtu(move |c| {
        for s in &u2 {
            c.io_map.inputs.remove(s);
            c.io_map.unwired.insert(*s);
        }
        assert_eq!(c.validate(), vec![]);
    })
    .await;
    {
        let mut p = rig.plant.lock().unwrap();
        p.set_input(DI::EstopOk, true);
        p.set_input(DI::HomeSwitch, true);
        for s in &unwired {
            p.set_input(*s, true);
        }
    }
    let img = wait_for(&rig, "the I/O module read", T, |i| {
        i.links.dio && i.get(DI::EstopOk) && i.get(DI::HomeSwitch)
    })
    .await;
    for s in &unwired {
        assert!(!img.get(*s), "{s:?} is unwired but was read");
    }
}
