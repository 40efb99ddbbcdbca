//! The HTTP endpoint over a real socket (port 0): what the panel reads, what it may send,
//! and the errors it gets, with the PLC's real command queue and status channel on the
//! other side. The station end to end, in a real browser, is `tests/hmi.rs` at the root.

use hmi_api::{EVENT_RING, EventLog, Hmi, Reports};
use plc::events::{Alarm, Event, EventKind};
use plc::program::Command;
use plc::scan::Status;
use serde_json::Value;
use std::io::{Read, Write};
use std::net::SocketAddr;
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

struct Server {
    addr: SocketAddr,
    commands: mpsc::Receiver<Command>,
    status: Option<tokio::sync::watch::Sender<Status>>,
    events: EventLog,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Server {
    fn start() -> Server {
        Server::with_reports(None)
    }

    fn with_reports(reports: Option<Arc<dyn Reports>>) -> Server {
        Server::with(reports, None)
    }

    fn with(reports: Option<Arc<dyn Reports>>, token: Option<&str>) -> Server {
        let (cmd_tx, commands) = mpsc::channel();
        let (status, status_rx) = tokio::sync::watch::channel(Status::default());
        let events = EventLog::default();
        let hmi = Hmi {
            station: "test-station".into(),
            status: status_rx,
            commands: cmd_tx,
            events: events.clone(),
            reports,
            token: token.map(str::to_string),
            hosts: vec![],
            time_zone: Some("Asia/Shanghai".into()),
        };
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let (addr_tx, addr_rx) = mpsc::channel();
        let thread = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            rt.block_on(async move {
                let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
                addr_tx.send(l.local_addr().unwrap()).unwrap();
                hmi_api::serve(l, hmi, async {
                    let _ = stopped.await;
                })
                .await
                .unwrap();
            });
        });
        Server {
            addr: addr_rx.recv_timeout(Duration::from_secs(10)).unwrap(),
            commands,
            status: Some(status),
            events,
            stop: Some(stop),
            thread: Some(thread),
        }
    }

    fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    fn get(&self, path: &str) -> (u16, String) {
        let mut r = agent().get(&self.url(path)).call().unwrap();
        (r.status().as_u16(), r.body_mut().read_to_string().unwrap())
    }

    fn post(&self, body: &str) -> (u16, Value) {
        self.post_with(body, None).0
    }

    /// POSTs a command with an `Authorization` header if given; also returns the
    /// `WWW-Authenticate` header of the answer.
    fn post_with(&self, body: &str, auth: Option<&str>) -> ((u16, Value), Option<String>) {
        let mut req = agent()
            .post(&self.url("/api/command"))
            .header("Content-Type", "application/json");
        if let Some(a) = auth {
            req = req.header("Authorization", a);
        }
        let mut r = req.send(body).unwrap();
        let status = r.status().as_u16();
        let challenge = r
            .headers()
            .get("www-authenticate")
            .map(|v| v.to_str().unwrap().to_string());
        ((status, r.body_mut().read_json().unwrap()), challenge)
    }

    /// The command the server queued, if any within a short wait.
    fn queued(&self) -> Option<Command> {
        self.commands.recv_timeout(Duration::from_millis(200)).ok()
    }

    /// Every command queued within 300 ms of the last.
    fn drain(&self) -> Vec<Command> {
        let mut v = Vec::new();
        while let Ok(c) = self.commands.recv_timeout(Duration::from_millis(300)) {
            v.push(c);
        }
        v
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(10)))
        .build()
        .into()
}

fn event(kind: EventKind) -> Event {
    Event {
        t_ms: 1.0,
        wall_ms: 1_700_000_000_000,
        kind,
    }
}

#[test]
fn the_page_is_served_with_its_controls() {
    let s = Server::start();
    let (code, html) = s.get("/");
    assert_eq!(code, 200);
    for id in [
        "btn-reset",
        "btn-pause",
        "btn-jog-up",
        "btn-jog-down",
        "state",
        "alarms",
    ] {
        assert!(
            html.contains(&format!("id=\"{id}\"")),
            "no #{id} in the page"
        );
    }
    assert_eq!(s.get("/nothing-here").0, 404);
}

