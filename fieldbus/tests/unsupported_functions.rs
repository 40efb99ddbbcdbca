//! A function the simulated devices do not serve is answered with exception 01 (illegal
//! function), over RTU and over TCP, as a Modbus server must.

mod common;

use common::*;
use fieldbus::frame::{has_valid_rtu_frame, push_crc};
use std::time::Duration;
use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
use tokio_util::sync::CancellationToken;

/// Requests of functions the simulator does not serve: 0x11 (report server id, the bare
/// function code), 0x2B/0x0E (read device identification), 0x08 (diagnostics, echo).
const REQUESTS: [&[u8]; 3] = [
    &[0x11],
    &[0x2B, 0x0E, 0x01, 0x00],
    &[0x08, 0x00, 0x00, 0x12, 0x34],
];

/// Over RTU (a pty) the simulator cannot tell such a frame's length from its function code;
/// the frame ends at the inter-frame silence and is answered with exception 1. The old
/// simulator waited for the silence and dropped the frame: no answer at all.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rtu_answers_an_unsupported_function_with_illegal_function() {
    let sd = CancellationToken::new();
    let cfg = test_config(rtu_line("x"));
    let (_plant, sim, path) = sim_rtu(&cfg, &sd);
    let line = rtu_line(&path);
    let mut port = fieldbus::client::open_serial(&line).unwrap();
    let unit = cfg.servo.unit;
    for pdu in REQUESTS {
        let mut f = vec![unit];
        f.extend_from_slice(pdu);
        push_crc(&mut f);
        port.write_all(&f).await.unwrap();
        let mut got = Vec::new();
        let mut b = [0u8; 64];
        while got.len() < 5 {
            match tokio::time::timeout(Duration::from_millis(500), port.read(&mut b)).await {
                Ok(Ok(n)) if n > 0 => got.extend_from_slice(&b[..n]),
                Ok(_) => tokio::time::sleep(Duration::from_millis(5)).await,
                Err(_) => panic!(
                    "function {:#04x}: no answer ({got:02X?}); simulator {:?}",
                    pdu[0],
                    sim.counters()
                ),
            }
        }
        assert_eq!(
            &got[..3],
            &[unit, pdu[0] | 0x80, 1],
            "function {:#04x}",
            pdu[0]
        );
        assert!(has_valid_rtu_frame(&got[..5]), "{got:02X?}");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    assert_eq!(sim.counters().bad_frames, 0);
    sd.cancel();
}

/// Over TCP the PDU's length is in the MBAP header; `decode_request` read the address and
/// quantity before it matched the function, so the bare `[0x11]` was answered with exception
/// 3 (illegal data value). Every unsupported function now gets exception 1.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_answers_an_unsupported_function_with_illegal_function() {
    let sd = CancellationToken::new();
    let cfg = test_config(tcp_line("x:1"));
    let (_plant, _sim, addr) = sim_tcp(&cfg, &sd).await;
    let mut s = tokio::net::TcpStream::connect(addr.as_str()).await.unwrap();
    let unit = cfg.servo.unit;
    for (i, pdu) in REQUESTS.iter().enumerate() {
        let mut m = vec![0, i as u8, 0, 0];
        m.extend_from_slice(&((pdu.len() + 1) as u16).to_be_bytes());
        m.push(unit);
        m.extend_from_slice(pdu);
        s.write_all(&m).await.unwrap();
        let mut r = [0u8; 9];
        tokio::time::timeout(Duration::from_secs(2), s.read_exact(&mut r))
            .await
            .expect("no answer")
            .unwrap();
        assert_eq!(
            r,
            [0, i as u8, 0, 0, 0, 3, unit, pdu[0] | 0x80, 1],
            "function {:#04x}",
            pdu[0]
        );
    }
    sd.cancel();
}