#[test]
fn status_shows_what_the_scan_published() {
    let s = Server::start();
    let v: Value = serde_json::from_str(&s.get("/api/status").1).unwrap();
    assert_eq!(v["station"], "test-station");
    assert_eq!(v["alarms"], serde_json::json!([]));
    let mut st = Status {
        state: "estop".into(),
        alarms: vec![Alarm::EstopPressed, Alarm::ReaderLost],
        inhibited: true,
        feed_id: Some(7),
        ..Status::default()
    };
    st.counters.feeds_completed = 3;
    st.counters.estimated_g = 1234.5;
    // The e-stop's raising event gives its detail; the reader's left the ring (none).
    s.events.push(Event {
        t_ms: 0.0,
        wall_ms: 0,
        kind: EventKind::AlarmRaised {
            alarm: Alarm::EstopPressed,
            detail: "emergency stop pressed".into(),
        },
    });
    s.status.as_ref().unwrap().send_replace(st);
    let v: Value = serde_json::from_str(&s.get("/api/status").1).unwrap();
    assert_eq!(v["state"], "estop");
    assert_eq!(v["inhibited"], true);
    assert_eq!(v["feed_id"], 7);
    assert_eq!(v["counters"]["feeds_completed"], 3);
    assert_eq!(v["counters"]["estimated_g"], 1234.5);
    assert_eq!(
        v["alarms"],
        serde_json::json!([
            {"alarm": "estop_pressed", "latched": true, "detail": "emergency stop pressed",
             "remedy": Alarm::EstopPressed.remedy()},
            {"alarm": "reader_lost", "latched": false, "detail": null,
             "remedy": Alarm::ReaderLost.remedy()},
        ])
    );
    assert_eq!(v["time_zone"], "Asia/Shanghai");
    assert_eq!(v["token_required"], false);
    // Cleared: its detail goes with it.
    s.events.push(Event {
        t_ms: 0.0,
        wall_ms: 0,
        kind: EventKind::AlarmCleared {
            alarm: Alarm::EstopPressed,
        },
    });
    assert_eq!(s.events.detail(Alarm::EstopPressed), None);
}

#[test]
fn commands_go_to_the_plc_queue_as_sent() {
    let s = Server::start();
    let cases = [
        (r#"{"command":"reset"}"#, Command::Reset),
        (
            r#"{"command":"inhibit","on":true}"#,
            Command::Inhibit { on: true },
        ),
        (
            r#"{"command":"jog_up","on":true}"#,
            Command::JogUp { on: true },
        ),
        (
            r#"{"command":"jog_down","on":false}"#,
            Command::JogDown { on: false },
        ),
    ];
    for (body, want) in cases {
        let (code, v) = s.post(body);
        assert_eq!(code, 202, "{body}: {v}");
        assert_eq!(v["accepted"], serde_json::to_value(&want).unwrap());
        assert_eq!(s.queued(), Some(want), "{body}");
    }
    assert_eq!(s.queued(), None, "one command per request");
}

#[test]
fn bad_commands_are_refused_with_what_and_where_and_nothing_is_queued() {
    let s = Server::start();
    let (code, v) = s.post(r#"{"command":"open_gate"}"#);
    assert_eq!(code, 400);
    let e = v["error"].as_str().unwrap();
    assert!(
        e.contains("/api/command") && e.contains("open_gate"),
        "unclear: {e}"
    );
    let (code, v) = s.post(r#"{"command":"inhibit"}"#);
    assert_eq!(code, 400);
    assert!(v["error"].as_str().unwrap().contains("missing field `on`"));
    let (code, v) = s.post(r#"{"command":"reset""#);
    assert_eq!(code, 400);
    assert!(
        v["error"].as_str().unwrap().contains("line 1 column"),
        "{v}"
    );
    let (code, v) = s.post(r#"{"command":"shutdown"}"#);
    assert_eq!(code, 403);
    assert!(v["error"].as_str().unwrap().contains("stop the service"));
    // Nor can it tell the program that the devices ended (a stop would then not wait for a
    // close to be confirmed).
    let (code, v) = s.post(r#"{"command":"io_ended"}"#);
    assert_eq!(code, 403, "{v}");
    assert!(v["error"].as_str().unwrap().contains("daemon"), "{v}");
    // Nor stop the program at once (the daemon's shutdown time-out).
    let (code, v) = s.post(r#"{"command":"stop_now"}"#);
    assert_eq!(code, 403, "{v}");
    assert!(v["error"].as_str().unwrap().contains("daemon"), "{v}");
    let mut r = agent()
        .post(&s.url("/api/command"))
        .header("Content-Type", "text/plain")
        .send(r#"{"command":"reset"}"#)
        .unwrap();
    assert_eq!(r.status().as_u16(), 415);
    let v: Value = r.body_mut().read_json().unwrap();
    assert!(v["error"].as_str().unwrap().contains("Content-Type"), "{v}");
    assert_eq!(s.queued(), None);
}

#[test]
fn a_command_for_a_stopped_scan_is_an_error_not_a_silent_drop() {
    let mut s = Server::start();
    let (_tx, rx) = mpsc::channel();
    drop(std::mem::replace(&mut s.commands, rx));
    let (code, v) = s.post(r#"{"command":"reset"}"#);
    assert_eq!(code, 503);
    assert!(v["error"].as_str().unwrap().contains("not queued"));
}

#[test]
fn events_page_from_a_sequence_number_and_the_ring_keeps_the_latest() {
    let s = Server::start();
    for tag in 1..=3 {
        s.events.push(event(EventKind::TagRead { tag }));
    }
    let v: Value = serde_json::from_str(&s.get("/api/events").1).unwrap();
    assert_eq!(v["next"], 3);
    let tags: Vec<u64> = v["events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            assert_eq!(e["kind"], "tag_read");
            e["tag"].as_u64().unwrap()
        })
        .collect();
    assert_eq!(tags, [1, 2, 3]);
    let v: Value = serde_json::from_str(&s.get("/api/events?since=2").1).unwrap();
    assert_eq!(v["events"].as_array().unwrap().len(), 1);
    assert_eq!(v["events"][0]["seq"], 3);
    for tag in 4..=(EVENT_RING as u64 + 10) {
        s.events.push(event(EventKind::TagRead { tag }));
    }
    let v: Value = serde_json::from_str(&s.get("/api/events").1).unwrap();
    let ev = v["events"].as_array().unwrap();
    assert_eq!(ev.len(), EVENT_RING);
    assert_eq!(ev[0]["seq"], 11);
    assert_eq!(ev[EVENT_RING - 1]["tag"], EVENT_RING as u64 + 10);
    // A client that counted in another run (the station restarted) gets the whole ring.
    let run = v["run"].as_u64().unwrap();
    assert!(
        run < 1 << 53,
        "run {run} is not exact in the page's JavaScript"
    );
    let v: Value =
        serde_json::from_str(&s.get(&format!("/api/events?since=500&run={run}")).1).unwrap();
    assert_eq!(v["restarted"], false);
    assert_eq!(v["events"].as_array().unwrap().len(), 10);
    let v: Value =
        serde_json::from_str(&s.get(&format!("/api/events?since=500&run={}", run + 1)).1).unwrap();
    assert_eq!(v["restarted"], true);
    assert_eq!(v["events"].as_array().unwrap().len(), EVENT_RING);
    let (code, body) = s.get("/api/events?since=soon");
    assert_eq!(code, 400);
    assert!(
        body.contains("/api/events") && body.contains("since"),
        "{body}"
    );
}

/// A report source with a fixed answer: the endpoint's own behaviour, not the ledger's
/// (the ledger's report is tested in ledger/, and through the station in tests/hmi.rs).
#[derive(Debug)]
struct Fixed(Result<Value, String>);

impl Reports for Fixed {
    fn intake_today(&self) -> Result<Value, String> {
        self.0.clone()
    }
}

#[test]
fn intake_comes_from_the_station_reports_and_says_when_there_are_none() {
    let s = Server::start();
    let (code, body) = s.get("/api/intake");
    assert_eq!(code, 404);
    assert!(body.contains("no ledger reports"), "{body}");
    let rows = serde_json::json!([{"tag": 300, "fed_g": 250.0}]);
    let s = Server::with_reports(Some(Arc::new(Fixed(Ok(rows.clone())))));
    let (code, body) = s.get("/api/intake");
    assert_eq!(code, 200);
    assert_eq!(serde_json::from_str::<Value>(&body).unwrap()["rows"], rows);
    let s = Server::with_reports(Some(Arc::new(Fixed(Err("ledger.db: locked".into())))));
    let (code, body) = s.get("/api/intake");
    assert_eq!(code, 500);
    assert!(body.contains("intake report: ledger.db: locked"), "{body}");
}

#[test]
fn a_panel_with_a_token_queues_only_commands_that_carry_it() {
    const TOKEN: &str = "0123456789abcdef0123";
    let s = Server::with(None, Some(TOKEN));
    let reset = r#"{"command": "reset"}"#;
    // Without the header, with another scheme, with a wrong or truncated token: 401 with
    // a challenge and a message, and nothing queued.
    for auth in [
        None,
        Some(format!("Basic {TOKEN}")),
        Some("Bearer 0123456789abcdef0124".to_string()),
        Some(format!("Bearer {}", &TOKEN[..TOKEN.len() - 1])),
        Some(format!("Bearer {TOKEN}x")),
    ] {
        let ((code, body), challenge) = s.post_with(reset, auth.as_deref());
        assert_eq!(code, 401, "{auth:?}: {body}");
        assert_eq!(challenge.as_deref(), Some("Bearer"), "{auth:?}");
        let msg = body["error"].as_str().unwrap();
        assert!(msg.contains("token"), "{auth:?}: {msg}");
        assert_eq!(s.queued(), None, "{auth:?} queued a command");
    }
    // The token is checked before the body: a bad body without it is still a 401.
    assert_eq!(s.post_with("{not json", None).0.0, 401);
    // With it: queued, and the body's own checks still apply.
    let ((code, body), _) = s.post_with(reset, Some(&format!("Bearer {TOKEN}")));
    assert_eq!(code, 202, "{body}");
    assert_eq!(s.queued(), Some(Command::Reset));
    let ((code, _), _) = s.post_with(
        r#"{"command": "shutdown"}"#,
        Some(&format!("Bearer {TOKEN}")),
    );
    assert_eq!(code, 403);
    assert_eq!(s.queued(), None);
    // Reads need no token.
    assert_eq!(s.get("/api/status").0, 200);
    assert_eq!(s.get("/api/events").0, 200);
    assert_eq!(s.get("/").0, 200);
}

/// Sends `head` (request line and headers, with a `Content-Length` longer than `body`) and
/// `body`, never the rest; the answer's first bytes, how long they took, and whether the
/// server then closed the connection (within 2 s).
fn half_sent(addr: SocketAddr, head: &str, body: &str) -> (String, Duration, bool) {
    use std::io::{Read, Write};
    let mut c = std::net::TcpStream::connect(addr).unwrap();
    c.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    c.write_all(head.as_bytes()).unwrap();
    c.write_all(body.as_bytes()).unwrap();
    let t0 = std::time::Instant::now();
    let mut buf = [0u8; 4096];
    let n = c.read(&mut buf).unwrap_or(0);
    let took = t0.elapsed();
    let answer = String::from_utf8_lossy(&buf[..n]).to_string();
    c.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let mut rest = Vec::new();
    let closed = c.read_to_end(&mut rest).is_ok();
    (answer, took, closed)
}

#[test]
fn a_command_without_the_token_is_refused_before_its_body_arrives() {
    // A client without the token that sends the headers and part of a long body: the
    // refusal comes at once, not after the body (the extractor used to wait for all of
    // it, up to 2 MB, before the handler checked the token).
    const TOKEN: &str = "0123456789abcdef0123";
    let s = Server::with(None, Some(TOKEN));
    let head = "POST /api/command HTTP/1.1\r\nHost: 127.0.0.1\r\n\
                Content-Type: application/json\r\nContent-Length: 100000\r\n\r\n";
    let (answer, took, closed) = half_sent(s.addr, head, r#"{"command": "res"#);
    assert!(answer.starts_with("HTTP/1.1 401"), "{took:?}: {answer:?}");
    assert!(answer.contains("access token"), "{answer}");
    assert!(took < Duration::from_secs(1), "401 after {took:?}");
    // Nor does the connection stay open waiting for the rest.
    assert!(
        closed,
        "the connection stayed open for the rest of the body"
    );
    assert_eq!(s.queued(), None);
    // With the token the same half-sent command waits for its body, but only
    // COMMAND_BODY_TIMEOUT (250 ms): then a 408 and nothing queued; the whole one is queued.
    let with = head.replace(
        "\r\n\r\n",
        &format!("\r\nAuthorization: Bearer {TOKEN}\r\n\r\n"),
    );
    let (answer, took, _) = half_sent(s.addr, &with, r#"{"command": "res"#);
    assert!(
        answer.starts_with("HTTP/1.1 408")
            && took >= hmi_api::COMMAND_BODY_TIMEOUT
            && took < Duration::from_secs(2),
        "{took:?}: {answer:?}"
    );
    assert_eq!(s.queued(), None);
    let ((code, body), _) =
        s.post_with(r#"{"command": "reset"}"#, Some(&format!("Bearer {TOKEN}")));
    assert_eq!(code, 202, "{body}");
    assert_eq!(s.queued(), Some(Command::Reset));
}

fn head(len: usize) -> String {
    format!(
        "POST /api/command HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n\
         Content-Length: {len}\r\nConnection: close\r\n\r\n"
    )
}

fn answer(c: &mut std::net::TcpStream) -> String {
    c.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let mut s = String::new();
    let _ = c.read_to_string(&mut s);
    s
}

// From a review of the command path (session 42); each failed before its fix.

/// A renewal `jog_up on` that the panel sent before its release, but whose bytes reach
/// the server after the release's `off` (still inside the body time-out): it is refused
/// with a 409, not queued after the `off` (before the fix it was, and the PLC's lease
/// restarted after the operator let go: the baffle moved for another lease).
#[test]
fn a_jog_renewal_sent_before_the_release_is_not_queued_after_it() {
    let s = Server::start();
    let on = r#"{"command":"jog_up","on":true}"#;
    // The renewal: its headers and most of its body are on the wire first.
    let mut renewal = std::net::TcpStream::connect(s.addr).unwrap();
    renewal.write_all(head(on.len()).as_bytes()).unwrap();
    renewal.write_all(&on.as_bytes()[..on.len() - 1]).unwrap();
    std::thread::sleep(Duration::from_millis(100));
    // The release, on another connection, arrives whole.
    let (code, body) = s.post(r#"{"command":"jog_up","on":false}"#);
    assert_eq!(code, 202, "{body}");
    // The renewal's last byte arrives late (a retransmission, a busy link), but inside
    // COMMAND_BODY_TIMEOUT, so only the release's ordering can refuse it.
    std::thread::sleep(Duration::from_millis(50));
    renewal.write_all(&on.as_bytes()[on.len() - 1..]).unwrap();
    let a = answer(&mut renewal);
    let queued = s.drain();
    assert!(a.starts_with("HTTP/1.1 409"), "{a:?}");
    assert_ne!(
        queued.last(),
        Some(&Command::JogUp { on: true }),
        "the last jog the PLC takes is a stale `on` (begun {}ms before the release, \
         completed after it): queue {queued:?}; renewal answered {:?}",
        100,
        a.lines().next()
    );
}

/// A jog `on` whose body takes longer than a lease to arrive is refused with a 408 (before
/// the fix the server had no deadline on a command's body, and such a jog started a lease
/// long after the panel sent it).
#[test]
fn a_jog_on_that_arrives_later_than_a_lease_is_refused() {
    let s = Server::start();
    let on = r#"{"command":"jog_down","on":true}"#;
    let mut c = std::net::TcpStream::connect(s.addr).unwrap();
    c.write_all(head(on.len()).as_bytes()).unwrap();
    c.write_all(&on.as_bytes()[..5]).unwrap();
    let t0 = Instant::now();
    std::thread::sleep(Duration::from_millis(1500));
    c.write_all(&on.as_bytes()[5..]).unwrap();
    let a = answer(&mut c);
    let queued = s.drain();
    assert!(
        queued.is_empty(),
        "a jog_down on completed {:?} after its headers (3 leases of {} ms) was queued: \
         {queued:?}; answer {:?}",
        t0.elapsed(),
        plc::program::COMMAND_JOG_LEASE_MS,
        a.lines().next()
    );
}

/// "Bad requests get a 4xx answer whose `error` says what was wrong": a wrong method or an
/// unknown path too (axum's defaults sent an empty body).
#[test]
fn a_wrong_method_or_path_gets_a_json_error() {
    let s = Server::start();
    for (method, path, want) in [
        ("GET", "/api/command", 405),
        ("PUT", "/api/command", 405),
        ("POST", "/api/status", 405),
        ("POST", "/api/comand", 404),
    ] {
        let mut c = std::net::TcpStream::connect(s.addr).unwrap();
        let body = r#"{"command":"reset"}"#;
        c.write_all(
            format!(
                "{method} {path} HTTP/1.1\r\nHost: panel\r\nContent-Type: application/json\r\n\
                 Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
                body.len()
            )
            .as_bytes(),
        )
        .unwrap();
        let a = answer(&mut c);
        assert!(
            a.starts_with(&format!("HTTP/1.1 {want}")),
            "{method} {path}: {a:?}"
        );
        let json = a.split("\r\n\r\n").nth(1).unwrap_or("");
        let v: Option<Value> = serde_json::from_str(json).ok();
        assert!(
            v.as_ref().is_some_and(|v| v["error"].is_string()),
            "{method} {path}: {want} without a JSON `error`: body {json:?}"
        );
    }
    assert!(s.drain().is_empty());
}

/// An oversized body is "413 Payload Too Large", not a 400 that reads like a syntax error.
#[test]
fn an_oversized_command_is_a_413() {
    let s = Server::start();
    let big = format!(
        r#"{{"command":"reset","pad":"{}"}}"#,
        "x".repeat(2 * hmi_api::COMMAND_BODY_LIMIT)
    );
    let (code, body) = s.post(&big);
    assert_eq!(code, 413, "oversized body answered {code}: {body}");
    assert!(body["error"].is_string(), "{body}");
    assert!(s.drain().is_empty());
}

/// Fields a command does not have are refused (they were ignored, so a malformed command
/// was carried out as another one: `reset` with an `on`, a jog with a made-up `ms`), and so
/// is a key given twice (serde_json kept the last: a jog was taken for a reset, and a jog's
/// `on` for its opposite; session 43).
#[test]
fn a_command_with_fields_it_does_not_have_is_refused() {
    let s = Server::start();
    for body in [
        r#"{"command":"reset","on":false}"#,
        r#"{"command":"jog_up","on":true,"ms":60000}"#,
        r#"{"command":"jog_up","on":true,"command":"reset"}"#,
        r#"{"command":"jog_up","on":false,"on":true}"#,
    ] {
        let (code, answer) = s.post(body);
        let queued = s.drain();
        assert!(
            code == 400 && queued.is_empty(),
            "{body}: answered {code} {answer}, queued {queued:?}"
        );
    }
    // The refusal says what the command takes, and an unknown command lists the panel's
    // own commands, not the daemon's it would refuse (review s57).
    let text = |v: serde_json::Value| v["error"].as_str().unwrap().to_string();
    let answer = text(s.post(r#"{"command":"reset","on":false}"#).1);
    assert!(
        answer.contains("field `on` is not one of `reset`'s: it takes no field besides `command`"),
        "{answer}"
    );
    let answer = text(s.post(r#"{"command":"jog_up","on":true,"ms":60000}"#).1);
    assert!(
        answer.contains("field `ms` is not one of `jog_up`'s: it takes only `on` besides"),
        "{answer}"
    );
    let (code, answer) = s.post(r#"{"command":"jog"}"#);
    assert_eq!(code, 400, "{answer}");
    let answer = text(answer);
    assert!(
        answer.contains("unknown command \"jog\": the panel's commands are `reset`")
            && !answer.contains("stop_now"),
        "{answer}"
    );
}

/// Once the scan has stopped publishing (its status sender dropped: the scan thread ended),
/// the last snapshot is no current state: a 503 (it was served with a 200).
#[test]
fn status_after_the_scan_ended_is_not_served_as_current() {
    let mut s = Server::start();
    let tx = s.status.take().unwrap();
    tx.send_replace(Status {
        state: "manual".into(),
        baffle_mm: Some(42.0),
        ..Status::default()
    });
    drop(tx);
    let mut r = agent().get(&s.url("/api/status")).call().unwrap();
    let code = r.status().as_u16();
    let body = r.body_mut().read_to_string().unwrap();
    assert_ne!(
        code, 200,
        "the scan is gone but /api/status still answers 200 with its last snapshot: {body}"
    );
}

// From the review of the touch panel; each failed before its fix.

/// The queued jog commands of `queued`, as (up?, on) pairs.
fn jogs(queued: &[Command]) -> Vec<(bool, bool)> {
    queued
        .iter()
        .filter_map(|c| match c {
            Command::JogUp { on } => Some((true, *on)),
            Command::JogDown { on } => Some((false, *on)),
            _ => None,
        })
        .collect()
}

/// A renewal of a press that arrives whole after the press's `off` (a lost TCP segment sent
/// again 200 ms later): refused with a 409 that says why, and not queued after the `off`.
/// Before the fix the server knew no presses: it refused only a renewal whose request
/// *began* before the release was queued, so such a renewal looked like a new press and
/// was queued (202), and the PLC's lease restarted after the release (5.01 mm of travel
/// in the review); the old server also refused the `press` field itself (400).
#[test]
fn a_jog_renewal_that_arrives_after_its_release_is_refused() {
    let s = Server::start();
    let press = 4_503_599_627_370_495_u64; // 2^52 - 1: the page's ids run to 2^53
    let (code, v) = s.post(&format!(
        r#"{{"command":"jog_up","on":true,"press":{press}}}"#
    ));
    assert_eq!(code, 202, "{v}");
    assert_eq!(v["press"], press, "{v}");
    let (code, v) = s.post(&format!(
        r#"{{"command":"jog_up","on":false,"press":{press}}}"#
    ));
    assert_eq!(code, 202, "{v}");
    // The renewal sent before the release, arriving after it.
    let (code, v) = s.post(&format!(
        r#"{{"command":"jog_up","on":true,"press":{press}}}"#
    ));
    let queued = s.drain();
    assert_eq!(
        jogs(&queued),
        [(true, true), (true, false)],
        "a renewal arriving after its release was queued (answered {code} {v})"
    );
    assert_eq!(code, 409, "{v}");
    let e = v["error"].as_str().unwrap();
    assert!(
        e.contains("already released") && e.contains("not queued"),
        "{e}"
    );
    // A new press of the same button jogs again; the other direction is its own.
    let (code, v) = s.post(r#"{"command":"jog_up","on":true,"press":7}"#);
    assert_eq!(code, 202, "{v}");
    let (code, v) = s.post(&format!(
        r#"{{"command":"jog_down","on":true,"press":{press}}}"#
    ));
    assert_eq!(code, 202, "{v}");
    assert_eq!(jogs(&s.drain()), [(true, true), (false, true)]);
}

/// A press whose first `on` is held up in the network behind its `off` (a tap): the `off`
/// releases the press it has not seen yet, and the late `on` is refused, so the baffle does
/// not start after the finger lifted. Before the fix that `on` began after the `off` and
/// was queued (202): a whole lease of travel after the release.
#[test]
fn a_first_jog_on_that_arrives_after_its_off_is_refused() {
    let s = Server::start();
    let (code, v) = s.post(r#"{"command":"jog_down","on":false,"press":12345}"#);
    assert_eq!(code, 202, "{v}");
    let (code, v) = s.post(r#"{"command":"jog_down","on":true,"press":12345}"#);
    let queued = s.drain();
    assert!(
        code == 409 && jogs(&queued) == [(false, false)],
        "a first `on` after its `off`: answered {code} {v}, queued {queued:?}"
    );
}

/// Without press ids (curl) the jog works as before: an `on`, its renewals, an `off`, and
/// a new `on`. An id-less `off` releases every press seen before it, so a page's renewal
/// after it is refused, while a new press jogs. Only the page's `press` is taken besides
/// the command's own fields, only on jogs, and only as a whole number. (Before the fix a
/// `press` was refused on every command.)
#[test]
fn jogs_without_press_ids_still_work_and_an_id_less_off_releases_every_press() {
    let s = Server::start();
    for body in [
        r#"{"command":"jog_up","on":true}"#,
        r#"{"command":"jog_up","on":true}"#,
        r#"{"command":"jog_up","on":false}"#,
        r#"{"command":"jog_up","on":true}"#,
        r#"{"command":"jog_up","on":false}"#,
    ] {
        let (code, v) = s.post(body);
        assert_eq!(code, 202, "{body}: {v}");
    }
    assert_eq!(s.drain().len(), 5);
    // A page's press, released by a curl `off`.
    assert_eq!(
        s.post(r#"{"command":"jog_up","on":true,"press":99}"#).0,
        202
    );
    assert_eq!(s.post(r#"{"command":"jog_up","on":false}"#).0, 202);
    let (code, v) = s.post(r#"{"command":"jog_up","on":true,"press":99}"#);
    assert_eq!(code, 409, "{v}");
    assert_eq!(
        s.post(r#"{"command":"jog_up","on":true,"press":100}"#).0,
        202
    );
    assert_eq!(
        jogs(&s.drain()),
        [(true, true), (true, false), (true, true)]
    );
    for body in [
        r#"{"command":"reset","press":1}"#,
        r#"{"command":"inhibit","on":true,"press":1}"#,
        r#"{"command":"jog_up","on":true,"press":"1"}"#,
        r#"{"command":"jog_up","on":true,"press":-1}"#,
        r#"{"command":"jog_up","on":true,"press":1.5}"#,
        r#"{"command":"jog_up","on":true,"press":1,"press":2}"#,
    ] {
        let (code, v) = s.post(body);
        let queued = s.drain();
        assert!(
            code == 400 && queued.is_empty() && v["error"].as_str().unwrap().contains("press"),
            "{body}: answered {code} {v}, queued {queued:?}"
        );
    }
}

/// Sends a whole command with the given extra header lines (each ending in `\r\n`); the
/// status and the body of the answer.
fn post_raw(addr: SocketAddr, headers: &str, body: &str) -> (u16, String) {
    let mut c = std::net::TcpStream::connect(addr).unwrap();
    c.write_all(
        format!(
            "POST /api/command HTTP/1.1\r\n{headers}Content-Type: application/json\r\n\
             Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        )
        .as_bytes(),
    )
    .unwrap();
    let a = answer(&mut c);
    let code = a.get(9..12).and_then(|c| c.parse().ok()).unwrap_or(0);
    (code, a.split("\r\n\r\n").nth(1).unwrap_or("").to_string())
}

/// DNS rebinding: a page from `attacker.example`, whose name then resolves to the station,
/// posts to the station with `Host: attacker.example`; a page of another site posts to the
/// station's address with its own `Origin`. Both are refused (403, nothing queued), while
/// the station's IP address, `localhost` and its host name pass, with or without a
/// matching `Origin`, and the reads stay open. Before the fix every one of them was queued.
#[test]
fn a_command_under_another_host_name_or_from_another_origin_is_refused() {
    let s = Server::start();
    let port = s.addr.port();
    let reset = r#"{"command":"reset"}"#;
    let name = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap();
    let name = name.trim();
    for headers in [
        "Host: attacker.example\r\n".to_string(),
        format!("Host: attacker.example:{port}\r\n"),
        format!("Host: localhost.attacker.example:{port}\r\n"),
        format!("Host: 127.0.0.1.attacker.example:{port}\r\n"),
        format!("Host: {name}.attacker.example:{port}\r\n"),
        format!("Host: 127.0.0.1:{port}\r\nOrigin: http://attacker.example\r\n"),
        format!(
            "Host: 127.0.0.1:{port}\r\nOrigin: http://127.0.0.1:{}\r\n",
            port + 1
        ),
        format!("Host: 127.0.0.1:{port}\r\nOrigin: null\r\n"),
        // No Host at all (no browser sends that).
        String::new(),
    ] {
        let (code, body) = post_raw(s.addr, &headers, reset);
        let queued = s.drain();
        assert!(
            code == 403 && queued.is_empty(),
            "{headers:?}: answered {code} {body}, queued {queued:?}"
        );
        assert!(
            body.contains("not queued") && (body.contains("Host") || body.contains("origin")),
            "{headers:?}: {body}"
        );
    }
    for headers in [
        format!("Host: 127.0.0.1:{port}\r\n"),
        format!("Host: 127.0.0.1:{port}\r\nOrigin: http://127.0.0.1:{port}\r\n"),
        format!("Host: 192.168.4.20:{port}\r\nOrigin: http://192.168.4.20:{port}\r\n"),
        format!("Host: [::1]:{port}\r\nOrigin: http://[::1]:{port}\r\n"),
        format!("Host: localhost:{port}\r\nOrigin: http://LOCALHOST:{port}\r\n"),
        format!("Host: {name}:{port}\r\nOrigin: http://{name}:{port}\r\n"),
        format!("Host: {name}.local\r\n"),
        "Host: 10.0.0.7\r\n".to_string(),
    ] {
        let (code, body) = post_raw(s.addr, &headers, reset);
        assert_eq!(code, 202, "{headers:?}: {body}");
        assert_eq!(s.queued(), Some(Command::Reset), "{headers:?}");
    }
    let mut c = std::net::TcpStream::connect(s.addr).unwrap();
    c.write_all(b"GET /api/status HTTP/1.1\r\nHost: attacker.example\r\nConnection: close\r\n\r\n")
        .unwrap();
    let a = answer(&mut c);
    assert!(a.starts_with("HTTP/1.1 200"), "{a:?}");
}

/// The scheme of `Authorization` is case-insensitive (RFC 9110 §11.1): `bearer TOKEN` and
/// `BEARER TOKEN` carry the token (they were refused with a 401).
#[test]
fn the_bearer_scheme_is_matched_in_any_case() {
    const TOKEN: &str = "0123456789abcdef0123";
    let s = Server::with(None, Some(TOKEN));
    for scheme in ["bearer", "BEARER", "BeArEr"] {
        let ((code, body), _) = s.post_with(
            r#"{"command": "reset"}"#,
            Some(&format!("{scheme} {TOKEN}")),
        );
        assert_eq!(code, 202, "{scheme}: {body}");
        assert_eq!(s.queued(), Some(Command::Reset), "{scheme}");
    }
    let ((code, _), _) = s.post_with(r#"{"command": "reset"}"#, Some(&format!("Bearers {TOKEN}")));
    assert_eq!(code, 401);
    assert_eq!(s.queued(), None);
}
